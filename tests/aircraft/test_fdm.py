"""aircraft/fdm.py against real JSBSim: unit conversions, frames, trim, crash, atmosphere."""

from __future__ import annotations

import math

import jsbsim
import numpy as np
import pytest

from aircraft.fdm import Aircraft, CrashError
from controllers.airframes import AIRFRAMES_TOML, airframe_names, load_airframe
from controllers.errors import TrimAirspeedError, TrimError
from controllers.geodesy import GeodeticOrigin
from controllers.types import ActuatorCommand

ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)


def test_conversions_at_the_boundary_agree_with_physics():
    ac = Aircraft(origin=ORIGIN, pos_ned_m=(0.0, 0.0, -300.0), airspeed_mps=30.0)
    fdm = ac._fdm
    assert ac.read("airspeed_mps") == pytest.approx(fdm["velocities/vt-fps"] * 0.3048, rel=1e-12)
    assert ac.read("airspeed_mps") == pytest.approx(30.0, abs=1e-6)
    # qbar = rho V^2 / 2 ties the density, pressure and speed conversions together
    rho, v = ac.read("rho_kgm3"), ac.read("airspeed_mps")
    assert ac.qbar_pa() == pytest.approx(0.5 * rho * v * v, rel=1e-6)
    assert 1.0 < rho < 1.2  # ISA density about 800 m above sea level
    # height above ground of an aircraft 300 m above an origin that lies on the ground
    assert ac.read("h_agl_m") == pytest.approx(300.0, abs=0.05)
    st = ac.state()
    assert st.alt_msl_m == pytest.approx(ORIGIN.alt_m + 300.0, abs=1e-6)
    assert np.allclose(st.pos_ned_m, [0.0, 0.0, -300.0], atol=0.01)


@pytest.mark.parametrize(
    ("heading_deg", "axis_ne"), [(0.0, (1.0, 0.0)), (90.0, (0.0, 1.0)), (180.0, (-1.0, 0.0))]
)
def test_R_ned_frd_from_jsbsim_euler(heading_deg, axis_ne):
    ac = Aircraft(origin=ORIGIN, heading_rad=math.radians(heading_deg), airspeed_mps=30.0)
    st = ac.state()
    R = st.R_ned_frd
    theta = ac.read("pitch_rad")
    # body x (first column) points along the heading, tilted up by the pitch angle (up = -down)
    expected_x = [axis_ne[0] * math.cos(theta), axis_ne[1] * math.cos(theta), -math.sin(theta)]
    assert np.allclose(R[:, 0], expected_x, atol=1e-6)
    # wings level: body y is horizontal, to the right of the heading
    assert np.allclose(R[:, 1], [-axis_ne[1], axis_ne[0], 0.0], atol=0.01)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    # the aircraft flies where it points: NED velocity along the heading at 30 m/s
    assert np.allclose(st.vel_ned_mps[:2], 30.0 * np.array(axis_ne), atol=0.1)


def test_position_about_the_origin():
    ac = Aircraft(origin=ORIGIN, pos_ned_m=(1200.0, -800.0, -250.0))
    st = ac.state()
    assert np.allclose(st.pos_ned_m, [1200.0, -800.0, -250.0], atol=0.01)
    assert st.lat_deg > ORIGIN.lat_deg and st.lon_deg < ORIGIN.lon_deg
    # JSBSim's terrain is flat about the earth's surface, the NED frame is a tangent plane:
    # away from the origin the ground drops below the plane by d^2 / (2 R)
    d2 = 1200.0**2 + 800.0**2
    assert st.h_agl_m == pytest.approx(250.0 + d2 / (2.0 * 6.371e6), abs=0.01)


@pytest.mark.parametrize("airspeed_mps", [25.0, 30.0, 35.0])
def test_trimmed_start_holds_with_frozen_controls(airspeed_mps):
    ac = Aircraft(origin=ORIGIN, airspeed_mps=airspeed_mps)
    assert ac.read("trim_completed") == 1.0
    assert ac.read("roll_rad") == pytest.approx(0.0, abs=0.01)
    assert ac.controls().aileron == 0.0 and ac.controls().rudder == 0.0
    h0 = ac.read("alt_msl_m")
    for _ in range(int(5 * ac.physics_hz)):
        ac.step()
    assert ac.t_s == pytest.approx(5.0, abs=1e-9)
    assert abs(ac.read("alt_msl_m") - h0) < 1.0
    assert abs(ac.read("airspeed_mps") - airspeed_mps) < 0.3


