"""HSP v1: golden bytes of every packet type, round trips, and refusal of garbage."""

import contextlib
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.stewart import hsp
from drivers.stewart.protocol import (
    CommandFrame,
    DeckPose,
    FeedbackFrame,
    WireMode,
    make_codec,
    register_codec,
)
from hilmsg.errors import ConfigError, DecodeError
from hilmsg.stewart import StewartCommand, StewartFault, StewartState

# The hex examples of docs/stewart-protocol.md, byte for byte.
GOLDEN_LENGTH = bytes.fromhex(
    "4853 0101 0000002a 000000003b9aca7b 0001 0000"
    "3ff8000000000000 3ff4000000000000 3ff6000000000000"
    "3ff8000000000000 3ffa000000000000 3ffc000000000000"
    "674cb388"
)
GOLDEN_DOF = bytes.fromhex(
    "4853 0102 0000002b 000000003b9ada1b 0001 0000"
    "0000000000000000 3fc0000000000000 3ff6000000000000"
    "3fb0000000000000 bfa0000000000000 3fe0000000000000"
    "b05c34be"
)
GOLDEN_FEEDBACK = bytes.fromhex(
    "4853 0181 00000007 000000003b9add88 03 01 0406 0000002a 000000003b9aca7b 00000003"
    "3ff8000000000000 3ff4000000000000 3ff6000000000000"
    "3ff8000000000000 3ffa000000000000 3ffc000000000000"
    "0000000000000000 3fe0000000000000 bfd0000000000000"
    "0000000000000000 3fc0000000000000 bfe0000000000000"
    "cb16f5e8"
)

LENGTHS = (1.5, 1.25, 1.375, 1.5, 1.625, 1.75)
LENGTH_CMD = CommandFrame(42, 1_000_000_123_000, StewartCommand.ENGAGE, lengths_m=LENGTHS)
DOF_CMD = CommandFrame(
    43,
    1_000_004_123_000,
    StewartCommand.ENGAGE,
    pose=DeckPose((0.0, 0.125, 1.375), (0.0625, -0.03125, 0.5)),
)
FEEDBACK = FeedbackFrame(
    seq=7,
    stamp_ns=1_000_005_000_000,
    state=StewartState.ENGAGED,
    mode=WireMode.LENGTH,
    faults=int(StewartFault.ACTUATOR | StewartFault.END_STOP | StewartFault.LEG_3),
    echo_seq=42,
    echo_stamp_ns=1_000_000_123_000,
    rx_errors=3,
    lengths_m=LENGTHS,
    speeds_mps=(0.0, 0.5, -0.25, 0.0, 0.125, -0.5),
)


def test_crc_is_crc32_iso_hdlc():
    assert hsp.crc32(b"123456789") == 0xCBF43926


def test_golden_length_command():
    raw = make_codec("hsp1", WireMode.LENGTH).encode_command(LENGTH_CMD)
    assert raw == GOLDEN_LENGTH
    assert len(raw) == hsp.COMMAND_SIZE == 72
    assert hsp.decode_command(raw) == LENGTH_CMD


def test_golden_dof_command():
    raw = make_codec("hsp1", WireMode.DOF).encode_command(DOF_CMD)
    assert raw == GOLDEN_DOF
    assert hsp.decode_command(raw) == DOF_CMD
    assert hsp.decode_command(raw).mode == WireMode.DOF


def test_golden_feedback():
    raw = hsp.encode_feedback(FEEDBACK)
    assert raw == GOLDEN_FEEDBACK
    assert len(raw) == hsp.FEEDBACK_SIZE == 136
    assert hsp.HspCodec().decode_feedback(raw) == FEEDBACK


def test_feedback_before_any_command_has_no_echo():
    zero = (0.0,) * 6
    fb = FeedbackFrame(0, 0, StewartState.PARKED, WireMode.NONE, 0, None, None, 0, LENGTHS, zero)
    raw = hsp.encode_feedback(fb)
    assert raw[20:32] == bytes(12)
    assert hsp.decode_feedback(raw) == fb


def test_timestamps_are_whole_microseconds_on_the_wire():
    cmd = CommandFrame(1, 5_999, StewartCommand.HOLD, lengths_m=LENGTHS)
    assert hsp.decode_command(hsp.HspCodec().encode_command(cmd)).stamp_ns == 5_000


finite = st.floats(allow_nan=False, allow_infinity=False)
six = st.tuples(finite, finite, finite, finite, finite, finite)
u32 = st.integers(0, 2**32 - 1)
stamp = st.integers(0, 2**63).map(lambda n: n - n % 1000)


@settings(deadline=None)
@given(seq=u32, t=stamp, word=st.sampled_from(StewartCommand), values=six, dof=st.booleans())
def test_command_round_trip(seq, t, word, values, dof):
    if dof:
        cmd = CommandFrame(seq, t, word, pose=DeckPose(values[:3], values[3:]))
    else:
        cmd = CommandFrame(seq, t, word, lengths_m=values)
    codec = hsp.HspCodec(WireMode.DOF if dof else WireMode.LENGTH)
    assert hsp.decode_command(codec.encode_command(cmd)) == cmd


@settings(deadline=None)
@given(
    seq=u32,
    t=stamp,
    state=st.sampled_from(StewartState),
    mode=st.sampled_from(WireMode),
    faults=st.integers(0, 0xFFFF),
    echo=u32,
    echo_t=stamp,
    rx_errors=u32,
    lengths=six,
    speeds=six,
)
def test_feedback_round_trip(seq, t, state, mode, faults, echo, echo_t, rx_errors, lengths, speeds):
    has = mode != WireMode.NONE
    fb = FeedbackFrame(
        seq,
        t,
        state,
        mode,
        faults,
        echo if has else None,
        echo_t if has else None,
        rx_errors,
        lengths,
        speeds,
    )
    assert hsp.decode_feedback(hsp.encode_feedback(fb)) == fb


