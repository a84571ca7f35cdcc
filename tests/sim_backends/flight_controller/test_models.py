"""The emulated head's sensors are the offline simulation's models (controller.sensor_models).

GIVEN equal parameters and generators drawing the same numbers, WHEN the emulator's model
and the controller's function see the same truth (the head H playing the body B), THEN
they give the same reading; the truth is adapted to the functions' arguments here by an
independent route (drivers.mavlink.convert's quaternion rotation, not controller.so3).
"""

import math
import statistics
from dataclasses import replace

import numpy as np
import pytest

from controller.sensor_models import (
    R_BC_DOWN,
    BaroModelParams,
    CameraModelParams,
    CameraState,
    GpsModelParams,
    GpsState,
    HeadingModelParams,
    ImuBias,
    ImuModelParams,
    Noise,
    baro_measure,
    camera_capture,
    camera_latency_s,
    gps_measure,
    heading_measure,
    imu_measure,
)
from drivers.mavlink.codec import FrameContext
from drivers.mavlink.convert import isa_altitude_m, q_conj, q_from_euler_zyx, q_rotate
from hilmsg.sensors import GpsFixType
from sim_backends.flight_controller.models import (
    Q_HC_DOWN,
    BaroModel,
    CameraModel,
    GpsModel,
    HeadingModel,
    ImuModel,
)
from sim_backends.flight_controller.truth import GRAVITY_MPS2, TruthState, scripted

