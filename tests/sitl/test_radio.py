"""The mesh radio (sitl/radio.py): range from the true positions, loss within binomial bounds and
per direction, latency, the bandwidth and rate caps never exceeded over any 1 s window (frames
over them dropped), the counters, determinism for a seed, and refusals naming the key."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.radio import Radio, RadioConfig

FRAME = b"\xfd" + bytes(149)  # 150 bytes, a MESH_MOMENTS frame's length


def radio(n=3, seed=0, **config) -> Radio:
    values = dict(comm_range_m=100.0, mesh_drop_rate=0.0, mesh_latency_ms=0.0)
    values.update(config)
    return Radio(n, RadioConfig(**values), np.random.default_rng(seed))


def line(*north_m) -> np.ndarray:
    return np.array([[x, 0.0, 0.0] for x in north_m])


def test_range_is_the_true_positions_not_the_frame():
    r = radio()
    assert r.send(0.0, 0, FRAME, line(0.0, 99.0, 101.0))
    got = r.deliver(0.0)
    assert got == [[], [FRAME], []]
    assert r.counters["lost_range"].tolist() == [1, 0, 0]
    assert r.send(0.5, 2, FRAME, line(0.0, 99.0, 150.0))  # 2 moved: within 100 m of 1 now
    assert r.deliver(0.5) == [[], [FRAME], []]
    # a NaN position hears no one
    assert r.send(0.9, 0, FRAME, line(0.0, np.nan, 1.0))
    assert r.deliver(0.9) == [[], [], [FRAME]]


@pytest.mark.parametrize("drop_rate", [0.1, 0.5])
def test_loss_rate_is_within_binomial_bounds_and_per_direction(drop_rate):
    n, sends = 4, 2000
    r = radio(n=n, seed=3, mesh_drop_rate=drop_rate, mesh_rate_hz=1e9, mesh_bandwidth_bps=1e12)
    pos = line(0.0, 1.0, 2.0, 3.0)
    heard = np.zeros((sends, n, n), dtype=bool)  # heard[k, j, i]: j received i's k-th
    for k in range(sends):
        t = 0.001 * k
        for i in range(n):
            r.send(t, i, bytes([i]), pos)
        for j, frames in enumerate(r.deliver(t)):
            for f in frames:
                heard[k, j, f[0]] = True
    trials = sends * n * (n - 1)
    lost = trials - heard.sum()
    sd = np.sqrt(trials * drop_rate * (1 - drop_rate))
    assert abs(lost - trials * drop_rate) < 4.5 * sd
    assert r.counters["lost_drop"].sum() == lost
    # each direction draws on its own: both directions of a pair lost together at p^2
    both = (~heard[:, 0, 1] & ~heard[:, 1, 0]).sum()
    p2 = drop_rate**2
    assert abs(both - sends * p2) < 4.5 * np.sqrt(sends * p2 * (1 - p2))


def test_latency_delays_every_frame_by_the_same_time():
    r = radio(mesh_latency_ms=30.0)
    pos = line(0.0, 10.0, 20.0)
    r.send(1.0, 0, FRAME, pos)
    assert r.deliver(1.0) == [[], [], []] and r.in_flight == 2
    assert r.deliver(1.029) == [[], [], []]
    assert r.deliver(1.030) == [[], [FRAME], [FRAME]]
    assert r.in_flight == 0


def test_frames_fall_due_in_order():
    r = radio(mesh_latency_ms=10.0)
    pos = line(0.0, 10.0, 20.0)
    r.send(0.0, 0, b"a", pos)
    r.send(0.002, 2, b"b", pos)
    r.send(0.004, 0, b"c", pos)
    assert r.deliver(1.0)[1] == [b"a", b"b", b"c"]


@given(
    st.lists(st.tuples(st.floats(0.0, 0.2), st.integers(20, 400)), min_size=1, max_size=120),
    st.floats(200.0, 3000.0),
    st.integers(1, 20),
)
@settings(max_examples=40, deadline=None)
def test_the_caps_hold_over_every_1_s_window(gaps_and_sizes, bandwidth, rate):
    r = radio(n=2, mesh_bandwidth_bps=bandwidth, mesh_rate_hz=rate)
    pos = line(0.0, 1.0)
    t, sent = 0.0, []
    for gap_s, size in gaps_and_sizes:
        t += gap_s
        if r.send(t, 0, bytes(size), pos):
            sent.append((t, size))
    for t_end, _ in sent:  # every window (t_end - 1, t_end]
        inside = [s for t0, s in sent if t_end - 1.0 < t0 <= t_end + 1e-12]
        assert sum(inside) <= bandwidth and len(inside) <= rate
    c = r.counters
    assert c["tx_msgs"][0] == len(sent)
    assert c["tx_msgs"][0] + c["dropped_rate"][0] + c["dropped_bandwidth"][0] == len(gaps_and_sizes)
    assert c["tx_bytes_per_s_max"][0] <= bandwidth and c["tx_msgs_per_s_max"][0] <= rate


def test_ten_frames_a_second_of_150_bytes_fit_the_default_caps_and_an_eleventh_does_not():
    r = radio(n=2, mesh_bandwidth_bps=1500.0, mesh_rate_hz=10.0)
    pos = line(0.0, 1.0)
    assert all(r.send(0.1 * k, 0, FRAME, pos) for k in range(50))  # 10 Hz, float times
    assert not r.send(4.95, 0, FRAME, pos)  # an 11th within the last second: the rate cap
    assert r.counters["dropped_rate"][0] == 1
    s = radio(n=2, mesh_bandwidth_bps=1499.0, mesh_rate_hz=10.0)
    sent = [s.send(0.1 * k, 0, FRAME, pos) for k in range(20)]
    assert sent.count(False) > 0 and s.counters["dropped_bandwidth"][0] == sent.count(False)
    assert s.counters["tx_bytes_per_s_max"][0] <= 1499
    summary = r.summary()
    assert summary["mesh_msgs_per_s_max"] == 10 and summary["mesh_tx_bytes_per_s_max"] == 1500


def test_counters_count_both_ends():
    r = radio(n=3, mesh_latency_ms=5.0)
    pos = line(0.0, 10.0, 500.0)
    for k in range(5):
        r.send(0.1 * k, 0, FRAME, pos)
        r.send(0.1 * k + 0.01, 1, FRAME[:100], pos)
        r.deliver(0.1 * k + 0.05)
    c = r.counters
    assert c["tx_msgs"].tolist() == [5, 5, 0] and c["tx_bytes"].tolist() == [750, 500, 0]
    assert c["rx_msgs"].tolist() == [5, 5, 0] and c["rx_bytes"].tolist() == [500, 750, 0]
    assert c["lost_range"].tolist() == [5, 5, 0]
    assert c["rx_bytes_per_s_max"].tolist() == [500, 750, 0]


def _run(seed: int, pos_scale: float, last_m: float = 3.0) -> list:
    r = radio(n=4, seed=seed, comm_range_m=1e6, mesh_drop_rate=0.3)
    pos = line(0.0, 1.0, 2.0, last_m) * pos_scale
    out = []
    for k in range(40):
        for i in range(4):
            r.send(0.1 * k + 0.001 * i, i, bytes([i, k]), pos)
        out.append(r.deliver(0.1 * k + 0.01))
    return out


def test_deterministic_for_a_seed_and_the_draws_do_not_depend_on_positions():
    assert _run(1, 1.0) == _run(1, 1.0)
    assert _run(1, 1.0) != _run(2, 1.0)
    assert _run(1, 1.0) == _run(1, 1000.0)  # all in range either way: the same draws
    # node 3 out of everyone's range: what the others hear of one another is unchanged
    near, far = _run(1, 1.0), _run(1, 1.0, last_m=2e6)
    first3 = [[[f for f in got[j] if f[0] < 3] for j in range(3)] for got in near]
    assert first3 == [[got[j] for j in range(3)] for got in far]
    assert all(got[3] == [] for got in far)


@pytest.mark.parametrize(
    "key, value",
    [
        ("comm_range_m", 0.0),
        ("mesh_drop_rate", 1.0),
        ("mesh_drop_rate", -0.1),
        ("mesh_latency_ms", -1.0),
        ("mesh_latency_ms", float("nan")),
        ("mesh_bandwidth_bps", 0.0),
        ("mesh_rate_hz", float("inf")),
    ],
)
def test_bad_values_are_refused_naming_the_key(key, value):
    with pytest.raises(ValueError, match=key):
        RadioConfig(**{key: value})


def test_time_going_back_and_bad_nodes_are_refused():
    r = radio()
    r.send(1.0, 0, FRAME, line(0.0, 1.0, 2.0))
    with pytest.raises(ValueError, match="go back"):
        r.deliver(0.5)
    with pytest.raises(ValueError, match="node"):
        r.send(2.0, 3, FRAME, line(0.0, 1.0, 2.0))
    with pytest.raises(ValueError, match="pos_ned_m"):
        r.send(2.0, 0, FRAME, line(0.0, 1.0))


def test_nodes_over_the_radio_keep_within_the_caps_and_agree():
    """Ten nodes of the dynamic consensus exchanging real MESH_MOMENTS frames through the radio
    at 10 Hz (a ring of 120 m spacing, 250 m range, 10 % loss, 20 ms latency) for 6 s: every
    node sends at most 10 frames and 1500 bytes a second, nothing is dropped by the caps, and
    the nodes' centroid estimates agree with the true centroid to a metre."""
    from bridge.mesh_codec import MeshLink
    from controllers.dynamic_consensus import DynamicConsensusNode

    n = 10
    ang = 2 * np.pi * np.arange(n) / n
    pos = np.stack([190.0 * np.cos(ang), 190.0 * np.sin(ang), np.full(n, -300.0)], axis=1)
    pos += np.array([3000.0, -1000.0, 0.0])
    sigma = np.linspace(0.2, 0.9, n)
    r = Radio(n, RadioConfig(comm_range_m=250.0, mesh_drop_rate=0.1, mesh_latency_ms=20.0),
              np.random.default_rng(5))  # fmt: skip
    nodes = [DynamicConsensusNode(i) for i in range(n)]
    links = [MeshLink(i) for i in range(n)]
    inbox = [[] for _ in range(n)]
    for k in range(60):
        t = 0.1 * k
        for i in range(n):
            got = [m for f in inbox[i] for m in links[i].decode(f)]
            frame = links[i].encode(nodes[i].exchange(k, pos[i], sigma[i], got))
            assert r.send(t + 1e-4 * i, i, frame, pos)
        inbox = r.deliver(t + 0.099)
    s = r.summary()
    assert s["mesh_msgs_per_s_max"] <= 10 and s["mesh_tx_bytes_per_s_max"] <= 1500
    assert s["mesh_dropped_by_caps"] == 0 and r.counters["lost_range"].sum() > 0
    c = np.stack([nd.state[:3] + nd.reference_ned_m for nd in nodes])
    assert np.abs(c - pos.mean(axis=0)).max() < 1.0
