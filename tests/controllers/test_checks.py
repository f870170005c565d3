"""controllers/checks.py: one wording for the refusals the three configurations share, and the
configurations refusing alike through it."""

from __future__ import annotations

import math

import pytest

from bridge.config import BridgeConfig, BridgeConfigError
from controllers import checks
from sitl.description import VehicleDescription, VehicleDescriptionError
from sitl.scenario import ScenarioError, SwarmScenario


@pytest.mark.parametrize("good", [1e-9, 3, 25.0])
def test_positive_takes_a_finite_number_above_zero(good):
    assert checks.positive(good) is None


@pytest.mark.parametrize(
    "bad, got", [(0.0, "0"), (-3, "-3"), (math.nan, "nan"), (math.inf, "inf"), (True, "True"),
                 ("fast", "'fast'")],
)  # fmt: skip
def test_positive_says_what_it_got(bad, got):
    assert checks.positive(bad) == f"must be positive, got {got}"


def test_an_interval_is_closed_unless_its_low_end_is_open():
    assert checks.in_interval(20.0, 20.0, 100.0, "Hz") is None
    assert checks.in_interval(100, 20.0, 100.0, "Hz") is None
    assert checks.in_interval(19.5, 20.0, 100.0, "Hz") == "must be in [20, 100] Hz, got 19.5"
    assert checks.in_interval(math.nan, 20.0, 100.0) == "must be in [20, 100], got nan"
    assert checks.in_interval(0.0, 0.0, 1000.0, open_low=True) == "must be in (0, 1000], got 0"
    assert checks.in_interval(1e-3, 0.0, 1000.0, open_low=True) is None


def test_choices_are_listed_when_refused():
    assert checks.one_of("px4", ("px4", "ardupilot")) is None
    assert checks.one_of("inav", ("px4", "ardupilot")) == (
        "must be one of px4, ardupilot, got 'inav'"
    )
    assert checks.either("hold", ("drop", "release-all")) == (
        "must be drop or release-all, got 'hold'"
    )


def test_the_three_configurations_refuse_a_speedup_or_an_airspeed_alike():
    with pytest.raises(ScenarioError, match=r"speedup.*must be in \(0, 1000\], got 0"):
        SwarmScenario(speedup=0.0)
    with pytest.raises(VehicleDescriptionError, match=r"--speedup must be in \(0, 1000\], got 0"):
        VehicleDescription(speedup=0.0).validate()
    with pytest.raises(ScenarioError, match="airspeed_mps.*must be positive, got -3"):
        SwarmScenario(airspeed_mps=-3.0)
    with pytest.raises(VehicleDescriptionError, match="--airspeed-mps must be positive, got -3"):
        VehicleDescription(airspeed_mps=-3.0).validate()
    with pytest.raises(BridgeConfigError, match="--wait-s must be positive, got -3"):
        BridgeConfig(
            connect=("udpin:127.0.0.1:14550",), source_ned_m=(0, 0, 0), wait_s=-3.0
        ).validate()
    with pytest.raises(ScenarioError, match="on_takeover.*must be drop or release-all"):
        SwarmScenario(on_takeover="hold")
    with pytest.raises(BridgeConfigError, match="--on-takeover must be drop or release-all"):
        BridgeConfig(connect=("udpin:127.0.0.1:14550",), source_ned_m=(0, 0, 0),
                     on_takeover="hold").validate()  # fmt: skip
