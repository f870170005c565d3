"""Distributed L_sigma: each aircraft's own swarm estimate, by average consensus over a mesh.

The central estimate (source_seeking.swarm_estimate) needs every aircraft's position and reading in
one place. Here each aircraft i keeps its own estimate of the swarm's averages and refreshes it
every control tick from its neighbours only (DESIGN.md section 9):

    r_i   = (p_i, sigma_i p_i, sigma_i, |sigma_i|, p_i p_i^T,   moments   (`local_moments`)
             and for the compensated ascent, with h = (n, e): sigma_i p_h p_h^T, the third
             moments p_h p_h p_i, the fourth p_h p_h p_h p_h)
    z(0)  = r;  z(k+1) = W(t) z(k),  k < K                     K rounds  (`consensus_rounds`)
    c_i   = avg(p)_i
    P_i   = avg(p p^T)_i - c_i c_i^T                            covariance
    L_i   = avg(sigma p)_i - avg(sigma)_i c_i                  = avg(sigma_j (p_j - c))_i
    m_d_i = L_i / |L_i|                                         (eq: md)          (`estimates`)

W is the Metropolis-Hastings weight matrix of the communication graph (Xiao, Boyd and Lall, "A
scheme for robust distributed sensor fusion based on average consensus", IPSN 2005; Xiao and Boyd,
"Fast linear iterations for distributed averaging", Systems & Control Letters 53, 2004):

    W_ij = 1 / (1 + max(d_i, d_j))   for an edge {i, j},   W_ii = 1 - sum_j W_ij,

with d_i the degree of i. W is symmetric, non-negative and doubly stochastic, so every round keeps
the sum of the states exactly (the average is invariant) and, on a connected graph, W^K -> (1/N)
1 1^T as K grows (geometrically, at the rate of W's second largest eigenvalue modulus). On a
graph of several components, W is block diagonal: each component converges to its own average.

The consensus is started again from the local moments each tick (the positions and readings move:
this is a static average consensus run on each tick's snapshot, not a dynamic one that would carry
its states over ticks). For a finite K that is the reason it is safe: every z_i is the convex
combination sum_j (W^K)_ij r_j, so each aircraft's c_i, P_i and L_i are exactly the centroid, the
covariance and L_sigma of a *weighted* deployment of the aircraft it has heard from (P_i is
positive semi-definite, c_i lies in the swarm's convex hull), and they equal the swarm's own when
W^K is the exact average (a complete graph: W = (1/N) 1 1^T after one round). A dynamic average
consensus (Zhu and Martinez, "Discrete-time dynamic average consensus", Automatica 46, 2010;
Freeman, Yang and Lynch, "Stability and convergence properties of dynamic average consensus
estimators", CDC 2006) tracks a moving average with fewer rounds per tick, but its states are not
convex combinations: P_i = avg(p p^T) - c c^T then cancels moments of ~1e7 m^2 to ~1e3 m^2 with
the tracking error in them, and P_i can be indefinite.

Every function is pure and batched over the N aircraft (a leading N axis); `metropolis_update` is
the same round written for one aircraft and its neighbours, which is what a node computes when the
states cross a real mesh (DESIGN.md section 9).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from scipy.sparse.csgraph import connected_components

from controllers.source_seeking import (
    ASCENT_FORMS,
    DEFAULT_REL_LAMBDA,
    HESSIAN_TERMS,
    REL_ZERO_L_SIGMA,
    compensated_direction,
    hessian_direction,
)

_THIRD = ((0, 0, 0), (0, 0, 1), (0, 1, 1), (1, 1, 1), (0, 0, 2), (0, 1, 2), (1, 1, 2))
"""The third moments the compensated ascent needs: p_a p_b p_c with two horizontal factors."""
_FOURTH = ((0, 0, 0, 0), (0, 0, 0, 1), (0, 0, 1, 1), (0, 1, 1, 1), (1, 1, 1, 1))
"""The fourth moments it needs: the horizontal ones."""

MOMENT_WIDTH = 29
"""Columns of `local_moments` (floats each aircraft sends per round): p (3), sigma p (3),
sigma (1), |sigma| (1), upper p p^T (6), and for the compensated ascent (the full horizontal
Hessian fit, from which the one-curvature fit's moments follow too): sigma p_n^2, sigma p_e^2,
sigma p_n p_e (3, source_seeking.HESSIAN_TERMS), the third moments `_THIRD` (7) and the fourth
`_FOURTH` (5)."""
_IU = np.triu_indices(3)
_COL2 = {(int(i), int(j)): 8 + k for k, (i, j) in enumerate(zip(*_IU, strict=True))}
_COL3 = {t: 17 + k for k, t in enumerate(_THIRD)}
_COL4 = {t: 24 + k for k, t in enumerate(_FOURTH)}


class Mesh(Protocol):
    """The communication graph of a tick: who hears whom, among the nodes in `nodes`."""

    def graph(self, t_s: float, pos_ned_m: np.ndarray, nodes: np.ndarray) -> np.ndarray:
        """(N, N) bool symmetric adjacency without self loops; rows outside `nodes` are False."""
        ...


def drop_mask(rng: np.random.Generator, n: int, drop_rate: float) -> np.ndarray:
    """(n, n) bool, symmetric, False diagonal: True where the undirected link {i, j} is lost this
    tick, each with probability drop_rate (one draw per unordered pair, from `rng`). Dropping both
    directions of a link together keeps W symmetric, so a round still keeps the sum."""
    if not 0.0 <= drop_rate < 1.0:
        raise ValueError(f"drop_rate must be in [0, 1), got {drop_rate}")
    u = rng.random((n, n))
    upper = np.triu(u < drop_rate, k=1)
    return upper | upper.T


def comm_graph(
    pos_ned_m: np.ndarray,
    live: np.ndarray,
    range_m: float,
    drop: np.ndarray | None = None,
) -> np.ndarray:
    """The disk graph: i and j are linked when both are live, within range_m of each other, and
    the link is not dropped. (N, 3), (N,), float, (N, N) or None -> (N, N) bool symmetric, no self
    loops. A NaN position links to nothing."""
    p = np.asarray(pos_ned_m, dtype=float)
    live = np.asarray(live, dtype=bool)
    if p.ndim != 2 or p.shape[1] != 3 or live.shape != p.shape[:1]:
        raise ValueError(f"comm_graph expects (N, 3) positions and (N,) live, got {p.shape}, "
                         f"{live.shape}")  # fmt: skip
    if not range_m > 0.0:
        raise ValueError(f"range_m must be > 0, got {range_m}")
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    adj = np.nan_to_num(d, nan=np.inf) <= range_m
    adj &= live[:, None] & live[None, :]
    np.fill_diagonal(adj, False)
    if drop is not None:
        drop = np.asarray(drop, dtype=bool)
        if drop.shape != adj.shape:
            raise ValueError(f"drop must be {adj.shape}, got {drop.shape}")
        adj &= ~(drop | drop.T)
    return adj


def _check_adjacency(adj: np.ndarray) -> np.ndarray:
    adj = np.asarray(adj, dtype=bool)
    if adj.ndim != 2 or adj.shape[0] != adj.shape[1]:
        raise ValueError(f"adjacency must be (N, N), got {adj.shape}")
    if not np.array_equal(adj, adj.T):
        raise ValueError("adjacency must be symmetric (undirected links)")
    if np.any(np.diag(adj)):
        raise ValueError("adjacency must have no self loops")
    return adj


def metropolis_weights(adj: np.ndarray) -> np.ndarray:
    """Metropolis-Hastings weights of an undirected graph (Xiao, Boyd and Lall 2005):
    W_ij = 1 / (1 + max(d_i, d_j)) on each edge, W_ii = 1 - sum_j W_ij, 0 elsewhere.
    (N, N) bool -> (N, N) float, symmetric and doubly stochastic; an isolated node has W_ii = 1."""
    adj = _check_adjacency(adj)
    deg = adj.sum(axis=1)
    W = np.where(adj, 1.0 / (1.0 + np.maximum(deg[:, None], deg[None, :])), 0.0)
    np.fill_diagonal(W, 1.0 - W.sum(axis=1))
    return W


def metropolis_update(
    x_i: np.ndarray, x_nbrs: np.ndarray, d_i: int, d_nbrs: np.ndarray
) -> np.ndarray:
    """One round at one node, from what its neighbours sent: x_i + sum_j w_ij (x_j - x_i) with
    w_ij = 1 / (1 + max(d_i, d_j)). (W,), (M, W), int, (M,) -> (W,). The row i of
    `metropolis_weights(adj) @ x`, written as a node computes it (it needs its neighbours' states
    and degrees only)."""
    x_i = np.asarray(x_i, dtype=float)
    x_nbrs = np.asarray(x_nbrs, dtype=float).reshape((-1,) + x_i.shape)
    w = 1.0 / (1.0 + np.maximum(int(d_i), np.asarray(d_nbrs, dtype=float)))
    return x_i + np.tensordot(w, x_nbrs - x_i, axes=(0, 0))


def consensus_rounds(states: np.ndarray, W: np.ndarray, rounds: int) -> np.ndarray:
    """K rounds of average consensus, z <- W z. (N, ...) states, (N, N) W -> (N, ...)."""
    if int(rounds) != rounds or rounds < 0:
        raise ValueError(f"rounds must be an integer >= 0, got {rounds}")
    z = np.asarray(states, dtype=float)
    flat = z.reshape(z.shape[0], -1)
    for _ in range(int(rounds)):
        flat = W @ flat
    return flat.reshape(z.shape)


def components(adj: np.ndarray) -> np.ndarray:
    """(N,) component label of each node of an undirected graph (scipy's connected_components)."""
    adj = _check_adjacency(adj)
    return connected_components(adj.astype(np.int8), directed=False)[1]


def is_connected(adj: np.ndarray, nodes: np.ndarray | None = None) -> bool:
    """True when the nodes in `nodes` (default: all) form one connected component of `adj`
    (a graph of zero or one node is connected)."""
    adj = _check_adjacency(adj)
    idx = np.arange(len(adj)) if nodes is None else np.flatnonzero(nodes)
    if len(idx) <= 1:
        return True
    sub = adj[np.ix_(idx, idx)]
    return int(connected_components(sub.astype(np.int8), directed=False)[0]) == 1


def reach_sets(W: np.ndarray, rounds: int) -> np.ndarray:
    """(N, N) bool: row i the nodes (itself included) that reach node i within `rounds` rounds,
    the non-zeros of its row of W^K (a node knows them by passing the ids it has heard of
    along)."""
    n = len(W)
    R = np.eye(n, dtype=bool)
    step = np.asarray(W) > 0.0
    for _ in range(int(rounds)):
        R_next = (R.astype(np.int64) @ step.astype(np.int64)) > 0
        if np.array_equal(R_next, R):  # nothing new reaches anyone: W^K's pattern is fixed
            break
        R = R_next
    return R


def reach_counts(W: np.ndarray, rounds: int) -> np.ndarray:
    """(N,) how many nodes (itself included) reach each node within `rounds` rounds: the non-zeros
    of its row of W^K (a node knows this by passing the ids it has heard of along)."""
    return reach_sets(W, rounds).sum(axis=1)


def _products(p: np.ndarray, terms) -> np.ndarray:
    """(N, len(terms)): the product of p's columns named by each index tuple."""
    return np.stack([np.prod(p[:, list(t)], axis=1) for t in terms], axis=1)


def local_moments(pos_ned_m: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Each aircraft's own moments r_i = (p_i, sigma_i p_i, sigma_i, |sigma_i|, upper(p_i p_i^T),
    sigma_i q_i, the third moments _THIRD, the fourth _FOURTH) with q_i = (p_n^2, p_e^2, p_n p_e)
    (source_seeking.HESSIAN_TERMS). (N, 3), (N,) -> (N, MOMENT_WIDTH)."""
    p = np.asarray(pos_ned_m, dtype=float)
    s = np.asarray(sigma, dtype=float)
    pp = p[:, :, None] * p[:, None, :]
    return np.concatenate(
        [
            p,
            s[:, None] * p,
            s[:, None],
            np.abs(s)[:, None],
            pp[:, _IU[0], _IU[1]],
            s[:, None] * _products(p, HESSIAN_TERMS),
            _products(p, _THIRD),
            _products(p, _FOURTH),
        ],
        axis=1,
    )


def estimates(
    z: np.ndarray,
    min_lambda_m2: float,
    rel_lambda: float = DEFAULT_REL_LAMBDA,
    rel_tol: float = REL_ZERO_L_SIGMA,
    ascent: str = "paper",
    compensate: np.ndarray | bool = True,
    hessian: np.ndarray | bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each aircraft's swarm numbers from its averaged moments z (N, MOMENT_WIDTH):
    (c (N, 3), P (N, 3, 3), eigenvalues of P ascending (N, 3), L (N, 3) = avg(sigma (p - c)),
    m_d (N, 3) unit or NaN, usable (N,) bool).

    usable is False where P_i is degenerate (lambda_min <= max(min_lambda_m2, rel_lambda
    lambda_max), as source_seeking.is_degenerate) or L_i has no direction (|L_i| <= rel_tol
    sqrt(trace P_i) avg|sigma|_i, the test of source_seeking.ascent_direction with the RMS radius
    for D); m_d is NaN there. L_i is L_sigma times D^2 (the paper's 1/D^2 scales, it does not
    turn: m_d is the same). ascent "compensated" takes m_d from
    source_seeking.compensated_direction instead where `compensate` (bool or (N,): the caller's
    test that at least MIN_COMPENSATED_ROBOTS aircraft reach i), with the same `usable`: it is
    then the central estimate's m_d when z is the exact average. Where `hessian` too (bool or
    (N,): at least MIN_HESSIAN_ROBOTS reach i) it is the full horizontal Hessian's
    (source_seeking.hessian_direction), elsewhere the one curvature's."""
    if ascent not in ASCENT_FORMS:
        raise ValueError(f"ascent must be one of {ASCENT_FORMS}, got {ascent!r}")
    z = np.asarray(z, dtype=float)
    c = z[:, 0:3]
    sp, s, sabs = z[:, 3:6], z[:, 6], z[:, 7]
    M = np.empty((len(z), 3, 3))
    M[:, _IU[0], _IU[1]] = z[:, 8:14]
    M[:, _IU[1], _IU[0]] = z[:, 8:14]
    P = M - c[:, :, None] * c[:, None, :]
    P = 0.5 * (P + np.swapaxes(P, 1, 2))
    ev = np.linalg.eigvalsh(P)
    L = sp - s[:, None] * c
    norm = np.linalg.norm(L, axis=-1)
    spread = np.sqrt(np.maximum(np.trace(P, axis1=1, axis2=2), 0.0))
    solid = ev[:, 0] > np.maximum(min_lambda_m2, rel_lambda * ev[:, -1])
    direction = (norm > rel_tol * spread * sabs) & (norm < np.inf)
    usable = solid & direction
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.where(usable[:, None], L / np.where(norm > 0, norm, 1.0)[:, None], np.nan)
    if ascent == "compensated":
        rows = usable & np.broadcast_to(np.asarray(compensate, dtype=bool), usable.shape)
        if rows.any():
            full = np.broadcast_to(np.asarray(hessian, dtype=bool), usable.shape)[rows]
            m[rows] = _compensated(z[rows], c[rows], P[rows], L[rows], s[rows], full)
            usable = usable & np.isfinite(m).all(axis=-1)
    return c, P, ev, L, m, usable


def _compensated(z, c, P, L, s, full) -> np.ndarray:
    """The compensated m_d from averaged moments (rows where usable): hessian_direction where
    `full`, compensated_direction elsewhere. The centred moments of q = (x_n^2, x_e^2, x_n x_e)
    minus their means, x = p - c, from the raw ones by the binomial expansion:
    avg(x_a x_b x_c) = M3_abc - (c_a M2_bc + c_b M2_ac + c_c M2_ab) + 2 c_a c_b c_c and
    avg(x_a x_b x_c x_d) = M4_abcd - (c_a M3_bcd + 3 more) + (c_a c_b M2_cd + 5 more)
    - 3 c_a c_b c_c c_d. The one curvature's u = q_1 + q_2."""

    def m2(i, j):
        return z[:, _COL2[tuple(sorted((i, j)))]]

    def m3(*t):
        return z[:, _COL3[tuple(sorted(t))]]

    def c3(a, b, d):  # avg(x_a x_b x_d)
        return (
            m3(a, b, d)
            - c[:, a] * m2(b, d)
            - c[:, b] * m2(a, d)
            - c[:, d] * m2(a, b)
            + 2.0 * c[:, a] * c[:, b] * c[:, d]
        )

    def c4(a, b, d, e):  # avg(x_a x_b x_d x_e), horizontal indices
        idx = (a, b, d, e)
        out = z[:, _COL4[tuple(sorted(idx))]] - 3.0 * np.prod(c[:, list(idx)], axis=1)
        for k in range(4):
            rest = idx[:k] + idx[k + 1 :]
            out = out - c[:, idx[k]] * m3(*rest)
        for k in range(4):
            for m in range(k + 1, 4):
                rest = tuple(idx[r] for r in range(4) if r not in (k, m))
                out = out + c[:, idx[k]] * c[:, idx[m]] * m2(*rest)
        return out

    terms = HESSIAN_TERMS
    P_xq = np.stack([np.stack([c3(a, b, d) for b, d in terms], axis=1) for a in range(3)], axis=1)
    P_qq = np.stack(
        [
            np.stack([c4(b, d, b2, d2) - P[:, b, d] * P[:, b2, d2] for b2, d2 in terms], axis=1)
            for b, d in terms
        ],
        axis=1,
    )
    sp = z[:, 3:6]
    L_q = np.stack(
        [
            z[:, 14 + j]
            - c[:, b] * sp[:, d]
            - c[:, d] * sp[:, b]
            + c[:, b] * c[:, d] * s
            - s * P[:, b, d]
            for j, (b, d) in enumerate(terms)
        ],
        axis=1,
    )
    out = np.empty_like(L)
    if full.any():
        out[full] = hessian_direction(P[full], L[full], P_xq[full], L_q[full], P_qq[full])
    one = ~full
    if one.any():
        e = np.array([1.0, 1.0, 0.0])  # u = q_1 + q_2
        P_xu, L_u, P_uu = P_xq[one] @ e, L_q[one] @ e, e @ P_qq[one] @ e
        out[one] = compensated_direction(P[one], L[one], P_xu, L_u, P_uu)
    return out


def max_pairwise_angle(m: np.ndarray, mask: np.ndarray | None = None) -> float:
    """The largest angle between two of the unit directions m (N, 3) (rows in `mask`, finite),
    rad; 0 for fewer than two."""
    m = np.asarray(m, dtype=float)
    ok = np.all(np.isfinite(m), axis=-1)
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool)
    u = m[ok]
    if len(u) < 2:
        return 0.0
    cos = np.clip(u @ u.T, -1.0, 1.0)
    return float(np.arccos(np.min(cos)))


__all__ = [
    "MOMENT_WIDTH",
    "Mesh",
    "comm_graph",
    "components",
    "consensus_rounds",
    "drop_mask",
    "estimates",
    "is_connected",
    "local_moments",
    "max_pairwise_angle",
    "metropolis_update",
    "metropolis_weights",
    "reach_counts",
    "reach_sets",
]
