"""The one lifecycle of every device, real or emulated (ros2_control style).

::

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE
         ^                           |  ^                     |
         |                           |  +----deactivate()-----+
         +---------close()-----------+        (idempotent, never raises)
    any state --fault--> ERROR --deactivate()--> INACTIVE

* ``configure()`` validates parameters, opens sockets, allocates buffers; no motion.
* ``activate()`` starts streaming / serving; a driver ramps in from the measured state.
* ``deactivate()`` stops motion safely (hold or park), idempotent, never raises.
* ``close()`` releases every resource; calls ``deactivate()`` first if needed.

Each implementation documents what it outputs before its first valid input and
what it does on a missed deadline.
"""

from enum import IntEnum
from typing import Protocol


class LifecycleState(IntEnum):
    UNCONFIGURED = 0
    INACTIVE = 1
    ACTIVE = 2
    ERROR = 3
    CLOSED = 4


class Device(Protocol):
    @property
    def state(self) -> LifecycleState: ...
    def configure(self) -> None: ...
    def activate(self) -> None: ...
    def deactivate(self) -> None: ...
    def close(self) -> None: ...
