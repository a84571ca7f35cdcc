"""The cell file: one TOML file describing a HIL cell, validated with pydantic.

Every section is optional and has loopback-safe defaults; ``hilgw run``
without a file runs the emulated cell (``gateway/cells/emulated.toml``). A
device is *emulated* unless its section names a real address: then the
supervisor starts only its driver, and the operator's hardware answers.

Example (the emulated cell, abridged; see ``gateway/cells/*.toml``)::

    [cell]
    name = "lab"

    [zenoh]
    listen = ["tcp/127.0.0.1:7447"]

    [api]
    port = 8080
    token_env = "HILGW_TOKEN"

    [robot]
    emulated = true
    variant = "500/2.55"

Errors name the file, the field and the reason (``ConfigError``).
"""

from __future__ import annotations

import math
import os
import secrets
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from hilmsg.bus import BusConfig
from hilmsg.errors import ConfigError

LOOPBACK = "127.0.0.1"
CELLS_DIR = Path(__file__).parent / "cells"

Vec3 = tuple[float, float, float]
Port = Annotated[int, Field(ge=0, le=65535)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Pose(_Model):
    """A rigid transform: translation (m) then roll, pitch, yaw (ZYX, degrees)."""

    xyz_m: Vec3 = (0.0, 0.0, 0.0)
    rpy_deg: Vec3 = (0.0, 0.0, 0.0)

    @field_validator("xyz_m", "rpy_deg")
    @classmethod
    def _finite(cls, v: Vec3) -> Vec3:
        if not all(math.isfinite(x) for x in v):
            raise ValueError("values must be finite")
        return v

    def matrix(self) -> np.ndarray:
        r, p, y = (math.radians(a) for a in self.rpy_deg)
        cr, sr, cp, sp, cy, sy = (
            math.cos(r),
            math.sin(r),
            math.cos(p),
            math.sin(p),
            math.cos(y),
            math.sin(y),
        )
        X = np.eye(4)
        X[:3, :3] = [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
        X[:3, 3] = self.xyz_m
        return X


class CellSection(_Model):
    name: str = Field("lab", pattern=r"^[a-z0-9_-]+$", description="Zenoh prefix hil/<name>/")


class ZenohSection(_Model):
    """The gateway's Zenoh session; every child process connects to ``listen[0]``."""

    mode: Literal["peer", "router", "client"] = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    lease_ms: int = Field(1000, ge=100)
    user: str | None = None
    password_env: str | None = None  # the password itself never sits in the file

    def bus_config(self) -> BusConfig:
        password = os.environ.get(self.password_env) if self.password_env else None
        return BusConfig(
            mode=self.mode,
            listen=self.listen,
            connect=self.connect,
            lease_ms=self.lease_ms,
            user=self.user,
            password=password,
        )

    def child_bus_config(self) -> BusConfig:
        """How a child process joins: an ephemeral loopback listener, connected to the gateway.

        With ``connect`` set (a multi-host cell: this host's Zenoh router), a child connects
        to it as well: Zenoh peers route only their own traffic, so every process that
        talks to the other host needs its own link to the router (docs/operator.md).
        """
        connect = self.connect if self.mode == "client" else (*self.listen[:1], *self.connect)
        return BusConfig(mode="peer", listen=("tcp/127.0.0.1:0",), connect=connect)


class ApiSection(_Model):
    """REST + dashboard. Loopback by default; mutating endpoints need the bearer token."""

    host: str = LOOPBACK
    port: Port = 8080
    token: str | None = Field(None, repr=False)  # literal token (discouraged outside tests)
    token_env: str | None = "HILGW_TOKEN"
    token_file: Path | None = None
    # A low-privilege credential that may only abort (so an abort is never blocked).
    abort_token_env: str | None = "HILGW_ABORT_TOKEN"

    def resolve_token(self) -> tuple[str, str]:
        """(token, where it came from). Generates one for this run if none is configured."""
        if self.token:
            return self.token, "the cell file"
        if self.token_file is not None:
            try:
                text = self.token_file.read_text().strip()
            except OSError as exc:
                raise ConfigError(f"api.token_file {self.token_file}: {exc}") from exc
            if not text:
                raise ConfigError(f"api.token_file {self.token_file} is empty")
            return text, str(self.token_file)
        if self.token_env and os.environ.get(self.token_env):
            return os.environ[self.token_env], f"${self.token_env}"
        return secrets.token_urlsafe(24), "generated for this run"


class LoopSection(_Model):
    @model_validator(mode="before")
    @classmethod
    def _cycles_to_ms(cls, data: Any) -> Any:
        """``overrun_abort`` (periods, older cell files) becomes ``overrun_abort_ms``."""
        if isinstance(data, dict) and "overrun_abort" in data:
            data = dict(data)
            if "overrun_abort_ms" in data:
                raise ValueError("give loop.overrun_abort_ms only (overrun_abort is its old form)")
            n = data.pop("overrun_abort")
            rate = float(data.get("rate_hz", 250.0))
            if not isinstance(n, int) or n < 1:
                raise ValueError(f"loop.overrun_abort = {n!r}: a number of periods >= 1")
            data["overrun_abort_ms"] = n * 1e3 / rate
        return data

    rate_hz: float = Field(250.0, ge=50.0, le=1000.0)
    physics_substeps: int = Field(4, ge=1, le=20)
    # Sleep to the deadline − spin, then busy-wait. 0: sleep only. Measured on this kind of
    # 2-core VM (python -m bench._floor 15 250 --realtime): sleeping alone starts the cycle
    # 96 µs late at p99, well inside the phase lock's 1.5 ms margin and the 500 µs target,
    # while a 300 µs spin costs 7.5 % of a core and, with the cell's other real-time
    # threads, trips the kernel's real-time throttling (101 ms stalls seen).
    spin_us: float = Field(0.0, ge=0.0, le=2000.0)
    realtime: bool = False  # SCHED_FIFO if permitted (falls back with a message)
    # The loop aborts the flight once it has produced no cycle on time for this long: a
    # frozen loop must stop the cell. 200 ms is 50 periods at 250 Hz: the drivers have
    # held since their own staleness limits (EGM 40 ms), and it is 2x the longest stall
    # this VM shows with nothing running (~100 ms under real-time throttling), 20x its
    # common 10 ms stalls. A late cycle costs no more than a normal one (it integrates only
    # the vehicle model over the skipped periods), so a slow stretch ends, it does not
    # grow into this.
    overrun_abort_ms: float = Field(200.0, ge=20.0, le=2000.0)
    ideal_sensors: bool = False  # fly on the vehicle model's truth (no estimator)
    # A flight on the cell's sensors flies where its estimate says: the reachability check
    # before arming covers the nominal path shifted by ± this (world metres) along each
    # world axis too (GPS-level navigation error), not the nominal path alone.
    nav_margin_m: float = Field(1.0, ge=0.0, le=10.0)
    # The robot reproduces the vehicle this much later (the report's robot lag, 10–20 ms
    # on an IRB 7600 over EGM): the head's sensor samples are stamped that much earlier
    # for the flight computer. Without it the camera's deck fixes, late by the robot's lag
    # on top of their own latency, destabilise the hover over the deck.
    head_lag_s: float = Field(0.015, ge=0.0, le=0.2)
    # A target that moves beyond the robot's speed and acceleration is followed within
    # them (the IK closes the gap, CLAMPED). A head further than this (cell metres,
    # degrees) from the vehicle's pose for longer than tracking_error_s no longer
    # reproduces the vehicle: its sensors measure another flight. The loop holds and aborts.
    tracking_error_m: float = Field(0.05, gt=0.0, le=1.0)
    tracking_error_deg: float = Field(5.0, gt=0.0, le=45.0)
    tracking_error_s: float = Field(0.25, ge=0.0, le=5.0)
    # Place the cycle so that each target reaches the EGM driver this long before the
    # robot's next datagram (from the ages the driver reports; its compute jitter fits in
    # the margin). Without it the wait is wherever the two 250 Hz clocks happen to be,
    # 0–4 ms, and the end-to-end latency with it. 0 turns it off.
    robot_phase_margin_ms: float = Field(1.5, ge=0.0, le=3.5)


class RobotSection(_Model):
    emulated: bool = True
    variant: str = "500/2.55"
    egm_port: Port = 6510  # the driver's UDP port (the UdpUc device's remote port)
    egm_bind: str = LOOPBACK  # the driver's address (the UdpUc device's remote address)
    controller_host: str = LOOPBACK  # the only accepted source of EGM datagrams
    # How the track is guided (docs/egm/README.md, section 1):
    # "separate_task": its own mechanical unit in its own motion task (MultiMove), its own
    #   UdpUc device and EGM session on track_egm_port: how a real IRC5 guides a track
    #   (EGM guides one mechanical unit per motion task). The default; true means this.
    # "robot_task": the track as externalJoints[0] of the robot's own session. Only for a
    #   controller shown to support it (ABB's EGM does not guide a track that way).
    # false: no track.
    track: Literal["separate_task", "robot_task"] | bool = "separate_task"
    track_egm_port: Port = 6511  # the track session's UDP port (the track task's UdpUc device)
    track_travel_m: tuple[float, float] = (0.0, 12.0)
    track_speed_mps: float = Field(1.0, gt=0.0, le=3.0)
    track_accel_mps2: float = Field(1.0, gt=0.0, le=10.0)
    base: Pose = Pose()  # X_CB: track foot (base plate) in the cell
    pedestal: Pose = Pose()  # X_BR
    tool: Pose = Pose()  # X_FH: flange → sensor head
    joint_margin_deg: float = Field(2.0, ge=0.0, le=15.0)
    # ABB publishes no accelerations: the IK (and the EGM driver's defaults,
    # drivers/abb_egm/limits.py) take full speed in this time: A1 75 °/s → 300 °/s².
    accel_ramp_s: float = Field(0.25, gt=0.05, le=5.0)
    # The loop plans within this fraction of the datasheet speeds (and the track's), so the
    # EGM driver's checks at the full speeds keep a margin for its ramps and for jitter.
    plan_speed_fraction: float = Field(0.9, gt=0.1, le=1.0)
    # The EGM driver holds when no target is fresh for this long (and advances a fresh one
    # along its speed until then). 40 ms = 10 cycles: a Python cell on a shared host sees
    # multi-millisecond stalls; a dedicated real-time host may use the driver's 20 ms.
    stale_ms: float = Field(40.0, ge=8.0, le=200.0)
    # While streaming, the EGM driver publishes one RobotFeedback per 8 ms at most (every
    # other datagram at 250 Hz; any change of state at once). True: every datagram's, for a
    # recording that needs each reply (hilgw bench loop's end-to-end measure matches every
    # IMU sample to the first reply that carried its cycle's target).
    feedback_every_datagram: bool = False
    # Where the emulated robot starts (A1..A6 in degrees, the track in m).
    home_deg: tuple[float, float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 30.0, 0.0)
    home_track_m: float = 1.0

    @field_validator("track", mode="before")
    @classmethod
    def _track_mode(cls, v: object) -> object:
        return "separate_task" if v is True else v

    @property
    def track_session(self) -> Literal["separate_task", "robot_task"] | None:
        """How the track is guided, or None without a track."""
        return None if self.track is False else self.track  # type: ignore[return-value]


class StewartSection(_Model):
    emulated: bool = True
    geometry: Literal["example_lab"] = "example_lab"
    base: Pose = Pose()  # X_CP: platform base in the cell
    controller_host: str = LOOPBACK
    controller_port: Port = 7410  # the platform controller's UDP port (HSP v1)
    rate_hz: float = Field(250.0, ge=60.0, le=1000.0)


class MavlinkSection(_Model):
    emulated: bool = True
    connection: str = "udpin:127.0.0.1:14550"
    origin_lat_deg: float = Field(44.4268, ge=-90.0, le=90.0)  # geodetic origin of W
    origin_lon_deg: float = Field(26.1025, ge=-180.0, le=180.0)
    origin_alt_m: float = 80.0


class MappingSection(_Model):
    """World W → cell C: p_C = R_CW·(s·p_W) + p_CW (lengths scaled, time real)."""

    world: Pose = Pose()  # X_CW
    scale: float = Field(1.0, gt=0.0, le=10.0)
    allocation: Literal["platform", "attitude", "saturate"] = "saturate"


class RecorderSection(_Model):
    dir: Path = Path("runs")
    flush_period_s: float = Field(0.5, gt=0.0, le=1.0)  # a crash loses at most this
    # A run that ends in ABORT is recorded this much longer: the devices coming to rest
    # (robot ramp to a hold, platform parking: up to ~10 s) are the post-mortem's evidence.
    after_abort_s: float = Field(15.0, ge=0.0, le=300.0)


class ScenarioSection(_Model):
    default: str = "paper"


class CellConfig(_Model):
    cell: CellSection = CellSection()
    zenoh: ZenohSection = ZenohSection()
    api: ApiSection = ApiSection()
    loop: LoopSection = LoopSection()
    robot: RobotSection = RobotSection()
    stewart: StewartSection = StewartSection()
    mavlink: MavlinkSection = MavlinkSection()
    mapping: MappingSection = MappingSection()
    recorder: RecorderSection = RecorderSection()
    scenario: ScenarioSection = ScenarioSection()

    @model_validator(mode="after")
    def _check(self) -> CellConfig:
        for ep in (*self.zenoh.listen, *self.zenoh.connect):
            if not ep.startswith(("tcp/", "udp/", "tls/", "quic/", "unixsock-stream/")):
                raise ValueError(f"zenoh endpoint {ep!r}: expected e.g. tcp/127.0.0.1:7447")
        if not self.zenoh.listen and self.zenoh.mode != "client":
            raise ValueError("zenoh.listen: the gateway needs one endpoint for its children")
        lo, hi = self.robot.track_travel_m
        if not hi - lo > 0.1:
            raise ValueError(f"robot.track_travel_m {self.robot.track_travel_m}: need max > min")
        r = self.robot
        if r.track_session == "separate_task" and r.track_egm_port == r.egm_port:
            raise ValueError(
                f"robot.track_egm_port {r.track_egm_port} is robot.egm_port: the track's "
                "EGM session needs its own port (its own UdpUc device)"
            )
        return self

    @property
    def emulated_devices(self) -> list[str]:
        return [n for n in ("robot", "stewart", "mavlink") if getattr(self, n).emulated]

    @property
    def any_emulated(self) -> bool:
        return bool(self.emulated_devices)


def load_cell(path: Path | str | None = None) -> CellConfig:
    """Read and validate a cell file (default: the emulated cell)."""
    p = Path(path) if path is not None else CELLS_DIR / "emulated.toml"
    try:
        raw = tomllib.loads(p.read_text())
    except OSError as exc:
        raise ConfigError(f"cell file {p}: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"cell file {p}: not valid TOML: {exc}") from exc
    return parse_cell(raw, source=str(p))


def parse_cell(raw: dict[str, Any], source: str = "<cell>") -> CellConfig:
    try:
        return CellConfig.model_validate(raw)
    except ValidationError as exc:
        lines = [
            f"  {'.'.join(str(x) for x in err['loc']) or '(top)'}: {err['msg']}"
            for err in exc.errors()
        ]
        raise ConfigError(f"cell file {source} is not valid:\n" + "\n".join(lines)) from None
