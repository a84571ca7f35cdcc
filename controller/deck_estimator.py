"""Deck estimator: relative position by constant-velocity filters, harmonic banks for the rest.

Every channel is a small linear Kalman filter of the same shape, written by
hand on preallocated arrays (``docs/control.md``, "Sensors and estimation": a scalar 2-state update
costs well under a microsecond compiled; a general library costs 20×)::

    state  [m, ṁ, x1, y1, …, xK, yK]
    m      the channel's mean (x, y, z: deck minus vehicle in W axes, m;
           roll, pitch: the deck's mean attitude, rad), constant velocity,
           driven by a known input u (the vehicle's estimated acceleration,
           negated, for x, y, z; nothing for roll and pitch)
    xk, yk one harmonic oscillator per bank frequency ωk: xk = Ak·sin φk,
           yk = Ak·cos φk (= ẋk/ωk), rotated by ωk·dt each step and slowly
           damped, so amplitude and phase may wander
    value  m + Σ xk;  rate ṁ + Σ ωk·yk;  acceleration u − Σ ωk²·xk

x and y have no oscillators (K = 0): the per-axis constant-velocity filter
of PX4's landing-target estimator, but *relative* (deck minus vehicle, fed
the vehicle's acceleration), so a GPS correction of the vehicle never moves
the relative estimate. z carries the heave bank, roll and pitch their own.

Latency: the camera's fix was captured at t_m, Δt before the present. For
the linear model the measurement is exactly ``H(Δt)·x(now)`` plus the known
input's effect, ``H = [1, −Δt, cos ωkΔt, −sin ωkΔt, …]``; the input's effect
comes from its running integrals kept in a short ring buffer. The fix itself
was rotated into W with the vehicle attitude *at capture* (the IMU history
of :class:`controller.eskf.Eskf`).

Gating: the relative fix is tested on the NIS of x, y and z together
(χ²(3) at 0.999); a run of refused fixes that agree among themselves
re-initialises the estimate (re-acquisition after a long dropout), and the
``generation`` counter tells the guidance to re-base its reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from controller._jit import jit
from controller.eskf import CHI2_999
from hilmsg.errors import ConfigError

Vec3 = tuple[float, float, float]
PVA = tuple[Vec3, Vec3, Vec3]


# --- kernels ------------------------------------------------------------------------------------
#
# All channels live in one set of arrays (row c = channel c, padded to the largest), so
# one compiled call per control cycle predicts them all.

X_, Y_, Z_, ROLL, PITCH = 0, 1, 2, 3, 4
CHANNELS = 5
SUMMARY = 9  # per channel: value, rate, osc p, osc v, osc a, σ value, σ osc, σ m, σ ṁ


@jit
def bank_predict(
    X: np.ndarray,
    P: np.ndarray,
    NK: np.ndarray,
    CS: np.ndarray,
    QO: np.ndarray,
    QA: np.ndarray,
    U: np.ndarray,
    ACT: np.ndarray,
    I: np.ndarray,
    HIST: np.ndarray,
    HI: np.ndarray,
    t: float,
    dt: float,
    A: np.ndarray,
) -> None:
    """x ← Φ·x + input, P ← Φ·P·Φᵀ + Q for every active channel (Φ block diagonal).

    ``CS[c, k]`` = (cos, sin)(ωk·dt)·exp(−βk·dt): the rotation and damping of oscillator k.
    ``I[c]`` = (∫u, ∫∫u) and ``HIST[c, i]`` = (t, ∫u, ∫∫u): the input's running integrals.
    """
    dt2 = dt * dt
    hi = HI[0]
    H = HIST.shape[1]
    for c in range(X.shape[0]):
        if ACT[c] == 0:
            continue
        K = NK[c]
        n = 2 + 2 * K
        u = U[c]
        x = X[c]
        Pc = P[c]
        x[0] += x[1] * dt + 0.5 * u * dt2
        x[1] += u * dt
        for k in range(K):
            co, si = CS[c, k, 0], CS[c, k, 1]
            i = 2 + 2 * k
            xi, yi = x[i], x[i + 1]
            x[i] = co * xi + si * yi
            x[i + 1] = -si * xi + co * yi
        for j in range(n):
            A[0, j] = Pc[0, j] + dt * Pc[1, j]
            A[1, j] = Pc[1, j]
            for k in range(K):
                co, si = CS[c, k, 0], CS[c, k, 1]
                i = 2 + 2 * k
                A[i, j] = co * Pc[i, j] + si * Pc[i + 1, j]
                A[i + 1, j] = -si * Pc[i, j] + co * Pc[i + 1, j]
        for i in range(n):
            Pc[i, 0] = A[i, 0] + dt * A[i, 1]
            Pc[i, 1] = A[i, 1]
            for k in range(K):
                co, si = CS[c, k, 0], CS[c, k, 1]
                j = 2 + 2 * k
                Pc[i, j] = co * A[i, j] + si * A[i, j + 1]
                Pc[i, j + 1] = -si * A[i, j] + co * A[i, j + 1]
        q = QA[c]
        Pc[0, 0] += q * dt2 * dt / 3.0
        Pc[0, 1] += q * dt2 / 2.0
        Pc[1, 0] += q * dt2 / 2.0
        Pc[1, 1] += q * dt
        for k in range(K):
            i = 2 + 2 * k
            Pc[i, i] += QO[c, k] * dt
            Pc[i + 1, i + 1] += QO[c, k] * dt
        I[c, 1] += I[c, 0] * dt + 0.5 * u * dt2
        I[c, 0] += u * dt
        HIST[c, hi, 0] = t
        HIST[c, hi, 1] = I[c, 0]
        HIST[c, hi, 2] = I[c, 1]
    HI[0] = (hi + 1) % H


@jit
def bank_summary(
    X: np.ndarray, P: np.ndarray, OM: np.ndarray, NK: np.ndarray, out: np.ndarray
) -> None:
    """Per channel into ``out[c]``: value, rate, oscillation (p, v, a) and their 1σ."""
    for c in range(X.shape[0]):
        K = NK[c]
        x = X[c]
        Pc = P[c]
        op = ov = oa = 0.0
        for k in range(K):
            w = OM[c, k]
            op += x[2 + 2 * k]
            ov += w * x[3 + 2 * k]
            oa -= w * w * x[2 + 2 * k]
        so = 0.0
        sv = Pc[0, 0]
        for a in range(K):
            ia = 2 + 2 * a
            sv += 2.0 * Pc[0, ia]
            for b in range(K):
                so += Pc[ia, 2 + 2 * b]
        sv += so
        out[c, 0] = x[0] + op
        out[c, 1] = x[1] + ov
        out[c, 2] = op
        out[c, 3] = ov
        out[c, 4] = oa
        out[c, 5] = math.sqrt(max(sv, 0.0))
        out[c, 6] = math.sqrt(max(so, 0.0))
        out[c, 7] = math.sqrt(max(Pc[0, 0], 0.0))
        out[c, 8] = math.sqrt(max(Pc[1, 1], 0.0))


@jit
def prediction_variance(
    P: np.ndarray,
    OM: np.ndarray,
    BETA: np.ndarray,
    QO: np.ndarray,
    q_acc: float,
    K: int,
    T: float,
) -> float:
    """Variance of the channel's value predicted T ahead (no measurement in between)."""
    n = 2 + 2 * K
    g = np.zeros(n)
    g[0], g[1] = 1.0, T
    q = q_acc * T * T * T / 3.0
    for k in range(K):
        b = BETA[k]
        d = math.exp(-b * T)
        g[2 + 2 * k] = math.cos(OM[k] * T) * d
        g[3 + 2 * k] = math.sin(OM[k] * T) * d
        q += QO[k] * ((1.0 - d * d) / (2.0 * b) if b > 0.0 else T)
    v = q
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += P[i, j] * g[j]
        v += g[i] * s
    return v


