"""The protocol session against the emulator core, on simulated time (no sockets, no sleeps).

GIVEN an emulated flight controller and camera (``FcCore``) and the driver's
session, wired by a scripted link with a fixed one-way delay, WHEN simulated
time runs, THEN the samples, stamps, counters and health are as specified.
"""

import math
from collections import defaultdict
from dataclasses import replace

import pytest

from controller.sensor_models import (
    BaroModelParams,
    CameraModelParams,
    GpsModelParams,
    HeadingModelParams,
    ImuModelParams,
)
from drivers.mavlink.config import MavlinkConfig, StreamSpec
from drivers.mavlink.convert import q_conj, q_rotate
from drivers.mavlink.framing import Framer, pack
from drivers.mavlink.session import MavlinkSession
from drivers.mavlink.wire import mavlink, new_mav
from hilmsg.errors import ConfigError
from hilmsg.health import HealthState
from hilmsg.sensors import ClockSource, GpsFixType
from sim_backends.flight_controller.emulator import FcCore, FcEmulatorConfig
from sim_backends.flight_controller.truth import GRAVITY_MPS2, scripted

MS = 1_000_000
GW = 5_000_000 * MS  # the gateway clock reads t + GW at emulator time t
LATENCY = 300_000  # one-way, ns


def quiet(**kw):
    """An emulator without noise or bias, so values can be checked against the truth."""
    cfg = FcEmulatorConfig(
        imu=ImuModelParams(
            accel_noise_density=0, gyro_noise_density=0, accel_bias_sigma_mps2=0,
            gyro_bias_sigma_rad_s=0, accel_bias_walk=0, gyro_bias_walk=0,
        ),
        gps=GpsModelParams(sigma_h_m=0, sigma_v_m=0, sigma_vel_mps=0),
        baro=BaroModelParams(noise_sigma_m=0, bias_sigma_m=0, bias_walk_m=0),
        camera=CameraModelParams(
            pixel_noise_px=0, range_noise_at_1m_m=0, orientation_noise_at_1m_rad=0,
            frame_loss_enter_p=0, blur_rate_rad_s=1e9,
        ),
        heading=HeadingModelParams(
            yaw_bias_sigma_rad=0, yaw_noise_sigma_rad=0, tilt_noise_sigma_rad=0
        ),
        position_noise_m=0.0,
    )  # fmt: skip
    return replace(cfg, **kw)


class Rig:
    def __init__(self, emu=None, drv=None, truth=None, drop=None, latency=LATENCY):
        self.truth = truth or scripted("hover")
        self.core = FcCore(emu or quiet(), self.truth)
        self.session = MavlinkSession(drv or MavlinkConfig(), datagram=True)
        self.t = 0
        self.latency = latency
        self.samples = defaultdict(list)
        self.drop = drop  # frame index → True to lose it in transit
        self._n = 0

    def run(self, seconds, step_ns=MS):
        end = self.t + round(seconds * 1e9)
        s, c, L = self.session, self.core, self.latency
        while self.t < end:
            t = self.t
            for frame in c.step(t):
                self._n += 1
                if self.drop is not None and self.drop(self._n):
                    continue
                for stream, sample in s.feed(frame, t + GW + L):
                    self.samples[stream].append(sample)
            for out in s.poll(t + GW):
                for reply in c.handle(out, t + L):
                    s.feed(reply, t + GW + 2 * L)
            self.t += step_ns
        return self

    def now(self):
        return self.t + GW


def test_streams_arrive_at_their_rates_and_the_device_is_ok():
    rig = Rig(emu=FcEmulatorConfig()).run(4.0)
    counts = {k: len(v) for k, v in rig.samples.items()}
    assert counts["imu"] == pytest.approx(1000, abs=2)
    assert counts["attitude"] == pytest.approx(200, abs=2)  # ATTITUDE ignored: quaternion fresh
    assert counts["gps"] == pytest.approx(20, abs=1)
    assert counts["baro"] == pytest.approx(200, abs=2)
    assert counts["global_position"] == pytest.approx(40, abs=1)
    assert 80 <= counts["landing_target"] <= 120  # 30 Hz minus loss bursts
    st = {s.stream: s for s in rig.session.stream_statuses(rig.now())}
    assert st["imu"].rate_hz == pytest.approx(250, rel=0.01)
    assert st["gps"].source == "GPS_RAW_INT" and not st["gps"].stale
    h = rig.session.health(rig.now())
    assert h.state == HealthState.OK, h.detail
    assert [s.seq for s in rig.samples["imu"]] == list(range(counts["imu"]))
    link = rig.session.link_status(rig.now())
    assert link.system_id == 1 and link.vehicle_type == mavlink.MAV_TYPE_QUADROTOR
    assert link.bad_bytes == link.crc_errors == link.seq_lost == 0
    assert link.ignored_msgs >= 35  # ATTITUDE while ATTITUDE_QUATERNION is fresh


