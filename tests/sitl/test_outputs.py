"""sitl/outputs.py: the tlog writer's records."""

from __future__ import annotations

import struct

import numpy as np

from sitl.outputs import LOCKSTEP_EPOCH_US, TlogWriter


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
