"""The emulator core on simulated time, and the threaded device on a loopback socket."""

import socket
import time
from collections import Counter

import pytest

from drivers.mavlink.framing import Framer, pack
from drivers.mavlink.wire import mavlink, new_mav
from hilmsg.errors import ConfigError, NotReady
from hilmsg.lifecycle import LifecycleState
from sim_backends.flight_controller.emulator import (
    FcCore,
    FcEmulatorConfig,
    FlightControllerEmulator,
)
from sim_backends.flight_controller.truth import scripted

MS = 1_000_000


def run(core, seconds, step=MS):
    """All frames sent over ``seconds`` of emulator time, decoded, with their send times."""
    f = Framer(new_mav(255, 191), datagram=True)
    out = []
    t = 0
    while t < round(seconds * 1e9):
        for frame in core.step(t):
            out.extend((t, m) for m in f.feed(frame))
        t += step
    return out, f


def test_rates_and_components():
    core = FcCore(FcEmulatorConfig(), scripted("hover"))
    out, f = run(core, 4.0)
    n = Counter(m.get_type() for _, m in out)
    assert n["HIGHRES_IMU"] == 1000
    assert n["ATTITUDE_QUATERNION"] == 200 and n["ATTITUDE"] == 40
    assert n["SCALED_PRESSURE"] == 200 and n["GLOBAL_POSITION_INT"] == 40
    assert n["GPS_RAW_INT"] == 20  # fixes at 0, 0.2, ... 3.8 s, each sent 0.1 s later
    assert n["HEARTBEAT"] == 8  # autopilot and camera, 1 Hz each
    assert 90 <= n["LANDING_TARGET"] <= 120
    assert n["SCALED_IMU"] == 0
    assert f.bad_bytes == f.crc_errors == 0
    comps = {(m.get_type(), m.get_srcComponent()) for _, m in out}
    assert ("LANDING_TARGET", mavlink.MAV_COMP_ID_CAMERA) in comps
    assert ("HIGHRES_IMU", mavlink.MAV_COMP_ID_AUTOPILOT1) in comps


def test_same_seed_same_bytes_other_seed_other_noise():
    def frames(seed):
        core = FcCore(FcEmulatorConfig(seed=seed), scripted("figure8"))
        return [core.step(t * MS) for t in range(1500)]

    assert frames(3) == frames(3)
    assert frames(3) != frames(4)


def test_samples_are_stamped_on_the_boot_clock_at_their_nominal_times():
    core = FcCore(FcEmulatorConfig(boot_offset_s=10.0), scripted("hover"))
    out, _ = run(core, 1.0)
    imu = [(t, m) for t, m in out if m.get_type() == "HIGHRES_IMU"]
    assert [m.time_usec for _, m in imu[:3]] == [10_000_000, 10_004_000, 10_008_000]
    for t, m in imu:
        assert m.time_usec * 1000 - 10**10 <= t  # never sent before it was measured
    targets = [(t, m) for t, m in out if m.get_type() == "LANDING_TARGET"]
    lat = [t - (m.time_usec * 1000 - 10**10) for t, m in targets]
    assert min(lat) >= 30 * MS - MS and max(lat) <= 100 * MS + MS
    assert [m.time_usec for _, m in targets] == sorted(m.time_usec for _, m in targets)


def test_timesync_and_message_interval_requests_are_answered():
    core = FcCore(FcEmulatorConfig(boot_offset_s=1.0), scripted("hover"))
    gw = new_mav(255, 191)
    f = Framer(new_mav(255, 191), datagram=True)
    (reply,) = core.handle(pack(gw, mavlink.MAVLink_timesync_message(0, 777)), 5 * MS)
    (m,) = f.feed(reply)
    assert (m.tc1, m.ts1) == (1_005_000_000, 777)
    cmd = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 105.0, 2000.0, 0, 0, 0, 0, 0
    )
    (ack,) = f.feed(core.handle(pack(gw, cmd), 0)[0])
    assert (ack.command, ack.result) == (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0)
    assert core.rates["imu"] == pytest.approx(500.0)
    off = mavlink.MAVLink_command_long_message(1, 1, 511, 0, 30.0, -1.0, 0, 0, 0, 0, 0)
    f.feed(core.handle(pack(gw, off), 0)[0])
    assert core.rates["attitude"] == 0.0
    unknown = mavlink.MAVLink_command_long_message(1, 1, 511, 0, 1.0, 1000.0, 0, 0, 0, 0, 0)
    (ack,) = f.feed(core.handle(pack(gw, unknown), 0)[0])
    assert ack.result == mavlink.MAV_RESULT_DENIED
    other = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1.0, 0, 0, 0, 0, 0, 0)
    (ack,) = f.feed(core.handle(pack(gw, other), 0)[0])
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED


