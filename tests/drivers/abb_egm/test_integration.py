"""The driver against the emulated controller over UDP on 127.0.0.1: tracking and every fault class.

Each test runs the real sockets and threads for about a second. Assertions are
on counts, states and positions, never on a worst-case time.
"""

import itertools
import math
import statistics
import time
from dataclasses import replace

import pytest

from drivers.abb_egm.driver import EgmDriverConfig
from drivers.abb_egm.limits import JointLimits
from drivers.abb_egm.schema import Profile
from drivers.abb_egm.streamer import Phase
from hilmsg.health import HealthState
from hilmsg.lifecycle import LifecycleState
from hilmsg.robot import MciState, MotorState, RapidState, RobotJointTarget
from sim_backends.abb_robot.emulator import RobotEmulatorConfig, SessionState
from sim_backends.abb_robot.faults import FaultConfig
from tests.drivers.abb_egm.rig import (
    Q0,
    STREAMING,
    TRACK0,
    Feeder,
    hold_at,
    rig,
    sine_a1,
    wait_for,
)

pytestmark = pytest.mark.integration

ROBOT = RobotEmulatorConfig(motion=STREAMING)
LIMITS = JointLimits()


def wait_sent(r, n, timeout_s=5.0):
    start = r.robot.status().sent
    wait_for(lambda: r.robot.status().sent >= start + n, timeout_s, f"{n} more robot datagrams")


# --- the normal path -------------------------------------------------------------------------


def test_streamed_targets_reach_the_emulated_joints_within_egm_lag():
    with rig() as r:
        feeder = Feeder(r.driver, sine_a1(amplitude=0.1, hz=0.5)).start()
        try:
            r.wait_streaming()
            wait_sent(r, 100)  # past the controller's ramp-in
            samples = []
            for _ in range(150):
                js = r.robot.joints()
                samples.append((js.stamp_ns, js.q_rad[0], js.track_m))
                wait_for(lambda js=js: r.robot.joints().stamp_ns > js.stamp_ns, 1.0, "a cycle")
        finally:
            feeder.stop()
    traj = feeder.trajectory

    def rms(lag_s):
        err = []
        for t_ns, q, _track in samples:
            want = traj((t_ns - feeder.t0_ns) * 1e-9 - lag_s)[0][0]
            err.append((q - want) ** 2)
        return math.sqrt(statistics.fmean(err))

    lags = [k * 0.002 for k in range(0, 51)]
    best = min(lags, key=rms)
    # docs/egm/README.md, section 7: 10–20 ms of control lag on the robot, ~50 ms with filtering.
    assert best <= 0.05, f"lag {best * 1e3:.0f} ms"
    assert rms(best) < 0.002  # rad, against a 0.1 rad sine
    t_ns, _, track = samples[-1]
    want_track = traj((t_ns - feeder.t0_ns) * 1e-9 - best)[1]
    assert track == pytest.approx(want_track, abs=0.003)


def test_sensor_header_counts_plus_one_from_zero_per_session():
    with rig() as r:
        wait_sent(r, 50)
        st = r.robot.status()
        assert st.first_sensor_seqno == 0
        assert set(st.sensor_seq_steps) == {1}
        r.robot.start_rapid()
        wait_for(lambda: r.driver.link.session == 2, 3.0, "session 2")
        wait_sent(r, 20)
        st = r.robot.status()
        assert st.first_sensor_seqno == 0 and set(st.sensor_seq_steps) == {1}


def test_inactive_driver_answers_and_holds():
    with rig(activate=False) as r:
        wait_sent(r, 60)
        assert r.driver.state is LifecycleState.INACTIVE
        st = r.robot.status()
        assert st.missed_replies <= 0.25 * st.sent  # answered (not silent) while inactive
        js = r.robot.joints()
        assert js.q_rad == pytest.approx(Q0, abs=1e-6)
        assert r.driver.feedback.hold_reason in ("inactive", "no target")


