"""The swarm mesh's frames: one node's `MeshState` (controllers/dynamic_consensus.py) as one
MAVLink 2 frame of the project's own `MESH_MOMENTS` message (bridge/swarm_mesh.xml, compiled by
pymavlink's generator into bridge/swarm_mesh.py), signed like the other links when a key is given.

Why a dialect of our own and not DEBUG_FLOAT_ARRAY (common.xml, 58 floats): the radio allows
`mesh_rate_hz` = 10 messages and `mesh_bandwidth_bps` = 1500 bytes a second per node, so a frame
may be 150 bytes. DEBUG_FLOAT_ARRAY's fixed fields (time_usec, name, array_id: 20 bytes) plus the
29 moments make 148 bytes with nothing left: the exchange number, the reference cell and the two
`heard` masks would have to be bit-packed into time_usec and array_id, fields that mean something
else. MESH_MOMENTS carries them as typed fields (uint32 exchange, uint32[3] heard, int16[3]
ref_cell, float[29] moments): 150 bytes unsigned (1500 B/s at 10 Hz: the cap, just), 163 signed
(13 bytes of signature: 1630 B/s at 10 Hz, so a signed mesh fits 1500 B/s at mesh_rate_hz 9,
1467 B/s). The message is the only one on the mesh link, so its dialect is its own, apart
from the autopilot links' ardupilotmega (its id, 42700, is not one of ardupilotmega's).

The sender's node number is its system id minus one (node 0 .. 31 is system id 1 .. 32); the
component id is MAV_COMP_ID_ONBOARD_COMPUTER (191). The moments are float32 on the wire, as the
consensus computes its flows from them.
"""

from __future__ import annotations

import math

import numpy as np

from bridge import swarm_mesh
from controllers.consensus import MOMENT_WIDTH
from controllers.dynamic_consensus import ACK_DEPTH, MAX_CELL, MAX_NODES, MeshState

MESH_COMPID = 191
"""MAV_COMP_ID_ONBOARD_COMPUTER: a companion computer speaks on the mesh."""
SIGNING_KEY_BYTES = 32
FRAME_BYTES_UNSIGNED = 150
"""A MESH_MOMENTS frame's longest (MAVLink 2 drops trailing zero bytes), unsigned."""
FRAME_BYTES_SIGNED = FRAME_BYTES_UNSIGNED + 13


class MeshCodecError(ValueError):
    """A MeshState that cannot go into a frame (names the field and the value)."""


def sysid_of(node: int) -> int:
    """The system id a node speaks as on the mesh."""
    if isinstance(node, bool) or not isinstance(node, (int, np.integer)):
        raise MeshCodecError(f"node must be an integer in 0..{MAX_NODES - 1}, got {node!r}")
    if not 0 <= node < MAX_NODES:
        raise MeshCodecError(f"node must be in 0..{MAX_NODES - 1}, got {node}")
    return int(node) + 1


def _fields(state: MeshState) -> list:
    k = state.exchange
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < 2**32:
        raise MeshCodecError(f"exchange must be an integer in 0..2**32-1, got {k!r}")
    heard = tuple(state.heard)
    if len(heard) != ACK_DEPTH or any(
        isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v < 2**32
        for v in heard
    ):
        raise MeshCodecError(f"heard must be {ACK_DEPTH} 32-bit masks, got {state.heard!r}")
    cell = tuple(state.ref_cell)
    if len(cell) != 3 or any(not -MAX_CELL <= int(c) <= MAX_CELL for c in cell):
        raise MeshCodecError(f"ref_cell must be 3 integers in +-{MAX_CELL}, got {cell!r}")
    m = np.asarray(state.moments, dtype=np.float32)
    if m.shape != (MOMENT_WIDTH,) or not np.all(np.isfinite(m)):
        raise MeshCodecError(f"moments must be {MOMENT_WIDTH} finite float32, got shape "
                             f"{m.shape} (finite: {bool(np.all(np.isfinite(m)))})")  # fmt: skip
    return [int(k), [int(v) for v in heard], [int(c) for c in cell], [float(v) for v in m]]


class MeshLink:
    """One node's encoder and parser on the mesh: `encode(state)` is one frame's bytes,
    `decode(datagram)` the MeshStates of the valid frames in it (others counted in
    `rejected`: bad CRC, unsigned or wrongly signed with a key, a system id that is no node)."""

    def __init__(self, node: int, key: bytes | None = None, sign_t0: int = 0) -> None:
        self.node = int(node)
        self.mav = swarm_mesh.MAVLink(None, srcSystem=sysid_of(node), srcComponent=MESH_COMPID)
        self.mav.robust_parsing = True
        self.rejected = 0
        if key is not None:
            key = bytes(key)
            if len(key) != SIGNING_KEY_BYTES:
                raise MeshCodecError(f"signing key must be {SIGNING_KEY_BYTES} bytes, got "
                                     f"{len(key)}")  # fmt: skip
            s = self.mav.signing
            s.secret_key = key
            s.timestamp = int(sign_t0)
            s.link_id = 0
            s.sign_outgoing = True
            s.allow_unsigned_callback = None

    def encode(self, state: MeshState) -> bytes:
        if int(state.node) != self.node:
            raise MeshCodecError(f"node {state.node} cannot be sent by node {self.node}'s link")
        msg = swarm_mesh.MAVLink_mesh_moments_message(*_fields(state))
        return msg.pack(self.mav)

    def decode(self, data: bytes) -> list[MeshState]:
        out = []
        before = self.mav.total_receive_errors
        try:
            msgs = self.mav.parse_buffer(bytes(data)) or []
        except swarm_mesh.MAVError:
            msgs = []
            self.rejected += 1
        self.rejected += self.mav.total_receive_errors - before
        # a whole datagram: whatever is left is a frame cut short
        if self.mav.buf_index != len(self.mav.buf):
            self.rejected += 1
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            self.mav.expected_length = swarm_mesh.HEADER_LEN_V1 + 2
        for m in msgs:
            node = m.get_srcSystem() - 1
            if m.get_type() != "MESH_MOMENTS" or not 0 <= node < MAX_NODES:
                self.rejected += 1
                continue
            moments = np.asarray(m.moments, dtype=np.float32)
            if not np.all(np.isfinite(moments)) or not all(math.isfinite(v) for v in moments):
                self.rejected += 1
                continue
            out.append(
                MeshState(
                    node=node,
                    exchange=int(m.exchange),
                    moments=moments,
                    ref_cell=tuple(int(c) for c in m.ref_cell),
                    heard=tuple(int(v) for v in m.heard),
                )
            )
        return out


__all__ = [
    "FRAME_BYTES_SIGNED",
    "FRAME_BYTES_UNSIGNED",
    "MESH_COMPID",
    "MeshCodecError",
    "MeshLink",
    "sysid_of",
]
