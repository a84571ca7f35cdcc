"""Scripted truth: closed-form derivatives, multirotor attitude, body rates, deck pose."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.mavlink.convert import q_from_axis_angle, q_mul, q_rotate
from hilmsg.errors import ConfigError
from sim_backends.flight_controller.truth import (
    GRAVITY_MPS2,
    SCENARIOS,
    DeckMotion,
    FigureEight,
    Hover,
    ScriptedTruth,
    StraightDescent,
    body_rate_from_attitudes,
    scripted,
)

PATHS = [
    Hover(sway_m=(0.3, 0.2, 0.1)),
    FigureEight(),
    StraightDescent(duration_s=5.0, delay_s=0.5),
]


@pytest.mark.parametrize("path", PATHS, ids=lambda p: type(p).__name__)
@given(t=st.floats(0.0, 30.0))
def test_path_derivatives_match_finite_differences(path, t):
    h = 1e-5
    _, v0, a0 = path.pva(t)
    pp, vp, _ = path.pva(t + h)
    pm, vm, _ = path.pva(t - h)
    for i in range(3):
        assert v0[i] == pytest.approx((pp[i] - pm[i]) / (2 * h), abs=1e-5)
        assert a0[i] == pytest.approx((vp[i] - vm[i]) / (2 * h), abs=1e-4)


def test_descent_ends_where_asked_and_holds():
    d = StraightDescent(start_m=(1.0, 2.0, 4.0), end_m=(0.0, 0.0, 1.0), duration_s=3.0, delay_s=1.0)
    assert d.pva(0.0) == ((1.0, 2.0, 4.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert d.pva(10.0) == ((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(ConfigError):
        StraightDescent(duration_s=0.0)


@given(t=st.floats(0.0, 40.0))
def test_attitude_tilts_the_thrust_axis_along_a_plus_g(t):
    truth = ScriptedTruth(FigureEight(), yaw_rad=0.4)
    x = truth.sample(t)
    a = x.a_WH_mps2
    thrust = (a[0], a[1], a[2] + GRAVITY_MPS2)
    n = math.sqrt(sum(c * c for c in thrust))
    z_b = q_rotate(x.q_WH, (0.0, 0.0, 1.0))
    assert z_b == pytest.approx(tuple(c / n for c in thrust), abs=1e-9)


def test_body_rate_from_attitudes_recovers_a_constant_rate():
    w = (0.3, -0.2, 0.5)
    dt = 1e-3
    n = math.sqrt(sum(c * c for c in w))
    q0 = q_from_axis_angle((1.0, 2.0, 3.0), 0.7)

    q1 = q_mul(q0, q_from_axis_angle(w, n * dt))
    assert body_rate_from_attitudes(q0, q1, dt) == pytest.approx(w, rel=1e-9)
    assert body_rate_from_attitudes(q0, q0, dt) == (0.0, 0.0, 0.0)


def test_level_truth_has_no_rates_and_hover_has_small_ones():
    level = ScriptedTruth(Hover(sway_m=(1.0, 0.0, 0.0)), tilt_with_acceleration=False)
    assert level.sample(1.0).omega_H_rad_s == (0.0, 0.0, 0.0)
    assert level.sample(1.0).q_WH == pytest.approx((1.0, 0.0, 0.0, 0.0))
    sway = scripted("hover")
    assert max(abs(c) for c in sway.sample(1.3).omega_H_rad_s) < 0.1


def test_deck_motion():
    deck = DeckMotion(p0_m=(1.0, 2.0, 0.5), heave_m=0.2, heave_period_s=8.0, drift_mps=(0.1, 0, 0))
    p, q = deck.pose(2.0)  # a quarter heave period
    assert p == pytest.approx((1.2, 2.0, 0.7))
    assert q == pytest.approx((1.0, 0.0, 0.0, 0.0))
    moving = DeckMotion.moving()
    _, q = moving.pose(2.5)  # roll at its peak after a quarter of 10 s
    assert q_rotate(q, (0.0, 1.0, 0.0))[2] == pytest.approx(math.sin(math.radians(3.0)), abs=0.01)
    with pytest.raises(ConfigError):
        DeckMotion(heave_period_s=0.0)


def test_scenarios():
    for name in SCENARIOS:
        x = scripted(name).sample(3.0)
        assert x.p_WH_m[2] > x.p_WD_m[2]
    with pytest.raises(ConfigError, match="unknown scenario"):
        scripted("loop")
