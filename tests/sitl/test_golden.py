"""Deterministic runs stay what they were: lockstep swarms (PX4 and ArduPilot, with faults and
weather), the unicycle baseline and the paper's two simulations, against fingerprints recorded
before the runners were restructured (tests/sitl/golden.py; the two 360 s acceptance runs are
checked the same way in test_acceptance.py). They fly the c172x, the airframe they were recorded
with."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from sitl import paper
from sitl.scenario import SwarmScenario
from sitl.swarm import RunConfig, run
from tests.sitl import golden


def _series(path) -> dict:
    with np.load(path / "series.npz") as z:
        return {k: z[k] for k in z.files}


def _check_run(name: str, sc: SwarmScenario, tmp_path, baseline: bool, figures: tuple) -> None:
    s = run(RunConfig(sc, tmp_path, quiet=True, plot=False, baseline=baseline))
    golden.check(name, golden.fingerprint(_series(tmp_path)), {k: s[k] for k in figures})


def test_short_px4_lockstep_run_is_unchanged(tmp_path):
    _check_run(
        "short", SwarmScenario(n=4, t_end_s=20.0, seed=3, airframe="c172x"), tmp_path, True,
        ("dist_centroid_start_m", "dist_centroid_final_m", "lambda_min_P_min_m2"),
    )  # fmt: skip


def test_ardupilot_lockstep_run_with_faults_and_weather_is_unchanged(tmp_path):
    sc = SwarmScenario(
        n=5, t_end_s=30.0, seed=4, autopilot="ardupilot", drop_rate=0.1, latency_ms=50.0,
        airframe="c172x",
        turbulence="light", wind_ned_mps=(2.0, 3.0, 0.0),
    )  # fmt: skip
    _check_run(
        "ardupilot_faults", sc, tmp_path, False, ("dist_centroid_final_m", "lambda_min_P_min_m2")
    )


def test_unicycle_baseline_is_unchanged(tmp_path):
    _check_run(
        "unicycle", SwarmScenario(n=10, model="unicycle", airframe="c172x"), tmp_path, True,
        ("t_reach_s", "dist_centroid_mean_last60_m"),
    )  # fmt: skip


def test_paper_simulations_are_unchanged(tmp_path):
    for scenario in ("thm", "ss"):
        out = tmp_path / f"{scenario}.json"
        assert paper.main([scenario, "--json", str(out)]) == 0
        doc = json.loads(out.read_text())
        golden.check(
            f"paper_{scenario}",
            golden.json_fingerprint(doc, ignore=("initial",)),
            {k: doc[k] for k in ("k2", "D0_m", "lambda_min_P0_m2")},
        )


def test_a_changed_run_fails_the_check(tmp_path):
    """The check can fail: another seed's run does not match the recorded one."""
    sc = dataclasses.replace(SwarmScenario(n=4, t_end_s=20.0, seed=3), seed=5)
    s = run(RunConfig(sc, tmp_path, quiet=True, plot=False, baseline=False))
    prints = golden.fingerprint(_series(tmp_path))
    try:
        golden.check("short", prints, {k: s[k] for k in ("dist_centroid_start_m",
                     "dist_centroid_final_m", "lambda_min_P_min_m2")})  # fmt: skip
    except AssertionError:
        return
    raise AssertionError("a run of another seed passed the golden check")
