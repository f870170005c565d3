"""Explicit start states (scenario key `starts`), the shipped conflict scenarios, and the
separation keys and flags reaching the coordinator: each refusal names the key and the
aircraft; no JSBSim."""

from __future__ import annotations

import dataclasses
import math
from importlib import resources

import numpy as np
import pytest

from controllers.airframes import load_airframe
from sitl import swarm
from sitl.baseline import simulate_unicycles
from sitl.scenario import (
    ScenarioError,
    SwarmScenario,
    load_scenario,
    scenario_from_mapping,
)
from sitl.summary import separation_figures
from sitl.wiring import coordinator_for, limits_for

HEAD_ON = [[0.0, -750.0, 300.0, 90.0], [0.0, 750.0, 300.0, -90.0]]


def _refused(values: dict) -> str:
    with pytest.raises(ScenarioError) as info:
        scenario_from_mapping(values)
    return str(info.value)


def test_starts_set_each_aircrafts_position_and_heading():
    starts = [[10.0, -20.0, 310.0, 45.0], [200.0, 0.0, 280.0, -170.0],
              [0.0, 300.0, 260.0, 0.0], [-150.0, -150.0, 330.0, 359.0]]  # fmt: skip
    sc = scenario_from_mapping(dict(starts=starts))
    assert sc.n == 4  # n follows the starts when not given
    np.testing.assert_array_equal(
        sc.start_positions_ned_m(), [[10, -20, -310], [200, 0, -280], [0, 300, -260],
                                     [-150, -150, -330]]
    )  # fmt: skip
    vs = sc.vehicles()
    assert [(v.north_m, v.east_m, v.alt_m, v.heading_deg) for v in vs] == [tuple(s) for s in starts]
    # the ideal unicycles start on the same headings
    rec = simulate_unicycles(dataclasses.replace(sc, t_end_s=1.0), limits_for(sc))
    x_body = rec["R_ned_frd"][0, :, :, 0]
    heading = np.degrees(np.arctan2(x_body[:, 1], x_body[:, 0]))
    np.testing.assert_allclose(np.mod(heading, 360.0), np.mod([45, -170, 0, 359], 360.0))


def test_without_starts_the_positions_are_drawn_and_share_heading_deg():
    sc = SwarmScenario(heading_deg=30.0)
    assert sc.starts is None
    assert {v.heading_deg for v in sc.vehicles()} == {30.0}
    np.testing.assert_array_equal(sc.start_headings_deg(), np.full(10, 30.0))


@pytest.mark.parametrize(
    "values, words",
    [
        (dict(starts=5), "needs a list of [north_m, east_m, height_m, heading_deg]"),
        (dict(starts=[[0, 0, 300, 0]] * 3, n=4), "one start per aircraft (n = 4), got 3"),
        (dict(starts=[[0, 0, 300], [0, 100, 300, 0]]), "aircraft 1: needs [north_m"),
        (dict(starts=[[0, 0, 300, 0], [0, 100, "x", 0]]), "aircraft 2: needs four finite"),
        (dict(starts=[[0, 0, 300, 0], [0, 100, math.inf, 0]]), "aircraft 2: needs four finite"),
        (dict(starts=[[0, 0, 300, 0], [0, math.nan, 300, 0]]), "aircraft 2: needs four finite"),
        (dict(starts=[[0, 0, 300, True], [0, 100, 300, 0]]), "aircraft 1: needs four finite"),
        (dict(starts=[[0, 2e5, 300, 0], [0, 100, 300, 0]]), "aircraft 1: north and east"),
        (dict(starts=[[0, 0, 300, 0], [0, 100, 40, 0]]), "aircraft 2: height_m must be more"),
        (dict(starts=[[0, 0, 300, 0], [0, 100, 300, 361]]), "aircraft 2: heading_deg must be"),
        (dict(starts=[[0, 0, 300, 0], [0, 30, 310, 0]]), "aircraft 1 and 2 start 31.6 m apart"),
    ],
)
def test_each_bad_start_is_refused_naming_the_key_and_the_aircraft(values, words):
    text = _refused(values)
    assert text.startswith("scenario key 'starts': "), text
    assert words in text, text


def test_starts_closer_than_min_separation_are_refused_only_below_it():
    close = [[0.0, 0.0, 300.0, 0.0], [0.0, 45.0, 300.0, 0.0]]
    scenario_from_mapping(dict(starts=close))  # 45 m apart, min_separation_m 40
    text = _refused(dict(starts=close, min_separation_m=50.0))
    assert "aircraft 1 and 2 start 45 m apart, closer than min_separation_m (50 m)" in text


