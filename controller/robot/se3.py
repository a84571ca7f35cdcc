"""Rigid transforms as 4×4 numpy arrays (``X_AB``: pose of frame B in frame A).

Small helpers for configuration and tests; the per-cycle math uses Pinocchio's
``SE3``. Rotations are 3×3, positions in m, angles in rad.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def rot_x(angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_rotation(roll: float, pitch: float, yaw: float) -> FloatArray:
    """``Rz(yaw)·Ry(pitch)·Rx(roll)`` (URDF ``rpy``, ZYX)."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def rotation_to_rpy(R: ArrayLike) -> tuple[float, float, float]:
    M = np.asarray(R, dtype=np.float64)
    pitch = math.asin(max(-1.0, min(1.0, -float(M[2, 0]))))
    return math.atan2(float(M[2, 1]), float(M[2, 2])), pitch, math.atan2(M[1, 0], M[0, 0])


def make_pose(R: ArrayLike | None = None, p: ArrayLike | None = None) -> FloatArray:
    """``X`` from a rotation (default identity) and a position (default 0)."""
    X = np.eye(4)
    if R is not None:
        X[:3, :3] = np.asarray(R, dtype=np.float64)
    if p is not None:
        X[:3, 3] = np.asarray(p, dtype=np.float64)
    return X


def pose_xyz_rpy(
    x: float = 0.0,
    y: float = 0.0,
    z: float = 0.0,
    roll: float = 0.0,
    pitch: float = 0.0,
    yaw: float = 0.0,
) -> FloatArray:
    """A pose from a position (m) and URDF-style roll/pitch/yaw (rad)."""
    return make_pose(rpy_to_rotation(roll, pitch, yaw), (x, y, z))


def inverse(X: ArrayLike) -> FloatArray:
    """``X_BA`` from ``X_AB``."""
    M = np.asarray(X, dtype=np.float64)
    out = np.eye(4)
    Rt = M[:3, :3].T
    out[:3, :3] = Rt
    out[:3, 3] = -Rt @ M[:3, 3]
    return out


def rotation_angle(Ra: ArrayLike, Rb: ArrayLike) -> float:
    """Angle (rad) of the rotation between two rotation matrices."""
    M = np.asarray(Ra, dtype=np.float64).T @ np.asarray(Rb, dtype=np.float64)
    c = (float(np.trace(M)) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))


def quat_from_rotation(R: ArrayLike) -> tuple[float, float, float, float]:
    """Unit quaternion ``(w, x, y, z)`` with ``w ≥ 0`` (RAPID and ``hilmsg`` order)."""
    M = np.asarray(R, dtype=np.float64)
    t = float(np.trace(M))
    if t > 0.0:
        s = math.sqrt(t + 1.0) * 2.0
        w, x, y, z = (
            0.25 * s,
            (M[2, 1] - M[1, 2]) / s,
            (M[0, 2] - M[2, 0]) / s,
            (M[1, 0] - M[0, 1]) / s,
        )
    elif M[0, 0] > M[1, 1] and M[0, 0] > M[2, 2]:
        s = math.sqrt(1.0 + M[0, 0] - M[1, 1] - M[2, 2]) * 2.0
        w, x, y, z = (
            (M[2, 1] - M[1, 2]) / s,
            0.25 * s,
            (M[0, 1] + M[1, 0]) / s,
            (M[0, 2] + M[2, 0]) / s,
        )
    elif M[1, 1] > M[2, 2]:
        s = math.sqrt(1.0 + M[1, 1] - M[0, 0] - M[2, 2]) * 2.0
        w, x, y, z = (
            (M[0, 2] - M[2, 0]) / s,
            (M[0, 1] + M[1, 0]) / s,
            0.25 * s,
            (M[1, 2] + M[2, 1]) / s,
        )
    else:
        s = math.sqrt(1.0 + M[2, 2] - M[0, 0] - M[1, 1]) * 2.0
        w, x, y, z = (
            (M[1, 0] - M[0, 1]) / s,
            (M[0, 2] + M[2, 0]) / s,
            (M[1, 2] + M[2, 1]) / s,
            0.25 * s,
        )
    n = math.sqrt(w * w + x * x + y * y + z * z)
    sign = 1.0 if w >= 0.0 else -1.0
    return (sign * w / n, sign * x / n, sign * y / n, sign * z / n)


def rotation_from_quat(q: ArrayLike) -> FloatArray:
    """Rotation matrix of a quaternion ``(w, x, y, z)`` (normalised first)."""
    w, x, y, z = (float(v) for v in np.asarray(q, dtype=np.float64))
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def frozen(X: ArrayLike, shape: tuple[int, ...] = (4, 4)) -> FloatArray:
    """A read-only float copy of ``X``, checked for shape and finiteness."""
    out = np.array(X, dtype=np.float64)
    if out.shape != shape or not np.all(np.isfinite(out)):
        raise ValueError(f"expected a finite array of shape {shape}, got {out!r}")
    out.setflags(write=False)
    return out


def is_rigid(X: ArrayLike, tol: float = 1e-9) -> bool:
    """True when ``X`` is a proper rigid transform (orthonormal, det +1, last row 0 0 0 1)."""
    M = np.asarray(X, dtype=np.float64)
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        return False
    R = M[:3, :3]
    return bool(
        np.allclose(R.T @ R, np.eye(3), atol=tol)
        and abs(np.linalg.det(R) - 1.0) < tol
        and np.allclose(M[3], (0.0, 0.0, 0.0, 1.0), atol=tol)
    )
