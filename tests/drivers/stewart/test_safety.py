"""The driver's safety stages: target verdicts, the sample stream, the independent audit."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.stewart_kinematics import StewartGeometry
from drivers.stewart.safety import (
    LegStream,
    SafetyParams,
    StreamAudit,
    StreamLimits,
    StreamMode,
    TargetChecker,
    as_joints6,
    default_park_lengths,
)
from hilmsg.errors import ConfigError
from hilmsg.stewart import StewartCommand, StewartLegTarget

PARAMS = SafetyParams()
GEOM = PARAMS.geometry
DT = 0.004
NEUTRAL = as_joints6(GEOM.neutral_lengths_m)
ZERO = (0.0,) * 6


def target(lengths, stamp_ns, speeds=ZERO, command=StewartCommand.ENGAGE, seq=0):
    return StewartLegTarget(stamp_ns, seq, tuple(lengths), tuple(speeds), command)


# ------------------------------------------------------------------ targets


def test_neutral_target_is_accepted_and_hold_park_always_are():
    chk = TargetChecker(PARAMS)
    assert chk.check(target(NEUTRAL, 0)).ok
    nan = (math.nan, *NEUTRAL[1:])
    assert chk.check(target(nan, 1, command=StewartCommand.HOLD)).ok
    assert chk.check(target(nan, 2, command=StewartCommand.PARK)).ok


def test_nan_is_refused_with_its_reason():
    v = TargetChecker(PARAMS).check(target((*NEUTRAL[:2], math.nan, *NEUTRAL[3:]), 0))
    assert not v.ok
    assert "leg 3 length is not finite" in v.reason
    v = TargetChecker(PARAMS).check(target(NEUTRAL, 0, speeds=(math.inf, *ZERO[1:])))
    assert "leg 1 feed-forward speed is not finite" in v.reason


def test_stroke_is_checked_with_margin():
    chk = TargetChecker(PARAMS)
    low = (GEOM.leg_min_m + 0.001, *NEUTRAL[1:])
    v = chk.check(target(low, 0))
    assert not v.ok
    assert "leg 1 length 1.2010 m < 1.2050 m (stroke min + margin)" in v.reason
    high = (*NEUTRAL[:5], GEOM.leg_max_m)
    assert "leg 6 length 1.8000 m > 1.7950 m" in chk.check(target(high, 10**9)).reason


def test_jumps_and_feed_forward_beyond_limits_are_refused():
    chk = TargetChecker(PARAMS)
    assert chk.check(target(NEUTRAL, 0)).ok
    jumped = (NEUTRAL[0] + 0.01, *NEUTRAL[1:])  # 10 mm in 4 ms = 2.5 m/s
    v = chk.check(target(jumped, 4_000_000))
    assert not v.ok
    assert "leg 1 moves 2.5 m/s since the previous target" in v.reason
    # The next target, continuous with the jumped one, is fine (the ramp handles the rest).
    assert chk.check(target(jumped, 8_000_000)).ok
    fast = (0.0, 0.0, 0.9, 0.0, 0.0, 0.0)
    assert "leg 3 feed-forward speed 0.9 m/s" in chk.check(target(jumped, 12_000_000, fast)).reason
    chk2 = TargetChecker(PARAMS)
    chk2.check(target(NEUTRAL, 0))
    v = chk2.check(target(NEUTRAL, 4_000_000, speeds=(0.1, 0, 0, 0, 0, 0)))
    assert "leg 1 feed-forward acceleration 25 m/s²" in v.reason


def test_stamps_must_advance():
    chk = TargetChecker(PARAMS)
    chk.check(target(NEUTRAL, 5_000_000))
    assert "stamp_ns does not advance" in chk.check(target(NEUTRAL, 4_000_000)).reason


def test_geometry_check_uses_the_kinematics_verdict():
    # Equal legs are always a level pose; legs 1,3,5 long and 2,4,6 short twist the deck
    # hard about z: beyond the joint cones although every length is inside the stroke.
    twisted = tuple(1.75 if i % 2 == 0 else 1.25 for i in range(6))
    v = TargetChecker(PARAMS).check(target(twisted, 0))
    assert not v.ok
    assert "cone" in v.reason or "no deck pose" in v.reason or "condition" in v.reason
    loose = SafetyParams(check_geometry=False)
    assert TargetChecker(loose).check(target(twisted, 0)).ok


def test_params_refuse_nonsense():
    with pytest.raises(ConfigError, match="ramp_speed_mps"):
        SafetyParams(ramp_speed_mps=2.0)
    with pytest.raises(ConfigError, match="park_lengths_m"):
        SafetyParams(park_lengths_m=(1.0,) * 6)
    assert default_park_lengths(GEOM) == pytest.approx((1.215,) * 6)


# ------------------------------------------------------------------ the stream


def test_engage_ramp_lands_on_the_target_without_overshoot():
    params = SafetyParams(ramp_speed_mps=0.2, ramp_accel_mps2=1.0)
    stream = LegStream(params, DT, params.park)
    audit = StreamAudit(StreamLimits.of(GEOM, DT))
    audit.add(0, StewartCommand.HOLD, stream.lengths)
    path = []
    for seq in range(1, 2000):
        smp = stream.step(NEUTRAL, ZERO, ramp=True)
        assert audit.add(seq, StewartCommand.ENGAGE, smp.lengths_m) == []
        path.append(smp.lengths_m[0])
        if smp.error_m < 1e-12:
            break
    assert max(path) <= NEUTRAL[0] + 1e-12  # never beyond the target
    assert np.all(np.diff(path) >= -1e-12)  # monotonic
    assert max(np.diff(path)) / DT <= 0.2 + 1e-9  # the ramp's relative speed
    # Trapezoid: 0.2875 m at 0.2 m/s with 1 m/s² ramps ≈ 1.64 s.
    assert 1.5 < len(path) * DT < 1.8


def test_tracking_follows_a_moving_reference_exactly_with_feed_forward():
    stream = LegStream(PARAMS, DT, NEUTRAL)
    audit = StreamAudit(StreamLimits.of(GEOM, DT))
    audit.add(0, StewartCommand.HOLD, NEUTRAL)
    w = 2 * math.pi * 0.3
    errors = []
    for k in range(1, 1500):
        t = k * DT
        ref = tuple(n + 0.05 * math.sin(w * t) * (-1) ** i for i, n in enumerate(NEUTRAL))
        vr = tuple(0.05 * w * math.cos(w * t) * (-1) ** i for i in range(6))
        smp = stream.step(ref, vr, ramp=False)
        assert audit.add(k, StewartCommand.ENGAGE, smp.lengths_m) == []
        if k > 500:
            errors.append(smp.error_m)
    assert stream.mode == StreamMode.TRACK
    assert max(errors) < 1e-6


def test_stop_decelerates_at_the_limit_and_rests():
    fast = SafetyParams(ramp_speed_mps=GEOM.leg_speed_max_mps, ramp_accel_mps2=5.0)
    stream = LegStream(fast, DT, NEUTRAL)
    audit = StreamAudit(StreamLimits.of(GEOM, DT))
    audit.add(0, StewartCommand.HOLD, NEUTRAL)
    seq = 0
    up = tuple(n + 0.2 for n in NEUTRAL)
    for _ in range(60):  # get moving at speed
        seq += 1
        audit.add(seq, StewartCommand.ENGAGE, stream.step(up, ZERO, ramp=False).lengths_m)
    v0 = max(stream.speeds)
    assert v0 > 0.3
    steps = 0
    while not stream.at_rest:
        seq += 1
        assert audit.add(seq, StewartCommand.ENGAGE, stream.stop().lengths_m) == []
        steps += 1
    assert steps == math.ceil(v0 / (GEOM.leg_accel_max_mps2 * DT) - 1e-9)
    assert stream.mode == StreamMode.REST
    assert audit.violations == 0


finite_len = st.floats(0.5, 2.5)
ref6 = st.tuples(*[finite_len] * 6)
speed6 = st.tuples(*[st.floats(-3.0, 3.0)] * 6)
action = st.one_of(
    st.tuples(st.just("step"), ref6, speed6, st.booleans()),
    st.tuples(st.just("stop"), st.none(), st.none(), st.none()),
)


@settings(max_examples=60, deadline=None)
@given(
    start=st.tuples(*[st.floats(GEOM.stroke_lower_m, GEOM.stroke_upper_m)] * 6),
    actions=st.lists(st.tuples(action, st.integers(1, 40)), min_size=1, max_size=12),
    rate=st.sampled_from([60.0, 250.0, 1000.0]),
)
def test_no_sample_is_ever_beyond_a_limit_whatever_the_references(start, actions, rate):
    """References anywhere (beyond the stroke, jumping, with absurd speeds): the stream
    and the independent audit agree that every sample is within every limit."""
    dt = 1.0 / rate
    stream = LegStream(PARAMS, dt, start)
    audit = StreamAudit(StreamLimits.of(GEOM, dt))
    audit.add(0, StewartCommand.HOLD, start)
    seq = 0
    for (kind, ref, vr, ramp), repeat in actions:
        for _ in range(repeat):
            smp = stream.stop() if kind == "stop" else stream.step(ref, vr, ramp=ramp)
            seq += 1
            assert audit.add(seq, StewartCommand.ENGAGE, smp.lengths_m) == [], audit.last_violation


# ------------------------------------------------------------------ the audit


def test_audit_flags_each_kind_of_violation():
    lim = StreamLimits.of(GEOM, DT)
    a = StreamAudit(lim)
    C = StewartCommand
    base = np.array(NEUTRAL)
    assert a.add(1, C.HOLD, NEUTRAL) == []
    # From rest, one period may move at most a·dt² = 80 µm.
    assert a.add(2, C.ENGAGE, as_joints6(base + 70e-6)) == []
    assert "acceleration" in a.add(3, C.ENGAGE, as_joints6(base + 70e-6 + 200e-6))[0]
    b = StreamAudit(lim)
    b.add(1, C.ENGAGE, NEUTRAL)
    assert "moved 3.0000 mm in 1 period(s)" in b.add(2, C.ENGAGE, as_joints6(base + 3e-3))[0]
    # Lost packets: the speed limit scales with the sequence gap; no acceleration check.
    c = StreamAudit(lim)
    c.add(1, C.ENGAGE, NEUTRAL)
    assert c.add(4, C.ENGAGE, as_joints6(base + 5e-3)) == []
    assert c.add(3, C.ENGAGE, as_joints6(base + 9.0)) == []  # stale: ignored
    d = StreamAudit(lim)
    assert "< 1.205000 m" in d.add(1, C.ENGAGE, (1.2, *NEUTRAL[1:]))[0]
    assert d.violations == 1
    assert a.violations == 1
    assert StreamAudit(lim).check(1, C.ENGAGE, (math.nan,) * 6) == ["non-finite length"]


def test_geometry_limits_feed_the_audit():
    g = StewartGeometry.example_lab()
    lim = StreamLimits.of(g, 0.001)
    assert lim.speed_max_mps == g.leg_speed_max_mps
    assert lim.lower_m == g.stroke_lower_m
