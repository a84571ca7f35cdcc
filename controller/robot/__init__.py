"""ABB IRB 7600 (+ linear track) kinematics: parameters, Pinocchio model, OPW, DH, real-time IK.

Public API::

    from controller.robot import RobotConfig, build_model, RealTimeIk
    cfg = RobotConfig.paper_cell()            # or RobotConfig(variant("500/2.55"), ...)
    ik = RealTimeIk(build_model(cfg))
    state = ik.seed(X_RH_first, reference=q_measured)   # before arming, never in the loop
    state, result = ik.step(state, X_RH)                # every cycle; send only if result.send

See ``docs/kinematics.md`` for the frames, parameters and the IK policy.
"""

from controller.robot.dh import dh_fk
from controller.robot.ik import IkOptions, IkResult, IkState, ReachCheck, RealTimeIk
from controller.robot.model import RobotModel, build_model
from controller.robot.opw import branch_of, opw_fk, opw_ik, unwrap_to_limits
from controller.robot.params import (
    VARIANTS,
    A2A3Limit,
    Irb7600Variant,
    OpwGeometry,
    RobotConfig,
    TrackParams,
    variant,
)

__all__ = [
    "VARIANTS",
    "A2A3Limit",
    "IkOptions",
    "IkResult",
    "IkState",
    "Irb7600Variant",
    "OpwGeometry",
    "ReachCheck",
    "RealTimeIk",
    "RobotConfig",
    "RobotModel",
    "TrackParams",
    "branch_of",
    "build_model",
    "dh_fk",
    "opw_fk",
    "opw_ik",
    "unwrap_to_limits",
    "variant",
]
