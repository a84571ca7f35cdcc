"""MAVLink messages ⇄ the gateway's sensor samples: the only place wire units are converted.

Decoding (driver side) turns a decoded pymavlink message into a
``hilmsg.sensors`` sample, SI units, W = ENU about the configured geodetic
origin, B = FLU. It reads nothing but the message and a :class:`FrameContext`:
timestamps (``stamp_ns``, ``rx_ns``) and the publication counter ``seq`` are
handed in by the session, which owns the clock alignment.

Encoding (emulator side) builds the MAVLink messages a flight controller or a
precision-landing camera would send for given SI quantities; keeping both
directions here makes the round trip testable in one place.

A decoder returns ``None`` for a message it must refuse (non-finite values, a
quaternion that is not a rotation, a non-positive pressure); the caller counts
it. Wire conventions handled here:

=====================  ==================================================================
GPS_RAW_INT            lat/lon 1e-7 deg, alt mm MSL, alt_ellipsoid mm (MAVLink 2 ext.),
                       vel cm/s, cog cdeg (UINT16_MAX unknown), eph/epv HDOP×100,
                       h_acc/v_acc mm (ext., 0 = unknown), satellites 255 = unknown
GLOBAL_POSITION_INT    lat/lon 1e-7 deg, alt / relative_alt mm, vx/vy/vz cm/s NED,
                       hdg cdeg (UINT16_MAX unknown)
HIGHRES_IMU            m/s² and rad/s, FRD; ``fields_updated`` bits 0–5 accel/gyro
SCALED_IMU             mG and mrad/s, FRD
ATTITUDE               roll/pitch/yaw rad (ZYX, FRD body in NED); rates rad/s FRD
ATTITUDE_QUATERNION    q1..q4 = (w, x, y, z), FRD body in NED; rates rad/s FRD
SCALED_PRESSURE        press_abs hPa, temperature cdegC
LANDING_TARGET         angle_x/angle_y rad in the image, distance m; x/y/z m and q in
                       ``frame`` (only MAV_FRAME_BODY_FRD is converted), position_valid
=====================  ==================================================================

The image angles follow the convention of ArduPilot's AC_PrecLand (a
downward camera whose image top points to the nose): the line of sight in
FRD body axes is ``(−tan angle_y, tan angle_x, 1)``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from drivers.mavlink.convert import (
    DEG_E7,
    euler_zyx_from_q,
    flu_to_frd,
    frd_to_flu,
    heading_ned_from_yaw_enu,
    isa_altitude_m,
    isa_pressure_pa,
    mg_to_mps2,
    mps2_to_mg,
    ned_to_enu,
    q_flu_from_frd_relative,
    q_frd_from_flu_relative,
    q_from_euler_zyx,
    q_NB_frd_from_q_WB,
    q_WB_from_q_NB_frd,
    yaw_enu_from_heading_ned,
)
from drivers.mavlink.geodesy import GeodeticOrigin, LocalTangentPlane
from drivers.mavlink.wire import UINT16_MAX, MAVLinkMessage, mavlink
from hilmsg.errors import ConfigError
from hilmsg.frames import Quat, Vec3
from hilmsg.sensors import SIM_SEED_MAX as _SIM_SEED_MAX
from hilmsg.sensors import (
    AttitudeSample,
    BaroSample,
    GlobalPositionEstimate,
    GpsFix,
    GpsFixType,
    ImuSample,
    LandingTargetFix,
)

# PX4 SITL's default home (Zurich); a convenient default so SITL lands near W's origin.
DEFAULT_ORIGIN = GeodeticOrigin(lat_deg=47.397742, lon_deg=8.545594, h_m=488.0)

_GPS_FIX = {
    mavlink.GPS_FIX_TYPE_NO_GPS: GpsFixType.NO_FIX,
    mavlink.GPS_FIX_TYPE_NO_FIX: GpsFixType.NO_FIX,
    mavlink.GPS_FIX_TYPE_2D_FIX: GpsFixType.FIX_2D,
    mavlink.GPS_FIX_TYPE_3D_FIX: GpsFixType.FIX_3D,
    mavlink.GPS_FIX_TYPE_DGPS: GpsFixType.DGPS,
    mavlink.GPS_FIX_TYPE_RTK_FLOAT: GpsFixType.RTK_FLOAT,
    mavlink.GPS_FIX_TYPE_RTK_FIXED: GpsFixType.RTK_FIXED,
    mavlink.GPS_FIX_TYPE_STATIC: GpsFixType.FIX_3D,
    mavlink.GPS_FIX_TYPE_PPP: GpsFixType.DGPS,
}
_GPS_FIX_WIRE = {
    GpsFixType.NO_FIX: mavlink.GPS_FIX_TYPE_NO_FIX,
    GpsFixType.FIX_2D: mavlink.GPS_FIX_TYPE_2D_FIX,
    GpsFixType.FIX_3D: mavlink.GPS_FIX_TYPE_3D_FIX,
    GpsFixType.DGPS: mavlink.GPS_FIX_TYPE_DGPS,
    GpsFixType.RTK_FLOAT: mavlink.GPS_FIX_TYPE_RTK_FLOAT,
    GpsFixType.RTK_FIXED: mavlink.GPS_FIX_TYPE_RTK_FIXED,
}
_ZERO3: Vec3 = (0.0, 0.0, 0.0)
_HIGHRES_ACCEL_GYRO_BITS = 0x3F


@dataclass(frozen=True)
class FrameContext:
    """What a conversion needs beyond the message: where W is and what the references are.

    ``geoid_undulation_m`` (N) turns MAVLink's heights above mean sea level into
    ellipsoidal heights (``h = H_msl + N``); take it from EGM96 at the origin
    (≈ 47–48 m in central Europe); 0 is the right value for PX4 SITL, whose
    simulated GPS reports the same number in ``alt`` and ``alt_ellipsoid``.
    ``baro_reference_pa`` is the static pressure at W's z = 0: ``BaroSample.altitude_m``
    is the ISA pressure altitude above it; ``None`` takes the ISA pressure at the origin's
    mean-sea-level height. ``gps_uere_m`` (user equivalent range error, 1σ) turns a DOP into
    metres when the receiver does not report ``h_acc`` / ``v_acc``; ``gps_unknown_acc_m`` is
    used when neither is known.
    """

    origin: GeodeticOrigin = DEFAULT_ORIGIN
    geoid_undulation_m: float = 0.0
    baro_reference_pa: float | None = None
    gps_uere_m: float = 3.0
    gps_unknown_acc_m: float = 10.0

    _ltp: LocalTangentPlane = field(init=False, repr=False, compare=False)
    _baro_ref_altitude_m: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.geoid_undulation_m) and abs(self.geoid_undulation_m) < 120.0):
            raise ConfigError(
                f"geoid undulation {self.geoid_undulation_m!r} m: |N| < 120 m on Earth (EGM96)"
            )
        if self.baro_reference_pa is not None and not (
            math.isfinite(self.baro_reference_pa) and 30_000.0 < self.baro_reference_pa < 110_000.0
        ):
            raise ConfigError(
                f"baro reference {self.baro_reference_pa!r} Pa: expected 30 000–110 000 Pa"
            )
        if not (self.gps_uere_m > 0.0 and self.gps_unknown_acc_m > 0.0):
            raise ConfigError("GPS accuracy fallbacks must be positive (m)")
        object.__setattr__(self, "_ltp", LocalTangentPlane(self.origin))
        object.__setattr__(self, "_baro_ref_altitude_m", isa_altitude_m(self.baro_ref_pa))

    @property
    def ltp(self) -> LocalTangentPlane:
        return self._ltp

    @property
    def baro_ref_pa(self) -> float:
        """Static pressure at W's z = 0 (Pa)."""
        if self.baro_reference_pa is not None:
            return self.baro_reference_pa
        return isa_pressure_pa(self.origin.h_m - self.geoid_undulation_m)

    @property
    def baro_ref_altitude_m(self) -> float:
        return self._baro_ref_altitude_m


