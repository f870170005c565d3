"""The aircraft room: JSBSim behind one module (fdm.py), the airframe catalogue (airframes.toml) and
the stand-in flight stack (flight_stack.py) that the MAVLink endpoint drives."""
