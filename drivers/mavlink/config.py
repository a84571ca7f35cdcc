"""Configuration of the MAVLink driver: connection, frames, clocks, streams, health.

Everything needed to point the driver at a different flight controller is
here (see ``docs/mavlink.md``): the connection string, the geodetic origin of W,
the stream-rate requests it sends, and the staleness limits it applies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from drivers.mavlink.clock import ClockParams
from drivers.mavlink.codec import FrameContext
from drivers.mavlink.transport import parse_connection
from drivers.mavlink.wire import mavlink
from hilmsg.errors import ConfigError

StreamName = Literal["imu", "attitude", "gps", "baro", "global_position", "landing_target"]

# Which MAVLink messages feed a stream, in order of preference: while a preferred
# source is fresh, the others are ignored (no doubled rate on the topic).
STREAM_SOURCES: dict[str, tuple[str, ...]] = {
    "imu": ("HIGHRES_IMU", "SCALED_IMU"),
    "attitude": ("ATTITUDE_QUATERNION", "ATTITUDE"),
    "gps": ("GPS_RAW_INT",),
    "baro": ("SCALED_PRESSURE",),
    "global_position": ("GLOBAL_POSITION_INT",),
    "landing_target": ("LANDING_TARGET",),
}


@dataclass(frozen=True)
class StreamSpec:
    """Freshness limits of one stream.

    ``stale_after_s``: no sample for longer → the stream is stale (flagged in
    its status and, when ``required``, the device is DEGRADED). Defaults are a
    few periods of the rates the estimator needs (``docs/control.md``, "Sensors and estimation": IMU
    200–1000 Hz, baro 25–50 Hz, GPS 1–10 Hz, camera 10–50 Hz).
    ``max_latency_s``: a sample measured longer ago than this on arrival is
    counted as late (still published, with its true stamp).
    """

    name: str
    stale_after_s: float
    max_latency_s: float
    required: bool

    def __post_init__(self) -> None:
        if self.name not in STREAM_SOURCES:
            raise ConfigError(f"unknown stream {self.name!r}; known: {sorted(STREAM_SOURCES)}")
        if not (self.stale_after_s > 0.0 and self.max_latency_s > 0.0):
            raise ConfigError(f"stream {self.name}: stale_after_s and max_latency_s must be > 0 s")


DEFAULT_STREAMS: tuple[StreamSpec, ...] = (
    StreamSpec("imu", stale_after_s=0.1, max_latency_s=0.05, required=True),
    StreamSpec("attitude", stale_after_s=0.25, max_latency_s=0.05, required=True),
    StreamSpec("gps", stale_after_s=1.0, max_latency_s=0.5, required=True),
    StreamSpec("baro", stale_after_s=0.5, max_latency_s=0.1, required=True),
    StreamSpec("global_position", stale_after_s=1.0, max_latency_s=0.2, required=False),
    # The camera loses the marker routinely (turbulence, field of view): never required.
    StreamSpec("landing_target", stale_after_s=0.5, max_latency_s=0.2, required=False),
)

# Rates asked of the flight controller with MAV_CMD_SET_MESSAGE_INTERVAL when
# ``request_rates`` is on (Hz). LANDING_TARGET comes from the camera, not the autopilot.
DEFAULT_RATE_REQUESTS: tuple[tuple[str, float], ...] = (
    ("HIGHRES_IMU", 250.0),
    ("ATTITUDE_QUATERNION", 50.0),
    ("GPS_RAW_INT", 5.0),
    ("GLOBAL_POSITION_INT", 10.0),
    ("SCALED_PRESSURE", 50.0),
)


def message_id(name: str) -> int:
    """MAVLink id of a ``common`` message name, e.g. ``HIGHRES_IMU`` → 105."""
    value = getattr(mavlink, f"MAVLINK_MSG_ID_{name}", None)
    if not isinstance(value, int):
        raise ConfigError(f"{name!r} is not a message of the MAVLink common dialect")
    return value


@dataclass(frozen=True)
class MavlinkConfig:
    """The driver's settings. Defaults suit the emulator and PX4 SITL on 127.0.0.1."""

    # ``udpin:HOST:PORT`` (bind and listen; replies go to the last sender),
    # ``udpout:HOST:PORT`` (send there, listen on an ephemeral port),
    # ``tcp:HOST:PORT`` (SITL), ``serial:/dev/ttyACM0[:BAUD]`` or a bare ``/dev/...`` path.
    connection: str = "udpin:127.0.0.1:14550"
    baud: int = 921_600
    # The gateway's own MAVLink identity: an onboard computer of a ground system.
    system_id: int = 255
    component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    # The flight controller to follow; 0 follows the first autopilot heartbeat seen.
    target_system: int = 0
    frame: FrameContext = field(default_factory=FrameContext)
    clock: ClockParams = field(default_factory=ClockParams)
    streams: tuple[StreamSpec, ...] = DEFAULT_STREAMS
    heartbeat_timeout_s: float = 3.5  # MAVLink convention: a link is lost after 3–5 missed beats
    heartbeat_period_s: float = 1.0  # the gateway's own HEARTBEAT; 0 sends none
    timesync_period_s: float = 0.5  # TIMESYNC requests; 0 sends none (arrival estimate only)
    request_rates: bool = False
    rate_requests: tuple[tuple[str, float], ...] = DEFAULT_RATE_REQUESTS
    status_period_s: float = 1.0  # SensorStreamStatus / MavlinkLinkStatus
    health_period_s: float = 0.5  # DeviceHealth (also sent at once on a state change)
    reconnect_s: float = 1.0  # stream links (TCP, serial) are reopened after this
    gps_min_fix: int = 3  # below this GpsFixType the device is DEGRADED ("no 3D fix")
    max_seq_loss_ratio: float = 0.02  # above, per health period, the device is DEGRADED
    # Pass the loop's SimSeedRequest on to the flight controller (PARAM_SET SIM_SEED): for an
    # emulated one only; a real autopilot has no such parameter.
    set_sim_seed: bool = False

    def __post_init__(self) -> None:
        parse_connection(self.connection, self.baud)  # refuses a malformed string here
        for name, value in (("system_id", self.system_id), ("component_id", self.component_id)):
            if not 1 <= value <= 255:
                raise ConfigError(f"{name} = {value}: MAVLink ids are 1..255")
        if not 0 <= self.target_system <= 255:
            raise ConfigError(f"target_system = {self.target_system}: 0 (auto) or 1..255")
        if self.baud <= 0:
            raise ConfigError(f"baud = {self.baud}: must be positive")
        for name in (
            "heartbeat_timeout_s",
            "status_period_s",
            "health_period_s",
            "reconnect_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"{name} = {v!r}: must be a positive number of seconds")
        for name in ("heartbeat_period_s", "timesync_period_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"{name} = {v!r}: must be ≥ 0 s (0 disables)")
        seen = set()
        for s in self.streams:
            if s.name in seen:
                raise ConfigError(f"stream {s.name!r} listed twice")
            seen.add(s.name)
        for name, hz in self.rate_requests:
            message_id(name)
            if not (math.isfinite(hz) and 0.0 < hz <= 2000.0):
                raise ConfigError(f"rate request {name} at {hz!r} Hz: expected 0–2000 Hz")
        if not 0.0 <= self.max_seq_loss_ratio <= 1.0:
            raise ConfigError("max_seq_loss_ratio must be within [0, 1]")
