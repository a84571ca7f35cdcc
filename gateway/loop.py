"""The loop process: one fixed-rate cycle that flies the simulated vehicle through the cell.

Each cycle (250 Hz by default, one EGM cycle)::

    commands → flight (reference, backstepping, vehicle model RK4) → X_WB, X_WD
      → world→cell mapping, deck allocation → robot IK · Stewart IK → checks
      → RobotJointTarget, StewartLegTarget, LoopState (+ LoopStatus, events)

Modes of the loop (the mission phase is published with them):

=========  =================================================================
IDLE       disarmed. The robot is held where it is; the platform holds.
PREPARE    armed: both devices move to the scenario's start (a joint-space
           minimum-jerk move within half the datasheet speeds), then the
           scenario clock starts.
FLYING     the scenario runs: the phases of the approach.
ABORTED    the robot holds (the driver ramps to rest), the platform parks.
           Only RESET leaves it.
DONE       the scenario's time is over: both devices hold; disarmed.
=========  =================================================================

Safety in the loop (the drivers check again): a robot target whose IK
verdict is UNREACHABLE is never sent (the robot is told to hold) and
aborts the mission; a platform pose that fails its check is never sent and
aborts; repeated missed deadlines abort. Inputs are latched from the bus
(newest feedback; commands queued), never waited for.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import multiprocessing
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from controller.backstepping import Backstepping, ControllerState, Measured, Reference
from controller.cell_mapping import (
    Allocation,
    ScenarioCheck,
    allocate_deck,
    check_scenario,
    max_offset_one,
    soft_saturate,
)
from controller.closed_loop import simulate
from controller.params import PAPER_VEHICLE
from controller.planner import Quintic1D, RelativeApproach
from controller.robot.ik import IkResult, IkState, RealTimeIk
from controller.scenario import FlightScenario
from controller.scenario_spec import ScenarioSpec, flight_scenario
from controller.stewart_fast import FastGeometry
from controller.stewart_kinematics import check_pose, leg_lengths, rotation_from_rpy
from controller.vehicle import Idx, VehicleModel, euler_rates
from gateway.cell import CellGeometry
from gateway.config import CellConfig
from gateway.estimated_flight import EstimatedFlight
from gateway.rt import CycleStats, Periodic, PhaseLock, normal_scheduling
from gateway.sensor_mapping import OffsetHistory, SensorMapper
from hilmsg.bus import Bus, Latest, Poller
from hilmsg.command import CommandKind, MissionCommand, parse_select_argument
from hilmsg.errors import ConfigError
from hilmsg.keys import Keys
from hilmsg.loop import HOLD_PERIOD_S, LOOP_STAGES, NO_STAGES, LoopState, LoopStatus, Stages
from hilmsg.mission import FlightResult, MissionEvent, Phase
from hilmsg.robot import RobotFeedback, RobotJointTarget, Verdict
from hilmsg.sensors import (
    SIM_SEED_MAX,
    AttitudeSample,
    BaroSample,
    GpsFix,
    ImuSample,
    LandingTargetFix,
    SimSeedRequest,
)
from hilmsg.stewart import StewartCommand, StewartFeedback, StewartLegTarget

log = logging.getLogger("hilgw.loop")

Vec3 = tuple[float, float, float]
ZERO6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
_SENSOR_TYPES: dict[str, type[Any]] = {
    "imu": ImuSample,
    "gps": GpsFix,
    "baro": BaroSample,
    "attitude": AttitudeSample,
    "landing_target": LandingTargetFix,
}
_NO_SAMPLES: dict[str, list[Any]] = {name: [] for name in _SENSOR_TYPES}


class Mode(Enum):
    IDLE = "idle"
    PREPARE = "prepare"
    FLYING = "flying"
    ABORTED = "aborted"
    DONE = "done"


def pose(p: Vec3 | np.ndarray, rpy: Vec3 | np.ndarray) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = rotation_from_rpy(float(rpy[0]), float(rpy[1]), float(rpy[2]))
    X[:3, 3] = p
    return X


@dataclass
class PreparedScenario:
    """A selected scenario with its nominal run and the verdict of the reachability check.

    ``spec`` is what the operator selected (with overrides); ``scenario`` its resolved
    ideal-knowledge form (start, deck motion, wind) for ``seed``.
    """

    spec: ScenarioSpec
    scenario: FlightScenario
    ideal: bool = False
    seed: int = 0
    check_text: str = "checking"  # "" when reachable
    q_start: np.ndarray | None = None  # robot coordinates [track?, A1..A6] at t = 0
    lengths_start: np.ndarray | None = None
    done: threading.Event = field(default_factory=threading.Event)


def nominal_poses(
    scenario: FlightScenario,
    dt_s: float,
    spec: ScenarioSpec | None = None,
    phases: list[tuple[float, str]] | None = None,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, X_WB, X_WD) of the scenario flown on simulated time with ideal devices; with a
    ``spec``, the whole loop on simulated sensors realised with ``seed`` (what the estimated
    flight will fly), and ``phases`` (if given) filled with its phases, (time entered, name)."""
    if spec is None:
        trace = simulate(scenario)
    else:
        from controller.flight_sim import fly

        run = fly(spec, seed=seed)
        if run.trace is None:
            raise ConfigError(f"scenario {spec.name}: the nominal run recorded no trace")
        trace = run.trace
        if phases is not None:
            phases[:] = [(float(t0), str(name)) for t0, name in run.phases]
    step = max(1, round(dt_s / 0.004))
    d = trace.data[::step]
    t = d[:, 0]
    XB = np.array(
        [pose(row[1:4], row[7:10]) for row in d],
    )
    XD = np.array([_deck_pose(scenario, float(ti)) for ti in t])
    return t, XB, XD


_GEOMETRY_CACHE: dict[str, CellGeometry] = {}


def _check_worker_init() -> None:
    """The check process runs at normal priority (it inherits the loop's SCHED_FIFO) and
    ends with the loop (a SIGKILLed loop must not leave it behind)."""
    from gateway.parent import follow_parent

    follow_parent(parent_pid=os.getppid())
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(OSError):
        os.nice(5)


