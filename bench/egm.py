"""``hilgw bench egm``: EGM reply latency at 250 Hz, our driver against abb-robot-client's loop.

Measured from the robot side, as a controller sees it: the emulated controller
stamps each ``EgmRobot`` as it leaves and the first ``EgmSensor`` that comes
back (it busy-waits for the reply, so the stamp is the arrival, not its own
wake-up). A *missed* reply is a robot datagram with no answer before the next
one left; *late* is an answer after 1 ms.

Three processes besides this one:

* ``hilgw driver egm`` (our driver, on Zenoh as deployed), streaming targets
  from a 250 Hz target publisher (``python -m bench.egm --publish-targets``);
* the peer: abb-robot-client's ``EGM`` class in the plain loop a Python user
  writes (``receive_from_robot`` → ``send_to_robot``), ``python -m bench.egm --peer``.
  Its only change: it binds 127.0.0.1 instead of every interface;
* the floor (``floor_…`` keys): the least a sensor can do in Python on this
  machine, ``python -m bench.egm --floor PRIORITY``: a blocking ``recvfrom``, a
  reply built from a header and a body encoded once, ``sendto``, at our
  driver's SCHED_FIFO priority with the garbage collector off. What it misses
  and how late it answers is the machine's, not a driver's.

The emulated controller runs here and drives one sensor at a time, in
alternating chunks (ours, peer, floor, floor, peer, ours, …) so all see the same
machine load. Defaults: 60 s each; ``--soak``: 10 minutes each (not for CI).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from bench._stats import summary_us

DESCRIPTION = (
    "EGM reply latency (robot datagram in → sensor datagram out): ours vs abb-robot-client"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration-s", type=float, default=60.0, help="per client (default 60)")
    parser.add_argument("--soak", action="store_true", help="10 minutes per client")
    parser.add_argument("--chunk-s", type=float, default=5.0, help="alternate every N s")
    from drivers.abb_egm.cli import RT_PRIORITY, SPIN_US

    parser.add_argument(
        "--spin-us", type=float, default=SPIN_US, help="our driver's --spin-us (its default)"
    )
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=RT_PRIORITY,
        help="our driver's --rt-priority (its default; 0: normal scheduling)",
    )
    parser.add_argument(
        "--robot-rt-priority",
        type=int,
        default=20,
        help="SCHED_FIFO priority of the emulated controller, the instrument (0: off)",
    )
    parser.add_argument(
        "--robot-spin-us",
        type=float,
        default=0.0,
        help="the emulated controller busy-waits this long for each reply (default 0: it "
        "sleeps; at SCHED_FIFO a spinning instrument starves a sensor sharing its core)",
    )
    parser.add_argument("--no-peer", action="store_true", help="measure our driver only")
    parser.add_argument("--no-floor", action="store_true", help="without the machine's floor")
    parser.add_argument("--no-zenoh", action="store_true", help="driver without the bus (holds)")


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _spawn(cmd: Sequence[str], pattern: str) -> tuple[subprocess.Popen[str], int]:
    proc = subprocess.Popen(
        list(cmd),
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.stdout is not None
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        m = re.search(pattern, line)
        if m:
            return proc, int(m.group(1))
    _stop(proc)
    raise RuntimeError(f"{cmd[:5]} did not start (no line matching {pattern!r})")


def _stop(proc: subprocess.Popen[str]) -> str:
    """Terminate (SIGTERM: a clean stop), wait, and return what it printed after start-up."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5.0)
    out = ""
    if proc.stdout is not None:
        out = proc.stdout.read()
        proc.stdout.close()
    return out


