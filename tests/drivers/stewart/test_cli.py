"""``hilgw driver stewart``, run in-process for a moment against the emulator."""

import pytest

from gateway.cli import build_parser, main
from sim_backends.stewart.emulator import StewartEmulator

pytestmark = pytest.mark.integration


def test_both_commands_are_discovered():
    parser = build_parser()
    args = parser.parse_args(["driver", "stewart", "--rate", "500", "--controller", "h:1"])
    assert args.rate == 500.0
    assert args.controller == ("h", 1)
    args = parser.parse_args(["emulate", "stewart", "--port", "0"])
    assert args.port == 0
    with pytest.raises(SystemExit):
        parser.parse_args(["driver", "stewart", "--controller", "nohost"])


def test_driver_streams_to_the_emulator_and_stops(capsys):
    with StewartEmulator() as emu:
        host, port = emu.address
        rc = main(
            [
                "driver",
                "stewart",
                "--controller",
                f"{host}:{port}",
                "--duration",
                "0.5",
                "--status-every",
                "0.2",
            ]
        )
        assert rc == 0
        assert emu.stats().accepted > 20
    err = capsys.readouterr().err
    assert "limit violations 0" in err


def test_bad_arguments_are_reported(capsys):
    assert main(["driver", "stewart", "--rate", "5000", "--duration", "0"]) == 2
    assert "rate_hz 5000" in capsys.readouterr().err
