"""Error-state EKF of the vehicle: IMU propagation; GPS, baro, heading and camera updates.

Nominal state (``x``, 18 floats): position p and velocity v in W, attitude
q_WB (w, x, y, z), accelerometer bias b_a and gyro bias b_g (body), the
barometer's bias b_baro (m) and the heading sensor's yaw bias b_ψ (rad).
Error state (17): δp, δv, δθ (local: R = R̂·Exp(δθ)), δb_a, δb_g, δb_baro, δb_ψ.

Propagation at every IMU sample (specific force f, rate ω; z up)::

    a = R̂·(f − b̂_a) − g·e_z,  p += v·dt + ½·a·dt²,  v += a·dt,  q ← q ⊗ Exp((ω − b̂_g)·dt)
    F: δp += δv·dt;  δv += (−R̂[f − b̂_a]×·δθ − R̂·δb_a)·dt;
       δθ ← Exp(−(ω − b̂_g)·dt)·δθ − δb_g·dt

with white-noise densities for the velocity and angle random walks and
random walks for the biases (``Q = σ²·dt``). Updates, each gated by the
χ² test of its normalised innovation squared (NIS):

* GPS position (3) and velocity (3), R from the fix's accuracies;
* barometric altitude: ``z + b_baro``;
* heading (the flight controller's yaw, a compass): ``ψ + b_ψ``;
* the camera's deck fix when the deck's world position is known (a surveyed
  pad): ``p_BD = R̂ᵀ·(p_WD − p̂)``, R from the camera's range-dependent noise
  plus the survey's.

Latency: every propagation writes (t, p, v, q) into a ring buffer, the IMU
history. A measurement stamped at its capture time t_m is compared with the
state of that time (innovation from the past); the correction is applied
to the present state with the present covariance (over 30–200 ms the error
state barely changes: δp moves by δv·Δt, millimetres). Measurements older
than the buffer are refused and counted.

Kernels are compiled with numba on preallocated arrays: a propagation costs
~1–2 µs, a 3-D update ~1 µs, with no allocation per cycle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from controller._jit import jit
from controller.params import GRAVITY_MPS2
from controller.so3 import Quat, euler_from_q, q_from_euler
from hilmsg.errors import ConfigError

Vec3 = tuple[float, float, float]

NX = 18  # nominal
NE = 17  # error
# Nominal indices.
XP, XV, XQ, XBA, XBG, XBB, XBY = 0, 3, 6, 10, 13, 16, 17
# Error indices.
EP, EV, ETH, EBA, EBG, EBB, EBY = 0, 3, 6, 9, 12, 15, 16
HIST_COLS = 11  # t, p(3), v(3), q(4)

# χ² quantiles at 0.999 for 1, 2, 3 degrees of freedom.
CHI2_999 = (0.0, 10.828, 13.816, 16.266)


@dataclass(frozen=True, slots=True)
class EskfParams:
    """Noise model and gates of the vehicle filter (SI; densities per √Hz, walks per √s)."""

    accel_noise_density: float = 1.5e-3  # m/s²/√Hz (sensor 1.2e-3, with margin)
    gyro_noise_density: float = 2.0e-4  # rad/s/√Hz (sensor 1.5e-4)
    accel_bias_walk: float = 2e-4  # m/s²/√s
    gyro_bias_walk: float = 2e-5  # rad/s/√s
    baro_bias_walk: float = 0.01  # m/√s
    heading_bias_walk: float = 1e-4  # rad/√s
    init_velocity_sigma_mps: float = 0.3
    init_tilt_sigma_rad: float = math.radians(2.0)
    init_yaw_sigma_rad: float = math.radians(3.0)
    init_accel_bias_sigma: float = 0.08
    init_gyro_bias_sigma: float = 0.005
    init_baro_bias_sigma_m: float = 1.0  # the barometer's turn-on bias
    heading_bias_sigma_rad: float = math.radians(1.5)  # prior of the compass bias
    gps_velocity_sigma_mps: float = 0.12
    gps_min_sigma_m: float = 0.3  # floor on the fix's reported accuracy
    baro_sigma_m: float = 0.35
    heading_sigma_rad: float = math.radians(0.7)
    camera_sigma_at_1m_m: float = 0.005  # σ = k·r² + floor (camera noise, known from its model)
    camera_sigma_floor_m: float = 0.003
    camera_angle_sigma_rad: float = 0.002  # ray noise, adds σ·r
    gate_probability: str = "0.999"  # the χ² quantile of every gate
    history_s: float = 1.0  # length of the IMU history buffer
    imu_rate_hz: float = 250.0  # sizes the buffer

    def __post_init__(self) -> None:
        for name in (
            "accel_noise_density",
            "gyro_noise_density",
            "baro_sigma_m",
            "heading_sigma_rad",
            "gps_velocity_sigma_mps",
            "history_s",
            "imu_rate_hz",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"eskf.{name} = {v!r}: must be > 0")
        if self.gate_probability != "0.999":
            raise ConfigError("eskf.gate_probability: only 0.999 is tabulated")


class NavEstimate(NamedTuple):
    """The vehicle estimate at the last IMU sample (W, SI) and its 1σ."""

    t_s: float
    p_W: Vec3
    v_W: Vec3
    q_WB: Quat
    euler: Vec3
    omega_B: Vec3  # gyro minus estimated bias
    a_W: Vec3  # estimated acceleration (not specific force)
    sigma_p: Vec3
    sigma_v: Vec3
    sigma_att: Vec3  # δθ (body axes), rad


# --- kernels ------------------------------------------------------------------------------------


@jit
def _rotmat(q: np.ndarray, off: int, R: np.ndarray) -> None:
    w, x, y, z = q[off], q[off + 1], q[off + 2], q[off + 3]
    R[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[0, 1] = 2.0 * (x * y - w * z)
    R[0, 2] = 2.0 * (x * z + w * y)
    R[1, 0] = 2.0 * (x * y + w * z)
    R[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[1, 2] = 2.0 * (y * z - w * x)
    R[2, 0] = 2.0 * (x * z - w * y)
    R[2, 1] = 2.0 * (y * z + w * x)
    R[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@jit
def _qmul_rotvec(x: np.ndarray, off: int, rx: float, ry: float, rz: float) -> None:
    """x[off:off+4] ← x[off:off+4] ⊗ Exp(r), normalised."""
    a = math.sqrt(rx * rx + ry * ry + rz * rz)
    if a < 1e-12:
        bw, bx, by, bz = 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
    else:
        s = math.sin(0.5 * a) / a
        bw, bx, by, bz = math.cos(0.5 * a), s * rx, s * ry, s * rz
    aw, ax, ay, az = x[off], x[off + 1], x[off + 2], x[off + 3]
    w = aw * bw - ax * bx - ay * by - az * bz
    qx = aw * bx + ax * bw + ay * bz - az * by
    qy = aw * by - ax * bz + ay * bw + az * bx
    qz = aw * bz + ax * by - ay * bx + az * bw
    n = math.sqrt(w * w + qx * qx + qy * qy + qz * qz)
    x[off], x[off + 1], x[off + 2], x[off + 3] = w / n, qx / n, qy / n, qz / n


@jit
def hist_write(hist: np.ndarray, head: np.ndarray, t: float, x: np.ndarray) -> None:
    """Append (t, p, v, q) to the ring buffer; ``head`` = [next index, count]."""
    i = head[0]
    hist[i, 0] = t
    for k in range(10):
        hist[i, 1 + k] = x[k]
    n = hist.shape[0]
    head[0] = (i + 1) % n
    if head[1] < n:
        head[1] += 1


@jit
def eskf_predict(
    x: np.ndarray,
    P: np.ndarray,
    fx: float,
    fy: float,
    fz: float,
    wx: float,
    wy: float,
    wz: float,
    dt: float,
    qn: np.ndarray,
    R: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    acc: np.ndarray,
    hist: np.ndarray,
    head: np.ndarray,
    t: float,
) -> None:
    """Propagate nominal state and covariance by one IMU sample, and record it in the history.

    ``qn`` = (σa², σg², σba², σbg², σbb², σbψ²) as continuous densities;
    R, A, B are scratch (3×3, NE×NE, NE×NE). ``acc`` ← (estimated a_W, ω − b̂_g).
    """
    g = 9.80665
    _rotmat(x, XQ, R)
    cx, cy, cz = fx - x[XBA], fy - x[XBA + 1], fz - x[XBA + 2]
    acc[3], acc[4], acc[5] = wx - x[XBG], wy - x[XBG + 1], wz - x[XBG + 2]
    ox, oy, oz = (wx - x[XBG]) * dt, (wy - x[XBG + 1]) * dt, (wz - x[XBG + 2]) * dt
    ax = R[0, 0] * cx + R[0, 1] * cy + R[0, 2] * cz
    ay = R[1, 0] * cx + R[1, 1] * cy + R[1, 2] * cz
    az = R[2, 0] * cx + R[2, 1] * cy + R[2, 2] * cz - g
    acc[0], acc[1], acc[2] = ax, ay, az
    h2 = 0.5 * dt * dt
    x[0] += x[3] * dt + ax * h2
    x[1] += x[4] * dt + ay * h2
    x[2] += x[5] * dt + az * h2
    x[3] += ax * dt
    x[4] += ay * dt
    x[5] += az * dt
    _qmul_rotvec(x, XQ, ox, oy, oz)

    # M = −R·[c]×·dt (δv ← δθ), N = −R·dt (δv ← δb_a), T = Exp(−o) ≈ I − [o]× + ½[o]×².
    m00 = -(R[0, 1] * cz - R[0, 2] * cy) * dt
    m01 = -(-R[0, 0] * cz + R[0, 2] * cx) * dt
    m02 = -(R[0, 0] * cy - R[0, 1] * cx) * dt
    m10 = -(R[1, 1] * cz - R[1, 2] * cy) * dt
    m11 = -(-R[1, 0] * cz + R[1, 2] * cx) * dt
    m12 = -(R[1, 0] * cy - R[1, 1] * cx) * dt
    m20 = -(R[2, 1] * cz - R[2, 2] * cy) * dt
    m21 = -(-R[2, 0] * cz + R[2, 2] * cx) * dt
    m22 = -(R[2, 0] * cy - R[2, 1] * cx) * dt
    # [o]× = [[0, −oz, oy], [oz, 0, −ox], [−oy, ox, 0]]; T = I − [o]× + ½[o]×²
    t00 = 1.0 - 0.5 * (oy * oy + oz * oz)
    t01 = oz + 0.5 * ox * oy
    t02 = -oy + 0.5 * ox * oz
    t10 = -oz + 0.5 * ox * oy
    t11 = 1.0 - 0.5 * (ox * ox + oz * oz)
    t12 = ox + 0.5 * oy * oz
    t20 = oy + 0.5 * ox * oz
    t21 = -ox + 0.5 * oy * oz
    t22 = 1.0 - 0.5 * (ox * ox + oy * oy)
    n = NE
    # A = F·P (row operations).
    for j in range(n):
        p0, p1, p2 = P[0, j], P[1, j], P[2, j]
        v0, v1, v2 = P[3, j], P[4, j], P[5, j]
        h0, h1, h2_ = P[6, j], P[7, j], P[8, j]
        a0, a1, a2 = P[9, j], P[10, j], P[11, j]
        g0, g1, g2 = P[12, j], P[13, j], P[14, j]
        A[0, j] = p0 + dt * v0
        A[1, j] = p1 + dt * v1
        A[2, j] = p2 + dt * v2
        A[3, j] = (
            v0 + m00 * h0 + m01 * h1 + m02 * h2_ - dt * (R[0, 0] * a0 + R[0, 1] * a1 + R[0, 2] * a2)
        )
        A[4, j] = (
            v1 + m10 * h0 + m11 * h1 + m12 * h2_ - dt * (R[1, 0] * a0 + R[1, 1] * a1 + R[1, 2] * a2)
        )
        A[5, j] = (
            v2 + m20 * h0 + m21 * h1 + m22 * h2_ - dt * (R[2, 0] * a0 + R[2, 1] * a1 + R[2, 2] * a2)
        )
        A[6, j] = t00 * h0 + t01 * h1 + t02 * h2_ - dt * g0
        A[7, j] = t10 * h0 + t11 * h1 + t12 * h2_ - dt * g1
        A[8, j] = t20 * h0 + t21 * h1 + t22 * h2_ - dt * g2
        for i in range(9, n):
            A[i, j] = P[i, j]
    # B = A·Fᵀ (column operations), then P = B + Q.
    for i in range(n):
        p0, p1, p2 = A[i, 0], A[i, 1], A[i, 2]
        v0, v1, v2 = A[i, 3], A[i, 4], A[i, 5]
        h0, h1, h2_ = A[i, 6], A[i, 7], A[i, 8]
        a0, a1, a2 = A[i, 9], A[i, 10], A[i, 11]
        g0, g1, g2 = A[i, 12], A[i, 13], A[i, 14]
        B[i, 0] = p0 + dt * v0
        B[i, 1] = p1 + dt * v1
        B[i, 2] = p2 + dt * v2
        B[i, 3] = (
            v0 + m00 * h0 + m01 * h1 + m02 * h2_ - dt * (R[0, 0] * a0 + R[0, 1] * a1 + R[0, 2] * a2)
        )
        B[i, 4] = (
            v1 + m10 * h0 + m11 * h1 + m12 * h2_ - dt * (R[1, 0] * a0 + R[1, 1] * a1 + R[1, 2] * a2)
        )
        B[i, 5] = (
            v2 + m20 * h0 + m21 * h1 + m22 * h2_ - dt * (R[2, 0] * a0 + R[2, 1] * a1 + R[2, 2] * a2)
        )
        B[i, 6] = t00 * h0 + t01 * h1 + t02 * h2_ - dt * g0
        B[i, 7] = t10 * h0 + t11 * h1 + t12 * h2_ - dt * g1
        B[i, 8] = t20 * h0 + t21 * h1 + t22 * h2_ - dt * g2
        for j in range(9, n):
            B[i, j] = A[i, j]
    for i in range(n):
        for j in range(i, n):
            s = 0.5 * (B[i, j] + B[j, i])
            P[i, j] = s
            P[j, i] = s
    qa, qg, qba, qbg, qbb, qby = (
        qn[0] * dt,
        qn[1] * dt,
        qn[2] * dt,
        qn[3] * dt,
        qn[4] * dt,
        qn[5] * dt,
    )
    for k in range(3):
        P[3 + k, 3 + k] += qa
        P[6 + k, 6 + k] += qg
        P[9 + k, 9 + k] += qba
        P[12 + k, 12 + k] += qbg
    P[15, 15] += qbb
    P[16, 16] += qby
    hist_write(hist, head, t, x)


@jit
def hist_lookup(hist: np.ndarray, head: np.ndarray, t: float, out: np.ndarray) -> bool:
    """The buffered (p, v, q) at time t (linear in p, v; nearest q) into ``out`` (10)."""
    n = hist.shape[0]
    count = head[1]
    if count == 0:
        return False
    newest = (head[0] - 1) % n
    if t >= hist[newest, 0]:
        for k in range(10):
            out[k] = hist[newest, 1 + k]
        return True
    i = newest
    for _ in range(count - 1):
        j = (i - 1) % n
        if hist[j, 0] <= t:
            t0, t1 = hist[j, 0], hist[i, 0]
            w = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
            for k in range(6):
                out[k] = hist[j, 1 + k] + w * (hist[i, 1 + k] - hist[j, 1 + k])
            src = i if w >= 0.5 else j
            for k in range(6, 10):
                out[k] = hist[src, 1 + k]
            return True
        i = j
    return False


@jit
def eskf_update(
    x: np.ndarray,
    P: np.ndarray,
    H: np.ndarray,
    r: np.ndarray,
    y: np.ndarray,
    m: int,
    gate: float,
    PHt: np.ndarray,
    K: np.ndarray,
) -> float:
    """Gated update with m ≤ 3 rows of H (m×NE), variances r, innovation y. Returns the NIS.

    A refused measurement returns −NIS and changes nothing.
    """
    n = NE
    for i in range(n):
        for k in range(m):
            s = 0.0
            for j in range(n):
                s += P[i, j] * H[k, j]
            PHt[i, k] = s
    S = np.zeros((3, 3))
    for a in range(m):
        for b in range(m):
            s = 0.0
            for j in range(n):
                s += H[a, j] * PHt[j, b]
            S[a, b] = s
        S[a, a] += r[a]
    Si = np.zeros((3, 3))
    if m == 1:
        Si[0, 0] = 1.0 / S[0, 0]
    elif m == 2:
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        Si[0, 0], Si[1, 1] = S[1, 1] / det, S[0, 0] / det
        Si[0, 1], Si[1, 0] = -S[0, 1] / det, -S[1, 0] / det
    else:
        a, b, c = S[0, 0], S[0, 1], S[0, 2]
        d, e, f = S[1, 0], S[1, 1], S[1, 2]
        g, h, k = S[2, 0], S[2, 1], S[2, 2]
        A_ = e * k - f * h
        B_ = -(d * k - f * g)
        C_ = d * h - e * g
        det = a * A_ + b * B_ + c * C_
        Si[0, 0], Si[0, 1], Si[0, 2] = A_ / det, -(b * k - c * h) / det, (b * f - c * e) / det
        Si[1, 0], Si[1, 1], Si[1, 2] = B_ / det, (a * k - c * g) / det, -(a * f - c * d) / det
        Si[2, 0], Si[2, 1], Si[2, 2] = C_ / det, -(a * h - b * g) / det, (a * e - b * d) / det
    nis = 0.0
    for a in range(m):
        for b in range(m):
            nis += y[a] * Si[a, b] * y[b]
    if not (nis <= gate):
        return -nis
    for i in range(n):
        for b in range(m):
            s = 0.0
            for a in range(m):
                s += PHt[i, a] * Si[a, b]
            K[i, b] = s
    dx = np.zeros(n)
    for i in range(n):
        s = 0.0
        for b in range(m):
            s += K[i, b] * y[b]
        dx[i] = s
    # P ← P − K·(P·Hᵀ)ᵀ, kept symmetric.
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for b in range(m):
                s += K[i, b] * PHt[j, b]
            v = P[i, j] - s
            P[i, j] = v
            P[j, i] = v
    for k in range(6):
        x[k] += dx[k]
    _qmul_rotvec(x, XQ, dx[6], dx[7], dx[8])
    for k in range(6):
        x[XBA + k] += dx[EBA + k]
    x[XBB] += dx[EBB]
    x[XBY] += dx[EBY]
    return nis


SUMMARY_SIZE = 25


@jit
def eskf_summary(x: np.ndarray, P: np.ndarray, acc: np.ndarray, out: np.ndarray) -> None:
    """out = p, v, q, σp, σv, σθ, a_W, ω (25 floats)."""
    for k in range(10):
        out[k] = x[k]
    for k in range(9):
        out[10 + k] = math.sqrt(max(P[k, k], 0.0))
    for k in range(6):
        out[19 + k] = acc[k]


# --- the filter ---------------------------------------------------------------------------------


class UpdateStats:
    """Counts of accepted and refused measurements and the NIS sum per source."""

    __slots__ = ("accepted", "nis_sum", "refused", "stale")

    def __init__(self) -> None:
        self.accepted = 0
        self.refused = 0
        self.stale = 0  # older than the IMU history
        self.nis_sum = 0.0

    def record(self, nis: float) -> bool:
        if nis >= 0.0:
            self.accepted += 1
            self.nis_sum += nis
            return True
        self.refused += 1
        return False

    @property
    def nis_mean(self) -> float:
        return self.nis_sum / self.accepted if self.accepted else 0.0


class Eskf:
    """The vehicle's error-state EKF on preallocated arrays (see the module docstring)."""

    def __init__(self, params: EskfParams | None = None) -> None:
        p = self.params = params or EskfParams()
        self.x = np.zeros(NX)
        self.x[XQ] = 1.0
        self.P = np.zeros((NE, NE))
        self._qn = np.array(
            [
                p.accel_noise_density**2,
                p.gyro_noise_density**2,
                p.accel_bias_walk**2,
                p.gyro_bias_walk**2,
                p.baro_bias_walk**2,
                p.heading_bias_walk**2,
            ]
        )
        self._R = np.zeros((3, 3))
        self._A = np.zeros((NE, NE))
        self._B = np.zeros((NE, NE))
        self._acc = np.zeros(6)
        self._sum = np.zeros(SUMMARY_SIZE)
        self._est: NavEstimate | None = None
        self._H = np.zeros((3, NE))
        self._r = np.zeros(3)
        self._y = np.zeros(3)
        self._PHt = np.zeros((NE, 3))
        self._K = np.zeros((NE, 3))
        self._past = np.zeros(10)
        self.correction_p = np.zeros(3)
        n_hist = max(16, math.ceil(p.history_s * p.imu_rate_hz * 1.25))
        self._hist = np.zeros((n_hist, HIST_COLS))
        self._head = np.zeros(2, dtype=np.int64)
        self.initialized = False
        self.t_s = 0.0
        self.gps_pos = UpdateStats()
        self.gps_vel = UpdateStats()
        self.baro = UpdateStats()
        self.heading = UpdateStats()
        self.camera = UpdateStats()

    # -- initialisation ---------------------------------------------------------------------

    def initialize(
        self,
        t_s: float,
        p_W: Vec3,
        v_W: Vec3,
        accel_B: Vec3,
        yaw_rad: float,
        sigma_p: Vec3,
        baro_altitude_m: float | None = None,
    ) -> None:
        """Start from GPS, the accelerometer's gravity direction (at rest) and a heading."""
        p = self.params
        fx, fy, fz = accel_B
        phi = math.atan2(fy, fz)
        theta = math.atan2(-fx, math.hypot(fy, fz))
        self.x[:] = 0.0
        self.x[XP : XP + 3] = p_W
        self.x[XV : XV + 3] = v_W
        self.x[XQ : XQ + 4] = q_from_euler(phi, theta, yaw_rad)
        sb = p.init_baro_bias_sigma_m
        d = np.zeros(NE)
        d[0:3] = np.square(sigma_p)
        if baro_altitude_m is not None:
            # Height from the barometer (its bias ~1 m beats the GPS's ~3 m vertical).
            self.x[XP + 2] = baro_altitude_m
            d[2] = sb**2 + p.baro_sigma_m**2
        d[3:6] = p.init_velocity_sigma_mps**2
        d[6:8] = p.init_tilt_sigma_rad**2
        d[8] = p.init_yaw_sigma_rad**2
        d[9:12] = p.init_accel_bias_sigma**2
        d[12:15] = p.init_gyro_bias_sigma**2
        d[15] = sb**2
        d[16] = p.heading_bias_sigma_rad**2
        self.P[:] = np.diag(d)
        if baro_altitude_m is not None:
            # z = baro − b_baro: the height's error is minus the bias's.
            self.P[2, 15] = self.P[15, 2] = -(sb**2)
        self._head[:] = 0
        self.t_s = t_s
        self.initialized = True
        self._est = None
        hist_write(self._hist, self._head, self.t_s, self.x)

    # -- propagation ---------------------------------------------------------------------------

    def propagate(self, t_s: float, accel_B: Vec3, gyro_B: Vec3) -> None:
        """One IMU sample measured at ``t_s``: integrates the interval since the last."""
        dt = t_s - self.t_s
        if dt <= 0.0:
            return
        dt = min(dt, 0.1)  # a gap in the IMU stream: integrate at most 0.1 s of it
        eskf_predict(
            self.x,
            self.P,
            accel_B[0],
            accel_B[1],
            accel_B[2],
            gyro_B[0],
            gyro_B[1],
            gyro_B[2],
            dt,
            self._qn,
            self._R,
            self._A,
            self._B,
            self._acc,
            self._hist,
            self._head,
            t_s,
        )
        self.t_s = t_s
        self._est = None

    # -- updates ----------------------------------------------------------------------------

    def _update(self, H: np.ndarray, r: np.ndarray, y: np.ndarray, m: int) -> float:
        """The gated update; its position correction is added to :attr:`correction_p`."""
        x = self.x
        p0, p1, p2 = x[0], x[1], x[2]
        nis = eskf_update(x, self.P, H, r, y, m, CHI2_999[m], self._PHt, self._K)
        c = self.correction_p
        c[0] += x[0] - p0
        c[1] += x[1] - p1
        c[2] += x[2] - p2
        return float(nis)

    def take_correction(self) -> Vec3:
        """The position corrections applied since the last call (m, W): where the filter
        changed its mind about the vehicle, as opposed to where the vehicle moved."""
        c = self.correction_p
        out = (float(c[0]), float(c[1]), float(c[2]))
        c[:] = 0.0
        return out

    def _past_state(self, t_s: float) -> bool:
        return bool(hist_lookup(self._hist, self._head, t_s, self._past))

    def _too_old(self, t_s: float) -> bool:
        n = self._hist.shape[0]
        oldest = self._hist[0, 0] if self._head[1] < n else self._hist[self._head[0], 0]
        return bool(t_s < oldest)

    def update_gps(
        self, t_s: float, p_W: Vec3, v_W: Vec3 | None, h_acc_m: float, v_acc_m: float
    ) -> tuple[bool, bool]:
        """GPS position (and velocity) measured at ``t_s``: (position, velocity) accepted."""
        if self._too_old(t_s) or not self._past_state(t_s):
            self.gps_pos.stale += 1
            return False, False
        pr = self.params
        past = self._past
        H, r, y = self._H, self._r, self._y
        H[:] = 0.0
        sh = max(h_acc_m, pr.gps_min_sigma_m)
        sv = max(v_acc_m, pr.gps_min_sigma_m)
        for k in range(3):
            H[k, EP + k] = 1.0
            y[k] = p_W[k] - past[k]
        r[0] = r[1] = sh * sh
        r[2] = sv * sv
        self._est = None
        ok_p = self.gps_pos.record(self._update(H, r, y, 3))
        ok_v = False
        if v_W is not None:
            H[:] = 0.0
            for k in range(3):
                H[k, EV + k] = 1.0
                y[k] = v_W[k] - past[3 + k]
                r[k] = pr.gps_velocity_sigma_mps**2
            ok_v = self.gps_vel.record(self._update(H, r, y, 3))
        return ok_p, ok_v

    def update_baro(self, t_s: float, altitude_m: float) -> bool:
        if self._too_old(t_s) or not self._past_state(t_s):
            self.baro.stale += 1
            return False
        H, r, y = self._H, self._r, self._y
        H[:] = 0.0
        H[0, EP + 2] = 1.0
        H[0, EBB] = 1.0
        y[0] = altitude_m - (self._past[2] + self.x[XBB])
        r[0] = self.params.baro_sigma_m**2
        self._est = None
        return self.baro.record(self._update(H, r, y, 1))

    def update_heading(self, t_s: float, yaw_rad: float) -> bool:
        if self._too_old(t_s) or not self._past_state(t_s):
            self.heading.stale += 1
            return False
        past = self._past
        w, qx, qy, qz = past[6], past[7], past[8], past[9]
        r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
        r01 = 2.0 * (qx * qy - w * qz)
        r02 = 2.0 * (qx * qz + w * qy)
        r10 = 2.0 * (qx * qy + w * qz)
        r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
        r12 = 2.0 * (qy * qz - w * qx)
        d = r00 * r00 + r10 * r10
        if d < 1e-6:
            return False  # pitched ±90°: yaw undefined
        psi = math.atan2(r10, r00)
        H, r, y = self._H, self._r, self._y
        H[:] = 0.0
        # ψ = atan2(R10, R00) with R = R̂·(I + [δθ]×): dR_i0 = R_i1·δθz − R_i2·δθy.
        H[0, ETH + 1] = (-r00 * r12 + r10 * r02) / d
        H[0, ETH + 2] = (r00 * r11 - r10 * r01) / d
        H[0, EBY] = 1.0
        e = yaw_rad - (psi + self.x[XBY])
        y[0] = (e + math.pi) % (2.0 * math.pi) - math.pi
        r[0] = self.params.heading_sigma_rad**2
        self._est = None
        return self.heading.record(self._update(H, r, y, 1))

    def update_camera_fix(self, t_s: float, p_BD_m: Vec3, p_WD: Vec3, sigma_WD_m: float) -> bool:
        """The camera's relative deck fix against a known deck position (a surveyed pad)."""
        if self._too_old(t_s) or not self._past_state(t_s):
            self.camera.stale += 1
            return False
        past = self._past
        R = self._R
        _rotmat(past, 6, R)
        d = (p_WD[0] - past[0], p_WD[1] - past[1], p_WD[2] - past[2])
        # Predicted p_BD = R̂ᵀ·d.
        yb = [R[0, k] * d[0] + R[1, k] * d[1] + R[2, k] * d[2] for k in range(3)]
        rng = math.sqrt(yb[0] ** 2 + yb[1] ** 2 + yb[2] ** 2)
        pr = self.params
        sig = (
            pr.camera_sigma_floor_m
            + pr.camera_sigma_at_1m_m * rng * rng
            + pr.camera_angle_sigma_rad * rng
        )
        H, r, y = self._H, self._r, self._y
        H[:] = 0.0
        for k in range(3):
            for j in range(3):
                H[k, EP + j] = -R[j, k]
            y[k] = p_BD_m[k] - yb[k]
            r[k] = sig * sig + sigma_WD_m * sigma_WD_m
        # ∂(R̂·Exp(δθ))ᵀ·d/∂δθ = [R̂ᵀd]×.
        H[0, ETH + 1], H[0, ETH + 2] = -yb[2], yb[1]
        H[1, ETH + 0], H[1, ETH + 2] = yb[2], -yb[0]
        H[2, ETH + 0], H[2, ETH + 1] = -yb[1], yb[0]
        self._est = None
        return self.camera.record(self._update(H, r, y, 3))

    # -- outputs ----------------------------------------------------------------------------

    def attitude_at(self, t_s: float) -> tuple[Vec3, Quat] | None:
        """(p, q) of the IMU history at ``t_s`` (None when older than the buffer)."""
        if self._too_old(t_s) or not self._past_state(t_s):
            return None
        b = self._past
        return (b[0], b[1], b[2]), (b[6], b[7], b[8], b[9])

    def velocity_at(self, t_s: float) -> Vec3 | None:
        if self._too_old(t_s) or not self._past_state(t_s):
            return None
        b = self._past
        return (b[3], b[4], b[5])

    @property
    def accel_W(self) -> Vec3:
        return self.estimate().a_W

    @property
    def omega_B(self) -> Vec3:
        return self.estimate().omega_B

    def tilt_sigma_rad(self) -> float:
        s = self.estimate().sigma_att
        return max(s[0], s[1])

    def estimate(self) -> NavEstimate:
        """The present estimate (cached until the next propagation or update)."""
        if self._est is not None:
            return self._est
        eskf_summary(self.x, self.P, self._acc, self._sum)
        v = self._sum.tolist()
        q = (v[6], v[7], v[8], v[9])
        self._est = NavEstimate(
            self.t_s,
            (v[0], v[1], v[2]),
            (v[3], v[4], v[5]),
            q,
            euler_from_q(q),
            (v[22], v[23], v[24]),
            (v[19], v[20], v[21]),
            (v[10], v[11], v[12]),
            (v[13], v[14], v[15]),
            (v[16], v[17], v[18]),
        )
        return self._est

    @property
    def biases(self) -> tuple[Vec3, Vec3, float, float]:
        """(b_a, b_g, b_baro, b_ψ) as estimated."""
        x = self.x.tolist()
        return (x[10], x[11], x[12]), (x[13], x[14], x[15]), x[16], x[17]

    def horizontal_sigma_m(self) -> float:
        return math.sqrt(max(self.P[0, 0], self.P[1, 1]))


