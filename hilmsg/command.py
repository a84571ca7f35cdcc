"""Operator commands from the gateway to the loop (and to every driver, for abort).

The gateway publishes a :class:`MissionCommand` on ``hil/<cell>/mission/command``
for every accepted REST request that changes the mission. The loop acts on it
and reports the result in its :class:`~hilmsg.loop.LoopStatus` (``command_seq``
echoes the last command it applied, ``last_refusal`` says why it refused one).

ABORT is also what every driver listens for on the same key: whatever the
loop does, a driver that sees an ABORT holds (robot) or parks (Stewart)
until a RESET. An abort therefore works with a dead or misbehaving loop.
"""

import json
from dataclasses import dataclass
from enum import IntEnum

from hilmsg.codec import Message
from hilmsg.errors import ConfigError


class CommandKind(IntEnum):
    # scenario name in ``scenario``; in ``argument`` a JSON object of overrides, with the
    # realisation's seed (sea, dispersions, sensor noise; as ``hilgw montecarlo --seed``)
    # under the reserved key ``"seed"`` (absent: 0)
    SELECT_SCENARIO = 1
    ARM = 2  # start flying the selected scenario
    ABORT = 3  # safe retreat then hold; drivers hold/park at once
    RESET = 4  # back to IDLE (disarmed), clears an abort
    SHUTDOWN = 5  # the supervisor is stopping the cell: hold, park, exit


@dataclass(frozen=True, slots=True)
class MissionCommand(Message):
    TYPE_ID = 0x0601
    stamp_ns: int
    seq: int  # gateway's command counter; the loop echoes the last one applied
    kind: CommandKind
    scenario: str
    argument: str  # JSON (overrides and seed for SELECT_SCENARIO) or free text
    issued_by: str  # the authenticated operator, for the audit trail
    reason: str


SEED_KEY = "seed"  # the seed's key in a SELECT_SCENARIO argument
SEED_MAX = 2**31 - 1


def select_argument(overrides: dict[str, object], seed: int = 0) -> str:
    """The ``argument`` of a SELECT_SCENARIO command: the overrides, and the seed if not 0."""
    if SEED_KEY in overrides:
        raise ValueError(f"{SEED_KEY!r} is not an override: pass it as the seed")
    if not 0 <= seed <= SEED_MAX:
        raise ValueError(f"seed {seed} outside 0..{SEED_MAX}")
    return json.dumps({**overrides, SEED_KEY: seed} if seed else overrides)


def parse_select_argument(argument: str) -> tuple[dict[str, object], int]:
    """(overrides, seed) of a SELECT_SCENARIO argument; ConfigError if it is not one."""
    value = json.loads(argument) if argument.strip() else {}
    if not isinstance(value, dict):
        raise ConfigError("scenario overrides must be a JSON object")
    seed = value.pop(SEED_KEY, 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
        raise ConfigError(f"seed must be an integer in 0..{SEED_MAX}, got {seed!r}")
    return value, seed
