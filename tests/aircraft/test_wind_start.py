"""The start trimmed in the wind (aircraft.fdm.Aircraft's wind_ned_mps): the airspeed relative to
the air is the commanded one, and the velocity over the ground is that plus the wind, in closed
form for a tailwind, a headwind, a crosswind (crab angle atan(w / V)) and a vertical wind."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aircraft.fdm import Aircraft
from controllers.geodesy import GeodeticOrigin

ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)
HEADING_RAD = math.radians(31.0)  # neither north nor east: a north/east swap shows
WIND_MPS = 12.0
ALONG = np.array([math.cos(HEADING_RAD), math.sin(HEADING_RAD), 0.0])
RIGHT = np.array([-math.sin(HEADING_RAD), math.cos(HEADING_RAD), 0.0])
AIRFRAMES = {"aerosonde": 25.0, "c172x": 30.0}
TOL_MPS = 0.05  # the calm trim drifts 0.01 m/s over a second; a wrong start is metres off


def _start(airframe: str, wind) -> Aircraft:
    return Aircraft(
        airframe,
        origin=ORIGIN,
        heading_rad=HEADING_RAD,
        airspeed_mps=AIRFRAMES[airframe],
        wind_ned_mps=wind,
    )


def _after_1_s(ac: Aircraft):
    for _ in range(int(ac.physics_hz)):
        ac.step()
    return ac.state()


@pytest.mark.parametrize("airframe", sorted(AIRFRAMES))
@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["tailwind", "headwind"])
def test_along_track_wind_adds_to_the_ground_speed_not_the_airspeed(airframe, sign):
    v = AIRFRAMES[airframe]
    wind = sign * WIND_MPS * ALONG
    ac = _start(airframe, wind)
    assert np.allclose(ac.wind_ned_mps(), wind)
    for st in (ac.state(), _after_1_s(ac)):
        assert st.airspeed_mps == pytest.approx(v, abs=TOL_MPS)
        ground = st.vel_ned_mps
        assert float(ground @ ALONG) == pytest.approx(v + sign * WIND_MPS, abs=TOL_MPS)
        assert abs(float(ground @ RIGHT)) < TOL_MPS
        assert abs(ground[2]) < TOL_MPS  # level: the air-relative start is the still-air trim
        assert math.degrees(st.alpha_rad) == pytest.approx(
            math.degrees(ac.trim_alpha_rad), abs=0.05
        )


@pytest.mark.parametrize("airframe", sorted(AIRFRAMES))
@pytest.mark.parametrize("side", [1.0, -1.0], ids=["from_left", "from_right"])
def test_crosswind_crabs_by_atan_w_over_v(airframe, side):
    """The nose keeps the start heading; the wind carries the aircraft sideways, so its track is
    the heading turned by atan(w / V) toward the wind's side and its ground speed sqrt(V^2 +
    w^2)."""
    v = AIRFRAMES[airframe]
    wind = side * WIND_MPS * RIGHT
    ac = _start(airframe, wind)
    for st in (ac.state(), _after_1_s(ac)):
        assert st.airspeed_mps == pytest.approx(v, abs=TOL_MPS)
        assert math.degrees(ac.read("yaw_rad")) == pytest.approx(31.0, abs=0.05)
        track = math.atan2(st.vel_ned_mps[1], st.vel_ned_mps[0])
        crab = math.degrees(track - HEADING_RAD)
        assert crab == pytest.approx(side * math.degrees(math.atan(WIND_MPS / v)), abs=0.1)
        ground_speed = float(np.hypot(st.vel_ned_mps[0], st.vel_ned_mps[1]))
        assert ground_speed == pytest.approx(math.hypot(v, WIND_MPS), abs=TOL_MPS)


def test_a_vertical_wind_carries_the_aircraft_down_at_its_airspeed():
    ac = _start("c172x", (0.0, 0.0, 2.0))
    st = ac.state()
    assert st.airspeed_mps == pytest.approx(30.0, abs=TOL_MPS)
    assert st.vel_ned_mps[2] == pytest.approx(2.0, abs=TOL_MPS)
    assert float(st.vel_ned_mps @ ALONG) == pytest.approx(30.0, abs=TOL_MPS)


def test_the_still_air_start_is_the_one_without_a_wind():
    a = Aircraft(origin=ORIGIN, heading_rad=HEADING_RAD)
    b = Aircraft(origin=ORIGIN, heading_rad=HEADING_RAD, wind_ned_mps=(0.0, 0.0, 0.0))
    assert np.array_equal(a.state().vel_ned_mps, b.state().vel_ned_mps)
    assert a.trim_throttle == b.trim_throttle


def test_a_wind_set_after_the_start_is_a_wind_front():
    """set_wind_ned_mps changes the air at once and keeps the ground velocity: the airspeed
    jumps by the change (the start's wind goes through the constructor)."""
    ac = _start("aerosonde", (0.0, 0.0, 0.0))
    ac.set_wind_ned_mps(WIND_MPS * ALONG)
    ac.step()
    assert ac.state().airspeed_mps == pytest.approx(25.0 - WIND_MPS, abs=0.2)


@pytest.mark.parametrize("bad", [(1.0, 2.0), (math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), "east"])
def test_a_bad_start_wind_is_named(bad):
    with pytest.raises(ValueError, match="wind must be 3 finite NED values") as e:
        Aircraft(origin=ORIGIN, wind_ned_mps=bad)
    assert repr(bad) in str(e.value)
