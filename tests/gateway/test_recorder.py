"""Recorder: MCAP round trip (JSON + JSON schema per type), bounded queue, crash safety."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gateway.recorder import (
    Recorder,
    json_schema,
    read_recording,
    recording_metadata,
    to_json,
)
from hilmsg.bus import InMemoryBus
from hilmsg.codec import registered_types
from hilmsg.health import DeviceHealth, HealthState
from hilmsg.keys import Keys
from hilmsg.loop import LoopState
from hilmsg.mission import MissionEvent, Phase
from tests.gateway.fake_cell import health, loop_state

REPO = Path(__file__).resolve().parents[2]


def _wait(pred, timeout=5.0) -> None:
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise AssertionError("timed out")
        time.sleep(0.01)


def test_every_message_type_has_a_schema_and_json_form() -> None:
    for cls in registered_types().values():
        schema = json_schema(cls)
        assert schema["title"] == cls.schema()
        assert set(schema["required"]) == set(schema["properties"])
    doc = json.loads(to_json(loop_state(3, t=0.5)))
    assert doc["phase"] == "APPROACH" and doc["p_WD_m"] == [2.6, 23.0, 1.655]
    assert json.loads(to_json(health("robot")))["state"] == "OK"


def test_non_finite_floats_become_null() -> None:
    from dataclasses import replace

    msg = replace(loop_state(1), lateness_us=float("nan"), p_WB_m=(float("inf"), 0.0, 1.0))
    doc = json.loads(to_json(msg))
    assert doc["lateness_us"] is None and doc["p_WB_m"] == [None, 0.0, 1.0]


def test_round_trip(tmp_path: Path) -> None:
    keys = Keys("lab")
    bus = InMemoryBus()
    closed: list[Path] = []
    rec = Recorder(bus, keys, tmp_path, flush_period_s=0.1, on_closed=closed.append)
    bus.publisher(keys.loop_state, LoopState).put(loop_state(0))  # before start: not recorded
    run_dir = rec.start("paper run")
    assert run_dir.parent == tmp_path and run_dir.name.endswith("-paper-run")
    states = bus.publisher(keys.loop_state, LoopState)
    for i in range(100):
        states.put(loop_state(i, t=i * 0.004))
    bus.publisher(keys.health("robot"), DeviceHealth).put(health("robot", HealthState.FAULT, "x"))
    ev = MissionEvent(
        stamp_ns=5, seq=1, t_s=1.0, from_phase=Phase.IDLE, to_phase=Phase.SEARCH, reason="armed"
    )
    bus.publisher(keys.mission_events, MissionEvent).put(ev)
    bus.deliver(keys.key("garbage"), b"\x00\x01not a message")
    bus.deliver("elsewhere/other/cell", loop_state(0).encode())  # another prefix: not ours
    assert rec.stop() == run_dir
    rec.close()
    assert closed == [run_dir]

    path = run_dir / "recording.mcap"
    msgs = list(read_recording(path))
    assert len(msgs) == 103
    loop = [m for m in msgs if m.topic == "hil/lab/loop/state"]
    assert [m.data["seq"] for m in loop] == list(range(100))
    assert loop[0].schema == LoopState.schema() and loop[5].data["phase"] == "APPROACH"
    assert all(a.log_time_ns <= b.log_time_ns for a, b in itertools.pairwise(loop))
    assert abs(loop[0].log_time_ns / 1e9 - time.time()) < 60  # log time on the Unix epoch
    (h,) = (m for m in msgs if m.topic == "hil/lab/health/robot")
    assert h.data["state"] == "FAULT" and h.schema == "hil.DeviceHealth.v1"
    (e,) = (m for m in msgs if m.topic == "hil/lab/mission/events")
    assert e.data["to_phase"] == "SEARCH" and e.data["reason"] == "armed"
    (g,) = (m for m in msgs if m.topic == "hil/lab/garbage")
    assert g.schema == "" and g.data == b"\x00\x01not a message"
    meta = recording_metadata(path)
    assert meta["cell"] == "lab" and meta["label"] == "paper run"
    assert int(meta["monotonic_to_unix_ns"]) > 0

    # A finished file has its summary: mcap's own seeking reader (what Foxglove uses) reads it.
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 103
        schemas = {s.name: json.loads(s.data) for s in summary.schemas.values()}
        assert schemas[LoopState.schema()]["properties"]["phase"]["enum"][0] == "IDLE"
        assert {c.message_encoding for c in summary.channels.values()} == {
            "json",
            "application/octet-stream",
        }


def test_one_recording_per_run(tmp_path: Path) -> None:
    keys = Keys("lab")
    bus = InMemoryBus()
    rec = Recorder(bus, keys, tmp_path, flush_period_s=0.1)
    pub = bus.publisher(keys.loop_state, LoopState)
    first = rec.start("a")
    pub.put(loop_state(1))
    second = rec.start("a")  # a new run closes the previous one
    pub.put(loop_state(2))
    rec.close()
    assert first != second
    assert [m.data["seq"] for m in read_recording(first / "recording.mcap")] == [1]
    assert [m.data["seq"] for m in read_recording(second / "recording.mcap")] == [2]
    assert rec.stats().errors == 0


def test_full_queue_drops_and_counts_without_blocking(tmp_path: Path) -> None:
    bus = InMemoryBus()
    rec = Recorder(bus, Keys("lab"), tmp_path, queue_size=10)
    rec.prepare()
    rec._active = True  # the writer thread is not started: nothing drains the queue
    t0 = time.perf_counter()
    for i in range(25):
        bus.deliver("hil/lab/x", b"%d" % i)
    rec._pull()
    assert time.perf_counter() - t0 < 0.05
    assert rec.stats().dropped == 15 and rec.stats().queue_depth == 10


@pytest.mark.integration
def test_sigkill_loses_at_most_the_flush_period(tmp_path: Path) -> None:
    period = 0.3
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    child = subprocess.Popen(
        [sys.executable, "-m", "tests.gateway.recorder_child", str(tmp_path), str(period)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert child.stdout is not None
        line = child.stdout.readline()
        assert line.startswith("ready "), line
        path = Path(line.split(" ", 1)[1].strip())
        published: list[tuple[int, int]] = []
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            parts = child.stdout.readline().split()
            if parts and parts[0] == "pub":
                published.append((int(parts[1]), int(parts[2])))
        kill_ns = time.monotonic_ns()
        child.send_signal(signal.SIGKILL)
        child.wait(5)
        for rest in child.stdout:
            parts = rest.split()
            if parts and parts[0] == "pub":
                published.append((int(parts[1]), int(parts[2])))
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(5)
        if child.stdout is not None:
            child.stdout.close()
    seqs = [m.data["seq"] for m in read_recording(path)]
    assert seqs, "nothing on disk"
    assert seqs == list(range(len(seqs))), "a gap inside what was kept"
    # Everything published more than one flush period (plus scheduling slack) before the kill
    # is on disk.
    slack_ns = int((period + 0.25) * 1e9)
    must_have = max(s for s, t in published if t <= kill_ns - slack_ns)
    assert seqs[-1] >= must_have, (seqs[-1], must_have)


def test_no_subscription_and_no_traffic_while_not_recording(tmp_path: Path) -> None:
    """The cell's traffic reaches the recorder only while it records (issue: the idle
    gateway decoded and dropped every bus sample)."""
    keys = Keys("lab")
    bus = InMemoryBus()
    subs = bus._hub["subs"]
    rec = Recorder(bus, keys, tmp_path, flush_period_s=0.1)
    rec.attach()
    assert not rec.subscribed and not [k for k, _ in subs if k == keys.everything]
    rec.start("a")
    assert rec.subscribed and [k for k, _ in subs if k == keys.everything]
    rec.stop()
    assert not rec.subscribed and not [k for k, _ in subs if k == keys.everything]
    rec.prepare()  # ahead of a start (the service: before the ARM goes out)
    assert rec.subscribed
    assert rec.stop() is None  # nothing was recording: the prepared subscription goes
    assert not rec.subscribed
    rec.close()


def test_every_compiled_encoder_writes_what_to_json_writes() -> None:
    """Bus bytes → JSON per type, byte for byte against decode_any + to_json, with every kind
    of field, floats of every magnitude and non-finite ones, strings that look like numbers;
    and payloads the codec refuses stay refused."""
    import dataclasses
    import enum
    import math
    import random
    import typing

    from gateway.recorder import encode_payload
    from hilmsg.codec import decode_any
    from hilmsg.errors import DecodeError

    rng = random.Random(3)

    def value(hint, odd):
        origin, args = typing.get_origin(hint), typing.get_args(hint)
        if hint is bool:
            return rng.random() < 0.5
        if isinstance(hint, type) and issubclass(hint, enum.IntEnum):
            return rng.choice(list(hint))
        if hint is int:
            return rng.randrange(-(2**62), 2**62)
        if hint is float:
            if odd and rng.random() < 0.2:
                return rng.choice([math.nan, math.inf, -math.inf])
            # Every magnitude: the spellings of small and large numbers differ most.
            return rng.uniform(-1e6, 1e6) * 10.0 ** rng.randint(-26, 12)
        if hint is str:
            return rng.choice(
                ["", "abc", 'a "quote"\\n', "ümlaut ✓", "NaN", "Infinity", "x=0.00001,",
                 "time-1", "þ-5", "1e-7"]
            )  # fmt: skip
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            return tuple(value(float, odd) for _ in range(rng.randint(0, 5)))
        if origin is tuple:
            return tuple(value(float, odd) for _ in args)
        return None if rng.random() < 0.4 else value(float, odd)

    for cls in registered_types().values():
        hints = typing.get_type_hints(cls)
        for k in range(300):
            msg = cls(**{f.name: value(hints[f.name], k % 3 == 0) for f in dataclasses.fields(cls)})
            data = msg.encode()
            got_cls, text, stamp, seq = encode_payload(data)
            assert got_cls is cls and text == to_json(decode_any(data)), cls
            assert stamp == getattr(msg, "stamp_ns", None)
            assert seq == getattr(msg, "seq", 0)
        good = msg.encode()
        for bad in (good[:-1], good + b"\x00", good[:3], b"\x47" + good[1:]):
            with pytest.raises((DecodeError, ValueError, TypeError)):
                decode_any(bad)
            with pytest.raises((DecodeError, ValueError, TypeError)):
                encode_payload(bad)


@pytest.mark.integration
def test_a_recording_over_zenoh_misses_nothing_a_peer_publishes_in_answer(tmp_path: Path) -> None:
    """As the service arms: prepare (subscribe), publish the command, start. Every sample a
    peer publishes after it received the command is in the recording; while not recording,
    no subscription matches the peer's publisher (Zenoh sends it nothing)."""
    import threading

    from gateway.cell_files import free_port
    from hilmsg.bus import BusConfig, ZenohBus
    from hilmsg.command import CommandKind, MissionCommand

    port = free_port()
    keys = Keys("zr")
    gw = ZenohBus(BusConfig(listen=(f"tcp/127.0.0.1:{port}",)))
    peer = ZenohBus(BusConfig(connect=(f"tcp/127.0.0.1:{port}",)))
    try:
        states = peer.session.declare_publisher(keys.loop_state)
        answered: dict[int, int] = {}
        done = threading.Event()

        def on_command(cmd: MissionCommand, _rx: int) -> None:
            # At once, on the command's arrival: the first sample that must be recorded.
            for i in range(20):
                states.put(loop_state(cmd.seq * 100 + i).encode())
            answered[cmd.seq] = cmd.seq * 100
            done.set()

        peer.subscribe(keys.mission_command, MissionCommand, on_command)
        commands = gw.publisher(keys.mission_command, MissionCommand)
        # The peer's subscription has reached the gateway once a command gets through.
        ready = time.monotonic() + 10.0
        while not done.is_set():
            assert time.monotonic() < ready, "the peer never received a command"
            commands.put(MissionCommand(0, 0, CommandKind.RESET, "", "", "test", ""))
            done.wait(0.05)
        rec = Recorder(gw, keys, tmp_path, flush_period_s=0.1)
        rec.attach()
        assert not states.matching_status.matching  # not recording: nothing subscribed
        runs = []
        for run in range(1, 6):
            done.clear()
            rec.prepare()
            commands.put(MissionCommand(0, run, CommandKind.ARM, "paper", "", "test", ""))
            runs.append(rec.start(f"run{run}"))
            assert done.wait(10.0)
            time.sleep(0.2)
            rec.stop()
            time.sleep(0.05)
            assert not states.matching_status.matching
        rec.close()
        for run, run_dir in enumerate(runs, start=1):
            seqs = [
                m.data["seq"]
                for m in read_recording(run_dir / "recording.mcap")
                if m.topic == keys.loop_state
            ]
            assert seqs == list(range(run * 100, run * 100 + 20)), (run, seqs)
    finally:
        peer.close()
        gw.close()