@jit
def channel_measurement(
    HIST: np.ndarray,
    HI: np.ndarray,
    I: np.ndarray,
    OM: np.ndarray,
    NK: np.ndarray,
    c: int,
    t_m: float,
    delay: float,
    h: np.ndarray,
) -> tuple[bool, float]:
    """h and the input term so that the channel's value at t_m = h·x(now) + term.

    m(t_m) = m(now) − ṁ(now)·Δt + [I1(now) − I1(t_m)]·Δt − [I2(now) − I2(t_m) − I1(t_m)·Δt].
    False when t_m is older than the channel's history.
    """
    H = HIST.shape[1]
    i = (HI[0] - 1) % H
    found = False
    i1m = i2m = 0.0
    for _ in range(H):
        ti = HIST[c, i, 0]
        if ti == -np.inf:
            break
        if ti <= t_m:
            i1m, i2m = HIST[c, i, 1], HIST[c, i, 2]
            found = True
            break
        i = (i - 1) % H
    if not found:
        return False, 0.0
    for k in range(h.shape[0]):
        h[k] = 0.0
    h[0], h[1] = 1.0, -delay
    for k in range(NK[c]):
        a = OM[c, k] * delay
        h[2 + 2 * k] = math.cos(a)
        h[3 + 2 * k] = -math.sin(a)
    i1, i2 = I[c, 0], I[c, 1]
    return True, (i1 - i1m) * delay - (i2 - i2m - i1m * delay)


