"""aircraft/flight_stack.py flying real JSBSim: HOLD, rate tracking, failsafe, personalities."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aircraft.fdm import Aircraft, CrashError
from aircraft.flight_stack import ControlRateError, FlightStack, control_decimation
from controllers.geodesy import GeodeticOrigin
from controllers.so3 import matrix_from_euler, quat_wxyz_from_matrix
from controllers.types import AttitudeTarget, FlightMode, Personality

ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)
NAN = float("nan")


def make(airspeed_mps: float = 30.0, alt_m: float = 300.0, **kw) -> FlightStack:
    ac = Aircraft(origin=ORIGIN, pos_ned_m=(0.0, 0.0, -alt_m), airspeed_mps=airspeed_mps)
    return FlightStack(ac, **kw)


def rates(p: float = 0.0, q: float = 0.0, r: float = 0.0, thrust=None) -> AttitudeTarget:
    return AttitudeTarget(rate_frd_rps=np.array([p, q, r]), thrust=thrust)


def stream(fs: FlightStack, target: AttitudeTarget, until_s: float, period_s: float = 0.05):
    """Offer `target` every period_s (20 Hz, as MAVSDK streams) until until_s; the last time."""
    t_next = fs.t_s
    last = None
    while fs.t_s < until_s - 1e-9:
        if fs.t_s >= t_next - 1e-9:
            assert fs.offer_setpoint(target, fs.t_s)
            last = fs.t_s
            t_next += period_s
        fs.step()
    return last


def offboard(fs: FlightStack, target: AttitudeTarget) -> None:
    assert fs.offer_setpoint(target, fs.t_s)
    assert fs.request_mode(FlightMode.EXTERNAL, fs.t_s)


# ---------------------------------------------------------------------------------------- HOLD


@pytest.mark.parametrize("airspeed_mps", [25.0, 30.0, 35.0])
def test_hold_keeps_altitude_and_airspeed_for_30_s(airspeed_mps):
    fs = make(airspeed_mps)
    ac = fs.aircraft
    assert fs.mode is FlightMode.HOLD
    h0 = ac.read("alt_msl_m")
    dh = dv = 0.0
    heading0 = ac.read("yaw_rad")
    turned = 0.0
    last = heading0
    while fs.t_s < 30.0:
        for _ in range(6):
            fs.step()
        dh = max(dh, abs(ac.read("alt_msl_m") - h0))
        dv = max(dv, abs(ac.read("airspeed_mps") - airspeed_mps))
        psi = ac.read("yaw_rad")
        turned += (psi - last + math.pi) % (2 * math.pi) - math.pi
        last = psi
    assert dh < 2.0, f"altitude wandered {dh:.2f} m"
    assert dv < 0.5, f"airspeed wandered {dv:.2f} m/s"
    # it orbits clockwise (heading increasing) around its centre at the loiter radius
    assert turned > math.radians(120.0)
    st = fs.state()
    cn, ce = fs.status().extra["hold_center_ned_m"]
    radius = fs.status().extra["hold_radius_m"]
    assert math.hypot(st.pos_ned_m[0] - cn, st.pos_ned_m[1] - ce) == pytest.approx(radius, rel=0.1)
    assert fs.status().failsafes == 0


def test_hold_underspeed_latch_gives_full_throttle_through_the_slew_limit():
    """TECS's pieces in HOLD (controllers.tecs): an Aerosonde trimmed at 17 m/s told to hold
    21 m/s is below v_min (18 m/s): the latch asks full throttle, reached at the slew limit (1 per
    second from the trim throttle) and held until the airspeed is back above v_min + 2 m/s. The
    speed PI alone (4 m/s of error at 0.1 per m/s) would ask about half of it."""
    ac = Aircraft(
        airframe="aerosonde", origin=ORIGIN, pos_ned_m=(0.0, 0.0, -300.0), airspeed_mps=17.0
    )
    fs = FlightStack(ac, cruise_airspeed_mps=21.0)
    slew = fs.airframe.guidance.throttle_slew_per_s
    dt = 1.0 / fs.control_hz
    prev = ac.read("throttle_cmd")
    t_full = None
    trace = []
    while fs.t_s < 2.0:
        fs.step()
        thr = ac.read("throttle_cmd")
        assert thr - prev <= slew * dt + 1e-9
        prev = thr
        if t_full is None and thr >= 1.0 - 1e-12:
            t_full = fs.t_s
        trace.append((fs.t_s, thr, ac.read("airspeed_mps")))
    assert t_full == pytest.approx((1.0 - ac.trim_throttle) / slew, abs=0.1)
    t, thr, v = np.array(trace).T
    # above v_min, within the hysteresis: still latched at full throttle
    held = (t >= t_full) & (v > 19.0) & (v < 19.8)
    assert held.any() and np.all(thr[held] == pytest.approx(1.0))
    # above v_min + hysteresis: released, the throttle comes down (at the slew limit)
    assert thr[-1] < 0.6 and v[-1] > 20.5


# ------------------------------------------------------------------------- rate tracking (PX4)


@pytest.mark.parametrize(
    ("axis", "amplitude"), [(0, 0.3), (0, -0.3), (1, 0.1), (1, -0.1), (2, 0.1), (2, -0.1)]
)
def test_body_rate_step_tracking(axis, amplitude):
    fs = make(30.0)
    ac = fs.aircraft
    zero = rates(thrust=ac.trim_throttle)
    offboard(fs, zero)
    stream(fs, zero, 0.5)
    sp = [0.0, 0.0, 0.0]
    sp[axis] = amplitude
    target = rates(*sp, thrust=ac.trim_throttle)
    stream(fs, target, 1.5)
    samples = []
    while fs.t_s < 2.0:  # 1.0 to 1.5 s after the step
        assert fs.offer_setpoint(target, fs.t_s)
        for _ in range(6):
            fs.step()
            samples.append(ac.rates_frd_rps()[axis])
    measured = float(np.mean(samples))
    assert fs.mode is FlightMode.EXTERNAL
    assert math.copysign(1.0, measured) == math.copysign(1.0, amplitude)
    assert measured == pytest.approx(amplitude, rel=0.08), f"mean rate {measured} after 1 s"
    # no limit cycle: without the backlash inverse, c172x's elevator hysteresis made q ripple by
    # about 12 % around its mean
    assert np.max(np.abs(np.array(samples) / amplitude - 1.0)) < 0.08
    # the surface that made it moved the measured way: +aileron +p, +elevator -q, +rudder -r
    cmd = ac.controls()
    surface = (cmd.aileron, -cmd.elevator, -cmd.rudder)[axis]
    assert math.copysign(1.0, surface) == math.copysign(1.0, amplitude)


def test_rate_setpoints_are_clamped_to_the_airframe_limits():
    fs = make()
    lim = fs.max_rate_frd_rps()
    assert np.allclose(lim, fs.airframe.max_rate_frd_rps)
    offboard(fs, rates(10.0, -10.0, 10.0, thrust=0.6))
    fs.step()
    assert np.allclose(fs.rate_setpoint_frd_rps, [lim[0], -lim[1], lim[2]])


def test_thrust_is_raw_throttle():
    fs = make()
    offboard(fs, rates(thrust=0.3))
    fs.step()
    assert fs.aircraft.read("throttle_cmd") == pytest.approx(0.3)
    assert fs.offer_setpoint(rates(thrust=1.7), fs.t_s)
    fs.run_until(fs.t_s + 0.05)
    assert fs.aircraft.read("throttle_cmd") == 1.0


# ------------------------------------------------------------------------------ loss failsafe


@pytest.mark.parametrize("timeout_s", [1.0, 0.5])
def test_loss_failsafe_fires_between_timeout_and_timeout_plus_0_2_s(timeout_s):
    fs = make()
    if timeout_s != 1.0:
        assert fs.set_param("COM_OF_LOSS_T", timeout_s)
    target = rates(0.05, thrust=0.6)
    offboard(fs, target)
    t_last = stream(fs, target, 2.0)
    assert fs.mode is FlightMode.EXTERNAL
    while fs.mode is FlightMode.EXTERNAL and fs.t_s < t_last + 3.0:
        fs.step()
    t_fs = fs.status().extra["last_failsafe_t_s"]
    assert fs.mode is FlightMode.HOLD
    assert timeout_s <= t_fs - t_last <= timeout_s + 0.2
    assert fs.status().failsafes == 1
    # back in HOLD it holds the altitude it had when it fell back
    assert fs.status().extra["hold_alt_msl_m"] == pytest.approx(
        fs.aircraft.read("alt_msl_m"), abs=1.0
    )


def test_hold_recovers_from_a_banked_failsafe():
    fs = make()
    ac = fs.aircraft
    target = rates(0.3, thrust=0.6)  # rolling right, nothing else: about 45 deg of bank
    offboard(fs, target)
    stream(fs, target, 2.5)
    fs.run_until(4.0)
    status = fs.status()
    assert fs.mode is FlightMode.HOLD and status.extra["failsafe_active"]
    assert math.degrees(ac.read("roll_rad")) > 40.0
    h_ref = status.extra["hold_alt_msl_m"]
    fs.run_until(40.0)
    assert abs(ac.read("alt_msl_m") - h_ref) < 3.0
    assert abs(ac.read("airspeed_mps") - 30.0) < 1.0
    assert 5.0 < math.degrees(ac.read("roll_rad")) < 31.0  # back in the clockwise orbit
    assert fs.request_mode(FlightMode.HOLD, fs.t_s)
    assert not fs.status().extra["failsafe_active"]


def test_nan_setpoints_change_nothing():
    fs = make()
    good = rates(0.1, thrust=0.6)
    offboard(fs, good)
    t_good = fs.t_s
    fs.run_until(0.2)
    before = fs.status()
    bad = [
        rates(NAN, thrust=0.6),
        rates(0.0, math.inf, 0.0, thrust=0.6),
        rates(0.0, thrust=NAN),
        AttitudeTarget(quat_wxyz=np.array([NAN, 0.0, 0.0, 0.0]), thrust=0.5),
        AttitudeTarget(thrust=0.5),  # nothing usable
        AttitudeTarget(quat_wxyz=np.zeros(4)),  # zero quaternion
    ]
    for target in bad:
        assert not fs.offer_setpoint(target, fs.t_s)
    assert not fs.offer_setpoint(good, NAN)
    after = fs.status()
    assert after.setpoints_rejected == before.setpoints_rejected + len(bad) + 1
    assert after.setpoints_accepted == before.setpoints_accepted
    assert after.extra["last_setpoint_t_s"] == t_good  # a bad setpoint is no proof of life
    fs.run_until(0.3)
    assert fs.rate_setpoint_frd_rps == pytest.approx((0.1, 0.0, 0.0))
    assert fs.aircraft.read("throttle_cmd") == pytest.approx(0.6)
    fs.run_until(t_good + 1.25)
    assert fs.mode is FlightMode.HOLD and fs.status().failsafes == 1


def test_px4_offboard_needs_a_setpoint_stream():
    fs = make()
    assert not fs.request_mode(FlightMode.EXTERNAL, fs.t_s)
    assert fs.mode is FlightMode.HOLD
    # setpoints in HOLD are taken (the stream that makes OFFBOARD possible) but not flown
    assert fs.offer_setpoint(rates(0.3, thrust=0.6), fs.t_s)
    fs.run_until(0.5)
    assert fs.rate_setpoint_frd_rps != pytest.approx((0.3, 0.0, 0.0))
    # a stale stream (older than COM_OF_LOSS_T) is not enough
    fs.run_until(1.6)
    assert not fs.request_mode(FlightMode.EXTERNAL, fs.t_s)
    assert fs.offer_setpoint(rates(0.3, thrust=0.6), fs.t_s)
    assert fs.request_mode(FlightMode.EXTERNAL, fs.t_s)
    fs.step()
    assert fs.rate_setpoint_frd_rps == pytest.approx((0.3, 0.0, 0.0))
    assert fs.request_mode(FlightMode.HOLD, fs.t_s) and fs.mode is FlightMode.HOLD


# -------------------------------------------------------------------------------- rates, time


@pytest.mark.parametrize("control_hz", [50.0, 70.0, 0.0, -60.0, 240.0, NAN])
def test_control_rate_must_divide_physics_rate(control_hz):
    ac = Aircraft(origin=ORIGIN)
    with pytest.raises(ControlRateError) as info:
        FlightStack(ac, control_hz=control_hz)
    assert f"{control_hz:g} Hz" in str(info.value) and "120 Hz" in str(info.value)


def test_control_rates_that_divide():
    assert control_decimation(120.0, 60.0) == 2
    assert control_decimation(120.0, 120.0) == 1
    assert control_decimation(120.0, 40.0) == 3
    ac = Aircraft(origin=ORIGIN)
    with pytest.raises(ControlRateError, match="100 Hz"):
        FlightStack(ac, physics_hz=100.0)
    fs = FlightStack(ac, physics_hz=120.0, control_hz=30.0)
    fs.run_until(1.0)
    assert fs.t_s == 1.0 and ac.steps == 120


# ------------------------------------------------------------------------------- ArduPilot


def quat(roll_rad: float, pitch_rad: float, yaw_rad: float = 0.0) -> np.ndarray:
    return quat_wxyz_from_matrix(matrix_from_euler(roll_rad, pitch_rad, yaw_rad))


def test_ardupilot_follows_the_quaternion_bank_and_ignores_rates():
    fs = make(personality=Personality.ARDUPILOT)
    ac = fs.aircraft
    target = AttitudeTarget(
        quat_wxyz=quat(math.radians(30.0), ac.trim_pitch_rad, 2.0),
        rate_frd_rps=np.array([1.0, 0.0, 0.0]),  # ArduPlane ignores body rates
        thrust=0.65,
    )
    assert not fs.offer_setpoint(target, fs.t_s)  # not in GUIDED yet
    assert fs.request_mode(FlightMode.EXTERNAL, fs.t_s)  # GUIDED needs no stream
    stream(fs, target, 4.0)
    assert math.degrees(ac.read("roll_rad")) == pytest.approx(30.0, abs=2.0)
    assert abs(ac.read("pitch_rad") - ac.trim_pitch_rad) < math.radians(3.0)
    assert ac.read("throttle_cmd") == pytest.approx(0.65)
    assert ac.read("r_rps") > 0.1  # a coordinated right turn yaws right
    assert not fs.offer_setpoint(rates(0.3), fs.t_s)  # rates alone: nothing ArduPlane uses


def test_ardupilot_parameter_names_and_failsafe():
    fs = make(personality="ardupilot", loss_timeout_s=0.5)
    names = {p.name for p in fs.params()}
    assert {"GUID_TIMEOUT", "RLL_RATE_P", "PTCH_RATE_I", "YAW_RATE_FF", "AIRSPEED_CRUISE"} <= names
    assert "COM_OF_LOSS_T" not in names
    assert fs.get_param("GUID_TIMEOUT") == 0.5
    assert fs.request_mode(FlightMode.EXTERNAL, fs.t_s)
    fs.run_until(0.7)  # no setpoint at all: the loss timer runs from entering GUIDED
    assert fs.mode is FlightMode.HOLD and fs.status().failsafes == 1


def test_px4_attitude_setpoint_without_rates():
    fs = make()
    target = AttitudeTarget(quat_wxyz=quat(math.radians(-20.0), fs.aircraft.trim_pitch_rad))
    offboard(fs, target)
    stream(fs, target, 3.0)
    assert math.degrees(fs.aircraft.read("roll_rad")) == pytest.approx(-20.0, abs=2.0)


# ------------------------------------------------------------------------- params, arm, crash


def test_px4_parameters():
    fs = make()
    by_name = {p.name: p for p in fs.params()}
    for name in ("COM_OF_LOSS_T", "FW_RR_P", "FW_RR_I", "FW_PR_P", "FW_YR_P", "FW_AIRSPD_TRIM"):
        assert name in by_name
    assert by_name["COM_OF_LOSS_T"].value == 1.0
    assert by_name["FW_AIRSPD_TRIM"].value == 30.0
    assert by_name["FW_RR_P"].value == fs.airframe.roll_gains.kp
    assert by_name["FW_AIRSPD_TRIM"].minimum == fs.airframe.min_cruise_airspeed_mps
    assert fs.set_param("FW_RR_P", 5.0) and fs.get_param("FW_RR_P") == 5.0
    assert not fs.set_param("FW_RR_P", -1.0)
    assert not fs.set_param("FW_RR_P", NAN)
    assert not fs.set_param("FW_AIRSPD_TRIM", 10.0)
    assert not fs.set_param("NO_SUCH_PARAM", 1.0)
    assert fs.get_param("FW_RR_P") == 5.0
    with pytest.raises(KeyError, match="COM_OF_LOSS_T"):
        fs.get_param("NO_SUCH_PARAM")


def test_cruise_airspeed_parameter_moves_hold_airspeed():
    fs = make(30.0)
    assert fs.set_param("FW_AIRSPD_TRIM", 32.0)
    fs.run_until(20.0)
    assert fs.aircraft.read("airspeed_mps") == pytest.approx(32.0, abs=0.5)


def test_arming():
    fs = make()
    assert fs.status().armed
    assert fs.request_arm(True, 0.0)
    assert not fs.request_arm(False, 0.0)  # no disarming in flight
    assert fs.status().armed


def test_nose_down_into_the_ground_is_a_crash():
    fs = make(alt_m=60.0)
    target = rates(0.0, -0.5, 0.0, thrust=1.0)
    offboard(fs, target)
    with pytest.raises(CrashError):
        stream(fs, target, 30.0)
    assert fs.status().crashed
    assert "crashed" in fs.status().extra["crash"]
    with pytest.raises(CrashError):
        fs.step()
    # a crashed aircraft takes no setpoint and no mode
    assert not fs.offer_setpoint(target, fs.t_s)
    assert not fs.request_mode(FlightMode.HOLD, fs.t_s)


def test_personality_checked():
    ac = Aircraft(origin=ORIGIN)
    with pytest.raises(ValueError, match="px4"):
        FlightStack(ac, personality="inav")


# ------------------------------------------------------------- item 5: hostile parameters

HOLD_FLIGHT_S = 60.0
SAMPLE_EVERY = 6  # physics steps (20 Hz at 120 Hz)


def _hold_flight(name: str, value: float) -> dict:
    """Fly HOLD for HOLD_FLIGHT_S with one parameter set; what a pilot would look at."""
    fs = make()
    assert fs.set_param(name, value), f"{name} = {value:g} refused"
    ac = fs.aircraft
    h0 = ac.read("alt_msl_m")
    rows = []
    while fs.t_s < HOLD_FLIGHT_S:
        for _ in range(SAMPLE_EVERY):
            fs.step()
        st = fs.state()
        ex = fs.status().extra
        cn, ce = ex["hold_center_ned_m"]
        off = math.hypot(st.pos_ned_m[0] - cn, st.pos_ned_m[1] - ce) - ex["hold_radius_m"]
        rows.append((fs.t_s, st.alt_msl_m - h0, ac.read("airspeed_mps"), *st.rate_frd_rps, off))
    r = np.array(rows)
    t = r[:, 0]
    late = t > HOLD_FLIGHT_S - 15.0
    before = (t > HOLD_FLIGHT_S - 30.0) & ~late
    # oscillation: body rates about their 2 s running mean (the orbit's steady rates removed)
    k = int(round(2.0 / (SAMPLE_EVERY / fs.physics_hz)))
    kernel = np.ones(k) / k
    wobble = np.stack(
        [r[:, i] - np.convolve(r[:, i], kernel, mode="same") for i in (3, 4, 5)], axis=1
    )
    inner = slice(k, len(r) - k)  # away from the running mean's edges
    wl, wb = late.copy(), before.copy()
    wl[: inner.start] = wl[inner.stop :] = False
    wb[: inner.start] = wb[inner.stop :] = False
    return dict(
        max_dh_m=float(np.abs(r[:, 1]).max()),
        airspeed_late_mps=(float(r[late, 2].min()), float(r[late, 2].max())),
        cruise_mps=fs.get_param("FW_AIRSPD_TRIM"),
        wobble_late_rps=wobble[wl].std(axis=0),
        wobble_before_rps=wobble[wb].std(axis=0),
        orbit_off_late_m=float(np.abs(r[late, 6]).max()),
        radius_m=fs.status().extra["hold_radius_m"],
        mode=fs.mode,
        failsafes=fs.status().failsafes,
    )


def test_item5_every_parameter_at_both_ends_of_its_range_stays_flyable():
    """Each published parameter at its minimum and at its maximum, one at a time, flown for
    60 s of HOLD on real JSBSim: altitude held, airspeed at the cruise value, the orbit flown,
    and no oscillation of the body rates (neither a limit cycle nor a growing one)."""
    specs = make().params()
    bad = []
    worst = dict(dh=0.0, wobble=0.0, orbit=0.0)
    for p in specs:
        for value in (p.minimum, p.maximum):
            m = _hold_flight(p.name, value)
            v_lo, v_hi = m["airspeed_late_mps"]
            wl, wb = m["wobble_late_rps"], m["wobble_before_rps"]
            why = []
            if m["max_dh_m"] > 15.0:
                why.append(f"altitude off by {m['max_dh_m']:.1f} m")
            if v_lo < m["cruise_mps"] - 2.0 or v_hi > m["cruise_mps"] + 2.0:
                why.append(f"airspeed {v_lo:.1f}..{v_hi:.1f} m/s, cruise {m['cruise_mps']:g}")
            if m["orbit_off_late_m"] > 0.1 * m["radius_m"] + 10.0:
                why.append(f"{m['orbit_off_late_m']:.0f} m off a {m['radius_m']:.0f} m orbit")
            if np.any(wl > 0.01):
                why.append(f"body rates oscillate by {np.round(wl, 4).tolist()} rad/s")
            if np.any(wl > 1.5 * wb + 0.002):
                growth = f"{np.round(wb, 4).tolist()} -> {np.round(wl, 4).tolist()} rad/s"
                why.append(f"oscillation grows: {growth}")
            if m["mode"] is not FlightMode.HOLD or m["failsafes"]:
                why.append(f"mode {m['mode'].value}, failsafes {m['failsafes']}")
            if why:
                bad.append(f"{p.name} = {value:g}: " + "; ".join(why))
            worst["dh"] = max(worst["dh"], m["max_dh_m"])
            worst["wobble"] = max(worst["wobble"], float(wl.max()))
            worst["orbit"] = max(worst["orbit"], m["orbit_off_late_m"] / m["radius_m"])
    print(f"worst over {2 * len(specs)} flights: {worst}")
    assert not bad, "\n".join(bad)


def test_item5_zero_rate_gains_are_refused_over_mavlink_and_counted():
    """PARAM_SET of 0 for every rate-loop gain, as real MAVLink 2 bytes from an unsigned peer to
    the vehicle's endpoint over the real flight stack: each is answered with PARAM_VALUE holding
    the unchanged value, counted, and the aircraft keeps its gains; an in-range value still
    goes through."""
    from bridge.endpoint import VehicleEndpoint
    from bridge.mavlink import MavlinkStream

    fs = make()
    ep = VehicleEndpoint(fs, 1, home=ORIGIN)
    peer = MavlinkStream(77, 1)
    ep.poll(0.0)
    before = {p.name: p.value for p in fs.params()}
    gains = [n for n in before if n.startswith("FW_") and n[-2:] in ("_P", "_I", "FF")]
    assert len(gains) == 9

    def param_set(name: str, value: float) -> list[tuple[str, float]]:
        ep.receive(
            peer.encode(
                "PARAM_SET",
                dict(
                    target_system=1,
                    target_component=1,
                    param_id=name.encode(),
                    param_value=value,
                    param_type=9,
                ),
            ),
            fs.t_s,
        )
        replies = [m for data in ep.poll(fs.t_s) for m in peer.parse(data)]
        return [(m.param_id, m.param_value) for m in replies if m.get_type() == "PARAM_VALUE"]

    for name in gains:
        assert param_set(name, 0.0) == [(name, pytest.approx(before[name]))]
    assert ep.counters.params_refused == len(gains)
    assert {p.name: p.value for p in fs.params()} == before
    # the loop constants the aircraft flies with did not change either
    assert all(c[0] > 0.0 and c[1] > 0.0 and c[2] > 0.0 for c in fs._axis)
    assert param_set("FW_RR_P", 5.0) == [("FW_RR_P", 5.0)]
    assert ep.counters.params_refused == len(gains)


# --- issue 11: HOLD's alpha cap and underspeed protection, the published wind -----------------


def test_hold_never_pitches_past_the_alpha_limit_when_asked_to_climb_slowly():
    """HOLD entered 150 m below its held altitude... at the slowest cruise airspeed: the climb
    demand yields to speed (underspeed protection) and alpha stays near the airframe's limit."""
    fs = make(airspeed_mps=24.0)
    fs._h_ref += 150.0  # the altitude loop now asks for its full climb
    fs.run_until(40.0)
    alpha_max, above = fs.alpha_report
    assert alpha_max < fs.airframe.alpha_stall_rad
    assert above < 0.05
    assert fs.aircraft.read("airspeed_mps") > fs.airframe.min_trim_airspeed_mps


