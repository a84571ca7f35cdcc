"""Seeded deck motion: sea states (JONSWAP or given sinusoids), Froude-scaled, on a moving deck.

A sea state is turned into sums of sinusoids for heave, roll and pitch
(:class:`controller.deck.Harmonic`), then placed on a :class:`MovingDeck`
with the deck's mean position and drift velocity. Everything is a pure
function of the parameters and a seed, so a scenario is reproducible.

Spectra (``docs/kinematics.md``, "Deck motion"):

* JONSWAP as in DNV-RP-C205 §3.5.5: ``S(ω) = A_γ·S_PM(ω)·γ^exp(−(ω−ωp)²/(2σ²ωp²))``
  with ``S_PM(ω) = 5/16·Hs²·ωp⁴·ω⁻⁵·exp(−5/4·(ωp/ω)⁴)``, ``A_γ = 1 − 0.287·ln γ``,
  σ = 0.07 below ωp and 0.09 above, and γ = 5 when Tp/√Hs ≤ 3.6, 1 when
  ≥ 5, exp(5.75 − 1.15·Tp/√Hs) between.
* Heave with RAO = 1 (an upper bound: the deck moves with the sea surface),
  so its significant amplitude is Hs/2 (SS3 0.44 m, SS4 0.94 m, SS5 1.62 m).
* Roll and pitch as narrow-band JONSWAP-shaped processes (γ = 3.3) at their
  own peak frequencies, scaled to the significant amplitudes of the
  sum-of-sinusoids carrier benchmark quoted in the same notes (SS4 roll
  0.62°, pitch 0.52°; SS5 0.98°, 0.82°; SS6 1.44°, 1.24°; roll 0.286, pitch
  0.524 rad/s). A significant amplitude is 2σ of the process.

Sea states (WMO code; Hs and the most probable modal period Tp as tabulated
in NATO STANAG 4194 / Lee & Bales 1984 for the open ocean): SS3 Hs 0.88 m,
Tp 7.5 s; SS4 1.88 m, 8.8 s; SS5 3.25 m, 9.7 s; SS6 5.0 m, 12.4 s.

Discretisation: ``components`` equal-width bins over the band where the
spectrum holds its energy; one frequency drawn at random inside each bin (so
the record does not repeat), amplitude √(2·S(ω)·Δω), phase uniform.

Encounter frequency for a ship at speed U heading at β to the waves (β = 180°
head seas): ``ωe = ω − ω²·U·cos β / g`` (deep water).

Froude scaling 1:λ onto the platform: lengths ÷ λ, times ÷ √λ (frequencies
× √λ), angles unchanged. A lab hexapod has roughly ±0.3 m of heave, so SS5's
peaks (≈ 3σ = 2.4 m full scale) need λ ≈ 10.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.deck import Harmonic, MovingDeck
from controller.params import GRAVITY_MPS2
from hilmsg.errors import ConfigError

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class SeaState:
    """Full-scale sea state: wave height and period, deck roll/pitch significant amplitudes."""

    code: int
    hs_m: float  # significant wave height
    tp_s: float  # spectral peak period
    roll_deg: float  # significant roll amplitude (2σ)
    pitch_deg: float  # significant pitch amplitude (2σ)
    roll_omega_rad_s: float = 0.286  # peak roll frequency (carrier benchmark)
    pitch_omega_rad_s: float = 0.524  # peak pitch frequency

    def __post_init__(self) -> None:
        if not (self.hs_m > 0 and self.tp_s > 0):
            raise ConfigError(f"sea state {self.code}: Hs and Tp must be > 0")
        if self.roll_deg < 0 or self.pitch_deg < 0:
            raise ConfigError(f"sea state {self.code}: roll/pitch amplitudes must be ≥ 0")

    @property
    def heave_significant_m(self) -> float:
        """Significant heave amplitude with RAO = 1: Hs/2."""
        return 0.5 * self.hs_m


# SS3 roll/pitch are not in the benchmark table: scaled from SS4 by Hs.
SEA_STATES: dict[int, SeaState] = {
    3: SeaState(3, 0.88, 7.5, 0.62 * 0.88 / 1.88, 0.52 * 0.88 / 1.88),
    4: SeaState(4, 1.88, 8.8, 0.62, 0.52),
    5: SeaState(5, 3.25, 9.7, 0.98, 0.82),
    6: SeaState(6, 5.0, 12.4, 1.44, 1.24),
}


def jonswap_gamma(hs_m: float, tp_s: float) -> float:
    """Peak enhancement γ per DNV-RP-C205."""
    k = tp_s / math.sqrt(hs_m)
    if k <= 3.6:
        return 5.0
    if k >= 5.0:
        return 1.0
    return math.exp(5.75 - 1.15 * k)


def jonswap(omega: np.ndarray, hs_m: float, tp_s: float, gamma: float) -> np.ndarray:
    """One-sided JONSWAP spectral density S(ω), m²·s/rad, at frequencies ω (rad/s, > 0)."""
    w = np.asarray(omega, dtype=float)
    wp = 2.0 * math.pi / tp_s
    pm = 5.0 / 16.0 * hs_m**2 * wp**4 * w**-5.0 * np.exp(-1.25 * (wp / w) ** 4)
    sigma = np.where(w <= wp, 0.07, 0.09)
    peak = gamma ** np.exp(-((w - wp) ** 2) / (2.0 * sigma**2 * wp**2))
    return np.asarray((1.0 - 0.287 * math.log(gamma)) * pm * peak)


def encounter_frequency(omega: np.ndarray, ship_speed_mps: float, heading_rad: float) -> np.ndarray:
    """ωe = ω − ω²·U·cos β / g (deep water); β = π is head seas."""
    w = np.asarray(omega, dtype=float)
    return np.asarray(w - w * w * ship_speed_mps * math.cos(heading_rad) / GRAVITY_MPS2)


def spectrum_components(
    significant_amplitude: float,
    omega_peak_rad_s: float,
    gamma: float,
    components: int,
    rng: np.random.Generator,
    band: tuple[float, float] = (0.5, 3.0),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(amplitude, ω, phase) of a JONSWAP-shaped process with the given significant amplitude.

    The spectrum's shape is JONSWAP at the peak ``omega_peak_rad_s``; the
    amplitudes are normalised so that 2·σ equals ``significant_amplitude``.
    ``band`` is the frequency range in multiples of the peak.
    """
    if components < 1:
        raise ConfigError("a sea needs at least one component")
    lo, hi = band[0] * omega_peak_rad_s, band[1] * omega_peak_rad_s
    edges = np.linspace(lo, hi, components + 1)
    d_omega = float(edges[1] - edges[0])
    omega = edges[:-1] + rng.uniform(0.0, 1.0, components) * d_omega
    tp = 2.0 * math.pi / omega_peak_rad_s
    s = jonswap(omega, 1.0, tp, gamma)
    amp = np.sqrt(2.0 * s * d_omega)
    sigma = math.sqrt(float(np.sum(amp**2)) / 2.0)
    if sigma > 0:
        amp *= 0.5 * significant_amplitude / sigma
    phase = rng.uniform(0.0, 2.0 * math.pi, components)
    return amp, omega, phase


