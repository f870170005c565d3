"""MIL-F-8785C's Dryden turbulence at the height above the ground (aircraft/turbulence.py): its
scales by closed form in each altitude band, its statistics, its frame, and that JSBSim flies it
by the height above the ground whatever the ground's altitude."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aircraft.fdm import Aircraft
from aircraft.properties import MPS_PER_KT, TURBULENCE_LEVELS
from aircraft.turbulence import DrydenGusts, gust_ned, poe_sigma_fps, scales, wind_axis
from controllers.geodesy import GeodeticOrigin

FT = 0.3048
W20 = 30.0 * MPS_PER_KT  # moderate


def test_low_altitude_scales_by_closed_form():
    h_ft = 500.0
    (su, sv, sw), (lu, lv, lw) = scales(4, W20, h_ft * FT)
    k = 0.177 + 0.000823 * h_ft
    assert sw == pytest.approx(0.1 * W20)  # 3 kt: a tenth of the 20 ft wind
    assert su == sv == pytest.approx(0.1 * W20 / k**0.4)
    assert lw == pytest.approx(h_ft * FT)  # the vertical scale is the height itself
    assert lu == lv == pytest.approx(h_ft / k**1.2 * FT)
    assert su > 1.2 * sw  # near the ground the horizontal gusts are the larger


def test_high_altitude_scales_are_figure_7s():
    (su, sv, sw), ls = scales(4, W20, 3000.0 * FT)
    # figure 7, curve 4 (moderate, 1e-3): 9.6 ft/s at 1750 ft, 10.6 at 3750 ft
    expected = (9.6 + (3000.0 - 1750.0) / 2000.0 * 1.0) * FT
    assert su == sv == sw == pytest.approx(expected)
    assert ls == pytest.approx((1750.0 * FT,) * 3)
    # curve 6 (severe) at 10,000 ft, between its 7500 and 15000 ft points
    assert scales(6, 45.0 * MPS_PER_KT, 10000.0 * FT)[0][2] == pytest.approx(
        (23.6 + (10000.0 - 7500.0) / 7500.0 * (22.1 - 23.6)) * FT
    )
    assert poe_sigma_fps(6, 80000.0) == 5.1 and poe_sigma_fps(6, 100000.0) == 5.1  # held


def test_transition_band_is_linear_between_the_two_models():
    lo = scales(4, W20, 1000.0 * FT)
    hi = scales(4, W20, 2000.0 * FT)
    mid = scales(4, W20, 1250.0 * FT)
    for part in range(2):
        for i in range(3):
            assert mid[part][i] == pytest.approx(0.75 * lo[part][i] + 0.25 * hi[part][i])
    # continuous at both ends of the band
    assert scales(4, W20, 999.999 * FT)[0][2] == pytest.approx(lo[0][2], rel=1e-6)
    assert scales(4, W20, 2000.001 * FT)[0][2] == pytest.approx(hi[0][2], rel=1e-6)


def test_height_is_clipped_at_10_ft():
    assert scales(4, W20, 0.0) == scales(4, W20, 10.0 * FT)
    assert scales(4, W20, -5.0) == scales(4, W20, 10.0 * FT)


def test_moderate_at_400_m_is_weaker_than_the_high_altitude_model():
    """The fact this module exists for: at 400 m above the ground the specification's moderate
    vertical gusts are about 2.0 m/s RMS; its medium/high-altitude model, which JSBSim's own
    evaluates at PX4's home 488 m above sea level (888 m, 2913 ft), gives about 3 m/s."""
    sw_agl = scales(4, W20, 400.0)[0][2]
    sw_asl = scales(4, W20, 888.0)[0][2]
    assert 1.8 < sw_agl < 2.1
    assert 3.0 < sw_asl < 3.2 and sw_asl > 1.45 * sw_agl


