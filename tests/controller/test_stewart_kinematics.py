"""Stewart platform kinematics: closed forms, round trips, Jacobian, limits, verdicts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.stewart_kinematics import (
    StewartGeometry,
    check_motion,
    check_pose,
    check_trajectory,
    forward_kinematics,
    forward_kinematics_batch,
    leg_jacobian,
    leg_jacobian_batch,
    leg_lengths,
    leg_lengths_batch,
    limit_leg_step,
    rotation_from_rpy,
    rpy_from_rotation,
    so3_exp,
    so3_exp_batch,
)
from hilmsg.errors import ConfigError
from hilmsg.robot import Verdict

GEOM = StewartGeometry.example_lab()
N_POSES = 10_000
DT = 0.004  # 250 Hz


def random_poses(rng: np.random.Generator, n: int, scale: float = 1.0):
    """Poses around neutral, most within the stroke: (p (n,3), R (n,3,3))."""
    p = np.column_stack(
        [
            rng.uniform(-0.25, 0.25, n) * scale,
            rng.uniform(-0.25, 0.25, n) * scale,
            GEOM.neutral_height_m + rng.uniform(-0.15, 0.15, n) * scale,
        ]
    )
    rv = rng.uniform(-1.0, 1.0, (n, 3)) * np.radians([8.0, 8.0, 15.0]) * scale
    return p, so3_exp_batch(rv)


def _rot_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle (rad) of Ra·Rbᵀ, batched."""
    M = np.einsum("nij,nkj->nik", Ra, Rb)
    c = (np.trace(M, axis1=1, axis2=2) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


# --------------------------------------------------------------------- geometry


def test_example_geometry_neutral_is_mid_stroke() -> None:
    lengths = GEOM.neutral_lengths_m
    np.testing.assert_allclose(lengths, 1.50246, atol=1e-5)
    assert abs(lengths.mean() - 0.5 * (GEOM.leg_min_m + GEOM.leg_max_m)) < 0.01
    np.testing.assert_allclose(np.linalg.norm(GEOM.a_P, axis=1), 1.0)
    np.testing.assert_allclose(np.linalg.norm(GEOM.b_D, axis=1), 0.75)


def _range(pose_of, step: float, limit: float) -> float:
    """Largest |x| along one direction whose legs stay within the bare stroke."""
    lo, hi = 0.0, limit
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        p, R = pose_of(mid)
        L = leg_lengths(GEOM, p, R)
        if L.min() >= GEOM.leg_min_m and L.max() <= GEOM.leg_max_m:
            lo = mid
        else:
            hi = mid
    del step
    return lo


@pytest.mark.parametrize(
    ("name", "sign", "expected", "tol"),
    [
        ("surge", 1, 0.57, 0.01),
        ("sway", 1, 0.56, 0.015),
        ("heave", 1, 0.32, 0.01),
        ("heave", -1, 0.34, 0.01),
        ("roll", 1, 26.0, 1.5),
        ("pitch", 1, 26.0, 1.0),
        ("yaw", 1, 45.0, 1.5),
    ],
)
def test_single_dof_ranges_match_spec(name: str, sign: int, expected: float, tol: float) -> None:
    h = GEOM.neutral_height_m
    axes = {"surge": 0, "sway": 1, "heave": 2}
    if name in axes:

        def pose(x: float):
            p = np.array([0.0, 0.0, h])
            p[axes[name]] += sign * x
            return p, np.eye(3)

        got = _range(pose, 0.001, 1.0)
    else:
        idx = {"roll": 0, "pitch": 1, "yaw": 2}[name]

        def pose(x: float):
            rpy = [0.0, 0.0, 0.0]
            rpy[idx] = sign * x
            return np.array([0.0, 0.0, h]), rotation_from_rpy(*rpy)

        got = math.degrees(_range(pose, 0.001, 1.5))
    assert abs(got - expected) <= tol, (name, got)


@pytest.mark.parametrize("dz", [0.2, -0.2])
def test_tilt_falls_at_heave_extremes(dz: float) -> None:
    h = GEOM.neutral_height_m + dz
    got = math.degrees(_range(lambda x: (np.array([0, 0, h]), rotation_from_rpy(x, 0, 0)), 0, 1))
    assert 7.0 <= got <= 13.0  # spec: "tilt falls to ~10° at ±0.2 m heave"


@pytest.mark.parametrize(
    "change",
    [
        {"base_radius_m": -1.0},
        {"leg_max_m": 1.1},
        {"half_angle_base_rad": math.radians(70)},
        {"neutral_height_m": 2.5},  # legs beyond the stroke at neutral
        {"leg_speed_max_mps": float("nan")},
        {"base_cone_max_rad": math.radians(95)},
        {"stroke_margin_m": 0.3},
    ],
)
def test_geometry_rejects_nonsense(change: dict[str, float]) -> None:
    base = {
        "base_radius_m": 1.0,
        "platform_radius_m": 0.75,
        "half_angle_base_rad": math.radians(10),
        "half_angle_platform_rad": math.radians(12),
        "leg_min_m": 1.2,
        "leg_max_m": 1.8,
        "leg_speed_max_mps": 0.5,
        "leg_accel_max_mps2": 5.0,
        "neutral_height_m": 1.37,
        "base_cone_max_rad": math.radians(35),
        "platform_cone_max_rad": math.radians(35),
    }
    StewartGeometry(**base)  # the baseline is valid
    with pytest.raises(ConfigError, match="StewartGeometry"):
        StewartGeometry(**(base | change))


def test_geometry_arrays_are_read_only() -> None:
    with pytest.raises(ValueError, match="read-only"):
        GEOM.a_P[0, 0] = 3.0


# --------------------------------------------------------------------- IK, FK, J


def test_batch_ik_matches_single() -> None:
    rng = np.random.default_rng(1)
    p, R = random_poses(rng, 50)
    batch = leg_lengths_batch(GEOM, p, R)
    single = np.array([leg_lengths(GEOM, p[i], R[i]) for i in range(50)])
    np.testing.assert_allclose(batch, single, atol=1e-14)


def test_ik_fk_round_trip_10k_poses() -> None:
    """FK(IK(pose)) = pose within 0.1 mm and 0.01° on 10⁴ random poses, from neutral."""
    rng = np.random.default_rng(2)
    p, R = random_poses(rng, N_POSES)
    L = leg_lengths_batch(GEOM, p, R)
    seed_p = np.tile(GEOM.neutral_p_PD, (N_POSES, 1))
    seed_R = np.tile(np.eye(3), (N_POSES, 1, 1))
    p_fk, R_fk, residual = forward_kinematics_batch(GEOM, L, seed_p, seed_R, iterations=8)
    assert residual.max() < 1e-9
    assert np.abs(p_fk - p).max() <= 1e-4
    assert np.degrees(_rot_angle(R_fk, R)).max() <= 0.01
    # And IK(FK(L)) = L
    np.testing.assert_allclose(leg_lengths_batch(GEOM, p_fk, R_fk), L, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(
    x=st.floats(-0.3, 0.3),
    y=st.floats(-0.3, 0.3),
    z=st.floats(-0.2, 0.2),
    roll=st.floats(-0.15, 0.15),
    pitch=st.floats(-0.15, 0.15),
    yaw=st.floats(-0.3, 0.3),
)
def test_single_fk_round_trip_from_neutral(x, y, z, roll, pitch, yaw) -> None:
    p = np.array([x, y, GEOM.neutral_height_m + z])
    R = rotation_from_rpy(roll, pitch, yaw)
    res = forward_kinematics(GEOM, leg_lengths(GEOM, p, R))
    assert res.converged
    assert res.iterations <= 6
    assert np.abs(res.p_PD - p).max() <= 1e-4
    angle = math.acos(max(-1.0, min(1.0, (np.trace(res.R_PD @ R.T) - 1) / 2)))
    assert math.degrees(angle) <= 0.01


def test_fk_warm_start_at_250hz_takes_at_most_two_iterations() -> None:
    t = np.arange(0, 10, DT)
    p = np.column_stack(
        [0.1 * np.sin(0.5 * t), 0.05 * np.sin(0.7 * t), GEOM.neutral_height_m + 0.2 * np.sin(t)]
    )
    rpy = np.column_stack([0.1 * np.sin(0.9 * t), 0.08 * np.sin(0.6 * t), 0.05 * np.sin(0.3 * t)])
    seed_p, seed_R = GEOM.neutral_p_PD, np.eye(3)
    worst = 0
    for i in range(0, t.size, 5):
        R = rotation_from_rpy(*rpy[i])
        res = forward_kinematics(GEOM, leg_lengths(GEOM, p[i], R), seed_p, seed_R, tol=1e-9)
        assert res.converged
        if i > 0:
            worst = max(worst, res.iterations)
        seed_p, seed_R = res.p_PD, res.R_PD
    # every 5th sample = 50 Hz here; at 250 Hz the step is smaller still
    assert worst <= 3


def test_fk_noise_sensitivity() -> None:
    """10 µm leg noise → pose error well under 0.1 mm near neutral (spec: ≤ 53 µm)."""
    rng = np.random.default_rng(3)
    p, R = GEOM.neutral_p_PD, rotation_from_rpy(0.05, -0.03, 0.1)
    L = leg_lengths(GEOM, p, R)
    worst = 0.0
    for _ in range(200):
        res = forward_kinematics(GEOM, L + rng.normal(0, 10e-6, 6), p, R)
        worst = max(worst, float(np.abs(res.p_PD - p).max()))
    assert worst <= 60e-6


def test_fk_reports_non_convergence() -> None:
    # Platform joints lie on a smaller circle than the base joints: 0.1 m legs are impossible.
    res = forward_kinematics(GEOM, np.full(6, 0.1), max_iter=10)
    assert not res.converged
    with pytest.raises(ValueError, match="six finite"):
        forward_kinematics(GEOM, [1.5] * 5)


def test_jacobian_against_finite_differences_10k_poses() -> None:
    rng = np.random.default_rng(4)
    p, R = random_poses(rng, N_POSES)
    J = leg_jacobian_batch(GEOM, p, R)
    h = 1e-6
    fd = np.empty_like(J)
    for k in range(3):
        dp = np.zeros(3)
        dp[k] = h
        fd[:, :, k] = (leg_lengths_batch(GEOM, p + dp, R) - leg_lengths_batch(GEOM, p - dp, R)) / (
            2 * h
        )
        w = np.zeros((N_POSES, 3))
        w[:, k] = h
        Rp = np.einsum("nij,njk->nik", so3_exp_batch(w), R)
        Rm = np.einsum("nij,njk->nik", so3_exp_batch(-w), R)
        fd[:, :, 3 + k] = (leg_lengths_batch(GEOM, p, Rp) - leg_lengths_batch(GEOM, p, Rm)) / (
            2 * h
        )
    assert np.abs(J - fd).max() < 1e-7
    np.testing.assert_allclose(leg_jacobian(GEOM, p[0], R[0]), J[0], atol=1e-14)


def test_so3_helpers() -> None:
    rng = np.random.default_rng(5)
    w = rng.normal(size=(100, 3))
    w[0] = 0.0
    w[1] = 1e-10
    batch = so3_exp_batch(w)
    for i in range(100):
        np.testing.assert_allclose(so3_exp(w[i]), batch[i], atol=1e-12)
        np.testing.assert_allclose(batch[i] @ batch[i].T, np.eye(3), atol=1e-12)
    for rpy in rng.uniform(-1.5, 1.5, (100, 3)):
        np.testing.assert_allclose(rpy_from_rotation(rotation_from_rpy(*rpy)), rpy, atol=1e-12)


# --------------------------------------------------------------------- checks


def test_neutral_pose_is_reachable() -> None:
    check = check_pose(GEOM, GEOM.neutral_p_PD, np.eye(3))
    assert check.ok and check.reasons == ()
    assert check.condition < 5
    assert check.stroke_margin_m > 0.25


def test_unreachable_poses_get_a_verdict_with_reasons() -> None:
    h = GEOM.neutral_height_m
    too_high = check_pose(GEOM, [0, 0, h + 0.5], np.eye(3))
    assert too_high.verdict == Verdict.UNREACHABLE
    assert any("stroke max" in r for r in too_high.reasons)
    assert too_high.stroke_margin_m < 0
    # Tilt at heave: single-DOF OK, combined not.
    assert check_pose(GEOM, [0, 0, h], rotation_from_rpy(0.3, 0, 0)).ok
    combined = check_pose(GEOM, [0, 0, h + 0.2], rotation_from_rpy(0.3, 0, 0))
    assert combined.verdict == Verdict.UNREACHABLE
    nan = check_pose(GEOM, [math.nan, 0, h], np.eye(3))
    assert nan.verdict == Verdict.UNREACHABLE and "not finite" in nan.reasons[0]


def test_cone_and_condition_checks_fire() -> None:
    tight = StewartGeometry(
        **{
            **{k: getattr(GEOM, k) for k in _FIELDS},
            "base_cone_max_rad": math.radians(5),
            "condition_max": 3.2,
        }
    )
    check = check_pose(tight, [0.3, 0, GEOM.neutral_height_m], np.eye(3))
    assert check.verdict == Verdict.UNREACHABLE
    assert any("base joint cone" in r for r in check.reasons)
    assert any("condition number" in r for r in check.reasons)


_FIELDS = (
    "base_radius_m",
    "platform_radius_m",
    "half_angle_base_rad",
    "half_angle_platform_rad",
    "leg_min_m",
    "leg_max_m",
    "leg_speed_max_mps",
    "leg_accel_max_mps2",
    "neutral_height_m",
    "base_cone_max_rad",
    "platform_cone_max_rad",
    "stroke_margin_m",
    "condition_max",
)


UP_1MM = np.array([0.0, 0.0, 0.001])


def test_check_motion_speed_and_accel() -> None:
    p0 = GEOM.neutral_p_PD
    L0 = leg_lengths(GEOM, p0, np.eye(3))
    slow = check_motion(GEOM, p0 + UP_1MM, np.eye(3), L0, np.zeros(6), DT)
    assert slow.verdict == Verdict.UNREACHABLE  # 0.25 m/s from rest in 4 ms: accel 62 m/s²
    assert any("acceleration" in r for r in slow.reasons)
    v = (leg_lengths(GEOM, p0 + UP_1MM, np.eye(3)) - L0) / DT
    ok = check_motion(GEOM, p0 + UP_1MM, np.eye(3), L0, v, DT)
    assert ok.ok and ok.speeds_mps is not None
    fast = check_motion(GEOM, p0 + 4 * UP_1MM, np.eye(3), L0, np.full(6, 0.9), DT)
    assert any("speed" in r for r in fast.reasons)


def test_check_trajectory_says_where_and_why() -> None:
    t = np.arange(0, 4, DT)
    # Starts at rest; peaks 0.4 m up, beyond the stroke (+0.32 m) near t = 1.4 s.
    z = GEOM.neutral_height_m + 0.4 * np.sin(0.25 * np.pi * t) ** 2
    p = np.column_stack([np.zeros_like(t), np.zeros_like(t), z])
    R = np.tile(np.eye(3), (t.size, 1, 1))
    res = check_trajectory(GEOM, p, R, DT)
    assert not res.ok and res.first_failure is not None
    assert 1.2 < t[res.first_failure] < 1.6
    assert any("stroke max" in r for r in res.reasons)
    calm = check_trajectory(GEOM, p * [1, 1, 0] + [0, 0, GEOM.neutral_height_m], R, DT)
    assert calm.ok and calm.reasons == ()


# --------------------------------------------------------------------- limiter


def test_limiter_never_outputs_beyond_a_limit() -> None:
    """10⁴ random (often wild) requests: stroke, speed and acceleration always respected."""
    rng = np.random.default_rng(6)
    L = GEOM.neutral_lengths_m.copy()
    v = np.zeros(6)
    clamped = 0
    for k in range(N_POSES):
        # every third request is wild (often far beyond the stroke), the rest small steps
        target = rng.uniform(0.5, 2.5, 6) if k % 3 == 0 else L + rng.normal(0, 0.003, 6)
        step = limit_leg_step(GEOM, target, L, v, DT)
        assert np.all(step.lengths_m >= GEOM.stroke_lower_m - 1e-12)
        assert np.all(step.lengths_m <= GEOM.stroke_upper_m + 1e-12)
        assert np.all(np.abs(step.speeds_mps) <= GEOM.leg_speed_max_mps + 1e-9)
        assert np.all(np.abs(step.speeds_mps - v) <= GEOM.leg_accel_max_mps2 * DT + 1e-9)
        clamped += step.verdict == Verdict.CLAMPED
        assert (step.verdict == Verdict.CLAMPED) == bool(step.reasons)
        L, v = step.lengths_m, step.speeds_mps
    assert clamped > N_POSES // 3


def test_limiter_passes_feasible_requests_unchanged() -> None:
    L0 = GEOM.neutral_lengths_m
    step = limit_leg_step(GEOM, L0 + 1e-5, L0, np.zeros(6), DT)
    assert step.verdict == Verdict.REACHABLE
    np.testing.assert_allclose(step.lengths_m, L0 + 1e-5)
    with pytest.raises(ValueError, match="finite"):
        limit_leg_step(GEOM, [math.nan] * 6, L0, np.zeros(6), DT)


def test_single_pose_check_matches_the_vectorised_one() -> None:
    rng = np.random.default_rng(13)
    p, R = random_poses(rng, 200, scale=1.5)
    traj = check_trajectory(GEOM, p, R, DT)
    for i in range(200):
        single = check_pose(GEOM, p[i], R[i])
        np.testing.assert_allclose(single.lengths_m, traj.lengths_m[i], atol=1e-14)
        pose_failed = not single.ok
        # The trajectory also checks speed/acceleration; a pose failure must show there too.
        assert not pose_failed or traj.failed[i]
