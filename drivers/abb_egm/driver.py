"""The EGM driver: the project's one lifecycle around the endpoint, the streamer and the codec.

Lifecycle (``hilmsg.lifecycle``):

* ``configure()`` binds the UDP socket and starts the endpoint thread. From the
  robot's first datagram on, every datagram is answered; while INACTIVE the
  answer holds the measured position with zero speed (so the robot neither
  moves nor raises a comm timeout).
* ``activate()`` lets fresh targets through, after a ramp in.
* ``deactivate()`` ramps the commanded velocity down to zero and holds; it
  waits (bounded) for the hold, is idempotent and never raises.
* ``close()`` deactivates, stops the thread and releases the socket.

Before its first valid target the driver holds the measured position. On a
missed deadline of the application (targets stale for ``stale_after_s``), a
hold request or a refused target it brings the commanded motion to rest
within each axis's acceleration limit (the stop distance ``v²/2a`` beyond the
last command, no more) and then holds that rest position with zero speed; it
never waits for the application (``streamer.py``: RAMP_OUT). Targets arrive through
:meth:`EgmDriver.submit` from any thread (the bus subscription's): it only
stores the newest and wakes the endpoint thread, which checks it against the
limits and the targets before it and encodes it at once, between datagrams.

Threads: the endpoint (``rt_priority``, SCHED_FIFO if allowed), the feedback
dispatcher (one below), and the caller's (``hilgw driver egm``: the health thread two
below, the bus's threads three below). Everything that may hold the
interpreter lock while the endpoint waits for it runs at real-time priority
too, so an ordinary process preempting it cannot delay a reply.

Feedback (:class:`~hilmsg.robot.RobotFeedback`) is kept as the newest value and
handed to ``on_feedback`` on a separate dispatcher thread (newest first, older
ones dropped and counted), so a slow consumer never delays a reply; or, with
``feedback_inline`` (the bus node: a Zenoh put, which drops rather than waits),
on the endpoint thread itself right after the reply has left, which saves the
dispatcher's wake-up every cycle.

Feedback rate: while the driver streams, ramps or stops, at most one per
``stream_feedback_period_s`` (8 ms: every other datagram at 250 Hz; the loop's
phase lock averages the ages it reports, the head's attitude interpolates the
joints between two feedbacks at their stamps, the recording takes them all; 0:
every datagram's). While it holds, at most one per ``hold_feedback_period_s``
(50 Hz). Either way at once whenever the phase, the hold reason, the session or
a robot state changes.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import os
import statistics
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

from drivers.abb_egm.codec import EgmCodec, Pose, RobotDatagram
from drivers.abb_egm.endpoint import EgmEndpoint
from drivers.abb_egm.limits import JointLimits, PoseLimits
from drivers.abb_egm.schema import Profile
from drivers.abb_egm.session import Arrival, LinkState
from drivers.abb_egm.streamer import (
    Command,
    JointStreamer,
    Phase,
    PoseStreamer,
    QuickPlan,
    Setpoint,
    StreamerConfig,
)
from hilmsg.errors import ConfigError, DecodeError
from hilmsg.health import DeviceHealth, HealthState
from hilmsg.lifecycle import LifecycleState
from hilmsg.loop import HOLD_TIMEOUT_S
from hilmsg.robot import (
    MciState,
    MotorState,
    RobotFeedback,
    RobotJointTarget,
    RobotPoseTarget,
    Verdict,
)

log = logging.getLogger("hilgw.egm")


@dataclass(frozen=True)
class EgmDriverConfig:
    """Everything the driver needs; the cell configuration builds one."""

    bind_host: str = "127.0.0.1"
    port: int = 6510  # ABB's manual uses 6510 (6511/6512 are common too)
    controller_host: str = "127.0.0.1"  # the only accepted source address
    controller_port: int = 0  # 0: any source port of controller_host
    mode: Literal["joint", "pose"] = "joint"
    has_track: bool = True  # the track travels as externalJoints[0] (mm on the wire)
    # This session carries the track alone (its own mechanical unit in its own motion task,
    # as a real IRC5 guides a track: docs/egm/README.md, section 7): externalJoints[0] in mm
    # both ways, no robot joints. The robot's session then runs with has_track False, and
    # :class:`drivers.abb_egm.pair.EgmPair` keeps the two in lockstep.
    track_only: bool = False
    robotware: Literal["auto", "6.08", "6.10", "7.16"] = "auto"
    sample_rate: int = 1  # the controller's \\SampleRate in units of 4 ms
    joint_limits: JointLimits = field(default_factory=JointLimits)
    pose_limits: PoseLimits = field(default_factory=PoseLimits)
    stale_after_s: float = 0.02
    ramp_s: float = 0.5
    speed_feedforward: bool = True
    guard_slack: float = 2.0
    max_datagram_bytes: int = 4096
    reorder_window: int = 32
    session_gap_s: float = 0.2
    offline_after_s: float = 0.5
    reply_deadline_s: float = 0.001
    health_period_s: float = 0.5
    # While the driver holds (nothing streamed), feedback at most this often, and at once on
    # any change of phase, hold reason, session or robot state; 0: one per datagram.
    # At 0.02 (50 Hz) it stays well inside the loop's 0.1 s staleness check before arming.
    hold_feedback_period_s: float = 0.02
    # While it streams, ramps or stops, feedback at most this often (and at once on any such
    # change); 0: one per datagram. 8 ms (125 Hz, every other datagram at 250 Hz) serves the
    # loop (its phase lock averages 50 ages; its head attitude interpolates the joints between
    # two feedbacks at their datagrams' arrival stamps) and the recorder; a recording that
    # wants every datagram sets 0.
    stream_feedback_period_s: float = 0.008
    rt_priority: int = 0  # SCHED_FIFO priority of the endpoint thread (0: normal); helpers below
    # Busy-wait this long either side of the next expected datagram (0: sleep in poll). Cuts
    # the thread's wake-up from the reply latency for up to 2 × spin_s of CPU per cycle.
    spin_s: float = 0.0
    # Freeze what exists after start-up and run the cyclic collector only on the endpoint
    # thread's own schedule (young generations, every health_period_s, after a reply),
    # not whenever allocations trip it (runtime.md: gc.freeze + gc.disable while armed).
    # Process-wide: for the driver's own process (the CLI sets it).
    gc_freeze: bool = False
    # The interpreter's thread switch interval while the driver runs (CPython's 5 ms would
    # let any busy Python thread delay a reply by 5 ms). None leaves it alone.
    switch_interval_s: float | None = 0.0005

    def __post_init__(self) -> None:
        if self.mode not in ("joint", "pose"):
            raise ConfigError(f"mode {self.mode!r}: 'joint' or 'pose'")
        if self.track_only and (self.mode != "joint" or not self.has_track):
            raise ConfigError("a track-only EGM session is a joint-mode session with a track")
        if self.robotware not in ("auto", "6.08", "6.10", "7.16"):
            raise ConfigError(f"robotware {self.robotware!r}: auto, 6.08, 6.10 or 7.16")
        if not 1 <= self.sample_rate <= 100:
            raise ConfigError(f"sample_rate {self.sample_rate}: 1..100 (× 4 ms)")
        if self.offline_after_s <= 0 or self.health_period_s <= 0:
            raise ConfigError("offline_after_s and health_period_s must be > 0")
        if not 0.0 <= self.hold_feedback_period_s <= 0.02:
            raise ConfigError(
                f"hold_feedback_period_s {self.hold_feedback_period_s}: 0 .. 0.02 (50 Hz at least)"
            )
        if not 0.0 <= self.stream_feedback_period_s <= 0.01:
            raise ConfigError(
                f"stream_feedback_period_s {self.stream_feedback_period_s}: 0 .. 0.01 "
                "(100 Hz at least)"
            )

    @property
    def cycle_s(self) -> float:
        return 0.004 * self.sample_rate

    def streamer_config(self) -> StreamerConfig:
        return StreamerConfig(
            cycle_s=self.cycle_s,
            stale_after_s=max(self.stale_after_s, self.cycle_s),
            hold_stale_after_s=max(HOLD_TIMEOUT_S, self.stale_after_s, self.cycle_s),
            # A fresh target is advanced along its feed-forward for as long as it counts fresh.
            extrapolate_s=max(self.stale_after_s, self.cycle_s),
            ramp_s=self.ramp_s,
            speed_feedforward=self.speed_feedforward,
            guard_slack=self.guard_slack,
        )


@dataclass(frozen=True, slots=True)
class LinkStats:
    """A snapshot of the link, taken on the endpoint thread."""

    stamp_ns: int
    session: int
    motion: int
    rx_valid: int
    rx_bad: int
    rx_foreign: int
    bad_reasons: dict[str, int]
    tx_count: int
    lost: int
    duplicates: int
    reordered: int
    loss_ratio: float
    period_us_median: float
    jitter_us_p99: float
    rate_hz: float
    reply_us_median: float
    reply_us_p99: float
    late_replies: int
    stale_skipped: int
    backlog_max: int
    unknown_field_datagrams: int
    old_force_datagrams: int
    largest_datagram: int
    refused_targets: int
    guard_trips: int
    stale_holds: int
    last_refusal: str
    feedback_dropped: int
    target_decode_errors: int


class _Prepared(NamedTuple):
    """The reply to the next datagram, decided and encoded ahead of it (joint mode)."""

    expected_ns: int  # the instant it is for: the datagram's expected arrival
    target: Setpoint | None  # the newest target it was decided with (by identity)
    enabled: bool
    plan: QuickPlan
    body: bytes  # everything but the header


# A prepared reply is sent only to a datagram this close to its expected arrival; one
# further off is decided at its arrival, as before.
PREPARED_TOLERANCE_S = 0.0005


class EgmDriver:
    """ABB EGM sensor-side driver for one robot controller (joint or pose mode)."""

    def __init__(
        self,
        config: EgmDriverConfig | None = None,
        on_feedback: Callable[[RobotFeedback], None] | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        feedback_inline: bool = False,
    ) -> None:
        """``feedback_inline``: call ``on_feedback`` on the endpoint thread right after each
        reply (it must never block: a Zenoh put) instead of on a dispatcher thread."""
        self.config = cfg = config or EgmDriverConfig()
        self.clock = clock
        self._target: Setpoint | None = None  # the newest checked target
        self._offered: tuple[RobotJointTarget | RobotPoseTarget | bytes, int] | None = None
        self._ingested: tuple[RobotJointTarget | RobotPoseTarget | bytes, int] | None = None
        self.target_decode_errors = 0
        self._submit_lock = threading.Lock()
        self._submit_codec = EgmCodec(linear_external=(True,) if cfg.has_track else ())
        self._hold_body: tuple[tuple[float, ...], bytes] | None = None
        # A target's own encoding is streamed only when the command is the target unchanged:
        # never with speed feed-forward, which advances every target by its age.
        scfg = cfg.streamer_config()
        self._preencode = cfg.mode == "joint" and (
            not cfg.speed_feedforward or scfg.extrapolate_s <= 0.0
        )
        self._on_feedback = on_feedback
        self._feedback_inline = feedback_inline and on_feedback is not None
        self._prepared: _Prepared | None = None
        self._prepared_tol_ns = int(PREPARED_TOLERANCE_S * 1e9)
        self._stale_ns = int(cfg.streamer_config().stale_after_s * 1e9)  # as the streamer's
        self.prepared_replies = 0  # datagrams answered with the reply decided ahead
        self._hold_fb_ns = int(cfg.hold_feedback_period_s * 1e9)
        # Half a robot cycle early: the datagram nearest the period's end publishes.
        self._hold_fb_due_ns = max(0, self._hold_fb_ns - int(cfg.cycle_s * 0.5e9))
        self._stream_fb_ns = int(cfg.stream_feedback_period_s * 1e9)
        self._stream_fb_due_ns = max(0, self._stream_fb_ns - int(cfg.cycle_s * 0.5e9))
        self._last_fb_ns = -(2**62)
        self._fb_state: tuple[object, ...] = ()
        self.feedback_skipped = 0  # datagrams answered while holding without a feedback
        self.feedback_errors = 0  # inline on_feedback calls that raised
        self._fb_error_logged_ns = -(2**62)
        profile = None if cfg.robotware == "auto" else Profile(cfg.robotware)
        self.codec = EgmCodec(
            linear_external=(True,) if cfg.has_track else (),
            max_datagram_bytes=cfg.max_datagram_bytes,
            robot_profile=profile,
            fast_pose=cfg.mode == "pose",
        )
        self.link = LinkState(cfg.reorder_window, cfg.session_gap_s)
        self.streamer: JointStreamer | PoseStreamer
        if cfg.mode == "joint":
            self.streamer = JointStreamer(cfg.joint_limits, cfg.streamer_config())
        else:
            self.streamer = PoseStreamer(cfg.pose_limits, cfg.joint_limits, cfg.streamer_config())
        jl = cfg.joint_limits
        self._fixed_track = 0.5 * (jl.track_min_m + jl.track_max_m)  # stands in without a track
        # A track-only session's streamer keeps the six joints at mid range (never sent).
        self._fixed_q = tuple(
            0.5 * (a + b) for a, b in zip(jl.lower_rad, jl.upper_rad, strict=True)
        )
        # Set by an EgmPair: why the partner session cannot stream now ("" if it can); this
        # session then holds too (ramps out and holds), and both ramp in together.
        self.pair_gate: Callable[[], str] | None = None
        self._gate_reason = ""
        # Set by an EgmPair on the robot's session: the track session's newest
        # (track_m, track_planned_m, track_sent_m, streaming, hold_reason), merged into
        # each RobotFeedback. A track-only session keeps it in ``track_state``.
        self.track_source: Callable[[], tuple[float, float, float, bool, str] | None] | None = None
        self.track_state: tuple[float, float, float, bool, str] | None = None
        self.endpoint = EgmEndpoint(
            self,
            self.codec,
            self.link,
            bind_host=cfg.bind_host,
            port=cfg.port,
            controller_host=cfg.controller_host,
            controller_port=cfg.controller_port,
            reply_deadline_s=cfg.reply_deadline_s,
            rt_priority=cfg.rt_priority,
            cycle_s=cfg.cycle_s,
            spin_s=cfg.spin_s,
            clock=clock,
        )
        self._state = LifecycleState.UNCONFIGURED
        self._enabled = False
        self._held = threading.Event()
        self._cmd: Command | None = None
        self._cmd_target: Setpoint | None = None  # the newest target when _cmd was decided
        self._seq = 0
        self._feedback: RobotFeedback | None = None
        self._feedback_event = threading.Event()
        self._feedback_made = 0
        self._feedback_delivered = 0
        self._dispatcher: threading.Thread | None = None
        self._stop = threading.Event()
        self._verdict: tuple[int, HealthState, str] | None = None  # of the last tick
        self._health_seq = 0
        self._next_health_ns = 0
        self._prev_counts = (0, 0, 0, 0)  # bad, refused, late replies, lost: for "recent" checks
        self._old_switch_interval: float | None = None
        self._gc_was_enabled = False

    # --- lifecycle ---------------------------------------------------------------------------
    @property
    def state(self) -> LifecycleState:
        if self._state in (LifecycleState.INACTIVE, LifecycleState.ACTIVE) and (
            self.endpoint.error is not None
        ):
            return LifecycleState.ERROR
        return self._state

    @property
    def error(self) -> BaseException | None:
        """Why the endpoint thread failed (None while it runs or before it starts)."""
        return self.endpoint.error

    def configure(self) -> None:
        if self._state is not LifecycleState.UNCONFIGURED:
            raise ConfigError(f"configure() in state {self._state.name}")
        if self.config.switch_interval_s is not None:
            self._old_switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(min(self._old_switch_interval, self.config.switch_interval_s))
        self.endpoint.open()
        if self.config.gc_freeze:
            self._gc_was_enabled = gc.isenabled()
            gc.collect()
            gc.freeze()
            gc.disable()
        self._stop.clear()
        if self._on_feedback is not None and not self._feedback_inline:
            self._dispatcher = threading.Thread(
                target=self._dispatch, name="egm-feedback", daemon=True
            )
            self._dispatcher.start()
        self.endpoint.start()
        self._state = LifecycleState.INACTIVE
        host, port = self.endpoint.address
        log.info("EGM driver listening on udp %s:%d (%s mode)", host, port, self.config.mode)

    def activate(self) -> None:
        if self._state is not LifecycleState.INACTIVE:
            raise ConfigError(f"activate() in state {self._state.name}")
        self._enabled = True
        self._state = LifecycleState.ACTIVE

    def deactivate(self, timeout_s: float | None = None) -> None:
        """Ramp down and hold. Waits for the hold (bounded); idempotent; never raises."""
        try:
            was_enabled = self._enabled
            self._enabled = False
            if self._state in (LifecycleState.ACTIVE, LifecycleState.ERROR):
                self._state = LifecycleState.INACTIVE
            if not was_enabled or not self.endpoint.running:
                return
            self._held.clear()
            wait = timeout_s if timeout_s is not None else self.config.ramp_s + 2.0
            deadline = time.monotonic() + wait
            # The ramp down advances with the robot's datagrams: wait while they come.
            while not self._held.wait(0.02):
                if not self.connected:
                    break
                if time.monotonic() > deadline:
                    log.warning("EGM deactivate: no hold confirmed within %.2f s", wait)
                    break
        except Exception:  # never raises
            log.exception("EGM deactivate")

    def close(self) -> None:
        if self._state is LifecycleState.CLOSED:
            return
        self.deactivate()
        self._stop.set()
        self._feedback_event.set()
        self.endpoint.stop()
        if self._dispatcher is not None:
            self._dispatcher.join(2.0)
            self._dispatcher = None
        if self._old_switch_interval is not None:
            sys.setswitchinterval(self._old_switch_interval)
            self._old_switch_interval = None
        if self._gc_was_enabled:
            gc.unfreeze()
            gc.enable()
            self._gc_was_enabled = False
        self._state = LifecycleState.CLOSED

    def __enter__(self) -> EgmDriver:
        if self._state is LifecycleState.UNCONFIGURED:
            self.configure()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # --- application API ---------------------------------------------------------------------
    @property
    def address(self) -> tuple[str, int]:
        """The bound UDP address (the port the controller's UdpUc device must name)."""
        return self.endpoint.address

    def submit(
        self,
        target: RobotJointTarget | RobotPoseTarget,
        rx_ns: int | None = None,
        *,
        notify: bool = True,
    ) -> None:
        """Offer the loop's newest target. Any thread; never blocks.

        ``rx_ns`` is its arrival time on the driver's clock (default: now). The
        endpoint thread checks it against the limits and the targets before it
        and encodes it as soon as it wakes, right after answering any datagram
        already queued (so no check ever runs on a thread of lower priority
        that could hold the interpreter while preempted, and none delays a
        reply); only the newest offer counts. A target of the other mode is
        ignored. ``notify=False``: the endpoint thread is woken by another session's
        offer (a pair on one thread).
        """
        self._offer((target, self.clock() if rx_ns is None else rx_ns), notify)

    def submit_raw(self, _key: str, payload: bytes, rx_ns: int, *, notify: bool = True) -> None:
        """:meth:`submit` for an encoded target (``Bus.subscribe_raw``'s callback).

        Even the decoding happens on the endpoint thread: the bus's thread holds
        the interpreter for a store and a wake-up only.
        """
        self._offer((payload, rx_ns), notify)

    def _offer(
        self, offer: tuple[RobotJointTarget | RobotPoseTarget | bytes, int], notify: bool = True
    ) -> None:
        self._offered = offer
        if self.endpoint.running:
            if notify:
                self.endpoint.notify()  # checked on the endpoint's (real-time) thread, at once
        else:
            self._ingest()

    def wake(self) -> None:
        self._ingest()

    def _ingest(self) -> None:
        """Check (and, in joint mode, encode) the newest offered target; endpoint thread."""
        offered = self._offered
        if offered is None or offered is self._ingested:
            return
        with self._submit_lock:
            self._ingested = offered
            target, rx_ns = offered
            if isinstance(target, bytes):
                cls = RobotJointTarget if self.config.mode == "joint" else RobotPoseTarget
                try:
                    target = cls.decode(target)
                except DecodeError as exc:
                    self.target_decode_errors += 1
                    log.debug("EGM: undecodable target: %s", exc)
                    return
            sp = self._to_setpoint(target, rx_ns)
            if sp is None:
                return
            sp = self.streamer.check(sp)
            if not sp.refusal and not sp.hold and self._preencode:
                # Encoded now, off the reply path: streamed as is, only a header is added.
                sp = sp._replace(wire=self._joint_body(self._submit_codec, sp.x, sp.xd))
            self._target = sp
        if self.endpoint.running:
            self.prepare()

    @property
    def feedback(self) -> RobotFeedback | None:
        """The newest feedback, or None before the first valid robot datagram."""
        return self._feedback

    @property
    def connected(self) -> bool:
        last = self.link.last_rx_ns
        return last is not None and self.clock() - last < self.config.offline_after_s * 1e9

    @property
    def phase(self) -> Phase:
        return self.streamer.phase

    # --- endpoint handler (endpoint thread) ----------------------------------------------------
    def prepare(self) -> None:
        """Decide and encode the reply to the next datagram now, for its expected arrival.

        Joint mode, steady cycles only (what :meth:`reply_quick` answers from the target
        alone): the streamer's :meth:`~drivers.abb_egm.streamer.JointStreamer.plan_quick`
        with the very checks it makes at arrival (limits, speed and acceleration of the
        reference, the guard), for the instant the datagram is expected. Made after each
        new target and after each reply; :meth:`reply_prepared` sends it only if nothing
        it was decided from has changed by then.
        """
        self._prepared = None
        last = self.link.last_rx_ns
        if self.config.mode != "joint" or last is None:
            return
        expected = last + self.endpoint.cycle_ns
        target, enabled = self._target, self._enabled_now()
        plan = self.streamer.plan_quick(expected, target, enabled, 1)
        if plan is None:
            return
        cmd = plan.cmd
        if cmd.phase is Phase.HOLD:
            body = self._hold_encoded(cmd)
        else:
            body = self._joint_body(self.codec, cmd.x, cmd.xd)
        self._prepared = _Prepared(expected, target, enabled, plan, body)

    def reply_prepared(self, seqno: int, mci: MciState, rx_ns: int) -> bytes | None:
        """The prepared reply, if this datagram is the steady one it was decided for: the
        next seqno of the session, no motion start, within ``PREPARED_TOLERANCE_S`` of the
        expected instant, and the target, the activation and the streamer unchanged since;
        with the staleness of the target judged at this arrival. None: decide as before.
        """
        prep = self._prepared
        if (
            prep is None
            or prep.target is not self._target
            or prep.enabled != self._enabled_now()
            or prep.plan.generation != self.streamer.generation
            or abs(rx_ns - prep.expected_ns) > self._prepared_tol_ns
            or not self.link.steady(seqno, mci)
        ):
            return None
        cmd = prep.plan.cmd
        if cmd.phase is Phase.STREAM:
            cur = prep.plan.current
            if cur is None or rx_ns - cur.rx_ns > self._stale_ns:
                return None  # stale by now: decided at arrival (a stop)
        elif prep.enabled and self.streamer.why(rx_ns, prep.plan) != cmd.reason:
            return None  # would ramp in now, or holds for another reason: decided at arrival
        return self.link.sensor_header(rx_ns) + prep.body

    def commit_prepared(self, arrival: Arrival, rx_ns: int) -> None:
        """The prepared reply went out for this (steady) datagram: the streamer's state."""
        prep = self._prepared
        assert prep is not None
        self._prepared = None
        self.streamer.apply(prep.plan)
        self._cmd = self._gated(prep.plan.cmd)
        self._cmd_target = prep.target
        self.prepared_replies += 1

    def reply_quick(self, arrival: Arrival, rx_ns: int) -> bytes | None:
        if arrival.kind == "session" or arrival.motion_start:
            return None  # the streamer restarts from the measured position
        target = self._target
        cmd = self.streamer.quick(rx_ns, target, self._enabled_now(), arrival.cycles)
        if cmd is None:
            return None
        cmd = self._gated(cmd)
        self._cmd = cmd
        self._cmd_target = target
        if (
            target is not None
            and target.wire is not None
            and cmd.x is target.x
            and (cmd.xd is target.xd or not self.config.speed_feedforward)
        ):
            link = self.link
            return self.codec.sensor_header(link.next_seqno(), link.tm_ms(rx_ns)) + target.wire
        return self._encode(cmd, rx_ns)

    def reply(self, dg: RobotDatagram, arrival: Arrival, rx_ns: int) -> bytes | None:
        measured = self._measured(dg)
        if arrival.kind == "session" or arrival.motion_start:
            self.streamer.reset(measured, rx_ns)
        target = self._target
        cmd = self.streamer.step(rx_ns, measured, target, self._enabled_now(), arrival.cycles)
        cmd = self._gated(cmd)
        self._cmd = cmd
        self._cmd_target = target
        return self._encode(cmd, rx_ns)

    def _joint_body(
        self, codec: EgmCodec, x: tuple[float, ...], xd: tuple[float, ...] | None
    ) -> bytes:
        """The EgmSensor body (all but the header) commanding ``x`` with speeds ``xd``."""
        track = self.config.has_track
        if not self.config.speed_feedforward:
            xd = None
        elif xd is None:
            xd = (0.0,) * 7
        if self.config.track_only:  # the track's own session: externalJoints only
            return codec.encode_sensor_joints_body(
                (), x[6:7], None, xd[6:7] if xd is not None else None
            )
        return codec.encode_sensor_joints_body(
            x[:6],
            x[6:7] if track else (),
            xd[:6] if xd is not None else None,
            xd[6:7] if (xd is not None and track) else None,
        )

    def _hold_encoded(self, cmd: Command) -> bytes:
        """The body of a HOLD command (joint mode), encoded once per hold position."""
        x = cmd.x
        if self._hold_body is None or self._hold_body[0] is not x:
            self._hold_body = (x, self._joint_body(self.codec, x, cmd.xd))
        return self._hold_body[1]

    def _encode(self, cmd: Command, rx_ns: int) -> bytes:
        link = self.link
        seqno = link.next_seqno()
        tm = link.tm_ms(rx_ns)
        x, xd = cmd.x, cmd.xd
        track = self.config.has_track
        if self.config.mode == "joint":
            head = self.codec.sensor_header(seqno, tm)
            if cmd.phase is Phase.HOLD:
                return head + self._hold_encoded(cmd)
            return head + self._joint_body(self.codec, x, xd)
        pose = Pose((x[0], x[1], x[2]), (x[3], x[4], x[5], x[6]))
        return self.codec.encode_sensor_pose(
            seqno,
            tm,
            pose,
            x[7:8] if track else (),
            xd[:6] if xd is not None else None,
            xd[6:7] if (xd is not None and track) else None,
        )

    def after_reply(self, dg: RobotDatagram, rx_ns: int, tx_ns: int) -> None:
        self._measured(dg)  # a quick reply went out before this check: refuse the datagram now
        cmd = self._cmd
        assert cmd is not None
        held = cmd.phase is Phase.HOLD
        if held is not self._held.is_set():  # only on a change: deactivate() waits on it
            if held:
                self._held.set()
            else:
                self._held.clear()
        if self.config.track_only:
            fb, pl = dg.feedback, dg.planned
            assert fb is not None and fb.external  # checked by _measured
            self.track_state = (
                fb.external[0],
                pl.external[0] if pl is not None and pl.external else 0.0,
                cmd.x[6],
                cmd.phase in (Phase.RAMP_IN, Phase.STREAM) and dg.mci is MciState.RUNNING,
                cmd.reason,
            )
        elif self._feedback_due(dg, cmd, rx_ns):
            self._publish_feedback(dg, cmd, rx_ns, tx_ns)
        else:
            self.feedback_skipped += 1
        if rx_ns >= self._next_health_ns:
            self._tick(rx_ns)
        # The next reply, unless a target is due first (it prepares it, with itself).
        target = self._target
        if target is None or rx_ns - target.rx_ns > 2 * self.endpoint.cycle_ns:
            self.prepare()

    def idle(self, now_ns: int) -> None:
        if now_ns >= self._next_health_ns:
            self._tick(now_ns)

    # --- internals -----------------------------------------------------------------------------
    def _enabled_now(self) -> bool:
        """Activated, and (in a pair) the partner session fit to stream (judged on this
        session's newest datagram)."""
        if not self._enabled:
            return False
        gate = self.pair_gate
        if gate is None:
            return True
        self._gate_reason = gate()
        return not self._gate_reason

    def _gated(self, cmd: Command) -> Command:
        """A hold the pair's gate caused says so (the streamer says only "inactive")."""
        if self._enabled and self._gate_reason and cmd.reason == "inactive":
            return cmd._replace(reason=self._gate_reason)
        return cmd

    def _measured(self, dg: RobotDatagram) -> tuple[float, ...]:
        fb = dg.feedback
        if fb is None:
            raise DecodeError("EgmRobot without feedBack")
        if self.config.has_track:
            if not fb.external:
                raise DecodeError("feedBack without externalJoints: the track is not reported")
            track = fb.external[0]
        else:
            track = self._fixed_track
        if self.config.track_only:
            return (*self._fixed_q, track)
        if self.config.mode == "joint":
            q = fb.joints_rad
            if q is None or len(q) != 6:
                n = 0 if q is None else len(q)
                raise DecodeError(f"feedBack.joints has {n} values, expected 6")
            return (*q, track)
        pose = fb.pose
        if pose is None or pose.quat is None:
            raise DecodeError("pose mode: feedBack.cartesian without orientation")
        return (*pose.p_m, *pose.quat, track)

    def _to_setpoint(self, t: RobotJointTarget | RobotPoseTarget, rx_ns: int) -> Setpoint | None:
        track = t.track_m if self.config.has_track else self._fixed_track
        if isinstance(t, RobotJointTarget):
            if self.config.mode != "joint":
                return None
            speed = t.track_speed_mps if self.config.has_track else 0.0
            only = self.config.track_only
            return Setpoint(
                (*(self._fixed_q if only else t.q_rad), track),
                (*((0.0,) * 6 if only else t.qd_rad_s), speed),
                t.stamp_ns,
                rx_ns,
                t.seq,
                t.hold,
                t.verdict is not Verdict.UNREACHABLE,
            )
        if self.config.mode != "pose":
            return None
        return Setpoint((*t.p_RH_m, *t.q_RH, track), None, t.stamp_ns, rx_ns, t.seq, t.hold)

    def _feedback_due(self, dg: RobotDatagram, cmd: Command, rx_ns: int) -> bool:
        """One feedback per period (holding: ``hold_feedback_period_s``; streaming, ramping or
        stopping: ``stream_feedback_period_s``; 0: every datagram's), and at once on a change
        of what a consumer acts on (phase, hold reason, session, robot states)."""
        state = (
            cmd.phase,
            cmd.reason,
            self.link.session,
            dg.motor,
            dg.mci,
            dg.rapid,
            bool(dg.convergence_met),
        )
        if state != self._fb_state:
            self._fb_state = state
            return True
        if cmd.phase is Phase.HOLD:
            period, due = self._hold_fb_ns, self._hold_fb_due_ns
        else:
            period, due = self._stream_fb_ns, self._stream_fb_due_ns
        return not period or rx_ns - self._last_fb_ns >= due

    def _target_age_us(self, cmd: Command, rx_ns: int) -> float:
        """How long the target this reply streams had been at the driver (0: none)."""
        t = self._cmd_target
        if t is None or cmd.phase not in (Phase.STREAM, Phase.RAMP_IN) or t.rx_ns > rx_ns:
            return 0.0
        return (rx_ns - t.rx_ns) / 1e3

    def _publish_feedback(self, dg: RobotDatagram, cmd: Command, rx_ns: int, tx_ns: int) -> None:
        fb = dg.feedback
        pl = dg.planned
        assert fb is not None
        zero6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        q = fb.joints_rad if fb.joints_rad is not None and len(fb.joints_rad) == 6 else None
        qp = pl.joints_rad if pl is not None and pl.joints_rad and len(pl.joints_rad) == 6 else None
        pose = fb.pose
        x = cmd.x
        if self.config.mode == "joint":
            q_sent = (x[0], x[1], x[2], x[3], x[4], x[5])
            track_sent = x[6]
        else:
            q_sent = zero6
            track_sent = x[7]
        track_m = fb.external[0] if fb.external else 0.0
        track_planned = pl.external[0] if pl is not None and pl.external else 0.0
        track_sent = track_sent if self.config.has_track else 0.0
        streaming = cmd.phase in (Phase.RAMP_IN, Phase.STREAM) and dg.mci is MciState.RUNNING
        reason = cmd.reason
        if self.track_source is not None:  # the track's own session, merged
            ts = self.track_source()
            if ts is None:
                track_m = track_planned = track_sent = 0.0
                streaming = False
                reason = reason or "track session: no datagram yet"
            else:
                track_m, track_planned, track_sent, t_streaming, t_reason = ts
                streaming = streaming and t_streaming
                if not reason and t_reason:
                    reason = f"track session: {t_reason}"
        self._seq += 1
        age_us = self._target_age_us(cmd, rx_ns)
        carried = self._cmd_target if age_us else None
        feedback = RobotFeedback(
            stamp_ns=rx_ns,
            seq=self._seq,
            robot_seqno=dg.seqno,
            robot_tm_ms=dg.tm_ms,
            session=self.link.session,
            q_rad=q if q is not None else zero6,
            track_m=track_m,
            q_planned_rad=qp if qp is not None else zero6,
            track_planned_m=track_planned,
            p_RF_m=pose.p_m if pose is not None else (0.0, 0.0, 0.0),
            q_RF=pose.quat if pose is not None and pose.quat else (1.0, 0.0, 0.0, 0.0),
            motor=dg.motor,
            mci=dg.mci,
            rapid=dg.rapid,
            convergence_met=bool(dg.convergence_met),
            utilization_pct=dg.utilization_pct,
            streaming=streaming,
            q_sent_rad=q_sent,
            track_sent_m=track_sent,
            hold_reason=reason,
            period_us=self.link.last_period_ns / 1e3,
            reply_us=(tx_ns - rx_ns) / 1e3,
            target_age_us=age_us,
            target_stamp_ns=carried.stamp_ns if carried is not None else 0,
        )
        self._feedback = feedback
        self._last_fb_ns = rx_ns
        self._feedback_made += 1
        if self._dispatcher is not None:
            self._feedback_event.set()
        elif self._feedback_inline:
            assert self._on_feedback is not None
            self._feedback_delivered += 1
            try:
                self._on_feedback(feedback)
            except Exception:
                self.feedback_errors += 1
                if rx_ns - self._fb_error_logged_ns >= 1_000_000_000:  # at most once a second
                    self._fb_error_logged_ns = rx_ns
                    log.exception(
                        "EGM on_feedback raised (%d so far); feedback continues",
                        self.feedback_errors,
                    )

    def _dispatch(self) -> None:
        # Just below the endpoint: never preempted by ordinary processes while it holds the
        # interpreter lock the endpoint may be waiting for.
        if self.config.rt_priority > 1:
            with contextlib.suppress(OSError, AttributeError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.config.rt_priority - 1))
        delivered: RobotFeedback | None = None
        while not self._stop.is_set():
            self._feedback_event.wait(0.2)
            self._feedback_event.clear()
            fb = self._feedback
            if fb is None or fb is delivered or self._on_feedback is None:
                continue
            delivered = fb
            self._feedback_delivered += 1
            try:
                self._on_feedback(fb)
            except Exception:
                log.exception("EGM on_feedback callback raised; feedback continues")

    def _tick(self, now_ns: int) -> None:
        """Every ``health_period_s`` on the endpoint thread, after a reply: counts only.

        The health verdict needs the counters' change since the last tick; the
        statistics that sort (rates, percentiles) are computed by whoever reads
        them (:meth:`stats`, :meth:`health`), off this thread.
        """
        self._next_health_ns = now_ns + int(self.config.health_period_s * 1e9)
        if self.config.gc_freeze:
            gc.collect(0)
        link = self.link
        st = self.streamer
        counts = (
            link.bad + link.foreign,
            st.refused + st.guard_trips,
            self.endpoint.late_replies,
            link.total("lost"),
        )
        deltas = [a - b for a, b in zip(counts, self._prev_counts, strict=True)]
        d_bad, d_refused, d_late, d_lost = deltas
        self._prev_counts = counts
        self._verdict = (now_ns, *self._judge(now_ns, d_bad, d_refused, d_late, d_lost))

    def stats(self) -> LinkStats | None:
        """A snapshot of the link, computed now (None before the first robot datagram).

        Safe from any thread: it reads counters and takes sorted copies of the
        sample windows (single C calls under the interpreter lock).
        """
        link = self.link
        if link.last_rx_ns is None:
            return None
        ep = self.endpoint
        st = self.streamer
        period = link.period
        replies = sorted(ep.reply_ns)

        def pct(values: list[int], q: float) -> float:
            if not values:
                return math.nan
            i = min(len(values) - 1, max(0, math.ceil(q * len(values)) - 1))
            return values[i] / 1e3

        return LinkStats(
            stamp_ns=self.clock(),
            session=link.session,
            motion=link.motion,
            rx_valid=link.rx_valid,
            rx_bad=link.bad,
            rx_foreign=link.foreign,
            bad_reasons=dict(link.bad_reasons),
            tx_count=ep.tx_count,
            lost=link.total("lost"),
            duplicates=link.total("duplicates"),
            reordered=link.total("reordered"),
            loss_ratio=link.loss_ratio,
            period_us_median=period.median_us,
            jitter_us_p99=period.jitter_us_p99,
            rate_hz=period.rate_hz,
            reply_us_median=statistics.median(replies) / 1e3 if replies else math.nan,
            reply_us_p99=pct(replies, 0.99),
            late_replies=ep.late_replies,
            stale_skipped=ep.stale_skipped,
            backlog_max=link.backlog_max,
            unknown_field_datagrams=link.unknown_field_datagrams,
            old_force_datagrams=link.old_force_datagrams,
            largest_datagram=link.largest_datagram,
            refused_targets=st.refused,
            guard_trips=st.guard_trips,
            stale_holds=st.stale_holds,
            last_refusal=st.last_refusal,
            feedback_dropped=max(0, self._feedback_made - self._feedback_delivered)
            if self._dispatcher is not None
            else 0,
            target_decode_errors=self.target_decode_errors,
        )

    def health(self) -> DeviceHealth:
        """The device's health: the verdict of the last tick, with the link's figures now."""
        now = self.clock()
        verdict = self._verdict
        if verdict is None:
            state, detail = HealthState.OFFLINE, "no datagram from the robot controller yet"
        else:
            _t, state, detail = verdict
            silent = self.link.last_rx_ns is None or not self.connected
            if silent and state is not HealthState.OFFLINE:  # the endpoint may not tick yet
                state, detail = HealthState.OFFLINE, "robot silent"
        link = self.link
        period = link.period
        jitter = period.jitter_us_p99
        self._health_seq += 1
        return DeviceHealth(
            stamp_ns=now,
            seq=self._health_seq,
            device="robot",
            state=state,
            detail=detail,
            rx_rate_hz=period.rate_hz if self.connected else 0.0,
            period_jitter_us_p99=0.0 if math.isnan(jitter) else jitter,
            loss_ratio=link.loss_ratio,
            rx_bad=link.bad + link.foreign,
            tx_count=self.endpoint.tx_count,
            rx_count=link.rx_valid,
        )

    def _judge(
        self, now_ns: int, d_bad: int, d_refused: int, d_late: int, d_lost: int
    ) -> tuple[HealthState, str]:
        link = self.link
        if link.last_rx_ns is None:
            return HealthState.OFFLINE, "no datagram from the robot controller yet"
        silent_s = (now_ns - link.last_rx_ns) * 1e-9
        if silent_s >= self.config.offline_after_s:
            return HealthState.OFFLINE, f"robot silent for {silent_s:.2f} s"
        if link.mci is MciState.ERROR:
            return HealthState.FAULT, "robot reports MCI ERROR"
        if link.motor is MotorState.OFF:
            return HealthState.FAULT, "motors off"
        if d_refused:
            return HealthState.FAULT, f"{d_refused} target(s) refused: {self.streamer.last_refusal}"
        problems = []
        if d_lost:
            problems.append(f"{d_lost} datagram(s) lost")
        if d_bad:
            problems.append(f"{d_bad} datagram(s) refused (malformed or foreign)")
        if d_late:
            problems.append(f"{d_late} reply(ies) later than the deadline")
        if self._enabled and link.mci is not MciState.RUNNING:
            problems.append(f"active but the robot's motion is {link.mci.name}")
        cmd = self._cmd
        if (
            self._enabled
            and self.streamer.phase is Phase.HOLD
            and not (cmd is not None and cmd.reason == "hold requested")  # as asked: fine
        ):
            problems.append(f"holding: {cmd.reason if cmd else 'no command yet'}")
        elif self._enabled and self.streamer.phase is Phase.RAMP_OUT:
            problems.append(f"stopping: {cmd.reason if cmd else 'no command yet'}")
        if problems:
            return HealthState.DEGRADED, "; ".join(problems)
        why = f" ({cmd.reason})" if cmd is not None and cmd.reason else ""
        return HealthState.OK, f"session {link.session}, {self.streamer.phase.name.lower()}{why}"
