"""The emulated controller on simulated time: actuators, state machine, watchdog, faults."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.stewart.hsp import HspCodec, decode_feedback
from drivers.stewart.protocol import CommandFrame, DeckPose, WireMode
from hilmsg.errors import ConfigError
from hilmsg.stewart import StewartCommand, StewartFault, StewartState
from sim_backends.stewart.actuator import ActuatorParams, LegState, step_legs
from sim_backends.stewart.controller import ControllerParams, StewartControllerCore

C = StewartCommand
MS = 1_000_000
CODEC = HspCodec()
DOF = HspCodec(WireMode.DOF)


# ------------------------------------------------------------------ actuators


@settings(max_examples=40, deadline=None)
@given(
    start=st.floats(1.21, 1.79),
    setpoints=st.lists(st.floats(1.0, 2.0), min_size=1, max_size=5),
)
def test_actuators_respect_speed_acceleration_and_end_stops(start, setpoints):
    p = ActuatorParams()
    s = LegState([start] * 6, [0.0] * 6, [False] * 6)
    dt = 0.001
    prev_v = 0.0
    for sp in setpoints:
        for _ in range(300):
            step_legs(p, s, [sp] * 6, dt, braking=False)
            v = s.speeds_mps[0]
            assert abs(v) <= p.speed_max_mps + 1e-12
            assert abs(v - prev_v) <= p.accel_max_mps2 * dt + 1e-12 or s.at_end_stop[0]
            assert p.end_min_m <= s.lengths_m[0] <= p.end_max_m
            prev_v = v


def test_actuator_step_response_has_no_overshoot_and_reaches_the_setpoint():
    p = ActuatorParams()
    s = LegState([1.3] * 6, [0.0] * 6, [False] * 6)
    peak = 0.0
    for _ in range(1000):
        step_legs(p, s, [1.4] * 6, 0.001, braking=False)
        peak = max(peak, s.lengths_m[0])
    assert peak <= 1.4 + 1e-9
    assert s.lengths_m[0] == pytest.approx(1.4, abs=1e-6)


def test_stuck_leg_stops_dead_and_braking_stops_the_others():
    p = ActuatorParams()
    s = LegState([1.5] * 6, [0.3] * 6, [False] * 6)
    step_legs(p, s, [1.6] * 6, 0.001, braking=True, stuck=2)
    assert s.speeds_mps[2] == 0.0
    assert s.speeds_mps[0] == pytest.approx(0.3 - p.accel_max_mps2 * 0.001)


def test_end_stop_is_reported():
    p = ActuatorParams()
    s = LegState([1.201] * 6, [-0.2] * 6, [False] * 6)
    for _ in range(20):
        step_legs(p, s, [1.0] * 6, 0.001, braking=False)
    assert s.lengths_m[0] == p.end_min_m
    assert s.at_end_stop[0]
    assert s.speeds_mps[0] == 0.0


def test_params_refuse_nonsense():
    with pytest.raises(ConfigError):
        ActuatorParams(speed_max_mps=-1.0)
    with pytest.raises(ConfigError):
        ControllerParams(watchdog_s=0.0)


# ------------------------------------------------------------------ controller


class Ctl:
    """Drive a controller core with commands on a simulated clock."""

    def __init__(self, **kw) -> None:
        self.core = StewartControllerCore(ControllerParams(**kw))
        self.t = 10**9
        self.seq = 0

    def send(self, word, lengths=None, *, codec=CODEC, pose=None, seq=None, advance_ms=4):
        self.t += advance_ms * MS
        if seq is None:
            seq = self.seq
            self.seq += 1
        if pose is not None:
            frame = CommandFrame(seq, self.t, word, pose=pose)
        else:
            lengths = lengths if lengths is not None else self.core.measured_lengths()
            frame = CommandFrame(seq, self.t, word, lengths_m=tuple(lengths))
        return self.core.on_datagram(codec.encode_command(frame), self.t)

    def wait(self, ms):
        self.t += ms * MS
        self.core.advance(self.t)

    def feedback(self):
        return decode_feedback(self.core.feedback(self.t))


def test_starts_parked_and_silent_and_answers_with_an_echo():
    c = Ctl()
    assert c.core.state == StewartState.PARKED
    assert not c.core.has_peer
    fb = c.feedback()
    assert fb.mode == WireMode.NONE
    assert fb.echo_seq is None
    c.send(C.HOLD)
    fb = c.feedback()
    assert fb.echo_seq == 0
    assert fb.echo_stamp_ns == c.t
    assert fb.state == StewartState.PARKED
    assert fb.lengths_m == pytest.approx(c.core.p.park)


def test_engage_needs_an_edge_and_the_first_sample_near_the_measured_lengths():
    c = Ctl()
    c.send(C.ENGAGE)  # no HOLD/PARK before: not an edge
    assert c.core.state == StewartState.PARKED
    c.send(C.HOLD)
    far = [x + 0.05 for x in c.core.measured_lengths()]
    c.send(C.ENGAGE, far)
    assert c.core.state == StewartState.PARKED
    assert c.feedback().faults & StewartFault.LIMIT
    c.send(C.HOLD)
    c.send(C.ENGAGE)
    assert c.core.state in (StewartState.ENGAGING, StewartState.ENGAGED)


def engage(c: Ctl) -> None:
    c.send(C.HOLD)
    c.send(C.ENGAGE)
    c.wait(10)
    c.send(C.ENGAGE)
    assert c.core.state == StewartState.ENGAGED


def test_follows_clamps_to_the_stroke_and_flags_limit():
    c = Ctl()
    engage(c)
    target = [1.3] * 6
    for _ in range(200):
        c.send(C.ENGAGE, target)
    assert c.core.measured_lengths() == pytest.approx(target, abs=1e-4)
    c.send(C.ENGAGE, [1.0] * 6)
    assert c.core.setpoints == [c.core.p.geometry.stroke_lower_m] * 6
    fb = c.feedback()
    assert fb.faults & StewartFault.LIMIT
    assert not c.feedback().faults & StewartFault.LIMIT  # since-last-feedback bit


def test_watchdog_stops_and_latches_until_hold():
    c = Ctl(watchdog_s=0.05)
    engage(c)
    for _ in range(10):
        c.send(C.ENGAGE, [x + 0.001 for x in c.core.measured_lengths()])
    c.wait(60)
    assert c.core.state == StewartState.HOLDING
    assert c.core.faults & StewartFault.WATCHDOG
    c.send(C.ENGAGE)  # the stream resumes: not followed, no edge
    assert c.core.state == StewartState.HOLDING
    c.send(C.HOLD)
    assert not c.core.faults & StewartFault.WATCHDOG
    c.wait(50)
    c.send(C.ENGAGE)
    assert c.core.state in (StewartState.ENGAGING, StewartState.ENGAGED)


def test_parking_continues_without_a_stream():
    c = Ctl(watchdog_s=0.05)
    engage(c)
    for _ in range(100):
        c.send(C.ENGAGE, [1.3] * 6)
    c.send(C.PARK)
    assert c.core.state == StewartState.PARKING
    c.wait(5000)
    assert c.core.state == StewartState.PARKED
    assert c.core.measured_lengths() == pytest.approx(c.core.p.park, abs=1e-5)


def test_actuator_fault_and_its_clearance():
    c = Ctl()
    engage(c)
    c.core.set_actuator_fault(4)
    fb = c.feedback()
    assert fb.state == StewartState.FAULT
    assert fb.faults & StewartFault.ACTUATOR
    assert fb.faults & StewartFault.LEG_5
    c.send(C.HOLD)
    assert c.core.state == StewartState.FAULT  # the cause is still there
    c.core.set_actuator_fault(None)
    c.send(C.ENGAGE)
    assert c.core.state == StewartState.FAULT  # only HOLD or PARK clears it
    c.send(C.HOLD)
    assert c.core.state == StewartState.HOLDING
    assert not c.core.faults & StewartFault.ACTUATOR
    with pytest.raises(ConfigError):
        c.core.set_actuator_fault(6)


def test_stale_duplicate_and_corrupt_commands_are_discarded_and_flagged():
    c = Ctl()
    c.send(C.HOLD, seq=10)
    assert c.send(C.HOLD, seq=10) is None
    assert c.send(C.HOLD, seq=9) is None
    assert c.feedback().faults & StewartFault.SEQUENCE
    assert c.core.counters.rx_stale == 2
    c.t += MS
    assert c.core.on_datagram(b"\x00" * 72, c.t) is None
    fb = c.feedback()
    assert fb.faults & StewartFault.BAD_PACKET
    assert fb.rx_errors == 1


def test_dof_commands_go_through_ik_and_unreachable_poses_are_refused():
    c = Ctl()
    g = c.core.p.geometry
    c.send(C.HOLD)
    # The park pose itself, as a DOF command: level, at the park height.
    from controller.stewart_kinematics import forward_kinematics

    fk = forward_kinematics(g, c.core.p.park)
    pose = DeckPose(tuple(fk.p_PD), (0.0, 0.0, 0.0))
    assert c.send(C.ENGAGE, codec=DOF, pose=pose) is not None
    assert c.core.mode == WireMode.DOF
    assert c.core.setpoints == pytest.approx(c.core.p.park, abs=1e-9)
    assert c.send(C.ENGAGE, codec=DOF, pose=DeckPose((0.0, 0.0, 0.5), (0.0, 0.0, 0.0))) is None
    assert c.feedback().faults & StewartFault.LIMIT


def test_audit_counts_a_stream_beyond_the_limits():
    c = Ctl(audit_period_s=0.004)
    engage(c)
    base = c.core.measured_lengths()
    c.send(C.ENGAGE, [x + 0.01 for x in base])  # 10 mm in one 4 ms period: 2.5 m/s
    assert c.core.audit.violations == 1
    assert "speed limit" in c.core.audit.last_violation


def test_noise_is_only_on_the_measurement():
    c = Ctl(noise_m=1e-5, seed=4)
    a = c.core.measured_lengths()
    assert a != tuple(c.core.legs.lengths_m)
    assert max(abs(x - y) for x, y in zip(a, c.core.legs.lengths_m, strict=True)) < 1e-4
    assert all(math.isfinite(x) for x in a)
