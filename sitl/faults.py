"""Fault injection for swarm runs: lossy, late and interrupted links, and lost aircraft.

`FaultPlan` says what is injected (from the command line or the scenario file):
- `drop_rate`: each datagram, in either direction, is lost with this probability;
- `latency_ms` and `jitter_ms`: each surviving datagram is delivered latency +- jitter later
  (uniform; datagrams can overtake each other, as on a real radio link);
- `link_outages`: (sysid, t0_s, t1_s): that aircraft's link carries nothing in [t0, t1);
- `kills`: (sysid, t_s): that aircraft is lost at t (its vehicle stops: no telemetry, no control).

`FaultyTransport` wraps one link's transport on the bridge side and applies the plan to both
directions, on a clock it is given (simulated time in lockstep, the bridge's time in real time) and
with its own seeded generator, so lockstep runs with faults stay deterministic.
"""

from __future__ import annotations

import heapq
import re
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from bridge.mavlink import is_set_attitude_target
from bridge.transport import Transport


class FaultSpecError(ValueError):
    """A fault specification that cannot be understood; names the text."""


@dataclass(frozen=True)
class FaultPlan:
    drop_rate: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    link_outages: tuple[tuple[int, float, float], ...] = ()
    kills: tuple[tuple[int, float], ...] = ()

    def __post_init__(self) -> None:
        if not 0.0 <= self.drop_rate < 1.0:
            raise FaultSpecError(f"drop rate must be in [0, 1), got {self.drop_rate}")
        if not (self.latency_ms >= 0.0 and self.jitter_ms >= 0.0):
            raise FaultSpecError(
                f"latency and jitter must be >= 0 ms, got {self.latency_ms}, {self.jitter_ms}"
            )
        if self.jitter_ms > self.latency_ms and self.jitter_ms > 0:
            raise FaultSpecError(
                f"jitter ({self.jitter_ms} ms) larger than the latency ({self.latency_ms} ms) "
                "would deliver datagrams before they were sent"
            )
        for sysid, t0, t1 in self.link_outages:
            if not t1 > t0 >= 0:
                raise FaultSpecError(f"link outage of {sysid}: needs 0 <= T0 < T1, got {t0}-{t1}")

    @property
    def any_link_fault(self) -> bool:
        return bool(self.drop_rate or self.latency_ms or self.jitter_ms or self.link_outages)

    def kill_time(self, sysid: int) -> float | None:
        times = [t for s, t in self.kills if s == sysid]
        return min(times) if times else None

    def in_outage(self, sysid: int, t_s: float) -> bool:
        return any(s == sysid and t0 <= t_s < t1 for s, t0, t1 in self.link_outages)

    def to_dict(self) -> dict:
        return dict(
            drop_rate=self.drop_rate,
            latency_ms=self.latency_ms,
            jitter_ms=self.jitter_ms,
            link_outages=[dict(sysid=s, t0_s=a, t1_s=b) for s, a, b in self.link_outages],
            kills=[dict(sysid=s, t_s=t) for s, t in self.kills],
        )


_NUM = r"[0-9]+(?:\.[0-9]*)?"


def parse_outage(text: str) -> tuple[int, float, float]:
    """'SYSID@T0-T1' (seconds) -> (sysid, t0, t1)."""
    m = re.fullmatch(rf"\s*([0-9]+)@({_NUM})-({_NUM})\s*", text)
    if not m:
        raise FaultSpecError(f"link outage {text!r}: expected SYSID@T0-T1, e.g. 4@30-50")
    return int(m[1]), float(m[2]), float(m[3])


def parse_kill(text: str, what: str = "kill") -> tuple[int, float]:
    """'SYSID@T' (seconds) -> (sysid, t); `what` names it in the error (a "kill" of an aircraft,
    a "bridge kill" of its per-aircraft bridge)."""
    m = re.fullmatch(rf"\s*([0-9]+)@({_NUM})\s*", text)
    if not m:
        raise FaultSpecError(f"{what} {text!r}: expected SYSID@T, e.g. 3@60")
    return int(m[1]), float(m[2])


@dataclass
class FaultCounters:
    dropped_out: int = 0
    dropped_in: int = 0
    setpoints_lost: int = 0
    outage_out: int = 0
    outage_in: int = 0
    delayed: int = 0
    events: list = field(default_factory=list)


class FaultyTransport:
    """A transport that loses, delays and interrupts what crosses it, in both directions."""

    def __init__(
        self,
        inner: Transport,
        plan: FaultPlan,
        sysid: int,
        rng: np.random.Generator,
        clock: Callable[[], float],
    ) -> None:
        self.inner = inner
        self.plan = plan
        self.sysid = sysid
        self.rng = rng
        self.clock = clock
        self.counters = FaultCounters()
        self._out: list[tuple[float, int, bytes]] = []
        self._in: list[tuple[float, int, bytes]] = []
        self._seq = 0

    def _delay_s(self) -> float:
        p = self.plan
        if p.latency_ms <= 0.0:
            return 0.0
        j = self.rng.uniform(-p.jitter_ms, p.jitter_ms) if p.jitter_ms > 0 else 0.0
        return max(0.0, (p.latency_ms + j) / 1000.0)

    def _lost(self, t: float, outgoing: bool, data: bytes) -> bool:
        c = self.counters
        if self.plan.in_outage(self.sysid, t):
            if outgoing:
                c.outage_out += 1
            else:
                c.outage_in += 1
            lost = True
        elif self.plan.drop_rate > 0.0 and self.rng.random() < self.plan.drop_rate:
            if outgoing:
                c.dropped_out += 1
            else:
                c.dropped_in += 1
            lost = True
        else:
            return False
        if outgoing and is_set_attitude_target(data):
            c.setpoints_lost += 1
        return lost

    def _flush_out(self, t: float) -> None:
        while self._out and self._out[0][0] <= t:
            _, _, data = heapq.heappop(self._out)
            self.inner.send(data)

    def send(self, data: bytes) -> None:
        t = self.clock()
        self._flush_out(t)
        if self._lost(t, True, data):
            return
        d = self._delay_s()
        if d <= 0.0:
            self.inner.send(data)
            return
        self.counters.delayed += 1
        self._seq += 1
        heapq.heappush(self._out, (t + d, self._seq, bytes(data)))

    def recv(self) -> list[bytes]:
        t = self.clock()
        self._flush_out(t)
        for data in self.inner.recv():
            if self._lost(t, False, data):
                continue
            self._seq += 1
            heapq.heappush(self._in, (t + self._delay_s(), self._seq, data))
        out = []
        while self._in and self._in[0][0] <= t:
            out.append(heapq.heappop(self._in)[2])
        return out

    def close(self) -> None:
        self.inner.close()