def test_trim_refused_below_the_airframe_minimum():
    af = load_airframe("c172x")
    with pytest.raises(TrimAirspeedError) as info:
        Aircraft(origin=ORIGIN, airspeed_mps=af.min_trim_airspeed_mps - 2.0)
    err = info.value
    assert isinstance(err, TrimError)
    assert err.airspeed_mps == af.min_trim_airspeed_mps - 2.0
    assert "20 m/s" in str(err) and "22" in str(err) and "c172x" in str(err)
    with pytest.raises(TrimAirspeedError):
        Aircraft(origin=ORIGIN, airspeed_mps=-5.0)
    with pytest.raises(TrimAirspeedError):
        Aircraft(origin=ORIGIN, airspeed_mps=float("nan"))


def test_jsbsim_trim_failure_becomes_trim_error(tmp_path):
    # an airframe whose catalogue claims it trims from 10 m/s: JSBSim's own trim fails at 15
    text = (
        AIRFRAMES_TOML.read_text()
        .replace("min_trim_airspeed_mps = 22.0", "min_trim_airspeed_mps = 10.0")
        .replace("min_cruise_airspeed_mps = 24.0", "min_cruise_airspeed_mps = 10.0")
        .replace("stall_airspeed_mps = 22.0", "stall_airspeed_mps = 9.0")
    )
    path = tmp_path / "airframes.toml"
    path.write_text(text)
    af = load_airframe("c172x", path)
    with pytest.raises(TrimError) as info:
        Aircraft(af, origin=ORIGIN, airspeed_mps=15.0)
    assert not isinstance(info.value, TrimAirspeedError)
    assert info.value.airspeed_mps == 15.0
    assert "trim" in info.value.condition


def test_start_below_the_terrain_refused():
    with pytest.raises(TrimError, match="above the terrain"):
        Aircraft(origin=ORIGIN, pos_ned_m=(0.0, 0.0, 5.0))


def test_another_airframe_is_data_only(tmp_path):
    text = AIRFRAMES_TOML.read_text()
    extra = text.split("[c172x]", 1)[1].split("\n[aerosonde]", 1)[0].replace("[c172x.", "[c172p.")
    extra = extra.replace('jsbsim_model = "c172x"', 'jsbsim_model = "c172p"')
    path = tmp_path / "airframes.toml"
    path.write_text(text + "\n[c172p]" + extra)
    assert airframe_names(path) == ["aerosonde", "c172p", "c172x"]
    af = load_airframe("c172p", path)
    ac = Aircraft(af, origin=ORIGIN, airspeed_mps=30.0)
    assert ac.airframe.jsbsim_model == "c172p"
    assert ac.read("airspeed_mps") == pytest.approx(30.0, abs=1e-3)


def test_full_nose_down_crashes_and_stays_crashed():
    ac = Aircraft(origin=ORIGIN, pos_ned_m=(0.0, 0.0, -60.0))
    ac.apply(ActuatorCommand(elevator=1.0, throttle=0.6))
    with pytest.raises(CrashError) as info:
        for _ in range(int(30 * ac.physics_hz)):
            ac.step()
    assert ac.crashed
    assert info.value.reason == "ground contact"
    assert 1.0 < info.value.t_s < 10.0
    with pytest.raises(CrashError):
        ac.step()


def test_non_finite_command_refused():
    ac = Aircraft(origin=ORIGIN)
    with pytest.raises(ValueError, match="finite"):
        ac.step(ActuatorCommand(aileron=float("nan")))
    assert ac.steps == 0


def test_controls_are_clipped():
    ac = Aircraft(origin=ORIGIN)
    ac.set_controls(3.0, -3.0, 2.0, 1.5)
    assert ac.controls() == ActuatorCommand(1.0, -1.0, 1.0, 1.0)


def test_several_instances_are_independent():
    a = Aircraft(origin=ORIGIN, pos_ned_m=(0.0, 0.0, -300.0))
    b = Aircraft(origin=ORIGIN, pos_ned_m=(500.0, 0.0, -300.0))
    a.set_controls(0.3, 0.0, 0.0, a.trim_throttle)
    for _ in range(120):
        a.step()
        b.step()
    assert a.read("roll_rad") > 0.1
    assert abs(b.read("roll_rad")) < 0.01
    assert b.state().pos_ned_m[0] > 500.0


