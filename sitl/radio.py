"""The radio between the swarm's nodes, applied to their real MAVLink frames as bytes.

One model for both runners (DESIGN.md section 9): a lockstep runner calls `send` and `deliver`
with simulated time, in-process and deterministic for its `numpy.random.Generator`; a real-time
relay between the node processes (UDP on loopback) calls the same two with the wall clock's time
as datagrams come in and go out. Nothing here reads a clock or draws from a global random state.

What a frame sent by node i at t goes through, in this order:

1. The sender's radio: at most `mesh_rate_hz` frames and `mesh_bandwidth_bps` BYTES in any 1 s
   window (t - 1, t] (a sliding window: a byte spent comes back exactly 1 s later, so the
   measured maxima below can never exceed the caps, where a token bucket of capacity C would
   let C more through in a window). A frame that does not fit is dropped, not queued: a
   consensus state is superseded by the next exchange's, and a queued one would arrive after its
   exchange's slot, where the consensus ignores it anyway (controllers/dynamic_consensus.py).
2. Each other node j: one uniform draw per (frame, j), in node order, whatever the range (so the
   random stream, and a run, do not depend on where the aircraft are); j receives the frame when
   the two aircraft's TRUE positions at the send (given by the runner, not read from the frame)
   are within `comm_range_m`, and the draw is at least `mesh_drop_rate`. The loss is per
   direction, as a broadcast radio's: the consensus drops a link lost one way on both sides.
3. Delivery `mesh_latency_ms` after the send: `deliver(t)` returns, per receiver, the frames due
   by t in the order they fell due (ties by send order). The consensus takes a message of
   exchange k - 1 at its exchange k only, so a latency of a whole exchange period (100 ms at
   10 Hz) or more loses every message.

Counters per node (`counters`, and `summary` for a run's summary.json): frames and bytes sent
and received, frames dropped by the caps, lost to range or to the draw, and the maxima of frames
and bytes per second over 1 s windows, sent (`tx_msgs_per_s_max`, `tx_bytes_per_s_max`) and
received.
"""

from __future__ import annotations

import heapq
from collections import deque
from dataclasses import dataclass

import numpy as np

from controllers import checks

WINDOW_S = 1.0
_EPS_S = 1e-9
"""Times within this of a window's open end are outside it (sends every 0.1 s in float)."""

COUNTERS = (
    "tx_msgs",
    "tx_bytes",
    "rx_msgs",
    "rx_bytes",
    "dropped_rate",
    "dropped_bandwidth",
    "lost_range",
    "lost_drop",
    "tx_msgs_per_s_max",
    "tx_bytes_per_s_max",
    "rx_msgs_per_s_max",
    "rx_bytes_per_s_max",
)


@dataclass(frozen=True)
class RadioConfig:
    """The radio's values, with their scenario keys' names and units."""

    comm_range_m: float = 5000.0
    mesh_drop_rate: float = 0.0
    mesh_latency_ms: float = 20.0
    mesh_bandwidth_bps: float = 1500.0  # bytes per second per node
    mesh_rate_hz: float = 10.0

    def __post_init__(self) -> None:
        problems = {
            "comm_range_m": checks.positive(self.comm_range_m),
            "mesh_drop_rate": checks.in_interval(self.mesh_drop_rate, 0.0, 1.0)
            or (None if self.mesh_drop_rate < 1.0 else "must be in [0, 1), got 1"),
            "mesh_latency_ms": checks.in_interval(self.mesh_latency_ms, 0.0, 60_000.0, "ms"),
            "mesh_bandwidth_bps": checks.positive(self.mesh_bandwidth_bps),
            "mesh_rate_hz": checks.positive(self.mesh_rate_hz),
        }
        for key, problem in problems.items():
            if problem is not None:
                raise ValueError(f"{key} {problem}")


class _Window:
    """Events (t, size) in the last WINDOW_S: their count and total size."""

    def __init__(self) -> None:
        self.events: deque[tuple[float, int]] = deque()
        self.size = 0

    def advance(self, t_s: float) -> None:
        while self.events and self.events[0][0] <= t_s - WINDOW_S + _EPS_S:
            self.size -= self.events.popleft()[1]

    def add(self, t_s: float, size: int) -> None:
        self.events.append((t_s, size))
        self.size += size


