"""MIL-F-8785C Dryden turbulence at the height above the ground.

JSBSim's own milspec model evaluates MIL-F-8785C's scale lengths and intensities at the altitude
above *sea level* (FGWinds::Run passes `AltitudeASL` to `Turbulence`). The specification's
low-altitude model is a model of the ground's boundary layer: its height is the height above the
ground (the 20 ft wind W20 is measured 20 ft above it, and the vertical scale length L_w is that
height). At PX4's default home, 488 m above sea level, JSBSim therefore flies every aircraft in
the medium/high-altitude model: for "moderate" at 400 m above the ground its vertical gusts are
about 3.1 m/s RMS with a scale length of 533 m, where the specification gives 2.0 m/s and 376 m.
This module is the same Dryden model evaluated at the height above the ground; `Aircraft` feeds
it to JSBSim as a gust (`atmosphere/gust-*-fps`) and keeps JSBSim's own turbulence off.

The model (MIL-F-8785C section 3.7, with the discrete form of MIL-STD-1797A as Yeager 1998,
NASA CR-1998-206937, eqs. 30-32 give it):

- below 1000 ft above the ground: L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2 ft;
  sigma_w = 0.1 W20, sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4;
- above 2000 ft: L_u = L_v = L_w = 1750 ft and sigma_u = sigma_v = sigma_w at h from the
  probability-of-exceedance curves of MIL-F-8785C figure 7 (`POE_FPS`);
- between them: every sigma and L linear in h between the two models' values at 1000 and 2000 ft;
- h clipped below at 10 ft (the specification's 20 ft reference is its lower end).

Each component is a first-order Gauss-Markov process with correlation time L_u / V (u),
L_v / (2 V) (v) and L_w / (2 V) (w), V the true airspeed: the time constants of MIL-STD-1797A's
discrete Dryden form, discretised exactly (x <- a x + sigma sqrt(1 - a^2) n, a = exp(-dt / tau)),
so that the variance is sigma^2 at every step size. u lies along the mean wind's horizontal
direction (north in calm air), v 90 deg to its right, w down, as in the specification's
low-altitude model. The angular-rate components (p, q, r of the gust field) are not modelled:
JSBSim takes them only from its own turbulence.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from .properties import M_PER_FT

# MIL-F-8785C figure 7 (as digitised in JSBSim's FGWinds): RMS turbulence intensity in ft/s
# against altitude in ft, one row per probability-of-exceedance curve (index 1 to 7).
POE_ALT_FT = (500.0, 1750.0, 3750.0, 7500.0, 15000.0, 25000.0, 35000.0, 45000.0, 55000.0,
              65000.0, 75000.0, 80000.0)  # fmt: skip
POE_FPS = {
    1: (3.2, 2.2, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    2: (4.2, 3.6, 3.3, 1.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    3: (6.6, 6.9, 7.4, 6.7, 4.6, 2.7, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0),
    4: (8.6, 9.6, 10.6, 10.1, 8.0, 6.6, 5.0, 4.2, 2.7, 0.0, 0.0, 0.0),
    5: (11.8, 13.0, 16.0, 15.1, 11.6, 9.7, 8.1, 8.2, 7.9, 4.9, 3.2, 2.1),
    6: (15.6, 17.6, 23.0, 23.6, 22.1, 20.0, 16.0, 15.1, 12.1, 7.9, 6.2, 5.1),
    7: (18.7, 21.5, 28.4, 30.2, 30.7, 31.0, 25.2, 23.1, 17.5, 10.7, 8.4, 7.2),
}

LOW_FT = 1000.0  # top of the low-altitude model
HIGH_FT = 2000.0  # bottom of the medium/high-altitude model
HIGH_L_FT = 1750.0  # the Dryden scale length above HIGH_FT
MIN_H_FT = 10.0
MIN_AIRSPEED_MPS = 1.0  # the correlation times divide by V


def poe_sigma_fps(index: int, h_ft: float) -> float:
    """Figure 7's intensity (ft/s) of curve `index` at altitude h_ft, linear between its
    points and held at its ends."""
    return float(np.interp(h_ft, POE_ALT_FT, POE_FPS[index]))


Triple = tuple[float, float, float]


def scales(index: int, w20_mps: float, h_agl_m: float) -> tuple[Triple, Triple]:
    """((sigma_u, sigma_v, sigma_w) in m/s, (L_u, L_v, L_w) in m) at h_agl_m above the ground,
    for the probability-of-exceedance curve `index` and the wind 20 ft above the ground."""
    h = max(h_agl_m / M_PER_FT, MIN_H_FT)
    if h <= LOW_FT:
        return _low(w20_mps, h)
    if h >= HIGH_FT:
        return _high(index, h)
    (ls, ll), (hs, hl) = _band_ends(index, w20_mps)
    f = (h - LOW_FT) / (HIGH_FT - LOW_FT)
    return (
        tuple(a + f * (b - a) for a, b in zip(ls, hs, strict=True)),
        tuple(a + f * (b - a) for a, b in zip(ll, hl, strict=True)),
    )  # type: ignore[return-value]


def _low(w20_mps: float, h_ft: float):
    k = 0.177 + 0.000823 * h_ft
    sw = 0.1 * w20_mps
    su = sw / k**0.4
    lu = h_ft / k**1.2 * M_PER_FT
    return (su, su, sw), (lu, lu, h_ft * M_PER_FT)


@functools.cache
def _band_ends(index: int, w20_mps: float):
    """The two models' scales at the transition band's ends, 1000 and 2000 ft (formed once per
    level, not at every step of an aircraft in the band)."""
    return _low(w20_mps, LOW_FT), _high(index, HIGH_FT)


def _high(index: int, h_ft: float):
    s = poe_sigma_fps(index, h_ft) * M_PER_FT
    return (s, s, s), (HIGH_L_FT * M_PER_FT,) * 3


class DrydenGusts:
    """The gust velocity at one aircraft, advanced one physics step at a time.

    Args:
        index: MIL-F-8785C's probability-of-exceedance curve, 1 to 7 (3 light, 4 moderate,
            6 severe, the indices JSBSim documents).
        w20_mps: the wind 20 ft above the ground (MIL-F-8785C: 15, 30, 45 kt for light, moderate,
            severe), which sets the low-altitude intensity.
        seed: the random seed; the same seed gives the same gusts.
    """

    _BLOCK = 4096  # normal draws made at once, per component

    def __init__(self, index: int, w20_mps: float, seed: int) -> None:
        if index not in POE_FPS:
            raise ValueError(f"probability-of-exceedance index must be 1 to 7, got {index!r}")
        if not (math.isfinite(w20_mps) and w20_mps >= 0.0):
            raise ValueError(f"the wind at 20 ft must be finite and >= 0 m/s, got {w20_mps!r}")
        self.index = int(index)
        self.w20_mps = float(w20_mps)
        self._rng = np.random.default_rng(seed)
        self._draws: list[float] = []
        self._k = 0
        self._x = [0.0, 0.0, 0.0]  # the gust (u, v, w), m/s

    def _normals(self) -> list[float]:
        if self._k + 3 > len(self._draws):
            self._draws = self._rng.standard_normal(3 * self._BLOCK).tolist()
            self._k = 0
        k = self._k
        self._k = k + 3
        return self._draws[k : k + 3]

    def step(self, dt_s: float, h_agl_m: float, airspeed_mps: float) -> Triple:
        """Advance by dt_s at this height above the ground and true airspeed; the gust's
        (u, v, w) in m/s: along the mean wind, to its right, down."""
        sig, ls = scales(self.index, self.w20_mps, h_agl_m)
        v = max(airspeed_mps, MIN_AIRSPEED_MPS)
        n = self._normals()
        x = self._x
        for i, tau in enumerate((ls[0] / v, 0.5 * ls[1] / v, 0.5 * ls[2] / v)):
            a = math.exp(-dt_s / tau)
            x[i] = a * x[i] + sig[i] * math.sqrt(1.0 - a * a) * n[i]
        return x[0], x[1], x[2]


def wind_axis(wind_ned_mps) -> tuple[float, float]:
    """(cos, sin) of the azimuth toward which the mean wind blows (0 north, pi/2 east): the
    direction of the gust's u axis; north in calm air."""
    n, e = float(wind_ned_mps[0]), float(wind_ned_mps[1])
    azimuth = math.atan2(e, n) if n or e else 0.0
    return math.cos(azimuth), math.sin(azimuth)


def gust_ned(uvw_mps, axis: tuple[float, float]) -> Triple:
    """The gust (u along the mean wind, v to its right, w down) in NED, for the mean wind's
    `wind_axis` (cos, sin of its azimuth)."""
    c, s = axis
    u, v, w = uvw_mps
    return (c * u - s * v, s * u + c * v, w)
