"""The aircraft room: JSBSim behind one module and the stand-in flight stack (the airframe
catalogue it flies, data and arithmetic, is controllers.airframes; its errors controllers.errors).

- `aircraft.fdm`: `Aircraft` (a trimmed, airborne JSBSim instance) and `CrashError`. The only
  module that imports jsbsim.
- `aircraft.properties`: the JSBSim property catalogue `PROPERTIES`, the unit factors to SI and
  `TURBULENCE_LEVELS`.
- `aircraft.flight_stack`: `FlightStack`, the `controllers.types.Autopilot` that the MAVLink
  endpoint in bridge/ drives (rate loop, HOLD orbit, EXTERNAL = PX4 OFFBOARD / ArduPlane GUIDED,
  setpoint-loss failsafe, parameters).
"""
