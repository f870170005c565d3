"""The vehicle-side endpoint against a small fake autopilot, and the transports it runs over.

The fake stands in for aircraft/flight_stack.py (a unit test of the code above it); the interop
tests in tests/sitl/test_vehicle.py fly the real JSBSim flight stack.
"""

from __future__ import annotations

import dataclasses
import math
import socket
import time
from collections import Counter

import numpy as np
import pytest

from bridge import codec, dialects
from bridge.endpoint import (
    CAPABILITIES,
    DEFAULT_RATES_HZ,
    UID_BASE,
    VehicleEndpoint,
)
from bridge.mavlink import MavlinkStream, mavlink, message_id
from bridge.transport import (
    TransportError,
    memory_pair,
    normalise_url,
    open_transport,
)
from controllers import so3
from controllers.fields import GaussianField
from controllers.geodesy import GeodeticOrigin
from controllers.types import (
    AttitudeTarget,
    AutopilotStatus,
    FlightMode,
    ParamSpec,
    Personality,
    VehicleState,
)

# --- transports --------------------------------------------------------------------------------


def test_memory_pair_delivers_in_order_both_ways_and_drops_after_close():
    a, b = memory_pair()
    a.send(b"one")
    a.send(b"two")
    b.send(b"back")
    assert b.recv() == [b"one", b"two"]
    assert b.recv() == []
    assert a.recv() == [b"back"]
    b.close()
    a.send(b"lost")
    assert b.recv() == []


@pytest.mark.parametrize(
    "url, kind, norm",
    [
        ("udpin::14550", "udp", "udpin:127.0.0.1:14550"),  # loopback, not every interface
        ("udpout:10.0.0.2:14540", "udp", "udpout:10.0.0.2:14540"),
        ("udp:127.0.0.1:14540", "udp", "udp:127.0.0.1:14540"),
        ("tcp:localhost:5760", "tcp", "tcp:localhost:5760"),
        ("tcpin::5760", "tcp", "tcpin:127.0.0.1:5760"),
        ("/dev/ttyACM0,57600", "serial", "/dev/ttyACM0,57600"),
    ],
)
def test_connection_strings_normalise(url, kind, norm):
    assert normalise_url(url) == (kind, norm)


@pytest.mark.parametrize(
    "url, reason",
    [
        ("udpout:127.0.0.1", "missing port"),
        ("udpout:127.0.0.1:0", "out of range"),
        ("udpin:127.0.0.1:99999", "out of range"),
        ("udpin:127.0.0.1:abc", "not a number"),
        ("mavlink.tlog", "unsupported connection string"),
        ("http://example.com", "unsupported connection string"),
    ],
)
def test_bad_connection_strings_name_the_url_and_reason(url, reason):
    with pytest.raises(TransportError, match=reason) as info:
        open_transport(url)
    assert url in str(info.value) and info.value.url == url


def test_udp_port_in_use_is_reported():
    holder = open_transport("udpin:127.0.0.1:0")
    try:
        port = holder.local_address[1]
        with pytest.raises(TransportError, match=f"127.0.0.1:{port} already in use"):
            open_transport(f"udpin:127.0.0.1:{port}")
    finally:
        holder.close()


def test_tcp_connection_refused_is_reported():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    with pytest.raises(TransportError, match="refused"):
        open_transport(f"tcp:127.0.0.1:{port}")


def _drain(t, want: int, timeout_s: float = 2.0) -> list[bytes]:
    got: list[bytes] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < want and time.monotonic() < deadline:
        got += t.recv()
        if len(got) < want:
            time.sleep(0.002)
    return got


def test_udp_transport_carries_a_burst_both_ways():
    server = open_transport("udpin::0")
    client = open_transport(f"udpout:127.0.0.1:{server.local_address[1]}")
    try:
        assert server.rcvbuf_bytes >= 2 * 1024 * 1024  # enlarged past Linux's 208 KiB default
        tx = MavlinkStream(2, 1)
        frames = [
            tx.encode("NAMED_VALUE_FLOAT", dict(time_boot_ms=i, name=b"n", value=float(i)))
            for i in range(2000)
        ]
        for f in frames:
            client.send(f)
        got = _drain(server, 2000)
        assert got == frames  # every datagram of the burst, in order, whole
        server.send(b"reply")  # udpin answers the peer it heard from
        assert _drain(client, 1) == [b"reply"]
    finally:
        server.close()
        client.close()


def test_tcp_transport_carries_bytes_both_ways():
    server = open_transport("tcpin::0")
    client = open_transport(f"tcp:127.0.0.1:{server.local_address[1]}")
    try:
        client.send(b"abc")
        assert b"".join(_drain(server, 1)) == b"abc"
        server.send(b"xyz")
        assert b"".join(_drain(client, 1)) == b"xyz"
    finally:
        client.close()
        server.close()


# --- the endpoint against a fake autopilot -----------------------------------------------------

NAN = float("nan")
SYSID = 3
GCS = (255, 190)
HOME = GeodeticOrigin(47.397742, 8.545594, 488.0)


