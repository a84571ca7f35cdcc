"""Pure frame and unit conversions between MAVLink's conventions and the gateway's.

MAVLink (and PX4/ArduPilot) use a local **NED** world frame and an **FRD**
body frame (x forward, y right, z down); the gateway uses W = **ENU** (x east,
y north, z up) and B = **FLU** (``hilmsg.frames``). Both changes are proper
rotations by π, so every conversion here is its own inverse:

* NED → ENU: ``(n, e, d) ↦ (e, n, −d)``: rotation by π about (1, 1, 0)/√2,
  quaternion ``Q_ENU_NED = (0, √½, √½, 0)``.
* FRD → FLU: ``(x, y, z) ↦ (x, −y, −z)``: rotation by π about x,
  quaternion ``Q_FRD_FLU = (0, 1, 0, 0)``.
* An attitude ``q_NB'`` (FRD body B' in NED, MAVLink's ATTITUDE_QUATERNION)
  becomes ``q_WB = Q_ENU_NED ⊗ q_NB' ⊗ Q_FRD_FLU``.

Quaternions are ``(w, x, y, z)``, Hamilton convention, ``v_A = q_AB ⊗ v_B ⊗ q_AB*``.
Results are returned with ``w ≥ 0`` (the same rotation, one canonical sign).

Units: wire scalings (1e-7 deg, mm, cm/s, cdeg, mG, mrad/s, hPa, cdegC) live
here and in :mod:`drivers.mavlink.codec` only. Barometric altitude uses the
ICAO standard atmosphere (ISA, troposphere), Doc 7488.
"""

from __future__ import annotations

import math

from hilmsg.frames import Quat, Vec3

# --- constants --------------------------------------------------------------------------------

STANDARD_GRAVITY_MPS2 = 9.80665  # CGPM 1901; MAVLink's "mG" is 1e-3 of this
_SQRT_HALF = math.sqrt(0.5)
Q_ENU_NED: Quat = (0.0, _SQRT_HALF, _SQRT_HALF, 0.0)
Q_FRD_FLU: Quat = (0.0, 1.0, 0.0, 0.0)

# ICAO standard atmosphere (Doc 7488), valid below 11 km.
ISA_P0_PA = 101_325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_PER_M = 0.0065
_ISA_R = 8.314_462_618  # J/(mol·K)
_ISA_M = 0.028_964_4  # kg/mol, dry air
ISA_EXPONENT = STANDARD_GRAVITY_MPS2 * _ISA_M / (_ISA_R * ISA_LAPSE_K_PER_M)  # ≈ 5.2559


# --- vectors ----------------------------------------------------------------------------------


def ned_to_enu(v: Vec3) -> Vec3:
    """A vector's NED components to ENU (also ENU → NED: the map is an involution)."""
    return (v[1], v[0], -v[2])


enu_to_ned = ned_to_enu


def frd_to_flu(v: Vec3) -> Vec3:
    """A vector's FRD body components to FLU (also FLU → FRD)."""
    return (v[0], -v[1], -v[2])


flu_to_frd = frd_to_flu


# --- quaternions ------------------------------------------------------------------------------


def q_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a ⊗ b``."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def q_conj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def q_normalize(q: Quat) -> Quat:
    """Unit quaternion with ``w ≥ 0``; raises ``ValueError`` on a zero or non-finite input."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not (math.isfinite(n) and n > 1e-9):
        raise ValueError(f"quaternion {q!r} has no direction")
    s = 1.0 / n if q[0] >= 0.0 else -1.0 / n
    return (q[0] * s, q[1] * s, q[2] * s, q[3] * s)


def q_rotate(q: Quat, v: Vec3) -> Vec3:
    """``R(q)·v`` for a unit quaternion ``q``."""
    w, x, y, z = q
    # v + 2w (u × v) + 2 u × (u × v), u = (x, y, z)
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    return (
        v[0] + w * tx + (y * tz - z * ty),
        v[1] + w * ty + (z * tx - x * tz),
        v[2] + w * tz + (x * ty - y * tx),
    )


def q_from_axis_angle(axis: Vec3, angle_rad: float) -> Quat:
    n = math.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
    if n == 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    s = math.sin(0.5 * angle_rad) / n
    return q_normalize((math.cos(0.5 * angle_rad), axis[0] * s, axis[1] * s, axis[2] * s))


def q_from_euler_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """``Rz(yaw)·Ry(pitch)·Rx(roll)`` (aerospace ZYX, as MAVLink's ATTITUDE)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return q_normalize(
        (
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        )
    )


def euler_zyx_from_q(q: Quat) -> tuple[float, float, float]:
    """``(roll, pitch, yaw)`` in rad of ``q`` (inverse of :func:`q_from_euler_zyx`)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def q_WB_from_q_NB_frd(q_NB: Quat) -> Quat:
    """MAVLink attitude (FRD body in NED) to the gateway's ``q_WB`` (FLU body in ENU)."""
    return q_normalize(q_mul(q_mul(Q_ENU_NED, q_NB), Q_FRD_FLU))


def q_NB_frd_from_q_WB(q_WB: Quat) -> Quat:
    """Inverse of :func:`q_WB_from_q_NB_frd` (both fixed rotations are self-inverse)."""
    return q_normalize(q_mul(q_mul(Q_ENU_NED, q_WB), Q_FRD_FLU))


def q_flu_from_frd_relative(q_FRD_X: Quat) -> Quat:
    """Orientation of some frame X given in FRD body axes, re-expressed in FLU body axes."""
    return q_normalize(q_mul(Q_FRD_FLU, q_FRD_X))


q_frd_from_flu_relative = q_flu_from_frd_relative


def yaw_enu_from_heading_ned(heading_rad: float) -> float:
    """Heading (clockwise from north) to yaw about W's z (counter-clockwise from east), (−π, π]."""
    return wrap_pi(0.5 * math.pi - heading_rad)


def heading_ned_from_yaw_enu(yaw_rad: float) -> float:
    """Inverse of :func:`yaw_enu_from_heading_ned`, in [0, 2π)."""
    return (0.5 * math.pi - yaw_rad) % (2.0 * math.pi)


def wrap_pi(a: float) -> float:
    """Angle wrapped to (−π, π]."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


# --- wire units -------------------------------------------------------------------------------

DEG_E7 = 1e-7  # MAVLink lat/lon: int32 degrees × 1e7


def mg_to_mps2(v_mg: float) -> float:
    """MAVLink milli-g (SCALED_IMU) to m/s²."""
    return v_mg * (STANDARD_GRAVITY_MPS2 * 1e-3)


def mps2_to_mg(v_mps2: float) -> float:
    return v_mps2 / (STANDARD_GRAVITY_MPS2 * 1e-3)


# --- barometric altitude ----------------------------------------------------------------------


def isa_pressure_pa(altitude_m: float) -> float:
    """Static pressure (Pa) at a geopotential altitude above mean sea level, ISA troposphere."""
    return ISA_P0_PA * math.pow(1.0 - ISA_LAPSE_K_PER_M * altitude_m / ISA_T0_K, ISA_EXPONENT)


def isa_altitude_m(pressure_pa: float) -> float:
    """Pressure altitude (m above the ISA mean-sea-level reference) of a static pressure."""
    if not pressure_pa > 0.0:
        raise ValueError(f"pressure {pressure_pa!r} Pa is not positive")
    ratio = math.pow(pressure_pa / ISA_P0_PA, 1.0 / ISA_EXPONENT)
    return ISA_T0_K / ISA_LAPSE_K_PER_M * (1.0 - ratio)
