"""Operator commands from the gateway to the loop (and to every driver, for abort).

The gateway publishes a :class:`MissionCommand` on ``hil/<cell>/mission/command``
for every accepted REST request that changes the mission. The loop acts on it
and reports the result in its :class:`~hilmsg.loop.LoopStatus` (``command_seq``
echoes the last command it applied, ``last_refusal`` says why it refused one).

ABORT is also what every driver listens for on the same key: whatever the
loop does, a driver that sees an ABORT holds (robot) or parks (Stewart)
until a RESET. An abort therefore works with a dead or misbehaving loop.
"""

from dataclasses import dataclass
from enum import IntEnum

from hilmsg.codec import Message


class CommandKind(IntEnum):
    SELECT_SCENARIO = 1  # scenario name in ``scenario``, overrides as JSON in ``argument``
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
    argument: str  # JSON (overrides for SELECT_SCENARIO) or free text
    issued_by: str  # the authenticated operator, for the audit trail
    reason: str
