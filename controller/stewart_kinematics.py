"""Kinematics of a 6-6 Stewart platform (hexapod): geometry, IK, Jacobian, FK, checks.

Frames (see ``hilmsg.frames``): P is the platform *base* (fixed to the floor,
z up, origin at the centre of the base joint circle); D is the deck (the moving
top, origin at the centre of the platform joint circle, z up at neutral). A
pose of the deck is ``(p_PD, R_PD)``: position of D's origin in P (m) and the
rotation from D to P.

Leg i runs from base joint ``a_i`` (in P) to platform joint ``b_i`` (in D):

* IK (closed form): ``l_i = p_PD + R_PD·b_i − a_i``, ``L_i = |l_i|``.
* Jacobian: ``L̇ = J·[v; ω]`` with row i ``[u_iᵀ, ((R_PD·b_i) × u_i)ᵀ]``, where
  ``u_i = l_i/L_i``, ``v`` the velocity of D's origin in P and ``ω`` the
  angular velocity of D, both expressed in P.
* FK: Newton–Raphson on the six lengths with that Jacobian, warm-started from
  the previous pose (2 iterations at 250 Hz, ≤ 4 from neutral), with the
  rotation updated on SO(3) by ``R ← exp(δθ^)·R``.

Joint layout (the classic 6-6 arrangement): base joints in three pairs centred
at 0°, 120°, 240° about z_P, ``±half_angle_base`` apart; platform joints in
three pairs centred at 60°, 180°, 300° about z_D, ``±half_angle_platform``;
leg ``2k`` joins base joint at ``120k° + α_b`` to platform joint at
``120k° + 60° − α_p``, leg ``2k+1`` joins ``120k° + 120° − α_b`` to
``120k° + 60° + α_p``. For the example lab geometry this reproduces the
single-DOF ranges of ``docs/kinematics.md`` (section 4: surge ±0.57 m, sway
±0.55 m, heave +0.32/−0.34 m, roll/pitch ±25–26°, yaw ±44°, tilt ~10° at
±0.2 m heave); see ``tests/controller/test_stewart_kinematics.py``.

Checks return a :class:`StewartCheck` whose ``verdict`` is a
:class:`hilmsg.robot.Verdict`: REACHABLE (every check passes) or UNREACHABLE
(with one reason per failed check). :func:`limit_leg_step` is the per-cycle
limiter a loop or driver applies before sending lengths: its result is never
beyond a stroke or speed limit, and CLAMPED says it had to change the request.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import lapack as _lapack

from controller.motion_limits import limit_step
from hilmsg.errors import ConfigError
from hilmsg.robot import Verdict

FloatArray = NDArray[np.float64]

__all__ = [
    "FkResult",
    "LegStep",
    "StewartCheck",
    "StewartGeometry",
    "TrajectoryCheck",
    "check_motion",
    "check_pose",
    "check_trajectory",
    "forward_kinematics",
    "forward_kinematics_batch",
    "leg_jacobian",
    "leg_jacobian_batch",
    "leg_lengths",
    "leg_lengths_batch",
    "leg_vectors",
    "limit_leg_step",
    "rotation_from_rpy",
    "rpy_from_rotation",
    "so3_exp",
    "so3_exp_batch",
]


# ---------------------------------------------------------------------------
# SO(3) helpers (small, allocation-light: these run every cycle)
# ---------------------------------------------------------------------------


def so3_exp(theta: ArrayLike) -> FloatArray:
    """Rotation matrix of the rotation vector ``theta`` (rad), Rodrigues' formula.

    Scalar arithmetic on purpose: for one 3×3 this is several times faster
    than the equivalent numpy expression, and it runs in every FK iteration.
    """
    wx, wy, wz = (float(v) for v in np.asarray(theta, dtype=np.float64))
    angle2 = wx * wx + wy * wy + wz * wz
    if angle2 < 1e-16:
        a, b = 1.0 - angle2 / 6.0, 0.5 - angle2 / 24.0
    else:
        angle = math.sqrt(angle2)
        a = math.sin(angle) / angle
        b = (1.0 - math.cos(angle)) / angle2
    # R = I + a·K + b·K², K = [w]×
    return np.array(
        [
            [1.0 - b * (wy * wy + wz * wz), -a * wz + b * wx * wy, a * wy + b * wx * wz],
            [a * wz + b * wx * wy, 1.0 - b * (wx * wx + wz * wz), -a * wx + b * wy * wz],
            [-a * wy + b * wx * wz, a * wx + b * wy * wz, 1.0 - b * (wx * wx + wy * wy)],
        ]
    )


def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> FloatArray:
    """``R = Rz(yaw)·Ry(pitch)·Rx(roll)`` (ZYX, the convention of ``StewartFeedback``)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rpy_from_rotation(R: ArrayLike) -> tuple[float, float, float]:
    """Inverse of :func:`rotation_from_rpy`: ``(roll, pitch, yaw)`` in rad."""
    M = np.asarray(R, dtype=np.float64)
    pitch = math.asin(max(-1.0, min(1.0, -float(M[2, 0]))))
    roll = math.atan2(float(M[2, 1]), float(M[2, 2]))
    yaw = math.atan2(float(M[1, 0]), float(M[0, 0]))
    return roll, pitch, yaw


