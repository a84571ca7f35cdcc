"""The platform's compiled physics and FK against their Python references; reading at cycle."""

import random
import socket
import time

import numpy as np
import pytest

from controller.stewart_kinematics import (
    StewartGeometry,
    forward_kinematics,
    leg_lengths,
    rotation_from_rpy,
)
from drivers.stewart.hsp import HspCodec
from drivers.stewart.protocol import CommandFrame
from hilmsg.stewart import StewartCommand, StewartState
from sim_backends.stewart import controller as controller_module
from sim_backends.stewart.controller import ControllerParams, StewartControllerCore
from sim_backends.stewart.emulator import EmulatorConfig, StewartEmulator
from sim_backends.stewart.fk import PlatformFk

STATES = (
    StewartState.ENGAGING,
    StewartState.ENGAGED,
    StewartState.HOLDING,
    StewartState.PARKING,
    StewartState.PARKED,
    StewartState.FAULT,
)


def _pair(rng: random.Random) -> tuple[StewartControllerCore, StewartControllerCore]:
    a, b = StewartControllerCore(ControllerParams()), StewartControllerCore(ControllerParams())
    lengths = [1.25 + 0.5 * rng.random() for _ in range(6)]
    speeds = [rng.uniform(-0.4, 0.4) for _ in range(6)]
    setpoints = [1.25 + 0.5 * rng.random() for _ in range(6)]
    state, braking = rng.choice(STATES), rng.random() < 0.4
    stuck = rng.choice([None, None, 2])
    for c in (a, b):
        c.legs.lengths_m[:] = lengths
        c.legs.speeds_mps[:] = speeds
        c.setpoints = list(setpoints)
        c.state, c.braking, c.stuck_leg = state, braking, stuck
    return a, b


@pytest.mark.parametrize("seed", range(40))
def test_the_compiled_physics_is_the_python_step_bit_for_bit(seed) -> None:
    rng = random.Random(seed)
    ref, fast = _pair(rng)
    n = rng.randint(1, 3000)
    for _ in range(n):
        ref._physics_step(ref.p.physics_dt_s)
    fast._physics(n)
    assert fast.legs.lengths_m == ref.legs.lengths_m
    assert fast.legs.speeds_mps == ref.legs.speeds_mps
    assert fast.legs.at_end_stop == ref.legs.at_end_stop
    assert fast.setpoints == ref.setpoints
    assert (fast.state, fast.braking) == (ref.state, ref.braking)


def test_a_settled_platform_is_not_integrated_again_until_something_changes(monkeypatch) -> None:
    calls = []
    kernel = controller_module.advance_legs
    monkeypatch.setattr(
        controller_module, "advance_legs", lambda *a: calls.append(a[0]) or kernel(*a)
    )
    core = StewartControllerCore(ControllerParams())
    t = 0
    for _ in range(500):  # parked, at rest: one integration finds the fixed point
        t += 4_000_000
        core.advance(t)
    assert len(calls) <= 2
    settled = len(calls)
    for _ in range(100):
        t += 4_000_000
        core.advance(t)
    assert len(calls) == settled  # nothing integrated while nothing changes
    before = (list(core.legs.lengths_m), core.state)
    # A command changes the setpoints: it moves again, as the Python step would.
    core._follow([x + 0.001 for x in core.legs.lengths_m])
    core.state = StewartState.ENGAGED
    ref = StewartControllerCore(ControllerParams())
    ref.legs.lengths_m[:], ref.setpoints, ref.state = before[0], list(core.setpoints), core.state
    t += 4_000_000
    core.advance(t)
    for _ in range(4):
        ref._physics_step(ref.p.physics_dt_s)
    assert len(calls) == settled + 1
    assert core.legs.lengths_m == ref.legs.lengths_m
    assert core.legs.lengths_m != before[0]


@pytest.mark.parametrize("seed", range(10))
def test_the_compiled_fk_solves_what_the_numpy_fk_solves(seed) -> None:
    rng = np.random.default_rng(seed)
    g = StewartGeometry.example_lab()
    fk = PlatformFk(g)
    p = g.neutral_p_PD + rng.uniform(-0.08, 0.08, 3)
    R = rotation_from_rpy(*rng.uniform(-0.12, 0.12, 3))
    lengths = leg_lengths(g, p, R)
    ok, residual = fk.solve(lengths, seeded=False)
    want = forward_kinematics(g, lengths)
    assert ok and want.converged and residual <= 1e-10
    assert fk.pose[:3] == pytest.approx(want.p_PD, abs=1e-9)
    assert fk.pose[3:].reshape(3, 3) == pytest.approx(want.R_PD, abs=1e-9)
    assert fk.pose[:3] == pytest.approx(p, abs=1e-9)
    # Warm-started from there, a nearby pose converges too.
    ok, _ = fk.solve(leg_lengths(g, p + 0.001, R), seeded=True)
    assert ok and fk.pose[:3] == pytest.approx(p + 0.001, abs=1e-9)


def test_truth_solves_the_pose_again_only_when_the_legs_moved() -> None:
    emu = StewartEmulator(EmulatorConfig())
    first = emu.truth()
    assert emu.truth().p_PD_m == first.p_PD_m and emu._fk_cache is not None
    emu._fk_cache = None  # a fresh solve of the same lengths: the same pose
    again = emu.truth()
    assert again.p_PD_m == pytest.approx(first.p_PD_m, abs=1e-12)
    flat = [x for row in first.R_PD for x in row]
    assert [x for row in again.R_PD for x in row] == pytest.approx(flat, abs=1e-12)


def test_read_at_cycle_takes_each_command_at_its_arrival() -> None:
    """Read once a feedback slot, a command still counts from when it came in: its receipt
    stamp is its arrival (not the next slot), and the truth asked for right after includes it."""
    emu = StewartEmulator(EmulatorConfig(feedback_rate_hz=50.0, read_at_cycle=True))
    emu.start()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    codec = HspCodec()
    try:
        lengths = tuple(emu.measured_lengths())
        sent = []
        for seq, word in enumerate((StewartCommand.HOLD, StewartCommand.ENGAGE)):
            sent.append(time.monotonic_ns())
            frame = CommandFrame(seq, sent[-1], word, lengths_m=lengths)
            sock.sendto(codec.encode_command(frame), emu.address)
            time.sleep(0.003)
        truth = emu.truth()  # within the 20 ms slot: read on demand
        assert truth.state in (StewartState.ENGAGING, StewartState.ENGAGED)
        log = emu.rx_log()
        assert [s for s, _, _ in log] == [0, 1]
        for (_, stamp, rx), t_send in zip(log, sent, strict=True):
            assert stamp == t_send // 1000 * 1000  # HSP stamps in µs
            assert 0 <= rx - t_send < 2_000_000  # arrival, not the slot 20 ms apart
    finally:
        sock.close()
        emu.stop()
    assert emu.error is None