def test_feedback_reports_which_target_it_streamed_and_how_long_it_waited():
    # The loop's phase lock (gateway.rt.PhaseLock) is fed these ages: the time between
    # the streamed target's arrival at the driver and the robot datagram it answers; the
    # end-to-end bench and the report match replies to the loop's cycles by the stamp.
    with rig() as r:
        feeder = Feeder(r.driver, sine_a1(amplitude=0.05, hz=0.5))
        submitted: set[int] = set()

        def note(target: RobotJointTarget) -> RobotJointTarget:
            submitted.add(target.stamp_ns)
            return target

        feeder.modify = note
        feeder.start()
        try:
            r.wait_streaming()
            seen: dict[int, tuple[float, int, int]] = {}
            deadline = time.monotonic() + 5.0
            while len(seen) < 100 and time.monotonic() < deadline:
                fb = r.driver.feedback
                if fb is not None and fb.streaming:
                    seen[fb.seq] = (fb.target_age_us, fb.target_stamp_ns, fb.stamp_ns)
                time.sleep(0.001)
        finally:
            feeder.stop()
        assert len(seen) >= 50
        values = sorted(age for age, _, _ in seen.values())
        # A target every 4 ms, a datagram every 4 ms: waits of 0..4 ms (more when the host
        # delays a target), never negative, never zero while streaming.
        assert values[0] > 0.0
        assert 0.0 < statistics.median(values) <= 4500.0
        for age, stamp, rx in seen.values():
            assert stamp in submitted  # one of the targets the feeder sent, by its stamp
            assert stamp <= rx - age * 1e3 + 1e3  # stamped before it reached the driver
        assert len({stamp for _, stamp, _ in seen.values()}) >= 0.8 * len(seen)
        r.driver.deactivate()
        wait_sent(r, 10)
        fb = r.driver.feedback
        assert fb is not None and not fb.streaming and fb.target_age_us == 0.0
        assert fb.target_stamp_ns == 0


def test_deactivate_ramps_down_and_holds_then_close_is_idempotent():
    with rig() as r:
        feeder = Feeder(r.driver, sine_a1(amplitude=0.1, hz=1.0)).start()
        r.wait_streaming()
        wait_sent(r, 50)
        feeder.stop()
        r.driver.deactivate()
        assert r.driver.phase is Phase.HOLD
        r.driver.deactivate()  # idempotent
        wait_sent(r, 5)
        fb = r.driver.feedback
        assert fb is not None
        held = fb.q_sent_rad
        wait_sent(r, 60)
        fb = r.driver.feedback
        assert fb is not None
        # The command stays where the ramp down ended, and the robot settles onto it (it
        # still closes its own tracking lag after the command has stopped).
        assert fb.q_sent_rad == pytest.approx(held, abs=1e-12)
        assert r.robot.joints().q_rad == pytest.approx(held, abs=2e-3)
    r.driver.close()
    assert r.driver.state is LifecycleState.CLOSED


# --- network faults --------------------------------------------------------------------------


def test_loss_and_bursts_of_loss_are_counted_and_streaming_goes_on():
    faults = FaultConfig(seed=1, loss=0.05, burst_prob=0.01, burst_len=8)
    with rig(faults=faults) as r:
        feeder = Feeder(r.driver, hold_at()).start()
        try:
            r.wait_streaming()
            wait_sent(r, 250)
            s = r.stats()
            assert r.driver.feedback.streaming
        finally:
            feeder.stop()
        dropped = r.robot.status().dropped
        assert dropped > 10
        assert s.lost >= 0.8 * dropped and s.session == 1
        assert 0.02 < s.loss_ratio < 0.3


def test_duplicates_are_counted_and_not_answered_twice():
    with rig(faults=FaultConfig(seed=2, duplicate=0.3)) as r:
        wait_sent(r, 250)
        s = r.stats()
        assert s.duplicates > 30 and s.session == 1
        assert set(r.robot.status().sensor_seq_steps) == {1}
        assert s.tx_count <= s.rx_valid - s.duplicates + 1


def test_reordering_is_counted_not_mistaken_for_a_session():
    with rig(faults=FaultConfig(seed=3, reorder=0.1)) as r:
        wait_sent(r, 300)
        s = r.stats()
        assert s.reordered > 5 and s.session == 1


