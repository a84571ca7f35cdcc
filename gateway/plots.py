"""Figures of a closed-loop run, as a control engineer reads them (PNG, matplotlib Agg)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from controller.closed_loop import Trace

_DPI = 110
_COLOURS = {"actual": "#1f77b4", "ref": "#d62728", "deck": "#2ca02c", "cmd": "#ff7f0e"}


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def trajectory_3d(trace: Trace, path: Path) -> Path:
    """The paper's Fig. 5: the vehicle's path to the platform, with the platform's own path."""
    p, r, d = trace.position, trace.reference, trace.deck
    fig = plt.figure(figsize=(8, 6.5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(r[:, 0], r[:, 1], r[:, 2], "--", color=_COLOURS["ref"], lw=1.2, label="reference")
    ax.plot(p[:, 0], p[:, 1], p[:, 2], color=_COLOURS["actual"], lw=1.8, label="vehicle")
    ax.plot(d[:, 0], d[:, 1], d[:, 2], color=_COLOURS["deck"], lw=1.5, label="platform (deck)")
    ax.scatter(*p[0], color="k", s=30, label="start")
    ax.scatter(*d[-1], color=_COLOURS["deck"], marker="s", s=60, label="platform at end")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(f"Trajectory — scenario '{trace.scenario.name}'")
    ax.legend(loc="upper left")
    return _save(fig, path)


def position(trace: Trace, path: Path) -> Path:
    t = trace.col("t_s")
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, "xyz", strict=True)):
        ax.plot(t, trace.reference[:, i], "--", color=_COLOURS["ref"], label="reference")
        ax.plot(t, trace.position[:, i], color=_COLOURS["actual"], label="vehicle")
        ax.plot(t, trace.deck[:, i], ":", color=_COLOURS["deck"], label="deck")
        ax.set_ylabel(f"{name} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Position")
    return _save(fig, path)


def attitude(trace: Trace, path: Path) -> Path:
    t = trace.col("t_s")
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    pairs = (("roll_rad", "roll_d_rad", "roll φ"), ("pitch_rad", "pitch_d_rad", "pitch θ"))
    for ax, (col, des, label) in zip(axes[:2], pairs, strict=True):
        ax.plot(t, np.degrees(trace.col(des)), "--", color=_COLOURS["ref"], label="desired")
        ax.plot(t, np.degrees(trace.col(col)), color=_COLOURS["actual"], label="actual")
        ax.set_ylabel(f"{label} [deg]")
        ax.grid(alpha=0.3)
    axes[2].plot(t, np.degrees(trace.col("yaw_rad")), color=_COLOURS["actual"])
    axes[2].set_ylabel("yaw ψ [deg]")
    axes[2].grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Attitude")
    return _save(fig, path)


def rotors(trace: Trace, path: Path) -> Path:
    t = trace.col("t_s")
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for i in range(1, 5):
        (line,) = ax.plot(t, trace.col(f"rotor{i}_rad_s"), lw=1.2, label=f"Ω{i}")
        ax.plot(t, trace.col(f"rotor{i}_cmd_rad_s"), ":", color=line.get_color(), lw=0.9)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("rotor speed [rad/s]")
    ax.set_title("Rotor speeds (solid: actual, dotted: commanded)")
    ax.grid(alpha=0.3)
    ax.legend(ncol=4, fontsize=8)
    return _save(fig, path)


def inputs(trace: Trace, path: Path) -> Path:
    t = trace.col("t_s")
    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    labels = (
        ("U1_N", "U1 thrust [N]"),
        ("U2_Nm", "U2 roll [N·m]"),
        ("U3_Nm", "U3 pitch [N·m]"),
        ("U4_Nm", "U4 yaw [N·m]"),
    )
    for ax, (col, label) in zip(axes, labels, strict=True):
        ax.plot(t, trace.col(col), color=_COLOURS["actual"])
        ax.set_ylabel(label, fontsize=9)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Control inputs")
    return _save(fig, path)


def errors(trace: Trace, path: Path) -> Path:
    t = trace.col("t_s")
    e = trace.position - trace.reference
    dist = np.linalg.norm(
        trace.position - trace.deck - np.array([0.0, 0.0, trace.scenario.contact_offset_m]),
        axis=1,
    )
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for i, name in enumerate("xyz"):
        axes[0].plot(t, 100.0 * e[:, i], label=f"e_{name}")
    axes[0].plot(t, 100.0 * np.linalg.norm(e, axis=1), "k", lw=1.2, label="|e|")
    axes[0].set_ylabel("tracking error [cm]")
    axes[0].legend(ncol=4, fontsize=8)
    axes[1].semilogy(t, np.maximum(dist, 1e-4), color=_COLOURS["deck"])
    axes[1].set_ylabel("distance to deck [m]")
    axes[2].semilogy(t, np.maximum(trace.col("lyapunov"), 1e-12), color="purple")
    axes[2].set_ylabel("Lyapunov V")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Errors")
    return _save(fig, path)