def test_per_message_rates():
    rig = Rig(emu=FcEmulatorConfig()).run(1.0)
    rig.session.message_rates(rig.now())
    rig.run(2.0)
    rates = rig.session.message_rates(rig.now())
    assert rates["HIGHRES_IMU"] == pytest.approx(250, rel=0.01)
    assert rates["ATTITUDE"] == pytest.approx(10, rel=0.05)  # counted though not published
    assert rates["HEARTBEAT"] == pytest.approx(2, rel=0.01)  # autopilot and camera


def test_timesync_stamps_are_the_measurement_times_on_the_gateway_clock():
    """THEN stamp − GW is the sample time: exact (µs streams) or within 1 ms (ms streams)."""
    rig = Rig().run(2.0)
    link = rig.session.link_status(rig.now())
    assert link.clock_source == ClockSource.TIMESYNC
    assert link.clock_offset_ns == GW - 42 * 10**9  # gateway − boot (42 s uptime at start)
    assert link.timesync_rtt_us == pytest.approx(2 * LATENCY / 1e3)
    period = 4 * MS
    for s in rig.samples["imu"][10:]:
        assert (s.stamp_ns - GW) % period == 0  # on the emulator's 250 Hz grid
        assert s.rx_ns - s.stamp_ns == LATENCY
    for s in rig.samples["baro"][10:]:
        assert 0 <= (s.stamp_ns - GW) % (20 * MS) < MS
    for s in rig.samples["landing_target"]:
        # The camera latency (30–100 ms), sent at the first of the rig's 1 ms steps after it.
        assert 30 * MS <= s.rx_ns - s.stamp_ns - LATENCY <= 101 * MS
    for s in rig.samples["gps"][2:]:
        assert s.rx_ns - s.stamp_ns - LATENCY == pytest.approx(100 * MS, abs=1)


