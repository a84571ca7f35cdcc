"""A campaign's figures: the cell's flights against the simulation's, seed by seed.

Each seed is flown twice: through the cell on the head's sensors (its result is the
loop's :class:`~hilmsg.mission.FlightResult`, in the terms of a simulated run) and in
simulation (:func:`controller.montecarlo.run_seed`, the flight of ``hilgw montecarlo``).
Both are judged by the same code (``controller.flight_sim.touchdown_on`` and ``verdict``,
the estimators by ``ErrorSums.add_estimates``), so their difference is the cell's: the
robot's lag, the sampling of the emulated (or real) sensors, the latency of the loop.

The functions here are pure: :mod:`gateway.commands.campaign` flies, these compare.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from controller.montecarlo import summarize
from controller.scenario_spec import ScenarioSpec


def first_parting(cell: dict[str, Any], sim: dict[str, Any]) -> str:
    """Where the two flights part: the first phase (in order of entry) that differs, or
    "" when they go through the same phases."""
    a = [name for _t, name in cell.get("phases", [])]
    b = [name for _t, name in sim.get("phases", [])]
    for i, (x, y) in enumerate(zip(a, b, strict=False)):
        if x != y:
            return f"phase {i + 1}: {x} on the cell, {y} in simulation"
    if len(a) != len(b):
        n = min(len(a), len(b))
        who, rest = ("the cell", a) if len(a) > len(b) else ("simulation", b)
        return f"phase {n + 1}: only {who} goes on, to {rest[n]}"
    return ""


def _td_error(run: dict[str, Any]) -> float | None:
    td = run.get("touchdown")
    return None if td is None else float(td["horizontal_error_m"])


def _phase_times(run: dict[str, Any]) -> dict[str, float]:
    """Time entered, per phase (the first entry of each)."""
    out: dict[str, float] = {}
    for t, name in run.get("phases", []):
        out.setdefault(str(name), float(t))
    return out


def compare_seed(cell: dict[str, Any], sim: dict[str, Any]) -> dict[str, Any]:
    """One seed: the cell's figure minus the simulation's, for each figure both have."""
    e_c, e_s = _td_error(cell), _td_error(sim)
    t_c, t_s = cell.get("time_to_land_s"), sim.get("time_to_land_s")
    pc, ps = _phase_times(cell), _phase_times(sim)
    est_c, est_s = cell.get("estimator", {}), sim.get("estimator", {})
    return {
        "seed": cell.get("seed", sim.get("seed")),
        "cell_success": bool(cell.get("success")),
        "sim_success": bool(sim.get("success")),
        "same_verdict": bool(cell.get("success")) == bool(sim.get("success")),
        "touchdown_error_cell_m": e_c,
        "touchdown_error_sim_m": e_s,
        "touchdown_error_diff_m": None if e_c is None or e_s is None else e_c - e_s,
        "time_to_land_diff_s": None if t_c is None or t_s is None else t_c - t_s,
        "phase_time_diff_s": {k: pc[k] - ps[k] for k in pc if k in ps},
        "position_rmse_diff_m": _diff(est_c, est_s, "position_m_rmse"),
        "deck_relative_horizontal_rmse_diff_m": _diff(
            est_c, est_s, "deck_relative_horizontal_m_rmse"
        ),
        "parting": first_parting(cell, sim),
        "cell_outcome": cell.get("outcome", ""),
        "sim_outcome": sim.get("outcome", ""),
    }


def _diff(a: dict[str, Any], b: dict[str, Any], key: str) -> float | None:
    if key not in a or key not in b:
        return None
    return float(a[key]) - float(b[key])


def _stat(values: list[float | None], q: float) -> float | None:
    v = np.array([x for x in values if x is not None], dtype=float)
    return float(np.percentile(v, q)) if v.size else None


def summarize_campaign(
    spec: ScenarioSpec,
    cell_runs: list[dict[str, Any]],
    sim_runs: list[dict[str, Any]] | None,
    wall_time_s: float,
    flights: list[dict[str, Any]],
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(summary, per-seed rows). The summary has the keys of ``hilgw montecarlo --json`` for
    the cell's flights, the cell's own (aborts by reason, robot lag, driver reply time, flights
    the cell refused) and, with ``sim_runs``, the simulation's summary under ``sim`` and the
    per-seed differences (``cell_vs_sim_…``: of |cell − sim| unless named signed)."""
    summary = summarize(spec, cell_runs, wall_time_s, 1)
    summary.pop("jobs", None)
    aborts = Counter(
        str(r.get("outcome", "")).split("abort: ", 1)[1]
        for r in cell_runs
        if "abort: " in str(r.get("outcome", ""))
    )
    lags = [f["robot_lag_s"] for f in flights if f.get("robot_lag_s") is not None]
    replies = [f["driver_reply_us_p99"] for f in flights if f.get("driver_reply_us_p99")]
    summary.update(
        {
            "flights_asked": len(flights),
            "flights_refused": [
                {"seed": f["seed"], "reason": f["refused"]} for f in flights if f.get("refused")
            ],
            "aborts_by_reason": dict(aborts.most_common()),
            "robot_lag_s_median": _stat(lags, 50),
            "robot_lag_s_max": max(lags) if lags else None,
            "driver_reply_us_p99_median": _stat(replies, 50),
        }
    )
    rows: list[dict[str, Any]] = []
    if sim_runs is not None:
        by_seed = {r["seed"]: r for r in sim_runs}
        rows = [compare_seed(c, by_seed[c["seed"]]) for c in cell_runs if c["seed"] in by_seed]
        sim_summary = summarize(spec, sim_runs, 0.0, 1)
        for k in ("jobs", "wall_time_s", "runs_per_s"):
            sim_summary.pop(k, None)
        absdiff = [
            abs(r["touchdown_error_diff_m"])
            for r in rows
            if r["touchdown_error_diff_m"] is not None
        ]
        summary.update(
            {
                "sim": sim_summary,
                "cell_vs_sim_seeds": len(rows),
                "cell_vs_sim_same_verdict": sum(1 for r in rows if r["same_verdict"]),
                "cell_vs_sim_touchdown_error_diff_m_median": _stat(list(absdiff), 50),
                "cell_vs_sim_touchdown_error_diff_m_p95": _stat(list(absdiff), 95),
                "cell_vs_sim_touchdown_error_diff_m_signed_median": _stat(
                    [r["touchdown_error_diff_m"] for r in rows], 50
                ),
                "cell_vs_sim_time_to_land_diff_s_median": _stat(
                    [r["time_to_land_diff_s"] for r in rows], 50
                ),
                "cell_vs_sim_position_rmse_diff_m_median": _stat(
                    [r["position_rmse_diff_m"] for r in rows], 50
                ),
                "cell_vs_sim_parted": sum(1 for r in rows if r["parting"]),
            }
        )
    return summary, rows


