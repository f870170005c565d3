"""Fuzz: random, mutated, truncated and hostile frames at a real vehicle endpoint (over a real
JSBSim flight stack) and at a bridge link. Seeded and bounded: 100,000 frames each.

Nothing may escape, nothing malformed may change the vehicle's mode, parameters or setpoint, the
telemetry must go on, and setpoints with NaN, inf or huge values must be rejected and counted.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from aircraft.fdm import Aircraft
from aircraft.flight_stack import FlightStack
from bridge.endpoint import VehicleEndpoint
from bridge.link import VehicleLink
from bridge.mavlink import MavlinkStream
from bridge.transport import memory_pair
from controllers.geodesy import GeodeticOrigin
from controllers.types import FlightMode

FRAMES = 100_000
ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)
HOSTILE = [math.nan, math.inf, -math.inf, 1e30, -1e30, 3.4e38]

CMDS = (176, 400, 512, 511, 0, 22, 300, 65535)  # set mode, arm, request, interval, junk


def _corpus(
    stream: MavlinkStream, rng: np.random.Generator, target: int, hostile_only: bool
) -> list[bytes]:
    """Valid frames of every kind the endpoint handles, addressed to `target`, with random field
    values: only NaN, inf and huge ones when `hostile_only` (frames that must be refused even
    when intact), otherwise anything."""

    def f() -> float:
        if hostile_only or rng.random() < 0.3:
            return float(rng.choice(HOSTILE))
        return float(rng.normal(0.0, 10.0 ** rng.integers(-3, 6)))

    out = []
    for _ in range(300):
        out.append(
            stream.encode(
                "SET_ATTITUDE_TARGET",
                dict(
                    time_boot_ms=int(rng.integers(0, 2**32)),
                    target_system=target,
                    target_component=1,
                    type_mask=int(rng.integers(0, 256)),
                    q=[f(), f(), f(), f()],
                    body_roll_rate=f(),
                    body_pitch_rate=f(),
                    body_yaw_rate=f(),
                    thrust=f(),
                ),
            )  # fmt: skip
        )
        out.append(
            stream.encode(
                "COMMAND_LONG",
                dict(
                    target_system=target,
                    target_component=1,
                    command=int(rng.choice(CMDS)),
                    confirmation=int(rng.integers(0, 256)),
                    param1=f(),
                    param2=f(),
                    param3=f(),
                    param4=f(),
                    param5=f(),
                    param6=f(),
                    param7=f(),
                ),
            )  # fmt: skip
        )
        name = rng.choice([b"COM_OF_LOSS_T", b"FW_RR_P", b"X" * 16, b"", b"\xff\xfe"])
        int(rng.integers(0, 256)) if not hostile_only else 0  # 0: no custom mode
        out.append(
            stream.encode(
                "PARAM_SET",
                dict(
                    target_system=target,
                    target_component=1,
                    param_id=bytes(name),
                    param_value=f(),
                    param_type=int(rng.integers(0, 12)),
                ),
            )  # fmt: skip
        )
        out.append(
            stream.encode(
                "SET_MODE",
                dict(
                    target_system=target,
                    base_mode=int(rng.integers(0, 256)),
                    custom_mode=int(rng.integers(0, 2**32)),
                ),
            )  # fmt: skip
        )
    return out


def _mutate(frame: bytes, rng: np.random.Generator, corpus: list[bytes]) -> bytes:
    b = bytearray(frame)
    k = rng.integers(0, 6)
    if k == 0:  # bit flips
        for _ in range(int(rng.integers(1, 4))):
            i = int(rng.integers(0, len(b)))
            b[i] ^= 1 << int(rng.integers(0, 8))
    elif k == 1:  # truncation
        b = b[: int(rng.integers(0, len(b)))]
    elif k == 2:  # random bytes, often behind a valid magic byte
        n = int(rng.integers(1, 300))
        b = bytearray(rng.integers(0, 256, n, dtype=np.uint8).tobytes())
        if rng.random() < 0.5:
            b[0] = 0xFD
    elif k == 3:  # a corrupt length field
        if len(b) > 1:
            b[1] = int(rng.integers(0, 256))
    elif k == 4:  # two frames spliced
        other = corpus[int(rng.integers(0, len(corpus)))]
        cut = int(rng.integers(0, len(b)))
        b = b[:cut] + other[int(rng.integers(0, len(other))) :]
    else:  # byte overwrite in the header
        i = int(rng.integers(0, min(10, len(b))))
        b[i] = int(rng.integers(0, 256))
    return bytes(b)


@pytest.fixture()
def vehicle():
    ac = Aircraft("c172x", ORIGIN, (0.0, 0.0, -300.0), 0.0, 30.0)
    stack = FlightStack(ac)
    ep = VehicleEndpoint(stack, 1, home=ORIGIN)
    return stack, ep


def test_endpoint_survives_100k_hostile_frames(vehicle):
    stack, ep = vehicle
    rng = np.random.default_rng(20261213)
    attacker = MavlinkStream(77, 1)
    reference = MavlinkStream(254, 1)
    hostile = _corpus(attacker, rng, target=1, hostile_only=True)  # refused even when intact
    foreign = _corpus(attacker, rng, target=9, hostile_only=False)  # for another system
    corpus = hostile + foreign
    params_before = {p.name: p.value for p in stack.params()}
    mode_before = stack.status().mode
    sent = {"mutated": 0, "foreign": 0}
    t = 0.0
    ep.poll(t)
    for k in range(FRAMES):
        r = rng.random()
        if r < 0.8:
            data = _mutate(corpus[int(rng.integers(0, len(corpus)))], rng, corpus)
            sent["mutated"] += 1
        else:
            data = foreign[int(rng.integers(0, len(foreign)))]
            sent["foreign"] += 1
        ep.receive(data, t)  # must not raise
        if k % 5000 == 0:
            t += 0.05
            assert ep.poll(t) is not None
    assert stack.status().mode is mode_before is FlightMode.HOLD
    assert {p.name: p.value for p in stack.params()} == params_before
    assert stack.status().setpoints_accepted == 0
    assert ep.counters.setpoints_accepted == 0
    assert ep.counters.parse_errors > 0.5 * sent["mutated"]
    # a datagram cut short can swallow the start of the next (the parser is a byte stream, as
    # MAVLink's C parser is); most valid frames for another system still arrive and are ignored
    assert ep.counters.ignored_other_target >= 0.8 * sent["foreign"]
    assert ep.counters.handler_errors == 0

    # Telemetry goes on: a second of polling yields heartbeats and attitude.
    kinds = set()
    for i in range(1, 21):
        for data in ep.poll(t + 0.05 * i):
            for m in reference.parse(data):
                kinds.add(m.get_type())
    assert {"HEARTBEAT", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT"} <= kinds


@pytest.mark.parametrize("bad", HOSTILE)
def test_setpoint_with_non_finite_or_huge_value_is_rejected_and_counted(vehicle, bad):
    stack, ep = vehicle
    s = MavlinkStream(200, 191)
    for field in ("body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust"):
        fields = dict(time_boot_ms=0, target_system=1, target_component=1, type_mask=128,
                      q=[1.0, 0.0, 0.0, 0.0], body_roll_rate=0.1, body_pitch_rate=0.0,
                      body_yaw_rate=0.0, thrust=0.5)  # fmt: skip
        fields[field] = bad
        ep.receive(s.encode("SET_ATTITUDE_TARGET", fields), 0.0)
    assert ep.counters.setpoints_received == 4
    assert ep.counters.setpoints_accepted == 0
    assert stack.status().setpoints_accepted == 0
    rejected = ep.counters.setpoints_nonfinite + ep.counters.setpoints_out_of_range
    assert rejected == 4
    if math.isfinite(bad):
        assert ep.counters.setpoints_out_of_range == 4
    else:
        assert ep.counters.setpoints_nonfinite == 4


def test_bridge_link_survives_100k_hostile_frames():
    rng = np.random.default_rng(7)
    vehicle_end, bridge_end = memory_pair()
    link = VehicleLink(bridge_end, "fuzz", expected_sysid=1)
    # Real telemetry first, from a real endpoint, so the link has a state to protect.
    ac = Aircraft("c172x", ORIGIN, (0.0, 0.0, -300.0), 0.0, 30.0)
    ep = VehicleEndpoint(FlightStack(ac), 1, home=ORIGIN)
    for data in ep.poll(0.0):
        vehicle_end.send(data)
    link.poll(0.0)
    state0 = link.state(0.0, ORIGIN)
    assert state0 is not None
    good = [data for i in range(1, 10) for data in ep.poll(0.05 * i)]
    spoof = MavlinkStream(1, 1)  # claims to be the vehicle
    reference = MavlinkStream(253, 1)

    def f() -> float:
        return float(rng.choice(HOSTILE)) if rng.random() < 0.5 else float(rng.normal(0, 1e3))

    hostile_valid = []
    for _ in range(200):
        hostile_valid.append(spoof.encode("ATTITUDE_QUATERNION", dict(
            time_boot_ms=1, q1=f(), q2=f(), q3=f(), q4=f(), rollspeed=f(), pitchspeed=f(),
            yawspeed=f(), repr_offset_q=[0.0, 0.0, 0.0, 0.0])))  # fmt: skip
        hostile_valid.append(spoof.encode("VFR_HUD", dict(
            airspeed=f(), groundspeed=f(), heading=0, throttle=0, alt=f(), climb=f())))  # fmt: skip
    mutated = 0
    for _ in range(FRAMES):
        data = _mutate(good[int(rng.integers(0, len(good)))], rng, good)
        if list(reference.parse(data)):
            reference._reset_parser()
            continue
        mutated += 1
        vehicle_end.send(data)
        if mutated % 1000 == 0:
            link.poll(0.0)  # must not raise
    link.poll(0.0)
    st = link.state(0.0, ORIGIN)
    assert st is not None
    np.testing.assert_array_equal(st.pos_ned_m, state0.pos_ned_m)
    np.testing.assert_array_equal(st.R_ned_frd, state0.R_ned_frd)
    assert mutated > 0.99 * FRAMES
    # Valid frames with absurd values: decoded or dropped, but never a non-finite state.
    for data in hostile_valid:
        vehicle_end.send(data)
        link.poll(0.0)
        st = link.state(0.0, ORIGIN)
        assert st is None or st.is_finite()
