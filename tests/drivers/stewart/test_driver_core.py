"""The driver's decisions on simulated time, against the emulated controller's core.

GIVEN a driver core and a controller core joined by a simulated link,
WHEN the loop's targets and the link misbehave in every way we know,
THEN nothing beyond a limit is sent (both audits), and the driver holds, recovers
or latches as documented in drivers/stewart/driver.py.
"""

import dataclasses
import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.stewart.driver import DriverConfig, DriverMode
from drivers.stewart.hsp import decode_command
from drivers.stewart.protocol import WireMode
from drivers.stewart.safety import SafetyParams
from hilmsg.health import HealthState
from hilmsg.stewart import StewartCommand, StewartFault, StewartState
from sim_backends.stewart.controller import ControllerParams

from ._sim import Link, SimCell

C = StewartCommand


def engaged(cell: SimCell) -> None:
    cell.sine_targets()
    cell.run_until(lambda: cell.driver.mode == DriverMode.TRACKING, 5.0)
    cell.run_until(lambda: cell.controller.state == StewartState.ENGAGED, 1.0)


def test_before_feedback_it_sends_hold_then_engages_from_rest_and_tracks():
    cell = SimCell()
    cell.step()
    assert cell.driver.mode == DriverMode.WAITING  # sent HOLD; the controller answers it
    assert cell.driver.latest_feedback is not None
    cell.step()
    assert cell.driver.mode == DriverMode.HOLDING
    engaged(cell)
    cell.run(2.0)
    # Tracking: the measured lengths follow the sent ones within the actuator lag.
    sent = cell.driver.stream.lengths
    measured = cell.controller.legs.lengths_m
    assert max(abs(a - b) for a, b in zip(sent, measured, strict=True)) < 2e-3
    fb = cell.published[-1]
    assert fb.fk_valid
    assert abs(fb.p_PD_m[2] - 1.37) < 0.05
    assert cell.driver.health(cell.t_ns).state == HealthState.OK
    assert cell.violations() == 0


def test_hold_then_park_then_engage_again():
    cell = SimCell()
    engaged(cell)
    neutral = cell.neutral
    cell.target_fn = lambda _t: cell.target(neutral, command=C.HOLD)
    cell.run_until(lambda: cell.controller.state == StewartState.HOLDING, 1.0)
    assert cell.driver.mode == DriverMode.HOLDING
    cell.target_fn = lambda _t: cell.target(neutral, command=C.PARK)
    took = cell.run_until(lambda: cell.controller.state == StewartState.PARKED, 10.0)
    assert took > 0.5  # a ramp, not a jump
    assert cell.driver.mode == DriverMode.PARKED
    park = cell.cfg.safety.park
    assert max(abs(a - b) for a, b in zip(cell.controller.legs.lengths_m, park, strict=True)) < 1e-4
    engaged(cell)
    # Engagements: the first, the park ramp (ENGAGE samples down to park), the second.
    assert cell.controller.counters.engages == 3
    assert cell.violations() == 0


def test_stale_targets_stop_and_hold_then_fresh_targets_ramp_back():
    cell = SimCell()
    engaged(cell)
    sine = cell.target_fn
    cell.target_fn = lambda _t: None  # the loop went quiet
    cell.run(0.2)
    assert cell.driver.mode == DriverMode.HOLDING
    assert cell.driver.reason.startswith("targets stale")
    assert cell.driver.health(cell.t_ns).state == HealthState.DEGRADED
    held = list(cell.controller.legs.lengths_m)
    cell.run(0.3)
    assert cell.controller.legs.lengths_m == pytest.approx(held, abs=1e-6)  # it holds still
    cell.target_fn = sine
    cell.run_until(lambda: cell.driver.mode == DriverMode.TRACKING, 5.0)
    assert cell.violations() == 0


def test_a_hold_request_stays_current_for_the_hold_timeout_then_goes_stale():
    # The disarmed loop sends a HOLD every HOLD_PERIOD_S; the driver takes one as current for
    # hold_timeout_s (it moves nothing), where an ENGAGE target is stale after 50 ms.
    cell = SimCell()
    engaged(cell)
    neutral = cell.neutral
    sent = []

    def once(_t):
        if sent:
            return None
        sent.append(1)
        return cell.target(neutral, command=C.HOLD)

    cell.target_fn = once
    cell.run(0.15)
    assert cell.cfg.hold_timeout_s == pytest.approx(0.25)
    assert cell.driver.mode == DriverMode.HOLDING
    assert cell.driver.reason == "loop asks HOLD"
    assert cell.driver.health(cell.t_ns).state == HealthState.OK
    cell.run(0.15)
    assert cell.driver.reason.startswith("targets stale")
    assert cell.driver.mode == DriverMode.HOLDING
    assert cell.violations() == 0


