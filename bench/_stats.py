"""Summary statistics shared by the benchmarks: medians and p99, never a lone mean."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def summary_us(samples_ns: Sequence[int] | np.ndarray, prefix: str) -> dict[str, float]:
    """``{prefix}_us_median``, ``_p99``, ``_max`` of samples given in nanoseconds."""
    a = np.asarray(samples_ns, dtype=float) / 1e3
    if a.size == 0:
        return {f"{prefix}_us_median": float("nan"), f"{prefix}_us_p99": float("nan")}
    return {
        f"{prefix}_us_median": round(float(np.median(a)), 3),
        f"{prefix}_us_p99": round(float(np.percentile(a, 99)), 3),
        f"{prefix}_us_max": round(float(a.max()), 3),
    }
