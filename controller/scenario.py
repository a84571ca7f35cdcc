"""What a closed-loop run flies: start, deck motion, approach timing, wind.

:class:`FlightScenario` is the resolved, validated form the simulation
consumes; the built-in ones are in :data:`BUILTIN` (paper §5 and its moving
variant).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from controller.deck import Harmonic, MovingDeck
from controller.wind import WindModel
from hilmsg.errors import ConfigError

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class FlightScenario:
    name: str
    description: str
    start_p_W: Vec3
    deck: MovingDeck
    approach_duration_s: float
    duration_s: float
    start_yaw_rad: float = 0.0
    # Height of the vehicle's reference point (CG) above the deck pad at contact.
    contact_offset_m: float = 0.0
    wind: WindModel = field(default_factory=WindModel)
    sync_window_s: float = 5.0  # the final window over which synchronisation is measured

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in self.start_p_W):
            raise ConfigError(f"scenario {self.name}: start position must be finite")
        if not 0.0 < self.approach_duration_s <= self.duration_s:
            raise ConfigError(
                f"scenario {self.name}: need 0 < approach_duration_s "
                f"({self.approach_duration_s}) ≤ duration_s ({self.duration_s})"
            )
        if not 0.0 < self.sync_window_s <= self.duration_s:
            raise ConfigError(f"scenario {self.name}: sync window must fit in the run")

    @property
    def moving(self) -> bool:
        d = self.deck
        return d.velocity != (0.0, 0.0, 0.0) or bool(d.heave or d.roll or d.pitch)


# The hybrid flies nose first: its heading points from the start to the platform.
_PAPER_HEADING_RAD = math.atan2(23.0, 2.6)

PAPER = FlightScenario(
    name="paper",
    description="Paper §5: from (0, 0, 2.445) m onto the static platform at (2.6, 23, 1.655) m",
    start_p_W=(0.0, 0.0, 2.445),
    deck=MovingDeck(p0=(2.6, 23.0, 1.655)),
    approach_duration_s=15.0,
    duration_s=20.0,
    start_yaw_rad=_PAPER_HEADING_RAD,
)

PAPER_MOVING = FlightScenario(
    name="paper-moving",
    description="Paper §5 with the platform translating at 0.5 m/s and heaving ±0.1 m; "
    "the vehicle ends synchronised with it",
    start_p_W=(0.0, 0.0, 2.445),
    deck=MovingDeck(
        p0=(2.6, 23.0, 1.655),
        velocity=(0.3, 0.4, 0.0),
        heave=(Harmonic(0.10, 2.0 * math.pi / 6.0),),
    ),
    approach_duration_s=15.0,
    duration_s=25.0,
    start_yaw_rad=_PAPER_HEADING_RAD,
)

BUILTIN: dict[str, FlightScenario] = {s.name: s for s in (PAPER, PAPER_MOVING)}
