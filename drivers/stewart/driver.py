"""The Stewart platform driver: loop targets in, a checked leg-length stream out.

Layers (each replaceable without touching the others)::

    Zenoh (hilmsg.bus)   StewartLegTarget ──┐        ┌──► StewartFeedback, DeviceHealth, alive
                                            ▼        │
    StewartDriverCore    targets → verdict → mode → sample → audit → frame  (pure, clock injected)
                                                     ▲          │
    DriverCodec          bytes ⇄ frames (HSP v1 or a lab's codec)
    Transport            UDP to/from the controller address only

:class:`StewartDriverCore` decides everything on an injected clock and is
tested on simulated time; :class:`StewartDriver` runs it on a thread at the
stream rate (60–1000 Hz, default 250), with absolute deadlines (sleep, then a
short spin), and joins the bus.

Modes (``DriverMode``) and what is sent in each:

========  ==========================================================================
WAITING   no valid feedback yet (or lost): HOLD, lengths = the last sent (park at start)
HOLDING   at rest: HOLD with the measured lengths
ENGAGING  ENGAGE, ramping from the measured lengths towards the extrapolated target
TRACKING  ENGAGE, following the target with the full limits
STOPPING  ENGAGE, decelerating at the acceleration limit, then HOLDING
PARKING   ENGAGE, ramping to the park lengths; then PARKED
PARKED    PARK with the measured lengths
FAULT     HOLD (latched: see below)
========  ==========================================================================

* Before its first valid feedback the driver sends HOLD (the controller
  ignores HOLD lengths) so that the controller learns where to reply.
* An engagement starts only from rest: the controller PARKED or HOLDING with
  every leg still, after at least ``min_hold_cycles`` HOLD samples and once
  the controller's echo shows it accepted one of them (its engage edge: a
  burst of loss can take every HOLD of a short hold); the stream is seeded at
  the measured lengths.
* Stale targets (older than ``target_timeout_s``), a refused target, lost
  feedback (``feedback_timeout_s``) or a shutdown: stop at the acceleration
  limit and hold. Fresh valid targets resume with a ramp, never a jump.
* A controller that stops following (its own watchdog, an engage refused) for
  ``engage_timeout_s``: the driver re-syncs (HOLD, re-seed, re-engage).
* Latched (FAULT until the loop sends a HOLD or PARK target): the controller
  reports FAULT; a following error beyond ``following_error_max_m`` for
  ``following_error_time_s``; a sample failing the audit (never expected).
* A missed deadline: the cycle runs late (one sample per cycle, so the limits
  hold per sample); more than one period late, the missed slots are skipped
  and counted.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import select
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from controller.stewart_fast import FastGeometry
from controller.stewart_kinematics import rpy_from_rotation
from drivers.stewart.protocol import (
    SEQ_MODULUS,
    CommandFrame,
    DeckPose,
    DriverCodec,
    FeedbackFrame,
    WireMode,
    make_codec,
)
from drivers.stewart.safety import (
    LegStream,
    SafetyParams,
    StreamAudit,
    StreamLimits,
    StreamMode,
    TargetChecker,
    TargetVerdict,
    as_joints6,
)
from drivers.stewart.transport import Address, Transport, UdpTransport
from hilmsg.bus import Bus, Poller, Publisher
from hilmsg.command import CommandKind, MissionCommand
from hilmsg.errors import ConfigError, DecodeError
from hilmsg.frames import Joints6
from hilmsg.health import DeviceHealth, HealthState
from hilmsg.keys import Keys
from hilmsg.lifecycle import LifecycleState
from hilmsg.loop import HOLD_TIMEOUT_S
from hilmsg.stats import PeriodStats, SequenceTracker
from hilmsg.stewart import (
    StewartCommand,
    StewartFault,
    StewartFeedback,
    StewartLegTarget,
    StewartState,
)

DEFAULT_CONTROLLER_PORT = 7410
"""HSP's customary controller port (configurable everywhere; not IANA-registered)."""

MAX_FEEDBACK_LOSS = 0.02  # above this share of feedback lost in the window: DEGRADED
LOSS_WINDOW_NS = 1_000_000_000

_FOLLOWING = (StewartState.ENGAGING, StewartState.ENGAGED)
_ZERO6: Joints6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class DriverMode(IntEnum):
    WAITING = 0
    HOLDING = 1
    ENGAGING = 2
    TRACKING = 3
    STOPPING = 4
    PARKING = 5
    PARKED = 6
    FAULT = 7


_STREAMING = (DriverMode.ENGAGING, DriverMode.TRACKING, DriverMode.STOPPING, DriverMode.PARKING)