def test_reboot_restarts_the_boot_clock_and_sequence():
    core = FcCore(FcEmulatorConfig(), scripted("hover"))
    run(core, 0.1)
    core.reboot(100 * MS)
    frames = core.step(100 * MS)
    msgs = Framer(new_mav(255, 191), datagram=True).feed(b"".join(frames))
    assert core.boot_ns(100 * MS) == 0
    autopilot = [m for m in msgs if m.get_srcComponent() == 1]
    assert autopilot[0].get_type() == "HEARTBEAT" and autopilot[0].get_seq() == 0
    # The autopilot's queued GPS fix died with it; the camera's frames in flight did not.
    assert not any(m.get_type() == "GPS_RAW_INT" for m in msgs)
    assert any(c == "camera" for *_, c in core._delayed) or core.sent["landing_target"] == 0


def test_a_stall_sends_a_bounded_backlog_and_counts_the_rest():
    core = FcCore(FcEmulatorConfig(max_backlog_s=0.05), scripted("hover"))
    core.step(0)
    frames = core.step(1000 * MS)  # the thread was late by a second
    n_imu = sum(
        m.get_type() == "HIGHRES_IMU"
        for m in Framer(new_mav(255, 191), datagram=True).feed(b"".join(frames))
    )
    assert n_imu == pytest.approx(0.05 * 250, abs=1)
    assert core.missed > 200


def test_silenced_streams_and_corruption():
    core = FcCore(FcEmulatorConfig(), scripted("hover"))
    core.set_stream_enabled("gps", False)
    core.set_corruption(garbage_p=0.2, crc_error_p=0.1)
    out, f = run(core, 1.0)
    assert not any(m.get_type() == "GPS_RAW_INT" for _, m in out)
    assert f.bad_bytes > 0 and f.crc_errors > 0
    with pytest.raises(ConfigError):
        core.set_corruption(2.0)
    with pytest.raises(ConfigError):
        core.set_stream_enabled("radar", True)
    with pytest.raises(ConfigError):
        core.set_rate("imu", -1.0)


def test_unix_time_usec_option():
    core = FcCore(FcEmulatorConfig(unix_time_usec=True), scripted("hover"))
    out, _ = run(core, 0.1)
    imu = next(m for _, m in out if m.get_type() == "HIGHRES_IMU")
    assert imu.time_usec == 1_700_000_000 * 10**6


def test_config_refuses_nonsense():
    with pytest.raises(ConfigError):
        FcEmulatorConfig(rates={"sonar": 1.0})
    with pytest.raises(ConfigError):
        FcEmulatorConfig(system_id=0)
    with pytest.raises(ConfigError):
        FcEmulatorConfig(rates={"imu": 5000.0})
    with pytest.raises(ConfigError, match="UDP only"):
        FlightControllerEmulator(
            FcEmulatorConfig(connection="tcp:127.0.0.1:5760"), scripted("hover")
        ).configure()


@pytest.mark.integration
def test_the_device_streams_over_loopback_and_answers_timesync():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    port = rx.getsockname()[1]
    emu = FlightControllerEmulator(
        FcEmulatorConfig(connection=f"udpout:127.0.0.1:{port}"), scripted("hover")
    )
    with pytest.raises(NotReady):
        _ = emu.core
    try:
        emu.activate()
        assert emu.state == LifecycleState.ACTIVE
        f = Framer(new_mav(255, 191), datagram=True)
        seen = Counter()
        deadline = time.monotonic() + 5.0
        while seen["HIGHRES_IMU"] < 50 and time.monotonic() < deadline:
            data, src = rx.recvfrom(65535)
            seen.update(m.get_type() for m in f.feed(data))
        assert seen["HIGHRES_IMU"] >= 50 and seen["HEARTBEAT"] >= 1
        rx.sendto(pack(new_mav(255, 191), mavlink.MAVLink_timesync_message(0, 99)), src)
        while time.monotonic() < deadline:
            msgs = f.feed(rx.recvfrom(65535)[0])
            ts = [m for m in msgs if m.get_type() == "TIMESYNC"]
            if ts:
                assert ts[0].ts1 == 99 and ts[0].tc1 > 42 * 10**9
                break
        else:
            pytest.fail("no TIMESYNC reply")
        emu.inject_gps_dropout(1.0)
        emu.set_rate("imu", 100.0)
        emu.reboot()
        assert emu.core.reboots == 1
    finally:
        emu.close()
        emu.deactivate()  # idempotent after close
        rx.close()
    assert emu.state == LifecycleState.CLOSED
    assert not emu.error
