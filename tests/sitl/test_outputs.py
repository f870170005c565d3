"""sitl/outputs.py: the tlog writer's records."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from bridge.mavlink import MavlinkStream
from sitl.outputs import LOCKSTEP_EPOCH_US, TlogWriter, tlog_frames


def test_tlog_records_are_the_struct_packed_timestamp_then_the_frame(tmp_path):
    """Each record is struct.pack(">Q", epoch_us + round(t_s * 1e6)) followed by the frame, for
    bytes and bytearray frames and times at, near and between microseconds."""
    rng = np.random.default_rng(3)
    times = [0.0, -0.0, 1e-6, 0.5e-6, 1.5e-6, 2.5e-6, 1e-7, 1234.5678905, 3600.0 * 24 * 365]
    times += rng.uniform(0.0, 1e5, 200).tolist() + list(np.float64(rng.uniform(0, 10, 20)))
    frames = [
        bytes(rng.integers(0, 256, int(n)).astype(np.uint8)) for n in rng.integers(0, 300, 64)
    ]
    path = tmp_path / "1.tlog"
    tl = TlogWriter(path)
    want = b""
    for k, t in enumerate(times):
        data = frames[k % len(frames)]
        if k % 3 == 0:
            data = bytearray(data)
        tl.write(t, data)
        want += struct.pack(">Q", LOCKSTEP_EPOCH_US + int(round(t * 1e6))) + bytes(data)
    tl.close()
    assert tl.records == len(times) and tl.error is None
    assert path.read_bytes() == want


_HB = dict(type=1, autopilot=12, base_mode=1, custom_mode=0, system_status=4, mavlink_version=3)
_NVF = dict(time_boot_ms=1234, name=b"sigma", value=0.5)


def mixed_frames() -> list[bytes]:
    """Unsigned and signed MAVLink 2 frames, one with its payload's trailing zeros cut."""
    plain = MavlinkStream(1, 1)
    signed = MavlinkStream(255, 190)
    signed.enable_signing(bytes(range(32)), 1)
    return [
        plain.encode("HEARTBEAT", _HB),
        plain.encode("NAMED_VALUE_FLOAT", _NVF),
        signed.encode("HEARTBEAT", _HB),  # 13 signature bytes after the CRC
        plain.encode("NAMED_VALUE_FLOAT", dict(_NVF, value=0.0)),  # trailing zeros cut
    ]


def test_tlog_frames_gives_back_every_frame_written(tmp_path):
    frames = mixed_frames()
    assert len(frames[2]) == len(frames[0]) + 13
    tl = TlogWriter(tmp_path / "1.tlog")
    for k, f in enumerate(frames):
        tl.write(0.1 * k, f)
    tl.close()
    assert tlog_frames(tmp_path / "1.tlog") == frames


def test_tlog_frames_names_a_record_that_is_no_frame(tmp_path):
    (tmp_path / "2.tlog").write_bytes(bytes(8) + b"\x00" * 12)
    with pytest.raises(ValueError, match="2.tlog: no MAVLink frame at byte 8"):
        tlog_frames(tmp_path / "2.tlog")


def mavutil_messages(path) -> tuple[list[str], int]:
    """The message types pymavlink's mavutil reads from a tlog, to its end, and the byte where it
    stopped."""
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(path))
    types = []
    while (m := mlog.recv_msg()) is not None:
        types.append(m.get_type())
    offset = mlog.f.tell()
    mlog.close()
    return types, offset


_CHILD = """
import resource, sys
from bridge.mavlink import MavlinkStream
from sitl.outputs import TlogWriter

limit = int(sys.argv[2])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
s = MavlinkStream(1, 1)
tl = TlogWriter(sys.argv[1])
for k in range(4000):
    nvf = dict(time_boot_ms=k, name=b"sigma", value=0.5)
    tl.write(0.01 * k, s.encode("NAMED_VALUE_FLOAT", nvf))
    if k % 7 == 0:
        tl.write(0.01 * k, s.encode("HEARTBEAT", dict(type=1, autopilot=12, base_mode=1,
                 custom_mode=0, system_status=4, mavlink_version=3)))
tl.close()
print(tl.records)
print(tl.error)
"""


def test_a_tlog_that_hits_the_file_size_limit_ends_at_its_last_whole_record(tmp_path):
    """A real write that fails part-way (RLIMIT_FSIZE: the kernel writes up to the limit, then
    EFBIG) leaves the tlog cut back to the last whole record: pymavlink reads it to its last byte
    with no bad data, and the writer says what failed."""
    import subprocess
    import sys

    path = tmp_path / "1.tlog"
    limit = 50_001  # not on a record's end
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(path), str(limit)],
        capture_output=True, text=True, timeout=60, check=True,
    ).stdout.split("\n")  # fmt: skip
    records, error = int(out[0]), out[1]
    assert "1.tlog" in error and "too large" in error.lower()
    size = path.stat().st_size
    assert 0 < size <= limit and limit - size < 200  # the records that fit, whole
    types, offset = mavutil_messages(path)
    assert offset == size and "BAD_DATA" not in types
    assert set(types) == {"NAMED_VALUE_FLOAT", "HEARTBEAT"}
    frames = tlog_frames(path)
    assert len(types) == records == len(frames)
    assert all(whole_frame(f) for f in frames)  # the last one too


def whole_frame(frame: bytes) -> bool:
    """pymavlink's own parser takes the frame as one whole, valid message."""
    from pymavlink.dialects.v20 import common

    msg = common.MAVLink(None).parse_buffer(frame)
    return bool(msg) and len(msg) == 1 and msg[0].get_type() != "BAD_DATA"
