"""The dynamic average consensus (controllers/dynamic_consensus.py) alone: it tracks the average of
moving signals on random connected graphs and converges once they stop, a neighbour that leaves
(the others re-converge to their own average), one that joins (no jump) and one that comes back,
a link lost in one direction, one node's form equal to every node's at once, the moments' shift
to another reference, the float32 wire at 3 km from the origin, and refusals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from controllers import consensus as cs
from controllers import dynamic_consensus as dc

SETTINGS = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def connected_graphs(draw, min_n=3, max_n=8):
    """A random connected undirected graph: a random spanning tree plus random extra edges."""
    n = draw(st.integers(min_n, max_n))
    adj = np.zeros((n, n), dtype=bool)
    for i in range(1, n):
        j = draw(st.integers(0, i - 1))
        adj[i, j] = adj[j, i] = True
    for i, j in draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)),
                              max_size=n)):  # fmt: skip
        if i != j:
            adj[i, j] = adj[j, i] = True
    return adj


def true_average(sw: dc.DynamicConsensus, pos, sigma, nodes) -> np.ndarray:
    """(N, 29): the average of the given nodes' moments, about each node's own reference."""
    ref = sw.reference_ned_m
    return np.stack(
        [cs.local_moments(pos[nodes] - ref[i], sigma[nodes]).mean(axis=0) for i in range(sw.n)]
    )


def scaled_error(x, truth, nodes) -> float:
    """The largest error over the given nodes, each column over its own size in truth."""
    scale = np.maximum(np.abs(truth[nodes]).max(axis=0), 1e-9)
    return float(np.max(np.abs(x[nodes] - truth[nodes]) / scale))


def swarm_start(n: int, seed: int, origin=(3000.0, -2000.0, -300.0)):
    rng = np.random.default_rng(seed)
    p0 = rng.normal(scale=80.0, size=(n, 3)) + np.asarray(origin)
    v = rng.normal(scale=3.0, size=(n, 3)) + np.array([20.0, 5.0, 0.0])
    return p0, v, rng.uniform(0.2, 1.0, n)


# --- the moments about another reference -------------------------------------------------------


@given(
    st.integers(0, 2**31),
    st.tuples(*[st.integers(-40, 40)] * 3),
)
@settings(max_examples=30, deadline=None)
def test_shift_map_gives_the_moments_about_the_moved_reference(seed, cells):
    rng = np.random.default_rng(seed)
    p = rng.normal(scale=300.0, size=(6, 3))
    s = rng.uniform(0.0, 1.0, 6)
    d = np.asarray(cells, dtype=float) * dc.REFERENCE_CELL_M
    A, b = dc.shift_map(d)
    moved = cs.local_moments(p - d, s)
    got = cs.local_moments(p, s) @ A.T + b
    assert np.allclose(got, moved, rtol=1e-9, atol=1e-6 * np.abs(moved).max())


# --- tracking ---------------------------------------------------------------------------------


def gap(adj: np.ndarray, step: float) -> float:
    """The smallest non-zero eigenvalue of step (I - W): the disagreement's decay per exchange."""
    ev = np.sort(np.linalg.eigvalsh(np.eye(len(adj)) - cs.metropolis_weights(adj)))
    return step * ev[1]


def settling(adj: np.ndarray) -> int:
    """Exchanges for a disagreement to fall by e^-20 (and a few for the links to start)."""
    return int(20.0 / gap(adj, dc.DEFAULT_STEP)) + 10


@given(connected_graphs(max_n=6), st.integers(0, 2**31))
@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_tracks_moving_signals_and_converges_when_they_stop(adj, seed):
    """Positions flying ~20 m/s apart by a few m/s and readings swinging by 30 %: while they
    move, every node's error stays within twice the deviations' change per exchange over the
    graph's decay rate (the first-order form's bound); once they stop it shrinks to rounding."""
    n = len(adj)
    p0, v, s0 = swarm_start(n, seed)
    dt = 0.1  # 10 exchanges a second
    sw = dc.DynamicConsensus(n)
    nodes = np.arange(n)
    rate = gap(adj, dc.DEFAULT_STEP)
    moving = 40
    errors, changes, prev = [], [], None
    for k in range(moving + settling(adj)):
        t = min(k, moving) * dt
        pos = p0 + v * t
        sigma = s0 * (1.0 + 0.3 * np.sin(0.5 * t + np.arange(n)))
        x = sw.exchange(k, pos, sigma, adj)
        if k <= moving:
            truth = true_average(sw, pos, sigma, nodes)
            scale = np.maximum(np.abs(truth).max(axis=0), 1e-9)
            own = np.stack([cs.local_moments(pos[i : i + 1] - sw.reference_ned_m[i],
                                             sigma[i : i + 1])[0] for i in nodes])  # fmt: skip
            deviation = (own - truth) / scale
            if prev is not None:
                changes.append(np.abs(deviation - prev).max())
            prev = deviation
            errors.append(scaled_error(x, truth, nodes))
    during = max(errors[10:])
    assert during <= 2.0 * max(changes) / rate
    final = scaled_error(x, true_average(sw, pos, sigma, nodes), nodes)
    assert final < 1e-5 * during