def _finite(*values: float) -> bool:
    # NaN and ±inf survive a sum (inf − inf is NaN); float32 wire values cannot overflow it.
    return math.isfinite(sum(values))


# --- decoding: MAVLink → samples ----------------------------------------------------------------


def imu_from_highres(msg: MAVLinkMessage, stamp_ns: int, rx_ns: int, seq: int) -> ImuSample | None:
    """HIGHRES_IMU (m/s², rad/s, FRD) to an :class:`ImuSample` (FLU)."""
    updated = int(msg.fields_updated)
    if updated != 0 and (updated & _HIGHRES_ACCEL_GYRO_BITS) == 0:
        return None  # a pressure/magnetometer-only update carries no inertial data
    acc = (float(msg.xacc), float(msg.yacc), float(msg.zacc))
    gyr = (float(msg.xgyro), float(msg.ygyro), float(msg.zgyro))
    if not _finite(*acc, *gyr):
        return None
    return ImuSample(stamp_ns, rx_ns, seq, frd_to_flu(acc), frd_to_flu(gyr))


def imu_from_scaled(msg: MAVLinkMessage, stamp_ns: int, rx_ns: int, seq: int) -> ImuSample:
    """SCALED_IMU (mG, mrad/s, FRD) to an :class:`ImuSample` (m/s², rad/s, FLU)."""
    acc = (mg_to_mps2(msg.xacc), mg_to_mps2(msg.yacc), mg_to_mps2(msg.zacc))
    gyr = (msg.xgyro * 1e-3, msg.ygyro * 1e-3, msg.zgyro * 1e-3)
    return ImuSample(stamp_ns, rx_ns, seq, frd_to_flu(acc), frd_to_flu(gyr))


