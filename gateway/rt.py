"""A fixed-rate cycle in Python: absolute deadlines, sleep then spin, missed slots counted.

Facts behind the design (``docs/runtime.md``, "A fixed-rate loop in Python"): sleeping to
the deadline alone is 165 µs late at the median and 0.6 ms at p99 on this kind of VM;
sleeping to ``deadline − spin`` then spinning gives ~0.2 µs median lateness;
``gc.freeze()`` + ``gc.disable()`` keeps collections out of the cycle; never
spin a whole period under SCHED_FIFO (real-time throttling stalls ~50 ms/s).

Deadlines are absolute (``t0 + k·period`` on ``perf_counter_ns``), so lateness
never accumulates; :meth:`Periodic.shift` moves their phase (1 % of a period per
cycle at most), which the loop uses to finish each cycle just before the robot's
(:class:`PhaseLock`). A cycle that overruns its slot skips the missed slots
(counted in ``missed_deadlines``) and re-aligns to the next one: the callback
always sees the true elapsed time.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


class Window:
    """The last ``size`` values (ns), in a preallocated array: appending allocates nothing,
    and a percentile reads the array as it is (from a deque, copying 4096 values into an
    array took 0.6 ms on the cycle's thread, twice per status)."""

    __slots__ = ("_data", "_i", "_n")

    def __init__(self, size: int = 4096) -> None:
        if size < 1:
            raise ValueError(f"window size {size} must be >= 1")
        self._data = np.zeros(size, dtype=np.int64)
        self._n = 0
        self._i = 0

    def append(self, value: int) -> None:
        self._data[self._i] = value
        self._i = (self._i + 1) % self._data.size
        self._n = min(self._n + 1, self._data.size)

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, k: int) -> int:
        """``k``-th newest for negative ``k`` (-1: the newest), as a deque indexes."""
        if not -self._n <= k < 0:
            raise IndexError(k)
        return int(self._data[(self._i + k) % self._data.size])

    def values(self) -> np.ndarray:
        """The values held, in no particular order (a view: copy before keeping it)."""
        return self._data if self._n == self._data.size else self._data[: self._n]

    def percentile(self, q: float) -> float:
        return float(np.percentile(self.values(), q)) if self._n else 0.0


@dataclass
class CycleStats:
    """Timing of a periodic task (what the loop publishes and the bench reports)."""

    rate_hz: float
    cycles: int = 0
    missed_deadlines: int = 0
    consecutive_misses: int = 0
    max_consecutive_misses: int = 0
    window: int = 4096
    lateness_ns: Window = field(default_factory=Window)
    compute_ns: Window = field(default_factory=Window)
    lateness_max_ns: int = 0
    compute_max_ns: int = 0

    def percentile_us(self, which: str, q: float) -> float:
        data = self.lateness_ns if which == "lateness" else self.compute_ns
        return data.percentile(q) / 1e3

    @property
    def missed_ratio(self) -> float:
        total = self.cycles + self.missed_deadlines
        return self.missed_deadlines / total if total else 0.0


def try_realtime(priority: int = 50) -> str:
    """Ask for SCHED_FIFO; returns what happened, in words (falls back gracefully)."""
    if not hasattr(os, "sched_setscheduler"):
        return "SCHED_FIFO not available on this OS: normal scheduling"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return "SCHED_FIFO refused (needs root or CAP_SYS_NICE): normal scheduling"
    except OSError as exc:
        return f"SCHED_FIFO failed ({exc}): normal scheduling"
    return f"SCHED_FIFO priority {priority}"


def normal_scheduling() -> None:
    """Back to SCHED_OTHER for the calling thread (and whatever it starts from now on).

    A process started from a SCHED_FIFO thread inherits its policy: a busy child at the
    loop's priority is not "load", it starves the cell's real-time threads and trips the
    kernel's real-time throttling (stalls of up to a second).
    """
    if hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


