"""The bus encoding: round trips, versioning, and refusal of malformed bytes."""

import contextlib
import dataclasses
import enum
import typing

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hilmsg.codec import HEADER_SIZE, Message, all_finite, decode_any, registered_types
from hilmsg.errors import DecodeError
from hilmsg.mission import MissionEvent, Phase
from hilmsg.robot import RobotJointTarget, Verdict

finite = st.floats(allow_nan=False, allow_infinity=False)
six = st.tuples(finite, finite, finite, finite, finite, finite)


@given(
    stamp=st.integers(-(2**63), 2**63 - 1),
    q=six,
    qd=six,
    track=finite,
    verdict=st.sampled_from(Verdict),
    hold=st.booleans(),
)
def test_joint_target_round_trip(stamp, q, qd, track, verdict, hold):
    msg = RobotJointTarget(stamp, 7, q, track, qd, 0.25, verdict, hold)
    assert RobotJointTarget.decode(msg.encode()) == msg


@given(reason=st.text(max_size=200), t=finite)
def test_event_with_text_round_trip(reason, t):
    msg = MissionEvent(1, 2, t, Phase.TRACK, Phase.OBSERVE, reason)
    assert decode_any(msg.encode()) == msg


def test_every_registered_type_round_trips():
    for cls in registered_types().values():
        hints = typing.get_type_hints(cls)
        kwargs = {f.name: _sample_value(hints[f.name]) for f in dataclasses.fields(cls)}
        msg = cls(**kwargs)
        assert cls.decode(msg.encode()) == msg, cls.__name__


def _sample_value(hint):
    if isinstance(hint, type) and issubclass(hint, enum.IntEnum):
        return list(hint)[-1]
    samples = {int: -3, float: 1.5, bool: True, str: "ok ✓"}
    if hint in samples:
        return samples[hint]
    args = typing.get_args(hint)
    if type(None) in args:
        return None
    if typing.get_origin(hint) is tuple:
        return tuple(float(i) + 0.25 for i in range(len(args)))
    raise AssertionError(f"no sample for {hint}")


def test_wrong_version_and_type_are_refused():
    msg = RobotJointTarget(1, 2, (0.0,) * 6, 0.0, (0.0,) * 6, 0.0, Verdict.REACHABLE, False)
    raw = bytearray(msg.encode())
    raw[3] = 99
    with pytest.raises(DecodeError, match="schema version"):
        RobotJointTarget.decode(bytes(raw))
    with pytest.raises(DecodeError, match="type id"):
        MissionEvent.decode(msg.encode())


@given(st.binary(max_size=300))
def test_garbage_never_escapes_as_anything_but_decode_error(data):
    for cls in registered_types().values():
        with contextlib.suppress(DecodeError):
            cls.decode(data)


def test_truncation_and_trailing_bytes_are_refused():
    raw = MissionEvent(1, 2, 0.0, Phase.IDLE, Phase.SEARCH, "go").encode()
    for cut in range(HEADER_SIZE, len(raw)):
        with pytest.raises(DecodeError):
            MissionEvent.decode(raw[:cut])
    with pytest.raises(DecodeError, match="trailing"):
        MissionEvent.decode(raw + b"\x00")


def test_all_finite_flags_nan():
    msg = RobotJointTarget(
        1, 2, (float("nan"),) + (0.0,) * 5, 0.0, (0.0,) * 6, 0.0, Verdict.REACHABLE, False
    )
    assert not all_finite(msg)
    assert all_finite(dataclasses.replace(msg, q_rad=(0.0,) * 6))


def test_duplicate_type_ids_are_rejected():
    with pytest.raises(TypeError, match="TYPE_ID"):

        @dataclasses.dataclass(frozen=True, slots=True)
        class Clash(Message):
            TYPE_ID = RobotJointTarget.TYPE_ID
            x: int


# --- the generated encoders and decoders against the interpreting reference ----------------


def _strategy(hint):
    if isinstance(hint, type) and issubclass(hint, enum.IntEnum):
        return st.sampled_from(list(hint))
    if hint is bool:
        return st.booleans()
    if hint is int:
        return st.integers(-(2**63), 2**63 - 1)
    if hint is float:
        return st.floats()  # NaN and infinities too: the bus carries them as they are
    if hint is str:
        return st.text(max_size=40)
    args = typing.get_args(hint)
    if type(None) in args:
        return st.none() | st.floats()
    if typing.get_origin(hint) is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return st.lists(st.floats(), max_size=12).map(tuple)
        return st.tuples(*(st.floats() for _ in args))
    raise AssertionError(f"no strategy for {hint}")


def _messages():
    def build(cls):
        hints = typing.get_type_hints(cls)
        fields = {f.name: _strategy(hints[f.name]) for f in dataclasses.fields(cls)}
        return st.builds(cls, **fields)

    return st.sampled_from(sorted(registered_types().values(), key=lambda c: c.TYPE_ID)).flatmap(
        build
    )


def _outcome(fn, *args):
    try:
        return ("ok", fn(*args))
    except (DecodeError, ValueError) as exc:
        return (type(exc).__name__, str(exc))


@given(_messages())
def test_generated_encoder_writes_the_reference_bytes(msg):
    from hilmsg.codec import _layout

    layout = _layout(type(msg))
    assert layout.encoder is not layout.encode  # a generated one is in use
    assert msg.encode() == layout.encode(msg)
    back = type(msg).decode(msg.encode())
    assert layout.decode(msg.encode()).encode() == back.encode()


@given(_messages(), st.data())
def test_generated_decoder_reads_and_refuses_as_the_reference(msg, data):
    from hilmsg.codec import _layout

    layout = _layout(type(msg))
    raw = bytearray(msg.encode())
    # Damage it: cut it, extend it, or flip a byte (header, enum or length bytes included).
    how = data.draw(st.sampled_from(["as is", "cut", "extend", "flip"]))
    if how == "cut":
        raw = raw[: data.draw(st.integers(0, len(raw)))]
    elif how == "extend":
        raw += data.draw(st.binary(min_size=1, max_size=9))
    elif how == "flip" and raw:
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] = data.draw(st.integers(0, 255))
    got, want = _outcome(layout.decoder, bytes(raw)), _outcome(layout.decode, bytes(raw))
    if got[0] == want[0] == "ok":
        assert got[1].encode() == want[1].encode()  # NaN != NaN: compare the bytes
        assert type(got[1]) is type(want[1])
    else:
        assert got == want


def test_generated_encoder_refuses_a_wrong_tuple_length_as_the_reference():
    from hilmsg.codec import _layout

    msg = RobotJointTarget(1, 2, (0.0,) * 5, 0.0, (0.0,) * 6, 0.0, Verdict.REACHABLE, False)
    layout = _layout(RobotJointTarget)
    assert _outcome(layout.encoder, msg) == _outcome(layout.encode, msg)
    assert _outcome(layout.encoder, msg)[0] == "ValueError"
