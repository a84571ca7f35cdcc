"""Stewart platform messages between the loop and the Stewart driver (SI units)."""

from dataclasses import dataclass
from enum import IntEnum

from hilmsg.codec import Message
from hilmsg.frames import Joints6, Vec3


class StewartCommand(IntEnum):
    """What the driver asks of the platform controller (the wire command word)."""

    HOLD = 0  # keep the present lengths
    ENGAGE = 1  # follow the streamed lengths
    PARK = 2  # ramp to the park (settled) lengths and stop


class StewartState(IntEnum):
    """Platform controller state as reported in its feedback."""

    OFF = 0
    PARKED = 1
    ENGAGING = 2
    ENGAGED = 3
    HOLDING = 4
    PARKING = 5
    FAULT = 6


@dataclass(frozen=True, slots=True)
class StewartLegTarget(Message):
    """Leg lengths (joint centre to joint centre, m) for one cycle, from the loop."""

    TYPE_ID = 0x0201
    stamp_ns: int
    seq: int
    lengths_m: Joints6
    speeds_mps: Joints6  # feed-forward
    command: StewartCommand


@dataclass(frozen=True, slots=True)
class StewartFeedback(Message):
    """Measured leg lengths and the platform pose solved from them (FK), in frame P."""

    TYPE_ID = 0x0202
    stamp_ns: int
    seq: int
    lengths_m: Joints6
    state: StewartState
    faults: int  # bit mask, see docs/stewart-protocol.md
    p_PD_m: Vec3  # deck position in the platform base frame
    rpy_PD_rad: Vec3  # roll, pitch, yaw (ZYX) of the deck in P
    fk_valid: bool
