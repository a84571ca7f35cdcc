"""The corrected backstepping law: Lyapunov decrease, exact cancellation, each paper slip."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.backstepping import (
    Backstepping,
    ControllerParams,
    ControllerState,
    Measured,
    PaperSlip,
    Reference,
)
from controller.integrators import rk4_step
from controller.params import PAPER_VEHICLE
from controller.planner import Quintic3D
from controller.vehicle import design_model_derivative

# No saturation anywhere and no integrator: the law exactly as designed.
UNSAT_VEHICLE = dataclasses.replace(PAPER_VEHICLE, rotor_speed_max_rad_s=1e5)
UNSAT = ControllerParams(
    ki_xy=0.0,
    ki_z=0.0,
    tilt_max_rad=math.radians(50.0),
    accel_z_min_mps2=-9.0,
    accel_z_max_mps2=100.0,
    torque_max_nm=(1e9, 1e9, 1e9),
)


def _meas(x, omega_r):
    phi, dphi, theta, dtheta, psi, dpsi, z, dz, px, dpx, py, dpy = x
    return Measured((px, py, z), (dpx, dpy, dz), (phi, theta, psi), (dphi, dtheta, dpsi), omega_r)


def _attitude_altitude_rhs(law, omega_r, z_d, psi_d):
    """Closed loop on the design model with x/y errors held at zero (φ_d = θ_d = 0)."""

    def f(x):
        px, dpx, py, dpy = x[8], x[9], x[10], x[11]
        ref = Reference((px, py, z_d), (dpx, dpy, 0.0), (0.0, 0.0, 0.0), psi_d)
        _, out = law.step(_meas(x, omega_r), ref, ControllerState(), 0.0, integrate=False)
        return design_model_derivative(UNSAT_VEHICLE, x, out.u, omega_r)

    return f


angle = st.floats(-0.35, 0.35)
rate = st.floats(-1.0, 1.0)


@settings(max_examples=25, deadline=None)
@given(
    phi=angle,
    theta=angle,
    psi=st.floats(-1.0, 1.0),
    rates=st.tuples(rate, rate, rate),
    ez=st.floats(-0.4, 0.4),
    dz=st.floats(-0.4, 0.4),
    omega_r=st.floats(-60.0, 60.0),
)
def test_lyapunov_decreases_on_attitude_and_altitude(phi, theta, psi, rates, ez, dz, omega_r):
    law = Backstepping(UNSAT_VEHICLE, UNSAT)
    f = _attitude_altitude_rhs(law, omega_r, z_d=2.0, psi_d=0.2)
    x = (phi, rates[0], theta, rates[1], psi, rates[2], 2.0 - ez, dz, 0.0, 0.3, 0.0, -0.2)
    h = 3e-3
    v_prev = v0 = None
    gains = (UNSAT.roll, UNSAT.pitch, UNSAT.yaw, UNSAT.z)
    for _ in range(1000):
        ref = Reference((x[8], x[10], 2.0), (x[9], x[11], 0.0), psi=0.2)
        _, out = law.step(_meas(x, omega_r), ref, ControllerState(), 0.0, integrate=False)
        e = out.errors
        v = 0.5 * sum(ei * ei for ei in e[:8])
        # V̇ = −Σ(α·e1² + β·e2²) on the design model.
        v_dot = -sum(
            g.alpha * e[2 * i] ** 2 + g.beta * e[2 * i + 1] ** 2 for i, g in enumerate(gains)
        )
        assert v_dot <= 0.0
        if v_prev is not None:
            assert v <= v_prev + 1e-12, "V increased"
        else:
            v0 = v
        v_prev = v
        x = rk4_step(f, x, h)
    assert v_prev is not None and v0 is not None
    assert v_prev <= 1e-4 * v0 + 1e-12  # ~e^(−4·3 s) for the slowest pair, z (2, 2)


@settings(max_examples=25, deadline=None)
@given(
    p0=st.tuples(*[st.floats(-3.0, 3.0)] * 3),
    v0=st.tuples(*[st.floats(-1.0, 1.0)] * 3),
    goal=st.tuples(*[st.floats(-20.0, 20.0)] * 3),
)
def test_lyapunov_decreases_on_the_position_loop_with_feedforward(p0, v0, goal):
    """Translational pairs with the virtual input realised exactly (ẍ = v): V̇ < 0 while
    the reference moves, because the law feeds ẍ_d forward."""
    law = Backstepping(UNSAT_VEHICLE, UNSAT)
    z = (0.0, 0.0, 0.0)
    plan = Quintic3D.solve(0.0, z, z, z, goal, z, z, 8.0)

    def law_at(y):
        rp, rv, ra = plan.eval(y[6])
        meas = Measured(y[:3], y[3:6], (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        _, out = law.step(meas, Reference(rp, rv, ra), ControllerState(), 0.0, integrate=False)
        return out

    def f(y):
        a = law_at(y).accel_cmd
        return (y[3], y[4], y[5], a[0], a[1], a[2], 1.0)  # time is the 7th state

    y = (*p0, *v0, 0.0)
    v_prev = None
    for _ in range(500):
        e = law_at(y).errors
        v = 0.5 * sum(ei * ei for ei in e[6:])
        if v_prev is not None:
            assert v <= v_prev * (1 + 1e-9) + 1e-10, "V increased"
        v_prev = v
        y = rk4_step(f, y, 0.02)
    assert v_prev < 1e-3


def test_cascade_converges_from_random_states():
    rng = np.random.default_rng(7)
    law = Backstepping(UNSAT_VEHICLE, UNSAT)
    for _ in range(5):
        x = tuple(rng.uniform(-1, 1, 12) * [0.3, 0.5, 0.3, 0.5, 0.5, 0.5, 1, 0.5, 2, 0.5, 2, 0.5])
        ref = Reference((0.0, 0.0, 0.0))

        def f(x, ref=ref):
            _, out = law.step(_meas(x, 0.0), ref, ControllerState(), 0.0, integrate=False)
            return design_model_derivative(UNSAT_VEHICLE, x, out.u, 0.0)

        _, out0 = law.step(_meas(x, 0.0), ref, ControllerState(), 0.0, integrate=False)
        for _ in range(2500):
            x = rk4_step(f, x, 4e-3)
        _, out = law.step(_meas(x, 0.0), ref, ControllerState(), 0.0, integrate=False)
        assert out.lyapunov < 1e-4 * out0.lyapunov


def test_each_pair_is_a_pd_law_with_kp_1_plus_ab_and_kd_a_plus_b():
    law = Backstepping(UNSAT_VEHICLE, UNSAT)
    g = UNSAT.z
    meas = Measured((0.0, 0.0, 1.9), (0.0, 0.0, 0.05), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    _, out = law.step(meas, Reference((0.0, 0.0, 2.0)), ControllerState(), 0.0)
    expected = (1 + g.alpha * g.beta) * 0.1 - (g.alpha + g.beta) * 0.05
    assert out.accel_cmd[2] == pytest.approx(expected)


def test_thrust_compensates_the_roll_tilt():
    law = Backstepping(PAPER_VEHICLE)
    meas = Measured((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), (0.3, 0.1, 0.0), (0.0, 0.0, 0.0))
    _, out = law.step(meas, Reference((0.0, 0.0, 2.0)), ControllerState(), 0.0)
    vertical = out.u[0] * math.cos(0.3) * math.cos(0.1)
    assert vertical == pytest.approx(PAPER_VEHICLE.weight_n, rel=1e-9)
    slipped = Backstepping(
        PAPER_VEHICLE, ControllerParams(slips=frozenset({PaperSlip.U1_COS_INDEX}))
    )
    _, bad = slipped.step(meas, Reference((0.0, 0.0, 2.0)), ControllerState(), 0.0)
    assert bad.u[0] * math.cos(0.3) * math.cos(0.1) < 0.96 * PAPER_VEHICLE.weight_n


def test_no_spurious_gyroscopic_coupling_at_hover():
    meas = Measured((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.1, 0.0), 0.0)
    ref = Reference((0.0, 0.0, 2.0))
    _, out = Backstepping(PAPER_VEHICLE).step(meas, ref, ControllerState(), 0.0)
    slip = ControllerParams(slips=frozenset({PaperSlip.CONSTANT_OMEGA_R}))
    _, bad = Backstepping(PAPER_VEHICLE, slip).step(meas, ref, ControllerState(), 0.0)
    # The constant 341.5 rad/s injects Ixx·a2·θ̇·341.5 of roll torque (0.71 s⁻¹ · θ̇).
    spurious = PAPER_VEHICLE.ixx_kgm2 * PAPER_VEHICLE.a2 * 0.1 * 341.5
    assert out.u[1] == pytest.approx(0.0, abs=1e-12)
    assert bad.u[1] == pytest.approx(-spurious, rel=1e-9)


def test_tilt_limit_keeps_the_direction():
    c = ControllerParams(tilt_max_rad=math.radians(20.0))
    law = Backstepping(PAPER_VEHICLE, c)
    meas = Measured((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    _, out = law.step(meas, Reference((100.0, 100.0, 2.0)), ControllerState(), 0.0)
    assert out.tilt_limited
    tilt = math.acos(math.cos(out.phi_d) * math.cos(out.theta_d))
    assert tilt == pytest.approx(math.radians(20.0), rel=1e-6)
    assert -out.phi_d == pytest.approx(out.theta_d, rel=0.05)  # 45° in x and y


def test_integrator_freezes_while_saturated():
    law = Backstepping(PAPER_VEHICLE)
    meas = Measured((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    s0 = ControllerState()
    s1, out = law.step(meas, Reference((1000.0, 0.0, 2.0)), s0, 0.004)
    assert out.tilt_limited and s1 == s0
    s2, _ = law.step(meas, Reference((0.01, 0.0, 2.0)), s0, 0.004)
    assert s2.integral[0] == pytest.approx(0.01 * 0.004)


@given(
    st.tuples(*[st.floats(-1e3, 1e3)] * 3),
    st.tuples(*[st.floats(-50, 50)] * 3),
    st.tuples(*[st.floats(-1.4, 1.4)] * 3),
    st.tuples(*[st.floats(-20, 20)] * 3),
)
def test_outputs_are_finite_and_within_limits_for_any_state(p, v, euler, rates):
    law = Backstepping(PAPER_VEHICLE)
    _, out = law.step(
        Measured(p, v, euler, rates, 0.0), Reference((0, 0, 2)), ControllerState(), 0.004
    )
    assert all(math.isfinite(u) for u in out.u)
    assert min(out.rotor_cmd) >= 0.0 and max(out.rotor_cmd) <= PAPER_VEHICLE.rotor_speed_max_rad_s
    assert out.u[0] <= PAPER_VEHICLE.max_thrust_n
