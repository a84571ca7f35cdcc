"""``hilgw emulate robot``: an emulated ABB robot controller speaking EGM over UDP.

Examples::

    hilgw emulate robot                                   # → sensor at 127.0.0.1:6510, 250 Hz
    hilgw emulate robot --max-speed-deviation-deg-s 100 --cond-time-s 1e6
    hilgw emulate robot --fault loss=0.02 --fault jitter_out_s=0.005 --fault seed=7
    hilgw emulate robot --robotware 6.08 --sample-rate 2  # old force schema, every 8 ms

It is the UDP client (as a real controller is): it sends an EgmRobot every
``--sample-rate`` × 4 ms to ``--sensor-host:--sensor-port`` and moves by EGM's
motion law towards the newest EgmSensor reference. Defaults are ABB's
(\\MaxSpeedDeviation 1 °/s, \\CondTime 1 s, \\CommTimeout 1 s): a streaming
client will see the usual "far too slow" and "stops after a second" until
these are raised, exactly as on a real controller. Faults: see
``sim_backends/abb_robot/faults.py`` (``--fault NAME=VALUE``, repeatable).
Stops cleanly on Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys

from drivers.abb_egm.cli import StopSignal
from drivers.abb_egm.limits import JointLimits
from drivers.abb_egm.schema import Profile
from hilmsg.errors import ConfigError
from hilmsg.signals import wait
from sim_backends.abb_robot.emulator import EmulatedRobot, RobotEmulatorConfig
from sim_backends.abb_robot.faults import FaultConfig
from sim_backends.abb_robot.model import MotionParams


def register_emulator(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "robot",
        help="emulated ABB robot controller (EGM over UDP), with fault injection",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = RobotEmulatorConfig()
    m = MotionParams()
    jl = JointLimits()
    g = p.add_argument_group("UDP")
    g.add_argument("--sensor-host", default=d.sensor_host, help="the sensor (driver) address")
    g.add_argument("--sensor-port", type=int, default=d.sensor_port, help="(default %(default)s)")
    g.add_argument("--bind", default=d.bind_host, help="the controller's own address")
    g.add_argument("--bind-port", type=int, default=0, help="source port (default 0: any)")
    g = p.add_argument_group("controller")
    g.add_argument("--mode", choices=("joint", "pose"), default=d.mode)
    g.add_argument("--robotware", choices=[x.value for x in Profile], default=d.profile.value)
    g.add_argument("--cycle-ms", type=float, default=d.cycle_s * 1e3, help="4.032 on hardware")
    g.add_argument("--sample-rate", type=int, default=1, help="\\SampleRate in cycles")
    g.add_argument("--no-track", action="store_true", help="no externalJoints (track)")
    g.add_argument(
        "--track-only",
        action="store_true",
        help="play the track's own motion task: a session with externalJoints[0] only "
        "(run a second emulator, --no-track, for ROB_1's session)",
    )
    g.add_argument("--track-m", type=float, default=d.initial_track_m, help="initial track")
    g.add_argument("--track-min-m", type=float, default=jl.track_min_m)
    g.add_argument("--track-max-m", type=float, default=jl.track_max_m)
    g.add_argument("--no-auto-start", action="store_true", help="wait: no RAPID run at start")
    g.add_argument("--rerun-after-s", type=float, default=None, help="re-run EGMRun… after an end")
    g = p.add_argument_group("EGM motion (RAPID arguments)")
    g.add_argument("--pos-corr-gain", type=float, default=m.pos_corr_gain)
    g.add_argument("--position-gain", type=float, default=m.position_gain)
    g.add_argument("--lp-hz", type=float, default=m.lp_filter_hz)
    g.add_argument(
        "--max-speed-deviation-deg-s",
        type=float,
        default=math.degrees(m.max_speed_deviation_rad_s),
        help="\\MaxSpeedDeviation (default %(default)s °/s, ABB's)",
    )
    g.add_argument(
        "--max-speed-deviation-mm-s", type=float, default=1e3 * m.max_speed_deviation_mps
    )
    g.add_argument("--ramp-in-s", type=float, default=m.ramp_in_s)
    g.add_argument("--dead-time-ms", type=float, default=m.dead_time_s * 1e3)
    g.add_argument("--cond-time-s", type=float, default=m.cond_time_s, help="\\CondTime")
    g.add_argument("--comm-timeout-s", type=float, default=m.comm_timeout_s, help="\\CommTimeout")
    p.add_argument("--fault", action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--status-s", type=float, default=1.0, help="print status every N s (0: off)")
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after N s (0: never)")
    p.add_argument("--log-level", default="INFO")


def config_from_args(args: argparse.Namespace) -> tuple[RobotEmulatorConfig, FaultConfig]:
    motion = MotionParams(
        pos_corr_gain=args.pos_corr_gain,
        position_gain=args.position_gain,
        lp_filter_hz=args.lp_hz,
        max_speed_deviation_rad_s=math.radians(args.max_speed_deviation_deg_s),
        max_speed_deviation_mps=args.max_speed_deviation_mm_s * 1e-3,
        ramp_in_s=args.ramp_in_s,
        dead_time_s=args.dead_time_ms * 1e-3,
        cond_time_s=args.cond_time_s,
        comm_timeout_s=args.comm_timeout_s,
    )
    cfg = RobotEmulatorConfig(
        sensor_host=args.sensor_host,
        sensor_port=args.sensor_port,
        bind_host=args.bind,
        bind_port=args.bind_port,
        cycle_s=args.cycle_ms * 1e-3,
        sample_rate=args.sample_rate,
        mode=args.mode,
        profile=Profile(args.robotware),
        has_track=not args.no_track,
        track_only=args.track_only,
        name="track" if args.track_only else "robot",
        motion=motion,
        limits=JointLimits(track_min_m=args.track_min_m, track_max_m=args.track_max_m),
        initial_track_m=args.track_m,
        auto_start=not args.no_auto_start,
        rerun_after_s=args.rerun_after_s,
    )
    return cfg, FaultConfig.parse(args.fault)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.INFO),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    try:
        cfg, faults = config_from_args(args)
        robot = EmulatedRobot(cfg, faults)
        robot.configure()
    except ConfigError as exc:
        print(f"hilgw emulate robot: {exc}", file=sys.stderr)
        return 2
    stop = StopSignal().install()
    try:
        robot.activate()
        host, port = robot.address
        print(
            f"hilgw emulate robot: udp {host}:{port} → sensor {cfg.sensor_host}:{cfg.sensor_port}, "
            f"every {cfg.period_s * 1e3:.3f} ms",
            flush=True,
        )
        elapsed = 0.0
        period = args.status_s if args.status_s > 0 else 0.5
        while not wait(stop.event, period):
            elapsed += period
            if robot.error is not None:
                print(f"hilgw emulate robot: failed: {robot.error}", file=sys.stderr)
                return 1
            if args.status_s > 0:
                st = robot.status()
                js = robot.joints()
                q = " ".join(f"{math.degrees(v):7.2f}" for v in js.q_rad)
                print(f"session {st.session} {st.state.name:12s} MCI {st.mci.name:7s} "
                      f"sent {st.sent} replies {st.replies} missed {st.missed_replies} | "
                      f"q° {q} track {js.track_m:.3f} m", flush=True)  # fmt: skip
            if args.duration_s > 0 and elapsed >= args.duration_s:
                break
        for event in robot.status().events:
            print(f"event {event}")
        return 0
    finally:
        robot.close()
        stop.restore()