def _driver_summary(text: str) -> dict[str, float]:
    """The driver's own rx → tx figures from its exit line (``hilgw driver egm: summary``)."""
    out: dict[str, float] = {}
    for key in (
        "reply_us_median", "reply_us_p99", "late_replies", "rx", "tx", "refused", "prepared",
    ):  # fmt: skip
        m = re.search(rf"\b{key} ([0-9.]+)", text)
        if m:
            out[f"driver_internal_{key}"] = float(m.group(1))
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    from sim_backends.abb_robot.emulator import EmulatedRobot, RobotEmulatorConfig
    from sim_backends.abb_robot.model import MotionParams

    duration = 600.0 if args.soak else float(args.duration_s)
    chunk = max(1.0, min(float(args.chunk_s), duration))
    rounds = max(1, math.ceil(duration / chunk))
    py = sys.executable
    procs: list[subprocess.Popen[str]] = []
    motion = MotionParams(
        max_speed_deviation_rad_s=math.radians(100.0), max_speed_deviation_mps=1.0, cond_time_s=1e9
    )
    base = RobotEmulatorConfig(
        motion=motion,
        reply_spin_s=args.robot_spin_us * 1e-6,
        latency_samples=2_000_000,
        rt_priority=args.robot_rt_priority,
    )
    results: dict[str, dict[str, list[int]]] = {
        "ours": {"lat": [], "missed": [], "sent": []},
        "peer": {"lat": [], "missed": [], "sent": []},
        "floor": {"lat": [], "missed": [], "sent": []},
    }
    load_start = os.getloadavg()[0]
    driver: subprocess.Popen[str] | None = None
    driver_log = ""
    try:
        zport = _free_tcp_port()
        cmd = [py, "-m", "gateway.cli", "driver", "egm", "--port", "0", "--cell", "bench",
               "--log-level", "WARNING", "--spin-us", str(args.spin_us),
               "--rt-priority", str(args.rt_priority)]  # fmt: skip
        cmd += ["--no-bus"] if args.no_zenoh else ["--zenoh-listen", f"tcp/127.0.0.1:{zport}"]
        driver, driver_port = _spawn(cmd, r"udp 127\.0\.0\.1:(\d+)")
        if not args.no_zenoh:
            pub, _ = _spawn(
                [py, "-m", "bench.egm", "--publish-targets", f"tcp/127.0.0.1:{zport}"],
                r"publishing (\d+)",
            )
            procs.append(pub)
        ports = {"ours": driver_port}
        if not args.no_peer:
            peer, peer_port = _spawn([py, "-m", "bench.egm", "--peer"], r"peer on (\d+)")
            procs.append(peer)
            ports["peer"] = peer_port
        if not args.no_floor:
            prio = str(max(args.rt_priority, 0))
            floor, floor_port = _spawn([py, "-m", "bench.egm", "--floor", prio], r"floor on (\d+)")
            procs.append(floor)
            ports["floor"] = floor_port
        order = [name for name in ("ours", "peer", "floor") if name in ports]
        for i in range(rounds):
            for name in order if i % 2 == 0 else order[::-1]:
                robot = EmulatedRobot(replace(base, sensor_port=ports[name]))
                robot.start()
                time.sleep(chunk)
                st = robot.status()
                robot.close()
                lat = robot.reply_latencies_ns()
                results[name]["lat"].extend(lat[10:])  # past each session's first datagrams
                results[name]["missed"].append(st.missed_replies)
                results[name]["sent"].append(st.sent)
    finally:
        for proc in reversed(procs):
            _stop(proc)
        if driver is not None:
            driver_log = _stop(driver)
    internal = _driver_summary(driver_log)

    def side(name: str, prefix: str) -> dict[str, Any]:
        lat = results[name]["lat"]
        out: dict[str, Any] = summary_us(lat, f"{prefix}reply")
        out[f"{prefix}missed_replies"] = sum(results[name]["missed"])
        out[f"{prefix}late_replies"] = sum(1 for v in lat if v > 1_000_000)
        out[f"{prefix}robot_datagrams"] = sum(results[name]["sent"])
        return out

    report: dict[str, Any] = {
        "duration_s_per_client": duration,
        "rate_hz": 1.0 / base.period_s,
        "chunks_per_client": rounds,
        "driver_spin_us": args.spin_us,
        "driver_rt_priority": args.rt_priority,
        "robot_rt_priority": args.robot_rt_priority,
        "robot_spin_us": args.robot_spin_us,
        "driver_on_zenoh": not args.no_zenoh,
        "load_average_at_start": round(load_start, 2),
    }
    report.update(side("ours", ""))
    report.update(internal)
    if not args.no_peer:
        report.update(side("peer", "peer_"))
        if report["reply_us_median"] > 0:
            report["peer_over_ours_median"] = round(
                report["peer_reply_us_median"] / report["reply_us_median"], 3
            )
            report["peer_over_ours_p99"] = round(
                report["peer_reply_us_p99"] / report["reply_us_p99"], 3
            )
    if not args.no_floor:
        report.update(side("floor", "floor_"))
        for q in ("median", "p99"):
            if report[f"floor_reply_us_{q}"] > 0:
                ratio = report[f"reply_us_{q}"] / report[f"floor_reply_us_{q}"]
                report[f"ours_over_floor_{q}"] = round(ratio, 3)
    report.update(criteria(report))
    return report


# The criteria, each against the figure measured in the same run (the machine's floor
# or the peer), so that a noisy host moves both sides of each comparison.
TARGETS = {
    "missed_replies_over_floor_max": 1,  # missed_replies <= floor_missed_replies + 1
    "reply_p99_over_floor_p99_max": 1.5,  # reply_us_p99 <= 1.5 x floor_reply_us_p99
}


