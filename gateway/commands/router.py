"""``hilgw router``: a Zenoh router for a multi-host cell (zenohd is not on PyPI).

The loop PC and the robot PC each run their processes as Zenoh peers or
clients connected to this router (``[zenoh] connect`` in the cell file, or
``--zenoh-connect`` on a driver). Multicast scouting stays off; optional
user/password authentication (the password from an environment variable).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from types import FrameType

from hilmsg.bus import BusConfig, ZenohBus
from hilmsg.signals import set_from_signal, wait


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("router", help="a Zenoh router for a multi-host cell")
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        help="endpoint to listen on (repeatable; default tcp/127.0.0.1:7447)",
    )
    p.add_argument("--connect", action="append", default=[], help="another router to join")
    p.add_argument("--user", default=None, help="require this Zenoh user")
    p.add_argument("--password-env", default=None, help="environment variable with its password")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    password = os.environ.get(args.password_env) if args.password_env else None
    if args.user and not password:
        print(f"hilgw router: --user needs a password in ${args.password_env}", file=sys.stderr)
        return 2
    cfg = BusConfig(
        mode="router",
        listen=tuple(args.listen or ["tcp/127.0.0.1:7447"]),
        connect=tuple(args.connect),
        user=args.user,
        password=password,
    )
    stop = threading.Event()

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        set_from_signal(stop)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    bus = ZenohBus(cfg)
    print(f"hilgw router: listening on {', '.join(cfg.listen)}", flush=True)
    try:
        wait(stop)
    finally:
        bus.close()
    return 0
