"""The aircraft room's errors: controllers.errors', where the airframe catalogue raises them.

`FdmError` is the base of every error that controllers.airframes and aircraft.fdm raise;
`TrimError` is JSBSim's failed trim, `TrimAirspeedError` an airspeed outside the airframe's trim
range refused before JSBSim is asked.
"""

from controllers.errors import FdmError, TrimAirspeedError, TrimError

__all__ = ["FdmError", "TrimAirspeedError", "TrimError"]
