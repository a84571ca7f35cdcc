"""After a run: the paper's figures and figures of merit, from the run's MCAP recording.

:func:`write_report` reads ``<run_dir>/recording.mcap`` and writes into the
same folder:

* ``robot_xyz.png``: the sensor head's position in the robot base frame R,
  *calculated* (the loop's ``RobotJointTarget`` through forward kinematics)
  against *executed* (``RobotFeedback`` joints through the same FK), x, y, z
  over time (the paper's Figs. 6–8);
* ``robot_difference.png``: executed − calculated per axis and its norm
  (Fig. 9), raw and with the estimated lag removed;
* ``robot_joints.png``: each axis (track, A1..A6) calculated vs executed;
* ``deck.png``: the platform's deck pose, target (leg-length targets through
  the Stewart FK) against feedback (the driver's FK of measured lengths);
* ``vehicle_deck.png``: the simulated vehicle against the deck (top view,
  height, distance) from the loop state;
* ``phases.png``: the mission phases over time;
* ``report.md`` with the figures of merit (max / RMS difference, lag,
  loop lateness, touchdown) and ``report.json`` with the same numbers.

Time: every series is on the senders' stamps (``publish_time``, the cell's
monotonic clock shifted onto the Unix epoch by the recorder), as seconds from
the first recorded message. A figure whose inputs are absent is skipped and
the report says so.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gateway.recorder import RECORDING_NAME, read_recording, recording_metadata

FloatArray = NDArray[np.float64]

_DPI = 110
_CALC = "#d62728"
_EXEC = "#1f77b4"
_DECK = "#2ca02c"
_LAG_MAX_S = 0.3


@dataclass(frozen=True)
class ReportResult:
    run_dir: Path
    report_md: Path
    figures: list[Path]
    metrics: dict[str, Any]
    notes: list[str] = field(default_factory=list)


@dataclass
class _Series:
    t: list[float] = field(default_factory=list)
    rows: list[dict[str, Any]] = field(default_factory=list)


def load_run(path: Path) -> tuple[dict[str, _Series], dict[str, str], float]:
    """Messages by topic suffix (``robot/feedback``...), the metadata and the time origin (ns)."""
    by_topic: dict[str, _Series] = defaultdict(_Series)
    t0: int | None = None
    raw: list[tuple[str, int, Any]] = []
    for m in read_recording(path):
        if not isinstance(m.data, dict):
            continue
        parts = m.topic.split("/", 2)  # hil/<cell>/<rest>
        suffix = parts[2] if len(parts) == 3 else m.topic
        raw.append((suffix, m.publish_time_ns, m.data))
        t0 = m.publish_time_ns if t0 is None else min(t0, m.publish_time_ns)
    origin = float(t0 or 0)
    for suffix, t_ns, data in raw:
        s = by_topic[suffix]
        s.t.append((t_ns - origin) * 1e-9)
        s.rows.append(data)
    for s in by_topic.values():  # in time order
        order = np.argsort(np.asarray(s.t), kind="stable")
        s.t = [s.t[i] for i in order]
        s.rows = [s.rows[i] for i in order]
    return dict(by_topic), recording_metadata(path), origin


def _num(v: Any) -> float:
    return float("nan") if v is None else float(v)


def _vec(rows: list[dict[str, Any]], name: str) -> FloatArray:
    return np.array([[_num(x) for x in r[name]] for r in rows], dtype=np.float64)


def _col(rows: list[dict[str, Any]], name: str) -> FloatArray:
    return np.array([_num(r[name]) for r in rows], dtype=np.float64)


def estimate_lag(
    t_ref: FloatArray, ref: FloatArray, t: FloatArray, y: FloatArray, max_lag_s: float
) -> tuple[float, float]:
    """Delay τ ≥ 0 (s) that best explains ``y(t) ≈ ref(t − τ)`` (least RMS), and that RMS.

    ``ref`` and ``y`` are (n, k) arrays; ``ref`` is linearly interpolated.
    """
    best = (0.0, math.inf)
    if len(t_ref) < 2 or len(t) < 2:
        return best
    for tau in np.arange(0.0, max_lag_s + 1e-12, 0.001):
        ts = t - tau
        inside = (ts >= t_ref[0]) & (ts <= t_ref[-1])
        if inside.sum() < max(10, len(t) // 4):
            break
        shifted = np.column_stack(
            [np.interp(ts[inside], t_ref, ref[:, k]) for k in range(ref.shape[1])]
        )
        err = y[inside] - shifted
        rms = float(np.sqrt(np.nanmean(np.sum(err * err, axis=1))))
        if rms < best[1]:
            best = (float(tau), rms)
    return best


def _interp_rows(t_src: FloatArray, values: FloatArray, t: FloatArray) -> FloatArray:
    return np.column_stack([np.interp(t, t_src, values[:, k]) for k in range(values.shape[1])])


def _save(fig: Any, path: Path, figures: list[Path]) -> None:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    figures.append(path)


def _fmt(v: Any, unit: str = "", digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if isinstance(v, float):
        return f"{v:.{digits}f} {unit}".strip()
    return f"{v} {unit}".strip()


def write_report(
    run_dir: Path | str,
    *,
    robot_config: Any = None,
    stewart_geometry: Any = None,
) -> ReportResult:
    """Figures and ``report.md`` for one run folder (see the module doc).

    ``robot_config`` (``controller.robot.RobotConfig``; default: the paper
    cell) and ``stewart_geometry`` (default: the example lab hexapod) must be
    the run's cell: the report's FK must be the loop's.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    path = run_dir / RECORDING_NAME
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no recording in this run folder")
    series, meta, _origin = load_run(path)
    figures: list[Path] = []
    notes: list[str] = []
    metrics: dict[str, Any] = {
        "messages": {k: len(v.t) for k, v in sorted(series.items())},
    }

    # --- robot: calculated vs executed ---------------------------------------------------
    targets = series.get("robot/joint_targets")
    feedback = series.get("robot/feedback")
    if targets and feedback and len(targets.t) > 1 and len(feedback.t) > 1:
        from controller.robot import RobotConfig, build_model

        cfg = robot_config if robot_config is not None else RobotConfig.paper_cell()
        model = build_model(cfg)
        keep = [i for i, r in enumerate(targets.rows) if not r.get("hold", False)]
        if len(keep) < 2:
            notes.append("robot: every target was a hold; nothing calculated to compare")
        else:
            trows = [targets.rows[i] for i in keep]
            t_calc = np.asarray([targets.t[i] for i in keep])
            q_calc = _vec(trows, "q_rad")
            tr_calc = _col(trows, "track_m")
            t_exec = np.asarray(feedback.t)
            q_exec = _vec(feedback.rows, "q_rad")
            tr_exec = _col(feedback.rows, "track_m")

            def head(q: FloatArray, track: FloatArray) -> FloatArray:
                return np.array(
                    [
                        model.fk_head(model.join(qi, ti))[:3, 3]
                        for qi, ti in zip(q, track, strict=True)
                    ]
                )

            p_calc = head(q_calc, tr_calc)
            p_exec = head(q_exec, tr_exec)
            inside = (t_exec >= t_calc[0]) & (t_exec <= t_calc[-1])
            te = t_exec[inside]
            err = p_exec[inside] - _interp_rows(t_calc, p_calc, te)
            norm = np.linalg.norm(err, axis=1)
            lag, rms_lagged = estimate_lag(t_calc, p_calc, t_exec, p_exec, _LAG_MAX_S)
            lagged = inside & (t_exec - lag >= t_calc[0])
            te_lag = t_exec[lagged]
            err_lag = p_exec[lagged] - _interp_rows(t_calc, p_calc, te_lag - lag)
            # Joint space: calculated axes at the executed times.
            qa_calc = np.column_stack([tr_calc, q_calc])
            qa_exec = np.column_stack([tr_exec, q_exec])
            dq = qa_exec[inside] - _interp_rows(t_calc, qa_calc, te)
            metrics["robot"] = {
                "samples_calculated": len(t_calc),
                "samples_executed": int(inside.sum()),
                "position_diff_max_m": float(np.nanmax(norm)) if len(norm) else None,
                "position_diff_rms_m": float(np.sqrt(np.nanmean(norm**2))) if len(norm) else None,
                "position_diff_rms_xyz_m": [
                    float(np.sqrt(np.nanmean(err[:, k] ** 2))) for k in range(3)
                ]
                if len(norm)
                else None,
                "lag_s": lag,
                "position_diff_rms_lag_removed_m": rms_lagged
                if math.isfinite(rms_lagged)
                else None,
                "track_diff_max_m": float(np.nanmax(np.abs(dq[:, 0]))) if len(dq) else None,
                "joint_diff_max_deg": [
                    float(np.degrees(np.nanmax(np.abs(dq[:, k])))) for k in range(1, 7)
                ]
                if len(dq)
                else None,
            }
            if "reply_us" in feedback.rows[0]:
                reply = _col(feedback.rows, "reply_us")
                metrics["robot"]["driver_reply_us_p99"] = float(np.nanpercentile(reply, 99))

            fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
            for k, (ax, name) in enumerate(zip(axes, "xyz", strict=True)):
                ax.plot(t_calc, p_calc[:, k], "--", color=_CALC, lw=1.4, label="calculated")
                ax.plot(t_exec, p_exec[:, k], color=_EXEC, lw=1.2, label="executed")
                ax.set_ylabel(f"{name}_RH [m]")
                ax.grid(alpha=0.3)
            axes[0].legend(loc="best")
            axes[0].set_title("Robot: sensor head in R, calculated (FK of targets) vs executed")
            axes[-1].set_xlabel("t [s]")
            _save(fig, run_dir / "robot_xyz.png", figures)

            fig, axes = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
            for k, name in enumerate("xyz"):
                axes[0].plot(te, err[:, k] * 1e3, lw=1.0, label=f"Δ{name}")
            axes[0].plot(te, norm * 1e3, "k", lw=1.2, label="|Δ|")
            axes[0].set_ylabel("executed − calculated [mm]")
            axes[0].set_title("Robot: difference (raw)")
            axes[0].legend(loc="best", ncol=4)
            axes[0].grid(alpha=0.3)
            axes[1].plot(te_lag, np.linalg.norm(err_lag, axis=1) * 1e3, "k", lw=1.2)
            axes[1].set_ylabel("|Δ| [mm]")
            axes[1].set_title(f"with the estimated lag removed ({lag * 1e3:.0f} ms)")
            axes[1].set_xlabel("t [s]")
            axes[1].grid(alpha=0.3)
            _save(fig, run_dir / "robot_difference.png", figures)

            fig, axes = plt.subplots(7, 1, figsize=(9, 11), sharex=True)
            labels = ["track [m]", *(f"A{i} [deg]" for i in range(1, 7))]
            for k, ax in enumerate(axes):
                scale = 1.0 if k == 0 else 180.0 / math.pi
                ax.plot(t_calc, qa_calc[:, k] * scale, "--", color=_CALC, lw=1.2)
                ax.plot(t_exec, qa_exec[:, k] * scale, color=_EXEC, lw=1.0)
                ax.set_ylabel(labels[k])
                ax.grid(alpha=0.3)
            axes[0].set_title("Robot axes: calculated (dashed) vs executed")
            axes[-1].set_xlabel("t [s]")
            _save(fig, run_dir / "robot_joints.png", figures)
    else:
        notes.append("robot: no joint targets and feedback recorded; robot figures skipped")

    # --- deck: Stewart target vs feedback ------------------------------------------------
    legs = series.get("stewart/leg_targets")
    sfb = series.get("stewart/feedback")
    if legs and sfb and len(legs.t) > 1 and len(sfb.t) > 1:
        from controller.stewart_kinematics import (
            StewartGeometry,
            forward_kinematics,
            rpy_from_rotation,
        )

        geom = stewart_geometry if stewart_geometry is not None else StewartGeometry.example_lab()
        lengths = _vec(legs.rows, "lengths_m")
        pose_t: list[list[float]] = []
        t_target: list[float] = []
        seed_p: Any = None
        seed_R: Any = None
        for t, lv in zip(legs.t, lengths, strict=True):
            if not np.all(np.isfinite(lv)):
                continue
            fk = forward_kinematics(geom, lv, seed_p, seed_R)
            if not fk.converged:
                continue
            seed_p, seed_R = fk.p_PD, fk.R_PD
            pose_t.append([*fk.p_PD, *rpy_from_rotation(fk.R_PD)])
            t_target.append(t)
        valid = [i for i, r in enumerate(sfb.rows) if r.get("fk_valid", True)]
        t_fb = np.asarray([sfb.t[i] for i in valid])
        fb_rows = [sfb.rows[i] for i in valid]
        if len(pose_t) > 1 and len(fb_rows) > 1:
            target = np.asarray(pose_t)
            tt = np.asarray(t_target)
            fb = np.column_stack([_vec(fb_rows, "p_PD_m"), _vec(fb_rows, "rpy_PD_rad")])
            inside = (t_fb >= tt[0]) & (t_fb <= tt[-1])
            d = fb[inside] - _interp_rows(tt, target, t_fb[inside])
            lag, _ = estimate_lag(tt, target[:, :3], t_fb, fb[:, :3], _LAG_MAX_S)
            metrics["deck"] = {
                "position_diff_max_m": float(np.nanmax(np.linalg.norm(d[:, :3], axis=1)))
                if len(d)
                else None,
                "heave_diff_rms_m": float(np.sqrt(np.nanmean(d[:, 2] ** 2))) if len(d) else None,
                "tilt_diff_max_deg": float(np.degrees(np.nanmax(np.abs(d[:, 3:5]))))
                if len(d)
                else None,
                "lag_s": lag,
            }
            fig, axes = plt.subplots(5, 1, figsize=(9, 10), sharex=True)
            names = ["x_PD [m]", "y_PD [m]", "z_PD (heave) [m]", "roll [deg]", "pitch [deg]"]
            for k, ax in enumerate(axes):
                scale = 1.0 if k < 3 else 180.0 / math.pi
                ax.plot(tt, target[:, k] * scale, "--", color=_CALC, lw=1.2, label="target")
                ax.plot(t_fb, fb[:, k] * scale, color=_DECK, lw=1.0, label="feedback")
                ax.set_ylabel(names[k])
                ax.grid(alpha=0.3)
            axes[0].legend(loc="best")
            axes[0].set_title("Deck (Stewart platform): target vs feedback pose, frame P")
            axes[-1].set_xlabel("t [s]")
            _save(fig, run_dir / "deck.png", figures)
        else:
            notes.append("deck: no valid Stewart poses (FK) to compare; deck figure skipped")
    else:
        notes.append("deck: no Stewart targets and feedback recorded; deck figure skipped")

    # --- vehicle vs deck, timing ---------------------------------------------------------
    states = series.get("loop/state")
    if states and len(states.t) > 1:
        t_loop = np.asarray(states.t)
        p_v = _vec(states.rows, "p_WB_m")
        p_d = _vec(states.rows, "p_WD_m")
        dist = np.linalg.norm(p_v - p_d, axis=1)
        late = _col(states.rows, "lateness_us")
        comp = _col(states.rows, "compute_us")
        metrics["vehicle"] = {
            "final_distance_to_deck_m": float(dist[-1]),
            "min_distance_to_deck_m": float(np.nanmin(dist)),
            "duration_s": float(t_loop[-1] - t_loop[0]),
        }
        metrics["loop"] = {
            "lateness_us_median": float(np.nanmedian(late)),
            "lateness_us_p99": float(np.nanpercentile(late, 99)),
            "compute_us_p99": float(np.nanpercentile(comp, 99)),
            "overruns": int(_col(states.rows, "overruns")[-1]),
        }
        fig = plt.figure(figsize=(11, 7))
        ax1 = fig.add_subplot(1, 2, 1)
        ax1.plot(p_v[:, 0], p_v[:, 1], color=_EXEC, lw=1.5, label="vehicle")
        ax1.plot(p_d[:, 0], p_d[:, 1], color=_DECK, lw=2.0, label="deck")
        ax1.scatter([p_v[0, 0]], [p_v[0, 1]], color="k", s=20, label="start")
        ax1.scatter([p_d[-1, 0]], [p_d[-1, 1]], color=_DECK, marker="s", s=50)
        ax1.set_aspect("equal", adjustable="datalim")
        ax1.set_xlabel("x_W [m]")
        ax1.set_ylabel("y_W [m]")
        ax1.set_title("Top view")
        ax1.legend(loc="best")
        ax1.grid(alpha=0.3)
        ax2 = fig.add_subplot(2, 2, 2)
        ax2.plot(t_loop, p_v[:, 2], color=_EXEC, label="vehicle")
        ax2.plot(t_loop, p_d[:, 2], color=_DECK, label="deck")
        ax2.set_ylabel("z_W [m]")
        ax2.set_title("Height")
        ax2.legend(loc="best")
        ax2.grid(alpha=0.3)
        ax3 = fig.add_subplot(2, 2, 4, sharex=ax2)
        ax3.plot(t_loop, dist, "k")
        ax3.set_ylabel("|vehicle − deck| [m]")
        ax3.set_xlabel("t [s]")
        ax3.grid(alpha=0.3)
        _save(fig, run_dir / "vehicle_deck.png", figures)
    else:
        notes.append("vehicle: no loop state recorded; vehicle/deck figure skipped")

    # --- the loop's time, stage by stage ------------------------------------------------------
    _loop_timing(series, run_dir, metrics, figures, notes)

    # --- phases ----------------------------------------------------------------------------
    from hilmsg.mission import Phase

    events = series.get("mission/events")
    timeline: list[tuple[float, str, str]] = []
    if events:
        timeline = [
            (t, str(r["to_phase"]), str(r["reason"]))
            for t, r in zip(events.t, events.rows, strict=True)
        ]
    elif states:
        last = None
        for t, r in zip(states.t, states.rows, strict=True):
            if r["phase"] != last:
                timeline.append((t, str(r["phase"]), ""))
                last = r["phase"]
    if timeline:
        touchdown = next((t for t, p, _ in timeline if p == "TOUCHDOWN"), None)
        metrics["phases"] = [{"t_s": t, "phase": p, "reason": why} for t, p, why in timeline]
        metrics["touchdown_t_s"] = touchdown
        end = max([timeline[-1][0] + 1.0, *(s.t[-1] for s in series.values() if s.t)])
        fig, ax = plt.subplots(figsize=(10, 3.2))
        codes = [Phase[p].value if p in Phase.__members__ else -1 for _, p, _ in timeline]
        ts = [t for t, _, _ in timeline] + [end]
        ax.step(ts, [*codes, codes[-1]], where="post", color="k")
        for (t, p, _), c in zip(timeline, codes, strict=True):
            ax.annotate(p, (t, c), xytext=(3, 4), textcoords="offset points", fontsize=8)
        ax.set_yticks([p.value for p in Phase], [p.name for p in Phase], fontsize=7)
        ax.set_xlabel("t [s]")
        ax.set_title("Mission phases")
        ax.grid(alpha=0.3)
        _save(fig, run_dir / "phases.png", figures)
    else:
        notes.append("phases: no mission events or loop state recorded")

    report_md = run_dir / "report.md"
    report_md.write_text(_markdown(run_dir, meta, metrics, figures, notes))
    (run_dir / "report.json").write_text(json.dumps({"metadata": meta, **metrics}, indent=2))
    return ReportResult(run_dir, report_md, figures, metrics, notes)


