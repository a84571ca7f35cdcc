"""Record every bus message of the cell into MCAP (Foxglove opens it), crash-safe to a period.

Layout of a recording (``<dir>/<YYYYmmdd-HHMMSS>-<label>/recording.mcap``):

* one channel per (key expression, message type): topic = the Zenoh key,
  e.g. ``hil/lab/robot/feedback``;
* JSON message encoding, one JSON schema per message type generated from the
  dataclass fields (schema name ``hil.RobotFeedback.v2``); enums are written
  by name (``"APPROACH"``), tuples as arrays, non-finite floats as ``null``;
* ``log_time`` = arrival time at the gateway (the bus's ``rx_ns``, monotonic)
  and ``publish_time`` = the message's own ``stamp_ns`` when it has one on the
  same clock (else the arrival time), both
  shifted onto the Unix epoch by one offset fixed at the start (stored in the
  ``hil-gateway`` metadata record as ``monotonic_to_unix_ns``, so a tool can
  return to the monotonic clock of the cell);
* payloads that do not decode are kept raw (``application/octet-stream``,
  no schema) and counted.

Crash safety: chunks (zstd) are closed, flushed and fsync'ed at least every
``flush_period_s``; a writer killed with SIGKILL loses at most the open chunk.
:func:`read_recording` reads such a truncated file back (every complete chunk).

Subscription: the recorder subscribes to ``hil/<cell>/**`` only while a recording is
open (from :meth:`Recorder.prepare` or :meth:`Recorder.start` to :meth:`Recorder.stop`):
between runs Zenoh sends this process none of the cell's traffic. A run's recording
misses nothing the cell publishes in answer to the ARM: the service prepares (declares
the subscription) before it publishes the ARM, the declaration travels ahead of the
command on every link, and samples that come in before ``start`` are held for it.

Encoding: each message type's payload goes from the bus bytes to the JSON text by an
encoder generated once per type (:func:`encode_payload`: struct unpacks into a dict
literal, serialised by pydantic-core in Rust, where formatting the floats costs a fifth of
Python's), byte for byte the text :func:`to_json` writes for the decoded message (tested
on every type): 3–12 µs a message instead of 15–40.

Threads: none of the bus. The subscription is a ring the writer thread drains itself
(``Bus.poll_raw``: no thread woken, no Python callback per sample; ``rx_ns`` is the
time of the drain, within a tick of the arrival). The writer takes every waiting sample,
encodes, writes and flushes, in batches every ``min(20 ms, flush_period_s / 4)`` while a
recording is open, asleep otherwise; its queue is bounded (a full queue drops the excess
and counts it). ``start``/``stop`` take what the ring holds (it belongs to the run that
ends), enqueue a marker and return (``stop`` then withdraws the subscription: an
undeclaration, no I/O).
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import io
import json
import logging
import math
import os
import re
import struct
import threading
import time
import types
import typing
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from pydantic_core import to_json as _to_json

from hilmsg.bus import Bus, RawPoller
from hilmsg.codec import Message, decode_any, registered_types
from hilmsg.errors import DecodeError
from hilmsg.keys import Keys

log = logging.getLogger(__name__)

RECORDING_NAME = "recording.mcap"
_TICK_S = 0.02  # the writer's period while recording: samples wait in the ring until then
METADATA_NAME = "hil-gateway"
PROFILE = ""  # no ROS profile: plain JSON channels
_PLAUSIBLE_NS = 60_000_000_000


# --- JSON encoding and schema of the bus messages ---------------------------------------------


def _kind(hint: Any) -> tuple[str, Any]:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is bool:
        return "bool", None
    if isinstance(hint, type) and issubclass(hint, enum.IntEnum):
        return "enum", hint
    if hint is int:
        return "int", None
    if hint is float:
        return "float", None
    if hint is str:
        return "str", None
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return "floats", None
        return "tuple", len(args)
    if origin in (typing.Union, types.UnionType):
        return "optfloat", None
    return "other", None


def json_schema(cls: type[Message]) -> dict[str, Any]:
    """JSON schema (draft 2020-12) of one message type, as written in the recording."""
    hints = typing.get_type_hints(cls)
    props: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        kind, extra = _kind(hints[f.name])
        if kind == "bool":
            props[f.name] = {"type": "boolean"}
        elif kind == "enum":
            props[f.name] = {"type": "string", "enum": [m.name for m in extra]}
        elif kind == "int":
            props[f.name] = {"type": "integer"}
        elif kind == "float":
            props[f.name] = {"type": ["number", "null"]}
        elif kind == "str":
            props[f.name] = {"type": "string"}
        elif kind == "floats":
            props[f.name] = {"type": "array", "items": {"type": ["number", "null"]}}
        elif kind == "tuple":
            props[f.name] = {
                "type": "array",
                "items": {"type": ["number", "null"]},
                "minItems": extra,
                "maxItems": extra,
            }
        elif kind == "optfloat":
            props[f.name] = {"type": ["number", "null"]}
        else:
            props[f.name] = {}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": cls.schema(),
        "description": (cls.__doc__ or cls.__name__).strip().splitlines()[0],
        "type": "object",
        "properties": props,
        "required": list(props),
    }


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    return value


def to_json(msg: Message) -> bytes:
    """One message as the recording's JSON (enums by name, non-finite floats as null)."""
    obj: dict[str, Any] = {}
    for f in dataclasses.fields(msg):  # type: ignore[arg-type]
        v = getattr(msg, f.name)
        obj[f.name] = v.name if isinstance(v, enum.Enum) else v
    text = json.dumps(obj, separators=(",", ":"))
    if "NaN" in text or "Infinity" in text:  # rare: only then pay for the walk
        text = json.dumps(_finite(obj), separators=(",", ":"))
    return text.encode()


