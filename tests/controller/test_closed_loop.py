"""The paper's runs on simulated time: thresholds, golden trajectory, each slip breaks it."""

import dataclasses

import numpy as np
import pytest

from controller.backstepping import ControllerParams, PaperSlip
from controller.closed_loop import SimOptions, simulate
from controller.params import PAPER_VEHICLE, WingParams
from controller.scenario import BUILTIN, PAPER
from controller.wind import Gust, WindModel
from tests.controller.golden_runs import ATTITUDE_TOL_RAD, POSITION_TOL_M, golden_deviation


def _fails(trace, name: str) -> list[str]:
    """Why a run does not match what the paper's run must be (empty: it matches)."""
    reasons = []
    if trace.diverged:
        reasons.append("diverged")
    m = trace.metrics()
    if not m["final_position_error_m"] <= 0.02:
        reasons.append(f"final error {m['final_position_error_m']:.4f} m")
    if not m["tracking_rmse_m"] <= 0.03:
        reasons.append(f"tracking RMSE {m['tracking_rmse_m']:.4f} m")
    if not m["max_tilt_deg"] <= 30.0:
        reasons.append(f"tilt {m['max_tilt_deg']:.1f}°")
    dp, da = golden_deviation(trace, name)
    if not dp <= POSITION_TOL_M:
        reasons.append(f"{dp * 1e3:.3f} mm off the golden trajectory")
    if not da <= ATTITUDE_TOL_RAD:
        reasons.append(f"{np.degrees(da):.4f}° off the golden attitude")
    return reasons


def test_paper_run_lands_within_2_cm_with_small_tracking_error():
    trace = simulate(PAPER)
    m = trace.metrics()
    assert m["final_position_error_m"] <= 0.02
    assert m["tracking_rmse_m"] <= 0.03
    assert m["max_tilt_deg"] <= 30.0
    assert _fails(trace, "paper") == []


def test_paper_moving_ends_synchronised_within_2_cm_rms():
    trace = simulate(BUILTIN["paper-moving"])
    m = trace.metrics()
    assert m["sync_rmse_m"] <= 0.02
    assert m["final_position_error_m"] <= 0.02
    assert _fails(trace, "paper-moving") == []


@pytest.mark.parametrize("slip", list(PaperSlip), ids=lambda s: s.name)
def test_each_paper_slip_makes_the_golden_run_fail(slip):
    opts = SimOptions(controller=ControllerParams(slips=frozenset({slip})))
    assert _fails(simulate(PAPER, options=opts), "paper"), f"{slip.value} went unnoticed"


def test_integral_action_rejects_a_steady_wind_and_gusts():
    wind = WindModel(steady_mps=(3.0, -2.0, 0.0), gusts=(Gust(8.0, 2.0, (0.0, 4.0, 0.0)),))
    trace = simulate(dataclasses.replace(PAPER, wind=wind, duration_s=30.0))
    assert trace.metrics()["final_position_error_m"] < 0.02
    without = ControllerParams(ki_xy=0.0, ki_z=0.0)
    biased = simulate(
        dataclasses.replace(PAPER, wind=wind, duration_s=30.0),
        options=SimOptions(controller=without),
    )
    assert biased.metrics()["final_position_error_m"] > 0.02


def test_wing_and_motor_dynamics_can_be_switched_off():
    plain = dataclasses.replace(PAPER_VEHICLE, wing=WingParams(enabled=False))
    trace = simulate(PAPER, vehicle=plain, options=SimOptions(motor_dynamics=False))
    m = trace.metrics()
    assert m["final_position_error_m"] < 0.02 and m["tracking_rmse_m"] < 0.02
