"""The airspeed hold (DESIGN.md section 6.6): the constant airspeed the paper assumes, by thrust.

In PX4 rate-offboard, thrust is raw throttle in [0, 1] (TECS does not run), so the hold is a PI
on the airspeed error plus a sin(gamma) feed-forward, vectorised over the aircraft of a swarm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class AirspeedHoldGains:
    """Gains of the airspeed hold; thrust is raw throttle (PX4 rate offboard bypasses TECS).

    thrust = trim_thrust + k_climb sin(gamma) + kp e + ki integral(e), e = V_cmd - V, in
    [thrust_min, thrust_max]. Defaults from JSBSim's c172x trim at 30 m/s, 3000 ft: throttle 0.588
    level, 0.724 / 0.833 / 0.959 at gamma 2 / 4 / 6 deg, i.e. about 3.6 per unit sin(gamma).
    """

    kp_per_mps: float = 0.15
    ki_per_mps_s: float = 0.04
    k_climb: float = 3.6
    trim_thrust: float = 0.588
    thrust_min: float = 0.0
    thrust_max: float = 1.0

    def __post_init__(self) -> None:
        for name in ("kp_per_mps", "ki_per_mps_s", "k_climb"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"AirspeedHoldGains.{name} must be finite and >= 0, got {value}")
        if not (0.0 <= self.thrust_min < self.thrust_max <= 1.0):
            raise ValueError(
                f"thrust limits must satisfy 0 <= min < max <= 1, got "
                f"{self.thrust_min}, {self.thrust_max}"
            )
        if not (self.thrust_min <= self.trim_thrust <= self.thrust_max):
            raise ValueError(
                f"trim_thrust {self.trim_thrust} outside [{self.thrust_min}, {self.thrust_max}]"
            )


class AirspeedHold:
    """PI airspeed hold with a climb feed-forward, vectorised over n aircraft (DESIGN.md 6.6).

    State: one integrator per aircraft (throttle units). Anti-windup: the integrator does not grow
    while the output is saturated in the error's direction, and it is clamped to the thrust span.
    A row whose airspeed or gamma is not finite (or that is not `active`) keeps its integrator and
    gets trim plus whatever feed-forward is finite.
    """

    def __init__(self, n: int, gains: AirspeedHoldGains | None = None) -> None:
        if int(n) != n or n < 1:
            raise ValueError(f"AirspeedHold needs n >= 1 aircraft, got {n}")
        self.gains = AirspeedHoldGains() if gains is None else gains
        self._n = int(n)
        self._i = np.zeros(self._n)

    @property
    def n(self) -> int:
        return self._n

    @property
    def integrator(self) -> np.ndarray:
        """A copy of the integrator, throttle units, (n,)."""
        return self._i.copy()

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Zero the integrator of every aircraft, or of those where mask is True."""
        if mask is None:
            self._i[:] = 0.0
        else:
            self._i[np.broadcast_to(np.asarray(mask, dtype=bool), (self._n,))] = 0.0

    def update(
        self,
        dt_s: float,
        airspeed_mps: np.ndarray,
        airspeed_cmd_mps: np.ndarray | float,
        gamma_rad: np.ndarray,
        active: np.ndarray | None = None,
    ) -> np.ndarray:
        """Advance the integrator by dt_s and return thrust (n,) in [thrust_min, thrust_max]."""
        if not (np.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s}")
        gn = self.gains
        shape = (self._n,)

        def arr(name: str, x) -> np.ndarray:
            a = np.asarray(x, dtype=float)
            if a.shape == shape:
                return a
            try:
                return np.broadcast_to(a, shape)
            except ValueError:
                raise ValueError(f"{name} must broadcast to {shape}, got {a.shape}") from None

        V = arr("airspeed_mps", airspeed_mps)
        V_cmd = arr("airspeed_cmd_mps", airspeed_cmd_mps)
        gam = arr("gamma_rad", gamma_rad)
        act = (
            np.ones(shape, bool)
            if active is None
            else np.broadcast_to(np.asarray(active, bool), shape)
        )
        e = V_cmd - V
        ok = np.isfinite(e) & act
        e = np.where(ok, e, 0.0)
        ff = np.where(
            np.isfinite(gam), gn.k_climb * np.sin(np.where(np.isfinite(gam), gam, 0.0)), 0.0
        )
        base = gn.trim_thrust + ff
        u_now = base + gn.kp_per_mps * e + self._i
        sat_hi = (u_now >= gn.thrust_max) & (e > 0.0)
        sat_lo = (u_now <= gn.thrust_min) & (e < 0.0)
        grow = ok & ~sat_hi & ~sat_lo
        span = gn.thrust_max - gn.thrust_min
        self._i = np.clip(
            np.where(grow, self._i + gn.ki_per_mps_s * e * dt_s, self._i), -span, span
        )
        u = base + gn.kp_per_mps * e + self._i
        return np.clip(u, gn.thrust_min, gn.thrust_max)
