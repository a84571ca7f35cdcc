"""Sensor samples as the estimator consumes them: SI, world frame W or body B (FLU).

The MAVLink driver converts from MAVLink's NED/FRD and wire units to these.
``stamp_ns`` is the gateway's clock at which the quantity was *measured* (the
driver removes the sender's clock offset); ``rx_ns`` is when it arrived.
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
    stamp_ns: int
    rx_ns: int
    seq: int
    target_id: int
    angle_x_rad: float
    angle_y_rad: float
    distance_m: float | None
    p_BD_m: Vec3
    position_valid: bool
