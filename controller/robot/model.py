"""Pinocchio model of an IRB 7600 (+ optional track) built from a parameter set, no meshes.

The kinematic tree follows the ros-industrial URDF chain of the spec (joint
origins ``(a1, 0, c1)``, ``(0, 0, c2)``, ``(0, 0, −a2)``, ``(c3, 0, 0)``,
``(c4, 0, 0)``; axes z, y, y, x, y, x; tool0 at rpy ``(0, 90°, 0)`` on link 6),
with the Pinocchio universe at R (robot base at track = 0):

    universe (R) ─[track: prismatic along axis_R]─ A1 ─ A2 ─ … ─ A6 ─ tool0 (F) ─ head (H)

Coordinates ``q`` are ``[track, A1..A6]`` with a track (nq = 7), else
``[A1..A6]``; track in m, axes in rad. No inertias are set: this model is for
kinematics only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from controller.robot.params import RobotConfig

FloatArray = NDArray[np.float64]

__all__ = ["FLANGE_FRAME", "HEAD_FRAME", "RobotModel", "build_model"]

FLANGE_FRAME = "tool0"
HEAD_FRAME = "head"


def _se3(R: ArrayLike | None = None, p: ArrayLike = (0.0, 0.0, 0.0)) -> Any:
    rot = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
    return pin.SE3(rot, np.asarray(p, dtype=np.float64))


@dataclass(frozen=True, eq=False)
class RobotModel:
    """A built model: the Pinocchio model and data, the config, the frame ids.

    ``data`` is scratch space: one RobotModel per thread/loop.
    """

    config: RobotConfig
    model: Any  # pin.Model
    data: Any  # pin.Data
    flange_id: int
    head_id: int

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    def split(self, q: ArrayLike) -> tuple[FloatArray, float]:
        """``(A1..A6 (6,), track_m)`` from model coordinates (track 0.0 without a track)."""
        qa = np.asarray(q, dtype=np.float64)
        if self.config.track is None:
            return qa.copy(), 0.0
        return qa[1:].copy(), float(qa[0])

    def join(self, q_arm: ArrayLike, track_m: float = 0.0) -> FloatArray:
        """Model coordinates from arm joints and a track position."""
        arm = np.asarray(q_arm, dtype=np.float64)
        if self.config.track is None:
            return arm.copy()
        return np.concatenate([[track_m], arm])

    def placement(self, q: ArrayLike, frame_id: int | None = None) -> FloatArray:
        """Pose of a frame (default: head H) in R, as a 4×4 array."""
        fid = self.head_id if frame_id is None else frame_id
        qa = np.asarray(q, dtype=np.float64)
        pin.forwardKinematics(self.model, self.data, qa)
        M = pin.updateFramePlacement(self.model, self.data, fid)
        return np.asarray(M.homogeneous, dtype=np.float64)

    def fk_head(self, q: ArrayLike) -> FloatArray:
        """``X_RH``: the sensor head in R."""
        return self.placement(q, self.head_id)

    def fk_flange(self, q: ArrayLike) -> FloatArray:
        """``X_RF``: the flange (tool0) in R."""
        return self.placement(q, self.flange_id)

    def jacobian(self, q: ArrayLike, frame_id: int | None = None, local: bool = True) -> FloatArray:
        """(6, nq) frame Jacobian ``[v; ω]``: in the frame itself (local) or R-aligned."""
        fid = self.head_id if frame_id is None else frame_id
        ref = pin.ReferenceFrame.LOCAL if local else pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        qa = np.asarray(q, dtype=np.float64)
        J = pin.computeFrameJacobian(self.model, self.data, qa, fid, ref)
        return np.asarray(J, dtype=np.float64)

    def within_limits(self, q: ArrayLike, with_margin: bool = True) -> bool:
        qa = np.asarray(q, dtype=np.float64)
        lo = self.config.lower_margin if with_margin else self.config.lower
        hi = self.config.upper_margin if with_margin else self.config.upper
        return bool(np.all(qa >= lo) and np.all(qa <= hi))


def build_model(config: RobotConfig) -> RobotModel:
    """Build the meshless Pinocchio model for ``config`` (variant, track, tool)."""
    g = config.variant.geometry
    model = pin.Model()
    model.name = f"irb7600-{config.variant.name}" + ("+track" if config.track else "")
    parent = 0
    lower, upper = config.lower, config.upper
    speed = config.speed_max
    idx = 0
    if config.track is not None:
        axis = np.asarray(config.track.axis_R, dtype=np.float64)
        parent = model.addJoint(
            parent,
            pin.JointModelPrismaticUnaligned(axis),
            _se3(),
            "track",
            np.array([1e6]),
            np.array([speed[0]]),
            np.array([lower[0]]),
            np.array([upper[0]]),
        )
        idx = 1
    chain = (
        (pin.JointModelRZ(), (0.0, 0.0, 0.0)),
        (pin.JointModelRY(), (g.a1, g.b, g.c1)),
        (pin.JointModelRY(), (0.0, 0.0, g.c2)),
        (pin.JointModelRX(), (0.0, 0.0, -g.a2)),
        (pin.JointModelRY(), (g.c3, 0.0, 0.0)),
        (pin.JointModelRX(), (g.c4, 0.0, 0.0)),
    )
    for i, (joint, origin) in enumerate(chain):
        j = idx + i
        parent = model.addJoint(
            parent,
            joint,
            _se3(None, origin),
            f"a{i + 1}",
            np.array([1e6]),
            np.array([speed[j]]),
            np.array([lower[j]]),
            np.array([upper[j]]),
        )
    c, s = math.cos(math.pi / 2), math.sin(math.pi / 2)
    R_6F = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # rpy (0, 90°, 0)
    X_6F = _se3(R_6F)
    flange_id = model.addFrame(pin.Frame(FLANGE_FRAME, parent, X_6F, pin.FrameType.OP_FRAME))
    X_FH = pin.SE3(np.asarray(config.X_FH[:3, :3]), np.asarray(config.X_FH[:3, 3]))
    head_id = model.addFrame(pin.Frame(HEAD_FRAME, parent, X_6F * X_FH, pin.FrameType.OP_FRAME))
    return RobotModel(config, model, model.createData(), int(flange_id), int(head_id))
