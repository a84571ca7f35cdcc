"""Mixer (paper §3.2): control inputs U ⇄ squared rotor speeds, with the exact inverse.

The paper's printed inverse has index typos (its ω2² carries 2b/cf on U3 where
the forward map gives 2/cf). Here the inverse is computed once from the forward
matrix, so forward∘inverse is the identity by construction (and tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.params import VehicleParams

Vec4 = tuple[float, float, float, float]


def forward_matrix(p: VehicleParams) -> np.ndarray:
    """M with U = M·[Ω1², Ω2², Ω3², Ω4²] (rotor layout in :mod:`controller.params`)."""
    cf, cq = p.cf_n_per_rad2, p.cq_nm_per_rad2
    a, b, l = p.aa_m, p.bb_m, p.cc_m
    return np.array(
        [
            [cf, cf, cf, cf],
            [cf * l, -cf * l, -cf * l, cf * l],
            [cf * a, cf * a, -cf * b, -cf * b],
            [cq, -cq, cq, -cq],
        ]
    )


@dataclass(frozen=True, slots=True)
class Mixer:
    """Forward and inverse mixing with rotor-speed saturation. Plain floats for speed."""

    m: tuple[Vec4, Vec4, Vec4, Vec4]
    m_inv: tuple[Vec4, Vec4, Vec4, Vec4]
    speed_min_rad_s: float
    speed_max_rad_s: float

    @classmethod
    def from_params(cls, p: VehicleParams) -> Mixer:
        m = forward_matrix(p)
        m_inv = np.linalg.inv(m)
        return cls(
            m=_rows(m),
            m_inv=_rows(m_inv),
            speed_min_rad_s=p.rotor_speed_min_rad_s,
            speed_max_rad_s=p.rotor_speed_max_rad_s,
        )

    def forward(self, rotor_rad_s: Vec4) -> Vec4:
        """U = M·Ω² for rotor speeds Ω (rad/s)."""
        s = [w * w for w in rotor_rad_s]
        return _mul(self.m, s)

    def squared_speeds(self, u: Vec4) -> Vec4:
        """Ω² = M⁻¹·U, unclipped (may be negative: infeasible)."""
        return _mul(self.m_inv, u)

    def rotor_speeds(self, u: Vec4) -> tuple[Vec4, bool]:
        """Rotor speeds realising U, each Ωi² clipped to [Ωmin², Ωmax²].

        Returns the speeds and whether any rotor saturated.
        """
        lo = self.speed_min_rad_s * self.speed_min_rad_s
        hi = self.speed_max_rad_s * self.speed_max_rad_s
        s1, s2, s3, s4 = _mul(self.m_inv, u)
        if not (lo <= s1 <= hi and lo <= s2 <= hi and lo <= s3 <= hi and lo <= s4 <= hi):
            # Round-off of the inverse is not saturation: allow 1e-9 of the range.
            eps = 1e-9 * hi
            saturated = not (lo - eps <= min(s1, s2, s3, s4) and max(s1, s2, s3, s4) <= hi + eps)
            s1 = lo if s1 < lo else (hi if s1 > hi else s1)
            s2 = lo if s2 < lo else (hi if s2 > hi else s2)
            s3 = lo if s3 < lo else (hi if s3 > hi else s3)
            s4 = lo if s4 < lo else (hi if s4 > hi else s4)
        else:
            saturated = False
        sqrt = math.sqrt
        return (sqrt(s1), sqrt(s2), sqrt(s3), sqrt(s4)), saturated


def _rows(a: np.ndarray) -> tuple[Vec4, Vec4, Vec4, Vec4]:
    r = [tuple(float(x) for x in row) for row in a]
    return (r[0], r[1], r[2], r[3])  # type: ignore[return-value]


def _mul(m: tuple[Vec4, Vec4, Vec4, Vec4], v: Vec4 | list[float]) -> Vec4:
    v0, v1, v2, v3 = v
    r0, r1, r2, r3 = m
    return (
        r0[0] * v0 + r0[1] * v1 + r0[2] * v2 + r0[3] * v3,
        r1[0] * v0 + r1[1] * v1 + r1[2] * v2 + r1[3] * v3,
        r2[0] * v0 + r2[1] * v1 + r2[2] * v2 + r2[3] * v3,
        r3[0] * v0 + r3[1] * v1 + r3[2] * v2 + r3[3] * v3,
    )


def gyro_residual(rotor_rad_s: Vec4) -> float:
    """Ωr = −Ω1 + Ω2 − Ω3 + Ω4 (≈ 0 in hover), from the signed rotor speeds."""
    w1, w2, w3, w4 = rotor_rad_s
    return -w1 + w2 - w3 + w4
