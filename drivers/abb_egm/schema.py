"""The EGM wire schema (proto2, package ``abb.egm``), built from a descriptor at import.

Written from ABB's field numbers (``docs/egm/README.md``, section 7; printed as
``docs/egm/egm.proto``); no generated code. proto2
matters on the wire: repeated doubles go *unpacked* and the leaf fields marked
``req`` are ``required`` (parsing still accepts a message that lacks one, so the
codec checks :meth:`IsInitialized` itself).

The schema lives in a private :class:`~google.protobuf.descriptor_pool.DescriptorPool`,
so it never collides with another package's ``abb.egm`` descriptors in the same
process (abb-robot-client registers its own in the default pool).

RobotWare profiles (which ``EgmRobot`` fields a controller fills):

* ``6.08``: header, feedBack (with ``time``, RobotWare 6.07+), planned, motor,
  MCI, convergence, test signals, RAPID state, the *old* force message
  (``1 rep double force``).
* ``6.10``: 6.08 + ``utilizationRate``.
* ``7.16``: 6.10 + ``moveIndex``, collision info, RAPID data, the renumbered
  force message (``1 fcActive, 2 force``), ``timeStamp``, ``torqueRef``.

Two robot messages exist for that reason: :data:`EgmRobot` (current force
message) and :data:`EgmRobotRW6` (field 9 of the old shape). The two force
shapes differ in the wire type of field 1 (varint bool vs. fixed64 double), so
a datagram tells which one it carries.
"""

from __future__ import annotations

from enum import Enum
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

_F = descriptor_pb2.FieldDescriptorProto
OPT, REQ, REP = _F.LABEL_OPTIONAL, _F.LABEL_REQUIRED, _F.LABEL_REPEATED

_SCALARS = {
    "double": _F.TYPE_DOUBLE,
    "uint32": _F.TYPE_UINT32,
    "uint64": _F.TYPE_UINT64,
    "bool": _F.TYPE_BOOL,
}

PACKAGE = "abb.egm"

# Nested enums: message -> (enum type name, [(value name, number)]).
_ENUMS: dict[str, tuple[str, list[tuple[str, int]]]] = {
    "EgmHeader": (
        "MessageType",
        [
            ("MSGTYPE_UNDEFINED", 0),
            ("MSGTYPE_COMMAND", 1),
            ("MSGTYPE_DATA", 2),
            ("MSGTYPE_CORRECTION", 3),
            ("MSGTYPE_PATH_CORRECTION", 4),
        ],
    ),
    "EgmMotorState": (
        "MotorStateType",
        [("MOTORS_UNDEFINED", 0), ("MOTORS_ON", 1), ("MOTORS_OFF", 2)],
    ),
    "EgmMCIState": (
        "MCIStateType",
        [("MCI_UNDEFINED", 0), ("MCI_ERROR", 1), ("MCI_STOPPED", 2), ("MCI_RUNNING", 3)],
    ),
    "EgmRapidCtrlExecState": (
        "RapidCtrlExecStateType",
        [("RAPID_UNDEFINED", 0), ("RAPID_STOPPED", 1), ("RAPID_RUNNING", 2)],
    ),
}

