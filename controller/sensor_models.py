"""Offline sensor models: what the flight computer would receive, made from the simulated truth.

Pure functions of (parameters, sensor state, truth, noise): no clock, no I/O.
Randomness comes from a :class:`Noise` built on a seeded ``numpy`` generator
and passed in, so the live emulator can drive the same functions with its
own generator. Values are SI in the project's frames (W: z up; B: FLU), and
the simulation wraps them into the ``hilmsg.sensors`` messages the flight
computer consumes, exactly as the MAVLink driver does on the real path.

Characteristics (``docs/control.md``, "Sensors and estimation"; the same defaults as the
emulated flight controller in ``sim_backends/flight_controller``):

========  =====================================================================
IMU       200–1000 Hz; white noise density (accel 1.2e-3 m/s²/√Hz, gyro
          1.5e-4 rad/s/√Hz, between a Bosch BMI088 and a TDK ICM-42688-P),
          turn-on bias and bias random walk. Discrete σ = density·√rate.
GPS       5 Hz, σ 1.5 m horizontal, 3 m vertical, 0.1 m/s velocity, 0.1 s
          latency; optional Gauss–Markov correlation; random and scripted
          outages (the fix becomes NO_FIX).
Baro      50 Hz, σ 0.3 m, turn-on bias σ 1 m, bias random walk.
Heading   10 Hz attitude from the flight controller; only its yaw (compass) is
          used: bias σ 1°, noise σ 0.5°.
Camera    30 Hz pinhole looking down, FOV 70° × 55°, range 0.15–12 m, marker
          decoded up to 70° incidence; noise σ = k·r² (k = 4 mm at 1 m) on the
          relative position plus 0.5 px centroid noise; latency 30–100 ms;
          frame-level Gilbert–Elliott losses, dropout bursts (Poisson
          arrivals, durations up to 2 s), scripted blackouts, motion blur.
Deck      a coarse report of the deck position (ship GPS or survey): 1 Hz,
report    σ 2 m, 0.5 s late.
========  =====================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from controller.params import GRAVITY_MPS2
from controller.so3 import Mat3, Quat, mat_t_vec, mat_vec, q_conj, q_from_rotvec, q_mul
from hilmsg.errors import ConfigError

Vec3 = tuple[float, float, float]
Interval = tuple[float, float]  # (start_s, duration_s)

_ZERO: Vec3 = (0.0, 0.0, 0.0)


class Noise:
    """Standard normal and uniform draws from a seeded generator, handed out in blocks.

    One draw costs ~50 ns instead of ~0.5 µs for a scalar call into numpy.
    """

    __slots__ = ("_block", "_i", "_j", "_n", "_rng", "_u")

    def __init__(self, rng: np.random.Generator, block: int = 4096) -> None:
        self._rng = rng
        self._block = block
        self._n: list[float] = []
        self._u: list[float] = []
        self._i = self._j = 0

    def normal(self) -> float:
        if self._i >= len(self._n):
            self._n = self._rng.standard_normal(self._block).tolist()
            self._i = 0
        v = self._n[self._i]
        self._i += 1
        return v

    def normal3(self, sigma: float) -> Vec3:
        if sigma == 0.0:
            return _ZERO
        n = self.normal
        return (sigma * n(), sigma * n(), sigma * n())

    def take(self, k: int) -> list[float]:
        """k standard normals at once."""
        i = self._i
        if i + k > len(self._n):
            self._n = self._rng.standard_normal(max(self._block, k)).tolist()
            i = 0
        self._i = i + k
        return self._n[i : i + k]

    def uniform(self, lo: float = 0.0, hi: float = 1.0) -> float:
        if self._j >= len(self._u):
            self._u = self._rng.random(self._block).tolist()
            self._j = 0
        v = self._u[self._j]
        self._j += 1
        return lo + (hi - lo) * v


def flight_seed_sequences(seed: int) -> list[np.random.SeedSequence]:
    """(sea, dispersions, sensors): the three independent streams of flight ``seed``
    (``controller.scenario_spec.realize``)."""
    return np.random.SeedSequence([seed, 0x48494C]).spawn(3)


def sensor_seed_of(seed: int) -> np.random.SeedSequence:
    """The sensor-noise stream of flight ``seed`` (``Realization.sensor_seed``): what an
    emulated flight controller told ``SIM_SEED = seed`` draws its noise from, so that the
    cell's flight and the simulation of the seed share their sensors' turn-on biases."""
    return flight_seed_sequences(seed)[2]


def _nonneg(owner: str, **values: float) -> None:
    for name, v in values.items():
        if not (math.isfinite(v) and v >= 0.0):
            raise ConfigError(f"{owner}.{name} = {v!r}: must be a finite number ≥ 0")


def _intervals(owner: str, items: tuple[Interval, ...]) -> None:
    for start, duration in items:
        if not (math.isfinite(start) and duration > 0.0):
            raise ConfigError(f"{owner}: interval ({start}, {duration}) needs a duration > 0")


def in_intervals(t_s: float, items: tuple[Interval, ...]) -> bool:
    return any(s <= t_s < s + d for s, d in items)


def _add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _norm(a: Vec3) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


# --- IMU ----------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ImuModelParams:
    rate_hz: float = 250.0
    accel_noise_density: float = 1.2e-3  # m/s²/√Hz
    gyro_noise_density: float = 1.5e-4  # rad/s/√Hz
    accel_bias_sigma_mps2: float = 0.05  # turn-on bias, 1σ per axis
    gyro_bias_sigma_rad_s: float = 0.003
    accel_bias_walk: float = 1e-4  # m/s²/√s
    gyro_bias_walk: float = 1e-5  # rad/s/√s

    def __post_init__(self) -> None:
        if not 100.0 <= self.rate_hz <= 2000.0:
            raise ConfigError(f"imu.rate_hz = {self.rate_hz!r}: expected 100–2000 Hz")
        _nonneg(
            "imu",
            accel_noise_density=self.accel_noise_density,
            gyro_noise_density=self.gyro_noise_density,
            accel_bias_sigma_mps2=self.accel_bias_sigma_mps2,
            gyro_bias_sigma_rad_s=self.gyro_bias_sigma_rad_s,
            accel_bias_walk=self.accel_bias_walk,
            gyro_bias_walk=self.gyro_bias_walk,
        )


class ImuBias(NamedTuple):
    accel_B_mps2: Vec3
    gyro_B_rad_s: Vec3


def imu_initial_bias(p: ImuModelParams, noise: Noise) -> ImuBias:
    return ImuBias(noise.normal3(p.accel_bias_sigma_mps2), noise.normal3(p.gyro_bias_sigma_rad_s))


def specific_force_B(R_WB: Mat3, a_W: Vec3) -> Vec3:
    """f_B = R_WBᵀ·(a_W + g·e_z): what an accelerometer measures (z up)."""
    return mat_t_vec(R_WB, (a_W[0], a_W[1], a_W[2] + GRAVITY_MPS2))


def imu_measure(
    p: ImuModelParams, bias: ImuBias, f_B: Vec3, omega_B: Vec3, dt_s: float, noise: Noise
) -> tuple[ImuBias, Vec3, Vec3]:
    """(new bias, accel, gyro) for the true specific force and body rate over one sample."""
    sq = math.sqrt(max(dt_s, 0.0))
    n0, n1, n2, n3, n4, n5, n6, n7, n8, n9, n10, n11 = noise.take(12)
    wa, wg = p.accel_bias_walk * sq, p.gyro_bias_walk * sq
    a0, a1, a2 = bias.accel_B_mps2
    g0, g1, g2 = bias.gyro_B_rad_s
    ba = (a0 + wa * n0, a1 + wa * n1, a2 + wa * n2)
    bg = (g0 + wg * n3, g1 + wg * n4, g2 + wg * n5)
    sa = p.accel_noise_density * math.sqrt(p.rate_hz)
    sg = p.gyro_noise_density * math.sqrt(p.rate_hz)
    accel = (f_B[0] + ba[0] + sa * n6, f_B[1] + ba[1] + sa * n7, f_B[2] + ba[2] + sa * n8)
    gyro = (
        omega_B[0] + bg[0] + sg * n9,
        omega_B[1] + bg[1] + sg * n10,
        omega_B[2] + bg[2] + sg * n11,
    )
    return ImuBias(ba, bg), accel, gyro


# --- GPS ----------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class GpsModelParams:
    rate_hz: float = 5.0
    sigma_h_m: float = 1.5  # per horizontal axis, 1σ
    sigma_v_m: float = 3.0
    sigma_vel_mps: float = 0.1
    correlation_time_s: float = 0.0  # 0: white; > 0: first-order Gauss–Markov position error
    latency_s: float = 0.1  # measurement to delivery
    satellites: int = 14
    dropout_rate_per_min: float = 0.0  # random losses of fix
    dropout_min_s: float = 2.0
    dropout_max_s: float = 6.0
    outages: tuple[Interval, ...] = ()  # scripted losses (start_s, duration_s)

    def __post_init__(self) -> None:
        if not 0.2 <= self.rate_hz <= 20.0:
            raise ConfigError(f"gps.rate_hz = {self.rate_hz!r}: expected 0.2–20 Hz")
        _nonneg(
            "gps",
            sigma_h_m=self.sigma_h_m,
            sigma_v_m=self.sigma_v_m,
            sigma_vel_mps=self.sigma_vel_mps,
            correlation_time_s=self.correlation_time_s,
            latency_s=self.latency_s,
            dropout_rate_per_min=self.dropout_rate_per_min,
        )
        if not 0.0 < self.dropout_min_s <= self.dropout_max_s:
            raise ConfigError("gps: need 0 < dropout_min_s ≤ dropout_max_s")
        _intervals("gps.outages", self.outages)


class GpsState(NamedTuple):
    error_W_m: Vec3 = _ZERO
    dropout_until_s: float = -math.inf
    started: bool = False


class GpsReading(NamedTuple):
    valid: bool  # False: no fix (outage)
    p_W_m: Vec3
    v_W_mps: Vec3


def gps_measure(
    p: GpsModelParams, s: GpsState, t_s: float, p_W: Vec3, v_W: Vec3, dt_s: float, noise: Noise
) -> tuple[GpsState, GpsReading]:
    until = s.dropout_until_s
    start = p.dropout_rate_per_min > 0.0 and t_s >= until
    if start and noise.uniform() < p.dropout_rate_per_min / 60.0 * dt_s:
        until = t_s + noise.uniform(p.dropout_min_s, p.dropout_max_s)
    sig = (p.sigma_h_m, p.sigma_h_m, p.sigma_v_m)
    n = noise.normal
    if p.correlation_time_s > 0.0 and s.started:
        phi = math.exp(-dt_s / p.correlation_time_s)
        k = math.sqrt(1.0 - phi * phi)
        e = s.error_W_m
        err = (
            phi * e[0] + k * sig[0] * n(),
            phi * e[1] + k * sig[1] * n(),
            phi * e[2] + k * sig[2] * n(),
        )
    else:
        err = (sig[0] * n(), sig[1] * n(), sig[2] * n())
    vel = _add(v_W, noise.normal3(p.sigma_vel_mps))
    state = GpsState(err, until, True)
    if t_s < until or in_intervals(t_s, p.outages):
        return state, GpsReading(False, _ZERO, _ZERO)
    return state, GpsReading(True, _add(p_W, err), vel)


# --- barometer ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class BaroModelParams:
    rate_hz: float = 50.0
    noise_sigma_m: float = 0.3
    bias_sigma_m: float = 1.0  # turn-on bias
    bias_walk_m: float = 0.005  # m/√s
    reference_pressure_pa: float = 101325.0  # pressure at W's z = 0
    temperature_c: float = 30.0

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate_hz <= 200.0:
            raise ConfigError(f"baro.rate_hz = {self.rate_hz!r}: expected 1–200 Hz")
        _nonneg(
            "baro",
            noise_sigma_m=self.noise_sigma_m,
            bias_sigma_m=self.bias_sigma_m,
            bias_walk_m=self.bias_walk_m,
        )


def isa_pressure_pa(altitude_m: float, p0_pa: float = 101325.0) -> float:
    """ISA troposphere: p = p0·(1 − 2.25577e-5·h)^5.25588."""
    return float(p0_pa * (1.0 - 2.25577e-5 * altitude_m) ** 5.25588)


def baro_measure(
    p: BaroModelParams, bias_m: float, z_W_m: float, dt_s: float, noise: Noise
) -> tuple[float, float, float]:
    """(new bias, altitude, pressure) at true height z (W)."""
    if p.bias_walk_m > 0.0:
        bias_m += p.bias_walk_m * math.sqrt(max(dt_s, 0.0)) * noise.normal()
    alt = z_W_m + bias_m + p.noise_sigma_m * noise.normal()
    return bias_m, alt, isa_pressure_pa(alt, p.reference_pressure_pa)


# --- heading (the flight controller's attitude, yaw used as a compass) ---------------------------


@dataclass(frozen=True, slots=True)
class HeadingModelParams:
    rate_hz: float = 10.0
    yaw_bias_sigma_rad: float = math.radians(1.0)
    yaw_noise_sigma_rad: float = math.radians(0.5)
    tilt_noise_sigma_rad: float = math.radians(0.2)

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate_hz <= 250.0:
            raise ConfigError(f"heading.rate_hz = {self.rate_hz!r}: expected 1–250 Hz")
        _nonneg(
            "heading",
            yaw_bias_sigma_rad=self.yaw_bias_sigma_rad,
            yaw_noise_sigma_rad=self.yaw_noise_sigma_rad,
            tilt_noise_sigma_rad=self.tilt_noise_sigma_rad,
        )


def heading_measure(p: HeadingModelParams, yaw_bias_rad: float, q_WB: Quat, noise: Noise) -> Quat:
    """The attitude with a yaw error (bias + noise) about W's z and a small tilt error."""
    e_yaw = yaw_bias_rad + p.yaw_noise_sigma_rad * noise.normal()
    st = p.tilt_noise_sigma_rad
    dq_W = q_from_rotvec((st * noise.normal(), st * noise.normal(), e_yaw))
    return q_mul(dq_W, q_WB)


