"""bench/bench_swarm.py's measurements of the bytes alone and of the flight stacks alone."""

import importlib.util
from pathlib import Path

import pytest

from tests.sitl.test_outputs import mixed_frames

_PATH = Path(__file__).resolve().parents[2] / "bench" / "bench_swarm.py"
_spec = importlib.util.spec_from_file_location("bench_swarm", _PATH)
bench_swarm = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_swarm)


def test_bytes_alone_counts_messages_per_aircraft_and_second():
    frames = mixed_frames()
    cost, rate = bench_swarm.bytes_alone([frames, frames[:2]], t_sim_s=2.0)
    assert rate == pytest.approx((4 + 2) / (2 * 2.0))
    assert cost > 0.0


def test_flight_stacks_alone_fly_in_external_mode():
    sc = bench_swarm.scenario_for(4, 2.0, "aerosonde")
    rate, crashed = bench_swarm.flight_stacks_alone(sc, 2.0)
    assert crashed == 0
    assert rate > 0.0


def test_bytes_bare_gives_the_frames_back_and_refuses_a_bad_crc():
    frames = mixed_frames()
    # it raises unless it encodes every unsigned MAVLink 2 frame back to the same bytes (the
    # last one with its payload's trailing zeros cut); the signed frame is left out
    assert bench_swarm.bytes_bare([frames], t_sim_s=1.0) > 0.0
    bad = bytearray(frames[1])
    bad[-1] ^= 0xFF
    with pytest.raises(ValueError, match="bad CRC"):
        bench_swarm.bytes_bare([[frames[0], bytes(bad)]], t_sim_s=1.0)
