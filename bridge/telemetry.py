"""What one vehicle reported over its link: `LinkTelemetry`, the bottom of `VehicleLink`.

It keeps the last of each message the bridge flies from, as received: HEARTBEAT's mode and arming
(filled in by bridge/identity.py, which knows whose HEARTBEAT it is), ATTITUDE_QUATERNION (or
ATTITUDE), GLOBAL_POSITION_INT, VFR_HUD, HOME_POSITION, WIND_COV / WIND, the field reading
(NAMED_VALUE_FLOAT "sigma"), PARAM_VALUE and STATUSTEXT; and it answers what the bridge asks of
them: the vehicle's state in a local NED (None when any part is stale), the wind to fly with, a
fresh field reading. Only messages already known to be the vehicle's autopilot's reach it.

Time comes in as `t_s`; nothing here reads the wall clock.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from bridge import codec, dialects
from bridge.dialects import Dialect
from controllers.geodesy import GeodeticOrigin
from controllers.types import FlightMode, VehicleState
from controllers.wind import WindTriangleFilter

log = logging.getLogger("bridge.link")  # one log for the whole link, whichever part speaks

WIND_TIMEOUT_S = 3.0
"""The autopilot's wind estimate is used this long after its last WIND_COV / WIND (2 Hz)."""


@dataclass(frozen=True, slots=True)
class LinkTiming:
    """Timeouts and periods of one link and its engage / release sequence, seconds."""

    telemetry_timeout_s: float = 0.5  # a state older than this is stale
    heartbeat_timeout_s: float = 3.0  # MAVSDK and PX4 drop a system after about 3 s
    stream_before_engage_s: float = 1.2  # PX4: > 1 s of setpoints above 2 Hz before OFFBOARD
    stream_gap_s: float = 0.5  # a longer gap between setpoints breaks the stream (PX4: > 2 Hz)
    command_retry_s: float = 0.5
    engage_timeout_s: float = 5.0
    release_timeout_s: float = 5.0


