"""The vehicle model: hover equilibrium, gyroscopic residual, motor model, RK4 order."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.mixer import gyro_residual
from controller.params import PAPER_VEHICLE, MotorParams, VehicleParams, WingParams
from controller.vehicle import (
    Idx,
    VehicleModel,
    body_rates,
    design_model_derivative,
    euler_rates,
    motor_voltage,
    rotation_zyx,
)
from hilmsg.errors import ConfigError

MODEL = VehicleModel.from_params(PAPER_VEHICLE)


def test_paper_hover_speed_is_one_rotors_speed_not_the_residual():
    # docs/control.md (design model): sqrt(m g / 4 cf) ≈ 340.8 rad/s; the paper's 341.5 is this,
    # not Ωr.
    assert PAPER_VEHICLE.hover_rotor_speed_rad_s == pytest.approx(340.78, abs=0.01)
    x = MODEL.hover_state()
    assert gyro_residual(tuple(x[12:16])) == pytest.approx(0.0, abs=1e-9)


def test_hover_is_an_equilibrium_with_motors_and_wing():
    x = MODEL.hover_state((1.0, -2.0, 3.0), psi=0.7)
    dx = MODEL.derivative(x, MODEL.steady_voltages(x))
    assert np.max(np.abs(dx)) < 1e-9


def test_hover_holds_for_ten_seconds_under_rk4():
    x0 = MODEL.hover_state((0.0, 0.0, 2.0))
    x = MODEL.advance(x0, x0[12:16].copy(), np.zeros(3), 1e-3, 10_000)
    assert np.max(np.abs(x - x0)) < 1e-6


def test_unequal_rotor_pairs_balance_the_offset_centre_of_gravity():
    # aa = 0.57 m (rear pair), bb = 0.67 m (front pair): the rear rotors carry more.
    w = MODEL.hover_state()[12:16]
    assert w[0] == pytest.approx(w[1]) and w[2] == pytest.approx(w[3])
    aa, bb = PAPER_VEHICLE.aa_m, PAPER_VEHICLE.bb_m
    assert aa * (w[0] ** 2 + w[1] ** 2) == pytest.approx(bb * (w[2] ** 2 + w[3] ** 2))


def test_thrust_tilts_toward_plus_x_with_positive_pitch():
    x = MODEL.hover_state()
    x[Idx.THETA] = 0.1
    dx = MODEL.derivative(x, MODEL.steady_voltages(x))
    assert dx[Idx.VX] > 0.0 and dx[Idx.VY] == pytest.approx(0.0, abs=1e-12)


def test_gyroscopic_term_uses_the_signed_residual():
    x = MODEL.hover_state()
    x[12:16] += np.array([-10.0, 10.0, -10.0, 10.0])  # Ωr = +40 rad/s
    x[Idx.Q] = 0.2
    ir = PAPER_VEHICLE.rotor_inertia_kgm2
    no_wing = VehicleModel.from_params(
        dataclasses.replace(PAPER_VEHICLE, wing=WingParams(enabled=False)), motor_dynamics=False
    )
    dx = no_wing.derivative(x, np.zeros(4))
    u2 = no_wing.mixer.forward(tuple(x[12:16]))[1]
    iyy, izz, ixx = PAPER_VEHICLE.iyy_kgm2, PAPER_VEHICLE.izz_kgm2, PAPER_VEHICLE.ixx_kgm2
    expected = ((iyy - izz) * 0.2 * 0.0 + ir * 0.2 * 40.0 + u2) / ixx
    assert dx[Idx.P] == pytest.approx(expected, rel=1e-12)


def test_full_model_reduces_to_the_design_model_near_hover():
    p = dataclasses.replace(
        PAPER_VEHICLE, wing=WingParams(enabled=False, body_drag_area_m2=(0, 0, 0))
    )
    model = VehicleModel.from_params(p, motor_dynamics=False)
    x = model.hover_state((0.0, 0.0, 1.0))
    x[6:9] = (1e-3, -2e-3, 0.3)
    x[9:12] = (1e-3, 2e-3, -1e-3)
    x[12:16] += np.array([3.0, -2.0, 1.0, 4.0])
    full = model.derivative(x, np.zeros(4))
    er = euler_rates(x[6], x[7], x[9], x[10], x[11])
    u = model.mixer.forward(tuple(x[12:16]))
    design = design_model_derivative(
        p,
        (x[6], er[0], x[7], er[1], x[8], er[2], x[2], x[5], x[0], x[3], x[1], x[4]),
        u,
        gyro_residual(tuple(x[12:16])),
    )
    # Translational accelerations agree exactly; angular ones to the small-angle order.
    assert full[Idx.VZ] == pytest.approx(design[7], rel=1e-12)
    assert full[Idx.VX] == pytest.approx(design[9], rel=1e-12)
    assert full[Idx.VY] == pytest.approx(design[11], rel=1e-12)
    assert full[Idx.P] == pytest.approx(design[1], abs=2e-3 * abs(design[1]) + 1e-6)
    assert full[Idx.Q] == pytest.approx(design[3], abs=2e-3 * abs(design[3]) + 1e-6)


@given(
    phi=st.floats(-1.2, 1.2),
    theta=st.floats(-1.2, 1.2),
    psi=st.floats(-3.1, 3.1),
    rates=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3)),
)
def test_euler_and_body_rates_are_inverse_and_rotation_is_orthonormal(phi, theta, psi, rates):
    er = euler_rates(phi, theta, *rates)
    assert np.allclose(body_rates(phi, theta, *er), rates, atol=1e-9)
    r = rotation_zyx(phi, theta, psi)
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


def _rotor_only_model() -> tuple[VehicleModel, float]:
    # No friction and no propeller drag: Ω̇ = −a1·Ω + b·u, a closed-form exponential.
    p = dataclasses.replace(
        PAPER_VEHICLE,
        cq_nm_per_rad2=1e-20,
        motor=MotorParams(friction_nm=0.0),
        wing=WingParams(enabled=False, body_drag_area_m2=(0.0, 0.0, 0.0)),
    )
    return VehicleModel.from_params(p), p.motor_a1


def _spin_up_error(h: float) -> float:
    model, a1 = _rotor_only_model()
    x = model.hover_state()
    x[12:16] = 100.0
    x[:3] = 0.0
    pa = model.packed
    u = 20.0
    volts = np.full(4, u)
    # Free fall is exact under RK4 (polynomial); the rotors carry the error.
    from controller.vehicle import rk4_into

    t_end, cur, nxt = 0.2, x.copy(), np.empty(16)
    for _ in range(round(t_end / h)):
        rk4_into(cur, volts, np.zeros(3), pa, model.wing_packed, True, h, nxt)
        cur, nxt = nxt, cur
    w_inf = pa[25] * u / a1  # b·u / a1
    exact = w_inf + (100.0 - w_inf) * math.exp(-a1 * t_end)
    return abs(cur[12] - exact)


def test_rk4_matches_the_closed_form_rotor_response_to_fourth_order():
    e1, e2 = _spin_up_error(4e-3), _spin_up_error(2e-3)
    assert e1 < 1e-3
    # Halving the step divides the error by 2⁴ for a 4th-order method.
    assert 12.0 < e1 / e2 < 20.0


def test_motor_inversion_tracks_the_command_with_its_time_constant():
    x = MODEL.hover_state()
    w0 = x[Idx.W1]
    cmd = np.full(4, w0 + 20.0)
    tau = PAPER_VEHICLE.motor.tracking_time_constant_s
    y = MODEL.advance(x, cmd, np.zeros(3), 1e-4, round(tau / 1e-4))
    # After one time constant a first-order response covers 1 − e⁻¹ of the step.
    assert (y[Idx.W1] - w0) / 20.0 == pytest.approx(1 - math.exp(-1), abs=0.01)


def test_motor_voltage_saturates():
    pa = MODEL.packed
    assert motor_voltage(pa, 0.0, 1e6) == PAPER_VEHICLE.motor.voltage_max_v
    assert motor_voltage(pa, 400.0, 0.0) == 0.0


@settings(max_examples=30)
@given(wind=st.tuples(st.floats(-15, 15), st.floats(-15, 15), st.floats(-5, 5)))
def test_derivative_is_finite_in_any_wind(wind):
    x = MODEL.hover_state()
    x[3:6] = (3.0, -1.0, 0.5)
    dx = MODEL.derivative(x, MODEL.steady_voltages(x), np.array(wind))
    assert np.all(np.isfinite(dx))


def test_nonsense_parameters_are_refused_with_a_reason():
    with pytest.raises(ConfigError, match="mass_kg"):
        VehicleParams(mass_kg=-1.0)
    with pytest.raises(ConfigError, match="cannot lift"):
        VehicleParams(rotor_speed_max_rad_s=300.0)
    with pytest.raises(ConfigError, match="resistance"):
        MotorParams(resistance_ohm=0.0)
