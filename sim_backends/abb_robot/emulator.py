"""An emulated ABB robot controller on EGM's real wire protocol: a UDP client for any sensor.

It plays what IRC5/OmniCore (or RobotStudio's virtual controller) does in an
EGM session, over a real socket:

* sends an ``EgmRobot`` every ``sample_rate`` × 4 ms (``cycle_s``: 4 ms, 4.032 ms
  on real hardware) to the sensor's address, from one socket that also receives
  the sensor's replies (the sensor answers to the source address);
* each cycle takes the newest ``EgmSensor`` received (no reply: the last
  reference stays), applies it after the dead time, and moves by EGM's motion
  law (:mod:`sim_backends.abb_robot.model`);
* reports motor, RAPID and MCI states; ends the motion on convergence after
  CondTime; raises event 41822 ("No data from the UdpUc device") after
  CommTimeout without sensor data; restarts seqno per session;
* injects every fault class an EGM sensor must survive (listed in :mod:`.faults`).

Nothing here depends on the project's driver: any sensor-side client that
follows ABB's protocol (abb-robot-client's ``EGM`` class, abb_libegm) works.

Python API (the emulated cell reads the joints as the physical truth)::

    robot = EmulatedRobot(RobotEmulatorConfig(sensor_port=6510))
    robot.start()                # configure + activate: RAPID runs, EGM motion starts
    robot.joints()               # JointState: q (rad), track (m), speeds, reference
    robot.set_faults(FaultConfig(loss=0.01))
    robot.stop_rapid(); robot.start_rapid()   # a RAPID restart: new session, seqno from 0
    robot.stop()

Before the first sensor datagram the reference is the position at motion
start (the robot stands). A missed cycle deadline (the host stalled) is
counted (``overruns``) and no EgmRobot is sent for it, but the motion law
integrates every elapsed cycle (at most ``max_catch_up`` at once): a robot's
axes keep moving in real time whatever its controller's host does, and the
sensor head's emulated IMU must see positions consistent with the speeds.
"""

from __future__ import annotations

import contextlib
import heapq
import logging
import math
import os
import random
import select
import socket
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import IntEnum
from typing import TYPE_CHECKING, Literal, NamedTuple

from drivers.abb_egm import schema
from drivers.abb_egm.codec import Axes, EgmCodec, Pose, RobotDatagram, SensorDatagram
from drivers.abb_egm.limits import JointLimits
from drivers.abb_egm.schema import Profile
from hilmsg.errors import ConfigError, DecodeError
from hilmsg.frames import Joints6, Quat, Vec3
from hilmsg.lifecycle import LifecycleState
from hilmsg.robot import MciState, MotorState, RapidState
from sim_backends import rxstamp
from sim_backends.abb_robot.audit import CommandAudit
from sim_backends.abb_robot.faults import FaultConfig
from sim_backends.abb_robot.model import JointLaw, MotionParams, PoseLaw, pad, ramp_factor
from sim_backends.abb_robot.wire import JointCycleEncoder, RobotEncoder, SensorDecoder

if TYPE_CHECKING:
    from sim_backends.cell.host import DeviceHost

log = logging.getLogger("hilgw.emulate.robot")

UINT32 = 2**32
REST_SPEED = 1e-3  # rad/s or m/s: slower than this on every axis is at rest (observer)
_ZERO7 = (0.0,) * 7
Vector = tuple[float, ...]
ForwardKinematics = Callable[[Joints6], tuple[Vec3, Quat]]


class SessionState(IntEnum):
    DISCONNECTED = 0
    CONNECTED = 1
    RUNNING = 2


