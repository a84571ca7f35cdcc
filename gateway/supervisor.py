"""The supervisor: starts the cell's processes, watches them, stops them in a safe order.

Processes (each its own OS process, joined over Zenoh; see ARCHITECTURE.md):

* ``cell``    ``hilgw emulate cell``  only when the cell file names emulated devices
* ``egm``     ``hilgw driver egm``
* ``stewart`` ``hilgw driver stewart``
* ``mavlink`` ``hilgw driver mavlink``
* ``loop``    ``hilgw loop``

Start order: the drivers (the EGM and HSP servers must answer the controllers'
first datagrams), then, once each driver holds its liveliness token (it is
listening; at most ``driver_wait_s``), the emulated cell and the loop. Stop order is the
reverse of what moves things: first the loop is told to abort and stopped
(the drivers then see stale targets and hold), then the drivers (which ramp
down and hold / park on SIGTERM), then the emulated cell. A process that
exits on its own is reported at once; a *required* one makes the supervisor
publish an ABORT (the remaining drivers hold) and mark the cell not ready.
No process is restarted behind the operator's back.

Each child's output goes to ``<run dir>/logs/<name>.log``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from gateway.config import CellConfig
from gateway.parent import ENV as PARENT_ENV

log = logging.getLogger("hilgw.supervisor")

# The liveliness token each child declares (hil/<cell>/alive/<token>).
ALIVE_TOKENS = {
    "loop": "loop",
    "egm": "egm",
    "stewart": "stewart_driver",
    "mavlink": "mavlink",
}


@dataclass
class Child:
    name: str
    argv: list[str]
    required: bool
    proc: subprocess.Popen[bytes] | None = None
    started_s: float = 0.0
    exit_code: int | None = None
    log_path: Path | None = None
    restarts: int = 0
    alive_token: str | None = None
    alive: bool = False
    reported: bool = False

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid


# The emulated devices stand for machines of their own (a robot controller is a hard real-time
# system): above every gateway thread (loop 50, EGM endpoint 30), so that their clocks do not
# wait behind the gateway on a shared host. They use ~30 % of a core (docs/deployment.md).
EMULATED_CELL_PRIORITY = 60


def hilgw_argv() -> list[str]:
    """How to start ``hilgw`` again: this interpreter and this package (no PATH lookup)."""
    return [sys.executable, "-m", "gateway.cli"]


def child_specs(cfg: CellConfig, cell_file: Path) -> list[Child]:
    """The processes of a cell, with the arguments their commands take."""
    base = hilgw_argv()
    zc = cfg.zenoh.child_bus_config().connect
    bus_args = ["--cell", cfg.cell.name]
    for ep in zc:
        bus_args += ["--zenoh-connect", ep]
    children: list[Child] = []
    if cfg.any_emulated:
        cell = [*base, "emulate", "cell", "--config", str(cell_file)]
        if cfg.loop.realtime:
            cell += ["--rt-priority", str(EMULATED_CELL_PRIORITY)]
        children.append(Child("cell", cell, required=True))
    r = cfg.robot
    lo, hi = r.track_travel_m
    egm = [
        *base,
        "driver",
        "egm",
        "--bind",
        r.egm_bind,
        "--port",
        str(r.egm_port),
        "--controller",
        r.controller_host,
        "--stale-ms",
        str(r.stale_ms),
        # The joint limits of the cell's variant, from the table the loop plans with.
        "--variant",
        r.variant,
        "--accel-ramp-s",
        str(r.accel_ramp_s),
        *bus_args,
    ]
    if r.feedback_every_datagram:
        egm += ["--stream-feedback-ms", "0"]
    if r.track_session == "separate_task":
        egm += ["--track-port", str(r.track_egm_port)]
    if r.track:
        egm += [
            "--track-min-m",
            str(lo),
            "--track-max-m",
            str(hi),
            "--track-speed-mps",
            str(r.track_speed_mps),
            "--track-accel-mps2",
            str(r.track_accel_mps2),
        ]
    else:
        egm.append("--no-track")
    children.append(Child("egm", egm, required=True, alive_token=ALIVE_TOKENS["egm"]))
    s = cfg.stewart
    stewart = [
        *base,
        "driver",
        "stewart",
        "--controller",
        f"{s.controller_host}:{s.controller_port}",
        "--rate",
        str(s.rate_hz),
        "--status-every",
        "0",
        *bus_args,
    ]
    children.append(Child("stewart", stewart, required=True, alive_token=ALIVE_TOKENS["stewart"]))
    m = cfg.mavlink
    mav = [
        *base,
        "driver",
        "mavlink",
        "--connection",
        m.connection,
        "--status-every",
        "0",
        *(["--sim-seed"] if m.emulated else []),
        *bus_args,
    ]
    children.append(Child("mavlink", mav, required=True, alive_token=ALIVE_TOKENS["mavlink"]))
    children.append(
        Child(
            "loop",
            [*base, "loop", "--config", str(cell_file)],
            required=True,
            alive_token=ALIVE_TOKENS["loop"],
        )
    )
    return children


# What each host of a multi-host cell runs (``hilgw run --role``, docs/operator.md): the loop
# PC the loop (beside the gateway itself), the robot PC the drivers and the emulated cell.
ROLES: dict[str, tuple[str, ...] | None] = {
    "all": None,
    "gateway": ("loop",),
    "devices": ("egm", "stewart", "mavlink", "cell"),
}


@dataclass
class Supervisor:
    cfg: CellConfig
    cell_file: Path
    log_dir: Path
    on_required_exit: Callable[[str, int | None], None] = lambda _name, _code: None
    # Start only these children (None: every one of the cell's; see ROLES).
    only: tuple[str, ...] | None = None
    children: list[Child] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)
    _watcher: threading.Thread | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def start(self) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        specs = child_specs(self.cfg, self.cell_file)
        if self.only is not None:
            specs = [c for c in specs if c.name in self.only]
        rank = {"egm": 0, "stewart": 1, "mavlink": 2, "cell": 3, "loop": 4}
        self.children = sorted(specs, key=lambda c: rank.get(c.name, 5))
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        # Each child asks for SIGTERM when this process dies (gateway/parent.py): a killed
        # gateway must not leave the loop flying and the drivers streaming unsupervised.
        env[PARENT_ENV] = str(os.getpid())
        for c in self.children:
            if c.name in ("cell", "loop"):
                # The emulated robot gives up after its EGM CommTimeout (1 s) without a
                # driver: on a loaded host a driver may take seconds to import and bind.
                self._wait_drivers(self.driver_wait_s)
            c.log_path = self.log_dir / f"{c.name}.log"
            out = c.log_path.open("ab")
            c.proc = subprocess.Popen(
                c.argv,
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=env,
                # Ctrl-C reaches the supervisor only: it stops the children in order.
                start_new_session=True,
            )
            out.close()
            c.started_s = time.monotonic()
            log.info("started %s (pid %d), log %s", c.name, c.proc.pid, c.log_path)
        self._watcher = threading.Thread(target=self._watch, name="supervisor", daemon=True)
        self._watcher.start()

    # How long start() waits for the drivers' liveliness (they are listening) before it
    # starts the emulated cell and the loop anyway.
    driver_wait_s: float = 30.0

    def _wait_drivers(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        drivers = [c for c in self.children if c.name in ("egm", "stewart", "mavlink")]
        while time.monotonic() < deadline:
            with self._lock:
                pending = [c.name for c in drivers if c.running and not c.alive]
            if not pending:
                return
            time.sleep(0.05)
        log.warning("drivers not alive after %.0f s: %s; starting the rest", timeout_s, pending)

    def on_alive(self, key: str, alive: bool) -> None:
        token = key.rsplit("/", 1)[-1]
        with self._lock:
            for c in self.children:
                if c.alive_token == token:
                    c.alive = alive

    def _watch(self) -> None:
        while not self._stop.wait(0.1):
            for c in self.children:
                if c.proc is None or c.reported:
                    continue
                code = c.proc.poll()
                if code is not None:
                    c.exit_code = code
                    c.reported = True
                    if not self._stop.is_set():
                        log.error("%s exited with code %s (see %s)", c.name, code, c.log_path)
                        if c.required:
                            self.on_required_exit(c.name, code)

    def child(self, name: str) -> Child | None:
        return next((c for c in self.children if c.name == name), None)

    def stop(self, timeout_s: float = 6.0) -> list[tuple[str, int | None]]:
        """Loop first, then drivers, then the emulated cell; (name, exit code) each. Idempotent."""
        self._stop.set()
        order = ["loop", "egm", "stewart", "mavlink", "cell"]
        for name in order:
            c = self.child(name)
            if c is None or not c.running or c.proc is None:
                continue
            with contextlib.suppress(ProcessLookupError):
                c.proc.send_signal(signal.SIGTERM)
            try:
                c.exit_code = c.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %.0f s: killed", c.name, timeout_s)
                with contextlib.suppress(ProcessLookupError):
                    c.proc.kill()
                c.exit_code = c.proc.wait()
            log.info("stopped %s (exit %s)", c.name, c.exit_code)
        return [(name, c.exit_code) for name in order if (c := self.child(name)) is not None]
