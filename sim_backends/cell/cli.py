"""``hilgw emulate cell --config CELL``: the whole emulated cell in one process.

The robot controller sends EGM to the driver's port, the Stewart controller
serves HSP on its port, the flight controller + camera send MAVLink to the
MAVLink driver: the ports come from the cell file (defaults: EGM 6510, HSP
7410, MAVLink 14550, all on 127.0.0.1). Stops on Ctrl-C or SIGTERM.

The emulated devices' own state changes are logged as a real controller's
event log would show them, with the Unix time (one line each, e.g.
``emulated cell: t_unix=1765700000.123 robot at_rest``): the robot's motion
(``moving`` / ``at_rest``: every axis slower than 1e-3 rad/s or m/s) and its
MCI state, the platform's controller state and legs (``moving`` / ``at_rest``).
This is the physical truth a chaos test reads after a process died.

Started by ``hilgw run`` and its gateway dies (SIGTERM by the parent-death
signal, ``gateway/parent.py``): the cell does not vanish under the drivers'
ramp-down like switched-off hardware would. It keeps running, as the real
devices would, until they have come to rest by themselves (the robot's EGM
``CommTimeout`` ends its motion once the driver is gone, the platform's
watchdog holds it), at most ``LINGER_S``, then stops.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import threading
import time
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

from hilmsg.signals import set_from_signal, wait

if TYPE_CHECKING:
    from sim_backends.cell.emulator import EmulatedCell

log = logging.getLogger("hilgw.emulate.cell")

LINGER_S = 10.0


def register_emulator(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "cell", help="the whole emulated cell (robot, platform, FC + camera) in one process"
    )
    p.add_argument("--config", type=Path, default=None, help="cell file (default: emulated cell)")
    p.add_argument("--seed", type=int, default=0, help="sensor noise seed")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument(
        "--rt-priority",
        type=_priority,
        default=0,
        help="SCHED_FIFO priority of the whole process, every device thread (0: normal). "
        "The devices it plays are real-time machines of their own: their clocks must not "
        "wait behind the gateway's processes on a shared host",
    )
    p.add_argument("--log-level", default="INFO")
    p.set_defaults(func=run)


def _priority(text: str) -> int:
    value = int(text)
    if not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(f"{value}: a SCHED_FIFO priority is 1..99 (0: normal)")
    return value


class DeviceMonitor:
    """Logs the emulated devices' state changes (see the module doc); knows when all rest.

    Event-driven: the robot's and the platform's controller threads report a change the
    cycle it happens (their ``observer``), so nothing polls them. Attach before the cell
    starts: each device reports its initial state on its first cycle.
    """

    def __init__(self, cell: EmulatedCell) -> None:
        self.cell = cell
        self._last: dict[str, str] = {}
        self._lock = threading.Lock()
        self.at_rest = threading.Event()

    def attach(self) -> None:
        self.cell.robot.observer = self.update
        track = getattr(self.cell, "track", None)  # the track's own task, if any
        if track is not None:
            track.observer = self.update
        self.cell.stewart.observer = self.update

    def update(self, what: str, value: str) -> None:
        """``what`` (robot, robot mci, stewart, stewart legs) is now ``value``."""
        t_unix = time.time()
        with self._lock:
            if self._last.get(what) == value:
                return
            self._last[what] = value
            log.info("emulated cell: t_unix=%.3f %s %s", t_unix, what, value)
            now = self._last
            # At rest for good: the robot's motion has ended (a stream that stopped keeps
            # it RUNNING until its CommTimeout) and the platform is not following.
            resting = (
                now.get("robot") == "at_rest"
                and now.get("robot mci") not in (None, "RUNNING")
                and now.get("track", "at_rest") == "at_rest"
                and now.get("track mci") != "RUNNING"
                and now.get("stewart legs") == "at_rest"
                and now.get("stewart") not in (None, "ENGAGING", "ENGAGED")
            )
        if resting:
            self.at_rest.set()
        else:
            self.at_rest.clear()


def _realtime(priority: int) -> str:
    """SCHED_FIFO for this thread before the devices' threads start (they inherit it), and
    a short GIL switch interval: a device thread must not wait 5 ms (CPython's default) for
    the interpreter while another device's thread holds it."""
    import sys

    sys.setswitchinterval(0.0005)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        return f"SCHED_FIFO {priority} unavailable ({exc}): normal scheduling"
    return f"SCHED_FIFO {priority} (every device thread)"


def run(args: argparse.Namespace) -> int:
    # Composition at the command's edge: the cell file is the gateway's vocabulary.
    from gateway.cell import build_geometry
    from gateway.config import load_cell
    from gateway.emulated_cell import cell_emulator_config
    from gateway.parent import expected_parent, parent_died
    from sim_backends.cell.emulator import EmulatedCell

    logging.basicConfig(level=args.log_level, format="%(asctime)s cell %(levelname)s %(message)s")
    cfg = load_cell(args.config)
    geom = build_geometry(cfg)
    cell = EmulatedCell(cell_emulator_config(cfg, geom, seed=args.seed), geom.robot)
    stop = threading.Event()
    if args.rt_priority > 0:
        log.info("emulated cell scheduling: %s", _realtime(args.rt_priority))

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        set_from_signal(stop)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    monitor = DeviceMonitor(cell)
    monitor.attach()
    cell.start()
    try:
        wait(stop, args.duration)
        log.info(
            "stopping (%s): parent pid %s, expected %s",
            "signal" if stop.is_set() else "duration",
            os.getppid(),
            expected_parent(),
        )
        if parent_died(wait_s=1.0 if stop.is_set() else 0.0):
            log.warning("the gateway died: waiting for the devices to come to rest")
            if monitor.at_rest.wait(LINGER_S):
                log.info("the devices are at rest: stopping")
            else:
                log.warning("the devices did not come to rest within %.0f s: stopping", LINGER_S)
    finally:
        cell.stop()
    return 0
