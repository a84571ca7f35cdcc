"""Reference planning: quintic boundary conditions, C² replanning, moving targets."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.planner import Quintic1D, QuinticPlanner, RelativeApproach, smoothstep5
from hilmsg.errors import ConfigError

f = st.floats(-50, 50)


@given(f, f, f, f, f, f, st.floats(0.5, 30))
def test_quintic_meets_both_boundaries(x0, v0, a0, x1, v1, a1, T):
    q = Quintic1D.solve(x0, v0, a0, x1, v1, a1, T)
    s0, s1 = q.eval(0.0), q.eval(T)
    assert np.allclose(s0[:3], (x0, v0, a0), atol=1e-7)
    assert np.allclose(s1[:3], (x1, v1, a1), atol=1e-6 * (1 + abs(x1) + abs(v1) + abs(a1)))


def test_minimum_jerk_peak_speed_and_accel():
    # The paper's 23 m leg in 15 s: peak speed 1.875·d/T, peak acceleration 5.774·d/T².
    q = Quintic1D.solve(0, 0, 0, 23.0, 0, 0, 15.0)
    ts = np.linspace(0, 15, 3001)
    v = [q.eval(t)[1] for t in ts]
    a = [q.eval(t)[2] for t in ts]
    assert max(v) == pytest.approx(1.875 * 23 / 15, rel=1e-4)
    assert max(a) == pytest.approx(5.7735 * 23 / 225, rel=1e-3)


def test_replanning_keeps_the_reference_c2_continuous():
    pl = QuinticPlanner(0.0, (0.0, 0.0, 2.0))
    pl.replan(0.0, (10.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 10.0)
    before = pl.eval(4.0)
    pl.replan(4.0, (11.0, 2.0, 1.0), (0.5, 0.0, 0.0), (0.0, 0.0, 0.0), 10.0)
    after = pl.eval(4.0)
    for b, a in zip(before, after, strict=True):
        assert np.allclose(b, a, atol=1e-9)
    end = pl.eval(10.0)
    assert np.allclose(end[0], (11.0, 2.0, 1.0)) and np.allclose(end[1], (0.5, 0.0, 0.0))


def test_relative_approach_ends_synchronised_with_a_moving_heaving_target():
    v = (0.3, 0.4, 0.0)
    ap = RelativeApproach(0.0, (-5.0, -20.0, 1.0), (-v[0], -v[1], 0.0), 15.0)

    def target(t):
        mean = ((5 + v[0] * t, 20 + v[1] * t, 1.0), v, (0.0, 0.0, 0.0))
        w = 1.0
        osc = (
            (0, 0, 0.1 * np.sin(w * t)),
            (0, 0, 0.1 * w * np.cos(w * t)),
            (0, 0, -0.1 * w * w * np.sin(w * t)),
        )
        return mean, osc

    p0, v0, _ = ap.eval(0.0, *target(0.0))
    assert np.allclose(p0, (0.0, 0.0, 2.0)) and np.allclose(v0, 0.0, atol=1e-12)
    for t in (15.0, 17.3, 20.0):
        (mp, mv, _ma), (hp, hv, ha) = target(t)
        p, vel, acc = ap.eval(t, *target(t))
        assert np.allclose(p, np.add(mp, hp), atol=1e-12)
        assert np.allclose(vel, np.add(mv, hv), atol=1e-12)
        assert np.allclose(acc, ha, atol=1e-12)


def test_relative_approach_reference_is_smooth():
    ap = RelativeApproach(0.0, (-2.6, -23.0, 0.79), (0, 0, 0), 15.0)
    ts = np.arange(0.0, 20.0, 0.004)
    acc = np.array([ap.eval(t, ((2.6, 23, 1.655), (0, 0, 0), (0, 0, 0)))[2] for t in ts])
    # No jumps: the jerk stays at the quintic's own bound, 60·d/T³ = 0.41 m/s³ here.
    assert np.max(np.abs(np.diff(acc, axis=0))) / 0.004 < 0.42


def test_smoothstep_ends():
    assert smoothstep5(0.0) == (0.0, 0.0, 0.0) and smoothstep5(1.0) == (1.0, 0.0, 0.0)
    assert smoothstep5(0.5)[0] == pytest.approx(0.5)


def test_zero_duration_is_refused():
    with pytest.raises(ConfigError):
        Quintic1D.solve(0, 0, 0, 1, 0, 0, 0.0)
