"""The outer loop over MAVLink: N vehicle links + the coordinator -> streamed attitude targets.

`SwarmBridge.step(t_s)` is one tick of the bridge, the same code whether the links run over
in-memory transports in a lockstep simulation or over UDP to real autopilots:

1. read every link (telemetry, HEARTBEAT modes, COMMAND_ACKs);
2. fix the shared local NED origin (given, or the first vehicle's HOME_POSITION, asked for with
   REQUEST_MESSAGE once a second until it comes: ArduPilot sends it only when asked);
3. at the setpoint rate: report each vehicle's fresh state (and field reading) to the coordinator,
   step it, and send each commanded vehicle whose telemetry is fresh at this tick its dialect's
   SET_ATTITUDE_TARGET (PX4: body rates + thrust; ArduPilot: attitude quaternion + thrust), but
   only while that link is engaging or engaged: a watching bridge computes and reports what it
   would command, and sends nothing;
4. advance every link's engage / release sequence, and send the bridge's HEARTBEAT at 1 Hz.

A vehicle taken over by a pilot (a link `overridden`: a ground station or the sticks switched it
out of the external mode) is never commanded again. With `on_takeover="drop"` (the default) it
also leaves the swarm's estimate, and the others fly on (the coordinator only holds their course
while fewer than four remain to span 3D); with `"release-all"` the first takeover releases every
vehicle.

Time comes in as t_s; nothing here reads the wall clock.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from bridge.link import EngageState, VehicleLink, setpoint_for
from controllers.coordinator import Coordinator
from controllers.coordinator_output import CoordinatorOutput
from controllers.geodesy import GeodeticOrigin
from controllers.types import VehicleState

log = logging.getLogger(__name__)

TELEMETRY_RATES_HZ = {
    "ATTITUDE_QUATERNION": 25.0,
    "GLOBAL_POSITION_INT": 25.0,
    "VFR_HUD": 10.0,
    "NAMED_VALUE_FLOAT": 10.0,
}
"""What the bridge asks each vehicle for (SET_MESSAGE_INTERVAL) once it is heard."""
ON_TAKEOVER = ("drop", "release-all")
"""What a pilot taking one vehicle does to the others (SwarmBridge's `on_takeover`)."""
_NAN3 = np.full(3, np.nan)
_EPS_S = 1e-9  # a caller stepping exactly at the setpoint rate must not lose ticks to rounding


@dataclass(frozen=True, slots=True)
class BridgeTiming:
    setpoint_hz: float = 24.0
    heartbeat_hz: float = 1.0
    request_rates: bool = True
    # extra SET_MESSAGE_INTERVAL requests (message name -> Hz), e.g. to slow streams the bridge
    # does not read on simulated vehicles; None asks only for TELEMETRY_RATES_HZ
    extra_rates_hz: dict | None = None


@dataclass(slots=True)
class Tick:
    """What one setpoint tick computed and sent, for logs and the CLI."""

    t_s: float
    states: list  # VehicleState | None per link
    output: CoordinatorOutput
    sent: np.ndarray  # (N,) bool


class SwarmBridge:
    """The bridge's outer loop over a fixed list of links (one per vehicle, in a fixed order)."""

    def __init__(
        self,
        links: list[VehicleLink],
        coordinator: Coordinator,
        *,
        origin: GeodeticOrigin | None = None,
        timing: BridgeTiming | None = None,
        on_takeover: str = "drop",
    ) -> None:
        if on_takeover not in ON_TAKEOVER:
            raise ValueError(f"on_takeover must be one of {', '.join(ON_TAKEOVER)}")
        if coordinator.n != len(links):
            raise ValueError(f"coordinator has {coordinator.n} aircraft, bridge {len(links)} links")
        self.links = links
        self.coordinator = coordinator
        self.origin = origin
        self.timing = timing or BridgeTiming()
        self._next_setpoint_t_s = -math.inf
        self._next_heartbeat_t_s = -math.inf
        # per link, how many restarts it had when its rates were asked for (None: not yet): a
        # restarted vehicle starts again from its default rates, and is asked again
        self._rates_requested: list[int | None] = [None] * len(links)
        self.last_tick: Tick | None = None
        self.ticks = 0
        self.on_takeover = on_takeover
        self.released_all_for: int | None = None  # the sysid whose takeover released everyone

    @property
    def n(self) -> int:
        return len(self.links)

    @property
    def next_setpoint_t_s(self) -> float:
        """When the next setpoint tick is due (-inf before the first), for a caller that paces
        `step` to a clock."""
        return self._next_setpoint_t_s

    def _fix_origin(self) -> None:
        if self.origin is None and self.links[0].home is not None:
            self.origin = self.links[0].home.origin()
            log.info("origin: vehicle %s home %s", self.links[0].name, self.origin)

    def step(self, t_s: float) -> Tick | None:
        """One bridge tick at time t_s; returns the setpoint tick's result when one ran."""
        for link in self.links:
            link.poll(t_s)
        self._fix_origin()
        if t_s >= self._next_heartbeat_t_s:
            self._next_heartbeat_t_s = t_s + 1.0 / self.timing.heartbeat_hz
            for i, link in enumerate(self.links):
                link.send_heartbeat(t_s)
                boot = len(getattr(link, "restarts", ()))
                if self.timing.request_rates and self._rates_requested[i] != boot and link.sysid:
                    for name, hz in {
                        **TELEMETRY_RATES_HZ,
                        **(self.timing.extra_rates_hz or {}),
                    }.items():
                        link.set_message_interval(name, hz)
                    self._rates_requested[i] = boot
            first = self.links[0]
            if self.origin is None and first.home is None and first.sysid is not None:
                first.request_message("HOME_POSITION")
        tick = None
        if t_s >= self._next_setpoint_t_s - _EPS_S and self.origin is not None:
            # Keep the phase of the schedule; after a stall, start again from now, never closer
            # than half a period to this tick (no burst of catch-up setpoints).
            period = 1.0 / self.timing.setpoint_hz
            self._next_setpoint_t_s = (
                t_s + period
                if math.isinf(self._next_setpoint_t_s)
                else max(self._next_setpoint_t_s + period, t_s + 0.5 * period)
            )
            tick = self._setpoint_tick(t_s)
        for link in self.links:
            link.update(t_s)
        if self.on_takeover == "release-all" and self.released_all_for is None:
            taken = self.taken_over()
            if taken:
                self.released_all_for = taken[0]
                log.warning("system %s taken over by a pilot: releasing every vehicle", taken[0])
                self.release(t_s)
        return tick

    def taken_over(self) -> list[int]:
        """System ids of the vehicles a pilot (or the autopilot) took from the bridge."""
        return [lk.sysid for lk in self.links if lk.overridden]

    def _setpoint_tick(self, t_s: float) -> Tick:
        states: list[VehicleState | None] = []
        # One batched report of every fresh aircraft (rows in link order) instead of one report
        # per aircraft: the coordinator records the same numbers either way, and its per-call
        # bookkeeping is paid once a tick.
        idx, pos, vel, R, airspeed, sigmas, winds = [], [], [], [], [], [], []
        for i, link in enumerate(self.links):
            st = link.state(t_s, self.origin)
            states.append(st)
            if st is not None and not link.overridden:  # a pilot's aircraft is not the swarm's
                sigma = link.fresh_sigma(t_s)
                wind = link.wind_estimate(t_s, st)
                idx.append(i)
                pos.append(st.pos_ned_m)
                vel.append(st.vel_ned_mps)
                R.append(st.R_ned_frd)
                airspeed.append(st.airspeed_mps)
                sigmas.append(float("nan") if sigma is None else sigma)
                winds.append(_NAN3 if wind is None else wind)
        if idx:
            self.coordinator.report(
                t_s, np.array(idx), np.array(pos), np.array(vel), np.array(R),
                np.array(airspeed, dtype=float), np.array(sigmas, dtype=float),
                wind_ned_mps=np.array(winds, dtype=float),
            )  # fmt: skip
        out = self.coordinator.step(t_s)
        sent = np.zeros(self.n, dtype=bool)
        commanded, thrust = out.commanded.tolist(), out.thrust.tolist()
        for i, link in enumerate(self.links):
            # Only from telemetry fresh now: the coordinator may still command an aircraft whose
            # last report is up to its command timeout old, but stale telemetry never makes a
            # setpoint on the wire.
            fresh = states[i] is not None
            if not (fresh and commanded[i] and link.wants_setpoints and link.dialect):
                continue
            target = setpoint_for(link.dialect, out.rate_frd_rps[i], out.quat_wxyz[i], thrust[i])
            sent[i] = link.send_setpoint(target, t_s)
        self.ticks += 1
        self.last_tick = Tick(t_s, states, out, sent)
        return self.last_tick

    # --- engage / release for all -----------------------------------------------------------

    def engage(self, t_s: float) -> None:
        for link in self.links:
            link.engage(t_s)

    def release(self, t_s: float) -> None:
        for link in self.links:
            link.release(t_s)

    def settled(self) -> bool:
        """No link in the middle of a sequence (all idle, engaged, released or failed)."""
        return all(
            link.engage_state
            in (EngageState.IDLE, EngageState.ENGAGED, EngageState.RELEASED, EngageState.FAILED)
            for link in self.links
        )

    def releasing_done(self) -> bool:
        return all(
            link.engage_state in (EngageState.IDLE, EngageState.RELEASED, EngageState.FAILED)
            for link in self.links
        )
