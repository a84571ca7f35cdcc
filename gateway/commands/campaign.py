"""``hilgw campaign --scenario X --runs N``: N seeds flown through one running cell, on the
head's sensors, then the same seeds in simulation; the cell against the simulation.

The campaign starts the cell as ``hilgw run`` would, from ``--config CELL`` (default: the
emulated cell, on free loopback ports) with ``[loop] ideal_sensors = false`` and its
recordings in the campaign folder, or drives a cell already running (``--api URL``, the
operator token in ``$HILGW_TOKEN``). Per seed, as an operator would over REST: reset,
select with the seed, wait for ``ready``, arm, follow the flight to its end, take the
loop's result (``GET /api/results``: the flight in a simulated run's terms). A seed the
cell refuses (its pre-arm check) is reported with the reason and the campaign goes on.
Then each seed is flown in simulation (``hilgw montecarlo``'s flight, after the cell's
flights: the cell has the machine to itself while it flies) and compared.

The folder (``--out``, default ``runs/campaign-<scenario>-<time>``) holds ``cell.toml``
(what ran), ``flights/`` (each flight's recording and report), ``runs.jsonl`` (per seed:
the cell's result, the simulation's and their difference), ``summary.json`` (``hilgw
montecarlo``'s keys for the cell's flights, the cell's own: aborts by reason, robot lag,
driver reply time; ``sim``; ``cell_vs_sim_…``; printed by ``--json``), ``report.md`` and
its figures. Progress on stderr. Exit status 0 when every seed was flown (landed or not),
1 when the cell could not fly the campaign, 2 for a bad command line.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

from controller.scenario_spec import load_scenario
from gateway.parent import ENV as PARENT_ENV
from hilmsg.command import SEED_MAX
from hilmsg.errors import ConfigError

TERMINAL = ("HOLD", "ABORT", "TOUCHDOWN", "FOLLOW")  # phases a finished flight rests in


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "campaign",
        help="fly N seeds through one running cell on the head's sensors; compare with simulation",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scenario", default="paper", help="built-in name (default paper)")
    p.add_argument("--runs", type=int, default=20, help="number of seeds (default 20)")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--config", type=Path, default=None, help="cell file (default: emulated)")
    p.add_argument("--api", default=None, help="a running cell's REST URL (no cell started)")
    p.add_argument("--out", type=Path, default=None, help="campaign folder")
    p.add_argument("--json", action="store_true", help="print the summary JSON on stdout")
    p.add_argument("--no-sim", action="store_true", help="the cell's flights only")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument(
        "--flight-timeout", type=float, default=300.0, help="give up on one flight after N s"
    )
    p.set_defaults(func=run)


def _say(text: str) -> None:
    sys.stderr.write(f"hilgw campaign: {text}\n")
    sys.stderr.flush()


class CampaignError(Exception):
    """The cell cannot fly the campaign (it is not up, refuses every command, ...)."""


def _cell_file(args: argparse.Namespace, out: Path) -> tuple[Path, int, str]:
    """The campaign's copy of the cell file (on the sensors, recording into ``out``):
    (path, REST port, operator token)."""
    from gateway.cell_files import emulated_cell_file, write_cell_file
    from gateway.config import CellConfig

    flights = str((out / "flights").resolve())
    if args.config is None:
        path = emulated_cell_file(
            out, cell="campaign", loop={"ideal_sensors": False}, recorder={"dir": flights}
        )
        raw = tomllib.loads(path.read_text())
    else:
        try:
            raw = tomllib.loads(args.config.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"{args.config}: {exc}") from exc
        raw.setdefault("loop", {})["ideal_sensors"] = False
        raw.setdefault("recorder", {})["dir"] = flights
        api = raw.get("api", {})
        if isinstance(api, dict) and api.get("token_file"):
            api["token_file"] = str(Path(str(api["token_file"])).resolve())
        path = write_cell_file(raw, out / "cell.toml")
    cfg = CellConfig.model_validate(raw)
    token, _where = cfg.api.resolve_token()
    if cfg.api.token is None and cfg.api.token_file is None:
        if not cfg.api.token_env:
            raise ConfigError("the cell file gives the REST API no token source (api.token_env)")
        token = os.environ.get(cfg.api.token_env) or token
        os.environ[cfg.api.token_env] = token  # the cell started below takes it from there
    return path, cfg.api.port, token


def _stop_on_sigterm() -> None:
    """SIGTERM stops the campaign as Ctrl-C does: its cell is stopped in order."""

    def on_term(_sig: int, _frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)


def run(args: argparse.Namespace) -> int:
    _stop_on_sigterm()
    try:
        spec = load_scenario(args.scenario)
    except ConfigError as exc:
        _say(str(exc))
        return 2
    if args.runs < 1 or not 0 <= args.seed <= SEED_MAX - args.runs:
        _say(f"--runs must be ≥ 1 and the seeds within 0..{SEED_MAX}")
        return 2
    if args.api and args.config:
        _say("--api drives a running cell: its cell file is its own (no --config)")
        return 2
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out: Path = args.out or Path("runs") / f"campaign-{spec.name}-{stamp}"
    out.mkdir(parents=True, exist_ok=True)
    command = "hilgw campaign " + shlex.join(sys.argv[2:] if len(sys.argv) > 2 else [])
    seeds = list(range(args.seed, args.seed + args.runs))
    proc: subprocess.Popen[bytes] | None = None
    t0 = time.perf_counter()
    try:
        if args.api:
            url = args.api.rstrip("/")
            token = os.environ.get("HILGW_TOKEN", "")
            if not token:
                _say("--api needs the operator token in $HILGW_TOKEN")
                return 2
        else:
            path, port, token = _cell_file(args, out)
            url = f"http://127.0.0.1:{port}"
            log = (out / "run.log").open("w")
            _say(f"starting the cell ({path}; its log: {out / 'run.log'})")
            # The cell stops when the campaign dies, even by SIGKILL (gateway/parent.py).
            proc = subprocess.Popen(
                [sys.executable, "-m", "gateway.cli", "run", "--config", str(path)],
                stdout=log,
                stderr=subprocess.STDOUT,
                env={**os.environ, PARENT_ENV: str(os.getpid())},
            )
        flights = _fly_all(url, token, spec.name, seeds, args.flight_timeout, proc)
    except (CampaignError, ConfigError) as exc:
        _say(f"cannot fly the campaign: {exc}")
        return 1
    except KeyboardInterrupt:
        _say("interrupted")
        return 130
    finally:
        if proc is not None:
            _say("stopping the cell")
            proc.terminate()
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    wall = time.perf_counter() - t0
    cell_runs = [f["result"] for f in flights if f.get("result") is not None]
    sim_runs = None
    if not args.no_sim:
        sim_runs = _simulate(spec, [r["seed"] for r in cell_runs])
    from gateway.campaign import report_markdown, summarize_campaign

    summary, rows = summarize_campaign(spec, cell_runs, sim_runs, wall, flights)
    summary["campaign_dir"] = str(out)
    figures: list[str] = []
    if not args.no_plots and cell_runs:
        from gateway.plots import campaign_figures

        figures = [p.name for p in campaign_figures(spec.name, cell_runs, sim_runs, out)]
    summary["figures"] = figures
    with (out / "runs.jsonl").open("w") as f:
        sim_by_seed = {r["seed"]: r for r in sim_runs or []}
        diff_by_seed = {r["seed"]: r for r in rows}
        for fl in flights:
            s = fl["seed"]
            line = {**fl, "sim": sim_by_seed.get(s), "diff": diff_by_seed.get(s)}
            f.write(json.dumps(line, default=str) + "\n")
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    (out / "report.md").write_text(report_markdown(spec, summary, rows, flights, figures, command))
    if args.json:
        json.dump(summary, sys.stdout, indent=2, default=str)
        sys.stdout.write("\n")
    _say(
        f"{summary['successes']}/{len(seeds)} landed on the cell"
        + (f", {summary['sim']['successes']}/{len(sim_runs)} in simulation" if sim_runs else "")
        + f"; report {out / 'report.md'}"
    )
    return 0 if len(cell_runs) + len(summary["flights_refused"]) == len(seeds) else 1


def _simulate(spec: Any, seeds: list[int]) -> list[dict[str, Any]]:
    from controller.closed_loop import warm_up
    from gateway.commands.montecarlo import run_parallel

    if not seeds:
        return []
    _say(f"flying the {len(seeds)} seeds in simulation")
    warm_up()
    runs, _wall, _jobs = run_parallel(spec, seeds, 0)
    return runs


def _fly_all(
    url: str,
    token: str,
    scenario: str,
    seeds: list[int],
    flight_timeout_s: float,
    proc: subprocess.Popen[bytes] | None,
) -> list[dict[str, Any]]:
    import httpx

    auth = {"Authorization": f"Bearer {token}", "X-Operator": "hilgw campaign"}
    with httpx.Client(base_url=url, timeout=10.0) as api:
        _wait_up(api, proc)
        flights = []
        for i, seed in enumerate(seeds):
            _say(f"seed {seed} ({i + 1}/{len(seeds)})")
            flights.append(_fly_one(api, auth, scenario, seed, flight_timeout_s, proc))
            f = flights[-1]
            res = f.get("result") or {}
            verdict = f.get("refused") or ("landed" if res.get("success") else res.get("outcome"))
            _say(f"  seed {seed}: {verdict}")
        return flights


def _wait_up(api: Any, proc: subprocess.Popen[bytes] | None, timeout_s: float = 180.0) -> None:
    import httpx

    deadline = time.monotonic() + timeout_s
    while True:
        if proc is not None and proc.poll() is not None:
            raise CampaignError(f"hilgw run exited with {proc.returncode} (see run.log)")
        try:
            if api.get("/healthz").status_code == 200:
                return
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            raise CampaignError(f"the REST API did not come up within {timeout_s:.0f} s")
        time.sleep(0.5)


def _post(api: Any, path: str, auth: dict[str, str], body: Any = None) -> Any:
    r = api.post(path, json=body, headers=auth)
    if r.status_code in (401, 403):
        raise CampaignError(f"{path}: {r.status_code} (the operator token is not accepted)")
    return r


def _fly_one(
    api: Any,
    auth: dict[str, str],
    scenario: str,
    seed: int,
    timeout_s: float,
    proc: subprocess.Popen[bytes] | None,
) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    flight: dict[str, Any] = {"seed": seed, "scenario": scenario}

    waiting: list[str] = []  # what the cell said it waits for, last

    def alive() -> None:
        if proc is not None and proc.poll() is not None:
            raise CampaignError(f"hilgw run exited with {proc.returncode} (see run.log)")
        if time.monotonic() > deadline:
            why = f" (waiting: {'; '.join(waiting)})" if waiting else ""
            raise CampaignError(f"seed {seed}: no end of the flight within {timeout_s:.0f} s{why}")

    def show_unmet(st: dict[str, Any]) -> None:
        unmet = list(st.get("unmet") or [])
        if unmet and unmet != waiting:
            _say(f"  waiting: {'; '.join(unmet)}")
        waiting[:] = unmet

    results = api.get("/api/results", params={"limit": 1}).json()
    last_result = results[-1]["seq"] if results else -1
    events = api.get("/api/events", params={"limit": 1}).json()
    last_event = events[-1]["seq"] if events else -1
    # Disarmed, at IDLE, with the seed selected and checked.
    while True:
        alive()
        st = api.get("/api/status").json()
        if st["armed"]:
            raise CampaignError(f"the cell is armed (phase {st['phase']}) by someone else")
        if st["phase"] not in ("IDLE", "UNKNOWN"):
            _post(api, "/api/reset", auth)
            time.sleep(0.5)
            continue
        r = _post(api, "/api/scenario", auth, {"name": scenario, "seed": seed})
        if r.status_code == 200:
            break
        if r.status_code in (404, 422):
            raise CampaignError(f"select refused: {r.json().get('detail')}")
        time.sleep(0.5)  # 409: not ready to select yet
    while True:
        alive()
        st = api.get("/api/status").json()
        sel = st.get("selection") or {}
        loop = st.get("loop") or {}
        check = loop.get("scenario_check", "checking")
        if sel.get("acknowledged") and sel.get("seed") == seed and check not in ("", "checking"):
            flight["refused"] = check
            return flight
        if st["ready"] and sel.get("acknowledged") and sel.get("seed") == seed:
            break
        show_unmet(st)
        time.sleep(0.5)
    r = _post(api, "/api/arm", auth)
    if r.status_code != 200:
        flight["refused"] = f"arm refused: {r.json().get('detail')}"
        return flight
    arm_seq = int(r.json().get("seq") or 0)
    phase, armed_seen = "", False
    while True:
        alive()
        st = api.get("/api/status").json()
        loop = st.get("loop") or {}
        if (
            not armed_seen
            and not st["armed"]
            and loop.get("command_seq", 0) >= arm_seq
            and "arm refused" in loop.get("last_refusal", "")
            and st["phase"] == "IDLE"
        ):  # the gateway took the arm, the loop refused it: say why, go on
            flight["refused"] = loop["last_refusal"]
            return flight
        if st.get("recording"):
            flight["folder"] = st["recording"]
        if st["phase"] != phase:
            phase = st["phase"]
            _say(f"  {phase}")
        armed_seen = armed_seen or st["armed"]
        if armed_seen and not st["armed"] and st["phase"] in TERMINAL:
            break
        time.sleep(0.5)
    end = time.monotonic() + 15.0
    while time.monotonic() < end:  # the loop publishes its result as the flight ends
        res = api.get("/api/results", params={"since": last_result}).json()
        if res:
            flight["result"] = res[-1]["result"]
            break
        time.sleep(0.25)
    flight["events"] = api.get("/api/events", params={"since": last_event}).json()
    if "result" not in flight:
        # No flight on the sensors began (an abort before it, in PREPARE): a failed run.
        aborts = [e["reason"] for e in flight["events"] if e["to_phase"] == "ABORT"]
        flight["result"] = {
            "scenario": scenario,
            "seed": seed,
            "success": False,
            "outcome": f"abort: {aborts[0]}" if aborts else "no result from the loop",
            "touchdown": None,
            "time_to_land_s": None,
            "missed_approaches": 0,
            "marker_losses": 0,
            "searches": 0,
            "final_phase": phase,
            "phases": [],
            "events": [],
            "estimator": {},
            "sim_time_s": 0.0,
        }
    flight.update(_report_figures(flight.get("folder")))
    return flight


def _report_figures(folder: str | None, wait_s: float = 60.0) -> dict[str, Any]:
    """The cell's own figures of one flight from its report (written after the recording
    closes): the robot's lag behind the vehicle, the EGM driver's reply time."""
    if not folder:
        return {}
    path = Path(folder) / "report.json"
    end = time.monotonic() + wait_s
    while not path.exists() and time.monotonic() < end:
        time.sleep(0.5)
    try:
        rep = json.loads(path.read_text())
    except (OSError, ValueError):
        return {"report": None}
    robot = rep.get("robot") or {}
    return {
        "report": str(Path(folder) / "report.md"),
        "robot_lag_s": robot.get("lag_s"),
        "driver_reply_us_p99": robot.get("driver_reply_us_p99"),
    }
