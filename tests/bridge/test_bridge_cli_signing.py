"""`python -m bridge --signing-key FILE` against four keyed `python -m sitl.vehicle` processes over
loopback UDP: with the right key it engages and flies them; without it the vehicles take nothing
and the bridge fails with a message naming the vehicle."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BASE_PORT = 15160
POSITIONS = [(100.0, 100.0, 330.0), (100.0, -100.0, 270.0), (-100.0, 100.0, 270.0),
             (-100.0, -100.0, 330.0)]  # fmt: skip
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(REPO))


def _vehicles(key_file: Path, base: int) -> list[subprocess.Popen]:
    procs = []
    for i, (n, e, h) in enumerate(POSITIONS):
        procs.append(
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "sitl.vehicle",
                    "--instance",
                    str(i),
                    "--connect",
                    f"udpout:127.0.0.1:{base + i}",
                    "--gcs-connect",
                    "none",
                    "--north-m",
                    str(n),
                    "--east-m",
                    str(e),
                    "--alt-m",
                    str(h),
                    "--signing-key",
                    str(key_file),
                    "--signing-state",  # a first start: no state file beside the key yet
                    "new",
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                env=ENV,
            )  # fmt: skip
        )
    for p in procs:
        assert p.stdout.readline().startswith("vehicle"), p.stderr.read()
    return procs


def _stop(procs: list[subprocess.Popen]) -> list[dict]:
    stats = []
    for p in procs:
        p.terminate()
    for p in procs:
        out, _ = p.communicate(timeout=20)
        stats += [json.loads(x[6:]) for x in out.splitlines() if x.startswith("stats ")]
    return stats


def _bridge(tmp_path: Path, key: Path | None, base: int, duration: float) -> tuple:
    summary_file = tmp_path / "s.json"
    args = [sys.executable, "-m", "bridge", "--engage", "--no-height-floor",
            "--duration-s", str(duration), "--source-ned=1500,800,-330", "--summary",
            str(summary_file), "--quiet"]  # fmt: skip
    for i in range(len(POSITIONS)):
        args += ["--connect", f"udpin:127.0.0.1:{base + i}"]
    if key is not None:
        args += ["--signing-key", str(key)]
    r = subprocess.run(args, capture_output=True, text=True, timeout=90, env=ENV)
    summary = (
        json.loads((tmp_path / "s.json").read_text()) if (tmp_path / "s.json").exists() else {}
    )
    return r, summary


@pytest.fixture()
def key_file(tmp_path) -> Path:
    f = tmp_path / "swarm.key"
    f.write_bytes(os.urandom(32))
    return f


def test_bridge_with_the_key_flies_keyed_vehicles(tmp_path, key_file):
    procs = _vehicles(key_file, BASE_PORT)
    try:
        r, s = _bridge(tmp_path, key_file, BASE_PORT, 8.0)
    finally:
        stats = _stop(procs)
    assert r.returncode == 0, r.stderr
    assert sorted(s["engaged"]) == [1, 2, 3, 4] and sorted(s["released"]) == [1, 2, 3, 4]
    assert len(stats) == 4
    for st in stats:
        assert st["setpoints_accepted"] > 20 * 5, st
        assert st["signature_errors"] == 0 and st["failsafes"] == 0


def test_bridge_without_the_key_is_refused_by_keyed_vehicles(tmp_path, key_file):
    procs = _vehicles(key_file, BASE_PORT + 10)
    try:
        r, s = _bridge(
            tmp_path, None, BASE_PORT + 10, 15.0
        )  # > 1.2 s streaming + 5 s engage timeout, with margin for a loaded machine
    finally:
        stats = _stop(procs)
    assert r.returncode == 3  # --engage refused: the vehicles' stall airspeed cannot be read
    assert "udpin:127.0.0.1:" in r.stderr and "Traceback" not in r.stderr
    assert "signs its messages" in r.stderr and "signing key" in r.stderr
    assert s["engaged"] == [] and s["release_errors"] == []  # nothing was taken, nothing to undo
    assert len(stats) == 4
    for st in stats:
        assert st["setpoints_accepted"] == 0 and st["signature_errors"] > 0, st
