"""Compact, versioned binary encoding of the bus messages.

Every message class is a frozen dataclass deriving from :class:`Message` with a
unique ``TYPE_ID`` and a ``VERSION``. On the bus a message is::

    magic 0x48 ('H') : uint8
    type_id          : uint16, little endian
    version          : uint8
    fields           : in declaration order, little endian

Field types and their encoding:

=============================  ==============================================
``int``                        int64
``float``                      float64
``bool``                       uint8 (0 / 1)
``IntEnum`` subclass           uint8 (values 0..255)
``tuple[float, float, ...]``   N × float64 (fixed N, from the annotation)
``tuple[float, ...]``          uint16 count + count × float64
``str``                        uint16 byte length + UTF-8 bytes
``float | None``               uint8 present flag + float64 (0.0 when absent)
=============================  ==============================================

The layout is compiled once per class into :mod:`struct` formats, and from them
into one encoding and one decoding function per class (Python source generated
from the layout, as :mod:`dataclasses` builds ``__init__``: straight-line field
access, no per-field interpretation); a message with only fixed-size fields packs
in a single ``struct.pack`` call. The interpreting ``_Layout.encode`` /
``_Layout.decode`` stay the reference the generated ones are tested against
(byte for byte, and the same errors). The schema
name and version also travel in the Zenoh encoding (``schema`` below), so a
subscriber can refuse a mismatch before decoding. Why not protobuf or JSON: a
fixed ``struct`` encodes in ~0.5 µs and decodes in ~0.3 µs against protobuf's
~1.4/1.1 µs and JSON's ~3.9/2.8 µs (``docs/runtime.md``; ``hilgw bench bus``).
"""

from __future__ import annotations

import dataclasses
import enum
import math
import struct
import types
import typing
from collections.abc import Callable
from typing import Any, ClassVar, Self, TypeVar

from hilmsg.errors import DecodeError

MAGIC = 0x48
_HEADER = struct.Struct("<BHB")
HEADER_SIZE = _HEADER.size

_REGISTRY: dict[int, type[Message]] = {}


class Message:
    """Base of every bus message. Subclasses are ``@dataclass(frozen=True, slots=True)``."""

    TYPE_ID: ClassVar[int] = 0
    VERSION: ClassVar[int] = 1
    __slots__ = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        type_id = cls.__dict__.get("TYPE_ID")
        if type_id is None:
            return
        if not 0 < type_id < 0x10000:
            raise TypeError(f"{cls.__name__}.TYPE_ID must be in 1..65535")
        other = _REGISTRY.get(type_id)
        # A slots dataclass re-creates the class: same qualified name is the same message.
        if other is not None and other.__qualname__ != cls.__qualname__:
            raise TypeError(f"TYPE_ID {type_id:#06x} used by {other.__name__} and {cls.__name__}")
        _REGISTRY[type_id] = cls

    @classmethod
    def schema(cls) -> str:
        """Schema name carried in the Zenoh encoding, e.g. ``hil.RobotJointTarget.v1``."""
        return f"hil.{cls.__name__}.v{cls.VERSION}"

    def encode(self) -> bytes:
        return _layout(type(self)).encoder(self)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview) -> Self:
        return _layout(cls).decoder(bytes(data))  # type: ignore[return-value]


M = TypeVar("M", bound=Message)


def decode_any(data: bytes) -> Message:
    """Decode a message of any registered type (used by the recorder and tools)."""
    if len(data) < HEADER_SIZE:
        raise DecodeError(f"message too short: {len(data)} bytes")
    magic, type_id, _version = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise DecodeError(f"bad magic {magic:#04x}")
    cls = _REGISTRY.get(type_id)
    if cls is None:
        raise DecodeError(f"unknown message type {type_id:#06x}")
    return cls.decode(data)


def registered_types() -> dict[int, type[Message]]:
    return dict(_REGISTRY)


# --- compiled layouts -------------------------------------------------------------------------


class _Fixed:
    """A run of consecutive fixed-size fields packed by one struct."""

    def __init__(self) -> None:
        self.fmt = "<"
        self.names: list[str] = []
        self.widths: list[int] = []  # values per field (tuple length, or 1)
        self.kinds: list[str] = []  # "scalar", "tuple", "enum", "bool", "optfloat"
        self.enums: list[type[enum.IntEnum] | None] = []

    def add(self, name: str, code: str, width: int, kind: str, enum_cls: Any = None) -> None:
        self.fmt += code
        self.names.append(name)
        self.widths.append(width)
        self.kinds.append(kind)
        self.enums.append(enum_cls)


