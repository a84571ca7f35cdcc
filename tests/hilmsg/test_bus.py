"""A subscription can be withdrawn: after ``close()`` its callback is not called again."""

import threading
import time

import pytest

from gateway.cell_files import free_port
from hilmsg.bus import BusConfig, InMemoryBus, ZenohBus
from hilmsg.mission import MissionEvent, Phase


def _event(seq: int) -> MissionEvent:
    return MissionEvent(seq, seq, 0.0, Phase.IDLE, Phase.PREPARE, "test")


def test_a_closed_in_memory_subscription_receives_nothing_more():
    bus = InMemoryBus()
    got: list[int] = []
    raw: list[str] = []
    sub = bus.subscribe("hil/t/mission/events", MissionEvent, lambda m, _t: got.append(m.seq))
    sub_raw = bus.subscribe_raw("hil/t/**", lambda k, _p, _t: raw.append(k))
    pub = bus.publisher("hil/t/mission/events", MissionEvent)
    pub.put(_event(1))
    sub.close()
    sub_raw.close()
    sub.close()  # idempotent
    pub.put(_event(2))
    assert got == [1]
    assert raw == ["hil/t/mission/events"]


@pytest.mark.integration
def test_a_closed_zenoh_subscription_receives_nothing_more_and_its_thread_ends():
    port = free_port()
    a = ZenohBus(BusConfig(listen=(f"tcp/127.0.0.1:{port}",)))
    b = ZenohBus(BusConfig(connect=(f"tcp/127.0.0.1:{port}",)))
    try:
        got: list[int] = []
        first = threading.Event()

        def on(k: str, p: bytes, _t: int) -> None:
            got.append(MissionEvent.decode(p).seq)
            first.set()

        sub = b.subscribe_raw("hil/t/**", on)
        # A second subscription that stays open: once it has a sample, a still-open first
        # one would have had it too (no sleep as synchronisation).
        last = threading.Event()
        second = threading.Event()

        def on_second(_k: str, p: bytes, _t: int) -> None:
            second.set()
            if MissionEvent.decode(p).seq == 19:
                last.set()

        b.subscribe_raw("hil/t/mission/*", on_second)
        pub = a.publisher("hil/t/mission/events", MissionEvent)
        deadline = time.monotonic() + 10.0
        while not (first.is_set() and second.is_set()):  # both have propagated
            assert time.monotonic() < deadline, "no sample before the close"
            pub.put(_event(1))
            first.wait(0.05)
        threads = set(threading.enumerate())
        sub.close()
        n = len(got)
        for seq in range(2, 20):
            pub.put(_event(seq))
        assert last.wait(10.0)
        assert len(got) == n
        assert not any(t.name == "bus hil/t/**" and t.is_alive() for t in threads)
        sub.close()  # idempotent
    finally:
        b.close()
        a.close()


def test_an_in_memory_poller_returns_every_sample_oldest_first_and_drops_the_oldest():
    bus = InMemoryBus()
    poller = bus.poller("hil/t/mission/events", MissionEvent, capacity=4)
    pub = bus.publisher("hil/t/mission/events", MissionEvent)
    assert poller.drain() == []
    for seq in range(1, 7):
        pub.put(_event(seq))
    bus.deliver("hil/t/mission/events", b"not a message")  # counted, never returned
    got = poller.drain(now_ns=123)
    assert [m.seq for m, _ in got] == [4, 5, 6]
    assert all(rx == 123 for _, rx in got)
    assert poller.decode_errors == 1 and poller.last_error
    assert poller.drain() == []
    poller.close()
    pub.put(_event(7))
    assert poller.drain() == []


@pytest.mark.integration
def test_a_zenoh_poller_needs_no_thread_and_returns_what_was_published():
    port = free_port()
    a = ZenohBus(BusConfig(listen=(f"tcp/127.0.0.1:{port}",)))
    b = ZenohBus(BusConfig(connect=(f"tcp/127.0.0.1:{port}",)))
    try:
        threads = set(threading.enumerate())
        poller = b.poller("hil/t/mission/events", MissionEvent, capacity=64)
        assert set(threading.enumerate()) == threads  # no thread of its own
        pub = a.publisher("hil/t/mission/events", MissionEvent)
        got: list[int] = []
        deadline = time.monotonic() + 10.0
        seq = 0
        while not got:  # until the subscription has propagated
            assert time.monotonic() < deadline, "nothing received"
            seq += 1
            pub.put(_event(seq))
            time.sleep(0.02)
            got = [m.seq for m, _ in poller.drain()]
        for s in range(seq + 1, seq + 11):
            pub.put(_event(s))
        deadline = time.monotonic() + 10.0
        while got[-1] != seq + 10:
            assert time.monotonic() < deadline, got
            time.sleep(0.01)
            got += [m.seq for m, _ in poller.drain()]
        assert got == sorted(got) and got[-11:] == list(range(seq, seq + 11))
        poller.close()
        poller.close()  # idempotent
        assert poller.drain() == []
    finally:
        b.close()
        a.close()
