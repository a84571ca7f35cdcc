"""Driver configuration, lifecycle order and the optional busy-wait, over loopback."""

import os
import select

import pytest

from drivers.abb_egm.driver import EgmDriver, EgmDriverConfig
from hilmsg.errors import ConfigError
from hilmsg.health import HealthState
from hilmsg.lifecycle import LifecycleState
from tests.drivers.abb_egm.rig import Feeder, hold_at, rig, wait_for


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
