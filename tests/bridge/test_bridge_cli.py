"""`python -m bridge` end to end: four `python -m sitl.vehicle` processes (JSBSim aircraft, two PX4
and two ArduPilot personalities) over real UDP on 127.0.0.1, real time, and the bridge as a
process of its own (or `main()` in this process for the quick error cases).

Between every vehicle and the bridge sits a relay of this test's (vehicle -> 1510x -> relay ->
1511x -> bridge, and back) that decodes what crosses, so what the bridge sent and what the
vehicles' HEARTBEATs said is checked independently of the bridge's own summary.
"""

from __future__ import annotations

import json
import math
import os
import queue
import selectors
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from bridge import dialects
from bridge.cli import main
from bridge.mavlink import MavlinkStream
from controllers.types import FlightMode

REPO = Path(__file__).resolve().parents[2]
VEHICLE_BASE_PORT = 15100  # vehicle i sends here (the relay)
BRIDGE_BASE_PORT = 15110  # the relay forwards here (the bridge listens)
SILENT_PORT = 15119  # nobody sends here
BUSY_PORT = 15118
# (north, east, height above the origin) m, personality: a deployment with a diagonal covariance
FLEET = [
    ((100.0, 100.0, 330.0), "px4"),
    ((100.0, -100.0, 270.0), "px4"),
    ((-100.0, 100.0, 270.0), "ardupilot"),
    ((-100.0, -100.0, 330.0), "ardupilot"),
]
SOURCE = "800,1600,-330"
FLIGHT_S = 20.0
HOLD = {
    "px4": dialects.PX4.custom_mode(FlightMode.HOLD),
    "ardupilot": dialects.ARDUPILOT.custom_mode(FlightMode.HOLD),
}
EXTERNAL = {
    "px4": dialects.PX4.custom_mode(FlightMode.EXTERNAL),
    "ardupilot": dialects.ARDUPILOT.custom_mode(FlightMode.EXTERNAL),
}
SUMMARY_KEYS = {
    "vehicles",
    "engaged",
    "duration_s",
    "setpoints_sent",
    "dist_centroid_start_m",
    "dist_centroid_end_m",
    "failsafes",
    "released",
}
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(REPO))


def url(i: int) -> str:
    return f"udpin:127.0.0.1:{BRIDGE_BASE_PORT + i}"


def connects(*indices: int) -> list[str]:
    return [a for i in indices for a in ("--connect", url(i))]


class Relay:
    """A UDP relay per vehicle that decodes both directions (a thread; loopback only)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.socks = []
        for i in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            s.bind(("127.0.0.1", VEHICLE_BASE_PORT + i))
            s.setblocking(False)
            self.socks.append(s)
        self.bridge_addr = [("127.0.0.1", BRIDGE_BASE_PORT + i) for i in range(n)]
        self.vehicle_addr: list[tuple[str, int] | None] = [None] * n
        self.up = [MavlinkStream(251, 1) for _ in range(n)]  # bridge -> vehicle
        self.down = [MavlinkStream(252, 1) for _ in range(n)]  # vehicle -> bridge
        self.setpoints: list[list[tuple[float, int]]] = [[] for _ in range(n)]  # (t, target)
        self.mode_commands: list[list[tuple[float, float, float]]] = [[] for _ in range(n)]
        self.heartbeats: list[list[tuple[float, int]]] = [[] for _ in range(n)]  # (t, custom)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="relay", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for s in self.socks:
            s.close()

    def _loop(self) -> None:
        sel = selectors.DefaultSelector()
        for i, s in enumerate(self.socks):
            sel.register(s, selectors.EVENT_READ, i)
        while not self._stop.is_set():
            for key, _ in sel.select(0.05):
                self._drain(key.data)

    def _drain(self, i: int) -> None:
        s = self.socks[i]
        for _ in range(1000):
            try:
                data, addr = s.recvfrom(65536)
            except BlockingIOError:
                return
            except OSError:  # an ICMP "port unreachable" from a bridge that has exited
                continue
            t = time.monotonic()
            if addr == self.bridge_addr[i]:
                for m in self.up[i].parse(data):
                    kind = m.get_type()
                    if kind == "SET_ATTITUDE_TARGET":
                        self.setpoints[i].append((t, m.target_system))
                    elif kind == "COMMAND_LONG" and m.command == 176:
                        self.mode_commands[i].append((t, m.param1, m.param2))
                target = self.vehicle_addr[i]
            else:
                self.vehicle_addr[i] = addr
                for m in self.down[i].parse(data):
                    if m.get_type() == "HEARTBEAT":
                        self.heartbeats[i].append((t, int(m.custom_mode)))
                target = self.bridge_addr[i]
            if target is not None:
                try:
                    s.sendto(data, target)
                except OSError:
                    pass

    def modes_since(self, i: int, t0: float) -> list[int]:
        """The vehicle's HEARTBEAT modes since t0, consecutive repeats merged."""
        out: list[int] = []
        for t, c in list(self.heartbeats[i]):
            if t >= t0 and (not out or out[-1] != c):
                out.append(c)
        return out

    def last_mode(self, i: int) -> int:
        return self.heartbeats[i][-1][1]

    def setpoints_since(self, i: int, t0: float) -> list[tuple[float, int]]:
        return [(t, tgt) for t, tgt in list(self.setpoints[i]) if t >= t0]


