"""``hilgw bench egm``'s verdicts: each criterion against the same run's floor and peer."""

from bench.egm import criteria


def _report(**kw):
    base = {
        "reply_us_median": 200.0,
        "reply_us_p99": 450.0,
        "missed_replies": 3,
        "floor_reply_us_median": 150.0,
        "floor_reply_us_p99": 320.0,
        "floor_missed_replies": 2,
        "peer_reply_us_median": 260.0,
        "peer_reply_us_p99": 800.0,
    }
    return base | kw


def test_every_criterion_met():
    out = criteria(_report())
    assert out["missed_replies_within_floor_plus_1"]
    assert out["reply_p99_within_1_5_floor"]
    assert out["faster_than_peer"]
    assert out["targets_met"]
    assert out["targets"] == {
        "missed_replies_over_floor_max": 1,
        "reply_p99_over_floor_p99_max": 1.5,
    }


def test_each_criterion_on_its_own():
    assert not criteria(_report(missed_replies=4))["missed_replies_within_floor_plus_1"]
    assert not criteria(_report(reply_us_p99=481.0))["reply_p99_within_1_5_floor"]
    assert criteria(_report(reply_us_p99=480.0))["reply_p99_within_1_5_floor"]
    slow = criteria(_report(reply_us_median=270.0))
    assert not slow["faster_than_peer"] and not slow["targets_met"]


def test_only_what_the_run_measured_is_judged():
    alone = {"reply_us_median": 200.0, "reply_us_p99": 450.0, "missed_replies": 0}
    out = criteria(alone)
    assert out == {"targets": out["targets"], "targets_met": False}
    no_peer = {k: v for k, v in _report().items() if not k.startswith("peer_")}
    out = criteria(no_peer)
    assert "faster_than_peer" not in out and out["targets_met"]
