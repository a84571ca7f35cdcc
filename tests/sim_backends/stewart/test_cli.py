"""``hilgw emulate stewart``, run in-process for a moment."""

import pytest

from gateway.cli import main

pytestmark = pytest.mark.integration


def test_emulator_runs_and_stops(capsys):
    rc = main(["emulate", "stewart", "--port", "0", "--duration", "0.2", "--status-every", "0.1"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "stewart emulator on udp 127.0.0.1:" in err
    assert "stewart emulator stopped" in err


def test_bad_arguments_are_reported(capsys):
    assert main(["emulate", "stewart", "--actuator-fault", "9", "--duration", "0"]) == 2
    assert "legs are 1..6" in capsys.readouterr().err
