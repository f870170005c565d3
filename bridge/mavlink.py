"""The one place pymavlink's message definitions are imported: MAVLink 2, `ardupilotmega` dialect.

`ardupilotmega` is a superset of `common`: every message of the contract (DESIGN.md section 7) is
in `common`, and a real ArduPilot's own messages still parse instead of arriving as unknown ids.

Lockstep use must not read the wall clock (FACTS.md). pymavlink's `MAVLink` object reads it once,
in its constructor (`startup_time`, never used by parsing or packing); `parse_buffer` and
`msg.pack(mav)` do not read it. `mavutil` (connections, which read the clock in places) is exposed
for `bridge/transport.py` only.
"""

from __future__ import annotations

import logging
import os

os.environ["MAVLINK20"] = "1"  # before any mavutil import, else MAVLink 1 silently (FACTS.md)

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

__all__ = [
    "mavlink",
    "mavutil",
    "MavlinkStream",
    "new_mavlink",
    "message",
    "message_id",
    "message_name",
]

log = logging.getLogger(__name__)

SIGNING_KEY_BYTES = 32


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
        """pack(message(name, fields))."""
        return self.pack(message(name, fields))

    def parse(self, data: bytes) -> list[mavlink.MAVLink_message]:
        good: list[mavlink.MAVLink_message] = []
        try:
            m = self.mav.parse_char(bytes(data))
            while m is not None:
                self._sort(m, good)
                m = self.mav.parse_char(b"")
        except Exception as exc:  # noqa: BLE001 - whatever the bytes, never raise
            self.parse_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            log.debug("parser reset after %s", self.last_error)
            self._reset_parser()
        return good

    def _sort(self, m: mavlink.MAVLink_message, good: list) -> None:
        kind = m.get_type()
        if kind == "BAD_DATA":
            self.parse_errors += 1
            self.last_error = str(getattr(m, "reason", "bad data"))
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
