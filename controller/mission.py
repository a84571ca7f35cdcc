"""The approach procedure (paper §2) as an explicit state machine, and the guidance it drives.

Phases (``hilmsg.mission.Phase``) and their transitions, each logged with
its reason (``docs/control.md``, "Mission phases"; anchors: PX4 precision landing and
ArduPilot AC_PrecLand)::

    IDLE ──start──► SEARCH ──marker acquired──► TRACK ──aligned, dwell──► OBSERVE
                      ▲  │                       │  ▲                       │  │
       lost > timeout │  └─search exhausted─► HOLD  │ lost / drifted        │  │ converged
                      └──────────────────────────┘  └───────────────────────┘  ▼
       MISSED_APPROACH ◄──lost above blind height, error > 2·radius, no quiet window── APPROACH
            │  climbed back ─► OBSERVE;  > N missed ─► ABORT                          │ contact
                                                                          TOUCHDOWN ◄─┘
                                                                              │ dwell
                                                                           FOLLOW
    any phase ──operator abort, navigation lost, estimate not converging──► ABORT ──► HOLD

Heights are *clearances*: the landing gear's height above the pad
(vehicle height above the deck minus ``gear_height_m``). Every timeout is
in seconds, every radius and height in metres, every speed in m/s.

Guidance (:class:`Guidance`) makes the reference the backstepping law
tracks, always C² across phase changes (re-planned from the reference's own
state): in W (quintic to a point, for SEARCH, ABORT, HOLD) or relative to
the deck estimate (reference = deck mean + offset(t) + w(t)·heave, the
offset a quintic, w a C² blend that brings the deck's heave in for the
approach and out for a missed approach). When the deck estimate is
re-initialised, the offset is re-based so the reference does not jump.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from enum import Enum
from typing import NamedTuple

import numpy as np

from controller.backstepping import Reference
from controller.deck_estimator import DeckEstimate
from controller.planner import Quintic3D, smoothstep5
from hilmsg.errors import ConfigError
from hilmsg.mission import MissionEvent, Phase

Vec3 = tuple[float, float, float]
PVA = tuple[Vec3, Vec3, Vec3]
_Z: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class MissionParams:
    """Every timeout, radius, height and speed of the approach procedure (units in the names)."""

    gear_height_m: float = 0.3  # centre of mass above the pad at contact
    # SEARCH: navigate on GPS toward the reported deck.
    search_height_m: float = 3.0  # clearance above the reported deck
    # Plus this many 1σ of the vehicle's and the report's height errors: before the camera
    # sees the deck, the clearance is only as good as the absolute heights.
    search_clearance_sigmas: float = 2.0
    search_speed_mps: float = 3.0  # peak transit speed relative to the deck
    search_accel_mps2: float = 1.0  # peak acceleration of a search leg (re-plans included)
    search_replan_s: float = 1.0  # re-plan toward the (moving) report
    search_arrival_radius_m: float = 1.0
    search_timeout_s: float = 10.0  # over the report without detection → search pattern
    search_pattern_radius_m: float = 2.5
    search_pattern_period_s: float = 16.0  # one circle of the pattern
    search_pattern_climb_m: float = 1.0  # higher during the pattern: a wider view
    max_searches: int = 3  # patterns flown before HOLD (PX4: 3)
    acquire_detections: int = 3  # consecutive gated detections to acquire
    acquire_window_s: float = 0.5  # they must fall within this window
    acquire_gate_m: float = 2.0  # plus 3σ of the report and of the vehicle position
    # TRACK: align over the deck centre, descend to the observation height.
    track_height_m: float = 2.0  # observation clearance
    track_speed_mps: float = 1.5  # peak speed of the alignment
    align_radius_m: float = 0.2  # PX4's acceptance radius
    align_height_tolerance_m: float = 0.25
    align_dwell_s: float = 2.0  # aligned this long → OBSERVE (PX4: 2 s)
    reacquire_after_s: float = 1.0  # marker lost: continue on prediction, climb
    reacquire_climb_m: float = 0.5
    track_lost_timeout_s: float = 5.0  # lost longer → SEARCH (PX4's target timeout)
    marker_loss_s: float = 0.5  # a gap this long counts as one marker loss
    # OBSERVE: estimate the deck motion.
    observe_min_s: float = 5.0  # ≥ 1–2 heave periods
    observe_timeout_s: float = 40.0  # not converged by then → ABORT
    # Converged: the relative position predicted this far ahead (through a marker dropout
    # that long) is known to observe_prediction_sigma_m (1σ), horizontally and vertically.
    observe_prediction_horizon_s: float = 2.0
    observe_prediction_sigma_m: float = 0.12
    observe_lost_timeout_s: float = 2.5  # lost longer → TRACK
    # APPROACH: descend with deck-motion feed-forward.
    descent_speed_mps: float = 0.5  # peak relative descent speed to the decision height
    decision_height_m: float = 0.8  # the quiet-window decision is taken here
    heave_blend_s: float = 3.0  # the deck's heave is blended into the reference over this
    quiet_window_s: float = 3.0  # predicted deck motion checked this far ahead
    quiet_heave_rate_max_mps: float = 0.6
    quiet_tilt_max_deg: float = 5.0
    quiet_wait_max_s: float = 10.0  # no quiet window within this → MISSED_APPROACH
    quiet_settle_s: float = 1.0  # decide only after the marker has been seen this long
    touchdown_speed_mps: float = 0.2  # relative descent speed at contact
    blind_height_m: float = 0.4  # below this clearance: continue on the prediction
    approach_lost_timeout_s: float = 2.5  # marker lost longer (above the blind height) → missed
    approach_error_factor: float = 2.0  # horizontal error beyond this × align_radius → missed
    contact_overdue_s: float = 3.0  # no contact this long after the planned one → missed
    contact_assumed_below_m: float = 0.15  # estimated this far below the pad: contact assumed
    missed_climb_speed_mps: float = 1.0
    max_missed_approaches: int = 3  # one more → ABORT (ArduPilot: 4 retries)
    # TOUCHDOWN, FOLLOW
    touchdown_dwell_s: float = 0.5
    # ABORT: safe retreat.
    abort_climb_m: float = 4.0
    abort_retreat_m: float = 3.0  # horizontally away from the deck
    abort_speed_mps: float = 1.5
    nav_sigma_max_m: float = 10.0  # horizontal 1σ beyond which, without the marker, abort

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, int | float) and not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"mission.{f.name} = {v!r}: must be a finite number ≥ 0")
        for name in (
            "search_speed_mps",
            "search_accel_mps2",
            "track_speed_mps",
            "descent_speed_mps",
            "touchdown_speed_mps",
            "missed_climb_speed_mps",
            "abort_speed_mps",
            "align_radius_m",
            "search_replan_s",
            "search_pattern_period_s",
            "align_dwell_s",
        ):
            if getattr(self, name) <= 0:
                raise ConfigError(f"mission.{name} must be > 0")
        if not self.blind_height_m < self.decision_height_m < self.track_height_m:
            raise ConfigError(
                "mission: need blind_height_m < decision_height_m < track_height_m "
                f"({self.blind_height_m}, {self.decision_height_m}, {self.track_height_m})"
            )
        if self.acquire_detections < 1 or self.max_searches < 1:
            raise ConfigError("mission: acquire_detections and max_searches must be ≥ 1")


# --- guidance -----------------------------------------------------------------------------------


class _Mode(Enum):
    WORLD = "world"
    DECK = "deck"


def _hold_segment(t_s: float, p: Vec3, v: Vec3, a: Vec3) -> Quintic3D:
    return Quintic3D.solve(t_s, p, v, a, p, v, a, 1e-3)


class Guidance:
    """The reference: in W, or relative to the deck estimate (module docstring)."""

    __slots__ = ("_blend", "_gen", "_last", "_mode", "_seg", "psi")

    def __init__(self, t_s: float, p0: Vec3, psi: float) -> None:
        self._mode = _Mode.WORLD
        self._seg = Quintic3D.solve(t_s, p0, _Z, _Z, p0, _Z, _Z, 1.0)
        self._blend = (t_s, 1.0, 0.0, 0.0)  # (t0, T, w_from, w_to)
        self._gen = -1
        self._last: PVA = (p0, _Z, _Z)
        self.psi = psi

    @property
    def mode(self) -> str:
        return self._mode.value

    @property
    def segment_end_s(self) -> float:
        return self._seg.t_end_s

    def _weight(self, t: float) -> tuple[float, float, float]:
        t0, T, w0, w1 = self._blend
        if w0 == w1:
            return w0, 0.0, 0.0
        s, ds, dds = smoothstep5((t - t0) / T)
        d = w1 - w0
        return w0 + d * s, d * ds / T, d * dds / (T * T)

    def weight(self, t: float) -> float:
        return self._weight(t)[0]

    def _deck_ref(self, t: float, deck: DeckEstimate) -> PVA:
        (op, ov, oa) = self._seg.eval(t)
        (mp, mv, ma) = deck.mean
        (hp, hv, ha) = deck.oscillation
        w, dw, ddw = self._weight(t)
        dw2 = 2.0 * dw
        p = (mp[0] + op[0] + w * hp[0], mp[1] + op[1] + w * hp[1], mp[2] + op[2] + w * hp[2])
        v = (
            mv[0] + ov[0] + w * hv[0] + dw * hp[0],
            mv[1] + ov[1] + w * hv[1] + dw * hp[1],
            mv[2] + ov[2] + w * hv[2] + dw * hp[2],
        )
        a = (
            ma[0] + oa[0] + w * ha[0] + dw2 * hv[0] + ddw * hp[0],
            ma[1] + oa[1] + w * ha[1] + dw2 * hv[1] + ddw * hp[1],
            ma[2] + oa[2] + w * ha[2] + dw2 * hv[2] + ddw * hp[2],
        )
        return p, v, a

    def _offset_now(self, t: float, deck: DeckEstimate, ref: PVA) -> PVA:
        """The offset state that reproduces ``ref`` on the deck estimate at ``t``."""
        (mp, mv, ma) = deck.mean
        (hp, hv, ha) = deck.oscillation
        w, dw, ddw = self._weight(t)
        p, v, a = ref
        op = tuple(p[i] - mp[i] - w * hp[i] for i in range(3))
        ov = tuple(v[i] - mv[i] - w * hv[i] - dw * hp[i] for i in range(3))
        oa = tuple(a[i] - ma[i] - w * ha[i] - 2.0 * dw * hv[i] - ddw * hp[i] for i in range(3))
        return op, ov, oa  # type: ignore[return-value]

    def reference(self, t: float, deck: DeckEstimate) -> Reference:
        if self._mode is _Mode.DECK and deck.valid:
            if deck.generation != self._gen:
                # Re-initialised deck estimate: keep the reference where it was.
                self._rebase(t, deck)
            pva = self._deck_ref(t, deck)
        else:
            pva = self._seg.eval(t)
        self._last = pva
        p, v, a = pva
        return Reference(p, v, a, self.psi)

    def _rebase(self, t: float, deck: DeckEstimate) -> None:
        target = self._seg.eval(self._seg.t_end_s)
        remaining = max(self._seg.t_end_s - t, 1.0)
        op, ov, oa = self._offset_now(t, deck, self._last)
        self._seg = Quintic3D.solve(t, op, ov, oa, target[0], target[1], _Z, remaining)
        self._gen = deck.generation

    def shift(self, d: Vec3) -> None:
        """Move a reference in W by ``d`` (the vehicle filter's own correction): the vehicle
        was not where it was believed to be, it did not move, so it must not be chased.
        A deck-relative reference needs nothing (it moves with the estimate)."""
        if self._mode is not _Mode.WORLD or d == _Z:
            return
        axes = []
        for ax, di in zip(self._seg.axes, d, strict=True):
            c = ax.c
            axes.append(replace(ax, c=(c[0] + di, c[1], c[2], c[3], c[4], c[5])))
        self._seg = replace(self._seg, axes=(axes[0], axes[1], axes[2]))
        p, v, a = self._last
        self._last = ((p[0] + d[0], p[1] + d[1], p[2] + d[2]), v, a)

    def world(self, t: float, target_p: Vec3, target_v: Vec3, duration_s: float) -> None:
        """Re-plan in W from the present reference state."""
        p, v, a = self._last
        self._mode = _Mode.WORLD
        self._seg = Quintic3D.solve(t, p, v, a, target_p, target_v, _Z, max(duration_s, 0.5))

    def hold(self, t: float) -> None:
        """Stop where the reference is (a short quintic to rest)."""
        p, v, _a = self._last
        stop = (p[0] + 0.5 * v[0], p[1] + 0.5 * v[1], p[2] + 0.5 * v[2])
        speed = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
        self.world(t, stop, _Z, max(2.0, 2.0 * speed))

    def deck(
        self,
        t: float,
        deck: DeckEstimate,
        target_offset: Vec3,
        duration_s: float,
        end_rate: Vec3 = _Z,
    ) -> None:
        """Re-plan the offset to the deck (from the present reference) to ``target_offset``."""
        if self._mode is _Mode.WORLD:
            self._blend = (t, 1.0, 0.0, 0.0)
        op, ov, oa = self._offset_now(t, deck, self._last)
        self._mode = _Mode.DECK
        self._gen = deck.generation
        self._seg = Quintic3D.solve(
            t, op, ov, oa, target_offset, end_rate, _Z, max(duration_s, 0.5)
        )

    def blend(self, t: float, w_to: float, duration_s: float) -> None:
        """Bring the deck's heave in (w → 1) or out (w → 0) over ``duration_s``, C²."""
        if self._mode is not _Mode.DECK:
            return
        # Keep the reference unchanged at t: move the blend's start value into the offset.
        w_now = self._weight(t)[0]
        self._blend = (t, max(duration_s, 0.5), w_now, w_to)

    def offset(self, t: float) -> PVA:
        return self._seg.eval(t)


# --- the state machine --------------------------------------------------------------------------


class MissionInputs(NamedTuple):
    t_s: float
    p_W: Vec3  # vehicle estimate
    v_W: Vec3
    nav_sigma_h_m: float
    nav_sigma_v_m: float  # 1σ of the vehicle's height estimate (baro bias, GPS)
    deck: DeckEstimate
    report_p_W: Vec3 | None  # the deck report, predicted to t_s
    report_v_W: Vec3 | None
    report_sigma_z_m: float  # 1σ of the report's height
    contact: bool  # touchdown sensor (landing gear switch / the cell's contact)
    abort_request: str | None


QuietPredictor = Callable[[np.ndarray], tuple[float, float]]


class ApproachStage(Enum):
    DESCENT = "descent to the decision height"
    DECISION = "waiting for a quiet window"
    FINAL = "final descent"


class Mission:
    """Phases, timers and counters of the procedure; :meth:`step` once per control cycle."""

    def __init__(
        self,
        params: MissionParams,
        t_s: float,
        p0_W: Vec3,
        psi_rad: float,
        quiet_predictor: QuietPredictor | None = None,
        prediction_sigma: Callable[[float], tuple[float, float, float]] | None = None,
    ) -> None:
        self.params = params
        # 1σ of the relative position predicted a horizon ahead, from the deck estimator.
        self.prediction_sigma = prediction_sigma
        # (max heave rate m/s, max tilt rad) over the given times ahead, from the deck estimator.
        self.quiet_predictor = quiet_predictor
        self.phase = Phase.IDLE
        self.guidance = Guidance(t_s, p0_W, psi_rad)
        self.events: list[MissionEvent] = []
        self._seq = 0
        self._t_phase = t_s
        self.searches = 0
        self.missed_approaches = 0
        self.marker_losses = 0
        self._marker_lost = False
        self._seen_since = t_s
        self._last_replan = -math.inf
        self._arrived_s: float | None = None
        self._pattern_s: float | None = None
        self._search_target: tuple[Vec3, Vec3] | None = None
        self._search_target_t = t_s
        self._aligned_since: float | None = None
        self._reacquiring = False
        self.stage = ApproachStage.DESCENT
        self._t_stage = t_s
        self._final_end_s = math.inf
        self.touchdown_s: float | None = None
        self.abort_reason = ""

    # -- bookkeeping --------------------------------------------------------------------------

    def _event(self, t: float, to: Phase, reason: str) -> None:
        self.events.append(MissionEvent(round(t * 1e9), self._seq, t, self.phase, to, reason))
        self._seq += 1

    def _go(self, t: float, to: Phase, reason: str) -> None:
        self._event(t, to, reason)
        self.phase = to
        self._t_phase = t

    def note(self, t: float, reason: str) -> None:
        """A notable event that does not change the phase."""
        self._event(t, self.phase, reason)

    def take_events(self) -> tuple[MissionEvent, ...]:
        ev = tuple(self.events)
        self.events.clear()
        return ev

    # -- transitions with their guidance ------------------------------------------------------

    def start(self, t: float, reason: str = "mission started") -> None:
        if self.phase is Phase.IDLE:
            self._go(t, Phase.SEARCH, reason)
            self._last_replan = -math.inf
            self._arrived_s = None

    def abort(self, t: float, inp: MissionInputs, reason: str) -> None:
        if self.phase in (Phase.ABORT, Phase.HOLD):
            return
        pr = self.params
        self.abort_reason = reason
        self._go(t, Phase.ABORT, reason)
        p, _v, _a = self.guidance._last
        away = (0.0, 0.0)
        if inp.deck.valid:
            dx, dy = -inp.deck.relative[0], -inp.deck.relative[1]
            n = math.hypot(dx, dy)
            away = (dx / n, dy / n) if n > 0.05 else (1.0, 0.0)
        target = (
            p[0] + pr.abort_retreat_m * away[0],
            p[1] + pr.abort_retreat_m * away[1],
            p[2] + pr.abort_climb_m,
        )
        dist = math.dist(p, target)
        self.guidance.world(t, target, _Z, max(2.0, 1.875 * dist / pr.abort_speed_mps))

    def _to_track(self, t: float, inp: MissionInputs, reason: str) -> None:
        pr = self.params
        self._go(t, Phase.TRACK, reason)
        self._aligned_since = None
        self._reacquiring = False
        self._plan_offset(
            t, inp, (0.0, 0.0, pr.track_height_m + pr.gear_height_m), pr.track_speed_mps
        )
        self.guidance.blend(t, 0.0, pr.heave_blend_s)

    def _plan_offset(self, t: float, inp: MissionInputs, target: Vec3, speed: float) -> None:
        g = self.guidance
        if g.mode == "deck":
            cur = g.offset(t)[0]
        else:
            r = inp.deck.relative
            cur = (-r[0], -r[1], -r[2])
        dist = math.dist(cur, target)
        g.deck(t, inp.deck, target, max(1.5, 1.875 * dist / speed))

    def _to_search(self, t: float, inp: MissionInputs, reason: str) -> None:
        self._go(t, Phase.SEARCH, reason)
        if inp.deck.valid:
            # Search where the deck was last believed to be, moving as it moved.
            self._search_target = (inp.deck.mean[0], inp.deck.mean[1])
            self._search_target_t = t
        else:
            self._search_target = None
        self._last_replan = -math.inf
        self._arrived_s = None
        self._pattern_s = None

    # -- the cycle ----------------------------------------------------------------------------

    def step(self, inp: MissionInputs) -> Reference:
        t = inp.t_s
        pr = self.params
        if inp.abort_request and self.phase not in (Phase.ABORT, Phase.HOLD):
            self.abort(t, inp, f"operator abort: {inp.abort_request}")
        ph = self.phase
        deck = inp.deck
        # Marker-loss bookkeeping in the vision phases.
        if ph in (Phase.TRACK, Phase.OBSERVE, Phase.APPROACH):
            lost = deck.age_s > pr.marker_loss_s
            if lost and not self._marker_lost:
                self.marker_losses += 1
                self.note(t, f"marker lost (no accepted fix for {pr.marker_loss_s:.1f} s)")
            elif not lost and self._marker_lost:
                self.note(t, "marker seen again")
                self._seen_since = t
            self._marker_lost = lost
        else:
            self._marker_lost = False
        if ph is Phase.SEARCH:
            self._search(inp)
        elif ph is Phase.TRACK:
            self._track(inp)
        elif ph is Phase.OBSERVE:
            self._observe(inp)
        elif ph is Phase.APPROACH:
            self._approach(inp)
        elif ph is Phase.MISSED_APPROACH:
            self._missed(inp)
        elif ph is Phase.TOUCHDOWN:
            if t - self._t_phase >= pr.touchdown_dwell_s:
                self._go(t, Phase.FOLLOW, "synchronised with the deck: following it")
        elif ph is Phase.ABORT and t >= self.guidance.segment_end_s:
            self._go(t, Phase.HOLD, "safe retreat complete: holding")
        return self.guidance.reference(t, deck)

    def _nav_lost(self, inp: MissionInputs) -> bool:
        if inp.nav_sigma_h_m > self.params.nav_sigma_max_m:
            self.abort(
                inp.t_s,
                inp,
                f"navigation lost: horizontal 1σ {inp.nav_sigma_h_m:.1f} m > "
                f"{self.params.nav_sigma_max_m:.1f} m without the marker",
            )
            return True
        return False

    def _search(self, inp: MissionInputs) -> None:
        t, pr, deck = inp.t_s, self.params, inp.deck
        if deck.valid:
            self._to_track(t, inp, f"marker acquired ({pr.acquire_detections} gated detections)")
            return
        if self._nav_lost(inp):
            return
        if inp.report_p_W is not None and inp.report_v_W is not None:
            tgt_p, tgt_v = inp.report_p_W, inp.report_v_W
        elif self._search_target is not None:
            (p0, v0) = self._search_target
            dt = t - self._search_target_t
            tgt_p = (p0[0] + v0[0] * dt, p0[1] + v0[1] * dt, p0[2] + v0[2] * dt)
            tgt_v = v0
        else:
            if t - self._t_phase > pr.search_timeout_s * pr.max_searches:
                self._go(t, Phase.HOLD, "no deck position to search toward")
                self.guidance.hold(t)
            return
        if t - self._last_replan < pr.search_replan_s:
            return
        self._last_replan = t
        p_now = inp.p_W
        height = pr.search_height_m + pr.gear_height_m
        height += pr.search_clearance_sigmas * math.hypot(inp.nav_sigma_v_m, inp.report_sigma_z_m)
        dist_h = math.hypot(tgt_p[0] - p_now[0], tgt_p[1] - p_now[1])
        if self._arrived_s is None and dist_h < pr.search_arrival_radius_m:
            self._arrived_s = t
            self.note(t, "over the reported deck position: looking for the marker")
        offset = (0.0, 0.0)
        if self._arrived_s is not None and t - self._arrived_s > pr.search_timeout_s:
            if self._pattern_s is None:
                self.searches += 1
                if self.searches > pr.max_searches:
                    self._go(
                        t, Phase.HOLD, f"search exhausted: {pr.max_searches} patterns, no marker"
                    )
                    self.guidance.hold(t)
                    return
                self._pattern_s = t
                self.note(
                    t, f"no marker for {pr.search_timeout_s:.0f} s: search pattern {self.searches}"
                )
            tau = t - self._pattern_s
            if tau > pr.search_pattern_period_s:
                self._pattern_s = None
                self._arrived_s = t
            else:
                ang = 2.0 * math.pi * (tau + 2.0) / pr.search_pattern_period_s
                rad = pr.search_pattern_radius_m * min(1.0, (tau + 2.0) / 4.0)
                offset = (rad * math.cos(ang), rad * math.sin(ang))
                height += pr.search_pattern_climb_m
        # In the deck's frame the leg is rest-to-rest over the relative distance: its duration
        # from the relative peak speed and acceleration; the target is where the deck will be.
        d = math.hypot(tgt_p[0] + offset[0] - p_now[0], tgt_p[1] + offset[1] - p_now[1])
        dv = math.hypot(inp.v_W[0] - tgt_v[0], inp.v_W[1] - tgt_v[1])
        T = max(
            3.0,
            1.875 * d / pr.search_speed_mps,
            math.sqrt(5.77 * d / pr.search_accel_mps2),
            2.0 * dv / pr.search_accel_mps2,
        )
        target = (
            tgt_p[0] + tgt_v[0] * T + offset[0],
            tgt_p[1] + tgt_v[1] * T + offset[1],
            tgt_p[2] + height,
        )
        self.guidance.world(t, target, (tgt_v[0], tgt_v[1], 0.0), T)

    def _aligned(self, inp: MissionInputs, height: float) -> tuple[bool, float, float]:
        d = inp.deck
        err_h = math.hypot(d.relative[0], d.relative[1])
        clear = -d.relative[2] - self.params.gear_height_m
        ok = (
            err_h < self.params.align_radius_m
            and abs(clear - height) < self.params.align_height_tolerance_m
            and d.age_s < self.params.marker_loss_s
        )
        return ok, err_h, clear

    def _track(self, inp: MissionInputs) -> None:
        t, pr, deck = inp.t_s, self.params, inp.deck
        if deck.age_s > pr.track_lost_timeout_s:
            self._to_search(
                t, inp, f"marker lost for {deck.age_s:.1f} s > {pr.track_lost_timeout_s:.1f} s"
            )
            return
        if deck.age_s > pr.reacquire_after_s and not self._reacquiring:
            self._reacquiring = True
            self._aligned_since = None
            self.note(t, f"marker lost {deck.age_s:.1f} s: re-acquiring on the prediction")
            self._plan_offset(
                t,
                inp,
                (0.0, 0.0, pr.track_height_m + pr.reacquire_climb_m + pr.gear_height_m),
                pr.track_speed_mps,
            )
            return
        if self._reacquiring and deck.age_s < pr.marker_loss_s:
            self._reacquiring = False
            self.note(t, "marker re-acquired")
            self._plan_offset(
                t, inp, (0.0, 0.0, pr.track_height_m + pr.gear_height_m), pr.track_speed_mps
            )
        ok, err_h, _clear = self._aligned(inp, pr.track_height_m)
        if not ok:
            self._aligned_since = None
            return
        if self._aligned_since is None:
            self._aligned_since = t
        if t - self._aligned_since >= pr.align_dwell_s:
            self._go(
                t,
                Phase.OBSERVE,
                f"aligned within {pr.align_radius_m:.2f} m for {pr.align_dwell_s:.1f} s "
                f"(error {100 * err_h:.1f} cm)",
            )

    def _observe(self, inp: MissionInputs) -> None:
        t, pr, deck = inp.t_s, self.params, inp.deck
        if deck.age_s > pr.observe_lost_timeout_s:
            self._to_track(t, inp, f"marker lost {deck.age_s:.1f} s while observing")
            return
        err_h = math.hypot(deck.relative[0], deck.relative[1])
        if err_h > 2.0 * pr.align_radius_m:
            self._to_track(t, inp, f"drifted {err_h:.2f} m off the deck centre")
            return
        since = t - self._t_phase
        if since < pr.observe_min_s or deck.age_s >= pr.marker_loss_s:
            return
        sx, sy, sz = self._prediction_sigma(pr.observe_prediction_horizon_s)
        sh = max(sx, sy)
        if sh <= pr.observe_prediction_sigma_m and sz <= pr.observe_prediction_sigma_m:
            self._go(
                t,
                Phase.APPROACH,
                f"deck motion estimated after {since:.1f} s: relative position predicted "
                f"{pr.observe_prediction_horizon_s:.1f} s ahead to {100 * sh:.1f} cm (horizontal), "
                f"{100 * sz:.1f} cm (vertical) 1σ",
            )
            self.stage = ApproachStage.DESCENT
            self._t_stage = t
            h = pr.decision_height_m + pr.gear_height_m
            cur = self.guidance.offset(t)[0]
            dist = abs(cur[2] - h)
            T = max(2.0, 1.875 * dist / pr.descent_speed_mps)
            self.guidance.deck(t, deck, (0.0, 0.0, h), T)
            self.guidance.blend(t, 1.0, max(pr.heave_blend_s, T))
            return
        if since > pr.observe_timeout_s:
            self.abort(t, inp, f"deck motion estimate did not converge in {since:.0f} s")

    def _missed_approach(self, inp: MissionInputs, reason: str) -> None:
        t, pr = inp.t_s, self.params
        self.missed_approaches += 1
        if self.missed_approaches > pr.max_missed_approaches:
            self.abort(t, inp, f"{reason}; {self.missed_approaches} missed approaches")
            return
        self._go(t, Phase.MISSED_APPROACH, reason)
        h = pr.track_height_m + pr.gear_height_m
        cur = self.guidance.offset(t)[0]
        dist = math.dist(cur, (0.0, 0.0, h))
        T = max(2.0, 1.875 * dist / pr.missed_climb_speed_mps)
        self.guidance.deck(t, inp.deck, (0.0, 0.0, h), T)
        self.guidance.blend(t, 0.0, T)

    def _approach(self, inp: MissionInputs) -> None:
        t, pr, deck = inp.t_s, self.params, inp.deck
        if inp.contact:
            self._touchdown(inp, "contact detected")
            return
        clear = -deck.relative[2] - pr.gear_height_m
        if clear < -pr.contact_assumed_below_m:
            self._touchdown(inp, f"estimated {-clear:.2f} m below the pad: contact assumed")
            return
        above_blind = clear > pr.blind_height_m
        if above_blind and deck.age_s > pr.approach_lost_timeout_s:
            self._missed_approach(
                inp, f"marker lost {deck.age_s:.1f} s above the blind height ({clear:.2f} m)"
            )
            return
        err_h = math.hypot(deck.relative[0], deck.relative[1])
        limit = pr.approach_error_factor * pr.align_radius_m
        if above_blind and err_h > limit:
            self._missed_approach(inp, f"horizontal error {err_h:.2f} m > {limit:.2f} m")
            return
        if self.stage is ApproachStage.DESCENT and t >= self.guidance.segment_end_s:
            self.stage = ApproachStage.DECISION
            self._t_stage = t
        if self.stage is ApproachStage.DECISION:
            if deck.age_s > pr.marker_loss_s or t - self._seen_since < pr.quiet_settle_s:
                return  # decide on a fresh, settled estimate only
            horizon = np.linspace(0.0, pr.quiet_window_s, 16)
            rate, tilt = self._quiet(horizon)
            if rate <= pr.quiet_heave_rate_max_mps and tilt <= math.radians(pr.quiet_tilt_max_deg):
                self.note(
                    t,
                    f"quiet window: heave rate ≤ {rate:.2f} m/s, tilt ≤ "
                    f"{math.degrees(tilt):.1f}° for {pr.quiet_window_s:.1f} s: final descent",
                )
                self.stage = ApproachStage.FINAL
                self._t_stage = t
                h0 = self.guidance.offset(t)[0][2]
                h1 = pr.gear_height_m
                T = max(1.0, 2.0 * (h0 - h1) / pr.touchdown_speed_mps)
                self.guidance.deck(t, deck, (0.0, 0.0, h1), T, (0.0, 0.0, -pr.touchdown_speed_mps))
                self._final_end_s = t + T
            elif t - self._t_stage > pr.quiet_wait_max_s:
                self._missed_approach(inp, f"no quiet window in {pr.quiet_wait_max_s:.0f} s")
            return
        if self.stage is ApproachStage.FINAL and t > self._final_end_s + pr.contact_overdue_s:
            self._missed_approach(
                inp, f"no contact {pr.contact_overdue_s:.1f} s after the planned touchdown"
            )

    def _prediction_sigma(self, horizon_s: float) -> tuple[float, float, float]:
        fn = self.prediction_sigma
        return (0.0, 0.0, 0.0) if fn is None else fn(horizon_s)

    def _quiet(self, horizon: np.ndarray) -> tuple[float, float]:
        fn = self.quiet_predictor
        if fn is None:
            return 0.0, 0.0
        rate, tilt = fn(horizon)
        return float(rate), float(tilt)

    def _touchdown(self, inp: MissionInputs, reason: str) -> None:
        t, pr = inp.t_s, self.params
        self.touchdown_s = t
        self._go(t, Phase.TOUCHDOWN, reason)
        off = self.guidance.offset(t)[0]
        self.guidance.deck(t, inp.deck, (off[0], off[1], pr.gear_height_m), pr.touchdown_dwell_s)

    def _missed(self, inp: MissionInputs) -> None:
        t, pr, deck = inp.t_s, self.params, inp.deck
        if deck.age_s > pr.track_lost_timeout_s:
            self._to_search(t, inp, f"marker lost for {deck.age_s:.1f} s after a missed approach")
            return
        if t >= self.guidance.segment_end_s:
            self._go(t, Phase.OBSERVE, "climbed back to the observation height")
