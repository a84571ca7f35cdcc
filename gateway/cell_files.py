"""Cell files on OS-chosen free ports: the emulated cell for tests, benchmarks and a second cell
on one host."""

from __future__ import annotations

import socket
import tomllib
from pathlib import Path
from typing import Any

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
    raw = _emulated_raw(folder, cell, overrides)
    return _write(raw, folder / "cell.toml")


def multihost_cell_files(
    folder: Path,
    router_loop_pc: str,
    router_robot_pc: str,
    cell: str = "mh",
    **overrides: dict[str, object],
) -> tuple[Path, Path]:
    """The emulated cell split over two hosts, each with its own Zenoh router (docs/operator.md).

    ``folder/loop-pc.toml`` (``hilgw run --role gateway``: REST, recorder, loop) connects to
    the loop PC's router at ``router_loop_pc``; ``folder/robot-pc.toml`` (``hilgw run --role
    devices``: drivers, emulated cell) to the robot PC's at ``router_robot_pc``; the two
    routers are joined to each other (``hilgw router --connect``). Both files are the same
    cell (geometry, ports, scenario) apart from ``[zenoh]`` and ``[recorder]``: each host's
    processes listen on its own loopback only, so that the routers are the one way across.
    """
    raw = _emulated_raw(folder, cell, overrides)
    paths = []
    for host, router in (("loop-pc", router_loop_pc), ("robot-pc", router_robot_pc)):
        raw["zenoh"] = {
            "mode": "peer",
            "listen": [f"tcp/127.0.0.1:{free_port()}"],
            "connect": [router],
        }
        raw["recorder"] = {**raw.get("recorder", {}), "dir": str(folder / host / "runs")}
        paths.append(_write(raw, folder / f"{host}.toml"))
    return paths[0], paths[1]


def _emulated_raw(
    folder: Path, cell: str, overrides: dict[str, dict[str, object]]
) -> dict[str, dict[str, object]]:
    raw = tomllib.loads((CELLS_DIR / "emulated.toml").read_text())
    raw["cell"] = {"name": cell}
    raw["zenoh"] = {"mode": "peer", "listen": [f"tcp/127.0.0.1:{free_port()}"]}
    raw.setdefault("api", {})["port"] = free_port()
    raw["robot"]["egm_port"] = free_port(socket.SOCK_DGRAM)
    raw["robot"]["track_egm_port"] = free_port(socket.SOCK_DGRAM)
    raw["stewart"]["controller_port"] = free_port(socket.SOCK_DGRAM)
    raw.setdefault("mavlink", {})["connection"] = f"udpin:127.0.0.1:{free_port(socket.SOCK_DGRAM)}"
    raw.setdefault("recorder", {})["dir"] = str(folder / "runs")
    for section, values in overrides.items():
        raw.setdefault(section, {}).update(values)
    return raw


def write_cell_file(raw: dict[str, Any], path: Path) -> Path:
    """A cell file from its parsed TOML (sections of keys; inline tables for dicts)."""
    return _write(raw, path)


def _write(raw: dict[str, dict[str, object]], path: Path) -> Path:
    lines = []
    for section, values in raw.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
        lines.append("")
    path.write_text("\n".join(lines))
    return path
