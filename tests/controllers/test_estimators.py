"""controllers/estimators.py: where each aircraft's direction comes from, behind one interface.

Closed-form cases of the central estimator's rows, of `rally_or_hold` (follow, back to the rally
point, hold the course), and the seam itself: a Coordinator given an estimator of its own flies
that estimator's directions, whatever config.estimator says.
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers import estimators
from controllers.coordinator import Coordinator
from controllers.coordinator_config import CoordinatorConfig
from controllers.estimators import EstimateRows, rally_or_hold

N = 3
EAST = np.array([0.0, 1.0, 0.0])
NORTH = np.array([1.0, 0.0, 0.0])


def _rows(follow, rally, m_est=EAST):
    m = np.tile(m_est, (N, 1))
    return EstimateRows(m, np.asarray(follow), np.asarray(rally, float), np.zeros(N, bool), {})


def _flying_north():
    pos = np.zeros((N, 3))
    vel = np.tile(20.0 * NORTH, (N, 1))
    R = np.tile(np.eye(3), (N, 1, 1))  # body x north, level
    return pos, vel, R


def test_the_central_estimator_gives_every_aircraft_the_swarms_m_d_unless_it_holds():
    c = estimators.CentralEstimator(N)
    m_d = np.array([0.6, 0.8, 0.0])
    inside = np.ones(N, bool)
    rows = c.rows(0.0, np.zeros((N, 3)), np.ones(N), inside, inside, m_d, False, True)
    assert np.array_equal(rows.m_est, np.tile(m_d, (N, 1))) and rows.follow.all()
    assert rows.compensated.all() and not np.isfinite(rows.rally_ned_m).any()
    held = c.rows(0.0, np.zeros((N, 3)), np.ones(N), inside, inside, m_d, True, False)
    assert not held.follow.any() and not held.compensated.any()


def test_an_aircraft_that_follows_takes_its_estimates_direction():
    pos, vel, R = _flying_north()
    m = rally_or_hold(_rows([True] * N, np.full((N, 3), np.nan)), pos, vel, R, np.ones(N, bool))
    assert np.allclose(m, EAST)


def test_one_that_does_not_flies_back_to_its_rally_point_or_else_holds_its_course():
    pos, vel, R = _flying_north()
    rally = np.array([[0.0, -100.0, 0.0], [0.5, 0.0, 0.0], [np.nan] * 3])
    m = rally_or_hold(_rows([False] * N, rally), pos, vel, R, np.ones(N, bool))
    assert np.allclose(m[0], [0.0, -1.0, 0.0])  # 100 m west: back west
    assert np.allclose(m[1], NORTH)  # within REJOIN_MIN_M of it: its own course (north)
    assert np.allclose(m[2], NORTH)  # no rally point: its own course
    # the central estimator's hold (no rally point anywhere): every aircraft its own course
    m = rally_or_hold(_rows([False] * N, np.full((N, 3), np.nan)), pos, vel, R, np.ones(N, bool))
    assert np.allclose(m, NORTH)


class _Fixed:
    """An estimator of its own: every aircraft follows one fixed direction."""

    def __init__(self, m):
        self.m = np.asarray(m, float)
        self.calls = 0

    def rows(self, t_s, pos_ned_m, sigma, in_est, commandable, m_d, hold, compensated):
        self.calls += 1
        n = len(in_est)
        return EstimateRows(
            np.tile(self.m, (n, 1)), np.ones(n, bool), np.full((n, 3), np.nan),
            np.zeros(n, bool), {},
        )  # fmt: skip


@pytest.mark.parametrize("heading", [NORTH, EAST])
def test_a_coordinator_flies_the_estimator_it_is_given(heading):
    cfg = CoordinatorConfig(n_aircraft=4, airspeed_cmd_mps=25.0, field=lambda p: np.ones(len(p)))
    mine = _Fixed(heading)
    coord = Coordinator(cfg, estimator=mine)
    pos = np.array([[0, 0, -300], [50, 0, -310], [0, 50, -290], [40, 40, -305.0]])
    for i in range(4):
        coord.report(0.0, i, pos[i], 25.0 * NORTH, np.eye(3), 25.0)
    out = coord.step(0.0)
    assert mine.calls == 1
    assert np.allclose(out.m_d_each_ned, heading)
    # with the field flat there is no ascent direction: the central estimator would hold
    central = Coordinator(cfg)
    for i in range(4):
        central.report(0.0, i, pos[i], 25.0 * NORTH, np.eye(3), 25.0)
    assert np.allclose(central.step(0.0).m_d_each_ned, NORTH)


# --- NodeEstimator: one aircraft's estimator fed by the mesh -------------------------------------

MESH_HZ = 10.0
NODE_CFG = CoordinatorConfig(n_aircraft=1, airspeed_cmd_mps=25.0, estimator="consensus")
# eight aircraft about 3 km from the origin (the moments need the references), spread in 3D
SWARM_NED_M = np.array(
    [[3000, 2000, -300], [3100, 2000, -320], [3000, 2110, -280], [3090, 2100, -310],
     [2950, 2050, -340], [3050, 1940, -260], [3120, 2060, -295], [2980, 1980, -330.0]]
)  # fmt: skip
FIELD_A = np.array([0.3, 0.8, -0.2])


def _sigma(pos):
    return 10.0 + 1e-3 * (pos @ FIELD_A) + 1e-6 * np.sum((pos - pos.mean(axis=0)) ** 2, axis=1)


def _nodes(n, cfg=NODE_CFG, forget_after=20):
    from controllers.dynamic_consensus import DynamicConsensusNode

    return [
        estimators.NodeEstimator(
            cfg, i, DynamicConsensusNode(i, forget_after=forget_after), MESH_HZ
        )
        for i in range(n)
    ]


def _fly(nodes, pos, sigma, links, k0, k1, active=None):
    """Steps at the mesh slots k0..k1-1; what node j sent at slot k reaches i at slot k + 1
    when links[i][j]. Returns each node's rows at the last slot."""
    n = len(nodes)
    active = np.ones(n, bool) if active is None else active
    rows = [None] * n
    for k in range(k0, k1):
        t = k / MESH_HZ
        out = []
        for i, e in enumerate(nodes):
            if not active[i]:
                out.append([])
                continue
            rows[i] = e.rows(t, pos[i : i + 1], sigma[i : i + 1], np.ones(1, bool),
                             np.ones(1, bool), np.full(3, np.nan), True, False)  # fmt: skip
            out.append(e.take_outgoing())
        for i, e in enumerate(nodes):
            e.receive([m for j in range(n) if links[i][j] and i != j for m in out[j]])
    return rows


