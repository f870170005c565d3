"""The airspeed hold (DESIGN.md section 6.6): the constant airspeed the paper assumes, by thrust.

In PX4 rate-offboard, thrust is raw throttle in [0, 1] (TECS does not run), so the outer loop
does the throttle half of total-energy control (TECS, Lambregts 1983) itself: throttle answers the
total specific energy rate demand, V (g sin(gamma_c) + V_dot_c) with V_dot_c from the speed error,
as feed-forwards (the commanded flight path, the induced drag of n > 1) and a PI on the airspeed
error, vectorised over the aircraft of a swarm. The pitch half (the energy balance, speed priority
below the minimum airspeed) is the flight-path bound that the coordinator gives the conversion
(controllers.steering.energy_gamma_bounds).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class AirspeedHoldGains:
    """Gains of the airspeed hold; thrust is raw throttle (PX4 rate offboard bypasses TECS).

    thrust = trim_thrust + k_climb sin(gamma) + k_induced (n^2 - 1) + kp e + ki integral(e),
    e = V_cmd - V, in [thrust_min, thrust_max]. Defaults from JSBSim's c172x trim at 30 m/s,
    3000 ft: throttle 0.588 level, 0.724 / 0.833 / 0.959 at gamma 2 / 4 / 6 deg, i.e. about 3.6
    per unit sin(gamma). k_induced: the induced drag goes with n^2 at a given airspeed; at the
    c172x's trim alpha it is roughly a third of the drag, so (n^2 - 1) costs about 0.2 of throttle
    per unit (an estimate from the drag split, not a trim measurement). climb_reserve: the
    throttle `climb_available_rad` keeps back for the PI (the c172x table's 0.1).
    """

    kp_per_mps: float = 0.10
    ki_per_mps_s: float = 0.005
    k_climb: float = 3.6
    k_induced: float = 0.2
    trim_thrust: float = 0.588
    thrust_min: float = 0.0
    thrust_max: float = 1.0
    climb_reserve: float = 0.1

    def __post_init__(self) -> None:
        for name in ("kp_per_mps", "ki_per_mps_s", "k_climb", "k_induced", "climb_reserve"):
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

    def feed_forward(self, gamma_rad: np.ndarray, load_factor: np.ndarray | None = None):
        """trim + k_climb sin(gamma) + k_induced (n^2 - 1), each term only where finite."""
        gn = self.gains
        gam = np.asarray(gamma_rad, dtype=float)
        ok = np.isfinite(gam)
        if ok.all():  # (each np.where would select every element)
            ff = gn.trim_thrust + gn.k_climb * np.sin(gam)
        else:
            ff = gn.trim_thrust + np.where(ok, gn.k_climb * np.sin(np.where(ok, gam, 0.0)), 0.0)
        if load_factor is not None:
            n = np.asarray(load_factor, dtype=float)
            okn = np.isfinite(n)
            if okn.all():
                ff = ff + gn.k_induced * (n**2 - 1.0)
            else:
                ff = ff + np.where(okn, gn.k_induced * (np.where(okn, n, 1.0) ** 2 - 1.0), 0.0)
        return ff

    def climb_available_rad(self, load_factor: np.ndarray) -> np.ndarray:
        """The flight-path angle the thrust left after the level-flight and turn feed-forwards
        and the reserve can hold at the commanded airspeed:
        asin((thrust_max - climb_reserve - ff(0, n)) / k_climb). The reserve is throttle kept
        for the speed loop in a climb at this bound (none: the feed-forward alone is then at
        the stop, and any speed deficit holds it there)."""
        gn = self.gains
        if gn.k_climb <= 0.0:
            return np.full(np.shape(load_factor), np.pi / 2)
        margin = (
            gn.thrust_max
            - gn.climb_reserve
            - self.feed_forward(np.zeros(np.shape(load_factor)), load_factor)
        )
        return np.arcsin((margin / gn.k_climb).clip(-1.0, 1.0))

    def update(
        self,
        dt_s: float,
        airspeed_mps: np.ndarray,
        airspeed_cmd_mps: np.ndarray | float,
        gamma_rad: np.ndarray,
        active: np.ndarray | None = None,
        load_factor: np.ndarray | None = None,
    ) -> np.ndarray:
        """Advance the integrator by dt_s and return thrust (n,) in [thrust_min, thrust_max].

        gamma_rad: the flight path to feed forward (the commanded one); load_factor: the
        commanded n for the induced-drag feed-forward (None: level, n = 1)."""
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
        # one commanded airspeed: a float, subtracted as the broadcast array would be
        V_cmd = (
            airspeed_cmd_mps
            if type(airspeed_cmd_mps) is float
            else arr("airspeed_cmd_mps", airspeed_cmd_mps)
        )
        gam = arr("gamma_rad", gamma_rad)
        if active is None:
            act = np.ones(shape, bool)
        else:
            act = np.asarray(active, bool)
            if act.shape != shape:
                act = np.broadcast_to(act, shape)
        e = V_cmd - V
        ok = np.isfinite(e) & act
        e = np.where(ok, e, 0.0)
        base = self.feed_forward(
            gam, None if load_factor is None else arr("load_factor", load_factor)
        )
        u_now = base + gn.kp_per_mps * e + self._i
        sat_hi = (u_now >= gn.thrust_max) & (e > 0.0)
        sat_lo = (u_now <= gn.thrust_min) & (e < 0.0)
        grow = ok & ~sat_hi & ~sat_lo
        span = gn.thrust_max - gn.thrust_min
        self._i = np.where(grow, self._i + gn.ki_per_mps_s * e * dt_s, self._i).clip(-span, span)
        u = base + gn.kp_per_mps * e + self._i
        return u.clip(gn.thrust_min, gn.thrust_max)
