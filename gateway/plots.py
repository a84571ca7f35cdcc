"""Figures of a closed-loop run, as a control engineer reads them (PNG, matplotlib Agg)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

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
