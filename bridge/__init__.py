"""MAVLink: the wire format (mavlink), codecs between typed values and message fields (codec),
the PX4 and ArduPilot dialects (dialects), byte transports (transport), the vehicle-side
endpoint (endpoint), the bridge's link per vehicle (link) and outer loop (outer_loop), and
`python -m bridge` (cli, session). The only package that imports pymavlink outside the tests."""
