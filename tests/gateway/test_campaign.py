"""The campaign's comparison of the cell's flights with the simulation's, seed by seed."""

from __future__ import annotations

import json
from typing import Any

import pytest

from controller.montecarlo import run_seed
from controller.scenario_spec import load_scenario
from gateway.campaign import compare_seed, first_parting, report_markdown, summarize_campaign


@pytest.fixture(scope="module")
def sims() -> list[dict[str, Any]]:
    spec = load_scenario("calm")
    return [run_seed(spec, s) for s in (0, 1, 2)]


def _cell(sim: dict[str, Any], shift_m: float, **kw: Any) -> dict[str, Any]:
    """A cell flight like ``sim`` with its touchdown ``shift_m`` further from the centre."""
    run = json.loads(json.dumps(sim))
    td = run["touchdown"]
    td["horizontal_error_m"] += shift_m
    run["time_to_land_s"] += 0.5
    run["phases"] = [[t + (0.5 if name == "TOUCHDOWN" else 0.0), name] for t, name in run["phases"]]
    run.update(kw)
    return run


def test_the_same_seed_is_compared_figure_by_figure(sims):
    sim = sims[0]
    row = compare_seed(_cell(sim, 0.02), sim)
    assert row["seed"] == 0 and row["same_verdict"]
    assert row["touchdown_error_diff_m"] == pytest.approx(0.02)
    assert row["time_to_land_diff_s"] == pytest.approx(0.5)
    assert row["phase_time_diff_s"]["TOUCHDOWN"] == pytest.approx(0.5)
    assert row["phase_time_diff_s"]["SEARCH"] == pytest.approx(0.0)
    assert row["position_rmse_diff_m"] == pytest.approx(0.0)
    assert row["parting"] == ""


def test_where_two_flights_part_is_named():
    a = {"phases": [[0, "IDLE"], [1, "SEARCH"], [9, "TRACK"], [12, "OBSERVE"]]}
    b = {"phases": [[0, "IDLE"], [1, "SEARCH"], [9, "TRACK"], [13, "SEARCH"]]}
    assert first_parting(a, b) == "phase 4: OBSERVE on the cell, SEARCH in simulation"
    c = {"phases": [[0, "IDLE"], [1, "SEARCH"]]}
    assert first_parting(a, c) == "phase 3: only the cell goes on, to TRACK"
    assert first_parting(c, b) == "phase 3: only simulation goes on, to TRACK"


def test_the_summary_has_the_montecarlo_keys_the_cells_own_and_the_differences(sims):
    spec = load_scenario("calm")
    aborted = _cell(sims[2], 0.0, success=False, outcome="abort: the loop produced no cycle")
    aborted["touchdown"] = None
    cell = [_cell(sims[0], 0.01), _cell(sims[1], -0.03), aborted]
    flights = [
        {"seed": 0, "robot_lag_s": 0.016, "driver_reply_us_p99": 160.0, "folder": "f0"},
        {"seed": 1, "robot_lag_s": 0.020, "driver_reply_us_p99": 170.0, "folder": "f1"},
        {"seed": 2, "robot_lag_s": 0.018},
        {"seed": 3, "refused": "robot fails at t = 5.8 s (TRACK, 1.8 s in)"},
    ]
    summary, rows = summarize_campaign(spec, cell, sims, 120.0, flights)
    for key in ("success_rate", "touchdown_error_p95_m", "time_to_land_median_s", "aborts"):
        assert key in summary
    assert summary["runs"] == 3 and summary["aborts"] == 1
    assert summary["aborts_by_reason"] == {"the loop produced no cycle": 1}
    assert summary["flights_refused"] == [{"seed": 3, "reason": flights[3]["refused"]}]
    assert summary["robot_lag_s_median"] == pytest.approx(0.018)
    assert summary["sim"]["runs"] == 3
    assert summary["cell_vs_sim_seeds"] == 3
    assert summary["cell_vs_sim_touchdown_error_diff_m_median"] == pytest.approx(0.02)
    assert summary["cell_vs_sim_touchdown_error_diff_m_p95"] == pytest.approx(0.029)
    assert summary["cell_vs_sim_same_verdict"] == 2
    assert [r["seed"] for r in rows] == [0, 1, 2]
    text = report_markdown(spec, summary, rows, flights, ["cell_vs_sim.png"], "hilgw campaign")
    assert "| 2 | abort: the loop produced no cycle | ok |" in text
    assert "seed 3: robot fails at t = 5.8 s" in text
    assert "![cell_vs_sim.png](cell_vs_sim.png)" in text