class FakeAutopilot:
    """Just enough of aircraft.flight_stack.FlightStack to drive the endpoint; records calls."""

    def __init__(self, personality: Personality = Personality.PX4) -> None:
        self.personality = personality
        self.mode = FlightMode.HOLD
        self.armed = True
        self.crashed = False
        self.offered: list[tuple[AttitudeTarget, float]] = []
        self.mode_requests: list[tuple[FlightMode, float]] = []
        self.values = {"COM_OF_LOSS_T": 1.0, "FW_AIRSPD_TRIM": 30.0, "FW_RR_P": 0.05}
        self.bounds = {"COM_OF_LOSS_T": (0.0, 60.0), "FW_AIRSPD_TRIM": (22.0, 40.0)}
        self.last_sp_t: float | None = None
        self.pos_ned_m = np.array([100.0, -50.0, -300.0])
        self.raise_in: set[str] = set()

    def _maybe_raise(self, name: str) -> None:
        if name in self.raise_in:
            raise RuntimeError(f"fake {name} failure")

    def state(self) -> VehicleState:
        self._maybe_raise("state")
        nan = float("nan") if self.crashed else 0.0
        return VehicleState(
            t_s=0.0,
            pos_ned_m=self.pos_ned_m,
            vel_ned_mps=[30.0, 0.0, nan],
            R_ned_frd=so3.matrix_from_euler(0.0, 0.05, 0.0),
            rate_frd_rps=[0.0, 0.0, 0.0],
            airspeed_mps=30.0,
            lat_deg=47.398,
            lon_deg=8.545,
            alt_msl_m=788.0,
            throttle=0.6,
        )

    def status(self) -> AutopilotStatus:
        self._maybe_raise("status")
        return AutopilotStatus(mode=self.mode, armed=self.armed, crashed=self.crashed)

    def request_mode(self, mode: FlightMode, t_s: float) -> bool:
        self._maybe_raise("request_mode")
        self.mode_requests.append((mode, t_s))
        if mode is FlightMode.EXTERNAL and self.personality is Personality.PX4:
            if self.last_sp_t is None or t_s - self.last_sp_t > 1.0:
                return False
        self.mode = mode
        return True

    def request_arm(self, arm: bool, t_s: float) -> bool:
        return bool(arm)  # armed in flight; disarming refused

    def offer_setpoint(self, target: AttitudeTarget, t_s: float) -> bool:
        self._maybe_raise("offer_setpoint")
        self.offered.append((target, t_s))
        self.last_sp_t = t_s
        return True

    def params(self) -> list[ParamSpec]:
        return [
            ParamSpec(n, v, *self.bounds.get(n, (-math.inf, math.inf)))
            for n, v in self.values.items()
        ]

    def set_param(self, name: str, value: float) -> bool:
        lo, hi = self.bounds.get(name, (-math.inf, math.inf))
        if name not in self.values or not lo <= value <= hi:
            return False
        self.values[name] = value
        return True

    def max_rate_frd_rps(self) -> np.ndarray:
        return np.array([1.0, 0.5, 0.5])


class Gcs:
    """A ground station on the other end: encodes with its own MAVLink stream, parses replies."""

    def __init__(self, ep: VehicleEndpoint) -> None:
        self.ep = ep
        self.tx = MavlinkStream(*GCS)
        self.rx = MavlinkStream(*GCS)

    def send(self, name: str, t_s: float = 0.0, **fields) -> None:
        self.ep.receive(self.tx.encode(name, fields), t_s)

    def poll(self, t_s: float = 0.0) -> list:
        return [m for f in self.ep.poll(t_s) for m in self.rx.parse(f)]

    def command(self, command: int, *params, t_s: float = 0.0, target=(SYSID, 1), ints=False):
        p = list(params) + [0.0] * (7 - len(params))
        if ints:
            self.send(
                "COMMAND_INT", t_s, target_system=target[0], target_component=target[1],
                frame=0, command=command, current=0, autocontinue=0, param1=p[0], param2=p[1],
                param3=p[2], param4=p[3], x=int(p[4]), y=int(p[5]), z=p[6],
            )  # fmt: skip
        else:
            self.send(
                "COMMAND_LONG", t_s, target_system=target[0], target_component=target[1],
                command=command, confirmation=0, param1=p[0], param2=p[1], param3=p[2],
                param4=p[3], param5=p[4], param6=p[5], param7=p[6],
            )  # fmt: skip
        return self.poll(t_s)

    def setpoint(self, t_s=0.0, target=(SYSID, 1), type_mask=128, rates=(0.1, 0.0, 0.0),
                 q=(1.0, 0.0, 0.0, 0.0), thrust=0.5) -> None:  # fmt: skip
        self.send(
            "SET_ATTITUDE_TARGET", t_s, time_boot_ms=0, target_system=target[0],
            target_component=target[1], type_mask=type_mask, q=list(q),
            body_roll_rate=rates[0], body_pitch_rate=rates[1], body_yaw_rate=rates[2],
            thrust=thrust,
        )  # fmt: skip


def make(personality=Personality.PX4, **kw):
    ap = FakeAutopilot(personality)
    ep = VehicleEndpoint(ap, SYSID, home=kw.pop("home", HOME), **kw)
    return ap, ep, Gcs(ep)


def acks(msgs) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in msgs if m.get_type() == "COMMAND_ACK"]


def of_type(msgs, name: str) -> list:
    return [m for m in msgs if m.get_type() == name]


def run_for(gcs: Gcs, t0: float, t1: float, hz: float) -> Counter:
    n = round((t1 - t0) * hz)
    seen: Counter = Counter()
    for k in range(n):
        seen.update(m.get_type() for m in gcs.poll(t0 + k / hz))
    return seen


# --- heartbeat and telemetry rates


@pytest.mark.parametrize(
    "personality, autopilot, custom",
    [(Personality.PX4, 12, 0x03040000), (Personality.ARDUPILOT, 3, 12)],
)
def test_heartbeat_1hz_from_component_1_in_the_dialect(personality, autopilot, custom):
    _, ep, gcs = make(personality)
    msgs = []
    for k in range(1000):  # 10 s at 100 Hz
        msgs += gcs.poll(k / 100.0)
    hbs = of_type(msgs, "HEARTBEAT")
    assert len(hbs) == 10
    hb = hbs[0]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (SYSID, 1)
    assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode, hb.system_status) == (
        1, autopilot, 129, custom, 4,
    )  # fmt: skip
    assert hb.get_header().incompat_flags == 0 and hb.get_msgbuf()[0] == 0xFD  # MAVLink 2


def test_poll_heartbeat_precheck_agrees_with_due_heartbeat():
    """poll asks _due_heartbeat only when its precheck does not rule the HEARTBEAT out: the
    HEARTBEATs it sends are those the general form schedules, at times on and beside the 1 s
    boundaries and across mode changes."""
    ap, ep, gcs = make()
    ref_ap, ref, _ = make()
    rng = np.random.default_rng(7)
    times = np.sort(np.concatenate([rng.uniform(0.0, 12.0, 400), np.arange(13.0)]))
    times = np.concatenate([times, times[-1] + np.array([0.0, 1e-12, 1.0, 1.0 - 1e-12])])
    for k, t in enumerate(times.tolist()):
        if k % 97 == 50:
            ap.mode = ref_ap.mode = (
                FlightMode.EXTERNAL if ap.mode is FlightMode.HOLD else FlightMode.HOLD
            )
        sent = any(m.get_type() == "HEARTBEAT" for m in gcs.poll(t))
        assert sent == ref._schedule.due_heartbeat(t, ref_ap.mode), (k, t)


