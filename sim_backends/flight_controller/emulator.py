"""Flight-controller + precision-landing camera emulator speaking MAVLink 2 (common).

Two layers, as for the other emulated devices:

* :class:`FcCore`, pure and deterministic: given the time since start it
  returns the MAVLink frames due (``step``) and answers frames it receives
  (``handle``). Every sample is taken at its nominal time on a fixed-rate
  schedule and stamped with that time on the emulated autopilot's boot
  clock; the GPS and the camera deliver later (their latency), first in,
  first out. The readings are the offline simulation's sensor models
  (:mod:`.models`, on :mod:`controller.sensor_models`); their noise comes
  from per-sensor generators derived from the sensor seed, so a seed and a
  schedule give the same bytes on every run (``tests`` rely on it), and
  :meth:`FcCore.reseed` (or a PARAM_SET of ``SIM_SEED``) starts a flight's
  noise and turn-on biases as the simulation does for that seed.
* :class:`FlightControllerEmulator`, the device: a UDP link (``udpout`` to the
  gateway's ``udpin`` by default, as PX4 SITL talks to a ground station), a
  thread that runs the core on ``time.monotonic_ns``, the lifecycle and the
  fault setters (thread-safe).

What it sends (system ``system_id``; the camera is its own component,
MAV_COMP_ID_CAMERA, with its own heartbeat and sequence numbers), default rates:

=====================  ========  =================================================
HEARTBEAT              1 Hz      autopilot (quadrotor, generic) and camera
HIGHRES_IMU            250 Hz    specific force, rates (bias + noise), pressure
SCALED_IMU             off       the same in mG / mrad/s (``rates["scaled_imu"]``)
ATTITUDE_QUATERNION    50 Hz     the autopilot's attitude (heading model: yaw bias, noise)
ATTITUDE               10 Hz     the same as Euler angles
GPS_RAW_INT            5 Hz      σ 1.5 m horizontal, 3 m vertical, dropouts: no fix
GLOBAL_POSITION_INT    10 Hz     the autopilot's fused position (σ 0.2 m)
SCALED_PRESSURE        50 Hz     ISA pressure of the head's height + bias + noise
LANDING_TARGET         30 Hz     per camera frame with the marker in view, after
                                 30–100 ms; BODY_FRD position, image angles, q
TIMESYNC               on request, ``tc1`` = boot clock in ns
COMMAND_ACK            to MAV_CMD_SET_MESSAGE_INTERVAL (which it obeys)
PARAM_VALUE            of SIM_SEED (int32, bytewise), to PARAM_SET / PARAM_REQUEST_*
STATUSTEXT             a warning when a PARAM_SET of SIM_SEED is refused
=====================  ========  =================================================

Faults (``FcCore`` methods, proxied by the emulator): GPS dropout, camera
blackout, a stream silenced or re-rated, the heartbeat stopped, garbage bytes
and corrupted checksums on the wire, an autopilot reboot (boot clock and
sequence numbers restart).
"""

from __future__ import annotations

import contextlib
import heapq
import math
import random
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from controller.sensor_models import (
    BaroModelParams,
    CameraModelParams,
    GpsModelParams,
    HeadingModelParams,
    ImuBias,
    ImuModelParams,
    Noise,
    imu_initial_bias,
    sensor_seed_of,
)
from drivers.mavlink import codec
from drivers.mavlink.convert import (
    euler_zyx_from_q,
    q_NB_frd_from_q_WB,
    yaw_enu_from_heading_ned,
)
from drivers.mavlink.framing import Framer
from drivers.mavlink.transport import UdpLink, parse_connection
from drivers.mavlink.wire import MAVLinkMessage, mavlink, new_mav
from hilmsg.errors import ConfigError, NotReady
from hilmsg.lifecycle import LifecycleState
from sim_backends.flight_controller.fastpack import pack
from sim_backends.flight_controller.models import (
    BaroModel,
    CameraModel,
    GpsModel,
    HeadingModel,
    ImuModel,
)
from sim_backends.flight_controller.truth import TruthSource, TruthState

if TYPE_CHECKING:
    from sim_backends.cell.host import DeviceHost