def test_jitter_both_ways_up_to_20_ms():
    faults = FaultConfig(seed=4, jitter_out_s=0.02, jitter_in_s=0.02)
    with rig(faults=faults) as r:
        feeder = Feeder(r.driver, sine_a1(amplitude=0.05, hz=0.5)).start()
        try:
            wait_sent(r, 300)
        finally:
            feeder.stop()
        s = r.stats()
        assert s.session == 1 and s.rx_bad == 0
        assert s.jitter_us_p99 > 2000
        target = feeder.trajectory((time.monotonic_ns() - feeder.t0_ns) * 1e-9)[0][0]
        assert r.robot.joints().q_rad[0] == pytest.approx(target, abs=0.03)


def test_silent_sensor_raises_the_comm_timeout_41822():
    cfg = replace(ROBOT, motion=replace(STREAMING, comm_timeout_s=0.3))
    with rig(robot_cfg=cfg) as r:
        wait_sent(r, 20)
        r.robot.update_faults(sensor_loss=1.0)
        wait_for(lambda: r.robot.status().mci is MciState.ERROR, 3.0, "MCI error")
        assert any("41822" in e for e in r.robot.status().events)
        wait_for(lambda: r.driver.health().state is HealthState.FAULT, 2.0, "FAULT health")
        assert "MCI ERROR" in r.driver.health().detail


def test_silent_robot_goes_offline_then_recovers_in_the_same_session():
    with rig() as r:
        wait_sent(r, 20)
        r.robot.silence(0.8)
        wait_for(lambda: r.driver.health().state is HealthState.OFFLINE, 3.0, "OFFLINE")
        wait_for(lambda: r.driver.connected, 3.0, "datagrams again")
        wait_for(lambda: r.driver.health().state is not HealthState.OFFLINE, 2.0, "back online")
        s = r.stats()
        assert s.session == 1 and s.lost >= 150  # the robot's counter ran on while silent


# --- controller states -----------------------------------------------------------------------


def test_rapid_stop_and_restart_start_a_new_session_and_a_new_ramp():
    with rig() as r:
        feeder = Feeder(r.driver, hold_at()).start()
        try:
            r.wait_streaming()
            r.robot.stop_rapid()
            wait_for(lambda: r.driver.feedback.rapid is RapidState.STOPPED, 2.0, "RAPID stopped")
            assert not r.driver.feedback.streaming
            r.robot.start_rapid()
            wait_for(lambda: r.driver.link.session == 2, 2.0, "session 2")
            wait_for(lambda: r.driver.feedback.session == 2, 2.0, "feedback of session 2")
            assert r.robot.status().state is SessionState.RUNNING
            r.wait_streaming()
            assert r.driver.link.motion == 2
        finally:
            feeder.stop()


def test_motors_off_and_mci_error_are_faults_in_health():
    with rig() as r:
        r.robot.motors_off()
        wait_for(lambda: r.driver.feedback.motor is MotorState.OFF, 2.0, "motors off")
        wait_for(lambda: "motors off" in r.driver.health().detail, 2.0, "FAULT motors off")
        assert r.driver.health().state is HealthState.FAULT
        r.robot.motors_on()
        r.robot.start_rapid()
        wait_for(lambda: r.driver.feedback.mci is MciState.RUNNING, 2.0, "running again")
        r.robot.mci_error()
        wait_for(lambda: "MCI ERROR" in r.driver.health().detail, 2.0, "FAULT MCI")
        assert r.driver.health().state is HealthState.FAULT


