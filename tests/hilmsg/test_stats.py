from hilmsg.stats import PeriodStats, SequenceTracker


def test_sequence_tracker_counts_loss_duplicates_reorder_and_wrap():
    t = SequenceTracker(modulus=2**32)
    for s in [2**32 - 2, 2**32 - 1, 0, 2, 2, 1, 3]:
        t.add(s)
    assert t.duplicates == 1
    assert t.reordered == 1
    assert t.lost == 0
    assert t.resets == 0


def test_sequence_tracker_sees_a_session_reset():
    t = SequenceTracker()
    for s in range(5000, 5010):
        t.add(s)
    assert t.add(0) == "reset"
    assert t.add(1) == "new"
    assert t.resets == 1


def test_sequence_tracker_loss_ratio():
    t = SequenceTracker()
    for s in range(0, 100, 2):
        t.add(s)
    assert t.lost == 49
    assert abs(t.loss_ratio - 49 / 99) < 1e-12


def test_period_stats_rate_and_jitter():
    p = PeriodStats()
    t = 0
    for i in range(1000):
        t += 4_000_000 + (100_000 if i % 100 == 0 else 0)
        p.add(t)
    assert abs(p.rate_hz - 250.0) < 1e-9
    assert p.jitter_us_p99 in (0.0, 100.0)
    assert p.percentile_us(100) == 4100.0
