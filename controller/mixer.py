"""Mixer (paper §3.2): control inputs U ⇄ squared rotor speeds, with the exact inverse.

The paper's printed inverse has index typos (its ω2² carries 2b/cf on U3 where
the forward map gives 2/cf). Here the inverse is computed once from the forward
matrix, so forward∘inverse is the identity by construction (and tested).
"""

from __future__ import annotations

import math
from collections.abc import Callable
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
        """Rotor speeds realising U, prioritised at saturation. Returns (speeds, saturated).

        When some Ωi² leave [Ωmin², Ωmax²] (``allocate``): roll and pitch torque
        first, then thrust, then yaw, so that an attitude is never lost to rotor
        clipping (clipping each rotor alone can reverse a torque). Feasible
        demands are realised exactly.
        """
        lo = self.speed_min_rad_s * self.speed_min_rad_s
        hi = self.speed_max_rad_s * self.speed_max_rad_s
        s1, s2, s3, s4 = _mul(self.m_inv, u)
        if not (lo <= s1 <= hi and lo <= s2 <= hi and lo <= s3 <= hi and lo <= s4 <= hi):
            # Round-off of the inverse is not saturation: allow 1e-9 of the range.
            eps = 1e-9 * hi
            saturated = not (lo - eps <= min(s1, s2, s3, s4) and max(s1, s2, s3, s4) <= hi + eps)
            if saturated:
                s1, s2, s3, s4 = self.allocate(u, lo, hi)
            s1 = lo if s1 < lo else (hi if s1 > hi else s1)
            s2 = lo if s2 < lo else (hi if s2 > hi else s2)
            s3 = lo if s3 < lo else (hi if s3 > hi else s3)
            s4 = lo if s4 < lo else (hi if s4 > hi else s4)
        else:
            saturated = False
        sqrt = math.sqrt
        return (sqrt(s1), sqrt(s2), sqrt(s3), sqrt(s4)), saturated

    def allocate(self, u: Vec4, lo: float, hi: float) -> Vec4:
        """Ω² for an infeasible U: roll/pitch torque first (scaled only if it alone cannot be
        met), then the thrust nearest to U1, then as much yaw torque as keeps that thrust
        (yaw costs the most rotor speed: cq ≪ cf·arm).

        Ω² = T·c + τ with c = M⁻¹'s U1 column (> 0) and τ = M⁻¹·(0, U2, U3, U4): for a
        torque part τ the thrusts that fit form the interval
        [maxᵢ (lo − τᵢ)/cᵢ, minᵢ (hi − τᵢ)/cᵢ], linear in a scale of τ.
        """
        m = self.m_inv
        c = (m[0][0], m[1][0], m[2][0], m[3][0])
        rp = _mul(m, (0.0, u[1], u[2], 0.0))
        yw = _mul(m, (0.0, 0.0, 0.0, u[3]))

        def interval(a: float, b: float) -> tuple[float, float]:
            tau = [a * rp[i] + b * yw[i] for i in range(4)]
            t_lo = max((lo - tau[i]) / c[i] for i in range(4))
            t_hi = min((hi - tau[i]) / c[i] for i in range(4))
            return t_lo, t_hi

        def largest(f: Callable[[float], tuple[float, float]]) -> float:
            a, b = 0.0, 1.0  # f(a) feasible, f(b) not
            for _ in range(12):
                mid = 0.5 * (a + b)
                t_lo, t_hi = f(mid)
                if t_lo <= t_hi:
                    a = mid
                else:
                    b = mid
            return a

        u1 = u[0]
        k_rp, k_yaw = 1.0, 0.0
        t_lo, t_hi = interval(1.0, 0.0)
        if t_lo > t_hi:
            # Roll and pitch alone exceed the rotors: scale them, no yaw.
            k_rp = largest(lambda a: interval(a, 0.0))
        elif t_lo <= u1 <= t_hi:
            # Thrust and roll/pitch fit: as much yaw as keeps the thrust.
            def keeps_thrust(b: float) -> tuple[float, float]:
                lo_b, hi_b = interval(1.0, b)
                return (0.0, 1.0) if lo_b <= u1 <= hi_b else (1.0, 0.0)

            k_yaw = 1.0 if keeps_thrust(1.0)[0] == 0.0 else largest(keeps_thrust)
        t_lo, t_hi = interval(k_rp, k_yaw)
        # The thrust as near the demand as the interval allows.
        T = u[0] if t_lo <= u[0] <= t_hi else (t_lo if u[0] < t_lo else t_hi)
        return (
            T * c[0] + k_rp * rp[0] + k_yaw * yw[0],
            T * c[1] + k_rp * rp[1] + k_yaw * yw[1],
            T * c[2] + k_rp * rp[2] + k_yaw * yw[2],
            T * c[3] + k_rp * rp[3] + k_yaw * yw[3],
        )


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
