"""HSP v1, the HIL Stewart Protocol: byte-exact codec (``docs/stewart-protocol.md``).

Network byte order throughout. Every datagram::

    offset size  field
    0      2     magic            'H' 'S' (0x48 0x53)
    2      1     version          1
    3      1     packet type      0x01 Length command, 0x02 DOF command, 0x81 feedback
    4      4     sequence         uint32, +1 per datagram of this sender, wraps
    8      8     timestamp_us     uint64, sender's monotonic clock at transmission
    16     ...   body             (per type, below)
    end-4  4     crc32            CRC-32/ISO-HDLC (zlib.crc32) of every byte before it

Command body (types 0x01 and 0x02, datagram 72 bytes)::

    16     2     command word     uint16: 0 HOLD, 1 ENGAGE, 2 PARK
    18     2     reserved         0 on send, ignored on receipt
    20     48    six float64      Length: leg lengths 1..6, m
                                  DOF: x, y, z (m), roll, pitch, yaw (rad, ZYX) of D in P

Feedback body (type 0x81, datagram 136 bytes)::

    16     1     state            uint8, StewartState
    17     1     mode             uint8: 0 none yet, 1 Length, 2 DOF (last accepted command)
    18     2     faults           uint16, StewartFault bits
    20     4     echo sequence    uint32, of the last accepted command (0 when mode = 0)
    24     8     echo timestamp   uint64 µs, of the last accepted command (0 when mode = 0)
    32     4     rx errors        uint32, invalid datagrams received so far (wraps)
    36     48    six float64      measured leg lengths, m
    84     48    six float64      measured leg speeds, m/s

Why float64 in SI rather than integer micrometres: the driver guarantees its
speed and acceleration limits on the exact values sent; at 1 kHz the
acceleration limit is a few micrometres per cycle squared, so any coarser
quantisation would break the guarantee. Non-finite values never decode.
"""

from __future__ import annotations

import math
import struct
import zlib
from typing import Final

from drivers.stewart.protocol import (
    SEQ_MODULUS,
    CommandFrame,
    DeckPose,
    FeedbackFrame,
    WireMode,
    register_codec,
)
from hilmsg.errors import DecodeError
from hilmsg.stewart import StewartCommand, StewartState

MAGIC: Final = b"HS"
VERSION: Final = 1
TYPE_LENGTH: Final = 0x01
TYPE_DOF: Final = 0x02
TYPE_FEEDBACK: Final = 0x81

_HEADER = struct.Struct(">2sBBIQ")
_COMMAND = struct.Struct(">2sBBIQHH6d")
_FEEDBACK = struct.Struct(">2sBBIQBBHIQI6d6d")
_CRC = struct.Struct(">I")

COMMAND_SIZE: Final = _COMMAND.size + _CRC.size  # 72
FEEDBACK_SIZE: Final = _FEEDBACK.size + _CRC.size  # 136
HEADER_SIZE: Final = _HEADER.size  # 16

_UINT32_MAX = 0xFFFFFFFF
_UINT64_MAX = 0xFFFFFFFFFFFFFFFF


def crc32(data: bytes | memoryview) -> int:
    """CRC-32/ISO-HDLC (poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF)."""
    return zlib.crc32(data) & _UINT32_MAX


def _stamp_us(stamp_ns: int) -> int:
    us = stamp_ns // 1000
    if not 0 <= us <= _UINT64_MAX:
        raise ValueError(f"timestamp {stamp_ns} ns does not fit the wire's uint64 µs")
    return us


def _check_seq(seq: int) -> int:
    if not 0 <= seq < SEQ_MODULUS:
        raise ValueError(f"sequence number {seq} is not a uint32")
    return seq


def _finite(values: tuple[float, ...], what: str) -> tuple[float, ...]:
    if len(values) != 6:
        raise ValueError(f"{what}: expected 6 values, got {len(values)}")
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"{what}: non-finite value {v!r} cannot be sent")
    return values


def _seal(body: bytes) -> bytes:
    return body + _CRC.pack(crc32(body))


def _open(data: bytes, size: int, what: str) -> memoryview:
    """Check length, magic, version and CRC; return the bytes before the CRC."""
    if len(data) != size:
        raise DecodeError(f"HSP {what}: {len(data)} bytes, expected {size}")
    if data[:2] != MAGIC:
        raise DecodeError(f"HSP {what}: bad magic {bytes(data[:2])!r}")
    if data[2] != VERSION:
        raise DecodeError(f"HSP {what}: protocol version {data[2]}, expected {VERSION}")
    view = memoryview(data)
    body = view[: size - 4]
    (crc,) = _CRC.unpack_from(data, size - 4)
    if crc != crc32(body):
        raise DecodeError(f"HSP {what}: CRC mismatch")
    return body


