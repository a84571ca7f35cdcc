"""Bad input for every EGM decoder: arbitrary bytes and mutated valid datagrams.

Each decoder the endpoint and the emulator use (``peek_robot``,
``decode_robot_fast`` + ``complete_robot``, ``decode_robot``,
``decode_sensor``) must only ever raise :class:`DecodeError`, and whatever it
does return holds only finite values of the documented counts: nothing
malformed can reach a command.
"""

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.abb_egm.codec import EgmCodec, RobotDatagram, SensorDatagram
from hilmsg.errors import DecodeError
from tests.drivers.abb_egm.samples import robot_datagram

codec = EgmCodec()
VALID_ROBOT = codec.encode_robot(robot_datagram())
VALID_SENSOR = codec.encode_sensor_joints(
    5, 1234, (0.1, -0.2, 0.3, 0.0, 0.5, 1.0), (1.5,), (0.1,) * 6, (0.2,)
)


@st.composite
def mutated(draw: st.DrawFn, valid: bytes) -> bytes:
    """Bit flips, byte overwrites, a truncation and an extension of a valid datagram."""
    raw = bytearray(valid)
    for _ in range(draw(st.integers(0, 6))):
        raw[draw(st.integers(0, len(raw) - 1))] ^= 1 << draw(st.integers(0, 7))
    for _ in range(draw(st.integers(0, 3))):
        raw[draw(st.integers(0, len(raw) - 1))] = draw(st.integers(0, 255))
    raw = raw[: draw(st.integers(0, len(raw)))]
    return bytes(raw) + draw(st.binary(max_size=64))


def _finite_axes(axes: object) -> None:
    if axes is None:
        return
    for name in ("joints_rad", "external"):
        values = getattr(axes, name)
        if values is not None:
            assert len(values) <= 6 and all(math.isfinite(v) for v in values)
    pose = axes.pose  # type: ignore[attr-defined]
    if pose is not None:
        assert all(math.isfinite(v) for v in pose.p_m)
        if pose.quat is not None:
            assert abs(math.sqrt(sum(v * v for v in pose.quat)) - 1.0) < 1e-6


def _check_robot(dg: RobotDatagram) -> None:
    _finite_axes(dg.feedback)
    _finite_axes(dg.planned)
    assert 0 <= dg.seqno < 2**32


def _decode_everything(data: bytes) -> None:
    for decode in (codec.decode_robot, codec.decode_sensor):
        try:
            out = decode(data)
        except DecodeError:
            continue
        if isinstance(out, SensorDatagram):
            _finite_axes(out.planned)
            for speeds in (out.speed_joints_rad_s, out.speed_external):
                assert speeds is None or all(math.isfinite(v) for v in speeds)
        else:
            _check_robot(out)
    # The endpoint's own path: peek, fast decode, then completion.
    try:
        codec.peek_robot(data)
        fast = codec.decode_robot_fast(data)
        _check_robot(fast)
        _check_robot(codec.complete_robot(data, fast))
    except DecodeError:
        pass


@settings(max_examples=400)
@given(st.binary(max_size=1500))
def test_arbitrary_bytes_raise_only_decode_error(data: bytes) -> None:
    _decode_everything(data)


@settings(max_examples=400)
@given(mutated(VALID_ROBOT))
def test_mutated_robot_datagrams_raise_only_decode_error(data: bytes) -> None:
    _decode_everything(data)


@settings(max_examples=400)
@given(mutated(VALID_SENSOR))
def test_mutated_sensor_datagrams_raise_only_decode_error(data: bytes) -> None:
    _decode_everything(data)
