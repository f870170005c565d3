"""Readings as sensors give them, end to end: JSBSim vehicles whose endpoints send their sensor's
readings as NAMED_VALUE_FLOAT "sigma" over MAVLink to the coordinator, lockstep, with the noise
the scenario asks for, each vehicle's own, and the same run for the same seed (slow tier)."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.scenario import SwarmScenario
from sitl.swarm import RunConfig, run

T_END_S = 8.0


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    """The series the coordinator logged (its `sigma` is what reached it) of four runs."""
    out = {}
    for name, kw in (
        ("exact", {}),
        ("white", dict(reading_noise_rel=0.1)),
        ("white_again", dict(reading_noise_rel=0.1)),
        ("correlated", dict(reading_noise_rel=0.1, reading_noise_tau_s=3.0)),
    ):
        sc = SwarmScenario(n=4, seed=3, t_end_s=T_END_S, **kw)
        d = tmp_path_factory.mktemp(name)
        run(RunConfig(sc, d / "run", quiet=True, plot=False, baseline=False))
        s = dict(np.load(d / "run" / "series.npz"))
        late = s["t_s"] > 1.0
        exact = sc.gaussian_field()(s["pos_ned_m"][late])
        out[name] = s["sigma"][late] / exact - 1.0  # (T, N) relative error of each reading
    return out


def test_exact_readings_reach_the_coordinator_exact(flights):
    # float32 on the wire, and the reading held up to 0.1 s while the aircraft flies 2.5 m
    assert np.abs(flights["exact"]).max() < 0.01


def test_noisy_readings_reach_it_with_the_noise_asked_for(flights):
    e = flights["white"]
    assert e.std() == pytest.approx(0.1, rel=0.2)
    assert abs(e.mean()) < 0.03


def test_each_vehicle_has_its_own_noise_and_a_seed_repeats_it(flights):
    e = flights["white"]
    c = np.corrcoef(e.T)[np.triu_indices(e.shape[1], 1)]
    assert np.abs(c).max() < 0.35
    np.testing.assert_array_equal(flights["white"], flights["white_again"])


def test_correlated_noise_stays_correlated_over_seconds(flights):
    """Logged at 8 Hz: consecutive white readings are independent (each 10 Hz sample once or
    twice), while with tau = 3 s two readings 1 s apart still correlate exp(-1/3) = 0.72."""

    def lag_corr(e, k):
        a, b = e[:-k].ravel(), e[k:].ravel()
        return float(np.corrcoef(a, b)[0, 1])

    assert lag_corr(flights["white"], 8) < 0.3
    assert lag_corr(flights["correlated"], 8) > 0.45
