"""The compiled FK and pose figures against the reference functions they replace."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.stewart_fast import FastGeometry
from controller.stewart_kinematics import (
    StewartGeometry,
    check_pose,
    forward_kinematics,
    leg_lengths,
    rotation_from_rpy,
)
from drivers.stewart.safety import SafetyParams, TargetChecker
from hilmsg.stewart import StewartCommand, StewartLegTarget

GEOM = StewartGeometry.example_lab()
FAST = FastGeometry(GEOM)
FAST.warm_up()


def _pose(rng, spread_m, spread_rad):
    p = np.asarray(GEOM.neutral_p_PD) + rng.normal(0.0, spread_m, 3)
    return p, rotation_from_rpy(*rng.normal(0.0, spread_rad, 3))


@pytest.mark.parametrize("spread", [(0.01, 0.02), (0.05, 0.1), (0.15, 0.4)])
def test_fk_lands_where_the_reference_does_from_the_same_seed(spread):
    rng = np.random.default_rng(7)
    seed = (None, None)
    for _ in range(400):
        p, R = _pose(rng, *spread)
        lengths = tuple(float(v) for v in leg_lengths(GEOM, p, R))
        ref = forward_kinematics(GEOM, lengths, *seed)
        got = FAST.forward_kinematics(lengths, *seed)
        assert got.converged == ref.converged and got.iterations == ref.iterations
        if ref.converged:
            assert np.abs(got.p_PD - ref.p_PD).max() < 1e-12
            assert np.abs(got.R_PD - ref.R_PD).max() < 1e-12
            seed = (ref.p_PD, ref.R_PD)
        else:
            seed = (None, None)


def test_fk_refuses_non_finite_lengths_as_the_reference_does():
    bad = (math.nan, *[1.3] * 5)
    with pytest.raises(ValueError, match="six finite"):
        forward_kinematics(GEOM, bad)
    with pytest.raises(ValueError, match="six finite"):
        FAST.forward_kinematics(bad)


def test_a_pose_passes_only_inside_every_limit_of_check_pose():
    # Poses from well inside to far beyond the cones, the stroke and the conditioning: the
    # compiled figures never pass one that check_pose refuses, and pass nearly all it accepts.
    rng = np.random.default_rng(11)
    accepted = passed = 0
    for spread in ((0.02, 0.05), (0.1, 0.25), (0.3, 0.6)):
        for _ in range(500):
            p, R = _pose(rng, *spread)
            ref = check_pose(GEOM, p, R).ok
            fast = FAST.pose_passes(p, R)
            assert not (fast and not ref)
            accepted += ref
            passed += fast
    assert accepted > 300 and passed >= 0.99 * accepted


def _targets(rng, n, spread):
    out = []
    for i in range(n):
        p, R = _pose(rng, *spread)
        lengths = tuple(float(v) for v in leg_lengths(GEOM, p, R))
        # 0.2 s apart: beyond the checker's speed comparison, so the geometry decides.
        stamp = i * 200_000_000 + 1
        out.append(StewartLegTarget(stamp, i, lengths, (0.0,) * 6, StewartCommand.ENGAGE))  # type: ignore[arg-type]
    return out


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([(0.005, 0.01), (0.08, 0.2), (0.3, 0.6)]))
def test_the_target_checker_gives_the_same_verdicts_and_reasons_with_the_compiled_path(
    seed, spread
):
    rng = np.random.default_rng(seed)
    params = SafetyParams()
    ref, fast = TargetChecker(params), TargetChecker(params, FAST)
    verdicts = []
    for t in _targets(rng, 60, spread):
        a, b = ref.check(t), fast.check(t)
        assert a == b
        assert (ref._seed_p is None) == (fast._seed_p is None)
        verdicts.append(a.ok)
    if spread[0] < 0.01:
        assert all(verdicts)  # a small deck motion: every pose reachable