# message -> [(number, label, type, name)]; a type that is not a scalar names a message
# or, with a leading "enum:", the message's nested enum.
_MESSAGES: dict[str, list[tuple[int, int, str, str]]] = {
    "EgmHeader": [
        (1, OPT, "uint32", "seqno"),
        (2, OPT, "uint32", "tm"),
        (3, OPT, "enum:MessageType", "mtype"),
    ],
    "EgmCartesian": [(1, REQ, "double", "x"), (2, REQ, "double", "y"), (3, REQ, "double", "z")],
    "EgmQuaternion": [
        (1, REQ, "double", "u0"),
        (2, REQ, "double", "u1"),
        (3, REQ, "double", "u2"),
        (4, REQ, "double", "u3"),
    ],
    "EgmEuler": [(1, REQ, "double", "x"), (2, REQ, "double", "y"), (3, REQ, "double", "z")],
    "EgmClock": [(1, REQ, "uint64", "sec"), (2, REQ, "uint64", "usec")],
    "EgmTimestamp": [(1, OPT, "uint64", "sec"), (2, OPT, "uint64", "nsec")],
    "EgmPose": [
        (1, OPT, "EgmCartesian", "pos"),
        (2, OPT, "EgmQuaternion", "orient"),
        (3, OPT, "EgmEuler", "euler"),
    ],
    "EgmCartesianSpeed": [(1, REP, "double", "value")],
    "EgmJoints": [(1, REP, "double", "joints")],
    "EgmExternalJoints": [(1, REP, "double", "joints")],
    "EgmPlanned": [
        (1, OPT, "EgmJoints", "joints"),
        (2, OPT, "EgmPose", "cartesian"),
        (3, OPT, "EgmJoints", "externalJoints"),
        (4, OPT, "EgmClock", "time"),
        (5, OPT, "EgmTimestamp", "timeStamp"),
    ],
    "EgmFeedBack": [
        (1, OPT, "EgmJoints", "joints"),
        (2, OPT, "EgmPose", "cartesian"),
        (3, OPT, "EgmJoints", "externalJoints"),
        (4, OPT, "EgmClock", "time"),
        (5, OPT, "EgmTimestamp", "timeStamp"),
    ],
    "EgmSpeedRef": [
        (1, OPT, "EgmJoints", "joints"),
        (2, OPT, "EgmCartesianSpeed", "cartesians"),
        (3, OPT, "EgmJoints", "externalJoints"),
    ],
    "EgmPathCorr": [(1, REQ, "EgmCartesian", "pos"), (2, REQ, "uint32", "age")],
    "EgmMotorState": [(1, REQ, "enum:MotorStateType", "state")],
    "EgmMCIState": [(1, REQ, "enum:MCIStateType", "state")],
    "EgmRapidCtrlExecState": [(1, REQ, "enum:RapidCtrlExecStateType", "state")],
    "EgmTestSignals": [(1, REP, "double", "signals")],
    "EgmMeasuredForce": [(1, OPT, "bool", "fcActive"), (2, REP, "double", "force")],
    # RobotWare 6.08-6.10 shape of the same message (field 9 of EgmRobotRW6).
    "EgmMeasuredForceRW6": [(1, REP, "double", "force")],
    "EgmCollisionInfo": [(1, OPT, "bool", "collsionTriggered"), (2, REP, "double", "collDetQuota")],
    "EgmRAPIDdata": [(1, OPT, "bool", "digVal"), (2, REP, "double", "dnum")],
    "EgmRobot": [
        (1, OPT, "EgmHeader", "header"),
        (2, OPT, "EgmFeedBack", "feedBack"),
        (3, OPT, "EgmPlanned", "planned"),
        (4, OPT, "EgmMotorState", "motorState"),
        (5, OPT, "EgmMCIState", "mciState"),
        (6, OPT, "bool", "mciConvergenceMet"),
        (7, OPT, "EgmTestSignals", "testSignals"),
        (8, OPT, "EgmRapidCtrlExecState", "rapidExecState"),
        (9, OPT, "EgmMeasuredForce", "measuredForce"),
        (10, OPT, "double", "utilizationRate"),
        (11, OPT, "uint32", "moveIndex"),
        (12, OPT, "EgmCollisionInfo", "CollisionInfo"),
        (13, OPT, "EgmRAPIDdata", "RAPIDfromRobot"),
        (14, OPT, "EgmJoints", "torqueRef"),
    ],
    "EgmSensor": [
        (1, OPT, "EgmHeader", "header"),
        (2, OPT, "EgmPlanned", "planned"),
        (3, OPT, "EgmSpeedRef", "speedRef"),
        (4, OPT, "EgmRAPIDdata", "RAPIDtoRobot"),
    ],
    "EgmSensorPathCorr": [(1, OPT, "EgmHeader", "header"), (2, OPT, "EgmPathCorr", "pathCorr")],
}
# The old robot message: identical but for the force field.
_MESSAGES["EgmRobotRW6"] = [
    (n, lab, "EgmMeasuredForceRW6" if n == 9 else typ, name)
    for (n, lab, typ, name) in _MESSAGES["EgmRobot"]
]


