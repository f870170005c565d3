"""Links over real UDP loopback sockets: each datagram parsed on its own (a truncated one does
not hold back the frames after it), and a link bound to the peer it engaged (a local program
that sends to the bridge's port is neither heard nor sent the setpoints)."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from aircraft.fdm import Aircraft
from aircraft.flight_stack import FlightStack
from bridge.endpoint import VehicleEndpoint
from bridge.link import VehicleLink, setpoint_for
from bridge.mavlink import MavlinkStream
from bridge.transport import carries_datagrams, memory_pair, open_transport
from controllers.geodesy import GeodeticOrigin

ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)
# a PX4 fixed-wing in HOLD (AUTO.LOITER)
HEARTBEAT = dict(type=1, autopilot=12, base_mode=0x81, custom_mode=(4 << 16) | (3 << 24),
                 system_status=4, mavlink_version=3)  # fmt: skip


def _udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    return s


def _settle() -> None:
    time.sleep(0.05)  # loopback delivery is immediate; this only yields the CPU


def _quaternion_frame(stream: MavlinkStream) -> bytes:
    return stream.encode(
        "ATTITUDE_QUATERNION",
        dict(time_boot_ms=1, q1=1.0, q2=0.0, q3=0.0, q4=0.0, rollspeed=0.1, pitchspeed=0.2,
             yawspeed=0.3, repr_offset_q=[0.0, 0.0, 0.0, 0.0]),
    )  # fmt: skip


def test_transports_say_whether_they_carry_datagrams():
    a, _ = memory_pair()
    udp, tcp = open_transport("udpin:127.0.0.1:0"), open_transport("tcpin:127.0.0.1:0")
    try:
        assert carries_datagrams(a) and carries_datagrams(udp) and not carries_datagrams(tcp)

        class Wrapper:  # as sitl/faults.py's FaultyTransport wraps one
            def __init__(self, inner):
                self.inner = inner

        assert carries_datagrams(Wrapper(udp)) and not carries_datagrams(Wrapper(tcp))
    finally:
        udp.close()
        tcp.close()


def test_item9_truncated_datagram_does_not_hold_back_the_next_frame_at_the_bridge():
    """A datagram cut short (the first 10 bytes of a 60-byte ATTITUDE_QUATERNION), then a
    whole 21-byte HEARTBEAT in the next datagram: the link takes the HEARTBEAT at once, instead
    of waiting for 30 more bytes to complete a frame that will never come."""
    tr = open_transport("udpin:127.0.0.1:0")
    vehicle = _udp_socket()
    try:
        link = VehicleLink(tr, "udp")
        port = tr.local_address[1]
        tx = MavlinkStream(1, 1)
        cut = _quaternion_frame(tx)[:10]
        hb = tx.encode("HEARTBEAT", HEARTBEAT)
        assert len(hb) < 60 - len(cut)
        vehicle.sendto(cut, ("127.0.0.1", port))
        vehicle.sendto(hb, ("127.0.0.1", port))
        _settle()
        assert link.poll(1.0) == 1
        assert link.sysid == 1 and link.counters.heartbeats_received == 1
        assert link.mode_name != "unknown"
        assert link.stream.parse_errors >= 1  # the cut frame, counted
        # and what follows is whole as well: the next datagrams parse as they come
        vehicle.sendto(_quaternion_frame(tx), ("127.0.0.1", port))
        _settle()
        assert link.poll(1.1) == 1 and link.attitude is not None
    finally:
        tr.close()
        vehicle.close()


def test_item9_truncated_datagram_does_not_hold_back_the_next_frame_at_the_vehicle():
    """The same at a real vehicle endpoint over its UDP connection: a SET_ATTITUDE_TARGET cut
    to 10 bytes, then a 14-byte PARAM_REQUEST_LIST, is answered at once with the parameters."""
    station = _udp_socket()
    tr = open_transport(f"udpout:127.0.0.1:{station.getsockname()[1]}")
    try:
        stack = FlightStack(Aircraft("c172x", ORIGIN, (0.0, 0.0, -300.0), 0.0, 30.0))
        ep = VehicleEndpoint(stack, 1, home=ORIGIN, datagrams=carries_datagrams(tr))
        for frame in ep.poll(0.0):
            tr.send(frame)
        _, vehicle_addr = station.recvfrom(65536)
        gcs = MavlinkStream(255, 190)
        sp = gcs.encode("SET_ATTITUDE_TARGET", dict(
            time_boot_ms=0, target_system=1, target_component=1, type_mask=128,
            q=[1.0, 0.0, 0.0, 0.0], body_roll_rate=0.1, body_pitch_rate=0.0, body_yaw_rate=0.0,
            thrust=0.5))  # fmt: skip
        ask = gcs.encode("PARAM_REQUEST_LIST", dict(target_system=1, target_component=1))
        assert len(ask) < len(sp) - 10
        station.sendto(sp[:10], vehicle_addr)
        station.sendto(ask, vehicle_addr)
        _settle()
        for chunk in tr.recv():
            ep.receive(chunk, 0.01)
        replies = [m for f in ep.poll(0.01) for m in gcs.parse(f)]
        names = [m.param_id for m in replies if m.get_type() == "PARAM_VALUE"]
        assert len(names) == len(stack.params()) and "FW_RR_P" in names
        assert ep.counters.parse_errors >= 1 and ep.counters.setpoints_received == 0
    finally:
        tr.close()
        station.close()


def test_item9_foreign_sender_is_neither_heard_nor_sent_the_setpoints():
    """A real vehicle (JSBSim flight stack, endpoint, its own UDP connection) and a local
    program that sends one byte to the bridge's udpin port first: the link binds to the
    vehicle, sends its setpoints to the vehicle only, and counts and ignores what the other
    program sends afterwards, a HEARTBEAT claiming the vehicle's system id included."""
    tr = open_transport("udpin:127.0.0.1:0")
    port = tr.local_address[1]
    intruder = _udp_socket()
    vt = open_transport(f"udpout:127.0.0.1:{port}")
    try:
        link = VehicleLink(tr, "udp", expected_sysid=1)
        stack = FlightStack(Aircraft("c172x", ORIGIN, (0.0, 0.0, -300.0), 0.0, 30.0))
        ep = VehicleEndpoint(stack, 1, home=ORIGIN, datagrams=carries_datagrams(vt))
        intruder.sendto(b"\x00", ("127.0.0.1", port))  # before the vehicle has spoken
        _settle()
        link.poll(0.0)
        assert tr.peer is None  # one byte is no vehicle

        spoof = MavlinkStream(1, 1)
        sent_after = 0
        t = 0.0
        while t < 2.0:
            t += 1.0 / 120.0
            stack.step()
            for frame in ep.poll(t):
                vt.send(frame)
            if abs(t - 1.0) < 0.5 / 120.0:  # once bound: the intruder tries again, as the vehicle
                intruder.sendto(b"\x00", ("127.0.0.1", port))
                intruder.sendto(
                    spoof.encode("HEARTBEAT", dict(HEARTBEAT, custom_mode=6 << 16)),
                    ("127.0.0.1", port),
                )
                sent_after += 2
                time.sleep(0.01)
            link.poll(t)
            if link.dialect is not None:
                link.send_setpoint(
                    setpoint_for(link.dialect, np.array([0.05, 0.0, 0.0]),
                                 np.array([1.0, 0.0, 0.0, 0.0]), 0.6), t,
                )  # fmt: skip
            for chunk in vt.recv():
                ep.receive(chunk, t)
        time.sleep(0.05)
        for chunk in vt.recv():
            ep.receive(chunk, t)
        assert tr.peer == ("127.0.0.1", vt.local_address[1])
        assert link.counters.setpoints_sent > 100
        assert ep.counters.setpoints_received == link.counters.setpoints_sent
        assert link.counters.foreign_datagrams == sent_after == 2
        assert link.mode_name == "AUTO.LOITER"  # the spoofed OFFBOARD HEARTBEAT was not heard
        intruder.settimeout(0.3)
        with pytest.raises(TimeoutError):
            data = intruder.recv(65536)
            pytest.fail(f"the intruder was sent {len(data)} bytes")
    finally:
        tr.close()
        vt.close()
        intruder.close()


def test_item9_udpin_transport_binds_to_the_first_whole_mavlink_frame():
    """Without a link on top, a udpin connection binds itself: not to a stray byte, but to the
    first address a whole MAVLink frame came from; then it hears and answers that one only."""
    server = open_transport("udpin:127.0.0.1:0")
    addr = ("127.0.0.1", server.local_address[1])
    a, b = _udp_socket(), _udp_socket()
    try:
        b.sendto(b"\x01", addr)
        _settle()
        assert server.recv() == [b"\x01"] and server.peer is None
        server.send(b"to nobody")
        frame = MavlinkStream(3, 1).encode("HEARTBEAT", HEARTBEAT)
        a.sendto(frame, addr)
        b.sendto(frame, addr)
        _settle()
        assert server.recv() == [frame]
        assert server.peer == a.getsockname() and server.foreign_datagrams == 1
        server.send(b"reply")
        assert a.recv(100) == b"reply"
        with pytest.raises(TimeoutError):
            b.recv(100)
        assert server.unsent_no_peer == 1
    finally:
        server.close()
        a.close()
        b.close()
