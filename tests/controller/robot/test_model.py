"""IRB 7600 parameter sets and models: Pinocchio vs OPW vs DH, zero pose, closed-form IK."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.robot import (
    VARIANTS,
    RobotConfig,
    TrackParams,
    branch_of,
    build_model,
    dh_fk,
    opw_fk,
    opw_ik,
    unwrap_to_limits,
    variant,
)
from controller.robot.se3 import (
    inverse,
    make_pose,
    pose_xyz_rpy,
    quat_from_rotation,
    rotation_from_quat,
    rotation_to_rpy,
    rpy_to_rotation,
)
from hilmsg.errors import ConfigError

N_CONSISTENCY = 2_000  # per variant: 5 variants → 10⁴ poses


@pytest.mark.parametrize("name", ["500/2.55", "400/2.55"])
def test_zero_pose_of_the_255_variants(name: str) -> None:
    m = build_model(RobotConfig(VARIANTS[name]))
    X = m.fk_flange(np.zeros(6))
    np.testing.assert_allclose(X[:3, 3], (1.716, 0.0, 2.020), atol=1e-12)
    np.testing.assert_allclose(X[:3, 2], (1.0, 0.0, 0.0), atol=1e-12)  # tool z along +x of R


@pytest.mark.parametrize("name", list(VARIANTS))
def test_pinocchio_opw_dh_agree(name: str) -> None:
    v = VARIANTS[name]
    m = build_model(RobotConfig(v))
    rng = np.random.default_rng(abs(hash(name)) % 2**32)
    q = rng.uniform(m.config.lower, m.config.upper, (N_CONSISTENCY, 6))
    worst = 0.0
    for qi in q:
        X = m.fk_flange(qi)
        worst = max(worst, np.abs(X - opw_fk(v.geometry, qi)).max())
        worst = max(worst, np.abs(X - dh_fk(v.geometry, qi)).max())
    assert worst <= 1e-9
    # Zero pose: x = a1 + c3 + c4, z = c1 + c2 − a2.
    g = v.geometry
    np.testing.assert_allclose(
        m.fk_flange(np.zeros(6))[:3, 3], (g.a1 + g.c3 + g.c4, 0.0, g.c1 + g.c2 - g.a2), atol=1e-12
    )


def test_opw_round_trip_10k_poses() -> None:
    """Every closed-form solution reproduces the pose; the original q is among them."""
    g = VARIANTS["150/3.5"].geometry
    rng = np.random.default_rng(7)
    lo, hi = np.array(VARIANTS["150/3.5"].lower_rad), np.array(VARIANTS["150/3.5"].upper_rad)
    found = 0
    worst = 0.0
    n = 10_000
    for i in range(n):
        q = rng.uniform(lo, hi)
        X = opw_fk(g, q)
        sols = opw_ik(g, X)
        valid = np.flatnonzero(~np.isnan(sols[:, 0]))
        assert valid.size >= 2
        # Every solution of every 10th pose; the two wrist solutions of the original's
        # arm branch for the others (cheap, and together they cover all eight branches).
        d = np.abs(np.mod(sols[valid] - q + math.pi, 2 * math.pi) - math.pi).max(axis=1)
        k0 = int(valid[int(np.argmin(d))])
        found += d.min() < 1e-8
        check = valid if i % 10 == 0 else (k0, k0 ^ 1)
        for k in check:
            worst = max(worst, float(np.abs(opw_fk(g, sols[k]) - X).max()))
            assert branch_of(g, sols[k]) == k
    assert found == n
    assert worst <= 1e-9


def test_opw_outside_workspace_has_no_solution() -> None:
    g = VARIANTS["500/2.55"].geometry
    sols = opw_ik(g, make_pose(None, (5.0, 0.0, 1.0)))
    assert np.isnan(sols).all()


def test_unwrap_picks_in_limit_value_nearest_reference() -> None:
    lo = np.radians([-180, -60, -180, -300, -100, -360])
    hi = np.radians([180, 85, 60, 300, 100, 360])
    q = np.radians([10, 0, 0, 170, 30, -170])
    ref = np.radians([10, 0, 0, -200, 30, 200])
    out = unwrap_to_limits(q, ref, lo, hi)
    assert out is not None
    np.testing.assert_allclose(np.degrees(out), [10, 0, 0, -190, 30, 190])
    # A3 = 100° has no in-limit equivalent.
    assert unwrap_to_limits(np.radians([0, 0, 100, 0, 0, 0]), np.zeros(6), lo, hi) is None


def test_track_model_moves_the_base_along_its_axis() -> None:
    cfg = RobotConfig(VARIANTS["500/2.55"], track=TrackParams(axis_R=(0.0, 1.0, 0.0)))
    m = build_model(cfg)
    assert m.nq == 7
    X0 = m.fk_flange(np.zeros(7))
    X1 = m.fk_flange(m.join(np.zeros(6), 2.5))
    np.testing.assert_allclose(X1[:3, 3] - X0[:3, 3], (0.0, 2.5, 0.0), atol=1e-12)
    arm, track = m.split(m.join(np.arange(6.0), 1.25))
    assert track == 1.25 and np.array_equal(arm, np.arange(6.0))


def test_tool_transform_is_applied() -> None:
    X_FH = pose_xyz_rpy(0.1, -0.05, 0.3, 0.2, -0.4, 1.0)
    m = build_model(RobotConfig(VARIANTS["500/2.55"], X_FH=X_FH))
    q = np.array([0.3, -0.2, 0.4, 1.0, 0.7, -2.0])
    np.testing.assert_allclose(m.fk_head(q), m.fk_flange(q) @ X_FH, atol=1e-12)


def test_jacobian_against_finite_differences_10k() -> None:
    """Head Jacobian (R-aligned) vs central differences of the FK, 10⁴ random in-limit q."""
    cfg = RobotConfig.paper_cell()
    m = build_model(cfg)
    rng = np.random.default_rng(8)
    h = 1e-6
    worst = 0.0
    for _ in range(10_000):
        q = rng.uniform(cfg.lower, cfg.upper)
        J = m.jacobian(q, local=False)
        k = rng.integers(0, 7)  # one column per pose keeps this fast and covers all
        dq = np.zeros(7)
        dq[k] = h
        Xp, Xm = m.fk_head(q + dq), m.fk_head(q - dq)
        v = (Xp[:3, 3] - Xm[:3, 3]) / (2 * h)
        dR = (Xp[:3, :3] - Xm[:3, :3]) / (2 * h) @ m.fk_head(q)[:3, :3].T
        w = np.array([dR[2, 1], dR[0, 2], dR[1, 0]])
        worst = max(worst, np.abs(J[:3, k] - v).max(), np.abs(J[3:, k] - w).max())
    assert worst < 1e-6


def test_variant_lookup_and_validation() -> None:
    assert variant("IRB 7600-150/3.5") is VARIANTS["150/3.5"]
    with pytest.raises(ConfigError, match=r"known: 500/2\.55"):
        variant("7600/9.9")
    v = VARIANTS["500/2.55"]
    assert v.speeds_verified and not VARIANTS["340/2.8"].speeds_verified
    np.testing.assert_allclose(np.degrees(v.speed_max_rad_s), (75, 50, 55, 100, 100, 160))
    np.testing.assert_allclose(
        np.array(v.accel_max_rad_s2) * v.accel_ramp_s, v.speed_max_rad_s, rtol=1e-12
    )


@pytest.mark.parametrize(
    "build",
    [
        lambda: TrackParams(travel_min_m=5.0, travel_max_m=1.0),
        lambda: TrackParams(speed_max_mps=0.0),
        lambda: TrackParams(axis_R=(1.0, 1.0, 0.0)),
        lambda: RobotConfig(VARIANTS["500/2.55"], X_FH=np.diag([1.0, 1.0, -1.0, 1.0])),
        lambda: RobotConfig(VARIANTS["500/2.55"], X_CB=np.full((4, 4), np.nan)),
        lambda: RobotConfig(VARIANTS["500/2.55"], joint_margin_rad=-0.1),
        lambda: RobotConfig(VARIANTS["500/2.55"], wrist_min_rad=math.radians(120)),
    ],
)
def test_configuration_rejects_nonsense(build) -> None:
    with pytest.raises(ConfigError):
        build()


def test_config_transforms_are_frozen_and_composed() -> None:
    cfg = RobotConfig(
        VARIANTS["500/2.55"], X_CB=pose_xyz_rpy(1.0, 2.0, 0.0, yaw=0.5), X_BR=pose_xyz_rpy(z=0.6)
    )
    np.testing.assert_allclose(cfg.X_CR, cfg.X_CB @ cfg.X_BR)
    with pytest.raises(ValueError, match="read-only"):
        cfg.X_CB[0, 0] = 2.0


def test_se3_helpers() -> None:
    rng = np.random.default_rng(9)
    for _ in range(200):
        rpy = rng.uniform(-1.5, 1.5, 3)
        R = rpy_to_rotation(*rpy)
        np.testing.assert_allclose(rotation_to_rpy(R), rpy, atol=1e-12)
        q = quat_from_rotation(R)
        assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
        np.testing.assert_allclose(rotation_from_quat(q), R, atol=1e-12)
        X = make_pose(R, rng.normal(size=3))
        np.testing.assert_allclose(X @ inverse(X), np.eye(4), atol=1e-12)
    for R in (np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])):
        np.testing.assert_allclose(rotation_from_quat(quat_from_rotation(R)), R, atol=1e-12)
