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
