"""The wind estimate the guidance flies with, when the autopilot sends none: the wind triangle.

The air-relative velocity of a fixed-wing aircraft is its airspeed along (nearly) its body x-axis,
so the wind is what the ground velocity has beyond it (the velocity of the air, NED):

    wind = v_ned - V_a x_B,  its horizontal part (the vertical one is mostly alpha, not air)

`wind_triangle` is that, vectorised; `WindTriangleFilter` low-passes it per aircraft (the angle of
attack and the sideslip put about V_a sin(alpha) of bias into one sample, turning with the
heading, so that an orbit averages it out). A row without a usable airspeed or attitude is NaN:
the conversion is then ground-relative for it (controllers.fixed_wing's `air_fallback`).

Speed: the filter takes one aircraft's sample per outer-loop tick, so a sample given as float64
arrays (3,), (3, 3) and a float airspeed is computed on Python floats (`wind_triangle_one`), and
the low-pass too: the same operations in the same order as the array code (numpy's float64
arithmetic is IEEE, as Python's is), so the same bits, without a dozen numpy calls per tick.
"""

from __future__ import annotations

import math

import numpy as np

from controllers.vec import is_f64

WIND_TRIANGLE_TAU_S = 10.0
"""Time constant of the wind-triangle low-pass: about half an orbit at the bank limit."""


def wind_triangle(vel_ned_mps, R_ned_frd, airspeed_mps) -> np.ndarray:
    """(..., 3), (..., 3, 3), (...) -> (..., 3): v_ned - V_a x_B with its down part zeroed.

    NaN where any input is not finite or the airspeed is not positive."""
    v = np.asarray(vel_ned_mps, dtype=float)
    R = np.asarray(R_ned_frd, dtype=float)
    Va = np.asarray(airspeed_mps, dtype=float)
    with np.errstate(invalid="ignore"):
        w = v - Va[..., None] * R[..., :, 0]
        ok = np.isfinite(w).all(axis=-1) & (Va > 0.0)
        w = w * np.array([1.0, 1.0, 0.0])
    return np.where(ok[..., None], w, np.nan)


_NAN3 = (math.nan, math.nan, math.nan)


def wind_triangle_one(vel_ned_mps, R_ned_frd, airspeed_mps: float) -> tuple[float, float, float]:
    """`wind_triangle` of one aircraft on floats: vel (3,) and R_ned_frd (3, 3) float64 arrays
    (or nested sequences of floats), a float airspeed -> (north, east, 0.0) or three NaN.

    The same operations as the array form, element by element: v - V_a x_B, then the down part
    times 0.0 (which keeps the array form's signed zero)."""
    vn, ve, vd = vel_ned_mps.tolist() if isinstance(vel_ned_mps, np.ndarray) else vel_ned_mps
    r = R_ned_frd.tolist() if isinstance(R_ned_frd, np.ndarray) else R_ned_frd
    va = airspeed_mps
    wn, we, wd = vn - va * r[0][0], ve - va * r[1][0], vd - va * r[2][0]
    if math.isfinite(wn) and math.isfinite(we) and math.isfinite(wd) and va > 0.0:
        return wn, we, wd * 0.0
    return _NAN3


class WindTriangleFilter:
    """A first-order low-pass of `wind_triangle` for one aircraft (tau WIND_TRIANGLE_TAU_S)."""

    def __init__(self, tau_s: float = WIND_TRIANGLE_TAU_S) -> None:
        if not (np.isfinite(tau_s) and tau_s > 0.0):
            raise ValueError(f"tau_s must be finite and > 0, got {tau_s}")
        self.tau_s = float(tau_s)
        self._w: tuple[float, float, float] | None = None  # the estimate (north, east, down)
        self._t_s = -np.inf

    @property
    def estimate(self) -> np.ndarray | None:
        """The filtered wind (3,), or None before the first usable sample."""
        return None if self._w is None else np.array(self._w)

    def update(self, t_s: float, vel_ned_mps, R_ned_frd, airspeed_mps: float) -> np.ndarray | None:
        """Take one sample at t_s; returns the estimate (None while there is none)."""
        if (
            isinstance(airspeed_mps, float)
            and is_f64(vel_ned_mps, (3,))
            and is_f64(R_ned_frd, (3, 3))
        ):
            w = wind_triangle_one(vel_ned_mps, R_ned_frd, airspeed_mps)
        else:
            w = tuple(np.reshape(wind_triangle(vel_ned_mps, R_ned_frd, airspeed_mps), 3).tolist())
        if not (
            math.isfinite(w[0]) and math.isfinite(w[1]) and math.isfinite(w[2])
        ) or not math.isfinite(t_s):
            return self.estimate
        if self._w is None or t_s <= self._t_s:
            if self._w is None:
                self._w = w
            self._t_s = max(self._t_s, t_s)
            return self.estimate
        a = min(1.0, (t_s - self._t_s) / self.tau_s)
        (en, ee, ed), (wn, we, wd) = self._w, w
        self._w = (en + a * (wn - en), ee + a * (we - ee), ed + a * (wd - ed))
        self._t_s = t_s
        return self.estimate