class Radio:
    """The mesh radio of n nodes (module docstring). `send(t_s, node, frame, pos_ned_m)` -> True
    when the sender's caps let the frame go; `deliver(t_s)` -> n lists of frames received."""

    def __init__(self, n: int, config: RadioConfig, rng: np.random.Generator) -> None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n must be an integer >= 1, got {n!r}")
        self.n = int(n)
        self.config = config
        self.rng = rng
        self.latency_s = config.mesh_latency_ms / 1000.0
        self.counters = {name: np.zeros(self.n, dtype=np.int64) for name in COUNTERS}
        self._tx = [_Window() for _ in range(self.n)]
        self._rx = [_Window() for _ in range(self.n)]
        self._queue: list[tuple[float, int, int, bytes]] = []  # (due, order, receiver, frame)
        self._order = 0
        self._t_s = -np.inf

    @property
    def t_s(self) -> float:
        """The latest time the radio was called with (-inf before the first call)."""
        return self._t_s

    def _clock(self, t_s: float) -> float:
        t_s = float(t_s)
        if not np.isfinite(t_s) or t_s < self._t_s:
            raise ValueError(f"time must be finite and not go back, got {t_s} after {self._t_s}")
        self._t_s = t_s
        return t_s

    def send(self, t_s: float, node: int, frame: bytes, pos_ned_m: np.ndarray) -> bool:
        t_s = self._clock(t_s)
        if isinstance(node, bool) or not isinstance(node, (int, np.integer)):
            raise ValueError(f"node must be an integer in 0..{self.n - 1}, got {node!r}")
        if not 0 <= node < self.n:
            raise ValueError(f"node must be in 0..{self.n - 1}, got {node}")
        pos = np.asarray(pos_ned_m, dtype=float)
        if pos.shape != (self.n, 3):
            raise ValueError(f"pos_ned_m must be ({self.n}, 3), got {pos.shape}")
        frame = bytes(frame)
        c = self.counters
        win = self._tx[node]
        win.advance(t_s)
        if len(win.events) + 1 > self.config.mesh_rate_hz:
            c["dropped_rate"][node] += 1
            return False
        if win.size + len(frame) > self.config.mesh_bandwidth_bps:
            c["dropped_bandwidth"][node] += 1
            return False
        win.add(t_s, len(frame))
        c["tx_msgs"][node] += 1
        c["tx_bytes"][node] += len(frame)
        c["tx_msgs_per_s_max"][node] = max(c["tx_msgs_per_s_max"][node], len(win.events))
        c["tx_bytes_per_s_max"][node] = max(c["tx_bytes_per_s_max"][node], win.size)
        u = self.rng.random(self.n)
        dist = np.linalg.norm(pos - pos[node], axis=1)
        in_range = np.nan_to_num(dist, nan=np.inf) <= self.config.comm_range_m
        for j in range(self.n):
            if j == node:
                continue
            if not in_range[j]:
                c["lost_range"][node] += 1
            elif u[j] < self.config.mesh_drop_rate:
                c["lost_drop"][node] += 1
            else:
                heapq.heappush(self._queue, (t_s + self.latency_s, self._order, j, frame))
                self._order += 1
        return True

    def deliver(self, t_s: float) -> list[list[bytes]]:
        t_s = self._clock(t_s)
        out: list[list[bytes]] = [[] for _ in range(self.n)]
        c = self.counters
        while self._queue and self._queue[0][0] <= t_s + _EPS_S:
            due, _, j, frame = heapq.heappop(self._queue)
            out[j].append(frame)
            win = self._rx[j]
            win.advance(due)
            win.add(due, len(frame))
            c["rx_msgs"][j] += 1
            c["rx_bytes"][j] += len(frame)
            c["rx_msgs_per_s_max"][j] = max(c["rx_msgs_per_s_max"][j], len(win.events))
            c["rx_bytes_per_s_max"][j] = max(c["rx_bytes_per_s_max"][j], win.size)
        return out

    @property
    def in_flight(self) -> int:
        """Frames sent and not yet delivered."""
        return len(self._queue)

    def summary(self) -> dict:
        """The run's figures: the largest per-node maxima and the totals."""
        c = self.counters
        return {
            "mesh_msgs_per_s_max": int(c["tx_msgs_per_s_max"].max()),
            "mesh_tx_bytes_per_s_max": int(c["tx_bytes_per_s_max"].max()),
            "mesh_rx_bytes_per_s_max": int(c["rx_bytes_per_s_max"].max()),
            "mesh_tx_msgs": int(c["tx_msgs"].sum()),
            "mesh_rx_msgs": int(c["rx_msgs"].sum()),
            "mesh_dropped_by_caps": int(c["dropped_rate"].sum() + c["dropped_bandwidth"].sum()),
        }


__all__ = ["COUNTERS", "Radio", "RadioConfig", "WINDOW_S"]
