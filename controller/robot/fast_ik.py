"""The real-time IK's solve, compiled: one call per cycle instead of ~40 Pinocchio and numpy calls.

:meth:`controller.robot.ik.RealTimeIk._solve` (warm-started weighted damped least
squares inside the cycle's box, with greedy locks, chord steps and the track's posture
request) spends most of its ~0.2-0.5 ms a cycle in the interpreter: each iteration is a
dozen calls into Pinocchio, LAPACK and numpy on 6 × 7 arrays. :func:`solve` is the same
algorithm, step for step, on the same serial chain (the joint placements, axes and the
head frame read from the Pinocchio model once, :class:`Chain`), written as one numba
kernel:

* forward kinematics and the head's Jacobian in its own frame (``LOCAL``), as
  ``computeJointJacobians`` + ``updateFramePlacement`` + ``getFrameJacobian``;
* the error ``log6(X_cur⁻¹ · X_target)`` with Pinocchio's formulas (``log3``, and
  ``v = α·p − ½ ω×p + β (ω·p) ω`` with the same Taylor expansions near zero);
* the 6 × 6 normal equations by Cholesky (``dposv``/``dpotrs``), the smallest
  eigenvalue for the damping (``dsyev``) by Jacobi rotations; where Cholesky fails
  (the reference's least-squares fallback) it returns and the reference solves.

Plain loops throughout, no BLAS or LAPACK calls: they would cost more in call overhead
on 6 × 7 arrays than the arithmetic, and each binding adds seconds to the first
compilation on a fresh clone.

It agrees with the reference to rounding (the tests compare the two on random states
and targets of every variant: the same iterations, q to 1e-9); ``IkOptions.compiled =
False`` runs the reference.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from controller._jit import jit

FloatArray = NDArray[np.float64]

_REVOLUTE = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}


class Chain:
    """A serial chain of revolute joints (X, Y or Z) and unaligned prismatic joints, and
    a frame on its last joint, as arrays for the kernel."""

    def __init__(self, model: pin.Model, frame_id: int) -> None:
        n = model.njoints - 1
        self.placements = np.zeros((n, 4, 4))
        self.axes = np.zeros((n, 3))
        self.prismatic = np.zeros(n, dtype=np.bool_)
        for j in range(1, model.njoints):
            if model.parents[j] != j - 1 or model.nqs[j] != 1:
                raise ValueError("not a serial chain of one-coordinate joints")
            jm = model.joints[j]
            name = jm.shortname()
            self.placements[j - 1] = model.jointPlacements[j].homogeneous
            if name in _REVOLUTE:
                self.axes[j - 1, _REVOLUTE[name]] = 1.0
            elif name == "JointModelPrismaticUnaligned":
                self.axes[j - 1] = np.asarray(jm.extract().axis, dtype=np.float64)
                self.prismatic[j - 1] = True
            else:
                raise ValueError(f"joint {model.names[j]}: {name} is not supported")
        frame = model.frames[frame_id]
        if frame.parentJoint != n:
            raise ValueError("the frame is not on the chain's last joint")
        self.frame = np.ascontiguousarray(frame.placement.homogeneous, dtype=np.float64)
        self.n = n


@jit
def _rotation(axis: FloatArray, angle: float, out: FloatArray) -> None:
    """Rodrigues' rotation about a unit ``axis`` into ``out`` (3 × 3)."""
    c, s = math.cos(angle), math.sin(angle)
    x, y, z = axis[0], axis[1], axis[2]
    t = 1.0 - c
    out[0, 0] = c + x * x * t
    out[0, 1] = x * y * t - z * s
    out[0, 2] = x * z * t + y * s
    out[1, 0] = y * x * t + z * s
    out[1, 1] = c + y * y * t
    out[1, 2] = y * z * t - x * s
    out[2, 0] = z * x * t - y * s
    out[2, 1] = z * y * t + x * s
    out[2, 2] = c + z * z * t


