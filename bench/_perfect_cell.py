"""An in-process cell for the loop: perfect devices on an InMemoryBus (benchmarks and tests).

The robot and the platform take every target at once and report it back as
their feedback; time is whatever the caller's clock says.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from gateway.cell import CellGeometry, build_geometry
from gateway.config import CellConfig, load_cell
from gateway.loop import CellLoop
from hilmsg.bus import InMemoryBus
from hilmsg.command import CommandKind, MissionCommand
from hilmsg.frames import Joints6
from hilmsg.keys import Keys
from hilmsg.mission import MissionEvent
from hilmsg.robot import MciState, MotorState, RapidState, RobotFeedback, RobotJointTarget
from hilmsg.stewart import StewartFeedback, StewartLegTarget, StewartState


class PerfectCell:
    def __init__(self, cfg: CellConfig | None = None, clock: Callable[[], int] | None = None):
        # Perfect devices carry no sensors: the flight runs on ideal knowledge.
        base = cfg or load_cell()
        self.cfg = base.model_copy(
            update={"loop": base.loop.model_copy(update={"ideal_sensors": True})}
        )
        self.geom: CellGeometry = build_geometry(self.cfg)
        self.keys = Keys(self.cfg.cell.name)
        self.bus = InMemoryBus()
        self.now_ns = 0
        self.loop = CellLoop(self.cfg, self.geom, self.bus, clock_ns=clock or (lambda: self.now_ns))
        r = self.cfg.robot
        self.q: Joints6 = tuple(math.radians(a) for a in r.home_deg)  # type: ignore[assignment]
        self.track = r.home_track_m
        self.lengths: Joints6 = tuple(self.geom.platform.neutral_lengths_m.tolist())
        self.targets: list[RobotJointTarget] = []
        self.leg_targets: list[StewartLegTarget] = []
        self.events: list[MissionEvent] = []
        k = self.keys
        self._fb = self.bus.publisher(k.robot_feedback, RobotFeedback)
        self._sfb = self.bus.publisher(k.stewart_feedback, StewartFeedback)
        self._cmd = self.bus.publisher(k.mission_command, MissionCommand)
        self.bus.subscribe(k.robot_joint_targets, RobotJointTarget, self._on_target)
        self.bus.subscribe(k.stewart_leg_targets, StewartLegTarget, self._on_legs)
        self.bus.subscribe(k.mission_events, MissionEvent, lambda m, _t: self.events.append(m))
        self._seq = 0

    def _on_target(self, m: RobotJointTarget, _t: int) -> None:
        self.targets.append(m)
        self.q, self.track = m.q_rad, m.track_m

    def _on_legs(self, m: StewartLegTarget, _t: int) -> None:
        self.leg_targets.append(m)
        self.lengths = m.lengths_m

    def feedback(self) -> None:
        q, tr = self.q, self.track
        self._fb.put(
            RobotFeedback(
                self.now_ns, 0, 0, 0, 1, q, tr, q, tr, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0),
                MotorState.ON, MciState.RUNNING, RapidState.RUNNING, False, None, True,
            )
        )  # fmt: skip
        self._sfb.put(
            StewartFeedback(
                self.now_ns, 0, self.lengths, StewartState.ENGAGED, 0, (0.0, 0.0, 1.37),
                (0.0, 0.0, 0.0), True,
            )
        )  # fmt: skip

    def command(self, kind: CommandKind, scenario: str = "", argument: str = "") -> None:
        self._seq += 1
        self._cmd.put(MissionCommand(self.now_ns, self._seq, kind, scenario, argument, "test", ""))

    def select(self, name: str = "paper", timeout_s: float = 60.0) -> str:
        self.loop.select(name)
        assert self.loop.prepared is not None
        self.loop.prepared.done.wait(timeout_s)
        return self.loop.prepared.check_text

    def step(self, slot: int) -> None:
        self.now_ns = slot * 4_000_000
        self.feedback()
        self.loop.cycle(slot, self.now_ns)
