"""Cell files on OS-chosen free ports: the emulated cell for tests, benchmarks and a second cell
on one host."""

from __future__ import annotations

import socket
import tomllib
from pathlib import Path

from gateway.config import CELLS_DIR


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(v)


def emulated_cell_file(folder: Path, cell: str = "e2e", **overrides: dict[str, object]) -> Path:
    """The default emulated cell, every port free, written to ``folder/cell.toml``."""
    raw = tomllib.loads((CELLS_DIR / "emulated.toml").read_text())
    raw["cell"] = {"name": cell}
    raw["zenoh"] = {"mode": "peer", "listen": [f"tcp/127.0.0.1:{free_port()}"]}
    raw.setdefault("api", {})["port"] = free_port()
    raw["robot"]["egm_port"] = free_port(socket.SOCK_DGRAM)
    raw["stewart"]["controller_port"] = free_port(socket.SOCK_DGRAM)
    raw.setdefault("mavlink", {})["connection"] = f"udpin:127.0.0.1:{free_port(socket.SOCK_DGRAM)}"
    raw.setdefault("recorder", {})["dir"] = str(folder / "runs")
    for section, values in overrides.items():
        raw.setdefault(section, {}).update(values)
    lines = []
    for section, values in raw.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
        lines.append("")
    path = folder / "cell.toml"
    path.write_text("\n".join(lines))
    return path
