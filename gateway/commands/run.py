"""``hilgw run``: the gateway service — supervisor, loop, drivers, the emulated cell, REST.

Examples::

    hilgw run                         # the emulated cell; serve REST + dashboard until Ctrl-C
    hilgw run --fly paper             # ... and fly the paper's scenario once, then keep serving
    hilgw run --fly paper --exit      # the README's main job: fly, report, stop
    hilgw run --config my-cell.toml   # a real cell (devices named in the file)

Multi-host (docs/operator.md, "Multi-host cell"): the robot PC runs
``hilgw run --role devices --config robot-pc.toml`` (the drivers and, if the file
names emulated devices, the emulated cell; no REST, no loop), the loop PC
``hilgw run --role gateway --config loop-pc.toml`` (REST, recorder, the loop),
both connected through ``hilgw router``.

Every run is recorded (MCAP) and reported (PNG + report.md) in its run folder
under the cell file's ``[recorder] dir``. Ctrl-C or SIGTERM stops everything in
a safe order (see gateway/supervisor.py).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

from gateway.config import CELLS_DIR, CellConfig, load_cell
from gateway.supervisor import ROLES, Supervisor
from hilmsg.bus import ZenohBus
from hilmsg.command import SEED_MAX
from hilmsg.errors import ConfigError, HilError, NotReady
from hilmsg.keys import Keys
from hilmsg.mission import MissionEvent, Phase
from hilmsg.signals import set_from_signal, wait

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
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="with --fly: the realisation (sea, dispersions, the loop's sensor noise; as "
        "hilgw montecarlo --seed; default 0, the nominal run)",
    )
    p.add_argument("--exit", action="store_true", help="with --fly: stop once it is over")
    p.add_argument("--timeout", type=float, default=300.0, help="with --fly: give up after N s")
    p.add_argument("--no-api", action="store_true", help="no REST API and dashboard")
    p.add_argument("--log-level", default="WARNING", help="gateway log level (children: logs/)")
    p.add_argument(
        "--role",
        choices=tuple(ROLES),
        default="all",
        help="all: the whole cell on this host (default); gateway: REST, recorder and the "
        "loop only; devices: the drivers and the emulated cell only (a multi-host cell)",
    )
    p.set_defaults(func=run)


class Flight:
    """The events of the run, printed as they come (bus callback)."""

    def __init__(self) -> None:
        self.events: list[MissionEvent] = []
        self.touchdown: MissionEvent | None = None
        # Set by the supervisor when a required process exits: the flight is over (a dead
        # loop never reports the end of the run; waiting for it would last until --timeout).
        self.fault = ""
        self.lock = threading.Lock()

    def on_event(self, m: MissionEvent, _t: int) -> None:
        with self.lock:
            self.events.append(m)
        if m.to_phase == Phase.TOUCHDOWN:
            self.touchdown = m
        print(f"  [{m.t_s:7.2f} s] {m.from_phase.name} → {m.to_phase.name}: {m.reason}", flush=True)


class Reports:
    """Writes the report of every closed recording on its own thread; remembers the last."""

    def __init__(self, cfg: CellConfig) -> None:
        self.cfg = cfg
        self.done = threading.Event()
        self.last: Any = None
        self.error = ""

    def on_closed(self, run_dir: Path) -> None:
        threading.Thread(target=self._write, args=(run_dir,), name="report", daemon=True).start()

    def _write(self, run_dir: Path) -> None:
        from gateway.cell import build_geometry
        from gateway.report import write_report

        try:
            geom = build_geometry(self.cfg)
            self.last = write_report(
                run_dir, robot_config=geom.robot_config, stewart_geometry=geom.platform
            )
        except Exception as exc:  # a report that fails must say so, not kill the gateway
            log.exception("report of %s failed", run_dir)
            self.error = f"report of {run_dir} failed: {exc}"
        finally:
            self.done.set()


class SupervisorTable:
    """The supervisor's children as the service's process table (names = liveliness tokens)."""

    def __init__(self, sup: Supervisor) -> None:
        self.sup = sup

    def processes(self) -> list[Any]:
        from gateway.service import ProcessInfo

        return [
            ProcessInfo(
                name=c.alive_token or c.name,
                pid=c.pid,
                running=c.running,
                exit_code=c.exit_code if c.exit_code is not None else _poll(c),
                required=c.required,
                restarts=c.restarts,
            )
            for c in self.sup.children
        ]


def _poll(child: Any) -> int | None:
    return None if child.proc is None else child.proc.poll()


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(message)s")
    # Zenoh's threads run the bus callbacks (recorder, service) under the interpreter lock:
    # hand it over within 0.5 ms so that they never hold up the cell's messages for long.
    sys.setswitchinterval(0.0005)
    try:
        cfg = load_cell(args.config)
    except ConfigError as exc:
        print(f"hilgw run: {exc}", file=sys.stderr)
        return 2
    from gateway.api import create_app, resolve_credentials
    from gateway.catalog import SpecCatalog
    from gateway.recorder import Recorder
    from gateway.service import GatewayService

    cell_file = (args.config or CELLS_DIR / "emulated.toml").resolve()
    session = time.strftime("%Y%m%d-%H%M%S")
    record_dir = Path(cfg.recorder.dir)
    logs = record_dir / f"session-{session}" / "logs"
    keys = Keys(cfg.cell.name)
    stop = threading.Event()

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        set_from_signal(stop)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    role = getattr(args, "role", "all")
    if not 0 <= getattr(args, "seed", 0) <= SEED_MAX:
        print(f"hilgw run: --seed must be in 0..{SEED_MAX}", file=sys.stderr)
        return 2
    if role == "devices":
        if args.fly:
            print("hilgw run: --fly needs the gateway (--role all or gateway)", file=sys.stderr)
            return 2
        return run_devices(cfg, cell_file, logs, stop)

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
    flight = Flight()
    bus.subscribe(keys.mission_events, MissionEvent, flight.on_event)
    reports = Reports(cfg)
    recorder = Recorder(
        bus,
        keys,
        record_dir,
        flush_period_s=cfg.recorder.flush_period_s,
        metadata={"cell": cfg.cell.name, "cell_file": str(cell_file)},
        on_closed=reports.on_closed,
    )
    service: GatewayService | None = None
    sup = Supervisor(cfg, cell_file, logs, only=ROLES[role])
    table = SupervisorTable(sup)

    def required_exit(name: str, code: int | None) -> None:
        print(f"hilgw run: {name} exited with code {code}: aborting the mission", file=sys.stderr)
        if service is not None:
            service.abort("supervisor", f"{name} exited ({code})")
        flight.fault = f"{name} exited with code {code}"

    sup.on_required_exit = required_exit
    bus.watch_alive(keys.alive_all, sup.on_alive)
    server = None
    code = 0
    try:
        recorder.attach()
        service = GatewayService(
            bus,
            keys,
            SpecCatalog(),
            required_processes=[c.alive_token for c in _specs(cfg, cell_file) if c.alive_token],
            required_devices=["robot", "stewart", "mavlink"],
            process_table=table,
            recorder=recorder,
            audit_path=record_dir / "audit.jsonl",
            record_after_abort_s=cfg.recorder.after_abort_s,
        )
        service.start()
        emu = ", ".join(cfg.emulated_devices) if cfg.any_emulated else "none"
        print(f"hilgw run: cell '{cfg.cell.name}' (emulated devices: {emu})", flush=True)
        if role == "gateway":
            print("hilgw run: role gateway: drivers and cell run on another host", flush=True)
        print(f"hilgw run: logs in {logs}, recordings and reports under {record_dir}", flush=True)
        sup.start()
        if not args.no_api:
            creds = resolve_credentials(cfg.api)
            app = create_app(service, cfg, credentials=creds, recorder=recorder)
            server = _serve(app, cfg)
            url = f"http://{cfg.api.host}:{cfg.api.port}/"
            print(f"hilgw run: dashboard {url}  (API docs {url}docs)", flush=True)
            if creds.source == "generated for this run":
                print(f"hilgw run: operator token (generated): {creds.token}", flush=True)
            else:
                print(f"hilgw run: operator token from {creds.source}", flush=True)
        if args.fly:
            code = fly(args, service, flight, reports, stop)
            if args.exit:
                return code
        print("hilgw run: serving; Ctrl-C stops the cell", flush=True)
        wait(stop)
        return code
    except HilError as exc:
        print(f"hilgw run: {exc}", file=sys.stderr)
        return 1
    finally:
        if service is not None:
            with contextlib.suppress(Exception):
                service.shutdown("hilgw run", "the gateway is stopping")
        time.sleep(0.2)
        stopped = sup.stop()
        print(
            "hilgw run: stopped " + ", ".join(f"{name} (exit {code})" for name, code in stopped),
            flush=True,
        )
        if server is not None:
            server.should_exit = True
        with contextlib.suppress(Exception):
            recorder.close()
        if service is not None:
            with contextlib.suppress(Exception):
                service.close()
        bus.close()


def run_devices(cfg: CellConfig, cell_file: Path, logs: Path, stop: threading.Event) -> int:
    """``--role devices``: the drivers and the emulated cell, joined to the gateway over Zenoh.

    The Zenoh session here only sees the drivers' liveliness (the emulated cell starts once
    they listen). A driver that exits is reported; the gateway sees its liveliness go and
    aborts the mission. Ctrl-C or SIGTERM stops the drivers (they hold / park), then the cell.
    """
    keys = Keys(cfg.cell.name)
    try:
        bus = ZenohBus(cfg.zenoh.bus_config())
    except Exception as exc:
        print(f"hilgw run: cannot open Zenoh {list(cfg.zenoh.listen)}: {exc}", file=sys.stderr)
        return 2
    sup = Supervisor(cfg, cell_file, logs, only=ROLES["devices"])
    failed: list[str] = []

    def required_exit(name: str, code: int | None) -> None:
        print(f"hilgw run: {name} exited with code {code}", file=sys.stderr, flush=True)
        failed.append(name)

    sup.on_required_exit = required_exit
    bus.watch_alive(keys.alive_all, sup.on_alive)
    try:
        emu = ", ".join(cfg.emulated_devices) if cfg.any_emulated else "none"
        print(
            f"hilgw run: role devices, cell '{cfg.cell.name}' (emulated devices: {emu}), "
            f"Zenoh {list(cfg.zenoh.connect) or list(cfg.zenoh.listen)}, logs in {logs}",
            flush=True,
        )
        sup.start()
        print("hilgw run: devices started; Ctrl-C stops them", flush=True)
        wait(stop)
        return 1 if failed else 0
    finally:
        stopped = sup.stop()
        print(
            "hilgw run: stopped " + ", ".join(f"{name} (exit {code})" for name, code in stopped),
            flush=True,
        )
        bus.close()


def _specs(cfg: CellConfig, cell_file: Path) -> list[Any]:
    from gateway.supervisor import child_specs

    return child_specs(cfg, cell_file)


def _serve(app: Any, cfg: CellConfig) -> Any:
    """uvicorn on the configured address (loopback by default), on a thread."""
    import uvicorn

    config = uvicorn.Config(
        app,
        host=cfg.api.host,
        port=cfg.api.port,
        log_level="warning",
        ws="websockets-sansio",
        lifespan="off",
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 10.0
    while not server.started and thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.05)
    if not server.started:
        raise ConfigError(
            f"the REST API could not start on {cfg.api.host}:{cfg.api.port} (port in use?)"
        )
    return server


def fly(
    args: argparse.Namespace,
    service: Any,
    flight: Flight,
    reports: Reports,
    stop: threading.Event,
) -> int:
    """Select, wait until ready, arm through the service, follow to the end, report."""
    deadline = time.monotonic() + args.timeout
    who = "hilgw run --fly"
    seed = getattr(args, "seed", 0)
    seeded = f" (seed {seed})" if seed else ""
    print(f"hilgw run: selecting '{args.fly}'{seeded} and waiting for the cell...", flush=True)
    selected = False
    shown: list[str] = []
    last_show = 0.0
    while not stop.is_set():
        if time.monotonic() > deadline:
            print(f"hilgw run: not ready after {args.timeout:.0f} s: {shown}", file=sys.stderr)
            return 1
        if not selected:
            try:
                service.select_scenario(args.fly, {}, who, seed)
                selected = True
            except NotReady:
                pass
        status = service.status()
        lp = status.loop
        if (
            lp is not None
            and lp.scenario == args.fly
            and lp.scenario_check not in ("", "checking", "no scenario selected")
        ):
            print(f"hilgw run: scenario not flyable: {lp.scenario_check}", file=sys.stderr)
            return 1
        if selected and not status.unmet:
            break
        if status.unmet != shown and time.monotonic() - last_show > 2.0:
            shown, last_show = status.unmet, time.monotonic()
            print(f"  waiting: {'; '.join(shown)}", flush=True)
        time.sleep(0.1)
    else:
        return 130
    try:
        service.arm(who)
    except NotReady as exc:
        print(f"hilgw run: arm refused: {exc}", file=sys.stderr)
        return 1
    print("hilgw run: armed", flush=True)
    armed_seen = False
    while not stop.is_set():
        if flight.fault:
            print(f"hilgw run: flight aborted: {flight.fault}", file=sys.stderr)
            return 1
        if time.monotonic() > deadline:
            print("hilgw run: timed out during the flight: aborting", file=sys.stderr)
            service.abort(who, "timeout")
            return 1
        lp = service.status().loop
        if lp is not None and lp.fresh:  # a stale status (a stalled loop) decides nothing
            if lp.armed:
                armed_seen = True
            elif armed_seen:
                break
        # A flight lasts seconds to minutes: its end is seen within a quarter second (each
        # look builds the whole status: at 10 Hz the main thread's own CPU in flight).
        stop.wait(0.25)
    st = service.status()
    ok = flight.touchdown is not None and st.phase != Phase.ABORT.name
    print(f"hilgw run: {'TOUCHDOWN' if ok else 'no touchdown'} (phase {st.phase})", flush=True)
    if wait(reports.done, 60.0) and reports.last is not None:
        r = reports.last
        print(f"hilgw run: report {r.report_md}", flush=True)
        summary = {
            "scenario": args.fly,
            "seed": seed,
            "touchdown": flight.touchdown is not None,
            "touchdown_t_s": None if flight.touchdown is None else flight.touchdown.t_s,
            "final_phase": st.phase,
            "events": [
                {"t_s": e.t_s, "from": e.from_phase.name, "to": e.to_phase.name, "reason": e.reason}
                for e in flight.events
            ],
            "report": str(r.report_md),
            "metrics": r.metrics,
        }
        (Path(r.run_dir) / "flight.json").write_text(json.dumps(summary, indent=2, default=str))
    else:
        print(f"hilgw run: no report: {reports.error or 'not written within 60 s'}", flush=True)
        ok = False
    return 0 if ok else 1
