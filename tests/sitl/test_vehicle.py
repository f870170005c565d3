"""The JSBSim vehicle as a MAVLink system, with the real flight stack.

- Lockstep over the in-memory transport (no clock): OFFBOARD / GUIDED entry, roll-rate and
  attitude following, the loss failsafe seen on the wire, parameters, and that NaN, wrong-target
  and corrupt input change nothing at all (bit-identical state against a clean run).
- Interop over loopback UDP with `python -m sitl.vehicle` processes: MAVSDK-Python flies it with
  Offboard.set_attitude_rate; pymavlink's mavlogdump reads a tlog of what it sends; the command
  line starts, announces itself in one line, answers, and exits 0 on SIGTERM and SIGINT; bad input
  exits 2 with the reason and no traceback.

Ports come from sockets bound to port 0 (free at the time), and every process is started and
stopped here, with bounded waits.
"""

from __future__ import annotations

import json
import math
import os
import re
import select
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from bridge import codec, dialects
from bridge.mavlink import MavlinkStream, mavlink, message_id
from bridge.signing import signing_timestamp
from bridge.transport import memory_pair, open_transport
from controllers import so3
from controllers.types import AttitudeTarget, FlightMode
from sitl import vehicle as sv
from sitl.description import VehicleDescription, build_vehicle
from tests.ports import free_udp_port

REPO = Path(__file__).resolve().parents[2]
GCS = (255, 190)
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE

# --- lockstep with the real flight stack -------------------------------------------------------


class Lockstep:
    """One vehicle and a ground station joined by the in-memory transport, on simulated time."""

    def __init__(self, **config) -> None:
        self.config = VehicleDescription(**config)
        self.stack, self.endpoint = build_vehicle(self.config)
        self.vehicle_end, self.gcs_end = memory_pair()
        self.tx = MavlinkStream(*GCS)
        self.rx = MavlinkStream(*GCS)
        self.heard: list[tuple[float, object]] = []  # (t_s, message) the station received

    @property
    def sysid(self) -> int:
        return self.config.sysid

    def send(self, name: str, **fields) -> None:
        self.gcs_end.send(self.tx.encode(name, fields))

    def send_raw(self, data: bytes) -> None:
        self.gcs_end.send(data)

    def setpoint(self, target: AttitudeTarget, to=None) -> None:
        to = to or (self.sysid, 1)
        t_ms = codec.time_boot_ms(self.stack.t_s)
        self.send("SET_ATTITUDE_TARGET", **codec.attitude_target_fields(target, *to, t_ms))

    def command(self, command: int, *params) -> None:
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.send(
            "COMMAND_LONG", target_system=self.sysid, target_component=1, command=command,
            confirmation=0, param1=p[0], param2=p[1], param3=p[2], param4=p[3], param5=p[4],
            param6=p[5], param7=p[6],
        )  # fmt: skip

    def run_until(self, t_end: float, every_s: float = 0.05, each=None) -> None:
        """Step physics; every `every_s` call each(t) (a station sending); exchange bytes."""
        next_call = self.stack.t_s
        while self.stack.t_s < t_end - 1e-9:
            t = self.stack.t_s
            if each is not None and t >= next_call - 1e-9:
                each(t)
                next_call += every_s
            for chunk in self.vehicle_end.recv():
                self.endpoint.receive(chunk, t)
            self.stack.step()
            for frame in self.endpoint.poll(self.stack.t_s):
                self.vehicle_end.send(frame)
            for chunk in self.gcs_end.recv():
                self.heard += [(self.stack.t_s, m) for m in self.rx.parse(chunk)]

    def heard_type(self, name: str, t0: float = -1.0, t1: float = 1e9) -> list:
        return [(t, m) for t, m in self.heard if m.get_type() == name and t0 <= t <= t1]

    def acks(self) -> list[tuple[int, int]]:
        return [(m.command, m.result) for _, m in self.heard_type("COMMAND_ACK")]

    def mean_roll_rate(self, t0: float, t1: float) -> float:
        rates = [m.rollspeed for _, m in self.heard_type("ATTITUDE_QUATERNION", t0, t1)]
        assert len(rates) >= 5
        return float(np.mean(rates))


def rates(p: float, thrust: float = 0.6) -> AttitudeTarget:
    return AttitudeTarget(rate_frd_rps=[p, 0.0, 0.0], thrust=thrust)


