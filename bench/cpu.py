"""The cell's CPU budget: cores used by each process of ``hilgw run``, idle and in flight.

The whole emulated cell is started as ``hilgw run`` starts it (supervisor, REST and
recorder in one process, the loop, the three drivers, the emulated cell), on free
loopback ports, from an ordinary shell (every process sets its own priorities). An
operator's REST session selects ``paper`` and waits for ``ready``; then, from
``/proc/<pid>/stat`` (user + system time of every process of the tree, threads
included):

* ``cpu_cores_idle``: the cell serving, disarmed, over ``--idle-s`` (30 s);
* ``cpu_cores_flight``: from the arm to the end of the flight (the move to the start
  included), the whole ``paper`` scenario;

and ``cpu_<process>_idle`` / ``cpu_<process>_flight`` for each process: ``gateway``
(supervisor, REST, recorder, reports), ``loop``, ``loop_check`` (the loop's
reachability-check worker), ``egm``, ``stewart``, ``mavlink``, ``cell`` (the emulated
robot controller, Stewart controller and flight controller). A core is one second of
CPU per second of wall time; this machine has ``cpu_count`` of them.
``machine_speed_ms`` times a fixed pure-Python workload before the run (~65 ms in a
fast hour of this VM): the host's speed, to read two runs' figures against.

Targets (issue 14, a 2-core machine: half of it, so that a second load can share it):
``cpu_cores_idle`` ≤ 0.5, ``cpu_cores_flight`` ≤ 1.0, ``cpu_egm_flight`` ≤ 0.10.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from gateway.rt import normal_scheduling

DESCRIPTION = "CPU cores of each process of the emulated cell, idle and flying paper"

TARGETS = {"cpu_cores_idle": 0.5, "cpu_cores_flight": 1.0, "cpu_egm_flight": 0.10}
_TOKEN = "bench-cpu-operator-token-0123456789"
# Which process of the tree is which, from its command line (first match wins).
_ROLES = (
    ("loop_check", re.compile(r"multiprocessing")),
    ("loop", re.compile(r"gateway\.cli loop\b")),
    ("egm", re.compile(r"gateway\.cli driver egm\b")),
    ("stewart", re.compile(r"gateway\.cli driver stewart\b")),
    ("mavlink", re.compile(r"gateway\.cli driver mavlink\b")),
    ("cell", re.compile(r"gateway\.cli emulate cell\b")),
)
PROCESSES = ("gateway", "loop", "loop_check", "egm", "stewart", "mavlink", "cell")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--idle-s", type=float, default=30.0, help="idle measurement, s")
    parser.add_argument("--scenario", default="paper", help="the scenario flown")
    parser.add_argument("--timeout", type=float, default=300.0, help="give up after N s")


_TICK = os.sysconf("SC_CLK_TCK")


def _children() -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            stat = Path(f"/proc/{name}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        kids.setdefault(ppid, []).append(int(name))
    return kids


def _tree(root: int) -> list[int]:
    kids = _children()
    out, i = [root], 0
    while i < len(out):
        out.extend(kids.get(out[i], []))
        i += 1
    return out


def _cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process (all its threads), None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / _TICK


def _role(pid: int, root: int) -> str:
    if pid == root:
        return "gateway"
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return "other"
    for name, pattern in _ROLES:
        if pattern.search(cmd):
            return name
    return "other"


class Sampler:
    """CPU seconds per role of a process tree between :meth:`mark` and :meth:`take`."""

    def __init__(self, root: int) -> None:
        self.root = root
        self._t0 = 0.0
        self._cpu0: dict[int, float] = {}

    def mark(self) -> None:
        self._t0 = time.monotonic()
        self._cpu0 = {p: c for p in _tree(self.root) if (c := _cpu_s(p)) is not None}

    def take(self) -> tuple[float, dict[str, float]]:
        """(wall seconds, cores per role) since :meth:`mark`. A process started since counts
        from zero; one that ended since is left out (none does in a healthy cell)."""
        wall = time.monotonic() - self._t0
        used = dict.fromkeys(PROCESSES, 0.0)
        for pid in _tree(self.root):
            c = _cpu_s(pid)
            if c is None:
                continue
            role = _role(pid, self.root)
            used[role] = used.get(role, 0.0) + c - self._cpu0.get(pid, 0.0)
        return wall, {k: v / wall for k, v in used.items()}


def machine_speed_ms(repeats: int = 5) -> float:
    """Median time of a fixed pure-Python workload (1 M additions), ms: the host's speed at
    the time of the run. The same code takes twice as long in a slow hour of this VM; read
    the CPU figures of two runs against it."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        acc = 0
        for i in range(1_000_000):
            acc += i
        times.append(time.perf_counter() - t0)
    return round(sorted(times)[len(times) // 2] * 1e3, 1)


def _progress(text: str) -> None:
    print(f"bench cpu: {text}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> dict[str, Any]:
    import httpx

    from gateway.cell_files import emulated_cell_file

    normal_scheduling()  # as from an ordinary shell: nothing inherited from the caller
    out: dict[str, Any] = {
        "cpu_count": os.cpu_count(),
        "scenario": args.scenario,
        "machine_speed_ms": machine_speed_ms(),
    }
    with tempfile.TemporaryDirectory(prefix="hilgw-bench-cpu-") as tmp:
        cell = emulated_cell_file(Path(tmp), cell="benchcpu")
        port = next(
            int(line.split("=")[1])
            for line in cell.read_text().splitlines()
            if line.startswith("port =")
        )
        log = Path(tmp, "run.log").open("w")  # noqa: SIM115 (closed below)
        proc = subprocess.Popen(
            [sys.executable, "-m", "gateway.cli", "run", "--config", str(cell)],
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "HILGW_TOKEN": _TOKEN},
        )
        try:
            out.update(_measure(proc, port, args, httpx))
        finally:
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            log.close()
            if "error" in out:
                out["log_tail"] = Path(tmp, "run.log").read_text()[-1500:]
    met = {k: out.get(k) is not None and out[k] <= v for k, v in TARGETS.items()}
    out["targets"] = TARGETS
    out["targets_met"] = all(met.values())
    return out


def _measure(proc: subprocess.Popen[bytes], port: int, args: argparse.Namespace, httpx: Any) -> Any:
    auth = {"Authorization": f"Bearer {_TOKEN}"}
    deadline = time.monotonic() + args.timeout
    res: dict[str, Any] = {}
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0) as api:
        _progress("starting the cell")
        while True:
            if proc.poll() is not None:
                return {"error": f"hilgw run exited with {proc.returncode}"}
            try:
                if api.get("/healthz").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                return {"error": "the REST API never came up"}
            time.sleep(0.5)
        r = api.post("/api/scenario", json={"name": args.scenario}, headers=auth)
        if r.status_code != 200:
            return {"error": f"select refused: {r.text}"}
        unmet: list[str] = []
        while True:
            st = api.get("/api/status").json()
            if st["ready"]:
                break
            unmet = st["unmet"]
            if time.monotonic() > deadline:
                return {"error": f"never ready: {unmet}"}
            time.sleep(0.5)
        sampler = Sampler(proc.pid)
        time.sleep(2.0)  # the check worker and the first health reports settle
        _progress(f"ready; idle, disarmed, for {args.idle_s:.0f} s")
        sampler.mark()
        end = time.monotonic() + args.idle_s
        while time.monotonic() < end:  # one status a second, as a dashboard would poll
            time.sleep(1.0)
            api.get("/api/status")
        wall, idle = sampler.take()
        res["idle_s"] = round(wall, 1)
        res["cpu_cores_idle"] = round(sum(idle.values()), 3)
        res.update({f"cpu_{k}_idle": round(v, 3) for k, v in idle.items()})
        _progress(f"idle: {res['cpu_cores_idle']:.2f} cores; arming '{args.scenario}'")
        sampler.mark()
        r = api.post("/api/arm", headers=auth)
        if r.status_code != 200:
            return {**res, "error": f"arm refused: {r.text}"}
        phases: list[str] = []
        st = {}
        while True:
            time.sleep(1.0)
            st = api.get("/api/status").json()
            if not phases or phases[-1] != st["phase"]:
                phases.append(st["phase"])
                _progress(f"phase {st['phase']}")
            if not st["armed"] and st["phase"] not in ("IDLE", "PREPARE", "UNKNOWN"):
                break
            if time.monotonic() > deadline:
                return {**res, "error": f"the flight did not end: {phases}"}
        wall, flight = sampler.take()
        events = api.get("/api/events").json()
    res["flight_s"] = round(wall, 1)
    res["cpu_cores_flight"] = round(sum(flight.values()), 3)
    res.update({f"cpu_{k}_flight": round(v, 3) for k, v in flight.items()})
    res["landed"] = any(e["to_phase"] == "TOUCHDOWN" for e in events)
    res["flight_end"] = events[-1]["reason"] if events else ""
    loop = st.get("loop") or {}
    res["loop_missed_deadlines"] = loop.get("missed_deadlines")
    _progress(f"flight: {res['cpu_cores_flight']:.2f} cores; landed: {res['landed']}")
    return res