def attitude_from_quaternion(
    msg: MAVLinkMessage, stamp_ns: int, rx_ns: int, seq: int
) -> AttitudeSample | None:
    """ATTITUDE_QUATERNION to an :class:`AttitudeSample`; ``None`` if q is not near unit."""
    q_NB: Quat = (float(msg.q1), float(msg.q2), float(msg.q3), float(msg.q4))
    rates = (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed))
    if not _finite(*q_NB, *rates):
        return None
    norm = math.sqrt(sum(c * c for c in q_NB))
    if abs(norm - 1.0) > 0.05:  # float32 on the wire: a real attitude is unit to ~1e-7
        return None
    return AttitudeSample(stamp_ns, rx_ns, seq, q_WB_from_q_NB_frd(q_NB), frd_to_flu(rates))


def attitude_from_euler(
    msg: MAVLinkMessage, stamp_ns: int, rx_ns: int, seq: int
) -> AttitudeSample | None:
    """ATTITUDE (ZYX Euler angles of FRD in NED) to an :class:`AttitudeSample`."""
    angles = (float(msg.roll), float(msg.pitch), float(msg.yaw))
    rates = (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed))
    if not _finite(*angles, *rates):
        return None
    q_NB = q_from_euler_zyx(*angles)
    return AttitudeSample(stamp_ns, rx_ns, seq, q_WB_from_q_NB_frd(q_NB), frd_to_flu(rates))


def _ellipsoid_height_m(ctx: FrameContext, alt_msl_mm: int, alt_ellipsoid_mm: int) -> float:
    # alt_ellipsoid is a MAVLink 2 extension: 0 when the sender does not fill it.
    if alt_ellipsoid_mm != 0 or alt_msl_mm == 0:
        return alt_ellipsoid_mm * 1e-3
    return alt_msl_mm * 1e-3 + ctx.geoid_undulation_m


def _accuracy_m(ctx: FrameContext, acc_mm: int, dop_x100: int) -> float:
    if acc_mm > 0:
        return acc_mm * 1e-3
    if 0 < dop_x100 < UINT16_MAX:
        return dop_x100 * 1e-2 * ctx.gps_uere_m
    return ctx.gps_unknown_acc_m


