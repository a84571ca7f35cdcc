"""Mission phases (paper §2, specs/control.md §3) and the events that change them."""

from dataclasses import dataclass
from enum import IntEnum

from hilmsg.codec import Message


class Phase(IntEnum):
    IDLE = 0  # disarmed
    SEARCH = 1
    TRACK = 2
    OBSERVE = 3
    APPROACH = 4
    TOUCHDOWN = 5
    FOLLOW = 6  # synchronised with the deck after touchdown
    MISSED_APPROACH = 7
    ABORT = 8
    HOLD = 9  # armed, holding position (e.g. search exhausted)
    PREPARE = 10  # armed: the devices move to the scenario's start pose before the clock runs


@dataclass(frozen=True, slots=True)
class MissionEvent(Message):
    """A phase transition or a notable event, with the reason a person needs."""

    TYPE_ID = 0x0401
    stamp_ns: int
    seq: int
    t_s: float  # scenario time
    from_phase: Phase
    to_phase: Phase
    reason: str
