"""Dynamic average consensus over a radio: one exchange per mesh tick, states carried across ticks.

The static consensus of controllers/consensus.py starts again from the local moments every control
tick and runs K = 50 rounds within it: 50 messages per node per tick. A radio carries at most
`mesh_rate_hz` (10) messages a second per node, so here each node sends ONE message per mesh
exchange and its estimate tracks the moving averages across exchanges (DESIGN.md section 9).

The estimator: the first-order discrete dynamic average consensus (Zhu and Martinez,
"Discrete-time dynamic average consensus", Automatica 46, 2010; Kia, Van Scoy, Cortes, Freeman,
Lynch and Martinez, "Tutorial on dynamic average consensus", IEEE Control Systems 39(3), 2019,
its first strategy), written in its edge form, in which the correction for topology changes is
exact:

    x_i(k) = r_i(k) + sum_j f_ij(k)                         (r_i the node's own moments, now)
    f_ij  += alpha w_ij (x^_j(e) - x^_i(e))                 (once per exchange e on link {i, j})
    w_ij   = 1 / (1 + max(d_i, d_j))                        (Metropolis-Hastings, consensus.py)

with x^ the float32 values that went on the wire. As x_i(k+1) - x_i(k) = r_i(k+1) - r_i(k) + the
increments of the exchange, this is x <- x + alpha (W - I) x + (r(k+1) - r(k)), the first-order
form. Both ends compute the same increment from the same two wire values, so f_ji = -f_ij
(exactly in the reals; each node keeps its flows in float64) and sum_i x_i = sum_i r_i: the
average is tracked with no drift, and on a connected graph the disagreement decays at the rate
of alpha (I - W)'s smallest non-zero eigenvalue. For signals that stop moving x_i converges to
the exact average; for signals that move the error is bounded by their change per exchange over
that rate (on a complete graph, by one exchange's change: W = (1/N) 1 1^T).

The step: alpha = `DEFAULT_STEP` (1, the whole Metropolis step): the iteration is stable for
alpha (1 - lambda_min(W)) < 2, and Metropolis weights keep lambda_min(W) > -1.

Symmetry (a link lost in one direction is dropped both ways). Each message of exchange k carries
`heard`, ACK_DEPTH (3) masks: heard[q] names the nodes whose message of exchange k-1-q arrived.
Node i adds the increment of exchange e on {i, j} as soon as j's message e arrives, PROVISIONALLY,
when the two were neighbours both ways in the exchange before (j in heard_i(e), i in heard_j(e),
the latter read from j's message e); the weight uses d_i = |heard_i(e)| and d_j = |heard_j(e)|,
which both ends know then, and every link i uses at e is one of its d_i, so sum_j alpha w_ij < 1.
The first of j's messages e+1 .. e+3 to arrive says whether i's message e reached j, that is
whether j added the mirror increment: i then commits it, or takes it back. With no word from j
by then, i commits (the message most likely arrived). What is left of the two generals' problem:
a wrong guess needs three messages lost in a row and the one it is about (~ p^4 per link and
exchange for a loss rate p: 1e-4 at p = 0.1), and leaves one increment (of the neighbours'
disagreement, small once they track) in the sum while the link lives; a link that is dropped
takes both its flows, and any such error, with it. A provisional increment that is taken back
moves the node's estimate by that increment, once.

A neighbour that joins: its links start with f = 0, so its own state starts at its own signal
and every other estimate moves only by its increments as they come (no jump). A neighbour that
leaves (or a link that fades out of range): when a link has had no increment committed for
`forget_after` exchanges, both ends drop it, subtracting its accumulated flow f_ij from their
states (the "robust" correction): the sum over the remaining nodes is again the sum of their own
moments and their estimates re-converge to their average. Both ends decide the drop on the same
evidence (the commitments of exchanges ACK_DEPTH + 2 or more old, final at both ends), and a
drop takes the provisional increments with it, so the two flows leave together. A node that
comes back is a new link (f = 0) on both sides. A node that restarts from nothing must stay
silent for `forget_after` + ACK_DEPTH + 2 exchanges first, so that its neighbours have dropped
its old links.

The reference and float32. The moments are products of up to four coordinates; of positions 3 km
from the origin, avg(p^4) ~ 8e13 m^4 against a centred fourth moment of ~1e8 m^4 (a 100 m
swarm): float32's 6e-8 would leave 5 % of it. So each node forms its moments about its own
reference point, a corner of a `REFERENCE_CELL_M` (128 m) grid near itself (re-centred when it
moves more than a cell away), sends the cell with them, and a receiver shifts what it hears into
its own reference (`shift_map`, the binomial expansion; exact and affine, so the sum invariant
holds in any one reference). Moments about a point within a few hundred metres of the swarm keep
float32's relative precision where it matters (`test_float32_round_trip_at_3_km`).

`DynamicConsensusNode` is one node, from the messages it received (`MeshState`); `DynamicConsensus`
is every node at once for a lockstep runner, given who received whom (tested equal to the nodes).
Nodes are numbered 0 .. MAX_NODES - 1 (the `heard` masks are 32 bits).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from controllers.consensus import _FOURTH, _IU, _THIRD, MOMENT_WIDTH, local_moments
from controllers.source_seeking import HESSIAN_TERMS

DEFAULT_STEP = 1.0
"""alpha: the fraction of the Metropolis step taken per exchange (the whole step: on a complete
graph one exchange averages exactly)."""
DEFAULT_FORGET_AFTER = 20
"""Exchanges without a flow after which both ends drop a link (2 s at 10 Hz)."""
REFERENCE_CELL_M = 128.0
"""The reference grid's cell: a node's reference is a multiple of it (exact in float32)."""
MAX_NODES = 32
"""Nodes a `heard` mask can name."""
ACK_DEPTH = 3
"""Masks per message: who the node heard in each of the last ACK_DEPTH exchanges (the chances
a neighbour has to learn whether its message of an exchange arrived)."""
_NONE = -(2**62)
MAX_CELL = 2**15 - 1
"""A cell index's bound (int16 on the wire): +-4194 km at 128 m."""


