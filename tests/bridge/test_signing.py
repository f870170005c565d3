"""MAVLink 2 signing: key files, a keyed vehicle refusing unsigned, wrongly signed and replayed
commands (counted), the forged-timestamp regression, a keyed swarm that still flies, and the
signing state kept across a vehicle's restart (replays of frames from before it refused)."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from aircraft.fdm import Aircraft
from aircraft.flight_stack import FlightStack
from bridge.endpoint import VehicleEndpoint
from bridge.link import EngageState, VehicleLink
from bridge.mavlink import MavlinkStream
from bridge.signing import (
    LOCKSTEP_START_UNIX_S,
    SigningKeyError,
    SigningState,
    SigningStateError,
    load_signing_key,
    load_signing_state,
    save_signing_state,
    signing_state_path,
    signing_timestamp,
)
from bridge.transport import memory_pair
from controllers.geodesy import GeodeticOrigin
from controllers.types import FlightMode
from sitl.outputs import tlog_frames
from sitl.scenario import SwarmScenario
from sitl.swarm import RunConfig, run

KEY = bytes(range(1, 33))
ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)
T0 = signing_timestamp(LOCKSTEP_START_UNIX_S)
BRIDGE = (200, 191)
REPO = Path(__file__).resolve().parents[2]


def _setpoint_fields() -> dict:
    return dict(
        time_boot_ms=0, target_system=1, target_component=1, type_mask=128,
        q=[1.0, 0.0, 0.0, 0.0], body_roll_rate=0.1, body_pitch_rate=0.0, body_yaw_rate=0.0,
        thrust=0.6,
    )  # fmt: skip


def _signed(key: bytes, ts: int) -> MavlinkStream:
    s = MavlinkStream(*BRIDGE)
    s.enable_signing(key, ts)
    return s


@pytest.fixture()
def keyed_vehicle():
    stack = FlightStack(Aircraft("c172x", ORIGIN, (0.0, 0.0, -300.0), 0.0, 30.0))
    ep = VehicleEndpoint(stack, 1, home=ORIGIN, signing_key=KEY, signing_timestamp=T0)
    return stack, ep


def test_key_files_raw_or_hex(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexed = tmp_path / "hex.key"
    hexed.write_text(KEY.hex().upper() + "\n")
    assert load_signing_key(raw) == KEY == load_signing_key(hexed)
    for content, why in ((b"abc", "expected 32 raw bytes"), (b"zz" * 32, "not hexadecimal")):
        bad = tmp_path / "bad.key"
        bad.write_bytes(content)
        with pytest.raises(SigningKeyError, match=why):
            load_signing_key(bad)
    with pytest.raises(SigningKeyError, match="No such file"):
        load_signing_key(tmp_path / "missing.key")


def test_unsigned_wrong_and_replayed_commands_have_no_effect_and_are_counted(keyed_vehicle):
    stack, ep = keyed_vehicle
    fields = _setpoint_fields()
    ep.receive(MavlinkStream(*BRIDGE).encode("SET_ATTITUDE_TARGET", fields), 0.0)  # unsigned
    ep.receive(_signed(os.urandom(32), T0 + 10).encode("SET_ATTITUDE_TARGET", fields), 0.0)
    mode_cmd = dict(target_system=1, target_component=1, command=176, confirmation=0,
                    param1=129.0, param2=6.0, param3=0.0, param4=0.0, param5=0.0, param6=0.0,
                    param7=0.0)  # fmt: skip
    ep.receive(MavlinkStream(*BRIDGE).encode("COMMAND_LONG", mode_cmd), 0.0)  # unsigned mode
    assert stack.status().setpoints_accepted == 0
    assert ep.counters.setpoints_received == 0 and ep.counters.commands_received == 0
    assert ep.stream.signature_errors == 3

    good = _signed(KEY, T0 + 100)
    frame = good.encode("SET_ATTITUDE_TARGET", fields)
    ep.receive(frame, 0.0)
    assert stack.status().setpoints_accepted == 1
    ep.receive(frame, 0.01)  # the same bytes again: a replay
    assert stack.status().setpoints_accepted == 1
    assert ep.stream.signature_errors == 4
    ep.receive(good.encode("COMMAND_LONG", mode_cmd), 0.02)  # signed: OFFBOARD is entered
    assert stack.status().mode is FlightMode.EXTERNAL


def test_forged_future_timestamp_does_not_lock_out_the_genuine_stream(keyed_vehicle):
    """Regression: pymavlink records a stream's timestamp before it checks the signature, so one
    wrongly signed frame carrying a far-future timestamp made every genuine frame of that
    (link, system, component) stream look replayed."""
    stack, ep = keyed_vehicle
    forged = _signed(os.urandom(32), T0 + 10**12)
    ep.receive(forged.encode("SET_ATTITUDE_TARGET", _setpoint_fields()), 0.0)
    assert ep.stream.signature_errors == 1
    ep.receive(_signed(KEY, T0 + 5).encode("SET_ATTITUDE_TARGET", _setpoint_fields()), 0.0)
    assert stack.status().setpoints_accepted == 1


def test_bridge_without_the_key_cannot_engage_a_keyed_vehicle(keyed_vehicle):
    stack, ep = keyed_vehicle
    a, b = memory_pair()
    link = VehicleLink(b, "unkeyed", expected_sysid=1)
    link.engage(0.0)
    t = 0.0
    while t < 8.0:
        t += 1.0 / 120.0
        stack.step()
        for data in ep.poll(t):
            a.send(data)
        link.poll(t)
        if link.wants_setpoints and link.dialect is not None:
            from bridge.link import setpoint_for

            link.send_setpoint(
                setpoint_for(link.dialect, [0.1, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], 0.6), t
            )
        link.update(t)
        for data in a.recv():
            ep.receive(data, t)
    assert link.sysid == 1  # it reads the vehicle (signed frames parse without the key) ...
    assert stack.status().setpoints_accepted == 0  # ... but the vehicle takes nothing from it
    assert stack.status().mode is FlightMode.HOLD
    assert link.engage_state is EngageState.FAILED
    assert ep.stream.signature_errors > 100


def test_keyed_swarm_flies_with_the_right_key(tmp_path):
    key_file = tmp_path / "swarm.key"
    key_file.write_text(KEY.hex())
    sc = dataclasses.replace(SwarmScenario(n=4, t_end_s=8.0), signing_key_file=str(key_file))
    s = run(RunConfig(sc, tmp_path / "out", quiet=True, plot=False, baseline=False))
    assert s["failsafes"] == 0
    for sysid, sent in s["setpoints_sent"].items():
        assert sent > 150 and s["setpoints_accepted"][sysid] == sent
    # Every frame in the logs was signed.
    rx = MavlinkStream(*BRIDGE)
    rx.enable_signing(KEY, 0, accept_unsigned=False)
    msgs = [m for f in tlog_frames(tmp_path / "out" / "1.tlog") for m in rx.parse(f)]
    assert len(msgs) > 500 and rx.signature_errors == 0
    assert all(m.get_signed() for m in msgs)


# --- item 6: the signing state survives a restart ---------------------------------------------


def _sig_timestamp(frame: bytes) -> int:
    """The 48-bit timestamp of a signed MAVLink 2 frame (link id, 6 bytes, then the signature)."""
    return int.from_bytes(frame[-12:-6], "little")


def test_item6_signing_state_file_round_trip_is_atomic(tmp_path):
    path = signing_state_path(tmp_path / "k.key", 7)
    assert path == tmp_path / "k.key.7.state"
    assert load_signing_state(path) is None  # first start: nothing saved
    state = SigningState(T0 + 5, {(0, 200, 191): T0 + 3, (1, 255, 190): T0 + 4})
    save_signing_state(path, state)
    assert load_signing_state(path) == state
    save_signing_state(path, SigningState(T0 + 9, {}), durable=False)
    assert load_signing_state(path) == SigningState(T0 + 9, {})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["k.key.7.state"]  # no temporary left
    with pytest.raises(SigningStateError, match="no-such-dir"):
        save_signing_state(tmp_path / "no-such-dir" / "x.state", state)


def test_item6_restored_endpoint_refuses_pre_restart_frames_and_signs_above_its_old_timestamps(
    tmp_path, keyed_vehicle
):
    stack, ep = keyed_vehicle
    path = tmp_path / "v.state"
    assert ep.persist_signing(path) is None
    sender = _signed(KEY, T0 + 1000)
    frame = sender.encode("SET_ATTITUDE_TARGET", _setpoint_fields())
    ep.receive(frame, 0.0)
    assert stack.status().setpoints_accepted == 1
    for _ in range(200):  # the vehicle signs on, far above the start it was given
        ep.stream.encode("HEARTBEAT", dict(type=1, autopilot=12, base_mode=0, custom_mode=0,
                                           system_status=4, mavlink_version=3))  # fmt: skip
    own_before = ep.stream.mav.signing.timestamp
    ep.poll(0.0)  # the first poll saves
    ep.save_signing_state()
    # the restart: a new endpoint, started from an earlier clock than the old one reached
    stack2 = FlightStack(Aircraft("c172x", ORIGIN, (0.0, 0.0, -300.0), 0.0, 30.0))
    ep2 = VehicleEndpoint(stack2, 1, home=ORIGIN, signing_key=KEY, signing_timestamp=T0)
    state = ep2.persist_signing(path)
    assert state is not None and state.streams[(0, *BRIDGE)] == T0 + 1000
    ep2.receive(frame, 1.0)  # the replay
    assert stack2.status().setpoints_accepted == 0 and ep2.stream.signature_errors == 1
    ep2.receive(sender.encode("SET_ATTITUDE_TARGET", _setpoint_fields()), 1.1)  # the next one
    assert stack2.status().setpoints_accepted == 1
    first = ep2.poll(1.2)[0]
    assert _sig_timestamp(first) >= own_before > T0 + 1000


def test_item6_damaged_state_file_warns_and_refuses_what_was_signed_before_it(
    tmp_path, keyed_vehicle, caplog
):
    stack, ep = keyed_vehicle
    path = tmp_path / "v.state"
    path.write_bytes(b'{"version": 1, "timestamp": 12')  # cut short, as by a crash mid-write
    file_unix_s = LOCKSTEP_START_UNIX_S + 3600.0
    os.utime(path, (file_unix_s, file_unix_s))
    floor = signing_timestamp(file_unix_s)
    with caplog.at_level("WARNING", logger="bridge.signing"):
        state = ep.persist_signing(path)
    assert state.recovered and state.streams == {}
    assert any("damaged" in r.getMessage() and str(path) in r.getMessage() for r in caplog.records)
    ep.receive(_signed(KEY, floor - 100).encode("SET_ATTITUDE_TARGET", _setpoint_fields()), 0.0)
    assert stack.status().setpoints_accepted == 0  # signed before the file was last written
    ep.receive(_signed(KEY, floor + 100).encode("SET_ATTITUDE_TARGET", _setpoint_fields()), 0.1)
    assert stack.status().setpoints_accepted == 1  # signed after it: a live peer
    assert _sig_timestamp(ep.poll(0.2)[0]) > floor
    ep.save_signing_state()
    assert not load_signing_state(path).recovered  # written whole again


class _Vehicle:
    """`python -m sitl.vehicle` sending to `port`, read until its ready line."""

    def __init__(self, port: int, key_file, instance: int, *extra: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl.vehicle", "--instance", str(instance), "--connect",
             f"udpout:127.0.0.1:{port}", "--signing-key", str(key_file), "--gcs-connect", "none",
             *extra],
            cwd=REPO, env=dict(os.environ, PYTHONUNBUFFERED="1"),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        r, _, _ = select.select([self.proc.stdout], [], [], 30.0)
        self.ready = self.proc.stdout.readline() if r else ""

    def stop(self) -> tuple[dict, str]:
        """SIGTERM; the stats line's JSON and stderr."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            out, err = self.proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate(timeout=5)
        stats = [line[6:] for line in out.splitlines() if line.startswith("stats ")]
        assert self.proc.returncode == 0 and stats, (self.proc.returncode, out, err)
        return json.loads(stats[0]), err


