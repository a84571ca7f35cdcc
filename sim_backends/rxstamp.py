"""Datagrams with the kernel's receive time: a device can read its input once per cycle.

A real controller reads its UDP input at its own cycle; the emulators used to wake for
every datagram instead, which on a VM costs more than the work itself (~40–70 µs of CPU
per wake-up on the 2-core development VM). With ``SO_TIMESTAMPNS`` the kernel stamps each
datagram as it arrives, so a device that reads its input at its next cycle still knows
exactly when each datagram came in, and everything it derives from that instant (the
reference's application time, timeouts, latency and arrival statistics) is the same.

The stamp is on CLOCK_REALTIME; it is carried over to the device's own clock as an age
(``clock() − (now_realtime − stamp)``), so an injected clock that runs at real-time rate
works too. A stamp that is missing (the option refused) or in the future (a realtime
clock step) falls back to the read time.
"""

from __future__ import annotations

import select
import socket
import struct
import time
from collections.abc import Callable

# Linux: SO_TIMESTAMPNS (= SCM_TIMESTAMPNS), the "old" 64-bit timespec layout.
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@qq")
_ANC_SIZE = socket.CMSG_SPACE(_TIMESPEC.size)


def enable(sock: socket.socket) -> bool:
    """Ask the kernel to stamp every datagram received on ``sock``; False if it refuses."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    return True


def recv_stamped(
    sock: socket.socket, bufsize: int, clock: Callable[[], int], not_before: int
) -> tuple[bytes, tuple[str, int], int] | None:
    """One datagram ``(data, source, rx_ns on clock)`` from a non-blocking socket, or None
    when none is waiting (or the socket reports an error, e.g. ICMP port unreachable).

    ``not_before``: when the socket was last found empty; no datagram came in earlier
    (a stamp that says otherwise is a realtime clock step)."""
    try:
        data, anc, _flags, src = sock.recvmsg(bufsize, _ANC_SIZE)
    except (BlockingIOError, InterruptedError):
        return None
    except OSError:
        return None
    now = clock()
    for level, kind, cdata in anc:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(cdata) >= 16:
            sec, nsec = _TIMESPEC.unpack_from(cdata)
            age = time.time_ns() - (sec * 1_000_000_000 + nsec)
            if age > 0:
                now = max(now - age, not_before)
            break
    return data, (str(src[0]), int(src[1])), now


class StampedReader:
    """:func:`recv_stamped` on one socket, asking a poll object (registered once) whether
    a datagram waits before each read, so that the last read of a drain is not a ``recv``
    failing with EAGAIN (an ``OSError`` built and caught every cycle)."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._poll = select.poll()
        self._poll.register(sock, select.POLLIN)

    def read(
        self, bufsize: int, clock: Callable[[], int], not_before: int
    ) -> tuple[bytes, tuple[str, int], int] | None:
        if not self._poll.poll(0):
            return None
        return recv_stamped(self.sock, bufsize, clock, not_before)
