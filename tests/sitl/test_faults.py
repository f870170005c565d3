"""Fault injection: the lossy transport on its own, then a lockstep swarm that loses an aircraft
and one aircraft's link for 20 s, flown through real JSBSim and real MAVLink bytes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bridge.mavlink import MavlinkStream
from bridge.transport import memory_pair
from sitl.faults import FaultPlan, FaultSpecError, FaultyTransport, parse_kill, parse_outage
from sitl.scenario import ScenarioError, SwarmScenario
from sitl.swarm import RunConfig, run


class Clock:
    def __init__(self) -> None:
        self.t_s = 0.0

    def __call__(self) -> float:
        return self.t_s


def _faulty(plan: FaultPlan, seed: int = 0):
    a, b = memory_pair()
    clock = Clock()
    return a, FaultyTransport(b, plan, 1, np.random.default_rng(seed), clock), clock


def test_drop_rate_is_honoured_both_ways():
    vehicle, bridge_end, _ = _faulty(FaultPlan(drop_rate=0.2), seed=5)
    for i in range(10_000):
        bridge_end.send(bytes([i % 256]))
    got_out = len(vehicle.recv())
    for i in range(10_000):
        vehicle.send(bytes([i % 256]))
    got_in = len(bridge_end.recv())
    # binomial(10000, 0.8): sd 40
    assert abs(got_out - 8000) < 200 and abs(got_in - 8000) < 200
    c = bridge_end.counters
    assert c.dropped_out == 10_000 - got_out and c.dropped_in == 10_000 - got_in


def test_latency_and_jitter_delay_delivery():
    vehicle, bridge_end, clock = _faulty(FaultPlan(latency_ms=100.0, jitter_ms=20.0), seed=1)
    for k in range(50):
        vehicle.send(bytes([k]))
    clock.t_s = 0.0
    assert bridge_end.recv() == []  # taken in, queued
    clock.t_s = 0.079
    assert bridge_end.recv() == []  # nothing before latency - jitter
    clock.t_s = 0.121
    got = bridge_end.recv()
    assert len(got) == 50  # everything by latency + jitter
    assert sorted(got) == [bytes([k]) for k in range(50)]
    bridge_end.send(b"x")
    clock.t_s = 0.2
    assert vehicle.recv() == []  # outgoing also delayed
    clock.t_s = 0.35
    bridge_end.recv()  # the bridge's next tick flushes what is due
    assert vehicle.recv() == [b"x"]


def test_outage_carries_nothing_and_counts_lost_setpoints():
    plan = FaultPlan(link_outages=((1, 5.0, 7.0),))
    vehicle, bridge_end, clock = _faulty(plan)
    s = MavlinkStream(200, 191)
    sp = s.encode(
        "SET_ATTITUDE_TARGET",
        dict(time_boot_ms=0, target_system=1, target_component=1, type_mask=128,
             q=[1.0, 0.0, 0.0, 0.0], body_roll_rate=0.1, body_pitch_rate=0.0,
             body_yaw_rate=0.0, thrust=0.5),
    )  # fmt: skip
    got = []
    for t in (4.9, 5.0, 6.0, 6.99, 7.0):
        clock.t_s = t
        bridge_end.send(sp)
        vehicle.send(b"telemetry")
        got += bridge_end.recv()  # the bridge reads at every tick
    assert len(vehicle.recv()) == 2  # 4.9 and 7.0
    assert len(got) == 2
    assert bridge_end.counters.setpoints_lost == 3
    assert bridge_end.counters.outage_out == 3 and bridge_end.counters.outage_in == 3


def test_fault_specs_parse_and_refuse():
    assert parse_kill("3@60") == (3, 60.0)
    assert parse_outage("4@30-50.5") == (4, 30.0, 50.5)
    for bad in ("3", "x@1", "3@"):
        with pytest.raises(FaultSpecError, match="expected SYSID@T"):
            parse_kill(bad)
    with pytest.raises(FaultSpecError, match="T0 < T1"):
        FaultPlan(link_outages=((1, 5.0, 4.0),))
    with pytest.raises(FaultSpecError, match="drop rate"):
        FaultPlan(drop_rate=1.0)


def test_a_fault_the_run_cannot_reach_is_refused_naming_its_key():
    """A kill at or after t_end_s, or an outage that starts there, would never happen: the
    scenario refuses it (in a campaign that sweeps t_end_s too: its row would claim a fault
    that was not flown). An outage that starts before the end and lasts past it is a fault."""
    with pytest.raises(ScenarioError, match="'kills': '3@60' is at 60 s, not before") as e:
        SwarmScenario(n=4, t_end_s=60.0, kills=("1@5", "3@60"))
    assert (e.value.key, e.value.related) == ("kills", ("t_end_s",))
    with pytest.raises(ScenarioError, match="'link_outages': '2@61-70' starts at 61 s") as e:
        SwarmScenario(n=4, t_end_s=60.0, link_outages=("2@61-70",))
    assert e.value.key == "link_outages"
    assert SwarmScenario(n=4, t_end_s=60.0, kills=("3@59.9",), link_outages=("2@50-90",))
    with pytest.raises(ScenarioError, match="'kills': '9@5': system id 9 is not one of 1..4"):
        SwarmScenario(n=4, kills=("9@5",))


@pytest.fixture(scope="module")
def faulty_run(tmp_path_factory):
    sc = dataclasses.replace(
        SwarmScenario(n=6, seed=2, t_end_s=45.0),
        kills=("2@10",),
        link_outages=("4@8-28",),
        drop_rate=0.1,
        latency_ms=50.0,
        jitter_ms=20.0,
        wind_ned_mps=(0.0, 5.0, 0.0),
        turbulence="light",
    )
    out = tmp_path_factory.mktemp("faults")
    return run(RunConfig(sc, out, quiet=True, plot=False, baseline=False)), out


def test_killed_aircraft_is_lost_and_dropped_within_two_seconds(faulty_run):
    s, _ = faulty_run
    assert s["lost"] == [2] and s["crashed"] == []
    ev = s["faults"]["events"]
    killed = [e for e in ev if e["event"] == "killed" and e["sysid"] == 2]
    dropped = [e for e in ev if e["event"] == "dropped" and e["sysid"] == 2]
    assert killed and dropped
    assert 0.0 < dropped[0]["t_s"] - killed[0]["t_s"] <= 2.1  # one bridge tick of slack


def test_link_outage_falls_back_to_hold_and_is_reengaged(faulty_run):
    s, out = faulty_run
    modes = s["faults"]["links"]["4"]["mode_changes"]
    names = [m["mode"] for m in modes]
    # OFFBOARD, then the vehicle's own loss failsafe (seen after the outage), then OFFBOARD again.
    assert names.count("OFFBOARD") >= 2, modes
    assert s["failsafes_by_sysid"]["4"] >= 1
    ev = s["faults"]["events"]
    assert any(e["event"] == "dropped" and e["sysid"] == 4 and 8 < e["t_s"] < 11 for e in ev)
    assert any(e["event"] == "joined" and e["sysid"] == 4 and 28 <= e["t_s"] < 30 for e in ev)
    reengaged = [m for m in modes if m["mode"] == "OFFBOARD" and m["t_s"] > 28.0]
    assert reengaged and reengaged[0]["t_s"] < 33.0
    # HOLD kept the altitude: the height when the link came back is within 30 m of before.
    series = np.load(out / "series.npz")
    t, z = series["t_s"], series["pos_ned_m"][:, 3, 2]
    before = z[(t > 7.0) & (t < 8.0)]
    after = z[(t > 28.0) & (t < 30.0) & np.isfinite(z)]
    assert before.size and after.size
    assert abs(np.nanmean(after) - np.nanmean(before)) < 30.0
    # The bridge stops commanding an aircraft it cannot hear: a few setpoints are lost at the
    # start of the outage, then none are sent until it is heard again.
    lost = s["faults"]["links"]["4"]["setpoints_lost"]
    lost_by_drops = s["faults"]["links"]["1"]["setpoints_lost"]  # the 10 % drop rate alone
    assert lost_by_drops > 0 and lost < lost_by_drops + 24 * 3
    assert s["setpoints_sent"]["1"] - s["setpoints_sent"]["4"] > 24 * 15


def test_swarm_keeps_seeking_with_the_rest(faulty_run):
    s, _ = faulty_run
    assert s["dist_centroid_final_m"] < s["dist_centroid_start_m"] - 500.0
    assert s["lambda_min_P_min_m2"] > 0.0
    assert s["faults"]["injected"]["kills"] == [{"sysid": 2, "t_s": 10.0}]


def test_five_second_setpoint_stop_holds_altitude_and_is_reengaged(tmp_path):
    sc = dataclasses.replace(SwarmScenario(n=5, seed=4, t_end_s=24.0), link_outages=("3@8-13",))
    s = run(RunConfig(sc, tmp_path, quiet=True, plot=False, baseline=False))
    assert s["crashed"] == [] and s["lost"] == []
    modes = s["faults"]["links"]["3"]["mode_changes"]
    names = [(round(m["t_s"]), m["mode"]) for m in modes]
    assert [m for _, m in names].count("OFFBOARD") == 2, names  # engaged, then re-engaged
    assert s["failsafes_by_sysid"]["3"] == 1
    assert all(v == 0 for k, v in s["failsafes_by_sysid"].items() if k != "3")
    again = [m["t_s"] for m in modes if m["mode"] == "OFFBOARD"][1]
    assert 13.0 < again < 17.0
    series = np.load(tmp_path / "series.npz")
    t, z = series["t_s"], series["pos_ned_m"][:, 2, 2]
    before, after = z[(t > 7.0) & (t < 8.0)], z[(t > 13.5) & (t < 15.0) & np.isfinite(z)]
    assert before.size and after.size and abs(np.mean(after) - np.mean(before)) < 30.0


def test_kills_within_one_setpoint_period_are_logged_in_time_order(tmp_path):
    """The lockstep flies one setpoint period (5 physics steps) one vehicle after another: two
    kills a step apart inside one period, the higher sysid first, are still logged in the order
    of time, each at the first physics step at or after its time, and neither vehicle is heard
    after it."""
    sc = dataclasses.replace(SwarmScenario(n=4, seed=1, t_end_s=2.0), kills=("3@0.51", "2@0.52"))
    s = run(RunConfig(sc, tmp_path, quiet=True, plot=False, baseline=False))
    hz = sc.physics_hz
    assert hz // sc.setpoint_hz == 5 and 60 <= 0.51 * hz < 0.52 * hz < 65  # one period: 60-65
    killed = [(e["t_s"], e["sysid"]) for e in s["faults"]["events"] if e["event"] == "killed"]
    dt = 1.0 / hz  # (the loop's times are k * dt)
    assert killed == [(62 * dt, 3), (63 * dt, 2)]
    assert s["lost"] == [2, 3] and s["crashed"] == []
