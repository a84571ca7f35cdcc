"""Stewart driver ↔ emulated platform controller (HSP v1) through the fault-injecting proxy.

The driver sends to the proxy, the proxy to the emulator; the emulator answers
the proxy's relay port, the proxy the driver. The driver accepts only the
proxy's address (its configured controller), the emulator only the relay's.
A loop stand-in publishes a moving leg trajectory every 4 ms on the
in-memory bus (``tests/drivers/stewart/test_udp.py``'s :class:`Loop`). The
emulator audits every command it accepts against the driver's stream limits
(stroke, ``v_max·T``, ``a_max·T²``: ``drivers/stewart/safety.py``) and so does
the driver before sending: zero samples beyond a limit at every fault level.
Holds and health as ``docs/stewart-protocol.md`` §8 specifies: targets older
than 50 ms stop and hold; no feedback for 200 ms is OFFLINE (WAITING); the
controller's 100 ms watchdog holds the platform and the driver re-syncs;
feedback loss above 2 % is DEGRADED.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import pytest

from drivers.stewart.driver import DriverConfig, DriverMode, StewartDriver
from drivers.stewart.safety import SafetyParams
from hilmsg.bus import InMemoryBus
from hilmsg.health import DeviceHealth, HealthState
from hilmsg.stewart import StewartCommand, StewartState
from sim_backends.netfault.proxy import LinkFaults, NetFaultProxy, ProxyConfig
from sim_backends.stewart.controller import ControllerParams
from sim_backends.stewart.emulator import EmulatorConfig, StewartEmulator
from tests.drivers.stewart.test_udp import BASE, KEYS, Loop, wait_until
from tests.netfaults.figures import record

pytestmark = pytest.mark.integration

RATE_HZ = 250.0


def moving(t: float) -> tuple[tuple[float, ...], tuple[float, ...], StewartCommand]:
    """Heave and roll of the deck as leg lengths: 0.16 m/s of 0.5, 0.5 m/s² of 5."""
    a, w = 0.05, 2 * math.pi * 0.5
    lengths = tuple(BASE + a * math.sin(w * t + 0.5 * (i % 2)) for i in range(6))
    speeds = tuple(a * w * math.cos(w * t + 0.5 * (i % 2)) for i in range(6))
    return lengths, speeds, StewartCommand.ENGAGE


@dataclass
class Cell:
    driver: StewartDriver
    emu: StewartEmulator
    proxy: NetFaultProxy
    loop: Loop
    bus: InMemoryBus
    health_topic: object

    def mode(self) -> DriverMode:
        return self.driver.stats().mode

    def health(self) -> DeviceHealth | None:
        return self.health_topic.message  # type: ignore[attr-defined, no-any-return]

    def health_is(self, state: HealthState, text: str = "") -> bool:
        h = self.health()
        return h is not None and h.state is state and text in h.detail

    def tracking(self) -> bool:
        return (
            self.mode() == DriverMode.TRACKING and self.emu.platform_state() == StewartState.ENGAGED
        )

    def periods(self, n: int, timeout_s: float = 10.0) -> None:
        start = self.driver.stats().sent
        wait_until(lambda: self.driver.stats().sent >= start + n, timeout_s, f"{n} periods")

    def assert_no_violation(self) -> None:
        s, e = self.driver.stats(), self.emu.stats()
        assert s.audit_violations == 0
        assert e.limit_violations == 0, e.last_violation
        assert self.driver.error is None and self.emu.error is None
        assert self.proxy.error is None


@contextmanager
def cell(seed: int = 1) -> Iterator[Cell]:
    emu = StewartEmulator(EmulatorConfig(controller=ControllerParams(audit_period_s=1.0 / RATE_HZ)))
    emu_addr = emu.start()
    proxy = NetFaultProxy(ProxyConfig(target=emu_addr, seed=seed)).start()
    emu.allow_only(proxy.relay_address)
    bus = InMemoryBus()
    health = bus.latest(KEYS.health("stewart"), DeviceHealth)
    cfg = DriverConfig(
        controller=proxy.address,
        cell="test",
        rate_hz=RATE_HZ,
        spin_us=0.0,
        safety=SafetyParams(ramp_speed_mps=0.25, ramp_accel_mps2=2.0),
    )
    driver = StewartDriver(cfg, bus)
    driver.configure()
    loop = Loop(bus)
    loop.fn = moving
    driver.activate()
    try:
        yield Cell(driver, emu, proxy, loop, bus, health)
    finally:
        loop.close()
        driver.close()
        proxy.close()
        emu.stop()
        bus.close()


# Driver → controller is the proxy's upstream (the driver is the UDP client here).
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
def test_every_sample_within_limits_and_health_follows_the_link(level: str) -> None:
    with cell(seed=7) as c:
        wait_until(c.tracking, 15.0, "the driver to track")
        e0, s0 = c.emu.stats(), c.driver.stats()
        c.proxy.set_faults(*LEVELS[level])
        c.periods(500)  # 2 s of the driver's stream under the faults
        if level.startswith("loss"):
            wait_until(
                lambda: c.health_is(HealthState.DEGRADED, "feedback loss"),
                3.0,
                "DEGRADED: feedback loss",
            )
        e1, s1 = c.emu.stats(), c.driver.stats()
        ps = c.proxy.stats()
        c.proxy.set_faults(LinkFaults(), LinkFaults())
        # Loss may stop the platform (its watchdog) and the driver re-syncs: it tracks again.
        wait_until(c.tracking, 10.0, "tracking on the clean link")
        c.assert_no_violation()
        record(
            link="stewart",
            level=level,
            commands=e1.accepted - e0.accepted,
            violations=e1.limit_violations + s1.audit_violations,
            driver_to_controller_dropped=ps.upstream.lost + ps.upstream.burst_lost,
            controller_to_driver_dropped=ps.downstream.lost + ps.downstream.burst_lost,
            stale_or_duplicate_discarded=e1.rx_stale - e0.rx_stale,
            feedback_lost=s1.feedback_lost - s0.feedback_lost,
            watchdog_trips=e1.watchdog_trips - e0.watchdog_trips,
            resyncs=s1.resyncs - s0.resyncs,
        )


@pytest.mark.parametrize("level", ["clean", "loss30_bursts"])
def test_stale_targets_stop_within_the_limits_and_hold_then_track_again(level: str) -> None:
    with cell(seed=3) as c:
        wait_until(c.tracking, 15.0, "the driver to track")
        c.proxy.set_faults(*LEVELS[level])
        c.periods(100)
        c.loop.fn = lambda _t: None  # the loop stops publishing
        t_stall = time.monotonic_ns()
        wait_until(lambda: c.mode() == DriverMode.HOLDING, 3.0, "a hold on stale targets")
        to_hold_ms = (time.monotonic_ns() - t_stall) * 1e-6
        assert "stale" in c.driver.stats().reason
        wait_until(
            lambda: c.health_is(HealthState.DEGRADED, "targets stale"), 2.0, "DEGRADED: stale"
        )
        c.periods(25)
        assert c.mode() == DriverMode.HOLDING
        c.loop.fn = moving
        t_resume = time.monotonic_ns()
        wait_until(c.tracking, 10.0, "tracking again")
        recovery_ms = (time.monotonic_ns() - t_resume) * 1e-6
        c.proxy.set_faults(LinkFaults(), LinkFaults())
        wait_until(lambda: c.health_is(HealthState.OK), 4.0, "health OK")
        c.assert_no_violation()
        record(
            link="stewart",
            level=level,
            event="loop stopped publishing",
            time_to_hold_ms=round(to_hold_ms, 1),
            recovery_ms=round(recovery_ms, 1),
            violations=c.emu.stats().limit_violations,
        )


def test_lost_feedback_is_offline_and_a_silent_driver_trips_the_watchdog() -> None:
    with cell(seed=5) as c:
        wait_until(c.tracking, 15.0, "the driver to track")
        # Feedback cut: after 200 ms the driver stops at its limits, waits, reports OFFLINE.
        c.proxy.update_faults("downstream", loss=1.0)
        t_cut = time.monotonic_ns()
        wait_until(lambda: c.health_is(HealthState.OFFLINE), 3.0, "OFFLINE")
        offline_ms = (time.monotonic_ns() - t_cut) * 1e-6
        assert c.mode() == DriverMode.WAITING
        c.proxy.update_faults("downstream", loss=0.0)
        t_back = time.monotonic_ns()
        wait_until(c.tracking, 10.0, "tracking after the feedback returns")
        feedback_recovery_ms = (time.monotonic_ns() - t_back) * 1e-6
        # Commands cut: the controller's watchdog holds the platform; the driver re-syncs.
        trips0, resyncs0 = c.emu.stats().watchdog_trips, c.driver.stats().resyncs
        c.proxy.update_faults("upstream", loss=1.0)
        wait_until(lambda: c.emu.stats().watchdog_trips > trips0, 2.0, "the watchdog")
        assert c.emu.platform_state() == StewartState.HOLDING
        c.proxy.update_faults("upstream", loss=0.0)
        t_back = time.monotonic_ns()
        wait_until(lambda: c.driver.stats().resyncs > resyncs0, 3.0, "a re-sync")
        wait_until(c.tracking, 10.0, "tracking after the re-sync")
        watchdog_recovery_ms = (time.monotonic_ns() - t_back) * 1e-6
        c.assert_no_violation()
        record(
            link="stewart",
            level="feedback cut, then commands cut",
            offline_after_ms=round(offline_ms, 1),
            feedback_recovery_ms=round(feedback_recovery_ms, 1),
            watchdog_recovery_ms=round(watchdog_recovery_ms, 1),
            violations=c.emu.stats().limit_violations,
        )
