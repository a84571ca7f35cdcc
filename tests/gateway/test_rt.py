"""The loop's scheduler: phase shifts that stay smooth, and the lock onto the robot's cycle.

Pure: the shift profile is stepped directly and the phase lock is fed the ages a
driver would report for a simulated robot grid; no clock is read.
"""

from __future__ import annotations

import itertools

import pytest

from gateway.rt import Periodic, PhaseLock

PERIOD = 4_000_000


def _profile(p: Periodic) -> list[int]:
    steps = []
    while p.shifting:
        steps.append(p._shift_step())
        assert len(steps) < 10_000
    return steps


@pytest.mark.parametrize("shift", [2_000_000, -1_300_000, 3_999_999, 37, -1])
def test_a_shift_is_done_exactly_with_the_period_changing_smoothly(shift: int) -> None:
    p = Periodic(250.0)
    p.shift(shift)
    steps = _profile(p)
    assert sum(steps) == shift
    # The period changes by at most 1 %, and that change ramps by at most 0.04 % a cycle
    # (plus the last step's remainder, which is smaller than the rate before it).
    assert max(abs(d) for d in steps) <= PERIOD / 100
    ramps = [abs(b - a) for a, b in itertools.pairwise([0, *steps, 0])]
    assert max(ramps, default=0) <= 2 * PERIOD / 2500 or abs(shift) < PERIOD / 2500
    if abs(shift) >= 1_000_000:
        assert len(steps) <= 1.1 * (abs(shift) / (PERIOD / 100) + PERIOD / 100 / (PERIOD / 2500))


def test_a_new_shift_replaces_the_one_under_way_without_a_step() -> None:
    p = Periodic(250.0)
    p.shift(2_000_000)
    first = [p._shift_step() for _ in range(30)]
    p.shift(-500_000)  # change of mind mid-way: brakes, then goes back
    rest = _profile(p)
    steps = first + rest
    assert sum(rest) == -500_000
    ramps = [abs(b - a) for a, b in itertools.pairwise(steps)]
    assert max(ramps) <= 2 * PERIOD / 2500


def _simulate(robot_phase_ns: int, compute_ns: int, margin_ns: int, cycles: int) -> list[float]:
    """Loop deadlines shifted by the lock; robot datagrams every period at a fixed phase.

    Returns the age of the target used at each robot datagram (what the driver reports).
    """
    p = Periodic(250.0)
    lock = PhaseLock(PERIOD, margin_ns)
    deadline = 0
    ages = []
    for k in range(cycles):
        target_in = deadline + compute_ns
        robot = k * PERIOD + robot_phase_ns
        while robot < target_in:
            robot += PERIOD
        age = float((robot - target_in) % PERIOD)
        ages.append(age)
        if p.shifting:
            lock.reset()
        else:
            shift = lock.add(age)
            if shift:
                p.shift(shift)
        deadline += PERIOD + (p._shift_step() if p.shifting else 0)
    return ages


@pytest.mark.parametrize("robot_phase_ns", [0, 500_000, 1_900_000, 3_000_000, 3_990_000])
def test_the_lock_brings_the_targets_wait_to_the_margin_from_any_phase(
    robot_phase_ns: int,
) -> None:
    ages = _simulate(robot_phase_ns, compute_ns=700_000, margin_ns=1_500_000, cycles=1500)
    settled = ages[-200:]
    assert all(abs(a - 1_500_000) <= 0.02 * PERIOD + 1 for a in settled), settled[:5]


def test_ages_of_no_target_or_a_stale_one_are_ignored() -> None:
    lock = PhaseLock(PERIOD, 1_500_000, window=3)
    assert lock.add(0.0) == 0 and lock.add(20 * PERIOD) == 0
    # Targets waiting 3 ms: 1.5 ms too early, the loop moves 1.5 ms later.
    assert [lock.add(3_000_000) for _ in range(3)] == [0, 0, 1_500_000]
    # Ages wrap at the period: 0.1, 3.9 and 0.1 ms (targets just in time, or just too
    # late and used a cycle later) average to ~0.03 ms, not to 1.4 ms: ~1.47 ms earlier.
    assert [lock.add(a) for a in (100_000, 3_900_000, 100_000)][-1] == pytest.approx(
        -1_467_000, abs=20_000
    )


def test_a_margin_outside_the_period_is_refused() -> None:
    with pytest.raises(ValueError, match="margin"):
        PhaseLock(PERIOD, PERIOD)


def test_the_timing_window_keeps_the_newest_values_and_their_percentiles():
    from gateway.rt import Window

    w = Window(4)
    assert len(w) == 0 and w.percentile(99) == 0.0
    for v in (10, 20, 30):
        w.append(v)
    assert len(w) == 3 and w[-1] == 30 and w[-3] == 10
    for v in (40, 50):
        w.append(v)
    assert len(w) == 4 and w[-1] == 50 and w[-4] == 20
    assert sorted(w.values().tolist()) == [20, 30, 40, 50]
    assert w.percentile(100) == 50.0 and w.percentile(0) == 20.0
    with pytest.raises(IndexError):
        w[-5]
