"""Three emulators, one truth: see the package docstring.

:class:`RobotHeadTruth` implements the flight-controller emulator's
:class:`~sim_backends.flight_controller.truth.TruthSource` from the emulated
robot's newest joint state (position, speed; acceleration by a filtered
difference of the speeds) and the emulated platform's actuator lengths:

* head pose, velocity, acceleration and body rates: Pinocchio forward
  kinematics of the cell's robot model (``X_CH = X_CR·X_RH(q)``),
* deck pose: ``X_CD = X_CP·X_PD`` from the platform's forward kinematics.

Everything is expressed in the cell frame C (z up): the flight controller's
"world" is the cell, exactly as for a real sensor head in the lab.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from controller.robot.model import RobotModel
from sim_backends.abb_robot.emulator import EmulatedRobot, JointState, RobotEmulatorConfig
from sim_backends.flight_controller.emulator import FcEmulatorConfig, FlightControllerEmulator
from sim_backends.flight_controller.truth import TruthState
from sim_backends.stewart.emulator import EmulatorConfig, PlatformTruth, StewartEmulator

log = logging.getLogger("hilgw.emulate.cell")

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_LOCAL = pin.ReferenceFrame.LOCAL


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
    """The sensor head and the deck as the emulated devices physically are (cell frame)."""

    def __init__(
        self,
        robot: RobotModel,
        X_CP: np.ndarray,
        joints: Callable[[], JointState],
        platform: Callable[[], PlatformTruth],
        accel_filter_s: float = 0.01,
        origin_ns: Callable[[], int] | None = None,
    ) -> None:
        self.robot = robot  # owned: its Pinocchio data is this object's scratch space
        self.X_CR = np.asarray(robot.config.X_CR)
        self.X_CP = np.asarray(X_CP)
        self._joints = joints
        self._platform = platform
        self._tau = accel_filter_s
        self._last: JointState | None = None
        self._qdd = np.zeros(robot.nq)
        self._lock = threading.Lock()
        # The sampler's time origin on the robot's clock: with it, the truth at a sample's
        # instant extrapolates the newest joint state (speed, acceleration) to that instant
        # instead of holding it, so that the head moves continuously between the robot's
        # 4 ms updates (a held state makes the emulated IMU's sampled motion stepwise).
        self._origin_ns = origin_ns
        self.max_extrapolation_s = 0.012

    def _model_coords(self, js: JointState) -> tuple[np.ndarray, np.ndarray]:
        r = self.robot
        return r.join(js.q_rad, js.track_m), r.join(js.qd_rad_s, js.track_speed_mps)

    def sample(self, t_s: float) -> TruthState:
        with self._lock:
            js = self._joints()
            q, qd = self._model_coords(js)
            last = self._last
            if last is not None and js.stamp_ns > last.stamp_ns:
                dt = (js.stamp_ns - last.stamp_ns) * 1e-9
                _, qd_prev = self._model_coords(last)
                raw = (qd - qd_prev) / dt
                k = dt / (self._tau + dt)
                self._qdd += k * (raw - self._qdd)
            if last is None or js.stamp_ns != last.stamp_ns:
                self._last = js
            if self._origin_ns is not None:
                ahead = (self._origin_ns() + round(t_s * 1e9) - js.stamp_ns) * 1e-9
                h = min(max(ahead, 0.0), self.max_extrapolation_s)
                if h > 0.0:
                    q = q + qd * h + 0.5 * self._qdd * h * h
                    qd = qd + self._qdd * h
            m, d, fid = self.robot.model, self.robot.data, self.robot.head_id
            pin.forwardKinematics(m, d, q, qd, self._qdd)
            M = pin.updateFramePlacement(m, d, fid)
            v = pin.getFrameVelocity(m, d, fid, _LWA)
            a = pin.getFrameClassicalAcceleration(m, d, fid, _LWA)
            w_local = pin.getFrameVelocity(m, d, fid, _LOCAL).angular
            R_CR = self.X_CR[:3, :3]
            X_CH = self.X_CR @ np.asarray(M.homogeneous)
            p_C = X_CH[:3, 3]
            v_C = R_CR @ np.asarray(v.linear)
            a_C = R_CR @ np.asarray(a.linear)
            plat = self._platform()
            X_PD = np.eye(4)
            X_PD[:3, :3] = np.array(plat.R_PD)
            X_PD[:3, 3] = plat.p_PD_m
            X_CD = self.X_CP @ X_PD
            return TruthState(
                p_WH_m=(float(p_C[0]), float(p_C[1]), float(p_C[2])),
                v_WH_mps=(float(v_C[0]), float(v_C[1]), float(v_C[2])),
                a_WH_mps2=(float(a_C[0]), float(a_C[1]), float(a_C[2])),
                q_WH=quat_from_matrix(X_CH[:3, :3]),
                omega_H_rad_s=(float(w_local[0]), float(w_local[1]), float(w_local[2])),
                p_WD_m=(float(X_CD[0, 3]), float(X_CD[1, 3]), float(X_CD[2, 3])),
                q_WD=quat_from_matrix(X_CD[:3, :3]),
            )


@dataclass(frozen=True)
class CellEmulatorConfig:
    robot: RobotEmulatorConfig
    stewart: EmulatorConfig
    fc: FcEmulatorConfig
    X_CP: np.ndarray


class EmulatedCell:
    """Starts the platform first (the robot and the FC need its truth), then the robot, then
    the flight controller; stops in the reverse order. Lifecycle as every device."""

    def __init__(self, config: CellEmulatorConfig, robot_model: RobotModel) -> None:
        self.config = config
        self.stewart = StewartEmulator(config.stewart)
        self.robot = EmulatedRobot(config.robot)
        self.truth = RobotHeadTruth(
            robot_model,
            config.X_CP,
            self.robot.joints,
            self.stewart.truth,
            origin_ns=lambda: self.fc.start_ns,
        )
        self.fc = FlightControllerEmulator(config.fc, self.truth)
        self._started = False

    def start(self) -> None:
        self.stewart.start()
        self.robot.start()
        self.fc.configure()
        self.fc.activate()
        self._started = True
        log.info(
            "emulated cell: robot controller → %s:%d, Stewart controller on %s:%d, FC → %s",
            self.config.robot.sensor_host,
            self.config.robot.sensor_port,
            *self.stewart.address,
            self.config.fc.connection,
        )

    def stop(self) -> None:
        """Idempotent; never raises."""
        for name, stop in (
            ("fc", self.fc.close),
            ("robot", self.robot.stop),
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