def gps_from_raw_int(
    msg: MAVLinkMessage, ctx: FrameContext, stamp_ns: int, rx_ns: int, seq: int
) -> GpsFix:
    """GPS_RAW_INT to a :class:`GpsFix` in W.

    Without a fix (``fix == NO_FIX``) position and velocity are zero: they mean
    nothing. GPS_RAW_INT has no vertical velocity: ``v_W_mps[2]`` is 0. The
    horizontal velocity comes from ground speed and course over ground (zero
    when either is unknown). ``satellites`` is −1 when unknown.
    """
    fix = _GPS_FIX.get(int(msg.fix_type), GpsFixType.NO_FIX)
    sats = int(msg.satellites_visible)
    satellites = -1 if sats == 255 else sats
    h_acc = _accuracy_m(ctx, int(getattr(msg, "h_acc", 0)), int(msg.eph))
    v_acc = _accuracy_m(ctx, int(getattr(msg, "v_acc", 0)), int(msg.epv))
    if fix == GpsFixType.NO_FIX:
        return GpsFix(stamp_ns, rx_ns, seq, fix, _ZERO3, _ZERO3, h_acc, v_acc, satellites)
    h = _ellipsoid_height_m(ctx, int(msg.alt), int(getattr(msg, "alt_ellipsoid", 0)))
    p_W = ctx.ltp.to_local(msg.lat * DEG_E7, msg.lon * DEG_E7, h)
    vel, cog = int(msg.vel), int(msg.cog)
    if UINT16_MAX in (vel, cog):
        v_W = _ZERO3
    else:
        speed, course = vel * 1e-2, math.radians(cog * 1e-2)
        v_W = (speed * math.sin(course), speed * math.cos(course), 0.0)
    return GpsFix(stamp_ns, rx_ns, seq, fix, p_W, v_W, h_acc, v_acc, satellites)


def global_position_from_int(
    msg: MAVLinkMessage, ctx: FrameContext, stamp_ns: int, rx_ns: int, seq: int
) -> GlobalPositionEstimate:
    """GLOBAL_POSITION_INT (the autopilot's fused estimate) to W."""
    h = int(msg.alt) * 1e-3 + ctx.geoid_undulation_m
    p_W = ctx.ltp.to_local(msg.lat * DEG_E7, msg.lon * DEG_E7, h)
    v_W = ned_to_enu((msg.vx * 1e-2, msg.vy * 1e-2, msg.vz * 1e-2))
    hdg = int(msg.hdg)
    yaw = None if hdg == UINT16_MAX else yaw_enu_from_heading_ned(math.radians(hdg * 1e-2))
    return GlobalPositionEstimate(stamp_ns, rx_ns, seq, p_W, v_W, int(msg.relative_alt) * 1e-3, yaw)


def baro_from_scaled_pressure(
    msg: MAVLinkMessage, ctx: FrameContext, stamp_ns: int, rx_ns: int, seq: int
) -> BaroSample | None:
    """SCALED_PRESSURE (hPa, cdegC) to a :class:`BaroSample` (Pa, m above the reference, °C)."""
    p_pa = float(msg.press_abs) * 100.0
    if not (math.isfinite(p_pa) and p_pa > 0.0):
        return None
    altitude = isa_altitude_m(p_pa) - ctx.baro_ref_altitude_m
    return BaroSample(stamp_ns, rx_ns, seq, p_pa, altitude, int(msg.temperature) * 1e-2)


def landing_target_from(
    msg: MAVLinkMessage, stamp_ns: int, rx_ns: int, seq: int
) -> LandingTargetFix | None:
    """LANDING_TARGET to a :class:`LandingTargetFix` (angles as sent; position in FLU).

    Positions are converted only in MAV_FRAME_BODY_FRD: a LOCAL_NED position is
    about the autopilot's own EKF origin, which the gateway does not share, so it
    is dropped (``position_valid`` false) and the image angles are kept.
    """
    ax, ay = float(msg.angle_x), float(msg.angle_y)
    if not _finite(ax, ay) or abs(ax) >= 0.5 * math.pi or abs(ay) >= 0.5 * math.pi:
        return None
    d = float(msg.distance)
    distance = d if math.isfinite(d) and d > 0.0 else None
    p_BD = _ZERO3
    q_BD: Quat = (1.0, 0.0, 0.0, 0.0)
    pos_ok = ori_ok = False
    if int(getattr(msg, "position_valid", 0)) == 1 and int(msg.frame) == mavlink.MAV_FRAME_BODY_FRD:
        xyz = (float(msg.x), float(msg.y), float(msg.z))
        if _finite(*xyz):
            p_BD, pos_ok = frd_to_flu(xyz), True
        q = tuple(float(c) for c in getattr(msg, "q", (0.0, 0.0, 0.0, 0.0)))
        if len(q) == 4 and _finite(*q) and abs(math.sqrt(sum(c * c for c in q)) - 1.0) < 0.05:
            q_BD, ori_ok = q_flu_from_frd_relative((q[0], q[1], q[2], q[3])), True
    return LandingTargetFix(
        stamp_ns, rx_ns, seq, int(msg.target_num), ax, ay, distance, p_BD, pos_ok, q_BD, ori_ok
    )


