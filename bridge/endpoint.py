"""The vehicle side of the MAVLink link: speaks for an autopilot (controllers.types.Autopilot) the
way PX4 fixed-wing (or ArduPlane) does, byte in, byte out, on the caller's clock.

Contract (DESIGN.md section 7):
- HEARTBEAT at 1 Hz from component 1 in the autopilot's dialect (bridge/dialects.py), and once
  more right after a mode change, so that a client sees the new mode without waiting a second.
- Telemetry streams at settable rates (DEFAULT_RATES_HZ; SET_MESSAGE_INTERVAL changes them):
  ATTITUDE_QUATERNION, ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, VFR_HUD, SYS_STATUS,
  GPS_RAW_INT, HOME_POSITION, EXTENDED_SYS_STATE, and the field reading at the aircraft position as
  NAMED_VALUE_FLOAT "sigma" (when a field or a sensor is given; its stream is NAMED_VALUE_FLOAT's
  id): the sensor's reading (`Sensor.read`, with its noise and reading rate) when there is one,
  else the field's exact value.
- Links: link 0 (the offboard link, `poll`'s frames) and any link opened with `open_link` (a
  ground station's, out of `take_link_frames`) each have their own stream rates, schedules and
  sequence numbers, as PX4 keeps them per mavlink instance and ArduPilot per channel: a
  SET_MESSAGE_INTERVAL or REQUEST_MESSAGE changes or answers only the link it came in on (MAVLink's
  message-rates guide: "The interval set by this command only applies to the link (connection)
  the command was received on"). Every link starts at the same rates; HEARTBEAT and STATUSTEXT go
  on every link.
- Commands, in COMMAND_LONG or COMMAND_INT, each answered by COMMAND_ACK to its sender:
  DO_SET_MODE (also the SET_MODE message, acknowledged as DO_SET_MODE the way ArduPilot does),
  COMPONENT_ARM_DISARM, REQUEST_MESSAGE (AUTOPILOT_VERSION and any streamed message),
  SET_MESSAGE_INTERVAL (param2 interval in us; 0 restores the default, -1 stops the stream).
  Everything else: MAV_RESULT_UNSUPPORTED.
- Parameters: PARAM_REQUEST_LIST, PARAM_REQUEST_READ (by name or index) and PARAM_SET on the
  autopilot's own parameters, answered with PARAM_VALUE (MAV_PARAM_TYPE_REAL32). A PARAM_SET
  outside the bounds the autopilot publishes for the parameter (ParamSpec minimum and maximum),
  or refused by the autopilot, is answered with the unchanged value, as the parameter protocol
  specifies and PX4 and ArduPilot do, and counted (`params_refused`).
- SET_ATTITUDE_TARGET: taken when addressed to this system (or broadcast, system 0) and this
  component (or 0), as PX4 does. Rejected whole and counted: any non-finite field, used or
  ignored; a used part out of range (a body rate beyond RATE_REJECT_FACTOR times the airframe's
  limit, thrust outside MAVLink's [-1, 1], a quaternion whose norm is not 1 within
  QUAT_NORM_TOLERANCE), since such a value is garbage rather than an aggressive command. Otherwise
  body rates are clamped to the airframe's limits and thrust to [0, 1] (no reverse thrust), and
  the autopilot decides (it knows its mode and personality).
- STATUSTEXT, in the datagram of the HEARTBEAT that shows the new mode, for a mode change out
  of the external mode: by itself (the setpoint-loss failsafe, WARNING), at the request of the
  system whose setpoints it was flying (a release, INFO: "Released by system 200: OFFBOARD to
  AUTO.LOITER") or of any other (a takeover by a ground station or a pilot, NOTICE: "Taken over
  by system 255: ...").
- Messages and commands for another system or component are ignored (counted).
- MAVLink 2 signing, when a 32-byte key is given: everything sent is signed, and unsigned or
  wrongly signed input is dropped (counted as parse errors), as DESIGN.md section 7 asks of both
  ends. `persist_signing(path)` keeps the signing state (bridge/signing.py) in a file across
  restarts, so that frames signed before a restart are refused after it.

Each link's stream rates and schedules, and the HEARTBEAT's, are bridge/streams.py's
`LinkStreams`, and the parameter protocol bridge/param_protocol.py's `ParameterServer`; this
module holds what the messages carry and the handling of what comes in.

`receive()` never raises, whatever the bytes; `poll()` never raises either. Time comes only from
the `t_s` arguments (seconds since the vehicle booted).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Protocol

import numpy as np

from bridge import codec, dialects
from bridge.dialects import Dialect
from bridge.mavlink import AUTOPILOT_COMPID, MavlinkStream, mavlink, message_id
from bridge.param_protocol import ParameterServer
from bridge.signing import (
    SigningState,
    SigningStateError,
    load_signing_state,
    save_signing_state,
)
from bridge.streams import LinkStreams, Stream, interval_s
from controllers.geodesy import GeodeticOrigin
from controllers.types import (
    AttitudeTarget,
    Autopilot,
    AutopilotStatus,
    FlightMode,
    ParamSpec,
    VehicleState,
)

log = logging.getLogger(__name__)


DEFAULT_RATES_HZ: dict[str, float] = {
    "ATTITUDE_QUATERNION": 25.0,
    "ATTITUDE": 20.0,
    "LOCAL_POSITION_NED": 25.0,
    "GLOBAL_POSITION_INT": 25.0,
    "VFR_HUD": 10.0,
    "NAMED_VALUE_FLOAT": 10.0,  # sigma
    "GPS_RAW_INT": 5.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "HOME_POSITION": 0.5,
}
WIND_RATE_HZ = 2.0
"""The wind estimate's stream (WIND_COV for PX4, WIND for ArduPilot: the dialect's), Hz."""
"""Default telemetry rates in Hz, by message name; 0 or None means off."""

FIRMWARE_VERSION = (0, 1, 0)
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
)
UID_BASE = 0x534F_3300_0000_0000  # "SO3", then the system id

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

RATE_REJECT_FACTOR = 10.0
"""A body-rate setpoint beyond this many times the airframe's limit is rejected, not clamped."""
QUAT_NORM_TOLERANCE = 0.1
"""A used attitude quaternion must have a norm within 1 +- this."""

