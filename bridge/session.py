"""One run of the bridge, paced to the caller's clock: `BridgeSession`.

`python -m bridge` (bridge/cli.py) parses its command line into a `BridgeConfig` and runs one
session through its phases:

1. `open`: one transport and `VehicleLink` per connection string (signed when a key is given), and
   the outer loop (`SwarmBridge`) over them;
2. `wait_for_vehicles`: until every vehicle is heard with fresh telemetry (and the origin is
   known), at most `wait_s`; a `BridgeError` names the first vehicle still missing something,
   or two vehicles with one system id; then the limits the vehicles publish, narrowed against the
   airframe's (bridge/vehicle_limits.py): the stall envelope from the stall airspeed each vehicle
   publishes (unless the command line gives it or turns it off), the bank and minimum airspeed;
3. `fly`: the outer loop for `duration_s` or until stopped, engaging every vehicle with `engage`
   once the law can run on what they report (at least `min_live` aircraft in the estimate, a
   deployment that spans 3D, an ascent direction; `allow_too_few` engages them anyway), printing
   about once a second one line for the swarm, in words (what the law does, or why it cannot
   run), and, when only watching or with `verbose`, one line per vehicle with what it would be
   (or is) commanded; a vehicle taken over by a pilot, a link gone quiet (the lines are
   bridge/console.py's);
4. `release_all` (on every way out): every vehicle asked to engage is handed back to its hold mode,
   confirmed from the COMMAND_ACK and the HEARTBEAT; then `close`;
5. `summary`: what happened, as a JSON-ready dict, from what the session noted into its
   `record` as it ran (bridge/session_record.py's `SessionRecord`).

The session reads no clock of its own: the monotonic clock, the sleep and the Unix time (for the
first signing timestamp) come from the caller (bridge/cli.py owns the wall clock).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, TextIO

from bridge.console import Console, describe_law, who
from bridge.errors import EXIT_ENGAGE_REFUSED, EXIT_INPUT, BridgeError
from bridge.link import (
    BRIDGE_COMPID,
    BRIDGE_SYSID,
    EngageState,
    LinkTiming,
    VehicleLink,
    udp_port_sockets,
)
from bridge.mavlink import MavlinkStream
from bridge.outer_loop import BridgeTiming, SwarmBridge, Tick
from bridge.session_record import SessionRecord
from bridge.signing import signing_timestamp
from bridge.transport import Transport, TransportError
from bridge.vehicle_limits import PublishedLimits
from controllers.coordinator import Coordinator
from controllers.coordinator_output import SwarmStatus

if TYPE_CHECKING:
    from bridge.config import BridgeConfig

log = logging.getLogger("bridge.cli")  # everything python -m bridge logs goes under one name

ENGAGE_CHECK_S = 2.0
"""How long `fly` waits for the law to run on the vehicles' reports before --engage is refused."""
RELEASE_MARGIN_S = 1.0
"""How much longer than the links' release timeout the session waits for the releases."""
_MAX_SLEEP_S = 0.01
_MIN_SLEEP_S = 0.001