class LinkTelemetry:
    """The last of what the vehicle `name` reported, and what the bridge reads from it.

    `dialect` decodes its wind (PX4's when not known yet); the link above sets it once the
    vehicle's HEARTBEAT names its autopilot.
    """

    def __init__(self, name: str, dialect: Dialect | None, timing: LinkTiming | None) -> None:
        self.name = name
        self.dialect: Dialect | None = dialect
        self.timing = timing or LinkTiming()
        self.last_heartbeat_t_s = -math.inf
        self.custom_mode: int | None = None
        self.mode: FlightMode | None = None
        self.mode_name = "unknown"
        self.armed = False
        self.in_failsafe = False  # the last HEARTBEAT's system_status was CRITICAL
        # The last ATTITUDE_QUATERNION, GLOBAL_POSITION_INT and VFR_HUD are kept as received
        # and decoded when first read (`attitude`, `position`, `air`): the streams arrive faster
        # than the bridge reads its state, and a message superseded unread needs no decoding.
        self._attitude: codec.AttitudeReading | None = None
        self._attitude_msg = None
        self.attitude_t_s = -math.inf
        self._position: codec.GlobalPosition | None = None
        self._position_msg = None
        self.position_t_s = -math.inf
        self._air: codec.AirData | None = None
        self._air_msg = None
        self.air_t_s = -math.inf
        self._has_quaternion = False
        self.home: codec.HomePosition | None = None
        self.sigma: float | None = None
        self.sigma_t_s = -math.inf
        self.wind_ned_mps: np.ndarray | None = None  # the autopilot's (WIND_COV or WIND)
        self.wind_t_s = -math.inf
        self._wind_triangle = WindTriangleFilter()
        self.wind_source = "none"  # "autopilot", "wind_triangle" or "none": the last estimate's
        self.statustexts: list[tuple[float, str]] = []  # (t_s, text) of the vehicle's STATUSTEXT
        self.params: dict[str, float] = {}  # PARAM_VALUEs heard (request_param)

    def _take(self, kind: str, msg, t_s: float) -> None:
        """One message of the vehicle's autopilot, other than HEARTBEAT and COMMAND_ACK (codec
        errors raise: the caller counts and drops the message)."""
        if kind == "ATTITUDE_QUATERNION":
            codec.check_attitude_quaternion(msg)  # a broken one is dropped here, not when read
            self._attitude_msg = msg
            self.attitude_t_s = t_s
            self._has_quaternion = True
        elif kind == "ATTITUDE" and not self._has_quaternion:
            self.attitude = codec.attitude_from_message(msg)
            self.attitude_t_s = t_s
        elif kind == "GLOBAL_POSITION_INT":
            self._position_msg = msg
            self.position_t_s = t_s
        elif kind == "VFR_HUD":
            self._air_msg = msg
            self.air_t_s = t_s
        elif kind == "HOME_POSITION":
            self.home = codec.home_position_from_message(msg)
        elif kind in ("WIND_COV", "WIND"):
            self.wind_ned_mps = (self.dialect or dialects.PX4).wind_from_message(msg)
            self.wind_t_s = t_s
        elif kind == "NAMED_VALUE_FLOAT":
            value = codec.sigma_from_message(msg)
            if value is not None and math.isfinite(value):
                self.sigma, self.sigma_t_s = value, t_s
        elif kind == "PARAM_VALUE":
            name = msg.param_id
            if isinstance(name, (bytes, bytearray)):
                name = bytes(name).decode("ascii", "replace")
            name = str(name).split("\x00", 1)[0]
            value = float(msg.param_value)
            if name and math.isfinite(value) and (name in self.params or len(self.params) < 2000):
                self.params[name] = value
        elif kind == "STATUSTEXT":
            text = msg.text
            if isinstance(text, (bytes, bytearray)):
                text = bytes(text).decode("ascii", "replace")
            line = "".join(c if c.isprintable() else "?" for c in str(text).split("\x00", 1)[0])
            if len(self.statustexts) < 1000:
                self.statustexts.append((t_s, line))
            log.info("%s: %s", self.name, line)

    # --- what the bridge knows ---------------------------------------------------------------

    @property
    def attitude(self) -> codec.AttitudeReading | None:
        """The last attitude heard (ATTITUDE_QUATERNION, or ATTITUDE without it), or None."""
        msg = self._attitude_msg
        if msg is not None:
            self._attitude_msg = None
            self._attitude = codec.attitude_quaternion_from_message(msg)  # checked on arrival
        return self._attitude

    @attitude.setter
    def attitude(self, value: codec.AttitudeReading | None) -> None:
        self._attitude, self._attitude_msg = value, None

    @property
    def position(self) -> codec.GlobalPosition | None:
        """The last GLOBAL_POSITION_INT heard, decoded, or None."""
        msg = self._position_msg
        if msg is not None:
            self._position_msg = None
            self._position = codec.global_position_from_message(msg)
        return self._position

    @position.setter
    def position(self, value: codec.GlobalPosition | None) -> None:
        self._position, self._position_msg = value, None

    @property
    def air(self) -> codec.AirData | None:
        """The last VFR_HUD heard, decoded, or None."""
        msg = self._air_msg
        if msg is not None:
            self._air_msg = None
            self._air = codec.vfr_hud_from_message(msg)
        return self._air

    @air.setter
    def air(self, value: codec.AirData | None) -> None:
        self._air, self._air_msg = value, None

    def alive(self, t_s: float) -> bool:
        """A HEARTBEAT within the heartbeat timeout."""
        return t_s - self.last_heartbeat_t_s <= self.timing.heartbeat_timeout_s

    def state(self, t_s: float, origin: GeodeticOrigin) -> VehicleState | None:
        """The vehicle's state in the local NED of `origin`, or None when any part is missing,
        older than the telemetry timeout, or not finite (stale telemetry never makes a setpoint)."""
        oldest = min(self.attitude_t_s, self.position_t_s, self.air_t_s)
        if t_s - oldest > self.timing.telemetry_timeout_s:
            return None  # also when any part was never heard (its time is -inf)
        attitude, position, air = self.attitude, self.position, self.air
        if attitude is None or position is None or air is None:
            return None
        try:
            st = codec.vehicle_state_from_telemetry(t_s, attitude, position, air, origin)
        except (ValueError, codec.CodecError):
            return None
        return st if st.is_finite() else None

    def wind_estimate(self, t_s: float, state: VehicleState | None) -> np.ndarray | None:
        """The wind to fly with: the autopilot's (WIND_COV / WIND) while fresh (within
        WIND_TIMEOUT_S), else the bridge's own low-passed wind triangle from `state` (ground
        velocity, heading, airspeed), else None. `wind_source` says which."""
        if state is not None:
            tri = self._wind_triangle.update(
                t_s, state.vel_ned_mps, state.R_ned_frd, state.airspeed_mps
            )
        else:
            tri = self._wind_triangle.estimate
        if self.wind_ned_mps is not None and t_s - self.wind_t_s <= WIND_TIMEOUT_S:
            self.wind_source = "autopilot"
            return self.wind_ned_mps
        self.wind_source = "none" if tri is None else "wind_triangle"
        return tri

    def fresh_sigma(self, t_s: float) -> float | None:
        """The last field reading if it is within the telemetry timeout."""
        if self.sigma is None or t_s - self.sigma_t_s > self.timing.telemetry_timeout_s:
            return None
        return self.sigma
