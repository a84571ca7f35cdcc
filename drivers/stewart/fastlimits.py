"""The leg stream's per-sample arithmetic, compiled: :class:`~drivers.stewart.safety.LegStream`.

Each stream period the driver moves six legs towards a reference within the ramp or
tracking limits and then through :func:`controller.stewart_kinematics.limit_leg_step`
(stroke with margin, speed, acceleration, braking-aware: ``controller.motion_limits``).
In numpy that is some thirty calls on six-element arrays, ~0.1 ms of the stream thread at
250 Hz; these kernels do the same element-wise IEEE arithmetic in the same order, so the
samples are the same to the bit (tests compare them over many random states,
``tests/drivers/stewart/test_fastlimits.py``). Every sample is still audited
independently (:class:`~drivers.stewart.safety.StreamAudit`) before it is sent.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from controller._jit import jit

FloatArray = NDArray[np.float64]


@jit
def _limit(
    target: FloatArray,
    prev: FloatArray,
    prev_v: FloatArray,
    dt: float,
    lower: FloatArray,
    upper: FloatArray,
    speed_max: FloatArray,
    accel_max: FloatArray,
    tol: float,
    out_l: FloatArray,
    out_v: FloatArray,
) -> bool:
    """``controller.motion_limits.limit_step`` element by element; True if any leg clamped."""
    clamped = False
    dt2 = dt * dt
    for i in range(target.shape[0]):
        a = accel_max[i]
        up = max(upper[i] - prev[i], 0.0)
        dn = max(prev[i] - lower[i], 0.0)
        v_hi = min(speed_max[i], a * (math.sqrt(dt2 + 2.0 * up / a) - dt))
        v_lo = max(-speed_max[i], -a * (math.sqrt(dt2 + 2.0 * dn / a) - dt))
        dv = a * dt
        lo = min(max(prev_v[i] - dv, v_lo), v_hi)
        hi = min(max(prev_v[i] + dv, v_lo), v_hi)
        low = max(prev[i] + lo * dt, min(lower[i], prev[i]))
        high = min(prev[i] + hi * dt, max(upper[i], prev[i]))
        low = min(low, high)
        pos = min(max(target[i], low), high)
        out_l[i] = pos
        out_v[i] = (pos - prev[i]) / dt
        if abs(pos - target[i]) > tol:
            clamped = True
    return clamped


@jit
def stream_step(
    l: FloatArray,  # the leg lengths, as in LegStream
    v: FloatArray,
    w: FloatArray,
    ref: FloatArray,
    vref: FloatArray,
    dt: float,
    v_rel: float,
    a_rel: float,
    lower: FloatArray,
    upper: FloatArray,
    speed_max: FloatArray,
    accel_max: FloatArray,
    tol: float,
) -> tuple[bool, float]:
    """One :meth:`LegStream.step` sample in place (``l``, ``v``, ``w``): (clamped, error)."""
    n = l.shape[0]
    request = np.empty(n)
    for i in range(n):
        e = ref[i] - vref[i] * dt - l[i]
        d = max(abs(e), 0.0)
        bound = a_rel * (-dt + math.sqrt(dt * dt + 2.0 * d / a_rel))
        s = 1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)
        w_des = s * min(v_rel, bound)
        wi = min(max(w_des, w[i] - a_rel * dt), w[i] + a_rel * dt)
        request[i] = l[i] + (vref[i] + wi) * dt
    if not np.all(np.isfinite(request)):
        return False, math.nan  # limit_leg_step refuses it: the caller raises, nothing changed
    new_l = np.empty(n)
    new_v = np.empty(n)
    clamped = _limit(request, l, v, dt, lower, upper, speed_max, accel_max, tol, new_l, new_v)
    err = 0.0
    for i in range(n):
        l[i] = new_l[i]
        v[i] = new_v[i]
        w[i] = new_v[i] - vref[i]
        err = max(err, abs(ref[i] - new_l[i]))
    return clamped, err


@jit
def stream_stop(
    l: FloatArray,
    v: FloatArray,
    w: FloatArray,
    dt: float,
    lower: FloatArray,
    upper: FloatArray,
    speed_max: FloatArray,
    accel_max: FloatArray,
    tol: float,
) -> bool:
    """One :meth:`LegStream.stop` sample in place: decelerate at the limit; clamped?"""
    n = l.shape[0]
    request = np.empty(n)
    for i in range(n):
        dv = min(abs(v[i]), accel_max[i] * dt)
        s = 1.0 if v[i] > 0.0 else (-1.0 if v[i] < 0.0 else 0.0)
        request[i] = l[i] + (v[i] - s * dv) * dt
    if not np.all(np.isfinite(request)):
        return True  # (cannot happen from a finite state) the caller checks the lengths
    new_l = np.empty(n)
    new_v = np.empty(n)
    clamped = _limit(request, l, v, dt, lower, upper, speed_max, accel_max, tol, new_l, new_v)
    for i in range(n):
        l[i] = new_l[i]
        v[i] = new_v[i]
        w[i] = new_v[i]
    return clamped
