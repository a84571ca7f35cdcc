"""The flight CLIs: hilgw scenarios, hilgw sim (full loop and --ideal), hilgw montecarlo."""

import json
import math

import pytest

from gateway.cli import main

KEYS = {
    "runs",
    "success_rate",
    "touchdown_error_mean_m",
    "touchdown_error_rms_m",
    "touchdown_error_p95_m",
    "vertical_speed_p95_mps",
    "horizontal_speed_p95_mps",
    "time_to_land_median_s",
    "missed_approaches",
    "marker_losses",
    "estimator_rmse",
}


def test_scenarios_lists_every_builtin_with_a_line(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out.splitlines()
    names = {line.split()[0] for line in out}
    assert {"paper", "paper-moving", "calm", "ss3", "ss4", "ss5", "deck-5mps"} <= names
    assert main(["scenarios", "--json"]) == 0
    assert "ss4" in json.loads(capsys.readouterr().out)


def test_sim_ideal_reproduces_the_paper_run(capsys, tmp_path):
    assert (
        main(
            [
                "sim",
                "--scenario",
                "paper",
                "--ideal",
                "--json",
                "--no-plots",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    m = json.loads(capsys.readouterr().out)
    assert m["mode"] == "ideal" and m["final_position_error_m"] < 0.02


@pytest.mark.slow
def test_sim_flies_the_whole_loop_and_writes_the_run_folder(capsys, tmp_path):
    assert (
        main(
            [
                "sim",
                "--scenario",
                "calm",
                "--seed",
                "1",
                "--json",
                "--no-plots",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    m = json.loads(capsys.readouterr().out)
    assert m["mode"] == "full" and m["success"]
    # The flight core's keys, on the flying rows, true vehicle against true deck.
    for key in ("final_position_error_m", "tracking_rmse_m", "max_tilt_deg", "sim_time_s"):
        assert math.isfinite(m[key]), key
    assert m["control_tracking_rmse_m"] < m["tracking_rmse_m"]  # navigation error separated
    assert m["sync_rmse_m"] is not None and m["sync_rmse_m"] < 0.05  # FOLLOW on the deck
    assert m["tracking"]["tracking_max_m"] >= m["final_position_error_m"]
    assert (tmp_path / "events.txt").read_text().count("→") >= 5
    header = (tmp_path / "trajectory.csv").read_text().splitlines()[0]
    assert "rel_z_est_m" in header and "phase" in header


def test_sim_refuses_an_unknown_scenario(capsys):
    assert main(["sim", "--scenario", "nowhere"]) == 2
    assert "unknown scenario" in capsys.readouterr().err


@pytest.mark.slow
def test_montecarlo_runs_on_two_processes_and_reports_its_keys(capsys, tmp_path):
    rc = main(
        [
            "montecarlo",
            "--scenario",
            "calm",
            "--runs",
            "2",
            "--jobs",
            "2",
            "--json",
            "--out",
            str(tmp_path),
        ]
    )
    s = json.loads(capsys.readouterr().out)
    assert set(s) >= KEYS
    assert s["runs"] == 2 and s["jobs"] == 2
    assert rc == (0 if s["targets_met"] else 1)
    assert (tmp_path / "report.md").exists() and (tmp_path / "runs.jsonl").exists()
    assert {"touchdown_scatter.png", "touchdown_histograms.png", "phase_timelines.png"} <= {
        p.name for p in tmp_path.iterdir()
    }