def test_wind_and_turbulence_setters():
    ac = Aircraft(origin=ORIGIN)
    ac.set_wind_ned_mps([0.0, 5.0, 0.0])
    assert np.allclose(ac.wind_ned_mps(), [0.0, 5.0, 0.0])
    assert ac._fdm["atmosphere/wind-east-fps"] == pytest.approx(5.0 / 0.3048)
    ac.step()
    # the air moves east at 5 m/s: airspeed is the speed relative to the moving air
    st = ac.state()
    assert st.airspeed_mps == pytest.approx(
        float(np.linalg.norm(st.vel_ned_mps - [0.0, 5.0, 0.0])), rel=1e-3
    )
    assert st.airspeed_mps > 30.2  # flying north across a wind from the west
    with pytest.raises(ValueError):
        ac.set_wind_ned_mps([1.0, 2.0])
    ac.set_turbulence("moderate")
    assert ac._fdm["atmosphere/turb-type"] == 0.0  # JSBSim's own (sea-level heights) stays off
    for _ in range(240):
        ac.step()
    assert abs(ac.rates_frd_rps()[0]) > 1e-4  # turbulence disturbs the roll rate
    gust = ac.gust_ned_mps()
    assert np.linalg.norm(gust) > 0.05
    total = [ac._fdm[f"atmosphere/total-wind-{k}-fps"] * 0.3048 for k in ("north", "east", "down")]
    assert np.allclose(total, gust + [0.0, 5.0, 0.0])  # JSBSim flies the steady wind plus it
    ac.set_turbulence("none")
    assert not np.any(ac.gust_ned_mps())
    with pytest.raises(ValueError, match="unknown"):
        ac.set_turbulence("extreme")


def test_turbulence_repeats_for_a_seed():
    def roll_rate_after_5_s(seed: int) -> float:
        ac = Aircraft(origin=ORIGIN, seed=seed)
        ac.set_turbulence("moderate")
        for _ in range(600):
            ac.step()
        return ac.rates_frd_rps()[0]

    assert roll_rate_after_5_s(1) == roll_rate_after_5_s(1)
    assert roll_rate_after_5_s(1) != roll_rate_after_5_s(2)


def test_jsbsim_is_silent_and_writes_no_files(capfd, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    ac = Aircraft(origin=ORIGIN)
    for _ in range(120):
        ac.step()
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    assert list(tmp_path.iterdir()) == []  # c172x's own CSV output is switched off


def test_jsbsim_trim_error_type_exists():
    # the wrapper catches this type; a JSBSim upgrade that renames it must fail loudly here
    assert issubclass(jsbsim.TrimFailureError, Exception)


def test_state_is_the_checked_vehicle_state_of_its_reads():
    """Aircraft.state builds its VehicleState through the trusted constructor: the same object
    as the checked one from the same values, with new arrays every state."""
    from dataclasses import fields

    from controllers.types import VehicleState

    ac = Aircraft(origin=ORIGIN)
    ac.set_controls(0.1, -0.05, 0.02, ac.trim_throttle)
    ac.step()
    a = ac.state()
    ac.step()
    b = ac.state()
    for st in (a, b):
        checked = VehicleState(**{f.name: getattr(st, f.name) for f in fields(VehicleState)})
        for f in fields(VehicleState):
            x, y = getattr(st, f.name), getattr(checked, f.name)
            if isinstance(y, np.ndarray):
                assert (x.dtype, x.shape, x.tobytes()) == (y.dtype, y.shape, y.tobytes())
                assert not x.flags.writeable and x.flags.owndata
            else:
                assert type(x) is type(y) and repr(x) == repr(y)
    for name in ("pos_ned_m", "vel_ned_mps", "R_ned_frd", "rate_frd_rps"):
        assert getattr(a, name) is not getattr(b, name)
        assert not np.shares_memory(getattr(a, name), getattr(b, name))
    assert b.vel_ned_mps.tolist() == [ac.read("vn_mps"), ac.read("ve_mps"), ac.read("vd_mps")]
    assert b.rate_frd_rps.tolist() == list(ac.rates_frd_rps())
    assert b.throttle == ac.trim_throttle


def test_controls_clip_as_min_max_do():
    ac = Aircraft(origin=ORIGIN)
    values = [-2.0, -1.0, -0.5, -0.0, 0.0, 1e-310, 0.5, 1.0, 2.0, math.inf, -math.inf, math.nan]
    for v in values:
        ac.set_controls(v, v, v, v)
        got = ac.controls()
        surface = min(1.0, max(-1.0, v))
        for x in (got.aileron, got.elevator, got.rudder):
            assert math.copysign(1.0, x) == math.copysign(1.0, surface) and x == surface
        throttle = min(1.0, max(0.0, v))
        assert got.throttle == throttle and math.copysign(1.0, got.throttle) == 1.0