class _Var:
    def __init__(self, name: str, kind: str) -> None:
        self.name = name
        self.kind = kind  # "floats" or "str"


_U16 = struct.Struct("<H")


class _Layout:
    def __init__(self, cls: type[Message]) -> None:
        if not hasattr(cls, "__dataclass_fields__"):
            raise TypeError(f"{cls.__name__} must be a dataclass")
        self.cls: type[Message] = cls
        self.header: bytes = _HEADER.pack(MAGIC, cls.TYPE_ID, cls.VERSION)
        hints = typing.get_type_hints(cls)
        self.segments: list[tuple[_Fixed, struct.Struct] | _Var] = []
        current: _Fixed | None = None
        fields = dataclasses.fields(cls)  # type: ignore[arg-type]
        for f in fields:
            spec = _field_spec(f.name, hints[f.name])
            if isinstance(spec, _Var):
                if current is not None:
                    self.segments.append((current, struct.Struct(current.fmt)))
                    current = None
                self.segments.append(spec)
                continue
            if current is None:
                current = _Fixed()
            code, width, kind, enum_cls = spec
            current.add(f.name, code, width, kind, enum_cls)
        if current is not None:
            self.segments.append((current, struct.Struct(current.fmt)))
        self.fast: tuple[_Fixed, struct.Struct] | None = None
        if len(self.segments) == 1 and not isinstance(self.segments[0], _Var):
            self.fast = self.segments[0]
        self.field_names = [f.name for f in fields]
        self.encoder: Callable[[Message], bytes] = self.encode
        self.decoder: Callable[[bytes], Message] = self.decode
        if all(f.init for f in fields):
            self.encoder, self.decoder = _generate(self)

    # Encoding ---------------------------------------------------------------------------
    def encode(self, msg: Message) -> bytes:
        parts = [self.header]
        for seg in self.segments:
            if isinstance(seg, _Var):
                value = getattr(msg, seg.name)
                if seg.kind == "str":
                    raw = str(value).encode("utf-8")
                    if len(raw) > 0xFFFF:
                        raw = raw[:0xFFFF]
                    parts.append(_U16.pack(len(raw)) + raw)
                else:
                    seq = tuple(float(v) for v in value)
                    if len(seq) > 0xFFFF:
                        raise ValueError(f"{seg.name}: too many values ({len(seq)})")
                    parts.append(_U16.pack(len(seq)) + struct.pack(f"<{len(seq)}d", *seq))
                continue
            fixed, st = seg
            values: list[Any] = []
            for name, width, kind in zip(fixed.names, fixed.widths, fixed.kinds, strict=True):
                v = getattr(msg, name)
                if kind == "tuple":
                    if len(v) != width:
                        raise ValueError(f"{name}: expected {width} values, got {len(v)}")
                    values.extend(v)
                elif kind == "optfloat":
                    values.append(v is not None)
                    values.append(0.0 if v is None else v)
                elif kind == "enum":
                    values.append(int(v))
                else:
                    values.append(v)
            try:
                parts.append(st.pack(*values))
            except struct.error as exc:
                raise ValueError(f"{self.cls.__name__}: cannot encode: {exc}") from exc
        return b"".join(parts)

    # Decoding ---------------------------------------------------------------------------
    def decode(self, data: bytes) -> Message:
        name = self.cls.__name__
        if len(data) < HEADER_SIZE:
            raise DecodeError(f"{name}: message too short ({len(data)} bytes)")
        magic, type_id, version = _HEADER.unpack_from(data)
        if magic != MAGIC:
            raise DecodeError(f"{name}: bad magic {magic:#04x}")
        if type_id != self.cls.TYPE_ID:
            raise DecodeError(f"{name}: type id {type_id:#06x} is not {self.cls.TYPE_ID:#06x}")
        if version != self.cls.VERSION:
            raise DecodeError(f"{name}: schema version {version}, expected {self.cls.VERSION}")
        offset = HEADER_SIZE
        kwargs: dict[str, Any] = {}
        try:
            for seg in self.segments:
                if isinstance(seg, _Var):
                    (n,) = _U16.unpack_from(data, offset)
                    offset += 2
                    if seg.kind == "str":
                        raw = data[offset : offset + n]
                        if len(raw) != n:
                            raise DecodeError(f"{name}.{seg.name}: truncated string")
                        kwargs[seg.name] = raw.decode("utf-8")
                        offset += n
                    else:
                        kwargs[seg.name] = struct.unpack_from(f"<{n}d", data, offset)
                        offset += 8 * n
                    continue
                fixed, st = seg
                values = st.unpack_from(data, offset)
                offset += st.size
                i = 0
                for fname, width, kind, enum_cls in zip(
                    fixed.names, fixed.widths, fixed.kinds, fixed.enums, strict=True
                ):
                    if kind == "tuple":
                        kwargs[fname] = tuple(values[i : i + width])
                        i += width
                    elif kind == "optfloat":
                        kwargs[fname] = values[i + 1] if values[i] else None
                        i += 2
                    elif kind == "enum":
                        assert enum_cls is not None
                        try:
                            kwargs[fname] = enum_cls(values[i])
                        except ValueError as exc:
                            raise DecodeError(f"{name}.{fname}: {exc}") from exc
                        i += 1
                    else:
                        kwargs[fname] = values[i]
                        i += 1
        except struct.error as exc:
            raise DecodeError(f"{name}: truncated ({len(data)} bytes): {exc}") from exc
        except UnicodeDecodeError as exc:
            raise DecodeError(f"{name}: bad UTF-8: {exc}") from exc
        if offset != len(data):
            raise DecodeError(f"{name}: {len(data) - offset} trailing bytes")
        result: Message = self.cls(**kwargs)
        return result


