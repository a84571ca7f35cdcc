"""What the driver sends each cycle: safe commands from the loop's targets. Pure: no clock, no I/O.

One :meth:`step` per robot datagram, with the arrival time, the measured
position and the newest target handed in. Phases::

    HOLD ──fresh valid target, enabled──► RAMP_IN ──ramp done──► STREAM
      ▲  ▲                                 ▲ │                       │
      │  │                    fresh target │ │ stale / refused / hold / disabled
      │  └──at rest──── RAMP_OUT ──────────┘ ◄───────────────────────┘
      └──guard trip, new session, motion start (from any phase)

* **HOLD**: zero speed at a fixed position: the measured one (latched on entry)
  before the first valid target, after a new session or motion start, and when
  the guard refuses a command; the rest position of a stop otherwise (the last
  command when nothing was moving). A moving reference is never replayed.
* **RAMP_OUT** (a stop): when targets go stale (none fresh for
  ``stale_after_s``), the loop asks for ``hold``, a target is refused, or the
  driver is deactivated while moving. From the last command, at the instant it
  was sent, each component moves on at the rate of the last two commands
  (clamped to the speed limits) decelerating linearly at its own acceleration
  limit (joint mode: each axis, the track included; pose mode: the tool's
  linear speed, its rotation in the same time, the track): it rests ``v/a``
  later, ``v²/2a`` beyond the last command (no farther; within the position
  range less its margin). The speed reference decays the same way from the
  last one sent. Then HOLD at the rest position. A fresh target during a stop
  starts RAMP_IN from the stopping motion (joint mode; pose mode stops first).
* **RAMP_IN**: joint mode: a pursuit of the (moving) target from the held
  position, per axis, at most the speed and acceleration a streamed target may
  have (the stream checks' limits and tolerances), braking so as to arrive at
  the target's own speed; it joins the stream when within one cycle of it, after
  at least ``ramp_s``. Pose mode: a smoothstep blend of at least ``ramp_s``,
  long enough that it uses at most half of each axis's speed limit.
* **STREAM**: the newest target, advanced along its speed feed-forward by its
  age (at most ``extrapolate_s``), with the feed-forward if enabled. So from
  the last target to rest a stale stream travels at most
  ``v·extrapolate_s + v²/2a`` per axis.
* Every speed reference streamed or ramped in is within the speed limits and
  changed from the last one by at most the acceleration limits over the time
  since it, counting no more than the robot's cycles between the two datagrams
  (two loop targets in one robot cycle would otherwise change it by two
  targets' worth). A stop's reference decays at the limits by construction.

Checks, each refusing the target (nothing of it is sent; a stop instead):
finite values, the loop's ``UNREACHABLE`` verdict, position limits with
margin, feed-forward speed, and speed and acceleration of the target stream
against the previous accepted targets (by their stamps). A refusal clears that
history: if the stream stays where it jumped to, the next targets pass and
are reached by a ramp from the held position. Every non-HOLD command (and
the end of a stop) is then guarded once more before it leaves: position
limits and the step from the previous command against speed × elapsed time × ``guard_slack``
(the slack absorbs a loop at the robot's rate being sampled with jitter: up to
two target steps can fall into one robot cycle).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from enum import IntEnum
from itertools import repeat
from operator import add, le, mul, sub
from threading import Lock
from typing import NamedTuple

from drivers.abb_egm.limits import (
    AXES,
    JointLimits,
    PoseLimits,
    check_finite,
    check_joint_position,
    check_joint_rate,
)
from drivers.abb_egm.quat import quat_angle, quat_conj, quat_exp, quat_log, quat_mul
from hilmsg.errors import ConfigError, LimitViolation, SafetyError
from hilmsg.loop import HOLD_TIMEOUT_S

Vector = tuple[float, ...]


class Phase(IntEnum):
    HOLD = 0
    RAMP_IN = 1
    STREAM = 2
    RAMP_OUT = 3


class Setpoint(NamedTuple):
    """A target in the streamer's space, SI.

    Joint mode: ``x`` = (A1..A6 rad, track m), ``xd`` = their speeds.
    Pose mode: ``x`` = (x, y, z m, qw, qx, qy, qz, track m), ``xd`` = (v m/s, ω rad/s, track m/s).
    :meth:`_Streamer.check` returns it with ``checked`` set and, if refused, the reason.
    """

    x: Vector
    xd: Vector | None
    stamp_ns: int  # the time the target is meant for, loop clock
    rx_ns: int  # arrival at the driver, driver clock
    seq: int
    hold: bool = False
    reachable: bool = True
    refusal: str = ""  # why check() refused it ("" when accepted)
    checked: bool = False
    wire: bytes | None = None  # the caller's encoding of streaming it as is (opaque here)


class Command(NamedTuple):
    x: Vector
    xd: Vector | None  # speed reference to send (None: no feed-forward)
    phase: Phase
    reason: str  # why the driver holds or ramps out ("" while streaming)


class QuickPlan(NamedTuple):
    """A steady cycle's command decided ahead (:meth:`_Streamer.plan_quick`), and the state
    :meth:`_Streamer.apply` gives the streamer when it is sent."""

    cmd: Command
    now_ns: int  # the instant it is for
    cycles: int | None
    taken: tuple[int, int] | None
    current: Setpoint | None
    generation: int
    refusal: str
    delay_ns: int | None


@dataclass(frozen=True)
class StreamerConfig:
    cycle_s: float = 0.004  # the robot's nominal cycle (k × 4 ms)
    stale_after_s: float = 0.02  # no fresh target for this long → HOLD (5 cycles)
    # A hold request stays the reason for holding this long (the disarmed loop sends one
    # every HOLD_PERIOD_S); after it the driver holds on its own, as for a stale target.
    hold_stale_after_s: float = HOLD_TIMEOUT_S
    ramp_s: float = 0.5
    speed_feedforward: bool = True
    guard_slack: float = 2.0
    # While fresh, a streamed target is advanced along its own speed feed-forward by its
    # age (at most this long): a loop cycle that comes late then does not freeze the
    # command and make it jump on the next one. 0 turns it off.
    extrapolate_s: float = 0.02

    def __post_init__(self) -> None:
        if not 0.001 <= self.cycle_s <= 0.5:
            raise ConfigError(f"cycle_s = {self.cycle_s}: not an EGM cycle (4 ms × k)")
        if self.stale_after_s < self.cycle_s:
            raise ConfigError("stale_after_s must be at least one robot cycle")
        if self.ramp_s < 0 or self.guard_slack < 1:
            raise ConfigError("ramp_s >= 0 and guard_slack >= 1 required")
        if self.hold_stale_after_s < self.stale_after_s:
            raise ConfigError("hold_stale_after_s must be at least stale_after_s")
        if not 0.0 <= self.extrapolate_s <= self.stale_after_s:
            raise ConfigError("extrapolate_s must be within [0, stale_after_s]")


_DELAY_DRIFT_NS = 2_000  # per target: the minimum-delay tracker rises 0.5 ms/s at 250 Hz


def smoothstep(tau: float) -> float:
    if tau <= 0.0:
        return 0.0
    if tau >= 1.0:
        return 1.0
    return tau * tau * (3.0 - 2.0 * tau)


class _Streamer(ABC):
    """The phase machine, shared by joint and pose mode; the space supplies the geometry."""

    def __init__(self, config: StreamerConfig) -> None:
        self.config = config
        self._stale_ns = int(config.stale_after_s * 1e9)
        self._hold_stale_ns = int(config.hold_stale_after_s * 1e9)
        self.phase = Phase.HOLD
        self._hold: Vector | None = None
        self._epoch_ns = -(2**62)
        self._taken: tuple[int, int] | None = None
        self._current: Setpoint | None = None
        self._refusal = ""
        self._check_lock = Lock()
        self._history: list[Setpoint] = []  # last accepted targets (stream checks)
        self._last: tuple[Vector, int] | None = None  # last command sent and its time
        self._prev: tuple[Vector, int] | None = None
        self._ramp_from: Vector = ()
        self._ramp_t0 = 0
        self._ramp_T = 0.0
        self._last_xd: Vector | None = None  # the speed reference of the last command
        self._out_rate: Vector = ()  # a stop: the commanded motion's rate when it started
        self._out_T: Vector = ()  # per component: its time to stop at its acceleration limit
        self._out_ref: Vector = ()  # the speed reference when the stop started
        self._out_ref_T: Vector = ()
        self._out_v: Vector = ()  # the stop's rate now (a ramp in continues from it)
        self._pursuit_v: Vector = ()
        self._pursuit_t0 = -1
        self._delay_ns: int | None = None
        self._robot_cycles: int | None = None  # of the step under way, if known
        # +1 at every change of the state a command is decided from (a plan is made at one).
        self.generation = 0
        # Counters for health and tests.
        self.refused = 0
        self.guard_trips = 0
        self.stale_holds = 0
        self.last_refusal = ""

    # --- public ------------------------------------------------------------------------------
    def check(self, sp: Setpoint) -> Setpoint:
        """Check one target against the limits and the targets before it; thread-safe.

        Called on the producer's thread for every target as it arrives (so the
        stream checks see the whole stream, and the reply path only picks the
        result up). Returns ``sp`` marked checked, with the refusal reason if any.
        """
        with self._check_lock:
            try:
                if not sp.hold:
                    if not sp.reachable:
                        raise SafetyError("the loop marked the target unreachable")
                    self._validate(sp, self._history)
            except SafetyError as exc:
                self.refused += 1
                self.last_refusal = str(exc)
                self._history.clear()
                return sp._replace(refusal=str(exc), checked=True)
            if sp.hold:
                self._history.clear()
            else:
                self._history = [*self._history[-1:], sp]
            return sp._replace(checked=True)

    def reset(self, measured: Vector, now_ns: int) -> None:
        """New session or motion start: HOLD at ``measured``; older targets are ignored."""
        self.generation += 1
        self._enter_hold(measured)
        self._epoch_ns = now_ns
        self._current = None
        self._taken = None
        self._refusal = ""
        self._last = None
        self._last_xd = None
        self._prev = None

    def step(
        self,
        now_ns: int,
        measured: Vector,
        target: Setpoint | None,
        enabled: bool,
        cycles: int | None = None,
    ) -> Command:
        """One robot cycle: the command to send. ``target`` is the newest (checked or not);
        ``cycles``: the robot's cycles since the datagram answered last (its seqno advance),
        if known."""
        self._robot_cycles = cycles
        self.generation += 1
        if self._hold is None:
            self.reset(measured, now_ns)
        self._take(target)
        cur = self._current
        why = self._why(now_ns)

        if not enabled or why:
            # Deactivated, or the targets cannot be streamed (stale, hold requested,
            # refused): the commanded motion comes to rest within the limits. A stop
            # under way goes on (whatever the reason, until a fresh target).
            if self.phase in (Phase.RAMP_IN, Phase.STREAM):
                if enabled and why == "stale target":
                    self.stale_holds += 1
                self._start_ramp_out(measured)
        elif self.phase is Phase.HOLD or (
            self.phase is Phase.RAMP_OUT and self._ramp_in_while_stopping
        ):
            assert cur is not None
            stopping = self.phase is Phase.RAMP_OUT
            start = self._last_x(measured) if stopping else self._hold
            assert start is not None
            self._ramp_from = start
            self._ramp_t0 = now_ns
            self._ramp_T = max(self.config.ramp_s, self._ramp_in_time(start, cur.x))
            if stopping and len(self._out_v) == len(self._zero_rate()):
                # The pursuit starts from the stopping motion, not from rest: no speed step.
                self._pursuit_t0 = now_ns
                self._pursuit_v = self._out_v
            self.phase = Phase.RAMP_IN

        stopping = self.phase is Phase.RAMP_OUT
        cmd = self._command(now_ns, cur, "inactive" if not enabled else why)
        # (A stop's reference already decays at the limits, by the time elapsed.)
        if cmd.xd is not None and cmd.phase in (Phase.STREAM, Phase.RAMP_IN):
            cmd = cmd._replace(xd=self._limit_speed_ref(cmd.xd, now_ns))
        # The end of a stop is guarded too: it may not jump (after the robot's own datagrams
        # were missing, the stop's course may be far from the last command: hold instead).
        if cmd.phase is not Phase.HOLD or stopping:
            try:
                self._guard(cmd, now_ns)
            except SafetyError as exc:
                self.guard_trips += 1
                self.last_refusal = f"guard: {exc}"
                self._enter_hold(measured)
                cmd = self._hold_command(f"guard: {exc}")
        self._prev, self._last = self._last, (cmd.x, now_ns)
        self._last_xd = cmd.xd
        return cmd

    def quick(
        self, now_ns: int, target: Setpoint | None, enabled: bool, cycles: int | None = None
    ) -> Command | None:
        """The command of a steady cycle, decided without the measured position.

        Steady: STREAM with the newest target fresh and accepted, or HOLD with
        nothing that would start a ramp. Returns what :meth:`step` would (its
        state updated the same way), or None for every other case: then call
        :meth:`step` with the measured position. This lets the endpoint answer
        before it has decoded the robot's feedback.
        """
        plan = self.plan_quick(now_ns, target, enabled, cycles)
        if plan is None:
            return None
        self.apply(plan)
        return plan.cmd

    def plan_quick(
        self, now_ns: int, target: Setpoint | None, enabled: bool, cycles: int | None = None
    ) -> QuickPlan | None:
        """What :meth:`quick` would send at ``now_ns``, without changing any state.

        :meth:`apply` then makes it so (as :meth:`quick` itself does), provided
        nothing changed the streamer in between (:attr:`generation` is the same).
        The driver plans the next datagram's reply ahead of it, for the instant
        it is expected, and sends it as soon as it arrives.
        """
        if self._hold is None:
            return None
        saved = self._robot_cycles
        self._robot_cycles = cycles  # read by the speed reference limit only
        try:
            return self._plan(now_ns, target, enabled, cycles)
        finally:
            self._robot_cycles = saved

    def _plan(
        self, now_ns: int, target: Setpoint | None, enabled: bool, cycles: int | None
    ) -> QuickPlan | None:
        if self.phase is Phase.STREAM:
            if (
                not enabled
                or target is None
                or not target.checked
                or target.refusal
                or target.hold
                or target.rx_ns < self._epoch_ns
                or now_ns - target.rx_ns > self._stale_ns
            ):
                return None
            key = (target.seq, target.rx_ns)
            taken, cur = self._taken, self._current
            if key != taken:
                taken, cur = key, self._canonical(target)
            if cur is None:
                return None
            xd = cur.xd
            if not self.config.speed_feedforward:
                xd = None
            elif xd is None:
                xd = self._zero_rate()
            else:
                xd = self._limit_speed_ref(xd, now_ns)  # the same object when within limits
            cmd = Command(self._extrapolated(cur, now_ns), xd, Phase.STREAM, "")
            try:
                self._guard(cmd, now_ns)
            except SafetyError:
                return None  # step() trips the guard and holds, with the reason
            return QuickPlan(
                cmd, now_ns, cycles, taken, cur, self.generation, self._refusal, self._delay_ns
            )
        if self.phase is Phase.HOLD:
            taken, cur = self._taken, self._current
            refusal, delay = self._refusal, self._delay_ns
            if target is not None and target.rx_ns >= self._epoch_ns:
                key = (target.seq, target.rx_ns)
                if key != taken:
                    if not (target.hold and target.checked and not target.refusal):
                        return None  # a new target to follow (or refused): step() decides
                    # A new hold request (the disarmed loop's, every cycle): step() takes
                    # it and keeps holding; so does this, without the measured position.
                    taken, cur, refusal = key, self._canonical(target), ""
                    delay = self._next_delay(target, delay)
            why = self._why_of(now_ns, cur, refusal)
            if enabled and not why:
                return None  # would ramp in
            cmd = self._hold_command(why if enabled else "inactive")
            return QuickPlan(cmd, now_ns, cycles, taken, cur, self.generation, refusal, delay)
        return None

    def apply(self, plan: QuickPlan) -> None:
        """Make a plan of :meth:`plan_quick` the command sent (its state, as :meth:`quick`)."""
        if plan.generation != self.generation:
            raise RuntimeError("EGM streamer: a plan applied after the state it was made from")
        self._robot_cycles = plan.cycles
        self._taken, self._current = plan.taken, plan.current
        self._refusal, self._delay_ns = plan.refusal, plan.delay_ns
        cmd = plan.cmd
        self._prev, self._last = self._last, (cmd.x, plan.now_ns)
        self._last_xd = cmd.xd
        self.generation += 1

    def why(self, now_ns: int, plan: QuickPlan | None = None) -> str:
        """Why the current target (or the one ``plan`` would take) cannot be streamed at
        ``now_ns`` ("" if it can)."""
        if plan is None:
            return self._why(now_ns)
        return self._why_of(now_ns, plan.current, plan.refusal)

    # --- internals ---------------------------------------------------------------------------
    def _why(self, now_ns: int) -> str:
        """Why the current target cannot be streamed ("" if it can)."""
        return self._why_of(now_ns, self._current, self._refusal)

    def _why_of(self, now_ns: int, cur: Setpoint | None, refusal: str) -> str:
        if refusal:
            return f"refused: {refusal}"
        if cur is None:
            return "no target"
        age_ns = now_ns - cur.rx_ns
        if cur.hold:
            return "hold requested" if age_ns <= self._hold_stale_ns else "stale target"
        if age_ns > self._stale_ns:
            return "stale target"
        return ""

    def _take(self, target: Setpoint | None) -> None:
        if target is None or target.rx_ns < self._epoch_ns:
            return
        key = (target.seq, target.rx_ns)
        if key == self._taken:
            return
        self._taken = key
        if not target.checked:
            target = self.check(target)
        if target.refusal:
            self._refusal = target.refusal
            self._current = None
            return
        self._refusal = ""
        self._current = self._canonical(target)
        self._delay_ns = self._next_delay(target, self._delay_ns)

    @staticmethod
    def _next_delay(target: Setpoint, delay_ns: int | None) -> int:
        """The smallest delivery delay seen (arrival − stamp, incl. any clock offset between
        the loop's host and ours), rising slowly so that it follows a drifting offset."""
        delay = target.rx_ns - target.stamp_ns
        if delay_ns is None or delay < delay_ns:
            return delay
        return delay_ns + _DELAY_DRIFT_NS

    def _canonical(self, sp: Setpoint) -> Setpoint:
        """The target as it will be sent (pose mode: the quaternion's sign)."""
        return sp

    def _enter_hold(self, measured: Vector) -> None:
        self.phase = Phase.HOLD
        self._hold = self._clamp_hold(measured)

    def _last_x(self, measured: Vector) -> Vector:
        return self._last[0] if self._last is not None else self._clamp_hold(measured)

    # Ramp in from a stop under way (a pursuit that starts at the stop's rate); False: the
    # stop ends first (pose mode's blend starts from rest).
    _ramp_in_while_stopping = True

    def _start_ramp_out(self, measured: Vector) -> None:
        """Bring the commanded motion to rest within the acceleration limits (RAMP_OUT).

        The stop continues the last command from the instant it was sent: its
        position moves on at the rate of the last two commands (clamped to the
        speed limits), each component decelerating linearly at its own
        acceleration limit, so it comes to rest ``v²/2a`` beyond the last command
        (no farther: a moving reference is never replayed). The speed reference
        decays the same way from the last one sent. With nothing moving it holds
        the last command at once.
        """
        last, prev = self._last, self._prev
        zero = self._zero_rate()
        rate = zero
        if last is not None and prev is not None:
            dt = (last[1] - prev[1]) * 1e-9
            if dt > 0:
                rate = self._clamp_rate(self._rate(prev[0], last[0], dt))
        ref = zero
        xd = self._last_xd
        if self.config.speed_feedforward and xd is not None and len(xd) == len(zero):
            ref = self._clamp_rate(xd)
        if last is None or (not any(rate) and not any(ref)):
            # Nothing moving: hold where the command is (unchanged; the measured position
            # before any command).
            self.phase = Phase.HOLD
            self._hold = last[0] if last is not None else self._clamp_hold(measured)
            return
        self._ramp_from = last[0]
        self._ramp_t0 = last[1]
        self._out_rate, self._out_T = rate, self._ramp_out_times(rate)
        self._out_ref, self._out_ref_T = ref, self._ramp_out_times(ref)
        self._out_v = rate
        self.phase = Phase.RAMP_OUT

    @staticmethod
    def _decay(rate: Vector, times: Vector, t_s: float) -> tuple[Vector, Vector, bool]:
        """Each component of ``rate`` decelerating linearly to 0 over its time, at ``t_s``.

        Returns (displacement so far, rate now, all at rest).
        """
        disp, now = [], []
        done = True
        for r, T in zip(rate, times, strict=True):
            tau = 1.0 if T <= 0.0 or t_s >= T else t_s / T
            done = done and tau >= 1.0
            disp.append(r * T * (tau - 0.5 * tau * tau))
            now.append(r * (1.0 - tau))
        return tuple(disp), tuple(now), done

    def _cycles_since_last(self, now_ns: int) -> int:
        """Whole robot cycles since the last command (1..4): lost datagrams count."""
        if self._last is None:
            return 1
        n = round((now_ns - self._last[1]) * 1e-9 / self.config.cycle_s)
        return min(max(n, 1), 4)

    def _limit_speed_ref(self, xd: Vector, now_ns: int) -> Vector:
        """The speed reference as sent: within the speed limits, and changed from the
        last one by at most the acceleration limits over the time since it.

        A streamed target's feed-forward is the newest target's: when two loop
        targets fall into one robot cycle (the loop's timing jitter) it would
        change by two targets' worth (1.5–1.8 × the limit was measured). The
        position stream is unaffected (each command is the target advanced to
        its own instant); the reference lags the target's by a cycle at most.
        Returns ``xd`` itself when it is within those limits.
        """
        return xd

    def _hold_command(self, reason: str) -> Command:
        assert self._hold is not None
        xd = self._zero_rate() if self.config.speed_feedforward else None
        return Command(self._hold, xd, Phase.HOLD, reason)

    def _command(self, now_ns: int, cur: Setpoint | None, why: str) -> Command:
        ff = self.config.speed_feedforward
        if self.phase is Phase.HOLD:
            return self._hold_command(why)
        if self.phase is Phase.RAMP_OUT:
            t_s = max(0.0, (now_ns - self._ramp_t0) * 1e-9)
            disp, self._out_v, moved = self._decay(self._out_rate, self._out_T, t_s)
            _, ref, refd = self._decay(self._out_ref, self._out_ref_T, t_s)
            x = self._stop_point(self._ramp_from, disp)
            if moved and refd:
                self.phase = Phase.HOLD
                self._hold = x
                return self._hold_command(why)
            return Command(x, ref if ff else None, Phase.RAMP_OUT, why)
        tau = (now_ns - self._ramp_t0) * 1e-9 / self._ramp_T if self._ramp_T > 0 else 1.0
        assert cur is not None
        target_xd = cur.xd if (ff and cur.xd is not None) else None
        if self.phase is Phase.RAMP_IN:
            pursued = self._pursue(now_ns, cur, target_xd)
            if pursued is not None:
                x, xd, arrived = pursued
                if arrived and (now_ns - self._ramp_t0) * 1e-9 >= self.config.ramp_s:
                    self.phase = Phase.STREAM
                    return Command(self._extrapolated(cur, now_ns), target_xd, Phase.STREAM, "")
                return Command(x, xd if ff else None, Phase.RAMP_IN, "ramp in")
            s = smoothstep(tau)
            if tau >= 1.0:
                self.phase = Phase.STREAM
            else:
                x = self._blend(self._ramp_from, cur.x, s)
                bxd = self._scale(target_xd, s) if target_xd is not None else None
                if ff and bxd is None:
                    bxd = self._zero_rate()
                return Command(x, bxd, Phase.RAMP_IN, "ramp in")
        if ff and target_xd is None:
            target_xd = self._zero_rate()
        return Command(self._extrapolated(cur, now_ns), target_xd, Phase.STREAM, "")

    def _extrapolated(self, cur: Setpoint, now_ns: int) -> Vector:
        """The target advanced along its feed-forward by its age (≤ ``extrapolate_s``)."""
        if not self.config.speed_feedforward or cur.xd is None or self.config.extrapolate_s <= 0:
            return cur.x
        # Age from the target's own stamp (the instant it is for) plus the smallest delay:
        # a target that arrived late is advanced by its true age, so a burst of late
        # targets after a delivery hiccup does not make the command jump.
        valid_ns = cur.rx_ns if self._delay_ns is None else cur.stamp_ns + self._delay_ns
        age = min(max((now_ns - min(valid_ns, cur.rx_ns)) * 1e-9, 0.0), self.config.extrapolate_s)
        return cur.x if age <= 0.0 else self._advance(cur.x, cur.xd, age)

    def _pursue(
        self, now_ns: int, cur: Setpoint, target_xd: Vector | None
    ) -> tuple[Vector, Vector, bool] | None:
        """A ramp in that respects the limits while the target moves; None: use the blend."""
        return None

    def _guard(self, cmd: Command, now_ns: int) -> None:
        # A ramp in may start from a measured position inside the margin band; a
        # streamed command may not.
        self._guard_position(cmd.x, strict=cmd.phase is Phase.STREAM)
        if self._last is not None:
            dt = (now_ns - self._last[1]) * 1e-9
            dt = min(max(dt, self.config.cycle_s), 4 * self.config.cycle_s)
            self._guard_step(self._last[0], cmd.x, dt * self.config.guard_slack)

    # --- the space ---------------------------------------------------------------------------
    @abstractmethod
    def _validate(self, sp: Setpoint, history: list[Setpoint]) -> None:
        """Raise SafetyError if ``sp`` is unsafe, given the accepted targets before it."""

    @abstractmethod
    def _clamp_hold(self, measured: Vector) -> Vector: ...
    @abstractmethod
    def _blend(self, a: Vector, b: Vector, s: float) -> Vector: ...
    @abstractmethod
    def _rate(self, a: Vector, b: Vector, dt: float) -> Vector: ...
    @abstractmethod
    def _clamp_rate(self, rate: Vector) -> Vector: ...
    @abstractmethod
    def _advance(self, x: Vector, rate: Vector, dist_s: float) -> Vector: ...
    @abstractmethod
    def _ramp_in_time(self, a: Vector, b: Vector) -> float: ...
    @abstractmethod
    def _ramp_out_times(self, rate: Vector) -> Vector:
        """Per component of ``rate``: the time to bring it to 0 at its acceleration limit."""

    @abstractmethod
    def _stop_point(self, x: Vector, disp: Vector) -> Vector:
        """``x`` moved by ``disp`` (a rate × 1 s), kept within the position limits."""

    @abstractmethod
    def _guard_position(self, x: Vector, strict: bool) -> None: ...
    @abstractmethod
    def _guard_step(self, a: Vector, b: Vector, dt: float) -> None: ...
    @abstractmethod
    def _zero_rate(self) -> Vector: ...

    @staticmethod
    def _scale(rate: Vector, s: float) -> Vector:
        return tuple(v * s for v in rate)


# --- joint mode -------------------------------------------------------------------------------


# map() with the operator module keeps these loops in C: they run once or twice per cycle.


def _inside(x: Vector, lo: Vector, hi: Vector) -> bool:
    """Every lo[i] <= x[i] <= hi[i] (False for NaN)."""
    return all(map(le, lo, x)) and all(map(le, x, hi))


def _within(rate: Vector, limit: Vector) -> bool:
    """Every |rate[i]| <= limit[i] (False for NaN)."""
    return all(map(le, map(abs, rate), limit))


class JointStreamer(_Streamer):
    """Joint mode: seven axes, A1..A6 (rad) and the track (m)."""

    def __init__(self, limits: JointLimits | None = None, config: StreamerConfig | None = None):
        super().__init__(config or StreamerConfig())
        self.limits = limits or JointLimits()
        self._lo = self.limits.lower
        self._hi = self.limits.upper
        self._hard_lo = self.limits.hard_lower
        self._hard_hi = self.limits.hard_upper
        self._speed = self.limits.speed
        self._accel = self.limits.accel
        self._speed_tol = tuple(v * (1.0 + self.limits.speed_tolerance) for v in self._speed)
        self._accel_tol = tuple(a * (1.0 + self.limits.accel_tolerance) for a in self._accel)

    def _validate(self, sp: Setpoint, history: list[Setpoint]) -> None:
        # One fused pass per check on the hot path; the check_* helpers name the violation.
        x = sp.x
        if len(x) != AXES or not _inside(x, self._lo, self._hi):
            check_joint_position(x, self._lo, self._hi)
        if sp.xd is not None:
            if len(sp.xd) != AXES:
                raise SafetyError(f"speed feed-forward: {len(sp.xd)} axes, expected {AXES}")
            if not _within(sp.xd, self._speed):
                check_joint_rate(sp.xd, self._speed, "speed feed-forward", "/s")
        if history:
            prev = history[-1]
            dt = (sp.stamp_ns - prev.stamp_ns) * 1e-9
            if dt > 0:
                v = self._rate(prev.x, x, dt)
                if not _within(v, self._speed_tol):
                    check_joint_rate(v, self._speed_tol, "target speed", "/s")
                if len(history) == 2:
                    pp = history[-2]
                    dt0 = (prev.stamp_ns - pp.stamp_ns) * 1e-9
                    if dt0 > 0:
                        v0 = self._rate(pp.x, prev.x, dt0)
                        a = self._rate(v0, v, 0.5 * (dt + dt0))
                        if not _within(a, self._accel_tol):
                            check_joint_rate(a, self._accel_tol, "target acceleration", "/s²")

    def _clamp_hold(self, measured: Vector) -> Vector:
        if len(measured) != AXES:
            raise SafetyError(f"measured position: {len(measured)} axes, expected {AXES}")
        check_finite(measured, "measured position")
        return tuple(
            min(max(v, lo), hi)
            for v, lo, hi in zip(measured, self._hard_lo, self._hard_hi, strict=True)
        )

    def _blend(self, a: Vector, b: Vector, s: float) -> Vector:
        return tuple(map(add, a, map(mul, map(sub, b, a), repeat(s))))

    def _rate(self, a: Vector, b: Vector, dt: float) -> Vector:
        return tuple(map(mul, map(sub, b, a), repeat(1.0 / dt)))

    def _clamp_rate(self, rate: Vector) -> Vector:
        return tuple(min(max(v, -m), m) for v, m in zip(rate, self._speed, strict=True))

    def _limit_speed_ref(self, xd: Vector, now_ns: int) -> Vector:
        prev = self._last_xd
        if prev is None or len(prev) != len(xd) or self._last is None:
            return self._clamp_rate(xd)
        # The real time since the last command (one to four cycles), and no more than the
        # robot's own cycles between the two datagrams (its seqno): a datagram that
        # arrived late covers one cycle of the robot's, not the time it took. (Rounding
        # the time to whole cycles let a reference that lagged catch up at 8/7 of the limit
        # when 6.5 ms rounded to two cycles.)
        cycle = self.config.cycle_s
        n = 4 if self._robot_cycles is None else min(max(self._robot_cycles, 1), 4)
        dt = min(max((now_ns - self._last[1]) * 1e-9, cycle), n * cycle)
        out = tuple(
            min(max(v, p - a * dt, -m), p + a * dt, m)
            for v, p, a, m in zip(xd, prev, self._accel, self._speed, strict=True)
        )
        # Unchanged: the caller's own tuple (the driver then sends the target's encoding).
        return xd if out == xd else out

    def _advance(self, x: Vector, rate: Vector, dist_s: float) -> Vector:
        moved = (v + r * dist_s for v, r in zip(x, rate, strict=True))
        return tuple(
            min(max(v, lo), hi) for v, lo, hi in zip(moved, self._lo, self._hi, strict=True)
        )

    def _ramp_in_time(self, a: Vector, b: Vector) -> float:
        # smoothstep's peak slope is 1.5/T: keep it within half of each axis's speed.
        return max(3.0 * abs(y - x) / v for x, y, v in zip(a, b, self._speed, strict=True))

    # Ramp in as a pursuit: from rest (or the last command), per axis, the speed that
    # closes the gap to the moving target and can still brake to its speed on arrival
    # (discrete braking at the acceleration limit), rate-limited by that acceleration and
    # clamped to a fraction of the axis speed. It never asks more than the limits, however
    # the target moves; it arrives when position and speed are within one cycle of it.
    def _stream_rate(self) -> Vector:
        """The targets' own speed from the last two accepted (a loop without feed-forward)."""
        h = self._history
        if len(h) == 2 and h[1].stamp_ns > h[0].stamp_ns:
            rate = self._rate(h[0].x, h[1].x, (h[1].stamp_ns - h[0].stamp_ns) * 1e-9)
            return self._clamp_rate(rate)
        return self._zero_rate()

    pursuit_speed_fraction = 1.0
    pursuit_accel_fraction = 1.0

    def _pursue(
        self, now_ns: int, cur: Setpoint, target_xd: Vector | None
    ) -> tuple[Vector, Vector, bool] | None:
        last = self._last
        x0 = last[0] if last is not None else self._ramp_from
        # The pursuit's own speed (not differentiated from jittery arrival times); a new
        # ramp starts from rest (HOLD) or from where the last command was heading.
        if self._pursuit_t0 != self._ramp_t0 or len(self._pursuit_v) != len(x0):
            self._pursuit_t0 = self._ramp_t0
            self._pursuit_v = self._zero_rate()
        v0 = self._pursuit_v
        # The robot's own cycle, not the jittery time between datagram arrivals; but as many
        # whole cycles as have passed since the last command (1..4): with robot datagrams
        # lost, a pursuit stepping one cycle per datagram fell behind a moving target and
        # never joined the stream (30 % loss: ramping in for ever).
        dt = self._cycles_since_last(now_ns) * self.config.cycle_s
        goal = self._extrapolated(cur, now_ns)
        vt = target_xd if target_xd is not None else self._stream_rate()
        xs, vs = [], []
        arrived = True
        # The pursuit may do what a streamed target is allowed to (the stream checks'
        # tolerances), no more: so a target at those limits can still be caught. (With the
        # limits themselves it never caught a target above ~90 % of an axis's acceleration
        # limit, nor one at 74 % with 30 % of the robot's datagrams lost.) The speed
        # reference it sends is limited like every other (``_limit_speed_ref``).
        kv = self.pursuit_speed_fraction * (1.0 + self.limits.speed_tolerance)
        ka = self.pursuit_accel_fraction * (1.0 + self.limits.accel_tolerance)
        for x, v_prev, g, v_t, vmax, amax in zip(
            x0, v0, goal, vt, self._speed, self._accel, strict=True
        ):
            a = ka * amax
            ad = a * dt
            d = g - x - v_t * dt  # the gap as it will be after this cycle's target motion
            if abs(d) <= ad * dt and abs(v_prev - v_t) <= ad:
                # Within one cycle's acceleration of the target: take it (no chatter).
                xs.append(g)
                vs.append(v_t)
                continue
            arrived = False
            # Exact discrete braking: from k·a·dt the axis stops (relative to the target)
            # in k steps covering a·dt²·k(k+1)/2, so k = sqrt(2|d|/(a·dt²) + 1/4) − 1/2.
            k = math.sqrt(2.0 * abs(d) / (ad * dt) + 0.25) - 0.5
            v_des = v_t + math.copysign(k * ad, d)
            v = min(max(v_des, v_prev - ad), v_prev + ad)
            v = min(max(v, -kv * vmax), kv * vmax)
            xs.append(x + v * dt)
            vs.append(v)
        self._pursuit_v = tuple(vs)
        # Without feed-forward the target's speed is known only from two targets.
        if target_xd is None and len(self._history) < 2:
            arrived = False
        lo, hi = self._lo, self._hi
        xs = [min(max(v, lo_i), hi_i) for v, lo_i, hi_i in zip(xs, lo, hi, strict=True)]
        return tuple(xs), tuple(vs), arrived

    def _ramp_out_times(self, rate: Vector) -> Vector:
        # Each axis at its own limit: it stops in v/a over v²/2a, the least it can.
        return tuple(abs(r) / a for r, a in zip(rate, self._accel, strict=True))

    def _stop_point(self, x: Vector, disp: Vector) -> Vector:
        # Within the range less its margin (the position limits come first), but never a
        # jump: an axis already in the margin band (a ramp in from there) stays where it is.
        return tuple(
            min(max(v + d, min(lo, v)), max(hi, v))
            for v, d, lo, hi in zip(x, disp, self._lo, self._hi, strict=True)
        )

    def _guard_position(self, x: Vector, strict: bool) -> None:
        lo, hi = (self._lo, self._hi) if strict else (self._hard_lo, self._hard_hi)
        if len(x) != AXES or not _inside(x, lo, hi):
            check_joint_position(x, lo, hi, "command")

    def _guard_step(self, a: Vector, b: Vector, dt: float) -> None:
        rate = self._rate(a, b, dt)
        if not _within(rate, self._speed):
            check_joint_rate(rate, self._speed, "command step speed", "/s")

    def _zero_rate(self) -> Vector:
        return (0.0,) * AXES


# --- pose mode --------------------------------------------------------------------------------


class PoseStreamer(_Streamer):
    """Pose mode: tool position (m) and orientation in the robot base frame R, plus the track.

    A quaternion's sign is made continuous with the previous command (q and −q
    are one rotation): a sign flip in the targets never reaches the robot as a
    jump.
    """

    def __init__(
        self,
        limits: PoseLimits | None = None,
        joint_limits: JointLimits | None = None,
        config: StreamerConfig | None = None,
    ) -> None:
        super().__init__(config or StreamerConfig())
        self.limits = limits or PoseLimits()
        jl = joint_limits or JointLimits()
        m = self.limits.margin_m
        self._lo = tuple(v + m for v in self.limits.p_min_m)
        self._hi = tuple(v - m for v in self.limits.p_max_m)
        self._track = (jl.track_min_m + jl.track_margin_m, jl.track_max_m - jl.track_margin_m)
        self._track_speed = jl.track_speed_mps
        self._track_accel = jl.track_accel_mps2

    def _check_pose(self, x: Vector, what: str) -> None:
        if len(x) != 8:
            raise SafetyError(f"{what}: {len(x)} values, expected 8 (p, quaternion, track)")
        check_finite(x, what)
        for i in range(3):
            if not self._lo[i] <= x[i] <= self._hi[i]:
                limit = self._lo[i] if x[i] < self._lo[i] else self._hi[i]
                raise LimitViolation(f"{what} p_RH.{'xyz'[i]}", x[i], limit, "m")
        if not self._track[0] <= x[7] <= self._track[1]:
            limit = self._track[0] if x[7] < self._track[0] else self._track[1]
            raise LimitViolation(f"{what} track", x[7], limit, "m")

    def _validate(self, sp: Setpoint, history: list[Setpoint]) -> None:
        x = sp.x
        self._check_pose(x, "target")
        norm = math.sqrt(sum(v * v for v in x[3:7]))
        if abs(norm - 1.0) > self.limits.quat_norm_tolerance:
            raise SafetyError(f"target quaternion norm {norm:.6g} is not 1")
        if sp.xd is not None:
            if len(sp.xd) != 7:
                raise SafetyError(f"speed feed-forward: {len(sp.xd)} values, expected 7")
            check_finite(sp.xd, "speed feed-forward")
            self._check_speeds(sp.xd, 1.0, "speed feed-forward")
        if history:
            prev = history[-1]
            dt = (sp.stamp_ns - prev.stamp_ns) * 1e-9
            if dt > 0:
                v = self._rate(prev.x, x, dt)  # the short way: sign-agnostic
                self._check_speeds(v, 1.0 + self.limits.speed_tolerance, "target speed")
                if len(history) == 2:
                    pp = history[-2]
                    dt0 = (prev.stamp_ns - pp.stamp_ns) * 1e-9
                    if dt0 > 0:
                        v0 = self._rate(pp.x, prev.x, dt0)
                        acc = math.dist(v[:3], v0[:3]) / (0.5 * (dt + dt0))
                        limit = self.limits.accel_mps2 * (1.0 + self.limits.accel_tolerance)
                        if acc > limit:
                            raise LimitViolation("target acceleration", acc, limit, "m/s²")

    def _canonical(self, sp: Setpoint) -> Setpoint:
        q = sp.x[3:7]
        norm = math.sqrt(sum(v * v for v in q))
        q = tuple(v / norm for v in q)
        last = self._last[0] if self._last is not None else self._hold
        if last is not None and sum(a * b for a, b in zip(q, last[3:7], strict=True)) < 0:
            q = tuple(-v for v in q)  # the same rotation, continuous with what was sent
        return sp._replace(x=(*sp.x[:3], *q, sp.x[7]))

    def _check_speeds(self, rate: Vector, factor: float, what: str) -> None:
        lin = math.sqrt(rate[0] ** 2 + rate[1] ** 2 + rate[2] ** 2)
        ang = math.sqrt(rate[3] ** 2 + rate[4] ** 2 + rate[5] ** 2)
        if lin > self.limits.speed_mps * factor:
            raise LimitViolation(f"{what} linear", lin, self.limits.speed_mps * factor, "m/s")
        if ang > self.limits.angular_speed_rad_s * factor:
            raise LimitViolation(
                f"{what} angular", ang, self.limits.angular_speed_rad_s * factor, "rad/s"
            )
        if abs(rate[6]) > self._track_speed * factor:
            raise LimitViolation(f"{what} track", abs(rate[6]), self._track_speed * factor, "m/s")

    def _clamp_hold(self, measured: Vector) -> Vector:
        if len(measured) != 8:
            raise SafetyError(f"measured pose: {len(measured)} values, expected 8")
        check_finite(measured, "measured pose")
        q = measured[3:7]
        norm = math.sqrt(sum(v * v for v in q)) or 1.0
        return (*measured[:3], *(v / norm for v in q), measured[7])

    def _blend(self, a: Vector, b: Vector, s: float) -> Vector:
        p = tuple(x + s * (y - x) for x, y in zip(a[:3], b[:3], strict=True))
        qa = a[3:7]
        rel = quat_log(quat_mul(quat_conj(qa), b[3:7]))
        q = quat_mul(qa, quat_exp(tuple(s * v for v in rel)))
        if sum(x * y for x, y in zip(q, qa, strict=True)) < 0:
            q = (-q[0], -q[1], -q[2], -q[3])
        return (*p, *q, a[7] + s * (b[7] - a[7]))

    def _rate(self, a: Vector, b: Vector, dt: float) -> Vector:
        v = tuple((y - x) / dt for x, y in zip(a[:3], b[:3], strict=True))
        # Angular velocity in R: log(q_b · q_a⁻¹) / dt.
        w = quat_log(quat_mul(b[3:7], quat_conj(a[3:7])))
        return (*v, *(c / dt for c in w), (b[7] - a[7]) / dt)

    def _clamp_rate(self, rate: Vector) -> Vector:
        lin = math.sqrt(sum(v * v for v in rate[:3]))
        ang = math.sqrt(sum(v * v for v in rate[3:6]))
        kl = min(1.0, self.limits.speed_mps / lin) if lin > 0 else 1.0
        ka = min(1.0, self.limits.angular_speed_rad_s / ang) if ang > 0 else 1.0
        vt = min(max(rate[6], -self._track_speed), self._track_speed)
        return (*(v * kl for v in rate[:3]), *(v * ka for v in rate[3:6]), vt)

    def _advance(self, x: Vector, rate: Vector, dist_s: float) -> Vector:
        p = tuple(
            min(max(v + r * dist_s, lo), hi)
            for v, r, lo, hi in zip(x[:3], rate[:3], self._lo, self._hi, strict=True)
        )
        q = quat_mul(quat_exp(tuple(r * dist_s for r in rate[3:6])), x[3:7])
        t = min(max(x[7] + rate[6] * dist_s, self._track[0]), self._track[1])
        return (*p, *q, t)

    def _ramp_in_time(self, a: Vector, b: Vector) -> float:
        lin = math.dist(a[:3], b[:3]) / self.limits.speed_mps
        ang = quat_angle(a[3:7], b[3:7]) / self.limits.angular_speed_rad_s
        track = abs(b[7] - a[7]) / self._track_speed
        return 3.0 * max(lin, ang, track)

    _ramp_in_while_stopping = False

    def _ramp_out_times(self, rate: Vector) -> Vector:
        # The tool's linear speed at the linear limit, its rotation in the same time (one
        # motion along its path; there is no angular acceleration limit), the track at its own.
        lin = math.sqrt(sum(v * v for v in rate[:3])) / self.limits.accel_mps2
        return (lin,) * 6 + (abs(rate[6]) / self._track_accel,)

    def _stop_point(self, x: Vector, disp: Vector) -> Vector:
        return self._advance(x, disp, 1.0)

    def _guard_position(self, x: Vector, strict: bool) -> None:
        self._check_pose(x, "command")

    def _guard_step(self, a: Vector, b: Vector, dt: float) -> None:
        self._check_speeds(self._rate(a, b, dt), 1.0, "command step speed")

    def _zero_rate(self) -> Vector:
        return (0.0,) * 7