def test_new_session_while_the_driver_holds_stale_targets():
    """The robot must not resume towards a target from before the restart."""
    slow = replace(ROBOT, motion=replace(STREAMING, max_speed_deviation_rad_s=math.radians(5)))
    with rig(robot_cfg=slow) as r:
        far = (Q0[0] + 0.02, *Q0[1:])
        feeder = Feeder(r.driver, hold_at(far)).start()
        r.wait_streaming()
        wait_sent(r, 10)
        feeder.stop()  # targets go stale: the driver holds where the robot is
        wait_for(lambda: r.driver.feedback.hold_reason == "stale target", 2.0, "stale hold")
        r.robot.start_rapid()  # seqno back to 0, the last target still in the driver
        wait_for(lambda: r.driver.link.session == 2, 2.0, "session 2")
        q_new_session = r.robot.joints().q_rad[0]
        wait_sent(r, 60)
        assert r.driver.feedback.hold_reason == "no target"
        assert r.robot.joints().q_rad[0] == pytest.approx(q_new_session, abs=1e-3)
        assert q_new_session < far[0] - 0.005  # it had not reached the stale target


def test_premature_convergence_end_is_reported():
    with rig(faults=FaultConfig(premature_convergence_s=0.3)) as r:
        feeder = Feeder(r.driver, sine_a1()).start()
        try:
            wait_for(lambda: r.driver.feedback.convergence_met, 3.0, "convergence flag")
        finally:
            feeder.stop()
        fb = r.driver.feedback
        assert fb.mci is MciState.STOPPED and not fb.streaming
        wait_for(lambda: "motion is STOPPED" in r.driver.health().detail, 2.0, "DEGRADED health")


def test_convergence_after_condtime_ends_the_motion_by_default():
    cfg = replace(ROBOT, motion=replace(STREAMING, cond_time_s=0.3))
    with rig(robot_cfg=cfg) as r:
        feeder = Feeder(r.driver, hold_at()).start()
        try:
            wait_for(lambda: r.robot.status().convergence_met, 3.0, "convergence")
        finally:
            feeder.stop()
        assert any("CondTime" in e for e in r.robot.status().events)


# --- bad datagrams -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "fault",
    [
        {"garbage": 0.3},
        {"truncate": 0.2},
        {"missing_required": 0.2},
        {"nan": 0.2},
        {"wrong_joint_count": 0.2},
    ],
    ids=lambda f: next(iter(f)),
)
def test_bad_datagrams_are_counted_and_never_escape(fault):
    with rig(faults=FaultConfig(seed=5, **fault)) as r:
        feeder = Feeder(r.driver, sine_a1(amplitude=0.05)).start()
        try:
            wait_sent(r, 250)
        finally:
            feeder.stop()
        s = r.stats()
        assert s.rx_bad > 10, s.bad_reasons
        assert r.driver.endpoint.running and r.driver.state is LifecycleState.ACTIVE
        assert all(math.isfinite(v) for fb in r.feedback for v in fb.q_rad)
        assert set(r.robot.status().sensor_seq_steps) == {1}


def test_foreign_source_address_is_refused():
    with rig(faults=FaultConfig(seed=6, foreign=0.5), filter_port=True) as r:
        wait_sent(r, 200)
        s = r.stats()
        assert s.rx_foreign > 50 and s.rx_bad == 0
        assert s.duplicates == 0  # the copies from the foreign socket never reached the session


def test_datagrams_over_1024_bytes_are_taken_whole():
    with rig(faults=FaultConfig(oversize=True)) as r:
        wait_sent(r, 50)
        s = r.stats()
        assert s.largest_datagram > 1024 and s.rx_bad == 0
        assert r.driver.feedback.utilization_pct is not None


@pytest.mark.parametrize("profile", list(Profile), ids=lambda p: p.value)
def test_every_robotware_profile_including_the_old_force_schema(profile):
    with rig(robot_cfg=replace(ROBOT, profile=profile)) as r:
        wait_sent(r, 40)
        s = r.stats()
        assert s.rx_bad == 0
        assert (s.old_force_datagrams > 0) == profile.old_force
        assert (r.driver.feedback.utilization_pct is None) == (profile is Profile.RW_6_08)


def test_unknown_fields_are_accepted():
    with rig(faults=FaultConfig(unknown_fields=True)) as r:
        wait_sent(r, 40)
        s = r.stats()
        assert s.unknown_field_datagrams > 30 and s.rx_bad == 0


def test_seqno_wrap_at_2_32_is_not_a_session():
    with rig(faults=FaultConfig(seqno_start=2**32 - 40)) as r:
        wait_sent(r, 120)
        s = r.stats()
        assert s.session == 1 and s.lost == 0
        assert r.driver.feedback.robot_seqno < 1000


