"""The Stewart controller emulator: :class:`StewartControllerCore` behind a real UDP socket.

One thread owns the socket: it waits in ``select`` until the next datagram or
the next feedback slot (its own rate, ``feedback_rate_hz``), integrates the
actuators up to each event, and replies to the address the last valid command
came from (or ``reply_to``). Network faults are injected here, by
configuration, per direction: loss, delay (+ jitter), corruption (one byte
flipped, so the receiver's CRC must catch it). The actuator fault lives in the
core (:meth:`set_actuator_fault`).

Python API (the emulated cell reads the deck pose here as physical truth)::

    emu = StewartEmulator(EmulatorConfig(port=0))
    host, port = emu.start()          # configure + activate; OS-chosen port
    emu.truth()                       # lengths, speeds, deck pose (FK), state
    emu.set_link_faults(LinkFaults(command_loss=0.2))
    emu.set_actuator_fault(2)         # leg 3 fails; None removes the cause
    emu.stop()                        # deactivate + close

Lifecycle (``hilmsg.lifecycle``): ``configure`` binds the socket (127.0.0.1 by
default); ``activate`` starts the thread; ``deactivate`` stops it (the emulated
platform keeps its state, as a powered controller would); ``close`` releases
the socket. Before the first command nothing is sent.
"""

from __future__ import annotations

import contextlib
import heapq
import logging
import math
import random
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

from hilmsg.errors import ConfigError
from hilmsg.frames import Joints6, Vec3
from hilmsg.lifecycle import LifecycleState
from hilmsg.stewart import StewartState
from sim_backends import rxstamp
from sim_backends.stewart import fk as _fk
from sim_backends.stewart.controller import ControllerParams, StewartControllerCore
from sim_backends.stewart.fk import PlatformFk

if TYPE_CHECKING:
    from sim_backends.cell.host import DeviceHost

Address = tuple[str, int]
REST_SPEED = 1e-3  # m/s: every leg slower than this is at rest (observer)
log = logging.getLogger("hilgw.emulate.stewart")


@dataclass(frozen=True)
class LinkFaults:
    """Network faults, per direction (probabilities in [0, 1], times in s)."""

    command_loss: float = 0.0  # commands dropped before the controller sees them
    feedback_loss: float = 0.0
    command_delay_s: float = 0.0
    feedback_delay_s: float = 0.0
    jitter_s: float = 0.0  # uniform extra delay in [0, jitter_s], both directions
    command_corrupt: float = 0.0  # one byte flipped before decoding
    feedback_corrupt: float = 0.0
    seed: int = 1

    def __post_init__(self) -> None:
        for name in ("command_loss", "feedback_loss", "command_corrupt", "feedback_corrupt"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"LinkFaults.{name} = {v!r} is not a probability")
        for name in ("command_delay_s", "feedback_delay_s", "jitter_s"):
            v = getattr(self, name)
            if not 0.0 <= v <= 10.0:
                raise ConfigError(f"LinkFaults.{name} = {v!r} must be in [0, 10] s")


@dataclass(frozen=True)
class EmulatorConfig:
    host: str = "127.0.0.1"
    port: int = 0  # 0: chosen by the OS (read it from .address)
    reply_to: Address | None = None  # default: where the last valid command came from
    feedback_rate_hz: float = 250.0
    controller: ControllerParams = field(default_factory=ControllerParams)
    faults: LinkFaults = field(default_factory=LinkFaults)
    # Read the commands once per feedback slot (and whenever the truth is asked for), each
    # with its kernel receive time, instead of waking for every datagram: the same
    # physics, feedback and statistics (every command takes effect at its arrival), half
    # the wake-ups. The emulated cell sets it; the benchmark's emulator (which measures the
    # moment ``recvfrom`` returns) keeps waking.
    read_at_cycle: bool = False

    def __post_init__(self) -> None:
        if not 1.0 <= self.feedback_rate_hz <= 2000.0:
            raise ConfigError(f"feedback_rate_hz {self.feedback_rate_hz} must be in 1..2000")
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"port {self.port} is not a UDP port")


