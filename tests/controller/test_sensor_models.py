"""Offline sensor models: noise statistics, field of view, latency, dropout bursts, outages."""

import math

import numpy as np
import pytest

from controller.sensor_models import (
    CameraModelParams,
    CameraState,
    DeckReportParams,
    GpsModelParams,
    GpsState,
    ImuModelParams,
    Noise,
    camera_capture,
    deck_report_measure,
    gps_measure,
    imu_initial_bias,
    imu_measure,
    isa_pressure_pa,
    specific_force_B,
)
from controller.so3 import IDENTITY_Q, mat_from_euler
from hilmsg.errors import ConfigError

LEVEL = mat_from_euler(0.0, 0.0, 0.0)
UP = (0.0, 0.0, 1.0)


def test_imu_at_rest_measures_gravity_plus_its_bias_with_the_datasheet_noise():
    p = ImuModelParams(accel_bias_walk=0.0, gyro_bias_walk=0.0)
    noise = Noise(np.random.default_rng(0))
    bias = imu_initial_bias(p, noise)
    f = specific_force_B(LEVEL, (0.0, 0.0, 0.0))
    assert f == pytest.approx((0.0, 0.0, 9.80665))
    acc = np.array([imu_measure(p, bias, f, (0.0, 0.0, 0.0), 0.004, noise)[1] for _ in range(4000)])
    assert acc.mean(axis=0) == pytest.approx(np.add(f, bias.accel_B_mps2), abs=5e-4)
    assert acc.std(axis=0) == pytest.approx(
        [p.accel_noise_density * math.sqrt(p.rate_hz)] * 3, rel=0.06
    )


def test_gps_outage_and_noise():
    p = GpsModelParams(outages=((10.0, 5.0),))
    noise = Noise(np.random.default_rng(1))
    s = GpsState()
    errs = []
    for k in range(400):
        t = 0.2 * k
        s, r = gps_measure(p, s, t, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), 0.2, noise)
        assert r.valid == (not 10.0 <= t < 15.0)
        if r.valid:
            errs.append(np.subtract(r.p_W_m, (1.0, 2.0, 3.0)))
    e = np.array(errs)
    assert e[:, 0].std() == pytest.approx(1.5, rel=0.15)
    assert e[:, 2].std() == pytest.approx(3.0, rel=0.15)


def _capture(p, p_WB, R_WB=LEVEL, t=0.0, state=None, seed=0):
    noise = Noise(np.random.default_rng(seed))
    return camera_capture(
        p,
        state or CameraState(),
        t,
        p_WB,
        R_WB,
        IDENTITY_Q,
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 0.0),
        UP,
        IDENTITY_Q,
        noise,
    )


def test_camera_sees_the_marker_below_and_reports_it_in_body_axes():
    p = CameraModelParams(frame_loss_enter_p=0.0, blur_rate_rad_s=0.0)
    _, fix, why = _capture(p, (0.2, -0.1, 2.0))
    assert why == "" and fix is not None
    assert fix.p_BD_m == pytest.approx((-0.2, 0.1, -2.0), abs=0.05)
    assert fix.distance_m == pytest.approx(math.dist((0, 0, 0), (-0.2, 0.1, -2.0)), abs=0.05)


def test_camera_losses_have_their_reasons():
    p = CameraModelParams(frame_loss_enter_p=0.0, blur_rate_rad_s=0.0)
    assert _capture(p, (3.0, 0.0, 1.0))[2] == "fov"  # 72° off the axis
    assert _capture(p, (0.0, 0.0, 20.0))[2] == "range"
    assert _capture(p, (0.0, 0.0, -1.0))[2] == "behind"
    pb = CameraModelParams(frame_loss_enter_p=0.0, blur_rate_rad_s=0.0, blackouts=((0.0, 1.0),))
    assert _capture(pb, (0.0, 0.0, 2.0))[2] == "blackout"


def test_camera_range_noise_grows_with_the_square_of_the_range():
    p = CameraModelParams(frame_loss_enter_p=0.0, blur_rate_rad_s=0.0, pixel_noise_px=0.0)

    def spread(h):
        z = [_capture(p, (0.0, 0.0, h), seed=s)[1].p_BD_m[0] for s in range(300)]
        return float(np.std(z))

    near, far = spread(1.05), spread(4.05)
    assert far / near == pytest.approx((4.0 / 1.0) ** 2, rel=0.3)


def test_dropout_bursts_last_at_most_their_maximum():
    p = CameraModelParams(burst_rate_per_min=30.0, burst_min_s=0.3, burst_max_s=2.0)
    noise = Noise(np.random.default_rng(4))
    s = CameraState()
    lengths, start = [], None
    for k in range(30 * 600):
        t = k / 30.0
        s, _fix, why = camera_capture(
            p,
            s,
            t,
            (0.0, 0.0, 2.0),
            LEVEL,
            IDENTITY_Q,
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
            UP,
            IDENTITY_Q,
            noise,
        )
        if why == "burst" and start is None:
            start = t
        elif why != "burst" and start is not None:
            lengths.append(t - start)
            start = None
    assert len(lengths) > 100
    assert max(lengths) <= 2.0 + 1.0 / 30.0 + 1e-9
    # Poisson arrivals at 30/min over the time not already in a burst.
    assert s.bursts == pytest.approx(30.0 / 60.0 * (600.0 - sum(lengths)), rel=0.2)


def test_deck_report_error_is_correlated_in_time():
    p = DeckReportParams(correlation_time_s=30.0)
    noise = Noise(np.random.default_rng(2))
    err = None
    series = []
    for _ in range(600):
        err, _, _ = deck_report_measure(p, err, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), noise)
        series.append(err[0])
    a = np.array(series)
    assert np.corrcoef(a[:-1], a[1:])[0, 1] > 0.9
    assert a.std() == pytest.approx(2.0, rel=0.5)


def test_isa_pressure_at_sea_level_and_1000_m():
    assert isa_pressure_pa(0.0) == pytest.approx(101325.0)
    assert isa_pressure_pa(1000.0) == pytest.approx(89874.6, rel=1e-4)


def test_parameters_reject_nonsense_with_the_field_name():
    with pytest.raises(ConfigError, match=r"imu\.rate_hz"):
        ImuModelParams(rate_hz=5.0)
    with pytest.raises(ConfigError, match="burst_min_s"):
        CameraModelParams(burst_min_s=3.0, burst_max_s=2.0)
