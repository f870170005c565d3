"""Geodetic (WGS-84 latitude, longitude, height above the ellipsoid) <-> local NED about an origin.

A thin, typed face on pymap3d (a well-kept, pure-Python geodesy library), so that the vehicle side
and the bridge convert the same way. Vectorised: arrays of any matching shape.

Speed: one point given as three Python floats (what an FDM or a decoded message holds) takes a
fast path in `ned_from_geodetic`: pymap3d's own formulas (geodetic2ecef of the point and of the
origin, their difference rotated into the origin's tangent plane) written out on floats, with the
origin's part cached. It is the same arithmetic in the same order (numpy's hypot, where Python's
would round differently), so it returns the same bits as pymap3d at a tenth of the cost.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import pymap3d


@dataclass(frozen=True, slots=True)
class GeodeticOrigin:
    """The origin of a local NED frame: latitude and longitude in degrees, altitude in metres."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.lat_deg) and -90.0 < self.lat_deg < 90.0):
            raise ValueError(f"origin latitude must be in (-90, 90) deg, got {self.lat_deg}")
        if not (np.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 360.0):
            raise ValueError(f"origin longitude must be in [-180, 360] deg, got {self.lon_deg}")
        if not np.isfinite(self.alt_m):
            raise ValueError(f"origin altitude must be finite, got {self.alt_m}")

    @classmethod
    def parse(cls, text: str) -> GeodeticOrigin:
        """From 'LAT,LON,ALT' (degrees, degrees, metres); ValueError naming the text otherwise."""
        try:
            lat, lon, alt = (float(v) for v in text.split(","))
        except ValueError:
            raise ValueError(
                f"origin {text!r}: expected LAT,LON,ALT in degrees and metres"
            ) from None
        return cls(lat, lon, alt)


WGS84_A_M = 6378137.0
"""WGS-84 semi-major axis (pymap3d's Ellipsoid 'wgs84')."""
WGS84_B_M = 6356752.31424518
"""WGS-84 semi-minor axis (pymap3d's Ellipsoid 'wgs84')."""


_A2 = WGS84_A_M**2
_B2_OVER_A2 = (WGS84_B_M / WGS84_A_M) ** 2
"""a**2 and (b / a)**2 of pymap3d's geodetic2ecef, evaluated once (the same expressions)."""


def _ecef_wgs84(lat_rad: float, lon_rad: float, alt_m: float) -> tuple[float, float, float]:
    """pymap3d.geodetic2ecef on floats (radians), WGS-84, the same operations in the same order."""
    clat, slat = math.cos(lat_rad), math.sin(lat_rad)
    N = _A2 / float(np.hypot(WGS84_A_M * clat, WGS84_B_M * slat))
    x = (N + alt_m) * clat * math.cos(lon_rad)
    y = (N + alt_m) * clat * math.sin(lon_rad)
    z = (N * _B2_OVER_A2 + alt_m) * slat
    return x, y, z


@functools.lru_cache(maxsize=64)
def _origin_terms(lat0_deg: float, lon0_deg: float, alt0_m: float) -> tuple[float, ...]:
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    x0, y0, z0 = _ecef_wgs84(lat0, lon0, alt0_m)
    return x0, y0, z0, math.sin(lat0), math.cos(lat0), math.sin(lon0), math.cos(lon0)


_last_origin: list = [None, None]
"""The last origin `_ned_one` was given and its terms: a frozen GeodeticOrigin is the same
origin while it is the same object (one per run), which saves the cache's key on every point."""


def _ned_one(lat_deg: float, lon_deg: float, alt_m: float, origin: GeodeticOrigin) -> np.ndarray:
    if origin is _last_origin[0]:
        terms = _last_origin[1]
    else:
        terms = _origin_terms(float(origin.lat_deg), float(origin.lon_deg), float(origin.alt_m))
        _last_origin[:] = origin, terms
    x0, y0, z0, slat0, clat0, slon0, clon0 = terms
    x1, y1, z1 = _ecef_wgs84(math.radians(lat_deg), math.radians(lon_deg), alt_m)
    u, v, w = x1 - x0, y1 - y0, z1 - z0
    # pymap3d.uvw2enu, then NED = (north, east, -up)
    t = clon0 * u + slon0 * v
    east = -slon0 * u + clon0 * v
    up = clat0 * t + slat0 * w
    north = -slat0 * t + clat0 * w
    return np.array([north, east, -up])


def ned_from_geodetic(lat_deg, lon_deg, alt_m, origin: GeodeticOrigin) -> np.ndarray:
    """Local NED position in metres of geodetic points, (...) x3 -> (..., 3)."""
    if (
        isinstance(lat_deg, float)
        and isinstance(lon_deg, float)
        and isinstance(alt_m, float)
        and math.isfinite(lat_deg + lon_deg + alt_m)
    ):
        return _ned_one(lat_deg, lon_deg, alt_m, origin)
    n, e, d = pymap3d.geodetic2ned(
        np.asarray(lat_deg, float),
        np.asarray(lon_deg, float),
        np.asarray(alt_m, float),
        origin.lat_deg,
        origin.lon_deg,
        origin.alt_m,
    )
    return np.stack(np.broadcast_arrays(n, e, d), axis=-1).astype(float)


def geodetic_from_ned(
    pos_ned_m, origin: GeodeticOrigin
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat_deg, lon_deg, alt_m) of local NED points, (..., 3) -> three (...) arrays."""
    p = np.asarray(pos_ned_m, dtype=float)
    lat, lon, alt = pymap3d.ned2geodetic(
        p[..., 0], p[..., 1], p[..., 2], origin.lat_deg, origin.lon_deg, origin.alt_m
    )
    return np.asarray(lat, float), np.asarray(lon, float), np.asarray(alt, float)
