"""Parameter sets of the ABB IRB 7600 variants, the linear track and the cell mounting.

Sources (see ``docs/kinematics.md``, section 2): ABB product data for the
IRB 7600 as reproduced in ros-industrial ``abb_irb7600_support``, the
RobotComponents presets and the ARTE toolbox. Every variant shares one
ortho-parallel (OPW) geometry; only the forearm length ``c3`` changes.

Frames (``hilmsg.frames``): C cell, R robot base (at track = 0), F flange
(tool0), H sensor head. Mounting chain in the cell::

    X_CH = X_CB · X_BR · Track(s) · Arm(q) · X_FH

with B the base plate (track foot, or the floor plate without a track), R
the robot base on its pedestal, ``Track(s)`` a translation by ``s`` along
``track.axis_R`` (R at track = 0 is the frame the IK targets are given in)
and ``X_FH`` the tool.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from controller.robot.se3 import frozen, is_rigid, pose_xyz_rpy
from hilmsg.errors import ConfigError

FloatArray = NDArray[np.float64]

__all__ = [
    "VARIANTS",
    "A2A3Limit",
    "Irb7600Variant",
    "OpwGeometry",
    "RobotConfig",
    "TrackParams",
    "variant",
]


@dataclass(frozen=True, slots=True)
class OpwGeometry:
    """Ortho-parallel arm with a spherical wrist (opw_kinematics convention), m and rad.

    ``joint = sign · (θ_opw + offset)``. For the IRB 7600: offsets
    ``[0, 0, −π/2, 0, 0, 0]`` and all signs +1 (spec).
    """

    a1: float  # A1 axis to A2 axis, horizontal (m)
    a2: float  # elbow offset (m), negative for the IRB 7600
    b: float  # lateral offset (m)
    c1: float  # base to A2 axis, vertical (m)
    c2: float  # upper arm, A2 to A3 (m)
    c3: float  # forearm, A3 to wrist centre (m): the variant's parameter
    c4: float  # wrist centre to flange (m)
    offsets: tuple[float, float, float, float, float, float] = (0.0, 0.0, -math.pi / 2, 0, 0, 0)
    signs: tuple[int, int, int, int, int, int] = (1, 1, 1, 1, 1, 1)


@dataclass(frozen=True, slots=True)
class A2A3Limit:
    """One half-plane of ABB's interdependent A2/A3 working range: ``k2·A2 + k3·A3 ≤ bound``.

    The polygon is in the product manual of the installed unit; no public
    numeric source was found, so none is configured by default.
    """

    k2: float
    k3: float
    bound_rad: float
    label: str = "A2/A3 interdependent range"


@dataclass(frozen=True, slots=True)
class Irb7600Variant:
    """One IRB 7600 variant: geometry, joint ranges, speeds and assumed accelerations (SI).

    ``accel_max_rad_s2`` is *not* published by ABB; by default it is
    ``speed / accel_ramp_s`` (full speed reached in ``accel_ramp_s``), an
    assumption to replace with measured or motion-supervision values.
    """

    name: str
    payload_kg: float
    reach_m: float
    geometry: OpwGeometry
    lower_rad: tuple[float, ...]  # A1..A6
    upper_rad: tuple[float, ...]
    speed_max_rad_s: tuple[float, ...]
    speeds_verified: bool
    accel_ramp_s: float = 0.4

    def __post_init__(self) -> None:
        problems = []
        for name in ("lower_rad", "upper_rad", "speed_max_rad_s"):
            v = getattr(self, name)
            if len(v) != 6 or not all(math.isfinite(x) for x in v):
                problems.append(f"{name} must be six finite values, got {v!r}")
        if not problems:
            for i, (lo, hi) in enumerate(zip(self.lower_rad, self.upper_rad, strict=True)):
                if not lo < hi:
                    problems.append(f"A{i + 1}: lower {lo!r} rad must be below upper {hi!r} rad")
            if any(v <= 0.0 for v in self.speed_max_rad_s):
                problems.append(f"speed_max_rad_s must be > 0, got {self.speed_max_rad_s!r}")
        g = self.geometry
        if not (g.c2 > 0 and g.c3 > 0 and g.c4 >= 0 and g.c1 > 0):
            problems.append(f"geometry lengths c1..c4 must be positive, got {g!r}")
        if not (math.isfinite(self.accel_ramp_s) and self.accel_ramp_s > 0):
            problems.append(f"accel_ramp_s must be > 0, got {self.accel_ramp_s!r}")
        if problems:
            raise ConfigError(f"IRB 7600 variant {self.name!r}: " + "; ".join(problems))

    @property
    def accel_max_rad_s2(self) -> tuple[float, ...]:
        return tuple(v / self.accel_ramp_s for v in self.speed_max_rad_s)


def _deg(*values: float) -> tuple[float, ...]:
    return tuple(math.radians(v) for v in values)


def _irb7600(name: str, payload: float, reach: float, c3: float, speeds_deg: tuple[float, ...],
             verified: bool) -> Irb7600Variant:  # fmt: skip
    # Spec: a1 = 0.410, a2 = −0.165, b = 0, c1 = 0.780, c2 = 1.075, c4 = 0.250 m (all variants).
    geom = OpwGeometry(a1=0.410, a2=-0.165, b=0.0, c1=0.780, c2=1.075, c3=c3, c4=0.250)
    return Irb7600Variant(
        name=name,
        payload_kg=payload,
        reach_m=reach,
        geometry=geom,
        # Spec joint ranges (all variants): A1 ±180°, A2 −60/+85°, A3 −180/+60°,
        # A4 ±300°, A5 ±100°, A6 ±360°.
        lower_rad=_deg(-180, -60, -180, -300, -100, -360),
        upper_rad=_deg(180, 85, 60, 300, 100, 360),
        speed_max_rad_s=_deg(*speeds_deg),
        speeds_verified=verified,
    )


_SPEEDS_400 = (100.0, 60.0, 60.0, 100.0, 100.0, 190.0)

VARIANTS: dict[str, Irb7600Variant] = {
    v.name: v
    for v in (
        _irb7600("500/2.55", 500, 2.55, 1.056, (75, 50, 55, 100, 100, 160), True),
        _irb7600("400/2.55", 400, 2.55, 1.056, _SPEEDS_400, False),
        _irb7600("340/2.8", 340, 2.80, 1.306, _SPEEDS_400, False),
        _irb7600("325/3.1", 325, 3.10, 1.556, _SPEEDS_400, False),
        _irb7600("150/3.5", 150, 3.50, 2.012, _SPEEDS_400, True),
    )
}
"""The IRB 7600 variants of the spec, by ABB name (payload kg / reach m)."""


def variant(name: str) -> Irb7600Variant:
    """The variant called ``name`` (e.g. ``"150/3.5"``), or ConfigError listing the known ones."""
    key = name.removeprefix("IRB 7600-").removeprefix("IRB7600-").strip()
    try:
        return VARIANTS[key]
    except KeyError:
        raise ConfigError(
            f"unknown IRB 7600 variant {name!r}; known: {', '.join(VARIANTS)}"
        ) from None


@dataclass(frozen=True, slots=True)
class TrackParams:
    """Linear 7th axis (IRBT 7004 class). Values must come from the installed unit.

    The defaults are typical figures (spec: ~1.7–20 m travel, ~1 m/s); the
    acceleration is an assumption. ``axis_R`` is the carriage's direction of
    travel in R (unit vector; +x by default).
    """

    travel_min_m: float = 0.0
    travel_max_m: float = 12.0
    speed_max_mps: float = 1.0
    accel_max_mps2: float = 1.0
    axis_R: tuple[float, float, float] = (1.0, 0.0, 0.0)
    margin_m: float = 0.010  # kept clear of both ends by the IK

    def __post_init__(self) -> None:
        problems = []
        if not (
            math.isfinite(self.travel_min_m)
            and math.isfinite(self.travel_max_m)
            and self.travel_max_m - self.travel_min_m > 2 * self.margin_m
        ):
            problems.append(
                f"travel {self.travel_min_m!r}..{self.travel_max_m!r} m must be finite and longer "
                f"than twice the margin ({self.margin_m!r} m)"
            )
        for name in ("speed_max_mps", "accel_max_mps2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                problems.append(f"{name} must be finite and > 0, got {v!r}")
        if not (math.isfinite(self.margin_m) and self.margin_m >= 0):
            problems.append(f"margin_m must be >= 0, got {self.margin_m!r}")
        n = math.sqrt(sum(c * c for c in self.axis_R))
        if not (math.isfinite(n) and abs(n - 1.0) < 1e-9):
            problems.append(f"axis_R must be a unit vector, got {self.axis_R!r}")
        if problems:
            raise ConfigError("TrackParams: " + "; ".join(problems))


@dataclass(frozen=True, eq=False)
class RobotConfig:
    """Everything the robot model and IK need: variant, optional track, mounting, tool, margins.

    * ``X_CB`` base plate (track foot) in the cell C, at track = 0.
    * ``X_BR`` pedestal: base plate to robot base R (e.g. a riser of 0.5 m).
    * ``X_FH`` tool: flange F (tool0) to sensor head H.
    * ``joint_margin_rad`` kept clear of every joint limit (per axis, or one
      value for all); ``wrist_min_rad`` the band around A5 = 0 that the IK
      keeps out of (wrist singularity, and no wrist flip mid-motion).
    """

    variant: Irb7600Variant
    track: TrackParams | None = None
    X_CB: FloatArray = field(default_factory=lambda: np.eye(4))
    X_BR: FloatArray = field(default_factory=lambda: np.eye(4))
    X_FH: FloatArray = field(default_factory=lambda: np.eye(4))
    joint_margin_rad: float = math.radians(1.0)
    wrist_min_rad: float = math.radians(2.0)
    a2a3_limits: tuple[A2A3Limit, ...] = ()

    def __post_init__(self) -> None:
        problems = []
        for name in ("X_CB", "X_BR", "X_FH"):
            try:
                X = frozen(getattr(self, name))
            except ValueError as exc:
                problems.append(f"{name}: {exc}")
                continue
            if not is_rigid(X):
                problems.append(f"{name} is not a rigid transform (orthonormal, det +1)")
            object.__setattr__(self, name, X)
        if not (0.0 <= self.joint_margin_rad < math.radians(20)):
            problems.append(f"joint_margin_rad must be in [0, 20°), got {self.joint_margin_rad!r}")
        lo5, hi5 = self.variant.lower_rad[4], self.variant.upper_rad[4]
        if not (0.0 <= self.wrist_min_rad < min(-lo5, hi5) - self.joint_margin_rad):
            problems.append(
                f"wrist_min_rad {self.wrist_min_rad!r} must be >= 0 and leave room below the A5 "
                "limit"
            )
        if problems:
            raise ConfigError("RobotConfig: " + "; ".join(problems))

    @property
    def nq(self) -> int:
        """Number of joint coordinates: 7 with a track (track first), else 6."""
        return 7 if self.track is not None else 6

    @property
    def X_CR(self) -> FloatArray:
        """Robot base R (at track = 0) in the cell."""
        return np.asarray(self.X_CB @ self.X_BR, dtype=np.float64)

    @property
    def lower(self) -> FloatArray:
        """Hard lower limits of the model coordinates ``[track?, A1..A6]`` (m, rad)."""
        arm = np.array(self.variant.lower_rad)
        if self.track is None:
            return arm
        return np.concatenate([[self.track.travel_min_m], arm])

    @property
    def upper(self) -> FloatArray:
        arm = np.array(self.variant.upper_rad)
        if self.track is None:
            return arm
        return np.concatenate([[self.track.travel_max_m], arm])

    @property
    def lower_margin(self) -> FloatArray:
        """Lower limits the IK keeps to (hard limit + margin)."""
        m = self._margins()
        return np.asarray(self.lower + m, dtype=np.float64)

    @property
    def upper_margin(self) -> FloatArray:
        return np.asarray(self.upper - self._margins(), dtype=np.float64)

    def _margins(self) -> FloatArray:
        arm = np.full(6, self.joint_margin_rad)
        if self.track is None:
            return arm
        return np.concatenate([[self.track.margin_m], arm])

    @property
    def speed_max(self) -> FloatArray:
        """Speed limits of ``[track?, A1..A6]`` (m/s, rad/s): the datasheet's."""
        arm = np.array(self.variant.speed_max_rad_s)
        if self.track is None:
            return arm
        return np.concatenate([[self.track.speed_max_mps], arm])

    @property
    def accel_max(self) -> FloatArray:
        arm = np.array(self.variant.accel_max_rad_s2)
        if self.track is None:
            return arm
        return np.concatenate([[self.track.accel_max_mps2], arm])

    def with_tool(self, X_FH: FloatArray) -> RobotConfig:
        return replace(self, X_FH=X_FH)

    @classmethod
    def paper_cell(cls) -> RobotConfig:
        """The cell used for the paper's robot run (§5), as assumed by this project.

        An IRB 7600-150/3.5 (the longest reach; a sensor head is far below
        its payload) on a 12 m track along x of R, base frame on the
        carriage (no pedestal), and a sensor head 0.20 m out from the flange
        whose z axis points against the flange's approach axis: with the
        flange pointing down, the head is level (z up), as a vehicle in
        level flight. The paper does not state the variant, track or tool;
        replace them with the installed cell's.
        """
        return cls(
            variant=VARIANTS["150/3.5"],
            track=TrackParams(travel_min_m=0.0, travel_max_m=12.0),
            X_FH=pose_xyz_rpy(0.0, 0.0, 0.20, math.pi, 0.0, 0.0),
        )
