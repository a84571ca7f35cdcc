"""Health of a process or device, published periodically by every driver and the loop."""

from dataclasses import dataclass
from enum import IntEnum

from hilmsg.codec import Message


class HealthState(IntEnum):
    OK = 0
    DEGRADED = 1  # working, with a problem worth showing (loss, jitter)
    FAULT = 2  # not working: the device holds or is parked
    OFFLINE = 3  # no peer (not yet connected, or gone)


@dataclass(frozen=True, slots=True)
class DeviceHealth(Message):
    TYPE_ID = 0x0501
    stamp_ns: int
    seq: int
    device: str  # "robot", "stewart", "mavlink", "loop", ...
    state: HealthState
    detail: str  # human-readable reason for the state
    rx_rate_hz: float
    period_jitter_us_p99: float
    loss_ratio: float
    rx_bad: int  # datagrams / frames refused (malformed, foreign source, ...)
    tx_count: int
    rx_count: int
