"""Who a UDP link's vehicle is, decided from frames that pass the CRC (and, with a key, the
signature): a forged header from another port is counted and ignored; a second autopilot with
the vehicle's system id that keeps talking while the vehicle does is a conflict; the vehicle
lost and heard again from a new port is its restart, engaged again.

Real UDP sockets on loopback and real pymavlink frames; the end-to-end tests run real
`python -m sitl.vehicle` processes (JSBSim), `python -m bridge --engage` and
`python -m sitl.swarm --realtime` as commands.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

from bridge.link import CONFLICT_HEARTBEATS, VehicleLink
from bridge.mavlink import MavlinkStream
from bridge.signing import signing_timestamp
from bridge.transport import open_transport

REPO = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(REPO))
# a PX4 fixed-wing in HOLD (AUTO.LOITER)
HEARTBEAT = dict(type=1, autopilot=12, base_mode=0x81, custom_mode=(4 << 16) | (3 << 24),
                 system_status=4, mavlink_version=3)  # fmt: skip
FORGED_HEADER = bytes.fromhex("fd09000000020100 0000".replace(" ", ""))
"""The issue's datagram: a bare MAVLink 2 HEARTBEAT header of system 2, component 1, no payload,
no CRC."""
KEY = bytes(range(32))
REALTIME_BASE_PORT = 17020  # sitl.swarm --realtime: vehicles send to 17020..17023
BRIDGE_BASE_PORT = 17030  # python -m bridge: vehicles send to 17030..17033


def _socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _signed(sysid: int, key: bytes, unix_s: float) -> MavlinkStream:
    st = MavlinkStream(sysid, 1)
    st.enable_signing(key, signing_timestamp(unix_s))
    return st


def _poll(link: VehicleLink, t_s: float) -> None:
    time.sleep(0.02)  # loopback delivery is immediate; this only yields the CPU
    link.poll(t_s)


# --- the link on real sockets ------------------------------------------------------------------


def test_forged_unsigned_replayed_and_wrongly_signed_heartbeats_are_counted_not_a_vehicle():
    tr = open_transport("udpin:127.0.0.1:0")
    addr = ("127.0.0.1", tr.local_address[1])
    vehicle, forger = _socket(), _socket()
    now = time.time()
    bridge_stream = _signed(200, KEY, now)
    link = VehicleLink(tr, "udp", stream=bridge_stream, expected_sysid=2)
    mine = _signed(2, KEY, now)
    try:
        t = 0.0
        captured = mine.encode("HEARTBEAT", HEARTBEAT)
        vehicle.sendto(captured, addr)
        _poll(link, t)
        assert tr.peer == vehicle.getsockname()
        bad = [
            FORGED_HEADER,  # header only (the issue's)
            MavlinkStream(2, 1).encode("HEARTBEAT", HEARTBEAT),  # CRC right, unsigned
            _signed(2, bytes(32), now + 1).encode("HEARTBEAT", HEARTBEAT),  # another key
            captured,  # the vehicle's own frame, replayed from another port
        ]
        for _ in range(6):  # the vehicle keeps talking; the forger sends each again and again
            t += 0.5
            vehicle.sendto(mine.encode("HEARTBEAT", HEARTBEAT), addr)
            for frame in bad:
                forger.sendto(frame, addr)
            _poll(link, t)
        assert link.conflict is None, link.conflict
        assert link.counters.forged_datagrams == link.counters.foreign_datagrams == 6 * len(bad)
        assert link.forged_from == forger.getsockname()
        assert tr.peer == vehicle.getsockname() and link.restarts == []
        assert link.counters.heartbeats_received == 7
    finally:
        for s in (tr, vehicle, forger):
            s.close()


def test_a_second_signed_autopilot_talking_with_the_vehicle_is_a_conflict_by_name():
    tr = open_transport("udpin:127.0.0.1:0")
    addr = ("127.0.0.1", tr.local_address[1])
    first, second = _socket(), _socket()
    now = time.time()
    link = VehicleLink(tr, "udp", stream=_signed(200, KEY, now), expected_sysid=2)
    a, b = _signed(2, KEY, now), _signed(2, KEY, now + 30)  # (its clock runs ahead)
    try:
        t = 0.0
        first.sendto(a.encode("HEARTBEAT", HEARTBEAT), addr)
        _poll(link, t)
        for _ in range(CONFLICT_HEARTBEATS):
            t += 1.0
            first.sendto(a.encode("HEARTBEAT", HEARTBEAT), addr)
            _poll(link, t)
            assert link.conflict is None  # (not before the second one's)
            second.sendto(b.encode("HEARTBEAT", HEARTBEAT), addr)
            _poll(link, t + 0.1)
        assert link.conflict is not None
        host, port = second.getsockname()
        assert f"a second vehicle with system id 2 sends to udp from {host}:{port}" in link.conflict
        assert f"still sends from {host}:{first.getsockname()[1]}" in link.conflict
        assert link.restarts == [] and tr.peer == first.getsockname()
    finally:
        for s in (tr, first, second):
            s.close()


def test_the_vehicle_lost_and_heard_from_a_new_port_is_its_restart():
    tr = open_transport("udpin:127.0.0.1:0")
    addr = ("127.0.0.1", tr.local_address[1])
    old, new = _socket(), _socket()
    link = VehicleLink(tr, "udp", expected_sysid=2)
    try:
        t = 0.0
        offboard = dict(HEARTBEAT, custom_mode=6 << 16)
        for _ in range(3):
            old.sendto(MavlinkStream(2, 1).encode("HEARTBEAT", offboard), addr)
            _poll(link, t)
            t += 1.0
        assert link.mode_name == "OFFBOARD" and not link.silent(t - 1.0)
        # the old process is gone; the new one speaks within the heartbeat timeout: not yet
        t += 1.0
        boot = MavlinkStream(2, 1)
        new.sendto(boot.encode("HEARTBEAT", HEARTBEAT), addr)
        _poll(link, t)
        assert link.silent(t) and link.restarts == [] and link.conflict is None
        t += 1.5  # silent past the heartbeat timeout (3 s)
        new.sendto(boot.encode("HEARTBEAT", HEARTBEAT), addr)
        _poll(link, t)
        assert link.conflict is None
        assert tr.peer == new.getsockname() and len(link.restarts) == 1
        r = link.restarts[0]
        assert r.old_address == old.getsockname() and r.new_address == new.getsockname()
        assert r.silent_s > link.timing.heartbeat_timeout_s and not r.engaged_again  # watching
        assert link.mode_name == "AUTO.LOITER"  # the new boot's mode, not a pilot's takeover
        assert not link.overridden and not link.silent(t)
        assert link.counters.forged_datagrams == 0
    finally:
        for s in (tr, old, new):
            s.close()


# --- the commands ------------------------------------------------------------------------------


def _vehicle(instance: int, port: int) -> subprocess.Popen:
    p = subprocess.Popen(
        [sys.executable, "-m", "sitl.vehicle", "--instance", str(instance),
         "--connect", f"udpout:127.0.0.1:{port}", "--gcs-connect", "none"],
        cwd=REPO, env=ENV, text=True, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    line = p.stdout.readline()
    assert f"vehicle {instance} ready" in line, line
    return p


def _stats(p: subprocess.Popen) -> dict:
    """SIGTERM a vehicle and read the stats line it prints at a clean stop."""
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
    try:
        out, _ = p.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        p.kill()
        out, _ = p.communicate()
    for line in out.splitlines():
        if line.startswith("stats "):
            return json.loads(line[6:])
    return {}


def test_bridge_engaged_goes_on_through_a_forged_header_and_a_vehicle_restart(tmp_path):
    """Four vehicles, `python -m bridge --engage`; a forged header to vehicle 1's port at 3 s;
    vehicle 2's process killed (by its pid) at about 8 s and started again with the same
    instance (its system id), from a new source port."""
    ports = [BRIDGE_BASE_PORT + i for i in range(4)]
    procs: list[subprocess.Popen] = []
    bridge = None
    summary = tmp_path / "bridge.json"
    try:
        procs = [_vehicle(i, port) for i, port in enumerate(ports)]
        args = [sys.executable, "-m", "bridge"]
        for port in ports:
            args += ["--connect", f"udpin:127.0.0.1:{port}"]
        args += ["--engage", "--min-height-m", "100", "--duration-s", "26",
                 "--source-ned", "800,1600,-330", "--summary", str(summary)]  # fmt: skip
        bridge = subprocess.Popen(args, cwd=REPO, env=ENV, text=True,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
        time.sleep(3.0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(FORGED_HEADER, ("127.0.0.1", ports[1]))
        time.sleep(5.0)
        killed = procs[1]
        os.kill(killed.pid, signal.SIGKILL)  # lost: no clean stop
        killed.wait(timeout=10)
        time.sleep(1.0)
        procs[1] = _vehicle(1, ports[1])
        out, err = bridge.communicate(timeout=90)
    finally:
        if bridge is not None and bridge.poll() is None:
            bridge.kill()
            bridge.communicate()
        stats = [_stats(p) for p in procs]
    assert bridge.returncode == 0, err
    assert "Traceback" not in err
    s = json.loads(summary.read_text())
    assert s["error"] is None and s["exit_code"] == 0 and s["released"] == [1, 2, 3, 4]
    # the forged header: counted, nothing else
    assert s["forged_datagrams"]["2"] == 1
    assert sum(s["forged_datagrams"].values()) == 1
    assert re.search(r"\(system 2\): a datagram from 127\.0\.0\.1:\d+ with no valid MAVLink "
                     r"frame \(CRC\) ignored", out)  # fmt: skip
    # the restart: said, recorded, engaged again, and setpoints to the new process
    m = re.search(r"system 2 restarted \(new address 127\.0\.0\.1:(\d+), silent [\d.]+ s, at t "
                  r"[\d.]+ s\): engaging again", out)  # fmt: skip
    assert m, out
    (r,) = s["restarts"]["2"]
    assert r["engaged_again"] and r["new_address"] == f"127.0.0.1:{m.group(1)}"
    assert set(s["restarts"]) == {"2"}
    assert out.count("(system 2) engaged (OFFBOARD)") == 2
    modes_after = [name for t, name in s["mode_changes"]["2"] if t >= r["t_s"]]
    assert modes_after == ["AUTO.LOITER", "OFFBOARD", "AUTO.LOITER"]  # new boot, ours, released
    assert stats[1]["sysid"] == 2 and stats[1]["setpoints_received"] > 20 * 8
    assert all(st["setpoints_received"] > 20 * 20 for k, st in enumerate(stats) if k != 1)
    # while it was down it was shown silent, not OFFBOARD
    assert any("1 silent" in ln and "3 OFFBOARD" in ln for ln in out.splitlines())
    assert "a second vehicle" not in out + err


def test_realtime_swarm_signed_ignores_a_forged_header_and_keeps_commanding_the_aircraft(tmp_path):
    key = tmp_path / "key"
    key.write_bytes(KEY)
    out_dir = tmp_path / "run"
    p = subprocess.Popen(
        [sys.executable, "-m", "sitl.swarm", "--realtime", "--n", "4", "--t-end-s", "20",
         "--base-port", str(REALTIME_BASE_PORT), "--gcs-port", "0", "--signing-key", str(key),
         "--out", str(out_dir), "--no-plot", "--quiet"],
        cwd=REPO, env=ENV, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        tlog = out_dir / "2.tlog"  # written from the bridge's first message of vehicle 2 on
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not (tlog.exists() and tlog.stat().st_size):
            time.sleep(0.2)
        time.sleep(4.0)  # the bridge engaged them
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(FORGED_HEADER, ("127.0.0.1", REALTIME_BASE_PORT + 1))
        out, err = p.communicate(timeout=90)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 0, err
    s = json.loads((out_dir / "summary.json").read_text())
    link = s["links"]["2"]
    assert link["forged_datagrams"] == 1 and link["foreign_datagrams"] == 1
    assert link["restarts"] == 0
    assert s["lost"] == [] and s["taken_over_by_pilot"] == {}
    # still commanded to the end: as many setpoints as the others (their median: one that was
    # engaged a few ticks earlier under load is no reference), all taken by the vehicle
    sent = s["setpoints_sent"]
    assert sent["2"] >= 0.95 * statistics.median(v for k, v in sent.items() if k != "2")
    assert s["setpoints_received"]["2"] == sent["2"]
    assert link["vehicle"]["signature_errors"] == 0
