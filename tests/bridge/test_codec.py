"""Golden fields for every telemetry message and SET_ATTITUDE_TARGET, both directions, no sockets.

Each golden value is worked out by hand in the comment next to it; the round trips go through real
pymavlink packing and parsing.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge import codec
from bridge.mavlink import MavlinkStream, message
from controllers import so3
from controllers.geodesy import GeodeticOrigin, geodetic_from_ned
from controllers.types import AttitudeTarget, VehicleState

S45 = math.sqrt(0.5)


def level_east_state(**over) -> VehicleState:
    """Wings level, heading 90 deg (east), ground velocity (3, 4, -2) m/s: ground speed 5 m/s,
    course atan2(4, 3) = 53.1301 deg, climbing 2 m/s."""
    kw = dict(
        t_s=12.3456,
        pos_ned_m=[100.0, -250.0, -150.0],
        vel_ned_mps=[3.0, 4.0, -2.0],
        R_ned_frd=so3.matrix_from_euler(0.0, 0.0, math.pi / 2),
        rate_frd_rps=[0.1, -0.2, 0.3],
        airspeed_mps=30.5,
        lat_deg=47.3977419,
        lon_deg=8.5455938,
        alt_msl_m=535.25,
        throttle=0.584,
    )
    kw.update(over)
    return VehicleState(**kw)


def banked_state() -> VehicleState:
    """Roll 30 deg, pitch 10 deg, yaw -120 deg (heading 240 deg), flying south-west, descending."""
    return VehicleState(
        t_s=1.0,
        pos_ned_m=[-5.0, 7.0, -80.0],
        vel_ned_mps=[-15.0, -26.0, 1.25],
        R_ned_frd=so3.matrix_from_euler(math.radians(30), math.radians(10), math.radians(-120)),
        rate_frd_rps=[0.0, 0.05, -0.4],
        airspeed_mps=31.0,
        lat_deg=-33.8688197,
        lon_deg=151.2092955,
        alt_msl_m=80.0,
    )


def roundtrip(name: str, fields: dict):
    """Pack with one endpoint, parse with another: the message the peer sees."""
    data = MavlinkStream(7, 1).encode(name, fields)
    (msg,) = MavlinkStream(255, 190).parse(data)
    assert msg.get_type() == name
    return msg


# --- helpers -----------------------------------------------------------------------------------


def test_time_boot_ms_rounds_and_wraps_at_uint32():
    assert codec.time_boot_ms(12.3456) == 12346
    assert codec.time_boot_ms(0.0) == 0
    assert codec.time_boot_ms(2**32 / 1000.0 + 1.0) == 1000
    with pytest.raises(codec.CodecError, match="t_s"):
        codec.time_boot_ms(float("nan"))
    with pytest.raises(codec.CodecError, match=">= 0"):
        codec.time_boot_ms(-1.0)


def test_cdeg_wraps_into_0_35999():
    assert codec.cdeg_from_rad("a", 0.0) == 0
    assert codec.cdeg_from_rad("a", -math.pi / 2) == 27000
    assert codec.cdeg_from_rad("a", 2 * math.pi - 1e-9) == 0  # 35999.99999 rounds to 36000 -> 0


# --- ATTITUDE / ATTITUDE_QUATERNION ----------------------------------------------------------


def test_attitude_quaternion_golden_heading_east():
    f = codec.attitude_quaternion_fields(level_east_state(), 12346)
    # yaw +90 deg about down: q = (cos 45, 0, 0, sin 45)
    assert f["time_boot_ms"] == 12346
    assert (f["q1"], f["q2"], f["q3"], f["q4"]) == pytest.approx((S45, 0.0, 0.0, S45), abs=1e-12)
    assert (f["rollspeed"], f["pitchspeed"], f["yawspeed"]) == (0.1, -0.2, 0.3)
    assert f["repr_offset_q"] == [1.0, 0.0, 0.0, 0.0]


def test_attitude_quaternion_golden_roll_right():
    s = level_east_state(R_ned_frd=so3.matrix_from_euler(math.radians(30), 0.0, 0.0))
    f = codec.attitude_quaternion_fields(s, 0)
    # right roll 30 deg about forward: q = (cos 15, sin 15, 0, 0)
    c, sn = math.cos(math.radians(15)), math.sin(math.radians(15))
    assert (f["q1"], f["q2"], f["q3"], f["q4"]) == pytest.approx((c, sn, 0, 0), abs=1e-12)


def test_attitude_golden_euler_and_rates():
    f = codec.attitude_fields(banked_state(), 1000)
    assert f["time_boot_ms"] == 1000
    assert f["roll"] == pytest.approx(math.radians(30), abs=1e-12)
    assert f["pitch"] == pytest.approx(math.radians(10), abs=1e-12)
    assert f["yaw"] == pytest.approx(math.radians(-120), abs=1e-12)  # (-pi, pi], not 240 deg
    assert (f["rollspeed"], f["pitchspeed"], f["yawspeed"]) == (0.0, 0.05, -0.4)


def test_attitude_roundtrips_through_the_wire():
    s = banked_state()
    for name, enc, dec in (
        ("ATTITUDE", codec.attitude_fields, codec.attitude_from_message),
        (
            "ATTITUDE_QUATERNION",
            codec.attitude_quaternion_fields,
            codec.attitude_quaternion_from_message,
        ),
    ):
        got = dec(roundtrip(name, enc(s, 1000)))
        assert got.time_boot_ms == 1000
        np.testing.assert_allclose(got.R_ned_frd, s.R_ned_frd, atol=1e-6)  # float32 on the wire
        np.testing.assert_allclose(got.rate_frd_rps, s.rate_frd_rps, atol=1e-7)
        np.testing.assert_allclose(got.quat_wxyz, so3.quat_wxyz_from_matrix(s.R_ned_frd), atol=1e-6)


def test_attitude_quaternion_zero_quaternion_is_a_codec_error():
    msg = message(
        "ATTITUDE_QUATERNION",
        dict(
            time_boot_ms=0, q1=0.0, q2=0.0, q3=0.0, q4=0.0, rollspeed=0.0, pitchspeed=0.0,
            yawspeed=0.0, repr_offset_q=[0, 0, 0, 0],
        ),
    )  # fmt: skip
    with pytest.raises(codec.CodecError, match="ATTITUDE_QUATERNION"):
        codec.attitude_quaternion_from_message(msg)


@pytest.mark.parametrize(
    "q",
    [
        (0.0, 0.0, 0.0, 0.0),
        (5e-10, 0.0, 0.0, 0.0),
        (1e-9, 0.0, 0.0, 0.0),
        (math.nan, 1.0, 0.0, 0.0),
        (math.inf, 0.0, 0.0, 0.0),
        (1e200, 0.0, 0.0, 0.0),
        (1.0, 0.0, 0.0, 0.0),
        (0.5, -0.5, 0.5, 0.5),
    ],
)
def test_check_attitude_quaternion_refuses_exactly_what_the_decoder_refuses(q):
    msg = message(
        "ATTITUDE_QUATERNION",
        dict(
            time_boot_ms=0, q1=q[0], q2=q[1], q3=q[2], q4=q[3], rollspeed=0.0, pitchspeed=0.0,
            yawspeed=0.0, repr_offset_q=[0, 0, 0, 0],
        ),
    )  # fmt: skip
    try:
        codec.attitude_quaternion_from_message(msg)
        decodes = True
    except codec.CodecError:
        decodes = False
    if decodes:
        codec.check_attitude_quaternion(msg)
    else:
        with pytest.raises(codec.CodecError, match="ATTITUDE_QUATERNION"):
            codec.check_attitude_quaternion(msg)


# --- LOCAL_POSITION_NED / GLOBAL_POSITION_INT --------------------------------------------------


def test_local_position_ned_golden():
    f = codec.local_position_ned_fields(level_east_state(), 12346)
    assert f == dict(time_boot_ms=12346, x=100.0, y=-250.0, z=-150.0, vx=3.0, vy=4.0, vz=-2.0)
    got = codec.local_position_from_message(roundtrip("LOCAL_POSITION_NED", f))
    np.testing.assert_array_equal(got.pos_ned_m, [100.0, -250.0, -150.0])
    np.testing.assert_array_equal(got.vel_ned_mps, [3.0, 4.0, -2.0])


def test_global_position_int_golden():
    f = codec.global_position_int_fields(level_east_state(), 12346, home_alt_m=488.0)
    assert f == dict(
        time_boot_ms=12346,
        lat=473977419,  # degE7
        lon=85455938,
        alt=535250,  # mm MSL
        relative_alt=47250,  # 535.25 - 488.0 m above home, in mm
        vx=300,  # cm/s north
        vy=400,
        vz=-200,  # climbing
        hdg=9000,  # cdeg, east
    )
    f2 = codec.global_position_int_fields(banked_state(), 1000, home_alt_m=0.0)
    assert (f2["lat"], f2["lon"]) == (-338688197, 1512092955)
    assert (f2["vx"], f2["vy"], f2["vz"]) == (-1500, -2600, 125)
    assert f2["hdg"] == 24000  # yaw -120 deg is heading 240 deg


def test_global_position_int_decodes_to_degrees_metres_mps():
    got = codec.global_position_from_message(
        roundtrip(
            "GLOBAL_POSITION_INT", codec.global_position_int_fields(level_east_state(), 5, 488)
        )
    )
    assert got.lat_deg == pytest.approx(47.3977419, abs=1e-9)
    assert got.lon_deg == pytest.approx(8.5455938, abs=1e-9)
    assert got.alt_msl_m == 535.25
    assert got.relative_alt_m == 47.25
    np.testing.assert_allclose(got.vel_ned_mps, [3.0, 4.0, -2.0])
    assert got.heading_rad == pytest.approx(math.pi / 2)


def test_global_position_int_saturates_velocity_and_refuses_nan_position():
    f = codec.global_position_int_fields(level_east_state(vel_ned_mps=[400.0, -400.0, 0]), 0, 0)
    assert (f["vx"], f["vy"]) == (32767, -32768)
    with pytest.raises(codec.CodecError, match="lat_deg"):
        codec.global_position_int_fields(level_east_state(lat_deg=float("nan")), 0, 0)
    with pytest.raises(codec.CodecError, match="not finite"):
        codec.global_position_int_fields(level_east_state(airspeed_mps=float("nan")), 0, 0)


def test_global_position_unknown_heading_decodes_none():
    f = codec.global_position_int_fields(level_east_state(), 0, 0)
    f["hdg"] = codec.UINT16_MAX
    assert codec.global_position_from_message(message("GLOBAL_POSITION_INT", f)).heading_rad is None


# --- VFR_HUD, SYS_STATUS, GPS_RAW_INT, HOME_POSITION, EXTENDED_SYS_STATE, sigma ---------------


def test_vfr_hud_golden():
    f = codec.vfr_hud_fields(level_east_state())
    assert f == dict(airspeed=30.5, groundspeed=5.0, heading=90, throttle=58, alt=535.25, climb=2.0)
    got = codec.vfr_hud_from_message(roundtrip("VFR_HUD", f))
    assert (got.airspeed_mps, got.groundspeed_mps, got.heading_deg) == (30.5, 5.0, 90)
    assert got.throttle == 0.58 and got.climb_mps == 2.0 and got.alt_msl_m == 535.25
    # unknown throttle goes out as 0 %, heading 240 deg, descending
    f2 = codec.vfr_hud_fields(banked_state())
    assert (f2["throttle"], f2["heading"], f2["climb"]) == (0, 240, -1.25)


def test_sys_status_golden():
    f = codec.sys_status_fields(errors_comm=70000)
    assert f["onboard_control_sensors_present"] == 0x20FC3F
    assert f["onboard_control_sensors_enabled"] == 0x20FC3F
    assert f["onboard_control_sensors_health"] == 0x20FC3F
    assert (f["voltage_battery"], f["current_battery"], f["battery_remaining"]) == (65535, -1, -1)
    assert f["errors_comm"] == 65535  # saturated
    got = codec.sys_status_from_message(roundtrip("SYS_STATUS", f))
    assert got.healthy and got.battery_voltage_v is None and got.battery_remaining_pct is None
    assert got.errors_comm == 65535
    bad = codec.sys_status_from_message(
        roundtrip("SYS_STATUS", codec.sys_status_fields(healthy=False))
    )
    assert not bad.healthy and bad.sensors_health == 0


def test_gps_raw_int_golden():
    f = codec.gps_raw_int_fields(level_east_state(), time_usec=12_345_600)
    assert f == dict(
        time_usec=12_345_600,
        fix_type=3,
        lat=473977419,
        lon=85455938,
        alt=535250,
        eph=100,
        epv=100,
        vel=500,  # 5 m/s ground speed in cm/s
        cog=5313,  # atan2(4, 3) = 53.1301 deg
        satellites_visible=12,
        alt_ellipsoid=535250,
        h_acc=0,
        v_acc=0,
        vel_acc=0,
        hdg_acc=0,
        yaw=0,
    )
    got = codec.gps_raw_from_message(roundtrip("GPS_RAW_INT", f))
    assert (got.fix_type, got.groundspeed_mps, got.satellites_visible) == (3, 5.0, 12)
    assert got.course_rad == pytest.approx(math.radians(53.13))
    # no course when not moving over the ground
    still = codec.gps_raw_int_fields(level_east_state(vel_ned_mps=[0, 0, -1.0]), 0)
    assert (
        still["cog"] == 65535
        and codec.gps_raw_from_message(message("GPS_RAW_INT", still)).course_rad is None
    )
    # south-west course wraps into [0, 36000): atan2(-26, -15) = -119.98 deg -> 240.02 deg
    assert codec.gps_raw_int_fields(banked_state(), 0)["cog"] == 24002


def test_home_position_golden():
    f = codec.home_position_fields(47.3977419, 8.5455938, 488.0, [0.0, 0.0, 0.0], 5_000_000)
    assert f == dict(
        latitude=473977419,
        longitude=85455938,
        altitude=488000,
        x=0.0,
        y=0.0,
        z=0.0,
        q=[1.0, 0.0, 0.0, 0.0],
        approach_x=0.0,
        approach_y=0.0,
        approach_z=0.0,
        time_usec=5_000_000,
    )
    got = codec.home_position_from_message(roundtrip("HOME_POSITION", f))
    assert got.origin() == GeodeticOrigin(47.3977419, 8.5455938, 488.0)
    np.testing.assert_array_equal(got.pos_ned_m, [0, 0, 0])


def test_extended_sys_state_golden():
    assert codec.extended_sys_state_fields(True) == dict(vtol_state=0, landed_state=2)
    assert codec.extended_sys_state_fields(False) == dict(vtol_state=0, landed_state=1)
    got = codec.extended_sys_state_from_message(
        roundtrip("EXTENDED_SYS_STATE", codec.extended_sys_state_fields(True))
    )
    assert got.in_air and got.vtol_state == 0


@pytest.mark.parametrize("sigma", [0.8125, -0.0, 1e-310, 3.4e38, float("nan"), -float("inf")])
def test_sigma_fields_are_named_value_float_fields_of_sigma(sigma):
    try:
        want = codec.named_value_float_fields(codec.SIGMA_NAME, sigma, 7)
    except codec.CodecError as exc:
        with pytest.raises(codec.CodecError, match=re.escape(str(exc))):
            codec.sigma_fields(sigma, 7)
        return
    got = codec.sigma_fields(sigma, 7)
    assert list(got) == list(want) and repr(got) == repr(want)


def test_sigma_named_value_float_golden():
    f = codec.sigma_fields(0.8125, 12346)
    assert f == dict(time_boot_ms=12346, name=b"sigma", value=0.8125)
    msg = roundtrip("NAMED_VALUE_FLOAT", f)
    assert codec.sigma_from_message(msg) == 0.8125
    assert codec.named_value_float_from_message(msg) == ("sigma", 0.8125, 12346)
    other = roundtrip("NAMED_VALUE_FLOAT", codec.named_value_float_fields("sigmax", 1.0, 0))
    assert codec.sigma_from_message(other) is None
    with pytest.raises(codec.CodecError, match="10 ASCII"):
        codec.named_value_float_fields("a_much_too_long_name", 1.0, 0)
    with pytest.raises(codec.CodecError, match="sigma"):
        codec.sigma_fields(float("inf"), 0)


def test_vehicle_state_from_telemetry_recovers_the_local_frame():
    origin = GeodeticOrigin(47.39, 8.54, 400.0)
    pos = np.array([1234.5, -678.9, -150.0])
    lat, lon, alt = (float(v) for v in geodetic_from_ned(pos, origin))
    s = level_east_state(pos_ned_m=pos, lat_deg=lat, lon_deg=lon, alt_msl_m=alt)
    att = codec.attitude_quaternion_from_message(
        roundtrip("ATTITUDE_QUATERNION", codec.attitude_quaternion_fields(s, 0))
    )
    gp = codec.global_position_from_message(
        roundtrip("GLOBAL_POSITION_INT", codec.global_position_int_fields(s, 0, 400.0))
    )
    air = codec.vfr_hud_from_message(roundtrip("VFR_HUD", codec.vfr_hud_fields(s)))
    got = codec.vehicle_state_from_telemetry(3.0, att, gp, air, origin)
    np.testing.assert_allclose(got.pos_ned_m, pos, atol=0.02)  # degE7 is about 1 cm
    np.testing.assert_allclose(got.vel_ned_mps, s.vel_ned_mps, atol=0.005)
    np.testing.assert_allclose(got.R_ned_frd, s.R_ned_frd, atol=1e-6)
    assert got.airspeed_mps == 30.5 and got.t_s == 3.0 and math.isnan(got.alpha_rad)


def _same_state(a: VehicleState, b: VehicleState) -> None:
    """Field by field, bit for bit: arrays of one dtype, shape and content, read-only."""
    for name in VehicleState.__slots__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(y, np.ndarray):
            assert type(x) is np.ndarray and x.dtype == y.dtype and x.shape == y.shape, name
            assert x.tobytes() == y.tobytes() and not x.flags.writeable, name
        else:
            assert type(x) is type(y) and np.array_equal(x, y, equal_nan=True), name


def test_vehicle_state_from_telemetry_trusted_path_equals_the_constructor():
    """The decoders' read-only arrays take VehicleState.trusted; the state equals the checked
    constructor's from the same values, and other arrays still go through the constructor."""
    origin = GeodeticOrigin(47.39, 8.54, 400.0)
    rng = np.random.default_rng(23)
    for i in range(300):
        s = level_east_state(
            pos_ned_m=rng.normal(0.0, 2000.0, 3),
            vel_ned_mps=rng.normal(0.0, 30.0, 3),
            R_ned_frd=so3.exp(rng.normal(0.0, 2.0, 3)),
            rate_frd_rps=rng.normal(0.0, 1.0, 3),
            lat_deg=47.39 + rng.normal(0.0, 0.02),
            lon_deg=8.54 + rng.normal(0.0, 0.02),
        )
        att = codec.attitude_quaternion_from_message(
            roundtrip("ATTITUDE_QUATERNION", codec.attitude_quaternion_fields(s, 0))
        )
        gp = codec.global_position_from_message(
            roundtrip("GLOBAL_POSITION_INT", codec.global_position_int_fields(s, 0, 400.0))
        )
        air = (
            None
            if i % 5 == 0
            else codec.vfr_hud_from_message(roundtrip("VFR_HUD", codec.vfr_hud_fields(s)))
        )
        got = codec.vehicle_state_from_telemetry(3.0, att, gp, air, origin)
        want = VehicleState(
            t_s=3.0,
            pos_ned_m=codec.ned_from_geodetic(gp.lat_deg, gp.lon_deg, gp.alt_msl_m, origin),
            vel_ned_mps=gp.vel_ned_mps,
            R_ned_frd=att.R_ned_frd,
            rate_frd_rps=att.rate_frd_rps,
            airspeed_mps=float("nan") if air is None else air.airspeed_mps,
            lat_deg=gp.lat_deg,
            lon_deg=gp.lon_deg,
            alt_msl_m=gp.alt_msl_m,
            throttle=float("nan") if air is None else air.throttle,
        )
        _same_state(got, want)
        assert got.R_ned_frd is att.R_ned_frd  # shared: read-only, nobody writes it
    # writeable arrays (a caller's own) are copied by the constructor, not shared
    att_w = codec.AttitudeReading(att.time_boot_ms, att.quat_wxyz, att.R_ned_frd.copy(), [0, 0, 1])
    got = codec.vehicle_state_from_telemetry(3.0, att_w, gp, air, origin)
    assert got.R_ned_frd is not att_w.R_ned_frd and not got.R_ned_frd.flags.writeable
    assert got.rate_frd_rps.dtype == np.float64 and got.rate_frd_rps.tolist() == [0.0, 0.0, 1.0]
    gp_bad = codec.GlobalPosition(0, gp.lat_deg, gp.lon_deg, gp.alt_msl_m, 0.0, [1.0, 2.0], None)
    with pytest.raises(ValueError, match="vel_ned_mps must have shape"):
        codec.vehicle_state_from_telemetry(3.0, att, gp_bad, air, origin)