def _columns() -> list[tuple[str, tuple[int, ...]]]:
    """Each moment column as (weight, coordinate indices): weight "1", "s" (sigma) or "a"
    (|sigma|), the column's value avg(weight prod_k p_idx[k])."""
    cols: list[tuple[str, tuple[int, ...]]] = [("1", (a,)) for a in range(3)]
    cols += [("s", (a,)) for a in range(3)] + [("s", ()), ("a", ())]
    cols += [("1", (int(i), int(j))) for i, j in zip(*_IU, strict=True)]
    cols += [("s", tuple(t)) for t in HESSIAN_TERMS]
    cols += [("1", t) for t in _THIRD] + [("1", t) for t in _FOURTH]
    assert len(cols) == MOMENT_WIDTH
    return cols


_COLS = _columns()
_INDEX = {(w, tuple(sorted(t))): c for c, (w, t) in enumerate(_COLS)}


def _shift_cells(dcell: tuple[int, int, int], cell_m: float) -> tuple[np.ndarray, np.ndarray]:
    """shift_map for a move of whole cells, kept (references move by cells)."""
    return _SHIFTS.get((dcell, cell_m)) or _SHIFTS.setdefault(
        (dcell, cell_m), shift_map(np.asarray(dcell, dtype=float) * cell_m)
    )


_SHIFTS: dict = {}


def _expansion() -> list[tuple[int, int, tuple[int, ...]]]:
    """(row, column or -1 for the constant, the coordinates of d in the coefficient) for every
    term of every column's binomial expansion (shift_map)."""
    terms = []
    for c, (w, idx) in enumerate(_COLS):
        for keep in itertools.product((True, False), repeat=len(idx)):
            kept = tuple(sorted(i for i, k in zip(idx, keep, strict=True) if k))
            dropped = tuple(i for i, k in zip(idx, keep, strict=True) if not k)
            terms.append((c, -1 if w == "1" and not kept else _INDEX[(w, kept)], dropped))
    return terms


_EXPANSION = _expansion()


