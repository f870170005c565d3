"""The parts of a per-aircraft real-time run that need no flight: the mesh relay between node
processes (sitl/radio_relay.py: the radio applied to real datagrams on loopback, the sender
known by its socket, the range from the positions the runner gives), the node's command line
(`python -m bridge --node`: the coordinator it builds is the scenario's, refusals name the
option), and the record a node writes of its own row."""

from __future__ import annotations

import dataclasses
import math
import socket
import time

import numpy as np
import pytest

from bridge import node_cli
from bridge.mesh_codec import MeshLink
from controllers.dynamic_consensus import ACK_DEPTH, MeshState
from sitl import radio_relay
from sitl.radio import RadioConfig
from sitl.radio_relay import RadioRelay
from sitl.realtime import node_command
from sitl.scenario import SwarmScenario
from sitl.wiring import coordinator_config_for, limits_for

FRAME = b"\xfd" + bytes(149)


class Nodes:
    """n node-side sockets, each sending to its own relay socket."""

    def __init__(self, relay: RadioRelay) -> None:
        self.relay = relay
        self.socks = []
        for port in relay.ports:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.connect(("127.0.0.1", port))
            s.setblocking(False)
            self.socks.append(s)

    def send(self, i: int, data: bytes) -> None:
        self.socks[i].send(data)

    def recv(self, i: int) -> list[bytes]:
        out = []
        while True:
            try:
                out.append(self.socks[i].recv(4096))
            except BlockingIOError:
                return out

    def close(self) -> None:
        for s in self.socks:
            s.close()


def _settle() -> None:
    time.sleep(0.02)  # loopback datagrams arrive within microseconds; leave them a margin


@pytest.fixture
def mesh():
    made = []

    def make(n=3, **cfg):
        values = dict(comm_range_m=100.0, mesh_drop_rate=0.0, mesh_latency_ms=0.0)
        values.update(cfg)
        relay = RadioRelay(n, RadioConfig(**values), np.random.default_rng(0))
        nodes = Nodes(relay)
        made.append((relay, nodes))
        return relay, nodes

    yield make
    for relay, nodes in made:
        nodes.close()
        relay.close()


def line(*north_m) -> np.ndarray:
    return np.array([[x, 0.0, 0.0] for x in north_m])


@pytest.mark.skipif(radio_relay.SO_TIMESTAMPNS is None, reason="kernel timestamps are Linux's")
def test_relay_sends_a_frame_through_the_radio_when_it_arrived_not_when_read(mesh):
    """Eleven frames from one node 0.05 s of wall time apart (0.1 s of the run's time at speedup
    2), read by the relay in one pump at the end: the radio sees them when they arrived, 0.1 s
    apart, so its cap of 10 a second lets all eleven through; stamped at the pump's time they
    were eleven at once and the cap dropped one."""
    for stamped in (True, False):
        relay, nodes = mesh(2)
        nodes.send(1, b"x")  # node 1 speaks, so the relay knows where it listens
        epoch = time.time()
        if stamped:
            relay.set_clock(epoch, 2.0)
        for _ in range(11):
            nodes.send(0, FRAME)
            time.sleep(0.05)
        t_pump = (time.time() - epoch) * 2.0
        relay.pump(t_pump, line(0.0, 10.0))
        c = relay.node_counters(0)
        if stamped:
            assert relay.stamped == 12 and c["tx_msgs"] == 11 and c["dropped_rate"] == 0
            times = [t for t, _ in relay.radio._tx[0].events]
            assert np.diff(times) == pytest.approx([0.1] * 9, abs=0.04)  # the last 1 s
            assert t_pump - 0.1 - 0.04 < times[-1] <= t_pump
        else:
            assert relay.stamped == 0 and c["tx_msgs"] == 10 and c["dropped_rate"] == 1


