"""Golden bytes: one per message type and RobotWare profile (6.08, 6.10, 7.16, old force schema).

The hex below was produced once by the codec and checked field by field: the
EgmSensor and EgmSensorPathCorr bytes are also rebuilt here by hand from
protobuf's wire rules, and every EgmRobot is parsed with abb-robot-client's
independent descriptor.
"""

import math
import struct

import pytest
from abb_robot_client._egm_protobuf import egm_pb2 as peer

from drivers.abb_egm.codec import EgmCodec
from drivers.abb_egm.schema import Profile
from tests.drivers.abb_egm.samples import FLANGE, Q_DEG, Q_RAD, TRACK_M, robot_datagram

_AXES = (
    "0a360900000000000024400900000000000034c009ffffffffffff3d400900000000000044c0090000000000004940"
    "09ffffffffffff4dc012430a1b090000000000709740110000000000406fc0190000000000409f40122409000000000000"
    "e03f11000000000000e03f19000000000000e0bf21000000000000e03f1a09090000000000889340220a0880e2cfaa0610"
    "90a10f"
)
_HEAD = "0a08080710c0c4071802"
_STATES = "220208012a0208033000420208024a"
ROBOT_6_08 = (
    _HEAD
    + "129401"
    + _AXES
    + "1a9401"
    + _AXES
    + _STATES
    + "3609000000000000f03f0900000000000000400900"
    "00000000000840090000000000000000090000000000000000090000000000000000"
)
ROBOT_6_10 = ROBOT_6_08 + "510000000000002940"
_FORCE_NEW = (
    "38"
    + "0801"
    + "11".join(
        ["", "000000000000f03f", "0000000000000040", "0000000000000840"] + ["0000000000000000"] * 3
    )
)
_COLLISION = "6238080011" + "11".join(["000000000000e03f"] * 6)
_RAPID_DATA = "6a14080111000000000000f03f110000000000000040"
_TORQUE = "7236" + "09".join([""] + ["0000000000000000"] * 6)
ROBOT_7_16 = (
    _HEAD + "12a101" + _AXES + "2a0b0880e2cfaa061080e59a77" + "1a9401" + _AXES + _STATES
    + _FORCE_NEW + "510000000000002940" + "5803" + _COLLISION + _RAPID_DATA + _TORQUE
)  # fmt: skip
SENSOR_JOINTS = (
    "0a07080510e807180312430a360900000000000024400900000000000034c009ffffffffffff3d400900000000000044c0"
    "09000000000000494009ffffffffffff4dc01a090900000000008893401a430a3609000000000000000009000000000000"
    "00000900000000000000000900000000000000000900000000000000000900000000000000001a09090000000000000000"
)
SENSOR_POSE = (
    "0a07080610ec071803125012430a1b090000000000709740110000000000406fc0190000000000409f4012240900000000"
    "0000e03f11000000000000e03f19000000000000e0bf21000000000000e03f1a09090000000000889340"
)
PATH_CORR = "0a07080710f0071804121f0a1b09000000000000f03f1100000000000000c0190000000000000840100c"

codec = EgmCodec()


@pytest.mark.parametrize(
    ("profile", "golden"),
    [(Profile.RW_6_08, ROBOT_6_08), (Profile.RW_6_10, ROBOT_6_10), (Profile.RW_7_16, ROBOT_7_16)],
)
def test_robot_golden_bytes_per_profile(profile, golden):
    assert codec.encode_robot(robot_datagram(), profile).hex() == golden
    back = codec.decode_robot(bytes.fromhex(golden))
    assert back.old_force_schema == profile.old_force
    assert back.force == (1.0, 2.0, 3.0, 0.0, 0.0, 0.0)
    assert (back.utilization_pct is None) == (profile is Profile.RW_6_08)
    assert (back.feedback.timestamp is None) == (profile is not Profile.RW_7_16)
    assert back.feedback.joints_rad == pytest.approx(Q_RAD, abs=1e-15)
    assert back.feedback.external == pytest.approx((TRACK_M,))


