"""One cell, one description: the EGM modules, the offline module, the driver's limits and the
loop come from the same cell file, and docs/egm holds what the shipped real cell generates."""

from __future__ import annotations

import itertools
import re
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.abb_egm.rapid import EgmRapidCell, from_cell, robot_module, track_module
from gateway.config import CELLS_DIR, load_cell, parse_cell
from gateway.supervisor import child_specs
from hilmsg.errors import ConfigError

ROOT = Path(__file__).resolve().parents[3]
DOCS = ROOT / "docs" / "egm"
REAL = CELLS_DIR / "irc5-real.toml"


def _cell() -> EgmRapidCell:
    return from_cell(load_cell(REAL), source=REAL.name)


def test_docs_egm_holds_the_modules_of_the_shipped_real_cell():
    """Regenerate with: hilgw export-rapid --config gateway/cells/irc5-real.toml --egm docs/egm"""
    c = _cell()
    assert (DOCS / "HilEgmRob.mod").read_text() == robot_module(c)
    assert (DOCS / "HilEgmTrack.mod").read_text() == track_module(c)


def _arg(text: str, name: str) -> str:
    m = re.search(rf"\\{name}:=([-\d.]+)", text)
    assert m, name
    return m.group(1)


def test_the_modules_say_what_the_cell_file_and_the_driver_say():
    cfg = load_cell(REAL)
    r = cfg.robot
    rob, trk = robot_module(_cell()), track_module(_cell())
    # The start pose: the cell file's home (degrees; the track in mm).
    start = re.search(r"CONST jointtarget hil_start := \[\[([^\]]+)\]", rob)
    assert start and [float(v) for v in start.group(1).split(",")] == list(r.home_deg)
    eax = re.search(r"CONST jointtarget hil_start := \[\[[^\]]+\], \[([-\d.]+),", trk)
    assert eax and float(eax.group(1)) == pytest.approx(r.home_track_m * 1e3)
    # The ports the devices name are the driver's.
    assert f"RemotePort {r.egm_port}" in rob and f"RemotePort {r.track_egm_port}" in trk
    assert _arg(rob, "SampleRate") == _arg(trk, "SampleRate") == "4"  # 250 Hz loop
    assert float(_arg(trk, "MaxSpeedDeviation")) > r.track_speed_mps * 1e3
    # The driver hilgw run starts for this cell: both sessions, the cell's track limits.
    egm = next(c for c in child_specs(cfg, REAL) if c.name == "egm").argv
    arg = dict(itertools.pairwise(egm))
    assert arg["--port"] == str(r.egm_port) and arg["--track-port"] == str(r.track_egm_port)
    lo, hi = r.track_travel_m
    assert float(arg["--track-min-m"]) == lo and float(arg["--track-max-m"]) == hi
    assert float(arg["--track-speed-mps"]) == r.track_speed_mps
    # The start lies inside the travel the driver enforces.
    assert lo <= r.home_track_m <= hi
    # The driver's joint limits (its defaults: hilgw run passes none) are this cell's
    # variant's, as the loop has them (controller/robot/params.py).
    from controller.robot.params import variant
    from drivers.abb_egm.limits import JointLimits

    v = variant(r.variant)
    jl = JointLimits()
    assert jl.speed_rad_s == pytest.approx(v.speed_max_rad_s)
    assert jl.lower_rad == pytest.approx(v.lower_rad) and jl.upper_rad == pytest.approx(v.upper_rad)


def test_modules_only_for_the_track_in_its_own_task_and_distinct_ports():
    raw = {"robot": {"track": "robot_task"}}
    with pytest.raises(ConfigError, match="separate_task"):
        from_cell(parse_cell(raw))
    with pytest.raises(ConfigError):
        parse_cell({"robot": {"egm_port": 6600, "track_egm_port": 6600}})
    c = _cell()
    with pytest.raises(ConfigError, match="outside the travel"):
        EgmRapidCell(**{**c.__dict__, "start_track_mm": 1e7})


def test_track_true_means_its_own_task():
    assert parse_cell({"robot": {"track": True}}).robot.track_session == "separate_task"
    assert parse_cell({"robot": {"track": False}}).robot.track_session is None


def test_export_rapid_cli_writes_both_modules(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "gateway.cli", "export-rapid", "--config", str(REAL),
         "--egm", str(tmp_path)],
        capture_output=True, text=True, cwd=ROOT, check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "HilEgmRob.mod").read_text() == robot_module(_cell())
    assert (tmp_path / "HilEgmTrack.mod").read_text() == track_module(_cell())
    bad = subprocess.run(
        [sys.executable, "-m", "gateway.cli", "export-rapid", "--egm", str(tmp_path)],
        capture_output=True, text=True, cwd=ROOT, check=False,
    )  # fmt: skip
    assert bad.returncode == 2 and "--config" in bad.stderr


def test_the_offline_module_is_solved_for_the_cell_files_robot(tmp_path):
    """``export-rapid --config``: the cell's variant, track and tool, not the paper's defaults."""
    cell = tmp_path / "cell.toml"
    cell.write_text(
        '[robot]\nvariant = "150/3.5"\ntrack_travel_m = [0.0, 12.0]\ntrack_speed_mps = 1.0\n'
        "tool = { xyz_m = [0.0, 0.0, 0.2], rpy_deg = [180.0, 0.0, 0.0] }\n"
    )
    out = tmp_path / "run.mod"
    done = subprocess.run(
        [sys.executable, "-m", "gateway.cli", "export-rapid", "--config", str(cell),
         "--points", "5", "-o", str(out)],
        capture_output=True, text=True, cwd=ROOT, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    text = out.read_text()
    assert "IRB 7600-150/3.5 on a 12 m track" in text and "cell.toml" in text
    tracks = [float(m) for m in re.findall(r"\],\[([-\d.]+),9E\+09", text)]
    assert tracks and all(0.0 <= t <= 12000.0 for t in tracks)


def test_a_variant_change_reaches_the_loop_the_egm_driver_and_the_emulated_robot(tmp_path):
    """One source of truth for the joint limits: a 400/2.55 (A1 100 deg/s, not the 500/2.55's
    75) is what the loop plans within, what the EGM driver that hilgw run starts enforces, and
    what the emulated robot moves within."""
    import argparse
    import math

    from controller.robot.params import variant
    from drivers.abb_egm.cli import config_from_args, register_driver
    from gateway.cell import build_geometry
    from gateway.emulated_cell import cell_emulator_config

    cfg = parse_cell({"robot": {"variant": "400/2.55", "accel_ramp_s": 0.4}})
    v = variant("400/2.55")
    assert math.degrees(v.speed_max_rad_s[0]) == pytest.approx(100.0)
    geom = build_geometry(cfg)
    k = cfg.robot.plan_speed_fraction
    assert geom.robot.config.variant.speed_max_rad_s == pytest.approx(
        [k * s for s in v.speed_max_rad_s]
    )
    egm = next(c for c in child_specs(cfg, tmp_path / "cell.toml") if c.name == "egm").argv
    parser = argparse.ArgumentParser()
    register_driver(parser.add_subparsers())
    args = parser.parse_args(egm[egm.index("egm") :])
    jl = config_from_args(args).joint_limits
    assert jl.speed_rad_s == pytest.approx(v.speed_max_rad_s)
    assert jl.accel_rad_s2 == pytest.approx([s / 0.4 for s in v.speed_max_rad_s])
    emu = cell_emulator_config(cfg, geom).robot.limits
    assert emu.speed_rad_s == pytest.approx(v.speed_max_rad_s)
    assert emu.accel_rad_s2 == pytest.approx(jl.accel_rad_s2)