def test_relay_delivers_by_true_range_and_sender_socket(mesh):
    relay, nodes = mesh(3)
    for i in range(3):  # every node speaks once so the relay knows where it listens
        nodes.send(i, bytes([i]))
    _settle()
    relay.pump(0.0, line(0.0, 1000.0, 2000.0))  # all out of range: nothing delivered
    _settle()
    assert [nodes.recv(i) for i in range(3)] == [[], [], []]
    # node 0's frame: 1 is within 100 m, 2 is not (the positions given, whatever the frame says)
    nodes.send(0, FRAME)
    _settle()
    assert relay.pump(0.1, line(0.0, 99.0, 101.0)) == 1
    _settle()
    assert [nodes.recv(i) for i in range(3)] == [[], [FRAME], []]
    c = relay.node_counters(0)
    assert c["tx_msgs"] == 2 and c["tx_bytes"] == 1 + len(FRAME)
    assert relay.node_counters(1)["rx_msgs"] == 1
    assert c["lost_range"] == 2 + 1  # the first datagram to both, the frame to 2


def test_relay_holds_a_frame_for_its_latency_in_run_time(mesh):
    relay, nodes = mesh(2, mesh_latency_ms=50.0)
    nodes.send(1, b"x")
    nodes.send(0, FRAME)
    _settle()
    pos = line(0.0, 10.0)
    relay.pump(1.0, pos)
    _settle()
    assert nodes.recv(1) == []  # sent at 1.0 s: due at 1.05 s of the run's time
    relay.pump(1.049, pos)
    _settle()
    assert nodes.recv(1) == []
    relay.pump(1.05, pos)
    _settle()
    assert nodes.recv(1) == [FRAME]


def test_relay_caps_a_nodes_rate_per_second_of_run_time(mesh):
    relay, nodes = mesh(2, mesh_rate_hz=10.0, mesh_bandwidth_bps=1e9)
    nodes.send(1, b"x")
    pos = line(0.0, 10.0)
    for k in range(15):  # 15 frames within 0.7 s: the 11th to 15th are over the 10 a second
        nodes.send(0, FRAME)
        _settle() if k == 14 else None
        relay.pump(0.05 * k, pos)
    _settle()
    relay.pump(0.8, pos)
    _settle()
    assert len(nodes.recv(1)) == 10
    assert relay.node_counters(0)["dropped_rate"] == 5


def test_relay_drops_datagrams_from_another_address(mesh):
    relay, nodes = mesh(2)
    nodes.send(0, FRAME)
    nodes.send(1, b"x")
    _settle()
    relay.pump(0.0, line(0.0, 10.0))
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        intruder.sendto(b"forged", ("127.0.0.1", relay.ports[0]))  # to node 0's socket
        _settle()
        relay.pump(0.2, line(0.0, 10.0))
        _settle()
    finally:
        intruder.close()
    assert relay.foreign.tolist() == [1, 0]
    assert nodes.recv(1) == [FRAME]  # the real frame, not the forged one


def test_relay_frames_survive_as_the_bytes_a_node_decodes(mesh):
    relay, nodes = mesh(2)
    state = MeshState(node=0, exchange=7, moments=np.arange(29, dtype=np.float32),
                      ref_cell=(1, -2, 0), heard=(0b10,) + (0,) * (ACK_DEPTH - 1))  # fmt: skip
    frame = MeshLink(0).encode(state)
    nodes.send(1, b"x")
    nodes.send(0, frame)
    _settle()
    relay.pump(0.0, line(0.0, 10.0))
    _settle()
    (got,) = MeshLink(1).decode(nodes.recv(1)[0])
    assert got.node == 0 and got.exchange == 7 and got.ref_cell == (1, -2, 0)
    np.testing.assert_array_equal(got.moments, state.moments)


