"""End to end: the paper's scenario lands through every real protocol.

The supervisor (`hilgw run`) starts the emulated cell (EGM robot controller,
Stewart controller, flight controller + camera), the three drivers and the loop
as separate processes joined over Zenoh on loopback; an operator's REST session
selects, arms and watches; the run is recorded and reported.
"""

import json
import os
import signal
import subprocess
import sys
import time

import httpx
import pytest

from gateway.cell_files import emulated_cell_file
from tests.rest_wait import wait_healthy

pytestmark = [pytest.mark.integration, pytest.mark.slow]
TOKEN = "e2e-operator-token-0123456789"


def _logs(root):
    return "\n".join(
        f"--- {p}\n{p.read_text()[-2500:]}" for p in sorted(root.glob("**/logs/*.log"))
    )


@pytest.mark.timeout(240)
def test_an_operator_arms_over_rest_and_the_paper_scenario_touches_down(tmp_path):
    cell = emulated_cell_file(tmp_path)
    port = int(
        next(line for line in cell.read_text().splitlines() if line.startswith("port =")).split(
            "="
        )[1]
    )
    env = {**os.environ, "HILGW_TOKEN": TOKEN}
    proc = subprocess.Popen(
        [sys.executable, "-m", "gateway.cli", "run", "--config", str(cell)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        env=env,
        text=True,
    )
    base = f"http://127.0.0.1:{port}"
    auth = {"Authorization": f"Bearer {TOKEN}"}
    try:
        with httpx.Client(base_url=base, timeout=5.0) as api:
            deadline = time.monotonic() + 60  # the later waits count from it too
            wait_healthy(api, proc, lambda: proc.stdout.read() if proc.stdout else "", 60)
            # Mutations need the token.
            assert api.post("/api/arm").status_code == 401
            r = api.post("/api/scenario", json={"name": "paper"}, headers=auth)
            assert r.status_code == 200, r.text
            while True:
                st = api.get("/api/status").json()
                if st["ready"]:
                    break
                assert time.monotonic() < deadline + 60, st["unmet"]
                time.sleep(0.2)
            r = api.post("/api/arm", headers=auth)
            assert r.status_code == 200, r.text
            phases = set()
            while True:
                st = api.get("/api/status").json()
                phases.add(st["phase"])
                if ("TOUCHDOWN" in phases or "FOLLOW" in phases) and not st["armed"]:
                    break
                assert time.monotonic() < deadline + 150, (phases, st)
                time.sleep(0.05)
            events = [e["to_phase"] for e in api.get("/api/events").json()]
            assert "TOUCHDOWN" in events, events
            audit = [a["action"] for a in api.get("/api/audit", headers=auth).json()]
            assert "arm" in audit and "select_scenario" in audit
            # The run was recorded and reported.
            deadline = time.monotonic() + 60
            while not list((tmp_path / "runs").glob("*paper*/report.md")):
                assert time.monotonic() < deadline, "no report written"
                time.sleep(0.5)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, out[-3000:] + _logs(tmp_path)
    for name in ("loop", "egm", "stewart", "mavlink", "cell"):
        assert f"{name} (exit 0)" in out.split("hilgw run: stopped")[-1], (name, out[-3000:])
    assert TOKEN not in out  # a configured token is never printed


@pytest.mark.timeout(240)
def test_the_main_job_flies_reports_and_exits(tmp_path):
    cell = emulated_cell_file(tmp_path)
    proc = subprocess.run(
        [sys.executable, "-m", "gateway.cli", "run", "--config", str(cell), "--fly", "paper",
         "--exit", "--timeout", "180"],
        capture_output=True,
        text=True,
        timeout=230,
        check=False,
    )  # fmt: skip
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:] + _logs(tmp_path)
    assert "TOUCHDOWN" in out and "dashboard http://127.0.0.1:" in out
    (flight_json,) = list((tmp_path / "runs").glob("*paper*/flight.json"))
    flight = json.loads(flight_json.read_text())
    assert flight["touchdown"], flight
    phases = [(e["from"], e["to"]) for e in flight["events"]]
    assert ("IDLE", "PREPARE") in phases and ("APPROACH", "TOUCHDOWN") in phases
    assert (flight_json.parent / "recording.mcap").stat().st_size > 10_000
    assert (flight_json.parent / "report.md").exists()
    # The robot and its track flew as two EGM sessions (the track in its own task), each
    # answered all flight long.
    (egm_log,) = [p for p in tmp_path.glob("**/logs/egm.log")]
    text = egm_log.read_text()
    assert "robot session udp 127.0.0.1:" in text and "track session udp 127.0.0.1:" in text
    for line in ("summary rx ", "track session summary rx "):
        rx = int(text.split(f"hilgw driver egm: {line}")[-1].split()[0])
        assert rx > 2000, (line, text[-2000:])
