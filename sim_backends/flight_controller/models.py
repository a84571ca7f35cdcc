"""Sensor models of the emulated sensor head: IMU, GPS, barometer, pinhole camera.

Each model is a small state machine fed with the truth (:mod:`.truth`) at
its own sample times, drawing noise from its own seeded ``random.Random``
(one per sensor, so changing one sensor's rate does not change another's
noise). Values are SI, in the gateway's frames; the emulator converts them to
MAVLink at its edge with :mod:`drivers.mavlink.codec`.

Characteristics follow ``docs/control.md``, "Sensors and estimation" (IMU 200–1000 Hz; GPS 1–10 Hz,
σ 1–3 m horizontal; baro 25–50 Hz, σ 0.1–0.5 m, biased; camera noise ∝ range²,
30–100 ms latency) and, for the IMU densities, the datasheets of common
flight-controller IMUs (Bosch BMI088: accel ≈ 160–190 µg/√Hz, gyro ≈ 0.014 °/s/√Hz;
TDK ICM-42688-P: 70 µg/√Hz, 0.0028 °/s/√Hz); the defaults sit between them.
Discrete white noise per sample is ``density · √rate`` (Kalibr's convention).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from drivers.mavlink.codec import FrameContext
from drivers.mavlink.convert import (
    isa_altitude_m,
    isa_pressure_pa,
    q_conj,
    q_from_axis_angle,
    q_mul,
    q_rotate,
)
from hilmsg.errors import ConfigError
from hilmsg.frames import Quat, Vec3
from hilmsg.sensors import GpsFixType
from sim_backends.flight_controller.truth import GRAVITY_MPS2, TruthState


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ConfigError(f"{name} = {value!r}: must be a positive number")


def _non_negative(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise ConfigError(f"{name} = {value!r}: must be ≥ 0")


def _gauss3(rng: random.Random, sigma: float) -> Vec3:
    if sigma == 0.0:
        return (0.0, 0.0, 0.0)
    g = rng.gauss
    return (g(0.0, sigma), g(0.0, sigma), g(0.0, sigma))


def _add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _norm(a: Vec3) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


# --- IMU ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImuParams:
    rate_hz: float = 250.0  # control.md §4: 200–1000 Hz
    accel_noise_density: float = 1.2e-3  # m/s²/√Hz (≈ 120 µg/√Hz)
    gyro_noise_density: float = 1.5e-4  # rad/s/√Hz (≈ 0.0086 °/s/√Hz)
    accel_bias_sigma_mps2: float = 0.05  # turn-on bias, 1σ per axis
    gyro_bias_sigma_rad_s: float = 0.003  # ≈ 0.17 °/s turn-on bias
    accel_bias_walk: float = 1e-4  # m/s²/√s (bias random walk)
    gyro_bias_walk: float = 1e-5  # rad/s/√s
    temperature_c: float = 35.0  # a flight controller runs warm
    # Output the mean acceleration over each sample interval, from the truth's velocity
    # (what an IMU's delta-velocity integration gives), instead of the instantaneous
    # acceleration. Needed when the truth is piecewise (a robot's discrete motion updates):
    # sampling a stepwise acceleration at its own instants does not integrate back to the
    # velocity, and a scaled cell multiplies that error by 1/scale.
    interval_mean_accel: bool = False

    def __post_init__(self) -> None:
        if not 10.0 <= self.rate_hz <= 2000.0:
            raise ConfigError(f"IMU rate {self.rate_hz!r} Hz: expected 10–2000 Hz")
        for name in (
            "accel_noise_density",
            "gyro_noise_density",
            "accel_bias_sigma_mps2",
            "gyro_bias_sigma_rad_s",
            "accel_bias_walk",
            "gyro_bias_walk",
        ):
            _non_negative(f"IMU {name}", getattr(self, name))


class ImuModel:
    """Specific force ``f_H = R_WHᵀ (a_W + g ẑ)`` and rates ``ω_H``, plus bias and white noise."""

    def __init__(self, params: ImuParams, rng: random.Random) -> None:
        self.params = p = params
        self._rng = rng
        self.accel_bias_mps2 = _gauss3(rng, p.accel_bias_sigma_mps2)
        self.gyro_bias_rad_s = _gauss3(rng, p.gyro_bias_sigma_rad_s)
        self._sigma_a = p.accel_noise_density * math.sqrt(p.rate_hz)
        self._sigma_g = p.gyro_noise_density * math.sqrt(p.rate_hz)
        self._v_prev: Vec3 | None = None

    def sample(self, truth: TruthState, dt_s: float) -> tuple[Vec3, Vec3]:
        p, rng = self.params, self._rng
        sq = math.sqrt(max(dt_s, 0.0))
        self.accel_bias_mps2 = _add(self.accel_bias_mps2, _gauss3(rng, p.accel_bias_walk * sq))
        self.gyro_bias_rad_s = _add(self.gyro_bias_rad_s, _gauss3(rng, p.gyro_bias_walk * sq))
        a = truth.a_WH_mps2
        if p.interval_mean_accel:
            v, v0 = truth.v_WH_mps, self._v_prev
            self._v_prev = v
            if v0 is not None and dt_s > 0.0:
                a = ((v[0] - v0[0]) / dt_s, (v[1] - v0[1]) / dt_s, (v[2] - v0[2]) / dt_s)
        f_W = (a[0], a[1], a[2] + GRAVITY_MPS2)
        f_H = q_rotate(q_conj(truth.q_WH), f_W)
        accel = _add(_add(f_H, self.accel_bias_mps2), _gauss3(rng, self._sigma_a))
        gyro = _add(_add(truth.omega_H_rad_s, self.gyro_bias_rad_s), _gauss3(rng, self._sigma_g))
        return accel, gyro


# --- GPS ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GpsParams:
    rate_hz: float = 5.0  # control.md §4: 1–10 Hz
    sigma_h_m: float = 1.5  # per horizontal axis, 1σ (§4: 1–3 m)
    sigma_v_m: float = 3.0  # vertical is worse than horizontal (VDOP > HDOP)
    sigma_vel_mps: float = 0.1
    correlation_time_s: float = 0.0  # 0: white; > 0: first-order Gauss–Markov error
    latency_s: float = 0.1  # fix time to output (a u-blox M8/M9 at 5 Hz: ~ 0.1 s)
    satellites: int = 14
    dropout_rate_per_min: float = 0.0  # random losses of fix (urban canyon, lab roof)
    dropout_min_s: float = 2.0
    dropout_max_s: float = 6.0

    def __post_init__(self) -> None:
        if not 0.2 <= self.rate_hz <= 20.0:
            raise ConfigError(f"GPS rate {self.rate_hz!r} Hz: expected 0.2–20 Hz")
        for name in ("sigma_h_m", "sigma_v_m", "sigma_vel_mps", "correlation_time_s", "latency_s"):
            _non_negative(f"GPS {name}", getattr(self, name))
        _non_negative("GPS dropout_rate_per_min", self.dropout_rate_per_min)
        if not 0.0 < self.dropout_min_s <= self.dropout_max_s:
            raise ConfigError("GPS dropout durations: need 0 < dropout_min_s ≤ dropout_max_s")


@dataclass(frozen=True, slots=True)
class GpsReading:
    fix: GpsFixType
    p_W_m: Vec3
    v_W_mps: Vec3
    h_acc_m: float
    v_acc_m: float
    satellites: int


class GpsModel:
    def __init__(self, params: GpsParams, rng: random.Random) -> None:
        self.params = params
        self._rng = rng
        self._err: Vec3 = (0.0, 0.0, 0.0)
        self._started = False
        self.dropout_until_s = -math.inf
        self.dropouts = 0

    def force_dropout(self, t_s: float, duration_s: float) -> None:
        self.dropout_until_s = max(self.dropout_until_s, t_s + duration_s)
        self.dropouts += 1

    def in_dropout(self, t_s: float) -> bool:
        return t_s < self.dropout_until_s

    def sample(self, truth: TruthState, t_s: float, dt_s: float) -> GpsReading:
        p, rng = self.params, self._rng
        start = p.dropout_rate_per_min > 0.0 and not self.in_dropout(t_s)
        if start and rng.random() < p.dropout_rate_per_min / 60.0 * dt_s:
            self.force_dropout(t_s, rng.uniform(p.dropout_min_s, p.dropout_max_s))
        sig = (p.sigma_h_m, p.sigma_h_m, p.sigma_v_m)
        if p.correlation_time_s > 0.0 and self._started:
            phi = math.exp(-dt_s / p.correlation_time_s)
            k = math.sqrt(1.0 - phi * phi)
            e = self._err
            g = rng.gauss
            self._err = (
                phi * e[0] + k * g(0.0, sig[0]),
                phi * e[1] + k * g(0.0, sig[1]),
                phi * e[2] + k * g(0.0, sig[2]),
            )
        else:
            self._err = (rng.gauss(0.0, sig[0]), rng.gauss(0.0, sig[1]), rng.gauss(0.0, sig[2]))
        self._started = True
        v_noise = _gauss3(rng, p.sigma_vel_mps)
        if self.in_dropout(t_s):
            zero = (0.0, 0.0, 0.0)
            return GpsReading(GpsFixType.NO_FIX, zero, zero, 99.0, 99.0, 3)
        return GpsReading(
            GpsFixType.FIX_3D,
            _add(truth.p_WH_m, self._err),
            _add(truth.v_WH_mps, v_noise),
            p.sigma_h_m,
            p.sigma_v_m,
            p.satellites,
        )


# --- barometer ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class BaroParams:
    rate_hz: float = 50.0  # control.md §4: 25–50 Hz
    noise_sigma_m: float = 0.3  # §4: σ 0.1–0.5 m
    bias_sigma_m: float = 1.0  # turn-on bias (weather, sensor offset), 1σ
    bias_walk_m: float = 0.02  # m/√s: slow drift of the bias
    temperature_c: float = 30.0

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate_hz <= 200.0:
            raise ConfigError(f"baro rate {self.rate_hz!r} Hz: expected 1–200 Hz")
        for name in ("noise_sigma_m", "bias_sigma_m", "bias_walk_m"):
            _non_negative(f"baro {name}", getattr(self, name))


class BaroModel:
    """Static pressure (ISA) at the head's height plus a drifting bias and white noise (in m)."""

    def __init__(self, params: BaroParams, frame: FrameContext, rng: random.Random) -> None:
        self.params = params
        self._rng = rng
        self.bias_m = rng.gauss(0.0, params.bias_sigma_m) if params.bias_sigma_m > 0 else 0.0
        # Height of W's z = 0 in the standard atmosphere the driver assumes.
        self._z0_altitude_m = isa_altitude_m(frame.baro_ref_pa)

    def mean_pressure_pa(self, truth: TruthState) -> float:
        """Pressure with the bias but without noise (and without advancing the generator)."""
        return isa_pressure_pa(self._z0_altitude_m + truth.p_WH_m[2] + self.bias_m)

    def sample(self, truth: TruthState, dt_s: float) -> tuple[float, float]:
        """``(pressure_pa, temperature_c)``."""
        p, rng = self.params, self._rng
        if p.bias_walk_m > 0.0:
            self.bias_m += rng.gauss(0.0, p.bias_walk_m * math.sqrt(max(dt_s, 0.0)))
        noise = rng.gauss(0.0, p.noise_sigma_m) if p.noise_sigma_m > 0 else 0.0
        h = self._z0_altitude_m + truth.p_WH_m[2] + self.bias_m + noise
        return isa_pressure_pa(h), p.temperature_c