# --- encoding: SI → MAVLink (the emulator's side) -----------------------------------------------


def _clamp_int(v: float, lo: int, hi: int) -> int:
    return max(lo, min(hi, round(v)))


def highres_imu_msg(
    time_usec: int,
    accel_B_mps2: Vec3,
    gyro_B_rad_s: Vec3,
    pressure_pa: float,
    temperature_c: float,
    imu_id: int = 0,
) -> MAVLinkMessage:
    """HIGHRES_IMU from FLU specific force and rates (no magnetometer: its fields are 0)."""
    a = flu_to_frd(accel_B_mps2)
    g = flu_to_frd(gyro_B_rad_s)
    fields = 0x3F | (1 << 9) | (1 << 12)  # accel, gyro, abs_pressure, temperature
    return mavlink.MAVLink_highres_imu_message(
        time_usec,
        *a,
        *g,
        0.0,
        0.0,
        0.0,
        pressure_pa * 1e-2,
        0.0,
        0.0,
        temperature_c,
        fields,
        imu_id,
    )


def scaled_imu_msg(time_boot_ms: int, accel_B_mps2: Vec3, gyro_B_rad_s: Vec3) -> MAVLinkMessage:
    a = flu_to_frd(accel_B_mps2)
    g = flu_to_frd(gyro_B_rad_s)
    i16 = (-32768, 32767)
    return mavlink.MAVLink_scaled_imu_message(
        time_boot_ms,
        *(_clamp_int(mps2_to_mg(v), *i16) for v in a),
        *(_clamp_int(v * 1e3, *i16) for v in g),
        0,
        0,
        0,
        0,
    )


def attitude_quaternion_msg(time_boot_ms: int, q_WB: Quat, omega_B_rad_s: Vec3) -> MAVLinkMessage:
    q = q_NB_frd_from_q_WB(q_WB)
    r = flu_to_frd(omega_B_rad_s)
    return mavlink.MAVLink_attitude_quaternion_message(time_boot_ms, *q, *r, (0.0, 0.0, 0.0, 0.0))


def attitude_msg(time_boot_ms: int, q_WB: Quat, omega_B_rad_s: Vec3) -> MAVLinkMessage:
    roll, pitch, yaw = euler_zyx_from_q(q_NB_frd_from_q_WB(q_WB))
    r = flu_to_frd(omega_B_rad_s)
    return mavlink.MAVLink_attitude_message(time_boot_ms, roll, pitch, yaw, *r)


def gps_raw_int_msg(
    ctx: FrameContext,
    time_usec: int,
    fix: GpsFixType,
    p_W_m: Vec3,
    v_W_mps: Vec3,
    h_acc_m: float,
    v_acc_m: float,
    satellites: int,
) -> MAVLinkMessage:
    """GPS_RAW_INT as a receiver reports a fix (or its absence, all zeros) in W."""
    if fix == GpsFixType.NO_FIX:
        return mavlink.MAVLink_gps_raw_int_message(
            time_usec, mavlink.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, UINT16_MAX, UINT16_MAX,
            UINT16_MAX, UINT16_MAX, max(0, satellites), 0, 0, 0, 0, 0, 0,
        )  # fmt: skip
    lat, lon, h = ctx.ltp.to_geodetic(p_W_m)
    speed = math.hypot(v_W_mps[0], v_W_mps[1])
    cog_cdeg = round(math.degrees(math.atan2(v_W_mps[0], v_W_mps[1])) * 100.0) % 36000
    hdop_x100 = _clamp_int(h_acc_m / ctx.gps_uere_m * 100.0, 1, UINT16_MAX - 1)
    vdop_x100 = _clamp_int(v_acc_m / ctx.gps_uere_m * 100.0, 1, UINT16_MAX - 1)
    return mavlink.MAVLink_gps_raw_int_message(
        time_usec,
        _GPS_FIX_WIRE[fix],
        round(lat / DEG_E7),
        round(lon / DEG_E7),
        round((h - ctx.geoid_undulation_m) * 1e3),
        hdop_x100,
        vdop_x100,
        _clamp_int(speed * 1e2, 0, UINT16_MAX - 1),
        cog_cdeg,
        max(0, min(254, satellites)),
        round(h * 1e3),
        _clamp_int(h_acc_m * 1e3, 1, 2**32 - 1),
        _clamp_int(v_acc_m * 1e3, 1, 2**32 - 1),
        0,
        0,
        0,
    )


