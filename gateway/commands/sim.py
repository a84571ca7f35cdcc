"""``hilgw sim --scenario NAME``: fly a scenario on simulated time and write a run folder.

The run folder holds ``trajectory.csv`` (one row per 4 ms control cycle, SI
units in the column names), ``summary.json`` and PNG figures. ``--json``
prints one JSON object on stdout and nothing else.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from controller.closed_loop import COLUMNS, SimOptions, Trace, simulate, warm_up
from controller.params import PAPER_VEHICLE, WingParams
from controller.scenario import BUILTIN, FlightScenario
from controller.wind import WindModel

# Thresholds of issue 2 (what the paper's run must achieve), shown in the summary.
CHECKS = {
    "final_position_error_m": ("≤", 0.02),
    "tracking_rmse_m": ("≤", 0.03),
    "max_tilt_deg": ("≤", 30.0),
}
SYNC_CHECK = ("sync_rmse_m", "≤", 0.02)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "sim",
        help="fly a scenario on simulated time (CSV + figures)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--scenario",
        default="paper",
        choices=sorted(BUILTIN),
        help="scenario to fly (default: paper)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--out", type=Path, default=None, help="run folder (default: runs/sim-...)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-wing", action="store_true", help="switch the wing's aerodynamics off")
    p.add_argument(
        "--ideal-rotors",
        action="store_true",
        help="rotors take the commanded speed at once (no DC motor dynamics)",
    )
    p.add_argument(
        "--wind",
        type=_vec3,
        default=None,
        metavar="X,Y,Z",
        help="steady wind in the world frame, m/s (e.g. 2,0,0)",
    )
    p.set_defaults(func=run)


def _vec3(text: str) -> tuple[float, float, float]:
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in m/s, got {text!r}") from exc
    return (x, y, z)


def run(args: argparse.Namespace) -> int:
    scenario: FlightScenario = BUILTIN[args.scenario]
    if args.wind is not None:
        scenario = dataclasses.replace(scenario, wind=WindModel(steady_mps=args.wind))
    vehicle = PAPER_VEHICLE
    if args.no_wing:
        vehicle = dataclasses.replace(vehicle, wing=WingParams(enabled=False))
    options = SimOptions(motor_dynamics=not args.ideal_rotors)

    out_dir: Path = args.out or Path("runs") / (
        f"sim-{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    log = sys.stderr if args.json else sys.stdout
    print(f"flying '{scenario.name}': {scenario.description}", file=log)
    t0 = time.perf_counter()
    warm_up()
    jit_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    trace = simulate(scenario, vehicle, options)
    wall = time.perf_counter() - t0

    metrics: dict[str, Any] = {"scenario": scenario.name, **trace.metrics()}
    metrics["wall_time_s"] = wall
    metrics["jit_load_s"] = jit_s
    metrics["realtime_factor"] = metrics["sim_time_s"] / wall if wall > 0 else float("inf")
    if not scenario.moving:
        metrics.pop("sync_rmse_m")
    metrics["diverged"] = trace.diverged
    metrics["run_dir"] = str(out_dir)

    out_dir.mkdir(parents=True, exist_ok=True)
    write_csv(trace, out_dir / "trajectory.csv")
    figures: list[str] = []
    if not args.no_plots:
        from gateway.plots import all_figures

        print("writing figures...", file=log)
        figures = [str(p) for p in all_figures(trace, out_dir)]
    metrics["figures"] = figures
    summary = {
        **metrics,
        "options": {
            "wing": vehicle.wing.enabled,
            "motor_dynamics": options.motor_dynamics,
            "control_period_s": options.control_period_s,
            "physics_substeps": options.physics_substeps,
            "wind_mps": list(scenario.wind.steady_mps),
        },
    }
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")

    ok = passes(metrics, scenario.moving)
    if args.json:
        json.dump(metrics, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print_summary(metrics, scenario, ok)
    return 0 if ok else 1


def passes(metrics: dict[str, Any], moving: bool) -> bool:
    checks = list(CHECKS.items())
    if moving:
        checks.append((SYNC_CHECK[0], SYNC_CHECK[1:]))
    return not metrics["diverged"] and all(metrics[k] <= limit for k, (_op, limit) in checks)


def print_summary(m: dict[str, Any], scenario: FlightScenario, ok: bool) -> None:
    rows = [
        ("final error to the platform", m["final_position_error_m"] * 100, "cm", "≤ 2 cm"),
        ("tracking RMSE", m["tracking_rmse_m"] * 100, "cm", "≤ 3 cm"),
        ("tracking max", m["tracking_max_m"] * 100, "cm", ""),
        ("max tilt", m["max_tilt_deg"], "deg", "≤ 30°"),
        ("max rotor speed", m["max_rotor_speed_rad_s"], "rad/s", ""),
    ]
    if scenario.moving:
        rows.insert(2, ("sync RMSE, last 5 s", m["sync_rmse_m"] * 100, "cm", "≤ 2 cm"))
    print()
    print(f"  scenario      {scenario.name}")
    print(
        f"  simulated     {m['sim_time_s']:.1f} s in {m['wall_time_s']:.3f} s wall "
        f"({m['realtime_factor']:.0f}× real time)"
    )
    for label, value, unit, target in rows:
        print(f"  {label:<28} {value:9.3f} {unit:<6} {target}")
    print(f"  verdict       {'PASS' if ok else 'FAIL'}")
    print(f"  run folder    {m['run_dir']}")
    print()


def write_csv(trace: Trace, path: Path) -> None:
    np.savetxt(path, trace.data, delimiter=",", header=",".join(COLUMNS), comments="", fmt="%.9g")
