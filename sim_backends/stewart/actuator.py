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
