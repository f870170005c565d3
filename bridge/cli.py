"""`python -m bridge`: watch, or fly, PX4 / ArduPilot fixed-wings toward a 3D source.

    python -m bridge --connect URL [--connect URL ...] [--dialect px4|ardupilot]
        [--origin LAT,LON,ALT] [--field gaussian|mavlink] [--source-ned N,E,D]
        [--field-scale-m S[,S,S]] [--airspeed-mps V] [--bank-max-deg B] [--setpoint-hz F]
        [--engage] [--duration-s S] [--wait-s W] [--summary OUT.json] [--quiet]

One link per connection string (pymavlink's: `udpin:127.0.0.1:14540` is where PX4 SITL instance 0
sends). It waits (at most `--wait-s`) for every vehicle's HEARTBEAT and telemetry, takes the local
NED origin from `--origin` or the first vehicle's HOME_POSITION, and runs the outer loop
(bridge/outer_loop.py) paced to the wall clock for `--duration-s` (default: until SIGINT or
SIGTERM). The field is virtual (`gaussian`: centred at `--source-ned`, metres NED from the origin,
down negative above it) or measured (`mavlink`: each vehicle's NAMED_VALUE_FLOAT "sigma").

Without `--engage` it only watches: about once a second it prints what it would command each
vehicle (body rates, thrust, bank; roll and pitch for ArduPilot) and sends no setpoint and no mode
change, the safe default next to a real aircraft (it does send its own HEARTBEAT, asks for its
telemetry rates with SET_MESSAGE_INTERVAL, and for HOME_POSITION when it needs the origin).
With `--engage` it engages every vehicle (PX4: setpoints for more than 1 s, then DO_SET_MODE
OFFBOARD, confirmed by the ACK and the HEARTBEAT; ArduPilot: GUIDED and attitude targets) and on
every way out (end of the duration, SIGINT, SIGTERM, an error) releases every vehicle it engaged
(PX4 to Hold, ArduPilot to LOITER) and confirms it from the COMMAND_ACK and the HEARTBEAT.
Any vehicle whose link fails (a refused mode change, a vehicle that took control back, a setpoint
stream that cannot start) ends the run: the whole swarm is released.

Exit status: 0 after a clean run; 1 when a release could not be confirmed; 2 for bad input, a
connection that cannot be opened, a vehicle that does not answer or a refused mode change (one
message naming the vehicle's connection string and system id, no traceback).

`main(argv)` parses into a `BridgeConfig` and calls `run(config)`, which returns the summary (also
written to `--summary`). This module is the only one in bridge/ that reads the wall clock: it is
the edge that owns the clock and passes it to the outer loop as t_s.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TextIO

import numpy as np

from bridge import dialects
from bridge.link import BRIDGE_COMPID, BRIDGE_SYSID, EngageState, LinkTiming, VehicleLink
from bridge.mavlink import MavlinkStream
from bridge.outer_loop import BridgeTiming, SwarmBridge, Tick
from bridge.signing import SigningKeyError, load_signing_key, signing_timestamp
from bridge.transport import Transport, TransportError, normalise_url, open_transport
from controllers import fixed_wing as fw
from controllers.coordinator import Coordinator, CoordinatorConfig
from controllers.fields import GaussianField
from controllers.geodesy import GeodeticOrigin
from controllers.types import DEFAULT_AIRSPEED_MPS, Personality

log = logging.getLogger(__name__)

DIALECTS = tuple(p.value for p in Personality)
"""The names --dialect takes ('px4', 'ardupilot')."""
FIELDS = ("gaussian", "mavlink")
FIELD_MODE = {"gaussian": "virtual", "mavlink": "measured"}
MIN_SETPOINT_HZ = 20.0
MAX_SETPOINT_HZ = 100.0
MIN_SWARM = 4
"""Fewer aircraft cannot span 3D: the coordinator then only holds their course."""
RELEASE_MARGIN_S = 1.0
_MAX_SLEEP_S = 0.01
_MIN_SLEEP_S = 0.001


class BridgeConfigError(ValueError):
    """A command line that cannot run; the message names the option and the value."""


class BridgeError(RuntimeError):
    """A vehicle that cannot be opened, does not answer, or refuses; names it (connection string
    and system id) and what went wrong. `summary` holds the run's summary once it is known."""

    def __init__(self, message: str, url: str | None = None, sysid: int | None = None) -> None:
        super().__init__(message)
        self.url = url
        self.sysid = sysid
        self.summary: dict | None = None