def _loop_timing(
    series: dict[str, _Series],
    run_dir: Path,
    metrics: dict[str, Any],
    figures: list[Path],
    notes: list[str],
) -> None:
    """Per-stage time of the loop's cycles (LoopState.stage_us, each cycle) and its longest
    run of missed deadlines (LoopStatus): where a long cycle was spent, named."""
    import matplotlib.pyplot as plt

    from hilmsg.loop import LOOP_STAGES

    states = series.get("loop/state")
    rows = [r for r in (states.rows if states else []) if "stage_us" in r]
    if not states or len(rows) < 2:
        notes.append("loop timing: no per-stage timing recorded; figure skipped")
        return
    t = np.asarray([ti for ti, r in zip(states.t, states.rows, strict=True) if "stage_us" in r])
    stages = _vec(rows, "stage_us")  # (n, len(LOOP_STAGES)), µs
    compute = _col(rows, "compute_us")
    table = {
        name: {
            "median_us": float(np.nanmedian(stages[:, i])),
            "p99_us": float(np.nanpercentile(stages[:, i], 99)),
            "max_us": float(np.nanmax(stages[:, i])),
        }
        for i, name in enumerate(LOOP_STAGES)
    }
    lp = metrics.setdefault("loop", {})
    lp["stages"] = table
    statuses = series.get("loop/status")
    status_rows = [r for r in (statuses.rows if statuses else []) if "longest_overrun_ms" in r]
    if status_rows:
        lp["longest_overrun_ms"] = max(float(r["longest_overrun_ms"]) for r in status_rows)
        lp["max_consecutive_misses"] = max(int(r["max_consecutive_misses"]) for r in status_rows)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    ax1.stackplot(t, stages.T, labels=LOOP_STAGES, linewidth=0)
    ax1.set_ylabel("µs per cycle")
    ax1.set_title("Loop cycle by stage (each cycle's time in each stage)")
    ax1.legend(loc="upper left", fontsize=7, ncol=len(LOOP_STAGES))
    ax1.grid(alpha=0.3)
    period_us = 1e6 / 250.0
    ax2.plot(t, compute, color="k", lw=0.6, label="cycle compute")
    ax2.axhline(period_us, color="r", ls="--", lw=0.8, label="period (250 Hz)")
    ax2.set_yscale("log")
    ax2.set_ylabel("µs")
    ax2.set_xlabel("t [s]")
    ax2.legend(loc="upper left", fontsize=8)
    ax2.grid(alpha=0.3, which="both")
    _save(fig, run_dir / "loop_timing.png", figures)


