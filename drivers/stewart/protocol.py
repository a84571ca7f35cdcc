"""The seam between the Stewart driver's safety logic and a wire format.

The driver and the emulator speak in *frames* (below): plain SI values, one
frame per datagram. A *codec* turns frames into bytes and back; it is the only
place wire units, byte order and checksums exist. Swapping the codec (a
vendor's motion base, a newer protocol version) never touches the limits, ramps
and watchdogs in :mod:`drivers.stewart.safety` and :mod:`drivers.stewart.driver`.

Two halves, because a lab's real controller needs only the first:

* :class:`DriverCodec`: what the driver needs (encode a command, decode feedback).
* :class:`ControllerCodec`: what an emulated controller needs (the reverse).

A codec module registers a factory with :func:`register_codec`; the driver
finds it by name (``hilgw driver stewart --codec NAME --codec-module MODULE``).
The project's own protocol, HSP v1 (``docs/stewart-protocol.md``), is
registered as ``"hsp1"`` by :mod:`drivers.stewart.hsp`.

Decoding raises :class:`hilmsg.errors.DecodeError` and nothing else, whatever
the bytes. Encoding a frame that cannot be represented raises ``ValueError``.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

from hilmsg.errors import ConfigError
from hilmsg.frames import Joints6, Vec3
from hilmsg.stewart import StewartCommand, StewartState

SEQ_MODULUS = 2**32
"""Sequence numbers are uint32 on the wire and wrap."""


class WireMode(IntEnum):
    """What a command carries: six leg lengths, or a deck pose (DOF)."""

    NONE = 0  # feedback only: no command accepted yet
    LENGTH = 1
    DOF = 2


@dataclass(frozen=True, slots=True)
class DeckPose:
    """Deck pose D in the platform base frame P: position (m) and ZYX roll, pitch, yaw (rad)."""

    p_PD_m: Vec3
    rpy_PD_rad: Vec3


@dataclass(frozen=True, slots=True)
class CommandFrame:
    """One command datagram, in SI units.

    ``stamp_ns`` is the sender's monotonic clock at transmission. Exactly one of
    ``lengths_m`` (Length mode, joint centre to joint centre) and ``pose``
    (DOF mode) is set.
    """

    seq: int
    stamp_ns: int
    command: StewartCommand
    lengths_m: Joints6 | None = None
    pose: DeckPose | None = None

    def __post_init__(self) -> None:
        if (self.lengths_m is None) == (self.pose is None):
            raise ValueError("CommandFrame: set exactly one of lengths_m and pose")

    @property
    def mode(self) -> WireMode:
        return WireMode.LENGTH if self.lengths_m is not None else WireMode.DOF


@dataclass(frozen=True, slots=True)
class FeedbackFrame:
    """One feedback datagram from the platform controller, in SI units.

    ``echo_seq`` / ``echo_stamp_ns`` repeat the sequence number and timestamp
    of the last command the controller accepted (``None`` before the first).
    ``rx_errors`` counts the invalid datagrams the controller has received.
    ``faults`` holds :class:`hilmsg.stewart.StewartFault` bits.
    """

    seq: int
    stamp_ns: int
    state: StewartState
    mode: WireMode
    faults: int
    echo_seq: int | None
    echo_stamp_ns: int | None
    rx_errors: int
    lengths_m: Joints6
    speeds_mps: Joints6


class DriverCodec(Protocol):
    """The driver's half of a wire format."""

    @property
    def name(self) -> str: ...

    @property
    def mode(self) -> WireMode:
        """What :meth:`encode_command` sends: LENGTH needs ``lengths_m``, DOF ``pose``."""
        ...

    def encode_command(self, cmd: CommandFrame) -> bytes: ...

    def decode_feedback(self, data: bytes) -> FeedbackFrame: ...


class ControllerCodec(Protocol):
    """The controller's half (the emulator's): commands in, feedback out."""

    def decode_command(self, data: bytes) -> CommandFrame: ...

    def encode_feedback(self, fb: FeedbackFrame) -> bytes: ...


CodecFactory = Callable[[WireMode], DriverCodec]

_CODECS: dict[str, CodecFactory] = {}


def register_codec(name: str, factory: CodecFactory) -> None:
    """Make a codec available to the driver by name. Re-registering a name replaces it."""
    if not name or not name.replace("_", "").replace("-", "").isalnum():
        raise ConfigError(f"codec name {name!r}: use letters, digits, '-' and '_'")
    _CODECS[name] = factory


def codec_names() -> list[str]:
    _ensure_builtin()
    return sorted(_CODECS)


def make_codec(name: str, mode: WireMode, module: str | None = None) -> DriverCodec:
    """Build the codec ``name`` for ``mode``; ``module`` is imported first (it registers it)."""
    _ensure_builtin()
    if module:
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise ConfigError(f"codec module {module!r} cannot be imported: {exc}") from exc
    factory = _CODECS.get(name)
    if factory is None:
        raise ConfigError(f"unknown Stewart codec {name!r}; known: {', '.join(sorted(_CODECS))}")
    if mode not in (WireMode.LENGTH, WireMode.DOF):
        raise ConfigError(f"codec mode must be LENGTH or DOF, got {mode!r}")
    return factory(mode)


def _ensure_builtin() -> None:
    if "hsp1" not in _CODECS:
        importlib.import_module("drivers.stewart.hsp")


def finite6(values: tuple[float, ...]) -> bool:
    return len(values) == 6 and all(math.isfinite(v) for v in values)
