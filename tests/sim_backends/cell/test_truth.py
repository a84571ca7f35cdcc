"""The cell's physical truth: the compiled head kinematics against Pinocchio, the deck, the log."""

import logging
import math
import random
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from gateway.cell import build_geometry
from gateway.config import load_cell
from sim_backends.abb_robot.emulator import JointState
from sim_backends.cell.cli import DeviceMonitor
from sim_backends.cell.emulator import RobotHeadTruth, quat_from_matrix
from sim_backends.stewart.emulator import StewartEmulator

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@pytest.fixture(scope="module")
def geom():
    return build_geometry(load_cell(None))


class ReferenceTruth:
    """The head truth as it was computed before the kernel: Pinocchio, numpy, step by step."""

    def __init__(self, robot, joints, tau=0.01, origin_ns=None):
        self.robot, self.joints, self.tau, self.origin_ns = robot, joints, tau, origin_ns
        self.last = None
        self.qdd = np.zeros(robot.nq)

    def coords(self, js):
        r = self.robot
        return r.join(js.q_rad, js.track_m), r.join(js.qd_rad_s, js.track_speed_mps)

    def sample(self, t_s):
        js = self.joints()
        q, qd = self.coords(js)
        last = self.last
        if last is not None and js.stamp_ns > last.stamp_ns:
            dt = (js.stamp_ns - last.stamp_ns) * 1e-9
            _, qd_prev = self.coords(last)
            raw = (qd - qd_prev) / dt
            k = dt / (self.tau + dt)
            self.qdd += k * (raw - self.qdd)
        if last is None or js.stamp_ns != last.stamp_ns:
            self.last = js
        if self.origin_ns is not None:
            ahead = (self.origin_ns() + round(t_s * 1e9) - js.stamp_ns) * 1e-9
            h = min(max(ahead, 0.0), 0.012)
            if h > 0.0:
                q = q + qd * h + 0.5 * self.qdd * h * h
                qd = qd + self.qdd * h
        m, d, fid = self.robot.model, self.robot.data, self.robot.head_id
        pin.forwardKinematics(m, d, q, qd, self.qdd)
        M = pin.updateFramePlacement(m, d, fid)
        v = pin.getFrameVelocity(m, d, fid, LWA)
        a = pin.getFrameClassicalAcceleration(m, d, fid, LWA)
        w = pin.getFrameVelocity(m, d, fid, pin.ReferenceFrame.LOCAL).angular
        X_CR = np.asarray(self.robot.config.X_CR)
        X_CH = X_CR @ np.asarray(M.homogeneous)
        R = X_CR[:3, :3]
        return (
            *X_CH[:3, 3],
            *(R @ np.asarray(v.linear)),
            *(R @ np.asarray(a.linear)),
            *quat_from_matrix(X_CH[:3, :3]),
            *w,
        )


def _flat(s):
    return (*s.p_WH_m, *s.v_WH_mps, *s.a_WH_mps2, *s.q_WH, *s.omega_H_rad_s)


def test_the_compiled_head_truth_is_pinocchios_through_a_motion(geom) -> None:
    """A robot that accelerates, moves and stops, sampled between its 4 ms updates."""
    rng = random.Random(2)
    state = {"js": None}
    plat = StewartEmulator()
    truth = RobotHeadTruth(geom.robot, geom.mapping.X_CP, lambda: state["js"], plat.truth,
                           origin_ns=lambda: 0)  # fmt: skip
    ref = ReferenceTruth(geom.robot, lambda: state["js"], origin_ns=lambda: 0)
    q = [math.radians(a) for a in (-95.0, -10.0, 35.0, 20.0, 65.0, 80.0)]
    track, qd, v_track = 3.9, [0.0] * 6, 0.0
    worst = 0.0
    for k in range(400):
        stamp = k * 4_000_000
        if 50 <= k < 300:
            qd = [v + rng.uniform(-0.02, 0.02) for v in qd]
            v_track += rng.uniform(-0.01, 0.01)
        elif k >= 300:
            qd, v_track = [0.0] * 6, 0.0
        q = [a + b * 0.004 for a, b in zip(q, qd, strict=True)]
        track += v_track * 0.004
        state["js"] = JointState(stamp, tuple(q), track, tuple(qd), v_track, tuple(q), track)
        for t_ns in (stamp + 500_000, stamp + 2_000_000, stamp + 2_000_000):
            got = _flat(truth.sample(t_ns * 1e-9))
            want = ref.sample(t_ns * 1e-9)
            worst = max(worst, *(abs(a - b) for a, b in zip(got, want, strict=True)))
    assert worst < 1e-9


def test_the_deck_is_the_platforms_pose_and_head_only_samples_leave_it(geom) -> None:
    plat = StewartEmulator()
    js = JointState(0, (0.0, -0.2, 0.3, 0.0, 1.0, 0.0), 4.0, (0.0,) * 6, 0.0, (0.0,) * 6, 4.0)
    truth = RobotHeadTruth(geom.robot, geom.mapping.X_CP, lambda: js, plat.truth)
    full = truth.sample(0.0)
    p = plat.truth()
    X_PD = np.eye(4)
    X_PD[:3, :3], X_PD[:3, 3] = np.array(p.R_PD), p.p_PD_m
    X_CD = np.asarray(geom.mapping.X_CP) @ X_PD
    assert full.p_WD_m == pytest.approx(tuple(X_CD[:3, 3]), abs=1e-12)
    assert full.q_WD == pytest.approx(quat_from_matrix(X_CD[:3, :3]), abs=1e-12)
    head = truth.sample_head(0.004)
    assert _flat(head) == pytest.approx(_flat(full), abs=1e-12)  # the robot did not move
    assert (head.p_WD_m, head.q_WD) == (full.p_WD_m, full.q_WD)