@dataclass(frozen=True)
class RobotEmulatorConfig:
    sensor_host: str = "127.0.0.1"
    sensor_port: int = 6510  # the UdpUc device's remote port
    bind_host: str = "127.0.0.1"
    bind_port: int = 0  # the controller's own source port (0: the OS picks)
    cycle_s: float = 0.004  # one EGM cycle (4.032 ms on real hardware)
    sample_rate: int = 1  # \SampleRate, in cycles
    mode: Literal["joint", "pose"] = "joint"
    profile: Profile = Profile.RW_7_16
    has_track: bool = True
    # The track's own motion task (MultiMove, its own UdpUc device): the session carries
    # the track alone, externalJoints[0] in mm both ways, no robot joints. The arm's
    # six joints stay where they are in this controller's model (another session moves them).
    track_only: bool = False
    name: str = "robot"  # what the observer hears this session's changes as ("track": ...)
    motion: MotionParams = field(default_factory=MotionParams)
    limits: JointLimits = field(default_factory=JointLimits)  # the robot's own (hard) limits
    # A5 at 30° keeps the wrist away from its singularity.
    initial_joints_rad: Joints6 = (0.0, 0.0, 0.0, 0.0, math.radians(30.0), 0.0)
    initial_track_m: float = 1.0
    initial_p_m: Vec3 = (1.5, 0.0, 1.8)  # pose mode: tool position in the base frame
    initial_quat: Quat = (0.0, 0.0, 1.0, 0.0)  # pose mode: tool z pointing down
    auto_start: bool = True  # RAPID runs and EGMRunJoint starts on activate()
    rerun_after_s: float | None = None  # the RAPID loop re-runs EGMRun… after a motion ends
    latency_samples: int = 200_000
    # Busy-wait up to this long for the reply after each datagram, so a reply is stamped the
    # moment it lands rather than when this thread wakes (the benchmark's instrument).
    reply_spin_s: float = 0.0
    # SCHED_FIFO priority of the controller thread (0: normal). A real controller is a
    # real-time system; the benchmark's instrument should not wait behind other processes.
    rt_priority: int = 0
    # Read the sensor's datagrams at the controller's cycle (and before each send), each with
    # its kernel receive time, instead of waking for every one: the same motion (a reference
    # applies at its arrival + dead time, after the next cycle anyway), timeouts, reply
    # statistics and bytes on the wire, half the wake-ups. The emulated cell sets it.
    read_at_cycle: bool = False
    # Audit every received joint command against these limits (the driver's; None: off).
    audit_limits: JointLimits | None = None
    audit_guard_slack: float = 2.0

    def __post_init__(self) -> None:
        if not 0.001 <= self.cycle_s <= 0.1:
            raise ConfigError(f"cycle_s {self.cycle_s}: 0.001..0.1 s")
        if not 1 <= self.sample_rate <= 100:
            raise ConfigError(f"sample_rate {self.sample_rate}: 1..100")
        if self.mode not in ("joint", "pose"):
            raise ConfigError(f"mode {self.mode!r}: 'joint' or 'pose'")
        if self.track_only and (self.mode != "joint" or not self.has_track):
            raise ConfigError("a track-only EGM session is a joint-mode session with a track")
        for host in (self.sensor_host, self.bind_host):
            try:
                socket.inet_aton(host)
            except OSError as exc:
                raise ConfigError(f"{host!r} is not an IPv4 address") from exc

    @property
    def period_s(self) -> float:
        return self.cycle_s * self.sample_rate


class JointState(NamedTuple):
    """The emulated robot's physical state (SI), newest cycle (a tuple: made every cycle,
    read by the sensor head's truth)."""

    stamp_ns: int
    q_rad: Joints6
    track_m: float
    qd_rad_s: Joints6
    track_speed_mps: float
    q_ref_rad: Joints6  # the reference the motion law follows (after dead time)
    track_ref_m: float
    p_m: Vec3 | None = None  # tool pose (pose mode, or joint mode with a kinematics hook)
    quat: Quat | None = None


@dataclass(frozen=True, slots=True)
class EmulatorStatus:
    stamp_ns: int
    session: int
    seqno: int  # the next robot seqno
    state: SessionState
    motor: MotorState
    mci: MciState
    rapid: RapidState
    convergence_met: bool
    motion_index: int
    sent: int  # robot datagrams put on the wire (each copy counted)
    dropped: int  # robot datagrams dropped by injected loss
    sensor_rx: int  # sensor datagrams received
    sensor_bad: int  # ... that did not decode
    sensor_dropped: int  # ... dropped by injected loss
    replies: int  # robot datagrams answered before the next one
    missed_replies: int  # robot datagrams with no answer before the next one
    sensor_seq_steps: dict[int, int]  # seqno step between consecutive sensor datagrams → count
    first_sensor_seqno: int | None  # of the current session
    overruns: int
    events: tuple[str, ...]


# EmulatorStatus's scalars, in its field order (see _publish).
_StatusRaw = tuple[
    int, int, int, SessionState, MotorState, MciState, RapidState, bool, int,
    int, int, int, int, int, int, int, int | None, int,
]  # fmt: skip


@dataclass(order=True)
class _Send:
    at_ns: int
    order: int
    data: bytes = field(compare=False)
    primary: bool = field(compare=False)
    foreign: bool = field(compare=False, default=False)


