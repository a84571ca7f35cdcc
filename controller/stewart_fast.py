"""Compiled Stewart geometry for the hot paths: FK and the pose figures, per call µs.

The loop checks every deck pose it commands (the figures of
:func:`~controller.stewart_kinematics.check_pose`), and the Stewart driver solves a deck
pose from leg lengths at the stream rate twice over: for every ENGAGE target it is sent
(its target checker: FK, then joint cones and conditioning) and for every feedback it
publishes (the pose by FK). With :func:`controller.stewart_kinematics.forward_kinematics`
and :func:`~controller.stewart_kinematics.check_pose` that is ~0.1-0.3 ms of numpy calls
on six-element arrays each time (BENCHMARKS.md, "hilgw bench stewart"); compiled it is a
few µs, and it runs without the interpreter lock.

These kernels are the very same algorithms as the reference functions, step for step
(Newton–Raphson from the same seed with the same tolerance and iteration bound; the
figures ``_pose_figure_single`` computes), so they land on the same pose. They are not
the verdict on their own: :func:`pose_passes` accepts a pose only when every figure is
inside its limit by :data:`MARGIN` or more, and a caller that gets ``False`` asks the
reference functions, whose verdict and reasons it then uses. So a refusal (and any pose
near a limit) is always decided by the reference code, and the checks are as strong as
before; tests compare both over many poses (``tests/controller/test_stewart_fast.py``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from controller._jit import jit
from controller.stewart_kinematics import FkResult, StewartGeometry

FloatArray = NDArray[np.float64]

MARGIN = 1e-9
"""How far inside each limit a compiled figure must be to pass without the reference check
(m for the stroke, rad for the cones, relative for the condition number): a thousand times
any rounding difference between the two implementations."""


@jit
def _fk_kernel(
    a_P: FloatArray,
    b_D: FloatArray,
    target: FloatArray,
    p0: FloatArray,
    R0: FloatArray,
    tol: float,
    max_iter: int,
    out_p: FloatArray,
    out_R: FloatArray,
) -> tuple[int, bool, float]:
    """Newton–Raphson FK from ``(p0, R0)``; writes the pose, returns (iterations, converged,
    residual), exactly as :func:`controller.stewart_kinematics.forward_kinematics`."""
    p = p0.copy()
    R = R0.copy()
    lv = np.empty((6, 3))
    Rb = np.empty((6, 3))
    length = np.empty(6)
    r = np.empty(6)
    J = np.empty((6, 6))
    residual = math.inf
    for it in range(max_iter + 1):
        for i in range(6):
            s = 0.0
            for k in range(3):
                v = b_D[i, 0] * R[k, 0] + b_D[i, 1] * R[k, 1] + b_D[i, 2] * R[k, 2]
                Rb[i, k] = v
                w = v + (p[k] - a_P[i, k])
                lv[i, k] = w
                s += w * w
            length[i] = math.sqrt(s)
            r[i] = length[i] - target[i]
        residual = 0.0
        for i in range(6):
            e = abs(r[i])
            if math.isnan(e):  # as np.abs(r).max() gives: never converged
                residual = e
                break
            residual = max(residual, e)
        if residual <= tol:
            out_p[:] = p
            out_R[:, :] = R
            return it, True, residual
        if it == max_iter:
            break
        for i in range(6):
            ux = lv[i, 0] / length[i]
            uy = lv[i, 1] / length[i]
            uz = lv[i, 2] / length[i]
            J[i, 0] = ux
            J[i, 1] = uy
            J[i, 2] = uz
            J[i, 3] = Rb[i, 1] * uz - Rb[i, 2] * uy
            J[i, 4] = Rb[i, 2] * ux - Rb[i, 0] * uz
            J[i, 5] = Rb[i, 0] * uy - Rb[i, 1] * ux
        if not np.all(np.isfinite(J)):
            break
        try:
            delta = np.linalg.solve(J, -r)
        except Exception:  # singular: reported as not converged, as dgesv's info != 0
            break
        for k in range(3):
            p[k] += delta[k]
        wx, wy, wz = delta[3], delta[4], delta[5]
        angle2 = wx * wx + wy * wy + wz * wz
        if angle2 < 1e-16:
            a = 1.0 - angle2 / 6.0
            b = 0.5 - angle2 / 24.0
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
        R = E @ R
    out_p[:] = p
    out_R[:, :] = R
    return max_iter, False, residual


@jit
def _figures_kernel(
    a_P: FloatArray,
    b_D: FloatArray,
    base_axis_P: FloatArray,
    platform_axis_D: FloatArray,
    platform_radius: float,
    p: FloatArray,
    R: FloatArray,
    out: FloatArray,
) -> float:
    """Leg lengths, base and platform joint cones (rad) into ``out`` (3 × 6); returns the
    scaled Jacobian's condition number (inf when singular), as ``_pose_figure_single``."""
    Js = np.empty((6, 6))
    for i in range(6):
        rb0 = b_D[i, 0] * R[0, 0] + b_D[i, 1] * R[0, 1] + b_D[i, 2] * R[0, 2]
        rb1 = b_D[i, 0] * R[1, 0] + b_D[i, 1] * R[1, 1] + b_D[i, 2] * R[1, 2]
        rb2 = b_D[i, 0] * R[2, 0] + b_D[i, 1] * R[2, 1] + b_D[i, 2] * R[2, 2]
        l0 = rb0 + (p[0] - a_P[i, 0])
        l1 = rb1 + (p[1] - a_P[i, 1])
        l2 = rb2 + (p[2] - a_P[i, 2])
        length = math.sqrt(l0 * l0 + l1 * l1 + l2 * l2)
        u0, u1, u2 = l0 / length, l1 / length, l2 / length
        cos_b = u0 * base_axis_P[i, 0] + u1 * base_axis_P[i, 1] + u2 * base_axis_P[i, 2]
        # (Rᵀ·u)·platform_axis: the leg's direction seen from the deck.
        d0 = u0 * R[0, 0] + u1 * R[1, 0] + u2 * R[2, 0]
        d1 = u0 * R[0, 1] + u1 * R[1, 1] + u2 * R[2, 1]
        d2 = u0 * R[0, 2] + u1 * R[1, 2] + u2 * R[2, 2]
        cos_p = d0 * platform_axis_D[i, 0] + d1 * platform_axis_D[i, 1] + d2 * platform_axis_D[i, 2]
        out[0, i] = length
        out[1, i] = math.acos(min(max(cos_b, -1.0), 1.0))
        out[2, i] = math.acos(min(max(cos_p, -1.0), 1.0))
        Js[i, 0] = u0
        Js[i, 1] = u1
        Js[i, 2] = u2
        Js[i, 3] = (rb1 * u2 - rb2 * u1) / platform_radius
        Js[i, 4] = (rb2 * u0 - rb0 * u2) / platform_radius
        Js[i, 5] = (rb0 * u1 - rb1 * u0) / platform_radius
    if not np.all(np.isfinite(Js)):
        return math.inf
    sv = np.linalg.svd(Js)[1]
    if sv[5] > 0.0:
        return float(sv[0] / sv[5])
    return math.inf


