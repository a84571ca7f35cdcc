"""One module per ``hilgw`` sub-command, discovered by :mod:`gateway.cli`.

Each module defines ``register(subparsers)`` that adds its parser and sets
``func`` (``Callable[[argparse.Namespace], int]``) as the parser default.
"""
