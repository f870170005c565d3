"""Every command of the README's table runs as written, each with a short duration added (later
flags override earlier ones), and so does its recipe of N vehicles and one bridge. Ports are the
one change: the tests keep to their own (a vehicle sends to a free port, the realtime swarm gets
--base-port and --gcs-port, and the bridge's 14540 + I are ports of this test's vehicles), so
that nothing here meets a real ground station."""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys
from pathlib import Path

from tests.ports import free_udp_port

REPO = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(REPO))
REALTIME_BASE_PORT = 16250
BRIDGE_PORT = 16260
RECIPE_BASE_PORT = 16330  # the recipe's vehicle I sends to RECIPE_BASE_PORT + I
RECIPE_FLIGHT_S = 25.0


def readme_commands() -> list[list[str]]:
    text = (REPO / "README.md").read_text()
    table = text[text.index("| command | what it does |") :].split("\n\n", 1)[0]
    cmds = re.findall(r"^\| `(python [^`]+)` \|", table, flags=re.M)
    return [shlex.split(c) for c in cmds]


def readme_recipe() -> list[list[str]]:
    """The commands of the README's recipe "N vehicles and one bridge", in order: its sh block's
    lines joined where they end in a backslash, each split as the shell would (a trailing `&`
    dropped), the lines that are not `python` commands left out."""
    text = (REPO / "README.md").read_text()
    section = text[text.index("## N vehicles and one bridge") :]
    start = section.index("```sh\n") + len("```sh\n")
    block = section[start : section.index("\n```", start)]
    cmds = []
    for line in block.replace("\\\n", " ").splitlines():
        words = shlex.split(line)
        if words and words[-1] == "&":
            words = words[:-1]
        if words[:1] == ["python"]:
            cmds.append(words)
    return cmds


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
    programs = {"sitl.paper", "sitl.swarm", "sitl.plot", "sitl.campaign", "sitl.vehicle", "bridge"}
    assert set(progs) == programs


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
        elif prog == "sitl.plot":
            # the run it redraws is the one the row names: flown first, briefly, into that path
            run_dir = next(a for a in cmd[3:] if not a.startswith("-"))
            fly = [sys.executable, "-m", "sitl.swarm", "--n", "10", "--t-end-s", "3",
                   "--out", run_dir, "--quiet", "--no-plot"]  # fmt: skip
            assert _run(fly, where).returncode == 0
            sheet, fmt = cmd[cmd.index("--sheet") + 1], cmd[cmd.index("--format") + 1]
            made = where / run_dir / f"swarm_{sheet}.{fmt}"
            assert not made.exists()
            r = _run(cmd, where)
            assert r.returncode == 0, r.stderr
            assert made.read_bytes().startswith(b"%PDF" if fmt == "pdf" else b"")
            assert made.stat().st_size > 10_000
        elif prog == "sitl.campaign":
            # the README's campaign file is a path from the repository's root
            argv = [str(REPO / a) if a.endswith(".toml") else a for a in cmd]
            r = _run([*argv, "--out", str(where / "campaign")], where, timeout=300.0)
            assert r.returncode == 0, r.stderr
            rows = (where / "campaign" / "runs.csv").read_text().splitlines()
            assert len(rows) == 1 + 4 and all(",ok," in row for row in rows[1:]), rows
        elif prog == "sitl.vehicle":
            port = free_udp_port()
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
            assert "watching only" in r.stdout
            # one vehicle: the line says in words that the law cannot run, not a status code
            swarm = [ln for ln in r.stdout.splitlines() if ln.startswith("t ")]
            assert swarm and "too_few_live" not in r.stdout, r.stdout
            assert (
                "the law cannot run: 1 vehicle connected, the estimate needs 4 (one "
                "--connect each); each aircraft would hold its course"
            ) in swarm[-1]
            assert "m from the source; 1 AUTO.LOITER  [watching: nothing is sent]" in swarm[-1]
            # and what it would command that vehicle
            mine = [ln for ln in r.stdout.splitlines() if ln.startswith("  system 1 px4 ")]
            assert mine and "would command bank" in mine[-1] and "thrust" in mine[-1]
            assert "deg/s" in mine[-1] and "no vehicle was engaged" not in r.stdout + r.stderr
        ran.append(prog)
    assert len(ran) == len(readme_commands()) >= 5


def test_the_readme_recipe_flies_n_vehicles_toward_the_source_with_one_bridge(tmp_path):
    """N `sitl.vehicle`s started by their instance alone, as the recipe shows, and one bridge
    with a --connect each: the bridge finds a deployment the law runs on, engages every vehicle
    and flies the swarm toward the source; then it hands them back to Hold."""
    cmds = readme_recipe()
    vehicles = [c for c in cmds if c[2] == "sitl.vehicle"]
    bridges = [c for c in cmds if c[2] == "bridge"]
    n = len(vehicles)
    assert n >= 4 and len(bridges) == 1 and cmds[-1] == bridges[0]
    assert [c[3:] for c in vehicles] == [["--instance", str(i)] for i in range(n)]
    bridge = bridges[0]
    for i in range(n):
        assert f"udpin:127.0.0.1:{14540 + i}" in bridge
        bridge = [a.replace(f"127.0.0.1:{14540 + i}", f"127.0.0.1:{RECIPE_BASE_PORT + i}")
                  for a in bridge]  # fmt: skip
    assert "--engage" in bridge
    procs = []
    summary = tmp_path / "bridge.json"
    try:
        for i, cmd in enumerate(vehicles):
            procs.append(_vehicle(tmp_path, *cmd[3:], "--connect",
                                  f"udpout:127.0.0.1:{RECIPE_BASE_PORT + i}",
                                  "--gcs-connect", "none"))  # fmt: skip
        r = _run([*bridge, "--duration-s", str(RECIPE_FLIGHT_S), "--wait-s", "20",
                  "--summary", str(summary)], tmp_path, timeout=RECIPE_FLIGHT_S + 90)  # fmt: skip
    finally:
        for p in procs:
            p.terminate()
        stats = [p.communicate(timeout=20)[0] for p in procs]
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads(summary.read_text())
    everyone = list(range(1, n + 1))
    assert s["engaged"] == everyone and s["released"] == everyone, r.stdout
    assert s["failsafes"] == {str(k): 0 for k in everyone}
    # the law ran: the swarm's lines say the ascent direction it flies, never that it cannot run
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("t ")]
    assert lines and all("flying the ascent direction m_d" in ln for ln in lines), r.stdout
    assert "cannot run" not in r.stdout and "waiting:" not in r.stdout
    assert set(s["swarm_status"]) == {"ok"}, s["swarm_status"]
    # toward the source, from loitering in Hold: hundreds of metres closer in 25 s at 30 m/s
    start, end = s["dist_centroid_start_m"], s["dist_centroid_end_m"]
    print(f"recipe, {n} vehicles: centroid {start:.0f} -> {end:.0f} m from the source")
    assert end < start - 300.0, (start, end)
    for out in stats:
        st = json.loads(out.splitlines()[-1][len("stats ") :])
        assert st["setpoints_accepted"] > 20 * (RECIPE_FLIGHT_S - 3), st