# --- compiled: bus bytes straight to the recording's JSON, per message type ------------------

_U16 = struct.Struct("<H")
_HEADER = struct.Struct("<BHB")
_CODES = {"bool": "?", "enum": "B", "int": "q", "float": "d", "optfloat": "?d"}
_MAGIC = 0x48


@dataclass(frozen=True)
class _Compiled:
    """One message type's compiled encoder: bus payload → (JSON, stamp_ns, seq).

    ``encode`` raises on anything the codec would refuse (the caller then lets the codec
    decide, and the payload is kept raw, as before)."""

    cls: type[Message]
    encode: Callable[[bytes], tuple[bytes, int | None, int]]


def _field_kinds(cls: type[Message]) -> list[tuple[str, str, Any]] | None:
    """``(name, kind, extra)`` per field in order, the codec's rules (``hilmsg/codec.py``);
    None for a field this compiler does not know (the general path then does it)."""
    hints = typing.get_type_hints(cls)
    out: list[tuple[str, str, Any]] = []
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        hint = hints[f.name]
        origin, args = typing.get_origin(hint), typing.get_args(hint)
        if hint is bool:
            out.append((f.name, "bool", None))
        elif isinstance(hint, type) and issubclass(hint, enum.IntEnum):
            out.append((f.name, "enum", hint))
        elif hint is int:
            out.append((f.name, "int", None))
        elif hint is float:
            out.append((f.name, "float", None))
        elif hint is str:
            out.append((f.name, "str", None))
        elif origin is tuple and len(args) == 2 and args[1] is Ellipsis and args[0] is float:
            out.append((f.name, "floats", None))
        elif origin is tuple and args and all(a is float for a in args):
            out.append((f.name, "tuple", len(args)))
        elif origin in (typing.Union, types.UnionType) and set(args) == {float, type(None)}:
            out.append((f.name, "optfloat", None))
        else:
            return None
    return out


