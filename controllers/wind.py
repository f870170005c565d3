"""The wind estimate the guidance flies with, when the autopilot sends none: the wind triangle.

The air-relative velocity of a fixed-wing aircraft is its airspeed along (nearly) its body x-axis,
so the wind is what the ground velocity has beyond it (the velocity of the air, NED):

    wind = v_ned - V_a x_B,  its horizontal part (the vertical one is mostly alpha, not air)

`wind_triangle` is that, vectorised; `WindTriangleFilter` low-passes it per aircraft (the angle of
attack and the sideslip put about V_a sin(alpha) of bias into one sample, turning with the
heading, so that an orbit averages it out). A row without a usable airspeed or attitude is NaN:
the conversion is then ground-relative for it (controllers.fixed_wing's `air_fallback`).
"""

from __future__ import annotations

import numpy as np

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


class WindTriangleFilter:
    """A first-order low-pass of `wind_triangle` for one aircraft (tau WIND_TRIANGLE_TAU_S)."""

    def __init__(self, tau_s: float = WIND_TRIANGLE_TAU_S) -> None:
        if not (np.isfinite(tau_s) and tau_s > 0.0):
            raise ValueError(f"tau_s must be finite and > 0, got {tau_s}")
        self.tau_s = float(tau_s)
        self._w: np.ndarray | None = None
        self._t_s = -np.inf

    @property
    def estimate(self) -> np.ndarray | None:
        """The filtered wind (3,), or None before the first usable sample."""
        return None if self._w is None else self._w.copy()

    def update(self, t_s: float, vel_ned_mps, R_ned_frd, airspeed_mps: float) -> np.ndarray | None:
        """Take one sample at t_s; returns the estimate (None while there is none)."""
        w = wind_triangle(vel_ned_mps, R_ned_frd, airspeed_mps)
        if not np.all(np.isfinite(w)) or not np.isfinite(t_s):
            return self.estimate
        if self._w is None or t_s <= self._t_s:
            if self._w is None:
                self._w = w
            self._t_s = max(self._t_s, t_s)
            return self.estimate
        a = min(1.0, (t_s - self._t_s) / self.tau_s)
        self._w = self._w + a * (w - self._w)
        self._t_s = t_s
        return self.estimate
