"""MAVLink 2 message signing: the shared 32-byte key and the signing clock.

A key file holds the 32 key bytes either raw (exactly 32 bytes) or as 64 hexadecimal characters
(surrounding white space ignored); anything else is refused, naming the file and what was wrong.

The signing timestamp counts 10 microsecond units since 2015-01-01T00:00:00Z (MAVLink's signing
specification). Receivers reject a timestamp that does not increase on a stream, which is what
defeats replay. Lockstep runs derive it from simulated time and a fixed start, so that they read
no wall clock and stay reproducible.
"""

from __future__ import annotations

import binascii
import stat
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
