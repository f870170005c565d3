"""A scenario's airspeed: not given (None), the airframe's cruise; given, kept for any airframe.

An airspeed given on purpose that happens to equal the first airframe's cruise is still given:
another airframe does not replace it with its own.
"""

from __future__ import annotations

import math

import pytest

from controllers.airframes import DEFAULT_AIRFRAME, load_airframe
from sitl.scenario import ScenarioError, SwarmScenario, scenario_from_mapping
from sitl.swarm import build_parser, config_from_args


def test_not_given_is_the_default_airframes_cruise():
    sc = SwarmScenario()
    assert sc.airframe == DEFAULT_AIRFRAME and sc.airspeed_is_the_airframes
    assert sc.airspeed_mps == load_airframe(DEFAULT_AIRFRAME).cruise_airspeed_mps == 25.0
    other = scenario_from_mapping({"airframe": "c172x"})
    assert (other.airspeed_mps, other.airspeed_is_the_airframes) == (30.0, True)


def test_an_airspeed_given_on_purpose_survives_another_airframe():
    given = SwarmScenario(airspeed_mps=25.0)  # the aerosonde's cruise, but said
    assert not given.airspeed_is_the_airframes
    moved = scenario_from_mapping({"airframe": "c172x"}, given)
    assert (moved.airframe, moved.airspeed_mps) == ("c172x", 25.0)
    both = scenario_from_mapping({"airframe": "c172x", "airspeed_mps": 28}, given)
    assert both.airspeed_mps == 28.0


def test_a_scenario_file_at_the_cruise_airspeed_keeps_it_under_another_airframe(tmp_path):
    parse = build_parser().parse_args
    f = tmp_path / "small.toml"
    f.write_text("airframe = 'aerosonde'\nairspeed_mps = 25.0\n")
    sc = config_from_args(parse(["--airframe", "c172x", "--scenario", str(f)])).scenario
    assert (sc.airframe, sc.airspeed_mps) == ("c172x", 25.0)
    sc = config_from_args(parse(["--airframe", "c172x"])).scenario
    assert (sc.airframe, sc.airspeed_mps) == ("c172x", 30.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -3.0, "fast"])
def test_a_bad_airspeed_is_refused_naming_the_key(bad):
    with pytest.raises(ScenarioError, match="airspeed_mps"):
        SwarmScenario(airspeed_mps=bad)


def test_a_scenario_file_without_an_airspeed_flies_the_airframe_flag_at_its_own_cruise(tmp_path):
    parse = build_parser().parse_args
    f = tmp_path / "seed.toml"
    f.write_text("seed = 2\n")
    sc = config_from_args(parse(["--airframe", "c172x", "--scenario", str(f)])).scenario
    assert (sc.airframe, sc.airspeed_mps, sc.seed) == ("c172x", 30.0, 2)
    f.write_text("seed = 2\nairframe = 'c172x'\n")
    sc = config_from_args(parse(["--airframe", "aerosonde", "--scenario", str(f)])).scenario
    assert (sc.airframe, sc.airspeed_mps) == ("aerosonde", 25.0)
    assert sc.airspeed_is_the_airframes