def _exact(pos, sigma, reach):
    """What every node converges to: consensus.estimates of the exact average moments."""
    from controllers import consensus, source_seeking

    z = consensus.local_moments(pos, sigma).mean(axis=0)[None, :]
    c, _, _, _, m, usable = consensus.estimates(
        z, NODE_CFG.min_lambda_m2, NODE_CFG.rel_lambda, ascent=NODE_CFG.ascent,
        compensate=reach >= source_seeking.MIN_COMPENSATED_ROBOTS,
        hessian=reach >= source_seeking.MIN_HESSIAN_ROBOTS,
    )  # fmt: skip
    assert usable[0]
    return c[0], m[0]


def test_nodes_of_a_complete_mesh_converge_to_the_swarms_estimate_and_follow_it():
    n = len(SWARM_NED_M)
    nodes = _nodes(n)
    sigma = _sigma(SWARM_NED_M)
    rows = _fly(nodes, SWARM_NED_M, sigma, np.ones((n, n), bool), 0, 60)
    c, m = _exact(SWARM_NED_M, sigma, n)
    for e, r in zip(nodes, rows, strict=True):
        assert e.reach == n and e.neighbours == n - 1 and e.exchanges == 60
        assert r.follow[0] and r.compensated[0]
        assert np.degrees(np.arccos(np.clip(r.m_est[0] @ m, -1, 1))) < 0.05
        # the rally point is the centroid estimate, back in the shared frame (3 km out)
        assert np.allclose(r.rally_ned_m[0], c, atol=0.05)
        assert np.allclose(c, SWARM_NED_M.mean(axis=0))


def test_before_the_mesh_has_spread_the_moments_no_node_follows():
    n = len(SWARM_NED_M)
    nodes = _nodes(n)
    rows = _fly(nodes, SWARM_NED_M, _sigma(SWARM_NED_M), np.ones((n, n), bool), 0, 1)
    # one exchange: each node has only its own moments (a point: degenerate), no rally point
    for r in rows:
        assert not r.follow[0] and not np.isfinite(r.rally_ned_m).any()
        assert r.extra["hold_each"][0]


def _line(n):
    links = np.zeros((n, n), bool)
    for i in range(n - 1):
        links[i, i + 1] = links[i + 1, i] = True
    return links


def test_reach_counts_the_node_its_neighbours_and_theirs_and_gates_following():
    n = 6
    nodes = _nodes(n)
    pos = SWARM_NED_M[:n]
    rows = _fly(nodes, pos, _sigma(pos), _line(n), 0, 40)
    # a line 0-1-2-3-4-5: two hops each way
    assert [e.reach for e in nodes] == [3, 4, 5, 5, 4, 3]
    assert [e.neighbours for e in nodes] == [1, 2, 2, 2, 2, 1]
    # min_live 4: the ends do not follow (too few reach them), whatever their state says
    assert not rows[0].follow[0] and not rows[5].follow[0]
    # fewer than 6 reach node 1: its direction is not the compensated form
    assert not rows[1].compensated[0]


