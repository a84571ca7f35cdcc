"""Sensor samples as the estimator consumes them: SI, world frame W or body B (FLU).

The MAVLink driver converts from MAVLink's NED/FRD and wire units to these.
``stamp_ns`` is the gateway's clock at which the quantity was *measured* (the
driver removes the sender's clock offset); ``rx_ns`` is when it arrived.
``seq`` counts the driver's publications on that topic (0, 1, 2, ...), so a
subscriber sees bus loss; the sender's own MAVLink sequence is tracked by the
driver and reported in :class:`MavlinkLinkStatus`.

Besides the samples, the MAVLink driver publishes its link bookkeeping:
:class:`SensorStreamStatus` per stream and :class:`MavlinkLinkStatus` for the
link (counters of refused bytes, clock alignment).
"""

from dataclasses import dataclass
from enum import IntEnum

from hilmsg.codec import Message
from hilmsg.frames import Quat, Vec3


class GpsFixType(IntEnum):
    NO_FIX = 0
    FIX_2D = 2
    FIX_3D = 3
    DGPS = 4
    RTK_FLOAT = 5
    RTK_FIXED = 6


@dataclass(frozen=True, slots=True)
class ImuSample(Message):
    TYPE_ID = 0x0301
    stamp_ns: int
    rx_ns: int
    seq: int
    accel_B_mps2: Vec3  # specific force in body FLU
    gyro_B_rad_s: Vec3  # body rates in FLU


@dataclass(frozen=True, slots=True)
class GpsFix(Message):
    TYPE_ID = 0x0302
    stamp_ns: int
    rx_ns: int
    seq: int
    fix: GpsFixType
    p_W_m: Vec3  # geodetic converted to W about the configured origin
    v_W_mps: Vec3
    h_acc_m: float
    v_acc_m: float
    satellites: int


@dataclass(frozen=True, slots=True)
class BaroSample(Message):
    TYPE_ID = 0x0303
    stamp_ns: int
    rx_ns: int
    seq: int
    pressure_pa: float
    altitude_m: float  # pressure altitude above the configured reference
    temperature_c: float


@dataclass(frozen=True, slots=True)
class AttitudeSample(Message):
    TYPE_ID = 0x0304
    stamp_ns: int
    rx_ns: int
    seq: int
    q_WB: Quat
    omega_B_rad_s: Vec3


@dataclass(frozen=True, slots=True)
class LandingTargetFix(Message):
    """The camera's fix of the deck marker (MAVLink LANDING_TARGET), converted.

    ``angle_x_rad`` / ``angle_y_rad`` are the marker's angular offsets in the
    camera image; ``p_BD_m`` the relative position of the deck in body axes
    when the sender provides it (``position_valid``).
    """

    TYPE_ID = 0x0305
    VERSION = 2  # v2: q_BD and orientation_valid appended
    stamp_ns: int  # capture time of the image, gateway clock
    rx_ns: int
    seq: int
    target_id: int
    angle_x_rad: float  # image x (right, looking along the optical axis); rad
    angle_y_rad: float  # image y (down in the image; the image top is the body's nose); rad
    distance_m: float | None  # camera to marker, m; None when the sender does not know it
    p_BD_m: Vec3  # deck centre D relative to the body, body FLU axes, m (position_valid)
    position_valid: bool
    q_BD: Quat = (1.0, 0.0, 0.0, 0.0)  # deck D orientation in body FLU (orientation_valid)
    orientation_valid: bool = False


@dataclass(frozen=True, slots=True)
class GlobalPositionEstimate(Message):
    """The flight controller's own fused position (MAVLink GLOBAL_POSITION_INT), converted.

    Not a raw sensor: the autopilot's EKF output, useful as a cross-check of
    the gateway's estimator. ``yaw_W_rad`` is the heading as a yaw about W's z
    (0 = facing east, counter-clockwise positive); ``None`` when unknown.
    """

    TYPE_ID = 0x0306
    stamp_ns: int
    rx_ns: int
    seq: int
    p_W_m: Vec3  # geodetic converted to W about the configured origin
    v_W_mps: Vec3
    height_above_home_m: float
    yaw_W_rad: float | None


