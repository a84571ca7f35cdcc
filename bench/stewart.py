"""``hilgw bench stewart``: the Stewart driver streaming to the emulator over UDP on loopback.

Set-up: the emulator runs in its own process (``--inprocess``: a thread of this
one); this process runs the real driver (its own thread, the real codec and UDP
transport) and a stand-in loop that publishes deck-like sine targets at 250 Hz
on the in-memory bus. The last 20 % of the run the loop publishes hostile
targets (NaN, jumps, beyond the stroke) to show what the limits do.

Figures (all on CLOCK_MONOTONIC, one host):

* ``stream_latency_us``: the driver calling ``sendto`` for a command → the
  emulator's ``recvfrom`` returning it, matched by sequence number (one way).
* ``cycle_latency_us``: the command's timestamp (taken at the start of the
  driver cycle that built it) → the emulator's receipt: adds the cycle's own
  decision and encoding time.
* ``echo_latency_us``: ``sendto`` → the driver receiving the first feedback
  that echoes that sequence; includes waiting for the emulator's next
  feedback slot (up to one feedback period), so it is not a round-trip time.
* ``period_jitter_us_p99``: p99 of |arrival period − nominal period| at the
  emulator (what the controller sees); ``send_period_jitter_us_p99`` the same
  at the driver's ``sendto``.
* ``raw_udp_latency_us``: the same loopback path with bare sockets (no codec,
  no driver), measured in the same run: the ratio is the stack's share.
* ``process_cpu_cores``: this process's CPU time over the measured window per
  second (the driver's threads and the stand-in loop; the emulator's too with
  ``--inprocess``).
* ``limit_violations``: samples beyond stroke, speed or acceleration, counted
  by the independent audit at the driver (before sending) and at the emulator
  (on receipt), summed; ``refused_targets`` the hostile targets refused.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import socket
import struct
import sys
import threading
import time
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from bench._stats import summary_us

DESCRIPTION = "Stewart driver → emulator over UDP: stream latency, jitter, limit violations"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate", type=float, default=250.0, help="stream rate, Hz")
    parser.add_argument("--duration", type=float, default=10.0, help="measured seconds")
    parser.add_argument("--mode", choices=("length", "dof"), default="length")
    parser.add_argument("--feedback-rate", type=float, default=250.0, help="emulator's, Hz")
    parser.add_argument(
        "--inprocess", action="store_true", help="run the emulator as a thread of this process"
    )
    from drivers.stewart.driver import DriverConfig

    parser.add_argument(
        "--spin-us",
        type=float,
        default=DriverConfig().spin_us,
        help="driver's spin before deadlines (default: the driver's, %(default)s)",
    )
    parser.add_argument("--raw-packets", type=int, default=1000, help="bare-UDP baseline size")
    parser.add_argument(
        "--switch-interval-us",
        type=float,
        default=None,
        help="sys.setswitchinterval for this process (CPython's default is 5000 µs)",
    )
    parser.add_argument(
        "--no-geometry-check", action="store_true", help="targets: skip the FK + pose check"
    )


# --------------------------------------------------------------------------- emulator side


def _emulator_main(conn: Connection, rate_hz: float, feedback_rate_hz: float) -> None:
    """Child process: serve, then hand back the receipt logs."""
    from sim_backends.stewart.controller import ControllerParams
    from sim_backends.stewart.emulator import EmulatorConfig, StewartEmulator

    emu = StewartEmulator(
        EmulatorConfig(
            feedback_rate_hz=feedback_rate_hz,
            controller=ControllerParams(audit_period_s=1.0 / rate_hz, latency_window=10**6),
        )
    )
    raw = _RawSink()
    emu.start()
    conn.send((emu.address, raw.address))
    conn.recv()  # "stop"
    emu.stop()
    raw.close()
    s = emu.stats()
    conn.send(
        {
            "rx_log": emu.rx_log(),
            "raw_log": raw.log,
            "limit_violations": s.limit_violations,
            "last_violation": s.last_violation,
            "accepted": s.accepted,
            "rx_errors": s.rx_errors,
            "error": repr(emu.error) if emu.error else "",
        }
    )


class _RawSink:
    """A bare UDP receiver logging (seq, rx_ns) of 72-byte datagrams: the baseline."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.address = self.sock.getsockname()
        self.log: list[tuple[int, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(128)
            except (TimeoutError, OSError):
                continue
            self.log.append((struct.unpack_from(">I", data, 4)[0], time.monotonic_ns()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()


class _InProcess:
    """The emulator as a thread, with the child's interface."""

    def __init__(self, rate_hz: float, feedback_rate_hz: float) -> None:
        from sim_backends.stewart.controller import ControllerParams
        from sim_backends.stewart.emulator import EmulatorConfig, StewartEmulator

        self.emu = StewartEmulator(
            EmulatorConfig(
                feedback_rate_hz=feedback_rate_hz,
                controller=ControllerParams(audit_period_s=1.0 / rate_hz, latency_window=10**6),
            )
        )
        self.raw = _RawSink()
        self.emu.start()

    def finish(self) -> dict[str, Any]:
        self.emu.stop()
        self.raw.close()
        s = self.emu.stats()
        return {
            "rx_log": self.emu.rx_log(),
            "raw_log": self.raw.log,
            "limit_violations": s.limit_violations,
            "last_violation": s.last_violation,
            "accepted": s.accepted,
            "rx_errors": s.rx_errors,
            "error": repr(self.emu.error) if self.emu.error else "",
        }


# --------------------------------------------------------------------------- driver side


class _RecordingTransport:
    """The real UDP transport, logging (seq, t) just before each ``sendto``."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.log: list[tuple[int, int]] = []

    @property
    def rx_foreign(self) -> int:
        return int(self.inner.rx_foreign)

    @property
    def tx_errors(self) -> int:
        return int(self.inner.tx_errors)

    @property
    def local_address(self) -> tuple[str, int]:
        return self.inner.local_address  # type: ignore[no-any-return]

    def fileno(self) -> int:
        return int(self.inner.fileno())

    def send(self, data: bytes) -> None:
        self.log.append((struct.unpack_from(">I", data, 4)[0], time.monotonic_ns()))
        self.inner.send(data)

    def receive(self) -> tuple[bytes, int] | None:
        return self.inner.receive()  # type: ignore[no-any-return]

    def close(self) -> None:
        self.inner.close()


def _targets(bus: Any, cell: str, stop: threading.Event, hostile_after_ns: list[float]) -> None:
    """Stand-in loop: deck-like motion (two sines per leg) at 250 Hz, then hostile input."""
    from controller.stewart_kinematics import StewartGeometry
    from drivers.stewart.safety import default_park_lengths
    from hilmsg.keys import Keys
    from hilmsg.stewart import StewartCommand, StewartLegTarget

    geom = StewartGeometry.example_lab()
    base = default_park_lengths(geom)[0] + 0.06  # near park: short engage ramp
    pub = bus.publisher(Keys(cell).stewart_leg_targets, StewartLegTarget)
    t0 = time.monotonic_ns()
    nxt = t0
    seq = 0
    rng = np.random.default_rng(7)
    while not stop.is_set():
        now = time.monotonic_ns()
        t = (now - t0) * 1e-9
        lengths, speeds = [], []
        for i in range(6):
            ph = i * math.pi / 3
            a1, w1, a2, w2 = 0.02, 2 * math.pi * 0.3, 0.005, 2 * math.pi * 1.1
            lengths.append(base + a1 * math.sin(w1 * t + ph) + a2 * math.sin(w2 * t + 2 * ph))
            speeds.append(a1 * w1 * math.cos(w1 * t + ph) + a2 * w2 * math.cos(w2 * t + 2 * ph))
        if now >= hostile_after_ns[0]:
            kind = seq % 50
            if kind == 0:
                lengths[int(rng.integers(6))] = math.nan
            elif kind < 5:
                lengths = [x + 0.05 for x in lengths]  # a 50 mm jump, 4 targets long
            elif kind == 10:
                lengths[0] = 1.9  # beyond the stroke
        pub.put(
            StewartLegTarget(now, seq, tuple(lengths), tuple(speeds), StewartCommand.ENGAGE)  # type: ignore[arg-type]
        )
        seq += 1
        nxt += 4_000_000
        stop.wait(max(0.0, (nxt - time.monotonic_ns()) * 1e-9))


def _raw_baseline(addr: tuple[str, int], n: int, rate_hz: float) -> list[tuple[int, int]]:
    """Send ``n`` bare 72-byte datagrams at the stream rate; returns (seq, t_send)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = []
    period = round(1e9 / rate_hz)
    nxt = time.monotonic_ns()
    payload = bytearray(72)
    try:
        for seq in range(n):
            struct.pack_into(">I", payload, 4, seq)
            sent.append((seq, time.monotonic_ns()))
            sock.sendto(payload, addr)
            nxt += period
            time.sleep(max(0.0, (nxt - time.monotonic_ns()) * 1e-9))
    finally:
        sock.close()
    return sent


def _one_way(sent: list[tuple[int, int]], received: list[tuple[int, int]]) -> list[int]:
    """Receipt − send by sequence number (first session of each sequence only)."""
    t_send: dict[int, int] = {}
    for seq, t in sent:
        t_send.setdefault(seq, t)
    return [rx - t_send[seq] for seq, rx in received if seq in t_send]


def _jitter_us_p99(times_ns: list[int], period_ns: int) -> float:
    if len(times_ns) < 3:
        return float("nan")
    dev = np.abs(np.diff(np.asarray(times_ns, dtype=np.int64)) - period_ns) / 1e3
    return round(float(np.percentile(dev, 99)), 3)


def run(args: argparse.Namespace) -> dict[str, Any]:
    rate = float(args.rate)
    switch_before = sys.getswitchinterval()
    if args.switch_interval_us is not None:
        sys.setswitchinterval(args.switch_interval_us * 1e-6)
    try:
        return _run(args, rate)
    finally:
        sys.setswitchinterval(switch_before)


def _run(args: argparse.Namespace, rate: float) -> dict[str, Any]:
    from drivers.stewart.driver import DriverConfig, DriverMode, StewartDriver
    from drivers.stewart.protocol import WireMode
    from drivers.stewart.safety import SafetyParams
    from drivers.stewart.transport import UdpTransport
    from hilmsg.bus import InMemoryBus

    if args.inprocess:
        local = _InProcess(rate, args.feedback_rate)
        addr, raw_addr = local.emu.address, local.raw.address
        child = None
        conn = None
    else:
        ctx = mp.get_context("spawn")
        conn, child_conn = ctx.Pipe()
        child = ctx.Process(
            target=_emulator_main, args=(child_conn, rate, args.feedback_rate), daemon=True
        )
        child.start()
        deadline = time.monotonic() + 30.0
        while not conn.poll(0.1):
            if not child.is_alive() or time.monotonic() > deadline:
                child.kill()
                raise RuntimeError(f"the emulator process did not start (exit {child.exitcode})")
        addr, raw_addr = conn.recv()
    raw_sent = _raw_baseline(raw_addr, args.raw_packets, rate)

    cfg = DriverConfig(
        controller=addr,
        cell="bench",
        rate_hz=rate,
        mode=WireMode.DOF if args.mode == "dof" else WireMode.LENGTH,
        spin_us=min(args.spin_us, 0.5e6 / rate),
        safety=SafetyParams(
            ramp_speed_mps=0.25, ramp_accel_mps2=2.0, check_geometry=not args.no_geometry_check
        ),
    )
    bus = InMemoryBus()
    transport = _RecordingTransport(UdpTransport(cfg.controller, cfg.local))
    driver = StewartDriver(cfg, bus, transport=transport)
    stop = threading.Event()
    hostile_after = [math.inf]  # set once engaged: the last 20 % of the measured window
    loop = threading.Thread(target=_targets, args=(bus, cfg.cell, stop, hostile_after), daemon=True)
    driver.activate()
    loop.start()
    try:
        deadline = time.monotonic() + 10.0
        while driver.stats().mode != DriverMode.TRACKING:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the driver did not engage: {driver.stats().reason}")
            time.sleep(0.01)
        t_begin = time.monotonic_ns()
        hostile_after[0] = t_begin + 0.8 * args.duration * 1e9
        echo_before = len(driver.stats().echo_latency_us)
        cpu_begin = time.process_time_ns()
        time.sleep(args.duration)
        t_end = time.monotonic_ns()
        cpu_ns = time.process_time_ns() - cpu_begin
    finally:
        stop.set()
        loop.join(timeout=2.0)
        stats = driver.stats()
        driver.close()
        if conn is not None and child is not None:
            conn.send("stop")
            result = conn.recv() if conn.poll(30.0) else {}
            child.join(timeout=5.0)
        else:
            result = local.finish()

    sent = [(s, t) for s, t in transport.log if t_begin <= t <= t_end]
    rx_log = [
        (seq, stamp, rx) for seq, stamp, rx in result.get("rx_log", []) if t_begin <= rx <= t_end
    ]
    stream = _one_way(sent, [(seq, rx) for seq, _stamp, rx in rx_log])
    cycle = [rx - stamp for _seq, stamp, rx in rx_log]
    raw = _one_way(raw_sent, result.get("raw_log", []))
    echo_ns = [round(x * 1e3) for x in stats.echo_latency_us[echo_before:]]
    period_ns = round(1e9 / rate)
    out: dict[str, Any] = {
        "rate_hz": rate,
        "mode": args.mode,
        "emulator": "thread" if args.inprocess else "process",
        "duration_s": round((t_end - t_begin) * 1e-9, 3),
        "switch_interval_us": round(sys.getswitchinterval() * 1e6, 1),
        "geometry_check": not args.no_geometry_check,
        "commands_sent": len(sent),
        "commands_received": len(rx_log),
    }
    out.update(summary_us(stream, "stream_latency"))
    out.update(summary_us(cycle, "cycle_latency"))
    out.update(summary_us(echo_ns, "echo_latency"))
    out.update(summary_us(raw, "raw_udp_latency"))
    out["period_jitter_us_p99"] = _jitter_us_p99([rx for _s, _st, rx in rx_log], period_ns)
    out["send_period_jitter_us_p99"] = _jitter_us_p99([t for _s, t in sent], period_ns)
    med_raw = out.get("raw_udp_latency_us_median", float("nan"))
    med_stream = out.get("stream_latency_us_median", float("nan"))
    out["stream_to_raw_udp_median_ratio"] = (
        round(med_stream / med_raw, 3) if med_raw and med_raw > 0 else float("nan")
    )
    # This process's CPU over the measured window: the driver and the stand-in loop (with
    # the emulator in its own process, the driver's share; with --inprocess, the emulator's too).
    out["process_cpu_cores"] = round(cpu_ns / (t_end - t_begin), 4)
    out["limit_violations"] = int(stats.audit_violations) + int(result.get("limit_violations", 0))
    out["refused_targets"] = stats.refused_targets
    out["skipped_slots"] = stats.skipped_slots
    out["feedback_lost"] = stats.feedback_lost
    out["rx_bad"] = stats.rx_bad + int(result.get("rx_errors", 0))
    if result.get("last_violation"):
        out["last_violation"] = result["last_violation"]
    if result.get("error"):
        out["emulator_error"] = result["error"]
    if driver.error is not None:
        out["driver_error"] = repr(driver.error)
    return out