def all_figures(trace: Trace, folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    return [
        trajectory_3d(trace, folder / "trajectory_3d.png"),
        position(trace, folder / "position.png"),
        attitude(trace, folder / "attitude.png"),
        rotors(trace, folder / "rotors.png"),
        inputs(trace, folder / "inputs.png"),
        errors(trace, folder / "errors.png"),
    ]


# --- the whole loop on estimates (hilgw sim) -----------------------------------------------------

PHASE_COLOURS = {
    "IDLE": "#cccccc",
    "SEARCH": "#9ecae1",
    "TRACK": "#6baed6",
    "OBSERVE": "#fdae6b",
    "APPROACH": "#31a354",
    "TOUCHDOWN": "#006d2c",
    "FOLLOW": "#74c476",
    "MISSED_APPROACH": "#e6550d",
    "ABORT": "#de2d26",
    "HOLD": "#756bb1",
    "PREPARE": "#bdbdbd",
}


def estimation(t: np.ndarray, cols: dict[str, np.ndarray], path: Path) -> Path:
    """Vehicle and deck-relative estimation errors with the filters' ±3σ."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for ax_name in "xyz":
        err = cols[f"{ax_name}_est_m"] - cols[f"{ax_name}_m"]
        (line,) = axes[0].plot(t, err, lw=1.0, label=f"e_{ax_name}")
        s = 3.0 * cols[f"sigma_{ax_name}_m"]
        axes[0].fill_between(t, -s, s, color=line.get_color(), alpha=0.12)
    axes[0].set_ylabel("vehicle position error [m]\n(±3σ shaded)")
    axes[0].legend(ncol=3, fontsize=8)
    for ax_name in "xyz":
        err = cols[f"rel_{ax_name}_est_m"] - cols[f"rel_{ax_name}_m"]
        (line,) = axes[1].plot(t, 100.0 * err, lw=1.0, label=f"e_{ax_name}")
        s = 300.0 * cols[f"sigma_rel_{ax_name}_m"]
        axes[1].fill_between(t, -s, s, color=line.get_color(), alpha=0.12)
    axes[1].set_ylabel("deck-relative error [cm]\n(±3σ shaded)")
    lim = np.nanpercentile(np.abs(100.0 * (cols["rel_z_est_m"] - cols["rel_z_m"])), 99)
    if np.isfinite(lim) and lim > 0:
        axes[1].set_ylim(-3 * lim, 3 * lim)
    axes[1].legend(ncol=3, fontsize=8)
    axes[2].plot(t, cols["heave_m"], color=_COLOURS["deck"], label="deck heave (truth)")
    axes[2].plot(t, cols["heave_est_m"], "--", color=_COLOURS["ref"], label="heave bank estimate")
    lost = cols["marker_age_s"] > 0.2
    if np.any(lost):
        y0, y1 = axes[2].get_ylim()
        axes[2].fill_between(t, y0, y1, where=lost, color="k", alpha=0.08, label="marker not seen")
    axes[2].set_ylabel("heave [m]")
    axes[2].legend(fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Estimation: error-state EKF and deck estimator")
    return _save(fig, path)


def phases(t: np.ndarray, phase: np.ndarray, clearance: np.ndarray, path: Path) -> Path:
    """The mission phase over time above the gear's height over the deck."""
    from hilmsg.mission import Phase

    fig, (ax0, ax1) = plt.subplots(
        2, 1, figsize=(9, 5), sharex=True, gridspec_kw={"height_ratios": [1, 3]}
    )
    _phase_bar(ax0, t, phase, 0.0)
    ax0.set_yticks([])
    ax0.set_title("Mission phase")
    handles = [
        Rectangle((0, 0), 1, 1, color=PHASE_COLOURS[p.name])
        for p in Phase
        if np.any(phase == float(p))
    ]
    names = [p.name for p in Phase if np.any(phase == float(p))]
    ax0.legend(handles, names, ncol=5, fontsize=7, loc="upper left", bbox_to_anchor=(0, -0.1))
    ax1.plot(t, clearance, color=_COLOURS["actual"])
    ax1.axhline(0.0, color="k", lw=0.8)
    ax1.set_ylabel("gear clearance above the deck [m]")
    ax1.set_xlabel("t [s]")
    ax1.grid(alpha=0.3)
    return _save(fig, path)


def _phase_bar(ax: Any, t: np.ndarray, phase: np.ndarray, y: float, h: float = 0.8) -> None:
    from hilmsg.mission import Phase

    if t.size == 0:
        return
    change = np.flatnonzero(np.diff(phase)) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [t.size - 1]))
    for s, e in zip(starts, ends, strict=True):
        name = Phase(int(phase[s])).name
        ax.broken_barh([(t[s], t[e] - t[s])], (y, h), color=PHASE_COLOURS.get(name, "#999999"))


