"""The approach state machine: every transition with its reason, on synthetic estimates.

The mission is driven cycle by cycle (250 Hz) with a deck estimate that
says where the deck is relative to the vehicle; the vehicle is assumed to
follow the reference (the flight computer closes that loop).
"""

import math

import numpy as np
import pytest

from controller.deck_estimator import DeckEstimate
from controller.mission import Guidance, Mission, MissionInputs, MissionParams
from hilmsg.errors import ConfigError
from hilmsg.mission import Phase

DT = 0.004
INF = math.inf


def deck(rel, valid=True, age=0.0, gen=1, p_B=(0.0, 0.0, 0.0), v_D=(0.0, 0.0, 0.0)):
    mean_p = (p_B[0] + rel[0], p_B[1] + rel[1], p_B[2] + rel[2])
    z = (0.0, 0.0, 0.0)
    return DeckEstimate(
        valid,
        gen,
        (mean_p, v_D, z),
        (z, z, z),
        rel,
        (0.0, 0.0, 0.0),
        0.0,
        0.0,
        0.0,
        0.0,
        (0.01, 0.01, 0.01),
        0.0,
        (0.01, 0.01, 0.01),
        age,
    )


class World:
    """A vehicle that flies its reference exactly, over a deck at D, with a marker switch."""

    def __init__(self, params=None, deck_p=(0.0, 0.0, 0.0), start=(-10.0, 0.0, 5.0), **kw):
        self.p = params or MissionParams()
        self.m = Mission(
            self.p,
            0.0,
            start,
            0.0,
            quiet_predictor=kw.get("quiet", lambda h: (0.0, 0.0)),
            prediction_sigma=kw.get("pred", lambda h: (0.02, 0.02, 0.02)),
        )
        self.D = deck_p
        self.B = start
        self.t = 0.0
        self.seen = False  # marker in view (the estimator valid and fresh)
        self.valid = False
        self.last_fix = -INF
        self.contact = False
        self.abort = None
        self.events = []
        self.m.start(0.0)

    def step(self, n=1):
        for _ in range(n):
            self.t += DT
            if self.seen:
                self.valid = True
                self.last_fix = self.t
            rel = tuple(self.D[i] - self.B[i] for i in range(3))
            d = deck(rel, valid=self.valid, age=self.t - self.last_fix, p_B=self.B)
            inp = MissionInputs(
                self.t,
                self.B,
                (0.0, 0.0, 0.0),
                1.0,
                0.3,
                d,
                self.D,
                (0.0, 0.0, 0.0),
                0.1,
                self.contact,
                self.abort,
            )
            self.abort = None
            ref = self.m.step(inp)
            self.B = ref.p
            self.events += self.m.take_events()
        return self

    def run_until(self, phase, timeout_s=120.0):
        t_end = self.t + timeout_s
        while self.m.phase is not phase and self.t < t_end:
            self.step()
        return self.m.phase is phase

    def transitions(self):
        return [
            (e.from_phase, e.to_phase, e.reason) for e in self.events if e.from_phase != e.to_phase
        ]


def clearance(w):
    return w.B[2] - w.D[2] - w.p.gear_height_m


def test_given_a_deck_in_view_when_searching_then_track_observe_approach_touchdown_follow():
    w = World()
    w.step(100)
    assert w.m.phase is Phase.SEARCH
    w.seen = True
    assert w.run_until(Phase.TRACK, 1.0)
    assert w.run_until(Phase.OBSERVE, 30.0)
    assert abs(clearance(w) - w.p.track_height_m) < w.p.align_height_tolerance_m
    assert w.run_until(Phase.APPROACH, 30.0)
    while clearance(w) > 0.0 and w.t < 200:
        w.step()
    w.contact = True
    assert w.run_until(Phase.FOLLOW, 2.0)
    phases = [to for _f, to, _r in w.transitions()]
    assert phases == [
        Phase.SEARCH,
        Phase.TRACK,
        Phase.OBSERVE,
        Phase.APPROACH,
        Phase.TOUCHDOWN,
        Phase.FOLLOW,
    ]
    assert all(reason for _f, _t, reason in w.transitions())


def test_given_the_marker_lost_above_the_blind_height_when_approaching_then_missed_and_back():
    w = World()
    w.seen = True
    assert w.run_until(Phase.APPROACH, 60.0)
    w.step(100)
    w.seen = False
    assert w.run_until(Phase.MISSED_APPROACH, w.p.approach_lost_timeout_s + 0.1)
    assert "marker lost" in w.transitions()[-1][2]
    w.seen = True
    assert w.run_until(Phase.OBSERVE, 30.0)
    assert "climbed back" in w.transitions()[-1][2]
    assert w.m.missed_approaches == 1


def test_given_the_marker_lost_below_the_blind_height_then_it_continues_on_the_prediction():
    w = World()
    w.seen = True
    assert w.run_until(Phase.APPROACH, 60.0)
    while clearance(w) > 0.5 * w.p.blind_height_m:
        w.step()
    w.seen = False
    w.step(round(2.0 * w.p.approach_lost_timeout_s / DT))
    # No missed approach: it descended on the prediction until (here) contact was assumed.
    assert Phase.MISSED_APPROACH not in [to for _f, to, _r in w.transitions()]
    assert w.m.phase in (Phase.APPROACH, Phase.TOUCHDOWN, Phase.FOLLOW)


