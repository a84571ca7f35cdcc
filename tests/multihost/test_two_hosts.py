"""Multi-host: the paper's scenario lands with the drivers on another "host".

Host A (this network namespace) runs the gateway (REST, recorder) and the loop
(``hilgw run --role gateway``); host B, a network namespace of its own joined to
A by a veth pair with private /30 addresses (10.213.x.y, inside this machine
only), runs the three drivers and the emulated cell (``hilgw run --role
devices``). Each host's processes listen on their own loopback only and join
their host's Zenoh router (``hilgw router``); B's router connects to A's over the
veth, the one way across. Multicast scouting is off everywhere (hilmsg/bus.py).
(One router for both hosts does not do: Zenoh 1.10 does not route between two
peers that cannot reach each other, see docs/operator.md.)

An operator's REST session selects, arms and watches the ``paper`` scenario to
TOUCHDOWN, as in tests/e2e/test_fly_paper.py; the recording must hold the robot's
and the platform's feedback, which crossed the veth through the router.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import secrets
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from gateway.cell_files import free_port, multihost_cell_files
from tests.rest_wait import wait_healthy

pytestmark = [pytest.mark.integration, pytest.mark.slow]
TOKEN = "multihost-operator-token-0123456789"
HILGW = [sys.executable, "-m", "gateway.cli"]


@dataclass(frozen=True)
class HostB:
    netns: str
    addr_a: str  # A's end of the veth (the router listens here)
    addr_b: str  # B's end


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=20)


def _free_subnet() -> tuple[str, str]:
    used = _ip("-o", "-4", "addr", "show").stdout + _ip("-4", "route", "show").stdout
    for _ in range(100):
        third, fourth = random.randrange(256), 4 * random.randrange(64)
        if f"10.213.{third}." not in used:
            return f"10.213.{third}.{fourth + 1}", f"10.213.{third}.{fourth + 2}"
    raise RuntimeError("no free 10.213.x.y/30 on this machine")


@pytest.fixture
def host_b() -> Iterator[HostB]:
    """A network namespace joined to this one by a veth pair; torn down even on failure."""
    if os.geteuid() != 0:
        pytest.skip("needs root: creates a network namespace and a veth pair (ip netns, ip link)")
    if shutil.which("ip") is None:
        pytest.skip("needs iproute2's `ip` (ip netns) on PATH")
    tag = secrets.token_hex(3)
    netns, veth_a, veth_b = f"hilgw-b-{tag}", f"hgwa{tag}", f"hgwb{tag}"
    made = _ip("netns", "add", netns, check=False)
    if made.returncode != 0:
        pytest.skip(f"`ip netns add` is unavailable here: {made.stderr.strip()}")
    try:
        addr_a, addr_b = _free_subnet()
        _ip("link", "add", veth_a, "type", "veth", "peer", "name", veth_b)
        _ip("link", "set", veth_b, "netns", netns)
        _ip("addr", "add", f"{addr_a}/30", "dev", veth_a)
        _ip("link", "set", veth_a, "up")
        _ip("-n", netns, "addr", "add", f"{addr_b}/30", "dev", veth_b)
        _ip("-n", netns, "link", "set", veth_b, "up")
        _ip("-n", netns, "link", "set", "lo", "up")
        yield HostB(netns, addr_a, addr_b)
    finally:
        # Whatever still runs in the namespace is this test's (it made the namespace).
        for pid in _ip("netns", "pids", netns, check=False).stdout.split():
            with contextlib.suppress(ProcessLookupError, ValueError):
                os.kill(int(pid), signal.SIGKILL)
        _ip("link", "del", veth_a, check=False)  # deletes both ends
        _ip("netns", "del", netns, check=False)


def _start(argv: list[str], log: Path, env: dict[str, str]) -> subprocess.Popen[bytes]:
    with log.open("wb") as out:
        return subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, env=env)


def _wait_text(log: Path, text: str, proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while text not in log.read_text(errors="replace"):
        assert proc.poll() is None, f"{proc.args!r} exited:\n{log.read_text()[-3000:]}"
        assert time.monotonic() < deadline, f"no {text!r} in {log}:\n{log.read_text()[-3000:]}"
        time.sleep(0.1)


def _stop(proc: subprocess.Popen[bytes], timeout_s: float = 40.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return -9


def _diagnostics(tmp: Path) -> str:
    logs = sorted(tmp.glob("*.out")) + sorted(tmp.glob("**/logs/*.log"))
    return "\n".join(f"--- {p}\n{p.read_text(errors='replace')[-2500:]}" for p in logs)


def _links_off_loopback(netns: str) -> list[str]:
    """B's established TCP connections that leave its loopback, with their process (ss -p)."""
    out = _ip("netns", "exec", netns, "ss", "-Htnp", "state", "established").stdout
    return [ln for ln in out.splitlines() if ln.strip() and "127.0.0.1:" not in ln.split()[2]]


