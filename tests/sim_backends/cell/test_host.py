"""The emulated cell's controllers on one thread: each at its own rate, in order, isolated."""

import socket
import threading
import time
from pathlib import Path

import pytest

from drivers.abb_egm.codec import EgmCodec
from drivers.mavlink.framing import Framer
from drivers.mavlink.wire import new_mav
from drivers.stewart.hsp import HspCodec, decode_feedback
from drivers.stewart.protocol import CommandFrame
from hilmsg.errors import DecodeError
from hilmsg.stewart import StewartCommand
from sim_backends.cell.host import DeviceHost


class FakeDevice:
    def __init__(self, name: str, period_ns: int, log: list, fail_at: int | None = None):
        self.name, self.period_ns, self.log, self.fail_at = name, period_ns, log, fail_at
        self.next_ns = 0
        self.calls = 0
        self.failed: BaseException | None = None

    def clock_start(self) -> None:
        self.next_ns = time.monotonic_ns()

    def run_due(self) -> int:
        now = time.monotonic_ns()
        if now >= self.next_ns:
            self.calls += 1
            self.log.append(self.name)
            if self.fail_at is not None and self.calls == self.fail_at:
                raise RuntimeError(f"{self.name} broke")
            self.next_ns += self.period_ns
        return self.next_ns

    def watched(self):
        return []

    def on_readable(self) -> None:
        pass

    def fail(self, exc: BaseException) -> None:
        self.failed = exc


def test_each_device_runs_at_its_rate_in_order_and_a_failure_stops_only_it() -> None:
    log: list[str] = []
    a = FakeDevice("a", 4_000_000, log)
    b = FakeDevice("b", 4_000_000, log)
    c = FakeDevice("c", 10_000_000, log, fail_at=5)
    host = DeviceHost([a, b, c])
    host.start()
    try:
        time.sleep(0.4)
    finally:
        host.stop()
    assert not host.running
    assert 80 <= a.calls <= 110 and 80 <= b.calls <= 110  # 250 Hz for 0.4 s
    assert c.calls == 5 and isinstance(c.failed, RuntimeError)  # stopped at its failure
    # On their common clock a and b are due together: a first, every time.
    pairs = [x for x in log if x != "c"]
    assert all(pairs[i] == "a" and pairs[i + 1] == "b" for i in range(0, len(pairs) - 1, 2))


def test_a_detached_device_is_not_run_again() -> None:
    log: list[str] = []
    a = FakeDevice("a", 2_000_000, log)
    host = DeviceHost([a])
    host.start()
    try:
        time.sleep(0.05)
        host.detach(a)
        n = a.calls
        time.sleep(0.05)
        assert a.calls == n
    finally:
        host.stop()


@pytest.mark.integration
def test_the_cell_streams_all_three_protocols_from_one_thread(tmp_path: Path) -> None:
    """The emulated cell as ``hilgw emulate cell`` runs it, against plain peers: EGM at
    250 Hz (every datagram answered, the replies counted), Stewart feedback at 250 Hz,
    HIGHRES_IMU at 250 Hz; one device thread; stopped cleanly."""
    from gateway.cell import build_geometry
    from gateway.cell_files import emulated_cell_file
    from gateway.config import load_cell
    from gateway.emulated_cell import cell_emulator_config, udp_port_of
    from sim_backends.cell.emulator import EmulatedCell

    cfg = load_cell(emulated_cell_file(tmp_path))
    geom = build_geometry(cfg)
    egm = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    egm.bind(("127.0.0.1", cfg.robot.egm_port))
    egm.settimeout(0.2)
    rail = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the track task's own session
    rail.bind(("127.0.0.1", cfg.robot.track_egm_port))
    rail.settimeout(0.2)
    mav = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav.bind(("127.0.0.1", udp_port_of(cfg.mavlink.connection)))
    mav.settimeout(0.2)
    plat = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    plat.bind(("127.0.0.1", 0))
    plat.settimeout(0.2)
    before = {t.name for t in threading.enumerate()}
    cell = EmulatedCell(cell_emulator_config(cfg, geom), geom.robot)
    cell.start()
    counts = {"egm": 0, "track": 0, "imu": 0, "stewart": 0}
    stop = threading.Event()
    wrong: list[str] = []

    def egm_peer() -> None:  # ROB_1's session: six joints, no external axis
        codec = EgmCodec(linear_external=(True,))
        seq = 0
        while not stop.is_set():
            try:
                data, addr = egm.recvfrom(65536)
            except OSError:
                continue
            fb = codec.decode_robot_fast(data).feedback
            if fb is None or fb.joints_rad is None or fb.external:
                wrong.append(f"robot session: {fb}")
                continue
            seq += 1
            egm.sendto(
                codec.encode_sensor_joints(seq, 0, fb.joints_rad, (), (0.0,) * 6, None), addr
            )
            counts["egm"] += 1

    def track_peer() -> None:  # the track's session: externalJoints[0] only
        codec = EgmCodec(linear_external=(True,))
        seq = 0
        while not stop.is_set():
            try:
                data, addr = rail.recvfrom(65536)
            except OSError:
                continue
            fb = codec.decode_robot_fast(data).feedback
            if fb is None or fb.joints_rad or not fb.external:
                wrong.append(f"track session: {fb}")
                continue
            seq += 1
            rail.sendto(codec.encode_sensor_joints(seq, 0, (), fb.external, None, (0.0,)), addr)
            counts["track"] += 1

    def mav_peer() -> None:
        framer = Framer(new_mav(255, 190), datagram=True)
        while not stop.is_set():
            try:
                data, _ = mav.recvfrom(65536)
            except OSError:
                continue
            counts["imu"] += sum(m.get_type() == "HIGHRES_IMU" for m in framer.feed(data))

    def stewart_peer() -> None:
        codec = HspCodec()
        seq = 0
        lengths = tuple(cell.stewart.measured_lengths())
        while not stop.is_set():
            frame = CommandFrame(seq, time.monotonic_ns(), StewartCommand.HOLD, lengths_m=lengths)
            plat.sendto(codec.encode_command(frame), cell.stewart.address)
            seq += 1
            try:
                data, _ = plat.recvfrom(2048)
                decode_feedback(data)
                counts["stewart"] += 1
            except (OSError, DecodeError):
                continue

    peers = [
        threading.Thread(target=f, daemon=True)
        for f in (egm_peer, track_peer, mav_peer, stewart_peer)
    ]
    try:
        for p in peers:
            p.start()
        time.sleep(0.5)
        start = dict(counts)
        sent0 = cell.robot.status().sent
        time.sleep(2.0)
        got = {k: (counts[k] - start[k]) / 2.0 for k in counts}
        st = cell.robot.status()
        new_threads = {t.name for t in threading.enumerate()} - before
    finally:
        stop.set()
        for p in peers:
            p.join(1.0)
        cell.stop()
        for s in (egm, rail, mav, plat):
            s.close()
    assert new_threads & {"cell-devices"} and not new_threads & {
        "egm-robot",
        "stewart-emulator",
        "fc-emulator",
    }
    assert (st.sent - sent0) / 2.0 == pytest.approx(250.0, rel=0.1)
    assert not wrong, wrong[:3]
    assert got["egm"] == pytest.approx(250.0, rel=0.15)
    assert got["track"] == pytest.approx(250.0, rel=0.15)
    assert got["imu"] == pytest.approx(250.0, rel=0.15)
    assert got["stewart"] >= 100  # one command per feedback received: the peer is the clock
    assert st.replies > 0 and cell.robot.error is None and cell.stewart.error is None
    assert not cell.host.running
