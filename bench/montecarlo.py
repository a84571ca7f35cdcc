"""Monte Carlo throughput: runs per second on every core, and the flight computer's cycle cost.

Two figures, measured in one invocation:

* ``runs_per_s``: ``--runs`` seeds of ``--scenario`` flown through the whole
  loop (sensors, estimators, mission, law, vehicle) by ``--jobs`` processes
  (default: every core), as ``hilgw montecarlo`` runs them; also per core and
  as simulated seconds per wall second;
* ``flight_computer_step_us``: one ``FlightComputer.step`` (the per-cycle
  call the real-time loop will make), timed with ``perf_counter_ns`` over a
  whole run, median and p99, beside the whole simulated cycle (sensors and
  physics included) and the law alone, as ratios in the same run.
"""

from __future__ import annotations

import argparse
import gc
import os
import time
from typing import Any

from bench._stats import summary_us
from controller.closed_loop import warm_up
from controller.flight_computer import FlightComputer
from controller.flight_sim import fly
from controller.scenario_spec import load_scenario

DESCRIPTION = "Monte Carlo runs/s on every core; FlightComputer.step cost (median/p99 µs)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="calm", help="scenario (default calm)")
    parser.add_argument("--runs", type=int, default=8, help="seeds flown for runs/s (default 8)")
    parser.add_argument("--jobs", type=int, default=0, help="processes (default: every core)")


def run(args: argparse.Namespace) -> dict[str, Any]:
    from gateway.commands.montecarlo import run_parallel

    spec = load_scenario(args.scenario)
    warm_up()
    fly(spec, 0, record=False)  # compile / load every kernel once

    # Per-cycle cost of the flight computer, timed inside one whole run.
    samples: list[int] = []
    orig = FlightComputer.step
    clock = time.perf_counter_ns

    def timed(self: FlightComputer, *a: Any, **k: Any) -> Any:
        t0 = clock()
        out = orig(self, *a, **k)
        samples.append(clock() - t0)
        return out

    gc.collect()
    FlightComputer.step = timed  # type: ignore[method-assign]
    try:
        t0 = time.perf_counter()
        one = fly(spec, 1, record=False)
        one_wall = time.perf_counter() - t0
    finally:
        FlightComputer.step = orig  # type: ignore[method-assign]

    runs, wall, jobs = run_parallel(spec, range(100, 100 + args.runs), args.jobs)
    sim_s = sum(r["sim_time_s"] for r in runs)
    out: dict[str, Any] = {"scenario": spec.name}
    out.update(summary_us(samples, "flight_computer_step"))
    cycle_us = one_wall / one.cycles * 1e6
    out["simulated_cycle_us_mean"] = round(cycle_us, 2)
    out["flight_computer_share_of_cycle"] = round(
        out["flight_computer_step_us_median"] / cycle_us, 3
    )
    out["single_run_realtime_factor"] = round(one.sim_time_s / one_wall, 1)
    out["runs"] = len(runs)
    out["jobs"] = jobs
    out["cores"] = os.cpu_count()
    out["wall_time_s"] = round(wall, 3)
    out["runs_per_s"] = round(len(runs) / wall, 3)
    out["runs_per_s_per_job"] = round(len(runs) / wall / jobs, 3)
    out["sim_seconds_per_wall_second"] = round(sim_s / wall, 1)
    out["mean_sim_time_per_run_s"] = round(sim_s / len(runs), 2)
    out["success_rate"] = sum(1 for r in runs if r["success"]) / len(runs)
    return out
