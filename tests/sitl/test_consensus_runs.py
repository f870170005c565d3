"""Issue 15's lockstep runs: each aircraft its own m_d by consensus (controllers/consensus.py),
against the central estimate, in real JSBSim swarms. n = 10, seed 1; the central run reaches at
92.25 s (CALM_T_REACH_S of test_acceptance.py), so the runs stop soon after (the lossy mesh flies
240 s, to see the swarm stay together after the reach). Each run is flown once per module (about
70 s of one core for all).

- a mesh larger than the swarm, no loss: the central run, to rounding;
- a range of 1.5 x the largest initial nearest-neighbour spacing (92 m for seed 1: 140 m; a
  connected, incomplete graph at the start) with 10 % of the links lost per tick: it reaches, and
  the aircraft that lose their neighbours fly back to where they last saw the swarm;
- a range shorter than every spacing (60 m): no graph, every aircraft holds its course.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from controllers import consensus as cs
from controllers.separation import DEFAULT_DISPERSION_FLOOR_M2
from sitl.scenario import ScenarioError, SwarmScenario, scenario_from_mapping
from sitl.swarm import RunConfig, main, run

CENTRAL = dict(n=10, seed=1, t_end_s=100.0, airframe="c172x")  # the airframe measured
WIDE = dict(CENTRAL, estimator="consensus", comm_range_m=5000.0)
MESH = dict(CENTRAL, estimator="consensus", comm_range_m=140.0, mesh_drop_rate=0.1,
            t_end_s=240.0)  # fmt: skip
APART = dict(CENTRAL, estimator="consensus", comm_range_m=60.0, t_end_s=40.0)


def _fly(tmp_path_factory, values: dict, plot: bool = False) -> tuple[dict, dict]:
    out = tmp_path_factory.mktemp("run")
    s = run(RunConfig(SwarmScenario(**values), out, quiet=True, plot=plot, baseline=False))
    with np.load(out / "series.npz") as z:
        series = {k: z[k] for k in z.files}
    return s, series | {"_out": out}


@pytest.fixture(scope="module")
def central(tmp_path_factory):
    return _fly(tmp_path_factory, CENTRAL)


@pytest.fixture(scope="module")
def wide(tmp_path_factory):
    return _fly(tmp_path_factory, WIDE)


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    return _fly(tmp_path_factory, MESH, plot=True)


@pytest.fixture(scope="module")
def apart(tmp_path_factory):
    logger = logging.getLogger("controllers.coordinator")
    records: list[logging.LogRecord] = []

    class Keep(logging.Handler):
        def emit(self, record):
            records.append(record)

    h = Keep(level=logging.WARNING)
    logger.addHandler(h)
    try:
        s, series = _fly(tmp_path_factory, APART)
    finally:
        logger.removeHandler(h)
    return s, series, [r.getMessage() for r in records]


def test_a_mesh_wider_than_the_swarm_reproduces_the_central_run(central, wide):
    sc, _ = central
    s, z = wide
    assert sc["estimator"] == "central" and sc["graph_connected_fraction"] is None
    assert s["estimator"] == "consensus" and s["comm_range_m"] == 5000.0
    assert sc["t_reach_s"] is not None and s["t_reach_s"] is not None
    assert abs(s["t_reach_s"] - sc["t_reach_s"]) <= 0.02 * sc["t_reach_s"]
    assert s["graph_connected_fraction"] == 1.0
    after = z["t_s"] >= 2.0
    assert np.nanmax(z["m_d_spread_rad"][after]) < 0.01
    assert s["m_d_spread_max_rad"] < 0.01
    assert s["consensus_hold_fraction"] == 0.0
    # every aircraft's own m_d is the swarm's (the central estimate, still logged as m_d_ned)
    swarm_ok = np.all(np.isfinite(z["m_d_ned"]), axis=-1)[:, None]
    ok = np.all(np.isfinite(z["m_d_estimate_ned"]), axis=-1) & swarm_ok
    dots = np.sum(z["m_d_estimate_ned"] * z["m_d_ned"][:, None, :], axis=-1)[ok]
    assert dots.size and np.min(dots) > np.cos(0.01)
    assert s["crashed"] == [] and sc["crashed"] == []


def test_a_lossy_incomplete_mesh_still_reaches(central, mesh):
    sc, _ = central
    s, z = mesh
    start = SwarmScenario(**MESH).start_positions_ned_m()
    adj = cs.comm_graph(start, np.ones(len(start), bool), MESH["comm_range_m"])
    assert cs.is_connected(adj) and not adj[~np.eye(len(adj), dtype=bool)].all()
    assert s["t_reach_s"] is not None and s["t_reach_s"] <= 0.8 * s["t_end_s"]
    assert s["t_reach_s"] <= 1.2 * sc["t_reach_s"], (s["t_reach_s"], sc["t_reach_s"])
    assert s["crashed"] == [] and s["lost"] == []
    # non-degenerate: the dispersion term holds lambda_min(P) near its 50 m^2 floor (measured
    # 47.4 m^2 at its lowest once the c172x's TECS tuning came in); the degenerate test's
    # threshold is 1 m^2, the central run's lambda_min 198 m^2
    assert s["lambda_min_P_min_m2"] > 0.5 * DEFAULT_DISPERSION_FLOOR_M2
    # the aircraft really fly apart estimates: the graph is not always connected, and m_d differ
    assert 0.0 < s["graph_connected_fraction"] < 1.0
    assert s["m_d_spread_max_rad"] > 0.01
    assert s["height_min_m"] >= SwarmScenario(**MESH).min_height_m - 30.0
    # the swarm stays together after the reach: an aircraft that loses its neighbours flies back
    # to where it last saw the swarm (without that rule two aircraft flew off at 165 s and the
    # last-60 s distance of a 360 s run was 826 m)
    assert s["dist_centroid_mean_last60_m"] <= 3.0 * s["reach_radius_m"], s


def test_the_figure_set_shows_the_spread_and_the_graph(mesh):
    from sitl import figures

    s, z = mesh
    assert (z["_out"] / "swarm.png").stat().st_size > 10_000
    series = {k: v for k, v in z.items() if k != "_out"}
    fig, panels = figures.figure_set(series, s)
    assert tuple(panels) == (
        figures.SWARM_PANELS + figures.CONSENSUS_PANELS + figures.FIXED_WING_PANELS
    )
    ax = panels["graph"]
    share = ax.get_lines()[0].get_ydata()  # the graph connected, over windows of WINDOW_S
    t, connected = z["t_s"], np.asarray(z["graph_connected"], float)
    np.testing.assert_allclose(share, figures._windowed(t, connected, "share")[1])
    assert 0.0 <= share.min() and share.max() <= 1.0


def test_a_range_too_short_says_so_and_every_aircraft_holds(apart):
    s, z, warnings = apart
    assert s["graph_connected_fraction"] == 0.0
    assert any("not connected" in w for w in warnings), warnings
    assert s["crashed"] == [] and s["lost"] == []
    cmd = z["commanded"]
    assert cmd[-1].all()
    assert np.all(z["hold_each"][cmd])  # no aircraft has four within reach: all hold
    assert s["consensus_hold_fraction"] == 1.0
    assert s["height_min_m"] >= SwarmScenario(**APART).min_height_m
    # holding the course: after the start no aircraft turns (its course moves a few degrees)
    vel = z["vel_ned_mps"][z["t_s"] > 5.0]
    course = np.degrees(np.unwrap(np.arctan2(vel[..., 1], vel[..., 0]), axis=0))
    assert np.max(np.ptp(course, axis=0)) < 5.0


def test_the_mesh_is_deterministic_for_a_seed(tmp_path):
    sc = SwarmScenario(**dict(MESH, t_end_s=8.0))
    a = run(RunConfig(sc, tmp_path / "a", quiet=True, plot=False, baseline=False))
    b = run(RunConfig(sc, tmp_path / "b", quiet=True, plot=False, baseline=False))
    with np.load(tmp_path / "a" / "series.npz") as za, np.load(tmp_path / "b" / "series.npz") as zb:
        for k in za.files:
            np.testing.assert_array_equal(za[k], zb[k], err_msg=k)
    assert a["graph_connected_fraction"] == b["graph_connected_fraction"]


@pytest.mark.parametrize(
    "values, key",
    [
        (dict(estimator="gossip"), "'estimator'"),
        (dict(comm_range_m=-5.0), "'comm_range_m'"),
        (dict(comm_range_m=0.0), "'comm_range_m'"),
        (dict(mesh_drop_rate=1.0), "'mesh_drop_rate'"),
        (dict(mesh_drop_rate=-0.1), "'mesh_drop_rate'"),
        (dict(consensus_rounds=0), "'consensus_rounds'"),
        (dict(estimator="consensus", realtime=True), "lockstep-only"),
        (dict(estimator="consensus", model="unicycle"), "lockstep-only"),
    ],
)
def test_bad_consensus_keys_are_refused_by_name(values, key):
    with pytest.raises(ScenarioError, match=key):
        scenario_from_mapping(values)


def test_the_cli_refuses_bad_consensus_flags_without_a_traceback(tmp_path, capsys):
    assert main(["--estimator", "consensus", "--realtime", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "lockstep-only" in err and "Traceback" not in err
    assert main(["--comm-range-m", "-1", "--out", str(tmp_path / "y")]) == 2
    assert "--comm-range-m -1: must be > 0 m" in capsys.readouterr().err
    assert main(["--mesh-drop-rate", "1.5", "--out", str(tmp_path / "z")]) == 2
    assert "--mesh-drop-rate 1.5: must be in [0, 1)" in capsys.readouterr().err
