"""Driver configuration, lifecycle order and the optional busy-wait, over loopback."""

import itertools
import os
import select

import pytest

from drivers.abb_egm.driver import EgmDriver, EgmDriverConfig
from hilmsg.errors import ConfigError
from hilmsg.health import HealthState
from hilmsg.lifecycle import LifecycleState
from tests.drivers.abb_egm.rig import Feeder, hold_at, rig, sine_a1, wait_for


def test_config_is_validated():
    with pytest.raises(ConfigError):
        EgmDriverConfig(mode="cartesian")  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        EgmDriverConfig(robotware="5.0")  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        EgmDriverConfig(sample_rate=0)
    with pytest.raises(ConfigError, match="IPv4"):
        EgmDriver(EgmDriverConfig(controller_host="robot.local"))
    with pytest.raises(ConfigError, match="spin_s"):
        EgmDriver(EgmDriverConfig(spin_s=0.003))
    assert EgmDriverConfig(sample_rate=2).cycle_s == pytest.approx(0.008)


def test_lifecycle_order_and_health_before_any_datagram():
    d = EgmDriver(EgmDriverConfig(port=0))
    with pytest.raises(ConfigError):
        d.activate()
    d.deactivate()  # never raises, in any state
    assert d.feedback is None and d.health().state is HealthState.OFFLINE
    d.configure()
    try:
        assert d.state is LifecycleState.INACTIVE
        assert d.address[0] == "127.0.0.1" and d.address[1] > 0
        d.activate()
        assert d.state is LifecycleState.ACTIVE
        with pytest.raises(ConfigError):
            d.configure()
        wait_for(lambda: "no datagram" in d.health().detail, 1.0, "OFFLINE health")
        assert d.endpoint.tx_count == 0  # the sensor never sends first
    finally:
        d.close()
    d.close()
    assert d.state is LifecycleState.CLOSED


def test_busy_wait_mode_answers_every_datagram():
    with rig(driver_cfg=EgmDriverConfig(ramp_s=0.05, spin_s=0.0003)) as r:
        feeder = Feeder(r.driver, hold_at()).start()
        try:
            r.wait_streaming()
            start = r.robot.status()
            wait_for(lambda: r.robot.status().sent >= start.sent + 150, 5.0, "150 datagrams")
            end = r.robot.status()
        finally:
            feeder.stop()
        assert end.missed_replies - start.missed_replies <= 0.25 * (end.sent - start.sent)


@pytest.mark.parametrize("spin_s", [0.0, 0.0003])
def test_a_wake_byte_that_lands_after_its_flag_is_drained(spin_s):
    # notify() sets the flag, then writes the byte; the endpoint may clear the flag and read
    # the pipe in between. The byte left behind must not keep poll() returning at once (the
    # thread busy-looped until the next notify; for ever when none came).
    d = EgmDriver(EgmDriverConfig(port=0, spin_s=spin_s))
    d.configure()
    try:
        ep = d.endpoint
        wait_for(lambda: ep.running, 1.0, "the endpoint thread")
        os.write(ep._wake_w, b"w")  # the byte of a notify whose flag is already cleared
        wait_for(
            lambda: not select.select([ep._wake_r], [], [], 0)[0], 1.0, "the wake pipe drained"
        )
    finally:
        d.close()


def _sent_after(r, n, timeout_s=5.0):
    start = r.robot.status().sent
    wait_for(lambda: r.robot.status().sent >= start + n, timeout_s, f"{n} robot datagrams")


def test_holding_feedback_comes_at_50_hz_and_every_other_cycle_once_streaming():
    with rig(driver_cfg=EgmDriverConfig(ramp_s=0.05)) as r:
        d = r.driver
        made, skipped = d._feedback_made, d.feedback_skipped
        _sent_after(r, 250)  # holding: no target yet
        n_made, n_skipped = d._feedback_made - made, d.feedback_skipped - skipped
        # One a 20 ms period of 4 ms datagrams: a fifth, not all (before: every one).
        assert n_skipped >= 2 * n_made
        assert n_made >= 0.15 * (n_made + n_skipped)
        assert all(fb.hold_reason == "no target" for fb in r.feedback[-5:])
        feeder = Feeder(d, sine_a1(0.05, 0.2)).start()
        try:
            r.wait_streaming()
            made, skipped = d._feedback_made, d.feedback_skipped
            _sent_after(r, 200)
            n_made, n_skipped = d._feedback_made - made, d.feedback_skipped - skipped
            # One an 8 ms period: about every other datagram (125 Hz), never fewer than 100 Hz.
            assert 0.4 * (n_made + n_skipped) <= n_made <= 0.62 * (n_made + n_skipped)
            stamps = [fb.stamp_ns for fb in r.feedback[-40:] if fb.streaming]
            gaps = [b - a for a, b in itertools.pairwise(stamps)]
            assert gaps and max(gaps) < 20_000_000  # a 4 ms robot on a loaded host
        finally:
            feeder.stop()


def test_streaming_feedback_of_every_datagram_when_asked():
    cfg = EgmDriverConfig(ramp_s=0.05, stream_feedback_period_s=0.0)
    with rig(driver_cfg=cfg) as r:
        d = r.driver
        feeder = Feeder(d, sine_a1(0.05, 0.2)).start()
        try:
            r.wait_streaming()
            skipped = d.feedback_skipped
            _sent_after(r, 100)
            assert d.feedback_skipped == skipped  # every datagram's feedback
        finally:
            feeder.stop()


def test_feedback_periods_are_bounded():
    with pytest.raises(ConfigError):
        EgmDriverConfig(stream_feedback_period_s=0.011)
    with pytest.raises(ConfigError):
        EgmDriverConfig(stream_feedback_period_s=-0.001)


def test_a_change_while_holding_is_in_the_next_feedback():
    with rig(driver_cfg=EgmDriverConfig(ramp_s=0.05), activate=False) as r:
        d = r.driver
        _sent_after(r, 20)
        assert d.feedback.hold_reason == "inactive"
        d.activate()  # the reason becomes "no target": published at once, not 20 ms on
        rx = d.link.rx_valid
        wait_for(lambda: d.feedback.hold_reason == "no target", 1.0, "the new reason")
        assert d.link.rx_valid - rx <= 2


def test_steady_cycles_are_answered_with_the_reply_decided_ahead():
    with rig(driver_cfg=EgmDriverConfig(ramp_s=0.05)) as r:
        feeder = Feeder(r.driver, sine_a1(0.05, 0.2)).start()
        try:
            r.wait_streaming()
            before, sent = r.driver.prepared_replies, r.robot.status().sent
            _sent_after(r, 200)
            prepared = r.driver.prepared_replies - before
            answered = r.robot.status().sent - sent
        finally:
            feeder.stop()
        assert prepared >= 0.5 * answered  # most (a target late, a robot cycle early: not)
        assert r.stats().guard_trips == 0 and r.stats().refused_targets == 0


def test_the_cli_sleeps_for_datagrams_by_default():
    # The supervisor passes no --spin-us: the driver's default is what a cell runs.
    import argparse

    from drivers.abb_egm.cli import add_arguments, config_from_args

    p = argparse.ArgumentParser()
    add_arguments(p)
    cfg = config_from_args(p.parse_args([]))
    assert cfg.spin_s == 0.0 and cfg.rt_priority == 30
    assert config_from_args(p.parse_args(["--spin-us", "300"])).spin_s == pytest.approx(3e-4)
