"""The EGM codec: round trips, refusal of malformed input, units."""

import contextlib
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.abb_egm import schema
from drivers.abb_egm.codec import Axes, EgmCodec, Pose, RobotDatagram
from drivers.abb_egm.schema import Profile
from hilmsg.errors import DecodeError, SafetyError
from hilmsg.robot import MciState, MotorState, RapidState
from tests.drivers.abb_egm.samples import ROBOT_KW, robot_datagram

codec = EgmCodec()
angle = st.floats(-6.0, 6.0, allow_nan=False)
six = st.tuples(angle, angle, angle, angle, angle, angle)
track = st.floats(-5.0, 25.0, allow_nan=False)
speed = st.floats(-3.0, 3.0, allow_nan=False)


@given(seqno=st.integers(0, 2**32 - 1), tm=st.integers(0, 2**32 - 1), q=six, t=track,
       qd=st.one_of(st.none(), st.tuples(*[speed] * 6)))  # fmt: skip
def test_sensor_joint_round_trip(seqno, tm, q, t, qd):
    data = codec.encode_sensor_joints(seqno, tm, q, (t,), qd, None if qd is None else (0.1,))
    back = codec.decode_sensor(data)
    assert (back.seqno, back.tm_ms, back.mtype) == (seqno, tm, schema.MSGTYPE_CORRECTION)
    assert back.planned.joints_rad == pytest.approx(q, rel=1e-12, abs=1e-12)
    assert back.planned.external == pytest.approx((t,), rel=1e-12, abs=1e-12)
    if qd is None:
        assert back.speed_joints_rad_s is None
    else:
        assert back.speed_joints_rad_s == pytest.approx(qd, rel=1e-12, abs=1e-12)


@given(
    q=six,
    t=track,
    seqno=st.integers(0, 2**32 - 1),
    mci=st.sampled_from(MciState),
    motor=st.sampled_from(MotorState),
    rapid=st.sampled_from(RapidState),
    profile=st.sampled_from(Profile),
    util=st.floats(0.0, 100.0),
)
def test_robot_round_trip_every_profile(q, t, seqno, mci, motor, rapid, profile, util):
    dg = robot_datagram(seqno)._replace(
        feedback=Axes(q, (t,), None, (5, 6)), mci=mci, motor=motor, rapid=rapid,
        utilization_pct=util,
    )  # fmt: skip
    back = codec.decode_robot(codec.encode_robot(dg, profile))
    assert back.seqno == seqno
    assert (back.mci, back.motor, back.rapid) == (mci, motor, rapid)
    assert back.feedback.joints_rad == pytest.approx(q, rel=1e-12, abs=1e-12)
    assert back.feedback.external == pytest.approx((t,), rel=1e-12, abs=1e-12)
    assert back.old_force_schema == profile.old_force
    assert back.complete


@settings(max_examples=300)
@given(st.binary(max_size=1200))
def test_garbage_raises_only_decode_error(data):
    for decode in (codec.decode_robot, codec.decode_robot_fast, codec.decode_sensor):
        with contextlib.suppress(DecodeError):
            decode(data)


@given(valid=st.just(codec.encode_robot(robot_datagram())), data=st.data())
def test_mutated_datagrams_raise_only_decode_error(valid, data):
    raw = bytearray(valid)
    for _ in range(data.draw(st.integers(1, 8))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(1, len(raw)))
    with contextlib.suppress(DecodeError):
        codec.decode_robot(bytes(raw[:cut]))


def _robot_msg():
    m = schema.EgmRobot()
    m.ParseFromString(codec.encode_robot(robot_datagram()))
    return m


def test_missing_required_field_is_refused_with_its_name():
    m = _robot_msg()
    m.feedBack.cartesian.pos.ClearField("z")
    with pytest.raises(DecodeError, match=r"feedBack\.cartesian\.pos\.z"):
        codec.decode_robot(m.SerializePartialToString())
    m = _robot_msg()
    m.motorState.ClearField("state")
    with pytest.raises(DecodeError, match=r"motorState\.state"):
        codec.decode_robot_fast(m.SerializePartialToString())


