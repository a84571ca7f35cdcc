"""The gateway's view of the cell and its operator commands, over the bus (no HTTP here).

:class:`GatewayService` subscribes to the cell's bus and keeps, thread-safely:

* liveliness of every process (``hil/<cell>/alive/<name>``),
* the latest :class:`~hilmsg.health.DeviceHealth` of each device,
* the latest :class:`~hilmsg.loop.LoopStatus` and recent
  :class:`~hilmsg.mission.MissionEvent` s,
* a decimated :class:`~hilmsg.loop.LoopState` stream for live telemetry,

and turns operator requests into :class:`~hilmsg.command.MissionCommand` s:
``select_scenario`` (only while disarmed), ``arm`` (every precondition checked,
:class:`~hilmsg.errors.NotReady` naming each unmet one), ``abort`` (always
accepted, idempotent, published at once even with no loop) and ``reset``.
Every request lands in an append-only audit log (memory and a JSON-lines file).

Threads: bus callbacks run on the transport's threads and only store under a
short lock; commands are published under a second lock so sequence numbers go
out in order. Time comes from the injected ``clock`` (monotonic ns, used for
every freshness judgement: arrival is stamped by this clock, not the bus's)
and ``wall_clock`` (Unix seconds, audit only).

Errors raised to callers::

    HilError
    ├── ConfigError          invalid overrides
    │   └── UnknownScenario  no scenario of that name
    └── NotReady             a precondition is unmet (``reasons``: one per item)
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

from pydantic import BaseModel, ConfigDict, Field

from gateway.catalog import ScenarioCatalog, ScenarioSummary
from hilmsg.bus import Bus, Publisher
from hilmsg.command import CommandKind, MissionCommand, select_argument
from hilmsg.errors import ConfigError, DecodeError, NotReady
from hilmsg.health import DeviceHealth, HealthState
from hilmsg.keys import Keys
from hilmsg.loop import LoopState, LoopStatus
from hilmsg.mission import FlightResult, MissionEvent, Phase

log = logging.getLogger(__name__)

Clock = Callable[[], int]

# Phases in which the vehicle is flying: a RESET there would disarm mid-air.
FLYING_PHASES = frozenset(
    {Phase.SEARCH, Phase.TRACK, Phase.OBSERVE, Phase.APPROACH, Phase.MISSED_APPROACH, Phase.HOLD}
)


class UnknownScenario(ConfigError):
    """No scenario of that name in the catalogue."""


# --- the supervisor's side ---------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ProcessInfo:
    """One child process of the supervisor, as it reports it."""

    name: str
    pid: int | None
    running: bool
    exit_code: int | None
    required: bool  # arming needs it running (and its liveliness token, if it has one)
    restarts: int = 0


class ProcessTable(Protocol):
    """Implemented by the supervisor (``hilgw run``); polled on every status request."""

    def processes(self) -> list[ProcessInfo]: ...


class RunRecorder(Protocol):
    """What the service asks of the recorder: both calls return at once (no I/O wait).

    A recorder may also have ``prepare()`` (subscribe ahead of ``start``): the service
    calls it before it publishes the ARM (``gateway.recorder.Recorder``)."""

    def start(self, label: str) -> Path: ...
    def stop(self) -> Path | None: ...


# --- what the service reports (pydantic: also the REST response models) -----------------------


class _Out(BaseModel):
    model_config = ConfigDict(frozen=True)


class ProcessOut(_Out):
    name: str
    alive: bool | None = Field(description="liveliness token present (None: never seen)")
    pid: int | None = None
    running: bool | None = Field(None, description="from the supervisor (None: not supervised)")
    exit_code: int | None = None
    required: bool
    restarts: int = 0


class DeviceOut(_Out):
    device: str
    state: str = Field(description="OK, DEGRADED, FAULT, OFFLINE or UNKNOWN (stale / never)")
    detail: str
    age_s: float | None = Field(description="seconds since the last health message")
    stale: bool
    required: bool
    rx_rate_hz: float = 0.0
    loss_ratio: float = 0.0
    rx_bad: int = 0


class LoopOut(_Out):
    scenario: str
    armed: bool
    phase: str
    t_s: float
    command_seq: int
    last_refusal: str
    rate_hz: float
    cycles: int
    missed_deadlines: int
    lateness_us_p99: float
    compute_us_p99: float
    robot_verdict: str
    stewart_verdict: str
    scenario_check: str
    detail: str
    age_s: float
    fresh: bool


class SelectionOut(_Out):
    name: str
    overrides: dict[str, Any]
    seed: int = 0
    seq: int
    by: str
    acknowledged: bool


class AbortOut(_Out):
    latched: bool
    by: str = ""
    reason: str = ""
    at_unix: float | None = None
    count: int = Field(0, description="abort requests since the latch was set")


class NoticeOut(_Out):
    at_unix: float
    level: Literal["info", "warning", "error"]
    text: str


class StatusOut(_Out):
    cell: str
    phase: str = Field(description="the loop's phase, UNKNOWN without a fresh LoopStatus")
    armed: bool
    ready: bool = Field(description="arm() would be accepted now")
    unmet: list[str] = Field(description="every unmet arming precondition")
    processes: list[ProcessOut]
    devices: list[DeviceOut]
    loop: LoopOut | None
    selection: SelectionOut | None
    abort: AbortOut
    notices: list[NoticeOut]
    recording: str | None = Field(None, description="run folder being recorded")
    commands_sent: int
    telemetry_index: int


class EventOut(_Out):
    seq: int
    t_s: float
    from_phase: str
    to_phase: str
    reason: str
    at_unix: float


class FlightResultOut(_Out):
    seq: int
    scenario: str
    seed: int
    success: bool
    at_unix: float
    result: dict[str, Any]  # a simulated run's terms: controller.flight_sim.RunResult


class AuditEntry(_Out):
    seq: int
    at_unix: float
    who: str
    action: str
    detail: str
    result: str


class CommandResult(_Out):
    kind: str
    seq: int | None = Field(description="MissionCommand seq published (None: none published)")
    accepted: bool
    published: bool
    detail: str
    error: str = Field("", description="why nothing was published (the bus failed)")


# --- helpers -----------------------------------------------------------------------------------


def clean_who(who: str) -> str:
    """An operator label safe for logs and the audit file (printable, ≤ 80 characters)."""
    text = "".join(c if c.isprintable() else "?" for c in who).strip()
    return text[:80] or "anonymous"


def _check_reason(name: str, check: str) -> str:
    """The unmet precondition of a scenario's check: still running, or failed and why."""
    if check == "checking":
        return f"scenario {name} is being checked (its reachability, then its warm-up)"
    return f"scenario {name} fails its check: {check}"


