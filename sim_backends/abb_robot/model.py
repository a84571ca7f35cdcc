"""EGM's robot-side motion law, pure (no clock, no I/O): the emulated controller's cycle.

Per axis and cycle ``T`` (ABB's EGM motion law; its parameters and their defaults are in
``docs/egm/README.md``, sections 2 and 3)::

    k      = PosCorrGain × position gain                      (1/s)
    v_cmd  = ramp(t) · (k · (ref − q) + v_ref)                 ramp: 0 → 1 over the ramp-in time
    v_cmd  = clamp(v_cmd, ±MaxSpeedDeviation, ±axis speed)
    v      = v + α · (v_cmd − v),  α = 1 − exp(−2π f_c T)     low-pass ("Level 1 Filtering")
    q      = clamp(q + v · T, joint limits)                    (v = 0 at a limit)

The reference the law sees is the newest sensor datagram older than the dead
time (the emulator applies it). Convergence: every axis within its window
(±0.5° per joint, ±1 mm track; pose: ±1 mm, ±0.5°) for ``CondTime`` ends the
motion.

State vectors are SI: joint mode (A1..A6 rad, track m); pose mode keeps the
tool position (m) and orientation (quaternion w, x, y, z) plus the track.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from drivers.abb_egm.limits import JointLimits
from drivers.abb_egm.quat import quat_conj, quat_exp, quat_log, quat_mul
from hilmsg.errors import ConfigError

Vector = tuple[float, ...]


@dataclass(frozen=True)
class MotionParams:
    """The controller's EGM settings and RAPID arguments, SI (RAPID's degrees noted)."""

    pos_corr_gain: float = 1.0  # \PosCorrGain, 0..1
    position_gain: float = 5.0  # the EGM configuration's proportional position gain, 0..20
    lp_filter_hz: float = 20.0  # "Level 1 Filtering"
    # \MaxSpeedDeviation: ABB's default is only 1 °/s — the usual "robot far too slow".
    max_speed_deviation_rad_s: float = math.radians(1.0)
    # The same limit for linear axes (the track) and the pose mode's position: 1 mm/s.
    max_speed_deviation_mps: float = 0.001
    ramp_in_s: float = 0.5  # \RampInTime
    dead_time_s: float = 0.012  # reference in → applied (10–20 ms control lag)
    cond_time_s: float = 1.0  # \CondTime: convergence must hold this long to end the motion
    convergence_joint_rad: float = math.radians(0.5)
    convergence_linear_m: float = 0.001
    convergence_angle_rad: float = math.radians(0.5)
    comm_timeout_s: float = 1.0  # \CommTimeout: no sensor data this long → event 41822

    def __post_init__(self) -> None:
        if not 0.0 <= self.pos_corr_gain <= 1.0:
            raise ConfigError(f"pos_corr_gain {self.pos_corr_gain}: \\PosCorrGain is 0..1")
        if not 0.0 <= self.position_gain <= 20.0:
            raise ConfigError(f"position_gain {self.position_gain}: 0..20")
        if self.lp_filter_hz <= 0:
            raise ConfigError("lp_filter_hz must be > 0")
        if self.max_speed_deviation_rad_s <= 0 or self.max_speed_deviation_mps <= 0:
            raise ConfigError("MaxSpeedDeviation must be > 0")
        if min(self.ramp_in_s, self.dead_time_s, self.cond_time_s) < 0:
            raise ConfigError("ramp_in_s, dead_time_s and cond_time_s must be >= 0")
        if self.comm_timeout_s <= 0:
            raise ConfigError("comm_timeout_s must be > 0")

    @property
    def gain(self) -> float:
        return self.pos_corr_gain * self.position_gain


def _clamp(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)


class JointLaw:
    """The motion law on seven axes (A1..A6 rad, track m) with the robot's own limits."""

    def __init__(self, params: MotionParams, limits: JointLimits | None = None) -> None:
        self.params = params
        lim = limits or JointLimits()
        self.lower = lim.hard_lower
        self.upper = lim.hard_upper
        dev = (params.max_speed_deviation_rad_s,) * 6 + (params.max_speed_deviation_mps,)
        self.speed_cap = tuple(min(a, b) for a, b in zip(dev, lim.speed, strict=True))
        self.window = (params.convergence_joint_rad,) * 6 + (params.convergence_linear_m,)

    def step(
        self, q: Vector, v: Vector, ref: Vector, v_ref: Vector, ramp: float, dt: float
    ) -> tuple[Vector, Vector]:
        k = self.params.gain
        alpha = 1.0 - math.exp(-2.0 * math.pi * self.params.lp_filter_hz * dt)
        q_out = []
        v_out = []
        for i in range(7):
            cmd = _clamp(ramp * (k * (ref[i] - q[i]) + v_ref[i]), self.speed_cap[i])
            vi = v[i] + alpha * (cmd - v[i])
            qi = q[i] + vi * dt
            if qi < self.lower[i]:
                qi, vi = self.lower[i], 0.0
            elif qi > self.upper[i]:
                qi, vi = self.upper[i], 0.0
            q_out.append(qi)
            v_out.append(vi)
        return tuple(q_out), tuple(v_out)

    def converged(self, q: Vector, ref: Vector) -> bool:
        return all(abs(r - x) <= w for x, r, w in zip(q, ref, self.window, strict=True))


