"""The driver against the emulator over UDP on 127.0.0.1 (OS-chosen ports), bounded in time.

Synchronisation is by condition variables fed from the bus callbacks, never by
sleeping; every wait has a deadline.
"""

import os
import re
import signal
import socket
import subprocess
import sys
import threading
from collections import defaultdict
from dataclasses import replace

import pytest

from drivers.mavlink.config import MavlinkConfig
from drivers.mavlink.driver import MavlinkDriver, link_status_key, stream_status_key
from drivers.mavlink.framing import pack
from drivers.mavlink.wire import mavlink, new_mav
from hilmsg.bus import InMemoryBus
from hilmsg.errors import ConfigError
from hilmsg.health import DeviceHealth, HealthState
from hilmsg.keys import Keys
from hilmsg.lifecycle import LifecycleState
from hilmsg.sensors import (
    AttitudeSample,
    BaroSample,
    GlobalPositionEstimate,
    GpsFix,
    GpsFixType,
    ImuSample,
    LandingTargetFix,
    MavlinkLinkStatus,
    SensorStreamStatus,
)
from sim_backends.flight_controller.emulator import FcEmulatorConfig, FlightControllerEmulator
from sim_backends.flight_controller.truth import scripted
from tests.procs import reap

pytestmark = pytest.mark.integration

TYPES = {
    "imu": ImuSample,
    "attitude": AttitudeSample,
    "gps": GpsFix,
    "baro": BaroSample,
    "global_position": GlobalPositionEstimate,
    "landing_target": LandingTargetFix,
}
KEYS = Keys("test")


class Collector:
    def __init__(self, bus):
        self.cond = threading.Condition()
        self.samples = defaultdict(list)
        self.health: list[DeviceHealth] = []
        self.link: list[MavlinkLinkStatus] = []
        self.status: list[SensorStreamStatus] = []
        for name, cls in TYPES.items():
            bus.subscribe(KEYS.sensor(name), cls, self._on(self.samples[name]))
        bus.subscribe(KEYS.health("mavlink"), DeviceHealth, self._on(self.health))
        bus.subscribe(link_status_key(KEYS), MavlinkLinkStatus, self._on(self.link))
        bus.subscribe(stream_status_key(KEYS, "imu"), SensorStreamStatus, self._on(self.status))

    def _on(self, store):
        def cb(msg, rx_ns):
            with self.cond:
                store.append(msg)
                self.cond.notify_all()

        return cb

    def wait(self, predicate, timeout=5.0):
        with self.cond:
            assert self.cond.wait_for(predicate, timeout), "condition not met in time"

    def state(self):
        return self.health[-1].state if self.health else None


@pytest.fixture
def rig():
    bus = InMemoryBus()
    col = Collector(bus)
    cfg = MavlinkConfig(
        connection="udpin:127.0.0.1:0", heartbeat_timeout_s=0.6, health_period_s=0.2
    )
    driver = MavlinkDriver(cfg, bus, KEYS)
    driver.configure()
    host, port = driver.local_address
    # Heartbeats at 5 Hz so a 0.6 s heartbeat timeout keeps the tests short yet unambiguous.
    emu_cfg = FcEmulatorConfig(connection=f"udpout:{host}:{port}", seed=1).with_rates(heartbeat=5.0)
    emu = FlightControllerEmulator(emu_cfg, scripted("hover"))
    driver.activate()
    emu.activate()
    try:
        yield driver, emu, col
    finally:
        emu.close()
        driver.close()


