"""Bad input for the MAVLink path (framing → decoding → session): mutated valid frames.

Frames of a running emulated autopilot are damaged (bit flips, overwrites,
truncation, extension) and some re-sealed with a valid CRC so that the
message decoder and the value checks behind the checksum see them. The
session must never raise, and every sample it publishes must be finite:
nothing malformed reaches the estimator.
"""

import dataclasses
import math

from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.mavlink.config import MavlinkConfig
from drivers.mavlink.session import MavlinkSession
from drivers.mavlink.wire import mavlink
from sim_backends.flight_controller.emulator import FcCore, FcEmulatorConfig
from sim_backends.flight_controller.truth import scripted

MS = 1_000_000


def _frames() -> list[bytes]:
    core = FcCore(FcEmulatorConfig(seed=3), scripted("hover"))
    out: list[bytes] = []
    for t in range(0, 600 * MS, MS):
        out += core.step(t)
    return out


FRAMES = _frames()  # heartbeats, IMU, attitude, GPS, baro, global position, landing target


def _reseal_v2(raw: bytearray) -> bytearray:
    """Recompute the CRC of a MAVLink 2 frame after its payload was damaged."""
    if len(raw) < 12 or raw[0] != 0xFD:
        return raw
    n = raw[1]
    if len(raw) < 12 + n:
        return raw
    msgid = raw[7] | raw[8] << 8 | raw[9] << 16
    entry = mavlink.mavlink_map.get(msgid)
    if entry is None:
        return raw
    crc = mavlink.x25crc(bytes(raw[1 : 10 + n]))
    crc.accumulate(bytes([entry.crc_extra]))
    raw[10 + n] = crc.crc & 0xFF
    raw[11 + n] = crc.crc >> 8
    return raw


@st.composite
def damaged(draw: st.DrawFn) -> bytes:
    raw = bytearray(draw(st.sampled_from(FRAMES)))
    for _ in range(draw(st.integers(1, 6))):
        i = draw(st.integers(0, len(raw) - 1))
        if draw(st.booleans()):
            raw[i] ^= 1 << draw(st.integers(0, 7))
        else:
            raw[i] = draw(st.integers(0, 255))
    if draw(st.booleans()):
        raw = _reseal_v2(raw)
    raw = raw[: draw(st.integers(1, len(raw)))]
    return bytes(raw) + draw(st.binary(max_size=20))


def _finite(msg: object) -> bool:
    for f in dataclasses.fields(msg):  # type: ignore[arg-type]
        v = getattr(msg, f.name)
        values = v if isinstance(v, tuple) else (v,)
        for x in values:
            if isinstance(x, float) and not math.isfinite(x):
                return False
    return True


@settings(max_examples=150, deadline=None)
@given(st.lists(damaged(), min_size=1, max_size=20), st.booleans())
def test_damaged_frames_never_raise_and_nothing_non_finite_is_published(bad, datagram):
    session = MavlinkSession(MavlinkConfig(), datagram=datagram)
    rx = 10**12
    published = []
    # A healthy start (so the session follows the autopilot and publishes), then damage
    # interleaved with valid frames, each fed as its own datagram (or a byte stream).
    stream = [*FRAMES[:40], *(x for pair in zip(bad, FRAMES[40:], strict=False) for x in pair)]
    for data in stream:
        rx += MS
        published += session.feed(data, rx)
        session.poll(rx)
    assert all(_finite(sample) for _stream, sample in published)
    assert published  # the valid frames still got through