def test_the_fc_takes_the_deck_only_for_the_camera() -> None:
    from sim_backends.flight_controller.emulator import FcCore, FcEmulatorConfig
    from sim_backends.flight_controller.truth import scripted

    class Counting:
        def __init__(self):
            self.inner, self.full, self.head = scripted("hover"), 0, 0

        def sample(self, t):
            self.full += 1
            return self.inner.sample(t)

        def sample_head(self, t):
            self.head += 1
            return self.inner.sample(t)

    src = Counting()
    core = FcCore(FcEmulatorConfig(), src)
    plain = FcCore(FcEmulatorConfig(), scripted("hover"))
    frames = [f for k in range(1, 300) for f in core.step(k * 4_000_000)]
    assert frames == [f for k in range(1, 300) for f in plain.step(k * 4_000_000)]
    assert src.head > 200 and 0 < src.full < 50  # the camera's 30 Hz


def test_the_monitor_logs_each_change_once_and_knows_when_all_rest(caplog) -> None:
    class Cell:
        class robot:  # noqa: N801
            observer = None

        class stewart:  # noqa: N801
            observer = None

        class track:  # noqa: N801  (the track's own motion task and EGM session)
            observer = None

    mon = DeviceMonitor(Cell())  # type: ignore[arg-type]
    mon.attach()
    assert Cell.robot.observer == mon.update and Cell.stewart.observer == mon.update
    assert Cell.track.observer == mon.update
    with caplog.at_level(logging.INFO, logger="hilgw.emulate.cell"):
        for what, value in (
            ("robot", "at_rest"),
            ("robot mci", "RUNNING"),
            ("stewart", "PARKED"),
            ("stewart legs", "at_rest"),
            ("robot mci", "RUNNING"),  # no change: not logged again
        ):
            mon.update(what, value)
        assert not mon.at_rest.is_set()  # a running MCI: the robot may still move
        mon.update("robot mci", "ERROR")
        assert mon.at_rest.is_set()
        mon.update("track mci", "RUNNING")  # the track's task still runs: not at rest
        assert not mon.at_rest.is_set()
        mon.update("track mci", "STOPPED")
        assert mon.at_rest.is_set()
        mon.update("stewart", "ENGAGED")
        assert not mon.at_rest.is_set()
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 8
    assert all(line.startswith("emulated cell: t_unix=") for line in lines)
    assert lines[1].endswith(" robot mci RUNNING") and lines[-1].endswith(" stewart ENGAGED")


def test_the_devices_report_their_changes_from_their_own_threads() -> None:
    """The robot and the platform tell the observer their initial state and each change."""
    from sim_backends.abb_robot.emulator import EmulatedRobot, RobotEmulatorConfig

    seen: list[tuple[str, str]] = []
    robot = EmulatedRobot(replace(RobotEmulatorConfig(), sensor_port=9))
    robot.observer = lambda what, value: seen.append((what, value))
    robot._do_start_rapid(10**9)
    robot._cycle(10**9)
    robot._cycle(10**9 + 4_000_000)
    assert seen == [("robot", "at_rest"), ("robot mci", "RUNNING")]
    robot.motors_off()
    robot._cycle(10**9 + 8_000_000)
    assert seen[-1] == ("robot mci", "STOPPED")
    plat = StewartEmulator()
    got: list[tuple[str, str]] = []
    plat._observe(lambda what, value: got.append((what, value)))
    plat._observe(lambda what, value: got.append((what, value)))
    assert got == [("stewart", "PARKED"), ("stewart legs", "at_rest")]


def test_a_head_at_rest_is_not_recomputed_and_stays_pinocchios(geom) -> None:
    """Once still (the filtered acceleration has decayed to exactly 0), the truth is reused:
    the same as computing it again."""
    state = {"js": None}
    plat = StewartEmulator()
    truth = RobotHeadTruth(geom.robot, geom.mapping.X_CP, lambda: state["js"], plat.truth,
                           origin_ns=lambda: 0)  # fmt: skip
    ref = ReferenceTruth(geom.robot, lambda: state["js"], origin_ns=lambda: 0)
    q = (-1.6, -0.2, 0.6, 0.3, 1.1, 1.4)
    for k in range(3000):  # it stops moving at k = 20
        qd = (0.05,) * 6 if k < 20 else (0.0,) * 6
        state["js"] = JointState(k * 4_000_000, q, 3.9, qd, 0.0, q, 3.9)
        t = (k * 4_000_000 + 1_000_000) * 1e-9
        got = truth.sample(t) if k % 2 else truth.sample_head(t)
        assert _flat(got) == pytest.approx(ref.sample(t), abs=1e-12)
    assert truth._rest is not None  # the last samples were reused
    moved = (q[0] + 0.01, *q[1:])
    state["js"] = JointState(3000 * 4_000_000, moved, 3.9, (0.0,) * 6, 0.0, moved, 3.9)
    t = 3000 * 4e-3 + 1e-3
    assert _flat(truth.sample(t)) == pytest.approx(ref.sample(t), abs=1e-12)
