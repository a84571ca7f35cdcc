"""``hilgw report RUN_DIR``: the paper's figures and figures of merit of a recorded run.

Reads ``RUN_DIR/recording.mcap`` (written by the gateway's recorder) and
writes PNG figures, ``report.md`` and ``report.json`` into RUN_DIR. The robot
and platform kinematics come from the cell file (default: the emulated cell);
they must be the run's own.

Example::

    hilgw report runs/20250101-120000-paper
    hilgw report runs/20250101-120000-paper --cell gateway/cells/irc5-real.toml --json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "report",
        help="figures and figures of merit of a recorded run (MCAP)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("run_dir", type=Path, help="a run folder with recording.mcap")
    p.add_argument("--cell", type=Path, default=None, help="cell file (default: emulated cell)")
    p.add_argument("--json", action="store_true", help="print the figures of merit as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from gateway.cell import build_geometry
    from gateway.config import load_cell
    from gateway.report import write_report
    from hilmsg.errors import ConfigError

    try:
        # The loop's own geometry: the report's FK must be the one that made the targets.
        geometry = build_geometry(load_cell(args.cell))
        result = write_report(
            args.run_dir,
            robot_config=geometry.robot_config,
            stewart_geometry=geometry.platform,
        )
    except (ConfigError, FileNotFoundError) as exc:
        print(f"hilgw report: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result.metrics, indent=2))
    else:
        print(f"report: {result.report_md}")
        for f in result.figures:
            print(f"figure: {f}")
        for n in result.notes:
            print(f"note: {n}")
    return 0