def flight_figures(t: np.ndarray, cols: dict[str, np.ndarray], folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    return [
        estimation(t, cols, folder / "estimation.png"),
        phases(t, cols["phase"], cols["clearance_m"], folder / "phases.png"),
    ]


# --- Monte Carlo ---------------------------------------------------------------------------------


def montecarlo_figures(
    name: str, runs: list[dict[str, Any]], summary: dict[str, Any], folder: Path
) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    return [
        mc_scatter(name, runs, summary, folder / "touchdown_scatter.png"),
        mc_histograms(name, runs, folder / "touchdown_histograms.png"),
        mc_timelines(name, runs, folder / "phase_timelines.png"),
    ]


def mc_scatter(name: str, runs: list[dict[str, Any]], summary: dict[str, Any], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(6.5, 6))
    td = [(r["touchdown"], r["success"]) for r in runs if r["touchdown"]]
    ok = np.array([[t["dx_m"], t["dy_m"]] for t, s in td if s]).reshape(-1, 2)
    bad = np.array([[t["dx_m"], t["dy_m"]] for t, s in td if not s]).reshape(-1, 2)
    ax.scatter(100 * ok[:, 0], 100 * ok[:, 1], s=14, color=_COLOURS["actual"], label="success")
    if bad.size:
        ax.scatter(
            100 * bad[:, 0],
            100 * bad[:, 1],
            s=24,
            marker="x",
            color=_COLOURS["ref"],
            label="failed",
        )
    r_s = 100 * summary["success_definition"]["max_horizontal_error_m"]
    p95 = summary.get("touchdown_error_p95_m")
    th = np.linspace(0, 2 * np.pi, 200)
    ax.plot(r_s * np.cos(th), r_s * np.sin(th), "k--", lw=0.8, label=f"success radius {r_s:.0f} cm")
    if p95:
        ax.plot(
            100 * p95 * np.cos(th),
            100 * p95 * np.sin(th),
            color=_COLOURS["deck"],
            lw=1.2,
            label=f"p95 {100 * p95:.1f} cm",
        )
    lim = max(5.0, 1.3 * 100 * max(p95 or 0.0, float(np.abs(ok).max()) if ok.size else 0.0))
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.axhline(0, color="k", lw=0.5)
    ax.axvline(0, color="k", lw=0.5)
    ax.set_xlabel("x − x_deck [cm] (W)")
    ax.set_ylabel("y − y_deck [cm] (W)")
    ax.set_title(f"Touchdown points — '{name}', {len(runs)} runs")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def mc_histograms(name: str, runs: list[dict[str, Any]], path: Path) -> Path:
    td = [r["touchdown"] for r in runs if r["touchdown"]]
    data = [
        (np.array([100 * t["horizontal_error_m"] for t in td]), "touchdown error [cm]"),
        (np.array([t["vertical_speed_mps"] for t in td]), "relative vertical speed [m/s]"),
        (np.array([t["horizontal_speed_mps"] for t in td]), "relative horizontal speed [m/s]"),
        (np.array([r["time_to_land_s"] for r in runs if r["time_to_land_s"]]), "time to land [s]"),
    ]
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    for ax, (a, label) in zip(axes.ravel(), data, strict=True):
        if a.size:
            ax.hist(a, bins=min(40, max(5, a.size // 4)), color=_COLOURS["actual"], alpha=0.8)
            p95 = float(np.percentile(a, 95))
            ax.axvline(p95, color=_COLOURS["ref"], ls="--", label=f"p95 {p95:.3g}")
            ax.axvline(float(np.median(a)), color="k", ls=":", label=f"median {np.median(a):.3g}")
            ax.legend(fontsize=8)
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
        ax.grid(alpha=0.3)
    fig.suptitle(f"Touchdown statistics — '{name}'")
    return _save(fig, path)


def mc_timelines(name: str, runs: list[dict[str, Any]], path: Path, max_runs: int = 40) -> Path:
    from hilmsg.mission import Phase

    shown = runs[:max_runs]
    fig, ax = plt.subplots(figsize=(10, 0.9 + 0.18 * len(shown)))
    for i, r in enumerate(shown):
        ph = r["phases"]
        end = r["sim_time_s"]
        for j, (t0, pname) in enumerate(ph):
            t1 = ph[j + 1][0] if j + 1 < len(ph) else end
            ax.broken_barh([(t0, t1 - t0)], (i, 0.8), color=PHASE_COLOURS.get(pname, "#999999"))
        if r["touchdown"]:
            ax.plot(r["touchdown"]["t_s"], i + 0.4, "k|", ms=6)
    ax.set_yticks(np.arange(len(shown)) + 0.4)
    ax.set_yticklabels([str(r["seed"]) for r in shown], fontsize=6)
    ax.set_ylabel("seed")
    ax.set_xlabel("t [s]  (| touchdown)")
    used = {p for r in shown for _, p in r["phases"]}
    handles = [
        Rectangle((0, 0), 1, 1, color=PHASE_COLOURS[p.name]) for p in Phase if p.name in used
    ]
    ax.legend(
        handles,
        [p.name for p in Phase if p.name in used],
        ncol=6,
        fontsize=7,
        loc="lower center",
        bbox_to_anchor=(0.5, 1.0),
    )
    ax.set_title(f"Phase timelines — '{name}' (first {len(shown)} runs)", pad=28)
    ax.invert_yaxis()
    return _save(fig, path)


def campaign_figures(
    name: str,
    cell_runs: list[dict[str, Any]],
    sim_runs: list[dict[str, Any]] | None,
    folder: Path,
) -> list[Path]:
    """The campaign's figures: each seed's touchdown on the cell beside the simulation's."""
    folder.mkdir(parents=True, exist_ok=True)
    return [campaign_touchdowns(name, cell_runs, sim_runs, folder / "cell_vs_sim.png")]


def campaign_touchdowns(
    name: str,
    cell_runs: list[dict[str, Any]],
    sim_runs: list[dict[str, Any]] | None,
    path: Path,
) -> Path:
    """Left: touchdown points on the pad (cell and simulation, a line per seed). Right: the
    touchdown error per seed, cell against simulation (on the diagonal: the same)."""
    sim = {r["seed"]: r for r in sim_runs or []}
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 5))
    for r in cell_runs:
        td, s = r.get("touchdown"), sim.get(r["seed"], {}).get("touchdown")
        if td is not None:
            ax.scatter(100 * td["dx_m"], 100 * td["dy_m"], color=_COLOURS["actual"], s=22)
        if s is not None:
            ax.scatter(100 * s["dx_m"], 100 * s["dy_m"], color=_COLOURS["ref"], marker="x", s=22)
        if td is not None and s is not None:
            ax.plot(
                [100 * td["dx_m"], 100 * s["dx_m"]],
                [100 * td["dy_m"], 100 * s["dy_m"]],
                color="0.7",
                lw=0.8,
            )
    ax.scatter([], [], color=_COLOURS["actual"], label="cell")
    ax.scatter([], [], color=_COLOURS["ref"], marker="x", label="simulation")
    ax.axhline(0, color="0.85", lw=0.8)
    ax.axvline(0, color="0.85", lw=0.8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x from the pad centre [cm]")
    ax.set_ylabel("y from the pad centre [cm]")
    ax.set_title(f"{name}: touchdown points")
    ax.legend(loc="best", fontsize=8)
    pairs = [
        (
            100 * r["touchdown"]["horizontal_error_m"],
            100 * sim[r["seed"]]["touchdown"]["horizontal_error_m"],
        )
        for r in cell_runs
        if r.get("touchdown") and sim.get(r["seed"], {}).get("touchdown")
    ]
    if pairs:
        c, s_ = np.array(pairs).T
        bx.scatter(s_, c, color=_COLOURS["actual"], s=22)
        top = float(max(c.max(), s_.max())) * 1.1 + 0.5
        bx.plot([0, top], [0, top], "--", color="0.6", lw=1, label="cell = simulation")
        bx.set_xlim(0, top)
        bx.set_ylim(0, top)
        bx.legend(loc="upper left", fontsize=8)
    else:
        bx.text(0.5, 0.5, "no seed touched down in both", ha="center", transform=bx.transAxes)
    bx.set_xlabel("touchdown error in simulation [cm]")
    bx.set_ylabel("touchdown error on the cell [cm]")
    bx.set_title("the same seed, cell against simulation")
    return _save(fig, path)
