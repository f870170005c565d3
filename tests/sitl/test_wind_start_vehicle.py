"""A vehicle built from a description with a wind starts trimmed in it (sitl.description's
build_vehicle, which the lockstep runner and the vehicle process share): at t = 0 its MAVLink
telemetry, decoded by the bridge's link, says the commanded airspeed, and the bridge's wind
triangle from that telemetry agrees with the wind the autopilot reports (WIND)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from bridge.link import VehicleLink
from bridge.transport import memory_pair
from controllers.wind import wind_triangle
from sitl import description
from sitl.description import VehicleDescription

HEADING_DEG = 31.0


@pytest.mark.parametrize(
    "airframe, airspeed_mps", [("aerosonde", 25.0), ("c172x", 30.0)], ids=["aerosonde", "c172x"]
)
@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["tailwind", "headwind"])
def test_the_first_telemetry_says_the_commanded_airspeed_and_the_wind(airframe, airspeed_mps, sign):
    h = math.radians(HEADING_DEG)
    wind = tuple(sign * 12.0 * c for c in (math.cos(h), math.sin(h), 0.0))
    d = dataclasses.replace(
        VehicleDescription(),
        airframe=airframe,
        airspeed_mps=airspeed_mps,
        heading_deg=HEADING_DEG,
        wind_ned_mps=wind,
    )
    stack, endpoint = description.build_vehicle(d)
    vehicle_end, bridge_end = memory_pair()
    link = VehicleLink(bridge_end, "vehicle 1", expected_sysid=d.sysid)
    for data in endpoint.poll(0.0):
        vehicle_end.send(data)
    link.poll(0.0)
    st = link.state(0.0, d.origin)
    assert st is not None
    assert st.airspeed_mps == pytest.approx(airspeed_mps, abs=0.05)
    assert stack.aircraft.read("airspeed_mps") == pytest.approx(airspeed_mps, abs=0.01)
    assert np.allclose(link.wind_ned_mps, wind, atol=0.01)  # the autopilot's WIND
    ground_speed = float(np.hypot(st.vel_ned_mps[0], st.vel_ned_mps[1]))
    assert ground_speed == pytest.approx(airspeed_mps + sign * 12.0, abs=0.1)
    # The triangle takes the air velocity along the body x-axis, pitched up by the trim's alpha
    # in level flight: V (1 - cos alpha) of it (0.13 m/s for the Aerosonde, 0.17 for the c172x)
    # shows as wind along the heading.
    tri = wind_triangle(st.vel_ned_mps, st.R_ned_frd, st.airspeed_mps)
    bias = airspeed_mps * (1.0 - math.cos(stack.aircraft.trim_alpha_rad))
    assert np.linalg.norm(tri - np.array(wind)) < bias + 0.05
