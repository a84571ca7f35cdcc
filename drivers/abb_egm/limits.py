"""The driver's own limits (IRB 7600 + track), SI, and the checks made on every target.

Defaults come from the IRB 7600-500/2.55 datasheet values in
``docs/kinematics.md`` (section 2, Parameters); the cell configuration overrides them. The track's
travel, speed and acceleration belong to the installed IRBT 7004 and must be
set from its data: the defaults here are placeholders of the right size.

Each check raises :class:`~hilmsg.errors.LimitViolation` (a
:class:`~hilmsg.errors.SafetyError`) with the axis, the value and the limit; a
target that fails is never sent.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from hilmsg.errors import ConfigError, LimitViolation, SafetyError
from hilmsg.frames import Joints6, Vec3

AXES = 7  # A1..A6 + the track
AXIS_NAMES = ("A1", "A2", "A3", "A4", "A5", "A6", "track")


def _rad(*deg: float) -> Joints6:
    r = tuple(math.radians(d) for d in deg)
    return (r[0], r[1], r[2], r[3], r[4], r[5])


# IRB 7600 (all variants), docs/kinematics.md: A1 ±180°, A2 −60/+85°, A3 −180/+60°, A4 ±300°,
# A5 ±100°, A6 ±360°.
IRB7600_LOWER_RAD = _rad(-180.0, -60.0, -180.0, -300.0, -100.0, -360.0)
IRB7600_UPPER_RAD = _rad(180.0, 85.0, 60.0, 300.0, 100.0, 360.0)
# IRB 7600-500/2.55 maximum axis speeds, docs/kinematics.md: 75, 50, 55, 100, 100, 160 °/s.
IRB7600_500_SPEED_RAD_S = _rad(75.0, 50.0, 55.0, 100.0, 100.0, 160.0)
# The datasheet gives no accelerations. Assumption until the installed robot's data is
# entered: each axis may reach its maximum speed in 0.25 s (4 × speed per second).
IRB7600_ACCEL_RAD_S2 = _rad(300.0, 200.0, 220.0, 400.0, 400.0, 640.0)


@dataclass(frozen=True)
class JointLimits:
    """Joint-mode limits of the driver: A1..A6 (rad) and the track (m)."""

    lower_rad: Joints6 = IRB7600_LOWER_RAD
    upper_rad: Joints6 = IRB7600_UPPER_RAD
    speed_rad_s: Joints6 = IRB7600_500_SPEED_RAD_S
    accel_rad_s2: Joints6 = IRB7600_ACCEL_RAD_S2
    # Targets must stay this far inside the joint range (2°).
    margin_rad: float = math.radians(2.0)
    # IRBT 7004 track: placeholders; set travel, speed and acceleration from the installed unit.
    track_min_m: float = 0.0
    track_max_m: float = 3.0
    track_speed_mps: float = 1.0
    track_accel_mps2: float = 2.0
    track_margin_m: float = 0.01
    # A target stream may exceed the speed / acceleration limits by this fraction before
    # it is refused (loop timing noise in the stamps).
    speed_tolerance: float = 0.05
    accel_tolerance: float = 0.5

    @classmethod
    def of_variant(cls, name: str, accel_ramp_s: float = 0.25, **fields: float) -> JointLimits:
        """An IRB 7600 variant's A1..A6 ranges and speeds, from the one table the loop plans
        with (``controller/robot/params.py``); each acceleration limit is the speed over
        ``accel_ramp_s`` (the cell file's ``robot.accel_ramp_s``). ``fields``: the others
        (the track's)."""
        from controller.robot.params import variant

        if not accel_ramp_s > 0.0:
            raise ConfigError(f"accel_ramp_s {accel_ramp_s}: must be > 0")
        v = variant(name)
        q = v.speed_max_rad_s
        return cls(
            lower_rad=v.lower_rad,  # type: ignore[arg-type]
            upper_rad=v.upper_rad,  # type: ignore[arg-type]
            speed_rad_s=q,  # type: ignore[arg-type]
            accel_rad_s2=tuple(x / accel_ramp_s for x in q),  # type: ignore[arg-type]
            **fields,
        )

    def __post_init__(self) -> None:
        for name in ("lower_rad", "upper_rad", "speed_rad_s", "accel_rad_s2"):
            values = getattr(self, name)
            if len(values) != 6 or not all(math.isfinite(v) for v in values):
                raise ConfigError(f"JointLimits.{name}: six finite values expected")
        for i in range(6):
            span = self.upper_rad[i] - self.lower_rad[i]
            if span <= 2 * self.margin_rad:
                raise ConfigError(
                    f"JointLimits: A{i + 1} range {span:.4g} rad is not wider than twice the "
                    f"margin {self.margin_rad:.4g} rad"
                )
            if self.speed_rad_s[i] <= 0 or self.accel_rad_s2[i] <= 0:
                raise ConfigError(f"JointLimits: A{i + 1} speed and acceleration must be > 0")
        if self.margin_rad < 0 or self.track_margin_m < 0:
            raise ConfigError("JointLimits: margins must be >= 0")
        if self.track_max_m - self.track_min_m <= 2 * self.track_margin_m:
            raise ConfigError(
                f"JointLimits: track travel {self.track_min_m}..{self.track_max_m} m is not "
                f"wider than twice the margin {self.track_margin_m} m"
            )
        if self.track_speed_mps <= 0 or self.track_accel_mps2 <= 0:
            raise ConfigError("JointLimits: track speed and acceleration must be > 0")
        if self.speed_tolerance < 0 or self.accel_tolerance < 0:
            raise ConfigError("JointLimits: tolerances must be >= 0")

    # Seven-axis views (A1..A6, track) used by the streamer.
    @property
    def lower(self) -> tuple[float, ...]:
        """Lowest allowed target per axis (range minus margin)."""
        joints = (v + self.margin_rad for v in self.lower_rad)
        return (*joints, self.track_min_m + self.track_margin_m)

    @property
    def upper(self) -> tuple[float, ...]:
        joints = (v - self.margin_rad for v in self.upper_rad)
        return (*joints, self.track_max_m - self.track_margin_m)

    @property
    def hard_lower(self) -> tuple[float, ...]:
        return (*self.lower_rad, self.track_min_m)

    @property
    def hard_upper(self) -> tuple[float, ...]:
        return (*self.upper_rad, self.track_max_m)

    @property
    def speed(self) -> tuple[float, ...]:
        return (*self.speed_rad_s, self.track_speed_mps)

    @property
    def accel(self) -> tuple[float, ...]:
        return (*self.accel_rad_s2, self.track_accel_mps2)


def _unit(i: int) -> str:
    return "m" if i == 6 else "rad"


def check_finite(values: Sequence[float], what: str) -> None:
    for v in values:
        if not math.isfinite(v):
            raise SafetyError(f"{what}: non-finite value {v!r}")


def check_joint_position(
    q: Sequence[float], lower: Sequence[float], upper: Sequence[float], what: str = "target"
) -> None:
    """Every axis within ``[lower, upper]`` (the range less its margin)."""
    if len(q) != AXES:
        raise SafetyError(f"{what}: {len(q)} axes, expected {AXES} (A1..A6 + track)")
    check_finite(q, what)
    for i, v in enumerate(q):
        if v < lower[i]:
            raise LimitViolation(f"{what} {AXIS_NAMES[i]}", v, lower[i], _unit(i))
        if v > upper[i]:
            raise LimitViolation(f"{what} {AXIS_NAMES[i]}", v, upper[i], _unit(i))


def check_joint_rate(
    rate: Sequence[float], limit: Sequence[float], what: str, unit_suffix: str
) -> None:
    """Every ``|rate[i]| <= limit[i]`` (speeds or accelerations, per axis)."""
    check_finite(rate, what)
    for i, v in enumerate(rate):
        if abs(v) > limit[i]:
            raise LimitViolation(
                f"{what} {AXIS_NAMES[i]}", abs(v), limit[i], _unit(i) + unit_suffix
            )


# --- pose mode --------------------------------------------------------------------------------


@dataclass(frozen=True)
class PoseLimits:
    """Pose-mode limits: a box for the tool position in the robot base frame R, speeds.

    The box defaults to the IRB 7600-500/2.55's reach (2.55 m) around the base;
    the cell configuration narrows it to the real workspace.
    """

    p_min_m: Vec3 = (-2.55, -2.55, -0.5)
    p_max_m: Vec3 = (2.55, 2.55, 3.3)
    margin_m: float = 0.0
    speed_mps: float = 1.0
    angular_speed_rad_s: float = 1.0
    accel_mps2: float = 4.0
    speed_tolerance: float = 0.05
    accel_tolerance: float = 0.5
    # Quaternions farther than this from unit norm are refused (others are normalised).
    quat_norm_tolerance: float = 0.01

    def __post_init__(self) -> None:
        for i in range(3):
            if self.p_max_m[i] - self.p_min_m[i] <= 2 * self.margin_m:
                raise ConfigError(f"PoseLimits: box axis {'xyz'[i]} empty after the margin")
        if min(self.speed_mps, self.angular_speed_rad_s, self.accel_mps2) <= 0:
            raise ConfigError("PoseLimits: speeds and acceleration must be > 0")
