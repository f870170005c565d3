"""The coordinator's estimators: where each aircraft's ascent direction comes from.

The outer loop (controllers/coordinator.py) flies each aircraft toward a direction; which
estimate gives that direction is a part of its own, behind one interface, so that the loop does
not know which estimator feeds it (DESIGN.md section 9):

- `CentralEstimator` (estimator "central"): the swarm's one m_d, from every aircraft's position
  and reading in one place (source_seeking.swarm_estimate, formed by the coordinator as the
  swarm-level estimate it reports), given to every aircraft; no aircraft follows it while the
  swarm holds its course.
- `ConsensusEstimator` (estimator "consensus"): each aircraft's own m_d_i, from K rounds of
  Metropolis consensus among the aircraft it hears on the tick's mesh graph (controllers/
  consensus.py), in one process.
- `NodeEstimator` (one aircraft's companion computer, bridge/node.py): its own aircraft's m_d_i
  from a dynamic consensus node (controllers/dynamic_consensus.py) fed by the mesh messages it
  received, one exchange per mesh slot.

Each returns `EstimateRows` for the step: per aircraft the direction its estimate gives (NaN where
it has none), whether it follows it (`follow`), the point it flies back to when it does not
(`rally_ned_m`: its last centroid estimate; NaN: hold its course), whether its direction is the
compensated form, and the step's diagnostics that the coordinator's output carries. What an
aircraft that does not follow flies (back to its rally point, or its own course) is the
coordinator's, the same for every estimator (`rally_or_hold`).
"""

from __future__ import annotations

import logging
import math
from typing import NamedTuple, Protocol

import numpy as np

from controllers import checks, consensus, source_seeking
from controllers import path_frame as pf
from controllers.coordinator_config import CoordinatorConfig
from controllers.dynamic_consensus import DynamicConsensusNode, MeshState
from controllers.steering import hold_course_direction

log = logging.getLogger("controllers.coordinator")

REJOIN_MIN_M = 1.0
"""An aircraft that does not follow its estimate flies back toward its rally point from farther
than this (closer, it holds its course)."""


class EstimateRows(NamedTuple):
    """One step of an estimator, per aircraft (N rows)."""

    m_est: np.ndarray
    """(N, 3) the direction each aircraft's estimate gives, unit, NED (NaN where none)."""
    follow: np.ndarray
    """(N,) bool: the aircraft follows m_est."""
    rally_ned_m: np.ndarray
    """(N, 3) where an aircraft that does not follow flies back to (NaN: it holds its course)."""
    compensated: np.ndarray
    """(N,) bool: m_est is the compensated form (counted in the coordinator's ascent_counts)."""
    extra: dict
    """The step's diagnostics, CoordinatorOutput fields by name (empty for the central one)."""
    known: np.ndarray | None = None
    """(N, N) bool: row i the aircraft whose states aircraft i knows of this step (the
    separation term's neighbours); None: every live aircraft (one place knows them all)."""
    centroid_ned_m: np.ndarray | None = None
    """(N, 3) each aircraft's estimate of the deployment's centroid, and"""
    P_m2: np.ndarray | None = None
    """(N, 3, 3) of its covariance (the dispersion term's; NaN rows: too few aircraft reach it);
    None: the swarm's own, as the coordinator formed it."""


class Estimator(Protocol):
    """What the coordinator asks of an estimator, once per step."""

    def rows(
        self,
        t_s: float,
        pos_ned_m: np.ndarray,
        sigma: np.ndarray,
        in_est: np.ndarray,
        commandable: np.ndarray,
        m_d: np.ndarray,
        hold: bool,
        compensated: bool,
    ) -> EstimateRows:
        """This step's rows. pos_ned_m (N, 3) the latest reported positions (NaN where none),
        sigma (N,) the readings, in_est (N,) the aircraft in the estimate, commandable (N,), and
        the swarm-level estimate the coordinator formed: m_d (3,), whether it holds (hold) and
        whether m_d is the compensated form."""
        ...


