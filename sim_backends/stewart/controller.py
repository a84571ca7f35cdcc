"""The emulated Stewart platform controller: state machine, watchdog, actuators, audit.

Pure logic on an injected clock (every method takes ``now_ns``); no sockets.
:class:`sim_backends.stewart.emulator.StewartEmulator` puts it behind a real
UDP socket. Bytes are turned into frames by a :class:`ControllerCodec`
(HSP v1 by default), so the state machine is the same whatever the wire.

States (``StewartState``) and what each command word does (``docs/stewart-protocol.md``)::

    PARKED   --ENGAGE (edge, within engage window)--> ENGAGING --tracking--> ENGAGED
    ENGAGING/ENGAGED --HOLD--> HOLDING     --PARK--> PARKING --at park--> PARKED
    HOLDING  --ENGAGE (edge)--> ENGAGING    --PARK--> PARKING
    PARKING  --HOLD--> HOLDING              (ENGAGE ignored until PARKED)
    any      --actuator fault--> FAULT --HOLD/PARK once the cause is gone--> HOLDING/PARKING

* An *edge* is an ENGAGE whose previous accepted command word was HOLD or PARK:
  a stream that resumes after the watchdog tripped is not followed until the
  driver says HOLD again.
* The first ENGAGE of an engagement must lie within ``engage_window_m`` of the
  measured lengths (LIMIT otherwise, and the command is ignored).
* Watchdog: in ENGAGING/ENGAGED, no valid command for ``watchdog_s`` stops the
  legs (HOLDING) and latches WATCHDOG until a HOLD or PARK is accepted.
  PARKING carries on without a stream (it needs none).
* Before the first command the controller is PARKED at its park lengths and
  sends no feedback (it does not know where to).
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controller.stewart_kinematics import StewartGeometry, leg_lengths, rotation_from_rpy
from drivers.stewart.hsp import HspCodec
from drivers.stewart.protocol import (
    CommandFrame,
    ControllerCodec,
    FeedbackFrame,
    WireMode,
)
from drivers.stewart.safety import (
    StreamAudit,
    StreamLimits,
    as_joints6,
    default_park_lengths,
)
from hilmsg.errors import ConfigError, DecodeError
from hilmsg.frames import Joints6
from hilmsg.stats import PeriodStats, SequenceTracker
from hilmsg.stewart import StewartCommand, StewartFault, StewartState
from sim_backends.stewart.actuator import (
    BUF_END,
    BUF_LENGTHS,
    BUF_SETPOINTS,
    BUF_SPEEDS,
    ActuatorParams,
    LegState,
    advance_legs,
    step_legs,
)

_FOLLOWING = (StewartState.ENGAGING, StewartState.ENGAGED)


@dataclass(frozen=True)
class ControllerParams:
    """Configuration of the emulated controller (SI)."""

    geometry: StewartGeometry = field(default_factory=StewartGeometry.example_lab)
    actuator: ActuatorParams | None = None  # default: 1.2 × the geometry's limits, its end stops
    park_lengths_m: Joints6 | None = None  # default: drivers.stewart.safety.default_park_lengths
    park_speed_mps: float = 0.05
    park_accel_mps2: float = 0.5
    watchdog_s: float = 0.1
    engage_window_m: float = 0.01
    tracking_tol_m: float = 0.002  # ENGAGING → ENGAGED when every leg is this close
    rest_speed_mps: float = 1e-4
    physics_dt_s: float = 0.001
    noise_m: float = 0.0  # standard deviation of the length measurement noise
    # Audit the received stream against the geometry's limits at this period (None: stroke only).
    audit_period_s: float | None = None
    latency_window: int = 100_000  # accepted commands logged (seq, stamp, receipt)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("park_speed_mps", "park_accel_mps2", "watchdog_s", "physics_dt_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"ControllerParams.{name} must be finite and > 0, got {v!r}")
        if self.physics_dt_s > 0.01:
            raise ConfigError("ControllerParams.physics_dt_s must be ≤ 10 ms")
        if self.noise_m < 0.0:
            raise ConfigError("ControllerParams.noise_m must be ≥ 0")

    @property
    def act(self) -> ActuatorParams:
        if self.actuator is not None:
            return self.actuator
        g = self.geometry
        return ActuatorParams(
            speed_max_mps=1.2 * g.leg_speed_max_mps,
            accel_max_mps2=1.2 * g.leg_accel_max_mps2,
            end_min_m=g.leg_min_m,
            end_max_m=g.leg_max_m,
        )

    @property
    def park(self) -> Joints6:
        if self.park_lengths_m is None:
            return default_park_lengths(self.geometry)
        return self.park_lengths_m


@dataclass
class ControllerCounters:
    rx_datagrams: int = 0
    rx_errors: int = 0  # undecodable
    rx_stale: int = 0  # duplicate or late sequence numbers
    accepted: int = 0
    engages: int = 0
    watchdog_trips: int = 0
    limit_clamps: int = 0
    tx_feedback: int = 0


class StewartControllerCore:
    """One emulated controller. Not thread-safe: the owner serialises calls."""

    def __init__(
        self, params: ControllerParams | None = None, codec: ControllerCodec | None = None
    ) -> None:
        _warm_up()
        self.p = params or ControllerParams()
        self.codec: ControllerCodec = codec or HspCodec()
        self.act = self.p.act
        park = list(self.p.park)
        self.legs = LegState(list(park), [0.0] * 6, [False] * 6)
        self.setpoints = list(park)
        self.state = StewartState.PARKED
        self.mode = WireMode.NONE
        self.braking = False
        self.stuck_leg: int | None = None
        self._latched = 0  # WATCHDOG, ACTUATOR, LEG_i
        self._transient = 0  # BAD_PACKET, SEQUENCE, LIMIT since the previous feedback
        self._last_word: StewartCommand | None = None
        self._last_cmd: CommandFrame | None = None
        self._last_valid_ns: int | None = None
        self._t_ns: int | None = None
        self._fb_seq = 0
        self._rng = random.Random(self.p.seed)
        self.counters = ControllerCounters()
        self.seq = SequenceTracker()
        self.arrivals = PeriodStats()
        # (sequence, sender's timestamp, receipt) of each accepted command, for the benchmark.
        self.rx_log: deque[tuple[int, int, int]] = deque(maxlen=self.p.latency_window)
        limits = StreamLimits.of(self.p.geometry, self.p.audit_period_s or 1.0, tol_m=1e-8)
        self.audit = StreamAudit(limits)
        self._audit_motion = self.p.audit_period_s is not None
        self._settled: tuple[ControllerParams, ActuatorParams, tuple[object, ...]] | None = None
        self._kernel_params: tuple[ControllerParams, ActuatorParams, Any, Any] | None = None

    # ------------------------------------------------------------------ inputs
    def on_datagram(self, data: bytes, rx_ns: int) -> CommandFrame | None:
        """Handle one datagram; returns the command if it was accepted."""
        self.advance(rx_ns)
        self.counters.rx_datagrams += 1
        try:
            cmd = self.codec.decode_command(data)
        except DecodeError:
            self.counters.rx_errors += 1
            self._transient |= StewartFault.BAD_PACKET
            return None
        verdict = self.seq.add(cmd.seq)
        if verdict in ("dup", "late"):
            self.counters.rx_stale += 1
            self._transient |= StewartFault.SEQUENCE
            return None
        if verdict == "reset":
            self.audit.reset()
        lengths = self._lengths_of(cmd)
        if lengths is None:
            self._transient |= StewartFault.LIMIT
            self.counters.limit_clamps += 1
            return None
        self.counters.accepted += 1
        self.arrivals.add(rx_ns)
        self.rx_log.append((cmd.seq, cmd.stamp_ns, rx_ns))
        self._last_valid_ns = rx_ns
        self._last_cmd = cmd
        self.mode = cmd.mode
        self._audit(cmd, lengths)
        self._apply(cmd.command, lengths)
        self._last_word = cmd.command
        return cmd

    def _lengths_of(self, cmd: CommandFrame) -> list[float] | None:
        """Lengths the command asks for; None for a DOF pose beyond the stroke."""
        if cmd.lengths_m is not None:
            return list(cmd.lengths_m)
        assert cmd.pose is not None
        g = self.p.geometry
        R = rotation_from_rpy(*cmd.pose.rpy_PD_rad)
        lengths = leg_lengths(g, np.array(cmd.pose.p_PD_m), R)
        if cmd.command == StewartCommand.ENGAGE and not (
            np.all(lengths >= g.leg_min_m) and np.all(lengths <= g.leg_max_m)
        ):
            return None
        return [float(x) for x in lengths]

    def _audit(self, cmd: CommandFrame, lengths: list[float]) -> None:
        if self._audit_motion:
            self.audit.add(cmd.seq, cmd.command, as_joints6(lengths))
        elif cmd.command == StewartCommand.ENGAGE:  # stroke only: one sample at a time
            self.audit.reset()
            self.audit.add(cmd.seq, cmd.command, as_joints6(lengths))

    def _apply(self, word: StewartCommand, lengths: list[float]) -> None:
        st = self.state
        edge = self._last_word in (StewartCommand.HOLD, StewartCommand.PARK)
        if st == StewartState.FAULT:
            if word != StewartCommand.ENGAGE and self.stuck_leg is None:
                self._latched &= ~(StewartFault.ACTUATOR | _LEG_BITS)
                self._enter(StewartState.HOLDING if word == StewartCommand.HOLD else _PARKING)
            return
        if word == StewartCommand.HOLD:
            self._latched &= ~StewartFault.WATCHDOG
            if st in (*_FOLLOWING, StewartState.PARKING):
                self._enter(StewartState.HOLDING)
            return
        if word == StewartCommand.PARK:
            self._latched &= ~StewartFault.WATCHDOG
            if st != StewartState.PARKED:
                self._enter(_PARKING)
            return
        # ENGAGE
        if st in _FOLLOWING:
            self._follow(lengths)
        elif st in (StewartState.PARKED, StewartState.HOLDING) and edge:
            far = max(abs(a - b) for a, b in zip(lengths, self.legs.lengths_m, strict=True))
            if far > self.p.engage_window_m or not self._at_rest():
                self._transient |= StewartFault.LIMIT
                return
            self.counters.engages += 1
            self._enter(StewartState.ENGAGING)
            self._follow(lengths)

    def _follow(self, lengths: list[float]) -> None:
        lo, hi = self.p.geometry.stroke_lower_m, self.p.geometry.stroke_upper_m
        clamped = [min(hi, max(lo, x)) for x in lengths]
        if clamped != lengths:
            self._transient |= StewartFault.LIMIT
            self.counters.limit_clamps += 1
        self.setpoints = clamped

    def _enter(self, state: StewartState) -> None:
        self.state = state
        self.braking = state in (StewartState.HOLDING, StewartState.FAULT)

    def _at_rest(self) -> bool:
        return all(abs(v) <= self.p.rest_speed_mps for v in self.legs.speeds_mps)

    # ------------------------------------------------------------------ faults
    def set_actuator_fault(self, leg: int | None) -> None:
        """Leg ``leg`` (0..5) fails now (it stops dead; FAULT); ``None`` removes the cause."""
        if leg is not None and not 0 <= leg < 6:
            raise ConfigError(f"actuator fault leg {leg} is not in 0..5")
        self.stuck_leg = leg
        if leg is not None:
            self._latched |= StewartFault.ACTUATOR | StewartFault.leg(leg)
            self._enter(StewartState.FAULT)

    # ------------------------------------------------------------------ time
    def advance(self, now_ns: int) -> None:
        """Integrate the actuators up to ``now_ns`` and run the watchdog."""
        if self._t_ns is None:
            self._t_ns = now_ns
            return
        dt = self.p.physics_dt_s
        step_ns = round(dt * 1e9)
        n = (now_ns - self._t_ns) // step_ns
        if n <= 0:
            return
        cap = round(10.0 / dt)  # a stalled host: integrate at most 10 s, drop the rest
        self._physics(min(n, cap))
        self._t_ns = now_ns if n > cap else self._t_ns + n * step_ns
        self._watchdog(now_ns)

    def _physics(self, steps: int) -> None:
        """``steps`` × :meth:`_physics_step`, compiled (:func:`advance_legs`, the same
        arithmetic). A platform that has settled (a step changed nothing: at rest on its
        setpoints, parked, held) is not integrated again until something it depends on
        changes: a command, a state, a fault, the parameters or the legs themselves."""
        legs = self.legs
        settled = self._settled
        if (
            settled is not None
            and settled[0] is self.p
            and settled[1] is self.act
            and settled[2] == self._physics_key()
        ):
            return
        params = self._kernel_params
        if params is None or params[0] is not self.p or params[1] is not self.act:
            a, p = self.act, self.p
            fp = np.array(
                [
                    p.physics_dt_s,
                    a.speed_max_mps,
                    a.accel_max_mps2,
                    a.lag_s,
                    a.end_min_m,
                    a.end_max_m,
                    p.park_speed_mps,
                    p.park_accel_mps2,
                    p.rest_speed_mps,
                    p.tracking_tol_m,
                ]
            )
            params = self._kernel_params = (p, a, fp, np.array(p.park, dtype=np.float64))
        buf = np.array(
            [*legs.lengths_m, *legs.speeds_mps, *legs.at_end_stop, *self.setpoints],
            dtype=np.float64,
        )
        ip = np.array(
            [
                int(self.state),
                int(self.braking),
                -1 if self.stuck_leg is None else self.stuck_leg,
                *_STATE_CODES,
            ],
            dtype=np.int64,
        )
        done = advance_legs(steps, buf, params[3], params[2], ip)
        v = buf.tolist()
        legs.lengths_m[:] = v[BUF_LENGTHS : BUF_LENGTHS + 6]
        legs.speeds_mps[:] = v[BUF_SPEEDS : BUF_SPEEDS + 6]
        legs.at_end_stop[:] = [x != 0.0 for x in v[BUF_END : BUF_END + 6]]
        self.setpoints = v[BUF_SETPOINTS : BUF_SETPOINTS + 6]
        self.state = StewartState(int(ip[0]))
        self.braking = bool(ip[1])
        # A fixed point: remember where, so that the next call is free.
        self._settled = (self.p, self.act, self._physics_key()) if done < 0 else None

    def _physics_key(self) -> tuple[object, ...]:
        legs = self.legs
        return (
            self.state,
            self.braking,
            self.stuck_leg,
            tuple(self.setpoints),
            tuple(legs.lengths_m),
            tuple(legs.speeds_mps),
            tuple(legs.at_end_stop),
        )

    def _physics_step(self, dt: float) -> None:
        """One physics step in Python: the reference :func:`advance_legs` is tested against."""
        parking = self.state == StewartState.PARKING
        if parking:
            self.setpoints = list(self.p.park)
        if self.braking and self._at_rest():
            self.setpoints = list(self.legs.lengths_m)  # at rest: hold the position
        step_legs(
            self.act,
            self.legs,
            self.setpoints,
            dt,
            braking=self.braking,
            stuck=self.stuck_leg,
            speed_max_mps=self.p.park_speed_mps if parking else None,
            accel_max_mps2=self.p.park_accel_mps2 if parking else None,
        )
        if self.braking and self._at_rest():
            self.braking = False  # the servo now holds the setpoint (= here)
            self.setpoints = list(self.legs.lengths_m)
        if parking:
            err = max(abs(a - b) for a, b in zip(self.legs.lengths_m, self.p.park, strict=True))
            if err < 1e-5 and self._at_rest():
                self.state = StewartState.PARKED
        elif self.state == StewartState.ENGAGING:
            err = max(abs(a - b) for a, b in zip(self.legs.lengths_m, self.setpoints, strict=True))
            if err <= self.p.tracking_tol_m:
                self.state = StewartState.ENGAGED

    def _watchdog(self, now_ns: int) -> None:
        if self.state not in _FOLLOWING or self._last_valid_ns is None:
            return
        if (now_ns - self._last_valid_ns) * 1e-9 > self.p.watchdog_s:
            self._latched |= StewartFault.WATCHDOG
            self.counters.watchdog_trips += 1
            self._enter(StewartState.HOLDING)

    # ------------------------------------------------------------------ outputs
    @property
    def faults(self) -> int:
        end = _END_STOP if any(self.legs.at_end_stop) else 0
        return int(self._latched) | int(self._transient) | end  # ints: IntFlag's | is slow

    def measured_lengths(self) -> Joints6:
        if self.p.noise_m > 0.0:
            n = self.p.noise_m
            return as_joints6([x + self._rng.gauss(0.0, n) for x in self.legs.lengths_m])
        return _joints6(self.legs.lengths_m)

    @property
    def has_peer(self) -> bool:
        return self._last_cmd is not None

    def feedback(self, now_ns: int) -> bytes:
        """The next feedback datagram (clears the since-last-feedback bits)."""
        self.advance(now_ns)
        last = self._last_cmd
        fb = FeedbackFrame(
            seq=self._fb_seq,
            stamp_ns=now_ns,
            state=self.state,
            mode=self.mode,
            faults=self.faults,
            echo_seq=None if last is None else last.seq,
            echo_stamp_ns=None if last is None else last.stamp_ns,
            rx_errors=self.counters.rx_errors,
            lengths_m=self.measured_lengths(),
            speeds_mps=_joints6(self.legs.speeds_mps),
        )
        self._fb_seq = (self._fb_seq + 1) % 2**32
        self._transient = 0
        self.counters.tx_feedback += 1
        return self.codec.encode_feedback(fb)


_PARKING = StewartState.PARKING
_END_STOP = int(StewartFault.END_STOP)


def _joints6(values: list[float]) -> Joints6:
    """``as_joints6`` of the legs' own six floats, without the trip through numpy."""
    a, b, c, d, e, f = values
    return (float(a), float(b), float(c), float(d), float(e), float(f))


_warm = False


def _warm_up() -> None:
    """Load (or compile) the physics kernel once per process, before a thread needs it."""
    global _warm
    if not _warm:
        buf = np.array([1.5] * 12 + [0.0] * 6 + [1.5] * 6)
        advance_legs(1, buf, buf[:6].copy(), np.full(10, 1.0), np.zeros(7, dtype=np.int64))
        _warm = True


_STATE_CODES = (
    int(StewartState.PARKING),
    int(StewartState.PARKED),
    int(StewartState.ENGAGING),
    int(StewartState.ENGAGED),
)
_LEG_BITS = sum(StewartFault.leg(i) for i in range(6))
