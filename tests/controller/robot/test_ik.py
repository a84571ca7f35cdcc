"""Real-time IK: round trips, limits, verdicts, unwrapping, branches, the track policy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.robot import (
    VARIANTS,
    A2A3Limit,
    IkOptions,
    IkState,
    RealTimeIk,
    RobotConfig,
    branch_of,
    build_model,
)
from controller.robot.se3 import make_pose, rot_x, rot_z, rotation_angle
from hilmsg.errors import ConfigError
from hilmsg.robot import Verdict

CFG = RobotConfig.paper_cell()
MODEL = build_model(CFG)
DT = 0.004


def head(p, yaw: float = math.pi) -> np.ndarray:
    """A level head (z up) at p (m, in R), heading yaw."""
    return make_pose(rot_z(yaw), p)


def _ik(**opts) -> RealTimeIk:
    return RealTimeIk(MODEL, IkOptions(**opts))


def _in_limits(q: np.ndarray) -> bool:
    return bool(np.all(q >= CFG.lower_margin - 1e-12) and np.all(q <= CFG.upper_margin + 1e-12))


def test_round_trip_10k_random_poses() -> None:
    """IK(FK(q)) reproduces the pose within 0.1 mm and 0.01°, from a 250 Hz warm start.

    Random in-limit q (branch bands respected), a previous command one cycle
    behind at a random feasible speed: the solve must land on the target.
    """
    ik = _ik()
    rng = np.random.default_rng(11)
    n = 10_000
    worst_p = worst_r = 0.0
    tested = 0
    while tested < n:
        branch = int(rng.integers(0, 8))
        lo, hi = ik._bounds[branch]
        q = rng.uniform(lo + 0.05, hi - 0.05)
        if branch_of(CFG.variant.geometry, q[1:]) != branch:
            continue  # the bands do not pin the shoulder; draw again
        tested += 1
        # One smooth cycle before: speed v, acceleration a' within half the limit.
        v = rng.uniform(-0.3, 0.3, 7) * CFG.speed_max
        acc = rng.uniform(-0.5, 0.5, 7) * CFG.accel_max
        state = IkState(q=q - v * DT - 0.5 * acc * DT**2, qd=v - acc * DT, branch=branch)
        X = MODEL.fk_head(q)
        state2, res = ik.step(state, X)
        assert res.verdict == Verdict.REACHABLE, res.reasons
        got = MODEL.fk_head(res.q)
        worst_p = max(worst_p, float(np.linalg.norm(got[:3, 3] - X[:3, 3])))
        worst_r = max(worst_r, rotation_angle(got[:3, :3], X[:3, :3]))
        assert state2.branch == branch
    assert worst_p <= 1e-4
    assert math.degrees(worst_r) <= 0.01


def test_paper_run_streams_reachable_within_limits() -> None:
    """The paper's robot run (§5) at 250 Hz: every cycle REACHABLE, track follows the policy."""
    ik = _ik()
    X0, X1 = head((10.337, 2.6046, 0.57105)), head((0.592, 2.6484, 0.0037))
    state = ik.seed(X0, reference=[10.3, math.pi / 2, 0.3, 0.3, 0.0, 1.0, 0.0])
    D = X1[:3, 3] - X0[:3, 3]
    T = 1.875 * np.linalg.norm(D) / 0.8  # quintic, peak track speed 0.8 m/s
    prev_qd = state.qd
    for k in range(int(T / DT) + 2):
        s = min(k * DT / T, 1.0)
        h = 10 * s**3 - 15 * s**4 + 6 * s**5
        state, res = ik.step(state, head(X0[:3, 3] + h * D))
        assert res.verdict == Verdict.REACHABLE, (k, res.reasons)
        assert _in_limits(res.q)
        assert np.all(np.abs(res.qd) <= CFG.speed_max + 1e-9)
        assert np.all(np.abs(res.qd - prev_qd) <= CFG.accel_max * DT + 1e-9)
        prev_qd = res.qd
    assert abs(res.track_m - 0.592) < 1e-3  # head abeam of the carriage at the end
    assert res.position_error_m <= 1e-6


