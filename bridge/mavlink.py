"""The one place pymavlink's message definitions are imported: MAVLink 2, `ardupilotmega` dialect.

`ardupilotmega` is a superset of `common`: every message of the contract (DESIGN.md section 7) is
in `common`, and a real ArduPilot's own messages still parse instead of arriving as unknown ids.

Speed: `MavlinkStream` frames and parses plain MAVLink 2 (unsigned, in whole frames) itself, with
the message classes' own struct layouts, CRC extras and constructors, and hands everything else
(a signed link, a frame split across reads, bad bytes, an unknown id) to pymavlink's own parser
and packer. The bytes and the message objects are pymavlink's, field for field (tests compare both
ways for every message of the dialect); only pymavlink's per-byte parser state machine and its
keyword-argument message building are skipped. Each message type's plan is worked out once: its
fields' getter and arrays for packing, and for decoding how the unpacked tuple becomes the
constructor's arguments (for most types the tuple itself, or a reordering of it).

Lockstep use must not read the wall clock (FACTS.md). pymavlink's `MAVLink` object reads it once,
in its constructor (`startup_time`, never used by parsing or packing); `parse_buffer` and
`msg.pack(mav)` do not read it. `mavutil` (connections, which read the clock in places) is exposed
for `bridge/transport.py` only.
"""

from __future__ import annotations

import functools
import logging
import operator
import os
import struct

os.environ["MAVLINK20"] = "1"  # before any mavutil import, else MAVLink 1 silently (FACTS.md)

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from bridge.signing import SigningState  # noqa: E402

__all__ = [
    "AUTOPILOT_COMPID",
    "mavlink",
    "mavutil",
    "MAVLINK_VERSION",
    "MAV_RESULT_CANCELLED",
    "MAV_RESULT_NAMES",
    "MavlinkStream",
    "frame_message_id",
    "is_set_attitude_target",
    "is_signed_frame",
    "new_mavlink",
    "result_name",
    "message",
    "message_id",
    "starts_with_frame",
    "message_name",
]

log = logging.getLogger(__name__)

SIGNING_KEY_BYTES = 32

AUTOPILOT_COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1
"""The component id an autopilot speaks as (1): the vehicle side's own, and the one the bridge
takes for a vehicle's."""

MAVLINK_VERSION = 3
"""HEARTBEAT mavlink_version: the version of the message set (common.xml), the value pymavlink's
heartbeat_encode fills in by default."""

MAV_RESULT_CANCELLED = getattr(mavlink, "MAV_RESULT_CANCELLED", 6)
"""COMMAND_ACK result CANCELLED (common.xml), newer than some pymavlink releases' message set."""

MAV_RESULT_NAMES = {
    mavlink.MAV_RESULT_ACCEPTED: "ACCEPTED",
    mavlink.MAV_RESULT_TEMPORARILY_REJECTED: "TEMPORARILY_REJECTED",
    mavlink.MAV_RESULT_DENIED: "DENIED",
    mavlink.MAV_RESULT_UNSUPPORTED: "UNSUPPORTED",
    mavlink.MAV_RESULT_FAILED: "FAILED",
    mavlink.MAV_RESULT_IN_PROGRESS: "IN_PROGRESS",
    MAV_RESULT_CANCELLED: "CANCELLED",
}
"""Short names of the COMMAND_ACK results a failure message names."""

_V2 = mavlink.PROTOCOL_MARKER_V2
_FRAME_MIN = mavlink.HEADER_LEN_V2 + 2  # header and CRC of an unsigned MAVLink 2 frame
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


_mcrf4xx = getattr(mavlink, "mcrf4xx", None)  # fastcrc's, when installed


def _crc16(buf: bytes) -> int:
    """X.25 CRC (CRC-16/MCRF4XX) as pymavlink computes it (fastcrc when installed)."""
    if _mcrf4xx is not None:
        return _mcrf4xx(buf, 0xFFFF)
    return mavlink.x25crc(buf).crc


