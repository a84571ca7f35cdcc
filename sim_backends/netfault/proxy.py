"""A real UDP proxy between a device and its driver that injects network faults per direction.

::

    client ──► listen socket ─ upstream faults ─► relay socket ──► target
    client ◄── listen socket ◄─ downstream faults ─ relay socket ◄── target

The *client* is whoever sends first (the robot controller for EGM, the driver
for the Stewart link, the flight controller for MAVLink); the *target* is the
fixed address it would otherwise send to. The proxy answers the client from
its listen socket and reaches the target from its relay socket, so each side
sees exactly one peer address, as it would without the proxy: configure the
client to send to :attr:`NetFaultProxy.address`, and the target (if it filters
its peer) to accept :attr:`NetFaultProxy.relay_address`.

Faults (:class:`LinkFaults`, per direction, swapped atomically at run time):
independent loss, bursts of loss (a burst of ``burst_len`` datagrams starts
with probability ``burst_prob`` per datagram), a fixed delay plus uniform
jitter (independent per datagram, so jitter larger than the send period also
reorders), duplicates, and explicit reordering (a datagram held back and sent
right after the next one, or after ``reorder_hold_s``). Every random choice
comes from one seeded generator per direction, so a run is repeatable up to
the operating system's timing.

One thread owns both sockets: it waits in ``select`` until a datagram arrives
or the next delayed one is due, and sends each at its time. Lifecycle as
every device's: ``configure`` binds, ``activate`` starts the thread,
``deactivate`` stops it (idempotent, never raises), ``close`` releases the
sockets.
"""

from __future__ import annotations

import contextlib
import heapq
import random
import select
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

from hilmsg.errors import ConfigError
from hilmsg.lifecycle import LifecycleState

Address = tuple[str, int]
Direction = Literal["upstream", "downstream"]
DIRECTIONS: tuple[Direction, Direction] = ("upstream", "downstream")
_MAX_DATAGRAM = 65536


