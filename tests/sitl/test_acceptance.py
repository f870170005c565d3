"""The two full lockstep runs the project promises (360 simulated s each, about 40 s of wall time
each): the default swarm, and the same swarm through lossy, late links, three lost aircraft,
8 m/s of cross wind and moderate turbulence. Deterministic, so the bars are exact."""

from __future__ import annotations

import dataclasses

import numpy as np

from sitl.scenario import SwarmScenario
from sitl.swarm import RunConfig, run
from tests.sitl import golden


def _check_unchanged(name: str, s: dict, out, figures: tuple) -> None:
    """The run is the one recorded before the runners were restructured (tests/sitl/golden.py)."""
    with np.load(out / "series.npz") as z:
        prints = golden.fingerprint({k: z[k] for k in z.files})
    golden.check(name, prints, {k: s[k] for k in figures})


def _check_seeking(s: dict) -> None:
    reach = s["reach_radius_m"]
    assert s["t_reach_s"] is not None and s["t_reach_s"] <= 0.8 * s["t_end_s"], s["t_reach_s"]
    assert s["dist_centroid_mean_last60_m"] <= 3.0 * reach, s["dist_centroid_mean_last60_m"]
    assert s["lambda_min_P_min_m2"] > 0.0
    assert s["crashed"] == []


def test_default_swarm_reaches_and_orbits_the_source(tmp_path):
    s = run(RunConfig(SwarmScenario(), tmp_path, quiet=True, plot=False))
    _check_seeking(s)
    assert s["n"] == 10 and s["lost"] == [] and s["failsafes"] == 0
    assert s["delta_within_fraction"] >= 0.9
    assert s["t_reach_s"] <= 1.3 * s["t_reach_unicycle_s"]
    _check_unchanged(
        "default", s, tmp_path, ("t_reach_s", "dist_centroid_mean_last60_m", "t_reach_unicycle_s")
    )


def test_swarm_keeps_seeking_through_faults_and_weather(tmp_path):
    sc = dataclasses.replace(
        SwarmScenario(),
        drop_rate=0.2,
        latency_ms=100.0,
        kills=("3@60", "7@60", "9@60"),
        wind_ned_mps=(0.0, 8.0, 0.0),
        turbulence="moderate",
    )
    s = run(RunConfig(sc, tmp_path, quiet=True, plot=False, baseline=False))
    _check_seeking(s)
    assert s["lost"] == [3, 7, 9]
    assert [e["sysid"] for e in s["faults"]["events"] if e["event"] == "dropped"] == [3, 7, 9]
    assert s["faults"]["setpoints_lost"] > 0
    _check_unchanged("faults_weather", s, tmp_path, ("t_reach_s", "dist_centroid_mean_last60_m"))