_ID_HEARTBEAT = message_id("HEARTBEAT")
_UNREAD = object()  # (poll: the autopilot's state not read yet)
_ID_AUTOPILOT_VERSION = message_id("AUTOPILOT_VERSION")

Field = Callable[[np.ndarray], np.ndarray]


class Sensor(Protocol):
    """What the endpoint reads the field through: a reading at the vehicle's time t_s and
    position (3,), as the vehicle's sensor gives it (aircraft/sensor.py's FieldSensor, with its
    noise and reading rate, or a real sensor's driver)."""

    def read(self, t_s: float, pos_ned_m: np.ndarray) -> float: ...


@dataclass(slots=True)
class EndpointCounters:
    """What the endpoint has seen and done, for logs, tests and SYS_STATUS errors_comm."""

    messages_received: int = 0
    parse_errors: int = 0
    handler_errors: int = 0
    ignored_other_target: int = 0
    setpoints_received: int = 0
    setpoints_nonfinite: int = 0
    setpoints_out_of_range: int = 0
    setpoints_accepted: int = 0
    setpoints_refused: int = 0
    commands_received: int = 0
    commands_unsupported: int = 0
    params_unknown: int = 0
    params_refused: int = 0  # PARAM_SET outside the published bounds, or refused by the autopilot
    telemetry_skipped: int = 0
    messages_sent: int = 0

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class _Command:
    command: int
    params: tuple[float, float, float, float, float, float, float]
    src_system: int
    src_component: int