def test_robot_golden_parses_with_an_independent_descriptor():
    m = peer.EgmRobot()
    m.ParseFromString(bytes.fromhex(ROBOT_7_16))
    assert m.header.seqno == 7 and m.header.tm == 123_456
    assert m.header.mtype == peer.EgmHeader.MSGTYPE_DATA
    assert list(m.feedBack.joints.joints) == pytest.approx(Q_DEG, abs=1e-12)
    assert list(m.feedBack.externalJoints.joints) == [1250.0]
    assert (m.feedBack.cartesian.pos.x, m.feedBack.cartesian.pos.z) == (1500.0, 2000.0)
    assert m.feedBack.cartesian.orient.u0 == 0.5
    assert m.motorState.state == peer.EgmMotorState.MOTORS_ON
    assert m.mciState.state == peer.EgmMCIState.MCI_RUNNING
    assert m.rapidExecState.state == peer.EgmRapidCtrlExecState.RAPID_RUNNING
    assert m.measuredForce.fcActive and list(m.measuredForce.force)[:3] == [1.0, 2.0, 3.0]
    assert m.utilizationRate == 12.5 and m.moveIndex == 3
    assert list(m.RAPIDfromRobot.dnum) == [1.0, 2.0]
    # The 7.16 fields it does not know (timeStamp, torqueRef) are skipped, not an error.
    assert m.IsInitialized()


def _tag(field, wire):
    return bytes([(field << 3) | wire])


def _ld(field, payload):
    return _tag(field, 2) + bytes([len(payload)]) + payload


def _doubles(values):  # proto2: repeated double, unpacked — one tag per value
    return b"".join(_tag(1, 1) + struct.pack("<d", v) for v in values)


def test_sensor_joint_bytes_rebuilt_by_hand():
    header = _ld(1, _tag(1, 0) + b"\x05" + _tag(2, 0) + b"\xe8\x07" + _tag(3, 0) + b"\x03")
    joints = _ld(1, _doubles(math.degrees(v) for v in Q_RAD))
    planned = _ld(2, joints + _ld(3, _doubles([1250.0])))
    speed = _ld(3, _ld(1, _doubles([0.0] * 6)) + _ld(3, _doubles([0.0])))
    by_hand = header + planned + speed
    assert by_hand.hex() == SENSOR_JOINTS
    assert codec.encode_sensor_joints(5, 1000, Q_RAD, (TRACK_M,), (0.0,) * 6, (0.0,)) == by_hand
    assert 140 <= len(by_hand) <= 150  # docs/egm/README.md, section 7: an EgmSensor is ~146 bytes


def test_sensor_pose_and_path_correction_golden():
    assert codec.encode_sensor_pose(6, 1004, FLANGE, (TRACK_M,)).hex() == SENSOR_POSE
    back = codec.decode_sensor(bytes.fromhex(SENSOR_POSE))
    assert back.planned.pose.p_m == pytest.approx(FLANGE.p_m)
    assert back.planned.pose.quat == FLANGE.quat
    path = codec.encode_path_corr(7, 1008, (0.001, -0.002, 0.003), 12)
    pos = b"".join(_tag(i, 1) + struct.pack("<d", v) for i, v in ((1, 1.0), (2, -2.0), (3, 3.0)))
    by_hand = _ld(1, b"\x08\x07\x10\xf0\x07\x18\x04") + _ld(2, _ld(1, pos) + b"\x10\x0c")
    assert path == by_hand and path.hex() == PATH_CORR
    corr = codec.decode_path_corr(path)
    assert corr.p_m == pytest.approx((0.001, -0.002, 0.003)) and corr.age_ms == 12


def test_sensor_golden_parses_with_an_independent_descriptor():
    m = peer.EgmSensor()
    m.ParseFromString(bytes.fromhex(SENSOR_JOINTS))
    assert m.header.mtype == peer.EgmHeader.MSGTYPE_CORRECTION
    assert list(m.planned.joints.joints) == pytest.approx(Q_DEG, abs=1e-12)
    assert list(m.planned.externalJoints.joints) == [1250.0]
