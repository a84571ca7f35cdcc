"""Sensor models: closed-form means, noise statistics, loss processes."""

import math
import random
import statistics

import pytest

from drivers.mavlink.codec import FrameContext
from drivers.mavlink.convert import isa_altitude_m, q_from_euler_zyx
from hilmsg.errors import ConfigError
from hilmsg.sensors import GpsFixType
from sim_backends.flight_controller.models import (
    BaroModel,
    BaroParams,
    CameraModel,
    CameraParams,
    GpsModel,
    GpsParams,
    ImuModel,
    ImuParams,
)
from sim_backends.flight_controller.truth import GRAVITY_MPS2, TruthState

LEVEL = (1.0, 0.0, 0.0, 0.0)


def state(p=(0.0, 0.0, 3.0), a=(0.0, 0.0, 0.0), q=LEVEL, w=(0.0, 0.0, 0.0), deck=(0.0, 0.0, 0.0)):
    return TruthState(p, (0.0, 0.0, 0.0), a, q, w, deck, LEVEL)


def test_imu_at_rest_reads_gravity_with_bias_and_density_noise():
    p = ImuParams(rate_hz=400.0, accel_bias_walk=0.0, gyro_bias_walk=0.0)
    imu = ImuModel(p, random.Random(1))
    samples = [imu.sample(state(), 1 / 400) for _ in range(4000)]
    az = [s[0][2] for s in samples]
    gx = [s[1][0] for s in samples]
    assert statistics.fmean(az) == pytest.approx(GRAVITY_MPS2 + imu.accel_bias_mps2[2], abs=3e-3)
    assert statistics.stdev(az) == pytest.approx(p.accel_noise_density * 20.0, rel=0.05)
    assert statistics.fmean(gx) == pytest.approx(imu.gyro_bias_rad_s[0], abs=3e-4)
    assert statistics.stdev(gx) == pytest.approx(p.gyro_noise_density * 20.0, rel=0.05)


def test_imu_specific_force_in_the_body_frame():
    quiet = ImuParams(accel_noise_density=0, gyro_noise_density=0, accel_bias_sigma_mps2=0,
                      gyro_bias_sigma_rad_s=0, accel_bias_walk=0, gyro_bias_walk=0)  # fmt: skip
    imu = ImuModel(quiet, random.Random(0))
    # Accelerating east at 2 m/s² while facing north (yaw 90° in W): east is the body's right.
    acc, gyr = imu.sample(
        state(a=(2.0, 0.0, 0.0), q=q_from_euler_zyx(0, 0, math.pi / 2), w=(0.1, 0, 0)), 0.0
    )
    assert acc == pytest.approx((0.0, -2.0, GRAVITY_MPS2), abs=1e-12)
    assert gyr == (0.1, 0.0, 0.0)
    # Free fall reads zero.
    acc, _ = imu.sample(state(a=(0.0, 0.0, -GRAVITY_MPS2)), 0.0)
    assert acc == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_gps_noise_dropouts_and_no_fix():
    p = GpsParams(sigma_h_m=2.0, sigma_v_m=3.0)
    gps = GpsModel(p, random.Random(4))
    xs = [gps.sample(state(p=(5.0, 0.0, 3.0)), k * 0.2, 0.2) for k in range(3000)]
    assert statistics.fmean(r.p_W_m[0] for r in xs) == pytest.approx(5.0, abs=0.15)
    assert statistics.stdev(r.p_W_m[0] for r in xs) == pytest.approx(2.0, rel=0.05)
    assert statistics.stdev(r.p_W_m[2] for r in xs) == pytest.approx(3.0, rel=0.05)
    gps.force_dropout(1000.0, 2.0)
    assert gps.sample(state(), 1001.0, 0.2).fix == GpsFixType.NO_FIX
    assert gps.sample(state(), 1002.5, 0.2).fix == GpsFixType.FIX_3D


def test_gps_random_dropouts_happen_at_the_configured_rate():
    p = GpsParams(dropout_rate_per_min=6.0, dropout_min_s=1.0, dropout_max_s=1.0)
    gps = GpsModel(p, random.Random(5))
    n = 5 * 60 * 60  # one hour at 5 Hz
    lost = sum(gps.sample(state(), k * 0.2, 0.2).fix == GpsFixType.NO_FIX for k in range(n))
    assert gps.dropouts == pytest.approx(360, rel=0.15)
    assert lost / n == pytest.approx(360 * 1.0 / 3600, rel=0.2)


def test_gps_gauss_markov_error_is_correlated_with_the_stationary_sigma():
    p = GpsParams(sigma_h_m=1.5, correlation_time_s=5.0)
    gps = GpsModel(p, random.Random(6))
    e = [gps.sample(state(p=(0.0, 0.0, 0.0)), k * 0.2, 0.2).p_W_m[0] for k in range(20000)]
    assert statistics.pstdev(e) == pytest.approx(1.5, rel=0.1)
    lag1 = statistics.correlation(e[:-1], e[1:])
    assert lag1 == pytest.approx(math.exp(-0.2 / 5.0), abs=0.02)


def test_baro_reads_height_plus_bias_with_its_noise():
    frame = FrameContext()
    p = BaroParams(bias_walk_m=0.0)
    baro = BaroModel(p, frame, random.Random(7))
    alts = []
    for _ in range(3000):
        pa, temp = baro.sample(state(p=(0.0, 0.0, 12.0)), 0.02)
        alts.append(isa_altitude_m(pa) - frame.baro_ref_altitude_m)
    assert statistics.fmean(alts) == pytest.approx(12.0 + baro.bias_m, abs=0.03)
    assert statistics.stdev(alts) == pytest.approx(0.3, rel=0.05)
    assert temp == p.temperature_c
    assert isa_altitude_m(
        baro.mean_pressure_pa(state(p=(0, 0, 12.0)))
    ) - frame.baro_ref_altitude_m == pytest.approx(12.0 + baro.bias_m)


