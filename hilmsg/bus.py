"""The message bus: Zenoh with this project's safe defaults, and an in-memory twin for tests.

Zenoh defaults are wrong for a lab cell (``docs/runtime.md``, "Zenoh"): a fresh
``zenoh.Config()`` listens on every interface and scouts by multicast. Every
session opened here is built by :func:`zenoh_config`, which always sets the mode,
the listen and connect endpoints (loopback unless configured otherwise) and
turns multicast scouting off.

Topology of a cell on one host: the gateway (or the first process) listens on
the cell's port, every other process listens on an ephemeral loopback port and
connects to it; gossip then meshes the peers. A multi-host cell sets
``mode = "client"`` or ``"peer"`` with ``connect`` pointing at Zenoh routers.

Subscriptions never block Zenoh's threads: every subscription is a Zenoh ring
channel drained by a thread of this process, which decodes and stores
(``Latest``) or calls the caller's callback; a slow consumer loses the oldest
samples rather than stalling the cell's messages.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, Literal, Protocol, TypeVar

from hilmsg.codec import Message
from hilmsg.errors import ConfigError, DecodeError

M = TypeVar("M", bound=Message)

Mode = Literal["peer", "client", "router"]


@dataclass(frozen=True)
class BusConfig:
    """How a process joins the cell's Zenoh network."""

    mode: Mode = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    connect: tuple[str, ...] = ()
    # Lease of the transport: a hung peer is declared dead after this (runtime.md: ~0.46 s at 500).
    lease_ms: int = 1000
    # Optional user/password authentication (Zenoh usrpwd), for a multi-host cell.
    user: str | None = None
    password: str | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        for ep in (*self.listen, *self.connect):
            if not isinstance(ep, str) or "/" not in ep:
                raise ConfigError(f"Zenoh endpoint {ep!r} is not of the form 'tcp/host:port'")
        if self.mode == "client" and not self.connect:
            raise ConfigError("Zenoh client mode needs at least one connect endpoint")
        if self.lease_ms < 100:
            raise ConfigError(f"lease_ms = {self.lease_ms}: below 100 ms Zenoh links flap")