def test_arrival_alignment_without_timesync():
    rig = Rig(drv=MavlinkConfig(timesync_period_s=0.0)).run(2.0)
    assert rig.session.link_status(rig.now()).clock_source == ClockSource.ARRIVAL
    late = [s.stamp_ns - GW - (s.stamp_ns - GW) // (4 * MS) * 4 * MS for s in rig.samples["imu"]]
    assert max(late[10:]) <= LATENCY  # offset absorbs the minimum delay, never more
    assert all(s.stamp_ns <= s.rx_ns for s in rig.samples["imu"])


def test_imu_and_attitude_values_match_the_truth():
    """Noise-free: the IMU reads R_WHᵀ(a + g ẑ) and ω; the attitude is q_WH; all in FLU/ENU."""
    truth = scripted("figure8", moving_deck=True)
    rig = Rig(truth=truth).run(3.0)
    for s in rig.samples["imu"][::25]:
        x = truth.sample((s.stamp_ns - GW) * 1e-9)
        a = x.a_WH_mps2
        f = q_rotate(q_conj(x.q_WH), (a[0], a[1], a[2] + GRAVITY_MPS2))
        assert s.accel_B_mps2 == pytest.approx(f, abs=1e-5)
        assert s.gyro_B_rad_s == pytest.approx(x.omega_H_rad_s, abs=1e-6)
    for s in rig.samples["attitude"][::10]:
        x = truth.sample(math.floor((s.stamp_ns - GW) / MS) * 1e-3)
        dot = abs(sum(p * q for p, q in zip(s.q_WB, x.q_WH, strict=True)))
        assert dot == pytest.approx(1.0, abs=1e-6)


def test_positions_match_the_truth_in_w():
    truth = scripted("figure8", moving_deck=False)
    rig = Rig(truth=truth).run(2.0)
    for s in rig.samples["gps"]:
        x = truth.sample((s.stamp_ns - GW) * 1e-9)
        assert s.fix == GpsFixType.FIX_3D
        assert s.p_W_m == pytest.approx(x.p_WH_m, abs=0.012)
    for s in rig.samples["global_position"]:
        x = truth.sample(round((s.stamp_ns - GW) / MS) * 1e-3)
        assert s.p_W_m == pytest.approx(x.p_WH_m, abs=0.05)
    for s in rig.samples["baro"]:
        x = truth.sample(round((s.stamp_ns - GW) / MS) * 1e-3)
        assert s.altitude_m == pytest.approx(x.p_WH_m[2], abs=0.1)
    for s in rig.samples["landing_target"]:
        x = truth.sample((s.stamp_ns - GW) * 1e-9)
        p_BD = q_rotate(
            q_conj(x.q_WH), tuple(d - h for d, h in zip(x.p_WD_m, x.p_WH_m, strict=True))
        )
        assert s.p_BD_m == pytest.approx(p_BD, abs=1e-4)
        assert s.position_valid and s.orientation_valid


def test_nothing_is_published_before_an_autopilot_heartbeat():
    core_cfg = quiet()
    rig = Rig(emu=core_cfg)
    rig.core.set_stream_enabled("heartbeat", False)
    rig.run(0.5)
    assert not rig.samples
    assert rig.session.health(rig.now()).state == HealthState.OFFLINE
    assert rig.session.foreign > 100
    rig.core.set_stream_enabled("heartbeat", True)
    rig.run(1.5)
    assert rig.samples["imu"]


def test_another_system_is_foreign():
    drv = MavlinkConfig(target_system=7)
    rig = Rig(drv=drv).run(1.0)
    assert not rig.samples
    assert rig.session.foreign == rig.session.rx_msgs


def test_fallback_source_is_used_only_while_the_preferred_one_is_stale():
    emu = quiet().with_rates(scaled_imu=100.0)
    rig = Rig(emu=emu).run(1.0)
    n = len(rig.samples["imu"])
    assert n == pytest.approx(250, abs=2)  # HIGHRES_IMU only
    rig.core.set_stream_enabled("imu", False)
    rig.run(1.0)
    fallback = rig.samples["imu"][n:]
    # HIGHRES_IMU counts as fresh for its stale_after_s (0.1 s): 100 Hz × 0.9 s.
    assert len(fallback) == pytest.approx(90, abs=3)
    st = {s.stream: s for s in rig.session.stream_statuses(rig.now())}
    assert st["imu"].source == "SCALED_IMU"


def test_a_silent_required_stream_is_stale_and_degrades_the_device():
    rig = Rig().run(1.0)
    rig.core.set_stream_enabled("baro", False)
    rig.run(0.6)
    state, detail = rig.session.health_state(rig.now())
    assert state == HealthState.DEGRADED
    assert "baro stale" in detail
    st = {s.stream: s for s in rig.session.stream_statuses(rig.now())}
    assert st["baro"].stale and st["baro"].rate_hz == 0.0
    rig.core.set_stream_enabled("baro", True)
    rig.run(0.2)
    st = {s.stream: s for s in rig.session.stream_statuses(rig.now())}
    assert not st["baro"].stale and st["baro"].dropouts == 1
    assert rig.session.health_state(rig.now())[0] == HealthState.OK


def test_the_state_alone_is_the_states_of_the_full_health():
    # The driver checks for a change of state every 20 ms without the per-stream rates
    # (each sorts its window): the same state, whatever the link does.
    rig = Rig().run(1.0)
    for change in (None, "baro", "heartbeat"):
        if change is not None:
            rig.core.set_stream_enabled(change, False)
        for _ in range(8):
            rig.run(0.5)
            full, detail = rig.session.health_state(rig.now())
            state, short = rig.session.health_state(rig.now(), detail=False)
            assert state == full
            assert short == ("" if full == HealthState.OK else detail)


def test_heartbeat_loss_is_offline():
    rig = Rig().run(1.05)  # heartbeats at 0 and 1 s
    rig.core.set_stream_enabled("heartbeat", False)
    rig.run(3.0)
    assert rig.session.health_state(rig.now())[0] == HealthState.OK
    rig.run(1.0)
    state, detail = rig.session.health_state(rig.now())
    assert state == HealthState.OFFLINE and "heartbeat lost" in detail


def test_gps_dropout_publishes_no_fix_and_degrades():
    rig = Rig().run(1.0)
    rig.core.inject_gps_dropout(rig.t, 2.0)
    rig.run(1.0)
    assert rig.samples["gps"][-1].fix == GpsFixType.NO_FIX
    state, detail = rig.session.health_state(rig.now())
    assert state == HealthState.DEGRADED and "gps NO_FIX" in detail
    rig.run(1.5)
    assert rig.samples["gps"][-1].fix == GpsFixType.FIX_3D
    assert rig.session.health_state(rig.now())[0] == HealthState.OK


def test_camera_blackout_makes_the_target_stale_without_degrading():
    rig = Rig().run(1.0)
    rig.core.inject_camera_blackout(rig.t, 1.0)
    rig.run(0.8)
    st = {s.stream: s for s in rig.session.stream_statuses(rig.now())}
    assert st["landing_target"].stale
    assert rig.session.health_state(rig.now())[0] == HealthState.OK  # the camera is optional
    rig.run(0.6)
    st = {s.stream: s for s in rig.session.stream_statuses(rig.now())}
    assert not st["landing_target"].stale and st["landing_target"].dropouts == 1
    assert rig.core.camera.lost["blackout"] >= 25


def test_required_camera_degrades_when_configured_so():
    streams = tuple(
        replace(s, required=True) if s.name == "landing_target" else s
        for s in MavlinkConfig().streams
    )
    rig = Rig(drv=MavlinkConfig(streams=streams)).run(1.0)
    rig.core.inject_camera_blackout(rig.t, 5.0)
    rig.run(0.8)
    assert "landing_target stale" in rig.session.health_state(rig.now())[1]


def test_reboot_is_detected_and_stamps_stay_right():
    rig = Rig().run(1.5)
    rig.core.reboot(rig.t)
    rig.run(1.5)
    assert rig.session.clock.reboots == 1
    assert rig.session.link_status(rig.now()).reboots == 1
    assert rig.session.clock.stragglers >= 1  # the GPS fix and camera frames in flight
    for s in rig.samples["imu"][-200:]:
        assert s.rx_ns - s.stamp_ns == pytest.approx(LATENCY, abs=1000)


def test_corrupted_wire_is_counted_and_the_rest_still_flows():
    rig = Rig()
    rig.core.set_corruption(garbage_p=0.05, crc_error_p=0.02)
    rig.run(3.0)
    link = rig.session.link_status(rig.now())
    assert link.bad_bytes > 0 and link.crc_errors > 0
    assert len(rig.samples["imu"]) > 0.95 * 750
    assert rig.session.health(rig.now()).rx_bad == link.crc_errors + link.bad_frames


def test_lost_frames_show_as_sequence_loss():
    rig = Rig(drop=lambda n: n % 20 == 0).run(2.0)
    lost, expected = rig.session.seq_totals()
    assert lost / expected == pytest.approx(0.05, abs=0.01)
    rig.session.health(rig.now())
    rig.run(1.0)
    h = rig.session.health(rig.now())
    assert h.loss_ratio == pytest.approx(0.05, abs=0.01)
    assert h.state == HealthState.DEGRADED and "lost" in h.detail


def test_rate_requests_are_sent_and_obeyed():
    drv = MavlinkConfig(
        request_rates=True, rate_requests=(("HIGHRES_IMU", 500.0), ("GPS_RAW_INT", 10.0))
    )
    rig = Rig(drv=drv).run(0.5)
    assert rig.core.rates["imu"] == pytest.approx(500.0)
    assert rig.core.rates["gps"] == pytest.approx(10.0)
    assert rig.session.acks == 2
    n = len(rig.samples["imu"])
    rig.run(1.0)
    assert len(rig.samples["imu"]) - n == pytest.approx(500, abs=2)


def test_the_flight_controllers_timesync_requests_are_answered():
    s = MavlinkSession(MavlinkConfig(target_system=1), datagram=True)
    fc = new_mav(1, 1)
    s.feed(pack(fc, mavlink.MAVLink_timesync_message(0, 42)), 1000)
    (reply,) = s.take_outgoing()
    (m,) = Framer(new_mav(1, 1), datagram=True).feed(reply)
    assert (m.tc1, m.ts1) == (1000, 42)


def test_unix_time_usec_is_aligned_too():
    emu = quiet(unix_time_usec=True)
    rig = Rig(emu=emu).run(2.0)
    for s in rig.samples["imu"][-50:]:
        assert 0 <= s.rx_ns - s.stamp_ns <= LATENCY + 1000


def test_config_refuses_nonsense():
    for bad in (
        {"system_id": 0},
        {"target_system": 300},
        {"heartbeat_timeout_s": 0.0},
        {"timesync_period_s": -1.0},
        {"rate_requests": (("NO_SUCH_MESSAGE", 5.0),)},
        {"rate_requests": (("HIGHRES_IMU", 0.0),)},
        {"max_seq_loss_ratio": 2.0},
    ):
        with pytest.raises(ConfigError):
            MavlinkConfig(**bad)
    with pytest.raises(ConfigError):
        StreamSpec("wind", 1.0, 1.0, True)
    with pytest.raises(ConfigError):
        MavlinkConfig(streams=(StreamSpec("imu", 1, 1, True), StreamSpec("imu", 1, 1, True)))