def test_lockstep_px4_offboard_follows_roll_rate_and_fails_safe_on_loss():
    v = Lockstep(instance=4)
    v.run_until(1.0)
    (_, hb0), *_ = v.heard_type("HEARTBEAT")
    assert (hb0.autopilot, hb0.type, hb0.get_srcSystem(), hb0.get_srcComponent()) == (12, 1, 5, 1)
    assert dialects.PX4.mode_from_custom_mode(hb0.custom_mode) is FlightMode.HOLD

    v.command(SET_MODE, 129, 6)  # OFFBOARD before any setpoint: refused, as PX4 does
    v.run_until(1.1)
    assert v.acks() == [(SET_MODE, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)]

    sent: list[float] = []

    def stream(p):
        def each(t):
            v.setpoint(rates(p))
            sent.append(t)

        return each

    v.run_until(1.5, each=stream(0.0))
    v.command(SET_MODE, 129, 6)  # what MAVSDK's Offboard.start() sends
    v.run_until(3.0, each=stream(0.2))
    assert v.acks()[-1] == (SET_MODE, mavlink.MAV_RESULT_ACCEPTED)
    assert v.stack.mode is FlightMode.EXTERNAL
    offboard = [t for t, m in v.heard_type("HEARTBEAT") if m.custom_mode == 6 << 16]
    assert offboard and offboard[0] - 1.5 < 0.05  # announced at once, not a second later
    assert v.mean_roll_rate(2.4, 3.0) == pytest.approx(0.2, abs=0.04)
    v.run_until(4.5, each=stream(-0.2))
    assert v.mean_roll_rate(3.9, 4.5) == pytest.approx(-0.2, abs=0.04)

    t_last = sent[-1]
    v.run_until(6.5)  # silence: COM_OF_LOSS_T = 1 s
    hold = [
        t
        for t, m in v.heard_type("HEARTBEAT", t_last)
        if dialects.PX4.mode_from_custom_mode(m.custom_mode) is FlightMode.HOLD
    ]
    assert 1.0 <= hold[0] - t_last <= 1.2
    assert v.stack.status().failsafes == 1


def test_lockstep_ardupilot_guided_takes_the_attitude_quaternion():
    v = Lockstep(instance=6, autopilot="ardupilot")
    roll_cmd = math.radians(20.0)
    q = so3.quat_wxyz_from_matrix(so3.matrix_from_euler(roll_cmd, math.radians(2.0), 0.0))
    target = AttitudeTarget(quat_wxyz=q, thrust=0.6)
    v.run_until(0.5)
    v.command(SET_MODE, *dialects.ARDUPILOT.do_set_mode_params(FlightMode.EXTERNAL))
    v.run_until(4.0, each=lambda t: v.setpoint(target))
    assert v.acks() == [(SET_MODE, mavlink.MAV_RESULT_ACCEPTED)]
    (_, hb), *_ = v.heard_type("HEARTBEAT", 3.0)
    assert (hb.autopilot, hb.custom_mode) == (3, 15)  # ARDUPILOTMEGA, GUIDED
    rolls = [m.roll for _, m in v.heard_type("ATTITUDE", 3.0, 4.0)]
    assert np.mean(rolls) == pytest.approx(roll_cmd, abs=math.radians(6.0))


def test_lockstep_parameters_are_the_flight_stacks():
    v = Lockstep(instance=7)
    v.send("PARAM_REQUEST_LIST", target_system=v.sysid, target_component=1)
    v.send("PARAM_SET", target_system=v.sysid, target_component=1, param_id=b"COM_OF_LOSS_T",
           param_value=2.0, param_type=9)  # fmt: skip
    v.run_until(0.1)
    values = [(m.param_id, m.param_value, m.param_count) for _, m in v.heard_type("PARAM_VALUE")]
    # and, read only, the airframe's stall airspeed, bank limit and slowest cruise airspeed
    n = len(v.stack.params()) + 3
    assert ("COM_OF_LOSS_T", 1.0, n) in values and ("FW_AIRSPD_TRIM", 30.0, n) in values
    assert ("FW_AIRSPD_STALL", 22.0, n) in values and ("FW_R_LIM", 45.0, n) in values
    assert ("FW_AIRSPD_MIN", 24.0, n) in values
    assert values[-1] == ("COM_OF_LOSS_T", 2.0, n)
    assert v.stack.get_param("COM_OF_LOSS_T") == 2.0


def _state_bytes(v: Lockstep) -> bytes:
    s = v.stack.state()
    return b"".join(
        np.asarray(a, float).tobytes() for a in (s.pos_ned_m, s.R_ned_frd, s.rate_frd_rps)
    )


