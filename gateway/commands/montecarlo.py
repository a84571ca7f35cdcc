"""``hilgw montecarlo --scenario X --runs N``: fly N seeds of a scenario on every core, report.

Each seed is one realisation of the scenario (sea phases, sensor noise,
start and wind dispersions) flown through the whole loop
(:func:`controller.flight_sim.fly`). The runs are spread over ``--jobs``
processes (default: every core), with progress on stderr. The report folder
holds ``summary.json`` (the figures, also printed by ``--json``),
``runs.jsonl`` (one line per run: touchdown, phases, events, estimator
RMSE), ``report.md`` and its PNG figures (touchdown scatter, error and
speed histograms, phase timelines). Exit status 1 when the scenario has
targets (calm, ss4, deck-5mps) and misses one.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from controller.montecarlo import run_seed, summarize
from controller.scenario_spec import ScenarioSpec, load_scenario, parse_scenario
from hilmsg.errors import ConfigError

_SPEC: ScenarioSpec | None = None


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "montecarlo",
        help="fly many seeds of a scenario on every core; report (Markdown, PNG, JSON)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scenario", default="calm", help="built-in name or a .toml file")
    p.add_argument("--runs", type=int, default=100, help="number of seeds (default 100)")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--jobs", type=int, default=0, help="worker processes (default: every core)")
    p.add_argument("--out", type=Path, default=None, help="report folder (default runs/mc-...)")
    p.add_argument("--json", action="store_true", help="print the summary JSON on stdout")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=run)


def _init(spec_json: str) -> None:
    global _SPEC
    _SPEC = parse_scenario(json.loads(spec_json))


def _one(seed: int) -> dict[str, Any]:
    assert _SPEC is not None
    return run_seed(_SPEC, seed)


def run_parallel(
    spec: ScenarioSpec,
    seeds: Iterable[int],
    jobs: int = 0,
    progress: Callable[[int, int, int], None] | None = None,
) -> tuple[list[dict[str, Any]], float, int]:
    """(runs sorted by seed, wall time s, jobs used): every seed flown, ``jobs`` processes."""
    seeds = list(seeds)
    jobs = jobs or os.cpu_count() or 1
    jobs = max(1, min(jobs, len(seeds)))
    spec_json = json.dumps(spec.model_dump(mode="json"))
    t0 = time.perf_counter()
    out: list[dict[str, Any]] = []
    ok = 0
    if jobs == 1:
        _init(spec_json)
        it: Iterable[dict[str, Any]] = (_one(s) for s in seeds)
        pool = None
    else:
        # fork: the workers inherit the compiled kernels already loaded in this process.
        ctx = mp.get_context("fork")
        pool = ctx.Pool(jobs, initializer=_init, initargs=(spec_json,))
        it = pool.imap_unordered(_one, seeds, chunksize=1)
    try:
        for r in it:
            out.append(r)
            ok += bool(r["success"])
            if progress is not None:
                progress(len(out), len(seeds), ok)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    out.sort(key=lambda r: r["seed"])
    return out, time.perf_counter() - t0, jobs


def _progress_printer(t0: float) -> Callable[[int, int, int], None]:
    tty = sys.stderr.isatty()
    last = [-1]

    def show(done: int, total: int, ok: int) -> None:
        step = max(1, total // 10)
        if not tty and done % step and done != total:
            return
        el = time.perf_counter() - t0
        rate = done / el if el > 0 else 0.0
        eta = (total - done) / rate if rate > 0 else 0.0
        msg = f"  {done:>5}/{total} runs  success {ok}/{done}  {rate:5.2f} runs/s  ETA {eta:5.0f} s"
        if tty:
            sys.stderr.write("\r" + msg + ("\n" if done == total else ""))
        elif done != last[0]:
            sys.stderr.write(msg + "\n")
        last[0] = done
        sys.stderr.flush()

    return show


def run(args: argparse.Namespace) -> int:
    try:
        spec = load_scenario(args.scenario)
    except ConfigError as exc:
        print(f"hilgw montecarlo: {exc}", file=sys.stderr)
        return 2
    if args.runs < 1:
        print("hilgw montecarlo: --runs must be ≥ 1", file=sys.stderr)
        return 2
    from controller.closed_loop import warm_up
    from controller.flight_sim import fly

    log = sys.stderr
    out_dir: Path = args.out or Path("runs") / (f"mc-{spec.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    seeds = range(args.seed, args.seed + args.runs)
    print(
        f"Monte Carlo '{spec.name}': {args.runs} seeds from {args.seed}, "
        f"{args.jobs or os.cpu_count()} jobs",
        file=log,
    )
    warm_up()
    fly(spec, args.seed, record=False)  # compiles/loads every kernel before the workers fork
    t0 = time.perf_counter()
    runs, wall, jobs = run_parallel(spec, seeds, args.jobs, _progress_printer(t0))
    summary = summarize(spec, runs, wall, jobs)
    summary["report_dir"] = str(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with (out_dir / "runs.jsonl").open("w") as f:
        for r in runs:
            f.write(json.dumps(r) + "\n")
    figures: list[str] = []
    if not args.no_plots:
        from gateway.plots import montecarlo_figures

        figures = [p.name for p in montecarlo_figures(spec.name, runs, summary, out_dir)]
    summary["figures"] = figures
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out_dir / "report.md").write_text(report_markdown(spec, summary, runs, figures))
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print_summary(summary)
    return 0 if summary.get("targets_met", True) else 1


def _f(v: Any, scale: float = 1.0, fmt: str = "{:.3f}") -> str:
    return "—" if v is None else fmt.format(v * scale)


def print_summary(s: dict[str, Any]) -> None:
    print()
    print(f"  scenario                 {s['scenario']}  ({s['runs']} runs, {s['jobs']} jobs)")
    print(f"  success rate             {100 * s['success_rate']:.1f} %")
    print(
        f"  touchdown error          mean {_f(s['touchdown_error_mean_m'], 100, '{:.1f}')} cm, "
        f"RMS {_f(s['touchdown_error_rms_m'], 100, '{:.1f}')} cm, "
        f"p95 {_f(s['touchdown_error_p95_m'], 100, '{:.1f}')} cm"
    )
    print(
        f"  contact speed p95        vertical {_f(s['vertical_speed_p95_mps'], 1, '{:.2f}')} m/s, "
        f"horizontal {_f(s['horizontal_speed_p95_mps'], 1, '{:.2f}')} m/s"
    )
    print(f"  time to land (median)    {_f(s['time_to_land_median_s'], 1, '{:.1f}')} s")
    print(
        f"  missed approaches        {s['missed_approaches']}   marker losses {s['marker_losses']}"
        f"   aborts {s['aborts']}"
    )
    for k, ok in s.get("targets", {}).items():
        print(f"  target  {k:<32} {'met' if ok else 'MISSED'}")
    print(f"  wall time                {s['wall_time_s']:.1f} s ({s['runs_per_s']:.2f} runs/s)")
    print(f"  report                   {s['report_dir']}/report.md")
    print()


def report_markdown(
    spec: ScenarioSpec, s: dict[str, Any], runs: list[dict[str, Any]], figures: list[str]
) -> str:
    """The report a control researcher reads: definitions, figures, tables."""
    succ = spec.success
    lines = [
        f"# Monte Carlo: `{spec.name}`",
        "",
        f"{spec.description}",
        "",
        f"{s['runs']} seeds ({s['seeds'][0]}–{s['seeds'][1]}), each a realisation of the scenario "
        "(sea phases, sensor noise, start and wind dispersions) flown through the whole loop: "
        "simulated sensors → error-state EKF and deck estimator → approach state machine → "
        "backstepping → vehicle model (RK4, 1 kHz). "
        f"Command: `hilgw montecarlo --scenario {spec.name} --runs {s['runs']} "
        f"--seed {s['seeds'][0]}`.",
        "",
        "## Results",
        "",
        "| figure | value |",
        "|---|---|",
        f"| success rate | {100 * s['success_rate']:.1f} % ({s['successes']}/{s['runs']}) |",
        "| touchdown error mean / RMS / p95 / max | "
        + " / ".join(
            _f(s[k], 100, "{:.2f}")
            for k in (
                "touchdown_error_mean_m",
                "touchdown_error_rms_m",
                "touchdown_error_p95_m",
                "touchdown_error_max_m",
            )
        )
        + " cm |",
        "| vertical contact speed mean / p95 / max | "
        + " / ".join(
            _f(s[k], 1, "{:.3f}")
            for k in ("vertical_speed_mean_mps", "vertical_speed_p95_mps", "vertical_speed_max_mps")
        )
        + " m/s |",
        f"| horizontal contact speed p95 | {_f(s['horizontal_speed_p95_mps'], 1, '{:.3f}')} m/s |",
        f"| relative tilt at contact p95 | {_f(s['relative_tilt_p95_deg'], 1, '{:.2f}')}° |",
        f"| time to land median / p95 | {_f(s['time_to_land_median_s'], 1, '{:.1f}')} / "
        f"{_f(s['time_to_land_p95_s'], 1, '{:.1f}')} s |",
        f"| missed approaches (runs with one) | {s['missed_approaches']} "
        f"({s['runs_with_missed_approach']}) |",
        f"| marker losses | {s['marker_losses']} |",
        f"| searches (patterns flown) | {s['searches']} |",
        f"| aborts | {s['aborts']} |",
        "",
    ]
    if s.get("targets"):
        lines += ["### Targets", "", "| target | met |", "|---|---|"]
        lines += [f"| {k} | {'yes' if v else '**no**'} |" for k, v in s["targets"].items()]
        lines.append("")
    if s["failures"]:
        lines += ["### Failures", "", "| outcome | runs |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in s["failures"].items()]
        lines.append("")
    lines += ["### Estimator RMSE (mean over runs)", "", "| quantity | RMSE |", "|---|---|"]
    for k, v in s["estimator_rmse"].items():
        lines.append(f"| {k.removesuffix('_rmse')} | {_f(v, 1, '{:.4f}')} |")
    lines.append("")
    if figures:
        lines += ["## Figures", ""]
        captions = {
            "touchdown_scatter.png": "Touchdown points relative to the deck centre (W axes); "
            "the circle is the success radius.",
            "touchdown_histograms.png": "Touchdown error, relative vertical and horizontal "
            "speed at contact, time to land.",
            "phase_timelines.png": "Phase of the approach procedure against time, one row per run.",
        }
        for f in figures:
            lines += [f"![{f}]({f})", "", captions.get(f, ""), ""]
    lines += [
        "## Definitions",
        "",
        "- **Touchdown**: the first instant the landing gear (the centre of mass "
        f"{spec.mission.gear_height_m} m lower) meets the deck's surface plane within "
        f"{spec.deck.size_m} m of its centre. Errors and speeds are the truth at that instant, "
        "relative to the deck's surface point.",
        "- **Touchdown error**: horizontal distance from the centre of mass to the deck centre; "
        "statistics over the runs that touched down.",
        "- **Success**: touchdown while the flight computer is in APPROACH (a planned landing) "
        f"with error ≤ {succ.max_horizontal_error_m} m, vertical speed ≤ "
        f"{succ.max_vertical_speed_mps} m/s, horizontal speed ≤ "
        f"{succ.max_horizontal_speed_mps} m/s and relative tilt ≤ {succ.max_relative_tilt_deg}°.",
        "- **Marker loss**: a gap of "
        f"{spec.mission.marker_loss_s} s without an accepted camera fix in TRACK, OBSERVE or "
        "APPROACH.",
        "",
        f"Wall time {s['wall_time_s']:.1f} s on {s['jobs']} processes "
        f"({s['runs_per_s']:.2f} runs/s, {s['sim_time_s']:.0f} s simulated).",
        "",
    ]
    return "\n".join(lines)