def report_markdown(
    spec: ScenarioSpec,
    summary: dict[str, Any],
    rows: list[dict[str, Any]],
    flights: list[dict[str, Any]],
    figures: list[str],
    command: str,
) -> str:
    """The campaign's report: what was flown, the verdicts, the cell against simulation."""

    def cm(v: Any) -> str:
        return "—" if v is None else f"{100 * float(v):.1f}"

    def s(v: Any, fmt: str = "{:.2f}") -> str:
        return "—" if v is None else fmt.format(float(v))

    sim = summary.get("sim") or {}
    lines = [
        f"# Campaign: `{spec.name}` on the cell against simulation",
        "",
        f"`{command}`",
        "",
        f"{summary['runs']} flights on the head's sensors through one running cell (reset, "
        "select with the seed, ready, arm, fly), then the same seeds in simulation "
        "(`hilgw montecarlo`'s flight). Both are judged by the same code: the touchdown "
        "(horizontal error from the pad centre, closing and sideways speed, tilt) against "
        "the scenario's criteria, the estimators against the model's truth.",
        "",
        "| | cell | simulation |",
        "|---|---|---|",
        f"| success | {summary['successes']} / {summary['runs']} | "
        f"{sim.get('successes', '—')} / {sim.get('runs', '—')} |",
        f"| touchdown error mean / p95, cm | {cm(summary['touchdown_error_mean_m'])} / "
        f"{cm(summary['touchdown_error_p95_m'])} | {cm(sim.get('touchdown_error_mean_m'))} / "
        f"{cm(sim.get('touchdown_error_p95_m'))} |",
        f"| vertical speed p95, m/s | {s(summary['vertical_speed_p95_mps'])} | "
        f"{s(sim.get('vertical_speed_p95_mps'))} |",
        f"| time to land, median, s | {s(summary['time_to_land_median_s'], '{:.1f}')} | "
        f"{s(sim.get('time_to_land_median_s'), '{:.1f}')} |",
        f"| aborts | {summary['aborts']} | {sim.get('aborts', '—')} |",
        "",
        f"Cell against simulation, per seed: |touchdown error difference| median "
        f"{cm(summary.get('cell_vs_sim_touchdown_error_diff_m_median'))} cm, p95 "
        f"{cm(summary.get('cell_vs_sim_touchdown_error_diff_m_p95'))} cm; the same verdict in "
        f"{summary.get('cell_vs_sim_same_verdict', '—')} of "
        f"{summary.get('cell_vs_sim_seeds', '—')} seeds; the phases part in "
        f"{summary.get('cell_vs_sim_parted', '—')}. Robot lag (the head behind the vehicle), "
        f"median {s(summary['robot_lag_s_median'], '{:.3f}')} s.",
        "",
    ]
    if summary["aborts_by_reason"]:
        lines += ["Aborts on the cell, by reason:", ""]
        lines += [f"- {n} × {why}" for why, n in summary["aborts_by_reason"].items()]
        lines.append("")
    if summary["flights_refused"]:
        lines += ["Seeds the cell refused to fly (its pre-arm check):", ""]
        lines += [f"- seed {r['seed']}: {r['reason']}" for r in summary["flights_refused"]]
        lines.append("")
    lines += [f"![{f}]({f})" for f in figures]
    lines += [
        "",
        "| seed | cell | sim | touchdown error cell / sim, cm | time to land diff, s | "
        "where they part | flight |",
        "|---|---|---|---|---|---|---|",
    ]
    folders = {f["seed"]: f.get("folder") or "" for f in flights}
    for r in rows:
        lines.append(
            f"| {r['seed']} | {'ok' if r['cell_success'] else r['cell_outcome']} | "
            f"{'ok' if r['sim_success'] else r['sim_outcome']} | "
            f"{cm(r['touchdown_error_cell_m'])} / {cm(r['touchdown_error_sim_m'])} | "
            f"{s(r['time_to_land_diff_s'])} | {r['parting'] or '—'} | "
            f"{folders.get(r['seed'], '')} |"
        )
    lines.append("")
    return "\n".join(lines)