def test_attitude_quaternion_decoder_equals_its_general_form():
    """The decoder's matrix from four floats is so3.matrix_from_quat_wxyz of the (4,) array, and
    it refuses the same quaternions with the same message."""
    rng = np.random.default_rng(29)
    special = [0.0, -0.0, 1e-300, 1e300, math.inf, -math.inf, math.nan]
    qs = np.concatenate([rng.normal(size=(2000, 4)), rng.choice(special, size=(300, 4))])

    class Msg:
        time_boot_ms, rollspeed, pitchspeed, yawspeed = 7, 0.25, -0.0, 1e-3

    for q in qs.tolist():
        m = Msg()
        m.q1, m.q2, m.q3, m.q4 = q
        arr = np.array(q)
        try:
            with np.errstate(over="ignore"):
                R = so3.matrix_from_quat_wxyz(arr[None, :])[0]
        except ValueError as exc:
            with pytest.raises(codec.CodecError) as got:
                codec.attitude_quaternion_from_message(m)
            assert str(got.value) == f"ATTITUDE_QUATERNION q = {arr.tolist()}: {exc}"
            continue
        a = codec.attitude_quaternion_from_message(m)
        assert a.R_ned_frd.tobytes() == R.tobytes()
        assert a.quat_wxyz.tobytes() == (arr / np.linalg.norm(arr)).tobytes()
        assert a.rate_frd_rps.tobytes() == np.array([0.25, -0.0, 1e-3]).tobytes()
        assert not (a.R_ned_frd.flags.writeable or a.quat_wxyz.flags.writeable)
        assert not a.rate_frd_rps.flags.writeable


