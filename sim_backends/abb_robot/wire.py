"""The emulated controller's EGM messages, written and read directly (same bytes, less CPU).

:class:`RobotEncoder` writes the ``EgmRobot`` of a :class:`~drivers.abb_egm.codec.RobotDatagram`
byte for byte as :meth:`EgmCodec.encode_robot` does through protobuf (proto2: fields in
number order, every set field written even at its default, repeated doubles unpacked),
with ``struct`` instead of protobuf's message objects: ~4× cheaper, 250 times a second.

:class:`SensorDecoder` reads the ``EgmSensor`` a sensor sends. The reply of a joint-mode
sensor that streams six joints, one external axis and their speeds (what this project's
driver sends, ``EgmCodec._joints_body_fast``) has a fixed layout after its header: it is
unpacked in one ``struct`` call and checked exactly as :meth:`EgmCodec.decode_sensor`
checks it, and a body that repeats the previous one (a robot at rest) is not unpacked
again. Anything else (another layout, a value out of range, a truncated or foreign
datagram) goes to :meth:`EgmCodec.decode_sensor`, which decides and words the error.

Both are tested against the codec on the emulator's own datagrams and on random ones
(``tests/sim_backends/abb_robot/test_wire.py``).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

from drivers.abb_egm import schema
from drivers.abb_egm.codec import (
    MAX_LINEAR_MM,
    MAX_ROTARY_DEG,
    MAX_SPEED_DEG_S,
    MAX_SPEED_MM_S,
    MAX_VALUES,
    Axes,
    EgmCodec,
    Pose,
    RobotDatagram,
    SensorDatagram,
)
from drivers.abb_egm.schema import Profile

_DEG = math.pi / 180.0
_RAD = 180.0 / math.pi
UINT32 = 2**32
_D = struct.Struct("<d")
_XYZ = struct.Struct("<BdBdBd")
_WXYZ = struct.Struct("<BdBdBdBd")
_DOUBLES = {n: struct.Struct("<" + "Bd" * n) for n in range(MAX_VALUES + 1)}


_SMALL = [bytes((n,)) for n in range(0x80)]


def _varint(n: int) -> bytes:
    if n < 0x80:
        return _SMALL[n]
    if n < 0x4000:
        return bytes(((n & 0x7F) | 0x80, n >> 7))
    if n < 0x200000:
        return bytes(((n & 0x7F) | 0x80, ((n >> 7) & 0x7F) | 0x80, n >> 14))
    if n < 0x10000000:
        return bytes(
            ((n & 0x7F) | 0x80, ((n >> 7) & 0x7F) | 0x80, ((n >> 14) & 0x7F) | 0x80, n >> 21)
        )
    if n < 0x800000000:  # a second count, a nanosecond count
        return bytes(
            (
                (n & 0x7F) | 0x80,
                ((n >> 7) & 0x7F) | 0x80,
                ((n >> 14) & 0x7F) | 0x80,
                ((n >> 21) & 0x7F) | 0x80,
                n >> 28,
            )
        )
    out = bytearray()
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def _ld(tag: int, payload: bytes) -> bytes:
    """A length-delimited field (``tag`` a one-byte key)."""
    return bytes((tag,)) + _varint(len(payload)) + payload


def _repeated(values: Sequence[float]) -> bytes:
    """The body of an ``EgmJoints``-like message: field 1, unpacked doubles."""
    n = len(values)
    if n <= MAX_VALUES:
        args: list[float] = [0x09, 0.0] * n
        args[1::2] = values
        return _DOUBLES[n].pack(*args)
    return b"".join(b"\x09" + _D.pack(v) for v in values)


def _touched(axes: Axes, timestamp: bool) -> bool:
    return (
        axes.joints_rad is not None
        or axes.pose is not None
        or axes.external is not None
        or axes.clock is not None
        or (axes.timestamp is not None and timestamp)
    )


def _finite(values: Sequence[float]) -> bool:
    return not values or sum(values) * 0.0 == 0.0


class RobotEncoder:
    """``EgmRobot`` bytes of a :class:`RobotDatagram` (see the module doc)."""

    def __init__(self, codec: EgmCodec) -> None:
        self._codec = codec  # the reference, for what this does not write itself
        self._linear = tuple(codec.linear_external)
        self._last_clock: tuple[object, bytes] = (None, b"")
        self._last_stamp: tuple[object, bytes] = (None, b"")

    def _ext(self, values: Sequence[float]) -> list[float]:
        lin = self._linear
        return [v * 1e3 if i < len(lin) and lin[i] else v * _RAD for i, v in enumerate(values)]

    def _pose(self, pose: Pose) -> bytes | None:
        if not _finite(pose.p_m):
            return None
        p = pose.p_m
        out = _ld(
            0x0A, struct.pack("<BdBdBd", 0x09, p[0] * 1e3, 0x11, p[1] * 1e3, 0x19, p[2] * 1e3)
        )
        if pose.quat is not None:
            q = pose.quat
            if not _finite(q):
                return None
            out += _ld(
                0x12, struct.pack("<BdBdBdBd", 0x09, q[0], 0x11, q[1], 0x19, q[2], 0x21, q[3])
            )
        if pose.euler_rad is not None:
            e = pose.euler_rad
            if not _finite(e):
                return None
            out += _ld(
                0x1A,
                struct.pack("<BdBdBd", 0x09, e[0] * _RAD, 0x11, e[1] * _RAD, 0x19, e[2] * _RAD),
            )
        return out

    def _axes(self, axes: Axes, timestamp: bool) -> bytes | None:
        out = b""
        if axes.joints_rad is not None:
            j = axes.joints_rad
            if len(j) > MAX_VALUES or not _finite(j):
                return None
            out += _ld(0x0A, _repeated([v * _RAD for v in j]))
        if axes.pose is not None:
            pose = self._pose(axes.pose)
            if pose is None:
                return None
            out += _ld(0x12, pose)
        if axes.external is not None:
            x = axes.external
            if len(x) > MAX_VALUES or not _finite(x):
                return None
            out += _ld(0x1A, _repeated(self._ext(x)))
        if axes.clock is not None:
            out += self._clock(axes.clock)
        if axes.timestamp is not None and timestamp:
            out += self._stamp(axes.timestamp)
        return out

    # feedBack and planned carry the same clock and stamp: each is written once.
    def _clock(self, clock: tuple[int, int]) -> bytes:
        last = self._last_clock
        if last[0] == clock:
            return last[1]
        sec, usec = clock
        out = _ld(0x22, b"\x08" + _varint(sec) + b"\x10" + _varint(usec))
        self._last_clock = (clock, out)
        return out

    def _stamp(self, stamp: tuple[int, int]) -> bytes:
        last = self._last_stamp
        if last[0] == stamp:
            return last[1]
        sec, nsec = stamp
        out = _ld(0x2A, b"\x08" + _varint(sec) + b"\x10" + _varint(nsec))
        self._last_stamp = (stamp, out)
        return out

    def encode(self, dg: RobotDatagram, profile: Profile = Profile.RW_7_16) -> bytes:
        """The bytes :meth:`EgmCodec.encode_robot` writes for ``dg`` (its errors too)."""
        fields = profile.robot_fields
        ts = profile.timestamp
        head = b"\x08" + _varint(dg.seqno % UINT32) + b"\x10" + _varint(dg.tm_ms % UINT32)
        parts = [_ld(0x0A, head + b"\x18" + _varint(dg.mtype))]
        for tag, axes in ((0x12, dg.feedback), (0x1A, dg.planned)):
            if axes is not None:
                body = self._axes(axes, ts)
                if body is None:
                    return self._codec.encode_robot(dg, profile)  # raises SafetyError
                if body or _touched(axes, ts):  # protobuf writes a touched message, even empty
                    parts.append(_ld(tag, body))
        parts.append(b"\x22\x02\x08" + _varint(int(dg.motor)))
        parts.append(b"\x2a\x02\x08" + _varint(int(dg.mci)))
        if dg.convergence_met is not None:
            parts.append(b"\x30\x01" if dg.convergence_met else b"\x30\x00")
        if dg.test_signals:
            parts.append(_ld(0x3A, _repeated(dg.test_signals)))
        parts.append(b"\x42\x02\x08" + _varint(int(dg.rapid)))
        if dg.force is not None:
            if len(dg.force) > MAX_VALUES or not _finite(dg.force):
                return self._codec.encode_robot(dg, profile)  # raises SafetyError
            force = b"".join(b"\x11" + _D.pack(v) for v in dg.force)
            if profile.old_force:
                force = b"".join(b"\x09" + _D.pack(v) for v in dg.force)
            elif dg.force_active is not None:
                force = (b"\x08\x01" if dg.force_active else b"\x08\x00") + force
            parts.append(_ld(0x4A, force))
        if dg.utilization_pct is not None and "utilizationRate" in fields:
            parts.append(b"\x51" + _D.pack(dg.utilization_pct))
        if dg.move_index is not None and "moveIndex" in fields:
            parts.append(b"\x58" + _varint(dg.move_index % UINT32))
        if "CollisionInfo" in fields and (dg.collision_triggered is not None or dg.collision_quota):
            body = b""
            if dg.collision_triggered is not None:
                body = b"\x08\x01" if dg.collision_triggered else b"\x08\x00"
            body += b"".join(b"\x11" + _D.pack(v) for v in dg.collision_quota)
            parts.append(_ld(0x62, body))
        if "RAPIDfromRobot" in fields and (dg.rapid_dig is not None or dg.rapid_dnum):
            body = b""
            if dg.rapid_dig is not None:
                body = b"\x08\x01" if dg.rapid_dig else b"\x08\x00"
            body += b"".join(b"\x11" + _D.pack(v) for v in dg.rapid_dnum)
            parts.append(_ld(0x6A, body))
        if dg.torque_ref and "torqueRef" in fields:
            parts.append(_ld(0x72, _repeated(dg.torque_ref)))
        return b"".join(parts)


class JointCycleEncoder:
    """The ``EgmRobot`` of one joint-mode cycle of the emulated controller, straight from its
    state: the bytes :class:`RobotEncoder` (so the codec) writes for the datagram
    ``EmulatedRobot._datagram`` builds when no pose, audit or oversize fault is involved,
    without building that datagram. The parts that do not change from cycle to cycle (the
    force, collision, RAPID and torque fields, the state words, the clock of the second) are
    written once and kept."""

    def __init__(
        self, encoder: RobotEncoder, profile: Profile, has_track: bool, track_only: bool = False
    ) -> None:
        """``track_only``: the track's own session (feedBack/planned carry externalJoints
        alone)."""
        self._enc = encoder
        self._profile = profile
        self._has_track = has_track or track_only
        self._track_only = track_only
        fields = profile.robot_fields
        self._util = "utilizationRate" in fields
        self._move = "moveIndex" in fields
        self._ts = profile.timestamp
        # Fields 9 and 12–14 as the emulator fills them (its constant force, collision,
        # RAPID and torque values), from the general encoder.
        zero6 = (0.0,) * 6
        tail = RobotDatagram(
            0, 0, force=zero6, force_active=False, collision_triggered=False,
            collision_quota=zero6, rapid_dig=False, rapid_dnum=(), torque_ref=zero6,
        )  # fmt: skip
        ref = encoder.encode(tail, profile)
        states = encoder.encode(RobotDatagram(0, 0), profile)  # header + the three states
        assert ref.startswith(states)
        rest = ref[len(states) :]
        # rest = [9 force][12 collision][13 RAPID][14 torque]: split at field 12's key.
        force_len = 2 + rest[1]
        self._force = rest[:force_len]
        self._after_move = rest[force_len:]
        self._states: dict[tuple[int, int, int, bool | None], bytes] = {}
        self._time: tuple[int, bytes] = (-1, b"")
        n_axes = 7 if has_track else 6
        self._joints = struct.Struct("<" + "Bd" * n_axes)
        self._args: list[float] = [0x09, 0.0] * n_axes
        self._track_scale = 1e3 if encoder._linear[:1] == (True,) else _RAD

    def _states_bytes(self, motor: int, mci: int, rapid: int, conv: bool | None) -> bytes:
        key = (motor, mci, rapid, conv)
        got = self._states.get(key)
        if got is None:
            got = b"\x22\x02\x08" + _varint(motor) + b"\x2a\x02\x08" + _varint(mci)
            if conv is not None:
                got += b"\x30\x01" if conv else b"\x30\x00"
            got += b"\x42\x02\x08" + _varint(rapid)
            self._states[key] = got
        return got

    def _axes(self, q: Sequence[float], clock: bytes) -> bytes | None:
        """joints (+ the track) and the clock fields of feedBack / planned; None: not finite."""
        if sum(q) * 0.0 != 0.0:  # NaN for any NaN or ±Inf
            return None
        if self._track_only:
            body = b"\x1a\x09" + _D_KEYED.pack(0x09, q[6] * self._track_scale) + clock
            return _varint(len(body)) + body
        args = self._args
        args[1:12:2] = [
            q[0] * _RAD,
            q[1] * _RAD,
            q[2] * _RAD,
            q[3] * _RAD,
            q[4] * _RAD,
            q[5] * _RAD,
        ]
        if self._has_track:
            args[13] = q[6] * self._track_scale
            packed = self._joints.pack(*args)
            body = b"\x0a\x36" + packed[:54] + b"\x1a\x09" + packed[54:] + clock
        else:
            body = b"\x0a\x36" + self._joints.pack(*args) + clock
        return _varint(len(body)) + body  # the caller writes the key

    def encode(
        self,
        seqno: int,
        tm_ms: int,
        x: Sequence[float],
        ref: Sequence[float],
        wall_ns: int,
        motor: int,
        mci: int,
        rapid: int,
        conv: bool | None,
        utilization: float,
        move_index: int,
    ) -> bytes | None:
        """The datagram's bytes, or None when a value is not finite (the general path then
        raises the codec's SafetyError)."""
        sec = wall_ns // 1_000_000_000
        usec = (wall_ns // 1000) % 1_000_000
        clock = self._enc._clock((sec, usec))
        if self._ts:
            clock += self._enc._stamp((sec, wall_ns % 1_000_000_000))
        fb = self._axes(x, clock)
        pl = self._axes(ref, clock)
        if fb is None or pl is None:
            return None
        head = b"\x08" + _varint(seqno % UINT32) + b"\x10" + _varint(tm_ms % UINT32) + b"\x18\x02"
        parts = [
            b"\x0a", _varint(len(head)), head,
            b"\x12", fb, b"\x1a", pl,
            self._states_bytes(motor, mci, rapid, conv),
            self._force,
        ]  # fmt: skip
        if self._util:
            parts.append(b"\x51" + _D.pack(utilization))
        if self._move:
            parts.append(b"\x58" + _varint(move_index % UINT32))
        parts.append(self._after_move)
        return b"".join(parts)


_D_KEYED = struct.Struct("<Bd")

# The body of the sensor reply SensorDecoder reads itself: planned {joints ×6, external ×1},
# speedRef {joints ×6, external ×1}, doubles unpacked (the driver's _FULL_BODY layout).
_BODY = struct.Struct("<BBBB" + "Bd" * 6 + "BBBd" + "BBBB" + "Bd" * 6 + "BBBd")
_BODY_KEYS = (
    0x12, 67, 0x0A, 54, *([0x09] * 6), 0x1A, 9, 0x09,
    0x1A, 67, 0x0A, 54, *([0x09] * 6), 0x1A, 9, 0x09,
)  # fmt: skip
_KEY_AT = (0, 1, 2, 3, 4, 6, 8, 10, 12, 14, 16, 17, 18, 20, 21, 22, 23, 24, 26, 28, 30, 32, 34,
           36, 37, 38)  # fmt: skip


# The track session's reply: planned {externalJoints ×1}, speedRef {externalJoints ×1}.
_TRACK_BODY = struct.Struct("<BBBBBdBBBBBd")
_TRACK_BODY_KEYS = (0x12, 11, 0x1A, 9, 0x09, 0x1A, 11, 0x1A, 9, 0x09)


def _read_varint(data: bytes, i: int) -> tuple[int, int]:
    """``(value, next index)``; raises IndexError when truncated, ValueError when too long."""
    shift = value = 0
    while True:
        b = data[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7
        if shift > 63:
            raise ValueError("varint too long")


class SensorDecoder:
    """``EgmSensor`` → :class:`SensorDatagram` (see the module doc)."""

    def __init__(self, codec: EgmCodec) -> None:
        self._codec = codec
        self._linear = tuple(codec.linear_external)
        self._fast = self._linear == (True,) and codec.max_datagram_bytes >= 256
        self._last_body = b""
        self._last: tuple[Axes, tuple[float, ...] | None, tuple[float, ...]] | None = None

    def decode(self, data: bytes) -> SensorDatagram:
        """What :meth:`EgmCodec.decode_sensor` returns for ``data`` (its errors too)."""
        if self._fast:
            got = self._decode_fast(data)
            if got is not None:
                return got
        return self._codec.decode_sensor(data)

    def _decode_fast(self, data: bytes) -> SensorDatagram | None:
        # The header: EgmHeader {1 seqno, 2 tm, 3 mtype} in that order, each once.
        if len(data) < 4 or data[0] != 0x0A or data[1] >= 0x80:
            return None
        end = 2 + data[1]
        try:
            i = 2
            values: list[int] = []
            for key in (0x08, 0x10, 0x18):
                if i >= end or data[i] != key:
                    return None
                num, i = _read_varint(data, i + 1)
                values.append(num)
        except (IndexError, ValueError):
            return None
        if i != end or values[0] >= UINT32 or values[1] >= UINT32 or values[2] > 4:
            return None
        body = data[end:]
        if body == self._last_body and self._last is not None:
            planned, sj, se = self._last
        elif len(body) == _TRACK_BODY.size:  # the track's own session: externalJoints alone
            *keys, t_mm, _k4, _n4, _k5, _n5, _k6, v_mm = _TRACK_BODY.unpack(body)
            got_keys = (*keys, _k4, _n4, _k5, _n5, _k6)
            if got_keys != _TRACK_BODY_KEYS or not (
                -MAX_LINEAR_MM <= t_mm <= MAX_LINEAR_MM
                and -MAX_SPEED_MM_S <= v_mm <= MAX_SPEED_MM_S
            ):
                return None
            planned, sj, se = Axes(None, (t_mm * 1e-3,), None), None, (v_mm * 1e-3,)
            self._last_body = body
            self._last = (planned, sj, se)
        else:
            if len(body) != _BODY.size:
                return None
            v: tuple[float, ...] = _BODY.unpack(body)
            if any(v[k] != key for k, key in zip(_KEY_AT, _BODY_KEYS, strict=True)):
                return None
            joints: tuple[float, ...] = v[5:17:2]
            track: float = v[19]
            sjw: tuple[float, ...] = v[25:37:2]
            sew: float = v[39]
            # decode_sensor's checks: finite and within the codec's bounds, per list.
            if not (
                min(joints) >= -MAX_ROTARY_DEG
                and max(joints) <= MAX_ROTARY_DEG
                and sum(joints) * 0.0 == 0.0
                and -MAX_LINEAR_MM <= track <= MAX_LINEAR_MM
                and min(sjw) >= -MAX_SPEED_DEG_S
                and max(sjw) <= MAX_SPEED_DEG_S
                and sum(sjw) * 0.0 == 0.0
                and -MAX_SPEED_MM_S <= sew <= MAX_SPEED_MM_S
            ):
                return None
            planned = Axes(tuple(x * _DEG for x in joints), (track * 1e-3,), None)
            sj = tuple(x * _DEG for x in sjw)
            se = (sew * 1e-3,)
            self._last_body = body
            self._last = (planned, sj, se)
        return SensorDatagram(
            seqno=values[0],
            tm_ms=values[1],
            mtype=values[2],
            planned=planned,
            speed_joints_rad_s=sj,
            speed_external=se,
            speed_cartesian=None,
            rapid_dig=None,
            rapid_dnum=(),
            size_bytes=len(data),
        )


__all__ = ["JointCycleEncoder", "RobotEncoder", "SensorDecoder", "schema"]
