"""A fixed-rate cycle in Python: absolute deadlines, sleep then spin, missed slots counted.

Facts behind the design (``specs/runtime.md``): sleeping to the deadline
alone is 165 µs late at the median and 0.6 ms at p99 on this kind of VM;
sleeping to ``deadline − spin`` then spinning gives ~0.2 µs median lateness;
``gc.freeze()`` + ``gc.disable()`` keeps collections out of the cycle; never
spin a whole period under SCHED_FIFO (real-time throttling stalls ~50 ms/s).

Deadlines are absolute (``t0 + k·period`` on ``perf_counter_ns``), so lateness
never accumulates. A cycle that overruns its slot skips the missed slots
(counted in ``missed_deadlines``) and re-aligns to the next one: the callback
always sees the true elapsed time.
"""

from __future__ import annotations

import contextlib
import gc
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


@dataclass
class CycleStats:
    """Timing of a periodic task (what the loop publishes and the bench reports)."""

    rate_hz: float
    cycles: int = 0
    missed_deadlines: int = 0
    consecutive_misses: int = 0
    max_consecutive_misses: int = 0
    window: int = 4096
    lateness_ns: deque[int] = field(default_factory=lambda: deque(maxlen=4096))
    compute_ns: deque[int] = field(default_factory=lambda: deque(maxlen=4096))
    lateness_max_ns: int = 0
    compute_max_ns: int = 0

    def percentile_us(self, which: str, q: float) -> float:
        data = self.lateness_ns if which == "lateness" else self.compute_ns
        if not data:
            return 0.0
        return float(np.percentile(np.fromiter(data, dtype=float), q)) / 1e3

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
    ) -> None:
        if not 1.0 <= rate_hz <= 10_000.0:
            raise ValueError(f"rate {rate_hz} Hz out of range")
        self.period_ns = round(1e9 / rate_hz)
        self.spin_ns = int(spin_us * 1e3)
        self.gc_off = gc_off
        # ``window``: how many recent cycles the published percentiles cover (computed on
        # the cycle's thread: a window of a whole run would cost milliseconds each time).
        # ``history``: also keep every cycle's lateness and compute time, for a benchmark.
        self.history: tuple[list[int], list[int]] | None = ([], []) if history else None
        self.stats = CycleStats(
            rate_hz=rate_hz,
            window=window,
            lateness_ns=deque(maxlen=window),
            compute_ns=deque(maxlen=window),
        )
        self._stop = False

    def stop(self) -> None:
        self._stop = True

    def run(
        self,
        step: Callable[[int, int], None],
        should_stop: Callable[[], bool] = lambda: False,
        max_cycles: int | None = None,
    ) -> CycleStats:
        clock = time.perf_counter_ns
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
                    time.sleep((remaining - spin) / 1e9)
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