def test_a_node_that_goes_silent_is_forgotten_after_forget_after_exchanges():
    n = 5
    forget = 10
    nodes = _nodes(n, forget_after=forget)
    pos = SWARM_NED_M[:n]
    sigma = _sigma(pos)
    full = np.ones((n, n), bool)
    _fly(nodes, pos, sigma, full, 0, 30)
    assert nodes[0].reach == 5
    active = np.array([True, True, True, True, False])
    _fly(nodes, pos, sigma, full, 30, 30 + forget)
    _fly(nodes, pos, sigma, full, 30 + forget, 31 + forget, active)  # its last heard: 30+forget-1
    assert nodes[0].reach == 5  # heard of within forget_after exchanges still
    _fly(nodes, pos, sigma, full, 31 + forget, 32 + 2 * forget, active)
    assert nodes[0].reach == 4 and nodes[1].reach == 4


def test_one_exchange_per_slot_whatever_the_step_rate_and_missed_slots_skipped():
    (e,) = _nodes(1)
    one = np.ones(1, bool)
    sent = []
    for step in range(48):  # 2 s at 24 Hz
        e.rows(step / 24.0, SWARM_NED_M[:1], np.ones(1), one, one, np.full(3, np.nan), True, False)
        sent += e.take_outgoing()
    assert [m.exchange for m in sent] == list(range(20))  # slots 0 .. 19, once each
    e.rows(2.55, SWARM_NED_M[:1], np.ones(1), one, one, np.full(3, np.nan), True, False)
    (m,) = e.take_outgoing()
    assert m.exchange == 25 and e.skipped == 5  # slots 20 .. 24 passed between two steps
    # no usable report (not in the estimate): no exchange, nothing sent
    e.rows(2.7, SWARM_NED_M[:1], np.ones(1), ~one, one, np.full(3, np.nan), True, False)
    assert e.take_outgoing() == []


def test_late_messages_and_its_own_are_not_used():
    from controllers.dynamic_consensus import MeshState

    a, b = _nodes(2)
    one = np.ones(1, bool)
    for t in (0.0, 0.1, 0.2, 0.3):
        a.rows(t, SWARM_NED_M[:1], np.ones(1), one, one, np.full(3, np.nan), True, False)
    old = MeshState(1, 1, np.zeros(29, np.float32), (0, 0, 0), (0, 0, 0))
    mine = MeshState(0, 3, np.zeros(29, np.float32), (0, 0, 0), (0, 0, 0))
    a.receive([old, mine])
    assert a.late == 2 and a.reach == 1


def test_a_node_estimator_is_for_one_aircraft_and_its_own_consensus_node():
    from controllers.dynamic_consensus import DynamicConsensusNode

    with pytest.raises(ValueError, match="n_aircraft must be 1"):
        estimators.NodeEstimator(
            CoordinatorConfig(n_aircraft=3, airspeed_cmd_mps=25.0), 0, DynamicConsensusNode(0), 10
        )
    with pytest.raises(ValueError, match="node_index 2"):
        estimators.NodeEstimator(NODE_CFG, 2, DynamicConsensusNode(1), 10.0)
    with pytest.raises(ValueError, match="mesh_rate_hz"):
        estimators.NodeEstimator(NODE_CFG, 0, DynamicConsensusNode(0), 0.0)


def _moving_error_deg(lag_compensation: bool, exchanges: int = 40) -> float:
    """Six nodes on a complete mesh flying apart (headings 20 deg apart, 25 m/s): the largest
    angle between a node's m_d_i and the exact average's at the last exchange."""
    from controllers.dynamic_consensus import DynamicConsensusNode

    n = 6
    nodes = [
        estimators.NodeEstimator(
            NODE_CFG, i, DynamicConsensusNode(i), MESH_HZ, lag_compensation=lag_compensation
        )
        for i in range(n)
    ]
    heading = np.radians(np.linspace(-10.0, 10.0, n) + 20.0)
    vel = 25.0 * np.c_[np.cos(heading), np.sin(heading), np.zeros(n)]
    one = np.ones(1, bool)
    out = [[] for _ in range(n)]
    for k in range(exchanges):
        pos = SWARM_NED_M[:n] + vel * k / MESH_HZ
        sigma = _sigma(pos)
        for i, e in enumerate(nodes):
            e.receive([m for j in range(n) if j != i for m in out[j]])
        rows = []
        for i, e in enumerate(nodes):
            rows.append(e.rows(k / MESH_HZ, pos[i : i + 1], sigma[i : i + 1], one, one,
                               np.full(3, np.nan), True, False))  # fmt: skip
        out = [e.take_outgoing() for e in nodes]
    _, m = _exact(pos, sigma, n)
    return max(
        float(np.degrees(np.arccos(np.clip(r.m_est[0] @ m, -1, 1)))) if r.follow[0] else 180.0
        for r in rows
    )