LEVEL = (1.0, 0.0, 0.0, 0.0)
ZERO_BIAS = ImuBias((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def noise(seed=0):
    return Noise(np.random.default_rng(seed))


def state(p=(0.0, 0.0, 3.0), a=(0.0, 0.0, 0.0), q=LEVEL, w=(0.0, 0.0, 0.0), deck=(0.0, 0.0, 0.0)):
    return TruthState(p, (0.0, 0.0, 0.0), a, q, w, deck, LEVEL)


def flight(n, dt, path="figure8"):
    """n truth samples every dt of a scripted flight over a moving deck."""
    src = scripted(path)
    return [src.sample(k * dt) for k in range(n)]


# --- IMU ----------------------------------------------------------------------------------------


def test_imu_readings_are_imu_measure_of_the_head_s_specific_force():
    p = ImuModelParams()
    bias = ImuBias((0.01, -0.02, 0.03), (1e-3, 2e-3, -3e-3))
    imu = ImuModel(p, noise(5), bias)
    ref, ref_bias = noise(5), bias
    for s in flight(500, 1 / 250):
        f_W = (s.a_WH_mps2[0], s.a_WH_mps2[1], s.a_WH_mps2[2] + GRAVITY_MPS2)
        f_H = q_rotate(q_conj(s.q_WH), f_W)
        ref_bias, acc, gyr = imu_measure(p, ref_bias, f_H, s.omega_H_rad_s, 1 / 250, ref)
        got_acc, got_gyr = imu.sample(s, 1 / 250)
        assert got_acc == pytest.approx(acc, abs=1e-12)
        assert got_gyr == gyr
    assert imu.bias == ref_bias  # the walk followed the same draws


def test_imu_at_rest_reads_gravity_with_bias_and_density_noise():
    p = ImuModelParams(rate_hz=400.0, accel_bias_walk=0.0, gyro_bias_walk=0.0)
    imu = ImuModel(p, noise(1), ImuBias((0.0, 0.0, 0.04), (0.002, 0.0, 0.0)))
    samples = [imu.sample(state(), 1 / 400) for _ in range(4000)]
    az = [s[0][2] for s in samples]
    gx = [s[1][0] for s in samples]
    assert statistics.fmean(az) == pytest.approx(GRAVITY_MPS2 + 0.04, abs=3e-3)
    assert statistics.stdev(az) == pytest.approx(p.accel_noise_density * 20.0, rel=0.05)
    assert statistics.fmean(gx) == pytest.approx(0.002, abs=3e-4)
    assert statistics.stdev(gx) == pytest.approx(p.gyro_noise_density * 20.0, rel=0.05)


def test_imu_specific_force_in_the_head_frame():
    quiet = ImuModelParams(accel_noise_density=0, gyro_noise_density=0, accel_bias_walk=0,
                           gyro_bias_walk=0)  # fmt: skip
    imu = ImuModel(quiet, noise(), ZERO_BIAS)
    # Accelerating east at 2 m/s² while facing north (yaw 90° in W): east is the body's right.
    acc, gyr = imu.sample(
        state(a=(2.0, 0.0, 0.0), q=q_from_euler_zyx(0, 0, math.pi / 2), w=(0.1, 0, 0)), 0.0
    )
    assert acc == pytest.approx((0.0, -2.0, GRAVITY_MPS2), abs=1e-12)
    assert gyr == (0.1, 0.0, 0.0)
    acc, _ = imu.sample(state(a=(0.0, 0.0, -GRAVITY_MPS2)), 0.0)  # free fall reads zero
    assert acc == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_imu_interval_mean_acceleration_integrates_back_to_the_velocity():
    quiet = ImuModelParams(accel_noise_density=0, gyro_noise_density=0, accel_bias_walk=0,
                           gyro_bias_walk=0)  # fmt: skip
    imu = ImuModel(quiet, noise(), ZERO_BIAS, interval_mean_accel=True)
    v = [(0.0, 0.0, 0.0), (0.4, 0.0, 0.0), (0.4, 0.0, 0.0)]  # a step of velocity
    out = [imu.sample(TruthState((0, 0, 1), vk, (0, 0, 0), LEVEL, (0, 0, 0), (0, 0, 0), LEVEL),
                      0.004)[0] for vk in v]  # fmt: skip
    assert out[1][0] == pytest.approx(100.0) and out[2][0] == pytest.approx(0.0)


# --- GPS ----------------------------------------------------------------------------------------


def test_gps_readings_are_gps_measure_and_the_wire_fields():
    p = GpsModelParams(correlation_time_s=3.0, dropout_rate_per_min=30.0, outages=((4.0, 1.0),))
    gps = GpsModel(p, noise(4))
    ref, st = noise(4), GpsState()
    fixes = 0
    for k, s in enumerate(flight(100, 0.2)):
        st, r = gps_measure(p, st, k * 0.2, s.p_WH_m, s.v_WH_mps, 0.2, ref)
        got = gps.sample(s, k * 0.2, 0.2)
        if r.valid:
            fixes += 1
            assert (got.fix, got.p_W_m, got.v_W_mps) == (GpsFixType.FIX_3D, r.p_W_m, r.v_W_mps)
            assert (got.h_acc_m, got.v_acc_m, got.satellites) == (1.5, 3.0, 14)
        else:
            assert (got.fix, got.h_acc_m, got.satellites) == (GpsFixType.NO_FIX, 99.0, 3)
    assert 0 < fixes < 100  # both branches ran (the scripted outage at 4–5 s at least)
    assert gps.state == st


def test_gps_forced_dropout_is_no_fix_and_counted():
    gps = GpsModel(GpsModelParams(), noise(4))
    gps.force_dropout(1000.0, 2.0)
    assert gps.sample(state(), 1001.0, 0.2).fix == GpsFixType.NO_FIX
    assert gps.sample(state(), 1002.5, 0.2).fix == GpsFixType.FIX_3D
    assert gps.dropouts == 1


def test_gps_random_dropouts_are_counted():
    p = GpsModelParams(dropout_rate_per_min=6.0, dropout_min_s=1.0, dropout_max_s=1.0)
    gps = GpsModel(p, noise(5))
    n = 5 * 60 * 60  # one hour at 5 Hz
    lost = sum(gps.sample(state(), k * 0.2, 0.2).fix == GpsFixType.NO_FIX for k in range(n))
    assert gps.dropouts == pytest.approx(360, rel=0.15)
    assert lost == pytest.approx(gps.dropouts * 5, abs=gps.dropouts)  # 1 s = 5 samples each


# --- barometer ----------------------------------------------------------------------------------


def test_baro_pressure_decodes_to_baro_measure_s_altitude():
    frame = FrameContext()
    p = BaroModelParams()
    baro = BaroModel(p, frame, noise(7), 0.8)
    ref, bias = noise(7), 0.8
    for s in flight(200, 0.02):
        bias, alt, _ = baro_measure(p, bias, s.p_WH_m[2], 0.02, ref)
        pa, temp = baro.sample(s, 0.02)
        # What the driver decodes (drivers.mavlink.codec.baro_from_scaled_pressure).
        assert isa_altitude_m(pa) - frame.baro_ref_altitude_m == pytest.approx(alt, abs=1e-6)
        assert temp == p.temperature_c
    assert baro.bias_m == bias
    assert isa_altitude_m(
        baro.mean_pressure_pa(state(p=(0, 0, 12.0)))
    ) - frame.baro_ref_altitude_m == pytest.approx(12.0 + bias, abs=1e-6)


# --- attitude -----------------------------------------------------------------------------------


def test_attitude_is_heading_measure_with_its_yaw_bias():
    p = HeadingModelParams()
    head = HeadingModel(p, noise(3), 0.02)
    ref = noise(3)
    for s in flight(50, 0.1):
        assert head.sample(s) == heading_measure(p, 0.02, s.q_WH, ref)


# --- camera -------------------------------------------------------------------------------------


def test_the_camera_mounting_is_the_simulation_s():
    """Q_HC_DOWN (the emulator's LANDING_TARGET convention) is R_BC_DOWN as a quaternion."""
    for e in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)):
        col = (R_BC_DOWN[0] * e[0] + R_BC_DOWN[1] * e[1] + R_BC_DOWN[2] * e[2],
               R_BC_DOWN[3] * e[0] + R_BC_DOWN[4] * e[1] + R_BC_DOWN[5] * e[2],
               R_BC_DOWN[6] * e[0] + R_BC_DOWN[7] * e[1] + R_BC_DOWN[8] * e[2])  # fmt: skip
        assert q_rotate(Q_HC_DOWN, e) == pytest.approx(col, abs=1e-15)