class CentralEstimator:
    """Estimator "central": the swarm's m_d for every aircraft, none while the swarm holds."""

    def __init__(self, n: int) -> None:
        self._n = int(n)
        self._no_rally = np.full((self._n, 3), np.nan)

    def rows(self, t_s, pos_ned_m, sigma, in_est, commandable, m_d, hold, compensated):
        n = self._n
        m_est = np.empty((n, 3))
        m_est[:] = m_d
        follow = np.full(n, not hold)
        return EstimateRows(m_est, follow, self._no_rally, np.full(n, compensated), {})


class ConsensusEstimator:
    """Estimator "consensus": each aircraft's m_d_i from K rounds of Metropolis consensus on the
    mesh's graph among the aircraft in the estimate (controllers/consensus.py).

    Aircraft i follows its m_d_i when its estimate is usable (a non-degenerate weighted
    deployment with an ascent direction) and at least min_live aircraft reach it within the K
    rounds. Otherwise it flies back toward the last centroid it estimated (its rally point:
    where the swarm was when it last heard enough of it; it circles there until it rejoins),
    or, with no estimate yet, holds its course (and an aircraft outside the estimate always
    holds)."""

    def __init__(self, config: CoordinatorConfig, mesh: consensus.Mesh) -> None:
        if mesh is None:
            raise ValueError("estimator 'consensus' needs a mesh (controllers.consensus.Mesh)")
        self.config = config
        self.mesh = mesh
        n = int(config.n_aircraft)
        self._c_last = np.full((n, 3), np.nan)  # each aircraft's rally point
        self._was_connected: bool | None = None
        self._warned_split = False

    def rows(self, t_s, pos_ned_m, sigma, in_est, commandable, m_d, hold, compensated):
        cfg = self.config
        adj, reached, c_est, P_est, m_est, usable, reach = self._rounds(
            t_s, pos_ned_m, in_est, sigma
        )
        ok = in_est & usable & (reach >= cfg.min_live)
        m_est = np.where(ok[:, None], m_est, np.nan)
        self._c_last = np.where(ok[:, None], c_est, self._c_last)
        # the aircraft whose own m_d_i is the compensated form (usable, and 6 reach it)
        compensated_each = ok & (reach >= source_seeking.MIN_COMPENSATED_ROBOTS)
        if cfg.ascent != "compensated":
            compensated_each = np.zeros_like(ok)
        connected, n_comp = self._watch_graph(t_s, adj, in_est)
        extra = dict(
            m_d_estimate_ned=m_est,
            hold_each=~ok,
            m_d_spread_rad=consensus.max_pairwise_angle(m_est, ok & commandable),
            graph_connected=connected,
            n_components=int(n_comp),
        )
        # the deployment each aircraft knows (its own P_i and c_i), where enough of it reaches it
        knows = in_est & (reach >= cfg.min_live)
        return EstimateRows(
            m_est,
            ok,
            self._c_last.copy(),
            compensated_each,
            extra,
            known=reached,
            centroid_ned_m=np.where(knows[:, None], c_est, np.nan),
            P_m2=np.where(knows[:, None, None], P_est, np.nan),
        )

    def _rounds(self, t_s: float, pos_ned_m: np.ndarray, in_est: np.ndarray, sigma: np.ndarray):
        """The mesh's graph among the aircraft in the estimate, K rounds of Metropolis consensus
        on their local moments, and each aircraft's estimate from its averaged moments:
        (adjacency, who reaches each aircraft (N, N), centroid estimates, covariance estimates,
        m_d_i, usable, how many aircraft reach each)."""
        cfg = self.config
        K = int(cfg.consensus_rounds)
        adj = np.asarray(self.mesh.graph(t_s, pos_ned_m, in_est), dtype=bool)
        adj = adj & in_est[:, None] & in_est[None, :]
        W = consensus.metropolis_weights(adj)
        z0 = consensus.local_moments(
            np.where(in_est[:, None], pos_ned_m, 0.0), np.where(in_est, sigma, 0.0)
        )
        z = consensus.consensus_rounds(z0, W, K)
        reached = consensus.reach_sets(W, K)
        reach = reached.sum(axis=1)
        c_est, P_est, _, _, m_est, usable = consensus.estimates(
            z,
            cfg.min_lambda_m2,
            cfg.rel_lambda,
            ascent=cfg.ascent,
            compensate=reach >= source_seeking.MIN_COMPENSATED_ROBOTS,
            hessian=reach >= source_seeking.MIN_HESSIAN_ROBOTS,
        )
        return adj, reached, c_est, P_est, m_est, usable, reach

    def _watch_graph(self, t_s: float, adj: np.ndarray, in_est: np.ndarray) -> tuple[bool, int]:
        """(connected, number of components) of the communication graph among the aircraft in
        the estimate; a split is logged once per run, a reconnection each time."""
        labels = consensus.components(adj)
        n_comp = len(np.unique(labels[in_est]))
        connected = n_comp <= 1
        if not connected and not self._warned_split and np.sum(in_est) > 1:
            # once per run: a graph that splits and joins again is counted, not logged each time
            log.warning(
                "the communication graph is not connected at t = %.2f s (%d components): the "
                "comm range is too short for the swarm, or links were lost", t_s, n_comp,
            )  # fmt: skip
            self._warned_split = True
        elif connected and self._was_connected is False:
            log.info("the communication graph is connected again at t = %.2f s", t_s)
        self._was_connected = connected
        return connected, n_comp


