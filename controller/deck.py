"""Deck motion in the world frame W: the landing pad the Stewart platform reproduces.

A deck's motion is split into a *mean* part (position, velocity, acceleration
of the drifting or translating deck) and an *oscillating* part (heave, and the
roll/pitch attitude): a planner follows the mean from afar and blends the
oscillation in only near the deck.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

from hilmsg.errors import ConfigError

Vec3 = tuple[float, float, float]
PVA = tuple[Vec3, Vec3, Vec3]
_ZERO: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class DeckState:
    """Deck pad centre D in W at one instant."""

    p: Vec3
    v: Vec3
    a: Vec3
    rpy: Vec3  # roll, pitch, yaw (ZYX), rad
    rpy_rate: Vec3

    @property
    def pva(self) -> PVA:
        return self.p, self.v, self.a


class DeckMotion(Protocol):
    def mean(self, t_s: float) -> PVA: ...
    def oscillation(self, t_s: float) -> PVA: ...
    def state(self, t_s: float) -> DeckState: ...


@dataclass(frozen=True, slots=True)
class Harmonic:
    """One sinusoidal component a·sin(ω·t + φ)."""

    amplitude: float
    omega_rad_s: float
    phase_rad: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.amplitude) and math.isfinite(self.omega_rad_s)):
            raise ConfigError(f"harmonic {self!r}: values must be finite")
        if self.omega_rad_s < 0:
            raise ConfigError(f"harmonic {self!r}: ω must be ≥ 0")

    def at(self, t: float) -> tuple[float, float, float]:
        arg = self.omega_rad_s * t + self.phase_rad
        s, c = math.sin(arg), math.cos(arg)
        w = self.omega_rad_s
        return self.amplitude * s, self.amplitude * w * c, -self.amplitude * w * w * s


def _sum(components: tuple[Harmonic, ...], t: float) -> tuple[float, float, float]:
    p = v = a = 0.0
    for h in components:
        hp, hv, ha = h.at(t)
        p += hp
        v += hv
        a += ha
    return p, v, a


@dataclass(frozen=True, slots=True)
class MovingDeck:
    """A deck at ``p0`` moving at constant velocity, with harmonic heave, roll and pitch.

    With no velocity and no harmonics it is the paper's static platform.
    """

    p0: Vec3
    velocity: Vec3 = _ZERO
    heave: tuple[Harmonic, ...] = field(default=())
    roll: tuple[Harmonic, ...] = field(default=())
    pitch: tuple[Harmonic, ...] = field(default=())
    yaw_rad: float = 0.0

    def mean(self, t_s: float) -> PVA:
        p0, v = self.p0, self.velocity
        return (p0[0] + v[0] * t_s, p0[1] + v[1] * t_s, p0[2] + v[2] * t_s), v, _ZERO

    def oscillation(self, t_s: float) -> PVA:
        hp, hv, ha = _sum(self.heave, t_s)
        return (0.0, 0.0, hp), (0.0, 0.0, hv), (0.0, 0.0, ha)

    def state(self, t_s: float) -> DeckState:
        (mp, mv, _ma) = self.mean(t_s)
        hp, hv, ha = _sum(self.heave, t_s)
        rp, rv, _ = _sum(self.roll, t_s)
        pp, pv, _ = _sum(self.pitch, t_s)
        return DeckState(
            p=(mp[0], mp[1], mp[2] + hp),
            v=(mv[0], mv[1], mv[2] + hv),
            a=(0.0, 0.0, ha),
            rpy=(rp, pp, self.yaw_rad),
            rpy_rate=(rv, pv, 0.0),
        )
