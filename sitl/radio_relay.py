"""The mesh radio in real time: a relay on loopback UDP between the node processes of a
per-aircraft run, applying the one radio model (sitl/radio.py `Radio`) to their real MAVLink
bytes.

Each node i has a socket of its own on the relay (`ports[i]`, the kernel's choice on 127.0.0.1);
node i's process sends its MESH_MOMENTS frames there (`python -m bridge --node --mesh
udpout:127.0.0.1:PORT`) and receives from that socket what the radio delivers to it. Who sent a
datagram is the socket it arrived on, never what the frame claims; a datagram is one frame, and
goes through `Radio.send` with the run's time and the aircraft's TRUE positions, which the
runner learns by watching the vehicles (their ground-station telemetry), not from the nodes.
`pump(t_s, pos_ned_m)` takes what arrived, sends it through the radio, and sends each receiver
what fell due by t_s.

The time is the run's (the wall clock times the scenario's speedup, as the vehicles' and the
nodes' own), so `mesh_rate_hz`, `mesh_bandwidth_bps` and `mesh_latency_ms` mean the same as in
lockstep: per simulated second. A node's address is the one its first datagram came from;
datagrams from another address to its socket are counted (`foreign`) and dropped.
"""

from __future__ import annotations

import contextlib
import errno
import socket

import numpy as np

from sitl.radio import Radio, RadioConfig

MAX_DATAGRAM_BYTES = 2048
"""A node's datagram is one MESH_MOMENTS frame (150 or 163 bytes); longer ones are cut here
(and then refused by the receivers' parsers)."""
_RCVBUF_BYTES = 1 << 20


class RadioRelay:
    """n loopback sockets, one per node, joined by a `Radio` (module docstring)."""

    def __init__(self, n: int, config: RadioConfig, rng: np.random.Generator) -> None:
        self.radio = Radio(n, config, rng)
        self.n = self.radio.n
        self.socks: list[socket.socket] = []
        self.addresses: list[tuple[str, int] | None] = [None] * self.n
        self.foreign = np.zeros(self.n, dtype=np.int64)
        self.undeliverable = np.zeros(self.n, dtype=np.int64)  # receiver not heard from yet
        try:
            for _ in range(self.n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self.socks.append(s)
                with contextlib.suppress(OSError):
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
                s.bind(("127.0.0.1", 0))
                s.setblocking(False)
        except BaseException:
            self.close()
            raise
        self.ports = [s.getsockname()[1] for s in self.socks]

    def url(self, node: int) -> str:
        """The connection string node `node` sends its frames to."""
        return f"udpout:127.0.0.1:{self.ports[node]}"

    def _read(self, i: int) -> list[bytes]:
        out = []
        s = self.socks[i]
        while True:
            try:
                data, addr = s.recvfrom(MAX_DATAGRAM_BYTES)
            except BlockingIOError:
                return out
            except OSError as exc:  # ICMP port unreachable from a node gone: not ours to raise
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                raise
            if self.addresses[i] is None:
                self.addresses[i] = addr
            elif addr != self.addresses[i]:
                self.foreign[i] += 1
                continue
            out.append(data)

    def pump(self, t_s: float, pos_ned_m: np.ndarray) -> int:
        """Send what every node sent since the last call through the radio at t_s from the TRUE
        positions `pos_ned_m` (n, 3; NaN: not known, out of everyone's range), then deliver what
        fell due. Returns the number of frames delivered."""
        for i in range(self.n):
            for data in self._read(i):
                self.radio.send(t_s, i, data, pos_ned_m)
        delivered = 0
        for j, frames in enumerate(self.radio.deliver(t_s)):
            addr = self.addresses[j]
            if addr is None:
                self.undeliverable[j] += len(frames)
                continue
            for frame in frames:
                try:
                    self.socks[j].sendto(frame, addr)
                    delivered += 1
                except OSError:  # a node that ended: its frames are lost as a radio's would be
                    self.undeliverable[j] += 1
        return delivered

    def node_counters(self, i: int) -> dict:
        """Node i's radio counters (sitl/radio.py COUNTERS) as plain ints."""
        return {k: int(v[i]) for k, v in self.radio.counters.items()}

    def close(self) -> None:
        for s in self.socks:
            s.close()


__all__ = ["MAX_DATAGRAM_BYTES", "RadioRelay"]