def test_given_repeated_misses_when_beyond_the_limit_then_abort_climbs_away_and_holds():
    p = MissionParams(max_missed_approaches=1)
    w = World(p)
    w.seen = True
    for _ in range(2):
        assert w.run_until(Phase.APPROACH, 60.0)
        w.seen = False
        w.step(round((p.approach_lost_timeout_s + 0.2) / DT))
        w.seen = True
    assert w.m.phase in (Phase.ABORT, Phase.HOLD)
    z0 = w.B[2]
    assert w.run_until(Phase.HOLD, 30.0)
    assert w.B[2] > z0 + 0.5 * p.abort_climb_m
    assert "missed approaches" in next(r for _f, to, r in w.transitions() if to is Phase.ABORT)
    assert "safe retreat" in w.transitions()[-1][2]


def test_given_no_quiet_window_when_waiting_at_the_decision_height_then_missed_approach():
    p = MissionParams(quiet_wait_max_s=2.0)
    w = World(p, quiet=lambda h: (5.0, 0.0))  # the deck heaves at 5 m/s: never quiet
    w.seen = True
    assert w.run_until(Phase.MISSED_APPROACH, 80.0)
    assert "no quiet window" in w.transitions()[-1][2]


def test_given_no_marker_when_over_the_report_then_patterns_then_hold():
    p = MissionParams(search_timeout_s=2.0, search_pattern_period_s=4.0, max_searches=2)
    w = World(p, start=(-3.0, 0.0, 4.0))
    assert w.run_until(Phase.HOLD, 120.0)
    assert "search exhausted" in w.transitions()[-1][2]
    assert w.m.searches == 3  # the third would exceed the limit


def test_given_an_operator_abort_in_any_phase_then_abort_then_hold():
    w = World()
    w.seen = True
    assert w.run_until(Phase.OBSERVE, 60.0)
    w.abort = "test"
    w.step()
    assert w.m.phase is Phase.ABORT
    assert "operator abort: test" in w.transitions()[-1][2]
    assert w.run_until(Phase.HOLD, 30.0)


def test_given_a_converging_estimate_only_late_when_observing_then_approach_waits_for_it():
    sig = {"v": 0.5}
    w = World(pred=lambda h: (sig["v"],) * 3)
    w.seen = True
    assert w.run_until(Phase.OBSERVE, 60.0)
    w.step(round(10.0 / DT))
    assert w.m.phase is Phase.OBSERVE
    sig["v"] = 0.01
    assert w.run_until(Phase.APPROACH, 1.0)
    assert "predicted" in w.transitions()[-1][2]


def test_the_reference_is_continuous_across_every_phase_change():
    w = World()
    w.seen = True
    prev = None
    jumps = []
    while w.m.phase is not Phase.TOUCHDOWN and w.t < 120:
        before = w.m.phase
        w.step()
        if prev is not None:
            jumps.append((math.dist(prev, w.B), before, w.m.phase))
        prev = w.B
        if clearance(w) < 0.0:
            w.contact = True
    worst = max(j[0] for j in jumps)
    assert worst < 10.0 * DT  # < 10 m/s between cycles: no step anywhere


def test_guidance_rebases_when_the_deck_estimate_is_reinitialised():
    g = Guidance(0.0, (0.0, 0.0, 5.0), 0.0)
    d1 = deck((0.0, 0.0, -3.0), gen=1, p_B=(0.0, 0.0, 5.0))
    g.reference(0.0, d1)
    g.deck(0.0, d1, (0.0, 0.0, 2.0), 5.0)
    r1 = g.reference(1.0, d1)
    d2 = deck((1.0, 0.0, -3.0), gen=2, p_B=(0.0, 0.0, 5.0))  # the deck jumped 1 m
    r2 = g.reference(1.0 + DT, d2)
    assert math.dist(r1.p, r2.p) < 0.01


def test_parameters_reject_an_inconsistent_height_ladder():
    with pytest.raises(ConfigError, match="blind_height_m < decision_height_m"):
        MissionParams(decision_height_m=3.0)
    with pytest.raises(ConfigError, match="align_radius_m"):
        MissionParams(align_radius_m=0.0)


def test_every_parameter_carries_its_unit_in_its_name():
    from dataclasses import fields

    units = ("_m", "_s", "_mps", "_mps2", "_deg", "_rad")
    unitless = {
        "max_searches",
        "acquire_detections",
        "max_missed_approaches",
        "approach_error_factor",
        "search_clearance_sigmas",
    }
    for f in fields(MissionParams):
        assert f.name in unitless or f.name.endswith(units), f.name
    assert np.isfinite(MissionParams().gear_height_m)


def test_a_filter_correction_moves_a_world_reference_but_not_a_deck_one():
    g = Guidance(0.0, (0.0, 0.0, 5.0), 0.0)
    d = deck((0.0, 0.0, -3.0), valid=False)
    before = g.reference(1.0, d).p
    g.shift((0.5, -0.2, 1.0))  # the estimate moved: the vehicle did not
    after = g.reference(1.0, d).p
    assert after == pytest.approx((before[0] + 0.5, before[1] - 0.2, before[2] + 1.0))
    dv = deck((0.0, 0.0, -3.0), p_B=(0.0, 0.0, 5.0))
    g.deck(1.0, dv, (0.0, 0.0, 2.0), 5.0)
    r0 = g.reference(2.0, dv).p
    g.shift((1.0, 1.0, 1.0))
    assert g.reference(2.0, dv).p == pytest.approx(r0)