def check_job(
    cfg_json: str, scenario: FlightScenario, spec: ScenarioSpec | None = None, seed: int = 0
) -> tuple[str, np.ndarray | None, np.ndarray | None]:
    """The reachability check of one scenario (run in a worker process, off the GIL of the
    loop): ("" or where and why it fails, robot start coordinates, platform start lengths)."""
    from gateway.cell import build_geometry

    geom = _GEOMETRY_CACHE.get(cfg_json)
    if geom is None:
        geom = _GEOMETRY_CACHE[cfg_json] = build_geometry(CellConfig.model_validate_json(cfg_json))
    lp = CellConfig.model_validate_json(cfg_json).loop
    # The loop's own rule for a robot that no longer reproduces the vehicle: a path the IK
    # follows only that far behind would abort the flight there. On the nominal path only:
    # a path shifted by the whole navigation margin for the whole flight is a bound on
    # where the flight may go, not a flight; held to following it, the check refused 11 of
    # 20 seeds of paper-moving that the cell flew and landed (docs/estimation-and-mission.md).
    tracking = (lp.tracking_error_m, lp.tracking_error_deg, lp.tracking_error_s)
    phases: list[tuple[float, str]] = []
    t, XB, XD = nominal_poses(scenario, 0.02, spec, phases, seed)
    check = check_scenario(
        geom.mapping,
        geom.new_ik(),
        geom.platform,
        t,
        XB,
        XD,
        geom.allocation,
        strict=False,
        tracking=tracking,
    )
    q_start = np.array(check.q_robot[0]) if check.ok else None
    lengths = np.array(check.platform_lengths_m[0])
    if not check.ok:
        return _with_phases(check, phases), q_start, lengths
    margin = lp.nav_margin_m if spec else 0.0
    if margin > 0.0:
        # The estimated flight deviates from the nominal by its navigation error: the
        # robot must reach the path shifted by ±margin along each world axis as well.
        for axis, name in enumerate("xyz"):
            for sign in (1.0, -1.0):
                shifted = XB.copy()
                shifted[:, axis, 3] += sign * margin
                c = check_scenario(
                    geom.mapping,
                    geom.new_ik(),
                    geom.platform,
                    t,
                    shifted,
                    XD,
                    geom.allocation,
                    strict=False,
                )
                if not c.ok:
                    return (
                        f"the path shifted by {sign * margin:+.2f} m in world {name} (the "
                        f"navigation margin loop.nav_margin_m of a flight on the cell's "
                        f"sensors) fails: {_with_phases(c, phases)}",
                        q_start,
                        lengths,
                    )
    return "", q_start, lengths


def phase_at(phases: list[tuple[float, str]], t_s: float) -> str:
    """Which phase of ``phases`` ((time entered, name), in order) a time falls in, and how
    far into it: "APPROACH, 2.1 s in" ("" without phases)."""
    current: tuple[float, str] | None = None
    for t0, name in phases:
        if t0 <= t_s + 1e-9:
            current = (t0, name)
        else:
            break
    if current is None:
        return ""
    return f"{current[1]}, {t_s - current[0]:.1f} s in"


def _with_phases(check: ScenarioCheck, phases: list[tuple[float, str]]) -> str:
    """The check's verdict with the flight phase of each failure (what part of which phase
    leaves the workspace)."""
    return check.summary((lambda t: phase_at(phases, t)) if phases else None)


def _deck_pose(scenario: FlightScenario, t: float) -> np.ndarray:
    s = scenario.deck.state(t)
    return pose(s.p, s.rpy)


