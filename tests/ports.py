"""Loopback UDP ports for the tests that need one nobody holds."""

from __future__ import annotations

import socket


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago (the kernel's choice: bound to 0)."""
    return free_udp_ports(1)[0]


def free_udp_ports(k: int) -> list[int]:
    """k distinct free UDP ports (all held until all are chosen, so none is given twice)."""
    held = []
    try:
        for _ in range(k):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            held.append(s)
        return [s.getsockname()[1] for s in held]
    finally:
        for s in held:
            s.close()
