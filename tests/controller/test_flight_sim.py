"""The whole loop on sensors and estimates: a small Monte Carlo regression (CI) and the paper's
ideal path reproduced from its scenario file.

The full-size figures (200 seeds per scenario) are in BENCHMARKS.md; these
few seeds keep the targets honest on every commit.
"""

import pytest

from controller.closed_loop import simulate
from controller.flight_sim import fly
from controller.montecarlo import summarize
from controller.scenario_spec import flight_scenario, load_scenario
from tests.controller.golden_runs import ATTITUDE_TOL_RAD, POSITION_TOL_M, golden_deviation


def _runs(name, seeds):
    spec = load_scenario(name)
    return spec, [fly(spec, s, record=False).as_dict() for s in seeds]


def test_ideal_knowledge_from_the_paper_file_reproduces_the_golden_run():
    dp, da = golden_deviation(simulate(flight_scenario(load_scenario("paper"))), "paper")
    assert dp <= POSITION_TOL_M and da <= ATTITUDE_TOL_RAD


@pytest.mark.slow
def test_calm_lands_every_seed_within_5_cm():
    spec, runs = _runs("calm", range(4))
    s = summarize(spec, runs, 1.0, 1)
    assert s["success_rate"] == 1.0, s["failures"]
    assert s["touchdown_error_p95_m"] <= 0.05
    assert s["vertical_speed_p95_mps"] <= 0.5


@pytest.mark.slow
def test_ss4_lands_within_10_cm_and_half_a_metre_per_second():
    spec, runs = _runs("ss4", range(2))
    s = summarize(spec, runs, 1.0, 1)
    assert s["success_rate"] == 1.0, s["failures"]
    assert s["touchdown_error_max_m"] <= 0.10
    assert s["vertical_speed_max_mps"] <= 0.5


@pytest.mark.slow
def test_deck_at_5_mps_is_caught_and_landed_on():
    _spec, runs = _runs("deck-5mps", [0])
    assert runs[0]["success"], runs[0]["outcome"]
    assert runs[0]["touchdown"]["horizontal_speed_mps"] < 0.2


@pytest.mark.slow
def test_the_paper_run_lands_on_its_sensors():
    r = fly(load_scenario("paper"), 0, record=True)
    assert r.success, r.outcome
    assert r.touchdown.horizontal_error_m < 0.05
    # Every phase change is logged with its reason, starting from IDLE.
    assert r.phases[0][1] == "IDLE"
    assert all(reason for _t, frm, to, reason in r.events if frm != to)
    assert r.trace is not None and r.extra is not None
    assert r.trace.data.shape[0] == r.extra.shape[0] == r.cycles


@pytest.mark.slow
def test_a_30_s_gps_outage_is_flown_on_the_imu_and_the_camera():
    _spec, runs = _runs("gps-loss", [0])
    assert runs[0]["success"], runs[0]["outcome"]