def _readline(stream, deadline: float) -> str:
    sel = selectors.DefaultSelector()
    sel.register(stream, selectors.EVENT_READ)
    try:
        while time.monotonic() < deadline:
            if sel.select(0.1):
                return stream.readline()
        return ""
    finally:
        sel.close()


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)
        for pipe in (p.stdout, p.stderr):
            if pipe:
                pipe.close()


@pytest.fixture(scope="module")
def swarm(tmp_path_factory):
    """The relay and four vehicle processes, up and heard by the relay; stopped at the end."""
    relay = Relay(len(FLEET))
    procs: list[subprocess.Popen] = []
    logs = tmp_path_factory.mktemp("vehicles")
    try:
        for i, ((n, e, h), personality) in enumerate(FLEET):
            cmd = [
                sys.executable, "-m", "sitl.vehicle", "--instance", str(i),
                "--connect", f"udpout:127.0.0.1:{VEHICLE_BASE_PORT + i}", "--gcs-connect", "none",
                "--north-m", str(n), "--east-m", str(e), "--alt-m", str(h),
                "--heading-deg", "0", "--airspeed-mps", "30", "--autopilot", personality,
            ]  # fmt: skip
            with open(logs / f"vehicle{i}.log", "w") as err:  # not a pipe that could fill
                procs.append(
                    subprocess.Popen(
                        cmd, cwd=REPO, env=ENV, text=True, stdout=subprocess.PIPE, stderr=err
                    )
                )
        deadline = time.monotonic() + 30.0
        for i, p in enumerate(procs):
            line = _readline(p.stdout, deadline)
            assert f"vehicle {i} ready" in line, f"vehicle {i} did not start: {line!r}"
        while time.monotonic() < deadline and not all(relay.heartbeats):
            time.sleep(0.05)
        assert all(relay.heartbeats), "not every vehicle is heard"
        yield relay
    finally:
        _stop(procs)
        relay.close()


def _bridge(args: list[str], timeout_s: float) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "bridge", *args],
        cwd=REPO, env=ENV, text=True, capture_output=True, timeout=timeout_s,
    )  # fmt: skip


# --- bad input, no vehicle needed ------------------------------------------------------------


def test_safety_nets_reach_the_coordinator_and_are_off_by_default():
    from bridge.cli import build_parser, config_from_args

    on = config_from_args(build_parser().parse_args(
        ["--connect", url(0), "--source-ned", SOURCE, "--min-height-m", "120",
         "--stall-ref-airspeed-mps", "33"])).coordinator_config()  # fmt: skip
    assert on.min_height_m == 120.0 and on.limits.n_ref_airspeed_mps == 33.0
    off = config_from_args(
        build_parser().parse_args(["--connect", url(0), "--source-ned", SOURCE])
    ).coordinator_config()
    assert off.min_height_m is None and off.limits.n_ref_airspeed_mps is None