# ---------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------


def _joint_circle(radius: float, centre_deg: float, half_angle: float, swap: bool) -> FloatArray:
    """Six joints on a circle (z = 0) in leg order; see the module docstring."""
    pts = np.empty((6, 3))
    for k in range(3):
        c = math.radians(centre_deg + 120.0 * k)
        if not swap:  # base: legs 2k, 2k+1 at c+α and c+120°−α
            angles = (c + half_angle, c + math.radians(120.0) - half_angle)
        else:  # platform: pair centred at c (= 120k + 60°): c−α and c+α
            angles = (c - half_angle, c + half_angle)
        for j, t in enumerate(angles):
            pts[2 * k + j] = (radius * math.cos(t), radius * math.sin(t), 0.0)
    return pts


@dataclass(frozen=True, eq=False)
class StewartGeometry:
    """Geometry and limits of a 6-6 hexapod (SI units; frames P and D).

    Joint positions follow from the radii and half-angles (module docstring).
    ``neutral_height_m`` is z of D's origin in P at the neutral (settled,
    mid-stroke) pose; the joint cone angles are measured from each leg's
    direction at neutral, i.e. the joints are assumed mounted aligned with the
    leg at neutral (the usual practice).
    """

    base_radius_m: float  # radius of the base joint circle (frame P, z = 0)
    platform_radius_m: float  # radius of the platform joint circle (frame D, z = 0)
    half_angle_base_rad: float  # half the angular spacing of a base joint pair
    half_angle_platform_rad: float  # half the angular spacing of a platform joint pair
    leg_min_m: float  # joint centre to joint centre, fully retracted
    leg_max_m: float  # fully extended
    leg_speed_max_mps: float
    leg_accel_max_mps2: float
    neutral_height_m: float
    base_cone_max_rad: float  # half-angle of the base joint's cone about its neutral axis
    platform_cone_max_rad: float
    stroke_margin_m: float = 0.005  # kept clear of both stroke ends by the checks/limiter
    condition_max: float = 25.0  # of the Jacobian scaled by the platform radius
    a_P: FloatArray = field(init=False, repr=False)  # (6, 3) base joints in P
    b_D: FloatArray = field(init=False, repr=False)  # (6, 3) platform joints in D
    base_axis_P: FloatArray = field(init=False, repr=False)  # (6, 3) unit leg dirs at neutral
    platform_axis_D: FloatArray = field(init=False, repr=False)  # same, in D
    # (lower, upper, speed, accel) per leg, for the limiter (built once)
    leg_limit_arrays: tuple[FloatArray, FloatArray, FloatArray, FloatArray] = field(
        init=False, repr=False
    )

    def __post_init__(self) -> None:
        problems = []
        for name in (
            "base_radius_m",
            "platform_radius_m",
            "leg_min_m",
            "leg_speed_max_mps",
            "leg_accel_max_mps2",
            "neutral_height_m",
            "base_cone_max_rad",
            "platform_cone_max_rad",
            "condition_max",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                problems.append(f"{name} must be finite and > 0, got {v!r}")
        for name in ("half_angle_base_rad", "half_angle_platform_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 < v < math.radians(60.0)):
                problems.append(f"{name} must be in (0, 60°), got {math.degrees(v):.3g}°")
        for name in ("base_cone_max_rad", "platform_cone_max_rad"):
            v = getattr(self, name)
            if v >= math.pi / 2:
                problems.append(f"{name} must be < 90°, got {math.degrees(v):.3g}°")
        if not (math.isfinite(self.leg_max_m) and self.leg_max_m > self.leg_min_m):
            problems.append(
                f"leg_max_m ({self.leg_max_m!r}) must exceed leg_min_m ({self.leg_min_m!r})"
            )
        if not (0.0 <= self.stroke_margin_m < 0.25 * (self.leg_max_m - self.leg_min_m)):
            problems.append(
                "stroke_margin_m must be in [0, a quarter of the stroke), "
                f"got {self.stroke_margin_m!r}"
            )
        if problems:
            raise ConfigError("StewartGeometry: " + "; ".join(problems))
        a_P = _joint_circle(self.base_radius_m, 0.0, self.half_angle_base_rad, swap=False)
        b_D = _joint_circle(self.platform_radius_m, 60.0, self.half_angle_platform_rad, swap=True)
        l0 = np.array([0.0, 0.0, self.neutral_height_m]) + b_D - a_P
        L0 = np.linalg.norm(l0, axis=1)
        lo, hi = self.leg_min_m + self.stroke_margin_m, self.leg_max_m - self.stroke_margin_m
        if L0.min() < lo or L0.max() > hi:
            raise ConfigError(
                f"StewartGeometry: neutral leg lengths {L0.min():.4f}..{L0.max():.4f} m are "
                f"outside the stroke {lo:.4f}..{hi:.4f} m (with margin): "
                "check neutral_height_m and the radii"
            )
        u0 = l0 / L0[:, None]
        six = np.ones(6)
        limits = tuple(six * v for v in (lo, hi, self.leg_speed_max_mps, self.leg_accel_max_mps2))
        for arr in limits:
            arr.setflags(write=False)
        object.__setattr__(self, "leg_limit_arrays", limits)
        for name, value in (
            ("a_P", a_P),
            ("b_D", b_D),
            ("base_axis_P", u0),
            ("platform_axis_D", u0),
        ):
            frozen = value.copy()
            frozen.setflags(write=False)
            object.__setattr__(self, name, frozen)

    @classmethod
    def example_lab(cls) -> StewartGeometry:
        """The example lab hexapod of ``docs/kinematics.md`` (section 4).

        Base radius 1.0 m, platform radius 0.75 m, joint pair half-angles
        10° (base) / 12° (platform), legs 1.2–1.8 m, neutral height 1.37 m
        (leg length 1.502 m at neutral, mid-stroke). Speed, acceleration, cone
        and conditioning limits are *not* in the spec: the values here are
        typical of electric motion bases of this size (0.5 m/s, 5 m/s²,
        universal joints ±35° about the neutral leg direction; the single-DOF
        ranges use up to ~30°) and must be replaced by the installed unit's data.
        """
        return cls(
            base_radius_m=1.0,
            platform_radius_m=0.75,
            half_angle_base_rad=math.radians(10.0),
            half_angle_platform_rad=math.radians(12.0),
            leg_min_m=1.2,
            leg_max_m=1.8,
            leg_speed_max_mps=0.5,
            leg_accel_max_mps2=5.0,
            neutral_height_m=1.37,
            base_cone_max_rad=math.radians(35.0),
            platform_cone_max_rad=math.radians(35.0),
        )

    @property
    def neutral_p_PD(self) -> FloatArray:
        """Deck position at neutral, in P (m)."""
        return np.array([0.0, 0.0, self.neutral_height_m])

    @property
    def neutral_lengths_m(self) -> FloatArray:
        return leg_lengths(self, self.neutral_p_PD, np.eye(3))

    @property
    def stroke_lower_m(self) -> float:
        """Shortest length the checks accept (min + margin)."""
        return self.leg_min_m + self.stroke_margin_m

    @property
    def stroke_upper_m(self) -> float:
        return self.leg_max_m - self.stroke_margin_m


# ---------------------------------------------------------------------------
# IK and Jacobian
# ---------------------------------------------------------------------------


def leg_vectors(geom: StewartGeometry, p_PD: ArrayLike, R_PD: ArrayLike) -> FloatArray:
    """``l_i = p_PD + R_PD·b_i − a_i`` as a (6, 3) array in P (m)."""
    p = np.asarray(p_PD, dtype=np.float64)
    R = np.asarray(R_PD, dtype=np.float64)
    return np.asarray(geom.b_D @ R.T + (p - geom.a_P), dtype=np.float64)


def leg_lengths(geom: StewartGeometry, p_PD: ArrayLike, R_PD: ArrayLike) -> FloatArray:
    """Closed-form IK: the six leg lengths (m) for a deck pose ``(p_PD, R_PD)``."""
    lv = leg_vectors(geom, p_PD, R_PD)
    return np.asarray(np.sqrt(np.einsum("ij,ij->i", lv, lv)), dtype=np.float64)


def _batch_vectors(geom: StewartGeometry, p: FloatArray, R: FloatArray) -> FloatArray:
    """(N, 6, 3) leg vectors for N poses."""
    return np.asarray(
        np.einsum("nij,kj->nki", R, geom.b_D) + (p[:, None, :] - geom.a_P[None, :, :]),
        dtype=np.float64,
    )


def leg_lengths_batch(geom: StewartGeometry, p_PD: ArrayLike, R_PD: ArrayLike) -> FloatArray:
    """Vectorised IK: ``p_PD`` (N, 3), ``R_PD`` (N, 3, 3) → lengths (N, 6)."""
    lv = _batch_vectors(
        geom, np.asarray(p_PD, dtype=np.float64), np.asarray(R_PD, dtype=np.float64)
    )
    return np.asarray(np.sqrt(np.einsum("nki,nki->nk", lv, lv)), dtype=np.float64)


def _cross_rows(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise cross product of two (..., 3) arrays (faster than ``np.cross`` here)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _jacobian_from(Rb: FloatArray, lv: FloatArray, length: FloatArray) -> FloatArray:
    """Jacobian rows ``[u_i, (R·b_i) × u_i]`` from the rotated platform joints and legs."""
    u = lv / length[:, None]
    J = np.empty((6, 6))
    J[:, :3] = u
    J[:, 3:] = _cross_rows(Rb, u)
    return J


def leg_jacobian(geom: StewartGeometry, p_PD: ArrayLike, R_PD: ArrayLike) -> FloatArray:
    """(6, 6) Jacobian: ``L̇ = J·[v_PD; ω_PD]`` (v in m/s, ω in rad/s, both in P)."""
    p = np.asarray(p_PD, dtype=np.float64)
    R = np.asarray(R_PD, dtype=np.float64)
    Rb = geom.b_D @ R.T
    lv = Rb + (p - geom.a_P)
    return _jacobian_from(Rb, lv, np.sqrt(np.einsum("ij,ij->i", lv, lv)))


def leg_jacobian_batch(geom: StewartGeometry, p_PD: ArrayLike, R_PD: ArrayLike) -> FloatArray:
    """Vectorised :func:`leg_jacobian`: (N, 3), (N, 3, 3) → (N, 6, 6)."""
    p = np.asarray(p_PD, dtype=np.float64)
    R = np.asarray(R_PD, dtype=np.float64)
    Rb = np.einsum("nij,kj->nki", R, geom.b_D)
    lv = Rb + (p[:, None, :] - geom.a_P[None, :, :])
    u = lv / np.linalg.norm(lv, axis=2, keepdims=True)
    return np.concatenate([u, _cross_rows(Rb, u)], axis=2)


def _scaled_condition(geom: StewartGeometry, J: FloatArray) -> FloatArray:
    """Condition number(s) of J (6, 6) or (N, 6, 6), rotational columns over the platform radius.

    The scaling makes the columns dimensionless (m/m and m/(rad·m)), so the
    number does not change with the unit of length.
    """
    Js = J.copy()
    Js[..., 3:] /= geom.platform_radius_m
    s = np.linalg.svd(Js, compute_uv=False)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(s[..., 0] / s[..., -1], dtype=np.float64)


# ---------------------------------------------------------------------------
# FK
# ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class FkResult:
    """Deck pose solved from leg lengths. ``residual_m`` is max |L(pose) − L_measured|."""

    p_PD: FloatArray
    R_PD: FloatArray
    iterations: int
    converged: bool
    residual_m: float


def forward_kinematics(
    geom: StewartGeometry,
    lengths: ArrayLike,
    seed_p: ArrayLike | None = None,
    seed_R: ArrayLike | None = None,
    tol: float = 1e-10,
    max_iter: int = 20,
) -> FkResult:
    """Deck pose from six leg lengths (m) by Newton–Raphson, warm-started.

    Seed with the previous cycle's pose (2 iterations at 250 Hz); without a
    seed the neutral pose is used. ``tol`` is on the largest leg-length
    residual (m). ``converged`` is False when ``max_iter`` is reached or the
    Jacobian becomes singular; the last iterate is returned either way and
    must not be trusted then.
    """
    target = np.asarray(lengths, dtype=np.float64)
    if target.shape != (6,) or not np.all(np.isfinite(target)):
        raise ValueError(f"lengths must be six finite values, got {target!r}")
    p = geom.neutral_p_PD if seed_p is None else np.array(seed_p, dtype=np.float64)
    R = np.eye(3) if seed_R is None else np.array(seed_R, dtype=np.float64)
    a_P, b_D = geom.a_P, geom.b_D
    residual = math.inf
    for it in range(max_iter + 1):
        Rb = b_D @ R.T
        lv = Rb + (p - a_P)
        length = np.sqrt(np.einsum("ij,ij->i", lv, lv))
        r = length - target
        residual = float(np.abs(r).max())
        if residual <= tol:
            return FkResult(p, R, it, True, residual)
        if it == max_iter:
            break
        # LAPACK directly: ~1 µs against ~6 µs for np.linalg.solve at 6×6.
        _, _, delta, info = _lapack.dgesv(_jacobian_from(Rb, lv, length), -r)
        if info != 0:
            break  # singular Jacobian: reported as not converged
        p = p + delta[:3]
        R = so3_exp(delta[3:]) @ R
    return FkResult(p, R, max_iter, False, residual)


def forward_kinematics_batch(
    geom: StewartGeometry,
    lengths: ArrayLike,
    seed_p: ArrayLike,
    seed_R: ArrayLike,
    iterations: int = 8,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Vectorised Newton–Raphson FK over N leg-length sets (fixed iteration count).

    Returns ``(p_PD (N, 3), R_PD (N, 3, 3), residual_m (N,))``. For tests and
    offline studies; the loop uses :func:`forward_kinematics`.
    """
    target = np.asarray(lengths, dtype=np.float64)
    p = np.array(seed_p, dtype=np.float64)
    R = np.array(seed_R, dtype=np.float64)
    for _ in range(iterations):
        Rb = np.einsum("nij,kj->nki", R, geom.b_D)
        lv = Rb + (p[:, None, :] - geom.a_P[None, :, :])
        length = np.sqrt(np.einsum("nki,nki->nk", lv, lv))
        u = lv / length[..., None]
        J = np.concatenate([u, _cross_rows(Rb, u)], axis=2)
        delta = np.linalg.solve(J, -(length - target)[..., None])[..., 0]
        p = p + delta[:, :3]
        R = np.einsum("nij,njk->nik", so3_exp_batch(delta[:, 3:]), R)
    residual = np.abs(leg_lengths_batch(geom, p, R) - target).max(axis=1)
    return p, R, residual


def so3_exp_batch(theta: ArrayLike) -> FloatArray:
    """Vectorised :func:`so3_exp`: (N, 3) rotation vectors → (N, 3, 3)."""
    w = np.asarray(theta, dtype=np.float64)
    angle = np.linalg.norm(w, axis=1)
    K = np.zeros((w.shape[0], 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    a = np.where(small, 1.0 - angle**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    KK = np.einsum("nij,njk->nik", K, K)
    return np.asarray(np.eye(3) + a[:, None, None] * K + b[:, None, None] * KK, dtype=np.float64)


# ---------------------------------------------------------------------------
# Checks
# ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class StewartCheck:
    """Verdict of a pose (and optionally motion) check, with the figures behind it.

    ``reasons`` has one human-readable line per failed check (empty when
    REACHABLE). ``stroke_margin_m`` is the smallest distance of a leg to the
    nearer stroke limit *including* the configured margin (negative = beyond).
    Speeds and accelerations are None for a pose-only check.
    """

    verdict: Verdict
    reasons: tuple[str, ...]
    lengths_m: FloatArray
    stroke_margin_m: float
    base_cone_rad: FloatArray
    platform_cone_rad: FloatArray
    condition: float
    speeds_mps: FloatArray | None = None
    accels_mps2: FloatArray | None = None

    @property
    def ok(self) -> bool:
        return self.verdict == Verdict.REACHABLE


@dataclass(frozen=True, slots=True, eq=False)
class _PoseFigures:
    """Everything the checks look at, for N poses (arrays with a leading N axis)."""

    length: FloatArray  # (N, 6)
    cone_base: FloatArray  # (N, 6)
    cone_platform: FloatArray  # (N, 6)
    condition: FloatArray  # (N,)


def _pose_figures(geom: StewartGeometry, p: FloatArray, R: FloatArray) -> _PoseFigures:
    Rb = np.einsum("nij,kj->nki", R, geom.b_D)
    lv = Rb + (p[:, None, :] - geom.a_P[None, :, :])
    length = np.sqrt(np.einsum("nki,nki->nk", lv, lv))
    u = lv / length[..., None]
    cos_b = np.einsum("nki,ki->nk", u, geom.base_axis_P)
    u_D = np.einsum("nki,nij->nkj", u, R)  # Rᵀ·u_i, the leg direction seen from D
    cos_p = np.einsum("nki,ki->nk", u_D, geom.platform_axis_D)
    J = np.concatenate([u, _cross_rows(Rb, u)], axis=2)
    return _PoseFigures(
        length=length,
        cone_base=np.arccos(np.clip(cos_b, -1.0, 1.0)),
        cone_platform=np.arccos(np.clip(cos_p, -1.0, 1.0)),
        condition=_scaled_condition(geom, J),
    )


def _pose_figure_single(geom: StewartGeometry, p: FloatArray, R: FloatArray) -> _PoseFigures:
    """:func:`_pose_figures` for one pose, without the batch machinery (every cycle)."""
    Rb = geom.b_D @ R.T
    lv = Rb + (p - geom.a_P)
    length = np.sqrt(np.einsum("ij,ij->i", lv, lv))
    u = lv / length[:, None]
    cos_b = np.einsum("ij,ij->i", u, geom.base_axis_P)
    cos_p = np.einsum("ij,ij->i", u @ R, geom.platform_axis_D)
    Js = np.empty((6, 6))
    Js[:, :3] = u
    Js[:, 3:] = _cross_rows(Rb, u) / geom.platform_radius_m
    _, sv, _, info = _lapack.dgesdd(Js, compute_uv=0)
    cond = float(sv[0] / sv[-1]) if info == 0 and sv[-1] > 0.0 else math.inf
    return _PoseFigures(
        length=length[None, :],
        cone_base=np.arccos(np.clip(cos_b, -1.0, 1.0))[None, :],
        cone_platform=np.arccos(np.clip(cos_p, -1.0, 1.0))[None, :],
        condition=np.array([cond]),
    )


def _pose_failures(geom: StewartGeometry, f: _PoseFigures) -> NDArray[np.bool_]:
    """(N,) mask of poses failing stroke, cone or conditioning (NaN fails)."""
    length = f.length
    ok = (length >= geom.stroke_lower_m) & (length <= geom.stroke_upper_m)
    ok &= (f.cone_base <= geom.base_cone_max_rad) & (f.cone_platform <= geom.platform_cone_max_rad)
    return np.asarray(~ok.all(axis=1) | ~(f.condition <= geom.condition_max), dtype=np.bool_)


def _pose_reasons(geom: StewartGeometry, f: _PoseFigures, n: int) -> list[str]:
    length = f.length[n]
    lo, hi = geom.stroke_lower_m, geom.stroke_upper_m
    reasons = [
        f"leg {i + 1} length {length[i]:.4f} m < {lo:.4f} m (stroke min + margin)"
        for i in np.flatnonzero(~(length >= lo))
    ]
    reasons += [
        f"leg {i + 1} length {length[i]:.4f} m > {hi:.4f} m (stroke max − margin)"
        for i in np.flatnonzero(length > hi)
    ]
    for where, cone, limit in (
        ("base", f.cone_base[n], geom.base_cone_max_rad),
        ("platform", f.cone_platform[n], geom.platform_cone_max_rad),
    ):
        reasons += [
            f"leg {i + 1} {where} joint cone {math.degrees(cone[i]):.2f}° > "
            f"{math.degrees(limit):.2f}°"
            for i in np.flatnonzero(cone > limit)
        ]
    cond = float(f.condition[n])
    if not cond <= geom.condition_max:
        reasons.append(
            f"Jacobian condition number {cond:.3g} > {geom.condition_max:.3g} (near singular)"
        )
    return reasons


def _motion_reasons(geom: StewartGeometry, speed: FloatArray, accel: FloatArray) -> list[str]:
    vmax, amax = geom.leg_speed_max_mps, geom.leg_accel_max_mps2
    reasons = [
        f"leg {i + 1} speed {speed[i]:.4g} m/s beyond ±{vmax:.4g} m/s"
        for i in np.flatnonzero(~(np.abs(speed) <= vmax))
    ]
    reasons += [
        f"leg {i + 1} acceleration {accel[i]:.4g} m/s² beyond ±{amax:.4g} m/s²"
        for i in np.flatnonzero(~(np.abs(accel) <= amax))
    ]
    return reasons


def check_pose(geom: StewartGeometry, p_PD: ArrayLike, R_PD: ArrayLike) -> StewartCheck:
    """Check a deck pose: stroke (with margin), joint cone angles, conditioning."""
    p = np.asarray(p_PD, dtype=np.float64).reshape(1, 3)
    R = np.asarray(R_PD, dtype=np.float64).reshape(1, 3, 3)
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(R))):
        nan6 = np.full(6, np.nan)
        return StewartCheck(
            Verdict.UNREACHABLE, ("pose is not finite",), nan6, -math.inf, nan6, nan6, math.inf
        )
    f = _pose_figure_single(geom, p[0], R[0])
    length = f.length[0]
    margin = float(np.min(np.minimum(length - geom.stroke_lower_m, geom.stroke_upper_m - length)))
    reasons = _pose_reasons(geom, f, 0) if _pose_failures(geom, f)[0] else []
    verdict = Verdict.UNREACHABLE if reasons else Verdict.REACHABLE
    return StewartCheck(
        verdict,
        tuple(reasons),
        length,
        margin,
        f.cone_base[0],
        f.cone_platform[0],
        float(f.condition[0]),
    )


def check_motion(
    geom: StewartGeometry,
    p_PD: ArrayLike,
    R_PD: ArrayLike,
    prev_lengths_m: ArrayLike,
    prev_speeds_mps: ArrayLike,
    dt_s: float,
) -> StewartCheck:
    """:func:`check_pose` plus leg speed and acceleration against the previous cycle.

    Speeds are ``(L − L_prev)/dt`` and accelerations ``(L̇ − L̇_prev)/dt``.
    """
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
    pose = check_pose(geom, p_PD, R_PD)
    speed = (pose.lengths_m - np.asarray(prev_lengths_m, dtype=np.float64)) / dt_s
    accel = (speed - np.asarray(prev_speeds_mps, dtype=np.float64)) / dt_s
    reasons = list(pose.reasons) + _motion_reasons(geom, speed, accel)
    verdict = Verdict.UNREACHABLE if reasons else Verdict.REACHABLE
    return StewartCheck(
        verdict,
        tuple(reasons),
        pose.lengths_m,
        pose.stroke_margin_m,
        pose.base_cone_rad,
        pose.platform_cone_rad,
        pose.condition,
        speeds_mps=speed,
        accels_mps2=accel,
    )


@dataclass(frozen=True, slots=True, eq=False)
class TrajectoryCheck:
    """Result of :func:`check_trajectory` over N samples.

    ``failed`` is a boolean mask (N,); ``first_failure`` the index of the first
    failing sample (None when all pass) and ``reasons`` the reasons at that
    sample (the same wording as :func:`check_motion`).
    """

    lengths_m: FloatArray  # (N, 6)
    speeds_mps: FloatArray  # (N, 6)
    accels_mps2: FloatArray  # (N, 6)
    failed: NDArray[np.bool_]
    first_failure: int | None
    reasons: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return self.first_failure is None


def check_trajectory(
    geom: StewartGeometry,
    p_PD: ArrayLike,
    R_PD: ArrayLike,
    dt_s: float,
    start_lengths_m: ArrayLike | None = None,
) -> TrajectoryCheck:
    """Check a sampled deck trajectory (N poses at period ``dt_s``), vectorised.

    Every check of :func:`check_motion` on every sample, in one pass. Motion
    starts from rest at ``start_lengths_m`` (default: at the first pose).
    """
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
    p = np.asarray(p_PD, dtype=np.float64)
    R = np.asarray(R_PD, dtype=np.float64)
    f = _pose_figures(geom, p, R)
    length = f.length
    start = length[0] if start_lengths_m is None else np.asarray(start_lengths_m, np.float64)
    speed = np.diff(np.vstack([start[None, :], length]), axis=0) / dt_s
    accel = np.diff(np.vstack([np.zeros((1, 6)), speed]), axis=0) / dt_s
    failed = _pose_failures(geom, f)
    failed |= ~(np.abs(speed) <= geom.leg_speed_max_mps).all(axis=1)
    failed |= ~(np.abs(accel) <= geom.leg_accel_max_mps2).all(axis=1)
    idx = np.flatnonzero(failed)
    first = int(idx[0]) if idx.size else None
    reasons: tuple[str, ...] = ()
    if first is not None:
        reasons = tuple(
            _pose_reasons(geom, f, first) + _motion_reasons(geom, speed[first], accel[first])
        )
    return TrajectoryCheck(length, speed, accel, failed, first, reasons)


# ---------------------------------------------------------------------------
# Per-cycle limiter
# ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class LegStep:
    """Leg lengths and speeds to send this cycle, never beyond a stroke or speed limit."""

    lengths_m: FloatArray
    speeds_mps: FloatArray
    verdict: Verdict  # REACHABLE (as requested) or CLAMPED
    reasons: tuple[str, ...]


def limit_leg_step(
    geom: StewartGeometry,
    target_lengths_m: ArrayLike,
    prev_lengths_m: ArrayLike,
    prev_speeds_mps: ArrayLike,
    dt_s: float,
) -> LegStep:
    """Limit a requested set of lengths to the stroke (with margin), speed and acceleration.

    Braking-aware (see :mod:`controller.motion_limits`): a leg starting within
    its limits can always stop before its stroke end. A non-finite request is
    refused with ``ValueError``: there is nothing sensible to clamp it to.
    """
    target = np.asarray(target_lengths_m, dtype=np.float64)
    if target.shape != (6,) or not np.all(np.isfinite(target)):
        raise ValueError(f"target lengths must be six finite values, got {target!r}")
    lower, upper, speed, accel = geom.leg_limit_arrays
    step = limit_step(
        target,
        np.asarray(prev_lengths_m, dtype=np.float64),
        np.asarray(prev_speeds_mps, dtype=np.float64),
        dt_s,
        lower,
        upper,
        speed,
        accel,
        tol=1e-9,
    )
    reasons = tuple(
        f"leg {i + 1} clamped from {target[i]:.4f} m to {step.position[i]:.4f} m"
        for i in np.flatnonzero(step.clamped)
    )
    verdict = Verdict.CLAMPED if reasons else Verdict.REACHABLE
    return LegStep(step.position, step.speed, verdict, reasons)