@dataclass(frozen=True, slots=True)
class SeaDeckParams:
    """How a sea state moves the deck (full-scale inputs, scaled by ``froude_scale``)."""

    sea_state: SeaState
    froude_scale: float = 10.0  # λ: model = full scale ÷ λ (lengths), ÷ √λ (times)
    components: int = 24  # sinusoids per channel
    ship_speed_mps: float = 0.0  # full scale, for the encounter frequency
    wave_heading_deg: float = 180.0  # β: 180 = head seas
    lever_arm_m: tuple[float, float] = (0.0, 0.0)  # landing spot from the roll/pitch axes (x, y)
    heave_gain: float = 1.0  # RAO (1 = the deck rides the surface: an upper bound)
    attitude_gain: float = 1.0  # scales roll and pitch

    def __post_init__(self) -> None:
        if not (math.isfinite(self.froude_scale) and self.froude_scale >= 1.0):
            raise ConfigError(f"froude_scale = {self.froude_scale!r}: must be ≥ 1")
        if not 1 <= self.components <= 200:
            raise ConfigError(f"components = {self.components}: expected 1–200")
        if self.heave_gain < 0 or self.attitude_gain < 0:
            raise ConfigError("heave_gain and attitude_gain must be ≥ 0")


def _harmonics(
    amp: np.ndarray, omega: np.ndarray, phase: np.ndarray, gain: float
) -> tuple[Harmonic, ...]:
    return tuple(
        Harmonic(float(a) * gain, float(w), float(p))
        for a, w, p in zip(amp, omega, phase, strict=True)
        if w > 0.0 and a * gain != 0.0
    )


def sea_harmonics(
    params: SeaDeckParams, rng: np.random.Generator
) -> tuple[tuple[Harmonic, ...], tuple[Harmonic, ...], tuple[Harmonic, ...]]:
    """(heave, roll, pitch) sums of sinusoids at model scale: m, rad, rad."""
    ss = params.sea_state
    lam = params.froude_scale
    n = params.components
    beta = math.radians(params.wave_heading_deg)
    time_k = math.sqrt(lam)  # model frequencies are √λ faster

    def channel(sig_amp: float, w_peak: float, gamma: float) -> tuple[np.ndarray, ...]:
        a, w, ph = spectrum_components(sig_amp, w_peak, gamma, n, rng)
        if params.ship_speed_mps != 0.0:
            w = np.abs(encounter_frequency(w, params.ship_speed_mps, beta))
        return a, w * time_k, ph

    gamma = jonswap_gamma(ss.hs_m, ss.tp_s)
    wp = 2.0 * math.pi / ss.tp_s
    ha, hw, hph = channel(ss.heave_significant_m / lam, wp, gamma)
    ra, rw, rph = channel(math.radians(ss.roll_deg), ss.roll_omega_rad_s, 3.3)
    pa, pw, pph = channel(math.radians(ss.pitch_deg), ss.pitch_omega_rad_s, 3.3)
    heave = list(_harmonics(ha, hw, hph, params.heave_gain))
    roll = _harmonics(ra, rw, rph, params.attitude_gain)
    pitch = _harmonics(pa, pw, pph, params.attitude_gain)
    # Lever arm (small angles, z up): z_spot = heave − lx·θ + ly·φ at the landing spot.
    lx, ly = params.lever_arm_m
    lx, ly = lx / lam, ly / lam
    if lx != 0.0:
        heave += [Harmonic(-lx * h.amplitude, h.omega_rad_s, h.phase_rad) for h in pitch]
    if ly != 0.0:
        heave += [Harmonic(ly * h.amplitude, h.omega_rad_s, h.phase_rad) for h in roll]
    return tuple(heave), roll, pitch


