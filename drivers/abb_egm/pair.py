"""Two EGM sessions, one motion: the robot (ROB_1 in its task) and the track in its own task.

A real IRC5 guides one mechanical unit per motion task (docs/egm/README.md, section 7): an
IRB 7600 on an IRBT 7004 track is two EGM sessions, each with its own UdpUc device, port,
seqno and timing. The robot's session carries A1..A6 (``feedBack.joints``, degrees), the
track's carries the track alone (``externalJoints[0]``, mm). :class:`EgmPair` answers both
with two :class:`~drivers.abb_egm.driver.EgmDriver` s (each its own socket, streamer and
every check of one driver; one endpoint thread answers both, ``EgmEndpoint.serve_with``) and
keeps them in lockstep:

* **one target, one stamp**: every target the loop sends goes to both sessions as the same
  message (the same ``stamp_ns`` and ``seq``); each streams its own axes of it, each
  checked against the limits (the robot's session holds the track at mid travel in its
  streamer, the track's session the joints at mid range: axes that are never sent);
* **a hold of both**: when either session stalls (none of its datagrams while the other
  had a target's staleness worth of them, ``stale_after_s`` / cycle), leaves
  RUNNING (its RAPID task or motion stopped) or refuses a target, the other holds too
  (ramps out within its limits and holds, with the partner's reason as its hold reason);
* **a ramp-in of both together**: neither streams until both sessions are RUNNING and fresh,
  and both ramp in from their holds at their next datagrams (within one robot cycle);
* **one feedback**: the robot's session publishes each :class:`~hilmsg.robot.RobotFeedback`
  with the track's measured, planned and sent positions from the track's newest datagram,
  ``streaming`` only while both stream;
* **one health**: the worse of the two, the track's problems prefixed ``track session:``.

Lifecycle as one driver: ``configure()`` opens both sockets, ``activate()`` enables both,
``deactivate()`` ramps both down, ``close()`` closes both.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

from drivers.abb_egm.driver import EgmDriver, EgmDriverConfig, LinkStats
from drivers.abb_egm.streamer import Phase
from hilmsg.errors import ConfigError
from hilmsg.health import DeviceHealth, HealthState
from hilmsg.lifecycle import LifecycleState
from hilmsg.robot import MciState, RobotFeedback, RobotJointTarget, RobotPoseTarget


def track_session_config(
    robot: EgmDriverConfig, port: int, controller_port: int = 0
) -> EgmDriverConfig:
    """The track session's configuration beside the robot's: the same controller, limits,
    staleness and ramps; its own port; the process-wide options (gc, switch interval) left to
    the robot's session."""
    return replace(
        robot,
        port=port,
        controller_port=controller_port,
        has_track=True,
        track_only=True,
        gc_freeze=False,
        switch_interval_s=None,
    )


