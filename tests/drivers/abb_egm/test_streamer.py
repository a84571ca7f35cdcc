"""The driver's command shaping and safety checks, on simulated time (no sockets, no clock)."""

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.abb_egm.limits import JointLimits, PoseLimits, check_joint_rate
from drivers.abb_egm.streamer import JointStreamer, Phase, PoseStreamer, Setpoint, StreamerConfig
from hilmsg.errors import ConfigError

MS = 1_000_000
CYCLE = 4 * MS
LIM = JointLimits()
MEASURED = (0.0, 0.1, 0.2, 0.3, 0.5, 0.6, 1.0)


def streamer(**kw):
    cfg = {"ramp_s": 0.1, "stale_after_s": 0.02} | kw
    return JointStreamer(LIM, StreamerConfig(**cfg))


def sp(x, t_ns, seq, xd=None, **kw):
    return Setpoint(tuple(x), None if xd is None else tuple(xd), t_ns, t_ns, seq, **kw)


def run(s, targets, t0=0, measured=MEASURED, enabled=True):
    """One step per target (a target of None: no new target this cycle)."""
    out = []
    t = t0
    last = None
    for i, x in enumerate(targets):
        if x is not None:
            last = sp(x, t, i)
        out.append(s.step(t, measured, last, enabled))
        t += CYCLE
    return out, t


def test_holds_the_measured_position_before_any_target():
    s = streamer()
    cmd = s.step(0, MEASURED, None, True)
    assert cmd.phase is Phase.HOLD and cmd.x == MEASURED
    assert cmd.xd == (0.0,) * 7 and cmd.reason == "no target"


def test_ramps_in_then_streams_the_target():
    s = streamer()
    target = tuple(v + 0.01 for v in MEASURED)
    cmds, _ = run(s, [target] * 80)
    phases = [c.phase for c in cmds]
    assert phases[0] is Phase.RAMP_IN and phases[-1] is Phase.STREAM
    assert cmds[-1].x == target
    a1 = [c.x[0] for c in cmds]
    # No overshoot beyond one cycle's acceleration (a·dt² = 0.08 mrad on A1).
    assert max(a1) <= target[0] + LIM.accel[0] * 0.004**2


def _rates(cmds):
    x = [c.x for c in cmds]
    v = [[(b[i] - a[i]) / 0.004 for i in range(7)] for a, b in itertools.pairwise(x)]
    acc = [[(b[i] - a[i]) / 0.004 for i in range(7)] for a, b in itertools.pairwise(v)]
    return v, acc


def test_ramp_in_stays_within_the_speed_and_acceleration_limits():
    s = streamer(ramp_s=0.0)
    far = list(MEASURED)
    far[0] += 0.3  # 0.3 rad on A1 (75 °/s, 300 °/s²)
    cmds, _ = run(s, [tuple(far)] * 250)
    assert cmds[-1].phase is Phase.STREAM and cmds[-1].x[0] == pytest.approx(far[0])
    v, acc = _rates(cmds)
    # Within what a streamed target may do: the limits with the stream checks' tolerances.
    v_max = LIM.speed[0] * (1 + LIM.speed_tolerance)
    a = LIM.accel[0] * (1 + LIM.accel_tolerance)
    assert max(abs(r[0]) for r in v) <= v_max * 1.001
    assert max(abs(r[0]) for r in acc) <= a * 1.001
    # As fast as those limits allow: accelerate, cruise, brake.
    n_ramp = sum(c.phase is Phase.RAMP_IN for c in cmds)
    t_min = 0.3 / v_max + v_max / a
    assert t_min - 0.01 <= n_ramp * 0.004 <= t_min + 0.1


def test_ramp_in_catches_a_target_moving_near_the_speed_limit():
    # After a hold the target is already moving at 60 % of the track's speed and A1's: the
    # ramp pursues it within the limits (no guard trip) and then streams it.
    s = streamer(ramp_s=0.0)
    speed = [0.0] * 7
    speed[0], speed[6] = 0.6 * LIM.speed[0], 0.6 * LIM.speed[6]
    moving = [
        tuple(m + v * 0.004 * i for m, v in zip(MEASURED, speed, strict=True)) for i in range(700)
    ]
    cmds, _ = run(s, moving)
    assert s.guard_trips == 0
    assert cmds[-1].phase is Phase.STREAM
    v, acc = _rates([c for c in cmds if c.phase is Phase.RAMP_IN])
    assert max(abs(r[6]) for r in v) <= LIM.speed[6] * (1 + LIM.speed_tolerance) * 1.001
    assert max(abs(r[6]) for r in acc) <= LIM.accel[6] * (1 + LIM.accel_tolerance) * 1.001