@dataclass(frozen=True, slots=True)
class BridgeConfig:
    """Everything `python -m bridge` takes. Degrees only here, at the edge."""

    connect: tuple[str, ...]
    dialect: str | None = None  # None: each vehicle's HEARTBEAT decides
    origin: GeodeticOrigin | None = None  # None: the first vehicle's HOME_POSITION
    field: str = "gaussian"
    source_ned_m: tuple[float, float, float] | None = None
    field_scale_m: tuple[float, float, float] = (1000.0, 1000.0, 1000.0)
    airspeed_mps: float = DEFAULT_AIRSPEED_MPS
    bank_max_deg: float = 40.0
    min_height_m: float | None = None  # below it (above the origin) an aircraft climbs back
    stall_ref_airspeed_mps: float | None = None  # n <= n_max (V / this)^2; None: no envelope
    setpoint_hz: float = 24.0
    engage: bool = False
    duration_s: float | None = None  # None: until SIGINT / SIGTERM
    wait_s: float = 10.0
    summary: Path | None = None
    print_every_s: float = 1.0
    signing_key: bytes | None = None  # 32 bytes: sign everything, accept only signed input

    def validate(self) -> None:
        """BridgeConfigError naming the first bad option; no sockets."""
        if not self.connect:
            raise BridgeConfigError("give at least one --connect URL")
        seen: dict[str, str] = {}
        for url in self.connect:
            try:
                _, norm = normalise_url(url)
            except TransportError as exc:
                raise BridgeConfigError(f"--connect: {exc}") from None
            if norm in seen:
                raise BridgeConfigError(
                    f"--connect {url!r} given twice (as {seen[norm]!r}): one link per vehicle"
                )
            seen[norm] = url
        if self.dialect is not None and self.dialect not in DIALECTS:
            raise BridgeConfigError(
                f"--dialect must be {' or '.join(DIALECTS)}, got {self.dialect!r}"
            )
        if self.field not in FIELDS:
            raise BridgeConfigError(f"--field must be gaussian or mavlink, got {self.field!r}")
        if self.field == "gaussian" and self.source_ned_m is None:
            raise BridgeConfigError(
                "--field gaussian needs --source-ned N,E,D (metres from the origin, down "
                "negative above it)"
            )
        if self.source_ned_m is not None and not all(map(math.isfinite, self.source_ned_m)):
            raise BridgeConfigError(f"--source-ned must be finite, got {self.source_ned_m}")
        if not all(math.isfinite(s) and s > 0.0 for s in self.field_scale_m):
            raise BridgeConfigError(f"--field-scale-m must be positive, got {self.field_scale_m}")
        if not (math.isfinite(self.airspeed_mps) and self.airspeed_mps > 0.0):
            raise BridgeConfigError(f"--airspeed-mps must be positive, got {self.airspeed_mps:g}")
        if self.min_height_m is not None and not (
            math.isfinite(self.min_height_m) and self.min_height_m >= 0.0
        ):
            raise BridgeConfigError(f"--min-height-m must be >= 0, got {self.min_height_m:g}")
        if self.stall_ref_airspeed_mps is not None and not (
            math.isfinite(self.stall_ref_airspeed_mps) and self.stall_ref_airspeed_mps > 0.0
        ):
            raise BridgeConfigError(
                f"--stall-ref-airspeed-mps must be positive, got {self.stall_ref_airspeed_mps:g}"
            )
        if not (math.isfinite(self.bank_max_deg) and 5.0 <= self.bank_max_deg <= 60.0):
            raise BridgeConfigError(
                f"--bank-max-deg must be in [5, 60] deg, got {self.bank_max_deg:g}"
            )
        if not (
            math.isfinite(self.setpoint_hz)
            and MIN_SETPOINT_HZ <= self.setpoint_hz <= MAX_SETPOINT_HZ
        ):
            raise BridgeConfigError(
                f"--setpoint-hz must be in [{MIN_SETPOINT_HZ:g}, {MAX_SETPOINT_HZ:g}] Hz, "
                f"got {self.setpoint_hz:g}"
            )
        if self.duration_s is not None and not (
            math.isfinite(self.duration_s) and self.duration_s > 0.0
        ):
            raise BridgeConfigError(f"--duration-s must be positive, got {self.duration_s:g}")
        if not (math.isfinite(self.wait_s) and self.wait_s > 0.0):
            raise BridgeConfigError(f"--wait-s must be positive, got {self.wait_s:g}")
        try:
            self.coordinator_config()
        except ValueError as exc:
            raise BridgeConfigError(str(exc)) from None

    @property
    def forced_dialect(self) -> dialects.Dialect | None:
        return None if self.dialect is None else dialects.dialect_for(self.dialect)

    @property
    def source(self) -> np.ndarray | None:
        return None if self.source_ned_m is None else np.asarray(self.source_ned_m, dtype=float)

    def coordinator_config(self) -> CoordinatorConfig:
        limits = replace(
            fw.FixedWingLimits(),
            phi_max_rad=math.radians(self.bank_max_deg),
            n_ref_airspeed_mps=self.stall_ref_airspeed_mps,
        )
        field = None
        if self.field == "gaussian":
            field = GaussianField(tuple(self.source_ned_m), tuple(self.field_scale_m))
        return CoordinatorConfig(
            n_aircraft=len(self.connect),
            airspeed_cmd_mps=self.airspeed_mps,
            field_mode=FIELD_MODE[self.field],
            field=field,
            limits=limits,
            min_height_m=self.min_height_m,
        )


