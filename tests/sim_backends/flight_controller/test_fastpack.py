"""The emulator's MAVLink packer writes pymavlink's frames, byte for byte."""

import random

import pytest

from drivers.mavlink import codec
from drivers.mavlink.framing import pack as reference_pack
from drivers.mavlink.wire import mavlink, new_mav
from sim_backends.flight_controller import fastpack


def _messages(rng: random.Random):
    u = rng.uniform
    v3 = (u(-20, 20), u(-20, 20), u(-20, 20))
    q = (u(-1, 1), u(-1, 1), u(-1, 1), u(-1, 1))
    frame = codec.FrameContext()
    yield codec.highres_imu_msg(rng.randrange(2**63), v3, v3, u(9e4, 1.1e5), u(-10, 60))
    yield codec.highres_imu_msg(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)  # trailing zeros
    yield codec.scaled_imu_msg(rng.randrange(2**32), v3, v3)
    yield codec.attitude_quaternion_msg(rng.randrange(2**32), q, v3)
    yield codec.attitude_msg(rng.randrange(2**32), q, v3)
    yield codec.scaled_pressure_msg(rng.randrange(2**32), u(9e4, 1.1e5), u(-10, 60))
    yield codec.global_position_int_msg(frame, rng.randrange(2**32), v3, v3, u(-3, 3))
    yield codec.landing_target_msg(
        rng.randrange(2**63), 0, u(-1, 1), u(-1, 1), u(0, 9), 0.1, 0.1, v3, q
    )
    yield mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3)
    yield mavlink.MAVLink_timesync_message(rng.randrange(2**62), rng.randrange(2**62))
    yield mavlink.MAVLink_statustext_message(6, b"hello")  # characters: pymavlink packs it


def test_frames_and_sequence_numbers_are_pymavlinks() -> None:
    rng = random.Random(11)
    ours, theirs = new_mav(1, 1), new_mav(1, 1)
    for _ in range(200):  # through several wraps of the sequence number
        for msg in _messages(rng):
            assert fastpack.pack(ours, msg) == reference_pack(theirs, msg)
            assert ours.seq == theirs.seq


def test_a_signing_link_is_left_to_pymavlink(monkeypatch) -> None:
    mav = new_mav(1, 1)
    called = []
    monkeypatch.setattr(fastpack.framing, "pack", lambda m, msg: called.append(msg) or b"x")
    mav.signing.sign_outgoing = True
    msg = mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3)
    assert fastpack.pack(mav, msg) == b"x" and called == [msg]


@pytest.mark.parametrize("seed", [0, 1])
def test_the_emulators_bytes_are_unchanged_by_the_packer(seed, monkeypatch) -> None:
    """The same emulator run, once with pymavlink's packer: the same bytes."""
    from sim_backends.flight_controller import emulator
    from sim_backends.flight_controller.emulator import FcCore, FcEmulatorConfig
    from sim_backends.flight_controller.truth import scripted

    def run() -> list[bytes]:
        core = FcCore(FcEmulatorConfig(seed=seed), scripted("figure8"))
        return [f for k in range(1, 400) for f in core.step(k * 2_500_000)]

    fast = run()
    monkeypatch.setattr(emulator, "pack", reference_pack)
    assert run() == fast
