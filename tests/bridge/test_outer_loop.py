"""bridge/outer_loop.py: the bridge's outer loop over in-memory links to four real vehicles (JSBSim
aircraft, the stand-in flight stack, the vehicle-side MAVLink endpoint), two PX4 and two
ArduPilot, all on one simulated clock; and its tick scheduling on its own.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from aircraft.fdm import Aircraft
from aircraft.flight_stack import FlightStack
from bridge.endpoint import VehicleEndpoint
from bridge.link import EngageState, VehicleLink
from bridge.mavlink import MavlinkStream, message_id
from bridge.outer_loop import TELEMETRY_RATES_HZ, BridgeTiming, SwarmBridge
from bridge.transport import memory_pair
from controllers.coordinator import Coordinator
from controllers.coordinator_config import CoordinatorConfig
from controllers.fields import GaussianField
from controllers.geodesy import GeodeticOrigin
from controllers.types import FlightMode

ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)
PHYSICS_HZ = 120
ENDPOINT_EVERY = 2  # the endpoint is polled at 60 Hz
SETPOINT_HZ = 24
BRIDGE_EVERY = PHYSICS_HZ // SETPOINT_HZ
# (north, east, height) m, personality: a deployment whose covariance is diagonal
FLEET = [
    ((100.0, 100.0, 330.0), "px4"),
    ((100.0, -100.0, 270.0), "px4"),
    ((-100.0, 100.0, 270.0), "ardupilot"),
    ((-100.0, -100.0, 330.0), "ardupilot"),
]
SOURCE_NED_M = (800.0, 1600.0, -330.0)


class Fleet:
    """Four vehicles and the bridge on one clock, as sitl/lockstep.py wires them;
    every byte crosses as MAVLink. `cut[i]` drops vehicle i's downlink (telemetry lost)."""

    def __init__(
        self,
        origin: GeodeticOrigin | None = ORIGIN,
        home_stream: bool = True,
        on_takeover: str = "drop",
    ) -> None:
        self.stacks, self.endpoints, self.ends, self.links = [], [], [], []
        for i, ((n, e, h), personality) in enumerate(FLEET):
            ac = Aircraft("c172x", ORIGIN, (n, e, -h), 0.0, 30.0, physics_hz=PHYSICS_HZ)
            stack = FlightStack(ac, personality, control_hz=60.0)
            rates = None if home_stream else {"HOME_POSITION": 0.0}
            ep = VehicleEndpoint(stack, i + 1, home=ORIGIN, rates_hz=rates)
            a, b = memory_pair()
            self.stacks.append(stack)
            self.endpoints.append(ep)
            self.ends.append(a)
            self.links.append(VehicleLink(b, f"mem:{i + 1}"))
        field = GaussianField(SOURCE_NED_M, (1000.0, 1000.0, 1000.0))
        self.coordinator = Coordinator(
            CoordinatorConfig(n_aircraft=4, field_mode="virtual", field=field)
        )
        self.bridge = SwarmBridge(
            self.links,
            self.coordinator,
            origin=origin,
            timing=BridgeTiming(setpoint_hz=24.0),
            on_takeover=on_takeover,
        )
        self.spies = [MavlinkStream(250, 1) for _ in FLEET]
        self.uplink: list[list[tuple[float, object]]] = [[] for _ in FLEET]
        self.ticks = []
        self.cut = [False] * len(FLEET)
        self.k = 0

    @property
    def t(self) -> float:
        return self.k / PHYSICS_HZ

    def run(self, duration_s: float, until=None) -> None:
        for _ in range(round(duration_s * PHYSICS_HZ)):
            self.k += 1
            t = self.t
            for s in self.stacks:
                s.step()
            if self.k % ENDPOINT_EVERY == 0:
                for i, (ep, end) in enumerate(zip(self.endpoints, self.ends, strict=True)):
                    frames = ep.poll(t)
                    if not self.cut[i]:
                        for f in frames:
                            end.send(f)
            if self.k % BRIDGE_EVERY == 0:
                tick = self.bridge.step(t)
                if tick is not None:
                    self.ticks.append(tick)
                for i, (ep, end) in enumerate(zip(self.endpoints, self.ends, strict=True)):
                    for chunk in end.recv():
                        self.uplink[i] += [(t, m) for m in self.spies[i].parse(chunk)]
                        ep.receive(chunk, t)
                if until is not None and until():
                    return

    def uplink_of(self, i: int, name: str, since: float = -math.inf) -> list[tuple[float, object]]:
        return [(t, m) for t, m in self.uplink[i] if m.get_type() == name and t > since]


def states(fleet: Fleet, value: EngageState) -> bool:
    return all(lk.engage_state is value for lk in fleet.links)


