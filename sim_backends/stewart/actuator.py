"""Six electric linear actuators: a position servo with speed and acceleration limits,
a first-order lag, and hard end stops. Pure functions of state and inputs (no clock).

Per leg and per physics step ``dt`` (SI)::

    e     = setpoint − l
    v_des = sign(e) · min(v_max, |e|/τ, v_brake(|e|))      (servo with braking: no overshoot)
    v    += clip(v_des − v, ±a_max·dt)                      (acceleration limit)
    l    += v·dt, then end stops: l ∈ [end_min, end_max], v = 0 at a stop

``braking`` replaces ``v_des`` by 0 (a controlled stop: HOLD, FAULT, watchdog);
a *stuck* leg (an actuator fault) stops dead. ``v_brake`` is the discrete
braking bound of :func:`controller.motion_limits.braking_speed_bound`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller._jit import jit
from hilmsg.errors import ConfigError


@dataclass(frozen=True)
class ActuatorParams:
    """Physical capability of the legs (the installed unit's datasheet; these are typical)."""

    speed_max_mps: float = 0.6  # above the driver's 0.5 m/s, so legitimate commands are followed
    accel_max_mps2: float = 6.0
    lag_s: float = 0.008  # position loop time constant
    end_min_m: float = 1.2  # mechanical end stops (joint centre to joint centre)
    end_max_m: float = 1.8

    def __post_init__(self) -> None:
        for name in ("speed_max_mps", "accel_max_mps2", "lag_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"ActuatorParams.{name} must be finite and > 0, got {v!r}")
        if not (math.isfinite(self.end_min_m) and self.end_max_m > self.end_min_m > 0.0):
            raise ConfigError("ActuatorParams: need 0 < end_min_m < end_max_m")


@dataclass
class LegState:
    """Mutable state of the six legs (owned by one controller)."""

    lengths_m: list[float]
    speeds_mps: list[float]
    at_end_stop: list[bool]


def _brake(distance: float, accel: float, dt: float) -> float:
    d = max(distance, 0.0)
    return accel * (-dt + math.sqrt(dt * dt + 2.0 * d / accel))


def step_legs(
    p: ActuatorParams,
    s: LegState,
    setpoints_m: list[float],
    dt: float,
    *,
    braking: bool,
    stuck: int | None = None,
    speed_max_mps: float | None = None,
    accel_max_mps2: float | None = None,
) -> None:
    """Advance every leg by ``dt`` in place. ``speed_max_mps``/``accel_max_mps2`` lower
    the limits (the controller's own slow park); ``stuck`` freezes one leg (0..5)."""
    vmax = p.speed_max_mps if speed_max_mps is None else min(speed_max_mps, p.speed_max_mps)
    amax = p.accel_max_mps2 if accel_max_mps2 is None else min(accel_max_mps2, p.accel_max_mps2)
    dv_max = amax * dt
    for i in range(6):
        if i == stuck:
            s.speeds_mps[i] = 0.0
            continue
        l, v = s.lengths_m[i], s.speeds_mps[i]
        if braking:
            v_des = 0.0
        else:
            e = setpoints_m[i] - l
            mag = min(vmax, abs(e) / p.lag_s, _brake(abs(e), amax, dt))
            v_des = math.copysign(mag, e)
        v += max(-dv_max, min(dv_max, v_des - v))
        l += v * dt
        stop = False
        if l <= p.end_min_m:
            l, v, stop = p.end_min_m, max(v, 0.0), True
        elif l >= p.end_max_m:
            l, v, stop = p.end_max_m, min(v, 0.0), True
        s.lengths_m[i], s.speeds_mps[i], s.at_end_stop[i] = l, v, stop


# --- compiled: many physics steps of the controller in one call -------------------------------

# Layout of the kernel's float buffer: lengths, speeds, end-stop flags (0/1), setpoints.
BUF_LENGTHS, BUF_SPEEDS, BUF_END, BUF_SETPOINTS = 0, 6, 12, 18
BUF_SIZE = 24


@jit
def advance_legs(
    steps: int,
    buf: Any,
    park: Any,
    fparams: Any,
    iparams: Any,
) -> int:
    """``steps`` physics steps of :class:`~sim_backends.stewart.controller.StewartControllerCore`
    (its ``_physics_step``: park, hold at rest, end-of-braking and state transitions, with
    :func:`step_legs` inside, the same expressions in the same order), in place on ``buf``.

    ``fparams``: dt, speed_max, accel_max, lag, end_min, end_max, park_speed, park_accel,
    rest_speed, tracking_tol. ``iparams``: state, braking (0/1), stuck leg (−1: none), and
    the state codes PARKING, PARKED, ENGAGING, ENGAGED. ``iparams[0:2]`` are updated.

    Returns the steps taken, or ``-1 - k`` when step ``k`` left everything as it was (a
    fixed point: every later step would too, so the rest are skipped).
    """
    dt, p_vmax, p_amax, lag = fparams[0], fparams[1], fparams[2], fparams[3]
    end_min, end_max, park_v, park_a = fparams[4], fparams[5], fparams[6], fparams[7]
    rest, tol = fparams[8], fparams[9]
    state, braking, stuck = iparams[0], iparams[1] != 0, iparams[2]
    PARKING, PARKED, ENGAGING, ENGAGED = iparams[3], iparams[4], iparams[5], iparams[6]
    before = np.empty(BUF_SIZE)
    for k in range(steps):
        for i in range(BUF_SIZE):
            before[i] = buf[i]
        state0, braking0 = state, braking
        parking = state == PARKING
        if parking:
            for i in range(6):
                buf[BUF_SETPOINTS + i] = park[i]
        at_rest = True
        for i in range(6):
            if abs(buf[BUF_SPEEDS + i]) > rest:
                at_rest = False
        if braking and at_rest:
            for i in range(6):
                buf[BUF_SETPOINTS + i] = buf[BUF_LENGTHS + i]
        # step_legs
        vmax = min(park_v, p_vmax) if parking else p_vmax
        amax = min(park_a, p_amax) if parking else p_amax
        dv_max = amax * dt
        for i in range(6):
            if i == stuck:
                buf[BUF_SPEEDS + i] = 0.0
                continue
            ln, v = buf[BUF_LENGTHS + i], buf[BUF_SPEEDS + i]
            if braking:
                v_des = 0.0
            else:
                e = buf[BUF_SETPOINTS + i] - ln
                d = max(abs(e), 0.0)
                brake = amax * (-dt + math.sqrt(dt * dt + 2.0 * d / amax))
                mag = min(vmax, abs(e) / lag, brake)
                v_des = math.copysign(mag, e)
            v += max(-dv_max, min(dv_max, v_des - v))
            ln += v * dt
            stop = 0.0
            if ln <= end_min:
                ln, v, stop = end_min, max(v, 0.0), 1.0
            elif ln >= end_max:
                ln, v, stop = end_max, min(v, 0.0), 1.0
            buf[BUF_LENGTHS + i], buf[BUF_SPEEDS + i], buf[BUF_END + i] = ln, v, stop
        at_rest = True
        for i in range(6):
            if abs(buf[BUF_SPEEDS + i]) > rest:
                at_rest = False
        if braking and at_rest:
            braking = False
            for i in range(6):
                buf[BUF_SETPOINTS + i] = buf[BUF_LENGTHS + i]
        if parking:
            err = 0.0
            for i in range(6):
                err = max(err, abs(buf[BUF_LENGTHS + i] - park[i]))
            if err < 1e-5 and at_rest:
                state = PARKED
        elif state == ENGAGING:
            err = 0.0
            for i in range(6):
                err = max(err, abs(buf[BUF_LENGTHS + i] - buf[BUF_SETPOINTS + i]))
            if err <= tol:
                state = ENGAGED
        iparams[0], iparams[1] = state, 1 if braking else 0
        if state == state0 and braking == braking0:
            same = True
            for i in range(BUF_SIZE):
                if buf[i] != before[i]:
                    same = False
                    break
            if same:
                return -1 - k
    return steps