# --- camera -------------------------------------------------------------------------------------

_S = math.sqrt(0.5)
# Camera looking down, image top toward the nose: x_C = right (−y_H), y_C = aft (−x_H),
# z_C = down (−z_H). The convention ArduPilot's AC_PrecLand expects for the image angles.
Q_HC_DOWN: Quat = (0.0, _S, -_S, 0.0)


@dataclass(frozen=True)
class CameraParams:
    rate_hz: float = 30.0  # frames per second of the marker detector
    hfov_deg: float = 70.0
    vfov_deg: float = 55.0
    width_px: int = 640
    pixel_noise_px: float = 0.5  # centroid noise of the marker detector, 1σ
    range_noise_at_1m_m: float = 0.004  # σ of the marker position = k·r² (control.md §4)
    orientation_noise_at_1m_rad: float = 0.005  # σ of the marker attitude = k·r
    min_range_m: float = 0.15
    max_range_m: float = 12.0
    max_incidence_deg: float = 70.0  # marker seen too obliquely is not decoded
    latency_min_s: float = 0.03  # control.md §4: 30–100 ms
    latency_max_s: float = 0.10
    marker_size_m: float = 0.4
    p_HC_m: Vec3 = (0.0, 0.0, -0.05)  # camera 5 cm below the IMU
    q_HC: Quat = Q_HC_DOWN
    # Gilbert–Elliott loss bursts: P(good → bad) and P(bad → good) per frame.
    burst_enter_p: float = 0.01
    burst_exit_p: float = 0.15  # mean burst ≈ 7 frames ≈ 0.2 s
    # Motion blur (the paper's image loss in turbulence): P(lost) = min(1, (|ω| / blur_rate)²).
    blur_rate_rad_s: float = 2.5
    target_num: int = 0

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate_hz <= 120.0:
            raise ConfigError(f"camera rate {self.rate_hz!r} Hz: expected 1–120 Hz")
        if not (0.0 < self.hfov_deg < 180.0 and 0.0 < self.vfov_deg < 180.0):
            raise ConfigError("camera field of view must be within (0, 180) degrees")
        if not 0.0 < self.min_range_m < self.max_range_m:
            raise ConfigError("camera ranges: need 0 < min_range_m < max_range_m")
        if not 0.0 <= self.latency_min_s <= self.latency_max_s:
            raise ConfigError("camera latency: need 0 ≤ latency_min_s ≤ latency_max_s")
        for name in ("burst_enter_p", "burst_exit_p"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"camera {name} = {v!r}: a probability in [0, 1]")
        _positive("camera blur_rate_rad_s", self.blur_rate_rad_s)
        _positive("camera marker_size_m", self.marker_size_m)
        for name in ("pixel_noise_px", "range_noise_at_1m_m", "orientation_noise_at_1m_rad"):
            _non_negative(f"camera {name}", getattr(self, name))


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
    """Pinhole camera + marker detector: field of view, range, incidence, noise, loss bursts."""

    def __init__(self, params: CameraParams, rng: random.Random) -> None:
        self.params = p = params
        self._rng = rng
        self._tan_hx = math.tan(math.radians(0.5 * p.hfov_deg))
        self._tan_hy = math.tan(math.radians(0.5 * p.vfov_deg))
        self._cos_inc = math.cos(math.radians(p.max_incidence_deg))
        self._sigma_px_rad = p.pixel_noise_px * math.radians(p.hfov_deg) / p.width_px
        self.in_burst = False
        self.blackout_until_s = -math.inf
        self.frames = 0
        self.lost: dict[str, int] = dict.fromkeys(
            ("behind", "fov", "range", "incidence", "burst", "blur", "blackout"), 0
        )

    def force_blackout(self, t_s: float, duration_s: float) -> None:
        self.blackout_until_s = max(self.blackout_until_s, t_s + duration_s)

    def geometry(self, truth: TruthState) -> tuple[Vec3, Vec3]:
        """``(p_CD, p_WC)``: the deck centre in camera axes, and the camera in W."""
        p = self.params
        p_WC = _add(truth.p_WH_m, q_rotate(truth.q_WH, p.p_HC_m))
        q_WC = q_mul(truth.q_WH, p.q_HC)
        return q_rotate(q_conj(q_WC), _sub(truth.p_WD_m, p_WC)), p_WC

    def visible(self, truth: TruthState) -> str:
        """``""`` when the marker is in view and decodable, else the reason it is not."""
        p = self.params
        p_CD, p_WC = self.geometry(truth)
        x, y, z = p_CD
        if z <= 0.0:
            return "behind"
        if abs(x) > self._tan_hx * z or abs(y) > self._tan_hy * z:
            return "fov"
        r = _norm(p_CD)
        if not p.min_range_m <= r <= p.max_range_m:
            return "range"
        n_W = q_rotate(truth.q_WD, (0.0, 0.0, 1.0))
        u = _sub(p_WC, truth.p_WD_m)
        if (n_W[0] * u[0] + n_W[1] * u[1] + n_W[2] * u[2]) / r < self._cos_inc:
            return "incidence"
        return ""

    def capture(self, truth: TruthState, t_s: float) -> CameraFix | None:
        """One frame at ``t_s``: the detector's fix, or None (the reason is counted in ``lost``)."""
        p, rng = self.params, self._rng
        self.frames += 1
        # The burst chain runs every frame, whether or not the marker is in view.
        if self.in_burst:
            self.in_burst = rng.random() >= p.burst_exit_p
        else:
            self.in_burst = rng.random() < p.burst_enter_p
        reason = self.visible(truth)
        if not reason and t_s < self.blackout_until_s:
            reason = "blackout"
        if not reason and self.in_burst:
            reason = "burst"
        if not reason:
            w = _norm(truth.omega_H_rad_s) / p.blur_rate_rad_s
            if rng.random() < min(1.0, w * w):
                reason = "blur"
        if reason:
            self.lost[reason] += 1
            return None
        p_CD, _ = self.geometry(truth)
        r = _norm(p_CD)
        meas = _add(p_CD, _gauss3(rng, p.range_noise_at_1m_m * r * r))
        sp = self._sigma_px_rad
        ax = math.atan2(meas[0], meas[2]) + (rng.gauss(0.0, sp) if sp > 0 else 0.0)
        ay = math.atan2(meas[1], meas[2]) + (rng.gauss(0.0, sp) if sp > 0 else 0.0)
        p_HD = _add(p.p_HC_m, q_rotate(p.q_HC, meas))
        q_HD = q_mul(q_conj(truth.q_WH), truth.q_WD)
        sig_o = p.orientation_noise_at_1m_rad * r
        if sig_o > 0.0:
            q_HD = q_mul(q_HD, q_from_axis_angle(_gauss3(rng, 1.0), rng.gauss(0.0, sig_o)))
        size = p.marker_size_m / r
        return CameraFix(ax, ay, _norm(p_HD), size, size, p_HD, q_HD)