def _compile(cls: type[Message]) -> _Compiled | None:
    """Generate the encoder of ``cls`` (Python source, compiled once): the payload unpacked
    a struct at a time (the codec's layout: runs of fixed-size fields, then each string or
    float list with its uint16 count), checked as the codec checks it, put in a dict literal
    (enums by name, tuples as they are) and serialised by :func:`_json_text`. None: the
    general path serves ``cls``."""
    kinds = _field_kinds(cls)
    if kinds is None or getattr(cls, "__post_init__", None) is not None:
        return None  # a type that validates itself: decode it (general path)
    env: dict[str, Any] = {
        "_U16": _U16.unpack_from,
        "_unpack": struct.unpack_from,
        "_DecodeError": DecodeError,
        "_json": _json_text,
        "_unsafe": _unsafe_strings,
        "_Unsafe": _Unsafe,
    }
    lines = ["def encode(data):", "    off = 4"]
    items: list[str] = []  # the dict literal's entries, in field order
    run: list[tuple[str, str, Any]] = []
    ints: dict[str, str] = {}  # int fields: where their values are (stamp_ns, seq)
    n_seg = 0

    def flush_run() -> None:
        nonlocal n_seg
        if not run:
            return
        fmt = "<"
        for _name, kind, extra in run:
            fmt += "d" * extra if kind == "tuple" else _CODES[kind]
        st = struct.Struct(fmt)
        v = f"v{n_seg}"
        env[f"_S{n_seg}"] = st.unpack_from
        lines.append(f"    {v} = _S{n_seg}(data, off)")
        lines.append(f"    off += {st.size}")
        i = 0
        for name, kind, extra in run:
            key = repr(name)
            if kind == "enum":
                table = f"_E_{name}"
                env[table] = {m.value: m.name for m in extra}
                items.append(f"{key}: {table}[{v}[{i}]]")  # KeyError: not a member
                i += 1
            elif kind in ("bool", "int", "float"):
                items.append(f"{key}: {v}[{i}]")
                if kind == "int":
                    ints[name] = f"{v}[{i}]"
                i += 1
            elif kind == "optfloat":
                items.append(f"{key}: {v}[{i + 1}] if {v}[{i}] else None")
                i += 2
            else:  # tuple of fixed length
                items.append(f"{key}: {v}[{i}:{i + extra}]")
                i += extra
        run.clear()
        n_seg += 1

    for name, kind, extra in kinds:
        if kind in ("str", "floats"):
            flush_run()
            lines.append("    (n,) = _U16(data, off)")
            lines.append("    off += 2")
            if kind == "str":
                lines.append("    raw = data[off : off + n]")
                lines.append("    if len(raw) != n:")
                lines.append("        raise _DecodeError('truncated string')")
                lines.append(f"    s_{name} = raw.decode('utf-8')")
                lines.append("    off += n")
                items.append(f"{name!r}: s_{name}")
            else:
                lines.append(f"    f_{name} = _unpack(f'<{{n}}d', data, off)")
                lines.append("    off += 8 * n")
                items.append(f"{name!r}: f_{name}")
        else:
            run.append((name, kind, extra))
    flush_run()
    lines.append("    if off != len(data):")
    lines.append("        raise _DecodeError('trailing bytes')")
    strings = [f"s_{name}" for name, kind, _ in kinds if kind == "str"]
    if strings:  # the number spellings are mended by pattern: no string may look like one
        lines.append(f"    if _unsafe(({', '.join(strings)},)):")
        lines.append("        raise _Unsafe")
    lines.append(f"    text = _json({{{', '.join(items)}}})")
    lines.append(f"    return text, {ints.get('stamp_ns', 'None')}, {ints.get('seq', '0')}")
    code = "\n".join(lines)
    exec(compile(code, f"<recorder json encoder of {cls.__name__}>", "exec"), env)
    return _Compiled(cls, env["encode"])


# Python's float repr, which json.dumps writes, and Rust's shortest repr (pydantic-core)
# are the same digits; they differ in two spellings, put back here: below 1e-4 Python
# writes an exponent (1.2e-05, where Rust writes 0.000012), and always two exponent digits
# (1e-07, where Rust writes 1e-7).
_SMALL_POSITIONAL = re.compile(rb"(?<![0-9.])(-?0\.0000[0-9]+)")
_SHORT_EXPONENT = re.compile(rb"e-([0-9])(?![0-9])")


class _Unsafe(Exception):
    """A string of the message could be taken for a number by the spelling repairs."""


_ESCAPE = json.encoder.encode_basestring_ascii  # json.dumps's text of a str


def _unsafe_strings(strings: tuple[str, ...]) -> bool:
    return any("0.0000" in t or "e-" in t for t in map(_ESCAPE, strings))


