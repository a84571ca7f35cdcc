"""Mixer: forward∘inverse is the identity; the paper's printed inverse is not."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.mixer import Mixer, forward_matrix, gyro_residual
from controller.params import PAPER_VEHICLE

MIX = Mixer.from_params(PAPER_VEHICLE)
speeds = st.tuples(*[st.floats(0.0, 500.0)] * 4)


@given(speeds)
def test_inverse_of_forward_is_identity(w):
    u = MIX.forward(w)
    back, saturated = MIX.rotor_speeds(u)
    assert not saturated
    assert np.allclose(np.square(back), np.square(w), rtol=1e-9, atol=1e-9 * 500.0**2)


@given(st.tuples(st.floats(0, 700), st.floats(-50, 50), st.floats(-50, 50), st.floats(-3, 3)))
def test_forward_of_inverse_is_identity_when_feasible(u):
    s = MIX.squared_speeds(u)
    if min(s) < 0 or max(s) > 500.0**2:
        return
    assert np.allclose(MIX.forward(tuple(np.sqrt(s))), u, atol=1e-9 * max(1.0, abs(u[0])))


def test_matrix_inverse_is_exact():
    m = forward_matrix(PAPER_VEHICLE)
    assert np.allclose(np.array(MIX.m_inv) @ m, np.eye(4), atol=1e-12)


def _paper_printed_inverse(u):
    # Paper §3.2 as printed, with a = aa, b = bb, l = cc, cM = cq.
    p = PAPER_VEHICLE
    a, b, l, cf, cm = p.aa_m, p.bb_m, p.cc_m, p.cf_n_per_rad2, p.cq_nm_per_rad2
    u1, u2, u3, u4 = u
    k = 1.0 / (4.0 * (a + b))
    return (
        k * (2 * b / cf * u1 + (a + b) / (cf * l) * u2 + 2 / cf * u3 + (a + b) / cm * u4),
        k * (2 * b / cf * u1 - (a + b) / (cf * l) * u2 + 2 * b / cf * u3 - (a + b) / cm * u4),
        k * (2 * a / cf * u1 - (a + b) / (cf * l) * u2 - 2 / cf * u3 + (a + b) / cm * u4),
        k * (2 * a / cf * u1 + (a + b) / (cf * l) * u2 - 2 / cf * u3 - (a + b) / cm * u4),
    )


def test_paper_inverse_rows_1_3_4_agree_and_row_2_has_the_index_typo():
    u = (360.0, 5.0, 8.0, 0.3)
    ours = MIX.squared_speeds(u)
    printed = _paper_printed_inverse(u)
    for i in (0, 2, 3):
        assert ours[i] == pytest.approx(printed[i], rel=1e-12)
    # ω2² carries 2b/cf on U3 where the forward map gives 2/cf.
    assert ours[1] != pytest.approx(printed[1], rel=1e-3)


def test_saturation_clips_each_rotor_and_reports_it():
    w, saturated = MIX.rotor_speeds((5000.0, 0.0, 0.0, 0.0))
    assert saturated and max(w) == pytest.approx(500.0)
    w, saturated = MIX.rotor_speeds((50.0, 300.0, 0.0, 0.0))
    assert saturated and min(w) == 0.0


def test_gyro_residual_sign_convention():
    assert gyro_residual((1.0, 2.0, 3.0, 4.0)) == -1 + 2 - 3 + 4


@given(
    st.tuples(st.floats(0, 2000), st.floats(-150, 150), st.floats(-150, 150), st.floats(-10, 10))
)
def test_at_saturation_the_speeds_stay_in_range_and_roll_pitch_keep_their_sign(u):
    w, _ = MIX.rotor_speeds(u)
    assert all(0.0 <= x <= 500.0 + 1e-9 for x in w)
    got = MIX.forward(w)
    for i in (1, 2):  # roll and pitch torque never reversed (clipping alone can)
        assert got[i] * u[i] >= -1e-6 * max(1.0, abs(u[i]))


def test_at_saturation_roll_and_pitch_come_before_thrust_and_thrust_before_yaw():
    # A large roll/pitch demand with high thrust: the torques are met, the thrust gives.
    got = MIX.forward(MIX.rotor_speeds((562.0, -60.0, 60.0, -6.0))[0])
    assert got[1] == pytest.approx(-60.0, abs=1e-6) and got[2] == pytest.approx(60.0, abs=1e-6)
    # Thrust and roll fit, yaw does not: the yaw is reduced, the thrust kept.
    got = MIX.forward(MIX.rotor_speeds((400.0, 10.0, 5.0, 6.0))[0])
    assert got[0] == pytest.approx(400.0, rel=1e-6) and 0.0 < got[3] < 6.0
