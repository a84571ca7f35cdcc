"""The emulated cell's configuration from the cell file (the composition of sim_backends.cell)."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

from controller.sensor_models import (
    BaroModelParams,
    CameraModelParams,
    GpsModelParams,
    HeadingModelParams,
    ImuModelParams,
)
from drivers.abb_egm.limits import JointLimits
from drivers.mavlink.codec import FrameContext
from gateway.cell import CellGeometry
from gateway.config import CellConfig
from hilmsg.errors import ConfigError
from sim_backends.abb_robot.emulator import RobotEmulatorConfig
from sim_backends.abb_robot.model import MotionParams
from sim_backends.cell.emulator import CellEmulatorConfig
from sim_backends.flight_controller.emulator import FcEmulatorConfig
from sim_backends.stewart.emulator import EmulatorConfig


def udp_port_of(connection: str) -> int:
    """The port of a pymavlink-style ``udpin:HOST:PORT`` connection string."""
    try:
        kind, _host, port = connection.split(":")
    except ValueError:
        raise ConfigError(f"MAVLink connection {connection!r}: expected udpin:HOST:PORT") from None
    if kind != "udpin":
        raise ConfigError(
            f"MAVLink connection {connection!r}: the emulated FC needs the driver on udpin:"
        )
    return int(port)


def cell_sensor_params(k: float) -> dict[str, Any]:
    """The emulated sensor head's noise at the cell's scale ``k`` (cell length per world
    length), so that mapped back to the world it is the world-scale sensor's: the offline
    simulation's models at their defaults (``controller.sensor_models``), scaled.

    Lengths scale by k (GPS and baro errors, the accelerometer's noise and bias, which the
    loop divides by k); the camera's range-squared noise σ = c·r² becomes c/k in the
    cell's metres, its ranges, its mounting offset and the marker scale by k; angles and
    rates do not change (the heading model is the world's).
    """
    imu, gps, baro, cam = ImuModelParams(), GpsModelParams(), BaroModelParams(), CameraModelParams()
    marker_size_m = FcEmulatorConfig().marker_size_m
    return {
        "imu": replace(
            imu,
            accel_noise_density=imu.accel_noise_density * k,
            accel_bias_sigma_mps2=imu.accel_bias_sigma_mps2 * k,
            accel_bias_walk=imu.accel_bias_walk * k,
        ),
        "imu_interval_mean_accel": True,  # the robot's motion is stepwise (see ImuModel)
        "gps": replace(
            gps,
            sigma_h_m=gps.sigma_h_m * k,
            sigma_v_m=gps.sigma_v_m * k,
            sigma_vel_mps=gps.sigma_vel_mps * k,
        ),
        "baro": replace(
            baro,
            noise_sigma_m=baro.noise_sigma_m * k,
            bias_sigma_m=baro.bias_sigma_m * k,
            bias_walk_m=baro.bias_walk_m * k,
        ),
        "camera": replace(
            cam,
            range_noise_at_1m_m=cam.range_noise_at_1m_m / k,
            min_range_m=cam.min_range_m * k,
            max_range_m=cam.max_range_m * k,
            p_BC_m=(cam.p_BC_m[0] * k, cam.p_BC_m[1] * k, cam.p_BC_m[2] * k),
        ),
        "marker_size_m": marker_size_m * k,
        "heading": HeadingModelParams(),
    }


def cell_emulator_config(cfg: CellConfig, geom: CellGeometry, seed: int = 0) -> CellEmulatorConfig:
    r = cfg.robot
    lo, hi = r.track_travel_m
    # The emulated robot's own axis limits: the cell's variant (the table the loop and the
    # EGM driver use), its track's travel and speed.
    limits = replace(
        JointLimits.of_variant(r.variant, r.accel_ramp_s),
        track_min_m=lo,
        track_max_m=hi,
        track_speed_mps=r.track_speed_mps,
        track_accel_mps2=r.track_accel_mps2,
    )
    # The RAPID arguments of docs/egm for streaming: \MaxSpeedDeviation at the axes'
    # own speeds (not ABB's 1 °/s default), \NoWaitCond with a long \CondTime (the
    # motion ends on EGMStop, not on convergence), \CommTimeout 1 s.
    motion = MotionParams(
        max_speed_deviation_rad_s=math.radians(190.0),
        max_speed_deviation_mps=2.0,
        cond_time_s=1e6,
        comm_timeout_s=1.0,
    )
    robot = RobotEmulatorConfig(
        motion=motion,
        sensor_host=r.egm_bind,
        sensor_port=r.egm_port,
        has_track=r.track_session == "robot_task",
        limits=limits,
        initial_joints_rad=tuple(math.radians(a) for a in r.home_deg),  # type: ignore[arg-type]
        initial_track_m=r.home_track_m,
        # The RAPID main loop re-runs EGMRunJoint 1 s after a motion ends by convergence.
        # A comm timeout (41822) stops RAPID as on a real controller: the supervisor starts
        # the drivers before the emulated cell so that the first datagrams are answered.
        rerun_after_s=1.0,
    )
    track = None
    if r.track_session == "separate_task":
        # The track's own motion task: the same controller, its own UdpUc device and port,
        # the track's convergence window (1 mm) and limits, A1..A6 held in its model.
        track = replace(
            robot,
            sensor_port=r.track_egm_port,
            has_track=True,
            track_only=True,
            name="track",
        )
    stewart = EmulatorConfig(host=cfg.stewart.controller_host, port=cfg.stewart.controller_port)
    k = cfg.mapping.scale
    fc = FcEmulatorConfig(
        connection=f"udpout:127.0.0.1:{udp_port_of(cfg.mavlink.connection)}",
        seed=seed,
        frame=FrameContext(),
        **cell_sensor_params(k),
    )
    return CellEmulatorConfig(
        robot=robot, stewart=stewart, fc=fc, X_CP=geom.mapping.X_CP, track=track
    )
