"""Robot (IRB 7600 + linear track) messages between the loop and the EGM driver.

Joint values are SI: robot axes A1..A6 in rad, the track in m. The EGM codec
converts to degrees and millimetres; nothing else does.
"""

from dataclasses import dataclass
from enum import IntEnum

from hilmsg.codec import Message
from hilmsg.frames import Joints6, Quat, Vec3


class Verdict(IntEnum):
    """Outcome of an inverse-kinematics / limit check on one target."""

    REACHABLE = 0
    CLAMPED = 1  # reachable only after clamping to a limit; the clamped value is sent
    UNREACHABLE = 2  # never sent: the device holds


class MotorState(IntEnum):
    UNDEFINED = 0
    ON = 1
    OFF = 2


class MciState(IntEnum):
    """EGM motion-control state of the robot controller."""

    UNDEFINED = 0
    ERROR = 1
    STOPPED = 2
    RUNNING = 3


class RapidState(IntEnum):
    UNDEFINED = 0
    STOPPED = 1
    RUNNING = 2


@dataclass(frozen=True, slots=True)
class RobotJointTarget(Message):
    """A joint-space target for one control cycle, published by the loop.

    ``hold`` asks the driver to hold the measured position (abort, no valid
    solve); the driver also holds on its own when targets go stale.
    """

    TYPE_ID = 0x0101
    stamp_ns: int
    seq: int
    q_rad: Joints6
    track_m: float
    qd_rad_s: Joints6  # speed feed-forward, rad/s
    track_speed_mps: float
    verdict: Verdict
    hold: bool


@dataclass(frozen=True, slots=True)
class RobotPoseTarget(Message):
    """A Cartesian target of the tool (sensor head H) in the robot base frame R."""

    TYPE_ID = 0x0102
    stamp_ns: int
    seq: int
    p_RH_m: Vec3
    q_RH: Quat
    track_m: float
    hold: bool


@dataclass(frozen=True, slots=True)
class RobotFeedback(Message):
    """What the robot controller reported in one EgmRobot datagram, in SI units.

    Version 2 adds the driver's side of the cycle: what it sent (after its
    safety checks), why it holds, and the timing of the link. Version 3 adds
    ``target_age_us``: how long before this datagram the target the reply
    carries had reached the driver (both on the driver's clock), which the loop
    uses to place its cycle just ahead of the robot's. Version 4 adds
    ``target_stamp_ns``: which loop target the reply carries (its ``stamp_ns``),
    so the executed trajectory and the end-to-end latency are matched exactly to
    the loop cycle that computed them.
    """

    TYPE_ID = 0x0103
    VERSION = 4
    stamp_ns: int  # gateway clock at arrival of the datagram
    seq: int  # driver's own counter
    robot_seqno: int  # EGM header seqno of the robot (restarts per session)
    robot_tm_ms: int
    session: int  # driver's session counter (+1 on each seqno reset / restart)
    q_rad: Joints6
    track_m: float
    q_planned_rad: Joints6
    track_planned_m: float
    p_RF_m: Vec3  # flange position from feedback.cartesian, if reported (else zeros)
    q_RF: Quat
    motor: MotorState
    mci: MciState
    rapid: RapidState
    convergence_met: bool
    utilization_pct: float | None
    streaming: bool  # the driver is sending corrections (not holding)
    q_sent_rad: Joints6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # the command sent in reply
    track_sent_m: float = 0.0
    hold_reason: str = ""  # why the driver holds or ramps ("" while streaming)
    period_us: float = 0.0  # arrival period of the robot's datagrams (this one − the last)
    reply_us: float = 0.0  # datagram in → reply out, driver clock
    # datagram in − arrival of the target the reply carries, driver clock; 0 when no
    # target was used (holding on none, ramping out)
    target_age_us: float = 0.0
    target_stamp_ns: int = 0  # that target's own stamp (loop clock); 0 when target_age_us is