def test_the_airframe_gives_every_limit_of_the_bridge():
    from bridge.cli import build_parser, config_from_args
    from controllers import guidance
    from controllers.airframes import load_airframe

    def config(*extra):
        args = ["--connect", url(0), "--source-ned", SOURCE, *extra]
        return config_from_args(build_parser().parse_args(args)).coordinator_config()

    for name in ("c172x", "aerosonde"):
        af = load_airframe(name)
        c = config("--airframe", name)
        expected = guidance.conversion_limits(af, stall_airspeed_mps=None)
        assert c.limits == expected and c.airspeed_cmd_mps == af.cruise_airspeed_mps
        assert c.airspeed_gains == guidance.airspeed_gains(af, af.cruise_airspeed_mps)
        assert c.v_min_mps == guidance.energy_settings(af, af.cruise_airspeed_mps)["v_min_mps"]
        assert c.alpha_limit_rad == af.alpha_limit_rad
    assert config() == config("--airframe", "c172x")  # the reference airframe by default
    narrow = config("--airframe", "aerosonde", "--bank-max-deg", "30", "--airspeed-mps", "20")
    assert narrow.limits.phi_max_rad == pytest.approx(math.radians(30.0))
    assert narrow.airspeed_gains.trim_thrust == pytest.approx(0.108)  # the table at 20 m/s
    assert config().ascent == "compensated" and config("--ascent", "paper").ascent == "paper"


def test_separation_and_dispersion_flags_reach_the_coordinator():
    from bridge.cli import build_parser, config_from_args
    from controllers.airframes import load_airframe
    from controllers.separation import DEFAULT_DISPERSION_FLOOR_M2

    def config(*extra):
        args = ["--connect", url(0), "--source-ned", SOURCE, *extra]
        return config_from_args(build_parser().parse_args(args)).coordinator_config()

    default = config()
    assert default.separation_m == load_airframe("c172x").guidance.separation_m == 30.0
    assert default.dispersion_floor_m2 == DEFAULT_DISPERSION_FLOOR_M2 > 0.0
    assert config("--airframe", "aerosonde").separation_m == 30.0
    given = config("--separation-m", "45", "--dispersion-floor-m2", "120")
    assert given.separation_m == 45.0 and given.dispersion_floor_m2 == 120.0
    off = config("--separation-m", "0", "--dispersion-floor-m2", "0")
    assert off.separation_m == 0.0 and off.dispersion_floor_m2 == 0.0