def test_the_stand_in_publishes_its_steady_wind():
    fs = make()
    fs.aircraft.set_wind_ned_mps([1.0, 8.0, 0.0])
    np.testing.assert_allclose(fs.wind_estimate_ned_mps(), [1.0, 8.0, 0.0], atol=1e-9)


def test_hold_descent_recovery_counts_no_height_below_v_min_s_kinetic_energy():
    """HOLD's descent recovery on the bounded shortfall (controllers.tecs.specific_energy_error
    with v_min, ArduPilot's SPE_err_max): a c172x at 30 m/s, 100 m under its held height, energy
    falling, throttle at its maximum. The whole height would be g 100 = 981 J/kg, past the 200
    J/kg that starts the recovery; bounded by the kinetic energy above v_min (24 m/s) it is
    (30^2 - 24^2) / 2 = 162 J/kg, and the recovery does not start."""
    fs = make()
    for _ in range(5):
        fs.step()
    assert fs._modes.mode is FlightMode.HOLD and fs._v_min_mps == 24.0
    fs._h_ref = fs.aircraft.read("alt_msl_m") + 100.0
    fs._throttle, fs._v_dot = 1.0, -0.1
    fs._speed_loop()
    assert not fs._recovering
    # the same shortfall with v_min at 10 m/s counts (900 - 100) / 2 = 400 J/kg: recovering
    fs._v_min_mps = 10.0
    fs._speed_loop()
    assert fs._recovering


