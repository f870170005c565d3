"""bench/bench_swarm.py's reading of tlogs and its bytes-alone measurement."""

import importlib.util
from pathlib import Path

import pytest

from bridge.mavlink import MavlinkStream
from sitl.outputs import TlogWriter

_PATH = Path(__file__).resolve().parents[2] / "bench" / "bench_swarm.py"
_spec = importlib.util.spec_from_file_location("bench_swarm", _PATH)
bench_swarm = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_swarm)

HB = dict(type=1, autopilot=12, base_mode=1, custom_mode=0, system_status=4, mavlink_version=3)
NVF = dict(time_boot_ms=1234, name=b"sigma", value=0.5)


def _frames() -> list[bytes]:
    plain = MavlinkStream(1, 1)
    signed = MavlinkStream(255, 190)
    signed.enable_signing(bytes(range(32)), 1)
    return [
        plain.encode("HEARTBEAT", HB),
        plain.encode("NAMED_VALUE_FLOAT", NVF),
        signed.encode("HEARTBEAT", HB),  # 13 signature bytes after the CRC
        plain.encode("NAMED_VALUE_FLOAT", dict(NVF, value=0.0)),  # trailing zeros cut
    ]


def test_tlog_frames_gives_back_every_frame_written(tmp_path):
    frames = _frames()
    assert len(frames[2]) == len(frames[0]) + 13
    tl = TlogWriter(tmp_path / "1.tlog")
    for k, f in enumerate(frames):
        tl.write(0.1 * k, f)
    tl.close()
    assert bench_swarm.tlog_frames(tmp_path / "1.tlog") == frames


def test_tlog_frames_names_a_record_that_is_no_frame(tmp_path):
    (tmp_path / "2.tlog").write_bytes(bytes(8) + b"\x00" * 12)
    with pytest.raises(ValueError, match="2.tlog: no MAVLink frame at byte 8"):
        bench_swarm.tlog_frames(tmp_path / "2.tlog")


def test_bytes_alone_counts_messages_per_aircraft_and_second():
    frames = _frames()
    cost, rate = bench_swarm.bytes_alone([frames, frames[:2]], t_sim_s=2.0)
    assert rate == pytest.approx((4 + 2) / (2 * 2.0))
    assert cost > 0.0


def test_flight_stacks_alone_fly_in_external_mode():
    sc = bench_swarm.scenario_for(4, 2.0, "aerosonde")
    rate, crashed = bench_swarm.flight_stacks_alone(sc, 2.0)
    assert crashed == 0
    assert rate > 0.0


def test_bytes_bare_gives_the_frames_back_and_refuses_a_bad_crc():
    frames = _frames()
    # it raises unless it encodes every unsigned MAVLink 2 frame back to the same bytes (the
    # last one with its payload's trailing zeros cut); the signed frame is left out
    assert bench_swarm.bytes_bare([frames], t_sim_s=1.0) > 0.0
    bad = bytearray(frames[1])
    bad[-1] ^= 0xFF
    with pytest.raises(ValueError, match="bad CRC"):
        bench_swarm.bytes_bare([[frames[0], bytes(bad)]], t_sim_s=1.0)
