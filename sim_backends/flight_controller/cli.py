"""``hilgw emulate fc``: an emulated flight controller + precision-landing camera on MAVLink.

Examples::

    hilgw emulate fc                                   # hover over a moving deck → udpout 14550
    hilgw emulate fc --scenario descent --static-deck --seed 3
    hilgw emulate fc --imu-rate 1000 --gps-dropouts-per-min 2 --garbage 0.01

Pair it with ``hilgw driver mavlink`` (default ``udpin:127.0.0.1:14550``).
Stops cleanly on Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from dataclasses import replace
from types import FrameType
from typing import TYPE_CHECKING

from hilmsg.errors import ConfigError
from hilmsg.signals import set_from_signal, wait

if TYPE_CHECKING:
    from sim_backends.flight_controller.emulator import FcEmulatorConfig
    from sim_backends.flight_controller.truth import ScriptedTruth


def register_emulator(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "fc",
        help="flight controller + camera emulator (MAVLink 2 over UDP)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from sim_backends.flight_controller.truth import SCENARIOS

    p.add_argument(
        "--connection",
        default="udpout:127.0.0.1:14550",
        help="udpout:HOST:PORT (send to the driver) or udpin:HOST:PORT (default %(default)s)",
    )
    p.add_argument("--scenario", choices=SCENARIOS, default="hover", help="scripted head motion")
    p.add_argument("--static-deck", action="store_true", help="the deck does not move")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default %(default)s)")
    p.add_argument("--imu-rate", type=float, default=250.0, help="HIGHRES_IMU rate, Hz (200–1000)")
    p.add_argument("--camera-rate", type=float, default=30.0, help="camera frames per second")
    p.add_argument(
        "--gps-dropouts-per-min",
        type=float,
        default=0.5,
        help="random GPS fix losses per minute (default %(default)s)",
    )
    p.add_argument("--garbage", type=float, default=0.0, help="P(garbage bytes before a frame)")
    p.add_argument(
        "--crc-errors", type=float, default=0.0, help="P(a frame's checksum is corrupted)"
    )
    p.add_argument(
        "--unix-time", action="store_true", help="time_usec in Unix time, not since boot"
    )
    p.add_argument("--system-id", type=int, default=1, help="MAVLink system id (default 1)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")


def build(args: argparse.Namespace) -> tuple[FcEmulatorConfig, ScriptedTruth]:
    """``(FcEmulatorConfig, TruthSource)`` the arguments describe (raises ConfigError)."""
    from controller.sensor_models import CameraModelParams, GpsModelParams, ImuModelParams
    from sim_backends.flight_controller.emulator import FcEmulatorConfig
    from sim_backends.flight_controller.truth import scripted

    cfg = FcEmulatorConfig(
        connection=args.connection,
        system_id=args.system_id,
        seed=args.seed,
        imu=ImuModelParams(rate_hz=args.imu_rate),
        gps=GpsModelParams(dropout_rate_per_min=args.gps_dropouts_per_min),
        camera=CameraModelParams(rate_hz=args.camera_rate),
        unix_time_usec=args.unix_time,
    )
    cfg = replace(cfg, rates={**cfg.rates, "imu": args.imu_rate, "camera": args.camera_rate})
    return cfg, scripted(args.scenario, moving_deck=not args.static_deck)


def run(args: argparse.Namespace) -> int:
    from sim_backends.flight_controller.emulator import FlightControllerEmulator

    try:
        cfg, truth = build(args)
    except (ConfigError, ValueError) as exc:
        print(f"hilgw emulate fc: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        set_from_signal(stop)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    emu = FlightControllerEmulator(cfg, truth)
    try:
        try:
            emu.configure()
            emu.core.set_corruption(args.garbage, args.crc_errors)
        except (OSError, ConfigError) as exc:
            print(f"hilgw emulate fc: {exc}", file=sys.stderr)
            return 1
        emu.activate()
        print(
            f"fc emulator ({args.scenario}, seed {args.seed}) on {emu.local_address} "
            f"→ {cfg.connection}",
            file=sys.stderr,
            flush=True,
        )
        deadline = None if args.duration is None else time.monotonic() + args.duration
        while not stop.is_set():
            timeout = 5.0
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                timeout = min(timeout, left)
            if wait(stop, timeout):
                break
            c = emu.core
            print(
                f"sent {sum(c.sent.values())} msgs ({c.sent['landing_target']} targets, "
                f"camera lost {sum(c.camera.lost.values())}/{c.camera.frames}), "
                f"timesync answered {c.timesync_answered}, missed {c.missed}",
                file=sys.stderr,
            )
        return 0 if not emu.error else 1
    finally:
        emu.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
