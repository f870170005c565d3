"""The airframe's errors, below both the airframe catalogue and the JSBSim wrapper.

`FdmError` is the base of every error that controllers.airframes and aircraft.fdm raise. The trim
errors live here because both raise them: an airframe refuses an airspeed outside its trim range
(`TrimAirspeedError`) before JSBSim is asked, and the JSBSim instance raises `TrimError` when its
own trim fails.
"""

from __future__ import annotations


class FdmError(Exception):
    """Base of the errors raised by controllers.airframes and aircraft.fdm."""


class TrimError(FdmError):
    """The aircraft could not be started trimmed at the requested condition."""

    def __init__(self, airspeed_mps: float, alt_msl_m: float, condition: str) -> None:
        self.airspeed_mps, self.alt_msl_m, self.condition = airspeed_mps, alt_msl_m, condition
        super().__init__(
            f"cannot trim at airspeed {airspeed_mps:g} m/s, altitude {alt_msl_m:g} m: {condition}"
        )


class TrimAirspeedError(TrimError, ValueError):
    """An airspeed outside the airframe's trim range, refused before JSBSim is asked."""
