"""Who is on one MAVLink link: `LinkIdentity`, the reading half of `VehicleLink`.

It reads the link's transport, takes the frames of its vehicle's autopilot (the system id learned
from its first HEARTBEAT unless given, the dialect from that HEARTBEAT's autopilot field unless
given) into bridge/telemetry.py's `LinkTelemetry`, keeps the COMMAND_ACKs addressed to the bridge,
and judges everything else that reaches the link.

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
  old boot (modes, sequence numbers, acknowledgements), records it in `restarts`, and hands the
  new boot to the engage / release sequence above it (`_forget_boot`, `_engage_again`).

A link that cannot be trusted says so (`conflict`, a sentence naming the system and why): two
autopilots with one system id on it (one UDP port hearing that system's valid HEARTBEATs from a
second address while the first still talks, or the sequence numbers of its frames running as two
interleaved counters). `silence_note` says when its traffic stopped, and why when it can tell
(another program bound to the same UDP port, which takes the datagrams: `udp_port_sockets`).

A HEARTBEAT that changes the vehicle's mode is shown to the sequence above before the link takes
it (`_mode_heard`): whether the vehicle left the external mode by its failsafe or was taken over
is judged there. Time comes in as `t_s`; nothing here reads the wall clock. Nothing a peer sends
can raise out of `poll`: undecodable messages are counted and dropped.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from bridge import codec, dialects
from bridge.dialects import Dialect
from bridge.mavlink import AUTOPILOT_COMPID, MavlinkStream, is_signed_frame, mavlink
from bridge.telemetry import LinkTelemetry, LinkTiming
from bridge.transport import Transport, carries_datagrams, wrapped_attr
from controllers.types import FlightMode

log = logging.getLogger("bridge.link")  # one log for the whole link, whichever part speaks

BRIDGE_SYSID = 200
"""The bridge's own system id (an onboard controller; not 245/255, which ground stations use)."""
BRIDGE_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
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


class LinkIdentity(LinkTelemetry):
    """Reads the link of vehicle `name`: whose frames they are, and who else is heard.

    `on_message` gets (t_s, raw bytes) of every valid message, e.g. for a tlog.
    """

    def __init__(
        self,
        transport: Transport,
        name: str,
        *,
        stream: MavlinkStream | None,
        expected_sysid: int | None,
        dialect: Dialect | None,
        timing: LinkTiming | None,
        on_message: Callable[[float, bytes], None] | None,
    ) -> None:
        super().__init__(name, dialect, timing)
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
        self._now_s = 0.0  # the latest t_s the link was given (poll, send_setpoint)
        self.stream = stream or MavlinkStream(BRIDGE_SYSID, BRIDGE_COMPID)
        self.sysid: int | None = expected_sysid
        self._forced_dialect = dialect is not None
        self.counters = LinkCounters()
        self.acks: dict[int, tuple[int, float]] = {}  # command -> (result, t_s)
        self.peer_signs = False  # the vehicle's messages carry MAVLink 2 signatures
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
        self._last_seq = None
        self._seq_recent.clear()
        self._seq_backs = 0
        self.acks.clear()
        again = self._forget_boot()
        self.restarts.append(Restart(t_s, old, address, quiet_s, again))
        log.warning(
            "%s: system %d restarted (new address %s:%d, silent %.1f s)%s",
            self.name, self.sysid, *address, quiet_s, ": engaging again" if again else "",
        )  # fmt: skip
        if again:  # from the start of the sequence: a new boot is in its own mode, not ours
            self._engage_again(t_s)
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
        if kind == "COMMAND_ACK":
            tgt = getattr(msg, "target_system", 0)
            if tgt in (0, self.stream.sysid):
                self.acks[int(msg.command)] = (int(msg.result), t_s)
        else:
            self._take(kind, msg, t_s)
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
        changed = custom != self.custom_mode
        if changed:
            self.counters.mode_changes.append((t_s, name))
        self._mode_heard(mode, name, changed, t_s)
        self.custom_mode, self.mode, self.mode_name = custom, mode, name

    # --- what the engage / release sequence above is told -----------------------------------

    def _mode_heard(self, mode: FlightMode, name: str, changed: bool, t_s: float) -> None:
        """A HEARTBEAT's mode (`changed`: not the last one's), before the link takes it."""

    def _forget_boot(self) -> bool:
        """The vehicle restarted: forget what the sequence knew of the old boot; True when it
        is to engage the new boot again."""
        return False

    def _engage_again(self, t_s: float) -> None:
        """Start the sequence again for a restarted vehicle (`_forget_boot` said so)."""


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
