"""The MAVLink protocol session: bytes in, stamped SI samples and replies out. No sockets.

The driver hands in what arrived (``feed(data, rx_ns)``) and asks, now and
then, for what is due (``poll(now_ns)``); both take the time from the caller,
so the session runs the same on the gateway's clock or on simulated time. It

* frames and decodes the bytes (:class:`~drivers.mavlink.framing.Framer`),
  counting every refused byte, CRC error and unknown message;
* follows one flight controller (the configured system, or the first
  autopilot heartbeat), counting messages of other systems as foreign and
  gaps in its sequence numbers as loss;
* converts each used message with :mod:`drivers.mavlink.codec` and stamps it
  on the gateway clock (:class:`~drivers.mavlink.clock.ClockAligner`);
* answers TIMESYNC requests, sends its own TIMESYNC requests, a HEARTBEAT,
  and optionally MAV_CMD_SET_MESSAGE_INTERVAL requests (:meth:`poll`,
  :meth:`take_outgoing`);
* tracks every stream's rate, age and latency, and the heartbeat, and
  derives :class:`~hilmsg.health.DeviceHealth`.

Before the first heartbeat of a flight controller nothing is published (the
session does not know whose data it would be) and the health is OFFLINE.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from drivers.mavlink import codec
from drivers.mavlink.clock import ClockAligner, ClockKind, Observation, classify_time_usec
from drivers.mavlink.config import STREAM_SOURCES, MavlinkConfig, StreamSpec, message_id
from drivers.mavlink.framing import Framer, pack
from drivers.mavlink.wire import MAVLinkMessage, mavlink, new_mav
from hilmsg.codec import Message
from hilmsg.health import DeviceHealth, HealthState
from hilmsg.sensors import (
    ClockSource,
    GpsFix,
    MavlinkLinkStatus,
    SensorStreamStatus,
)
from hilmsg.stats import PeriodStats, SequenceTracker

Output = tuple[str, Message]
"""A converted sample and the stream (topic) it belongs to."""

_TIMESYNC_OUTSTANDING = 32
_SIM_SEED_RETRY_NS = 250_000_000  # PARAM_SET SIM_SEED resent until acknowledged ...
_SIM_SEED_TRIES = 4  # ... this many times; then the flight controller does not take it


class StreamMonitor:
    """Rate, age, latency and dropouts of one stream (arrival times on the gateway clock)."""

    def __init__(self, spec: StreamSpec) -> None:
        self.spec = spec
        self._stale_ns = int(spec.stale_after_s * 1e9)
        self._late_ns = int(spec.max_latency_s * 1e9)
        self.source = ""
        self.count = 0
        self.late = 0
        self.dropouts = 0
        self.last_rx_ns: int | None = None
        self.periods = PeriodStats(window=512)
        self._latency_ns: deque[int] = deque(maxlen=128)

    def on_sample(self, source: str, stamp_ns: int, rx_ns: int) -> None:
        if self.last_rx_ns is not None and rx_ns - self.last_rx_ns > self._stale_ns:
            self.dropouts += 1
            self.periods.reset()  # a gap is not a period
        self.source = source
        self.count += 1
        self.last_rx_ns = rx_ns
        self.periods.add(rx_ns)
        latency = rx_ns - stamp_ns
        self._latency_ns.append(latency)
        if latency > self._late_ns:
            self.late += 1

    def stale(self, now_ns: int) -> bool:
        return self.last_rx_ns is None or now_ns - self.last_rx_ns > self._stale_ns

    def age_s(self, now_ns: int) -> float | None:
        return None if self.last_rx_ns is None else (now_ns - self.last_rx_ns) * 1e-9

    def latency_ms_median(self) -> float | None:
        if not self._latency_ns:
            return None
        s = sorted(self._latency_ns)
        return s[len(s) // 2] * 1e-6

    def status(self, now_ns: int, seq: int) -> SensorStreamStatus:
        return SensorStreamStatus(
            stamp_ns=now_ns,
            seq=seq,
            stream=self.spec.name,
            source=self.source,
            count=self.count,
            rate_hz=0.0 if self.stale(now_ns) else self.periods.rate_hz,
            age_s=self.age_s(now_ns),
            latency_ms_median=self.latency_ms_median(),
            stale=self.stale(now_ns),
            late=self.late,
            dropouts=self.dropouts,
        )


@dataclass
class _Heartbeat:
    system_id: int = 0
    component_id: int = 0
    autopilot: int = 0
    vehicle_type: int = 0
    system_status: int = 0
    last_rx_ns: int | None = None
    count: int = 0


_Decoder = Callable[[MAVLinkMessage, int, int, int], Message | None]


class MavlinkSession:
    """One MAVLink link's protocol state (see the module docstring)."""

    def __init__(self, config: MavlinkConfig, datagram: bool) -> None:
        self.config = cfg = config
        self.mav = new_mav(cfg.system_id, cfg.component_id)
        self.framer = Framer(self.mav, datagram=datagram)
        self.clock = ClockAligner(cfg.clock)
        self.streams: dict[str, StreamMonitor] = {s.name: StreamMonitor(s) for s in cfg.streams}
        self.heartbeat = _Heartbeat()
        self.target_system = cfg.target_system
        self._seq: dict[tuple[int, int], SequenceTracker] = {}
        self._pub_seq: dict[str, int] = dict.fromkeys(self.streams, 0)
        self._source_seen: dict[str, int] = {}
        self.msg_counts: dict[str, int] = {}
        self.rx_msgs = 0
        self.ignored = 0
        self.invalid = 0
        self.foreign = 0
        self.tx_msgs = 0
        self.acks = 0
        self.last_gps_fix: GpsFix | None = None
        self.link_error = ""
        self._outbox: list[bytes] = []
        self._timesync_sent: deque[int] = deque(maxlen=_TIMESYNC_OUTSTANDING)
        self._next_heartbeat_ns: int | None = None
        self._next_timesync_ns: int | None = None
        self._rates_requested = False
        # The emulated flight controller's noise seed for the next flight (request_sim_seed):
        # (seed, tries so far, next try ns); the outcome in sim_seed_state.
        self._sim_seed: tuple[int, int, int] | None = None
        self._sim_seed_request: int | None = None  # set by any thread, taken by poll()
        self.sim_seed_acked: int | None = None
        self.sim_seed_state = ""  # "", "pending", "acknowledged", "not acknowledged"
        self._status_seq = 0
        self._health_seq = 0
        self._health_prev: tuple[int, int, int, int] | None = None  # t, rx, lost, expected
        self._rates_prev: tuple[int, dict[str, int]] | None = None
        self._handlers: dict[str, Callable[[MAVLinkMessage, int], Output | None]] = {
            "HIGHRES_IMU": self._stream_handler("imu", codec.imu_from_highres, _usec),
            "SCALED_IMU": self._stream_handler("imu", codec.imu_from_scaled, _boot_ms),
            "ATTITUDE_QUATERNION": self._stream_handler(
                "attitude", codec.attitude_from_quaternion, _boot_ms
            ),
            "ATTITUDE": self._stream_handler("attitude", codec.attitude_from_euler, _boot_ms),
            "GPS_RAW_INT": self._stream_handler("gps", self._ctx(codec.gps_from_raw_int), _usec),
            "GLOBAL_POSITION_INT": self._stream_handler(
                "global_position", self._ctx(codec.global_position_from_int), _boot_ms
            ),
            "SCALED_PRESSURE": self._stream_handler(
                "baro", self._ctx(codec.baro_from_scaled_pressure), _boot_ms
            ),
            "LANDING_TARGET": self._stream_handler(
                "landing_target", codec.landing_target_from, _usec
            ),
        }

    # --- input ---------------------------------------------------------------------------------
    def feed(self, data: bytes | bytearray, rx_ns: int) -> list[Output]:
        """Frame, decode and handle ``data`` that arrived at ``rx_ns`` (gateway clock)."""
        out: list[Output] = []
        for msg in self.framer.feed(data):
            r = self.handle(msg, rx_ns)
            if r is not None:
                out.append(r)
        return out

    def handle(self, msg: MAVLinkMessage, rx_ns: int) -> Output | None:
        """One decoded message; returns the converted sample, if it makes one."""
        self.rx_msgs += 1
        name: str = msg.get_type()
        self.msg_counts[name] = self.msg_counts.get(name, 0) + 1
        sysid = msg.get_srcSystem()
        compid = msg.get_srcComponent()
        if name == "HEARTBEAT":
            self._on_heartbeat(msg, sysid, compid, rx_ns)
        if self.target_system == 0 or sysid != self.target_system:
            self.foreign += 1
            return None
        key = (sysid, compid)
        tracker = self._seq.get(key)
        if tracker is None:
            tracker = self._seq[key] = SequenceTracker(modulus=256)
        tracker.add(msg.get_seq())
        handler = self._handlers.get(name)
        if handler is not None:
            return handler(msg, rx_ns)
        if name == "TIMESYNC":
            self._on_timesync(msg, sysid, compid, rx_ns)
        elif name == "COMMAND_ACK":
            if int(msg.command) == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.acks += 1
        elif name == "PARAM_VALUE" and codec.param_id(msg) == codec.SIM_SEED_PARAM:
            self._on_sim_seed_value(msg)
        elif name != "HEARTBEAT":
            self.ignored += 1
        return None

    def _ctx(
        self, f: Callable[[MAVLinkMessage, codec.FrameContext, int, int, int], Message | None]
    ) -> _Decoder:
        ctx = self.config.frame

        def decode(msg: MAVLinkMessage, stamp: int, rx: int, seq: int) -> Message | None:
            return f(msg, ctx, stamp, rx, seq)

        return decode

    def _stream_handler(
        self,
        stream: str,
        decode: _Decoder,
        sender_time: Callable[[MAVLinkMessage], tuple[int, ClockKind] | None],
    ) -> Callable[[MAVLinkMessage, int], Output | None]:
        monitor = self.streams.get(stream)
        sources = STREAM_SOURCES[stream]

        def handle(msg: MAVLinkMessage, rx_ns: int) -> Output | None:
            if monitor is None:
                self.ignored += 1
                return None
            name: str = msg.get_type()
            self._source_seen[name] = rx_ns
            # Ignore a fallback source while a preferred one is fresh.
            stale_ns = monitor._stale_ns
            for preferred in sources:
                if preferred == name:
                    break
                seen = self._source_seen.get(preferred)
                if seen is not None and rx_ns - seen <= stale_ns:
                    self.ignored += 1
                    return None
            st = sender_time(msg)
            if st is None:
                stamp = rx_ns
            else:
                seen = self.clock.observe(st[0], st[1], rx_ns)
                if seen == Observation.STRAGGLER:
                    self.ignored += 1
                    return None
                if seen == Observation.REBOOT:
                    self._on_reboot()
                stamp = self.clock.stamp(st[0], st[1], rx_ns)
            try:
                sample = decode(msg, stamp, rx_ns, self._pub_seq[stream])
            except (ValueError, OverflowError, ZeroDivisionError):
                sample = None
            if sample is None:
                self.invalid += 1
                return None
            self._pub_seq[stream] += 1
            monitor.on_sample(name, stamp, rx_ns)
            if isinstance(sample, GpsFix):
                self.last_gps_fix = sample
            return stream, sample

        return handle

    def _on_heartbeat(self, msg: MAVLinkMessage, sysid: int, compid: int, rx_ns: int) -> None:
        autopilot = int(msg.autopilot)
        if autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            return  # a GCS, camera or other non-autopilot component
        if self.target_system == 0:
            self.target_system = sysid
        if sysid != self.target_system:
            return
        hb = self.heartbeat
        hb.system_id, hb.component_id = sysid, compid
        hb.autopilot, hb.vehicle_type = autopilot, int(msg.type)
        hb.system_status = int(msg.system_status)
        hb.last_rx_ns = rx_ns
        hb.count += 1

    def _on_timesync(self, msg: MAVLinkMessage, sysid: int, compid: int, rx_ns: int) -> None:
        tc1, ts1 = int(msg.tc1), int(msg.ts1)
        if tc1 == 0:
            # A request from the flight controller: answer with our clock.
            self._send(mavlink.MAVLink_timesync_message(rx_ns, ts1))
            return
        if ts1 in self._timesync_sent:
            self._timesync_sent.remove(ts1)
            self.clock.on_timesync(ts1, tc1, rx_ns)

    def _on_sim_seed_value(self, msg: MAVLinkMessage) -> None:
        pending = self._sim_seed
        if msg.param_type != mavlink.MAV_PARAM_TYPE_INT32:
            self.invalid += 1
            return
        value = codec.int32_from_param_value(float(msg.param_value))
        if pending is not None and value == pending[0]:
            self._sim_seed = None
            self.sim_seed_acked = value
            self.sim_seed_state = "acknowledged"

    def request_sim_seed(self, seed: int) -> None:
        """Ask the flight controller (an emulated one: ``SIM_SEED``) to draw its sensor noise
        from ``seed`` from now on: PARAM_SET, resent until its PARAM_VALUE comes back. Any
        thread; sent by the next :meth:`poll` once a heartbeat names the flight controller.
        A real autopilot has no SIM_SEED: after the retries the state reads "not
        acknowledged" and nothing else changes."""
        if not 0 <= seed <= codec.SIM_SEED_MAX:
            raise ValueError(f"SIM_SEED {seed}: must be within 0..{codec.SIM_SEED_MAX}")
        self._sim_seed_request = seed

    def _poll_sim_seed(self, now_ns: int) -> None:
        req = self._sim_seed_request
        if req is not None:
            self._sim_seed_request = None
            self._sim_seed = (req, 0, now_ns)
            self.sim_seed_state = "pending"
        pending = self._sim_seed
        if pending is None or now_ns < pending[2]:
            return
        seed, tries, _ = pending
        if tries >= _SIM_SEED_TRIES:
            self._sim_seed = None
            self.sim_seed_state = "not acknowledged"
            return
        hb = self.heartbeat
        self._send(
            mavlink.MAVLink_param_set_message(
                hb.system_id,
                hb.component_id,
                codec.SIM_SEED_PARAM.encode(),
                codec.int32_param_value(seed),
                mavlink.MAV_PARAM_TYPE_INT32,
            )
        )
        self._sim_seed = (seed, tries + 1, now_ns + _SIM_SEED_RETRY_NS)

    def _on_reboot(self) -> None:
        self._rates_requested = False  # a rebooted autopilot forgets requested intervals

    # --- output --------------------------------------------------------------------------------
    def _send(self, msg: MAVLinkMessage) -> None:
        self._outbox.append(pack(self.mav, msg))
        self.tx_msgs += 1

    def take_outgoing(self) -> list[bytes]:
        """Frames to send now (replies and requests), oldest first."""
        out, self._outbox = self._outbox, []
        return out

    def poll(self, now_ns: int) -> list[bytes]:
        """Periodic duties due at ``now_ns``; returns every frame to send."""
        cfg = self.config
        if cfg.heartbeat_period_s > 0.0 and (
            self._next_heartbeat_ns is None or now_ns >= self._next_heartbeat_ns
        ):
            self._send(
                mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                    mavlink.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                    3,
                )
            )
            self._next_heartbeat_ns = now_ns + int(cfg.heartbeat_period_s * 1e9)
        locked = self.heartbeat.last_rx_ns is not None
        if (
            locked
            and cfg.timesync_period_s > 0.0
            and cfg.clock.use_timesync
            and (self._next_timesync_ns is None or now_ns >= self._next_timesync_ns)
        ):
            self._timesync_sent.append(now_ns)
            self._send(mavlink.MAVLink_timesync_message(0, now_ns))
            self._next_timesync_ns = now_ns + int(cfg.timesync_period_s * 1e9)
        if locked and cfg.request_rates and not self._rates_requested:
            hb = self.heartbeat
            for name, hz in cfg.rate_requests:
                self._send(
                    mavlink.MAVLink_command_long_message(
                        hb.system_id,
                        hb.component_id,
                        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                        0,
                        float(message_id(name)),
                        round(1e6 / hz),
                        0.0,
                        0.0,
                        0.0,
                        0.0,
                        0.0,
                    )
                )
            self._rates_requested = True
        if locked and (self._sim_seed is not None or self._sim_seed_request is not None):
            self._poll_sim_seed(now_ns)
        return self.take_outgoing()

    # --- status and health -------------------------------------------------------------------
    def message_rates(self, now_ns: int) -> dict[str, float]:
        """Rate (Hz) of every MAVLink message type received since the previous call."""
        prev = self._rates_prev
        self._rates_prev = (now_ns, dict(self.msg_counts))
        if prev is None or now_ns <= prev[0]:
            return {}
        dt = (now_ns - prev[0]) * 1e-9
        return {
            name: (n - prev[1].get(name, 0)) / dt
            for name, n in sorted(self.msg_counts.items())
            if n != prev[1].get(name, 0)
        }

    def heartbeat_age_s(self, now_ns: int) -> float | None:
        t = self.heartbeat.last_rx_ns
        return None if t is None else (now_ns - t) * 1e-9

    def seq_totals(self) -> tuple[int, int]:
        """``(lost, expected)`` over every component of the followed system."""
        lost = sum(t.lost for t in self._seq.values())
        expected = sum(t.received - t.duplicates + t.lost for t in self._seq.values())
        return lost, expected

    def stream_statuses(self, now_ns: int) -> list[SensorStreamStatus]:
        self._status_seq += 1
        return [m.status(now_ns, self._status_seq) for m in self.streams.values()]

    def link_status(self, now_ns: int) -> MavlinkLinkStatus:
        hb = self.heartbeat
        f = self.framer
        off, src = self.clock.offset(ClockKind.BOOT, now_ns)
        ts = self.clock.timesync_estimate(now_ns)
        return MavlinkLinkStatus(
            stamp_ns=now_ns,
            seq=self._status_seq,
            system_id=hb.system_id,
            component_id=hb.component_id,
            autopilot=hb.autopilot,
            vehicle_type=hb.vehicle_type,
            system_status=hb.system_status,
            heartbeat_age_s=self.heartbeat_age_s(now_ns),
            rx_msgs=self.rx_msgs,
            rx_bytes=f.rx_bytes,
            bad_bytes=f.bad_bytes,
            crc_errors=f.crc_errors,
            bad_frames=f.bad_frames,
            unknown_msgs=f.unknown,
            ignored_msgs=self.ignored,
            invalid_msgs=self.invalid,
            foreign_msgs=self.foreign,
            seq_lost=self.seq_totals()[0],
            reboots=self.clock.reboots,
            clock_source=src,
            clock_offset_ns=0 if off is None else off,
            timesync_rtt_us=None if ts is None else ts[1] * 1e-3,
            tx_msgs=self.tx_msgs,
        )

    def health_state(self, now_ns: int, detail: bool = True) -> tuple[HealthState, str]:
        """The device's state and the reason a person needs (``detail=False``: no per-stream
        rates in an OK detail: the driver's frequent check for a change of state needs the
        state only, and the rates sort every stream's window)."""
        if self.link_error:
            return HealthState.FAULT, self.link_error
        age = self.heartbeat_age_s(now_ns)
        if age is None:
            return HealthState.OFFLINE, "no heartbeat from a flight controller yet"
        if age > self.config.heartbeat_timeout_s:
            return HealthState.OFFLINE, f"heartbeat lost {age:.1f} s ago"
        problems = []
        for m in self.streams.values():
            if m.spec.required and m.stale(now_ns):
                a = m.age_s(now_ns)
                problems.append(f"{m.spec.name} stale ({'never' if a is None else f'{a:.2f} s'})")
        fix = self.last_gps_fix
        gps = self.streams.get("gps")
        stale_gps = gps is None or gps.stale(now_ns)
        if fix is not None and not stale_gps and int(fix.fix) < self.config.gps_min_fix:
            problems.append(f"gps {fix.fix.name}")
        _off, src = self.clock.offset(ClockKind.BOOT, now_ns)
        if src == ClockSource.NONE:
            problems.append("clock not aligned")
        if problems:
            return HealthState.DEGRADED, "; ".join(problems)
        if not detail:
            return HealthState.OK, ""
        rates = ", ".join(
            f"{m.spec.name} {m.periods.rate_hz:.0f} Hz"
            for m in self.streams.values()
            if not m.stale(now_ns)
        )
        return HealthState.OK, f"ok ({src.name.lower()} clock): {rates}"

    def health(self, now_ns: int, device: str = "mavlink") -> DeviceHealth:
        state, detail = self.health_state(now_ns)
        lost, expected = self.seq_totals()
        prev = self._health_prev
        self._health_prev = (now_ns, self.rx_msgs, lost, expected)
        rate = 0.0
        loss = 0.0
        if prev is not None and now_ns > prev[0]:
            rate = (self.rx_msgs - prev[1]) / ((now_ns - prev[0]) * 1e-9)
            d_exp = expected - prev[3]
            loss = (lost - prev[2]) / d_exp if d_exp > 0 else 0.0
        if state == HealthState.OK and loss > self.config.max_seq_loss_ratio:
            state, detail = HealthState.DEGRADED, f"{100 * loss:.1f} % of MAVLink frames lost"
        imu = self.streams.get("imu")
        jitter = imu.periods.jitter_us_p99 if imu is not None else math.nan
        self._health_seq += 1
        f = self.framer
        return DeviceHealth(
            stamp_ns=now_ns,
            seq=self._health_seq,
            device=device,
            state=state,
            detail=detail,
            rx_rate_hz=rate,
            period_jitter_us_p99=0.0 if math.isnan(jitter) else jitter,
            loss_ratio=loss,
            rx_bad=f.crc_errors + f.bad_frames + self.invalid,
            tx_count=self.tx_msgs,
            rx_count=self.rx_msgs,
        )


def _usec(msg: MAVLinkMessage) -> tuple[int, ClockKind] | None:
    t = int(msg.time_usec)
    if t <= 0:
        return None
    return t * 1000, classify_time_usec(t)


def _boot_ms(msg: MAVLinkMessage) -> tuple[int, ClockKind] | None:
    t = int(msg.time_boot_ms)
    if t <= 0:
        return None
    return t * 1_000_000, ClockKind.BOOT