STREAMS = (
    "heartbeat",
    "imu",
    "scaled_imu",
    "attitude_quaternion",
    "attitude",
    "gps",
    "global_position",
    "baro",
    "camera",
)
_MSG_STREAM = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: "heartbeat",
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: "imu",
    mavlink.MAVLINK_MSG_ID_SCALED_IMU: "scaled_imu",
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: "attitude_quaternion",
    mavlink.MAVLINK_MSG_ID_ATTITUDE: "attitude",
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: "gps",
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "global_position",
    mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE: "baro",
}
# 2023-11-14T22:13:20Z: a fixed Unix time so Unix-stamped runs are reproducible too.
DEFAULT_UNIX_BASE_NS = 1_700_000_000 * 10**9
_DATAGRAM_BYTES = 1400  # batch frames into datagrams below a typical MTU, as PX4 does


def _default_rates() -> dict[str, float]:
    return {
        "heartbeat": 1.0,
        "imu": ImuModelParams().rate_hz,
        "scaled_imu": 0.0,
        "attitude_quaternion": 50.0,
        "attitude": HeadingModelParams().rate_hz,
        "gps": GpsModelParams().rate_hz,
        "global_position": 10.0,
        "baro": BaroModelParams().rate_hz,
        "camera": CameraModelParams().rate_hz,
    }


@dataclass(frozen=True)
class FcEmulatorConfig:
    """The emulated flight controller. Rates in Hz (0 disables a stream)."""

    connection: str = "udpout:127.0.0.1:14550"
    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    camera_component_id: int = mavlink.MAV_COMP_ID_CAMERA
    seed: int = 0  # the sensor seed at start (FcCore.reseed)
    frame: codec.FrameContext = field(default_factory=codec.FrameContext)
    # The sensors: the offline simulation's models and parameters (controller.sensor_models).
    imu: ImuModelParams = field(default_factory=ImuModelParams)
    gps: GpsModelParams = field(default_factory=GpsModelParams)
    baro: BaroModelParams = field(default_factory=BaroModelParams)
    heading: HeadingModelParams = field(default_factory=HeadingModelParams)  # the attitude
    camera: CameraModelParams = field(default_factory=CameraModelParams)
    # What the wire needs beyond them.
    imu_temperature_c: float = 35.0  # HIGHRES_IMU's temperature: a flight controller runs warm
    imu_interval_mean_accel: bool = False  # see models.ImuModel
    marker_size_m: float = 0.4  # LANDING_TARGET's size_x / size_y
    rates: dict[str, float] = field(default_factory=_default_rates)
    position_noise_m: float = 0.2  # its fused position error (GLOBAL_POSITION_INT), 1σ
    boot_offset_s: float = 42.0  # the autopilot's uptime when the emulator starts
    clock_skew_ppm: float = 0.0  # its crystal against the gateway's clock
    unix_time_usec: bool = False  # time_usec fields in Unix time instead of since boot
    unix_base_ns: int = DEFAULT_UNIX_BASE_NS  # Unix time at the emulator's start
    max_backlog_s: float = 0.05  # after a stall longer than this, missed samples are skipped

    def __post_init__(self) -> None:
        for name in ("system_id", "component_id", "camera_component_id"):
            if not 1 <= getattr(self, name) <= 255:
                raise ConfigError(f"{name} must be within 1..255")
        unknown = set(self.rates) - set(STREAMS)
        if unknown:
            raise ConfigError(f"unknown emulator streams {sorted(unknown)}; known: {STREAMS}")
        for name, hz in self.rates.items():
            if not (math.isfinite(hz) and 0.0 <= hz <= 2000.0):
                raise ConfigError(f"rate of {name} = {hz!r} Hz: expected 0–2000 Hz")
        if not (self.boot_offset_s >= 0.0 and abs(self.clock_skew_ppm) < 1000.0):
            raise ConfigError("boot_offset_s must be ≥ 0 and |clock_skew_ppm| < 1000")
        if not self.max_backlog_s > 0.0:
            raise ConfigError("max_backlog_s must be > 0")
        _check_seed(self.seed)
        if not (math.isfinite(self.marker_size_m) and self.marker_size_m > 0.0):
            raise ConfigError(f"marker_size_m = {self.marker_size_m!r}: must be > 0")
        if not (math.isfinite(self.position_noise_m) and self.position_noise_m >= 0.0):
            raise ConfigError(f"position_noise_m = {self.position_noise_m!r}: must be ≥ 0")

    def with_rates(self, **rates: float) -> FcEmulatorConfig:
        return replace(self, rates={**self.rates, **rates})


SIM_SEED = codec.SIM_SEED_PARAM  # the one parameter: the flight's seed (PARAM_SET reseeds)
SIM_SEED_MAX = codec.SIM_SEED_MAX  # its bytes as a float32 stay finite (see _seed_from_param)
# Per-sensor generators: default_rng([seed, i]) for these i.
_STREAM_KEYS = {"imu": 1, "gps": 2, "baro": 3, "heading": 4, "camera": 5, "estimate": 6}


