"""The driver's command shaping and safety checks, on simulated time (no sockets, no clock)."""

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.abb_egm.limits import JointLimits, PoseLimits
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


def test_stale_targets_hold_the_measured_position_with_zero_speed():
    s = streamer()
    moving = [tuple(v + 0.0005 * i for v in MEASURED) for i in range(60)]
    cmds, t = run(s, moving)
    assert cmds[-1].phase is Phase.STREAM
    robot_at = tuple(v + 0.02 for v in MEASURED)  # where the robot really is
    last = sp(moving[-1], t - CYCLE, 59, xd=(0.1,) * 7)
    held = [s.step(t + k * CYCLE, robot_at, last, True) for k in range(1, 20)]
    stale = [c for c in held if c.phase is Phase.HOLD]
    assert stale and all(c.x == robot_at and c.xd == (0.0,) * 7 for c in stale)
    assert stale[0].reason == "stale target" and s.stale_holds == 1
    # never a replay of the moving reference: the held command does not move
    assert len({c.x for c in stale}) == 1


def test_loop_hold_request_and_unreachable_verdict():
    s = streamer()
    _cmds, t = run(s, [MEASURED] * 40)
    cmd = s.step(t, MEASURED, sp(MEASURED, t, 99, hold=True), True)
    assert cmd.phase is Phase.HOLD and cmd.reason == "hold requested"
    cmd = s.step(t + CYCLE, MEASURED, sp(MEASURED, t + CYCLE, 100, reachable=False), True)
    assert cmd.phase is Phase.HOLD and "unreachable" in cmd.reason and s.refused == 1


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
    assert ok.phase is Phase.STREAM and ok.xd == (0.1,) * 7
    bad = s.step(t + CYCLE, MEASURED, sp(MEASURED, t + CYCLE, 501, xd=(5.0,) * 7), True)
    assert bad.phase is Phase.HOLD and "speed feed-forward A1" in bad.reason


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
    speeds = [c.xd[0] for c in ramp]
    assert speeds[0] == pytest.approx(v, rel=0.05)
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