def global_position_int_msg(
    ctx: FrameContext, time_boot_ms: int, p_W_m: Vec3, v_W_mps: Vec3, yaw_W_rad: float | None
) -> MAVLinkMessage:
    lat, lon, h = ctx.ltp.to_geodetic(p_W_m)
    v_N = ned_to_enu(v_W_mps)  # the map is its own inverse
    i16 = (-32768, 32767)
    hdg = (
        UINT16_MAX
        if yaw_W_rad is None
        else round(math.degrees(heading_ned_from_yaw_enu(yaw_W_rad)) * 100.0) % 36000
    )
    return mavlink.MAVLink_global_position_int_message(
        time_boot_ms,
        round(lat / DEG_E7),
        round(lon / DEG_E7),
        round((h - ctx.geoid_undulation_m) * 1e3),
        round(p_W_m[2] * 1e3),
        *(_clamp_int(v * 1e2, *i16) for v in v_N),
        hdg,
    )


def scaled_pressure_msg(
    time_boot_ms: int, pressure_pa: float, temperature_c: float
) -> MAVLinkMessage:
    return mavlink.MAVLink_scaled_pressure_message(
        time_boot_ms, pressure_pa * 1e-2, 0.0, _clamp_int(temperature_c * 1e2, -32768, 32767), 0
    )


def landing_target_msg(
    time_usec: int,
    target_num: int,
    angle_x_rad: float,
    angle_y_rad: float,
    distance_m: float,
    size_x_rad: float,
    size_y_rad: float,
    p_BD_m: Vec3 | None,
    q_BD: Quat | None,
) -> MAVLinkMessage:
    """LANDING_TARGET in MAV_FRAME_BODY_FRD (what a precision-landing camera sends).

    ``p_BD_m`` / ``q_BD`` in body FLU; ``None`` leaves them out (``position_valid`` 0).
    """
    if p_BD_m is None:
        xyz: Vec3 = _ZERO3
        q: Quat = (0.0, 0.0, 0.0, 0.0)
        valid = 0
    else:
        xyz = flu_to_frd(p_BD_m)
        q = (1.0, 0.0, 0.0, 0.0) if q_BD is None else q_frd_from_flu_relative(q_BD)
        valid = 1
    return mavlink.MAVLink_landing_target_message(
        time_usec,
        target_num,
        mavlink.MAV_FRAME_BODY_FRD,
        angle_x_rad,
        angle_y_rad,
        distance_m,
        size_x_rad,
        size_y_rad,
        *xyz,
        q,
        mavlink.LANDING_TARGET_TYPE_VISION_FIDUCIAL,
        valid,
    )


# --- the emulated flight controller's noise seed (PARAM_SET / PARAM_VALUE) -----------------------

# An emulator-only parameter: the seed of an emulated flight controller's sensor noise, set
# per flight so that a cell's flight and the simulation of the same seed draw the same sensor
# biases. A real autopilot has no such parameter and ignores the PARAM_SET.
SIM_SEED_PARAM = "SIM_SEED"
SIM_SEED_MAX = _SIM_SEED_MAX  # carried bytewise as an INT32 (below)


def int32_param_value(value: int) -> float:
    """An INT32 parameter in PARAM_SET/PARAM_VALUE's float field, bytewise
    (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): exact for every int32, where a
    cast to float32 loses integers above 2^24."""
    if not -(2**31) <= value < 2**31:
        raise ValueError(f"{value} is not an int32")
    return float(struct.unpack("<f", struct.pack("<i", value))[0])


def int32_from_param_value(value: float) -> int:
    """The inverse of :func:`int32_param_value` (the float's bytes read as an int32)."""
    return int(struct.unpack("<i", struct.pack("<f", value))[0])


def param_id(msg: MAVLinkMessage) -> str:
    """A PARAM_* message's ``param_id`` as text (16 chars, NUL-padded on the wire)."""
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return str(pid).split("\0", 1)[0]
