"""Three emulators, one truth: see the package docstring.

:class:`RobotHeadTruth` implements the flight-controller emulator's
:class:`~sim_backends.flight_controller.truth.TruthSource` from the emulated
robot's newest joint state (position, speed; acceleration by a filtered
difference of the speeds) and the emulated platform's actuator lengths:

* head pose, velocity, acceleration and body rates: forward kinematics of the
  cell's robot model (``X_CH = X_CR·X_RH(q)``), the chain read from its Pinocchio
  model and evaluated compiled (:mod:`sim_backends.cell.kinematics`);
* deck pose: ``X_CD = X_CP·X_PD`` from the platform's forward kinematics.

Everything is expressed in the cell frame C (z up): the flight controller's
"world" is the cell, exactly as for a real sensor head in the lab.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from controller.robot.model import RobotModel
from hilmsg.frames import Quat, Vec3
from sim_backends.abb_robot.emulator import EmulatedRobot, JointState, RobotEmulatorConfig
from sim_backends.cell import kinematics
from sim_backends.cell.host import DeviceHost, Hostable
from sim_backends.cell.kinematics import HeadChain, deck_pose
from sim_backends.flight_controller.emulator import FcEmulatorConfig, FlightControllerEmulator
from sim_backends.flight_controller.truth import TruthState
from sim_backends.stewart.emulator import EmulatorConfig, PlatformTruth, StewartEmulator

log = logging.getLogger("hilgw.emulate.cell")


def quat_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    tr = float(R[0, 0] + R[1, 1] + R[2, 2])
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        w, x = 0.25 * s, (R[2, 1] - R[1, 2]) / s
        y, z = (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2.0
        w, x = (R[2, 1] - R[1, 2]) / s, 0.25 * s
        y, z = (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2.0
        w, x = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s
        y, z = 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2.0
        w, x = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s
        y, z = (R[1, 2] + R[2, 1]) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    sign = 1.0 if w >= 0.0 else -1.0
    return (sign * w / n, sign * x / n, sign * y / n, sign * z / n)


class RobotHeadTruth:
    """The sensor head and the deck as the emulated devices physically are (cell frame).

    The kinematics run compiled (:mod:`sim_backends.cell.kinematics`, checked against
    Pinocchio), and the deck's pose is recomputed only when the platform has moved.
    """

    def __init__(
        self,
        robot: RobotModel,
        X_CP: np.ndarray,
        joints: Callable[[], JointState],
        platform: Callable[[], PlatformTruth],
        accel_filter_s: float = 0.01,
        origin_ns: Callable[[], int] | None = None,
    ) -> None:
        self.robot = robot
        self.X_CR = np.asarray(robot.config.X_CR)
        self.X_CP = np.ascontiguousarray(X_CP, dtype=np.float64)
        self._joints = joints
        self._platform = platform
        self._tau = accel_filter_s
        self._last: JointState | None = None
        self._chain = HeadChain(robot.model, robot.head_id, self.X_CR)
        self._has_track = robot.config.track is not None
        self._deck_out = np.zeros(7)
        self._deck: tuple[tuple[float, ...], tuple[Vec3, Quat]] | None = None
        # (q, q̇, truth) of a head standing still, reused until it moves (see _sample).
        self._rest: tuple[tuple[float, ...], tuple[float, ...], TruthState] | None = None
        self._lock = threading.Lock()
        # The sampler's time origin on the robot's clock: with it, the truth at a sample's
        # instant extrapolates the newest joint state (speed, acceleration) to that instant
        # instead of holding it, so that the head moves continuously between the robot's
        # 4 ms updates (a held state makes the emulated IMU's sampled motion stepwise).
        self._origin_ns = origin_ns
        self.max_extrapolation_s = 0.012

    @property
    def _qdd(self) -> np.ndarray:
        """The filtered joint accelerations (model coordinates)."""
        return self._chain.state[2, : self._chain.nq].copy()

    def _model_coords(self, js: JointState) -> tuple[tuple[float, ...], tuple[float, ...]]:
        if self._has_track:
            return (js.track_m, *js.q_rad), (js.track_speed_mps, *js.qd_rad_s)
        return tuple(js.q_rad), tuple(js.qd_rad_s)

    def sample(self, t_s: float) -> TruthState:
        return self._sample(t_s, deck=True)

    def sample_head(self, t_s: float) -> TruthState:
        """:meth:`sample` for a sensor that does not look at the deck (IMU, GPS, baro,
        attitude): the deck's pose is the one last computed, not solved again."""
        return self._sample(t_s, deck=self._deck is None)

    def _sample(self, t_s: float, deck: bool) -> TruthState:
        with self._lock:
            js = self._joints()
            chain = self._chain
            st = chain.state
            n = chain.nq
            q, qd = self._model_coords(js)
            rest = self._rest
            if rest is not None and rest[0] == q and qd == rest[1]:
                # Standing still (no speed, the filtered acceleration decayed to exactly 0):
                # the kernel would return what it returned, and keep its state as it is.
                self._last = js
                head = rest[2]
                if not deck:
                    return head
                p_WD, q_WD = self._deck_pose()
                if (p_WD, q_WD) == (head.p_WD_m, head.q_WD):
                    return head
                return replace(head, p_WD_m=p_WD, q_WD=q_WD)
            st[0, :n] = q
            st[1, :n] = qd
            last = self._last
            dt = 0.0
            if last is not None and js.stamp_ns > last.stamp_ns:
                dt = (js.stamp_ns - last.stamp_ns) * 1e-9
            new = last is None or js.stamp_ns != last.stamp_ns
            if new:
                self._last = js
            h = 0.0
            if self._origin_ns is not None:
                ahead = (self._origin_ns() + round(t_s * 1e9) - js.stamp_ns) * 1e-9
                h = min(max(ahead, 0.0), self.max_extrapolation_s)
            params = st[4]
            params[0] = dt
            params[1] = dt / (self._tau + dt) if dt > 0.0 else 0.0
            params[2] = h
            params[3] = 1.0 if new else 0.0
            v = chain.evaluate().tolist()
            p_WD, q_WD = self._deck_pose() if deck or self._deck is None else self._deck[1]
            out = TruthState(
                p_WH_m=(v[0], v[1], v[2]),
                v_WH_mps=(v[3], v[4], v[5]),
                a_WH_mps2=(v[6], v[7], v[8]),
                q_WH=(v[9], v[10], v[11], v[12]),
                omega_H_rad_s=(v[13], v[14], v[15]),
                p_WD_m=p_WD,
                q_WD=q_WD,
            )
            still = not any(qd) and not st[3, :n].any()
            if still and st[2, :n].any():
                # The filter decays geometrically and sticks at the smallest subnormal
                # (5e-324: k·qdd rounds to 0): below 1e-300 m/s² it is 0, and made so.
                if np.abs(st[2, :n]).max() < 1e-300:
                    st[2, :n] = 0.0
                else:
                    still = False
            self._rest = (q, qd, out) if still else None
            return out

    def _deck_pose(self) -> tuple[Vec3, Quat]:
        plat = self._platform()
        key = (*plat.p_PD_m, *plat.R_PD[0], *plat.R_PD[1], *plat.R_PD[2])
        cached = self._deck
        if cached is not None and cached[0] == key:
            return cached[1]
        out = self._deck_out
        deck_pose(self.X_CP, np.array(plat.p_PD_m), np.array(plat.R_PD), out)
        v = out.tolist()
        pose = ((v[0], v[1], v[2]), (v[3], v[4], v[5], v[6]))
        self._deck = (key, pose)
        return pose


