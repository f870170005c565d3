"""The flight stack's parameters: PX4's or ArduPlane's names, each with bounds such that no
accepted value makes the aircraft unflyable (see _param_table); a value outside its bounds is
refused. `FlightParameters` holds their values for the flight stack's control loops, which read
them by key ("loss_timeout_s", "cruise_airspeed_mps", "loiter_radius_m", "roll.kp", ...).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from controllers.types import ParamSpec, Personality

from .modes import clip

logger = logging.getLogger("aircraft.flight_stack")  # the flight stack's log, whose part this is


@dataclass(frozen=True, slots=True)
class _Param:
    key: str
    px4: str
    ardupilot: str
    minimum: float
    maximum: float
    description: str

    def name_for(self, personality: Personality) -> str:
        """The parameter's name under a personality (PX4's or ArduPilot's)."""
        return {Personality.PX4: self.px4, Personality.ARDUPILOT: self.ardupilot}[personality]


AXES = ("roll", "pitch", "yaw")
GAIN_FIELDS = ("kp", "ki", "kff", "i_max", "tau")
_PX4_AXIS = {"roll": "FW_RR", "pitch": "FW_PR", "yaw": "FW_YR"}
_APM_AXIS = {"roll": "RLL_RATE", "pitch": "PTCH_RATE", "yaw": "YAW_RATE"}
_SUFFIX = {"kp": "P", "ki": "I", "kff": "FF", "i_max": "IMAX", "tau": "TAU"}

# Bounds of the rate-loop gains, as factors of the airframe's own value (the gains are in the
# airframe's units, normalised surface per rad/s at its reference dynamic pressure, so PX4's or
# ArduPlane's numbers cannot be copied). ArduPlane documents ranges up to about 4 x its default
# gains (RLL_RATE_P 0.08..0.35, default 0.08; RLL_RATE_I 0.01..0.6, default 0.15; RLL_RATE_FF
# 0..3, default 0.345); PX4's (FW_RR_P 0..10 and the like) start at 0, and zero gains are what
# makes a vehicle unflyable, so here every gain keeps at least 0.25 x its value. The pitch axis
# stops lower: above 1.5 x kp or 2 x ki c172x's elevator (clipped at 0.7, with hysteresis)
# limit-cycles in HOLD (FACTS.md: pitch gains of 20 and more limit-cycle).
# tests/aircraft/test_flight_stack.py flies every bound.
_GAIN_FACTORS = {
    "kp": {"roll": (0.25, 4.0), "pitch": (0.25, 1.5), "yaw": (0.25, 4.0)},
    "ki": {"roll": (0.25, 4.0), "pitch": (0.25, 2.0), "yaw": (0.25, 4.0)},
    "kff": {"roll": (0.25, 4.0), "pitch": (0.25, 4.0), "yaw": (0.25, 4.0)},
}
_I_MAX_MIN_FACTOR = 0.25  # integrator limit: 0.25 x the airframe's, up to the surface limit
_TAU_MAX_FACTOR, _TAU_MAX_FLOOR_S = 4.0, 0.1  # prefilter: 0 (none) to max(4 x, 0.1 s)
_LOSS_TIMEOUT_RANGE_S = (0.5, 5.0)
_LOITER_RADIUS_RANGE_M = (25.0, 1000.0)  # PX4's NAV_LOITER_RAD: min 25, max 1000
_BOUND_REL_TOL = 1e-6  # a PARAM_SET value is a float32: accept the bounds' float32 roundings


def _gain_bounds(
    axis: str, field: str, default: float, surface_limit: float
) -> tuple[float, float]:
    """[min, max] of one rate-loop gain of an airframe whose value is `default`."""
    if field == "i_max":
        return min(_I_MAX_MIN_FACTOR * default, surface_limit), surface_limit
    if field == "tau":
        return 0.0, max(_TAU_MAX_FACTOR * default, _TAU_MAX_FLOOR_S)
    lo, hi = _GAIN_FACTORS[field][axis]
    return lo * default, hi * default


