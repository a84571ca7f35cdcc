"""The loop's cycle on simulated time against perfect devices (no processes, no sockets)."""

import dataclasses
import math

import numpy as np
import pytest

from bench._perfect_cell import PerfectCell
from controller.scenario import BUILTIN
from controller.scenario_spec import flight_scenario, load_scenario
from gateway.estimated_flight import EstimatedFlight
from gateway.loop import Mode
from hilmsg.command import CommandKind, MissionCommand
from hilmsg.loop import HOLD_PERIOD_S, HOLD_TIMEOUT_S
from hilmsg.mission import Phase
from hilmsg.robot import Verdict
from hilmsg.sensors import SimSeedRequest
from hilmsg.stewart import StewartCommand


@pytest.fixture(scope="module")
def flown():
    cell = PerfectCell()
    assert cell.select("paper") == ""
    cell.step(0)
    cell.command(CommandKind.ARM, "paper")
    slot = 1
    while cell.loop.mode not in (Mode.DONE, Mode.ABORTED) and slot < 20_000:
        cell.step(slot)
        slot += 1
    return cell


def test_paper_scenario_flies_to_touchdown_then_holds(flown):
    phases = [(e.from_phase, e.to_phase) for e in flown.events]
    assert (Phase.IDLE, Phase.PREPARE) in phases
    assert (Phase.PREPARE, Phase.APPROACH) in phases
    assert (Phase.APPROACH, Phase.TOUCHDOWN) in phases
    assert flown.loop.mode == Mode.DONE and not flown.loop.armed
    assert flown.loop.t_s == pytest.approx(BUILTIN["paper"].duration_s, abs=0.01)


def test_every_target_is_stamped_on_the_period_grid_and_within_limits(flown):
    stamps = np.array([t.stamp_ns for t in flown.targets])
    assert np.all(np.diff(stamps) % 4_000_000 == 0) and np.all(np.diff(stamps) > 0)
    cfg = flown.geom.robot_config
    q = np.array([[t.track_m, *t.q_rad] for t in flown.targets])
    assert np.all(q >= cfg.lower - 1e-9) and np.all(q <= cfg.upper + 1e-9)
    dt = np.diff(stamps)[:, None] * 1e-9
    speed = np.abs(np.diff(q, axis=0)) / dt
    assert np.all(speed <= cfg.speed_max * 1.001)
    assert all(t.verdict != Verdict.UNREACHABLE for t in flown.targets)


def test_platform_targets_stay_within_stroke(flown):
    geom = flown.geom.platform
    lengths = np.array([t.lengths_m for t in flown.leg_targets])
    assert np.all(lengths >= geom.stroke_lower_m - 1e-9)
    assert np.all(lengths <= geom.stroke_upper_m + 1e-9)


def test_abort_holds_the_robot_and_parks_the_platform_and_is_idempotent():
    cell = PerfectCell()
    assert cell.select("paper") == ""
    cell.step(0)
    cell.command(CommandKind.ARM, "paper")
    for slot in range(1, 400):
        cell.step(slot)
    assert cell.loop.mode == Mode.PREPARE
    cell.command(CommandKind.ABORT)
    cell.command(CommandKind.ABORT)
    cell.step(400)
    assert cell.loop.mode == Mode.ABORTED
    assert [e.to_phase for e in cell.events].count(Phase.ABORT) == 1
    assert cell.targets[-1].hold
    assert cell.leg_targets[-1].command == StewartCommand.PARK
    cell.command(CommandKind.ARM, "paper")
    cell.step(401)
    assert "abort is latched" in cell.loop.last_refusal
    cell.command(CommandKind.RESET)
    cell.step(402)
    assert cell.loop.mode == Mode.IDLE