def test_ramp_in_joins_a_moving_target_when_robot_datagrams_are_lost():
    # A third of the robot's datagrams lost (no step for them): the pursuit advances by the
    # whole cycles that passed, so it still catches the moving target and streams it. It
    # stepped one cycle per datagram before, fell behind at every loss and never joined.
    s = streamer(ramp_s=0.0)
    speed = [0.0] * 7
    speed[0], speed[6] = 0.5 * LIM.speed[0], 0.5 * LIM.speed[6]
    cmds = []
    for i in range(700):
        if i % 3 == 2:
            continue  # this cycle's datagram was lost: no step
        t = i * CYCLE
        x = tuple(m + v * 0.004 * i for m, v in zip(MEASURED, speed, strict=True))
        cmds.append(s.step(t, MEASURED, sp(x, t, i, xd=speed), True))
    assert s.guard_trips == 0
    assert cmds[-1].phase is Phase.STREAM


def test_a_late_target_is_extrapolated_along_its_speed_not_frozen():
    s = streamer()
    v = 0.1
    moving = [tuple(m + v * 0.004 * i for m in MEASURED) for i in range(200)]
    _cmds, t = run(s, moving)
    last = sp(moving[-1], t - CYCLE, 10_000, xd=(v,) * 7)
    a = s.step(t, MEASURED, last, True)  # the loop is late: no new target this cycle
    b = s.step(t + CYCLE, MEASURED, last, True)
    assert a.phase is Phase.STREAM and b.phase is Phase.STREAM
    assert b.x[0] - a.x[0] == pytest.approx(v * 0.004, rel=1e-6)  # still moving, smoothly


def test_stale_targets_stop_the_motion_then_hold_with_zero_speed():
    s = streamer()
    v = (0.125,) * 7  # 0.5 mrad (0.5 mm) per cycle on every axis, with its feed-forward
    cmds = [
        s.step(i * CYCLE, MEASURED, sp(x, i * CYCLE, i, xd=v), True)
        for i, x in enumerate(tuple(m + 0.0005 * i for m in MEASURED) for i in range(60))
    ]
    assert cmds[-1].phase is Phase.STREAM
    t = 60 * CYCLE
    robot_at = tuple(v + 0.02 for v in MEASURED)  # the measured position: not jumped to
    last = sp(tuple(m + 0.0005 * 59 for m in MEASURED), t - CYCLE, 59, xd=v)
    held = [s.step(t + k * CYCLE, robot_at, last, True) for k in range(60)]
    stopping = [c for c in held if c.phase is Phase.RAMP_OUT]
    stale = [c for c in held if c.phase is Phase.HOLD]
    assert stopping and stale and held[-1].phase is Phase.HOLD
    assert all(c.reason == "stale target" for c in stopping + stale) and s.stale_holds == 1
    # never a replay of the moving reference: the held command does not move
    assert len({c.x for c in stale}) == 1 and all(c.xd == (0.0,) * 7 for c in stale)
    assert stale[0].x != robot_at


def test_loop_hold_request_and_unreachable_verdict():
    s = streamer()
    _cmds, t = run(s, [MEASURED] * 40)
    cmd = s.step(t, MEASURED, sp(MEASURED, t, 99, hold=True), True)
    assert cmd.phase is Phase.HOLD and cmd.reason == "hold requested"
    cmd = s.step(t + CYCLE, MEASURED, sp(MEASURED, t + CYCLE, 100, reachable=False), True)
    assert cmd.phase is Phase.HOLD and "unreachable" in cmd.reason and s.refused == 1


def test_a_hold_request_stays_current_for_the_hold_timeout_not_the_staleness_limit():
    # The disarmed loop sends a hold every HOLD_PERIOD_S (20 ms, five robot cycles): it stays
    # the reason for holding for hold_stale_after_s, then the driver holds on its own.
    s = streamer(hold_stale_after_s=0.1)
    _cmds, t = run(s, [MEASURED] * 40)
    hold = sp(MEASURED, t, 99, hold=True)
    cmds = [s.step(t + k * CYCLE, MEASURED, hold, True) for k in range(40)]
    assert all(c.phase in (Phase.RAMP_OUT, Phase.HOLD) for c in cmds)
    reasons = [c.reason for c in cmds]
    assert set(reasons[:25]) == {"hold requested"}  # 0..96 ms old: within 0.1 s
    assert set(reasons[26:]) == {"stale target"}  # 104 ms and older
    # A stream target is stale after stale_after_s, whatever the hold timeout.
    s = streamer(hold_stale_after_s=0.1)
    _cmds, t = run(s, [MEASURED] * 40)
    assert s.why(t - CYCLE + 24 * MS) == "stale target"
    with pytest.raises(ConfigError, match="hold_stale_after_s"):
        StreamerConfig(stale_after_s=0.04, hold_stale_after_s=0.02)


