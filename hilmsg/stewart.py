"""Stewart platform messages between the loop and the Stewart driver (SI units)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, IntFlag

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


class StewartFault(IntFlag):
    """Bits of the controller's fault word (``StewartFeedback.faults``, the wire's uint16).

    Byte-exact definitions, and which bits latch, are in ``docs/stewart-protocol.md``.
    """

    NONE = 0
    WATCHDOG = 0x0001  # the command stream stopped; the legs were stopped (latched)
    ACTUATOR = 0x0002  # an actuator reported a fault: which one is in LEG_1..LEG_6
    END_STOP = 0x0004  # a leg is at an end stop
    LIMIT = 0x0008  # a command beyond the controller's own limits was clamped or refused
    BAD_PACKET = 0x0010  # an invalid datagram arrived since the previous feedback
    SEQUENCE = 0x0020  # a stale or duplicate command was discarded since the previous feedback
    LEG_1 = 0x0100
    LEG_2 = 0x0200
    LEG_3 = 0x0400
    LEG_4 = 0x0800
    LEG_5 = 0x1000
    LEG_6 = 0x2000

    @staticmethod
    def leg(index: int) -> StewartFault:
        """The actuator bit of leg ``index`` (0..5)."""
        if not 0 <= index < 6:
            raise ValueError(f"leg index {index} is not in 0..5")
        return StewartFault(0x0100 << index)

    @staticmethod
    def describe(bits: int) -> str:
        """Readable list of the set bits, e.g. ``"WATCHDOG|LEG_3"``; ``"none"`` when clear."""
        names = [f.name for f in StewartFault if f.value and bits & f.value and f.name]
        unknown = bits & ~sum(f.value for f in StewartFault)
        if unknown:
            names.append(f"0x{unknown:04x}")
        return "|".join(n for n in names if n) or "none"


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
    faults: int  # StewartFault bits, see docs/stewart-protocol.md
    p_PD_m: Vec3  # deck position in the platform base frame
    rpy_PD_rad: Vec3  # roll, pitch, yaw (ZYX) of the deck in P
    fk_valid: bool