def test_default_rates_at_least_20hz_for_attitude_and_position():
    _, ep, gcs = make(field=GaussianField((0, 0, -300), (500, 500, 500)))
    seen = run_for(gcs, 0.0, 10.0, 120.0)
    for name, hz in DEFAULT_RATES_HZ.items():
        assert abs(seen[name] - 10 * hz) <= 1, (name, seen[name])
    for name in ("ATTITUDE_QUATERNION", "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
        assert seen[name] >= 200


def test_telemetry_carries_the_state_and_home():
    ap, ep, gcs = make(field=GaussianField((100, -50, -300), (500, 500, 500), 2.0))
    msgs = gcs.poll(1.5)
    gp = codec.global_position_from_message(of_type(msgs, "GLOBAL_POSITION_INT")[0])
    assert (gp.lat_deg, gp.lon_deg, gp.alt_msl_m, gp.relative_alt_m) == (47.398, 8.545, 788, 300)
    assert gp.time_boot_ms == 1500
    lp = codec.local_position_from_message(of_type(msgs, "LOCAL_POSITION_NED")[0])
    np.testing.assert_allclose(lp.pos_ned_m, [100, -50, -300])
    home = codec.home_position_from_message(of_type(msgs, "HOME_POSITION")[0])
    assert home.origin() == HOME and list(home.pos_ned_m) == [0, 0, 0]
    (sigma,) = of_type(msgs, "NAMED_VALUE_FLOAT")
    assert codec.sigma_from_message(sigma) == pytest.approx(2.0)  # at the centre of the field
    att = codec.attitude_quaternion_from_message(of_type(msgs, "ATTITUDE_QUATERNION")[0])
    np.testing.assert_allclose(att.euler_rad, [0, 0.05, 0], atol=1e-7)


def test_sigma_is_the_sensor_s_reading_at_the_poll_s_time_and_the_aircraft_s_position():
    """With a sensor (aircraft/sensor.py: 5 % noise, 4 Hz reading rate) the endpoint sends its
    reading, not the exact field: a twin sensor of the same seed read at the same times and
    position gives every value sent (float32), held between its samples."""
    from aircraft.sensor import FieldSensor, ReadingNoise, sensor_rng

    field = GaussianField((100, -50, -300), (500, 500, 500), 2.0)

    def sensor():
        return FieldSensor(field, ReadingNoise(0.05), 4.0, sensor_rng(7, SYSID))

    _, ep, gcs = make(field=field, sensor=sensor())
    twin = sensor()
    sent, want = [], []
    for k in range(20):
        t = k / 10.0
        for m in of_type(gcs.poll(t), "NAMED_VALUE_FLOAT"):
            sent.append(codec.sigma_from_message(m))
            want.append(twin.read(t, np.array([100.0, -50.0, -300.0])))
    assert len(sent) == 20 and len(set(sent)) == 8  # 4 Hz over 2 s: 8 samples, each held
    np.testing.assert_allclose(sent, want, rtol=1e-6)
    assert np.std(np.array(sent) / 2.0 - 1.0) > 0.01  # not the exact field's 2.0


def test_no_field_no_sigma_and_home_defaults_to_first_position():
    ap = FakeAutopilot()
    ep = VehicleEndpoint(ap, SYSID)
    msgs = Gcs(ep).poll(0.0)
    assert not of_type(msgs, "NAMED_VALUE_FLOAT")
    home = codec.home_position_from_message(of_type(msgs, "HOME_POSITION")[0])
    assert (home.lat_deg, home.lon_deg, home.alt_m) == (47.398, 8.545, 788.0)
    np.testing.assert_allclose(home.pos_ned_m, [100, -50, -300])


def test_rates_settable_in_the_constructor_and_by_name():
    _, ep, gcs = make(rates_hz={"ATTITUDE": 50, "GPS_RAW_INT": 0})
    ep.set_rate_hz("VFR_HUD", None)
    seen = run_for(gcs, 0.0, 2.0, 100.0)
    assert seen["ATTITUDE"] == 100 and seen["GPS_RAW_INT"] == 0 and seen["VFR_HUD"] == 0
    assert ep.rates_hz["ATTITUDE"] == 50.0
    with pytest.raises(KeyError, match="not a telemetry stream"):
        ep.set_rate_hz("HEARTBEAT", 2.0)
    with pytest.raises(ValueError, match=">= 0 Hz"):
        ep.set_rate_hz("ATTITUDE", -1.0)


@pytest.mark.parametrize("ints", [False, True])
def test_set_message_interval_semantics(ints):
    _, ep, gcs = make()
    att = message_id("ATTITUDE")
    cmd = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    # each command is answered at t, then the next 2 s hold 2 s worth of the new rate
    assert acks(gcs.command(cmd, att, 100_000, ints=ints)) == [(cmd, 0)]  # 10 Hz
    assert run_for(gcs, 0.01, 2.01, 100.0)["ATTITUDE"] == 20
    assert acks(gcs.command(cmd, att, -1, t_s=2.01, ints=ints)) == [(cmd, 0)]  # off
    assert run_for(gcs, 2.02, 4.02, 100.0)["ATTITUDE"] == 0
    assert acks(gcs.command(cmd, att, 0, t_s=4.02, ints=ints)) == [(cmd, 0)]  # default again
    assert run_for(gcs, 4.03, 6.03, 100.0)["ATTITUDE"] == 2 * DEFAULT_RATES_HZ["ATTITUDE"]
    for bad in ((message_id("HEARTBEAT"), 100_000), (9999, 1000), (att, -5), (att, NAN)):
        assert acks(gcs.command(cmd, *bad, ints=ints)) == [(cmd, 2)]  # DENIED


# --- commands


def test_do_set_mode_px4_needs_a_setpoint_stream_then_heartbeat_shows_offboard():
    ap, ep, gcs = make()
    gcs.poll(0.0)
    set_mode = mavlink.MAV_CMD_DO_SET_MODE
    assert acks(gcs.command(set_mode, 129, 6, t_s=0.1)) == [(set_mode, 1)]  # TEMP. REJECTED
    gcs.setpoint(t_s=0.2)
    msgs = gcs.command(set_mode, 129, 6, t_s=0.3)  # what MAVSDK's Offboard.start() sends
    assert acks(msgs) == [(set_mode, 0)]
    (hb,) = of_type(msgs, "HEARTBEAT")  # sent at once on the mode change, not a second later
    assert hb.custom_mode == 6 << 16
    assert dialects.PX4.mode_from_custom_mode(hb.custom_mode) is FlightMode.EXTERNAL
    assert acks(gcs.command(set_mode, 129, 4, 3, t_s=0.4)) == [(set_mode, 0)]
    assert ap.mode is FlightMode.HOLD
    assert acks(gcs.command(set_mode, 129, 2, t_s=0.5)) == [(set_mode, 2)]  # ALTCTL: DENIED
    assert acks(gcs.command(set_mode, NAN, NAN, NAN, t_s=0.5)) == [(set_mode, 2)]


def test_do_set_mode_ardupilot_guided_and_set_mode_message():
    ap, ep, gcs = make(Personality.ARDUPILOT)
    set_mode = mavlink.MAV_CMD_DO_SET_MODE
    assert acks(gcs.command(set_mode, 1, 15, ints=True)) == [(set_mode, 0)]
    assert ap.mode is FlightMode.EXTERNAL
    gcs.send("SET_MODE", target_system=SYSID, base_mode=1, custom_mode=12)
    msgs = gcs.poll(0.1)
    assert acks(msgs) == [(set_mode, 0)]
    assert ap.mode is FlightMode.HOLD and of_type(msgs, "HEARTBEAT")[0].custom_mode == 12
    assert acks(gcs.command(set_mode, 1, 11)) == [(set_mode, 2)]  # RTL is no mode of ours


def test_arm_disarm():
    _, ep, gcs = make()
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    assert acks(gcs.command(arm, 1)) == [(arm, 0)]
    assert acks(gcs.command(arm, 0)) == [(arm, 1)]  # disarm in flight refused
    assert acks(gcs.command(arm, 0.5)) == [(arm, 2)]


def test_request_message_autopilot_version_golden_and_streamed_messages():
    _, ep, gcs = make()
    req = mavlink.MAV_CMD_REQUEST_MESSAGE
    msgs = gcs.command(req, message_id("AUTOPILOT_VERSION"), t_s=3.0)
    assert acks(msgs) == [(req, 0)]
    (av,) = of_type(msgs, "AUTOPILOT_VERSION")
    assert av.capabilities == CAPABILITIES == 8192 | 64 | 8 | 2  # MAVLink 2, SET_ATT, CMD_INT
    assert av.flight_sw_version == 0x00010000  # 0.1.0, development
    assert av.uid == UID_BASE | SYSID
    gcs.poll(3.0)
    msgs = gcs.command(req, message_id("HOME_POSITION"), t_s=3.01)  # not due by its rate
    assert acks(msgs) == [(req, 0)] and len(of_type(msgs, "HOME_POSITION")) == 1
    assert acks(gcs.command(req, 9999, t_s=3.02)) == [(req, 2)]


@pytest.mark.parametrize("ints", [False, True])
def test_unsupported_commands_get_unsupported_addressed_to_the_sender(ints):
    _, ep, gcs = make()
    for cmd in (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_DO_REPOSITION, 31337):
        (ack,) = of_type(gcs.command(cmd, 1, 2, 3, ints=ints), "COMMAND_ACK")
        assert (ack.command, ack.result) == (cmd, mavlink.MAV_RESULT_UNSUPPORTED)
        assert (ack.target_system, ack.target_component) == GCS
    assert ep.counters.commands_unsupported == 3


def test_commands_and_setpoints_for_others_are_ignored():
    ap, ep, gcs = make()
    gcs.poll(0.0)
    set_mode = mavlink.MAV_CMD_DO_SET_MODE
    for target in ((SYSID + 1, 1), (SYSID, 2)):
        assert gcs.command(set_mode, 129, 4, 3, target=target, t_s=0.01) == []
        gcs.setpoint(target=target)
        gcs.send("PARAM_REQUEST_LIST", target_system=target[0], target_component=target[1])
        assert gcs.poll(0.01) == []
    assert ap.offered == [] and ap.mode_requests == []
    assert ep.counters.ignored_other_target == 6
    gcs.setpoint(target=(0, 0), t_s=0.02)  # broadcast, as PX4 accepts
    assert len(ap.offered) == 1


# --- setpoints


def test_setpoint_rates_and_thrust_are_clamped_then_offered():
    ap, ep, gcs = make()
    gcs.setpoint(t_s=1.25, rates=(3.0, -0.2, -4.9), thrust=1.0)
    ((target, t_s),) = ap.offered
    assert t_s == 1.25
    np.testing.assert_allclose(target.rate_frd_rps, [1.0, -0.2, -0.5], rtol=1e-7)  # limits
    assert target.thrust == 1.0 and target.quat_wxyz is None
    gcs.setpoint(thrust=-0.5, type_mask=7, q=(0.995, 0.0998, 0.0, 0.0))
    target = ap.offered[-1][0]
    assert target.thrust == 0.0 and target.rate_frd_rps is None  # no reverse thrust
    np.testing.assert_allclose(target.quat_wxyz, [0.995, 0.0998, 0, 0], rtol=1e-7)
    gcs.setpoint(type_mask=128, q=(0.0, 0.0, 0.0, 0.0))  # an ignored zero quaternion is fine
    assert len(ap.offered) == 3


@pytest.mark.parametrize(
    "kw",
    [
        dict(rates=(3.0, -0.2, -4.9), thrust=1.0),
        dict(rates=(-9.9, 0.0, 0.5), thrust=-0.0),
        dict(rates=(1e-310, -0.5, -0.0), thrust=0.5),
        dict(thrust=-0.5, type_mask=7, q=(0.995, 0.0998, 0.0, 0.0)),
        dict(thrust=2.0, type_mask=71, q=(0.0, 0.6, 0.0, 0.8)),  # thrust ignored
        dict(type_mask=128 | 64, rates=(0.25, 0.0, -0.75)),  # rates only
    ],
)
def test_offered_setpoint_is_the_checked_target_of_the_clamped_values(kw):
    """The endpoint re-wraps the clamped setpoint with AttitudeTarget.trusted: the target equals
    the checked constructor's of np.clip(rates, -limit, limit) and thrust clipped to [0, 1]."""
    ap, ep, gcs = make()
    gcs.setpoint(**kw)
    ((target, _),) = ap.offered
    mask = kw.get("type_mask", 128)  # (Gcs.setpoint: the attitude ignored by default)
    sent_rates = np.array(kw.get("rates", (0.0, 0.0, 0.0)), dtype=np.float32).astype(float)
    lim = ap.max_rate_frd_rps()
    want = AttitudeTarget(
        rate_frd_rps=None if mask & 7 == 7 else np.clip(sent_rates, -lim, lim),
        quat_wxyz=None if mask & 128 else np.float32(kw["q"]).astype(float),
        thrust=None if mask & 64 else float(np.clip(np.float32(kw.get("thrust", 0.0)), 0.0, 1.0)),
    )
    for name in ("rate_frd_rps", "quat_wxyz"):
        got, exp = getattr(target, name), getattr(want, name)
        if exp is None:
            assert got is None
        else:
            assert got.dtype == exp.dtype and got.tobytes() == exp.tobytes()
            assert not got.flags.writeable
    assert type(target.thrust) is type(want.thrust)
    assert repr(target.thrust) == repr(want.thrust)  # the sign of a zero too


@pytest.mark.parametrize(
    "kw",
    [
        dict(rates=(10.5, 0.0, 0.0)),  # more than 10 x the 1 rad/s roll limit
        dict(rates=(0.0, 0.0, -1e30)),
        dict(thrust=1.7),  # MAVLink's thrust is in [-1, 1]
        dict(thrust=-3.4e38),
        dict(type_mask=64 | 7, q=(0.0, 0.0, 0.0, 0.0)),  # a used attitude must be a rotation
        dict(type_mask=64 | 7, q=(1e30, 0.0, 0.0, 0.0)),
    ],
)
def test_out_of_range_setpoints_are_rejected_whole(kw):
    ap, ep, gcs = make()
    gcs.setpoint(**kw)
    assert ap.offered == []
    assert ep.counters.setpoints_out_of_range == 1 and ep.counters.setpoints_received == 1


@pytest.mark.parametrize(
    "kw",
    [
        dict(rates=(NAN, 0.0, 0.0)),
        dict(rates=(0.0, math.inf, 0.0)),
        dict(thrust=NAN),
        dict(q=(NAN, 0, 0, 0)),  # even in the ignored attitude
        dict(type_mask=199, rates=(0.0, 0.0, -math.inf)),  # even when everything is ignored
    ],
)
def test_non_finite_setpoints_are_rejected_whole(kw):
    ap, ep, gcs = make()
    gcs.setpoint(**kw)
    assert ap.offered == []
    assert ep.counters.setpoints_nonfinite == 1 and ep.counters.setpoints_received == 1


# --- parameters


def test_param_request_list_read_and_set():
    ap, ep, gcs = make()
    gcs.send("PARAM_REQUEST_LIST", target_system=SYSID, target_component=1)
    pv = of_type(gcs.poll(), "PARAM_VALUE")
    assert [(p.param_id, p.param_index, p.param_count, p.param_type) for p in pv] == [
        ("COM_OF_LOSS_T", 0, 3, 9),
        ("FW_AIRSPD_TRIM", 1, 3, 9),
        ("FW_RR_P", 2, 3, 9),
    ]
    assert pv[2].param_value == pytest.approx(0.05)

    def read(**kw):
        gcs.send("PARAM_REQUEST_READ", target_system=SYSID, target_component=1, **kw)
        return [(p.param_id, p.param_value) for p in of_type(gcs.poll(), "PARAM_VALUE")]

    assert read(param_id=b"FW_AIRSPD_TRIM", param_index=-1) == [("FW_AIRSPD_TRIM", 30.0)]
    assert read(param_id=b"", param_index=0) == [("COM_OF_LOSS_T", 1.0)]
    assert read(param_id=b"", param_index=7) == []
    assert read(param_id=b"NO_SUCH", param_index=-1) == []

    def set_(name: bytes, value: float):
        gcs.send("PARAM_SET", target_system=SYSID, target_component=1, param_id=name,
                 param_value=value, param_type=9)  # fmt: skip
        return [(p.param_id, p.param_value) for p in of_type(gcs.poll(), "PARAM_VALUE")]

    assert set_(b"COM_OF_LOSS_T", 2.5) == [("COM_OF_LOSS_T", 2.5)]
    assert ap.values["COM_OF_LOSS_T"] == 2.5
    assert set_(b"FW_AIRSPD_TRIM", 99.0) == [("FW_AIRSPD_TRIM", 30.0)]  # refused: old value
    assert set_(b"FW_AIRSPD_TRIM", NAN) == [("FW_AIRSPD_TRIM", 30.0)]
    assert set_(b"NO_SUCH", 1.0) == []
    assert ep.counters.params_unknown == 3


# --- robustness and determinism


def test_garbage_never_raises_and_changes_nothing():
    ap, ep, gcs = make()
    rng = np.random.default_rng(1234)
    good = MavlinkStream(*GCS)
    frame = good.encode(
        "COMMAND_LONG",
        dict(target_system=SYSID, target_component=1, command=176, confirmation=0, param1=129,
             param2=6, param3=0, param4=0, param5=0, param6=0, param7=0),
    )  # fmt: skip
    for k in range(3000):
        kind = k % 4
        if kind == 0:  # random bytes
            data = rng.integers(0, 256, rng.integers(1, 300)).astype(np.uint8).tobytes()
        elif kind == 1:  # random bytes after a MAVLink 2 magic
            data = b"\xfd" + rng.integers(0, 256, rng.integers(1, 300)).astype(np.uint8).tobytes()
        elif kind == 2:  # a valid frame with one byte flipped (bad CRC, length or header)
            b = bytearray(frame)
            b[int(rng.integers(1, len(b)))] ^= 1 << int(rng.integers(0, 8))
            data = bytes(b)
        else:  # a truncated frame
            data = frame[: int(rng.integers(1, len(frame)))]
        ep.receive(data, k * 0.01)
        ep.poll(k * 0.01)
    assert ap.offered == [] and ap.mode_requests == [] and ap.mode is FlightMode.HOLD
    assert ep.counters.parse_errors > 1000
    # after all that the link still works
    gcs2 = Gcs(ep)
    gcs2.setpoint(t_s=31.0)
    assert len(ap.offered) == 1
    status = codec.sys_status_from_message(
        of_type(gcs2.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 1, t_s=31.0), "SYS_STATUS")[0]
    )
    assert status.errors_comm == min(ep.counters.parse_errors, 65535)


