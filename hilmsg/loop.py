"""The loop's per-cycle state, published for the gateway, recorder and dashboard."""

from dataclasses import dataclass

from hilmsg.codec import Message
from hilmsg.frames import Vec3, Vec4
from hilmsg.mission import Phase

# The stages of a cycle, in the order of every per-stage tuple below (µs):
#   inputs      the bus inputs taken in (feedback, sensor samples, commands) and the operator's
#               commands applied (select, arm, abort, reset)
#   estimation  sensor samples mapped to the world, the vehicle filter and the deck estimator
#   flight      mission phases, guidance, the control law and the vehicle model
#   allocation  world → cell mapping and the deck allocation (platform / head shares)
#   ik          the robot's inverse kinematics
#   checks      the platform pose check, leg lengths, the tracking and abort checks
#   publish     targets, state and status onto the bus
# Disarmed, the loop holds both devices with a hold request at least every HOLD_PERIOD_S, and
# at once on any change of mode; a driver takes a hold request as current for HOLD_TIMEOUT_S
# and holds on its own after it. A hold moves nothing, so its freshness is the loop's
# liveness, not a motion's: the drivers' short staleness limits are for the streamed targets.
# (At 250 Hz a hold every cycle cost the disarmed cell about 0.1 core: four fifths of the
# targets, their wake-ups in the drivers and their recording.)
HOLD_PERIOD_S = 0.02
HOLD_TIMEOUT_S = 0.25

LOOP_STAGES = ("inputs", "estimation", "flight", "allocation", "ik", "checks", "publish")
Stages = tuple[float, float, float, float, float, float, float]
NO_STAGES: Stages = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class LoopState(Message):
    TYPE_ID = 0x0402
    VERSION = 2
    stamp_ns: int
    seq: int
    t_s: float
    phase: Phase
    armed: bool
    p_WB_m: Vec3  # simulated vehicle (truth of the vehicle model)
    v_WB_mps: Vec3
    rpy_WB_rad: Vec3
    p_WB_est_m: Vec3  # estimate the controller used
    p_ref_m: Vec3  # reference position
    p_WD_m: Vec3  # deck (truth from the platform side, or scenario)
    p_WD_est_m: Vec3
    rotor_rad_s: Vec4
    u: Vec4  # U1 [N], U2..U4 [N·m]
    compute_us: float
    lateness_us: float
    overruns: int
    # The previous cycle's time in each stage (LOOP_STAGES; this cycle's publish is not over
    # when it is sent), µs: a long cycle names the stage it was spent in.
    stage_us: Stages = NO_STAGES


@dataclass(frozen=True, slots=True)
class LoopStatus(Message):
    """The loop's mission and timing summary, a few times per second and on every change."""

    TYPE_ID = 0x0403
    VERSION = 2
    stamp_ns: int
    seq: int
    scenario: str
    armed: bool
    phase: Phase
    t_s: float  # scenario time
    command_seq: int  # last MissionCommand applied
    last_refusal: str  # why the last command was refused ("" if none)
    rate_hz: float
    cycles: int
    missed_deadlines: int
    lateness_us_p99: float
    compute_us_p99: float
    robot_verdict: str  # REACHABLE / CLAMPED / UNREACHABLE of the last robot target
    stewart_verdict: str
    scenario_check: str  # "" when the selected scenario is reachable, else where and why not
    detail: str  # human-readable state, e.g. why the loop holds
    # Per stage (LOOP_STAGES), the mean and the longest over the cycles since the previous
    # status (µs), and the longest cycle among them.
    stage_us_mean: Stages = NO_STAGES
    stage_us_max: Stages = NO_STAGES
    compute_us_max: float = 0.0
    # The longest run of consecutive missed deadlines since the last arm (before the first:
    # since the loop started), in periods and in ms (the abort on overruns,
    # loop.overrun_abort_ms, is stated in ms).
    max_consecutive_misses: int = 0
    longest_overrun_ms: float = 0.0