def _argument_picker(cls, unpacked_zero: tuple):
    """A function from the unpacked payload tuple (wire order) to the constructor's arguments
    (declaration order), as pymavlink's decode builds them: arrays as lists, char fields (bytes)
    with their trailing NULs cut.

    Most messages need less than the general rule: with neither arrays nor char fields the
    arguments are the tuple itself (wire order = declaration order) or a reordering of it
    (operator.itemgetter). `unpacked_zero` (the struct unpacked from zeros) tells which
    elements are bytes; the struct format fixes that, whatever the bytes.
    """
    order_map, len_map = cls.orders, cls.lengths
    n = len(order_map)
    if sum(len_map) == len(len_map):  # no arrays
        picks = [(order_map[i], 0) for i in range(n)]
    else:
        picks = [(sum(len_map[: order_map[i]]), len_map[order_map[i]]) for i in range(n)]
    plan = tuple(
        (tip, length if length > 1 and not isinstance(unpacked_zero[tip], bytes) else 0,
         isinstance(unpacked_zero[tip], bytes))
        for tip, length in picks
    )  # fmt: skip
    if any(length or is_bytes for _, length, is_bytes in plan):

        def general(t: tuple) -> list:
            return [
                list(t[tip : tip + length]) if length
                else (t[tip].rstrip(b"\x00") if is_bytes else t[tip])
                for tip, length, is_bytes in plan
            ]  # fmt: skip

        return general
    tips = [tip for tip, _, _ in plan]
    if tips == list(range(len(unpacked_zero))):
        return tuple  # (the tuple itself: tuple(t) is t)
    if n == 1:
        return lambda t: (t[tips[0]],)
    return operator.itemgetter(*tips)


@functools.cache
def _decoder(msg_id: int):
    """(class, CRC extra as one byte, payload struct, argument picker) for a known id, None
    otherwise (see _argument_picker)."""
    cls = mavlink.mavlink_map.get(msg_id)
    if cls is None:
        return None
    unpacker = cls.unpacker
    picker = _argument_picker(cls, unpacker.unpack(bytes(unpacker.size)))
    return cls, bytes((cls.crc_extra,)), unpacker, picker


@functools.cache
def _encoder(name: str):
    """(message id low 16 bits, high 8 bits, CRC extra as one byte, payload struct's pack,
    number of fields, getter, arrays) of a message name.

    getter takes the fields dict to the values in wire order (KeyError if one is missing).
    arrays lists, last first, (index in those values, length) of each array whose elements the
    class's own pack() passes to its struct one by one; None when there is none (char arrays go
    whole, as bytes).
    """
    cls = mavlink.mavlink_map.get(message_id(name))
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    wire = cls.ordered_fieldnames
    arrays = tuple(
        (at, n)
        for at, (f, n) in enumerate(zip(wire, cls.array_lengths, strict=True))
        if n and types[f] != "char"
    )
    if len(wire) == 1:
        (only,) = wire
        getter = lambda fields: (fields[only],)  # noqa: E731
    else:
        getter = operator.itemgetter(*wire)
    return (
        cls.id & 0xFFFF, cls.id >> 16, bytes((cls.crc_extra,)), cls.unpacker.pack,
        len(cls.fieldnames), getter, arrays[::-1] or None,
    )  # fmt: skip


def frame_message_id(frame: bytes) -> int | None:
    """The message id in the header of a MAVLink 2 frame, None for anything else (a MAVLink 1
    frame, a datagram shorter than a header). Reads the header only: no CRC or length check."""
    if len(frame) >= mavlink.HEADER_LEN_V2 and frame[0] == _V2:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    return None


def is_set_attitude_target(frame: bytes) -> bool:
    """True when `frame` is a MAVLink 2 frame of a SET_ATTITUDE_TARGET (by its header)."""
    return frame_message_id(frame) == mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET


def is_signed_frame(frame: bytes) -> bool:
    """True when `frame` is a MAVLink 2 frame whose incompatibility flags say it is signed."""
    return len(frame) > 2 and frame[0] == _V2 and bool(frame[2] & mavlink.MAVLINK_IFLAG_SIGNED)


def result_name(result: int) -> str:
    """Short name of a COMMAND_ACK result ('DENIED'), its number for any other value."""
    return MAV_RESULT_NAMES.get(result, str(result))


