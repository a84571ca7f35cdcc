"""World → cell mapping, deck-motion allocation, and the whole-scenario reachability check.

Frames (``hilmsg.frames``): W scenario world, C lab cell, R robot base (at
track = 0), H sensor head (the vehicle's stand-in, B ≡ H up to ``X_BH``),
P Stewart platform base, D deck.

**Mapping.** A world pose ``(p_WA, R_WA)`` maps into the cell as
``p_CA = R_CW·(s·p_WA) + p_CW``, ``R_CA = R_CW·R_WA``: a rigid transform
``X_CW`` of the world scaled by ``s`` (Froude scale ``1/λ``: lengths × s,
angles unchanged; times × √s if the scenario is also time-scaled, see
:attr:`CellMapping.froude_time_scale`). Sensor data go back through the
inverse: positions ``p_W = R_CWᵀ·(p_C − p_CW)/s``, velocities and
accelerations ``R_CWᵀ·v_C/s`` (same time base), directions and angular rates
``R_CWᵀ·ω_C``.

**Allocation.** The landing needs the vehicle's pose *relative to the deck*;
when the mapped deck motion exceeds what the platform can do, the platform
takes part of it and the robot takes the rest, so that the head's pose in the
deck frame is kept: ``X_CH,cmd = X_CD,platform · X_CD,desired⁻¹ · X_CH,desired``.
Policies (:class:`Allocation`): ``PLATFORM`` (all on the platform),
``ATTITUDE`` (the platform takes the attitude and the horizontal motion, the
robot all the heave), ``SATURATE`` (the platform takes the attitude and the
translation up to a knee below what its stroke allows, then a smooth
saturation: the robot takes the remainder, with no step in either device's
acceleration).

**Scenario check.** :func:`check_scenario` maps a sampled trajectory of
vehicle and deck poses, allocates, streams the robot IK and checks the
platform (stroke, leg speed/acceleration, joint cones, conditioning) over
every sample before arming, and says at what time and why it fails.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller._jit import jit
from controller.robot.ik import RealTimeIk
from controller.robot.se3 import frozen, inverse, is_rigid
from controller.stewart_kinematics import (
    StewartGeometry,
    check_trajectory,
)
from hilmsg.errors import ConfigError
from hilmsg.robot import Verdict

FloatArray = NDArray[np.float64]

__all__ = [
    "Allocation",
    "CellMapping",
    "DeckShare",
    "DeckShares",
    "ScenarioCheck",
    "ScenarioFailure",
    "allocate_deck",
    "allocate_deck_batch",
    "check_scenario",
    "max_offset",
    "soft_saturate",
]


@dataclass(frozen=True, eq=False)
class CellMapping:
    """The configured placement of the scenario world and of both devices in the cell.

    * ``X_CW``: the (scaled) world frame in the cell, rigid.
    * ``scale``: cell length per world length (> 0; 1 = full scale).
    * ``X_CR``: robot base R (track = 0) in the cell (``RobotConfig.X_CR``).
    * ``X_CP``: platform base P in the cell.
    * ``X_BH``: vehicle body B → sensor head H (identity when the head's
      reference point is the vehicle's).
    """

    X_CW: FloatArray = field(default_factory=lambda: np.eye(4))
    scale: float = 1.0
    X_CR: FloatArray = field(default_factory=lambda: np.eye(4))
    X_CP: FloatArray = field(default_factory=lambda: np.eye(4))
    X_BH: FloatArray = field(default_factory=lambda: np.eye(4))
    X_RC: FloatArray = field(init=False, repr=False)
    X_PC: FloatArray = field(init=False, repr=False)
    X_HB: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        problems = []
        for name in ("X_CW", "X_CR", "X_CP", "X_BH"):
            try:
                X = frozen(getattr(self, name))
            except ValueError as exc:
                problems.append(f"{name}: {exc}")
                continue
            if not is_rigid(X):
                problems.append(f"{name} is not a rigid transform (orthonormal, det +1)")
            object.__setattr__(self, name, X)
        if not (math.isfinite(self.scale) and 0.0 < self.scale <= 10.0):
            problems.append(f"scale must be in (0, 10], got {self.scale!r}")
        if problems:
            raise ConfigError("CellMapping: " + "; ".join(problems))
        for name, X in (("X_RC", self.X_CR), ("X_PC", self.X_CP), ("X_HB", self.X_BH)):
            object.__setattr__(self, name, frozen(inverse(X)))

    @property
    def froude_time_scale(self) -> float:
        """Cell time per world time under Froude similarity (√scale)."""
        return math.sqrt(self.scale)

    # ------------------------------------------------------------ world ↔ cell

    def world_to_cell(self, X_WA: ArrayLike) -> FloatArray:
        """Pose (4×4) or poses (N, 4, 4) of a frame A from W to C."""
        X = np.asarray(X_WA, dtype=np.float64)
        scaled = X.copy()
        scaled[..., :3, 3] *= self.scale
        return np.asarray(self.X_CW @ scaled, dtype=np.float64)

    def cell_to_world(self, X_CA: ArrayLike) -> FloatArray:
        """Inverse of :meth:`world_to_cell` (for sensor data)."""
        X = np.asarray(X_CA, dtype=np.float64)
        out = inverse(self.X_CW) @ X
        out[..., :3, 3] /= self.scale
        return np.asarray(out, dtype=np.float64)

    def cell_to_world_position(self, p_C: ArrayLike) -> FloatArray:
        p = np.asarray(p_C, dtype=np.float64)
        R, t = self.X_CW[:3, :3], self.X_CW[:3, 3]
        return np.asarray(((p - t) @ R) / self.scale, dtype=np.float64)

    def cell_to_world_velocity(self, v_C: ArrayLike) -> FloatArray:
        """A linear velocity or acceleration (same time base): rotated and unscaled."""
        v = np.asarray(v_C, dtype=np.float64)
        return np.asarray((v @ self.X_CW[:3, :3]) / self.scale, dtype=np.float64)

    def cell_to_world_direction(self, w_C: ArrayLike) -> FloatArray:
        """A direction, angular rate or specific-force direction: rotated only."""
        w = np.asarray(w_C, dtype=np.float64)
        return np.asarray(w @ self.X_CW[:3, :3], dtype=np.float64)

    # ------------------------------------------------------------ device targets

    def head_target(self, X_WB: ArrayLike) -> FloatArray:
        """``X_RH``: the head target in the robot base frame for a vehicle pose in W."""
        return np.asarray(self.X_RC @ self.world_to_cell(X_WB) @ self.X_BH, dtype=np.float64)

    def deck_target(self, X_WD: ArrayLike) -> FloatArray:
        """``X_PD``: the deck target in the platform base frame for a deck pose in W."""
        return np.asarray(self.X_PC @ self.world_to_cell(X_WD), dtype=np.float64)

    def head_in_cell(self, X_RH: ArrayLike) -> FloatArray:
        """``X_CH`` from a head pose in R (e.g. from the measured joints)."""
        return np.asarray(self.X_CR @ np.asarray(X_RH, dtype=np.float64), dtype=np.float64)

    def vehicle_from_head(self, X_RH: ArrayLike) -> FloatArray:
        """``X_WB`` of the measured head: the inverse path, for emulated sensors."""
        return self.cell_to_world(self.head_in_cell(X_RH) @ self.X_HB)


class Allocation(Enum):
    """How the deck's motion is shared between the platform and the robot."""

    PLATFORM = "platform"
    ATTITUDE = "attitude"
    SATURATE = "saturate"


@dataclass(frozen=True, slots=True, eq=False)
class DeckShare:
    """One allocation: the platform's pose, and the correction applied to the head (in P)."""

    X_PD_platform: FloatArray  # what the platform is commanded (4×4, in P)
    X_PD_desired: FloatArray
    correction_P: FloatArray  # X_PD_platform · X_PD_desired⁻¹ (identity when all fits)
    # Fraction of the translation from neutral the platform takes (SATURATE, PLATFORM);
    # for ATTITUDE, of the heave: 0 (it all goes to the robot).
    platform_share: float


def soft_saturate(x: float, limit: float, knee: float) -> float:
    """``x`` up to ``knee·limit``, then a tanh blend that approaches ``limit`` (x, limit ≥ 0).

    C² at the knee (tanh has no curvature at 0), so a smooth desired motion
    gives a smooth share: no step in the platform's or the robot's acceleration.
    """
    if limit <= 0.0:
        return 0.0
    k = knee * limit
    if x <= k:
        return x
    w = limit - k
    return k + w * math.tanh((x - k) / w)


def _stroke_violation(
    geom: StewartGeometry, p: FloatArray, R: FloatArray, beta: float
) -> FloatArray:
    """Smooth maximum (log-sum-exp, scale 1/β) of the legs' stroke violations, in m.

    ``p`` (..., 3), ``R`` (..., 3, 3) → (...,). It bounds the true maximum from
    above (conservative) and, unlike it, has no kink where the binding leg
    changes (e.g. as roll changes sign), which would put a step into the
    share's acceleration.
    """
    lv = np.einsum("...ij,kj->...ki", R, geom.b_D) + (p[..., None, :] - geom.a_P)
    L = np.sqrt(np.einsum("...ki,...ki->...k", lv, lv))
    z = np.concatenate([L - geom.stroke_upper_m, geom.stroke_lower_m - L], axis=-1) * beta
    zmax = z.max(axis=-1)
    lse = zmax + np.log(np.exp(z - zmax[..., None]).sum(axis=-1))
    return np.asarray(lse / beta, dtype=np.float64)


def max_offset(
    geom: StewartGeometry,
    u: ArrayLike,
    R_PD: ArrayLike,
    smoothing_m: float = 0.01,
    grid: int = 48,
) -> FloatArray:
    """Largest distance (m) from neutral along unit directions ``u`` (N, 3) whose legs fit
    with attitudes ``R_PD`` (N, 3, 3), by the smooth stroke violation; (N,).

    Two rounds of a ``grid``-point search bracket the first crossing, then a
    linear interpolation of the (smooth) violation places it: ~µm resolution
    in two vectorised evaluations. 0 where the attitude alone does not fit.
    """
    U = np.asarray(u, dtype=np.float64)
    R = np.asarray(R_PD, dtype=np.float64)
    beta = 1.0 / smoothing_m
    p0 = geom.neutral_p_PD
    n = U.shape[0]
    lo = np.zeros(n)
    hi = np.full(n, 2.0 * (geom.leg_max_m - geom.leg_min_m))
    g_lo = _stroke_violation(geom, np.broadcast_to(p0, (n, 3)), R, beta)
    inside = g_lo <= 0.0
    g_hi = np.zeros(n)
    idx = np.arange(n)
    for _ in range(2):
        d = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, grid)[None, :]
        g = _stroke_violation(geom, p0 + d[..., None] * U[:, None, :], R[:, None], beta)
        out = g > 0.0
        first = np.where(out.any(axis=1), out.argmax(axis=1), grid - 1)
        first = np.maximum(first, 1)
        lo, hi = d[idx, first - 1], d[idx, first]
        g_lo, g_hi = g[idx, first - 1], g[idx, first]
    # Linear interpolation of the violation's zero inside the last bracket.
    frac = np.where(g_hi > g_lo, np.clip(-g_lo / np.where(g_hi > g_lo, g_hi - g_lo, 1.0), 0, 1), 0)
    d_star = np.where(g_hi > 0.0, lo + frac * (hi - lo), hi)
    return np.asarray(np.where(inside, d_star, 0.0), dtype=np.float64)