def test_nan_and_out_of_stroke_targets_are_refused_with_reasons_and_held():
    cell = SimCell()
    engaged(cell)
    n = cell.neutral
    cell.target_fn = lambda _t: cell.target((n[0], math.nan, *n[2:]))
    cell.run(0.3)
    assert cell.driver.mode == DriverMode.HOLDING
    assert "leg 2 length is not finite" in cell.driver.reason
    health = cell.driver.health(cell.t_ns)
    assert health.state == HealthState.DEGRADED
    assert "leg 2 length is not finite" in health.detail
    cell.target_fn = lambda _t: cell.target((*n[:5], 1.9))
    cell.run(0.1)
    assert "leg 6 length 1.9000 m > 1.7950 m" in cell.driver.reason
    assert cell.driver.refused_targets > 10
    assert cell.violations() == 0


def test_lost_feedback_stops_the_stream_and_reports_offline():
    cell = SimCell()
    engaged(cell)
    cell.link.feedback_loss = 1.0
    cell.run(0.4)
    assert cell.driver.mode == DriverMode.WAITING
    assert "no feedback from the controller" in cell.driver.reason
    assert cell.driver.health(cell.t_ns).state == HealthState.OFFLINE
    cell.link.feedback_loss = 0.0
    cell.run_until(lambda: cell.driver.mode == DriverMode.TRACKING, 5.0)
    assert cell.violations() == 0


def test_controller_watchdog_trips_when_the_stream_stops_and_the_driver_resyncs():
    cell = SimCell()
    engaged(cell)
    cell.link.command_loss = 1.0  # commands vanish; feedback still arrives
    cell.run_until(lambda: cell.controller.state == StewartState.HOLDING, 0.5)
    assert cell.controller.faults & StewartFault.WATCHDOG
    assert cell.controller.counters.watchdog_trips == 1
    cell.link.command_loss = 0.0
    cell.run_until(lambda: cell.driver.resyncs >= 1, 2.0)
    cell.run_until(lambda: cell.controller.state == StewartState.ENGAGED, 5.0)
    assert not cell.controller.faults & StewartFault.WATCHDOG
    assert cell.violations() == 0


def test_a_resync_whose_holds_are_all_lost_engages_only_after_the_controller_saw_one():
    """CI found this at 30 % loss with bursts: the watchdog held the platform, the
    driver re-synced with 3 HOLDs that a burst took, and engaged: on the wire its
    ENGAGE from the measured lengths followed an ignored ENGAGE 28 mm away."""
    cell = SimCell()
    engaged(cell)
    cell.link.command_loss = 1.0
    cell.run_until(lambda: cell.controller.state == StewartState.HOLDING, 0.5)
    cell.link.command_loss = 0.0
    deliver = cell.controller.on_datagram
    holds_to_drop = [8]

    def lossy(data: bytes, at: int) -> object:
        if decode_command(data).command == StewartCommand.HOLD and holds_to_drop[0] > 0:
            holds_to_drop[0] -= 1
            return None
        return deliver(data, at)

    cell.controller.on_datagram = lossy  # type: ignore[method-assign]
    cell.run_until(lambda: cell.driver.resyncs >= 1, 2.0)
    cell.run_until(lambda: holds_to_drop[0] == 0, 1.0)
    assert cell.controller.state == StewartState.HOLDING  # no ENGAGE acted on meanwhile
    cell.run_until(lambda: cell.controller.state == StewartState.ENGAGED, 5.0)
    assert cell.violations() == 0, cell.controller.audit.last_violation


def test_actuator_fault_latches_until_the_loop_says_hold():
    cell = SimCell()
    engaged(cell)
    cell.controller.set_actuator_fault(3)
    cell.run(0.1)
    assert cell.controller.state == StewartState.FAULT
    assert cell.driver.mode == DriverMode.FAULT
    assert "LEG_4" in cell.driver.reason
    assert cell.driver.health(cell.t_ns).state == HealthState.FAULT
    cell.controller.set_actuator_fault(None)
    cell.run(0.3)
    # The cause is gone and the driver's HOLD cleared the controller, but the driver
    # stays latched: the loop still asks ENGAGE and has not acknowledged.
    assert cell.controller.state == StewartState.HOLDING
    assert cell.driver.mode == DriverMode.FAULT
    sine = cell.target_fn
    cell.target_fn = lambda _t: cell.target(cell.neutral, command=C.HOLD)
    cell.run(0.05)
    assert cell.driver.mode == DriverMode.HOLDING
    cell.target_fn = sine
    cell.run_until(lambda: cell.driver.mode == DriverMode.TRACKING, 5.0)
    assert cell.violations() == 0


