"""The emulated controller over UDP on 127.0.0.1, driven by clients other than our driver."""

import math
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import time
from dataclasses import replace

import pytest
from abb_robot_client.egm import EGM

from drivers.abb_egm.codec import EgmCodec
from hilmsg.errors import ConfigError
from hilmsg.lifecycle import LifecycleState
from hilmsg.robot import MciState
from sim_backends.abb_robot.emulator import EmulatedRobot, RobotEmulatorConfig, SessionState
from sim_backends.abb_robot.faults import FaultConfig
from tests.drivers.abb_egm.rig import STREAMING, wait_for
from tests.procs import reap

pytestmark = pytest.mark.integration


class LoopbackEGM(EGM):
    """abb-robot-client's EGM client, bound to 127.0.0.1 instead of every interface.

    Its constructor binds ("", port); everything else is the class as a user has it.
    """

    def __init__(self) -> None:
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind(("127.0.0.1", 0))
        self.send_sequence_number = 0
        self.egm_addr = None
        self.count = 0


class PlainSensor:
    """A minimal sensor written from the protocol alone: answer each EgmRobot with a target."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.5)
        self.codec = EgmCodec()
        self.seq = 0
        self.arrivals = []

    @property
    def port(self):
        return self.sock.getsockname()[1]

    def serve(self, n, joints_rad, track_m=1.0):
        last = None
        for _ in range(n):
            data, addr = self.sock.recvfrom(65536)
            self.arrivals.append(time.monotonic_ns())
            last = self.codec.decode_robot(data)
            reply = self.codec.encode_sensor_joints(self.seq, 0, joints_rad, (track_m,))
            self.seq += 1
            self.sock.sendto(reply, addr)
        return last

    def close(self):
        self.sock.close()


@pytest.mark.parametrize("read_at_cycle", [False, True], ids=["wake", "read-at-cycle"])
def test_a_plain_protocol_client_moves_the_robot(read_at_cycle):
    sensor = PlainSensor()
    cfg = RobotEmulatorConfig(
        sensor_port=sensor.port, motion=STREAMING, read_at_cycle=read_at_cycle
    )
    target = (0.1, 0.05, -0.05, 0.0, 0.6, 0.2)
    with EmulatedRobot(cfg) as robot:
        first = sensor.serve(1, target)
        assert first.seqno == 0 and first.mci is MciState.RUNNING
        sensor.serve(500, target, 1.2)
        js = robot.joints()
        assert js.q_rad == pytest.approx(target, abs=2e-3)
        assert js.track_m == pytest.approx(1.2, abs=2e-3)
        st = robot.status()
        assert st.session == 1 and st.state is SessionState.RUNNING
        assert set(st.sensor_seq_steps) == {1}
    assert robot.state is LifecycleState.CLOSED
    sensor.close()


@pytest.mark.parametrize("read_at_cycle", [False, True], ids=["wake", "read-at-cycle"])
def test_abb_robot_client_drives_the_emulator(read_at_cycle):
    """A third-party sensor-side client, in the plain loop a Python user writes."""
    egm = LoopbackEGM()
    port = egm.socket.getsockname()[1]
    cfg = RobotEmulatorConfig(sensor_port=port, motion=STREAMING, read_at_cycle=read_at_cycle)
    goal_deg = [5.0, 10.0, -5.0, 0.0, 35.0, 0.0]
    with EmulatedRobot(cfg) as robot:
        n = 0
        while n < 400:
            ok, state = egm.receive_from_robot(timeout=1.0)
            assert ok
            assert state.rapid_running and state.motors_on
            egm.send_to_robot(goal_deg, external_joints=[1100.0])
            n += 1
        js = robot.joints()
        assert [math.degrees(v) for v in js.q_rad] == pytest.approx(goal_deg, abs=0.1)
        assert js.track_m == pytest.approx(1.1, abs=1e-3)
        # That client counts its header +2 per message (egm.md): the emulator sees it.
        assert set(robot.status().sensor_seq_steps) == {2}
    egm.close()


@pytest.mark.parametrize("read_at_cycle", [False, True], ids=["wake", "read-at-cycle"])
def test_abb_defaults_make_a_streaming_client_far_too_slow_and_stop_after_condtime(
    read_at_cycle,
):
    """ABB's \\MaxSpeedDeviation 1 °/s and \\CondTime 1 s, reproduced (docs/egm troubleshooting)."""
    sensor = PlainSensor()
    # every default is ABB's
    cfg = RobotEmulatorConfig(sensor_port=sensor.port, read_at_cycle=read_at_cycle)
    start = RobotEmulatorConfig().initial_joints_rad
    target = (start[0] + 0.2, *start[1:])
    try:  # the socket is closed whatever the outcome (a leak would fail a later test)
        with EmulatedRobot(cfg) as robot:
            sensor.serve(250, target)  # one second
            moved = robot.joints().q_rad[0] - start[0]
            assert 0.0 < moved <= math.radians(1.0) * 1.01
            # Hold a still target: converged after CondTime, the motion ends.
            here = robot.joints().q_rad
            sensor.serve(350, here)
            st = robot.status()
            assert st.mci is MciState.STOPPED and st.convergence_met
    finally:
        sensor.close()


@pytest.mark.parametrize("read_at_cycle", [False, True], ids=["wake", "read-at-cycle"])
def test_comm_timeout_raises_41822(read_at_cycle):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))  # a sensor that never answers
    cfg = RobotEmulatorConfig(
        sensor_port=sock.getsockname()[1],
        motion=replace(STREAMING, comm_timeout_s=0.2),
        read_at_cycle=read_at_cycle,
    )
    with EmulatedRobot(cfg) as robot:
        wait_for(lambda: robot.status().mci is MciState.ERROR, 3.0, "MCI error")
        assert any("41822" in e for e in robot.status().events)
        assert robot.status().missed_replies > 10
    sock.close()


