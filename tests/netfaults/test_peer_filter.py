"""Datagrams from anyone but the configured peer are dropped, counted and move nothing.

EGM: the driver accepts only ``controller_host:controller_port``; a valid
``EgmRobot`` from another source port on 127.0.0.1 (here a forged new
session, seqno 0, MCI running) gets no reply and changes neither the session
nor the commands. HSP: the emulated controller accepts commands only from the
driver's address and the driver feedback only from the controller's; a valid
ENGAGE from another port moves nothing.
"""

from __future__ import annotations

import socket

import pytest

from drivers.stewart.hsp import HspCodec
from drivers.stewart.protocol import CommandFrame
from hilmsg.stewart import StewartCommand, StewartState
from sim_backends.abb_robot.emulator import RobotEmulatorConfig
from tests.drivers.abb_egm.rig import STREAMING, Feeder, hold_at, rig, wait_for
from tests.drivers.abb_egm.samples import robot_datagram
from tests.drivers.stewart.test_udp import Rig, wait_until

pytestmark = pytest.mark.integration


def test_egm_datagram_from_another_source_port_is_dropped_counted_and_moves_nothing() -> None:
    with rig(robot_cfg=RobotEmulatorConfig(motion=STREAMING), filter_port=True) as r:
        feeder = Feeder(r.driver, hold_at()).start()
        try:
            r.wait_streaming()
            forged = r.driver.codec.encode_robot(robot_datagram(seqno=0))
            session, foreign0 = r.driver.link.session, r.driver.link.foreign
            sent0 = r.driver.endpoint.tx_count
            q0 = r.robot.joints().q_rad
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as intruder:
                intruder.bind(("127.0.0.1", 0))
                intruder.setblocking(False)
                for _ in range(50):
                    intruder.sendto(forged, r.driver.address)
                wait_for(lambda: r.driver.link.foreign >= foreign0 + 50, 3.0, "50 refusals")
                with pytest.raises(BlockingIOError):
                    intruder.recv(65536)  # never answered
            assert r.driver.link.session == session  # the forged "new session" was not taken
            assert r.driver.feedback is not None and r.driver.feedback.hold_reason == ""
            assert r.robot.joints().q_rad == pytest.approx(q0, abs=1e-4)
            assert r.driver.endpoint.tx_count >= sent0  # the real robot is still answered
            assert r.driver.health().rx_bad >= 50
        finally:
            feeder.stop()


def test_hsp_command_from_another_source_port_is_dropped_and_moves_nothing() -> None:
    r = Rig()
    try:
        r.engaged()
        r.loop.fn = lambda _t: ((1.27,) * 6, (0.0,) * 6, StewartCommand.HOLD)
        wait_until(lambda: r.emu.platform_state() == StewartState.HOLDING, 3.0, "holding")
        held = r.emu.measured_lengths()
        foreign0 = r.emu.stats().rx_foreign
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as intruder:
            intruder.bind(("127.0.0.1", 0))
            for k in range(50):  # ENGAGE far away, then PARK: neither may be obeyed
                word = StewartCommand.ENGAGE if k % 2 else StewartCommand.PARK
                cmd = CommandFrame(10**6 + k, 0, word, lengths_m=(1.35,) * 6)
                intruder.sendto(HspCodec().encode_command(cmd), r.emu.address)
        wait_until(lambda: r.emu.stats().rx_foreign >= foreign0 + 50, 3.0, "50 refusals")
        assert r.emu.platform_state() == StewartState.HOLDING
        now = r.emu.measured_lengths()
        assert max(abs(a - b) for a, b in zip(now, held, strict=True)) < 1e-4
        r.assert_no_violation()
    finally:
        r.close()
