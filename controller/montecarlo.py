"""Monte Carlo over seeds: one run's summary and the statistics of many (pure, no I/O).

Definitions (also in ``docs/estimation-and-mission.md``):

* **touchdown**: the first instant the landing gear meets the deck's surface
  over the deck (:mod:`controller.flight_sim`); the errors and speeds are
  the truth at that instant, relative to the deck's surface point;
* **touchdown error**: horizontal distance from the vehicle's centre of mass
  to the deck centre (m); statistics over the runs that touched down;
* **vertical / horizontal speed**: relative speeds at touchdown (m/s,
  vertical positive toward the deck);
* **success**: touchdown in APPROACH within the scenario's ``[success]``
  limits; the success rate is over all runs;
* **time to land**: from the start of the run to touchdown (s);
* **missed approaches / marker losses**: totals over all runs (a marker loss
  is a gap of ``mission.marker_loss_s`` without an accepted fix while in
  TRACK, OBSERVE or APPROACH);
* **estimator RMSE**: per run, then the mean over runs (position, velocity,
  attitude of the vehicle filter; deck-relative position, also during
  marker dropouts).
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import numpy as np

from controller.flight_sim import fly
from controller.scenario_spec import ScenarioSpec

# The targets, at world scale: (key, "≥"/"≤", value).
TARGETS: dict[str, list[tuple[str, str, float]]] = {
    "calm": [("success_rate", "≥", 1.0), ("touchdown_error_p95_m", "≤", 0.05)],
    "ss4": [
        ("success_rate", "≥", 0.99),
        ("touchdown_error_p95_m", "≤", 0.10),
        ("vertical_speed_p95_mps", "≤", 0.5),
    ],
    "deck-5mps": [("success_rate", "≥", 0.95)],
}


def run_seed(spec: ScenarioSpec, seed: int) -> dict[str, Any]:
    """One run's JSON-able summary (no trace)."""
    return fly(spec, seed, record=False).as_dict()


def _pct(a: np.ndarray, q: float) -> float | None:
    return float(np.percentile(a, q)) if a.size else None


def _mean(a: np.ndarray) -> float | None:
    return float(np.mean(a)) if a.size else None


def summarize(
    spec: ScenarioSpec, runs: list[dict[str, Any]], wall_time_s: float, jobs: int
) -> dict[str, Any]:
    """The Monte Carlo figures (the keys of ``hilgw montecarlo --json``)."""
    n = len(runs)
    td = [r["touchdown"] for r in runs if r["touchdown"] is not None]
    err = np.array([t["horizontal_error_m"] for t in td])
    vz = np.array([t["vertical_speed_mps"] for t in td])
    vh = np.array([t["horizontal_speed_mps"] for t in td])
    tilt = np.array([t["relative_tilt_deg"] for t in td])
    ttl = np.array([r["time_to_land_s"] for r in runs if r["time_to_land_s"] is not None])
    ok = sum(1 for r in runs if r["success"])
    failures = Counter(r["outcome"] for r in runs if not r["success"])
    est_keys = sorted({k for r in runs for k in r["estimator"] if k.endswith("_rmse")})
    estimator = {}
    for k in est_keys:
        vals = [r["estimator"][k] for r in runs if k in r["estimator"]]
        vals = [v for v in vals if math.isfinite(v)]
        estimator[k] = float(np.mean(vals)) if vals else None
    out: dict[str, Any] = {
        "scenario": spec.name,
        "runs": n,
        "seeds": [min(r["seed"] for r in runs), max(r["seed"] for r in runs)] if runs else [],
        "successes": ok,
        "success_rate": ok / n if n else 0.0,
        "touchdowns": len(td),
        "touchdown_error_mean_m": _mean(err),
        "touchdown_error_rms_m": float(np.sqrt(np.mean(err**2))) if err.size else None,
        "touchdown_error_p95_m": _pct(err, 95),
        "touchdown_error_max_m": float(err.max()) if err.size else None,
        "vertical_speed_mean_mps": _mean(vz),
        "vertical_speed_p95_mps": _pct(vz, 95),
        "vertical_speed_max_mps": float(vz.max()) if vz.size else None,
        "horizontal_speed_p95_mps": _pct(vh, 95),
        "relative_tilt_p95_deg": _pct(tilt, 95),
        "time_to_land_median_s": float(np.median(ttl)) if ttl.size else None,
        "time_to_land_p95_s": _pct(ttl, 95),
        "missed_approaches": int(sum(r["missed_approaches"] for r in runs)),
        "runs_with_missed_approach": int(sum(1 for r in runs if r["missed_approaches"])),
        "marker_losses": int(sum(r["marker_losses"] for r in runs)),
        "searches": int(sum(r["searches"] for r in runs)),
        "aborts": int(sum(1 for r in runs if "abort" in r["outcome"])),
        "failures": dict(failures.most_common()),
        "estimator_rmse": estimator,
        "sim_time_s": float(sum(r["sim_time_s"] for r in runs)),
        "wall_time_s": wall_time_s,
        "jobs": jobs,
        "runs_per_s": n / wall_time_s if wall_time_s > 0 else None,
        "success_definition": {k: v for k, v in spec.success.model_dump().items()},
    }
    targets = TARGETS.get(spec.name)
    if targets:
        met = {}
        for key, op, value in targets:
            got = out.get(key)
            met[f"{key} {op} {value}"] = got is not None and (
                got >= value if op == "≥" else got <= value
            )
        out["targets"] = met
        out["targets_met"] = all(met.values())
    return out
