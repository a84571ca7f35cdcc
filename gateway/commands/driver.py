"""``hilgw driver NAME``: run one device driver standalone (``drivers/<pkg>/cli.py``).

Each ``cli`` module defines ``register_driver(subparsers)``.
"""

from __future__ import annotations

import argparse

import drivers
from gateway.commands._discover import cli_modules


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser("driver", help="run a device driver standalone (egm, stewart, mavlink)")
    names = parser.add_subparsers(dest="driver_name", metavar="NAME")
    for module in cli_modules(drivers):
        hook = getattr(module, "register_driver", None)
        if hook is not None:
            hook(names)

    def usage(_args: argparse.Namespace) -> int:
        parser.print_help()
        return 2

    parser.set_defaults(func=usage)