# --- camera (pinhole, marker detector) ----------------------------------------------------------

# Camera looking down, image top toward the nose: x_C right (−y_B), y_C aft (−x_B), z_C down.
R_BC_DOWN: Mat3 = (0.0, -1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0)


@dataclass(frozen=True, slots=True)
class CameraModelParams:
    rate_hz: float = 30.0
    hfov_deg: float = 70.0
    vfov_deg: float = 55.0
    width_px: int = 640
    pixel_noise_px: float = 0.5
    range_noise_at_1m_m: float = 0.004  # σ = k·r² per axis
    orientation_noise_at_1m_rad: float = 0.005  # σ = k·r
    min_range_m: float = 0.15
    max_range_m: float = 12.0
    max_incidence_deg: float = 70.0
    latency_min_s: float = 0.03
    latency_max_s: float = 0.10
    p_BC_m: Vec3 = (0.0, 0.0, -0.05)  # camera 5 cm below the centre of mass
    # Frame-level Gilbert–Elliott losses: P(good → bad), P(bad → good) per frame.
    frame_loss_enter_p: float = 0.01
    frame_loss_exit_p: float = 0.3
    # Dropout bursts: Poisson arrivals (per minute), durations uniform in [min, max] s.
    burst_rate_per_min: float = 0.0
    burst_min_s: float = 0.3
    burst_max_s: float = 2.0
    blackouts: tuple[Interval, ...] = ()  # scripted losses (start_s, duration_s)
    blur_rate_rad_s: float = 2.5  # P(lost) = min(1, (|ω|/blur_rate)²)
    target_id: int = 0

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate_hz <= 120.0:
            raise ConfigError(f"camera.rate_hz = {self.rate_hz!r}: expected 1–120 Hz")
        if not (0.0 < self.hfov_deg < 180.0 and 0.0 < self.vfov_deg < 180.0):
            raise ConfigError("camera field of view must be within (0, 180) degrees")
        if not 0.0 < self.min_range_m < self.max_range_m:
            raise ConfigError("camera: need 0 < min_range_m < max_range_m")
        if not 0.0 <= self.latency_min_s <= self.latency_max_s <= 0.5:
            raise ConfigError("camera: need 0 ≤ latency_min_s ≤ latency_max_s ≤ 0.5 s")
        if not 0.0 < self.burst_min_s <= self.burst_max_s:
            raise ConfigError("camera: need 0 < burst_min_s ≤ burst_max_s")
        for name in ("frame_loss_enter_p", "frame_loss_exit_p"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"camera.{name} = {v!r}: a probability in [0, 1]")
        _nonneg(
            "camera",
            pixel_noise_px=self.pixel_noise_px,
            range_noise_at_1m_m=self.range_noise_at_1m_m,
            orientation_noise_at_1m_rad=self.orientation_noise_at_1m_rad,
            burst_rate_per_min=self.burst_rate_per_min,
            blur_rate_rad_s=self.blur_rate_rad_s,
        )
        _intervals("camera.blackouts", self.blackouts)