class BridgeSession:
    """One run of the bridge: its links, the outer loop, the clock, and its phases.

    Args:
        config: what to run (bridge.config.BridgeConfig, validated).
        out: where progress lines go (None: nowhere; a closed pipe stops the printing, not the
            flight).
        clock: monotonic seconds; the session's time t_s counts from its first reading.
        sleep: sleeps for that many seconds (the pacing between steps).
        open_fn: opens a connection string as a transport (TransportError when it cannot).
        unix_time: seconds since 1970, read once per link for the first signing timestamp.

    Phases, in order: `open`, `wait_for_vehicles`, `fly`; then, on every way out, `release_all`
    and `close`. `record` holds what the run did and `summary` reports it; a `BridgeError` names
    the vehicle that failed it.
    """

    def __init__(
        self,
        config: BridgeConfig,
        out: TextIO | None,
        clock: Callable[[], float],
        sleep: Callable[[float], None],
        open_fn: Callable[[str], Transport],
        unix_time: Callable[[], float],
    ) -> None:
        self.config = config
        self.console = Console(out)
        self.say = self.console.say  # every line the session prints goes through its console
        self._clock, self._sleep, self._open = clock, sleep, open_fn
        self._unix_time = unix_time
        self._t0 = clock()
        self.links: list[VehicleLink] = []
        self.bridge: SwarmBridge | None = None
        self.record = SessionRecord(config, stall_ref_airspeed_mps=config.stall_ref_airspeed_mps)
        self._ever_engaged: set[int] = set()

    # --- helpers --------------------------------------------------------------------------------

    def now(self) -> float:
        """Seconds since the session was made, on its clock."""
        return self._clock() - self._t0

    def _notes(self, link: VehicleLink) -> None:
        """What a link saw at another address, said once (`Console.link_notes`); a vehicle
        restarted to be engaged again is said "engaged" again when it is."""
        t0 = self.record.t_start_s if self.record.t_start_s is not None else 0.0
        for r in self.console.link_notes(link, t0):
            if r.engaged_again:
                self._ever_engaged.discard(link.sysid)

    def _pause(self, until_t_s: float) -> None:
        self._sleep(min(max(until_t_s - self.now(), _MIN_SLEEP_S), _MAX_SLEEP_S))

    # --- phases ---------------------------------------------------------------------------------

    def open(self) -> None:
        """Open every connection (BridgeError naming the one that fails) and the outer loop."""
        cfg = self.config
        for url in cfg.connect:
            try:
                transport = self._open(url)
            except TransportError as exc:
                raise BridgeError(str(exc), url=url, exit_code=EXIT_INPUT) from None
            stream = MavlinkStream(BRIDGE_SYSID, BRIDGE_COMPID)
            if cfg.signing_key is not None:
                stream.enable_signing(cfg.signing_key, signing_timestamp(self._unix_time()))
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
            on_takeover=cfg.on_takeover,
        )

    def _missing(self, link: VehicleLink, t_s: float) -> str | None:
        """What a vehicle has not sent yet (fresh), None when it is ready."""
        if link.sysid is None:
            local = getattr(link.transport, "local_address", None)
            if local and udp_port_sockets(local[1]) > 1:
                return (
                    "no HEARTBEAT from an autopilot (component 1): another program is bound to "
                    f"UDP port {local[1]} too and takes its datagrams (close it; a ground "
                    "station belongs on UDP 14550)"
                )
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
            for lk in self.links:
                self._notes(lk)
                if lk.conflict is not None:
                    raise BridgeError(lk.conflict, lk.name, lk.sysid)
            missing = [(lk, m) for lk in self.links if (m := self._missing(lk, t)) is not None]
            if not missing:
                break
            if t > cfg.wait_s:
                link, what = missing[0]
                raise BridgeError(
                    f"{who(link)}: {what} within {cfg.wait_s:g} s", link.name, link.sysid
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
        if not self._vehicle_limits(stop):
            return False
        o = self.bridge.origin
        self.say(
            f"origin {o.lat_deg:.7f},{o.lon_deg:.7f},{o.alt_m:.1f} m"
            + ("" if cfg.origin is not None else f" (home of {who(self.links[0])})")
        )
        for link in self.links:
            self.say(
                f"  {who(link)}: {link.dialect.personality.value}, {link.mode_name}"
                + ("" if link.armed else ", DISARMED")
            )
        need = self.bridge.coordinator.config.min_live
        if len(self.links) < need:
            self.say(
                f"note: {len(self.links)} vehicle(s) cannot span 3D: the law needs {need} "
                "(one --connect each); fewer only hold their course"
            )
        return True

    def _vehicle_limits(self, stop: threading.Event) -> bool:
        """The limits the vehicles publish, over the airframe catalogue's: asked for and waited
        for, then the coordinator flown with them (bridge/vehicle_limits.py's `PublishedLimits`).
        False if stopped meanwhile."""
        limits = PublishedLimits(self.config, self.links, self.now())
        while not stop.is_set():
            t = self.now()
            self.bridge.step(t)
            if limits.done(t):
                break
            limits.ask(t)
            self._pause(t + _MAX_SLEEP_S)
        else:
            return False
        flown = limits.flown(self.say)
        self.record.stall_ref_airspeed_mps = flown.stall_ref_airspeed_mps
        self.bridge.coordinator = Coordinator(flown.coordinator)
        return True

    def fly(self, stop: threading.Event) -> None:
        """The outer loop until duration_s or `stop`, engaging every vehicle when config.engage;
        BridgeError naming a vehicle whose link failed."""
        cfg, bridge = self.config, self.bridge
        if cfg.engage and not self._law_runs(stop):
            return
        t_start = self.record.t_start_s = self.now()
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
                    self.record.tick(tick)
                    last = tick
                for link in self.links:
                    if (note := link.silence_note(t)) is not None:
                        self.say(note)
                    self._notes(link)
                    if link.conflict is not None:
                        raise BridgeError(link.conflict, link.name, link.sysid)
                    if link.engaged and link.sysid not in self._ever_engaged:
                        self._ever_engaged.add(link.sysid)
                        self.record.engaged_at.setdefault(str(link.sysid), t - t_start)
                        self.say(
                            f"{who(link)} engaged ({link.dialect.external_name}) after "
                            f"{t - t_start:.1f} s"
                        )
                    elif not link.engaged and link.sysid in self._ever_engaged:
                        if link.engage_state is EngageState.STREAMING:
                            self._ever_engaged.discard(link.sysid)
                            self.say(f"{who(link)} fell back to {link.mode_name}: re-engaging")
                    if link.overridden and link.sysid not in self.record.taken_over:
                        self.record.taken_over[link.sysid] = t - t_start
                        if cfg.on_takeover == "drop":
                            self.say(
                                f"{who(link)} taken over by a pilot ({link.mode_name}): never "
                                "commanded again, out of the swarm's estimate; the others fly on"
                            )
                            continue
                    if link.engage_state is EngageState.FAILED and not (
                        link.overridden and cfg.on_takeover == "drop"
                    ):
                        raise BridgeError(f"{who(link)}: {link.engage_reason}", link.name,
                                          link.sysid)  # fmt: skip
                if t >= next_print and last is not None:
                    next_print = max(next_print + cfg.print_every_s, t)
                    self.console.tick(
                        last, t - t_start, self.links, cfg, bridge.coordinator.config.min_live,
                        self.record.dist(self.record.centroid_end),
                    )  # fmt: skip
                self._pause(bridge.next_setpoint_t_s)
        finally:
            self.record.flight_s = self.now() - t_start

    def _law_runs(self, stop: threading.Event) -> bool:
        """Before engaging: watch (nothing sent) until a tick on which the law runs, at most
        ENGAGE_CHECK_S. When it does not, BridgeError (EXIT_ENGAGE_REFUSED) saying why, unless
        allow_too_few, which engages anyway after a note. False if stopped meanwhile."""
        cfg, bridge = self.config, self.bridge
        few = len(self.links) < bridge.coordinator.config.min_live  # no tick can change that
        t_end = self.now() + (0.0 if few else ENGAGE_CHECK_S)
        last: Tick | None = None
        while not stop.is_set():
            t = self.now()
            tick = bridge.step(t)
            if tick is not None:
                last = tick
                if tick.output.status is SwarmStatus.OK:
                    return True
            if t >= t_end and last is not None:
                break
            if t >= t_end + ENGAGE_CHECK_S:  # no tick at all (no origin): say so, as below
                break
            self._pause(bridge.next_setpoint_t_s)
        else:
            return False
        why = (
            "the bridge computed no setpoint (no origin)"
            if last is None
            else describe_law(
                last.output, len(self.links), bridge.coordinator.config.min_live, engaged=False
            )  # fmt: skip
        )
        if cfg.allow_too_few:
            self.say(f"note: {why}; engaging anyway (--allow-too-few)")
            return True
        raise BridgeError(
            f"--engage refused, nothing was sent: {why} (--allow-too-few engages anyway)",
            exit_code=EXIT_ENGAGE_REFUSED,
        )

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
                self.record.released.append(lk.sysid)
                self.say(f"{who(lk)} released: HEARTBEAT shows {lk.mode_name}")
            elif lk.engage_state is EngageState.IDLE:
                self.say(f"{who(lk)} never took the external mode: nothing to release")
            else:
                why = (
                    lk.engage_reason
                    if lk.engage_state is EngageState.FAILED
                    else f"release still unconfirmed (HEARTBEAT shows {lk.mode_name})"
                )
                self.record.release_errors.append(f"{who(lk)}: {why}")
        for lk in busy:
            if lk.overridden and self.config.on_takeover == "release-all":
                self.record.release_errors.append(f"{who(lk)}: {lk.engage_reason}")

    def close(self) -> None:
        """Close every transport."""
        for link in self.links:
            link.transport.close()

    def summary(self, error: BridgeError | None) -> dict:
        """The run's summary, as a JSON-ready dict (`SessionRecord.summary`)."""
        return self.record.summary(self.links, self.bridge, error)
