"""The emulated controller's own EGM writer and reader give the codec's bytes and datagrams."""

import math
import random
import re
import struct
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.abb_egm import schema
from drivers.abb_egm.codec import Axes, EgmCodec, Pose, RobotDatagram
from drivers.abb_egm.schema import Profile
from hilmsg.errors import DecodeError, SafetyError
from hilmsg.robot import MciState, MotorState, RapidState
from sim_backends.abb_robot.emulator import EmulatedRobot, RobotEmulatorConfig
from sim_backends.abb_robot.faults import FaultConfig
from sim_backends.abb_robot.wire import RobotEncoder, SensorDecoder


def _random_datagram(rng: random.Random) -> RobotDatagram:
    def maybe(x):
        return x if rng.random() < 0.7 else None

    def axes() -> Axes:
        pose = None
        if rng.random() < 0.5:
            q = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1))
            euler = (0.1, -0.2, 0.3) if rng.random() < 0.3 else None
            pose = Pose(
                (rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(0, 3)), maybe(q), euler
            )
        return Axes(
            maybe(tuple(rng.uniform(-3, 3) for _ in range(6))),
            maybe(tuple(rng.uniform(-5, 5) for _ in range(rng.randint(0, 2)))),
            pose,
            maybe((rng.randrange(2**40), rng.randrange(10**6))),
            maybe((rng.randrange(2**40), rng.randrange(10**9))),
        )

    return RobotDatagram(
        seqno=rng.randrange(2**33),
        tm_ms=rng.randrange(2**33),
        mtype=rng.randrange(5),
        feedback=maybe(axes()),
        planned=maybe(axes()),
        motor=rng.choice(list(MotorState)),
        mci=rng.choice(list(MciState)),
        rapid=rng.choice(list(RapidState)),
        convergence_met=maybe(rng.random() < 0.5),
        utilization_pct=maybe(rng.uniform(0, 100)),
        move_index=maybe(rng.randrange(2**33)),
        test_signals=tuple(rng.uniform(-1, 1) for _ in range(rng.choice((0, 0, 6)))),
        force=maybe(tuple(rng.uniform(-9, 9) for _ in range(6))),
        force_active=maybe(rng.random() < 0.5),
        collision_triggered=maybe(rng.random() < 0.5),
        collision_quota=tuple(rng.uniform(0, 1) for _ in range(rng.choice((0, 6)))),
        rapid_dig=maybe(rng.random() < 0.5),
        rapid_dnum=tuple(float(i) for i in range(rng.choice((0, 0, 3, 40)))),
        torque_ref=tuple(rng.uniform(-1, 1) for _ in range(rng.choice((0, 6)))),
    )


@pytest.mark.parametrize("linear", [(True,), (), (False, True)])
@pytest.mark.parametrize("profile", list(Profile))
def test_the_robot_encoder_writes_the_codecs_bytes(linear, profile) -> None:
    codec = EgmCodec(linear_external=linear)
    enc = RobotEncoder(codec)
    rng = random.Random(f"{linear}{profile}")
    for _ in range(300):
        dg = _random_datagram(rng)
        assert enc.encode(dg, profile) == codec.encode_robot(dg, profile)


def test_the_robot_encoder_refuses_what_the_codec_refuses() -> None:
    codec = EgmCodec(linear_external=(True,))
    enc = RobotEncoder(codec)
    dg = RobotDatagram(1, 2, feedback=Axes((0.0, math.nan, 0.0, 0.0, 0.0, 0.0), (1.0,)))
    with pytest.raises(SafetyError):
        enc.encode(dg)
    with pytest.raises(SafetyError):
        enc.encode(dg._replace(feedback=None, force=(math.inf,) * 6))


def test_the_emulators_datagrams_and_faults_go_out_as_the_codec_writes_them() -> None:
    for faults in (FaultConfig(), FaultConfig(oversize=True), FaultConfig(quat_flip=1.0, seed=3)):
        robot = EmulatedRobot(
            RobotEmulatorConfig(), faults=faults, fk=lambda q: ((1, 2, 3), (1, 0, 0, 0))
        )
        robot._do_start_rapid(10**9)
        enc = RobotEncoder(robot._codec)
        for k in range(20):
            robot._cycle(10**9 + k * 4_000_000)
            dg = robot._datagram(10**9 + k * 4_000_000)
            assert enc.encode(dg, robot.config.profile) == robot._codec.encode_robot(
                dg, robot.config.profile
            )


def _decode_both(codec: EgmCodec, dec: SensorDecoder, data: bytes):
    try:
        want = codec.decode_sensor(data)
    except DecodeError as exc:
        with pytest.raises(DecodeError) as got:
            dec.decode(data)
        assert str(got.value) == str(exc)
        return None
    assert dec.decode(data) == want
    return want


def test_the_sensor_decoder_reads_what_the_codec_reads() -> None:
    codec = EgmCodec(linear_external=(True,))
    dec = SensorDecoder(EgmCodec(linear_external=(True,)))
    rng = random.Random(7)
    sender = EgmCodec(linear_external=(True,))
    joints = tuple(rng.uniform(-3, 3) for _ in range(6))
    for k in range(400):
        if rng.random() < 0.5:  # a robot at rest: the same body again
            joints = tuple(rng.uniform(-3, 3) for _ in range(6))
        seq = rng.choice((k, 2**32 - 1, 0, 127, 128, 2**21))
        full = sender.encode_sensor_joints(
            seq, rng.randrange(2**32), joints, (rng.uniform(0, 12),), (0.1,) * 6, (0.2,)
        )
        assert _decode_both(codec, dec, full) is not None
        # Other layouts the fast path does not know: the codec decides.
        for other in (
            sender.encode_sensor_joints(seq, 5, joints, (1.0,)),
            sender.encode_sensor_joints(seq, 5, joints, ()),
            sender.encode_sensor_joints(seq, 5, joints[:3], (1.0,), (0.1,) * 3, (0.2,)),
            sender.encode_sensor_joints(seq, 5, joints, (1.0,), (0.1,) * 6, (0.2,), (1.0, 2.0)),
            sender.encode_sensor_pose(seq, 5, Pose((1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0))),
        ):
            _decode_both(codec, dec, other)


