"""Smooth references: quintic segments, replanned toward a moving target.

A 23 m step fed straight to the controller saturates everything; a quintic
(minimum-jerk when both ends are at rest) with matched position, velocity and
acceleration at both ends is the reference the paper's run needs
(``docs/control.md``, "The backstepping law, corrected" and "Reference planning").

Two ways to chase a moving target:

* :class:`QuinticPlanner` re-solves the segment from the present reference
  state to the target's predicted state at the arrival time, so the
  reference stays C² across a replan.
* :class:`RelativeApproach` plans the *offset* to the target instead:
  reference = target(t) + offset(t), with the offset a quintic to zero. The
  target's own velocity and acceleration become feed-forward at every step,
  and the vehicle ends synchronised with the target by construction. The
  target's oscillating part (heave) is blended in smoothly, so far from the
  deck the vehicle does not copy the deck's heave.
"""

from __future__ import annotations

from dataclasses import dataclass

from hilmsg.errors import ConfigError

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Quintic1D:
    """x(τ) = Σ c_k τ^k on τ ∈ [0, T], matching (x, ẋ, ẍ) at both ends."""

    c: tuple[float, float, float, float, float, float]
    duration_s: float

    @classmethod
    def solve(
        cls,
        x0: float,
        v0: float,
        a0: float,
        x1: float,
        v1: float,
        a1: float,
        duration_s: float,
    ) -> Quintic1D:
        if not duration_s > 0.0:
            raise ConfigError(f"quintic duration {duration_s} s must be > 0")
        T = duration_s
        T2, T3, T4, T5 = T * T, T**3, T**4, T**5
        dx = x1 - x0 - v0 * T - 0.5 * a0 * T2
        dv = v1 - v0 - a0 * T
        da = a1 - a0
        c3 = (10.0 * dx - 4.0 * dv * T + 0.5 * da * T2) / T3
        c4 = (-15.0 * dx + 7.0 * dv * T - da * T2) / T4
        c5 = (6.0 * dx - 3.0 * dv * T + 0.5 * da * T2) / T5
        return cls((x0, v0, 0.5 * a0, c3, c4, c5), T)

    def eval(self, tau: float) -> tuple[float, float, float, float]:
        """(x, ẋ, ẍ, x⃛) at τ; before 0 the start state, beyond T the end position
        advanced at the end velocity (zero acceleration)."""
        c0, c1, c2, c3, c4, c5 = self.c
        T = self.duration_s
        if tau <= 0.0:
            return c0, c1, 2.0 * c2, 6.0 * c3
        extra = 0.0
        if tau > T:
            extra = tau - T
            tau = T
        x = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
        v = c1 + tau * (2.0 * c2 + tau * (3.0 * c3 + tau * (4.0 * c4 + tau * 5.0 * c5)))
        a = 2.0 * c2 + tau * (6.0 * c3 + tau * (12.0 * c4 + tau * 20.0 * c5))
        j = 6.0 * c3 + tau * (24.0 * c4 + tau * 60.0 * c5)
        if extra > 0.0:
            return x + v * extra, v, 0.0, 0.0
        return x, v, a, j