def _markdown(
    run_dir: Path,
    meta: dict[str, str],
    metrics: dict[str, Any],
    figures: list[Path],
    notes: list[str],
) -> str:
    lines = [f"# Run report: {run_dir.name}", ""]
    lines.append(f"- cell: `{meta.get('cell', '?')}`, label: `{meta.get('label', '?')}`")
    lines.append(f"- recording: `{RECORDING_NAME}` (open it in Foxglove)")
    td = metrics.get("touchdown_t_s")
    lines.append(f"- touchdown: {_fmt(td, 's', 2) if td is not None else 'not reached'}")
    lines += ["", "## Figures of merit", "", "| quantity | value |", "|---|---|"]
    r = metrics.get("robot")
    if r:
        rows = [
            (
                "robot head, executed − calculated, max",
                _fmt(_mm(r["position_diff_max_m"]), "mm", 1),
            ),
            (
                "robot head, executed − calculated, RMS",
                _fmt(_mm(r["position_diff_rms_m"]), "mm", 1),
            ),
            ("robot lag (calculated → executed)", _fmt(_ms(r["lag_s"]), "ms", 0)),
            (
                "robot RMS with the lag removed",
                _fmt(_mm(r["position_diff_rms_lag_removed_m"]), "mm", 1),
            ),
            ("track, max difference", _fmt(_mm(r["track_diff_max_m"]), "mm", 1)),
        ]
        if r.get("joint_diff_max_deg"):
            joints = ", ".join(f"{v:.2f}" for v in r["joint_diff_max_deg"])
            rows.append(("A1..A6, max difference", f"{joints} deg"))
        if "driver_reply_us_p99" in r:
            rows.append(("EGM driver reply time p99", _fmt(r["driver_reply_us_p99"], "µs", 0)))
        lines += [f"| {a} | {b} |" for a, b in rows]
    rows2: list[tuple[str, str]] = []
    d = metrics.get("deck")
    if d:
        rows2 += [
            ("deck position, feedback − target, max", _fmt(_mm(d["position_diff_max_m"]), "mm", 1)),
            ("deck heave difference, RMS", _fmt(_mm(d["heave_diff_rms_m"]), "mm", 1)),
            ("deck tilt difference, max", _fmt(d["tilt_diff_max_deg"], "deg", 2)),
            ("deck lag", _fmt(_ms(d["lag_s"]), "ms", 0)),
        ]
    v = metrics.get("vehicle")
    if v:
        rows2 += [
            ("vehicle–deck distance at the end", _fmt(v["final_distance_to_deck_m"], "m", 3)),
            ("vehicle–deck distance, minimum", _fmt(v["min_distance_to_deck_m"], "m", 3)),
            ("duration", _fmt(v["duration_s"], "s", 2)),
        ]
    lp = metrics.get("loop")
    if lp:
        late = f"{lp['lateness_us_median']:.0f} / {lp['lateness_us_p99']:.0f} µs"
        rows2 += [
            ("loop lateness median / p99", late),
            ("loop compute p99", f"{lp['compute_us_p99']:.0f} µs"),
            ("loop overruns", str(lp["overruns"])),
        ]
        if "longest_overrun_ms" in lp:
            rows2.append(
                (
                    "loop longest run of missed deadlines",
                    f"{lp['max_consecutive_misses']} ({lp['longest_overrun_ms']:.0f} ms; "
                    "abort at loop.overrun_abort_ms)",
                )
            )
    lines += [f"| {a} | {b} |" for a, b in rows2]
    stages = (lp or {}).get("stages")
    if stages:
        lines += ["", "## Loop cycle by stage", "", "| stage | median | p99 | max |"]
        lines += ["|---|---|---|---|"]
        lines += [
            f"| {name} | {v['median_us']:.0f} µs | {v['p99_us']:.0f} µs | {v['max_us']:.0f} µs |"
            for name, v in stages.items()
        ]
    phases = metrics.get("phases")
    if phases:
        lines += ["", "## Phases", "", "| t [s] | phase | reason |", "|---|---|---|"]
        lines += [f"| {p['t_s']:.2f} | {p['phase']} | {p['reason']} |" for p in phases]
    lines += ["", "## Figures", ""]
    lines += [f"![{f.stem}]({f.name})" for f in figures]
    if notes:
        lines += ["", "## Notes", ""]
        lines += [f"- {n}" for n in notes]
    lines += ["", "## Messages recorded", "", "| topic | count |", "|---|---|"]
    lines += [f"| `{k}` | {n} |" for k, n in metrics["messages"].items()]
    return "\n".join(lines) + "\n"


def _mm(v: float | None) -> float | None:
    return None if v is None else v * 1e3


def _ms(v: float | None) -> float | None:
    return None if v is None else v * 1e3


def robot_config_from_cell(cell: Any) -> Any:
    """The robot's ``RobotConfig`` from a cell file's ``[robot]`` section.

    Prefer ``gateway.cell.build_geometry(cell).robot_config`` (the loop's own, which the CLI
    uses); this stand-alone form only needs the committed cell-file fields.
    """
    from controller.robot import RobotConfig, TrackParams, variant

    r = cell.robot
    track = None
    if r.track:
        lo, hi = r.track_travel_m
        track = TrackParams(
            travel_min_m=lo,
            travel_max_m=hi,
            speed_max_mps=r.track_speed_mps,
            accel_max_mps2=r.track_accel_mps2,
        )
    return RobotConfig(
        variant=variant(r.variant),
        track=track,
        X_CB=r.base.matrix(),
        X_BR=r.pedestal.matrix(),
        X_FH=r.tool.matrix(),
        joint_margin_rad=math.radians(r.joint_margin_deg),
    )