@pytest.mark.timeout(240)
def test_the_paper_lands_with_the_drivers_on_another_host_through_a_router(
    tmp_path: Path, host_b: HostB
) -> None:
    t0 = time.monotonic()
    rport, rport_b = free_port(), free_port()
    # The paper with ideal knowledge (the emulated cell's default flight, set explicitly).
    loop_pc, robot_pc = multihost_cell_files(
        tmp_path,
        f"tcp/127.0.0.1:{rport}",
        f"tcp/127.0.0.1:{rport_b}",
        loop={"ideal_sensors": True},
    )
    api_port = int(
        next(ln for ln in loop_pc.read_text().splitlines() if ln.startswith("port =")).split("=")[1]
    )
    env = {**os.environ, "HILGW_TOKEN": TOKEN, "PYTHONUNBUFFERED": "1"}
    env.pop("HILGW_PARENT_PID", None)
    procs: dict[str, subprocess.Popen[bytes]] = {}
    codes: dict[str, int] = {}
    try:

        def launch(
            name: str, argv: list[str], log: str, ready: str, timeout_s: float = 60.0
        ) -> subprocess.Popen[bytes]:
            # Registered before the wait: the finally below stops it whatever happens.
            procs[name] = _start(argv, tmp_path / log, env)
            _wait_text(tmp_path / log, ready, procs[name], timeout_s)
            return procs[name]

        launch(
            "router",
            [*HILGW, "router", "--listen", f"tcp/127.0.0.1:{rport}",
             "--listen", f"tcp/{host_b.addr_a}:{rport}"],
            "router.out",
            "listening on",
        )  # fmt: skip
        router_b = launch(
            "router_b",
            ["ip", "netns", "exec", host_b.netns, *HILGW, "router",
             "--listen", f"tcp/127.0.0.1:{rport_b}", "--connect", f"tcp/{host_b.addr_a}:{rport}"],
            "router-b.out",
            "listening on",
        )  # fmt: skip
        launch(
            "devices",
            ["ip", "netns", "exec", host_b.netns, *HILGW, "run", "--role", "devices",
             "--config", str(robot_pc)],
            "robot-pc.out",
            "devices started",
            90,
        )  # fmt: skip

        gateway_log = tmp_path / "loop-pc.out"
        gateway = _start(
            [*HILGW, "run", "--role", "gateway", "--config", str(loop_pc)], gateway_log, env
        )
        procs["gateway"] = gateway

        base = f"http://127.0.0.1:{api_port}"
        auth = {"Authorization": f"Bearer {TOKEN}"}
        with httpx.Client(base_url=base, timeout=5.0) as api:
            wait_healthy(api, gateway, lambda: gateway_log.read_text()[-3000:])
            r = api.post("/api/scenario", json={"name": "paper"}, headers=auth)
            assert r.status_code == 200, r.text
            deadline = time.monotonic() + 90
            while True:
                st = api.get("/api/status").json()
                if st["ready"]:
                    break
                assert time.monotonic() < deadline, (st["unmet"], _diagnostics(tmp_path))
                time.sleep(0.2)

            # The drivers run in B's namespace only; B reaches A through the router alone.
            in_b = _ip("netns", "pids", host_b.netns).stdout.split()
            cmdlines = {
                pid: Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
                for pid in in_b
                if Path(f"/proc/{pid}/cmdline").exists()
            }
            for what in ("driver egm", "driver stewart", "driver mavlink", "emulate cell"):
                assert any(what in c for c in cmdlines.values()), (what, cmdlines)
            # B's only way out is its router's link to A's router, over the veth.
            off_lo = _links_off_loopback(host_b.netns)
            assert off_lo, "B's router holds no link to A's"
            for ln in off_lo:
                local, peer = ln.split()[2:4]
                assert local.startswith(f"{host_b.addr_b}:"), ln
                assert peer == f"{host_b.addr_a}:{rport}", ln
                assert f"pid={router_b.pid}," in ln, ln

            r = api.post("/api/arm", headers=auth)
            assert r.status_code == 200, r.text
            phases = set()
            deadline = time.monotonic() + 120
            while True:
                st = api.get("/api/status").json()
                phases.add(st["phase"])
                if ("TOUCHDOWN" in phases or "FOLLOW" in phases) and not st["armed"]:
                    break
                assert "ABORT" not in phases, (st, _diagnostics(tmp_path))
                assert time.monotonic() < deadline, (phases, st)
                time.sleep(0.05)
            events = [e["to_phase"] for e in api.get("/api/events").json()]
            assert "TOUCHDOWN" in events, events

            # The run was recorded on A and reported, with B's feedback in it.
            deadline = time.monotonic() + 60
            while not list((tmp_path / "loop-pc" / "runs").glob("*paper*/report.json")):
                assert time.monotonic() < deadline, "no report written"
                time.sleep(0.5)
        (report_json,) = list((tmp_path / "loop-pc" / "runs").glob("*paper*/report.json"))
        report = json.loads(report_json.read_text())
        run_dir = report_json.parent
        assert (run_dir / "recording.mcap").stat().st_size > 10_000
        assert (run_dir / "report.md").exists()
        msgs = report["messages"]
        for key in ("robot/feedback", "robot/joint_targets", "stewart/feedback"):
            assert msgs.get(key, 0) > 500, (key, msgs)
        assert report["touchdown_t_s"] is not None, report.get("phases")
        robot = report["robot"]
        # The landing's figures, printed for docs/reliability.md (pytest -s).
        summary = {
            "robot_diff_rms_mm": robot["position_diff_rms_m"] * 1e3,
            "robot_diff_max_mm": robot["position_diff_max_m"] * 1e3,
            "robot_lag_ms": robot["lag_s"] * 1e3,
            "robot_rms_lag_removed_mm": (robot["position_diff_rms_lag_removed_m"] or 0.0) * 1e3,
            "deck": report.get("deck"),
            "loop": report.get("loop"),
            "touchdown_t_s": report["touchdown_t_s"],
            "veth_links": len(off_lo),
            "wall_s": time.monotonic() - t0,
        }
        print("multihost figures:", json.dumps(summary, default=str))
        # No bound on the tracking figures: on the shared 2-core VM they follow its load far
        # more than the routers (docs/reliability.md, "Multi-host"), as tests/e2e does not.
    finally:
        # A first (the loop aborts and stops while the drivers still answer), then B, the router.
        for name in ("gateway", "devices", "router_b", "router"):
            if name in procs:
                codes[name] = _stop(procs[name])
    assert codes.get("gateway") == 0, _diagnostics(tmp_path)
    assert codes.get("devices") == 0, _diagnostics(tmp_path)
    out = (tmp_path / "robot-pc.out").read_text()
    for name in ("egm", "stewart", "mavlink", "cell"):
        assert f"{name} (exit 0)" in out.split("hilgw run: stopped")[-1], (name, out[-3000:])