@jit
def channel_innovation(
    x: np.ndarray, P: np.ndarray, h: np.ndarray, n: int, z_minus_input: float, r: float
) -> tuple[float, float]:
    """(innovation, its variance S) of a scalar measurement h·x over the first n states."""
    zp = 0.0
    S = r
    for i in range(n):
        zp += h[i] * x[i]
        s = 0.0
        for j in range(n):
            s += P[i, j] * h[j]
        S += h[i] * s
    return z_minus_input - zp, S


@jit
def channel_update(
    x: np.ndarray, P: np.ndarray, h: np.ndarray, n: int, y: float, S: float, ph: np.ndarray
) -> None:
    """Scalar Kalman update with innovation y and its variance S (already gated)."""
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += P[i, j] * h[j]
        ph[i] = s
    for i in range(n):
        x[i] += ph[i] * y / S
    for i in range(n):
        for j in range(i, n):
            v = P[i, j] - ph[i] * ph[j] / S
            P[i, j] = v
            P[j, i] = v


# --- the estimator ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class DeckEstimatorParams:
    """Models and noise of the deck estimator (SI)."""

    # Heave bank: K frequencies spread geometrically over the band (rad/s); K = 0 or a band of
    # (0, 0) means no heave is expected (a fixed pad).
    heave_band_rad_s: tuple[float, float] = (0.0, 0.0)
    heave_oscillators: int = 8
    heave_sigma_m: float = 0.1  # prior 1σ of the heave
    # Each oscillator is damped at β = damping·Δω (its share Δω of the band): the rate at
    # which a narrow-band sea's amplitude and phase wander. Lower holds a swell longer.
    heave_damping: float = 0.5
    attitude_band_rad_s: tuple[float, float] = (0.0, 0.0)
    attitude_oscillators: int = 3
    attitude_sigma_rad: float = math.radians(2.0)
    # Relative mean motion: white acceleration (deck manoeuvres + vehicle acceleration error).
    horizontal_accel_psd: float = 5e-4  # (m/s²)²/Hz: the vehicle's acceleration error, a drift
    vertical_accel_psd: float = 1e-5  # the vehicle IMU drives it: only its error is noise
    attitude_mean_psd: float = 1e-6  # (rad/s²)²/Hz: the mean attitude is nearly constant
    init_sigma_m: float = 0.3  # of the first fix (beyond its own noise)
    init_velocity_sigma_mps: float = 1.0  # relative velocity prior without a deck report
    # Camera fix noise: σ = floor + k·r² + σ_ray·r, plus the vehicle's tilt σ·r (horizontal).
    camera_sigma_floor_m: float = 0.001
    camera_sigma_at_1m_m: float = 0.004
    camera_ray_sigma_rad: float = 0.001
    attitude_fix_sigma_at_1m_rad: float = 0.006
    attitude_fix_floor_rad: float = math.radians(0.5)  # includes the vehicle's attitude error
    reinit_after_refusals: int = 15  # consecutive refused fixes that agree → re-initialise
    reinit_spread_m: float = 1.0  # how well they must agree (they move with the vehicle)
    history: int = 128  # input-integral buffer (cycles): covers ≥ the camera latency

    def __post_init__(self) -> None:
        lo, hi = self.heave_band_rad_s
        if not (0.0 <= lo <= hi and math.isfinite(hi)):
            raise ConfigError(f"deck.heave_band_rad_s = {self.heave_band_rad_s}: need 0 ≤ lo ≤ hi")
        lo, hi = self.attitude_band_rad_s
        if not (0.0 <= lo <= hi and math.isfinite(hi)):
            raise ConfigError("deck.attitude_band_rad_s: need 0 ≤ lo ≤ hi")
        if not 0.0 < self.heave_damping <= 2.0:
            raise ConfigError(f"deck.heave_damping = {self.heave_damping!r}: expected (0, 2]")
        if not 0 <= self.heave_oscillators <= 12 or not 0 <= self.attitude_oscillators <= 8:
            raise ConfigError("deck: at most 12 heave and 8 attitude oscillators")
        for name in ("heave_sigma_m", "horizontal_accel_psd", "vertical_accel_psd"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"deck.{name} = {v!r}: must be ≥ 0")


