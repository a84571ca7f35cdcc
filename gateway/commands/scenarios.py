"""``hilgw scenarios``: the built-in scenarios with one line each (``--json``, ``--show NAME``).

Built-ins are the TOML files in ``controller/scenarios/``; any of them, or a
user's file, is flown with ``hilgw sim --scenario NAME|FILE.toml`` and
``hilgw montecarlo --scenario NAME|FILE.toml``. ``--show`` prints a
scenario with every default filled in (a starting point for a new file).
"""

from __future__ import annotations

import argparse
import json
import sys

from controller.scenario_spec import builtin_scenarios, load_scenario
from hilmsg.errors import ConfigError


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "scenarios",
        help="list the built-in scenarios (one line each)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--json", action="store_true", help="print a JSON object name → description")
    p.add_argument("--show", metavar="NAME", help="print one scenario, defaults filled in (JSON)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        if args.show:
            spec = load_scenario(args.show)
            json.dump(spec.model_dump(mode="json"), sys.stdout, indent=2)
            sys.stdout.write("\n")
            return 0
        specs = builtin_scenarios()
    except ConfigError as exc:
        print(f"hilgw scenarios: {exc}", file=sys.stderr)
        return 2
    if args.json:
        json.dump({n: s.description for n, s in specs.items()}, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    width = max(len(n) for n in specs)
    for name, spec in specs.items():
        print(f"{name:<{width}}  {spec.description}")
    return 0