class EmulatedRobot:
    """The emulated controller. Lifecycle: configure → activate → deactivate → close."""

    def __init__(
        self,
        config: RobotEmulatorConfig | None = None,
        faults: FaultConfig | None = None,
        fk: ForwardKinematics | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        wall_clock: Callable[[], int] = time.time_ns,
    ) -> None:
        self.config = cfg = config or RobotEmulatorConfig()
        self._faults = faults or FaultConfig()
        self._rng = random.Random(self._faults.seed)
        self._fk = fk
        self.clock = clock
        self.wall_clock = wall_clock
        self._codec = EgmCodec(linear_external=(True,) if cfg.has_track else ())
        self._sensor_codec = EgmCodec(linear_external=(True,) if cfg.has_track else ())
        # The codec's bytes and datagrams, written and read without protobuf's objects.
        self._encoder = RobotEncoder(self._codec)
        self._sensor_decoder = SensorDecoder(self._sensor_codec)
        self._cycle_encoder: JointCycleEncoder | None = None
        self._law: JointLaw | PoseLaw
        self._joint_mode = cfg.mode == "joint"
        self._law = (
            JointLaw(cfg.motion, cfg.limits)
            if cfg.mode == "joint"
            else PoseLaw(cfg.motion, cfg.limits)
        )
        self._state = LifecycleState.UNCONFIGURED
        self._sock: socket.socket | None = None
        self._foreign_sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._host: DeviceHost | None = None
        self._stop = threading.Event()
        self._commands: deque[Callable[[int], None]] = deque()
        self._period_ns = int(cfg.period_s * 1e9)
        self._next_ns = 0
        self._t0_ns = 0
        # Physical state.
        self._joints: Joints6 = cfg.initial_joints_rad
        if cfg.mode == "joint":
            self._x: Vector = (*cfg.initial_joints_rad, cfg.initial_track_m)
        else:
            p, q = (cfg.initial_p_m, cfg.initial_quat)
            if fk is not None:
                p, q = fk(cfg.initial_joints_rad)
            self._x = (*p, *q, cfg.initial_track_m)
        self._v: Vector = (0.0,) * 7
        self._ref: Vector = self._x
        self._v_ref: Vector = (0.0,) * 7
        self._pending: deque[tuple[int, Vector, Vector]] = deque()
        # Controller state.
        self._session = 0
        self._seqno = 0
        self._sess = SessionState.DISCONNECTED
        self._motor = MotorState.ON
        self._mci = MciState.STOPPED
        self._rapid = RapidState.STOPPED
        self._conv_met = False
        self._conv_s = 0.0
        self._motion_index = 0
        self._motion_t0 = 0
        self._motion_end_ns: int | None = None
        self._last_sensor_ns: int | None = None
        self._silent_until = 0
        self._events: list[str] = []
        # Link bookkeeping.
        self._sends: list[_Send] = []
        self._send_order = 0
        self._held_back: _Send | None = None
        self._burst_left = 0
        self._awaiting = False
        self._last_send_ns = 0
        self._prev_send_ns = 0  # the primary datagram before the last
        self._missed_at_send = False  # the last send counted the one before as missed
        self._last_read_ns = 0
        self._reader: rxstamp.StampedReader | None = None
        self._latency: deque[int] = deque(maxlen=cfg.latency_samples)
        # Every key there from the start: a missing one goes through Counter.__missing__.
        self._counts = Counter[str](
            dict.fromkeys(
                ("sent", "dropped", "sensor_rx", "sensor_bad", "sensor_dropped", "replies",
                 "missed", "overruns", "send_errors"),
                0,
            )
        )  # fmt: skip
        self._seq_steps = Counter[int]()
        self._last_sensor_seqno: int | None = None
        self._first_sensor_seqno: int | None = None
        self._snapshot: JointState | None = None
        self._status_raw: _StatusRaw | None = None
        # Called from the controller thread with (what, value) when the robot's motion or
        # MCI state changes (the emulated cell's event log); must be quick and not block.
        self.observer: Callable[[str, str], None] | None = None
        self._observed: tuple[str, str] = ("", "")
        # Set before activate(): the first cycle's time (the phase of the controller's
        # clock; the emulated cell staggers its devices' clocks). None: at once.
        self.cycle_origin_ns: int | None = None
        self.error: BaseException | None = None
        self.audit: CommandAudit | None = None
        if cfg.audit_limits is not None and cfg.mode == "joint":
            self.audit = CommandAudit(
                cfg.audit_limits,
                cfg.period_s,
                cfg.audit_guard_slack,
                cfg.has_track,
                track_only=cfg.track_only,
            )
        if cfg.mode == "joint" and fk is None and self.audit is None:
            # The datagram written straight from the state (the same bytes, see wire.py).
            self._cycle_encoder = JointCycleEncoder(
                self._encoder, cfg.profile, cfg.has_track, track_only=cfg.track_only
            )
        self._publish()

    # --- lifecycle ---------------------------------------------------------------------------
    @property
    def state(self) -> LifecycleState:
        return self._state

    def configure(self) -> None:
        if self._state is not LifecycleState.UNCONFIGURED:
            raise ConfigError(f"configure() in state {self._state.name}")
        cfg = self.config
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((cfg.bind_host, cfg.bind_port))
        except OSError as exc:
            sock.close()
            raise ConfigError(f"cannot bind UDP {cfg.bind_host}:{cfg.bind_port}: {exc}") from exc
        sock.setblocking(False)
        if cfg.read_at_cycle:
            rxstamp.enable(sock)
        self._sock = sock
        self._foreign_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._foreign_sock.bind((cfg.bind_host, 0))
        self._state = LifecycleState.INACTIVE

    def activate(self, host: DeviceHost | None = None) -> None:
        """Run: on a thread of its own, or on ``host``'s (which then runs its loop)."""
        if self._state is not LifecycleState.INACTIVE:
            raise ConfigError(f"activate() in state {self._state.name}")
        self._stop.clear()
        self._t0_ns = self.clock()
        if self.config.auto_start:
            self._commands.append(self._do_start_rapid)
        self._host = host
        if host is None:
            self._thread = threading.Thread(target=self._run, name="egm-robot", daemon=True)
            self._thread.start()
        self._state = LifecycleState.ACTIVE

    def deactivate(self) -> None:
        """Stop sending (the controller disconnects). Idempotent, never raises."""
        self._stop.set()
        host, self._host = self._host, None
        if host is not None:
            host.detach(self)
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(2.0)
        self._sess = SessionState.DISCONNECTED
        if self._state is LifecycleState.ACTIVE:
            self._state = LifecycleState.INACTIVE
        self._publish()

    def close(self) -> None:
        self.deactivate()
        for s in (self._sock, self._foreign_sock):
            if s is not None:
                with contextlib.suppress(OSError):
                    s.close()
        self._sock = self._foreign_sock = None
        self._state = LifecycleState.CLOSED

    def start(self) -> EmulatedRobot:
        """configure() and activate() in one call."""
        if self._state is LifecycleState.UNCONFIGURED:
            self.configure()
        self.activate()
        return self

    def stop(self) -> None:
        self.close()

    def __enter__(self) -> EmulatedRobot:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # --- API (any thread) --------------------------------------------------------------------
    @property
    def address(self) -> tuple[str, int]:
        """The controller's own UDP address (the source of every EgmRobot)."""
        if self._sock is None:
            return (self.config.bind_host, self.config.bind_port)
        host, port = self._sock.getsockname()[:2]
        return (str(host), int(port))

    @property
    def foreign_address(self) -> tuple[str, int] | None:
        if self._foreign_sock is None:
            return None
        host, port = self._foreign_sock.getsockname()[:2]
        return (str(host), int(port))

    def joints(self) -> JointState:
        snap = self._snapshot
        assert snap is not None
        return snap

    def status(self) -> EmulatorStatus:
        raw = self._status_raw
        assert raw is not None
        (now, session, seqno, sess, motor, mci, rapid, conv, motion_index, sent, dropped,
         sensor_rx, sensor_bad, sensor_dropped, replies, missed, first, overruns) = raw  # fmt: skip
        return EmulatorStatus(
            stamp_ns=now,
            session=session,
            seqno=seqno,
            state=sess,
            motor=motor,
            mci=mci,
            rapid=rapid,
            convergence_met=conv,
            motion_index=motion_index,
            sent=sent,
            dropped=dropped,
            sensor_rx=sensor_rx,
            sensor_bad=sensor_bad,
            sensor_dropped=sensor_dropped,
            replies=replies,
            missed_replies=missed,
            sensor_seq_steps=dict(self._seq_steps),
            first_sensor_seqno=first,
            overruns=overruns,
            events=tuple(self._events),
        )

    @property
    def faults(self) -> FaultConfig:
        return self._faults

    def set_faults(self, faults: FaultConfig) -> None:
        def apply(_now: int) -> None:
            if faults.seed != self._faults.seed:
                self._rng.seed(faults.seed)
            self._faults = faults

        self._commands.append(apply)

    def update_faults(self, **changes: object) -> None:
        self.set_faults(replace(self._faults, **changes))  # type: ignore[arg-type]

    def start_rapid(self) -> None:
        """Start the RAPID program from the top: a new EGM session (seqno restarts)."""
        self._commands.append(self._do_start_rapid)

    def stop_rapid(self) -> None:
        """Stop RAPID: the motion stops, the session stays CONNECTED (datagrams continue)."""
        self._commands.append(self._do_stop_rapid)

    def run_motion(self) -> None:
        """EGMRunJoint again (after a motion ended) within the same session."""
        self._commands.append(self._do_run)

    def motors_off(self) -> None:
        def off(now: int) -> None:
            self._motor = MotorState.OFF
            self._stop_motion(now, MciState.STOPPED, "motors off")
            self._rapid = RapidState.STOPPED

        self._commands.append(off)

    def motors_on(self) -> None:
        def on(_now: int) -> None:
            self._motor = MotorState.ON

        self._commands.append(on)

    def mci_error(self) -> None:
        def err(now: int) -> None:
            self._stop_motion(now, MciState.ERROR, "MCI error (injected)")
            self._rapid = RapidState.STOPPED

        self._commands.append(err)

    def silence(self, duration_s: float) -> None:
        """The robot sends nothing for ``duration_s`` (its motion goes on)."""

        def mute(now: int) -> None:
            self._silent_until = now + int(duration_s * 1e9)

        self._commands.append(mute)

    def reply_latencies_ns(self) -> list[int]:
        """Robot datagram out → first sensor datagram back, per answered cycle (ns)."""
        return list(self._latency)

    def clear_latencies(self) -> None:
        def clear(_now: int) -> None:
            self._latency.clear()
            self._counts["replies"] = 0
            self._counts["missed"] = 0

        self._commands.append(clear)

    # --- the controller thread ---------------------------------------------------------------
    # --- the loop: its own thread, or a host's (sim_backends.cell.host) ----------------------
    name = "robot"

    def clock_start(self) -> None:
        """The controller's clock: its first cycle now, or at ``cycle_origin_ns``."""
        self._period_ns = int(self.config.period_s * 1e9)
        origin = self.cycle_origin_ns
        self._next_ns = self.clock() if origin is None else origin
        self._last_read_ns = self._next_ns

    def run_due(self) -> int:
        """The cycle if it is due, the sends that are; the time of the next of either.

        read_at_cycle: the sensor's datagrams are read before each cycle and each send
        (so a reply counts against the datagram it answered, as when woken for it)."""
        sock = self._sock
        assert sock is not None
        at_cycle = self.config.read_at_cycle
        now = self.clock()
        if now >= self._next_ns:
            if at_cycle:
                self._receive_stamped(sock)
            period_ns = self._period_ns
            missed = (now - self._next_ns) // period_ns  # the host stalled: slots missed
            if missed:
                self._counts["overruns"] += missed
            self._cycle(now, 1 + min(missed, self.max_catch_up))
            self._next_ns += (missed + 1) * period_ns
        now = self.clock()
        while self._sends and self._sends[0].at_ns <= now:
            if at_cycle:
                self._receive_stamped(sock)
            self._transmit(heapq.heappop(self._sends))
            now = self.clock()
        return self._next_ns if not self._sends else min(self._next_ns, self._sends[0].at_ns)

    def watched(self) -> list[socket.socket]:
        return [] if self.config.read_at_cycle or self._sock is None else [self._sock]

    def on_readable(self) -> None:
        if self._sock is not None:
            self._receive(self._sock)

    def fail(self, exc: BaseException) -> None:
        self.error = exc
        log.error("emulated robot thread died: %r", exc, exc_info=exc)

    def _run(self) -> None:
        sock = self._sock
        assert sock is not None
        if self.config.rt_priority > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.config.rt_priority))
            except (OSError, AttributeError) as exc:
                log.warning("emulated robot: SCHED_FIFO unavailable (%s); normal scheduling", exc)
        self.clock_start()
        watch = self.watched()
        try:
            while not self._stop.is_set():
                wake = self.run_due()
                timeout = max(0.0, (wake - self.clock()) * 1e-9)
                readable, _, _ = select.select(watch, [], [], timeout)
                if readable:
                    self._receive(sock)
        except BaseException as exc:
            self.fail(exc)

    def _receive(self, sock: socket.socket) -> None:
        while True:
            try:
                data, _addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable from a sensor that is not there
                return
            self._on_sensor(data, self.clock())

    def _receive_stamped(self, sock: socket.socket) -> None:
        """``read_at_cycle``: every sensor datagram waiting, each at its kernel receive time."""
        since, self._last_read_ns = self._last_read_ns, self.clock()
        reader = self._reader
        if reader is None or reader.sock is not sock:
            reader = self._reader = rxstamp.StampedReader(sock)
        while True:
            got = reader.read(65536, self.clock, since)
            if got is None:
                return
            self._on_sensor(got[0], got[2])

    def _on_sensor(self, data: bytes, rx_ns: int) -> None:
        f = self._faults
        self._counts["sensor_rx"] += 1
        if rx_ns < self._last_send_ns:
            # Read after the last send but in before it (kernel stamp, read at the cycle):
            # it answered the datagram before, as if taken in then (not the one just sent).
            if self._missed_at_send and self._counts["missed"] > 0:
                self._missed_at_send = False
                self._counts["missed"] -= 1
                self._latency.append(rx_ns - self._prev_send_ns)
                self._counts["replies"] += 1
        elif self._awaiting:
            self._awaiting = False
            self._latency.append(rx_ns - self._last_send_ns)
            self._counts["replies"] += 1
        if f.sensor_loss and self._rng.random() < f.sensor_loss:
            self._counts["sensor_dropped"] += 1
            return
        try:
            dg = self._sensor_decoder.decode(data)
        except DecodeError:
            self._counts["sensor_bad"] += 1
            return
        self._note_sensor_seqno(dg.seqno)
        if self.audit is not None:
            self.audit.add(dg, rx_ns)
        apply_ns = rx_ns + int(self.config.motion.dead_time_s * 1e9)
        if f.jitter_in_s:
            apply_ns += int(self._rng.uniform(0.0, f.jitter_in_s) * 1e9)
        ref = self._reference(dg)
        if ref is not None:
            self._last_sensor_ns = rx_ns
            self._pending.append((apply_ns, *ref))

    def _note_sensor_seqno(self, seqno: int) -> None:
        if self._first_sensor_seqno is None:
            self._first_sensor_seqno = seqno
        elif self._last_sensor_seqno is not None:
            step = (seqno - self._last_sensor_seqno) % UINT32
            self._seq_steps[step if step < UINT32 // 2 else step - UINT32] += 1
        self._last_sensor_seqno = seqno

    def _reference(self, dg: SensorDatagram) -> tuple[Vector, Vector] | None:
        pl = dg.planned
        if pl is None:
            return None
        cur = self._ref
        if self.config.track_only:
            if not pl.external:
                return None
            se = dg.speed_external or ()
            return (*cur[:6], pl.external[0]), (0.0,) * 6 + (se[0] if se else 0.0,)
        if self.config.mode == "joint":
            j = pl.joints_rad
            if j is None:
                return None
            sj = dg.speed_joints_rad_s or ()
            se = dg.speed_external or ()
            ref: Vector
            if len(j) == 6 and len(sj) == 6:  # what a full reply has: nothing to complete
                ref = (*j, pl.external[0] if pl.external else cur[6])
                return ref, (*sj, se[0] if se else 0.0)
            ref = (*pad(j, 6, cur), pl.external[0] if pl.external else cur[6])
            v_ref = (*pad(sj, 6, (0.0,) * 6), se[0] if se else 0.0)
            return ref, v_ref
        pose = pl.pose
        if pose is None:
            return None
        quat = pose.quat
        if pose.euler_rad is not None:  # egm.md: Euler wins when both are sent
            quat = _quat_from_euler_zyx(pose.euler_rad)
        if quat is None:
            quat = (cur[3], cur[4], cur[5], cur[6])
        ref = (*pose.p_m, *quat, pl.external[0] if pl.external else cur[7])
        sc = dg.speed_cartesian or ()
        se = dg.speed_external or ()
        v_ref = (*pad(sc, 6, (0.0,) * 6), se[0] if se else 0.0)
        return ref, v_ref

    # --- one controller cycle ----------------------------------------------------------------
    max_catch_up = 25  # motion-law cycles integrated at once after a stall (100 ms at 4 ms)

    def _cycle(self, now: int, steps: int = 1) -> None:
        """One controller cycle at ``now``; the motion law integrates ``steps`` periods."""
        while self._commands:
            self._commands.popleft()(now)
        dt = self.config.period_s
        p = self.config.motion
        running = self._sess is SessionState.RUNNING and self._mci is MciState.RUNNING
        while self._pending and self._pending[0][0] <= now:
            _, ref, v_ref = self._pending.popleft()
            if running:
                self._ref, self._v_ref = ref, v_ref
        if running:
            last = self._last_sensor_ns if self._last_sensor_ns is not None else self._motion_t0
            if (now - last) * 1e-9 > p.comm_timeout_s:
                self._event(now, "41822 No data from the UdpUc device (CommTimeout)")
                self._stop_motion(now, MciState.ERROR, None)
                self._rapid = RapidState.STOPPED
                running = False
        if running:
            ramp = ramp_factor((now - self._motion_t0) * 1e-9, p.ramp_in_s)
            # Standing on its reference (no speed, none asked for), the joint law's step
            # returns its input: skip it.
            still = (
                self._joint_mode
                and self._x == self._ref
                and self._v == _ZERO7
                and self._v_ref == _ZERO7
            )
            for _ in range(0 if still else steps):
                self._x, self._v = self._law.step(
                    self._x, self._v, self._ref, self._v_ref, ramp, dt
                )
            if still or self._law.converged(self._x, self._ref):
                self._conv_s += steps * dt
            else:
                self._conv_s = 0.0
            premature = self._faults.premature_convergence_s
            if self._conv_s >= p.cond_time_s or (
                premature is not None and (now - self._motion_t0) * 1e-9 >= premature
            ):
                self._conv_met = True
                self._stop_motion(now, MciState.STOPPED, "motion ended: convergence (CondTime)")
        else:
            self._v = (0.0,) * 7
        rerun = self.config.rerun_after_s
        if (
            rerun is not None
            and self._mci is MciState.STOPPED
            and self._rapid is RapidState.RUNNING
            and self._motion_end_ns is not None
            and (now - self._motion_end_ns) * 1e-9 >= rerun
        ):
            self._do_run(now)
        if self._sess is not SessionState.DISCONNECTED and now >= self._silent_until:
            self._emit(now)
        elif self._sess is not SessionState.DISCONNECTED:
            self._seqno = (self._seqno + 1) % UINT32  # silent, the counter still runs
        self._publish(now)
        if self.observer is not None:
            self._observe(self._snapshot)  # type: ignore[arg-type]  # set by _publish

    def _do_start_rapid(self, now: int) -> None:
        self._session += 1
        self._seqno = self._faults.seqno_start
        self._sess = SessionState.CONNECTED
        self._rapid = RapidState.RUNNING
        self._first_sensor_seqno = None
        self._last_sensor_seqno = None
        if self.audit is not None:
            self.audit.reset()
        self._event(now, f"session {self._session}: RAPID started, EGM connected")
        if self._motor is MotorState.ON:
            self._do_run(now)

    def _do_run(self, now: int) -> None:
        if self._motor is not MotorState.ON or self._rapid is not RapidState.RUNNING:
            return
        if self._sess is SessionState.DISCONNECTED:
            return
        self._sess = SessionState.RUNNING
        self._mci = MciState.RUNNING
        self._conv_met = False
        self._conv_s = 0.0
        self._motion_index += 1
        self._motion_t0 = now
        self._motion_end_ns = None
        self._last_sensor_ns = None
        self._ref = self._x
        self._v_ref = (0.0,) * 7
        self._pending.clear()

    def _do_stop_rapid(self, now: int) -> None:
        self._stop_motion(now, MciState.STOPPED, "RAPID stopped")
        self._rapid = RapidState.STOPPED

    def _stop_motion(self, now: int, mci: MciState, why: str | None) -> None:
        if why:
            self._event(now, why)
        self._mci = mci
        self._v = (0.0,) * 7
        self._motion_end_ns = now
        if self._sess is SessionState.RUNNING:
            self._sess = SessionState.CONNECTED

    def _event(self, now: int, text: str) -> None:
        self._events.append(f"{(now - self._t0_ns) * 1e-9:9.3f} s  {text}")
        del self._events[:-100]
        log.info("emulated robot: %s", text)

    # --- the datagram ------------------------------------------------------------------------
    def _datagram(self, now: int) -> RobotDatagram:
        cfg = self.config
        f = self._faults
        wall = self.wall_clock()
        clock = (wall // 1_000_000_000, (wall // 1000) % 1_000_000)
        stamp = (wall // 1_000_000_000, wall % 1_000_000_000)
        x, ref = self._x, self._ref
        track: tuple[float, ...] | None = (x[-1],) if cfg.has_track else None
        track_ref: tuple[float, ...] | None = (ref[-1],) if cfg.has_track else None
        pose: Pose | None = None
        pose_ref: Pose | None = None
        joints: tuple[float, ...] | None
        joints_ref: tuple[float, ...] | None
        if cfg.track_only:
            joints = joints_ref = None
        elif cfg.mode == "joint":
            joints = x[:6]
            joints_ref = ref[:6]
            if self._fk is not None:
                p, q = self._fk(self._joints_of(x))
                pose = Pose(p, q)
        else:
            joints = joints_ref = self._joints
            pose = Pose((x[0], x[1], x[2]), (x[3], x[4], x[5], x[6]))
            pose_ref = Pose((ref[0], ref[1], ref[2]), (ref[3], ref[4], ref[5], ref[6]))
        if pose is not None and pose.quat and f.quat_flip and self._rng.random() < f.quat_flip:
            w, qx, qy, qz = pose.quat
            pose = Pose(pose.p_m, (-w, -qx, -qy, -qz))
        pose_pl = pose_ref if pose_ref is not None else pose
        big = f.oversize
        if big:  # every optional field filled: ~1.1 kB, beyond abb_libegm's 1024-byte buffer
            no_pose = Pose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
            pose = (pose or no_pose)._replace(euler_rad=(0.1, 0.2, 0.3))
            pose_pl = (pose_pl or no_pose)._replace(euler_rad=(0.1, 0.2, 0.3))
            track = (*(track or (0.0,)), 0.0, 0.0, 0.0, 0.0, 0.0)
            track_ref = (*(track_ref or (0.0,)), 0.0, 0.0, 0.0, 0.0, 0.0)
        fb = Axes(joints, track, pose, clock, stamp)
        if self.audit is not None and cfg.track_only:
            assert track is not None
            self.audit.reported((track[0],))
        elif self.audit is not None and track is not None:
            assert joints is not None
            self.audit.reported((*joints, track[0]))
        elif self.audit is not None:
            assert joints is not None
            self.audit.reported(tuple(joints))
        pl = Axes(joints_ref, track_ref, pose_pl, clock, stamp)
        speed = max(abs(v) / m for v, m in zip(self._v, self._law.speed_cap, strict=True))
        return RobotDatagram(
            seqno=self._seqno,
            tm_ms=((now - self._t0_ns) // 1_000_000) % UINT32,
            mtype=schema.MSGTYPE_DATA,
            feedback=fb,
            planned=pl,
            motor=self._motor,
            mci=self._mci,
            rapid=self._rapid,
            convergence_met=self._conv_met,
            utilization_pct=round(100.0 * min(1.0, speed), 3),
            move_index=self._motion_index,
            test_signals=(0.5,) * 6 if big else (),
            force=(0.0,) * 6,
            force_active=False,
            collision_triggered=False,
            collision_quota=(0.0,) * 6,
            rapid_dig=False,
            rapid_dnum=tuple(float(i) for i in range(40)) if big else (),
            torque_ref=(0.0,) * 6,
        )

    def _joints_of(self, x: Vector) -> Joints6:
        return (x[0], x[1], x[2], x[3], x[4], x[5])

    def _emit(self, now: int) -> None:
        f = self._faults
        rng = self._rng
        data = None
        fast = self._cycle_encoder
        if fast is not None and not f.oversize:
            v = self._v
            speed = (
                0.0
                if v == _ZERO7
                else max(abs(a) / m for a, m in zip(v, self._law.speed_cap, strict=True))
            )
            data = fast.encode(
                self._seqno,
                (now - self._t0_ns) // 1_000_000,
                self._x,
                self._ref,
                self.wall_clock(),
                self._motor,
                self._mci,
                self._rapid,
                self._conv_met,
                round(100.0 * min(1.0, speed), 3),
                self._motion_index,
            )
        if data is None:
            data = self._encoder.encode(self._datagram(now), self.config.profile)
        self._seqno = (self._seqno + 1) % UINT32
        data = self._mangle(data)
        # Extra datagrams of the cycle: random bytes, a copy from a foreign socket.
        if f.garbage and rng.random() < f.garbage:
            junk = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 600)))
            self._schedule(now, junk, primary=False)
        if f.foreign and rng.random() < f.foreign:
            self._schedule(now, data, primary=False, foreign=True)
        # Loss, bursts of loss.
        if self._burst_left > 0:
            self._burst_left -= 1
            self._counts["dropped"] += 1
            return
        if f.burst_prob and rng.random() < f.burst_prob and f.burst_len > 0:
            self._burst_left = f.burst_len - 1
            self._counts["dropped"] += 1
            return
        if f.loss and rng.random() < f.loss:
            self._counts["dropped"] += 1
            return
        at = now
        if f.jitter_out_s:
            at += int(rng.uniform(0.0, f.jitter_out_s) * 1e9)
        send = self._make_send(at, data, primary=True)
        # Reordering: hold this one back and release it after the next datagram.
        held, self._held_back = self._held_back, None
        if f.reorder and held is None and rng.random() < f.reorder:
            self._held_back = send
        else:
            heapq.heappush(self._sends, send)
            if held is not None:
                held.at_ns = max(held.at_ns, at) + 1
                held.order = self._next_order()
                heapq.heappush(self._sends, held)
        if f.duplicate and rng.random() < f.duplicate:
            self._schedule(at + 1, data, primary=False)

    def _mangle(self, data: bytes) -> bytes:
        f = self._faults
        rng = self._rng
        if f.unknown_fields:
            # Field 99 (varint 1) and field 15 (a length-delimited blob): a newer RobotWare.
            data = data + b"\x98\x06\x01" + b"\x7a\x03abc"
        needs_parse = (
            (f.missing_required and rng.random() < f.missing_required, "missing"),
            (f.nan and rng.random() < f.nan, "nan"),
            (f.wrong_joint_count and rng.random() < f.wrong_joint_count, "count"),
        )
        for hit, kind in needs_parse:
            if not hit:
                continue
            msg = schema.EgmRobotRW6() if self.config.profile.old_force else schema.EgmRobot()
            msg.ParseFromString(data)
            if kind == "missing":
                msg.motorState.ClearField("state")
            elif kind == "nan":
                msg.feedBack.joints.joints[rng.randrange(6)] = rng.choice(
                    (math.nan, math.inf, -math.inf)
                )
            else:
                del msg.feedBack.joints.joints[5]
            data = msg.SerializePartialToString()
        if f.truncate and rng.random() < f.truncate and len(data) > 2:
            data = data[: rng.randint(1, len(data) - 1)]
        return data

    def _next_order(self) -> int:
        self._send_order += 1
        return self._send_order

    def _make_send(self, at: int, data: bytes, primary: bool, foreign: bool = False) -> _Send:
        return _Send(at, self._next_order(), data, primary, foreign)

    def _schedule(self, at: int, data: bytes, primary: bool, foreign: bool = False) -> None:
        heapq.heappush(self._sends, self._make_send(at, data, primary, foreign))

    def _transmit(self, send: _Send) -> None:
        sock = self._foreign_sock if send.foreign else self._sock
        if sock is None:
            return
        target = (self.config.sensor_host, self.config.sensor_port)
        # Stamped before sendto: on loopback the kernel delivers (and the receiver may
        # answer) before sendto returns.
        sent_ns = self.clock()
        try:
            sock.sendto(send.data, target)
        except OSError:
            self._counts["send_errors"] += 1
            return
        self._counts["sent"] += 1
        if send.primary:
            self._missed_at_send = self._awaiting
            if self._awaiting:
                self._counts["missed"] += 1
            self._awaiting = True
            self._prev_send_ns, self._last_send_ns = self._last_send_ns, sent_ns
            spin_ns = int(self.config.reply_spin_s * 1e9)
            if spin_ns and self._sock is not None:
                end = self._last_send_ns + spin_ns
                while self._awaiting and self.clock() < end:
                    self._receive(self._sock)

    # --- snapshots for other threads ---------------------------------------------------------
    def _publish(self, now: int | None = None) -> None:
        now = self.clock() if now is None else now
        x, v, ref = self._x, self._v, self._ref
        if self.config.mode == "joint":
            q, qd, q_ref = self._joints_of(x), self._joints_of(v), self._joints_of(ref)
            snap = JointState(now, q, x[6], qd, v[6], q_ref, ref[6])
            if self._fk is not None:
                p_fk, q_fk = self._fk(snap.q_rad)
                snap = snap._replace(p_m=p_fk, quat=q_fk)
        else:
            j = self._joints
            p_m = (x[0], x[1], x[2])
            quat = (x[3], x[4], x[5], x[6])
            snap = JointState(now, j, x[7], (0.0,) * 6, v[6], j, ref[7], p_m, quat)
        self._snapshot = snap
        c = self._counts
        # The status's scalars as of this cycle; the EmulatorStatus itself (and its copies of
        # the seqno-step counts and the event log) is built only when someone asks for it.
        self._status_raw = (
            now,
            self._session,
            self._seqno,
            self._sess,
            self._motor,
            self._mci,
            self._rapid,
            self._conv_met,
            self._motion_index,
            c["sent"],
            c["dropped"],
            c["sensor_rx"],
            c["sensor_bad"],
            c["sensor_dropped"],
            c["replies"],
            c["missed"],
            self._first_sensor_seqno,
            c["overruns"],
        )

    def _observe(self, snap: JointState) -> None:
        """Tell the observer what changed: ``robot`` moving / at_rest, ``robot mci``."""
        obs = self.observer
        if obs is None:
            return
        if self._v == _ZERO7:  # standing (the snapshot's speeds are these)
            speed = 0.0
        else:
            speed = max(*map(abs, snap.qd_rad_s), abs(snap.track_speed_mps))
        now = ("at_rest" if speed < REST_SPEED else "moving", self._mci.name)
        last = self._observed
        if now == last:
            return
        self._observed = now
        try:
            name = self.config.name
            for what, value, before in zip((name, f"{name} mci"), now, last, strict=True):
                if value != before:
                    obs(what, value)
        except Exception:  # an observer's bug must not stop the controller
            log.exception("emulated robot: observer failed")


def _quat_from_euler_zyx(e: Vec3) -> Quat:
    """EgmEuler (x, y, z) as ABB's ZYX order: R = Rz(z)·Ry(y)·Rx(x)."""
    cx, sx = math.cos(e[0] / 2), math.sin(e[0] / 2)
    cy, sy = math.cos(e[1] / 2), math.sin(e[1] / 2)
    cz, sz = math.cos(e[2] / 2), math.sin(e[2] / 2)
    return (
        cz * cy * cx + sz * sy * sx,
        cz * cy * sx - sz * sy * cx,
        cz * sy * cx + sz * cy * sx,
        sz * cy * cx - cz * sy * sx,
    )
