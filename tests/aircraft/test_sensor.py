"""The field sensor's reading noise and reading rate (aircraft/sensor.py): white noise of the
stated variance, first-order Gauss-Markov noise of autocorrelation exp(-dt / tau) and unit
stationary variance, each vehicle's stream its own and reproducible from the run's seed, and a
sample held between the reading rate's instants."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aircraft.sensor import FieldSensor, ReadingNoise, SensorSpecError, sensor_rng
from controllers.fields import GaussianField
from sitl import description
from sitl.description import VehicleDescription, VehicleDescriptionError

SIGMA0 = 2.0


def constant(pos_ned_m):
    return SIGMA0 + 0.0 * np.asarray(pos_ned_m)[..., 0]


def readings(sensor, times, pos=(0.0, 0.0, -300.0)):
    return np.array([sensor.read(t, np.asarray(pos)) for t in times])


def lag_corr(x, k):
    x = x - x.mean()
    return float(np.dot(x[:-k], x[k:]) / np.dot(x, x))


def test_exact_without_noise():
    s = FieldSensor(constant)
    assert np.all(readings(s, np.arange(10) * 0.1) == SIGMA0)


@pytest.mark.parametrize("rel, absolute", [(0.01, 0.0), (0.0, 0.03), (0.02, 0.05)])
def test_white_noise_has_the_stated_variance_and_no_memory(rel, absolute):
    """Var = (rel sigma)^2 + abs^2 (the two add as variances, not as standard deviations), mean
    sigma, and no correlation from one sample to the next. 20000 samples: the variance is
    within 4 % (its standard error is 1 %)."""
    s = FieldSensor(constant, ReadingNoise(rel, absolute, 0.0), rng=sensor_rng(5, 1))
    r = readings(s, np.arange(20000) * 0.1)
    want = (rel * SIGMA0) ** 2 + absolute**2
    assert r.var() == pytest.approx(want, rel=0.04)
    assert abs(r.mean() - SIGMA0) < 4.0 * math.sqrt(want / len(r))
    assert abs(lag_corr(r, 1)) < 0.03


def test_relative_noise_scales_with_the_reading():
    """The relative part is rel |sigma| at the sample's own value: ten times the reading, ten
    times the standard deviation."""
    sd = []
    for level in (0.1, 1.0):
        s = FieldSensor(
            lambda p, lv=level: lv + 0.0 * p[..., 0], ReadingNoise(0.05), rng=sensor_rng(2, 3)
        )
        sd.append(readings(s, np.arange(5000) * 0.1).std())
    assert sd[1] / sd[0] == pytest.approx(10.0, rel=1e-9)  # the same draws, scaled
    assert sd[1] == pytest.approx(0.05, rel=0.05)


@pytest.mark.parametrize("tau_s, dt_s", [(2.0, 0.1), (0.5, 0.1)])
def test_gauss_markov_noise_has_autocorrelation_exp_minus_dt_over_tau(tau_s, dt_s):
    """e_k = a e_{k-1} + sqrt(1 - a^2) w_k, a = exp(-dt / tau): lag-k autocorrelation a^k and
    variance 1 (times (rel sigma)^2): 40000 samples."""
    rel = 0.01
    s = FieldSensor(constant, ReadingNoise(rel, 0.0, tau_s), rng=sensor_rng(11, 2))
    e = (readings(s, np.arange(40000) * dt_s) - SIGMA0) / (rel * SIGMA0)
    a = math.exp(-dt_s / tau_s)
    for k in (1, 3, 10):
        assert lag_corr(e, k) == pytest.approx(a**k, abs=0.02)
    assert e.var() == pytest.approx(1.0, rel=0.1)


def test_gauss_markov_starts_stationary_and_correlates_over_the_elapsed_time():
    """Over 4000 vehicles (ensemble, not time, averages): the first sample already has the
    stationary variance 1, and two samples 0.7 s apart (irregular spacing: the reads at 0, 0.2
    and 0.9 s) correlate exp(-0.7 / tau), the second has variance 1 too."""
    tau = 1.5
    e = np.empty((4000, 3))
    for i in range(len(e)):
        s = FieldSensor(constant, ReadingNoise(0.0, 1.0, tau), rng=sensor_rng(3, i + 1))
        e[i] = readings(s, (0.0, 0.2, 0.9)) - SIGMA0
    assert e[:, 0].var() == pytest.approx(1.0, rel=0.07)
    assert e[:, 2].var() == pytest.approx(1.0, rel=0.07)
    c = np.mean(e[:, 1] * e[:, 2])
    assert c == pytest.approx(math.exp(-0.7 / tau), abs=0.04)
    assert np.mean(e[:, 0] * e[:, 2]) == pytest.approx(math.exp(-0.9 / tau), abs=0.04)


def test_the_noise_is_reproducible_from_the_run_s_seed_and_each_vehicle_s_own():
    def run(seed, sysid):
        s = FieldSensor(constant, ReadingNoise(0.01, 0.0, 1.0), rng=sensor_rng(seed, sysid))
        return readings(s, np.arange(50) * 0.1)

    np.testing.assert_array_equal(run(1, 3), run(1, 3))
    assert not np.any(run(1, 3) == run(1, 4))
    assert not np.any(run(1, 3) == run(2, 3))
    # not the run seed's other streams: the start positions' default_rng(seed)
    w = np.random.default_rng(1).standard_normal(2)
    assert not np.any(sensor_rng(1, 1).standard_normal(2) == w)


def test_a_built_vehicle_s_sensor_is_its_description_s():
    """field_sensor (what build_vehicle gives the endpoint): the description's noise and rate,
    drawn from the stream of its reading seed and its system id."""
    d = VehicleDescription(
        instance=2, reading_noise_rel=0.02, reading_noise_tau_s=3.0, reading_rate_hz=4.0,
        reading_seed=9,
    )  # fmt: skip
    field = GaussianField((2500.0, 1500.0, -450.0), (1200.0, 1200.0, 600.0))
    s = description.field_sensor(d, field)
    assert (s.noise, s.rate_hz) == (ReadingNoise(0.02, 0.0, 3.0), 4.0)
    same = FieldSensor(field, ReadingNoise(0.02, 0.0, 3.0), 4.0, sensor_rng(9, 3))
    t = np.arange(20) * 0.1
    np.testing.assert_array_equal(readings(s, t), readings(same, t))
    other = description.field_sensor(VehicleDescription(instance=3, **_noise(d)), field)
    assert not np.array_equal(readings(other, t), readings(same, t))


def _noise(d):
    keys = ("reading_noise_rel", "reading_noise_tau_s", "reading_rate_hz", "reading_seed")
    return {k: getattr(d, k) for k in keys}


def test_the_reading_rate_holds_each_sample_until_the_next():
    """At 2 Hz, read at 10 Hz while the vehicle flies north through a linear field: the reading
    is the field where the vehicle was at 0, 0.5, 1.0 s, held in between (not where it is)."""
    s = FieldSensor(lambda p: np.asarray(p)[..., 0], rate_hz=2.0)
    t = np.arange(15) * 0.1
    r = np.array([s.read(tk, np.array([100.0 * tk, 0.0, -300.0])) for tk in t])
    np.testing.assert_allclose(r, 100.0 * np.floor(t * 2.0) / 2.0, atol=1e-9)
    assert s.samples == 3


def test_the_reading_rate_holds_the_noise_too():
    s = FieldSensor(constant, ReadingNoise(0.1), rate_hz=1.0, rng=sensor_rng(1, 1))
    r = readings(s, np.arange(30) * 0.1)
    assert len(np.unique(r)) == 3
    assert np.all(r[:10] == r[0]) and r[10] != r[9]


def test_without_a_rate_every_read_is_a_sample():
    s = FieldSensor(lambda p: np.asarray(p)[..., 0])
    r = [s.read(tk, np.array([tk, 0.0, 0.0])) for tk in (0.0, 0.01, 0.02)]
    assert r == [0.0, 0.01, 0.02] and s.samples == 3


@pytest.mark.parametrize(
    "make, word",
    [
        (lambda: ReadingNoise(rel=-0.01), "rel"),
        (lambda: ReadingNoise(abs=math.nan), "abs"),
        (lambda: ReadingNoise(tau_s=-1.0), "tau_s"),
        (lambda: FieldSensor(constant, rate_hz=-1.0), "reading rate"),
        (lambda: FieldSensor(constant, rate_hz=5000.0), "reading rate"),
        (lambda: FieldSensor(constant, ReadingNoise(0.1)), "Generator"),
    ],
)
def test_impossible_sensors_are_refused_by_name(make, word):
    with pytest.raises(SensorSpecError, match=word):
        make()


@pytest.mark.parametrize(
    "changes, flag",
    [
        (dict(reading_noise_rel=-0.1), "--reading-noise-rel"),
        (dict(reading_noise_abs=math.inf), "--reading-noise-abs"),
        (dict(reading_noise_tau_s=-2.0), "--reading-noise-tau-s"),
        (dict(reading_rate_hz=1e4), "--reading-rate-hz"),
        (dict(reading_seed=-1), "--reading-seed"),
    ],
)
def test_a_description_s_bad_sensor_is_named_by_its_flag(changes, flag):
    with pytest.raises(VehicleDescriptionError, match=flag):
        VehicleDescription(**changes).validate()
