"""MAVLink 2 signing: key files, a keyed vehicle refusing unsigned, wrongly signed and replayed
commands (counted), the forged-timestamp regression, and a keyed swarm that still flies."""

from __future__ import annotations

import dataclasses
import os

import pytest

from aircraft.fdm import Aircraft
from aircraft.flight_stack import FlightStack
from bridge.endpoint import VehicleEndpoint
from bridge.link import EngageState, VehicleLink
from bridge.mavlink import MavlinkStream
from bridge.signing import (
    LOCKSTEP_START_UNIX_S,
    SigningKeyError,
    load_signing_key,
    signing_timestamp,
)
from bridge.transport import memory_pair
from controllers.geodesy import GeodeticOrigin
from controllers.types import FlightMode
from sitl.scenario import SwarmScenario
from sitl.swarm import RunConfig, run

KEY = bytes(range(1, 33))
ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)
T0 = signing_timestamp(LOCKSTEP_START_UNIX_S)
BRIDGE = (200, 191)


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
    data = (tmp_path / "out" / "1.tlog").read_bytes()
    rx = MavlinkStream(*BRIDGE)
    rx.enable_signing(KEY, 0, accept_unsigned=False)
    msgs = []
    i = 0
    while i + 8 < len(data):  # tlog records: 8-byte timestamp, then one frame
        length = data[i + 9] + 12 + 13  # MAVLink 2 header 10 + payload + CRC 2 + signature 13
        msgs += rx.parse(data[i + 8 : i + 8 + length])
        i += 8 + length
    assert len(msgs) > 500 and rx.signature_errors == 0
    assert all(m.get_signed() for m in msgs)
