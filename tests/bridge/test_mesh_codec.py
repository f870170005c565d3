"""The mesh's frames (bridge/mesh_codec.py): a node's MeshState through MESH_MOMENTS bytes and back,
exactly; the frame's length under the radio's 150 bytes; signing; damaged and foreign frames
refused; a state that cannot be sent refused; the dialect module is pymavlink's generator's
output for bridge/swarm_mesh.xml."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge import mesh_codec as mc
from bridge.mavlink import mavlink
from controllers import dynamic_consensus as dc

BRIDGE = Path(mc.__file__).resolve().parent
KEY = bytes(range(32))


def state(node=3, **changes) -> dc.MeshState:
    values = dict(
        node=node,
        exchange=123_456,
        moments=(np.arange(1, 30, dtype=np.float32) * np.float32(-1.7e8)),
        ref_cell=(-300, 25, -3),
        heard=(0b1011, 2**31 | 1, 0),
    )
    values.update(changes)
    return dc.MeshState(**values)


@given(
    st.integers(0, dc.MAX_NODES - 1),
    st.integers(0, 2**32 - 1),
    st.lists(
        st.floats(width=32, allow_nan=False, allow_infinity=False), min_size=29, max_size=29
    ),  # fmt: skip
    st.tuples(*[st.integers(-dc.MAX_CELL, dc.MAX_CELL)] * 3),
    st.tuples(*[st.integers(0, 2**32 - 1)] * dc.ACK_DEPTH),
)
@settings(max_examples=60, deadline=None)
def test_a_state_goes_through_its_frame_exactly(node, k, moments, cell, heard):
    s = dc.MeshState(node, k, np.asarray(moments, dtype=np.float32), cell, heard)
    frame = mc.MeshLink(node).encode(s)
    assert len(frame) <= mc.FRAME_BYTES_UNSIGNED
    (got,) = mc.MeshLink((node + 1) % dc.MAX_NODES).decode(frame)
    assert (got.node, got.exchange, got.ref_cell, got.heard) == (node, k, cell, heard)
    assert got.moments.dtype == np.float32
    assert np.array_equal(got.moments.view(np.uint32), s.moments.view(np.uint32))


def test_the_frame_fits_the_radio_and_names_its_sender():
    frame = mc.MeshLink(3).encode(state())
    assert len(frame) == mc.FRAME_BYTES_UNSIGNED == 150  # 10 frames a second: 1500 B/s
    assert frame[5] == mc.sysid_of(3) == 4 and frame[6] == mc.MESH_COMPID
    signed = mc.MeshLink(3, KEY, 1000).encode(state())
    assert len(signed) == mc.FRAME_BYTES_SIGNED == 163


def test_signing_refuses_unsigned_and_foreign_frames():
    receiver = mc.MeshLink(5, KEY)
    assert len(receiver.decode(mc.MeshLink(3, KEY, 1000).encode(state()))) == 1
    assert receiver.decode(mc.MeshLink(3).encode(state())) == []
    assert receiver.decode(mc.MeshLink(3, bytes(32), 1000).encode(state())) == []
    assert receiver.rejected >= 2


def test_damaged_and_cut_frames_are_refused_and_the_next_one_parses():
    link = mc.MeshLink(5)
    frame = mc.MeshLink(3).encode(state())
    bad = bytearray(frame)
    bad[40] ^= 0x10
    assert link.decode(bytes(bad)) == []
    assert link.decode(frame[:-4]) == []
    assert link.rejected >= 2
    assert len(link.decode(frame)) == 1


def test_the_message_is_not_one_of_the_autopilot_links():
    assert mc.swarm_mesh.MAVLINK_MSG_ID_MESH_MOMENTS not in mavlink.mavlink_map


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"exchange": -1}, "exchange"),
        ({"exchange": 2**32}, "exchange"),
        ({"heard": (1, 2)}, "heard"),
        ({"heard": (1, 2, 2**32)}, "heard"),
        ({"ref_cell": (0, 0, 40_000)}, "ref_cell"),
        ({"moments": np.full(29, np.inf, dtype=np.float32)}, "moments"),
        ({"moments": np.zeros(28, dtype=np.float32)}, "moments"),
    ],
)
def test_a_state_that_cannot_be_sent_is_refused(changes, match):
    with pytest.raises(mc.MeshCodecError, match=match):
        mc.MeshLink(3).encode(state(**changes))


def test_a_link_sends_only_its_own_node():
    with pytest.raises(mc.MeshCodecError, match="node 4"):
        mc.MeshLink(3).encode(state(node=4))
    with pytest.raises(mc.MeshCodecError, match="node"):
        mc.MeshLink(dc.MAX_NODES)
    with pytest.raises(mc.MeshCodecError, match="32 bytes"):
        mc.MeshLink(3, b"short")


def test_the_dialect_module_is_the_generators_output(tmp_path):
    shutil.copy(BRIDGE / "swarm_mesh.xml", tmp_path / "swarm_mesh.xml")
    subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavgen", "--lang=Python3",
         "--wire-protocol=2.0", "--output=swarm_mesh.py", "swarm_mesh.xml"],
        cwd=tmp_path, check=True, capture_output=True,
    )  # fmt: skip
    assert (tmp_path / "swarm_mesh.py").read_text() == (BRIDGE / "swarm_mesh.py").read_text()