def _check_seed(seed: object) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"sensor seed {seed!r}: expected an integer ≥ 0")
    return seed


def _turn_on(
    cfg: FcEmulatorConfig, sensor_seed: int | np.random.SeedSequence
) -> tuple[tuple[ImuBias, float, float], tuple[Noise, ...]]:
    """((IMU bias, baro bias, yaw bias), one Noise per sensor) for ``sensor_seed``.

    The biases in the offline simulation's order (``controller.flight_sim.fly``).
    """
    # An integer is a flight's seed: its sensor stream is the simulation's own for that seed.
    ss = (
        sensor_seed
        if isinstance(sensor_seed, np.random.SeedSequence)
        else sensor_seed_of(_check_seed(sensor_seed))
    )

    def gen(i: int) -> np.random.Generator:
        return np.random.default_rng(
            np.random.SeedSequence(ss.entropy, spawn_key=(*ss.spawn_key, i))
        )

    noise = Noise(np.random.default_rng(ss))
    imu_bias = imu_initial_bias(cfg.imu, noise)
    baro_bias = cfg.baro.bias_sigma_m * noise.normal()
    yaw_bias = cfg.heading.yaw_bias_sigma_rad * noise.normal()
    noises = tuple(Noise(gen(i)) for i in _STREAM_KEYS.values())
    return (imu_bias, baro_bias, yaw_bias), noises


def _seed_from_param(value: float, param_type: int) -> tuple[int | None, str]:
    """The seed a PARAM_SET of SIM_SEED carries (MAVLink's bytewise encoding), or the reason
    it is refused. The bytes of a float32 whose int32 is above ``SIM_SEED_MAX`` are an
    infinity or a NaN, which a decoder need not carry bit for bit, so they are refused."""
    if param_type != mavlink.MAV_PARAM_TYPE_INT32:
        return None, f"type {param_type}, expected MAV_PARAM_TYPE_INT32"
    if not math.isfinite(value):
        return None, "not a finite value"
    seed = codec.int32_from_param_value(value)
    if not 0 <= seed <= SIM_SEED_MAX:
        return None, f"{seed} out of range 0..{SIM_SEED_MAX}"
    return seed, ""


