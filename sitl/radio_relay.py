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
lockstep: per simulated second. A frame is sent through the radio at the time it reached the
relay's socket, the kernel's receive timestamp (Linux SO_TIMESTAMPNS) on the run's clock once the
runner has set it (`set_clock`), not at the time the relay got round to reading it: a relay
polled every few milliseconds, later on a loaded machine, would otherwise see a node's frames
closer together than the node sent them, and its caps would drop frames the node's own pacer
had spaced to fit them (measured: about 7 % of every node's frames at `--speedup 2`). Frames
read in one `pump` go through the radio in the order they arrived, across the nodes; a
timestamp before the radio's last time (a frame that arrived while the previous pump ran) is
taken at that time. Where the kernel gives no timestamp, the pump's time stands.

A node's address is the one its first datagram came from; datagrams from another address to
its socket are counted (`foreign`) and dropped.
"""

from __future__ import annotations

import contextlib
import errno
import math
import socket
import struct
import sys

import numpy as np

from sitl.radio import Radio, RadioConfig

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
"""The socket option that has the kernel stamp each datagram's arrival (CLOCK_REALTIME, ns;
Linux's asm-generic/socket.h value where Python does not name it); its control message has the
same number (SCM_TIMESTAMPNS)."""
_TIMESPEC = struct.Struct("@qq")  # struct timespec: tv_sec, tv_nsec (64-bit Linux)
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
        self._epoch_unix_s: float | None = None
        self._speedup = 1.0
        self.stamped = 0  # frames sent through the radio at their kernel timestamp
        self._stamps = False
        try:
            for _ in range(self.n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self.socks.append(s)
                with contextlib.suppress(OSError):
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
                s.bind(("127.0.0.1", 0))
                s.setblocking(False)
            if SO_TIMESTAMPNS is not None:
                with contextlib.suppress(OSError):
                    for s in self.socks:
                        s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                    self._stamps = True
        except BaseException:
            self.close()
            raise
        self.ports = [s.getsockname()[1] for s in self.socks]

    def url(self, node: int) -> str:
        """The connection string node `node` sends its frames to."""
        return f"udpout:127.0.0.1:{self.ports[node]}"

    def set_clock(self, epoch_unix_s: float, speedup: float) -> None:
        """The run's clock, t = (unix time - epoch_unix_s) x speedup, on which the kernel's
        receive timestamps are read (module docstring); until it is set, frames go through the
        radio at the pump's time."""
        self._epoch_unix_s, self._speedup = float(epoch_unix_s), float(speedup)

    def _stamp(self, ancdata) -> float | None:
        """The run's time of a datagram's kernel timestamp, or None without one."""
        if self._epoch_unix_s is None:
            return None
        for level, kind, data in ancdata:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= 16:
                sec, nsec = _TIMESPEC.unpack_from(data)
                return (sec - self._epoch_unix_s + nsec * 1e-9) * self._speedup
        return None

    def _read(self, i: int) -> list[tuple[float | None, bytes]]:
        out = []
        s = self.socks[i]
        anc = socket.CMSG_SPACE(_TIMESPEC.size) if self._stamps else 0
        while True:
            try:
                data, ancdata, _, addr = s.recvmsg(MAX_DATAGRAM_BYTES, anc)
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
            out.append((self._stamp(ancdata), data))

    def pump(self, t_s: float, pos_ned_m: np.ndarray) -> int:
        """Send what every node sent since the last call through the radio, each frame at its
        arrival (module docstring; at most t_s), from the TRUE positions `pos_ned_m` at t_s (n,
        3; NaN: not known, out of everyone's range), then deliver what fell due by t_s. Returns
        the number of frames delivered."""
        t_s = float(t_s)
        arrived = []
        for i in range(self.n):
            for stamp, data in self._read(i):
                if stamp is None or not math.isfinite(stamp):
                    stamp = t_s
                else:
                    self.stamped += 1
                arrived.append((min(stamp, t_s), i, data))
        arrived.sort(key=lambda e: (e[0], e[1]))
        for stamp, i, data in arrived:
            self.radio.send(max(stamp, self.radio.t_s), i, data, pos_ned_m)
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
