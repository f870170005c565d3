"""One bridge per aircraft, flown end to end in lockstep: real JSBSim aircraft, each with its
own BridgeNode over its own vehicle's MAVLink link, the nodes' real MESH_MOMENTS bytes through
the mesh radio (sitl/lockstep_nodes.py). Slow tier (tests/conftest.py SLOW).

- six aircraft, a mesh wider than the swarm: every node hears every other, its m_d within a
  degree or two of the m_d the central estimator would take from the same reports (the series'
  m_d_ned, recorded by the runner and used by no node), every node within the radio's caps;
- the same with aircraft 3's bridge ended at 30 s: its autopilot falls back to HOLD, the other
  nodes stop hearing it and forget it (their reach falls to five), and they fly on.
"""

from __future__ import annotations

import numpy as np
import pytest

from sitl.scenario import scenario_from_mapping
from sitl.swarm import RunConfig, run

SIX = dict(n=6, seed=1, t_end_s=80.0, bridges="per-aircraft", comm_range_m=5000.0)
KILLED = dict(SIX, t_end_s=60.0, bridge_kills=("3@30",))
SETTLED_S = 10.0
"""After this the consensus has spread the moments (a few exchanges per hop)."""


def _fly(tmp_path_factory, values: dict) -> tuple[dict, dict]:
    out = tmp_path_factory.mktemp("run")
    sc = scenario_from_mapping(values)
    s = run(RunConfig(sc, out, quiet=True, plot=False, baseline=False))
    with np.load(out / "series.npz") as z:
        series = {k: z[k] for k in z.files}
    return s, series


@pytest.fixture(scope="module")
def six(tmp_path_factory):
    return _fly(tmp_path_factory, SIX)


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    return _fly(tmp_path_factory, KILLED)


def _angles_deg(series: dict) -> np.ndarray:
    m_i, m_c = series["m_d_estimate_ned"], series["m_d_ned"]
    return np.degrees(np.arccos(np.clip(np.einsum("tij,tj->ti", m_i, m_c), -1.0, 1.0)))


def test_every_node_hears_the_others_and_flies_the_swarms_direction(six):
    s, series = six
    assert s["complete"] and s["crashed"] == [] and s["bridges"] == "per-aircraft"
    nodes = s["nodes"]
    assert [nd["sysid"] for nd in nodes] == [1, 2, 3, 4, 5, 6]
    for nd in nodes:
        assert nd["pid"] is None and nd["bad_frames"] == 0
        assert nd["msgs_sent"] >= 0.95 * 10 * SIX["t_end_s"]  # one a slot
        # five peers' frames, each one a slot (the caps drop at most a few)
        assert nd["msgs_received"] >= 0.95 * 5 * nd["msgs_sent"]
    after = series["t_s"] > SETTLED_S
    assert np.all(series["neighbours"][after] == 5) and np.all(series["reach"][after] == 6)
    ang = _angles_deg(series)[after]
    assert np.all(np.isfinite(ang)) and np.max(ang) < 3.0
    assert not np.any(series["hold_each"][after])
    assert s["mesh_msgs_per_s_max"] <= 10 and s["mesh_tx_bytes_per_s_max"] <= 1500
    assert s["mesh_latency_ms"] == 20.0


def test_a_bridge_ended_leaves_its_aircraft_to_its_failsafe_and_the_others_forget_it(killed):
    s, series = killed
    assert s["complete"] and s["crashed"] == []
    assert any(e["event"] == "bridge_killed" and e["sysid"] == 3 for e in s["faults"]["events"])
    assert s["nodes"][2]["bridge_killed"] and s["failsafes_by_sysid"]["3"] >= 1
    t = series["t_s"]
    late = t > 30.0 + 5.0  # its messages stopped 5 s ago: forgotten (forget_after 2 s)
    others = [0, 1, 3, 4, 5]
    assert np.all(series["reach"][late][:, others] == 5)
    assert np.all(series["neighbours"][late][:, others] == 4)
    assert not np.any(series["commanded"][late][:, 2])  # no setpoint for aircraft 3
    ang = _angles_deg(series)[late][:, others]
    assert np.all(np.isfinite(ang)) and np.max(ang) < 3.0
