"""EGM's motion law against closed forms (no sockets, no clock)."""

import math

import pytest

from drivers.abb_egm.limits import JointLimits
from hilmsg.errors import ConfigError
from sim_backends.abb_robot.model import JointLaw, MotionParams, PoseLaw, ramp_factor

T = 0.004
Z7 = (0.0,) * 7


def law(**kw):
    params = {
        "max_speed_deviation_rad_s": 100.0, "max_speed_deviation_mps": 100.0,
        "lp_filter_hz": 1e6,
    } | kw  # fmt: skip
    return JointLaw(MotionParams(**params), JointLimits(track_min_m=-10.0, track_max_m=10.0))


def run(lw, q, ref, n, v_ref=Z7, ramp=1.0):
    v = Z7
    for _ in range(n):
        q, v = lw.step(q, v, ref, v_ref, ramp, T)
    return q, v


def test_position_loop_is_first_order_with_gain_k():
    """Without filtering: e_k = e_0 (1 − k T)^k, k = PosCorrGain × position gain."""
    lw = law(pos_corr_gain=0.5, position_gain=8.0)
    ref = (0.1,) * 7
    q, _ = run(lw, Z7, ref, 50)
    k = 0.5 * 8.0
    assert q[0] == pytest.approx(0.1 * (1 - (1 - k * T) ** 50), rel=1e-9)


def test_the_low_pass_filter_lags_the_speed():
    lw = law(lp_filter_hz=20.0)
    _, v = lw.step(Z7, Z7, (0.1,) * 7, Z7, 1.0, T)
    alpha = 1 - math.exp(-2 * math.pi * 20.0 * T)
    assert v[0] == pytest.approx(alpha * 5.0 * 0.1)


def test_max_speed_deviation_clamps_the_speed_abb_default_is_1_deg_per_s():
    lw = JointLaw(MotionParams(lp_filter_hz=1e6))  # ABB's defaults otherwise
    q, v = run(lw, Z7, (0.5,) * 7, 250)  # one second towards a 29° error
    assert v[0] == pytest.approx(math.radians(1.0))
    assert q[0] == pytest.approx(math.radians(1.0), rel=1e-9)
    assert v[6] == pytest.approx(0.001)  # the track: 1 mm/s


def test_speed_reference_is_fed_forward():
    lw = law()
    q, _ = run(lw, Z7, Z7, 1, v_ref=(0.25,) * 7)
    assert q[0] == pytest.approx(0.25 * T)


def test_joint_limits_stop_the_axis():
    lw = law()
    upper = JointLimits().upper_rad[1]
    q, v = run(lw, Z7, (0.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0), 2000)
    assert q[1] == upper and v[1] == 0.0


def test_ramp_in_scales_the_motion():
    lw = law()
    assert run(lw, Z7, (0.1,) * 7, 10, ramp=0.0)[0] == Z7
    assert ramp_factor(0.25, 0.5) == 0.5 and ramp_factor(2.0, 0.5) == 1.0
    assert ramp_factor(0.1, 0.0) == 1.0


def test_convergence_window():
    lw = law()
    half = math.radians(0.5)
    assert lw.converged(Z7, (half * 0.99,) + (0.0,) * 6)
    assert not lw.converged(Z7, (half * 1.01,) + (0.0,) * 6)
    assert not lw.converged(Z7, (0.0,) * 6 + (0.0011,))  # track: ±1 mm


def test_pose_law_converges_in_position_and_orientation():
    params = MotionParams(
        max_speed_deviation_rad_s=10.0, max_speed_deviation_mps=10.0, lp_filter_hz=1e6
    )
    lw = PoseLaw(params)
    x = (1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    s = math.sin(0.25)
    ref = (1.1, 0.05, 0.9, math.cos(0.25), 0.0, 0.0, s, 1.05)  # 30° about z
    v = Z7
    for _ in range(2000):
        x, v = lw.step(x, v, ref, Z7, 1.0, T)
    assert x == pytest.approx(ref, abs=1e-6)
    assert math.fsum(c * c for c in x[3:7]) == pytest.approx(1.0)
    assert lw.converged(x, ref)


def test_parameters_are_validated():
    with pytest.raises(ConfigError, match="PosCorrGain"):
        MotionParams(pos_corr_gain=1.5)
    with pytest.raises(ConfigError):
        MotionParams(position_gain=25.0)
    with pytest.raises(ConfigError):
        MotionParams(comm_timeout_s=0.0)