def test_watching_computes_every_command_and_sends_no_setpoint():
    fleet = Fleet()
    fleet.run(4.0)
    last = fleet.ticks[-1]
    assert last.output.commanded.all() and not last.sent.any()
    assert all(st is not None for st in last.states)
    assert np.all(np.isfinite(last.output.rate_frd_rps)) and np.all(last.output.thrust > 0)
    for i, ep in enumerate(fleet.endpoints):
        assert ep.counters.setpoints_received == 0
        assert fleet.uplink_of(i, "SET_ATTITUDE_TARGET") == []
        assert fleet.stacks[i].mode is FlightMode.HOLD
        assert fleet.links[i].engage_state is EngageState.IDLE
        assert fleet.links[i].counters.setpoints_sent == 0
    # ... while it speaks as an onboard controller and asks for its telemetry rates once.
    hb = fleet.uplink_of(0, "HEARTBEAT")
    assert len(hb) == pytest.approx(4, abs=1)
    assert all(m.type == 18 for _, m in hb)
    intervals = [m for _, m in fleet.uplink_of(0, "COMMAND_LONG") if m.command == 511]
    assert sorted(int(m.param1) for m in intervals) == sorted(
        message_id(n) for n in TELEMETRY_RATES_HZ
    )
    rates = fleet.endpoints[0].rates_hz
    assert all(rates[n] == pytest.approx(hz) for n, hz in TELEMETRY_RATES_HZ.items())
    assert len(fleet.ticks) == pytest.approx(4.0 * SETPOINT_HZ, abs=2)


@pytest.mark.parametrize(
    "on_takeover, taken", [("drop", 1), ("drop", 2), ("release-all", 1)]
)  # vehicle 1 is a PX4, 2 an ArduPilot
def test_a_pilot_taking_one_vehicle_drops_it_or_releases_all(on_takeover, taken):
    fleet = Fleet(on_takeover=on_takeover)
    fleet.run(1.0)
    fleet.bridge.engage(fleet.t)
    fleet.run(4.0, until=lambda: states(fleet, EngageState.ENGAGED))
    assert states(fleet, EngageState.ENGAGED)
    assert fleet.stacks[taken].request_mode(FlightMode.HOLD, fleet.t)  # a ground station's
    t_taken = fleet.t
    fleet.run(3.0)
    others = [i for i in range(4) if i != taken]
    assert fleet.bridge.taken_over() == [taken + 1] and fleet.links[taken].overridden
    assert fleet.uplink_of(taken, "SET_ATTITUDE_TARGET", since=t_taken + 0.1) == []
    assert fleet.stacks[taken].mode is FlightMode.HOLD
    assert sum(lk.counters.failsafes for lk in fleet.links) == 0
    out = fleet.ticks[-1].output
    if on_takeover == "drop":
        assert not out.live[taken] and out.live[others].all()  # out of the estimate
        for i in others:  # the others fly on
            assert fleet.links[i].engaged and fleet.stacks[i].mode is FlightMode.EXTERNAL
            assert fleet.uplink_of(i, "SET_ATTITUDE_TARGET", since=fleet.t - 0.5)
    else:
        assert fleet.bridge.released_all_for == taken + 1
        for i in others:
            assert fleet.links[i].engage_state is EngageState.RELEASED
            assert fleet.stacks[i].mode is FlightMode.HOLD


def test_engage_streams_every_vehicle_its_dialect_then_release_hands_all_back():
    fleet = Fleet()
    fleet.run(1.0)
    t_engage = fleet.t
    fleet.bridge.engage(t_engage)
    fleet.run(4.0, until=lambda: states(fleet, EngageState.ENGAGED))
    assert states(fleet, EngageState.ENGAGED)
    assert all(s.mode is FlightMode.EXTERNAL for s in fleet.stacks)
    fleet.run(3.0)
    t_release = fleet.t
    for i, (s, (_, personality)) in enumerate(zip(fleet.stacks, FLEET, strict=True)):
        sps = fleet.uplink_of(i, "SET_ATTITUDE_TARGET")
        times = np.array([t for t, _ in sps])
        span = times[-1] - times[0]
        assert (len(times) - 1) / span == pytest.approx(SETPOINT_HZ, rel=0.02)
        assert np.max(np.diff(times)) <= 1.5 / SETPOINT_HZ
        masks = {m.type_mask for _, m in sps}
        assert masks == ({128} if personality == "px4" else {7})  # rates | attitude, + thrust
        assert all(m.target_system == i + 1 for _, m in sps)
        assert s.status().setpoints_accepted >= 3.0 * SETPOINT_HZ
        assert s.status().failsafes == 0
        modes = [m for _, m in fleet.uplink_of(i, "COMMAND_LONG") if m.command == 176]
        assert all(m.param2 == (6.0 if personality == "px4" else 15.0) for m in modes)
    # a setpoint tick commands the swarm toward the source, not a hold of course
    out = fleet.ticks[-1].output
    assert out.status.value == "ok" and out.commanded.all() and fleet.ticks[-1].sent.all()
    to_source = np.asarray(SOURCE_NED_M) - out.centroid_ned_m
    assert float(out.m_d_ned @ to_source) / np.linalg.norm(to_source) > 0.8

    fleet.bridge.release(t_release)
    fleet.run(3.0, until=fleet.bridge.releasing_done)
    assert states(fleet, EngageState.RELEASED) and fleet.bridge.releasing_done()
    assert all(s.mode is FlightMode.HOLD for s in fleet.stacks)
    fleet.run(1.5)
    for i, s in enumerate(fleet.stacks):
        assert fleet.uplink_of(i, "SET_ATTITUDE_TARGET", since=t_release) == []
        assert s.mode is FlightMode.HOLD and s.status().failsafes == 0
        assert fleet.links[i].counters.failsafes == 0


