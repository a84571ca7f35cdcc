"""``hilgw driver egm``: the ABB EGM driver standalone, on the cell's Zenoh bus.

Examples::

    hilgw driver egm                                  # udp 127.0.0.1:6510, controller 127.0.0.1
    hilgw driver egm --bind GATEWAY_IP --controller ROBOT_IP   # a real cell (see docs/egm)
    hilgw driver egm --no-bus --status-s 1            # answer and hold; no Zenoh (a dry run)
    hilgw driver egm --port 6510 --track-port 6511    # a real IRC5: the track in its own task
    hilgw emulate robot --sensor-port 6510            # the emulated controller, in another shell

The controller's UdpUc device names this host's address and ``--port`` (and, with the
track in its own motion task, the track task's UdpUc device ``--track-port``). The
driver answers every datagram from the first one on; it holds the measured
position until fresh targets arrive on ``hil/<cell>/robot/joint_targets``
(pose mode: ``pose_targets``), then ramps in. Stops cleanly on Ctrl-C or
SIGTERM: ramp down, hold, release the socket, close Zenoh.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
import threading
import time
from types import FrameType
from typing import Any

from drivers.abb_egm.driver import EgmDriver, EgmDriverConfig
from drivers.abb_egm.limits import JointLimits
from drivers.abb_egm.pair import EgmPair, track_session_config
from hilmsg.errors import ConfigError
from hilmsg.signals import set_from_signal, wait

# Measured with `hilgw bench egm` (BENCHMARKS.md). SCHED_FIFO takes the reply's p99 on a
# shared 2-core host from ~2.5 ms to under 1 ms. The busy-wait around each datagram is off:
# a SCHED_FIFO thread asleep in poll() answers within the floor's own wake-up (the floor
# never spins either), and the spin cost up to 2 x 300 us of CPU per 4 ms cycle
# (0.07-0.15 core) for no better tail (BENCHMARKS.md, "hilgw bench egm").
SPIN_US = 0.0
RT_PRIORITY = 30


def register_driver(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "egm",
        help="ABB EGM driver: joint targets on Zenoh → the robot controller over UDP",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = EgmDriverConfig()
    jl = JointLimits()
    g = p.add_argument_group("UDP (EGM)")
    g.add_argument("--bind", default=d.bind_host, help="local address (default %(default)s)")
    g.add_argument("--port", type=int, default=d.port, help="local UDP port (default %(default)s)")
    g.add_argument(
        "--controller",
        default=d.controller_host,
        help="the only accepted source address: the robot controller (default %(default)s)",
    )
    g.add_argument(
        "--controller-port",
        type=int,
        default=0,
        help="accept only this source port too (default 0: any)",
    )
    g = p.add_argument_group("EGM")
    g.add_argument("--mode", choices=("joint", "pose"), default=d.mode)
    g.add_argument("--no-track", action="store_true", help="no track at all")
    g.add_argument(
        "--track-port",
        type=int,
        default=None,
        help="the track is its own EGM session (its own motion task and UdpUc device, as a "
        "real IRC5 guides a track), answered on this UDP port; the robot's session then "
        "carries A1..A6 only. Without it the track travels in the robot's session as "
        "externalJoints[0] (a single-session controller: see docs/egm/README.md)",
    )
    g.add_argument(
        "--track-controller-port",
        type=int,
        default=0,
        help="accept the track session's datagrams only from this source port (default 0: any)",
    )
    g.add_argument(
        "--robotware",
        choices=("auto", "6.08", "6.10", "7.16"),
        default=d.robotware,
        help="schema of the controller's EgmRobot (default: detect per datagram)",
    )
    g.add_argument(
        "--sample-rate", type=int, default=1, help="the controller's \\SampleRate in 4 ms steps"
    )
    g.add_argument("--stale-ms", type=float, default=d.stale_after_s * 1e3)
    g.add_argument("--ramp-s", type=float, default=d.ramp_s)
    g.add_argument("--no-speed-ff", action="store_true", help="send no speed feed-forward")
    g.add_argument(
        "--stream-feedback-ms",
        type=float,
        default=d.stream_feedback_period_s * 1e3,
        help="while streaming, one RobotFeedback per N ms at most (default %(default)s: "
        "every other datagram; 0: every datagram, e.g. for a full-rate recording)",
    )
    g.add_argument(
        "--variant",
        default=None,
        help="the IRB 7600 variant (e.g. 400/2.55): its joint ranges and speeds, as the loop "
        "has them (controller/robot/params.py); default: the 500/2.55's",
    )
    g.add_argument(
        "--accel-ramp-s",
        type=float,
        default=None,
        help="with --variant: each joint's acceleration limit is its speed over this (the "
        "cell file's robot.accel_ramp_s; default 0.25 s)",
    )
    g.add_argument("--track-min-m", type=float, default=jl.track_min_m)
    g.add_argument("--track-max-m", type=float, default=jl.track_max_m)
    g.add_argument("--track-speed-mps", type=float, default=jl.track_speed_mps)
    g.add_argument("--track-accel-mps2", type=float, default=jl.track_accel_mps2)
    g = p.add_argument_group("real time (the driver's own process; 0 turns each off)")
    g.add_argument(
        "--spin-us",
        type=float,
        default=SPIN_US,
        help="busy-wait this long either side of the next expected datagram "
        "(default %(default)s µs: sleep in poll; costs up to 2 × that of CPU per cycle)",
    )
    g.add_argument(
        "--rt-priority",
        type=int,
        default=RT_PRIORITY,
        help="SCHED_FIFO priority of the UDP thread (default %(default)s; without the "
        "privilege it falls back to normal scheduling and says so); the driver's other "
        "threads run 1-3 below it",
    )
    g.add_argument(
        "--no-gc-freeze",
        action="store_true",
        help="leave Python's cyclic collector to trigger itself (default: frozen, scheduled)",
    )

    g = p.add_argument_group("bus")
    g.add_argument("--cell", default="lab", help="Zenoh key prefix hil/<cell>/")
    g.add_argument(
        "--zenoh-listen",
        action="append",
        default=None,
        help="Zenoh listen endpoint (repeatable; default tcp/127.0.0.1:0)",
    )
    g.add_argument("--zenoh-connect", action="append", default=[], help="Zenoh connect endpoint")
    g.add_argument("--no-bus", action="store_true", help="no Zenoh: answer and hold only")
    g.add_argument("--process", default="egm", help="liveliness token hil/<cell>/alive/<name>")
    p.add_argument("--inactive", action="store_true", help="configure only: hold, never stream")
    p.add_argument("--status-s", type=float, default=0.0, help="print link status every N s")
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after N s (0: never)")
    p.add_argument("--log-level", default="INFO")


def track_config_from_args(
    args: argparse.Namespace, robot: EgmDriverConfig
) -> EgmDriverConfig | None:
    """The track session's configuration (``--track-port``), or None for one session."""
    if args.track_port is None:
        return None
    if args.no_track:
        raise ConfigError(
            "--track-port and --no-track: the track is either its own session or absent"
        )
    if args.mode != "joint":
        raise ConfigError("--track-port: the track's own session needs --mode joint")
    return track_session_config(robot, args.track_port, args.track_controller_port)


