"""The emulator over real UDP on 127.0.0.1 (OS-chosen ports), with a raw client."""

import socket
import time

import pytest

from drivers.stewart.hsp import HspCodec, decode_feedback
from drivers.stewart.protocol import CommandFrame
from hilmsg.errors import ConfigError, DecodeError
from hilmsg.lifecycle import LifecycleState
from hilmsg.stewart import StewartCommand, StewartState
from sim_backends.stewart.emulator import EmulatorConfig, LinkFaults, StewartEmulator

pytestmark = pytest.mark.integration
CODEC = HspCodec()


def wait_until(cond, timeout_s=2.0, what="condition"):
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.002)


class Client:
    def __init__(self, emu: StewartEmulator) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(1.0)
        self.emu = emu
        self.seq = 0

    def send(self, word=StewartCommand.HOLD, lengths=None, raw=None):
        if raw is None:
            lengths = lengths or self.emu.measured_lengths()
            frame = CommandFrame(self.seq, time.monotonic_ns(), word, lengths_m=tuple(lengths))
            raw = CODEC.encode_command(frame)
            self.seq += 1
        self.sock.sendto(raw, self.emu.address)

    def recv(self):
        data, _ = self.sock.recvfrom(2048)
        return data

    def feedback(self):
        """The next valid feedback datagram (corrupt ones are skipped)."""
        for _ in range(200):
            try:
                return decode_feedback(self.recv())
            except DecodeError:
                continue
        raise AssertionError("no valid feedback")

    def close(self):
        self.sock.close()


@pytest.fixture(params=[False, True], ids=["wake-per-datagram", "read-at-cycle"])
def emu(request):
    # Every behaviour holds in both ways of reading the commands (the emulated cell reads
    # them at its cycle, with the kernel's receive stamps).
    e = StewartEmulator(EmulatorConfig(feedback_rate_hz=500.0, read_at_cycle=request.param))
    e.start()
    yield e
    e.stop()
    assert e.error is None


@pytest.fixture
def client(emu):
    c = Client(emu)
    yield c
    c.close()


def test_replies_to_the_sender_at_its_own_rate_with_an_echo(emu, client):
    client.send()
    fb = client.feedback()
    assert fb.state == StewartState.PARKED
    assert fb.echo_seq == 0
    t0 = time.monotonic()
    n = sum(1 for _ in range(100) if client.feedback())
    rate = n / (time.monotonic() - t0)
    assert rate > 200.0  # 500 Hz configured; the VM may stall, so a loose bound
    assert emu.stats().tx_feedback >= 100


def test_corrupt_and_foreign_commands_are_refused(emu, client):
    client.send()
    client.feedback()
    raw = bytearray(
        CODEC.encode_command(CommandFrame(99, 0, StewartCommand.HOLD, lengths_m=(1.3,) * 6))
    )
    raw[30] ^= 0x10
    client.send(raw=bytes(raw))
    wait_until(lambda: emu.stats().rx_errors == 1, what="the CRC error to be counted")
    counted_us = time.monotonic_ns() // 1000
    fb = client.feedback()
    while fb.stamp_ns // 1000 < counted_us:  # already on its way before the count
        assert fb.rx_errors in (0, 1)
        fb = client.feedback()
    assert fb.rx_errors == 1  # every feedback from the count on reports it
    other = Client(emu)
    try:
        emu.allow_only(client.sock.getsockname())
        other.send()
        wait_until(lambda: emu.stats().rx_foreign == 1, what="the foreign datagram")
        assert emu.stats().accepted == 1
    finally:
        other.close()


def test_injected_loss_delay_and_corruption(emu, client):
    emu.set_link_faults(LinkFaults(feedback_loss=0.3, feedback_corrupt=0.3, seed=5))
    client.send()
    wait_until(lambda: emu.stats().tx_feedback > 300, what="300 feedback slots")
    s = emu.stats()
    assert 0.15 < s.dropped_feedback / s.tx_feedback < 0.45
    assert s.corrupted_feedback > 30
    emu.set_link_faults(LinkFaults(command_delay_s=0.1))
    sent_at = time.monotonic()
    before = emu.stats().accepted
    client.send()
    wait_until(lambda: emu.stats().accepted > before, what="the delayed command")
    assert time.monotonic() - sent_at >= 0.09
    emu.set_link_faults(LinkFaults(command_loss=1.0))
    before = emu.stats().accepted
    for _ in range(20):
        client.send()
    wait_until(lambda: emu.stats().dropped_commands >= 20, what="20 dropped commands")
    assert emu.stats().accepted == before


def test_the_watchdog_holds_when_the_stream_stops(emu, client):
    emu.reconfigure_controller(watchdog_s=0.05)
    client.send(StewartCommand.HOLD)
    client.send(StewartCommand.ENGAGE)
    wait_until(lambda: emu.platform_state() == StewartState.ENGAGED, what="ENGAGED")
    wait_until(lambda: emu.platform_state() == StewartState.HOLDING, what="the watchdog")
    assert emu.stats().watchdog_trips == 1


def test_truth_is_the_physical_deck_pose(emu):
    truth = emu.truth()
    assert truth.fk_valid
    assert truth.state == StewartState.PARKED
    assert truth.p_PD_m[0] == pytest.approx(0.0, abs=1e-9)
    assert truth.rpy_PD_rad == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert 1.0 < truth.p_PD_m[2] < 1.37  # parked: below neutral
    emu.set_actuator_fault(1)
    assert emu.truth().state == StewartState.FAULT


def test_lifecycle_is_idempotent_and_ports_are_os_chosen():
    e = StewartEmulator()
    assert e.state == LifecycleState.UNCONFIGURED
    with pytest.raises(ConfigError):
        _ = e.address
    e.configure()
    port = e.address[1]
    assert port > 0
    e.activate()
    e.activate()
    assert e.state == LifecycleState.ACTIVE
    e.deactivate()
    e.deactivate()
    assert e.state == LifecycleState.INACTIVE
    e.close()
    e.close()
    assert e.state == LifecycleState.CLOSED
    with pytest.raises(ConfigError, match="probability"):
        LinkFaults(command_loss=2.0)
