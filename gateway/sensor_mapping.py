"""Sensor samples measured in the cell, seen as the simulated vehicle would measure them in W.

The sensor head H rides the robot's flange in the lab cell C: its IMU, baro,
GPS (or its stand-in) and camera measure the *cell's* motion, at the cell's
scale ``s`` (cell length per world length; time is not scaled). The flight
computer flies the vehicle in the scenario's world W. This module maps each
sample back (``p_C = R_CW·s·p_W + t_CW``, see :class:`CellMapping`), with the
vehicle body B ≡ H (``X_BH`` identity, checked):

* GPS: position and velocity through the inverse mapping; accuracies ÷ s.
* Baro: the altitude is a cell height: ``z_W = (z_C − t_z)/s``.
* Attitude: ``R_WB = R_CWᵀ·R_CH``; body rates unchanged (time is not scaled).
* IMU: gyro unchanged. The accelerometer measures the specific force of the
  cell's motion, ``f_H = R_CHᵀ(a_C + g·e_z)``; the vehicle's is
  ``f_B = R_WBᵀ(a_W + g·e_z)`` with ``a_W = R_CWᵀ·a_C/s``. With ``R_CW``
  keeping z vertical (checked) this is ``f_B = f_H/s + g·(1 − 1/s)·R_CHᵀ·e_z``:
  the head's attitude in the cell is needed, and the robot's measured joints
  give it (forward kinematics) — more accurate than any estimate.
* Camera (LANDING_TARGET): angles unchanged (the head-to-deck geometry is a
  scaled copy), distance and relative position ÷ s.

When the platform cannot reproduce the deck's motion (a deck drifting past its
stroke), the loop's allocation moves the head by the remainder, ``c(t)`` in C,
so that the head keeps its pose *relative to the deck*
(:class:`controller.cell_mapping.CellMapping`, "Allocation"). The head then
measures the vehicle's motion plus ``c``: :class:`OffsetHistory` keeps ``c`` per
loop cycle, and GPS, baro and IMU take it off (``p − c``, ``v − ċ``, and
``f − R_CHᵀ·c̈``) before mapping. The camera needs nothing: the platform moved
by the same ``c`` as the head. Without this a deck drifting at 0.5 m/s dragged
the navigation estimate 0.6 m/s off the vehicle (``paper-moving`` on the cell's
sensors).

Stamps are kept: every sample stays on the gateway's clock.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from controller.cell_mapping import CellMapping
from controller.params import GRAVITY_MPS2
from hilmsg.errors import ConfigError
from hilmsg.frames import Quat, Vec3
from hilmsg.sensors import AttitudeSample, BaroSample, GpsFix, ImuSample, LandingTargetFix


def _v3(a: np.ndarray) -> Vec3:
    return (float(a[0]), float(a[1]), float(a[2]))


def quat_from_matrix(R: np.ndarray) -> Quat:
    tr = float(R[0, 0] + R[1, 1] + R[2, 2])
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s)
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2.0
        q = ((R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s)
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2.0
        q = ((R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s)
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2.0
        q = ((R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s)
    n = math.sqrt(sum(x * x for x in q))
    sign = 1.0 if q[0] >= 0.0 else -1.0
    return (sign * q[0] / n, sign * q[1] / n, sign * q[2] / n, sign * q[3] / n)


def matrix_from_quat(q: Quat) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True, slots=True, eq=False)
class HeadOffset:
    """The allocation's shift of the head in C at one instant: position, speed, acceleration."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray


NO_OFFSET = HeadOffset(np.zeros(3), np.zeros(3), np.zeros(3))


