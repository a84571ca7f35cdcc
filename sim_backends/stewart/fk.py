"""The emulated platform's forward kinematics, compiled (numba), for the cell's physical truth.

The same Newton–Raphson as :func:`controller.stewart_kinematics.forward_kinematics` (the
six leg-length residuals, the Jacobian rows ``[u_i, (R·b_i) × u_i]``, the rotation updated
on SO(3) by ``R ← exp(δθ^)·R`` with the same Rodrigues formula, the same tolerance on the
largest residual and iteration budget), the 6×6 step solved by Gaussian elimination with
partial pivoting (LAPACK's ``dgesv`` algorithm). It agrees with the numpy version to
rounding (``tests/sim_backends/stewart``); a call costs a few µs instead of ~50 µs, and
the emulated FC asks for the deck's pose with every sensor sample.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller._jit import jit
from controller.stewart_kinematics import StewartGeometry

FloatArray = NDArray[np.float64]


class PlatformFk:
    """The platform's FK on preallocated buffers: ``pose`` holds p (3) then R (9, row-major)."""

    def __init__(self, geom: StewartGeometry, tol: float = 1e-10, max_iter: int = 20) -> None:
        self.joints = np.ascontiguousarray(np.vstack([geom.a_P, geom.b_D]), dtype=np.float64)
        self.neutral = np.concatenate([geom.neutral_p_PD, np.eye(3).ravel()])
        self.tol = tol
        self.max_iter = max_iter
        self.pose = self.neutral.copy()
        self.target = np.zeros(6)

    def solve(self, lengths: Any, seeded: bool) -> tuple[bool, float]:
        """Solve for ``lengths`` from the last pose (``seeded``) or the neutral one; the
        result is in :attr:`pose`. ``(converged, residual_m)``, as ``FkResult``'s."""
        self.target[:] = lengths
        if not seeded:
            self.pose[:] = self.neutral
        res = fk_newton(self.joints, self.target, self.pose, self.tol, self.max_iter)
        return res >= 0.0, abs(res)


@jit
def _solve6(J: Any, b: Any) -> bool:
    """Solve ``J·x = b`` in place (``b`` becomes x) by partial pivoting; False if singular."""
    for c in range(6):
        piv = c
        big = abs(J[c, c])
        for r in range(c + 1, 6):
            if abs(J[r, c]) > big:
                big = abs(J[r, c])
                piv = r
        if big == 0.0:
            return False
        if piv != c:
            for k in range(6):
                J[c, k], J[piv, k] = J[piv, k], J[c, k]
            b[c], b[piv] = b[piv], b[c]
        for r in range(c + 1, 6):
            f = J[r, c] / J[c, c]
            if f != 0.0:
                for k in range(c, 6):
                    J[r, k] -= f * J[c, k]
                b[r] -= f * b[c]
    for c in range(5, -1, -1):
        s = b[c]
        for k in range(c + 1, 6):
            s -= J[c, k] * b[k]
        b[c] = s / J[c, c]
    return True


@jit
def fk_newton(joints: Any, target: Any, pose: Any, tol: float, max_iter: int) -> float:
    """Newton–Raphson in place on ``pose``; the final residual, negative if not converged."""
    J = np.empty((6, 6))
    r = np.empty(6)
    Rb = np.empty((6, 3))
    lv = np.empty((6, 3))
    length = np.empty(6)
    residual = math.inf
    for it in range(max_iter + 1):
        p0, p1, p2 = pose[0], pose[1], pose[2]
        residual = 0.0
        for i in range(6):
            b0, b1, b2 = joints[6 + i, 0], joints[6 + i, 1], joints[6 + i, 2]
            for k in range(3):  # Rb = b_D · Rᵀ (row i: R·b_i)
                Rb[i, k] = pose[3 + 3 * k] * b0 + pose[4 + 3 * k] * b1 + pose[5 + 3 * k] * b2
            lv[i, 0] = Rb[i, 0] + (p0 - joints[i, 0])
            lv[i, 1] = Rb[i, 1] + (p1 - joints[i, 1])
            lv[i, 2] = Rb[i, 2] + (p2 - joints[i, 2])
            length[i] = math.sqrt(lv[i, 0] * lv[i, 0] + lv[i, 1] * lv[i, 1] + lv[i, 2] * lv[i, 2])
            r[i] = length[i] - target[i]
            residual = max(residual, abs(r[i]))
        if residual <= tol:
            return residual
        if it == max_iter:
            break
        for i in range(6):
            u0, u1, u2 = lv[i, 0] / length[i], lv[i, 1] / length[i], lv[i, 2] / length[i]
            J[i, 0], J[i, 1], J[i, 2] = u0, u1, u2
            J[i, 3] = Rb[i, 1] * u2 - Rb[i, 2] * u1
            J[i, 4] = Rb[i, 2] * u0 - Rb[i, 0] * u2
            J[i, 5] = Rb[i, 0] * u1 - Rb[i, 1] * u0
            r[i] = -r[i]
        if not _solve6(J, r):
            break  # singular Jacobian: reported as not converged
        pose[0] += r[0]
        pose[1] += r[1]
        pose[2] += r[2]
        wx, wy, wz = r[3], r[4], r[5]
        angle2 = wx * wx + wy * wy + wz * wz
        if angle2 < 1e-16:
            a, b = 1.0 - angle2 / 6.0, 0.5 - angle2 / 24.0
        else:
            angle = math.sqrt(angle2)
            a = math.sin(angle) / angle
            b = (1.0 - math.cos(angle)) / angle2
        E = np.empty((3, 3))
        E[0, 0] = 1.0 - b * (wy * wy + wz * wz)
        E[0, 1] = -a * wz + b * wx * wy
        E[0, 2] = a * wy + b * wx * wz
        E[1, 0] = a * wz + b * wx * wy
        E[1, 1] = 1.0 - b * (wx * wx + wz * wz)
        E[1, 2] = -a * wx + b * wy * wz
        E[2, 0] = -a * wy + b * wx * wz
        E[2, 1] = a * wx + b * wy * wz
        E[2, 2] = 1.0 - b * (wx * wx + wy * wy)
        R = np.empty((3, 3))
        for i in range(3):
            for k in range(3):
                R[i, k] = E[i, 0] * pose[3 + k] + E[i, 1] * pose[6 + k] + E[i, 2] * pose[9 + k]
        for i in range(3):
            for k in range(3):
                pose[3 + 3 * i + k] = R[i, k]
    return -residual if residual > 0.0 else -1e-300


def warm_up() -> None:
    """Load (or compile) the kernel before a device thread needs it."""
    fk = PlatformFk(StewartGeometry.example_lab())
    fk.solve(np.full(6, 1.5), seeded=False)