def test_an_unknown_ascent_form_is_refused_by_the_flag_and_the_config(capsys):
    from bridge.cli import BridgeConfig, BridgeConfigError

    with pytest.raises(SystemExit) as exit_:
        main(["--connect", url(0), "--source-ned", SOURCE, "--ascent", "gradient"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "--ascent" in err and "'gradient'" in err and "Traceback" not in err

    with pytest.raises(BridgeConfigError, match="--ascent must be one of paper, compensated"):
        BridgeConfig(connect=(url(0),), source_ned_m=(0.0, 0.0, -100.0), ascent="x").validate()


@pytest.mark.parametrize(
    "args, words",
    [
        (["--connect", "udpin:127.0.0.1:notaport"], ["udpin:127.0.0.1:notaport", "not a number"]),
        (["--connect", "bogus"], ["'bogus'", "unsupported connection string"]),
        (["--connect", url(0), "--connect", url(0)], ["given twice"]),
        (["--connect", url(0), "--field", "gaussian"], ["--source-ned"]),
        (["--connect", url(0), "--setpoint-hz", "5"], ["--setpoint-hz", "[20, 100]"]),
        (["--connect", url(0), "--min-height-m", "-5"], ["--min-height-m", ">= 0"]),
        (["--connect", url(0), "--engage"], ["--engage needs --min-height-m", "--no-height-floor"]),
        (
            [*connects(0, 1, 2), "--engage", "--no-height-floor"],
            ["--engage with 3 vehicle(s)", "needs at least 4 aircraft", "--allow-too-few"],
        ),
        (["--connect", url(0), "--allow-too-few"], ["--allow-too-few", "give --engage too"]),
        (["--connect", url(0), "--min-height-m", "50", "--no-height-floor"], ["contradict"]),
        (["--connect", url(0), "--stall-ref-airspeed-mps", "0"], ["--stall-ref-airspeed-mps"]),
        (["--connect", url(0), "--airframe", "rascal"], ["unknown airframe 'rascal'", "c172x"]),
        (["--connect", url(0), "--bank-max-deg", "50"], ["--bank-max-deg", "[5, 45]", "c172x"]),
        (["--connect", url(0), "--separation-m", "-1"], ["--separation-m", "[0, 1000] m", "-1"]),
        (["--connect", url(0), "--separation-m", "nan"], ["--separation-m", "nan"]),
        (
            ["--connect", url(0), "--dispersion-floor-m2", "2e6"],
            ["--dispersion-floor-m2", "[0, 1e+06] m^2", "2e+06"],
        ),
        (
            ["--connect", url(0), "--airframe", "aerosonde", "--airspeed-mps", "45"],
            ["--airspeed-mps 45", "aerosonde", "[18, 40]"],
        ),
    ],
)
def test_bad_input_is_refused_with_a_message_and_status_2(capsys, args, words):
    if "--field" not in args and "--source-ned" not in args:
        args = [*args, "--source-ned", SOURCE]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("bridge: error: ") and "Traceback" not in err
    for w in words:
        assert w in err


def test_a_connection_that_cannot_be_opened_is_named(capsys):
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", BUSY_PORT))
    try:
        assert main(["--connect", f"udpin:127.0.0.1:{BUSY_PORT}", "--source-ned", SOURCE]) == 2
    finally:
        holder.close()
    err = capsys.readouterr().err
    assert f"'udpin:127.0.0.1:{BUSY_PORT}'" in err and "already in use" in err
    # watching only: engaging was not asked for, so the message does not say none was
    assert "engaged" not in err and "Traceback" not in err


# --- with the vehicles ---------------------------------------------------------------------------


@pytest.mark.parametrize("engage", [True, False])
def test_a_vehicle_that_never_answers_is_named_and_nothing_is_engaged(
    swarm, capsys, tmp_path, engage
):
    """A timeout is a run that failed (exit status 1), not input refused (2); the message says
    that no vehicle was engaged only when engaging was asked for."""
    t0 = time.monotonic()
    out = tmp_path / "silent.json"
    silent = f"udpin:127.0.0.1:{SILENT_PORT}"
    args = [*connects(0), "--connect", silent, "--wait-s", "1.5", "--source-ned", SOURCE,
            "--summary", str(out)]  # fmt: skip
    if engage:
        args += ["--engage", "--no-height-floor", "--allow-too-few"]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert f"{silent}: no HEARTBEAT from an autopilot" in err and "within 1.5 s" in err
    assert ("no vehicle was engaged" in err) is engage and "Traceback" not in err
    assert err.count("bridge: error:") == 1
    s = json.loads(out.read_text())
    assert s["vehicles"] == [1, None] and s["engaged"] == [] and s["exit_code"] == 1
    assert swarm.setpoints_since(0, t0) == []
    assert [c for c in swarm.mode_commands[0] if c[0] >= t0] == []


def test_watching_prints_what_it_would_command_and_sends_no_setpoint(swarm, tmp_path):
    t0 = time.monotonic()
    out = tmp_path / "watch.json"
    args = [*connects(0, 1, 2, 3), "--field", "mavlink", "--source-ned", SOURCE,
            "--duration-s", "3", "--summary", str(out)]  # fmt: skip
    p = _bridge(args, timeout_s=30)
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    lines = p.stdout.splitlines()
    swarm_lines = [ln for ln in lines if ln.startswith("t ")]
    assert len(swarm_lines) >= 2
    # in words: the direction the law would fly, from how many aircraft; --field mavlink: the
    # readings
    assert "would fly the ascent direction m_d, heading " in swarm_lines[-1], p.stdout
    assert "estimated from 4 of 4 aircraft; sigma mean" in swarm_lines[-1]
    assert "2 AUTO.LOITER, 2 LOITER" in swarm_lines[-1]
    for sysid, (_, personality) in enumerate(FLEET, start=1):
        # watching prints what each vehicle would be commanded without --verbose
        mine = [ln for ln in lines if ln.startswith(f"  system {sysid} {personality} ")]
        assert len(mine) >= 2 and all("would command bank" in ln for ln in mine), p.stdout
        assert "thrust" in mine[-1] and "deg/s" in mine[-1]
        assert ("(sent as roll" in mine[-1]) is (personality == "ardupilot")
    assert "watching only: no setpoint is sent" in p.stdout
    for i, (_, personality) in enumerate(FLEET):
        assert swarm.setpoints_since(i, t0) == []
        assert [c for c in swarm.mode_commands[i] if c[0] >= t0] == []
        assert swarm.modes_since(i, t0) == [HOLD[personality]]
    s = json.loads(out.read_text())
    assert SUMMARY_KEYS <= set(s)
    assert s["vehicles"] == [1, 2, 3, 4] and s["engaged"] == [] and s["released"] == []
    assert s["setpoints_sent"] == {"1": 0, "2": 0, "3": 0, "4": 0}
    assert s["field"] == "mavlink" and s["swarm_status"].get("ok", 0) > 0
    assert 3.0 <= s["duration_s"] < 3.5


def test_engaged_bridge_flies_four_vehicles_toward_the_source_and_releases_them(swarm, tmp_path):
    t0 = time.monotonic()
    out = tmp_path / "fly.json"
    args = [*connects(0, 1, 2, 3), "--engage", "--min-height-m", "100",
            "--duration-s", str(FLIGHT_S), "--source-ned", SOURCE, "--field-scale-m", "1000",
            "--summary", str(out)]  # fmt: skip
    p = _bridge(args, timeout_s=FLIGHT_S + 40)
    t1 = time.monotonic()
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    s = json.loads(out.read_text())
    assert SUMMARY_KEYS <= set(s)
    keys = ["1", "2", "3", "4"]
    assert s["vehicles"] == [1, 2, 3, 4]
    assert s["engaged"] == [1, 2, 3, 4] and s["released"] == [1, 2, 3, 4]
    assert s["failsafes"] == dict.fromkeys(keys, 0)
    assert s["error"] is None and s["release_errors"] == [] and s["exit_code"] == 0
    assert FLIGHT_S <= s["duration_s"] < FLIGHT_S + 0.5
    assert s["dialects"] == {"1": "px4", "2": "px4", "3": "ardupilot", "4": "ardupilot"}
    # toward the source: the centroid's distance falls by hundreds of metres in 20 s at 30 m/s
    assert s["dist_centroid_end_m"] < s["dist_centroid_start_m"] - 250.0
    for k in keys:
        assert s["setpoint_rate_hz"][k] >= 20.0
        assert s["max_setpoint_gap_s"][k] < 0.25
        assert s["setpoints_sent"][k] >= 20.0 * (FLIGHT_S - 1.5)
    print("bridge's own setpoint rates, Hz:", s["setpoint_rate_hz"])
    print("centroid distance, m:", s["dist_centroid_start_m"], "->", s["dist_centroid_end_m"])

    rates = {}
    for i, (_, personality) in enumerate(FLEET):
        # What crossed the wire, seen by the relay.
        sps = swarm.setpoints_since(i, t0)
        times = np.array([t for t, _ in sps])
        assert {tgt for _, tgt in sps} == {i + 1}
        rates[i + 1] = round(float((len(times) - 1) / (times[-1] - times[0])), 2)
        assert rates[i + 1] >= 20.0 and np.max(np.diff(times)) < 0.5
        assert abs(len(sps) - s["setpoints_sent"][str(i + 1)]) <= 2
        cmds = [c for c in swarm.mode_commands[i] if c[0] >= t0]
        ext = [c for c in cmds if c[2] == (6.0 if personality == "px4" else 15.0)]
        hold = [c for c in cmds if c[2] == (4.0 if personality == "px4" else 12.0)]
        assert ext and hold and max(c[0] for c in ext) < min(c[0] for c in hold)
        if personality == "px4":  # more than a second of setpoints before OFFBOARD is asked
            assert ext[0][0] - times[0] >= 1.0
        assert max(times) < min(c[0] for c in hold) + 0.1  # no setpoint after the release
        # The vehicle's own HEARTBEATs: hold, the external mode for the whole flight, hold.
        assert swarm.modes_since(i, t0) == [HOLD[personality], EXTERNAL[personality],
                                            HOLD[personality]]  # fmt: skip
        assert swarm.last_mode(i) == HOLD[personality]
        assert swarm.heartbeats[i][-1][0] > t1 - 1.5  # still alive, and still in hold
    print("setpoint rates seen on the wire, Hz:", rates)
    for sysid, mode in ((1, "OFFBOARD"), (2, "OFFBOARD"), (3, "GUIDED"), (4, "GUIDED")):
        assert f"(system {sysid}) engaged ({mode})" in p.stdout
    assert p.stdout.count("released: HEARTBEAT shows") == 4
    swarm_lines = [ln for ln in p.stdout.splitlines() if ln.startswith("t ")]
    assert swarm_lines and all("flying the ascent direction m_d" in ln for ln in swarm_lines)
    assert "would command" not in p.stdout  # engaged, without --verbose: one line for the swarm


def test_a_refused_mode_change_is_named_and_the_engaged_vehicle_released(swarm, capsys, tmp_path):
    """Forced to the PX4 dialect, the ArduPilot vehicle (system 3) refuses DO_SET_MODE OFFBOARD
    (DENIED); the PX4 vehicle (system 1) asked at the same time is handed back to hold."""
    t0 = time.monotonic()
    out = tmp_path / "refused.json"
    args = [*connects(0, 2), "--dialect", "px4", "--engage", "--no-height-floor",
            "--allow-too-few", "--duration-s", "20", "--source-ned", SOURCE,
            "--summary", str(out)]  # fmt: skip
    assert main(args) == 1  # a run that failed
    err = capsys.readouterr().err
    assert f"{url(2)} (system 3): DO_SET_MODE OFFBOARD refused (DENIED)" in err, err
    assert "released system(s) 1" in err and "Traceback" not in err
    assert err.count("bridge: error:") == 1
    s = json.loads(out.read_text())
    assert s["released"] == [1] and s["exit_code"] == 1 and "DENIED" in s["error"]
    assert s["duration_s"] < 5.0
    assert swarm.last_mode(0) == HOLD["px4"]
    assert swarm.modes_since(2, t0) == [HOLD["ardupilot"]]  # never left LOITER
    assert [c[2] for c in swarm.mode_commands[2] if c[0] >= t0] == [6.0]  # asked once, no more
    # the PX4 vehicle was asked for OFFBOARD, then explicitly for hold
    assert [c[2] for c in swarm.mode_commands[0] if c[0] >= t0][-1] == 4.0


def test_sigterm_ends_the_run_and_releases_every_vehicle(swarm, tmp_path):
    t0 = time.monotonic()
    out = tmp_path / "term.json"
    args = [*connects(1, 3), "--engage", "--no-height-floor", "--allow-too-few",
            "--source-ned", SOURCE, "--summary", str(out)]  # fmt: skip
    p = subprocess.Popen(
        [sys.executable, "-m", "bridge", *args],
        cwd=REPO, env=ENV, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(ln) for ln in p.stdout], daemon=True)
    reader.start()
    try:
        seen: list[str] = []
        deadline = time.monotonic() + 25.0
        while sum("engaged (" in ln for ln in seen) < 2 and time.monotonic() < deadline:
            try:
                seen.append(lines.get(timeout=0.5))
            except queue.Empty:
                assert p.poll() is None, p.stderr.read()
        assert sum("engaged (" in ln for ln in seen) == 2, "".join(seen)
        # two vehicles: engaged only because --allow-too-few says so, and the note says what
        # they fly
        assert any("the law cannot run: 2 vehicles connected, the estimate needs 4" in ln
                   and "engaging anyway (--allow-too-few)" in ln for ln in seen), seen  # fmt: skip
        time.sleep(1.0)
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=15) == 0
    finally:
        _stop([p])
        reader.join(timeout=5)
    s = json.loads(out.read_text())
    assert s["engaged"] == [2, 4] and s["released"] == [2, 4]
    assert s["failsafes"] == {"2": 0, "4": 0}
    assert swarm.modes_since(1, t0)[-1] == HOLD["px4"]
    assert swarm.modes_since(3, t0)[-1] == HOLD["ardupilot"]
    assert EXTERNAL["px4"] in swarm.modes_since(1, t0)