@jit
def _violation_one(
    px: float,
    py: float,
    pz: float,
    R: FloatArray,
    b_D: FloatArray,
    a_P: FloatArray,
    upper: float,
    lower: float,
    beta: float,
) -> float:
    """:func:`_stroke_violation` of one pose, compiled (the loop's allocation, per cycle)."""
    z = np.empty(12)
    for k in range(6):
        bx, by, bz = b_D[k, 0], b_D[k, 1], b_D[k, 2]
        lx = R[0, 0] * bx + R[0, 1] * by + R[0, 2] * bz + px - a_P[k, 0]
        ly = R[1, 0] * bx + R[1, 1] * by + R[1, 2] * bz + py - a_P[k, 1]
        lz = R[2, 0] * bx + R[2, 1] * by + R[2, 2] * bz + pz - a_P[k, 2]
        L = math.sqrt(lx * lx + ly * ly + lz * lz)
        z[k] = (L - upper) * beta
        z[6 + k] = (lower - L) * beta
    zmax = z[0]
    for v in z:
        zmax = max(zmax, v)
    total = 0.0
    for v in z:
        total += math.exp(v - zmax)
    return float((zmax + math.log(total)) / beta)


@jit
def _max_offset_one(
    p0: FloatArray,
    u: FloatArray,
    R: FloatArray,
    b_D: FloatArray,
    a_P: FloatArray,
    upper: float,
    lower: float,
    span: float,
    beta: float,
    grid: int,
) -> float:
    """:func:`max_offset` for one direction, compiled: the same two bracketing rounds and
    interpolation, evaluated point by point up to the first crossing."""
    if _violation_one(p0[0], p0[1], p0[2], R, b_D, a_P, upper, lower, beta) > 0.0:
        return 0.0
    d = np.empty(grid)
    g = np.empty(grid)
    lo, hi = 0.0, span
    g_lo = g_hi = 0.0
    for _ in range(2):
        first = grid - 1
        n = 0
        for j in range(grid):
            d[j] = lo + (hi - lo) * (j / (grid - 1))
            g[j] = _violation_one(
                p0[0] + d[j] * u[0],
                p0[1] + d[j] * u[1],
                p0[2] + d[j] * u[2],
                R,
                b_D,
                a_P,
                upper,
                lower,
                beta,
            )
            n = j + 1
            if g[j] > 0.0:
                first = j
                break
        if first < 1:
            first = 1
            if n < 2:
                d[1] = lo + (hi - lo) / (grid - 1)
                g[1] = _violation_one(
                    p0[0] + d[1] * u[0],
                    p0[1] + d[1] * u[1],
                    p0[2] + d[1] * u[2],
                    R,
                    b_D,
                    a_P,
                    upper,
                    lower,
                    beta,
                )
        lo, hi = d[first - 1], d[first]
        g_lo, g_hi = g[first - 1], g[first]
    if g_hi <= 0.0:
        return hi
    frac = 0.0
    if g_hi > g_lo:
        frac = min(1.0, max(0.0, -g_lo / (g_hi - g_lo)))
    return lo + frac * (hi - lo)


