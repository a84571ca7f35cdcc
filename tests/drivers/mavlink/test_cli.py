"""``hilgw driver mavlink`` and ``hilgw emulate fc``: parsing, registration, short runs."""

import socket

import pytest

from drivers.mavlink.cli import build_config
from gateway.cli import build_parser, main
from hilmsg.errors import ConfigError
from sim_backends.flight_controller.cli import build


def test_driver_command_is_registered_and_builds_its_config():
    args = build_parser().parse_args(
        ["driver", "mavlink", "--connection", "serial:/dev/ttyACM0:57600", "--origin",
         "52.0,4.3,45.5", "--geoid-undulation", "43.2", "--request-rates", "--no-timesync"]
    )  # fmt: skip
    cfg = build_config(args)
    assert cfg.connection == "serial:/dev/ttyACM0:57600"
    assert (cfg.frame.origin.lat_deg, cfg.frame.origin.h_m) == (52.0, 45.5)
    assert cfg.frame.geoid_undulation_m == 43.2
    assert cfg.request_rates and not cfg.clock.use_timesync


def test_rate_requests_from_the_command_line():
    args = build_parser().parse_args(
        ["driver", "mavlink", "--rate", "scaled_imu=100", "--rate", "ATTITUDE=50"]
    )
    cfg = build_config(args)
    assert cfg.request_rates
    assert cfg.rate_requests == (("SCALED_IMU", 100.0), ("ATTITUDE", 50.0))
    for bad in ("SCALED_IMU", "SCALED_IMU=fast", "NOPE=5"):
        with pytest.raises(ConfigError):
            build_config(build_parser().parse_args(["driver", "mavlink", "--rate", bad]))


def test_driver_command_refuses_a_bad_origin():
    args = build_parser().parse_args(["driver", "mavlink", "--origin", "north"])
    with pytest.raises(ConfigError):
        build_config(args)
    assert main(["driver", "mavlink", "--origin", "1,2"]) == 2
    assert main(["driver", "mavlink", "--connection", "nope"]) == 2


def test_emulator_command_is_registered_and_builds():
    args = build_parser().parse_args(
        ["emulate", "fc", "--scenario", "descent", "--imu-rate", "500", "--static-deck"]
    )
    cfg, truth = build(args)
    assert cfg.rates["imu"] == 500.0 and cfg.imu.rate_hz == 500.0
    assert truth.deck.heave_m == 0.0


@pytest.mark.integration
def test_short_runs_exit_cleanly():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    try:
        port = rx.getsockname()[1]
        assert (
            main(["emulate", "fc", "--connection", f"udpout:127.0.0.1:{port}", "--duration", "0.3"])
            == 0
        )
        assert rx.recvfrom(65535)[0][0] == 0xFD  # MAVLink 2
    finally:
        rx.close()
    assert main(["driver", "mavlink", "--connection", "udpin:127.0.0.1:0", "--duration", "0.3",
                 "--status-every", "0"]) == 0  # fmt: skip


def test_bench_is_registered_and_its_in_process_part_runs():
    from bench.mavlink import baselines

    args = build_parser().parse_args(["bench", "mavlink", "--json", "--rate", "250"])
    # The benchmark's own options are parsed when it runs (its module is imported then).
    assert args.bench_name == "mavlink" and args.bench_args == ["--json", "--rate", "250"]
    out = baselines(200)
    assert out["framer_msgs_per_s"] > 0 and out["session_vs_pymavlink_ratio"] > 0