def test_strange_but_valid_messages_never_raise():
    ap, ep, gcs = make()
    gcs.send("PARAM_SET", target_system=SYSID, target_component=1, param_id=b"\xff\xfe\x00",
             param_value=1.0, param_type=9)  # fmt: skip
    gcs.send("PARAM_REQUEST_READ", target_system=SYSID, target_component=1, param_id=b"",
             param_index=32767)  # fmt: skip
    for cmd in (511, 512, 176, 400):
        gcs.command(cmd, math.inf, -math.inf, NAN, 1e30, 0, 0, NAN)
        gcs.command(cmd, 1e30, 1e30, 1e30, 1e30, 2**31 - 1, -(2**31), 1e30, ints=True)
    gcs.send("SET_MODE", target_system=SYSID, base_mode=255, custom_mode=2**32 - 1)
    gcs.send("HEARTBEAT", type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4,
             mavlink_version=3)  # fmt: skip
    gcs.poll(1.0)
    assert ep.counters.handler_errors == 0
    assert ap.offered == [] and ap.mode is FlightMode.HOLD


def test_autopilot_faults_do_not_escape():
    ap, ep, gcs = make()
    ap.raise_in = {"state", "status", "offer_setpoint", "request_mode"}
    gcs.setpoint()
    msgs = gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6)
    assert acks(msgs) == [(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_FAILED)]
    assert of_type(msgs, "HEARTBEAT")[0].system_status == 6  # no status: reported EMERGENCY
    assert not of_type(msgs, "ATTITUDE")
    assert ep.counters.handler_errors >= 4


