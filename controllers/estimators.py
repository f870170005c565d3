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

Each returns `EstimateRows` for the step: per aircraft the direction its estimate gives (NaN where
it has none), whether it follows it (`follow`), the point it flies back to when it does not
(`rally_ned_m`: its last centroid estimate; NaN: hold its course), whether its direction is the
compensated form, and the step's diagnostics that the coordinator's output carries. What an
aircraft that does not follow flies (back to its rally point, or its own course) is the
coordinator's, the same for every estimator (`rally_or_hold`).
"""

from __future__ import annotations

import logging
from typing import NamedTuple, Protocol

import numpy as np

from controllers import consensus, source_seeking
from controllers import path_frame as pf
from controllers.coordinator_config import CoordinatorConfig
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
    "make_estimator",
    "rally_or_hold",
]