def _deck_normal(q_WD):
    return q_rotate(q_WD, (0.0, 0.0, 1.0))


def test_camera_fixes_are_camera_capture_s_and_latency_camera_latency_s():
    p = CameraModelParams(frame_loss_enter_p=0.1, burst_rate_per_min=20.0, blur_rate_rad_s=1.0)
    cam = CameraModel(p, 0.4, noise(9))
    ref, st = noise(9), CameraState()
    seen = 0
    for k, s in enumerate(flight(600, 1 / 30)):
        t = k / 30
        st, fix, _why = camera_capture(p, st, t, s.p_WH_m, _mat(s.q_WH), s.q_WH, s.omega_H_rad_s,
                                      s.p_WD_m, _deck_normal(s.q_WD), s.q_WD, ref)  # fmt: skip
        got = cam.capture(s, t)
        if fix is None:
            assert got is None
            continue
        seen += 1
        assert got is not None
        assert (got.angle_x_rad, got.angle_y_rad) == pytest.approx(
            (fix.angle_x_rad, fix.angle_y_rad), abs=1e-12
        )
        assert got.p_HD_m == pytest.approx(fix.p_BD_m, abs=1e-12)
        assert got.q_HD == pytest.approx(fix.q_BD, abs=1e-12)
        assert got.distance_m == pytest.approx(fix.distance_m, abs=1e-12)
        assert got.size_x_rad == got.size_y_rad == pytest.approx(0.4 / fix.distance_m)
        assert cam.latency_s() == camera_latency_s(p, ref)
    lost = sum(cam.lost.values())
    assert seen > 50 and lost > 50 and cam.frames == 600 and seen + lost == 600
    assert cam.state == st