def test_no_output_beyond_a_limit_under_wild_targets() -> None:
    """10⁴ cycles of jumps, unreachable and singular targets: every sent command is in limits."""
    ik = _ik()
    rng = np.random.default_rng(12)
    state = ik.seed(head((5.0, 2.6, 0.5)), reference=[5.0, math.pi / 2, 0.3, 0.3, 0.0, 1.0, 0.0])
    counts = {v: 0 for v in Verdict}
    prev_q, prev_qd = state.q, state.qd
    for k in range(10_000):
        kind = k % 4
        if kind == 0:  # far jump anywhere (often unreachable)
            X = make_pose(
                rot_x(rng.uniform(-3, 3)) @ rot_z(rng.uniform(-3, 3)), rng.uniform(-4, 16, 3)
            )
        elif kind == 1:  # a reachable-looking pose near the path
            X = head((rng.uniform(0, 12), rng.uniform(1.5, 3.2), rng.uniform(-0.2, 1.5)))
        else:  # small moves from the present pose
            X = MODEL.fk_head(state.q)
            X[:3, 3] += rng.normal(0, 0.01, 3)
        state, res = ik.step(state, X)
        counts[res.verdict] += 1
        if res.send:
            assert _in_limits(res.q)
            assert np.all(np.abs(res.qd) <= CFG.speed_max + 1e-9)
            assert np.all(np.abs(res.qd - prev_qd) <= CFG.accel_max * DT + 1e-9)
            np.testing.assert_allclose(res.q, prev_q + res.qd * DT, atol=1e-12)
            assert branch_of(CFG.variant.geometry, res.q[1:]) == state.branch
        else:  # a verdict, not a command: the state holds the last command, at rest
            np.testing.assert_array_equal(res.q, prev_q)
            assert res.reasons
        prev_q, prev_qd = state.q, state.qd
    assert counts[Verdict.UNREACHABLE] > 500
    assert counts[Verdict.CLAMPED] > 500


def test_unreachable_target_gets_a_verdict_with_distance() -> None:
    ik = _ik()
    state = ik.seed(head((5.0, 2.6, 0.5)), reference=[5.0, math.pi / 2, 0.3, 0.3, 0.0, 1.0, 0.0])
    far = head((5.0, 9.0, 0.5))  # 9 m to the side: beyond any reach
    state2, res = ik.step(state, far)
    assert res.verdict == Verdict.UNREACHABLE and not res.send
    assert "outside the workspace" in res.reasons[0]
    assert res.position_error_m > 5.0
    np.testing.assert_array_equal(state2.q, state.q)
    assert not state2.qd.any()
    _, nan_res = ik.step(state, np.full((4, 4), np.nan))
    assert nan_res.verdict == Verdict.UNREACHABLE and "not finite" in nan_res.reasons[0]


def test_jump_is_clamped_then_converges() -> None:
    """A reachable target 0.5 m away: CLAMPED (catching up within limits) until it arrives."""
    ik = _ik()
    ref = [5.0, math.pi / 2, 0.3, 0.3, 0.0, 1.0, 0.0]
    state = ik.seed(head((5.0, 2.6, 0.5)), reference=ref)
    target = head((5.5, 2.4, 0.8))
    verdicts = []
    for _ in range(1500):
        state, res = ik.step(state, target)
        verdicts.append(res.verdict)
        assert res.send
    assert verdicts[0] == Verdict.CLAMPED and verdicts[-1] == Verdict.REACHABLE
    assert (
        "speed/acceleration" in ik.step(ik.seed(head((5.0, 2.6, 0.5)), ref), target)[1].reasons[0]
    )
    assert res.position_error_m <= 1e-6


