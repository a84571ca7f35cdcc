"""Mission phases (paper §2, docs/control.md "Mission phases") and the events that change them."""

from dataclasses import dataclass
from enum import IntEnum

from hilmsg.codec import Message
from hilmsg.frames import Vec3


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


@dataclass(frozen=True, slots=True)
class FlightResult(Message):
    """The outcome of one flight on the sensors, in the terms of a simulated run: the JSON
    of ``controller.flight_sim.RunResult.as_dict()`` (touchdown measured and judged as the
    simulation does, the mission's counters, the estimators against the model's truth),
    published once as the flight ends (completed or aborted)."""

    TYPE_ID = 0x0405
    stamp_ns: int
    seq: int
    scenario: str
    seed: int
    success: bool
    result_json: str


@dataclass(frozen=True, slots=True)
class DeckReport(Message):
    """A coarse report of where the deck is (a ship's own GPS/AIS, or a surveyed pad).

    What SEARCH navigates toward before the camera sees the marker. Frame W,
    SI. ``sigma_p_m`` (horizontal, per axis), ``sigma_z_m`` (vertical) and
    ``sigma_v_mps`` are 1σ of the report itself (a surveyed static pad:
    centimetres; a ship's GPS: metres horizontally, the deck's height above
    the sea known to decimetres).
    """

    TYPE_ID = 0x0404
    stamp_ns: int  # time the position was valid, gateway clock
    seq: int
    p_WD_m: Vec3  # deck (landing spot) position in W
    v_WD_mps: Vec3
    sigma_p_m: float
    sigma_z_m: float
    sigma_v_mps: float