def max_offset_one(
    geom: StewartGeometry,
    u: FloatArray,
    R_PD: FloatArray,
    smoothing_m: float = 0.01,
    grid: int = 48,
) -> float:
    """:func:`max_offset` of one direction ``u`` (3,) and attitude ``R_PD`` (3, 3), compiled
    (~µs, against ~0.2–1 ms vectorised for one direction): the loop's deck allocation."""
    return float(
        _max_offset_one(
            np.ascontiguousarray(geom.neutral_p_PD, dtype=np.float64),
            np.ascontiguousarray(u, dtype=np.float64),
            np.ascontiguousarray(R_PD, dtype=np.float64),
            geom.b_D,
            geom.a_P,
            geom.stroke_upper_m,
            geom.stroke_lower_m,
            2.0 * (geom.leg_max_m - geom.leg_min_m),
            1.0 / smoothing_m,
            grid,
        )
    )


def allocate_deck(
    geom: StewartGeometry,
    X_PD: ArrayLike,
    policy: Allocation = Allocation.SATURATE,
    knee: float = 0.8,
    smoothing_m: float = 0.01,
) -> DeckShare:
    """Share a desired deck pose (in P) between the platform and the robot (module docstring).

    SATURATE: the platform takes the full attitude and the translation from
    neutral up to ``knee`` of the largest that fits (legs within stroke, with
    margin, along that direction and with that attitude), then softly less
    (:func:`soft_saturate`); when the attitude alone does not fit, the share
    is 0 and the platform check reports it.
    """
    X = np.asarray(X_PD, dtype=np.float64)
    shares = allocate_deck_batch(geom, X[None], policy, knee, smoothing_m)
    return DeckShare(
        shares.X_PD_platform[0], X, shares.correction_P[0], float(shares.platform_share[0])
    )


