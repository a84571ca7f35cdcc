"""Mapping a MAVLink sender's clock onto the gateway's (``CLOCK_MONOTONIC``, ns).

A MAVLink sender stamps its data with its own clock: ``time_boot_ms`` (uint32
ms since boot) or ``time_usec`` (since boot *or* the Unix epoch, told apart by
magnitude: :func:`classify_time_usec`). The gateway wants ``stamp_ns`` on its
own monotonic clock, so ``stamp = sender_time + offset`` with one offset per
sender clock (boot, Unix). Two estimates of the boot-clock offset:

* **TIMESYNC** (preferred when fresh): the gateway sends ``ts1 = t1`` (its own
  time), the sender answers ``tc1`` (its time), the reply arrives at ``t4``;
  ``offset = (t1 + t4)/2 − tc1`` is exact up to the asymmetry of the two
  legs, bounded by RTT/2. Of the recent samples the one with the smallest RTT
  is used (the least queueing), samples above ``timesync_max_rtt_ns`` are refused.
* **Arrival** (always running, and the only one for Unix stamps): every
  ``rx − sender_time`` is the offset plus a non-negative transport delay, so
  the sliding-window *minimum* converges on offset + the minimum delay
  (tens of µs on a wire). The window bounds how long a drifting crystal
  (tens of ppm) may bias it: 5 s × 50 ppm = 250 µs.

Before any estimate ``stamp = rx`` (source ``NONE``). A measurement cannot
come from the future: a stamp later than its own arrival is clamped to the
arrival and counted (``future_stamps``): a wrong offset, or a sender whose
clock jumped. ``time_boot_ms`` going backwards by more than
``reboot_jump_s`` means the sender rebooted: its boot-clock estimates are
reset and ``reboots`` counts it; samples of the old boot still in flight
(GPS, camera latency) arriving just after are recognised as stragglers and
dropped. Pure bookkeeping: times are handed in.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from enum import IntEnum

from hilmsg.errors import ConfigError
from hilmsg.sensors import ClockSource

UNIX_THRESHOLD_US = 10**15
"""``time_usec`` above this (≈ 31.7 years of uptime, i.e. after 2001-09 as a Unix time) is Unix."""


class ClockKind(IntEnum):
    BOOT = 0
    UNIX = 1


class Observation(IntEnum):
    OK = 0
    REBOOT = 1  # the sender's boot clock went back: estimates were reset
    STRAGGLER = 2  # stamped before the last reboot: drop it


def classify_time_usec(time_usec: int) -> ClockKind:
    return ClockKind.UNIX if time_usec >= UNIX_THRESHOLD_US else ClockKind.BOOT


class WindowMinimum:
    """Minimum of the values added in the last ``window_ns`` (monotone deque, O(1) amortised)."""

    def __init__(self, window_ns: int) -> None:
        self.window_ns = window_ns
        self._q: deque[tuple[int, int]] = deque()

    def add(self, t_ns: int, value: int) -> None:
        q = self._q
        while q and q[-1][1] >= value:
            q.pop()
        q.append((t_ns, value))
        horizon = t_ns - self.window_ns
        while q[0][0] < horizon:
            q.popleft()

    def value(self) -> int | None:
        return self._q[0][1] if self._q else None

    def clear(self) -> None:
        self._q.clear()


@dataclass(frozen=True)
class ClockParams:
    """Clock-alignment settings (see the module docstring for what each bounds)."""

    arrival_window_s: float = 5.0
    timesync_samples: int = 16  # recent round trips considered for the minimum-RTT pick
    timesync_max_rtt_ns: int = 20_000_000  # 20 ms: beyond, the sample says more about queues
    timesync_fresh_s: float = 10.0  # older TIMESYNC estimates yield to the arrival estimate
    reboot_jump_s: float = 1.0
    use_timesync: bool = True

    def __post_init__(self) -> None:
        if not self.arrival_window_s > 0.0:
            raise ConfigError(f"arrival_window_s = {self.arrival_window_s!r}: must be > 0 s")
        if self.timesync_samples < 1:
            raise ConfigError("timesync_samples must be at least 1")
        if self.timesync_max_rtt_ns <= 0 or not self.timesync_fresh_s > 0.0:
            raise ConfigError("timesync_max_rtt_ns and timesync_fresh_s must be positive")
        if not self.reboot_jump_s > 0.0:
            raise ConfigError(f"reboot_jump_s = {self.reboot_jump_s!r}: must be > 0 s")


class ClockAligner:
    """Offsets of one sender's boot and Unix clocks to the gateway clock."""

    def __init__(self, params: ClockParams | None = None) -> None:
        self.params = p = params or ClockParams()
        window = int(p.arrival_window_s * 1e9)
        self._arrival = {
            ClockKind.BOOT: WindowMinimum(window),
            ClockKind.UNIX: WindowMinimum(window),
        }
        self._ts: deque[tuple[int, int, int]] = deque(maxlen=p.timesync_samples)  # rx, rtt, off
        self._best: tuple[int, int, int] | None = None
        self._highest_boot_ns: int | None = None
        self._pre_reboot: tuple[int, int] | None = None  # highest boot time before, rx of reboot
        self.reboots = 0
        self.stragglers = 0
        self.future_stamps = 0
        self.timesync_accepted = 0
        self.timesync_refused = 0

    # Inputs -------------------------------------------------------------------------------
    def observe(self, sender_ns: int, kind: ClockKind, rx_ns: int) -> Observation:
        """Feed one stamped arrival; says whether it revealed a reboot or is a straggler.

        A *straggler* is a sample stamped on the boot clock of before a reboot
        that arrives after it (a GPS fix or a camera frame still in the pipe):
        it must not be stamped with the new offset, nor move the estimates.
        """
        if kind != ClockKind.BOOT:
            self._arrival[kind].add(rx_ns, rx_ns - sender_ns)
            return Observation.OK
        jump = int(self.params.reboot_jump_s * 1e9)
        hi = self._highest_boot_ns
        old = self._pre_reboot
        if old is not None and hi is not None and sender_ns > hi + jump:
            old_hi, reboot_rx = old
            if rx_ns - reboot_rx <= 2 * jump and sender_ns <= old_hi + 2 * jump:
                self.stragglers += 1
                return Observation.STRAGGLER
            self._pre_reboot = None
        result = Observation.OK
        if hi is not None and sender_ns < hi - jump:
            self.reset_boot()
            self.reboots += 1
            self._pre_reboot = (hi, rx_ns)
            result = Observation.REBOOT
            hi = None
        if hi is None or sender_ns > hi:
            self._highest_boot_ns = sender_ns
        self._arrival[kind].add(rx_ns, rx_ns - sender_ns)
        return result

    def on_timesync(self, ts1_ns: int, tc1_ns: int, rx_ns: int) -> bool:
        """One TIMESYNC round trip: our ``ts1`` echoed, their ``tc1``, arrival ``rx``."""
        rtt = rx_ns - ts1_ns
        if tc1_ns <= 0 or rtt < 0 or rtt > self.params.timesync_max_rtt_ns:
            self.timesync_refused += 1
            return False
        offset = (ts1_ns + rx_ns) // 2 - tc1_ns
        self._ts.append((rx_ns, rtt, offset))
        self._best = None  # recomputed on next use
        self.timesync_accepted += 1
        return True

    def reset_boot(self) -> None:
        self._arrival[ClockKind.BOOT].clear()
        self._ts.clear()
        self._best = None
        self._highest_boot_ns = None

    # Outputs ------------------------------------------------------------------------------
    def timesync_estimate(self, now_ns: int) -> tuple[int, int] | None:
        """``(offset_ns, rtt_ns)`` of the best fresh TIMESYNC sample, or None."""
        horizon = now_ns - int(self.params.timesync_fresh_s * 1e9)
        best = self._best
        if best is None or best[0] < horizon:
            best = None
            for s in self._ts:
                if s[0] >= horizon and (best is None or s[1] < best[1]):
                    best = s
            self._best = best
        return None if best is None else (best[2], best[1])

    def offset(self, kind: ClockKind, now_ns: int) -> tuple[int | None, ClockSource]:
        """The offset in use for ``kind`` (gateway − sender, ns) and where it came from."""
        if kind == ClockKind.BOOT and self.params.use_timesync:
            ts = self.timesync_estimate(now_ns)
            if ts is not None:
                return ts[0], ClockSource.TIMESYNC
        v = self._arrival[kind].value()
        if v is None:
            return None, ClockSource.NONE
        return v, ClockSource.ARRIVAL

    def stamp(self, sender_ns: int, kind: ClockKind, rx_ns: int) -> int:
        """Gateway time at which the sender's ``sender_ns`` happened (≤ ``rx_ns``)."""
        off, _src = self.offset(kind, rx_ns)
        if off is None:
            return rx_ns
        t = sender_ns + off
        if t > rx_ns:
            self.future_stamps += 1
            return rx_ns
        return t