def test_nan_wrong_target_and_corrupt_input_change_nothing():
    """Two runs with the same valid setpoint stream; the second also receives NaN setpoints,
    setpoints for another system and component, corrupt frames and an unsupported command.
    The aircraft ends bit for bit where the clean run ends."""
    rng = np.random.default_rng(7)

    def scenario(noisy: bool) -> Lockstep:
        v = Lockstep(instance=9)
        k = [0]

        def each(t):
            p = 0.15 if t < 2.0 else -0.1
            if noisy:
                bad = [float("nan"), math.inf, -math.inf][k[0] % 3]
                # the codec refuses to encode NaN, so these are written field by field
                good = codec.attitude_target_fields(rates(0.2), v.sysid, 1, 0)
                v.send("SET_ATTITUDE_TARGET", **dict(good, body_roll_rate=bad))
                v.send("SET_ATTITUDE_TARGET", **dict(good, thrust=bad))
                v.setpoint(rates(-0.5, 0.1), to=(v.sysid + 1, 1))
                v.setpoint(rates(-0.5, 0.1), to=(v.sysid, 5))
                frame = bytearray(v.tx.encode("SET_ATTITUDE_TARGET", codec.attitude_target_fields(
                    rates(-0.5), v.sysid, 1, 0)))  # fmt: skip
                frame[-1] ^= 0x5A  # bad CRC
                # A stream parser resynchronises on the next magic byte; one inside the corrupt
                # frame would start a bogus frame that holds back the valid bytes after it.
                if not {0xFD, 0xFE} & set(frame[1:]):
                    v.send_raw(bytes(frame))
                noise = rng.integers(0, 0xFD, 40).astype(np.uint8).tobytes()  # no magic bytes
                v.send_raw(noise)
                if k[0] % 10 == 0:
                    v.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 50)
            k[0] += 1
            v.setpoint(rates(p))

        v.run_until(0.5, each=each)
        v.command(SET_MODE, 129, 6)
        v.run_until(3.0, each=each)
        return v

    clean, noisy = scenario(False), scenario(True)
    assert clean.stack.mode is FlightMode.EXTERNAL and noisy.stack.mode is FlightMode.EXTERNAL
    assert _state_bytes(clean) == _state_bytes(noisy)
    e = noisy.endpoint.counters
    assert e.setpoints_nonfinite == 2 * 60 and e.ignored_other_target == 2 * 60
    assert e.parse_errors >= 60
    assert noisy.acks().count((mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_RESULT_UNSUPPORTED)) == 6
    assert clean.stack.status().setpoints_accepted == noisy.stack.status().setpoints_accepted


class PacedStation:
    """`sv.serve` on a clock of our own: a station sends a 20 Hz setpoint stream (OFFBOARD asked
    for after 0.5 s of it) until `quiet_after_s` of wall time, and the vehicle is kept off the CPU
    from `starve_at_s` for `starve_s` (the clock jumps; what the station sent meanwhile waits in
    the transport, as it would in a socket's buffer)."""

    def __init__(self, *, speedup: float, starve_at_s: float, starve_s: float,
                 quiet_after_s: float = 1e9, stop_at_s: float = 6.0) -> None:  # fmt: skip
        self.config = VehicleDescription(instance=3)
        self.stack, self.endpoint = build_vehicle(self.config)
        self.vehicle_end, self.gcs_end = memory_pair()
        self.tx = MavlinkStream(*GCS)
        self.speedup, self.quiet_after_s, self.stop_at_s = speedup, quiet_after_s, stop_at_s
        self.starve = (starve_at_s, starve_s)
        self.wall = 0.0
        self.next_sp = 0.0
        self.mode_sent = False
        self.stop = threading.Event()

    def _send_due(self) -> None:
        while self.next_sp <= self.wall and self.next_sp < self.quiet_after_s:
            fields = codec.attitude_target_fields(rates(0.05), self.config.sysid, 1, 0)
            self.gcs_end.send(self.tx.encode("SET_ATTITUDE_TARGET", fields))
            self.next_sp += 0.05
        if not self.mode_sent and self.wall >= 0.5:
            p = [129.0, 6.0] + [0.0] * 5
            self.gcs_end.send(self.tx.encode("COMMAND_LONG", dict(
                target_system=self.config.sysid, target_component=1, command=SET_MODE,
                confirmation=0, **{f"param{k + 1}": p[k] for k in range(7)})))  # fmt: skip
            self.mode_sent = True

    def sleep(self, dt: float) -> None:
        t0, length = self.starve
        if self.wall < t0 <= self.wall + dt:
            self.wall = t0 + length
        else:
            self.wall += dt
        self._send_due()
        self.gcs_end.recv()  # what the vehicle sent: not looked at here
        if self.wall >= self.stop_at_s:
            self.stop.set()

    def run(self):
        sv.serve(self.stack, self.endpoint, self.vehicle_end, self.stop, speedup=self.speedup,
                 clock=lambda: self.wall, sleep=self.sleep)  # fmt: skip
        return self.stack.status()