def _mat(q):
    """R(q), row-major, built from the drivers' rotation (not controller.so3)."""
    cols = [q_rotate(q, e) for e in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))]
    return tuple(cols[j][i] for i in range(3) for j in range(3))


def quiet_camera(**kw):
    base = {"pixel_noise_px": 0.0, "range_noise_at_1m_m": 0.0, "orientation_noise_at_1m_rad": 0.0,
            "frame_loss_enter_p": 0.0, "blur_rate_rad_s": 0.0}  # fmt: skip
    base.update(kw)
    return CameraModel(CameraModelParams(**base), 0.4, noise(8))


def test_pinhole_angles_follow_the_ardupilot_convention():
    """Marker ahead and right of nadir: angle_x > 0 (right), angle_y < 0 (toward the image top)."""
    cam = quiet_camera(p_BC_m=(0.0, 0.0, 0.0))
    fix = cam.capture(state(p=(0.0, 0.0, 3.0), deck=(1.0, -0.5, 0.0)), 0.0)
    assert fix is not None
    assert fix.angle_x_rad == pytest.approx(math.atan2(0.5, 3.0))
    assert fix.angle_y_rad == pytest.approx(math.atan2(-1.0, 3.0))
    assert fix.p_HD_m == pytest.approx((1.0, -0.5, -3.0))
    assert fix.distance_m == pytest.approx(math.sqrt(1 + 0.25 + 9))
    assert fix.size_x_rad == pytest.approx(0.4 / fix.distance_m)
    los_frd = (-math.tan(fix.angle_y_rad), math.tan(fix.angle_x_rad), 1.0)
    assert los_frd == pytest.approx((1.0 / 3.0, 0.5 / 3.0, 1.0))


def test_the_camera_offset_is_in_the_head_s_axes():
    """The camera 5 cm below the head: the marker's position is still the head's."""
    cam = quiet_camera()
    fix = cam.capture(state(p=(0.0, 0.0, 3.0), deck=(1.0, -0.5, 0.0)), 0.0)
    assert fix is not None
    assert fix.p_HD_m == pytest.approx((1.0, -0.5, -3.0))
    assert fix.angle_x_rad == pytest.approx(math.atan2(0.5, 2.95))


def test_field_of_view_range_and_incidence_limits_are_counted():
    cam = quiet_camera()
    assert cam.capture(state(deck=(10.0, 0.0, 0.0)), 0.0) is None
    assert cam.lost["fov"] == 1
    assert cam.capture(state(p=(0.0, 0.0, 20.0)), 0.0) is None
    assert cam.lost["range"] == 1
    assert cam.capture(state(p=(0.0, 0.0, -3.0)), 0.0) is None
    assert cam.lost["behind"] == 1
    tilted = replace(state(), q_WD=q_from_euler_zyx(math.radians(80), 0, 0))
    assert cam.capture(tilted, 0.0) is None
    assert cam.lost["incidence"] == 1
    assert cam.frames == 4


def test_frame_losses_are_the_gilbert_elliott_chain_counted_as_frame():
    cam = quiet_camera(frame_loss_enter_p=0.05, frame_loss_exit_p=0.2)
    seen = [cam.capture(state(), k / 30) is not None for k in range(30000)]
    assert cam.lost["frame"] == seen.count(False)
    # Stationary loss of a two-state chain: p_enter / (p_enter + p_exit).
    assert seen.count(False) / len(seen) == pytest.approx(0.05 / 0.25, rel=0.1)


def test_an_injected_blackout_adds_to_the_scripted_ones():
    cam = quiet_camera(blackouts=((5.0, 1.0),))
    cam.force_blackout(1.0, 0.5)
    assert cam.capture(state(), 1.2) is None and cam.lost["blackout"] == 1
    assert cam.capture(state(), 1.6) is not None
    cam.force_blackout(2.0, 0.5)  # the first, over, is dropped; the scripted one stays
    assert cam.capture(state(), 2.2) is None and cam.capture(state(), 5.5) is None
    assert cam.lost["blackout"] == 3
    assert cam.capture(state(), 6.5) is not None
