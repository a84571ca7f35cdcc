"""``hilgw campaign`` as a researcher runs it: two seeds of ``paper`` through one running
emulated cell on the head's sensors, then in simulation; the folder, the summary's keys and
the per-seed comparison.

In ``make acceptance``, not ``make test``: two flights on the sensors take about two minutes,
which CI's budget does not hold beside the other flights (the e2e, chaos and multi-host
tests). The pieces are in ``make test``: the seeded selection (tests/gateway/test_loop.py,
test_api.py), the results endpoint (test_api.py) and the comparison (test_campaign.py).
"""

import json
import os
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.acceptance]


@pytest.mark.timeout(600)  # two flights of ~70 s each, the cell's start, two simulations
def test_a_campaign_of_two_seeds_flies_both_and_compares_them_with_simulation(tmp_path):
    out = tmp_path / "camp"
    env = {k: v for k, v in os.environ.items() if k != "HILGW_TOKEN"}
    argv = ["campaign", "--scenario", "paper", "--runs", "2", "--seed", "3", "--out", str(out)]
    proc = subprocess.run(
        [sys.executable, "-m", "gateway.cli", *argv, "--json"],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    assert summary["runs"] == 2 and summary["seeds"] == [3, 4]
    for key in (
        "success_rate",
        "touchdown_error_p95_m",
        "aborts_by_reason",
        "robot_lag_s_median",
        "cell_vs_sim_touchdown_error_diff_m_median",
        "cell_vs_sim_touchdown_error_diff_m_p95",
    ):
        assert key in summary, key
    assert summary["sim"]["runs"] == 2
    assert summary["successes"] >= 1, summary["failures"]
    assert "seed 3 (1/2)" in proc.stderr and "seed 4 (2/2)" in proc.stderr
    lines = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    assert [x["seed"] for x in lines] == [3, 4]
    for x in lines:
        assert x["result"]["seed"] == x["sim"]["seed"] == x["seed"]
        assert (out / "flights").exists() and x["report"] and os.path.exists(x["report"])
        # the cell's phases in scenario time, as the simulation's
        assert x["result"]["phases"][-1][0] < 120.0
    assert (out / "report.md").read_text().startswith("# Campaign: `paper`")
    assert (out / "cell_vs_sim.png").stat().st_size > 10_000