@jit
def fk_jacobian(
    q: FloatArray,
    placements: FloatArray,
    axes: FloatArray,
    prismatic: NDArray[np.bool_],
    frame: FloatArray,
    M: FloatArray,
    J: FloatArray,
) -> None:
    """The frame's pose ``M`` (4 × 4) and its Jacobian ``J`` (6 × n, ``[v; ω]`` in the
    frame itself) at ``q``."""
    n = q.shape[0]
    R = np.eye(3)
    p = np.zeros(3)
    Rj = np.empty((n, 3, 3))
    pj = np.empty((n, 3))
    Rm = np.empty((3, 3))
    Rn = np.empty((3, 3))
    pn = np.empty(3)
    for j in range(n):
        P = placements[j]
        # oMj = oM(parent) · placement · motion(q_j)
        for r in range(3):
            pn[r] = R[r, 0] * P[0, 3] + R[r, 1] * P[1, 3] + R[r, 2] * P[2, 3] + p[r]
            for c in range(3):
                Rn[r, c] = R[r, 0] * P[0, c] + R[r, 1] * P[1, c] + R[r, 2] * P[2, c]
        if prismatic[j]:
            a0, a1, a2 = axes[j, 0] * q[j], axes[j, 1] * q[j], axes[j, 2] * q[j]
            for r in range(3):
                pn[r] += Rn[r, 0] * a0 + Rn[r, 1] * a1 + Rn[r, 2] * a2
            R = Rn.copy()
        else:
            _rotation(axes[j], q[j], Rm)
            R = np.empty((3, 3))
            for r in range(3):
                for c in range(3):
                    R[r, c] = Rn[r, 0] * Rm[0, c] + Rn[r, 1] * Rm[1, c] + Rn[r, 2] * Rm[2, c]
        p = pn.copy()
        Rj[j] = R
        pj[j] = p
    F = frame
    Rf = np.empty((3, 3))
    pf = np.empty(3)
    for r in range(3):
        pf[r] = R[r, 0] * F[0, 3] + R[r, 1] * F[1, 3] + R[r, 2] * F[2, 3] + p[r]
        for c in range(3):
            Rf[r, c] = R[r, 0] * F[0, c] + R[r, 1] * F[1, c] + R[r, 2] * F[2, c]
    M[:3, :3] = Rf
    M[:3, 3] = pf
    M[3, :3] = 0.0
    M[3, 3] = 1.0
    for j in range(n):
        Rjj = Rj[j]
        ax = axes[j]
        a = np.empty(3)  # the joint's axis in the base frame
        for r in range(3):
            a[r] = Rjj[r, 0] * ax[0] + Rjj[r, 1] * ax[1] + Rjj[r, 2] * ax[2]
        if prismatic[j]:
            v = a
            w0 = w1 = w2 = 0.0
        else:
            d = pf - pj[j]
            v = np.array(
                [a[1] * d[2] - a[2] * d[1], a[2] * d[0] - a[0] * d[2], a[0] * d[1] - a[1] * d[0]]
            )
            w0, w1, w2 = a[0], a[1], a[2]
        for r in range(3):
            J[r, j] = Rf[0, r] * v[0] + Rf[1, r] * v[1] + Rf[2, r] * v[2]
            J[3 + r, j] = Rf[0, r] * w0 + Rf[1, r] * w1 + Rf[2, r] * w2