@jit
def _fk_check_kernel(
    a_P: FloatArray,
    b_D: FloatArray,
    base_axis_P: FloatArray,
    platform_axis_D: FloatArray,
    platform_radius: float,
    limits: FloatArray,
    target: FloatArray,
    p0: FloatArray,
    R0: FloatArray,
    out_p: FloatArray,
    out_R: FloatArray,
    fig: FloatArray,
) -> int:
    """FK from the seed, then the pose's figures against ``limits`` (stroke low/high, base
    and platform cone, condition, each :data:`MARGIN` inside): 0 passes, 1 converged but
    not clearly inside, 2 not converged from this seed."""
    _it, ok, _res = _fk_kernel(a_P, b_D, target, p0, R0, 1e-10, 20, out_p, out_R)
    if not ok:
        return 2
    cond = _figures_kernel(
        a_P, b_D, base_axis_P, platform_axis_D, platform_radius, out_p, out_R, fig
    )
    if not cond <= limits[4]:
        return 1
    for i in range(6):
        if not (
            fig[0, i] >= limits[0]
            and fig[0, i] <= limits[1]
            and fig[1, i] <= limits[2]
            and fig[2, i] <= limits[3]
        ):
            return 1
    return 0


class FastGeometry:
    """The compiled kernels bound to one geometry (arrays made contiguous once)."""

    def __init__(self, geom: StewartGeometry) -> None:
        self.geom = geom
        self._a = np.ascontiguousarray(geom.a_P, dtype=np.float64)
        self._b = np.ascontiguousarray(geom.b_D, dtype=np.float64)
        self._base_axis = np.ascontiguousarray(geom.base_axis_P, dtype=np.float64)
        self._platform_axis = np.ascontiguousarray(geom.platform_axis_D, dtype=np.float64)
        self._neutral = np.ascontiguousarray(geom.neutral_p_PD, dtype=np.float64)
        self._eye = np.eye(3)
        self._fig = np.empty((3, 6))
        g = geom
        self._limits = np.array(
            [
                g.stroke_lower_m + MARGIN,
                g.stroke_upper_m - MARGIN,
                g.base_cone_max_rad - MARGIN,
                g.platform_cone_max_rad - MARGIN,
                g.condition_max * (1.0 - MARGIN),
            ]
        )

    def warm_up(self) -> None:
        """Load (or compile, the first time on a host) the kernels now, not in a cycle."""
        neutral = tuple(float(v) for v in np.sqrt(np.sum((self._neutral - self._a) ** 2, axis=1)))
        fk = self.forward_kinematics(neutral)
        self.pose_passes(fk.p_PD, fk.R_PD)
        self.check(neutral, None, None)

    def check(
        self,
        lengths: tuple[float, ...],
        seed_p: FloatArray | None,
        seed_R: FloatArray | None,
    ) -> tuple[FkResult | None, bool]:
        """FK of finite ``lengths`` from the seed (the reference's first attempt) and whether
        the pose passes ``check_pose`` clearly: ``(pose, True)``; otherwise ``(None, False)``,
        and the caller asks the reference functions (FK again, from the seed then from
        neutral, then ``check_pose``) for the verdict and its reasons."""
        p0 = self._neutral if seed_p is None else seed_p
        R0 = self._eye if seed_R is None else seed_R
        p = np.empty(3)
        R = np.empty((3, 3))
        code = _fk_check_kernel(
            self._a, self._b, self._base_axis, self._platform_axis,
            self.geom.platform_radius_m, self._limits, np.array(lengths), p0, R0, p, R, self._fig,
        )  # fmt: skip
        if code:
            return None, False
        return FkResult(p, R, 0, True, 0.0), True

    def forward_kinematics(
        self,
        lengths: FloatArray | tuple[float, ...],
        seed_p: FloatArray | None = None,
        seed_R: FloatArray | None = None,
        tol: float = 1e-10,
        max_iter: int = 20,
    ) -> FkResult:
        """:func:`controller.stewart_kinematics.forward_kinematics`, compiled."""
        target = np.asarray(lengths, dtype=np.float64)
        if target.shape != (6,) or not np.all(np.isfinite(target)):
            raise ValueError(f"lengths must be six finite values, got {target!r}")
        p0 = self._neutral if seed_p is None else np.ascontiguousarray(seed_p, dtype=np.float64)
        R0 = self._eye if seed_R is None else np.ascontiguousarray(seed_R, dtype=np.float64)
        p = np.empty(3)
        R = np.empty((3, 3))
        it, ok, residual = _fk_kernel(self._a, self._b, target, p0, R0, tol, max_iter, p, R)
        return FkResult(p, R, it, ok, residual)

    def lengths(self) -> FloatArray:
        """The leg lengths of the pose of the last :meth:`pose_passes` (a copy)."""
        return np.array(self._fig[0], dtype=np.float64)

    def pose_passes(self, p: FloatArray, R: FloatArray) -> bool:
        """Every figure of :func:`~controller.stewart_kinematics.check_pose` inside its limit
        by :data:`MARGIN`. False is no verdict: ask ``check_pose``."""
        fig = self._fig
        cond = _figures_kernel(
            self._a, self._b, self._base_axis, self._platform_axis,
            self.geom.platform_radius_m, p, R, fig,
        )  # fmt: skip
        lo, hi, base_max, platform_max, cond_max = (float(v) for v in self._limits)
        return bool(
            cond <= cond_max
            and fig[0].min() >= lo
            and fig[0].max() <= hi
            and fig[1].max() <= base_max
            and fig[2].max() <= platform_max
        )