# ------------------------------------------------------------------------------------ the run


def _who(link: VehicleLink) -> str:
    return link.name if link.sysid is None else f"{link.name} (system {link.sysid})"


def _key(link: VehicleLink) -> str:
    """A summary key: the system id, or the connection string of a vehicle never heard."""
    return link.name if link.sysid is None else str(link.sysid)


class _Run:
    """One run of the bridge: links, the outer loop, the clock, what is printed and summarised."""

    def __init__(
        self,
        config: BridgeConfig,
        out: TextIO | None,
        clock: Callable[[], float],
        sleep: Callable[[float], None],
        open_fn: Callable[[str], Transport],
    ) -> None:
        self.config = config
        self.out = out
        self._clock, self._sleep, self._open = clock, sleep, open_fn
        self._t0 = clock()
        self.links: list[VehicleLink] = []
        self.bridge: SwarmBridge | None = None
        self.t_start_s: float | None = None
        self.flight_s = 0.0
        self.engaged_at: dict[str, float] = {}
        self.released: list[int] = []
        self.release_errors: list[str] = []
        self.centroid_start: np.ndarray | None = None
        self.centroid_end: np.ndarray | None = None
        self.status_counts: Counter = Counter()
        self._ever_engaged: set[int] = set()

    # --- helpers --------------------------------------------------------------------------------

    def now(self) -> float:
        return self._clock() - self._t0

    def say(self, text: str) -> None:
        if self.out is None:
            return
        try:
            print(text, file=self.out, flush=True)
        except OSError as exc:  # a closed pipe must not end a flight: stop printing instead
            log.warning("output closed (%s): printing stopped", exc)
            self.out = None

    def _pause(self, until_t_s: float) -> None:
        self._sleep(min(max(until_t_s - self.now(), _MIN_SLEEP_S), _MAX_SLEEP_S))

    # --- phases ---------------------------------------------------------------------------------

    def open(self) -> None:
        cfg = self.config
        for url in cfg.connect:
            try:
                transport = self._open(url)
            except TransportError as exc:
                raise BridgeError(str(exc), url=url) from None
            stream = MavlinkStream(BRIDGE_SYSID, BRIDGE_COMPID)
            if cfg.signing_key is not None:
                stream.enable_signing(cfg.signing_key, signing_timestamp(time.time()))
            self.links.append(
                VehicleLink(
                    transport, url, stream=stream, dialect=cfg.forced_dialect, timing=LinkTiming()
                )
            )
        self.bridge = SwarmBridge(
            self.links,
            Coordinator(cfg.coordinator_config()),
            origin=cfg.origin,
            timing=BridgeTiming(setpoint_hz=cfg.setpoint_hz),
        )

    def _missing(self, link: VehicleLink, t_s: float) -> str | None:
        """What a vehicle has not sent yet (fresh), None when it is ready."""
        if link.sysid is None:
            return "no HEARTBEAT from an autopilot (component 1)"
        if link.dialect is None:
            return (
                f"HEARTBEAT announces {link.mode_name}, neither PX4 nor ArduPilot; "
                "force one with --dialect"
            )
        fresh = link.timing.telemetry_timeout_s
        want = []
        if link.attitude is None or t_s - link.attitude_t_s > fresh:
            want.append("ATTITUDE_QUATERNION (or ATTITUDE)")
        if link.position is None or t_s - link.position_t_s > fresh:
            want.append("GLOBAL_POSITION_INT")
        if link.air is None or t_s - link.air_t_s > fresh:
            want.append("VFR_HUD")
        if self.config.field == "mavlink" and link.fresh_sigma(t_s) is None:
            want.append('NAMED_VALUE_FLOAT "sigma" (--field mavlink)')
        if link is self.links[0] and self.bridge.origin is None and link.home is None:
            want.append("HOME_POSITION (or give --origin)")
        return None if not want else f"HEARTBEAT heard, but no {', '.join(want)}"

    def wait_for_vehicles(self, stop: threading.Event) -> bool:
        """Until every vehicle is heard with fresh telemetry; False if stopped meanwhile."""
        cfg = self.config
        self.say(f"waiting up to {cfg.wait_s:g} s for {len(self.links)} vehicle(s)")
        while not stop.is_set():
            t = self.now()
            self.bridge.step(t)
            missing = [(lk, m) for lk in self.links if (m := self._missing(lk, t)) is not None]
            if not missing:
                break
            if t > cfg.wait_s:
                link, what = missing[0]
                raise BridgeError(
                    f"{_who(link)}: {what} within {cfg.wait_s:g} s", link.name, link.sysid
                )
            self._pause(t + _MAX_SLEEP_S)
        else:
            return False
        by_sysid: dict[int, VehicleLink] = {}
        for link in self.links:
            other = by_sysid.setdefault(link.sysid, link)
            if other is not link:
                raise BridgeError(
                    f"{other.name} and {link.name} both hear system {link.sysid}: give each "
                    "vehicle its own connection",
                    link.name,
                    link.sysid,
                )
        o = self.bridge.origin
        self.say(
            f"origin {o.lat_deg:.7f},{o.lon_deg:.7f},{o.alt_m:.1f} m"
            + ("" if cfg.origin is not None else f" (home of {_who(self.links[0])})")
        )
        for link in self.links:
            self.say(
                f"  {_who(link)}: {link.dialect.personality.value}, {link.mode_name}"
                + ("" if link.armed else ", DISARMED")
            )
        if len(self.links) < MIN_SWARM:
            self.say(
                f"note: {len(self.links)} vehicle(s) cannot span 3D (the swarm needs "
                f"{MIN_SWARM}); they are only held on their course"
            )
        return True

    def fly(self, stop: threading.Event) -> None:
        cfg, bridge = self.config, self.bridge
        t_start = self.t_start_s = self.now()
        if cfg.engage:
            self.say("engaging every vehicle")
            bridge.engage(t_start)
        else:
            self.say("watching only: no setpoint is sent (give --engage to fly)")
        next_print = t_start
        last: Tick | None = None
        try:
            while not stop.is_set():
                t = self.now()
                if cfg.duration_s is not None and t - t_start >= cfg.duration_s:
                    break
                tick = bridge.step(t)
                if tick is not None:
                    self._record(tick)
                    last = tick
                for link in self.links:
                    if link.engaged and link.sysid not in self._ever_engaged:
                        self._ever_engaged.add(link.sysid)
                        self.engaged_at.setdefault(str(link.sysid), t - t_start)
                        self.say(
                            f"{_who(link)} engaged ({link.dialect.external_name}) after "
                            f"{t - t_start:.1f} s"
                        )
                    elif not link.engaged and link.sysid in self._ever_engaged:
                        if link.engage_state is EngageState.STREAMING:
                            self._ever_engaged.discard(link.sysid)
                            self.say(f"{_who(link)} fell back to {link.mode_name}: re-engaging")
                    if link.engage_state is EngageState.FAILED:
                        raise BridgeError(f"{_who(link)}: {link.engage_reason}", link.name,
                                          link.sysid)  # fmt: skip
                if t >= next_print and last is not None:
                    next_print = max(next_print + cfg.print_every_s, t)
                    self._print_tick(last, t - t_start)
                self._pause(bridge.next_setpoint_t_s)
        finally:
            self.flight_s = self.now() - t_start

    def release_all(self) -> None:
        """Hand back every vehicle that was asked to engage; confirm from the HEARTBEAT."""
        if self.bridge is None:
            return
        busy = [
            lk
            for lk in self.links
            if lk.engage_state not in (EngageState.IDLE, EngageState.RELEASED)
        ]
        if not busy:
            return
        t = self.now()
        self.bridge.release(t)
        pending = [lk for lk in busy if lk.engage_state is EngageState.RELEASING]
        if pending:
            names = ", ".join(
                f"system {lk.sysid} to {lk.dialect.hold_name if lk.dialect else 'hold'}"
                for lk in pending
            )
            self.say(f"releasing {names}")
        limit = t + max(lk.timing.release_timeout_s for lk in self.links) + RELEASE_MARGIN_S
        while not self.bridge.releasing_done() and self.now() < limit:
            t = self.now()
            self.bridge.step(t)
            self._pause(t + _MAX_SLEEP_S)
        for lk in pending:
            if lk.engage_state is EngageState.RELEASED:
                self.released.append(lk.sysid)
                self.say(f"{_who(lk)} released: HEARTBEAT shows {lk.mode_name}")
            elif lk.engage_state is EngageState.IDLE:
                self.say(f"{_who(lk)} never took the external mode: nothing to release")
            else:
                why = (
                    lk.engage_reason
                    if lk.engage_state is EngageState.FAILED
                    else f"release still unconfirmed (HEARTBEAT shows {lk.mode_name})"
                )
                self.release_errors.append(f"{_who(lk)}: {why}")
        for lk in busy:
            if lk.overridden:
                self.release_errors.append(f"{_who(lk)}: {lk.engage_reason}")

    def close(self) -> None:
        for link in self.links:
            link.transport.close()

    # --- records --------------------------------------------------------------------------------

    def _record(self, tick: Tick) -> None:
        self.status_counts[tick.output.status.value] += 1
        if any(st is None for st in tick.states):
            return
        c = np.mean([st.pos_ned_m for st in tick.states], axis=0)
        if self.centroid_start is None:
            self.centroid_start = c
        self.centroid_end = c

    def _dist(self, c: np.ndarray | None) -> float | None:
        src = self.config.source
        return None if c is None or src is None else float(np.linalg.norm(c - src))

    def _print_tick(self, tick: Tick, t_rel_s: float) -> None:
        out = tick.output
        where = ""
        if self.centroid_end is not None and self.config.source is not None:
            where = f", centroid {self._dist(self.centroid_end):.0f} m from the source"
        mode = "flying" if self.config.engage else "watching: nothing is sent"
        self.say(
            f"t {t_rel_s:6.1f} s  swarm {out.status.value}, {out.n_estimate} in the estimate"
            f"{where}  [{mode}]"
        )
        verb = "commands" if self.config.engage else "would command"
        for i, link in enumerate(self.links):
            ap = link.dialect.personality.value if link.dialect else "?"
            head = (
                f"  system {link.sysid} {ap:9s} {link.mode_name:11s} {link.engage_state.value:9s}"
            )
            if not out.commanded[i]:
                self.say(f"{head} no command (no fresh telemetry)")
                continue
            p, q, r = np.degrees(out.rate_frd_rps[i])
            line = (
                f"{head} {verb} p {p:+5.1f} q {q:+5.1f} r {r:+5.1f} deg/s  "
                f"thrust {out.thrust[i]:.2f}  bank {math.degrees(out.bank_cmd_rad[i]):+5.1f} deg"
            )
            if link.dialect is not None and link.dialect.uses_attitude_setpoint:
                line += (
                    f"  (roll {math.degrees(out.roll_cmd_rad[i]):+5.1f} "
                    f"pitch {math.degrees(out.pitch_cmd_rad[i]):+5.1f} deg)"
                )
            self.say(line)

    def summary(self, error: BridgeError | None) -> dict:
        cfg = self.config
        t0 = self.t_start_s if self.t_start_s is not None else 0.0

        def rate(lk: VehicleLink) -> float | None:
            c = lk.counters
            if c.setpoints_sent < 2 or c.last_setpoint_t_s <= c.first_setpoint_t_s:
                return None
            return (c.setpoints_sent - 1) / (c.last_setpoint_t_s - c.first_setpoint_t_s)

        o = self.bridge.origin if self.bridge is not None else cfg.origin
        exit_code = 2 if error is not None else (1 if self.release_errors else 0)
        return {
            "vehicles": [lk.sysid for lk in self.links],
            "connections": {_key(lk): lk.name for lk in self.links},
            "dialects": {
                _key(lk): (lk.dialect.personality.value if lk.dialect else None)
                for lk in self.links
            },
            "engage": cfg.engage,
            "engaged": sorted(int(k) for k in self.engaged_at),
            "engage_time_s": dict(self.engaged_at),
            "duration_s": self.flight_s,
            "setpoints_sent": {_key(lk): lk.counters.setpoints_sent for lk in self.links},
            "setpoint_rate_hz": {_key(lk): rate(lk) for lk in self.links},
            "max_setpoint_gap_s": {_key(lk): lk.counters.max_setpoint_gap_s for lk in self.links},
            "dist_centroid_start_m": self._dist(self.centroid_start),
            "dist_centroid_end_m": self._dist(self.centroid_end),
            "centroid_start_ned_m": _listed(self.centroid_start),
            "centroid_end_ned_m": _listed(self.centroid_end),
            "failsafes": {_key(lk): lk.counters.failsafes for lk in self.links},
            "released": sorted(self.released),
            "final_modes": {_key(lk): lk.mode_name for lk in self.links},
            "mode_changes": {
                _key(lk): [[round(t - t0, 3), name] for t, name in lk.counters.mode_changes]
                for lk in self.links
            },
            "origin": None if o is None else [o.lat_deg, o.lon_deg, o.alt_m],
            "field": cfg.field,
            "source_ned_m": None if cfg.source_ned_m is None else list(cfg.source_ned_m),
            "airspeed_mps": cfg.airspeed_mps,
            "setpoint_hz": cfg.setpoint_hz,
            "ticks": 0 if self.bridge is None else self.bridge.ticks,
            "swarm_status": dict(self.status_counts),
            "error": None if error is None else str(error),
            "release_errors": list(self.release_errors),
            "exit_code": exit_code,
        }


