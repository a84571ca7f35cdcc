"""``hilgw sim --scenario NAME|FILE.toml``: fly a scenario on simulated time, write a run folder.

By default the whole loop flies on sensors and estimates: simulated IMU,
GPS, baro, heading and camera messages → error-state EKF and deck estimator
→ the approach state machine (SEARCH … TOUCHDOWN, FOLLOW) → backstepping →
vehicle model (``controller.flight_sim``); ``--seed`` picks the realisation.
``--ideal`` flies the flight core alone with ideal state knowledge, one
quintic onto the deck (the paper's runs, ``controller.closed_loop``).

The run folder holds ``trajectory.csv`` (one row per 4 ms control cycle, SI
units in the column names), ``summary.json``, ``events.txt`` (every phase
transition with its reason) and PNG figures. ``--json`` prints one JSON
object on stdout and nothing else.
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
from controller.scenario import FlightScenario
from controller.scenario_spec import builtin_names, flight_scenario, load_scenario, with_overrides
from controller.wind import WindModel
from hilmsg.errors import ConfigError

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
        help=f"built-in ({', '.join(builtin_names())}) or a .toml file (default: paper)",
    )
    p.add_argument(
        "--ideal",
        action="store_true",
        help="ideal state knowledge, one quintic onto the deck (the flight core alone)",
    )
    p.add_argument("--seed", type=int, default=0, help="realisation of the scenario (default 0)")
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
    try:
        spec = load_scenario(args.scenario)
        if args.no_wing:
            spec = with_overrides(spec, {"wing": False})
        if args.ideal_rotors:
            spec = with_overrides(spec, {"motor_dynamics": False})
        if args.wind is not None:
            spec = with_overrides(spec, {"wind.steady_mps": list(args.wind)})
    except ConfigError as exc:
        print(f"hilgw sim: {exc}", file=sys.stderr)
        return 2
    if args.ideal:
        scenario = flight_scenario(spec, args.seed)
        if args.wind is not None:
            scenario = dataclasses.replace(scenario, wind=WindModel(steady_mps=args.wind))
        return run_ideal(args, scenario)
    return run_full(args, spec)


def run_ideal(args: argparse.Namespace, scenario: FlightScenario) -> int:
    vehicle = PAPER_VEHICLE
    if args.no_wing:
        vehicle = dataclasses.replace(vehicle, wing=WingParams(enabled=False))
    options = SimOptions(motor_dynamics=not args.ideal_rotors)

    out_dir: Path = args.out or Path("runs") / (
        f"sim-{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    log = sys.stderr if args.json else sys.stdout
    print(f"flying '{scenario.name}' (ideal knowledge): {scenario.description}", file=log)
    t0 = time.perf_counter()
    warm_up()
    jit_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    trace = simulate(scenario, vehicle, options)
    wall = time.perf_counter() - t0

    metrics: dict[str, Any] = {"scenario": scenario.name, "mode": "ideal", **trace.metrics()}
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


def run_full(args: argparse.Namespace, spec: Any) -> int:
    from controller.flight_sim import ALL_COLUMNS, EXTRA_COLUMNS, fly

    out_dir: Path = args.out or Path("runs") / (
        f"sim-{spec.name}-s{args.seed}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    log = sys.stderr if args.json else sys.stdout
    print(
        f"flying '{spec.name}' (seed {args.seed}, sensors and estimates): {spec.description}",
        file=log,
    )
    t0 = time.perf_counter()
    warm_up()
    jit_s = time.perf_counter() - t0
    result = fly(spec, args.seed, record=True)
    summary: dict[str, Any] = {"mode": "full", **result.as_dict()}
    summary["jit_load_s"] = jit_s
    summary["realtime_factor"] = (
        result.sim_time_s / result.wall_time_s if result.wall_time_s > 0 else None
    )
    summary["run_dir"] = str(out_dir)
    trace = result.trace
    out_dir.mkdir(parents=True, exist_ok=True)
    figures: list[str] = []
    if trace is not None and result.extra is not None:
        summary["tracking"] = trace.metrics()
        summary.update(full_figures(trace, result.extra, spec.mission.gear_height_m))
        data = np.hstack([trace.data, result.extra])
        np.savetxt(
            out_dir / "trajectory.csv",
            data,
            delimiter=",",
            header=",".join(ALL_COLUMNS),
            comments="",
            fmt="%.9g",
        )
        if not args.no_plots:
            from gateway.plots import all_figures, flight_figures

            print("writing figures...", file=log)
            cols = {name: result.extra[:, i] for i, name in enumerate(EXTRA_COLUMNS)}
            cols.update({name: trace.data[:, i] for i, name in enumerate(COLUMNS)})
            figures = [str(p) for p in all_figures(trace, out_dir)]
            figures += [str(p) for p in flight_figures(trace.col("t_s"), cols, out_dir)]
    summary["figures"] = figures
    with (out_dir / "events.txt").open("w") as f:
        for t, frm, to, why in result.events:
            f.write(f"{t:9.3f}  {frm:>15} → {to:<15}  {why}\n")
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    if args.json:
        json.dump(summary, sys.stdout, indent=2, default=str)
        sys.stdout.write("\n")
    else:
        print_full_summary(result, out_dir)
        if "tracking_rmse_m" in summary:
            sync = summary["sync_rmse_m"]
            print(
                f"  flight core           tracking RMSE {100 * summary['tracking_rmse_m']:.1f} cm "
                f"(on its estimate {100 * summary['control_tracking_rmse_m']:.1f} cm), "
                f"max tilt {summary['max_tilt_deg']:.1f}°, final error "
                f"{100 * summary['final_position_error_m']:.1f} cm"
                + (f", sync RMSE in FOLLOW {100 * sync:.1f} cm" if sync is not None else "")
            )
    return 0 if result.success else 1


def full_figures(trace: Trace, extra: np.ndarray, gear_height_m: float) -> dict[str, Any]:
    """The flight core's figures of merit (issue 2's keys) for a run on sensors and estimates.

    Over the flying rows only (the reference is undefined before the mission
    starts). ``tracking_rmse_m`` is the true vehicle against its reference: on
    GPS-level navigation it is dominated by the estimate's error, which
    ``control_tracking_rmse_m`` (the estimate against the reference: what the
    law achieves on its own knowledge) separates out. ``final_position_error_m``
    and ``sync_rmse_m`` (FOLLOW, the deck synchronised) are the true contact
    point against the true deck.
    """
    from controller.flight_sim import EXTRA_COLUMNS
    from hilmsg.mission import Phase

    phase = extra[:, EXTRA_COLUMNS.index("phase")]
    flying = phase != float(Phase.IDLE)
    if not flying.any():
        return {}
    flown = Trace(trace.scenario, trace.data[flying])
    m = flown.metrics()
    est = extra[flying][:, [EXTRA_COLUMNS.index(c) for c in ("x_est_m", "y_est_m", "z_est_m")]]
    nav_err = np.linalg.norm(est - flown.reference, axis=1)
    contact = flown.position - flown.deck - np.array([0.0, 0.0, gear_height_m])
    dist = np.linalg.norm(contact, axis=1)
    follow = phase[flying] == float(Phase.FOLLOW)
    out: dict[str, Any] = {
        "final_position_error_m": float(dist[-1]),
        "tracking_rmse_m": m["tracking_rmse_m"],
        "control_tracking_rmse_m": float(np.sqrt(np.nanmean(nav_err**2))),
        "max_tilt_deg": m["max_tilt_deg"],
        "sync_rmse_m": float(np.sqrt(np.mean(dist[follow] ** 2))) if follow.any() else None,
    }
    return out


def print_full_summary(r: Any, out_dir: Path) -> None:
    print()
    for t, frm, to, why in r.events:
        if frm != to:
            print(f"  {t:8.2f} s  {frm:>15} → {to:<15} {why}")
    print()
    td = r.touchdown
    print(f"  outcome               {'SUCCESS' if r.success else 'FAIL'}: {r.outcome}")
    if td is not None:
        print(f"  touchdown at          {td.t_s:.2f} s in {td.phase}")
        print(f"  touchdown error       {100 * td.horizontal_error_m:.2f} cm")
        print(
            f"  contact speed         vertical {td.vertical_speed_mps:.3f} m/s, "
            f"horizontal {td.horizontal_speed_mps:.3f} m/s, tilt {td.relative_tilt_deg:.2f}°"
        )
    print(f"  missed approaches     {r.missed_approaches}   marker losses {r.marker_losses}")
    e = r.estimator
    if "position_m_rmse" in e:
        print(
            f"  vehicle filter RMSE   {e['position_m_rmse']:.3f} m, "
            f"{e['velocity_mps_rmse']:.3f} m/s, {e['attitude_deg_rmse']:.2f}°"
        )
    if "deck_relative_horizontal_m_rmse" in e:
        print(
            f"  deck relative RMSE    {100 * e['deck_relative_horizontal_m_rmse']:.2f} cm "
            f"horizontal, {100 * e['deck_relative_vertical_m_rmse']:.2f} cm vertical"
        )
    print(
        f"  simulated             {r.sim_time_s:.1f} s in {r.wall_time_s:.2f} s wall "
        f"({r.sim_time_s / max(r.wall_time_s, 1e-9):.0f}× real time)"
    )
    print(f"  run folder            {out_dir}")
    print()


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
