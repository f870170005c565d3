"""A ground station watches a real-time swarm on its own link (UDP, as PX4 SITL's 14550) and a
pilot takes one aircraft with the README's MAVProxy command: pymavlink as the ground station,
five `python -m sitl.vehicle` processes (PX4 and ArduPilot), the bridge in this process, all over
loopback UDP."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from bridge.dialects import dialect_for
from bridge.mavlink import mavlink, mavutil
from controllers.types import FlightMode, Personality
from sitl.swarm import main

TAKEN = 3  # the system id the pilot takes
GCS_SYSID = 255


def _hold_command(gcs, autopilot: str) -> None:
    """The README's ground-station command for Hold, as MAVProxy sends it (pymavlink's bytes on
    the ground-station link): PX4 `long DO_SET_MODE 1 4 3` (COMMAND_LONG DO_SET_MODE with
    CUSTOM_MODE_ENABLED, main mode AUTO 4, sub mode LOITER 3: AUTO.LOITER), ArduPilot
    `mode LOITER` (pymavlink's set_mode_apm with the ArduPlane mode map, which MAVProxy picks
    from the HEARTBEAT's autopilot ARDUPILOTMEGA and type FIXED_WING: DO_SET_MODE 1, 12)."""
    if autopilot == "px4":
        gcs.mav.command_long_send(
            TAKEN, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0, 0, 0
        )  # fmt: skip
    else:
        gcs.target_system, gcs.target_component = TAKEN, 1
        assert gcs.mode_mapping()["LOITER"] == 12  # ArduPlane's map
        gcs.set_mode_apm("LOITER")


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_ground_station_sees_every_aircraft_and_a_pilot_takes_one(
    tmp_path, caplog, autopilot, udp_port
):
    dialect = dialect_for(Personality(autopilot))
    port = udp_port
    gcs = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=GCS_SYSID, source_component=190
    )
    out = tmp_path / "run"
    base_port = 16210 if autopilot == "px4" else 16230
    argv = ["--n", "5", "--seed", "4", "--t-end-s", "24", "--realtime", "--autopilot", autopilot,
            "--base-port", str(base_port), "--gcs-port", str(port), "--out", str(out),
            "--no-plot", "--quiet"]  # fmt: skip
    result: dict = {}

    def fly() -> None:
        result["exit"] = main(argv)

    caplog.set_level(logging.WARNING)
    runner = threading.Thread(target=fly)
    runner.start()
    try:
        heard: dict[int, int] = {}  # sysid -> last custom_mode
        params: dict[str, float] = {}
        count = None
        ack = None
        texts: list[tuple[int, int, str]] = []
        t0 = time.monotonic()
        asked_params = sent_hold = False
        engaged_at = None

        def take(msg) -> None:
            nonlocal count, ack
            kind, src = msg.get_type(), msg.get_srcSystem()
            if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                heard[src] = int(msg.custom_mode)
            elif kind == "PARAM_VALUE" and src == TAKEN:
                params[msg.param_id] = msg.param_value
                count = msg.param_count
            elif kind == "COMMAND_ACK" and src == TAKEN:
                if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                    ack = msg.result
            elif kind == "STATUSTEXT":
                texts.append((src, msg.severity, msg.text))

        while time.monotonic() - t0 < 60.0 and runner.is_alive():
            msg = gcs.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            take(msg)
            if len(heard) == 5 and not asked_params:
                gcs.mav.param_request_list_send(TAKEN, 1)
                asked_params = True
            mode = dialect.mode_from_custom_mode(heard.get(TAKEN, 0))
            if engaged_at is None and mode is FlightMode.EXTERNAL:
                engaged_at = time.monotonic()
            flown = engaged_at is not None and time.monotonic() - engaged_at > 3.0
            if asked_params and count and len(params) == count and flown and not sent_hold:
                _hold_command(gcs, autopilot)
                sent_hold = True
        runner.join(timeout=120)
        while (msg := gcs.recv_match(blocking=True, timeout=0.5)) is not None:  # the last ones
            take(msg)
    finally:
        runner.join(timeout=120)
        gcs.close()
    assert result["exit"] == 0  # a pilot's takeover is no degenerate run
    s = json.loads((out / "summary.json").read_text())
    assert s["degenerate"] == [] and s["complete"]
    assert sorted(heard) == [1, 2, 3, 4, 5]  # every aircraft on the ground station's link
    stall = "FW_AIRSPD_STALL" if autopilot == "px4" else "AIRSPEED_STALL"
    assert count and len(params) == count and stall in params
    assert sent_hold and ack == mavlink.MAV_RESULT_ACCEPTED
    # the pilot keeps it: still in Hold at the end, never asked back into the external mode
    assert dialect.mode_from_custom_mode(heard[TAKEN]) is FlightMode.HOLD
    assert list(s["taken_over_by_pilot"]) == [str(TAKEN)]
    t_taken = s["taken_over_by_pilot"][str(TAKEN)]
    modes = [m["mode"] for m in s["faults"]["links"][str(TAKEN)]["mode_changes"]]
    assert modes[-1] == dialect.hold_name and modes.count(dialect.external_name) == 1
    assert s["failsafes"] == 0  # a pilot's switch is no failsafe
    events = [e for e in s["faults"]["events"] if e.get("sysid") == TAKEN]
    assert events[-1]["event"] == "dropped" and events[-1]["t_s"] > t_taken  # out of the estimate
    # the others fly on, seeking: commanded to the end, and the swarm's centroid closes in
    with np.load(out / "series.npz") as z:
        t, commanded, live = z["t_s"], z["commanded"], z["live"]
        late = t > t_taken + 2.5
        assert late.sum() > 20
        assert not commanded[late, TAKEN - 1].any() and not live[late, TAKEN - 1].any()
        others = [i for i in range(5) if i != TAKEN - 1]
        assert commanded[late][:, others].all() and live[late][:, others].all()
    assert s["dist_centroid_start_m"] - s["dist_centroid_final_m"] > 250.0
    assert s["released"] == [1, 2, 4, 5]  # released at the end; the pilot's aircraft is not
    # the bridge's warning names the aircraft by its system id
    taken_logs = [
        r.getMessage() for r in caplog.records if "taken over by a pilot" in r.getMessage()
    ]
    assert len(taken_logs) == 1 and taken_logs[0].startswith(f"system {TAKEN} (udpin:")
    # each vehicle said on the ground-station link who took it out of its external mode: the
    # pilot's aircraft the ground station (a takeover), the others the bridge (their release)
    change = f"{dialect.external_name} to {dialect.hold_name}"
    # the README's replay: pymavlink's mavlogdump.py reads the pilot's aircraft's tlog, with the
    # bridge's setpoints and the vehicle's takeover text in it
    script = Path(sys.executable).parent / "mavlogdump.py"
    dump = subprocess.run(
        [sys.executable, str(script), "--types", "SET_ATTITUDE_TARGET,STATUSTEXT",
         str(out / f"{TAKEN}.tlog")], capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert dump.returncode == 0, dump.stderr
    assert dump.stdout.count("SET_ATTITUDE_TARGET {") > 24 * 3
    assert f"text : Taken over by system {GCS_SYSID}: {change}" in dump.stdout
    assert sorted(texts) == sorted(
        [(TAKEN, mavlink.MAV_SEVERITY_NOTICE, f"Taken over by system {GCS_SYSID}: {change}")]
        + [
            (i, mavlink.MAV_SEVERITY_INFO, f"Released by system 200: {change}")
            for i in (1, 2, 4, 5)
        ]
    )  # and no failsafe was announced


def test_a_ground_station_s_set_message_interval_changes_its_own_link_only():
    """A real `python -m sitl.vehicle` over loopback UDP with both links: the ground station
    sends SET_MESSAGE_INTERVAL -1 for ATTITUDE_QUATERNION on its link (14550's); it no longer
    receives that stream there, while the offboard link still does at its 25 Hz (by the
    messages' own time_boot_ms), and each link's sequence numbers run without a gap."""
    from bridge.mavlink import MavlinkStream, message_id
    from bridge.transport import open_transport

    offboard = open_transport("udpin:127.0.0.1:0")
    station = open_transport("udpin:127.0.0.1:0")
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl.vehicle", "--instance", "40", "--connect",
         f"udpout:127.0.0.1:{offboard.local_address[1]}", "--gcs-connect",
         f"udpout:127.0.0.1:{station.local_address[1]}"],
        cwd=Path(__file__).resolve().parents[2], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    q = "ATTITUDE_QUATERNION"
    rx0, rx1, tx = MavlinkStream(GCS_SYSID, 190), MavlinkStream(GCS_SYSID, 190), None
    heard: dict[int, list] = {0: [], 1: []}  # link -> [(phase, message)]
    phase = 0  # 0 before the command, 1 after its ACK
    try:
        assert "ready" in proc.stdout.readline()
        tx = MavlinkStream(GCS_SYSID, 190)
        t0 = time.monotonic()
        sent_at = None
        while time.monotonic() - t0 < 8.0:
            for link, tr, rx in ((0, offboard, rx0), (1, station, rx1)):
                for chunk in tr.recv():
                    for m in rx.parse(chunk):
                        heard[link].append((phase, m))
                        if (link == 1 and m.get_type() == "COMMAND_ACK"
                                and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL):  # fmt: skip
                            assert m.result == mavlink.MAV_RESULT_ACCEPTED
                            phase = 1
                            t_ack = time.monotonic()
            if sent_at is None and time.monotonic() - t0 > 1.5 and heard[1]:
                station.send(tx.encode("COMMAND_LONG", dict(
                    target_system=41, target_component=1,
                    command=mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, confirmation=0,
                    param1=float(message_id(q)), param2=-1.0, param3=0.0, param4=0.0,
                    param5=0.0, param6=0.0, param7=0.0,
                )))  # fmt: skip
                sent_at = time.monotonic()
            if phase == 1 and time.monotonic() - t_ack > 3.0:
                break
            time.sleep(0.005)
    finally:
        proc.terminate()
        out, err = proc.communicate(timeout=15)
        offboard.close()
        station.close()
    assert proc.returncode == 0 and "Traceback" not in err, err
    assert phase == 1, "no COMMAND_ACK on the ground-station link"

    def stream(link, ph):
        return [m for p, m in heard[link] if p == ph and m.get_type() == q]

    assert len(stream(1, 0)) > 20  # the ground station had it before ...
    assert stream(1, 1) == []  # ... and not after
    after = stream(0, 1)
    assert len(after) > 50  # 3 s of it on the offboard link
    span_s = (after[-1].time_boot_ms - after[0].time_boot_ms) / 1000.0
    assert (len(after) - 1) / span_s == pytest.approx(25.0, rel=0.02)
    # the ground station's other streams go on, and the ACK went to it alone
    assert sum(1 for p, m in heard[1] if p == 1 and m.get_type() == "GLOBAL_POSITION_INT") > 50
    assert not any(m.get_type() == "COMMAND_ACK" for _, m in heard[0])
    for link in (0, 1):
        seqs = [m.get_seq() for _, m in heard[link]]
        assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False)), link
