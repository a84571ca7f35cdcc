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

Threads: the bus callback only appends to a bounded queue (never blocks the
transport's thread; a full queue drops the message and counts it); one
writer thread encodes, writes and flushes. ``start``/``stop`` only enqueue a
marker and return at once.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import json
import logging
import math
import os
import queue
import re
import threading
import time
import types
import typing
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from hilmsg.bus import Bus
from hilmsg.codec import Message, decode_any
from hilmsg.errors import DecodeError
from hilmsg.keys import Keys

log = logging.getLogger(__name__)

RECORDING_NAME = "recording.mcap"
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


class _File:
    """One open MCAP recording (writer thread only)."""

    def __init__(self, path: Path, label: str, metadata: dict[str, str], offset_ns: int) -> None:
        from mcap.writer import CompressionType, Writer

        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.offset_ns = offset_ns
        self.stream: IO[bytes] = open(path, "wb")  # noqa: SIM115
        self.writer = Writer(self.stream, compression=CompressionType.ZSTD, chunk_size=4 << 20)
        self.writer.start(profile=PROFILE, library="hil-gateway recorder")
        meta = {"label": label, "monotonic_to_unix_ns": str(offset_ns), **metadata}
        self.writer.add_metadata(METADATA_NAME, meta)
        self.schemas: dict[type[Message], int] = {}
        self.channels: dict[tuple[str, int], int] = {}
        self.dirty = False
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
        log_time = rx_ns + self.offset_ns
        try:
            msg = decode_any(payload)
        except (DecodeError, ValueError, TypeError):
            self.writer.add_message(self.channel(key, None), log_time, payload, log_time)
            self.dirty = True
            return False
        stamp = getattr(msg, "stamp_ns", None)
        # The sender's stamp when it is on this host's monotonic clock (within a minute of the
        # arrival); otherwise (another clock, a bug) the arrival time stands in for it.
        if isinstance(stamp, int) and abs(stamp - rx_ns) < _PLAUSIBLE_NS:
            publish = stamp + self.offset_ns
        else:
            publish = log_time
        seq = getattr(msg, "seq", 0)
        self.writer.add_message(
            self.channel(key, type(msg)),
            log_time,
            to_json(msg),
            max(publish, 0),
            sequence=seq & 0xFFFFFFFF if isinstance(seq, int) else 0,
        )
        self.dirty = True
        return True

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
        self._queue: queue.Queue[tuple[str, bytes, int] | _Start | _Stop | _Close] = queue.Queue(
            queue_size
        )
        self._active = False
        self._current: Path | None = None
        self._lock = threading.Lock()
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
        """Subscribe to every key of the cell and start the writer thread. Idempotent."""
        with self._lock:
            if self._attached:
                return
            self._attached = True
        self._thread = threading.Thread(target=self._run, name="hil-recorder", daemon=True)
        self._thread.start()
        self._bus.subscribe_raw(self.keys.everything, self._on_sample)

    def start(self, label: str = "run", path: Path | None = None) -> Path:
        """Begin a recording (closing any open one); returns its run folder.

        ``path`` names the MCAP file for a whole-session recording; by default
        it is ``<directory>/<timestamp>-<label>/recording.mcap``.
        """
        self.attach()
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
            self._queue.put(_Start(Path(path), label, meta), timeout=5.0)
            self._active = True
            self._current = Path(path)
        return Path(path).parent

    def stop(self) -> Path | None:
        """End the open recording (written out by the writer thread); its run folder or None."""
        with self._lock:
            if not self._active:
                return None
            self._active = False
            current, self._current = self._current, None
            self._queue.put(_Stop(), timeout=5.0)
        return current.parent if current is not None else None

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop, write everything queued, join the writer. Idempotent."""
        self.stop()
        t = self._thread
        if t is not None and t.is_alive():
            self._queue.put(_Close(), timeout=timeout_s)
            t.join(timeout_s)

    @property
    def recording(self) -> bool:
        return self._active

    def stats(self) -> RecorderStats:
        return RecorderStats(
            recording=self._current,
            messages=self.messages,
            raw_messages=self.raw_messages,
            dropped=self.dropped,
            queue_depth=self._queue.qsize(),
            flushes=self.flushes,
            errors=self.errors,
            last_error=self.last_error,
        )

    # --- transport thread ------------------------------------------------------------------

    def _on_sample(self, key: str, payload: bytes, rx_ns: int) -> None:
        if not self._active:
            return
        try:
            self._queue.put_nowait((key, payload, rx_ns))
        except queue.Full:
            self.dropped += 1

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

    def _run(self) -> None:
        period_ns = int(self.flush_period_s * 1e9)
        tick = min(0.05, self.flush_period_s / 4)
        last_flush = self._mono()
        while True:
            try:
                item = self._queue.get(timeout=tick)
            except queue.Empty:
                item = None
            if isinstance(item, tuple):
                f = self._open
                if f is not None:
                    try:
                        if not f.write(*item):
                            self.raw_messages += 1
                        self.messages += 1
                    except Exception as exc:
                        self._fail("write", exc)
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
            now = self._mono()
            if f is not None and f.dirty and now - last_flush >= period_ns:
                try:
                    f.flush_now()
                    self.flushes += 1
                except Exception as exc:
                    self._fail("flush", exc)
                last_flush = now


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