_SLOT_EPS = 1e-9
"""A step within this of a slot's time runs that slot (steps at 24 Hz land on 10 Hz slots in
float)."""
LAG_SECANT = 5
"""Exchanges over which a node's own lead (NodeEstimator.estimate_moments) is measured."""
_INBOX_AHEAD = 8
"""Exchanges ahead of the next slot a received message is kept for (later ones are dropped)."""


class NodeEstimator:
    """The estimator of one aircraft's node: a Coordinator of n_aircraft = 1 (the node's own
    aircraft is row 0) whose direction comes from a dynamic consensus node fed by the mesh.

    The mesh clock: exchange k is due at t = k / mesh_rate_hz (the node's t_s, shared by every
    node of the swarm). At each step the node runs the exchange whose slot fell due last (slots
    missed by a late step are skipped, not run in a burst: the radio carries at most one message
    per slot) with the messages of exchange k - 1 it received (`receive`), and queues its own
    message (`take_outgoing`). An aircraft with no usable report (not in the estimate) runs no
    exchange and sends nothing.

    Its estimate: m_d_i from the node's state (consensus.estimates, the centroid translated back
    by the node's reference). It follows m_d_i when that is usable and its `reach` is at least
    min_live, turned back toward its centroid estimate beyond config.cohesion_radius_m from it
    (`cohesion`; the diagnostics' m_d_estimate_ned is m_d_i before the turn); its rally point is
    its last centroid estimate; m_d_i is the compensated form with
    reach >= source_seeking.MIN_COMPENSATED_ROBOTS and the full Hessian's with
    MIN_HESSIAN_ROBOTS, as the static consensus decides from W^K.

    How many aircraft an estimate reaches (`reach`), derived from what the frames already carry
    (no field of the 150-byte frame is spent on it): the node itself, the senders of the frames it
    received, and the nodes named in their frames' newest `heard` mask (its neighbours'
    neighbours), each counted while it was heard of within `forget_after` exchanges (the
    consensus's own link timeout, so a node that left is forgotten when its flows are). It is a
    lower bound of the aircraft the dynamic consensus averages over (the connected component,
    which may reach further than two hops), so an aircraft errs toward holding, never toward
    following an estimate of fewer aircraft than it says. `neighbours` is how many nodes' messages
    of the last exchange arrived (the consensus's degree)."""

    def __init__(
        self,
        config: CoordinatorConfig,
        node_index: int,
        node: DynamicConsensusNode,
        mesh_rate_hz: float,
        *,
        lag_compensation: bool = True,
    ) -> None:
        if int(config.n_aircraft) != 1:
            raise ValueError(
                f"a node's coordinator flies its own aircraft only: n_aircraft must be 1, got "
                f"{config.n_aircraft}"
            )
        problem = checks.positive(mesh_rate_hz)
        if problem is not None:
            raise ValueError(f"mesh_rate_hz {problem}")
        if not isinstance(node, DynamicConsensusNode):
            raise ValueError(f"node must be a DynamicConsensusNode, got {type(node).__name__}")
        if node.node != node_index:
            raise ValueError(f"node_index {node_index} is not the consensus node's ({node.node})")
        self.config = config
        self.node_index = int(node_index)
        self.node = node
        self.mesh_rate_hz = float(mesh_rate_hz)
        self.forget_after = int(node.forget_after)
        self._inbox: dict[int, list[MeshState]] = {}
        self._outbox: list[MeshState] = []
        self._next_k: int | None = None
        self._heard_of: dict[int, int] = {}  # node -> the latest exchange it was heard of in
        self.lag_compensation = bool(lag_compensation)
        self._hist: list[tuple] = []  # (exchange, position, sigma) of the last exchanges run
        self._d_r = np.zeros(consensus.MOMENT_WIDTH)
        self._pull = 0.0
        self._c_last = np.full((1, 3), np.nan)
        self._ok = False
        self._m = np.full((1, 3), np.nan)
        self.reach = 1
        self.neighbours = 0
        self.exchanges = 0
        self.skipped = 0  # slots that fell due between two steps and were not run
        self.late = 0  # messages of an exchange already run (or of its own node)

    def receive(self, states: list[MeshState]) -> None:
        """Keep received messages for the exchange that uses them (k - 1's for exchange k)."""
        for m in states:
            j, e = int(m.node), int(m.exchange)
            if j == self.node_index or (self._next_k is not None and e < self._next_k - 1):
                self.late += 1
                continue
            if self._next_k is not None and e > self._next_k + _INBOX_AHEAD:
                self.late += 1
                continue
            self._inbox.setdefault(e, []).append(m)
            self._heard_of[j] = max(self._heard_of.get(j, e), e)
            mask = int(m.heard[0])
            for b in range(mask.bit_length()):
                if mask >> b & 1 and b != self.node_index:
                    self._heard_of[b] = max(self._heard_of.get(b, e - 1), e - 1)

    def take_outgoing(self) -> list[MeshState]:
        """The node's messages queued since the last call (at most one per exchange run)."""
        out, self._outbox = self._outbox, []
        return out

    @property
    def next_exchange(self) -> int | None:
        """The exchange the node runs next (None before its first step)."""
        return self._next_k

    def _run_due(self, t_s: float, pos: np.ndarray, sigma: float, usable: bool) -> bool:
        """Run the exchange of the latest slot due, if not run yet; True when one ran."""
        due = math.floor(t_s * self.mesh_rate_hz + _SLOT_EPS)
        if self._next_k is None:
            # the first slot that falls due at or after the first step: a slot run late would
            # put 11 frames in the 1 s window that ends with the slot ten later, run on time
            self._next_k = math.ceil(t_s * self.mesh_rate_hz - _SLOT_EPS)
        if due < self._next_k:
            return False
        self.skipped += due - self._next_k
        k = due
        self._next_k = k + 1
        received = self._inbox.pop(k - 1, [])
        for old in [e for e in self._inbox if e < k]:
            del self._inbox[old]
        if usable:
            self._outbox.append(self.node.exchange(k, pos, sigma, received))
            self.exchanges += 1
            self.neighbours = len({m.node for m in received})
            self._lag_terms(k, pos, sigma, received)
        for j in [j for j, e in self._heard_of.items() if e < k - self.forget_after]:
            del self._heard_of[j]
        self.reach = 1 + len(self._heard_of)
        return usable

    def _lag_terms(self, k: int, pos: np.ndarray, sigma: float, received) -> None:
        """The own signal's increment per exchange (about the node's reference now; the secant
        over the last LAG_SECANT exchanges, so that a noisy reading's step is not taken for a
        lead) and the rate at which the node's state lets go of it (alpha sum_j w_ij over the
        neighbours heard), for `estimate_moments`."""
        ref = self.node.reference_ned_m
        hist = self._hist
        if hist and k - hist[-1][0] > 2:
            hist.clear()  # a gap: the secant would span it
        hist.append((k, pos.copy(), sigma))
        while len(hist) > LAG_SECANT + 1:
            hist.pop(0)
        self._d_r = np.zeros(consensus.MOMENT_WIDTH)
        self._pull = 0.0
        if len(hist) < 2 or not received:
            return
        k0, p0, s0 = hist[0]
        r_now = consensus.local_moments((pos - ref)[None, :], np.array([sigma]))[0]
        r_old = consensus.local_moments((p0 - ref)[None, :], np.array([s0]))[0]
        self._d_r = (r_now - r_old) / (k - k0)
        d_i = len({m.node for m in received})
        self._pull = self.node.step * sum(
            1.0 / (1.0 + max(d_i, int(m.heard[0]).bit_count())) for m in received
        )

    def estimate_moments(self) -> np.ndarray:
        """The moments the node's estimate is formed from, (29,) about its reference: its
        consensus state less its own signal's lead (with `lag_compensation`).

        Why: the first-order dynamic consensus tracks moving signals with a steady error. Where
        node i's signal moves by dr_i per exchange and the others' by dr_j, its state settles
        near the average plus (dr_i - avg dr) / (alpha mu) (mu of I - W, 1 on a complete graph;
        the acknowledgement's delay does not change the steady state). Its own signal is ahead
        of the others' contributions, which reach it late: a mixture of moments of different
        times, which is no deployment's (P loses its smallest eigenvalue, the third and fourth
        moments the compensated form fits disagree with it). Aircraft that fly apart at
        several m/s in a 300 m swarm move their second moments by hundreds of m^2 a tenth of
        a second, against a vertical lambda_min(P) of about 100 m^2. Subtracting
        dr_i / (alpha sum_j w_ij), the node's own lead at the rate its state lets go of it,
        leaves about the average less avg dr / (alpha mu): the swarm's moments of a moment ago,
        one consistent set. Local only (the wire carries the state itself); exact in the
        steady state of a complete graph, a first-order correction on others (measured:
        every node's m_d within 1 deg of the exact average's, on ten aircraft flying apart at
        up to 13 m/s on a complete graph, against up to 6 deg without and some nodes with no
        usable estimate at all)."""
        x = self.node.state
        if not self.lag_compensation or self._pull <= 0.0:
            return x
        return x - self._d_r / self._pull

    def _estimate(self) -> None:
        """The node's estimate from its state after an exchange (kept until the next one: the
        state moves only at exchanges)."""
        cfg = self.config
        reach = self.reach
        c, _, _, _, m, usable = consensus.estimates(
            self.estimate_moments()[None, :],
            cfg.min_lambda_m2,
            cfg.rel_lambda,
            ascent=cfg.ascent,
            compensate=reach >= source_seeking.MIN_COMPENSATED_ROBOTS,
            hessian=reach >= source_seeking.MIN_HESSIAN_ROBOTS,
        )
        self._ok = bool(usable[0]) and reach >= cfg.min_live
        self._m = m if self._ok else np.full((1, 3), np.nan)
        if self._ok:
            self._c_last = c + self.node.reference_ned_m

    def rows(self, t_s, pos_ned_m, sigma, in_est, commandable, m_d, hold, compensated):
        cfg = self.config
        p = np.asarray(pos_ned_m, dtype=float).reshape(1, 3)[0]
        s = float(np.asarray(sigma, dtype=float).reshape(1)[0])
        usable_in = bool(np.asarray(in_est).reshape(1)[0]) and bool(np.all(np.isfinite(p)))
        if self._run_due(float(t_s), p, s, usable_in and math.isfinite(s)):
            self._estimate()
        ok = usable_in and self._ok
        m_raw = self._m if ok else np.full((1, 3), np.nan)
        m_est = m_raw
        if ok and cfg.cohesion_radius_m > 0.0:
            m_est = cohesion(m_raw, p[None, :], self._c_last, cfg.cohesion_radius_m)
        follow = np.array([ok])
        comp = np.array([ok and cfg.ascent == "compensated"
                         and self.reach >= source_seeking.MIN_COMPENSATED_ROBOTS])  # fmt: skip
        extra = dict(
            m_d_estimate_ned=m_raw,
            hold_each=~follow,
            m_d_spread_rad=float("nan"),
            graph_connected=None,
            n_components=0,
        )
        return EstimateRows(m_est, follow, self._c_last.copy(), comp, extra)


