"""What the gateway needs to know about scenarios: a thin, re-pointable catalogue.

The REST API and :class:`gateway.service.GatewayService` see scenarios only
through :class:`ScenarioCatalog` (list with one-line descriptions, details of
one, validation of operator overrides). :class:`SpecCatalog` adapts the
scenario registry of :mod:`controller.scenario_spec` (the TOML files in
``controller/scenarios/``), the same registry and the same override rules the
loop flies from, so what the REST API accepts is what the loop accepts.

Overrides are a flat JSON object of field names (dotted for nested ones, e.g.
``"deck.velocity_W_mps"``) to values; the loop receives them verbatim as the
JSON argument of the SELECT_SCENARIO command. Validation here is the
gateway's early answer to the operator (4xx with the reason); the loop checks
again (and checks the scenario's reachability in the cell).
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


def _leaf_keys(data: Mapping[str, Any], prefix: str = "") -> list[str]:
    out: list[str] = []
    for k, v in data.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.extend(_leaf_keys(v, key + "."))
        else:
            out.append(key)
    return out


def _check_finite(key: str, value: Any) -> None:
    """JSON as Python parses it admits NaN and Infinity: no scenario field takes them."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"override {key!r}: must be finite, got {value!r}")
    if isinstance(value, list | tuple):
        for v in value:
            _check_finite(key, v)
    if isinstance(value, Mapping):
        for k, v in value.items():
            _check_finite(f"{key}.{k}", v)


class SpecCatalog:
    """Adapter over the scenario registry (:func:`controller.scenario_spec.builtin_scenarios`)."""

    def __init__(self, scenarios: Mapping[str, Any] | None = None) -> None:
        if scenarios is None:
            from controller.scenario_spec import builtin_scenarios

            scenarios = builtin_scenarios()
        self._scenarios = dict(scenarios)

    def list(self) -> list[ScenarioSummary]:
        return [ScenarioSummary(name, s.description) for name, s in sorted(self._scenarios.items())]

    def get(self, name: str) -> dict[str, Any] | None:
        s = self._scenarios.get(name)
        if s is None:
            return None
        details = jsonable(s.model_dump())
        assert isinstance(details, dict)
        details["overridable"] = sorted(_leaf_keys(s.model_dump()))
        return details

    def apply(self, name: str, overrides: Mapping[str, Any]) -> Any:
        """The scenario with ``overrides`` applied (raises ``ConfigError`` with the reason)."""
        from controller.scenario_spec import with_overrides

        base = self._scenarios.get(name)
        if base is None:
            known = ", ".join(sorted(self._scenarios)) or "none"
            raise ConfigError(f"unknown scenario {name!r} (known: {known})")
        for key, value in overrides.items():
            if not isinstance(key, str) or not key:
                raise ConfigError(f"override key {key!r}: must be a non-empty string")
            _check_finite(key, value)
        return with_overrides(base, dict(overrides))

    def validate(self, name: str, overrides: Mapping[str, Any]) -> str:
        try:
            self.apply(name, overrides)
        except ConfigError as exc:
            return str(exc)
        return ""