def test_every_stream_flows_stamped_on_the_gateway_clock(rig):
    driver, emu, col = rig
    col.wait(lambda: all(len(col.samples[n]) >= 3 for n in TYPES) and col.state() == HealthState.OK)
    # Stamped on the gateway clock: never after the arrival, and shortly before it. The
    # bound is on the median: one sample held up by the machine (a 325 ms stall seen once
    # in a full run on a 2-core VM) is scheduling, not stamping.
    lat = sorted(s.rx_ns - s.stamp_ns for s in col.samples["imu"][5:])
    assert lat[0] >= 0 and lat[len(lat) // 2] < 10_000_000
    for s in col.samples["landing_target"]:
        assert 25_000_000 <= s.rx_ns - s.stamp_ns < 200_000_000
    col.wait(lambda: col.link and col.link[-1].clock_source == 2)  # TIMESYNC
    link = col.link[-1]
    assert link.system_id == 1 and link.timesync_rtt_us is not None
    # gateway − autopilot boot clock, within half the round trip of the sample used.
    tolerance_ns = link.timesync_rtt_us * 500 + 100_000
    assert link.clock_offset_ns == pytest.approx(emu.start_ns - 42 * 10**9, abs=tolerance_ns)
    col.wait(lambda: col.status and col.status[-1].rate_hz > 200)
    assert driver.state == LifecycleState.ACTIVE and driver.error == ""


def test_faults_are_flagged_and_recovered(rig):
    _, emu, col = rig
    col.wait(lambda: col.state() == HealthState.OK)
    emu.inject_gps_dropout(1.0)
    col.wait(lambda: col.samples["gps"] and col.samples["gps"][-1].fix == GpsFixType.NO_FIX)
    col.wait(lambda: col.state() == HealthState.DEGRADED and "gps" in col.health[-1].detail)
    col.wait(
        lambda: col.samples["gps"][-1].fix == GpsFixType.FIX_3D and col.state() == HealthState.OK
    )
    emu.set_heartbeat_enabled(False)
    col.wait(lambda: col.state() == HealthState.OFFLINE)
    assert "heartbeat lost" in col.health[-1].detail
    emu.set_heartbeat_enabled(True)
    col.wait(lambda: col.state() == HealthState.OK)


def test_garbage_on_the_wire_is_counted_and_data_keeps_flowing(rig):
    _, emu, col = rig
    col.wait(lambda: col.state() == HealthState.OK)
    emu.set_corruption(garbage_p=0.1, crc_error_p=0.05)
    n = len(col.samples["imu"])
    col.wait(lambda: col.link and col.link[-1].crc_errors > 5 and col.link[-1].bad_bytes > 50)
    col.wait(lambda: len(col.samples["imu"]) > n + 100)


def test_lifecycle_and_final_health():
    bus = InMemoryBus()
    col = Collector(bus)
    driver = MavlinkDriver(MavlinkConfig(connection="udpin:127.0.0.1:0"), bus, KEYS)
    assert driver.state == LifecycleState.UNCONFIGURED
    driver.activate()  # configures on the way
    driver.activate()
    col.wait(lambda: col.state() == HealthState.OFFLINE)
    assert "no heartbeat" in col.health[-1].detail
    driver.deactivate()
    driver.deactivate()
    assert driver.state == LifecycleState.INACTIVE
    assert col.health[-1].detail == "driver stopped"
    driver.close()
    assert driver.state == LifecycleState.CLOSED
    with pytest.raises(ConfigError):
        MavlinkDriver(MavlinkConfig(connection="bogus"), bus, KEYS).configure()


def test_a_stream_link_that_drops_is_reported_and_reopened():
    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(5.0)
    port = server.getsockname()[1]
    bus = InMemoryBus()
    col = Collector(bus)
    cfg = MavlinkConfig(connection=f"tcp:127.0.0.1:{port}", reconnect_s=0.1, health_period_s=0.1)
    driver = MavlinkDriver(cfg, bus, KEYS)
    fc = new_mav(1, 1)
    hb = mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3)
    try:
        driver.activate()
        conn, _ = server.accept()
        conn.sendall(pack(fc, hb))
        col.wait(lambda: bool(col.link) and col.link[-1].system_id == 1)
        conn.close()
        col.wait(lambda: col.state() == HealthState.FAULT)
        assert f"tcp:127.0.0.1:{port}" in col.health[-1].detail  # closed or reset by the peer
        conn, _ = server.accept()  # the driver reconnects
        with conn:
            conn.sendall(pack(fc, hb))
            col.wait(lambda: col.state() != HealthState.FAULT)
    finally:
        driver.close()
        server.close()


def _free_tcp_port():
    # The one place a port is not handed over by the OS to its user directly: Zenoh
    # cannot report the port it bound, so the listener's port is chosen here.
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_cli_publishes_on_zenoh_and_stops_on_sigterm():
    from hilmsg.bus import BusConfig, ZenohBus

    zport = _free_tcp_port()
    sub = ZenohBus(BusConfig(listen=(f"tcp/127.0.0.1:{zport}",)))
    got = threading.Event()
    imu = []

    def on_imu(msg, rx_ns):
        imu.append(msg)
        got.set()

    sub.subscribe(KEYS.sensor("imu"), ImuSample, on_imu)
    cmd = [
        sys.executable, "-m", "gateway.cli", "driver", "mavlink",
        "--connection", "udpin:127.0.0.1:0", "--cell", KEYS.cell,
        "--zenoh-listen", "tcp/127.0.0.1:0", "--zenoh-connect", f"tcp/127.0.0.1:{zport}",
        "--status-every", "0", "--duration", "60",
    ]  # fmt: skip
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=env)
    emu = None
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        m = re.search(r"bound 127\.0\.0\.1:(\d+)", line)
        assert m, line
        emu = FlightControllerEmulator(
            FcEmulatorConfig(connection=f"udpout:127.0.0.1:{m.group(1)}"), scripted("hover")
        )
        emu.activate()
        assert got.wait(20.0), "no IMU sample over Zenoh"
        assert imu[0].accel_B_mps2[2] == pytest.approx(9.8, abs=0.5)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10.0) == 0
    finally:
        if emu is not None:
            emu.close()
        reap(proc)
        sub.close()


def test_config_replace_keeps_validation():
    with pytest.raises(ConfigError):
        replace(MavlinkConfig(), system_id=0)