class PoseLaw:
    """The motion law in pose mode: position (m), orientation (rotation vector), track (m).

    ``v`` is (vx, vy, vz, wx, wy, wz, v_track); MaxSpeedDeviation bounds each
    component (mm/s and °/s as RAPID gives them, SI here).
    """

    def __init__(self, params: MotionParams, limits: JointLimits | None = None) -> None:
        self.params = params
        lim = limits or JointLimits()
        self.track = (lim.track_min_m, lim.track_max_m)
        lin, ang = params.max_speed_deviation_mps, params.max_speed_deviation_rad_s
        self.speed_cap = (lin, lin, lin, ang, ang, ang, min(lin, lim.track_speed_mps))

    def step(
        self, x: Vector, v: Vector, ref: Vector, v_ref: Vector, ramp: float, dt: float
    ) -> tuple[Vector, Vector]:
        k = self.params.gain
        alpha = 1.0 - math.exp(-2.0 * math.pi * self.params.lp_filter_hz * dt)
        err_rot = quat_log(quat_mul(ref[3:7], quat_conj(x[3:7])))
        err = (ref[0] - x[0], ref[1] - x[1], ref[2] - x[2], *err_rot, ref[7] - x[7])
        v_new = tuple(
            v[i] + alpha * (_clamp(ramp * (k * err[i] + v_ref[i]), self.speed_cap[i]) - v[i])
            for i in range(7)
        )
        p = tuple(x[i] + v_new[i] * dt for i in range(3))
        q = quat_mul(quat_exp(tuple(w * dt for w in v_new[3:6])), x[3:7])
        n = math.sqrt(sum(c * c for c in q))
        track = x[7] + v_new[6] * dt
        vt = v_new[6]
        if not self.track[0] <= track <= self.track[1]:
            track, vt = min(max(track, self.track[0]), self.track[1]), 0.0
        return (*p, *(c / n for c in q), track), (*v_new[:6], vt)

    def converged(self, x: Vector, ref: Vector) -> bool:
        p = self.params
        if math.dist(x[:3], ref[:3]) > p.convergence_linear_m:
            return False
        if abs(ref[7] - x[7]) > p.convergence_linear_m:
            return False
        d = abs(sum(a * b for a, b in zip(x[3:7], ref[3:7], strict=True)))
        return 2.0 * math.acos(min(1.0, d)) <= p.convergence_angle_rad


def ramp_factor(t_since_start_s: float, ramp_in_s: float) -> float:
    if ramp_in_s <= 0:
        return 1.0
    return min(1.0, max(0.0, t_since_start_s / ramp_in_s))


def pad(values: Sequence[float], n: int, fill: Sequence[float]) -> Vector:
    """``values`` completed to ``n`` entries from ``fill`` (a reference with fewer axes)."""
    return tuple(values[i] if i < len(values) else fill[i] for i in range(n))
