"""Flight-core speed: a control step (law + mixer), an RK4 step, the paper run's real-time factor.

Each figure is timed per call with ``perf_counter_ns`` over many calls and
reported as median and p99 (µs); the real-time factor is the median of
several full closed-loop paper runs (simulated seconds per wall second).
"""

from __future__ import annotations

import argparse
import gc
import statistics
import time
from typing import Any

import numpy as np

from bench._stats import summary_us
from controller.backstepping import Backstepping, ControllerState, Measured, Reference
from controller.closed_loop import COL, simulate, warm_up
from controller.params import PAPER_VEHICLE
from controller.scenario import PAPER
from controller.vehicle import VehicleModel, euler_rates

DESCRIPTION = "control step, RK4 step (median/p99 µs), paper run speed (× real time)"

TARGETS = {"control_step_us_median": 20.0, "paper_realtime_factor": 200.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--calls", type=int, default=20000, help="timed calls per kernel")
    parser.add_argument("--runs", type=int, default=7, help="paper runs for the real-time factor")


def run(args: argparse.Namespace) -> dict[str, Any]:
    warm_up()
    trace = simulate(PAPER)  # states and references that a real run visits
    rows = trace.data
    law = Backstepping(PAPER_VEHICLE)
    inputs = []
    # Python floats, as the loop hands them over (x.tolist()): numpy scalars are slower.
    for r in rows[:: max(1, len(rows) // 1000)].tolist():
        phi, theta = r[COL["roll_rad"]], r[COL["pitch_rad"]]
        meas = Measured(
            (r[1], r[2], r[3]),
            (r[4], r[5], r[6]),
            (phi, theta, r[COL["yaw_rad"]]),
            euler_rates(phi, theta, r[10], r[11], r[12]),
            -r[13] + r[14] - r[15] + r[16],
        )
        ref = Reference(
            (r[COL["x_ref_m"]], r[COL["y_ref_m"]], r[COL["z_ref_m"]]),
            (r[COL["vx_ref_mps"]], r[COL["vy_ref_mps"]], r[COL["vz_ref_mps"]]),
            (0.0, 0.0, 0.0),
            PAPER.start_yaw_rad,  # the run's heading (a zero yaw reference would saturate)
        )
        inputs.append((meas, ref))

    gc.collect()
    gc.disable()
    try:
        clock = time.perf_counter_ns
        control_ns = []
        state = ControllerState()
        n = len(inputs)
        for i in range(args.calls):
            meas, ref = inputs[i % n]
            t0 = clock()
            law.step(meas, ref, state, 0.004)
            control_ns.append(clock() - t0)

        model = VehicleModel.from_params(PAPER_VEHICLE)
        x = np.ascontiguousarray(rows[len(rows) // 2, 1:17])
        w_cmd = np.ascontiguousarray(
            rows[len(rows) // 2, COL["rotor1_cmd_rad_s"] : COL["rotor4_cmd_rad_s"] + 1]
        )
        wind = np.zeros(3)
        rk4_ns = []
        for _ in range(args.calls):
            t0 = clock()
            model.advance(x, w_cmd, wind, 0.001, 1)
            rk4_ns.append(clock() - t0)
        period_ns = []
        for _ in range(args.calls):
            t0 = clock()
            model.advance(x, w_cmd, wind, 0.001, 4)
            period_ns.append(clock() - t0)
    finally:
        gc.enable()

    factors = []
    for _ in range(args.runs):
        start = time.perf_counter()
        tr = simulate(PAPER)
        wall = time.perf_counter() - start
        factors.append(tr.metrics()["sim_time_s"] / wall)

    out: dict[str, Any] = {}
    out.update(summary_us(control_ns, "control_step"))
    out.update(summary_us(rk4_ns, "rk4_step"))
    out.update(summary_us(period_ns, "physics_4ms"))
    out["paper_realtime_factor"] = round(statistics.median(factors), 1)
    out["paper_realtime_factor_min"] = round(min(factors), 1)
    out["control_vs_rk4_ratio"] = round(
        out["control_step_us_median"] / out["rk4_step_us_median"], 2
    )
    out["calls"] = args.calls
    out["runs"] = args.runs
    out["meets_targets"] = (
        out["control_step_us_median"] <= TARGETS["control_step_us_median"]
        and out["paper_realtime_factor"] >= TARGETS["paper_realtime_factor"]
    )
    return out
