"""The sensor head's motion from the robot's joint state, compiled (numba): the cell's truth kernel.

:class:`HeadChain` reads a serial chain out of the cell's Pinocchio robot model once
(per joint: its fixed placement in the parent joint, revolute or prismatic, its axis; the
head frame's placement in the last joint) and evaluates, in one compiled call, what
:class:`sim_backends.cell.emulator.RobotHeadTruth` needs at every sensor sample:

* the joint-acceleration filter update and the extrapolation of ``(q, q̇)`` to the
  sample's instant (the same expressions, in the same order, as the Python they replace);
* the head's pose, the velocity and classical acceleration of its origin (the robot base
  R's axes, Pinocchio's ``LOCAL_WORLD_ALIGNED``) and its angular rate in its own axes
  (``LOCAL``), by the textbook recursion along the chain::

      ω_i = ω_{i-1} + z_i q̇_i                         (revolute; prismatic: ω_i = ω_{i-1})
      α_i = α_{i-1} + z_i q̈_i + ω_{i-1} × z_i q̇_i
      v_i = v_{i-1} + ω_{i-1} × r_i  (+ z_i q̇_i)
      a_i = a_{i-1} + α_{i-1} × r_i + ω_{i-1} × (ω_{i-1} × r_i)  (+ 2 ω_{i-1} × z_i q̇_i + z_i q̈_i)

  with ``r_i`` the origin's offset from the parent's origin and ``z_i`` the joint axis,
  both in R;
* the change to the cell frame C (``X_CR``) and the unit quaternion of the head's
  attitude (Shepperd's method, the branches of :func:`quat_from_matrix`).

Why: the Python version (Pinocchio through its bindings, then numpy) cost ~160 µs per
sample on the 2-core VM and the emulated FC samples the truth ~280 times a second; the
kernel costs a few µs. It agrees with Pinocchio to rounding (``tests/sim_backends/cell``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller._jit import jit

FloatArray = NDArray[np.float64]

REVOLUTE = 0
PRISMATIC = 1
# Pinocchio's joint models this chain understands, and their axes (in the joint frame).
_AXES = {
    "JointModelRX": (REVOLUTE, (1.0, 0.0, 0.0)),
    "JointModelRY": (REVOLUTE, (0.0, 1.0, 0.0)),
    "JointModelRZ": (REVOLUTE, (0.0, 0.0, 1.0)),
    "JointModelPX": (PRISMATIC, (1.0, 0.0, 0.0)),
    "JointModelPY": (PRISMATIC, (0.0, 1.0, 0.0)),
    "JointModelPZ": (PRISMATIC, (0.0, 0.0, 1.0)),
}

# Layout of the kernel's output vector.
OUT_P, OUT_V, OUT_A, OUT_Q, OUT_W = 0, 3, 6, 9, 13
OUT_SIZE = 16


class HeadChain:
    """A serial chain from a Pinocchio model, as arrays for the kernel (see the module doc).

    ``state`` is the kernel's input and memory, one row each: ``q``, ``q̇`` (model
    coordinates, written by the caller), ``q̈`` (the filter's state), the previous ``q̇``,
    and the step's parameters ``(dt_s, gain, h_s, new_sample)``: a numba call costs ~0.5 µs
    per argument here, so everything travels in four arrays.
    """

    def __init__(self, model: Any, frame_id: int, X_CR: FloatArray) -> None:
        n = int(model.njoints) - 1  # joint 0 is the universe
        chain = np.zeros((n, 16))
        for i in range(1, n + 1):
            if int(model.parents[i]) != i - 1:
                raise ValueError(f"joint {model.names[i]}: not a serial chain")
            joint = model.joints[i]
            name = joint.shortname()
            if name == "JointModelPrismaticUnaligned":
                kind, axis = PRISMATIC, tuple(float(a) for a in joint.extract().axis)
            elif name == "JointModelRevoluteUnaligned":
                kind, axis = REVOLUTE, tuple(float(a) for a in joint.extract().axis)
            elif name in _AXES:
                kind, axis = _AXES[name]
            else:
                raise ValueError(f"joint {model.names[i]}: {name} is not supported")
            placement = model.jointPlacements[i]
            row = chain[i - 1]
            row[0] = kind
            row[1:4] = axis
            row[4:13] = np.asarray(placement.rotation).ravel()
            row[13:16] = np.asarray(placement.translation)
        frame = model.frames[frame_id]
        if int(frame.parentJoint) != n:
            raise ValueError("the head frame must hang on the chain's last joint")
        consts = np.zeros(24)
        consts[0:9] = np.asarray(frame.placement.rotation).ravel()
        consts[9:12] = np.asarray(frame.placement.translation)
        consts[12:24] = np.asarray(X_CR, dtype=np.float64)[:3, :].ravel()
        self.nq = n
        self.chain = chain
        self.consts = consts
        self.state = np.zeros((5, max(n, 4)))
        self.out = np.zeros(OUT_SIZE)

    def evaluate(self) -> FloatArray:
        """Run the kernel on :attr:`state`; the head's state is in the returned :attr:`out`."""
        head_state(self.chain, self.consts, self.state, self.out)
        return self.out


@jit
def _cross(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float) -> Any:
    return (a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0)


@jit
def quat_of(R: Any) -> Any:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method, w ≥ 0)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        w, x = 0.25 * s, (R[2, 1] - R[1, 2]) / s
        y, z = (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2.0
        w, x = (R[2, 1] - R[1, 2]) / s, 0.25 * s
        y, z = (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2.0
        w, x = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s
        y, z = 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2.0
        w, x = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s
        y, z = (R[1, 2] + R[2, 1]) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    sign = 1.0 if w >= 0.0 else -1.0
    return (sign * w / n, sign * x / n, sign * y / n, sign * z / n)


@jit
def head_state(chain: Any, consts: Any, state: Any, out: Any) -> None:
    n = chain.shape[0]
    q_in, qd_in, qdd, qd_prev = state[0], state[1], state[2], state[3]
    dt_s, gain, h_s, new_sample = state[4, 0], state[4, 1], state[4, 2], state[4, 3]
    if dt_s > 0.0:
        for j in range(n):
            raw = (qd_in[j] - qd_prev[j]) / dt_s
            qdd[j] += gain * (raw - qdd[j])
    if new_sample != 0.0:
        for j in range(n):
            qd_prev[j] = qd_in[j]
    Rf = consts[0:9].reshape((3, 3))
    pf = consts[9:12]
    X_CR = consts[12:24].reshape((3, 4))
    q = np.empty(n)
    qd = np.empty(n)
    for j in range(n):
        if h_s > 0.0:
            q[j] = q_in[j] + qd_in[j] * h_s + 0.5 * qdd[j] * h_s * h_s
            qd[j] = qd_in[j] + qdd[j] * h_s
        else:
            q[j] = q_in[j]
            qd[j] = qd_in[j]
    R = np.eye(3)
    p = np.zeros(3)
    w = np.zeros(3)
    al = np.zeros(3)
    v = np.zeros(3)
    a = np.zeros(3)
    Rp = np.empty((3, 3))
    rot = np.empty((3, 3))
    for j in range(n):
        row = chain[j]
        prismatic = row[0] == 1.0
        R0 = row[4:13].reshape((3, 3))
        p0 = row[13:16]
        # The joint's fixed placement in its parent.
        for r in range(3):
            for c in range(3):
                Rp[r, c] = R[r, 0] * R0[0, c] + R[r, 1] * R0[1, c] + R[r, 2] * R0[2, c]
        off0 = R[0, 0] * p0[0] + R[0, 1] * p0[1] + R[0, 2] * p0[2]
        off1 = R[1, 0] * p0[0] + R[1, 1] * p0[1] + R[1, 2] * p0[2]
        off2 = R[2, 0] * p0[0] + R[2, 1] * p0[1] + R[2, 2] * p0[2]
        ax0, ax1, ax2 = row[1], row[2], row[3]
        z0 = Rp[0, 0] * ax0 + Rp[0, 1] * ax1 + Rp[0, 2] * ax2
        z1 = Rp[1, 0] * ax0 + Rp[1, 1] * ax1 + Rp[1, 2] * ax2
        z2 = Rp[2, 0] * ax0 + Rp[2, 1] * ax1 + Rp[2, 2] * ax2
        if prismatic:  # the origin slides along z
            off0 += z0 * q[j]
            off1 += z1 * q[j]
            off2 += z2 * q[j]
        # Origin velocity and acceleration, carried by the parent's motion.
        c0, c1, c2 = _cross(w[0], w[1], w[2], off0, off1, off2)
        cc0, cc1, cc2 = _cross(w[0], w[1], w[2], c0, c1, c2)
        d0, d1, d2 = _cross(al[0], al[1], al[2], off0, off1, off2)
        v0, v1, v2 = v[0] + c0, v[1] + c1, v[2] + c2
        a0, a1, a2 = a[0] + d0 + cc0, a[1] + d1 + cc1, a[2] + d2 + cc2
        zv0, zv1, zv2 = z0 * qd[j], z1 * qd[j], z2 * qd[j]
        wz0, wz1, wz2 = _cross(w[0], w[1], w[2], zv0, zv1, zv2)
        if prismatic:
            v[0], v[1], v[2] = v0 + zv0, v1 + zv1, v2 + zv2
            a[0] = a0 + 2.0 * wz0 + z0 * qdd[j]
            a[1] = a1 + 2.0 * wz1 + z1 * qdd[j]
            a[2] = a2 + 2.0 * wz2 + z2 * qdd[j]
            for r in range(3):
                for c in range(3):
                    R[r, c] = Rp[r, c]
        else:
            v[0], v[1], v[2] = v0, v1, v2
            a[0], a[1], a[2] = a0, a1, a2
            al[0] += z0 * qdd[j] + wz0
            al[1] += z1 * qdd[j] + wz1
            al[2] += z2 * qdd[j] + wz2
            w[0] += zv0
            w[1] += zv1
            w[2] += zv2
            # R = Rp · rot(axis, q): Rodrigues on the unit axis (exact for x, y, z).
            s, cq = math.sin(q[j]), math.cos(q[j])
            k = 1.0 - cq
            rot[0, 0] = cq + k * ax0 * ax0
            rot[0, 1] = k * ax0 * ax1 - s * ax2
            rot[0, 2] = k * ax0 * ax2 + s * ax1
            rot[1, 0] = k * ax1 * ax0 + s * ax2
            rot[1, 1] = cq + k * ax1 * ax1
            rot[1, 2] = k * ax1 * ax2 - s * ax0
            rot[2, 0] = k * ax2 * ax0 - s * ax1
            rot[2, 1] = k * ax2 * ax1 + s * ax0
            rot[2, 2] = cq + k * ax2 * ax2
            for r in range(3):
                for c in range(3):
                    R[r, c] = Rp[r, 0] * rot[0, c] + Rp[r, 1] * rot[1, c] + Rp[r, 2] * rot[2, c]
        p[0] += off0
        p[1] += off1
        p[2] += off2
    # The head frame on the last joint.
    f0 = R[0, 0] * pf[0] + R[0, 1] * pf[1] + R[0, 2] * pf[2]
    f1 = R[1, 0] * pf[0] + R[1, 1] * pf[1] + R[1, 2] * pf[2]
    f2 = R[2, 0] * pf[0] + R[2, 1] * pf[1] + R[2, 2] * pf[2]
    c0, c1, c2 = _cross(w[0], w[1], w[2], f0, f1, f2)
    cc0, cc1, cc2 = _cross(w[0], w[1], w[2], c0, c1, c2)
    d0, d1, d2 = _cross(al[0], al[1], al[2], f0, f1, f2)
    pH = (p[0] + f0, p[1] + f1, p[2] + f2)
    vH = (v[0] + c0, v[1] + c1, v[2] + c2)
    aH = (a[0] + d0 + cc0, a[1] + d1 + cc1, a[2] + d2 + cc2)
    RH = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            RH[r, c] = R[r, 0] * Rf[0, c] + R[r, 1] * Rf[1, c] + R[r, 2] * Rf[2, c]
    # Angular rate in the head's own axes: R_Hᵀ ω.
    for i in range(3):
        out[13 + i] = RH[0, i] * w[0] + RH[1, i] * w[1] + RH[2, i] * w[2]
    # Into the cell frame C.
    RC = np.empty((3, 3))
    for r in range(3):
        out[r] = X_CR[r, 0] * pH[0] + X_CR[r, 1] * pH[1] + X_CR[r, 2] * pH[2] + X_CR[r, 3]
        out[3 + r] = X_CR[r, 0] * vH[0] + X_CR[r, 1] * vH[1] + X_CR[r, 2] * vH[2]
        out[6 + r] = X_CR[r, 0] * aH[0] + X_CR[r, 1] * aH[1] + X_CR[r, 2] * aH[2]
        for c in range(3):
            RC[r, c] = X_CR[r, 0] * RH[0, c] + X_CR[r, 1] * RH[1, c] + X_CR[r, 2] * RH[2, c]
    qw, qx, qy, qz = quat_of(RC)
    out[9], out[10], out[11], out[12] = qw, qx, qy, qz


@jit
def deck_pose(X_CP: Any, p_PD: Any, R_PD: Any, out: Any) -> None:
    """``X_CD = X_CP·X_PD``: position into ``out[0:3]``, unit quaternion into ``out[3:7]``."""
    RC = np.empty((3, 3))
    for r in range(3):
        out[r] = X_CP[r, 0] * p_PD[0] + X_CP[r, 1] * p_PD[1] + X_CP[r, 2] * p_PD[2] + X_CP[r, 3]
        for c in range(3):
            RC[r, c] = X_CP[r, 0] * R_PD[0, c] + X_CP[r, 1] * R_PD[1, c] + X_CP[r, 2] * R_PD[2, c]
    qw, qx, qy, qz = quat_of(RC)
    out[3], out[4], out[5], out[6] = qw, qx, qy, qz


def warm_up() -> None:
    """Load (or compile) the kernels before a device thread needs them."""
    chain = np.zeros((2, 16))
    chain[0, 0], chain[0, 1], chain[1, 3] = PRISMATIC, 1.0, 1.0
    chain[:, 4:13] = np.eye(3).ravel()
    consts = np.zeros(24)
    consts[0:9] = np.eye(3).ravel()
    consts[12:24] = np.eye(4)[:3, :].ravel()
    state = np.zeros((5, 4))
    state[4, :] = (0.004, 0.3, 0.001, 1.0)
    head_state(chain, consts, state, np.zeros(OUT_SIZE))
    deck_pose(np.eye(4), np.zeros(3), np.eye(3), np.zeros(7))