def test_a_vehicle_kept_off_the_cpu_does_not_count_its_catch_up_as_a_setpoint_loss():
    """At speedup 2 a vehicle off the CPU for 0.8 s of wall time catches up 1.6 s of simulated
    time in one burst, longer than COM_OF_LOSS_T = 1 s. The setpoints the station sent meanwhile
    were waiting for it: no failsafe, and it stays in OFFBOARD (measured on a loaded 2-core
    machine: four such losses in one real-time run whose bridge never paused over 0.15 s)."""
    st = PacedStation(speedup=2.0, starve_at_s=3.0, starve_s=0.8)
    status = st.run()
    assert st.stack.t_s == pytest.approx(2.0 * st.stop_at_s, abs=0.1)  # it caught up
    assert status.failsafes == 0
    assert st.stack.mode is FlightMode.EXTERNAL


def test_a_paced_vehicle_still_fails_safe_when_the_stream_stops():
    """The same vehicle, not starved, whose station goes quiet at 3 s of wall time (6 s
    simulated): HOLD between 1 and 1 + 1 / control_hz s of simulated time after the last
    setpoint, once. And starved across the silence, it still fails safe, once."""
    for starve_at in (1e9, 3.2):
        st = PacedStation(speedup=2.0, starve_at_s=starve_at, starve_s=0.8, quiet_after_s=3.0)
        status = st.run()
        assert status.failsafes == 1, starve_at
        assert st.stack.mode is FlightMode.HOLD
        last_sp, failsafe_t = (status.extra[k] for k in ("last_setpoint_t_s", "last_failsafe_t_s"))
        assert 2.0 * 2.95 <= last_sp <= 2.0 * 3.0 + 0.05, (starve_at, last_sp)  # 2.95 s of wall
        assert 1.0 <= failsafe_t - last_sp <= 1.0 + 1.0 / 60.0 + 1e-9, (starve_at, failsafe_t)


# --- processes over loopback UDP ---------------------------------------------------------------


class VehicleProcess:
    """`python -m sitl.vehicle` as a child process, read until its ready line."""

    def __init__(self, *args: str, ready_timeout_s: float = 20.0) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl.vehicle", *args],
            cwd=REPO,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.ready = self._readline(ready_timeout_s)

    def _readline(self, timeout_s: float) -> str:
        r, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        if not r:
            self.stop(signal.SIGKILL)
            pytest.fail(f"no ready line within {timeout_s} s")
        return self.proc.stdout.readline().rstrip("\n")

    def stop(self, sig=signal.SIGTERM, timeout_s: float = 10.0) -> tuple[int, str, str]:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            out, err = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate(timeout=5)
        return self.proc.returncode, out, err


@pytest.fixture
def processes():
    started: list[VehicleProcess] = []
    yield started
    for p in started:
        if p.proc.poll() is None:
            p.stop(signal.SIGKILL)


def collect(transport, seconds: float, on_first=None) -> list[tuple[float, bytes]]:
    """Datagrams received for `seconds` of wall time, with their arrival time."""
    got: list[tuple[float, bytes]] = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        chunks = transport.recv()
        now = time.time()
        if chunks and on_first is not None and not got:
            on_first()
        got += [(now, c) for c in chunks]
        if not chunks:
            time.sleep(0.005)
    return got


_MAVSDK_LOG_MUTED = []


@pytest.fixture
def mavsdk_station():
    """An in-process MAVSDK ground station listening on a free UDP port: (module, Mavsdk, port).

    Its log is muted once per process (replacing the native log callback while an instance
    runs would free a callback its threads may be calling), and the instance is destroyed
    explicitly at the end rather than whenever the garbage collector gets to it."""
    mavsdk = pytest.importorskip("mavsdk")
    if not _MAVSDK_LOG_MUTED:
        _MAVSDK_LOG_MUTED.append(lambda *a: True)
        mavsdk.log_subscribe(_MAVSDK_LOG_MUTED[0])
    port = free_udp_port()
    sdk = mavsdk.Mavsdk(
        mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    )
    assert sdk.add_any_connection(f"udpin://127.0.0.1:{port}") == mavsdk.ConnectionResult.SUCCESS
    try:
        yield mavsdk, sdk, port
    finally:
        sdk.destroy()


