"""Figures of the network-fault tests, for docs/reliability.md.

With ``HILGW_FIGURES=path.jsonl`` set, each test appends one JSON line per
link and fault level; without it nothing is written.
"""

from __future__ import annotations

import json
import os
from typing import Any


def record(**row: Any) -> None:
    path = os.environ.get("HILGW_FIGURES")
    if not path:
        return
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(row, sort_keys=True) + "\n")