def _mcap_bytes(fast: bool, chunk_size: int) -> bytes:
    import io

    from mcap.writer import CompressionType, Writer

    from gateway.recorder import _FastMessages

    out = io.BytesIO()
    w = Writer(out, compression=CompressionType.ZSTD, chunk_size=chunk_size)
    w.start(profile="", library="test")
    fm = _FastMessages.of(w, chunk_size) if fast else None
    assert (fm is not None) == fast
    sid = w.register_schema("s", "jsonschema", b"{}")
    channels = [w.register_channel("a", "json", sid)]

    def add(ch: int, log: int, data: bytes, pub: int, seq: int) -> None:
        if fm is not None:
            fm.add(ch, log, data, pub, seq)
        else:
            w.add_message(ch, log, data, pub, sequence=seq)

    for i in range(400):
        if i == 150:  # a channel registered in the middle of a chunk
            channels.append(w.register_channel("b", "application/octet-stream", 0))
        log = 1_000_000 + i * 7 - (50 if i % 13 == 0 else 0)  # times not in order
        add(channels[i % len(channels)], log, b'{"i":%d}' % i * (1 + i % 5), log - 3, i)
        if i % 97 == 0:
            w.flush()
    w.finish()
    return out.getvalue()


@pytest.mark.parametrize("chunk_size", [1 << 10, 4 << 20])
def test_fast_message_path_writes_the_bytes_of_mcap_add_message(chunk_size: int) -> None:
    fast = _mcap_bytes(True, chunk_size)
    assert fast == _mcap_bytes(False, chunk_size)
    import io

    from mcap.reader import make_reader

    reader = make_reader(io.BytesIO(fast))
    msgs = list(reader.iter_messages())
    assert len(msgs) == 400 and reader.get_summary().statistics.message_count == 400


def test_chunks_are_zstd_at_the_recorder_level(tmp_path: Path) -> None:
    import mcap.writer
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    from gateway.recorder import _Zstd

    keys = Keys("lab")
    bus = InMemoryBus()
    rec = Recorder(bus, keys, tmp_path, flush_period_s=0.1)
    run_dir = rec.start("z")
    pub = bus.publisher(keys.loop_state, LoopState)
    for i in range(300):
        pub.put(loop_state(i, t=i * 0.004))
    rec.close()
    assert isinstance(mcap.writer.zstandard, _Zstd)  # type: ignore[attr-defined]
    with open(run_dir / "recording.mcap", "rb") as f:
        chunks = [
            r
            for r in StreamReader(f, skip_magic=False, emit_chunks=True).records
            if isinstance(r, Chunk)
        ]
    assert chunks and {c.compression for c in chunks} == {"zstd"}
    assert sum(len(c.data) for c in chunks) < sum(c.uncompressed_size for c in chunks) / 2
    assert [m.data["seq"] for m in read_recording(run_dir / "recording.mcap")] == list(range(300))
