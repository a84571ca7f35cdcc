"""Wind as a disturbance input: steady wind, discrete gusts, seeded turbulence (in W).

Gusts are the "1 − cosine" discrete gust of the airworthiness standards
(EASA CS-25.341, MIL-F-8785C §3.7.3). Turbulence is a seeded sum of
sinusoids whose amplitudes follow the Dryden longitudinal spectrum
(MIL-F-8785C), frozen in the world frame: a pure function of time, so runs
are reproducible and the integrator sees a smooth input.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hilmsg.errors import ConfigError

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Gust:
    """A 1 − cos gust: u(t) = ½·A·(1 − cos(2π·(t − t0)/T)) for t0 ≤ t ≤ t0 + T."""

    start_s: float
    duration_s: float
    amplitude_mps: Vec3

    def __post_init__(self) -> None:
        if not self.duration_s > 0:
            raise ConfigError(f"gust duration {self.duration_s} s must be > 0")

    def at(self, t: float) -> Vec3:
        tau = t - self.start_s
        if tau < 0.0 or tau > self.duration_s:
            return (0.0, 0.0, 0.0)
        k = 0.5 * (1.0 - math.cos(2.0 * math.pi * tau / self.duration_s))
        a = self.amplitude_mps
        return (k * a[0], k * a[1], k * a[2])


@dataclass(frozen=True, slots=True)
class Turbulence:
    """Dryden-shaped turbulence of intensity σ (m/s) and length scale L (m), seeded."""

    sigma_mps: float = 0.0
    length_scale_m: float = 50.0
    airspeed_mps: float = 5.0  # frozen-field speed that turns the spatial spectrum into time
    seed: int = 0
    components: int = 24
    _table: tuple[np.ndarray, np.ndarray, np.ndarray] | None = field(
        default=None, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        if self.sigma_mps < 0 or self.length_scale_m <= 0 or self.airspeed_mps <= 0:
            raise ConfigError(f"turbulence {self!r}: σ ≥ 0, L > 0, V > 0 needed")
        rng = np.random.default_rng(self.seed)
        # Log-spaced frequencies from 0.01 to 10 rad/s; amplitude from the Dryden PSD
        # Φ(ω) = σ²·(2L/πV)·1 / (1 + (Lω/V)²), a = sqrt(2·Φ·Δω).
        omegas = np.geomspace(0.01, 10.0, self.components)
        edges = np.concatenate(([omegas[0]], np.sqrt(omegas[1:] * omegas[:-1]), [omegas[-1]]))
        d_omega = np.diff(edges)
        L, V = self.length_scale_m, self.airspeed_mps
        psd = self.sigma_mps**2 * (2.0 * L / (math.pi * V)) / (1.0 + (L * omegas / V) ** 2)
        amp = np.sqrt(2.0 * psd * d_omega)
        # Normalise to the requested σ (the truncated band loses a little variance).
        total = math.sqrt(float(np.sum(amp**2)) / 2.0)
        if total > 0:
            amp *= self.sigma_mps / total
        phases = rng.uniform(0.0, 2.0 * math.pi, size=(3, self.components))
        object.__setattr__(self, "_table", (omegas, amp, phases))

    def at(self, t: float) -> Vec3:
        if self.sigma_mps == 0.0 or self._table is None:
            return (0.0, 0.0, 0.0)
        omegas, amp, phases = self._table
        arg = omegas * t
        u = np.sin(arg[None, :] + phases) @ amp
        return (float(u[0]), float(u[1]), 0.5 * float(u[2]))


@dataclass(frozen=True, slots=True)
class WindModel:
    """Total wind in W at time t: steady + gusts + turbulence."""

    steady_mps: Vec3 = (0.0, 0.0, 0.0)
    gusts: tuple[Gust, ...] = ()
    turbulence: Turbulence = field(default_factory=Turbulence)

    @property
    def calm(self) -> bool:
        return (
            self.steady_mps == (0.0, 0.0, 0.0)
            and not self.gusts
            and self.turbulence.sigma_mps == 0.0
        )

    def at(self, t: float) -> Vec3:
        wx, wy, wz = self.steady_mps
        for g in self.gusts:
            gx, gy, gz = g.at(t)
            wx += gx
            wy += gy
            wz += gz
        tx, ty, tz = self.turbulence.at(t)
        return (wx + tx, wy + ty, wz + tz)
