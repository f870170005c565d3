"""A campaign's statistics from hand-made rows (no flight): the headline figures of a row, the
bootstrap interval against a known distribution, stats.csv reproducible, campaign.png drawn,
runs.csv in index order, the versions campaign.json records."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from sitl import campaign as cp


def row(index, value, t_reach="120.0", status="ok", **over):
    r = dict(
        run_id=f"r{index}", index=str(index), repeat="0", status=status,
        sweep_drop_rate=value, t_reach_s=t_reach, t_reach_unicycle_s="100.0",
        reach_radius_m="127.0", dist_centroid_mean_last60_m=str(100.0 + index),
        centroid_height_above_source_mean_last60_m=str(-5.0 + index),
        thrust_saturated_fraction=str(0.1 + 0.01 * index),
    )  # fmt: skip
    r.update(over)
    return r


def test_headline_values_are_the_readme_tables_quantities_and_the_unicycle_ratio():
    v = cp.headline_values(row(3, "0.0"))
    assert v["t_reach_ratio_unicycle"] == pytest.approx(1.2)
    assert v["dist_over_reach_radius"] == pytest.approx(103.0 / 127.0)
    assert v["centroid_height_above_source_mean_last60_m"] == pytest.approx(-2.0)
    assert v["thrust_saturated_fraction"] == pytest.approx(0.13)
    assert v["reached"] == 1.0
    never = cp.headline_values(row(1, "0.0", t_reach=""))
    assert never["reached"] == 0.0 and never["t_reach_ratio_unicycle"] is None
    failed = cp.headline_values(row(2, "0.0", status="failed"))
    assert all(x is None for x in failed.values())


def test_the_95_percent_interval_covers_the_true_mean_about_95_percent_of_the_time():
    """1000 samples of 50 from N(3, 2): the BCa interval of the mean holds 3 in about 95 % of
    them (measured 92.8-93.5 % over three seeds: the bootstrap runs a little under its level at
    small n, the t-quantile's and n - 1's share; binomial sd 0.8 %), where a 90 % interval holds
    it in 87-88 %; and it is about as wide as the normal interval, 2 * 1.96 * 2 / sqrt(50)."""
    rng = np.random.default_rng(7)
    x = rng.normal(3.0, 2.0, size=(1000, 50))
    lo, hi, method = cp.mean_interval(x, np.random.default_rng(1), n_resamples=499)
    assert method == "BCa"
    cover = np.mean((lo <= 3.0) & (3.0 <= hi))
    assert 0.915 <= cover <= 0.97, cover
    assert np.median(hi - lo) == pytest.approx(2 * 1.96 * 2.0 / math.sqrt(50), rel=0.05)


def test_the_interval_of_one_value_is_none_and_of_equal_values_the_value():
    lo, hi, method = cp.mean_interval([2.0], np.random.default_rng(0))
    assert math.isnan(lo) and math.isnan(hi) and method == "none"
    lo, hi, method = cp.mean_interval([0.5, 0.5, 0.5], np.random.default_rng(0))
    assert (float(lo), float(hi), method) == (0.5, 0.5, "constant")


def rows8():
    return [row(i, "0.0" if i < 4 else "0.2") for i in (5, 0, 7, 2, 1, 6, 3, 4)]


def test_stats_per_swept_value_with_n_mean_std_and_an_interval_around_the_mean():
    stats = cp.campaign_stats(rows8(), ["drop_rate"], seed=11)
    assert len(stats) == 2 * len(cp.HEADLINE)
    (d,) = [s for s in stats if s["sweep_value"] == "0.2" and s["figure"] == "dist_centroid_"
            "mean_last60_m"]  # fmt: skip
    x = np.array([104.0, 105.0, 106.0, 107.0])
    assert d["n"] == 4 and d["mean"] == pytest.approx(105.5)
    assert d["std"] == pytest.approx(np.std(x, ddof=1))
    assert 104.0 <= d["ci_low"] < 105.5 < d["ci_high"] <= 107.0
    (r,) = [s for s in stats if s["sweep_value"] == "0.0" and s["figure"] == "reached"]
    assert (r["n"], r["mean"], r["ci_low"], r["ci_high"]) == (4, 1.0, 1.0, 1.0)


def test_stats_csv_is_the_same_on_every_write_and_another_seed_moves_it(tmp_path):
    rows = [
        dict(r, dist_centroid_mean_last60_m=str(100.0 + math.sqrt(7.0 * i) + 0.1 * i * i))
        for i, r in enumerate(rows8())
    ]
    a = cp.write_stats(cp.campaign_stats(rows, ["drop_rate"], 5), tmp_path / "a.csv")
    b = cp.write_stats(cp.campaign_stats(rows[::-1], ["drop_rate"], 5), tmp_path / "b.csv")
    c = cp.write_stats(cp.campaign_stats(rows, ["drop_rate"], 6), tmp_path / "c.csv")
    assert a.read_bytes() == b.read_bytes() != c.read_bytes()
    with open(a, newline="") as f:
        got = list(csv.DictReader(f))
    assert tuple(got[0]) == cp.STATS_COLUMNS
    assert cp.stats_seed("ab" * 32) == int("ab" * 8, 16)


def test_without_a_sweep_the_statistics_are_of_all_runs():
    stats = cp.campaign_stats(rows8(), [], seed=1)
    assert {s["sweep_value"] for s in stats} == {"all runs"}
    assert {s["n"] for s in stats if s["figure"] == "t_reach_s"} == {8}


def test_runs_csv_order_is_the_index_order():
    rows = rows8() + [row(10, "0.0"), dict(row(9, "0.0"), index="")]
    got = [r["index"] for r in sorted(rows, key=cp._index_order)]
    assert got == ["0", "1", "2", "3", "4", "5", "6", "7", "10", ""]


def test_code_versions_name_the_project_and_the_libraries(tmp_path):
    v = cp.code_versions()
    assert v["project"] and set(v["libraries"]) >= {"jsbsim", "numpy", "scipy", "pymavlink",
                                                   "dask"}  # fmt: skip
    assert v["libraries"]["numpy"] == np.__version__
    assert v["commit"] is None or (len(v["commit"]) == 40 and isinstance(v["dirty"], bool))
    bare = cp.code_versions(tmp_path)
    assert bare["commit"] is None and bare["dirty"] is None  # not a checkout: quietly none


def test_campaign_png_draws_each_headline_figure_with_its_interval(tmp_path):
    rows = rows8() + [row(8, "0.2", status="failed")]
    stats = cp.campaign_stats(rows, ["drop_rate"], 3)
    p = cp.plot_campaign(rows, ["drop_rate"], tmp_path / "c.png", stats, title="t")
    assert p.read_bytes()[:4] == b"\x89PNG"
    assert cp.plot_campaign([], ["drop_rate"], tmp_path / "none.png") is None