@dataclass(frozen=True, slots=True, eq=False)
class DeckShares:
    """:class:`DeckShare` for N poses at once (arrays with a leading N axis)."""

    X_PD_platform: FloatArray  # (N, 4, 4)
    correction_P: FloatArray  # (N, 4, 4)
    platform_share: FloatArray  # (N,)


def allocate_deck_batch(
    geom: StewartGeometry,
    X_PD: ArrayLike,
    policy: Allocation = Allocation.SATURATE,
    knee: float = 0.8,
    smoothing_m: float = 0.01,
) -> DeckShares:
    """Vectorised :func:`allocate_deck` over (N, 4, 4) desired deck poses."""
    if not 0.0 < knee < 1.0:
        raise ConfigError(f"allocate_deck: knee must be in (0, 1), got {knee!r}")
    if not (math.isfinite(smoothing_m) and smoothing_m > 0.0):
        raise ConfigError(f"allocate_deck: smoothing_m must be > 0, got {smoothing_m!r}")
    X = np.asarray(X_PD, dtype=np.float64)
    n = X.shape[0]
    p0 = geom.neutral_p_PD
    offset = X[:, :3, 3] - p0
    if policy is Allocation.PLATFORM:
        share = np.ones(n)
        p_plat = X[:, :3, 3].copy()
    elif policy is Allocation.ATTITUDE:
        share = np.zeros(n)
        p_plat = X[:, :3, 3].copy()
        p_plat[:, 2] = p0[2]
    else:
        d = np.linalg.norm(offset, axis=1)
        safe = np.where(d > 1e-12, d, 1.0)
        u = np.where(d[:, None] > 1e-12, offset / safe[:, None], np.array([0.0, 0.0, 1.0]))
        limit = max_offset(geom, u, X[:, :3, :3], smoothing_m)
        sat = np.array(
            [soft_saturate(float(a), float(b), knee) for a, b in zip(d, limit, strict=True)]
        )
        share = np.where(d > 1e-12, sat / safe, 1.0)
        p_plat = p0 + share[:, None] * offset
    X_plat = X.copy()
    X_plat[:, :3, 3] = p_plat
    # correction = X_plat · X⁻¹ (same rotation): a pure translation by the difference.
    correction = np.tile(np.eye(4), (n, 1, 1))
    correction[:, :3, 3] = p_plat - X[:, :3, 3]
    return DeckShares(X_plat, correction, share)


