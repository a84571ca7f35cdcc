"""Scenario files: built-ins load, the paper's give the golden runs, bad files are refused."""

import math

import pytest

from controller.scenario import BUILTIN
from controller.scenario_spec import (
    builtin_names,
    builtin_scenarios,
    flight_scenario,
    load_file,
    load_scenario,
    parse_scenario,
    realize,
    with_overrides,
)
from hilmsg.errors import ConfigError

REQUIRED = {"paper", "paper-moving", "calm", "ss3", "ss4", "ss5", "deck-5mps"}


def test_the_required_builtins_exist_with_one_line_descriptions():
    specs = builtin_scenarios()
    assert set(specs) >= REQUIRED
    for s in specs.values():
        assert s.description and "\n" not in s.description


@pytest.mark.parametrize("name", ["paper", "paper-moving"])
def test_the_paper_files_resolve_to_the_golden_flight_scenarios(name):
    assert flight_scenario(load_scenario(name)) == BUILTIN[name]


def test_sea_states_have_dropout_bursts_up_to_2_s():
    for name in ("ss3", "ss4", "ss5"):
        cam = load_scenario(name).sensors.camera
        assert cam.burst_rate_per_min > 0 and cam.burst_max_s == 2.0


def test_deck_5mps_translates_at_5_mps():
    v = load_scenario("deck-5mps").deck.velocity_W_mps
    assert math.hypot(*v) == pytest.approx(5.0)


def test_a_user_file_loads_and_a_seed_realises_it_reproducibly(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text(
        'name = "mine"\ndescription = "a test"\n[start]\np_W_m = [0, -10, 5]\n'
        "[deck]\np0_W_m = [0, 0, 1]\n[deck.sea]\nsea_state = 4\n"
        "[sensors.gps]\noutages = [[5.0, 10.0]]\n[mission]\ntrack_height_m = 2.5\n"
    )
    spec = load_scenario(str(f))
    assert spec.sensors.gps.outages == ((5.0, 10.0),)
    assert spec.mission.track_height_m == 2.5
    assert realize(spec, 3).deck == realize(spec, 3).deck
    assert realize(spec, 3).deck != realize(spec, 4).deck


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('name = "x"\n[start]\np_W_m = [0, 0, 1]\n', "deck"),
        ('name = "x"\nbogus = 1\n[start]\np_W_m = [0,0,1]\n[deck]\np0_W_m = [0,0,0]\n', "bogus"),
        (
            'name = "x"\n[start]\np_W_m = [0,0,1]\n[deck]\np0_W_m = [0,0,0]\n'
            "[sensors.imu]\nrate_hz = 5\n",
            "rate_hz",
        ),
        (
            'name = "x"\n[start]\np_W_m = [0,0,1]\n[deck]\np0_W_m = [0,0,0]\n[mission]\nfoo = 1\n',
            "foo",
        ),
        ("name = ", "not valid TOML"),
    ],
)
def test_bad_files_are_refused_with_the_reason(tmp_path, text, match):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_file(f)


def test_unknown_names_say_what_is_known():
    with pytest.raises(ConfigError, match="calm"):
        load_scenario("no-such-scenario")


def test_overrides_are_validated():
    spec = with_overrides(load_scenario("calm"), {"deck.velocity_W_mps": [1.0, 0.0, 0.0]})
    assert spec.deck.velocity_W_mps == (1.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="no such"):
        with_overrides(spec, {"deck.nothing": 1})
    with pytest.raises(ConfigError, match="duration_s"):
        with_overrides(spec, {"duration_s": -1})


def test_auto_heave_band_tunes_the_bank_to_the_sea():
    r = realize(load_scenario("ss4"), 0)
    lo, hi = r.deck_estimator.heave_band_rad_s
    assert 0.5 < lo < 2.26 < hi < 10.0  # the peak, 2π/8.8·√10 = 2.26 rad/s, inside
    assert r.deck_estimator.heave_sigma_m == pytest.approx(1.88 / 4 / 10, rel=0.05)
    assert realize(load_scenario("calm"), 0).deck_estimator.heave_band_rad_s == (0.0, 0.0)


def test_builtin_names_match_their_files():
    assert sorted(builtin_names()) == sorted(builtin_scenarios())
    assert parse_scenario(load_scenario("ss4").model_dump()).name == "ss4"
