"""The aircraft room: JSBSim behind one module, the airframe catalogue, the stand-in flight stack.

- `aircraft.fdm`: `Aircraft` (a trimmed, airborne JSBSim instance) and `CrashError`. The only
  module that imports jsbsim.
- `aircraft.properties`: the JSBSim property catalogue `PROPERTIES`, the unit factors to SI and
  `TURBULENCE_LEVELS`.
- `aircraft.airframes`: the airframe catalogue's names (`Airframe`, `load_airframe`, its errors),
  which lives in controllers.airframes (data, no JSBSim, read by `python -m bridge` too).
- `aircraft.errors`: the errors the catalogue and the JSBSim wrapper raise (the base `FdmError`,
  `TrimError`, `TrimAirspeedError`), from controllers.errors.
- `aircraft.flight_stack`: `FlightStack`, the `controllers.types.Autopilot` that the MAVLink
  endpoint in bridge/ drives (rate loop, HOLD orbit, EXTERNAL = PX4 OFFBOARD / ArduPlane GUIDED,
  setpoint-loss failsafe, parameters).
"""