def test_crashed_vehicle_still_heartbeats_and_skips_bad_telemetry():
    ap, ep, gcs = make()
    ap.crashed = True
    msgs = gcs.poll(0.0)
    assert of_type(msgs, "HEARTBEAT")[0].system_status == 6  # MAV_STATE_EMERGENCY
    assert not of_type(msgs, "GLOBAL_POSITION_INT")  # non-finite velocity: not sent
    assert of_type(msgs, "EXTENDED_SYS_STATE")[0].landed_state == 1
    assert ep.counters.telemetry_skipped > 0


def test_no_wall_clock_and_deterministic(monkeypatch):
    """pymavlink's MAVLink constructor reads time.time() once (an unused startup_time), so the
    clock is cut off after construction: receiving, dispatching and polling never read it."""

    def script(ep: VehicleEndpoint, gcs: Gcs) -> list[bytes]:
        out = []
        for k in range(300):
            t = k / 60.0
            gcs.setpoint(t_s=t)
            if k == 70:
                gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, t_s=t)
            out += ep.poll(t)
        return out

    def boom(*_a):
        raise AssertionError("the endpoint read the wall clock")

    field = GaussianField((0, 0, 0), (1000, 1000, 1000))
    _, ep1, gcs1 = make(field=field)
    _, ep2, gcs2 = make(field=field)
    first = script(ep1, gcs1)
    for name in ("time", "monotonic", "perf_counter", "time_ns", "monotonic_ns"):
        monkeypatch.setattr(time, name, boom)
    second = script(ep2, gcs2)
    monkeypatch.undo()
    assert first == second and len(first) > 300