def test_mavsdk_flies_the_vehicle_with_offboard_attitude_rate(processes, mavsdk_station):
    mavsdk, sdk, port = mavsdk_station
    from mavsdk.plugins.offboard import AttitudeRate, Offboard
    from mavsdk.plugins.telemetry import FlightMode as MavsdkMode
    from mavsdk.plugins.telemetry import Telemetry

    v = VehicleProcess(
        "--instance", "61", "--connect", f"udpout:127.0.0.1:{port}", "--alt-m", "300"
    )
    processes.append(v)
    system = sdk.first_autopilot(10.0)
    assert system is not None and system.get_system_id() == 62
    assert system.autopilot_type() == mavsdk.Autopilot.PX4
    tel, off = Telemetry(system), Offboard(system)

    def wait_for(pred, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = pred()
            if value:
                return value
            time.sleep(0.05)
        return pred()

    def position():
        p = tel.position()
        return p if math.isfinite(p.latitude_deg) else None

    pos = wait_for(position, 5.0)
    assert pos.latitude_deg == pytest.approx(47.397742, abs=0.01)
    assert pos.longitude_deg == pytest.approx(8.545594, abs=0.01)
    assert pos.relative_altitude_m == pytest.approx(300.0, abs=10.0)
    att = tel.attitude_euler()
    assert all(math.isfinite(a) for a in (att.roll_deg, att.pitch_deg, att.yaw_deg))
    assert wait_for(lambda: tel.flight_mode() == MavsdkMode.HOLD, 3.0)

    def mean_p_deg_s(seconds: float) -> float:
        samples = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            samples.append(math.degrees(tel.attitude_angular_velocity_body().roll_rad_s))
            time.sleep(0.05)
        return float(np.mean(samples))

    off.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.6))
    off.start()  # raises OffboardError unless the vehicle ACKs DO_SET_MODE OFFBOARD
    assert wait_for(lambda: tel.flight_mode() == MavsdkMode.OFFBOARD, 3.0)
    off.set_attitude_rate(AttitudeRate(10.0, 0.0, 0.0, 0.6))
    time.sleep(0.6)
    right = mean_p_deg_s(0.8)
    off.set_attitude_rate(AttitudeRate(-10.0, 0.0, 0.0, 0.6))
    time.sleep(0.6)
    left = mean_p_deg_s(0.8)
    assert 6.0 < right < 14.0, right  # sign and rough magnitude of the commanded 10 deg/s
    assert -14.0 < left < -6.0, left
    off.stop()  # PX4: back to Hold
    assert wait_for(lambda: tel.flight_mode() == MavsdkMode.HOLD, 3.0)
    rc, out, err = v.stop()
    assert rc == 0 and "Traceback" not in err


def test_mavsdk_sees_the_ardupilot_personality_as_ardupilot(processes, mavsdk_station):
    mavsdk, sdk, port = mavsdk_station
    v = VehicleProcess(
        "--instance", "64", "--connect", f"udpout:127.0.0.1:{port}", "--autopilot", "ardupilot"
    )
    processes.append(v)
    system = sdk.first_autopilot(10.0)
    assert system is not None and system.get_system_id() == 65
    assert system.autopilot_type() == mavsdk.Autopilot.ARDUPILOT
    assert v.stop()[0] == 0


def write_tlog(path: Path, datagrams: list[tuple[float, bytes]]) -> None:
    """QGroundControl's tlog: each MAVLink frame after a big-endian uint64 of Unix time in us."""
    with open(path, "wb") as f:
        for t, data in datagrams:
            f.write(struct.pack(">Q", int(t * 1e6)) + data)