def sea_deck(
    p0_W: Vec3,
    velocity_W: Vec3,
    params: SeaDeckParams | None,
    rng: np.random.Generator,
    yaw_rad: float = 0.0,
    extra_heave: tuple[Harmonic, ...] = (),
    extra_roll: tuple[Harmonic, ...] = (),
    extra_pitch: tuple[Harmonic, ...] = (),
) -> MovingDeck:
    """A :class:`MovingDeck` at ``p0_W`` drifting at ``velocity_W`` with the sea's motion."""
    heave, roll, pitch = ((), (), ()) if params is None else sea_harmonics(params, rng)
    return MovingDeck(
        p0=p0_W,
        velocity=velocity_W,
        heave=tuple(heave) + tuple(extra_heave),
        roll=tuple(roll) + tuple(extra_roll),
        pitch=tuple(pitch) + tuple(extra_pitch),
        yaw_rad=yaw_rad,
    )


@dataclass(frozen=True)
class DeckTrack:
    """A deck's motion sampled at times ``t_s`` (arrays, for the simulation's truth).

    ``p`` (n, 3) pad centre in W, ``v``, ``a``; ``rpy`` (n, 3) roll, pitch, yaw;
    ``rpy_rate`` (n, 3).
    """

    t_s: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    rpy: np.ndarray
    rpy_rate: np.ndarray


def _sum_vec(
    components: tuple[Harmonic, ...], t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if not components:
        z = np.zeros_like(t)
        return z, z.copy(), z.copy()
    a = np.array([h.amplitude for h in components])
    w = np.array([h.omega_rad_s for h in components])
    ph = np.array([h.phase_rad for h in components])
    arg = np.outer(t, w) + ph
    s, c = np.sin(arg), np.cos(arg)
    return s @ a, c @ (a * w), -(s @ (a * w * w))


def deck_track(deck: MovingDeck, t_s: np.ndarray) -> DeckTrack:
    """Vectorised :meth:`MovingDeck.state` at every time in ``t_s``."""
    t = np.asarray(t_s, dtype=float)
    n = t.shape[0]
    hp, hv, ha = _sum_vec(deck.heave, t)
    rp, rv, _ = _sum_vec(deck.roll, t)
    pp, pv, _ = _sum_vec(deck.pitch, t)
    p0 = np.asarray(deck.p0, dtype=float)
    vel = np.asarray(deck.velocity, dtype=float)
    p = p0[None, :] + t[:, None] * vel[None, :]
    p[:, 2] += hp
    v = np.repeat(vel[None, :], n, axis=0)
    v[:, 2] += hv
    a = np.zeros((n, 3))
    a[:, 2] = ha
    rpy = np.zeros((n, 3))
    rpy[:, 0], rpy[:, 1], rpy[:, 2] = rp, pp, deck.yaw_rad
    rate = np.zeros((n, 3))
    rate[:, 0], rate[:, 1] = rv, pv
    return DeckTrack(t, p, v, a, rpy, rate)


def heave_band_rad_s(deck: MovingDeck, energy: float = 0.9) -> tuple[float, float]:
    """The frequency range holding ``energy`` of the deck's heave variance (rad/s).

    What an operator would tune a wave filter to from the sea state; used to
    place the deck estimator's harmonic bank. (0, 0) for a deck that does not heave.
    """
    comps = [h for h in deck.heave if h.amplitude != 0.0 and h.omega_rad_s > 0.0]
    if not comps:
        return (0.0, 0.0)
    comps.sort(key=lambda h: h.omega_rad_s)
    var = np.array([h.amplitude**2 for h in comps])
    cum = np.cumsum(var) / var.sum()
    tail = 0.5 * (1.0 - energy)
    lo = comps[int(np.searchsorted(cum, tail))].omega_rad_s
    hi = comps[min(len(comps) - 1, int(np.searchsorted(cum, 1.0 - tail)))].omega_rad_s
    return (lo, hi)