def error_state(
    x_hat: np.ndarray,
    p: Vec3,
    v: Vec3,
    q: Quat,
    ba: Vec3,
    bg: Vec3,
    b_baro: float,
    b_yaw: float,
) -> np.ndarray:
    """True minus estimated, in the filter's error coordinates (for NEES)."""
    from controller.so3 import q_conj, q_mul, rotvec_from_q

    e = np.zeros(NE)
    e[0:3] = np.subtract(p, x_hat[0:3])
    e[3:6] = np.subtract(v, x_hat[3:6])
    qh = (float(x_hat[6]), float(x_hat[7]), float(x_hat[8]), float(x_hat[9]))
    e[6:9] = rotvec_from_q(q_mul(q_conj(qh), q))
    e[9:12] = np.subtract(ba, x_hat[10:13])
    e[12:15] = np.subtract(bg, x_hat[13:16])
    e[15] = b_baro - x_hat[16]
    e[16] = b_yaw - x_hat[17]
    return e


def nees(e: np.ndarray, P: np.ndarray, idx: list[int]) -> float:
    """Normalised estimation error squared over the error-state components ``idx``."""
    sel = e[idx]
    return float(sel @ np.linalg.solve(P[np.ix_(idx, idx)], sel))


__all__ = [
    "CHI2_999",
    "GRAVITY_MPS2",
    "Eskf",
    "EskfParams",
    "NavEstimate",
    "error_state",
    "nees",
]