def test_wind_check_fast_path_accepts_and_refuses_as_the_full_check():
    """_wind_checked's sum-of-squares precheck against the check it skips, at the speed limit,
    for huge, non-finite and signed-zero components."""
    rng = np.random.default_rng(31)
    special = [0.0, -0.0, 1e-300, 1e200, -1e200, 100.0, -100.0, math.inf, -math.inf, math.nan]
    limit = codec.WIND_MAX_MPS
    edge = [[limit, 0.0, 0.0], [np.nextafter(limit, 200.0), -0.0, 0.0], [57.735026918962575] * 3]
    winds = np.concatenate([rng.normal(0.0, 40.0, (3000, 3)), rng.choice(special, (1000, 3)), edge])

    def full(w):
        ok = np.all(np.isfinite(w))
        with np.errstate(over="ignore"):
            return ok and not float(np.linalg.norm(w)) > limit

    for w in winds:
        if full(w):
            got = codec._wind_checked(tuple(w.tolist()))
            assert got.tobytes() == w.tobytes() and got.dtype == np.float64
        else:
            with pytest.raises(codec.CodecError, match=re.escape(f"got {w}")):
                with np.errstate(over="ignore"):
                    codec._wind_checked(tuple(w.tolist()))
    with pytest.raises(codec.CodecError, match="wind must be 3 finite NED values"):
        codec._wind_checked([1.0, 2.0])


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-1.5, 1.5),
    st.floats(-1.5, 1.5),
    st.floats(-3.14, 3.14),
    st.lists(st.floats(-300, 300), min_size=3, max_size=3),
)
def test_heading_fields_agree_with_yaw_everywhere(roll, pitch, yaw, vel):
    s = level_east_state(R_ned_frd=so3.matrix_from_euler(roll, pitch, yaw), vel_ned_mps=vel)
    hdg_cdeg = codec.global_position_int_fields(s, 0, 0)["hdg"]
    expect = math.degrees(yaw) % 360.0 * 100.0
    assert min(abs(hdg_cdeg - expect), 36000 - abs(hdg_cdeg - expect)) <= 0.5 + 1e-6
    assert 0 <= hdg_cdeg < 36000
    assert 0 <= codec.vfr_hud_fields(s)["heading"] < 360