def test_stationary_variance_and_correlation_time():
    g = DrydenGusts(4, W20, seed=7)
    dt, h, v = 0.05, 400.0, 25.0
    x = np.array([list(g.step(dt, h, v)) for _ in range(200_000)])
    (su, sv, sw), (lu, lv, lw) = scales(4, W20, h)
    assert x.std(axis=0) == pytest.approx([su, sv, sw], rel=0.1)
    assert np.abs(x.mean(axis=0)).max() < 0.25 * sw
    for i, tau in enumerate((lu / v, 0.5 * lv / v, 0.5 * lw / v)):
        lag = round(tau / dt)
        r = np.corrcoef(x[:-lag, i], x[lag:, i])[0, 1]
        assert r == pytest.approx(math.exp(-lag * dt / tau), abs=0.08)


def test_variance_does_not_depend_on_the_step():
    """The exact discretisation: the same variance at 120 Hz and at 2 Hz."""
    fine = DrydenGusts(4, W20, seed=1)
    coarse = DrydenGusts(4, W20, seed=1)
    a = np.array([fine.step(1 / 120, 300.0, 30.0)[2] for _ in range(120_000)])
    b = np.array([coarse.step(0.5, 300.0, 30.0)[2] for _ in range(40_000)])
    assert a.std() == pytest.approx(b.std(), rel=0.12)


def test_seed_repeats_and_differs():
    def w(seed):
        g = DrydenGusts(4, W20, seed)
        return [g.step(0.01, 300.0, 30.0)[2] for _ in range(50)]

    assert w(3) == w(3)
    assert w(3) != w(4)


def test_frame_rotates_u_onto_the_mean_wind():
    calm, east, north_east = (
        wind_axis((0.0, 0.0, 0.0)),
        wind_axis((0.0, 8.0, 0.0)),
        wind_axis((3.0, 3.0, 1.0)),
    )
    assert calm == (1.0, 0.0)  # north in calm air
    assert wind_axis((3.0, 0.0, 0.0)) == (1.0, 0.0)
    assert east == pytest.approx((0.0, 1.0), abs=1e-12)
    assert gust_ned((1.0, 0.0, 0.5), calm) == pytest.approx((1.0, 0.0, 0.5))
    # wind blowing east: u east, v (to its right) south
    assert gust_ned((1.0, 0.0, 0.0), east) == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)
    assert gust_ned((0.0, 1.0, 0.0), east) == pytest.approx((-1.0, 0.0, 0.0), abs=1e-12)
    # wind blowing north-east (its vertical part does not turn the axis)
    n, e, d = gust_ned((2.0, 0.0, -1.0), north_east)
    assert (n, e, d) == pytest.approx((math.sqrt(2.0), math.sqrt(2.0), -1.0))


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="index"):
        DrydenGusts(0, W20, 0)
    with pytest.raises(ValueError, match="20 ft"):
        DrydenGusts(4, float("nan"), 0)


def test_jsbsim_flies_it_by_the_height_above_the_ground():
    """The same aircraft 400 m above flat ground at sea level and at 1500 m meets the same gusts
    (JSBSim's own model would switch to the high-altitude one over the higher ground)."""

    def gusts(ground_alt_m):
        ac = Aircraft(origin=GeodeticOrigin(47.4, 8.5, ground_alt_m), pos_ned_m=(0, 0, -400.0))
        ac.set_turbulence("moderate")
        out = []
        for _ in range(240):
            ac.step()
            out.append(ac.gust_ned_mps())
        return np.array(out)

    low, high = gusts(0.0), gusts(1500.0)
    assert np.abs(low).max() > 0.05
    # the airspeed differs a little with the air density, so equal to a small tolerance
    assert np.allclose(low, high, atol=0.02)


def test_every_level_maps_to_a_curve():
    assert TURBULENCE_LEVELS["none"][0] == 0
    for level in ("light", "moderate", "severe"):
        index, w20 = TURBULENCE_LEVELS[level]
        DrydenGusts(index, w20, 0)
    assert (
        scales(*TURBULENCE_LEVELS["light"], 200.0)[0][2]
        < scales(*TURBULENCE_LEVELS["severe"], 200.0)[0][2]
    )
