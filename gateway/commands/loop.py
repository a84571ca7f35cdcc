"""``hilgw loop --config CELL``: the real-time loop process (normally started by ``hilgw run``).

It joins the cell's Zenoh network (connecting to the gateway's endpoint),
selects the cell file's default scenario, and runs at the configured rate
until Ctrl-C or SIGTERM, when it aborts (robot held, platform parked) and exits.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from pathlib import Path
from types import FrameType

from gateway.cell import build_geometry
from gateway.config import load_cell
from hilmsg.bus import ZenohBus
from hilmsg.signals import set_from_signal


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("loop", help="the real-time loop process (started by hilgw run)")
    p.add_argument("--config", type=Path, default=None, help="cell file (default: emulated cell)")
    p.add_argument("--log-level", default="INFO")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from gateway.loop import run_loop

    logging.basicConfig(level=args.log_level, format="%(asctime)s loop %(levelname)s %(message)s")
    cfg = load_cell(args.config)
    geom = build_geometry(cfg)
    stop = threading.Event()

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        set_from_signal(stop)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if cfg.loop.realtime:
        # Before the bus exists, so that Zenoh's threads inherit the policy: a callback
        # thread holding the GIL must not be preempted by the other processes of the cell
        # while the cycle waits for the GIL (priority inversion through the interpreter lock).
        from gateway.rt import try_realtime

        logging.info("loop scheduling: %s", try_realtime())
    bus = ZenohBus(cfg.zenoh.child_bus_config())
    try:
        stats = run_loop(cfg, geom, bus, stop)
    finally:
        bus.close()
    logging.info(
        "loop stopped after %d cycles, %d missed deadlines", stats.cycles, stats.missed_deadlines
    )
    return 0
