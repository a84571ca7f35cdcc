"""Closed-loop flight on simulated time: planner → backstepping → mixer → vehicle (RK4).

Pure: no clock, no I/O. The control law runs at the loop rate (250 Hz, one
EGM cycle) with a zero-order hold; the vehicle is integrated with fixed-step
RK4 at ``physics_substeps`` × that rate (1 kHz by default).

The result is a :class:`Trace`: one row per control cycle, named columns, and
the figures of merit of the run (:meth:`Trace.metrics`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controller.backstepping import (
    Backstepping,
    ControllerParams,
    ControllerState,
    Measured,
    Reference,
)
from controller.params import PAPER_VEHICLE, VehicleParams
from controller.planner import RelativeApproach
from controller.scenario import FlightScenario
from controller.vehicle import Idx, VehicleModel, euler_rates

COLUMNS: tuple[str, ...] = (
    "t_s",
    "x_m",
    "y_m",
    "z_m",
    "vx_mps",
    "vy_mps",
    "vz_mps",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "p_rad_s",
    "q_rad_s",
    "r_rad_s",
    "rotor1_rad_s",
    "rotor2_rad_s",
    "rotor3_rad_s",
    "rotor4_rad_s",
    "x_ref_m",
    "y_ref_m",
    "z_ref_m",
    "vx_ref_mps",
    "vy_ref_mps",
    "vz_ref_mps",
    "x_deck_m",
    "y_deck_m",
    "z_deck_m",
    "U1_N",
    "U2_Nm",
    "U3_Nm",
    "U4_Nm",
    "rotor1_cmd_rad_s",
    "rotor2_cmd_rad_s",
    "rotor3_cmd_rad_s",
    "rotor4_cmd_rad_s",
    "roll_d_rad",
    "pitch_d_rad",
    "lyapunov",
    "wind_x_mps",
    "wind_y_mps",
    "wind_z_mps",
    "saturated",
)
COL = {name: i for i, name in enumerate(COLUMNS)}


@dataclass(frozen=True, slots=True)
class SimOptions:
    control_period_s: float = 0.004  # 250 Hz, one EGM cycle
    physics_substeps: int = 4  # RK4 at 1 kHz
    motor_dynamics: bool = True
    controller: ControllerParams = field(default_factory=ControllerParams)


@dataclass(frozen=True)
class Trace:
    """Rows of :data:`COLUMNS`, one per control cycle, and the scenario flown."""

    scenario: FlightScenario
    data: np.ndarray  # (n, len(COLUMNS))

    def col(self, name: str) -> np.ndarray:
        return np.asarray(self.data[:, COL[name]])

    def cols(self, *names: str) -> np.ndarray:
        return np.asarray(self.data[:, [COL[n] for n in names]])

    @property
    def position(self) -> np.ndarray:
        return self.cols("x_m", "y_m", "z_m")

    @property
    def reference(self) -> np.ndarray:
        return self.cols("x_ref_m", "y_ref_m", "z_ref_m")

    @property
    def deck(self) -> np.ndarray:
        return self.cols("x_deck_m", "y_deck_m", "z_deck_m")

    @property
    def diverged(self) -> bool:
        return not bool(np.all(np.isfinite(self.data)))

    def metrics(self) -> dict[str, float]:
        """Figures of merit (SI): final error to the deck, tracking RMSE, tilt, sync."""
        sc = self.scenario
        t = self.col("t_s")
        target = self.deck + np.array([0.0, 0.0, sc.contact_offset_m])
        err_ref = np.linalg.norm(self.position - self.reference, axis=1)
        err_deck = np.linalg.norm(self.position - target, axis=1)
        roll, pitch = self.col("roll_rad"), self.col("pitch_rad")
        tilt = np.degrees(np.arccos(np.clip(np.cos(roll) * np.cos(pitch), -1.0, 1.0)))
        window = t >= t[-1] - sc.sync_window_s + 1e-9
        axis_err = self.position - self.reference
        out = {
            "final_position_error_m": float(err_deck[-1]),
            "tracking_rmse_m": float(np.sqrt(np.mean(err_ref**2))),
            "tracking_max_m": float(np.max(err_ref)),
            "tracking_rmse_x_m": float(np.sqrt(np.mean(axis_err[:, 0] ** 2))),
            "tracking_rmse_y_m": float(np.sqrt(np.mean(axis_err[:, 1] ** 2))),
            "tracking_rmse_z_m": float(np.sqrt(np.mean(axis_err[:, 2] ** 2))),
            "max_tilt_deg": float(np.max(tilt)),
            "sync_rmse_m": float(np.sqrt(np.mean(err_deck[window] ** 2))),
            "sim_time_s": round(float(t[-1] - t[0] + (t[1] - t[0] if len(t) > 1 else 0.0)), 9),
            "max_rotor_speed_rad_s": float(
                np.max(self.cols("rotor1_rad_s", "rotor2_rad_s", "rotor3_rad_s", "rotor4_rad_s"))
            ),
            "saturated_fraction": float(np.mean(self.col("saturated"))),
        }
        if self.diverged:
            out = {k: (v if math.isfinite(v) else float("inf")) for k, v in out.items()}
        return out


def warm_up() -> None:
    """Load (or compile) the numeric kernels, so a timed run measures flight, not JIT."""
    model = VehicleModel.from_params(PAPER_VEHICLE)
    x = model.hover_state()
    model.advance_in_place(x, x[12:16].copy(), np.zeros(3), 1e-3, 1)


def simulate(
    scenario: FlightScenario,
    vehicle: VehicleParams = PAPER_VEHICLE,
    options: SimOptions | None = None,
) -> Trace:
    """Fly ``scenario`` with ideal state knowledge; returns the :class:`Trace`."""
    opt = options or SimOptions()
    model = VehicleModel.from_params(vehicle, motor_dynamics=opt.motor_dynamics)
    law = Backstepping(vehicle, opt.controller)
    dt = opt.control_period_s
    h = dt / opt.physics_substeps
    n = round(scenario.duration_s / dt)
    deck = scenario.deck

    x = model.hover_state(scenario.start_p_W, scenario.start_yaw_rad)
    (mp, mv, _ma) = deck.mean(0.0)
    sp = scenario.start_p_W
    approach = RelativeApproach(
        0.0,
        (sp[0] - mp[0], sp[1] - mp[1], sp[2] - mp[2]),
        (-mv[0], -mv[1], -mv[2]),
        scenario.approach_duration_s,
        final_offset=(0.0, 0.0, scenario.contact_offset_m),
    )
    cstate = ControllerState()
    psi_ref = scenario.start_yaw_rad
    rows: list[tuple[float, ...]] = []
    wind_model = scenario.wind
    calm = wind_model.calm
    wind = np.zeros(3)
    w_cmd = np.zeros(4)
    for k in range(n):
        t = k * dt
        mean, osc = deck.mean(t), deck.oscillation(t)
        ref_p, ref_v, ref_a = approach.eval(t, mean, osc)
        mp, hp = mean[0], osc[0]
        xs = x.tolist()
        phi, theta = xs[Idx.PHI], xs[Idx.THETA]
        meas = Measured(
            p=(xs[0], xs[1], xs[2]),
            v=(xs[3], xs[4], xs[5]),
            euler=(phi, theta, xs[Idx.PSI]),
            euler_rates=euler_rates(phi, theta, xs[9], xs[10], xs[11]),
            omega_r=-xs[12] + xs[13] - xs[14] + xs[15],
        )
        cstate, out = law.step(meas, Reference(ref_p, ref_v, ref_a, psi_ref), cstate, dt)
        if not calm:
            wind[:] = wind_model.at(t)
        rows.append(
            (
                t,
                *xs,
                *ref_p,
                *ref_v,
                mp[0] + hp[0],
                mp[1] + hp[1],
                mp[2] + hp[2],
                *out.u,
                *out.rotor_cmd,
                out.phi_d,
                out.theta_d,
                out.lyapunov,
                wind[0],
                wind[1],
                wind[2],
                1.0 if (out.rotor_saturated or out.tilt_limited or out.thrust_limited) else 0.0,
            )
        )
        w_cmd[:] = out.rotor_cmd
        model.advance_in_place(x, w_cmd, wind, h, opt.physics_substeps)
        if not math.isfinite(x[0]) or abs(x[Idx.PZ]) > 1e4:
            break  # diverged: stop and report what was flown
    return Trace(scenario=scenario, data=np.array(rows, dtype=float))