class DeckAllocator:
    """:func:`controller.cell_mapping.allocate_deck` (SATURATE) at loop rate, cheaply.

    The expensive part of the allocation is the platform's largest offset
    along the deck's present direction and attitude (a search over the
    stroke); it changes slowly, so it is recomputed every ``refresh`` cycles
    or when the direction or attitude has turned by more than
    ``replan_angle_rad``, and reused in between. The knee (80 % of that
    offset) is the margin that covers the reuse, and every platform pose is
    still checked in full (:func:`check_pose`) before it is sent.

    The recomputed offset is a staircase. Fed straight into the saturation, each of its
    steps (0.1–1 mm once the deck has drifted well past the knee) moved the platform's
    share, and so the head's target, in one cycle: 10 m/s² spikes at 250 Hz that the
    robot's acceleration window clamped, until the IK fell behind and aborted
    (``paper-moving`` on the cell's sensors). The offset used follows the computed one
    through a critically damped second-order filter (``limit_time_constant_s``: no step
    in position or speed), and ``guard`` below it, so that the filter's lag does not
    take the platform beyond the offset computed.
    """

    knee = 0.8
    refresh = 10
    replan_angle_rad = math.radians(2.0)
    limit_time_constant_s = 0.1
    guard = 0.98

    def __init__(self, geom: CellGeometry) -> None:
        self.geom = geom
        self._limit: float | None = None  # the latest computed offset
        self._used = 0.0  # the filtered offset the saturation uses, and its rate
        self._used_rate = 0.0
        self._u = np.zeros(3)
        self._R = np.eye(3)
        self._age = 0
        self.recomputed = 0

    def __call__(self, X_PD: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(X_PD for the platform, correction in P for the head) for a desired deck pose."""
        g = self.geom
        if g.allocation != Allocation.SATURATE:
            full = allocate_deck(g.platform, X_PD, g.allocation)
            return full.X_PD_platform, full.correction_P
        p0 = g.platform.neutral_p_PD
        offset = X_PD[:3, 3] - p0
        d = float(np.linalg.norm(offset))
        X_plat = X_PD.copy()
        correction = np.eye(4)
        if d < 1e-9:
            return X_plat, correction
        u = offset / d
        R = X_PD[:3, :3]
        turned = math.acos(min(1.0, float(u @ self._u))) > self.replan_angle_rad or (
            math.acos(min(1.0, max(-1.0, (float(np.trace(self._R.T @ R)) - 1.0) / 2.0)))
            > self.replan_angle_rad
        )
        self._age += 1
        if self._limit is None or turned or self._age >= self.refresh:
            first = self._limit is None
            self._limit = max_offset_one(g.platform, u, R)
            self._u, self._R, self._age = u, R.copy(), 0
            self.recomputed += 1
            if first:
                self._used, self._used_rate = self._limit, 0.0
        self._follow_limit(self._limit)
        share = soft_saturate(d, self.guard * self._used, self.knee) / d
        X_plat[:3, 3] = p0 + share * offset
        correction[:3, 3] = X_plat[:3, 3] - X_PD[:3, 3]
        return X_plat, correction

    def _follow_limit(self, target: float) -> None:
        """One cycle of the critically damped filter from the used offset to ``target``."""
        w = 1.0 / self.limit_time_constant_s
        dt = self.geom.dt_s
        accel = w * w * (target - self._used) - 2.0 * w * self._used_rate
        self._used_rate += accel * dt
        self._used = max(0.0, self._used + self._used_rate * dt)


class IdealFlight:
    """The flight stage on the vehicle model's own state (ideal knowledge).

    The reference chases the deck in the deck's frame (:class:`RelativeApproach`);
    the phase is APPROACH until contact, TOUCHDOWN at contact, then FOLLOW.
    """

    contact_radius_m = 0.03

    def __init__(self, scenario: FlightScenario, dt_world_s: float, substeps: int) -> None:
        self.scenario = scenario
        self.model = VehicleModel.from_params(PAPER_VEHICLE)
        self.law = Backstepping(PAPER_VEHICLE)
        self.dt = dt_world_s
        self.h = dt_world_s / substeps
        self.substeps = substeps
        self.x = self.model.hover_state(scenario.start_p_W, scenario.start_yaw_rad)
        (mp, mv, _ma) = scenario.deck.mean(0.0)
        sp = scenario.start_p_W
        self.approach = RelativeApproach(
            0.0,
            (sp[0] - mp[0], sp[1] - mp[1], sp[2] - mp[2]),
            (-mv[0], -mv[1], -mv[2]),
            scenario.approach_duration_s,
            final_offset=(0.0, 0.0, scenario.contact_offset_m),
        )
        self.cstate = ControllerState()
        self.w_cmd = np.array(self.x[12:16])
        self.wind = np.zeros(3)
        self.phase = Phase.APPROACH
        self.p_ref: Vec3 = sp
        self.u = (0.0, 0.0, 0.0, 0.0)

    def step(self, t: float, steps: int = 1) -> list[tuple[Phase, Phase, str]]:
        """Advance the vehicle by ``steps`` periods from scenario time ``t``; returns
        transitions. The law runs once (over the whole interval), the vehicle model
        integrates every period of it with that command held."""
        sc = self.scenario
        deck = sc.deck
        ref_p, ref_v, ref_a = self.approach.eval(t, deck.mean(t), deck.oscillation(t))
        xs = self.x.tolist()
        phi, theta = xs[Idx.PHI], xs[Idx.THETA]
        meas = Measured(
            (xs[0], xs[1], xs[2]),
            (xs[3], xs[4], xs[5]),
            (phi, theta, xs[Idx.PSI]),
            euler_rates(phi, theta, xs[9], xs[10], xs[11]),
            -xs[12] + xs[13] - xs[14] + xs[15],
        )
        self.cstate, out = self.law.step(
            meas, Reference(ref_p, ref_v, ref_a, sc.start_yaw_rad), self.cstate, self.dt * steps
        )
        self.p_ref = ref_p
        self.u = out.u
        if not sc.wind.calm:
            self.wind[:] = sc.wind.at(t)
        self.w_cmd[:] = out.rotor_cmd
        self.model.advance_in_place(self.x, self.w_cmd, self.wind, self.h, self.substeps * steps)
        events: list[tuple[Phase, Phase, str]] = []
        d = deck.state(t)
        gap = math.dist(xs[0:3], (d.p[0], d.p[1], d.p[2] + sc.contact_offset_m))
        if self.phase == Phase.APPROACH and t >= sc.approach_duration_s - 1e-9:
            if gap <= self.contact_radius_m:
                events.append((Phase.APPROACH, Phase.TOUCHDOWN, f"contact: {gap * 100:.1f} cm"))
                self.phase = Phase.TOUCHDOWN
        elif self.phase == Phase.TOUCHDOWN:
            events.append((Phase.TOUCHDOWN, Phase.FOLLOW, "synchronised with the deck"))
            self.phase = Phase.FOLLOW
        return events


class CellLoop:
    """One cycle of the loop (:meth:`cycle`), on an injected clock; the bus is the caller's.

    Everything the cycle reads is latched by bus callbacks (newest feedback,
    queued commands); the cycle never blocks.
    """

    status_period_s = 0.2
    idle_state_every = 10  # disarmed: LoopState every 10th cycle (25 Hz) and on phase changes
    # Periods a late cycle makes up for (100 ms at 250 Hz: the vehicle model's integration
    # of them costs ~0.1 ms); beyond, the trajectory slips (scenario time falls behind).
    max_catch_up = 25
    start_tolerance_rad = math.radians(0.2)  # (and 3.5 mm of track) to start the clock
    start_timeout_s = 5.0

    def __init__(
        self,
        cfg: CellConfig,
        geom: CellGeometry,
        bus: Bus,
        scenarios: Callable[[str], ScenarioSpec] | None = None,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        timer_ns: Callable[[], int] = time.perf_counter_ns,
    ) -> None:
        self.cfg = cfg
        self.geom = geom
        self.bus = bus
        self.keys = Keys(cfg.cell.name)
        self.clock_ns = clock_ns
        self.scenarios = scenarios or _load_scenario
        self.mapper = SensorMapper(geom.mapping)
        self.dt = geom.dt_s
        self.ik: RealTimeIk = geom.new_ik()
        self.check_pool: Executor | None = None  # set by run_loop: checks in another process
        self.allocator = DeckAllocator(geom)
        # The platform check of every cycle, compiled: a pose clearly inside every limit
        # passes in µs; any other is judged by check_pose itself (its verdict and reasons).
        self._platform_fast = FastGeometry(geom.platform)
        self._offsets = OffsetHistory()  # the allocation's shift of the head, per cycle
        self._behind_since_ns: int | None = None  # the head beyond the tracking limits since
        k = self.keys
        # Inputs are polled by the cycle itself, at its start (Bus.poller): no thread of this
        # process wakes when a sample arrives, so the cycle never waits for the interpreter
        # lock (a thread per subscription woke 500 times a second for the feedback alone).
        # The newest robot feedback, and the recent ones: the head's attitude at each IMU
        # sample's stamp.
        self.robot_fb: Latest[RobotFeedback] = Latest()
        self._fb_hist: deque[RobotFeedback] = deque(maxlen=128)
        self._robot_poll = bus.poller(k.robot_feedback, RobotFeedback, 64)
        self.stewart_fb: Latest[StewartFeedback] = Latest()
        self._stewart_poll = bus.poller(k.stewart_feedback, StewartFeedback, 16)
        self._commands: deque[MissionCommand] = deque(maxlen=64)
        self._command_poll = bus.poller(k.mission_command, MissionCommand, 64)
        # Sensor samples since the last cycle (the drivers publish them in the cell frame).
        # A cell that flies on ideal knowledge does not use them (the recorder still records
        # them): it does not subscribe, so they never cross into this process.
        self._sensors: dict[str, deque[Any]] = {}
        self._sensor_polls: list[tuple[Poller[Any], deque[Any]]] = []
        for name, cls in _SENSOR_TYPES.items():
            q: deque[Any] = deque(maxlen=512)
            self._sensors[name] = q
            if not cfg.loop.ideal_sensors:
                self._sensor_polls.append((bus.poller(k.sensor(name), cls, 512), q))
        self._p_est: Vec3 = (0.0, 0.0, 0.0)
        self._p_deck_est: Vec3 = (0.0, 0.0, 0.0)
        self._robot_pub = bus.publisher(k.robot_joint_targets, RobotJointTarget)
        self._stewart_pub = bus.publisher(k.stewart_leg_targets, StewartLegTarget)
        self._state_pub = bus.publisher(k.loop_state, LoopState)
        self._status_pub = bus.publisher(k.loop_status, LoopStatus)
        self._event_pub = bus.publisher(k.mission_events, MissionEvent)
        self._result_pub = bus.publisher(k.mission_result, FlightResult)
        self._sim_seed_pub = bus.publisher(k.sim_seed, SimSeedRequest)
        self._sim_seed_seq = 0
        self.stats = CycleStats(rate_hz=cfg.loop.rate_hz)
        # Per-stage timing (LOOP_STAGES): this cycle's laps, the previous cycle's (published
        # in LoopState), and their sums and maxima since the last status.
        self.timer_ns = timer_ns
        n = len(LOOP_STAGES)
        self._lap_ns = [0] * n
        self._stage_last: Stages = NO_STAGES
        self._stage_sum = [0] * n
        self._stage_max = [0] * n
        self._stage_cycles = 0
        self._compute_max_ns = 0
        self._period_ms = 1e3 / cfg.loop.rate_hz
        self._warmed: set[str] = set()  # "kind:scenario" warmed up in this process
        self._state_count = 0
        # Disarmed, holds go out every hold_every-th cycle (HOLD_PERIOD_S) and on a change.
        self.hold_every = max(1, int(HOLD_PERIOD_S * cfg.loop.rate_hz + 1e-9))
        self._hold_count = 0
        self._hold_key: tuple[Mode, bool] | None = None
        self._state_phase: Phase | None = None
        self._longest_misses = 0  # since the last arm: the flight's longest run of misses

        self.mode = Mode.IDLE
        self.phase = Phase.IDLE
        self.armed = False
        self.detail = "disarmed"
        self.prepared: PreparedScenario | None = None
        self.flight: IdealFlight | EstimatedFlight | None = None
        self.t_s = 0.0
        self.ik_state: IkState | None = None
        self.command_seq = 0
        self.last_refusal = ""
        self.robot_verdict = Verdict.REACHABLE
        self.stewart_verdict = Verdict.REACHABLE
        self._seq = {"robot": 0, "stewart": 0, "state": 0, "status": 0, "event": 0, "result": 0}
        self._last_status_ns = 0
        self._prev_lengths: np.ndarray | None = None
        self._hold_q: tuple[np.ndarray, float] | None = None
        self._prep: tuple[list[Quintic1D], list[Quintic1D], float] | None = None
        self._prep_t = 0.0
        self._time_scale = 1.0  # cell seconds per world second
        self._p_deck: Vec3 = (0.0, 0.0, 0.0)
        self._p_vehicle: Vec3 = (0.0, 0.0, 0.0)
        self._slot: int | None = None
        self._stamp_ns = 0
        self._last_q: np.ndarray | None = None  # last moving command sent to the robot

    # ------------------------------------------------------------------ commands

    def _next(self, name: str) -> int:
        self._seq[name] += 1
        return self._seq[name]

    def event(self, to: Phase, reason: str, frm: Phase | None = None) -> None:
        frm = self.phase if frm is None else frm
        log.info("%s → %s: %s", frm.name, to.name, reason)
        self._event_pub.put(
            MissionEvent(self.clock_ns(), self._next("event"), self.t_s, frm, to, reason)
        )
        self.phase = to

    def select(self, name: str, overrides: dict[str, object] | None = None, seed: int = 0) -> None:
        """Select a scenario, realised with ``seed`` (sea, dispersions, the loop's sensor
        noise: as ``hilgw montecarlo --seed``); the reachability check runs in the
        background (in the check process when there is one, so that it never takes the
        cycle's interpreter lock)."""
        if self.armed:
            raise ConfigError("scenario selection refused: the cell is armed (abort or reset)")
        spec = self.scenarios(name)
        if overrides:
            spec = _with_overrides(spec, overrides)
        ideal = self.cfg.loop.ideal_sensors
        prepared = PreparedScenario(spec, flight_scenario(spec, seed), ideal, seed=seed)
        self.prepared = prepared
        if self.check_pool is None:
            threading.Thread(
                target=self._check, args=(prepared,), name="scenario-check", daemon=True
            ).start()
            return
        future = self.check_pool.submit(
            check_job,
            self.cfg.model_dump_json(),
            prepared.scenario,
            None if ideal else spec,
            seed,
        )
        future.add_done_callback(lambda f: self._checked(prepared, f))

    def _checked(self, prepared: PreparedScenario, future: Future[Any]) -> None:
        # The warm-up runs on a thread of its own: this callback runs on the executor's
        # management thread, which must stay free.
        threading.Thread(
            target=self._finish_check, args=(prepared, future), name="warm-up", daemon=True
        ).start()

    def _finish_check(self, prepared: PreparedScenario, future: Future[Any]) -> None:
        # A thread inherits the policy of the thread that starts it, here the cycle's
        # SCHED_FIFO: a warm-up (a whole simulated flight; on a fresh clone its compiles)
        # at the loop's priority starved the drivers for seconds ("process egm is not
        # alive", stale health) while a campaign's cell started.
        normal_scheduling()
        try:
            text, q_start, lengths = future.result()
            prepared.q_start, prepared.lengths_start = q_start, lengths
            if not text:
                self.warm_up(prepared)
            # Passed only once warmed: the status says ready only when an arm is taken.
            prepared.check_text = text
        except Exception as exc:  # a check that crashes is a failed check, said why
            log.exception("scenario check failed")
            prepared.check_text = f"reachability check failed: {exc}"
        finally:
            prepared.done.set()

    def _check(self, prepared: PreparedScenario) -> None:
        normal_scheduling()  # as _finish_check: not at the cycle's priority
        try:
            text, q_start, lengths = check_job(
                self.cfg.model_dump_json(),
                prepared.scenario,
                None if prepared.ideal else prepared.spec,
                prepared.seed,
            )
            prepared.q_start, prepared.lengths_start = q_start, lengths
            if not text:
                self.warm_up(prepared)
            prepared.check_text = text
        except Exception as exc:  # a check that crashes is a failed check, said why
            log.exception("scenario check failed")
            prepared.check_text = f"reachability check failed: {exc}"
        finally:
            prepared.done.set()

    def new_flight(self, prepared: PreparedScenario) -> IdealFlight | EstimatedFlight:
        """The flight stage of ``prepared``, at its start."""
        substeps = self.cfg.loop.physics_substeps
        dt_world = self.dt / self._time_scale
        if prepared.ideal:
            return IdealFlight(prepared.scenario, dt_world, substeps)
        return EstimatedFlight(
            prepared.spec,
            self.mapper,
            dt_world,
            substeps,
            seed=prepared.seed,
            head_lag_s=self.cfg.loop.head_lag_s,
            clock_ns=self.timer_ns,
        )

    def warm_up(self, prepared: PreparedScenario) -> None:
        """Call, once, everything a flight of ``prepared`` will call, before the scenario is
        reported ready (off the cycle's thread; the loop is disarmed).

        The first call of a path is expensive: compiled kernels load from numba's cache (or
        compile, on a fresh clone), the IK's oracle and the allocation's stroke search build
        their state, the codec compiles a message layout. Paid in a flying cycle, any of
        them is a stall of tens of ms to a second. Here they are paid on throwaway objects:
        the flight stage (on the sensors: a whole simulated flight of the scenario through
        the flight computer; on ideal knowledge: a few seconds of the law and the model),
        a second IK driven onto and beyond the start pose (its catch-up and reach oracle),
        the deck allocation, the platform check, the leg lengths and the messages.
        """
        t0 = time.perf_counter()
        kind = "ideal" if prepared.ideal else "sensors"
        # Per scenario: a scenario's own paths (a drifting deck's estimator, its allocation)
        # are not another's. Warmed for `paper` only, the first `paper-moving` flight of a
        # campaign stalled the cycle for 1 s 0.1 s into SEARCH and aborted (overrun).
        key = f"{kind}:{prepared.spec.name}"
        if key not in self._warmed:
            if prepared.ideal:
                flight = self.new_flight(prepared)
                assert isinstance(flight, IdealFlight)
                for i in range(500):
                    flight.step(i * self.dt, 1 + i % 2)
            else:
                from controller.flight_sim import fly

                fly(prepared.spec, seed=0)
                self.new_flight(prepared)
            geom = self.geom
            ik = geom.new_ik()
            q0 = prepared.q_start
            if q0 is not None:
                X = ik.robot.fk_head(q0)
                state = ik.initial_state(q0)
                state, _ = ik.step(state, X)
                far = X.copy()
                far[2, 3] += 0.3  # beyond this cycle's window: the catch-up and the oracle
                state, _ = ik.step(state, far, dt_s=2 * self.dt)
                ik.reach(far, branch=state.branch)
            allocator = DeckAllocator(geom)
            X_WD = _deck_pose(prepared.scenario, 0.0)
            Xp, _corr = allocator(geom.mapping.deck_target(X_WD))
            # Off the platform's neutral too: at neutral (a deck that starts there) the
            # allocation returns before its stroke search, whose first (compiled) call then
            # came in flight: paper-moving's first flight after a change of the module
            # stalled its cycle for 1.73 s 0.1 s into SEARCH and aborted (overrun).
            off = geom.mapping.deck_target(X_WD)
            off[:3, 3] += (0.05, 0.03, 0.02)
            allocator(off)
            allocator(geom.mapping.deck_target(X_WD))
            check_pose(geom.platform, Xp[:3, 3], Xp[:3, :3])
            leg_lengths(geom.platform, Xp[:3, 3], Xp[:3, :3])
            self._platform_fast.warm_up()
            self._platform_lengths(Xp)
            MissionEvent(0, 0, 0.0, Phase.IDLE, Phase.PREPARE, "warm-up").encode()
            SimSeedRequest(0, 0, 0).encode()  # published at arm, on the cycle's thread
            self._warmed.add(key)
        log.info(
            "warm-up for '%s' (%s): %.2f s", prepared.scenario.name, kind, time.perf_counter() - t0
        )

    def _apply_commands(self) -> None:
        while self._commands:
            cmd = self._commands.popleft()
            if cmd.seq == self.command_seq and cmd.kind != CommandKind.ABORT:
                continue  # a re-published command already applied
            try:
                self._apply(cmd)
                self.last_refusal = ""
            except ConfigError as exc:
                self.last_refusal = str(exc)
                log.warning("command %s refused: %s", cmd.kind.name, exc)
            self.command_seq = cmd.seq

    def _apply(self, cmd: MissionCommand) -> None:
        kind = cmd.kind
        if kind == CommandKind.ABORT:
            self.abort(f"operator abort by {cmd.issued_by or 'unknown'}: {cmd.reason}")
        elif kind == CommandKind.RESET:
            self.reset()
        elif kind == CommandKind.SELECT_SCENARIO:
            overrides, seed = parse_select_argument(cmd.argument)
            self.select(cmd.scenario, overrides, seed)
        elif kind == CommandKind.ARM:
            self.arm()
        elif kind == CommandKind.SHUTDOWN:
            self.abort("the cell is shutting down")

    def arm(self) -> None:
        p = self.prepared
        problems = []
        if self.mode == Mode.ABORTED:
            problems.append("an abort is latched: reset first")
        if self.armed:
            problems.append("already armed")
        if p is None:
            problems.append("no scenario selected")
        elif not p.done.is_set():
            problems.append("the scenario's reachability check is still running")
        elif p.check_text:
            problems.append(f"scenario not reachable: {p.check_text}")
        fb = self.robot_fb.get()
        if fb is None or self.robot_fb.age_s(self.clock_ns()) > 0.1:
            problems.append("no fresh robot feedback")
        sfb = self.stewart_fb.get()
        if sfb is None or self.stewart_fb.age_s(self.clock_ns()) > 0.2:
            problems.append("no fresh platform feedback")
        if problems:
            raise ConfigError("arm refused: " + "; ".join(problems))
        assert p is not None and fb is not None and sfb is not None
        assert p.q_start is not None and p.lengths_start is not None
        q_now = self._measured_q(fb[0])
        v = self.geom.robot_config.speed_max * 0.5
        dq = np.abs(p.q_start - q_now)
        T = max(2.0, float(np.max(1.875 * dq / v)))
        l_now = np.array(sfb[0].lengths_m)
        dl = np.abs(p.lengths_start - l_now)
        T = max(T, float(np.max(1.875 * dl / (0.5 * self.geom.platform.leg_speed_max_mps))))
        robot_q = [
            Quintic1D.solve(float(a), 0.0, 0.0, float(b), 0.0, 0.0, T)
            for a, b in zip(q_now, p.q_start, strict=True)
        ]
        legs = [
            Quintic1D.solve(float(a), 0.0, 0.0, float(b), 0.0, 0.0, T)
            for a, b in zip(l_now, p.lengths_start, strict=True)
        ]
        self._prep = (robot_q, legs, T)
        self._prep_t = 0.0
        self._longest_misses = 0
        self.armed = True
        self.mode = Mode.PREPARE
        if not p.ideal and 0 <= p.seed <= SIM_SEED_MAX:
            # An emulated flight controller draws this flight's noise from its seed, as the
            # simulation of the seed does (the MAVLink driver's PARAM_SET SIM_SEED).
            self._sim_seed_seq += 1
            self._sim_seed_pub.put(SimSeedRequest(self.clock_ns(), self._sim_seed_seq, p.seed))
        self.detail = f"moving to the start of '{p.scenario.name}' ({T:.1f} s)"
        self.event(Phase.PREPARE, f"armed: {self.detail}")

    def abort(self, reason: str) -> None:
        """Always accepted; idempotent. The robot holds, the platform parks."""
        if self.mode == Mode.ABORTED:
            return
        flying = self.mode == Mode.FLYING
        self.mode = Mode.ABORTED
        self.armed = False
        self.detail = reason
        self.event(Phase.ABORT, reason)
        if flying:
            self._publish_result(aborted=reason)

    def _publish_result(self, aborted: str = "") -> None:
        """The flight on the sensors that just ended, in the simulation's terms (once; the
        flight is over, so its cost falls on a disarmed cycle)."""
        flight, prepared = self.flight, self.prepared
        if not isinstance(flight, EstimatedFlight) or prepared is None:
            return
        res = flight.result(prepared.seed)
        if aborted:
            res["success"] = False
            res["outcome"] = f"abort: {aborted}"
        try:
            self._result_pub.put(
                FlightResult(
                    self.clock_ns(),
                    self._next("result"),
                    prepared.spec.name,
                    prepared.seed,
                    bool(res["success"]),
                    json.dumps(res, default=float),
                )
            )
        except Exception:  # the result is a report: it never stops the loop
            log.exception("publishing the flight result failed")

    def reset(self) -> None:
        if self.mode in (Mode.PREPARE, Mode.FLYING):
            raise ConfigError("reset refused while flying: abort first")
        self.mode = Mode.IDLE
        self.armed = False
        self.flight = None
        self.ik_state = None
        self._last_q = None
        self.t_s = 0.0
        self.detail = "disarmed"
        if self.phase != Phase.IDLE:
            self.event(Phase.IDLE, "reset")

    # ------------------------------------------------------------------ the cycle

    def _drain(self, name: str) -> list[Any]:
        q = self._sensors[name]
        out = []
        while q:
            out.append(q.popleft())
        return out

    def _head_attitude(self, stamp_ns: int) -> np.ndarray:
        """R_CH of the sensor head at ``stamp_ns``: the robot's measured joints interpolated
        between the two feedback messages around it (held beyond the newest), then forward
        kinematics. On a cell at scale s an attitude error δ maps to an error of
        g·(1/s − 1)·δ in the vehicle's specific force (gateway/sensor_mapping.py), so the
        attitude must be the one at the sample's instant, not the newest."""
        hist = tuple(self._fb_hist)
        if not hist:
            return np.asarray(self.geom.robot_config.X_CR)[:3, :3]
        after = None
        before = hist[0]
        for fb in reversed(hist):
            if fb.stamp_ns <= stamp_ns:
                before = fb
                break
            after = fb
        q = self._measured_q(before)
        if (
            after is not None
            and after.stamp_ns > before.stamp_ns >= 0
            and stamp_ns > before.stamp_ns
        ):
            w = (stamp_ns - before.stamp_ns) / (after.stamp_ns - before.stamp_ns)
            q = q + w * (self._measured_q(after) - q)
        X_RH = self.ik.robot.fk_head(q)
        return np.asarray(self.geom.robot_config.X_CR @ X_RH)[:3, :3]

    def _behind(self, res: IkResult) -> str:
        """Why the run no longer reproduces the vehicle ('' while it does): the commanded
        head has been further than the loop's tracking limits from the vehicle's pose for
        longer than ``tracking_error_s``."""
        lp = self.cfg.loop
        ep, er_deg = res.position_error_m, math.degrees(res.rotation_error_rad)
        if ep <= lp.tracking_error_m and er_deg <= lp.tracking_error_deg:
            self._behind_since_ns = None
            return ""
        if self._behind_since_ns is None:
            self._behind_since_ns = self._stamp_ns
        held_s = (self._stamp_ns - self._behind_since_ns) * 1e-9
        if held_s < lp.tracking_error_s:
            return ""
        return (
            f"the robot fell behind the vehicle: {ep * 1e3:.0f} mm, {er_deg:.1f}° for "
            f"{held_s:.2f} s (limits {lp.tracking_error_m * 1e3:.0f} mm, "
            f"{lp.tracking_error_deg:.0f}°, {lp.tracking_error_s:.2f} s): the head no longer "
            f"reproduces the flight"
        )

    def _measured_q(self, fb: RobotFeedback) -> np.ndarray:
        arm = np.array(fb.q_rad)
        if self.geom.robot_config.track is not None:
            return np.concatenate([[fb.track_m], arm])
        return arm

    def poll_inputs(self) -> None:
        """Take in what arrived since the last cycle: feedback, sensor samples, commands."""
        now = self.clock_ns()
        for fb, rx in self._robot_poll.drain(now):
            self.robot_fb.offer(fb, rx)
            self._fb_hist.append(fb)
        for sfb, rx in self._stewart_poll.drain(now):
            self.stewart_fb.offer(sfb, rx)
        self._commands.extend(cmd for cmd, _rx in self._command_poll.drain(now))
        for poll, q in self._sensor_polls:
            q.extend(m for m, _rx in poll.drain(now))

    def cycle(self, slot: int, deadline_ns: int) -> None:
        """One cycle for period ``slot``, whose nominal start is ``deadline_ns``.

        Targets are stamped with the deadline (the instant they are meant for),
        so the drivers' speed and acceleration checks see the trajectory, not
        the scheduler's jitter. After skipped slots the trajectory advances by
        all of them (at most ``max_catch_up`` periods), at the cost of one cycle:
        estimation, the flight computer, the IK, the allocation, the checks and
        publishing run once; only the compiled vehicle model integrates every
        skipped period. So a late cycle is no later than a normal one, and the loop
        recovers from a slow stretch instead of falling further behind.
        """
        timer = self.timer_ns
        t_start = timer()
        laps = self._lap_ns
        for i in range(len(laps)):
            laps[i] = 0
        steps = 1 if self._slot is None else min(max(1, slot - self._slot), self.max_catch_up)
        self._slot = slot
        self._stamp_ns = deadline_ns
        self.poll_inputs()
        self._apply_commands()
        laps[0] = timer() - t_start
        if self.mode == Mode.PREPARE:
            self._cycle_prepare(steps)
        elif self.mode == Mode.FLYING:
            self._cycle_flying(steps)
        else:
            self._hold_all(park=self.mode == Mode.ABORTED)
        if self.mode in (Mode.PREPARE, Mode.FLYING):
            self._hold_key = None  # the first hold after this goes out at once
            self._check_overrun()
        self._publish_state(deadline_ns)
        self._end_cycle(timer() - t_start)

    def _check_overrun(self) -> None:
        """Abort once no cycle has been on time for ``loop.overrun_abort_ms``: a frozen loop
        must stop the cell (the drivers already hold on their own staleness limits)."""
        misses = self.stats.consecutive_misses
        overrun_ms = misses * self._period_ms
        limit = self.cfg.loop.overrun_abort_ms
        if overrun_ms >= limit:
            self._hold_all(park=False)
            self.abort(
                f"the loop produced no cycle on time for {overrun_ms:.0f} ms ({misses} "
                f"consecutive missed deadlines; loop.overrun_abort_ms = {limit:.0f})"
            )

    def _end_cycle(self, total_ns: int) -> None:
        laps = self._lap_ns
        # Time not attributed to a stage (the move to the start, the mode logic) is the
        # flight's: it is the trajectory's part of the cycle.
        laps[2] += max(0, total_ns - sum(laps))
        sums, maxs = self._stage_sum, self._stage_max
        for i, v in enumerate(laps):
            sums[i] += v
            maxs[i] = max(maxs[i], v)
        self._stage_cycles += 1
        self._compute_max_ns = max(self._compute_max_ns, total_ns)
        self._longest_misses = max(self._longest_misses, self.stats.consecutive_misses)
        self._stage_last = tuple(v / 1e3 for v in laps)  # type: ignore[assignment]

    def _cycle_prepare(self, steps: int) -> None:
        assert self._prep is not None and self.prepared is not None
        robot_q, legs, T = self._prep
        self._prep_t += steps * self.dt
        t = min(self._prep_t, T)
        q = np.array([c.eval(t)[0] for c in robot_q])
        qd = np.array([c.eval(t)[1] for c in robot_q])
        lengths = np.array([c.eval(t)[0] for c in legs])
        speeds = np.array([c.eval(t)[1] for c in legs])
        self._send_robot(q, qd, Verdict.REACHABLE)
        self._send_stewart(lengths, speeds, StewartCommand.ENGAGE)
        fb = self.robot_fb.message
        if self._prep_t >= T and fb is not None:
            err = np.abs(self._measured_q(fb) - q)
            if float(np.max(err)) < self.start_tolerance_rad:
                self._start_flight()
            elif self._prep_t > T + self.start_timeout_s:
                axis = int(np.argmax(err))
                self.abort(
                    f"the robot did not reach the start pose within {self.start_timeout_s:.0f} s "
                    f"of the move's end (axis {axis}: {math.degrees(float(err[axis])):.2f}° / m "
                    f"off); see the robot driver's health"
                )

    def _start_flight(self) -> None:
        assert self.prepared is not None and self._prep is not None
        sc = self.prepared.scenario
        # Start from the last command (the end of the move to start, at rest), not from the
        # measured joints: the robot lags its commands, and starting the IK there would make
        # the command jump back (the driver refuses that as an acceleration spike).
        q0 = self._last_q if self._last_q is not None else self.prepared.q_start
        assert q0 is not None
        cfg = self.ik.robot.config
        self.ik_state = self.ik.initial_state(np.clip(q0, cfg.lower, cfg.upper))
        self.flight = self.new_flight(self.prepared)
        if self.prepared.ideal:
            first = Phase.APPROACH
        else:
            first = Phase.SEARCH
            for q in self._sensors.values():
                q.clear()  # only what is measured from now on
            self._offsets.clear()
        self._behind_since_ns = None
        self.t_s = 0.0
        self.mode = Mode.FLYING
        how = "ideal knowledge" if self.prepared.ideal else "the cell's sensors"
        self.detail = f"flying '{sc.name}' on {how}"
        self.event(first, f"at the start pose: scenario clock started ({how})")

    def _cycle_flying(self, steps: int) -> None:
        flight, sc = self.flight, self.prepared
        assert flight is not None and sc is not None and self.ik_state is not None
        timer, laps = self.timer_ns, self._lap_ns
        t0 = timer()
        dt_world = self.dt / self._time_scale
        if isinstance(flight, EstimatedFlight):
            samples = {name: self._drain(name) for name in self._sensors}
            for ev in flight.step(
                self.t_s,
                self._stamp_ns,
                self._head_attitude,
                samples["imu"],
                samples["gps"],
                samples["baro"],
                samples["attitude"],
                samples["landing_target"],
                self._offsets.at,
                steps=steps,
            ):
                if ev.to_phase != ev.from_phase:
                    self.event(ev.to_phase, ev.reason, ev.from_phase)
            self._p_est = flight.p_est
            self._p_deck_est = flight.p_deck_est
            t1 = timer()
            laps[1] += flight.estimation_ns
            laps[2] += t1 - t0 - flight.estimation_ns
        else:
            for frm, to, why in flight.step(self.t_s, steps):
                self.event(to, why, frm)
            t1 = timer()
            laps[2] += t1 - t0
        self.t_s += steps * dt_world
        x = flight.x
        X_WB = pose(x[0:3], x[6:9])
        d = sc.scenario.deck.state(self.t_s)
        X_WD = pose(d.p, d.rpy)
        self._p_vehicle = (float(x[0]), float(x[1]), float(x[2]))
        self._p_deck = d.p
        m = self.geom.mapping
        Xp, correction_P = self.allocator(m.deck_target(X_WD))
        corr_C = m.X_CP @ correction_P @ m.X_PC
        self._offsets.record(self._stamp_ns, corr_C[:3, 3])  # what the head will measure
        X_RH = m.X_RC @ corr_C @ m.world_to_cell(X_WB) @ m.X_BH
        t2 = timer()
        laps[3] += t2 - t1
        # One IK step over every elapsed period: its window (the speed and acceleration
        # limits) covers that time, so the commands stay a trajectory in time and the
        # driver's checks (on the stamps) see no spike.
        self.ik_state, res = self.ik.step(self.ik_state, X_RH, dt_s=steps * self.dt)
        t3 = timer()
        laps[4] += t3 - t2
        self.robot_verdict = res.verdict
        lengths = self._platform_lengths(Xp)
        pc = None
        if lengths is None:  # not clearly inside every limit: the reference decides
            pc = check_pose(self.geom.platform, Xp[:3, 3], Xp[:3, :3])
        self.stewart_verdict = Verdict.REACHABLE if pc is None else pc.verdict
        refused = ""
        if not res.send:
            refused = "robot target unreachable: " + "; ".join(res.reasons)
        elif behind := self._behind(res):
            refused = behind
        elif pc is not None and not pc.ok:
            refused = "platform pose refused: " + "; ".join(pc.reasons)
        if refused:
            laps[5] += timer() - t3
            self._hold_all(park=False)
            self.abort(refused)
            return
        if lengths is None:
            lengths = leg_lengths(self.geom.platform, Xp[:3, 3], Xp[:3, :3])
        prev = self._prev_lengths
        speeds = np.zeros(6) if prev is None else (lengths - prev) / (steps * self.dt)
        laps[5] += timer() - t3
        self._send_robot(res.q, res.qd, res.verdict)
        self._send_stewart(lengths, speeds, StewartCommand.ENGAGE)
        t4 = timer()
        if isinstance(flight, EstimatedFlight) and flight.done:
            self.mode = Mode.DONE
            self.armed = False
            self.detail = f"'{sc.scenario.name}' complete: {flight.done}"
            self.event(Phase.HOLD, f"scenario complete after {self.t_s:.1f} s: {flight.done}")
            self._publish_result()
        elif not isinstance(flight, EstimatedFlight) and self.t_s >= sc.scenario.duration_s:
            self.mode = Mode.DONE
            self.armed = False
            self.detail = f"'{sc.scenario.name}' complete"
            self.event(Phase.HOLD, f"scenario complete after {self.t_s:.1f} s")
        laps[5] += timer() - t4

    def _platform_lengths(self, Xp: np.ndarray) -> np.ndarray | None:
        """The leg lengths of platform pose ``Xp`` when it passes every check of
        :func:`check_pose` clearly (compiled figures, each inside its limit by
        ``controller.stewart_fast.MARGIN``); None when the reference must judge it."""
        fast = self._platform_fast
        p = np.ascontiguousarray(Xp[:3, 3])
        R = np.ascontiguousarray(Xp[:3, :3])
        if not (math.isfinite(float(p.sum())) and math.isfinite(float(R.sum()))):
            return None
        if not fast.pose_passes(p, R):
            return None
        return fast.lengths()

    def _send_robot(
        self, q: np.ndarray, qd: np.ndarray, verdict: Verdict, hold: bool = False
    ) -> None:
        if not hold:
            self._last_q = np.array(q)
        if self.geom.robot_config.track is not None:
            track, track_v, arm, arm_v = float(q[0]), float(qd[0]), q[1:], qd[1:]
        else:
            track, track_v, arm, arm_v = 0.0, 0.0, q, qd
        t0 = self.timer_ns()
        self._robot_pub.put(
            RobotJointTarget(
                self._stamp_ns,
                self._next("robot"),
                tuple(float(v) for v in arm),  # type: ignore[arg-type]
                track,
                tuple(float(v) for v in arm_v),  # type: ignore[arg-type]
                track_v,
                verdict,
                hold,
            )
        )
        self._lap_ns[6] += self.timer_ns() - t0

    def _send_stewart(self, lengths: np.ndarray, speeds: np.ndarray, cmd: StewartCommand) -> None:
        self._prev_lengths = np.array(lengths)
        t0 = self.timer_ns()
        self._stewart_pub.put(
            StewartLegTarget(
                self._stamp_ns,
                self._next("stewart"),
                tuple(float(v) for v in lengths),  # type: ignore[arg-type]
                tuple(float(v) for v in speeds),  # type: ignore[arg-type]
                cmd,
            )
        )
        self._lap_ns[6] += self.timer_ns() - t0

    def _hold_all(self, park: bool) -> None:
        # Armed (an unreachable solve, the overrun abort), every cycle. Disarmed, the drivers
        # take a hold as current for HOLD_TIMEOUT_S: one every HOLD_PERIOD_S keeps them
        # holding as asked, and a change (an abort's park, a disarm) goes out at once.
        key = (self.mode, park)
        if not self.armed and key == self._hold_key and self._hold_count < self.hold_every - 1:
            self._hold_count += 1
            return
        self._hold_key, self._hold_count = key, 0
        # Hold at the last commanded position (no jump back to the lagging measurement: the
        # driver brings the robot to rest itself); before any command, at the measured one.
        fb = self.robot_fb.message
        q_hold = (
            self._last_q
            if self._last_q is not None
            else (self._measured_q(fb) if fb is not None else None)
        )
        if q_hold is not None:
            self._send_robot(q_hold, np.zeros_like(q_hold), Verdict.REACHABLE, hold=True)
        sfb = self.stewart_fb.message
        if sfb is not None:
            self._send_stewart(
                np.array(sfb.lengths_m),
                np.zeros(6),
                StewartCommand.PARK if park else StewartCommand.HOLD,
            )
        self._prev_lengths = None

    def _publish_state(self, now_ns: int) -> None:
        # Every cycle while armed (the recording, the report and the end-to-end measure use
        # them all); disarmed, the state changes only by command, and a tenth of the rate
        # serves the dashboard (whose telemetry is decimated to 25 Hz anyway).
        self._state_count += 1
        if (
            not self.armed
            and self.phase == self._state_phase
            and self._state_count % self.idle_state_every
        ):
            t0 = self.timer_ns()
            self._maybe_status(now_ns)
            self._lap_ns[6] += self.timer_ns() - t0
            return
        self._state_phase = self.phase
        fl = self.flight
        if fl is not None:
            x = fl.x
            p = (float(x[0]), float(x[1]), float(x[2]))
            v = (float(x[3]), float(x[4]), float(x[5]))
            rpy = (float(x[6]), float(x[7]), float(x[8]))
            rotors = (float(x[12]), float(x[13]), float(x[14]), float(x[15]))
            u = fl.u
            p_ref = fl.p_ref
        else:
            p = v = rpy = p_ref = (0.0, 0.0, 0.0)
            rotors = u = (0.0, 0.0, 0.0, 0.0)
        lat = self.stats.lateness_ns[-1] / 1e3 if self.stats.lateness_ns else 0.0
        comp = self.stats.compute_ns[-1] / 1e3 if self.stats.compute_ns else 0.0
        t0 = self.timer_ns()
        self._state_pub.put(
            LoopState(
                now_ns,
                self._next("state"),
                self.t_s,
                self.phase,
                self.armed,
                p,
                v,
                rpy,
                self._p_est if isinstance(fl, EstimatedFlight) else p,
                p_ref,
                self._p_deck,
                self._p_deck_est if isinstance(fl, EstimatedFlight) else self._p_deck,
                rotors,
                u,
                comp,
                lat,
                self.stats.missed_deadlines,
                self._stage_last,
            )
        )
        self._maybe_status(now_ns)
        self._lap_ns[6] += self.timer_ns() - t0

    def _maybe_status(self, now_ns: int) -> None:
        if now_ns - self._last_status_ns >= self.status_period_s * 1e9:
            self._last_status_ns = now_ns
            self.publish_status(now_ns)

    def publish_status(self, now_ns: int) -> None:
        p = self.prepared
        st = self.stats
        self._status_pub.put(
            LoopStatus(
                now_ns,
                self._next("status"),
                p.scenario.name if p else "",
                self.armed,
                self.phase,
                self.t_s,
                self.command_seq,
                self.last_refusal,
                st.rate_hz,
                st.cycles,
                st.missed_deadlines,
                st.percentile_us("lateness", 99),
                st.percentile_us("compute", 99),
                self.robot_verdict.name,
                self.stewart_verdict.name,
                "no scenario selected" if p is None else p.check_text,
                self.detail,
                *self._take_stage_summary(),
                self._longest_misses,
                self._longest_misses * self._period_ms,
            )
        )

    def _take_stage_summary(self) -> tuple[Stages, Stages, float]:
        """(mean, max per stage, longest cycle) since the previous status, µs; then reset."""
        n = self._stage_cycles
        if n == 0:
            return NO_STAGES, NO_STAGES, 0.0
        mean = tuple(v / n / 1e3 for v in self._stage_sum)
        mx = tuple(v / 1e3 for v in self._stage_max)
        longest = self._compute_max_ns / 1e3
        for i in range(len(self._stage_sum)):
            self._stage_sum[i] = 0
            self._stage_max[i] = 0
        self._stage_cycles = 0
        self._compute_max_ns = 0
        return mean, mx, longest  # type: ignore[return-value]


def _appender(q: deque[Any]) -> Callable[[Any, int], None]:
    def append(m: Any, _rx_ns: int) -> None:
        q.append(m)

    return append


def _load_scenario(name: str) -> ScenarioSpec:
    """A built-in scenario by name, or a scenario file (TOML) by path."""
    from controller.scenario_spec import load_scenario

    return load_scenario(name)


def _with_overrides(spec: ScenarioSpec, overrides: dict[str, object]) -> ScenarioSpec:
    from controller.scenario_spec import with_overrides

    return with_overrides(spec, dict(overrides))


def _phase_locked(
    loop: CellLoop, periodic: Periodic, lock: PhaseLock
) -> Callable[[int, int], None]:
    """The cycle, then one phase-lock update from the newest robot feedback."""
    last = [-1]

    def step(slot: int, deadline_ns: int) -> None:
        loop.cycle(slot, deadline_ns)
        fb = loop.robot_fb.message
        if fb is None or fb.seq == last[0]:
            return
        last[0] = fb.seq
        if periodic.shifting:
            lock.reset()  # ages measured while the phase moves
            return
        shift = lock.add(fb.target_age_us * 1e3)
        if shift:
            periodic.shift(shift)

    return step


def run_loop(cfg: CellConfig, geom: CellGeometry, bus: Bus, stop: threading.Event) -> CycleStats:
    """Run the loop on the wall clock at the configured rate until ``stop`` is set."""

    # The bus's callback threads share the GIL with the cycle: hand it back within 0.5 ms
    # (CPython's default 5 ms switch interval would delay a deadline by up to that much).
    sys.setswitchinterval(0.0005)
    # Load the compiled kernels now: loading them in the first flying cycle took ~0.2 s,
    # fifty missed deadlines and an abort.
    from controller.closed_loop import warm_up

    warm_up()
    loop = CellLoop(cfg, geom, bus)
    pool = ProcessPoolExecutor(
        max_workers=1,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_check_worker_init,
    )
    loop.check_pool = pool
    keys = Keys(cfg.cell.name)
    bus.declare_alive(keys.alive("loop"))
    loop.select(cfg.scenario.default)
    periodic = Periodic(cfg.loop.rate_hz, spin_us=cfg.loop.spin_us)
    loop.stats = periodic.stats
    step: Callable[[int, int], None] = loop.cycle
    margin_ns = round(cfg.loop.robot_phase_margin_ms * 1e6)
    if margin_ns > 0 and margin_ns < periodic.period_ns:
        step = _phase_locked(loop, periodic, PhaseLock(periodic.period_ns, margin_ns))
    try:
        periodic.run(step, should_stop=stop.is_set)
    finally:
        with contextlib.suppress(Exception):
            loop.abort("the loop is stopping")
            loop.cycle((loop._slot or 0) + 1, time.monotonic_ns())
        pool.shutdown(wait=False, cancel_futures=True)
    return periodic.stats
