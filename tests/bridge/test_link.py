"""bridge/link.py: one vehicle's link over the in-memory transport, against the real vehicle-side
MAVLink endpoint (bridge/endpoint.py) speaking for either the real JSBSim flight stack
(aircraft/flight_stack.py) or, where only the link's logic is under test, a small fake autopilot;
and against hand-written vehicles where exact messages are needed (foreign modes, garbage).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from aircraft.fdm import Aircraft
from aircraft.flight_stack import FlightStack
from bridge import codec, dialects
from bridge.endpoint import VehicleEndpoint
from bridge.link import BRIDGE_SYSID, EngageState, LinkTiming, VehicleLink, setpoint_for
from bridge.mavlink import MavlinkStream, mavlink
from bridge.transport import memory_pair
from controllers import so3
from controllers.geodesy import GeodeticOrigin, geodetic_from_ned
from controllers.types import (
    AttitudeTarget,
    AutopilotStatus,
    FlightMode,
    ParamSpec,
    Personality,
    VehicleState,
)

ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)
SETPOINT_HZ = 24.0
LEVEL = AttitudeTarget(rate_frd_rps=[0.0, 0.0, 0.0], thrust=0.6)
LEVEL_Q = AttitudeTarget(quat_wxyz=[1.0, 0.0, 0.0, 0.0], thrust=0.6)
MAV_CMD_DO_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE


# --- vehicles ------------------------------------------------------------------------------------


class FakeAutopilot:
    """Enough of the flight stack for the endpoint: a fixed state, modes on request (or refused),
    setpoints counted. PX4 refuses EXTERNAL without a setpoint in the last second, as PX4 does."""

    def __init__(self, personality: Personality, refuse_external: bool = False) -> None:
        self.personality = personality
        self.refuse_external = refuse_external
        self.mode = FlightMode.HOLD
        self.last_sp_t: float | None = None
        self.accepted = 0
        self.pos_ned_m = np.array([100.0, -50.0, -300.0])
        self.vel_ned_mps = np.array([30.0, 0.0, 0.0])
        self.R = so3.matrix_from_euler(0.1, 0.05, 0.3)

    def state(self) -> VehicleState:
        lat, lon, alt = geodetic_from_ned(self.pos_ned_m, ORIGIN)
        return VehicleState(
            t_s=0.0, pos_ned_m=self.pos_ned_m, vel_ned_mps=self.vel_ned_mps, R_ned_frd=self.R,
            rate_frd_rps=[0.01, -0.02, 0.03], airspeed_mps=30.0, lat_deg=float(lat),
            lon_deg=float(lon), alt_msl_m=float(alt), throttle=0.6,
        )  # fmt: skip

    def status(self) -> AutopilotStatus:
        return AutopilotStatus(mode=self.mode, setpoints_accepted=self.accepted)

    def request_mode(self, mode: FlightMode, t_s: float) -> bool:
        if mode is FlightMode.EXTERNAL:
            if self.refuse_external:
                return False
            if self.personality is Personality.PX4 and (
                self.last_sp_t is None or t_s - self.last_sp_t > 1.0
            ):
                return False
        self.mode = mode
        return True

    def request_arm(self, arm: bool, t_s: float) -> bool:
        return bool(arm)

    def offer_setpoint(self, target: AttitudeTarget, t_s: float) -> bool:
        if self.personality is Personality.ARDUPILOT and self.mode is not FlightMode.EXTERNAL:
            return False
        self.last_sp_t = t_s
        self.accepted += 1
        return True

    def params(self) -> list[ParamSpec]:
        return []

    def set_param(self, name: str, value: float) -> bool:
        return False

    def max_rate_frd_rps(self) -> np.ndarray:
        return np.array([1.0, 1.0, 1.0])


def real_stack(personality: str) -> FlightStack:
    ac = Aircraft("c172x", ORIGIN, (0.0, 0.0, -300.0), 0.0, 30.0, physics_hz=120.0)
    return FlightStack(ac, personality, control_hz=60.0)


class Rig:
    """The link on one end of a memory pair, the endpoint on the other, stepped together.

    `tick(t)` runs one bridge tick the way bridge/outer_loop.py does (poll, setpoint if the link
    wants one, update); what the link sent is parsed by a spy and kept with its time.
    """

    def __init__(self, autopilot, sysid: int = 1, **link_kw) -> None:
        self.ap = autopilot
        self.ep = VehicleEndpoint(autopilot, sysid, home=ORIGIN)
        self.vehicle_end, bridge_end = memory_pair()
        self.link = VehicleLink(bridge_end, f"mem:{sysid}", **link_kw)
        self.spy = MavlinkStream(250, 1)
        self.sent: list[tuple[float, object]] = []
        self.send_setpoints = True
        self.t = 0.0

    def tick(self, t: float) -> None:
        if isinstance(self.ap, FlightStack):
            self.ap.run_until(t)
        for frame in self.ep.poll(t):
            self.vehicle_end.send(frame)
        self.link.poll(t)
        if self.send_setpoints and self.link.wants_setpoints:
            form = LEVEL_Q if self.link.dialect is dialects.ARDUPILOT else LEVEL
            self.link.send_setpoint(form, t)
        self.link.update(t)
        for chunk in self.vehicle_end.recv():
            self.sent += [(t, m) for m in self.spy.parse(chunk)]
            self.ep.receive(chunk, t)
        self.t = t

    def run(self, duration_s: float, until=None) -> float:
        """Tick at SETPOINT_HZ for duration_s (or until `until()`); returns the time reached."""
        n = round(duration_s * SETPOINT_HZ)
        k0 = round(self.t * SETPOINT_HZ)
        for k in range(k0 + 1, k0 + n + 1):
            self.tick(k / SETPOINT_HZ)
            if until is not None and until():
                break
        return self.t

    def of_type(self, name: str, since: float = -math.inf) -> list[tuple[float, object]]:
        return [(t, m) for t, m in self.sent if m.get_type() == name and t >= since]

    def mode_commands(self) -> list[tuple[float, tuple[float, float, float]]]:
        return [
            (t, (m.param1, m.param2, m.param3))
            for t, m in self.of_type("COMMAND_LONG")
            if m.command == MAV_CMD_DO_SET_MODE
        ]


class Scripted:
    """A vehicle written by hand: exact messages from (sysid, compid) into a link."""

    def __init__(self, sysid: int = 1, compid: int = 1, **link_kw) -> None:
        self.tx = MavlinkStream(sysid, compid)
        self.vehicle_end, bridge_end = memory_pair()
        self.link = VehicleLink(bridge_end, "mem:scripted", **link_kw)
        self.rx = MavlinkStream(250, 1)

    def send(self, msg_name: str, stream: MavlinkStream | None = None, **fields) -> None:
        self.vehicle_end.send((stream or self.tx).encode(msg_name, fields))

    def heartbeat(self, custom_mode: int, autopilot=mavlink.MAV_AUTOPILOT_PX4, mav_type=1, **kw):
        self.send(
            "HEARTBEAT", kw.pop("stream", None), type=mav_type, autopilot=autopilot,
            base_mode=129, custom_mode=custom_mode, system_status=4, mavlink_version=3,
        )  # fmt: skip

    def telemetry(self, airspeed: float = 30.0, q=(1.0, 0.0, 0.0, 0.0)) -> None:
        self.send(
            "ATTITUDE_QUATERNION", time_boot_ms=0, q1=q[0], q2=q[1], q3=q[2], q4=q[3],
            rollspeed=0.0, pitchspeed=0.0, yawspeed=0.0, repr_offset_q=[0.0] * 4,
        )  # fmt: skip
        self.send(
            "GLOBAL_POSITION_INT", time_boot_ms=0, lat=473977420, lon=85455940, alt=788000,
            relative_alt=300000, vx=3000, vy=0, vz=0, hdg=0,
        )  # fmt: skip
        self.send(
            "VFR_HUD", airspeed=airspeed, groundspeed=30.0, heading=0, throttle=60, alt=788.0,
            climb=0.0,
        )  # fmt: skip

    def received(self) -> list:
        return [m for c in self.vehicle_end.recv() for m in self.rx.parse(c)]


PX4_HOLD = dialects.PX4.custom_mode(FlightMode.HOLD)
PX4_OFFBOARD = dialects.PX4.custom_mode(FlightMode.EXTERNAL)
PX4_POSCTL = dialects.px4_custom_mode(3)


# --- identity ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "personality, dialect, hold",
    [
        (Personality.PX4, dialects.PX4, "AUTO.LOITER"),
        (Personality.ARDUPILOT, dialects.ARDUPILOT, "LOITER"),
    ],
)
def test_sysid_and_dialect_are_learned_from_the_heartbeat(personality, dialect, hold):
    rig = Rig(FakeAutopilot(personality), sysid=7)
    link = rig.link
    assert link.sysid is None and link.dialect is None
    assert not link.send_setpoint(LEVEL, 0.0)  # no vehicle known yet: nothing sent
    assert rig.vehicle_end.recv() == []
    rig.tick(0.0)
    assert link.sysid == 7 and link.dialect is dialect
    assert link.mode is FlightMode.HOLD and link.mode_name == hold
    assert link.armed and link.alive(0.0) and not link.alive(3.5)
    assert "system 7" in link.describe() and personality.value in link.describe()


def test_heartbeats_of_ground_stations_other_components_and_other_systems_are_ignored():
    v = Scripted(sysid=9)
    gcs = MavlinkStream(255, 190)
    companion = MavlinkStream(9, 191)
    other = MavlinkStream(10, 1)
    v.heartbeat(0, autopilot=8, mav_type=6, stream=gcs)  # a ground station
    v.heartbeat(PX4_HOLD, stream=companion)  # the vehicle's companion computer
    v.link.poll(0.0)
    assert v.link.sysid is None
    v.heartbeat(PX4_HOLD)
    v.heartbeat(PX4_OFFBOARD, stream=other)  # a second vehicle on the same port
    v.link.poll(0.1)
    assert v.link.sysid == 9 and v.link.mode is FlightMode.HOLD
    v.send("VFR_HUD", stream=other, airspeed=99.0, groundspeed=0.0, heading=0, throttle=0,
           alt=0.0, climb=0.0)  # fmt: skip
    v.link.poll(0.2)
    assert v.link.air is None  # the other system's telemetry is not this vehicle's

    fixed = Scripted(sysid=9, expected_sysid=3)
    fixed.heartbeat(PX4_HOLD)
    fixed.link.poll(0.0)
    assert fixed.link.sysid == 3 and fixed.link.last_heartbeat_t_s == -math.inf


def test_a_forced_dialect_wins_over_the_heartbeat():
    v = Scripted(dialect=dialects.ARDUPILOT)
    v.heartbeat(PX4_HOLD, autopilot=mavlink.MAV_AUTOPILOT_PX4)
    v.link.poll(0.0)
    assert v.link.dialect is dialects.ARDUPILOT
    assert v.link.mode is None and v.link.mode_name.startswith("MODE(")


def test_an_unknown_autopilot_leaves_the_dialect_open():
    v = Scripted()
    v.heartbeat(0, autopilot=8)  # MAV_AUTOPILOT_INVALID, a fixed-wing type
    v.link.poll(0.0)
    assert v.link.sysid == 1 and v.link.dialect is None and v.link.mode_name == "autopilot 8"


# --- telemetry -----------------------------------------------------------------------------------


def test_state_is_the_telemetry_in_the_local_ned_of_the_origin():
    ap = FakeAutopilot(Personality.PX4)
    rig = Rig(ap)
    rig.run(0.5)
    st = rig.link.state(rig.t, ORIGIN)
    assert st is not None and st.t_s == rig.t
    np.testing.assert_allclose(st.pos_ned_m, ap.pos_ned_m, atol=0.02)  # degE7 ~ 1 cm, mm alt
    np.testing.assert_allclose(st.vel_ned_mps, ap.vel_ned_mps, atol=0.006)  # cm/s
    np.testing.assert_allclose(st.R_ned_frd, ap.R, atol=1e-6)  # float32 quaternion
    np.testing.assert_allclose(st.rate_frd_rps, [0.01, -0.02, 0.03], atol=1e-7)
    assert st.airspeed_mps == pytest.approx(30.0)
    # An origin 10 m lower: the same aircraft exactly 10 m higher.
    lower = GeodeticOrigin(ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m - 10.0)
    st2 = rig.link.state(rig.t, lower)
    np.testing.assert_allclose(st2.pos_ned_m - st.pos_ned_m, [0.0, 0.0, -10.0], atol=1e-6)
    # An origin 1 km south on the same ellipsoid height: the aircraft 1 km further north (plus
    # its 300 m height times the tilt 1 km / R between the two verticals), and lower in the new
    # frame by the Earth's curvature, (1.1 km)^2 / (2 R) - (0.1 km)^2 / (2 R).
    lat, _, _ = geodetic_from_ned(np.array([-1000.0, 0.0, 0.0]), ORIGIN)
    south = GeodeticOrigin(float(lat), ORIGIN.lon_deg, ORIGIN.alt_m)
    st3 = rig.link.state(rig.t, south)
    r_m = 6.371e6
    expected = [1000.0 + 300.0 * 1000.0 / r_m, 0.0, (1100.0**2 - 100.0**2) / (2 * r_m)]
    np.testing.assert_allclose(st3.pos_ned_m - st.pos_ned_m, expected, atol=0.01)


def test_stale_telemetry_gives_no_state_and_no_sigma():
    rig = Rig(FakeAutopilot(Personality.PX4))
    assert rig.link.state(0.0, ORIGIN) is None  # nothing heard yet
    rig.link.sigma, rig.link.sigma_t_s = 0.5, 0.0
    t = rig.run(1.0)
    assert rig.link.state(t, ORIGIN) is not None
    timeout = rig.link.timing.telemetry_timeout_s
    last = min(rig.link.attitude_t_s, rig.link.position_t_s, rig.link.air_t_s)
    assert rig.link.state(last + timeout - 1e-9, ORIGIN) is not None
    assert rig.link.state(last + timeout + 0.01, ORIGIN) is None  # nothing new since
    assert rig.link.fresh_sigma(0.0 + timeout) == 0.5
    assert rig.link.fresh_sigma(0.0 + timeout + 0.01) is None


def test_non_finite_or_broken_telemetry_gives_no_state():
    v = Scripted()
    v.heartbeat(PX4_HOLD)
    v.telemetry(airspeed=float("nan"))
    v.link.poll(0.0)
    assert v.link.air is not None and v.link.state(0.0, ORIGIN) is None
    v.telemetry(airspeed=30.0)
    v.link.poll(0.1)
    assert v.link.state(0.1, ORIGIN) is not None
    errors = v.link.counters.decode_errors
    v.telemetry(q=(0.0, 0.0, 0.0, 0.0))  # no attitude at all: dropped, counted
    v.link.poll(0.2)
    assert v.link.counters.decode_errors == errors + 1
    assert v.link.attitude_t_s == 0.1  # the broken one did not refresh the attitude
    assert v.link.state(0.1 + 0.55, ORIGIN) is None


# --- engage --------------------------------------------------------------------------------------


def test_px4_streams_for_more_than_a_second_before_do_set_mode_then_is_engaged():
    stack = real_stack("px4")
    rig = Rig(stack)
    rig.run(1.0)
    assert rig.of_type("SET_ATTITUDE_TARGET") == []  # watching: nothing sent
    t_engage = rig.t
    rig.link.engage(t_engage)
    rig.run(4.0, until=lambda: rig.link.engaged)
    assert rig.link.engaged and stack.mode is FlightMode.EXTERNAL
    sps = rig.of_type("SET_ATTITUDE_TARGET")
    (t_cmd, params), *_ = rig.mode_commands()
    assert params == (129.0, 6.0, 0.0)  # armed, custom mode, OFFBOARD
    first_sp = sps[0][0]
    streamed = [t for t, _ in sps if t < t_cmd]
    assert t_cmd - first_sp >= 1.0
    assert t_cmd - first_sp == pytest.approx(rig.link.timing.stream_before_engage_s, abs=0.05)
    assert len(streamed) >= SETPOINT_HZ  # > 2 Hz for > 1 s, in fact every tick
    assert max(np.diff(streamed)) < 1.5 / SETPOINT_HZ
    assert rig.link.counters.setpoints_sent == len(sps)
    assert stack.status().setpoints_accepted == len(sps)


def test_px4_stream_is_counted_from_the_first_setpoint_and_restarted_by_a_gap():
    rig = Rig(FakeAutopilot(Personality.PX4))
    rig.run(0.5)
    rig.send_setpoints = False  # no fresh state to compute setpoints from, say
    rig.link.engage(rig.t)
    rig.run(2.0)
    assert rig.link.engage_state is EngageState.STREAMING and rig.mode_commands() == []
    rig.send_setpoints = True
    t_first = rig.run(0.5) - 0.5 + 1 / SETPOINT_HZ
    rig.send_setpoints = False
    rig.run(0.6)  # a gap longer than stream_gap_s breaks the stream before it is long enough
    rig.send_setpoints = True
    t_restart = rig.t + 1 / SETPOINT_HZ
    rig.run(3.0, until=lambda: rig.link.engaged)
    (t_cmd, _), *_ = rig.mode_commands()
    assert t_first < t_restart and t_cmd - t_restart >= rig.link.timing.stream_before_engage_s
    assert rig.link.engaged


def _msgid(frame: bytes) -> int:
    """The message id of one MAVLink 2 frame."""
    assert frame[0] == 0xFD
    return frame[7] | frame[8] << 8 | frame[9] << 16


def test_px4_whose_first_heartbeats_were_lost_streams_and_engages_once_heard():
    """The stream's engage timeout counts from the vehicle's first HEARTBEAT (its dialect): a
    vehicle whose first five HEARTBEATs were lost (a lossy link at the start: in 8 fault runs
    of 10 aircraft at 20 % loss, one vehicle lost its first four) is engaged once heard, not
    failed for a stream it could not have had. Its other telemetry arrived all along."""
    rig = Rig(FakeAutopilot(Personality.PX4))
    poll = rig.ep.poll
    heard = 4.6
    rig.ep.poll = lambda t: [f for f in poll(t) if t >= heard or _msgid(f) != 0]
    rig.link.engage(0.0)
    rig.run(4.5)
    assert rig.link.dialect is None and rig.link.engage_state is EngageState.STREAMING
    assert rig.of_type("SET_ATTITUDE_TARGET") == []
    rig.run(4.0, until=lambda: rig.link.engaged)
    assert rig.link.engaged, rig.link.engage_reason
    (t_cmd, _), *_ = rig.mode_commands()
    assert t_cmd - heard >= rig.link.timing.stream_before_engage_s


def test_px4_without_any_setpoint_fails_naming_the_missing_stream():
    rig = Rig(FakeAutopilot(Personality.PX4))
    rig.run(0.5)
    rig.send_setpoints = False
    rig.link.engage(rig.t)
    rig.run(6.0)
    assert rig.link.engage_state is EngageState.FAILED
    assert "no setpoint stream" in rig.link.engage_reason
    assert "OFFBOARD was not requested" in rig.link.engage_reason
    assert rig.mode_commands() == []
    rig.link.release(rig.t)  # nothing was asked of the vehicle: nothing to undo
    assert rig.link.engage_state is EngageState.IDLE
    rig.run(0.5)
    assert rig.mode_commands() == []


def test_ardupilot_asks_for_guided_at_once_and_flies_attitude_targets():
    stack = real_stack("ardupilot")
    rig = Rig(stack)
    rig.run(0.5)
    t_engage = rig.t
    rig.link.engage(t_engage)
    rig.run(2.0, until=lambda: rig.link.engaged)
    (t_cmd, params), *_ = rig.mode_commands()
    assert params == (1.0, 15.0, 0.0)  # custom mode enabled, GUIDED
    assert t_cmd - t_engage <= 1.01 / SETPOINT_HZ
    assert rig.link.engaged and stack.mode is FlightMode.EXTERNAL
    rig.run(1.0)
    assert stack.status().setpoints_accepted >= SETPOINT_HZ - 1
    _, sp = rig.of_type("SET_ATTITUDE_TARGET")[-1]
    assert sp.type_mask == codec.IGNORE_RATES  # attitude + thrust


@pytest.mark.parametrize(
    "personality, hold_params", [("px4", (129.0, 4.0, 3.0)), ("ardupilot", (1.0, 12.0, 0.0))]
)
def test_release_goes_back_to_hold_confirmed_by_ack_and_heartbeat(personality, hold_params):
    stack = real_stack(personality)
    rig = Rig(stack)
    rig.run(0.3)
    rig.link.engage(rig.t)
    rig.run(3.0, until=lambda: rig.link.engaged)
    assert rig.link.engaged
    t_release = rig.t
    rig.link.release(t_release)
    assert rig.link.engage_state is EngageState.RELEASING and not rig.link.wants_setpoints
    rig.run(2.0, until=lambda: rig.link.engage_state is EngageState.RELEASED)
    assert rig.link.engage_state is EngageState.RELEASED
    assert stack.mode is FlightMode.HOLD and rig.link.mode is FlightMode.HOLD
    t_cmd, params = rig.mode_commands()[-1]
    assert params == hold_params and t_cmd >= t_release
    assert rig.of_type("SET_ATTITUDE_TARGET", since=t_release + 1e-9) == []
    assert rig.link.counters.failsafes == 0
    rig.run(1.5)
    assert stack.mode is FlightMode.HOLD and stack.status().failsafes == 0


@pytest.mark.parametrize(
    "personality, result, retried",
    [(Personality.ARDUPILOT, "FAILED", False), (Personality.PX4, "TEMPORARILY_REJECTED", True)],
)
def test_a_refused_mode_change_fails_naming_the_mode_and_the_answer(personality, result, retried):
    rig = Rig(FakeAutopilot(personality, refuse_external=True))
    rig.run(0.3)
    rig.link.engage(rig.t)
    rig.run(8.0, until=lambda: rig.link.engage_state is EngageState.FAILED)
    link = rig.link
    assert link.engage_state is EngageState.FAILED
    name = link.dialect.external_name
    assert name in link.engage_reason and f"refused ({result})" in link.engage_reason
    commands = rig.mode_commands()
    if retried:  # PX4's "not now": asked again every command_retry_s until engage_timeout_s
        assert len(commands) >= 8
        assert np.all(np.diff([t for t, _ in commands]) >= link.timing.command_retry_s - 1e-9)
        assert commands[-1][0] - commands[0][0] <= link.timing.engage_timeout_s
    else:
        assert len(commands) == 1
    assert not link.wants_setpoints
    n = len(rig.sent)
    link.release(rig.t)
    if retried:  # a retry may still be on its way: ask for hold, and confirm it
        assert link.engage_state is EngageState.RELEASING
        rig.run(1.0, until=lambda: link.engage_state is EngageState.RELEASED)
        assert link.engage_state is EngageState.RELEASED
        assert rig.mode_commands()[len(commands) :][0][1] == (129.0, 4.0, 3.0)
    else:  # refused and still in hold: nothing to undo
        assert link.engage_state is EngageState.IDLE
        rig.run(0.5)
        assert rig.mode_commands() == commands
    assert all(m.get_type() != "SET_ATTITUDE_TARGET" for _, m in rig.sent[n:])


def test_a_vehicle_that_never_acks_fails_and_its_release_finds_nothing_to_undo():
    """A vehicle that ignores every command (e.g. it wants signed ones) and stays in HOLD: the
    engage fails naming the missing ACK; the release still asks for hold, then, once HEARTBEATs
    have shown hold for 2 s after the last OFFBOARD request, ends IDLE (nothing was taken)."""
    v = Scripted()
    t = 0.0
    timing = v.link.timing

    def tick(t):
        v.heartbeat(PX4_HOLD)
        v.telemetry()
        v.link.poll(t)
        if v.link.wants_setpoints:
            v.link.send_setpoint(LEVEL, t)
        v.link.update(t)

    v.link.engage(0.0)
    while v.link.engage_state is not EngageState.FAILED and t < 10.0:
        t += 1 / SETPOINT_HZ
        tick(t)
    assert v.link.engage_state is EngageState.FAILED
    assert "OFFBOARD not entered within 5 s: no COMMAND_ACK" in v.link.engage_reason
    v.link.release(t)  # the request may have landed: ask for hold and wait for proof
    assert v.link.engage_state is EngageState.RELEASING
    t_release = t
    while v.link.engage_state is EngageState.RELEASING and t < 20.0:
        t += 1 / SETPOINT_HZ
        tick(t)
    assert v.link.engage_state is EngageState.IDLE
    assert t - t_release < timing.release_timeout_s
    sent = v.received()
    holds = [m for m in sent if m.get_type() == "COMMAND_LONG" and m.param2 == 4.0]
    offboard = [m for m in sent if m.get_type() == "COMMAND_LONG" and m.param2 == 6.0]
    assert len(holds) >= 1 and all(m.target_system == 1 for m in holds)
    assert offboard  # it was asked


def test_a_vehicle_that_fell_back_to_hold_is_engaged_again():
    stack = real_stack("px4")
    rig = Rig(stack)
    rig.run(0.3)
    rig.link.engage(rig.t)
    rig.run(3.0, until=lambda: rig.link.engaged)
    assert rig.link.engaged
    rig.send_setpoints = False  # the stream stops (a stall of the bridge, say)
    rig.run(2.0, until=lambda: rig.link.engage_state is EngageState.STREAMING)
    assert stack.status().failsafes == 1 and stack.mode is FlightMode.HOLD
    assert rig.link.counters.failsafes == 1
    assert rig.link.engage_state is EngageState.STREAMING and "AUTO.LOITER" in (
        rig.link.engage_reason
    )
    rig.send_setpoints = True
    t_back = rig.t
    rig.run(4.0, until=lambda: rig.link.engaged)
    assert rig.link.engaged and stack.mode is FlightMode.EXTERNAL
    t_cmd, params = rig.mode_commands()[-1]
    assert params == (129.0, 6.0, 0.0) and t_cmd - t_back >= 1.0  # streamed again first


def test_a_vehicle_taken_over_in_another_mode_is_left_alone():
    ap = FakeAutopilot(Personality.PX4)
    rig = Rig(ap)
    rig.run(0.3)
    rig.link.engage(rig.t)
    rig.run(3.0, until=lambda: rig.link.engaged)
    assert rig.link.engaged
    # The pilot switches to POSCTL: a HEARTBEAT in a mode that is neither OFFBOARD nor hold.
    pilot = MavlinkStream(1, 1)
    fields = dict(type=1, autopilot=12, base_mode=129, custom_mode=PX4_POSCTL, system_status=4,
                  mavlink_version=3)  # fmt: skip
    rig.vehicle_end.send(pilot.encode("HEARTBEAT", fields))
    rig.link.poll(rig.t + 0.01)
    rig.link.update(rig.t + 0.01)
    assert rig.link.engage_state is EngageState.FAILED and rig.link.overridden
    assert "POSCTL" in rig.link.engage_reason and "not commanded again" in rig.link.engage_reason
    assert rig.link.counters.failsafes == 0 and not rig.link.wants_setpoints  # a pilot's switch
    n_commands = len(rig.mode_commands())
    rig.link.release(rig.t)
    assert rig.link.engage_state is EngageState.FAILED  # hands off, even on release
    rig.run(1.0)
    assert len(rig.mode_commands()) == n_commands


def test_a_vehicle_a_pilot_puts_in_hold_is_left_alone_and_its_failsafe_is_announced():
    """Hold without a failsafe (a ground station's switch, system_status not CRITICAL) is the
    pilot's; Hold by the setpoint-loss failsafe came with a STATUSTEXT and CRITICAL."""
    stack = real_stack("px4")
    rig = Rig(stack)
    rig.run(0.3)
    rig.link.engage(rig.t)
    rig.run(3.0, until=lambda: rig.link.engaged)
    rig.send_setpoints = False
    rig.run(2.0, until=lambda: rig.link.engage_state is EngageState.STREAMING)
    assert rig.link.statustexts and "failsafe to AUTO.LOITER" in rig.link.statustexts[-1][1]
    rig.send_setpoints = True
    rig.run(4.0, until=lambda: rig.link.engaged)
    assert rig.link.engaged and not rig.link.in_failsafe
    assert stack.request_mode(FlightMode.HOLD, rig.t)  # the ground station's DO_SET_MODE
    rig.run(1.5, until=lambda: rig.link.overridden)
    assert rig.link.overridden and rig.link.engage_state is EngageState.FAILED
    assert "not in a failsafe" in rig.link.engage_reason
    n_commands = len(rig.mode_commands())
    rig.run(3.0)
    assert stack.mode is FlightMode.HOLD and len(rig.mode_commands()) == n_commands
    assert len(rig.link.statustexts) == 1  # the pilot's switch is not the vehicle's own


# --- what a peer may send ------------------------------------------------------------------------


def test_garbage_and_strange_messages_never_raise():
    v = Scripted()
    rng = np.random.default_rng(4)
    fields = dict(type=1, autopilot=12, base_mode=129, custom_mode=PX4_HOLD, system_status=4,
                  mavlink_version=3)  # fmt: skip
    hb = MavlinkStream(1, 1).encode("HEARTBEAT", fields)
    for k in range(300):
        kind = k % 4
        if kind == 0:
            v.vehicle_end.send(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8)
                               .tobytes())  # fmt: skip
        elif kind == 1:
            v.vehicle_end.send(hb[: int(rng.integers(1, len(hb)))])  # truncated
        elif kind == 2:
            bad = bytearray(hb)
            bad[int(rng.integers(1, len(bad)))] ^= 0xFF  # one byte flipped
            v.vehicle_end.send(bytes(bad))
        else:
            v.vehicle_end.send(b"\xfd" + rng.integers(0, 256, 40, dtype=np.uint8).tobytes())
        v.link.poll(k * 0.01)
        v.link.update(k * 0.01)
    # Valid frames with values no vehicle should send.
    v.heartbeat(0xFFFFFFFF)
    v.heartbeat(PX4_HOLD, autopilot=255, mav_type=255)
    nan = float("nan")
    v.send("ATTITUDE_QUATERNION", time_boot_ms=0, q1=nan, q2=0.0, q3=0.0, q4=0.0,
           rollspeed=nan, pitchspeed=0.0, yawspeed=0.0, repr_offset_q=[0.0] * 4)  # fmt: skip
    v.send("ATTITUDE", time_boot_ms=0, roll=nan, pitch=1e30, yaw=-1e30, rollspeed=0.0,
           pitchspeed=0.0, yawspeed=0.0)  # fmt: skip
    v.send("NAMED_VALUE_FLOAT", time_boot_ms=0, name=b"sigma", value=nan)
    v.send("NAMED_VALUE_FLOAT", time_boot_ms=0, name=b"\xff\xfe", value=1.0)
    v.send("COMMAND_ACK", command=65535, result=255, progress=255, result_param2=-1,
           target_system=BRIDGE_SYSID, target_component=0)  # fmt: skip
    v.send("HOME_POSITION", latitude=2**31 - 1, longitude=-(2**31), altitude=0, x=nan, y=0.0,
           z=0.0, q=[1.0, 0.0, 0.0, 0.0], approach_x=0.0, approach_y=0.0, approach_z=0.0,
           time_usec=0)  # fmt: skip
    v.send("GLOBAL_POSITION_INT", time_boot_ms=0, lat=2**31 - 1, lon=2**31 - 1, alt=-(2**31),
           relative_alt=0, vx=-32768, vy=32767, vz=0, hdg=65535)  # fmt: skip
    v.link.poll(3.5)
    v.link.engage(3.5)
    v.link.update(3.6)
    assert v.link.state(3.5, ORIGIN) is None  # nothing usable came
    assert v.link.sigma is None
    # ... and a good vehicle is still understood afterwards.
    v.heartbeat(PX4_HOLD)
    v.telemetry()
    v.link.poll(4.0)
    assert v.link.sysid == 1 and v.link.mode is FlightMode.HOLD
    assert v.link.state(4.0, ORIGIN) is not None
    assert v.link.stream.parse_errors > 100


