"""GatewayService on an in-memory bus: preconditions, commands, abort, audit, telemetry."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gateway.service import ProcessInfo, UnknownScenario
from hilmsg.command import CommandKind
from hilmsg.errors import ConfigError, NotReady
from hilmsg.health import HealthState
from hilmsg.mission import Phase
from tests.gateway.fake_cell import Cell, health, loop_state


def test_fresh_cell_names_every_unmet_precondition() -> None:
    cell = Cell()
    with pytest.raises(NotReady) as err:
        cell.service.arm("op")
    text = "\n".join(err.value.reasons)
    for name in ("loop", "egm", "stewart", "mavlink"):
        assert f"process {name} is not alive" in text
    for device in ("robot", "stewart", "mavlink"):
        assert f"device {device} has reported no health" in text
    assert "no status from the loop yet" in text
    assert cell.loop.commands == []  # nothing was published


def test_ready_cell_arms_and_publishes_once() -> None:
    cell = Cell()
    cell.ready()
    assert cell.service.unmet() == []
    result = cell.service.arm("alice")
    assert result.accepted and result.published
    kinds = [c.kind for c in cell.loop.commands]
    assert kinds == [CommandKind.SELECT_SCENARIO, CommandKind.ARM]
    assert cell.loop.commands[-1].issued_by == "alice"
    assert cell.loop.commands[-1].scenario == "paper"
    st = cell.service.status()
    assert st.armed and st.phase == "SEARCH"


@pytest.mark.parametrize(
    ("breakage", "expected"),
    [
        (lambda c: c.set_alive("egm", False), "process egm is not alive (liveliness token lost)"),
        (
            lambda c: c.health_pub["robot"].put(health("robot", HealthState.FAULT, "EGM timeout")),
            "device robot is FAULT: EGM timeout",
        ),
        (
            lambda c: c.health_pub["stewart"].put(health("stewart", HealthState.OFFLINE)),
            "device stewart is OFFLINE",
        ),
        (lambda c: c.clock.advance(5.0), "loop status is stale"),
        (lambda c: c.loop.publish(phase=Phase.TOUCHDOWN), "phase TOUCHDOWN, not IDLE"),
        (lambda c: c.loop.publish(armed=True), "already armed"),
        (lambda c: c.loop.publish(scenario_check="t=12.3 s: A3 beyond limit"), "fails its check"),
        (lambda c: c.service.abort("bob", "test"), "an abort is latched (by bob: test)"),
        (
            lambda c: setattr(
                c.table, "rows", [*c.table.rows[:1], ProcessInfo("egm", None, False, -9, True)]
            ),
            "process egm is not running (exit code -9)",
        ),
    ],
)
def test_each_unmet_precondition_is_named(breakage, expected) -> None:
    cell = Cell()
    cell.ready()
    breakage(cell)
    with pytest.raises(NotReady) as err:
        cell.service.arm("op")
    assert any(expected in r for r in err.value.reasons), err.value.reasons
    assert CommandKind.ARM not in [c.kind for c in cell.loop.commands]


def test_stale_health_of_required_device_blocks_arming() -> None:
    cell = Cell()
    cell.ready()
    cell.clock.advance(3.5)
    cell.loop.publish()  # the loop is fresh, the drivers' health is not
    reasons = cell.service.unmet()
    assert any("device robot health is stale" in r for r in reasons)


def test_selection_must_be_acknowledged_and_valid() -> None:
    cell = Cell()
    cell.bring_up()
    assert "no scenario selected" in cell.service.unmet()
    cell.loop.auto_ack = False
    cell.service.select_scenario("paper", {}, "op")
    assert any("not yet acknowledged" in r for r in cell.service.unmet())
    cell.loop.auto_ack = True
    cell.loop.check = "t=3 s: track beyond travel"
    cell.service.select_scenario("paper-moving", {"duration_s": 30}, "op")
    assert any("paper-moving fails its check: t=3 s" in r for r in cell.service.unmet())
    cell.loop.publish(scenario_check="checking")
    assert any(
        "paper-moving is being checked (its reachability, then its warm-up)" in r
        for r in cell.service.unmet()
    )
    sent = cell.loop.commands[-1]
    assert sent.scenario == "paper-moving" and json.loads(sent.argument) == {"duration_s": 30}


def test_select_refuses_unknown_names_bad_overrides_and_armed_loop() -> None:
    cell = Cell()
    cell.ready()
    with pytest.raises(UnknownScenario):
        cell.service.select_scenario("nope", {}, "op")
    with pytest.raises(ConfigError, match="'mass': no such field"):
        cell.service.select_scenario("paper", {"mass": 3}, "op")
    with pytest.raises(ConfigError, match="approach_duration_s"):
        cell.service.select_scenario("paper", {"ideal.duration_s": 1.0}, "op")
    with pytest.raises(ConfigError, match="must be finite"):
        cell.service.select_scenario("paper", {"deck.yaw_deg": float("nan")}, "op")
    cell.service.arm("op")
    with pytest.raises(NotReady, match="only while disarmed"):
        cell.service.select_scenario("paper-moving", {}, "op")


def test_abort_is_always_accepted_idempotent_and_needs_no_loop() -> None:
    cell = Cell()  # nothing alive, no loop status at all
    first = cell.service.abort("station", "red button")
    assert first.accepted and first.published
    assert [c.kind for c in cell.loop.commands] == [CommandKind.ABORT]
    again = cell.service.abort("station")
    assert again.accepted and not again.published  # coalesced: just published
    cell.clock.advance(0.5)
    third = cell.service.abort("other")
    assert third.accepted and third.published  # re-published after the window
    st = cell.service.status()
    assert st.abort.latched and st.abort.by == "station" and st.abort.count == 3
    assert [c.kind for c in cell.loop.commands] == [CommandKind.ABORT, CommandKind.ABORT]


def test_reset_clears_the_abort_but_not_while_flying() -> None:
    cell = Cell()
    cell.ready()
    cell.service.arm("op")
    cell.loop.publish(phase=Phase.APPROACH)
    with pytest.raises(NotReady, match="abort first"):
        cell.service.reset("op")
    cell.service.abort("op", "stop")
    cell.service.reset("op")
    st = cell.service.status()
    assert not st.abort.latched and st.phase == "IDLE"
    assert st.ready


def test_audit_log_in_memory_and_on_disk(tmp_path: Path) -> None:
    cell = Cell(tmp_path)
    cell.bring_up()
    with pytest.raises(NotReady):
        cell.service.arm("alice\n\x1b[31m")
    cell.service.select_scenario("paper", {}, "alice")
    cell.service.arm("alice")
    cell.service.abort("bob", "test")
    entries = cell.service.audit()
    assert [e.action for e in entries] == ["arm", "select_scenario", "arm", "abort"]
    assert entries[0].result.startswith("refused: no scenario selected")
    assert entries[0].who == "alice??[31m"  # control characters never reach the log
    lines = [json.loads(x) for x in (tmp_path / "audit.jsonl").read_text().splitlines()]
    assert [x["action"] for x in lines] == [e.action for e in entries]
    assert lines[-1]["who"] == "bob" and lines[-1]["detail"] == "test"
    assert lines[-1]["at_unix"] == pytest.approx(1_700_000_000.0)
    cell.service.close()


def test_telemetry_is_decimated_and_events_kept() -> None:
    cell = Cell(telemetry_rate_hz=25.0)
    cell.ready()
    pub = cell.loop_bus.publisher(cell.keys.loop_state, type(loop_state(0)))
    for i in range(250):  # one second at 250 Hz
        pub.put(loop_state(i, t=i / 250))
        cell.clock.advance(1 / 250)
    samples = cell.service.telemetry_since(0)
    assert 24 <= len(samples) <= 26
    assert samples[0]["phase"] == "APPROACH" and len(samples[0]["p_WB_m"]) == 3
    assert cell.service.telemetry_since(samples[-1]["index"]) == []
    cell.service.arm("op")
    events = cell.service.events()
    assert events[-1].to_phase == "SEARCH" and events[-1].reason == "armed"


def test_notices_report_lost_processes_and_faults() -> None:
    cell = Cell()
    cell.ready()
    cell.set_alive("loop", False)
    cell.health_pub["robot"].put(health("robot", HealthState.FAULT, "E-stop"))
    texts = [n.text for n in cell.service.status().notices]
    assert "process loop lost its liveliness token" in texts
    assert "robot: FAULT: E-stop" in texts


class _FakeRecorder:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.calls: list[str] = []

    def start(self, label: str) -> Path:
        self.calls.append(f"start {label}")
        return self.tmp / label

    def stop(self) -> Path | None:
        self.calls.append("stop")
        return self.tmp


def test_recording_starts_on_arm_and_stops_when_the_run_ends(tmp_path: Path) -> None:
    rec = _FakeRecorder(tmp_path)
    cell = Cell(recorder=rec)
    cell.ready()
    cell.service.arm("op")
    assert rec.calls == ["start paper"]
    assert cell.service.status().recording == str(tmp_path / "paper")
    cell.loop.publish(armed=False, phase=Phase.IDLE)  # the loop disarms at the end
    assert rec.calls == ["start paper", "stop"]
    cell.service.reset("op")  # nothing open: no second stop
    assert rec.calls == ["start paper", "stop"]


def test_a_selection_lost_before_the_loop_subscribed_is_republished_until_acknowledged() -> None:
    cell = Cell()
    cell.bring_up()
    cell.loop.auto_ack = False
    cell.service.select_scenario("paper", {}, "op")
    first = cell.loop.commands[-1]
    cell.loop.commands.clear()  # the loop was not there yet: the sample is lost
    cell.clock.advance(1.5)
    cell.loop.publish()  # the loop's first status (command_seq 0) triggers the re-publication
    assert [c.seq for c in cell.loop.commands] == [first.seq]
    assert cell.loop.commands[-1].kind == CommandKind.SELECT_SCENARIO
    cell.loop.publish()  # within the re-publish period: nothing more
    assert len(cell.loop.commands) == 1


def _wait_for(condition, timeout_s: float = 5.0) -> bool:
    import time

    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def test_a_run_that_aborts_is_recorded_until_the_devices_rest(tmp_path: Path) -> None:
    rec = _FakeRecorder(tmp_path)
    cell = Cell(recorder=rec, record_after_abort_s=0.2)
    cell.ready()
    cell.service.arm("op")
    cell.loop.publish(armed=True, phase=Phase.APPROACH)
    cell.service.abort("op", "test")
    cell.loop.publish(armed=False, phase=Phase.ABORT)  # disarmed by the abort: not yet closed
    assert rec.calls == ["start paper"]
    assert _wait_for(lambda: rec.calls == ["start paper", "stop"])
    assert cell.service.status().recording is None


def test_a_reset_during_the_tail_closes_the_recording_once(tmp_path: Path) -> None:
    rec = _FakeRecorder(tmp_path)
    cell = Cell(recorder=rec, record_after_abort_s=0.2)
    cell.ready()
    cell.service.arm("op")
    cell.service.abort("op", "test")
    cell.loop.publish(armed=False, phase=Phase.ABORT)
    cell.service.reset("op")
    assert rec.calls == ["start paper", "stop"]
    cell.clock.advance(1.0)
    assert not _wait_for(lambda: len(rec.calls) > 2, timeout_s=0.4)  # the timer was cancelled


def test_a_required_process_losing_liveliness_mid_run_aborts() -> None:
    cell = Cell()
    cell.ready()
    cell.service.arm("op")
    cell.loop.publish(armed=True, phase=Phase.APPROACH)
    cell.set_alive("stewart", False)
    kinds = [c.kind for c in cell.loop.commands]
    assert kinds[-1] == CommandKind.ABORT, kinds
    st = cell.service.status()
    assert st.abort.latched and "stewart" in st.abort.reason


def test_liveliness_lost_while_disarmed_does_not_abort() -> None:
    cell = Cell()
    cell.ready()
    cell.set_alive("stewart", False)
    assert CommandKind.ABORT not in [c.kind for c in cell.loop.commands]
    assert not cell.service.status().abort.latched


class _PreparingRecorder(_FakeRecorder):
    """A recorder that subscribes ahead (gateway.recorder.Recorder.prepare)."""

    def __init__(self, tmp: Path, cell_ref: list) -> None:
        super().__init__(tmp)
        self.cell_ref = cell_ref

    def prepare(self) -> None:
        loop = self.cell_ref[0].loop
        armed = [c for c in loop.commands if c.kind == CommandKind.ARM]
        self.calls.append(f"prepare (ARMs seen by the loop: {len(armed)})")


def test_the_recorder_subscribes_before_the_arm_goes_out(tmp_path: Path) -> None:
    ref: list = []
    rec = _PreparingRecorder(tmp_path, ref)
    cell = Cell(recorder=rec)
    ref.append(cell)
    cell.ready()
    cell.service.arm("op")
    assert rec.calls == ["prepare (ARMs seen by the loop: 0)", "start paper"]
    assert [c.kind for c in cell.loop.commands][-1] == CommandKind.ARM


def test_an_arm_that_is_not_published_withdraws_the_prepared_subscription(tmp_path: Path) -> None:
    ref: list = []
    rec = _PreparingRecorder(tmp_path, ref)
    cell = Cell(recorder=rec)
    ref.append(cell)
    cell.ready()

    class Broken:
        def put(self, _msg) -> None:
            raise OSError("bus down")

    cell.service._pub = Broken()
    result = cell.service.arm("op")
    assert not result.published
    assert rec.calls == ["prepare (ARMs seen by the loop: 0)", "stop"]
    assert cell.service.status().recording is None


def test_loop_states_the_telemetry_does_not_take_are_not_decoded(monkeypatch) -> None:
    from hilmsg.loop import LoopState

    cell = Cell(telemetry_rate_hz=25.0)
    cell.ready()
    decoded = []
    real = LoopState.decode.__func__  # type: ignore[attr-defined]
    monkeypatch.setattr(
        LoopState, "decode", classmethod(lambda cls, data: decoded.append(1) or real(cls, data))
    )
    pub = cell.loop_bus.publisher(cell.keys.loop_state, LoopState)
    for i in range(250):  # one second at 250 Hz
        pub.put(loop_state(i, t=i / 250))
        cell.clock.advance(1 / 250)
    samples = cell.service.telemetry_since(0)
    assert 24 <= len(samples) <= 26
    assert len(decoded) == len(samples)  # one decode per sample taken, none for the rest
    bad = b"\x48\x00\x00\x00"  # a LoopState that does not decode: counted, not taken
    cell.clock.advance(1.0)
    cell.loop_bus.deliver(cell.keys.loop_state, bad)
    assert cell.service.decode_errors == 1 and len(cell.service.telemetry_since(0)) == len(samples)