MAX_COHESION_RADIUS_M = 100_000.0
"""The largest cohesion radius a scenario or a node takes (the local frame's extent)."""


def cohesion(
    m_ned: np.ndarray, pos_ned_m: np.ndarray, centroid_ned_m: np.ndarray, radius_m: float
) -> np.ndarray:
    """Each aircraft's direction turned back toward the centroid it estimates when it is more
    than radius_m from it horizontally, (N, 3) unit: m + w e, renormalised, with e the unit
    horizontal direction from the aircraft to its centroid estimate and w = min(1, (r - R) / R)
    for a horizontal distance r > R (0 within R; at r = 2 R the correction weighs as much as
    m, a turn of up to 45 deg toward the centroid).

    Why: Reynolds' cohesion rule (Reynolds, "Flocks, herds and schools", SIGGRAPH 1987), the
    term flocking laws add so that a flock stays a connected group (Olfati-Saber, "Flocking for
    multi-agent dynamic systems", IEEE TAC 51(3), 2006). A swarm of per-aircraft nodes each
    flies its own estimate; where those disagree (a dynamic consensus over a sparse radio
    graph lags the moving moments) the aircraft drift apart, the graph thins and its estimates
    disagree more, until it splits into groups that each seek alone. Measured,
    `--bridges per-aircraft --comm-range-m 250 --mesh-drop-rate 0.1 --mesh-latency-ms 50` in
    8 m/s of wind and moderate turbulence (seed 1): without it the swarm split at 90 s
    (diameter 895 m) and reached at 148.0 s; with R = 150 m it stayed connected and reached at
    103.6 s (central: 103.75 s). Horizontal only: the vertical spread is the dispersion term's
    and the height floor's. Rows with a NaN direction or no centroid estimate are returned as
    they are."""
    m = np.asarray(m_ned, dtype=float)
    d = np.asarray(centroid_ned_m, dtype=float) - np.asarray(pos_ned_m, dtype=float)
    d = d * np.array([1.0, 1.0, 0.0])
    r = np.linalg.norm(d, axis=-1)
    R = float(radius_m)
    act = np.isfinite(r) & (r > R) & np.isfinite(m).all(axis=-1)
    if not act.any():
        return m
    w = np.minimum(1.0, (np.where(act, r, R) - R) / R)
    with np.errstate(invalid="ignore", divide="ignore"):
        e = d / np.where(act, r, 1.0)[:, None]
    v = m + np.where(act[:, None], w[:, None] * e, 0.0)
    return np.where(act[:, None], v / np.linalg.norm(v, axis=-1, keepdims=True), m)


