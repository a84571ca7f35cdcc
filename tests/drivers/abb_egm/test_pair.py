"""The track as its own EGM session: two sessions (ROB_1's task, the track's task), one motion.

The real driver pair (:class:`drivers.abb_egm.pair.EgmPair`) against two emulated
controller sessions over UDP on 127.0.0.1, each with its own socket, seqno and timing;
faults on one session while the other runs. Assertions on states, positions and the
controller's own audit of every command it received, never on a worst-case time.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace

import pytest

from drivers.abb_egm.codec import EgmCodec
from drivers.abb_egm.driver import EgmDriverConfig
from drivers.abb_egm.limits import JointLimits
from drivers.abb_egm.pair import EgmPair, track_session_config
from drivers.abb_egm.streamer import Phase
from hilmsg.errors import ConfigError
from hilmsg.health import HealthState
from hilmsg.robot import MciState, RobotFeedback
from sim_backends.abb_robot.emulator import EmulatedRobot, RobotEmulatorConfig
from tests.drivers.abb_egm.rig import Q0, STREAMING, TRACK0, Feeder, hold_at, sine_a1, wait_for

pytestmark = pytest.mark.integration

LIMITS = JointLimits()


@dataclass
class PairRig:
    pair: EgmPair
    robot: EmulatedRobot  # ROB_1's task: A1..A6
    track: EmulatedRobot  # the track's task: externalJoints[0]
    feedback: list[RobotFeedback]

    def wait_streaming(self, timeout_s: float = 5.0) -> None:
        try:
            wait_for(
                lambda: (
                    (fb := self.pair.feedback) is not None and fb.hold_reason == "" and fb.streaming
                ),
                timeout_s,
                "both sessions to stream",
            )
        except AssertionError as exc:
            fb = self.pair.feedback
            raise AssertionError(
                f"{exc}: feedback {fb and (fb.streaming, fb.hold_reason)}, track "
                f"{self.pair.track.track_state}, robot {self.robot.status().mci.name}, "
                f"track {self.track.status().mci.name} {self.track.status().events[-3:]}"
            ) from None

    def wait_reason(self, text: str, timeout_s: float = 3.0) -> RobotFeedback:
        def held() -> RobotFeedback | None:
            fb = self.pair.feedback
            return fb if fb is not None and text in fb.hold_reason else None

        got: RobotFeedback = wait_for(held, timeout_s, f"a hold reason with {text!r}")
        return got


@contextmanager
def pair_rig(activate: bool = True) -> Iterator[PairRig]:
    robot_cfg = replace(EgmDriverConfig(ramp_s=0.1), port=0, has_track=False, health_period_s=0.1)
    got: list[RobotFeedback] = []
    pair = EgmPair(robot_cfg, track_session_config(robot_cfg, 0), on_feedback=got.append)
    pair.configure()
    if activate:
        pair.activate()
    audit = JointLimits()
    robot = EmulatedRobot(
        RobotEmulatorConfig(
            motion=STREAMING, sensor_port=pair.address[1], has_track=False, audit_limits=audit
        )
    )
    track = EmulatedRobot(
        RobotEmulatorConfig(
            motion=STREAMING,
            sensor_port=pair.track_address[1],
            track_only=True,
            name="track",
            audit_limits=audit,
        )
    )
    try:
        robot.start()
        track.start()
        wait_for(lambda: pair.feedback is not None, 3.0, "the first robot datagram")
        wait_for(lambda: pair.track.track_state is not None, 3.0, "the first track datagram")
        yield PairRig(pair, robot, track, got)
    finally:
        pair.close()
        robot.close()
        track.close()
        assert pair.error is None, pair.error
        assert robot.error is None and track.error is None
        for emu in (robot, track):
            assert emu.audit is not None and emu.audit.violations == 0, emu.audit.last_violation


def test_each_session_carries_its_own_axes_and_both_follow_one_target_stream():
    with pair_rig() as r:
        feeder = Feeder(r.pair, sine_a1(amplitude=0.1, hz=0.5)).start()  # type: ignore[arg-type]
        try:
            r.wait_streaming()
            wait_for(lambda: r.robot.status().sent > 300, 5.0, "300 robot datagrams")
            r.wait_streaming()  # (a loaded host may have held both for a moment meanwhile)
            fb = r.pair.feedback
            js, jt = r.robot.joints(), r.track.joints()
        finally:
            feeder.stop()
        # The arm follows A1's sine, the track its own; neither session moved the other's axes.
        assert abs(js.q_rad[0] - Q0[0]) > 1e-3 or abs(js.qd_rad_s[0]) > 1e-3
        assert js.track_m == pytest.approx(RobotEmulatorConfig().initial_track_m, abs=1e-12)
        assert jt.q_rad == pytest.approx(Q0, abs=1e-12)
        assert jt.track_m == pytest.approx(TRACK0, abs=0.06)
        # One feedback: the arm's joints and the track's position, both streaming.
        assert fb is not None and fb.streaming and fb.hold_reason == ""
        assert fb.track_m == pytest.approx(jt.track_m, abs=0.01)
        assert fb.q_rad == pytest.approx(js.q_rad, abs=0.01)
        # Each session its own seqno from 0 and its own sensor seqno stream, step 1.
        for emu in (r.robot, r.track):
            st = emu.status()
            assert st.session == 1 and st.mci is MciState.RUNNING
            assert set(st.sensor_seq_steps) == {1}
            assert emu.audit is not None and emu.audit.commands > 100


def test_the_wire_of_each_session():
    """ROB_1's replies carry six joints and no external axis; the track's one external axis
    in mm and no joints (what each task's EGMActJoint expects)."""
    robot_cfg = replace(EgmDriverConfig(), has_track=False)
    pair = EgmPair(robot_cfg, track_session_config(robot_cfg, 0))
    q = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
    x = (*q, 1.25)
    xd = (0.0,) * 6 + (0.5,)
    codec = EgmCodec(linear_external=(True,))
    head = codec.sensor_header(0, 0)
    robot_body = codec.decode_sensor(head + pair.robot._joint_body(codec, x, xd))
    track_body = codec.decode_sensor(head + pair.track._joint_body(codec, x, xd))
    assert robot_body.planned is not None and track_body.planned is not None
    assert robot_body.planned.joints_rad == pytest.approx(q)
    assert not robot_body.planned.external
    assert not track_body.planned.joints_rad
    assert track_body.planned.external == pytest.approx((1.25,))
    assert track_body.speed_external == pytest.approx((0.5,))


def test_a_stalled_track_session_holds_the_robot_and_both_ramp_in_together():
    with pair_rig() as r:
        feeder = Feeder(r.pair, sine_a1(amplitude=0.1, hz=0.5)).start()  # type: ignore[arg-type]
        try:
            r.wait_streaming()
            r.track.silence(0.7)  # the track task's datagrams stop (< CommTimeout); ROB_1's go on
            fb = r.wait_reason("track session silent")
            assert not fb.streaming
            wait_for(lambda: r.pair.robot.phase is Phase.HOLD, 0.5, "the robot's hold")
            # The arm comes to rest (its ramp out, then the controller's own lag) while the
            # track's session is still silent.
            wait_for(
                lambda: max(map(abs, r.robot.joints().qd_rad_s)) < 0.01, 0.6, "the arm at rest"
            )
            assert "track session silent" in r.pair.robot._cmd.reason  # type: ignore[union-attr]
            # The track is back: both ramp in and stream again.
            r.wait_streaming(timeout_s=5.0)
            assert r.pair.track.phase in (Phase.RAMP_IN, Phase.STREAM)
        finally:
            feeder.stop()


def test_a_track_task_that_stops_holds_the_robot_until_it_runs_again():
    with pair_rig() as r:
        feeder = Feeder(r.pair, hold_at()).start()  # type: ignore[arg-type]
        try:
            r.wait_streaming()
            r.track.stop_rapid()
            r.wait_reason("track session: motion")
            wait_for(lambda: r.pair.robot.phase is Phase.HOLD, 2.0, "the robot's hold")
            wait_for(
                lambda: "track session" in r.pair.health().detail, 2.0, "the track in the health"
            )
            assert r.pair.health().state is not HealthState.OK
            r.track.start_rapid()
            r.wait_streaming(timeout_s=5.0)
            assert r.track.status().session == 2  # a new session of the track's task
            assert r.robot.status().session == 1  # ROB_1's ran throughout
        finally:
            feeder.stop()


def test_a_robot_session_restart_holds_the_track():
    with pair_rig() as r:
        feeder = Feeder(r.pair, hold_at()).start()  # type: ignore[arg-type]
        try:
            r.wait_streaming()
            r.robot.stop_rapid()
            wait_for(
                lambda: (
                    "robot session" in r.pair.track._cmd.reason  # type: ignore[union-attr]
                    and r.pair.track.phase is Phase.HOLD
                ),
                3.0,
                "the track's hold for the robot session",
            )
            r.robot.start_rapid()
            r.wait_streaming(timeout_s=5.0)
            assert r.robot.status().session == 2 and r.track.status().session == 1
        finally:
            feeder.stop()


def test_a_target_one_session_refuses_holds_both():
    """A track position beyond the travel: the track's session refuses it, the robot holds."""
    with pair_rig() as r:
        feeder = Feeder(r.pair, hold_at()).start()  # type: ignore[arg-type]
        try:
            r.wait_streaming()
            feeder.trajectory = hold_at(track=LIMITS.track_max_m + 0.5)
            fb = r.wait_reason("track session: refused")
            assert not fb.streaming
            wait_for(lambda: r.pair.robot.phase is Phase.HOLD, 2.0, "the robot's hold")
            assert r.track.joints().track_m <= LIMITS.track_max_m
            feeder.trajectory = hold_at()
            r.wait_streaming(timeout_s=5.0)
        finally:
            feeder.stop()


def test_neither_session_streams_before_both_run():
    robot_cfg = replace(EgmDriverConfig(ramp_s=0.1), port=0, has_track=False)
    pair = EgmPair(robot_cfg, track_session_config(robot_cfg, 0))
    pair.configure()
    pair.activate()
    robot = EmulatedRobot(
        RobotEmulatorConfig(motion=STREAMING, sensor_port=pair.address[1], has_track=False)
    )
    feeder = Feeder(pair, hold_at()).start()  # type: ignore[arg-type]
    try:
        robot.start()  # the track task is not running
        fb = wait_for(lambda: pair.feedback, 3.0, "the first robot datagram")
        wait_for(
            lambda: (f := pair.feedback) is not None and "track session" in f.hold_reason,
            2.0,
            "the robot to hold for the track",
        )
        assert pair.robot.phase is Phase.HOLD and not fb.streaming
        assert pair.health().state is not HealthState.OK
    finally:
        feeder.stop()
        pair.close()
        robot.close()


def test_pair_configuration_errors():
    robot_cfg = EgmDriverConfig()  # carries the track itself
    with pytest.raises(ConfigError, match="carries no track"):
        EgmPair(robot_cfg, track_session_config(robot_cfg, 6511))
    robot_cfg = replace(robot_cfg, has_track=False)
    with pytest.raises(ConfigError, match="own"):
        EgmPair(robot_cfg, track_session_config(robot_cfg, robot_cfg.port))
    with pytest.raises(ConfigError, match="track-only"):
        EgmDriverConfig(track_only=True, mode="pose")


def test_abb_robot_client_per_session_drives_the_emulated_pair():
    """A third-party sensor-side client (abb_robot_client) on each session's port, in the
    plain loop a Python user writes: ROB_1's session takes six joints, the track's task one
    external axis in mm."""
    from tests.sim_backends.abb_robot.test_emulator import LoopbackEGM

    arm, rail = LoopbackEGM(), LoopbackEGM()
    robot = EmulatedRobot(
        RobotEmulatorConfig(
            motion=STREAMING, sensor_port=arm.socket.getsockname()[1], has_track=False
        )
    )
    track = EmulatedRobot(
        RobotEmulatorConfig(
            motion=STREAMING,
            sensor_port=rail.socket.getsockname()[1],
            track_only=True,
            name="track",
        )
    )
    goal_deg = [5.0, 10.0, -5.0, 0.0, 35.0, 0.0]
    try:
        with robot, track:
            for _ in range(400):
                ok, state = arm.receive_from_robot(timeout=1.0)
                assert ok and state.rapid_running
                arm.send_to_robot(goal_deg)
                ok, state = rail.receive_from_robot(timeout=1.0)
                assert ok and state.rapid_running
                assert len(state.external_axes) == 1
                rail.send_to_robot([], external_joints=[1300.0])
            js, jt = robot.joints(), track.joints()
        assert [math.degrees(v) for v in js.q_rad] == pytest.approx(goal_deg, abs=0.1)
        assert jt.track_m == pytest.approx(1.3, abs=1e-3)
        assert jt.q_rad == pytest.approx(RobotEmulatorConfig().initial_joints_rad, abs=1e-12)
    finally:
        arm.close()
        rail.close()


def test_stale_targets_stop_both_sessions_within_their_limits_and_both_ramp_back():
    """The loop stops publishing: each session stops its own axes within its limits and
    holds (the controller's audit of each session: no command beyond a limit)."""
    with pair_rig() as r:
        feeder = Feeder(r.pair, sine_a1(amplitude=0.1, hz=0.5)).start()  # type: ignore[arg-type]
        r.wait_streaming()
        feeder.stop()
        wait_for(
            lambda: r.pair.robot.phase is Phase.HOLD and r.pair.track.phase is Phase.HOLD,
            2.0,
            "both sessions holding",
        )
        fb = r.wait_reason("stale target")
        assert not fb.streaming
        assert r.pair.robot.streamer.stale_holds >= 1 and r.pair.track.streamer.stale_holds >= 1
        feeder = Feeder(r.pair, sine_a1(amplitude=0.1, hz=0.5)).start()  # type: ignore[arg-type]
        try:
            r.wait_streaming()
        finally:
            feeder.stop()


def _endpoint_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "egm-endpoint" and t.is_alive()]


