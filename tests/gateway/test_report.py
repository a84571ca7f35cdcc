"""Report on a synthetic recording whose answers are known: feedback = target delayed."""

from __future__ import annotations

import json
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.stewart_kinematics import StewartGeometry, leg_lengths, rotation_from_rpy
from gateway.cli import main as hilgw
from gateway.recorder import Recorder
from gateway.report import estimate_lag, write_report
from hilmsg.bus import InMemoryBus
from hilmsg.keys import Keys
from hilmsg.mission import MissionEvent, Phase
from hilmsg.robot import MciState, MotorState, RapidState, RobotFeedback, RobotJointTarget, Verdict
from hilmsg.stewart import StewartCommand, StewartFeedback, StewartLegTarget, StewartState
from tests.gateway.fake_cell import loop_state

RATE = 250.0
ROBOT_LAG = 0.020
DECK_LAG = 0.012


def _q(t: float) -> tuple[float, tuple[float, ...]]:
    """Track (m) and A1..A6 (rad) of a smooth synthetic motion."""
    track = 2.0 + 0.5 * math.sin(0.8 * t)
    arm = (
        0.3 * math.sin(0.5 * t),
        0.2 + 0.1 * math.sin(0.7 * t),
        -0.1,
        0.0,
        math.radians(40) + 0.1 * math.sin(0.9 * t),
        0.0,
    )
    return track, arm


