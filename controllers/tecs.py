"""Total-energy control's protections (DESIGN.md section 6.6), shared by the outer loop
(controllers.coordinator) and the stand-in vehicle's HOLD (aircraft.flight_stack).

TECS (Lambregts 1983) controls the total specific energy E = g h + V^2 / 2 with the throttle and
the balance B = g h - V^2 / 2 with the pitch. Its rate, divided by g V, is a flight-path angle:
E_dot / (g V) = sin(gamma) + V_dot / g. The pieces here are those that PX4's TECS
(src/lib/tecs/TECS.cpp) and ArduPilot's (libraries/AP_TECS/AP_TECS.cpp) put around that core,
written for this project's vectorised loops (one row per aircraft):

- `AirspeedFilter`: a second-order complementary filter of the airspeed, its measurement at low
  frequency and the inertial along-track acceleration at high frequency (ArduPilot's
  _update_speed: crossover TECS_SPD_OMEGA, 2 rad/s by default; critically damped, so a step in
  the measurement reaches the estimate as 1 - (1 - omega t) e^(-omega t)). A gust moves the
  measured airspeed by metres per second for a second; the aircraft's inertial speed does not.
- `UnderspeedLatch`: underspeed detection with latching and hysteresis: set below v_min, held
  until the filtered airspeed is back above v_min + hysteresis. While it is set the throttle is
  at its maximum and the pitch flies speed only (ArduPilot's _flags.underspeed: full throttle and
  SPDWEIGHT 2; PX4's underspeed ratio that blends in full throttle and speed priority).
- `DescentMonitor`: uncommanded-descent recovery: the total energy is short of its demand by more
  than `ste_error_j_per_kg` (200 J/kg, about 20 m, in both), still falling, with the throttle
  near its maximum, and not underspeed: throttle at its maximum and speed priority until the
  energy error is gone (PX4's _detect_uncommanded_descent, ArduPilot's _detect_bad_descent);
  the shortfall's height part at most the kinetic energy above v_min, as ArduPilot bounds it
  (`specific_energy_error`).
- `slew`: a throttle slew limit (ArduPilot's THR_SLEWRATE, 100 %/s by default; PX4's
  FW_THR_SLEW_MAX).
- `ste_rate_error`: the total specific energy rate error in flight-path units, the throttle's
  damping term: a downdraft at constant airspeed lowers sin(gamma) and is met with throttle;
  `lowpass` filters it (ArduPilot's 0.5 s) before it reaches the throttle.
- `TecsSettings`: the constants, from the airframe's guidance table (controllers.guidance);
  each defaults to off, so that a CoordinatorConfig built without an airframe flies as before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

G_MPS2 = 9.80665


@dataclass(frozen=True, slots=True)
class TecsSettings:
    """The TECS constants of one airframe (controllers/airframes.toml, [NAME.guidance]).

    airspeed_omega_rps: the complementary filter's crossover (0: the airspeed as measured).
    underspeed_hysteresis_mps: the latch clears above v_min + this.
    throttle_slew_per_s: the throttle's largest change per second (0: no limit).
    gamma_min_rad: the lower flight-path bound, above the idle glide (None: -gamma_max).
    k_ste_rate: throttle per unit of the energy-rate error in flight-path units, as a fraction of
      the climb feed-forward's k_climb (0: none).
    descent_ste_error_j_per_kg: the total-energy shortfall that starts descent recovery
      (0: no recovery).
    ste_rate_tau_s: the time constant of the first-order low-pass on the energy-rate error the
      damping acts on (0: none; ArduPilot's 0.5 s).
    """

    airspeed_omega_rps: float = 0.0
    underspeed_hysteresis_mps: float = 2.0
    throttle_slew_per_s: float = 0.0
    gamma_min_rad: float | None = None
    k_ste_rate: float = 0.0
    descent_ste_error_j_per_kg: float = 0.0
    ste_rate_tau_s: float = 0.0

    def __post_init__(self) -> None:
        for name in (
            "airspeed_omega_rps",
            "underspeed_hysteresis_mps",
            "throttle_slew_per_s",
            "k_ste_rate",
            "descent_ste_error_j_per_kg",
            "ste_rate_tau_s",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"TecsSettings.{name} must be finite and >= 0, got {value}")
        g = self.gamma_min_rad
        if g is not None and not (np.isfinite(g) and -np.pi / 2 < g < 0.0):
            raise ValueError(f"TecsSettings.gamma_min_rad must be in (-pi/2, 0) or None, got {g}")


def glide_gamma_min_rad(idle_glide_rad: float, margin_rad: float) -> float:
    """The lower flight-path bound: the idle glide (< 0) raised by a margin, so that the descent
    flown at the commanded airspeed leaves the speed loop throttle to take away."""
    if not (np.isfinite(idle_glide_rad) and idle_glide_rad < 0.0):
        raise ValueError(f"an idle glide angle must be finite and < 0 rad, got {idle_glide_rad}")
    if not (np.isfinite(margin_rad) and 0.0 <= margin_rad < -idle_glide_rad):
        raise ValueError(
            f"the glide margin must be in [0, {-idle_glide_rad:g}) rad, got {margin_rad}"
        )
    return float(idle_glide_rad + margin_rad)


class AirspeedFilter:
    """Second-order complementary airspeed filter, vectorised over n aircraft (module docstring).

    Per update: the inertial change is added first, V_p = V_est + dV_inertial, then with
    e = V_meas - V_p:  b += omega^2 e dt;  V_est = V_p + (b + 2 omega e) dt. b estimates the
    bias of the inertial rate (a wind that changes, an error of the acceleration), so a ramp in
    the measurement is followed without lag. V_dot_est is
    dV_inertial / dt + b. A row that is reset, or whose estimate is not finite, starts at its
    measurement with no bias; a row whose measurement is not finite coasts on the inertial part.
    """

    def __init__(self, n: int, omega_rps: float) -> None:
        if int(n) != n or n < 1:
            raise ValueError(f"AirspeedFilter needs n >= 1 aircraft, got {n}")
        if not (np.isfinite(omega_rps) and omega_rps > 0.0):
            raise ValueError(f"AirspeedFilter omega_rps must be finite and > 0, got {omega_rps}")
        self.omega_rps = float(omega_rps)
        self._v = np.full(int(n), np.nan)
        self._b = np.zeros(int(n))
        self._vdot = np.zeros(int(n))

    @property
    def airspeed_mps(self) -> np.ndarray:
        return self._v.copy()

    @property
    def airspeed_rate_mps2(self) -> np.ndarray:
        """The filtered airspeed's rate of change, m/s^2, (n,)."""
        return self._vdot.copy()

    def update(
        self,
        dt_s: float,
        airspeed_mps: np.ndarray,
        inertial_dv_mps: np.ndarray,
        reset: np.ndarray | None = None,
    ) -> np.ndarray:
        """Advance by dt_s: the measured airspeed and the inertial along-track speed change
        since the last update (m/s, not a rate: a report that arrives late brings all of it).
        Returns the estimate (n,)."""
        if not (np.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s}")
        w = self.omega_rps
        vm = np.asarray(airspeed_mps, dtype=float)
        dv = np.nan_to_num(np.asarray(inertial_dv_mps, dtype=float), nan=0.0)
        fresh = ~np.isfinite(self._v)
        if reset is not None:
            fresh = fresh | np.asarray(reset, dtype=bool)
        predicted = self._v + dv
        e = vm - predicted
        e = np.where(np.isfinite(e), e, 0.0)
        b = self._b + w * w * e * dt_s
        v = predicted + (b + 2.0 * w * e) * dt_s
        self._v = np.where(fresh, vm, v)
        self._b = np.where(fresh, 0.0, b)
        self._vdot = np.where(fresh, 0.0, (dv / dt_s if dt_s > 0.0 else 0.0) + self._b)
        return self._v.copy()


class UnderspeedLatch:
    """Underspeed detection with latching and hysteresis, (n,) bool (module docstring).

    Set where the airspeed is below v_min; cleared where it is above v_min + hysteresis; held in
    between. An unknown airspeed (NaN) changes nothing; `reset` rows clear."""

    def __init__(self, n: int) -> None:
        if int(n) != n or n < 1:
            raise ValueError(f"UnderspeedLatch needs n >= 1 aircraft, got {n}")
        self._on = np.zeros(int(n), dtype=bool)

    @property
    def active(self) -> np.ndarray:
        return self._on.copy()

    def update(
        self,
        airspeed_mps: np.ndarray,
        v_min_mps: float,
        hysteresis_mps: float,
        reset: np.ndarray | None = None,
    ) -> np.ndarray:
        if not (np.isfinite(hysteresis_mps) and hysteresis_mps >= 0.0):
            raise ValueError(f"hysteresis_mps must be finite and >= 0, got {hysteresis_mps}")
        V = np.asarray(airspeed_mps, dtype=float)
        below = V < v_min_mps  # False for NaN
        above = V > v_min_mps + hysteresis_mps
        self._on = (self._on | below) & ~above
        if reset is not None:
            self._on &= ~np.asarray(reset, dtype=bool)
        return self._on.copy()


def specific_energy_error(
    height_ref_m: np.ndarray,
    height_m: np.ndarray,
    airspeed_cmd_mps,
    airspeed_mps: np.ndarray,
    v_min_mps: float | None = None,
) -> np.ndarray:
    """The total specific energy's shortfall, J/kg: g (h_ref - h) + (V_cmd^2 - V^2) / 2.

    With v_min_mps, the potential part is at most the kinetic energy above v_min,
    max((V^2 - v_min^2) / 2, 0), as ArduPilot bounds its STE error (AP_TECS.cpp,
    _update_throttle_with_airspeed: SPE_err_max = max(SKE_est - TASmin^2 / 2, 0)): height the
    aircraft could only regain by pitching below v_min is not counted, so the whole shortfall
    is at most (V_cmd^2 - v_min^2) / 2 while V >= v_min."""
    V = np.asarray(airspeed_mps, dtype=float)
    Vc = np.asarray(airspeed_cmd_mps, dtype=float)
    spe = G_MPS2 * (np.asarray(height_ref_m, dtype=float) - np.asarray(height_m, dtype=float))
    if v_min_mps is not None:
        with np.errstate(invalid="ignore"):
            spe = np.minimum(spe, np.maximum(0.5 * (V * V - v_min_mps * v_min_mps), 0.0))
    return spe + 0.5 * (Vc * Vc - V * V)


def ste_rate_error(
    sin_gamma_cmd: np.ndarray, climb_rate_mps: np.ndarray, airspeed_mps, airspeed_rate_mps2
) -> np.ndarray:
    """The total specific energy rate's error over g V (flight-path units):
    (sin(gamma_cmd) + 0) - (h_dot / V + V_dot / g), the demand's speed rate taken as zero (the
    speed loop's PI answers the speed error). NaN where V is not positive."""
    V = np.asarray(airspeed_mps, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        actual = np.asarray(climb_rate_mps) / np.where(V > 0.0, V, np.nan) + (
            np.asarray(airspeed_rate_mps2) / G_MPS2
        )
    return np.asarray(sin_gamma_cmd) - actual


class DescentMonitor:
    """Uncommanded-descent detection, (n,) bool (module docstring).

    Set where ste_error > threshold, ste_rate < 0, throttle >= 0.9 thrust_max and not
    underspeed; held while the error stays positive and the aircraft is not underspeed."""

    def __init__(self, n: int, threshold_j_per_kg: float) -> None:
        if int(n) != n or n < 1:
            raise ValueError(f"DescentMonitor needs n >= 1 aircraft, got {n}")
        if not (np.isfinite(threshold_j_per_kg) and threshold_j_per_kg > 0.0):
            raise ValueError(
                f"DescentMonitor threshold must be finite and > 0 J/kg, got {threshold_j_per_kg}"
            )
        self.threshold_j_per_kg = float(threshold_j_per_kg)
        self._on = np.zeros(int(n), dtype=bool)

    @property
    def active(self) -> np.ndarray:
        return self._on.copy()

    def update(
        self,
        ste_error_j_per_kg: np.ndarray,
        ste_rate_w_per_kg: np.ndarray,
        throttle: np.ndarray,
        thrust_max: float,
        underspeed: np.ndarray,
    ) -> np.ndarray:
        err = np.asarray(ste_error_j_per_kg, dtype=float)
        start = (
            (err > self.threshold_j_per_kg)
            & (np.asarray(ste_rate_w_per_kg, dtype=float) < 0.0)
            & (np.asarray(throttle, dtype=float) >= 0.9 * thrust_max)
        )
        us = np.asarray(underspeed, dtype=bool)
        self._on = (start | (self._on & (err > 0.0))) & ~us
        return self._on.copy()


def lowpass(previous: np.ndarray, value: np.ndarray, dt_s: float, tau_s: float) -> np.ndarray:
    """One step of a first-order low-pass of time constant tau_s: previous + a (value -
    previous), a = min(1, dt_s / tau_s) (tau 0: value as it is; a previous value that is not
    finite: value as it is). ArduPilot filters its STE rate error so, over 0.5 s (AP_TECS.cpp:
    STEdot_error = 2 dt STEdot_error + (1 - 2 dt) last), to keep accelerometer and gust noise
    off the throttle."""
    x = np.asarray(value, dtype=float)
    if tau_s <= 0.0:
        return x
    p = np.asarray(previous, dtype=float)
    a = min(1.0, dt_s / tau_s)
    return np.where(np.isfinite(p), p + a * (x - p), x)


def slew(previous: np.ndarray, target: np.ndarray, dt_s: float, rate_per_s: float) -> np.ndarray:
    """target moved toward from previous by at most rate_per_s dt_s (rate 0: no limit; a
    previous value that is not finite: target as it is)."""
    t = np.asarray(target, dtype=float)
    if rate_per_s <= 0.0:
        return t
    p = np.asarray(previous, dtype=float)
    step = rate_per_s * dt_s
    out = np.clip(t, p - step, p + step)
    return np.where(np.isfinite(p), out, t)


__all__ = [
    "G_MPS2",
    "AirspeedFilter",
    "DescentMonitor",
    "TecsSettings",
    "UnderspeedLatch",
    "glide_gamma_min_rad",
    "lowpass",
    "slew",
    "specific_energy_error",
    "ste_rate_error",
]