def test_origin_is_the_first_vehicles_home_asked_for_when_it_is_not_streamed():
    fleet = Fleet(origin=None, home_stream=False)
    assert fleet.bridge.origin is None
    fleet.run(2.5, until=lambda: fleet.bridge.origin is not None)
    assert fleet.bridge.origin == fleet.endpoints[0].home
    asks = [m for _, m in fleet.uplink_of(0, "COMMAND_LONG") if m.command == 512]
    assert asks and all(int(m.param1) == message_id("HOME_POSITION") for m in asks)
    for i in range(1, 4):  # only the first vehicle's home is the origin
        assert all(m.command != 512 for _, m in fleet.uplink_of(i, "COMMAND_LONG"))
    fleet.run(0.5)
    assert all(st is not None for st in fleet.ticks[-1].states)


def test_no_setpoint_tick_before_the_origin_is_known():
    fleet = Fleet(origin=None, home_stream=False)
    fleet.bridge.engage(0.0)
    fleet.endpoints[0].set_rate_hz("HOME_POSITION", 0.0)
    fleet.bridge.links[0].request_message = lambda name: False  # nobody asks for it
    fleet.run(1.5)
    assert fleet.bridge.origin is None and fleet.ticks == []
    assert all(ep.counters.setpoints_received == 0 for ep in fleet.endpoints)


def test_a_vehicle_whose_telemetry_stops_gets_no_setpoint():
    fleet = Fleet()
    fleet.run(0.5)
    fleet.bridge.engage(fleet.t)
    fleet.run(4.0, until=lambda: states(fleet, EngageState.ENGAGED))
    assert states(fleet, EngageState.ENGAGED)
    t_cut = fleet.t
    fleet.cut[2] = True  # vehicle 3's downlink is lost
    fleet.run(2.0)
    timeout = fleet.links[2].timing.telemetry_timeout_s
    late = [t for t, _ in fleet.uplink_of(2, "SET_ATTITUDE_TARGET", since=t_cut)]
    assert late and max(late) <= t_cut + timeout + 1.0 / SETPOINT_HZ
    assert all(tick.states[2] is None for tick in fleet.ticks if tick.t_s > max(late))
    assert not fleet.ticks[-1].sent[2] and fleet.ticks[-1].sent[[0, 1, 3]].all()
    for i in (0, 1, 3):  # the others keep flying
        assert max(t for t, _ in fleet.uplink_of(i, "SET_ATTITUDE_TARGET")) >= fleet.t - 0.05
        assert fleet.stacks[i].mode is FlightMode.EXTERNAL
    # no setpoints and no proof of life: the vehicle falls back to hold, as it must
    assert fleet.stacks[2].mode is FlightMode.HOLD and fleet.stacks[2].status().failsafes == 1


def test_the_coordinator_must_have_one_aircraft_per_link():
    a, _ = memory_pair()
    links = [VehicleLink(a, "mem:1")]
    with pytest.raises(ValueError, match="coordinator has 4 aircraft, bridge 1 links"):
        SwarmBridge(links, Coordinator(CoordinatorConfig(n_aircraft=4)))


@pytest.mark.parametrize("call_hz", [100.0, 31.0, 24.0, 10.0])
def test_setpoint_ticks_keep_the_rate_and_never_burst(call_hz):
    """Stepped faster than the setpoint rate at jittered times, the ticks keep the setpoint rate;
    stepped slower, every step ticks once; two ticks are never closer than half a period."""
    a, _ = memory_pair()
    links = [VehicleLink(a, f"mem:{i}") for i in range(4)]
    bridge = SwarmBridge(links, Coordinator(CoordinatorConfig(n_aircraft=4)), origin=ORIGIN)
    rng = np.random.default_rng(3)
    t, times, calls = 0.0, [], 0
    while t < 10.0:
        calls += 1
        if bridge.step(t) is not None:
            times.append(t)
        assert bridge.next_setpoint_t_s > t
        t += (1.0 / call_hz) * rng.uniform(0.8, 1.2)
    period = 1.0 / SETPOINT_HZ
    assert np.min(np.diff(times)) >= 0.5 * period - 1e-12
    if call_hz >= 2 * SETPOINT_HZ:
        assert len(times) == pytest.approx(10.0 * SETPOINT_HZ, abs=2)
    elif call_hz < SETPOINT_HZ / 1.2:
        assert len(times) == calls
    else:
        assert 0.6 * calls <= len(times) <= calls