@pytest.mark.parametrize(
    ("bad", "why"),
    [
        ((math.nan, 0.1, 0.2, 0.3, 0.5, 0.6, 1.0), "non-finite"),
        ((0.0, math.radians(84.0), 0.2, 0.3, 0.5, 0.6, 1.0), "A2"),  # 85° less the 2° margin
        ((0.0, 0.1, 0.2, 0.3, 0.5, 0.6, 2.995), "track"),
        ((0.0, 0.1, 0.2, 0.3, 0.5, 0.6), "6 axes, expected 7"),  # a wrong joint count
    ],
)
def test_bad_targets_are_refused_and_the_robot_holds(bad, why):
    s = streamer()
    _cmds, t = run(s, [MEASURED] * 40)
    cmd = s.step(t, MEASURED, sp(bad, t, 1000), True)
    assert cmd.phase is Phase.HOLD and why in cmd.reason
    assert cmd.x == MEASURED and s.refused == 1


def test_a_jump_past_the_speed_limit_is_refused():
    s = streamer()
    _cmds, t = run(s, [MEASURED] * 40)
    jump = list(MEASURED)
    jump[2] += 0.05  # 0.05 rad in 4 ms = 12.5 rad/s on A3
    cmd = s.step(t, MEASURED, sp(jump, t, 1000), True)
    assert cmd.phase is Phase.HOLD and "target speed A3" in cmd.reason


def test_an_acceleration_past_the_limit_is_refused():
    s = streamer()
    _cmds, t = run(s, [MEASURED] * 40)
    # Step from standing to 0.5 rad/s on A1 within one 4 ms cycle: 125 rad/s² ≫ 5.2.
    x = list(MEASURED)
    x[0] += 0.5 * 0.004
    cmd = s.step(t, MEASURED, sp(x, t, 1000), True)
    assert cmd.phase is Phase.HOLD and "target acceleration A1" in cmd.reason


def test_speed_feedforward_beyond_the_limit_is_refused_and_sent_when_valid():
    s = streamer()
    _cmds, t = run(s, [MEASURED] * 40)
    ok = s.step(t, MEASURED, sp(MEASURED, t, 500, xd=(0.1,) * 7), True)
    # Sent, rising from zero at each axis's acceleration limit (not in one step).
    assert ok.phase is Phase.STREAM
    assert ok.xd == pytest.approx([min(0.1, a * 0.004) for a in LIM.accel], rel=1e-9)
    for k in range(1, 20):
        t += CYCLE
        ok = s.step(t, MEASURED, sp(MEASURED, t, 500 + k, xd=(0.1,) * 7), True)
    assert ok.phase is Phase.STREAM and ok.xd == (0.1,) * 7
    bad = s.step(t + CYCLE, MEASURED, sp(MEASURED, t + CYCLE, 600, xd=(5.0,) * 7), True)
    # Not sent: the speed reference sent before decays to zero within the acceleration limits.
    assert bad.phase is not Phase.STREAM and "speed feed-forward A1" in bad.reason
    assert all(0.0 <= v < 0.1 for v in bad.xd)


def test_no_feedforward_when_disabled():
    s = streamer(speed_feedforward=False)
    cmds, _ = run(s, [MEASURED] * 40)
    assert all(c.xd is None for c in cmds)


def test_a_new_session_ignores_targets_from_before_it():
    s = streamer()
    old = sp(tuple(v + 0.01 for v in MEASURED), 0, 1)
    s.reset(MEASURED, 10 * CYCLE)
    cmd = s.step(11 * CYCLE, MEASURED, old, True)
    assert cmd.phase is Phase.HOLD and cmd.reason == "no target"


