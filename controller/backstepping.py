"""The corrected backstepping law (paper §4, ``docs/control.md``), pure and on floats.

For each pair (position-like x, rate-like ẋ) with reference x_d::

    e1 = x_d − x                               tracking error
    e2 = ẋ − ẋ_d − α·e1                        virtual-control error
    v  = e1 + ẍ_d − α·(e2 + α·e1) − β·e2       desired second derivative

With V = Σ ½(e1² + e2²): ė1 = −α·e1 − e2, ė2 = e1 − β·e2, so
V̇ = −Σ(α·e1² + β·e2²) < 0 on the design model. Each pair is a PD law with
Kp = 1 + α·β, Kd = α + β, plus the reference feed-forward ẍ_d. The model is
then cancelled::

    U1 = m·(v_z + g) / (cos φ·cos θ)
    ux = m·v_x / U1,  uy = m·v_y / U1                 (horizontal thrust direction)
    φ_d = asin(ux·sin ψ − uy·cos ψ)
    θ_d = asin((ux·cos ψ + uy·sin ψ) / cos φ_d)
    U2 = Ixx·(v_φ − a1·θ̇ψ̇ − a2·θ̇·Ωr)
    U3 = Iyy·(v_θ − a3·φ̇ψ̇ + a4·φ̇·Ωr)
    U4 = Izz·(v_ψ − a5·φ̇θ̇)

Additions for a real vehicle: integral action on x, y, z (wind, mass error),
clamped and frozen while saturated; the tilt limit (the horizontal thrust
direction is scaled, not clipped per axis, so the direction is kept); thrust
and torque saturation; rotor-speed saturation in the mixer.

The paper's printed law has slips (``docs/control.md``, "The paper's slips and what each
does"). :class:`PaperSlip` re-injects each one, so tests prove that the correction matters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import NamedTuple

from controller.mixer import Mixer
from controller.params import VehicleParams
from hilmsg.errors import ConfigError

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]

PAPER_OMEGA_R_RAD_S = 341.5  # the paper's §5 "Ωr", really one rotor's hover speed


class PaperSlip(Enum):
    """The paper's printed slips, each injectable to show what it breaks."""

    U1_COS_INDEX = "U1 divided by cos x3·cos x4 (θ and θ̇) instead of cos x1·cos x3"
    ERROR_SIGN = "tracking error sign flipped against the +z1 cross term"
    PHI_D_SIGN = "desired roll φ_d with its sign flipped"
    GRAVITY_SIGN = "−g for +g in U1 with z up"
    CONSTANT_OMEGA_R = "Ωr taken as the constant 341.5 rad/s"


@dataclass(frozen=True, slots=True)
class AxisGains:
    """Backstepping gains (α, β) of one pair, 1/s. Kp = 1 + αβ, Kd = α + β."""

    alpha: float
    beta: float

    def __post_init__(self) -> None:
        if not (self.alpha > 0.0 and self.beta > 0.0):
            raise ConfigError(f"backstepping gains must be positive, got {self!r}")


@dataclass(frozen=True, slots=True)
class ControllerParams:
    """Gains and limits of the backstepping controller.

    Gains from ``docs/control.md`` ("The backstepping law, corrected"; seen to work with the paper's
    parameters): roll/pitch (8, 8), yaw (3, 3), z (2, 2), x/y (1, 1.5); the
    inner loop is ≥ 3–5× faster than the outer one.
    """

    roll: AxisGains = field(default_factory=lambda: AxisGains(8.0, 8.0))
    pitch: AxisGains = field(default_factory=lambda: AxisGains(8.0, 8.0))
    yaw: AxisGains = field(default_factory=lambda: AxisGains(3.0, 3.0))
    z: AxisGains = field(default_factory=lambda: AxisGains(2.0, 2.0))
    x: AxisGains = field(default_factory=lambda: AxisGains(1.0, 1.5))
    y: AxisGains = field(default_factory=lambda: AxisGains(1.0, 1.5))
    # Integral action on position, 1/s³ (acceleration per m·s of error).
    ki_xy: float = 0.3
    ki_z: float = 1.0
    integral_limit_mps2: float = 2.0  # |ki·∫e| clamp, m/s²
    tilt_max_rad: float = math.radians(25.0)
    # Vertical acceleration demand kept within [−0.7 g, +1.0 g] (no free fall, no flip).
    accel_z_min_mps2: float = -0.7 * 9.80665
    accel_z_max_mps2: float = 9.80665
    # Torque limits, N·m (rotor-speed saturation in the mixer is the hard one).
    torque_max_nm: Vec3 = (60.0, 60.0, 6.0)
    slips: frozenset[PaperSlip] = frozenset()

    def __post_init__(self) -> None:
        if not 0.0 < self.tilt_max_rad < math.radians(60.0):
            raise ConfigError(f"tilt_max_rad = {self.tilt_max_rad}: must be in (0, 60°)")
        if self.ki_xy < 0 or self.ki_z < 0 or self.integral_limit_mps2 < 0:
            raise ConfigError("integral gains and limit must be ≥ 0")
        if not self.accel_z_min_mps2 < 0.0 < self.accel_z_max_mps2:
            raise ConfigError("need accel_z_min < 0 < accel_z_max")


