"""Lockstep with one bridge per aircraft (`bridges = "per-aircraft"`): N `BridgeNode`s, each its
own Coordinator of one aircraft over its own vehicle's link, talking over the mesh radio
(sitl/radio.py) in simulated time.

`NodeSwarm` stands where sitl/lockstep.py's one SwarmBridge stands, with the same face to the
runner (`step`, `engage`, `release`, `releasing_done`, `links`, `ticks`). Each setpoint tick at
t: the radio delivers what is due by t to each node (`receive_mesh`), every node that runs steps
its own bridge (telemetry in, its setpoint out, at a mesh slot one consensus exchange), and what
each node sent goes into the radio with the TRUE positions of every aircraft at t, read from the
vehicles' own flight stacks (the radio's range is where the aircraft are, not what a node
claims). No node reads another aircraft's state but through the frames the radio brought.

The runner alone reads everything, for the record: `step` returns one `NodesTick` whose output
merges the N nodes' one-row outputs into the swarm's row shape (a node not running: its row not
commanded), with the swarm-level figures (centroid, lambda_min(P), the m_d the central estimator
would give from the reported states, the true communication graph's connectivity) computed here
from what the runner sees; no node uses them.

The radio's random stream is numpy's default_rng([seed, RADIO_SEED_STREAM]), apart from the
link faults' and the in-process mesh's, so a run is deterministic for its seed.

`--kill-bridge SYSID@T` (scenario key `bridge_kills`): from T on that node neither steps nor
sends; its vehicle's setpoint stream stops and the autopilot falls back to its own failsafe
(HOLD), and the other nodes forget it when its messages stop (the consensus's forget_after).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bridge.link import VehicleLink
from bridge.mesh_codec import MeshLink
from bridge.node import BridgeNode
from bridge.outer_loop import BridgeTiming
from controllers import consensus, source_seeking
from controllers.coordinator_config import CoordinatorConfig
from controllers.coordinator_output import CoordinatorOutput, SwarmStatus
from sitl.radio import Radio, RadioConfig
from sitl.scenario import SwarmScenario
from sitl.wiring import LOG_EVERY_TICKS

RADIO_SEED_STREAM = 7_000_002
"""The mesh radio's random stream: default_rng([seed, this])."""

_PER_AIRCRAFT = (
    "live", "in_estimate", "commanded", "m_d_each_ned", "sigma", "R_d", "mu_rad", "delta_rad",
    "omega_rps", "rate_frd_rps", "thrust", "quat_wxyz", "roll_cmd_rad", "pitch_cmd_rad",
    "bank_cmd_rad", "load_factor", "gamma_rad", "gamma_limited", "bank_limited", "load_limited",
    "rate_limited", "floor_active", "m_d_estimate_ned", "hold_each",
)  # fmt: skip
"""The CoordinatorOutput fields with one row per aircraft, merged across the nodes."""
_FILL = {"rate_frd_rps": 0.0, "quat_wxyz": None, "load_factor": 1.0, "roll_cmd_rad": 0.0,
         "pitch_cmd_rad": 0.0, "bank_cmd_rad": 0.0, "thrust": math.nan}  # fmt: skip


@dataclass(slots=True)
class NodesTick:
    """One setpoint tick of every node, merged (the runner's record)."""

    t_s: float
    states: list  # VehicleState | None per aircraft, as each node's link saw its own
    output: CoordinatorOutput
    sent: np.ndarray  # (N,) bool
    row: dict  # the per-aircraft mesh columns: neighbours (N,), reach (N,)


def _filler_row(out: CoordinatorOutput, name: str) -> np.ndarray:
    """A node's row where it did not run: not commanded, NaN diagnostics, safe setpoint fillers."""
    v = getattr(out, name)
    if v.dtype == bool:
        return np.zeros_like(v)
    if name == "quat_wxyz":
        return np.array([[1.0, 0.0, 0.0, 0.0]])
    return np.full_like(v, _FILL.get(name, math.nan), dtype=float)


