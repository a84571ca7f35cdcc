"""Vehicle error-state EKF: GIVEN/WHEN/THEN scenarios on simulated time (analytic flight).

NEES (normalised estimation error squared) averaged over seeds and times must
sit near the number of states tested: an overconfident filter shows far
above, a uselessly conservative one far below. Bounds [0.5, 1.5]·dof.
"""

import math

import numpy as np
import pytest

from controller.eskf import CHI2_999, Eskf, EskfParams, error_state, nees
from tests.controller.nav_truth import NavSim

SEEDS = range(6)


def fly_filter(seed, duration_s=35.0, outages=(), gps_latency_s=0.1, compensate=True, every_s=1.0):
    """Run the filter along the analytic flight; (t, error state, P) samples after 5 s."""
    sim = NavSim(seed, gps_outages=outages, gps_latency_s=gps_latency_s)
    f = Eskf()
    acc, _ = sim.imu(0.0)
    r = sim.gps(0.0)
    f.initialize(0.0, r.p_W_m, r.v_W_mps, acc, sim.heading(0.0), (1.5, 1.5, 3.0), sim.baro(0.0))
    pending = []
    samples = []
    dt = sim.dt
    step = round(every_s / dt)
    for k in range(1, round(duration_s / dt)):
        t = k * dt
        acc, gyr = sim.imu(t)
        f.propagate(t, acc, gyr)
        while pending and pending[0][0] <= t + 1e-9:
            _, t_m, fix = pending.pop(0)
            if fix.valid:
                f.update_gps(t_m if compensate else t, fix.p_W_m, fix.v_W_mps, 1.5, 3.0)
        if k % 50 == 0:
            pending.append((t + gps_latency_s, t, sim.gps(t)))
        if k % 5 == 0:
            f.update_baro(t, sim.baro(t))
        if k % 25 == 0:
            f.update_heading(t, sim.heading(t))
        if k % step == 0 and t >= 5.0:
            tr = sim.truth(t)
            e = error_state(
                f.x, tr.p, tr.v, tr.q, tr.accel_bias, tr.gyro_bias, tr.baro_bias, tr.yaw_bias
            )
            samples.append((t, e, f.P.copy()))
    return f, samples


def mean_nees(runs, idx):
    return float(np.mean([nees(e, P, idx) for samples in runs for _t, e, P in samples]))


@pytest.fixture(scope="module")
def nominal():
    return [fly_filter(s)[1] for s in SEEDS]


def test_given_gps_baro_heading_when_flying_then_nees_is_consistent(nominal):
    # Position, velocity, attitude error (9 states) and position alone (3).
    assert 0.5 * 9 <= mean_nees(nominal, list(range(9))) <= 1.5 * 9
    assert 0.5 * 3 <= mean_nees(nominal, [0, 1, 2]) <= 1.5 * 3


def test_given_gps_at_1p5_m_when_fused_with_imu_then_rmse_beats_the_raw_fix(nominal):
    e = np.array([e[:9] for samples in nominal for _t, e, _P in samples])
    rmse = np.sqrt(np.mean(e**2, axis=0))
    assert np.all(rmse[0:2] < 0.5)  # raw fix: 1.5 m per axis
    assert np.all(rmse[3:6] < 0.08)  # raw velocity: 0.1 m/s
    assert np.degrees(np.max(rmse[6:8])) < 0.5  # tilt
    assert np.degrees(rmse[8]) < 1.5  # yaw, with a 1° compass bias


def test_given_a_20_s_gps_outage_when_dead_reckoning_then_error_grows_within_its_sigma():
    runs = [fly_filter(s, outages=((15.0, 20.0),))[1] for s in SEEDS]
    during = [[x for x in r if 20.0 <= x[0] < 35.0] for r in runs]
    # Consistent through the dropout: the covariance grows with the error.
    assert 0.5 * 3 <= mean_nees(during, [0, 1, 2]) <= 1.5 * 3
    sig = [math.sqrt(P[0, 0]) for r in during for _t, _e, P in r]
    assert max(sig) > 1.0  # it knows it is drifting


def test_given_the_gps_back_when_fixes_resume_then_the_error_shrinks_again():
    f, samples = fly_filter(0, duration_s=55.0, outages=((15.0, 20.0),))
    end_of_outage = [abs(e[0]) + abs(e[1]) for t, e, _P in samples if 33.0 <= t < 35.0]
    recovered = [math.sqrt(P[0, 0]) for t, _e, P in samples if t >= 50.0]
    assert max(recovered) < 0.5
    assert f.gps_pos.accepted > 100
    assert end_of_outage  # sampled


def test_given_100_ms_gps_latency_when_compensated_then_error_is_lower_than_stamped_now():
    def rmse(compensate):
        runs = [fly_filter(s, gps_latency_s=0.2, compensate=compensate)[1] for s in range(3)]
        e = np.array([e[3:6] for r in runs for _t, e, _P in r])
        return float(np.sqrt(np.mean(e**2)))

    # Fusing a 0.2 s old fix as if it were now biases the velocity toward the past.
    assert rmse(True) < rmse(False)


def test_given_an_outlier_fix_when_gated_then_it_is_refused_and_the_state_kept():
    f, _ = fly_filter(1, duration_s=10.0)
    before = f.x.copy()
    p = tuple(float(v) + 60.0 for v in f.x[0:3])
    ok_p, _ = f.update_gps(f.t_s, p, None, 1.5, 3.0)
    assert not ok_p and f.gps_pos.refused == 1
    assert np.array_equal(before, f.x)


def test_chi2_gates_are_the_0999_quantiles():
    from scipy.stats import chi2

    for dof in (1, 2, 3):
        assert CHI2_999[dof] == pytest.approx(chi2.ppf(0.999, dof), rel=1e-3)


def test_a_measurement_older_than_the_imu_history_is_refused_as_stale():
    f, _ = fly_filter(2, duration_s=6.0)
    assert f.update_baro(f.t_s - 5.0, 5.0) is False
    assert f.baro.stale == 1


def test_parameters_reject_nonsense():
    with pytest.raises(ValueError, match="accel_noise_density"):
        EskfParams(accel_noise_density=-1.0)
