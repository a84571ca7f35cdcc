"""``hilgw driver stewart``: stream the loop's leg targets to a Stewart platform controller.

Examples::

    hilgw emulate stewart &                                # the emulator on 127.0.0.1:7410
    hilgw driver stewart                                   # HSP v1 Length mode at 250 Hz
    hilgw driver stewart --rate 1000 --mode dof --controller 192.168.1.20:7410
    hilgw driver stewart --codec mybase --codec-module labcodecs.mybase   # a lab's codec

Subscribes ``hil/<cell>/stewart/leg_targets``; publishes ``.../stewart/feedback``
(pose by FK), ``.../health/stewart`` and the liveliness token
``.../alive/stewart_driver``. Stops cleanly on Ctrl-C or SIGTERM: the platform
is stopped (or parked, ``--park-on-exit``) and held, then Zenoh is closed.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from types import FrameType

from hilmsg.errors import ConfigError
from hilmsg.signals import set_from_signal, wait


def register_driver(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "stewart",
        help="Stewart platform driver: leg targets → checked UDP leg-length stream",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(p)
    p.set_defaults(func=run)


def parse_address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"{text!r}: expected HOST:PORT")
    try:
        return host, int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: port is not a number") from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    from drivers.stewart.driver import DEFAULT_CONTROLLER_PORT

    p.add_argument(
        "--controller",
        type=parse_address,
        default=("127.0.0.1", DEFAULT_CONTROLLER_PORT),
        metavar="HOST:PORT",
        help="the platform controller (default 127.0.0.1:%(default)s)".replace(
            "%(default)s", str(DEFAULT_CONTROLLER_PORT)
        ),
    )
    p.add_argument(
        "--local",
        type=parse_address,
        default=("127.0.0.1", 0),
        metavar="HOST:PORT",
        help="bind the driver's socket here (default 127.0.0.1:0, OS-chosen port)",
    )
    p.add_argument(
        "--accept-from",
        type=parse_address,
        default=None,
        metavar="HOST:PORT",
        help="accept feedback only from this address (default: the controller address)",
    )
    p.add_argument("--rate", type=float, default=250.0, help="stream rate, 60..1000 Hz")
    p.add_argument("--mode", choices=("length", "dof"), default="length", help="wire mode")
    p.add_argument("--codec", default="hsp1", help="codec name (default %(default)s)")
    p.add_argument(
        "--codec-module", default=None, help="import this module first (it registers --codec)"
    )
    p.add_argument("--ramp-speed", type=float, default=0.05, help="engage/park ramp speed, m/s")
    p.add_argument("--ramp-accel", type=float, default=0.5, help="engage/park ramp accel, m/s²")
    p.add_argument(
        "--target-timeout", type=float, default=0.05, help="targets older than this are stale, s"
    )
    p.add_argument(
        "--park-on-exit", action="store_true", help="park (not just hold) on Ctrl-C / SIGTERM"
    )
    p.add_argument(
        "--shutdown-timeout", type=float, default=2.0, help="bound on the stop/park at exit, s"
    )
    p.add_argument("--realtime", action="store_true", help="freeze the GC; SCHED_FIFO if permitted")
    p.add_argument("--cell", default="lab", help="Zenoh key prefix hil/<cell>/")
    p.add_argument(
        "--zenoh-listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="Zenoh listen endpoint (repeatable; default tcp/127.0.0.1:0)",
    )
    p.add_argument(
        "--zenoh-connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument(
        "--status-every", type=float, default=2.0, help="print the state every N s (0: never)"
    )


def build_config(args: argparse.Namespace) -> object:
    from drivers.stewart.driver import DriverConfig
    from drivers.stewart.protocol import WireMode
    from drivers.stewart.safety import SafetyParams

    return DriverConfig(
        controller=args.controller,
        local=args.local,
        accept_from=args.accept_from,
        rate_hz=args.rate,
        codec=args.codec,
        codec_module=args.codec_module,
        mode=WireMode.DOF if args.mode == "dof" else WireMode.LENGTH,
        cell=args.cell,
        safety=SafetyParams(ramp_speed_mps=args.ramp_speed, ramp_accel_mps2=args.ramp_accel),
        target_timeout_s=args.target_timeout,
        max_extrapolation_s=min(0.02, args.target_timeout),
        park_on_shutdown=args.park_on_exit,
        shutdown_timeout_s=args.shutdown_timeout,
        realtime=args.realtime,
    )


def run(args: argparse.Namespace) -> int:
    from drivers.stewart.driver import DriverConfig, StewartDriver
    from hilmsg.bus import BusConfig, ZenohBus

    try:
        cfg = build_config(args)
        assert isinstance(cfg, DriverConfig)
        bus_cfg = BusConfig(
            listen=tuple(args.zenoh_listen or ("tcp/127.0.0.1:0",)),
            connect=tuple(args.zenoh_connect or ()),
        )
    except (ConfigError, ValueError) as exc:
        print(f"hilgw driver stewart: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        set_from_signal(stop)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    bus = ZenohBus(bus_cfg)
    driver = StewartDriver(cfg, bus)
    try:
        try:
            driver.configure()
        except (OSError, ConfigError) as exc:
            print(f"hilgw driver stewart: {exc}", file=sys.stderr)
            return 1
        driver.activate()
        host, port = cfg.controller
        local = getattr(driver.transport, "local_address", "?")
        print(
            f"stewart driver: {cfg.codec} {cfg.mode.name} at {cfg.rate_hz:g} Hz to {host}:{port} "
            f"(from {local}), keys under hil/{cfg.cell}/",
            file=sys.stderr,
            flush=True,
        )
        deadline = None if args.duration is None else time.monotonic() + args.duration
        every = args.status_every if args.status_every > 0 else None
        while not stop.is_set():
            timeout = every
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                timeout = left if timeout is None else min(timeout, left)
            if wait(stop, timeout) or every is None:
                continue
            if driver.error is not None:
                print(
                    f"hilgw driver stewart: stream thread failed: {driver.error!r}", file=sys.stderr
                )
                return 1
            s = driver.stats()
            print(
                f"{s.mode.name:<8} sent {s.sent} fb {s.rx_feedback} bad {s.rx_bad} "
                f"refused {s.refused_targets} jitter p99 {s.send_period_jitter_us_p99:.0f} µs | "
                f"{s.reason}",
                file=sys.stderr,
                flush=True,
            )
        return 0 if driver.error is None else 1
    finally:
        driver.close()
        if driver.core is not None:
            end = driver.stats()
            print(
                f"stewart driver stopped ({end.mode.name}): sent {end.sent}, "
                f"limit violations {end.audit_violations}",
                file=sys.stderr,
            )
        bus.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
