"""controllers/geodesy.py: the one-point fast path returns pymap3d's bits; round trips."""

from __future__ import annotations

import numpy as np
import pymap3d
import pytest

from controllers.geodesy import GeodeticOrigin, geodetic_from_ned, ned_from_geodetic

ORIGINS = [
    GeodeticOrigin(47.397742, 8.545594, 488.0),
    GeodeticOrigin(-33.9, 151.2, 10.0),
    GeodeticOrigin(0.0, 0.0, 0.0),
    GeodeticOrigin(89.5, -179.0, 5000.0),
]


@pytest.mark.parametrize("origin", ORIGINS)
def test_one_point_equals_pymap3d_and_the_batch_bitwise(origin):
    rng = np.random.default_rng(2)
    lat = origin.lat_deg + rng.uniform(-0.05, 0.05, 300)
    lon = origin.lon_deg + rng.uniform(-0.05, 0.05, 300)
    alt = origin.alt_m + rng.uniform(-400.0, 3000.0, 300)
    batch = ned_from_geodetic(lat, lon, alt, origin)
    for i in range(len(lat)):
        one = ned_from_geodetic(float(lat[i]), float(lon[i]), float(alt[i]), origin)
        ref = pymap3d.geodetic2ned(
            lat[i], lon[i], alt[i], origin.lat_deg, origin.lon_deg, origin.alt_m
        )
        assert one.shape == (3,)
        assert np.array_equal(one, np.array(ref, dtype=float)), i
        assert np.array_equal(one, batch[i]), i


def test_round_trip_and_known_offsets():
    o = ORIGINS[0]
    ned = np.array([1234.5, -678.9, -300.0])
    lat, lon, alt = geodetic_from_ned(ned, o)
    back = ned_from_geodetic(float(lat), float(lon), float(alt), o)
    assert np.allclose(back, ned, atol=1e-6)
    # 300 m straight up is 300 m of height and (almost) nothing else
    up = ned_from_geodetic(o.lat_deg, o.lon_deg, o.alt_m + 300.0, o)
    assert np.allclose(up, [0.0, 0.0, -300.0], atol=1e-6)


def test_non_finite_one_point_goes_the_batch_way():
    out = ned_from_geodetic(float("nan"), 8.5, 400.0, ORIGINS[0])
    assert out.shape == (3,) and np.all(np.isnan(out))


def test_alternating_origins_each_get_their_own_terms():
    """The one-point path remembers the last origin object: switching between origins (and to an
    equal one that is another object) never lends one origin's terms to another."""
    lat, lon, alt = 47.4, 8.55, 900.0
    arrays = (np.array(lat), np.array(lon), np.array(alt))  # the pymap3d way
    want = [ned_from_geodetic(*arrays, o) for o in ORIGINS]
    copies = [GeodeticOrigin(o.lat_deg, o.lon_deg, o.alt_m) for o in ORIGINS]
    for _ in range(2):
        for k in range(len(ORIGINS)):
            assert np.array_equal(ned_from_geodetic(lat, lon, alt, ORIGINS[k]), want[k])
            assert np.array_equal(ned_from_geodetic(lat, lon, alt, copies[k]), want[k])