class Reference(NamedTuple):
    """Desired trajectory at one instant, in W: position, velocity, acceleration, yaw.

    Hot-path values are NamedTuples (immutable, ~5× cheaper to build than a
    frozen dataclass): one of each is made every control cycle.
    """

    p: Vec3
    v: Vec3 = (0.0, 0.0, 0.0)
    a: Vec3 = (0.0, 0.0, 0.0)
    psi: float = 0.0
    dpsi: float = 0.0
    ddpsi: float = 0.0


class Measured(NamedTuple):
    """What the controller needs of the vehicle state (estimated or true), SI, frame W.

    ``euler_rates`` are (φ̇, θ̇, ψ̇), not body rates; ``omega_r`` the rotors'
    gyroscopic residual −Ω1 + Ω2 − Ω3 + Ω4.
    """

    p: Vec3
    v: Vec3
    euler: Vec3
    euler_rates: Vec3
    omega_r: float = 0.0


class ControllerState(NamedTuple):
    """Integrators of the position loop (m·s). The controller itself holds no state."""

    integral: Vec3 = (0.0, 0.0, 0.0)


class ControlOutput(NamedTuple):
    u: Vec4  # U1 (N), U2..U4 (N·m) as applied after saturation
    rotor_cmd: Vec4  # commanded rotor speeds (rad/s)
    phi_d: float
    theta_d: float
    accel_cmd: Vec3  # v_x, v_y, v_z: desired acceleration of the position loop
    lyapunov: float  # V = Σ ½(e1² + e2²) over the six pairs
    errors: tuple[float, ...]  # e1, e2 of (φ, θ, ψ, z, x, y): 12 values
    tilt_limited: bool
    thrust_limited: bool
    rotor_saturated: bool


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


