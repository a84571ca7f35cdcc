"""Physical parameters of the hybrid vehicle (paper §5), its rotors, motors and wing.

Every value carries its unit and source. Where the paper is silent (motor
electrical constants, rotor speed limit, aerodynamic coefficients) the value is
an engineering assumption stated as such, chosen to be consistent with the
paper's figures (hover speed, 20–60 ms motor response per ``docs/control.md``, "Vehicle model").

Rotor layout in the body frame B (FLU: x forward, y left, z up), consistent with
the paper's mixer (§3.2) and the attitude equations of ``docs/control.md`` ("The design model"),
where a positive pitch torque U3 raises θ and tilts the thrust toward +x::

        R4 (+bb, +cc)      R3 (+bb, -cc)        front (+x)
                  \\          /
                   \\   CG   /
                   /        \\
        R1 (-aa, +cc)      R2 (-aa, -cc)        rear

U1 = cf·ΣΩi², U2 = cf·cc·(Ω1² − Ω2² − Ω3² + Ω4²) (roll, about +x),
U3 = cf·(aa·(Ω1² + Ω2²) − bb·(Ω3² + Ω4²)) (pitch, about +y),
U4 = cq·(Ω1² − Ω2² + Ω3² − Ω4²) (yaw, about +z). Diagonal pairs (1, 3) and
(2, 4) spin in opposite senses; the gyroscopic residual is Ωr = −Ω1 + Ω2 − Ω3 + Ω4.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hilmsg.errors import ConfigError

GRAVITY_MPS2 = 9.80665
AIR_DENSITY_KG_M3 = 1.225  # ISA sea level


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ConfigError(f"{name} = {value!r}: must be a positive finite number")


@dataclass(frozen=True, slots=True)
class MotorParams:
    """Brushless DC motor + propeller, reduced to ω̇ = −a0 − a1·ω − a2·ω² + b·u (paper §3.3).

    The paper gives the structure, not the constants. These are assumptions
    for a ~36 kg multirotor on a 12S (48 V) pack: with J = Ir = 0.007 kg·m² the
    propeller drag alone gives a ~0.9 s time constant at hover; kt·ke/R gives
    the realistic ~40 ms open-loop response (docs/control.md, "The design model", Motor).
    """

    kt_nm_per_a: float = 0.0915  # torque constant = back-EMF constant ke (SI), assumption
    resistance_ohm: float = 0.05  # winding resistance, assumption
    friction_nm: float = 0.01  # dry friction torque τf, assumption
    voltage_max_v: float = 48.0  # 12S pack, assumption
    # Closed-loop rotor speed tracking of the inversion (first order), s.
    tracking_time_constant_s: float = 0.02

    def __post_init__(self) -> None:
        for name in ("kt_nm_per_a", "resistance_ohm", "voltage_max_v", "tracking_time_constant_s"):
            _positive(name, getattr(self, name))
        if not (math.isfinite(self.friction_nm) and self.friction_nm >= 0.0):
            raise ConfigError(f"friction_nm = {self.friction_nm!r}: must be ≥ 0")


@dataclass(frozen=True, slots=True)
class WingParams:
    """The hybrid's fixed wing (paper §5: S, c, b) with Aerosonde-class coefficients.

    Coefficients: R. W. Beard and T. W. McLain, *Small Unmanned Aircraft:
    Theory and Practice*, Princeton University Press, 2012, §4.2 and appendix E
    (Aerosonde UAV), with the lift slope from lifting-line theory for this
    wing's aspect ratio, CLα = 2π·AR / (2 + AR) (Anderson, *Fundamentals of
    Aerodynamics*, §5.3). Post-stall: Beard & McLain's sigmoid blend to a flat
    plate. Rate damping uses the normalised rates p·b/(2V), q·c/(2V), r·b/(2V).
    """

    enabled: bool = True
    area_m2: float = 0.94  # S, paper §5
    chord_m: float = 0.33  # c, paper §5
    span_m: float = 3.0  # b, paper §5
    cl0: float = 0.28
    cd0: float = 0.03
    oswald: float = 0.9  # Oswald efficiency e
    cm0: float = -0.02338
    cm_alpha: float = -0.38
    cm_q: float = -3.6
    cy_beta: float = -0.98
    cl_beta: float = -0.12  # rolling moment
    cl_p: float = -0.26
    cl_r: float = 0.14
    cn_beta: float = 0.25
    cn_p: float = 0.022
    cn_r: float = -0.35
    stall_alpha_rad: float = 0.4712  # α0 of the sigmoid blend (27°)
    stall_sharpness: float = 50.0  # M of the blend
    # Fuselage, rotors and landing gear as a bluff body, per body axis (m²).
    body_drag_area_m2: tuple[float, float, float] = (0.25, 0.35, 1.2)
    min_airspeed_mps: float = 0.5  # below this the wing model is faded out

    @property
    def aspect_ratio(self) -> float:
        return self.span_m**2 / self.area_m2

    @property
    def cl_alpha(self) -> float:
        ar = self.aspect_ratio
        return 2.0 * math.pi * ar / (2.0 + ar)

    def __post_init__(self) -> None:
        for name in ("area_m2", "chord_m", "span_m", "oswald", "stall_sharpness"):
            _positive(name, getattr(self, name))


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """Mass, inertia, rotor and geometry of the TWQH hybrid (paper §5)."""

    mass_kg: float = 36.0
    ixx_kgm2: float = 3.36
    iyy_kgm2: float = 9.88
    izz_kgm2: float = 12.35
    rotor_inertia_kgm2: float = 0.007  # Ir
    cf_n_per_rad2: float = 0.00076  # thrust coefficient, N/(rad/s)²
    cq_nm_per_rad2: float = 0.0000112  # drag-torque coefficient, N·m/(rad/s)²
    aa_m: float = 0.57  # rear rotor pair (1, 2) longitudinal offset
    bb_m: float = 0.67  # front rotor pair (3, 4) longitudinal offset
    cc_m: float = 1.1  # lateral offset of every rotor (the paper's l)
    # Rotor speed limits, rad/s. The paper gives none: 500 rad/s is a thrust-to-
    # weight ratio of 2.1, and the steady speed of the motor model at 48 V (~506).
    rotor_speed_min_rad_s: float = 0.0
    rotor_speed_max_rad_s: float = 500.0
    motor: MotorParams = field(default_factory=MotorParams)
    wing: WingParams = field(default_factory=WingParams)
    gravity_mps2: float = GRAVITY_MPS2
    air_density_kg_m3: float = AIR_DENSITY_KG_M3

    def __post_init__(self) -> None:
        for name in (
            "mass_kg",
            "ixx_kgm2",
            "iyy_kgm2",
            "izz_kgm2",
            "rotor_inertia_kgm2",
            "cf_n_per_rad2",
            "cq_nm_per_rad2",
            "aa_m",
            "bb_m",
            "cc_m",
            "rotor_speed_max_rad_s",
            "gravity_mps2",
        ):
            _positive(name, getattr(self, name))
        if not 0.0 <= self.rotor_speed_min_rad_s < self.rotor_speed_max_rad_s:
            raise ConfigError("rotor speed limits: need 0 ≤ min < max")
        if 4.0 * self.cf_n_per_rad2 * self.rotor_speed_max_rad_s**2 <= self.weight_n:
            raise ConfigError(
                f"rotor_speed_max_rad_s = {self.rotor_speed_max_rad_s}: "
                "the rotors cannot lift the vehicle"
            )

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_mps2

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """sqrt(m·g / (4·cf)) ≈ 340.8 rad/s: the mean rotor speed in hover."""
        return math.sqrt(self.weight_n / (4.0 * self.cf_n_per_rad2))

    @property
    def max_thrust_n(self) -> float:
        return 4.0 * self.cf_n_per_rad2 * self.rotor_speed_max_rad_s**2

    # Coefficients of the attitude equations, docs/control.md ("The design model").
    @property
    def a1(self) -> float:
        return (self.iyy_kgm2 - self.izz_kgm2) / self.ixx_kgm2

    @property
    def a2(self) -> float:
        return self.rotor_inertia_kgm2 / self.ixx_kgm2

    @property
    def a3(self) -> float:
        return (self.izz_kgm2 - self.ixx_kgm2) / self.iyy_kgm2

    @property
    def a4(self) -> float:
        return self.rotor_inertia_kgm2 / self.iyy_kgm2

    @property
    def a5(self) -> float:
        return (self.ixx_kgm2 - self.iyy_kgm2) / self.izz_kgm2

    # DC motor model coefficients (paper §3.3): ω̇ = −a0 − a1m·ω − a2m·ω² + b·u.
    @property
    def motor_a0(self) -> float:
        return self.motor.friction_nm / self.rotor_inertia_kgm2

    @property
    def motor_a1(self) -> float:
        m = self.motor
        return m.kt_nm_per_a * m.kt_nm_per_a / (m.resistance_ohm * self.rotor_inertia_kgm2)

    @property
    def motor_a2(self) -> float:
        return self.cq_nm_per_rad2 / self.rotor_inertia_kgm2

    @property
    def motor_b(self) -> float:
        m = self.motor
        return m.kt_nm_per_a / (m.resistance_ohm * self.rotor_inertia_kgm2)


PAPER_VEHICLE = VehicleParams()
"""The paper's vehicle, §5."""