class CameraState(NamedTuple):
    frame_lost: bool = False  # Gilbert–Elliott chain state
    burst_until_s: float = -math.inf
    bursts: int = 0


class CameraFix(NamedTuple):
    """A decoded marker in one frame (before latency)."""

    angle_x_rad: float
    angle_y_rad: float
    distance_m: float
    p_BD_m: Vec3  # deck centre relative to the body origin, body axes
    q_BD: Quat


LOSS_REASONS = ("behind", "fov", "range", "incidence", "frame", "burst", "blackout", "blur")


def camera_geometry(p: CameraModelParams, p_WB: Vec3, R_WB: Mat3, p_WD: Vec3) -> tuple[Vec3, Vec3]:
    """(p_CD in camera axes, p_WC): the deck centre seen from the camera, the camera in W."""
    p_WC = _add(p_WB, mat_vec(R_WB, p.p_BC_m))
    p_BCD = mat_t_vec(R_WB, _sub(p_WD, p_WC))  # camera → deck, body axes
    return mat_t_vec(R_BC_DOWN, p_BCD), p_WC


def camera_capture(
    p: CameraModelParams,
    s: CameraState,
    t_s: float,
    p_WB: Vec3,
    R_WB: Mat3,
    q_WB: Quat,
    omega_B: Vec3,
    p_WD: Vec3,
    n_WD: Vec3,
    q_WD: Quat,
    noise: Noise,
) -> tuple[CameraState, CameraFix | None, str]:
    """One frame at ``t_s``: (state, fix or None, "" or the reason it was lost).

    ``n_WD`` is the deck's normal in W (for the incidence test).
    """
    dt = 1.0 / p.rate_hz
    # The loss processes run every frame, seen or not.
    lost = s.frame_lost
    lost = (
        noise.uniform() >= p.frame_loss_exit_p if lost else noise.uniform() < p.frame_loss_enter_p
    )
    until, bursts = s.burst_until_s, s.bursts
    start = p.burst_rate_per_min > 0.0 and t_s >= until
    if start and noise.uniform() < p.burst_rate_per_min / 60.0 * dt:
        until = t_s + noise.uniform(p.burst_min_s, p.burst_max_s)
        bursts += 1
    state = CameraState(lost, until, bursts)

    p_CD, p_WC = camera_geometry(p, p_WB, R_WB, p_WD)
    x, y, z = p_CD
    r = _norm(p_CD)
    reason = ""
    if z <= 0.0:
        reason = "behind"
    elif (
        abs(x) > math.tan(math.radians(0.5 * p.hfov_deg)) * z
        or abs(y) > math.tan(math.radians(0.5 * p.vfov_deg)) * z
    ):
        reason = "fov"
    elif not p.min_range_m <= r <= p.max_range_m:
        reason = "range"
    else:
        u = _sub(p_WC, p_WD)
        if (n_WD[0] * u[0] + n_WD[1] * u[1] + n_WD[2] * u[2]) / r < math.cos(
            math.radians(p.max_incidence_deg)
        ):
            reason = "incidence"
    if not reason:
        if in_intervals(t_s, p.blackouts):
            reason = "blackout"
        elif t_s < until:
            reason = "burst"
        elif lost:
            reason = "frame"
        elif p.blur_rate_rad_s > 0.0:
            w = _norm(omega_B) / p.blur_rate_rad_s
            if noise.uniform() < min(1.0, w * w):
                reason = "blur"
    if reason:
        return state, None, reason

    meas = _add(p_CD, noise.normal3(p.range_noise_at_1m_m * r * r))
    sp = p.pixel_noise_px * math.radians(p.hfov_deg) / p.width_px
    ax = math.atan2(meas[0], meas[2]) + sp * noise.normal()
    ay = math.atan2(meas[1], meas[2]) + sp * noise.normal()
    # Pixel noise moves the ray: rebuild the measured vector from the noisy angles at its range.
    rz = meas[2]
    ray = (math.tan(ax) * rz, math.tan(ay) * rz, rz)
    p_BD = _add(p.p_BC_m, mat_vec(R_BC_DOWN, ray))
    q_BD = q_mul(q_conj(q_WB), q_WD)
    so = p.orientation_noise_at_1m_rad * r
    if so > 0.0:
        q_BD = q_mul(q_BD, q_from_rotvec(noise.normal3(so)))
    return state, CameraFix(ax, ay, _norm(p_BD), p_BD, q_BD), ""


