"""The compiled IK solve against the Pinocchio reference: kinematics, log6, whole solves."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest

from controller.robot import (
    VARIANTS,
    IkOptions,
    IkState,
    RealTimeIk,
    RobotConfig,
    branch_of,
    build_model,
    fast_ik,
)
from controller.robot.se3 import make_pose, rot_x, rot_z
from hilmsg.robot import Verdict

DT = 0.004


def _configs() -> list[RobotConfig]:
    base = RobotConfig.paper_cell()
    out = [base]
    for name in VARIANTS:
        out.append(dataclasses.replace(base, variant=VARIANTS[name]))
    out.append(dataclasses.replace(base, track=None))
    return out


@pytest.mark.parametrize(
    "cfg", _configs(), ids=lambda c: c.variant.name + ("+t" if c.track else "")
)
def test_kinematics_and_jacobian_are_pinocchio_s(cfg: RobotConfig) -> None:
    model = build_model(cfg)
    ch = fast_ik.Chain(model.model, model.head_id)
    rng = np.random.default_rng(5)
    M = np.empty((4, 4))
    J = np.empty((6, model.nq))
    for _ in range(200):
        q = rng.uniform(cfg.lower, cfg.upper)
        fast_ik.fk_jacobian(q, ch.placements, ch.axes, ch.prismatic, ch.frame, M, J)
        np.testing.assert_allclose(M, model.fk_head(q), atol=1e-12)
        np.testing.assert_allclose(J, model.jacobian(q), atol=1e-12)


def test_log6_is_pinocchio_s_from_tiny_to_near_half_turn_errors() -> None:
    rng = np.random.default_rng(9)
    out = np.empty(6)
    for scale in (1e-12, 1e-7, 1e-3, 0.5, 2.0, 3.1, math.pi - 1e-3, math.pi - 1e-6):
        for _ in range(50):
            w = rng.normal(size=3)
            w *= scale / np.linalg.norm(w)
            A = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3))
            B = A * pin.SE3(pin.exp3(w), rng.normal(size=3) * 0.3)
            ref = pin.log6(A.actInv(B)).vector
            fast_ik.log6_between(A.homogeneous, B.homogeneous, out)
            np.testing.assert_allclose(out, ref, atol=1e-9 if scale > 3.0 else 1e-12)


@pytest.mark.parametrize("cfg", _configs()[:3], ids=lambda c: c.variant.name)
def test_whole_steps_agree_with_the_reference(cfg: RobotConfig) -> None:
    """Random states and targets (on the target, a cycle away, beyond the window, near
    the wrist singularity): the compiled step gives the reference's verdict, iterations
    and command."""
    model = build_model(cfg)
    fast = RealTimeIk(model, IkOptions())
    ref = RealTimeIk(model, IkOptions(compiled=False))
    rng = np.random.default_rng(17)
    same_iters = n = 0
    for k in range(900):
        branch = int(rng.integers(0, 8))
        lo, hi = fast._bounds[branch]
        q = rng.uniform(lo + 0.02, hi - 0.02)
        if k % 5 == 0:
            q[fast._arm0 + 4] = math.copysign(0.06, q[fast._arm0 + 4])  # near A5 = 0
        v = rng.uniform(-0.3, 0.3, model.nq) * cfg.speed_max
        if branch_of(cfg.variant.geometry, q[fast._arm0 :]) != branch:
            continue  # the bands do not pin the shoulder
        state = IkState(q=q - v * DT, qd=v, branch=branch)
        X = model.fk_head(q + v * DT * rng.choice([0.0, 1.0, 1.0, 30.0]))
        if k % 7 == 0:
            X = X @ make_pose(rot_x(0.3) @ rot_z(-0.2), (0.05, -0.02, 0.1))
        _, r_ref = ref.step(state, X)
        _, r_fast = fast.step(state, X)
        assert r_fast.verdict == r_ref.verdict, (k, r_ref.reasons, r_fast.reasons)
        # Converged: to rounding. Stopped short (a stall, the iteration bound): the same
        # iterations from inputs that differ by rounding, so a little further apart.
        tight = r_ref.verdict == Verdict.REACHABLE
        np.testing.assert_allclose(r_fast.q, r_ref.q, atol=1e-9 if tight else 1e-7, err_msg=str(k))
        for a, b in (
            (r_fast.position_error_m, r_ref.position_error_m),
            (r_fast.rotation_error_rad, r_ref.rotation_error_rad),
        ):
            assert abs(a - b) <= (1e-9 if tight else 1e-9 + 1e-5 * b), (k, a, b)
        same_iters += r_fast.iterations == r_ref.iterations
        n += 1
    assert n >= 300
    assert same_iters >= 0.98 * n  # a tolerance test on the rounding's edge may differ


def test_smallest_eigenvalue_is_lapack_s_near_and_far_from_singular() -> None:
    rng = np.random.default_rng(2)
    for k in range(300):
        J = rng.normal(size=(6, 7))
        if k % 3 == 0:
            J[5] = J[4] * (1.0 + 1e-9 * rng.normal())  # nearly rank-deficient
        A = (J * rng.uniform(0.2, 1.0, 7)) @ J.T
        ref = float(np.linalg.eigvalsh(A)[0])
        got = fast_ik._smallest_eigenvalue(A)
        assert abs(got - ref) <= 1e-12 * max(1.0, float(np.abs(A).max())), (k, got, ref)


def test_a_normal_matrix_that_is_not_positive_definite_goes_to_the_reference() -> None:
    cfg = RobotConfig.paper_cell()
    model = build_model(cfg)
    ik = RealTimeIk(model, IkOptions())
    ch, o = ik._chain, ik.options
    lo, hi = ik._bounds[0]
    q = (lo + hi) / 2
    X = model.fk_head(q)
    X[0, 3] += 1e-3
    out = np.empty(model.nq)
    args = (lo, hi, float(q[0]), ik._winv, True, ch.placements, ch.axes, ch.prismatic, ch.frame,
            o.tol_position_m, o.tol_rotation_rad, o.max_iterations, o.sigma_threshold,
            o.damping_max, o.posture_gain, out)  # fmt: skip
    bad = q.copy()
    bad[3] = math.nan  # a NaN Jacobian: Cholesky fails
    assert fast_ik.solve(bad, X, *args)[0] == -1
    it, ep, _er = fast_ik.solve(q, X, *args)
    assert it >= 1 and ep <= o.tol_position_m