class VehicleEndpoint:
    """MAVLink endpoint of one vehicle (see the module docstring).

    Args:
        autopilot: the autopilot it speaks for (aircraft.flight_stack.FlightStack in SITL).
        sysid: MAVLink system id of the vehicle (1..255).
        compid: its component id (1, the autopilot).
        field: sigma at local NED positions, (..., 3) -> (...), read exactly at every
            NAMED_VALUE_FLOAT; None (and no sensor) sends no "sigma".
        sensor: the vehicle's field sensor (`Sensor`: its reading at the poll's time and the
            aircraft's position), sampled for "sigma" instead of `field` when given.
        home: the geodetic home, which is the origin of the autopilot's local NED frame
            (LOCAL_POSITION_NED and HOME_POSITION x, y, z are relative to it). None takes the
            aircraft's first reported position, at its reported local position.
        rates_hz: telemetry rates by message name, overriding DEFAULT_RATES_HZ (0 or None: off).
        dialect: the wire dialect; by default the autopilot's personality's.
        signing_key: a 32-byte MAVLink 2 signing key; None for no signing.
        signing_timestamp: the first signing timestamp (10 us units since 2015-01-01), from the
            caller's clock (0 in lockstep; peers then move it forward).
        extra_params: read-only parameters published after the autopilot's own (what the
            vehicle is, e.g. its stall airspeed); a PARAM_SET of one is refused.
        datagrams: each `receive` call carries one whole datagram (UDP): a frame cut short at
            its end is discarded rather than joined to the next (bridge/transport.py's
            `carries_datagrams` tells); False for a byte stream (serial, TCP).
    """

    def __init__(
        self,
        autopilot: Autopilot,
        sysid: int,
        *,
        compid: int = AUTOPILOT_COMPID,
        field: Field | None = None,
        sensor: Sensor | None = None,
        home: GeodeticOrigin | None = None,
        rates_hz: Mapping[str, float | None] | None = None,
        dialect: Dialect | None = None,
        signing_key: bytes | None = None,
        signing_timestamp: int = 0,
        datagrams: bool = False,
        extra_params: Sequence[ParamSpec] = (),
    ) -> None:
        if not (isinstance(sysid, int) and 1 <= sysid <= 255):
            raise ValueError(f"system id must be an integer in [1, 255], got {sysid!r}")
        self.autopilot = autopilot
        self.sysid = sysid
        self.compid = compid
        self.field = field
        self.sensor = sensor
        self.dialect = dialect or dialects.dialect_for(autopilot.personality)
        self.stream = MavlinkStream(sysid, compid)
        self.datagrams = bool(datagrams)
        if signing_key is not None:
            self.stream.enable_signing(signing_key, signing_timestamp)
        self.counters = EndpointCounters()

        if home is None:
            s0 = autopilot.state()
            self.home = GeodeticOrigin(s0.lat_deg, s0.lon_deg, s0.alt_msl_m)
            self.home_pos_ned_m = np.array(s0.pos_ned_m, dtype=float)
        else:
            self.home = home
            self.home_pos_ned_m = np.zeros(3)

        # the rates every link starts with (`rates_hz` over the defaults), each link's streams
        start: dict[int, Stream] = {}
        for name, hz in DEFAULT_RATES_HZ.items():
            start[message_id(name)] = Stream(name, hz, interval_s(hz))
        # the autopilot's wind estimate, in its dialect's message, when it has one
        self._wind_name = self.dialect.wind_message
        if callable(getattr(autopilot, "wind_estimate_ned_mps", None)):
            start[message_id(self._wind_name)] = Stream(
                self._wind_name, WIND_RATE_HZ, interval_s(WIND_RATE_HZ)
            )
        self._schedule = LinkStreams(start)
        self._seq: dict[int, int] = {}  # the next sequence number of each link but 0
        for name, hz in (rates_hz or {}).items():
            self.set_rate_hz(name, hz)
        self._replies: list[tuple[str, dict, int]] = []  # (message, fields, link)
        self._link = 0  # the link the message being handled came in on (`receive`'s link)
        self._side: list[tuple[int, bytes]] = []  # encoded replies for links other than 0
        self._failsafes_seen = 0  # failsafes already announced by STATUSTEXT
        self._notes: list[tuple[int, str]] = []  # STATUSTEXTs for the next HEARTBEAT's datagram
        self._offboard_sysid: int | None = None  # the system whose setpoints it last took

        self._state_path = None  # persist_signing: the signing state file, its period, next save
        self._state_every_s = 1.0
        self._state_due_s = -math.inf
        self._state_error = ""

        self._params = ParameterServer(autopilot, extra_params, self.counters, sysid)

    # ------------------------------------------------------------------------- signing state

    def persist_signing(self, path, *, every_s: float = 1.0) -> SigningState | None:
        """Keep the signing state in `path` across restarts: take up what is saved there now
        (the own timestamps go on above it, a frame signed before is refused as a replay; a
        damaged file gives bridge.signing's safe fallback), write it back at once (so that a
        file that cannot be written is found now, not after the first frame), then save it
        every `every_s` of the `t_s` clock from `poll` and at `save_signing_state`. Returns
        what was taken up (None: nothing saved yet). ValueError without a signing key;
        SigningStateError, naming the file and the reason, if it exists but cannot even be
        looked at, or cannot be written (nothing is kept then)."""
        if self.stream.signing_state() is None:
            raise ValueError("persist_signing needs a signing key")
        if not (math.isfinite(every_s) and every_s > 0.0):
            raise ValueError(f"every_s must be positive, got {every_s!r}")
        state = load_signing_state(path)
        if state is not None:
            self.stream.restore_signing_state(state)
        save_signing_state(path, self.stream.signing_state(), durable=True)
        self._state_path = path
        self._state_every_s = float(every_s)
        self._state_due_s = -math.inf
        return state

    def save_signing_state(self, *, durable: bool = True) -> bool:
        """Write the signing state to the file of `persist_signing` now; False (logged once) if
        it cannot be written, or if there is no such file."""
        state = self.stream.signing_state()
        if self._state_path is None or state is None:
            return False
        try:
            save_signing_state(self._state_path, state, durable=durable)
        except SigningStateError as exc:
            if str(exc) != self._state_error:
                log.warning("vehicle %d: %s", self.sysid, exc)
            self._state_error = str(exc)
            return False
        self._state_error = ""
        return True

    # ---------------------------------------------------------------------------------- rates

    def open_link(self, link: int) -> None:
        """Stream telemetry and HEARTBEAT on `link` (>= 1; link 0 always streams), out of
        `take_link_frames`, at the rates every link starts with; its own SET_MESSAGE_INTERVAL
        changes only its own rates. A link that is not open gets only the answers to what it
        sent. Opening an open link changes nothing."""
        if isinstance(link, bool) or not isinstance(link, int) or link < 1:
            raise ValueError(f"link must be an integer >= 1 (0 is the offboard link), got {link!r}")
        self._schedule.open_link(link)

    def set_rate_hz(self, name: str, rate_hz: float | None, *, link: int | None = None) -> None:
        """Set a telemetry rate by message name; 0 or None stops it. On `link` alone, or (None)
        on every open link and on those opened later. KeyError naming the streams if `name` is
        not one, or naming the link if it is not open; ValueError for a negative or non-finite
        rate."""
        schedule = self._schedule
        try:
            mid = message_id(name)
        except KeyError:
            mid = None
        if mid is None or not schedule.is_stream(mid):
            raise KeyError(
                f"{name!r} is not a telemetry stream; streams: {', '.join(DEFAULT_RATES_HZ)}"
            )
        if link is not None and link not in schedule.links:
            raise KeyError(f"link {link!r} is not open")
        if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz >= 0):
            raise ValueError(f"rate of {name} must be >= 0 Hz, got {rate_hz}")
        schedule.set_rate(mid, rate_hz, link)

    @property
    def rates_hz(self) -> dict[str, float]:
        """Current telemetry rates of the offboard link (0) by message name (0 when off)."""
        return self.link_rates_hz(0)

    def link_rates_hz(self, link: int) -> dict[str, float]:
        """Current telemetry rates of an open link by message name (0 when off)."""
        return self._schedule.link_rates_hz(link)

    # ---------------------------------------------------------------------------------- input

    def receive(self, data: bytes, t_s: float, *, link: int = 0) -> None:
        """Parse bytes from a link (one datagram when `datagrams`) and act on every complete
        message; what answers them (COMMAND_ACK, PARAM_VALUE, AUTOPILOT_VERSION) goes back on
        the same `link`: 0 is the one `poll` returns, any other comes out of
        `take_link_frames` (a ground-station link). Never raises."""
        self._link = int(link)
        try:
            before = self.stream.parse_errors
            msgs = self.stream.parse(data, datagram=self.datagrams)
            self.counters.parse_errors += self.stream.parse_errors - before
        except Exception:  # noqa: BLE001 - MavlinkStream.parse does not raise; belt and braces
            self.counters.parse_errors += 1
            return
        for msg in msgs:
            self.counters.messages_received += 1
            try:
                self._dispatch(msg, float(t_s))
            except Exception as exc:  # noqa: BLE001 - nothing a peer sends may crash the endpoint
                self.counters.handler_errors += 1
                log.warning(
                    "vehicle %d: %s from %d/%d not handled: %s: %s",
                    self.sysid,
                    msg.get_type(),
                    msg.get_srcSystem(),
                    msg.get_srcComponent(),
                    type(exc).__name__,
                    exc,
                )

    def _addressed(self, target_system: int, target_component: int) -> bool:
        ok = int(target_system) in (0, self.sysid) and int(target_component) in (0, self.compid)
        if not ok:
            self.counters.ignored_other_target += 1
        return ok

    def _dispatch(self, msg, t_s: float) -> None:
        kind = msg.get_type()
        if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid:
            return  # our own traffic echoed back
        if kind == "SET_ATTITUDE_TARGET":
            if self._addressed(msg.target_system, msg.target_component):
                self._on_setpoint(msg, t_s)
        elif kind == "COMMAND_LONG":
            if self._addressed(msg.target_system, msg.target_component):
                p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6)
                self._on_command(_command(msg, (*p, msg.param7)), t_s)
        elif kind == "COMMAND_INT":
            if self._addressed(msg.target_system, msg.target_component):
                p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
                self._on_command(_command(msg, p), t_s)
        elif kind == "SET_MODE":
            if self._addressed(msg.target_system, 0):
                self._on_set_mode(msg, t_s)
        elif kind == "PARAM_REQUEST_LIST":
            if self._addressed(msg.target_system, msg.target_component):
                self._reply_params(self._params.request_list())
        elif kind == "PARAM_REQUEST_READ":
            if self._addressed(msg.target_system, msg.target_component):
                self._reply_params(self._params.read(msg))
        elif kind == "PARAM_SET":
            if self._addressed(msg.target_system, msg.target_component):
                self._reply_params(self._params.set(msg))

    def _reply_params(self, values: Iterable[dict]) -> None:
        """PARAM_VALUEs (their fields) back on the link the request came in on."""
        for fields in values:
            self._replies.append(("PARAM_VALUE", fields, self._link))

    # ------------------------------------------------------------------------------ setpoints

    def _on_setpoint(self, msg, t_s: float) -> None:
        self.counters.setpoints_received += 1
        if not codec.attitude_target_all_finite(msg):
            self.counters.setpoints_nonfinite += 1
            log.debug("vehicle %d: non-finite SET_ATTITUDE_TARGET rejected", self.sysid)
            return
        target = codec.attitude_target_from_message(msg)
        rates, quat = target.rate_frd_rps, target.quat_wxyz
        lim = np.asarray(self.autopilot.max_rate_frd_rps(), dtype=float)
        why = None
        if rates is not None:  # (finite here: checked on Python floats, as numpy would)
            r, lims = rates.tolist(), lim.tolist()
        if rates is not None and any(
            abs(v) > RATE_REJECT_FACTOR * m for v, m in zip(r, lims, strict=True)
        ):
            why = (
                f"body rates {rates.tolist()} rad/s beyond {RATE_REJECT_FACTOR:g} x {lim.tolist()}"
            )
        elif target.thrust is not None and not -1.0 <= target.thrust <= 1.0:
            why = f"thrust {target.thrust:g} outside [-1, 1]"
        elif quat is not None and abs(math.sqrt(quat.dot(quat)) - 1.0) > QUAT_NORM_TOLERANCE:
            # (np.linalg.norm of a float vector is sqrt(x.dot(x)): the same bits)
            why = f"quaternion {quat.tolist()} is not a unit quaternion"
        if why is not None:
            self.counters.setpoints_out_of_range += 1
            log.debug("vehicle %d: SET_ATTITUDE_TARGET rejected: %s", self.sysid, why)
            return
        if rates is not None:  # np.clip(rates, -lim, lim) on floats: min(max(v, -m), m)
            clamped = []
            for v, m in zip(r, lims, strict=True):
                v = -m if -m > v else v
                clamped.append(m if m < v else v)
            rates = np.array(clamped)
        thrust = target.thrust  # min(max(thrust, 0.0), 1.0)
        if thrust is not None:
            thrust = 0.0 if 0.0 > thrust else thrust
            thrust = 1.0 if 1.0 < thrust else thrust
        # trusted: the rates are a new array of the clamped (finite) floats, the quaternion the
        # decoded target's read-only one, the thrust a float; nothing else holds them
        target = AttitudeTarget.trusted(rates, target.quat_wxyz, thrust)
        if self.autopilot.offer_setpoint(target, t_s):
            self.counters.setpoints_accepted += 1
            self._offboard_sysid = msg.get_srcSystem()
        else:
            self.counters.setpoints_refused += 1

    # ------------------------------------------------------------------------------- commands

    def _on_command(self, cmd: _Command, t_s: float) -> None:
        self.counters.commands_received += 1
        handler = {
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
        }.get(cmd.command)
        if handler is None:
            self.counters.commands_unsupported += 1
            result = UNSUPPORTED
        else:
            try:
                result = handler(cmd, t_s)
            except Exception as exc:  # noqa: BLE001 - the sender still gets its answer
                self.counters.handler_errors += 1
                log.warning("vehicle %d: command %d failed: %s", self.sysid, cmd.command, exc)
                result = FAILED
        self._ack(cmd.command, result, cmd.src_system, cmd.src_component)

    def _ack(self, command: int, result: int, to_system: int, to_component: int) -> None:
        self._replies.append(
            (
                "COMMAND_ACK",
                dict(
                    command=int(command),
                    result=int(result),
                    progress=0,
                    result_param2=0,
                    target_system=int(to_system),
                    target_component=int(to_component),
                ),
                self._link,
            )
        )

    def _request_mode(self, mode: FlightMode | None, t_s: float, src_system: int) -> int:
        if mode is None:
            return DENIED
        status = self._safe(self.autopilot.status)
        before = None if status is None else status.mode
        if not self.autopilot.request_mode(mode, t_s):
            return self.dialect.mode_rejected_result
        if before is FlightMode.EXTERNAL and mode is not FlightMode.EXTERNAL:
            self._notes.append(self._leave_note(mode, int(src_system)))
        return ACCEPTED

    def _leave_note(self, mode: FlightMode, src_system: int) -> tuple[int, str]:
        """(severity, text) of the STATUSTEXT for a request that took the vehicle out of its
        external mode: from the system whose setpoints it was flying, a release (the offboard
        controller hands it back); from any other (a ground station, a pilot), a takeover."""
        d = self.dialect
        change = f"{d.external_name} to {d.flight_mode_name(mode)}"
        if src_system == self._offboard_sysid:
            return (mavlink.MAV_SEVERITY_INFO, f"Released by system {src_system}: {change}")
        return (mavlink.MAV_SEVERITY_NOTICE, f"Taken over by system {src_system}: {change}")

    def _cmd_set_mode(self, cmd: _Command, t_s: float) -> int:
        p1, p2, p3 = cmd.params[:3]
        mode = self.dialect.mode_from_do_set_mode(p1, p2, p3)
        return self._request_mode(mode, t_s, cmd.src_system)

    def _on_set_mode(self, msg, t_s: float) -> None:
        mode = None
        if int(msg.base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            mode = self.dialect.mode_from_custom_mode(int(msg.custom_mode))
        result = self._request_mode(mode, t_s, msg.get_srcSystem())
        self._ack(mavlink.MAV_CMD_DO_SET_MODE, result, msg.get_srcSystem(), msg.get_srcComponent())

    def _cmd_arm(self, cmd: _Command, t_s: float) -> int:
        p1 = float(cmd.params[0])
        if p1 not in (0.0, 1.0):
            return DENIED
        ok = self.autopilot.request_arm(p1 == 1.0, t_s)
        return ACCEPTED if ok else self.dialect.mode_rejected_result

    def _cmd_request_message(self, cmd: _Command, t_s: float) -> int:
        mid = _as_int(cmd.params[0])
        if mid == _ID_AUTOPILOT_VERSION:
            self._replies.append(
                ("AUTOPILOT_VERSION", self._autopilot_version_fields(), self._link)
            )
            return ACCEPTED
        if mid == _ID_HEARTBEAT:
            self._schedule.heartbeat_now()  # (every link's: they share the HEARTBEAT's schedule)
            return ACCEPTED
        if mid is not None and self._schedule.is_stream(mid):
            self._schedule.request_once(self._link, mid)  # on the requester's link only
            return ACCEPTED
        return DENIED

    def _cmd_set_interval(self, cmd: _Command, t_s: float) -> int:
        """The interval of one stream on the link the command came in on (and no other: MAVLink's
        message-rates guide, and PX4 and ArduPilot keep rates per mavlink instance or channel).
        A link that is not open streams nothing: DENIED."""
        mid, interval_us = _as_int(cmd.params[0]), float(cmd.params[1])
        return ACCEPTED if self._schedule.set_interval_us(self._link, mid, interval_us) else DENIED

    def _autopilot_version_fields(self) -> dict:
        major, minor, patch = FIRMWARE_VERSION
        return dict(
            capabilities=CAPABILITIES,
            flight_sw_version=(major << 24) | (minor << 16) | (patch << 8),  # type 0: development
            middleware_sw_version=0,
            os_sw_version=0,
            board_version=0,
            flight_custom_version=[0] * 8,
            middleware_custom_version=[0] * 8,
            os_custom_version=[0] * 8,
            vendor_id=0,
            product_id=0,
            uid=UID_BASE | self.sysid,
            uid2=[0] * 18,
        )

    # --------------------------------------------------------------------------------- output

    def poll(self, t_s: float) -> list[bytes]:
        """The encoded messages due at t_s on the offboard link (0): replies first, then
        HEARTBEAT and telemetry. What is due on the other links (their replies, and for an open
        link its HEARTBEAT and its own telemetry) is encoded here too, for `take_link_frames`."""
        t = float(t_s)
        if self._state_path is not None and t >= self._state_due_s:
            self._state_due_s = t + self._state_every_s
            self.save_signing_state(durable=False)
        out: list[tuple[str, dict]] = []
        for name, fields, link in self._replies:
            if link == 0:
                out.append((name, fields))
            else:
                frame = self._encode_on(link, name, fields)
                if frame is not None:
                    self._side.append((link, frame))
        self._replies.clear()
        status = self._safe(self.autopilot.status)
        if status is None:
            status = AutopilotStatus(crashed=True)
        notes = self._mode_notes(status)
        schedule = self._schedule
        heartbeat = None
        if schedule.due_heartbeat(t, status.mode):
            heartbeat = self._heartbeat_fields(status)
            out.append(("HEARTBEAT", heartbeat))
        streams = schedule.links[0].streams
        due = schedule.due(t, schedule.links[0])
        state = _UNREAD
        sent: dict[int, dict | None] = {}  # this poll's telemetry fields, for the other links
        if due:
            state = self._safe(self.autopilot.state)
            ms = _boot_ms(t)
            for mid in due:
                name = streams[mid].name
                fields = sent[mid] = self._telemetry(name, state, status, t, ms)
                if fields is not None:
                    out.append((name, fields))
        if not out and not schedule.others and not schedule.once_closed:
            return []
        frames = []
        encode = self.stream.encode
        noted: list[tuple[int, str]] = []  # the STATUSTEXTs that went with link 0's HEARTBEAT
        for name, fields in out:
            try:
                frame = encode(name, fields)
                if notes and name == "HEARTBEAT":
                    # the STATUSTEXTs ride in the HEARTBEAT's datagram, which announces the
                    # new mode: the link carries no datagram more than before
                    for note in notes:
                        frame += encode("STATUSTEXT", codec.statustext_fields(*note))
                    self.counters.messages_sent += len(notes)
                    self._failsafes_seen = status.failsafes
                    self._notes.clear()
                    noted, notes = notes, []
                frames.append(frame)
            except Exception as exc:  # noqa: BLE001 - a bad value must not stop the others
                self.counters.telemetry_skipped += 1
                log.debug("vehicle %d: %s not encoded: %s", self.sysid, name, exc)
        self.counters.messages_sent += len(frames)
        if schedule.others or schedule.once_closed:
            self._poll_others(t, status, heartbeat, noted, sent, state)
        return frames

    def _poll_others(self, t, status, heartbeat, noted, sent, state) -> None:
        """Each open link but 0: the HEARTBEAT of this poll (with the STATUSTEXTs link 0's
        carried) and the telemetry due on its own schedule, fields computed once per poll for
        every link (`sent`); then what REQUEST_MESSAGE asked for on links that are not open."""
        ms = _UNREAD
        schedule = self._schedule
        for link, ln in [*schedule.others, *((k, None) for k in schedule.once_closed)]:
            if ln is None:
                due = schedule.once_closed.pop(link)
            else:
                due = schedule.due(t, ln)
                if heartbeat is not None:
                    frame = self._encode_on(link, "HEARTBEAT", heartbeat, noted)
                    if frame is not None:
                        self._side.append((link, frame))
            for mid in due:
                if mid not in sent:
                    if state is _UNREAD:
                        state = self._safe(self.autopilot.state)
                    if ms is _UNREAD:
                        ms = _boot_ms(t)
                    sent[mid] = self._telemetry(schedule.name(mid), state, status, t, ms)
                fields = sent[mid]
                if fields is not None:
                    frame = self._encode_on(link, schedule.name(mid), fields)
                    if frame is not None:
                        self._side.append((link, frame))

    def _encode_on(self, link: int, name: str, fields: dict, notes=()) -> bytes | None:
        """A message for a link other than 0, encoded with that link's own sequence numbers (each
        link counts its own, as each PX4 mavlink instance and ArduPilot channel does), and any
        STATUSTEXTs in its datagram; None (counted) if it cannot be encoded."""
        mav = self.stream.mav
        own = mav.seq
        mav.seq = self._seq.get(link, 0)
        try:
            frame = self.stream.encode(name, fields)
            for note in notes:
                frame += self.stream.encode("STATUSTEXT", codec.statustext_fields(*note))
        except Exception as exc:  # noqa: BLE001 - a bad value must not stop the others
            self.counters.telemetry_skipped += 1
            log.debug("vehicle %d: %s not encoded: %s", self.sysid, name, exc)
            return None
        finally:
            self._seq[link] = mav.seq
            mav.seq = own
        return frame

    def take_link_frames(self) -> list[tuple[int, bytes]]:
        """The frames for links other than 0, (link, frame), since the last call (encoded by
        `poll`): the answers to what each link sent, and for an open link its HEARTBEAT,
        STATUSTEXTs and telemetry; the caller sends each on its link."""
        out, self._side = self._side, []
        return out

    def _mode_notes(self, status: AutopilotStatus) -> list[tuple[int, str]]:
        """(severity, text) of each STATUSTEXT due: a mode change the vehicle made by itself
        (the setpoint-loss failsafe), as PX4 and ArduPlane announce theirs, and the requests
        that took it out of its external mode (`_leave_note`: a takeover or a release). They go
        out with the next HEARTBEAT (at once: the mode changed), on every link."""
        notes = list(self._notes)
        if status.failsafes > self._failsafes_seen:
            notes.append((mavlink.MAV_SEVERITY_WARNING, self.dialect.failsafe_text(status.mode)))
        return notes

    def _safe(self, fn):
        try:
            return fn()
        except Exception as exc:  # noqa: BLE001 - an autopilot fault must not stop the link
            self.counters.handler_errors += 1
            log.warning("vehicle %d: %s failed: %s", self.sysid, fn.__name__, exc)
            return None

    def _heartbeat_fields(self, status: AutopilotStatus) -> dict:
        failsafe = bool(status.extra.get("failsafe_active", False))
        sys_status = dialects.system_status(status.armed, status.crashed, failsafe)
        return self.dialect.heartbeat_fields(status.mode, status.armed, sys_status)

    def _telemetry(
        self,
        name: str,
        state: VehicleState | None,
        status: AutopilotStatus,
        t: float,
        ms: int | None = None,
    ) -> dict | None:
        """The fields of stream `name` at t (`ms`: t as time_boot_ms, None to work it out);
        None when skipped (counted), or when there is nothing to send."""
        try:
            if ms is None:
                ms = codec.time_boot_ms(t)  # (raises CodecError for a t that has none)
            if name == "SYS_STATUS":
                return codec.sys_status_fields(
                    healthy=not status.crashed, errors_comm=self.counters.parse_errors
                )
            if name == "EXTENDED_SYS_STATE":
                return codec.extended_sys_state_fields(in_air=not status.crashed)
            if name == "HOME_POSITION":
                h = self.home
                return codec.home_position_fields(
                    h.lat_deg, h.lon_deg, h.alt_m, self.home_pos_ned_m, codec.time_usec(t)
                )
            if state is None:
                raise codec.CodecError("no state")
            if name == "ATTITUDE_QUATERNION":
                return codec.attitude_quaternion_fields(state, ms)
            if name == "ATTITUDE":
                return codec.attitude_fields(state, ms)
            if name == "LOCAL_POSITION_NED":
                return codec.local_position_ned_fields(state, ms)
            if name == "GLOBAL_POSITION_INT":
                return codec.global_position_int_fields(state, ms, self.home.alt_m)
            if name == "VFR_HUD":
                return codec.vfr_hud_fields(state)
            if name == "GPS_RAW_INT":
                return codec.gps_raw_int_fields(state, codec.time_usec(t))
            if name == self._wind_name:
                wind = self.autopilot.wind_estimate_ned_mps()
                if wind is None:
                    return None
                return self.dialect.wind_fields(wind, codec.time_usec(t), state.alt_msl_m)
            if name == "NAMED_VALUE_FLOAT":
                if self.sensor is not None:
                    sigma = float(self.sensor.read(t, np.asarray(state.pos_ned_m)))
                elif self.field is not None:
                    sigma = float(np.asarray(self.field(np.asarray(state.pos_ned_m))))
                else:
                    return None
                return codec.sigma_fields(sigma, ms)
        except (codec.CodecError, ValueError, TypeError) as exc:
            self.counters.telemetry_skipped += 1
            log.debug("vehicle %d: %s skipped: %s", self.sysid, name, exc)
        return None


def _boot_ms(t: float) -> int | None:
    """codec.time_boot_ms(t), None where it raises (each message's _telemetry then does)."""
    try:
        return codec.time_boot_ms(t)
    except codec.CodecError:
        return None


def _as_int(value: float) -> int | None:
    v = float(value)
    return int(v) if math.isfinite(v) and v == round(v) and 0 <= v < 2**24 else None


def _command(msg, params) -> _Command:
    return _Command(
        command=int(msg.command),
        params=tuple(float(p) for p in params),
        src_system=msg.get_srcSystem(),
        src_component=msg.get_srcComponent(),
    )
