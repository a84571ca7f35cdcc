"""The cell's geometry from the cell file: robot model and IK, platform, world→cell mapping.

Shared by the loop (targets), the emulated cell (physical truth) and the
reachability check, so every process sees the same cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from controller.cell_mapping import Allocation, CellMapping
from controller.robot.ik import IkOptions, RealTimeIk
from controller.robot.model import RobotModel, build_model
from controller.robot.params import RobotConfig, TrackParams, variant
from controller.stewart_kinematics import StewartGeometry
from gateway.config import CellConfig


@dataclass(frozen=True, eq=False)
class CellGeometry:
    robot_config: RobotConfig
    robot: RobotModel
    platform: StewartGeometry
    mapping: CellMapping
    allocation: Allocation
    dt_s: float  # the loop period

    def new_ik(self) -> RealTimeIk:
        """A fresh IK solver (each process owns one: Pinocchio scratch data is not shared)."""
        return RealTimeIk(self.robot, IkOptions(dt_s=self.dt_s))


def build_geometry(cfg: CellConfig) -> CellGeometry:
    r = cfg.robot
    k = r.plan_speed_fraction
    track = None
    if r.track:
        lo, hi = r.track_travel_m
        track = TrackParams(
            travel_min_m=lo,
            travel_max_m=hi,
            speed_max_mps=k * r.track_speed_mps,
            accel_max_mps2=k * r.track_accel_mps2,
        )
    base = variant(r.variant)
    # Planning limits: a fraction k of the speeds; the same ramp time keeps accelerations at k too.
    planned = replace(
        base,
        speed_max_rad_s=tuple(k * v for v in base.speed_max_rad_s),
        accel_ramp_s=r.accel_ramp_s,
    )
    robot_config = RobotConfig(
        variant=planned,
        track=track,
        X_CB=r.base.matrix(),
        X_BR=r.pedestal.matrix(),
        X_FH=r.tool.matrix(),
        joint_margin_rad=math.radians(r.joint_margin_deg),
    )
    platform = StewartGeometry.example_lab()
    mapping = CellMapping(
        X_CW=cfg.mapping.world.matrix(),
        scale=cfg.mapping.scale,
        X_CR=robot_config.X_CR,
        X_CP=cfg.stewart.base.matrix(),
        X_BH=np.eye(4),
    )
    return CellGeometry(
        robot_config=robot_config,
        robot=build_model(robot_config),
        platform=platform,
        mapping=mapping,
        allocation=Allocation(cfg.mapping.allocation),
        dt_s=1.0 / cfg.loop.rate_hz,
    )