def test_a_nodes_own_lead_taken_out_its_estimate_tracks_a_swarm_that_flies_apart():
    # the first-order consensus alone: each node's own moments ahead of the others' (28.7 deg
    # off at 40 exchanges); less its own lead, 1.25 deg
    assert _moving_error_deg(True) < 2.0
    assert _moving_error_deg(False) > 10.0


# --- cohesion: a node's aircraft turned back toward its centroid estimate ---------------------

R_COH = 150.0


def _cohere(centroid, m=NORTH, pos=(0.0, 0.0, -300.0)):
    pos = np.asarray(pos, float)[None, :]
    return estimators.cohesion(np.asarray(m, float)[None, :], pos, pos + centroid, R_COH)[0]


def test_cohesion_leaves_an_aircraft_within_the_radius_alone():
    assert np.array_equal(_cohere([0.0, 149.0, 0.0]), NORTH)
    assert np.array_equal(_cohere([-100.0, -100.0, 0.0]), NORTH)  # 141 m: within


def test_cohesion_turns_toward_the_centroid_by_the_closed_form_weight():
    # r = 2 R east of it: w = 1, m + e = (1, 1, 0) / sqrt 2, 45 deg toward the centroid
    assert np.allclose(_cohere([0.0, 2 * R_COH, 0.0]), [2**-0.5, 2**-0.5, 0.0], atol=1e-12)
    # r = 1.5 R west: w = 0.5, (1, -0.5, 0) / |.|
    v = np.array([1.0, -0.5, 0.0])
    assert np.allclose(_cohere([0.0, -1.5 * R_COH, 0.0]), v / np.linalg.norm(v), atol=1e-12)
    # far beyond: w stays 1 (no more than 45 deg off m for a perpendicular centroid)
    assert np.allclose(_cohere([0.0, 40 * R_COH, 0.0]), [2**-0.5, 2**-0.5, 0.0], atol=1e-12)


def test_cohesion_is_horizontal_and_keeps_m_d_s_climb():
    # the centroid 500 m straight above: no horizontal offset, nothing to do
    assert np.array_equal(_cohere([0.0, 0.0, -500.0]), NORTH)
    # a climbing m and a centroid 2 R east and 100 m below: e is horizontal, the climb kept
    m = np.array([0.8, 0.0, -0.6])
    got = _cohere([0.0, 2 * R_COH, 100.0], m=m)
    v = m + np.array([0.0, 1.0, 0.0])
    assert np.allclose(got, v / np.linalg.norm(v), atol=1e-12) and got[2] < 0.0


def test_cohesion_passes_rows_without_a_direction_or_a_centroid_through():
    m = np.array([[np.nan] * 3, NORTH, NORTH])
    pos = np.zeros((3, 3))
    c = np.array([[0.0, 500.0, 0.0], [np.nan] * 3, [0.0, 500.0, 0.0]])
    got = estimators.cohesion(m, pos, c, R_COH)
    assert np.isnan(got[0]).all() and np.array_equal(got[1], NORTH)
    assert np.allclose(got[2], [2**-0.5, 2**-0.5, 0.0])


def test_a_node_beyond_its_cohesion_radius_flies_back_toward_its_centroid_estimate():
    """The node applies `cohesion` to its own estimate (the diagnostics keep the estimate as it
    was): with a 60 m radius, the aircraft about 90 m from the centroid turn in, those within
    stay on m_d_i."""
    import dataclasses

    n = len(SWARM_NED_M)
    cfg = dataclasses.replace(NODE_CFG, cohesion_radius_m=60.0)
    sigma = _sigma(SWARM_NED_M)
    plain = _fly(_nodes(n), SWARM_NED_M, sigma, np.ones((n, n), bool), 0, 20)
    cohered = _fly(_nodes(n, cfg), SWARM_NED_M, sigma, np.ones((n, n), bool), 0, 20)
    c = SWARM_NED_M.mean(axis=0)
    r = np.linalg.norm((c - SWARM_NED_M)[:, :2], axis=1)
    assert (r > 60.0).any() and (r <= 60.0).any()
    for i in range(n):
        raw = plain[i].m_est[0]
        assert np.allclose(cohered[i].extra["m_d_estimate_ned"][0], raw, atol=1e-12)
        want = estimators.cohesion(raw[None, :], SWARM_NED_M[i : i + 1], c[None, :], 60.0)[0]
        assert np.allclose(cohered[i].m_est[0], want, atol=1e-3)
        assert np.allclose(cohered[i].m_est[0], raw) == (r[i] <= 60.0)