def _bank(band: tuple[float, float], k: int) -> tuple[float, ...]:
    lo, hi = band
    if hi <= 0.0 or k == 0:
        return ()
    if k == 1 or hi <= lo:
        return (math.sqrt(lo * hi) if lo > 0 else hi,)
    return tuple(float(w) for w in np.geomspace(lo, hi, k))


def _bank_noise(
    omegas: tuple[float, ...], sigma: float, damping: float = 0.5
) -> tuple[tuple[float, ...], ...]:
    """Per-oscillator (prior variance, process density, damping rate): stationary at the prior.

    Each oscillator owns a slice Δω of the band; its amplitude decorrelates in
    ~1/Δω (a narrow-band process), so it is damped at β = damping·Δω and driven
    by q = 2β·s, which keeps its variance s = σ²/K.
    """
    k = len(omegas)
    if k == 0:
        return (), (), ()
    s = sigma * sigma / k
    if k == 1:
        widths = [0.15 * omegas[0]]
    else:
        ratio = omegas[1] / omegas[0]
        widths = [w * (math.sqrt(ratio) - 1.0 / math.sqrt(ratio)) for w in omegas]
    beta = [damping * d for d in widths]
    return (s,) * k, tuple(2.0 * b * s for b in beta), tuple(beta)


class DeckEstimate(NamedTuple):
    """The deck in W as the flight computer believes it (built on the vehicle estimate).

    ``mean`` is the deck's translating motion (p, v, a) and ``oscillation``
    its heave (p, v, a); the pad centre is their sum. ``relative`` is deck
    minus vehicle (the camera's quantity). Angles in rad.
    """

    valid: bool
    generation: int
    mean: PVA
    oscillation: PVA
    relative: Vec3
    relative_rate: Vec3
    roll: float
    pitch: float
    roll_rate: float
    pitch_rate: float
    sigma_relative: Vec3
    sigma_heave: float  # 1σ of the heave (oscillating part)
    sigma_velocity: Vec3
    age_s: float  # since the last accepted fix (inf before the first)


