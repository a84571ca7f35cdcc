"""World → cell mapping, deck allocation and the whole-scenario check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.cell_mapping import (
    Allocation,
    CellMapping,
    allocate_deck,
    check_scenario,
    max_offset,
    max_offset_one,
    soft_saturate,
)
from controller.robot import RealTimeIk, RobotConfig, build_model
from controller.robot.se3 import inverse, make_pose, pose_xyz_rpy, rot_x, rotation_angle
from controller.stewart_kinematics import StewartGeometry, leg_lengths, rotation_from_rpy
from hilmsg.errors import ConfigError

GEOM = StewartGeometry.example_lab()
ROBOT = build_model(RobotConfig.paper_cell())
IK = RealTimeIk(ROBOT)
# Robot base at the cell origin, the track along x; the platform 6 m down the track and
# 2.6 m to the side in a pit, so that its deck (neutral) is at z = 0.27 m; the world's
# origin on the deck pad at neutral.
MAPPING = CellMapping(
    X_CW=pose_xyz_rpy(1.0, 2.6, 0.27),
    X_CR=np.eye(4),
    X_CP=pose_xyz_rpy(6.0, 2.6, 0.27 - GEOM.neutral_height_m),
)
DT = 0.004


def _scenario(duration_s: float = 12.0, heave_m: float = 0.1, roll_deg: float = 3.0):
    """Vehicle: level, from 5 m before the deck at 0.9 m down to 0.35 m above it (quintic).

    Deck at W (5, 0, 0) with heave and roll at 0.1 Hz, starting at rest.
    """
    t = np.arange(0.0, duration_s, DT)
    s = t / t[-1]
    h = 10 * s**3 - 15 * s**4 + 6 * s**5
    X_WB = np.tile(np.eye(4), (t.size, 1, 1))
    X_WB[:, 0, 3] = 5.0 * h
    X_WB[:, 2, 3] = 0.9 - 0.55 * h
    X_WB[:, :3, :3] = rotation_from_rpy(0.0, 0.0, 0.0)
    ramp = np.minimum(t / 4.0, 1.0) ** 2 * (3 - 2 * np.minimum(t / 4.0, 1.0))  # smooth start
    phase = 2 * math.pi * 0.1 * t
    X_WD = np.tile(np.eye(4), (t.size, 1, 1))
    X_WD[:, 0, 3] = 5.0
    X_WD[:, 2, 3] = heave_m * ramp * (1 - np.cos(phase))
    for i, r in enumerate(np.radians(roll_deg) * ramp * np.sin(phase)):
        X_WD[i, :3, :3] = rot_x(r)
    return t, X_WB, X_WD


def test_world_cell_round_trip_with_scale() -> None:
    m = CellMapping(X_CW=pose_xyz_rpy(1.0, -2.0, 0.5, 0.1, -0.2, 0.7), scale=0.25)
    rng = np.random.default_rng(1)
    X = np.stack(
        [pose_xyz_rpy(*rng.normal(size=3) * 10, *rng.uniform(-1, 1, 3)) for _ in range(50)]
    )
    back = m.cell_to_world(m.world_to_cell(X))
    np.testing.assert_allclose(back, X, atol=1e-12)
    # Lengths scale, angles do not.
    d_W = np.linalg.norm(X[1, :3, 3] - X[0, :3, 3])
    XC = m.world_to_cell(X)
    assert np.linalg.norm(XC[1, :3, 3] - XC[0, :3, 3]) == pytest.approx(0.25 * d_W)
    assert rotation_angle(XC[0, :3, :3], XC[1, :3, :3]) == pytest.approx(
        rotation_angle(X[0, :3, :3], X[1, :3, :3])
    )
    np.testing.assert_allclose(m.cell_to_world_position(XC[:, :3, 3]), X[:, :3, 3], atol=1e-12)
    v_W = rng.normal(size=(5, 3))
    v_C = 0.25 * v_W @ m.X_CW[:3, :3].T
    np.testing.assert_allclose(m.cell_to_world_velocity(v_C), v_W, atol=1e-12)
    np.testing.assert_allclose(m.cell_to_world_direction(v_W @ m.X_CW[:3, :3].T), v_W, atol=1e-12)
    assert m.froude_time_scale == pytest.approx(0.5)


def test_head_target_and_sensor_inverse() -> None:
    m = CellMapping(
        X_CW=pose_xyz_rpy(1.0, 2.6, 0.27),
        X_CR=pose_xyz_rpy(0.5, 0.0, 0.1, yaw=0.05),
        X_BH=pose_xyz_rpy(0.0, 0.0, -0.05),
    )
    X_WB = pose_xyz_rpy(2.0, 0.1, 0.6, 0.02, -0.03, 0.4)
    X_RH = m.head_target(X_WB)
    np.testing.assert_allclose(m.vehicle_from_head(X_RH), X_WB, atol=1e-12)
    np.testing.assert_allclose(m.X_CR @ X_RH, m.world_to_cell(X_WB) @ m.X_BH, atol=1e-12)
    X_PD = MAPPING.deck_target(pose_xyz_rpy(5.0, 0.0, 0.0))  # the deck pad at neutral
    np.testing.assert_allclose(X_PD[:3, 3], GEOM.neutral_p_PD, atol=1e-12)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"scale": 0.0},
        {"scale": float("nan")},
        {"X_CW": np.diag([1.0, 1.0, -1.0, 1.0])},
        {"X_CP": np.ones((3, 3))},
    ],
)
def test_mapping_rejects_nonsense(kwargs) -> None:
    with pytest.raises(ConfigError, match="CellMapping"):
        CellMapping(**kwargs)


def test_allocation_policies_keep_the_head_relative_to_the_deck() -> None:
    X_PD = make_pose(
        rotation_from_rpy(0.05, -0.03, 0.0), GEOM.neutral_p_PD + np.array([0.05, 0.0, 0.5])
    )
    plat = allocate_deck(GEOM, X_PD, Allocation.PLATFORM)
    np.testing.assert_allclose(plat.correction_P, np.eye(4), atol=1e-12)
    sat = allocate_deck(GEOM, X_PD, Allocation.SATURATE)
    assert 0.0 < sat.platform_share < 1.0
    L = leg_lengths(GEOM, sat.X_PD_platform[:3, 3], sat.X_PD_platform[:3, :3])
    assert L.max() <= GEOM.stroke_upper_m + 1e-9
    assert L.max() >= GEOM.stroke_upper_m - 0.03  # close to what fits (soft knee)
    att = allocate_deck(GEOM, X_PD, Allocation.ATTITUDE)
    assert att.X_PD_platform[2, 3] == pytest.approx(GEOM.neutral_height_m)
    np.testing.assert_allclose(att.X_PD_platform[:3, :3], X_PD[:3, :3])
    # The head keeps its pose in the deck frame: X_D'H' = X_DH.
    X_PH = make_pose(np.eye(3), GEOM.neutral_p_PD + np.array([0.1, 0.0, 1.0]))
    for share in (plat, sat, att):
        X_PH_cmd = share.correction_P @ X_PH
        np.testing.assert_allclose(
            inverse(share.X_PD_platform) @ X_PH_cmd, inverse(X_PD) @ X_PH, atol=1e-12
        )
    within = allocate_deck(GEOM, make_pose(None, GEOM.neutral_p_PD + np.array([0.0, 0.0, 0.1])))
    assert within.platform_share == 1.0
    with pytest.raises(ConfigError, match="knee"):
        allocate_deck(GEOM, X_PD, knee=1.0)


def test_soft_saturation_is_smooth_and_bounded() -> None:
    x = np.linspace(0.0, 3.0, 30001)
    y = np.array([soft_saturate(v, 1.0, 0.8) for v in x])
    assert np.all(y <= 1.0) and np.all(np.diff(y) >= 0)
    np.testing.assert_array_equal(y[x <= 0.8], x[x <= 0.8])
    d2 = np.diff(y, 2) / (x[1] - x[0]) ** 2
    assert np.abs(d2).max() < 5.0  # bounded curvature: no acceleration step
    assert soft_saturate(1.0, 0.0, 0.8) == 0.0


def test_feasible_scenario_passes() -> None:
    t, X_WB, X_WD = _scenario()
    res = check_scenario(MAPPING, IK, GEOM, t, X_WB, X_WD)
    assert res.ok, res.summary()
    assert res.q_robot.shape == (t.size, 7)
    assert res.max_robot_error_m <= 1e-6
    assert np.all(res.platform_share == 1.0)
    assert "reachable" in res.summary()


def test_heave_beyond_the_platform_fails_on_platform_only_and_passes_when_shared() -> None:
    t, X_WB, X_WD = _scenario(heave_m=0.25)  # peak 0.5 m: beyond +0.32 m
    alone = check_scenario(MAPPING, IK, GEOM, t, X_WB, X_WD, policy=Allocation.PLATFORM)
    assert not alone.ok
    (fail,) = alone.failures
    assert fail.device == "platform"
    assert 2.0 < fail.t_s < 5.0
    assert any("stroke max" in r for r in fail.reasons)
    assert f"t = {fail.t_s:.3f} s" in alone.summary()
    shared = check_scenario(MAPPING, IK, GEOM, t, X_WB, X_WD, policy=Allocation.SATURATE)
    assert shared.ok, shared.summary()
    assert shared.platform_share.min() < 1.0
    attitude = check_scenario(MAPPING, IK, GEOM, t, X_WB, X_WD, policy=Allocation.ATTITUDE)
    assert attitude.ok, attitude.summary()


def test_robot_out_of_reach_says_when_and_why() -> None:
    t, X_WB, X_WD = _scenario()
    X_WB = X_WB.copy()
    X_WB[:, 1, 3] = np.where(t > 6.0, 3.0 * np.minimum((t - 6.0) / 3.0, 1.0), 0.0)  # sideways
    res = check_scenario(MAPPING, IK, GEOM, t, X_WB, X_WD)
    assert not res.ok
    robot = [f for f in res.failures if f.device == "robot"]
    assert robot and 6.0 < robot[0].t_s < 9.0
    assert robot[0].reasons


def test_scenario_input_validation() -> None:
    t, X_WB, X_WD = _scenario(duration_s=1.0)
    with pytest.raises(ConfigError, match="uniformly"):
        check_scenario(MAPPING, IK, GEOM, t**1.5, X_WB, X_WD)
    with pytest.raises(ConfigError, match=r"\(N, 4, 4\)"):
        check_scenario(MAPPING, IK, GEOM, t, X_WB[:, :3], X_WD)
    bad = X_WB.copy()
    bad[10, 0, 3] = np.nan
    with pytest.raises(ConfigError, match="not finite"):
        check_scenario(MAPPING, IK, GEOM, t, bad, X_WD)


def test_max_offset_matches_the_heave_range() -> None:
    up = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    got = max_offset(GEOM, up, np.stack([np.eye(3)] * 2))
    # Bare stroke gives +0.32/−0.34 m; the 5 mm stroke margin and the conservative
    # smooth maximum take a little off.
    assert 0.29 < got[0] < 0.32
    assert 0.31 < got[1] < 0.34
    too_tilted = max_offset(GEOM, up[:1], rotation_from_rpy(0.8, 0.0, 0.0)[None])
    assert too_tilted[0] == 0.0


def test_the_compiled_single_direction_max_offset_is_the_vectorised_one() -> None:
    """The loop's allocation uses the compiled one (µs a call): same search, same result."""
    rng = np.random.default_rng(7)
    for _ in range(300):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        R = rotation_from_rpy(*rng.uniform(-0.5, 0.5, 3))  # some do not fit at all: 0
        expected = float(max_offset(GEOM, u[None], R[None])[0])
        assert max_offset_one(GEOM, u, R) == pytest.approx(expected, abs=1e-12)
    assert max_offset_one(GEOM, np.array([0.0, 0.0, 1.0]), rotation_from_rpy(0.8, 0, 0)) == 0.0


