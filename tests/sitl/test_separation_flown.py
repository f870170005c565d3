"""The shipped head-on scenario flown through JSBSim and MAVLink (slow tier): without the
separation term the two aircraft meet (the conflict is real), with it they pass at least the
separation minimum apart; the series' closest distance is the summary's."""

from __future__ import annotations

import dataclasses
from importlib import resources

import numpy as np
import pytest

from sitl.scenario import load_scenario
from sitl.swarm import RunConfig, run

HEAD_ON = resources.files("sitl") / "data" / "scenario_head_on.toml"
PASS_S = 60.0  # they meet about 30 s in


def _fly(tmp_path_factory, separation_m: float | None) -> tuple[dict, dict]:
    sc = dataclasses.replace(load_scenario(HEAD_ON), t_end_s=PASS_S)
    if separation_m is not None:
        sc = dataclasses.replace(sc, separation_m=separation_m)
    out = tmp_path_factory.mktemp("head_on")
    summary = run(RunConfig(sc, out, quiet=True, plot=False, baseline=False))
    series = dict(np.load(out / "series.npz"))
    return summary, series


@pytest.fixture(scope="module")
def without_term(tmp_path_factory):
    return _fly(tmp_path_factory, 0.0)


@pytest.fixture(scope="module")
def with_term(tmp_path_factory):
    return _fly(tmp_path_factory, None)


def test_head_on_without_the_separation_term_is_a_collision(without_term):
    s, series = without_term
    assert s["separation_m"] == 0.0 and s["separation_reference_m"] == 30.0
    assert s["closest_approach_m"] < 5.0, s["closest_approach_m"]
    assert s["closest_pair"] == [1, 2] and 25.0 < s["closest_approach_t_s"] < 35.0
    assert s["below_separation_fraction"] > 0.0
    d = series["closest_distance_m"]
    assert np.nanmin(d) == pytest.approx(s["closest_approach_m"])


def test_head_on_with_the_separation_term_passes_the_minimum_apart(with_term):
    s, series = with_term
    assert s["separation_m"] == 30.0
    assert s["closest_approach_m"] >= 30.0, s["closest_approach_m"]
    assert s["below_separation_fraction"] == 0.0
    assert s["crashed"] == [] and s["complete"]
    assert np.nanmin(series["closest_distance_m"]) == pytest.approx(s["closest_approach_m"])


def test_the_printed_summary_says_how_close_they_came(with_term, without_term, capsys):
    from sitl.summary import print_summary

    for (s, _), term in ((with_term, "the separation term keeps 30 m"),
                         (without_term, "the separation term off")):  # fmt: skip
        print_summary(s, "out")
        text = capsys.readouterr().out
        assert (
            f"closest approach between two aircraft: {s['closest_approach_m']:.1f} m (aircraft 1 "
            f"and 2 at t = {s['closest_approach_t_s']:.1f} s); closer than 30 m"
        ) in text, text
        assert term in text and "the dispersion term's floor 50 m^2" in text