def test_the_average_mode_is_exact_while_the_swarm_flies():
    """The r(k) - r(k-1) term carries the moving average: a swarm flying 20 m/s on a complete
    graph has the mean of the nodes' centroid estimates on the true centroid at every exchange
    (the sum is exact), and each node's estimate within a few per-exchange changes of it."""
    n = 5
    adj = ~np.eye(n, dtype=bool)
    p0, v, s0 = swarm_start(n, 3)
    sw = dc.DynamicConsensus(n)
    change = 0.1 * np.abs(v - v.mean(axis=0)).max()  # of p_i - c per exchange
    for k in range(100):
        pos = p0 + v * 0.1 * k
        x = sw.exchange(k, pos, s0, adj)
        c = x[:, :3] + sw.reference_ned_m
        assert np.abs(c.mean(axis=0) - pos.mean(axis=0)).max() < 1e-6
        if k > 30:
            assert np.abs(c - pos.mean(axis=0)).max() < 8.0 * change


# --- leave, join, come back -------------------------------------------------------------------


def common_sum(sw: dc.DynamicConsensus, nodes) -> np.ndarray:
    """The sum of the given nodes' states, each moved to node 0's reference."""
    out = np.zeros(cs.MOMENT_WIDTH)
    for i in nodes:
        A, b = dc.shift_map(sw.reference_ned_m[0] - sw.reference_ned_m[i])
        out += A @ sw.state[i] + b
    return out


@given(connected_graphs(min_n=4, max_n=5), st.integers(0, 2**31), st.data())
@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_a_neighbour_leaves_and_comes_back(adj, seed, data):
    """Converged, one node falls silent: once its links are dropped (forget_after exchanges)
    the others' states sum exactly to their own moments' sum again and they converge to their
    average; it comes back and all converge to everyone's average."""
    n = len(adj)
    leaver = data.draw(st.integers(0, n - 1))
    rest = np.flatnonzero(np.arange(n) != leaver)
    assume(cs.is_connected(adj, np.arange(n) != leaver))
    rest_adj = adj.copy()
    rest_adj[leaver] = rest_adj[:, leaver] = False
    pos, _, sigma = swarm_start(n, seed)
    sw = dc.DynamicConsensus(n)
    every = np.ones(n, dtype=bool)
    gone = every.copy()
    gone[leaver] = False
    k = 0

    def run(exchanges, active):
        nonlocal k
        for _ in range(exchanges):
            x = sw.exchange(k, pos, sigma, adj, active)
            k += 1
        return x

    settle = settling(adj)
    x = run(settle, every)
    assert scaled_error(x, true_average(sw, pos, sigma, np.arange(n)), np.arange(n)) < 1e-5
    run(dc.DEFAULT_FORGET_AFTER + 5, gone)
    own = cs.local_moments(pos[rest] - sw.reference_ned_m[0], sigma[rest]).sum(axis=0)
    assert np.allclose(common_sum(sw, rest), own, rtol=1e-9, atol=1e-9 * np.abs(own).max())
    x = run(settling(rest_adj[np.ix_(rest, rest)]), gone)
    assert scaled_error(x, true_average(sw, pos, sigma, rest), rest) < 1e-5
    x = run(settle, every)
    assert scaled_error(x, true_average(sw, pos, sigma, np.arange(n)), np.arange(n)) < 1e-5