def test_hold_energy_rate_damping_acts_on_its_error_low_passed():
    """HOLD's energy-rate damping (the c172x's: 0.1 of throttle_per_sin_gamma, tau 0.5 s): from a
    filtered error of 0, one control step of an error e moves it to (dt / tau) e, and the throttle
    by throttle_per_sin_gamma k_ste (dt / tau) e more than with the damping's error at 0."""
    from controllers import tecs

    fs = make()
    for _ in range(5):
        fs.step()
    ts = fs._tecs
    assert ts.k_ste_rate == 0.1 and ts.ste_rate_tau_s == 0.5
    fs._v_dot = -0.981  # V_dot / g = -0.1: the energy rate 0.1 short, in flight-path units
    v = fs._v_est
    e = float(tecs.ste_rate_error(fs._climb_cmd / v, -fs.aircraft.read("vd_mps"), v, fs._v_dot))
    assert e == pytest.approx(0.1, abs=0.01)
    a = fs._dt_c / ts.ste_rate_tau_s
    thr_int, throttle = fs._thr_int, fs._throttle
    fs._e_rate = 0.0
    u = fs._speed_loop()
    assert fs._e_rate == pytest.approx(a * e, rel=1e-9)
    fs._thr_int, fs._throttle, fs._e_rate = thr_int, throttle, float("nan")
    fs._v_dot = 0.0
    v0 = fs._speed_loop()  # the damping's error as it is now, about 0 (trimmed, level)
    k = fs.airframe.guidance.throttle_per_sin_gamma * ts.k_ste_rate
    assert u - v0 == pytest.approx(k * (a * e - fs._e_rate), abs=1e-6)
