"""What a run says it flew: the summary's ascent (the m_d flown, from the coordinator's own
count), the degenerate deployment's floor, and degenerate() for a pilot's takeover."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from controllers.source_seeking import MIN_COMPENSATED_ROBOTS
from sitl import summary as sm
from sitl.scenario import SwarmScenario
from sitl.swarm import main
from sitl.wiring import coordinator_for, limits_for


def _summary(tmp_path):
    import json

    return json.loads((tmp_path / "summary.json").read_text())


# --- unit: the figures from the counts --------------------------------------------------------


@pytest.mark.parametrize(
    "counts, flown, frac",
    [
        ({"compensated": 0, "paper": 120}, "paper", 0.0),
        ({"compensated": 120, "paper": 0}, "compensated", 1.0),
        ({"compensated": 90, "paper": 30}, "mixed", 0.75),
        ({"compensated": 0, "paper": 0}, "none", None),
    ],
)
def test_the_summary_s_ascent_is_what_the_count_says_flew(counts, flown, frac):
    out = sm.ascent_figures(SwarmScenario(n=10), counts)
    assert out == dict(
        ascent=flown, ascent_requested="compensated", ascent_compensated_fraction=frac
    )


def test_the_ideal_unicycles_fly_the_paper_s_m_d():
    out = sm.ascent_figures(SwarmScenario(n=10, model="unicycle"), None)
    assert out["ascent"] == out["ascent_requested"] == "paper"


def test_the_degenerate_floor_is_the_coordinator_s_own():
    sc = SwarmScenario(n=4)
    assert coordinator_for(sc, limits_for(sc)).config.min_lambda_m2 == sm.DEGENERATE_LAMBDA_M2


def _series(lam, hz=8.0):
    lam = np.asarray(lam, dtype=float)
    return {"t_s": np.arange(len(lam)) / hz, "lambda_min_P_m2": lam}


def test_a_deployment_flat_for_longer_than_the_floor_s_time_is_degenerate():
    sc = SwarmScenario(n=4)
    healthy = np.full(800, 10.0)
    assert sm.degenerate_deployment(sc, _series(healthy)) == []
    passing = healthy.copy()
    passing[100:130] = 0.5  # 3.75 s: four aircraft passing through a plane
    passing[400:409] = 1e-4
    assert sm.degenerate_deployment(sc, _series(passing)) == []  # 4.875 s in all
    passing[500] = 0.9
    (why,) = sm.degenerate_deployment(sc, _series(passing))  # 5.0 s: at the line
    assert "degenerate for 5.0 s from t = 12.5 s" in why and "0.0001 m^2" in why
    flat = np.r_[np.full(4, np.nan), np.full(796, 7e-5)]  # NaN: fewer than four yet
    (why,) = sm.degenerate_deployment(sc, _series(flat))
    assert "99.5 s from t = 0.5 s" in why and "7e-05 m^2" in why
    assert sm.degenerate_deployment(SwarmScenario(n=4, model="unicycle"), _series(flat)) == []


def _flown(**kw):
    base = dict(t_flown_s=60.0, lost=[], setpoints_received={"1": 1392, "2": 1392, "3": 1392})
    return base | kw


def test_an_aircraft_a_pilot_took_over_is_not_a_degenerate_one():
    sc = SwarmScenario(n=4)  # 24 Hz: 1392 setpoints over the 58 s after the lead-in
    assert sm.degenerate(sc, _flown()) == []
    taken = _flown(setpoints_received={"1": 1392, "2": 1392, "3": 300})
    (why,) = sm.degenerate(sc, taken)
    assert why.startswith("vehicle 3 received 300 setpoints")
    assert sm.degenerate(sc, taken | {"taken_over_by_pilot": {"3": 14.5}}) == []


def test_release_all_counts_the_others_up_to_the_takeover():
    """With on_takeover "release-all" every aircraft is released at the first takeover: their
    setpoints are counted against the span up to it, and a link that failed before is still
    found."""
    sc = SwarmScenario(n=4, on_takeover="release-all")
    s = _flown(setpoints_received={"1": 500, "2": 500, "3": 300}, taken_over_by_pilot={"3": 22.0})
    assert sm.degenerate(sc, s) == []  # 500 of 480 nominal over 20 s
    s["setpoints_received"]["2"] = 200
    (why,) = sm.degenerate(sc, s)
    assert why.startswith("vehicle 2 received 200") and "over 20.0 s" in why
    s["setpoints_received"]["2"] = 500
    assert sm.degenerate(SwarmScenario(n=4), s) != []  # "drop": the others fly on to the end


# --- runs: what small swarms fly, and a deployment that degenerates ---------------------------


@pytest.mark.parametrize("n", [4, 5])
def test_a_small_swarm_says_it_flew_the_paper_s_m_d(tmp_path, capsys, n):
    assert n < MIN_COMPENSATED_ROBOTS
    out = tmp_path / "run"
    argv = ["--n", str(n), "--t-end-s", "30", "--out", str(out), "--no-plot"]
    assert main(argv) == 0
    printed = capsys.readouterr()
    s = _summary(out)
    assert s["ascent"] == "paper" and s["ascent_requested"] == "compensated"
    assert s["ascent_compensated_fraction"] == 0.0 and s["ascent_counts"]["paper"] > 0
    assert f"the paper's; {n} aircraft are too few for the compensated one (6)" in printed.out
    assert "--ascent compensated was asked for, and the swarm flew paper" in printed.err
    assert s["degenerate"] == []


def test_six_aircraft_fly_the_compensated_m_d_and_say_so(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["--n", "6", "--t-end-s", "20", "--out", str(out), "--no-plot"]) == 0
    printed = capsys.readouterr()
    s = _summary(out)
    assert s["ascent"] == "compensated" and s["ascent_compensated_fraction"] == 1.0
    assert "m_d, compensated for the flat swarm)" in printed.out
    assert "was asked for" not in printed.err


def test_a_deployment_that_is_flat_is_a_degenerate_run(tmp_path, capsys):
    """Four aircraft within +-0.5 m of one height, flying the paper's law alone (no dispersion
    term): lambda_min(P) about 0.1 m^2, below the degeneracy floor from the start, so the
    coordinator holds their course; the run warns and exits 3."""
    scen = tmp_path / "flat.toml"
    scen.write_text("n = 4\nspread_vertical_m = 0.5\nt_end_s = 20.0\ndispersion_floor_m2 = 0.0\n")
    out = tmp_path / "run"
    assert main(["--scenario", str(scen), "--out", str(out), "--no-plot", "--quiet"]) == 3
    err = capsys.readouterr().err
    s = _summary(out)
    assert s["lambda_min_P_min_m2"] < sm.DEGENERATE_LAMBDA_M2
    (why,) = s["degenerate"]
    assert why.startswith("the deployment was degenerate for ")
    assert f"sitl.swarm: warning: degenerate run: {why}" in err
    assert s["ascent"] == "none"  # it never followed an ascent direction
    events = [e for e in s["faults"]["events"] if e["event"] == "hold_course"]
    assert events and events[-1]["why"] == "degenerate_deployment"


def test_the_dispersion_term_spreads_a_flat_deployment_until_it_can_fly(tmp_path, capsys):
    """The same flat start with the default dispersion floor (controllers.separation): the term
    spreads the deployment out of its plane, lambda_min(P) rises past the degeneracy floor and
    the swarm follows an ascent direction: not a degenerate run (the paper's assumption made
    true rather than assumed)."""
    scen = tmp_path / "flat.toml"
    scen.write_text("n = 4\nspread_vertical_m = 0.5\nt_end_s = 20.0\n")
    out = tmp_path / "run"
    assert main(["--scenario", str(scen), "--out", str(out), "--no-plot", "--quiet"]) == 0
    s = _summary(out)
    assert s["dispersion_floor_m2"] > 0.0 and s["degenerate"] == []
    assert s["ascent"] != "none"  # it followed an ascent direction
    with np.load(out / "series.npz") as z:
        lam = z["lambda_min_P_m2"]
    assert lam[-1] > 10.0 * max(lam[1], sm.DEGENERATE_LAMBDA_M2)


def test_a_small_real_time_swarm_warns_that_it_flew_the_paper_s_m_d(tmp_path):
    """`--n 4 --realtime`, shortened: one vehicle process per aircraft over UDP; the summary and
    the warning say the paper's m_d was flown."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "sitl.swarm", "--n", "4", "--realtime", "--speedup", "2",
           "--t-end-s", "16", "--base-port", "16370", "--gcs-port", "0", "--out", str(out),
           "--no-plot"]  # fmt: skip
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    s = _summary(out)
    # A real-time start is not deterministic (the vehicles trim and loiter before the bridge
    # engages them), and four aircraft 3 m thick at the start sometimes pass through one plane
    # for seconds, as the README's run did: then the run is degenerate, says so and exits 3.
    if p.returncode == 3:
        (why,) = s["degenerate"]
        assert why.startswith("the deployment was degenerate for "), why
        assert f"sitl.swarm: warning: degenerate run: {why}" in p.stderr
    else:
        assert p.returncode == 0 and s["degenerate"] == [], p.stderr
    assert s["mode"] == "realtime" and s["ascent"] == "paper"
    assert s["ascent_compensated_fraction"] == 0.0
    assert "--ascent compensated was asked for, and the swarm flew paper" in p.stderr
    assert "the paper's; 4 aircraft are too few for the compensated one" in p.stdout
