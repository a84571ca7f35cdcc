"""``hilgw export-rapid``: the paper's robot run (§5) as a RAPID module for RobotStudio.

Plans the straight run from (10337, 2604.6, 571.05) mm to (592, 2648.4, 3.7) mm
in robot-cell coordinates (frame R = RAPID ``wobj0``), streams it through the
real-time IK at 250 Hz on the configured cell (IRB 7600 variant, track, tool),
refuses to write anything unless every sample is REACHABLE, and writes N
points (default 30, as in the paper) as a RAPID module: ``jointtarget`` and
``robtarget`` constants with the track as external axis A in mm, ``tooldata``
for the sensor head, ``PROC main()`` with timed ``MoveAbsJ`` (see
``docs/kinematics.md``, "RAPID export").

With ``--config CELL`` the robot is the cell file's (variant, track travel and speed,
tool), so that the module, the driver's limits and the loop describe one cell; without
it, the paper's own cell (an IRB 7600-150/3.5 on a 12 m track).

``--egm DIR`` writes instead the controller's side of the EGM sessions from the cell file
(``drivers/abb_egm/rapid.py``): ``HilEgmRob.mod`` for the robot's task and
``HilEgmTrack.mod`` for the track's own task, with the cell's start pose, ports and speed
bounds (docs/egm/README.md, section 3).

Example::

    hilgw export-rapid -o HilPaperRun.mod
    hilgw export-rapid --points 50 --variant 150/3.5 --track-length-m 12 -o run.mod
    hilgw export-rapid --config gateway/cells/irc5-real.toml --egm docs/egm
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "export-rapid",
        help="write the paper's robot run as a RAPID module (offline mode, RobotStudio)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("-o", "--output", default="-", help="output .mod file ('-' = stdout)")
    p.add_argument(
        "--config",
        default=None,
        help="a cell file: its variant, track and tool (default: the paper's cell)",
    )
    p.add_argument(
        "--egm",
        metavar="DIR",
        default=None,
        help="write the EGM modules of the cell file's two tasks into DIR (needs --config)",
    )
    p.add_argument("--points", type=int, default=30, help="number of points (paper: 30)")
    p.add_argument("--module-name", default="HilPaperRun", help="RAPID module name")
    p.add_argument("--variant", default="150/3.5", help="IRB 7600 variant (e.g. 500/2.55)")
    p.add_argument("--track-length-m", type=float, default=12.0, help="track travel (m)")
    p.add_argument("--track-speed-mps", type=float, default=1.0, help="track speed limit")
    p.add_argument(
        "--tool-z-m", type=float, default=0.20, help="sensor head offset along the flange z (m)"
    )
    p.add_argument("--tool-mass-kg", type=float, default=5.0, help="placeholder tool load")
    p.add_argument(
        "--start-mm",
        type=float,
        nargs=3,
        default=(10337.0, 2604.6, 571.05),
        metavar=("X", "Y", "Z"),
    )
    p.add_argument(
        "--end-mm", type=float, nargs=3, default=(592.0, 2648.4, 3.7), metavar=("X", "Y", "Z")
    )
    p.add_argument(
        "--duration-s", type=float, default=None, help="run time (default: from the track speed)"
    )
    p.add_argument(
        "--heading-deg",
        type=float,
        default=None,
        help="head heading about z (default: along the path)",
    )
    p.set_defaults(func=run)


def _write_egm(args: argparse.Namespace) -> int:
    from drivers.abb_egm.rapid import from_cell, robot_module, track_module
    from gateway.config import load_cell
    from hilmsg.errors import ConfigError

    if args.config is None:
        print(
            "export-rapid: --egm needs --config CELL (the modules are the cell's)", file=sys.stderr
        )
        return 2
    try:
        cell = from_cell(load_cell(args.config), source=Path(args.config).name)
    except ConfigError as exc:
        print(f"export-rapid: {exc}", file=sys.stderr)
        return 2
    out = Path(args.egm)
    out.mkdir(parents=True, exist_ok=True)
    for name, text in (("HilEgmRob", robot_module(cell)), ("HilEgmTrack", track_module(cell))):
        (out / f"{name}.mod").write_text(text, encoding="utf-8")
        print(f"wrote {out / name}.mod", file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    if args.egm is not None:
        return _write_egm(args)
    from controller.robot import RealTimeIk, RobotConfig, TrackParams, build_model, variant
    from controller.robot.paper_run import pick_points, plan_line
    from controller.robot.rapid import RapidPoint, rapid_module
    from controller.robot.se3 import pose_xyz_rpy
    from hilmsg.errors import ConfigError
    from hilmsg.robot import Verdict

    try:
        cell_name = "the paper's cell"
        if args.config is not None:
            from gateway.config import load_cell

            cell = load_cell(args.config)
            r = cell.robot
            if not r.track:
                raise ConfigError("export-rapid: the paper's run needs a track (robot.track)")
            cfg = RobotConfig(
                variant=variant(r.variant),
                track=TrackParams(
                    travel_min_m=r.track_travel_m[0],
                    travel_max_m=r.track_travel_m[1],
                    speed_max_mps=r.track_speed_mps,
                    accel_max_mps2=r.track_accel_mps2,
                ),
                X_FH=r.tool.matrix(),
            )
            cell_name = f"cell {cell.cell.name!r} ({Path(args.config).name})"
            args.track_length_m = r.track_travel_m[1] - r.track_travel_m[0]
            args.track_speed_mps = r.track_speed_mps
            args.tool_z_m = float(np.linalg.norm(r.tool.matrix()[:3, 3]))
        else:
            cfg = RobotConfig(
                variant=variant(args.variant),
                track=TrackParams(
                    travel_min_m=0.0,
                    travel_max_m=args.track_length_m,
                    speed_max_mps=args.track_speed_mps,
                ),
                X_FH=pose_xyz_rpy(0.0, 0.0, args.tool_z_m, math.pi, 0.0, 0.0),
            )
        ik = RealTimeIk(build_model(cfg))
        start = [v / 1000.0 for v in args.start_mm]
        end = [v / 1000.0 for v in args.end_mm]
        heading = None if args.heading_deg is None else math.radians(args.heading_deg)
        planned = plan_line(ik, start, end, heading_rad=heading, duration_s=args.duration_s)
        if not planned.feasible:
            bad = int(next(i for i, v in enumerate(planned.verdicts) if v != Verdict.REACHABLE))
            print(
                f"export-rapid: the run is not feasible on this cell: sample {bad} "
                f"(t = {planned.t_s[bad]:.3f} s) is {Verdict(planned.verdicts[bad]).name}; "
                "nothing written",
                file=sys.stderr,
            )
            return 1
        idx = pick_points(planned, args.points)
        points = []
        for j, i in enumerate(idx):
            seg = 0.0 if j == 0 else float(planned.t_s[i] - planned.t_s[idx[j - 1]])
            q_arm, track = planned.q[i, 1:], float(planned.q[i, 0])
            points.append(RapidPoint(q_arm, track, planned.X_RH[i], planned.branch, seg))
        header = [
            "hil-gateway: the paper's robot run (paper section 5), offline mode.",
            f"From ({', '.join(f'{v:g}' for v in args.start_mm)}) mm to "
            f"({', '.join(f'{v:g}' for v in args.end_mm)}) mm in robot-cell coordinates (wobj0).",
            f"IRB 7600-{cfg.variant.name} on a {args.track_length_m:g} m track "
            f"(external axis A, mm): {cell_name};",
            f"sensor head {args.tool_z_m * 1000:g} mm from the flange.",
            f"{len(points)} points of a {planned.duration_s:.2f} s rest-to-rest straight run,",
            "solved at 250 Hz by the project's IK: every sample REACHABLE, within the joint",
            "limits (with margin) and the datasheet speeds.",
            f"Arm configuration cfx = {planned.branch} throughout (no branch switch).",
            "Generated by: hilgw export-rapid (docs/kinematics.md).",
        ]
        text = rapid_module(
            args.module_name,
            points,
            cfg.X_FH,
            header=header,
            tool_mass_kg=args.tool_mass_kg,
            track_speed_mm_s=args.track_speed_mps * 1000.0,
        )
    except ConfigError as exc:
        print(f"export-rapid: {exc}", file=sys.stderr)
        return 2
    if args.output == "-":
        sys.stdout.write(text)
    else:
        Path(args.output).write_text(text, encoding="utf-8")
        print(
            f"wrote {args.output}: module {args.module_name}, {len(points)} points, "
            f"{planned.duration_s:.2f} s",
            file=sys.stderr,
        )
    return 0