def test_a_node_that_joins_starts_at_its_own_signal_and_moves_no_one_at_once():
    """Against a twin swarm that it never joins: at its first exchange the joiner's state is
    its own moments and no other state differs; its first flows come two exchanges later, to
    its neighbour only; then all converge to the average with it."""
    n = 6
    adj = np.zeros((n, n), dtype=bool)
    for i in range(n - 2):  # a path 0-1-2-3-4; node 5 joins next to 2
        adj[i, i + 1] = adj[i + 1, i] = True
    adj[2, 5] = adj[5, 2] = True
    pos, _, sigma = swarm_start(n, 11)
    sw, twin = dc.DynamicConsensus(n), dc.DynamicConsensus(n)
    before = np.ones(n, dtype=bool)
    before[5] = False
    settle = settling(adj[:5, :5])  # the path settled
    for k in range(settle):
        sw.exchange(k, pos, sigma, adj, before)
        twin.exchange(k, pos, sigma, adj, before)
    k = settle
    x = sw.exchange(k, pos, sigma, adj, None)
    y = twin.exchange(k, pos, sigma, adj, before)
    r5 = cs.local_moments(pos[5:6] - sw.reference_ned_m[5], sigma[5:6])[0]
    assert np.array_equal(x[5], r5)
    assert np.array_equal(x[:5], y[:5])
    x = sw.exchange(k + 1, pos, sigma, adj, None)
    y = twin.exchange(k + 1, pos, sigma, adj, before)
    assert np.allclose(x[:5], y[:5], rtol=1e-12, atol=0.0)
    x = sw.exchange(k + 2, pos, sigma, adj, None)
    y = twin.exchange(k + 2, pos, sigma, adj, before)
    # the others only by the weights their neighbour 2's new degree gives to what is left of
    # their own disagreement (1e-7 of it, settled); 2 by its first flow with the joiner
    change = np.abs(x - y) / np.abs(y[:5]).max(axis=0)
    assert change[[0, 1, 3, 4]].max() < 1e-7
    assert change[2].max() > 1e-3
    for k2 in range(k + 3, k + 3 + settling(adj)):
        x = sw.exchange(k2, pos, sigma, adj)
    every = np.arange(n)
    assert scaled_error(x, true_average(sw, pos, sigma, every), every) < 1e-5


def test_a_link_lost_in_one_direction_is_dropped_both_ways():
    """Node 0 hears 1 but 1 never hears 0: neither applies the link, so the average stays exact
    on the rest of the graph (a ring minus that link: a path)."""
    n = 5
    adj = np.zeros((n, n), dtype=bool)
    for i in range(n):
        adj[i, (i + 1) % n] = adj[(i + 1) % n, i] = True
    delivered = adj.copy()
    delivered[1, 0] = False  # 1 never receives 0's messages
    pos, _, sigma = swarm_start(n, 5)
    sw = dc.DynamicConsensus(n)
    for k in range(600):
        x = sw.exchange(k, pos, sigma, delivered)
    every = np.arange(n)
    assert scaled_error(x, true_average(sw, pos, sigma, every), every) < 1e-6
    assert not sw.flow[0, 1].any() and not sw.flow[1, 0].any()


def test_random_loss_in_each_direction_keeps_the_error_small():
    """10 % of the messages lost, each direction on its own: the acknowledgement misses a flow
    on one side only rarely (the two generals' residue), and the estimates stay near the average
    (the exact sum is off by those few increments)."""
    n = 8
    adj = ~np.eye(n, dtype=bool)
    rng = np.random.default_rng(2)
    pos, _, sigma = swarm_start(n, 9)
    sw = dc.DynamicConsensus(n)
    for k in range(600):
        x = sw.exchange(k, pos, sigma, adj & (rng.random((n, n)) >= 0.1))
    every = np.arange(n)
    assert scaled_error(x, true_average(sw, pos, sigma, every), every) < 2e-3


# --- one node's form is every node's ----------------------------------------------------------


@given(connected_graphs(max_n=6), st.integers(0, 2**31))
@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_nodes_from_their_messages_equal_the_all_nodes_form(adj, seed):
    n = len(adj)
    rng = np.random.default_rng(seed)
    p0, v, s0 = swarm_start(n, seed)
    v[0] = [0.0, 60.0, 0.0]  # node 0 crosses reference cells
    sw = dc.DynamicConsensus(n, forget_after=6)
    nodes = [dc.DynamicConsensusNode(i, forget_after=6) for i in range(n)]
    inbox: list[dc.MeshState] = []
    away = int(rng.integers(0, n))
    for k in range(60):
        pos = p0 + v * 0.1 * k
        sigma = s0 * (1.0 + 0.2 * np.cos(0.3 * k + np.arange(n)))
        delivered = adj & (rng.random((n, n)) >= 0.2)
        active = np.ones(n, dtype=bool)
        if 20 <= k < 35:
            active[away] = False  # leaves long enough to be forgotten, then comes back
        x = sw.exchange(k, pos, sigma, delivered, active)
        out = []
        for i in np.flatnonzero(active):
            got = [m for m in inbox if delivered[i, m.node]]
            out.append(nodes[i].exchange(k, pos[i], sigma[i], got))
        inbox = out
        for i in range(n):
            assert np.array_equal(nodes[i].reference_ned_m, sw.reference_ned_m[i])
            assert np.allclose(nodes[i].state, x[i], rtol=1e-9, atol=1e-9 * np.abs(x[i]).max())