# --- SET_ATTITUDE_TARGET -----------------------------------------------------------------------


def test_attitude_target_rates_and_thrust_golden_px4():
    t = AttitudeTarget(rate_frd_rps=[0.1, -0.2, 0.3], thrust=0.6)
    f = codec.attitude_target_fields(t, target_system=2, target_component=1, time_boot_ms=777)
    assert f == dict(
        time_boot_ms=777,
        target_system=2,
        target_component=1,
        type_mask=128,  # attitude ignored, rates and throttle used (as MAVSDK set_attitude_rate)
        q=[1.0, 0.0, 0.0, 0.0],
        body_roll_rate=0.1,
        body_pitch_rate=-0.2,
        body_yaw_rate=0.3,
        thrust=0.6,
    )
    got = codec.attitude_target_from_message(roundtrip("SET_ATTITUDE_TARGET", f))
    assert got.quat_wxyz is None
    np.testing.assert_allclose(got.rate_frd_rps, [0.1, -0.2, 0.3], rtol=1e-7)
    assert got.thrust == pytest.approx(0.6, rel=1e-7)


def test_attitude_target_quaternion_and_thrust_golden_ardupilot():
    q = so3.quat_wxyz_from_matrix(so3.matrix_from_euler(math.radians(20), math.radians(5), 0.0))
    f = codec.attitude_target_fields(AttitudeTarget(quat_wxyz=q, thrust=0.55), 3, 1, 0)
    assert f["type_mask"] == 7  # all three rates ignored
    assert f["q"] == pytest.approx(list(q))
    assert (f["body_roll_rate"], f["body_pitch_rate"], f["body_yaw_rate"]) == (0.0, 0.0, 0.0)
    got = codec.attitude_target_from_message(roundtrip("SET_ATTITUDE_TARGET", f))
    assert got.rate_frd_rps is None
    np.testing.assert_allclose(got.quat_wxyz, q, atol=1e-7)
    assert got.thrust == pytest.approx(0.55, rel=1e-7)