def test_unknown_enum_value_counts_as_missing():
    raw = codec.encode_robot(robot_datagram())
    bad = raw.replace(bytes.fromhex("2a020803"), bytes.fromhex("2a020809"))  # MCI state 9
    assert bad != raw
    with pytest.raises(DecodeError, match="mciState"):
        codec.decode_robot(bad)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, 1e6])
def test_non_finite_or_absurd_joint_is_refused(value):
    m = _robot_msg()
    m.feedBack.joints.joints[2] = value
    with pytest.raises(DecodeError, match=r"feedBack\.joints"):
        codec.decode_robot_fast(m.SerializeToString())


def test_nan_outside_the_fast_part_is_caught_on_completion():
    m = _robot_msg()
    m.planned.joints.joints[0] = math.nan
    data = m.SerializeToString()
    fast = codec.decode_robot_fast(data)  # what the reply needs is valid
    with pytest.raises(DecodeError, match=r"planned\.joints"):
        codec.complete_robot(data, fast)


def test_more_than_six_values_are_refused():
    m = _robot_msg()
    m.feedBack.joints.joints.append(1.0)
    with pytest.raises(DecodeError, match="7 values, at most 6"):
        codec.decode_robot(m.SerializeToString())
    m = _robot_msg()
    m.RAPIDfromRobot.dnum.extend([0.0] * 39)
    with pytest.raises(DecodeError, match="dnum: 41 values"):
        codec.decode_robot(m.SerializeToString())


def test_quaternion_of_wrong_norm_is_refused_and_others_normalised():
    m = _robot_msg()
    m.feedBack.cartesian.orient.u0 = 0.9
    with pytest.raises(DecodeError, match="norm"):
        codec.decode_robot(m.SerializeToString())
    m = _robot_msg()
    o = m.feedBack.cartesian.orient
    o.u0, o.u1, o.u2, o.u3 = 0.5005, 0.5, -0.5, 0.5
    q = codec.decode_robot(m.SerializeToString()).feedback.pose.quat
    assert math.fsum(v * v for v in q) == pytest.approx(1.0, abs=1e-12)


def test_clock_fields_are_range_checked():
    m = _robot_msg()
    m.feedBack.time.usec = 1_000_000
    with pytest.raises(DecodeError, match="usec"):
        codec.decode_robot(m.SerializeToString())


def test_header_seqno_is_required():
    m = _robot_msg()
    m.header.ClearField("seqno")
    with pytest.raises(DecodeError, match="seqno"):
        codec.decode_robot(m.SerializeToString())


def test_size_limits():
    with pytest.raises(DecodeError, match="empty"):
        codec.decode_robot(b"")
    small = EgmCodec(max_datagram_bytes=256)
    with pytest.raises(DecodeError, match="exceeds 256"):
        small.decode_robot(codec.encode_robot(robot_datagram()))


def test_datagram_over_1024_bytes_is_accepted():
    """abb_libegm's 1024-byte buffer would truncate this; egm.md: up to ~1054 bytes."""
    big = robot_datagram()._replace(
        test_signals=(0.25,) * 6, rapid_dnum=tuple(float(i) for i in range(40))
    )
    pose = big.feedback.pose._replace(euler_rad=(0.1, 0.2, 0.3))
    axes = big.feedback._replace(pose=pose, external=(1.0,) + (0.0,) * 5)
    data = codec.encode_robot(big._replace(feedback=axes, planned=axes))
    assert len(data) > 1024
    back = codec.decode_robot(data)
    assert len(back.rapid_dnum) == 40 and len(back.feedback.external) == 6
    assert back.feedback.pose.euler_rad == pytest.approx((0.1, 0.2, 0.3))


def test_old_force_schema_is_detected_without_configuration():
    old = codec.encode_robot(robot_datagram(), Profile.RW_6_10)
    back = codec.decode_robot(old)
    assert back.old_force_schema and back.force == (1.0, 2.0, 3.0, 0.0, 0.0, 0.0)
    assert back.force_active is None
    fixed = EgmCodec(robot_profile=Profile.RW_6_08)
    assert fixed.decode_robot(old).force == back.force


def test_unknown_fields_are_accepted_and_counted():
    data = codec.encode_robot(robot_datagram()) + b"\x98\x06\x01" + b"\x7a\x03abc"
    back = codec.decode_robot(data)
    assert back.unknown_fields == 2 and back.seqno == 7


