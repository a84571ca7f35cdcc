"""Flight controller → MAVLink driver through the fault-injecting proxy on 127.0.0.1.

The emulated flight controller sends to the proxy (``udpout``), the proxy to
the driver (``udpin``); the driver's TIMESYNC and heartbeats go back the same
way. As ``docs/mavlink.md`` specifies: frames lost are counted from the
MAVLink sequence numbers and more than 2 % of them in a health period is
DEGRADED; a required stream silent for its stale time is flagged ``stale``
in its SensorStreamStatus and the health is DEGRADED; no heartbeat for the
heartbeat timeout is OFFLINE; when the data returns the flags clear, the
dropout is counted and the health is OK again. Nothing published is ever
non-finite.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import pytest

from drivers.mavlink.config import MavlinkConfig
from drivers.mavlink.driver import MavlinkDriver, link_status_key, stream_status_key
from hilmsg.bus import InMemoryBus
from hilmsg.health import DeviceHealth, HealthState
from hilmsg.keys import Keys
from hilmsg.sensors import ImuSample, MavlinkLinkStatus, SensorStreamStatus
from sim_backends.flight_controller.emulator import FcEmulatorConfig, FlightControllerEmulator
from sim_backends.flight_controller.truth import scripted
from sim_backends.netfault.proxy import LinkFaults, NetFaultProxy, ProxyConfig
from tests.netfaults.figures import record

pytestmark = pytest.mark.integration
KEYS = Keys("test")


@dataclass
class Seen:
    cond: threading.Condition = field(default_factory=threading.Condition)
    imu: list[ImuSample] = field(default_factory=list)
    health: list[DeviceHealth] = field(default_factory=list)
    imu_status: list[SensorStreamStatus] = field(default_factory=list)
    link: list[MavlinkLinkStatus] = field(default_factory=list)

    def store(self, into: list[object]) -> Callable[[object, int], None]:
        def cb(msg: object, _rx_ns: int) -> None:
            with self.cond:
                into.append(msg)
                self.cond.notify_all()

        return cb

    def wait(self, pred: Callable[[], bool], timeout_s: float, what: str) -> None:
        with self.cond:
            assert self.cond.wait_for(pred, timeout_s), f"timed out ({timeout_s} s): {what}"

    def health_is(self, state: HealthState, text: str = "") -> bool:
        return (
            bool(self.health) and self.health[-1].state is state and text in self.health[-1].detail
        )


@contextmanager
def link(
    seed: int = 1,
) -> Iterator[tuple[MavlinkDriver, FlightControllerEmulator, NetFaultProxy, Seen]]:
    bus = InMemoryBus()
    seen = Seen()
    bus.subscribe(KEYS.sensor("imu"), ImuSample, seen.store(seen.imu))  # type: ignore[arg-type]
    bus.subscribe(KEYS.health("mavlink"), DeviceHealth, seen.store(seen.health))  # type: ignore[arg-type]
    bus.subscribe(
        stream_status_key(KEYS, "imu"),
        SensorStreamStatus,
        seen.store(seen.imu_status),  # type: ignore[arg-type]
    )
    bus.subscribe(link_status_key(KEYS), MavlinkLinkStatus, seen.store(seen.link))  # type: ignore[arg-type]
    cfg = MavlinkConfig(
        connection="udpin:127.0.0.1:0",
        heartbeat_timeout_s=0.6,
        health_period_s=0.2,
        status_period_s=0.2,
    )
    driver = MavlinkDriver(cfg, bus, KEYS)
    driver.configure()
    addr = driver.local_address
    assert addr is not None
    proxy = NetFaultProxy(ProxyConfig(target=addr, seed=seed)).start()
    host, port = proxy.address
    emu_cfg = FcEmulatorConfig(connection=f"udpout:{host}:{port}", seed=seed).with_rates(
        heartbeat=5.0
    )
    emu = FlightControllerEmulator(emu_cfg, scripted("hover"))
    driver.activate()
    emu.activate()
    try:
        yield driver, emu, proxy, seen
    finally:
        emu.close()
        driver.close()
        proxy.close()
        bus.close()


LEVELS = {
    "loss5_jitter2ms": LinkFaults(loss=0.05, jitter_s=0.002),
    "loss30_bursts": LinkFaults(loss=0.3, burst_prob=0.02, burst_len=8),
    "delay10ms_jitter10ms_dup_reorder": LinkFaults(
        delay_s=0.01, jitter_s=0.01, duplicate=0.05, reorder=0.05
    ),
}


@pytest.mark.parametrize("level", list(LEVELS))
def test_lossy_link_is_counted_degrades_and_recovers(level: str) -> None:
    with link(seed=4) as (driver, _emu, proxy, seen):
        seen.wait(lambda: seen.health_is(HealthState.OK), 5.0, "OK on a clean link")
        proxy.set_faults(upstream=LEVELS[level], downstream=LEVELS[level])
        n0 = len(seen.imu)
        lost0 = seen.link[-1].seq_lost if seen.link else 0
        seen.wait(lambda: len(seen.imu) > n0 + 300, 5.0, "IMU samples through the faults")
        if level.startswith("loss"):
            seen.wait(
                lambda: seen.health_is(HealthState.DEGRADED, "lost"), 3.0, "DEGRADED: frames lost"
            )
            seen.wait(lambda: seen.link[-1].seq_lost > lost0 + 20, 3.0, "losses counted")
        ps = proxy.stats()
        lost = seen.link[-1].seq_lost - lost0
        proxy.set_faults(LinkFaults(), LinkFaults())
        t_clean = time.monotonic_ns()
        seen.wait(lambda: seen.health_is(HealthState.OK), 5.0, "OK once the link is clean")
        recovery_ms = (time.monotonic_ns() - t_clean) * 1e-6
        assert all(math.isfinite(v) for s in seen.imu for v in (*s.accel_B_mps2, *s.gyro_B_rad_s))
        assert driver.error == ""
        record(
            link="mavlink",
            level=level,
            imu_samples=len(seen.imu) - n0,
            fc_to_driver_dropped=ps.upstream.lost + ps.upstream.burst_lost,
            driver_counted_lost=lost,
            recovery_ms=round(recovery_ms, 1),
        )


def test_dropout_sets_stale_and_offline_then_clears_them() -> None:
    with link(seed=2) as (_driver, _emu, proxy, seen):
        seen.wait(lambda: seen.health_is(HealthState.OK), 5.0, "OK on a clean link")
        seen.wait(lambda: bool(seen.imu_status) and not seen.imu_status[-1].stale, 3.0, "fresh")
        dropouts0 = seen.imu_status[-1].dropouts
        proxy.update_faults("upstream", loss=1.0)  # the flight controller goes silent
        t_cut = time.monotonic_ns()
        seen.wait(lambda: seen.imu_status[-1].stale, 2.0, "imu flagged stale")
        stale_ms = (time.monotonic_ns() - t_cut) * 1e-6
        seen.wait(lambda: seen.health_is(HealthState.DEGRADED, "imu stale"), 2.0, "DEGRADED")
        seen.wait(lambda: seen.health_is(HealthState.OFFLINE, "heartbeat lost"), 3.0, "OFFLINE")
        offline_ms = (time.monotonic_ns() - t_cut) * 1e-6
        proxy.update_faults("upstream", loss=0.0)
        t_back = time.monotonic_ns()
        seen.wait(lambda: not seen.imu_status[-1].stale, 3.0, "imu fresh again")
        seen.wait(lambda: seen.health_is(HealthState.OK), 3.0, "OK again")
        recovery_ms = (time.monotonic_ns() - t_back) * 1e-6
        assert seen.imu_status[-1].dropouts == dropouts0 + 1
        record(
            link="mavlink",
            level="flight controller silent ~0.7 s",
            stale_after_ms=round(stale_ms, 1),
            offline_after_ms=round(offline_ms, 1),
            recovery_ms=round(recovery_ms, 1),
            dropouts=seen.imu_status[-1].dropouts - dropouts0,
        )