def test_bad_construction_is_refused():
    with pytest.raises(ValueError, match="system id"):
        VehicleEndpoint(FakeAutopilot(), 0)
    ap = FakeAutopilot()
    ap.values["A_PARAMETER_NAME_TOO_LONG"] = 1.0
    with pytest.raises(ValueError, match="16 characters"):
        VehicleEndpoint(ap, 1)


def test_signing_enforced_both_ways_when_a_key_is_set():
    key = bytes(range(32))
    ap = FakeAutopilot()
    ep = VehicleEndpoint(ap, SYSID, home=HOME, signing_key=key, signing_timestamp=1000)
    fields = dict(
        time_boot_ms=0, target_system=SYSID, target_component=1, type_mask=128,
        q=[1.0, 0.0, 0.0, 0.0], body_roll_rate=0.1, body_pitch_rate=0.0, body_yaw_rate=0.0,
        thrust=0.5,
    )  # fmt: skip
    ep.receive(MavlinkStream(*GCS).encode("SET_ATTITUDE_TARGET", fields), 0.0)  # unsigned
    wrong = MavlinkStream(*GCS)
    wrong.enable_signing(bytes(32), 2000)
    ep.receive(wrong.encode("SET_ATTITUDE_TARGET", fields), 0.0)  # wrong key
    assert ap.offered == [] and ep.counters.parse_errors == 2
    right = MavlinkStream(*GCS)
    # pymavlink records a stream's timestamp before checking the signature, so the wrongly
    # signed frame above has already claimed timestamp 2000 for this (link, system, component)
    right.enable_signing(key, 3000)
    ep.receive(right.encode("SET_ATTITUDE_TARGET", fields), 0.0)
    assert len(ap.offered) == 1
    frames = ep.poll(0.0)
    assert frames and all(f[2] & 0x01 for f in frames)  # incompat flag: signed
    rx = MavlinkStream(*GCS)
    rx.enable_signing(key, 0)
    assert len([m for f in frames for m in rx.parse(f)]) == len(frames)
    plain = MavlinkStream(*GCS)  # a receiver without the key still reads signed frames
    assert len([m for f in frames for m in plain.parse(f)]) == len(frames)


