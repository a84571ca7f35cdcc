"""``hilgw emulate NAME``: run one emulated device on its real wire protocol.

Each ``sim_backends/<pkg>/cli.py`` defines ``register_emulator(subparsers)``.
"""

from __future__ import annotations

import argparse

import sim_backends
from gateway.commands._discover import cli_modules


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser("emulate", help="run an emulated device (robot, stewart, fc)")
    names = parser.add_subparsers(dest="emulator_name", metavar="NAME")
    for module in cli_modules(sim_backends):
        hook = getattr(module, "register_emulator", None)
        if hook is not None:
            hook(names)

    def usage(_args: argparse.Namespace) -> int:
        parser.print_help()
        return 2

    parser.set_defaults(func=usage)
