"""The real driver against the emulator over UDP on 127.0.0.1, with every fault.

Ports are chosen by the OS; the bus is the in-memory twin (same encoding);
every wait is on a condition with a deadline. Both audits (the driver's, before
sending, and the emulator's, on receipt) must count zero samples beyond a limit.
"""

import math
import socket
import threading
import time
from collections.abc import Callable

import pytest

from drivers.stewart.driver import DriverConfig, DriverMode, StewartDriver
from drivers.stewart.hsp import encode_feedback
from drivers.stewart.protocol import FeedbackFrame, WireMode
from drivers.stewart.safety import SafetyParams
from hilmsg.bus import InMemoryBus
from hilmsg.health import DeviceHealth, HealthState
from hilmsg.keys import Keys
from hilmsg.lifecycle import LifecycleState
from hilmsg.stewart import StewartCommand, StewartFeedback, StewartLegTarget, StewartState
from sim_backends.stewart.controller import ControllerParams
from sim_backends.stewart.emulator import EmulatorConfig, LinkFaults, StewartEmulator

pytestmark = pytest.mark.integration
C = StewartCommand
KEYS = Keys("test")
# Work near the park height so that ramps are short: equal legs are a level deck.
BASE = 1.27


def wait_until(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out ({timeout_s} s) waiting for {what}")
        time.sleep(0.005)


class Loop:
    """Stands in for the loop process: publishes targets at 250 Hz from a function of time."""

    def __init__(self, bus: InMemoryBus) -> None:
        self.pub = bus.publisher(KEYS.stewart_leg_targets, StewartLegTarget)
        self.fn: Callable[[float], tuple[tuple[float, ...], tuple[float, ...], C] | None] = sine
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        t0 = time.monotonic_ns()
        nxt = t0
        seq = 0
        while not self._stop.is_set():
            now = time.monotonic_ns()
            out = self.fn((now - t0) * 1e-9)
            if out is not None:
                lengths, speeds, command = out
                self.pub.put(StewartLegTarget(now, seq, lengths, speeds, command))  # type: ignore[arg-type]
                seq += 1
            nxt += 4_000_000
            self._stop.wait(max(0.0, (nxt - time.monotonic_ns()) * 1e-9))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def sine(t: float):
    a, w = 0.01, 2 * math.pi * 0.5
    lengths = tuple(BASE + a * math.sin(w * t) * (-1) ** i for i in range(6))
    speeds = tuple(a * w * math.cos(w * t) * (-1) ** i for i in range(6))
    return lengths, speeds, C.ENGAGE


class Rig:
    def __init__(self, mode: WireMode = WireMode.LENGTH, rate_hz: float = 250.0) -> None:
        self.emu = StewartEmulator(
            EmulatorConfig(controller=ControllerParams(audit_period_s=1.0 / rate_hz))
        )
        addr = self.emu.start()
        self.bus = InMemoryBus()
        self.feedback = self.bus.latest(KEYS.stewart_feedback, StewartFeedback)
        self.health = self.bus.latest(KEYS.health("stewart"), DeviceHealth)
        self.alive: dict[str, bool] = {}
        self.bus.watch_alive(KEYS.alive_all, self.alive.__setitem__)
        cfg = DriverConfig(
            controller=addr,
            cell="test",
            rate_hz=rate_hz,
            mode=mode,
            spin_us=0.0,  # share the 2 cores politely
            safety=SafetyParams(ramp_speed_mps=0.25, ramp_accel_mps2=2.0),
        )
        self.driver = StewartDriver(cfg, self.bus)
        self.driver.configure()
        self.emu.allow_only(self.driver.transport.local_address)
        self.loop = Loop(self.bus)
        self.driver.activate()

    def mode(self) -> DriverMode:
        return self.driver.stats().mode

    def engaged(self) -> None:
        wait_until(lambda: self.mode() == DriverMode.TRACKING, 5.0, "the driver to track")
        wait_until(
            lambda: self.emu.platform_state() == StewartState.ENGAGED, 2.0, "the platform engaged"
        )

    def health_state(self) -> HealthState | None:
        h = self.health.message
        return None if h is None else h.state

    def close(self) -> None:
        self.loop.close()
        self.driver.close()
        self.emu.stop()
        self.bus.close()

    def assert_no_violation(self) -> None:
        s, e = self.driver.stats(), self.emu.stats()
        assert s.audit_violations == 0
        assert e.limit_violations == 0, e.last_violation
        assert self.driver.error is None
        assert self.emu.error is None


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_engages_tracks_and_publishes_pose_health_and_liveliness(rig):
    rig.engaged()
    assert rig.alive.get(KEYS.alive("stewart_driver")) is True
    wait_until(lambda: rig.health_state() == HealthState.OK, 1.0, "health OK")
    fb = rig.feedback.message
    assert fb is not None and fb.fk_valid
    assert fb.state == StewartState.ENGAGED
    truth = rig.emu.truth()
    assert fb.p_PD_m[2] == pytest.approx(truth.p_PD_m[2], abs=0.01)
    assert rig.feedback.count > 50
    rig.assert_no_violation()


def test_lossy_corrupting_delaying_link_in_both_directions(rig):
    rig.engaged()
    rig.emu.set_link_faults(
        LinkFaults(
            command_loss=0.1,
            feedback_loss=0.1,
            command_corrupt=0.05,
            feedback_corrupt=0.05,
            command_delay_s=0.002,
            feedback_delay_s=0.002,
            jitter_s=0.002,
            seed=11,
        )
    )
    wait_until(lambda: rig.driver.stats().rx_bad >= 10, 5.0, "corrupt feedback to be refused")
    wait_until(lambda: rig.emu.stats().rx_errors >= 10, 5.0, "corrupt commands to be refused")
    stats = rig.driver.stats()
    assert stats.feedback_lost > 0
    assert rig.emu.platform_state() == StewartState.ENGAGED
    wait_until(lambda: rig.health_state() == HealthState.DEGRADED, 2.0, "health DEGRADED")
    rig.assert_no_violation()


def test_controller_watchdog_and_driver_resync(rig):
    rig.engaged()
    rig.emu.set_link_faults(LinkFaults(command_loss=1.0))
    wait_until(lambda: rig.emu.stats().watchdog_trips == 1, 2.0, "the controller's watchdog")
    assert rig.emu.platform_state() == StewartState.HOLDING
    rig.emu.set_link_faults(LinkFaults())
    wait_until(lambda: rig.driver.stats().resyncs >= 1, 3.0, "the driver to re-sync")
    rig.engaged()
    rig.assert_no_violation()


def test_actuator_fault_latches_until_the_loop_holds(rig):
    rig.engaged()
    rig.emu.set_actuator_fault(0)
    wait_until(lambda: rig.mode() == DriverMode.FAULT, 2.0, "the driver to latch FAULT")
    wait_until(lambda: rig.health_state() == HealthState.FAULT, 2.0, "health FAULT")
    assert "LEG_1" in rig.driver.stats().reason
    rig.emu.set_actuator_fault(None)
    rig.loop.fn = lambda _t: ((BASE,) * 6, (0.0,) * 6, C.HOLD)
    wait_until(lambda: rig.mode() == DriverMode.HOLDING, 2.0, "the fault to clear")
    rig.loop.fn = sine
    rig.engaged()
    rig.assert_no_violation()


def test_stale_and_refused_targets_hold(rig):
    rig.engaged()
    rig.loop.fn = lambda _t: None
    wait_until(lambda: rig.mode() == DriverMode.HOLDING, 2.0, "hold on stale targets")
    assert "stale" in rig.driver.stats().reason
    rig.loop.fn = lambda _t: ((BASE, math.nan, *(BASE,) * 4), (0.0,) * 6, C.ENGAGE)
    wait_until(lambda: rig.driver.stats().refused_targets > 5, 2.0, "NaN targets refused")
    assert "leg 2 length is not finite" in rig.driver.stats().last_refusal
    assert rig.mode() == DriverMode.HOLDING
    wait_until(
        lambda: rig.emu.platform_state() == StewartState.HOLDING, 2.0, "the platform holding"
    )
    rig.loop.fn = sine
    rig.engaged()
    rig.assert_no_violation()


def test_feedback_from_anywhere_but_the_controller_is_ignored(rig):
    rig.engaged()
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        fake = FeedbackFrame(
            0, 0, StewartState.FAULT, WireMode.LENGTH, 0xFFFF, 0, 0, 0, (1.5,) * 6, (0.0,) * 6
        )
        for _ in range(20):
            intruder.sendto(encode_feedback(fake), rig.driver.transport.local_address)
        wait_until(lambda: rig.driver.transport.rx_foreign >= 20, 2.0, "foreign datagrams")
    finally:
        intruder.close()
    assert rig.mode() == DriverMode.TRACKING
    rig.assert_no_violation()


def test_lost_controller_then_deactivate_and_lifecycle(rig):
    rig.engaged()
    rig.emu.set_link_faults(LinkFaults(feedback_loss=1.0))
    wait_until(lambda: rig.health_state() == HealthState.OFFLINE, 2.0, "health OFFLINE")
    assert rig.mode() == DriverMode.WAITING
    rig.emu.set_link_faults(LinkFaults())
    rig.engaged()
    rig.driver.deactivate()
    rig.driver.deactivate()
    assert rig.driver.state == LifecycleState.INACTIVE
    wait_until(
        lambda: rig.emu.platform_state() == StewartState.HOLDING, 2.0, "the platform holding"
    )
    rig.driver.close()
    assert rig.driver.state == LifecycleState.CLOSED
    rig.assert_no_violation()


def test_dof_mode_over_udp():
    r = Rig(mode=WireMode.DOF)
    try:
        r.engaged()
        assert r.emu.core.mode == WireMode.DOF
        r.assert_no_violation()
    finally:
        r.close()


def test_one_kilohertz_stream():
    r = Rig(rate_hz=1000.0)
    try:
        r.engaged()
        wait_until(lambda: r.emu.stats().accepted > 500, 3.0, "500 commands")
        r.assert_no_violation()
    finally:
        r.close()


def test_abort_and_reset_on_the_bus_reach_the_driver_without_the_loop():
    from hilmsg.bus import InMemoryBus
    from hilmsg.command import CommandKind, MissionCommand
    from hilmsg.keys import Keys

    bus = InMemoryBus()
    driver = StewartDriver(DriverConfig(controller=("127.0.0.1", 9)), bus)
    driver.configure()
    try:
        pub = bus.publisher(Keys("lab").mission_command, MissionCommand)
        pub.put(MissionCommand(0, 1, CommandKind.ABORT, "", "", "op", "operator abort"))
        assert driver.core is not None and driver.core.abort_reason == "operator abort"
        pub.put(MissionCommand(0, 2, CommandKind.RESET, "", "", "op", ""))
        assert driver.core.abort_reason == ""
    finally:
        driver.close()


def test_targets_are_taken_by_the_stream_thread_with_their_arrival_bounded_by_the_window():
    """No bus thread checks targets: they wait in the driver's poller until the stream thread
    takes them before its cycle; each arrival is the target's stamp kept within (last take,
    now], and a target queued before activation counts as old unless its stamp says not."""
    from drivers.stewart.driver import _take_targets

    bus = InMemoryBus()
    driver = StewartDriver(DriverConfig(controller=("127.0.0.1", 9), cell="test"), bus)
    driver.configure()
    try:
        core, poll = driver.core, driver._targets
        assert core is not None and poll is not None
        pub = bus.publisher(KEYS.stewart_leg_targets, StewartLegTarget)
        lengths, speeds = (BASE,) * 6, (0.0,) * 6
        taken: list[tuple[int, int, bool]] = []  # (seq, arrival, accepted) after each take

        def take(since_ns: int, now_ns: int) -> None:
            _take_targets(core, poll, since_ns, now_ns)
            t = core._target
            assert t is not None
            taken.append((t[0].seq, t[1], t[2].ok))

        pub.put(StewartLegTarget(5_000, 1, lengths, speeds, C.ENGAGE))
        assert core._target is None  # nothing ran on publish: it waits for the take
        take(1_000, 9_000)  # the stamp inside the window: the stamp
        pub.put(StewartLegTarget(6_000, 2, lengths, speeds, C.ENGAGE))  # before the window
        take(9_000, 13_000)
        pub.put(StewartLegTarget(10**15, 3, lengths, speeds, C.HOLD))  # another clock
        take(13_000, 17_000)
        inf = (BASE, BASE, math.inf, BASE, BASE, BASE)
        pub.put(StewartLegTarget(20_000, 4, inf, speeds, C.ENGAGE))
        take(17_000, 21_000)
        assert taken == [(1, 5_000, True), (2, 9_000, True), (3, 17_000, True), (4, 20_000, False)]
        assert "not finite" in core.last_refusal
    finally:
        driver.close()


def test_a_target_queued_before_activation_is_stale_at_the_first_cycle():
    bus = InMemoryBus()
    cfg = DriverConfig(controller=("127.0.0.1", 9), cell="test")
    driver = StewartDriver(cfg, bus)
    driver.configure()
    try:
        pub = bus.publisher(KEYS.stewart_leg_targets, StewartLegTarget)
        old = time.monotonic_ns() - 10**9  # a target a second old, waiting in the ring
        pub.put(StewartLegTarget(old, 1, (BASE,) * 6, (0.0,) * 6, C.ENGAGE))
        driver.activate()
        core = driver.core
        assert core is not None
        wait_until(lambda: core._target is not None, 2.0, "the target taken")
        t = core._target
        assert t is not None
        age_s = (time.monotonic_ns() - t[1]) * 1e-9
        assert age_s > cfg.target_timeout_s
    finally:
        driver.close()