def test_answers_go_back_on_the_link_the_request_came_in_on():
    """A ground-station link (1) beside the offboard link (0): its PARAM_VALUE and COMMAND_ACK
    come out of take_link_frames only; what the vehicle sends by itself goes on poll's frames."""
    ap, ep, _ = make()
    tx, rx = MavlinkStream(*GCS), MavlinkStream(*GCS)
    ep.receive(tx.encode("PARAM_REQUEST_READ", dict(
        target_system=SYSID, target_component=1, param_id=b"COM_OF_LOSS_T", param_index=-1,
    )), 0.0, link=1)  # fmt: skip
    ep.receive(tx.encode("COMMAND_LONG", dict(
        target_system=SYSID, target_component=1, command=mavlink.MAV_CMD_DO_SET_MODE,
        confirmation=0, param1=129.0, param2=4.0, param3=3.0, param4=0.0, param5=0.0,
        param6=0.0, param7=0.0,
    )), 0.0, link=1)  # fmt: skip
    main = [m.get_type() for f in ep.poll(0.0) for m in rx.parse(f)]
    side = ep.take_link_frames()
    assert {link for link, _ in side} == {1}
    side_msgs = [m for _, f in side for m in MavlinkStream(*GCS).parse(f)]
    assert [m.get_type() for m in side_msgs] == ["PARAM_VALUE", "COMMAND_ACK"]
    assert side_msgs[1].result == mavlink.MAV_RESULT_ACCEPTED
    assert "HEARTBEAT" in main and "PARAM_VALUE" not in main and "COMMAND_ACK" not in main
    assert ep.take_link_frames() == []


def test_a_failsafe_is_announced_by_statustext_in_the_heartbeat_datagram():
    ap, ep, gcs = make()
    ap.mode = FlightMode.EXTERNAL
    ep.poll(0.0)
    ap.mode = FlightMode.HOLD  # by itself: its setpoints stopped
    status = ap.status

    def failed_safe():
        return dataclasses.replace(status(), failsafes=1)

    ap.status = failed_safe
    frames = ep.poll(0.5)
    rx = MavlinkStream(*GCS)
    first = [m.get_type() for m in rx.parse(frames[0])]
    assert first == ["HEARTBEAT", "STATUSTEXT"]
    text = [m for f in frames for m in MavlinkStream(*GCS).parse(f) if m.get_type() == "STATUSTEXT"]
    assert text[0].text == "OFFBOARD setpoints lost: failsafe to AUTO.LOITER"
    assert text[0].severity == mavlink.MAV_SEVERITY_WARNING
    later = [m.get_type() for t in (1.0, 2.0, 3.0) for f in ep.poll(t) for m in rx.parse(f)]
    assert "STATUSTEXT" not in later  # once per failsafe


def test_the_wind_goes_out_in_the_personality_s_message():
    """PX4 sends its wind estimate as WIND_COV, ArduPilot as WIND (issue 11), at 2 Hz."""
    from bridge import endpoint as ep_mod

    for personality, name in ((Personality.PX4, "WIND_COV"), (Personality.ARDUPILOT, "WIND")):
        ap = FakeAutopilot(personality)
        ap.wind_estimate_ned_mps = lambda: np.array([0.0, 8.0, 0.0])
        ep = VehicleEndpoint(ap, 1)
        assert ep.rates_hz[name] == ep_mod.WIND_RATE_HZ
        rx = MavlinkStream(250, 1)
        got = [m for t in np.arange(0.0, 1.01, 0.05) for d in ep.poll(t) for m in rx.parse(d)]
        wind = [m for m in got if m.get_type() == name]
        assert len(wind) >= 2
        dialect = ep.dialect
        np.testing.assert_allclose(dialect.wind_from_message(wind[0]), [0.0, 8.0, 0.0], atol=1e-5)


def test_due_streams_moves_each_due_stream_on_and_sets_the_quiet_time():
    """_due_streams, by hand: at t = 0 every running stream is due and moves on by its interval;
    the endpoint is quiet until just before the earliest next due time; a stopped stream is
    neither due nor counted."""
    from bridge.streams import _EPS_S

    _, ep, _ = make(rates_hz={"ATTITUDE": 0, "VFR_HUD": 50.0})
    link0 = ep._schedule.links[0]
    due_streams = ep._schedule.due_streams
    running = {mid: s for mid, s in link0.streams.items() if s.interval_s}
    assert due_streams(0.0, link0) == list(running)
    assert all(s.next_due_s == s.interval_s for s in running.values())
    assert link0.quiet_until_s == 0.02 - _EPS_S  # VFR_HUD at 50 Hz comes first
    assert due_streams(0.02, link0) == [message_id("VFR_HUD")]
    assert link0.quiet_until_s == min(s.next_due_s for s in running.values()) - _EPS_S
    for s in link0.streams.values():
        s.interval_s = None
    assert due_streams(1.0, link0) == [] and link0.quiet_until_s == math.inf


def test_a_takeover_and_a_release_are_announced_by_statustext():
    """Out of the external mode at a ground station's request: a takeover (NOTICE); at the
    request of the system whose setpoints it flew: a release (INFO). Each rides in the datagram
    of the HEARTBEAT that shows the new mode; a request that changes nothing says nothing."""
    ap, ep, gcs = make()
    bridge, rx = MavlinkStream(200, 191), MavlinkStream(*GCS)

    def from_bridge(name, t_s, **fields):
        ep.receive(bridge.encode(name, fields), t_s)

    def texts(msgs):
        return [(m.severity, m.text) for m in msgs if m.get_type() == "STATUSTEXT"]

    from_bridge(
        "SET_ATTITUDE_TARGET", 0.0, time_boot_ms=0, target_system=SYSID, target_component=1,
        type_mask=128, q=[1.0, 0.0, 0.0, 0.0], body_roll_rate=0.0, body_pitch_rate=0.0,
        body_yaw_rate=0.0, thrust=0.5,
    )  # fmt: skip
    ap.mode = FlightMode.EXTERNAL
    gcs.poll(0.0)
    msgs = gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3, t_s=0.5)  # long DO_SET_MODE 1 4 3
    assert ap.mode is FlightMode.HOLD
    took = "Taken over by system 255: OFFBOARD to AUTO.LOITER"
    assert texts(msgs) == [(mavlink.MAV_SEVERITY_NOTICE, took)]
    msgs = gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3, t_s=0.6)  # already in Hold
    assert acks(msgs) == [(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED)]
    assert texts(msgs) == []
    ap.mode = FlightMode.EXTERNAL
    ep.poll(0.7)
    from_bridge(
        "COMMAND_LONG", 1.0, target_system=SYSID, target_component=1,
        command=mavlink.MAV_CMD_DO_SET_MODE, confirmation=0, param1=129.0, param2=4.0,
        param3=3.0, param4=0.0, param5=0.0, param6=0.0, param7=0.0,
    )  # fmt: skip
    frames = ep.poll(1.0)
    first = [m.get_type() for m in rx.parse(frames[1])]  # after the COMMAND_ACK's frame
    assert first == ["HEARTBEAT", "STATUSTEXT"]
    msgs = [m for f in frames for m in MavlinkStream(*GCS).parse(f)]
    released = "Released by system 200: OFFBOARD to AUTO.LOITER"
    assert texts(msgs) == [(mavlink.MAV_SEVERITY_INFO, released)]