# --- in this process: stand-in vehicles on in-memory links, on a simulated clock ---------------


def _session_with(starts, out=None, **cfg_kw) -> dict:
    """`bridge.cli.run` against one real stand-in vehicle per start (north, east, height above
    the origin; JSBSim, flight stack, endpoint) on in-memory links, stepped by the session's own
    sleeps on a simulated clock."""
    from aircraft.fdm import Aircraft
    from aircraft.flight_stack import FlightStack
    from bridge.cli import BridgeConfig, run
    from bridge.endpoint import VehicleEndpoint
    from bridge.transport import memory_pair
    from controllers.geodesy import GeodeticOrigin
    from sitl.description import airframe_params

    origin = GeodeticOrigin(47.397742, 8.545594, 488.0)
    vehicles, ends = [], {}
    for i, (n, e, h) in enumerate(starts):
        stack = FlightStack(Aircraft("c172x", origin, (n, e, -h), 0.0, 30.0), "px4")
        ep = VehicleEndpoint(
            stack, i + 1, home=origin, extra_params=airframe_params("c172x", "px4")
        )
        vehicle_end, bridge_end = memory_pair()
        vehicles.append((stack, ep, vehicle_end))
        ends[f"udpin:127.0.0.1:{17100 + i}"] = bridge_end  # names only: nothing is bound
    clock = [0.0]

    def sleep(dt: float) -> None:
        t1 = clock[0] + dt
        for stack, ep, end in vehicles:
            stack.run_until(t1)
            for chunk in end.recv():
                ep.receive(chunk, t1)
            for f in ep.poll(t1):
                end.send(f)
        clock[0] = t1

    cfg = BridgeConfig(connect=tuple(ends), source_ned_m=(2500.0, 1500.0, -450.0), wait_s=5.0,
                       **cfg_kw)  # fmt: skip
    return run(cfg, out=out, clock=lambda: clock[0], sleep=sleep, open_fn=ends.__getitem__)


