"""PARAM_SET SIM_SEED: the driver passes a flight's noise seed to an emulated flight controller.

GIVEN the driver's session and a scripted flight controller (frames built with pymavlink),
WHEN a seed is requested, THEN a PARAM_SET goes out once a heartbeat names the flight
controller, is resent until the matching PARAM_VALUE, and a flight controller that never
answers (a real autopilot has no SIM_SEED) leaves the state "not acknowledged".
"""

from typing import Any

import pytest

from drivers.mavlink import codec
from drivers.mavlink.config import MavlinkConfig
from drivers.mavlink.framing import Framer, pack
from drivers.mavlink.session import MavlinkSession
from drivers.mavlink.wire import mavlink, new_mav

MS = 1_000_000


class Fc:
    """The flight controller's side: frames it sends, frames it receives (decoded)."""

    def __init__(self) -> None:
        self.mav = new_mav(1, mavlink.MAV_COMP_ID_AUTOPILOT1)
        self.framer = Framer(new_mav(1, 1), datagram=True)

    def heartbeat(self) -> bytes:
        return pack(
            self.mav,
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4, 3
            ),
        )

    def param_value(self, value: float, ptype: int = mavlink.MAV_PARAM_TYPE_INT32) -> bytes:
        return pack(
            self.mav,
            mavlink.MAVLink_param_value_message(b"SIM_SEED", value, ptype, 1, 0),
        )

    def received(self, frames: list[bytes]) -> list[Any]:
        out = []
        for f in frames:
            out.extend(self.framer.feed(f))
        return out


def param_sets(msgs: list[Any]) -> list[Any]:
    return [m for m in msgs if m.get_type() == "PARAM_SET"]


@pytest.mark.parametrize("seed", [0, 7, 2**24 + 1, 123_456_789, codec.SIM_SEED_MAX])
def test_the_seed_round_trips_bytewise(seed):
    assert codec.int32_from_param_value(codec.int32_param_value(seed)) == seed


def test_a_param_set_goes_out_after_a_heartbeat_and_stops_at_the_ack():
    s, fc = MavlinkSession(MavlinkConfig(), datagram=True), Fc()
    s.request_sim_seed(123_456_789)
    assert param_sets(fc.received(s.poll(0))) == []  # no flight controller named yet
    s.feed(fc.heartbeat(), 1 * MS)
    (ps,) = param_sets(fc.received(s.poll(2 * MS)))
    assert codec.param_id(ps) == "SIM_SEED"
    assert ps.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert (ps.target_system, ps.target_component) == (1, mavlink.MAV_COMP_ID_AUTOPILOT1)
    assert codec.int32_from_param_value(ps.param_value) == 123_456_789
    assert s.sim_seed_state == "pending"
    # Not answered within the retry period: sent again.
    assert param_sets(fc.received(s.poll(100 * MS))) == []
    assert len(param_sets(fc.received(s.poll(300 * MS)))) == 1
    # A PARAM_VALUE of another value (an old request's) does not acknowledge this one.
    s.feed(fc.param_value(codec.int32_param_value(5)), 301 * MS)
    assert s.sim_seed_state == "pending"
    s.feed(fc.param_value(codec.int32_param_value(123_456_789)), 302 * MS)
    assert s.sim_seed_state == "acknowledged" and s.sim_seed_acked == 123_456_789
    assert param_sets(fc.received(s.poll(2000 * MS))) == []


def test_a_flight_controller_without_sim_seed_is_tried_a_few_times_then_left_alone():
    s, fc = MavlinkSession(MavlinkConfig(), datagram=True), Fc()
    s.feed(fc.heartbeat(), 0)
    s.request_sim_seed(42)
    sent = 0
    for t in range(0, 3000, 10):
        sent += len(param_sets(fc.received(s.poll(t * MS))))
    assert sent == 4
    assert s.sim_seed_state == "not acknowledged"
    assert s.sim_seed_acked is None


def test_a_param_value_of_the_wrong_type_is_refused():
    s, fc = MavlinkSession(MavlinkConfig(), datagram=True), Fc()
    s.feed(fc.heartbeat(), 0)
    s.request_sim_seed(42)
    s.poll(1 * MS)
    s.feed(fc.param_value(42.0, mavlink.MAV_PARAM_TYPE_REAL32), 2 * MS)
    assert s.sim_seed_state == "pending"
    assert s.invalid == 1


@pytest.mark.parametrize("bad", [-1, codec.SIM_SEED_MAX + 1, 2**31])
def test_a_seed_out_of_range_is_refused(bad):
    s = MavlinkSession(MavlinkConfig(), datagram=True)
    with pytest.raises(ValueError, match="SIM_SEED"):
        s.request_sim_seed(bad)
    assert s.sim_seed_state == ""


def test_the_emulated_flight_controller_takes_the_seed_and_draws_the_flights_biases():
    from sim_backends.flight_controller.emulator import FcCore, FcEmulatorConfig
    from sim_backends.flight_controller.truth import scripted

    core = FcCore(FcEmulatorConfig(seed=0), scripted("hover"))
    want = FcCore(FcEmulatorConfig(seed=1234), scripted("hover"))  # built with the seed
    s = MavlinkSession(MavlinkConfig(), datagram=True)
    for frame in core.step(0):
        s.feed(frame, 0)  # its heartbeat names it
    s.request_sim_seed(1234)
    for t in range(1, 5):
        for out in s.poll(t * MS):
            for reply in core.handle(out, t * MS):
                s.feed(reply, t * MS)
    assert s.sim_seed_state == "acknowledged" and s.sim_seed_acked == 1234
    assert core.sensor_seed == 1234 and core.reseeds == 1
    assert core.imu.bias == want.imu.bias and core.baro.bias_m == want.baro.bias_m