def criteria(report: dict[str, Any]) -> dict[str, Any]:
    """One boolean per criterion the run could judge, and ``targets_met`` (all of them)."""
    out: dict[str, Any] = {"targets": dict(TARGETS)}
    met: list[bool] = []
    if "floor_missed_replies" in report:
        ok = report["missed_replies"] <= (
            report["floor_missed_replies"] + TARGETS["missed_replies_over_floor_max"]
        )
        out["missed_replies_within_floor_plus_1"] = ok
        met.append(ok)
    if report.get("floor_reply_us_p99", 0) > 0:
        ok = report["reply_us_p99"] <= (
            TARGETS["reply_p99_over_floor_p99_max"] * report["floor_reply_us_p99"]
        )
        out["reply_p99_within_1_5_floor"] = ok
        met.append(ok)
    if report.get("peer_reply_us_p99", 0) > 0:
        ok = (
            report["reply_us_median"] < report["peer_reply_us_median"]
            and report["reply_us_p99"] < report["peer_reply_us_p99"]
        )
        out["faster_than_peer"] = ok  # median and p99 both
        met.append(ok)
    out["targets_met"] = bool(met) and all(met)
    return out


# --- helper processes (python -m bench.egm --peer | --publish-targets ENDPOINT) ----------------


def _stop_on_signal() -> threading.Event:
    """Set on SIGTERM (the bench's clean stop) or Ctrl-C."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    return stop


def _peer_main() -> int:
    """abb-robot-client's EGM in a plain loop: receive, answer with the measured joints."""
    from abb_robot_client.egm import EGM

    class LoopbackEGM(EGM):  # type: ignore[misc]
        def __init__(self) -> None:  # the base binds ("", port): every interface
            self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.socket.bind(("127.0.0.1", 0))
            self.send_sequence_number = 0
            self.egm_addr = None
            self.count = 0

    egm = LoopbackEGM()
    stop = _stop_on_signal()
    print(f"peer on {egm.socket.getsockname()[1]}", flush=True)
    while not stop.is_set():
        ok, state = egm.receive_from_robot(timeout=0.1)
        if ok and state.joint_angles is not None:
            egm.send_to_robot(state.joint_angles, external_joints=state.external_axes)
    egm.close()
    return 0


def _floor_main(priority: int) -> int:
    """The least a sensor can do: answer each datagram at once with a fixed joint target."""
    import gc

    from drivers.abb_egm.codec import EgmCodec

    codec = EgmCodec()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.1)
    stop = _stop_on_signal()
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as exc:
            print(f"floor: SCHED_FIFO {priority} unavailable ({exc})", file=sys.stderr)
    gc.disable()
    print(f"floor on {sock.getsockname()[1]}", flush=True)
    body: bytes | None = None
    seqno = 0
    while not stop.is_set():
        try:
            data, addr = sock.recvfrom(65535)
        except TimeoutError:
            continue
        if body is None:  # hold the robot where it is (the bench starts every session there)
            fb = codec.decode_robot(data).feedback
            if fb is None or fb.joints_rad is None:
                continue
            body = codec.encode_sensor_joints_body(fb.joints_rad, fb.external or ())
        seqno += 1
        sock.sendto(codec.sensor_header(seqno, seqno * 4) + body, addr)
    sock.close()
    return 0


def _publish_main(endpoint: str) -> int:
    """The loop's stand-in: 250 Hz joint targets on Zenoh (a slow sine on A1)."""
    from hilmsg.bus import BusConfig, ZenohBus
    from hilmsg.keys import Keys
    from hilmsg.robot import RobotJointTarget, Verdict
    from sim_backends.abb_robot.emulator import RobotEmulatorConfig

    q0 = RobotEmulatorConfig().initial_joints_rad
    track0 = RobotEmulatorConfig().initial_track_m
    stop = _stop_on_signal()
    bus = ZenohBus(BusConfig(connect=(endpoint,)))
    try:
        pub = bus.publisher(Keys("bench").robot_joint_targets, RobotJointTarget)
        print("publishing 250", flush=True)
        period = 4_000_000
        t0 = next_ns = time.monotonic_ns()
        seq = 0
        w = 2 * math.pi * 0.2
        while not stop.is_set():
            t = (next_ns - t0) * 1e-9
            a = 0.05 * math.sin(w * t)
            seq += 1
            q = (q0[0] + a, *q0[1:])
            qd = (0.05 * w * math.cos(w * t), 0.0, 0.0, 0.0, 0.0, 0.0)
            pub.put(RobotJointTarget(next_ns, seq, q, track0, qd, 0.0, Verdict.REACHABLE, False))
            next_ns += period
            delay = (next_ns - time.monotonic_ns()) * 1e-9
            if delay > 0:
                stop.wait(delay)
            else:
                next_ns = time.monotonic_ns()
    finally:
        bus.close()
    return 0


if __name__ == "__main__":
    if len(sys.argv) >= 2 and sys.argv[1] == "--peer":
        raise SystemExit(_peer_main())
    if len(sys.argv) >= 3 and sys.argv[1] == "--floor":
        raise SystemExit(_floor_main(int(sys.argv[2])))
    if len(sys.argv) >= 3 and sys.argv[1] == "--publish-targets":
        raise SystemExit(_publish_main(sys.argv[2]))
    raise SystemExit(
        "usage: python -m bench.egm --peer | --floor PRIORITY | --publish-targets ENDPOINT"
    )
