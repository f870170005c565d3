"""The aircraft room: JSBSim behind one module, the airframe catalogue, the stand-in flight stack.

- `aircraft.fdm`: `Aircraft` (a trimmed, airborne JSBSim instance), `load_airframe` (the catalogue
  in `aircraft/airframes.toml`), the property catalogue `PROPERTIES` and the errors
  (`TrimError`, `TrimAirspeedError`, `CrashError`, ...). The only module that imports jsbsim.
- `aircraft.flight_stack`: `FlightStack`, the `controllers.types.Autopilot` that the MAVLink
  endpoint in bridge/ drives (rate loop, HOLD orbit, EXTERNAL = PX4 OFFBOARD / ArduPlane GUIDED,
  setpoint-loss failsafe, parameters).
"""
