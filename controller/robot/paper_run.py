"""The paper's robot run (§5): a straight approach in robot-cell coordinates, through the IK.

Paper §5: "The initial and desired locations are (10337, 2604.6, 571.05) mm and
(592, 2648.4, 3.7) mm", executed offline in RobotStudio with 30 points. The
paper gives only the end points; here the head moves on the straight line
between them with a rest-to-rest quintic time law (zero speed and acceleration
at both ends), level (head z up), heading along the direction of travel, and
the duration is chosen so that the track's peak speed is a fraction of its
limit. The path is streamed through :class:`RealTimeIk` at the loop rate
(250 Hz), exactly as the loop would, so every sample carries a verdict;
:func:`pick_points` then takes N of them evenly in time for the RAPID export.

"Robot-cell coordinates" are taken as the frame R (robot base at track = 0),
which is also the RAPID world frame (``wobj0``) of the export.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.robot.ik import RealTimeIk
from controller.robot.se3 import make_pose, rot_z
from hilmsg.errors import ConfigError
from hilmsg.robot import Verdict

FloatArray = NDArray[np.float64]

__all__ = ["PAPER_END_M", "PAPER_START_M", "PlannedRun", "pick_points", "plan_line"]

PAPER_START_M = (10.337, 2.6046, 0.57105)  # paper §5, robot-cell coordinates
PAPER_END_M = (0.592, 2.6484, 0.0037)


@dataclass(frozen=True, slots=True, eq=False)
class PlannedRun:
    """A joint trajectory from streaming the IK along a Cartesian path.

    ``t_s`` (N,), ``X_RH`` (N, 4, 4) targets, ``q`` (N, nq) commands,
    ``verdicts`` (N,) as ints of :class:`Verdict`, ``position_error_m`` (N,).
    """

    t_s: FloatArray
    X_RH: FloatArray
    q: FloatArray
    qd: FloatArray
    verdicts: NDArray[np.int_]
    position_error_m: FloatArray
    branch: int

    @property
    def feasible(self) -> bool:
        """Every sample REACHABLE (sent as computed, within every limit)."""
        return bool(np.all(self.verdicts == int(Verdict.REACHABLE)))

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])


def quintic(s: FloatArray) -> FloatArray:
    """Rest-to-rest time law ``10s³ − 15s⁴ + 6s⁵`` on s ∈ [0, 1] (peak slope 1.875)."""
    return np.asarray(10 * s**3 - 15 * s**4 + 6 * s**5, dtype=np.float64)


def plan_line(
    ik: RealTimeIk,
    start_m: ArrayLike = PAPER_START_M,
    end_m: ArrayLike = PAPER_END_M,
    heading_rad: float | None = None,
    duration_s: float | None = None,
    track_speed_fraction: float = 0.8,
    rate_hz: float = 250.0,
    reference: ArrayLike | None = None,
) -> PlannedRun:
    """Stream the IK along the straight line from ``start_m`` to ``end_m`` (head in R, m).

    The head is level (z up) and, by default, heads along the direction of
    travel. Without ``duration_s`` the duration makes the peak speed along
    the path ``track_speed_fraction`` of the track's speed limit (or 0.5 m/s
    without a track). The IK is seeded from the closed form at the start,
    nearest ``reference`` (default: arm reaching sideways, A1 = +90°).
    """
    p0 = np.asarray(start_m, dtype=np.float64)
    p1 = np.asarray(end_m, dtype=np.float64)
    delta = p1 - p0
    dist = float(np.linalg.norm(delta))
    if not (dist > 0 and np.all(np.isfinite(delta))):
        raise ConfigError("plan_line: start and end must be finite and distinct")
    track = ik.robot.config.track
    if duration_s is None:
        if not 0.0 < track_speed_fraction <= 1.0:
            raise ConfigError(f"track_speed_fraction must be in (0, 1], got {track_speed_fraction}")
        v_max = (track.speed_max_mps if track is not None else 0.5) * track_speed_fraction
        duration_s = 1.875 * dist / v_max
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ConfigError(f"duration_s must be > 0, got {duration_s!r}")
    if heading_rad is None:
        heading_rad = math.atan2(float(delta[1]), float(delta[0]))
    dt = 1.0 / rate_hz
    n = math.ceil(duration_s / dt) + 1
    t = np.linspace(0.0, duration_s, n)
    h = quintic(t / duration_s)
    R = rot_z(heading_rad)
    X = np.stack([make_pose(R, p0 + hk * delta) for hk in h])
    stream = RealTimeIk(ik.robot, replace(ik.options, dt_s=float(t[1] - t[0])))
    if reference is None:
        ref = 0.5 * (ik.robot.config.lower_margin + ik.robot.config.upper_margin)
        ref[1 if track is not None else 0] = math.pi / 2  # A1: sideways, abeam of the track
        if track is not None:
            ref[0] = float(np.dot(p0, track.axis_R))
    else:
        ref = np.asarray(reference, dtype=np.float64)
    state = stream.seed(X[0], reference=ref)
    q = np.empty((n, ik.robot.nq))
    qd = np.empty_like(q)
    verdicts = np.empty(n, dtype=np.int_)
    err = np.empty(n)
    for k in range(n):
        state, res = stream.step(state, X[k])
        q[k], qd[k], verdicts[k], err[k] = res.q, res.qd, int(res.verdict), res.position_error_m
    return PlannedRun(t, X, q, qd, verdicts, err, state.branch)


def pick_points(run: PlannedRun, count: int) -> NDArray[np.int_]:
    """Indices of ``count`` samples evenly spaced in time, first and last included."""
    if count < 2:
        raise ConfigError(f"need at least 2 points, got {count}")
    if count > run.t_s.size:
        raise ConfigError(f"{count} points requested, the run has {run.t_s.size} samples")
    times = np.linspace(0.0, run.duration_s, count)
    return np.asarray(np.searchsorted(run.t_s, times - 1e-12), dtype=np.int_)