@dataclass(frozen=True)
class DriverConfig:
    """Everything the driver needs to know (SI; addresses as (host, port))."""

    controller: Address = ("127.0.0.1", DEFAULT_CONTROLLER_PORT)
    local: Address = ("127.0.0.1", 0)
    accept_from: Address | None = None  # default: the controller address
    rate_hz: float = 250.0  # stream rate, 60..1000 Hz
    codec: str = "hsp1"
    codec_module: str | None = None  # imported first: a lab's codec registers itself there
    mode: WireMode = WireMode.LENGTH
    cell: str = "lab"
    process_name: str = "stewart_driver"  # liveliness token hil/<cell>/alive/<name>
    device: str = "stewart"  # health key hil/<cell>/health/<device>
    safety: SafetyParams = field(default_factory=SafetyParams)
    target_timeout_s: float = 0.05  # older targets are stale: stop and hold
    # A HOLD or PARK request stays current this long (the disarmed loop sends one every
    # HOLD_PERIOD_S: it moves nothing the driver must stop); after it, stale as above.
    hold_timeout_s: float = HOLD_TIMEOUT_S
    max_extrapolation_s: float = 0.02  # targets are extrapolated with their speeds up to this
    feedback_timeout_s: float = 0.2
    engage_timeout_s: float = 0.3
    following_error_max_m: float = 0.05
    following_error_time_s: float = 0.1
    rest_speed_mps: float = 1e-3  # the controller is at rest when every leg is slower
    min_hold_cycles: int = 3
    health_rate_hz: float = 10.0
    # The health's link statistics (feedback rate, send jitter: each sorts a 2048-sample
    # window) are recomputed at most this often; its state and detail every message.
    health_stats_period_s: float = 0.5
    # Feedback while nothing moves (the driver holding or parked, every leg at rest): at most
    # this often, and at once on a change of state or faults; 0: every datagram. Streaming,
    # stopping or with a leg moving, every feedback is published.
    rest_feedback_period_s: float = 0.02
    spin_us: float = 0.0  # busy-wait this long before each deadline (0: sleep only)
    shutdown_timeout_s: float = 2.0  # deactivate(): bound on the stop (or park) before exit
    park_on_shutdown: bool = False
    realtime: bool = False  # gc frozen and disabled while active; SCHED_FIFO if permitted

    def __post_init__(self) -> None:
        problems = []
        if not 60.0 <= self.rate_hz <= 1000.0:
            problems.append(f"rate_hz {self.rate_hz} must be in 60..1000")
        for name in (
            "target_timeout_s",
            "hold_timeout_s",
            "feedback_timeout_s",
            "engage_timeout_s",
            "following_error_max_m",
            "following_error_time_s",
            "rest_speed_mps",
            "health_rate_hz",
            "health_stats_period_s",
            "shutdown_timeout_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                problems.append(f"{name} must be finite and > 0, got {v!r}")
        if not 0.0 <= self.max_extrapolation_s <= self.target_timeout_s:
            problems.append("max_extrapolation_s must be in [0, target_timeout_s]")
        if not 0.0 <= self.rest_feedback_period_s <= 0.02:
            problems.append("rest_feedback_period_s must be in [0, 0.02] (50 Hz at least)")
        if not 0.0 <= self.spin_us < 1e6 / self.rate_hz:
            problems.append("spin_us must be in [0, one period)")
        if self.min_hold_cycles < 1:
            problems.append("min_hold_cycles must be ≥ 1")
        if self.mode not in (WireMode.LENGTH, WireMode.DOF):
            problems.append("mode must be LENGTH or DOF")
        if problems:
            raise ConfigError("DriverConfig: " + "; ".join(problems))

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True, slots=True)
class DriverStats:
    mode: DriverMode
    reason: str
    sent: int
    skipped_slots: int
    refused_targets: int
    last_refusal: str
    audit_violations: int
    rx_feedback: int
    rx_bad: int
    feedback_lost: int
    resyncs: int
    send_period_jitter_us_p99: float
    echo_latency_us: tuple[float, ...]