def _generate(layout: _Layout) -> tuple[Callable[[Message], bytes], Callable[[bytes], Message]]:
    """Straight-line encode and decode functions for ``layout``'s class: the same bytes and
    the same errors as :meth:`_Layout.encode` / :meth:`_Layout.decode`, ~3x faster."""
    name = layout.cls.__name__
    env: dict[str, Any] = {
        "HEADER": layout.header,
        "HEADER_SIZE": HEADER_SIZE,
        "U16": _U16,
        "struct": struct,
        "DecodeError": DecodeError,
        "cls": layout.cls,
        "check_header": _check_header,
    }
    enc = ["def encode(m):", "    parts = [HEADER]"]
    dec = [
        "def decode(data):",
        "    if data[:HEADER_SIZE] != HEADER:",
        "        check_header(cls, data)",
        "    off = HEADER_SIZE",
        "    try:",
    ]
    args: list[str] = []  # the constructor's arguments, in field order
    post: list[str] = []  # enum conversions, after the unpacking
    for k, seg in enumerate(layout.segments):
        if isinstance(seg, _Var):
            f = seg.name
            if seg.kind == "str":
                enc += [
                    f"    raw = str(m.{f}).encode('utf-8')",
                    "    if len(raw) > 0xFFFF:",
                    "        raw = raw[:0xFFFF]",
                    "    parts.append(U16.pack(len(raw)) + raw)",
                ]
                dec += [
                    "        (n,) = U16.unpack_from(data, off)",
                    "        off += 2",
                    "        raw = data[off : off + n]",
                    "        if len(raw) != n:",
                    f"            raise DecodeError({name + '.' + f + ': truncated string'!r})",
                    f"        v_{f} = raw.decode('utf-8')",
                    "        off += n",
                ]
            else:
                enc += [
                    f"    seq = tuple(float(v) for v in m.{f})",
                    "    if len(seq) > 0xFFFF:",
                    f"        raise ValueError(f'{f}: too many values ({{len(seq)}})')",
                    "    parts.append(U16.pack(len(seq)) + struct.pack(f'<{len(seq)}d', *seq))",
                ]
                dec += [
                    "        (n,) = U16.unpack_from(data, off)",
                    "        off += 2",
                    f"        v_{f} = struct.unpack_from(f'<{{n}}d', data, off)",
                    "        off += 8 * n",
                ]
            args.append(f"v_{f}")
            continue
        fixed, st = seg
        env[f"st{k}"] = st
        values: list[str] = []
        i = 0
        dec += [f"        s{k} = st{k}.unpack_from(data, off)", f"        off += {st.size}"]
        for f, width, kind, enum_cls in zip(
            fixed.names, fixed.widths, fixed.kinds, fixed.enums, strict=True
        ):
            if kind == "tuple":
                enc += [
                    f"    t_{f} = m.{f}",
                    f"    if len(t_{f}) != {width}:",
                    f"        raise ValueError("
                    f"f'{f}: expected {width} values, got {{len(t_{f})}}')",
                ]
                values.append(f"*t_{f}")
                args.append(f"s{k}[{i}:{i + width}]")
                i += width
            elif kind == "optfloat":
                values += [f"m.{f} is not None", f"0.0 if m.{f} is None else m.{f}"]
                args.append(f"(s{k}[{i + 1}] if s{k}[{i}] else None)")
                i += 2
            elif kind == "enum":
                assert enum_cls is not None
                env[f"E_{f}"] = enum_cls
                env[f"M_{f}"] = {int(e): e for e in enum_cls}  # a dict lookup, not E(value)
                values.append(f"int(m.{f})")
                post += [
                    f"    e_{f} = M_{f}.get(s{k}[{i}])",
                    f"    if e_{f} is None:",
                    "        try:",
                    f"            E_{f}(s{k}[{i}])",
                    "        except ValueError as exc:",
                    f"            raise DecodeError(f'{name}.{f}: {{exc}}') from exc",
                ]
                args.append(f"e_{f}")
                i += 1
            else:
                values.append(f"m.{f}")
                args.append(f"s{k}[{i}]")
                i += 1
        enc += [
            "    try:",
            f"        parts.append(st{k}.pack({', '.join(values)}))",
            "    except struct.error as exc:",
            f"        raise ValueError(f'{name}: cannot encode: {{exc}}') from exc",
        ]
    enc.append("    return b''.join(parts)")
    dec += [
        "    except struct.error as exc:",
        f"        raise DecodeError(f'{name}: truncated ({{len(data)}} bytes): {{exc}}') from exc",
        "    except UnicodeDecodeError as exc:",
        f"        raise DecodeError(f'{name}: bad UTF-8: {{exc}}') from exc",
        "    if off != len(data):",
        f"        raise DecodeError(f'{name}: {{len(data) - off}} trailing bytes')",
        *post,
    ]
    cls = layout.cls
    if hasattr(cls, "__slots__") and not hasattr(cls, "__post_init__"):
        # The frozen dataclass's __init__ sets each field through object.__setattr__; the
        # slots' own descriptors do the same store without the per-field lookups.
        dec.append("    o = new(cls)")
        for fname, arg in zip(layout.field_names, args, strict=True):
            env[f"set_{fname}"] = cls.__dict__[fname].__set__
            dec.append(f"    set_{fname}(o, {arg})")
        dec.append("    return o")
        env["new"] = object.__new__
    else:
        dec.append(f"    return cls({', '.join(args)})")
    exec("\n".join(enc), env)  # source built above from the class's own layout
    exec("\n".join(dec), env)
    return env["encode"], env["decode"]


