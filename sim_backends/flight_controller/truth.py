"""The physical truth the emulated sensors observe, and scripted sources of it.

A :class:`TruthSource` is a function of time giving the sensor head H (the
flange-mounted stand-in for the UAV body: IMU, baro, GPS antenna and camera)
and the deck D, in W (ENU, z up):

* ``p_WH_m``, ``v_WH_mps``, ``a_WH_mps2``: position, velocity, acceleration of H;
* ``q_WH``: attitude of H (FLU axes) in W, ``omega_H_rad_s``: its angular rate in H;
* ``p_WD_m``, ``q_WD``: pose of the deck (D: z along the deck normal).

The emulated cell implements it from the emulated robot's flange motion and the
emulated Stewart platform's pose; the scripted sources here serve the standalone
``hilgw emulate fc`` and the tests. They are analytic in position (closed-form
derivatives), with the attitude of a multirotor that tilts its thrust axis
along ``a + g·ẑ`` (or level), and body rates from a central difference of the
attitude.

``t_s`` is seconds since the emulator was activated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from drivers.mavlink.convert import q_conj, q_from_euler_zyx, q_mul, q_normalize
from hilmsg.errors import ConfigError
from hilmsg.frames import Quat, Vec3

GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True, slots=True)
class TruthState:
    p_WH_m: Vec3
    v_WH_mps: Vec3
    a_WH_mps2: Vec3
    q_WH: Quat
    omega_H_rad_s: Vec3
    p_WD_m: Vec3
    q_WD: Quat


class TruthSource(Protocol):
    def sample(self, t_s: float) -> TruthState:
        """The truth at ``t_s`` seconds since the emulator started (must be cheap, pure)."""
        ...


# --- paths of the sensor head (position and its closed-form derivatives) ----------------------


class Path(Protocol):
    def pva(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """Position (m), velocity (m/s), acceleration (m/s²) in W."""
        ...


@dataclass(frozen=True)
class Hover:
    """Hover at ``p_m``, optionally swaying sinusoidally (amplitude per axis, m) at ``period_s``."""

    p_m: Vec3 = (0.0, 0.0, 3.0)
    sway_m: Vec3 = (0.0, 0.0, 0.0)
    period_s: float = 6.0

    def pva(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        w = 2.0 * math.pi / self.period_s
        s, c = math.sin(w * t_s), math.cos(w * t_s)
        a = self.sway_m
        return (
            (self.p_m[0] + a[0] * s, self.p_m[1] + a[1] * s, self.p_m[2] + a[2] * s),
            (a[0] * w * c, a[1] * w * c, a[2] * w * c),
            (-a[0] * w * w * s, -a[1] * w * w * s, -a[2] * w * w * s),
        )


@dataclass(frozen=True)
class FigureEight:
    """A figure-eight (1:2 Lissajous): x = A sin ωt, y = (A/2) sin 2ωt, about ``center_m``."""

    center_m: Vec3 = (0.0, 0.0, 3.0)
    amplitude_m: float = 2.0
    period_s: float = 20.0

    def pva(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        w = 2.0 * math.pi / self.period_s
        A = self.amplitude_m
        c = self.center_m
        s1, c1 = math.sin(w * t_s), math.cos(w * t_s)
        s2, c2 = math.sin(2 * w * t_s), math.cos(2 * w * t_s)
        return (
            (c[0] + A * s1, c[1] + 0.5 * A * s2, c[2]),
            (A * w * c1, A * w * c2, 0.0),
            (-A * w * w * s1, -2.0 * A * w * w * s2, 0.0),
        )


@dataclass(frozen=True)
class StraightDescent:
    """Minimum-jerk (quintic) move from ``start_m`` to ``end_m`` over ``duration_s``, then hold."""

    start_m: Vec3 = (0.0, 0.0, 4.0)
    end_m: Vec3 = (0.0, 0.0, 0.6)
    duration_s: float = 15.0
    delay_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.duration_s > 0.0:
            raise ConfigError(f"descent duration {self.duration_s!r} s must be > 0")

    def pva(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        T = self.duration_s
        tau = min(1.0, max(0.0, (t_s - self.delay_s) / T))
        s = tau**3 * (10 - 15 * tau + 6 * tau * tau)
        ds = 30 * tau * tau * (1 - tau) ** 2 / T
        dds = 60 * tau * (1 - tau) * (1 - 2 * tau) / (T * T)
        if tau in (0.0, 1.0):
            ds = dds = 0.0
        d = tuple(e - b for b, e in zip(self.start_m, self.end_m, strict=True))
        p = tuple(b + s * di for b, di in zip(self.start_m, d, strict=True))
        v = tuple(ds * di for di in d)
        a = tuple(dds * di for di in d)
        return (p[0], p[1], p[2]), (v[0], v[1], v[2]), (a[0], a[1], a[2])


# --- the deck -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class DeckMotion:
    """Ship-like deck motion: heave, roll and pitch sinusoids plus a constant drift.

    Amplitudes in m and rad, periods in s (``docs/kinematics.md``, "Deck motion", gives the
    sea states; these defaults are a moderate sea state scaled to a lab platform).
    """

    p0_m: Vec3 = (0.0, 0.0, 0.5)
    yaw_rad: float = 0.0
    heave_m: float = 0.0
    heave_period_s: float = 8.0
    roll_rad: float = 0.0
    roll_period_s: float = 10.0
    pitch_rad: float = 0.0
    pitch_period_s: float = 7.0
    drift_mps: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("heave_period_s", "roll_period_s", "pitch_period_s"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"deck {name} must be > 0 s")

    @classmethod
    def moving(cls) -> DeckMotion:
        return cls(heave_m=0.15, roll_rad=math.radians(3.0), pitch_rad=math.radians(2.0))

    def pose(self, t_s: float) -> tuple[Vec3, Quat]:
        tau = 2.0 * math.pi
        z = self.heave_m * math.sin(tau * t_s / self.heave_period_s)
        roll = self.roll_rad * math.sin(tau * t_s / self.roll_period_s)
        pitch = self.pitch_rad * math.sin(tau * t_s / self.pitch_period_s)
        p0, d = self.p0_m, self.drift_mps
        p = (p0[0] + d[0] * t_s, p0[1] + d[1] * t_s, p0[2] + d[2] * t_s + z)
        return p, q_from_euler_zyx(roll, pitch, self.yaw_rad)


# --- attitude from the path ---------------------------------------------------------------------


def _thrust_attitude(a_W: Vec3, yaw_rad: float) -> Quat:
    """Attitude of a multirotor whose body z is along ``a + g·ẑ`` with heading ``yaw``."""
    zx, zy, zz = a_W[0], a_W[1], a_W[2] + GRAVITY_MPS2
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx / n, zy / n, zz / n
    cx, cy = math.cos(yaw_rad), math.sin(yaw_rad)
    # y_b = z_b × x_c, x_b = y_b × z_b
    yx, yy, yz = zy * 0.0 - zz * cy, zz * cx - zx * 0.0, zx * cy - zy * cx
    m = math.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / m, yy / m, yz / m
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    return _quat_from_matrix(((xx, yx, zx), (xy, yy, zy), (xz, yz, zz)))


def _quat_from_matrix(R: tuple[Vec3, Vec3, Vec3]) -> Quat:
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    return q_normalize(q)


def body_rate_from_attitudes(q_before: Quat, q_after: Quat, dt_s: float) -> Vec3:
    """Body-frame angular rate that turns ``q_before`` into ``q_after`` over ``dt_s``."""
    d = q_mul(q_conj(q_before), q_after)
    if d[0] < 0.0:
        d = (-d[0], -d[1], -d[2], -d[3])
    vn = math.sqrt(d[1] * d[1] + d[2] * d[2] + d[3] * d[3])
    if vn < 1e-15:
        return (0.0, 0.0, 0.0)
    angle = 2.0 * math.atan2(vn, d[0])
    k = angle / (vn * dt_s)
    return (d[1] * k, d[2] * k, d[3] * k)


@dataclass(frozen=True)
class ScriptedTruth:
    """A :class:`TruthSource` from a head path, a heading and a deck motion.

    ``tilt_with_acceleration``: the head's attitude follows the thrust direction
    of a multirotor flying the path (what the robot reproduces); off, it stays level.
    """

    path: Path
    deck: DeckMotion = DeckMotion()
    yaw_rad: float = 0.0
    tilt_with_acceleration: bool = True
    rate_dt_s: float = 1e-3

    def _attitude(self, t_s: float) -> Quat:
        if not self.tilt_with_acceleration:
            return q_from_euler_zyx(0.0, 0.0, self.yaw_rad)
        return _thrust_attitude(self.path.pva(t_s)[2], self.yaw_rad)

    def sample(self, t_s: float) -> TruthState:
        p, v, a = self.path.pva(t_s)
        q = self._attitude(t_s)
        if self.tilt_with_acceleration:
            h = self.rate_dt_s
            omega = body_rate_from_attitudes(
                self._attitude(t_s - h), self._attitude(t_s + h), 2 * h
            )
        else:
            omega = (0.0, 0.0, 0.0)
        p_D, q_D = self.deck.pose(t_s)
        return TruthState(p, v, a, q, omega, p_D, q_D)


SCENARIOS = ("hover", "figure8", "descent")


def scripted(scenario: str, moving_deck: bool = True, yaw_rad: float = 0.0) -> ScriptedTruth:
    """A ready-made truth: ``hover`` (gentle sway), ``figure8`` or ``descent`` onto the deck."""
    deck = DeckMotion.moving() if moving_deck else DeckMotion()
    if scenario == "hover":
        path: Path = Hover(p_m=(0.0, 0.0, 3.0), sway_m=(0.2, 0.1, 0.05))
    elif scenario == "figure8":
        path = FigureEight(center_m=(0.0, 0.0, 3.0), amplitude_m=2.0, period_s=20.0)
    elif scenario == "descent":
        path = StraightDescent(start_m=(1.0, -1.0, 4.0), end_m=(0.0, 0.0, deck.p0_m[2] + 0.6))
    else:
        raise ConfigError(f"unknown scenario {scenario!r}; known: {', '.join(SCENARIOS)}")
    return ScriptedTruth(path=path, deck=deck, yaw_rad=yaw_rad)
