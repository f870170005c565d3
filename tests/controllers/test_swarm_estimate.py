"""source_seeking.swarm_estimate returns, bit for bit, what the one-by-one functions return."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import source_seeking as ss


def _case(seed: int, shape: tuple[int, ...], absent: bool):
    rng = np.random.default_rng(seed)
    p = rng.normal(scale=100.0, size=shape + (3,))
    sigma = rng.uniform(0.0, 1.0, size=shape)
    live = None
    if absent:
        live = rng.random(shape) > 0.3
        live[..., 0] = True  # at least one live robot per swarm
        p = np.where(live[..., None], p, np.nan)  # an absent robot's values are never read
        sigma = np.where(live, sigma, np.nan)
        p, sigma = np.where(live[..., None], p, 0.0), np.where(live, sigma, 0.0)
    return p, sigma, live


@pytest.mark.parametrize("shape", [(7,), (12,), (3, 9)])
@pytest.mark.parametrize("absent", [False, True])
def test_swarm_estimate_equals_the_separate_functions_bitwise(shape, absent):
    for seed in range(20):
        p, sigma, live = _case(seed, shape, absent)
        c, x, P, ev, L, m_d = ss.swarm_estimate(p, sigma, live)
        assert np.array_equal(c, ss.centroid(p, live))
        assert np.array_equal(x, ss.deployment(p, live))
        assert np.array_equal(P, ss.covariance(ss.deployment(p, live), live))
        assert np.array_equal(ev, np.linalg.eigvalsh(P))
        assert np.array_equal(ev[..., 0], ss.lambda_min(P))
        assert np.array_equal(L, ss.l_sigma(p, sigma, live))
        assert np.array_equal(m_d, ss.ascent_direction(p, sigma, live))


def test_no_ascent_direction_is_none_where_ascent_direction_raises():
    p = np.random.default_rng(1).normal(size=(6, 3))
    for sigma in (np.full(6, 0.4), np.zeros(6)):  # equal readings, no readings
        with pytest.raises(ss.VanishingAscentError):
            ss.ascent_direction(p, sigma, np.ones(6, bool))
        *_, L, m_d = ss.swarm_estimate(p, sigma, np.ones(6, bool))
        assert m_d is None and np.array_equal(L, ss.l_sigma(p, sigma, np.ones(6, bool)))
    with pytest.raises(ValueError, match="sigma must have shape"):
        ss.swarm_estimate(p, np.zeros(5))


@pytest.mark.parametrize("n", [4, 7, 12])
def test_every_robot_live_equals_the_separate_functions_bitwise(n):
    """An all-True mask takes swarm_estimate's every-row branch; the one-by-one functions take
    their masked ones. The same bits, also with non-finite readings and equal ones."""
    live = np.ones(n, bool)
    for seed in range(30):
        rng = np.random.default_rng(seed)
        p = rng.normal(scale=100.0, size=(n, 3))
        sigma = rng.uniform(0.0, 1.0, size=n)
        if seed % 3 == 1:  # eigvalsh refuses a non-finite P, as in the masked branch
            bad = p.copy()
            bad[rng.integers(n), rng.integers(3)] = (np.nan, np.inf, -np.inf)[seed % 3]
            with pytest.raises(np.linalg.LinAlgError), np.errstate(invalid="ignore"):
                ss.swarm_estimate(bad, sigma, live)
        if seed % 5 == 2:
            sigma[rng.integers(n)] = np.nan
        if seed % 7 == 3:
            sigma[:] = 0.25  # equal readings: no ascent direction
        c, x, P, ev, L, m_d = ss.swarm_estimate(p, sigma, live)
        with np.errstate(all="ignore"):
            assert np.array_equal(c, ss.centroid(p, live), equal_nan=True)
            assert np.array_equal(x, ss.deployment(p, live), equal_nan=True)
            assert np.array_equal(P, ss.covariance(ss.deployment(p, live), live), equal_nan=True)
            assert np.array_equal(L, ss.l_sigma(p, sigma, live), equal_nan=True)
            try:
                want = ss.ascent_direction(p, sigma, live)
            except ss.VanishingAscentError:
                want = None
        assert (m_d is None) == (want is None)
        if want is not None:
            assert np.array_equal(m_d, want)
        assert np.array_equal(ev, np.linalg.eigvalsh(P))