class EgmPair:
    """The robot's and the track's EGM sessions as one driver (see the module docstring)."""

    def __init__(
        self,
        robot: EgmDriverConfig,
        track: EgmDriverConfig,
        on_feedback: Callable[[RobotFeedback], None] | None = None,
        feedback_inline: bool = False,
    ) -> None:
        if robot.has_track or robot.track_only:
            raise ConfigError("EgmPair: the robot's session carries no track (has_track False)")
        if not track.track_only or robot.mode != "joint":
            raise ConfigError("EgmPair: a joint-mode robot session and a track-only session")
        if (robot.bind_host, robot.port) == (track.bind_host, track.port) and robot.port != 0:
            raise ConfigError(f"EgmPair: both sessions on port {robot.port}: each needs its own")
        self.config = robot
        self.track_config = track
        self.robot = EgmDriver(robot, on_feedback=on_feedback, feedback_inline=feedback_inline)
        self.track = EgmDriver(track)
        # One thread answers both sessions (one wake-up for the two datagrams of a servo tick
        # and one for each target), unless either spins for its datagrams.
        self.one_thread = robot.spin_s == 0.0 and track.spin_s == 0.0
        if self.one_thread:
            self.robot.endpoint.serve_with(self.track.endpoint)
        # A partner is stalled once the other session has had a target's staleness worth
        # of datagrams (stale_after_s / cycle: 5 at 20 ms, 10 at 40 ms) since the partner's
        # last one. Counted in the other session's datagrams, not in time: a host stall that
        # holds both sessions' datagrams back (a shared 2-core host) is not a stall of one.
        stale = robot.streamer_config().stale_after_s
        self._stall_n = {
            "track": max(2, math.ceil(stale / robot.cycle_s)),
            "robot": max(2, math.ceil(stale / track.cycle_s)),
        }
        # name -> (the partner's datagram count seen, this session's count then)
        self._watch: dict[str, tuple[int, int]] = {}
        self.robot.pair_gate = lambda: self._unfit(self.track, "track", self.robot)
        self.track.pair_gate = lambda: self._unfit(self.robot, "robot", self.track)
        self.robot.track_source = lambda: self.track.track_state

    def _unfit(self, d: EgmDriver, name: str, me: EgmDriver) -> str:
        """Why session ``d`` cannot stream now ("" if it can), as session ``me`` sees it on
        its own datagram. A stable text: it is ``me``'s hold reason, and a changed reason
        publishes a feedback."""
        if not d._enabled:
            return f"{name} session: inactive"
        link = d.link
        if link.last_rx_ns is None:
            return f"{name} session: no datagram yet"
        seen, mine = link.rx_valid, me.link.rx_valid
        watch = self._watch.get(name)
        if watch is None or watch[0] != seen:
            self._watch[name] = watch = (seen, mine)
        n = self._stall_n[name]
        if mine - watch[1] > n:
            return f"{name} session silent (no datagram for {n} of the other's)"
        if link.mci is not MciState.RUNNING:
            return f"{name} session: motion {link.mci.name}"
        if d.state is LifecycleState.ERROR:
            return f"{name} session: endpoint failed"
        cmd = d._cmd
        if cmd is not None and cmd.reason.startswith(("refused", "guard")):
            return f"{name} session: {cmd.reason}"
        return ""

    # --- lifecycle -----------------------------------------------------------------------------
    @property
    def state(self) -> LifecycleState:
        a, b = self.robot.state, self.track.state
        if LifecycleState.ERROR in (a, b):
            return LifecycleState.ERROR
        return a

    @property
    def error(self) -> BaseException | None:
        return self.robot.endpoint.error or self.track.endpoint.error

    def configure(self) -> None:
        self.robot.configure()
        try:
            self.track.configure()
        except BaseException:
            self.robot.close()
            raise

    def activate(self) -> None:
        self.robot.activate()
        self.track.activate()

    def deactivate(self, timeout_s: float | None = None) -> None:
        """Both ramp down (each within its limits) and hold; never raises. The track's
        session stops at its next datagram after the robot's is deactivated (its gate)."""
        self.robot.deactivate(timeout_s)
        self.track.deactivate(timeout_s)

    def close(self) -> None:
        self.deactivate()
        self.track.close()
        self.robot.close()

    def __enter__(self) -> EgmPair:
        if self.robot.state is LifecycleState.UNCONFIGURED:
            self.configure()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # --- application API -------------------------------------------------------------------------
    @property
    def address(self) -> tuple[str, int]:
        """The robot session's UDP address (ROB_1's UdpUc device)."""
        return self.robot.address

    @property
    def track_address(self) -> tuple[str, int]:
        """The track session's UDP address (the track task's UdpUc device)."""
        return self.track.address

    def submit(self, target: RobotJointTarget | RobotPoseTarget, rx_ns: int | None = None) -> None:
        """One target to both sessions: the same message, the same arrival time."""
        now = self.robot.clock() if rx_ns is None else rx_ns
        # On one thread, the track's offer wakes it for both (the robot's is in place first).
        self.robot.submit(target, now, notify=not self._one_wake())
        self.track.submit(target, now)

    def submit_raw(self, key: str, payload: bytes, rx_ns: int) -> None:
        self.robot.submit_raw(key, payload, rx_ns, notify=not self._one_wake())
        self.track.submit_raw(key, payload, rx_ns)

    def _one_wake(self) -> bool:
        return self.one_thread and self.track.endpoint.running

    @property
    def feedback(self) -> RobotFeedback | None:
        return self.robot.feedback

    @property
    def connected(self) -> bool:
        return self.robot.connected and self.track.connected

    @property
    def phase(self) -> Phase:
        """The less advanced of the two (HOLD < RAMP_OUT < RAMP_IN < STREAM)."""
        order = (Phase.HOLD, Phase.RAMP_OUT, Phase.RAMP_IN, Phase.STREAM)
        return min(self.robot.phase, self.track.phase, key=order.index)

    def stats(self) -> LinkStats | None:
        """The robot session's link (the track's: ``track.stats()``)."""
        return self.robot.stats()

    def health(self) -> DeviceHealth:
        """The robot's health, made worse by the track session's and saying so."""
        h = self.robot.health()
        t = self.track.health()
        if t.state is HealthState.OK:
            return h
        detail = f"track session: {t.detail}"
        state: HealthState
        if t.state > h.state:  # OK < DEGRADED < FAULT < OFFLINE
            state = t.state
            text = detail if h.state is HealthState.OK else f"{detail}; {h.detail}"
        else:
            state = h.state
            text = f"{h.detail}; {detail}"
        loss = max(h.loss_ratio, t.loss_ratio)
        return replace(
            h,
            state=state,
            detail=text,
            loss_ratio=0.0 if math.isnan(loss) else loss,
            rx_bad=h.rx_bad + t.rx_bad,
        )
