"""The driver on the bus: targets in, feedback and health out, liveliness; the CLI on Zenoh."""

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace

import pytest

from drivers.abb_egm.driver import EgmDriverConfig
from drivers.abb_egm.node import EgmNode
from hilmsg.bus import InMemoryBus
from hilmsg.health import DeviceHealth
from hilmsg.keys import Keys
from hilmsg.robot import RobotFeedback, RobotJointTarget, Verdict
from sim_backends.abb_robot.emulator import EmulatedRobot, RobotEmulatorConfig
from tests.drivers.abb_egm.rig import Q0, STREAMING, TRACK0, wait_for
from tests.procs import reap

pytestmark = pytest.mark.integration
KEYS = Keys("egmtest")


def target(seq):
    return RobotJointTarget(
        time.monotonic_ns(), seq, Q0, TRACK0, (0.0,) * 6, 0.0, Verdict.REACHABLE, False
    )


def test_node_on_the_in_memory_bus():
    bus = InMemoryBus()
    alive = {}
    bus.watch_alive(KEYS.alive_all, alive.__setitem__)
    feedback = bus.latest(KEYS.robot_feedback, RobotFeedback)
    health = bus.latest(KEYS.health("robot"), DeviceHealth)
    pub = bus.publisher(KEYS.robot_joint_targets, RobotJointTarget)
    node = EgmNode(bus, replace(EgmDriverConfig(), port=0, ramp_s=0.05, health_period_s=0.1), KEYS)
    node.start()
    robot = EmulatedRobot(RobotEmulatorConfig(sensor_port=node.driver.address[1], motion=STREAMING))
    try:
        assert alive == {KEYS.alive("egm"): True}
        robot.start()
        seq = 0

        def streaming():
            nonlocal seq
            seq += 1
            pub.put(target(seq))
            fb = feedback.message
            return fb is not None and fb.streaming

        wait_for(streaming, 3.0, "streaming feedback on the bus")
        wait_for(lambda: health.message is not None, 2.0, "health on the bus")
        assert health.message.device == "robot" and health.message.rx_count > 0
        bus.deliver(KEYS.robot_joint_targets, b"not a target")
        wait_for(lambda: node.driver.target_decode_errors == 1, 2.0, "a counted bad target")
        wait_for(streaming, 3.0, "streaming on after the bad bytes")
    finally:
        node.close()
        robot.close()
        bus.close()
    assert alive[KEYS.alive("egm")] is False


def test_the_node_publishes_feedback_from_the_endpoint_thread_itself():
    # A Zenoh put drops rather than waits: the node hands feedback to the bus right after
    # each reply, on the endpoint thread, without a dispatcher thread's wake-up each cycle.
    bus = InMemoryBus()
    seen: list[str] = []
    bus.subscribe(KEYS.robot_feedback, RobotFeedback, lambda _m, _t: seen.append(
        threading.current_thread().name))  # fmt: skip
    node = EgmNode(bus, replace(EgmDriverConfig(), port=0, health_period_s=0.1), KEYS)
    node.start()
    robot = EmulatedRobot(RobotEmulatorConfig(sensor_port=node.driver.address[1], motion=STREAMING))
    try:
        robot.start()
        wait_for(lambda: len(seen) >= 5, 3.0, "feedback on the bus")
        assert set(seen) == {"egm-endpoint"}
        assert "egm-feedback" not in {t.name for t in threading.enumerate()}
        assert node.driver.stats().feedback_dropped == 0
    finally:
        node.close()
        robot.close()
        bus.close()


def _free_tcp_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_cli_streams_over_zenoh_and_stops_on_sigterm():
    from hilmsg.bus import BusConfig, ZenohBus

    zport = _free_tcp_port()
    bus = ZenohBus(BusConfig(listen=(f"tcp/127.0.0.1:{zport}",)))
    alive = {}
    seen = threading.Event()
    gone = threading.Event()

    def on_alive(key, up):
        alive[key] = up
        (seen if up else gone).set()

    bus.watch_alive(KEYS.alive_all, on_alive)
    feedback = bus.latest(KEYS.robot_feedback, RobotFeedback)
    pub = bus.publisher(KEYS.robot_joint_targets, RobotJointTarget)
    cmd = [
        sys.executable, "-m", "gateway.cli", "driver", "egm", "--port", "0",
        "--cell", KEYS.cell, "--zenoh-connect", f"tcp/127.0.0.1:{zport}", "--ramp-s", "0.05",
        "--log-level", "WARNING",
    ]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"}
    )
    robot = None
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        m = re.search(r"udp 127\.0\.0\.1:(\d+)", line)
        assert m, line
        robot = EmulatedRobot(RobotEmulatorConfig(sensor_port=int(m.group(1)), motion=STREAMING))
        robot.start()
        assert seen.wait(10.0), "no liveliness token"
        seq = 0

        def streaming():
            nonlocal seq
            seq += 1
            pub.put(target(seq))
            fb = feedback.message
            return fb is not None and fb.streaming

        wait_for(streaming, 10.0, "streaming feedback over Zenoh")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10.0) == 0
        assert gone.wait(5.0), "the token outlived the process"
    finally:
        if robot is not None:
            robot.close()
        reap(proc)
        bus.close()