# --- sending -------------------------------------------------------------------------------------


def test_setpoints_are_never_sent_non_finite_and_the_dialect_picks_the_form():
    v = Scripted()
    v.heartbeat(PX4_HOLD)
    v.link.poll(0.0)
    bad = AttitudeTarget(rate_frd_rps=[float("nan"), 0.0, 0.0], thrust=0.5)
    assert not v.link.send_setpoint(bad, 0.0)
    assert v.received() == [] and v.link.counters.setpoints_sent == 0
    rates, q = (
        np.array([0.1, -0.2, 0.3]),
        np.array([0.9, 0.1, 0.2, 0.3]) / np.linalg.norm([0.9, 0.1, 0.2, 0.3]),
    )
    for t, dialect in ((0.5, dialects.PX4), (0.75, dialects.ARDUPILOT)):
        assert v.link.send_setpoint(setpoint_for(dialect, rates, q, 0.7), t)
    px4, apm = v.received()
    assert (px4.target_system, px4.target_component, px4.type_mask) == (1, 1, codec.IGNORE_ATTITUDE)
    np.testing.assert_allclose([px4.body_roll_rate, px4.body_pitch_rate, px4.body_yaw_rate],
                               rates, rtol=1e-6)  # fmt: skip
    assert px4.thrust == pytest.approx(0.7) and px4.time_boot_ms == 500
    assert apm.type_mask == codec.IGNORE_RATES
    np.testing.assert_allclose(apm.q, q, rtol=1e-6)
    c = v.link.counters
    assert (c.setpoints_sent, c.first_setpoint_t_s, c.last_setpoint_t_s) == (2, 0.5, 0.75)
    assert c.max_setpoint_gap_s == pytest.approx(0.25)


