"""Who runs at which scheduling policy: children do not inherit a real-time policy by
accident, the emulated devices run above the gateway when the cell asks for real time."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from gateway.config import CellConfig, LoopSection
from gateway.supervisor import EMULATED_CELL_PRIORITY, child_specs


def _cell_argv(cfg: CellConfig) -> list[str]:
    (cell,) = [c for c in child_specs(cfg, Path("cell.toml")) if c.name == "cell"]
    return cell.argv


def test_the_emulated_cell_runs_above_the_gateway_only_when_the_cell_asks_for_real_time():
    argv = _cell_argv(CellConfig(loop=LoopSection(realtime=True)))
    assert argv[argv.index("--rt-priority") + 1] == str(EMULATED_CELL_PRIORITY)
    assert EMULATED_CELL_PRIORITY > 50  # the loop's priority (gateway.rt.try_realtime)
    assert "--rt-priority" not in _cell_argv(CellConfig(loop=LoopSection(realtime=False)))


def _fifo_permitted() -> bool:
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return subprocess.run([sys.executable, "-c", probe], check=False).returncode == 0


needs_fifo = pytest.mark.skipif(
    not hasattr(os, "sched_setscheduler") or not _fifo_permitted(),
    reason="SCHED_FIFO needs root or CAP_SYS_NICE on this host",
)

_SHOW = "import os; print(os.sched_getscheduler(0))"


@needs_fifo
def test_a_process_started_after_normal_scheduling_runs_as_an_ordinary_process():
    code = f"""
import os, subprocess, sys
from gateway.rt import normal_scheduling, try_realtime
print(try_realtime(), file=sys.stderr)
inherited = subprocess.run([sys.executable, "-c", {_SHOW!r}], capture_output=True, text=True)
normal_scheduling()
after = subprocess.run([sys.executable, "-c", {_SHOW!r}], capture_output=True, text=True)
print(inherited.stdout.strip(), after.stdout.strip())
"""
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=Path.cwd()
    )
    inherited, after = out.stdout.split()
    assert int(inherited) == os.SCHED_FIFO  # what happened to the bench's load and flight
    assert int(after) == os.SCHED_OTHER


@needs_fifo
def test_the_emulated_cell_s_device_threads_inherit_its_real_time_policy():
    code = """
import os, sys, threading
from sim_backends.cell.cli import _realtime
note = _realtime(7)
seen = []
t = threading.Thread(target=lambda: seen.append(os.sched_getscheduler(0)))
t.start(); t.join()
print(note, file=sys.stderr)
print(seen[0], os.sched_getparam(0).sched_priority, sys.getswitchinterval())
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    policy, prio, switch = out.stdout.split()
    assert int(policy) == os.SCHED_FIFO and int(prio) == 7
    assert float(switch) == pytest.approx(0.0005)


@needs_fifo
def test_the_egm_driver_s_bus_threads_run_real_time_just_below_its_endpoint():
    code = """
import os, threading
from drivers.abb_egm.cli import BUS_PRIORITY_BELOW, _realtime_bus_threads
_realtime_bus_threads(30)
seen = []
t = threading.Thread(target=lambda: seen.append(
    (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)))
t.start(); t.join()
print(seen[0][0], seen[0][1], BUS_PRIORITY_BELOW)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    policy, prio, below = map(int, out.stdout.split())
    assert policy == os.SCHED_FIFO and prio == 30 - below and 0 < below < 30


def test_the_egm_driver_publishes_every_reply_s_feedback_only_when_the_cell_asks():
    from gateway.config import RobotSection

    def egm(cfg: CellConfig) -> list[str]:
        (c,) = [c for c in child_specs(cfg, Path("cell.toml")) if c.name == "egm"]
        return c.argv

    assert "--stream-feedback-ms" not in egm(CellConfig())  # the driver's default, 8 ms
    argv = egm(CellConfig(robot=RobotSection(feedback_every_datagram=True)))
    assert argv[argv.index("--stream-feedback-ms") + 1] == "0"
