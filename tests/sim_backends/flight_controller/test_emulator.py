"""The emulator core on simulated time, and the threaded device on a loopback socket."""

import math
import socket
import struct
import time
from collections import Counter

import numpy as np
import pytest

from controller import flight_sim
from controller.scenario_spec import load_scenario, realize
from controller.sensor_models import (
    BaroModelParams,
    CameraModelParams,
    GpsModelParams,
    HeadingModelParams,
    ImuModelParams,
    Noise,
    imu_initial_bias,
    sensor_seed_of,
)
from drivers.mavlink.codec import FrameContext
from drivers.mavlink.framing import Framer, pack
from drivers.mavlink.wire import mavlink, new_mav
from gateway.emulated_cell import cell_sensor_params
from hilmsg.errors import ConfigError, NotReady
from hilmsg.lifecycle import LifecycleState
from sim_backends.flight_controller.emulator import (
    SIM_SEED_MAX,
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


# --- per-flight seeding: the turn-on biases of the offline simulation ---------------------------

K = 0.2  # a cell's length scale


def cell_core(seed=0, **kw):
    cfg = FcEmulatorConfig(seed=seed, frame=FrameContext(), **cell_sensor_params(K), **kw)
    return FcCore(cfg, scripted("figure8"))


def biases(core):
    """The core's turn-on biases, mapped back to the world (lengths / k)."""
    imu = core.imu.bias
    return (
        tuple(a / K for a in imu.accel_B_mps2),
        imu.gyro_B_rad_s,
        core.baro.bias_m / K,
        core.heading.yaw_bias_rad,
    )


def sim_biases(seed):
    """flight_sim.fly's draws for flight ``seed`` (controller/flight_sim.py, fly: from
    ``realize(spec, seed).sensor_seed``) at the world's defaults."""
    noise = Noise(np.random.default_rng(sensor_seed_of(seed)))
    imu = imu_initial_bias(ImuModelParams(), noise)
    baro = BaroModelParams().bias_sigma_m * noise.normal()
    yaw = HeadingModelParams().yaw_bias_sigma_rad * noise.normal()
    return imu.accel_B_mps2, imu.gyro_B_rad_s, baro, yaw


def test_reseed_draws_the_simulation_s_turn_on_biases_at_the_cell_s_scale():
    core = cell_core(seed=1)
    for s in (0, 7, 2**31 - 1000):
        core.reseed(s)
        got, want = biases(core), sim_biases(s)
        assert got[0] == pytest.approx(want[0], rel=1e-12)
        assert got[1] == want[1]
        assert got[2] == pytest.approx(want[2], rel=1e-12) and got[3] == want[3]
        assert core.sensor_seed == s
    assert biases(cell_core(seed=7)) == biases(core_of(7))  # construction seeds the same way


def core_of(seed):
    c = cell_core(seed=0)
    c.reseed(seed)
    return c


def test_reseed_with_the_simulation_s_seed_sequence_gives_fly_s_own_biases(monkeypatch):
    """Against flight_sim.fly itself: its Noise is caught as it draws the IMU's bias."""
    caught = {}

    class Caught(Exception):
        pass

    def catch(p, noise):
        bias = imu_initial_bias(p, noise)
        # fly's next two standard normals: its baro bias, then its yaw bias.
        caught["imu"], caught["next"] = bias, noise.take(2)
        caught["params"] = p
        raise Caught

    monkeypatch.setattr(flight_sim, "imu_initial_bias", catch)
    spec = load_scenario("paper")
    with pytest.raises(Caught):
        flight_sim.fly(spec, seed=3, record=False)
    assert caught["params"] == ImuModelParams()  # the cell's source: the same defaults
    core = cell_core()
    core.reseed(realize(spec, 3).sensor_seed)
    assert biases(core) == biases(core_of(3))  # SIM_SEED = 3: the flight seed's own stream
    accel, gyro, baro, yaw = biases(core)
    assert accel == pytest.approx(caught["imu"].accel_B_mps2, rel=1e-12)
    assert gyro == caught["imu"].gyro_B_rad_s
    assert baro == pytest.approx(spec.sensors.baro.bias_sigma_m * caught["next"][0], rel=1e-12)
    assert yaw == spec.sensors.heading.yaw_bias_sigma_rad * caught["next"][1]


def test_the_same_seed_twice_gives_the_same_streams():
    a, b = cell_core(seed=5), cell_core(seed=9)
    a.reseed(11)
    b.reseed(11)
    fresh = cell_core(seed=11)
    frames = [[c.step(t * MS) for t in range(1500)] for c in (a, b, fresh)]
    assert frames[0] == frames[1] == frames[2]
    other = cell_core(seed=12)
    assert [other.step(t * MS) for t in range(1500)] != frames[0]


def test_one_sensor_s_rate_does_not_change_another_s_noise():
    def imu_payloads(gps_hz):
        core = FcCore(FcEmulatorConfig(seed=4).with_rates(gps=gps_hz), scripted("figure8"))
        out, _ = run(core, 1.0)
        return [m.get_payload() for _, m in out if m.get_type() == "HIGHRES_IMU"]

    assert imu_payloads(5.0) == imu_payloads(10.0)


def test_reseed_refuses_a_seed_numpy_cannot_take():
    core = cell_core()
    with pytest.raises(ConfigError):
        core.reseed(-1)
    with pytest.raises(ConfigError):
        FcEmulatorConfig(seed=-3)


# --- SIM_SEED over MAVLink -----------------------------------------------------------------------


def _bytewise(i):
    return struct.unpack("<f", struct.pack("<i", i))[0]


def param_set(value, ptype=mavlink.MAV_PARAM_TYPE_INT32, pid=b"SIM_SEED", target=(1, 1)):
    msg = mavlink.MAVLink_param_set_message(target[0], target[1], pid, value, ptype)
    return pack(new_mav(255, 190), msg)


def replies(core, data):
    f = Framer(new_mav(255, 190), datagram=True)
    return [m for r in core.handle(data, 5 * MS) for m in f.feed(r)]


def test_param_set_of_sim_seed_reseeds_and_is_acknowledged():
    core = cell_core(seed=1)
    (ack,) = replies(core, param_set(_bytewise(123456)))
    assert ack.get_type() == "PARAM_VALUE"
    assert (ack.param_id, ack.param_type, ack.param_count, ack.param_index) == (
        "SIM_SEED",
        mavlink.MAV_PARAM_TYPE_INT32,
        1,
        0,
    )
    assert struct.unpack("<i", struct.pack("<f", ack.param_value))[0] == 123456
    assert core.sensor_seed == 123456
    assert biases(core) == biases(core_of(123456))
    read = mavlink.MAVLink_param_request_read_message(1, 1, b"SIM_SEED", -1)
    (cur,) = replies(core, pack(new_mav(255, 190), read))
    assert cur.get_type() == "PARAM_VALUE" and cur.param_value == ack.param_value
    listing = mavlink.MAVLink_param_request_list_message(1, 1)
    (only,) = replies(core, pack(new_mav(255, 190), listing))
    assert (only.param_id, only.param_value, only.param_count) == ("SIM_SEED", ack.param_value, 1)
    # The largest seed whose bytes are a finite float32.
    (ack,) = replies(core, param_set(_bytewise(SIM_SEED_MAX)))
    assert core.sensor_seed == SIM_SEED_MAX


@pytest.mark.parametrize(
    ("value", "ptype"),
    [
        (math.nan, mavlink.MAV_PARAM_TYPE_INT32),
        (math.inf, mavlink.MAV_PARAM_TYPE_INT32),
        (_bytewise(-5), mavlink.MAV_PARAM_TYPE_INT32),
        (_bytewise(0x7FC0_0001), mavlink.MAV_PARAM_TYPE_INT32),  # a NaN's bytes
        (42.0, mavlink.MAV_PARAM_TYPE_REAL32),  # not bytewise
    ],
)
def test_a_bad_sim_seed_is_refused_and_changes_nothing(value, ptype):
    core, twin = cell_core(seed=8), cell_core(seed=8)
    run(core, 0.2)
    run(twin, 0.2)
    got = replies(core, param_set(value, ptype))
    text = [m for m in got if m.get_type() == "STATUSTEXT"]
    assert len(text) == 1 and text[0].severity == mavlink.MAV_SEVERITY_WARNING
    assert "SIM_SEED refused" in text[0].text
    (cur,) = [m for m in got if m.get_type() == "PARAM_VALUE"]
    assert cur.param_value == _bytewise(8)  # the seed unchanged
    assert core.sensor_seed == 8 and core.param_refused == 1
    # The same readings after (the replies took sequence numbers: compare the payloads).
    f, g = Framer(new_mav(255, 190), datagram=True), Framer(new_mav(255, 190), datagram=True)
    mine = [
        (m.get_type(), m.get_payload())
        for t in range(200, 700)
        for m in f.feed(b"".join(core.step(t * MS)))
    ]
    theirs = [
        (m.get_type(), m.get_payload())
        for t in range(200, 700)
        for m in g.feed(b"".join(twin.step(t * MS)))
    ]
    assert len(mine) > 100 and mine == theirs


def test_other_params_and_other_targets_are_ignored():
    core = cell_core(seed=8)
    assert replies(core, param_set(_bytewise(3), pid=b"SYSID_THISMAV")) == []
    assert replies(core, param_set(_bytewise(3), target=(2, 1))) == []
    assert replies(core, param_set(_bytewise(3), target=(1, 100))) == []
    assert core.sensor_seed == 8 and core.reseeds == 0


def test_the_device_reseeds_under_its_lock():
    emu = FlightControllerEmulator(
        FcEmulatorConfig(connection="udpout:127.0.0.1:9"), scripted("hover")
    )
    try:
        emu.configure()
        emu.reseed(21)
        assert emu.core.sensor_seed == 21 and emu.core.reseeds == 1
    finally:
        emu.close()


def test_the_cell_s_params_are_the_controller_s_defaults_scaled_to_the_cell():
    p = cell_sensor_params(K)
    imu, gps, baro, cam = ImuModelParams(), GpsModelParams(), BaroModelParams(), CameraModelParams()
    assert isinstance(p["imu"], ImuModelParams) and isinstance(p["camera"], CameraModelParams)
    assert p["imu"].accel_noise_density == pytest.approx(imu.accel_noise_density * K)
    assert p["imu"].accel_bias_sigma_mps2 == pytest.approx(imu.accel_bias_sigma_mps2 * K)
    assert p["imu"].gyro_noise_density == imu.gyro_noise_density  # angles do not scale
    assert p["gps"].sigma_h_m == pytest.approx(gps.sigma_h_m * K)
    assert p["gps"].sigma_vel_mps == pytest.approx(gps.sigma_vel_mps * K)
    assert p["gps"].latency_s == gps.latency_s and p["gps"].rate_hz == gps.rate_hz
    assert p["baro"].bias_walk_m == pytest.approx(baro.bias_walk_m * K)
    assert p["camera"].range_noise_at_1m_m == pytest.approx(cam.range_noise_at_1m_m / K)
    assert p["camera"].max_range_m == pytest.approx(cam.max_range_m * K)
    assert p["camera"].p_BC_m[2] == pytest.approx(cam.p_BC_m[2] * K)
    assert p["camera"].hfov_deg == cam.hfov_deg
    assert p["camera"].frame_loss_exit_p == cam.frame_loss_exit_p
    assert p["heading"] == HeadingModelParams()
    assert p["marker_size_m"] == pytest.approx(FcEmulatorConfig().marker_size_m * K)
    assert p["imu_interval_mean_accel"] is True