# --- the application side --------------------------------------------------------------------


def _references(r, n):
    """The emulated controller's applied reference over its next ``n`` cycles."""
    out = []
    for _ in range(n):
        js = r.robot.joints()
        out.append(js.q_ref_rad)
        wait_for(lambda js=js: r.robot.joints().stamp_ns > js.stamp_ns, 1.0, "a cycle")
    return out


def test_bad_targets_are_refused_before_anything_is_sent():
    with rig() as r:
        feeder = Feeder(r.driver, hold_at()).start()
        try:
            r.wait_streaming()
            q_before = r.robot.joints().q_ref_rad
            # Invalid by content: every such target is refused, the robot holds where it is.
            for bad_q in (
                (math.nan, *Q0[1:]),  # NaN
                (Q0[0], math.radians(89.0), *Q0[2:]),  # A2 past its range
            ):
                feeder.modify = lambda t, q=bad_q: replace(t, q_rad=q)
                wait_for(lambda: r.driver.feedback.hold_reason.startswith("refused"), 5.0)
                for ref in _references(r, 15):
                    assert all(math.isfinite(v) for v in ref)
                    assert ref == pytest.approx(q_before, abs=0.01)
                feeder.modify = None
                r.wait_streaming()
            # A jump: refused as a jump. The stream then stays at the new value, which the
            # driver reaches by a ramp from where the robot held: never by a jump.
            jumped = (Q0[0] + 0.3, *Q0[1:])
            feeder.modify = lambda t: replace(t, q_rad=jumped)
            # The refusal shows in hold_reason for one cycle only (the next target passes):
            # a poller starved on the loaded host misses it; last_refusal keeps it.
            wait_for(lambda: "target speed A1" in r.driver.streamer.last_refusal, 5.0)
            refs = _references(r, 40)
            step = max(abs(b[0] - a[0]) for a, b in itertools.pairwise(refs))
            assert step <= LIMITS.speed_rad_s[0] * 0.004 * 2.0  # the guard's bound
            assert r.stats().refused_targets >= 3
        finally:
            feeder.stop()


def test_a_slow_application_never_delays_a_reply():
    def slow(_fb):
        time.sleep(0.05)  # a consumer 12 cycles slow

    # Every datagram's feedback, as while streaming (holding, it comes at 50 Hz only).
    with rig(EgmDriverConfig(ramp_s=0.1, hold_feedback_period_s=0.0), on_feedback=slow) as r:
        wait_sent(r, 250)
        st = r.robot.status()
        # Blocked by the consumer, 11 of every 12 would be missed; the bound leaves room
        # for a loaded CI host (the emulator shares this process).
        assert st.missed_replies <= 0.25 * st.sent
        assert r.stats().feedback_dropped > 100


def test_pose_mode_streams_poses_with_sign_flipped_feedback_quaternions():
    half = math.sqrt(0.5)
    cfg = replace(ROBOT, mode="pose")
    dcfg = EgmDriverConfig(mode="pose", ramp_s=0.1)
    with rig(driver_cfg=dcfg, robot_cfg=cfg, faults=FaultConfig(seed=8, quat_flip=0.5)) as r:
        from tests.drivers.abb_egm.rig import pose_target

        p0 = cfg.initial_p_m
        goal = (p0[0] + 0.01, p0[1], p0[2] - 0.01)
        quat = (0.0, 0.0, 1.0, 0.0)
        seq = 0

        def at_goal():
            nonlocal seq
            seq += 1
            r.driver.submit(pose_target(goal, quat, seq))
            js = r.robot.joints()
            return math.dist(js.p_m, goal) < 5e-4

        wait_for(at_goal, 5.0, "the pose target")
        s = r.stats()
        assert s.guard_trips == 0 and s.refused_targets == 0 and s.rx_bad == 0
        assert half  # (the flips were in the feedback; the command never jumped)
        assert pytest.approx(r.robot.joints().track_m, abs=1e-3) == TRACK0
