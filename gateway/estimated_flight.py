"""The loop's flight stage on real sensors: the flight computer flies the simulated vehicle
from the sensor head's measurements (MAVLink) mapped back to the world.

Each cycle::

    samples since the last cycle (cell frame, gateway clock)
      → SensorMapper (cell → W, the cell's scale) → FlightComputer.step
      → rotor command → vehicle model (RK4, 1 kHz) → X_WB for the robot

The inner attitude loop is closed on the simulated airframe's own attitude
(``FlightComputer.step(airframe=...)``): the robot reproduces it with 10–50 ms
of lag, which would destabilise that loop; navigation (position, velocity,
the deck) runs on the sensors. Every sample describes the head, i.e. the vehicle
``head_lag_s`` earlier (the robot's lag), and is stamped so.

The deck the flight computer is told about comes from the scenario (the ship's
own position report: its mean motion with the report's noise, at the report's
rate); the deck it *sees* is the platform, through the camera on the head.
Contact is the simulated vehicle's own: its gear reaching the scenario deck's
surface over the pad (the cell's contact detection). The run ends ``follow_s``
after touchdown, 3 s into HOLD, or at the scenario's ``duration_s``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, replace
from typing import Any, TypeVar

import numpy as np

from controller.flight_computer import FlightComputer
from controller.flight_sim import (
    ErrorSums,
    Touchdown,
    flight_computer_config,
    touchdown_on,
    verdict,
)
from controller.params import PAPER_VEHICLE, WingParams
from controller.scenario_spec import ScenarioSpec, realize
from controller.sensor_models import Noise, deck_report_measure
from controller.so3 import q_from_euler
from controller.vehicle import Idx, VehicleModel
from gateway.sensor_mapping import NO_OFFSET, HeadOffset, SensorMapper
from hilmsg.mission import DeckReport, MissionEvent, Phase
from hilmsg.sensors import AttitudeSample, BaroSample, GpsFix, ImuSample, LandingTargetFix

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


class EstimatedFlight:
    """One run of a scenario on the cell's sensors (see the module doc). Not thread-safe:
    the loop's cycle owns it."""

    def __init__(
        self,
        spec: ScenarioSpec,
        mapper: SensorMapper,
        dt_s: float,
        substeps: int,
        seed: int = 0,
        head_lag_s: float = 0.0,
        clock_ns: Callable[[], int] | None = None,
    ) -> None:
        real = realize(spec, seed)
        self.spec = spec
        self.real = real
        self.mapper = mapper
        vehicle = PAPER_VEHICLE if spec.wing else replace(PAPER_VEHICLE, wing=WingParams(False))
        self.fc = FlightComputer(flight_computer_config(real), vehicle)
        self.model = VehicleModel.from_params(vehicle, motor_dynamics=spec.motor_dynamics)
        self.deck = real.deck
        self.dt = dt_s
        self.h = dt_s / substeps
        self.substeps = substeps
        flight = real.flight
        self.x = self.model.hover_state(flight.start_p_W, flight.start_yaw_rad)
        self.w_cmd = np.array(self.fc.hover_command)
        self.wind = np.zeros(3)
        self.phase = Phase.IDLE
        self.p_ref: Vec3 = flight.start_p_W
        self.p_est: Vec3 = flight.start_p_W
        self.p_deck_est: Vec3 = (0.0, 0.0, 0.0)
        self.u: Vec4 = (0.0, 0.0, 0.0, 0.0)
        self.touchdown_t: float | None = None
        self.touchdown: Touchdown | None = None  # measured as the simulation measures it
        self.phases: list[tuple[float, str]] = [(0.0, Phase.IDLE.name)]
        self.events: list[tuple[float, str, str, str]] = []
        self.err = ErrorSums()
        self._steps = 0
        self.t_end = 0.0  # scenario time reached
        self.hold_since: float | None = None
        self.contact = False
        self.done = ""
        self._noise = Noise(np.random.default_rng(seed + 7))
        self._rep_err: Vec3 | None = None
        self._next_report = 0.0
        self._rep_seq = 0
        # The head reproduces the vehicle this much later (the robot's lag): its samples
        # describe the vehicle as it was then, and are stamped so.
        self.head_lag_ns = round(head_lag_s * 1e9)
        # Per-stage timing of the last step (ns): estimation (the samples mapped to the
        # world, the filters), flight (mission, guidance, control, the vehicle model).
        self.clock_ns = clock_ns
        self.fc.clock_ns = clock_ns
        self.estimation_ns = 0
        self.flight_ns = 0

    def _report(self, t: float, now_ns: int) -> DeckReport | None:
        rep = self.spec.report
        if t + 1e-9 < self._next_report:
            return None
        self._next_report += 1.0 / rep.rate_hz
        mp = self.deck.mean(t)
        self._rep_err, p, v = deck_report_measure(rep, self._rep_err, mp[0], mp[1], self._noise)
        self._rep_seq += 1
        return DeckReport(
            now_ns, self._rep_seq, p, v, rep.sigma_p_m, rep.sigma_z_m, rep.sigma_v_mps
        )

    def step(
        self,
        t: float,
        now_ns: int,
        head_attitude: Callable[[int], np.ndarray],
        imu: Sequence[ImuSample],
        gps: Sequence[GpsFix],
        baro: Sequence[BaroSample],
        attitude: Sequence[AttitudeSample],
        landing: Sequence[LandingTargetFix],
        head_offset: Callable[[int], HeadOffset] | None = None,
        steps: int = 1,
    ) -> list[MissionEvent]:
        """``steps`` periods from scenario time ``t`` (s); ``now_ns`` the gateway clock.
        Returns the flight computer's events.

        The flight computer steps once, whatever ``steps``: after skipped periods (a late
        cycle) only the vehicle model integrates the whole interval, with the command held
        (what a real vehicle does while its flight computer is late); the costly parts run
        once, so that a late cycle costs no more than a normal one.

        Samples are in the cell frame, as the drivers publish them;
        ``head_attitude(stamp_ns)`` is the head's R_CH at an IMU sample's stamp;
        ``head_offset(stamp_ns)`` the deck allocation's shift of the head in the cell at the
        instant the head was commanded to (``gateway.sensor_mapping``; None: no shift)."""
        clock = self.clock_ns
        t0 = clock() if clock is not None else 0
        m = self.mapper
        lag = self.head_lag_ns
        dt = self.dt * steps

        def off(stamp_ns: int) -> HeadOffset:
            return NO_OFFSET if head_offset is None else head_offset(stamp_ns - lag)

        x = self.x
        airframe = (
            (float(x[Idx.PHI]), float(x[Idx.THETA]), float(x[Idx.PSI])),
            (float(x[Idx.P]), float(x[Idx.Q]), float(x[Idx.R])),
        )
        imu_W = [_earlier(m.imu(s, head_attitude(s.stamp_ns), off(s.stamp_ns)), lag) for s in imu]
        gps_W = [_earlier(m.gps(s, off(s.stamp_ns)), lag) for s in gps]
        baro_W = [_earlier(m.baro(s, off(s.stamp_ns)), lag) for s in baro]
        landing_W = [_earlier(m.landing(s), lag) for s in landing]
        attitude_W = [_earlier(m.attitude(s), lag) for s in attitude]
        t1 = clock() if clock is not None else 0
        out = self.fc.step(
            now_ns * 1e-9,
            imu_W,
            gps_W,
            baro_W,
            landing_W,
            self._report(t, now_ns),
            attitude_W,
            self.contact,
            airframe,
            dt_s=dt,
        )
        for ev in out.events:  # stamped on the gateway's clock: kept in scenario time
            self.events.append((t, ev.from_phase.name, ev.to_phase.name, ev.reason))
            if ev.to_phase is not ev.from_phase:
                self.phases.append((t, ev.to_phase.name))
        if self._steps % 5 == 0:  # every 5th step (50 Hz), as the simulation samples them
            d = self.deck.state(t)
            self.err.add_estimates(
                out.nav,
                out.deck,
                out.phase,
                (float(x[0]), float(x[1]), float(x[2])),
                (float(x[3]), float(x[4]), float(x[5])),
                q_from_euler(float(x[Idx.PHI]), float(x[Idx.THETA]), float(x[Idx.PSI])),
                (d.p[0] - float(x[0]), d.p[1] - float(x[1]), d.p[2] - float(x[2])),
            )
        self._steps += 1
        self.phase = out.phase
        self.u = out.u
        self.p_ref = out.reference.p
        if out.nav is not None:
            self.p_est = out.nav.p_W
        if out.deck.valid:
            (mp, _mv, _ma), (hp, _hv, _ha) = out.deck.mean, out.deck.oscillation
            self.p_deck_est = (mp[0] + hp[0], mp[1] + hp[1], mp[2] + hp[2])
        self.w_cmd[:] = out.rotor_cmd
        wind = self.real.flight.wind
        if not wind.calm:
            self.wind[:] = wind.at(t)
        self.model.advance_in_place(self.x, self.w_cmd, self.wind, self.h, self.substeps * steps)
        t_next = t + dt
        self.t_end = t_next
        if not self.contact:
            d = self.deck.state(t_next)
            td = touchdown_on(
                self.x,
                d.p,
                d.v,
                d.rpy,
                d.rpy_rate,
                self.spec.mission.gear_height_m,
                self.spec.deck.size_m,
                t_next,
                self.phase,
            )
            if td is not None:
                self.contact = True
                self.touchdown_t = t_next
                self.touchdown = td
        if self.touchdown_t is not None and t_next >= self.touchdown_t + self.spec.follow_s:
            self.done = f"followed the deck for {self.spec.follow_s:.0f} s after touchdown"
        if self.phase == Phase.HOLD:
            self.hold_since = t_next if self.hold_since is None else self.hold_since
            if t_next - self.hold_since >= 3.0:
                self.done = "holding (the mission ended without a landing)"
        else:
            self.hold_since = None
        if t_next >= self.spec.duration_s:
            self.done = f"the scenario's {self.spec.duration_s:.0f} s are over"
        if not math.isfinite(float(self.x[0])):
            self.done = "the vehicle model diverged"
        if clock is not None:
            est = (t1 - t0) + self.fc.estimation_ns
            self.estimation_ns = est
            self.flight_ns = clock() - t0 - est
        return list(out.events)

    def result(self, seed: int) -> dict[str, Any]:
        """This flight in the terms of a simulated run (``controller.flight_sim.RunResult``
        ``.as_dict()``, the rows of ``hilgw montecarlo``): touchdown measured and judged as
        the simulation does, the mission's counters, the estimators against the model's
        truth. ``seed`` is the selection's."""
        td = self.touchdown
        outcome = self.done if td is None else ""
        success, why = verdict(self.spec, td, outcome)
        why = why or "landed"
        mission = self.fc.mission
        if mission is not None and mission.abort_reason and not success:
            why = f"{why} (abort: {mission.abort_reason})"
        est = self.err.result()
        return {
            "scenario": self.spec.name,
            "seed": seed,
            "success": success,
            "outcome": why,
            "touchdown": None if td is None else asdict(td),
            "time_to_land_s": td.t_s if td else None,
            "missed_approaches": mission.missed_approaches if mission else 0,
            "marker_losses": mission.marker_losses if mission else 0,
            "searches": mission.searches if mission else 0,
            "final_phase": self.phase.name,
            "phases": list(self.phases),
            "events": list(self.events),
            "estimator": est,
            "sim_time_s": self.t_end,
        }


_S = TypeVar("_S", ImuSample, GpsFix, BaroSample, AttitudeSample, LandingTargetFix)


def _earlier(sample: _S, lag_ns: int) -> _S:
    return sample if lag_ns == 0 else replace(sample, stamp_ns=sample.stamp_ns - lag_ns)