@dataclass(frozen=True, slots=True)
class PlatformTruth:
    """The emulated platform as it physically is (no noise), at ``stamp_ns``."""

    stamp_ns: int
    state: StewartState
    faults: int
    lengths_m: Joints6
    speeds_mps: Joints6
    p_PD_m: Vec3
    R_PD: tuple[Vec3, Vec3, Vec3]
    rpy_PD_rad: Vec3
    fk_valid: bool


@dataclass(frozen=True, slots=True)
class EmulatorStats:
    rx_datagrams: int
    rx_errors: int
    rx_stale: int
    rx_foreign: int
    accepted: int
    dropped_commands: int  # by injected loss
    corrupted_commands: int
    tx_feedback: int
    dropped_feedback: int
    corrupted_feedback: int
    engages: int
    watchdog_trips: int
    limit_clamps: int
    limit_violations: int  # audited stream samples beyond a limit
    last_violation: str
    arrival_rate_hz: float
    arrival_jitter_us_p99: float
    latency_us: tuple[float, ...]  # receipt − command timestamp, per accepted command (one host)


class StewartEmulator:
    """A Stewart platform controller on UDP (see the module docstring)."""

    def __init__(
        self, config: EmulatorConfig | None = None, clock: Callable[[], int] = time.monotonic_ns
    ) -> None:
        self.config = config or EmulatorConfig()
        self._clock = clock
        self._lock = threading.Lock()
        self.core = StewartControllerCore(self.config.controller)
        self._faults = self.config.faults
        self._rng = random.Random(self._faults.seed)
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._host: DeviceHost | None = None
        self._stop = threading.Event()
        self._period_ns = round(1e9 / self.config.feedback_rate_hz)
        self._next_fb = 0
        self._state = LifecycleState.UNCONFIGURED
        self._peer: Address | None = None
        self._allowed: Address | None = None
        self._delayed_rx: list[tuple[int, int, bytes, Address]] = []
        self._delayed_tx: list[tuple[int, int, bytes]] = []
        self._last_read_ns = 0
        self._reader: rxstamp.StampedReader | None = None
        self._n = 0
        _fk.warm_up()
        self._fk = PlatformFk(self.config.controller.geometry)
        self._fk_seeded = False
        self._fk_cache: tuple[tuple[float, ...], Vec3, tuple[Vec3, Vec3, Vec3], Vec3, bool] | None
        self._fk_cache = None
        self.error: BaseException | None = None
        # Called from the controller thread with (what, value) when the platform's state or
        # its legs' motion change (the emulated cell's event log); must be quick.
        self.observer: Callable[[str, str], None] | None = None
        self._observed: tuple[str, str] = ("", "")
        # Set before activate(): the first feedback slot (the phase of the controller's
        # clock; the emulated cell staggers its devices' clocks). None: one period on.
        self.cycle_origin_ns: int | None = None
        self._c = {
            "foreign": 0,
            "drop_cmd": 0,
            "corrupt_cmd": 0,
            "drop_fb": 0,
            "corrupt_fb": 0,
        }

    # ------------------------------------------------------------------ lifecycle
    @property
    def state(self) -> LifecycleState:
        return self._state

    @property
    def address(self) -> Address:
        if self._sock is None:
            raise ConfigError("emulator not configured: no socket yet")
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def configure(self) -> None:
        if self._state != LifecycleState.UNCONFIGURED:
            return
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.config.host, self.config.port))
        except OSError as exc:
            sock.close()
            raise ConfigError(f"cannot bind {self.config.host}:{self.config.port}: {exc}") from exc
        sock.setblocking(False)
        if self.config.read_at_cycle:
            rxstamp.enable(sock)
        self._sock = sock
        self._last_read_ns = self._clock()
        self._state = LifecycleState.INACTIVE

    def activate(self, host: DeviceHost | None = None) -> None:
        """Serve: on a thread of its own, or on ``host``'s (which then runs its loop)."""
        if self._state == LifecycleState.UNCONFIGURED:
            self.configure()
        if self._state == LifecycleState.ACTIVE:
            return
        if self._state != LifecycleState.INACTIVE:
            raise ConfigError(f"cannot activate from {self._state.name}")
        self._stop.clear()
        self._host = host
        self._state = LifecycleState.ACTIVE
        if host is None:
            self._thread = threading.Thread(target=self._run, name="stewart-emulator", daemon=True)
            self._thread.start()

    def deactivate(self) -> None:
        """Stop serving (idempotent, never raises)."""
        self._stop.set()
        host, self._host = self._host, None
        if host is not None:
            host.detach(self)
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=2.0)
        self._thread = None
        if self._state == LifecycleState.ACTIVE:
            self._state = LifecycleState.INACTIVE

    def close(self) -> None:
        self.deactivate()
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
            self._sock = None
        self._state = LifecycleState.CLOSED

    def start(self) -> Address:
        self.activate()
        return self.address

    def stop(self) -> None:
        self.close()

    def __enter__(self) -> StewartEmulator:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ API
    def set_link_faults(self, faults: LinkFaults) -> None:
        with self._lock:
            self._faults = faults
            self._rng = random.Random(faults.seed)

    @property
    def link_faults(self) -> LinkFaults:
        return self._faults

    def set_actuator_fault(self, leg: int | None) -> None:
        with self._lock:
            self.core.set_actuator_fault(leg)

    def allow_only(self, peer: Address | None) -> None:
        """Accept commands only from ``peer`` (None: from anyone)."""
        with self._lock:
            self._allowed = peer

    def measured_lengths(self) -> Joints6:
        with self._lock:
            now = self._clock()
            self._catch_up(now)
            self.core.advance(now)
            return self.core.measured_lengths()

    def platform_state(self) -> StewartState:
        with self._lock:
            return self.core.state

    def truth(self) -> PlatformTruth:
        """Lengths, speeds and the deck pose solved from them (warm-started FK).

        The pose is solved again only when the lengths have changed since the last call
        (a platform at rest, or between two physics steps, is not re-solved: the warm-
        started solve would return the same pose)."""
        with self._lock:
            now = self._clock()
            self._catch_up(now)
            self.core.advance(now)
            legs = self.core.legs
            lengths = tuple(legs.lengths_m)
            speeds = tuple(legs.speeds_mps)
            state, faults = self.core.state, self.core.faults
            cached = self._fk_cache
            if cached is None or cached[0] != lengths:
                fk = self._fk
                converged, _residual = fk.solve(lengths, seeded=self._fk_seeded)
                if not converged and self._fk_seeded:
                    converged, _residual = fk.solve(lengths, seeded=False)
                self._fk_seeded = converged
                v = fk.pose.tolist()
                R = ((v[3], v[4], v[5]), (v[6], v[7], v[8]), (v[9], v[10], v[11]))
                pitch = math.asin(max(-1.0, min(1.0, -v[9])))
                rpy = (math.atan2(v[10], v[11]), pitch, math.atan2(v[6], v[3]))
                cached = self._fk_cache = (lengths, (v[0], v[1], v[2]), R, rpy, converged)
        _, p, R, rpy, converged = cached
        return PlatformTruth(
            stamp_ns=now,
            state=state,
            faults=faults,
            lengths_m=lengths,  # type: ignore[arg-type]  # six, from the six legs
            speeds_mps=speeds,  # type: ignore[arg-type]
            p_PD_m=p,
            R_PD=R,
            rpy_PD_rad=rpy,
            fk_valid=converged,
        )

    def stats(self) -> EmulatorStats:
        with self._lock:
            c = self.core.counters
            return EmulatorStats(
                rx_datagrams=c.rx_datagrams,
                rx_errors=c.rx_errors,
                rx_stale=c.rx_stale,
                rx_foreign=self._c["foreign"],
                accepted=c.accepted,
                dropped_commands=self._c["drop_cmd"],
                corrupted_commands=self._c["corrupt_cmd"],
                tx_feedback=c.tx_feedback,
                dropped_feedback=self._c["drop_fb"],
                corrupted_feedback=self._c["corrupt_fb"],
                engages=c.engages,
                watchdog_trips=c.watchdog_trips,
                limit_clamps=c.limit_clamps,
                limit_violations=self.core.audit.violations,
                last_violation=self.core.audit.last_violation,
                arrival_rate_hz=self.core.arrivals.rate_hz,
                arrival_jitter_us_p99=self.core.arrivals.jitter_us_p99,
                latency_us=tuple((rx - stamp) / 1e3 for _seq, stamp, rx in self.core.rx_log),
            )

    def rx_log(self) -> list[tuple[int, int, int]]:
        """``(sequence, sender's timestamp ns, receipt ns)`` of the accepted commands."""
        with self._lock:
            return list(self.core.rx_log)

    def reconfigure_controller(self, **changes: object) -> None:
        """Replace controller parameters in place (tests: e.g. ``watchdog_s``)."""
        with self._lock:
            self.core.p = replace(self.core.p, **changes)  # type: ignore[arg-type]

    # ------------------------------------------------------------------ the thread
    def _run(self) -> None:
        try:
            self._serve()
        except BaseException as exc:  # reported through .error, never silently
            self.error = exc
            raise

    # --- the loop: its own thread, or a host's (sim_backends.cell.host) ----------------------
    name = "Stewart controller"

    def clock_start(self) -> None:
        """The feedback clock: the first slot one period on, or at ``cycle_origin_ns``."""
        self._period_ns = round(1e9 / self.config.feedback_rate_hz)
        origin = self.cycle_origin_ns
        self._next_fb = self._clock() + self._period_ns if origin is None else origin

    def _next_wake(self) -> int:
        wake = self._next_fb
        if self._delayed_rx and not self.config.read_at_cycle:
            wake = min(wake, self._delayed_rx[0][0])
        if self._delayed_tx:
            wake = min(wake, self._delayed_tx[0][0])
        return wake

    def _work(self) -> None:
        """Everything due now: commands (read at cycle), delayed ones, the feedback slot."""
        now = self._clock()
        with self._lock:
            if self.config.read_at_cycle:
                self._catch_up(now)
            while self._delayed_rx and self._delayed_rx[0][0] <= now:
                t, _n, data, src = heapq.heappop(self._delayed_rx)
                self._deliver(data, src, t)
            if now >= self._next_fb:
                self._emit(now)
                period_ns = self._period_ns
                self._next_fb += period_ns
                if self._next_fb <= now:  # missed slots: skip them, keep the grid
                    self._next_fb += ((now - self._next_fb) // period_ns + 1) * period_ns
            else:
                self.core.advance(now)
            tx = []
            while self._delayed_tx and self._delayed_tx[0][0] <= now:
                tx.append(heapq.heappop(self._delayed_tx)[2])
        for data in tx:
            self._send(data)
        if self.observer is not None:
            self._observe(self.observer)

    def run_due(self) -> int:
        self._work()
        return self._next_wake()

    def watched(self) -> list[socket.socket]:
        return [] if self.config.read_at_cycle or self._sock is None else [self._sock]

    def on_readable(self) -> None:
        if self._sock is not None:
            self._drain(self._sock)

    def fail(self, exc: BaseException) -> None:
        self.error = exc
        log.error("emulated Stewart controller thread died: %r", exc, exc_info=exc)

    def _serve(self) -> None:
        sock = self._sock
        assert sock is not None
        self.clock_start()
        watch = self.watched()
        while not self._stop.is_set():
            timeout = max(0.0, min((self._next_wake() - self._clock()) * 1e-9, 0.05))
            readable, _, _ = select.select(watch, [], [], timeout)
            if readable:
                self._drain(sock)
            self._work()

    def _catch_up(self, now: int) -> None:
        """``read_at_cycle``: take in every command received up to ``now``, each at its own
        arrival time, in order (the lock is held). Otherwise nothing: the thread wakes."""
        sock = self._sock
        if not self.config.read_at_cycle or sock is None:
            return
        since, self._last_read_ns = self._last_read_ns, now
        reader = self._reader
        if reader is None or reader.sock is not sock:
            reader = self._reader = rxstamp.StampedReader(sock)
        while True:
            got = reader.read(2048, self._clock, since)
            if got is None:
                break
            self._accept(*got, queue_all=True)
        while self._delayed_rx and self._delayed_rx[0][0] <= now:
            t, _n, data, src = heapq.heappop(self._delayed_rx)
            self._deliver(data, src, t)

    def _observe(self, obs: Callable[[str, str], None]) -> None:
        """Tell the observer what changed: ``stewart`` (its state), ``stewart legs``."""
        core = self.core
        speed = max(abs(v) for v in core.legs.speeds_mps)
        now = (core.state.name, "at_rest" if speed < REST_SPEED else "moving")
        last = self._observed
        if now == last:
            return
        self._observed = now
        try:
            for what, value, before in zip(("stewart", "stewart legs"), now, last, strict=True):
                if value != before:
                    obs(what, value)
        except Exception:  # an observer's bug must not stop the controller
            log.exception("emulated Stewart controller: observer failed")

    def _drain(self, sock: socket.socket) -> None:
        while True:
            try:
                data, src = sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ICMP port unreachable from a gone peer: nothing to read
            rx_ns = self._clock()
            with self._lock:
                self._accept(data, (str(src[0]), int(src[1])), rx_ns, queue_all=False)

    def _accept(self, data: bytes, src_addr: Address, rx_ns: int, queue_all: bool) -> None:
        """One datagram in (lock held): the link's faults, then delivered or delayed.
        ``queue_all``: even an undelayed one goes through the queue (in arrival order)."""
        if self._allowed is not None and src_addr != self._allowed:
            self._c["foreign"] += 1
            return
        f = self._faults
        if f.command_loss and self._rng.random() < f.command_loss:
            self._c["drop_cmd"] += 1
            return
        if f.command_corrupt and self._rng.random() < f.command_corrupt:
            data = self._corrupt(data)
            self._c["corrupt_cmd"] += 1
        jitter = self._rng.uniform(0.0, f.jitter_s) if f.jitter_s else 0.0
        delay = f.command_delay_s + jitter
        if delay > 0.0 or queue_all:
            self._n += 1
            heapq.heappush(self._delayed_rx, (rx_ns + round(delay * 1e9), self._n, data, src_addr))
        else:
            self._deliver(data, src_addr, rx_ns)

    def _deliver(self, data: bytes, src: Address, rx_ns: int) -> None:
        if self.core.on_datagram(data, rx_ns) is not None:
            self._peer = src

    def _emit(self, now: int) -> None:
        dest = self.config.reply_to or self._peer
        if dest is None:
            self.core.advance(now)
            return
        data = self.core.feedback(now)
        f = self._faults
        if f.feedback_loss and self._rng.random() < f.feedback_loss:
            self._c["drop_fb"] += 1
            return
        if f.feedback_corrupt and self._rng.random() < f.feedback_corrupt:
            data = self._corrupt(data)
            self._c["corrupt_fb"] += 1
        delay = f.feedback_delay_s + (self._rng.uniform(0, f.jitter_s) if f.jitter_s else 0.0)
        self._n += 1
        heapq.heappush(self._delayed_tx, (now + round(delay * 1e9), self._n, data))

    def _corrupt(self, data: bytes) -> bytes:
        if not data:
            return data
        raw = bytearray(data)
        raw[self._rng.randrange(len(raw))] ^= 1 << self._rng.randrange(8)
        return bytes(raw)

    def _send(self, data: bytes) -> None:
        dest = self.config.reply_to or self._peer
        sock = self._sock
        if dest is None or sock is None:
            return
        with contextlib.suppress(OSError):  # a peer that went away: the next one may come
            sock.sendto(data, dest)
