"""EGM codec: bytes ⇄ validated messages in SI units, apart from any transport.

This is the only place where EGM's wire units appear: joints in degrees, linear
(track) axes and positions in millimetres, quaternions ``u0 = w``. Every name
holding a wire value carries a ``_deg`` / ``_mm`` suffix; everything returned is
SI (rad, m, rad/s, m/s).

Validation (:meth:`EgmCodec.decode_robot`, :meth:`EgmCodec.decode_sensor`), each
failure a :class:`~hilmsg.errors.DecodeError` naming the reason:

* size: empty, or above ``max_datagram_bytes`` (default 4096: an ``EgmRobot``
  reaches ~1054 bytes, beyond abb_libegm's 1024-byte buffer, so 1024 is no limit);
* protobuf parse errors (truncated or random bytes);
* every proto2 ``required`` field present (protobuf's parser does not check);
* a header with a ``seqno``;
* list lengths (≤ 6 values, ``dnum`` ≤ 40);
* every double finite and within a plausible wire range (a joint beyond
  ±10 000°, a position beyond ±1 km is not a measurement);
* quaternions of unit norm (±1 %), ``usec`` < 10⁶, ``nsec`` < 10⁹.

Unknown fields (a newer RobotWare) are accepted and counted. Encoding refuses
non-finite values with :class:`~hilmsg.errors.SafetyError`: nothing is sent.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from itertools import repeat
from operator import mul
from typing import Any, NamedTuple

from google.protobuf.message import DecodeError as ProtobufDecodeError
from google.protobuf.unknown_fields import UnknownFieldSet

from drivers.abb_egm import schema
from drivers.abb_egm.schema import Profile
from hilmsg.errors import DecodeError, SafetyError
from hilmsg.frames import Quat, Vec3
from hilmsg.robot import MciState, MotorState, RapidState

MAX_VALUES = 6  # joints, external joints, signals, forces per list (docs/egm/README.md, section 7)
MAX_DNUM = 40
MAX_ROTARY_DEG = 1.0e4
MAX_LINEAR_MM = 1.0e6
MAX_SPEED_DEG_S = 1.0e5  # a speed reference beyond this is garbage, not a command
MAX_SPEED_MM_S = 1.0e7
UINT32 = 2**32

_DEG = math.pi / 180.0
_RAD = 180.0 / math.pi


# --- decoded messages (SI) --------------------------------------------------------------------
# NamedTuples rather than frozen dataclasses: as immutable, and built in a tenth of the time
# (0.6 µs against 6.5 µs for RobotDatagram), which matters on the 1 ms reply path.


class Pose(NamedTuple):
    """An EGM pose in SI: position (m), orientation ``(w, x, y, z)``, optional Euler (rad)."""

    p_m: Vec3
    quat: Quat | None
    euler_rad: Vec3 | None = None


class Axes(NamedTuple):
    """Contents of an ``EgmFeedBack`` / ``EgmPlanned``, SI.

    ``external`` holds the external axes, linear ones (the track) in m, rotary
    ones in rad (which is which: :attr:`EgmCodec.linear_external`).
    """

    joints_rad: tuple[float, ...] | None = None
    external: tuple[float, ...] | None = None
    pose: Pose | None = None
    clock: tuple[int, int] | None = None  # (sec, usec) of the controller
    timestamp: tuple[int, int] | None = None  # (sec, nsec), RobotWare 7.16


class RobotDatagram(NamedTuple):
    """One ``EgmRobot`` (robot → sensor) after validation."""

    seqno: int
    tm_ms: int
    mtype: int = schema.MSGTYPE_DATA
    feedback: Axes | None = None
    planned: Axes | None = None
    motor: MotorState = MotorState.UNDEFINED
    mci: MciState = MciState.UNDEFINED
    rapid: RapidState = RapidState.UNDEFINED
    convergence_met: bool | None = None
    utilization_pct: float | None = None
    move_index: int | None = None
    test_signals: tuple[float, ...] = ()
    force: tuple[float, ...] | None = None  # measured force/torque, N and N·m
    force_active: bool | None = None
    old_force_schema: bool = False
    collision_triggered: bool | None = None
    collision_quota: tuple[float, ...] = ()
    rapid_dig: bool | None = None
    rapid_dnum: tuple[float, ...] = ()
    torque_ref: tuple[float, ...] = ()  # passed through unconverted (unit not documented)
    size_bytes: int = 0
    unknown_fields: int = 0
    complete: bool = True  # False: only header, feedBack and states decoded (the fast part)


class SensorDatagram(NamedTuple):
    """One ``EgmSensor`` (sensor → robot) after validation, SI."""

    seqno: int
    tm_ms: int
    mtype: int
    planned: Axes | None = None
    speed_joints_rad_s: tuple[float, ...] | None = None
    speed_external: tuple[float, ...] | None = None  # m/s (linear) or rad/s
    speed_cartesian: tuple[float, ...] | None = None  # vx, vy, vz m/s, then rad/s
    rapid_dig: bool | None = None
    rapid_dnum: tuple[float, ...] = ()
    size_bytes: int = 0


class PathCorrDatagram(NamedTuple):
    seqno: int
    tm_ms: int
    p_m: Vec3
    age_ms: int


# --- helpers ----------------------------------------------------------------------------------

_isfinite = math.isfinite
# Enum wire value → project enum (an unknown value never gets here: proto2 enums are closed,
# so it lands in the unknown fields and the required `state` is reported missing).
_MOTOR = tuple(MotorState)
_MCI = tuple(MciState)
_RAPID = tuple(RapidState)


def _values(raw: Any, what: str, limit: float, max_n: int = MAX_VALUES) -> tuple[float, ...]:
    values = tuple(raw)
    if not values:
        return values
    if len(values) > max_n:
        raise DecodeError(f"{what}: {len(values)} values, at most {max_n}")
    # min/max bound the range; the sum times 0 is NaN for any NaN or ±Inf among them.
    if not (-limit <= min(values) and max(values) <= limit and sum(values) * 0.0 == 0.0):
        bad = next(v for v in values if not (_isfinite(v) and abs(v) <= limit))
        raise DecodeError(f"{what}: value {bad!r} is not finite or beyond ±{limit:g}")
    return values


def _finite_out(values: Sequence[float], what: str) -> None:
    if len(values) > MAX_VALUES:
        raise SafetyError(f"{what}: {len(values)} values, at most {MAX_VALUES}")
    if values and not sum(values) * 0.0 == 0.0:  # NaN for any NaN or ±Inf (or overflow)
        raise SafetyError(f"{what}: non-finite value in {tuple(values)!r}; nothing sent")


def _varint(n: int) -> bytes:
    out = bytearray()
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


# proto2 repeated doubles go unpacked: tag 0x09 (field 1, 64-bit) before each value. An
# EgmJoints of n values is one struct call; its length 9n fits a one-byte varint (n <= 6).
_JOINTS_PACK = {n: struct.Struct("<" + "Bd" * n).pack for n in (1, 6)}
_TAG_DOUBLE = 0x09


def _joints_wire(field_tag: int, values: Sequence[float]) -> bytes:
    """A length-delimited ``EgmJoints`` field (``field_tag``) holding ``values`` as they are."""
    n = len(values)
    args: list[float] = [_TAG_DOUBLE] * (2 * n)
    args[1::2] = values
    return bytes((field_tag, 9 * n)) + _JOINTS_PACK[n](*args)


# The full joint-mode reply body: planned {joints ×6, externalJoints ×1}, speedRef {the same}.
# Field tags and lengths are fixed; the 14 doubles fill the ``0.0`` slots.
_FULL_BODY_ARGS: list[float] = [
    0x12, 67, 0x0A, 54, *([_TAG_DOUBLE, 0.0] * 6), 0x1A, 9, _TAG_DOUBLE, 0.0,
    0x1A, 67, 0x0A, 54, *([_TAG_DOUBLE, 0.0] * 6), 0x1A, 9, _TAG_DOUBLE, 0.0,
]  # fmt: skip
_FULL_BODY_PACK = struct.Struct("<BBBB" + "Bd" * 6 + "BBBd" + "BBBB" + "Bd" * 6 + "BBBd").pack


def _rapid_data(msg: Any, field: str) -> tuple[bool | None, tuple[float, ...]]:
    """``digVal`` and ``dnum`` of an ``EgmRAPIDdata`` field, if present."""
    if not msg.HasField(field):
        return None, ()
    rd = getattr(msg, field)
    dig = rd.digVal if rd.HasField("digVal") else None
    return dig, _values(rd.dnum, f"{field}.dnum", 1e300, MAX_DNUM)


def _missing_required(msg: Any) -> None:
    if not msg.IsInitialized():
        missing = ", ".join(msg.FindInitializationErrors())
        raise DecodeError(f"missing required field(s): {missing}")


class EgmCodec:
    """Encoder/decoder for both directions of EGM.

    ``linear_external`` says, per external axis, whether it is linear (mm on the
    wire, m here) or rotary (deg / rad); axes beyond the tuple are rotary. The
    default is this cell's: one track as ``externalJoints[0]``.

    An instance keeps protobuf message objects for reuse; it is not thread-safe
    (each thread uses its own codec).
    """

    def __init__(
        self,
        linear_external: tuple[bool, ...] = (True,),
        max_datagram_bytes: int = 4096,
        robot_profile: Profile | None = None,
        fast_pose: bool = True,
    ) -> None:
        if max_datagram_bytes < 64:
            raise ValueError("max_datagram_bytes below 64 cannot hold an EgmRobot")
        self.linear_external = linear_external
        self.max_datagram_bytes = max_datagram_bytes
        # None: detect the force schema per datagram; else parse with that release's schema.
        self.robot_profile = robot_profile
        # decode_robot_fast also validates feedBack.cartesian (pose mode needs it for a reply).
        self.fast_pose = fast_pose
        self._robot = schema.EgmRobot()
        self._robot_rw6 = schema.EgmRobotRW6()
        self._parsed: tuple[bytes, Any, bool] | None = None  # the last bytes validated, and how
        self._peeked: tuple[bytes, Any] | None = None  # the last bytes only peeked at
        self._old_seen = False
        self._sensor = schema.EgmSensor()
        self._path = schema.EgmSensorPathCorr()

    # --- units ---------------------------------------------------------------------------
    def _linear(self, i: int) -> bool:
        return i < len(self.linear_external) and self.linear_external[i]

    def _ext_from_wire(self, raw: Any, what: str) -> tuple[float, ...]:
        values = _values(raw, what, MAX_LINEAR_MM)
        out = []
        for i, v in enumerate(values):
            if self._linear(i):
                out.append(v * 1e-3)
            elif abs(v) > MAX_ROTARY_DEG:
                raise DecodeError(f"{what}[{i}]: {v!r} deg beyond ±{MAX_ROTARY_DEG:g}")
            else:
                out.append(v * _DEG)
        return tuple(out)

    def _ext_to_wire(self, values: Sequence[float]) -> list[float]:
        return [v * 1e3 if self._linear(i) else v * _RAD for i, v in enumerate(values)]

    def _ext_speed_from_wire(self, raw: Any, what: str) -> tuple[float, ...]:
        values = _values(raw, what, MAX_SPEED_MM_S)
        return tuple(v * 1e-3 if self._linear(i) else v * _DEG for i, v in enumerate(values))

    # --- robot → sensor ----------------------------------------------------------------------
    def decode_robot(self, data: bytes) -> RobotDatagram:
        """Parse and validate one ``EgmRobot`` completely; raises :class:`DecodeError`."""
        return self.complete_robot(data, self.decode_robot_fast(data))

    def decode_robot_fast(self, data: bytes) -> RobotDatagram:
        """The part of an ``EgmRobot`` a reply needs, validated: header, feedBack, states.

        Checks size, parse, every required field and the header, and validates
        the feedBack joints and external joints (and pose, with ``fast_pose``)
        and the states; the rest (feedBack's clocks, planned, force, collision,
        RAPID data, signals) is left at its defaults (``complete=False``) for
        :meth:`complete_robot`, which the endpoint calls after the reply is out.
        """
        msg, old = self._parse_robot(data)
        h = msg.header
        return RobotDatagram(
            h.seqno,
            h.tm,
            h.mtype,
            self._axes(msg.feedBack, "feedBack", full=False) if msg.HasField("feedBack") else None,
            None,
            _MOTOR[msg.motorState.state],
            _MCI[msg.mciState.state],
            _RAPID[msg.rapidExecState.state],
            msg.mciConvergenceMet if msg.HasField("mciConvergenceMet") else None,
            old_force_schema=old and msg.HasField("measuredForce"),
            size_bytes=len(data),
            complete=False,
        )

    def complete_robot(self, data: bytes, fast: RobotDatagram) -> RobotDatagram:
        """Validate the rest of ``data`` (decoded by :meth:`decode_robot_fast` into ``fast``)."""
        msg, old = self._parse_robot(data)
        fb = None
        if msg.HasField("feedBack"):
            # The joints (and with fast_pose the pose) were validated by decode_robot_fast.
            partial = fast.feedback
            fb = (
                self._axes(msg.feedBack, "feedBack")
                if partial is None
                else self._axes(msg.feedBack, "feedBack", partial=partial)
            )
        pl = self._axes(msg.planned, "planned") if msg.HasField("planned") else None
        force: tuple[float, ...] | None = None
        force_active: bool | None = None
        if msg.HasField("measuredForce"):
            mf = msg.measuredForce
            force = _values(mf.force, "measuredForce.force", 1e7)
            if not old and mf.HasField("fcActive"):
                force_active = mf.fcActive
        util: float | None = None
        if msg.HasField("utilizationRate"):
            util = msg.utilizationRate
            if not _isfinite(util) or not 0.0 <= util <= 1000.0:
                raise DecodeError(f"utilizationRate {util!r} % is not in 0..1000")
        coll_trig: bool | None = None
        coll_quota: tuple[float, ...] = ()
        if msg.HasField("CollisionInfo"):
            ci = msg.CollisionInfo
            coll_trig = ci.collsionTriggered if ci.HasField("collsionTriggered") else None
            coll_quota = _values(ci.collDetQuota, "CollisionInfo.collDetQuota", 1e6)
        dig, dnum = _rapid_data(msg, "RAPIDfromRobot")
        return fast._replace(
            feedback=fb,
            planned=pl,
            utilization_pct=util,
            move_index=msg.moveIndex if msg.HasField("moveIndex") else None,
            test_signals=_values(msg.testSignals.signals, "testSignals", 1e300),
            force=force,
            force_active=force_active,
            collision_triggered=coll_trig,
            collision_quota=coll_quota,
            rapid_dig=dig,
            rapid_dnum=dnum,
            torque_ref=_values(msg.torqueRef.joints, "torqueRef", 1e7),
            unknown_fields=len(UnknownFieldSet(msg)),
            complete=True,
        )

    def peek_robot(self, data: bytes) -> tuple[int, MciState]:
        """``(seqno, MCI state)`` of an ``EgmRobot``: what classifying it and a steady reply need.

        Only the parse and the header are checked here (the endpoint's hot
        path); :meth:`decode_robot_fast` and :meth:`complete_robot` validate the
        rest of the same ``bytes`` object without parsing it again.
        """
        n = len(data)
        if n == 0 or n > self.max_datagram_bytes:
            return self._parse_robot(data)[0].header.seqno, MciState.UNDEFINED  # raises
        old = self.robot_profile.old_force if self.robot_profile is not None else self._old_seen
        msg = self._robot_rw6 if old else self._robot
        self._parsed = None
        try:
            msg.ParseFromString(data)
        except ProtobufDecodeError as exc:
            raise DecodeError(f"not an EgmRobot ({n} bytes): {exc}") from exc
        h = msg.header
        if not msg.HasField("header") or not h.HasField("seqno"):
            raise DecodeError("EgmRobot without header.seqno")
        self._peeked = (data, msg)
        return h.seqno, _MCI[msg.mciState.state]

    @staticmethod
    def sensor_header(seqno: int, tm_ms: int, mtype: int = schema.MSGTYPE_CORRECTION) -> bytes:
        """``EgmSensor.header`` (field 1) as bytes: the part of a reply that changes each cycle.

        protobuf writes fields in number order, so ``sensor_header(...) +``
        :meth:`encode_sensor_joints_body` ``(...)`` is exactly :meth:`encode_sensor_joints`.
        """
        inner = b"\x08" + _varint(seqno % UINT32) + b"\x10" + _varint(tm_ms % UINT32)
        inner += bytes((0x18, mtype))
        return bytes((0x0A, len(inner))) + inner

    def _parse_robot(self, data: bytes) -> tuple[Any, bool]:
        parsed = self._parsed
        if parsed is not None and parsed[0] is data:
            return parsed[1], parsed[2]
        self._parsed = None
        peeked = self._peeked
        self._peeked = None
        n = len(data)
        if n == 0:
            raise DecodeError("empty datagram")
        if n > self.max_datagram_bytes:
            raise DecodeError(f"datagram of {n} bytes exceeds {self.max_datagram_bytes}")
        # Without a profile, try the force schema seen last first (a controller's release does
        # not change mid-run).
        old = self.robot_profile.old_force if self.robot_profile is not None else self._old_seen
        msg = self._robot_rw6 if old else self._robot
        try:
            if peeked is None or peeked[0] is not data or peeked[1] is not msg:
                msg.ParseFromString(data)
            if self.robot_profile is None and msg.HasField("measuredForce"):
                mf = msg.measuredForce
                # The other force shape parses to no values, only unknown fields.
                if not mf.force and mf.ByteSize() and (old or not mf.HasField("fcActive")):
                    old = not old
                    msg = self._robot_rw6 if old else self._robot
                    msg.ParseFromString(data)
                    self._old_seen = old
        except ProtobufDecodeError as exc:
            raise DecodeError(f"not an EgmRobot ({n} bytes): {exc}") from exc
        if not msg.IsInitialized():
            missing = ", ".join(msg.FindInitializationErrors())
            raise DecodeError(f"missing required field(s): {missing}")
        if not msg.HasField("header") or not msg.header.HasField("seqno"):
            raise DecodeError("EgmRobot without header.seqno")
        self._parsed = (data, msg, old)
        return msg, old

    def _axes(self, m: Any, what: str, full: bool = True, partial: Axes | None = None) -> Axes:
        """``partial``: this message's axes as ``full=False`` decoded them (only the rest is
        validated now)."""
        if partial is not None:
            joints, ext = partial.joints_rad, partial.external
            pose = partial.pose
            if not self.fast_pose and m.HasField("cartesian"):
                pose = self._pose(m.cartesian, f"{what}.cartesian")
        else:
            joints = None
            if m.HasField("joints"):
                joints_deg = _values(m.joints.joints, f"{what}.joints", MAX_ROTARY_DEG)
                joints = tuple(map(mul, joints_deg, repeat(_DEG)))
            ext = None
            if m.HasField("externalJoints"):
                ext = self._ext_from_wire(m.externalJoints.joints, f"{what}.externalJoints")
            pose = None
            if (full or self.fast_pose) and m.HasField("cartesian"):
                pose = self._pose(m.cartesian, f"{what}.cartesian")
        if not full:
            return Axes(joints, ext, pose)
        clock = None
        if m.HasField("time"):
            if m.time.usec >= 1_000_000:
                raise DecodeError(f"{what}.time.usec = {m.time.usec} is not below 10^6")
            clock = (m.time.sec, m.time.usec)
        stamp = None
        if m.HasField("timeStamp"):
            if m.timeStamp.nsec >= 1_000_000_000:
                raise DecodeError(f"{what}.timeStamp.nsec = {m.timeStamp.nsec} is not below 10^9")
            stamp = (m.timeStamp.sec, m.timeStamp.nsec)
        return Axes(joints, ext, pose, clock, stamp)

    def _pose(self, m: Any, what: str) -> Pose:
        if not m.HasField("pos"):
            raise DecodeError(f"{what} without pos")
        p_mm = _values((m.pos.x, m.pos.y, m.pos.z), f"{what}.pos", MAX_LINEAR_MM)
        quat: Quat | None = None
        if m.HasField("orient"):
            o = m.orient
            q = _values((o.u0, o.u1, o.u2, o.u3), f"{what}.orient", 2.0)
            norm = math.sqrt(sum(v * v for v in q))
            if abs(norm - 1.0) > 0.01:
                raise DecodeError(f"{what}.orient: quaternion norm {norm:.6g} is not 1")
            quat = (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)
        euler: Vec3 | None = None
        if m.HasField("euler"):
            e = _values((m.euler.x, m.euler.y, m.euler.z), f"{what}.euler", MAX_ROTARY_DEG)
            euler = (e[0] * _DEG, e[1] * _DEG, e[2] * _DEG)
        return Pose((p_mm[0] * 1e-3, p_mm[1] * 1e-3, p_mm[2] * 1e-3), quat, euler)

    def encode_robot(self, dg: RobotDatagram, profile: Profile = Profile.RW_7_16) -> bytes:
        """Encode an ``EgmRobot`` with the fields ``profile``'s controller fills (emulator side)."""
        fields = profile.robot_fields
        msg = self._robot_rw6 if profile.old_force else self._robot
        self._parsed = self._peeked = None
        msg.Clear()
        h = msg.header
        h.seqno = dg.seqno % UINT32
        h.tm = dg.tm_ms % UINT32
        h.mtype = dg.mtype
        if dg.feedback is not None:
            self._axes_to_wire(msg.feedBack, dg.feedback, profile, "feedBack")
        if dg.planned is not None:
            self._axes_to_wire(msg.planned, dg.planned, profile, "planned")
        msg.motorState.state = int(dg.motor)
        msg.mciState.state = int(dg.mci)
        msg.rapidExecState.state = int(dg.rapid)
        if dg.convergence_met is not None:
            msg.mciConvergenceMet = dg.convergence_met
        if dg.test_signals:
            msg.testSignals.signals.extend(dg.test_signals)
        if dg.force is not None:
            _finite_out(dg.force, "measuredForce.force")
            msg.measuredForce.force.extend(dg.force)
            if not profile.old_force and dg.force_active is not None:
                msg.measuredForce.fcActive = dg.force_active
        if dg.utilization_pct is not None and "utilizationRate" in fields:
            msg.utilizationRate = dg.utilization_pct
        if dg.move_index is not None and "moveIndex" in fields:
            msg.moveIndex = dg.move_index % UINT32
        if "CollisionInfo" in fields and (dg.collision_triggered is not None or dg.collision_quota):
            if dg.collision_triggered is not None:
                msg.CollisionInfo.collsionTriggered = dg.collision_triggered
            msg.CollisionInfo.collDetQuota.extend(dg.collision_quota)
        if "RAPIDfromRobot" in fields and (dg.rapid_dig is not None or dg.rapid_dnum):
            if dg.rapid_dig is not None:
                msg.RAPIDfromRobot.digVal = dg.rapid_dig
            msg.RAPIDfromRobot.dnum.extend(dg.rapid_dnum)
        if dg.torque_ref and "torqueRef" in fields:
            msg.torqueRef.joints.extend(dg.torque_ref)
        out: bytes = msg.SerializeToString()
        return out

    def _axes_to_wire(self, m: Any, axes: Axes, profile: Profile, what: str) -> None:
        if axes.joints_rad is not None:
            _finite_out(axes.joints_rad, f"{what}.joints")
            m.joints.joints.extend([v * _RAD for v in axes.joints_rad])
        if axes.pose is not None:
            self._pose_to_wire(m.cartesian, axes.pose, what)
        if axes.external is not None:
            _finite_out(axes.external, f"{what}.externalJoints")
            m.externalJoints.joints.extend(self._ext_to_wire(axes.external))
        if axes.clock is not None:
            m.time.sec, m.time.usec = axes.clock
        if axes.timestamp is not None and profile.timestamp:
            m.timeStamp.sec, m.timeStamp.nsec = axes.timestamp

    @staticmethod
    def _pose_to_wire(m: Any, pose: Pose, what: str) -> None:
        _finite_out(pose.p_m, f"{what}.pos")
        m.pos.x, m.pos.y, m.pos.z = (v * 1e3 for v in pose.p_m)
        if pose.quat is not None:
            _finite_out(pose.quat, f"{what}.orient")
            m.orient.u0, m.orient.u1, m.orient.u2, m.orient.u3 = pose.quat
        if pose.euler_rad is not None:
            _finite_out(pose.euler_rad, f"{what}.euler")
            m.euler.x, m.euler.y, m.euler.z = (v * _RAD for v in pose.euler_rad)

    # --- sensor → robot ----------------------------------------------------------------------
    def encode_sensor_joints(
        self,
        seqno: int,
        tm_ms: int,
        joints_rad: Sequence[float],
        external: Sequence[float] = (),
        speed_rad_s: Sequence[float] | None = None,
        speed_external: Sequence[float] | None = None,
        rapid_dnum: Sequence[float] = (),
    ) -> bytes:
        """An ``EgmSensor`` in joint mode (``mtype = CORRECTION``). SI in, deg/mm out."""
        body = self.encode_sensor_joints_body(
            joints_rad, external, speed_rad_s, speed_external, rapid_dnum
        )
        return self.sensor_header(seqno, tm_ms) + body

    def encode_sensor_joints_body(
        self,
        joints_rad: Sequence[float],
        external: Sequence[float] = (),
        speed_rad_s: Sequence[float] | None = None,
        speed_external: Sequence[float] | None = None,
        rapid_dnum: Sequence[float] = (),
    ) -> bytes:
        """Everything of a joint-mode ``EgmSensor`` but its header (see :meth:`sensor_header`)."""
        _finite_out(joints_rad, "planned.joints")
        _finite_out(external, "planned.externalJoints")
        if (
            (len(joints_rad) == 6 or (not joints_rad and speed_rad_s is None and external))
            and len(external) <= 1
            and (speed_rad_s is None or len(speed_rad_s) == 6)
            and (speed_external is None or len(speed_external) == 1)
            and not rapid_dnum
        ):
            return self._joints_body_fast(joints_rad, external, speed_rad_s, speed_external)
        m = self._sensor
        m.Clear()
        m.planned.joints.joints.extend(map(mul, joints_rad, repeat(_RAD)))
        if external:
            m.planned.externalJoints.joints.extend(self._ext_to_wire(external))
        if speed_rad_s is not None:
            _finite_out(speed_rad_s, "speedRef.joints")
            m.speedRef.joints.joints.extend(map(mul, speed_rad_s, repeat(_RAD)))
        if speed_external is not None:
            _finite_out(speed_external, "speedRef.externalJoints")
            m.speedRef.externalJoints.joints.extend(self._ext_to_wire(speed_external))
        if rapid_dnum:
            if len(rapid_dnum) > MAX_DNUM:
                raise SafetyError(f"RAPIDtoRobot.dnum: {len(rapid_dnum)} values, at most 40")
            for v in rapid_dnum:
                if not _isfinite(v):
                    raise SafetyError("RAPIDtoRobot.dnum: non-finite value; nothing sent")
            m.RAPIDtoRobot.dnum.extend(rapid_dnum)
        out: bytes = m.SerializeToString()
        return out

    def _joints_body_fast(
        self,
        joints_rad: Sequence[float],
        external: Sequence[float],
        speed_rad_s: Sequence[float] | None,
        speed_external: Sequence[float] | None,
    ) -> bytes:
        """The bytes protobuf writes for this cell's reply (six joints, at most one external
        axis, no RAPID data; or the track's own session: the external axis alone), written
        directly: fields in number order, doubles unpacked.
        The same bytes as the message path (tests compare them), in one struct call for
        the full reply (joints, track, their speeds)."""
        joints = [v * _RAD for v in joints_rad]
        if speed_rad_s is not None and speed_external is not None and len(external) == 1:
            _finite_out(speed_rad_s, "speedRef.joints")
            _finite_out(speed_external, "speedRef.externalJoints")
            args = _FULL_BODY_ARGS.copy()
            args[5:17:2] = joints
            args[19] = self._ext_to_wire(external)[0]
            args[25:37:2] = [v * _RAD for v in speed_rad_s]
            args[39] = self._ext_to_wire(speed_external)[0]
            return _FULL_BODY_PACK(*args)
        planned = _joints_wire(0x0A, joints) if joints else b""  # none: a track's own session
        if external:
            planned += _joints_wire(0x1A, self._ext_to_wire(external))
        out = bytes((0x12, len(planned))) + planned
        if speed_rad_s is not None or speed_external is not None:
            speed = b""
            if speed_rad_s is not None:
                _finite_out(speed_rad_s, "speedRef.joints")
                speed = _joints_wire(0x0A, [v * _RAD for v in speed_rad_s])
            if speed_external is not None:
                _finite_out(speed_external, "speedRef.externalJoints")
                speed += _joints_wire(0x1A, self._ext_to_wire(speed_external))
            out += bytes((0x1A, len(speed))) + speed
        return out

    def encode_sensor_pose(
        self,
        seqno: int,
        tm_ms: int,
        pose: Pose,
        external: Sequence[float] = (),
        speed_cartesian: Sequence[float] | None = None,
        speed_external: Sequence[float] | None = None,
    ) -> bytes:
        """An ``EgmSensor`` in pose mode: ``planned.cartesian`` (mm, quaternion).

        ``speed_cartesian`` is (vx, vy, vz) m/s followed by (wx, wy, wz) rad/s;
        on the wire mm/s and deg/s.
        """
        if pose.quat is None and pose.euler_rad is None:
            raise SafetyError("pose target without orientation; nothing sent")
        _finite_out(external, "planned.externalJoints")
        m = self._sensor
        m.Clear()
        h = m.header
        h.seqno = seqno % UINT32
        h.tm = tm_ms % UINT32
        h.mtype = schema.MSGTYPE_CORRECTION
        self._pose_to_wire(m.planned.cartesian, pose, "planned.cartesian")
        if external:
            m.planned.externalJoints.joints.extend(self._ext_to_wire(external))
        if speed_cartesian is not None:
            _finite_out(speed_cartesian, "speedRef.cartesians")
            wire = [v * 1e3 for v in speed_cartesian[:3]] + [v * _RAD for v in speed_cartesian[3:]]
            m.speedRef.cartesians.value.extend(wire)
        if speed_external is not None:
            _finite_out(speed_external, "speedRef.externalJoints")
            m.speedRef.externalJoints.joints.extend(self._ext_to_wire(speed_external))
        out: bytes = m.SerializeToString()
        return out

    def encode_path_corr(self, seqno: int, tm_ms: int, p_m: Vec3, age_ms: int) -> bytes:
        """An ``EgmSensorPathCorr`` (``mtype = PATH_CORRECTION``): a position offset, mm."""
        _finite_out(p_m, "pathCorr.pos")
        m = self._path
        m.Clear()
        m.header.seqno = seqno % UINT32
        m.header.tm = tm_ms % UINT32
        m.header.mtype = schema.MSGTYPE_PATH_CORRECTION
        m.pathCorr.pos.x, m.pathCorr.pos.y, m.pathCorr.pos.z = (v * 1e3 for v in p_m)
        m.pathCorr.age = max(0, int(age_ms)) % UINT32
        out: bytes = m.SerializeToString()
        return out

    def _parse(self, m: Any, data: bytes, what: str) -> None:
        """Size, parse, required fields and a header seqno: the checks every message shares."""
        n = len(data)
        if n == 0:
            raise DecodeError("empty datagram")
        if n > self.max_datagram_bytes:
            raise DecodeError(f"datagram of {n} bytes exceeds {self.max_datagram_bytes}")
        try:
            m.ParseFromString(data)
        except ProtobufDecodeError as exc:
            raise DecodeError(f"not an {what} ({n} bytes): {exc}") from exc
        _missing_required(m)
        if not m.HasField("header") or not m.header.HasField("seqno"):
            raise DecodeError(f"{what} without header.seqno")

    def decode_sensor(self, data: bytes) -> SensorDatagram:
        """Parse and validate one ``EgmSensor`` (what a robot controller receives)."""
        m = self._sensor
        self._parse(m, data, "EgmSensor")
        planned = self._axes(m.planned, "planned") if m.HasField("planned") else None
        sj = se = sc = None
        if m.HasField("speedRef"):
            sr = m.speedRef
            if sr.HasField("joints"):
                sj_deg = _values(sr.joints.joints, "speedRef.joints", MAX_SPEED_DEG_S)
                sj = tuple(v * _DEG for v in sj_deg)
            if sr.HasField("externalJoints"):
                se = self._ext_speed_from_wire(sr.externalJoints.joints, "speedRef.externalJoints")
            if sr.HasField("cartesians"):
                c = _values(sr.cartesians.value, "speedRef.cartesians", MAX_SPEED_MM_S)
                sc = tuple(v * 1e-3 for v in c[:3]) + tuple(v * _DEG for v in c[3:])
        dig, dnum = _rapid_data(m, "RAPIDtoRobot")
        return SensorDatagram(
            seqno=m.header.seqno,
            tm_ms=m.header.tm,
            mtype=m.header.mtype,
            planned=planned,
            speed_joints_rad_s=sj,
            speed_external=se,
            speed_cartesian=sc,
            rapid_dig=dig,
            rapid_dnum=dnum,
            size_bytes=len(data),
        )

    def decode_path_corr(self, data: bytes) -> PathCorrDatagram:
        m = self._path
        self._parse(m, data, "EgmSensorPathCorr")
        if not m.HasField("pathCorr"):
            raise DecodeError("EgmSensorPathCorr without pathCorr")
        p = _values((m.pathCorr.pos.x, m.pathCorr.pos.y, m.pathCorr.pos.z), "pos", MAX_LINEAR_MM)
        return PathCorrDatagram(
            m.header.seqno, m.header.tm, (p[0] * 1e-3, p[1] * 1e-3, p[2] * 1e-3), m.pathCorr.age
        )