def test_recovers_after_sitting_at_a_joint_limit() -> None:
    """Target pushes A1 past its limit (held there, CLAMPED/UNREACHABLE), then comes back."""
    cfg = RobotConfig(VARIANTS["500/2.55"], X_FH=CFG.X_FH)
    m = build_model(cfg)
    ik = RealTimeIk(m)
    q0 = np.array([2.9, 0.2, 0.1, 0.0, 1.0, 0.0])
    state = ik.initial_state(q0)
    X_home = m.fk_head(q0)
    # Rotate the target about z of R towards and beyond A1 = 180°, then back.
    angles = np.concatenate([np.linspace(0, 0.5, 400), np.linspace(0.5, 0, 400), np.zeros(400)])
    Rz = [make_pose(rot_z(a)) for a in angles]
    sent_max = -math.inf
    held = 0
    for Xr in Rz:
        state, res = ik.step(state, Xr @ X_home)
        if res.send:
            sent_max = max(sent_max, res.q[0])
            assert res.q[0] <= cfg.upper_margin[0] + 1e-12
        else:
            held += 1
            assert "reconfiguration" in res.reasons[0] or "joint limit" in res.reasons[0]
    assert sent_max > cfg.upper_margin[0] - 0.01  # it went up to the limit
    assert held > 100  # and held while the target was beyond it
    assert res.verdict == Verdict.REACHABLE
    np.testing.assert_allclose(res.q, q0, atol=1e-5)


def test_a6_unwraps_and_never_jumps() -> None:
    """Spinning the head a full turn about its axis: A6 follows continuously past ±180°."""
    ik = _ik()
    p = (5.0, 2.6, 0.5)
    state = ik.seed(head(p), reference=[5.0, math.pi / 2, 0.3, 0.3, 0.0, 1.0, 0.0])
    a6_start = state.q[6]
    # Spin in the direction that keeps A6 inside ±360°.
    probe = ik.reach(head(p, yaw=math.pi + 0.01), branch=state.branch, reference=state.q)
    assert probe.q is not None
    direction = 1.0 if (probe.q[6] - a6_start) * np.sign(a6_start) < 0 else -1.0
    yaw = math.pi + direction * np.linspace(0.0, 2 * math.pi, 4000)
    prev = state.q.copy()
    reachable = 0
    for y in np.concatenate([yaw, np.full(500, yaw[-1])]):
        state, res = ik.step(state, head(p, yaw=y))
        assert res.send
        assert np.all(np.abs(res.q - prev) <= CFG.speed_max * DT + 1e-9)
        reachable += res.verdict == Verdict.REACHABLE
        prev = state.q.copy()
    assert reachable > 4000
    assert res.verdict == Verdict.REACHABLE
    # A full turn of the head = a full turn of A6 (A4 and A6 unwrapped, never re-wrapped).
    assert abs(abs(state.q[6] - a6_start) - 2 * math.pi) < 1e-3


def test_wrist_never_flips_through_a5_zero() -> None:
    """A target that would need A5 to cross 0 is held at the band: CLAMPED, same wrist sign."""
    cfg = RobotConfig(VARIANTS["500/2.55"])
    m = build_model(cfg)
    ik = RealTimeIk(m)
    q0 = np.array([0.0, 0.3, 0.0, 0.0, 0.4, 0.0])
    state = ik.initial_state(q0)
    signs = set()
    for a5 in np.linspace(0.4, -0.4, 800):
        X = m.fk_head(np.array([0.0, 0.3, 0.0, 0.0, a5, 0.0]))
        state, res = ik.step(state, X)
        if res.send:
            signs.add(bool(res.q[4] > 0))
            assert res.q[4] >= cfg.wrist_min_rad - 1e-12
    assert signs == {True}
    assert state.branch == branch_of(cfg.variant.geometry, q0)


def test_damping_grows_near_the_wrist_singularity() -> None:
    """With the band off, crossing A5 = 0 stays finite and smooth thanks to the damping."""
    cfg = RobotConfig(VARIANTS["500/2.55"], wrist_min_rad=0.0)
    m = build_model(cfg)
    ik = RealTimeIk(m)
    state = ik.initial_state(np.array([0.0, 0.3, 0.0, 0.0, 0.05, 0.0]))
    for a5 in np.linspace(0.05, 0.0, 100):
        X = m.fk_head(np.array([0.0, 0.3, 0.0, 0.3, a5, -0.3]))
        state, res = ik.step(state, X)
        assert res.send and np.all(np.isfinite(res.q))
        assert np.all(np.abs(res.qd) <= cfg.speed_max + 1e-9)


