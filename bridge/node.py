"""One aircraft's companion computer: its own outer loop, fed by its autopilot and the mesh.

A `BridgeNode` sits next to one autopilot (one `VehicleLink`) and speaks on the swarm's mesh
(one `MeshLink`, bridge/mesh_codec.py). It is a `SwarmBridge` of that one link whose
`Coordinator` flies one aircraft (n_aircraft = 1) from a `NodeEstimator`
(controllers/estimators.py): a dynamic consensus node (controllers/dynamic_consensus.py) that
runs one exchange per mesh slot with the messages of the other nodes that reached it. It knows
nothing of any other aircraft but what their frames bring (DESIGN.md section 9, "One bridge per
aircraft").

What its owner does with it, on one clock t_s that every node of the swarm shares (the mesh's
slots are k / mesh_rate_hz on it): `receive_mesh(data, t_s)` with each datagram the mesh brought
(decoded and kept for the exchange that uses it; a bad frame is counted, never raised),
`step(t_s)` (the SwarmBridge's tick: telemetry in, the setpoint out, and at a slot one exchange),
then `mesh_out()`, the frames to broadcast since the last call (at most one per slot).

Time comes in as t_s; nothing here reads the wall clock.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from bridge.link import VehicleLink
from bridge.mesh_codec import MeshLink
from bridge.outer_loop import BridgeTiming, SwarmBridge, Tick
from controllers.coordinator import Coordinator
from controllers.coordinator_config import CoordinatorConfig
from controllers.dynamic_consensus import (
    DEFAULT_FORGET_AFTER,
    DEFAULT_STEP,
    MAX_NODES,
    DynamicConsensusNode,
)
from controllers.estimators import NodeEstimator
from controllers.geodesy import GeodeticOrigin


@dataclass
class MeshCounters:
    """What a node's mesh side did: frames and bytes sent and received (valid frames), bad
    datagrams (damaged, unsigned with a key, not a node's), and messages the estimator did not
    use because their exchange had passed."""

    msgs_sent: int = 0
    bytes_sent: int = 0
    msgs_received: int = 0
    bytes_received: int = 0
    bad_frames: int = 0
    late: int = 0


class BridgeNode:
    """One aircraft's bridge and mesh node (module docstring)."""

    def __init__(
        self,
        sysid: int,
        link: VehicleLink,
        coordinator_config: CoordinatorConfig,
        mesh_link: MeshLink,
        mesh_rate_hz: float,
        *,
        origin: GeodeticOrigin | None = None,
        timing: BridgeTiming | None = None,
        on_takeover: str = "drop",
        step: float = DEFAULT_STEP,
        forget_after: int = DEFAULT_FORGET_AFTER,
    ) -> None:
        if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= MAX_NODES:
            raise ValueError(f"sysid must be an integer in 1..{MAX_NODES}, got {sysid!r}")
        node = sysid - 1
        if mesh_link.node != node:
            raise ValueError(
                f"the mesh link speaks for node {mesh_link.node}, not node {node} (sysid {sysid})"
            )
        self.sysid = int(sysid)
        self.node_index = node
        self.mesh_link = mesh_link
        cfg1 = dataclasses.replace(coordinator_config, n_aircraft=1, estimator="consensus")
        self.consensus = DynamicConsensusNode(node, step=step, forget_after=forget_after)
        self.estimator = NodeEstimator(cfg1, node, self.consensus, mesh_rate_hz)
        self.coordinator = Coordinator(cfg1, estimator=self.estimator)
        self.bridge = SwarmBridge(
            [link], self.coordinator, origin=origin, timing=timing, on_takeover=on_takeover
        )
        self.counters = MeshCounters()

    @property
    def link(self) -> VehicleLink:
        return self.bridge.links[0]

    def receive_mesh(self, data: bytes, t_s: float) -> int:
        """One datagram from the mesh: its valid frames kept for their exchange; returns how
        many. Nothing a peer sends raises here: a frame that does not decode is counted."""
        c = self.counters
        rejected = self.mesh_link.rejected
        try:
            states = self.mesh_link.decode(bytes(data))
        except Exception:  # noqa: BLE001 (a peer's bytes must never stop the node)
            states = []
            c.bad_frames += 1
        c.bad_frames += self.mesh_link.rejected - rejected
        late = self.estimator.late
        self.estimator.receive(states)
        c.late += self.estimator.late - late
        c.msgs_received += len(states)
        if states:
            c.bytes_received += len(data)
        return len(states)

    def step(self, t_s: float) -> Tick | None:
        """The bridge's tick at t_s (and, at a mesh slot, one consensus exchange)."""
        return self.bridge.step(t_s)

    def mesh_out(self) -> list[bytes]:
        """The frames to broadcast since the last call."""
        frames = [self.mesh_link.encode(m) for m in self.estimator.take_outgoing()]
        self.counters.msgs_sent += len(frames)
        self.counters.bytes_sent += sum(len(f) for f in frames)
        return frames

    @property
    def reach(self) -> int:
        """How many aircraft this node's estimate reaches (NodeEstimator.reach)."""
        return self.estimator.reach

    @property
    def neighbours(self) -> int:
        """How many nodes' messages of the last exchange reached this node."""
        return self.estimator.neighbours

    def engage(self, t_s: float) -> None:
        self.bridge.engage(t_s)

    def release(self, t_s: float) -> None:
        self.bridge.release(t_s)

    def releasing_done(self) -> bool:
        return self.bridge.releasing_done()


__all__ = ["BridgeNode", "MeshCounters"]
