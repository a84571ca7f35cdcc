"""``hilgw``: the command line of hil-gateway.

Sub-commands live one per module in :mod:`gateway.commands` and are found at
start-up, so adding a command never touches this file.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

import gateway.commands
from gateway.parent import follow_parent


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hilgw",
        description="Hardware-in-the-loop gateway: a simulated UAV landing on a moving deck, "
        "flown through an ABB IRB 7600 on a track and a Stewart platform.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(gateway.commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"gateway.commands.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    # A child of `hilgw run` stops (SIGTERM: its ordered stop) when the gateway dies.
    follow_parent()
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