@dataclass(frozen=True, slots=True)
class Quintic3D:
    t0_s: float
    axes: tuple[Quintic1D, Quintic1D, Quintic1D]

    @classmethod
    def solve(
        cls,
        t0_s: float,
        p0: Vec3,
        v0: Vec3,
        a0: Vec3,
        p1: Vec3,
        v1: Vec3,
        a1: Vec3,
        duration_s: float,
    ) -> Quintic3D:
        axes = tuple(
            Quintic1D.solve(p0[i], v0[i], a0[i], p1[i], v1[i], a1[i], duration_s) for i in range(3)
        )
        return cls(t0_s, axes)  # type: ignore[arg-type]

    @property
    def t_end_s(self) -> float:
        return self.t0_s + self.axes[0].duration_s

    def eval(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        tau = t_s - self.t0_s
        x = self.axes[0].eval(tau)
        y = self.axes[1].eval(tau)
        z = self.axes[2].eval(tau)
        return (x[0], y[0], z[0]), (x[1], y[1], z[1]), (x[2], y[2], z[2])


def smoothstep5(s: float) -> tuple[float, float, float]:
    """w(s) = 10s³ − 15s⁴ + 6s⁵ on [0, 1] and its first two derivatives in s."""
    if s <= 0.0:
        return 0.0, 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0, 0.0
    s2 = s * s
    return (
        s2 * s * (10.0 + s * (-15.0 + 6.0 * s)),
        30.0 * s2 * (1.0 - s) ** 2,
        60.0 * s * (1.0 - s) * (1.0 - 2.0 * s),
    )


class QuinticPlanner:
    """Point-to-point quintic toward a target, replanned from the reference's own state."""

    __slots__ = ("_seg",)

    def __init__(self, t0_s: float, p0: Vec3, v0: Vec3 = (0.0, 0.0, 0.0)) -> None:
        z = (0.0, 0.0, 0.0)
        self._seg = Quintic3D.solve(t0_s, p0, v0, z, p0, v0, z, 1.0)

    @property
    def segment(self) -> Quintic3D:
        return self._seg

    def replan(
        self,
        t_s: float,
        target_p: Vec3,
        target_v: Vec3,
        target_a: Vec3,
        arrival_s: float,
        min_duration_s: float = 0.5,
    ) -> None:
        """Re-solve from the present reference state at ``t_s`` to the target at ``arrival_s``."""
        p, v, a = self._seg.eval(t_s)
        duration = max(arrival_s - t_s, min_duration_s)
        self._seg = Quintic3D.solve(t_s, p, v, a, target_p, target_v, target_a, duration)

    def eval(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        return self._seg.eval(t_s)


class RelativeApproach:
    """Reference = target + offset(t), the offset a quintic to ``final_offset`` over T.

    The target is given at every call as its mean motion (p, v, a) and its
    oscillating part (heave etc., p, v, a), as a deck estimator provides them.
    The oscillating part is blended in with a C² smoothstep over the same T.
    """

    __slots__ = ("_blend_T", "_offset", "_t0")

    def __init__(
        self,
        t0_s: float,
        offset0: Vec3,
        offset_rate0: Vec3,
        duration_s: float,
        final_offset: Vec3 = (0.0, 0.0, 0.0),
    ) -> None:
        z = (0.0, 0.0, 0.0)
        self._t0 = t0_s
        self._blend_T = duration_s
        self._offset = Quintic3D.solve(
            t0_s, offset0, offset_rate0, z, final_offset, z, z, duration_s
        )

    @property
    def arrival_s(self) -> float:
        return self._offset.t_end_s

    def eval(
        self,
        t_s: float,
        mean: tuple[Vec3, Vec3, Vec3],
        oscillation: tuple[Vec3, Vec3, Vec3] = (
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
        ),
    ) -> tuple[Vec3, Vec3, Vec3]:
        """(p, v, a) of the reference at ``t_s``."""
        ax, ay, az = self._offset.axes
        tau = t_s - self._offset.t0_s
        xp, xv, xa, _ = ax.eval(tau)
        yp, yv, ya, _ = ay.eval(tau)
        zp, zv, za, _ = az.eval(tau)
        (mp, mv, ma) = mean
        (hp, hv, ha) = oscillation
        T = self._blend_T
        w, dw, ddw = smoothstep5((t_s - self._t0) / T)
        dw /= T
        ddw /= T * T
        dw2 = 2.0 * dw
        p = (mp[0] + xp + w * hp[0], mp[1] + yp + w * hp[1], mp[2] + zp + w * hp[2])
        v = (
            mv[0] + xv + w * hv[0] + dw * hp[0],
            mv[1] + yv + w * hv[1] + dw * hp[1],
            mv[2] + zv + w * hv[2] + dw * hp[2],
        )
        a = (
            ma[0] + xa + w * ha[0] + dw2 * hv[0] + ddw * hp[0],
            ma[1] + ya + w * ha[1] + dw2 * hv[1] + ddw * hp[1],
            ma[2] + za + w * ha[2] + dw2 * hv[2] + ddw * hp[2],
        )
        return p, v, a
