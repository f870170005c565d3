"""Geodetic (WGS-84 latitude, longitude, height above the ellipsoid) <-> local NED about an origin.

A thin, typed face on pymap3d (a well-kept, pure-Python geodesy library), so that the vehicle side
and the bridge convert the same way. Vectorised: arrays of any matching shape.
"""

from __future__ import annotations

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


def ned_from_geodetic(lat_deg, lon_deg, alt_m, origin: GeodeticOrigin) -> np.ndarray:
    """Local NED position in metres of geodetic points, (...) x3 -> (..., 3)."""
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