def test_deactivation_ramps_the_velocity_down_then_holds():
    s = streamer()
    v = 0.2  # rad/s on every axis
    moving = [tuple(m + v * 0.004 * i for m in MEASURED) for i in range(100)]
    cmds, t = run(s, moving)
    assert cmds[-1].phase is Phase.STREAM
    out = []
    for k in range(60):
        out.append(s.step(t + k * CYCLE, MEASURED, None, False))
    ramp = [c for c in out if c.phase is Phase.RAMP_OUT]
    assert ramp and out[-1].phase is Phase.HOLD
    # The stream sent no speed reference (none in the targets): the ramp sends none either.
    assert all(c.xd == (0.0,) * 7 for c in out)
    speeds = [(b.x[0] - a.x[0]) / 0.004 for a, b in itertools.pairwise([cmds[-1], *ramp])]
    # The first: the last command's speed less half a cycle of deceleration (its mean).
    assert speeds[0] == pytest.approx(v - 0.5 * LIM.accel[0] * 0.004, rel=1e-6)
    assert all(b <= a for a, b in itertools.pairwise(speeds))
    # The slowest axis to stop sets the ramp: the track, 0.2 m/s at 2 m/s² = 0.1 s.
    assert len(ramp) * 0.004 == pytest.approx(max(v / a for a in LIM.accel), abs=0.0081)
    last = ramp[-1].x[0]
    assert out[-1].x[0] == pytest.approx(last, abs=v * 0.004)


def test_ramp_in_from_a_robot_standing_inside_the_margin_band():
    s = streamer()
    near = list(MEASURED)
    near[1] = math.radians(84.5)  # inside the hard range, outside the 2° margin
    inside = list(near)
    inside[1] = math.radians(82.0)
    cmds, _ = run(s, [tuple(inside)] * 200, measured=tuple(near))
    assert s.guard_trips == 0 and cmds[-1].phase is Phase.STREAM


def test_config_validation():
    with pytest.raises(ConfigError):
        StreamerConfig(stale_after_s=0.001)
    with pytest.raises(ConfigError):
        JointLimits(margin_rad=4.0)
    with pytest.raises(ConfigError):
        JointLimits(track_min_m=1.0, track_max_m=1.01)


axis_noise = st.floats(-0.02, 0.02)
event = st.one_of(
    st.tuples(st.just("move"), st.lists(axis_noise, min_size=7, max_size=7)),
    st.tuples(st.just("jump"), st.lists(st.floats(-4.0, 4.0), min_size=7, max_size=7)),
    st.tuples(st.just("nan"), st.integers(0, 6)),
    st.tuples(st.just("gap"), st.integers(1, 12)),
    st.tuples(st.just("toggle"), st.booleans()),
    st.tuples(st.just("measured"), st.lists(st.floats(-0.3, 0.3), min_size=7, max_size=7)),
)


def replay(events):
    """The cycles a list of events makes: ``(t_ns, measured, newest target, enabled)``."""
    t, seq, enabled = 0, 0, True
    x = list(MEASURED)
    measured = MEASURED
    target = None
    for kind, arg in events:
        if kind == "move":
            x = [v + d for v, d in zip(x, arg, strict=True)]
            seq += 1
            target = sp(x, t, seq)
        elif kind == "jump":
            seq += 1
            target = sp(arg, t, seq)
        elif kind == "nan":
            bad = list(x)
            bad[arg] = math.nan
            seq += 1
            target = sp(bad, t, seq)
        elif kind == "gap":
            t += arg * CYCLE
        elif kind == "toggle":
            enabled = arg
        elif kind == "hold":  # the disarmed loop: a hold request at the last position
            seq += 1
            target = sp(x, t, seq, hold=True)
        else:
            measured = tuple(m + d for m, d in zip(MEASURED, arg, strict=True))
        yield t, measured, target, enabled
        t += CYCLE


@settings(max_examples=120, deadline=None)
@given(st.lists(event, min_size=5, max_size=120))
def test_property_no_command_ever_leaves_the_limits_or_outruns_the_speed(events):
    """Whatever the loop sends: every command inside the range; no non-hold step too fast."""
    s = streamer()
    lo, hi = LIM.hard_lower, LIM.hard_upper
    prev = None
    for t, measured, target, enabled in replay(events):
        cmd = s.step(t, measured, target, enabled)
        assert all(math.isfinite(v) for v in cmd.x)
        assert all(a <= v <= b for v, a, b in zip(cmd.x, lo, hi, strict=True))
        if cmd.phase is Phase.STREAM:
            assert all(a <= v <= b for v, a, b in zip(cmd.x, LIM.lower, LIM.upper, strict=True))
        if prev is not None and cmd.phase is not Phase.HOLD:
            dt = min(max((t - prev[1]) * 1e-9, 0.004), 0.016)
            for i in range(7):
                assert abs(cmd.x[i] - prev[0][i]) <= LIM.speed[i] * dt * 2.0 + 1e-12
        prev = (cmd.x, t)


# --- pose mode --------------------------------------------------------------------------------

