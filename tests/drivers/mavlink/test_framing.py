"""Framing real pymavlink byte streams with garbage interleaved: recovery and accounting."""

import random
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.mavlink import codec
from drivers.mavlink.framing import Framer, pack
from drivers.mavlink.wire import mavlink, new_mav

MAGIC = (0xFD, 0xFE)


def frames(n, sysid=1):
    mav = new_mav(sysid, 1)
    return [
        pack(mav, codec.highres_imu_msg(1000 + i, (0.1 * i, 0.0, 9.8), (0.0, 0.01, 0.0), 1e5, 30.0))
        for i in range(n)
    ]


def accounted(f):
    return f.frame_bytes + f.unknown_bytes + f.bad_bytes + f.pending


def no_magic_garbage(rng, k):
    return bytes(b for b in (rng.randrange(256) for _ in range(k)) if b not in MAGIC)


def test_clean_stream_round_trips_with_sequence_numbers():
    data = frames(20)
    f = Framer(new_mav(255, 191), datagram=True)
    out = f.feed(b"".join(data))
    assert [m.time_usec for m in out] == [1000 + i for i in range(20)]
    assert [m.get_seq() for m in out] == list(range(20))
    assert (f.bad_bytes, f.crc_errors, f.unknown) == (0, 0, 0)


@pytest.mark.parametrize("datagram", [True, False])
def test_garbage_without_magic_bytes_loses_nothing(datagram):
    rng = random.Random(7)
    data = frames(300)
    junk = [no_magic_garbage(rng, rng.randrange(0, 30)) for _ in data]
    stream = b"".join(j + d for j, d in zip(junk, data, strict=True))
    f = Framer(new_mav(255, 191), datagram=datagram)
    out = []
    for k in range(0, len(stream), 97):
        chunk = stream[k : k + 97]
        out += f.feed(chunk) if not datagram else []
    if datagram:
        out = f.feed(stream)
    assert len(out) == 300
    assert f.bad_bytes == sum(map(len, junk))
    assert accounted(f) == f.rx_bytes == len(stream)


def test_random_garbage_recovers_more_than_pymavlink():
    """Garbage with stray magic bytes: the framer resynchronises; pymavlink drops whole windows."""
    rng = random.Random(3)
    data = frames(2000)
    stream = b"".join(
        bytes(rng.randrange(256) for _ in range(rng.randrange(0, 20))) + d for d in data
    )
    f = Framer(new_mav(255, 191), datagram=False)
    ours = sum(len(f.feed(stream[k : k + 64])) for k in range(0, len(stream), 64))
    theirs = 0
    p = new_mav(255, 191)
    for k in range(0, len(stream), 64):
        theirs += sum(
            m.get_type() == "HIGHRES_IMU" for m in p.parse_buffer(stream[k : k + 64]) or []
        )
    assert ours >= 0.99 * len(data)
    assert ours > theirs
    assert f.crc_errors > 0  # false starts on stray 0xFD / 0xFE were tried and refused
    assert accounted(f) == len(stream)


@settings(max_examples=200)
@given(st.binary(max_size=600), st.integers(1, 64), st.booleans())
def test_arbitrary_bytes_never_raise_and_every_byte_is_accounted(junk, chunk, datagram):
    f = Framer(new_mav(255, 191), datagram=datagram)
    data = junk + frames(1)[0] + junk
    if datagram:
        f.feed(data)
    else:
        for k in range(0, len(data), chunk):
            f.feed(data[k : k + chunk])
    assert accounted(f) == f.rx_bytes == len(data)
    assert f.pending <= 280


@given(st.lists(st.integers(1, 200), min_size=1, max_size=30))
def test_stream_splits_do_not_change_the_result(cuts):
    data = b"".join(frames(10))
    f = Framer(new_mav(255, 191), datagram=False)
    out = []
    pos = 0
    for c in cuts:
        out += f.feed(data[pos : pos + c])
        pos += c
    out += f.feed(data[pos:])
    assert [m.time_usec for m in out] == [1000 + i for i in range(10)]


def test_a_corrupted_checksum_costs_one_frame_and_is_counted():
    data = frames(3)
    bad = bytearray(data[1])
    bad[-1] ^= 0xFF
    f = Framer(new_mav(255, 191), datagram=True)
    out = f.feed(data[0] + bytes(bad) + data[2])
    assert [m.time_usec for m in out] == [1000, 1002]
    assert f.crc_errors == 1
    assert f.bad_bytes == len(bad)


def test_incomplete_frame_at_the_end_of_a_datagram_is_a_false_start():
    data = frames(2)
    f = Framer(new_mav(255, 191), datagram=True)
    out = f.feed(data[0] + data[1][:-5])
    assert len(out) == 1
    assert f.pending == 0
    assert f.bad_bytes == len(data[1]) - 5
    assert len(f.feed(data[1])) == 1  # the next datagram starts clean


def _unknown_frame(msgid=0xABCDE, payload=b"\x01\x02\x03"):
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 1, 1, msgid & 0xFFFF, msgid >> 16
    )
    return header + payload + b"\x00\x00"  # CRC cannot be checked without CRC_EXTRA


def test_unknown_message_ids_are_counted_when_framed_like_real_frames():
    data = frames(2)
    f = Framer(new_mav(255, 191), datagram=True)
    out = f.feed(data[0] + _unknown_frame() + data[1])
    assert len(out) == 2
    assert f.unknown == 1
    assert f.bad_bytes == 0


def test_an_unknown_id_not_followed_by_a_frame_is_line_noise():
    data = frames(1)
    f = Framer(new_mav(255, 191), datagram=True)
    out = f.feed(_unknown_frame() + b"\x00" + data[0])
    assert len(out) == 1
    assert f.unknown == 0
    assert f.bad_bytes == len(_unknown_frame()) + 1


def test_mavlink1_and_signed_mavlink2_frames_are_accepted():
    mav = new_mav(1, 1)
    hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
    v1 = hb.pack(mav, force_mavlink1=True)
    signer = new_mav(1, 1)
    signer.signing.secret_key = b"k" * 32
    signer.signing.sign_outgoing = True
    signed = hb.pack(signer)
    assert signed[2] & 0x01
    f = Framer(new_mav(255, 191), datagram=True)
    out = f.feed(v1 + signed)
    assert [m.get_type() for m in out] == ["HEARTBEAT", "HEARTBEAT"]


def test_bad_incompatibility_flags_are_not_frame_starts():
    data = frames(1)[0]
    bad = bytes([0xFD, 5, 0x80]) + b"\x00" * 20
    f = Framer(new_mav(255, 191), datagram=True)
    assert len(f.feed(bad + data)) == 1
    assert f.bad_bytes == len(bad)


def test_pack_advances_the_sequence_number():
    mav = new_mav(1, 1)
    mav.seq = 255
    pack(mav, mavlink.MAVLink_timesync_message(0, 1))
    assert mav.seq == 0
