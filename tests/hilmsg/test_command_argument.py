"""The SELECT_SCENARIO argument: overrides and the realisation's seed, one JSON object."""

import pytest

from hilmsg.command import SEED_MAX, parse_select_argument, select_argument
from hilmsg.errors import ConfigError


def test_overrides_and_seed_round_trip_and_seed_zero_is_left_out():
    assert parse_select_argument(select_argument({"duration_s": 30}, 5)) == ({"duration_s": 30}, 5)
    assert select_argument({"duration_s": 30}) == '{"duration_s": 30}'
    assert parse_select_argument("") == ({}, 0)
    assert parse_select_argument(select_argument({}, SEED_MAX)) == ({}, SEED_MAX)


@pytest.mark.parametrize(
    ("argument", "fragment"),
    [
        ("[1]", "JSON object"),
        ('{"seed": -1}', "seed must be an integer"),
        ('{"seed": 1.5}', "seed must be an integer"),
        ('{"seed": true}', "seed must be an integer"),
        (f'{{"seed": {SEED_MAX + 1}}}', "seed must be an integer"),
    ],
)
def test_a_bad_argument_is_refused_with_the_reason(argument, fragment):
    with pytest.raises(ConfigError, match=fragment):
        parse_select_argument(argument)


def test_the_seed_is_not_an_override():
    with pytest.raises(ValueError, match="not an override"):
        select_argument({"seed": 1})
    with pytest.raises(ValueError, match="outside"):
        select_argument({}, -1)