def test_following_error_latches_a_fault():
    # A controller much slower than the driver believes: it cannot keep up.
    slow = ControllerParams(audit_period_s=0.004)
    cell = SimCell(ctrl=slow, cfg=DriverConfig(following_error_max_m=0.002))
    cell.controller.act = dataclasses.replace(cell.controller.act, speed_max_mps=0.01)
    cell.sine_targets(amplitude_m=0.08, freq_hz=0.5)
    cell.run_until(lambda: cell.driver.mode == DriverMode.FAULT, 20.0)
    assert "following error" in cell.driver.reason


def test_corrupt_and_lost_packets_are_counted_and_survived():
    cell = SimCell(link=Link(command_loss=0.1, feedback_loss=0.1, feedback_corrupt=0.1))
    cell.link.command_corrupt = 0.1
    engaged(cell)
    cell.run(2.0)
    assert cell.driver.rx_bad > 20
    assert cell.controller.counters.rx_errors > 20
    assert cell.driver.fb_seq.lost > 20
    assert cell.controller.state == StewartState.ENGAGED
    assert cell.violations() == 0


@pytest.mark.parametrize("rate", [60.0, 1000.0])
def test_rates_at_both_ends_of_the_range(rate):
    cfg = DriverConfig(rate_hz=rate, safety=SafetyParams(ramp_speed_mps=0.25, ramp_accel_mps2=2.0))
    cell = SimCell(cfg=cfg)
    engaged(cell)
    cell.run(0.5)
    assert cell.violations() == 0


def test_dof_mode_engages_and_tracks_through_poses():
    cfg = DriverConfig(
        mode=WireMode.DOF, safety=SafetyParams(ramp_speed_mps=0.25, ramp_accel_mps2=2.0)
    )
    cell = SimCell(cfg=cfg)
    engaged(cell)
    cell.run(1.0)
    assert cell.controller.mode == WireMode.DOF
    sent = cell.driver.stream.lengths
    assert max(abs(a - b) for a, b in zip(sent, cell.controller.setpoints, strict=True)) < 1e-8
    assert cell.violations() == 0


def test_shutdown_stops_then_holds():
    cell = SimCell()
    engaged(cell)
    cell.driver.shutdown = True
    cell.run_until(lambda: cell.driver.settled, 1.0)
    cell.run(0.05)
    assert cell.controller.state == StewartState.HOLDING
    assert cell.violations() == 0


def test_park_on_shutdown():
    cfg = DriverConfig(
        park_on_shutdown=True, safety=SafetyParams(ramp_speed_mps=0.25, ramp_accel_mps2=2.0)
    )
    cell = SimCell(cfg=cfg)
    engaged(cell)
    cell.driver.shutdown = True
    cell.run_until(lambda: cell.controller.state == StewartState.PARKED, 10.0)


# Any sequence of loop targets, however wrong: nothing beyond a limit is ever sent.
length = st.one_of(
    st.floats(1.0, 2.0),
    st.just(math.nan),
    st.just(math.inf),
    st.floats(1.45, 1.55),
)
speed = st.one_of(st.floats(-1.0, 1.0), st.just(0.0), st.just(math.nan))
segment = st.tuples(
    st.tuples(*[length] * 6),
    st.tuples(*[speed] * 6),
    st.sampled_from([C.ENGAGE, C.ENGAGE, C.ENGAGE, C.HOLD, C.PARK]),
    st.integers(1, 40),  # cycles it lasts
    st.booleans(),  # the loop publishes it (or goes quiet)
)


@settings(max_examples=12, deadline=None)
@given(segments=st.lists(segment, min_size=1, max_size=8), seed=st.integers(0, 100))
def test_no_command_ever_beyond_a_limit_whatever_the_targets(segments, seed):
    cell = SimCell(seed=seed, link=Link(command_loss=0.05, feedback_loss=0.05))
    engaged(cell)
    for lengths, speeds, command, cycles, publish in segments:
        cell.target_fn = (
            (lambda _t, lv=lengths, sv=speeds, c=command: cell.target(lv, sv, c))
            if publish
            else (lambda _t: None)
        )
        cell.run(cycles * cell.cfg.period_s)
    assert cell.driver.audit.violations == 0
    assert cell.controller.audit.violations == 0, cell.controller.audit.last_violation
    assert cell.sent_audit.violations == 0