def shift_map(d_ned_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A (29, 29), b (29,)) with local_moments(p - d, sigma) = A @ local_moments(p, sigma) + b:
    the moments about a reference moved by d. Each product prod_k (p_k - d_k) expands over the
    subsets S of its factors kept, prod_{k not in S} (-d_k) times the moment of S (the empty
    product of weight "1" is the constant 1, which goes to b). A difference of two moment vectors
    (a flow) moves by A alone."""
    d = [-float(v) for v in np.asarray(d_ned_m, dtype=float).reshape(3)]
    A = np.zeros((MOMENT_WIDTH, MOMENT_WIDTH))
    b = np.zeros(MOMENT_WIDTH)
    for row, col, dropped in _EXPANSION:
        coef = math.prod(d[i] for i in dropped)
        if col < 0:
            b[row] += coef
        else:
            A[row, col] += coef
    return A, b


def reference_cell(pos_ned_m: np.ndarray, cell_m: float = REFERENCE_CELL_M) -> np.ndarray:
    """(3,) int: the grid corner nearest a position, in cells."""
    p = np.asarray(pos_ned_m, dtype=float).reshape(3)
    if not np.all(np.isfinite(p)):
        raise ValueError(f"position must be finite, got {p}")
    cell = np.round(p / cell_m).astype(np.int64)
    if np.any(np.abs(cell) > MAX_CELL):
        raise ValueError(f"position {p} m is beyond the reference grid (+-{MAX_CELL} cells)")
    return cell


def _moved(cell: np.ndarray, pos_ned_m: np.ndarray, cell_m: float) -> bool:
    """A node re-centres its reference when it is more than a cell from it on some axis."""
    return bool(np.any(np.abs(np.asarray(pos_ned_m) - cell * cell_m) > cell_m))


def _cells(d: np.ndarray) -> tuple[int, int, int]:
    return (int(d[0]), int(d[1]), int(d[2]))


@dataclass(frozen=True)
class MeshState:
    """What one node sends in one exchange (one MAVLink frame, bridge/mesh_codec.py)."""

    node: int
    exchange: int
    moments: np.ndarray  # (29,) float32: the consensus state about ref_cell * cell_m
    ref_cell: tuple[int, int, int]
    heard: tuple[int, ...]  # ACK_DEPTH masks: bit j of heard[q], j's exchange - 1 - q arrived


def _mask(nodes: Iterable[int]) -> int:
    m = 0
    for j in nodes:
        m |= 1 << int(j)
    return m


def _check_node(node) -> int:
    if isinstance(node, bool) or not isinstance(node, (int, np.integer)):
        raise ValueError(f"node must be an integer in 0..{MAX_NODES - 1}, got {node!r}")
    if not 0 <= int(node) < MAX_NODES:
        raise ValueError(f"node must be in 0..{MAX_NODES - 1}, got {node}")
    return int(node)


def _check_params(step: float, forget_after: int, cell_m: float) -> None:
    if not 0.0 < step <= 1.0:
        raise ValueError(f"step must be in (0, 1], got {step}")
    if isinstance(forget_after, bool) or int(forget_after) != forget_after or forget_after < 1:
        raise ValueError(f"forget_after must be an integer >= 1 (exchanges), got {forget_after}")
    if not (np.isfinite(cell_m) and cell_m > 0.0):
        raise ValueError(f"cell_m must be positive, got {cell_m}")


def _check_signal(pos_ned_m, sigma) -> tuple[np.ndarray, float]:
    p = np.asarray(pos_ned_m, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"pos_ned_m must be 3 finite numbers, got {pos_ned_m!r}")
    s = float(sigma)
    if not np.isfinite(s):
        raise ValueError(f"sigma must be finite, got {sigma!r}")
    return p, s


@dataclass
class _Link:
    flow: np.ndarray = field(default_factory=lambda: np.zeros(MOMENT_WIDTH))
    epoch: int = _NONE  # exchanges before this do not count (reset)
    applied: list[int] = field(default_factory=list)  # the latest ACK_DEPTH + 1 committed
    pending: dict[int, np.ndarray] = field(default_factory=dict)  # e -> provisional increment


class DynamicConsensusNode:
    """One node of the dynamic consensus: its own moments, its flows to each neighbour, and what
    it keeps of the last exchanges to settle its provisional increments.

    `exchange(k, pos_ned_m, sigma, received)` runs exchange k: `received` are the MeshStates of
    exchange k - 1 that arrived (others are ignored: late, duplicated or its own) and it returns
    this node's message of exchange k. `state` is x_i about `reference_ned_m`."""

    def __init__(
        self,
        node: int,
        *,
        step: float = DEFAULT_STEP,
        forget_after: int = DEFAULT_FORGET_AFTER,
        cell_m: float = REFERENCE_CELL_M,
    ) -> None:
        _check_params(step, forget_after, cell_m)
        self.node = _check_node(node)
        self.step = float(step)
        self.forget_after = int(forget_after)
        self.cell_m = float(cell_m)
        self.cell: np.ndarray | None = None
        self.state = np.zeros(MOMENT_WIDTH)
        self.last_exchange: int | None = None
        self.links: dict[int, _Link] = {}
        self._heard: dict[int, int] = {}  # exchange e -> mask of nodes whose e - 1 arrived
        self._sent: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # e -> (moments, cell)
        self._got: dict[int, dict[int, MeshState]] = {}  # e -> {j: j's message of e}
        self.ignored = 0  # messages not of the exchange before, or from itself

    @property
    def reference_ned_m(self) -> np.ndarray:
        return (np.zeros(3) if self.cell is None else self.cell) * self.cell_m

    def _into_mine(self, moments: np.ndarray, cell: np.ndarray) -> np.ndarray:
        """Moments about cell's corner, about this node's reference."""
        if np.array_equal(cell, self.cell):
            return np.asarray(moments, dtype=float)
        A, b = _shift_cells(_cells(self.cell - cell), self.cell_m)
        return A @ np.asarray(moments, dtype=float) + b

    def exchange(
        self, k: int, pos_ned_m: np.ndarray, sigma: float, received: Iterable[MeshState]
    ) -> MeshState:
        k = int(k)
        if self.last_exchange is not None and k <= self.last_exchange:
            raise ValueError(f"exchange must increase, got {k} after {self.last_exchange}")
        p, s = _check_signal(pos_ned_m, sigma)
        if self.cell is None or _moved(self.cell, p, self.cell_m):
            new = reference_cell(p, self.cell_m)
            if self.cell is not None:
                A, _ = shift_map((new - self.cell) * self.cell_m)
                for link in self.links.values():
                    link.flow = A @ link.flow
                    link.pending = {e: A @ v for e, v in link.pending.items()}
            self.cell = new
        got: dict[int, MeshState] = {}
        for m in received:
            if m.exchange != k - 1 or m.node == self.node:
                self.ignored += 1
                continue
            got[_check_node(m.node)] = m
        self._got[k - 1] = got
        self._heard[k] = _mask(got)
        self.last_exchange = k
        self._forget(k)
        self._decide(k)
        keep = k - 1 - ACK_DEPTH
        for store in (self._got, self._sent, self._heard):
            for old in [e for e in store if e < keep]:
                del store[old]
        r = local_moments((p - self.reference_ned_m)[None, :], np.array([s]))[0]
        self.state = r + sum((link.flow for link in self.links.values()), np.zeros(MOMENT_WIDTH))
        sent = self.state.astype(np.float32)
        self._sent[k] = (sent.astype(float), self.cell.copy())
        return MeshState(
            node=self.node,
            exchange=k,
            moments=sent,
            ref_cell=tuple(int(c) for c in self.cell),
            heard=tuple(self._heard.get(k - q, 0) for q in range(ACK_DEPTH)),
        )

    def _forget(self, k: int) -> None:
        """Drop a link with no flow committed in the last forget_after exchanges final at both
        ends (e <= k - 2 - ACK_DEPTH) after one that was: subtract its flow, provisional
        increments included, and forget what is pending."""
        for link in self.links.values():
            final = [e for e in link.applied if e <= k - 2 - ACK_DEPTH]
            if final and max(final) < k - 1 - ACK_DEPTH - self.forget_after:
                link.flow = np.zeros(MOMENT_WIDTH)
                link.epoch = k - 1
                link.applied = []
                link.pending = {}

    def _decide(self, k: int) -> None:
        """Settle the provisional increments of exchanges k-2-q (q < ACK_DEPTH) from j's message
        of k-1 (its heard[q]: did i's message of that exchange reach j?), commit those left
        at their deadline, then add the provisional increments of exchange k-1."""
        now = self._got.get(k - 1, {})
        for j, link in self.links.items():
            m = now.get(j)
            for e in sorted(link.pending):
                if m is not None and e >= k - 1 - ACK_DEPTH:
                    if m.heard[k - 2 - e] >> self.node & 1:
                        self._commit(link, e)
                    else:  # j never had i's message e: it has no increment to match
                        link.flow = link.flow - link.pending.pop(e)
                elif e <= k - 1 - ACK_DEPTH:
                    self._commit(link, e)  # no word from j in time: most likely it arrived
        e = k - 1
        if e not in self._sent:
            return
        mine = self._heard.get(e, 0)  # i's heard of e: its neighbours then
        own, own_cell = self._sent[e]
        for j, m in now.items():
            if not (mine >> j & 1 and m.heard[0] >> self.node & 1):
                continue  # not neighbours both ways in the exchange before
            link = self.links.setdefault(j, _Link())
            if e < link.epoch:
                continue
            w = self.step / (1.0 + max(bin(mine).count("1"), bin(m.heard[0]).count("1")))
            x_j = self._into_mine(m.moments, np.asarray(m.ref_cell))
            inc = w * (x_j - self._into_mine(own, own_cell))
            link.flow = link.flow + inc
            link.pending[e] = inc

    @staticmethod
    def _commit(link: _Link, e: int) -> None:
        del link.pending[e]
        link.applied = sorted(link.applied + [e])[-(ACK_DEPTH + 1) :]


