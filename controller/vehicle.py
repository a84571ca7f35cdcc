"""The full nonlinear vehicle model (paper §3, ``docs/control.md``) and its RK4 step.

State ``x`` (float64 array of 16; indices in :class:`Idx`)::

    0..2   p_WB      position of the centre of mass in W (m), z up
    3..5   v_WB      velocity in W (m/s)
    6..8   φ, θ, ψ   ZYX Euler angles of B in W (rad)
    9..11  ω_B       body rates p, q, r in B (rad/s)
    12..15 Ω1..Ω4    rotor speeds (rad/s)

Dynamics (rigid body, paper §3.2, body-rate form; reduces to the attitude
equations of ``docs/control.md``, "The design model", near hover)::

    ṗ = v
    v̇ = R_WB·(0, 0, U1)/m + R_WB·F_aero/m − g·e_z
    (φ̇, θ̇, ψ̇) = E(φ, θ)·ω_B
    I·ω̇ = (U2, U3, U4) + M_aero − ω × I·ω + Ir·Ωr·(q, −p, 0)
    Ω̇i = −a0 − a1·Ωi − a2·Ωi² + b·ui          (DC motor, paper §3.3)

U = M·Ω² (the mixer) comes from the *actual* rotor speeds, and the gyroscopic
residual Ωr = −Ω1 + Ω2 − Ω3 + Ω4 from the signed rotor speeds (not the paper's
constant 341.5 rad/s, which is one rotor's hover speed). Wind enters through
the air-relative velocity of the aerodynamic model.

The input of a physics step is the commanded rotor speed: each rotor's speed
controller (ESC) inverts the motor model at every physics sub-step
(:func:`motor_voltage`), so the rotors follow with the configured time constant
until the voltage saturates. Without motor dynamics the rotors take the
commanded speeds at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller._jit import jit
from controller.aero import aero_body, pack_wing
from controller.mixer import Mixer, forward_matrix
from controller.params import VehicleParams

STATE_SIZE = 16

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


class Idx:
    """Indices into the state array."""

    PX, PY, PZ = 0, 1, 2
    VX, VY, VZ = 3, 4, 5
    PHI, THETA, PSI = 6, 7, 8
    P, Q, R = 9, 10, 11
    W1, W2, W3, W4 = 12, 13, 14, 15
    POS = slice(0, 3)
    VEL = slice(3, 6)
    EULER = slice(6, 9)
    RATES = slice(9, 12)
    ROTORS = slice(12, 16)


# Indices into the packed vehicle array.
P_MASS, P_IXX, P_IYY, P_IZZ, P_IR, P_G = 0, 1, 2, 3, 4, 5
P_M = 6  # 16 mixer entries, row major
P_A0, P_A1, P_A2, P_B, P_VMAX, P_TAU = 22, 23, 24, 25, 26, 27
P_WMIN, P_WMAX = 28, 29
PARAM_SIZE = 30


def pack_params(p: VehicleParams) -> np.ndarray:
    a = np.zeros(PARAM_SIZE)
    a[P_MASS], a[P_IXX], a[P_IYY], a[P_IZZ] = p.mass_kg, p.ixx_kgm2, p.iyy_kgm2, p.izz_kgm2
    a[P_IR], a[P_G] = p.rotor_inertia_kgm2, p.gravity_mps2
    a[P_M : P_M + 16] = forward_matrix(p).ravel()
    a[P_A0], a[P_A1], a[P_A2], a[P_B] = p.motor_a0, p.motor_a1, p.motor_a2, p.motor_b
    a[P_VMAX], a[P_TAU] = p.motor.voltage_max_v, p.motor.tracking_time_constant_s
    a[P_WMIN], a[P_WMAX] = p.rotor_speed_min_rad_s, p.rotor_speed_max_rad_s
    return a


@jit
def motor_voltage(pa: np.ndarray, w: float, w_cmd: float) -> float:
    """Inversion of the motor model: the voltage giving Ω̇ = (Ωcmd − Ω)/τ, saturated.

    From Ω̇ = −a0 − a1·Ω − a2·Ω² + b·u: u = (a0 + a1·Ω + a2·Ω² + (Ωcmd − Ω)/τ) / b.
    """
    u = (pa[P_A0] + pa[P_A1] * w + pa[P_A2] * w * w + (w_cmd - w) / pa[P_TAU]) / pa[P_B]
    vmax = pa[P_VMAX]
    return 0.0 if u < 0.0 else (vmax if u > vmax else u)


@jit
def rotor_accel(pa: np.ndarray, w: float, u: float) -> float:
    """Ω̇ of one rotor at voltage u; dry friction only opposes rotation (Ω stays ≥ 0)."""
    drive = pa[P_B] * u - pa[P_A1] * w - pa[P_A2] * w * abs(w)
    net = float(drive - pa[P_A0])
    if w > 0.0:
        return net
    return max(0.0, net)


@jit
def derivative_into(
    x: np.ndarray,
    volts: np.ndarray,
    wind: np.ndarray,
    pa: np.ndarray,
    wa: np.ndarray,
    motor_dynamics: bool,
    out: np.ndarray,
) -> None:
    """ẋ of the full model into ``out``, for motor voltages and wind (m/s in W)."""
    vx, vy, vz = x[3], x[4], x[5]
    phi, theta, psi = x[6], x[7], x[8]
    wp, wq, wr = x[9], x[10], x[11]
    w1, w2, w3, w4 = x[12], x[13], x[14], x[15]
    s1, s2, s3, s4 = w1 * w1, w2 * w2, w3 * w3, w4 * w4
    u1 = pa[6] * s1 + pa[7] * s2 + pa[8] * s3 + pa[9] * s4
    u2 = pa[10] * s1 + pa[11] * s2 + pa[12] * s3 + pa[13] * s4
    u3 = pa[14] * s1 + pa[15] * s2 + pa[16] * s3 + pa[17] * s4
    u4 = pa[18] * s1 + pa[19] * s2 + pa[20] * s3 + pa[21] * s4
    omega_r = -w1 + w2 - w3 + w4

    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    r00, r01, r02 = ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp
    r10, r11, r12 = ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp
    r20, r21, r22 = -st, sf * ct, cf * ct

    # Air-relative velocity in B: R_WBᵀ·(v − wind).
    ax, ay, az = vx - wind[0], vy - wind[1], vz - wind[2]
    vbx = r00 * ax + r10 * ay + r20 * az
    vby = r01 * ax + r11 * ay + r21 * az
    vbz = r02 * ax + r12 * ay + r22 * az
    fax, fay, faz, max_, may, maz = aero_body(wa, vbx, vby, vbz, wp, wq, wr)
    fbz = u1 + faz
    inv_m = 1.0 / pa[P_MASS]
    out[0], out[1], out[2] = vx, vy, vz
    out[3] = (r00 * fax + r01 * fay + r02 * fbz) * inv_m
    out[4] = (r10 * fax + r11 * fay + r12 * fbz) * inv_m
    out[5] = (r20 * fax + r21 * fay + r22 * fbz) * inv_m - pa[P_G]

    tt = st / ct
    out[6] = wp + sf * tt * wq + cf * tt * wr
    out[7] = cf * wq - sf * wr
    out[8] = (sf * wq + cf * wr) / ct

    ixx, iyy, izz, ir = pa[P_IXX], pa[P_IYY], pa[P_IZZ], pa[P_IR]
    out[9] = ((iyy - izz) * wq * wr + ir * wq * omega_r + u2 + max_) / ixx
    out[10] = ((izz - ixx) * wp * wr - ir * wp * omega_r + u3 + may) / iyy
    out[11] = ((ixx - iyy) * wp * wq + u4 + maz) / izz

    if motor_dynamics:
        out[12] = rotor_accel(pa, w1, volts[0])
        out[13] = rotor_accel(pa, w2, volts[1])
        out[14] = rotor_accel(pa, w3, volts[2])
        out[15] = rotor_accel(pa, w4, volts[3])
    else:
        out[12] = out[13] = out[14] = out[15] = 0.0


@jit
def rk4_into(
    x: np.ndarray,
    volts: np.ndarray,
    wind: np.ndarray,
    pa: np.ndarray,
    wa: np.ndarray,
    motor_dynamics: bool,
    h: float,
    out: np.ndarray,
) -> None:
    """One classical RK4 step of the vehicle with inputs held over the step (ZOH)."""
    scratch = np.empty((5, x.shape[0]))
    _rk4(x, volts, wind, pa, wa, motor_dynamics, h, out, scratch)


@jit
def _rk4(
    x: np.ndarray,
    volts: np.ndarray,
    wind: np.ndarray,
    pa: np.ndarray,
    wa: np.ndarray,
    motor_dynamics: bool,
    h: float,
    out: np.ndarray,
    scratch: np.ndarray,
) -> None:
    n = x.shape[0]
    k1, k2, k3, k4, tmp = scratch[0], scratch[1], scratch[2], scratch[3], scratch[4]
    derivative_into(x, volts, wind, pa, wa, motor_dynamics, k1)
    for i in range(n):
        tmp[i] = x[i] + 0.5 * h * k1[i]
    derivative_into(tmp, volts, wind, pa, wa, motor_dynamics, k2)
    for i in range(n):
        tmp[i] = x[i] + 0.5 * h * k2[i]
    derivative_into(tmp, volts, wind, pa, wa, motor_dynamics, k3)
    for i in range(n):
        tmp[i] = x[i] + h * k3[i]
    derivative_into(tmp, volts, wind, pa, wa, motor_dynamics, k4)
    h6 = h / 6.0
    for i in range(n):
        out[i] = x[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])


@jit
def advance_in_place(
    x: np.ndarray,
    w_cmd: np.ndarray,
    wind: np.ndarray,
    pa: np.ndarray,
    wa: np.ndarray,
    motor_dynamics: bool,
    h: float,
    steps: int,
) -> None:
    """``steps`` RK4 steps of size h for commanded rotor speeds ``w_cmd``, updating ``x``.

    One control period of the plant: the ESC recomputes each motor's voltage
    from the measured rotor speed at every step.
    """
    n = x.shape[0]
    scratch = np.empty((5, n))
    nxt = np.empty(n)
    volts = np.zeros(4)
    if not motor_dynamics:
        for i in range(4):
            x[12 + i] = min(max(w_cmd[i], pa[P_WMIN]), pa[P_WMAX])
    for _ in range(steps):
        if motor_dynamics:
            for i in range(4):
                volts[i] = motor_voltage(pa, x[12 + i], w_cmd[i])
        _rk4(x, volts, wind, pa, wa, motor_dynamics, h, nxt, scratch)
        x[:] = nxt


@dataclass(frozen=True)
class VehicleModel:
    """The plant: parameters, mixer and the packed arrays its kernels read."""

    params: VehicleParams
    mixer: Mixer
    packed: np.ndarray
    wing_packed: np.ndarray
    motor_dynamics: bool = True

    @classmethod
    def from_params(cls, p: VehicleParams, motor_dynamics: bool = True) -> VehicleModel:
        return cls(
            params=p,
            mixer=Mixer.from_params(p),
            packed=pack_params(p),
            wing_packed=pack_wing(p.wing, p.air_density_kg_m3),
            motor_dynamics=motor_dynamics,
        )

    def hover_state(self, p_WB: Vec3 = (0.0, 0.0, 0.0), psi: float = 0.0) -> np.ndarray:
        """An equilibrium: level, at rest, rotors at the speeds that balance weight and torque."""
        w, _ = self.mixer.rotor_speeds((self.params.weight_n, 0.0, 0.0, 0.0))
        x = np.zeros(STATE_SIZE)
        x[0:3] = p_WB
        x[Idx.PSI] = psi
        x[12:16] = w
        return x

    def derivative(
        self, x: np.ndarray, volts: np.ndarray, wind_W: np.ndarray | None = None
    ) -> np.ndarray:
        out = np.empty(STATE_SIZE)
        wind = np.zeros(3) if wind_W is None else np.asarray(wind_W, dtype=float)
        derivative_into(
            np.asarray(x, dtype=float),
            np.asarray(volts, dtype=float),
            wind,
            self.packed,
            self.wing_packed,
            self.motor_dynamics,
            out,
        )
        return out

    def steady_voltages(self, x: np.ndarray) -> np.ndarray:
        """Voltages holding the rotor speeds of ``x`` constant."""
        pa = self.packed
        w = x[12:16]
        return np.asarray((pa[P_A0] + pa[P_A1] * w + pa[P_A2] * w * w) / pa[P_B])

    def advance(
        self,
        x: np.ndarray,
        w_cmd: np.ndarray,
        wind_W: np.ndarray,
        h: float,
        steps: int,
    ) -> np.ndarray:
        """The state after ``steps`` RK4 steps of size ``h`` s (a new array)."""
        y = np.array(x, dtype=float)
        advance_in_place(
            y, w_cmd, wind_W, self.packed, self.wing_packed, self.motor_dynamics, h, steps
        )
        return y

    def advance_in_place(
        self, x: np.ndarray, w_cmd: np.ndarray, wind_W: np.ndarray, h: float, steps: int
    ) -> None:
        """As :meth:`advance`, updating ``x`` (float64, contiguous) in place."""
        advance_in_place(
            x, w_cmd, wind_W, self.packed, self.wing_packed, self.motor_dynamics, h, steps
        )


def rotation_zyx(phi: float, theta: float, psi: float) -> np.ndarray:
    """R_WB = Rz(ψ)·Ry(θ)·Rx(φ)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
            [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
            [-st, sf * ct, cf * ct],
        ]
    )


