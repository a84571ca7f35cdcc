"""Clock alignment: arrival minimum, TIMESYNC minimum-RTT, reboots, clamping."""

import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.mavlink.clock import (
    UNIX_THRESHOLD_US,
    ClockAligner,
    ClockKind,
    ClockParams,
    Observation,
    WindowMinimum,
    classify_time_usec,
)
from hilmsg.errors import ConfigError
from hilmsg.sensors import ClockSource

MS = 1_000_000
OFFSET = 987_654_321_000  # gateway − sender, ns


@given(st.lists(st.tuples(st.integers(0, 10**6), st.integers(-(10**9), 10**9)), min_size=1))
def test_window_minimum_matches_brute_force(items):
    w = WindowMinimum(window_ns=1000)
    t = 0
    seen = []
    for dt, v in items:
        t += dt
        w.add(t, v)
        seen.append((t, v))
        assert w.value() == min(val for ts, val in seen if ts >= t - 1000)


def test_classify_time_usec_by_magnitude():
    assert classify_time_usec(123_456_789) == ClockKind.BOOT
    assert classify_time_usec(1_700_000_000_000_000) == ClockKind.UNIX
    assert classify_time_usec(UNIX_THRESHOLD_US - 1) == ClockKind.BOOT


def test_no_estimate_means_stamp_on_arrival():
    c = ClockAligner()
    assert c.offset(ClockKind.BOOT, 0) == (None, ClockSource.NONE)
    assert c.stamp(5 * MS, ClockKind.BOOT, 123) == 123


def test_arrival_minimum_converges_on_offset_plus_minimum_delay():
    """GIVEN 1 kHz samples with 0.1–3 ms random delay, THEN the offset is within the floor."""
    rng = random.Random(1)
    c = ClockAligner(ClockParams(use_timesync=False))
    for k in range(2000):
        sender = 10_000 * MS + k * MS
        rx = sender + OFFSET + int(rng.uniform(0.1, 3.0) * MS)
        c.observe(sender, ClockKind.BOOT, rx)
    off, src = c.offset(ClockKind.BOOT, rx)
    assert src == ClockSource.ARRIVAL
    assert OFFSET + 0.1 * MS <= off < OFFSET + 0.11 * MS
    # A sample measured 50 ms before it arrived (a camera frame) keeps its true time.
    assert c.stamp(sender - 50 * MS, ClockKind.BOOT, rx) == pytest.approx(
        sender - 50 * MS + OFFSET, abs=0.11 * MS
    )


def test_arrival_window_follows_a_drifting_crystal():
    """50 ppm drift: the 5 s window keeps the bias within 5 s × 50 ppm = 250 µs."""
    c = ClockAligner(ClockParams(use_timesync=False, arrival_window_s=5.0))
    for k in range(30_000):  # 30 s at 1 kHz
        gw = k * MS
        sender = int(gw * (1 - 50e-6)) + 10**9
        c.observe(sender, ClockKind.BOOT, gw + OFFSET + 100_000)
    true_offset_now = (gw + OFFSET) - sender
    off, _ = c.offset(ClockKind.BOOT, gw + OFFSET)
    assert abs(off - true_offset_now - 100_000) <= 250_000 + 1000


def test_timesync_picks_the_minimum_rtt_and_beats_arrival():
    rng = random.Random(2)
    c = ClockAligner()
    c.observe(1 * MS, ClockKind.BOOT, 1 * MS + OFFSET + 5 * MS)  # an arrival estimate, 5 ms late
    t = 10**12
    for _ in range(16):
        up, down = rng.uniform(0.05, 4.0) * MS, rng.uniform(0.05, 4.0) * MS
        tc1 = t + int(up) - OFFSET
        c.on_timesync(t, tc1, t + int(up + down))
        t += 100 * MS
    off, src = c.offset(ClockKind.BOOT, t)
    assert src == ClockSource.TIMESYNC
    _, rtt = c.timesync_estimate(t)
    assert abs(off - OFFSET) <= rtt / 2 + 1


def test_timesync_refuses_slow_or_nonsense_round_trips_and_goes_stale():
    c = ClockAligner(ClockParams(timesync_max_rtt_ns=10 * MS, timesync_fresh_s=1.0))
    assert not c.on_timesync(0, 5, 50 * MS)  # 50 ms RTT
    assert not c.on_timesync(100, 5, 50)  # negative RTT
    assert not c.on_timesync(0, 0, MS)  # tc1 = 0 is a request, not an answer
    assert c.timesync_refused == 3
    assert c.on_timesync(10 * MS, 1 * MS, 11 * MS)
    assert c.offset(ClockKind.BOOT, 12 * MS)[1] == ClockSource.TIMESYNC
    assert c.offset(ClockKind.BOOT, 2000 * MS) == (None, ClockSource.NONE)


def test_reboot_resets_the_boot_clock_estimates():
    c = ClockAligner()
    for k in range(100):
        c.observe(600_000 * MS + k * MS, ClockKind.BOOT, OFFSET + 600_000 * MS + k * MS)
    c.on_timesync(OFFSET + 700_000 * MS, 700_000 * MS, OFFSET + 700_000 * MS + 1000)
    # The sender rebooted 0.2 s ago: its clock restarts near zero.
    assert c.observe(200 * MS, ClockKind.BOOT, OFFSET + 700_100 * MS) == Observation.REBOOT
    assert c.reboots == 1
    off, src = c.offset(ClockKind.BOOT, OFFSET + 700_100 * MS)
    assert src == ClockSource.ARRIVAL
    assert off == OFFSET + 700_100 * MS - 200 * MS
    # Samples out of order by less than the jump threshold are not reboots.
    assert c.observe(150 * MS, ClockKind.BOOT, OFFSET + 700_101 * MS) == Observation.OK
    # A GPS fix stamped just before the reboot, arriving now, is a straggler.
    straggler = c.observe(600_099 * MS, ClockKind.BOOT, OFFSET + 700_102 * MS)
    assert straggler == Observation.STRAGGLER
    assert c.reboots == 1 and c.stragglers == 1
    assert c.offset(ClockKind.BOOT, OFFSET + 700_102 * MS)[0] == off


def test_stamps_from_the_future_are_clamped_and_counted():
    c = ClockAligner(ClockParams(use_timesync=False))
    c.observe(100 * MS, ClockKind.BOOT, 100 * MS + OFFSET)
    assert c.stamp(150 * MS, ClockKind.BOOT, 120 * MS + OFFSET) == 120 * MS + OFFSET
    assert c.future_stamps == 1


def test_unix_and_boot_clocks_are_kept_apart():
    c = ClockAligner()
    unix = 1_700_000_000 * 10**9
    c.observe(unix, ClockKind.UNIX, 5 * MS)
    c.observe(3 * MS, ClockKind.BOOT, 5 * MS)
    assert c.offset(ClockKind.UNIX, 5 * MS)[0] == 5 * MS - unix
    assert c.offset(ClockKind.BOOT, 5 * MS)[0] == 2 * MS


@pytest.mark.parametrize(
    "bad",
    [
        {"arrival_window_s": 0.0},
        {"timesync_samples": 0},
        {"timesync_max_rtt_ns": 0},
        {"reboot_jump_s": -1.0},
    ],
)
def test_clock_params_refuse_nonsense(bad):
    with pytest.raises(ConfigError):
        ClockParams(**bad)
