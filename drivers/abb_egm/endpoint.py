"""The sensor-side UDP endpoint: its own thread, drains the socket, answers the newest datagram.

The robot controller is the UDP client; this endpoint is the server and
answers to the source address of each datagram. It never sends before the
robot's first datagram of a session.

Each wake-up the thread drains every queued datagram (backlogs of 70–80 stale
packets have been seen on real cells), refuses the foreign, malformed and
stale ones (each counted by reason, logged at most once a second per reason),
and replies once, to the newest fresh datagram, with what the handler
returns. The handler runs on this thread and must not block; it only reads
state the application leaves for it (the newest target, handed over with
:meth:`EgmEndpoint.notify`), so a slow application never delays a reply.
Work that is not needed for the reply (feedback, statistics) happens after
the ``sendto``.

Before a reply the datagram is parsed and its header checked
(:meth:`~drivers.abb_egm.codec.EgmCodec.peek_robot`): seqno and MCI state
classify it. A steady cycle (streaming a fresh checked target, or holding) is
then answered at once, from the target alone; any other first decodes and
validates the feedback (:meth:`~drivers.abb_egm.codec.EgmCodec.decode_robot_fast`).
After the reply the whole datagram is validated (required fields, counts,
finite values, units); one that fails is counted as malformed and nothing of
it reaches the application.

The seam, in the abb_libegm manner: socket (here) → handler (the driver's
protocol session) → application API (:class:`~drivers.abb_egm.driver.EgmDriver`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Protocol

from drivers.abb_egm.codec import EgmCodec, RobotDatagram
from drivers.abb_egm.session import Arrival, LinkState
from hilmsg.errors import ConfigError, DecodeError, SafetyError
from hilmsg.robot import MciState

log = logging.getLogger("hilgw.egm")

RECV_BUFFER = 65536  # far above the ~1054-byte largest EgmRobot: nothing is ever truncated


class Handler(Protocol):
    def reply_prepared(self, seqno: int, mci: MciState, rx_ns: int) -> bytes | None:
        """The reply decided before the datagram arrived, if it is the steady one it was
        decided for (from its header alone, before it is classified); None: as below."""

    def commit_prepared(self, arrival: Arrival, rx_ns: int) -> None:
        """The prepared reply went out for this datagram (classified after the sendto)."""

    def reply_quick(self, arrival: Arrival, rx_ns: int) -> bytes | None:
        """The reply of a steady cycle, from the datagram's seqno and MCI state alone
        (``arrival``); None: :meth:`reply` decides with the decoded feedback."""

    def reply(self, dg: RobotDatagram, arrival: Arrival, rx_ns: int) -> bytes | None:
        """The bytes to send for this datagram (None: send nothing). Raise DecodeError or
        SafetyError to refuse it."""

    def after_reply(self, dg: RobotDatagram, rx_ns: int, tx_ns: int) -> None:
        """Runs after the reply has left (feedback, statistics); DecodeError refuses ``dg``."""

    def idle(self, now_ns: int) -> None:
        """Runs when no datagram arrived for a poll period (about 50 ms)."""

    def wake(self) -> None:
        """Runs on this thread after :meth:`EgmEndpoint.notify` (new work from the application)."""


class _RateLimitedLog:
    def __init__(self, period_s: float = 1.0) -> None:
        self._period_ns = int(period_s * 1e9)
        self._last: dict[str, int] = {}
        self._suppressed: dict[str, int] = {}

    def warn(self, key: str, message: str, now_ns: int) -> None:
        last = self._last.get(key)
        if last is not None and now_ns - last < self._period_ns:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return
        more = self._suppressed.pop(key, 0)
        self._last[key] = now_ns
        log.warning("%s%s", message, f" (+{more} more since)" if more else "")


class EgmEndpoint:
    """UDP server for one robot controller.

    ``controller_host`` is the only source address accepted (``controller_port``
    too, unless 0: the controller picks its source port). Binding and the
    controller's address are checked at construction; :meth:`open` binds.
    """

    def __init__(
        self,
        handler: Handler,
        codec: EgmCodec,
        link: LinkState,
        bind_host: str = "127.0.0.1",
        port: int = 6510,
        controller_host: str = "127.0.0.1",
        controller_port: int = 0,
        reply_deadline_s: float = 0.001,
        rt_priority: int = 0,
        cycle_s: float = 0.004,
        spin_s: float = 0.0,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        for name, host in (("bind", bind_host), ("controller", controller_host)):
            try:
                socket.inet_aton(host)
            except OSError as exc:
                raise ConfigError(f"{name} address {host!r} is not an IPv4 address") from exc
        if not 0 <= port <= 65535 or not 0 <= controller_port <= 65535:
            raise ConfigError("ports must be in 0..65535")
        self.handler = handler
        self.codec = codec
        self.link = link
        self.bind_host = bind_host
        self.port = port
        self.controller_host = controller_host
        self.controller_port = controller_port
        self.reply_deadline_ns = int(reply_deadline_s * 1e9)
        self.rt_priority = rt_priority
        self.cycle_ns = int(cycle_s * 1e9)
        if not 0.0 <= spin_s <= cycle_s / 2:
            raise ConfigError(f"spin_s {spin_s}: 0 .. half a cycle")
        self.spin_ns = int(spin_s * 1e9)
        self.clock = clock
        self._sock: socket.socket | None = None
        self._wake_r, self._wake_w = -1, -1
        self._more = select.poll()  # the socket alone: is another datagram queued?
        self._notified = False
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._log = _RateLimitedLog()
        # Reply timing (rx → after sendto), ns, newest last. Read by others as a copy.
        self.reply_ns: deque[int] = deque(maxlen=1024)
        self.tx_count = 0
        self.tx_errors = 0
        self.late_replies = 0  # replies later than reply_deadline_s
        self.stale_skipped = 0  # valid datagrams drained but superseded by a newer one
        self.rt_note = ""
        self.error: BaseException | None = None
        # One thread for several sessions (a pair's): the host's thread serves its guests.
        self._guests: list[EgmEndpoint] = []
        self._host: EgmEndpoint | None = None
        self._released = threading.Event()  # a guest's sockets are out of the host's poll

    # --- lifecycle ---------------------------------------------------------------------------
    def open(self) -> tuple[str, int]:
        """Bind the socket (non-blocking); returns the bound address."""
        if self._sock is not None:
            return self.address
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.bind((self.bind_host, self.port))
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            raise ConfigError(f"cannot bind UDP {self.bind_host}:{self.port}: {exc}") from exc
        self._sock = sock
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        return self.address

    def serve_with(self, guest: EgmEndpoint) -> None:
        """Serve ``guest`` on this endpoint's thread (before either starts).

        A pair's two sessions are answered by one thread: the controller sends both
        datagrams in one servo tick, so one wake-up answers both, and one target wakes
        it once, not twice (on this 2-core VM a sleeping thread's wake-up costs 20–70 µs
        of CPU). Each keeps its own socket, seqno, handler and statistics; the thread
        answers every queued datagram before it takes in new targets, as for one. Not with
        spinning (``spin_s``): that waits for one session's datagram.
        """
        if self._thread is not None or guest._thread is not None:
            raise ConfigError("serve_with() before either endpoint starts")
        if self.spin_ns or guest.spin_ns or guest is self or guest._guests or self._host:
            raise ConfigError("serve_with(): two distinct endpoints, neither spinning")
        self._guests.append(guest)
        guest._host = self

    def notify(self) -> None:
        """Wake the thread to run ``handler.wake()`` (any thread; never blocks)."""
        self._notified = True
        if self._wake_w >= 0:
            with contextlib.suppress(OSError):  # a full pipe already wakes it
                os.write(self._wake_w, b"w")

    def _wake(self) -> None:
        self._notified = False
        # One read: the pipe holds a byte per notify, far fewer than 4096 between two wake-ups
        # (any left over only wake the thread once more).
        with contextlib.suppress(OSError):
            os.read(self._wake_r, 4096)
        self.handler.wake()

    @property
    def address(self) -> tuple[str, int]:
        if self._sock is None:
            return (self.bind_host, self.port)
        host, port = self._sock.getsockname()[:2]
        return (str(host), int(port))

    def start(self) -> None:
        if self._sock is None:
            self.open()
        if self._host is not None:  # served on the host's thread (started with it)
            self._stop.clear()
            return
        if self._thread is not None:
            return
        self._stop.clear()
        for guest in self._guests:
            if guest._sock is None:
                guest.open()
            guest._stop.clear()
            guest._released.clear()
        self._thread = threading.Thread(target=self._run, name="egm-endpoint", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the thread and close the socket. Idempotent. A guest is first taken out of
        its host's poll (the host's thread lets go of its sockets), a host stops its guests."""
        self._stop.set()
        if self._wake_w >= 0:
            with contextlib.suppress(OSError):
                os.write(self._wake_w, b"x")
        host = self._host
        if host is not None and host.running:
            self._released.wait(timeout_s)
        for guest in self._guests:
            guest.stop(timeout_s)
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        for fd in (self._wake_r, self._wake_w):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._wake_r = self._wake_w = -1

    @property
    def running(self) -> bool:
        host = self._host
        if host is not None:
            return self._sock is not None and not self._stop.is_set() and host.running
        return self._thread is not None and self._thread.is_alive()

    # --- the thread --------------------------------------------------------------------------
    def _set_priority(self) -> None:
        if self.rt_priority <= 0:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.rt_priority))
            self.rt_note = f"SCHED_FIFO {self.rt_priority}"
        except (OSError, AttributeError) as exc:
            self.rt_note = f"SCHED_FIFO unavailable ({exc}); normal scheduling"
            log.warning("EGM endpoint: %s", self.rt_note)

    def _run(self) -> None:
        self._set_priority()
        if self._guests:
            self._run_group()
            return
        sock = self._sock
        assert sock is not None
        poller = select.poll()
        poller.register(sock.fileno(), select.POLLIN)
        poller.register(self._wake_r, select.POLLIN)
        self._more = select.poll()
        self._more.register(sock.fileno(), select.POLLIN)
        sock_fd, wake_fd = sock.fileno(), self._wake_r
        try:
            while not self._stop.is_set():
                # A queued datagram is answered before the application's new work is taken
                # in: the reply goes out with what was ready when it arrived.
                woken = False
                if self.spin_ns and self._spin(sock):
                    pass
                else:
                    events = poller.poll(50)
                    if not events:
                        self.handler.idle(self.clock())
                    for fd, _ev in events:
                        if fd == sock_fd:
                            self._serve(sock)
                        elif fd == wake_fd:
                            woken = True
                # The pipe is drained whenever it is readable, not only when the flag says
                # so: a notify() whose byte lands after the flag was cleared would otherwise
                # leave it readable, and poll() returning at once, until the next notify.
                if woken or self._notified:
                    self._wake()
        except BaseException as exc:  # the thread must say why it died
            self.error = exc
            log.exception("EGM endpoint thread died")

    def _run_group(self) -> None:
        """The thread of a host and its guests: every queued datagram of each is answered
        (in the order poll returns them), then new targets are taken in by each."""
        members = [self, *self._guests]
        poller = select.poll()
        table: dict[int, tuple[EgmEndpoint, bool]] = {}
        for ep in members:
            sock = ep._sock
            assert sock is not None
            ep._more = select.poll()
            ep._more.register(sock.fileno(), select.POLLIN)
            for fd, is_sock in ((sock.fileno(), True), (ep._wake_r, False)):
                poller.register(fd, select.POLLIN)
                table[fd] = (ep, is_sock)
        active = list(members)
        try:
            while not self._stop.is_set():
                events = poller.poll(50)
                served: list[EgmEndpoint] = []
                woken = False
                for fd, _ev in events:
                    entry = table.get(fd)
                    if entry is None:
                        continue
                    ep, is_sock = entry
                    if is_sock:
                        sock = ep._sock
                        if sock is not None and not ep._stop.is_set():
                            ep._serve(sock)
                            served.append(ep)
                    else:
                        woken = True
                for ep in list(active):
                    if ep is not self and ep._stop.is_set():
                        for fd in [f for f, (e, _s) in table.items() if e is ep]:
                            poller.unregister(fd)
                            del table[fd]
                        active.remove(ep)
                        ep._released.set()
                        continue
                    # A target offered to one session is offered to both (the pair): one
                    # wake-up takes it in for each; a member with nothing new returns at once.
                    if woken or ep._notified:
                        ep._wake()
                    if ep not in served:
                        ep.handler.idle(ep.clock())
        except BaseException as exc:  # the thread must say why it died
            for ep in members:
                ep.error = exc
            log.exception("EGM endpoint thread died")
        finally:
            for ep in self._guests:
                ep._released.set()

    def _spin(self, sock: socket.socket) -> bool:
        """Busy-wait around the next expected datagram (``spin_s`` either side of it).

        Saves the kernel's wake-up of a sleeping thread (tens of µs on a VM) at the
        cost of up to 2 × ``spin_s`` of CPU per cycle. Each non-blocking recv releases
        the GIL, so other threads keep running. False: not in a spin window.
        """
        last = self.link.last_rx_ns
        if last is None:
            return False
        expected = last + self.cycle_ns
        now = self.clock()
        start, end = expected - self.spin_ns, expected + self.spin_ns
        if now >= end:
            return False
        if now < start:
            fds = [sock.fileno(), self._wake_r]
            readable, _, _ = select.select(fds, [], [], (start - now) * 1e-9)
            if readable:
                if fds[0] in readable:
                    self._serve(sock)
                if fds[1] in readable:
                    self._wake()
                return True
        while self.clock() < end and not self._stop.is_set():
            if self._serve(sock):
                return True
            if self._notified:
                self._wake()
        return True

    def _serve(self, sock: socket.socket) -> bool:
        """Drain the socket and answer the newest fresh datagram; False if nothing was queued."""
        link = self.link
        clock = self.clock
        codec = self.codec
        newest: tuple[Arrival, int, tuple[str, int], bytes] | None = None
        drained = 0
        while True:
            try:
                data, addr = sock.recvfrom(RECV_BUFFER)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ICMP port unreachable reported on a later recv
                self._log.warn("recv", f"EGM recv error: {exc}", clock())
                break
            rx_ns = clock()
            first = not drained
            more: list[tuple[int, int]] | None = None  # the socket polled after this datagram
            drained += 1
            if addr[0] != self.controller_host or (
                self.controller_port and addr[1] != self.controller_port
            ):
                link.foreign += 1
                self._log.warn(
                    "foreign", f"EGM: datagram from foreign source {addr[0]}:{addr[1]}", rx_ns
                )
            else:
                try:
                    seqno, mci = codec.peek_robot(data)
                except DecodeError as exc:
                    link.refuse("malformed")
                    self._log.warn("malformed", f"EGM: refused datagram: {exc}", rx_ns)
                else:
                    if first:
                        more = self._more.poll(0)
                        if not more and self._prepared_reply(sock, data, addr, seqno, mci, rx_ns):
                            return True
                    arrival = link.arrive(seqno, mci, rx_ns, len(data))
                    if arrival.fresh:
                        if newest is not None:
                            self.stale_skipped += 1
                            # A session or motion start inside a drained backlog is kept.
                            prev = newest[0]
                            if prev.kind == "session" or prev.motion_start:
                                arrival = Arrival(
                                    "session" if prev.kind == "session" else arrival.kind,
                                    prev.motion_start or arrival.motion_start,
                                )
                        newest = (arrival, rx_ns, addr, data)
            if not (self._more.poll(0) if more is None else more):
                break  # nothing else queued: no failing recv needed
        if not drained:
            return False
        link.backlog_max = max(link.backlog_max, drained)
        if newest is None:
            return True
        arrival, rx_ns, addr, data = newest
        dg: RobotDatagram | None = None
        try:
            # A steady cycle is answered from the target alone; anything else needs the
            # robot's validated feedback first.
            payload = self.handler.reply_quick(arrival, rx_ns)
            if payload is None:
                dg = codec.decode_robot_fast(data)
                payload = self.handler.reply(dg, arrival, rx_ns)
        except (DecodeError, SafetyError) as exc:
            reason = "refused" if isinstance(exc, SafetyError) else "invalid"
            link.refuse(reason)
            self._log.warn(reason, f"EGM: no reply: {exc}", rx_ns)
            return True
        if payload is None:
            return True
        try:
            sock.sendto(payload, addr)
        except OSError as exc:
            self.tx_errors += 1
            self._log.warn("send", f"EGM send error: {exc}", rx_ns)
            return True
        tx_ns = clock()
        self.tx_count += 1
        dt = tx_ns - rx_ns
        self.reply_ns.append(dt)
        if dt > self.reply_deadline_ns:
            self.late_replies += 1
        self._after_reply(data, dg, rx_ns, tx_ns)
        return True

    def _prepared_reply(
        self,
        sock: socket.socket,
        data: bytes,
        addr: tuple[str, int],
        seqno: int,
        mci: MciState,
        rx_ns: int,
    ) -> bool:
        """Answer the first datagram of a wake-up, with nothing queued behind it (a backlog
        is answered at its newest, below), with the reply the handler prepared for it, if it
        has one; classify the datagram after the sendto. False: nothing was done."""
        payload = self.handler.reply_prepared(seqno, mci, rx_ns)
        if payload is None:
            return False
        link = self.link
        try:
            sock.sendto(payload, addr)
        except OSError as exc:
            self.tx_errors += 1
            self._log.warn("send", f"EGM send error: {exc}", rx_ns)
            payload = b""
        tx_ns = self.clock()
        arrival = link.arrive(seqno, mci, rx_ns, len(data))
        link.backlog_max = max(link.backlog_max, 1)
        if not payload:
            return True
        self.handler.commit_prepared(arrival, rx_ns)
        self.tx_count += 1
        dt = tx_ns - rx_ns
        self.reply_ns.append(dt)
        if dt > self.reply_deadline_ns:
            self.late_replies += 1
        self._after_reply(data, None, rx_ns, tx_ns)
        return True

    def _after_reply(self, data: bytes, dg: RobotDatagram | None, rx_ns: int, tx_ns: int) -> None:
        """Validate the rest of the datagram, then feedback and statistics.

        A failure is counted like any malformed datagram, and nothing of it
        reaches the application.
        """
        codec = self.codec
        try:
            full = codec.complete_robot(
                data, dg if dg is not None else codec.decode_robot_fast(data)
            )
            self.link.complete(full)
            self.handler.after_reply(full, rx_ns, tx_ns)
        except DecodeError as exc:
            self.link.refuse("malformed")
            self._log.warn("malformed", f"EGM: refused datagram (after reply): {exc}", tx_ns)