@dataclass
class _Selection:
    name: str
    overrides: dict[str, Any]
    seq: int
    by: str
    published_ns: int = 0
    seed: int = 0


@dataclass
class _Abort:
    by: str
    reason: str
    at_unix: float
    count: int = 1
    last_publish_ns: int = 0


class GatewayService:
    """The gateway's state over the bus and the operator's commands. See the module doc.

    ``required_processes``: liveliness names that must be alive to arm (the
    loop and each driver; the supervisor passes its list). ``required_devices``:
    devices whose health must be known and fresh; any device that reports
    FAULT or OFFLINE blocks arming whether required or not.
    """

    def __init__(
        self,
        bus: Bus,
        keys: Keys,
        catalog: ScenarioCatalog,
        *,
        required_processes: Sequence[str] = ("loop",),
        required_devices: Sequence[str] = (),
        process_table: ProcessTable | None = None,
        recorder: RunRecorder | None = None,
        audit_path: Path | None = None,
        clock: Clock = time.monotonic_ns,
        wall_clock: Callable[[], float] = time.time,
        status_max_age_s: float = 2.0,
        health_max_age_s: float = 3.0,
        telemetry_rate_hz: float = 25.0,
        history: int = 500,
        telemetry_history: int = 3000,
        abort_republish_s: float = 0.2,
        alive_name: str | None = "gateway",
        record_after_abort_s: float = 15.0,
    ) -> None:
        self._bus = bus
        self.keys = keys
        self.catalog = catalog
        self.required_processes = tuple(required_processes)
        self.required_devices = tuple(required_devices)
        self._table = process_table
        self._recorder = recorder
        self._clock = clock
        self._wall = wall_clock
        self._status_max_age_ns = int(status_max_age_s * 1e9)
        self._health_max_age_ns = int(health_max_age_s * 1e9)
        self._tele_period_ns = int(1e9 / telemetry_rate_hz) if telemetry_rate_hz > 0 else 0
        self._abort_republish_ns = int(abort_republish_s * 1e9)
        self._alive_name = alive_name
        self._record_after_abort_s = record_after_abort_s

        self._lock = threading.Lock()  # state
        self._cmd_lock = threading.Lock()  # seq + publish order
        self._alive: dict[str, bool] = {}
        self._health: dict[str, tuple[DeviceHealth, int]] = {}
        self._status: tuple[LoopStatus, int] | None = None
        self._events: deque[tuple[MissionEvent, float]] = deque(maxlen=history)
        self._results: deque[tuple[FlightResult, float]] = deque(maxlen=100)
        self._telemetry: deque[tuple[int, dict[str, Any]]] = deque(maxlen=telemetry_history)
        self._tele_index = 0
        self._last_tele_ns = -(1 << 62)
        self._notices: deque[NoticeOut] = deque(maxlen=100)
        self._audit: deque[AuditEntry] = deque(maxlen=5000)
        self._audit_seq = 0
        self._selection: _Selection | None = None
        self._abort: _Abort | None = None
        self._was_armed = False
        self._recording: Path | None = None
        self._recording_gen = 0  # +1 per recording started: a late timer stops only its own
        self._recording_timer: threading.Timer | None = None
        # Start above any earlier gateway's numbers: the loop echoes the last seq it applied.
        self._seq = int(wall_clock() * 1000)
        self.commands_sent = 0
        self.publish_errors = 0
        self.decode_errors = 0  # loop states that did not decode
        self._audit_file: Any = None
        if audit_path is not None:
            audit_path.parent.mkdir(parents=True, exist_ok=True)
            self._audit_file = open(audit_path, "a", encoding="utf-8")  # noqa: SIM115
        self._pub: Publisher[MissionCommand] | None = None
        self._started = False

    # --- lifecycle -------------------------------------------------------------------------

    def start(self) -> None:
        """Declare the command publisher and every subscription. Idempotent."""
        if self._started:
            return
        self._started = True
        k = self.keys
        self._pub = self._bus.publisher(k.mission_command, MissionCommand)
        self._bus.watch_alive(k.alive_all, self._on_alive)
        self._bus.subscribe(k.health_all, DeviceHealth, self._on_health)
        self._bus.subscribe(k.loop_status, LoopStatus, self._on_status)
        self._bus.subscribe(k.mission_events, MissionEvent, self._on_event)
        self._bus.subscribe(k.mission_result, FlightResult, self._on_result)
        # Raw: a LoopState is decoded only when the telemetry takes one (every 10th at 250 Hz).
        self._bus.subscribe_raw(k.loop_state, self._on_state_raw)
        if self._alive_name:
            self._bus.declare_alive(k.alive(self._alive_name))

    def close(self) -> None:
        """Close the audit file (the bus belongs to the caller). Idempotent."""
        with self._lock:
            f, self._audit_file = self._audit_file, None
        if f is not None:
            with contextlib.suppress(OSError):
                f.close()

    # --- bus callbacks (transport threads: store only) -------------------------------------

    def _notice(self, level: Literal["info", "warning", "error"], text: str) -> None:
        self._notices.append(NoticeOut(at_unix=self._wall(), level=level, text=text))

    def _on_alive(self, key: str, alive: bool) -> None:
        name = key.rsplit("/", 1)[-1]
        lost_while_armed = False
        with self._lock:
            before = self._alive.get(name)
            self._alive[name] = alive
            if before is True and not alive:
                required = name in self.required_processes
                level: Literal["warning", "error"] = "error" if required else "warning"
                self._notice(level, f"process {name} lost its liveliness token")
                lost_while_armed = required and self._was_armed
            elif alive and before is False:
                self._notice("info", f"process {name} is alive again")
        if lost_while_armed:
            # A required process gone mid-run (killed, hung past its lease, on another host
            # where no supervisor sees it exit): abort at once; the rest hold and park.
            self.abort("gateway (liveliness)", f"process {name} lost its liveliness token")

    def _on_health(self, msg: DeviceHealth, _rx_ns: int) -> None:
        now = self._clock()
        with self._lock:
            before = self._health.get(msg.device)
            self._health[msg.device] = (msg, now)
            if before is None or before[0].state != msg.state:
                if msg.state in (HealthState.FAULT, HealthState.OFFLINE):
                    self._notice("error", f"{msg.device}: {msg.state.name}: {msg.detail}")
                elif before is not None:
                    self._notice("info", f"{msg.device}: {msg.state.name}")

    def _on_status(self, msg: LoopStatus, _rx_ns: int) -> None:
        now = self._clock()
        stop = False
        with self._lock:
            before = self._status[0] if self._status is not None else None
            self._status = (msg, now)
            if msg.last_refusal and (before is None or before.last_refusal != msg.last_refusal):
                self._notice("warning", f"loop refused a command: {msg.last_refusal}")
            if self._was_armed and not msg.armed:
                stop = True  # the run has ended: close its recording
            self._was_armed = msg.armed
        if stop and msg.phase == Phase.ABORT:
            # Keep recording the devices coming to rest (robot ramp, platform park).
            self._stop_recording_after(self._record_after_abort_s)
        elif stop:
            self._stop_recording()
        self._republish_selection(now)

    # A command is a sample on a pub/sub bus: one published before the loop subscribed is
    # lost. The selection is re-published (same seq: the loop skips a duplicate it has
    # applied) until the loop acknowledges it.
    selection_republish_s = 1.0

    def _republish_selection(self, now: int) -> None:
        with self._lock:
            sel = self._selection
            if sel is None or self._acknowledged(sel):
                return
            if now - sel.published_ns < self.selection_republish_s * 1e9:
                return
            sel.published_ns = now
            pub = self._pub
        if pub is None:
            return
        try:
            pub.put(
                MissionCommand(
                    stamp_ns=now,
                    seq=sel.seq,
                    kind=CommandKind.SELECT_SCENARIO,
                    scenario=sel.name,
                    argument=select_argument(sel.overrides, sel.seed),
                    issued_by=sel.by,
                    reason="re-published: not yet acknowledged",
                )
            )
        except Exception as exc:
            self.publish_errors += 1
            log.error("re-publishing the selection failed: %r", exc)

    def _on_event(self, msg: MissionEvent, _rx_ns: int) -> None:
        with self._lock:
            self._events.append((msg, self._wall()))

    def _on_result(self, msg: FlightResult, _rx_ns: int) -> None:
        with self._lock:
            self._results.append((msg, self._wall()))

    def results(self, since_seq: int = -1, limit: int = 20) -> list[FlightResultOut]:
        """The flights on the sensors that ended, newest last (the last 100 kept)."""
        with self._lock:
            items = [(r, at) for r, at in self._results if r.seq > since_seq]
        out = []
        for r, at in items[-limit:]:
            try:
                result = json.loads(r.result_json)
            except ValueError:
                result = {"error": "undecodable result"}
            out.append(
                FlightResultOut(
                    seq=r.seq,
                    scenario=r.scenario,
                    seed=r.seed,
                    success=r.success,
                    at_unix=at,
                    result=result if isinstance(result, dict) else {"value": result},
                )
            )
        return out

    def _on_state_raw(self, _key: str, payload: bytes, rx_ns: int) -> None:
        # The decimation decides before the decoding: the others are not even decoded.
        if self._clock() - self._last_tele_ns < self._tele_period_ns:
            return
        try:
            msg = LoopState.decode(payload)
        except DecodeError:
            self.decode_errors += 1
            return
        self._on_state(msg, rx_ns)

    def _on_state(self, msg: LoopState, _rx_ns: int) -> None:
        now = self._clock()
        if now - self._last_tele_ns < self._tele_period_ns:
            return
        sample = {
            "stamp_ns": msg.stamp_ns,
            "seq": msg.seq,
            "t_s": msg.t_s,
            "phase": msg.phase.name,
            "armed": msg.armed,
            "p_WB_m": msg.p_WB_m,
            "v_WB_mps": msg.v_WB_mps,
            "rpy_WB_rad": msg.rpy_WB_rad,
            "p_ref_m": msg.p_ref_m,
            "p_WD_m": msg.p_WD_m,
            "lateness_us": msg.lateness_us,
            "compute_us": msg.compute_us,
            "overruns": msg.overruns,
        }
        with self._lock:
            self._last_tele_ns = now
            self._tele_index += 1
            sample["index"] = self._tele_index
            self._telemetry.append((self._tele_index, sample))

    # --- queries ---------------------------------------------------------------------------

    def telemetry_since(self, index: int) -> list[dict[str, Any]]:
        """Decimated loop-state samples newer than ``index`` (each carries its ``index``)."""
        with self._lock:
            return [s for i, s in self._telemetry if i > index]

    def events(self, since_seq: int = -1, limit: int = 200) -> list[EventOut]:
        with self._lock:
            items = [(e, at) for e, at in self._events if e.seq > since_seq]
        return [
            EventOut(
                seq=e.seq,
                t_s=e.t_s,
                from_phase=e.from_phase.name,
                to_phase=e.to_phase.name,
                reason=e.reason,
                at_unix=at,
            )
            for e, at in items[-limit:]
        ]

    def audit(self, limit: int = 200) -> list[AuditEntry]:
        with self._lock:
            return list(self._audit)[-limit:]

    def scenarios(self) -> list[ScenarioSummary]:
        return self.catalog.list()

    def scenario(self, name: str) -> dict[str, Any]:
        details = self.catalog.get(name)
        if details is None:
            raise UnknownScenario(f"unknown scenario {name!r}")
        return details

    def _poll_table(self) -> dict[str, ProcessInfo]:
        if self._table is None:
            return {}
        try:
            return {p.name: p for p in self._table.processes()}
        except Exception as exc:  # the supervisor's problem must not break status
            log.warning("process table failed: %r", exc)
            return {}

    def _processes(self, table: dict[str, ProcessInfo]) -> list[ProcessOut]:
        names = list(dict.fromkeys([*self.required_processes, *self._alive, *table]))
        out = []
        for name in names:
            p = table.get(name)
            out.append(
                ProcessOut(
                    name=name,
                    alive=self._alive.get(name),
                    pid=p.pid if p else None,
                    running=p.running if p else None,
                    exit_code=p.exit_code if p else None,
                    required=name in self.required_processes or bool(p and p.required),
                    restarts=p.restarts if p else 0,
                )
            )
        return out

    def _devices(self, now: int) -> list[DeviceOut]:
        names = list(dict.fromkeys([*self.required_devices, *sorted(self._health)]))
        out = []
        for name in names:
            entry = self._health.get(name)
            if entry is None:
                out.append(
                    DeviceOut(
                        device=name,
                        state="UNKNOWN",
                        detail="no health reported yet",
                        age_s=None,
                        stale=True,
                        required=name in self.required_devices,
                    )
                )
                continue
            msg, at = entry
            age = now - at
            stale = age > self._health_max_age_ns
            out.append(
                DeviceOut(
                    device=name,
                    state="UNKNOWN" if stale else msg.state.name,
                    detail=msg.detail,
                    age_s=age * 1e-9,
                    stale=stale,
                    required=name in self.required_devices,
                    rx_rate_hz=msg.rx_rate_hz,
                    loss_ratio=msg.loss_ratio,
                    rx_bad=msg.rx_bad,
                )
            )
        return out

    def _loop(self, now: int) -> LoopOut | None:
        if self._status is None:
            return None
        s, at = self._status
        age = now - at
        return LoopOut(
            scenario=s.scenario,
            armed=s.armed,
            phase=s.phase.name,
            t_s=s.t_s,
            command_seq=s.command_seq,
            last_refusal=s.last_refusal,
            rate_hz=s.rate_hz,
            cycles=s.cycles,
            missed_deadlines=s.missed_deadlines,
            lateness_us_p99=s.lateness_us_p99,
            compute_us_p99=s.compute_us_p99,
            robot_verdict=s.robot_verdict,
            stewart_verdict=s.stewart_verdict,
            scenario_check=s.scenario_check,
            detail=s.detail,
            age_s=age * 1e-9,
            fresh=age <= self._status_max_age_ns,
        )

    def _acknowledged(self, sel: _Selection) -> bool:
        st = self._status[0] if self._status is not None else None
        return st is not None and st.command_seq >= sel.seq and st.scenario == sel.name

    def _unmet(self, processes: list[ProcessOut], devices: list[DeviceOut], now: int) -> list[str]:
        """Every unmet arming precondition, one sentence each (caller holds the lock)."""
        reasons: list[str] = []
        for p in processes:
            if not p.required:
                continue
            if p.running is False:
                code = f" (exit code {p.exit_code})" if p.exit_code is not None else ""
                reasons.append(f"process {p.name} is not running{code}")
            elif p.name in self.required_processes and p.alive is not True:
                why = "never seen" if p.alive is None else "lost"
                reasons.append(f"process {p.name} is not alive (liveliness token {why})")
        for d in devices:
            if d.state in ("FAULT", "OFFLINE"):
                reasons.append(f"device {d.device} is {d.state}: {d.detail or 'no detail'}")
            elif d.required and d.age_s is None:
                reasons.append(f"device {d.device} has reported no health")
            elif d.required and d.stale:
                reasons.append(f"device {d.device} health is stale ({d.age_s:.1f} s old)")
        st: LoopStatus | None = None
        if self._status is None:
            reasons.append("no status from the loop yet")
        else:
            st, at = self._status
            age = now - at
            if age > self._status_max_age_ns:
                reasons.append(
                    f"loop status is stale ({age * 1e-9:.1f} s old, "
                    f"limit {self._status_max_age_ns * 1e-9:.1f} s)"
                )
                st = None
        if st is not None:
            if st.armed:
                reasons.append(f"the loop is already armed (phase {st.phase.name})")
            elif st.phase != Phase.IDLE:
                reasons.append(f"the loop is in phase {st.phase.name}, not IDLE (reset first)")
        sel = self._selection
        if sel is None:
            if st is None or not st.scenario:
                reasons.append("no scenario selected")
            elif st.scenario_check:
                reasons.append(_check_reason(st.scenario, st.scenario_check))
        elif st is not None:
            if st.command_seq < sel.seq:
                reasons.append(
                    f"scenario {sel.name} is not yet acknowledged by the loop "
                    f"(command {sel.seq} pending, loop at {st.command_seq})"
                )
            elif st.scenario != sel.name:
                why = f": {st.last_refusal}" if st.last_refusal else ""
                shown = st.scenario or "none"
                reasons.append(f"the loop refused scenario {sel.name} (it has {shown}){why}")
            elif st.scenario_check:
                reasons.append(_check_reason(sel.name, st.scenario_check))
        if self._abort is not None:
            a = self._abort
            reasons.append(f"an abort is latched (by {a.by}: {a.reason or 'no reason'}); reset")
        return reasons

    def status(self) -> StatusOut:
        now = self._clock()
        table = self._poll_table()  # outside the state lock: the supervisor may be slow
        with self._lock:
            processes = self._processes(table)
            devices = self._devices(now)
            loop = self._loop(now)
            unmet = self._unmet(processes, devices, now)
            sel = self._selection
            selection = (
                SelectionOut(
                    name=sel.name,
                    overrides=dict(sel.overrides),
                    seed=sel.seed,
                    seq=sel.seq,
                    by=sel.by,
                    acknowledged=self._acknowledged(sel),
                )
                if sel is not None
                else None
            )
            a = self._abort
            abort = (
                AbortOut(latched=True, by=a.by, reason=a.reason, at_unix=a.at_unix, count=a.count)
                if a is not None
                else AbortOut(latched=False)
            )
            return StatusOut(
                cell=self.keys.cell,
                phase=loop.phase if loop is not None and loop.fresh else "UNKNOWN",
                armed=bool(loop and loop.fresh and loop.armed),
                ready=not unmet,
                unmet=unmet,
                processes=processes,
                devices=devices,
                loop=loop,
                selection=selection,
                abort=abort,
                notices=list(self._notices)[-30:],
                recording=str(self._recording) if self._recording else None,
                commands_sent=self.commands_sent,
                telemetry_index=self._tele_index,
            )

    def unmet(self) -> list[str]:
        """Every unmet arming precondition (empty: ready to arm)."""
        return self.status().unmet

    # --- audit -----------------------------------------------------------------------------

    def _record(self, who: str, action: str, detail: str, result: str) -> AuditEntry:
        with self._lock:
            self._audit_seq += 1
            entry = AuditEntry(
                seq=self._audit_seq,
                at_unix=self._wall(),
                who=who,
                action=action,
                detail=detail,
                result=result,
            )
            self._audit.append(entry)
            f = self._audit_file
            if f is not None:
                try:
                    f.write(entry.model_dump_json() + "\n")
                    f.flush()
                    os.fsync(f.fileno())
                except OSError as exc:
                    log.error("audit file write failed: %s", exc)
        log.info("audit: %s %s %s -> %s", who, action, detail, result)
        return entry

    def note_denied(self, who: str, action: str, why: str) -> None:
        """Audit a request refused before it reached the service (authentication)."""
        self._record(clean_who(who), action, "", f"denied: {why}")

    # --- commands --------------------------------------------------------------------------

    def _publish(
        self,
        kind: CommandKind,
        who: str,
        *,
        scenario: str = "",
        argument: str = "",
        reason: str = "",
    ) -> tuple[int | None, str]:
        """Publish one command: ``(seq, "")`` or ``(None, error)``. Never raises."""
        with self._cmd_lock:
            self._seq += 1
            seq = self._seq
            pub = self._pub
            if pub is None:
                return None, "the service is not started (no publisher)"
            msg = MissionCommand(
                stamp_ns=self._clock(),
                seq=seq,
                kind=kind,
                scenario=scenario,
                argument=argument,
                issued_by=who,
                reason=reason,
            )
            try:
                pub.put(msg)
            except Exception as exc:
                self.publish_errors += 1
                log.error("publishing %s failed: %r", kind.name, exc)
                return None, f"publish failed: {exc!r}"
            self.commands_sent += 1
            return seq, ""

    def select_scenario(
        self, name: str, overrides: Mapping[str, Any] | None, who: str, seed: int = 0
    ) -> CommandResult:
        """Select ``name`` with ``overrides``, realised with ``seed`` (only while disarmed)."""
        who = clean_who(who)
        ov = dict(overrides or {})
        detail = f"{name} {json.dumps(ov, sort_keys=True)}" if ov else name
        if seed:
            detail += f" seed {seed}"
        if self.catalog.get(name) is None:
            self._record(who, "select_scenario", detail, "refused: unknown scenario")
            raise UnknownScenario(f"unknown scenario {name!r}")
        problem = self.catalog.validate(name, ov)
        if problem:
            self._record(who, "select_scenario", detail, f"refused: {problem}")
            raise ConfigError(problem)
        now = self._clock()
        with self._lock:
            blockers: list[str] = []
            if self._status is not None and now - self._status[1] <= self._status_max_age_ns:
                st = self._status[0]
                if st.armed or st.phase in FLYING_PHASES:
                    blockers.append(
                        f"the loop is armed (phase {st.phase.name}): scenarios change only "
                        "while disarmed"
                    )
        if blockers:
            self._record(who, "select_scenario", detail, "refused: " + "; ".join(blockers))
            raise NotReady(blockers)
        seq, error = self._publish(
            CommandKind.SELECT_SCENARIO, who, scenario=name, argument=select_argument(ov, seed)
        )
        if seq is None:
            self._record(who, "select_scenario", detail, f"error: {error}")
            return CommandResult(
                kind="SELECT_SCENARIO",
                seq=None,
                accepted=False,
                published=False,
                detail=error,
                error=error,
            )
        with self._lock:
            self._selection = _Selection(
                name=name, overrides=ov, seq=seq, by=who, published_ns=self._clock(), seed=seed
            )
        self._record(who, "select_scenario", detail, f"ok (command {seq})")
        return CommandResult(
            kind="SELECT_SCENARIO",
            seq=seq,
            accepted=True,
            published=True,
            detail=f"{name} selected; waiting for the loop to acknowledge",
        )

    def arm(self, who: str) -> CommandResult:
        """Arm if every precondition holds, else raise ``NotReady`` naming each unmet one."""
        who = clean_who(who)
        unmet = self.unmet()
        if unmet:
            self._record(who, "arm", "", "refused: " + "; ".join(unmet))
            raise NotReady(unmet)
        with self._lock:
            scenario = self._selection.name if self._selection else ""
            if not scenario and self._status is not None:
                scenario = self._status[0].scenario
        # The recorder subscribes before the ARM goes out, so that everything the cell
        # publishes in answer reaches it (recorder.prepare; the recording opens just after).
        prepared = self._prepare_recording()
        seq, error = self._publish(CommandKind.ARM, who, scenario=scenario)
        if seq is None:
            if prepared:
                self._unprepare_recording()
            self._record(who, "arm", scenario, f"error: {error}")
            return CommandResult(
                kind="ARM", seq=None, accepted=False, published=False, detail=error, error=error
            )
        self._start_recording(scenario)
        self._record(who, "arm", scenario, f"ok (command {seq})")
        return CommandResult(
            kind="ARM", seq=seq, accepted=True, published=True, detail=f"armed {scenario}"
        )

    def abort(self, who: str, reason: str = "") -> CommandResult:
        """Abort: always accepted, idempotent; ABORT goes out at once (loop and drivers).

        Repeated requests while latched re-publish at most every
        ``abort_republish_s`` (a lost first sample is covered, a flood is not
        amplified); the rest are counted, not audited one by one.
        """
        who = clean_who(who)
        reason = clean_who(reason) if reason else "operator abort"
        now = self._clock()
        with self._lock:
            a = self._abort
            first = a is None
            if a is None:
                a = self._abort = _Abort(by=who, reason=reason, at_unix=self._wall())
            else:
                a.count += 1
            republish = first or now - a.last_publish_ns >= self._abort_republish_ns
            if republish:
                a.last_publish_ns = now
        if first:
            # Whatever the loop still reports (nothing, if it died): the recording ends
            # once the devices have had time to come to rest.
            self._stop_recording_after(self._record_after_abort_s)
        if not republish:
            return CommandResult(
                kind="ABORT",
                seq=None,
                accepted=True,
                published=False,
                detail="abort already latched and just published",
            )
        seq, error = self._publish(CommandKind.ABORT, who, reason=reason)
        if seq is None:
            self._record(who, "abort", reason, f"error: {error}")
            return CommandResult(
                kind="ABORT", seq=None, accepted=True, published=False, detail=error, error=error
            )
        self._record(who, "abort", reason, f"ok (command {seq}){'' if first else ', repeated'}")
        return CommandResult(
            kind="ABORT",
            seq=seq,
            accepted=True,
            published=True,
            detail="abort published" if first else "abort already latched; published again",
        )

    def reset(self, who: str) -> CommandResult:
        """Back to IDLE and clear the abort latch; refused while the vehicle flies."""
        who = clean_who(who)
        now = self._clock()
        with self._lock:
            st = self._status
            if st is not None and now - st[1] <= self._status_max_age_ns:
                msg = st[0]
                if msg.armed and msg.phase in FLYING_PHASES:
                    why = f"the mission is flying (phase {msg.phase.name}): abort first"
                    blocked: str | None = why
                else:
                    blocked = None
            else:
                blocked = None
        if blocked:
            self._record(who, "reset", "", f"refused: {blocked}")
            raise NotReady([blocked])
        seq, error = self._publish(CommandKind.RESET, who)
        if seq is None:
            self._record(who, "reset", "", f"error: {error}")
            return CommandResult(
                kind="RESET", seq=None, accepted=False, published=False, detail=error, error=error
            )
        with self._lock:
            self._abort = None
        self._stop_recording()
        self._record(who, "reset", "", f"ok (command {seq})")
        return CommandResult(
            kind="RESET", seq=seq, accepted=True, published=True, detail="reset to IDLE"
        )

    def shutdown(self, who: str, reason: str = "supervisor stopping") -> CommandResult:
        """Tell the loop and drivers to hold, park and exit (used by the supervisor)."""
        who = clean_who(who)
        seq, error = self._publish(CommandKind.SHUTDOWN, who, reason=reason)
        self._stop_recording()
        self._record(who, "shutdown", reason, f"ok (command {seq})" if seq else f"error: {error}")
        return CommandResult(
            kind="SHUTDOWN",
            seq=seq,
            accepted=seq is not None,
            published=seq is not None,
            detail=error or reason,
        )

    # --- recording -------------------------------------------------------------------------

    def _prepare_recording(self) -> bool:
        """Have the recorder subscribe now, ahead of the recording (if it can)."""
        prepare = getattr(self._recorder, "prepare", None)
        if prepare is None:
            return False
        try:
            prepare()
        except Exception as exc:
            log.error("recorder prepare failed: %r", exc)
            return False
        return True

    def _unprepare_recording(self) -> None:
        """The ARM did not go out: the recorder withdraws its subscription (unless a
        recording is open)."""
        with self._lock:
            open_now = self._recording is not None
        if self._recorder is not None and not open_now:
            try:
                self._recorder.stop()
            except Exception as exc:
                log.error("recorder stop failed: %r", exc)

    def _start_recording(self, label: str) -> None:
        if self._recorder is None:
            return
        try:
            path = self._recorder.start(label or "run")
        except Exception as exc:
            log.error("recorder start failed: %r", exc)
            with self._lock:
                self._notice("error", f"recording did not start: {exc}")
            return
        with self._lock:
            self._recording = path
            self._recording_gen += 1
            timer, self._recording_timer = self._recording_timer, None
        if timer is not None:
            timer.cancel()

    def _stop_recording_after(self, delay_s: float) -> None:
        """Close the current recording in ``delay_s`` (unless it is closed or replaced first)."""
        with self._lock:
            if self._recording is None or self._recording_timer is not None:
                return
            gen = self._recording_gen
            timer = threading.Timer(delay_s, self._stop_recording_of, args=(gen,))
            timer.daemon = True
            self._recording_timer = timer
        timer.start()

    def _stop_recording_of(self, gen: int) -> None:
        with self._lock:
            current = gen == self._recording_gen
        if current:
            self._stop_recording()

    def _stop_recording(self) -> None:
        with self._lock:
            timer, self._recording_timer = self._recording_timer, None
            if timer is not None and timer is not threading.current_thread():
                timer.cancel()
            if self._recorder is None or self._recording is None:
                return
            self._recording = None
        try:
            self._recorder.stop()
        except Exception as exc:
            log.error("recorder stop failed: %r", exc)