POSE = (1.5, 0.0, 1.8, 0.0, 0.0, 1.0, 0.0, 1.0)


def pose_streamer():
    return PoseStreamer(PoseLimits(), LIM, StreamerConfig(ramp_s=0.1))


def test_pose_mode_streams_and_keeps_the_quaternion_sign_continuous():
    s = pose_streamer()
    cmds, t = run(s, [POSE] * 40, measured=POSE)
    assert cmds[-1].phase is Phase.STREAM
    flipped = (*POSE[:3], *(-v for v in POSE[3:7]), POSE[7])  # same rotation
    cmd = s.step(t, POSE, sp(flipped, t, 1000), True)
    assert cmd.phase is Phase.STREAM
    assert sum(a * b for a, b in zip(cmd.x[3:7], POSE[3:7], strict=True)) > 0.999


def test_pose_mode_refuses_bad_quaternions_boxes_and_spins():
    s = pose_streamer()
    _, t = run(s, [POSE] * 40, measured=POSE)
    bad_norm = (*POSE[:3], 0.0, 0.0, 1.2, 0.0, POSE[7])
    assert "norm" in s.step(t, POSE, sp(bad_norm, t, 1000), True).reason
    t += CYCLE
    outside = (9.0, *POSE[1:])
    assert "p_RH.x" in s.step(t, POSE, sp(outside, t, 1001), True).reason
    _cmds, t = run(s, [POSE] * 40, t0=t + CYCLE, measured=POSE)
    half = math.sqrt(0.5)  # a 90° turn in one cycle
    spun = (*POSE[:3], 0.0, half, half, 0.0, POSE[7])
    assert "angular" in s.step(t, POSE, sp(spun, t, 2000), True).reason


def test_pose_mode_ramp_in_blends_position_and_orientation():
    s = pose_streamer()
    half = math.sqrt(0.5)
    target = (1.6, 0.05, 1.7, 0.0, half, half, 0.0, 1.1)  # 0.15 m, 90°, 0.1 m of track
    cmds, _ = run(s, [target] * 1250, measured=POSE)
    assert cmds[-1].phase is Phase.STREAM and s.guard_trips == 0
    assert cmds[-1].x == pytest.approx(target)
    ramp = [c for c in cmds if c.phase is Phase.RAMP_IN]
    assert len(ramp) * 0.004 >= 3 * (math.pi / 2) / PoseLimits().angular_speed_rad_s - 0.01


@settings(max_examples=80, deadline=None)
@given(st.lists(event, min_size=5, max_size=100))
def test_property_the_quick_path_decides_exactly_as_step(events):
    """quick() (no measured position) must give what step() would, whenever it answers."""
    a, b = streamer(), streamer()
    for t, _measured, target, enabled in replay(events):
        checked_a = a.check(target) if target is not None else None
        checked_b = b.check(target) if target is not None else None
        fast = a.quick(t, checked_a, enabled)
        if fast is None:
            fast = a.step(t, MEASURED, checked_a, enabled)
        full = b.step(t, MEASURED, checked_b, enabled)
        assert fast == full
        assert a.phase is b.phase


# With the disarmed loop's hold requests among the targets (holding, quick() takes them).
event_with_holds = st.one_of(event, st.tuples(st.just("hold"), st.none()))


@settings(max_examples=80, deadline=None)
@given(st.lists(event_with_holds, min_size=5, max_size=100))
def test_property_quick_decides_as_step_with_hold_requests_among_the_targets(events):
    a, b = streamer(), streamer()
    quick = 0
    for t, _measured, target, enabled in replay(events):
        checked_a = a.check(target) if target is not None else None
        checked_b = b.check(target) if target is not None else None
        fast = a.quick(t, checked_a, enabled)
        quick += fast is not None
        if fast is None:
            fast = a.step(t, MEASURED, checked_a, enabled)
        full = b.step(t, MEASURED, checked_b, enabled)
        assert fast == full
        assert a.phase is b.phase
        assert a.why(t) == b.why(t)


def test_a_hold_request_while_holding_is_a_quick_cycle():
    s = streamer()
    s.step(0, MEASURED, None, True)  # holding the measured position, no target yet
    hold = s.check(sp(MEASURED, CYCLE, 1, hold=True))
    cmd = s.quick(CYCLE, hold, True)  # before: None (every new target went to step())
    assert cmd is not None and cmd.phase is Phase.HOLD and cmd.reason == "hold requested"
    assert cmd.x == MEASURED and s.why(CYCLE) == "hold requested"
    moving = s.check(sp([v + 0.01 for v in MEASURED], 2 * CYCLE, 2))
    assert s.quick(2 * CYCLE, moving, True) is None  # a target to follow: step() ramps in


