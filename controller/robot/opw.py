"""Closed-form kinematics of an ortho-parallel arm with a spherical wrist (OPW).

Equations after M. Brandstötter, A. Angerer, M. Hofbaur, "An analytical
solution of the inverse kinematics problem of industrial serial manipulators
with an ortho-parallel basis and a spherical wrist", Austrian Robotics
Workshop 2014; parameters and joint convention as in
:class:`controller.robot.params.OpwGeometry` (``joint = sign·(θ + offset)``).

Frames: the pose ``X_RF`` is the flange F (tool0) in the robot base R, the
arm's own base (no track, no tool). Solutions are returned as an (8, 6) array
of joint values (rad), NaN rows where a branch does not exist; every row is
wrapped to (−π, π], and callers unwrap A4/A6 into their ranges
(:func:`unwrap_to_limits`).

Branch index ``k`` (0..7) = ``4·shoulder + 2·elbow + wrist``: shoulder 0 is
"front" (wrist centre in front of A1), elbow 0 "up" (the first elbow root of
that shoulder), wrist 0 has ``sin θ5 ≥ 0``. :func:`branch_of` gives the branch of
a joint vector, used to refuse branch switches mid-motion.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.robot.params import OpwGeometry

FloatArray = NDArray[np.float64]

__all__ = ["branch_of", "opw_fk", "opw_ik", "unwrap_to_limits", "wrist_centre"]


def _theta(geom: OpwGeometry, q: FloatArray) -> FloatArray:
    signs = np.asarray(geom.signs, dtype=np.float64)
    return np.asarray(q * signs - np.asarray(geom.offsets), dtype=np.float64)


def opw_fk(geom: OpwGeometry, q: ArrayLike) -> FloatArray:
    """Flange pose ``X_RF`` (4×4) for joints ``q`` (rad, A1..A6)."""
    t1, t2, t3, t4, t5, t6 = _theta(geom, np.asarray(q, dtype=np.float64))
    psi3 = math.atan2(geom.a2, geom.c3)
    k = math.hypot(geom.a2, geom.c3)
    cx1 = geom.c2 * math.sin(t2) + k * math.sin(t2 + t3 + psi3) + geom.a1
    cy1 = geom.b
    cz1 = geom.c2 * math.cos(t2) + k * math.cos(t2 + t3 + psi3)
    s1, c1 = math.sin(t1), math.cos(t1)
    c = np.array([cx1 * c1 - cy1 * s1, cx1 * s1 + cy1 * c1, cz1 + geom.c1])
    s23, c23 = math.sin(t2 + t3), math.cos(t2 + t3)
    R0c = np.array([[c1 * c23, -s1, c1 * s23], [s1 * c23, c1, s1 * s23], [-s23, 0.0, c23]])
    s4, c4 = math.sin(t4), math.cos(t4)
    s5, c5 = math.sin(t5), math.cos(t5)
    s6, c6 = math.sin(t6), math.cos(t6)
    Rce = np.array(
        [
            [c4 * c5 * c6 - s4 * s6, -c4 * c5 * s6 - s4 * c6, c4 * s5],
            [s4 * c5 * c6 + c4 * s6, -s4 * c5 * s6 + c4 * c6, s4 * s5],
            [-s5 * c6, s5 * s6, c5],
        ]
    )
    R = R0c @ Rce
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = c + geom.c4 * R[:, 2]
    return X


def wrist_centre(geom: OpwGeometry, X_RF: ArrayLike) -> FloatArray:
    """Wrist centre (A4/A5/A6 axes' intersection) in R for a flange pose."""
    X = np.asarray(X_RF, dtype=np.float64)
    return np.asarray(X[:3, 3] - geom.c4 * X[:3, 2], dtype=np.float64)


def _acos_or_nan(x: float) -> float:
    # Roots slightly beyond ±1 from rounding at the workspace boundary still count.
    if x > 1.0:
        return 0.0 if x < 1.0 + 1e-12 else math.nan
    if x < -1.0:
        return math.pi if x > -1.0 - 1e-12 else math.nan
    return math.acos(x)


def opw_ik(geom: OpwGeometry, X_RF: ArrayLike) -> FloatArray:
    """All (up to 8) joint solutions for a flange pose ``X_RF``: (8, 6), NaN rows where none.

    Rows are ordered by branch index (module docstring). Angles are wrapped
    to (−π, π]; A4/A6 have other in-range values 2π away.
    """
    X = np.asarray(X_RF, dtype=np.float64)
    R = X[:3, :3]
    c = X[:3, 3] - geom.c4 * R[:, 2]
    cx, cy, cz = float(c[0]), float(c[1]), float(c[2])
    a1, a2, b, c1, c2, c3 = geom.a1, geom.a2, geom.b, geom.c1, geom.c2, geom.c3
    out = np.full((8, 6), np.nan)
    rho2 = cx * cx + cy * cy - b * b
    if rho2 < 0.0:
        return out
    nx1 = math.sqrt(rho2) - a1
    dz = cz - c1
    s1_sq = nx1 * nx1 + dz * dz
    s2_sq = (nx1 + 2.0 * a1) ** 2 + dz * dz
    k_sq = a2 * a2 + c3 * c3
    s1n, s2n = math.sqrt(s1_sq), math.sqrt(s2_sq)
    atan_c = math.atan2(cy, cx)
    th1_i = atan_c - math.atan2(b, nx1 + a1)
    th1_ii = atan_c + math.atan2(b, nx1 + a1) - math.pi
    psi = math.atan2(a2, c3)
    k = math.sqrt(k_sq)
    e1 = _acos_or_nan((s1_sq + c2 * c2 - k_sq) / (2.0 * s1n * c2)) if s1n > 0 else math.nan
    e2 = _acos_or_nan((s2_sq + c2 * c2 - k_sq) / (2.0 * s2n * c2)) if s2n > 0 else math.nan
    g1 = _acos_or_nan((s1_sq - c2 * c2 - k_sq) / (2.0 * c2 * k))
    g2 = _acos_or_nan((s2_sq - c2 * c2 - k_sq) / (2.0 * c2 * k))
    at1 = math.atan2(nx1, dz)
    at2 = math.atan2(nx1 + 2.0 * a1, dz)
    arm = (
        (th1_i, -e1 + at1, g1 - psi),
        (th1_i, e1 + at1, -g1 - psi),
        (th1_ii, -e2 - at2, g2 - psi),
        (th1_ii, e2 - at2, -g2 - psi),
    )
    offsets = np.asarray(geom.offsets)
    signs = np.asarray(geom.signs, dtype=np.float64)
    for j, (t1, t2, t3) in enumerate(arm):
        if math.isnan(t2) or math.isnan(t3):
            continue
        s1, co1 = math.sin(t1), math.cos(t1)
        s23, c23 = math.sin(t2 + t3), math.cos(t2 + t3)
        m = R[0, 2] * s23 * co1 + R[1, 2] * s23 * s1 + R[2, 2] * c23
        t4 = math.atan2(
            R[1, 2] * co1 - R[0, 2] * s1,
            R[0, 2] * c23 * co1 + R[1, 2] * c23 * s1 - R[2, 2] * s23,
        )
        t5 = math.atan2(math.sqrt(max(0.0, 1.0 - m * m)), m)
        t6 = math.atan2(
            R[0, 1] * s23 * co1 + R[1, 1] * s23 * s1 + R[2, 1] * c23,
            -R[0, 0] * s23 * co1 - R[1, 0] * s23 * s1 - R[2, 0] * c23,
        )
        for w, th in enumerate(
            ((t1, t2, t3, t4, t5, t6), (t1, t2, t3, t4 + math.pi, -t5, t6 - math.pi))
        ):
            q = (np.asarray(th) + offsets) * signs
            out[2 * j + w] = np.mod(q + math.pi, 2.0 * math.pi) - math.pi
    return out


def branch_of(geom: OpwGeometry, q: ArrayLike) -> int:
    """Branch index (0..7) of a joint vector: shoulder, elbow and wrist configuration.

    Shoulder: 0 when the wrist centre lies in front of A1 (positive reach in
    the arm's plane); elbow: 0 when ``sin(θ3 + atan2(a2, c3)) ≥ 0`` (one side
    of the stretched arm); wrist: 0 when ``sin θ5 ≥ 0``.
    """
    # Scalar arithmetic: this runs every cycle (the branch check of the IK).
    sg, off = geom.signs, geom.offsets
    qa = np.asarray(q, dtype=np.float64)
    t2 = sg[1] * float(qa[1]) - off[1]
    t3 = sg[2] * float(qa[2]) - off[2]
    t5 = sg[4] * float(qa[4]) - off[4]
    psi = math.atan2(geom.a2, geom.c3)
    k = math.hypot(geom.a2, geom.c3)
    # Horizontal reach of the wrist centre along the arm's plane, from A1.
    reach = geom.c2 * math.sin(t2) + k * math.sin(t2 + t3 + psi) + geom.a1
    shoulder = 0 if reach >= 0.0 else 1
    # Elbow: the side of the stretched arm the forearm lies on; the OPW roots
    # g − ψ (elbow 0) have θ3 + ψ = g ∈ [0, π], i.e. sin(θ3 + ψ) ≥ 0.
    elbow = 0 if math.sin(t3 + psi) >= 0.0 else 1
    wrist = 0 if math.sin(t5) >= 0.0 else 1
    return 4 * shoulder + 2 * elbow + wrist


def unwrap_to_limits(
    q: ArrayLike, reference: ArrayLike, lower: ArrayLike, upper: ArrayLike
) -> FloatArray | None:
    """Shift each angle by multiples of 2π to the in-limit value nearest ``reference``.

    Returns None if some joint has no in-limit value at all. This is the A4/A6
    unwrapping (±300°/±360° ranges hold two or three equivalent values) and
    it applies to every revolute axis alike.
    """
    qa = np.asarray(q, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    lo = np.asarray(lower, dtype=np.float64)
    hi = np.asarray(upper, dtype=np.float64)
    two_pi = 2.0 * math.pi
    out = np.empty_like(qa)
    for i in range(qa.size):
        # Candidate nearest the reference, then step into the limits if needed.
        v = qa[i] + two_pi * round((ref[i] - qa[i]) / two_pi)
        if v > hi[i]:
            v -= two_pi * math.ceil((v - hi[i]) / two_pi)
        elif v < lo[i]:
            v += two_pi * math.ceil((lo[i] - v) / two_pi)
        if not lo[i] <= v <= hi[i]:
            return None
        # The other neighbour may be in range and nearer the reference.
        for alt in (v - two_pi, v + two_pi):
            if lo[i] <= alt <= hi[i] and abs(alt - ref[i]) < abs(v - ref[i]):
                v = alt
        out[i] = v
    return out
