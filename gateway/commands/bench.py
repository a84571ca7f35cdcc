"""``hilgw bench NAME [--json]``: the project's benchmarks (code under ``bench/``).

Each ``bench/<name>.py`` defines ``DESCRIPTION``, ``add_arguments(parser)`` and
``run(args) -> dict``; the dict is the benchmark's JSON (``--json`` prints it
alone on stdout, otherwise a readable table is printed).
"""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import sys
from typing import Any

import bench


def _benchmarks() -> dict[str, Any]:
    found = {}
    for info in pkgutil.iter_modules(bench.__path__):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"bench.{info.name}")
        if hasattr(module, "run"):
            found[info.name] = module
    return found


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser("bench", help="run a benchmark (median, p99; see BENCHMARKS.md)")
    sub_b = parser.add_subparsers(dest="bench_name", metavar="NAME")
    for name, module in sorted(_benchmarks().items()):
        p = sub_b.add_parser(name, help=getattr(module, "DESCRIPTION", ""))
        p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        module.add_arguments(p)
        p.set_defaults(func=_runner(module))

    def usage(_args: argparse.Namespace) -> int:
        parser.print_help()
        return 2

    parser.set_defaults(func=usage)


def _runner(module: Any) -> Any:
    def run(args: argparse.Namespace) -> int:
        result: dict[str, Any] = module.run(args)
        if args.json:
            json.dump(result, sys.stdout, indent=2, sort_keys=False)
            sys.stdout.write("\n")
        else:
            width = max((len(k) for k in result), default=0)
            for k, v in result.items():
                shown = f"{v:.4g}" if isinstance(v, float) else str(v)
                print(f"{k:<{width}}  {shown}")
        return 0

    return run