def test_node_pacer_keeps_jittered_exchanges_within_the_radios_caps():
    """One exchange a slot, each sent at the first tick after its slot's start plus a random delay
    (a busy computer, up to 60 ms): straight to the radio some windows hold 11 frames and the radio
    drops them; through the node's pacer none is over the caps, none waits over half a slot, and
    a few are dropped (those that would have waited longer)."""
    from sitl.radio import Radio

    rng = np.random.default_rng(1)
    cfg = RadioConfig(comm_range_m=100.0, mesh_latency_ms=0.0)  # 10 a second, 1500 B/s
    pos = line(0.0, 10.0)
    frame = bytes(150)
    times = np.arange(300) / 10.0 + rng.uniform(0.0, 0.06, 300)
    bare = Radio(2, cfg, np.random.default_rng(0))
    for t in times:
        bare.send(t, 0, frame, pos)
    assert bare.counters["dropped_rate"][0] + bare.counters["dropped_bandwidth"][0] > 0
    paced = Radio(2, cfg, np.random.default_rng(0))
    pacer = node_cli.SendPacer(10.0, 1500.0)
    waits = []
    clock = np.round(np.arange(0.0, 31.0, 0.004), 6)  # the node's loop, every 4 ms
    k = 0
    for t in clock:
        while k < len(times) and times[k] <= t:
            pacer.offer(t, [frame])
            offered = t
            k += 1
        for f in pacer.take(t):
            assert paced.send(t, 0, f, pos)
            waits.append(t - offered)
    assert paced.counters["tx_msgs"][0] + pacer.dropped == 300 and pacer.dropped <= 10
    assert paced.counters["tx_msgs_per_s_max"][0] <= 10
    assert paced.counters["tx_bytes_per_s_max"][0] <= 1500
    assert pacer.held > 0 and max(waits) <= pacer.max_hold_s


def test_node_pacer_does_not_inherit_a_late_frame_s_lateness():
    """Frames late by 0-5 ms, and 3 % of them by 80 ms more (a node kept off the CPU): without a
    bound on the hold, each late frame's lateness passes to the frame a second after it, and to
    the one after that, until 40 % of all frames go over half a slot late; with the default
    bound (half a slot) only the late frames themselves are, at the cost of one frame dropped
    for each."""
    from sitl.radio import Radio

    n = 600
    rng = np.random.default_rng(1)
    delay = rng.uniform(0.0, 0.005, n) + np.where(rng.random(n) < 0.03, 0.08, 0.0)
    times = np.arange(n) / 10.0 + delay
    pos = line(0.0, 10.0)

    def fly(max_hold_s):
        radio = Radio(2, RadioConfig(comm_range_m=100.0), np.random.default_rng(0))
        pacer = node_cli.SendPacer(10.0, 1500.0, max_hold_s=max_hold_s)
        late, k = [], 0
        for t in np.round(np.arange(0.0, n / 10.0 + 1.0, 0.002), 6):  # the node's loop
            while k < n and times[k] <= t:
                pacer.offer(t, [k.to_bytes(2, "big") + bytes(148)])
                k += 1
            for f in pacer.take(t):
                assert radio.send(t, 0, f, pos)  # never over the radio's caps
                late.append(t - int.from_bytes(f[:2], "big") / 10.0)
        assert radio.counters["tx_msgs_per_s_max"][0] <= 10
        return np.array(late), pacer.dropped

    late_inf, dropped_inf = fly(math.inf)
    assert dropped_inf == 0 and (late_inf > 0.05).mean() > 0.3
    late, dropped = fly(None)
    assert (late > 0.05).sum() <= (delay > 0.05).sum()  # the late frames themselves at most
    assert 0 < dropped <= 2 * (delay > 0.05).sum()


