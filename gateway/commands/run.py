"""``hilgw run``: the gateway service — supervisor, loop, drivers, the emulated cell, REST.

Examples::

    hilgw run                         # the emulated cell; serve until Ctrl-C
    hilgw run --fly paper             # ... and fly the paper's scenario once, then report
    hilgw run --fly paper --exit      # the README's main job: fly, report, stop
    hilgw run --config my-cell.toml   # a real cell (devices named in the file)

Ctrl-C or SIGTERM stops everything in a safe order (see gateway/supervisor.py).
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType

from gateway.config import CELLS_DIR, load_cell
from gateway.supervisor import Supervisor
from hilmsg.bus import ZenohBus
from hilmsg.command import CommandKind, MissionCommand
from hilmsg.errors import ConfigError, HilError
from hilmsg.health import DeviceHealth, HealthState
from hilmsg.keys import Keys
from hilmsg.loop import LoopState, LoopStatus
from hilmsg.mission import MissionEvent, Phase

log = logging.getLogger("hilgw.run")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "run",
        help="the gateway service with its loop, drivers and (emulated) cell",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", type=Path, default=None, help="cell file (default: emulated cell)")
    p.add_argument("--fly", metavar="SCENARIO", default=None, help="select, arm and fly it once")
    p.add_argument("--exit", action="store_true", help="with --fly: stop once it is over")
    p.add_argument("--timeout", type=float, default=300.0, help="with --fly: give up after N s")
    p.add_argument("--run-dir", type=Path, default=None, help="default runs/run-<time>")
    p.add_argument("--log-level", default="INFO")
    p.set_defaults(func=run)


class Watch:
    """What the command line shows of the cell: status, events, health (bus callbacks)."""

    def __init__(self) -> None:
        self.status: LoopStatus | None = None
        self.state: LoopState | None = None
        self.health: dict[str, DeviceHealth] = {}
        self.events: list[MissionEvent] = []
        self.touchdown: MissionEvent | None = None
        self.lock = threading.Lock()
        self.changed = threading.Event()

    def on_status(self, m: LoopStatus, _t: int) -> None:
        self.status = m
        self.changed.set()

    def on_state(self, m: LoopState, _t: int) -> None:
        self.state = m

    def on_health(self, m: DeviceHealth, _t: int) -> None:
        self.health[m.device] = m

    def on_event(self, m: MissionEvent, _t: int) -> None:
        with self.lock:
            self.events.append(m)
        if m.to_phase == Phase.TOUCHDOWN:
            self.touchdown = m
        print(f"  [{m.t_s:7.2f} s] {m.from_phase.name} → {m.to_phase.name}: {m.reason}", flush=True)
        self.changed.set()


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(message)s")
    try:
        cfg = load_cell(args.config)
    except ConfigError as exc:
        print(f"hilgw run: {exc}", file=sys.stderr)
        return 2
    cell_file = (args.config or CELLS_DIR / "emulated.toml").resolve()
    run_dir: Path = args.run_dir or Path("runs") / f"run-{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir.mkdir(parents=True, exist_ok=True)
    keys = Keys(cfg.cell.name)
    stop = threading.Event()

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    try:
        bus = ZenohBus(cfg.zenoh.bus_config())
    except Exception as exc:
        print(
            f"hilgw run: cannot open the cell's Zenoh endpoint {list(cfg.zenoh.listen)}: {exc}\n"
            "  Is another gateway running on this cell? Stop it, or set [zenoh] listen in the "
            "cell file.",
            file=sys.stderr,
        )
        return 2
    seq = [0]
    cmd_pub = bus.publisher(keys.mission_command, MissionCommand)

    def command(kind: CommandKind, scenario: str = "", reason: str = "") -> None:
        seq[0] += 1
        cmd_pub.put(
            MissionCommand(time.monotonic_ns(), seq[0], kind, scenario, "", "hilgw run", reason)
        )

    def required_exit(name: str, code: int | None) -> None:
        command(CommandKind.ABORT, reason=f"{name} exited ({code})")
        print(f"hilgw run: {name} exited with code {code}: mission aborted", file=sys.stderr)

    watch = Watch()
    bus.subscribe(keys.loop_status, LoopStatus, watch.on_status)
    bus.subscribe(keys.health_all, DeviceHealth, watch.on_health)
    bus.subscribe(keys.mission_events, MissionEvent, watch.on_event)
    sup = Supervisor(cfg, cell_file, run_dir / "logs", on_required_exit=required_exit)
    bus.watch_alive(keys.alive_all, sup.on_alive)
    code = 0
    try:
        print(
            f"hilgw run: cell '{cfg.cell.name}' "
            f"({'emulated: ' + ', '.join(cfg.emulated_devices) if cfg.any_emulated else 'real'})"
            f", run folder {run_dir}",
            flush=True,
        )
        sup.start()
        if args.fly:
            code = fly(args, watch, command, stop, run_dir)
            if args.exit:
                return code
        print("hilgw run: serving; Ctrl-C stops the cell", flush=True)
        while not stop.wait(0.5):
            pass
        return code
    except HilError as exc:
        print(f"hilgw run: {exc}", file=sys.stderr)
        return 1
    finally:
        command(CommandKind.SHUTDOWN, reason="the gateway is stopping")
        time.sleep(0.2)
        sup.stop()
        bus.close()


def fly(
    args: argparse.Namespace,
    watch: Watch,
    send: Callable[..., None],
    stop: threading.Event,
    run_dir: Path,
) -> int:
    """Select, wait until ready, arm, follow the phases to the end; 0 when it touched down."""
    deadline = time.monotonic() + args.timeout
    print(f"hilgw run: selecting '{args.fly}' and waiting for the cell...", flush=True)
    selected_at = 0.0
    while not stop.is_set():
        if time.monotonic() > deadline:
            print("hilgw run: timed out waiting for the cell to be ready", file=sys.stderr)
            return 1
        st = watch.status
        if st is None:
            time.sleep(0.1)
            continue
        if st.scenario != args.fly and time.monotonic() - selected_at > 1.0:
            send(CommandKind.SELECT_SCENARIO, args.fly)
            selected_at = time.monotonic()
        if st.scenario == args.fly and st.scenario_check == "" and _devices_ok(watch):
            break
        if st.scenario == args.fly and st.scenario_check not in ("", "checking"):
            print(f"hilgw run: scenario not flyable: {st.scenario_check}", file=sys.stderr)
            return 1
        time.sleep(0.1)
    print("hilgw run: devices ready, scenario reachable: arming", flush=True)
    send(CommandKind.ARM, args.fly, "hilgw run --fly")
    armed_seen = False
    while not stop.is_set():
        if time.monotonic() > deadline:
            print("hilgw run: timed out during the flight", file=sys.stderr)
            send(CommandKind.ABORT, reason="timeout")
            return 1
        st = watch.status
        if st is not None:
            if st.armed:
                armed_seen = True
            if st.last_refusal and not armed_seen:
                print(f"hilgw run: arm refused: {st.last_refusal}", file=sys.stderr)
                return 1
            if armed_seen and not st.armed:
                break
        watch.changed.wait(0.2)
        watch.changed.clear()
    st = watch.status
    ok = watch.touchdown is not None and st is not None and st.phase != Phase.ABORT
    summary = {
        "scenario": args.fly,
        "touchdown": watch.touchdown is not None,
        "touchdown_t_s": None if watch.touchdown is None else watch.touchdown.t_s,
        "final_phase": None if st is None else st.phase.name,
        "detail": None if st is None else st.detail,
        "missed_deadlines": None if st is None else st.missed_deadlines,
        "lateness_us_p99": None if st is None else st.lateness_us_p99,
        "events": [
            {"t_s": e.t_s, "from": e.from_phase.name, "to": e.to_phase.name, "reason": e.reason}
            for e in watch.events
        ],
    }
    (run_dir / "flight.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"hilgw run: {'TOUCHDOWN' if ok else 'no touchdown'}; summary in {run_dir}/flight.json")
    return 0 if ok else 1


def _devices_ok(watch: Watch) -> bool:
    need = ("robot", "stewart", "mavlink")
    return all(
        d in watch.health and watch.health[d].state in (HealthState.OK, HealthState.DEGRADED)
        for d in need
    )
