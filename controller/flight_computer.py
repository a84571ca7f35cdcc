"""The flight computer: estimators, mission, guidance and control law, one call per control cycle.

What the real-time loop (250 Hz, inputs latched from the bus) and the
offline simulation both call, unchanged. It sees message types, never the
bus (PX4 style): ``hilmsg.sensors`` samples stamped on the gateway clock and
a ``hilmsg.mission.DeckReport``. Per cycle::

    IMU samples ─► ESKF propagation (and its IMU history)
    GPS, baro, heading, camera ─► ESKF updates (gated, latency-compensated)
    camera ─► acquisition gate, or the deck estimator (relative, harmonic banks)
    estimates ─► mission phase and guidance ─► reference
    reference, estimate ─► backstepping ─► U, rotor-speed command

Before the estimator is initialised (it needs an IMU sample, a 3-D GPS fix
and a heading) the output is ``valid = False`` with phase IDLE and the
hover rotor command; the caller decides what to do with it (the simulation
starts in hover, the loop holds).

The object holds state (filters, mission timers) and is deterministic: the
same inputs in the same order give the same outputs.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from controller.backstepping import (
    AxisGains,
    Backstepping,
    ControllerParams,
    ControllerState,
    ControlOutput,
    Measured,
    Reference,
)
from controller.deck_estimator import DeckEstimate, DeckEstimator, DeckEstimatorParams
from controller.eskf import Eskf, EskfParams, NavEstimate
from controller.mission import Mission, MissionInputs, MissionParams
from controller.params import PAPER_VEHICLE, VehicleParams
from controller.sensor_models import R_BC_DOWN
from controller.so3 import Mat3, euler_from_q, mat_from_q, mat_vec, q_mul
from controller.vehicle import euler_rates
from hilmsg.errors import ConfigError
from hilmsg.mission import DeckReport, MissionEvent, Phase
from hilmsg.sensors import (
    AttitudeSample,
    BaroSample,
    GpsFix,
    GpsFixType,
    ImuSample,
    LandingTargetFix,
)

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class FlightComputerConfig:
    control_period_s: float = 0.004  # 250 Hz, one EGM cycle
    yaw_rad: float = 0.0  # heading held throughout (rad, about W's z)
    eskf: EskfParams = field(default_factory=EskfParams)
    deck: DeckEstimatorParams = field(default_factory=DeckEstimatorParams)
    mission: MissionParams = field(default_factory=MissionParams)
    # The vertical loop is stiffer than the paper's (2, 2): it follows a heaving deck's
    # feed-forward with Kp = 10, Kd = 6 (the attitude loops stay ≥ 3× faster).
    controller: ControllerParams = field(
        default_factory=lambda: ControllerParams(z=AxisGains(3.0, 3.0))
    )
    auto_start: bool = True  # SEARCH as soon as the estimator is initialised
    # A deck report at least this good (and static) is a surveyed pad: the camera's fix
    # then aids the vehicle filter's absolute position too.
    camera_aid_max_report_sigma_m: float = 0.2
    require_heading: bool = True
    # Camera mounting, for fixes that carry image angles and a distance but no position
    # (MAVLink LANDING_TARGET without position_valid): looking down, image top to the nose.
    camera_R_BC: Mat3 = R_BC_DOWN
    camera_p_BC_m: Vec3 = (0.0, 0.0, -0.05)
    init_gps_fixes: int = 3  # averaged to initialise the position (σ/√N)
    # The position error the law sees is limited (a carrot): an estimate that jumps by metres
    # (first GPS fixes, a GPS return after an outage) must not command a violent correction.
    max_position_error_h_m: float = 1.5
    max_position_error_v_m: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0005 <= self.control_period_s <= 0.05:
            raise ConfigError(f"control_period_s = {self.control_period_s}: expected 0.5–50 ms")
        if self.init_gps_fixes < 1:
            raise ConfigError("init_gps_fixes must be ≥ 1")
        if not (self.max_position_error_h_m > 0 and self.max_position_error_v_m > 0):
            raise ConfigError("max_position_error_h_m / _v_m must be > 0")


class FlightComputerOutput(NamedTuple):
    t_s: float
    valid: bool  # False before the estimator is initialised (hover command, phase IDLE)
    phase: Phase
    rotor_cmd: Vec4  # rad/s
    u: Vec4  # U1 N, U2..U4 N·m
    reference: Reference
    nav: NavEstimate | None
    deck: DeckEstimate
    events: tuple[MissionEvent, ...]
    control: ControlOutput | None
    fixes: int  # camera fixes received this cycle
    fixes_accepted: int


@dataclass
class _Acquisition:
    times: list[float] = field(default_factory=list)


class FlightComputer:
    """One per-cycle step composing estimation, mission, guidance and control."""

    def __init__(
        self, config: FlightComputerConfig | None = None, vehicle: VehicleParams = PAPER_VEHICLE
    ) -> None:
        self.config = c = config or FlightComputerConfig()
        self.vehicle = vehicle
        self.eskf = Eskf(c.eskf)
        self.deck = DeckEstimator(c.deck)
        self.law = Backstepping(vehicle, c.controller)
        self.mission: Mission | None = None
        self._cstate = ControllerState()
        hover, _ = self.law.mixer.rotor_speeds((vehicle.weight_n, 0.0, 0.0, 0.0))
        self._hover = hover
        self._last_cmd: Vec4 = hover
        self._accel: Vec3 | None = None
        self._gps: list[GpsFix] = []
        self._baro: float | None = None
        self._yaw: float | None = None
        self._report: DeckReport | None = None
        self._acq = _Acquisition()
        self._abort: str | None = None
        self.fixes_total = 0
        self.fixes_accepted = 0
        # Profiling (the loop's per-stage timing): with a clock injected, each step leaves
        # the time spent in estimation (filters) in ``estimation_ns``; the rest is the
        # mission, guidance and control. No clock: nothing is measured.
        self.clock_ns: Callable[[], int] | None = None
        self.estimation_ns = 0

    # -- commands ----------------------------------------------------------------------------

    def request_abort(self, reason: str) -> None:
        """Abort at the next step (safe retreat, then hold). Idempotent."""
        self._abort = reason or "abort requested"

    def start(self, t_s: float) -> None:
        if self.mission is not None:
            self.mission.start(t_s)

    # -- the cycle ---------------------------------------------------------------------------

    def step(
        self,
        t_s: float,
        imu: Sequence[ImuSample],
        gps: Sequence[GpsFix] = (),
        baro: Sequence[BaroSample] = (),
        landing: Sequence[LandingTargetFix] = (),
        deck_report: DeckReport | None = None,
        attitude: Sequence[AttitudeSample] = (),
        contact: bool = False,
        airframe: tuple[Vec3, Vec3] | None = None,
        dt_s: float | None = None,
    ) -> FlightComputerOutput:
        """One control cycle at ``t_s`` (gateway clock, s; the samples' ``stamp_ns`` · 1e-9).

        Each sequence holds the samples that arrived since the previous call,
        oldest first. ``contact`` is the touchdown sensor (landing-gear switch,
        or the cell's contact detection).

        ``airframe`` (Euler angles, body rates) is the hardware-in-the-loop case:
        the sensors ride a robot that reproduces the simulated airframe with its
        own lag (10–50 ms). The airframe's attitude is then known exactly, and the
        inner attitude loop is closed on it: closed through the robot's lag it
        loses ~30° of phase at its bandwidth and oscillates. Position and velocity
        (the navigation, relative to the deck) stay on the sensors' estimates.

        ``dt_s`` is the time since the previous step, for the control law (default: one
        control period). A loop that skipped periods steps once over all of them.
        """
        c = self.config
        dt_law = c.control_period_s if dt_s is None else dt_s
        clock = self.clock_ns
        t_start = clock() if clock is not None else 0
        eskf = self.eskf
        if deck_report is not None:
            self._report = deck_report
        # 1. Vehicle filter: propagate, then the measurements (latency from their stamps).
        if not eskf.initialized:
            self._try_initialize(t_s, imu, gps, baro, attitude)
            if not eskf.initialized:
                if clock is not None:
                    self.estimation_ns = clock() - t_start
                return self._idle(t_s)
        else:
            for s in imu:
                eskf.propagate(s.stamp_ns * 1e-9, s.accel_B_mps2, s.gyro_B_rad_s)
            for g in gps:
                if g.fix >= GpsFixType.FIX_3D:
                    eskf.update_gps(g.stamp_ns * 1e-9, g.p_W_m, g.v_W_mps, g.h_acc_m, g.v_acc_m)
            for b in baro:
                eskf.update_baro(b.stamp_ns * 1e-9, b.altitude_m)
            for a in attitude:
                eskf.update_heading(a.stamp_ns * 1e-9, euler_from_q(a.q_WB)[2])
        t_nav = eskf.t_s
        # 2. Deck: predict with the vehicle's acceleration, then the camera's fixes.
        self.deck.predict(t_nav, eskf.accel_W)
        accepted = 0
        for fix in landing:
            if self._landing_fix(t_nav, fix):
                accepted += 1
        self.fixes_total += len(landing)
        self.fixes_accepted += accepted
        nav = eskf.estimate()
        deck = self.deck.estimate(nav.p_W, nav.v_W, nav.a_W)
        if clock is not None:
            self.estimation_ns = clock() - t_start
        # 3. Mission and guidance.
        mission = self.mission
        assert mission is not None
        rep_p, rep_v = self._report_now(t_s)
        rep_sz = self._report.sigma_z_m if self._report is not None else 0.0
        inp = MissionInputs(
            t_s,
            nav.p_W,
            nav.v_W,
            eskf.horizontal_sigma_m(),
            nav.sigma_p[2],
            deck,
            rep_p,
            rep_v,
            rep_sz,
            contact,
            self._abort,
        )
        self._abort = None
        mission.guidance.shift(eskf.take_correction())
        phase_before = mission.phase
        ref = mission.step(inp)
        if mission.phase is Phase.SEARCH and phase_before is not Phase.SEARCH and self.deck.valid:
            self.deck.invalidate()  # lost: re-acquire through the gate
            self._acq.times.clear()
        # 4. Control on the estimate.
        euler, (wp, wq, wr) = (nav.euler, nav.omega_B) if airframe is None else airframe
        phi, theta, _psi = euler
        w1, w2, w3, w4 = self._last_cmd
        meas = Measured(
            nav.p_W, nav.v_W, euler, euler_rates(phi, theta, wp, wq, wr), -w1 + w2 - w3 + w4
        )
        ctrl_ref = self._limit(ref, nav.p_W)
        self._cstate, out = self.law.step(meas, ctrl_ref, self._cstate, dt_law)
        self._last_cmd = out.rotor_cmd
        return FlightComputerOutput(
            t_s,
            True,
            mission.phase,
            out.rotor_cmd,
            out.u,
            ref,
            nav,
            deck,
            mission.take_events(),
            out,
            len(landing),
            accepted,
        )

    # -- pieces ------------------------------------------------------------------------------

    def _limit(self, ref: Reference, p: Vec3) -> Reference:
        """The reference seen by the law, at most the configured distance from the estimate."""
        c = self.config
        ex, ey, ez = ref.p[0] - p[0], ref.p[1] - p[1], ref.p[2] - p[2]
        eh = math.hypot(ex, ey)
        lh, lv = c.max_position_error_h_m, c.max_position_error_v_m
        if eh <= lh and -lv <= ez <= lv:
            return ref
        k = lh / eh if eh > lh else 1.0
        ez = -lv if ez < -lv else (lv if ez > lv else ez)
        return ref._replace(p=(p[0] + k * ex, p[1] + k * ey, p[2] + ez))

    def _idle(self, t_s: float) -> FlightComputerOutput:
        p = (0.0, 0.0, 0.0)
        return FlightComputerOutput(
            t_s,
            False,
            Phase.IDLE,
            self._hover,
            (self.vehicle.weight_n, 0.0, 0.0, 0.0),
            Reference(p),
            None,
            self.deck.estimate(p, p, p),
            (),
            None,
            0,
            0,
        )

    def _try_initialize(
        self,
        t_s: float,
        imu: Sequence[ImuSample],
        gps: Sequence[GpsFix],
        baro: Sequence[BaroSample],
        attitude: Sequence[AttitudeSample],
    ) -> None:
        if imu:
            self._accel = imu[-1].accel_B_mps2
        for g in gps:
            if g.fix >= GpsFixType.FIX_3D:
                self._gps.append(g)
        if baro:
            self._baro = baro[-1].altitude_m
        if attitude:
            self._yaw = euler_from_q(attitude[-1].q_WB)[2]
        if self._accel is None or len(self._gps) < self.config.init_gps_fixes:
            return
        if self._yaw is None:
            if self.config.require_heading:
                return
            self._yaw = 0.0
        fixes = self._gps[-self.config.init_gps_fixes :]
        n = len(fixes)
        p0 = tuple(sum(f.p_W_m[i] for f in fixes) / n for i in range(3))
        v0 = tuple(sum(f.v_W_mps[i] for f in fixes) / n for i in range(3))
        g = fixes[-1]
        t0 = imu[-1].stamp_ns * 1e-9 if imu else t_s
        pr = self.config.eskf
        # Averaged at rest (the loop starts in hover): the error shrinks as √N.
        sh = max(g.h_acc_m, pr.gps_min_sigma_m) / math.sqrt(n)
        sv = max(g.v_acc_m, pr.gps_min_sigma_m) / math.sqrt(n)
        self.eskf.initialize(
            t0,
            p0,  # type: ignore[arg-type]
            v0,  # type: ignore[arg-type]
            self._accel,
            self._yaw,
            (sh, sh, sv),
            self._baro,
        )
        g = fixes[-1]
        self.deck.t_s = t0
        self.mission = Mission(
            self.config.mission,
            t_s,
            self.eskf.estimate().p_W,
            self.config.yaw_rad,
            quiet_predictor=self.deck.predict_quiet,
            prediction_sigma=self.deck.prediction_sigma,
        )
        if self.config.auto_start:
            self.mission.start(t_s, "estimator initialised: mission started")

    def _report_now(self, t_s: float) -> tuple[Vec3 | None, Vec3 | None]:
        r = self._report
        if r is None:
            return None, None
        dt = t_s - r.stamp_ns * 1e-9
        p, v = r.p_WD_m, r.v_WD_mps
        return (p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt), v

    def _landing_fix(self, t_nav: float, fix: LandingTargetFix) -> bool:
        """One camera fix: ESKF aid (surveyed pad), deck estimator update or acquisition."""
        t_m = fix.stamp_ns * 1e-9
        p_BD = self._fix_position(fix)
        if p_BD is None:
            return False
        eskf = self.eskf
        past = eskf.attitude_at(t_m)
        if past is None:
            return False
        p_B, q_WB = past
        R = mat_from_q(q_WB)
        r_W = mat_vec(R, p_BD)
        rep = self._report
        c = self.config
        if (
            rep is not None
            and max(rep.sigma_p_m, rep.sigma_z_m) <= c.camera_aid_max_report_sigma_m
            and max(abs(v) for v in rep.v_WD_mps) < 0.05
        ):
            sig = max(rep.sigma_p_m, rep.sigma_z_m)
            eskf.update_camera_fix(t_m, p_BD, rep.p_WD_m, sig)
        deck = self.deck
        if not deck.valid:
            return self._acquire(t_nav, t_m, p_B, r_W)
        tilt = eskf.tilt_sigma_rad()
        ok = deck.update_relative(t_nav, t_m, r_W, deck.fix_sigma(r_W, tilt))
        if ok and fix.orientation_valid:
            q_WD = q_mul(q_WB, fix.q_BD)
            roll, pitch, _ = euler_from_q(q_WD)
            rng = math.sqrt(r_W[0] ** 2 + r_W[1] ** 2 + r_W[2] ** 2)
            deck.update_attitude(t_nav, t_m, roll, pitch, rng)
        return ok

    def _fix_position(self, fix: LandingTargetFix) -> Vec3 | None:
        """The deck in body axes: the sender's position, or its image angles and distance."""
        if fix.position_valid:
            return fix.p_BD_m
        if fix.distance_m is None or not fix.distance_m > 0.0:
            return None  # angles alone: no range, no fix
        # Ray in camera axes (x right, y down-image, z along the optical axis), scaled to range.
        tx, ty = math.tan(fix.angle_x_rad), math.tan(fix.angle_y_rad)
        n = math.sqrt(tx * tx + ty * ty + 1.0)
        d = fix.distance_m / n
        c = self.config
        ray = mat_vec(c.camera_R_BC, (tx * d, ty * d, d))
        p = c.camera_p_BC_m
        return (p[0] + ray[0], p[1] + ray[1], p[2] + ray[2])

    def _acquire(self, t_nav: float, t_m: float, p_B: Vec3, r_W: Vec3) -> bool:
        """Gate a detection against the deck report; N consecutive in a window acquire."""
        mp = self.config.mission
        rep = self._report
        p_D = (p_B[0] + r_W[0], p_B[1] + r_W[1], p_B[2] + r_W[2])
        if rep is not None:
            dt = t_m - rep.stamp_ns * 1e-9
            rp = rep.p_WD_m
            rv = rep.v_WD_mps
            pred = (rp[0] + rv[0] * dt, rp[1] + rv[1] * dt)
            gate = mp.acquire_gate_m + 3.0 * rep.sigma_p_m + 3.0 * self.eskf.horizontal_sigma_m()
            if math.hypot(p_D[0] - pred[0], p_D[1] - pred[1]) > gate:
                self._acq.times.clear()
                return False
        times = self._acq.times
        times.append(t_m)
        while times and t_m - times[0] > mp.acquire_window_s:
            del times[0]
        if len(times) < mp.acquire_detections:
            return False
        times.clear()
        v_B = self.eskf.velocity_at(t_m) or self.eskf.estimate().v_W
        if rep is not None:
            v_rel = (rep.v_WD_mps[0] - v_B[0], rep.v_WD_mps[1] - v_B[1], rep.v_WD_mps[2] - v_B[2])
            var_v = rep.sigma_v_mps**2 + 0.1**2
        else:
            v_rel = (-v_B[0], -v_B[1], -v_B[2])
            var_v = self.config.deck.init_velocity_sigma_mps**2
        lag = t_nav - t_m
        r_now = (r_W[0] + v_rel[0] * lag, r_W[1] + v_rel[1] * lag, r_W[2] + v_rel[2] * lag)
        sig = self.deck.fix_sigma(r_W, self.eskf.tilt_sigma_rad())
        self.deck.initialize(t_nav, r_now, v_rel, (sig[0] ** 2, sig[1] ** 2, sig[2] ** 2), var_v)
        return True

    @property
    def hover_command(self) -> Vec4:
        return self._hover


def rotor_hover(vehicle: VehicleParams = PAPER_VEHICLE) -> np.ndarray:
    """The hover rotor speeds (rad/s) as an array."""
    law = Backstepping(vehicle)
    w, _ = law.mixer.rotor_speeds((vehicle.weight_n, 0.0, 0.0, 0.0))
    return np.array(w)
