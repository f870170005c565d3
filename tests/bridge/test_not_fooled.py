"""The bridge cannot be fooled quietly: two vehicles with one system id on one link are refused by
name, and a link whose port another program took says so on the console within two seconds.
Real `python -m sitl.vehicle` processes over loopback UDP, the bridge's own `run`."""

from __future__ import annotations

import io
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from aircraft.fdm import Aircraft
from aircraft.flight_stack import FlightStack
from bridge.cli import BridgeConfig, main, run
from bridge.endpoint import VehicleEndpoint
from bridge.link import VehicleLink
from bridge.transport import memory_pair
from controllers.geodesy import GeodeticOrigin

REPO = Path(__file__).resolve().parents[2]
ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)
TWINS_PORT = 16220
STOLEN_PORT = 16221
SOURCE = "1500,800,-330"


def _vehicle(port: int, north_m: float) -> subprocess.Popen:
    p = subprocess.Popen(
        [sys.executable, "-m", "sitl.vehicle", "--instance", "0", "--north-m", str(north_m),
         "--connect", f"udpout:127.0.0.1:{port}", "--gcs-connect", "none"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert p.stdout.readline().startswith("vehicle 0 ready")
    return p


def _stop(procs) -> None:
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()


def test_two_vehicles_with_one_system_id_on_one_port_are_refused_by_name(capsys):
    procs = [_vehicle(TWINS_PORT, 0.0), _vehicle(TWINS_PORT, 500.0)]
    try:
        code = main(["--connect", f"udpin:127.0.0.1:{TWINS_PORT}", "--source-ned", SOURCE,
                     "--wait-s", "8", "--duration-s", "5", "--quiet"])  # fmt: skip
    finally:
        _stop(procs)
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err  # a run that failed, not input refused
    assert "a second vehicle with system id 1" in err and f"127.0.0.1:{TWINS_PORT}" in err


def test_two_autopilots_with_one_system_id_on_one_byte_stream_are_a_conflict():
    """On a link without addresses (a serial line, a router's TCP port) the two interleaved
    sequence counters give them away; the link is then never commanded."""
    stacks = [
        FlightStack(Aircraft("c172x", ORIGIN, (n, 0.0, -300.0), 0.0, 30.0), "px4")
        for n in (0.0, 400.0)
    ]
    eps = [VehicleEndpoint(s, 1, home=ORIGIN) for s in stacks]
    vehicle_end, bridge_end = memory_pair()
    link = VehicleLink(bridge_end, "serial:/dev/ttyUSB0")
    for k in range(90):  # the second one was up 1.5 s earlier: its counter runs ahead
        eps[1].poll(k / 60.0)
    for k in range(90, 300):
        t = k / 60.0
        for s, ep in zip(stacks, eps, strict=True):
            s.run_until(t)
            for f in ep.poll(t):
                vehicle_end.send(f)
        link.poll(t)
        link.update(t)
        if link.conflict:
            break
    assert link.conflict and "two autopilots with system id 1" in link.conflict
    assert not link.wants_setpoints
    link.engage(t)
    link.update(t)
    assert not link.wants_setpoints and link.engage_reason == link.conflict


def test_one_vehicle_alone_is_no_conflict():
    stack = FlightStack(Aircraft("c172x", ORIGIN, (0.0, 0.0, -300.0), 0.0, 30.0), "px4")
    ep = VehicleEndpoint(stack, 1, home=ORIGIN)
    vehicle_end, bridge_end = memory_pair()
    link = VehicleLink(bridge_end, "mem:1")
    for k in range(1, 600):
        t = k / 60.0
        stack.run_until(t)
        for f in ep.poll(t):
            vehicle_end.send(f)
        link.poll(t)
    assert link.conflict is None and link.counters.messages > 500


def test_a_port_another_program_took_is_reported_within_two_seconds():
    proc = _vehicle(STOLEN_PORT, 0.0)
    out = io.StringIO()
    stop = threading.Event()
    cfg = BridgeConfig(
        connect=(f"udpin:127.0.0.1:{STOLEN_PORT}",),
        source_ned_m=(1500.0, 800.0, -330.0),
        duration_s=20.0,
        wait_s=8.0,
    )
    result = {}
    runner = threading.Thread(target=lambda: result.update(run(cfg, stop=stop, out=out)))
    thief = None
    try:
        runner.start()
        t0 = time.monotonic()
        while "watching only" not in out.getvalue() and time.monotonic() - t0 < 15:
            time.sleep(0.05)
        assert "watching only" in out.getvalue()
        time.sleep(0.5)
        # as pymavlink's udpin (and so MAVProxy) binds: SO_REUSEADDR, the last bound socket
        # takes the unicast datagrams
        thief = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        thief.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        thief.bind(("127.0.0.1", STOLEN_PORT))
        t_stolen = time.monotonic()
        said = None
        while time.monotonic() - t_stolen < 3.0:
            if f"another program is bound to UDP port {STOLEN_PORT}" in out.getvalue():
                said = time.monotonic() - t_stolen
                break
            time.sleep(0.02)
        assert said is not None, out.getvalue()
        assert said < 2.0
        assert "(system 1): no traffic for" in out.getvalue()
    finally:
        stop.set()
        runner.join(timeout=20)
        if thief is not None:
            thief.close()
        _stop([proc])
    if thief is None:
        pytest.fail("the bridge never started flying")


def _session_against(extra_params, **cfg_kw):
    """`bridge.cli.run` against one real vehicle (JSBSim, flight stack, endpoint) on an
    in-memory link, stepped by the session's own sleeps on a simulated clock."""
    stack = FlightStack(Aircraft("c172x", ORIGIN, (0.0, 0.0, -300.0), 0.0, 30.0), "px4")
    ep = VehicleEndpoint(stack, 1, home=ORIGIN, extra_params=extra_params)
    vehicle_end, bridge_end = memory_pair()
    clock = [0.0]

    def sleep(dt: float) -> None:
        t1 = clock[0] + dt
        stack.run_until(t1)
        for chunk in vehicle_end.recv():
            ep.receive(chunk, t1)
        for f in ep.poll(t1):
            vehicle_end.send(f)
        clock[0] = t1

    # one vehicle: engaged only with allow_too_few
    cfg = BridgeConfig(
        connect=("udpin:127.0.0.1:16222",), source_ned_m=(1500.0, 800.0, -330.0), wait_s=5.0,
        duration_s=4.0, allow_too_few=cfg_kw.get("engage", False), **cfg_kw,
    )  # fmt: skip
    return run(cfg, out=None, clock=lambda: clock[0], sleep=sleep, open_fn=lambda _url: bridge_end)


def test_the_stall_envelope_comes_from_the_airframe_the_vehicle_publishes():
    from sitl.description import airframe_params

    s = _session_against(airframe_params("c172x", "px4"), engage=True, min_height_m=100.0)
    # 22 m/s stall, n_max 1.8, stall lift fraction 0.7
    assert s["stall_ref_airspeed_mps"] == pytest.approx(22.0 * (1.8 / 0.7) ** 0.5)
    assert s["min_height_m"] == 100.0 and s["engaged"] == [1]


def test_engaging_a_vehicle_that_publishes_no_stall_airspeed_is_refused_by_name():
    from bridge.errors import BridgeError

    with pytest.raises(BridgeError, match="system 1.*publishes no FW_AIRSPD_STALL"):
        _session_against((), engage=True, min_height_m=100.0)
    s = _session_against((), engage=True, min_height_m=100.0, no_stall_envelope=True)
    assert s["stall_ref_airspeed_mps"] is None and s["engaged"] == [1]


def test_a_port_taken_before_the_bridge_hears_anything_is_named():
    from bridge.errors import BridgeError
    from bridge.transport import open_transport

    thief = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    thief.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)

    def open_then_steal(url: str):
        tr = open_transport(url)
        thief.bind(("127.0.0.1", STOLEN_PORT + 2))  # bound after the bridge: it takes the port
        return tr

    cfg = BridgeConfig(connect=(f"udpin:127.0.0.1:{STOLEN_PORT + 2}",),
                       source_ned_m=(1500.0, 800.0, -330.0), wait_s=1.0)  # fmt: skip
    try:
        with pytest.raises(BridgeError, match="another program is bound to UDP port 16223"):
            run(cfg, out=None, open_fn=open_then_steal)
    finally:
        thief.close()


def test_the_airframe_sets_the_bridges_limits_and_a_vehicle_without_a_stall_flies_its():
    # --airframe aerosonde: its table's limits; the vehicle publishes no stall airspeed, so the
    # envelope comes from the catalogue's (16 m/s) instead of a refusal
    s = _session_against((), engage=True, min_height_m=100.0, airframe="aerosonde")
    assert s["airframe"] == "aerosonde" and s["airspeed_mps"] == 25.0
    assert s["stall_ref_airspeed_mps"] == pytest.approx(16.0 * (2.0 / 0.8) ** 0.5)
    assert s["bank_max_deg"] == pytest.approx(45.0) and s["engaged"] == [1]


def test_published_bank_limit_and_minimum_airspeed_narrow_the_bridges():
    from controllers.types import ParamSpec

    published = (
        ParamSpec("FW_AIRSPD_STALL", 22.0, 22.0, 22.0, "stall"),
        ParamSpec("FW_R_LIM", 30.0, 30.0, 30.0, "bank limit"),
        ParamSpec("FW_AIRSPD_MIN", 25.0, 25.0, 25.0, "minimum airspeed"),
    )
    s = _session_against(published, engage=True, min_height_m=100.0)
    assert s["airframe"] == "c172x"
    assert s["bank_max_deg"] == pytest.approx(30.0)  # below the catalogue's 40
    # raised from the catalogue's 24 m/s, within the band below the commanded 30 m/s
    assert s["v_min_mps"] == pytest.approx(25.0)
    # --bank-max-deg is the user's word: a published limit does not override it
    s = _session_against(published, engage=True, min_height_m=100.0, bank_max_deg=35.0)
    assert s["bank_max_deg"] == pytest.approx(35.0)
    # what the stand-in vehicle publishes: its own bank limit 45 deg, wider than the bridge's 40
    from sitl.description import airframe_params

    s = _session_against(airframe_params("c172x", "px4"), engage=True, min_height_m=100.0)
    assert s["bank_max_deg"] == pytest.approx(40.0) and s["v_min_mps"] == pytest.approx(24.0)