def test_attitude_target_masks_for_each_combination():
    assert codec.attitude_target_fields(AttitudeTarget(), 1, 1, 0)["type_mask"] == 199
    assert (
        codec.attitude_target_fields(AttitudeTarget(rate_frd_rps=[0, 0, 0]), 1, 1, 0)["type_mask"]
        == 192
    )
    with pytest.raises(codec.CodecError, match="not finite"):
        codec.attitude_target_fields(AttitudeTarget(thrust=float("nan")), 1, 1, 0)


def _sat(type_mask: int, rates=(0.1, 0.2, 0.3), q=(1.0, 0, 0, 0), thrust=0.5):
    return message(
        "SET_ATTITUDE_TARGET",
        dict(
            time_boot_ms=0, target_system=1, target_component=1, type_mask=type_mask, q=list(q),
            body_roll_rate=rates[0], body_pitch_rate=rates[1], body_yaw_rate=rates[2],
            thrust=thrust,
        ),
    )  # fmt: skip


@pytest.mark.parametrize(
    "mask, rates, quat, thrust",
    [
        (0, [0.1, 0.2, 0.3], [1, 0, 0, 0], 0.5),
        (128, [0.1, 0.2, 0.3], None, 0.5),
        (128 | 64, [0.1, 0.2, 0.3], None, None),
        (128 | 4, [0.1, 0.2, 0.0], None, 0.5),  # yaw-rate ignore alone: that axis reads 0
        (128 | 1, [0.0, 0.2, 0.3], None, 0.5),
        (128 | 2, [0.1, 0.0, 0.3], None, 0.5),
        (7, None, [1, 0, 0, 0], 0.5),
        (199, None, None, None),
    ],
)
def test_attitude_target_from_message_honours_each_ignore_bit(mask, rates, quat, thrust):
    got = codec.attitude_target_from_message(_sat(mask))
    if rates is None:
        assert got.rate_frd_rps is None
    else:
        np.testing.assert_allclose(got.rate_frd_rps, rates)
    if quat is None:
        assert got.quat_wxyz is None
    else:
        np.testing.assert_array_equal(got.quat_wxyz, quat)
    assert got.thrust == thrust