def new_mavlink(sysid: int, compid: int) -> mavlink.MAVLink:
    """A MAVLink 2 encoder/parser with source (sysid, compid), robust parsing on, no file.

    Bad input comes back from `parse_buffer` as BAD_DATA messages instead of raising.
    """
    for name, value, low in (("sysid", sysid, 1), ("compid", compid, 0)):
        if not (isinstance(value, int) and low <= value <= 255):
            raise ValueError(f"MAVLink {name} must be an integer in [{low}, 255], got {value!r}")
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    return mav


def message_id(name: str) -> int:
    """Numeric id of a message by name ('ATTITUDE' -> 30); KeyError naming it if unknown."""
    try:
        return int(getattr(mavlink, f"MAVLINK_MSG_ID_{name.upper()}"))
    except AttributeError:
        raise KeyError(f"unknown MAVLink message {name!r}") from None


def message_name(msg_id: int) -> str | None:
    """Name of a message id, or None if the dialect does not define it."""
    cls = mavlink.mavlink_map.get(int(msg_id))
    return None if cls is None else cls.msgname


def starts_with_frame(data: bytes) -> bool:
    """True if `data` begins with a whole MAVLink 2 (or 1) frame of a known message whose CRC is
    right (a signature is not checked: that needs the key)."""
    n = len(data)
    if n >= _FRAME_MIN and data[0] == _V2:
        if data[2] & ~0x01:
            return False
        end = _FRAME_MIN + data[1]
        msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
        start = 1
    elif n >= 8 and data[0] == mavlink.PROTOCOL_MARKER_V1:
        end = 8 + data[1]
        msg_id = data[5]
        start = 1
    else:
        return False
    cls = mavlink.mavlink_map.get(msg_id)
    if cls is None or end > n:
        return False
    crc = data[end - 2] | (data[end - 1] << 8)
    return _crc16(bytes(data[start : end - 2]) + bytes((cls.crc_extra,))) == crc


def message(name: str, fields: dict) -> mavlink.MAVLink_message:
    """A message object of type `name` built from a fields dict (as bridge/codec.py returns)."""
    cls = mavlink.mavlink_map[message_id(name)]
    return cls(**fields)


