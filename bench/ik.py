"""``hilgw bench ik``: robot IK per 250 Hz tick, Stewart IK/FK, and ikpy on the same targets.

* **Robot.** The paper's run (§5, straight line on the track, rest-to-rest
  quintic) with a deck-like oscillation of the head superimposed (±5 cm
  heave at 0.5 Hz, ±3° roll at 0.3 Hz, faded in over 2 s), streamed through
  :meth:`RealTimeIk.step` at 250 Hz: the whole per-cycle path with its checks
  (window, limits, branch, verdict). ``ik_failures`` counts ticks that are not
  REACHABLE. Errors are of the commanded pose against the target.
* **ikpy** (what a Python user would reach for): the same chain (track +
  six axes + tool, built from the same parameters), on the same targets: a
  contiguous window of ticks at the fastest part of the run, warm-started
  from its previous solution as ours is. On that window the two solve the
  same blocks of 50 ticks in turn (ours replayed from the streamed states),
  so that both see the same machine load while each runs warm, as in a loop;
  ``speedup_vs_ikpy`` is the ratio of the two medians there.
* **Stewart.** Closed-form IK (``leg_lengths``) and warm-started Newton–Raphson
  FK on a 250 Hz deck motion of the example lab hexapod.

Medians and p99 in µs (``bench/_stats.py``); the garbage collector is paused
while timing.
"""

from __future__ import annotations

import argparse
import gc
import math
import platform
import warnings
from time import perf_counter_ns as perf_ns
from typing import Any

import numpy as np

from bench._stats import summary_us

BLOCK = 50  # ticks per interleaved block (ours, then ikpy) in the side-by-side window
DESCRIPTION = "robot IK per tick (+ checks), Stewart IK/FK, ikpy side by side (median, p99)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ikpy-ticks", type=int, default=300, help="ticks solved by ikpy too")
    parser.add_argument("--stewart-samples", type=int, default=5000)
    parser.add_argument("--repeat", type=int, default=1, help="robot passes over the run")


def _robot_targets(ik: Any, dt: float) -> tuple[np.ndarray, np.ndarray]:
    from controller.robot.paper_run import PAPER_END_M, PAPER_START_M, quintic
    from controller.robot.se3 import make_pose, rot_x, rot_z

    p0, p1 = np.array(PAPER_START_M), np.array(PAPER_END_M)
    delta = p1 - p0
    track = ik.robot.config.track
    duration = 1.875 * float(np.linalg.norm(delta)) / (0.8 * track.speed_max_mps)
    t = np.arange(0.0, duration + dt / 2, dt)
    h = quintic(np.clip(t / duration, 0.0, 1.0))
    fade = np.clip(t / 2.0, 0.0, 1.0)
    fade = fade * fade * (3.0 - 2.0 * fade)
    heading = math.atan2(delta[1], delta[0])
    X = np.empty((t.size, 4, 4))
    for k in range(t.size):
        p = p0 + h[k] * delta
        p[2] += 0.05 * fade[k] * math.sin(2 * math.pi * 0.5 * t[k])
        roll = math.radians(3.0) * fade[k] * math.sin(2 * math.pi * 0.3 * t[k])
        X[k] = make_pose(rot_z(heading) @ rot_x(roll), p)
    return t, X


def _ikpy_chain(cfg: Any) -> Any:
    from ikpy.chain import Chain
    from ikpy.link import OriginLink, URDFLink

    from controller.robot.se3 import rotation_to_rpy

    g = cfg.variant.geometry
    lo, hi = cfg.lower, cfg.upper
    zero = np.zeros(3)
    x, y, z = np.eye(3)
    links = [
        OriginLink(),
        URDFLink("track", zero, zero, translation=np.asarray(cfg.track.axis_R, float),
                 joint_type="prismatic", bounds=(lo[0], hi[0])),
        URDFLink("a1", zero, zero, rotation=z, bounds=(lo[1], hi[1])),
        URDFLink("a2", np.array([g.a1, g.b, g.c1]), zero, rotation=y, bounds=(lo[2], hi[2])),
        URDFLink("a3", np.array([0.0, 0.0, g.c2]), zero, rotation=y, bounds=(lo[3], hi[3])),
        URDFLink("a4", np.array([0.0, 0.0, -g.a2]), zero, rotation=x, bounds=(lo[4], hi[4])),
        URDFLink("a5", np.array([g.c3, 0.0, 0.0]), zero, rotation=y, bounds=(lo[5], hi[5])),
        URDFLink("a6", np.array([g.c4, 0.0, 0.0]), zero, rotation=x, bounds=(lo[6], hi[6])),
        URDFLink("tool0", zero, np.array([0.0, math.pi / 2, 0.0]), joint_type="fixed"),
        URDFLink("head", np.asarray(cfg.X_FH[:3, 3]), np.array(rotation_to_rpy(cfg.X_FH[:3, :3])),
                 joint_type="fixed"),
    ]  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Chain(links, active_links_mask=[False] + [True] * 7 + [False, False])