@jit
def log3(R: FloatArray) -> FloatArray:
    """Pinocchio's ``log3``: the rotation vector of ``R``."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    cos_t = min(max((tr - 1.0) / 2.0, -1.0), 1.0)
    theta = math.acos(cos_t)
    w = np.empty(3)
    if theta < math.pi - 1e-2:
        st = math.sin(theta)
        # θ / (2 sin θ), its Taylor expansion where sin θ is small
        f = 0.5 + theta * theta / 12.0 if theta < 1e-4 else theta / (2.0 * st)
        w[0] = f * (R[2, 1] - R[1, 2])
        w[1] = f * (R[0, 2] - R[2, 0])
        w[2] = f * (R[1, 0] - R[0, 1])
        return w
    # Near π: the axis from the symmetric part, the sign from the antisymmetric one.
    cphi = cos_t
    beta = theta * theta / (1.0 - cphi)
    for i in range(3):
        v = beta * (R[i, i] - cphi)
        w[i] = math.sqrt(v) if v > 0.0 else 0.0
    anti = (R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1])
    k = 0
    if w[1] > w[k]:
        k = 1
    if w[2] > w[k]:
        k = 2
    if anti[k] < 0.0:
        w[k] = -w[k]
    for i in range(3):
        if i != k:
            # R[i,k] + R[k,i] = 2 (1 − cos θ) a_i a_k, with w = θ a
            w[i] = (R[i, k] + R[k, i]) * 0.5 * beta / w[k] if w[k] != 0.0 else 0.0
    return w


@jit
def log6_between(M: FloatArray, T: FloatArray, out: FloatArray) -> None:
    """``log6(M⁻¹ · T)`` into ``out`` (``[v; ω]``), Pinocchio's formulas."""
    R = np.empty((3, 3))
    p = np.empty(3)
    for r in range(3):
        p[r] = (
            M[0, r] * (T[0, 3] - M[0, 3])
            + M[1, r] * (T[1, 3] - M[1, 3])
            + M[2, r] * (T[2, 3] - M[2, 3])
        )
        for c in range(3):
            R[r, c] = M[0, r] * T[0, c] + M[1, r] * T[1, c] + M[2, r] * T[2, c]
    w = log3(R)
    t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    if t2 < 1e-8:
        alpha = 1.0 - t2 / 12.0 - t2 * t2 / 720.0
        beta = 1.0 / 12.0 + t2 / 720.0
    else:
        theta = math.sqrt(t2)
        st, ct = math.sin(theta), math.cos(theta)
        alpha = theta * st / (2.0 * (1.0 - ct))
        beta = 1.0 / t2 - st / (2.0 * theta * (1.0 - ct))
    wp = w[0] * p[0] + w[1] * p[1] + w[2] * p[2]
    cx = w[1] * p[2] - w[2] * p[1]
    cy = w[2] * p[0] - w[0] * p[2]
    cz = w[0] * p[1] - w[1] * p[0]
    out[0] = alpha * p[0] - 0.5 * cx + beta * wp * w[0]
    out[1] = alpha * p[1] - 0.5 * cy + beta * wp * w[1]
    out[2] = alpha * p[2] - 0.5 * cz + beta * wp * w[2]
    out[3] = w[0]
    out[4] = w[1]
    out[5] = w[2]


@jit
def _smallest_eigenvalue(A: FloatArray) -> float:
    """The smallest eigenvalue of the symmetric ``A`` (cyclic Jacobi rotations, to
    machine precision; ``dsyev``'s figure to rounding)."""
    n = A.shape[0]
    B = A.copy()
    for _sweep in range(50):
        off = 0.0
        for i in range(n):
            for j in range(i + 1, n):
                off += B[i, j] * B[i, j]
        if off == 0.0:
            break
        for i in range(n - 1):
            for j in range(i + 1, n):
                if B[i, j] == 0.0:
                    continue
                theta = (B[j, j] - B[i, i]) / (2.0 * B[i, j])
                t = math.copysign(1.0, theta) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                sn = t * c
                for k in range(n):  # B ← Jᵀ B J with the rotation in the (i, j) plane
                    bki, bkj = B[k, i], B[k, j]
                    B[k, i] = c * bki - sn * bkj
                    B[k, j] = sn * bki + c * bkj
                for k in range(n):
                    bik, bjk = B[i, k], B[j, k]
                    B[i, k] = c * bik - sn * bjk
                    B[j, k] = sn * bik + c * bjk
    m: float = B[0, 0]
    for i in range(1, n):
        m = min(m, B[i, i])
    return m


