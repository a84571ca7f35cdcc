"""The project's EGM schema against ABB's facts (docs/egm/README.md, section 7) and a third
party's descriptor."""

from abb_robot_client._egm_protobuf import egm_pb2 as peer

from drivers.abb_egm import schema
from drivers.abb_egm.schema import POOL, Profile, proto_text


def _fields(name):
    d = POOL.FindMessageTypeByName(f"abb.egm.{name}")
    return {f.number: f for f in d.fields}


def test_leaf_fields_are_proto2_required_and_repeated_doubles_unpacked():
    for name in ("EgmCartesian", "EgmQuaternion", "EgmEuler", "EgmClock", "EgmPathCorr"):
        assert all(f.is_required for f in _fields(name).values()), name
    for name in ("EgmMotorState", "EgmMCIState", "EgmRapidCtrlExecState"):
        assert _fields(name)[1].is_required
    joints = _fields("EgmJoints")[1]
    assert joints.is_repeated and not joints.is_packed
    assert not _fields("EgmHeader")[1].is_required  # header fields are optional


def test_robot_and_sensor_field_numbers_follow_the_spec_table():
    robot = {n: f.name for n, f in _fields("EgmRobot").items()}
    assert robot == {
        1: "header", 2: "feedBack", 3: "planned", 4: "motorState", 5: "mciState",
        6: "mciConvergenceMet", 7: "testSignals", 8: "rapidExecState", 9: "measuredForce",
        10: "utilizationRate", 11: "moveIndex", 12: "CollisionInfo", 13: "RAPIDfromRobot",
        14: "torqueRef",
    }  # fmt: skip
    sensor = {n: f.name for n, f in _fields("EgmSensor").items()}
    assert sensor == {1: "header", 2: "planned", 3: "speedRef", 4: "RAPIDtoRobot"}
    assert _fields("EgmFeedBack")[5].name == "timeStamp"
    assert _fields("EgmCollisionInfo")[1].name == "collsionTriggered"  # (sic), as on the wire


def test_old_force_message_differs_only_in_field_9():
    old = _fields("EgmRobotRW6")
    new = _fields("EgmRobot")
    for n in new:
        if n != 9:
            assert old[n].name == new[n].name and old[n].type == new[n].type
    assert old[9].message_type.name == "EgmMeasuredForceRW6"
    force_old = _fields("EgmMeasuredForceRW6")
    assert force_old[1].is_repeated and force_old[1].type == force_old[1].TYPE_DOUBLE


def test_every_field_abb_robot_client_knows_has_the_same_number_name_and_type():
    """A cross-check with an independent descriptor (abb-robot-client's egm_pb2, RW 7.x)."""
    for name, peer_desc in peer.DESCRIPTOR.message_types_by_name.items():
        ours = _fields(name)
        for f in peer_desc.fields:
            assert f.number in ours, f"{name}.{f.name}"
            mine = ours[f.number]
            assert (mine.name, mine.type, mine.is_required, mine.is_repeated) == (
                f.name, f.type, f.is_required, f.is_repeated
            ), f"{name}.{f.name}"  # fmt: skip


def test_enum_wire_values():
    h = schema.EgmHeader()
    h.mtype = schema.MSGTYPE_CORRECTION
    assert h.SerializeToString() == b"\x18\x03"
    assert [v.number for v in h.DESCRIPTOR.enum_types[0].values] == [0, 1, 2, 3, 4]


def test_profiles_add_fields_release_by_release():
    assert "utilizationRate" not in Profile.RW_6_08.robot_fields
    assert (
        Profile.RW_6_08.robot_fields < Profile.RW_6_10.robot_fields < Profile.RW_7_16.robot_fields
    )
    assert Profile.RW_6_10.old_force and not Profile.RW_7_16.old_force
    assert Profile.RW_7_16.timestamp and not Profile.RW_6_10.timestamp


def test_proto_text_is_the_schema_as_source():
    text = proto_text()
    assert 'syntax = "proto2";' in text
    assert "required double x = 1;" in text
    assert "optional EgmMeasuredForce measuredForce = 9;" in text