def euler_rates(phi: float, theta: float, p: float, q: float, r: float) -> Vec3:
    """(φ̇, θ̇, ψ̇) from body rates (p, q, r) for ZYX Euler angles."""
    sf, cf = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return (p + sf * tt * q + cf * tt * r, cf * q - sf * r, (sf * q + cf * r) / ct)


def body_rates(phi: float, theta: float, dphi: float, dtheta: float, dpsi: float) -> Vec3:
    """Inverse of :func:`euler_rates`: (p, q, r) from (φ̇, θ̇, ψ̇)."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return (dphi - st * dpsi, cf * dtheta + sf * ct * dpsi, -sf * dtheta + cf * ct * dpsi)


def design_model_derivative(
    p: VehicleParams, x: tuple[float, ...], u: Vec4, omega_r: float
) -> tuple[float, ...]:
    """The control-design model of ``docs/control.md`` (Euler-rate form, no aero).

    ``x`` = (φ, φ̇, θ, θ̇, ψ, ψ̇, z, ż, x, ẋ, y, ẏ), the paper's x1..x12; ``u`` = U1..U4.
    The backstepping law cancels exactly this model, so along it the Lyapunov
    function decreases (tested).
    """
    phi, dphi, theta, dtheta, psi, dpsi, _z, dz, _x, dx, _y, dy = x
    u1, u2, u3, u4 = u
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    ddphi = p.a1 * dtheta * dpsi + p.a2 * dtheta * omega_r + u2 / p.ixx_kgm2
    ddtheta = p.a3 * dphi * dpsi - p.a4 * dphi * omega_r + u3 / p.iyy_kgm2
    ddpsi = p.a5 * dphi * dtheta + u4 / p.izz_kgm2
    ddz = -p.gravity_mps2 + cf * ct * u1 / p.mass_kg
    ddx = (cf * st * cp + sf * sp) * u1 / p.mass_kg
    ddy = (cf * st * sp - sf * cp) * u1 / p.mass_kg
    return (dphi, ddphi, dtheta, ddtheta, dpsi, ddpsi, dz, ddz, dx, ddx, dy, ddy)
