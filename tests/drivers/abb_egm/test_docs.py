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


def test_the_rapid_module_has_the_arguments_the_docs_rely_on():
    rapid = (DOCS / "HilEgm.mod").read_text()
    arguments = (
        "EGMSetupUC", "\\CommTimeout", "EGMActJoint", "\\J7", "\\MaxSpeedDeviation",
        "EGMRunJoint", "\\NoWaitCond", "\\CondTime", "EGMStop", "ERR_UDPUC_COMM",
    )  # fmt: skip
    for needed in arguments:
        assert needed in rapid, needed
    assert '"HilEgmDevice"' in rapid