def camera_latency_s(p: CameraModelParams, noise: Noise) -> float:
    return noise.uniform(p.latency_min_s, p.latency_max_s)


# --- deck position report -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class DeckReportParams:
    rate_hz: float = 1.0
    sigma_p_m: float = 2.0  # horizontal, per axis, 1σ (a ship's GPS); cm for a surveyed pad
    sigma_z_m: float = 0.3  # vertical: the deck's height above the water is known
    sigma_v_mps: float = 0.1
    latency_s: float = 0.5
    # A ship's GPS error wanders slowly: first-order Gauss–Markov (0: white).
    correlation_time_s: float = 30.0

    def __post_init__(self) -> None:
        if not 0.05 <= self.rate_hz <= 50.0:
            raise ConfigError(f"deck_report.rate_hz = {self.rate_hz!r}: expected 0.05–50 Hz")
        _nonneg(
            "deck_report",
            sigma_p_m=self.sigma_p_m,
            sigma_z_m=self.sigma_z_m,
            sigma_v_mps=self.sigma_v_mps,
            latency_s=self.latency_s,
            correlation_time_s=self.correlation_time_s,
        )


def deck_report_measure(
    p: DeckReportParams,
    error: Vec3 | None,
    p_WD_mean: Vec3,
    v_WD_mean: Vec3,
    noise: Noise,
) -> tuple[Vec3, Vec3, Vec3]:
    """(new error, reported position, reported velocity) of the deck's mean motion.

    A ship's GPS sees no heave. ``error`` is the previous report's position
    error (None for the first: drawn from the stationary distribution).
    """
    n = noise.normal
    sig = (p.sigma_p_m, p.sigma_p_m, p.sigma_z_m)
    if error is None or p.correlation_time_s == 0.0:
        err = (sig[0] * n(), sig[1] * n(), sig[2] * n())
    else:
        phi = math.exp(-1.0 / (p.rate_hz * p.correlation_time_s))
        k = math.sqrt(1.0 - phi * phi)
        err = tuple(phi * error[i] + k * sig[i] * n() for i in range(3))  # type: ignore[assignment]
    return err, _add(p_WD_mean, err), _add(v_WD_mean, noise.normal3(p.sigma_v_mps))