def test_the_takeover_text_names_the_ground_station():
    ap, ep, gcs = make(Personality.ARDUPILOT)
    ap.mode = FlightMode.EXTERNAL
    gcs.poll(0.0)
    msgs = gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 12, t_s=0.5)  # MAVProxy: mode LOITER
    assert acks(msgs) == [(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED)]
    texts = [(m.severity, m.text) for m in msgs if m.get_type() == "STATUSTEXT"]
    assert texts == [(mavlink.MAV_SEVERITY_NOTICE, "Taken over by system 255: GUIDED to LOITER")]
    later = [m.get_type() for t in (1.0, 2.0) for m in gcs.poll(t)]
    assert "STATUSTEXT" not in later  # once


# --- stream rates per link (issue 26, item 3)


def _interval_command(tx: MavlinkStream, name: str, interval_us: float) -> bytes:
    return tx.encode("COMMAND_LONG", dict(
        target_system=SYSID, target_component=1, command=mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        confirmation=0, param1=float(message_id(name)), param2=float(interval_us), param3=0.0,
        param4=0.0, param5=0.0, param6=0.0, param7=0.0,
    ))  # fmt: skip


def test_a_ground_station_s_message_interval_changes_its_own_link_only():
    """Link 1 (a ground station's, opened) starts at the rates of link 0; its
    SET_MESSAGE_INTERVAL -1 stops the stream on link 1 alone, answered there; link 0 streams on
    at its rate, and its frames are byte for byte those of an endpoint without link 1 (the
    offboard link's messages, times and sequence numbers are what they were)."""
    ap, ep, _ = make()
    _, alone, _ = make()
    ep.open_link(1)
    tx = MavlinkStream(*GCS)
    main: list = []
    side: list = []
    for k in range(301):  # 3 s at 100 Hz
        t = k / 100.0
        if k == 100:
            ep.receive(_interval_command(tx, "ATTITUDE_QUATERNION", -1), t, link=1)
            ep.receive(tx.encode("COMMAND_LONG", dict(
                target_system=SYSID, target_component=1, command=mavlink.MAV_CMD_REQUEST_MESSAGE,
                confirmation=0, param1=float(message_id("HOME_POSITION")), param2=0.0,
                param3=0.0, param4=0.0, param5=0.0, param6=0.0, param7=0.0,
            )), t, link=1)  # fmt: skip
        frames = ep.poll(t)
        assert frames == alone.poll(t)  # link 0 as if link 1 were not there
        main += [(t, f) for f in frames]
        side += [(t, f) for _, f in ep.take_link_frames()]
    rx0, rx1 = MavlinkStream(*GCS), MavlinkStream(*GCS)
    m0 = [(t, m) for t, f in main for m in rx0.parse(f)]
    m1 = [(t, m) for t, f in side for m in rx1.parse(f)]

    def count(msgs, name, t0, t1):
        return sum(1 for t, m in msgs if m.get_type() == name and t0 <= t < t1)

    q = "ATTITUDE_QUATERNION"
    assert count(m0, q, 0.0, 1.0) == count(m1, q, 0.0, 1.0) == 25  # the same start rates
    assert count(m0, q, 1.0, 3.0) == 50 and count(m1, q, 1.01, 3.0) == 0
    assert count(m1, "GLOBAL_POSITION_INT", 1.0, 3.0) == 50  # its other streams go on
    assert count(m1, "HEARTBEAT", 1.0, 3.0) == 2
    acks1 = [(m.command, m.result) for _, m in m1 if m.get_type() == "COMMAND_ACK"]
    assert acks1 == [
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0),
        (mavlink.MAV_CMD_REQUEST_MESSAGE, 0),
    ]
    assert not [m for _, m in m0 if m.get_type() == "COMMAND_ACK"]
    assert count(m1, "HOME_POSITION", 1.0, 1.01) == 1 and count(m0, "HOME_POSITION", 1.0, 1.01) == 0
    assert ep.rates_hz[q] == 25.0 and ep.link_rates_hz(1)[q] == 0.0
    # each link numbers its own frames: no gap on either
    for msgs in (m0, m1):
        seqs = [m.get_seq() for _, m in msgs]
        assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False))


def test_a_link_that_is_not_open_streams_nothing_and_set_rate_names_what_is_wrong():
    _, ep, _ = make()
    tx = MavlinkStream(*GCS)
    ep.receive(_interval_command(tx, "ATTITUDE", 100_000), 0.0, link=2)
    ep.poll(0.0)
    side = [m for _, f in ep.take_link_frames() for m in MavlinkStream(*GCS).parse(f)]
    assert [(m.get_type(), m.result) for m in side] == [
        ("COMMAND_ACK", mavlink.MAV_RESULT_DENIED)
    ]  # answered on its link, nothing streamed there
    assert ep.rates_hz["ATTITUDE"] == DEFAULT_RATES_HZ["ATTITUDE"]
    with pytest.raises(KeyError, match="link 3 is not open"):
        ep.set_rate_hz("ATTITUDE", 1.0, link=3)
    with pytest.raises(ValueError, match="link must be"):
        ep.open_link(0)
    ep.set_rate_hz("ATTITUDE", 5.0)  # every link, and those opened later
    ep.open_link(1)
    assert ep.link_rates_hz(1)["ATTITUDE"] == 5.0
    ep.set_rate_hz("ATTITUDE", 1.0, link=1)
    assert ep.rates_hz["ATTITUDE"] == 5.0 and ep.link_rates_hz(1)["ATTITUDE"] == 1.0