class NodeSwarm:
    """N BridgeNodes and the radio between them, on the lockstep's one clock (module docstring)."""

    def __init__(
        self,
        sc: SwarmScenario,
        links: list[VehicleLink],
        config: CoordinatorConfig,
        true_positions: Callable[[], np.ndarray],
        *,
        key: bytes | None = None,
        sign_t0: int = 0,
        kill_at: dict[int, float] | None = None,
    ) -> None:
        n = len(links)
        self.sc = sc
        self.n = n
        self.nodes = [
            BridgeNode(
                i + 1,
                link,
                config,
                MeshLink(i, key, sign_t0),
                sc.mesh_rate_hz,
                origin=sc.geodetic_origin,
                timing=BridgeTiming(setpoint_hz=sc.setpoint_hz),
            )  # fmt: skip
            for i, link in enumerate(links)
        ]
        self.links = links
        self.radio = Radio(
            n,
            RadioConfig(
                comm_range_m=sc.comm_range_m,
                mesh_drop_rate=sc.mesh_drop_rate,
                mesh_latency_ms=sc.mesh_latency_ms,
                mesh_bandwidth_bps=sc.mesh_bandwidth_bps,
                mesh_rate_hz=sc.mesh_rate_hz,
            ),
            np.random.default_rng([sc.seed, RADIO_SEED_STREAM]),
        )
        self.true_positions = true_positions
        self.kill_at = dict(kill_at or {})  # node index -> t
        self.running = np.ones(n, dtype=bool)
        self.events: list[dict] = []
        self.ticks = 0
        self.graph_ticks = 0
        self.graph_connected_ticks = 0
        self._template: CoordinatorOutput | None = None
        self._cfg = config

    # --- the runner's face, as SwarmBridge's ---------------------------------------------------

    def engage(self, t_s: float) -> None:
        for i, node in enumerate(self.nodes):
            if self.running[i]:
                node.engage(t_s)

    def release(self, t_s: float) -> None:
        for i, node in enumerate(self.nodes):
            if self.running[i]:
                node.release(t_s)

    def releasing_done(self) -> bool:
        return all(nd.releasing_done() for i, nd in enumerate(self.nodes) if self.running[i])

    def step(self, t_s: float) -> NodesTick | None:
        """One tick of every running node at t_s; the merged tick when they ran a setpoint tick."""
        for i, t_kill in self.kill_at.items():
            if self.running[i] and t_s >= t_kill:
                self.running[i] = False
                self.events.append(dict(t_s=t_s, sysid=i + 1, event="bridge_killed"))
        for i, frames in enumerate(self.radio.deliver(t_s)):
            if self.running[i]:
                for f in frames:
                    self.nodes[i].receive_mesh(f, t_s)
        ticks = [nd.step(t_s) if self.running[i] else None for i, nd in enumerate(self.nodes)]
        pos = None
        for i, nd in enumerate(self.nodes):
            if not self.running[i]:
                continue
            for f in nd.mesh_out():
                if pos is None:
                    pos = np.asarray(self.true_positions(), dtype=float)
                self.radio.send(t_s, i, f, pos)
        if not any(tk is not None for tk in ticks):
            return None
        self.ticks += 1
        return self._merge(t_s, ticks)

    # --- the record ----------------------------------------------------------------------------

    def _merge(self, t_s: float, ticks: list) -> NodesTick:
        outs = [tk.output if tk is not None else None for tk in ticks]
        if self._template is None:
            self._template = next(o for o in outs if o is not None)
        tpl = self._template
        merged = {
            name: np.concatenate(
                [getattr(o, name) if o is not None else _filler_row(tpl, name) for o in outs]
            )
            for name in _PER_AIRCRAFT
        }
        states = [tk.states[0] if tk is not None else None for tk in ticks]
        sent = np.array([bool(tk.sent[0]) if tk is not None else False for tk in ticks])
        pos = np.array([st.pos_ned_m if st is not None else [np.nan] * 3 for st in states])
        in_est = merged["in_estimate"] & np.all(np.isfinite(pos), axis=1)
        follow = in_est & ~merged["hold_each"]
        cfg = self._cfg
        n_est = int(np.count_nonzero(in_est))
        centroid = np.full(3, np.nan)
        lam = math.nan
        m_d = np.full(3, np.nan)
        # the swarm-level record only where the series logs it (every LOG_EVERY_TICKS-th tick)
        if n_est >= 1 and self.ticks % LOG_EVERY_TICKS == 0:
            z = consensus.local_moments(pos[in_est], merged["sigma"][in_est]).mean(axis=0)
            c, _, ev, _, m, usable = consensus.estimates(
                z[None, :], cfg.min_lambda_m2, cfg.rel_lambda, ascent=cfg.ascent,
                compensate=n_est >= source_seeking.MIN_COMPENSATED_ROBOTS,
                hessian=n_est >= source_seeking.MIN_HESSIAN_ROBOTS,
            )  # fmt: skip
            centroid, lam = c[0], float(ev[0, 0])
            if usable[0] and n_est >= cfg.min_live:
                m_d = m[0]
        true_pos = np.asarray(self.true_positions(), dtype=float)
        adj = consensus.comm_graph(true_pos, in_est, self.sc.comm_range_m)
        labels = consensus.components(adj)
        n_comp = len(np.unique(labels[in_est])) if n_est else 0
        if n_est:
            self.graph_ticks += 1
            self.graph_connected_ticks += n_comp <= 1
        any_follow = bool(follow.any())
        output = CoordinatorOutput(
            t_s=float(t_s),
            status=SwarmStatus.OK if any_follow else SwarmStatus.TOO_FEW_LIVE,
            hold_course=not any_follow,
            joined=(),
            left=(),
            n_live=int(np.count_nonzero(merged["live"])),
            n_estimate=n_est,
            centroid_ned_m=centroid,
            lambda_min_m2=lam,
            l_sigma=np.full(3, np.nan),
            l_sigma_norm=math.nan,
            m_d_ned=m_d,
            k_w=tpl.k_w,
            k2=math.nan,
            D0_m=math.nan,
            lambda_min_P0_m2=math.nan,
            fixed_wing=None,  # (each node's own; the record does not merge it)
            turn_side=0.0,
            m_d_spread_rad=consensus.max_pairwise_angle(
                merged["m_d_estimate_ned"], follow & merged["commanded"]
            ),
            graph_connected=n_comp <= 1,
            n_components=int(n_comp),
            n_compensated=sum(o.n_compensated for o in outs if o is not None),
            n_paper=sum(o.n_paper for o in outs if o is not None),
            **merged,
        )
        row = dict(
            neighbours=np.array(
                [nd.neighbours if self.running[i] else 0 for i, nd in enumerate(self.nodes)]
            ),
            reach=np.array([nd.reach if self.running[i] else 0 for i, nd in enumerate(self.nodes)]),
        )
        return NodesTick(float(t_s), states, output, sent, row)

    # --- what the summary says ---------------------------------------------------------------

    @property
    def ascent_counts(self) -> dict[str, int]:
        total = {"compensated": 0, "paper": 0}
        for nd in self.nodes:
            for k, v in nd.coordinator.ascent_counts.items():
                total[k] += v
        return total

    def graph_connected_fraction(self) -> float | None:
        return self.graph_connected_ticks / self.graph_ticks if self.graph_ticks else None

    def summary(self, pids: list | None = None) -> dict:
        """The summary's mesh keys: bridges, nodes (per aircraft), and the per-node maxima."""
        c = self.radio.counters
        nodes = [
            dict(
                sysid=nd.sysid,
                pid=None if pids is None else pids[i],
                msgs_sent=int(c["tx_msgs"][i]),
                msgs_received=int(nd.counters.msgs_received),
                tx_bytes_per_s_max=int(c["tx_bytes_per_s_max"][i]),
                tx_msgs_per_s_max=int(c["tx_msgs_per_s_max"][i]),
                bad_frames=int(nd.counters.bad_frames),
                late=int(nd.counters.late),
                exchanges=int(nd.estimator.exchanges),
                dropped_by_caps=int(c["dropped_rate"][i] + c["dropped_bandwidth"][i]),
                bridge_killed=bool(not self.running[i]),
            )
            for i, nd in enumerate(self.nodes)
        ]
        return dict(
            bridges="per-aircraft",
            nodes=nodes,
            mesh_latency_ms=self.sc.mesh_latency_ms,
            **self.radio.summary(),
        )


def node_config(config: CoordinatorConfig) -> CoordinatorConfig:
    """A node's coordinator config: the swarm's, for its one aircraft."""
    return dataclasses.replace(config, n_aircraft=1, estimator="consensus")


__all__ = ["NodeSwarm", "NodesTick", "RADIO_SEED_STREAM", "node_config"]
