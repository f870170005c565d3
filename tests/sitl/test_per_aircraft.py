"""One bridge per aircraft, its keys and flags (sitl/scenario.py, sitl/swarm.py): what
`bridges = "per-aircraft"` implies, and what it refuses, naming the keys. No flight here
(tests/sitl/test_per_aircraft_flight.py flies)."""

from __future__ import annotations

import pytest

from sitl.faults import FaultSpecError, parse_kill
from sitl.scenario import ScenarioError, SwarmScenario, bridge_kill_times, scenario_from_mapping
from sitl.swarm import build_parser, config_from_args


def test_per_aircraft_implies_the_consensus_estimator_and_refuses_central_naming_both():
    sc = scenario_from_mapping({"bridges": "per-aircraft"})
    assert sc.estimator == "consensus" and sc.bridges == "per-aircraft"
    assert scenario_from_mapping({}).bridges == "one"
    with pytest.raises(ScenarioError, match="'bridges'.*estimator 'central'"):
        scenario_from_mapping({"bridges": "per-aircraft", "estimator": "central"})


def test_the_mesh_keys_defaults_and_their_bounds():
    sc = SwarmScenario()
    assert (sc.mesh_rate_hz, sc.mesh_latency_ms, sc.mesh_bandwidth_bps) == (10.0, 20.0, 1500.0)
    with pytest.raises(ScenarioError, match="'mesh_rate_hz'.*setpoint"):
        scenario_from_mapping({"mesh_rate_hz": 30.0})  # above the 24 Hz setpoint rate
    with pytest.raises(ScenarioError, match="'mesh_rate_hz'"):
        scenario_from_mapping({"mesh_rate_hz": 0.0})
    # a slot is 100 ms; a message goes up to 1/24 s into it: 58.3 ms of room
    scenario_from_mapping({"mesh_latency_ms": 58.0})
    with pytest.raises(ScenarioError, match="'mesh_latency_ms'.*58.3 ms"):
        scenario_from_mapping({"mesh_latency_ms": 59.0})
    with pytest.raises(ScenarioError, match="'mesh_bandwidth_bps'"):
        scenario_from_mapping({"mesh_bandwidth_bps": -1.0})


def test_per_aircraft_needs_jsbsim_and_at_most_32_nodes():
    with pytest.raises(ScenarioError, match="'bridges'.*jsbsim"):
        scenario_from_mapping({"bridges": "per-aircraft", "model": "unicycle"})
    with pytest.raises(ScenarioError, match="'bridges'.*at most 32"):
        scenario_from_mapping({"bridges": "per-aircraft", "n": 33})
    # per-aircraft in real time is allowed (each node a process); one bridge's consensus is not
    scenario_from_mapping({"bridges": "per-aircraft", "realtime": True})
    with pytest.raises(ScenarioError, match="'estimator'"):
        scenario_from_mapping({"estimator": "consensus", "realtime": True})


def test_bridge_kills_parse_and_are_checked_against_the_swarm_and_the_run():
    sc = scenario_from_mapping(
        {"bridges": "per-aircraft", "bridge_kills": ["3@60", "3@40", "5@10.5"]}
    )
    assert bridge_kill_times(sc) == {2: 40.0, 4: 10.5}  # node indices, the earliest each
    with pytest.raises(ScenarioError, match="'bridge_kills'.*needs bridges per-aircraft"):
        scenario_from_mapping({"bridge_kills": ["3@60"]})
    with pytest.raises(ScenarioError, match="'bridge_kills'.*system id 11"):
        scenario_from_mapping({"bridges": "per-aircraft", "bridge_kills": ["11@60"]})
    with pytest.raises(ScenarioError, match="'bridge_kills'.*t_end_s = 360"):
        scenario_from_mapping({"bridges": "per-aircraft", "bridge_kills": ["3@400"]})
    with pytest.raises(ScenarioError, match="bridge kill '3-60'"):
        scenario_from_mapping({"bridges": "per-aircraft", "bridge_kills": ["3-60"]})
    with pytest.raises(FaultSpecError, match="bridge kill 'x'"):
        parse_kill("x", "bridge kill")


def test_the_flags_set_the_keys_and_the_radio_flags_need_per_aircraft():
    args = build_parser().parse_args(
        ["--bridges", "per-aircraft", "--mesh-rate-hz", "8", "--mesh-latency-ms", "50",
         "--mesh-bandwidth-bps", "1400", "--kill-bridge", "3@60", "--comm-range-m", "250"]
    )  # fmt: skip
    sc = config_from_args(args).scenario
    assert (sc.bridges, sc.estimator, sc.mesh_rate_hz, sc.mesh_latency_ms) == (
        "per-aircraft", "consensus", 8.0, 50.0,
    )  # fmt: skip
    assert sc.mesh_bandwidth_bps == 1400.0 and sc.bridge_kills == ("3@60",)
    one = build_parser().parse_args(["--mesh-latency-ms", "50", "--mesh-rate-hz", "5"])
    with pytest.raises(ScenarioError, match="--mesh-rate-hz 5, --mesh-latency-ms 50: set the mesh"):
        config_from_args(one)
    with pytest.raises(ScenarioError, match="--kill-bridge.*needs bridges per-aircraft"):
        config_from_args(build_parser().parse_args(["--kill-bridge", "3@60"]))


def test_the_cohesion_radius_is_a_share_of_the_radios_range_unless_given():
    one = scenario_from_mapping({"comm_range_m": 250.0, "estimator": "consensus"})
    assert one.cohesion_radius_flown_m == 0.0  # one bridge: no node to cohere
    sc = scenario_from_mapping({"bridges": "per-aircraft", "comm_range_m": 250.0})
    assert sc.cohesion_radius_m is None and sc.cohesion_radius_flown_m == pytest.approx(150.0)
    given = scenario_from_mapping({"bridges": "per-aircraft", "cohesion_radius_m": 90.0})
    assert given.cohesion_radius_flown_m == 90.0
    off = scenario_from_mapping({"bridges": "per-aircraft", "cohesion_radius_m": 0.0})
    assert off.cohesion_radius_flown_m == 0.0
    for v in (-1.0, float("nan"), "far"):
        with pytest.raises(ScenarioError, match="'cohesion_radius_m'"):
            scenario_from_mapping({"bridges": "per-aircraft", "cohesion_radius_m": v})
