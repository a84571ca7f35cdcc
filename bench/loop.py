"""The loop's timing: lateness and missed deadlines at its rate, idle and with a core loaded.

The loop's real cycle (:class:`gateway.loop.CellLoop`: flight, IK, deck
allocation, checks, publishing) runs on the wall clock under the loop
process's own scheduler (:class:`gateway.rt.Periodic`), flying the paper
scenario over and over against perfect in-process devices (so only the loop
is measured). Phase 1 runs on an idle machine, phase 2 with one core held
busy by another process. Keys without a prefix are phase 1; ``loaded_…``
phase 2; ``end_to_end_ms_p99`` is measured through the real processes by
``hilgw bench e2e`` when the sensor path is wired (null until then).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from typing import Any

import numpy as np

from bench._perfect_cell import PerfectCell
from gateway.loop import Mode
from gateway.rt import Periodic, try_realtime
from hilmsg.command import CommandKind

DESCRIPTION = "loop lateness/missed deadlines at 250 Hz, idle and with one core loaded"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per phase")
    parser.add_argument("--rate", type=float, default=250.0, help="loop rate, Hz")
    parser.add_argument("--realtime", action="store_true", help="SCHED_FIFO if permitted")
    parser.add_argument("--no-load", action="store_true", help="skip the loaded phase")


def _phase(duration_s: float, rate_hz: float) -> dict[str, Any]:
    cell = PerfectCell()
    if cell.select("paper") != "":
        raise RuntimeError("the paper scenario is not reachable in the default cell")
    periodic = Periodic(rate_hz, spin_us=cell.cfg.loop.spin_us)
    cell.loop.stats = periodic.stats
    t_end = time.perf_counter() + duration_s
    flights = [0]

    def step(slot: int, deadline_ns: int) -> None:
        cell.now_ns = deadline_ns
        cell.feedback()
        loop = cell.loop
        if loop.mode in (Mode.IDLE, Mode.DONE):
            if loop.mode == Mode.DONE:
                cell.command(CommandKind.RESET)
            else:
                cell.command(CommandKind.ARM, "paper")
                flights[0] += 1
        loop.cycle(slot, deadline_ns)

    stats = periodic.run(step, should_stop=lambda: time.perf_counter() > t_end)
    lat = np.fromiter(stats.lateness_ns, dtype=float) / 1e3
    comp = np.fromiter(stats.compute_ns, dtype=float) / 1e3
    return {
        "cycles": stats.cycles,
        "missed_deadlines": stats.missed_deadlines,
        "missed_deadline_ratio": round(stats.missed_ratio, 6),
        "lateness_us_median": round(float(np.median(lat)), 2),
        "lateness_us_p99": round(float(np.percentile(lat, 99)), 2),
        "lateness_us_max": round(stats.lateness_max_ns / 1e3, 2),
        "compute_us_median": round(float(np.median(comp)), 2),
        "compute_us_p99": round(float(np.percentile(comp, 99)), 2),
        "max_consecutive_misses": stats.max_consecutive_misses,
        "flights": flights[0],
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    sched = try_realtime() if args.realtime else "normal (no --realtime)"
    out: dict[str, Any] = {"duration_s": args.duration, "rate_hz": args.rate, "scheduling": sched}
    out.update(_phase(args.duration, args.rate))
    if not args.no_load:
        burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        try:
            loaded = _phase(args.duration, args.rate)
        finally:
            burner.kill()
            burner.wait()
        out.update({f"loaded_{k}": v for k, v in loaded.items()})
    out["end_to_end_ms_p99"] = None
    return out
