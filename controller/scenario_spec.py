"""Scenarios as validated models with a file format users write (TOML), and the built-in ones.

A scenario file says where the vehicle starts, how the deck moves (given
sinusoids and/or a sea state), what the deck report, wind and sensors are
like (including faults: GPS outages, marker dropout bursts, gusts), and may
override any parameter of the estimators and the mission. Everything is
checked on load (pydantic: unknown keys, types, ranges) with the reason a
person needs. Built-ins are package data in ``controller/scenarios/*.toml``;
``hilgw sim --scenario path/to/file.toml`` accepts a user's file.

A spec plus a seed gives one realisation (:func:`realize`): the sea's
phases, sensor noise and the Monte Carlo dispersions all derive from that
seed, so a run is reproducible. ``paper`` and ``paper-moving`` resolve to
exactly :data:`controller.scenario.BUILTIN`'s flight scenarios (the golden
runs of the ideal-knowledge path).

File format (every section optional except ``name``, ``start``, ``deck``)::

    name = "ss4"
    description = "one line shown by hilgw scenarios"
    duration_s = 120.0            # the longest a run may take
    follow_s = 3.0                # flown after touchdown (synchronised following)

    [start]
    p_W_m = [0.0, -15.0, 6.0]
    yaw_toward_deck = true        # or yaw_deg = 90.0

    [deck]
    p0_W_m = [0.0, 0.0, 1.5]
    velocity_W_mps = [0.25, 0.0, 0.0]
    [deck.sea]                    # a sea state, Froude-scaled (controller.deck_motion)
    sea_state = 4
    froude_scale = 10.0
    [[deck.heave]]                # and/or given sinusoids (amplitude m or deg, period s)
    amplitude = 0.1
    period_s = 6.0

    [report]                      # the coarse deck report SEARCH navigates toward
    sigma_p_m = 2.0

    [wind]
    steady_mps = [3.0, 0.0, 0.0]
    turbulence = { sigma_mps = 0.5 }
    [[wind.gusts]]
    start_s = 30.0
    duration_s = 3.0
    amplitude_mps = [0.0, 4.0, 0.0]

    [sensors.camera]              # any field of controller.sensor_models.*Params
    burst_rate_per_min = 4.0
    burst_max_s = 2.0
    [sensors.gps]
    outages = [[40.0, 20.0]]      # (start_s, duration_s)

    [mission]                     # any field of controller.mission.MissionParams
    track_height_m = 2.0
    [estimator.eskf]              # controller.eskf.EskfParams
    [estimator.deck]              # controller.deck_estimator.DeckEstimatorParams

    [monte_carlo]                 # dispersions per seed
    start_sigma_m = [2.0, 2.0, 0.5]

    [success]                     # what counts as a landing
    max_horizontal_error_m = 0.25
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from controller.deck import Harmonic, MovingDeck
from controller.deck_estimator import DeckEstimatorParams
from controller.deck_motion import SEA_STATES, SeaDeckParams, heave_band_rad_s, sea_deck
from controller.eskf import EskfParams
from controller.mission import MissionParams
from controller.scenario import FlightScenario
from controller.sensor_models import (
    BaroModelParams,
    CameraModelParams,
    DeckReportParams,
    GpsModelParams,
    HeadingModelParams,
    ImuModelParams,
    flight_seed_sequences,
)
from controller.wind import Gust, Turbulence, WindModel
from hilmsg.errors import ConfigError

Vec3 = tuple[float, float, float]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _finite3(v: Vec3) -> Vec3:
    if not all(math.isfinite(x) for x in v):
        raise ValueError("components must be finite")
    return v


class HarmonicSpec(_Model):
    amplitude: float  # m for heave, degrees for roll and pitch
    period_s: float = Field(gt=0.0)
    phase_deg: float = 0.0


class SeaSpec(_Model):
    sea_state: int = Field(ge=3, le=6)
    froude_scale: float = Field(default=10.0, ge=1.0)
    components: int = Field(default=24, ge=1, le=200)
    ship_speed_mps: float = 0.0  # full scale, for the encounter frequency
    wave_heading_deg: float = 180.0
    lever_arm_m: tuple[float, float] = (0.0, 0.0)
    heave_gain: float = Field(default=1.0, ge=0.0)
    attitude_gain: float = Field(default=1.0, ge=0.0)


class DeckSpec(_Model):
    p0_W_m: Vec3
    velocity_W_mps: Vec3 = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    heave: tuple[HarmonicSpec, ...] = ()
    roll: tuple[HarmonicSpec, ...] = ()
    pitch: tuple[HarmonicSpec, ...] = ()
    sea: SeaSpec | None = None
    size_m: float = Field(default=2.0, gt=0.0)  # half-width of the deck surface

    _v = field_validator("p0_W_m", "velocity_W_mps")(_finite3)


class StartSpec(_Model):
    p_W_m: Vec3
    yaw_deg: float | None = None
    yaw_toward_deck: bool = False

    _v = field_validator("p_W_m")(_finite3)


class TurbulenceSpec(_Model):
    sigma_mps: float = Field(default=0.0, ge=0.0)
    length_scale_m: float = Field(default=50.0, gt=0.0)
    airspeed_mps: float = Field(default=5.0, gt=0.0)


class GustSpec(_Model):
    start_s: float
    duration_s: float = Field(gt=0.0)
    amplitude_mps: Vec3


class WindSpec(_Model):
    steady_mps: Vec3 = (0.0, 0.0, 0.0)
    gusts: tuple[GustSpec, ...] = ()
    turbulence: TurbulenceSpec = TurbulenceSpec()


class SensorsSpec(_Model):
    imu: ImuModelParams = ImuModelParams()
    gps: GpsModelParams = GpsModelParams()
    baro: BaroModelParams = BaroModelParams()
    heading: HeadingModelParams = HeadingModelParams()
    camera: CameraModelParams = CameraModelParams()


class EstimatorSpec(_Model):
    eskf: EskfParams = EskfParams()
    deck: DeckEstimatorParams = DeckEstimatorParams()
    # Tune the heave bank to the deck's motion (an operator knows the sea state): the band
    # holding 90 % of the heave variance, and its σ as the prior.
    auto_heave_band: bool = True


class IdealSpec(_Model):
    """The ideal-knowledge run (``hilgw sim --ideal``): one quintic onto the deck."""

    approach_duration_s: float = Field(default=15.0, gt=0.0)
    duration_s: float = Field(default=20.0, gt=0.0)
    contact_offset_m: float = 0.0
    sync_window_s: float = Field(default=5.0, gt=0.0)


class MonteCarloSpec(_Model):
    start_sigma_m: Vec3 = (0.0, 0.0, 0.0)  # 1σ dispersion of the start per axis
    deck_sigma_m: Vec3 = (0.0, 0.0, 0.0)  # of the deck's initial position
    wind_direction_random: bool = False  # rotate the steady wind and gusts at random


class SuccessSpec(_Model):
    """A run succeeds when it touches the deck in APPROACH (a planned landing) within these."""

    max_horizontal_error_m: float = Field(default=0.25, gt=0.0)
    max_vertical_speed_mps: float = Field(default=1.0, gt=0.0)
    max_horizontal_speed_mps: float = Field(default=0.5, gt=0.0)
    max_relative_tilt_deg: float = Field(default=15.0, gt=0.0)


class ScenarioSpec(_Model):
    name: str = Field(min_length=1)
    description: str = ""
    duration_s: float = Field(default=120.0, gt=0.0)
    follow_s: float = Field(default=3.0, ge=0.0)
    start: StartSpec
    deck: DeckSpec
    report: DeckReportParams = DeckReportParams()
    wind: WindSpec = WindSpec()
    sensors: SensorsSpec = SensorsSpec()
    estimator: EstimatorSpec = EstimatorSpec()
    mission: MissionParams = MissionParams()
    ideal: IdealSpec = IdealSpec()
    monte_carlo: MonteCarloSpec = MonteCarloSpec()
    success: SuccessSpec = SuccessSpec()
    wing: bool = True
    motor_dynamics: bool = True

    @field_validator("description")
    @classmethod
    def _one_line(cls, v: str) -> str:
        return " ".join(v.split())

    @model_validator(mode="after")
    def _check(self) -> ScenarioSpec:
        if self.ideal.approach_duration_s > self.ideal.duration_s:
            raise ValueError("ideal.approach_duration_s must be ≤ ideal.duration_s")
        if self.start.yaw_toward_deck and self.start.yaw_deg is not None:
            raise ValueError("start: give yaw_deg or yaw_toward_deck, not both")
        return self


# --- loading ------------------------------------------------------------------------------------


def _describe(exc: ValidationError, origin: str) -> str:
    parts = []
    for e in exc.errors():
        loc = ".".join(str(x) for x in e["loc"]) or "(top level)"
        parts.append(f"{loc}: {e['msg']}")
    return f"{origin}: " + "; ".join(parts)


def parse_scenario(data: dict[str, Any], origin: str = "scenario") -> ScenarioSpec:
    try:
        return ScenarioSpec.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_describe(exc, origin)) from None


def load_file(path: Path) -> ScenarioSpec:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return parse_scenario(data, str(path))


def _builtin_files() -> dict[str, Any]:
    root = resources.files("controller.scenarios")
    return {
        p.name.removesuffix(".toml"): p
        for p in root.iterdir()
        if p.name.endswith(".toml") and p.is_file()
    }


def builtin_names() -> list[str]:
    return sorted(_builtin_files())


def builtin_scenarios() -> dict[str, ScenarioSpec]:
    out = {}
    for name, res in sorted(_builtin_files().items()):
        spec = parse_scenario(tomllib.loads(res.read_text(encoding="utf-8")), f"{name}.toml")
        if spec.name != name:
            raise ConfigError(f"{name}.toml declares name {spec.name!r}: must match its file")
        out[name] = spec
    return out


def load_scenario(name_or_path: str) -> ScenarioSpec:
    """A built-in by name, or a TOML file by path."""
    files = _builtin_files()
    if name_or_path in files:
        res = files[name_or_path]
        return parse_scenario(
            tomllib.loads(res.read_text(encoding="utf-8")), f"{name_or_path}.toml"
        )
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return load_file(path)
    known = ", ".join(sorted(files))
    raise ConfigError(f"unknown scenario {name_or_path!r} (built-in: {known}; or a .toml file)")


def with_overrides(spec: ScenarioSpec, overrides: dict[str, Any]) -> ScenarioSpec:
    """``spec`` with dotted-key overrides (``{"deck.velocity_W_mps": [1, 0, 0]}``), validated."""
    data = spec.model_dump()
    for key, value in overrides.items():
        node = data
        parts = key.split(".")
        for p in parts[:-1]:
            if not isinstance(node, dict) or p not in node:
                raise ConfigError(f"override {key!r}: no such section {p!r}")
            node = node[p]
        if not isinstance(node, dict) or parts[-1] not in node:
            raise ConfigError(f"override {key!r}: no such field")
        node[parts[-1]] = value
    return parse_scenario(data, f"{spec.name} with overrides")


# --- realisation --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Realization:
    """One seeded instance of a scenario: everything a run needs, resolved."""

    spec: ScenarioSpec
    seed: int
    flight: FlightScenario  # start, deck, wind (also what the ideal path flies)
    deck_estimator: DeckEstimatorParams
    sensor_seed: np.random.SeedSequence

    @property
    def deck(self) -> MovingDeck:
        return self.flight.deck


def _harmonics(items: tuple[HarmonicSpec, ...], degrees: bool) -> tuple[Harmonic, ...]:
    k = math.pi / 180.0 if degrees else 1.0
    return tuple(
        Harmonic(h.amplitude * k, 2.0 * math.pi / h.period_s, math.radians(h.phase_deg))
        for h in items
    )


def _rotate_z(v: Vec3, a: float) -> Vec3:
    c, s = math.cos(a), math.sin(a)
    return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])


def realize(spec: ScenarioSpec, seed: int = 0) -> Realization:
    sea_seed, mc_seed, sensor_seed = flight_seed_sequences(seed)
    mc = np.random.default_rng(mc_seed)
    d = spec.deck
    sea = None
    if d.sea is not None:
        s = d.sea
        sea = SeaDeckParams(
            SEA_STATES[s.sea_state],
            s.froude_scale,
            s.components,
            s.ship_speed_mps,
            s.wave_heading_deg,
            s.lever_arm_m,
            s.heave_gain,
            s.attitude_gain,
        )
    m = spec.monte_carlo
    deck_p0 = tuple(
        float(a + sg * mc.standard_normal()) for a, sg in zip(d.p0_W_m, m.deck_sigma_m, strict=True)
    )
    start = tuple(
        float(a + sg * mc.standard_normal())
        for a, sg in zip(spec.start.p_W_m, m.start_sigma_m, strict=True)
    )
    deck = sea_deck(
        deck_p0,  # type: ignore[arg-type]
        d.velocity_W_mps,
        sea,
        np.random.default_rng(sea_seed),
        math.radians(d.yaw_deg),
        _harmonics(d.heave, False),
        _harmonics(d.roll, True),
        _harmonics(d.pitch, True),
    )
    w = spec.wind
    rot = float(mc.uniform(0.0, 2.0 * math.pi)) if m.wind_direction_random else 0.0
    wind = WindModel(
        steady_mps=_rotate_z(w.steady_mps, rot) if rot else w.steady_mps,
        gusts=tuple(
            Gust(
                g.start_s, g.duration_s, _rotate_z(g.amplitude_mps, rot) if rot else g.amplitude_mps
            )
            for g in w.gusts
        ),
        turbulence=Turbulence(
            w.turbulence.sigma_mps,
            w.turbulence.length_scale_m,
            w.turbulence.airspeed_mps,
            seed=int(mc.integers(0, 2**31 - 1)) if w.turbulence.sigma_mps > 0 else 0,
        ),
    )
    if spec.start.yaw_toward_deck:
        yaw = math.atan2(d.p0_W_m[1] - spec.start.p_W_m[1], d.p0_W_m[0] - spec.start.p_W_m[0])
    else:
        yaw = math.radians(spec.start.yaw_deg or 0.0)
    flight = FlightScenario(
        name=spec.name,
        description=spec.description,
        start_p_W=start,  # type: ignore[arg-type]
        deck=deck,
        approach_duration_s=spec.ideal.approach_duration_s,
        duration_s=spec.ideal.duration_s,
        start_yaw_rad=yaw,
        contact_offset_m=spec.ideal.contact_offset_m,
        wind=wind,
        sync_window_s=spec.ideal.sync_window_s,
    )
    dp = spec.estimator.deck
    if spec.estimator.auto_heave_band:
        band = heave_band_rad_s(deck)
        if band[1] > 0.0:
            heave = np.array([h.amplitude for h in deck.heave])
            sigma = float(np.sqrt(np.sum(heave**2) / 2.0))
            lo, hi = band
            dp = replace(
                dp, heave_band_rad_s=(0.85 * lo, 1.15 * hi), heave_sigma_m=max(sigma, 0.01)
            )
        att = [h for h in deck.roll + deck.pitch if h.amplitude != 0.0]
        if att:
            ws = sorted(h.omega_rad_s for h in att)
            amp = np.array([h.amplitude for h in att])
            sig = float(np.sqrt(np.sum(amp**2) / 4.0))
            dp = replace(
                dp,
                attitude_band_rad_s=(0.85 * ws[0], 1.15 * ws[-1]),
                attitude_sigma_rad=max(sig, math.radians(0.2)),
            )
    return Realization(spec, seed, flight, dp, sensor_seed)


def flight_scenario(spec: ScenarioSpec, seed: int = 0) -> FlightScenario:
    """The ideal-knowledge :class:`FlightScenario` of a spec (the paper's golden runs for
    ``paper`` and ``paper-moving``)."""
    return realize(spec, seed).flight