def _repr_small(m: re.Match[bytes]) -> bytes:
    return repr(float(m.group(1))).encode()


def _json_text(obj: dict[str, Any]) -> bytes:
    """``obj`` as :func:`to_json` writes it (compact, ASCII, non-finite floats as null),
    serialised in Rust: float formatting is most of the cost, ~5× cheaper there."""
    text = _to_json(obj, ensure_ascii=True, inf_nan_mode="null")
    if b"0.0000" in text:
        text = _SMALL_POSITIONAL.sub(_repr_small, text)
    if b"e-" in text:
        text = _SHORT_EXPONENT.sub(rb"e-0\1", text)
    return text


_COMPILED: dict[int, _Compiled | None] = {}


def _compiled(type_id: int) -> _Compiled | None:
    got = _COMPILED.get(type_id, False)
    if got is False:
        cls = registered_types().get(type_id)
        got = _COMPILED[type_id] = None if cls is None else _compile(cls)
    return got  # type: ignore[return-value]


def encode_payload(payload: bytes) -> tuple[type[Message], bytes, int | None, int]:
    """A bus payload as the recording writes it: ``(type, JSON, stamp_ns, seq)``, the JSON
    that :func:`to_json` writes for ``decode_any(payload)``. Raises what ``decode_any``
    raises for a payload that is not a valid message (``DecodeError``, ``ValueError``,
    ``TypeError``)."""
    if len(payload) >= 4:
        magic, type_id, version = _HEADER.unpack_from(payload)
        fast = _compiled(type_id) if magic == _MAGIC else None
        if fast is not None and version == fast.cls.VERSION:
            try:
                text, stamp, seq = fast.encode(payload)
            except (struct.error, KeyError, UnicodeDecodeError, DecodeError, ValueError, _Unsafe):
                pass  # the general path: the codec decides (and words) a refusal
            else:
                return fast.cls, text, stamp, seq
    msg = decode_any(payload)
    stamp = getattr(msg, "stamp_ns", None)
    seq = getattr(msg, "seq", 0)
    return (
        type(msg),
        to_json(msg),
        stamp if isinstance(stamp, int) else None,
        seq if isinstance(seq, int) else 0,
    )


# --- the recorder ------------------------------------------------------------------------------


@dataclass(frozen=True)
class RecorderStats:
    recording: Path | None  # the MCAP file open now
    messages: int  # written since the recorder was created
    raw_messages: int  # of which could not be decoded (kept raw)
    dropped: int  # refused because the queue was full
    queue_depth: int
    flushes: int
    errors: int
    last_error: str


@dataclass(frozen=True)
class _Start:
    path: Path
    label: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class _Stop:
    pass


@dataclass(frozen=True)
class _Close:
    pass


def _slug(label: str) -> str:
    s = re.sub(r"[^A-Za-z0-9._-]+", "-", label).strip("-.")
    return s[:60] or "run"


_CHUNK_SIZE = 4 << 20
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # MCAP Message record: opcode, length, then fields
_MESSAGE_FIELDS = 22  # channel id, sequence, log time, publish time