def _rot_err(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle (rad) between two rotations, via log3 (acos loses precision near 0)."""
    import pinocchio as pin

    return float(np.linalg.norm(pin.log3(Ra.T @ Rb)))


def run(args: argparse.Namespace) -> dict[str, Any]:
    import pinocchio as pin

    from controller.robot import RealTimeIk, RobotConfig, build_model
    from controller.stewart_kinematics import (
        StewartGeometry,
        forward_kinematics,
        leg_lengths,
        rotation_from_rpy,
    )
    from hilmsg.robot import Verdict

    cfg = RobotConfig.paper_cell()
    model = build_model(cfg)
    ik = RealTimeIk(model)
    dt = ik.options.dt_s
    t, X = _robot_targets(ik, dt)
    n = t.size
    ref = 0.5 * (cfg.lower_margin + cfg.upper_margin)
    ref[0], ref[1] = float(X[0, 0, 3]), math.pi / 2

    # ---- robot: the whole streamed run, every tick timed
    samples: list[int] = []
    q_out = np.empty((n, model.nq))
    failures = 0
    err_p = np.zeros(n)
    err_r = np.zeros(n)
    states: list[Any] = []
    for _ in range(max(1, args.repeat)):
        state = ik.seed(X[0], reference=ref)
        gc.collect()
        gc.disable()
        try:
            samples = []
            failures = 0
            states = []
            for k in range(n):
                states.append(state)  # immutable: kept to replay ticks beside ikpy
                t0 = perf_ns()
                state, res = ik.step(state, X[k])
                samples.append(perf_ns() - t0)
                q_out[k] = res.q
                failures += res.verdict != Verdict.REACHABLE
        finally:
            gc.enable()
    for k in range(n):
        got = model.fk_head(q_out[k])
        err_p[k] = float(np.linalg.norm(got[:3, 3] - X[k, :3, 3]))
        err_r[k] = _rot_err(got[:3, :3], X[k, :3, :3])
    out: dict[str, Any] = {}
    out.update(summary_us(samples, "ik"))
    out["ik_ticks"] = n
    out["ik_failures"] = int(failures)
    out["max_position_error_mm"] = float(err_p.max() * 1e3)
    out["max_rotation_error_deg"] = float(math.degrees(err_r.max()))

    # ---- ikpy on the same targets: the fastest window of the run, warm-started
    m = min(max(2, args.ikpy_ticks), n)
    speed = np.linalg.norm(np.diff(X[:, :3, 3], axis=0), axis=1)
    start = int(np.clip(np.argmax(speed) - m // 2, 0, n - m))
    window = range(start, start + m)
    chain = _ikpy_chain(cfg)
    full = np.zeros(len(chain.links))
    full[1:8] = q_out[start - 1] if start > 0 else q_out[0]
    ikpy_ns: list[int] = []
    ours_window: list[int] = []
    ikpy_err = 0.0
    ikpy_rot = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gc.collect()
        gc.disable()
        try:
            # Interleaved in blocks of ticks: ours (replayed from the streamed states),
            # then ikpy on the same block, so that both see the same machine load
            # while each runs warm, as a loop does.
            ticks = list(window)
            for b in range(0, len(ticks), BLOCK):
                block = ticks[b : b + BLOCK]
                for k in block:
                    t0 = perf_ns()
                    ik.step(states[k], X[k])
                    ours_window.append(perf_ns() - t0)
                for k in block:
                    target = X[k]
                    t0 = perf_ns()
                    full = chain.inverse_kinematics_frame(
                        target, initial_position=full, orientation_mode="all"
                    )
                    ikpy_ns.append(perf_ns() - t0)
                    got = model.fk_head(np.asarray(full[1:8], dtype=float))
                    e = float(np.linalg.norm(got[:3, 3] - target[:3, 3]))
                    ikpy_err = max(ikpy_err, e)
                    ikpy_rot = max(ikpy_rot, _rot_err(got[:3, :3], target[:3, :3]))
        finally:
            gc.enable()
    ours_med = float(np.median(ours_window))
    ikpy_med = float(np.median(ikpy_ns))
    out.update(summary_us(ikpy_ns, "ikpy"))
    out["ik_us_median_same_targets"] = round(ours_med / 1e3, 3)
    out["ikpy_ticks"] = m
    out["ikpy_max_position_error_mm"] = float(ikpy_err * 1e3)
    out["ikpy_max_rotation_error_deg"] = float(math.degrees(ikpy_rot))
    out["max_position_error_mm_same_targets"] = float(max(err_p[k] for k in window) * 1e3)
    out["speedup_vs_ikpy"] = round(ikpy_med / ours_med, 2)

    # ---- Stewart: IK and warm-started FK on a 250 Hz deck motion
    geom = StewartGeometry.example_lab()
    ns_ = max(10, args.stewart_samples)
    ts = np.arange(ns_) * dt
    p = np.column_stack(
        [
            0.10 * np.sin(2 * math.pi * 0.11 * ts),
            0.08 * np.sin(2 * math.pi * 0.07 * ts),
            geom.neutral_height_m + 0.2 * np.sin(2 * math.pi * 0.15 * ts),
        ]
    )
    rpy = np.column_stack(
        [
            math.radians(5) * np.sin(2 * math.pi * 0.2 * ts),
            math.radians(4) * np.sin(2 * math.pi * 0.13 * ts),
            math.radians(3) * np.sin(2 * math.pi * 0.05 * ts),
        ]
    )
    Rs = [rotation_from_rpy(*rpy[i]) for i in range(ns_)]
    ik_ns: list[int] = []
    fk_ns: list[int] = []
    lengths = np.empty((ns_, 6))
    gc.collect()
    gc.disable()
    try:
        for i in range(ns_):
            t0 = perf_ns()
            lengths[i] = leg_lengths(geom, p[i], Rs[i])
            ik_ns.append(perf_ns() - t0)
        seed_p, seed_R = p[0], Rs[0]
        fk_err = 0.0
        fk_iters = 0
        for i in range(ns_):
            t0 = perf_ns()
            fk = forward_kinematics(geom, lengths[i], seed_p, seed_R, tol=1e-10, max_iter=20)
            fk_ns.append(perf_ns() - t0)
            seed_p, seed_R = fk.p_PD, fk.R_PD
            fk_err = max(fk_err, float(np.linalg.norm(fk.p_PD - p[i])))
            fk_iters = max(fk_iters, fk.iterations)
    finally:
        gc.enable()
    out.update(summary_us(ik_ns, "stewart_ik"))
    out.update(summary_us(fk_ns, "stewart_fk"))
    out["stewart_fk_iterations_max"] = int(fk_iters)
    out["stewart_fk_max_error_mm"] = float(fk_err * 1e3)
    # Accuracy: "equal or better" than ikpy on the same targets, strictly.
    out["accuracy_equal_or_better"] = bool(
        out["max_position_error_mm_same_targets"] <= out["ikpy_max_position_error_mm"]
    )
    out["targets_met"] = bool(
        out["ik_us_median"] <= 200.0
        and out["ik_us_p99"] <= 1000.0
        and out["stewart_ik_us_median"] <= 20.0
        and out["speedup_vs_ikpy"] >= 25.0
        and out["accuracy_equal_or_better"]
        and failures == 0
    )
    out["python"] = platform.python_version()
    out["pinocchio"] = str(pin.__version__)
    return out