class DynamicConsensus:
    """Every node of the dynamic consensus at once (a lockstep runner's form): the same
    arithmetic as N `DynamicConsensusNode`s, on (N, N) arrays.

    `exchange(k, pos_ned_m (N, 3), sigma (N,), delivered (N, N), active (N,))`: delivered[i, j]
    is True when i received j's message of exchange k - 1 (ignored where j did not send it);
    only the active nodes run the exchange and send. Returns the states (N, 29), each about its
    node's reference (`reference_ned_m`, (N, 3))."""

    def __init__(
        self,
        n: int,
        *,
        step: float = DEFAULT_STEP,
        forget_after: int = DEFAULT_FORGET_AFTER,
        cell_m: float = REFERENCE_CELL_M,
    ) -> None:
        _check_params(step, forget_after, cell_m)
        if isinstance(n, bool) or int(n) != n or not 1 <= n <= MAX_NODES:
            raise ValueError(f"n must be an integer in 1..{MAX_NODES}, got {n!r}")
        n = int(n)
        self.n = n
        self.step = float(step)
        self.forget_after = int(forget_after)
        self.cell_m = float(cell_m)
        self.cell = np.zeros((n, 3), dtype=np.int64)
        self.started = np.zeros(n, dtype=bool)
        self.state = np.zeros((n, MOMENT_WIDTH))
        self.flow = np.zeros((n, n, MOMENT_WIDTH))
        self.epoch = np.full((n, n), _NONE, dtype=np.int64)
        self.applied = np.full((n, n, ACK_DEPTH + 1), _NONE, dtype=np.int64)  # ascending
        self._pending: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # e -> (mask, increments)
        self.last_exchange: int | None = None
        self._heard: dict[int, np.ndarray] = {}  # e -> (N, N): i received j's e - 1
        self._sent: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # moments, cell, who

    @property
    def reference_ned_m(self) -> np.ndarray:
        return self.cell * self.cell_m

    def exchange(
        self,
        k: int,
        pos_ned_m: np.ndarray,
        sigma: np.ndarray,
        delivered: np.ndarray,
        active: np.ndarray | None = None,
    ) -> np.ndarray:
        k, n = int(k), self.n
        if self.last_exchange is not None and k <= self.last_exchange:
            raise ValueError(f"exchange must increase, got {k} after {self.last_exchange}")
        p = np.asarray(pos_ned_m, dtype=float)
        s = np.asarray(sigma, dtype=float)
        act = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        dl = np.asarray(delivered, dtype=bool)
        if p.shape != (n, 3) or s.shape != (n,) or dl.shape != (n, n) or act.shape != (n,):
            raise ValueError(f"exchange expects ({n}, 3), ({n},), ({n}, {n}), ({n},), got "
                             f"{p.shape}, {s.shape}, {dl.shape}, {act.shape}")  # fmt: skip
        if not (np.all(np.isfinite(p[act])) and np.all(np.isfinite(s[act]))):
            raise ValueError("pos_ned_m and sigma must be finite for the active nodes")
        for i in np.flatnonzero(act):
            if not self.started[i] or _moved(self.cell[i], p[i], self.cell_m):
                new = reference_cell(p[i], self.cell_m)
                if self.started[i]:
                    A, _ = shift_map((new - self.cell[i]) * self.cell_m)
                    self.flow[i] = self.flow[i] @ A.T
                    for _, inc in self._pending.values():
                        inc[i] = inc[i] @ A.T
                self.cell[i] = new
                self.started[i] = True
        prev = self._sent.get(k - 1)
        sent_prev = prev[2] if prev is not None else np.zeros(n, dtype=bool)
        heard = dl & sent_prev[None, :] & act[:, None]
        np.fill_diagonal(heard, False)
        self._heard[k] = heard
        self.last_exchange = k
        self._forget(k, act)
        self._decide(k, act)
        for store in (self._heard, self._sent):
            for old in [e for e in store if e < k - 1 - ACK_DEPTH]:
                del store[old]
        ref = self.reference_ned_m
        r = np.zeros((n, MOMENT_WIDTH))
        r[act] = local_moments(p[act] - ref[act], s[act])
        x = r + self.flow.sum(axis=1)
        self.state[act] = x[act]
        sent = self.state.astype(np.float32).astype(float)
        self._sent[k] = (sent, self.cell.copy(), act.copy())
        return self.state.copy()

    def _forget(self, k: int, act: np.ndarray) -> None:
        applied = self.applied
        final = np.where(applied <= k - 2 - ACK_DEPTH, applied, _NONE).max(axis=2)
        drop = (final > _NONE) & (final < k - 1 - ACK_DEPTH - self.forget_after) & act[:, None]
        self.flow[drop] = 0.0
        self.epoch[drop] = k - 1
        self.applied[drop] = _NONE
        for mask, _ in self._pending.values():
            mask &= ~drop

    def _commit(self, where: np.ndarray, e: int) -> None:
        if where.any():
            self.applied[where] = np.sort(
                np.concatenate([self.applied[where], np.full((int(where.sum()), 1), e)], axis=1),
                axis=1,
            )[:, -(ACK_DEPTH + 1) :]

    def _decide(self, k: int, act: np.ndarray) -> None:
        n = self.n
        now = self._heard[k]  # i received j's k - 1, which carries j's heard of k-1-q, q < D
        for e in sorted(self._pending):
            mask, inc = self._pending[e]
            if e >= k - 1 - ACK_DEPTH:
                told = mask & now
                arrived = self._heard[e + 1].T  # [i, j]: j received i's e
                self._commit(told & arrived, e)
                revoke = told & ~arrived
                self.flow[revoke] -= inc[revoke]
                mask &= ~told
            if e <= k - 1 - ACK_DEPTH:  # an inactive node settles nothing until it is back
                self._commit(mask & act[:, None], e)
                mask &= ~act[:, None]
            if not mask.any():
                del self._pending[e]
        e = k - 1
        if e not in self._sent or e not in self._heard:
            return
        before = self._heard[e]  # [i, j]: i received j's e - 1
        sent_e, cell_e, who = self._sent[e]
        new = now & before & before.T & (e >= self.epoch) & act[:, None] & who[:, None]
        if not new.any():
            return
        deg = before.sum(axis=1)
        w = self.step / (1.0 + np.maximum(deg[:, None], deg[None, :]))
        # every sent state about one cell near the swarm, then each row into its node's own
        # reference: A_i (y_j - y_i) is the per-node form's T_ji(x_j) - T_ii(x_i)
        hub = np.round(self.cell[act].mean(axis=0)).astype(np.int64)
        y = np.stack([self._shift(sent_e[j], cell_e[j], hub) for j in range(n)])
        inc = np.zeros((n, n, MOMENT_WIDTH))
        for i in np.flatnonzero(new.any(axis=1)):
            A, _ = _shift_cells(_cells(self.cell[i] - hub), self.cell_m)
            js = np.flatnonzero(new[i])
            inc[i, js] = w[i, js, None] * ((y[js] - y[i]) @ A.T)
        self.flow += inc
        self._pending[e] = (new, inc)

    def _shift(self, moments: np.ndarray, cell: np.ndarray, to: np.ndarray) -> np.ndarray:
        if np.array_equal(cell, to):
            return moments
        A, b = _shift_cells(_cells(to - cell), self.cell_m)
        return A @ moments + b


__all__ = [
    "DEFAULT_FORGET_AFTER",
    "DEFAULT_STEP",
    "DynamicConsensus",
    "DynamicConsensusNode",
    "MAX_NODES",
    "MeshState",
    "REFERENCE_CELL_M",
    "reference_cell",
    "shift_map",
]