def test_track_weight_and_posture() -> None:
    """The track carries the long motion; a heavier track weight leaves more to the arm."""
    results = {}
    for w in (1.0, 50.0):
        ik = _ik(track_weight=w, posture_gain=0.0)
        state = ik.seed(head((5.0, 2.6, 0.5)), reference=[5.0, math.pi / 2, 0.3, 0.3, 0, 1.0, 0])
        for k in range(250):
            state, res = ik.step(state, head((5.0 + 0.4 * k / 250, 2.6, 0.5)))
        results[w] = res.track_m - 5.0
    assert results[1.0] > results[50.0]
    ik = _ik()
    assert ik.preferred_track(head((7.5, 2.6, 0.5))) == pytest.approx(7.5)
    assert ik.preferred_track(head((99.0, 2.6, 0.5))) == pytest.approx(CFG.upper_margin[0])


def test_a2a3_interdependent_limit_is_enforced() -> None:
    lim = A2A3Limit(k2=-1.0, k3=-1.0, bound_rad=math.radians(40))  # A2 + A3 ≥ −40°
    cfg = RobotConfig(VARIANTS["500/2.55"], a2a3_limits=(lim,))
    m = build_model(cfg)
    ik = RealTimeIk(m)
    q0 = np.array([0.0, -0.3, -0.3, 0.0, 0.5, 0.0])
    state = ik.initial_state(q0)
    bad = m.fk_head(np.array([0.0, -0.4, -0.5, 0.0, 0.5, 0.0]))
    for _ in range(200):
        state, res = ik.step(state, bad)
        if res.send:
            assert -res.q[1] - res.q[2] <= lim.bound_rad + 1e-9
    assert not ik.reach(bad).reachable


def test_options_and_state_validation() -> None:
    with pytest.raises(ConfigError, match="dt_s"):
        IkOptions(dt_s=0.0)
    with pytest.raises(ConfigError, match="max_iterations"):
        IkOptions(max_iterations=0)
    ik = _ik()
    with pytest.raises(ConfigError, match="7 finite"):
        ik.initial_state(np.zeros(6))
    with pytest.raises(ConfigError, match="beyond the joint limits"):
        ik.initial_state([20.0, 0, 0, 0, 0, 0, 0])
    with pytest.raises(ConfigError, match="cannot seed"):
        ik.seed(head((5.0, 9.0, 0.5)), reference=np.zeros(7))


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_reach_and_seed_find_every_pose_made_from_in_limit_joints(name: str) -> None:
    """Random in-limit joints and track (each branch's bands, A2/A3 coupling respected) →
    the head pose → ``reach(X, branch=b)`` finds a solution and ``seed`` seeds from it,
    for every variant: the track search does not miss a pose that a narrow stretch of
    track reaches (issue 15, point 3)."""
    from dataclasses import replace as dc_replace

    cfg = dc_replace(CFG, variant=VARIANTS[name])
    model = build_model(cfg)
    ik = RealTimeIk(model, IkOptions())
    rng = np.random.default_rng(15)
    tested = 0
    while tested < 60:
        branch = int(rng.integers(0, 8))
        lo, hi = ik._bounds[branch]
        q = rng.uniform(lo + 1e-3, hi - 1e-3)
        if branch_of(cfg.variant.geometry, q[1:]) != branch or not ik._a2a3_ok(q):
            continue
        tested += 1
        X = model.fk_head(q)
        check = ik.reach(X, branch=branch)
        assert check.reachable, (name, branch, q.tolist(), check.reason)
        # seed() from a reference far along the track still finds it.
        ref = q.copy()
        ref[0] = cfg.lower_margin[0] if q[0] > 0.5 * (lo[0] + hi[0]) else cfg.upper_margin[0]
        state = ik.seed(X, reference=ref, branch=branch)
        assert state.branch == branch
        got = model.fk_head(state.q)
        assert np.linalg.norm(got[:3, 3] - X[:3, 3]) < 1e-6