class _FastMessages:
    """``Writer.add_message`` of mcap 1.x, the same bytes at a third of the cost: one packed
    header and one write per message into the open chunk, with the same bookkeeping (chunk
    message index and times, the file's statistics) in the writer's own objects. Built only
    on a writer whose internals are the ones this knows (:meth:`of`), else the caller keeps
    ``Writer.add_message``. Tested byte for byte against it."""

    def __init__(self, writer: Any, chunk_size: int) -> None:
        self._chunk = writer._Writer__chunk_builder
        self._stats = writer._Writer__statistics
        self._finalize = writer._Writer__maybe_finalize_chunk
        self._chunk_size = chunk_size
        from mcap.records import MessageIndex

        self._index_cls = MessageIndex

    @classmethod
    def of(cls, writer: Any, chunk_size: int) -> _FastMessages | None:
        try:
            fast = cls(writer, chunk_size)
            chunk, stats = fast._chunk, fast._stats
            ok = (
                chunk is not None
                and isinstance(chunk.record_writer._buffer, io.BytesIO)
                and isinstance(chunk.message_indices, dict)
                and isinstance(chunk.num_messages, int)
                and isinstance(stats.channel_message_counts, dict)
                and isinstance(stats.message_count, int)
                and writer._Writer__chunk_size == chunk_size
            )
        except AttributeError:
            return None
        return fast if ok else None

    def add(self, channel_id: int, log_time: int, data: bytes, publish: int, seq: int) -> None:
        chunk = self._chunk
        stats = self._stats
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        stats.message_end_time = max(stats.message_end_time, log_time)
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        chunk.message_end_time = max(chunk.message_end_time, log_time)
        buf = chunk.record_writer._buffer  # replaced by the chunk's reset: look it up each time
        index = chunk.message_indices.get(channel_id)
        if index is None:
            index = chunk.message_indices[channel_id] = self._index_cls(
                channel_id=channel_id, records=[]
            )
        index.records.append((log_time, buf.tell()))
        chunk.num_messages += 1
        buf.write(
            _MESSAGE_HEAD.pack(5, _MESSAGE_FIELDS + len(data), channel_id, seq, log_time, publish)
        )
        buf.write(data)
        if buf.tell() > self._chunk_size:
            self._finalize()


ZSTD_LEVEL = 1  # a flight's chunks: level 1 compresses them smaller than mcap's 3, in 45% the time


class _Zstd:
    """What ``mcap.writer`` uses of ``zstandard`` (``compress``) at :data:`ZSTD_LEVEL`, a
    compressor per thread (a ``ZstdCompressor`` is not thread-safe). mcap calls
    ``zstandard.compress(chunk)`` at level 3 and builds a compressor for each chunk; this
    stands in for the module in ``mcap.writer`` (every MCAP this process writes: zstd as
    before, readable by any reader). Anything else is the real module's."""

    def __init__(self, real: Any) -> None:
        self._real = real
        self._local = threading.local()

    def compress(self, data: bytes) -> bytes:
        c = getattr(self._local, "c", None)
        if c is None:
            c = self._local.c = self._real.ZstdCompressor(level=ZSTD_LEVEL)
        out: bytes = c.compress(data)
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


def _use_zstd_level() -> None:
    import mcap.writer

    real = mcap.writer.zstandard  # type: ignore[attr-defined]
    if real is not None and not isinstance(real, _Zstd):
        mcap.writer.zstandard = _Zstd(real)  # type: ignore[attr-defined,assignment]


class _File:
    """One open MCAP recording (writer thread only)."""

    def __init__(self, path: Path, label: str, metadata: dict[str, str], offset_ns: int) -> None:
        from mcap.writer import CompressionType, Writer

        _use_zstd_level()
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.offset_ns = offset_ns
        self.stream: IO[bytes] = open(path, "wb")  # noqa: SIM115
        self.writer = Writer(self.stream, compression=CompressionType.ZSTD, chunk_size=_CHUNK_SIZE)
        self.writer.start(profile=PROFILE, library="hil-gateway recorder")
        meta = {"label": label, "monotonic_to_unix_ns": str(offset_ns), **metadata}
        self.writer.add_metadata(METADATA_NAME, meta)
        self.schemas: dict[type[Message], int] = {}
        self.channels: dict[tuple[str, int], int] = {}
        self.dirty = False
        self._fast = _FastMessages.of(self.writer, _CHUNK_SIZE)
        self.flush_now()

    def channel(self, key: str, cls: type[Message] | None) -> int:
        ident = (key, cls.TYPE_ID if cls is not None else -1)
        ch = self.channels.get(ident)
        if ch is not None:
            return ch
        if cls is None:
            ch = self.writer.register_channel(key, "application/octet-stream", 0)
        else:
            sid = self.schemas.get(cls)
            if sid is None:
                data = json.dumps(json_schema(cls)).encode()
                sid = self.schemas[cls] = self.writer.register_schema(
                    cls.schema(), "jsonschema", data
                )
            ch = self.writer.register_channel(key, "json", sid, {"hil_type": cls.__name__})
        self.channels[ident] = ch
        return ch

    def write(self, key: str, payload: bytes, rx_ns: int) -> bool:
        """Write one bus sample; False when it had to be kept raw."""
        return self.write_many([(key, payload, rx_ns)]) == 0

    def write_many(self, samples: list[tuple[str, bytes, int]]) -> int:
        """Write bus samples in order; returns how many had to be kept raw."""
        offset = self.offset_ns
        add = self._fast.add if self._fast is not None else self.writer.add_message
        channel = self.channel
        channels = self.channels
        raw = 0
        for key, payload, rx_ns in samples:
            log_time = rx_ns + offset
            try:
                cls, text, stamp, seq = encode_payload(payload)
            except (DecodeError, ValueError, TypeError):
                add(channel(key, None), log_time, payload, log_time, 0)
                raw += 1
                continue
            # The sender's stamp when it is on this host's monotonic clock (within a minute of
            # the arrival); otherwise (another clock, a bug) the arrival time stands in for it.
            if stamp is not None and abs(stamp - rx_ns) < _PLAUSIBLE_NS:
                publish = stamp + offset
                publish = max(publish, 0)
            else:
                publish = log_time
            ch = channels.get((key, cls.TYPE_ID))
            if ch is None:
                ch = channel(key, cls)
            add(ch, log_time, text, publish, seq & 0xFFFFFFFF)
        if samples:
            self.dirty = True
        return raw

    def flush_now(self) -> None:
        self.writer.flush()  # type: ignore[no-untyped-call]  # closes the chunk, flushes
        os.fsync(self.stream.fileno())
        self.dirty = False

    def finish(self) -> None:
        try:
            self.writer.finish()  # type: ignore[no-untyped-call]
            self.stream.flush()
            os.fsync(self.stream.fileno())
        finally:
            self.stream.close()