def test_mavlogdump_reads_a_tlog_of_what_the_vehicle_sends(processes, tmp_path):
    station = open_transport("udpin:127.0.0.1:0")
    try:
        port = station.local_address[1]
        v = VehicleProcess(
            "--instance", "62", "--connect", f"udpout:127.0.0.1:{port}", "--speedup", "2",
            "--field", "gaussian:0,0,-300:500", "--alt-m", "300",
        )  # fmt: skip
        processes.append(v)
        tx = MavlinkStream(*GCS)

        def ask():  # the vehicle's address is known once it has sent something
            av = message_id("AUTOPILOT_VERSION")
            for cmd, p1 in ((mavlink.MAV_CMD_REQUEST_MESSAGE, av), (mavlink.MAV_CMD_NAV_LAND, 0)):
                station.send(tx.encode("COMMAND_LONG", dict(
                    target_system=63, target_component=1, command=cmd, confirmation=0,
                    param1=float(p1), param2=0.0, param3=0.0, param4=0.0, param5=0.0,
                    param6=0.0, param7=0.0)))  # fmt: skip
            station.send(
                tx.encode("PARAM_REQUEST_LIST", dict(target_system=63, target_component=1))
            )

        datagrams = collect(station, 2.5, on_first=ask)
    finally:
        station.close()
    assert v.stop()[0] == 0
    tlog = tmp_path / "vehicle.tlog"
    write_tlog(tlog, datagrams)
    dump = subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavlogdump", "--format", "json", str(tlog)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert dump.returncode == 0, dump.stderr
    records = [json.loads(line) for line in dump.stdout.splitlines() if line.startswith("{")]
    types = {r["meta"]["type"] for r in records}
    expected = {
        "HEARTBEAT", "ATTITUDE_QUATERNION", "ATTITUDE", "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT", "VFR_HUD", "SYS_STATUS", "GPS_RAW_INT", "HOME_POSITION",
        "EXTENDED_SYS_STATE", "NAMED_VALUE_FLOAT", "COMMAND_ACK", "AUTOPILOT_VERSION",
        "PARAM_VALUE",
    }  # fmt: skip
    assert expected <= types, expected - types
    assert "BAD_DATA" not in types
    by_type: dict[str, list[dict]] = {}
    for r in records:
        by_type.setdefault(r["meta"]["type"], []).append(r["data"])
    assert {d["mavlink_version"] for d in by_type["HEARTBEAT"]} == {3}
    assert by_type["HEARTBEAT"][0]["autopilot"] == 12
    gp = by_type["GLOBAL_POSITION_INT"][-1]
    assert gp["relative_alt"] == pytest.approx(300_000, abs=20_000)  # mm above home
    assert {d["name"] for d in by_type["NAMED_VALUE_FLOAT"]} == {"sigma"}
    acks = {(d["command"], d["result"]) for d in by_type["COMMAND_ACK"]}
    assert acks == {(512, 0), (21, 3)}  # REQUEST_MESSAGE accepted, NAV_LAND unsupported
    # two simulated seconds per wall second: the attitude stream is twice its rate in wall time
    n_att = len(by_type["ATTITUDE_QUATERNION"])
    assert n_att > 25 * 2 * 1.5


READY = re.compile(
    r"^vehicle (\d+) ready: (px4|ardupilot) c172x sysid (\d+) physics 120.0 Hz control 60.0 Hz "
    r"seed 0 at -?[\d.]+,-?[\d.]+,[\d.]+ m "
    r"\((?:-?\d+) m north, (?:-?\d+) m east, (?:\d+) m above the origin\) "
    r"heading \S+ deg \S+ m/s x\S+ sending to (\S+), ground station (\S+)$"
)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_cli_starts_announces_answers_and_exits_cleanly(processes, sig):
    station = open_transport("udpin:127.0.0.1:0")
    try:
        port = station.local_address[1]
        v = VehicleProcess(
            "--instance", "63", "--connect", f"udpout:127.0.0.1:{port}", "--autopilot",
            "ardupilot", "--north-m", "100", "--east-m", "-50", "--alt-m", "250",
            "--heading-deg", "90", "--airspeed-mps", "28", "--speedup", "3",
        )  # fmt: skip
        processes.append(v)
        m = READY.match(v.ready)
        assert m, v.ready
        assert "(100 m north, -50 m east, 250 m above the origin)" in v.ready  # as given
        assert m.groups() == (
            "63", "ardupilot", "64", f"udpout:127.0.0.1:{port}", "udpout:127.0.0.1:14550",
        )  # fmt: skip
        rx, tx = MavlinkStream(*GCS), MavlinkStream(*GCS)

        def ask():
            station.send(tx.encode("COMMAND_LONG", dict(
                target_system=64, target_component=1, command=mavlink.MAV_CMD_NAV_TAKEOFF,
                confirmation=0, param1=0.0, param2=0.0, param3=0.0, param4=0.0, param5=0.0,
                param6=0.0, param7=0.0)))  # fmt: skip

        msgs = [m for _, d in collect(station, 1.5, on_first=ask) for m in rx.parse(d)]
    finally:
        station.close()
    rc, out, err = v.stop(sig)
    assert rc == 0, err
    # the ready line, then exactly one stats line at a clean stop
    assert out.count("\n") == 1 and out.startswith("stats {") and '"sysid": 64' in out
    assert "Traceback" not in err
    hb = next(m for m in msgs if m.get_type() == "HEARTBEAT")
    assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.autopilot, hb.custom_mode) == (
        64, 1, 3, 12,
    )  # fmt: skip
    lp = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    assert lp[0].x == pytest.approx(100, abs=40) and lp[0].z == pytest.approx(-250, abs=10)
    assert lp[-1].y > lp[0].y  # flying east
    vfr = [m for m in msgs if m.get_type() == "VFR_HUD"][-1]
    assert vfr.airspeed == pytest.approx(28.0, abs=1.5)
    acks = [(m.command, m.result) for m in msgs if m.get_type() == "COMMAND_ACK"]
    assert acks == [(mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_RESULT_UNSUPPORTED)]


