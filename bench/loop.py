"""The loop's timing: lateness and missed deadlines at its rate, idle and with a core loaded.

The loop's real cycle (:class:`gateway.loop.CellLoop`: flight, IK, deck
allocation, checks, publishing) runs on the wall clock under the loop
process's own scheduler (:class:`gateway.rt.Periodic`), flying the paper
scenario over and over against perfect in-process devices (so only the loop
is measured). Phase 1 runs on an idle machine, phase 2 with one core held
busy by another process. Keys without a prefix are phase 1; ``loaded_…``
phase 2.

``floor_…`` (and ``loaded_floor_…``) is the machine's own floor over the same
minutes: the loop's scheduler with an empty cycle in a separate process
(``bench._floor``), run alongside the phase; ``missed_vs_floor`` is the
loop's missed-deadline ratio over the floor's. On a VM whose stalls alone
miss deadlines, a ratio near 1 says the loop adds nothing to them.

``end_to_end_ms_*`` is measured through the real processes: the emulated cell,
the drivers and the loop fly the paper's scenario (``hilgw run --fly paper``),
and from the run's recording, for every IMU sample of the flight: from its arrival on
the MAVLink driver's socket (``rx_ns``) to the EGM reply that carries the target
of the first loop cycle after it: the first reply whose target reached the EGM
driver after that cycle's target left the loop (each robot feedback says how
long its target had waited at the driver: ``target_age_us``), plus that
datagram's reply time.
All stamps are the host's CLOCK_MONOTONIC, taken by the processes themselves.
(The latency a sample *would* see; with ``ideal_sensors`` the flight does not
use it, which does not change the path's timing.)
"""

from __future__ import annotations

import argparse
import json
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