def test_a_start_below_the_height_floor_is_refused_by_min_height_m():
    low = [[0.0, 0.0, 300.0, 0.0], [0.0, 100.0, 120.0, 0.0]]
    text = _refused(dict(starts=low))
    assert "min_height_m" in text and "(120 m)" in text
    assert scenario_from_mapping(dict(starts=low, min_height_m=100.0)).n == 2


def test_two_or_three_aircraft_fly_only_from_explicit_starts():
    assert "must be at least 4" in _refused(dict(n=3))
    assert "only with explicit starts" in _refused(dict(n=2))
    assert scenario_from_mapping(dict(starts=HEAD_ON)).n == 2
    assert "must be at least 4" in _refused(dict(starts=HEAD_ON[:1]))
    # the ideal unicycles fly the paper's law alone, which two aircraft cannot
    assert "model 'jsbsim'" in _refused(dict(starts=HEAD_ON, model="unicycle"))


def test_shipped_conflict_scenarios_load_and_say_what_they_set_up():
    data = resources.files("sitl") / "data"
    head_on = load_scenario(data / "scenario_head_on.toml")
    assert head_on.n == 2 and head_on.separation_m == 30.0
    p = head_on.start_positions_ned_m()
    assert p[0, 2] == p[1, 2]  # one height
    h = np.radians(head_on.start_headings_deg())
    # each heads at the other: opposite headings, the other ahead (east) of the first
    assert np.cos(h[0] - h[1]) == pytest.approx(-1.0)
    assert np.dot([np.cos(h[0]), np.sin(h[0])], (p[1] - p[0])[:2]) > 1000.0
    dense = load_scenario(data / "scenario_dense_20.toml")
    assert dense.n == 20 and dense.min_separation_m == 32.0
    q = dense.start_positions_ned_m()
    assert np.max(np.abs(q[:, :2])) <= 120.0
    d = np.linalg.norm(q[:, None] - q[None], axis=-1)[np.triu_indices(20, 1)]
    assert d.min() >= 32.0


def _config(argv: list[str]):
    args = swarm.build_parser().parse_args(["--no-plot", "--quiet", *argv])
    return swarm.config_from_args(args)


def test_separation_flags_reach_the_coordinator_config_and_the_summary():
    sc = _config([]).scenario
    cfg = coordinator_for(sc, limits_for(sc)).config
    assert sc.separation_m == load_airframe("aerosonde").guidance.separation_m == 30.0
    assert cfg.separation_m == 30.0 and cfg.dispersion_floor_m2 == sc.dispersion_floor_m2 > 0
    sc = _config(["--separation-m", "45", "--dispersion-floor-m2", "120"]).scenario
    cfg = coordinator_for(sc, limits_for(sc)).config
    assert (cfg.separation_m, cfg.dispersion_floor_m2) == (45.0, 120.0)
    sc = _config(["--separation-m", "0", "--dispersion-floor-m2", "0"]).scenario
    cfg = coordinator_for(sc, limits_for(sc)).config
    assert (cfg.separation_m, cfg.dispersion_floor_m2) == (0.0, 0.0)
    t = np.array([0.0, 0.125])
    series = dict(t_s=t, pos_ned_m=np.zeros((2, 2, 3)) + [[[0, 0, -300]], [[0, 50, -300]]],
                  live=np.ones((2, 2), bool))  # fmt: skip
    fig = separation_figures(sc, series)
    assert (fig["separation_m"], fig["dispersion_floor_m2"]) == (0.0, 0.0)


def test_another_airframe_takes_its_own_separation_unless_one_is_given():
    sc = _config(["--airframe", "c172x"]).scenario
    assert sc.separation_is_the_airframes
    assert sc.separation_m == load_airframe("c172x").guidance.separation_m
    sc = _config(["--airframe", "c172x", "--separation-m", "60"]).scenario
    assert sc.separation_m == 60.0 and not sc.separation_is_the_airframes


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--separation-m", "-1"], "--separation-m -1: must be in [0, 1000] m"),
        (["--separation-m", "nan"], "--separation-m nan: must be"),
        (["--dispersion-floor-m2", "-5"], "--dispersion-floor-m2 -5: must be in [0, 1e+06] m^2"),
    ],
)
def test_bad_separation_flags_are_refused_naming_the_flag(argv, words):
    with pytest.raises(ScenarioError) as info:
        _config(argv)
    assert str(info.value).startswith(words), str(info.value)