def _listed(v: np.ndarray | None) -> list[float] | None:
    return None if v is None else [float(x) for x in v]


def _released_note(run: _Run) -> str:
    parts = []
    if run.released:
        parts.append("released system(s) " + ", ".join(map(str, run.released)))
    parts += run.release_errors
    return "; ".join(parts) if parts else "no vehicle was engaged"


def run(
    config: BridgeConfig,
    *,
    stop: threading.Event | None = None,
    out: TextIO | None = sys.stdout,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    open_fn: Callable[[str], Transport] = open_transport,
) -> dict:
    """Run the bridge as `config` says; returns the summary (also written to config.summary).

    BridgeConfigError for a bad config (nothing opened). BridgeError, naming the vehicle, for a
    connection that cannot be opened, a vehicle that does not answer within wait_s, a duplicate
    system id, or a link that failed (refused mode change, ...): raised after every engaged
    vehicle was released, with the summary in its `summary`. `stop` ends the run (SIGINT).
    """
    config.validate()
    stop = stop or threading.Event()
    r = _Run(config, out, clock, sleep, open_fn)
    error: BridgeError | None = None
    try:
        r.open()
        if r.wait_for_vehicles(stop):
            r.fly(stop)
    except BridgeError as exc:
        error = exc
    finally:
        try:
            r.release_all()
        finally:
            r.close()
    if error is not None:
        wrapped = BridgeError(f"{error}; {_released_note(r)}", error.url, error.sysid)
        wrapped.summary = r.summary(wrapped)
        _write_summary(config.summary, wrapped.summary)
        raise wrapped
    summary = r.summary(None)
    _write_summary(config.summary, summary)
    s = summary
    where = ""
    if s["dist_centroid_start_m"] is not None:
        where = (
            f"; centroid {s['dist_centroid_start_m']:.0f} -> {s['dist_centroid_end_m']:.0f} m "
            "from the source"
        )
    r.say(
        f"done after {s['duration_s']:.1f} s: engaged {s['engaged']}, released {s['released']}, "
        f"failsafes {sum(s['failsafes'].values())}{where}"
    )
    return summary


