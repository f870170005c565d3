"""The wind triangle: the one-aircraft float path gives the array path's bits."""

from __future__ import annotations

import numpy as np

from controllers import so3
from controllers.wind import WindTriangleFilter, wind_triangle, wind_triangle_one


def _bits(x) -> bytes:
    return np.asarray(x, dtype=float).tobytes()


def _samples(k: int = 400, seed: int = 2):
    rng = np.random.default_rng(seed)
    R = so3.exp(rng.normal(scale=1.0, size=(k, 3)))
    v = rng.normal(scale=30.0, size=(k, 3))
    V = rng.uniform(-5.0, 60.0, k)
    # edge cases: NaN and infinite inputs, zero and negative airspeed, a down part that cancels
    v[0, 1], V[1], V[2], V[3] = np.nan, np.nan, 0.0, -1.0
    v[4, 2], R[5, 0, 0], V[6] = np.inf, np.inf, np.inf
    v[7] = 25.0 * R[7, :, 0]
    V[7] = 25.0
    return v, R, V


def test_one_aircraft_floats_equal_the_array_form_bitwise():
    v, R, V = _samples()
    batch = wind_triangle(v, R, V)
    for i in range(len(V)):
        one = wind_triangle_one(v[i], R[i], float(V[i]))
        assert _bits(one) == _bits(batch[i]), i
        assert _bits(one) == _bits(wind_triangle(v[i], R[i], V[i])), i
        assert _bits(wind_triangle_one(v[i].tolist(), R[i].tolist(), float(V[i]))) == _bits(one)
    assert np.signbit(batch[7, 2]) == np.signbit(wind_triangle_one(v[7], R[7], 25.0)[2])


def test_filter_float_path_equals_the_array_path_bitwise():
    """Samples as float64 arrays take the float path; the same as lists take the array path."""
    v, R, V = _samples(seed=5)
    fast, general = WindTriangleFilter(tau_s=3.0), WindTriangleFilter(tau_s=3.0)
    for i in range(len(V)):
        t = 0.04 * i - (0.1 if i == 20 else 0.0)  # one sample back in time
        a = fast.update(t, v[i], R[i], float(V[i]))
        b = general.update(t, v[i].tolist(), R[i].tolist(), V[i].tolist())
        assert (a is None) == (b is None)
        if a is not None:
            assert _bits(a) == _bits(b), i
    assert fast.update(float("nan"), v[10], R[10], 30.0) is not None  # NaN time: kept


def test_filter_low_pass_closed_form():
    R = np.eye(3)
    f = WindTriangleFilter(tau_s=10.0)
    assert f.estimate is None
    assert f.update(0.0, np.array([32.0, 4.0, 1.0]), R, 30.0).tolist() == [2.0, 4.0, 0.0]
    # dt = 2.5 s: a = 0.25 of the way to the new sample (0, 0, 0)
    assert f.update(2.5, np.array([30.0, 0.0, 0.0]), R, 30.0).tolist() == [1.5, 3.0, 0.0]
    est = f.estimate
    est[0] = 99.0  # a copy: the filter's state is its own
    assert f.estimate.tolist() == [1.5, 3.0, 0.0]
