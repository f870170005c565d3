"""Every command of the README's table runs as written, each with a short duration added (later
flags override earlier ones). Ports are the one change: the tests keep to their own (a vehicle
sends to a free port, the realtime swarm gets --base-port and --gcs-port, and the bridge's
14540 is a port of this test's vehicle), so that nothing here meets a real ground station."""

from __future__ import annotations

import os
import re
import shlex
import signal
import socket
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(REPO))
REALTIME_BASE_PORT = 16250
BRIDGE_PORT = 16260


def readme_commands() -> list[list[str]]:
    text = (REPO / "README.md").read_text()
    table = text[text.index("| command | what it does |") :].split("\n\n", 1)[0]
    cmds = re.findall(r"^\| `(python [^`]+)` \|", table, flags=re.M)
    return [shlex.split(c) for c in cmds]


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _run(argv: list[str], cwd: Path, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *argv[1:]], cwd=cwd, env=ENV, capture_output=True, text=True,
        timeout=timeout,
    )  # fmt: skip


def _vehicle(cwd: Path, *args: str) -> subprocess.Popen:
    p = subprocess.Popen(
        [sys.executable, "-m", "sitl.vehicle", *args], cwd=cwd, env=ENV,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    line = p.stdout.readline()
    assert "ready" in line, p.stderr.read() if p.poll() is not None else line
    return p


def test_the_readme_table_names_every_command():
    progs = [c[2] if c[1] == "-m" else c[1] for c in readme_commands()]
    assert set(progs) == {"sitl.paper", "sitl.swarm", "sitl.campaign", "sitl.vehicle", "bridge"}


def test_every_readme_command_runs_as_written(tmp_path):
    ran = []
    for k, cmd in enumerate(readme_commands()):
        prog = cmd[2]
        where = tmp_path / f"cmd{k}"
        where.mkdir()
        if prog == "sitl.paper":
            r = _run([*cmd, "--tf", "1"], where)
            assert r.returncode == 0, r.stderr
            outputs = [a for a in cmd[3:] if a.endswith((".json", ".png"))]
            assert outputs and all((where / a).stat().st_size > 0 for a in outputs)
        elif prog == "sitl.swarm":
            extra = ["--t-end-s", "3", "--out", str(where / "run"), "--quiet", "--no-plot"]
            if "--realtime" in cmd:
                extra += ["--base-port", str(REALTIME_BASE_PORT), "--gcs-port", "0"]
            r = _run([*cmd, *extra], where)
            assert r.returncode == 0, r.stderr
            assert (where / "run" / "summary.json").exists()
        elif prog == "sitl.campaign":
            # the README's campaign file is a path from the repository's root
            argv = [str(REPO / a) if a.endswith(".toml") else a for a in cmd]
            r = _run([*argv, "--out", str(where / "campaign")], where, timeout=300.0)
            assert r.returncode == 0, r.stderr
            rows = (where / "campaign" / "runs.csv").read_text().splitlines()
            assert len(rows) == 1 + 4 and all(",ok," in row for row in rows[1:]), rows
        elif prog == "sitl.vehicle":
            port = _free_udp_port()
            p = _vehicle(where, *cmd[3:], "--connect", f"udpout:127.0.0.1:{port}",
                         "--gcs-connect", f"udpout:127.0.0.1:{port}")  # fmt: skip
            p.send_signal(signal.SIGTERM)
            out, err = p.communicate(timeout=20)
            assert p.returncode == 0, err
            assert out.startswith("stats {")
        elif prog == "bridge":
            argv = [a.replace("127.0.0.1:14540", f"127.0.0.1:{BRIDGE_PORT}") for a in cmd]
            v = _vehicle(where, "--instance", "0", "--connect", f"udpout:127.0.0.1:{BRIDGE_PORT}",
                         "--gcs-connect", "none")  # fmt: skip
            try:
                r = _run([*argv, "--duration-s", "2", "--wait-s", "10"], where)
            finally:
                v.terminate()
                v.communicate(timeout=20)
            assert r.returncode == 0, r.stderr
            assert "watching only" in r.stdout and "would command" not in r.stdout  # --verbose
            swarm = [ln for ln in r.stdout.splitlines() if "in the estimate" in ln]
            assert swarm and "1/1 in the estimate, centroid" in swarm[-1], r.stdout
            assert "m from the source; 1 AUTO.LOITER" in swarm[-1]
        ran.append(prog)
    assert len(ran) == len(readme_commands()) >= 5
