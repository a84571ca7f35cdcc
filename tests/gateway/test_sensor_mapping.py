"""Cell-frame samples mapped to the world are what the vehicle itself would measure."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.cell_mapping import CellMapping
from controller.stewart_kinematics import rotation_from_rpy
from gateway.sensor_mapping import (
    HeadOffset,
    OffsetHistory,
    SensorMapper,
    matrix_from_quat,
    quat_from_matrix,
)
from hilmsg.errors import ConfigError
from hilmsg.sensors import (
    AttitudeSample,
    BaroSample,
    GpsFix,
    GpsFixType,
    ImuSample,
    LandingTargetFix,
)

G = 9.80665
small = st.floats(-2.0, 2.0)
angle = st.floats(-0.6, 0.6)


def mapping(scale=0.3, yaw=-math.pi / 2):
    X = np.eye(4)
    X[:3, :3] = rotation_from_rpy(0.0, 0.0, yaw)
    X[:3, 3] = (1.6, -1.02, 0.8735)
    return CellMapping(X_CW=X, scale=scale)


@given(
    a_W=st.tuples(small, small, small),
    rpy=st.tuples(angle, angle, st.floats(-3.0, 3.0)),
    scale=st.floats(0.1, 2.0),
)
def test_imu_specific_force_maps_to_the_vehicles(a_W, rpy, scale):
    m = mapping(scale)
    R_WB = rotation_from_rpy(*rpy)
    R_CW = m.X_CW[:3, :3]
    R_CH = R_CW @ R_WB
    a_C = scale * (R_CW @ np.array(a_W))  # the cell reproduces the motion at scale s
    f_H = R_CH.T @ (a_C + np.array([0, 0, G]))  # what the head's IMU measures
    f_B_true = R_WB.T @ (np.array(a_W) + np.array([0, 0, G]))
    out = SensorMapper(m).imu(ImuSample(1, 1, 0, tuple(f_H), (0.1, 0.2, 0.3)), R_CH)
    assert np.allclose(out.accel_B_mps2, f_B_true, atol=1e-9)
    assert out.gyro_B_rad_s == (0.1, 0.2, 0.3)


@given(p_W=st.tuples(*[st.floats(-30, 30)] * 3), v_W=st.tuples(small, small, small))
def test_gps_and_baro_map_back_to_world(p_W, v_W):
    m = mapping()
    X = np.eye(4)
    X[:3, 3] = p_W
    p_C = m.world_to_cell(X)[:3, 3]
    v_C = m.scale * (m.X_CW[:3, :3] @ np.array(v_W))
    mapper = SensorMapper(m)
    gps = mapper.gps(GpsFix(1, 1, 0, GpsFixType.FIX_3D, tuple(p_C), tuple(v_C), 0.3, 0.6, 12))
    assert np.allclose(gps.p_W_m, p_W, atol=1e-9) and np.allclose(gps.v_W_mps, v_W, atol=1e-9)
    assert gps.h_acc_m == pytest.approx(1.0) and gps.v_acc_m == pytest.approx(2.0)
    baro = mapper.baro(BaroSample(1, 1, 0, 101000.0, float(p_C[2]), 15.0))
    assert baro.altitude_m == pytest.approx(p_W[2], abs=1e-9)


@given(rpy=st.tuples(angle, angle, st.floats(-3.0, 3.0)))
def test_attitude_maps_to_world(rpy):
    m = mapping()
    R_WB = rotation_from_rpy(*rpy)
    q_CH = quat_from_matrix(m.X_CW[:3, :3] @ R_WB)
    out = SensorMapper(m).attitude(AttitudeSample(1, 1, 0, q_CH, (0.0, 0.0, 0.0)))
    assert np.allclose(matrix_from_quat(out.q_WB), R_WB, atol=1e-9)


def test_camera_distance_and_position_scale_up_angles_do_not():
    fix = LandingTargetFix(1, 1, 0, 1, 0.1, -0.05, 0.6, (0.03, 0.0, -0.6), True)
    out = SensorMapper(mapping(0.3)).landing(fix)
    assert out.angle_x_rad == 0.1 and out.angle_y_rad == -0.05
    assert out.distance_m == pytest.approx(2.0)
    assert np.allclose(out.p_BD_m, (0.1, 0.0, -2.0))


def test_a_tilted_world_is_refused():
    X = np.eye(4)
    X[:3, :3] = rotation_from_rpy(0.1, 0.0, 0.0)
    with pytest.raises(ConfigError, match="z vertical"):
        SensorMapper(CellMapping(X_CW=X, scale=0.5))


def _quadratic(t):
    """An allocation offset in C: c0 + v·t + ½·a·t² (a smooth drift past the platform)."""
    c0, v, a = (
        np.array([0.1, -0.2, 0.03]),
        np.array([0.06, -0.08, 0.01]),
        np.array([0.2, 0.1, -0.3]),
    )
    return c0 + v * t + 0.5 * a * t * t, v + a * t, a


def test_offset_history_interpolates_the_offset_with_its_speed_and_acceleration():
    h = OffsetHistory()
    assert np.all(h.at(123).p == 0.0)  # nothing recorded: no offset
    period = 4_000_000
    for k in range(100):
        h.record(10**9 + k * period + (1_000_000 if k == 60 else 0), _quadratic(k * 0.004)[0])
    stamp = 10**9 + 50 * period + period // 2  # between two cycles
    off = h.at(stamp)
    p, v, a = _quadratic(50.5 * 0.004)
    assert np.allclose(off.p, p, atol=1e-5)
    assert np.allclose(off.v, v, atol=1e-3)
    assert np.allclose(off.a, a, atol=1e-6)
    newest = h.at(10**10)  # beyond the newest record: held, at rest
    assert np.allclose(newest.p, _quadratic(99 * 0.004)[0]) and np.all(newest.v == 0.0)


@given(p_W=st.tuples(*[st.floats(-30, 30)] * 3), v_W=st.tuples(small, small, small))
def test_the_allocation_offset_of_the_head_is_taken_off_gps_baro_and_imu(p_W, v_W):
    m = mapping()
    c, c_dot, c_ddot = _quadratic(3.0)
    X = np.eye(4)
    X[:3, 3] = p_W
    p_C = m.world_to_cell(X)[:3, 3] + c  # the head: the vehicle's mapped pose, shifted by c
    v_C = m.scale * (m.X_CW[:3, :3] @ np.array(v_W)) + c_dot
    off = HeadOffset(c, c_dot, c_ddot)
    mapper = SensorMapper(m)
    gps = mapper.gps(GpsFix(1, 1, 0, GpsFixType.FIX_3D, tuple(p_C), tuple(v_C), 0.3, 0.6, 12), off)
    assert np.allclose(gps.p_W_m, p_W, atol=1e-9) and np.allclose(gps.v_W_mps, v_W, atol=1e-9)
    baro = mapper.baro(BaroSample(1, 1, 0, 101000.0, float(p_C[2]), 15.0), off)
    assert baro.altitude_m == pytest.approx(p_W[2], abs=1e-9)
    R_WB = rotation_from_rpy(0.1, -0.2, 0.5)
    R_CH = m.X_CW[:3, :3] @ R_WB
    a_W = np.array([0.4, -0.3, 0.2])
    a_C = m.scale * (m.X_CW[:3, :3] @ a_W) + c_ddot
    f_H = R_CH.T @ (a_C + np.array([0, 0, G]))
    out = mapper.imu(ImuSample(1, 1, 0, tuple(f_H), (0.0, 0.0, 0.0)), R_CH, off)
    assert np.allclose(out.accel_B_mps2, R_WB.T @ (a_W + np.array([0, 0, G])), atol=1e-9)
