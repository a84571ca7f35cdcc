"""``hilgw export-rapid``: the paper's robot run as a RAPID module a RobotStudio user can load.

No RobotStudio here: the module is checked against RAPID's syntax rules for the
constructs it uses (module/procedure structure, declarations and
instructions ending in ``;``, identifier length, aggregate shapes) and
against the kinematics (joint targets within limits, the FK of every joint
target equal to its robtarget, the run's end points equal to the paper's).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from controller.robot import RealTimeIk, RobotConfig, build_model
from controller.robot.paper_run import PAPER_END_M, PAPER_START_M, pick_points, plan_line
from controller.robot.rapid import RapidPoint, confdata, rapid_module
from controller.robot.se3 import make_pose, rotation_from_quat
from gateway.cli import main
from hilmsg.errors import ConfigError
from hilmsg.robot import Verdict

CFG = RobotConfig.paper_cell()
MODEL = build_model(CFG)
NUM = r"-?\d+(?:\.\d+)?(?:E[+-]?\d+)?"


@pytest.fixture(scope="module")
def module_text(tmp_path_factory: pytest.TempPathFactory) -> str:
    out = tmp_path_factory.mktemp("rapid") / "HilPaperRun.mod"
    assert main(["export-rapid", "-o", str(out)]) == 0
    return out.read_text(encoding="utf-8")


def _numbers(s: str) -> list[float]:
    return [float(v) for v in re.findall(NUM, s)]


def _parse(text: str) -> dict[str, dict[str, list[float]]]:
    """Declarations by type and name, their numbers in order."""
    decl: dict[str, dict[str, list[float]]] = {}
    for m in re.finditer(r"(CONST|PERS) (\w+) (\w+) := (.*);", text):
        decl.setdefault(m.group(2), {})[m.group(3)] = _numbers(m.group(4))
    return decl


def test_module_structure_is_valid_rapid(module_text: str) -> None:
    lines = [ln.strip() for ln in module_text.splitlines() if ln.strip()]
    assert lines[0] == "MODULE HilPaperRun" and lines[-1] == "ENDMODULE"
    depth = 0
    for ln in lines[1:-1]:
        if ln.startswith("!"):
            continue
        if ln.startswith("PROC "):
            assert re.fullmatch(r"PROC [A-Za-z]\w{0,31}\(\)", ln) and depth == 0
            depth = 1
            continue
        if ln == "ENDPROC":
            assert depth == 1
            depth = 0
            continue
        assert ln.endswith(";"), ln
        assert ln.count("[") == ln.count("]"), ln
        if depth == 0:
            assert re.match(
                r"(CONST|PERS) (tooldata|speeddata|jointtarget|robtarget) \w+ := \[", ln
            )
        else:
            assert re.match(r"(MoveAbsJ|MoveJ|MoveL|ConfL) ", ln), ln
    assert depth == 0
    for ident in re.findall(r"(?:CONST|PERS) \w+ (\w+)", module_text):
        assert len(ident) <= 32 and ident[0].isalpha()


def test_declarations_and_moves(module_text: str) -> None:
    decl = _parse(module_text)
    jts, rts = decl["jointtarget"], decl["robtarget"]
    assert len(jts) == 30 and len(rts) == 30
    (tool,) = decl["tooldata"].values()
    # [robhold][[x,y,z],[q1..q4]][[mass],[cog],[aom q1..q4],ix,iy,iz] (TRUE is not a number)
    assert len(tool) == 3 + 4 + 1 + 3 + 4 + 3
    assert tool[7] > 0  # a load mass RAPID accepts
    assert abs(np.linalg.norm(tool[3:7]) - 1) < 1e-6
    main_body = module_text.split("PROC main()")[1].split("ENDPROC", maxsplit=1)[0]
    moves = re.findall(r"MoveAbsJ (\w+), (\w+)(?:\\T:=(" + NUM + r"))?, (\w+), tHead;", main_body)
    assert [m[0] for m in moves] == list(jts)
    assert moves[0][3] == "fine" and moves[-1][3] == "fine"
    assert all(m[3] == "z50" for m in moves[1:-1])
    total = sum(float(m[2]) for m in moves[1:])
    assert 20.0 < total < 26.0  # the planned run's duration
    linear = module_text.split("PROC main_linear()")[1].split("ENDPROC", maxsplit=1)[0]
    assert re.findall(r"Move[JL] (\w+),", linear) == list(rts)


def test_targets_are_within_limits_and_consistent(module_text: str) -> None:
    decl = _parse(module_text)
    lo, hi = np.degrees(CFG.lower_margin[1:]), np.degrees(CFG.upper_margin[1:])
    for (jn, jv), (rn, rv) in zip(
        decl["jointtarget"].items(), decl["robtarget"].items(), strict=True
    ):
        assert jn[2:] == rn[2:]
        assert len(jv) == 12 and len(rv) == 3 + 4 + 4 + 6
        axes, track_mm = np.array(jv[:6]), jv[6]
        assert np.all(axes >= lo - 1e-3) and np.all(axes <= hi + 1e-3)
        assert 0.0 <= track_mm <= 12_000.0
        assert jv[7:] == [9e9] * 5 and rv[12:] == [9e9] * 5
        assert rv[11] == pytest.approx(track_mm)
        q = np.concatenate([[track_mm / 1000.0], np.radians(axes)])
        X = MODEL.fk_head(q)
        np.testing.assert_allclose(X[:3, 3] * 1000.0, rv[:3], atol=0.05)  # mm
        R = rotation_from_quat(rv[3:7])
        assert np.abs(R - X[:3, :3]).max() < 1e-5
        cf = tuple(int(v) for v in rv[7:11])
        assert cf == confdata(np.radians(axes), cf[3])
    first, last = next(iter(decl["robtarget"].values())), list(decl["robtarget"].values())[-1]
    np.testing.assert_allclose(first[:3], np.array(PAPER_START_M) * 1000.0, atol=0.01)
    np.testing.assert_allclose(last[:3], np.array(PAPER_END_M) * 1000.0, atol=0.01)


def test_paper_run_is_a_feasible_joint_trajectory() -> None:
    run = plan_line(RealTimeIk(MODEL))
    assert run.feasible
    assert np.all(run.q >= CFG.lower_margin - 1e-12) and np.all(run.q <= CFG.upper_margin + 1e-12)
    assert np.all(np.abs(run.qd) <= CFG.speed_max + 1e-9)
    dqd = np.diff(run.qd, axis=0)
    assert np.all(np.abs(dqd) <= CFG.accel_max * (run.t_s[1] - run.t_s[0]) + 1e-9)
    assert run.position_error_m.max() <= 1e-6
    idx = pick_points(run, 30)
    assert idx[0] == 0 and idx[-1] == run.t_s.size - 1 and len(set(idx)) == 30


def test_infeasible_cell_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "x.mod"
    # A 2.55 m variant cannot reach 2.6 m sideways with the head level below the flange.
    assert main(["export-rapid", "--variant", "500/2.55", "-o", str(out)]) != 0
    assert not out.exists()
    assert "export-rapid:" in capsys.readouterr().err


def test_stdout_and_point_count(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["export-rapid", "--points", "5", "--module-name", "Short"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("MODULE Short") and len(_parse(text)["jointtarget"]) == 5


def test_rapid_writer_validation() -> None:
    pt = RapidPoint(np.zeros(6), 0.0, make_pose(), 0, 0.0)
    with pytest.raises(ConfigError, match="module name"):
        rapid_module("1bad", [pt, pt], np.eye(4))
    with pytest.raises(ConfigError, match="at least 2"):
        rapid_module("Ok", [pt], np.eye(4))
    with pytest.raises(ConfigError, match="six finite"):
        RapidPoint([math.nan] * 6, 0.0, make_pose(), 0, 0.0)
    assert confdata(np.radians([95, 0, 0, -10, 30, 181]), 3) == (1, -1, 2, 3)
    assert Verdict.REACHABLE == 0