def _deck(t: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    geom = StewartGeometry.example_lab()
    p = geom.neutral_p_PD + np.array([0.0, 0.0, 0.05 * math.sin(1.5 * t)])
    rpy = (math.radians(2.0) * math.sin(1.1 * t), 0.0, 0.0)
    return (float(p[0]), float(p[1]), float(p[2])), rpy


def _record(tmp_path: Path, seconds: float = 4.0) -> Path:
    keys = Keys("lab")
    bus = InMemoryBus()
    rec = Recorder(bus, keys, tmp_path, flush_period_s=0.2)
    run_dir = rec.start("synthetic")
    geom = StewartGeometry.example_lab()
    pubs: dict[str, Any] = {
        "target": bus.publisher(keys.robot_joint_targets, RobotJointTarget),
        "fb": bus.publisher(keys.robot_feedback, RobotFeedback),
        "legs": bus.publisher(keys.stewart_leg_targets, StewartLegTarget),
        "sfb": bus.publisher(keys.stewart_feedback, StewartFeedback),
        "state": bus.publisher(keys.loop_state, type(loop_state(0))),
        "events": bus.publisher(keys.mission_events, MissionEvent),
    }
    base = time.monotonic_ns()
    n = int(seconds * RATE)
    phases = {0: Phase.SEARCH, int(1.0 * RATE): Phase.APPROACH, int(3.5 * RATE): Phase.TOUCHDOWN}
    phase = Phase.IDLE
    for i in range(n):
        t = i / RATE
        stamp = base + int(t * 1e9)
        if i in phases:
            pubs["events"].put(MissionEvent(stamp, i, t, phase, phases[i], f"to {phases[i].name}"))
            phase = phases[i]
        track, arm = _q(t)
        pubs["target"].put(
            RobotJointTarget(stamp, i, arm, track, (0.0,) * 6, 0.0, Verdict.REACHABLE, hold=False)  # type: ignore[arg-type]
        )
        track_d, arm_d = _q(t - ROBOT_LAG)
        pubs["fb"].put(
            RobotFeedback(
                stamp_ns=stamp,
                seq=i,
                robot_seqno=i,
                robot_tm_ms=i * 4,
                session=1,
                q_rad=arm_d,  # type: ignore[arg-type]
                track_m=track_d,
                q_planned_rad=arm_d,  # type: ignore[arg-type]
                track_planned_m=track_d,
                p_RF_m=(0.0, 0.0, 0.0),
                q_RF=(1.0, 0.0, 0.0, 0.0),
                motor=MotorState.ON,
                mci=MciState.RUNNING,
                rapid=RapidState.RUNNING,
                convergence_met=True,
                utilization_pct=None,
                streaming=True,
                reply_us=80.0,
            )
        )
        p, rpy = _deck(t)
        lengths = leg_lengths(geom, p, rotation_from_rpy(*rpy))
        pubs["legs"].put(
            StewartLegTarget(
                stamp,
                i,
                tuple(float(x) for x in lengths),  # type: ignore[arg-type]
                (0.0,) * 6,
                StewartCommand.ENGAGE,
            )
        )
        p_d, rpy_d = _deck(t - DECK_LAG)
        pubs["sfb"].put(
            StewartFeedback(
                stamp,
                i,
                tuple(float(x) for x in lengths),  # type: ignore[arg-type]
                StewartState.ENGAGED,
                0,
                p_d,
                rpy_d,
                fk_valid=True,
            )
        )
        # Every cycle's stages; one long cycle, spent in the IK.
        stages = (10.0, 0.0, 20.0, 5.0, 3000.0 if i == 400 else 30.0, 15.0, 8.0)
        pubs["state"].put(replace(loop_state(i, phase=phase, t=t), stamp_ns=stamp, stage_us=stages))
    rec.close()
    return run_dir


def test_estimate_lag_finds_a_known_delay() -> None:
    t = np.arange(0, 4, 1 / RATE)
    ref = np.column_stack([np.sin(t), np.cos(2 * t)])
    y = np.column_stack([np.sin(t - 0.05), np.cos(2 * (t - 0.05))])
    lag, rms = estimate_lag(t, ref, t, y, 0.3)
    assert lag == pytest.approx(0.05, abs=0.0015) and rms < 1e-3


def test_report_on_a_synthetic_run(tmp_path: Path) -> None:
    run_dir = _record(tmp_path)
    result = write_report(run_dir)
    names = sorted(f.name for f in result.figures)
    assert names == [
        "deck.png",
        "loop_timing.png",
        "phases.png",
        "robot_difference.png",
        "robot_joints.png",
        "robot_xyz.png",
        "vehicle_deck.png",
    ]
    for f in result.figures:
        assert f.stat().st_size > 10_000  # a drawn figure, not an empty canvas
    r = result.metrics["robot"]
    assert r["samples_calculated"] == 1000
    assert r["lag_s"] == pytest.approx(ROBOT_LAG, abs=0.0015)
    assert r["position_diff_rms_lag_removed_m"] < 0.5e-3
    assert r["position_diff_max_m"] > 5e-3  # a 20 ms lag on a moving arm shows
    assert r["track_diff_max_m"] == pytest.approx(0.5 * 0.8 * ROBOT_LAG, rel=0.1)
    d = result.metrics["deck"]
    assert d["lag_s"] == pytest.approx(DECK_LAG, abs=0.0015)
    assert d["heave_diff_rms_m"] == pytest.approx(0.05 * 1.5 * DECK_LAG / math.sqrt(2), rel=0.15)
    assert result.metrics["touchdown_t_s"] == pytest.approx(3.5, abs=0.01)
    assert [p["phase"] for p in result.metrics["phases"]] == ["SEARCH", "APPROACH", "TOUCHDOWN"]
    stages = result.metrics["loop"]["stages"]
    assert stages["ik"]["max_us"] == 3000.0 and stages["ik"]["median_us"] == 30.0
    assert stages["inputs"]["median_us"] == 10.0
    md = result.report_md.read_text()
    assert "| ik | 30 µs | 30 µs | 3000 µs |" in md
    assert "robot lag (calculated → executed) | 20 ms" in md
    assert "![robot_xyz](robot_xyz.png)" in md
    assert json.loads((run_dir / "report.json").read_text())["robot"]["lag_s"] == r["lag_s"]


def test_report_cli_and_missing_inputs(tmp_path: Path, capsys) -> None:
    keys = Keys("lab")
    bus = InMemoryBus()
    rec = Recorder(bus, keys, tmp_path)
    run_dir = rec.start("empty")
    bus.publisher(keys.loop_state, type(loop_state(0))).put(loop_state(0))
    rec.close()
    assert hilgw(["report", str(run_dir), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["messages"] == {"loop/state": 1}
    text = (run_dir / "report.md").read_text()
    assert "robot figures skipped" in text and "deck figure skipped" in text
    assert hilgw(["report", str(tmp_path / "nope")]) == 2
    assert "no recording" in capsys.readouterr().err