def test_disarmed_holds_go_out_every_hold_period_and_at_once_on_a_change():
    # HOLD_PERIOD_S (20 ms: every 5th cycle at 250 Hz), well inside the drivers' hold timeout
    # (HOLD_TIMEOUT_S); an abort's park does not wait for the next one.
    assert HOLD_TIMEOUT_S >= 5 * HOLD_PERIOD_S
    cell = PerfectCell()
    assert cell.loop.hold_every == 5
    for slot in range(20):
        cell.step(slot)
    robot = [(t.stamp_ns - cell.targets[0].stamp_ns) // 4_000_000 for t in cell.targets]
    legs = [(t.stamp_ns - cell.leg_targets[0].stamp_ns) // 4_000_000 for t in cell.leg_targets]
    assert robot == legs == [0, 5, 10, 15]
    assert all(t.hold for t in cell.targets)
    assert {t.command for t in cell.leg_targets} == {StewartCommand.HOLD}
    cell.command(CommandKind.ABORT)
    cell.step(21)  # one cycle after the last hold: the park goes now
    assert cell.loop.mode == Mode.ABORTED
    assert cell.leg_targets[-1].command == StewartCommand.PARK
    assert (cell.leg_targets[-1].stamp_ns - cell.leg_targets[-2].stamp_ns) // 4_000_000 == 6


def test_arm_is_refused_without_feedback_and_names_why():
    cell = PerfectCell()
    assert cell.select("paper") == ""
    cell.command(CommandKind.ARM, "paper")
    cell.loop.cycle(0, 0)  # no feedback ever sent
    assert "no fresh robot feedback" in cell.loop.last_refusal
    assert "no fresh platform feedback" in cell.loop.last_refusal
    assert cell.loop.mode == Mode.IDLE


def test_unknown_scenario_and_bad_overrides_are_refused():
    cell = PerfectCell()
    cell.command(CommandKind.SELECT_SCENARIO, "nope")
    cell.step(0)
    assert "unknown scenario" in cell.loop.last_refusal
    cell.command(CommandKind.SELECT_SCENARIO, "paper", '{"duration_s": "x"}')
    cell.step(1)
    assert "duration_s" in cell.loop.last_refusal and "valid number" in cell.loop.last_refusal
    cell.command(CommandKind.SELECT_SCENARIO, "paper", "[1]")
    cell.step(2)
    assert "JSON object" in cell.loop.last_refusal


def test_a_selection_with_a_seed_is_realised_with_it_and_a_bad_seed_is_refused():
    cell = PerfectCell()
    cell.command(CommandKind.SELECT_SCENARIO, "calm", '{"seed": 3}')
    cell.step(0)
    prepared = cell.loop.prepared
    assert prepared is not None and prepared.seed == 3
    spec = load_scenario("calm")
    assert prepared.scenario == flight_scenario(spec, 3)
    assert prepared.scenario != flight_scenario(spec, 0)  # calm disperses its start per seed
    on_sensors = dataclasses.replace(prepared, ideal=False)
    flight = cell.loop.new_flight(on_sensors)
    assert isinstance(flight, EstimatedFlight) and flight.real.seed == 3
    cell.command(CommandKind.SELECT_SCENARIO, "calm", '{"seed": -2}')
    cell.step(1)
    assert "seed must be an integer" in cell.loop.last_refusal
    assert cell.loop.prepared is prepared


def test_each_scenario_is_warmed_up_before_its_first_flight():
    # A scenario's own paths are not another's: warmed for `paper` only, the first
    # `paper-moving` flight of a campaign stalled its cycle for 1 s and aborted.
    cell = PerfectCell()
    assert cell.select("paper") == ""
    assert cell.select("paper-moving") == ""
    assert {"ideal:paper", "ideal:paper-moving"} <= cell.loop._warmed


def test_the_warm_up_runs_the_allocations_stroke_search(monkeypatch):
    # A deck that starts at the platform's neutral returns before the search; its first
    # (compiled) call came in flight then, a 1.73 s stall 0.1 s into paper-moving's SEARCH.
    import gateway.loop as loop_module

    calls = []
    real = loop_module.max_offset_one

    def counted(*args):
        calls.append(args)
        return real(*args)

    monkeypatch.setattr(loop_module, "max_offset_one", counted)
    cell = PerfectCell()
    assert cell.select("paper-moving") == ""
    assert calls


def test_the_check_and_the_warm_up_leave_the_cycles_priority(monkeypatch):
    # Started from the cycle's (SCHED_FIFO) thread, they inherit its policy; each goes back
    # to normal scheduling before any work, on the thread that then warms up.
    import threading

    import gateway.loop as loop_module

    normal, warmed = [], []
    monkeypatch.setattr(
        loop_module, "normal_scheduling", lambda: normal.append(threading.current_thread())
    )
    real = loop_module.CellLoop.warm_up

    def warm_up(self, prepared):
        warmed.append(threading.current_thread())
        return real(self, prepared)

    monkeypatch.setattr(loop_module.CellLoop, "warm_up", warm_up)
    cell = PerfectCell()
    assert cell.select("paper") == ""
    assert warmed and warmed[0] in normal and warmed[0] is not threading.current_thread()


def test_skipped_slots_advance_the_trajectory_by_all_of_them():
    cell = PerfectCell()
    assert cell.select("paper") == ""
    cell.step(0)
    cell.command(CommandKind.ARM, "paper")
    cell.step(1)
    t0 = cell.loop._prep_t
    cell.step(4)  # slots 2 and 3 were missed
    assert cell.loop._prep_t - t0 == pytest.approx(3 * 0.004)
    assert math.isclose((cell.targets[-1].stamp_ns - cell.targets[-2].stamp_ns) * 1e-9, 0.012)


def test_a_republished_command_is_applied_once_but_abort_always():
    cell = PerfectCell()
    cell._cmd.put(MissionCommand(0, 7, CommandKind.SELECT_SCENARIO, "paper", "", "op", ""))
    cell.step(0)
    first = cell.loop.prepared
    cell._cmd.put(
        MissionCommand(0, 7, CommandKind.SELECT_SCENARIO, "paper", "", "op", "re-published")
    )
    cell.step(1)
    assert cell.loop.prepared is first and cell.loop.command_seq == 7


def _fly_paper_with_the_target_jumping(jump_m: float) -> PerfectCell:
    """Fly paper; 2 s into the flight every head target jumps ``jump_m`` up in R."""
    cell = PerfectCell()
    assert cell.select("paper") == ""
    cell.step(0)
    cell.command(CommandKind.ARM, "paper")
    real_step = cell.loop.ik.step

    def jumped(state, X_RH, dt_s=None):
        if cell.loop.mode == Mode.FLYING and cell.loop.t_s > 2.0:
            X_RH = X_RH.copy()
            X_RH[2, 3] += jump_m
        return real_step(state, X_RH, dt_s)

    cell.loop.ik.step = jumped  # the loop's IK, fed a target that runs away
    slot = 1
    while cell.loop.mode not in (Mode.DONE, Mode.ABORTED) and slot < 20_000:
        cell.step(slot)
        slot += 1
    return cell


def test_a_robot_left_behind_the_vehicle_aborts_the_run_with_the_figures():
    cell = _fly_paper_with_the_target_jumping(0.25)
    assert cell.loop.mode == Mode.ABORTED
    aborts = [e for e in cell.events if e.to_phase == Phase.ABORT]
    assert aborts and "fell behind the vehicle" in aborts[0].reason, aborts
    assert "limits 50 mm" in aborts[0].reason
    # it followed within its limits meanwhile, then held: nothing was sent beyond a limit
    assert cell.targets[-1].hold
    assert any(t.verdict == Verdict.CLAMPED for t in cell.targets)


def test_a_robot_that_catches_up_within_the_tracking_limits_flies_on():
    cell = _fly_paper_with_the_target_jumping(0.01)
    assert cell.loop.mode == Mode.DONE
    assert (Phase.APPROACH, Phase.TOUCHDOWN) in [(e.from_phase, e.to_phase) for e in cell.events]


def test_the_compiled_platform_check_sends_the_reference_lengths_and_leaves_refusals_to_it():
    from controller.stewart_kinematics import check_pose, leg_lengths

    cell = PerfectCell()
    loop, geom = cell.loop, cell.geom.platform
    rng = np.random.default_rng(3)
    passed = refused = 0
    for _ in range(300):
        Xp = np.eye(4)
        Xp[:3, 3] = geom.neutral_p_PD + rng.normal(0.0, 0.15, 3)
        a = rng.normal(0.0, 0.15, 3)
        c, s = np.cos(a), np.sin(a)
        Rz = np.array([[c[2], -s[2], 0], [s[2], c[2], 0], [0, 0, 1]])
        Ry = np.array([[c[1], 0, s[1]], [0, 1, 0], [-s[1], 0, c[1]]])
        Rx = np.array([[1, 0, 0], [0, c[0], -s[0]], [0, s[0], c[0]]])
        Xp[:3, :3] = Rz @ Ry @ Rx
        ref = check_pose(geom, Xp[:3, 3], Xp[:3, :3])
        got = loop._platform_lengths(Xp)
        if got is None:
            refused += 1  # the cycle asks check_pose, whatever its verdict
            continue
        passed += 1
        assert ref.ok, ref.reasons  # never passes a pose the reference refuses
        np.testing.assert_allclose(got, leg_lengths(geom, Xp[:3, 3], Xp[:3, :3]), atol=1e-12)
    bad = np.eye(4)
    bad[0, 3] = math.nan
    assert loop._platform_lengths(bad) is None
    assert passed > 30 and refused > 30  # both sides of the limits were tried


def test_a_failed_pre_arm_check_names_the_phase_and_how_far_into_it():
    """Issue 15: the pre-arm check says what part of which phase leaves the workspace."""
    import numpy as np

    from controller.cell_mapping import ScenarioCheck, ScenarioFailure
    from gateway.loop import _with_phases, phase_at

    phases = [(0.0, "IDLE"), (0.0, "SEARCH"), (4.0, "TRACK"), (9.5, "APPROACH")]
    assert phase_at(phases, 0.0) == "SEARCH, 0.0 s in"
    assert phase_at(phases, 11.6) == "APPROACH, 2.1 s in"
    assert phase_at([], 3.0) == ""
    check = ScenarioCheck(
        ok=False,
        failures=(ScenarioFailure("robot", 290, 5.8, ("A3 beyond its limit",)),),
        q_robot=np.zeros((1, 7)),
        platform_lengths_m=np.zeros((1, 6)),
        robot_verdicts=np.zeros(1, dtype=int),
        platform_share=np.zeros(1),
        max_robot_error_m=0.0,
    )
    text = _with_phases(check, phases)
    assert text == "robot fails at t = 5.800 s (TRACK, 1.8 s in; sample 290): A3 beyond its limit"
    assert _with_phases(check, []) == check.summary()


def test_arming_a_flight_on_the_sensors_sends_its_seed_to_an_emulated_flight_controller():
    # The MAVLink driver passes SimSeedRequest on as PARAM_SET SIM_SEED: the emulated flight
    # controller then draws the flight's sensor biases as the simulation of the seed does.
    cell = PerfectCell()
    seeds: list[SimSeedRequest] = []
    cell.bus.subscribe(cell.keys.sim_seed, SimSeedRequest, lambda m, _t: seeds.append(m))
    assert cell.select("paper") == ""
    cell.step(0)
    cell.command(CommandKind.ARM, "paper")
    cell.step(1)
    assert cell.loop.mode == Mode.PREPARE
    assert seeds == []  # ideal knowledge: no sensors to seed
    cell.command(CommandKind.ABORT)
    cell.step(2)
    cell.command(CommandKind.RESET)
    cell.step(3)
    prepared = cell.loop.prepared
    assert prepared is not None
    cell.loop.prepared = dataclasses.replace(prepared, ideal=False, seed=11)
    cell.command(CommandKind.ARM, "paper")
    cell.step(4)
    assert cell.loop.mode == Mode.PREPARE
    assert [m.seed for m in seeds] == [11]