@dataclass(frozen=True)
class LinkFaults:
    """The faults of one direction. Probabilities per datagram; times in s."""

    loss: float = 0.0  # 0..1 (0.3 is a very bad link; 1.0 cuts the direction)
    burst_prob: float = 0.0  # a burst of loss starts with this probability per datagram
    burst_len: int = 0  # datagrams lost in a burst (the triggering one included)
    delay_s: float = 0.0  # fixed one-way delay added to every datagram
    jitter_s: float = 0.0  # uniform extra delay in [0, jitter_s], independent per datagram
    duplicate: float = 0.0  # a second copy follows 1 µs after the first
    reorder: float = 0.0  # held back and sent after the next datagram of this direction
    reorder_hold_s: float = 0.05  # ... or after this long if no next datagram comes

    def __post_init__(self) -> None:
        for name in ("loss", "burst_prob", "duplicate", "reorder"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ConfigError(f"LinkFaults.{name} = {p!r}: a probability, 0..1")
        if self.burst_len < 0:
            raise ConfigError(f"LinkFaults.burst_len = {self.burst_len}: must be >= 0")
        for name in ("delay_s", "jitter_s", "reorder_hold_s"):
            v = getattr(self, name)
            if not 0.0 <= v <= 10.0:
                raise ConfigError(f"LinkFaults.{name} = {v!r}: 0..10 s")

    @property
    def clean(self) -> bool:
        return self == LinkFaults(reorder_hold_s=self.reorder_hold_s)


@dataclass(frozen=True)
class ProxyConfig:
    target: Address  # where the client's datagrams go (the server side)
    listen: Address = ("127.0.0.1", 0)  # where the client sends (0: the OS picks)
    relay: Address = ("127.0.0.1", 0)  # the source address the target sees
    # The client's address; None: learned from the last datagram on the listen socket.
    client: Address | None = None
    upstream: LinkFaults = LinkFaults()
    downstream: LinkFaults = LinkFaults()
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("target", "listen", "relay", "client"):
            addr = getattr(self, name)
            if addr is None:
                continue
            host, port = addr
            try:
                socket.inet_aton(host)
            except OSError as exc:
                raise ConfigError(f"ProxyConfig.{name}: {host!r} is not an IPv4 address") from exc
            if not 0 <= port <= 65535 or (port == 0 and name in ("target", "client")):
                raise ConfigError(f"ProxyConfig.{name}: port {port} is not a UDP port")


@dataclass(frozen=True, slots=True)
class DirectionStats:
    received: int  # datagrams that entered the proxy in this direction
    forwarded: int  # datagrams sent on (duplicates included)
    lost: int  # dropped by independent loss
    burst_lost: int  # dropped inside a burst
    duplicated: int
    reordered: int
    delayed: int  # sent later than received by a fault delay (> 0)
    max_delay_s: float
    send_errors: int
    no_peer: int  # downstream datagrams before the client was known


@dataclass(frozen=True, slots=True)
class ProxyStats:
    upstream: DirectionStats
    downstream: DirectionStats
    client: Address | None


@dataclass(order=True)
class _Pending:
    at_ns: int
    order: int
    direction: Direction
    data: bytes


class _Dir:
    """One direction's faults, random stream and counters (proxy thread only)."""

    def __init__(self, faults: LinkFaults, seed: int) -> None:
        self.faults = faults
        self.rng = random.Random(seed)
        self.burst_left = 0
        self.held: tuple[int, bytes] | None = None  # (release deadline ns, data)
        self.c = Counter[str]()
        self.max_delay_ns = 0


class NetFaultProxy:
    """The proxy (see the module docstring)."""

    def __init__(self, config: ProxyConfig, clock: Callable[[], int] = time.monotonic_ns) -> None:
        self.config = config
        self.clock = clock
        self._lock = threading.Lock()
        self._dirs: dict[Direction, _Dir] = {
            "upstream": _Dir(config.upstream, config.seed * 2 + 1),
            "downstream": _Dir(config.downstream, config.seed * 2 + 2),
        }
        self._client = config.client
        self._target = config.target
        self._listen: socket.socket | None = None
        self._relay: socket.socket | None = None
        self._heap: list[_Pending] = []
        self._order = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._state = LifecycleState.UNCONFIGURED
        self.error: BaseException | None = None

    # --- lifecycle ---------------------------------------------------------------------------
    @property
    def state(self) -> LifecycleState:
        return self._state

    def configure(self) -> None:
        if self._state is not LifecycleState.UNCONFIGURED:
            raise ConfigError(f"configure() in state {self._state.name}")
        socks = []
        try:
            for addr in (self.config.listen, self.config.relay):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                with contextlib.suppress(OSError):
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
                s.bind(addr)
                s.setblocking(False)
        except OSError as exc:
            for s in socks:
                s.close()
            raise ConfigError(f"netfault proxy: cannot bind: {exc}") from exc
        self._listen, self._relay = socks
        self._state = LifecycleState.INACTIVE

    def activate(self) -> None:
        if self._state is LifecycleState.UNCONFIGURED:
            self.configure()
        if self._state is not LifecycleState.INACTIVE:
            raise ConfigError(f"activate() in state {self._state.name}")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="netfault", daemon=True)
        self._thread.start()
        self._state = LifecycleState.ACTIVE

    def deactivate(self) -> None:
        """Stop forwarding (datagrams still delayed are dropped). Idempotent, never raises."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(2.0)
        self._heap.clear()
        if self._state is LifecycleState.ACTIVE:
            self._state = LifecycleState.INACTIVE

    def close(self) -> None:
        self.deactivate()
        for s in (self._listen, self._relay):
            if s is not None:
                with contextlib.suppress(OSError):
                    s.close()
        self._listen = self._relay = None
        self._state = LifecycleState.CLOSED

    def start(self) -> NetFaultProxy:
        """configure() and activate() in one call."""
        self.activate()
        return self

    def __enter__(self) -> NetFaultProxy:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # --- API (any thread) --------------------------------------------------------------------
    @property
    def address(self) -> Address:
        """Where the client must send (the listen socket)."""
        return self._name(self._listen, self.config.listen)

    @property
    def relay_address(self) -> Address:
        """The source address of everything the target receives from the proxy."""
        return self._name(self._relay, self.config.relay)

    @staticmethod
    def _name(sock: socket.socket | None, default: Address) -> Address:
        if sock is None:
            return default
        host, port = sock.getsockname()[:2]
        return (str(host), int(port))

    @property
    def target(self) -> Address:
        return self._target

    def set_target(self, target: Address) -> None:
        """Forward to ``target`` from now on (e.g. a driver bound after the proxy)."""
        with self._lock:
            self._target = (str(target[0]), int(target[1]))

    def set_faults(
        self, upstream: LinkFaults | None = None, downstream: LinkFaults | None = None
    ) -> None:
        """Replace the faults of one or both directions (the random streams go on)."""
        with self._lock:
            if upstream is not None:
                self._dirs["upstream"].faults = upstream
            if downstream is not None:
                self._dirs["downstream"].faults = downstream

    def update_faults(self, direction: Direction, **changes: object) -> None:
        with self._lock:
            d = self._dirs[direction]
            d.faults = replace(d.faults, **changes)  # type: ignore[arg-type]

    def faults(self, direction: Direction) -> LinkFaults:
        return self._dirs[direction].faults

    def stats(self) -> ProxyStats:
        with self._lock:
            up, down = (self._dir_stats(self._dirs[d]) for d in DIRECTIONS)
            return ProxyStats(up, down, self._client)

    @staticmethod
    def _dir_stats(d: _Dir) -> DirectionStats:
        c = d.c
        return DirectionStats(
            received=c["received"],
            forwarded=c["forwarded"],
            lost=c["lost"],
            burst_lost=c["burst_lost"],
            duplicated=c["duplicated"],
            reordered=c["reordered"],
            delayed=c["delayed"],
            max_delay_s=d.max_delay_ns * 1e-9,
            send_errors=c["send_errors"],
            no_peer=c["no_peer"],
        )

    # --- the thread --------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._serve()
        except BaseException as exc:  # the thread must say why it died
            self.error = exc
            raise

    def _serve(self) -> None:
        listen, relay = self._listen, self._relay
        assert listen is not None and relay is not None
        while not self._stop.is_set():
            now = self.clock()
            with self._lock:
                self._release_held(now)
                wake = self._next_due()
            timeout = 0.05 if wake is None else min(max(0.0, (wake - now) * 1e-9), 0.05)
            readable, _, _ = select.select([listen, relay], [], [], timeout)
            for sock in readable:
                self._drain(sock, "upstream" if sock is listen else "downstream")
            self._send_due()

    def _next_due(self) -> int | None:
        due = [self._heap[0].at_ns] if self._heap else []
        due += [d.held[0] for d in self._dirs.values() if d.held is not None]
        return min(due) if due else None

    def _drain(self, sock: socket.socket, direction: Direction) -> None:
        while True:
            try:
                data, src = sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable from a peer that is not up: go on
                continue
            rx_ns = self.clock()
            with self._lock:
                if direction == "upstream":
                    if self.config.client is None:
                        self._client = (str(src[0]), int(src[1]))
                    elif (str(src[0]), int(src[1])) != self.config.client:
                        continue  # not the configured client: not part of this link
                elif (str(src[0]), int(src[1])) != self._target:
                    continue  # only the target's datagrams go back to the client
                self._admit(direction, data, rx_ns)

    def _admit(self, direction: Direction, data: bytes, rx_ns: int) -> None:
        d = self._dirs[direction]
        f, rng, c = d.faults, d.rng, d.c
        c["received"] += 1
        if d.burst_left > 0:
            d.burst_left -= 1
            c["burst_lost"] += 1
            return
        if f.burst_prob and f.burst_len > 0 and rng.random() < f.burst_prob:
            d.burst_left = f.burst_len - 1
            c["burst_lost"] += 1
            return
        if f.loss and rng.random() < f.loss:
            c["lost"] += 1
            return
        delay_ns = round((f.delay_s + (rng.uniform(0.0, f.jitter_s) if f.jitter_s else 0.0)) * 1e9)
        at = rx_ns + delay_ns
        if delay_ns > 0:
            c["delayed"] += 1
            d.max_delay_ns = max(d.max_delay_ns, delay_ns)
        held, d.held = d.held, None
        if f.reorder and held is None and rng.random() < f.reorder:
            d.held = (rx_ns + round(f.reorder_hold_s * 1e9), data)
            c["reordered"] += 1
        else:
            self._push(at, direction, data)
            if held is not None:
                self._push(at + 1, direction, held[1])  # right after the one it was held for
        if f.duplicate and rng.random() < f.duplicate:
            c["duplicated"] += 1
            self._push(at + 1_000, direction, data)

    def _release_held(self, now: int) -> None:
        for direction, d in self._dirs.items():
            if d.held is not None and now >= d.held[0]:
                self._push(now, direction, d.held[1])
                d.held = None

    def _push(self, at_ns: int, direction: Direction, data: bytes) -> None:
        self._order += 1
        heapq.heappush(self._heap, _Pending(at_ns, self._order, direction, data))

    def _send_due(self) -> None:
        out: list[tuple[Direction, bytes, Address | None]] = []
        with self._lock:
            now = self.clock()
            while self._heap and self._heap[0].at_ns <= now:
                p = heapq.heappop(self._heap)
                dest = self._target if p.direction == "upstream" else self._client
                out.append((p.direction, p.data, dest))
        listen, relay = self._listen, self._relay
        for direction, data, dest in out:
            c = self._dirs[direction].c
            if dest is None:
                c["no_peer"] += 1
                continue
            sock = relay if direction == "upstream" else listen
            if sock is None:
                return
            try:
                sock.sendto(data, dest)
            except OSError:
                c["send_errors"] += 1
                continue
            c["forwarded"] += 1