@settings(max_examples=60, deadline=None)
@given(st.lists(event_with_holds, min_size=5, max_size=80), st.integers(-MS // 2, MS // 2))
def test_property_a_plan_made_ahead_then_applied_is_what_quick_gives(events, skew):
    # The driver plans the next reply for the datagram's expected instant and applies the
    # plan when it comes: the same command and the same state as quick() at that instant.
    a, b = streamer(), streamer()
    for t, _measured, target, enabled in replay(events):
        ta = a.check(target) if target is not None else None
        tb = b.check(target) if target is not None else None
        at = t + skew
        plan = a.plan_quick(at, ta, enabled, 1)
        gen = a.generation
        fast = b.quick(at, tb, enabled, 1)
        assert a.generation == gen  # planning changes nothing
        assert (plan is None) == (fast is None)
        if plan is None:
            assert a.step(at, MEASURED, ta, enabled) == b.step(at, MEASURED, tb, enabled)
            continue
        assert plan.cmd == fast
        a.apply(plan)
        assert a.why(at) == b.why(at) and a.phase is b.phase


def test_a_plan_is_refused_once_the_state_it_came_from_changed():
    s = streamer()
    s.step(0, MEASURED, None, True)
    plan = s.plan_quick(CYCLE, None, True, 1)
    assert plan is not None
    s.step(CYCLE, MEASURED, None, True)
    with pytest.raises(RuntimeError, match="after the state"):
        s.apply(plan)


def test_targets_delivered_in_bursts_still_give_a_smooth_command():
    # The loop stamps each target with the instant it is for; delivery adds 0–15 ms of
    # jitter (a late batch arrives at once). The command follows the stamps, not arrivals.
    import random

    rng = random.Random(3)
    s = streamer()
    v = 0.2
    delays = [rng.choice((0, 0, 0, 3, 15)) * MS for _ in range(600)]
    targets = [
        Setpoint(
            tuple(m + v * 0.004 * k for m in MEASURED),
            (v,) * 7,
            k * CYCLE,  # stamp
            k * CYCLE + delays[k],  # arrival
            k,
        )
        for k in range(600)
    ]
    cmds = []
    for i in range(100, 560):  # the robot's cycles (start streaming after the ramp)
        now = i * CYCLE + CYCLE // 2
        arrived = [t for t in targets if t.rx_ns <= now]
        cmds.append(s.step(now, MEASURED, arrived[-1], True))
    streamed = [c for c in cmds if c.phase is Phase.STREAM]
    assert len(streamed) > 300 and s.guard_trips == 0
    steps = [b.x[0] - a.x[0] for a, b in itertools.pairwise(streamed)]
    assert max(abs(d - v * 0.004) for d in steps[50:]) < 0.25 * v * 0.004


# --- stopping within the limits (stale targets, a hold request, a refused target) --------------

START = (0.0, 0.2, -0.5, 0.0, 0.0, 0.0, 1.0)
DIRECTION = (1.0, 1.0, -1.0, 1.0, 1.0, -1.0, 1.0)
FAST = tuple(0.9 * v for v in LIM.speed)  # 90 % of every axis's speed, the track's too
# Streamed targets reach FAST at 90 % of each axis's acceleration (a trajectory the checks pass).
RISE = tuple(0.9 * a for a in LIM.accel)


def fast_target(t_s: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Every axis accelerates at RISE to FAST, then cruises (position, speed)."""
    x, v = [], []
    for x0, d, vmax, a in zip(START, DIRECTION, FAST, RISE, strict=True):
        t_a = vmax / a
        if t_s <= t_a:
            s, sd = 0.5 * a * t_s * t_s, a * t_s
        else:
            s, sd = 0.5 * a * t_a * t_a + vmax * (t_s - t_a), vmax
        x.append(x0 + d * s)
        v.append(d * sd)
    return tuple(x), tuple(v)


def assert_within_accel(cmds, limit=LIM.accel, what="command"):
    """Each command's change of speed from the one before, by the driver's own check.

    ``cmds``: (t_ns, Command) in order. The speed reference may change by at most
    limit × elapsed; the speed the positions imply (over each interval) by at most
    limit × the mean of the two intervals, as the stream check computes it.
    """
    tol = tuple(a * (1.0 + 1e-9) for a in limit)
    worst = 0.0
    for (t0, c0), (t1, c1), (t2, c2) in zip(cmds, cmds[1:], cmds[2:], strict=False):
        h1, h2 = (t1 - t0) * 1e-9, (t2 - t1) * 1e-9
        ref = [(b - a) / h2 for a, b in zip(c1.xd, c2.xd, strict=True)]
        check_joint_rate(ref, tol, f"{what} speed reference change", "/s²")
        v1 = [(b - a) / h1 for a, b in zip(c0.x, c1.x, strict=True)]
        v2 = [(b - a) / h2 for a, b in zip(c1.x, c2.x, strict=True)]
        acc = [(b - a) / (0.5 * (h1 + h2)) for a, b in zip(v1, v2, strict=True)]
        check_joint_rate(acc, tol, f"{what} position acceleration", "/s²")
        worst = max(worst, *(abs(r) / a for r, a in zip(ref + acc, limit + limit, strict=True)))
    return worst


def stream_fast_then_stop(how: str, lose_every: int = 0):
    """Stream the fast trajectory for 0.6 s, then stop its targets ``how``; 1 s more.

    Returns the streamer, every (t_ns, Command) from the last streamed command on and
    that last streamed command's (t_ns, Command). ``lose_every``: no step for every
    n-th robot cycle (its datagram lost) once the targets stop.
    """
    s = streamer(ramp_s=0.0)
    cmds = []
    measured = START
    last = None
    for i in range(400):
        t = i * CYCLE
        stopped = i >= 150
        if not stopped:
            x, v = fast_target(t * 1e-9)
            last = sp(x, t, i, xd=v)
        elif how == "hold":
            if i == 150:
                hold_x = last.x  # the loop's abort: hold requests at its last command
            last = sp(hold_x, t, i, xd=(0.0,) * 7, hold=True)
        elif how == "refused" and i == 150:
            last = sp((math.nan, *last.x[1:]), t, i, xd=last.xd)
        if stopped and lose_every and i % lose_every == 0:
            continue
        cmd = s.step(t, measured, last, True)
        measured = cmd.x  # a robot that follows
        cmds.append((t, cmd))
    streamed = [k for k, (_t, c) in enumerate(cmds) if c.phase is Phase.STREAM]
    assert streamed and streamed[-1] > 100, "the fast trajectory was streamed"
    k = streamed[-1]
    return s, cmds[k - 1 :], cmds[k]


@pytest.mark.parametrize(
    ("how", "reason", "lose_every"),
    [
        ("stale", "stale target", 0),
        ("stale", "stale target", 3),  # a third of the robot's datagrams lost meanwhile
        ("hold", "hold requested", 0),
        ("refused", "refused: target: non-finite", 0),
    ],
)
def test_stopping_a_fast_stream_decelerates_within_the_limits_then_holds(how, reason, lose_every):
    s, tail, (t_last, last_stream) = stream_fast_then_stop(how, lose_every)
    assert s.guard_trips == 0
    # Every command from the last streamed one on changes speed within each axis's
    # acceleration limit (the track's included): no one-cycle drop of the speed to zero.
    assert_within_accel(tail)
    stopping = [c for _t, c in tail if c.phase is Phase.RAMP_OUT]
    assert stopping and all(c.reason.startswith(reason) for c in stopping)
    # At rest: a hold of one position with zero speed, for the last 0.2 s at least.
    end = [c for t, c in tail if t >= tail[-1][0] - 200 * MS]
    assert all(c.phase is Phase.HOLD and c.xd == (0.0,) * 7 for c in end)
    assert len({c.x for c in end}) == 1
    rest = end[-1].x
    # Stopping distance: from the last streamed command, each axis travels what its
    # deceleration requires (v²/2a at the speed it had), no more, in its direction.
    for i in range(7):
        v, a = FAST[i], LIM.accel[i]
        moved = (rest[i] - last_stream.x[i]) * DIRECTION[i]
        assert moved == pytest.approx(v * v / (2 * a), rel=0.01), LIM.accel[i]
    # It took as long as the slowest axis needs to stop (the track: 0.9 m/s at 2 m/s²).
    t_rest = next(t for t, c in tail if c.phase is Phase.HOLD)
    t_stop = max(v / a for v, a in zip(FAST, LIM.accel, strict=True))
    assert t_stop <= (t_rest - t_last) * 1e-9 <= t_stop + 3 * 0.004
    if how == "stale":
        assert s.stale_holds == 1


def test_targets_returning_during_the_stop_ramp_in_without_a_speed_step():
    # The loop stalls for 60 ms at full speed: the driver starts to stop; then the
    # targets return and the pursuit starts from the stopping motion, not from rest.
    s = streamer(ramp_s=0.0)
    cmds = []
    measured = START
    for i in range(260):
        t = i * CYCLE
        stalled = 150 <= i < 165
        if not stalled:
            x, v = fast_target(t * 1e-9)
            last = sp(x, t, i, xd=v)
        cmd = s.step(t, measured, last, True)
        measured = cmd.x
        cmds.append((t, cmd))
    phases = [c.phase for _t, c in cmds]
    assert Phase.RAMP_OUT in phases[150:170] and Phase.HOLD not in phases[150:]
    assert phases[-1] is Phase.STREAM and s.guard_trips == 0
    k = max(i for i in range(150) if phases[i] is Phase.STREAM)
    # The ramp in may do what a streamed target may (the stream checks' tolerance).
    ramp_in = tuple(a * (1 + LIM.accel_tolerance) for a in LIM.accel)
    assert_within_accel(cmds[k - 1 :], ramp_in)


def test_a_stream_at_rest_holds_where_it_is_at_once():
    s = streamer()
    cmds, t = run(s, [MEASURED] * 60)
    assert cmds[-1].phase is Phase.STREAM
    robot_at = tuple(v + 1e-4 for v in MEASURED)  # the robot still converging
    last = sp(MEASURED, t - CYCLE, 59)
    held = [s.step(t + k * CYCLE, robot_at, last, True) for k in range(1, 10)]
    stale = [c for c in held if c.phase is not Phase.STREAM]
    assert stale and all(c.phase is Phase.HOLD and c.reason == "stale target" for c in stale)
    # Nothing was moving: the command does not change at all (no jump to the robot).
    assert all(c.x == MEASURED and c.xd == (0.0,) * 7 for c in stale)


def test_pose_mode_stops_within_the_linear_and_track_accelerations():
    # Deactivated while the tool moves at 0.5 m/s along x and the track at 0.5 m/s.
    pl = PoseLimits()
    s = PoseStreamer(pl, LIM, StreamerConfig(ramp_s=0.1))
    cmds = []
    measured = POSE
    for i in range(300):
        t = i * CYCLE
        k = max(0.0, i * 0.004 - 0.2)
        x = (POSE[0] + 0.5 * k, *POSE[1:7], POSE[7] + 0.5 * k)
        cmd = s.step(t, measured, sp(x, t, i), i < 120)
        measured = cmd.x
        cmds.append((t, cmd))
    assert cmds[119][1].phase is Phase.STREAM and cmds[120][1].phase is Phase.RAMP_OUT
    assert s.guard_trips == 0 and cmds[-1][1].phase is Phase.HOLD
    xs = [c.x for _t, c in cmds[100:]]
    for axis, a in ((0, pl.accel_mps2), (7, LIM.track_accel_mps2)):
        speeds = [(b[axis] - p[axis]) / 0.004 for p, b in itertools.pairwise(xs)]
        steps = [abs(b - p) / 0.004 for p, b in itertools.pairwise(speeds)]
        assert max(steps) <= a * (1 + 1e-9), (axis, max(steps))


def test_the_speed_reference_sent_changes_within_the_acceleration_limits():
    # A1 on a sine at 90 % of its acceleration limit, one target per robot cycle, but every
    # seventh loop cycle late: that cycle repeats the target before it and the next one
    # brings two targets' change at once. The feed-forward of the newest target would then
    # change by 1.8 × the limit in one cycle (what the network-fault runs measured); what
    # is sent changes by at most a·dt per cycle and stays within the speed limit.
    s = streamer(ramp_s=0.0)
    w = 2 * math.pi
    amp = 0.9 * LIM.accel[0] / w**2

    def target(i: int) -> Setpoint:
        t = i * CYCLE
        x = list(MEASURED)
        xd = [0.0] * 7
        x[0] += amp * (1 - math.cos(w * t * 1e-9))
        xd[0] = amp * w * math.sin(w * t * 1e-9)
        return sp(x, t, i, xd=xd)

    cmds = []
    for k in range(600):
        newest = k - 1 if k % 7 == 3 else k
        cmds.append(s.step(k * CYCLE, MEASURED, s.check(target(newest)), True))
    streamed = [c for c in cmds if c.phase is Phase.STREAM]
    assert len(streamed) > 400 and s.refused == 0
    for a, b in itertools.pairwise(cmds):
        assert b.xd is not None and a.xd is not None
        for i in range(7):
            assert abs(b.xd[i]) <= LIM.speed[i] * (1 + 1e-12)
            assert abs(b.xd[i] - a.xd[i]) <= LIM.accel[i] * 0.004 * (1 + 1e-9)