def _vehicle_address(sock: socket.socket, timeout_s: float = 10.0) -> tuple[str, int]:
    """The address of the first datagram that arrives (the vehicle's ephemeral port)."""
    sock.settimeout(timeout_s)
    _, addr = sock.recvfrom(65536)
    return addr


def test_item6_signed_frame_captured_before_a_restart_is_refused_after_it(tmp_path):
    """A keyed `python -m sitl.vehicle` over real UDP: a signed setpoint captured on the wire
    before a SIGTERM and replayed within seconds of the restart is refused (counted as a
    signature error), while a fresh, correctly signed one is accepted; the same with the state
    file damaged (a clear warning, and nothing signed before the file was written is taken)."""
    key_file = tmp_path / "swarm.key"
    key_file.write_text(KEY.hex())
    instance = 70
    target = dict(_setpoint_fields(), target_system=instance + 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    procs: list[_Vehicle] = []

    def start(*extra: str) -> tuple[_Vehicle, tuple[str, int]]:
        sock.setblocking(False)
        with contextlib.suppress(BlockingIOError):
            while True:  # what the previous run left in the socket
                sock.recvfrom(65536)
        v = _Vehicle(port, key_file, instance, *extra)
        procs.append(v)
        assert v.ready.startswith(f"vehicle {instance} ready"), v.proc.stderr.read()
        return v, _vehicle_address(sock)

    def fresh() -> bytes:
        s = MavlinkStream(*BRIDGE)
        s.enable_signing(KEY, signing_timestamp(time.time()))
        return s.encode("SET_ATTITUDE_TARGET", target)

    try:
        v, addr = start("--signing-state", "new")  # the first start: no state file yet
        captured = fresh()
        sock.sendto(captured, addr)
        time.sleep(0.5)
        stats1, _ = v.stop()
        assert (stats1["setpoints_accepted"], stats1["signature_errors"]) == (1, 0)
        state_file = signing_state_path(key_file, instance + 1)
        saved = load_signing_state(state_file)
        assert saved.streams[(0, *BRIDGE)] == _sig_timestamp(captured)

        v, addr = start()  # the restart, seconds later: well inside pymavlink's minute (the
        # default --signing-state require: the file is there)
        sock.sendto(captured, addr)  # the replay
        time.sleep(0.2)
        sock.sendto(fresh(), addr)
        time.sleep(0.5)
        stats2, _ = v.stop()
        print("after restart:", stats2)
        assert stats2["signature_errors"] == 1  # the replay
        assert stats2["setpoints_received"] == stats2["setpoints_accepted"] == 1  # the fresh one

        state_file.write_bytes(b"\x00garbage")
        time.sleep(0.05)
        v, addr = start()
        sock.sendto(captured, addr)
        time.sleep(0.2)
        sock.sendto(fresh(), addr)
        time.sleep(0.5)
        stats3, err3 = v.stop()
        print("after a damaged state file:", stats3)
        assert "damaged" in err3 and str(state_file) in err3 and "Traceback" not in err3
        assert stats3["signature_errors"] == 1
        assert stats3["setpoints_received"] == stats3["setpoints_accepted"] == 1
        assert not load_signing_state(state_file).recovered  # written whole at the clean stop
    finally:
        sock.close()
        for p in procs:
            if p.proc.poll() is None:
                p.proc.kill()
                p.proc.communicate(timeout=5)


# --- issue 26, item 7: a keyed vehicle does not start without its signing state ----------------


def _vehicle_cli(key_file, instance: int, *extra: str, timeout_s: float = 60.0):
    """`python -m sitl.vehicle` with a key, expected to refuse: (exit status, stdout, stderr)."""
    r = subprocess.run(
        [sys.executable, "-m", "sitl.vehicle", "--instance", str(instance), "--connect",
         "udpout:127.0.0.1:17201", "--signing-key", str(key_file), "--gcs-connect", "none",
         *extra],
        cwd=REPO, capture_output=True, text=True, timeout=timeout_s,
    )  # fmt: skip
    return r.returncode, r.stdout, r.stderr


def test_item7_a_keyed_vehicle_without_its_state_file_refuses_to_start(tmp_path):
    """No state file beside the key (a fresh machine, or it was deleted): exit 2 before anything
    runs, the message naming the file, what it protects and the flag that starts anew; nothing
    is written."""
    key_file = tmp_path / "swarm.key"
    key_file.write_text(KEY.hex())
    rc, out, err = _vehicle_cli(key_file, 72)
    state = signing_state_path(key_file, 73)
    assert rc == 2 and out == "", (rc, out, err)
    assert str(state) in err and "--signing-state new" in err and "refused after it" in err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["swarm.key"]


def test_item7_signing_state_new_starts_warns_and_writes_the_file(tmp_path):
    key_file = tmp_path / "swarm.key"
    key_file.write_text(KEY.hex())
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    try:
        v = _Vehicle(sock.getsockname()[1], key_file, 73, "--signing-state", "new")
        assert v.ready.startswith("vehicle 73 ready"), v.proc.stderr.read()
        state = signing_state_path(key_file, 74)
        assert load_signing_state(state) is not None  # written at once, before any frame
        _, err = v.stop()
    finally:
        sock.close()
        if v.proc.poll() is None:
            v.proc.kill()
            v.proc.communicate(timeout=5)
    assert str(state) in err and "a new one is started (--signing-state new)" in err
    assert "accepted again" in err and "Traceback" not in err
    # started again with the file there, the default takes it up and says nothing of it
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    try:
        v = _Vehicle(sock.getsockname()[1], key_file, 73)
        assert v.ready.startswith("vehicle 73 ready"), v.proc.stderr.read()
        _, err = v.stop()
    finally:
        sock.close()
        if v.proc.poll() is None:
            v.proc.kill()
            v.proc.communicate(timeout=5)
    assert "signing state" not in err


@contextlib.contextmanager
def _read_only_dir(path: Path):
    """`path` made unwritable: mode 0555 for a user, the immutable attribute for root (whom
    mode bits do not stop); skips where neither holds."""
    if os.geteuid() != 0:
        path.chmod(0o555)
        try:
            yield
        finally:
            path.chmod(0o755)
        return
    if subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode != 0:
        pytest.skip("cannot make a directory unwritable here (root without chattr +i)")
    try:
        probe = path / "probe"
        try:
            probe.write_text("")
        except OSError:
            pass
        else:
            probe.unlink()
            pytest.skip("chattr +i does not stop root here")
        yield
    finally:
        subprocess.run(["chattr", "-i", str(path)], capture_output=True)


@pytest.mark.parametrize("mode", ["require", "new"])
def test_item7_an_unwritable_signing_state_is_refused(tmp_path, mode):
    """The state file's place cannot be written: the key's directory read only (with a state
    file there, or none and --signing-state new), or a directory where the file should be.
    Refused whichever --signing-state: exit 2 naming the file, no traceback."""
    key_dir = tmp_path / "keys"
    key_dir.mkdir()
    key_file = key_dir / "swarm.key"
    key_file.write_text(KEY.hex())
    state = signing_state_path(key_file, 75)
    if mode == "require":
        save_signing_state(state, SigningState(T0, {}))
    with _read_only_dir(key_dir):
        rc, out, err = _vehicle_cli(key_file, 74, "--signing-state", mode)
    assert rc == 2 and out == "", (rc, out, err)
    assert str(state) in err and "must be writable" in err and "Traceback" not in err
    if mode == "require":
        state.unlink()
    state.mkdir()  # a directory in the file's place
    rc, out, err = _vehicle_cli(key_file, 74, "--signing-state", "new")
    assert rc == 2 and out == "", (rc, out, err)
    assert str(state) in err and "must be writable" in err and "Traceback" not in err