def _check_header(cls: type[Message], data: bytes) -> None:
    """Raise the reference decoder's error for a header that is not ``cls``'s own."""
    name = cls.__name__
    if len(data) < HEADER_SIZE:
        raise DecodeError(f"{name}: message too short ({len(data)} bytes)")
    magic, type_id, version = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise DecodeError(f"{name}: bad magic {magic:#04x}")
    if type_id != cls.TYPE_ID:
        raise DecodeError(f"{name}: type id {type_id:#06x} is not {cls.TYPE_ID:#06x}")
    if version != cls.VERSION:
        raise DecodeError(f"{name}: schema version {version}, expected {cls.VERSION}")
    raise AssertionError("unreachable: the header matched")  # pragma: no cover


def _field_spec(name: str, hint: Any) -> tuple[str, int, str, Any] | _Var:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is bool:
        return ("?", 1, "bool", None)
    if isinstance(hint, type) and issubclass(hint, enum.IntEnum):
        return ("B", 1, "enum", hint)
    if hint is int:
        return ("q", 1, "scalar", None)
    if hint is float:
        return ("d", 1, "scalar", None)
    if hint is str:
        return _Var(name, "str")
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis and args[0] is float:
            return _Var(name, "floats")
        if args and all(a is float for a in args):
            return ("d" * len(args), len(args), "tuple", None)
    if origin in (typing.Union, types.UnionType) and set(args) == {float, type(None)}:
        return ("?d", 1, "optfloat", None)
    raise TypeError(f"field {name}: type {hint!r} has no bus encoding")


_LAYOUTS: dict[type[Message], _Layout] = {}


def _layout(cls: type[Message]) -> _Layout:
    layout = _LAYOUTS.get(cls)
    if layout is None:
        layout = _LAYOUTS[cls] = _Layout(cls)
    return layout


def all_finite(msg: Message) -> bool:
    """True when every float in the message is finite (NaN/Inf never reach a device)."""
    for f in dataclasses.fields(msg):  # type: ignore[arg-type]
        v = getattr(msg, f.name)
        if isinstance(v, float) and not math.isfinite(v):
            return False
        if isinstance(v, tuple) and any(isinstance(x, float) and not math.isfinite(x) for x in v):
            return False
    return True


Decoder = Callable[[bytes], M]