def test_a_path_too_fast_for_the_robot_fails_where_the_loop_would_abort() -> None:
    # The same path in under a third of the time: faster than the joints and the track can
    # follow. The streamed head lags (CLAMPED) for seconds before the IK gives the path up
    # (UNREACHABLE); the loop would abort at the lag, by its tracking rule, and with
    # ``tracking`` the check fails there and says why.
    t, X_WB, X_WD = _scenario(heave_m=0.0, roll_deg=0.0)  # a still deck: only the robot
    fast = t / 3.5
    loose = check_scenario(MAPPING, IK, GEOM, fast, X_WB, X_WD, strict=False)
    (gave_up,) = loose.failures
    assert "unreachable" in gave_up.reasons[0]
    ruled = check_scenario(
        MAPPING, IK, GEOM, fast, X_WB, X_WD, strict=False, tracking=(0.05, 5.0, 0.25)
    )
    (fail,) = ruled.failures
    assert fail.device == "robot" and fail.t_s < gave_up.t_s - 0.25
    assert "falls behind the vehicle" in fail.reasons[0] and "0.25 s" in fail.reasons[0]
    # At its own pace the path is followed: the rule passes it.
    slow = check_scenario(
        MAPPING, IK, GEOM, t, X_WB, X_WD, strict=False, tracking=(0.05, 5.0, 0.25)
    )
    assert slow.ok, slow.summary()