class MavlinkStream:
    """Encoder and parser for one MAVLink 2 endpoint (sysid, compid), with counters.

    - `pack(msg)` numbers the message (sequence 0..255) and returns its bytes.
    - `parse(data)` returns the complete, valid messages in `data` (bytes may span calls); it never
      raises: corrupt frames, bad CRCs and unexpected errors are counted in `parse_errors`.
    """

    def __init__(self, sysid: int, compid: int) -> None:
        self.mav = new_mavlink(sysid, compid)
        self.parse_errors = 0
        self.signature_errors = 0  # unsigned, wrongly signed or replayed, with signing on
        self.unknown_messages = 0
        self.messages_parsed = 0
        self.last_error = ""

    @property
    def sysid(self) -> int:
        return self.mav.srcSystem

    @property
    def compid(self) -> int:
        return self.mav.srcComponent

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.mav.total_packets_sent += 1
        self.mav.total_bytes_sent += len(buf)
        return buf

    def encode(self, name: str, fields: dict) -> bytes:
        """pack(message(name, fields)), the same bytes; framed here unless the link signs."""
        mav = self.mav
        if mav.signing.sign_outgoing or not _FAST.encode:
            return self.pack(message(name, fields))
        id_low, id_high, crc_extra, pack, n_fields, getter, arrays = _encoder(name)
        try:
            # every field there and no other: as many keys as fields, and each field found
            values = getter(fields) if len(fields) == n_fields else None
        except KeyError:
            values = None
        if values is None:
            return self.pack(message(name, fields))  # pymavlink names what is missing or extra
        if arrays is None:
            payload = pack(*values)
        else:
            args = list(values)
            for at, n in arrays:  # (from the last array back, so that `at` stays right)
                v = args[at]
                args[at : at + 1] = [v[k] for k in range(n)]
            payload = pack(*args)
        # MAVLink 2 drops trailing zero bytes (pymavlink keeps at least one)
        payload = payload.rstrip(b"\x00") or payload[:1]
        seq = mav.seq
        buf = _HEADER.pack(
            _V2, len(payload), 0, 0, seq, mav.srcSystem, mav.srcComponent, id_low, id_high
        ) + payload  # fmt: skip
        buf += _CRC.pack(_crc16(buf[1:] + crc_extra))
        mav.seq = (seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        return buf

    def parse(self, data: bytes, *, datagram: bool = False) -> list[mavlink.MAVLink_message]:
        """The complete, valid messages in `data`; never raises.

        On a byte stream (serial, TCP: `datagram` False) a frame may span calls, so a partial
        frame at the end is kept for the next call. A datagram (UDP) is whole: with `datagram`
        True the bytes are parsed on their own, and whatever is left at the end (a frame cut
        short) is searched for frames one byte on and then discarded, counted as a parse error,
        so that it cannot hold back or swallow the frames of the next datagram.
        """
        good: list[mavlink.MAVLink_message] = []
        data = bytes(data)
        mav = self.mav
        if datagram and mav.buf_index != len(mav.buf):
            self._reset_parser()  # (a byte-stream call left bytes: not part of this datagram)
        if (
            _FAST.parse
            and mav.buf_index == len(mav.buf)
            and mav.signing.secret_key is None
            and mav.callback is None
            and not mavlink.MAVLINK_IGNORE_CRC
        ):
            i = self._parse_frames(data, good)
            if i == len(data):
                return good
            data = data[i:]
        self._parse_pymavlink(data, good)
        if datagram:
            while self.mav.buf_index < len(self.mav.buf):  # a frame cut short: it never ends
                self.parse_errors += 1
                self.last_error = "frame cut short at the end of a datagram"
                # resynchronise one byte on, as for a corrupt frame: a frame may start inside
                self.mav.buf_index += 1
                self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2
                self.mav.have_prefix_error = False
                self._parse_pymavlink(b"", good)
            self._reset_parser()
        return good

    def _parse_pymavlink(self, data: bytes, good: list) -> None:
        """Feed data to pymavlink's parser and sort out every message it then has."""
        signing = self.mav.signing
        guard = signing.secret_key is not None
        try:
            if guard:
                saved = dict(signing.stream_timestamps)
            m = self.mav.parse_char(data)
            while m is not None:
                if guard and m.get_type() == "BAD_DATA":
                    # pymavlink stores a stream's signing timestamp before it checks the
                    # signature, so a forged frame with a far-future timestamp would make every
                    # genuine frame of that stream look replayed: undo what a refused frame set.
                    signing.stream_timestamps.clear()
                    signing.stream_timestamps.update(saved)
                self._sort(m, good)
                if guard:
                    saved = dict(signing.stream_timestamps)
                m = self.mav.parse_char(b"")
        except Exception as exc:  # noqa: BLE001 - whatever the bytes, never raise
            self.parse_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            log.debug("parser reset after %s", self.last_error)
            self._reset_parser()

    def _parse_frames(self, data: bytes, good: list) -> int:
        """Decode the whole, unsigned, valid MAVLink 2 frames at the start of data into good, as
        pymavlink's decode would; returns where the first other byte is (pymavlink's turn)."""
        mav = self.mav
        header = mavlink.MAVLink_header
        n = len(data)
        i = count = 0
        while n - i >= _FRAME_MIN and data[i] == _V2 and data[i + 2] == 0:
            mlen = data[i + 1]
            end = i + _FRAME_MIN + mlen
            if end > n:
                break
            msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
            spec = _decoder(msg_id)
            if spec is None:
                break
            cls, crc_extra, payload_struct, picker = spec
            crc = data[end - 2] | (data[end - 1] << 8)
            if _crc16(data[i + 1 : end - 2] + crc_extra) != crc:
                break
            csize = payload_struct.size
            if mlen >= csize:
                payload = data[i + 10 : i + 10 + csize]
            else:  # (trailing zeros cut by the sender)
                payload = data[i + 10 : end - 2] + bytes(csize - mlen)
            try:
                m = cls(*picker(payload_struct.unpack(payload)))
            except Exception:  # noqa: BLE001 - pymavlink's decode reports it as BAD_DATA
                break
            msgbuf = bytearray(data[i:end])
            m._signed = False
            m._msgbuf = msgbuf
            m._payload = msgbuf[6:-2]  # (sic: pymavlink's decode cuts 6 bytes for v2 as well)
            m._crc = crc
            m._header = header(msg_id, 0, data[i + 3], mlen, data[i + 4], data[i + 5], data[i + 6])
            good.append(m)
            count += 1
            i = end
        if count:  # pymavlink's counters and parser state after these frames
            mav.total_bytes_received += i
            mav.total_packets_received += count
            mav.expected_length = _FRAME_MIN
            mav.have_prefix_error = False
            self.messages_parsed += count
        return i

    def _sort(self, m: mavlink.MAVLink_message, good: list) -> None:
        kind = m.get_type()
        if kind == "BAD_DATA":
            self.parse_errors += 1
            self.last_error = str(getattr(m, "reason", "bad data"))
            if self.last_error == "Invalid signature":
                self.signature_errors += 1
            if self.last_error not in ("Bad prefix", "Invalid signature"):
                # pymavlink drops the whole would-be frame; resynchronise one byte later instead
                # (as the C library does), so a corrupt header does not swallow the frames after it.
                # (A frame refused for its signature was well formed: it is dropped whole.)
                frame = bytes(m.data)
                if self.mav.buf_index >= len(frame):  # the frame is still in the buffer: rewind
                    self.mav.buf_index -= len(frame) - 1
                else:  # the parser emptied its buffer after the frame
                    self.mav.buf = bytearray(frame[1:]) + self.mav.buf[self.mav.buf_index :]
                    self.mav.buf_index = 0
        elif kind.startswith("UNKNOWN"):
            self.unknown_messages += 1
        else:
            self.messages_parsed += 1
            good.append(m)

    def _reset_parser(self) -> None:
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        self.mav.have_prefix_error = False

    def enable_signing(
        self,
        secret_key: bytes,
        initial_timestamp: int,
        *,
        link_id: int = 0,
        sign_outgoing: bool = True,
        accept_unsigned: bool = False,
    ) -> None:
        """MAVLink 2 signing with a 32-byte key, enforced on input (unsigned rejected by default).

        `initial_timestamp` is in the signing unit (10 us since 2015-01-01); the caller supplies
        it so that no wall clock is read here. Rejections count as parse errors.
        """
        key = bytes(secret_key)
        if len(key) != SIGNING_KEY_BYTES:
            raise ValueError(f"signing key must be {SIGNING_KEY_BYTES} bytes, got {len(key)}")
        s = self.mav.signing
        s.secret_key = key
        s.timestamp = int(initial_timestamp)
        s.link_id = int(link_id)
        s.sign_outgoing = bool(sign_outgoing)
        s.allow_unsigned_callback = (lambda _mav, _msg_id: True) if accept_unsigned else None

    def signing_state(self) -> SigningState | None:
        """What a restart must not forget (bridge/signing.py): the next own signing timestamp and
        the last timestamp accepted on each incoming (link id, system id, component id) stream;
        None without signing."""
        s = self.mav.signing
        if s.secret_key is None:
            return None
        return SigningState(int(s.timestamp), dict(s.stream_timestamps))

    def restore_signing_state(self, state: SigningState) -> None:
        """Take up a saved signing state (call after `enable_signing`): own timestamps go on from
        the larger of the current and the saved one, and each saved stream's last timestamp is
        known again, so a frame signed before the restart is refused as a replay."""
        s = self.mav.signing
        if s.secret_key is None:
            raise ValueError("restore_signing_state needs signing enabled first")
        s.timestamp = max(int(s.timestamp), int(state.timestamp))
        for key, ts in state.streams.items():
            s.stream_timestamps[key] = max(int(ts), s.stream_timestamps.get(key, 0))


PYMAVLINK_CHECKED = ("2.4.50",)
"""The pymavlink releases the fast framing and parsing were checked against (the all-messages
comparison in tests/bridge/test_mavlink_frames.py). pyproject.toml admits 2.4.50 up to 2.5; an
earlier release lacks what this module and the message set rely on (2.4.47: no `mcrf4xx`;
2.4.48-2.4.49: SYS_STATUS without its extended sensor fields)."""

PARSER_FIELDS = ("buf", "buf_index", "expected_length", "have_prefix_error",
                 "total_bytes_received", "total_packets_received", "total_packets_sent",
                 "total_bytes_sent", "seq")  # fmt: skip
"""pymavlink's MAVLink parser fields that the fast path reads or writes."""

MESSAGE_FIELDS = ("_signed", "_msgbuf", "_payload", "_crc", "_header")
"""pymavlink's private message fields that the fast parser writes."""


class _FastPaths:
    """Whether MavlinkStream frames (`encode`) and parses (`parse`) plain MAVLink 2 itself, decided
    once, at import, by `self_check`: on a pymavlink whose message objects or parser state are not
    what the fast paths write, each falls back to pymavlink's own packer or parser (the same
    bytes and objects, slower) with a warning, never to different bits."""

    encode = True
    parse = True
    why = ""


_FAST = _FastPaths()


def self_check() -> str:
    """Compare the fast paths with pymavlink's own on messages of every kind the plans handle
    (plain fields, reordered fields, arrays, char fields, a zero-cut payload); turn off whichever
    differs. Returns why one was turned off ("" when both agree)."""
    samples = [
        ("HEARTBEAT", dict(type=1, autopilot=12, base_mode=217, custom_mode=393216,
                           system_status=4, mavlink_version=3)),
        ("SET_ATTITUDE_TARGET", dict(time_boot_ms=5, target_system=1, target_component=1,
                                     type_mask=128, q=[1.0, 0.0, 0.0, 0.0], body_roll_rate=0.1,
                                     body_pitch_rate=-0.2, body_yaw_rate=0.0, thrust=0.5)),
        ("STATUSTEXT", dict(severity=6, text=b"self check", id=0, chunk_seq=0)),
        ("NAMED_VALUE_FLOAT", dict(time_boot_ms=0, name=b"sigma", value=0.0)),
    ]  # fmt: skip
    _FAST.encode = _FAST.parse = True
    why = []
    missing = [f for f in PARSER_FIELDS if not hasattr(new_mavlink(1, 1), f)]
    if missing:
        why.append(f"its MAVLink parser has no {', '.join(missing)}")
    fast, ref = MavlinkStream(7, 1), MavlinkStream(7, 1)
    frames = b""
    try:
        for name, fields in samples:
            got, want = fast.encode(name, fields), ref.pack(message(name, fields))
            if got != want:
                why.append(f"{name} frames as {want.hex()}, the fast path as {got.hex()}")
            frames += want
    except Exception as exc:  # noqa: BLE001 - an unknown field or message: pymavlink's path
        why.append(f"encoding failed: {type(exc).__name__}: {exc}")
    if why:
        _FAST.encode = False
    parsed = []
    try:
        reference = new_mavlink(200, 191)
        m = reference.parse_char(frames)
        while m is not None:
            parsed.append(m)
            m = reference.parse_char(b"")
        own = MavlinkStream(200, 191)
        ours = own._parse_frames(frames, got_back := [])
        for a, b in zip(got_back, parsed, strict=True):
            da, db = dict(vars(a)), dict(vars(b))
            ha, hb = da.pop("_header", None), db.pop("_header", None)
            if type(a) is not type(b) or da != db or vars(ha) != vars(hb):
                keys = sorted(set(da) ^ set(db)) or [k for k in da if da[k] != db.get(k)]
                why.append(f"a parsed {b.get_type()} differs in {keys or ['_header']}")
                break
        state = ("total_bytes_received", "total_packets_received", "expected_length")
        if ours != len(frames) or any(getattr(own.mav, f) != getattr(reference, f) for f in state):
            why.append("the parser's counters and state differ after the same frames")
        for f in MESSAGE_FIELDS:
            if parsed and not hasattr(parsed[0], f):
                why.append(f"its messages have no {f}")
    except Exception as exc:  # noqa: BLE001
        why.append(f"parsing failed: {type(exc).__name__}: {exc}")
    if why:
        _FAST.parse = False
    _FAST.why = "; ".join(why)
    if _FAST.why:
        from importlib.metadata import version

        log.warning(
            "pymavlink %s (checked: %s): %s; framing and parsing with pymavlink's own code",
            version("pymavlink"), ", ".join(PYMAVLINK_CHECKED), _FAST.why,
        )  # fmt: skip
    return _FAST.why


self_check()
