"""The consensus estimator (controllers/consensus.py): Metropolis weights, K rounds against the
exact average on random connected graphs, components of a disconnected graph, symmetric link
drops, the per-node round, the per-aircraft estimates, and the coordinator flying each aircraft on
its own m_d_i."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers import consensus as cs
from controllers import coordinator as co
from controllers import so3, source_seeking
from controllers.coordinator_config import CoordinatorConfig
from controllers.fields import GaussianField

# --- graphs ------------------------------------------------------------------------------------


@st.composite
def connected_graphs(draw, min_n=2, max_n=12):
    """A random connected undirected graph: a random spanning tree plus random extra edges."""
    n = draw(st.integers(min_n, max_n))
    adj = np.zeros((n, n), dtype=bool)
    for i in range(1, n):
        j = draw(st.integers(0, i - 1))
        adj[i, j] = adj[j, i] = True
    extra = draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), max_size=2 * n))
    for i, j in extra:
        if i != j:
            adj[i, j] = adj[j, i] = True
    perm = np.asarray(draw(st.permutations(range(n))))
    return adj[np.ix_(perm, perm)]


def states_for(n: int, seed: int, width: int = 5) -> np.ndarray:
    return np.random.default_rng(seed).normal(scale=1000.0, size=(n, width))


def path_graph(n: int) -> np.ndarray:
    adj = np.zeros((n, n), dtype=bool)
    i = np.arange(n - 1)
    adj[i, i + 1] = adj[i + 1, i] = True
    return adj


# --- Metropolis weights and rounds ---------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(connected_graphs(), st.integers(0, 2**32 - 1))
def test_rounds_converge_to_the_exact_average_on_a_connected_graph(adj, seed):
    n = len(adj)
    x = states_for(n, seed)
    W = cs.metropolis_weights(adj)
    # Metropolis W is symmetric, non-negative and doubly stochastic (Xiao, Boyd, Lall 2005)
    np.testing.assert_array_equal(W, W.T)
    assert np.all(W >= 0.0)
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-14)
    assert np.array_equal(W > 0.0, adj | np.eye(n, dtype=bool))
    # the sum is kept by every round: after 7 rounds exactly (to rounding)
    np.testing.assert_allclose(cs.consensus_rounds(x, W, 7).sum(axis=0), x.sum(axis=0),
                               rtol=1e-12, atol=1e-8)  # fmt: skip
    # enough rounds for the slowest graph of 12 nodes (a path: |lambda_2| ~ 0.97): the average
    z = cs.consensus_rounds(x, W, 4000)
    np.testing.assert_allclose(z, np.broadcast_to(x.mean(axis=0), x.shape), atol=1e-6)
    assert cs.is_connected(adj)


@settings(max_examples=40, deadline=None)
@given(connected_graphs(min_n=3), st.integers(0, 2**32 - 1))
def test_the_error_to_the_average_falls_with_the_rounds(adj, seed):
    x = states_for(len(adj), seed)
    W = cs.metropolis_weights(adj)
    err = [np.linalg.norm(cs.consensus_rounds(x, W, k) - x.mean(axis=0)) for k in (0, 5, 20, 80)]
    # never grows (W is a contraction on the disagreement), and falls by the spectral gap:
    # |x(k) - avg| <= |lambda_2|^k |x(0) - avg| (Frobenius), |lambda_2| < 1 on a connected graph
    assert all(b <= a * (1 + 1e-12) + 1e-9 for a, b in zip(err, err[1:], strict=False))
    slem = np.sort(np.abs(np.linalg.eigvalsh(W)))[-2]
    assert slem < 1.0
    assert err[-1] <= slem**80 * err[0] * (1 + 1e-9) + 1e-9


def test_a_complete_graph_averages_in_one_round():
    n = 9
    adj = ~np.eye(n, dtype=bool)
    W = cs.metropolis_weights(adj)
    np.testing.assert_allclose(W, np.full((n, n), 1.0 / n), rtol=1e-15)
    x = states_for(n, 3)
    np.testing.assert_allclose(cs.consensus_rounds(x, W, 1), np.tile(x.mean(0), (n, 1)),
                               rtol=1e-13, atol=1e-10)  # fmt: skip


@settings(max_examples=40, deadline=None)
@given(connected_graphs(min_n=2, max_n=6), connected_graphs(min_n=2, max_n=6),
       st.integers(0, 2**32 - 1))  # fmt: skip
def test_a_disconnected_graph_keeps_each_components_own_average(a, b, seed):
    na, nb = len(a), len(b)
    adj = np.zeros((na + nb, na + nb), dtype=bool)
    adj[:na, :na], adj[na:, na:] = a, b
    x = states_for(na + nb, seed)
    W = cs.metropolis_weights(adj)
    z = cs.consensus_rounds(x, W, 3000)
    np.testing.assert_allclose(z[:na], np.tile(x[:na].mean(0), (na, 1)), atol=1e-6)
    np.testing.assert_allclose(z[na:], np.tile(x[na:].mean(0), (nb, 1)), atol=1e-6)
    assert not cs.is_connected(adj)
    assert cs.is_connected(adj, nodes=np.arange(na + nb) < na)  # one component on its own
    labels = cs.components(adj)
    assert len(set(labels[:na])) == 1 and len(set(labels[na:])) == 1
    assert labels[0] != labels[-1]
    # nobody hears from the other component within any number of rounds
    np.testing.assert_array_equal(cs.reach_counts(W, 50), [na] * na + [nb] * nb)


def test_an_isolated_aircraft_keeps_its_own_state():
    adj = np.zeros((4, 4), dtype=bool)
    adj[1, 2] = adj[2, 1] = True
    W = cs.metropolis_weights(adj)
    x = states_for(4, 5)
    z = cs.consensus_rounds(x, W, 10)
    np.testing.assert_array_equal(z[0], x[0])
    np.testing.assert_array_equal(z[3], x[3])


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 15), st.floats(0.0, 0.9), st.integers(0, 2**32 - 1))
def test_symmetric_link_drops_keep_the_sum(n, rate, seed):
    rng = np.random.default_rng(seed)
    drop = cs.drop_mask(rng, n, rate)
    np.testing.assert_array_equal(drop, drop.T)
    assert not np.any(np.diag(drop))
    p = rng.normal(scale=100.0, size=(n, 3))
    full = cs.comm_graph(p, np.ones(n, bool), 150.0)
    adj = cs.comm_graph(p, np.ones(n, bool), 150.0, drop)
    assert np.array_equal(adj, full & ~drop)
    x = states_for(n, seed)
    z = cs.consensus_rounds(x, cs.metropolis_weights(adj), 25)
    np.testing.assert_allclose(z.sum(axis=0), x.sum(axis=0), rtol=1e-12, atol=1e-8)


def test_drop_rate_draws_about_its_share_of_links_and_is_seeded():
    a = cs.drop_mask(np.random.default_rng(1), 200, 0.1)
    b = cs.drop_mask(np.random.default_rng(1), 200, 0.1)
    np.testing.assert_array_equal(a, b)
    share = a[np.triu_indices(200, 1)].mean()
    assert 0.09 < share < 0.11
    assert not cs.drop_mask(np.random.default_rng(1), 20, 0.0).any()
    for bad in (-0.1, 1.0, 1.5):
        with pytest.raises(ValueError, match="drop_rate"):
            cs.drop_mask(np.random.default_rng(1), 5, bad)


def test_comm_graph_links_live_aircraft_within_range():
    p = np.array([[0.0, 0, 0], [100.0, 0, 0], [250.0, 0, 0], [np.nan, 0, 0]])
    live = np.array([True, True, True, True])
    adj = cs.comm_graph(p, live, 150.0)
    assert adj[0, 1] and adj[1, 2] and not adj[0, 2] and not adj[3].any()
    adj = cs.comm_graph(p, np.array([True, False, True, True]), 150.0)
    assert not adj.any()
    with pytest.raises(ValueError, match="range_m"):
        cs.comm_graph(p, live, -1.0)
    with pytest.raises(ValueError, match="symmetric"):
        cs.metropolis_weights(np.array([[False, True], [False, False]]))


@settings(max_examples=40, deadline=None)
@given(connected_graphs(), st.integers(0, 2**32 - 1))
def test_the_node_round_is_the_matrix_round(adj, seed):
    """metropolis_update at each node, from its neighbours' states and degrees only, is row i of
    W @ x: what a companion computer computes is what the in-process rounds compute."""
    x = states_for(len(adj), seed)
    W = cs.metropolis_weights(adj)
    deg = adj.sum(axis=1)
    for i in range(len(adj)):
        nb = np.flatnonzero(adj[i])
        got = cs.metropolis_update(x[i], x[nb], deg[i], deg[nb])
        np.testing.assert_allclose(got, W[i] @ x, rtol=1e-12, atol=1e-9)


def test_reach_counts_grow_one_hop_per_round_on_a_path():
    W = cs.metropolis_weights(path_graph(7))
    np.testing.assert_array_equal(cs.reach_counts(W, 1), [2, 3, 3, 3, 3, 3, 2])
    np.testing.assert_array_equal(cs.reach_counts(W, 3), [4, 5, 6, 7, 6, 5, 4])
    np.testing.assert_array_equal(cs.reach_counts(W, 6), [7] * 7)


# --- the per-aircraft estimates ---------------------------------------------------------------


def deployment(n: int, seed: int):
    rng = np.random.default_rng(seed)
    p = np.array([2000.0, -800.0, -900.0]) + rng.uniform(-150, 150, size=(n, 3)) * [1, 1, 0.2]
    field = GaussianField((4500.0, 700.0, -450.0), (1200.0, 1200.0, 600.0))
    return p, field(p)


def test_the_exact_average_gives_the_central_estimate():
    p, s = deployment(10, 2)
    z = cs.consensus_rounds(cs.local_moments(p, s), cs.metropolis_weights(~np.eye(10, dtype=bool)),
                            1)  # fmt: skip
    c, P, ev, L, m, usable = cs.estimates(z, 1.0)
    c0, x0, P0, ev0, L0, m0 = source_seeking.swarm_estimate(p, s)
    assert usable.all()
    np.testing.assert_allclose(c, np.tile(c0, (10, 1)), atol=1e-9)
    np.testing.assert_allclose(P, np.tile(P0, (10, 1, 1)), rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(m, np.tile(m0, (10, 1)), atol=1e-9)
    D2 = np.max(np.sum(x0**2, axis=-1))
    np.testing.assert_allclose(L / D2, np.tile(L0, (10, 1)), rtol=1e-6, atol=1e-15)
    assert cs.max_pairwise_angle(m) < 1e-6


@pytest.mark.parametrize("n", [5, 6, 7, 8, 10])
@pytest.mark.parametrize("scale_m", [(1200.0, 1200.0, 600.0), (2400.0, 800.0, 600.0)])
def test_the_exact_average_gives_the_central_compensated_direction(n, scale_m):
    """From the averaged moments (sigma p_h p_h^T, the third and fourth moments among them)
    each aircraft's m_d is the central one of source_seeking.compensated_ascent: the full
    horizontal Hessian's with 8 or more aircraft, the one curvature's with 6 or 7 (and then not
    the paper's direction), the paper's with 5; in a round field and one three times longer
    north than east, over a tilted deployment 2 km from the origin whose heights follow the
    squares of the horizontal positions."""
    p, _ = deployment(n, 3)
    x = p - p.mean(axis=0)
    p[:, 2] += 0.08 * x[:, 0] + 2e-4 * x[:, 0] * x[:, 1] - 1e-4 * (x[:, 0] ** 2 - x[:, 1] ** 2)
    s = GaussianField((4500.0, 700.0, -450.0), scale_m)(p)
    z = cs.consensus_rounds(cs.local_moments(p, s), cs.metropolis_weights(~np.eye(n, dtype=bool)),
                            1)  # fmt: skip
    compensate = n >= source_seeking.MIN_COMPENSATED_ROBOTS
    full = n >= source_seeking.MIN_HESSIAN_ROBOTS
    *_, m, usable = cs.estimates(z, 1.0, ascent="compensated", compensate=compensate, hessian=full)
    x = p - p.mean(axis=0)
    central = source_seeking.compensated_ascent(x, s)
    assert usable.all()
    np.testing.assert_allclose(m, np.tile(central, (n, 1)), atol=1e-9)
    angle = np.degrees(np.arccos(min(1.0, central @ source_seeking.ascent_direction(p, s))))
    assert angle > 0.5 if compensate else angle < 1e-6
    if full:  # the one curvature's direction is another one
        *_, one, _ = cs.estimates(z, 1.0, ascent="compensated", compensate=True, hessian=False)
        assert np.degrees(np.arccos(min(1.0, central @ one[0]))) > 0.2
    with pytest.raises(ValueError, match="ascent must be one of"):
        cs.estimates(z, 1.0, ascent="gradient")


def test_the_moments_fit_one_mavlink_frame():
    """29 floats per aircraft per round (a later frame carries at most 58)."""
    p, s = deployment(9, 1)
    assert cs.local_moments(p, s).shape == (9, cs.MOMENT_WIDTH) and cs.MOMENT_WIDTH == 29


def test_aircraft_reached_by_different_counts_fit_each_its_own_way():
    """A (N,) hessian mask: the rows where it is set fit the whole horizontal Hessian, the
    others one curvature, row by row as when each is asked alone."""
    n = 10
    p, _ = deployment(n, 5)
    s = GaussianField((4500.0, 700.0, -450.0), (2400.0, 800.0, 600.0))(p)
    z = cs.consensus_rounds(cs.local_moments(p, s), cs.metropolis_weights(~np.eye(n, dtype=bool)),
                            1)  # fmt: skip
    mask = np.arange(n) % 3 == 0
    *_, m, _ = cs.estimates(z, 1.0, ascent="compensated", hessian=mask)
    *_, m_full, _ = cs.estimates(z, 1.0, ascent="compensated", hessian=True)
    *_, m_one, _ = cs.estimates(z, 1.0, ascent="compensated", hessian=False)
    np.testing.assert_array_equal(m[mask], m_full[mask])
    np.testing.assert_array_equal(m[~mask], m_one[~mask])
    assert np.linalg.norm(m_full[0] - m_one[0]) > 1e-3


@settings(max_examples=40, deadline=None)
@given(connected_graphs(min_n=5, max_n=12), st.integers(1, 6), st.integers(0, 2**32 - 1))
def test_a_few_rounds_give_a_weighted_deployment(adj, rounds, seed):
    """With K short of convergence each aircraft's numbers are those of a weighted deployment of
    the aircraft it heard from: P_i positive semi-definite, c_i inside their bounding box."""
    n = len(adj)
    p, s = deployment(n, seed % 1000)
    z = cs.consensus_rounds(cs.local_moments(p, s), cs.metropolis_weights(adj), rounds)
    c, P, ev, L, m, usable = cs.estimates(z, 1.0)
    scale = np.max(np.abs(p)) ** 2
    assert np.all(ev[:, 0] >= -1e-12 * scale)
    assert np.all(c >= p.min(axis=0) - 1e-9) and np.all(c <= p.max(axis=0) + 1e-9)
    norms = np.linalg.norm(m[usable], axis=-1)
    np.testing.assert_allclose(norms, 1.0, atol=1e-12)
    assert np.all(np.isnan(m[~usable]))


def test_an_aircraft_alone_has_no_usable_estimate():
    p, s = deployment(6, 4)
    z = cs.consensus_rounds(cs.local_moments(p, s), np.eye(6), 5)
    *_, m, usable = cs.estimates(z, 1.0)
    assert not usable.any() and np.isnan(m).all()


# --- the coordinator with estimator "consensus" --------------------------------------------------


class FixedMesh:
    def __init__(self, adj):
        self.adj = np.asarray(adj, dtype=bool)

    def graph(self, t_s, pos_ned_m, nodes):
        return self.adj & nodes[:, None] & nodes[None, :]


def _fly(mesh, n=10, seed=2, estimator="consensus", rounds=10):
    p, _ = deployment(n, seed)
    field = GaussianField((4500.0, 700.0, -450.0), (1200.0, 1200.0, 600.0))
    cfg = CoordinatorConfig(n, field_mode="virtual", field=field, estimator=estimator,
                               consensus_rounds=rounds)  # fmt: skip
    c = co.Coordinator(cfg, mesh=mesh)
    R = np.tile(so3.matrix_from_euler(0.0, 0.05, 0.0), (n, 1, 1))
    v = np.tile([30.0, 0.0, 0.0], (n, 1))
    c.report(0.0, np.arange(n), p, v, R, 30.0)
    return c.step(0.0)


def test_a_complete_mesh_flies_every_aircraft_on_the_central_m_d():
    n = 10
    central = _fly(None, estimator="central")
    out = _fly(FixedMesh(~np.eye(n, dtype=bool)))
    assert out.graph_connected and out.n_components == 1 and not out.hold_each.any()
    np.testing.assert_allclose(out.m_d_estimate_ned, np.tile(central.m_d_ned, (n, 1)), atol=1e-9)
    np.testing.assert_allclose(out.rate_frd_rps, central.rate_frd_rps, atol=1e-7)
    assert out.m_d_spread_rad < 1e-6
    assert central.hold_each is None and central.graph_connected is None


def test_a_split_mesh_holds_the_course_of_the_aircraft_in_too_small_a_component(caplog):
    n = 10
    adj = np.zeros((n, n), dtype=bool)
    adj[:7, :7] = True  # seven aircraft talk; three are alone
    np.fill_diagonal(adj, False)
    with caplog.at_level("WARNING"):
        out = _fly(FixedMesh(adj))
    assert not out.graph_connected and out.n_components == 4
    assert "not connected" in caplog.text
    np.testing.assert_array_equal(out.hold_each, [False] * 7 + [True] * 3)
    # an aircraft that holds flies its own horizontal course: no turn command
    held = out.m_d_each_ned[7:]
    np.testing.assert_allclose(held[:, 2], 0.0, atol=1e-12)
    assert np.all(np.isnan(out.m_d_estimate_ned[7:]))
    # the seven fly the seven's own estimate, one direction among them
    assert np.all(np.isfinite(out.m_d_estimate_ned[:7]))
    assert out.m_d_spread_rad < 1e-6


class SwitchedMesh:
    """A complete mesh until t_cut, then one with the last aircraft cut off."""

    def __init__(self, n, t_cut):
        self.n, self.t_cut = n, t_cut

    def graph(self, t_s, pos_ned_m, nodes):
        adj = ~np.eye(self.n, dtype=bool)
        if t_s >= self.t_cut:
            adj[-1, :] = adj[:, -1] = False
        return adj & nodes[:, None] & nodes[None, :]


def test_an_aircraft_that_loses_its_neighbours_flies_back_to_its_last_centroid():
    n = 10
    p, _ = deployment(n, 2)
    field = GaussianField((4500.0, 700.0, -450.0), (1200.0, 1200.0, 600.0))
    # (the direction each aircraft is given, not its rate: the m_d rate bound is off)
    cfg = CoordinatorConfig(n, field_mode="virtual", field=field, estimator="consensus",
                            consensus_rounds=10, m_d_rate_bound=False)  # fmt: skip
    c = co.Coordinator(cfg, mesh=SwitchedMesh(n, 1.0))
    R = np.tile(so3.matrix_from_euler(0.0, 0.05, 0.0), (n, 1, 1))
    v = np.tile([30.0, 0.0, 0.0], (n, 1))
    c.report(0.0, np.arange(n), p, v, R, 30.0)
    before = c.step(0.0)
    assert not before.hold_each.any()
    centroid = p.mean(axis=0)  # the complete mesh's exact average
    # the last aircraft flew 2 km away before it lost the others
    q = p.copy()
    q[-1] += [2000.0, 0.0, 0.0]
    c.report(1.0, np.arange(n), q, v, R, 30.0)
    after = c.step(1.0)
    assert after.hold_each[-1] and not after.hold_each[:-1].any()
    back = centroid - q[-1]
    np.testing.assert_allclose(after.m_d_each_ned[-1], back / np.linalg.norm(back), atol=1e-9)
    # one that never had an estimate holds its course (the too-short-range case)
    alone = co.Coordinator(cfg, mesh=FixedMesh(np.zeros((n, n), dtype=bool)))
    alone.report(0.0, np.arange(n), p, v, R, 30.0)
    out = alone.step(0.0)
    assert out.hold_each.all()
    np.testing.assert_allclose(out.m_d_each_ned[:, 2], 0.0, atol=1e-12)


def test_a_path_mesh_gives_each_aircraft_its_own_m_d():
    out = _fly(FixedMesh(path_graph(10)), rounds=3)
    ok = ~out.hold_each
    assert ok.sum() >= 4
    assert out.m_d_spread_rad > 1e-3  # three rounds on a path are far from the average


def test_consensus_needs_a_mesh_and_a_valid_round_count():
    with pytest.raises(ValueError, match="mesh"):
        co.Coordinator(CoordinatorConfig(5, estimator="consensus"))
    with pytest.raises(ValueError, match="estimator"):
        CoordinatorConfig(5, estimator="gossip")
    with pytest.raises(ValueError, match="consensus_rounds"):
        CoordinatorConfig(5, estimator="consensus", consensus_rounds=0)