def test_cli_instance_alone_starts_where_the_default_swarm_puts_it(processes):
    """`--instance 2` with no position starts where aircraft 2 of the default swarm starts
    (sitl.scenario, seed 1), says so, and its telemetry shows it there."""
    from sitl.scenario import SwarmScenario

    north, east, down = SwarmScenario().start_positions_ned_m()[2]
    station = open_transport("udpin:127.0.0.1:0")
    try:
        port = station.local_address[1]
        v = VehicleProcess("--instance", "2", "--connect", f"udpout:127.0.0.1:{port}",
                           "--gcs-connect", "none")  # fmt: skip
        processes.append(v)
        assert READY.match(v.ready), v.ready
        assert (f"({north:.0f} m north, {east:.0f} m east, {-down:.0f} m above the origin)"
                in v.ready), v.ready  # fmt: skip
        rx = MavlinkStream(*GCS)
        msgs = [m for _, d in collect(station, 1.0) for m in rx.parse(d)]
    finally:
        station.close()
    assert v.stop()[0] == 0
    lp = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    assert lp, [m.get_type() for m in msgs]
    # within the second of flight at 30 m/s since the start
    assert math.hypot(lp[0].x - north, lp[0].y - east) < 40.0, (lp[0].x, lp[0].y)
    assert lp[0].z == pytest.approx(down, abs=5.0)