def test_the_bridge_heartbeat_is_an_onboard_controller():
    v = Scripted()
    v.link.send_heartbeat(0.0)
    (hb,) = v.received()
    assert hb.get_type() == "HEARTBEAT" and hb.type == 18 and hb.autopilot == 8
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (BRIDGE_SYSID, 191)
    assert v.link.send_command(1, ()) is False  # no vehicle known: nothing to address
    timing = LinkTiming()
    assert timing.stream_before_engage_s > 1.0 and timing.stream_gap_s <= 0.5


def test_telemetry_superseded_before_it_is_read_gives_the_last_message():
    v = Scripted()
    v.heartbeat(PX4_HOLD)
    v.telemetry(airspeed=25.0, q=(1.0, 0.0, 0.0, 0.0))
    v.telemetry(airspeed=31.0, q=(0.0, 0.0, 0.0, 1.0))  # yaw 180 deg
    v.link.poll(0.3)
    st = v.link.state(0.3, ORIGIN)
    assert st is not None and st.airspeed_mps == 31.0
    np.testing.assert_allclose(st.R_ned_frd, np.diag([-1.0, -1.0, 1.0]), atol=1e-12)
    v.telemetry(airspeed=20.0)
    v.link.poll(0.4)
    assert v.link.air.airspeed_mps == 20.0 and v.link.air_t_s == 0.4


