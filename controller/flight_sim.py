"""The whole loop on simulated time: truth → sensor messages → flight computer → vehicle.

Pure (no clock, no I/O) and seeded. Each control cycle (250 Hz)::

    sensors capture the truth (IMU over the last period, GPS, baro, heading,
    camera, deck report), each message queued until its latency has passed
    → FlightComputer.step(messages that arrived) → rotor command
    → vehicle model, RK4 at 1 kHz, wind → contact test against the deck

The messages are the ``hilmsg`` types the MAVLink driver publishes, stamped
with their capture time on the (simulated) gateway clock, so the flight
computer runs exactly as it will in the real-time loop.

Touchdown (truth): the first instant the landing gear (the centre of mass
``gear_height_m`` lower) reaches the deck's surface plane within the deck's
half-size ``deck.size_m`` of its centre. There is no contact physics: after
touchdown the vehicle keeps tracking the deck (FOLLOW), which is what the
robot does in the cell (paper §5). The run ends ``follow_s`` after
touchdown, 3 s into HOLD, on divergence, or at ``duration_s``.

A run **succeeds** when touchdown happens while the flight computer is in
APPROACH (a planned landing, not a contact during a missed approach or an
abort) and at that instant the horizontal distance from the centre of mass
to the deck centre, the relative vertical and horizontal speeds and the
relative tilt are within the scenario's ``[success]`` limits.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from controller.closed_loop import COLUMNS, Trace
from controller.deck import MovingDeck
from controller.deck_motion import DeckTrack, deck_track
from controller.flight_computer import FlightComputer, FlightComputerConfig, FlightComputerOutput
from controller.params import PAPER_VEHICLE, VehicleParams, WingParams
from controller.scenario_spec import Realization, ScenarioSpec, realize
from controller.sensor_models import (
    CameraState,
    GpsState,
    Noise,
    baro_measure,
    camera_capture,
    camera_latency_s,
    deck_report_measure,
    gps_measure,
    heading_measure,
    imu_initial_bias,
    imu_measure,
    specific_force_B,
)
from controller.so3 import mat_from_euler, q_conj, q_from_euler, q_mul, rotvec_from_q
from controller.vehicle import Idx, VehicleModel
from hilmsg.mission import DeckReport, Phase
from hilmsg.sensors import (
    AttitudeSample,
    BaroSample,
    GpsFix,
    GpsFixType,
    ImuSample,
    LandingTargetFix,
)

Vec3 = tuple[float, float, float]

# Extra columns of a full-loop run, after closed_loop.COLUMNS.
EXTRA_COLUMNS: tuple[str, ...] = (
    "phase",
    "x_est_m",
    "y_est_m",
    "z_est_m",
    "vx_est_mps",
    "vy_est_mps",
    "vz_est_mps",
    "roll_est_rad",
    "pitch_est_rad",
    "yaw_est_rad",
    "sigma_x_m",
    "sigma_y_m",
    "sigma_z_m",
    "deck_valid",
    "rel_x_est_m",
    "rel_y_est_m",
    "rel_z_est_m",
    "rel_x_m",
    "rel_y_m",
    "rel_z_m",
    "sigma_rel_x_m",
    "sigma_rel_y_m",
    "sigma_rel_z_m",
    "heave_est_m",
    "heave_m",
    "deck_roll_est_rad",
    "deck_pitch_est_rad",
    "deck_roll_rad",
    "deck_pitch_rad",
    "marker_age_s",
    "fixes",
    "clearance_m",
    "rel_vx_est_mps",
    "rel_vy_est_mps",
    "rel_vz_est_mps",
    "rel_vx_mps",
    "rel_vy_mps",
    "rel_vz_mps",
)
ALL_COLUMNS = COLUMNS + EXTRA_COLUMNS
XCOL = {name: i for i, name in enumerate(ALL_COLUMNS)}


@dataclass(frozen=True, slots=True)
class Touchdown:
    """The truth at contact (SI; speeds relative to the deck's surface point)."""

    t_s: float
    phase: str  # the flight computer's phase at contact
    dx_m: float  # centre of mass minus deck centre, W
    dy_m: float
    horizontal_error_m: float
    vertical_speed_mps: float  # closing speed, > 0 toward the deck
    horizontal_speed_mps: float
    relative_tilt_deg: float  # between the body's z and the deck's normal


@dataclass
class RunResult:
    """Summary of one run (JSON-able through :meth:`as_dict`) and, optionally, its trace."""

    scenario: str
    seed: int
    success: bool
    outcome: str  # why: "landed", or the reason of the failure
    touchdown: Touchdown | None
    time_to_land_s: float | None
    missed_approaches: int
    marker_losses: int
    searches: int
    final_phase: str
    phases: list[tuple[float, str]]  # (t entered, phase)
    events: list[tuple[float, str, str, str]]  # (t, from, to, reason)
    estimator: dict[str, float]
    sim_time_s: float
    wall_time_s: float
    cycles: int
    trace: Trace | None = None
    extra: np.ndarray | None = None  # rows of EXTRA_COLUMNS, aligned with trace.data

    def as_dict(self) -> dict[str, Any]:
        td = self.touchdown
        return {
            "scenario": self.scenario,
            "seed": self.seed,
            "success": self.success,
            "outcome": self.outcome,
            "touchdown": None
            if td is None
            else {k: getattr(td, k) for k in td.__dataclass_fields__},
            "time_to_land_s": self.time_to_land_s,
            "missed_approaches": self.missed_approaches,
            "marker_losses": self.marker_losses,
            "searches": self.searches,
            "final_phase": self.final_phase,
            "phases": self.phases,
            "events": self.events,
            "estimator": self.estimator,
            "sim_time_s": self.sim_time_s,
            "wall_time_s": self.wall_time_s,
            "cycles": self.cycles,
        }


@dataclass
class ErrorSums:
    """Running sums for RMSE."""

    sums: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    maxima: dict[str, float] = field(default_factory=dict)

    def add(self, key: str, e2: float) -> None:
        self.sums[key] = self.sums.get(key, 0.0) + e2
        self.counts[key] = self.counts.get(key, 0) + 1
        e = math.sqrt(e2)
        if e > self.maxima.get(key, 0.0):
            self.maxima[key] = e

    def add_estimates(
        self,
        nav: Any,
        de: Any,
        phase: Phase,
        p_WB: tuple[float, float, float],
        v_WB: tuple[float, float, float],
        q_WB: Any,
        rel_true: tuple[float, float, float],
    ) -> None:
        """One sample of the estimators against the truth: the navigation filter's position,
        velocity and attitude (``nav``, if any), the deck estimator's relative position
        (``de``, while valid in TRACK, OBSERVE and APPROACH; also as dropout error while its
        last fix is older than 0.2 s). The simulation and the cell's flight on the sensors
        both measure their estimators with it."""
        if nav is not None:
            e_p = (
                (nav.p_W[0] - p_WB[0]) ** 2
                + (nav.p_W[1] - p_WB[1]) ** 2
                + (nav.p_W[2] - p_WB[2]) ** 2
            )
            self.add("position_m", e_p)
            self.add(
                "velocity_mps",
                (nav.v_W[0] - v_WB[0]) ** 2
                + (nav.v_W[1] - v_WB[1]) ** 2
                + (nav.v_W[2] - v_WB[2]) ** 2,
            )
            dq = rotvec_from_q(q_mul(q_conj(nav.q_WB), q_WB))
            self.add(
                "attitude_deg", math.degrees(math.sqrt(dq[0] ** 2 + dq[1] ** 2 + dq[2] ** 2)) ** 2
            )
        if de.valid and phase in (Phase.TRACK, Phase.OBSERVE, Phase.APPROACH):
            eh = (de.relative[0] - rel_true[0]) ** 2 + (de.relative[1] - rel_true[1]) ** 2
            ez = (de.relative[2] - rel_true[2]) ** 2
            self.add("deck_relative_horizontal_m", eh)
            self.add("deck_relative_vertical_m", ez)
            if de.age_s > 0.2:
                self.add("deck_relative_horizontal_dropout_m", eh)
                self.add("deck_relative_vertical_dropout_m", ez)

    def result(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for k, s in self.sums.items():
            n = self.counts[k]
            out[f"{k}_rmse"] = math.sqrt(s / n) if n else 0.0
            out[f"{k}_max"] = self.maxima.get(k, 0.0)
        return out


def flight_computer_config(real: Realization) -> FlightComputerConfig:
    spec = real.spec
    return FlightComputerConfig(
        control_period_s=0.004,
        yaw_rad=real.flight.start_yaw_rad,
        eskf=replace(spec.estimator.eskf, imu_rate_hz=spec.sensors.imu.rate_hz),
        deck=real.deck_estimator,
        mission=spec.mission,
    )


def _vehicle(spec: ScenarioSpec) -> VehicleParams:
    if spec.wing:
        return PAPER_VEHICLE
    return replace(PAPER_VEHICLE, wing=WingParams(enabled=False))


def fly(
    spec: ScenarioSpec,
    seed: int = 0,
    record: bool = True,
    config: FlightComputerConfig | None = None,
) -> RunResult:
    """Fly one seeded realisation of ``spec`` through the whole loop (module docstring)."""
    wall0 = time.perf_counter()
    real = realize(spec, seed)
    fc_cfg = config or flight_computer_config(real)
    vehicle = _vehicle(spec)
    fc = FlightComputer(fc_cfg, vehicle)
    model = VehicleModel.from_params(vehicle, motor_dynamics=spec.motor_dynamics)
    dt = fc_cfg.control_period_s
    substeps = 4
    h = dt / substeps
    sens = spec.sensors
    imu_per_cycle = round(sens.imu.rate_hz * dt)
    if (
        imu_per_cycle < 1
        or substeps % imu_per_cycle
        or abs(imu_per_cycle / dt - sens.imu.rate_hz) > 1e-6
    ):
        raise ValueError(f"IMU rate {sens.imu.rate_hz} Hz: must be 250, 500 or 1000 Hz")
    steps_per_imu = substeps // imu_per_cycle
    h_imu = steps_per_imu * h
    n_max = round(spec.duration_s / dt) + 1
    deck = real.deck
    track = _DeckTable(deck, dt)
    wind_model = real.flight.wind
    calm = wind_model.calm
    gear = spec.mission.gear_height_m
    deck_size = spec.deck.size_m

    noise = Noise(np.random.default_rng(real.sensor_seed))
    imu_bias = imu_initial_bias(sens.imu, noise)
    baro_bias = sens.baro.bias_sigma_m * noise.normal()
    yaw_bias = sens.heading.yaw_bias_sigma_rad * noise.normal()
    gps_state = GpsState()
    cam_state = CameraState()
    rep_err: Vec3 | None = None

    x = model.hover_state(real.flight.start_p_W, real.flight.start_yaw_rad)
    w_cmd = np.array(fc.hover_command)
    wind = np.zeros(3)
    # Sensor schedules: next capture time (s) and pending deliveries (delivery time, message).
    next_gps = next_baro = next_head = next_cam = next_rep = 0.0
    q_gps: deque[tuple[float, GpsFix]] = deque()
    q_cam: deque[tuple[float, LandingTargetFix]] = deque()
    q_rep: deque[tuple[float, DeckReport]] = deque()
    last_cam_delivery = 0.0
    seq = {"imu": 0, "gps": 0, "baro": 0, "head": 0, "cam": 0, "rep": 0}
    imu_pending: list[ImuSample] = []

    def ns(t: float) -> int:
        return round(t * 1e9)

    # The IMU sample at t = 0 (at rest in hover).
    R0 = mat_from_euler(x[6], x[7], x[8])
    imu_bias, acc, gyr = imu_measure(
        sens.imu,
        imu_bias,
        specific_force_B(R0, (0.0, 0.0, 0.0)),
        (0.0, 0.0, 0.0),
        1.0 / sens.imu.rate_hz,
        noise,
    )
    imu_pending.append(ImuSample(0, 0, 0, acc, gyr))

    rows: list[tuple[float, ...]] = []
    extra: list[tuple[float, ...]] = []
    err = ErrorSums()
    phases: list[tuple[float, str]] = [(0.0, Phase.IDLE.name)]
    events: list[tuple[float, str, str, str]] = []
    touchdown: Touchdown | None = None
    contact = False
    hold_since: float | None = None
    outcome = ""
    last_out: FlightComputerOutput | None = None
    k = 0
    track_p, track_v, track_rpy = track.p, track.v, track.rpy
    R_WB = R0
    empty: tuple[()] = ()
    for k in range(n_max):
        t = k * dt
        track.ensure(k + 1)
        xs = x.tolist()
        phi, theta, psi = xs[6], xs[7], xs[8]
        q_WB = q_from_euler(phi, theta, psi)
        p_WB = (xs[0], xs[1], xs[2])
        v_WB = (xs[3], xs[4], xs[5])
        tp = track_p[k]
        p_WD = (tp[0], tp[1], tp[2])
        rpy_D = track_rpy[k]
        # --- sensors (captured now, delivered after their latency) ---------------------------
        gps_in: list[GpsFix] | tuple[()] = empty
        baro_in: list[BaroSample] | tuple[()] = empty
        head_in: list[AttitudeSample] | tuple[()] = empty
        cam_in: list[LandingTargetFix] | tuple[()] = empty
        rep_in: DeckReport | None = None
        if t + 1e-9 >= next_gps:
            gdt = 1.0 / sens.gps.rate_hz
            next_gps += gdt
            gps_state, rd = gps_measure(sens.gps, gps_state, t, p_WB, v_WB, gdt, noise)
            msg = GpsFix(
                ns(t),
                ns(t + sens.gps.latency_s),
                seq["gps"],
                GpsFixType.FIX_3D if rd.valid else GpsFixType.NO_FIX,
                rd.p_W_m,
                rd.v_W_mps,
                sens.gps.sigma_h_m if rd.valid else 99.0,
                sens.gps.sigma_v_m if rd.valid else 99.0,
                sens.gps.satellites if rd.valid else 3,
            )
            seq["gps"] += 1
            q_gps.append((t + sens.gps.latency_s, msg))
        if t + 1e-9 >= next_baro:
            bdt = 1.0 / sens.baro.rate_hz
            next_baro += bdt
            baro_bias, alt, pres = baro_measure(sens.baro, baro_bias, p_WB[2], bdt, noise)
            baro_in = [BaroSample(ns(t), ns(t), seq["baro"], pres, alt, sens.baro.temperature_c)]
            seq["baro"] += 1
        if t + 1e-9 >= next_head:
            next_head += 1.0 / sens.heading.rate_hz
            qm = heading_measure(sens.heading, yaw_bias, q_WB, noise)
            head_in = [AttitudeSample(ns(t), ns(t), seq["head"], qm, (xs[9], xs[10], xs[11]))]
            seq["head"] += 1
        if t + 1e-9 >= next_cam:
            next_cam += 1.0 / sens.camera.rate_hz
            R_WD = mat_from_euler(rpy_D[0], rpy_D[1], rpy_D[2])
            q_WD = q_from_euler(rpy_D[0], rpy_D[1], rpy_D[2])
            n_WD = (R_WD[2], R_WD[5], R_WD[8])
            cam_state, fix, _why = camera_capture(
                sens.camera,
                cam_state,
                t,
                p_WB,
                R_WB,
                q_WB,
                (xs[9], xs[10], xs[11]),
                p_WD,
                n_WD,
                q_WD,
                noise,
            )
            if fix is not None:
                lat = camera_latency_s(sens.camera, noise)
                deliver = max(t + lat, last_cam_delivery)
                last_cam_delivery = deliver
                q_cam.append(
                    (
                        deliver,
                        LandingTargetFix(
                            ns(t),
                            ns(deliver),
                            seq["cam"],
                            sens.camera.target_id,
                            fix.angle_x_rad,
                            fix.angle_y_rad,
                            fix.distance_m,
                            fix.p_BD_m,
                            True,
                            fix.q_BD,
                            True,
                        ),
                    )
                )
                seq["cam"] += 1
        if t + 1e-9 >= next_rep:
            next_rep += 1.0 / spec.report.rate_hz
            mp = deck.mean(t)
            rep_err, rp, rv = deck_report_measure(spec.report, rep_err, mp[0], mp[1], noise)
            q_rep.append(
                (
                    t + spec.report.latency_s,
                    DeckReport(
                        ns(t),
                        seq["rep"],
                        rp,
                        rv,
                        spec.report.sigma_p_m,
                        spec.report.sigma_z_m,
                        spec.report.sigma_v_mps,
                    ),
                )
            )
            seq["rep"] += 1
        if q_gps and q_gps[0][0] <= t + 1e-9:
            gps_in = []
            while q_gps and q_gps[0][0] <= t + 1e-9:
                gps_in.append(q_gps.popleft()[1])
        if q_cam and q_cam[0][0] <= t + 1e-9:
            cam_in = []
            while q_cam and q_cam[0][0] <= t + 1e-9:
                cam_in.append(q_cam.popleft()[1])
        while q_rep and q_rep[0][0] <= t + 1e-9:
            rep_in = q_rep.popleft()[1]

        # --- the flight computer ---------------------------------------------------------
        out = fc.step(t, imu_pending, gps_in, baro_in, cam_in, rep_in, head_in, contact)
        imu_pending = []
        last_out = out
        for ev in out.events:
            events.append((ev.t_s, ev.from_phase.name, ev.to_phase.name, ev.reason))
            if ev.to_phase is not ev.from_phase:
                phases.append((ev.t_s, ev.to_phase.name))
        w_cmd[:] = out.rotor_cmd

        # --- truth bookkeeping -----------------------------------------------------------
        rel_true = (p_WD[0] - p_WB[0], p_WD[1] - p_WB[1], p_WD[2] - p_WB[2])
        nav = out.nav
        de = out.deck
        heave_true = p_WD[2] - deck.p0[2]
        if k % 5 == 0:
            err.add_estimates(nav, de, out.phase, p_WB, v_WB, q_WB, rel_true)
        clearance = p_WB[2] - gear - p_WD[2]
        if record:
            ref = out.reference
            ctrl = out.control
            sat = 0.0
            if ctrl is not None and (
                ctrl.rotor_saturated or ctrl.tilt_limited or ctrl.thrust_limited
            ):
                sat = 1.0
            rows.append(
                (
                    t,
                    *xs,
                    *ref.p,
                    *ref.v,
                    *p_WD,
                    *out.u,
                    *out.rotor_cmd,
                    ctrl.phi_d if ctrl else 0.0,
                    ctrl.theta_d if ctrl else 0.0,
                    ctrl.lyapunov if ctrl else 0.0,
                    wind[0],
                    wind[1],
                    wind[2],
                    sat,
                )
            )
            ne = nav
            extra.append(
                (
                    float(out.phase),
                    *(ne.p_W if ne else (math.nan,) * 3),
                    *(ne.v_W if ne else (math.nan,) * 3),
                    *(ne.euler if ne else (math.nan,) * 3),
                    *(ne.sigma_p if ne else (math.nan,) * 3),
                    1.0 if de.valid else 0.0,
                    *(de.relative if de.valid else (math.nan,) * 3),
                    *rel_true,
                    *(de.sigma_relative if de.valid else (math.nan,) * 3),
                    de.oscillation[0][2] if de.valid else math.nan,
                    heave_true,
                    de.roll if de.valid else math.nan,
                    de.pitch if de.valid else math.nan,
                    float(rpy_D[0]),
                    float(rpy_D[1]),
                    min(de.age_s, 1e3),
                    float(out.fixes),
                    clearance,
                    *(de.relative_rate if de.valid else (math.nan,) * 3),
                    track_v[k][0] - v_WB[0],
                    track_v[k][1] - v_WB[1],
                    track_v[k][2] - v_WB[2],
                )
            )

        # --- end conditions --------------------------------------------------------------
        if touchdown is not None and t >= touchdown.t_s + spec.follow_s:
            break
        if out.phase is Phase.HOLD:
            hold_since = t if hold_since is None else hold_since
            if t - hold_since >= 3.0:
                break
        # --- physics over the period, IMU samples along it ---------------------------------
        if not calm and k % WIND_EVERY == 0:
            wind[:] = wind_model.at(t)  # held for WIND_EVERY cycles (its spectrum ends at 1.6 Hz)
        xn = xs
        for i in range(imu_per_cycle):
            v0 = (xn[3], xn[4], xn[5])
            w0 = (xn[9], xn[10], xn[11])
            model.advance_in_place(x, w_cmd, wind, h, steps_per_imu)
            ts = t + (i + 1) * h_imu
            xn = x.tolist()
            a_W = ((xn[3] - v0[0]) / h_imu, (xn[4] - v0[1]) / h_imu, (xn[5] - v0[2]) / h_imu)
            R_WB = mat_from_euler(xn[6], xn[7], xn[8])
            om = (0.5 * (w0[0] + xn[9]), 0.5 * (w0[1] + xn[10]), 0.5 * (w0[2] + xn[11]))
            imu_bias, acc, gyr = imu_measure(
                sens.imu, imu_bias, specific_force_B(R_WB, a_W), om, h_imu, noise
            )
            imu_pending.append(ImuSample(ns(ts), ns(ts), seq["imu"], acc, gyr))
            seq["imu"] += 1
        if not math.isfinite(x[0]) or abs(x[Idx.PZ]) > 1e4:
            outcome = "diverged"
            break
        # --- contact at the end of the period ----------------------------------------------
        # Cheap pre-test: far above the deck (its tilt moves the surface by < 0.5 m over it).
        if touchdown is None and xn[2] - gear - track_p[k + 1][2] < 0.5:
            td = _contact(x, track, k + 1, gear, deck_size, t + dt, out.phase)
            if td is not None:
                touchdown = td
                contact = True
            elif xn[2] - gear < track_p[k + 1][2] - 1.0:
                outcome = "descended past the deck (beside it)"
                break

    sim_time = (k + 1) * dt
    mission = fc.mission
    success, why = verdict(spec, touchdown, outcome)
    if not why:
        why = "landed"
    if mission is not None and mission.abort_reason and not success:
        why = f"{why} (abort: {mission.abort_reason})"
    trace = None
    extra_arr = None
    if record and rows:
        trace = Trace(scenario=real.flight, data=np.array(rows, dtype=float))
        extra_arr = np.array(extra, dtype=float)
    est = err.result()
    est["eskf_gps_refused"] = float(fc.eskf.gps_pos.refused)
    est["deck_fixes_refused"] = float(fc.deck.refused)
    est["deck_fixes_accepted"] = float(fc.deck.accepted)
    est["deck_nis_mean"] = fc.deck.nis_mean
    return RunResult(
        scenario=spec.name,
        seed=seed,
        success=success,
        outcome=why,
        touchdown=touchdown,
        time_to_land_s=touchdown.t_s if touchdown else None,
        missed_approaches=mission.missed_approaches if mission else 0,
        marker_losses=mission.marker_losses if mission else 0,
        searches=mission.searches if mission else 0,
        final_phase=(last_out.phase.name if last_out else Phase.IDLE.name),
        phases=phases,
        events=events,
        estimator=est,
        sim_time_s=sim_time,
        wall_time_s=time.perf_counter() - wall0,
        cycles=k + 1,
        trace=trace,
        extra=extra_arr,
    )


WIND_EVERY = 5  # cycles: the wind is evaluated at 50 Hz


class _DeckTable:
    """The deck's truth at the ticks k·dt, as lists, computed (vectorised) a block at a time."""

    def __init__(self, deck: MovingDeck, dt: float, block: int = 2500) -> None:
        self._deck, self._dt, self._block = deck, dt, block
        self.p: list[list[float]] = []
        self.v: list[list[float]] = []
        self.rpy: list[list[float]] = []
        self.rate: list[list[float]] = []

    def ensure(self, k: int) -> None:
        while k >= len(self.p):
            n0 = len(self.p)
            tr: DeckTrack = deck_track(self._deck, (n0 + np.arange(self._block)) * self._dt)
            self.p += tr.p.tolist()
            self.v += tr.v.tolist()
            self.rpy += tr.rpy.tolist()
            self.rate += tr.rpy_rate.tolist()


def _contact(
    x: np.ndarray, track: _DeckTable, i: int, gear: float, size: float, t: float, phase: Phase
) -> Touchdown | None:
    """Touchdown if the gear is at or below the deck's surface plane over the deck."""
    return touchdown_on(
        x, track.p[i], track.v[i], track.rpy[i], track.rate[i], gear, size, t, phase
    )


def touchdown_on(
    x: np.ndarray,
    p_D: Sequence[float],
    v_D: Sequence[float],
    rpy: Sequence[float],
    rate: Sequence[float],
    gear: float,
    size: float,
    t: float,
    phase: Phase,
) -> Touchdown | None:
    """The touchdown of the vehicle state ``x`` on the deck at ``p_D`` (velocity ``v_D``,
    attitude ``rpy``, its rates ``rate``), if the gear is at or below the deck's surface
    plane over the pad; None otherwise. One definition for the simulation and the cell."""
    R_WD = mat_from_euler(rpy[0], rpy[1], rpy[2])
    n = (R_WD[2], R_WD[5], R_WD[8])
    dx, dy = float(x[0] - p_D[0]), float(x[1] - p_D[1])
    z_surface = float(p_D[2]) - (n[0] * dx + n[1] * dy) / n[2]
    if x[Idx.PZ] - gear > z_surface:
        return None
    if max(abs(dx), abs(dy)) > size:
        return None
    # The deck's velocity at the contact point (heave + roll/pitch rates × lever arm, small).
    vz_point = float(v_D[2]) + float(rate[0]) * dy - float(rate[1]) * dx
    vz_rel = float(x[Idx.VZ]) - vz_point
    vh = math.hypot(float(x[Idx.VX]) - v_D[0], float(x[Idx.VY]) - v_D[1])
    R_WB = mat_from_euler(float(x[6]), float(x[7]), float(x[8]))
    zb = (R_WB[2], R_WB[5], R_WB[8])
    cosang = max(-1.0, min(1.0, zb[0] * n[0] + zb[1] * n[1] + zb[2] * n[2]))
    return Touchdown(
        t_s=t,
        phase=phase.name,
        dx_m=dx,
        dy_m=dy,
        horizontal_error_m=math.hypot(dx, dy),
        vertical_speed_mps=-vz_rel,
        horizontal_speed_mps=vh,
        relative_tilt_deg=math.degrees(math.acos(cosang)),
    )


def verdict(spec: ScenarioSpec, td: Touchdown | None, outcome: str) -> tuple[bool, str]:
    """(success, why not) of a run by the scenario's success criteria."""
    s = spec.success
    if td is None:
        return False, outcome or "no touchdown"
    if td.phase != Phase.APPROACH.name:
        return False, f"contact during {td.phase}"
    why = []
    if td.horizontal_error_m > s.max_horizontal_error_m:
        why.append(f"touchdown error {td.horizontal_error_m:.3f} m > {s.max_horizontal_error_m} m")
    if td.vertical_speed_mps > s.max_vertical_speed_mps:
        why.append(f"vertical speed {td.vertical_speed_mps:.2f} m/s > {s.max_vertical_speed_mps}")
    if td.horizontal_speed_mps > s.max_horizontal_speed_mps:
        why.append(
            f"horizontal speed {td.horizontal_speed_mps:.2f} m/s > {s.max_horizontal_speed_mps}"
        )
    if td.relative_tilt_deg > s.max_relative_tilt_deg:
        why.append(f"relative tilt {td.relative_tilt_deg:.1f}° > {s.max_relative_tilt_deg}°")
    return (not why), "; ".join(why)
