"""Golden runs of the flight core: what the paper's scenarios must fly, sample by sample.

Regenerate (only when a change of behaviour is intended, and say why in the
commit): ``python -m tests.controller.golden_runs``.
"""

import json
from pathlib import Path

import numpy as np

from controller.closed_loop import SimOptions, Trace, simulate
from controller.scenario import BUILTIN

GOLDEN_DIR = Path(__file__).parent / "golden"
SAMPLE_EVERY_S = 0.5
# Tolerances that mean something: a quarter millimetre on position and 0.005° on
# attitude. Across machines the run reproduces to ~1e-9; each paper slip that
# does not already break the figures moves the run by ≥ 1.4 mm or 0.02°.
POSITION_TOL_M = 2.5e-4
ATTITUDE_TOL_RAD = np.radians(0.005)


def samples(trace: Trace) -> dict[str, list[list[float]]]:
    t = trace.col("t_s")
    step = round(SAMPLE_EVERY_S / (t[1] - t[0]))
    idx = np.arange(0, len(t), step)
    return {
        "t_s": t[idx].tolist(),
        "p_m": trace.position[idx].tolist(),
        "rpy_rad": trace.cols("roll_rad", "pitch_rad", "yaw_rad")[idx].tolist(),
    }


def golden_deviation(trace: Trace, name: str) -> tuple[float, float]:
    """Max position (m) and attitude (rad) deviation from the committed golden run."""
    golden = json.loads((GOLDEN_DIR / f"{name}.json").read_text())
    got = samples(trace)
    if len(got["t_s"]) != len(golden["t_s"]):
        return float("inf"), float("inf")
    dp = np.abs(np.array(got["p_m"]) - np.array(golden["p_m"]))
    da = np.abs(np.array(got["rpy_rad"]) - np.array(golden["rpy_rad"]))
    return float(np.nanmax(dp)), float(np.nanmax(da))


def regenerate() -> None:
    GOLDEN_DIR.mkdir(exist_ok=True)
    for name in ("paper", "paper-moving"):
        trace = simulate(BUILTIN[name], options=SimOptions())
        data = {"scenario": name, "metrics": trace.metrics(), **samples(trace)}
        (GOLDEN_DIR / f"{name}.json").write_text(json.dumps(data, indent=1) + "\n")
        print(f"wrote {name}: {data['metrics']}")


if __name__ == "__main__":
    regenerate()