@dataclass(frozen=True, slots=True)
class ScenarioFailure:
    """Where and why one device fails: sample index, scenario time, reasons."""

    device: str  # "robot" or "platform"
    index: int
    t_s: float
    reasons: tuple[str, ...]


@dataclass(frozen=True, slots=True, eq=False)
class ScenarioCheck:
    """The verdict on a whole scenario, before arming.

    ``ok`` only when every sample of both devices passes. ``failures`` has
    the first failure of each device (a device that fails once is reported
    once, at its first failing sample, with the reasons there).
    ``q_robot`` (N, nq) and ``platform_lengths_m`` (N, 6) are the planned
    joint trajectories (the robot's up to its first failure, then held).
    """

    ok: bool
    failures: tuple[ScenarioFailure, ...]
    q_robot: FloatArray
    platform_lengths_m: FloatArray
    robot_verdicts: NDArray[np.int_]
    platform_share: FloatArray  # (N,) translation share taken by the platform
    max_robot_error_m: float  # largest head position error over the sent commands

    def summary(self, where: Callable[[float], str] | None = None) -> str:
        """The verdict in words; ``where`` (a scenario time → e.g. its flight phase) adds
        what part of the flight each failure is in."""
        if self.ok:
            return "scenario reachable: every sample of the robot and the platform passes"

        def at(f: ScenarioFailure) -> str:
            part = where(f.t_s) if where is not None else ""
            return f"{part}; sample {f.index}" if part else f"sample {f.index}"

        return "; ".join(
            f"{f.device} fails at t = {f.t_s:.3f} s ({at(f)}): {'; '.join(f.reasons)}"
            for f in self.failures
        )