# --- float32 on the wire ----------------------------------------------------------------------


def m_d_from(z: np.ndarray) -> np.ndarray:
    _, _, _, _, m, usable = cs.estimates(
        z[None, :], 1.0, ascent="compensated", compensate=True, hessian=True
    )
    assert usable[0]
    return m[0]


def test_float32_round_trip_at_3_km():
    """Ten aircraft 100 m apart, 3 km from the origin, in a quadratic field: the moments in
    float32 about the node's reference cell give the compensated m_d within 1e-4 rad of the
    float64 one; about the origin, float32 turns it by more than 0.01 rad (what the reference is
    for). The moments themselves: relative error at float32's own precision about the cell."""
    rng = np.random.default_rng(4)
    p = rng.normal(scale=100.0, size=(10, 3)) + np.array([2400.0, 1800.0, -300.0])
    src = np.array([2600.0, 2100.0, -320.0])
    sigma = np.exp(-np.sum(((p - src) / np.array([400.0, 300.0, 200.0])) ** 2, axis=1))
    exact = m_d_from(cs.local_moments(p, sigma).mean(axis=0))

    def angle(a, b):
        return float(np.arccos(np.clip(a @ b, -1.0, 1.0)))

    ref = dc.reference_cell(p[0]) * dc.REFERENCE_CELL_M
    about_ref = cs.local_moments(p - ref, sigma).mean(axis=0)
    wire = about_ref.astype(np.float32).astype(float)
    assert np.max(np.abs(wire - about_ref) / np.abs(about_ref)) < 1e-7
    assert angle(m_d_from(wire), exact) < 1e-4
    about_origin = cs.local_moments(p, sigma).mean(axis=0)
    wire0 = about_origin.astype(np.float32).astype(float)
    try:
        off = angle(m_d_from(wire0), exact)
    except AssertionError:  # not even usable
        off = np.pi
    assert off > 0.01


# --- refusals ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"step": 0.0}, "step"),
        ({"step": 1.5}, "step"),
        ({"forget_after": 0}, "forget_after"),
        ({"forget_after": 2.5}, "forget_after"),
        ({"cell_m": -1.0}, "cell_m"),
    ],
)
def test_bad_parameters_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        dc.DynamicConsensusNode(0, **kwargs)
    with pytest.raises(ValueError, match=match):
        dc.DynamicConsensus(3, **kwargs)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="node"):
        dc.DynamicConsensusNode(dc.MAX_NODES)
    with pytest.raises(ValueError, match="n must be"):
        dc.DynamicConsensus(dc.MAX_NODES + 1)
    node = dc.DynamicConsensusNode(0)
    node.exchange(5, np.zeros(3), 1.0, [])
    with pytest.raises(ValueError, match="exchange must increase"):
        node.exchange(5, np.zeros(3), 1.0, [])
    with pytest.raises(ValueError, match="pos_ned_m"):
        node.exchange(6, np.array([0.0, np.nan, 0.0]), 1.0, [])
    with pytest.raises(ValueError, match="sigma"):
        node.exchange(7, np.zeros(3), float("inf"), [])
    with pytest.raises(ValueError, match="beyond the reference grid"):
        dc.reference_cell(np.array([1e7, 0.0, 0.0]))
    sw = dc.DynamicConsensus(3)
    with pytest.raises(ValueError, match="exchange expects"):
        sw.exchange(0, np.zeros((2, 3)), np.zeros(3), np.ones((3, 3), dtype=bool))


def test_messages_not_of_the_exchange_before_are_ignored():
    a, b = dc.DynamicConsensusNode(0), dc.DynamicConsensusNode(1)
    m = b.exchange(0, np.array([10.0, 0.0, 0.0]), 1.0, [])
    a.exchange(0, np.zeros(3), 1.0, [])
    a.exchange(2, np.zeros(3), 1.0, [m])  # a message of exchange 0 at exchange 2: late
    assert a.ignored == 1 and a._heard[2] == 0
