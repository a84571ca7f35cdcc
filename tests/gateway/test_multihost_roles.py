"""The multi-host pieces that need no network namespace: roles, child sessions, cell files."""

from pathlib import Path

from gateway.cell_files import multihost_cell_files
from gateway.config import CellConfig, ZenohSection, load_cell
from gateway.supervisor import ROLES, child_specs


def test_a_child_joins_the_gateway_and_with_connect_set_the_router_too() -> None:
    single = ZenohSection()
    assert single.child_bus_config().connect == ("tcp/127.0.0.1:7447",)  # unchanged default
    multi = ZenohSection(listen=("tcp/127.0.0.1:7500",), connect=("tcp/127.0.0.1:7447",))
    assert multi.child_bus_config().connect == ("tcp/127.0.0.1:7500", "tcp/127.0.0.1:7447")
    assert multi.child_bus_config().listen == ("tcp/127.0.0.1:0",)


def test_the_roles_split_the_cell_s_processes_between_the_hosts() -> None:
    names = [c.name for c in child_specs(CellConfig(), Path("cell.toml"))]
    gateway, devices = ROLES["gateway"], ROLES["devices"]
    assert ROLES["all"] is None and gateway is not None and devices is not None
    assert sorted([*gateway, *devices]) == sorted(names)
    assert not set(gateway) & set(devices)


def test_the_two_hosts_cell_files_differ_only_in_zenoh_and_recorder(tmp_path: Path) -> None:
    a, b = multihost_cell_files(
        tmp_path, "tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448", loop={"ideal_sensors": True}
    )
    ca, cb = load_cell(a), load_cell(b)
    assert ca.zenoh.connect == ("tcp/127.0.0.1:7447",) and cb.zenoh.connect == (
        "tcp/127.0.0.1:7448",
    )
    assert ca.zenoh.listen != cb.zenoh.listen
    assert ca.loop.ideal_sensors and cb.loop.ideal_sensors
    for ep in (*ca.zenoh.listen, *ca.zenoh.connect, *cb.zenoh.listen, *cb.zenoh.connect):
        assert ep.startswith("tcp/127.0.0.1:")  # the cell files stay on loopback
    same = ("cell", "api", "loop", "robot", "stewart", "mavlink", "mapping", "scenario")
    assert all(getattr(ca, s) == getattr(cb, s) for s in same)
