"""The main job lands on a host at half speed: the whole cell limited to 1.0 of 2 cores.

``scripts/cpu-limit 1.0`` puts ``hilgw run --fly paper --exit`` and every process it
starts into a CPU cgroup with a quota of one core (cgroup v1 ``cpu.cfs_quota_us`` =
``cpu.cfs_period_us``, or cgroup v2 ``cpu.max``); real-time scheduling is refused inside
it, so the quota holds for every process. Before the loop's headroom work the cell needed
between 1.0 and 1.5 cores in flight and aborted here on "50 consecutive missed deadlines".
The recording then says how far the loop stayed from its overrun abort.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gateway.cell_files import emulated_cell_file
from gateway.recorder import read_recording

# Not in `make test`: on this VM the same tree lands under the quota in a fast hour and
# aborts in 3 of 6 runs in a slow one (BENCHMARKS.md, "Robustness"), so its verdict is the
# host's hour as much as the code's; `make acceptance` runs it.
pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.acceptance]
SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "cpu-limit"


def _cgroups_available() -> str:
    """'' when scripts/cpu-limit can limit a command here, else its reason."""
    probe = subprocess.run(
        [str(SCRIPT), "1.0", sys.executable, "-c", "pass"],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    if probe.returncode == 3:
        return probe.stderr.strip()
    assert probe.returncode == 0, probe.stderr
    return ""


@pytest.mark.timeout(300)
def test_the_main_job_lands_with_the_whole_cell_on_one_core(tmp_path):
    reason = _cgroups_available()
    if reason:
        pytest.skip(f"this machine cannot limit a process tree's CPU: {reason}")
    cell = emulated_cell_file(tmp_path)
    proc = subprocess.run(
        [str(SCRIPT), "1.0", sys.executable, "-m", "gateway.cli", "run", "--config", str(cell),
         "--fly", "paper", "--exit", "--timeout", "180"],
        capture_output=True,
        text=True,
        timeout=280,
        check=False,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    out = proc.stdout + proc.stderr
    logs = "\n".join(f"--- {p}\n{p.read_text()[-2000:]}" for p in tmp_path.glob("**/logs/*.log"))
    assert "limited to 1.0 core" in out
    assert proc.returncode == 0, out[-3000:] + logs
    (flight_json,) = list((tmp_path / "runs").glob("*paper*/flight.json"))
    flight = json.loads(flight_json.read_text())
    assert flight["touchdown"], out[-3000:]
    assert not any(e["to"] == "ABORT" and "shutting down" not in e["reason"]
                   for e in flight["events"]), flight["events"]  # fmt: skip
    # The longest run of missed deadlines in the flight, from the loop's recorded status:
    # far from the abort (loop.overrun_abort_ms = 200).
    longest = max(
        (m.data["longest_overrun_ms"] for m in read_recording(flight_json.parent / "recording.mcap")
         if m.topic.endswith("loop/status") and isinstance(m.data, dict)),
        default=None,
    )  # fmt: skip
    assert longest is not None, "no loop status recorded"
    assert longest <= 50.0, f"longest overrun {longest} ms"