class StewartDriverCore:
    """The driver's decisions on an injected clock (see the module docstring)."""

    def __init__(self, cfg: DriverConfig, codec: DriverCodec) -> None:
        self.cfg = cfg
        self.codec = codec
        self.geom = cfg.safety.geometry
        self.dt = cfg.period_s
        # Compiled FK and pose figures (loaded here, not in the first cycle): the target
        # check and the feedback's pose, each a few µs instead of ~0.1-0.3 ms of numpy.
        self.fast = FastGeometry(self.geom)
        self.fast.warm_up()
        self.checker = TargetChecker(cfg.safety, self.fast)
        self.stream = LegStream(cfg.safety, self.dt, cfg.safety.park, compiled=True)
        self.audit = StreamAudit(StreamLimits.of(self.geom, self.dt))
        self.mode = DriverMode.WAITING
        self.reason = "waiting for the controller's first feedback"
        self.shutdown = False
        # An operator abort seen on the bus (MissionCommand ABORT): park, whatever the
        # loop sends, until a RESET. Set by the bus thread, read by the stream thread.
        self.abort_reason = ""
        # Inputs
        # (target, arrival, verdict, the target before it): replaced whole, never mutated
        # (the stream thread checks each target as it takes it from the bus, before its cycle).
        self._target: _TargetEntry | None = None
        self._fb: FeedbackFrame | None = None
        self._fb_rx_ns = 0
        # Bookkeeping
        self._seq = 0
        self._last_word = StewartCommand.HOLD
        self._last_lengths: Joints6 = cfg.safety.park
        self._hold_cycles = 0
        self._not_following_since: int | None = None
        self._following_error_since: int | None = None
        self._fault_reason = ""
        # seq → (send time, lengths, word) of the last 1024 commands sent
        self._sent: OrderedDict[int, tuple[int, Joints6, StewartCommand]] = OrderedDict()
        self._fk_seed: tuple[np.ndarray, np.ndarray] | None = None
        self._cmd_fk_seed: tuple[np.ndarray, np.ndarray] | None = None
        # The last feedback's pose by FK, for the lengths it was solved from.
        nan = math.nan
        self._fb_pose: tuple[Joints6, tuple[float, float, float], tuple[float, float, float], bool]
        self._fb_pose = ((nan, nan, nan, nan, nan, nan), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), False)
        self._rest_fb_ns = round(cfg.rest_feedback_period_s * 1e9)
        # Half a stream period early: the feedback nearest the period's end publishes.
        self._rest_fb_due_ns = max(0, self._rest_fb_ns - round(0.5e9 / cfg.rate_hz))
        self._last_pub_ns = -(2**62)
        self._pub_state: tuple[object, ...] = ()
        self.feedback_skipped = 0  # valid feedback not published (at rest, within the period)
        self._pub_seq = 0
        self._health_seq = 0
        self._last_refusal_ns: int | None = None
        self._last_bad_ns: int | None = None
        self.fb_seq = SequenceTracker()
        self.fb_arrivals = PeriodStats()
        self.send_periods = PeriodStats()
        self.echo_latency_ns: deque[int] = deque(maxlen=100_000)
        self.sent = 0
        self.skipped_slots = 0
        self.refused_targets = 0
        self.last_refusal = ""
        self.rx_feedback = 0
        self.rx_bad = 0
        self.resyncs = 0
        self._last_echo: int | None = None
        # (time, lost, expected) of the feedback sequence at each health(): loss over the last
        # LOSS_WINDOW_NS, so the health recovers once the link does (the cumulative ratio
        # held a healthy link DEGRADED for tens of seconds after a lossy spell).
        self._loss_hist: deque[tuple[int, int, int]] = deque()
        # (time, feedback rate, send jitter p99) of the last health's statistics
        self._health_stats: tuple[int, float, float] | None = None
        self._health_stats_ns = round(cfg.health_stats_period_s * 1e9)

    # ------------------------------------------------------------------ inputs
    def on_target(self, msg: StewartLegTarget, rx_ns: int) -> TargetVerdict:
        """A new loop target (arrival time on this host's clock), checked once, on arrival.

        Called from one thread only (the stream thread's, before its cycle).
        """
        prev = self._target
        if prev is not None and msg.seq == prev[0].seq and msg.stamp_ns == prev[0].stamp_ns:
            return prev[2]  # the same message again
        verdict = self.checker.check(msg)
        if not verdict.ok:
            self.refused_targets += 1
            self.last_refusal = verdict.reason
            self._last_refusal_ns = rx_ns
        self._target = (msg, rx_ns, verdict, prev[0] if prev is not None else None)
        return verdict

    def on_datagram(self, data: bytes, rx_ns: int) -> StewartFeedback | None:
        """One datagram from the controller; returns the feedback to publish, if valid and due
        (every one while anything moves; at rest, see ``rest_feedback_period_s``)."""
        try:
            fb = self.codec.decode_feedback(data)
        except DecodeError:
            self.rx_bad += 1
            self._last_bad_ns = rx_ns
            return None
        if self.fb_seq.add(fb.seq) in ("dup", "late"):
            return None
        self.rx_feedback += 1
        self.fb_arrivals.add(rx_ns)
        self._fb, self._fb_rx_ns = fb, rx_ns
        if fb.echo_seq is not None and fb.echo_seq != self._last_echo:
            self._last_echo = fb.echo_seq
            sent = self._sent.get(fb.echo_seq)
            if sent is not None:
                self.echo_latency_ns.append(rx_ns - sent[0])
        if not self._feedback_due(fb, rx_ns):
            self.feedback_skipped += 1
            return None
        return self._feedback_message(fb, rx_ns)

    def _feedback_due(self, fb: FeedbackFrame, rx_ns: int) -> bool:
        """Every feedback while the driver streams or a leg moves; at rest, one a period, and
        at once when the controller's state or faults or the driver's mode change."""
        state = (fb.state, fb.faults, self.mode)
        limit = self.cfg.rest_speed_mps
        moving = self.mode in _STREAMING or not all(abs(v) <= limit for v in fb.speeds_mps)
        if moving or not self._rest_fb_ns or state != self._pub_state:
            self._pub_state = state
            return True
        return rx_ns - self._last_pub_ns >= self._rest_fb_due_ns

    def _feedback_message(self, fb: FeedbackFrame, rx_ns: int) -> StewartFeedback:
        lengths = fb.lengths_m
        last = self._fb_pose
        if lengths == last[0]:  # at rest: the same lengths, the same pose
            _l, p, rpy, valid = last
        else:
            seed = self._fk_seed
            fast = self.fast
            fk = fast.forward_kinematics(lengths, *(seed if seed else (None, None)))
            if not fk.converged and seed is not None:
                fk = fast.forward_kinematics(lengths)
            self._fk_seed = (fk.p_PD, fk.R_PD) if fk.converged else None
            valid = fk.converged
            if valid:
                pp = fk.p_PD
                p = (float(pp[0]), float(pp[1]), float(pp[2]))
                rpy = rpy_from_rotation(fk.R_PD)
            else:
                p = rpy = (0.0, 0.0, 0.0)
            self._fb_pose = (lengths, p, rpy, valid)
        msg = StewartFeedback(
            stamp_ns=rx_ns,
            seq=self._pub_seq,
            lengths_m=lengths,
            state=fb.state,
            faults=fb.faults,
            p_PD_m=p,
            rpy_PD_rad=rpy,
            fk_valid=valid,
        )
        self._pub_seq += 1
        self._last_pub_ns = rx_ns
        return msg

    # ------------------------------------------------------------------ the cycle
    def cycle(self, now_ns: int) -> bytes:
        """Decide and encode this period's command datagram."""
        word, lengths = self._decide(now_ns)
        seq = self._seq
        reasons = self.audit.check(seq, word, lengths)
        if reasons:  # never expected: the stream is limited by construction
            self._latch(
                now_ns, "internal: a sample failed the audit and was not sent: " + reasons[0]
            )
            word, lengths = StewartCommand.HOLD, self._measured_or_last()
            self.stream.seed(lengths)
            self.audit.violations += 1
            self.audit.last_violation = "; ".join(reasons)
            self.audit.add(seq, word, lengths)  # what is sent instead
        else:
            self.audit.commit()
        frame = self._frame(seq, now_ns, word, lengths)
        data = self.codec.encode_command(frame)
        self._seq = (seq + 1) % SEQ_MODULUS
        self._last_word, self._last_lengths = word, lengths
        self._sent[seq] = (now_ns, lengths, word)
        while len(self._sent) > 1024:
            self._sent.popitem(last=False)
        self.sent += 1
        return data

    def mark_sent(self, t_ns: int) -> None:
        """The datagram of the last cycle left at ``t_ns`` (for echo latency and jitter)."""
        self.send_periods.add(t_ns)
        last = (self._seq - 1) % SEQ_MODULUS
        entry = self._sent.get(last)
        if entry is not None:
            self._sent[last] = (t_ns, entry[1], entry[2])

    def _frame(self, seq: int, now_ns: int, word: StewartCommand, lengths: Joints6) -> CommandFrame:
        if self.codec.mode == WireMode.LENGTH:
            return CommandFrame(seq, now_ns, word, lengths_m=lengths)
        seed = self._cmd_fk_seed
        fk = self.fast.forward_kinematics(lengths, *(seed if seed else (None, None)))
        if not fk.converged:
            fk = self.fast.forward_kinematics(lengths)
        if fk.converged:
            self._cmd_fk_seed = (fk.p_PD, fk.R_PD)
        elif word == StewartCommand.ENGAGE:
            self._latch(now_ns, "internal: no deck pose for the commanded lengths (DOF mode)")
            word = StewartCommand.HOLD
        p = fk.p_PD
        pose = DeckPose((float(p[0]), float(p[1]), float(p[2])), rpy_from_rotation(fk.R_PD))
        return CommandFrame(seq, now_ns, word, pose=pose)

    def _measured_or_last(self) -> Joints6:
        return self._fb.lengths_m if self._fb is not None else self._last_lengths

    def _latch(self, now_ns: int, reason: str) -> None:
        if self.mode != DriverMode.FAULT:
            self._fault_reason = reason
        self.mode = DriverMode.FAULT
        self.reason = self._fault_reason

    def _release_fault(self) -> None:
        fb = self._fb
        if fb is not None and fb.state == StewartState.FAULT:
            return
        self.mode = DriverMode.HOLDING
        self._hold_cycles = 0
        self.reason = f"fault cleared by the loop (was: {self._fault_reason})"

    def _intent(self, now_ns: int) -> tuple[StewartCommand | None, Joints6, Joints6, str]:
        """What the loop asks for now: (command or None, reference, its speed, reason)."""
        if self.shutdown:
            word = StewartCommand.PARK if self.cfg.park_on_shutdown else StewartCommand.HOLD
            return word, _ZERO6, _ZERO6, "driver shutting down"
        if self.abort_reason:
            return StewartCommand.PARK, _ZERO6, _ZERO6, f"abort: {self.abort_reason}"
        t = self._target
        if t is None:
            return None, _ZERO6, _ZERO6, "no target from the loop yet"
        msg, rx_ns, verdict, before = t
        age = (now_ns - rx_ns) * 1e-9
        engage = msg.command == StewartCommand.ENGAGE
        if age > (
            self.cfg.target_timeout_s
            if engage
            else max(self.cfg.target_timeout_s, self.cfg.hold_timeout_s)
        ):
            return None, _ZERO6, _ZERO6, f"targets stale ({age * 1e3:.0f} ms old)"
        if not verdict.ok:
            return None, _ZERO6, _ZERO6, f"target refused: {verdict.reason}"
        if not engage:
            return msg.command, _ZERO6, _ZERO6, f"loop asks {msg.command.name}"
        speeds = self._reference_speed(msg, before)
        h = min(max(age, 0.0), self.cfg.max_extrapolation_s)
        ref = as_joints6([x + v * h for x, v in zip(msg.lengths_m, speeds, strict=True)])
        vref = speeds if age <= self.cfg.max_extrapolation_s else _ZERO6
        return StewartCommand.ENGAGE, ref, vref, "tracking the loop's targets"

    def _reference_speed(self, msg: StewartLegTarget, prev: StewartLegTarget | None) -> Joints6:
        """The target's feed-forward speeds; when all are zero while the targets move,
        the speed implied by the last two targets (a loop that sends no feed-forward)."""
        if any(msg.speeds_mps):
            return msg.speeds_mps
        if prev is None or prev.command != StewartCommand.ENGAGE:
            return msg.speeds_mps
        dt = (msg.stamp_ns - prev.stamp_ns) * 1e-9
        if not 0.0 < dt <= 2.5 * self.dt + 0.01:
            return msg.speeds_mps
        v = [(a - b) / dt for a, b in zip(msg.lengths_m, prev.lengths_m, strict=True)]
        if not all(math.isfinite(x) for x in v):
            return msg.speeds_mps
        vmax = self.geom.leg_speed_max_mps
        return as_joints6([max(-vmax, min(vmax, x)) for x in v])

    def _controller_checks(self, now_ns: int) -> bool:
        """Update the mode from the controller's feedback; False when it cannot be used."""
        fb = self._fb
        if fb is None or (now_ns - self._fb_rx_ns) * 1e-9 > self.cfg.feedback_timeout_s:
            self.reason = (
                "waiting for the controller's first feedback"
                if fb is None
                else f"no feedback from the controller for {(now_ns - self._fb_rx_ns) / 1e6:.0f} ms"
            )
            if self.mode in _STREAMING and not self.stream.at_rest:
                self.mode = DriverMode.STOPPING
            elif self.mode != DriverMode.FAULT:
                self.mode = DriverMode.WAITING
            return False
        if fb.state == StewartState.FAULT:
            self._latch(now_ns, f"controller FAULT ({StewartFault.describe(fb.faults)})")
            return True
        if self.mode == DriverMode.WAITING:
            self.mode = DriverMode.HOLDING
            self._hold_cycles = 0
        if self.mode in _STREAMING:
            if fb.state in _FOLLOWING:
                self._not_following_since = None
            elif self._not_following_since is None:
                self._not_following_since = now_ns
            elif (now_ns - self._not_following_since) * 1e-9 > self.cfg.engage_timeout_s:
                self.resyncs += 1
                self.mode = DriverMode.HOLDING
                self._hold_cycles = 0
                self._not_following_since = None
                self.reason = (
                    f"controller stopped following (state {fb.state.name}, "
                    f"faults {StewartFault.describe(fb.faults)}): re-syncing"
                )
                return True
        else:
            self._not_following_since = None
        self._check_following_error(now_ns, fb)
        return True

    def _check_following_error(self, now_ns: int, fb: FeedbackFrame) -> None:
        if fb.state != StewartState.ENGAGED or self.mode not in _STREAMING:
            self._following_error_since = None
            return
        sent = self._sent.get(fb.echo_seq) if fb.echo_seq is not None else None
        if sent is None:
            return
        err, leg = max(
            (abs(a - b), i) for i, (a, b) in enumerate(zip(fb.lengths_m, sent[1], strict=True))
        )
        if err <= self.cfg.following_error_max_m:
            self._following_error_since = None
            return
        if self._following_error_since is None:
            self._following_error_since = now_ns
        elif (now_ns - self._following_error_since) * 1e-9 > self.cfg.following_error_time_s:
            self._latch(now_ns, f"following error {err * 1e3:.1f} mm on leg {leg + 1}")

    def _decide(self, now_ns: int) -> tuple[StewartCommand, Joints6]:
        usable = self._controller_checks(now_ns)
        intent, ref, vref, why = self._intent(now_ns)
        if not usable:
            intent = None
        fb = self._fb
        if (
            self.mode == DriverMode.FAULT
            and usable
            and not self.shutdown
            and intent in (StewartCommand.HOLD, StewartCommand.PARK)
        ):
            self._release_fault()
        mode = self.mode
        if mode == DriverMode.FAULT:
            return StewartCommand.HOLD, self._measured_or_last()
        if mode == DriverMode.WAITING:
            return StewartCommand.HOLD, self._last_lengths
        assert fb is not None
        if usable:
            self.reason = why
        park = self.cfg.safety.park
        if mode in (DriverMode.HOLDING, DriverMode.PARKED):
            at_rest = all(abs(v) <= self.cfg.rest_speed_mps for v in fb.speeds_mps)
            ready = (
                at_rest
                and fb.state in (StewartState.PARKED, StewartState.HOLDING)
                and self._hold_cycles >= self.cfg.min_hold_cycles
                and self._last_word != StewartCommand.ENGAGE
                and self._rest_acknowledged(fb)
            )
            if intent == StewartCommand.ENGAGE and ready:
                self.stream.seed(self._last_lengths)
                self.mode = DriverMode.ENGAGING
                return self._stream_step(ref, vref, ramp=False)
            if intent == StewartCommand.PARK and fb.state == StewartState.PARKED:
                self.mode = DriverMode.PARKED
            elif intent == StewartCommand.PARK and ready:
                self.stream.seed(self._last_lengths)
                self.mode = DriverMode.PARKING
                return StewartCommand.ENGAGE, self.stream.step(park, _ZERO6, ramp=True).lengths_m
            elif mode == DriverMode.PARKED and intent != StewartCommand.PARK:
                self.mode = DriverMode.HOLDING  # HOLD changes nothing on a parked controller
            self._hold_cycles += 1
            word = StewartCommand.PARK if self.mode == DriverMode.PARKED else StewartCommand.HOLD
            return word, fb.lengths_m
        # Streaming modes: ENGAGING, TRACKING, STOPPING, PARKING
        if intent == StewartCommand.ENGAGE:
            self.mode = DriverMode.ENGAGING
            return self._stream_step(ref, vref, ramp=False)
        if intent == StewartCommand.PARK:
            self.mode = DriverMode.PARKING
            sample = self.stream.step(park, _ZERO6, ramp=True)
            if sample.error_m <= 1e-6 and max(map(abs, sample.speeds_mps)) <= 1e-4:
                self.mode = DriverMode.PARKED  # next: PARK, the controller settles
                self._hold_cycles = 0
            return StewartCommand.ENGAGE, sample.lengths_m
        self.mode = DriverMode.STOPPING
        sample = self.stream.stop()
        if self.stream.mode == StreamMode.REST:
            self.mode = DriverMode.HOLDING
            self._hold_cycles = 0
        return StewartCommand.ENGAGE, sample.lengths_m

    def _rest_acknowledged(self, fb: FeedbackFrame) -> bool:
        """The controller's last accepted command (its echo) was a HOLD or PARK sample.

        Without it the HOLD samples of this hold may all have been lost, and an
        ENGAGE that starts from the measured lengths would follow, on the wire,
        an earlier ENGAGE the controller ignored (it was holding: its watchdog,
        an engage it refused) that lies anywhere along the old stream: the
        controller needs the HOLD → ENGAGE edge to engage, and the stream it
        receives must be continuous across it. A controller that echoes nothing
        cannot tell; the driver then relies on ``min_hold_cycles``.
        """
        if fb.echo_seq is None:
            return True
        entry = self._sent.get(fb.echo_seq)
        return entry is not None and entry[2] != StewartCommand.ENGAGE

    def _stream_step(
        self, ref: Joints6, vref: Joints6, *, ramp: bool
    ) -> tuple[StewartCommand, Joints6]:
        sample = self.stream.step(ref, vref, ramp=ramp)
        if self.mode == DriverMode.ENGAGING and self.stream.mode == StreamMode.TRACK:
            self.mode = DriverMode.TRACKING
        return StewartCommand.ENGAGE, sample.lengths_m

    # ------------------------------------------------------------------ health
    def health(self, now_ns: int, rx_foreign: int = 0) -> DeviceHealth:
        recent_loss = self._recent_loss(now_ns)
        state, detail = self._health_state(now_ns, recent_loss)
        cached = self._health_stats
        if cached is None or now_ns - cached[0] >= self._health_stats_ns or now_ns < cached[0]:
            rate = self.fb_arrivals.rate_hz
            jitter = _finite_or_zero(self.send_periods.jitter_us_p99)
            self._health_stats = cached = (now_ns, rate, jitter)
        msg = DeviceHealth(
            stamp_ns=now_ns,
            seq=self._health_seq,
            device=self.cfg.device,
            state=state,
            detail=detail,
            rx_rate_hz=cached[1],
            period_jitter_us_p99=cached[2],
            loss_ratio=recent_loss,
            rx_bad=self.rx_bad + rx_foreign,
            tx_count=self.sent,
            rx_count=self.rx_feedback,
        )
        self._health_seq += 1
        return msg

    def _health_state(self, now_ns: int, recent_loss: float) -> tuple[HealthState, str]:
        fb = self._fb
        fresh = fb is not None and (now_ns - self._fb_rx_ns) * 1e-9 <= self.cfg.feedback_timeout_s
        recent = 1_000_000_000
        detail = f"{self.mode.name.lower()}: {self.reason}"
        if not fresh:
            state = HealthState.OFFLINE
        elif self.mode == DriverMode.FAULT:
            state = HealthState.FAULT
        else:
            problems = []
            if self._last_refusal_ns is not None and now_ns - self._last_refusal_ns < recent:
                problems.append(f"target refused: {self.last_refusal}")
            if self._last_bad_ns is not None and now_ns - self._last_bad_ns < recent:
                problems.append("invalid datagrams from the controller")
            if recent_loss > MAX_FEEDBACK_LOSS:
                problems.append(f"feedback loss {recent_loss:.1%} in the last second")
            assert fb is not None
            if fb.faults:
                problems.append(f"controller faults {StewartFault.describe(fb.faults)}")
            if self._target is not None and self.reason.startswith("targets stale"):
                problems.append(self.reason)
            state = HealthState.DEGRADED if problems else HealthState.OK
            if problems:
                detail += " | " + "; ".join(problems)
        return state, detail

    def _recent_loss(self, now_ns: int) -> float:
        """Feedback loss ratio over the last :data:`LOSS_WINDOW_NS` (less before it has passed)."""
        q = self.fb_seq
        lost = q.lost
        expected = q.received - q.duplicates + lost
        hist = self._loss_hist
        hist.append((now_ns, lost, expected))
        while len(hist) > 1 and now_ns - hist[1][0] >= LOSS_WINDOW_NS:
            hist.popleft()
        _t0, lost0, expected0 = hist[0]
        d_expected = expected - expected0
        return (lost - lost0) / d_expected if d_expected > 0 else 0.0

    def stats(self, rx_foreign: int = 0) -> DriverStats:
        return DriverStats(
            mode=self.mode,
            reason=self.reason,
            sent=self.sent,
            skipped_slots=self.skipped_slots,
            refused_targets=self.refused_targets,
            last_refusal=self.last_refusal,
            audit_violations=self.audit.violations,
            rx_feedback=self.rx_feedback,
            rx_bad=self.rx_bad + rx_foreign,
            feedback_lost=self.fb_seq.lost,
            resyncs=self.resyncs,
            send_period_jitter_us_p99=_finite_or_zero(self.send_periods.jitter_us_p99),
            echo_latency_us=tuple(x / 1e3 for x in self.echo_latency_ns),
        )

    @property
    def latest_feedback(self) -> FeedbackFrame | None:
        return self._fb

    @property
    def settled(self) -> bool:
        """Nothing moving is being commanded (safe to stop streaming)."""
        return self.mode in (
            DriverMode.HOLDING,
            DriverMode.PARKED,
            DriverMode.WAITING,
            DriverMode.FAULT,
        )


