"""Monte Carlo throughput: runs per second on every core, and the flight computer's cycle cost.

Two figures, measured in one invocation:

* ``runs_per_s``: ``--runs`` seeds of ``--scenario`` flown through the whole
  loop (sensors, estimators, mission, law, vehicle) by ``--jobs`` processes
  (default: every core), as ``hilgw montecarlo`` runs them; also per core and
  as simulated seconds per wall second;
* ``flight_computer_step_us``: one ``FlightComputer.step`` (the per-cycle
  call the real-time loop will make), timed with ``perf_counter_ns`` over a
  whole run, median and p99, beside the whole simulated cycle (sensors and
  physics included);
* its parts, each timed alone over ``--calls`` calls: one ESKF propagation
  (an IMU sample), a GPS 3-D update (with the history lookup), all deck
  channels predicted, one camera fix into the deck estimator, the law.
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
    parser.add_argument("--calls", type=int, default=20000, help="timed calls per part")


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

    parts = _parts(args.calls)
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
    out.update(parts)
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


def _parts(calls: int) -> dict[str, float]:
    """Median/p99 µs of the flight computer's parts, each timed alone."""
    from controller.backstepping import Backstepping, ControllerState, Measured, Reference
    from controller.deck_estimator import DeckEstimator, DeckEstimatorParams
    from controller.eskf import Eskf
    from controller.params import PAPER_VEHICLE

    clock = time.perf_counter_ns
    out: dict[str, float] = {}
    f = Eskf()
    f.initialize(0.0, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0), (0.0, 0.0, 9.81), 0.0, (1.0,) * 3, 5.0)
    d = DeckEstimator(DeckEstimatorParams(heave_band_rad_s=(1.5, 6.0), heave_sigma_m=0.05))
    d.initialize(0.0, (0.0, 0.0, -2.0), (0.0, 0.0, 0.0), (1e-4,) * 3, 0.01)
    law = Backstepping(PAPER_VEHICLE)
    meas = Measured((0.0, 0.0, 5.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    ref = Reference((0.1, 0.0, 5.0))
    st = ControllerState()
    gc.collect()
    gc.disable()
    try:
        t = 0.0
        prop, gps, deck_p, deck_u, ctrl = [], [], [], [], []
        for _ in range(calls):
            t += 0.004
            a = clock()
            f.propagate(t, (0.01, 0.0, 9.81), (0.001, 0.0, 0.0))
            b = clock()
            f.update_gps(t - 0.1, (0.0, 0.0, 5.0), None, 1.5, 3.0)
            c = clock()
            d.predict(t, (0.0, 0.0, 0.0))
            e = clock()
            d.update_relative(t, t - 0.05, (0.0, 0.0, -2.0), (0.01,) * 3)
            g = clock()
            law.step(meas, ref, st, 0.004)
            h = clock()
            prop.append(b - a)
            gps.append(c - b)
            deck_p.append(e - c)
            deck_u.append(g - e)
            ctrl.append(h - g)
    finally:
        gc.enable()
    for name, s in (
        ("eskf_propagate", prop),
        ("eskf_gps_update", gps),
        ("deck_predict", deck_p),
        ("deck_fix_update", deck_u),
        ("law_step", ctrl),
    ):
        full = summary_us(s, name)
        out[f"{name}_us_median"] = full[f"{name}_us_median"]
        out[f"{name}_us_p99"] = full[f"{name}_us_p99"]
    return out