def _param_table(airframe) -> list[_Param]:
    """Every parameter with its bounds, so that no accepted value makes the aircraft unflyable.

    - COM_OF_LOSS_T / GUID_TIMEOUT in [0.5, 5] s: PX4 allows 0..60 s (default 1), ArduPilot
      0.1..5 s (default 3). A stream may have 0.5 s gaps (PX4 wants more than 2 Hz), so a shorter
      timeout would drop a valid stream; beyond ArduPilot's 5 s a lost link would keep flying
      its last setpoint (a roll rate, say) long after either default has given up on it.
    - FW_AIRSPD_TRIM / AIRSPEED_CRUISE between the airframe's slowest HOLD airspeed and its
      fastest trim airspeed (PX4 keeps it between FW_AIRSPD_MIN and FW_AIRSPD_MAX).
    - NAV_LOITER_RAD / WP_LOITER_RAD in [25, 1000] m, PX4's range (a radius tighter than the
      turn the bank limit allows is raised when flown, see FlightStack._hold_radius_m).
    - The rate-loop gains: see _GAIN_FACTORS.
    """
    af = airframe
    table = [
        _Param(
            "loss_timeout_s",
            "COM_OF_LOSS_T",
            "GUID_TIMEOUT",
            *_LOSS_TIMEOUT_RANGE_S,
            "Setpoint loss timeout, s: after it without a setpoint, fall back to HOLD",
        ),
        _Param(
            "cruise_airspeed_mps",
            "FW_AIRSPD_TRIM",
            "AIRSPEED_CRUISE",
            af.min_cruise_airspeed_mps,
            af.max_trim_airspeed_mps,
            "Cruise (true) airspeed held in HOLD and when no thrust is commanded, m/s",
        ),
        _Param(
            "loiter_radius_m",
            "NAV_LOITER_RAD",
            "WP_LOITER_RAD",
            *_LOITER_RADIUS_RANGE_M,
            "HOLD orbit radius, m",
        ),
    ]
    gains = (af.roll_gains, af.pitch_gains, af.yaw_gains)
    for axis, g, limit in zip(AXES, gains, af.surface_limits, strict=True):
        for f in GAIN_FIELDS:
            what = {
                "kp": "proportional gain",
                "ki": "integral gain",
                "kff": "feed-forward gain",
                "i_max": "integrator limit",
                "tau": "setpoint prefilter time constant (s)",
            }[f]
            table.append(
                _Param(
                    f"{axis}.{f}",
                    f"{_PX4_AXIS[axis]}_{_SUFFIX[f]}",
                    f"{_APM_AXIS[axis]}_{_SUFFIX[f]}",
                    *_gain_bounds(axis, f, float(getattr(g, f)), float(limit)),
                    f"{axis.capitalize()} rate {what} at the reference dynamic pressure "
                    "(normalised surface per rad/s)",
                )
            )
    return table


def _within(v: float, p: _Param) -> float | None:
    """v clipped to p's bounds if it lies within them (up to float32 rounding), else None."""
    if not math.isfinite(v):
        return None
    tol_lo = _BOUND_REL_TOL * max(1.0, abs(p.minimum))
    tol_hi = _BOUND_REL_TOL * max(1.0, abs(p.maximum))
    if not p.minimum - tol_lo <= v <= p.maximum + tol_hi:
        return None
    return clip(v, p.minimum, p.maximum)


class FlightParameters:
    """The parameters' values (`values`, by key) and their table under one personality's names.

    `values` must hold every parameter's key, each within its bounds (ValueError naming the
    first that is not); `version` counts the accepted changes.
    """

    def __init__(self, airframe, personality: Personality, values: dict[str, float]) -> None:
        self.personality = personality
        self.values = values
        self.version = 0
        self._table = _param_table(airframe)
        for p in self._table:
            v = self.values[p.key]
            if _within(v, p) is None:
                raise ValueError(
                    f"{p.key} ({p.px4}) = {v:g} outside [{p.minimum:g}, {p.maximum:g}]"
                )

    def specs(self) -> list[ParamSpec]:
        """The parameters, under this personality's names, with their bounds."""
        return [
            ParamSpec(
                name=self._name(p),
                value=self.values[p.key],
                minimum=p.minimum,
                maximum=p.maximum,
                description=p.description,
            )
            for p in self._table
        ]

    def set(self, name: str, value: float) -> bool:
        """Set a parameter by name; False (unchanged) if unknown, non-finite or out of bounds.

        A value beyond a bound by no more than float32 rounding (a PARAM_SET carries a float32)
        is taken as the bound.
        """
        for p in self._table:
            if self._name(p) == name:
                break
        else:
            return False
        try:
            v = _within(float(value), p)
        except (TypeError, ValueError):
            return False
        if v is None:
            logger.info(
                "parameter %s = %r refused: outside [%g, %g]", name, value, p.minimum, p.maximum
            )
            return False
        self.values[p.key] = v
        self.version += 1
        return True

    def get(self, name: str) -> float:
        """A parameter's value by name; KeyError naming the known names otherwise."""
        for p in self._table:
            if self._name(p) == name:
                return self.values[p.key]
        raise KeyError(f"no parameter {name!r}; known: {', '.join(map(self._name, self._table))}")

    def _name(self, p: _Param) -> str:
        return p.name_for(self.personality)
