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

Targets (issue 14, per phase, each a ``…_ok`` key, all of them ``targets_met``):
missed deadlines ≤ 1.5 × the floor's (``missed_vs_floor`` ≤ 1.5; when the floor
misses none, at most 1), ``max_consecutive_misses`` ≤ max(3, the floor's + 1),
``lateness_us_p99`` ≤ 500. ``longest_overrun_ms`` is that longest run in ms, to
read against the loop's abort on overruns (``overrun_abort_ms``).

``end_to_end_ms_*`` is measured through the real processes: the emulated cell,
the drivers and the loop fly the paper's scenario (``hilgw run --fly paper``),
and from the run's recording, for every IMU sample of the flight: from its arrival on
the MAVLink driver's socket (``rx_ns``) to the EGM reply that carries the target
of the first loop cycle after it (each robot feedback names the target its reply
carried, ``target_stamp_ns``, and how long it had waited at the driver,
``target_age_us``), plus that datagram's reply time; ``end_to_end_parts_ms_*``
split it into parts that add up to it.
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
from gateway.rt import Periodic, normal_scheduling, try_realtime
from hilmsg.command import CommandKind

_BURNER = "import os\nos.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))\nwhile True: pass"

DESCRIPTION = "loop lateness/missed deadlines at 250 Hz, idle and with one core loaded"


def _end_to_end(timeout_s: float = 240.0) -> dict[str, Any]:
    import tempfile
    from pathlib import Path

    from gateway.cell_files import emulated_cell_file
    from gateway.recorder import read_recording

    with tempfile.TemporaryDirectory(prefix="hilgw-bench-") as tmp:
        cell = emulated_cell_file(Path(tmp), cell="bench")
        # Every reply's feedback: each IMU sample is matched to the first reply that carried
        # its cycle's target (the driver's default publishes every other one in flight).
        text = cell.read_text()
        assert "[robot]\n" in text
        cell.write_text(text.replace("[robot]\n", "[robot]\nfeedback_every_datagram = true\n", 1))
        cmd = [sys.executable, "-m", "gateway.cli", "run", "--config", str(cell), "--fly",
               "paper", "--exit", "--timeout", str(timeout_s)]  # fmt: skip
        proc = subprocess.run(
            cmd, capture_output=True, text=True, timeout=timeout_s + 60, check=False
        )
        recordings = sorted(Path(tmp, "runs").glob("*paper*/recording.mcap"))
        if proc.returncode != 0 or not recordings:
            return {"end_to_end_error": (proc.stdout + proc.stderr)[-500:]}
        imu_rx: list[int] = []
        deadlines: list[int] = []  # the armed cycles' stamps (their deadlines)
        # (the carried target's stamp, its arrival at the driver, datagram in, reply µs)
        replies: list[tuple[int, int, int, float]] = []
        for m in read_recording(recordings[-1]):
            d = m.data
            if not isinstance(d, dict):
                continue
            if m.topic.endswith("sensors/imu"):
                imu_rx.append(int(d["rx_ns"]))
            elif m.topic.endswith("loop/state") and d.get("armed"):
                deadlines.append(int(d["stamp_ns"]))
            elif m.topic.endswith("robot/feedback") and d.get("target_stamp_ns", 0) > 0:
                rx = int(d["stamp_ns"])
                t_in = rx - round(float(d["target_age_us"]) * 1e3)
                replies.append((int(d["target_stamp_ns"]), t_in, rx, float(d["reply_us"])))
    return end_to_end_figures(imu_rx, deadlines, replies)


_PARTS = ("imu_to_cycle", "cycle_to_driver", "wait_at_driver", "reply")


def end_to_end_figures(
    imu_rx: list[int], deadlines: list[int], replies: list[tuple[int, int, int, float]]
) -> dict[str, Any]:
    """Each IMU sample's path, from the recorded stamps.

    ``replies``: (stamp of the loop target the reply carried, that target's arrival at the
    driver, the robot datagram's arrival, reply µs), one per EGM reply that streamed a
    target. A sample reaches the robot in the first reply carrying the target of the first
    cycle that began after it, or of any later cycle (a later target reflects it too). Its
    parts (ms) add up to the whole: the wait for that cycle's deadline, the cycle until its
    target reached the driver (compute, publish, the Zenoh hop), the target's wait there
    for the robot's datagram, the reply.
    """
    rx = np.sort(np.array(imu_rx, dtype=np.int64))
    dl = np.sort(np.array(deadlines, dtype=np.int64))
    replies = sorted(replies, key=lambda r: r[2])  # by datagram arrival
    # For a reply, the newest target stamp carried so far (targets are streamed in order, a
    # reply that carries cycle k's target is the first to reflect every cycle up to k).
    carried = np.maximum.accumulate(np.array([r[0] for r in replies], dtype=np.int64))
    lat: list[float] = []
    parts: list[tuple[float, float, float, float]] = []
    for t_rx in rx:
        k = int(np.searchsorted(dl, t_rx))  # the first cycle that begins after it arrived
        if k == 0:
            continue  # before the armed flight
        if k >= dl.size:
            break
        j = int(np.searchsorted(carried, dl[k]))  # the first reply carrying it (or newer)
        if j >= len(replies):
            break
        _stamp, t_in, t_dg, reply_us = replies[j]
        t_out = t_dg + reply_us * 1e3
        lat.append((t_out - t_rx) / 1e6)
        parts.append(
            ((dl[k] - t_rx) / 1e6, (t_in - dl[k]) / 1e6, (t_dg - t_in) / 1e6, reply_us / 1e3)
        )
    if not lat:
        return {"end_to_end_error": "no IMU sample reached a streamed EGM reply"}
    e2e = np.array(lat)
    p = np.array(parts)
    return {
        "end_to_end_samples": int(e2e.size),
        "end_to_end_ms_median": round(float(np.median(e2e)), 3),
        "end_to_end_ms_p99": round(float(np.percentile(e2e, 99)), 3),
        "end_to_end_ms_max": round(float(e2e.max()), 3),
        "end_to_end_parts_ms_median": {
            n: round(float(np.median(p[:, i])), 3) for i, n in enumerate(_PARTS)
        },
        "end_to_end_parts_ms_p99": {
            n: round(float(np.percentile(p[:, i], 99)), 3) for i, n in enumerate(_PARTS)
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
        "longest_overrun_ms": round(stats.max_consecutive_misses * 1e3 / rate_hz, 1),
        "overrun_abort_ms": cell.cfg.loop.overrun_abort_ms,
        "flights": flights[0],
    }
    res.update(_floor_result(floor, stats.missed_ratio))
    return res


# Issue 14's targets, against the floor measured in the same minutes (absolute figures on
# this VM are set by its own stalls): per phase, the loop misses at most 1.5x what the
# empty cycle misses (at least 1.5 misses' worth when the floor misses none), its longest
# run of misses is at most the floor's + 1 (and never needs to be below 3), and its
# cycles start within 500 us at p99.
LATENESS_P99_TARGET_US = 500.0
MISSED_VS_FLOOR_TARGET = 1.5


def targets(res: dict[str, Any], prefix: str = "") -> dict[str, bool]:
    """Each target of one phase (keys of ``res`` with ``prefix``): met or not."""
    floor_missed = res.get(f"{prefix}floor_missed_deadlines")
    floor_run = res.get(f"{prefix}floor_max_consecutive_misses")
    missed = res[f"{prefix}missed_deadlines"]
    run = res[f"{prefix}max_consecutive_misses"]
    return {
        f"{prefix}missed_vs_floor_ok": floor_missed is not None
        and missed <= MISSED_VS_FLOOR_TARGET * max(floor_missed, 1),
        f"{prefix}max_consecutive_misses_ok": floor_run is not None
        and run <= max(3, floor_run + 1),
        f"{prefix}lateness_p99_ok": res[f"{prefix}lateness_us_p99"] <= LATENESS_P99_TARGET_US,
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    sched = try_realtime() if args.realtime else "normal (no --realtime)"
    out: dict[str, Any] = {"duration_s": args.duration, "rate_hz": args.rate, "scheduling": sched}
    out.update(_phase(args.duration, args.rate, args.realtime))
    if not args.no_load:
        # An ordinary busy process (it drops the SCHED_FIFO it would inherit from here).
        burner = subprocess.Popen([sys.executable, "-c", _BURNER])
        try:
            loaded = _phase(args.duration, args.rate, args.realtime)
        finally:
            burner.kill()
            burner.wait()
        out.update({f"loaded_{k}": v for k, v in loaded.items()})
    met = targets(out)
    if not args.no_load:
        met.update(targets(out, "loaded_"))
    out.update(met)
    out["targets_met"] = all(met.values())
    if args.no_e2e:
        out["end_to_end_ms_p99"] = None
    else:
        # The flight starts as an operator starts it, from an ordinary shell: its processes
        # set their own real-time policies (the loop, the EGM endpoint), nothing inherited.
        normal_scheduling()
        out.update(_end_to_end())
    return out
