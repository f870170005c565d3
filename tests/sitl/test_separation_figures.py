"""How close the aircraft came: the closest pair per tick (sitl.outputs.closest_pairs), the
summary's separation figures (sitl.summary.separation_figures), lambda_min(P) from the
positions, the figure's panel and the campaign's cells. Closed-form series, no JSBSim."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sitl import campaign, figures
from sitl.outputs import closest_pairs
from sitl.scenario import SwarmScenario
from sitl.summary import lambda_min_from_positions, separation_figures


def _three_aircraft(t_s: np.ndarray) -> np.ndarray:
    """Aircraft 1 and 2 fly head-on along east at one height and pass 4 m apart (north) at
    t = 10 s; aircraft 3 holds 500 m north of them. (T, 3, 3)."""
    pos = np.zeros((len(t_s), 3, 3))
    pos[..., 2] = -300.0
    pos[:, 0, 1] = -250.0 + 25.0 * t_s
    pos[:, 1, 0] = 4.0
    pos[:, 1, 1] = 250.0 - 25.0 * t_s
    pos[:, 2, 0] = 500.0
    return pos


def test_closest_pair_of_a_head_on_pass_is_the_two_at_their_crossing():
    t = np.arange(0.0, 20.0 + 1e-9, 0.125)
    pos = _three_aircraft(t)
    d, i, j = closest_pairs(pos, np.ones((len(t), 3), bool))
    # the head-on pair is 500 - 50 t apart east and 4 m north: sqrt((500 - 50 t)^2 + 16)
    expect = np.minimum(np.hypot(500.0 - 50.0 * t, 4.0), np.hypot(250.0 - 25.0 * t, 500.0))
    np.testing.assert_allclose(d, expect, rtol=1e-12)
    k = int(np.argmin(d))
    assert t[k] == 10.0 and d[k] == pytest.approx(4.0)
    assert (i[k], j[k]) == (0, 1)


def test_closest_pairs_counts_only_live_aircraft_and_is_nan_below_two():
    t = np.arange(0.0, 20.0 + 1e-9, 0.125)
    pos = _three_aircraft(t)
    live = np.ones((len(t), 3), bool)
    live[:, 1] = False  # aircraft 2 lost: the closest pair is then 1 and 3
    d, i, j = closest_pairs(pos, live)
    np.testing.assert_allclose(d, np.hypot(-250.0 + 25.0 * t, 500.0), rtol=1e-12)
    assert set(i) == {0} and set(j) == {2}
    live[:, 2] = False  # one live aircraft: no pair
    d, i, j = closest_pairs(pos, live)
    assert np.all(np.isnan(d)) and set(i) == {-1} and set(j) == {-1}
    # a NaN position (an aircraft not yet heard) is no aircraft either
    pos[:, 1] = np.nan
    d, _, _ = closest_pairs(pos)
    np.testing.assert_allclose(d, np.hypot(-250.0 + 25.0 * t, 500.0), rtol=1e-12)


def test_closest_pairs_matches_the_brute_force_over_chunks(monkeypatch):
    from sitl import outputs

    monkeypatch.setattr(outputs, "PAIR_CHUNK_ROWS", 7)  # several chunks, the last one short
    rng = np.random.default_rng(3)
    pos = rng.normal(scale=100.0, size=(30, 12, 3))
    live = rng.random((30, 12)) > 0.3
    d, i, j = closest_pairs(pos, live)
    for t in range(30):
        idx = np.flatnonzero(live[t])
        p = pos[t, idx]
        dd = np.linalg.norm(p[:, None] - p[None], axis=-1)
        dd[np.diag_indices(len(idx))] = np.inf
        a, b = np.unravel_index(np.argmin(dd), dd.shape)
        assert d[t] == pytest.approx(dd[a, b])
        assert {i[t], j[t]} == {idx[a], idx[b]}
    one = closest_pairs(pos[0], live[0])
    assert one == (pytest.approx(d[0]), i[0], j[0])


def _series(t: np.ndarray, pos: np.ndarray) -> dict:
    return dict(t_s=t, pos_ned_m=pos, live=np.ones(pos.shape[:2], bool))


def test_separation_figures_closest_approach_pair_time_and_fraction():
    t = np.arange(0.0, 20.0 + 1e-9, 0.125)
    s = separation_figures(SwarmScenario(), _series(t, _three_aircraft(t)))
    assert s["separation_m"] == 30.0 == s["separation_reference_m"]  # the aerosonde's
    assert s["closest_approach_m"] == pytest.approx(4.0)
    assert s["closest_pair"] == [1, 2]  # system ids
    assert s["closest_approach_t_s"] == 10.0
    # closer than 30 m while |500 - 50 t| < sqrt(30^2 - 4^2): t within 0.5946 s of 10
    half = np.sqrt(30.0**2 - 4.0**2) / 50.0
    expect = np.count_nonzero(np.abs(t - 10.0) < half) / len(t)
    assert s["below_separation_fraction"] == pytest.approx(expect)
    assert 0.0 < expect < 0.1


def test_separation_figures_count_against_the_airframes_minimum_with_the_term_off():
    t = np.arange(0.0, 20.0 + 1e-9, 0.125)
    series = _series(t, _three_aircraft(t))
    off = separation_figures(SwarmScenario(separation_m=0.0), series)
    on = separation_figures(SwarmScenario(), series)
    assert off["separation_m"] == 0.0 and off["separation_reference_m"] == 30.0
    assert off["below_separation_fraction"] == on["below_separation_fraction"] > 0.0
    wide = separation_figures(SwarmScenario(separation_m=100.0), series)
    assert wide["below_separation_fraction"] > on["below_separation_fraction"]
    # the ideal unicycles fly neither term, and are measured against the airframe's minimum
    ideal = separation_figures(SwarmScenario(model="unicycle", separation_m=100.0), series)
    assert (ideal["separation_m"], ideal["dispersion_floor_m2"]) == (0.0, 0.0)
    assert ideal["separation_reference_m"] == 30.0
    assert ideal["below_separation_fraction"] == on["below_separation_fraction"]


def test_separation_figures_of_a_run_without_pairs_are_none():
    t = np.arange(0.0, 2.0, 0.125)
    pos = _three_aircraft(t)
    series = _series(t, pos)
    series["live"][:, 1:] = False
    s = separation_figures(SwarmScenario(), series)
    assert s["closest_approach_m"] is None and s["closest_pair"] is None
    assert s["below_separation_fraction"] is None and s["lambda_min_P_min_m2"] is None
    empty = separation_figures(SwarmScenario(), _series(t[:0], pos[:0]))
    assert empty["closest_approach_m"] is None


def test_lambda_min_from_positions_of_a_box_a_plane_and_too_few():
    # the 8 corners of a box +-a, +-b, +-c: P = diag(a^2, b^2, c^2), lambda_min = c^2
    a, b, c = 100.0, 60.0, 20.0
    corners = np.array([[x, y, z] for x in (-a, a) for y in (-b, b) for z in (-c, c)])
    pos = np.stack([corners + [1000.0, -500.0, -300.0], corners.copy()])
    pos[1, :, 2] = -300.0  # the second tick: all at one height, a flat deployment
    live = np.ones((2, 8), bool)
    lam = lambda_min_from_positions(pos, live)
    assert lam[0] == pytest.approx(c**2) and lam[1] == pytest.approx(0.0, abs=1e-9)
    live[0, 3:] = False  # three live aircraft cannot span 3D: NaN
    assert np.isnan(lambda_min_from_positions(pos, live)[0])
    # a dead aircraft's position is left out of P, not counted as the origin
    pos2 = np.concatenate([pos[:1], np.full((1, 1, 3), 9e5)], axis=1)
    live2 = np.concatenate([np.ones((1, 8), bool), np.zeros((1, 1), bool)], axis=1)
    assert lambda_min_from_positions(pos2, live2)[0] == pytest.approx(c**2)


def test_lambda_min_P_min_skips_the_first_logged_tick():
    a, b, c = 100.0, 60.0, 20.0
    corners = np.array([[x, y, z] for x in (-a, a) for y in (-b, b) for z in (-c, c)])
    pos = np.stack([corners * [1, 1, 0.5], corners, corners * [1, 1, 2]])
    s = separation_figures(SwarmScenario(), _series(np.array([0.0, 0.125, 0.25]), pos))
    assert s["lambda_min_P_min_m2"] == pytest.approx(c**2)  # not (c / 2)^2, the first tick's


def test_the_separation_panel_is_drawn_only_from_a_series_with_the_closest_distance():
    from tests.sitl.test_figures import hand_series

    series = hand_series()
    assert "separation" in figures.swarm_panels(series)
    without = {k: v for k, v in series.items() if k != "closest_distance_m"}
    assert "separation" not in figures.swarm_panels(without)
    ctx = figures.context_from_summary(
        dict(separation_m=0.0, separation_reference_m=30.0, scenario={})
    )
    assert ctx.separation_m == 30.0 and not ctx.separation_term_on


def test_campaign_rows_carry_the_separation_figures():
    summary = dict(
        closest_approach_m=12.5,
        closest_pair=[3, 7],
        closest_approach_t_s=101.25,
        below_separation_fraction=0.01,
        separation_m=30.0,
        crashed=[],
    )
    cells = {k: campaign.cell(v) for k, v in campaign.scalars(summary).items()}
    assert cells["closest_approach_m"] == "12.5"
    assert json.loads(cells["closest_pair"]) == [3, 7]
    assert cells["below_separation_fraction"] == "0.01"
    assert "closest_approach_m" in [name for name, _, _ in campaign.HEADLINE]
    assert campaign.headline_values(cells)["closest_approach_m"] == 12.5


def test_the_run_log_records_the_closest_distance_of_the_live_aircraft():
    from sitl.outputs import FLOWN_SERIES_KEYS, SERIES_KEYS
    from sitl.wiring import RunLog

    sc = SwarmScenario(n=4)
    log = RunLog(sc)
    pos = np.array([[0.0, 0.0, -300.0], [0.0, 10.0, -300.0], [0.0, 60.0, -300.0],
                    [0.0, 200.0, -300.0]])  # fmt: skip
    given = {"t_s", "pos_ned_m", "vel_ned_mps", "R_ned_frd", "airspeed_mps", "dist_source_m",
             "dist_centroid_m", "closest_distance_m"}  # fmt: skip
    keys = {**SERIES_KEYS, **FLOWN_SERIES_KEYS}
    row = {k: np.zeros(tuple(4 if d == "N" else d for d in shape)) for k, shape in keys.items()
           if k not in given}  # fmt: skip
    for live, expect in (([True] * 4, 10.0), ([True, False, True, True], 60.0)):
        row.update(live=np.array(live), centroid_ned_m=pos.mean(axis=0))
        log.log(0.0, pos, np.zeros((4, 3)), np.zeros((4, 3, 3)), np.zeros(4), dict(row))
        assert log.rec.arrays()["closest_distance_m"][-1] == pytest.approx(expect)
