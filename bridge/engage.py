"""The engage / release hand-over of one vehicle: `LinkHandover`, the commanding half of
`VehicleLink`, over bridge/identity.py's reading half.

It sends what the bridge sends (its HEARTBEAT, setpoints, commands, parameter and stream
requests) and runs the dialect's sequence:

- PX4 (OFFBOARD): stream setpoints for at least `stream_before_engage_s` (PX4 enters OFFBOARD
  only after setpoints above 2 Hz for more than 1 s), counted from the first setpoint actually
  sent and restarted by any gap longer than `stream_gap_s`; then COMMAND_LONG DO_SET_MODE
  OFFBOARD, resent every `command_retry_s`; engaged once the HEARTBEAT shows OFFBOARD. A refusal
  (DENIED, FAILED, UNSUPPORTED) fails at once; TEMPORARILY_REJECTED is retried until
  `engage_timeout_s`, and the failure then names it. The stream itself must be long enough
  within `engage_timeout_s` of the vehicle's first HEARTBEAT (on a lossy link the first ones
  may be lost; no setpoint can be sent before the dialect is known).
- ArduPilot (GUIDED): DO_SET_MODE GUIDED, then attitude targets (the quaternion's roll and pitch).
- A vehicle that leaves the external mode while engaged: back in its hold mode in a failsafe (the
  setpoint-loss failsafe: its HEARTBEAT's system_status CRITICAL, as PX4 and ArduPilot send) it
  is engaged again; in any other mode, or in its hold mode without a failsafe (a pilot or a
  ground station switched it), the link gives it up (FAILED, `overridden`, at `overridden_t_s`)
  and never commands it again, not even on release.
- Release: DO_SET_MODE back to the dialect's hold mode (PX4 AUTO.LOITER, ArduPlane LOITER), resent
  until an ACCEPTED COMMAND_ACK and a HEARTBEAT after it in the hold mode confirm it. A link that
  never asked for the external mode has nothing to undo and goes back to IDLE without a command.
- A vehicle restarted while engaging or engaged (bridge/identity.py tells) is engaged again from
  the start of its dialect's sequence; a link in `conflict` fails and is never commanded.

Time comes in as `t_s`; nothing here reads the wall clock.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable

from bridge import codec
from bridge.dialects import Dialect
from bridge.identity import LinkIdentity
from bridge.mavlink import AUTOPILOT_COMPID, MAVLINK_VERSION, MavlinkStream, mavlink, result_name
from bridge.telemetry import LinkTiming
from bridge.transport import Transport
from controllers.types import AttitudeTarget, FlightMode

log = logging.getLogger("bridge.link")  # one log for the whole link, whichever part speaks


class EngageState(enum.Enum):
    """Where a link is in its engage / release sequence."""

    IDLE = "idle"  # watching only
    STREAMING = "streaming"  # PX4: setpoints flowing before the mode request
    REQUESTED = "requested"  # DO_SET_MODE sent, waiting for the ACK and the HEARTBEAT
    ENGAGED = "engaged"
    RELEASING = "releasing"
    RELEASED = "released"
    FAILED = "failed"


class LinkHandover(LinkIdentity):
    """Sends to one vehicle and hands it over to the bridge and back (`engage`, `release`,
    `update`); `on_sent` gets (t_s, raw bytes) of every frame sent (setpoints, commands)."""

    def __init__(
        self,
        transport: Transport,
        name: str,
        *,
        stream: MavlinkStream | None = None,
        expected_sysid: int | None = None,
        dialect: Dialect | None = None,
        timing: LinkTiming | None = None,
        on_message: Callable[[float, bytes], None] | None = None,
        on_sent: Callable[[float, bytes], None] | None = None,
    ) -> None:
        super().__init__(
            transport, name, stream=stream, expected_sysid=expected_sysid, dialect=dialect,
            timing=timing, on_message=on_message,
        )  # fmt: skip
        self.on_sent = on_sent
        self.engage_state = EngageState.IDLE
        self.engage_reason = ""
        self.overridden = False  # taken from the bridge by a pilot or the autopilot: hands off
        self.overridden_t_s: float | None = None
        self._taken_t_s: float | None = None  # a HEARTBEAT showed the vehicle taken from us
        self._phase_t_s = 0.0
        self._unknown_t_s = -math.inf  # the last update that had no dialect or system id yet
        self._last_command_t_s = -math.inf
        self._want_engaged = False
        self._target_mode: FlightMode | None = None
        self._sent_external = False  # an external-mode request went out since the last release
        self._seen_external = False  # the HEARTBEAT showed the external mode since then
        self._last_external_request_t_s = -math.inf
        self._stream_t0_s: float | None = None  # start of the current setpoint stream

    # --- sending ----------------------------------------------------------------------------

    def _send(self, name: str, fields: dict) -> None:
        frame = self.stream.encode(name, fields)
        self.transport.send(frame)
        if self.on_sent is not None:
            self.on_sent(self._now_s, frame)

    def send_heartbeat(self, t_s: float) -> None:
        """The bridge's own HEARTBEAT, as an onboard controller."""
        self._send(
            "HEARTBEAT",
            dict(
                type=mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot=mavlink.MAV_AUTOPILOT_INVALID,
                base_mode=0,
                custom_mode=0,
                system_status=mavlink.MAV_STATE_ACTIVE,
                mavlink_version=MAVLINK_VERSION,
            ),
        )
        self.counters.heartbeats_sent += 1

    def send_setpoint(self, target: AttitudeTarget, t_s: float) -> bool:
        """One SET_ATTITUDE_TARGET to the vehicle; False (nothing sent) before its sysid is known
        or for a non-finite target."""
        if self.sysid is None:
            return False
        self._now_s = t_s
        try:
            fields = codec.attitude_target_fields(
                target, self.sysid, AUTOPILOT_COMPID, codec.time_boot_ms(t_s)
            )
        except codec.CodecError:
            return False
        self._send("SET_ATTITUDE_TARGET", fields)
        c = self.counters
        c.setpoints_sent += 1
        if c.last_setpoint_t_s is None:
            c.first_setpoint_t_s = t_s
        else:
            gap = t_s - c.last_setpoint_t_s
            c.max_setpoint_gap_s = max(c.max_setpoint_gap_s, gap)
            if gap > self.timing.stream_gap_s:
                self._stream_t0_s = None
        if self._stream_t0_s is None:
            self._stream_t0_s = t_s
        c.last_setpoint_t_s = t_s
        return True

    def send_command(self, command: int, params: tuple[float, ...]) -> bool:
        """COMMAND_LONG to the vehicle's autopilot; params padded to seven."""
        if self.sysid is None:
            return False
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self._send(
            "COMMAND_LONG",
            dict(
                target_system=self.sysid,
                target_component=AUTOPILOT_COMPID,
                command=int(command),
                confirmation=0,
                param1=p[0], param2=p[1], param3=p[2], param4=p[3],
                param5=p[4], param6=p[5], param7=p[6],
            ),
        )  # fmt: skip
        self.counters.commands_sent += 1
        return True

    def request_param(self, name: str) -> bool:
        """PARAM_REQUEST_READ of one parameter by name; its PARAM_VALUE lands in `params`."""
        if self.sysid is None:
            return False
        self._send(
            "PARAM_REQUEST_READ",
            dict(
                target_system=self.sysid,
                target_component=AUTOPILOT_COMPID,
                param_id=name.encode("ascii"),
                param_index=-1,
            ),
        )
        return True

    def request_message(self, message_name: str) -> bool:
        """MAV_CMD_REQUEST_MESSAGE for one message (e.g. HOME_POSITION, which ArduPilot sends
        only when asked)."""
        msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{message_name}")
        return self.send_command(mavlink.MAV_CMD_REQUEST_MESSAGE, (msg_id,))

    def set_message_interval(self, message_name: str, rate_hz: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL for one telemetry message (rate_hz <= 0: the default)."""
        msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{message_name}")
        interval_us = 0.0 if rate_hz <= 0 else 1e6 / rate_hz
        return self.send_command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us))

    # --- engage / release ---------------------------------------------------------------------

    @property
    def wants_setpoints(self) -> bool:
        """True while setpoints should stream (before and during engagement)."""
        return self.engage_state in (
            EngageState.STREAMING,
            EngageState.REQUESTED,
            EngageState.ENGAGED,
        )

    @property
    def engaged(self) -> bool:
        return self.engage_state is EngageState.ENGAGED

    def engage(self, t_s: float) -> None:
        """Start the dialect's engage sequence (idempotent); advance it with `update`."""
        self._want_engaged = True
        if self.engage_state in (EngageState.STREAMING, EngageState.REQUESTED, EngageState.ENGAGED):
            return
        self._enter(EngageState.STREAMING, t_s)

    def release(self, t_s: float) -> None:
        """Start handing the vehicle back to its hold mode; advance it with `update`.

        A link that never asked for the external mode goes back to IDLE at once (nothing to
        undo); an overridden one stays FAILED and sends nothing."""
        self._want_engaged = False
        if self.engage_state in (EngageState.IDLE, EngageState.RELEASED) or self.overridden:
            return
        if not self._sent_external:
            self._enter(EngageState.IDLE, t_s)
            return
        self._enter(EngageState.RELEASING, t_s)
        self._last_command_t_s = -math.inf

    def _enter(self, state: EngageState, t_s: float, reason: str = "") -> None:
        if state is not self.engage_state:
            log.info("%s: %s -> %s %s", self.name, self.engage_state.value, state.value, reason)
        self.engage_state, self._phase_t_s = state, t_s
        if state is EngageState.STREAMING:
            self._stream_t0_s = None
        if reason:
            self.engage_reason = reason

    def _request_mode(self, mode: FlightMode, t_s: float) -> None:
        if t_s - self._last_command_t_s < self.timing.command_retry_s or self.dialect is None:
            return
        if self._target_mode is not mode:
            self.acks.pop(mavlink.MAV_CMD_DO_SET_MODE, None)
        self._target_mode = mode
        self.send_command(
            mavlink.MAV_CMD_DO_SET_MODE, self.dialect.do_set_mode_params(mode, self.armed)
        )
        self._last_command_t_s = t_s
        if mode is FlightMode.EXTERNAL:
            self._sent_external = True
            self._last_external_request_t_s = t_s

    def _ack_why(self) -> str:
        """What the last DO_SET_MODE answer says, for a failure message."""
        ack = self.acks.get(mavlink.MAV_CMD_DO_SET_MODE)
        if ack is None:
            if self.peer_signs and self.stream.mav.signing.secret_key is None:
                return "no COMMAND_ACK (the vehicle signs its messages: it needs the signing key)"
            return "no COMMAND_ACK"
        if ack[0] != mavlink.MAV_RESULT_ACCEPTED:
            return f"refused ({result_name(ack[0])})"
        return f"accepted, but the HEARTBEAT still shows {self.mode_name}"

    def _refused(self) -> str | None:
        ack = self.acks.get(mavlink.MAV_CMD_DO_SET_MODE)
        if ack is None or ack[0] in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS):
            return None
        if ack[0] == mavlink.MAV_RESULT_TEMPORARILY_REJECTED:  # retry until the timeout
            return None
        return result_name(ack[0])

    def update(self, t_s: float) -> None:
        """Advance the engage / release sequence, one method per state; re-engage a vehicle that
        fell back to hold. A conflict on the link (two autopilots, one system id) fails it."""
        s = self.engage_state
        if self.conflict is not None:
            if s is not EngageState.FAILED:
                self._enter(EngageState.FAILED, t_s, self.conflict)
            return
        if s is EngageState.STREAMING:
            self._update_streaming(t_s)
        elif s in (EngageState.REQUESTED, EngageState.ENGAGED) and self._taken_t_s is not None:
            self._taken_over(t_s)
        elif s is EngageState.REQUESTED:
            self._update_requested(t_s)
        elif s is EngageState.ENGAGED:
            self._update_engaged(t_s)
        elif s is EngageState.RELEASING:
            self._update_releasing(t_s)

    def _update_streaming(self, t_s: float) -> None:
        """STREAMING: once the setpoint stream has run long enough (when the dialect needs one
        before the external mode), request it; FAILED when the vehicle stays unknown or the
        stream does not start within the engage timeout."""
        tm = self.timing
        if self.dialect is None or self.sysid is None:
            if t_s - self._phase_t_s > tm.engage_timeout_s:
                self._enter(EngageState.FAILED, t_s, "no HEARTBEAT from an autopilot")
            self._unknown_t_s = t_s
            return
        # the stream has its engage timeout from when the vehicle is known (its first
        # HEARTBEAT): before, no setpoint could be sent
        since = t_s - max(self._phase_t_s, self._unknown_t_s)
        if self.dialect.needs_stream_before_external:
            last = self.counters.last_setpoint_t_s
            streaming = (
                self._stream_t0_s is not None and last is not None and t_s - last <= tm.stream_gap_s
            )
            ready = streaming and t_s - self._stream_t0_s >= tm.stream_before_engage_s
        else:
            ready = True
        if ready:
            self._enter(EngageState.REQUESTED, t_s)
            self._last_command_t_s = -math.inf
            self._target_mode = None
            self.acks.pop(mavlink.MAV_CMD_DO_SET_MODE, None)
            self._request_mode(FlightMode.EXTERNAL, t_s)
        elif since > tm.engage_timeout_s:
            self._enter(
                EngageState.FAILED, t_s,
                f"no setpoint stream for {tm.stream_before_engage_s:g} s within "
                f"{tm.engage_timeout_s:g} s (no fresh telemetry to compute setpoints from), "
                f"so {self.dialect.external_name} was not requested",
            )  # fmt: skip

    def _taken_over(self, t_s: float) -> None:
        """REQUESTED or ENGAGED, and the vehicle left the external mode for neither a failsafe
        nor its hold mode: overridden, FAILED, never commanded again."""
        self.overridden = True
        self.overridden_t_s = self._taken_t_s
        why = "not in a failsafe" if self.mode is FlightMode.HOLD else "not its hold mode"
        self._enter(
            EngageState.FAILED, t_s,
            f"left {self.dialect.external_name} for {self.mode_name}, {why}: taken over by "
            "a pilot or the autopilot, not commanded again",
        )  # fmt: skip

    def _update_requested(self, t_s: float) -> None:
        """REQUESTED: ENGAGED once the HEARTBEAT shows the external mode; FAILED when refused or
        not entered within the engage timeout; otherwise ask again."""
        tm = self.timing
        refused = self._refused()
        if refused is not None:
            if self.mode is not FlightMode.EXTERNAL:
                self._sent_external = False  # refused and still out of it: nothing to undo
            self._enter(
                EngageState.FAILED, t_s,
                f"DO_SET_MODE {self.dialect.external_name} refused ({refused})",
            )  # fmt: skip
            return
        if self.mode is FlightMode.EXTERNAL:
            self._enter(EngageState.ENGAGED, t_s)
            return
        if t_s - self._phase_t_s > tm.engage_timeout_s:
            self._enter(
                EngageState.FAILED, t_s,
                f"{self.dialect.external_name} not entered within {tm.engage_timeout_s:g} s: "
                f"{self._ack_why()}",
            )  # fmt: skip
            return
        self._request_mode(FlightMode.EXTERNAL, t_s)

    def _update_engaged(self, t_s: float) -> None:
        """ENGAGED: back to STREAMING (to engage again) when the vehicle's own failsafe took it
        out of the external mode and it is still wanted engaged."""
        if self.mode is not FlightMode.EXTERNAL and self._want_engaged:
            # out of it by its own failsafe (a pilot's switch is `_taken_over`, first): ask again
            self._enter(EngageState.STREAMING, t_s, f"vehicle in {self.mode_name}")

    def _update_releasing(self, t_s: float) -> None:
        """RELEASING: RELEASED once the hold mode is confirmed (COMMAND_ACK, then a HEARTBEAT),
        IDLE when the vehicle never took the external mode, FAILED after the release timeout;
        otherwise ask again."""
        tm = self.timing
        ack = self.acks.get(mavlink.MAV_CMD_DO_SET_MODE)
        confirmed = (
            self.mode is FlightMode.HOLD
            and self._target_mode is FlightMode.HOLD
            and ack is not None
            and ack[0] == mavlink.MAV_RESULT_ACCEPTED
            and self.last_heartbeat_t_s >= ack[1]
        )
        # A vehicle that never showed the external mode, is in hold, and has sent HEARTBEATs for
        # a while after the last external-mode request (which it ignored, e.g. for want of a
        # signature) has nothing to undo and will not answer either.
        never_taken = (
            self._target_mode is FlightMode.HOLD  # a hold request went out all the same
            and not self._seen_external
            and self.mode is FlightMode.HOLD
            and self.last_heartbeat_t_s > self._last_external_request_t_s + 2.0
        )
        if confirmed or never_taken:
            self._sent_external = False
            self._seen_external = False
            self._enter(EngageState.RELEASED if confirmed else EngageState.IDLE, t_s)
            return
        if t_s - self._phase_t_s > tm.release_timeout_s:
            hold = self.dialect.hold_name if self.dialect else "hold"
            why = (
                self._ack_why()
                if self._target_mode is FlightMode.HOLD
                else "no DO_SET_MODE sent (dialect unknown)"
            )
            self._enter(
                EngageState.FAILED, t_s,
                f"release to {hold} not confirmed within {tm.release_timeout_s:g} s: {why}",
            )  # fmt: skip
            return
        self._request_mode(FlightMode.HOLD, t_s)

    # --- what the vehicle's HEARTBEATs and restarts say to the sequence --------------------

    def _mode_heard(self, mode: FlightMode, name: str, changed: bool, t_s: float) -> None:
        if changed:
            if (
                self.mode is FlightMode.EXTERNAL
                and mode is not FlightMode.EXTERNAL
                and not (mode is FlightMode.HOLD and self.in_failsafe)
                and self.engage_state in (EngageState.REQUESTED, EngageState.ENGAGED)
            ):
                self._taken_t_s = t_s  # out of the external mode, and not by its failsafe
                log.warning(
                    "system %s (%s): taken over by a pilot at t = %.1f s: %s to %s, not by its "
                    "failsafe; the bridge does not command it again",
                    self.sysid, self.name, t_s, self.dialect.external_name, name,
                )  # fmt: skip
            elif self.engage_state is EngageState.ENGAGED and mode is not FlightMode.EXTERNAL:
                self.counters.failsafes += 1
                log.warning("%s: left %s for %s", self.name, self.dialect.external_name, name)
        if mode is FlightMode.EXTERNAL:
            self._seen_external = True

    def _forget_boot(self) -> bool:
        self._taken_t_s = None
        self._target_mode = None
        self._sent_external = self._seen_external = False
        self._last_command_t_s = -math.inf
        return (
            self._want_engaged
            and not self.overridden
            and self.engage_state
            in (EngageState.STREAMING, EngageState.REQUESTED, EngageState.ENGAGED)
        )

    def _engage_again(self, t_s: float) -> None:
        self._enter(EngageState.STREAMING, t_s, "restarted")