class DeckEstimator:
    """x, y, z relative filters, the heave bank on z, and roll/pitch banks (module docstring)."""

    def __init__(self, params: DeckEstimatorParams | None = None) -> None:
        p = self.params = params or DeckEstimatorParams()
        self._heave_w = _bank(p.heave_band_rad_s, p.heave_oscillators)
        self._att_w = _bank(p.attitude_band_rad_s, p.attitude_oscillators)
        hs, hq, hb = _bank_noise(self._heave_w, p.heave_sigma_m, p.heave_damping)
        as_, aq, ab = _bank_noise(self._att_w, p.attitude_sigma_rad)
        self._heave_prior = hs
        self._att_prior = as_
        kmax = max(len(self._heave_w), len(self._att_w), 1)
        n = 2 + 2 * kmax
        C = CHANNELS
        self.X = np.zeros((C, n))
        self.P = np.zeros((C, n, n))
        self.OM = np.zeros((C, kmax))
        self.NK = np.zeros(C, dtype=np.int64)
        self.QO = np.zeros((C, kmax))
        self.BETA = np.zeros((C, kmax))
        self.QA = np.array(
            [
                p.horizontal_accel_psd,
                p.horizontal_accel_psd,
                p.vertical_accel_psd,
                p.attitude_mean_psd,
                p.attitude_mean_psd,
            ]
        )
        for c, (w, q, b) in (
            (Z_, (self._heave_w, hq, hb)),
            (ROLL, (self._att_w, aq, ab)),
            (PITCH, (self._att_w, aq, ab)),
        ):
            k = len(w)
            self.NK[c] = k
            self.OM[c, :k], self.QO[c, :k], self.BETA[c, :k] = w, q, b
        self.CS = np.zeros((C, kmax, 2))
        self._cs_dt = -1.0
        self.U = np.zeros(C)
        self.ACT = np.zeros(C, dtype=np.int64)
        self.I = np.zeros((C, 2))
        self.HIST = np.zeros((C, p.history, 3))
        self.HIST[:, :, 0] = -math.inf
        self.HI = np.zeros(1, dtype=np.int64)
        self._A = np.zeros((n, n))
        self._h = np.zeros(n)
        self._ph = np.zeros(n)
        self._sum = np.zeros((C, SUMMARY))
        self._sum_fresh = False
        self.valid = False
        self.attitude_valid = False
        self.generation = 0
        self.t_s = 0.0
        self.last_fix_s = -math.inf
        self.accepted = 0
        self.refused = 0
        self.nis_sum = 0.0
        self.consecutive_refusals = 0
        self._refused_recent: list[Vec3] = []

    @property
    def heave_omegas(self) -> tuple[float, ...]:
        return self._heave_w

    # -- life cycle --------------------------------------------------------------------------

    def _reset(
        self,
        c: int,
        m: float,
        rate: float,
        var_m: float,
        var_rate: float,
        var_osc: tuple[float, ...],
    ) -> None:
        self.X[c] = 0.0
        self.X[c, 0], self.X[c, 1] = m, rate
        self.P[c] = 0.0
        self.P[c, 0, 0], self.P[c, 1, 1] = var_m, var_rate
        for k, v in enumerate(var_osc):
            self.P[c, 2 + 2 * k, 2 + 2 * k] = v
            self.P[c, 3 + 2 * k, 3 + 2 * k] = v
        self.I[c] = 0.0
        self.HIST[c, :, 0] = -math.inf
        i = (self.HI[0] - 1) % self.HIST.shape[1]
        self.HIST[c, i] = (self.t_s, 0.0, 0.0)
        self.ACT[c] = 1
        self._sum_fresh = False

    def initialize(self, t_s: float, r_W: Vec3, v_rel_W: Vec3, var_r: Vec3, var_v: float) -> None:
        """Start the relative filters on a fix (deck minus vehicle, W) and a velocity prior."""
        p = self.params
        self.t_s = t_s
        for c in (X_, Y_, Z_):
            osc = self._heave_prior if c == Z_ else ()
            self._reset(c, r_W[c], v_rel_W[c], var_r[c] + p.init_sigma_m**2, var_v, osc)
        self.ACT[ROLL] = self.ACT[PITCH] = 0
        self.valid = True
        self.attitude_valid = False
        self.generation += 1
        self.last_fix_s = t_s
        self.consecutive_refusals = 0
        self._refused_recent.clear()

    def invalidate(self) -> None:
        self.valid = False
        self.attitude_valid = False
        self.ACT[:] = 0

    def predict(self, t_s: float, a_B_W: Vec3) -> None:
        """Advance to ``t_s`` with the vehicle's estimated acceleration (W)."""
        dt = t_s - self.t_s
        self.t_s = t_s
        if not self.valid or dt <= 0.0:
            return
        if dt != self._cs_dt:  # the loop period is constant: computed once
            a = self.OM * dt
            d = np.exp(-self.BETA * dt)
            self.CS[:, :, 0] = np.cos(a) * d
            self.CS[:, :, 1] = np.sin(a) * d
            self._cs_dt = dt
        U = self.U
        U[0], U[1], U[2] = -a_B_W[0], -a_B_W[1], -a_B_W[2]
        bank_predict(
            self.X,
            self.P,
            self.NK,
            self.CS,
            self.QO,
            self.QA,
            U,
            self.ACT,
            self.I,
            self.HIST,
            self.HI,
            t_s,
            dt,
            self._A,
        )
        self._sum_fresh = False

    def fix_sigma(self, r_W: Vec3, tilt_sigma_rad: float) -> Vec3:
        """1σ per W axis of a relative fix at that vector (camera model + vehicle tilt)."""
        p = self.params
        rng = math.sqrt(r_W[0] ** 2 + r_W[1] ** 2 + r_W[2] ** 2)
        s = p.camera_sigma_floor_m + p.camera_sigma_at_1m_m * rng * rng
        s += p.camera_ray_sigma_rad * rng
        sh = math.hypot(s, tilt_sigma_rad * abs(r_W[2]))
        return (sh, sh, s)

    def _measurement(self, c: int, delay_s: float, t_m: float) -> tuple[np.ndarray, float] | None:
        """(h, input term): the channel's value at t_m = h·x(now) + input term."""
        h = np.empty(self.X.shape[1])
        ok, term = channel_measurement(
            self.HIST, self.HI, self.I, self.OM, self.NK, c, t_m, delay_s, h
        )
        return (h, float(term)) if ok else None

    def _n(self, c: int) -> int:
        return 2 + 2 * int(self.NK[c])

    def update_relative(self, t_s: float, t_m: float, r_W: Vec3, sigma_W: Vec3) -> bool:
        """The camera's relative fix (deck minus vehicle, W axes) captured at ``t_m``."""
        if not self.valid:
            return False
        delay = max(0.0, t_s - t_m)
        parts = []
        nis = 0.0
        for c in (X_, Y_, Z_):
            m = self._measurement(c, delay, t_m)
            if m is None:
                return False
            h, term = m
            n = self._n(c)
            y, S = channel_innovation(self.X[c], self.P[c], h, n, r_W[c] - term, sigma_W[c] ** 2)
            nis += y * y / S
            parts.append((c, h, n, y, S))
        self._sum_fresh = False
        if nis > CHI2_999[3]:
            self.refused += 1
            self.consecutive_refusals += 1
            self._refused_recent.append(r_W)
            k = self.params.reinit_after_refusals
            if len(self._refused_recent) > k:
                del self._refused_recent[0]
            if self.consecutive_refusals >= k and self._agree(self._refused_recent):
                # Re-acquisition: the estimate drifted (long dropout); restart on the fixes.
                v_rel = (float(self.X[X_, 1]), float(self.X[Y_, 1]), float(self.X[Z_, 1]))
                s2 = (sigma_W[0] ** 2, sigma_W[1] ** 2, sigma_W[2] ** 2)
                self.initialize(t_s, r_W, v_rel, s2, self.params.init_velocity_sigma_mps**2)
                return True
            return False
        for c, h, n, y, S in parts:
            channel_update(self.X[c], self.P[c], h, n, float(y), float(S), self._ph)
        self.accepted += 1
        self.nis_sum += nis
        self.consecutive_refusals = 0
        self._refused_recent.clear()
        self.last_fix_s = max(self.last_fix_s, t_m)
        return True

    def _agree(self, fixes: list[Vec3]) -> bool:
        a = np.array(fixes)
        # Relative fixes move with the vehicle: a loose bound on their spread.
        return bool(np.max(np.ptp(a, axis=0)) <= self.params.reinit_spread_m)

    def update_attitude(
        self, t_s: float, t_m: float, roll: float, pitch: float, r_m: float
    ) -> None:
        """The deck's roll and pitch in W (from the marker's orientation and the vehicle's)."""
        if not self.valid:
            return
        p = self.params
        sig = p.attitude_fix_floor_rad + p.attitude_fix_sigma_at_1m_rad * r_m
        self._sum_fresh = False
        if not self.attitude_valid:
            for c, v in ((ROLL, roll), (PITCH, pitch)):
                self._reset(c, v, 0.0, sig * sig, 1e-4, self._att_prior)
            self.attitude_valid = True
            return
        delay = max(0.0, t_s - t_m)
        for c, v in ((ROLL, roll), (PITCH, pitch)):
            m = self._measurement(c, delay, t_m)
            if m is None:
                continue
            h, term = m
            n = self._n(c)
            y, S = channel_innovation(self.X[c], self.P[c], h, n, v - term, sig * sig)
            if y * y / S <= CHI2_999[1]:
                channel_update(self.X[c], self.P[c], h, n, float(y), float(S), self._ph)

    # -- outputs ----------------------------------------------------------------------------

    def summary(self) -> list[list[float]]:
        if not self._sum_fresh:
            bank_summary(self.X, self.P, self.OM, self.NK, self._sum)
            self._sum_fresh = True
        return self._sum.tolist()

    def estimate(self, p_WB: Vec3, v_WB: Vec3, a_WB: Vec3) -> DeckEstimate:
        """The deck in W given the vehicle's present estimate (p, v, a)."""
        if not self.valid:
            z: Vec3 = (0.0, 0.0, 0.0)
            inf = math.inf
            return DeckEstimate(
                False,
                self.generation,
                (z, z, z),
                (z, z, z),
                z,
                z,
                0.0,
                0.0,
                0.0,
                0.0,
                (inf, inf, inf),
                inf,
                (inf, inf, inf),
                inf,
            )
        sx, sy, sz, sr, sp = self.summary()
        X = self.X
        rx, ry, rz_mean = sx[0], sy[0], float(X[Z_, 0])
        vx, vy, vz_mean = sx[1], sy[1], float(X[Z_, 1])
        mean = (
            (p_WB[0] + rx, p_WB[1] + ry, p_WB[2] + rz_mean),
            (v_WB[0] + vx, v_WB[1] + vy, v_WB[2] + vz_mean),
            (0.0, 0.0, 0.0),
        )
        osc = ((0.0, 0.0, sz[2]), (0.0, 0.0, sz[3]), (0.0, 0.0, sz[4]))
        if self.attitude_valid:
            roll, droll, pitch, dpitch = sr[0], sr[1], sp[0], sp[1]
        else:
            roll = droll = pitch = dpitch = 0.0
        return DeckEstimate(
            True,
            self.generation,
            mean,
            osc,
            (rx, ry, sz[0]),
            (vx, vy, sz[1]),
            roll,
            pitch,
            droll,
            dpitch,
            (sx[5], sy[5], sz[5]),
            sz[6],
            (sx[8], sy[8], sz[8]),
            self.t_s - self.last_fix_s,
        )

    def _predict_oscillation(self, c: int, horizon_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = int(self.NK[c])
        if k == 0:
            z = np.zeros_like(horizon_s)
            return z, z.copy()
        w = self.OM[c, :k][None, :]
        a = horizon_s[:, None] * w
        xs = self.X[c, 2 : 2 + 2 * k : 2][None, :]
        ys = self.X[c, 3 : 3 + 2 * k : 2][None, :]
        co, si = np.cos(a), np.sin(a)
        val = (co * xs + si * ys).sum(axis=1)
        rate = (w * (-si * xs + co * ys)).sum(axis=1)
        return val, rate

    def prediction_sigma(self, horizon_s: float) -> Vec3:
        """1σ of the relative position (x, y, z) predicted ``horizon_s`` ahead without fixes.

        What a dropout of that length would cost: the criterion that the deck
        motion is known well enough to commit to an approach.
        """
        if not self.valid:
            return (math.inf, math.inf, math.inf)
        out = []
        for c in (X_, Y_, Z_):
            v = prediction_variance(
                self.P[c],
                self.OM[c],
                self.BETA[c],
                self.QO[c],
                float(self.QA[c]),
                int(self.NK[c]),
                horizon_s,
            )
            out.append(math.sqrt(max(v, 0.0)))
        return (out[0], out[1], out[2])

    def predict_quiet(self, horizon_s: np.ndarray) -> tuple[float, float]:
        """Over the times ahead: (max |heave rate| m/s, max |tilt| rad) predicted by the banks."""
        _, rate = self._predict_oscillation(Z_, horizon_s)
        max_rate = float(np.max(np.abs(rate))) if rate.size else 0.0
        if not self.attitude_valid:
            return max_rate, 0.0
        r, _ = self._predict_oscillation(ROLL, horizon_s)
        p, _ = self._predict_oscillation(PITCH, horizon_s)
        r = r + float(self.X[ROLL, 0])
        p = p + float(self.X[PITCH, 0])
        tilt = float(np.max(np.sqrt(r * r + p * p))) if r.size else 0.0
        return max_rate, tilt

    @property
    def nis_mean(self) -> float:
        return self.nis_sum / self.accepted if self.accepted else 0.0