class ClockSource(IntEnum):
    """How a MAVLink sender's clock is mapped onto the gateway's."""

    NONE = 0  # no estimate yet: stamp_ns = rx_ns
    ARRIVAL = 1  # filtered minimum of (arrival - sender time)
    TIMESYNC = 2  # MAVLink TIMESYNC round trips, minimum-RTT filtered


@dataclass(frozen=True, slots=True)
class SensorStreamStatus(Message):
    """Freshness and rate of one sensor stream as the driver sees it (about 1 Hz).

    ``stale`` is true when nothing arrived for longer than the stream's
    timeout (or nothing ever arrived). ``late`` counts samples whose
    measurement was older than the stream's latency limit on arrival (they
    are still published, with their true ``stamp_ns``). ``dropouts`` counts
    stale episodes since start.
    """

    TYPE_ID = 0x0307
    stamp_ns: int
    seq: int
    stream: str  # "imu", "gps", "baro", "attitude", "landing_target", "global_position"
    source: str  # MAVLink message feeding it, e.g. "HIGHRES_IMU"
    count: int
    rate_hz: float  # from the median arrival period over the recent window
    age_s: float | None  # since the last arrival; None before the first
    latency_ms_median: float | None  # arrival minus measurement time
    stale: bool
    late: int
    dropouts: int


@dataclass(frozen=True, slots=True)
class MavlinkLinkStatus(Message):
    """Counters and clock state of the MAVLink link (about 1 Hz)."""

    TYPE_ID = 0x0308
    stamp_ns: int
    seq: int
    system_id: int  # the flight controller followed (0 before its first heartbeat)
    component_id: int
    autopilot: int  # MAV_AUTOPILOT of its heartbeat
    vehicle_type: int  # MAV_TYPE of its heartbeat
    system_status: int  # MAV_STATE of its heartbeat
    heartbeat_age_s: float | None
    rx_msgs: int  # valid MAVLink messages
    rx_bytes: int
    bad_bytes: int  # bytes outside any frame (line noise, foreign protocols)
    crc_errors: int  # frames whose checksum failed (noise, or a dialect / CRC_EXTRA mismatch)
    bad_frames: int  # other refused frames (bad length, bad flags)
    unknown_msgs: int  # well-formed frames of message ids outside the common dialect
    ignored_msgs: int  # known messages this driver does not use
    invalid_msgs: int  # used messages refused for non-finite or out-of-range values
    foreign_msgs: int  # from systems other than the one followed
    seq_lost: int  # gaps in the flight controller's MAVLink sequence numbers
    reboots: int  # the sender's boot clock went backwards
    clock_source: ClockSource
    clock_offset_ns: int  # gateway time minus sender boot time
    timesync_rtt_us: float | None
    tx_msgs: int


# SIM_SEED travels bytewise in PARAM_SET's float field (drivers.mavlink.codec): up to this
# value its bits are a finite float32; above, a NaN, whose bits float conversions may not keep.
SIM_SEED_MAX = 0x7F7FFFFF


@dataclass(frozen=True, slots=True)
class SimSeedRequest(Message):
    """The seed an emulated flight controller is to draw its sensor noise from, from now on:
    the selected flight's seed, published by the loop as a flight on the sensors is armed.

    The MAVLink driver passes it on as ``PARAM_SET SIM_SEED`` (only with ``set_sim_seed``:
    an emulated flight controller), so that the cell's flight and the simulation of the same
    seed draw the same sensor biases (``controller.scenario_spec.realize``'s sensor seed).
    """

    TYPE_ID = 0x0309
    stamp_ns: int
    seq: int
    seed: int  # 0 .. SIM_SEED_MAX