def quiet_camera(**kw):
    base = {"pixel_noise_px": 0.0, "range_noise_at_1m_m": 0.0, "orientation_noise_at_1m_rad": 0.0,
            "burst_enter_p": 0.0, "blur_rate_rad_s": 1e9}  # fmt: skip
    base.update(kw)
    return CameraModel(CameraParams(**base), random.Random(8))


def test_pinhole_angles_follow_the_ardupilot_convention():
    """Marker ahead and right of nadir: angle_x > 0 (right), angle_y < 0 (toward the image top)."""
    cam = quiet_camera(p_HC_m=(0.0, 0.0, 0.0))
    fix = cam.capture(state(p=(0.0, 0.0, 3.0), deck=(1.0, -0.5, 0.0)), 0.0)
    assert fix is not None
    assert fix.angle_x_rad == pytest.approx(math.atan2(0.5, 3.0))
    assert fix.angle_y_rad == pytest.approx(math.atan2(-1.0, 3.0))
    assert fix.p_HD_m == pytest.approx((1.0, -0.5, -3.0))
    assert fix.distance_m == pytest.approx(math.sqrt(1 + 0.25 + 9))
    assert fix.size_x_rad == pytest.approx(0.4 / fix.distance_m)
    los_frd = (-math.tan(fix.angle_y_rad), math.tan(fix.angle_x_rad), 1.0)
    assert los_frd == pytest.approx((1.0 / 3.0, 0.5 / 3.0, 1.0))


def test_field_of_view_range_and_incidence_limits():
    cam = quiet_camera()
    assert cam.capture(state(deck=(10.0, 0.0, 0.0)), 0.0) is None
    assert cam.lost["fov"] == 1
    assert cam.capture(state(p=(0.0, 0.0, 20.0)), 0.0) is None
    assert cam.lost["range"] == 1
    assert cam.capture(state(p=(0.0, 0.0, -3.0)), 0.0) is None
    assert cam.lost["behind"] == 1
    tilted_deck = TruthState(
        (0.0, 0.0, 3.0),
        (0, 0, 0),
        (0, 0, 0),
        LEVEL,
        (0, 0, 0),
        (0.0, 0.0, 0.0),
        q_from_euler_zyx(math.radians(80), 0, 0),
    )
    assert cam.capture(tilted_deck, 0.0) is None
    assert cam.lost["incidence"] == 1


def test_position_noise_grows_with_the_square_of_range():
    def spread(height):
        cam = CameraModel(
            CameraParams(pixel_noise_px=0, burst_enter_p=0, blur_rate_rad_s=1e9, p_HC_m=(0, 0, 0)),
            random.Random(9),
        )
        xs = [cam.capture(state(p=(0.0, 0.0, height)), 0.0).p_HD_m[0] for _ in range(3000)]
        return statistics.stdev(xs)

    assert spread(1.0) == pytest.approx(0.004, rel=0.06)
    assert spread(3.0) / spread(1.0) == pytest.approx(9.0, rel=0.1)


def test_loss_bursts_have_the_configured_mean_length():
    cam = CameraModel(
        CameraParams(burst_enter_p=0.05, burst_exit_p=0.2, blur_rate_rad_s=1e9), random.Random(10)
    )
    seen = [cam.capture(state(), k / 30) is not None for k in range(30000)]
    bursts = []
    run = 0
    for s in seen:
        if not s:
            run += 1
        elif run:
            bursts.append(run)
            run = 0
    assert statistics.fmean(bursts) == pytest.approx(1 / 0.2, rel=0.1)
    # Stationary loss of a two-state chain: p_enter / (p_enter + p_exit).
    assert seen.count(False) / len(seen) == pytest.approx(0.05 / 0.25, rel=0.1)


def test_motion_blur_and_blackout():
    cam = quiet_camera(blur_rate_rad_s=1.0)
    lost = sum(cam.capture(state(w=(0.5, 0.0, 0.0)), 0.0) is None for _ in range(4000))
    assert lost / 4000 == pytest.approx(0.25, abs=0.03)
    cam = quiet_camera()
    cam.force_blackout(1.0, 0.5)
    assert cam.capture(state(), 1.2) is None and cam.lost["blackout"] == 1
    assert cam.capture(state(), 1.6) is not None


@pytest.mark.parametrize(
    ("cls", "kw"),
    [
        (ImuParams, {"rate_hz": 5.0}),
        (ImuParams, {"gyro_noise_density": -1.0}),
        (GpsParams, {"rate_hz": 100.0}),
        (GpsParams, {"dropout_min_s": 5.0, "dropout_max_s": 1.0}),
        (BaroParams, {"noise_sigma_m": math.nan}),
        (CameraParams, {"hfov_deg": 190.0}),
        (CameraParams, {"latency_min_s": 0.2, "latency_max_s": 0.1}),
        (CameraParams, {"burst_exit_p": 1.5}),
        (CameraParams, {"min_range_m": 5.0, "max_range_m": 1.0}),
    ],
)
def test_parameters_refuse_nonsense(cls, kw):
    with pytest.raises(ConfigError):
        cls(**kw)
