"""The compiled leg stream gives the numpy reference's samples, to the bit."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.stewart.safety import LegStream, SafetyParams, StreamMode

PARAMS = SafetyParams(ramp_speed_mps=0.25, ramp_accel_mps2=2.0)
G = PARAMS.geometry
DT = 0.004
MID = 0.5 * (G.stroke_lower_m + G.stroke_upper_m)

length = st.floats(G.stroke_lower_m - 0.02, G.stroke_upper_m + 0.02)
speed = st.floats(-2.0 * G.leg_speed_max_mps, 2.0 * G.leg_speed_max_mps)
six = st.lists(length, min_size=6, max_size=6)
six_v = st.lists(speed, min_size=6, max_size=6)
action = st.one_of(
    st.tuples(st.just("step"), six, six_v, st.booleans()),
    st.tuples(st.just("stop"), st.none(), st.none(), st.none()),
    st.tuples(st.just("seed"), six, st.none(), st.none()),
)


def _same(a: LegStream, b: LegStream) -> None:
    assert a.lengths == b.lengths and a.speeds == b.speeds and a.mode == b.mode
    assert np.array_equal(a._w, b._w)


@settings(max_examples=200, deadline=None)
@given(six, st.lists(action, min_size=1, max_size=60))
def test_every_sample_is_the_references_to_the_bit(start, actions):
    ref, fast = LegStream(PARAMS, DT, tuple(start)), LegStream(PARAMS, DT, tuple(start), True)
    for kind, lengths, speeds, ramp in actions:
        if kind == "seed":
            seed = [min(max(v, G.stroke_lower_m), G.stroke_upper_m) for v in lengths]
            ref.seed(tuple(seed))
            fast.seed(tuple(seed))
        elif kind == "stop":
            assert ref.stop() == fast.stop()
        else:
            assert ref.step(tuple(lengths), tuple(speeds), ramp=ramp) == fast.step(
                tuple(lengths), tuple(speeds), ramp=ramp
            )
        _same(ref, fast)


def test_a_long_track_and_stop_stays_identical():
    ref, fast = LegStream(PARAMS, DT, (MID,) * 6), LegStream(PARAMS, DT, (MID,) * 6, True)
    w = 2 * np.pi * 0.5
    for k in range(2500):  # 10 s of a heaving deck, then a stop at the limits
        t = k * DT
        lengths = tuple(MID + 0.05 * np.sin(w * t + i) for i in range(6))
        speeds = tuple(0.05 * w * np.cos(w * t + i) for i in range(6))
        assert ref.step(lengths, speeds, ramp=False) == fast.step(lengths, speeds, ramp=False)
    assert fast.mode == StreamMode.TRACK
    while ref.mode != StreamMode.REST:
        assert ref.stop() == fast.stop()
    _same(ref, fast)


def test_non_finite_references_are_refused_as_before():
    fast = LegStream(PARAMS, DT, (MID,) * 6, True)
    with pytest.raises(ValueError, match="finite"):
        fast.step((MID, float("nan"), *(MID,) * 4), (0.0,) * 6, ramp=False)
    assert fast.lengths == (MID,) * 6