def test_node_pacer_drops_a_frame_the_window_would_hold_past_half_a_slot():
    pacer = node_cli.SendPacer(10.0, 300.0)  # two 150-byte frames a second
    pacer.offer(0.0, [bytes(150), bytes(150), bytes(150)])
    assert len(pacer.take(0.0)) == 2  # the third fits at 1.0 s: its exchange would be long past
    assert pacer.dropped == 1 and pacer.queue == [] and pacer.next_t_s() == math.inf
    # a frame the window lets go within half a slot waits for it
    pacer = node_cli.SendPacer(10.0, 1500.0)
    for k in range(10):
        pacer.offer(k / 10.0, [bytes(150)])
        assert len(pacer.take(k / 10.0)) == 1
    pacer.offer(0.98, [bytes(150)])
    # the slot frees a window after the first frame of it went (at 0.0): 1 s and the margin
    assert pacer.take(0.98) == [] and pacer.next_t_s() == pytest.approx(pacer.window_s)
    assert pacer.take(1.0) == []  # on the dot of the 1 s: the radio could still count 11
    assert len(pacer.take(1.001)) == 1 and pacer.held == 1 and pacer.dropped == 0
    # one held a hair longer than half a slot is dropped, and the next goes on time
    pacer = node_cli.SendPacer(10.0, 1500.0)
    for k in range(10):
        pacer.offer(0.06 + k / 10.0 if k == 0 else k / 10.0, [bytes(150)])
        assert len(pacer.take(0.06 + k / 10.0 if k == 0 else k / 10.0)) == 1
    pacer.offer(1.0, [bytes(150)])  # fits at 1.06: 60 ms > 50 ms
    assert pacer.take(1.0) == [] and pacer.dropped == 1
    pacer.offer(1.1, [bytes(150)])  # its place in the window is free: it goes at once
    assert len(pacer.take(1.1)) == 1 and pacer.dropped == 1


# --- the node's command line -----------------------------------------------------------------


@pytest.mark.parametrize(
    "changes",
    [
        {},
        dict(airframe="c172x", airspeed_mps=30.0, min_height_m=120.0, ascent="paper"),
        dict(autopilot="ardupilot", field="virtual", mu_star_rad=0.3, desired_roll="level"),
        dict(separation_m=0.0, dispersion_floor_m2=0.0),
        dict(airframe="c172x", separation_m=45.0, dispersion_floor_m2=120.0),
        dict(bridges="per-aircraft", estimator="consensus", comm_range_m=400.0),
        dict(bridges="per-aircraft", estimator="consensus", cohesion_radius_m=0.0),
    ],
)
def test_node_command_builds_the_scenarios_coordinator_for_one_aircraft(changes):
    """What the runner's command line makes the node fly is what a lockstep node of the same
    scenario flies (sitl/wiring.py coordinator_config_for, one aircraft, the consensus)."""
    sc = SwarmScenario(**changes)
    argv = node_command(sc, 2, "udpout:127.0.0.1:9", "/tmp/none.jsonl")
    assert argv[1:4] == ["-m", "bridge", "--node"]
    args = node_cli.parser().parse_args(argv[4:])
    assert args.sysid == 3 and args.connect == f"udpin:127.0.0.1:{sc.base_port + 2}"
    assert (args.mesh_rate_hz, args.mesh_bandwidth_bps) == (sc.mesh_rate_hz, sc.mesh_bandwidth_bps)
    got = node_cli.node_coordinator_config(args)
    want = dataclasses.replace(
        coordinator_config_for(sc, limits_for(sc)), n_aircraft=1, estimator="consensus"
    )
    diff = {
        f.name: (getattr(got, f.name), getattr(want, f.name))
        for f in dataclasses.fields(want)
        if f.name != "consensus_rounds" and not _same(getattr(got, f.name), getattr(want, f.name))
    }
    assert diff == {}