@pytest.mark.parametrize("airspeed", [18.0, 22.0, 25.0, 30.0])
def test_cli_aerosonde_trims_and_flies_at_its_airspeeds(processes, airspeed):
    """`python -m sitl.vehicle --airframe aerosonde --airspeed-mps A` comes up trimmed and flies
    level at A (HOLD, 5 simulated s at x5)."""
    station = open_transport("udpin:127.0.0.1:0")
    try:
        port = station.local_address[1]
        v = VehicleProcess(
            "--instance", "61", "--connect", f"udpout:127.0.0.1:{port}", "--airframe",
            "aerosonde", "--airspeed-mps", repr(airspeed), "--speedup", "5", "--gcs-connect",
            "none",
        )  # fmt: skip
        processes.append(v)
        assert " aerosonde sysid 62 " in v.ready, v.ready
        rx = MavlinkStream(*GCS)
        msgs = [m for _, d in collect(station, 1.0) for m in rx.parse(d)]
    finally:
        station.close()
    assert v.stop()[0] == 0
    vfr = [m for m in msgs if m.get_type() == "VFR_HUD"]
    assert len(vfr) >= 5
    assert all(m.airspeed == pytest.approx(airspeed, abs=1.0) for m in vfr[len(vfr) // 2 :])
    assert abs(vfr[-1].alt - vfr[0].alt) < 5.0  # level: HOLD keeps its height


def test_cli_default_connection_is_udp_14540_plus_instance(processes):
    instance = 233  # far from the low instances other tests and runs use
    try:
        station = open_transport(f"udpin:127.0.0.1:{14540 + instance}")
    except Exception as exc:  # noqa: BLE001
        pytest.skip(f"port {14540 + instance} busy: {exc}")
    try:
        v = VehicleProcess("--instance", str(instance), "--speedup", "2")
        processes.append(v)
        assert v.ready.endswith(
            f"sending to udpout:127.0.0.1:{14540 + instance}, ground station udpout:127.0.0.1:14550"
        )
        rx = MavlinkStream(*GCS)
        msgs = [m for _, d in collect(station, 1.0) for m in rx.parse(d)]
    finally:
        station.close()
    assert v.stop()[0] == 0
    assert {m.get_srcSystem() for m in msgs} == {instance + 1}


@pytest.mark.parametrize(
    "args, reason",
    [
        (["--airspeed-mps", "-3"], "--airspeed-mps must be positive"),
        (["--airspeed-mps", "15"], "trims only from 22 to 50 m/s"),
        (["--control-hz", "50"], "does not divide the physics rate"),
        (["--field", "plume:1,2,3"], "--field: unknown field kind 'plume'"),
        (["--alt-m", "-10"], "--alt-m must be above the origin"),
        (["--speedup", "0"], "--speedup must be in"),
        (["--connect", "udpout:127.0.0.1"], "missing port"),
        (["--connect", "bogus"], "unsupported connection string"),
        (["--airframe", "rascal"], "unknown airframe 'rascal'"),
        (["--origin", "91,8,400"], "latitude must be in"),
        (["--signing-key", "/nonexistent/key"], "--signing-key: signing key"),
        # JSBSim's simulation/randomseed is a C int: 2**31 and above would wrap to -2147483648
        (["--seed", "99999999999999999999999"], "--seed must be an integer in [0, 2147483647]"),
        (["--seed", "2147483648"], "--seed must be an integer in [0, 2147483647]"),
    ],
)
def test_cli_bad_input_exits_2_with_the_reason(capsys, args, reason):
    assert sv.main(["--instance", "65", *args]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert reason in captured.err and "Traceback" not in captured.err


def test_cli_bad_origin_text_and_port_in_use(capsys):
    assert sv.main(["--instance", "65", "--origin", "47.4,8.5"]) == 2  # argparse's refusal
    assert "expected LAT,LON,ALT" in capsys.readouterr().err
    holder = open_transport("udpin:127.0.0.1:0")
    try:
        port = holder.local_address[1]
        assert sv.main(["--instance", "65", "--connect", f"udpin:127.0.0.1:{port}"]) == 2
    finally:
        holder.close()
    err = capsys.readouterr().err
    assert f"'udpin:127.0.0.1:{port}'" in err and "already in use" in err


def test_cli_process_refuses_bad_input_without_traceback():
    r = subprocess.run(
        [sys.executable, "-m", "sitl.vehicle", "--instance", "66", "--airspeed-mps", "-1"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and r.stdout == ""
    assert "--airspeed-mps must be positive" in r.stderr and "Traceback" not in r.stderr


def test_cli_signing_key_signs_and_enforces(processes, tmp_path):
    key = bytes(range(100, 132))
    key_file = tmp_path / "key.hex"
    key_file.write_text(key.hex() + "\n")
    station = open_transport("udpin:127.0.0.1:0")
    try:
        port = station.local_address[1]
        v = VehicleProcess(
            "--instance", "67", "--connect", f"udpout:127.0.0.1:{port}", "--signing-key",
            str(key_file), "--signing-state", "new", "--speedup", "2",
        )  # fmt: skip
        processes.append(v)
        signed_rx = MavlinkStream(*GCS)
        signed_rx.enable_signing(key, signing_timestamp(time.time()))
        unsigned_tx, signed_tx = MavlinkStream(*GCS), MavlinkStream(*GCS)
        signed_tx.enable_signing(key, signing_timestamp(time.time()))

        def ask():
            for tx, cmd in ((unsigned_tx, 31001), (signed_tx, 31002)):
                station.send(tx.encode("COMMAND_LONG", dict(
                    target_system=68, target_component=1, command=cmd, confirmation=0,
                    param1=0.0, param2=0.0, param3=0.0, param4=0.0, param5=0.0, param6=0.0,
                    param7=0.0)))  # fmt: skip

        datagrams = [d for _, d in collect(station, 1.2, on_first=ask)]
    finally:
        station.close()
    assert v.stop()[0] == 0
    assert datagrams and all(d[2] & 0x01 for d in datagrams)  # every frame signed
    msgs = [m for d in datagrams for m in signed_rx.parse(d)]
    assert signed_rx.parse_errors == 0 and all(m.get_signed() for m in msgs)
    acks = [m.command for m in msgs if m.get_type() == "COMMAND_ACK"]
    assert acks == [31002]  # only the signed command was heard