@jit
def _cholesky(A: FloatArray, L: FloatArray) -> bool:
    """``A = L·Lᵀ`` (lower, in ``L``); False when ``A`` is not positive definite."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
        for i in range(j):
            L[i, j] = 0.0
    return True


@jit
def _cho_solve(L: FloatArray, b: FloatArray) -> FloatArray:
    n = b.shape[0]
    y = np.empty(n)
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    return x


@jit
def _jw_t_times(JW: FloatArray, x: FloatArray, out: FloatArray) -> None:
    for i in range(JW.shape[1]):
        acc = 0.0
        for r in range(6):
            acc += JW[r, i] * x[r]
        out[i] = acc


@jit
def solve(
    q_in: FloatArray,
    T: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    s_pref: float,
    winv0: FloatArray,
    track: bool,
    placements: FloatArray,
    axes: FloatArray,
    prismatic: NDArray[np.bool_],
    frame: FloatArray,
    tol_p: float,
    tol_r: float,
    max_iterations: int,
    sigma_threshold: float,
    damping_max: float,
    posture_gain: float,
    q_out: FloatArray,
) -> tuple[int, float, float]:
    """:meth:`RealTimeIk._solve`, compiled: writes q into ``q_out``; returns (iterations,
    position error, rotation error), or iterations -1 where the reference would have
    fallen back to least squares (the normal matrix not positive definite): the caller
    runs the reference then."""
    n = q_in.shape[0]
    q = q_in.copy()
    winv = winv0.copy()
    M = np.empty((4, 4))
    J = np.empty((6, n))
    JW = np.empty((6, n))
    A = np.empty((6, 6))
    L = np.empty((6, 6))
    err = np.empty(6)
    dq = np.empty(n)
    lam2 = 1e-12
    ep = er = last_total = math.inf
    newly_locked = released = False
    have_factor = False
    it = 0
    for it in range(max_iterations + 1):
        fk_jacobian(q, placements, axes, prismatic, frame, M, J)
        log6_between(M, T, err)
        d0, d1, d2 = M[0, 3] - T[0, 3], M[1, 3] - T[1, 3], M[2, 3] - T[2, 3]
        ep = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        er = math.sqrt(err[3] * err[3] + err[4] * err[4] + err[5] * err[5])
        if ep <= tol_p and er <= tol_r:
            break
        if it == max_iterations:
            break
        total = ep + er
        if total > 0.9 * last_total and not newly_locked:
            locked = False
            for i in range(n):
                if winv[i] < winv0[i]:
                    locked = True
            if released or not locked:
                break
            winv[:] = winv0
            released = True
            have_factor = False
        last_total = total
        newly_locked = False
        if have_factor:
            x = _cho_solve(L, err)  # a chord step: the previous Jacobian and factor
            _jw_t_times(JW, x, dq)
        else:
            for i in range(n):
                for r in range(6):
                    JW[r, i] = J[r, i] * winv[i]
            for r in range(6):
                for c in range(r, 6):
                    acc = 0.0
                    for i in range(n):
                        acc += JW[r, i] * J[c, i]
                    A[r, c] = acc
            for r in range(6):  # symmetric by construction (W diagonal)
                for c in range(r):
                    A[r, c] = A[c, r]
            if it == 0:
                smin2 = _smallest_eigenvalue(A)
                eps2 = sigma_threshold * sigma_threshold
                lam2 = 1e-12
                if smin2 < eps2:
                    lam2 += damping_max * damping_max * (1.0 - max(smin2, 0.0) / eps2)
            for i in range(6):
                A[i, i] += lam2
            if not _cholesky(A, L):
                return -1, ep, er  # not positive definite (NaN): the reference decides
            if track and it == 0 and posture_gain > 0.0 and winv[0] > 0.0:
                z0 = min(
                    max(posture_gain * (s_pref - q[0]), 0.5 * (lo[0] - q[0])),
                    0.5 * (hi[0] - q[0]),
                )
                xa = _cho_solve(L, err)
                xb = _cho_solve(L, J[:, 0] * z0)
                _jw_t_times(JW, xa - xb, dq)
                dq[0] += z0
            else:
                _jw_t_times(JW, _cho_solve(L, err), dq)
            have_factor = True
        any_out = False
        for i in range(n):
            v = q[i] + dq[i]
            if v < lo[i] or v > hi[i]:
                v = min(max(v, lo[i]), hi[i])
                if winv[i] > 0.0:
                    newly_locked = True
                winv[i] = 0.0
                any_out = True
            q[i] = v
        if any_out:
            have_factor = False
    q_out[:] = q
    return it, ep, er
