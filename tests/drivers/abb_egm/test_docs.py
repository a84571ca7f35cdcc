"""docs/egm says what the code does: the schema file and every option named in the tables."""

import argparse
import re
from pathlib import Path

from drivers.abb_egm.cli import register_driver
from drivers.abb_egm.schema import proto_text
from sim_backends.abb_robot.cli import register_emulator

DOCS = Path(__file__).resolve().parents[3] / "docs" / "egm"


def test_the_proto_file_is_the_schema_the_driver_builds():
    text = (DOCS / "egm.proto").read_text()
    body = "\n".join(line for line in text.splitlines() if not line.startswith("//"))
    assert body.strip() == proto_text().strip()


def _options(register) -> set[str]:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    register(sub)
    (child,) = sub.choices.values()
    return {opt for action in child._actions for opt in action.option_strings}


def _documented(section: str) -> set[str]:
    text = (DOCS / "README.md").read_text()
    part = text.split(section, 1)[1].split("\n### ", 1)[0].split("\n## ", 1)[0]
    rows = [line for line in part.splitlines() if line.startswith("| `--")]
    return {m for row in rows for m in re.findall(r"`(--[a-z0-9-]+)", row.split("|")[1])}


def test_every_documented_driver_option_exists_and_every_option_is_documented():
    documented = _documented("### `hilgw driver egm`")
    options = _options(register_driver) - {"-h", "--help"}
    assert documented == options


def test_every_documented_emulator_option_exists_and_every_option_is_documented():
    documented = _documented("### `hilgw emulate robot`")
    options = _options(register_emulator) - {"-h", "--help"}
    assert documented == options


def test_the_rapid_modules_have_the_arguments_the_docs_rely_on():
    for name, unit, device in (
        ("HilEgmRob.mod", "ROB_1", '"HilEgmRob"'),
        ("HilEgmTrack.mod", "TRACK_1", '"HilEgmTrack"'),
    ):
        rapid = (DOCS / name).read_text()
        arguments = (
            "EGMGetId", f"EGMSetupUC {unit}", "\\CommTimeout", "EGMActJoint",
            "\\MaxSpeedDeviation", "EGMRunJoint", "\\NoWaitCond", "\\CondTime",
            "EGMGetState", "EGMStop", "WaitSyncTask", "EXIT;",
        )  # fmt: skip
        for needed in arguments:
            assert needed in rapid, (name, needed)
        assert device in rapid
        # No handler for a fatal error, no \J7 (a 7-axis arm's joint, not a track), no
        # \RampOutTime (no meaning with EGM_STOP_HOLD).
        code = "\n".join(line.split("!", 1)[0] for line in rapid.splitlines())
        for absent in ("ERROR", "\\J7", "\\RampOutTime"):
            assert absent not in code, (name, absent)
