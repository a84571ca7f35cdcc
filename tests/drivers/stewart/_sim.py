"""Simulated-time harness: the driver core and the controller core joined by a fake link.

No sockets, no threads, no wall clock: every datagram goes through the real
codec, with a fixed latency and optional loss/corruption decided by a seeded RNG.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field

from drivers.stewart.driver import DriverConfig, DriverMode, StewartDriverCore
from drivers.stewart.protocol import WireMode, make_codec
from drivers.stewart.safety import SafetyParams, StreamAudit, StreamLimits, as_joints6
from hilmsg.stewart import StewartCommand, StewartFeedback, StewartLegTarget
from sim_backends.stewart.controller import ControllerParams, StewartControllerCore

MS = 1_000_000


@dataclass
class Link:
    latency_ns: int = 300_000
    command_loss: float = 0.0
    feedback_loss: float = 0.0
    feedback_corrupt: float = 0.0
    command_corrupt: float = 0.0
    cut: bool = False  # nothing passes either way


@dataclass
class SimCell:
    cfg: DriverConfig = field(
        default_factory=lambda: DriverConfig(
            safety=SafetyParams(ramp_speed_mps=0.25, ramp_accel_mps2=2.0)
        )
    )
    ctrl: ControllerParams | None = None
    link: Link = field(default_factory=Link)
    seed: int = 3

    def __post_init__(self) -> None:
        self.driver = StewartDriverCore(self.cfg, make_codec("hsp1", self.cfg.mode))
        params = self.ctrl or ControllerParams(audit_period_s=self.cfg.period_s)
        self.controller = StewartControllerCore(params)
        self.t_ns = 10**9
        self.rng = random.Random(self.seed)
        self.period_ns = round(self.cfg.period_s * 1e9)
        self.fb_period_ns = 4 * MS
        self._next_fb = self.t_ns + self.fb_period_ns // 2
        self._inflight: list[tuple[int, str, bytes]] = []
        self.published: list[StewartFeedback] = []
        self.sent_audit = StreamAudit(StreamLimits.of(self.cfg.safety.geometry, self.cfg.period_s))
        self._tseq = 0
        self.target_fn: Callable[[float], StewartLegTarget | None] = lambda _t: None

    @property
    def t_s(self) -> float:
        return self.t_ns * 1e-9

    def target(
        self,
        lengths: tuple[float, ...],
        speeds: tuple[float, ...] = (0.0,) * 6,
        command: StewartCommand = StewartCommand.ENGAGE,
    ) -> StewartLegTarget:
        self._tseq += 1
        return StewartLegTarget(self.t_ns, self._tseq, tuple(lengths), tuple(speeds), command)  # type: ignore[arg-type]

    def _corrupt(self, data: bytes) -> bytes:
        raw = bytearray(data)
        raw[self.rng.randrange(len(raw))] ^= 1 << self.rng.randrange(8)
        return bytes(raw)

    def step(self) -> None:
        """One driver period: target → cycle → link → controller → feedback → driver."""
        self.t_ns += self.period_ns
        t = self.target_fn(self.t_s)
        if t is not None:
            self.driver.on_target(t, self.t_ns)
        data = self.driver.cycle(self.t_ns)
        self.driver.mark_sent(self.t_ns)
        from drivers.stewart.hsp import decode_command

        cmd = decode_command(data)
        lengths = cmd.lengths_m
        if lengths is not None:
            assert self.sent_audit.add(cmd.seq, cmd.command, lengths) == [], (
                self.sent_audit.last_violation
            )
        lk = self.link
        if not lk.cut and self.rng.random() >= lk.command_loss:
            if self.rng.random() < lk.command_corrupt:
                data = self._corrupt(data)
            self._inflight.append((self.t_ns + lk.latency_ns, "cmd", data))
        # The controller emits feedback at its own rate.
        end = self.t_ns + self.period_ns
        while self._next_fb < end:
            self._deliver_until(self._next_fb)
            if self.controller.has_peer:
                fb = self.controller.feedback(self._next_fb)
                if not lk.cut and self.rng.random() >= lk.feedback_loss:
                    if self.rng.random() < lk.feedback_corrupt:
                        fb = self._corrupt(fb)
                    self._inflight.append((self._next_fb + lk.latency_ns, "fb", fb))
            self._next_fb += self.fb_period_ns
        self._deliver_until(end - 1)

    def _deliver_until(self, t_ns: int) -> None:
        self._inflight.sort(key=lambda x: x[0])
        while self._inflight and self._inflight[0][0] <= t_ns:
            at, kind, data = self._inflight.pop(0)
            if kind == "cmd":
                self.controller.on_datagram(data, at)
            else:
                msg = self.driver.on_datagram(data, at)
                if msg is not None:
                    self.published.append(msg)

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / self.cfg.period_s)):
            self.step()

    def run_until(self, cond: Callable[[], bool], timeout_s: float) -> float:
        """Step until ``cond()``; returns the simulated time it took."""
        start = self.t_s
        while not cond():
            if self.t_s - start > timeout_s:
                raise AssertionError(
                    f"not reached in {timeout_s} s simulated: driver {self.driver.mode.name} "
                    f"({self.driver.reason}), controller {self.controller.state.name}"
                )
            self.step()
        return self.t_s - start

    @property
    def neutral(self) -> tuple[float, ...]:
        return as_joints6(self.cfg.safety.geometry.neutral_lengths_m)

    def sine_targets(self, amplitude_m: float = 0.03, freq_hz: float = 0.4) -> None:
        w = 2 * math.pi * freq_hz
        base = self.neutral

        def fn(t: float) -> StewartLegTarget:
            lengths = tuple(
                n + amplitude_m * math.sin(w * t) * (-1) ** i for i, n in enumerate(base)
            )
            speeds = tuple(amplitude_m * w * math.cos(w * t) * (-1) ** i for i in range(6))
            return self.target(lengths, speeds)

        self.target_fn = fn

    def violations(self) -> int:
        return self.driver.audit.violations + self.controller.audit.violations


__all__ = ["MS", "DriverMode", "Link", "SimCell", "WireMode"]
