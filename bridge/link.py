"""One MAVLink link per vehicle, seen from the bridge (an onboard controller / ground station).

A `VehicleLink` reads its transport, decodes the vehicle's telemetry into typed values (through
bridge/codec.py), follows its HEARTBEAT mode, sends attitude targets and commands, and runs the
engage / release sequence of its dialect:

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

Who else talks to a UDP link's port is judged from whole frames only: each datagram from
another address than the vehicle's is parsed in full, its CRC checked and, when the link has a
signing key, its signature and timestamp, as the link checks its vehicle's own frames. One with
no frame that passes is counted (`forged_datagrams`) and has no other effect; a valid HEARTBEAT of
the vehicle's system id from its autopilot (component 1) at another address is another autopilot
of that system:
- while the vehicle is still talking (heard within SILENCE_S of it), CONFLICT_HEARTBEATS of them
  make it a second vehicle with the same system id;
- once the vehicle has been silent for longer than the heartbeat timeout (it is lost), it is the
  vehicle, restarted on a new port (`sitl.vehicle`'s, like any program that sends from an
  ephemeral port, changes with each start): the link is bound to the new address, forgets the
  old boot (modes, sequence numbers, acknowledgements), records it in `restarts`, and, when it
  was engaging or engaged, engages it again from the start of its dialect's sequence.

A link that cannot be trusted says so (`conflict`, a sentence naming the system and why) and is
never commanded: two autopilots with one system id on it (one UDP port hearing that system's
valid HEARTBEATs from a second address while the first still talks, or the sequence numbers of
its frames running as two interleaved counters). `silence_note` says when its traffic stopped,
and why when it can tell (another program bound to the same UDP port, which takes the
datagrams: `udp_port_sockets`).

Time comes in as `t_s` (any monotonic clock the caller owns); nothing here reads the wall clock.
Nothing a peer sends can raise out of `poll`: undecodable messages are counted and dropped.
"""

from __future__ import annotations

import enum
import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from bridge import codec, dialects
from bridge.dialects import Dialect
from bridge.mavlink import MAVLINK_VERSION, MavlinkStream, is_signed_frame, mavlink, result_name
from bridge.transport import Transport, carries_datagrams, wrapped_attr
from controllers.geodesy import GeodeticOrigin
from controllers.types import AttitudeTarget, FlightMode, VehicleState
from controllers.wind import WindTriangleFilter

log = logging.getLogger(__name__)

WIND_TIMEOUT_S = 3.0
"""The autopilot's wind estimate is used this long after its last WIND_COV / WIND (2 Hz)."""
BRIDGE_SYSID = 200
"""The bridge's own system id (an onboard controller; not 245/255, which ground stations use)."""
BRIDGE_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
AUTOPILOT_COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1
NON_VEHICLE_TYPES = (
    mavlink.MAV_TYPE_GCS,
    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
    mavlink.MAV_TYPE_GIMBAL,
    mavlink.MAV_TYPE_ADSB,
)
"""HEARTBEAT types of systems that are not vehicles: a HEARTBEAT of one names no vehicle."""
SEQ_WINDOW = 100
"""Frames over which the sequence numbers of the vehicle's autopilot are checked."""
SEQ_BACK_MIN = 24
"""A sequence number this many or more behind the last (and less than 128, which is ahead) is
not one sender's counter reordered by a link (jitter reorders by a few frames)."""
SEQ_BACK_MAX = 10
"""More frames than this of SEQ_WINDOW whose sequence number went back by SEQ_BACK_MIN or more
(two interleaved counters: two autopilots with one system id) make the link a conflict."""
SILENCE_S = 1.0
"""A link that heard its vehicle and then nothing for this long says so (`silence_note`), and
is shown silent rather than in the last mode its vehicle reported (`silent`)."""
CONFLICT_HEARTBEATS = 2
"""Valid HEARTBEATs of the vehicle's system id from another address, each within SILENCE_S of
the vehicle's own traffic, that make a second vehicle with that system id: one stray frame does
not end a run, a second autopilot (1 Hz, MAVLink's HEARTBEAT rate) is named within seconds."""
MAX_OTHER_ADDRESSES = 16
"""Other addresses a link keeps track of (a flood from many ports cannot grow it)."""


