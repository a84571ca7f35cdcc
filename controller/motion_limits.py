"""Per-cycle position, speed and acceleration limiting of joint-like axes.

Pure numpy, shared by the robot IK (axes A1..A6 + track) and the Stewart legs.

The limiter is *braking-aware*: the speed allowed this cycle is also bounded by
what still lets the axis stop before its position limit at the allowed
deceleration, so an axis that starts within its limits and at a feasible speed
never needs an impossible stop later. With ``v`` the speed chosen this cycle,
``d`` the distance left to the limit, ``a`` the deceleration and ``dt`` the
period, the condition ``v·dt + v²/(2a) ≤ d`` bounds the discrete braking
distance (Σ_j (v − j·a·dt)·dt ≤ v²/(2a)); by induction it stays compatible
with the acceleration bound on every following cycle.

Priority when bounds conflict (only if the start state is already
inconsistent): position over speed over acceleration. An axis that starts
beyond a position limit is brought back at the allowed speed, never made to
jump; otherwise the result is always inside the position and speed limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class LimitedStep:
    """One limited cycle: the position and speed to command, and what was clamped.

    ``clamped`` is a boolean mask per axis; ``any_clamped`` says whether the
    command differs from the request at all.
    """

    position: FloatArray
    speed: FloatArray
    clamped: NDArray[np.bool_]

    @property
    def any_clamped(self) -> bool:
        return bool(self.clamped.any())


def braking_speed_bound(distance: FloatArray, accel_max: FloatArray, dt_s: float) -> FloatArray:
    """Largest speed towards a limit ``distance`` away that can still stop in time.

    Solves ``v·dt + v²/(2a) = d`` for ``v ≥ 0``; 0 where ``d ≤ 0``.
    """
    d = np.maximum(distance, 0.0)
    a = accel_max
    return np.asarray(a * (-dt_s + np.sqrt(dt_s * dt_s + 2.0 * d / a)), dtype=np.float64)


def step_window(
    previous: FloatArray,
    previous_speed: FloatArray,
    dt_s: float,
    lower: FloatArray,
    upper: FloatArray,
    speed_max: FloatArray,
    accel_max: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Positions reachable this cycle within every limit: ``(low, high)`` per axis.

    The speed window is the acceleration window ``v_prev ± a·dt`` clipped into
    the higher-priority window (speed, and braking before the position
    limits), which always holds 0; clipping keeps ``low ≤ high``.
    ``lower``/``upper`` already include any margin.
    """
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    # Inlined braking bounds (see braking_speed_bound): this runs every cycle.
    a = accel_max
    dt2 = dt_s * dt_s
    up = np.maximum(upper - previous, 0.0)
    dn = np.maximum(previous - lower, 0.0)
    v_hi = np.minimum(speed_max, a * (np.sqrt(dt2 + 2.0 * up / a) - dt_s))
    v_lo = np.maximum(-speed_max, -a * (np.sqrt(dt2 + 2.0 * dn / a) - dt_s))
    dv = a * dt_s
    lo = np.minimum(np.maximum(previous_speed - dv, v_lo), v_hi)
    hi = np.minimum(np.maximum(previous_speed + dv, v_lo), v_hi)
    # Clip to the position limits, except on the side an axis is already beyond
    # (an inconsistent start): there it comes back at the allowed speed, no jump
    # (beyond a limit the braking bound is 0, so the window starts at ``previous``).
    low = np.maximum(previous + lo * dt_s, np.minimum(lower, previous))
    high = np.minimum(previous + hi * dt_s, np.maximum(upper, previous))
    low = np.minimum(low, high)  # rounding only: the windows are consistent by construction
    return np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)


def limit_step(
    target: FloatArray,
    previous: FloatArray,
    previous_speed: FloatArray,
    dt_s: float,
    lower: FloatArray,
    upper: FloatArray,
    speed_max: FloatArray,
    accel_max: FloatArray,
    *,
    tol: float = 1e-12,
) -> LimitedStep:
    """Move from ``previous`` towards ``target`` within every per-cycle limit.

    Arrays have one entry per axis (any consistent units: m, rad, per s, per s²).
    ``lower``/``upper`` already include any margin. Returns the commanded
    position (``target`` clipped into :func:`step_window`) and the speed
    ``(position − previous)/dt``.
    """
    low, high = step_window(previous, previous_speed, dt_s, lower, upper, speed_max, accel_max)
    pos = np.minimum(np.maximum(target, low), high)
    v = (pos - previous) / dt_s
    clamped = np.abs(pos - target) > tol
    return LimitedStep(position=pos, speed=v, clamped=clamped)