@settings(deadline=None)
@given(st.binary(max_size=200))
def test_garbage_is_only_ever_a_decode_error(data):
    for decode in (hsp.decode_command, hsp.decode_feedback):
        with contextlib.suppress(DecodeError):
            decode(data)


@settings(deadline=None)
@given(pos=st.integers(0, hsp.COMMAND_SIZE - 1), bit=st.integers(0, 7))
def test_any_single_bit_flip_of_a_command_is_refused(pos, bit):
    raw = bytearray(GOLDEN_LENGTH)
    raw[pos] ^= 1 << bit
    with pytest.raises(DecodeError):
        hsp.decode_command(bytes(raw))


@settings(deadline=None)
@given(pos=st.integers(0, hsp.FEEDBACK_SIZE - 1), bit=st.integers(0, 7))
def test_any_single_bit_flip_of_feedback_is_refused(pos, bit):
    raw = bytearray(GOLDEN_FEEDBACK)
    raw[pos] ^= 1 << bit
    with pytest.raises(DecodeError):
        hsp.decode_feedback(bytes(raw))


def _reseal(body: bytes) -> bytes:
    return body + struct.pack(">I", hsp.crc32(body))


@pytest.mark.parametrize(
    ("offset", "value", "match"),
    [
        (2, 2, "protocol version 2"),
        (3, 0x81, "not a command"),
        (17, 9, "unknown command word"),
    ],
)
def test_well_sealed_but_invalid_commands_are_refused(offset, value, match):
    raw = bytearray(GOLDEN_LENGTH[:-4])
    raw[offset] = value
    with pytest.raises(DecodeError, match=match):
        hsp.decode_command(_reseal(bytes(raw)))


def test_non_finite_values_never_decode_nor_encode():
    body = bytearray(GOLDEN_LENGTH[:-4])
    body[20:28] = struct.pack(">d", float("nan"))
    with pytest.raises(DecodeError, match="non-finite"):
        hsp.decode_command(_reseal(bytes(body)))
    nan_cmd = CommandFrame(1, 0, StewartCommand.ENGAGE, lengths_m=(float("nan"), *LENGTHS[1:]))
    with pytest.raises(ValueError, match="non-finite"):
        hsp.HspCodec().encode_command(nan_cmd)
    fb = bytearray(GOLDEN_FEEDBACK[:-4])
    fb[84:92] = struct.pack(">d", float("inf"))
    with pytest.raises(DecodeError, match="non-finite"):
        hsp.decode_feedback(_reseal(bytes(fb)))


def test_wrong_sizes_and_types_are_refused():
    with pytest.raises(DecodeError, match="bytes, expected"):
        hsp.decode_command(GOLDEN_LENGTH + b"\x00")
    with pytest.raises(DecodeError, match="bytes, expected"):
        hsp.decode_feedback(GOLDEN_LENGTH)
    body = bytearray(GOLDEN_FEEDBACK[:-4])
    body[16] = 77
    with pytest.raises(DecodeError, match="StewartState"):
        hsp.decode_feedback(_reseal(bytes(body)))


def test_encoder_refuses_what_the_wire_cannot_hold():
    codec = hsp.HspCodec()
    with pytest.raises(ValueError, match="uint32"):
        codec.encode_command(CommandFrame(2**32, 0, StewartCommand.HOLD, lengths_m=LENGTHS))
    with pytest.raises(ValueError, match="uint64"):
        codec.encode_command(CommandFrame(0, -1000, StewartCommand.HOLD, lengths_m=LENGTHS))
    with pytest.raises(ValueError, match="needs lengths_m"):
        codec.encode_command(DOF_CMD)
    with pytest.raises(ValueError, match="exactly one"):
        CommandFrame(0, 0, StewartCommand.HOLD)


def test_codec_registry_finds_a_lab_codec_and_refuses_unknown_names():
    class Wrapped(hsp.HspCodec):
        @property
        def name(self) -> str:
            return "lab-base"

    register_codec("lab-base", Wrapped)
    assert make_codec("lab-base", WireMode.LENGTH).name == "lab-base"
    with pytest.raises(ConfigError, match="unknown Stewart codec"):
        make_codec("nope", WireMode.LENGTH)
    with pytest.raises(ConfigError, match="cannot be imported"):
        make_codec("hsp1", WireMode.LENGTH, module="no_such_module_here")


def _doc_examples() -> list[bytes]:
    """The hex blocks of docs/stewart-protocol.md section 7, in order."""
    from pathlib import Path

    text = (Path(__file__).parents[3] / "docs" / "stewart-protocol.md").read_text("utf-8")
    section = text.split("## 7. Examples", 1)[1].split("\n## 8.", 1)[0]
    blocks = section.split("```")[1::2]
    out = []
    for block in blocks:
        raw = bytearray()
        for line in block.strip().splitlines():
            for token in line.split():
                if len(token) != 2 or not all(c in "0123456789abcdef" for c in token):
                    break  # the comment column starts
                raw.append(int(token, 16))
        out.append(bytes(raw))
    return out


def test_the_protocol_document_shows_the_golden_bytes():
    assert _doc_examples() == [GOLDEN_LENGTH, GOLDEN_DOF, GOLDEN_FEEDBACK]