class EngageState(enum.Enum):
    """Where a link is in its engage / release sequence."""

    IDLE = "idle"  # watching only
    STREAMING = "streaming"  # PX4: setpoints flowing before the mode request
    REQUESTED = "requested"  # DO_SET_MODE sent, waiting for the ACK and the HEARTBEAT
    ENGAGED = "engaged"
    RELEASING = "releasing"
    RELEASED = "released"
    FAILED = "failed"


class LinkError(RuntimeError):
    """A vehicle that does not answer or refuses what it is asked; names the vehicle and why."""


@dataclass(slots=True)
class LinkCounters:
    """What crossed one link."""

    messages: int = 0
    decode_errors: int = 0
    setpoints_sent: int = 0
    commands_sent: int = 0
    heartbeats_sent: int = 0
    failsafes: int = 0  # times the vehicle left the external mode by itself while engaged
    mode_changes: list = field(default_factory=list)  # (t_s, mode name)
    first_setpoint_t_s: float | None = None
    last_setpoint_t_s: float | None = None
    max_setpoint_gap_s: float = 0.0  # longest time between two consecutive setpoints sent
    heartbeats_received: int = 0
    max_heartbeat_gap_s: float = 0.0  # longest time between two of the vehicle's HEARTBEATs
    foreign_datagrams: int = 0  # UDP datagrams from an address other than the vehicle's, dropped
    # of those, the ones with no frame that passes the CRC (and the signature, with a key):
    # ignored, never taken for a vehicle
    forged_datagrams: int = 0


@dataclass(slots=True)
class Restart:
    """The link's vehicle heard again from a new address after it was lost: a restart."""

    t_s: float
    old_address: tuple[str, int] | None
    new_address: tuple[str, int]
    silent_s: float  # how long the old address had been silent
    engaged_again: bool  # the link was engaging or engaged: its sequence starts again


@dataclass(slots=True)
class _OtherAddress:
    """Valid HEARTBEATs of the link's own system id heard from an address not its vehicle's."""

    heartbeats: int = 0
    overlapping: int = 0  # of them, within SILENCE_S of the vehicle's own traffic
    pending: list = field(default_factory=list)  # t_s of those not judged yet
    last: object = None  # the last of them (a restart takes it as the vehicle's first)


@dataclass(frozen=True, slots=True)
class LinkTiming:
    """Timeouts and periods of the engage / release sequence, seconds."""

    telemetry_timeout_s: float = 0.5  # a state older than this is stale
    heartbeat_timeout_s: float = 3.0  # MAVSDK and PX4 drop a system after about 3 s
    stream_before_engage_s: float = 1.2  # PX4: > 1 s of setpoints above 2 Hz before OFFBOARD
    stream_gap_s: float = 0.5  # a longer gap between setpoints breaks the stream (PX4: > 2 Hz)
    command_retry_s: float = 0.5
    engage_timeout_s: float = 5.0
    release_timeout_s: float = 5.0