def test_encoding_refuses_non_finite_values():
    with pytest.raises(SafetyError, match="non-finite"):
        codec.encode_sensor_joints(0, 0, (0.0, math.nan, 0.0, 0.0, 0.0, 0.0))
    with pytest.raises(SafetyError, match="non-finite"):
        codec.encode_sensor_joints(0, 0, (0.0,) * 6, (math.inf,))
    with pytest.raises(SafetyError, match="7 values"):
        codec.encode_sensor_joints(0, 0, (0.0,) * 7)
    with pytest.raises(SafetyError, match="orientation"):
        codec.encode_sensor_pose(0, 0, Pose((0.0, 0.0, 0.0), None))


def test_units_degrees_and_millimetres_only_on_the_wire():
    data = codec.encode_sensor_joints(0, 0, (math.pi / 2,) + (0.0,) * 5, (0.5,), (math.pi,) * 6)
    m = schema.EgmSensor()
    m.ParseFromString(data)
    assert m.planned.joints.joints[0] == pytest.approx(90.0)
    assert m.planned.externalJoints.joints[0] == pytest.approx(500.0)
    assert m.speedRef.joints.joints[0] == pytest.approx(180.0)
    rotary = EgmCodec(linear_external=())  # an external axis that turns: degrees
    m.ParseFromString(rotary.encode_sensor_joints(0, 0, (0.0,) * 6, (math.pi,)))
    assert m.planned.externalJoints.joints[0] == pytest.approx(180.0)


def test_seqno_wraps_modulo_2_32():
    m = schema.EgmSensor()
    m.ParseFromString(codec.encode_sensor_joints(2**32 + 3, 2**32 + 5, (0.0,) * 6))
    assert (m.header.seqno, m.header.tm) == (3, 5)


def test_sample_keywords_cover_the_datagram():
    assert set(ROBOT_KW) <= set(RobotDatagram._fields)


@given(
    seqno=st.integers(0, 2**32 - 1),
    tm=st.integers(0, 2**32 - 1),
    q=six,
    t=track,
    ff=st.booleans(),
)
def test_header_plus_body_is_the_whole_sensor_message(seqno, tm, q, t, ff):
    """The reply path adds a fresh header to a body encoded earlier: the bytes must match."""
    speed = (0.1,) * 6 if ff else None
    m = schema.EgmSensor()
    m.header.seqno, m.header.tm, m.header.mtype = seqno, tm, schema.MSGTYPE_CORRECTION
    m.planned.joints.joints.extend(math.degrees(v) for v in q)
    m.planned.externalJoints.joints.append(t * 1e3)
    if ff:
        m.speedRef.joints.joints.extend([math.degrees(0.1)] * 6)
        m.speedRef.externalJoints.joints.append(0.0)
    by_protobuf = m.SerializeToString()
    body = codec.encode_sensor_joints_body(q, (t,), speed, (0.0,) if ff else None)
    assert codec.sensor_header(seqno, tm) + body == by_protobuf


@given(
    seqno=st.integers(0, 2**32 - 1),
    tm=st.integers(0, 2**32 - 1),
    t=track,
    v=st.floats(-2.0, 2.0),
    ff=st.booleans(),
)
def test_the_track_sessions_reply_is_protobufs_bytes(seqno, tm, t, v, ff):
    """The track's own session: planned.externalJoints (and its speed) alone, no joints."""
    m = schema.EgmSensor()
    m.header.seqno, m.header.tm, m.header.mtype = seqno, tm, schema.MSGTYPE_CORRECTION
    m.planned.externalJoints.joints.append(t * 1e3)
    if ff:
        m.speedRef.externalJoints.joints.append(v * 1e3)
    body = codec.encode_sensor_joints_body((), (t,), None, (v,) if ff else None)
    assert codec.sensor_header(seqno, tm) + body == m.SerializeToString()


