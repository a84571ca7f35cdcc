"""What the Stewart driver may send, whatever the wire format and whatever the input.

Three stages, none of which knows about bytes, sockets or clocks:

1. :class:`TargetChecker` gives each new loop target (``StewartLegTarget``) a
   verdict with reasons: finite, within the stroke (with margin), feed-forward
   and implied leg speeds and accelerations within the limits (with a stated
   tolerance), and, when enabled, a deck pose exists for the lengths (FK) whose
   joint cones and conditioning pass :func:`controller.stewart_kinematics.check_pose`.
   A refused target is never used: the driver stops and holds.
2. :class:`LegStream` turns references into the sample sequence that is sent,
   one sample per stream period ``dt``: a *ramp* (engage, park) approaches the
   reference with a gentle relative speed and acceleration and lands on it
   without overshoot; *tracking* follows it with the full limits; a *stop*
   decelerates at the acceleration limit. Every sample then passes
   :func:`controller.stewart_kinematics.limit_leg_step` (stroke with margin,
   speed, acceleration, braking-aware), so what leaves this stage is within
   the limits by construction.
3. :class:`StreamAudit` checks the samples again, independently, as a stream:
   stroke, ``|Δl| ≤ v_max·dt`` and ``|Δ²l| ≤ a_max·dt²`` per sequence step. The
   driver audits every sample before sending it (a failure is not sent, the
   driver latches a fault); the emulator audits what it receives; tests and
   the benchmark count violations with it.

Limits are guaranteed on the *sample sequence at the nominal period*: the
controller is expected to interpolate at its own rate (as Length-mode motion
bases do). Limits come from :class:`controller.stewart_kinematics.StewartGeometry`
(the installed unit's datasheet values), never from the wire.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from controller.motion_limits import braking_speed_bound
from controller.stewart_fast import FastGeometry
from controller.stewart_kinematics import (
    StewartGeometry,
    check_pose,
    forward_kinematics,
    limit_leg_step,
)
from drivers.stewart import fastlimits
from drivers.stewart.protocol import SEQ_MODULUS
from hilmsg.errors import ConfigError
from hilmsg.frames import Joints6
from hilmsg.stewart import StewartCommand, StewartLegTarget

PARK_ABOVE_STROKE_MIN_M = 0.015
"""Default park lengths: every leg this far above its shortest length (settled, level)."""


def default_park_lengths(geom: StewartGeometry) -> Joints6:
    """All legs equal, just above the retracted end: the settled (parked) deck, level."""
    v = geom.leg_min_m + PARK_ABOVE_STROKE_MIN_M
    return (v, v, v, v, v, v)


def as_joints6(values: object) -> Joints6:
    """Six Python floats from six numbers (a sequence or an array); ValueError otherwise."""
    if type(values) is np.ndarray and values.shape == (6,) and values.dtype == np.float64:
        a = values.tolist()  # the same doubles, without a numpy call per element
    elif type(values) in (tuple, list) and len(values) == 6:  # type: ignore[arg-type]
        a = [float(x) for x in values]  # type: ignore[attr-defined]
    else:
        a = [float(x) for x in np.asarray(values, dtype=np.float64).reshape(6)]
    return (a[0], a[1], a[2], a[3], a[4], a[5])


@dataclass(frozen=True)
class SafetyParams:
    """Limits and ramps of the driver (SI); stroke, speed and acceleration from ``geometry``."""

    geometry: StewartGeometry = field(default_factory=StewartGeometry.example_lab)
    # Engage and park approach: speed and acceleration *relative to the reference*.
    ramp_speed_mps: float = 0.05
    ramp_accel_mps2: float = 0.5
    # A ramp becomes tracking when every leg is this close to the reference (and
    # nearly at its speed); tracking falls back to a ramp when it lags by more than release_m.
    capture_m: float = 2e-4
    release_m: float = 0.01
    # Target checks allow this fraction above the speed/acceleration limits: targets are
    # sampled at the loop's rate with its jitter; the exact limits are enforced on the stream.
    target_tolerance: float = 0.25
    # A target older than this is not compared with the next one (the loop restarted).
    target_compare_window_s: float = 0.1
    check_geometry: bool = True  # FK each target; check joint cones and conditioning
    park_lengths_m: Joints6 | None = None  # default: default_park_lengths(geometry)

    def __post_init__(self) -> None:
        g = self.geometry
        problems = []
        if not 0.0 < self.ramp_speed_mps <= g.leg_speed_max_mps:
            problems.append(
                f"ramp_speed_mps {self.ramp_speed_mps!r} must be in (0, {g.leg_speed_max_mps}]"
            )
        if not 0.0 < self.ramp_accel_mps2 <= g.leg_accel_max_mps2:
            problems.append(
                f"ramp_accel_mps2 {self.ramp_accel_mps2!r} must be in (0, {g.leg_accel_max_mps2}]"
            )
        if not 0.0 < self.capture_m < self.release_m:
            problems.append("need 0 < capture_m < release_m")
        if not 0.0 <= self.target_tolerance <= 1.0:
            problems.append(f"target_tolerance {self.target_tolerance!r} must be in [0, 1]")
        if not self.target_compare_window_s > 0.0:
            problems.append("target_compare_window_s must be > 0")
        park = self.park
        if (
            not all(math.isfinite(v) and g.stroke_lower_m <= v <= g.stroke_upper_m for v in park)
            or len(park) != 6
        ):
            problems.append(
                f"park_lengths_m {park!r} must be six lengths within "
                f"{g.stroke_lower_m:.4f}..{g.stroke_upper_m:.4f} m"
            )
        if problems:
            raise ConfigError("SafetyParams: " + "; ".join(problems))

    @property
    def park(self) -> Joints6:
        if self.park_lengths_m is None:
            return default_park_lengths(self.geometry)
        return self.park_lengths_m


# --------------------------------------------------------------------------- 1. targets


@dataclass(frozen=True, slots=True)
class TargetVerdict:
    ok: bool
    reasons: tuple[str, ...] = ()

    @property
    def reason(self) -> str:
        return "; ".join(self.reasons)


ACCEPTED = TargetVerdict(True)


class TargetChecker:
    """Verdicts on successive loop targets (keeps the previous one to check speeds).

    The geometry check runs compiled first (``fast``, :mod:`controller.stewart_fast`):
    a pose it finds clearly inside every limit is accepted; any other is judged by the
    reference functions, whose verdict and reasons are the target's.
    """

    def __init__(self, params: SafetyParams, fast: FastGeometry | None = None) -> None:
        self.params = params
        self.fast = fast
        self._prev: StewartLegTarget | None = None
        self._seed_p: np.ndarray | None = None
        self._seed_R: np.ndarray | None = None

    def reset(self) -> None:
        self._prev = None

    def check(self, t: StewartLegTarget) -> TargetVerdict:
        if t.command != StewartCommand.ENGAGE:
            return ACCEPTED  # HOLD and PARK carry no lengths to use: always accepted
        g = self.params.geometry
        reasons: list[str] = []
        lengths_finite = all(math.isfinite(v) for v in t.lengths_m)
        speeds_finite = all(math.isfinite(v) for v in t.speeds_mps)
        for i, v in enumerate(t.lengths_m):
            if not math.isfinite(v):
                reasons.append(f"leg {i + 1} length is not finite ({v!r})")
            elif v < g.stroke_lower_m:
                reasons.append(
                    f"leg {i + 1} length {v:.4f} m < {g.stroke_lower_m:.4f} m (stroke min + margin)"
                )
            elif v > g.stroke_upper_m:
                reasons.append(
                    f"leg {i + 1} length {v:.4f} m > {g.stroke_upper_m:.4f} m (stroke max − margin)"
                )
        k = 1.0 + self.params.target_tolerance
        vmax, amax = g.leg_speed_max_mps * k, g.leg_accel_max_mps2 * k
        for i, v in enumerate(t.speeds_mps):
            if not math.isfinite(v):
                reasons.append(f"leg {i + 1} feed-forward speed is not finite ({v!r})")
            elif abs(v) > vmax:
                reasons.append(f"leg {i + 1} feed-forward speed {v:.4g} m/s beyond ±{vmax:.4g} m/s")
        prev = self._prev
        if prev is not None and lengths_finite and speeds_finite:
            dt = (t.stamp_ns - prev.stamp_ns) * 1e-9
            if dt <= 0.0:
                reasons.append(f"stamp_ns does not advance ({dt * 1e3:.3f} ms after the previous)")
            elif dt <= self.params.target_compare_window_s:
                for i in range(6):
                    speed = (t.lengths_m[i] - prev.lengths_m[i]) / dt
                    if abs(speed) > vmax:
                        reasons.append(
                            f"leg {i + 1} moves {speed:.4g} m/s since the previous target "
                            f"(beyond ±{vmax:.4g} m/s)"
                        )
                    accel = (t.speeds_mps[i] - prev.speeds_mps[i]) / dt
                    if abs(accel) > amax:
                        reasons.append(
                            f"leg {i + 1} feed-forward acceleration {accel:.4g} m/s² "
                            f"beyond ±{amax:.4g} m/s²"
                        )
        if lengths_finite and speeds_finite:
            self._prev = t
        if self.params.check_geometry and lengths_finite and not reasons:
            reasons.extend(self._geometry_reasons(t.lengths_m))
        return TargetVerdict(not reasons, tuple(reasons))

    def _geometry_reasons(self, lengths: Joints6) -> list[str]:
        g = self.params.geometry
        if self.fast is not None:
            pose, clear = self.fast.check(lengths, self._seed_p, self._seed_R)
            if clear and pose is not None:
                self._seed_p, self._seed_R = pose.p_PD, pose.R_PD
                return []
        fk = forward_kinematics(g, lengths, self._seed_p, self._seed_R)
        if not fk.converged:
            fk = forward_kinematics(g, lengths)  # from neutral, in case the seed was poor
        if not fk.converged:
            self._seed_p = self._seed_R = None
            return [f"no deck pose has these leg lengths (FK residual {fk.residual_m:.3g} m)"]
        self._seed_p, self._seed_R = fk.p_PD, fk.R_PD
        return list(check_pose(g, fk.p_PD, fk.R_PD).reasons)


# --------------------------------------------------------------------------- 2. the stream


class StreamMode(IntEnum):
    REST = 0  # at rest at ``lengths``
    RAMP = 1  # approaching a reference with the ramp limits
    TRACK = 2  # following a reference with the full limits
    STOP = 3  # decelerating to rest


@dataclass(frozen=True, slots=True)
class StreamSample:
    lengths_m: Joints6
    speeds_mps: Joints6  # (this sample − previous) / dt
    clamped: bool  # the limiter had to change the request
    error_m: float  # largest |reference − sample| (0 for a stop)


class LegStream:
    """Sample generator at the stream period ``dt_s``. State: lengths, speeds, mode.

    ``compiled``: the per-sample arithmetic in :mod:`drivers.stewart.fastlimits` (the same
    samples to the bit); False: the numpy expressions below (the reference).
    """

    def __init__(
        self, params: SafetyParams, dt_s: float, lengths_m: Joints6, compiled: bool = False
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ConfigError(f"stream period {dt_s!r} s must be > 0")
        self.params = params
        self.dt_s = dt_s
        self._l = np.array(lengths_m, dtype=np.float64)
        self._v = np.zeros(6)
        self._w = np.zeros(6)  # speed relative to the reference
        self.mode = StreamMode.REST
        self.compiled = compiled
        limits = params.geometry.leg_limit_arrays
        self._limits = tuple(np.array(a, dtype=np.float64) for a in limits)
        if compiled:
            self._warm_up()

    def _warm_up(self) -> None:
        """Load (or compile) the kernels now, on scratch state, not in the first cycle."""
        lower, upper, speed, accel = self._limits
        z = np.zeros(6)
        fastlimits.stream_step(
            self._l.copy(), z.copy(), z.copy(), self._l.copy(), z.copy(), self.dt_s,
            1.0, 1.0, lower, upper, speed, accel, 1e-9,
        )  # fmt: skip
        fastlimits.stream_stop(
            self._l.copy(), z.copy(), z.copy(), self.dt_s, lower, upper, speed, accel, 1e-9
        )

    @property
    def lengths(self) -> Joints6:
        return as_joints6(self._l)

    @property
    def speeds(self) -> Joints6:
        return as_joints6(self._v)

    @property
    def at_rest(self) -> bool:
        return not any(self._v.tolist())  # every speed exactly 0.0 (NaN counts as moving)

    def seed(self, lengths_m: Joints6) -> None:
        """Start from rest at ``lengths_m`` (the measured lengths)."""
        lv = np.array(lengths_m, dtype=np.float64)
        if lv.shape != (6,) or not np.all(np.isfinite(lv)):
            raise ValueError(f"seed lengths must be six finite values, got {lengths_m!r}")
        self._l = lv
        self._v = np.zeros(6)
        self._w = np.zeros(6)
        self.mode = StreamMode.REST

    def step(self, ref_m: Joints6, ref_speed_mps: Joints6, *, ramp: bool) -> StreamSample:
        """One sample towards ``ref_m`` (the reference at this sample's time), moving at
        ``ref_speed_mps``. ``ramp`` forces the gentle approach (engage, park); otherwise a
        ramp that has captured the reference becomes tracking."""
        p = self.params
        g = p.geometry
        dt = self.dt_s
        ref = np.array(ref_m, dtype=np.float64)
        vref = np.array(ref_speed_mps, dtype=np.float64)
        isfinite = math.isfinite
        if not all(map(isfinite, ref.tolist())) or not all(map(isfinite, vref.tolist())):
            raise ValueError("LegStream.step: reference must be finite (checked targets only)")
        if ramp or self.mode in (StreamMode.REST, StreamMode.STOP):
            self.mode = StreamMode.RAMP
        tracking = self.mode == StreamMode.TRACK
        v_rel = g.leg_speed_max_mps if tracking else p.ramp_speed_mps
        a_rel = g.leg_accel_max_mps2 if tracking else p.ramp_accel_mps2
        if self.compiled:
            lower, upper, speed, accel = self._limits
            l_, v_, w_ = self._l, self._v, self._w
            clamped, err = fastlimits.stream_step(
                l_, v_, w_, ref, vref, dt, v_rel, a_rel, lower, upper, speed, accel, 1e-9
            )
            if not math.isfinite(err):
                raise ValueError("target lengths must be six finite values")
            return self._after_step(ramp, err, a_rel, clamped)
        # Error at the previous sample's time (the reference moved vref·dt since).
        e = ref - vref * dt - self._l
        w_des = np.sign(e) * np.minimum(
            v_rel, braking_speed_bound(np.abs(e), np.full(6, a_rel), dt)
        )
        w = np.clip(w_des, self._w - a_rel * dt, self._w + a_rel * dt)
        request = self._l + (vref + w) * dt
        out = limit_leg_step(g, request, self._l, self._v, dt)
        self._l, self._v = out.lengths_m, out.speeds_mps
        self._w = self._v - vref
        err = float(np.max(np.abs(ref - self._l)))
        return self._after_step(ramp, err, a_rel, bool(out.reasons))

    def _after_step(self, ramp: bool, err: float, a_rel: float, clamped: bool) -> StreamSample:
        p = self.params
        if self.mode == StreamMode.RAMP:
            limit = a_rel * self.dt_s
            if not ramp and err <= p.capture_m and all(abs(w) <= limit for w in self._w.tolist()):
                self.mode = StreamMode.TRACK
        elif err > p.release_m:
            self.mode = StreamMode.RAMP
        return StreamSample(self.lengths, self.speeds, clamped, err)

    def stop(self) -> StreamSample:
        """One sample of a stop at the acceleration limit; REST once every leg is still."""
        g = self.params.geometry
        dt = self.dt_s
        if self.compiled:
            lower, upper, speed, accel = self._limits
            clamped = fastlimits.stream_stop(
                self._l, self._v, self._w, dt, lower, upper, speed, accel, 1e-9
            )
            self.mode = StreamMode.REST if self.at_rest else StreamMode.STOP
            return StreamSample(self.lengths, self.speeds, clamped, 0.0)
        dv = np.minimum(np.abs(self._v), g.leg_accel_max_mps2 * dt)
        v = self._v - np.sign(self._v) * dv
        out = limit_leg_step(g, self._l + v * dt, self._l, self._v, dt)
        self._l, self._v = out.lengths_m, out.speeds_mps
        self._w = self._v.copy()
        self.mode = StreamMode.REST if self.at_rest else StreamMode.STOP
        return StreamSample(self.lengths, self.speeds, bool(out.reasons), 0.0)


# --------------------------------------------------------------------------- 3. the audit


@dataclass(frozen=True)
class StreamLimits:
    """What an audited stream must respect (SI): stroke, speed and acceleration per period."""

    lower_m: float
    upper_m: float
    speed_max_mps: float
    accel_max_mps2: float
    period_s: float
    tol_m: float = 1e-9  # floating-point slack on lengths (a few ulps of 1 m is 1e-15)

    @classmethod
    def of(cls, geom: StewartGeometry, period_s: float, tol_m: float = 1e-9) -> StreamLimits:
        return cls(
            geom.stroke_lower_m,
            geom.stroke_upper_m,
            geom.leg_speed_max_mps,
            geom.leg_accel_max_mps2,
            period_s,
            tol_m,
        )


_AuditState = tuple[int, bool, tuple[float, ...], "tuple[float, ...] | None"]
_ZERO = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class StreamAudit:
    """Counts samples of a command stream beyond a limit, as a sequence (with seq gaps).

    Rules: every ENGAGE sample within the stroke; between consecutive ENGAGE
    samples ``g`` sequence steps apart, ``|Δl| ≤ g·v_max·dt``; for three in a
    row (``g = 1``), ``|Δ²l| ≤ a_max·dt²``. A HOLD or PARK sample means *at
    rest at its lengths*: the next ENGAGE sample may move at most ``a_max·dt²``
    from it. Stale or duplicate sequence numbers are ignored (the controller
    discards them too). Plain Python on six floats: a few µs per sample.
    """

    def __init__(self, limits: StreamLimits) -> None:
        self.limits = limits
        self.samples = 0
        self.violations = 0
        self.last_violation = ""
        # seq, engage, lengths, Δ per period (None: unknown after a gap)
        self._prev: _AuditState | None = None
        self._pending: tuple[int, list[str], _AuditState | None] | None = None

    def reset(self) -> None:
        """Forget the stream (a new session: the sender restarted its sequence)."""
        self._prev = None

    def check(self, seq: int, command: StewartCommand, lengths_m: Joints6) -> list[str]:
        """Reasons this sample breaks a limit (empty when it does not); changes nothing
        until :meth:`commit` (which records the sample just checked)."""
        reasons, state = self._evaluate(seq, command, lengths_m)
        self._pending = (seq, reasons, state)
        return reasons

    def commit(self) -> None:
        """Record the sample of the last :meth:`check` as part of the stream."""
        if self._pending is not None:
            seq, reasons, state = self._pending
            self._pending = None
            self._record(seq, reasons, state)

    def add(self, seq: int, command: StewartCommand, lengths_m: Joints6) -> list[str]:
        """Check and record one sample; returns the reasons it breaks a limit."""
        reasons, state = self._evaluate(seq, command, lengths_m)
        self._record(seq, reasons, state)
        return reasons

    def _record(self, seq: int, reasons: list[str], state: _AuditState | None) -> None:
        if state is None:
            return
        self.samples += 1
        self._prev = state
        if reasons:
            self.violations += 1
            self.last_violation = f"seq {seq}: " + "; ".join(reasons)

    def _evaluate(
        self, seq: int, command: StewartCommand, lengths_m: Joints6
    ) -> tuple[list[str], _AuditState | None]:
        lim = self.limits
        lv = tuple(float(x) for x in lengths_m)
        engage = command == StewartCommand.ENGAGE
        prev = self._prev
        gap = 1
        if prev is not None:
            gap = (seq - prev[0]) % SEQ_MODULUS
            if gap == 0 or gap >= SEQ_MODULUS // 2:
                return [], None  # stale or duplicate: not part of the stream
        if not engage:
            return [], (seq, False, lv, _ZERO)
        if len(lv) != 6 or not all(math.isfinite(x) for x in lv):
            return ["non-finite length"], (seq, True, lv, _ZERO)
        reasons: list[str] = []
        tol = lim.tol_m
        for i, x in enumerate(lv):
            if x < lim.lower_m - tol:
                reasons.append(f"leg {i + 1} length {x:.6f} m < {lim.lower_m:.6f} m")
            elif x > lim.upper_m + tol:
                reasons.append(f"leg {i + 1} length {x:.6f} m > {lim.upper_m:.6f} m")
        delta: tuple[float, ...] | None = None
        if prev is not None:
            _pseq, p_engage, p_l, p_delta = prev
            delta = tuple(a - b for a, b in zip(lv, p_l, strict=True))
            step_max = gap * lim.speed_max_mps * lim.period_s + tol
            for i, d in enumerate(delta):
                if abs(d) > step_max:
                    reasons.append(
                        f"leg {i + 1} moved {d * 1e3:.4f} mm in {gap} period(s) "
                        f"(speed limit allows {step_max * 1e3:.4f} mm)"
                    )
            before = p_delta if p_engage else _ZERO
            if gap == 1 and before is not None:
                d2_max = lim.accel_max_mps2 * lim.period_s**2 + 2.0 * tol
                for i, (d, b) in enumerate(zip(delta, before, strict=True)):
                    if abs(d - b) > d2_max:
                        reasons.append(
                            f"leg {i + 1} acceleration {(d - b) / lim.period_s**2:.4g} m/s² "
                            f"beyond ±{lim.accel_max_mps2:.4g} m/s²"
                        )
            if gap != 1:
                delta = None  # the speed over the gap says nothing about the last period
        return reasons, (seq, True, lv, delta)
