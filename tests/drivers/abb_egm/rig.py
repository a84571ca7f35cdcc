"""Test rig: the real driver against the emulated controller over UDP on 127.0.0.1.

Ports are chosen by the OS. Waiting is always on a condition with a deadline,
never a sleep used as synchronisation.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

from drivers.abb_egm.driver import EgmDriver, EgmDriverConfig
from hilmsg.robot import RobotFeedback, RobotJointTarget, RobotPoseTarget, Verdict
from sim_backends.abb_robot.emulator import EmulatedRobot, RobotEmulatorConfig
from sim_backends.abb_robot.faults import FaultConfig
from sim_backends.abb_robot.model import MotionParams

# A controller set up for streaming (the RAPID side of docs/egm): fast, no convergence end.
STREAMING = MotionParams(
    max_speed_deviation_rad_s=math.radians(200.0),
    max_speed_deviation_mps=1.0,
    cond_time_s=1e6,
    ramp_in_s=0.1,
    comm_timeout_s=1.0,
)
Q0 = RobotEmulatorConfig().initial_joints_rad
TRACK0 = RobotEmulatorConfig().initial_track_m


def wait_for(pred: Callable[[], Any], timeout_s: float = 5.0, what: str = "condition") -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.002)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


Trajectory = Callable[[float], tuple[tuple[float, ...], float, tuple[float, ...], float]]


def hold_at(q: tuple[float, ...] = Q0, track: float = TRACK0) -> Trajectory:
    return lambda _t: (q, track, (0.0,) * 6, 0.0)


def sine_a1(amplitude: float = 0.1, hz: float = 0.5, q: tuple[float, ...] = Q0) -> Trajectory:
    w = 2 * math.pi * hz

    def at(t: float) -> tuple[tuple[float, ...], float, tuple[float, ...], float]:
        a = amplitude * math.sin(w * t)
        return (
            (q[0] + a, *q[1:]),
            TRACK0 + 0.5 * a,
            (amplitude * w * math.cos(w * t), 0.0, 0.0, 0.0, 0.0, 0.0),
            0.5 * amplitude * w * math.cos(w * t),
        )

    return at


class Feeder:
    """The loop's stand-in: one joint target every 4 ms (absolute deadlines) into the driver."""

    def __init__(self, driver: EgmDriver, trajectory: Trajectory, period_s: float = 0.004):
        self.driver = driver
        self.trajectory = trajectory
        self.period_ns = int(period_s * 1e9)
        self.t0_ns = time.monotonic_ns()
        self.seq = 0
        self.modify: Callable[[RobotJointTarget], RobotJointTarget | None] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="feeder", daemon=True)

    def start(self) -> Feeder:
        self._thread.start()
        return self

    def target_at(self, t_ns: int) -> RobotJointTarget:
        q, track, qd, track_v = self.trajectory((t_ns - self.t0_ns) * 1e-9)
        self.seq += 1
        return RobotJointTarget(t_ns, self.seq, q, track, qd, track_v, Verdict.REACHABLE, False)  # type: ignore[arg-type]

    def _run(self) -> None:
        next_ns = time.monotonic_ns()
        while not self._stop.is_set():
            target = self.target_at(next_ns)
            if self.modify is not None:
                target = self.modify(target)
            if target is not None:
                self.driver.submit(target)
            next_ns += self.period_ns
            delay = (next_ns - time.monotonic_ns()) * 1e-9
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_ns = time.monotonic_ns()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


@dataclass
class Rig:
    driver: EgmDriver
    robot: EmulatedRobot
    feedback: list[RobotFeedback]

    def stats(self) -> Any:
        s = self.driver.stats()
        assert s is not None
        return s

    def wait_streaming(self, timeout_s: float = 5.0) -> None:
        wait_for(
            lambda: self.driver.feedback is not None and self.driver.feedback.hold_reason == "",
            timeout_s,
            "the driver to stream",
        )


@contextmanager
def rig(
    driver_cfg: EgmDriverConfig | None = None,
    robot_cfg: RobotEmulatorConfig | None = None,
    faults: FaultConfig | None = None,
    filter_port: bool = False,
    activate: bool = True,
    on_feedback: Callable[[RobotFeedback], None] | None = None,
    fk: Any = None,
) -> Iterator[Rig]:
    robot_cfg = robot_cfg or RobotEmulatorConfig(motion=STREAMING)
    bind_port = free_udp_port() if filter_port else 0
    dcfg = replace(
        driver_cfg or EgmDriverConfig(ramp_s=0.1),
        port=0,
        controller_port=bind_port,
        health_period_s=0.1,
    )
    got: list[RobotFeedback] = []

    def collect(fb: RobotFeedback) -> None:
        got.append(fb)
        if on_feedback is not None:
            on_feedback(fb)

    driver = EgmDriver(dcfg, on_feedback=collect)
    driver.configure()
    if activate:
        driver.activate()
    robot = EmulatedRobot(
        replace(robot_cfg, sensor_port=driver.address[1], bind_port=bind_port), faults, fk=fk
    )
    try:
        robot.start()
        wait_for(lambda: driver.feedback is not None, 3.0, "the first robot datagram")
        yield Rig(driver, robot, got)
    finally:
        driver.close()  # first: its ramp down needs the robot's datagrams
        robot.close()
        assert driver.endpoint.error is None, driver.endpoint.error
        assert robot.error is None, robot.error


def pose_target(
    p: tuple[float, float, float], quat: tuple[float, ...], seq: int
) -> RobotPoseTarget:
    return RobotPoseTarget(time.monotonic_ns(), seq, p, quat, TRACK0, False)  # type: ignore[arg-type]
