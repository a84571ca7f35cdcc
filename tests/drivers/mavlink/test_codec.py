"""MAVLink ⇄ samples through real pymavlink bytes: round trips within wire resolution."""

import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from drivers.mavlink import codec
from drivers.mavlink.convert import (
    STANDARD_GRAVITY_MPS2,
    euler_zyx_from_q,
    q_NB_frd_from_q_WB,
    q_normalize,
    q_rotate,
)
from drivers.mavlink.framing import Framer, pack
from drivers.mavlink.geodesy import GeodeticOrigin
from drivers.mavlink.wire import mavlink, new_mav
from hilmsg.errors import ConfigError
from hilmsg.sensors import GpsFixType

CTX = codec.FrameContext()
_TX = new_mav(1, 1)


def wire(msg):
    """Pack with pymavlink, parse back with the driver's framer: what the driver would see."""
    rx = Framer(new_mav(255, 191), datagram=True)
    (out,) = rx.feed(pack(_TX, msg))
    return out


def f32(x):
    return pytest.approx(x, rel=1e-6, abs=1e-6)


small = st.floats(-50.0, 50.0)
vec = st.tuples(small, small, small)
quat = st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
    lambda q: sum(c * c for c in q) > 1e-2
)
local = st.tuples(st.floats(-2e3, 2e3), st.floats(-2e3, 2e3), st.floats(-50.0, 500.0))


@given(vec, vec)
def test_highres_imu_round_trip(acc, gyr):
    m = wire(codec.highres_imu_msg(123456, acc, gyr, 95_000.0, 30.0))
    s = codec.imu_from_highres(m, 1, 2, 3)
    assert s is not None
    assert s.accel_B_mps2 == f32(acc)
    assert s.gyro_B_rad_s == f32(gyr)
    assert (s.stamp_ns, s.rx_ns, s.seq) == (1, 2, 3)


def test_imu_at_rest_reads_plus_g_up_in_flu():
    """A level IMU at rest measures the specific force +g along FLU z, i.e. −g along FRD z."""
    m = codec.highres_imu_msg(1, (0.0, 0.0, STANDARD_GRAVITY_MPS2), (0.0, 0.0, 0.0), 1e5, 20.0)
    assert m.zacc == pytest.approx(-STANDARD_GRAVITY_MPS2)


def test_highres_imu_without_inertial_fields_is_not_an_imu_sample():
    m = codec.highres_imu_msg(1, (0.0, 0.0, 9.8), (0.0, 0.0, 0.0), 1e5, 20.0)
    m.fields_updated = 1 << 9  # pressure only
    assert codec.imu_from_highres(wire(m), 0, 0, 0) is None
    m.fields_updated = 0  # "not filled in": taken as all fields valid
    assert codec.imu_from_highres(wire(m), 0, 0, 0) is not None


@given(
    st.tuples(st.floats(-30, 30), st.floats(-30, 30), st.floats(-30, 30)),
    st.tuples(st.floats(-30, 30), st.floats(-30, 30), st.floats(-30, 30)),
)
def test_scaled_imu_round_trip_within_milli_units(acc, gyr):
    s = codec.imu_from_scaled(wire(codec.scaled_imu_msg(10, acc, gyr)), 0, 0, 0)
    assert s.accel_B_mps2 == pytest.approx(acc, abs=0.5e-3 * STANDARD_GRAVITY_MPS2 + 1e-9)
    assert s.gyro_B_rad_s == pytest.approx(gyr, abs=0.5e-3 + 1e-9)


@given(quat, st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5)))
def test_attitude_quaternion_round_trip(q, w):
    q = q_normalize(q)
    s = codec.attitude_from_quaternion(wire(codec.attitude_quaternion_msg(10, q, w)), 0, 0, 0)
    assert s is not None
    assert abs(sum(a * b for a, b in zip(s.q_WB, q, strict=True))) == pytest.approx(1.0, abs=1e-6)
    assert s.omega_B_rad_s == f32(w)


@given(quat)
def test_attitude_euler_round_trip(q):
    """Away from gimbal lock (|pitch| < 80°), where float32 Euler angles lose the roll/yaw split."""
    q = q_normalize(q)
    assume(abs(euler_zyx_from_q(q_NB_frd_from_q_WB(q))[1]) < math.radians(80))
    s = codec.attitude_from_euler(wire(codec.attitude_msg(10, q, (0.1, 0.2, 0.3))), 0, 0, 0)
    assert s is not None
    v = (0.3, 0.5, -0.7)
    assert q_rotate(s.q_WB, v) == pytest.approx(q_rotate(q, v), abs=1e-5)


