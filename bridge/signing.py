"""MAVLink 2 message signing: the shared 32-byte key and the signing clock.

A key file holds the 32 key bytes either raw (exactly 32 bytes) or as 64 hexadecimal characters
(surrounding white space ignored); anything else is refused, naming the file and what was wrong.

The signing timestamp counts 10 microsecond units since 2015-01-01T00:00:00Z (MAVLink's signing
specification). Receivers reject a timestamp that does not increase on a stream, which is what
defeats replay. Lockstep runs derive it from simulated time and a fixed start, so that they read
no wall clock and stay reproducible.

Across a restart an end forgets the streams it has seen, and would accept again, as a new stream,
any frame signed less than a minute before its own timestamp. MAVLink's signing specification
(mavlink.io, Message signing, "Timestamp handling") asks that the timestamp be kept in persistent
storage, written regularly (at least once a minute), and that an end start from the larger of its
clock and the stored value. `save_signing_state` / `load_signing_state` keep that state, and the
last timestamp of every stream, in a small JSON file beside the key (`signing_state_path`).
"""

from __future__ import annotations

import binascii
import contextlib
import json
import logging
import os
import stat
import tempfile
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

KEY_BYTES = 32
MAX_KEY_FILE_BYTES = 1024  # 64 hex characters with any white space around them
SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01T00:00:00Z
LOCKSTEP_START_UNIX_S = 1_767_225_600  # 2026-01-01T00:00:00Z, the lockstep logs' epoch