class FcCore:
    """The emulator's deterministic heart: time in, MAVLink frames out. No sockets, no clock."""

    def __init__(self, config: FcEmulatorConfig, truth: TruthSource) -> None:
        self.config = cfg = config
        self.truth = truth
        full = _default_rates()
        full.update(cfg.rates)
        self.rates = full
        self.mav = new_mav(cfg.system_id, cfg.component_id)
        self.cam_mav = new_mav(cfg.system_id, cfg.camera_component_id)
        self.sensor_seed = seed = cfg.seed
        (imu_bias, baro_bias, yaw_bias), noises = _turn_on(cfg, seed)
        n_imu, n_gps, n_baro, n_heading, n_camera, n_est = noises
        self.imu = ImuModel(cfg.imu, n_imu, imu_bias, cfg.imu_interval_mean_accel)
        self.gps = GpsModel(cfg.gps, n_gps)
        self.baro = BaroModel(cfg.baro, cfg.frame, n_baro, baro_bias)
        self.heading = HeadingModel(cfg.heading, n_heading, yaw_bias)
        self.camera = CameraModel(cfg.camera, cfg.marker_size_m, n_camera)
        self._est_noise = n_est
        self._wire_rng = random.Random(f"{seed}/wire")
        self.reseeds = 0
        self._framer = Framer(new_mav(cfg.system_id, cfg.component_id), datagram=True)
        self.enabled = dict.fromkeys(STREAMS, True)
        self._next_ns: dict[str, int] = dict.fromkeys(STREAMS, 0)
        self._last_sample_ns: dict[str, int | None] = dict.fromkeys(STREAMS, None)
        self._delayed: list[tuple[int, int, bytes, str]] = []  # send time, order, frame, source
        self._order = 0
        self._cam_last_send_ns = 0
        self._boot_zero_ns = -round(cfg.boot_offset_s * 1e9)  # emulator time of the last boot
        self.garbage_p = 0.0
        self.crc_error_p = 0.0
        self.sent: dict[str, int] = dict.fromkeys((*STREAMS, "landing_target", "timesync"), 0)
        self.missed = 0
        self.reboots = 0
        self.timesync_answered = 0
        self.commands: list[tuple[int, float, float]] = []
        self.param_refused = 0
        self._truth_cache: tuple[int, TruthState, bool] | None = None

    # --- clocks --------------------------------------------------------------------------------
    def boot_ns(self, t_ns: int) -> int:
        """The autopilot's time since boot (ns) at emulator time ``t_ns``."""
        return round((t_ns - self._boot_zero_ns) * (1.0 + self.config.clock_skew_ppm * 1e-6))

    def _time_usec(self, t_ns: int) -> int:
        if self.config.unix_time_usec:
            return (self.config.unix_base_ns + t_ns) // 1000
        return max(1, self.boot_ns(t_ns) // 1000)

    def _time_boot_ms(self, t_ns: int) -> int:
        return max(1, self.boot_ns(t_ns) // 1_000_000) % (2**32)

    def _truth(self, t_ns: int, deck: bool = True) -> TruthState:
        """The truth at ``t_ns``, one sample per instant for every stream. ``deck=False``: a
        stream that does not look at the deck; a source with ``sample_head`` (the emulated
        cell's) may then leave the deck's pose as it last computed it."""
        c = self._truth_cache
        if c is not None and c[0] == t_ns and (c[2] or not deck):
            return c[1]
        head = None if deck else getattr(self.truth, "sample_head", None)
        s = self.truth.sample(t_ns * 1e-9) if head is None else head(t_ns * 1e-9)
        self._truth_cache = (t_ns, s, head is None)
        return s

    # --- per-flight seeding --------------------------------------------------------------------
    def reseed(self, sensor_seed: int | np.random.SeedSequence) -> None:
        """Restart every model's noise from ``sensor_seed``, with new turn-on biases.

        An integer is a flight's seed (the selection's, ``SIM_SEED``): its sensor stream is
        the simulation's for that seed, ``controller.scenario_spec.sensor_seed_of(seed)``
        (``Realization.sensor_seed``; a ``SeedSequence`` is taken as it is). The biases are
        drawn from it as the offline simulation (``controller.flight_sim.fly``) draws them:
        one ``Noise(np.random.default_rng(stream))``, the IMU's initial bias, then the
        baro's, then the yaw bias, as standard normals times this emulator's sigmas (the
        cell's, scaled by its k: mapped back to the world they are the simulation's). The
        white noise after that comes from one generator per sensor spawned from the stream.
        The states the faults set (a GPS dropout, a camera blackout) and the counters go on.
        """
        cfg = self.config
        (imu_bias, baro_bias, yaw_bias), noises = _turn_on(cfg, sensor_seed)
        n_imu, n_gps, n_baro, n_heading, n_camera, n_est = noises
        self.imu.restart(n_imu, imu_bias)
        self.gps.restart(n_gps)
        self.baro.restart(n_baro, baro_bias)
        self.heading.restart(n_heading, yaw_bias)
        self.camera.restart(n_camera)
        self._est_noise = n_est
        # SIM_SEED reads back -1 after a SeedSequence (not an integer seed).
        self.sensor_seed = sensor_seed if isinstance(sensor_seed, int) else -1
        self.reseeds += 1

    # --- faults --------------------------------------------------------------------------------
    def inject_gps_dropout(self, t_ns: int, duration_s: float) -> None:
        self.gps.force_dropout(t_ns * 1e-9, duration_s)

    def inject_camera_blackout(self, t_ns: int, duration_s: float) -> None:
        self.camera.force_blackout(t_ns * 1e-9, duration_s)

    def set_stream_enabled(self, stream: str, enabled: bool) -> None:
        if stream not in self.enabled:
            raise ConfigError(f"unknown stream {stream!r}; known: {STREAMS}")
        self.enabled[stream] = enabled

    def set_rate(self, stream: str, hz: float) -> None:
        if stream not in self.rates or not (math.isfinite(hz) and 0.0 <= hz <= 2000.0):
            raise ConfigError(f"rate {hz!r} Hz for stream {stream!r} refused")
        self.rates[stream] = hz

    def set_corruption(self, garbage_p: float = 0.0, crc_error_p: float = 0.0) -> None:
        """Per frame: the probability of garbage bytes before it, and of a corrupted checksum."""
        if not (0.0 <= garbage_p <= 1.0 and 0.0 <= crc_error_p <= 1.0):
            raise ConfigError("corruption probabilities must be within [0, 1]")
        self.garbage_p, self.crc_error_p = garbage_p, crc_error_p

    def reboot(self, t_ns: int) -> None:
        """The autopilot restarts: boot clock from 0, sequence numbers from 0."""
        self._boot_zero_ns = t_ns
        self.mav.seq = 0
        # What the autopilot had queued (its GPS fix) dies with it; the camera is a separate box.
        self._delayed = [d for d in self._delayed if d[3] == "camera"]
        heapq.heapify(self._delayed)
        self.reboots += 1
        self._next_ns["heartbeat"] = t_ns

    # --- the schedule --------------------------------------------------------------------------
    def next_due_ns(self) -> int:
        """Emulator time of the next frame to send (imminent sample or delayed delivery)."""
        due = [self._next_ns[s] for s in STREAMS if self.enabled[s] and self.rates[s] > 0.0]
        if self._delayed:
            due.append(self._delayed[0][0])
        return min(due) if due else 2**62

    def step(self, t_ns: int) -> list[bytes]:
        """Frames due at or before ``t_ns`` (emulator time since start), in sending order."""
        out: list[tuple[int, int, bytes]] = []
        backlog = round(self.config.max_backlog_s * 1e9)
        next_ns = self._next_ns
        for stream in STREAMS:
            nxt = next_ns[stream]
            if nxt > t_ns:
                continue  # nothing due (what the rest would conclude, at no cost)
            hz = self.rates[stream]
            if hz <= 0.0:
                continue
            period = round(1e9 / hz)
            if not self.enabled[stream]:
                # Silenced: keep the schedule running so re-enabling resumes on the grid.
                while nxt <= t_ns:
                    nxt += period
                self._next_ns[stream] = nxt
                continue
            if t_ns - nxt > backlog:
                skipped = (t_ns - nxt - backlog) // period + 1
                self.missed += skipped
                nxt += skipped * period
            while nxt <= t_ns:
                for frame in self._produce(stream, nxt):
                    self._order += 1
                    out.append((nxt, self._order, frame))
                self._last_sample_ns[stream] = nxt
                nxt += period
            self._next_ns[stream] = nxt
        while self._delayed and self._delayed[0][0] <= t_ns:
            send_ns, order, frame, _source = heapq.heappop(self._delayed)
            out.append((send_ns, order, frame))
        out.sort()
        if not (self.crc_error_p > 0.0 or self.garbage_p > 0.0):
            return [f for _, _, f in out]  # _corrupt would return each unchanged
        return [self._corrupt(f) for _, _, f in out]

    def _corrupt(self, frame: bytes) -> bytes:
        rng = self._wire_rng
        if self.crc_error_p > 0.0 and rng.random() < self.crc_error_p:
            b = bytearray(frame)
            i = rng.randrange(10, len(b)) if len(b) > 10 else len(b) - 1
            b[i] ^= 1 << rng.randrange(8)
            frame = bytes(b)
        if self.garbage_p > 0.0 and rng.random() < self.garbage_p:
            frame = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 24))) + frame
        return frame

    def _dt_s(self, stream: str, t_ns: int) -> float:
        last = self._last_sample_ns[stream]
        return 0.0 if last is None else (t_ns - last) * 1e-9

    def _produce(self, stream: str, t_ns: int) -> list[bytes]:
        cfg = self.config
        if stream == "heartbeat":
            self.sent["heartbeat"] += 1
            return [
                pack(
                    self.mav,
                    mavlink.MAVLink_heartbeat_message(
                        mavlink.MAV_TYPE_QUADROTOR,
                        mavlink.MAV_AUTOPILOT_GENERIC,
                        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                        0,
                        mavlink.MAV_STATE_ACTIVE,
                        3,
                    ),
                ),
                pack(
                    self.cam_mav,
                    mavlink.MAVLink_heartbeat_message(
                        mavlink.MAV_TYPE_CAMERA,
                        mavlink.MAV_AUTOPILOT_INVALID,
                        0,
                        0,
                        mavlink.MAV_STATE_ACTIVE,
                        3,
                    ),
                ),
            ]
        truth = self._truth(t_ns, deck=stream == "camera")
        msg: MAVLinkMessage
        if stream == "imu":
            accel, gyro = self.imu.sample(truth, self._dt_s(stream, t_ns))
            msg = codec.highres_imu_msg(
                self._time_usec(t_ns),
                accel,
                gyro,
                self.baro.mean_pressure_pa(truth),
                cfg.imu_temperature_c,
            )
        elif stream == "scaled_imu":
            accel, gyro = self.imu.sample(truth, self._dt_s(stream, t_ns))
            msg = codec.scaled_imu_msg(self._time_boot_ms(t_ns), accel, gyro)
        elif stream in ("attitude_quaternion", "attitude"):
            # The attitude with the heading model's errors; the rates as the IMU's truth
            # (the simulation's heading samples carry the true rates too).
            q = self.heading.sample(truth)
            make = (
                codec.attitude_quaternion_msg
                if stream == "attitude_quaternion"
                else codec.attitude_msg
            )
            msg = make(self._time_boot_ms(t_ns), q, truth.omega_H_rad_s)
        elif stream == "gps":
            return self._gps(truth, t_ns)
        elif stream == "global_position":
            e = self._est_noise.normal3(cfg.position_noise_m)
            p = truth.p_WH_m
            yaw = _yaw_of(truth)
            msg = codec.global_position_int_msg(
                cfg.frame,
                self._time_boot_ms(t_ns),
                (p[0] + e[0], p[1] + e[1], p[2] + e[2]),
                truth.v_WH_mps,
                yaw,
            )
        elif stream == "baro":
            pressure, temp = self.baro.sample(truth, self._dt_s(stream, t_ns))
            msg = codec.scaled_pressure_msg(self._time_boot_ms(t_ns), pressure, temp)
        elif stream == "camera":
            self._camera(truth, t_ns)
            return []
        else:  # pragma: no cover - STREAMS is closed
            raise AssertionError(stream)
        self.sent[stream] += 1
        return [pack(self.mav, msg)]

    def _gps(self, truth: TruthState, t_ns: int) -> list[bytes]:
        r = self.gps.sample(truth, t_ns * 1e-9, self._dt_s("gps", t_ns))
        msg = codec.gps_raw_int_msg(
            self.config.frame,
            self._time_usec(t_ns),
            r.fix,
            r.p_W_m,
            r.v_W_mps,
            r.h_acc_m,
            r.v_acc_m,
            r.satellites,
        )
        self.sent["gps"] += 1
        send_at = t_ns + round(self.config.gps.latency_s * 1e9)
        frame = pack(self.mav, msg)
        if send_at <= t_ns:
            return [frame]
        self._order += 1
        heapq.heappush(self._delayed, (send_at, self._order, frame, "autopilot"))
        return []

    def _camera(self, truth: TruthState, t_ns: int) -> None:
        fix = self.camera.capture(truth, t_ns * 1e-9)
        self.sent["camera"] += 1
        if fix is None:
            return
        latency = self.camera.latency_s()
        send_at = max(t_ns + round(latency * 1e9), self._cam_last_send_ns)  # FIFO pipeline
        self._cam_last_send_ns = send_at
        msg = codec.landing_target_msg(
            self._time_usec(t_ns),
            self.config.camera.target_id,
            fix.angle_x_rad,
            fix.angle_y_rad,
            fix.distance_m,
            fix.size_x_rad,
            fix.size_y_rad,
            fix.p_HD_m,
            fix.q_HD,
        )
        self.sent["landing_target"] += 1
        self._order += 1
        heapq.heappush(self._delayed, (send_at, self._order, pack(self.cam_mav, msg), "camera"))

    # --- what the gateway sends ------------------------------------------------------------------
    def handle(self, data: bytes, t_ns: int) -> list[bytes]:
        """Frames received at ``t_ns``; returns the replies (TIMESYNC, COMMAND_ACK)."""
        replies: list[bytes] = []
        for msg in self._framer.feed(data):
            name = msg.get_type()
            if name == "TIMESYNC" and int(msg.tc1) == 0:
                tc1 = self.boot_ns(t_ns)
                replies.append(pack(self.mav, mavlink.MAVLink_timesync_message(tc1, int(msg.ts1))))
                self.sent["timesync"] += 1
                self.timesync_answered += 1
            elif name == "COMMAND_LONG" and int(msg.target_system) in (0, self.config.system_id):
                replies.extend(self._command(msg))
            elif name in _PARAM_MESSAGES and self._for_autopilot(msg):
                replies.extend(self._param(name, msg))
        return replies

    def _for_autopilot(self, msg: MAVLinkMessage) -> bool:
        cfg = self.config
        return int(msg.target_system) in (0, cfg.system_id) and int(msg.target_component) in (
            0,
            cfg.component_id,
        )

    def _param(self, name: str, msg: MAVLinkMessage) -> list[bytes]:
        """The parameter protocol for the one parameter, SIM_SEED (the sensor seed, an int32
        carried bytewise): PARAM_SET reseeds and is answered by PARAM_VALUE; a value refused
        is answered by a STATUSTEXT and the PARAM_VALUE of the seed unchanged."""
        if name == "PARAM_REQUEST_LIST":
            return [self._param_value()]
        pid = codec.param_id(msg)
        if name == "PARAM_REQUEST_READ":
            if pid == SIM_SEED or (pid == "" and int(msg.param_index) == 0):
                return [self._param_value()]
            return []
        if pid != SIM_SEED:
            return []  # no other parameter
        seed, why = _seed_from_param(float(msg.param_value), int(msg.param_type))
        if seed is None:
            text = f"{SIM_SEED} refused: {why}"
            warn = mavlink.MAVLink_statustext_message(
                mavlink.MAV_SEVERITY_WARNING, text.encode()[:50]
            )
            self.param_refused += 1
            return [pack(self.mav, warn), self._param_value()]
        self.reseed(seed)
        return [self._param_value()]

    def _param_value(self) -> bytes:
        msg = mavlink.MAVLink_param_value_message(
            SIM_SEED.encode(),
            codec.int32_param_value(self.sensor_seed),
            mavlink.MAV_PARAM_TYPE_INT32,
            1,
            0,
        )
        return pack(self.mav, msg)

    def _command(self, msg: MAVLinkMessage) -> list[bytes]:
        cmd = int(msg.command)
        result = mavlink.MAV_RESULT_UNSUPPORTED
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(msg.param1), float(msg.param2)
            self.commands.append((cmd, float(msg_id), interval_us))
            stream = _MSG_STREAM.get(msg_id)
            if msg_id == mavlink.MAVLINK_MSG_ID_LANDING_TARGET:
                stream = "camera"
            if stream is not None:
                if interval_us < 0:
                    self.rates[stream] = 0.0
                elif interval_us == 0:
                    self.rates[stream] = _default_rates()[stream]
                else:
                    self.rates[stream] = min(2000.0, 1e6 / interval_us)
                result = mavlink.MAV_RESULT_ACCEPTED
            else:
                result = mavlink.MAV_RESULT_DENIED
        ack = mavlink.MAVLink_command_ack_message(
            cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        return [pack(self.mav, ack)]


_PARAM_MESSAGES = ("PARAM_SET", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST")


def _yaw_of(truth: TruthState) -> float:
    heading = euler_zyx_from_q(q_NB_frd_from_q_WB(truth.q_WH))[2]
    return yaw_enu_from_heading_ned(heading)


class FlightControllerEmulator:
    """The emulated device on a real UDP socket, with the shared lifecycle.

    Before ``activate()`` nothing is sent; from then on frames follow the
    schedule of :class:`FcCore` on the injected clock. A missed deadline (the
    thread was late) sends the backlog at once, up to ``max_backlog_s``; older
    samples are skipped and counted (``core.missed``).
    """

    def __init__(
        self,
        config: FcEmulatorConfig,
        truth: TruthSource,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.config = config
        self._truth = truth
        self._clock = clock_ns
        self._state = LifecycleState.UNCONFIGURED
        self._link: UdpLink | None = None
        self._core: FcCore | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._host: DeviceHost | None = None
        self.start_ns = 0
        self.datagrams = 0
        self.error = ""

    @property
    def state(self) -> LifecycleState:
        return self._state

    @property
    def core(self) -> FcCore:
        if self._core is None:
            raise NotReady(["the emulator is not configured"])
        return self._core

    @property
    def local_address(self) -> tuple[str, int] | None:
        return None if self._link is None else self._link.local_address

    def configure(self) -> None:
        if self._state not in (LifecycleState.UNCONFIGURED, LifecycleState.INACTIVE):
            raise NotReady([f"configure() in state {self._state.name}"])
        ep = parse_connection(self.config.connection)
        if ep.kind not in ("udpin", "udpout"):
            raise ConfigError(f"the emulator speaks UDP only, not {ep.kind}")
        if self._link is None:
            self._link = UdpLink(ep)
        self._core = FcCore(self.config, self._truth)
        self._state = LifecycleState.INACTIVE

    def activate(self, start_ns: int | None = None, host: DeviceHost | None = None) -> None:
        """Start the schedule at ``start_ns`` (the emulator's time 0, when its first samples
        are due), by default now; on a thread of its own, or on ``host``'s."""
        if self._state == LifecycleState.UNCONFIGURED:
            self.configure()
        if self._state == LifecycleState.ACTIVE:
            return
        if self._state != LifecycleState.INACTIVE:
            raise NotReady([f"activate() in state {self._state.name}"])
        self.start_ns = self._clock() if start_ns is None else start_ns
        self._stop.clear()
        self._host = host
        self._state = LifecycleState.ACTIVE
        if host is None:
            self._thread = threading.Thread(target=self._run, name="fc-emulator", daemon=True)
            self._thread.start()

    start = activate

    def deactivate(self) -> None:
        """Stop sending; idempotent, never raises."""
        with contextlib.suppress(Exception):
            self._stop.set()
            host, self._host = self._host, None
            if host is not None:
                host.detach(self)
            t = self._thread
            if t is not None and t is not threading.current_thread():
                t.join(timeout=2.0)
            self._thread = None
            if self._state in (LifecycleState.ACTIVE, LifecycleState.ERROR):
                self._state = LifecycleState.INACTIVE

    stop = deactivate

    def close(self) -> None:
        self.deactivate()
        with contextlib.suppress(Exception):
            if self._link is not None:
                self._link.close()
        self._link = None
        self._state = LifecycleState.CLOSED

    def __enter__(self) -> FlightControllerEmulator:
        self.activate()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def now_ns(self) -> int:
        """Emulator time (since ``activate``)."""
        return self._clock() - self.start_ns

    # --- fault setters (any thread) --------------------------------------------------------------
    def inject_gps_dropout(self, duration_s: float) -> None:
        with self._lock:
            self.core.inject_gps_dropout(self.now_ns(), duration_s)

    def inject_camera_blackout(self, duration_s: float) -> None:
        with self._lock:
            self.core.inject_camera_blackout(self.now_ns(), duration_s)

    def set_stream_enabled(self, stream: str, enabled: bool) -> None:
        with self._lock:
            self.core.set_stream_enabled(stream, enabled)

    def set_heartbeat_enabled(self, enabled: bool) -> None:
        self.set_stream_enabled("heartbeat", enabled)

    def set_rate(self, stream: str, hz: float) -> None:
        with self._lock:
            self.core.set_rate(stream, hz)

    def set_corruption(self, garbage_p: float = 0.0, crc_error_p: float = 0.0) -> None:
        with self._lock:
            self.core.set_corruption(garbage_p, crc_error_p)

    def reboot(self) -> None:
        with self._lock:
            self.core.reboot(self.now_ns())

    def reseed(self, sensor_seed: int) -> None:
        """A new flight's sensor noise and turn-on biases (``FcCore.reseed``)."""
        with self._lock:
            self.core.reseed(sensor_seed)

    # --- the loop: its own thread, or a host's (sim_backends.cell.host) ----------------------
    name = "flight controller"

    def clock_start(self) -> None:
        """The schedule's origin is ``start_ns`` (set by activate)."""

    def run_due(self) -> int:
        """The frames due now, sent; the monotonic time of the next (at most 5 ms on)."""
        link = self._link
        core = self.core
        assert link is not None
        with self._lock:
            frames = core.step(self.now_ns())
            due = core.next_due_ns()
        self._send(link, frames)
        return min(self.start_ns + due, self._clock() + 5_000_000)

    def watched(self) -> list[Any]:
        return [] if self._link is None else [self._link]

    def on_readable(self) -> None:
        """Requests from the gateway (TIMESYNC, COMMAND_LONG), answered at once."""
        link = self._link
        core = self.core
        assert link is not None
        for _ in range(32):
            data = link.read()
            if not data:
                break
            with self._lock:
                replies = core.handle(data, self.now_ns())
            self._send(link, replies)

    def fail(self, exc: BaseException) -> None:
        self.error = f"emulator thread failed: {exc!r}"
        self._state = LifecycleState.ERROR

    # --- the thread ------------------------------------------------------------------------------
    def _run(self) -> None:
        link = self._link
        assert link is not None
        try:
            while not self._stop.is_set():
                wake = self.run_due()
                wait_s = max(wake - self._clock(), 0) * 1e-9
                ready, _, _ = select.select([link], [], [], wait_s)
                if ready:
                    self.on_readable()
        except Exception as exc:  # reported, never silent
            self.fail(exc)

    def _send(self, link: UdpLink, frames: list[bytes]) -> None:
        if not frames:
            return
        if len(frames) == 1:  # the common case (an IMU sample alone): no batch to build
            link.write(frames[0])
            self.datagrams += 1
            return
        batch = bytearray()
        for f in frames:
            if batch and len(batch) + len(f) > _DATAGRAM_BYTES:
                link.write(bytes(batch))
                self.datagrams += 1
                batch.clear()
            batch += f
        if batch:
            link.write(bytes(batch))
            self.datagrams += 1
