"""Find the ``cli`` module of each sub-package (``drivers/<name>/cli.py`` and the like)."""

from __future__ import annotations

import importlib
import pkgutil
from types import ModuleType


def cli_modules(package: ModuleType) -> list[ModuleType]:
    found = []
    for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda m: m.name):
        if not info.ispkg or info.name.startswith("_"):
            continue
        try:
            found.append(importlib.import_module(f"{package.__name__}.{info.name}.cli"))
        except ModuleNotFoundError as exc:
            # Only "this package has no cli module" is tolerated; a broken import is not.
            if exc.name != f"{package.__name__}.{info.name}.cli":
                raise
    return found
