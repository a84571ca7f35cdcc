"""``hilgw bench loop``'s end-to-end measure, on synthetic stamps with a known answer."""

import pytest

from bench.loop import end_to_end_figures

MS = 1_000_000
P = 4 * MS  # loop and robot period


def cell(n: int, hop_ms: float, datagram_ms: float, reply_us: float = 100.0):
    """n cycles; each target reaches the driver hop_ms after its deadline, the robot's
    datagram arrives datagram_ms after the deadline and carries it."""
    deadlines = [k * P for k in range(1, n + 1)]
    replies = [
        (d, d + round(hop_ms * MS), d + round(datagram_ms * MS), reply_us) for d in deadlines
    ]
    return deadlines, replies


def test_each_sample_reaches_the_reply_carrying_its_cycle_s_target_and_the_parts_add_up():
    deadlines, replies = cell(50, hop_ms=1.0, datagram_ms=2.5)
    imu = [d - 1 * MS for d in deadlines[1:]]  # 1 ms before each cycle
    out = end_to_end_figures(imu, deadlines, replies)
    assert out["end_to_end_samples"] == 49
    # 1 ms to the cycle, 1 ms to the driver, 1.5 ms wait, 0.1 ms reply
    assert out["end_to_end_ms_median"] == pytest.approx(3.6)
    assert out["end_to_end_ms_p99"] == pytest.approx(3.6)
    parts = out["end_to_end_parts_ms_median"]
    assert parts == pytest.approx(
        {"imu_to_cycle": 1.0, "cycle_to_driver": 1.0, "wait_at_driver": 1.5, "reply": 0.1}
    )
    assert sum(parts.values()) == pytest.approx(out["end_to_end_ms_median"])


def test_a_target_that_arrives_before_its_cycle_ends_is_still_its_cycle_s():
    # The target leaves mid-cycle: it can reach the driver before the cycle's compute ends.
    # Matching by the target's own stamp finds it; matching by "after the compute" took the
    # next cycle's target, a robot period too late.
    deadlines, replies = cell(20, hop_ms=0.3, datagram_ms=1.8)
    out = end_to_end_figures([d - MS // 2 for d in deadlines[1:]], deadlines, replies)
    assert out["end_to_end_ms_p99"] == pytest.approx(0.5 + 1.8 + 0.1)


def test_a_target_no_reply_carried_is_reflected_by_the_next_one():
    deadlines, replies = cell(20, hop_ms=1.0, datagram_ms=2.5)
    lost = deadlines[10]
    replies = [r for r in replies if r[0] != lost]  # the driver streamed the next one instead
    out = end_to_end_figures([lost - MS], deadlines, replies)
    assert out["end_to_end_samples"] == 1
    assert out["end_to_end_ms_median"] == pytest.approx(1 + 4 + 2.5 + 0.1)


def test_no_streamed_reply_is_an_error_not_a_figure():
    deadlines, _ = cell(5, hop_ms=1.0, datagram_ms=2.5)
    out = end_to_end_figures([deadlines[2] - MS], deadlines, [])
    assert "end_to_end_error" in out and "end_to_end_ms_p99" not in out