class Backstepping:
    """The control law bound to a vehicle's parameters and mixer.

    ``step`` is a pure function of its arguments: the integrator state goes in
    and comes out (Drake style: state lives outside). Gains and constants are
    unpacked to plain floats once, here: the law runs every 4 ms.
    """

    __slots__ = (
        "_ctrl",
        "_gains",
        "_k",
        "_mixer",
        "_slip_cos",
        "_slip_flip",
        "_slip_g",
        "_slip_omega",
        "_slip_phi",
        "_veh",
    )

    def __init__(self, vehicle: VehicleParams, ctrl: ControllerParams | None = None) -> None:
        self._veh = vehicle
        c = self._ctrl = ctrl or ControllerParams()
        self._mixer = Mixer.from_params(vehicle)
        self._gains = tuple((g.alpha, g.beta) for g in (c.roll, c.pitch, c.yaw, c.z, c.x, c.y))
        self._slip_flip = PaperSlip.ERROR_SIGN in c.slips
        self._slip_cos = PaperSlip.U1_COS_INDEX in c.slips
        self._slip_g = PaperSlip.GRAVITY_SIGN in c.slips
        self._slip_phi = PaperSlip.PHI_D_SIGN in c.slips
        self._slip_omega = PaperSlip.CONSTANT_OMEGA_R in c.slips
        v = vehicle
        self._k = (
            v.mass_kg,
            -v.gravity_mps2 if self._slip_g else v.gravity_mps2,
            v.ixx_kgm2,
            v.iyy_kgm2,
            v.izz_kgm2,
            v.a1,
            v.a2,
            v.a3,
            v.a4,
            v.a5,
            v.max_thrust_n,
            0.05 * v.weight_n,  # minimum thrust: rotors never stop in flight
            math.cos(c.tilt_max_rad + math.radians(10.0)),  # floor of cos φ·cos θ
            math.sin(c.tilt_max_rad),
            c.ki_xy,
            c.ki_z,
            c.integral_limit_mps2,
            c.accel_z_min_mps2,
            c.accel_z_max_mps2,
            *c.torque_max_nm,
        )

    @property
    def params(self) -> ControllerParams:
        return self._ctrl

    @property
    def mixer(self) -> Mixer:
        return self._mixer

    def step(
        self,
        meas: Measured,
        ref: Reference,
        state: ControllerState,
        dt: float,
        integrate: bool = True,
    ) -> tuple[ControllerState, ControlOutput]:
        """One control cycle: (new integrator state, output). ``dt`` is the cycle period (s)."""
        (
            m,
            g,
            ixx,
            iyy,
            izz,
            a1,
            a2,
            a3,
            a4,
            a5,
            u1_max,
            u1_min,
            cos_floor,
            s_max,
            ki_xy,
            ki_z,
            lim,
            az_min,
            az_max,
            tx,
            ty,
            tz,
        ) = self._k
        (
            (al_f, be_f),
            (al_t, be_t),
            (al_s, be_s),
            (al_z, be_z),
            (al_x, be_x),
            (al_y, be_y),
        ) = self._gains
        sgn = -1.0 if self._slip_flip else 1.0
        px, py, pz = meas.p
        vx, vy, vz = meas.v
        phi, theta, psi = meas.euler
        dphi, dtheta, dpsi = meas.euler_rates
        omega_r = PAPER_OMEGA_R_RAD_S if self._slip_omega else meas.omega_r
        (rpx, rpy, rpz), (rvx, rvy, rvz), (rax, ray, raz) = ref.p, ref.v, ref.a

        # Position loop: e1 = x_d − x, e2 = ẋ − ẋ_d − α·e1, v = e1 + ẍ_d − α(e2 + α·e1) − β·e2.
        ex1 = sgn * (rpx - px)
        ex2 = vx - rvx - al_x * ex1
        ax = ex1 + rax - al_x * (ex2 + al_x * ex1) - be_x * ex2
        ey1 = sgn * (rpy - py)
        ey2 = vy - rvy - al_y * ey1
        ay = ey1 + ray - al_y * (ey2 + al_y * ey1) - be_y * ey2
        ez1 = sgn * (rpz - pz)
        ez2 = vz - rvz - al_z * ez1
        az = ez1 + raz - al_z * (ez2 + al_z * ez1) - be_z * ez2
        ix, iy, iz = state.integral
        ax += _clip(ki_xy * ix, -lim, lim)
        ay += _clip(ki_xy * iy, -lim, lim)
        az += _clip(ki_z * iz, -lim, lim)

        # Thrust: U1 = m·(v_z + g)/(cos φ·cos θ) (the paper: cos x1·cos x3, +g with z up).
        az_c = az_min if az < az_min else (az_max if az > az_max else az)
        if self._slip_cos:
            tilt_cos = math.cos(theta) * math.cos(dtheta)
        else:
            tilt_cos = math.cos(phi) * math.cos(theta)
        tilt_cos = max(tilt_cos, cos_floor)
        u1 = m * (az_c + g) / tilt_cos
        thrust_limited = az_c != az or not (u1_min <= u1 <= u1_max)
        u1 = u1_min if u1 < u1_min else (u1_max if u1 > u1_max else u1)

        # Desired attitude from the horizontal thrust direction, tilt-limited by scaling.
        ux = m * ax / u1
        uy = m * ay / u1
        norm = math.sqrt(ux * ux + uy * uy)
        tilt_limited = norm > s_max
        if tilt_limited:
            ux *= s_max / norm
            uy *= s_max / norm
        sp, cp = math.sin(psi), math.cos(psi)
        phi_d = math.asin(_clip(ux * sp - uy * cp, -1.0, 1.0))
        if self._slip_phi:
            phi_d = -phi_d
        theta_d = math.asin(_clip((ux * cp + uy * sp) / math.cos(phi_d), -1.0, 1.0))

        # Attitude loop (φ_d, θ_d vary slowly: their derivatives are taken as zero).
        ef1 = sgn * (phi_d - phi)
        ef2 = dphi - al_f * ef1
        vphi = ef1 - al_f * (ef2 + al_f * ef1) - be_f * ef2
        et1 = sgn * (theta_d - theta)
        et2 = dtheta - al_t * et1
        vtheta = et1 - al_t * (et2 + al_t * et1) - be_t * et2
        es1 = sgn * _wrap(ref.psi - psi)  # shortest way round
        es2 = dpsi - ref.dpsi - al_s * es1
        vpsi = es1 + ref.ddpsi - al_s * (es2 + al_s * es1) - be_s * es2
        u2 = ixx * (vphi - a1 * dtheta * dpsi - a2 * dtheta * omega_r)
        u3 = iyy * (vtheta - a3 * dphi * dpsi + a4 * dphi * omega_r)
        u4 = izz * (vpsi - a5 * dphi * dtheta)
        u2 = -tx if u2 < -tx else (tx if u2 > tx else u2)
        u3 = -ty if u3 < -ty else (ty if u3 > ty else u3)
        u4 = -tz if u4 < -tz else (tz if u4 > tz else u4)

        u = (u1, u2, u3, u4)
        rotor_cmd, rotor_saturated = self._mixer.rotor_speeds(u)

        # Integrate position errors unless an actuator limit holds (anti-windup).
        if integrate and not (thrust_limited or tilt_limited or rotor_saturated):
            state = ControllerState((ix + ex1 * dt, iy + ey1 * dt, iz + ez1 * dt))

        errors = (ef1, ef2, et1, et2, es1, es2, ez1, ez2, ex1, ex2, ey1, ey2)
        lyap = 0.5 * math.fsum([e * e for e in errors])
        return state, ControlOutput(
            u,
            rotor_cmd,
            phi_d,
            theta_d,
            (ax, ay, az),
            lyap,
            errors,
            tilt_limited,
            thrust_limited,
            rotor_saturated,
        )