def test_peek_reads_seqno_and_mci_and_is_reused_by_the_full_decode():
    data = codec.encode_robot(robot_datagram(seqno=42))
    seqno, mci = codec.peek_robot(data)
    assert (seqno, mci) == (42, MciState.RUNNING)
    assert codec.decode_robot(data).seqno == 42
    with pytest.raises(DecodeError):
        codec.peek_robot(b"\xff\xff")
    with pytest.raises(DecodeError, match="seqno"):
        codec.peek_robot(b"\x28\x01")  # a valid message without a header


def test_the_force_schema_is_remembered_and_switched_both_ways():
    c = EgmCodec()
    old = c.encode_robot(robot_datagram(), Profile.RW_6_08)
    new = c.encode_robot(robot_datagram(), Profile.RW_7_16)
    for data, is_old in ((old, True), (old, True), (new, False), (old, True), (new, False)):
        back = c.decode_robot(data)
        assert back.old_force_schema == is_old
        assert back.force == (1.0, 2.0, 3.0, 0.0, 0.0, 0.0)


def _message_path_body(c, joints, external, speed, speed_external):
    """What protobuf itself writes for a joint-mode reply body (the path before the fast one)."""
    m = c._sensor
    m.Clear()
    m.planned.joints.joints.extend(v * (180.0 / math.pi) for v in joints)
    if external:
        m.planned.externalJoints.joints.extend(c._ext_to_wire(external))
    if speed is not None:
        m.speedRef.joints.joints.extend(v * (180.0 / math.pi) for v in speed)
    if speed_external is not None:
        m.speedRef.externalJoints.joints.extend(c._ext_to_wire(speed_external))
    return m.SerializeToString()


wire_value = st.one_of(
    st.floats(-7.0, 7.0), st.sampled_from([0.0, -0.0, 5e-324, 1e-300, 3e5, -3e5])
)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(wire_value, min_size=6, max_size=6),
    st.lists(wire_value, max_size=1),
    st.one_of(st.none(), st.lists(wire_value, min_size=6, max_size=6)),
    st.one_of(st.none(), st.lists(wire_value, min_size=1, max_size=1)),
    st.booleans(),
)
def test_the_direct_joint_body_is_byte_for_byte_protobufs(q, ext, qd, ext_d, linear):
    c = EgmCodec(linear_external=(linear,))
    fast = c.encode_sensor_joints_body(q, tuple(ext), qd, ext_d)
    assert fast == _message_path_body(c, q, tuple(ext), qd, ext_d)
    values = [*q, *ext, *(qd or ()), *(ext_d or ())]
    if all(abs(v) <= 100.0 for v in values):  # (the decoder refuses joints beyond ±10 000°)
        back = c.decode_sensor(c.sensor_header(1, 4) + fast)
        assert back.planned.joints_rad == pytest.approx(tuple(q), rel=1e-12, abs=1e-300)


def test_the_direct_joint_body_refuses_non_finite_speeds():
    with pytest.raises(SafetyError, match=r"speedRef\.joints"):
        codec.encode_sensor_joints_body((0.0,) * 6, (1.0,), (math.nan,) + (0.0,) * 5, (0.0,))
    with pytest.raises(SafetyError, match=r"speedRef\.externalJoints"):
        codec.encode_sensor_joints_body((0.0,) * 6, (1.0,), (0.0,) * 6, (math.inf,))


def test_joint_mode_validates_the_feedback_pose_on_completion():
    # A joint-mode codec leaves feedBack.cartesian out of the fast part (a reply needs the
    # joints only); completing the datagram validates it, and the joints are not decoded
    # twice: the completed feedback is the fast part's with the pose and clocks added.
    joint = EgmCodec(fast_pose=False)
    m = _robot_msg()
    m.feedBack.cartesian.orient.u0 = 0.9
    data = m.SerializeToString()
    fast = joint.decode_robot_fast(data)
    assert fast.feedback is not None and fast.feedback.pose is None
    with pytest.raises(DecodeError, match=r"feedBack\.cartesian\.orient: quaternion norm"):
        joint.complete_robot(data, fast)
    good = _robot_msg().SerializeToString()
    fast = joint.decode_robot_fast(good)
    full = joint.complete_robot(good, fast)
    assert full.feedback.joints_rad is fast.feedback.joints_rad
    assert full.feedback == EgmCodec(fast_pose=True).decode_robot(good).feedback