class SigningKeyError(ValueError):
    """A signing key file that cannot be used; names the file and the reason."""


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte key in `path` (raw or hex)."""
    p = Path(path)
    try:
        # a key is a small regular file: a FIFO would block the open and a device such as
        # /dev/zero would read for ever, so neither is opened
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):
            raise SigningKeyError(f"signing key {str(p)!r}: not a regular file")
        if st.st_size > MAX_KEY_FILE_BYTES:
            raise SigningKeyError(
                f"signing key {str(p)!r}: {st.st_size} bytes, a key file holds 32 raw bytes or "
                "64 hex characters"
            )
        with open(p, "rb") as f:
            data = f.read(MAX_KEY_FILE_BYTES + 1)
    except OSError as exc:
        raise SigningKeyError(f"signing key {str(p)!r}: {exc.strerror}") from None
    if len(data) == KEY_BYTES:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return binascii.unhexlify(text)
        except (binascii.Error, ValueError):
            raise SigningKeyError(
                f"signing key {str(p)!r}: 64 characters but not hexadecimal"
            ) from None
    raise SigningKeyError(
        f"signing key {str(p)!r}: expected 32 raw bytes or 64 hex characters, got {len(data)} bytes"
    )


def signing_timestamp(unix_s: float) -> int:
    """MAVLink signing timestamp (10 us units since 2015-01-01) of a Unix time in seconds."""
    return int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000)


# --- signing state across restarts ------------------------------------------------------------

REPLAY_WINDOW = 6_000_000
"""How far (10 us units: one minute) a new stream's first timestamp may lie behind the receiver's
own timestamp and still be accepted (pymavlink and the C library)."""
MAX_TIMESTAMP = 2**48 - 1  # the signature's timestamp field is 48 bits
STATE_VERSION = 1

log = logging.getLogger(__name__)


class SigningStateError(ValueError):
    """A signing state file that cannot be read or written; names the file and the reason."""


@dataclass(frozen=True, slots=True)
class SigningState:
    """What one MAVLink 2 end must remember across a restart to refuse replays.

    `timestamp`: the last signing timestamp this end used (its own timestamps must go on upward).
    `streams`: per incoming stream (link id, system id, component id), the last timestamp accepted
    on it (a frame at or below it is a replay). `recovered`: True when the file was damaged and
    this is the fallback `load_signing_state` made of it.
    """

    timestamp: int
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)
    recovered: bool = False


def signing_state_path(key_path: str | Path, sysid: int) -> Path:
    """The state file of system `sysid` keyed by `key_path`: beside the key, one per system (a
    swarm shares one key, and each vehicle keeps its own streams)."""
    p = Path(key_path)
    return p.with_name(f"{p.name}.{int(sysid)}.state")


def _check_ts(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_TIMESTAMP:
        raise SigningStateError(f"{what} {value!r} is not a 48-bit timestamp")
    return value


def _check_id(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 255:
        raise SigningStateError(f"{what} {value!r} is not in [0, 255]")
    return value


def _state_from_json(text: str) -> SigningState:
    try:
        doc = json.loads(text)
    except ValueError as exc:
        raise SigningStateError(f"not JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("version") != STATE_VERSION:
        raise SigningStateError(f"not a version {STATE_VERSION} signing state")
    streams_doc = doc.get("streams")
    if not isinstance(streams_doc, list):
        raise SigningStateError("'streams' is not a list")
    streams: dict[tuple[int, int, int], int] = {}
    for s in streams_doc:
        if not isinstance(s, dict):
            raise SigningStateError(f"stream {s!r} is not an object")
        key = tuple(_check_id(s.get(k), k) for k in ("link_id", "sysid", "compid"))
        streams[key] = _check_ts(s.get("timestamp"), f"timestamp of stream {key}")
    return SigningState(_check_ts(doc.get("timestamp"), "timestamp"), streams)


def save_signing_state(path: str | Path, state: SigningState, *, durable: bool = True) -> None:
    """Write `state` to `path` atomically: a temporary file beside it, then os.replace, so that
    a reader sees the old file or the new one, never a part. With `durable` the data reach the
    disk before the rename (fsync); without, a machine crash may leave a damaged file, which
    `load_signing_state` handles. SigningStateError naming the file on failure."""
    p = Path(path)
    doc = {
        "version": STATE_VERSION,
        "timestamp": int(state.timestamp),
        "streams": [
            {"link_id": k[0], "sysid": k[1], "compid": k[2], "timestamp": int(v)}
            for k, v in sorted(state.streams.items())
        ],
    }
    data = (json.dumps(doc, indent=1) + "\n").encode("ascii")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    except OSError as exc:
        raise SigningStateError(f"signing state {str(p)!r}: {exc.strerror}") from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, p)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise SigningStateError(f"signing state {str(p)!r}: {exc.strerror}") from None


def load_signing_state(path: str | Path) -> SigningState | None:
    """The state saved in `path`; None if there is no such file (a first start).

    A file that exists but cannot be used (unreadable, truncated, not JSON, values out of range)
    is logged as a warning and replaced by a safe fallback (`recovered`): no stream is known, and
    the own timestamp is set one replay window past the file's modification time. A receiver
    accepts a new stream only within one replay window of its own timestamp, so nothing signed
    before the file was last written is accepted again, while a peer signing with its real clock
    is. (The file is written at least once a second and at every clean stop, so that covers
    everything captured before the restart but what was signed after the last write.)
    """
    p = Path(path)
    try:
        text = p.read_bytes().decode("ascii")
        return _state_from_json(text)
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError, SigningStateError) as exc:
        why = getattr(exc, "strerror", None) or str(exc)
    try:
        mtime_s = p.stat().st_mtime
    except OSError as exc:
        raise SigningStateError(f"signing state {str(p)!r}: {exc.strerror}") from None
    floor = signing_timestamp(mtime_s)
    log.warning(
        "signing state %r is damaged (%s): every stream is treated as new, and nothing signed "
        "before the file was last written (%s UTC) is accepted",
        str(p),
        why,
        datetime.fromtimestamp(mtime_s, timezone.utc).strftime("%Y-%m-%d %H:%M:%S"),
    )
    return SigningState(min(floor + REPLAY_WINDOW, MAX_TIMESTAMP), {}, recovered=True)
