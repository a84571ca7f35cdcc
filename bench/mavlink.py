"""``hilgw bench mavlink``: MAVLink ingest throughput and wire-to-Zenoh latency.

Two parts, reported together:

1. **In-process baselines** (one core, no I/O), on the same pre-packed stream of
   HIGHRES_IMU frames: pymavlink's own ``parse_buffer``, the driver's
   resynchronising :class:`~drivers.mavlink.framing.Framer`, and the whole
   :class:`~drivers.mavlink.session.MavlinkSession` (frame, decode, convert,
   stamp), as messages per second and as ratios to pymavlink.
2. **The driver as deployed**: ``hilgw driver mavlink`` in its own process on
   ``udpin:127.0.0.1:<OS-chosen port>``, publishing on Zenoh to a subscriber in
   this process (another Zenoh session, tcp on loopback).

   * *Latency*: HIGHRES_IMU sent one per datagram at ``--rate`` Hz for
     ``--duration`` s; each carries its index in ``xacc`` (exact in float32) and
     the send time is taken just before ``sendto``; the subscriber's callback
     takes the arrival time first thing, on the same ``CLOCK_MONOTONIC``.
     ``wire_to_zenoh_us`` = arrival − send: socket, framing, decoding,
     conversion, clock alignment, encoding, Zenoh put, loopback TCP, Zenoh
     receive. Sender, driver and subscriber share the 2-core VM.
   * *Throughput*: ``--messages`` frames in datagrams of ``--batch`` frames,
     sent as fast as a window of ``--window`` un-acknowledged messages allows
     (acknowledged = seen by the subscriber), so the figure is what the
     driver sustains without loss rather than how fast the kernel drops.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from typing import Any

import numpy as np

from bench._stats import summary_us

DESCRIPTION = "MAVLink ingest throughput (msg/s) and wire-to-Zenoh latency (median, p99)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate", type=float, default=1000.0, help="latency phase, Hz")
    parser.add_argument("--duration", type=float, default=5.0, help="latency phase, s")
    parser.add_argument("--messages", type=int, default=60_000, help="throughput phase, count")
    parser.add_argument("--batch", type=int, default=10, help="frames per datagram (throughput)")
    parser.add_argument("--window", type=int, default=2000, help="messages in flight (throughput)")
    parser.add_argument("--baseline-messages", type=int, default=20_000)


# --- part 1: in-process ----------------------------------------------------------------------


def _imu_frames(n: int, start_index: int = 0) -> list[bytes]:
    from drivers.mavlink import codec
    from drivers.mavlink.framing import pack
    from drivers.mavlink.wire import new_mav

    mav = new_mav(1, 1)
    return [
        pack(
            mav,
            codec.highres_imu_msg(
                1_000_000 + 4000 * (start_index + i),
                (float(start_index + i), 0.0, 9.8),
                (0.0, 0.0, 0.0),
                1e5,
                30.0,
            ),
        )
        for i in range(n)
    ]


def _rate(n: int, f: Any) -> float:
    t0 = time.perf_counter()
    f()
    return n / (time.perf_counter() - t0)


def baselines(n: int) -> dict[str, float]:
    from drivers.mavlink.config import MavlinkConfig
    from drivers.mavlink.framing import Framer, pack
    from drivers.mavlink.session import MavlinkSession
    from drivers.mavlink.wire import mavlink, new_mav

    frames = _imu_frames(n)
    chunks = [b"".join(frames[i : i + 10]) for i in range(0, n, 10)]

    def pymavlink_parse() -> None:
        p = new_mav(255, 191)
        for c in chunks:
            p.parse_buffer(c)

    def framer() -> None:
        f = Framer(new_mav(255, 191), datagram=True)
        for c in chunks:
            f.feed(c)

    session = MavlinkSession(MavlinkConfig(), datagram=True)
    hb = pack(new_mav(1, 1), mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3))
    session.feed(hb, 0)

    def full_session() -> None:
        t = 1_000_000_000
        for c in chunks:
            session.feed(c, t)
            t += 40_000_000

    # Interleaved rounds, medians: the VM is shared, so compare within a round.
    rounds = [
        (_rate(n, pymavlink_parse), _rate(n, framer), _rate(n, full_session)) for _ in range(7)
    ]
    r = np.asarray(rounds)
    med = np.median(r, axis=0)
    return {
        "pymavlink_parse_buffer_msgs_per_s": round(float(med[0])),
        "framer_msgs_per_s": round(float(med[1])),
        "session_msgs_per_s": round(float(med[2])),
        "framer_vs_pymavlink_ratio": round(float(np.median(r[:, 1] / r[:, 0])), 3),
        "session_vs_pymavlink_ratio": round(float(np.median(r[:, 2] / r[:, 0])), 3),
    }


# --- part 2: the driver process --------------------------------------------------------------


def _free_tcp_port() -> int:
    # Zenoh cannot report the port it bound, so the subscriber's listen port is chosen here.
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class _Arrivals:
    def __init__(self, capacity: int) -> None:
        self.rx_ns = np.zeros(capacity, dtype=np.int64)
        self.count = 0
        self.first = threading.Event()

    def on_imu(self, msg: Any, rx_ns: int) -> None:
        i = int(msg.accel_B_mps2[0])
        if 0 <= i < self.rx_ns.size and self.rx_ns[i] == 0:
            self.rx_ns[i] = rx_ns
            self.count += 1
        self.first.set()


def run(args: argparse.Namespace) -> dict[str, Any]:
    from importlib import metadata

    from drivers.mavlink.framing import pack
    from drivers.mavlink.wire import mavlink, new_mav
    from hilmsg.bus import BusConfig, ZenohBus
    from hilmsg.keys import Keys
    from hilmsg.sensors import ImuSample

    result: dict[str, Any] = {}
    result.update(baselines(args.baseline_messages))

    n_lat = round(args.rate * args.duration)
    warm = 200
    lat_base = warm
    thr_base = lat_base + n_lat
    capacity = thr_base + args.messages
    arrivals = _Arrivals(capacity)
    keys = Keys("bench")
    zport = _free_tcp_port()
    bus = ZenohBus(BusConfig(listen=(f"tcp/127.0.0.1:{zport}",)))
    bus.subscribe(keys.sensor("imu"), ImuSample, arrivals.on_imu)
    cmd = [
        sys.executable, "-m", "gateway.cli", "driver", "mavlink",
        "--connection", "udpin:127.0.0.1:0", "--cell", keys.cell,
        "--zenoh-listen", "tcp/127.0.0.1:0", "--zenoh-connect", f"tcp/127.0.0.1:{zport}",
        "--status-every", "0", "--no-timesync",
    ]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"}
    )
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert proc.stderr is not None
        m = re.search(r"bound 127\.0\.0\.1:(\d+)", proc.stderr.readline())
        if m is None:
            raise RuntimeError("the driver did not report its UDP port")
        dest = ("127.0.0.1", int(m.group(1)))
        mav = new_mav(1, 1)
        hb = mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3)

        # Warm-up: until the driver follows us and Zenoh has matched the subscriber.
        warm_frames = _imu_frames(warm)
        deadline = time.monotonic() + 30.0
        while not arrivals.first.is_set():
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("no sample from the driver within 30 s")
            sock.sendto(pack(mav, hb), dest)
            for f in warm_frames[:20]:
                sock.sendto(f, dest)
            arrivals.first.wait(0.2)

        # Latency: one frame per datagram at a fixed rate, absolute deadlines.
        frames = _imu_frames(n_lat, lat_base)
        send_ns = np.zeros(capacity, dtype=np.int64)
        period = 1e9 / args.rate
        t0 = time.monotonic_ns() + 10_000_000
        next_hb = t0
        for k, f in enumerate(frames):
            due = t0 + round(k * period)
            while True:
                left = due - time.monotonic_ns()
                if left <= 0:
                    break
                if left > 300_000:
                    time.sleep((left - 200_000) * 1e-9)
            if due >= next_hb:
                sock.sendto(pack(mav, hb), dest)
                next_hb += 1_000_000_000
            send_ns[lat_base + k] = time.monotonic_ns()
            sock.sendto(f, dest)
        deadline = time.monotonic() + 5.0
        while arrivals.count < warm + n_lat and time.monotonic() < deadline:
            time.sleep(0.01)
        idx = np.arange(lat_base, lat_base + n_lat)
        got = arrivals.rx_ns[idx] > 0
        lat = arrivals.rx_ns[idx][got] - send_ns[idx][got]
        result.update(summary_us(lat, "wire_to_zenoh"))
        result["latency_samples"] = int(got.sum())
        result["latency_lost"] = int(n_lat - got.sum())

        # Throughput: batches, bounded window of un-acknowledged messages.
        frames = _imu_frames(args.messages, thr_base)
        batches = [b"".join(frames[i : i + args.batch]) for i in range(0, len(frames), args.batch)]
        before = arrivals.count
        t_start = time.monotonic_ns()
        sent = 0
        for b in batches:
            while sent - (arrivals.count - before) > args.window:
                time.sleep(0)
            sock.sendto(b, dest)
            sent += args.batch
        deadline = time.monotonic() + 10.0
        while arrivals.count - before < args.messages and time.monotonic() < deadline:
            time.sleep(0.005)
        rx = arrivals.rx_ns[thr_base:capacity]
        rx = rx[rx > 0]
        received = int(rx.size)
        span_s = (int(rx.max()) - t_start) * 1e-9 if received else float("nan")
        result["ingest_msgs_per_s"] = round(received / span_s) if received else 0
        result["ingest_loss_ratio"] = round(1.0 - received / args.messages, 5)
    finally:
        sock.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5.0)
        if proc.stderr is not None:
            proc.stderr.close()
        bus.close()
    result.update(
        {
            "rate_hz": args.rate,
            "duration_s": args.duration,
            "messages": args.messages,
            "batch": args.batch,
            "window": args.window,
            "driver_exit_code": proc.returncode,
            "python": sys.version.split()[0],
            "pymavlink": metadata.version("pymavlink"),
            "zenoh": metadata.version("eclipse-zenoh"),
        }
    )
    return result
