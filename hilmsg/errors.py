"""The project's error hierarchy: every error a person may see carries its reason.

::

    HilError
    ├── ConfigError        a configuration or scenario that cannot be used as given
    ├── DecodeError        bytes that are not a valid message (wire or bus)
    ├── SafetyError        a command refused before it could reach a device
    │   └── LimitViolation a joint / stroke / speed / acceleration limit would be exceeded
    └── NotReady           a precondition is unmet (arming, a device not yet streaming)
"""


class HilError(Exception):
    """Root of every error raised on purpose by hil-gateway."""


class ConfigError(HilError, ValueError):
    """A configuration, scenario or parameter set that cannot be used."""


class DecodeError(HilError, ValueError):
    """Bytes that do not decode into a valid message."""


class SafetyError(HilError):
    """A command refused: nothing was sent to the device."""


class LimitViolation(SafetyError):
    """A command beyond a joint, stroke, speed or acceleration limit."""

    def __init__(self, what: str, value: float, limit: float, unit: str) -> None:
        super().__init__(f"{what} = {value:.6g} {unit} beyond limit {limit:.6g} {unit}")
        self.what = what
        self.value = value
        self.limit = limit
        self.unit = unit


class NotReady(HilError):
    """A precondition is unmet; ``reasons`` names each one."""

    def __init__(self, reasons: list[str]) -> None:
        super().__init__("; ".join(reasons) if reasons else "not ready")
        self.reasons = list(reasons)