def test_attitude_target_all_finite_looks_at_ignored_fields_too():
    assert codec.attitude_target_all_finite(_sat(128))
    assert not codec.attitude_target_all_finite(_sat(128, q=(float("nan"), 0, 0, 0)))
    assert not codec.attitude_target_all_finite(_sat(0, rates=(0.1, float("inf"), 0)))


# --- wind (issue 11): WIND_COV (PX4) and WIND (ArduPilot) --------------------------------------


@pytest.mark.parametrize("wind", [(0.0, 8.0, 0.0), (-3.0, 4.0, 0.5), (10.0, 0.0, 0.0)])
def test_wind_cov_roundtrips_ned(wind):
    msg = roundtrip("WIND_COV", codec.wind_cov_fields(wind, 123, 600.0))
    np.testing.assert_allclose(codec.wind_from_wind_cov(msg), wind, atol=1e-6)


def test_ardupilot_wind_golden_and_roundtrip():
    """ArduPlane's convention: direction the wind comes from, atan2(-wind_e, -wind_n). A wind
    blowing east (from the west) reads -90 deg; speed is |wind| over all three axes."""
    f = codec.ardupilot_wind_fields((0.0, 8.0, 0.0))
    assert f["direction"] == pytest.approx(-90.0) and f["speed"] == pytest.approx(8.0)
    f = codec.ardupilot_wind_fields((-5.0, 0.0, 0.0))  # blowing south: from the north
    assert f["direction"] == pytest.approx(0.0)
    for wind in [(0.0, 8.0, 0.0), (-3.0, 4.0, 0.5), (6.0, -2.0, -1.0)]:
        msg = roundtrip("WIND", codec.ardupilot_wind_fields(wind))
        np.testing.assert_allclose(codec.wind_from_ardupilot_wind(msg), wind, atol=1e-5)


