"""Frame and unit conversions: involutions, closed-form cases, ISA table values."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.mavlink.convert import (
    enu_to_ned,
    euler_zyx_from_q,
    frd_to_flu,
    heading_ned_from_yaw_enu,
    isa_altitude_m,
    isa_pressure_pa,
    mg_to_mps2,
    mps2_to_mg,
    ned_to_enu,
    q_conj,
    q_from_axis_angle,
    q_from_euler_zyx,
    q_mul,
    q_NB_frd_from_q_WB,
    q_normalize,
    q_rotate,
    q_WB_from_q_NB_frd,
    wrap_pi,
    yaw_enu_from_heading_ned,
)

f = st.floats(-1e6, 1e6)
vec = st.tuples(f, f, f)
angle = st.floats(-math.pi, math.pi)
quat = st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
    lambda q: sum(c * c for c in q) > 1e-3
)


def same_rotation(a, b, tol=1e-9):
    return abs(abs(sum(x * y for x, y in zip(a, b, strict=True))) - 1.0) < tol


@given(vec)
def test_axis_changes_are_involutions(v):
    assert ned_to_enu(enu_to_ned(v)) == v
    assert frd_to_flu(frd_to_flu(v)) == v


def test_axis_changes_by_hand():
    assert ned_to_enu((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)  # north, east, down → east, north, up
    assert frd_to_flu((1.0, 2.0, 3.0)) == (1.0, -2.0, -3.0)


def R_cols(q):
    return [q_rotate(q, e) for e in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))]


def test_mavlink_attitudes_in_the_gateway_frames():
    """Closed-form cases: where do the body axes point in W (ENU) for given MAVLink angles?"""
    deg = math.radians
    # Level, facing north: nose along W +y (north), left wing along W −x (west), up along +z.
    x, y, z = R_cols(q_WB_from_q_NB_frd(q_from_euler_zyx(0, 0, 0)))
    assert x == pytest.approx((0, 1, 0), abs=1e-12)
    assert y == pytest.approx((-1, 0, 0), abs=1e-12)
    assert z == pytest.approx((0, 0, 1), abs=1e-12)
    # Yaw 90° (MAVLink, clockwise from north): facing east.
    x, _, _ = R_cols(q_WB_from_q_NB_frd(q_from_euler_zyx(0, 0, deg(90))))
    assert x == pytest.approx((1, 0, 0), abs=1e-12)
    # Pitch +10°: nose up.
    x, _, _ = R_cols(q_WB_from_q_NB_frd(q_from_euler_zyx(0, deg(10), 0)))
    assert x[2] == pytest.approx(math.sin(deg(10)), abs=1e-12)
    # Roll +10° (right wing down): the left wing (FLU +y) rises.
    _, y, _ = R_cols(q_WB_from_q_NB_frd(q_from_euler_zyx(deg(10), 0, 0)))
    assert y[2] == pytest.approx(math.sin(deg(10)), abs=1e-12)


@given(quat)
def test_attitude_conversion_round_trip(q):
    q = q_normalize(q)
    back = q_NB_frd_from_q_WB(q_WB_from_q_NB_frd(q))
    assert same_rotation(back, q)
    assert back[0] >= 0.0


@given(quat, vec)
def test_attitude_conversion_agrees_with_axis_changes(q_NB, v_B_frd):
    """R_WB·v_FLU equals ENU(R_NB·v_FRD): the quaternion path and the vector path agree."""
    q_NB = q_normalize(q_NB)
    lhs = q_rotate(q_WB_from_q_NB_frd(q_NB), frd_to_flu(v_B_frd))
    rhs = ned_to_enu(q_rotate(q_NB, v_B_frd))
    assert lhs == pytest.approx(rhs, abs=1e-6 * (1 + max(map(abs, v_B_frd))))


@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_euler_round_trip(r, p, y):
    assert euler_zyx_from_q(q_from_euler_zyx(r, p, y)) == pytest.approx((r, p, y), abs=1e-9)


@given(quat, quat)
def test_quaternion_algebra(a, b):
    a, b = q_normalize(a), q_normalize(b)
    v = (0.3, -1.2, 2.0)
    assert q_rotate(q_mul(a, b), v) == pytest.approx(q_rotate(a, q_rotate(b, v)), abs=1e-9)
    assert q_rotate(q_conj(a), q_rotate(a, v)) == pytest.approx(v, abs=1e-9)


def test_axis_angle_and_normalize():
    q = q_from_axis_angle((0.0, 0.0, 2.0), math.pi / 2)
    assert q_rotate(q, (1.0, 0.0, 0.0)) == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)
    assert q_from_axis_angle((0.0, 0.0, 0.0), 1.0) == (1.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        q_normalize((0.0, 0.0, 0.0, 0.0))
    assert q_normalize((-2.0, 0.0, 0.0, 0.0)) == (1.0, -0.0, -0.0, -0.0)


def test_heading_and_yaw():
    assert yaw_enu_from_heading_ned(0.0) == pytest.approx(math.pi / 2)  # north
    assert yaw_enu_from_heading_ned(math.pi / 2) == pytest.approx(0.0)  # east
    assert yaw_enu_from_heading_ned(math.pi) == pytest.approx(-math.pi / 2)  # south


@given(angle)
def test_heading_round_trip(y):
    assert wrap_pi(yaw_enu_from_heading_ned(heading_ned_from_yaw_enu(y)) - y) == pytest.approx(
        0.0, abs=1e-12
    )
    assert 0.0 <= heading_ned_from_yaw_enu(y) < 2 * math.pi


@given(st.floats(-100.0, 100.0))
def test_wrap_pi_range(a):
    w = wrap_pi(a)
    assert -math.pi < w <= math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)


def test_isa_table_values():
    """ICAO Doc 7488: 101 325 Pa at 0 m, 89 874.6 Pa at 1 000 m, 22 632 Pa at 11 000 m."""
    assert isa_pressure_pa(0.0) == pytest.approx(101_325.0)
    assert isa_pressure_pa(1000.0) == pytest.approx(89_874.6, rel=2e-5)
    assert isa_pressure_pa(11_000.0) == pytest.approx(22_632.0, rel=2e-4)
    with pytest.raises(ValueError):
        isa_altitude_m(0.0)


@given(st.floats(-500.0, 10_000.0))
def test_isa_round_trip(h):
    assert isa_altitude_m(isa_pressure_pa(h)) == pytest.approx(h, abs=1e-6)


@given(st.floats(-1e5, 1e5))
def test_milli_g_round_trip(v):
    assert mg_to_mps2(mps2_to_mg(v)) == pytest.approx(v, abs=1e-9)
    assert mg_to_mps2(1000.0) == pytest.approx(9.80665)