# --- wind (issue 11) --------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["WIND_COV", "WIND"])
def test_wind_from_the_autopilot_then_the_wind_triangle_fallback(kind):
    """The autopilot's wind (PX4's WIND_COV or ArduPilot's WIND) while fresh; after it goes
    stale, the bridge's own wind triangle from the state (north at 30 m/s ground speed, heading
    north, airspeed 26 m/s: 4 m/s of tail wind)."""
    s = Scripted()
    s.heartbeat(PX4_HOLD)
    s.telemetry(airspeed=26.0)
    wind = (0.0, 8.0, 0.0)
    if kind == "WIND_COV":
        s.send(kind, **codec.wind_cov_fields(wind, 0, 788.0))
    else:
        s.send(kind, **codec.ardupilot_wind_fields(wind))
    s.link.poll(0.0)
    st = s.link.state(0.0, ORIGIN)
    np.testing.assert_allclose(s.link.wind_estimate(0.0, st), wind, atol=1e-5)
    assert s.link.wind_source == "autopilot"
    t = 10.0
    s.telemetry(airspeed=26.0)
    s.link.poll(t)
    st = s.link.state(t, ORIGIN)
    np.testing.assert_allclose(s.link.wind_estimate(t, st), [4.0, 0.0, 0.0], atol=1e-3)
    assert s.link.wind_source == "wind_triangle"


def test_garbage_wind_is_dropped_and_counted():
    s = Scripted()
    s.heartbeat(PX4_HOLD)
    s.send("WIND_COV", **dict(codec.wind_cov_fields((1.0, 0.0, 0.0), 0, 0.0), wind_x=float("nan")))
    s.link.poll(0.0)
    assert s.link.wind_ned_mps is None
    assert s.link.counters.decode_errors == 1