FLAT = [(0.0, 0.0, 300.0), (150.0, 0.0, 300.0), (0.0, 150.0, 300.0), (150.0, 150.0, 300.0)]
"""Four aircraft at one height: a deployment with no vertical extent, which cannot span 3D."""


def test_engaging_a_deployment_the_law_cannot_fly_is_refused_with_nothing_sent():
    import io

    from bridge.errors import EXIT_ENGAGE_REFUSED, BridgeError

    out = io.StringIO()
    with pytest.raises(BridgeError) as err:
        _session_with(FLAT, out, engage=True, min_height_m=150.0, duration_s=5.0)
    e = err.value
    assert e.exit_code == EXIT_ENGAGE_REFUSED == 3
    assert str(e).startswith("--engage refused, nothing was sent: the law cannot run: the 4 "
                             "aircraft lie too close to one plane or line to span 3D")  # fmt: skip
    assert "--allow-too-few engages anyway" in str(e) and "no vehicle was engaged" in str(e)
    s = e.summary
    assert s["exit_code"] == 3 and s["engaged"] == [] and s["released"] == []
    assert s["setpoints_sent"] == {"1": 0, "2": 0, "3": 0, "4": 0}
    assert "engaging every vehicle" not in out.getvalue()


def test_allow_too_few_engages_a_deployment_the_law_cannot_fly_and_says_so():
    import io

    out = io.StringIO()
    s = _session_with(FLAT, out, engage=True, min_height_m=150.0, duration_s=3.0,
                      allow_too_few=True)  # fmt: skip
    assert s["exit_code"] == 0 and s["engaged"] == [1, 2, 3, 4] and s["allow_too_few"] is True
    text = out.getvalue()
    assert "lie too close to one plane or line to span 3D" in text
    assert "engaging anyway (--allow-too-few)" in text
    assert "each aircraft holds its course (wings level, no turn)" in text  # the flying line
    assert all(n > 0 for n in s["setpoints_sent"].values())