def _same(a, b) -> bool:
    # mu* crosses the command line in degrees (an edge): equal to the last bits' rounding
    if isinstance(a, float) and isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-12)
    return a == b


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--sysid", "33"], "--sysid must be in 1..32"),
        (["--sysid", "0"], "--sysid must be in 1..32"),
        (["--mesh-rate-hz", "0"], "--mesh-rate-hz"),
        (["--speedup", "-1"], "--speedup"),
        (["--duration-s", "0"], "--duration-s"),
        (["--mesh", "bogus:1:2:3"], "--mesh"),
        (["--signing-key", "/nonexistent/key"], "--signing-key"),
        (["--field", "gaussian"], "--source-ned"),
        (["--airspeed-mps", "200"], "--airspeed-mps"),
        (["--cohesion-radius-m", "-5"], "--cohesion-radius-m"),
    ],
)
def test_node_command_refuses_bad_input_naming_the_option(argv, words, capsys, udp_port):
    base = {"--sysid": "1", "--connect": f"udpin:127.0.0.1:{udp_port}",
            "--mesh": "udpout:127.0.0.1:9"}  # fmt: skip
    for k in range(0, len(argv), 2):
        base[argv[k]] = argv[k + 1]
    flat = [x for kv in base.items() for x in kv]
    assert node_cli.main(flat) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_record_row_is_row_zero_of_the_output_with_the_series_names():
    from controllers.coordinator import Coordinator

    sc = SwarmScenario()
    cfg = dataclasses.replace(
        coordinator_config_for(sc, limits_for(sc)), n_aircraft=1, estimator="central"
    )
    out = Coordinator(cfg).step(0.0)  # nobody heard: NaN diagnostics, not commanded
    row = node_cli.record_row(1.5, out, {"reach": 3})
    assert row["t_s"] == 1.5 and row["reach"] == 3
    assert row["commanded"] is False and row["live"] is False
    assert row["mu_rad"] is None  # NaN is written as null
    assert len(row["rate_sp_frd_rps"]) == 3 and len(row["m_d_flown_ned"]) == 3
    assert row["thrust_sp"] == pytest.approx(float(out.thrust[0]))
    assert math.isfinite(row["thrust_sp"])


# --- the series of a per-aircraft real-time run ------------------------------------------------


def test_series_takes_each_nodes_row_at_or_before_the_instant_and_the_truth_from_the_watch():
    from sitl.realtime import NODE_ROW_MAX_AGE_S, _nodes_series
    from sitl.wiring import RunLog

    sc = SwarmScenario(n=4, bridges="per-aircraft", estimator="consensus", comm_range_m=150.0)
    runlog = RunLog(sc)
    pos = np.array([[0.0, 0, -300], [100.0, 0, -300], [0.0, 100, -300], [1000.0, 0, -400]])
    vel, R, V = np.zeros((4, 3)), np.tile(np.eye(3), (4, 1, 1)), np.full(4, 25.0)
    watched = [(1.0, pos, vel, R, V), (2.0, pos, vel, R, V)]

    def row(t, m, hold=False, mu=0.1):
        return dict(t_s=t, mu_rad=mu, commanded=True, hold_each=hold, m_d_estimate_ned=m,
                    neighbours=2, reach=3)  # fmt: skip

    north, east = [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]
    rows = [
        [row(0.9, north, mu=0.1), row(1.1, north, mu=0.9)],  # at 1.0 s: the 0.9 s row
        [row(1.0, east)],  # exactly at the instant: taken; at 2.0 s it is 1 s old: not
        [row(0.2, north)],  # 0.8 s old at 1.0 s: too old
        [row(1.0, [-1.0, 0.0, 0.0], hold=True)],  # holding: its estimate is not followed
    ]
    assert 0.8 > NODE_ROW_MAX_AGE_S
    _nodes_series(runlog, sc, watched, rows)
    s = runlog.rec.arrays()
    assert s["commanded"][0].tolist() == [True, True, False, True]
    assert s["mu_rad"][0, 0] == pytest.approx(0.1)
    assert s["commanded"][1].tolist() == [False] * 4  # the newest rows are 0.9 s old or more
    assert np.isnan(s["mu_rad"][1, 0])
    assert s["neighbours"][0].tolist() == [2, 2, 0, 2]
    assert s["hold_each"][0].tolist() == [False, False, True, True]
    # the swarm's columns from the watched positions, not from any node
    np.testing.assert_allclose(s["centroid_ned_m"][0], pos.mean(axis=0))
    assert s["n_components"][0] == 2 and not s["graph_connected"][0]  # aircraft 4 is 900 m off
    # north against east; the holding aircraft's south is in no spread and no mean
    assert s["m_d_spread_rad"][0] == pytest.approx(math.pi / 2)
    assert s["m_d_spread_rad"][1] == 0.0  # one estimate left
    np.testing.assert_allclose(s["m_d_ned"][0], np.array([1.0, 1.0, 0.0]) / math.sqrt(2))
