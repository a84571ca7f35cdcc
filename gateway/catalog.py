"""What the gateway needs to know about scenarios: a thin, re-pointable catalogue.

The REST API and :class:`gateway.service.GatewayService` see scenarios only
through :class:`ScenarioCatalog` (list with one-line descriptions, details of
one, validation of operator overrides). :class:`BuiltinCatalog` adapts the
built-in :data:`controller.scenario.BUILTIN` scenarios; when the scenario
registry (TOML specs) lands, a second adapter over it replaces this one and
nothing else in the gateway changes.

Overrides are a flat JSON object of field names (dotted for nested ones, e.g.
``"deck.velocity"``) to values; the loop receives them verbatim as the JSON
argument of the SELECT_SCENARIO command. Validation here is the gateway's
early answer to the operator (4xx with the reason); the loop checks again.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from hilmsg.errors import ConfigError


@dataclass(frozen=True, slots=True)
class ScenarioSummary:
    name: str
    description: str


class ScenarioCatalog(Protocol):
    """The scenarios an operator may select."""

    def list(self) -> list[ScenarioSummary]: ...

    def get(self, name: str) -> dict[str, Any] | None:
        """JSON-able details of one scenario, ``None`` if unknown."""
        ...

    def validate(self, name: str, overrides: Mapping[str, Any]) -> str:
        """``""`` when ``name`` with ``overrides`` is usable, else the reason a person reads."""
        ...


def jsonable(value: Any) -> Any:
    """Dataclasses, tuples, enums and numpy values as JSON-able Python (inf → None)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, enum.Enum):
        return value.name
    if isinstance(value, bool | int | str) or value is None:
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return jsonable(value.tolist())
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    return str(value)


# Overridable fields of a FlightScenario: name → number of floats (1 = a scalar).
_FLIGHT_OVERRIDES: dict[str, int] = {
    "start_p_W": 3,
    "start_yaw_rad": 1,
    "approach_duration_s": 1,
    "duration_s": 1,
    "contact_offset_m": 1,
    "sync_window_s": 1,
    "deck.p0": 3,
    "deck.velocity": 3,
    "deck.yaw_rad": 1,
}


def _as_floats(key: str, value: Any, n: int) -> float | tuple[float, ...]:
    def one(v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ConfigError(f"override {key}: expected a number, got {v!r}")
        f = float(v)
        if not math.isfinite(f):
            raise ConfigError(f"override {key}: must be finite")
        return f

    if n == 1:
        return one(value)
    if not isinstance(value, list | tuple) or len(value) != n:
        raise ConfigError(f"override {key}: expected a list of {n} numbers, got {value!r}")
    return tuple(one(v) for v in value)


class BuiltinCatalog:
    """Adapter over :data:`controller.scenario.BUILTIN` (``FlightScenario`` dataclasses)."""

    def __init__(self, scenarios: Mapping[str, Any] | None = None) -> None:
        if scenarios is None:
            from controller.scenario import BUILTIN

            scenarios = BUILTIN
        self._scenarios = dict(scenarios)

    def list(self) -> list[ScenarioSummary]:
        return [
            ScenarioSummary(name, str(getattr(s, "description", "")))
            for name, s in sorted(self._scenarios.items())
        ]

    def get(self, name: str) -> dict[str, Any] | None:
        s = self._scenarios.get(name)
        if s is None:
            return None
        details = jsonable(s)
        assert isinstance(details, dict)
        details["overridable"] = sorted(_FLIGHT_OVERRIDES)
        return details

    def apply(self, name: str, overrides: Mapping[str, Any]) -> Any:
        """The scenario with ``overrides`` applied (raises ``ConfigError`` with the reason)."""
        base = self._scenarios.get(name)
        if base is None:
            known = ", ".join(sorted(self._scenarios)) or "none"
            raise ConfigError(f"unknown scenario {name!r} (known: {known})")
        top: dict[str, Any] = {}
        deck: dict[str, Any] = {}
        for key, value in overrides.items():
            n = _FLIGHT_OVERRIDES.get(key)
            if n is None:
                allowed = ", ".join(sorted(_FLIGHT_OVERRIDES))
                raise ConfigError(f"override {key!r} is not overridable (allowed: {allowed})")
            v = _as_floats(key, value, n)
            if key.startswith("deck."):
                deck[key.removeprefix("deck.")] = v
            else:
                top[key] = v
        try:
            if deck:
                top["deck"] = dataclasses.replace(base.deck, **deck)
            return dataclasses.replace(base, **top)
        except ConfigError:
            raise
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"scenario {name!r}: {exc}") from exc

    def validate(self, name: str, overrides: Mapping[str, Any]) -> str:
        try:
            self.apply(name, overrides)
        except ConfigError as exc:
            return str(exc)
        return ""
