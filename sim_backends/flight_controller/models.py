"""Sensor models of the emulated sensor head: IMU, GPS, barometer, attitude, pinhole camera.

Every reading is computed by the offline simulation's own functions
(:mod:`controller.sensor_models`: ``imu_measure``, ``gps_measure``,
``baro_measure``, ``heading_measure``, ``camera_capture``, ``camera_latency_s``)
with their parameters (``*ModelParams``, the one source of the noise figures),
so a flight on the emulated cell and a simulated flight differ by the cell
(robot lag, sampling, latency), not by two sets of models. The classes here
only hold each sensor's state between samples, adapt the truth (:mod:`.truth`:
the head H in W plays the simulation's body B) to the functions' arguments,
and keep what the wire needs beyond them (the emulator's fault injection, the
marker's size for LANDING_TARGET, loss counters).

Noise comes from a :class:`~controller.sensor_models.Noise` per sensor, on its
own numpy generator (see :meth:`.emulator.FcCore.reseed`), so one sensor's rate
does not change another's noise. Values are SI, in the gateway's frames; the
emulator converts them to MAVLink at its edge with :mod:`drivers.mavlink.codec`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from controller.sensor_models import (
    LOSS_REASONS,
    BaroModelParams,
    CameraModelParams,
    CameraState,
    GpsModelParams,
    GpsState,
    HeadingModelParams,
    ImuBias,
    ImuModelParams,
    Noise,
    baro_measure,
    camera_capture,
    camera_latency_s,
    gps_measure,
    heading_measure,
    imu_measure,
    specific_force_B,
)
from controller.so3 import mat_from_q
from drivers.mavlink.codec import FrameContext
from drivers.mavlink.convert import isa_altitude_m, isa_pressure_pa
from hilmsg.frames import Quat, Vec3
from hilmsg.sensors import GpsFixType
from sim_backends.flight_controller.truth import TruthState

_S = math.sqrt(0.5)
# The camera's mounting: looking down, image top toward the nose: x_C = right (−y_H),
# y_C = aft (−x_H), z_C = down (−z_H), the convention ArduPilot's AC_PrecLand expects for
# the image angles. The rotation of controller.sensor_models.R_BC_DOWN, as a quaternion.
Q_HC_DOWN: Quat = (0.0, _S, -_S, 0.0)

_ZERO: Vec3 = (0.0, 0.0, 0.0)


# --- IMU ----------------------------------------------------------------------------------------


class ImuModel:
    """Specific force ``f_H = R_WHᵀ (a_W + g ẑ)`` and rates ``ω_H`` through ``imu_measure``.

    ``interval_mean_accel``: output the mean acceleration over each sample interval, from
    the truth's velocity (what an IMU's delta-velocity integration gives), instead of the
    instantaneous acceleration. Needed when the truth is piecewise (a robot's discrete
    motion updates): sampling a stepwise acceleration at its own instants does not
    integrate back to the velocity, and a scaled cell multiplies that error by 1/scale.
    """

    def __init__(
        self, params: ImuModelParams, noise: Noise, bias: ImuBias, interval_mean_accel: bool = False
    ) -> None:
        self.params = params
        self.interval_mean_accel = interval_mean_accel
        self.noise = noise
        self.bias = bias
        self._v_prev: Vec3 | None = None

    def restart(self, noise: Noise, bias: ImuBias) -> None:
        self.noise, self.bias = noise, bias

    @property
    def accel_bias_mps2(self) -> Vec3:
        return self.bias.accel_B_mps2

    @property
    def gyro_bias_rad_s(self) -> Vec3:
        return self.bias.gyro_B_rad_s

    def sample(self, truth: TruthState, dt_s: float) -> tuple[Vec3, Vec3]:
        a = truth.a_WH_mps2
        if self.interval_mean_accel:
            v, v0 = truth.v_WH_mps, self._v_prev
            self._v_prev = v
            if v0 is not None and dt_s > 0.0:
                a = ((v[0] - v0[0]) / dt_s, (v[1] - v0[1]) / dt_s, (v[2] - v0[2]) / dt_s)
        f_H = specific_force_B(mat_from_q(truth.q_WH), a)
        self.bias, accel, gyro = imu_measure(
            self.params, self.bias, f_H, truth.omega_H_rad_s, dt_s, self.noise
        )
        return accel, gyro


# --- GPS ----------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class GpsReading:
    fix: GpsFixType
    p_W_m: Vec3
    v_W_mps: Vec3
    h_acc_m: float
    v_acc_m: float
    satellites: int


class GpsModel:
    """``gps_measure`` with the fix type, accuracies and satellites GPS_RAW_INT carries."""

    def __init__(self, params: GpsModelParams, noise: Noise) -> None:
        self.params = params
        self.noise = noise
        self.state = GpsState()
        self.dropouts = 0

    def restart(self, noise: Noise) -> None:
        """New noise; the error process starts again, a dropout in progress goes on."""
        self.noise = noise
        self.state = GpsState(dropout_until_s=self.state.dropout_until_s)

    @property
    def dropout_until_s(self) -> float:
        return self.state.dropout_until_s

    def force_dropout(self, t_s: float, duration_s: float) -> None:
        s = self.state
        self.state = s._replace(dropout_until_s=max(s.dropout_until_s, t_s + duration_s))
        self.dropouts += 1

    def in_dropout(self, t_s: float) -> bool:
        return t_s < self.state.dropout_until_s

    def sample(self, truth: TruthState, t_s: float, dt_s: float) -> GpsReading:
        p = self.params
        until = self.state.dropout_until_s
        self.state, r = gps_measure(
            p, self.state, t_s, truth.p_WH_m, truth.v_WH_mps, dt_s, self.noise
        )
        if self.state.dropout_until_s != until:  # a random loss of fix began
            self.dropouts += 1
        if not r.valid:
            return GpsReading(GpsFixType.NO_FIX, _ZERO, _ZERO, 99.0, 99.0, 3)
        return GpsReading(
            GpsFixType.FIX_3D, r.p_W_m, r.v_W_mps, p.sigma_h_m, p.sigma_v_m, p.satellites
        )


# --- barometer ----------------------------------------------------------------------------------


class BaroModel:
    """``baro_measure``'s altitude (head height + drifting bias + noise) as static pressure.

    The pressure on the wire is the ISA pressure of that altitude above the frame's
    reference (``FrameContext.baro_ref_pa``, the one the driver decodes with), so the driver
    reads back ``baro_measure``'s altitude; ``BaroModelParams.reference_pressure_pa`` is the
    simulation's and is not used here.
    """

    def __init__(
        self, params: BaroModelParams, frame: FrameContext, noise: Noise, bias_m: float
    ) -> None:
        self.params = params
        self.noise = noise
        self.bias_m = bias_m
        # Height of W's z = 0 in the standard atmosphere the driver assumes.
        self._z0_altitude_m = isa_altitude_m(frame.baro_ref_pa)

    def restart(self, noise: Noise, bias_m: float) -> None:
        self.noise, self.bias_m = noise, bias_m

    def mean_pressure_pa(self, truth: TruthState) -> float:
        """Pressure with the bias but without noise (and without advancing the generator)."""
        return isa_pressure_pa(self._z0_altitude_m + truth.p_WH_m[2] + self.bias_m)

    def sample_altitude(self, truth: TruthState, dt_s: float) -> float:
        """``baro_measure``'s altitude above W's z = 0 (advances the bias walk)."""
        self.bias_m, alt, _ = baro_measure(
            self.params, self.bias_m, truth.p_WH_m[2], dt_s, self.noise
        )
        return alt

    def sample(self, truth: TruthState, dt_s: float) -> tuple[float, float]:
        """``(pressure_pa, temperature_c)``."""
        alt = self.sample_altitude(truth, dt_s)
        return isa_pressure_pa(self._z0_altitude_m + alt), self.params.temperature_c


# --- attitude (the autopilot's estimate) ------------------------------------------------------


class HeadingModel:
    """The attitude the autopilot reports: ``heading_measure`` (yaw bias and noise, tilt)."""

    def __init__(self, params: HeadingModelParams, noise: Noise, yaw_bias_rad: float) -> None:
        self.params = params
        self.noise = noise
        self.yaw_bias_rad = yaw_bias_rad

    def restart(self, noise: Noise, yaw_bias_rad: float) -> None:
        self.noise, self.yaw_bias_rad = noise, yaw_bias_rad

    def sample(self, truth: TruthState) -> Quat:
        return heading_measure(self.params, self.yaw_bias_rad, truth.q_WH, self.noise)


# --- camera -------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class CameraFix:
    """What the marker detector reports for one frame (before latency)."""

    angle_x_rad: float
    angle_y_rad: float
    distance_m: float  # from the body origin to the marker, as ArduPilot expects with x/y/z
    size_x_rad: float
    size_y_rad: float
    p_HD_m: Vec3  # marker relative to the head, head FLU axes
    q_HD: Quat


class CameraModel:
    """``camera_capture`` (pinhole, marker detector, losses) and ``camera_latency_s``.

    Reasons a frame is lost are counted in ``lost`` (``LOSS_REASONS``: "frame" is the
    Gilbert–Elliott chain, "burst" the Poisson dropout bursts, "blackout" the scripted and
    injected blackouts). ``marker_size_m`` gives LANDING_TARGET's size_x / size_y.
    """

    def __init__(self, params: CameraModelParams, marker_size_m: float, noise: Noise) -> None:
        self.params = params
        self.marker_size_m = marker_size_m
        self.noise = noise
        self.state = CameraState()
        self._p = params  # with the injected blackouts
        self.frames = 0
        self.lost: dict[str, int] = dict.fromkeys(LOSS_REASONS, 0)

    def restart(self, noise: Noise) -> None:
        """New noise; the frame-loss chain starts good, bursts and blackouts go on."""
        self.noise = noise
        self.state = self.state._replace(frame_lost=False)

    def force_blackout(self, t_s: float, duration_s: float) -> None:
        """A blackout of ``duration_s`` from ``t_s``, added to the scripted ones."""
        live = tuple(b for b in self._p.blackouts if b[0] + b[1] > t_s)
        self._p = replace(self._p, blackouts=(*live, (t_s, duration_s)))

    def capture(self, truth: TruthState, t_s: float) -> CameraFix | None:
        """One frame at ``t_s``: the detector's fix, or None (the reason is counted in ``lost``)."""
        self.frames += 1
        q_WH, q_WD = truth.q_WH, truth.q_WD
        R_WD = mat_from_q(q_WD)
        self.state, fix, reason = camera_capture(
            self._p,
            self.state,
            t_s,
            truth.p_WH_m,
            mat_from_q(q_WH),
            q_WH,
            truth.omega_H_rad_s,
            truth.p_WD_m,
            (R_WD[2], R_WD[5], R_WD[8]),
            q_WD,
            self.noise,
        )
        if fix is None:
            self.lost[reason] += 1
            return None
        size = self.marker_size_m / fix.distance_m
        return CameraFix(
            fix.angle_x_rad, fix.angle_y_rad, fix.distance_m, size, size, fix.p_BD_m, fix.q_BD
        )

    def latency_s(self) -> float:
        """The detector's latency for a fix just captured."""
        return camera_latency_s(self.params, self.noise)