def _end_to_end(timeout_s: float = 240.0) -> dict[str, Any]:
    import tempfile
    from pathlib import Path

    from gateway.cell_files import emulated_cell_file
    from gateway.recorder import read_recording

    with tempfile.TemporaryDirectory(prefix="hilgw-bench-") as tmp:
        cell = emulated_cell_file(Path(tmp), cell="bench")
        cmd = [sys.executable, "-m", "gateway.cli", "run", "--config", str(cell), "--fly",
               "paper", "--exit", "--timeout", str(timeout_s)]  # fmt: skip
        proc = subprocess.run(
            cmd, capture_output=True, text=True, timeout=timeout_s + 60, check=False
        )
        recordings = sorted(Path(tmp, "runs").glob("*paper*/recording.mcap"))
        if proc.returncode != 0 or not recordings:
            return {"end_to_end_error": (proc.stdout + proc.stderr)[-500:]}
        imu_rx: list[int] = []
        cycles: list[tuple[int, float]] = []  # (deadline, compute µs)
        # (its target's arrival at the driver, reply µs, datagram arrival)
        robot: list[tuple[int, float, int]] = []
        for m in read_recording(recordings[-1]):
            d = m.data
            if not isinstance(d, dict):
                continue
            if m.topic.endswith("sensors/imu"):
                imu_rx.append(int(d["rx_ns"]))
            elif m.topic.endswith("loop/state") and d.get("armed"):
                cycles.append((int(d["stamp_ns"]), float(d["compute_us"])))
            elif m.topic.endswith("robot/feedback") and d.get("target_age_us", 0.0) > 0.0:
                # When the target this reply carries reached the driver, and the reply.
                t_in = int(d["stamp_ns"]) - int(d["target_age_us"] * 1e3)
                robot.append((t_in, float(d.get("reply_us", 0.0)), int(d["stamp_ns"])))
    rx = np.sort(np.array(imu_rx, dtype=np.int64))
    robot.sort(key=lambda r: r[2])
    # Targets reach the driver in order: the first reply whose target arrived after the
    # reacting cycle's target left the loop carries that target (or a newer one).
    t_target = np.maximum.accumulate(np.array([r[0] for r in robot], dtype=np.int64))
    reply_at = np.array([r[2] for r in robot], dtype=np.int64)
    reply = np.array([r[1] for r in robot])
    cycles.sort()
    deadlines = np.array([c[0] for c in cycles], dtype=np.int64)
    lat = []
    # Each sample's path in parts (ms): IMU → next cycle's deadline, the cycle's compute,
    # the hop to the EGM driver (its arrival there, as the reply's age gives it), the wait
    # there for the robot's datagram, the reply.
    parts: list[tuple[float, float, float, float, float]] = []
    for t_rx in rx:
        k = np.searchsorted(deadlines, t_rx)  # the first cycle that begins after it arrived
        if k >= len(cycles):
            break
        if k == 0:
            continue
        deadline, compute_us = cycles[k]
        out = deadline + int(compute_us * 1e3)  # the cycle's target leaves the loop
        j = np.searchsorted(t_target, out)  # the first reply carrying it
        if j >= len(t_target):
            break
        lat.append((reply_at[j] + reply[j] * 1e3 - t_rx) / 1e6)
        parts.append(
            (
                (deadline - t_rx) / 1e6,
                compute_us / 1e3,
                (t_target[j] - out) / 1e6,
                (reply_at[j] - t_target[j]) / 1e6,
                reply[j] / 1e3,
            )
        )
    e2e = np.array(lat)
    p = np.array(parts)
    names = ("imu_to_cycle", "compute", "hop_to_driver", "wait_at_driver", "reply")
    return {
        "end_to_end_samples": int(e2e.size),
        "end_to_end_ms_median": round(float(np.median(e2e)), 3),
        "end_to_end_ms_p99": round(float(np.percentile(e2e, 99)), 3),
        "end_to_end_ms_max": round(float(e2e.max()), 3),
        "end_to_end_parts_ms_median": {
            n: round(float(np.median(p[:, i])), 3) for i, n in enumerate(names)
        },
        "end_to_end_parts_ms_p99": {
            n: round(float(np.percentile(p[:, i], 99)), 3) for i, n in enumerate(names)
        },
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per phase")
    parser.add_argument("--rate", type=float, default=250.0, help="loop rate, Hz")
    parser.add_argument("--realtime", action="store_true", help="SCHED_FIFO if permitted")
    parser.add_argument("--no-load", action="store_true", help="skip the loaded phase")
    parser.add_argument(
        "--no-e2e", action="store_true", help="skip the end-to-end run through the emulated cell"
    )


def _start_floor(duration_s: float, rate_hz: float, spin_us: float, realtime: bool) -> Any:
    cmd = [sys.executable, "-m", "bench._floor", str(duration_s), str(rate_hz),
           "--spin-us", str(spin_us)] + (["--realtime"] if realtime else [])  # fmt: skip
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _floor_result(proc: Any, loop_ratio: float) -> dict[str, Any]:
    out, err = proc.communicate(timeout=120)
    if proc.returncode != 0:
        return {"floor_error": err.strip()[-300:]}
    floor = json.loads(out)
    res = {f"floor_{k}": v for k, v in floor.items() if k != "scheduling"}
    ratio = floor["missed_deadline_ratio"]
    res["missed_vs_floor"] = round(loop_ratio / ratio, 2) if ratio > 0 else None
    return res


def _phase(duration_s: float, rate_hz: float, realtime: bool) -> dict[str, Any]:
    cell = PerfectCell()
    if cell.select("paper") != "":
        raise RuntimeError("the paper scenario is not reachable in the default cell")
    # Percentiles over every cycle of the phase (the history), not the loop's rolling window,
    # which stays the loop's own: its status figures are computed on the cycle's thread.
    periodic = Periodic(rate_hz, spin_us=cell.cfg.loop.spin_us, history=True)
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

    floor = _start_floor(duration_s, rate_hz, cell.cfg.loop.spin_us, realtime)
    try:
        stats = periodic.run(step, should_stop=lambda: time.perf_counter() > t_end)
    except BaseException:
        floor.kill()
        raise
    assert periodic.history is not None
    lat = np.asarray(periodic.history[0], dtype=float) / 1e3
    comp = np.asarray(periodic.history[1], dtype=float) / 1e3
    res = {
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
    res.update(_floor_result(floor, stats.missed_ratio))
    return res


def run(args: argparse.Namespace) -> dict[str, Any]:
    sched = try_realtime() if args.realtime else "normal (no --realtime)"
    out: dict[str, Any] = {"duration_s": args.duration, "rate_hz": args.rate, "scheduling": sched}
    out.update(_phase(args.duration, args.rate, args.realtime))
    if not args.no_load:
        burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        try:
            loaded = _phase(args.duration, args.rate, args.realtime)
        finally:
            burner.kill()
            burner.wait()
        out.update({f"loaded_{k}": v for k, v in loaded.items()})
    if args.no_e2e:
        out["end_to_end_ms_p99"] = None
    else:
        out.update(_end_to_end())
    return out
