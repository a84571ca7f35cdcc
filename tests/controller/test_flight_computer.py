"""The flight computer's per-cycle interface: what it outputs before and after initialisation."""

import math

import pytest

from controller.flight_computer import FlightComputer, FlightComputerConfig
from controller.so3 import q_from_euler
from hilmsg.errors import ConfigError
from hilmsg.mission import DeckReport, Phase
from hilmsg.sensors import AttitudeSample, BaroSample, GpsFix, GpsFixType, ImuSample

G = 9.80665


def imu(t):
    ns = round(t * 1e9)
    return ImuSample(ns, ns, 0, (0.0, 0.0, G), (0.0, 0.0, 0.0))


def gps(t, p=(1.0, 2.0, 5.0)):
    ns = round(t * 1e9)
    return GpsFix(ns, ns, 0, GpsFixType.FIX_3D, p, (0.0, 0.0, 0.0), 1.5, 3.0, 12)


def heading(t, yaw=0.3):
    ns = round(t * 1e9)
    return AttitudeSample(ns, ns, 0, q_from_euler(0.0, 0.0, yaw), (0.0, 0.0, 0.0))


def test_before_initialisation_it_outputs_hover_idle_and_not_valid():
    fc = FlightComputer()
    out = fc.step(0.0, [imu(0.0)])
    assert not out.valid and out.phase is Phase.IDLE
    assert out.rotor_cmd == fc.hover_command
    assert out.u[0] == pytest.approx(36.0 * G)


def test_it_initialises_on_averaged_fixes_and_a_heading_then_searches():
    fc = FlightComputer(FlightComputerConfig(init_gps_fixes=3, yaw_rad=0.3))
    t = 0.0
    out = None
    for k in range(3):
        t = 0.2 * k
        out = fc.step(t, [imu(t)], [gps(t)], [], [], None, [heading(t)])
    assert out is not None and out.valid and out.phase is Phase.SEARCH
    assert out.nav.p_W == pytest.approx((1.0, 2.0, 5.0), abs=1e-6)
    assert out.nav.euler[2] == pytest.approx(0.3, abs=1e-6)
    assert [e.to_phase for e in out.events] == [Phase.SEARCH]
    assert out.events[0].reason


def test_without_a_heading_it_waits_when_one_is_required():
    fc = FlightComputer(FlightComputerConfig(init_gps_fixes=1))
    assert not fc.step(0.0, [imu(0.0)], [gps(0.0)]).valid
    fc2 = FlightComputer(FlightComputerConfig(init_gps_fixes=1, require_heading=False))
    assert fc2.step(0.0, [imu(0.0)], [gps(0.0)]).valid


def _hover_run(steps=500, report=None):
    fc = FlightComputer(FlightComputerConfig(init_gps_fixes=1))
    outs = []
    for k in range(steps):
        t = 0.004 * k
        g = [gps(t)] if k % 50 == 0 else []
        b = [BaroSample(round(t * 1e9), 0, 0, 101000.0, 5.0, 20.0)] if k % 5 == 0 else []
        h = [heading(t, 0.0)] if k % 25 == 0 else []
        outs.append(fc.step(t, [imu(t)], g, b, [], report if k == 1 else None, h))
    return outs


def test_same_inputs_same_outputs():
    a, b = _hover_run(), _hover_run()
    assert [o.rotor_cmd for o in a] == [o.rotor_cmd for o in b]


def test_hovering_on_its_sensors_it_commands_about_hover_and_stays_finite():
    outs = _hover_run(report=DeckReport(0, 0, (20.0, 0.0, 1.0), (0.0, 0.0, 0.0), 2.0, 0.3, 0.1))
    last = outs[-1]
    assert all(math.isfinite(w) for o in outs for w in o.rotor_cmd)
    assert last.phase is Phase.SEARCH
    assert last.u[0] == pytest.approx(36.0 * G, rel=0.3)


def test_an_abort_request_is_honoured_at_the_next_step():
    fc = FlightComputer(FlightComputerConfig(init_gps_fixes=1))
    fc.step(0.0, [imu(0.0)], [gps(0.0)], [], [], None, [heading(0.0)])
    fc.request_abort("operator")
    out = fc.step(0.004, [imu(0.004)])
    assert out.phase is Phase.ABORT
    assert "operator" in out.events[-1].reason


def test_config_rejects_nonsense():
    with pytest.raises(ConfigError, match="control_period_s"):
        FlightComputerConfig(control_period_s=1.0)


def test_a_fix_with_angles_and_distance_only_gives_the_same_position():
    from hilmsg.sensors import LandingTargetFix

    fc = FlightComputer()
    p_BD = (0.3, -0.2, -2.05)  # deck below, camera 5 cm under the centre of mass
    p_C = (0.2, -0.3, 2.0)  # the same point in camera axes (x = −y_B, y = −x_B, z = −z_B)
    fix = LandingTargetFix(
        0,
        0,
        0,
        0,
        math.atan2(p_C[0], p_C[2]),
        math.atan2(p_C[1], p_C[2]),
        math.dist((0, 0, 0), p_C),
        (0.0, 0.0, 0.0),
        False,
    )
    assert fc._fix_position(fix) == pytest.approx(p_BD, abs=1e-9)
    no_range = LandingTargetFix(0, 0, 0, 0, 0.1, 0.1, None, (0.0, 0.0, 0.0), False)
    assert fc._fix_position(no_range) is None  # angles alone give no fix