def make_estimator(config: CoordinatorConfig, mesh: consensus.Mesh | None = None) -> Estimator:
    """The estimator config.estimator names ("central", or "consensus" over `mesh`)."""
    if config.estimator == "consensus":
        return ConsensusEstimator(config, mesh)
    return CentralEstimator(int(config.n_aircraft))


def rally_or_hold(
    rows: EstimateRows,
    pos_ned_m: np.ndarray,
    vel_ned_mps: np.ndarray,
    R_ned_frd: np.ndarray,
    commandable: np.ndarray,
) -> np.ndarray:
    """Each aircraft's direction, (N, 3): its estimate's where it follows it; else toward its
    rally point from farther than REJOIN_MIN_M; else its own course (the hold-course direction
    of its path frame; velocity taken as zero where not commandable)."""
    ok = rows.follow
    if ok.all():
        return rows.m_est.copy()  # (the diagnostics may hold m_est itself)
    R_path = pf.path_frame(np.where(commandable[:, None], vel_ned_mps, 0.0), R_ned_frd)
    held = hold_course_direction(R_path, R_ned_frd)
    rally = rows.rally_ned_m
    if not np.isfinite(rally).any():  # no rally point anywhere (the central estimator's)
        return np.where(ok[:, None], rows.m_est, held)
    # an aircraft that lost its neighbours flies back toward its last estimate of the centroid
    # (it circles there until it hears enough of the swarm again); one that never had an
    # estimate holds its course
    back = rally - pos_ned_m
    back_n = np.linalg.norm(back, axis=-1)
    go_back = ~ok & np.isfinite(back_n) & (back_n > REJOIN_MIN_M)
    with np.errstate(invalid="ignore", divide="ignore"):
        toward = back / back_n[:, None]
    return np.where(ok[:, None], rows.m_est, np.where(go_back[:, None], toward, held))


__all__ = [
    "REJOIN_MIN_M",
    "CentralEstimator",
    "ConsensusEstimator",
    "EstimateRows",
    "Estimator",
    "NodeEstimator",
    "MAX_COHESION_RADIUS_M",
    "cohesion",
    "make_estimator",
    "rally_or_hold",
]