@dataclass(frozen=True)
class CellEmulatorConfig:
    robot: RobotEmulatorConfig
    stewart: EmulatorConfig
    fc: FcEmulatorConfig
    X_CP: np.ndarray
    # The track in its own motion task (MultiMove): a second EGM session of the controller
    # (``track_only``), on its own port, with its own seqno, timing and faults. None: the
    # track (if any) travels in the robot's session.
    track: RobotEmulatorConfig | None = None


def merged_joints(
    robot: Callable[[], JointState], track: Callable[[], JointState]
) -> Callable[[], JointState]:
    """The arm's joints from the robot's session, the track from the track's: the state of
    the one physical robot that the two motion tasks move."""

    def joints() -> JointState:
        r, t = robot(), track()
        return r._replace(
            stamp_ns=max(r.stamp_ns, t.stamp_ns),
            track_m=t.track_m,
            track_speed_mps=t.track_speed_mps,
            track_ref_m=t.track_ref_m,
        )

    return joints


class EmulatedCell:
    """Starts the platform first (the robot and the FC need its truth), then the robot, then
    the flight controller, all three run by one thread (:class:`~.host.DeviceHost`); stops
    in the reverse order. Lifecycle as every device."""

    def __init__(self, config: CellEmulatorConfig, robot_model: RobotModel) -> None:
        kinematics.warm_up()  # compiled (or loaded) before any device thread runs
        self.config = config
        # Each controller reads its input at its own cycle, with the kernel's receive stamps
        # (``read_at_cycle``): the same behaviour as waking for every datagram, at half the
        # wake-ups (three devices on one host of two cores, rehearsing a lab of their own).
        self.stewart = StewartEmulator(replace(config.stewart, read_at_cycle=True))
        self.robot = EmulatedRobot(replace(config.robot, read_at_cycle=True))
        self.track: EmulatedRobot | None = None
        joints = self.robot.joints
        if config.track is not None:
            self.track = EmulatedRobot(replace(config.track, read_at_cycle=True))
            joints = merged_joints(self.robot.joints, self.track.joints)
        self.truth = RobotHeadTruth(
            robot_model,
            config.X_CP,
            joints,
            self.stewart.truth,
            origin_ns=lambda: self.fc.start_ns,
        )
        self.fc = FlightControllerEmulator(config.fc, self.truth)
        # The robot first in every shared wake-up: its datagram's timing is the one measured.
        devices: list[Hostable] = [self.robot, self.stewart, self.fc]
        if self.track is not None:
            devices.insert(1, self.track)
        self.host = DeviceHost(devices)
        self._started = False

    def start(self) -> None:
        """Each controller on its socket, the three on one thread (:mod:`.host`), their
        4 ms clocks in phase (a common origin 20 ms on: past this start-up)."""
        origin = time.monotonic_ns() + 20_000_000
        self.robot.cycle_origin_ns = origin
        self.stewart.cycle_origin_ns = origin
        self.stewart.configure()
        self.stewart.activate(host=self.host)
        self.robot.configure()
        self.robot.activate(host=self.host)
        if self.track is not None:
            # The track task's EGM clock is the robot's (one controller, one servo clock):
            # both datagrams leave in the same tick, on two sockets, in two sessions.
            self.track.cycle_origin_ns = origin
            self.track.configure()
            self.track.activate(host=self.host)
        self.fc.configure()
        self.fc.activate(start_ns=origin, host=self.host)
        self.host.start()
        self._started = True
        log.info(
            "emulated cell: robot controller → %s:%d%s, Stewart controller on %s:%d, FC → %s",
            self.config.robot.sensor_host,
            self.config.robot.sensor_port,
            f" (track task → :{self.config.track.sensor_port})" if self.config.track else "",
            *self.stewart.address,
            self.config.fc.connection,
        )

    def stop(self) -> None:
        """Idempotent; never raises."""
        self.host.stop()
        for name, stop in (
            ("fc", self.fc.close),
            ("robot", self.robot.stop),
            *((("track", self.track.stop),) if self.track is not None else ()),
            ("stewart", self.stewart.stop),
        ):
            try:
                stop()
            except Exception:
                log.exception("stopping the emulated %s", name)
        self._started = False

    def __enter__(self) -> EmulatedCell:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()
