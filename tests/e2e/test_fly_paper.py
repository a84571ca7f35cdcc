"""End to end: `hilgw run --fly paper` lands the paper's scenario through every real protocol.

The supervisor starts the emulated cell (EGM robot controller, Stewart controller,
flight controller + camera), the three drivers and the loop as separate processes
joined over Zenoh on loopback; the flight goes PREPARE → APPROACH → TOUCHDOWN.
"""

import json
import subprocess
import sys

import pytest

from tests.e2e.cells import emulated_cell_file

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.mark.timeout(240)
def test_the_paper_scenario_touches_down_through_the_real_protocols(tmp_path):
    cell = emulated_cell_file(tmp_path)
    run_dir = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "gateway.cli", "run", "--config", str(cell), "--fly", "paper",
         "--exit", "--timeout", "180", "--run-dir", str(run_dir)],
        capture_output=True,
        text=True,
        timeout=230,
        check=False,
    )  # fmt: skip
    logs = "\n".join(
        f"--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted((run_dir / "logs").glob("*.log"))
    )
    assert proc.returncode == 0, f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}\n{logs}"
    flight = json.loads((run_dir / "flight.json").read_text())
    assert flight["touchdown"], flight
    phases = [(e["from"], e["to"]) for e in flight["events"]]
    assert ("IDLE", "PREPARE") in phases and ("APPROACH", "TOUCHDOWN") in phases
    # Every process stopped cleanly in the supervisor's order.
    for name in ("loop", "egm", "stewart", "mavlink", "cell"):
        assert f"stopped {name} (exit 0)" in proc.stderr + proc.stdout, name
