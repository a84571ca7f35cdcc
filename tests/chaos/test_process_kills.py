"""Chaos: one process of the cell killed with SIGKILL in APPROACH; the rest reach a safe state.

Each case starts the whole emulated cell (``hilgw run``, ideal knowledge, free
loopback ports), arms the paper scenario over REST, waits until the approach
has flown for a second (the robot moving at ~0.3 rad/s), SIGKILLs one
process, and then checks, each within a stated bound measured from the kill:

* **safe state**, from the physical truth: the emulated cell logs its devices'
  state changes with the Unix time (``sim_backends/cell/cli.py``): the robot at
  rest (every axis < 1e-3 rad/s, m/s) and the platform out of ENGAGED
  (HOLDING / PARKING) and then at rest, HOLDING or PARKED;
* **the event reported**: the abort latched in ``/api/status`` naming the
  process, its row in the process table, ABORT in the recorded mission events
  (or, with the gateway dead, on the bus);
* **the recording intact**: ``recording.mcap`` reads back, with messages to
  within ``LOST_MAX_S`` of the kill.

Which handling each case proves (each assertion fails without it):

``loop``     the EGM driver holds on stale targets (robot at rest), the supervisor
             aborts on the loop's exit (abort latched) and the Stewart driver parks
             on that ABORT; the recording goes on after the fault.
``egm``      the supervisor's abort on a driver's exit (the loop aborts: ABORT event,
             platform out of ENGAGED); the robot is stopped by its own controller
             (EGM CommTimeout, 1 s), the only thing that can stop it with no driver.
``stewart``  the same abort (robot held by the loop's hold targets); the platform is
             held by its controller's watchdog; the recording goes on after the
             abort (``recorder.after_abort_s``).
``mavlink``  the same abort: both devices held/parked though only the sensors died.
``cell``     the drivers report their devices OFFLINE and the supervisor aborts.
``gateway``  the parent-death signal (``gateway/parent.py``): every child stops in
             order (the loop aborts, the EGM driver ramps to a hold, the Stewart
             driver holds) instead of flying on; the recorder's periodic fsync
             leaves a readable file.

Figures: ``-s`` prints one ``chaos:`` line per case (docs/reliability.md).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest

from gateway.cell_files import emulated_cell_file
from gateway.recorder import read_recording

pytestmark = [pytest.mark.integration, pytest.mark.slow]

TOKEN = "chaos-operator-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
KILL_AFTER_APPROACH_S = 1.0  # scenario time flown in APPROACH before the kill

# Bounds, seconds from the kill (the figures measured are in docs/reliability.md).
ROBOT_REST_MAX_S = 2.0  # robot at rest: the driver's hold ramp, or the robot's CommTimeout
STEWART_STOP_MAX_S = 1.0  # the platform no longer ENGAGED (following the loop)
STEWART_REST_MAX_S = 15.0  # the platform HOLDING or PARKED, legs still (parking is slow)
REPORT_MAX_S = 1.0  # abort latched / ABORT event
OFFLINE_MAX_S = 3.0  # drivers report a dead cell's robot and platform OFFLINE
CHILDREN_EXIT_MAX_S = 12.0  # gateway killed: every child gone (the cell after its devices rest)
LOST_MAX_S = 1.0  # the recording holds messages up to this close to the kill

# The liveliness name of each process in /api/status (the cell has none).
ROW = {"loop": "loop", "egm": "egm", "stewart": "stewart_driver", "mavlink": "mavlink"}
CHILDREN = ("loop", "egm", "stewart_driver", "mavlink", "cell")
_STATE_LINE = re.compile(
    r"emulated cell: t_unix=(\d+\.\d+) (robot mci|robot|stewart legs|stewart) (\S+)"
)


@dataclass
class Run:
    """One started cell: the gateway process, its REST client, where it writes."""

    root: Path
    proc: subprocess.Popen[str]
    api: httpx.Client
    listen: str
    pids: dict[str, int] = field(default_factory=dict)

    def status(self) -> dict[str, Any]:
        return dict(self.api.get("/api/status").json())

    def cell_log(self) -> Path:
        (path,) = self.root.glob("runs/session-*/logs/cell.log")
        return path

    def logs(self) -> str:
        paths = self.root.glob("runs/session-*/logs/*")
        return "\n".join(f"--- {p.name}\n{p.read_text()[-2000:]}" for p in paths)


def _until(what: str, condition: Any, deadline: float, poll_s: float = 0.05) -> Any:
    """Poll ``condition()`` until it returns a truthy value (returned) or the deadline passes."""
    while True:
        value = condition()
        if value:
            return value
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(poll_s)


def _start(tmp_path: Path) -> Run:
    cell = emulated_cell_file(tmp_path)
    text = cell.read_text()
    port = int(next(ln for ln in text.splitlines() if ln.startswith("port =")).split("=")[1])
    listen = next(ln for ln in text.splitlines() if ln.startswith("listen =")).split('"')[1]
    with (tmp_path / "gateway.out").open("w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "gateway.cli", "run", "--config", str(cell)],
            stdout=out,
            stderr=subprocess.STDOUT,
            env={**os.environ, "HILGW_TOKEN": TOKEN, "PYTHONFAULTHANDLER": "1"},
            text=True,
        )
    return Run(tmp_path, proc, httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=5), listen)


def _healthz(run: Run) -> bool:
    assert run.proc.poll() is None, (run.root / "gateway.out").read_text()
    try:
        return run.api.get("/healthz").status_code == 200
    except httpx.TransportError:
        return False


def _arm_and_reach_approach(run: Run) -> dict[str, Any]:
    deadline = time.monotonic() + 60
    _until("the REST API", lambda: _healthz(run), deadline, 0.2)
    r = run.api.post("/api/scenario", json={"name": "paper"}, headers=AUTH)
    assert r.status_code == 200, r.text
    last: list[Any] = []

    def ready() -> bool:
        st = run.status()
        last[:] = st["unmet"]
        return bool(st["ready"])

    try:
        _until("ready to arm", ready, deadline, 0.2)
    except AssertionError as exc:
        raise AssertionError(f"{exc}: {last}") from None
    r = run.api.post("/api/arm", headers=AUTH)
    assert r.status_code == 200, r.text

    def flying() -> dict[str, Any] | None:
        st = run.status()
        assert st["phase"] != "ABORT", st
        lp = st["loop"]
        ok = st["phase"] == "APPROACH" and lp and lp["t_s"] >= KILL_AFTER_APPROACH_S
        return st if ok else None

    st = _until("APPROACH", flying, deadline + 30, 0.02)
    run.pids = {p["name"]: p["pid"] for p in st["processes"] if p["pid"]}
    assert set(CHILDREN) <= set(run.pids), run.pids
    for pid in list(run.pids.values()):  # their own workers (the loop's check process)
        for i, child in enumerate(_children_of(pid)):
            run.pids[f"worker {pid}.{i}"] = child
    return st


def _children_of(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(x) for x in text.split()]


def _states(path: Path) -> list[tuple[float, str, str]]:
    """(t_unix, what, value) of every state change the emulated cell logged."""
    out = []
    for line in path.read_text().splitlines():
        m = _STATE_LINE.search(line)
        if m:
            out.append((float(m.group(1)), m.group(2), m.group(3)))
    return out


def _settled_at(states: list[tuple[float, str, str]], what: str, good: set[str], t0: float):
    """When ``what`` entered a value in ``good`` for the last time (t0 if it was already
    there at t0 and stayed), or None if its last value is not good."""
    mine = [(t, v) for t, w, v in states if w == what]
    if not mine or mine[-1][1] not in good:
        return None
    t = mine[-1][0]
    for t_i, v in reversed(mine):
        if v not in good:
            break
        t = t_i
    return max(t, t0) - t0


def _left_at(states: list[tuple[float, str, str]], what: str, bad: set[str], t0: float):
    """When ``what`` first had a value outside ``bad`` after t0 (0 if it already had)."""
    before = [v for t, w, v in states if w == what and t <= t0]
    if before and before[-1] not in bad:
        return 0.0
    for t, w, v in states:
        if w == what and t > t0 and v not in bad:
            return t - t0
    return None


def _safe(run: Run, t_kill: float) -> dict[str, float] | None:
    """Robot and platform at rest in a safe state (from the emulated cell's log), or None."""
    st = _states(run.cell_log())
    robot = _settled_at(st, "robot", {"at_rest"}, t_kill)
    stop = _left_at(st, "stewart", {"ENGAGED", "ENGAGING"}, t_kill)
    held = _settled_at(st, "stewart", {"HOLDING", "PARKED"}, t_kill)
    legs = _settled_at(st, "stewart legs", {"at_rest"}, t_kill)
    if None in (robot, stop, held, legs):
        return None
    return {
        "robot_rest_s": float(robot),  # type: ignore[arg-type]
        "stewart_stop_s": float(stop),  # type: ignore[arg-type]
        "stewart_rest_s": max(float(held), float(legs)),  # type: ignore[arg-type]
    }


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _stacks(run: Run, names: list[str]) -> str:
    """Where the stuck children are: SIGABRT makes each dump its threads (PYTHONFAULTHANDLER)."""
    masks = []
    for name in names:
        pid = run.pids[name]
        for task in sorted(Path(f"/proc/{pid}/task").glob("*")):
            with contextlib.suppress(OSError):
                lines = (task / "status").read_text().splitlines()
                sig = [ln for ln in lines if ln.startswith(("Name", "Sig", "ShdPnd"))]
                masks.append(f"{name} task {task.name}: " + " | ".join(sig))
    for name in names:
        with contextlib.suppress(ProcessLookupError):
            os.kill(run.pids[name], signal.SIGABRT)
    time.sleep(1.0)
    return "\n".join(masks) + "\n" + run.logs()


def _stop(run: Run) -> str:
    if run.proc.poll() is None:
        run.proc.send_signal(signal.SIGTERM)
        try:
            run.proc.wait(60)
        except subprocess.TimeoutExpired:
            run.proc.kill()
            run.proc.wait(10)
    for name, pid in run.pids.items():  # a failed case must not leave the cell running
        if name != "gateway" and _alive(pid):
            os.kill(pid, signal.SIGKILL)
    run.api.close()
    return (run.root / "gateway.out").read_text()


def _recording(run: Run) -> tuple[Path, list[Any]]:
    (path,) = run.root.glob("runs/*-paper/recording.mcap")
    return path, list(read_recording(path))


class Observer:
    """A peer of the cell's bus outside the gateway: sees what the children do once it died."""

    def __init__(self, listen: str, cell: str = "e2e") -> None:
        from hilmsg.bus import BusConfig, ZenohBus
        from hilmsg.keys import Keys
        from hilmsg.mission import MissionEvent
        from hilmsg.robot import RobotFeedback

        self.bus = ZenohBus(BusConfig(listen=("tcp/127.0.0.1:0",), connect=(listen,)))
        self.events: list[tuple[float, Any]] = []
        self.robot: list[tuple[float, Any]] = []
        self.lock = threading.Lock()
        keys = Keys(cell)
        self.bus.subscribe(keys.mission_events, MissionEvent, self._event)
        self.bus.subscribe(keys.robot_feedback, RobotFeedback, self._robot)

    def _event(self, m: Any, _rx: int) -> None:
        with self.lock:
            self.events.append((time.time(), m))

    def _robot(self, m: Any, _rx: int) -> None:
        with self.lock:
            self.robot.append((time.time(), m))


@pytest.mark.timeout(150)
@pytest.mark.parametrize("victim", ["loop", "egm", "stewart", "mavlink", "cell", "gateway"])
def test_a_process_killed_in_approach_leaves_the_cell_safe(victim: str, tmp_path: Path) -> None:
    run = _start(tmp_path)
    observer: Observer | None = None
    figures: dict[str, float] = {}
    try:
        _arm_and_reach_approach(run)
        if victim == "gateway":
            observer = Observer(run.listen)
            _until("the observer on the bus", lambda: observer.robot, time.monotonic() + 10)
        pid = run.proc.pid if victim == "gateway" else run.pids[ROW.get(victim, victim)]
        t_kill = time.time()
        os.kill(pid, signal.SIGKILL)
        t0 = time.monotonic()
        if victim == "gateway":
            left = [c for c in CHILDREN if _alive(run.pids[c])]
            while left:
                if time.monotonic() >= t0 + CHILDREN_EXIT_MAX_S:
                    raise AssertionError(f"still running: {left}\n{_stacks(run, left)}")
                time.sleep(0.05)
                left = [c for c in CHILDREN if _alive(run.pids[c])]
            figures["children_exit_s"] = time.time() - t_kill
        else:
            want = "cell" if victim == "cell" else ROW[victim]

            def reported() -> dict[str, Any] | None:
                st = run.status()
                a = st["abort"]
                named = victim in a["reason"] or want in a["reason"]
                return st if a["latched"] and named else None

            st = _until("the abort latched", reported, t0 + REPORT_MAX_S + 1.0)
            figures["abort_latched_s"] = st["abort"]["at_unix"] - t_kill

            # The abort may latch on the lost liveliness token a moment before the
            # supervisor's watcher (0.1 s poll) has reaped the process: poll the row too.
            def exited() -> dict[str, Any] | None:
                row = next(p for p in run.status()["processes"] if p["name"] == want)
                return row if row["running"] is False else None

            row = _until("the supervisor sees the exit", exited, t0 + REPORT_MAX_S + 1.0)
            assert row["exit_code"] == -9, row
        if victim == "cell":

            def offline() -> dict[str, Any] | None:
                devices = {d["device"]: d["state"] for d in run.status()["devices"]}
                return devices if devices["robot"] == devices["stewart"] == "OFFLINE" else None

            devices = _until("robot and platform OFFLINE", offline, t0 + OFFLINE_MAX_S)
            assert devices["mavlink"] != "OK", devices
            figures["offline_s"] = time.time() - t_kill
        else:
            try:
                safe = _until(
                    "a safe state", lambda: _safe(run, t_kill), t0 + STEWART_REST_MAX_S + 2
                )
            except AssertionError:
                tail = [s for s in _states(run.cell_log()) if s[0] > t_kill - 2]
                raise AssertionError(
                    f"no safe state after the kill at {t_kill:.3f}: {tail}"
                ) from None
            figures.update(safe)
    finally:
        out = _stop(run)
        if observer is not None:
            observer.bus.close()
    logs = run.logs()
    assert "Traceback" not in out, out[-3000:]

    # The recording reads back and holds everything up to within LOST_MAX_S of the kill.
    path, msgs = _recording(run)
    assert msgs, path
    last = max(m.log_time_ns for m in msgs) * 1e-9
    figures["lost_s"] = max(0.0, t_kill - last)
    assert last >= t_kill - LOST_MAX_S, (t_kill - last, path)
    events = [
        (m.log_time_ns * 1e-9 - t_kill, m.data) for m in msgs if m.topic.endswith("/mission/events")
    ]
    assert any(e["to_phase"] == "APPROACH" for _, e in events), events

    if victim == "gateway":
        assert observer is not None
        aborts = [(t - t_kill, m.reason) for t, m in observer.events if m.to_phase.name == "ABORT"]
        assert aborts and aborts[0][0] <= REPORT_MAX_S, (aborts, logs)
        figures["abort_event_s"] = aborts[0][0]
        # The EGM driver ramped down and held before it exited (never streamed on).
        after = [m for t, m in observer.robot if t > t_kill + 0.5]
        assert not any(m.streaming for m in after), [m.hold_reason for m in after][:5]
        assert "summary rx" in logs  # the driver's orderly exit
    else:
        # The recording goes on past the fault: the devices coming to rest are in it.
        rest = figures.get("robot_rest_s", figures.get("offline_s", 0.0))
        assert last >= t_kill + rest - 0.1, ("the recording stopped at the fault", last - t_kill)
        if victim != "loop":  # the loop itself reports the abort it flies
            aborts = [(t, e["reason"]) for t, e in events if e["to_phase"] == "ABORT"]
            assert aborts and aborts[0][0] <= REPORT_MAX_S, events
            figures["abort_event_s"] = aborts[0][0]

    if victim not in ("cell", "gateway"):
        # The Stewart driver parks by streaming a ramp to the park lengths (the controller
        # stays ENGAGED): when it stopped following the loop is in its recorded health.
        tracking = ("tracking", "engaging")
        stops = [
            m.log_time_ns * 1e-9 - t_kill
            for m in msgs
            if m.topic.endswith("/health/stewart")
            and m.log_time_ns * 1e-9 > t_kill
            and not m.data["detail"].startswith(tracking)
        ]
        if stops:
            figures["stewart_stop_s"] = min(figures["stewart_stop_s"], stops[0])
    if victim != "cell":
        assert figures["robot_rest_s"] <= ROBOT_REST_MAX_S, figures
        assert figures["stewart_stop_s"] <= STEWART_STOP_MAX_S, figures
        assert figures["stewart_rest_s"] <= STEWART_REST_MAX_S, figures
    print(f"chaos: {victim} " + json.dumps({k: round(v, 3) for k, v in figures.items()}))