def test_attitude_refuses_a_non_rotation():
    m = codec.attitude_quaternion_msg(10, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    m.q1 = 0.5
    assert codec.attitude_from_quaternion(wire(m), 0, 0, 0) is None
    m.q1 = math.nan
    assert codec.attitude_from_quaternion(m, 0, 0, 0) is None
    e = codec.attitude_msg(10, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    e.roll = math.inf
    assert codec.attitude_from_euler(e, 0, 0, 0) is None


@settings(max_examples=60)
@given(local, st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.just(0.0)))
def test_gps_raw_int_round_trip_within_wire_resolution(p, v):
    m = wire(codec.gps_raw_int_msg(CTX, 10, GpsFixType.RTK_FIXED, p, v, 0.02, 0.03, 20))
    s = codec.gps_from_raw_int(m, CTX, 0, 0, 0)
    assert s.fix == GpsFixType.RTK_FIXED
    # 1e-7 deg is ≤ 1.1 cm; alt in mm.
    assert s.p_W_m == pytest.approx(p, abs=0.012)
    # ground speed in cm/s, course in cdeg.
    assert s.v_W_mps[:2] == pytest.approx(v[:2], abs=0.01 + 1.6e-4 * math.hypot(*v[:2]))
    assert s.v_W_mps[2] == 0.0
    assert (s.h_acc_m, s.v_acc_m, s.satellites) == pytest.approx((0.02, 0.03, 20))


def test_gps_heights_msl_vs_ellipsoid():
    """alt is MSL; alt_ellipsoid (MAVLink 2 extension) wins when present, else N is added."""
    ctx = codec.FrameContext(geoid_undulation_m=47.0)
    m = codec.gps_raw_int_msg(ctx, 10, GpsFixType.FIX_3D, (0.0, 0.0, 5.0), (0, 0, 0), 1, 2, 9)
    assert m.alt == round((488.0 + 5.0 - 47.0) * 1e3)
    assert m.alt_ellipsoid == round((488.0 + 5.0) * 1e3)
    assert codec.gps_from_raw_int(wire(m), ctx, 0, 0, 0).p_W_m[2] == pytest.approx(5.0, abs=1e-3)
    m.alt_ellipsoid = 0  # a receiver that does not fill the extension
    assert codec.gps_from_raw_int(wire(m), ctx, 0, 0, 0).p_W_m[2] == pytest.approx(5.0, abs=1e-3)


def test_gps_no_fix_and_unknowns():
    m = codec.gps_raw_int_msg(CTX, 10, GpsFixType.NO_FIX, (1, 2, 3), (1, 1, 0), 5, 5, 2)
    s = codec.gps_from_raw_int(wire(m), CTX, 0, 0, 0)
    assert s.fix == GpsFixType.NO_FIX
    assert s.p_W_m == (0.0, 0.0, 0.0) and s.v_W_mps == (0.0, 0.0, 0.0)
    assert s.h_acc_m == CTX.gps_unknown_acc_m  # eph = UINT16_MAX, no h_acc
    m = codec.gps_raw_int_msg(CTX, 10, GpsFixType.FIX_3D, (1, 2, 3), (1, 1, 0), 6.0, 9.0, 255)
    m.h_acc = m.v_acc = 0  # receiver without the accuracy extension: DOP × UERE
    m.vel = 0xFFFF
    s = codec.gps_from_raw_int(wire(m), CTX, 0, 0, 0)
    assert s.h_acc_m == pytest.approx(6.0, abs=0.02)
    assert s.v_W_mps == (0.0, 0.0, 0.0)
    assert s.satellites == 254  # the encoder caps at 254: 255 means unknown
    m.satellites_visible = 255
    assert codec.gps_from_raw_int(wire(m), CTX, 0, 0, 0).satellites == -1
    m.fix_type = mavlink.GPS_FIX_TYPE_STATIC
    assert codec.gps_from_raw_int(wire(m), CTX, 0, 0, 0).fix == GpsFixType.FIX_3D


def test_gps_course_convention():
    """Course over ground is clockwise from north: 90° is due east."""
    m = codec.gps_raw_int_msg(CTX, 1, GpsFixType.FIX_3D, (0, 0, 0), (3.0, 0.0, 0.0), 1, 1, 9)
    assert m.cog == 9000
    m = codec.gps_raw_int_msg(CTX, 1, GpsFixType.FIX_3D, (0, 0, 0), (0.0, -2.0, 0.0), 1, 1, 9)
    assert m.cog == 18000


@settings(max_examples=60)
@given(
    local, st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-5, 5)), st.floats(-3.1, 3.1)
)
def test_global_position_int_round_trip(p, v, yaw):
    m = wire(codec.global_position_int_msg(CTX, 10, p, v, yaw))
    s = codec.global_position_from_int(m, CTX, 0, 0, 0)
    assert s.p_W_m == pytest.approx(p, abs=0.012)
    assert s.v_W_mps == pytest.approx(v, abs=0.006)
    assert s.height_above_home_m == pytest.approx(p[2], abs=1e-3)
    assert s.yaw_W_rad is not None
    assert math.cos(s.yaw_W_rad - yaw) == pytest.approx(1.0, abs=1e-7)
    m = codec.global_position_int_msg(CTX, 10, p, v, None)
    assert codec.global_position_from_int(wire(m), CTX, 0, 0, 0).yaw_W_rad is None


