"""Bad input for the HSP decoders beyond single bit flips: truncation, extension, many
mutations, and mutations re-sealed with a valid CRC (so the value checks behind the CRC
are what refuses them). Only :class:`DecodeError` ever; what decodes is finite and valid.
"""

import math
import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.stewart import hsp
from drivers.stewart.protocol import CommandFrame, FeedbackFrame
from hilmsg.errors import DecodeError
from hilmsg.stewart import StewartCommand, StewartState
from tests.drivers.stewart.test_hsp import GOLDEN_DOF, GOLDEN_FEEDBACK, GOLDEN_LENGTH


@st.composite
def mutated(draw: st.DrawFn, valid: bytes) -> bytes:
    raw = bytearray(valid)
    for _ in range(draw(st.integers(1, 8))):
        raw[draw(st.integers(0, len(raw) - 1))] = draw(st.integers(0, 255))
    if draw(st.booleans()):  # keep the damage behind a valid CRC
        body = bytes(raw[:-4])
        raw = bytearray(body + struct.pack(">I", hsp.crc32(body)))
    raw = raw[: draw(st.integers(0, len(raw)))]
    return bytes(raw) + draw(st.binary(max_size=16))


def _check(out: CommandFrame | FeedbackFrame) -> None:
    if isinstance(out, CommandFrame):
        assert out.command in tuple(StewartCommand)
        pose = out.pose
        if out.lengths_m is not None:
            values: tuple[float, ...] = tuple(out.lengths_m)
        else:
            assert pose is not None
            values = (*pose.p_PD_m, *pose.rpy_PD_rad)
    else:
        assert out.state in tuple(StewartState)
        values = (*out.lengths_m, *out.speeds_mps)
    assert all(math.isfinite(v) for v in values)


def _decode(data: bytes) -> None:
    for decode in (hsp.decode_command, hsp.decode_feedback):
        try:
            out = decode(data)
        except DecodeError:
            continue
        _check(out)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([GOLDEN_LENGTH, GOLDEN_DOF, GOLDEN_FEEDBACK]).flatmap(mutated))
def test_mutated_packets_raise_only_decode_error_and_never_decode_to_nonsense(data):
    _decode(data)


@settings(max_examples=100, deadline=None)
@given(st.sampled_from([GOLDEN_LENGTH, GOLDEN_FEEDBACK]), st.integers(1, 40))
def test_truncated_or_extended_packets_are_refused(valid, n):
    for data in (valid[:-n] if n < len(valid) else b"", valid + bytes(n)):
        for decode in (hsp.decode_command, hsp.decode_feedback):
            try:
                decode(data)
            except DecodeError:
                continue
            raise AssertionError(f"{len(data)}-byte datagram decoded")