@pytest.mark.parametrize("bad", [(np.nan, 0.0, 0.0), (1e3, 0.0, 0.0), (np.inf, 0.0, 0.0)])
def test_wind_out_of_range_is_a_codec_error(bad):
    with pytest.raises(codec.CodecError):
        codec.wind_cov_fields(bad, 0, 0.0)
    msg = roundtrip("WIND_COV", dict(codec.wind_cov_fields((1.0, 2.0, 0.0), 0, 0.0), wind_x=bad[0]))
    with pytest.raises(codec.CodecError):
        codec.wind_from_wind_cov(msg)
    msg = roundtrip("WIND", dict(direction=0.0, speed=bad[0], speed_z=0.0))
    with pytest.raises(codec.CodecError):
        codec.wind_from_ardupilot_wind(msg)


def test_a_state_is_checked_once_and_a_non_finite_one_always_refused(monkeypatch):
    """_check_state remembers the last finite state (frozen, read-only arrays: it stays finite),
    so a poll's several messages of one state check it once; any other state is checked."""
    ok = level_east_state()
    calls = []
    real = VehicleState.is_finite
    monkeypatch.setattr(VehicleState, "is_finite", lambda s: calls.append(s) or real(s))
    for _ in range(3):
        codec.global_position_int_fields(ok, 1, 500.0)
        codec.attitude_quaternion_fields(ok, 1)
    assert calls == [ok]
    bad = level_east_state(airspeed_mps=float("nan"))
    for _ in range(2):
        with pytest.raises(codec.CodecError, match="not finite"):
            codec.attitude_fields(bad, 1)
    assert calls == [ok, bad, bad]
    other = banked_state()
    codec.vfr_hud_fields(other)
    codec.vfr_hud_fields(ok)  # found finite before another was: checked again
    assert calls == [ok, bad, bad, other, ok]


def test_global_position_int_fields_as_the_unit_helpers_give_them():
    """The 25 Hz GLOBAL_POSITION_INT spells deg_e7, mm and cm_s_int16 out: the same integers."""
    for s in (level_east_state(), banked_state(), level_east_state(vel_ned_mps=[400.0, -1e3, 0.0])):
        vn, ve, vd = s.vel_ned_mps
        f = codec.global_position_int_fields(s, 7, 12.5)
        assert f == dict(
            time_boot_ms=7,
            lat=codec.deg_e7("lat_deg", s.lat_deg), lon=codec.deg_e7("lon_deg", s.lon_deg),
            alt=codec.mm("alt_msl_m", s.alt_msl_m),
            relative_alt=codec.mm("relative_alt_m", s.alt_msl_m - 12.5),
            vx=codec.cm_s_int16("vel_n_mps", vn), vy=codec.cm_s_int16("vel_e_mps", ve),
            vz=codec.cm_s_int16("vel_d_mps", vd),
            hdg=codec.cdeg_from_rad("yaw_rad", codec.yaw_rad(s.R_ned_frd)),
        )  # fmt: skip
