"""An in-memory cell for the gateway's tests: a fake loop and drivers on an InMemoryBus."""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from typing import Any

from gateway.catalog import SpecCatalog
from gateway.service import GatewayService, ProcessInfo
from hilmsg.bus import InMemoryBus
from hilmsg.command import CommandKind, MissionCommand
from hilmsg.health import DeviceHealth, HealthState
from hilmsg.keys import Keys
from hilmsg.loop import LoopState, LoopStatus
from hilmsg.mission import MissionEvent, Phase

DEVICES = ("robot", "stewart", "mavlink")
PROCESSES = ("loop", "egm", "stewart", "mavlink")


class FakeClock:
    def __init__(self, t_ns: int = 1_000_000_000_000) -> None:
        self.t_ns = t_ns

    def __call__(self) -> int:
        return self.t_ns

    def advance(self, seconds: float) -> None:
        self.t_ns += int(seconds * 1e9)


@dataclass
class FakeTable:
    rows: list[ProcessInfo] = field(default_factory=list)

    def processes(self) -> list[ProcessInfo]:
        return list(self.rows)


def status(**kw: Any) -> LoopStatus:
    base = LoopStatus(
        stamp_ns=0,
        seq=0,
        scenario="",
        armed=False,
        phase=Phase.IDLE,
        t_s=0.0,
        command_seq=0,
        last_refusal="",
        rate_hz=250.0,
        cycles=0,
        missed_deadlines=0,
        lateness_us_p99=50.0,
        compute_us_p99=120.0,
        robot_verdict="REACHABLE",
        stewart_verdict="REACHABLE",
        scenario_check="",
        detail="",
    )
    return replace(base, **kw)


def health(device: str, state: HealthState = HealthState.OK, detail: str = "") -> DeviceHealth:
    return DeviceHealth(
        stamp_ns=0,
        seq=0,
        device=device,
        state=state,
        detail=detail,
        rx_rate_hz=250.0,
        period_jitter_us_p99=10.0,
        loss_ratio=0.0,
        rx_bad=0,
        tx_count=0,
        rx_count=0,
    )


def loop_state(seq: int, phase: Phase = Phase.APPROACH, t: float = 0.0) -> LoopState:
    return LoopState(
        stamp_ns=seq,
        seq=seq,
        t_s=t,
        phase=phase,
        armed=True,
        p_WB_m=(0.1 * t, 1.1 * t, 2.4),
        v_WB_mps=(0.1, 1.1, 0.0),
        rpy_WB_rad=(0.0, 0.0, 1.4),
        p_WB_est_m=(0.1 * t, 1.1 * t, 2.4),
        p_ref_m=(0.1 * t, 1.1 * t, 2.4),
        p_WD_m=(2.6, 23.0, 1.655),
        p_WD_est_m=(2.6, 23.0, 1.655),
        rotor_rad_s=(400.0, 400.0, 400.0, 400.0),
        u=(10.0, 0.0, 0.0, 0.0),
        compute_us=100.0,
        lateness_us=5.0,
        overruns=0,
    )


class FakeLoop:
    """Answers MissionCommands like the loop: select (ack), arm, abort, reset."""

    def __init__(self, bus: InMemoryBus, keys: Keys, catalog: SpecCatalog) -> None:
        self.bus = bus
        self.keys = keys
        self.catalog = catalog
        self.state = status()
        self.commands: list[MissionCommand] = []
        self.auto_ack = True
        self.check = ""  # scenario_check reported for any selection
        self._pub = bus.publisher(keys.loop_status, LoopStatus)
        self._events = bus.publisher(keys.mission_events, MissionEvent)
        bus.subscribe(keys.mission_command, MissionCommand, self._on_command)
        self._ev_seq = 0

    def publish(self, **kw: Any) -> None:
        self.state = replace(self.state, seq=self.state.seq + 1, **kw)
        self._pub.put(self.state)

    def event(self, to: Phase, reason: str) -> None:
        self._ev_seq += 1
        self._events.put(
            MissionEvent(
                stamp_ns=0,
                seq=self._ev_seq,
                t_s=0.0,
                from_phase=self.state.phase,
                to_phase=to,
                reason=reason,
            )
        )

    def _on_command(self, cmd: MissionCommand, _rx: int) -> None:
        self.commands.append(cmd)
        if not self.auto_ack:
            return
        if cmd.kind == CommandKind.SELECT_SCENARIO:
            if self.state.armed:
                self.publish(command_seq=cmd.seq, last_refusal="armed")
            else:
                json.loads(cmd.argument)
                self.publish(
                    command_seq=cmd.seq,
                    scenario=cmd.scenario,
                    scenario_check=self.check,
                    last_refusal="",
                )
        elif cmd.kind == CommandKind.ARM:
            self.event(Phase.SEARCH, "armed")
            self.publish(command_seq=cmd.seq, armed=True, phase=Phase.SEARCH)
        elif cmd.kind == CommandKind.ABORT:
            self.event(Phase.ABORT, cmd.reason)
            self.publish(command_seq=cmd.seq, phase=Phase.ABORT)
        elif cmd.kind == CommandKind.RESET:
            self.event(Phase.IDLE, "reset")
            self.publish(command_seq=cmd.seq, armed=False, phase=Phase.IDLE)


class Cell:
    """A service plus a fake loop, drivers and supervisor table, all on one in-memory hub."""

    def __init__(self, tmp_path: Any = None, **service_kw: Any) -> None:
        self.hub: dict[str, Any] = {"subs": [], "alive": {}, "watchers": []}
        self.keys = Keys("lab")
        self.clock = FakeClock()
        self.wall = [1_700_000_000.0]
        self.catalog = SpecCatalog()
        self.table = FakeTable(
            [ProcessInfo(n, 1000 + i, True, None, True) for i, n in enumerate(PROCESSES)]
        )
        self.service_bus = InMemoryBus(self.hub)
        kw: dict[str, Any] = {
            "required_processes": PROCESSES,
            "required_devices": DEVICES,
            "process_table": self.table,
            "clock": self.clock,
            "wall_clock": lambda: self.wall[0],
        }
        if tmp_path is not None:
            kw["audit_path"] = tmp_path / "audit.jsonl"
        kw.update(service_kw)
        self.service = GatewayService(self.service_bus, self.keys, self.catalog, **kw)
        self.service.start()
        self.loop_bus = InMemoryBus(self.hub)
        self.loop = FakeLoop(self.loop_bus, self.keys, self.catalog)
        self.proc_buses: dict[str, InMemoryBus] = {}
        self.health_pub = {
            d: self.loop_bus.publisher(self.keys.health(d), DeviceHealth) for d in DEVICES
        }

    def bring_up(self) -> None:
        """Every process alive, every device OK, the loop IDLE and fresh."""
        for name in PROCESSES:
            self.set_alive(name, True)
        for d in DEVICES:
            self.health_pub[d].put(health(d))
        self.loop.publish()

    def set_alive(self, name: str, alive: bool) -> None:
        if alive:
            bus = InMemoryBus(self.hub)
            bus.declare_alive(self.keys.alive(name))
            self.proc_buses[name] = bus
        else:
            self.proc_buses.pop(name).close()

    def ready(self) -> None:
        self.bring_up()
        self.service.select_scenario("paper", {}, "test")
