"""bridge/node.py: one aircraft's companion computer over in-memory transports.

Its vehicle is the real vehicle-side MAVLink endpoint (bridge/endpoint.py) over a small fake
autopilot (tests/bridge/test_link.py's, no JSBSim); its mesh peers are dynamic consensus nodes
(controllers/dynamic_consensus.py) speaking real MESH_MOMENTS frames (bridge/mesh_codec.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from bridge.endpoint import VehicleEndpoint
from bridge.link import EngageState, VehicleLink
from bridge.mesh_codec import FRAME_BYTES_UNSIGNED, MeshLink
from bridge.node import BridgeNode
from bridge.outer_loop import BridgeTiming
from bridge.transport import memory_pair
from controllers.coordinator_config import CoordinatorConfig
from controllers.dynamic_consensus import DynamicConsensusNode
from controllers.fields import GaussianField
from controllers.types import FlightMode, Personality
from tests.bridge.test_link import ORIGIN, FakeAutopilot

MESH_HZ = 10.0
SETPOINT_HZ = 24.0
SOURCE_NED_M = (2000.0, 1500.0, -400.0)
FIELD = GaussianField(SOURCE_NED_M, (1500.0, 1500.0, 800.0))
# the fake aircraft flies at (100, -50, -300); its peers around it, a 3D deployment
PEERS_NED_M = np.array(
    [[180, -40, -320], [90, 40, -280], [20, -90, -310], [150, -130, -270], [60, 10, -350.0]]
)  # fmt: skip


class Rig:
    """A BridgeNode (sysid 1) over a memory pair to its vehicle, and mesh peers (sysids 2 ..)
    that hear it and that it hears, each message reaching the others by the next slot."""

    def __init__(self, peers=PEERS_NED_M, key: bytes | None = None) -> None:
        self.ap = FakeAutopilot(Personality.PX4)
        self.ep = VehicleEndpoint(self.ap, 1, home=ORIGIN)
        self.vehicle_end, bridge_end = memory_pair()
        link = VehicleLink(bridge_end, "mem:1", expected_sysid=1)
        cfg = CoordinatorConfig(
            n_aircraft=10, airspeed_cmd_mps=30.0, field_mode="virtual", field=FIELD
        )
        self.node = BridgeNode(
            1, link, cfg, MeshLink(0, key), MESH_HZ, origin=ORIGIN,
            timing=BridgeTiming(setpoint_hz=SETPOINT_HZ),
        )  # fmt: skip
        self.peer_pos = np.asarray(peers, float)
        self.peers = [DynamicConsensusNode(j + 1) for j in range(len(peers))]
        self.peer_links = [MeshLink(j + 1, key) for j in range(len(peers))]
        self.listener = MeshLink(31, key)  # decodes what the node sends
        self.from_node: list = []  # the node's MeshStates, as decoded
        self.peer_last: list = []  # the peers' MeshStates of the last slot
        self.ticks = []
        self.step_k = 0

    def run(self, duration_s: float) -> None:
        for _ in range(round(duration_s * SETPOINT_HZ)):
            self.step_k += 1
            t = self.step_k / SETPOINT_HZ
            for frame in self.ep.poll(t):
                self.vehicle_end.send(frame)
            slot = int(np.floor(t * MESH_HZ + 1e-9))
            new_slot = slot > getattr(self, "_slot", -1)
            tick = self.node.step(t)
            if tick is not None:
                self.ticks.append(tick)
            for frame in self.node.mesh_out():
                self.from_node += self.listener.decode(frame)
            if new_slot:
                self._slot = slot
                heard = [m for m in self.from_node if m.exchange == slot - 1] + self.peer_last
                self.peer_last = [
                    p.exchange(
                        slot,
                        self.peer_pos[j],
                        float(FIELD(self.peer_pos[j : j + 1])[0]),
                        [m for m in heard if m.node != p.node],
                    )  # fmt: skip
                    for j, p in enumerate(self.peers)
                ]
                for j, m in enumerate(self.peer_last):
                    self.node.receive_mesh(self.peer_links[j].encode(m), t)
            for chunk in self.vehicle_end.recv():
                self.ep.receive(chunk, t)


def test_the_vehicles_telemetry_in_and_its_setpoints_out():
    rig = Rig(peers=PEERS_NED_M[:0])  # alone on the mesh
    rig.node.engage(0.0)
    rig.run(4.0)
    assert rig.node.link.engage_state is EngageState.ENGAGED
    assert rig.ap.mode is FlightMode.EXTERNAL and rig.ap.accepted > 50
    out = rig.ticks[-1].output
    assert out.commanded.tolist() == [True] and rig.ticks[-1].sent.tolist() == [True]
    # alone: its estimate reaches one aircraft, so it holds its course (north, as it flies)
    assert out.hold_each.tolist() == [True]
    assert np.allclose(out.m_d_each_ned[0], [1.0, 0.0, 0.0], atol=1e-6)


def test_one_frame_per_mesh_slot_each_a_mesh_moments_of_its_own_node():
    rig = Rig(peers=PEERS_NED_M[:0])
    rig.run(3.0)
    ex = [m.exchange for m in rig.from_node]
    assert ex == list(range(ex[0], 31)) and len(ex) >= 25  # slots once the origin is known
    assert {m.node for m in rig.from_node} == {0}
    c = rig.node.counters
    assert c.msgs_sent == len(ex) and c.bytes_sent == len(ex) * FRAME_BYTES_UNSIGNED


def test_with_enough_peers_heard_it_follows_its_own_estimate_of_the_swarms_direction():
    rig = Rig()
    rig.node.engage(0.0)
    rig.run(8.0)
    out = rig.ticks[-1].output
    assert rig.node.reach == 6 and rig.node.neighbours == 5
    assert out.hold_each.tolist() == [False] and out.n_compensated == 1
    # its m_d_i is the swarm's: the compensated direction of the six aircraft's exact moments
    from controllers import consensus

    pos = np.vstack([rig.ap.pos_ned_m, rig.peer_pos])
    z = consensus.local_moments(pos, FIELD(pos)).mean(axis=0)[None, :]
    _, _, _, _, m, usable = consensus.estimates(
        z, rig.node.coordinator.config.min_lambda_m2, ascent="compensated", compensate=True
    )
    assert usable[0]
    cos = float(out.m_d_estimate_ned[0] @ m[0])
    assert np.degrees(np.arccos(min(1.0, cos))) < 0.5
    c = rig.node.counters
    assert c.msgs_received == 5 * (rig._slot + 1)  # every peer's every slot, 0 .. the last
    assert c.bad_frames == 0


def test_a_damaged_frame_is_counted_never_raised_and_changes_nothing():
    rig = Rig()
    rig.run(1.0)
    good = rig.peer_links[0].encode(rig.peer_last[0])
    bad = bytearray(good)
    bad[40] ^= 0xFF
    before = rig.node.counters.msgs_received
    assert rig.node.receive_mesh(bytes(bad), rig.step_k / SETPOINT_HZ) == 0
    assert rig.node.receive_mesh(b"\xfd\x00garbage", rig.step_k / SETPOINT_HZ) == 0
    assert rig.node.receive_mesh(good[:60], rig.step_k / SETPOINT_HZ) == 0
    c = rig.node.counters
    assert c.bad_frames >= 3 and c.msgs_received == before


def test_with_a_key_an_unsigned_frame_is_refused():
    key = bytes(range(32))
    rig = Rig(key=key)
    rig.run(1.0)
    unsigned = MeshLink(1).encode(rig.peer_last[0])
    before = rig.node.counters.msgs_received
    rig.node.receive_mesh(unsigned, rig.step_k / SETPOINT_HZ)
    assert rig.node.counters.bad_frames >= 1 and rig.node.counters.msgs_received == before
    assert rig.node.counters.msgs_received > 0  # the signed ones were taken


def test_a_node_speaks_for_its_own_system_id_only():
    _, b = memory_pair()
    cfg = CoordinatorConfig(n_aircraft=1, airspeed_cmd_mps=30.0)
    with pytest.raises(ValueError, match="node 1, not node 0"):
        BridgeNode(1, VehicleLink(b, "mem"), cfg, MeshLink(1), MESH_HZ)
    with pytest.raises(ValueError, match="sysid"):
        BridgeNode(40, VehicleLink(b, "mem"), cfg, MeshLink(1), MESH_HZ)
