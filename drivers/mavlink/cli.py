"""``hilgw driver mavlink``: run the MAVLink driver standalone, publishing on Zenoh.

Examples::

    hilgw driver mavlink                                   # udpin:127.0.0.1:14550 (emulator, SITL)
    hilgw driver mavlink --connection serial:/dev/ttyACM0:921600 --request-rates
    hilgw driver mavlink --origin 47.397742,8.545594,488 --geoid-undulation 47.4

Stops cleanly on Ctrl-C or SIGTERM (the thread is joined, Zenoh closed).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from types import FrameType
from typing import Any

from hilmsg.errors import ConfigError
from hilmsg.signals import set_from_signal, wait


def register_driver(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "mavlink",
        help="MAVLink adapter: flight controller / camera → SI samples on Zenoh",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--connection",
        default="udpin:127.0.0.1:14550",
        help="udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, serial:/dev/PATH[:BAUD] "
        "(default %(default)s)",
    )
    p.add_argument(
        "--baud", type=int, default=921_600, help="serial baud rate (default %(default)s)"
    )
    p.add_argument(
        "--origin",
        default=None,
        metavar="LAT,LON,H",
        help="geodetic origin of W: degrees, degrees, m above the WGS-84 ellipsoid "
        "(default: PX4 SITL home 47.397742,8.545594,488)",
    )
    p.add_argument(
        "--geoid-undulation",
        type=float,
        default=0.0,
        metavar="M",
        help="EGM96 geoid height N at the origin, m (ellipsoid = MSL + N; default 0)",
    )
    p.add_argument(
        "--baro-reference-pa",
        type=float,
        default=None,
        help="static pressure at W's z = 0, Pa (default: ISA at the origin's height)",
    )
    p.add_argument(
        "--target-system", type=int, default=0, help="follow this system id (0: first autopilot)"
    )
    p.add_argument("--system-id", type=int, default=255, help="the gateway's MAVLink system id")
    p.add_argument(
        "--component-id", type=int, default=191, help="the gateway's MAVLink component id"
    )
    p.add_argument(
        "--request-rates",
        action="store_true",
        help="ask the autopilot for the stream rates with MAV_CMD_SET_MESSAGE_INTERVAL",
    )
    p.add_argument(
        "--rate",
        action="append",
        default=None,
        metavar="MESSAGE=HZ",
        help="a rate to request (repeatable; implies --request-rates), e.g. SCALED_IMU=100 "
        "for ArduPilot, which sends no HIGHRES_IMU",
    )
    p.add_argument("--no-timesync", action="store_true", help="align clocks on arrival times only")
    p.add_argument(
        "--sim-seed",
        action="store_true",
        help="pass the loop's noise seed of each flight to an emulated flight controller "
        "(PARAM_SET SIM_SEED); not for a real autopilot",
    )
    p.add_argument(
        "--cell", default="lab", help="Zenoh key prefix hil/<cell>/ (default %(default)s)"
    )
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
        "--status-every", type=float, default=2.0, help="print the health every N s (0: never)"
    )


def build_config(args: argparse.Namespace) -> Any:
    """The :class:`MavlinkConfig` the arguments describe (raises ConfigError)."""
    from drivers.mavlink.clock import ClockParams
    from drivers.mavlink.codec import DEFAULT_ORIGIN, FrameContext
    from drivers.mavlink.config import DEFAULT_RATE_REQUESTS, MavlinkConfig
    from drivers.mavlink.geodesy import GeodeticOrigin

    origin = DEFAULT_ORIGIN
    if args.origin:
        try:
            lat, lon, h = (float(v) for v in args.origin.split(","))
        except ValueError:
            raise ConfigError(f"--origin {args.origin!r}: expected LAT,LON,H") from None
        origin = GeodeticOrigin(lat, lon, h)
    requests: tuple[tuple[str, float], ...] | None = None
    if args.rate:
        parsed = []
        for item in args.rate:
            name, sep, hz = item.partition("=")
            try:
                parsed.append((name.strip().upper(), float(hz)))
            except ValueError:
                raise ConfigError(f"--rate {item!r}: expected MESSAGE=HZ") from None
            if not sep:
                raise ConfigError(f"--rate {item!r}: expected MESSAGE=HZ")
        requests = tuple(parsed)
    frame = FrameContext(
        origin=origin,
        geoid_undulation_m=args.geoid_undulation,
        baro_reference_pa=args.baro_reference_pa,
    )
    return MavlinkConfig(
        connection=args.connection,
        baud=args.baud,
        system_id=args.system_id,
        component_id=args.component_id,
        target_system=args.target_system,
        frame=frame,
        clock=ClockParams(use_timesync=not args.no_timesync),
        request_rates=args.request_rates or requests is not None,
        rate_requests=DEFAULT_RATE_REQUESTS if requests is None else requests,
        set_sim_seed=args.sim_seed,
    )


def run(args: argparse.Namespace) -> int:
    from drivers.mavlink.driver import MavlinkDriver
    from hilmsg.bus import BusConfig, ZenohBus
    from hilmsg.keys import Keys

    try:
        cfg = build_config(args)
        keys = Keys(args.cell)
        bus_cfg = BusConfig(
            listen=tuple(args.zenoh_listen or ("tcp/127.0.0.1:0",)),
            connect=tuple(args.zenoh_connect or ()),
        )
    except (ConfigError, ValueError) as exc:
        print(f"hilgw driver mavlink: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        set_from_signal(stop)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    bus = ZenohBus(bus_cfg)
    driver = MavlinkDriver(cfg, bus, keys)
    try:
        try:
            driver.configure()
        except (OSError, ConfigError) as exc:
            print(f"hilgw driver mavlink: {exc}", file=sys.stderr)
            return 1
        driver.activate()
        where = driver.local_address
        print(
            f"mavlink driver on {cfg.connection}"
            + (f" (bound {where[0]}:{where[1]})" if where else "")
            + f", publishing under {keys.prefix}/",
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
            h = driver.last_health
            if h is not None:
                print(f"{h.state.name:<8} {h.rx_rate_hz:7.0f} msg/s  {h.detail}", file=sys.stderr)
            rates = driver.last_message_rates
            if rates:
                shown = ", ".join(f"{k} {v:.0f}" for k, v in rates.items())
                print(f"         messages/s: {shown}", file=sys.stderr)
        return 0 if driver.error == "" else 1
    finally:
        driver.close()
        bus.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