def test_read_at_cycle_counts_and_times_every_reply_as_when_woken():
    """Read at the cycle, each reply still counts against the datagram it answered, with
    its arrival time (kernel stamp): none missed, latencies of a prompt sensor, ≥ 0."""
    sensor = PlainSensor()
    cfg = RobotEmulatorConfig(sensor_port=sensor.port, motion=STREAMING, read_at_cycle=True)
    try:
        with EmulatedRobot(cfg) as robot:
            sensor.serve(20, cfg.initial_joints_rad)
            before = robot.status()
            sensor.serve(300, cfg.initial_joints_rad)
            after = robot.status()
            lat = robot.reply_latencies_ns()
    finally:
        sensor.close()
    # A sensor thread of this (ordinary) process may be late under load: a late reply is a
    # miss in either mode; what reading at the cycle must not change is that each reply is
    # matched and timed from its own arrival.
    answered = after.replies - before.replies
    missed = after.missed_replies - before.missed_replies
    assert answered + missed >= 299 and missed < answered / 5
    assert len(lat) == after.replies
    assert min(lat) >= 0 and statistics.median(lat) < 2_000_000


def test_sample_rate_multiplies_the_cycle():
    sensor = PlainSensor()
    cfg = RobotEmulatorConfig(sensor_port=sensor.port, sample_rate=2, motion=STREAMING)
    with EmulatedRobot(cfg):
        sensor.serve(60, cfg.initial_joints_rad)
    periods = [b - a for a, b in zip(sensor.arrivals[10:], sensor.arrivals[11:], strict=False)]
    assert statistics.median(periods) == pytest.approx(8e6, rel=0.1)
    sensor.close()


@pytest.mark.parametrize("read_at_cycle", [False, True], ids=["wake", "read-at-cycle"])
def test_seqno_restarts_per_session(read_at_cycle):
    sensor = PlainSensor()
    cfg = RobotEmulatorConfig(
        sensor_port=sensor.port, motion=STREAMING, read_at_cycle=read_at_cycle
    )
    with EmulatedRobot(cfg) as robot:
        assert sensor.serve(20, cfg.initial_joints_rad).seqno == 19
        robot.start_rapid()
        seqnos = [sensor.serve(1, cfg.initial_joints_rad).seqno for _ in range(10)]
        assert 0 in seqnos and robot.status().session == 2
    sensor.close()


def test_configuration_and_faults_are_validated():
    with pytest.raises(ConfigError):
        RobotEmulatorConfig(sensor_host="robot.local")
    with pytest.raises(ConfigError):
        RobotEmulatorConfig(sample_rate=0)
    with pytest.raises(ConfigError, match="probability"):
        FaultConfig(loss=2.0)
    f = FaultConfig.parse(["loss=0.1", "burst-len=5", "oversize=true", "seqno_start=0xfffffff0"])
    assert (f.loss, f.burst_len, f.oversize, f.seqno_start) == (0.1, 5, True, 0xFFFFFFF0)
    assert FaultConfig.parse(["premature_convergence_s=none"]).premature_convergence_s is None
    with pytest.raises(ConfigError, match="NAME=VALUE"):
        FaultConfig.parse(["nonsense=1"])
    robot = EmulatedRobot(RobotEmulatorConfig())
    with pytest.raises(ConfigError):
        robot.activate()
    robot.deactivate()  # never raises
    robot.close()


def test_the_cli_runs_and_stops_on_sigint():
    sensor = PlainSensor()
    cmd = [
        sys.executable, "-m", "gateway.cli", "emulate", "robot", "--sensor-port", str(sensor.port),
        "--status-s", "0", "--fault", "seed=3", "--max-speed-deviation-deg-s", "50",
        "--log-level", "WARNING",
    ]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"}
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert re.search(r"udp 127\.0\.0\.1:\d+ → sensor 127\.0\.0\.1:\d+", line), line
        sensor.sock.settimeout(10.0)
        assert sensor.serve(50, RobotEmulatorConfig().initial_joints_rad).seqno == 49
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10.0) == 0
        rest = proc.stdout.read()
        assert "RAPID started" in rest
    finally:
        reap(proc)
        sensor.close()


def test_a_reply_read_after_the_next_send_counts_for_the_datagram_it_answered():
    """Read at the cycle, a reply that came in just before the next datagram left (its
    kernel stamp says so) is the previous datagram's reply, as if taken in then."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    robot = EmulatedRobot(RobotEmulatorConfig(sensor_port=sink.getsockname()[1]))
    robot.configure()
    try:
        robot._do_start_rapid(robot.clock())
        reply = EgmCodec(linear_external=(True,)).encode_sensor_joints(
            1, 0, robot.config.initial_joints_rad, (1.0,)
        )
        robot._cycle(robot.clock())
        robot._transmit(robot._sends.pop())
        first = robot._last_send_ns
        answered_at = robot.clock()
        time.sleep(0.002)
        robot._cycle(robot.clock())
        robot._transmit(robot._sends.pop())  # no reply read yet: counted missed
        assert robot._counts["missed"] == 1
        robot._on_sensor(reply, answered_at)  # read now, in before the second send
        assert robot._counts["missed"] == 0 and robot._counts["replies"] == 1
        assert robot.reply_latencies_ns() == [answered_at - first]
        assert robot._awaiting  # the second datagram still waits for its own
        robot._on_sensor(reply, robot.clock())
        assert robot._counts["replies"] == 2 and not robot._awaiting
    finally:
        robot.close()
        sink.close()