_TargetEntry = tuple[StewartLegTarget, int, TargetVerdict, StewartLegTarget | None]


def _finite_or_zero(x: float) -> float:
    return x if math.isfinite(x) else 0.0


class StewartDriver:
    """The driver process's device: lifecycle, thread, bus and transport around the core.

    ``configure`` builds the codec, binds the transport, subscribes to the leg
    targets and declares the liveliness token; ``activate`` starts the stream
    thread; ``deactivate`` stops (or parks, with ``park_on_shutdown``) within
    ``shutdown_timeout_s``, sends HOLD and stops streaming (idempotent, never
    raises); ``close`` also releases the transport (the bus belongs to the caller).
    """

    def __init__(
        self,
        config: DriverConfig,
        bus: Bus,
        transport: Transport | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.config = config
        self.bus = bus
        self.keys = Keys(config.cell)
        self._transport = transport
        self._clock = clock
        self._state = LifecycleState.UNCONFIGURED
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.core: StewartDriverCore | None = None
        self._pub_fb: Publisher[StewartFeedback] | None = None
        self._pub_health: Publisher[DeviceHealth] | None = None
        self._targets: Poller[StewartLegTarget] | None = None
        self.error: BaseException | None = None
        self.realtime_note = ""

    @property
    def state(self) -> LifecycleState:
        return self._state

    @property
    def transport(self) -> Transport:
        if self._transport is None:
            raise ConfigError("driver not configured")
        return self._transport

    def configure(self) -> None:
        if self._state != LifecycleState.UNCONFIGURED:
            return
        cfg = self.config
        codec = make_codec(cfg.codec, cfg.mode, cfg.codec_module)
        if codec.mode != cfg.mode:
            raise ConfigError(
                f"codec {cfg.codec} built mode {codec.mode.name}, not {cfg.mode.name}"
            )
        if self._transport is None:
            self._transport = UdpTransport(cfg.controller, cfg.local, cfg.accept_from, self._clock)
        self.core = StewartDriverCore(cfg, codec)
        k = self.keys
        core = self.core

        # The loop's targets wait in a ring that the stream thread drains at each deadline,
        # just before the cycle that uses them (Bus.poller): no thread of this process wakes
        # for each target (a drain thread did, 250 times a second, for the interpreter lock).
        self._targets = self.bus.poller(k.stewart_leg_targets, StewartLegTarget, 64)

        def on_command(msg: MissionCommand, _rx_ns: int) -> None:
            # The abort path that does not depend on the loop: park until a RESET.
            if msg.kind in (CommandKind.ABORT, CommandKind.SHUTDOWN):
                core.abort_reason = msg.reason or msg.kind.name.lower()
            elif msg.kind == CommandKind.RESET:
                core.abort_reason = ""

        self.bus.subscribe(k.mission_command, MissionCommand, on_command)
        self._pub_fb = self.bus.publisher(k.stewart_feedback, StewartFeedback)
        self._pub_health = self.bus.publisher(k.health(cfg.device), DeviceHealth)
        self.bus.declare_alive(k.alive(cfg.process_name))
        self._state = LifecycleState.INACTIVE

    def activate(self) -> None:
        if self._state == LifecycleState.UNCONFIGURED:
            self.configure()
        if self._state == LifecycleState.ACTIVE:
            return
        if self._state not in (LifecycleState.INACTIVE, LifecycleState.ERROR):
            raise ConfigError(f"cannot activate from {self._state.name}")
        core = self.core
        assert core is not None
        core.shutdown = False
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="stewart-driver", daemon=True)
        self._state = LifecycleState.ACTIVE
        self._thread.start()

    def deactivate(self) -> None:
        """Stop (or park) within the shutdown timeout, then stop streaming. Never raises."""
        try:
            core, t = self.core, self._thread
            if core is not None:
                core.shutdown = True
            if t is not None and t is not threading.current_thread():
                t.join(timeout=self.config.shutdown_timeout_s + 1.0)
                if t.is_alive():
                    self._stop.set()
                    t.join(timeout=1.0)
            self._stop.set()
            self._thread = None
            if self._state == LifecycleState.ACTIVE:
                self._state = LifecycleState.INACTIVE
        except Exception as exc:  # deactivate never raises; the reason is kept
            self.error = exc

    def close(self) -> None:
        self.deactivate()
        if self._targets is not None:
            with contextlib.suppress(Exception):
                self._targets.close()
        if self._transport is not None:
            with contextlib.suppress(Exception):
                self._transport.close()
        self._state = LifecycleState.CLOSED

    def __enter__(self) -> StewartDriver:
        self.activate()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def stats(self) -> DriverStats:
        core = self.core
        if core is None:
            raise ConfigError("driver not configured")
        with self._lock:
            return core.stats(self.transport.rx_foreign)

    def with_core(self, fn: Callable[[StewartDriverCore], object]) -> object:
        """Run ``fn`` on the core under the driver's lock (tests, tools)."""
        core = self.core
        if core is None:
            raise ConfigError("driver not configured")
        with self._lock:
            return fn(core)

    # ------------------------------------------------------------------ the thread
    def _run(self) -> None:
        gc_was_enabled = gc.isenabled()
        try:
            if self.config.realtime:
                self._go_realtime()
            self._loop()
        except BaseException as exc:
            self.error = exc
            self._state = LifecycleState.ERROR
            raise
        finally:
            if self.config.realtime:
                gc.unfreeze()
                if gc_was_enabled:
                    gc.enable()

    def _go_realtime(self) -> None:
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
            self.realtime_note = "SCHED_FIFO 50, gc frozen"
        except (PermissionError, AttributeError, OSError) as exc:
            self.realtime_note = f"SCHED_FIFO not permitted ({exc}); gc frozen"

    def _loop(self) -> None:
        core, tr = self.core, self.transport
        assert core is not None
        pub_fb, pub_health = self._pub_fb, self._pub_health
        assert pub_fb is not None and pub_health is not None
        clock = self._clock
        period = round(1e9 / self.config.rate_hz)
        spin = round(self.config.spin_us * 1e3)
        health_period = round(1e9 / self.config.health_rate_hz)
        fd = tr.fileno()
        # Whether a datagram is queued, asked of a poll object registered once: no recvfrom
        # that fails with EAGAIN (an OSError built and caught) after each drain.
        queued = select.poll()
        queued.register(fd, select.POLLIN)
        targets = self._targets
        assert targets is not None
        deadline = clock() + period
        next_health = clock()
        # Targets queued before this run: no lower bound on their arrival but their own
        # stamp; older than the timeout unless the stamp shows them newer (see _take_targets).
        last_take = clock() - round((self.config.target_timeout_s + self.config.period_s) * 1e9)
        shutdown_started: int | None = None
        final_holds = 0
        while not self._stop.is_set():
            # Wait for the deadline, handling feedback as it arrives.
            while True:
                remaining = deadline - spin - clock()
                if remaining <= 0:
                    break
                readable, _, _ = select.select([fd], [], [], remaining * 1e-9)
                if readable:
                    self._drain(core, tr, pub_fb, queued)
            while clock() < deadline:
                pass
            self._drain(core, tr, pub_fb, queued)
            now = clock()
            with self._lock:
                _take_targets(core, targets, last_take, now)
                data = core.cycle(now)
            last_take = now
            tr.send(data)
            with self._lock:
                core.mark_sent(clock())
            if now >= next_health:
                next_health = now + health_period
                with contextlib.suppress(Exception):  # the bus must never stop the stream
                    pub_health.put(core.health(now, tr.rx_foreign))
            # Shutdown: stop (or park) first, then a few HOLD/PARK samples, then exit.
            if core.shutdown:
                if shutdown_started is None:
                    shutdown_started = now
                timed_out = (now - shutdown_started) * 1e-9 > self.config.shutdown_timeout_s
                if core.settled or timed_out:
                    final_holds += 1
                    if final_holds > self.config.min_hold_cycles:
                        with contextlib.suppress(Exception):
                            pub_health.put(core.health(clock(), tr.rx_foreign))
                        return
            deadline += period
            late = clock() - deadline
            if late > 0:  # more than a whole period late: skip the missed slots, keep the grid
                missed = late // period + 1
                core.skipped_slots += missed
                deadline += missed * period

    def _drain(
        self,
        core: StewartDriverCore,
        tr: Transport,
        pub: Publisher[StewartFeedback],
        queued: select.poll,
    ) -> None:
        while queued.poll(0):  # readable (or an error to clear: receive() consumes it)
            got = tr.receive()
            if got is None:
                return
            with self._lock:
                msg = core.on_datagram(*got)
            if msg is not None:
                with contextlib.suppress(Exception):
                    pub.put(msg)


def _take_targets(
    core: StewartDriverCore, targets: Poller[StewartLegTarget], since_ns: int, now_ns: int
) -> None:
    """Check every target queued since the last take (``since_ns``), oldest first.

    A target arrived between the last take and now; its arrival is taken as its own stamp
    (the loop's clock, the same monotonic clock on one host) kept within that window: on
    one host within a transit time of the real arrival, and with a loop on another clock
    never outside the window (so never older, nor newer, than one stream period off).
    """
    for msg, _rx in targets.drain(now_ns):
        core.on_target(msg, min(max(msg.stamp_ns, since_ns), now_ns))