class Periodic:
    """Runs ``step(slot, deadline_ns)`` every ``period`` until ``stop()`` or ``should_stop()``.

    ``slot`` is the index of the period the cycle belongs to (it jumps by the
    number of skipped slots after an overrun), ``deadline_ns`` that slot's
    nominal start (``t0 + slot·period`` on ``perf_counter_ns``, which is
    CLOCK_MONOTONIC like ``time.monotonic_ns``): the instant the cycle's
    outputs are meant for, free of scheduling jitter. Compute time and the
    lateness of each start are recorded; ``spin_ns`` of busy-wait precede each
    deadline.
    """

    def __init__(
        self,
        rate_hz: float,
        spin_us: float = 300.0,
        gc_off: bool = True,
        window: int = 4096,
        history: bool = False,
        clock_ns: Callable[[], int] = time.perf_counter_ns,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not 1.0 <= rate_hz <= 10_000.0:
            raise ValueError(f"rate {rate_hz} Hz out of range")
        self.period_ns = round(1e9 / rate_hz)
        self.spin_ns = int(spin_us * 1e3)
        self.gc_off = gc_off
        # The wall clock and the sleep, injectable: a test runs the scheduler on simulated
        # time (a cycle "costs" what the test says) to show how it behaves when late.
        self._clock_ns = clock_ns
        self._sleep = sleep
        # ``window``: how many recent cycles the published percentiles cover (computed on
        # the cycle's thread: a window of a whole run would cost milliseconds each time).
        # ``history``: also keep every cycle's lateness and compute time, for a benchmark.
        self.history: tuple[list[int], list[int]] | None = ([], []) if history else None
        # A phase change asked for (``shift``), applied a little per cycle: the per-cycle
        # shift is itself ramped (see ``shift``).
        self._shift_pending_ns = 0
        self._shift_rate_ns = 0.0
        self.max_shift_per_cycle_ns = self.period_ns / 100  # 1 % of a period
        self.shift_ramp_ns = self.period_ns / 2500  # per cycle, per cycle
        self.stats = CycleStats(
            rate_hz=rate_hz,
            window=window,
            lateness_ns=Window(window),
            compute_ns=Window(window),
        )
        self._stop = False

    def shift(self, ns: int) -> None:
        """Move the deadlines ``ns`` later (earlier if negative); replaces a shift not
        yet done.

        The period changes by at most ``max_shift_per_cycle_ns`` (1 %), and that change
        itself ramps by ``shift_ramp_ns`` per cycle (0.04 %): whoever differentiates
        the targets' stamps (the drivers' stream checks) sees the stamps' spacing
        change smoothly, not a step (a step of 1 % in the spacing of a track moving
        at 0.5 m/s reads as 1.25 m/s² and a target was refused for it). A 2 ms shift
        at 250 Hz takes ~0.3 s.
        """
        self._shift_pending_ns = int(ns)

    @property
    def shifting(self) -> bool:
        """A phase shift is under way."""
        return self._shift_pending_ns != 0 or self._shift_rate_ns != 0.0

    def _shift_step(self) -> int:
        """This cycle's part of the shift, ns (a discrete trapezoid: ramp, cruise, brake)."""
        rem = self._shift_pending_ns
        a, vmax, v0 = self.shift_ramp_ns, self.max_shift_per_cycle_ns, self._shift_rate_ns
        # The rate from which braking at ``a`` per cycle covers ``rem`` exactly.
        k = math.sqrt(2.0 * abs(rem) / a + 0.25) - 0.5
        v = min(max(math.copysign(k * a, rem) if rem else 0.0, v0 - a), v0 + a)
        v = min(max(v, -vmax), vmax)
        d = round(v)
        if rem and (d > 0) == (rem > 0) and abs(d) >= abs(rem):
            d = rem  # arrives (the rate is then at most one ramp step)
            v = float(d)
        rem -= d  # braking from a replaced shift may overshoot: then it comes back
        if rem == 0 and abs(v) <= a:
            v = 0.0
        self._shift_rate_ns = v
        self._shift_pending_ns = rem
        return d

    def stop(self) -> None:
        self._stop = True

    def run(
        self,
        step: Callable[[int, int], None],
        should_stop: Callable[[], bool] = lambda: False,
        max_cycles: int | None = None,
    ) -> CycleStats:
        clock, sleep = self._clock_ns, self._sleep
        period, spin = self.period_ns, self.spin_ns
        stats = self.stats
        lateness, compute = stats.lateness_ns, stats.compute_ns
        gc_was_enabled = gc.isenabled()
        if self.gc_off:
            gc.collect()
            gc.freeze()
            gc.disable()
        try:
            t0 = clock()
            k = 0
            deadline = t0
            while not self._stop and not should_stop():
                now = clock()
                # Sleep most of the way, then spin to the deadline.
                remaining = deadline - now
                if remaining > spin:
                    sleep((remaining - spin) / 1e9)
                while clock() < deadline:
                    pass
                start = clock()
                late = start - deadline
                step(k, deadline)
                end = clock()
                lateness.append(late)
                compute.append(end - start)
                if self.history is not None:
                    self.history[0].append(late)
                    self.history[1].append(end - start)
                stats.lateness_max_ns = max(stats.lateness_max_ns, late)
                stats.compute_max_ns = max(stats.compute_max_ns, end - start)
                stats.cycles += 1
                k += 1
                if max_cycles is not None and stats.cycles >= max_cycles:
                    break
                deadline += period
                if self._shift_pending_ns or self._shift_rate_ns:
                    deadline += self._shift_step()
                # Overrun: skip the slots already past, count them, re-align.
                if end > deadline:
                    missed = (end - deadline) // period + 1
                    stats.missed_deadlines += int(missed)
                    stats.consecutive_misses += int(missed)
                    stats.max_consecutive_misses = max(
                        stats.max_consecutive_misses, stats.consecutive_misses
                    )
                    deadline += missed * period
                    k += int(missed)
                else:
                    stats.consecutive_misses = 0
        finally:
            if self.gc_off:
                gc.unfreeze()
                if gc_was_enabled:
                    gc.enable()
                with contextlib.suppress(Exception):
                    gc.collect()
        return stats


class PhaseLock:
    """Places the loop's cycle just ahead of the robot's, from the ages the driver reports.

    The EGM driver answers each robot datagram with the newest target it has and
    reports how long that target had been waiting (``RobotFeedback.target_age_us``,
    both ends on the driver's clock: no clock is shared between hosts). With the
    loop and the robot both at 250 Hz on independent clocks the wait is set by
    their phase, anywhere in 0..4 ms, and a run's end-to-end latency with it. This
    keeps the wait near ``margin`` (the margin absorbs the cycle's compute
    jitter): every ``window`` ages it takes their circular mean (ages wrap at the
    period: a target arriving just after a datagram waits almost a period) and
    asks :meth:`Periodic.shift` for the difference (later when the targets wait
    too long). Pure: fed ages, returns shifts.
    """

    def __init__(self, period_ns: int, margin_ns: int, window: int = 50) -> None:
        if not 0 <= margin_ns < period_ns:
            raise ValueError(f"margin {margin_ns} ns must be within the period {period_ns} ns")
        self.period_ns = period_ns
        self.margin_ns = margin_ns
        self.window = window
        self._c = 0.0
        self._s = 0.0
        self._n = 0
        self.last_wait_ns: float | None = None  # circular mean of the last full window
        self.shifts = 0

    def reset(self) -> None:
        """Forget the ages so far (they were measured while the phase moved)."""
        self._c = self._s = 0.0
        self._n = 0

    def add(self, age_ns: float) -> int:
        """One reported age; returns a shift to ask for (0: none yet)."""
        if not 0.0 < age_ns < 4 * self.period_ns:
            return 0  # no target used, or a stale one: says nothing about the phase
        w = 2.0 * math.pi * (age_ns % self.period_ns) / self.period_ns
        self._c += math.cos(w)
        self._s += math.sin(w)
        self._n += 1
        if self._n < self.window:
            return 0
        angle = math.atan2(self._s, self._c) % (2.0 * math.pi)
        self._c = self._s = 0.0
        self._n = 0
        wait = angle / (2.0 * math.pi) * self.period_ns
        self.last_wait_ns = wait
        err = wait - self.margin_ns
        half = self.period_ns / 2
        err = (err + half) % self.period_ns - half  # the shortest way round
        if abs(err) < 0.02 * self.period_ns:
            return 0  # within 80 µs at 250 Hz: leave it
        self.shifts += 1
        return int(err)
