"""A ground station watches a real-time swarm on its own link (UDP, as PX4 SITL's 14550) and a
pilot takes one aircraft: pymavlink as the ground station, five `python -m sitl.vehicle`
processes, the bridge in this process, all over loopback UDP."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np

from bridge.mavlink import mavlink, mavutil
from sitl.scenario import SwarmScenario
from sitl.swarm import RunConfig, run

TAKEN = 3  # the system id the pilot takes
PX4_AUTO, PX4_LOITER, PX4_OFFBOARD = 4, 3, 6


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _main_mode(custom_mode: int) -> int:
    return (int(custom_mode) >> 16) & 0xFF


def test_ground_station_sees_every_aircraft_and_a_pilot_takes_one(tmp_path):
    port = _free_udp_port()
    gcs = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    sc = SwarmScenario(n=5, seed=4, t_end_s=24.0, realtime=True, base_port=16210, gcs_port=port)
    result: dict = {}

    def fly() -> None:
        result["summary"] = run(RunConfig(sc, tmp_path, quiet=True, plot=False, baseline=False))

    runner = threading.Thread(target=fly)
    runner.start()
    try:
        heard: dict[int, int] = {}  # sysid -> last custom_mode
        params: dict[str, float] = {}
        count = None
        ack = None
        texts: list[tuple[int, str]] = []
        t0 = time.monotonic()
        asked_params = sent_hold = False
        engaged_at = None
        while time.monotonic() - t0 < 60.0 and runner.is_alive():
            msg = gcs.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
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
                texts.append((src, msg.text))
            if len(heard) == 5 and not asked_params:
                gcs.mav.param_request_list_send(TAKEN, 1)
                asked_params = True
            if engaged_at is None and _main_mode(heard.get(TAKEN, 0)) == PX4_OFFBOARD:
                engaged_at = time.monotonic()
            flown = engaged_at is not None and time.monotonic() - engaged_at > 3.0
            if asked_params and count and len(params) == count and flown and not sent_hold:
                gcs.mav.command_long_send(
                    TAKEN, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_AUTO, PX4_LOITER, 0, 0, 0, 0,
                )  # fmt: skip
                sent_hold = True
    finally:
        runner.join(timeout=120)
        gcs.close()
    s = result["summary"]
    assert sorted(heard) == [1, 2, 3, 4, 5]  # every aircraft on the ground station's link
    assert count and len(params) == count and "COM_OF_LOSS_T" in params
    assert sent_hold and ack == mavlink.MAV_RESULT_ACCEPTED
    # the pilot keeps it: still in Hold at the end, never asked back into OFFBOARD
    assert _main_mode(heard[TAKEN]) == PX4_AUTO
    assert list(s["taken_over_by_pilot"]) == [str(TAKEN)]
    t_taken = s["taken_over_by_pilot"][str(TAKEN)]
    modes = [m["mode"] for m in s["faults"]["links"][str(TAKEN)]["mode_changes"]]
    assert modes[-1] == "AUTO.LOITER" and modes.count("OFFBOARD") == 1
    assert s["failsafes"] == 0  # a pilot's switch is no failsafe
    events = [e for e in s["faults"]["events"] if e.get("sysid") == TAKEN]
    assert events[-1]["event"] == "dropped" and events[-1]["t_s"] > t_taken  # out of the estimate
    # the others fly on, seeking: commanded to the end, and the swarm's centroid closes in
    with np.load(tmp_path / "series.npz") as z:
        t, commanded, live = z["t_s"], z["commanded"], z["live"]
        late = t > t_taken + 2.5
        assert late.sum() > 20
        assert not commanded[late, TAKEN - 1].any() and not live[late, TAKEN - 1].any()
        others = [i for i in range(5) if i != TAKEN - 1]
        assert commanded[late][:, others].all() and live[late][:, others].all()
    assert s["dist_centroid_start_m"] - s["dist_centroid_final_m"] > 250.0
    assert s["released"] == [1, 2, 4, 5]  # released at the end; the pilot's aircraft is not
    assert not texts  # no failsafe happened: nothing for the vehicles to announce
