"""The aircraft room: JSBSim behind one module, the airframe catalogue, the stand-in flight stack.

- `aircraft.fdm`: `Aircraft` (a trimmed, airborne JSBSim instance) and `CrashError`. The only
  module that imports jsbsim.
- `aircraft.properties`: the JSBSim property catalogue `PROPERTIES`, the unit factors to SI and
  `TURBULENCE_LEVELS`.
- `aircraft.airframes`: `Airframe` and its gains, `load_airframe` (the catalogue in
  `aircraft/airframes.toml`, parsed once per process) and the catalogue errors
  (`UnknownAirframeError`, `AirframeDataError`).
- `aircraft.errors`: the errors both raise: the base `FdmError`, `TrimError`, `TrimAirspeedError`.
- `aircraft.flight_stack`: `FlightStack`, the `controllers.types.Autopilot` that the MAVLink
  endpoint in bridge/ drives (rate loop, HOLD orbit, EXTERNAL = PX4 OFFBOARD / ArduPlane GUIDED,
  setpoint-loss failsafe, parameters).
"""