def _file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto(
        name="hil_gateway/abb_egm.proto", package=PACKAGE, syntax="proto2"
    )
    for msg_name, fields in _MESSAGES.items():
        msg = fdp.message_type.add(name=msg_name)
        if msg_name in _ENUMS:
            enum_name, values = _ENUMS[msg_name]
            enum = msg.enum_type.add(name=enum_name)
            for value_name, number in values:
                enum.value.add(name=value_name, number=number)
        for number, label, typ, name in fields:
            field = msg.field.add(name=name, number=number, label=label)
            if typ in _SCALARS:
                field.type = _SCALARS[typ]
            elif typ.startswith("enum:"):
                field.type = _F.TYPE_ENUM
                field.type_name = f".{PACKAGE}.{msg_name}.{typ[5:]}"
            else:
                field.type = _F.TYPE_MESSAGE
                field.type_name = f".{PACKAGE}.{typ}"
    return fdp


FILE_DESCRIPTOR = _file_descriptor()
POOL = descriptor_pool.DescriptorPool()
POOL.Add(FILE_DESCRIPTOR)


def _cls(name: str) -> Any:
    return message_factory.GetMessageClass(POOL.FindMessageTypeByName(f"{PACKAGE}.{name}"))


# Message classes (protobuf's dynamic classes are untyped to mypy: Any).
EgmHeader: Any = _cls("EgmHeader")
EgmRobot: Any = _cls("EgmRobot")
EgmRobotRW6: Any = _cls("EgmRobotRW6")
EgmSensor: Any = _cls("EgmSensor")
EgmSensorPathCorr: Any = _cls("EgmSensorPathCorr")
EgmMeasuredForceRW6: Any = _cls("EgmMeasuredForceRW6")

# Enum numbers used by the codec (the wire values of docs/egm/egm.proto).
MSGTYPE_UNDEFINED, MSGTYPE_COMMAND, MSGTYPE_DATA, MSGTYPE_CORRECTION, MSGTYPE_PATH_CORRECTION = (
    0,
    1,
    2,
    3,
    4,
)


class Profile(Enum):
    """A RobotWare release's ``EgmRobot`` field set (see the module docstring)."""

    RW_6_08 = "6.08"
    RW_6_10 = "6.10"
    RW_7_16 = "7.16"

    @property
    def old_force(self) -> bool:
        return self in (Profile.RW_6_08, Profile.RW_6_10)

    @property
    def robot_fields(self) -> frozenset[str]:
        """Top-level ``EgmRobot`` fields a controller of this release fills."""
        return _PROFILE_FIELDS[self]

    @property
    def timestamp(self) -> bool:
        """``feedBack.timeStamp`` / ``planned.timeStamp`` exist (7.16)."""
        return self is Profile.RW_7_16


_RW608 = frozenset(
    {
        "header",
        "feedBack",
        "planned",
        "motorState",
        "mciState",
        "mciConvergenceMet",
        "testSignals",
        "rapidExecState",
        "measuredForce",
    }
)
_PROFILE_FIELDS = {
    Profile.RW_6_08: _RW608,
    Profile.RW_6_10: _RW608 | {"utilizationRate"},
    Profile.RW_7_16: _RW608
    | {"utilizationRate", "moveIndex", "CollisionInfo", "RAPIDfromRobot", "torqueRef"},
}


def proto_text() -> str:
    """The schema as ``.proto`` source text (documentation; nothing compiles it)."""
    lines = ['syntax = "proto2";', f"package {PACKAGE};", ""]
    labels: dict[int, str] = {OPT: "optional", REQ: "required", REP: "repeated"}
    for msg_name, fields in _MESSAGES.items():
        lines.append(f"message {msg_name} {{")
        if msg_name in _ENUMS:
            enum_name, values = _ENUMS[msg_name]
            lines.append(f"  enum {enum_name} {{")
            lines.extend(f"    {v} = {n};" for v, n in values)
            lines.append("  }")
        for number, label, typ, name in fields:
            shown = typ[5:] if typ.startswith("enum:") else typ
            lines.append(f"  {labels[label]} {shown} {name} = {number};")
        lines.append("}")
        lines.append("")
    return "\n".join(lines)