@given(st.floats(-300.0, 3000.0), st.floats(-40.0, 80.0))
def test_scaled_pressure_round_trip(z, temp):
    from drivers.mavlink.convert import isa_pressure_pa

    p = isa_pressure_pa(CTX.baro_ref_altitude_m + z)
    s = codec.baro_from_scaled_pressure(wire(codec.scaled_pressure_msg(5, p, temp)), CTX, 0, 0, 0)
    assert s is not None
    assert s.pressure_pa == pytest.approx(p, rel=1e-6)
    assert s.altitude_m == pytest.approx(z, abs=0.1)  # float32 hPa: ~0.6 Pa ≈ 5 cm
    # centi-degrees on the wire: half a step, 0.005 °C, at most (hypothesis found 0.125)
    assert s.temperature_c == pytest.approx(temp, abs=0.005 + 1e-9)


def test_baro_reference_defaults_to_the_origin_and_refuses_nonsense():
    assert codec.FrameContext().baro_ref_altitude_m == pytest.approx(488.0, abs=1e-6)
    assert codec.FrameContext(baro_reference_pa=101_325.0).baro_ref_altitude_m == pytest.approx(0)
    m = codec.scaled_pressure_msg(5, 0.0, 20.0)
    assert codec.baro_from_scaled_pressure(wire(m), CTX, 0, 0, 0) is None
    for bad in ({"geoid_undulation_m": 500.0}, {"baro_reference_pa": 5.0}, {"gps_uere_m": 0.0}):
        with pytest.raises(ConfigError):
            codec.FrameContext(**bad)
    with pytest.raises(ConfigError):
        codec.FrameContext(origin=GeodeticOrigin(95.0, 0.0, 0.0))


@given(
    st.floats(-1.2, 1.2),
    st.floats(-1.2, 1.2),
    st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(-10, 10)),
    quat,
)
def test_landing_target_round_trip(ax, ay, p, q):
    q = q_normalize(q)
    m = wire(codec.landing_target_msg(77, 3, ax, ay, 4.5, 0.1, 0.1, p, q))
    s = codec.landing_target_from(m, 0, 0, 0)
    assert s is not None
    assert (s.target_id, s.angle_x_rad, s.angle_y_rad) == (3, f32(ax), f32(ay))
    assert s.distance_m == f32(4.5)
    assert s.position_valid and s.orientation_valid
    assert s.p_BD_m == pytest.approx(p, abs=1e-5)
    assert abs(sum(a * b for a, b in zip(s.q_BD, q, strict=True))) == pytest.approx(1.0, abs=1e-6)


def test_landing_target_angles_only_and_unsupported_frames():
    m = codec.landing_target_msg(77, 0, 0.1, -0.2, 0.0, 0.1, 0.1, None, None)
    s = codec.landing_target_from(wire(m), 0, 0, 0)
    assert s is not None
    assert not s.position_valid and not s.orientation_valid and s.distance_m is None
    m = codec.landing_target_msg(77, 0, 0.1, -0.2, 3.0, 0.1, 0.1, (1.0, 2.0, -3.0), None)
    m.frame = mavlink.MAV_FRAME_LOCAL_NED  # about the autopilot's EKF origin: not ours
    s = codec.landing_target_from(wire(m), 0, 0, 0)
    assert s is not None and not s.position_valid and s.angle_x_rad == f32(0.1)
    m.angle_x = math.nan
    assert codec.landing_target_from(m, 0, 0, 0) is None


def test_landing_target_line_of_sight_matches_ardupilot_convention():
    """ArduPilot: los_FRD ∝ (−tan angle_y, tan angle_x, 1); a target ahead and right of nadir."""
    p_flu = (1.0, -0.5, -3.0)  # 1 m ahead, 0.5 m right, 3 m below
    frd = (1.0, 0.5, 3.0)
    ax, ay = math.atan2(frd[1], frd[2]), math.atan2(-frd[0], frd[2])
    m = codec.landing_target_msg(1, 0, ax, ay, 3.2, 0.1, 0.1, p_flu, None)
    los = (-math.tan(m.angle_y), math.tan(m.angle_x), 1.0)
    assert los == pytest.approx((frd[0] / frd[2], frd[1] / frd[2], 1.0), rel=1e-6)
    assert (m.x, m.y, m.z) == pytest.approx(frd)
