"""EGM robot ↔ driver through the fault-injecting UDP proxy on 127.0.0.1.

The emulated controller sends to the proxy, the proxy to the driver; the
driver accepts only the proxy's relay port (``controller_port``). A moving
seven-axis trajectory is fed to the driver every 4 ms as the loop does
(``tests/drivers/abb_egm/rig.py``'s :class:`Feeder`). The emulated controller
audits every command it receives (:mod:`sim_backends.abb_robot.audit`)
against the limits the driver is configured with: none may break one, at any
fault level. Hold, health and recovery are asserted as the driver specifies
(``docs/egm/README.md``): a stale target (``stale_after_s``) brings the motion
to rest within the acceleration limits, then holds; lost
datagrams make the health DEGRADED in the period they happen and OK after;
a silent robot is OFFLINE after ``offline_after_s``; a silent sensor raises
the controller's CommTimeout (41822) and the driver's health is FAULT.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

import pytest

from drivers.abb_egm.driver import EgmDriver, EgmDriverConfig
from drivers.abb_egm.limits import JointLimits
from drivers.abb_egm.streamer import Phase
from hilmsg.health import HealthState
from hilmsg.robot import MciState, RobotJointTarget
from sim_backends.abb_robot.audit import CommandAudit
from sim_backends.abb_robot.emulator import EmulatedRobot, RobotEmulatorConfig
from sim_backends.netfault.proxy import LinkFaults, NetFaultProxy, ProxyConfig
from tests.drivers.abb_egm.rig import Q0, STREAMING, TRACK0, Feeder, Trajectory, wait_for
from tests.netfaults.figures import record

pytestmark = pytest.mark.integration

LIMITS = JointLimits()
HZ = 0.5
AMP = (0.2, 0.1, 0.1, 0.0, 0.0, 0.0)  # rad
AMP_TRACK = 0.15  # m
# The longest a stop from the trajectory's top speeds takes at the acceleration limits
# (the track: 0.47 m/s at 2 m/s², 0.24 s).
STOP_S = max(
    a * 2 * math.pi * HZ / lim for a, lim in zip((*AMP, AMP_TRACK), LIMITS.accel, strict=True)
)


def moving(hz: float = HZ) -> Trajectory:
    """Three joints and the track on sines at about half their speed limits."""
    w = 2 * math.pi * hz
    amp = AMP  # rad: A1 0.63 rad/s of 1.31, A2/A3 ~0.35 of 0.9
    amp_track = AMP_TRACK  # m: 0.47 m/s of 1.0

    def at(t: float) -> tuple[tuple[float, ...], float, tuple[float, ...], float]:
        s, c = math.sin(w * t), math.cos(w * t)
        q = tuple(q0 + a * s for q0, a in zip(Q0, amp, strict=True))
        qd = tuple(a * w * c for a in amp)
        return q, TRACK0 + amp_track * s, qd, amp_track * w * c

    return at


@dataclass
class Cell:
    driver: EgmDriver
    robot: EmulatedRobot
    proxy: NetFaultProxy
    feeder: Feeder

    @property
    def audit(self) -> CommandAudit:
        assert self.robot.audit is not None
        return self.robot.audit

    def health(self) -> HealthState:
        return self.driver.health().state

    def wait_ok(self, timeout_s: float = 5.0) -> None:
        """Wait until the link's own problems are gone: OK, or DEGRADED only for late
        replies (the shared 2-core host's scheduling, not the link)."""
        seen: list[str] = []

        def ok() -> bool:
            h = self.driver.health()
            seen.append(f"{h.state.name}: {h.detail}")
            if h.state is HealthState.OK:
                return True
            problems = h.detail.split("; ")
            return h.state is HealthState.DEGRADED and all(
                "later than the deadline" in p for p in problems
            )

        try:
            wait_for(ok, timeout_s, "health OK")
        except AssertionError as exc:
            raise AssertionError(f"{exc}; last: {seen[-3:]}") from None

    def cycles(self, n: int, timeout_s: float = 10.0) -> None:
        """Wait for ``n`` more controller cycles (the controller's own clock)."""
        start = self.robot.joints().stamp_ns
        period = self.robot.config.period_s
        wait_for(
            lambda: (self.robot.joints().stamp_ns - start) * 1e-9 >= n * period,
            timeout_s,
            f"{n} controller cycles",
        )

    def streaming(self) -> bool:
        fb = self.driver.feedback
        return fb is not None and fb.hold_reason == "" and fb.streaming

    def assert_no_violation(self) -> None:
        a = self.audit
        assert a.violations == 0, a.last_violation
        assert self.driver.endpoint.error is None
        assert self.robot.error is None and self.proxy.error is None


@contextmanager
def cell(
    up: LinkFaults | None = None,
    down: LinkFaults | None = None,
    seed: int = 1,
    comm_timeout_s: float = 1.0,
) -> Iterator[Cell]:
    proxy = NetFaultProxy(ProxyConfig(target=("127.0.0.1", 9), seed=seed))
    proxy.configure()
    dcfg = EgmDriverConfig(
        port=0,
        controller_port=proxy.relay_address[1],
        ramp_s=0.1,
        health_period_s=0.1,
        joint_limits=LIMITS,
    )
    driver = EgmDriver(dcfg)
    driver.configure()
    driver.activate()
    proxy.set_target(driver.address)
    proxy.set_faults(upstream=up or LinkFaults(), downstream=down or LinkFaults())
    robot_cfg = RobotEmulatorConfig(
        motion=replace(STREAMING, comm_timeout_s=comm_timeout_s),
        sensor_port=proxy.address[1],
        audit_limits=LIMITS,
        audit_guard_slack=dcfg.guard_slack,
    )
    robot = EmulatedRobot(robot_cfg)
    feeder = Feeder(driver, moving())
    proxy.activate()
    try:
        robot.start()
        feeder.start()
        yield Cell(driver, robot, proxy, feeder)
    finally:
        feeder.stop()
        driver.close()
        robot.close()
        proxy.close()


# Robot → driver is the proxy's upstream (the controller is the UDP client).
LEVELS = {
    "clean": (LinkFaults(), LinkFaults()),
    "loss5_jitter2ms": (
        LinkFaults(loss=0.05, jitter_s=0.002),
        LinkFaults(loss=0.05, jitter_s=0.002),
    ),
    "loss30_bursts": (
        LinkFaults(loss=0.3, burst_prob=0.02, burst_len=8),
        LinkFaults(loss=0.3, burst_prob=0.02, burst_len=8),
    ),
    "delay10ms_jitter10ms_dup_reorder": (
        LinkFaults(delay_s=0.01, jitter_s=0.01, duplicate=0.05, reorder=0.05),
        LinkFaults(delay_s=0.01, jitter_s=0.01, duplicate=0.05, reorder=0.05),
    ),
}


@pytest.mark.parametrize("level", list(LEVELS))
def test_every_command_within_limits_and_health_follows_the_link(level: str) -> None:
    up, down = LEVELS[level]
    with cell(up, down, seed=7) as c:
        wait_for(c.streaming, 10.0, "the driver to stream")
        start = c.audit.commands
        s0 = c.driver.stats()
        lost0 = s0.lost if s0 is not None else 0
        c.cycles(500)  # 2 s of the controller's cycles under the faults
        s = c.driver.stats()
        assert s is not None
        commands = c.audit.commands - start
        if level.startswith("loss"):
            assert s.lost - lost0 > 10, "the driver counts the datagrams the proxy dropped"
            wait_for(
                lambda: c.health() is HealthState.DEGRADED and "lost" in c.driver.health().detail,
                2.0,
                "DEGRADED: datagrams lost",
            )
        # A stream that goes on: the driver streams again within a ramp after any hold.
        wait_for(c.streaming, 6.0, "streaming under the faults")
        c.assert_no_violation()
        ps = c.proxy.stats()
        c.proxy.set_faults(LinkFaults(), LinkFaults())
        c.wait_ok()
        wait_for(c.streaming, 6.0, "streaming on the clean link")
        c.assert_no_violation()
        record(
            link="egm",
            level=level,
            commands=commands,
            violations=c.audit.violations,
            max_step_ratio=round(c.audit.max_step_ratio, 3),
            max_ff_accel_ratio=round(c.audit.max_ff_accel_ratio, 2),
            robot_to_driver_dropped=ps.upstream.lost + ps.upstream.burst_lost,
            driver_to_robot_dropped=ps.downstream.lost + ps.downstream.burst_lost,
            driver_lost=s.lost - lost0,
            stale_holds=s.stale_holds,
            guard_trips=s.guard_trips,
        )


def _hold_started(audit: CommandAudit, after_ns: int) -> int | None:
    """Arrival time of the first command after ``after_ns`` that holds (zero speed, still)."""
    prev = None
    for rx, _seq, x, xd in list(audit.log):
        if rx < after_ns:
            prev = x
            continue
        if all(v == 0.0 for v in xd) and prev is not None and x == prev:
            return rx
        prev = x
    return None


def _last_streamed(
    log: list[tuple[int, int, tuple[float, ...], tuple[float, ...]]],
    speeds: list[tuple[float, ...]],
    after_ns: int,
) -> int | None:
    """Index in the audit log of the last command (after ``after_ns``) whose speed
    reference is one of the targets' feed-forwards ``speeds``: the last streamed one."""
    found = None
    for k, (rx, _seq, _x, xd) in enumerate(log):
        if rx >= after_ns and any(
            all(abs(a - b) <= 1e-9 for a, b in zip(xd, v, strict=True)) for v in speeds
        ):
            found = k
    return found


@pytest.mark.parametrize("level", ["clean", "loss5_jitter2ms", "loss30_bursts"])
def test_a_stalled_loop_stops_within_the_limits_holds_and_ramps_back(level: str) -> None:
    up, down = LEVELS[level]
    with cell(up, down, seed=3) as c:
        wait_for(c.streaming, 10.0, "the driver to stream")
        c.cycles(100)
        holds0 = c.driver.stats().stale_holds  # type: ignore[union-attr]
        # The loop stalls: its targets go stale, the target moves on meanwhile.
        stalled = {"on": False}
        speeds: list[tuple[float, ...]] = []  # the feed-forward of every target sent

        def stall(t: RobotJointTarget) -> RobotJointTarget | None:
            if stalled["on"]:
                return None
            speeds.append((*t.qd_rad_s, t.track_speed_mps))
            return t

        c.feeder.modify = stall
        c.cycles(10)
        wait_for(c.streaming, 6.0, "streaming before the stall")
        # Stall from steady streaming: at 30 % loss a burst can stop the stream and ramp it
        # back in just before; the stop measured below starts from a streamed command.
        steady = {"since": time.monotonic()}

        def streamed_steadily() -> bool:
            if c.driver.phase is not Phase.STREAM:
                steady["since"] = time.monotonic()
            return time.monotonic() - steady["since"] >= 0.3

        wait_for(streamed_steadily, 10.0, "0.3 s of steady streaming before the stall")
        stalled["on"] = True
        t_stall = time.monotonic_ns()
        wait_for(
            lambda: (
                c.driver.feedback is not None and c.driver.feedback.hold_reason == "stale target"
            ),
            2.0,
            "a stale-target stop",
        )
        wait_for(
            lambda: c.health() is HealthState.DEGRADED and "stale" in c.driver.health().detail,
            2.0,
            "DEGRADED: stopping or holding on a stale target",
        )
        wait_for(lambda: c.driver.phase is Phase.HOLD, 2.0, "at rest")
        c.cycles(25)
        log = list(c.audit.log)
        k = _last_streamed(log, list(speeds[-50:]), t_stall - 200_000_000)
        assert k is not None and k + 1 < len(log), "the stream before the stall was audited"
        t_stop = log[k + 1][0]
        to_stop_ms = (t_stop - t_stall) * 1e-6
        # The stop starts after stale_after_s (20 ms) plus delivery: a few cycles, plus a
        # burst of lost commands on the 30 % level (8 cycles); room for a loaded CI host.
        assert to_stop_ms <= (60.0 if level != "loss30_bursts" else 120.0), to_stop_ms
        t_hold = _hold_started(c.audit, t_stop)
        assert t_hold is not None, "the robot received a hold"
        to_hold_ms = (t_hold - t_stall) * 1e-6
        # At rest after the stop: at most the time the fastest axis needs at its limit.
        assert to_hold_ms <= to_stop_ms + STOP_S * 1e3 + 20.0, (to_stop_ms, to_hold_ms)
        # Every command from the last streamed one on changes its speed reference by at
        # most each axis's acceleration limit × the time since the one before (the audit's
        # measure): no one-cycle drop of the speed to zero.
        ratios = dict(list(c.audit.ff_accel_log))
        stop = [(seq, ratios.get(seq)) for _rx, seq, _x, _xd in log[k + 1 :]]
        measured = [r for _seq, r in stop if r is not None]
        assert measured, "commands of the stop were audited"
        worst = max(measured)
        assert worst <= 1.0 + 1e-9, f"speed reference changed at {worst:.2f} × the accel limit"
        # It comes to rest where the deceleration from the last streamed speed ends: the
        # stop distance v²/2a per axis (and a cycle of travel for timing), no farther.
        x_last, v_last = log[k][2], log[k][3]
        x_rest = next(e[2] for e in log if e[0] >= t_hold)
        dist = [abs(b - a) for a, b in zip(x_last, x_rest, strict=True)]
        bound = [v * v / (2 * a) for v, a in zip(v_last, LIMITS.accel, strict=True)]
        # A cycle of travel, times the commands lost after the last one received (at 30 %
        # loss a burst can hide the driver's last streamed commands from the robot).
        gap = max(1, log[k + 1][1] - log[k][1])
        slack = [abs(v) * 0.004 * gap + 1e-6 for v in v_last]
        assert all(d <= b + e for d, b, e in zip(dist, bound, slack, strict=True)), (dist, bound)
        dist_ratio = max(d / b for d, b in zip(dist, bound, strict=True) if b > 1e-6)
        # While held the robot receives one fixed position and zero speed.
        held = [e for e in list(c.audit.log) if e[0] > t_hold]
        assert held and all(e[2] == held[0][2] and not any(e[3]) for e in held)
        stalled["on"] = False
        t_resume = time.monotonic_ns()
        wait_for(c.streaming, 6.0, "streaming after the stall")
        recovery_ms = (time.monotonic_ns() - t_resume) * 1e-6
        c.cycles(100)
        c.assert_no_violation()
        s = c.driver.stats()
        assert s is not None and s.stale_holds > holds0
        record(
            link="egm",
            level=level,
            event="loop stalled",
            time_to_stop_ms=round(to_stop_ms, 1),
            time_to_hold_ms=round(to_hold_ms, 1),
            stop_accel_ratio=round(worst, 3),
            stop_distance_ratio=round(dist_ratio, 3),
            recovery_ms=round(recovery_ms, 1),
            hold_events=s.stale_holds - holds0,
            commands=c.audit.commands,
            violations=c.audit.violations,
        )


def test_silent_robot_is_offline_then_streams_again_without_a_jump() -> None:
    with cell(seed=5) as c:
        wait_for(c.streaming, 10.0, "the driver to stream")
        c.cycles(50)
        c.proxy.update_faults("upstream", loss=1.0)  # nothing from the robot reaches the driver
        t_cut = time.monotonic_ns()
        wait_for(lambda: c.health() is HealthState.OFFLINE, 2.0, "OFFLINE")
        offline_ms = (time.monotonic_ns() - t_cut) * 1e-6
        assert offline_ms >= c.driver.config.offline_after_s * 1e3 * 0.9
        # 0.7 s of silence, below the controller's 1 s CommTimeout; the targets moved on.
        wait_for(lambda: time.monotonic_ns() - t_cut > 700e6, 2.0, "0.7 s")
        c.proxy.update_faults("upstream", loss=0.0)
        t_back = time.monotonic_ns()
        wait_for(lambda: c.health() is not HealthState.OFFLINE, 2.0, "back online")
        wait_for(c.streaming, 6.0, "streaming again")
        recovery_ms = (time.monotonic_ns() - t_back) * 1e-6
        c.wait_ok()
        c.cycles(50)
        c.assert_no_violation()
        assert c.robot.status().mci is MciState.RUNNING
        record(
            link="egm",
            level="robot to driver cut 0.7 s",
            offline_after_ms=round(offline_ms, 1),
            recovery_ms=round(recovery_ms, 1),
            commands=c.audit.commands,
            violations=c.audit.violations,
        )


def test_silent_sensor_raises_comm_timeout_fault_then_a_new_session_recovers() -> None:
    with cell(seed=6, comm_timeout_s=0.3) as c:
        wait_for(c.streaming, 10.0, "the driver to stream")
        c.cycles(50)
        c.proxy.update_faults("downstream", loss=1.0)  # the robot hears nothing back
        t_cut = time.monotonic_ns()
        wait_for(lambda: c.robot.status().mci is MciState.ERROR, 2.0, "the controller's 41822")
        assert any("41822" in e for e in c.robot.status().events)
        wait_for(lambda: c.health() is HealthState.FAULT, 2.0, "FAULT health")
        fault_ms = (time.monotonic_ns() - t_cut) * 1e-6
        assert "MCI ERROR" in c.driver.health().detail
        c.proxy.update_faults("downstream", loss=0.0)
        c.robot.start_rapid()  # the operator restarts RAPID: a new EGM session
        t_back = time.monotonic_ns()
        wait_for(lambda: c.driver.link.session == 2, 2.0, "session 2")
        wait_for(c.streaming, 6.0, "streaming in the new session")
        recovery_ms = (time.monotonic_ns() - t_back) * 1e-6
        c.wait_ok()
        c.cycles(50)
        c.assert_no_violation()
        record(
            link="egm",
            level="driver to robot cut (CommTimeout 0.3 s)",
            fault_after_ms=round(fault_ms, 1),
            recovery_ms=round(recovery_ms, 1),
            sessions=c.audit.sessions,
            violations=c.audit.violations,
        )


# --- the track in its own session: the pair, one session through the faults -------------------


@contextmanager
def pair_cell(up: LinkFaults, down: LinkFaults, seed: int = 3) -> Iterator[tuple[Any, ...]]:
    """ROB_1's session direct, the track task's session through the fault proxy."""
    from drivers.abb_egm.pair import EgmPair, track_session_config

    proxy = NetFaultProxy(ProxyConfig(target=("127.0.0.1", 9), seed=seed))
    proxy.configure()
    rcfg = EgmDriverConfig(
        port=0, has_track=False, ramp_s=0.1, health_period_s=0.1, joint_limits=LIMITS
    )
    pair = EgmPair(rcfg, track_session_config(rcfg, 0, controller_port=proxy.relay_address[1]))
    pair.configure()
    pair.activate()
    proxy.set_target(pair.track_address)
    proxy.set_faults(upstream=up, downstream=down)
    common = {"motion": STREAMING, "audit_limits": LIMITS, "audit_guard_slack": 2.0}
    robot = EmulatedRobot(
        RobotEmulatorConfig(sensor_port=pair.address[1], has_track=False, **common)  # type: ignore[arg-type]
    )
    track = EmulatedRobot(
        RobotEmulatorConfig(sensor_port=proxy.address[1], track_only=True, name="track", **common)  # type: ignore[arg-type]
    )
    feeder = Feeder(pair, moving())  # type: ignore[arg-type]
    proxy.activate()
    try:
        robot.start()
        track.start()
        feeder.start()
        yield pair, robot, track, proxy
    finally:
        feeder.stop()
        pair.close()
        robot.close()
        track.close()
        proxy.close()


@pytest.mark.parametrize("level", list(LEVELS))
def test_the_pair_keeps_every_command_of_both_sessions_within_limits(level: str) -> None:
    """Faults on the track's session only: neither session's controller receives a command
    beyond a limit, and both stream again on a clean link."""
    up, down = LEVELS[level]
    with pair_cell(up, down) as (pair, robot, track, proxy):

        def streaming() -> bool:
            fb = pair.feedback
            return fb is not None and fb.hold_reason == "" and fb.streaming

        wait_for(streaming, 10.0, "both sessions to stream")
        start = robot.joints().stamp_ns
        wait_for(lambda: robot.joints().stamp_ns - start > 2e9, 10.0, "2 s of cycles")
        proxy.set_faults(LinkFaults(), LinkFaults())
        wait_for(streaming, 6.0, "both streaming on the clean link")
        for emu in (robot, track):
            assert emu.audit is not None and emu.audit.violations == 0, emu.audit.last_violation
            assert emu.audit.commands > 100 and emu.error is None
        assert pair.error is None and proxy.error is None
        record(
            link="egm-pair",
            level=level,
            robot_commands=robot.audit.commands if robot.audit else 0,
            track_commands=track.audit.commands if track.audit else 0,
            robot_max_step_ratio=round(robot.audit.max_step_ratio, 3) if robot.audit else 0,
            track_max_step_ratio=round(track.audit.max_step_ratio, 3) if track.audit else 0,
            robot_stale_holds=pair.robot.streamer.stale_holds,
        )


def test_a_cut_track_link_holds_the_robot_within_its_limits_and_both_ramp_back() -> None:
    with pair_cell(LinkFaults(), LinkFaults()) as (pair, robot, track, proxy):
        wait_for(lambda: (fb := pair.feedback) is not None and fb.streaming, 10.0, "both streaming")
        proxy.set_faults(upstream=LinkFaults(loss=1.0), downstream=LinkFaults())
        wait_for(
            lambda: "track session silent" in (pair.robot._cmd.reason if pair.robot._cmd else ""),
            2.0,
            "the robot's hold for the silent track session",
        )
        wait_for(lambda: pair.robot.phase is Phase.HOLD, 2.0, "the robot at rest")
        proxy.set_faults(LinkFaults(), LinkFaults())
        wait_for(
            lambda: (fb := pair.feedback) is not None and fb.streaming and fb.hold_reason == "",
            6.0,
            "both streaming again",
        )
        assert robot.audit is not None and robot.audit.violations == 0, robot.audit.last_violation
        assert track.audit is not None and track.audit.violations == 0, track.audit.last_violation
