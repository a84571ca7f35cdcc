"""Deterministic sample messages shared by the EGM tests (the golden bytes are made from these)."""

import math

from drivers.abb_egm.codec import Axes, Pose, RobotDatagram
from hilmsg.robot import MciState, MotorState, RapidState

DEG = math.pi / 180.0

# Joints given in degrees so the wire values are easy to read in a hex dump.
Q_DEG = (10.0, -20.0, 30.0, -40.0, 50.0, -60.0)
Q_RAD = tuple(v * DEG for v in Q_DEG)
TRACK_M = 1.25
FLANGE = Pose((1.5, -0.25, 2.0), (0.5, 0.5, -0.5, 0.5))


ROBOT_KW = {
    "tm_ms": 123_456,
    "motor": MotorState.ON,
    "mci": MciState.RUNNING,
}


def robot_datagram(seqno: int = 7) -> RobotDatagram:
    """Every field a 7.16 controller fills (the encoder drops what an older release lacks)."""
    fb = Axes(Q_RAD, (TRACK_M,), FLANGE, (1_700_000_000, 250_000), (1_700_000_000, 250_000_000))
    planned = Axes(Q_RAD, (TRACK_M,), FLANGE, (1_700_000_000, 250_000), None)
    return RobotDatagram(
        seqno=seqno,
        tm_ms=123_456,
        feedback=fb,
        planned=planned,
        motor=MotorState.ON,
        mci=MciState.RUNNING,
        rapid=RapidState.RUNNING,
        convergence_met=False,
        utilization_pct=12.5,
        move_index=3,
        test_signals=(),
        force=(1.0, 2.0, 3.0, 0.0, 0.0, 0.0),
        force_active=True,
        collision_triggered=False,
        collision_quota=(0.5,) * 6,
        rapid_dig=True,
        rapid_dnum=(1.0, 2.0),
        torque_ref=(0.0,) * 6,
    )