class VehicleLink:
    """The bridge's side of one vehicle's MAVLink link.

    `name` is what messages call the vehicle (its connection string). The vehicle's system id is
    learned from its first autopilot HEARTBEAT unless `expected_sysid` is given; its dialect from
    that HEARTBEAT's autopilot field unless `dialect` is given.
    """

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
        self.transport = transport
        # Datagrams are parsed one by one; a UDP connection that tells where each came from is
        # bound here, to the address of the first message taken from the vehicle (its HEARTBEAT,
        # with a valid signature when signing is on), rather than to whoever sent first.
        self._datagrams = carries_datagrams(transport)
        self._recv_from = getattr(transport, "recv_from", None)
        if self._recv_from is not None and hasattr(transport, "bind_peer"):
            transport.auto_bind = False
        else:
            self._recv_from = None
        # the UDP connection under any wrapper (sitl/faults.py's): its foreign datagrams are
        # handed here to be checked in full (`_on_foreign`), and a restarted vehicle rebinds it
        self._udp = _udp_connection(transport)
        if self._udp is not None:
            self._udp.on_foreign = self._on_foreign
        self._foreign_stream: MavlinkStream | None = None  # parses them (the link's key, if any)
        self._others: dict[tuple[str, int], _OtherAddress] = {}
        self.restarts: list[Restart] = []
        self.forged_from: tuple[str, int] | None = None  # where the first forged datagram came from
        self.on_message = on_message  # (t_s, raw bytes) of every valid message, e.g. a tlog
        self.on_sent = on_sent  # (t_s, raw bytes) of every frame sent (setpoints, commands)
        self._now_s = 0.0  # the latest t_s the link was given (poll, send_setpoint)
        self.name = name
        self.stream = stream or MavlinkStream(BRIDGE_SYSID, BRIDGE_COMPID)
        self.sysid: int | None = expected_sysid
        self.dialect: Dialect | None = dialect
        self._forced_dialect = dialect is not None
        self.timing = timing or LinkTiming()
        self.counters = LinkCounters()

        self.last_heartbeat_t_s = -math.inf
        self.custom_mode: int | None = None
        self.mode: FlightMode | None = None
        self.mode_name = "unknown"
        self.armed = False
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
        self.home: codec.HomePosition | None = None
        self.sigma: float | None = None
        self.sigma_t_s = -math.inf
        self.wind_ned_mps: np.ndarray | None = None  # the autopilot's (WIND_COV or WIND)
        self.wind_t_s = -math.inf
        self._wind_triangle = WindTriangleFilter()
        self.wind_source = "none"  # "autopilot", "wind_triangle" or "none": the last estimate's
        self.acks: dict[int, tuple[int, float]] = {}  # command -> (result, t_s)

        self.engage_state = EngageState.IDLE
        self.engage_reason = ""
        self.overridden = False  # taken from the bridge by a pilot or the autopilot: hands off
        self.overridden_t_s: float | None = None
        self._taken_t_s: float | None = None  # a HEARTBEAT showed the vehicle taken from us
        self.in_failsafe = False  # the last HEARTBEAT's system_status was CRITICAL
        self.statustexts: list[tuple[float, str]] = []  # (t_s, text) of the vehicle's STATUSTEXT
        self.params: dict[str, float] = {}  # PARAM_VALUEs heard (request_param)
        self._phase_t_s = 0.0
        self._unknown_t_s = -math.inf  # the last update that had no dialect or system id yet
        self._last_command_t_s = -math.inf
        self._want_engaged = False
        self._target_mode: FlightMode | None = None
        self._sent_external = False  # an external-mode request went out since the last release
        self._seen_external = False  # the HEARTBEAT showed the external mode since then
        self._last_external_request_t_s = -math.inf
        self.peer_signs = False  # the vehicle's messages carry MAVLink 2 signatures
        self._stream_t0_s: float | None = None  # start of the current setpoint stream
        self._has_quaternion = False
        self.conflict: str | None = None  # why this link cannot be trusted (two vehicles on it)
        self._last_seq: int | None = None
        # of the last SEQ_WINDOW frames: did the seq go back? (and how many did, kept as it goes)
        self._seq_recent: deque[bool] = deque(maxlen=SEQ_WINDOW)
        self._seq_backs = 0
        self.last_message_t_s = -math.inf
        self._silence_said = False

    # --- receiving --------------------------------------------------------------------------

    def poll(self, t_s: float) -> int:
        """Read and decode whatever has arrived; returns the number of messages taken."""
        self._now_s = t_s
        taken = 0
        transport, parse, handle = self.transport, self.stream.parse, self._handle
        if self._recv_from is not None:
            items = self._recv_from()
        else:
            items = [(chunk, None) for chunk in transport.recv()]
        for chunk, source in items:
            if source is not None:
                peer = getattr(transport, "peer", None)
                if peer is not None and source != peer:
                    transport.foreign_datagrams += 1  # read before this poll bound the peer
                    self._on_foreign(bytes(chunk), source)
                    continue
            for msg in parse(chunk, datagram=self._datagrams):
                if not self.peer_signs:
                    self.peer_signs = is_signed_frame(msg.get_msgbuf())
                if self.on_message is not None:
                    self.on_message(t_s, bytes(msg.get_msgbuf()))
                try:
                    if handle(msg, t_s):
                        taken += 1
                        if source is not None and transport.peer is None:
                            transport.bind_peer(source)
                except (codec.CodecError, ValueError, TypeError, AttributeError) as exc:
                    self.counters.decode_errors += 1
                    log.debug("%s: dropped %s: %s", self.name, msg.get_type(), exc)
        self.counters.foreign_datagrams = wrapped_attr(self.transport, "foreign_datagrams", 0)
        if self._others:
            self._judge_others(t_s)
        return taken

    # --- other addresses: a second vehicle, or this one restarted ----------------------------

    def _on_foreign(self, data: bytes, address: tuple[str, int]) -> None:
        """A datagram from an address other than the vehicle's (the transport dropped it): parse
        it in full; only a valid HEARTBEAT of this link's system from its autopilot is kept, to
        be judged after this poll's own frames (`_judge_others`)."""
        parser = self._foreign_parser()
        msgs = parser.parse(data, datagram=True)
        if not msgs:
            self.counters.forged_datagrams += 1
            if self.forged_from is None:
                self.forged_from = address
                log.warning(
                    "%s: a datagram from %s:%d with no valid MAVLink frame (CRC%s) ignored",
                    self.name, *address,
                    ", signature" if parser.mav.signing.secret_key is not None else "",
                )  # fmt: skip
            return
        if self.sysid is None or self.conflict is not None:
            return
        for msg in msgs:
            if (
                msg.get_type() == "HEARTBEAT"
                and msg.get_srcSystem() == self.sysid
                and msg.get_srcComponent() == AUTOPILOT_COMPID
                and int(msg.type) not in NON_VEHICLE_TYPES
            ):
                other = self._others.get(address)
                if other is None:
                    if len(self._others) >= MAX_OTHER_ADDRESSES:
                        return
                    other = self._others[address] = _OtherAddress()
                other.heartbeats += 1
                other.pending.append(self._now_s)
                other.last = msg
                return

    def _foreign_parser(self) -> MavlinkStream:
        """The parser of foreign datagrams: the link's own checks (its key, whether it takes
        unsigned frames), and the timestamps of every signed stream the link accepted, so that a
        frame of its vehicle replayed from elsewhere is refused as it would be on the link (the
        MAVLink signing specification: a timestamp not above the stream's last is a replay)."""
        mine = self.stream.mav.signing
        fs = self._foreign_stream
        if fs is None:
            fs = self._foreign_stream = MavlinkStream(self.stream.sysid, self.stream.compid)
            if mine.secret_key is not None:
                fs.enable_signing(mine.secret_key, int(mine.timestamp), sign_outgoing=False)
                fs.mav.signing.allow_unsigned_callback = mine.allow_unsigned_callback
        theirs = fs.mav.signing
        if theirs.secret_key is not None:
            theirs.timestamp = max(int(theirs.timestamp), int(mine.timestamp))
            for key, ts in mine.stream_timestamps.items():
                if ts > theirs.stream_timestamps.get(key, -1):
                    theirs.stream_timestamps[key] = ts
        return fs

    def _judge_others(self, t_s: float) -> None:
        """Each valid HEARTBEAT of this system from another address, against the vehicle's own
        traffic: while it talks, a second vehicle (CONFLICT_HEARTBEATS of them); once it has been
        silent past the heartbeat timeout, the vehicle restarted there."""
        quiet = t_s - self.last_message_t_s
        for address, other in list(self._others.items()):
            if not other.pending or self.conflict is not None:
                continue
            other.pending.clear()
            if quiet <= SILENCE_S:
                other.overlapping += 1
                if other.overlapping >= CONFLICT_HEARTBEATS:
                    peer = self._udp.peer if self._udp is not None else None
                    where = f" while this link's vehicle still sends from {peer[0]}:{peer[1]}"
                    self._set_conflict(
                        f"a second vehicle with system id {self.sysid} sends to {self.name} "
                        f"from {address[0]}:{address[1]}{where if peer else ''}: give each "
                        "vehicle its own system id (PX4 MAV_SYS_ID, ArduPilot SYSID_THISMAV)"
                    )
            elif quiet > self.timing.heartbeat_timeout_s:
                self._restart(address, other.last, t_s, quiet)
                return

    def _restart(self, address: tuple[str, int], heartbeat, t_s: float, quiet_s: float) -> None:
        """The vehicle, lost at its old address, is back at `address` (`heartbeat` the last
        HEARTBEAT heard from there): bind to it, forget what the old boot said, take its mode
        from that HEARTBEAT, and engage it again if it was being engaged."""
        old = self._udp.peer
        self._udp.bind_peer(address)
        fs, mine = self._foreign_stream, self.stream.mav.signing
        if fs is not None and mine.secret_key is not None:  # what the new address signed
            for key, ts in fs.mav.signing.stream_timestamps.items():
                if ts > mine.stream_timestamps.get(key, -1):
                    mine.stream_timestamps[key] = ts
        self._others.clear()
        # a new boot: its modes, sequence numbers and answers start again
        self.custom_mode, self.mode, self.mode_name = None, None, "unknown"
        self.in_failsafe = False
        self._taken_t_s = None
        self._last_seq = None
        self._seq_recent.clear()
        self._seq_backs = 0
        self.acks.clear()
        self._target_mode = None
        self._sent_external = self._seen_external = False
        self._last_command_t_s = -math.inf
        again = (
            self._want_engaged
            and not self.overridden
            and self.engage_state
            in (EngageState.STREAMING, EngageState.REQUESTED, EngageState.ENGAGED)
        )
        self.restarts.append(Restart(t_s, old, address, quiet_s, again))
        log.warning(
            "%s: system %d restarted (new address %s:%d, silent %.1f s)%s",
            self.name, self.sysid, *address, quiet_s, ": engaging again" if again else "",
        )  # fmt: skip
        if again:  # from the start of the sequence: a new boot is in its own mode, not ours
            self._enter(EngageState.STREAMING, t_s, "restarted")
        if self.on_message is not None:
            self.on_message(t_s, bytes(heartbeat.get_msgbuf()))
        try:
            self._handle(heartbeat, t_s)  # its mode, now, rather than at the next HEARTBEAT
        except (codec.CodecError, ValueError, TypeError, AttributeError) as exc:
            self.counters.decode_errors += 1
            log.debug("%s: dropped %s: %s", self.name, heartbeat.get_type(), exc)

    def _handle(self, msg, t_s: float) -> bool:
        kind = msg.get_type()
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if kind == "HEARTBEAT":
            if src_comp != AUTOPILOT_COMPID or int(msg.type) in NON_VEHICLE_TYPES:
                return False
            if self.sysid is None:
                self.sysid = src_sys
                log.info("%s: vehicle is system %d", self.name, src_sys)
            if src_sys != self.sysid:
                return False
            self._check_seq(msg.get_seq(), t_s)
            self._on_heartbeat(msg, t_s)
            self.counters.messages += 1
            return True
        if self.sysid is None or src_sys != self.sysid or src_comp != AUTOPILOT_COMPID:
            return False
        self._check_seq(msg.get_seq(), t_s)
        self.counters.messages += 1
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
        elif kind == "COMMAND_ACK":
            tgt = getattr(msg, "target_system", 0)
            if tgt in (0, self.stream.sysid):
                self.acks[int(msg.command)] = (int(msg.result), t_s)
        return True

    def _check_seq(self, seq: int, t_s: float) -> None:
        """One sender's sequence numbers count up (a loss skips some); two senders with one
        system id interleave two counters, so about every other frame goes back."""
        self.last_message_t_s = t_s
        self._silence_said = False
        seq = int(seq)
        last, self._last_seq = self._last_seq, seq
        if last is None or self.conflict is not None:
            return
        back = SEQ_BACK_MIN <= (last - seq) % 256 < 128
        recent = self._seq_recent
        if len(recent) == SEQ_WINDOW:
            self._seq_backs -= recent[0]  # the oldest leaves the window with this append
        recent.append(back)
        self._seq_backs += back
        if self._seq_backs > SEQ_BACK_MAX:
            self._set_conflict(
                f"two autopilots with system id {self.sysid} on {self.name} (their MAVLink "
                f"sequence numbers interleave: {self._seq_backs} of the last {len(recent)} "
                "frames jumped back): give each vehicle its own system id and its own connection"
            )

    def _set_conflict(self, why: str) -> None:
        if self.conflict is None:
            self.conflict = why
            log.error("%s: %s", self.name, why)

    def silent(self, t_s: float) -> bool:
        """Heard, and then nothing for more than SILENCE_S: what it last reported (its mode) is
        no longer known to hold."""
        quiet = t_s - self.last_message_t_s
        return math.isfinite(quiet) and quiet > SILENCE_S

    def silence_note(self, t_s: float) -> str | None:
        """Once per silence: a sentence when the vehicle was heard and then nothing for
        SILENCE_S, saying why when it can tell (another program on the same UDP port)."""
        quiet = t_s - self.last_message_t_s
        if self._silence_said or not math.isfinite(quiet) or quiet < SILENCE_S:
            return None
        self._silence_said = True
        who = self.name if self.sysid is None else f"{self.name} (system {self.sysid})"
        note = f"{who}: no traffic for {quiet:.1f} s"
        local = getattr(self.transport, "local_address", None)
        port = local[1] if local else None
        if port and udp_port_sockets(port) > 1:
            note += (
                f"; another program is bound to UDP port {port} too and takes its datagrams "
                "(a ground station belongs on its own link, UDP 14550): close it"
            )
        return note

    def _on_heartbeat(self, msg, t_s: float) -> None:
        if not self._forced_dialect:
            found = dialects.dialect_from_heartbeat(int(msg.autopilot))
            if found is not None:
                self.dialect = found
        if self.counters.heartbeats_received:
            gap = t_s - self.last_heartbeat_t_s
            self.counters.max_heartbeat_gap_s = max(self.counters.max_heartbeat_gap_s, gap)
        self.counters.heartbeats_received += 1
        self.last_heartbeat_t_s = t_s
        self.armed = bool(int(msg.base_mode) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        self.in_failsafe = int(msg.system_status) == mavlink.MAV_STATE_CRITICAL
        custom = int(msg.custom_mode)
        if self.dialect is None:
            self.mode, self.mode_name = None, f"autopilot {int(msg.autopilot)}"
            return
        mode = self.dialect.mode_from_custom_mode(custom)
        name = self.dialect.mode_name(custom)
        if custom != self.custom_mode:
            self.counters.mode_changes.append((t_s, name))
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
        self.custom_mode, self.mode, self.mode_name = custom, mode, name
        if mode is FlightMode.EXTERNAL:
            self._seen_external = True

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
        """Advance the engage / release sequence; re-engage a vehicle that fell back to hold."""
        s, tm = self.engage_state, self.timing
        since = t_s - self._phase_t_s
        if self.conflict is not None:
            if s is not EngageState.FAILED:
                self._enter(EngageState.FAILED, t_s, self.conflict)
            return
        if s is EngageState.STREAMING:
            if self.dialect is None or self.sysid is None:
                if since > tm.engage_timeout_s:
                    self._enter(EngageState.FAILED, t_s, "no HEARTBEAT from an autopilot")
                self._unknown_t_s = t_s
                return
            # the stream has its engage timeout from when the vehicle is known (its first
            # HEARTBEAT): before, no setpoint could be sent
            since = t_s - max(self._phase_t_s, self._unknown_t_s)
            if self.dialect.needs_stream_before_external:
                last = self.counters.last_setpoint_t_s
                streaming = (
                    self._stream_t0_s is not None
                    and last is not None
                    and t_s - last <= tm.stream_gap_s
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
        elif s in (EngageState.REQUESTED, EngageState.ENGAGED) and self._taken_t_s is not None:
            self.overridden = True
            self.overridden_t_s = self._taken_t_s
            why = "not in a failsafe" if self.mode is FlightMode.HOLD else "not its hold mode"
            self._enter(
                EngageState.FAILED, t_s,
                f"left {self.dialect.external_name} for {self.mode_name}, {why}: taken over by "
                "a pilot or the autopilot, not commanded again",
            )  # fmt: skip
        elif s is EngageState.REQUESTED:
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
            if since > tm.engage_timeout_s:
                self._enter(
                    EngageState.FAILED, t_s,
                    f"{self.dialect.external_name} not entered within {tm.engage_timeout_s:g} s: "
                    f"{self._ack_why()}",
                )  # fmt: skip
                return
            self._request_mode(FlightMode.EXTERNAL, t_s)
        elif s is EngageState.ENGAGED:
            if self.mode is not FlightMode.EXTERNAL and self._want_engaged:
                # out of it by its own failsafe (a pilot's switch is handled above): ask again
                self._enter(EngageState.STREAMING, t_s, f"vehicle in {self.mode_name}")
        elif s is EngageState.RELEASING:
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
            if since > tm.release_timeout_s:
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

    def describe(self) -> str:
        """One line for humans: who, which autopilot, which mode, where in the sequence."""
        who = f"system {self.sysid}" if self.sysid is not None else "no heartbeat yet"
        ap = self.dialect.personality.value if self.dialect else "?"
        return f"{self.name} ({who}, {ap}, {self.mode_name}, {self.engage_state.value})"


def _udp_connection(transport):
    """The UDP connection with one peer under `transport` (itself, or the one it wraps through
    `inner`), or None (in memory, TCP, serial, broadcast)."""
    for _ in range(16):
        if transport is None:
            return None
        if getattr(transport, "one_peer", False) and hasattr(transport, "bind_peer"):
            return transport
        transport = getattr(transport, "inner", None)
    return None


def setpoint_for(dialect: Dialect, rate_frd_rps: np.ndarray, quat_wxyz: np.ndarray, thrust: float):
    """The dialect's form of one command: PX4 takes body rates + thrust (attitude ignored);
    ArduPlane GUIDED takes the attitude quaternion (roll, pitch) + thrust (rates ignored)
    (`Dialect.uses_attitude_setpoint`)."""
    if dialect.uses_attitude_setpoint:
        return AttitudeTarget(quat_wxyz=quat_wxyz, thrust=thrust)
    return AttitudeTarget(rate_frd_rps=rate_frd_rps, thrust=thrust)


def udp_port_sockets(port: int, proc_net_udp: str = "/proc/net/udp") -> int:
    """How many sockets are bound to local UDP `port` (Linux's /proc/net/udp; 0 elsewhere). More
    than one: another program shares the port (SO_REUSEADDR), and unicast datagrams go to one
    of them only, the last bound."""
    try:
        with open(proc_net_udp) as f:
            lines = f.readlines()[1:]
    except OSError:
        return 0
    n = 0
    for line in lines:
        parts = line.split()
        if len(parts) > 1 and parts[1].rpartition(":")[2].upper() == f"{port:04X}":
            n += 1
    return n