class Recorder:
    """Records ``hil/<cell>/**`` into one MCAP file per run. See the module doc.

    The cell's traffic reaches this process only while a recording is open (or about to
    be: :meth:`prepare`): the subscription is declared by :meth:`prepare` / :meth:`start`
    and withdrawn by :meth:`stop`, so Zenoh stops sending those samples here at all.

    ``on_closed(run_dir)`` runs on the writer thread after a recording is
    finished (e.g. to hand the report to another thread); it must not block long.
    """

    def __init__(
        self,
        bus: Bus,
        keys: Keys,
        directory: Path,
        *,
        flush_period_s: float = 0.5,
        queue_size: int = 100_000,
        metadata: dict[str, str] | None = None,
        on_closed: Callable[[Path], None] | None = None,
        mono_clock: Callable[[], int] = time.monotonic_ns,
        wall_clock: Callable[[], int] = time.time_ns,
    ) -> None:
        if not 0.0 < flush_period_s <= 10.0:
            raise ValueError(f"flush_period_s {flush_period_s!r} must be in (0, 10] s")
        self._bus = bus
        self.keys = keys
        self.directory = Path(directory)
        self.flush_period_s = flush_period_s
        self._metadata = {"cell": keys.cell, **(metadata or {})}
        self._on_closed = on_closed
        self._mono = mono_clock
        self._wall = wall_clock
        # Samples and the start/stop/close markers, in arrival order (append and popleft are
        # atomic: the bus thread appends, the writer takes). Bounded by ``queue_size``.
        self._queue: deque[tuple[str, bytes, int] | _Start | _Stop | _Close] = deque()
        self._queue_size = queue_size
        self._ring_size = 65536  # samples waiting for the writer's next tick (~40 s of a flight)
        self._wake = threading.Event()  # a marker was queued: the writer acts at once
        self._active = False
        self._current: Path | None = None
        self._lock = threading.Lock()
        self._sub_lock = threading.Lock()  # declaring / withdrawing the subscription
        self._sub: RawPoller | None = None
        self._thread: threading.Thread | None = None
        self._attached = False
        self.messages = 0
        self.raw_messages = 0
        self.dropped = 0
        self.flushes = 0
        self.errors = 0
        self.last_error = ""
        self._open: _File | None = None

    # --- lifecycle -------------------------------------------------------------------------

    def attach(self) -> None:
        """Start the writer thread (it sleeps until a recording starts). Idempotent."""
        with self._lock:
            if self._attached:
                return
            self._attached = True
        self._thread = threading.Thread(target=self._run, name="hil-recorder", daemon=True)
        self._thread.start()

    def prepare(self) -> None:
        """Subscribe to every key of the cell now, ahead of :meth:`start` (idempotent).

        Zenoh sends a peer's samples here once the subscription's declaration has reached
        that peer; the declaration leaves on each link ahead of anything this process
        publishes after it. So a command published after ``prepare`` (the ARM) reaches
        every peer behind the declaration, and whatever they publish in answer is recorded.
        """
        with self._sub_lock:
            if self._sub is None:
                # The samples wait in the subscription's ring until the writer takes them
                # (:meth:`_pull`), those before the start included: they are the run's.
                sub = self._bus.poll_raw(self.keys.everything, self._ring_size)
                with self._lock:
                    self._sub = sub

    def _release(self) -> None:
        """Withdraw the subscription unless a recording is open."""
        with self._sub_lock:
            with self._lock:
                if self._active or self._sub is None:
                    return
                sub, self._sub = self._sub, None
            sub.close()

    def start(self, label: str = "run", path: Path | None = None) -> Path:
        """Begin a recording (closing any open one); returns its run folder.

        ``path`` names the MCAP file for a whole-session recording; by default
        it is ``<directory>/<timestamp>-<label>/recording.mcap``.
        """
        self.attach()
        self.prepare()
        if path is None:
            stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(self._wall() / 1e9))
            run_dir = self.directory / f"{stamp}-{_slug(label)}"
            n = 1
            while run_dir.exists():
                n += 1
                run_dir = self.directory / f"{stamp}-{_slug(label)}-{n}"
            run_dir.mkdir(parents=True)
            path = run_dir / RECORDING_NAME
        meta = {**self._metadata, "started_unix_ns": str(self._wall())}
        with self._lock:
            if self._active:
                self._pull_locked()  # what came in so far belongs to the run that ends here
            # What came in since prepare() is pulled after this marker: into this run.
            self._queue.append(_Start(Path(path), label, meta))
            self._active = True
            self._current = Path(path)
        self._wake.set()
        return Path(path).parent

    def stop(self) -> Path | None:
        """End the open recording (written out by the writer thread); its run folder or None.

        The subscription is withdrawn (also after a :meth:`prepare` that no start followed)."""
        with self._lock:
            if not self._active:
                current = None
            else:
                # Every sample received until now goes into the run (withdrawing the
                # subscription below discards what its ring still holds).
                self._pull_locked()
                self._active = False
                current, self._current = self._current, None
                self._queue.append(_Stop())
        if current is not None:
            self._wake.set()
        self._release()
        return current.parent if current is not None else None

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop, write everything queued, join the writer. Idempotent."""
        self.stop()
        t = self._thread
        if t is not None and t.is_alive():
            self._queue.append(_Close())
            self._wake.set()
            t.join(timeout_s)

    @property
    def recording(self) -> bool:
        return self._active

    @property
    def subscribed(self) -> bool:
        """The cell's traffic is coming here (a recording open or prepared)."""
        return self._sub is not None

    def stats(self) -> RecorderStats:
        return RecorderStats(
            recording=self._current,
            messages=self.messages,
            raw_messages=self.raw_messages,
            dropped=self.dropped,
            queue_depth=len(self._queue),
            flushes=self.flushes,
            errors=self.errors,
            last_error=self.last_error,
        )

    # --- taking the samples -----------------------------------------------------------------

    def _pull_locked(self) -> None:
        """Move every sample waiting in the subscription's ring to the queue (``_lock`` held,
        a recording open: before it opens they wait in the ring for it). A full queue drops
        the excess and counts it."""
        sub = self._sub
        if sub is None or not self._active:
            return
        got = sub.drain(self._mono())
        if not got:
            return
        room = self._queue_size - len(self._queue)
        if len(got) > room:
            self.dropped += len(got) - max(room, 0)
            got = got[: max(room, 0)]
        self._queue.extend(got)

    def _pull(self) -> None:
        with self._lock:
            self._pull_locked()

    # --- writer thread ---------------------------------------------------------------------

    def _fail(self, what: str, exc: BaseException) -> None:
        self.errors += 1
        self.last_error = f"{what}: {exc}"
        log.error("recorder: %s: %s", what, exc)

    def _close_open(self) -> None:
        f, self._open = self._open, None
        if f is None:
            return
        try:
            f.finish()
        except Exception as exc:
            self._fail(f"closing {f.path}", exc)
        if self._on_closed is not None:
            try:
                self._on_closed(f.path.parent)
            except Exception as exc:
                self._fail("on_closed callback", exc)

    def _write(self, batch: list[tuple[str, bytes, int]]) -> None:
        f = self._open
        if f is None or not batch:
            return
        try:
            self.raw_messages += f.write_many(batch)
            self.messages += len(batch)
        except Exception as exc:
            self._fail("write", exc)

    def _run(self) -> None:
        """Batches: asleep without a recording (until a marker wakes it), otherwise awake
        every ``min(20 ms, flush_period_s / 4)`` to take what came in (the ring's samples,
        stamped then: ``rx_ns`` within a tick of the arrival), write it and flush on time."""
        period_ns = int(self.flush_period_s * 1e9)
        tick = min(_TICK_S, self.flush_period_s / 4)
        last_flush = self._mono()
        q = self._queue
        while True:
            self._wake.wait(tick if self._open is not None else None)
            self._wake.clear()
            self._pull()
            while q:
                batch: list[tuple[str, bytes, int]] = []
                item = q.popleft()
                while isinstance(item, tuple):
                    batch.append(item)
                    if not q:
                        break
                    item = q.popleft()
                self._write(batch)
                if isinstance(item, tuple):
                    pass
                elif isinstance(item, _Start):
                    self._close_open()
                    try:
                        self._open = _File(
                            item.path, item.label, item.metadata, self._wall() - self._mono()
                        )
                        last_flush = self._mono()
                    except Exception as exc:
                        self._fail(f"opening {item.path}", exc)
                elif isinstance(item, _Stop):
                    self._close_open()
                elif isinstance(item, _Close):
                    self._close_open()
                    return
                f = self._open
                if f is not None and f.dirty and self._mono() - last_flush >= period_ns:
                    self._flush(f)
                    last_flush = self._mono()
            f = self._open
            now = self._mono()
            if f is not None and f.dirty and now - last_flush >= period_ns:
                self._flush(f)
                last_flush = now

    def _flush(self, f: _File) -> None:
        try:
            f.flush_now()
            self.flushes += 1
        except Exception as exc:
            self._fail("flush", exc)