def _write_summary(path: Path | None, summary: dict) -> None:
    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(_jsonable(summary), indent=2, sort_keys=True) + "\n")
    except OSError as exc:
        log.error("summary %s not written: %s", path, exc.strerror or exc)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


# ---------------------------------------------------------------------------------------- CLI


def _triple(option: str):
    def parse(text: str) -> tuple[float, float, float]:
        try:
            vals = [float(v) for v in text.split(",")]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{option} {text!r}: expected numbers") from None
        if len(vals) == 1 and option == "--field-scale-m":
            vals = vals * 3
        if len(vals) != 3:
            raise argparse.ArgumentTypeError(f"{option} {text!r}: expected three numbers N,E,D")
        return (vals[0], vals[1], vals[2])

    return parse


def _origin(text: str) -> GeodeticOrigin:
    try:
        return GeodeticOrigin.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    d = BridgeConfig(connect=())
    p = argparse.ArgumentParser(
        prog="python -m bridge",
        description="Fly PX4 / ArduPilot fixed-wings toward a 3D source with the SO(3) law "
        "(SET_ATTITUDE_TARGET at constant airspeed). Without --engage it only watches.",
    )
    p.add_argument(
        "--connect",
        action="append",
        required=True,
        metavar="URL",
        help="pymavlink connection string of one vehicle (repeat per vehicle), e.g. "
        "udpin:127.0.0.1:14540 (where PX4 SITL instance 0 sends)",
    )
    p.add_argument(
        "--dialect",
        choices=DIALECTS,
        help="force the dialect of every vehicle (default: from each HEARTBEAT)",
    )
    p.add_argument(
        "--origin",
        type=_origin,
        metavar="LAT,LON,ALT",
        help="local NED origin (default: the first vehicle's HOME_POSITION; a negative "
        "latitude needs the = form: --origin=-33.8,151.2,20)",
    )
    p.add_argument(
        "--field",
        choices=FIELDS,
        default=d.field,
        help="gaussian: virtual field centred at --source-ned; mavlink: each vehicle's "
        'NAMED_VALUE_FLOAT "sigma" (default gaussian)',
    )
    p.add_argument(
        "--source-ned",
        type=_triple("--source-ned"),
        metavar="N,E,D",
        help="source position, m from the origin, down negative above it (a negative first "
        "value needs the = form: --source-ned=-800,0,-300)",
    )
    p.add_argument(
        "--field-scale-m",
        type=_triple("--field-scale-m"),
        default=d.field_scale_m,
        metavar="S[,S,S]",
        help="width of the virtual Gaussian field per axis, m (default 1000)",
    )
    p.add_argument("--airspeed-mps", type=float, default=d.airspeed_mps, help="held airspeed")
    p.add_argument(
        "--bank-max-deg", type=float, default=d.bank_max_deg, help="bank limit (default 40)"
    )
    p.add_argument(
        "--min-height-m",
        type=float,
        help="height above the origin below which an aircraft is made to climb back (default off)",
    )
    p.add_argument(
        "--stall-ref-airspeed-mps",
        type=float,
        help="stall envelope: load factor <= n_max (airspeed / this)^2, the bank reduced to keep "
        "the vertical lift when it binds (default off; 33 suits a c172x at 30 m/s)",
    )
    p.add_argument(
        "--setpoint-hz", type=float, default=d.setpoint_hz, help="setpoint rate (default 24)"
    )
    p.add_argument("--engage", action="store_true", help="take control (OFFBOARD / GUIDED) and fly")
    p.add_argument("--duration-s", type=float, help="run time, s (default: until SIGINT/SIGTERM)")
    p.add_argument(
        "--wait-s", type=float, default=d.wait_s, help="wait for the vehicles, s (default 10)"
    )
    p.add_argument("--summary", type=Path, metavar="OUT.json", help="write the summary here")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.add_argument(
        "--signing-key",
        type=Path,
        metavar="FILE",
        help="MAVLink 2 signing key file (32 raw bytes or 64 hex digits): sign everything sent, "
        "accept only correctly signed input",
    )
    return p


