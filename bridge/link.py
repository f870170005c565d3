"""One MAVLink link per vehicle, seen from the bridge (an onboard controller / ground station).

A `VehicleLink` reads its transport, decodes the vehicle's telemetry into typed values (through
bridge/codec.py), follows its HEARTBEAT mode, sends attitude targets and commands, and runs the
engage / release sequence of its dialect. It is built in three layers, one job each, every one
over the one below:

- bridge/telemetry.py, `LinkTelemetry`: what the vehicle reported (its mode, attitude, position,
  air data, home, wind, field reading, parameters, STATUSTEXTs) and what the bridge reads from it
  (`state`, `wind_estimate`, `fresh_sigma`);
- bridge/identity.py, `LinkIdentity`: reading the transport and who is on the link: the vehicle's
  system id and dialect, datagrams from other addresses checked in full (forged ones counted, a
  second vehicle with the same system id a `conflict`, the vehicle restarted on a new port),
  sequence numbers running as two counters, a link gone silent;
- bridge/engage.py, `LinkHandover`: what the bridge sends, and the engage / release hand-over
  (PX4 OFFBOARD after a setpoint stream, ArduPilot GUIDED; re-engaging after a failsafe, a
  takeover by a pilot never commanded again, the release to the hold mode confirmed).

This module is the link as its users see it: `VehicleLink` and the names that go with it.
Time comes in as `t_s` (any monotonic clock the caller owns); nothing here reads the wall clock.
Nothing a peer sends can raise out of `poll`: undecodable messages are counted and dropped.
"""

from __future__ import annotations

import numpy as np

from bridge.dialects import Dialect
from bridge.engage import EngageState, LinkHandover
from bridge.identity import (
    BRIDGE_COMPID,
    BRIDGE_SYSID,
    CONFLICT_HEARTBEATS,
    LinkCounters,
    Restart,
    udp_port_sockets,
)
from bridge.telemetry import LinkTiming
from controllers.types import AttitudeTarget

__all__ = [
    "BRIDGE_COMPID",
    "BRIDGE_SYSID",
    "CONFLICT_HEARTBEATS",
    "EngageState",
    "LinkCounters",
    "LinkError",
    "LinkTiming",
    "Restart",
    "VehicleLink",
    "setpoint_for",
    "udp_port_sockets",
]


class LinkError(RuntimeError):
    """A vehicle that does not answer or refuses what it is asked; names the vehicle and why."""


class VehicleLink(LinkHandover):
    """The bridge's side of one vehicle's MAVLink link.

    `VehicleLink(transport, name, *, stream, expected_sysid, dialect, timing, on_message,
    on_sent)`: `name` is what messages call the vehicle (its connection string). The vehicle's
    system id is learned from its first autopilot HEARTBEAT unless `expected_sysid` is given;
    its dialect from that HEARTBEAT's autopilot field unless `dialect` is given. `stream` is the
    bridge's own MAVLink stream (signed when it has a key); `on_message` and `on_sent` get
    (t_s, raw bytes) of every valid message taken and of every frame sent (e.g. for a tlog).
    """

    def describe(self) -> str:
        """One line for humans: who, which autopilot, which mode, where in the sequence."""
        who = f"system {self.sysid}" if self.sysid is not None else "no heartbeat yet"
        ap = self.dialect.personality.value if self.dialect else "?"
        return f"{self.name} ({who}, {ap}, {self.mode_name}, {self.engage_state.value})"


def setpoint_for(dialect: Dialect, rate_frd_rps: np.ndarray, quat_wxyz: np.ndarray, thrust: float):
    """The dialect's form of one command: PX4 takes body rates + thrust (attitude ignored);
    ArduPlane GUIDED takes the attitude quaternion (roll, pitch) + thrust (rates ignored)
    (`Dialect.uses_attitude_setpoint`)."""
    if dialect.uses_attitude_setpoint:
        return AttitudeTarget(quat_wxyz=quat_wxyz, thrust=thrust)
    return AttitudeTarget(rate_frd_rps=rate_frd_rps, thrust=thrust)