class OffsetHistory:
    """``c(t)``, the head's offset in C commanded each loop cycle (see the module doc).

    :meth:`at` interpolates it at a sample's instant, with its speed and acceleration
    from the neighbouring cycles (finite differences: the allocation makes ``c``
    smooth, ``gateway.loop.DeckAllocator``). Held beyond the newest record.
    Not thread-safe: the loop's cycle owns it.
    """

    def __init__(self, keep: int = 500) -> None:
        self.keep = keep
        self._t: list[int] = []
        self._p: list[np.ndarray] = []

    def clear(self) -> None:
        self._t.clear()
        self._p.clear()

    def record(self, stamp_ns: int, p_C: np.ndarray) -> None:
        if self._t and stamp_ns <= self._t[-1]:
            return  # one record per instant, in order
        self._t.append(stamp_ns)
        self._p.append(np.array(p_C[:3], dtype=np.float64))
        if len(self._t) > 2 * self.keep:
            del self._t[: self.keep], self._p[: self.keep]

    def at(self, stamp_ns: int) -> HeadOffset:
        t, p = self._t, self._p
        n = len(t)
        if n == 0:
            return NO_OFFSET
        if n == 1 or stamp_ns >= t[-1]:
            return HeadOffset(p[-1], np.zeros(3), np.zeros(3))
        i = max(1, bisect.bisect_right(t, stamp_ns))  # t[i-1] <= stamp < t[i] (or before t[0])
        h = (t[i] - t[i - 1]) * 1e-9
        v = (p[i] - p[i - 1]) / h
        w = min(max((stamp_ns - t[i - 1]) * 1e-9 / h, 0.0), 1.0)
        pos = p[i - 1] + w * (p[i] - p[i - 1])
        a = np.zeros(3)
        if i >= 2:
            h0 = (t[i - 1] - t[i - 2]) * 1e-9
            a = 2.0 * (v - (p[i - 1] - p[i - 2]) / h0) / (h0 + h)
        return HeadOffset(pos, v, a)


class SensorMapper:
    """Maps cell-frame samples to the world frame of the scenario (see the module doc)."""

    def __init__(self, mapping: CellMapping, gravity_mps2: float = GRAVITY_MPS2) -> None:
        R = mapping.X_CW[:3, :3]
        if abs(R[2, 2] - 1.0) > 1e-9:
            raise ConfigError(
                "the world→cell mapping must keep z vertical (a yaw-only rotation): gravity "
                "would otherwise point elsewhere in the two frames"
            )
        if not np.allclose(mapping.X_BH, np.eye(4), atol=1e-12):
            raise ConfigError("the sensor head must be the vehicle's reference (X_BH = identity)")
        self.mapping = mapping
        self.s = mapping.scale
        self.R_CW = R
        self.t_z = float(mapping.X_CW[2, 3])
        self.g = gravity_mps2

    def gps(self, m: GpsFix, offset: HeadOffset = NO_OFFSET) -> GpsFix:
        """``offset``: the allocation's shift of the head when the fix was taken."""
        mp = self.mapping
        return dataclasses.replace(
            m,
            p_W_m=_v3(mp.cell_to_world_position(np.asarray(m.p_W_m) - offset.p)),
            v_W_mps=_v3(mp.cell_to_world_velocity(np.asarray(m.v_W_mps) - offset.v)),
            h_acc_m=m.h_acc_m / self.s,
            v_acc_m=m.v_acc_m / self.s,
        )

    def baro(self, m: BaroSample, offset: HeadOffset = NO_OFFSET) -> BaroSample:
        z = m.altitude_m - float(offset.p[2])
        return dataclasses.replace(m, altitude_m=(z - self.t_z) / self.s)

    def attitude(self, m: AttitudeSample) -> AttitudeSample:
        R_CH = matrix_from_quat(m.q_WB)
        return dataclasses.replace(m, q_WB=quat_from_matrix(self.R_CW.T @ R_CH))

    def imu(self, m: ImuSample, R_CH: np.ndarray, offset: HeadOffset = NO_OFFSET) -> ImuSample:
        """``R_CH``: the head's attitude in the cell when the sample was taken."""
        f_H = np.asarray(m.accel_B_mps2) - R_CH.T @ offset.a
        f_B = f_H / self.s + self.g * (1.0 - 1.0 / self.s) * R_CH[2, :]
        return dataclasses.replace(m, accel_B_mps2=_v3(f_B))

    def landing(self, m: LandingTargetFix) -> LandingTargetFix:
        d = None if m.distance_m is None else m.distance_m / self.s
        p = m.p_BD_m
        return dataclasses.replace(
            m, distance_m=d, p_BD_m=(p[0] / self.s, p[1] / self.s, p[2] / self.s)
        )