def config_from_args(args: argparse.Namespace) -> BridgeConfig:
    return BridgeConfig(
        connect=tuple(args.connect),
        dialect=args.dialect,
        origin=args.origin,
        field=args.field,
        source_ned_m=args.source_ned,
        field_scale_m=args.field_scale_m,
        airspeed_mps=args.airspeed_mps,
        bank_max_deg=args.bank_max_deg,
        min_height_m=args.min_height_m,
        stall_ref_airspeed_mps=args.stall_ref_airspeed_mps,
        setpoint_hz=args.setpoint_hz,
        engage=args.engage,
        duration_s=args.duration_s,
        wait_s=args.wait_s,
        summary=args.summary,
        signing_key=None if args.signing_key is None else _load_key(args.signing_key),
    )


def _load_key(path: Path) -> bytes:
    try:
        return load_signing_key(path)
    except SigningKeyError as exc:
        raise BridgeConfigError(f"--signing-key: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)  # argparse exits 2 on malformed flags
    logging.basicConfig(
        level=logging.WARNING, stream=sys.stderr, format="bridge: %(name)s: %(message)s"
    )
    stop = threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            previous[s] = signal.signal(s, lambda _signum, _frame: stop.set())
    try:
        config = config_from_args(args)
        summary = run(config, stop=stop, out=None if args.quiet else sys.stdout)
    except (BridgeConfigError, BridgeError) as exc:
        print(f"bridge: error: {exc}", file=sys.stderr, flush=True)
        return 2
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    for message in summary["release_errors"]:
        print(f"bridge: error: {message}", file=sys.stderr, flush=True)
    return summary["exit_code"]
