"""Unit quaternions ``(w, x, y, z)``: the few operations pose mode needs (driver and emulator)."""

from __future__ import annotations

import math
from collections.abc import Sequence

Q = tuple[float, float, float, float]


def quat_mul(a: Sequence[float], b: Sequence[float]) -> Q:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj(q: Sequence[float]) -> Q:
    return (q[0], -q[1], -q[2], -q[3])


def quat_log(q: Sequence[float]) -> tuple[float, float, float]:
    """Rotation vector (rad) of a unit quaternion, taking the short way."""
    w, x, y, z = q
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2 * x, 2 * y, 2 * z)
    angle = 2.0 * math.atan2(s, w)
    return (x / s * angle, y / s * angle, z / s * angle)


def quat_exp(r: Sequence[float]) -> Q:
    angle = math.sqrt(r[0] ** 2 + r[1] ** 2 + r[2] ** 2)
    if angle < 1e-12:
        return (1.0, 0.5 * r[0], 0.5 * r[1], 0.5 * r[2])
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), r[0] * s, r[1] * s, r[2] * s)


def quat_angle(a: Sequence[float], b: Sequence[float]) -> float:
    """Rotation angle (rad, 0..π) between two unit quaternions; sign-agnostic."""
    d = abs(sum(x * y for x, y in zip(a, b, strict=True)))
    return 2.0 * math.acos(min(1.0, d))
