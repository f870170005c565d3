"""The vehicle endpoint's stream scheduling (DESIGN.md section 7): each link's telemetry streams,
their rates and schedules, the streamed messages REQUEST_MESSAGE asked for on it, and the
HEARTBEAT's schedule, which every link shares.

Link 0 (the offboard link) is always open; any other is opened with `open_link`, with the
rates every link starts with. A rate set on one link changes that link alone (MAVLink's
message-rates guide: "The interval set by this command only applies to the link (connection)
the command was received on"). Which message each stream id is, and what it carries, is
bridge/endpoint.py's; here a stream is a name, a default rate and a schedule. Time is the
caller's t_s.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from controllers.types import FlightMode

HEARTBEAT_HZ = 1.0
_EPS_S = 1e-9


@dataclass(slots=True)
class Stream:
    """One telemetry stream of one link: its name, default rate, interval (None: off) and next
    due time."""

    name: str
    default_hz: float
    interval_s: float | None
    next_due_s: float | None = None  # None: due at the next poll


@dataclass(slots=True)
class LinkTelemetry:
    """The telemetry of one link: its streams (rates and schedules), the time before which none
    of them is due, and the streamed messages REQUEST_MESSAGE asked for on it."""

    streams: dict[int, Stream]
    quiet_until_s: float = -math.inf
    once: list[int] = dataclasses.field(default_factory=list)


class LinkStreams:
    """Every link's streams and the shared HEARTBEAT schedule.

    Args:
        start: the streams every link starts with, by message id (their rates are those of a
            link opened later too; `set_rate` with no link changes them).
    """

    def __init__(self, start: dict[int, Stream]) -> None:
        self._start = start
        self.links: dict[int, LinkTelemetry] = {0: LinkTelemetry(self._fresh_streams())}
        self.others: list[tuple[int, LinkTelemetry]] = []  # the open links but 0, in link order
        self.once_closed: dict[int, list[int]] = {}  # REQUEST_MESSAGE on a link not open
        self._hb_next_s: float | None = None
        self._hb_mode: FlightMode | None = None

    def is_stream(self, mid: int) -> bool:
        """Whether `mid` is one of the streams."""
        return mid in self._start

    def name(self, mid: int) -> str:
        """The message name of stream `mid`."""
        return self._start[mid].name

    def open_link(self, link: int) -> None:
        """Stream on `link` (>= 1) at the rates every link starts with; an open link is kept."""
        if link not in self.links:
            self.links[link] = LinkTelemetry(self._fresh_streams())
            self.others = sorted((k, v) for k, v in self.links.items() if k != 0)

    def _fresh_streams(self) -> dict[int, Stream]:
        return {mid: Stream(s.name, s.default_hz, s.interval_s) for mid, s in self._start.items()}

    def set_rate(self, mid: int, rate_hz: float | None, link: int | None) -> None:
        """Stream `mid` at rate_hz (0 or None: off) on `link` alone, or (None) on every open link
        and on those opened later; due at the next poll."""
        if link is None:
            self._start[mid].interval_s = interval_s(rate_hz)
        for k, ln in self.links.items():
            if link is None or k == link:
                stream = ln.streams[mid]
                stream.interval_s = interval_s(rate_hz)
                stream.next_due_s = None
                ln.quiet_until_s = -math.inf

    def set_interval_us(self, link: int, mid: int | None, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL's param2 for one stream of an open link: -1 stops it, 0 restores
        its default, a positive interval (us) sets it; False (nothing changed) for a link that is
        not open, a stream that is not one, or any other interval."""
        ln = self.links.get(link)
        stream = ln.streams.get(mid) if mid is not None and ln is not None else None
        if stream is None or not math.isfinite(interval_us):
            return False
        if interval_us == -1.0:
            stream.interval_s = None
        elif interval_us == 0.0:
            stream.interval_s = interval_s(stream.default_hz)
        elif interval_us > 0.0:
            stream.interval_s = interval_us * 1e-6
        else:
            return False
        stream.next_due_s = None
        ln.quiet_until_s = -math.inf
        return True

    def request_once(self, link: int, mid: int) -> None:
        """REQUEST_MESSAGE of stream `mid` on `link`: sent once at the next poll, on that link
        only (on a link that is not open too: the answer to what it sent)."""
        if link in self.links:
            self.links[link].once.append(mid)
        else:
            self.once_closed.setdefault(link, []).append(mid)

    def link_rates_hz(self, link: int) -> dict[str, float]:
        """Current telemetry rates of an open link by message name (0 when off)."""
        return {
            s.name: (0.0 if s.interval_s is None else 1.0 / s.interval_s)
            for s in self.links[link].streams.values()
        }

    def due(self, t: float, ln: LinkTelemetry) -> list[int]:
        """The ids due at t on one link: its streams on their schedules (`due_streams`, unless
        the link is quiet), then what REQUEST_MESSAGE asked for on it and is not among them."""
        due = [] if t < ln.quiet_until_s else self.due_streams(t, ln)
        if ln.once:
            due += [mid for mid in ln.once if mid not in due]
            ln.once.clear()
        return due

    def due_streams(self, t: float, ln: LinkTelemetry) -> list[int]:
        """The ids of the streams of `ln` due at t, in stream order, each moved on to its next
        due time; sets the link's `quiet_until_s` to just before the earliest next due time of a
        running stream (+inf when none runs), before which no poll needs to look."""
        due = []
        quiet = None  # (as min() over the running streams: the first, then any smaller one)
        for mid, s in ln.streams.items():
            interval = s.interval_s
            if interval is None:
                continue
            nxt = s.next_due_s
            if nxt is None or not t < nxt - _EPS_S:
                nxt = s.next_due_s = _next_due(nxt, t, interval)
                due.append(mid)
            if interval:
                nxt -= _EPS_S
                if quiet is None or nxt < quiet:
                    quiet = nxt
        ln.quiet_until_s = math.inf if quiet is None else quiet
        return due

    def heartbeat_now(self) -> None:
        """The HEARTBEAT is due at the next poll (REQUEST_MESSAGE of it), on every link."""
        self._hb_next_s = None

    def due_heartbeat(self, t: float, mode: FlightMode) -> bool:
        """Whether the HEARTBEAT is due at t (at HEARTBEAT_HZ, and at once when the mode
        changed), moving its schedule on if so."""
        if mode is not self._hb_mode:
            self._hb_next_s = None  # announce a mode change at once
        if self._hb_next_s is not None and t < self._hb_next_s - _EPS_S:
            return False
        self._hb_mode = mode
        self._hb_next_s = _next_due(self._hb_next_s, t, 1.0 / HEARTBEAT_HZ)
        return True


def interval_s(rate_hz: float | None) -> float | None:
    """The interval of a rate (None: off, for 0 or None)."""
    return None if not rate_hz else 1.0 / float(rate_hz)


def _next_due(prev_due: float | None, t: float, interval: float) -> float:
    """Keep the schedule's phase (prev + interval) unless it fell behind t."""
    nxt = (t if prev_due is None else prev_due) + interval
    return nxt if nxt > t + _EPS_S else t + interval
