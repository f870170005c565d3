"""The vehicle-side endpoint against a small fake autopilot, and the transports it runs over.

The fake stands in for aircraft/flight_stack.py (a unit test of the code above it); the interop
tests in tests/sitl/test_vehicle.py fly the real JSBSim flight stack.
"""

from __future__ import annotations

import socket
import time

import pytest

from bridge.mavlink import MavlinkStream
from bridge.transport import (
    TransportError,
    memory_pair,
    normalise_url,
    open_transport,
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