def check_scenario(
    mapping: CellMapping,
    ik: RealTimeIk,
    geom: StewartGeometry,
    t_s: ArrayLike,
    X_WB: ArrayLike,
    X_WD: ArrayLike,
    policy: Allocation = Allocation.SATURATE,
    q_reference: ArrayLike | None = None,
    strict: bool = True,
    tracking: tuple[float, float, float] | None = None,
) -> ScenarioCheck:
    """Check a sampled scenario (uniform times ``t_s`` (N,), vehicle ``X_WB`` and deck
    ``X_WD`` poses (N, 4, 4) in W) for both devices, sample by sample.

    The robot is seeded from the closed form at the first sample (nearest
    ``q_reference``, default mid-range) and then streamed through the real-time IK at
    the sample period, exactly as the loop would. With ``strict`` a CLAMPED
    robot sample (speed/acceleration not enough to follow) fails too; else only
    UNREACHABLE does. ``tracking`` = (metres, degrees, seconds): the loop's own rule for a
    robot that no longer reproduces the vehicle (``loop.tracking_error_*``): a robot whose
    streamed head stays further than that from the path for that long fails, as the loop
    would abort the flight there.
    """
    t = np.asarray(t_s, dtype=np.float64)
    XB = np.asarray(X_WB, dtype=np.float64)
    XD = np.asarray(X_WD, dtype=np.float64)
    n = t.size
    if n < 2 or XB.shape != (n, 4, 4) or XD.shape != (n, 4, 4):
        raise ConfigError(
            f"scenario: need N ≥ 2 times and (N, 4, 4) poses, got t {t.shape}, "
            f"X_WB {XB.shape}, X_WD {XD.shape}"
        )
    dts = np.diff(t)
    dt = float(dts.mean())
    if not (dt > 0 and np.all(np.abs(dts - dt) <= 1e-6 * max(dt, 1e-9) + 1e-9)):
        raise ConfigError("scenario: samples must be uniformly spaced in time")
    if not (np.all(np.isfinite(XB)) and np.all(np.isfinite(XD))):
        finite = np.isfinite(XB).all(axis=(1, 2)) & np.isfinite(XD).all(axis=(1, 2))
        bad = int(np.flatnonzero(~finite)[0])
        raise ConfigError(f"scenario: pose at t = {t[bad]:.3f} s is not finite")

    # Deck: map, allocate, check the platform on every sample.
    X_PD = mapping.deck_target(XD)
    shares = allocate_deck_batch(geom, X_PD, policy)
    X_plat = shares.X_PD_platform
    share = shares.platform_share
    plat = check_trajectory(geom, X_plat[:, :3, 3], X_plat[:, :3, :3], dt)
    failures: list[ScenarioFailure] = []
    if plat.first_failure is not None:
        i = plat.first_failure
        failures.append(ScenarioFailure("platform", i, float(t[i]), plat.reasons))

    # Robot: head targets with the deck residual, streamed through the IK.
    X_RH = np.empty((n, 4, 4))
    X_CH = mapping.world_to_cell(XB) @ mapping.X_BH
    for i in range(n):
        # Keep the head's pose relative to the deck: the correction, expressed in C.
        corr_C = mapping.X_CP @ shares.correction_P[i] @ mapping.X_PC
        X_RH[i] = mapping.X_RC @ corr_C @ X_CH[i]
    stream = RealTimeIk(ik.robot, replace(ik.options, dt_s=dt))
    nq = ik.robot.nq
    q_traj = np.empty((n, nq))
    verdicts = np.empty(n, dtype=np.int_)
    ref = None if q_reference is None else np.asarray(q_reference, dtype=np.float64)
    check0 = stream.reach(X_RH[0], reference=ref)
    max_err = 0.0
    if not check0.reachable or check0.q is None:
        failures.append(ScenarioFailure("robot", 0, float(t[0]), (check0.reason,)))
        q_traj[:] = np.nan
        verdicts[:] = int(Verdict.UNREACHABLE)
    else:
        state = stream.seed(X_RH[0], reference=check0.q)
        robot_failed = False
        behind: tuple[int, float, float] | None = None  # (first index, worst mm, worst °)
        for i in range(n):
            state, res = stream.step(state, X_RH[i])
            q_traj[i] = res.q
            verdicts[i] = int(res.verdict)
            if res.send:
                max_err = max(max_err, res.position_error_m)
            bad = res.verdict == Verdict.UNREACHABLE or (strict and res.verdict == Verdict.CLAMPED)
            if bad and not robot_failed:
                robot_failed = True
                failures.append(ScenarioFailure("robot", i, float(t[i]), res.reasons))
            if tracking is not None and not robot_failed:
                e_mm, e_deg = res.position_error_m * 1e3, math.degrees(res.rotation_error_rad)
                if e_mm <= tracking[0] * 1e3 and e_deg <= tracking[1]:
                    behind = None
                    continue
                if behind is None:
                    behind = (i, e_mm, e_deg)
                else:
                    behind = (behind[0], max(behind[1], e_mm), max(behind[2], e_deg))
                i0 = behind[0]
                if t[i] - t[i0] >= tracking[2]:
                    robot_failed = True
                    failures.append(
                        ScenarioFailure(
                            "robot",
                            i0,
                            float(t[i0]),
                            (
                                f"falls behind the vehicle: up to {behind[1]:.0f} mm, "
                                f"{behind[2]:.1f}° for {t[i] - t[i0]:.2f} s (the loop aborts "
                                f"beyond {tracking[0] * 1e3:.0f} mm or {tracking[1]:g}° for "
                                f"{tracking[2]:g} s): its speeds and accelerations do not "
                                f"follow the path there",
                                *res.reasons,
                            ),
                        )
                    )
    failures.sort(key=lambda f: f.index)
    return ScenarioCheck(
        ok=not failures,
        failures=tuple(failures),
        q_robot=q_traj,
        platform_lengths_m=plat.lengths_m,
        robot_verdicts=verdicts,
        platform_share=share,
        max_robot_error_m=max_err,
    )
