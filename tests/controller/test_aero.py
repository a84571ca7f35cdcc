"""Wing and body aerodynamics: the cited coefficients, limits, and switching off."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.aero import aero_body, lift_drag_coefficients, pack_wing
from controller.params import AIR_DENSITY_KG_M3, WingParams

WING = WingParams()
WA = pack_wing(WING, AIR_DENSITY_KG_M3)


def test_lifting_line_slope_for_this_aspect_ratio():
    ar = 3.0**2 / 0.94
    assert WING.aspect_ratio == pytest.approx(ar)
    assert WING.cl_alpha == pytest.approx(2 * math.pi * ar / (2 + ar))


def test_linear_region_lift_and_drag_polar():
    alpha = math.radians(4.0)
    cl, cd = lift_drag_coefficients(WA, alpha)
    assert cl == pytest.approx(WING.cl0 + WING.cl_alpha * alpha, rel=1e-3)
    k = 1 / (math.pi * WING.oswald * WING.aspect_ratio)
    assert cd == pytest.approx(WING.cd0 + k * cl * cl, rel=1e-2)


def test_flat_plate_beyond_stall():
    cl, cd = lift_drag_coefficients(WA, math.radians(90.0))
    assert abs(cl) < 0.05 and cd == pytest.approx(WING.cd0 + 2.0, rel=1e-3)


def test_forward_flight_produces_lift_up_and_drag_back():
    fx, _fy, fz, *_ = aero_body(WA, 15.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    qbar_s = 0.5 * AIR_DENSITY_KG_M3 * 15.0**2 * WING.area_m2
    assert fz == pytest.approx(qbar_s * WING.cl0, rel=1e-6)
    assert fx < 0


def test_rate_damping_opposes_roll():
    *_, mx, _my, _mz = aero_body(WA, 15.0, 0.0, 0.0, 1.0, 0.0, 0.0)
    assert mx < 0


def test_switched_off_wing_leaves_only_body_drag():
    wa = pack_wing(WingParams(enabled=False), AIR_DENSITY_KG_M3)
    fx, fy, fz, mx, my, mz = aero_body(wa, 10.0, 0.0, 0.0, 0.3, 0.2, 0.1)
    assert (fy, fz, mx, my, mz) == (0.0, 0.0, 0.0, 0.0, 0.0)
    assert fx == pytest.approx(-0.5 * AIR_DENSITY_KG_M3 * WING.body_drag_area_m2[0] * 100.0)


def test_zero_airspeed_gives_zero_force():
    assert aero_body(WA, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0) == (0.0,) * 6


@given(st.tuples(*[st.floats(-40, 40)] * 3), st.tuples(*[st.floats(-5, 5)] * 3))
def test_always_finite(v, w):
    assert np.all(np.isfinite(aero_body(WA, *v, *w)))