def config_from_args(args: argparse.Namespace) -> EgmDriverConfig:
    track = {
        "track_min_m": args.track_min_m,
        "track_max_m": args.track_max_m,
        "track_speed_mps": args.track_speed_mps,
        "track_accel_mps2": args.track_accel_mps2,
    }
    limits = (
        JointLimits(**track)
        if args.variant is None
        else JointLimits.of_variant(
            args.variant, 0.25 if args.accel_ramp_s is None else args.accel_ramp_s, **track
        )
    )
    return EgmDriverConfig(
        bind_host=args.bind,
        port=args.port,
        controller_host=args.controller,
        controller_port=args.controller_port,
        mode=args.mode,
        has_track=not args.no_track and args.track_port is None,
        robotware=args.robotware,
        sample_rate=args.sample_rate,
        joint_limits=limits,
        stale_after_s=args.stale_ms * 1e-3,
        ramp_s=args.ramp_s,
        speed_feedforward=not args.no_speed_ff,
        stream_feedback_period_s=args.stream_feedback_ms * 1e-3,
        spin_s=args.spin_us * 1e-6,
        rt_priority=args.rt_priority,
        gc_freeze=not args.no_gc_freeze,
    )


class StopSignal:
    """Ctrl-C and SIGTERM set one event; the previous handlers come back on restore()."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self._old: dict[int, Any] = {}

    def install(self) -> StopSignal:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, _signum: int, _frame: FrameType | None) -> None:
        set_from_signal(self.event)  # not event.set(): see hilmsg.signals

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()


# The bus's threads (Zenoh's own and the subscription's drain thread, which hand each target
# over) run this far below the endpoint, under the feedback dispatcher and the health thread.
BUS_PRIORITY_BELOW = 3


def _realtime_bus_threads(rt_priority: int) -> None:
    """SCHED_FIFO for the threads the bus is about to start: this thread's policy, which they
    inherit. As ordinary threads on a loaded host they held a target back for 5-17 ms
    before the endpoint saw it (``hilgw bench loop``: ``cycle_to_driver`` p99)."""
    if rt_priority <= BUS_PRIORITY_BELOW:
        return
    import os

    with contextlib.suppress(OSError, AttributeError):
        prio = rt_priority - BUS_PRIORITY_BELOW
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.INFO),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    try:
        cfg = config_from_args(args)
        track_cfg = track_config_from_args(args, cfg)
    except ConfigError as exc:
        print(f"hilgw driver egm: {exc}", file=sys.stderr)
        return 2
    stop = StopSignal().install()
    bus: Any = None
    node: Any = None
    driver: EgmDriver | EgmPair | None = None
    try:
        if args.no_bus:
            driver = EgmDriver(cfg) if track_cfg is None else EgmPair(cfg, track_cfg)
            driver.configure()
            if not args.inactive:
                driver.activate()
        else:
            from drivers.abb_egm.node import EgmNode
            from hilmsg.bus import BusConfig, ZenohBus
            from hilmsg.keys import Keys

            listen = tuple(args.zenoh_listen or ("tcp/127.0.0.1:0",))
            _realtime_bus_threads(cfg.rt_priority)
            bus = ZenohBus(BusConfig(listen=listen, connect=tuple(args.zenoh_connect)))
            node = EgmNode(bus, cfg, Keys(args.cell), process=args.process, track=track_cfg)
            node.start(activate=not args.inactive)
            driver = node.driver
        host, port = driver.address
        where = f"udp {host}:{port}"
        if isinstance(driver, EgmPair):
            where = (
                f"robot session udp {host}:{port}, track session udp %s:%d" % driver.track_address
            )
        print(f"hilgw driver egm: {where}, controller {cfg.controller_host}", flush=True)
        deadline = time.monotonic() + args.duration_s if args.duration_s > 0 else None
        period = args.status_s if args.status_s > 0 else 0.5
        while not wait(stop.event, period):
            if driver.state.name == "ERROR":
                print(f"hilgw driver egm: endpoint failed: {driver.error}", file=sys.stderr)
                return 1
            if args.status_s > 0:
                h = driver.health()
                print(f"{h.state.name:8s} {h.detail} | rx {h.rx_count} tx {h.tx_count} "
                      f"bad {h.rx_bad} loss {h.loss_ratio:.3%} jitter p99 "
                      f"{h.period_jitter_us_p99:.0f} us", flush=True)  # fmt: skip
            if deadline is not None and time.monotonic() >= deadline:
                break
        return 0
    except ConfigError as exc:
        print(f"hilgw driver egm: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.close()
        elif driver is not None:
            driver.close()
        if bus is not None:
            bus.close()
        stop.restore()
        if driver is not None:
            _summary(driver)


def _summary(driver: EgmDriver | EgmPair) -> None:
    """One line at exit: what the link did (also read by ``hilgw bench egm``); with the
    track in its own session, a second line for that session."""
    if isinstance(driver, EgmPair):
        _summary(driver.robot)
        _summary(driver.track)
        return
    s = driver.stats()
    if s is None:
        return
    print(
        f"hilgw driver egm: {'track session ' if driver.config.track_only else ''}"
        f"summary rx {s.rx_valid} tx {s.tx_count} bad {s.rx_bad} "
        f"foreign {s.rx_foreign} lost {s.lost} dup {s.duplicates} late-order {s.reordered} "
        f"sessions {s.session} reply_us_median {s.reply_us_median:.1f} "
        f"reply_us_p99 {s.reply_us_p99:.1f} late_replies {s.late_replies} "
        f"refused {s.refused_targets} prepared {driver.prepared_replies} "
        f"{driver.endpoint.rt_note}".rstrip(),
        flush=True,
    )
