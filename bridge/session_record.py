"""What one run of `python -m bridge` did, and its summary: `SessionRecord`.

bridge/session.py's `BridgeSession` notes into its record as it runs (the start, each tick's swarm
status and centroid, each engagement, pilot takeover and release, the stall reference flown);
`summary` turns the record and the links' own counters into the run's JSON-ready summary
(bridge/cli.py writes it to --summary), `released_note` into the tail of an error's message.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from bridge.errors import EXIT_FAILED, EXIT_OK, BridgeError

if TYPE_CHECKING:
    from bridge.config import BridgeConfig
    from bridge.link import VehicleLink
    from bridge.outer_loop import SwarmBridge, Tick


def _key(link: VehicleLink) -> str:
    """A summary key: the system id, or the connection string of a vehicle never heard."""
    return link.name if link.sysid is None else str(link.sysid)


def _listed(v: np.ndarray | None) -> list[float] | None:
    return None if v is None else [float(x) for x in v]


def _setpoint_rate_hz(link: VehicleLink) -> float | None:
    c = link.counters
    if c.setpoints_sent < 2 or c.last_setpoint_t_s <= c.first_setpoint_t_s:
        return None
    return (c.setpoints_sent - 1) / (c.last_setpoint_t_s - c.first_setpoint_t_s)


@dataclasses.dataclass
class SessionRecord:
    """What a session noted as it ran; times in s on the session's clock.

    Attributes:
        config: what was run.
        t_start_s: when the flight started (None: it never did).
        flight_s: how long it flew.
        engaged_at: system id (str) -> s after the start it was first engaged.
        released: system ids whose release was confirmed.
        release_errors: one line per vehicle whose release failed or was not confirmed.
        taken_over: system id -> s after the start a pilot took it over.
        stall_ref_airspeed_mps: the stall envelope's reference airspeed flown (None: none).
        status_counts: the swarm status of every tick, counted by its value.
        centroid_start, centroid_end: the first and last centroid (NED, m) of a tick on which
            every vehicle's state was known.
    """

    config: BridgeConfig
    t_start_s: float | None = None
    flight_s: float = 0.0
    engaged_at: dict[str, float] = dataclasses.field(default_factory=dict)
    released: list[int] = dataclasses.field(default_factory=list)
    release_errors: list[str] = dataclasses.field(default_factory=list)
    taken_over: dict[int, float] = dataclasses.field(default_factory=dict)
    stall_ref_airspeed_mps: float | None = None
    status_counts: Counter = dataclasses.field(default_factory=Counter)
    centroid_start: np.ndarray | None = None
    centroid_end: np.ndarray | None = None

    def tick(self, tick: Tick) -> None:
        """Count a tick's swarm status; its centroid when every vehicle's state is known."""
        self.status_counts[tick.output.status.value] += 1
        if any(st is None for st in tick.states):
            return
        c = np.mean([st.pos_ned_m for st in tick.states], axis=0)
        if self.centroid_start is None:
            self.centroid_start = c
        self.centroid_end = c

    def dist(self, c: np.ndarray | None) -> float | None:
        """The distance of a centroid from the source, m (None: no centroid, or no source)."""
        src = self.config.source
        return None if c is None or src is None else float(np.linalg.norm(c - src))

    def summary(
        self, links: Sequence[VehicleLink], bridge: SwarmBridge | None, error: BridgeError | None
    ) -> dict:
        """What the run did (vehicles, engagements, setpoints, centroid, modes, errors), as a
        JSON-ready dict; `exit_code` the error's (EXIT_*), 1 after an unconfirmed release, else
        0."""
        cfg = self.config
        t0 = self.t_start_s if self.t_start_s is not None else 0.0
        o = bridge.origin if bridge is not None else cfg.origin
        flown = None if bridge is None else bridge.coordinator.config
        if error is not None:
            exit_code = error.exit_code
        else:
            exit_code = EXIT_FAILED if self.release_errors else EXIT_OK
        return {
            "vehicles": [lk.sysid for lk in links],
            "connections": {_key(lk): lk.name for lk in links},
            "dialects": {
                _key(lk): (lk.dialect.personality.value if lk.dialect else None) for lk in links
            },
            "engage": cfg.engage,
            "allow_too_few": cfg.allow_too_few,
            "engaged": sorted(int(k) for k in self.engaged_at),
            "engage_time_s": dict(self.engaged_at),
            "duration_s": self.flight_s,
            "setpoints_sent": {_key(lk): lk.counters.setpoints_sent for lk in links},
            "setpoint_rate_hz": {_key(lk): _setpoint_rate_hz(lk) for lk in links},
            "max_setpoint_gap_s": {_key(lk): lk.counters.max_setpoint_gap_s for lk in links},
            "dist_centroid_start_m": self.dist(self.centroid_start),
            "dist_centroid_end_m": self.dist(self.centroid_end),
            "centroid_start_ned_m": _listed(self.centroid_start),
            "centroid_end_ned_m": _listed(self.centroid_end),
            "failsafes": {_key(lk): lk.counters.failsafes for lk in links},
            "released": sorted(self.released),
            "taken_over_by_pilot": {str(k): round(v, 3) for k, v in self.taken_over.items()},
            "final_modes": {_key(lk): lk.mode_name for lk in links},
            "restarts": {
                _key(lk): [
                    dict(
                        t_s=round(r.t_s - t0, 3),
                        new_address=f"{r.new_address[0]}:{r.new_address[1]}",
                        silent_s=round(r.silent_s, 3),
                        engaged_again=r.engaged_again,
                    )
                    for r in lk.restarts
                ]
                for lk in links
                if lk.restarts
            },
            "foreign_datagrams": {_key(lk): lk.counters.foreign_datagrams for lk in links},
            "forged_datagrams": {_key(lk): lk.counters.forged_datagrams for lk in links},
            "mode_changes": {
                _key(lk): [[round(t - t0, 3), name] for t, name in lk.counters.mode_changes]
                for lk in links
            },
            "origin": None if o is None else [o.lat_deg, o.lon_deg, o.alt_m],
            "field": cfg.field,
            "source_ned_m": None if cfg.source_ned_m is None else list(cfg.source_ned_m),
            "airframe": cfg.airframe_name,
            "airspeed_mps": cfg.commanded_airspeed_mps,
            "bank_max_deg": None if flown is None else math.degrees(flown.limits.phi_max_rad),
            "v_min_mps": None if flown is None else flown.v_min_mps,
            "stall_ref_airspeed_mps": self.stall_ref_airspeed_mps,
            "min_height_m": cfg.min_height_m,
            "setpoint_hz": cfg.setpoint_hz,
            "ticks": 0 if bridge is None else bridge.ticks,
            "swarm_status": dict(self.status_counts),
            "error": None if error is None else str(error),
            "release_errors": list(self.release_errors),
            "exit_code": exit_code,
        }

    def released_note(self) -> str | None:
        """What the release did, for the message of an error: released ids and release errors;
        "no vehicle was engaged" when engaging was asked for and none was, None when only
        watching (nothing was to be engaged)."""
        parts = []
        if self.released:
            parts.append("released system(s) " + ", ".join(map(str, self.released)))
        parts += self.release_errors
        if parts:
            return "; ".join(parts)
        return "no vehicle was engaged" if self.config.engage else None
