"""Link statistics shared by every driver: period jitter, loss, duplicates, reordering.

Pure bookkeeping on numbers handed in (no clock read here): the caller passes
arrival times from its own clock and the sender's sequence numbers.
"""

from __future__ import annotations

import math
from collections import deque


class PeriodStats:
    """Arrival periods over a sliding window: rate, median, p99 and jitter (µs)."""

    def __init__(self, window: int = 2048) -> None:
        self._periods_ns: deque[int] = deque(maxlen=window)
        self._last_ns: int | None = None
        self.count = 0

    def add(self, t_ns: int) -> None:
        if self._last_ns is not None:
            self._periods_ns.append(t_ns - self._last_ns)
        self._last_ns = t_ns
        self.count += 1

    def reset(self) -> None:
        self._periods_ns.clear()
        self._last_ns = None

    def _sorted(self) -> list[int]:
        return sorted(self._periods_ns)

    @property
    def median_us(self) -> float:
        s = self._sorted()
        return s[len(s) // 2] / 1e3 if s else math.nan

    def percentile_us(self, q: float) -> float:
        s = self._sorted()
        if not s:
            return math.nan
        i = min(len(s) - 1, max(0, math.ceil(q / 100.0 * len(s)) - 1))
        return s[i] / 1e3

    @property
    def rate_hz(self) -> float:
        m = self.median_us
        return 1e6 / m if m and m > 0 and not math.isnan(m) else 0.0

    @property
    def jitter_us_p99(self) -> float:
        """p99 of |period − median period|."""
        s = self._sorted()
        if not s:
            return math.nan
        med = s[len(s) // 2]
        dev = sorted(abs(p - med) for p in s)
        i = min(len(dev) - 1, max(0, math.ceil(0.99 * len(dev)) - 1))
        return dev[i] / 1e3


class SequenceTracker:
    """Loss, duplicates and reordering of a sender's sequence numbers (with wrap).

    ``modulus`` is the counter's range (2**32 for EGM's uint32 seqno). A jump
    back by more than ``reset_window`` is taken as a new session (the sender
    restarted its counter), not as reordering.
    """

    def __init__(self, modulus: int = 2**32, reset_window: int = 1000) -> None:
        self.modulus = modulus
        self.reset_window = reset_window
        self.highest: int | None = None
        self.received = 0
        self.lost = 0
        self.duplicates = 0
        self.reordered = 0
        self.resets = 0
        self._recent: deque[int] = deque(maxlen=64)

    def add(self, seq: int) -> str:
        """Record one sequence number; returns ``"new"``, ``"dup"``, ``"late"`` or ``"reset"``."""
        self.received += 1
        if self.highest is None:
            self.highest = seq
            self._recent.append(seq)
            return "new"
        delta = (seq - self.highest) % self.modulus
        if delta == 0 or seq in self._recent:
            self.duplicates += 1
            return "dup"
        if delta < self.modulus // 2:
            self.lost += delta - 1
            self.highest = seq
            self._recent.append(seq)
            return "new"
        back = self.modulus - delta
        if back > self.reset_window:
            self.resets += 1
            self.highest = seq
            self._recent.clear()
            self._recent.append(seq)
            return "reset"
        # A late packet fills a gap previously counted as lost.
        self.reordered += 1
        self.lost = max(0, self.lost - 1)
        self._recent.append(seq)
        return "late"

    @property
    def loss_ratio(self) -> float:
        expected = self.received - self.duplicates + self.lost
        return self.lost / expected if expected > 0 else 0.0
