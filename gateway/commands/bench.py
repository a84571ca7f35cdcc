"""``hilgw bench NAME [--json] [options]``: the project's benchmarks (code under ``bench/``).

Each ``bench/<name>.py`` defines ``DESCRIPTION``, ``add_arguments(parser)`` and
``run(args) -> dict``; the dict is the benchmark's JSON (``--json`` prints it
alone on stdout, otherwise a readable table is printed). A benchmark's module
is imported only when it runs, so ``hilgw`` starts fast.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import json
import pkgutil
import sys
from pathlib import Path
from typing import Any

import bench


def _names() -> dict[str, str]:
    """Benchmark name → its DESCRIPTION, read from the source without importing it."""
    found = {}
    for info in pkgutil.iter_modules(bench.__path__):
        if info.name.startswith("_"):
            continue
        path = Path(bench.__path__[0]) / f"{info.name}.py"
        desc = ""
        try:
            tree = ast.parse(path.read_text())
            for node in tree.body:
                if (
                    isinstance(node, ast.Assign)
                    and any(isinstance(t, ast.Name) and t.id == "DESCRIPTION" for t in node.targets)
                    and isinstance(node.value, ast.Constant)
                ):
                    desc = str(node.value.value)
        except (OSError, SyntaxError):
            pass
        found[info.name] = desc
    return found


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    names = _names()
    listing = "\n".join(f"  {n:<12} {d}" for n, d in sorted(names.items()))
    parser = sub.add_parser(
        "bench",
        help="run a benchmark (median, p99; see BENCHMARKS.md)",
        description=f"benchmarks:\n{listing}\n\n'hilgw bench NAME --help' for its options",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("bench_name", nargs="?", choices=sorted(names), metavar="NAME")
    parser.add_argument("bench_args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)

    def dispatch(args: argparse.Namespace) -> int:
        if args.bench_name is None:
            parser.print_help()
            return 2
        return run_bench(args.bench_name, list(args.bench_args))

    parser.set_defaults(func=dispatch)


def run_bench(name: str, argv: list[str]) -> int:
    module: Any = importlib.import_module(f"bench.{name}")
    p = argparse.ArgumentParser(prog=f"hilgw bench {name}", description=module.__doc__)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    module.add_arguments(p)
    args = p.parse_args(argv)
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
