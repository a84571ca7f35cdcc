"""Zenoh key expressions, all under one prefix per cell: ``hil/<cell>/...``."""

from dataclasses import dataclass

_ALLOWED = set("abcdefghijklmnopqrstuvwxyz0123456789-_")


@dataclass(frozen=True)
class Keys:
    cell: str = "lab"

    def __post_init__(self) -> None:
        if not self.cell or not set(self.cell) <= _ALLOWED:
            raise ValueError(f"cell name {self.cell!r}: use lowercase letters, digits, - and _")

    @property
    def prefix(self) -> str:
        return f"hil/{self.cell}"

    def key(self, *parts: str) -> str:
        return "/".join((self.prefix, *parts))

    # Robot
    @property
    def robot_joint_targets(self) -> str:
        return self.key("robot", "joint_targets")

    @property
    def robot_pose_targets(self) -> str:
        return self.key("robot", "pose_targets")

    @property
    def robot_feedback(self) -> str:
        return self.key("robot", "feedback")

    # Stewart
    @property
    def stewart_leg_targets(self) -> str:
        return self.key("stewart", "leg_targets")

    @property
    def stewart_feedback(self) -> str:
        return self.key("stewart", "feedback")

    # Sensors
    def sensor(self, name: str) -> str:
        """``gps``, ``imu``, ``baro``, ``attitude`` or ``landing_target``."""
        return self.key("sensors", name)

    @property
    def sim_seed(self) -> str:
        """:class:`~hilmsg.sensors.SimSeedRequest`: the emulated flight controller's seed."""
        return self.key("mavlink", "sim_seed")

    # Loop and mission
    @property
    def loop_state(self) -> str:
        return self.key("loop", "state")

    @property
    def loop_status(self) -> str:
        return self.key("loop", "status")

    @property
    def mission_events(self) -> str:
        return self.key("mission", "events")

    @property
    def mission_result(self) -> str:
        return self.key("mission", "result")

    @property
    def mission_command(self) -> str:
        return self.key("mission", "command")

    def health(self, device: str) -> str:
        return self.key("health", device)

    @property
    def health_all(self) -> str:
        return self.key("health", "*")

    def alive(self, process: str) -> str:
        """Liveliness token of one process."""
        return self.key("alive", process)

    @property
    def alive_all(self) -> str:
        return self.key("alive", "*")

    @property
    def everything(self) -> str:
        return self.key("**")
