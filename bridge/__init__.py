"""MAVLink: the wire format (mavlink), codecs between typed values and message fields (codec),
the PX4 and ArduPilot dialects (dialects), byte transports (transport) and the vehicle-side
endpoint (endpoint). The only package that imports pymavlink outside the tests."""
