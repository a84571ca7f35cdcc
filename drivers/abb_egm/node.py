"""The EGM driver on the cell's bus: targets in, feedback and health out, a liveliness token.

Keys (``hilmsg.keys.Keys``, prefix ``hil/<cell>``):

================================  ===========  ====================================
``robot/joint_targets``           subscribed   :class:`~hilmsg.robot.RobotJointTarget`
``robot/pose_targets``            subscribed   :class:`~hilmsg.robot.RobotPoseTarget` (pose mode)
``robot/feedback``                published    :class:`~hilmsg.robot.RobotFeedback`, 125 Hz
                                               streaming, 50 Hz holding (``driver.py``)
``health/robot``                  published    :class:`~hilmsg.health.DeviceHealth`, 2 Hz
``alive/<process>``               liveliness   held while the node runs
================================  ===========  ====================================

Zenoh's thread only hands each target's bytes over (``EgmDriver.submit_raw``:
a store and a wake-up); the endpoint thread decodes, checks and encodes it at
once, and only the newest counts.
Freshness is judged in-band by the driver (arrival time of each target), not by
the liveliness token alone (a hung loop keeps its token for the whole lease).
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading

from drivers.abb_egm.driver import EgmDriver, EgmDriverConfig
from drivers.abb_egm.pair import EgmPair
from hilmsg.bus import Bus
from hilmsg.health import DeviceHealth
from hilmsg.keys import Keys
from hilmsg.robot import RobotFeedback

log = logging.getLogger("hilgw.egm")


class EgmNode:
    """Owns an :class:`EgmDriver` wired to ``bus``; the caller owns (and closes) the bus."""

    def __init__(
        self,
        bus: Bus,
        config: EgmDriverConfig | None = None,
        keys: Keys | None = None,
        process: str = "egm",
        track: EgmDriverConfig | None = None,
    ) -> None:
        """``track``: the track's own EGM session (its own task and UdpUc device), kept in
        lockstep with the robot's (:class:`~drivers.abb_egm.pair.EgmPair`); None: one
        session (the track, if any, as the robot session's externalJoints)."""
        self.bus = bus
        self.keys = keys or Keys()
        self.process = process
        cfg = config or EgmDriverConfig()
        self._feedback_pub = bus.publisher(self.keys.robot_feedback, RobotFeedback)
        self._health_pub = bus.publisher(self.keys.health("robot"), DeviceHealth)
        # A Zenoh put drops rather than waits (congestion control DROP): safe on the endpoint
        # thread, after the reply, and one thread wake-up a cycle cheaper than a dispatcher.
        self.driver: EgmDriver | EgmPair
        if track is None:
            self.driver = EgmDriver(cfg, on_feedback=self._feedback_pub.put, feedback_inline=True)
        else:
            self.driver = EgmPair(
                cfg, track, on_feedback=self._feedback_pub.put, feedback_inline=True
            )
        key = self.keys.robot_joint_targets if cfg.mode == "joint" else self.keys.robot_pose_targets
        bus.subscribe_raw(key, self.driver.submit_raw)
        self._stop = threading.Event()
        self._health_thread: threading.Thread | None = None

    def start(self, activate: bool = True) -> None:
        self.driver.configure()
        if activate:
            self.driver.activate()
        self.bus.declare_alive(self.keys.alive(self.process))
        self._health_thread = threading.Thread(
            target=self._health_loop, name="egm-health", daemon=True
        )
        self._health_thread.start()

    def _health_loop(self) -> None:
        prio = self.driver.config.rt_priority - 2  # below the endpoint and the feedback thread
        if prio > 0:
            with contextlib.suppress(OSError, AttributeError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        period = self.driver.config.health_period_s
        while not self._stop.wait(period):
            try:
                self._health_pub.put(self.driver.health())
            except Exception:
                log.exception("EGM health publish failed")

    def close(self) -> None:
        """Ramp down, stop, publish a last health. Idempotent."""
        self._stop.set()
        if self._health_thread is not None:
            self._health_thread.join(2.0)
            self._health_thread = None
        self.driver.close()
        try:
            self._health_pub.put(self.driver.health())
        except Exception:
            log.debug("last health not published", exc_info=True)
