"""A per-aircraft real-time swarm as a user runs it (`python -m sitl.swarm --realtime --bridges
per-aircraft`): one `python -m bridge --node` process per aircraft beside its vehicle process,
the mesh relayed between them; every node and every vehicle ended on every exit path (the end of
the run, SIGINT, SIGTERM and SIGKILL of the runner), and `--kill-bridge` ends one node outright,
its aircraft falling back to HOLD on its own while the other nodes fly on."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.sitl.waiting import wait_for

REPO = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONPATH=str(REPO))
N = 4


def _swarm(out: Path, port: int, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "sitl.swarm", "--realtime", "--bridges", "per-aircraft",
         "--n", str(N), "--speedup", "2", "--base-port", str(port), "--gcs-port", "0",
         "--out", str(out), "--quiet", "--no-plot", *args],
        cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _pids(port: int) -> dict[str, list[int]]:
    """Our node and vehicle processes, by the unique ports on their command lines."""
    tags = [f"127.0.0.1:{port + i}".encode() for i in range(N)]
    found: dict[str, list[int]] = {"node": [], "vehicle": []}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if not any(t in c for c in cmd for t in tags):
            continue
        if b"--node" in cmd:
            found["node"].append(int(d.name))
        elif b"sitl.vehicle" in cmd:
            found["vehicle"].append(int(d.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _cleanup(port: int, p: subprocess.Popen) -> None:
    for pid in sum(_pids(port).values(), []):  # only ever ours, by their unique ports
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    if p.poll() is None:
        p.kill()


@pytest.mark.parametrize(
    "port", [pytest.param(15700, id="normal-end")]
)  # a port range of its own per test
def test_a_run_ends_every_node_and_kill_bridge_leaves_its_aircraft_in_hold(tmp_path, port):
    out = tmp_path / "run"
    # seed 9: four aircraft that start well spread in 3D (lambda_min(P) 352 m^2; seed 1's four
    # start nearly in one plane, 10 m^2, and under CPU load the real-time timing could flatten
    # them below the 1 m^2 line long enough for the run to end degenerate, exit 3)
    p = _swarm(out, port, "--t-end-s", "24", "--kill-bridge", "2@10", "--seed", "9")
    try:
        _, err = p.communicate(timeout=120)
    finally:
        _cleanup(port, p)
    assert p.returncode == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert s["bridges"] == "per-aircraft"
    nodes = {nd["sysid"]: nd for nd in s["nodes"]}
    assert sorted(nodes) == list(range(1, N + 1))
    pids = [nd["pid"] for nd in nodes.values()]
    assert len(set(pids)) == N and os.getpid() not in pids
    assert not any(_alive(pid) for pid in pids)  # each ended with the run
    assert _pids(port) == {"node": [], "vehicle": []}
    # the killed node: ended outright at 10 s (no stats, SIGKILL), its aircraft in HOLD by its own
    # failsafe; the others stopped cleanly, released theirs, and said what they sent
    assert nodes[2]["killed"] and nodes[2]["exit_status"] == -signal.SIGKILL
    assert nodes[2]["stats"] is None
    # (a vehicle starved of CPU by other load on the machine falls behind the run's time: its
    # simulated time at the end says so in the message)
    seen = (s["faults"]["links"]["2"]["mode_changes"], s["vehicle_stats"]["2"])
    assert s["final_modes"]["2"] == "AUTO.LOITER", seen
    assert s["failsafes_by_sysid"]["2"] >= 1, seen
    modes = [m["mode"] for m in seen[0]]
    assert "OFFBOARD" in modes and modes[-1] == "AUTO.LOITER", seen
    for i in (1, 3, 4):
        assert nodes[i]["exit_status"] == 0 and nodes[i]["stats"]["sysid"] == i
        assert nodes[i]["msgs_sent"] > nodes[2]["msgs_sent"]  # they went on after 10 s
    # the radio's caps, per second of run time, on the frames that really crossed
    assert 0 < s["mesh_msgs_per_s_max"] <= 10
    assert 0 < s["mesh_tx_bytes_per_s_max"] <= 1500
    assert s["mesh_latency_ms"] == 20.0
    # node 2's own record stops at its kill; the series has each node's neighbour count
    rows = [json.loads(x) for x in (out / "node-2.jsonl").read_text().splitlines()]
    assert rows and 8.0 < rows[-1]["t_s"] < 10.5


@pytest.mark.parametrize(
    "sig, port", [(signal.SIGINT, 15720), (signal.SIGTERM, 15730), (signal.SIGKILL, 15740)]
)
def test_no_node_or_vehicle_outlives_the_runner(tmp_path, sig, port):
    out = tmp_path / "run"
    p = _swarm(out, port, "--t-end-s", "120")
    try:
        wait_for(lambda: len(_pids(port)["node"]) == N, 60, "the node processes")
        # flying: every node has recorded its rows
        wait_for(
            lambda: all((out / f"node-{i}.jsonl").exists()
                        and (out / f"node-{i}.jsonl").stat().st_size > 0
                        for i in range(1, N + 1)),
            60, "the nodes' records",
        )  # fmt: skip
        before = _pids(port)
        assert len(before["vehicle"]) == N
        p.send_signal(sig)
        rc = p.wait(timeout=60)
        left = wait_for(lambda: _pids(port) == {"node": [], "vehicle": []} or None, 20,
                        "every node and vehicle to end")  # fmt: skip
        assert left is True
    finally:
        _cleanup(port, p)
        _, err = p.communicate()
    if sig == signal.SIGKILL:
        assert rc == -signal.SIGKILL
        return
    assert rc == (130 if sig == signal.SIGINT else 143), err
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False and sig.name in s["incomplete_reason"]
    # the nodes were stopped, not killed: each released its vehicle and said what it did
    assert all(nd["exit_status"] == 0 and nd["stats"] for nd in s["nodes"])
    assert set(s["final_modes"].values()) == {"AUTO.LOITER"}
    assert "Traceback" not in err