def test_an_operator_abort_parks_whatever_the_loop_sends_until_reset():
    # The abort path that does not need the loop: the driver sees ABORT on the bus.
    cell = SimCell()
    engaged(cell)
    cell.driver.abort_reason = "operator abort"  # what the bus callback sets on ABORT
    cell.run_until(lambda: cell.controller.state == StewartState.PARKED, 10.0)
    assert cell.driver.mode == DriverMode.PARKED  # the loop's sine targets kept coming
    assert "abort" in cell.driver.reason
    cell.driver.abort_reason = ""  # RESET
    engaged(cell)
    assert cell.violations() == 0


def test_feedback_loss_degrades_the_health_only_while_it_lasts():
    cell = SimCell()
    engaged(cell)

    def health_every_100ms(seconds):
        states = []
        for _ in range(round(seconds / 0.1)):
            cell.run(0.1)
            states.append(cell.driver.health(cell.t_ns))
        return states

    health_every_100ms(1.0)
    cell.link.feedback_loss = 0.3
    lossy = health_every_100ms(2.0)
    assert lossy[-1].state == HealthState.DEGRADED and "feedback loss" in lossy[-1].detail
    cell.link.feedback_loss = 0.0
    # One second of a clean link later the loss has left the window: OK again (the
    # cumulative ratio kept it DEGRADED for ~30 s after these 2 s).
    clean = health_every_100ms(1.5)
    assert clean[-1].state == HealthState.OK, clean[-1].detail
    assert clean[-1].loss_ratio == 0.0
    assert cell.violations() == 0


def test_feedback_is_published_every_time_while_moving_and_at_50_hz_at_rest():
    cell = SimCell()
    engaged(cell)
    fb0, pub0 = cell.driver.rx_feedback, len(cell.published)
    cell.run(1.0)  # tracking the moving deck
    moving_fb, moving_pub = cell.driver.rx_feedback - fb0, len(cell.published) - pub0
    assert moving_pub == moving_fb > 200
    neutral = cell.neutral
    cell.target_fn = lambda _t: cell.target(neutral, command=C.HOLD)
    cell.run_until(lambda: cell.controller.state == StewartState.HOLDING, 2.0)
    cell.run(0.5)  # let the legs come to rest
    fb0, pub0 = cell.driver.rx_feedback, len(cell.published)
    cell.run(2.0)
    rest_fb, rest_pub = cell.driver.rx_feedback - fb0, len(cell.published) - pub0
    assert 0.15 * rest_fb <= rest_pub <= 0.3 * rest_fb  # one per 20 ms of 4 ms feedback
    gaps = [b.stamp_ns - a.stamp_ns for a, b in itertools.pairwise(cell.published[-50:])]
    assert max(gaps) <= 20_000_000  # never below 50 Hz
    assert all(fb.fk_valid for fb in cell.published[-50:])
    # A change of the controller's state is published with the feedback that shows it.
    cell.target_fn = lambda _t: cell.target(neutral, command=C.PARK)
    cell.run_until(lambda: cell.published[-1].state != StewartState.HOLDING, 1.0)
    assert cell.published[-1].state == cell.driver.latest_feedback.state


def test_the_health_statistics_are_recomputed_twice_a_second_not_every_message():
    # Feedback rate and send jitter sort 2048-sample windows: at 10 Hz health that was the
    # driver's costliest bookkeeping. State and detail stay current in every message.
    cell = SimCell()
    engaged(cell)
    t0 = cell.t_ns
    h0 = cell.driver.health(t0)
    cell.target_fn = lambda _t: None  # the loop goes silent
    cell.run(0.1)
    h1 = cell.driver.health(cell.t_ns)
    assert cell.driver._health_stats[0] == t0  # the same statistics as 0.1 s ago
    assert (h1.rx_rate_hz, h1.period_jitter_us_p99) == (h0.rx_rate_hz, h0.period_jitter_us_p99)
    assert h1.state == HealthState.DEGRADED and "targets stale" in h1.detail  # but current
    cell.run(0.5)
    cell.driver.health(cell.t_ns)
    assert cell.driver._health_stats[0] == cell.t_ns