# --- reading back ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    topic: str
    schema: str  # e.g. hil.LoopState.v1 ("" for raw payloads)
    log_time_ns: int  # Unix epoch, see the module doc
    publish_time_ns: int
    data: Any  # the decoded JSON object, or raw bytes


def read_recording(path: Path | str) -> Iterator[RecordedMessage]:
    """Every message of a recording, in file order; a truncated tail (crash) ends the iteration."""
    from mcap.records import Channel, Schema
    from mcap.records import Message as McapMessage
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as stream:
        records = StreamReader(stream, skip_magic=False, emit_chunks=False).records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                return
            except Exception as exc:  # truncated or corrupt tail: what came before stands
                log.debug("recording %s ends early: %r", path, exc)
                return
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, McapMessage):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                schema = schemas.get(ch.schema_id)
                data: Any = rec.data
                if ch.message_encoding == "json":
                    with contextlib.suppress(ValueError):
                        data = json.loads(rec.data)
                yield RecordedMessage(
                    topic=ch.topic,
                    schema=schema.name if schema is not None else "",
                    log_time_ns=rec.log_time,
                    publish_time_ns=rec.publish_time,
                    data=data,
                )


def recording_metadata(path: Path | str) -> dict[str, str]:
    """The ``hil-gateway`` metadata record of a recording (empty if absent)."""
    from mcap.records import Metadata
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as stream:
        records = StreamReader(stream, skip_magic=False, emit_chunks=True).records
        while True:
            try:
                rec = next(records)
            except Exception:
                return {}
            if isinstance(rec, Metadata) and rec.name == METADATA_NAME:
                return dict(rec.metadata)