def zenoh_config(cfg: BusConfig) -> Any:
    """Build a ``zenoh.Config`` from :class:`BusConfig`, multicast scouting always off."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    if cfg.mode != "client":
        conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/link/tx/lease", str(int(cfg.lease_ms)))
    if cfg.user is not None and cfg.password is not None:
        conf.insert_json5(
            "transport/auth/usrpwd",
            json.dumps({"user": cfg.user, "password": cfg.password}),
        )
    return conf


class Publisher(Protocol[M]):  # type: ignore[misc]
    def put(self, msg: M) -> None: ...


class Latest(Generic[M]):
    """The newest message received on one key, with its arrival time (gateway clock).

    Written by the transport's thread, read by the owner's loop: a single
    attribute assignment of an immutable tuple, so no lock is needed.
    """

    __slots__ = ("_value", "count", "decode_errors", "last_error")

    def __init__(self) -> None:
        self._value: tuple[M, int] | None = None
        self.count = 0
        self.decode_errors = 0
        self.last_error = ""

    def offer(self, msg: M, rx_ns: int) -> None:
        self._value = (msg, rx_ns)
        self.count += 1

    def get(self) -> tuple[M, int] | None:
        """``(message, rx_ns)`` or ``None`` before the first valid message."""
        return self._value

    @property
    def message(self) -> M | None:
        v = self._value
        return None if v is None else v[0]

    def age_s(self, now_ns: int) -> float:
        v = self._value
        return float("inf") if v is None else (now_ns - v[1]) * 1e-9


class Subscription(Protocol):
    """A subscription that can be withdrawn: :meth:`close` undeclares it (idempotent, never
    raises), after which the callback is not called again and, on Zenoh, publishers stop
    sending its samples to this process at all."""

    def close(self) -> None: ...


class Bus(Protocol):
    """What processes need of the bus. ``ZenohBus`` and ``InMemoryBus`` implement it."""

    def publisher(self, key: str, cls: type[M]) -> Publisher[M]: ...
    def latest(self, key: str, cls: type[M]) -> Latest[M]: ...
    def subscribe(
        self, key: str, cls: type[M], callback: Callable[[M, int], None]
    ) -> Subscription: ...
    def subscribe_raw(
        self, key: str, callback: Callable[[str, bytes, int], None]
    ) -> Subscription: ...
    def poller(self, key: str, cls: type[M], capacity: int = 64) -> Poller[M]: ...
    def poll_raw(self, key: str, capacity: int = 65536) -> RawPoller: ...
    def declare_alive(self, key: str) -> None: ...
    def watch_alive(self, key: str, callback: Callable[[str, bool], None]) -> None: ...
    def close(self) -> None: ...


class Poller(Generic[M]):
    """A subscription read by its owner's own loop, with no thread of its own.

    Samples wait in a ring of ``capacity`` (the oldest are dropped when it is full);
    :meth:`drain` takes them all,
    oldest first, decoded, each stamped with the time of the drain (``rx_ns``: a loop
    that drains every cycle knows each sample's arrival to within a cycle). Nothing runs
    when a sample arrives: no thread wakes, no interpreter lock is taken, so a periodic
    loop that polls its inputs once per cycle shares the interpreter with nobody.
    Samples that do not decode are counted (``decode_errors``, ``last_error``), never
    returned. Not thread-safe: one owner drains it.
    """

    def __init__(self, cls: type[M], take: Callable[[], Any | None], close: Callable[[], None]):
        self._cls = cls
        self._take = take
        self._close = close
        self.count = 0
        self.decode_errors = 0
        self.last_error = ""

    def drain(self, now_ns: int | None = None) -> list[tuple[M, int]]:
        """Every sample received since the last drain, oldest first, as (message, rx_ns)."""
        rx = time.monotonic_ns() if now_ns is None else now_ns
        out: list[tuple[M, int]] = []
        decode = self._cls.decode
        while True:
            payload = self._take()
            if payload is None:
                return out
            try:
                out.append((decode(payload), rx))
            except DecodeError as exc:
                self.decode_errors += 1
                self.last_error = str(exc)
                continue
            self.count += 1

    def close(self) -> None:
        self._close()


class RawPoller:
    """Raw samples of a key expression read by their owner's own loop (no thread of its own):
    :meth:`drain` takes every sample queued since the last drain, oldest first, as
    ``(key, payload, rx_ns)``. On Zenoh ``rx_ns`` is the time of the drain (a sample waits in
    the ring until then: one wake-up of the owner serves them all); on the in-memory bus it
    is the delivery time. The ring keeps the newest ``capacity`` samples. :meth:`close`
    withdraws the subscription; samples not yet drained then are lost (drain first).
    Not thread-safe: one owner drains it."""

    def __init__(
        self,
        drain: Callable[[int | None], list[tuple[str, bytes, int]]],
        close: Callable[[], None],
    ) -> None:
        self._drain = drain
        self._close = close

    def drain(self, now_ns: int | None = None) -> list[tuple[str, bytes, int]]:
        """Every sample received since the last drain, oldest first."""
        return self._drain(now_ns)

    def close(self) -> None:
        self._close()


def _decoding_callback(
    cls: type[M], callback: Callable[[M, int], None], on_error: Callable[[str], None]
) -> Callable[[bytes, int], None]:
    def handle(payload: bytes, rx_ns: int) -> None:
        try:
            msg = cls.decode(payload)
        except DecodeError as exc:
            on_error(str(exc))
            return
        callback(msg, rx_ns)

    return handle


class _ZenohPublisher(Generic[M]):
    def __init__(self, pub: Any) -> None:
        self._pub = pub

    def put(self, msg: M) -> None:
        self._pub.put(msg.encode())


class _ZenohSubscription:
    def __init__(self, bus: ZenohBus, sub: Any, thread: threading.Thread) -> None:
        self._bus, self._sub, self._thread = bus, sub, thread

    def close(self) -> None:
        self._bus._withdraw(self._sub, self._thread)


class ZenohBus:
    """A Zenoh session with the project's defaults. Close it in a ``finally``."""

    def __init__(self, cfg: BusConfig) -> None:
        import zenoh

        self._zenoh = zenoh
        self.config = cfg
        self._session: Any = zenoh.open(zenoh_config(cfg))
        self._owned: list[Any] = []
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._closed = False
        self.decode_errors = 0

    @property
    def session(self) -> Any:
        return self._session

    def _keep(self, obj: Any) -> Any:
        with self._lock:
            self._owned.append(obj)
        return obj

    def publisher(self, key: str, cls: type[M]) -> Publisher[M]:
        enc = self._zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema(cls.schema())
        pub = self._session.declare_publisher(key, encoding=enc)
        self._keep(pub)
        return _ZenohPublisher(pub)

    def _count_error(self, _reason: str) -> None:
        self.decode_errors += 1

    # Every subscription is a Zenoh ring channel drained by a thread of ours: Zenoh's own
    # threads never wait for the interpreter lock (a Python callback on them holds up every
    # message they carry, for everyone: runtime.md), and a slow consumer loses the oldest
    # samples instead of blocking the sender. The thread stamps ``rx_ns`` as it takes each
    # sample and exits when the subscription is undeclared (the channel closes).
    def _drain(self, sub: Any, handle: Callable[[Any, int], None], name: str) -> threading.Thread:
        receiver = sub.handler  # its own object: undeclaring ``sub`` does not borrow it

        def run() -> None:
            while True:
                try:
                    sample = receiver.recv()
                except Exception:
                    return  # closed: the subscription was undeclared
                try:
                    handle(sample, time.monotonic_ns())
                except Exception:  # a consumer's bug must not end the subscription
                    self.decode_errors += 1

        thread = threading.Thread(target=run, name=f"bus {name}", daemon=True)
        thread.start()
        with self._lock:
            self._threads.append(thread)
        return thread

    def _declare(
        self, key: str, capacity: int, handle: Callable[[Any, int], None]
    ) -> _ZenohSubscription:
        ring: Any = self._zenoh.handlers.RingChannel(capacity)
        sub = self._keep(self._session.declare_subscriber(key, ring))
        return _ZenohSubscription(self, sub, self._drain(sub, handle, key))

    def _withdraw(self, sub: Any, thread: threading.Thread) -> None:
        with self._lock:
            if sub not in self._owned:
                return  # already withdrawn, or the bus is closing
            self._owned.remove(sub)
        with contextlib.suppress(Exception):
            sub.undeclare()
        if thread is not threading.current_thread():
            thread.join(timeout=2.0)
        with self._lock, contextlib.suppress(ValueError):
            self._threads.remove(thread)

    def subscribe(
        self,
        key: str,
        cls: type[M],
        callback: Callable[[M, int], None],
        capacity: int = 4096,
    ) -> Subscription:
        decode = _decoding_callback(cls, callback, self._count_error)
        return self._declare(
            key, capacity, lambda sample, rx: decode(sample.payload.to_bytes(), rx)
        )

    def subscribe_raw(
        self, key: str, callback: Callable[[str, bytes, int], None], capacity: int = 65536
    ) -> Subscription:
        def handle(sample: Any, rx_ns: int) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes(), rx_ns)

        return self._declare(key, capacity, handle)

    def latest(self, key: str, cls: type[M]) -> Latest[M]:
        holder: Latest[M] = Latest()

        def on_error(reason: str) -> None:
            holder.decode_errors += 1
            holder.last_error = reason

        decode = _decoding_callback(cls, holder.offer, on_error)
        # A short ring: only the newest matters.
        self._declare(key, 8, lambda sample, rx: decode(sample.payload.to_bytes(), rx))
        return holder

    def _undeclare(self, sub: Any) -> None:
        """Withdraw a polled subscription (once; a second close does nothing)."""
        with self._lock:
            if sub not in self._owned:
                return
            self._owned.remove(sub)
        with contextlib.suppress(Exception):
            sub.undeclare()

    def poller(self, key: str, cls: type[M], capacity: int = 64) -> Poller[M]:
        ring: Any = self._zenoh.handlers.RingChannel(capacity)
        sub = self._keep(self._session.declare_subscriber(key, ring))
        receiver = sub.handler

        def take() -> bytes | None:
            try:
                sample = receiver.try_recv()
            except Exception:
                return None  # closed: the subscription was undeclared
            return None if sample is None else bytes(sample.payload.to_bytes())

        return Poller(cls, take, lambda: self._undeclare(sub))

    def poll_raw(self, key: str, capacity: int = 65536) -> RawPoller:
        ring: Any = self._zenoh.handlers.RingChannel(capacity)
        sub = self._keep(self._session.declare_subscriber(key, ring))
        try_recv = sub.handler.try_recv

        def drain(now_ns: int | None) -> list[tuple[str, bytes, int]]:
            rx = time.monotonic_ns() if now_ns is None else now_ns
            out: list[tuple[str, bytes, int]] = []
            append = out.append
            while True:
                try:
                    sample = try_recv()
                except Exception:
                    return out  # closed: the subscription was undeclared
                if sample is None:
                    return out
                append((str(sample.key_expr), sample.payload.to_bytes(), rx))

        return RawPoller(drain, lambda: self._undeclare(sub))

    def declare_alive(self, key: str) -> None:
        self._keep(self._session.liveliness().declare_token(key))

    def watch_alive(self, key: str, callback: Callable[[str, bool], None]) -> None:
        put = self._zenoh.SampleKind.PUT
        ring: Any = self._zenoh.handlers.RingChannel(1024)
        sub = self._keep(self._session.liveliness().declare_subscriber(key, ring, history=True))
        self._drain(
            sub, lambda sample, _rx: callback(str(sample.key_expr), sample.kind == put), key
        )

    def close(self) -> None:
        """Undeclare everything, then close the session. Idempotent, never raises."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            owned, self._owned = self._owned, []
        for obj in reversed(owned):
            with contextlib.suppress(Exception):
                obj.undeclare()
        # The drain threads see their channels close and return: wait for them, so that
        # none is still inside Zenoh when the interpreter finalises (that aborts the process).
        with self._lock:
            threads, self._threads = self._threads, []
        for thread in threads:
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)
        with contextlib.suppress(Exception):
            self._session.close()

    def __enter__(self) -> ZenohBus:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


# --- in-memory twin ---------------------------------------------------------------------------


class _MemPublisher(Generic[M]):
    def __init__(self, bus: InMemoryBus, key: str) -> None:
        self._bus = bus
        self._key = key

    def put(self, msg: M) -> None:
        self._bus.deliver(self._key, msg.encode())


def _key_matches(pattern: str, key: str) -> bool:
    """Zenoh-style matching for the patterns this project uses (``*`` and trailing ``**``)."""
    p_parts = pattern.split("/")
    k_parts = key.split("/")
    for i, p in enumerate(p_parts):
        if p == "**":
            return True
        if i >= len(k_parts):
            return False
        if p != "*" and p != k_parts[i]:
            return False
    return len(p_parts) == len(k_parts)


class _MemSubscription:
    def __init__(self, subs: list[Any], entry: Any) -> None:
        self._subs, self._entry = subs, entry

    def close(self) -> None:
        with contextlib.suppress(ValueError):
            self._subs.remove(self._entry)


class InMemoryBus:
    """Synchronous in-process bus with the :class:`Bus` interface (unit tests, offline runs).

    Messages are still encoded and decoded, so a test exercises the codec too.
    Several ``InMemoryBus`` objects created with the same ``hub`` see each other.
    """

    def __init__(self, hub: dict[str, Any] | None = None) -> None:
        self._hub = hub if hub is not None else {"subs": [], "alive": {}, "watchers": []}
        self._tokens: list[str] = []
        self.decode_errors = 0

    def deliver(self, key: str, payload: bytes) -> None:
        rx_ns = time.monotonic_ns()
        for pattern, handle in list(self._hub["subs"]):
            if _key_matches(pattern, key):
                handle(key, payload, rx_ns)

    def publisher(self, key: str, cls: type[M]) -> Publisher[M]:
        return _MemPublisher(self, key)

    def _add(self, key: str, handle: Callable[[str, bytes, int], None]) -> _MemSubscription:
        entry = (key, handle)
        self._hub["subs"].append(entry)
        return _MemSubscription(self._hub["subs"], entry)

    def subscribe(self, key: str, cls: type[M], callback: Callable[[M, int], None]) -> Subscription:
        def err(_r: str) -> None:
            self.decode_errors += 1

        handle = _decoding_callback(cls, callback, err)
        return self._add(key, lambda _k, p, t: handle(p, t))

    def subscribe_raw(self, key: str, callback: Callable[[str, bytes, int], None]) -> Subscription:
        return self._add(key, callback)

    def latest(self, key: str, cls: type[M]) -> Latest[M]:
        holder: Latest[M] = Latest()

        def on_error(reason: str) -> None:
            holder.decode_errors += 1
            holder.last_error = reason

        handle = _decoding_callback(cls, holder.offer, on_error)
        self._hub["subs"].append((key, lambda _k, p, t: handle(p, t)))
        return holder

    def poller(self, key: str, cls: type[M], capacity: int = 64) -> Poller[M]:
        ring: deque[bytes] = deque(maxlen=capacity)
        sub = self._add(key, lambda _k, p, _t: ring.append(p))
        return Poller(cls, lambda: ring.popleft() if ring else None, sub.close)

    def poll_raw(self, key: str, capacity: int = 65536) -> RawPoller:
        ring: deque[tuple[str, bytes, int]] = deque(maxlen=capacity)
        sub = self._add(key, lambda k, p, t: ring.append((k, p, t)))

        def drain(_now_ns: int | None) -> list[tuple[str, bytes, int]]:
            out: list[tuple[str, bytes, int]] = []
            while ring:
                out.append(ring.popleft())
            return out

        return RawPoller(drain, sub.close)

    def declare_alive(self, key: str) -> None:
        self._tokens.append(key)
        self._hub["alive"][key] = self._hub["alive"].get(key, 0) + 1
        for pattern, cb in list(self._hub["watchers"]):
            if _key_matches(pattern, key):
                cb(key, True)

    def watch_alive(self, key: str, callback: Callable[[str, bool], None]) -> None:
        self._hub["watchers"].append((key, callback))
        for k in list(self._hub["alive"]):
            if _key_matches(key, k):
                callback(k, True)

    def close(self) -> None:
        """Withdraw this bus's liveliness tokens (watchers see them go)."""
        for key in self._tokens:
            n = self._hub["alive"].get(key, 0) - 1
            if n <= 0:
                self._hub["alive"].pop(key, None)
                for pattern, cb in list(self._hub["watchers"]):
                    if _key_matches(pattern, key):
                        cb(key, False)
            else:
                self._hub["alive"][key] = n
        self._tokens.clear()
