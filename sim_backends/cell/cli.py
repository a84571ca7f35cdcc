"""``hilgw emulate cell --config CELL``: the whole emulated cell in one process.

The robot controller sends EGM to the driver's port, the Stewart controller
serves HSP on its port, the flight controller + camera send MAVLink to the
MAVLink driver: the ports come from the cell file (defaults: EGM 6510, HSP
7410, MAVLink 14550, all on 127.0.0.1). Stops on Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from pathlib import Path
from types import FrameType


def register_emulator(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "cell", help="the whole emulated cell (robot, platform, FC + camera) in one process"
    )
    p.add_argument("--config", type=Path, default=None, help="cell file (default: emulated cell)")
    p.add_argument("--seed", type=int, default=0, help="sensor noise seed")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--log-level", default="INFO")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # Composition at the command's edge: the cell file is the gateway's vocabulary.
    from gateway.cell import build_geometry
    from gateway.config import load_cell
    from gateway.emulated_cell import cell_emulator_config
    from sim_backends.cell.emulator import EmulatedCell

    logging.basicConfig(level=args.log_level, format="%(asctime)s cell %(levelname)s %(message)s")
    cfg = load_cell(args.config)
    geom = build_geometry(cfg)
    cell = EmulatedCell(cell_emulator_config(cfg, geom, seed=args.seed), geom.robot)
    stop = threading.Event()

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    cell.start()
    try:
        stop.wait(args.duration)
    finally:
        cell.stop()
    return 0