def test_the_sensor_decoder_refuses_what_the_codec_refuses() -> None:
    codec = EgmCodec(linear_external=(True,))
    dec = SensorDecoder(EgmCodec(linear_external=(True,)))
    sender = EgmCodec(linear_external=(True,))
    good = sender.encode_sensor_joints(9, 1, (0.1,) * 6, (2.0,), (0.1,) * 6, (0.2,))
    hlen = good[1] + 2
    cases = [b"", b"\x0a", good[:-3], good + b"\x00", b"\x0a\x02\x08\x01" + good[hlen:]]
    # Values beyond the codec's bounds or not finite, each position of the body.
    for i in range(5, 40, 2):
        if i in (17, 23, 37):
            continue
        for bad in (math.nan, math.inf, 1e9, -1e12):
            raw = bytearray(good)
            struct.pack_into("<d", raw, hlen + _offset(i), bad)
            cases.append(bytes(raw))
    # A wrong key or length byte anywhere in the body.
    for j in range(hlen, len(good)):
        raw = bytearray(good)
        raw[j] ^= 0x40
        cases.append(bytes(raw))
    for data in cases:
        _decode_both(codec, dec, data)


def _offset(arg_index: int) -> int:
    """Byte offset in the body of the struct argument ``arg_index`` (a double)."""
    fmt = "<BBBB" + "Bd" * 6 + "BBBd" + "BBBB" + "Bd" * 6 + "BBBd"
    return struct.calcsize("<" + fmt[1 : 1 + arg_index])


@settings(max_examples=200, deadline=None)
@given(
    seqno=st.integers(0, 2**32 - 1),
    track=st.one_of(st.floats(-1e6, 1e6), st.sampled_from([math.nan, math.inf])),
    speed=st.one_of(st.none(), st.floats(-1e5, 1e5), st.just(math.nan)),
)
def test_the_sensor_decoder_reads_the_track_sessions_reply_as_the_codec(seqno, track, speed):
    """The track's own session: planned.externalJoints (and its speed) alone."""
    codec = EgmCodec(linear_external=(True,))
    dec = SensorDecoder(codec)
    m = schema.EgmSensor()
    m.header.seqno, m.header.tm, m.header.mtype = seqno, 7, schema.MSGTYPE_CORRECTION
    m.planned.externalJoints.joints.append(track)
    if speed is not None:
        m.speedRef.externalJoints.joints.append(speed)
    data = m.SerializeToString()
    try:
        want = codec.decode_sensor(data)
    except DecodeError as exc:
        with pytest.raises(DecodeError, match=re.escape(str(exc))):
            dec.decode(data)
        return
    assert dec.decode(data) == want
    assert dec.decode(data) == want  # the same body again: the kept result


def test_the_emulated_robot_follows_a_sensor_the_same_with_either_reader() -> None:
    """The fast reader is the emulator's: a reference sent is the reference applied."""
    robot = EmulatedRobot(replace(RobotEmulatorConfig(), sensor_port=9))
    sender = EgmCodec(linear_external=(True,))
    data = sender.encode_sensor_joints(
        3, 0, (0.1, 0.2, 0.3, 0.4, 0.5, 0.6), (1.5,), (0.0,) * 6, (0.0,)
    )
    dg = robot._sensor_decoder.decode(data)
    assert dg == robot._sensor_codec.decode_sensor(data)
    ref = robot._reference(dg)
    assert ref is not None and ref[0] == pytest.approx((0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 1.5))


@pytest.mark.parametrize("has_track", [True, False, "track_only"])
@pytest.mark.parametrize("profile", list(Profile))
def test_a_cycle_written_from_the_state_is_the_datagram_the_codec_writes(has_track, profile):
    """EmulatedRobot's fast path (JointCycleEncoder) against _datagram + the codec, over a
    session: moving, converging, stopping, RAPID restarts, motors off (and the track's own
    session: externalJoints alone)."""
    only = has_track == "track_only"
    cfg = RobotEmulatorConfig(has_track=bool(has_track), track_only=only, profile=profile)
    robot = EmulatedRobot(cfg)
    fast = robot._cycle_encoder
    assert fast is not None
    rng = random.Random(5)
    t = 10**9
    robot._do_start_rapid(t)
    for k in range(300):
        t += 4_000_000
        if k % 7 == 0:  # a new reference now and then
            robot._ref = tuple(x + rng.uniform(-0.2, 0.2) for x in robot._x)
        if k == 150:
            robot.motors_off()
        if k == 200:
            robot.motors_on()
            robot.start_rapid()
        robot._cycle(t)
        wall = robot.wall_clock()
        robot.wall_clock = lambda wall=wall: wall  # the same instant for both writers
        dg = robot._datagram(t)
        want = robot._codec.encode_robot(dg, profile)
        got = fast.encode(
            dg.seqno,
            (t - robot._t0_ns) // 1_000_000,
            robot._x,
            robot._ref,
            wall,
            robot._motor,
            robot._mci,
            robot._rapid,
            robot._conv_met,
            dg.utilization_pct,
            robot._motion_index,
        )
        assert got == want
    bad = (math.nan, *robot._x[1:])
    assert fast.encode(1, 1, bad, robot._ref, 1, 1, 1, 1, False, 0.0, 1) is None