def test_the_law_in_words():
    """What the bridge's line says for each state of the law, from a real coordinator."""
    from bridge.cli import BridgeConfig
    from bridge.console import describe_law
    from controllers.coordinator import Coordinator
    from sitl.scenario import SwarmScenario

    def law(positions, n_links, engaged=False, vel=(30.0, 0.0, 0.0)):
        cfg = BridgeConfig(
            connect=tuple(url(i) for i in range(n_links)), source_ned_m=(2500.0, 1500.0, -450.0)
        ).coordinator_config()
        c = Coordinator(cfg)
        k = len(positions)
        c.report(0.0, np.arange(k), np.asarray(positions, dtype=float),
                 np.tile(vel, (k, 1)), np.tile(np.eye(3), (k, 1, 1)), np.full(k, 30.0),
                 np.full(k, np.nan))  # fmt: skip
        return describe_law(c.step(0.0), n_links, cfg.min_live, engaged)

    one = law([(0.0, 0.0, -300.0)], 1)
    assert one == ("the law cannot run: 1 vehicle connected, the estimate needs 4 (one --connect "
                   "each); each aircraft would hold its course (wings level, no turn)")  # fmt: skip
    assert law([(0.0, 0.0, -300.0)], 4) == (
        "waiting: 1 of the 4 aircraft the estimate needs is live; each aircraft would hold its "
        "course (wings level, no turn)"
    )
    flat = [(n, e, -h) for n, e, h in FLAT]
    assert law(flat, 4, engaged=True).startswith(
        "the law cannot run: the 4 aircraft lie too close to one plane or line to span 3D "
        "(thinnest spread 0.0 m RMS); each aircraft holds its course"
    )
    # the default swarm's first four: the law runs; the words give its m_d as a heading and a
    # climb angle, an ascent direction (within 90 deg of the source's, north-east and up)
    first4 = SwarmScenario().start_positions_ned_m()[:4]
    flying = law(first4, 4, engaged=True)
    assert flying.startswith("flying the ascent direction m_d, heading ") and flying.endswith(
        "deg, estimated from 4 of 4 aircraft"
    ), flying
    heading = math.radians(float(flying.split("heading ")[1][:3]))
    climb = math.radians(float(flying.split("climb ")[1].split(" deg")[0]))
    m_d = np.array([math.cos(climb) * math.cos(heading), math.cos(climb) * math.sin(heading),
                    -math.sin(climb)])  # fmt: skip
    to_source = np.array([2500.0, 1500.0, -450.0]) - first4.mean(axis=0)
    assert m_d @ to_source > 0.0, flying
    assert law(first4, 4).startswith("would fly the ascent direction m_d, heading ")