class HspCodec:
    """HSP v1 in one mode (Length or DOF); implements both codec halves.

    The controller half accepts either command type regardless of ``mode``:
    a real controller is told the mode by the packet type.
    """

    def __init__(self, mode: WireMode = WireMode.LENGTH) -> None:
        if mode not in (WireMode.LENGTH, WireMode.DOF):
            raise ValueError(f"HSP mode must be LENGTH or DOF, got {mode!r}")
        self._mode = mode

    @property
    def name(self) -> str:
        return "hsp1"

    @property
    def mode(self) -> WireMode:
        return self._mode

    # Driver half -----------------------------------------------------------------------
    def encode_command(self, cmd: CommandFrame) -> bytes:
        if self._mode == WireMode.LENGTH:
            if cmd.lengths_m is None:
                raise ValueError("HSP Length mode needs lengths_m")
            ptype, values = TYPE_LENGTH, _finite(cmd.lengths_m, "lengths_m")
        else:
            if cmd.pose is None:
                raise ValueError("HSP DOF mode needs a pose")
            values = _finite((*cmd.pose.p_PD_m, *cmd.pose.rpy_PD_rad), "pose")
            ptype = TYPE_DOF
        body = _COMMAND.pack(
            MAGIC,
            VERSION,
            ptype,
            _check_seq(cmd.seq),
            _stamp_us(cmd.stamp_ns),
            int(cmd.command),
            0,
            *values,
        )
        return _seal(body)

    def decode_feedback(self, data: bytes) -> FeedbackFrame:
        return decode_feedback(data)

    # Controller half -------------------------------------------------------------------
    def decode_command(self, data: bytes) -> CommandFrame:
        return decode_command(data)

    def encode_feedback(self, fb: FeedbackFrame) -> bytes:
        return encode_feedback(fb)


def decode_command(data: bytes) -> CommandFrame:
    """A Length or DOF command from its 72 bytes (``DecodeError`` on anything else)."""
    body = _open(data, COMMAND_SIZE, "command")
    _m, _v, ptype, seq, stamp_us, word, _reserved, *values = _COMMAND.unpack(body)
    if ptype not in (TYPE_LENGTH, TYPE_DOF):
        raise DecodeError(f"HSP command: packet type {ptype:#04x} is not a command")
    try:
        command = StewartCommand(word)
    except ValueError:
        raise DecodeError(f"HSP command: unknown command word {word}") from None
    if not all(math.isfinite(v) for v in values):
        raise DecodeError("HSP command: non-finite value")
    six = (values[0], values[1], values[2], values[3], values[4], values[5])
    if ptype == TYPE_LENGTH:
        return CommandFrame(seq, stamp_us * 1000, command, lengths_m=six)
    pose = DeckPose((six[0], six[1], six[2]), (six[3], six[4], six[5]))
    return CommandFrame(seq, stamp_us * 1000, command, pose=pose)


def encode_feedback(fb: FeedbackFrame) -> bytes:
    if not 0 <= fb.faults <= 0xFFFF:
        raise ValueError(f"faults {fb.faults:#x} do not fit a uint16")
    if fb.mode == WireMode.NONE:
        echo_seq, echo_us = 0, 0
    else:
        if fb.echo_seq is None or fb.echo_stamp_ns is None:
            raise ValueError("feedback with a mode needs echo_seq and echo_stamp_ns")
        echo_seq, echo_us = _check_seq(fb.echo_seq), _stamp_us(fb.echo_stamp_ns)
    body = _FEEDBACK.pack(
        MAGIC,
        VERSION,
        TYPE_FEEDBACK,
        _check_seq(fb.seq),
        _stamp_us(fb.stamp_ns),
        int(fb.state),
        int(fb.mode),
        fb.faults,
        echo_seq,
        echo_us,
        fb.rx_errors & _UINT32_MAX,
        *_finite(fb.lengths_m, "lengths_m"),
        *_finite(fb.speeds_mps, "speeds_mps"),
    )
    return _seal(body)


def decode_feedback(data: bytes) -> FeedbackFrame:
    """Feedback from its 136 bytes (``DecodeError`` on anything else)."""
    body = _open(data, FEEDBACK_SIZE, "feedback")
    (_m, _v, ptype, seq, stamp_us, state, mode, faults, echo_seq, echo_us, rx_errors, *values) = (
        _FEEDBACK.unpack(body)
    )
    if ptype != TYPE_FEEDBACK:
        raise DecodeError(f"HSP feedback: packet type {ptype:#04x} is not feedback")
    try:
        st = StewartState(state)
        wm = WireMode(mode)
    except ValueError as exc:
        raise DecodeError(f"HSP feedback: {exc}") from None
    if not all(math.isfinite(v) for v in values):
        raise DecodeError("HSP feedback: non-finite value")
    lengths = (values[0], values[1], values[2], values[3], values[4], values[5])
    speeds = (values[6], values[7], values[8], values[9], values[10], values[11])
    has_echo = wm != WireMode.NONE
    return FeedbackFrame(
        seq=seq,
        stamp_ns=stamp_us * 1000,
        state=st,
        mode=wm,
        faults=faults,
        echo_seq=echo_seq if has_echo else None,
        echo_stamp_ns=echo_us * 1000 if has_echo else None,
        rx_errors=rx_errors,
        lengths_m=lengths,
        speeds_mps=speeds,
    )


def packet_type(data: bytes) -> int | None:
    """The packet type byte of an HSP datagram, or None if it is not one (no CRC check)."""
    if len(data) >= HEADER_SIZE and data[:2] == MAGIC:
        return data[3]
    return None


register_codec("hsp1", HspCodec)
