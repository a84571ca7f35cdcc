"""What the emulated controller received, checked against the limits the driver was given.

The robot side of the driver's guarantee (``drivers/abb_egm/streamer.py``):
every command it sends is finite, inside the joint range (and the track's
travel), with a speed reference within the speed limit, and moves from the
command before it by at most ``speed × elapsed × guard_slack`` (elapsed
clamped to one..four cycles).
The audit checks each received ``EgmSensor`` of the joint mode in the
sensor's sequence order (its header seqno, +1 per message from 0 per session;
its ``tm`` gives the elapsed time in whole ms, so each step gets 1 ms of
slack). Duplicates and late (reordered) datagrams are not part of the stream;
a new session of the controller (:meth:`CommandAudit.reset`) starts a new
stream. A hold (zero speed reference) may jump, but only to a position the
controller itself reported in its last second of datagrams: the driver holds
the measured position (the robot is already there).

It also measures, without judging, the change of the speed reference between
consecutive commands as an acceleration (in units of each axis's acceleration
limit): the largest in ``max_ff_accel_ratio``, each command's in
``ff_accel_log`` (the network-fault tests judge the driver's stops by it).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from drivers.abb_egm.codec import SensorDatagram
from drivers.abb_egm.limits import AXIS_NAMES, JointLimits

UINT32 = 2**32
_EPS = 1e-9


@dataclass
class CommandAudit:
    limits: JointLimits
    cycle_s: float = 0.004
    guard_slack: float = 2.0
    has_track: bool = True
    # The track's own session (its own task): commands carry externalJoints[0] only.
    track_only: bool = False
    commands: int = 0  # joint commands received and audited (the stream, in seqno order)
    ignored: int = 0  # duplicates and late datagrams
    sessions: int = 0
    violations: int = 0
    last_violation: str = ""
    max_step_ratio: float = 0.0  # largest |Δx| / allowed step, over every axis and command
    max_ff_ratio: float = 0.0  # largest |speed ref| / speed limit
    max_ff_accel_ratio: float = 0.0
    # (arrival ns, seqno, x, speed ref) of the audited commands, newest last
    log: deque[tuple[int, int, tuple[float, ...], tuple[float, ...]]] = field(
        default_factory=lambda: deque(maxlen=50_000), repr=False
    )
    holds_at_reported: int = 0  # holds that jumped to a reported position (allowed)
    # (seqno, largest |Δ speed ref| / (elapsed × accel limit) over the axes) per command
    # after the first of its session, newest last
    ff_accel_log: deque[tuple[int, float]] = field(
        default_factory=lambda: deque(maxlen=50_000), repr=False
    )
    _reported: deque[tuple[float, ...]] = field(
        default_factory=lambda: deque(maxlen=250), repr=False
    )
    _prev: tuple[int, int, tuple[float, ...], tuple[float, ...]] | None = field(
        default=None, repr=False
    )

    def reset(self) -> None:
        """A new EGM session: the sensor's seqno restarts, the stream starts afresh."""
        self._prev = None

    def reported(self, x: tuple[float, ...]) -> None:
        """The position (A1..A6 rad, track m) the controller just put in a datagram."""
        self._reported.append(x)

    def _is_reported(self, x: tuple[float, ...]) -> bool:
        n = len(x)
        return any(
            all(abs(a - b) <= 1e-9 for a, b in zip(x, r[:n], strict=True))
            for r in reversed(self._reported)
        )

    def add(self, dg: SensorDatagram, rx_ns: int = 0) -> list[str]:
        """Audit one received datagram; returns the reasons it breaks a limit."""
        pl = dg.planned
        lim = self.limits
        names: tuple[str, ...] = AXIS_NAMES
        lo, hi, speed, accel = lim.hard_lower, lim.hard_upper, lim.speed, lim.accel
        if self.track_only:
            if pl is None or not pl.external:
                return []
            x: tuple[float, ...] = (pl.external[0],)
            xd: tuple[float, ...] = (dg.speed_external[0],) if dg.speed_external else (0.0,)
            names, lo, hi, speed, accel = names[6:], lo[6:], hi[6:], speed[6:], accel[6:]
        else:
            if pl is None or pl.joints_rad is None:
                return []
            track = (pl.external[0],) if (self.has_track and pl.external) else ()
            x = (*pl.joints_rad, *track)
            sj = dg.speed_joints_rad_s or (0.0,) * 6
            se = (dg.speed_external[0],) if (self.has_track and dg.speed_external) else ()
            xd = (*sj, *se) if dg.speed_joints_rad_s is not None else (0.0,) * len(x)
        n = len(x)
        prev = self._prev
        gap = 1
        if prev is not None:
            gap = (dg.seqno - prev[0]) % UINT32
            if gap == 0 or gap >= UINT32 // 2:
                self.ignored += 1
                return []
        if prev is None:
            self.sessions += 1
        reasons: list[str] = []
        lo, hi, speed = lo[:n], hi[:n], speed[:n]
        for i, v in enumerate(x):
            if not math.isfinite(v):
                reasons.append(f"{names[i]} not finite")
            elif v < lo[i] - _EPS or v > hi[i] + _EPS:
                reasons.append(f"{names[i]} {v:.6f} outside [{lo[i]:.6f}, {hi[i]:.6f}]")
        for i, v in enumerate(xd[:n]):
            r = abs(v) / speed[i]
            self.max_ff_ratio = max(self.max_ff_ratio, r)
            if not abs(v) <= speed[i] + _EPS:
                reasons.append(f"{names[i]} speed ref {v:.6f} beyond {speed[i]:.6f}")
        if prev is not None:
            _seq, tm, px, pxd = prev
            dt_s = ((dg.tm_ms - tm) % UINT32 + gap) * 1e-3  # whole ms: 1 ms of slack a step
            t = self.cycle_s
            allowed_t = min(max(dt_s, gap * t), gap * 4 * t) * self.guard_slack
            is_hold = not any(xd[:n])
            jumped = False
            accel_ratio = 0.0
            for i in range(n):
                step = abs(x[i] - px[i])
                bound = speed[i] * allowed_t
                if step > bound + _EPS and is_hold and self._is_reported(x):
                    jumped = True
                    continue
                self.max_step_ratio = max(self.max_step_ratio, step / bound)
                if not step <= bound + _EPS:
                    reasons.append(
                        f"{names[i]} moved {step:.6f} in {gap} command(s) "
                        f"({dt_s * 1e3:.0f} ms); the guard allows {bound:.6f}"
                    )
                # Over lost commands too: the change over the whole elapsed time.
                acc = abs(xd[i] - pxd[i]) / max(dt_s, gap * t)
                accel_ratio = max(accel_ratio, acc / accel[i])
            self.max_ff_accel_ratio = max(self.max_ff_accel_ratio, accel_ratio)
            self.ff_accel_log.append((dg.seqno, accel_ratio))
            self.holds_at_reported += jumped
        self._prev = (dg.seqno, dg.tm_ms, x, xd[:n])
        self.log.append((rx_ns, dg.seqno, x, xd[:n]))
        self.commands += 1
        if reasons:
            self.violations += 1
            self.last_violation = f"seqno {dg.seqno}: " + "; ".join(reasons)
        return reasons