def test_one_thread_answers_both_sessions_and_lets_go_of_both_on_close():
    before = len(_endpoint_threads())
    with pair_rig() as r:
        assert r.pair.one_thread
        assert len(_endpoint_threads()) == before + 1
        feeder = Feeder(r.pair, sine_a1(amplitude=0.1, hz=0.5)).start()  # type: ignore[arg-type]
        try:
            r.wait_streaming()
            tx = (r.pair.robot.endpoint.tx_count, r.pair.track.endpoint.tx_count)
            wait_for(
                lambda: (
                    r.pair.robot.endpoint.tx_count > tx[0] + 100
                    and r.pair.track.endpoint.tx_count > tx[1] + 100
                ),
                3.0,
                "replies on both sessions",
            )
        finally:
            feeder.stop()
    wait_for(lambda: len(_endpoint_threads()) == before, 3.0, "the endpoint thread to end")
    assert r.pair.robot.endpoint.address and not r.pair.track.endpoint.running


def test_a_spinning_session_keeps_its_own_thread():
    robot_cfg = replace(EgmDriverConfig(), port=0, has_track=False, spin_s=0.0005)
    pair = EgmPair(robot_cfg, track_session_config(robot_cfg, 0))
    assert not pair.one_thread
    before = len(_endpoint_threads())
    pair.configure()
    try:
        assert len(_endpoint_threads()) == before + 2
    finally:
        pair.close()
    with pytest.raises(ConfigError, match="neither spinning"):
        e = pair.robot.endpoint
        e.serve_with(e)
