"""Nothing lost, nothing left behind: each test is named after the item of the reliability issue
it covers, and runs the real commands (`python -m sitl.swarm`, `python -m sitl.paper`,
`python -m sitl.vehicle`) as a user would, in processes of their own where a signal or a full
disk is involved."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sitl import memory
from sitl.scenario import SwarmScenario
from sitl.swarm import default_out_dir, main
from sitl.wiring import RunError, check_memory
from tests.sitl.waiting import wait_for

REPO = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONPATH=str(REPO))
"""Processes started in another directory still import this checkout."""


def _swarm(*args: str, cwd: Path = REPO) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "sitl.swarm", *args],
        cwd=cwd,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _vehicle_pids(port_tag: str) -> list[int]:
    """The sitl.vehicle processes whose command line sends to the given port."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"sitl.vehicle" in cmd and any(port_tag.encode() in c for c in cmd):
            pids.append(int(d.name))
    return pids


def _scenario_file(tmp_path: Path, text: str) -> Path:
    f = tmp_path / "scenario.toml"
    f.write_text(text)
    return f


# --- item 1: orphaned vehicles ------------------------------------------------------------------


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_item1_no_vehicle_outlives_a_killed_realtime_swarm(tmp_path, sig):
    port = 15460 if sig == signal.SIGTERM else 15470
    f = _scenario_file(tmp_path, f"base_port = {port}\n")
    out = tmp_path / "out"
    p = _swarm("--realtime", "--n", "4", "--t-end-s", "60", "--scenario", str(f), "--out",
               str(out), "--quiet", "--no-plot", "--gcs-port", "0")  # fmt: skip
    tag = f"udpout:127.0.0.1:{port // 10}"  # the four ports port .. port + 3
    try:
        wait_for(lambda: len(_vehicle_pids(tag)) == 4, 30, "four vehicle processes")
        # flying: the bridge has written telemetry to every log
        wait_for(
            lambda: all((out / f"{i}.tlog").exists() and (out / f"{i}.tlog").stat().st_size > 0
                        for i in range(1, 5)),
            30, "telemetry in the logs",
        )  # fmt: skip
        p.send_signal(sig)
        rc = p.wait(timeout=30)
        left = wait_for(lambda: not _vehicle_pids(tag) or None, 15, "the vehicles to end")
        assert left is True
    finally:
        for pid in _vehicle_pids(tag):  # only ever our own vehicles, by their unique port
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        if p.poll() is None:
            p.kill()
        _, err = p.communicate()
    if sig == signal.SIGTERM:
        # handled like SIGINT: what was flown is written, with the reason
        assert rc == 143, err
        s = json.loads((out / "summary.json").read_text())
        assert s["complete"] is False and "SIGTERM" in s["incomplete_reason"]
        assert "Traceback" not in err
    else:
        assert rc == -signal.SIGKILL


# --- item 2: runs overwrite each other ----------------------------------------------------------


def test_item2_an_existing_run_directory_is_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["--n", "6", "--t-end-s", "2", "--out", str(out), "--quiet", "--no-plot"]) == 0
    assert (out / "6.tlog").exists()
    assert main(["--n", "4", "--t-end-s", "2", "--out", str(out), "--quiet", "--no-plot"]) == 2
    err = capsys.readouterr().err
    assert "not empty" in err and "--overwrite" in err
    assert json.loads((out / "summary.json").read_text())["n"] == 6  # the first run is intact
    assert main(["--n", "4", "--t-end-s", "2", "--out", str(out), "--quiet", "--no-plot",
                 "--overwrite"]) == 0  # fmt: skip
    assert sorted(p.name for p in out.glob("*.tlog")) == ["1.tlog", "2.tlog", "3.tlog", "4.tlog"]
    assert json.loads((out / "summary.json").read_text())["n"] == 4


def test_item2_overwrite_removes_only_a_runs_files(tmp_path, capsys):
    out = tmp_path / "d"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["--n", "4", "--t-end-s", "2", "--out", str(out), "--quiet", "--overwrite"]) == 2
    assert "notes.txt" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "mine"


def test_overwrite_refuses_a_folder_of_logs_no_run_wrote(tmp_path, capsys):
    """A folder of real flight logs (tlogs and vehicle logs with no summary of a run) is refused
    naming them, and nothing in it is deleted."""
    out = tmp_path / "flights"
    out.mkdir()
    logs = {"1.tlog": b"flight one", "17.tlog": b"flight two", "vehicle-3.log": b"notes"}
    for name, data in logs.items():
        (out / name).write_bytes(data)
    assert main(["--n", "4", "--t-end-s", "2", "--out", str(out), "--quiet", "--no-plot",
                 "--overwrite"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "no summary.json of a run" in err and "nothing was deleted" in err, err
    assert all(name in err for name in logs), err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == logs


def test_overwrite_removes_the_files_a_run_listed_and_refuses_any_other(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["--n", "5", "--t-end-s", "2", "--out", str(out), "--quiet", "--no-plot"]) == 0
    listed = json.loads((out / "summary.json").read_text())["outputs"]
    assert sorted(listed) == sorted(["series.npz", *(f"{i}.tlog" for i in range(1, 6))])
    (out / "9.tlog").write_bytes(b"a log of another flight")  # matches a run's name, unlisted
    args = ["--n", "4", "--t-end-s", "2", "--out", str(out), "--quiet", "--no-plot", "--overwrite"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "9.tlog" in err and "does not list" in err and "nothing was deleted" in err, err
    assert (out / "5.tlog").exists() and json.loads((out / "summary.json").read_text())["n"] == 5
    (out / "9.tlog").unlink()
    (out / ".series.npz.4242.tmp").write_bytes(b"")  # a write the previous run did not finish
    assert main(args) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["summary.json", "series.npz", "1.tlog", "2.tlog", "3.tlog", "4.tlog"]
    )


def test_item2_runs_started_in_the_same_second_get_their_own_directories(tmp_path):
    a, b = default_out_dir(tmp_path), default_out_dir(tmp_path)
    assert a != b and a.is_dir() and b.is_dir()
    procs = [
        _swarm("--model", "unicycle", "--n", "4", "--t-end-s", "5", "--quiet", "--no-plot",
               cwd=tmp_path)
        for _ in range(2)
    ]  # fmt: skip
    for p in procs:
        _, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
    runs = sorted((tmp_path / "runs").iterdir())
    assert len(runs) == 2 and all((r / "summary.json").exists() for r in runs)


# --- item 3: an interrupted run leaves no summary -----------------------------------------------


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_item3_an_interrupted_lockstep_run_writes_what_it_flew(tmp_path, sig, code):
    out = tmp_path / "out"
    p = _swarm("--n", "4", "--t-end-s", "360", "--out", str(out), "--quiet", "--no-plot")
    wait_for(lambda: (out / "1.tlog").exists() and (out / "1.tlog").stat().st_size > 50_000,
              60, "the flight to be under way")  # fmt: skip
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert "Traceback" not in err and "what was flown is in" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False and s["stopped_by"] == sig.name
    assert 0.0 < s["t_flown_s"] < 360.0
    with np.load(out / "series.npz") as z:
        t = z["t_s"]
        assert len(t) > 8 and t[-1] <= s["t_flown_s"] + 1e-9
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(out / "1.tlog"))
    n = 0
    while log.recv_match() is not None:
        n += 1
    assert n > 100  # closed, and readable to its end


# --- item 4: a full disk ------------------------------------------------------------------------


@pytest.fixture
def small_disk(tmp_path):
    """A 200 KB tmpfs (root, as here and in CI); otherwise a process file-size limit of 200 KB,
    which fails writes the same way."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    ok = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=200k", "tmpfs", str(mnt)],
                        capture_output=True).returncode == 0  # fmt: skip
    try:
        yield mnt, ok
    finally:
        if ok:
            subprocess.run(["umount", str(mnt)], check=False)


def _limit_file_size() -> None:
    import resource

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))


def test_item4_a_full_disk_is_one_clear_line_and_what_was_written_stays_valid(small_disk):
    mnt, is_tmpfs = small_disk
    out = mnt / "run"
    r = subprocess.run(
        [sys.executable, "-m", "sitl.swarm", "--n", "4", "--t-end-s", "30", "--out", str(out),
         "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
        preexec_fn=None if is_tmpfs else _limit_file_size,
    )  # fmt: skip
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("sitl.swarm: ")]
    assert lines and all("cannot write" in ln and str(out) in ln for ln in lines), r.stderr
    # nothing half written: every output there is whole, no temporary file is left
    assert not list(out.glob(".*.tmp"))
    if (out / "summary.json").exists():
        json.loads((out / "summary.json").read_text())
    if (out / "series.npz").exists():
        with np.load(out / "series.npz") as z:
            assert len(z["t_s"]) > 0


def test_a_full_disk_cuts_every_tlog_at_its_last_whole_record(small_disk):
    """Every output written whole or not at all, the tlogs too: on the full disk each tlog ends
    where its last whole record ends, and pymavlink reads every frame of it as a whole message."""
    from sitl.outputs import tlog_frames
    from tests.sitl.test_outputs import mavutil_messages, whole_frame

    mnt, is_tmpfs = small_disk
    out = mnt / "run"
    r = subprocess.run(
        [sys.executable, "-m", "sitl.swarm", "--n", "4", "--t-end-s", "30", "--out", str(out),
         "--quiet", "--no-plot"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
        preexec_fn=None if is_tmpfs else _limit_file_size,
    )  # fmt: skip
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    tlogs = sorted(out.glob("*.tlog"))
    assert [t.name for t in tlogs] == ["1.tlog", "2.tlog", "3.tlog", "4.tlog"]
    assert any(t.stat().st_size > 0 for t in tlogs)
    for t in tlogs:
        frames = tlog_frames(t)
        assert all(whole_frame(f) for f in frames), t.name
        assert sum(8 + len(f) for f in frames) == t.stat().st_size
        types, offset = mavutil_messages(t)
        assert len(types) == len(frames) and offset == t.stat().st_size
        assert "BAD_DATA" not in types


# --- item 7: tracebacks instead of messages -----------------------------------------------------


@pytest.mark.parametrize(
    "args, words",
    [
        (["--t-end-s", "0.01"], "--t-end-s 0.01: must be in [1, 86400] s"),
        (["--seed", "-1"], "--seed -1: must be an integer >= 0"),
        (["--realtime", "--speedup", "1e9"], "--speedup 1000000000: must be in (0, 1000]"),
        (["--latency-ms", "1e300"], "--latency-ms 1e+300: must be in [0, 10000] ms"),
    ],
)
def test_item7_and_8_bad_flags_are_refused_before_anything_runs(tmp_path, capsys, args, words):
    out = tmp_path / "o"
    assert main([*args, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize(
    "content, words",
    [
        (b"alt_m = 1e6\n", "'alt_m'"),
        (b"n = 5 # \xff\xfe\n", "not UTF-8"),
    ],
)
def test_item7_bad_scenario_files_are_refused(tmp_path, capsys, content, words):
    f = tmp_path / "s.toml"
    f.write_bytes(content)
    assert main(["--scenario", str(f), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err


@pytest.mark.parametrize(
    "args, words",
    [
        (["thm", "--plot", "x.notanext"], "--plot"),
        (["ss", "--tf", "1e9"], "GB of memory"),
    ],
)
def test_item7_paper_inputs_that_cannot_work_are_refused(tmp_path, args, words):
    r = subprocess.run([sys.executable, "-m", "sitl.paper", *args], cwd=tmp_path, env=ENV,
                       capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr


def test_item7_a_signing_key_that_is_a_device_or_a_fifo_is_refused_at_once(tmp_path):
    fifo = tmp_path / "key.fifo"
    os.mkfifo(fifo)
    for key in ("/dev/zero", str(fifo)):
        t0 = time.monotonic()
        r = subprocess.run(
            [sys.executable, "-m", "sitl.vehicle", "--instance", "90", "--signing-key", key,
             "--gcs-connect", "none"],
            cwd=REPO, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert r.returncode == 2 and "not a regular file" in r.stderr, r.stderr
        assert time.monotonic() - t0 < 30


# --- item 8: degenerate runs reported as success ------------------------------------------------


def test_item8_a_realtime_swarm_that_cannot_be_fed_is_flagged(tmp_path):
    f = _scenario_file(tmp_path, "base_port = 15480\n")
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "sitl.swarm", "--realtime", "--speedup", "50", "--n", "4",
         "--t-end-s", "100", "--scenario", str(f), "--out", str(out), "--quiet", "--no-plot",
         "--gcs-port", "0"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 3, r.stderr
    assert "degenerate run" in r.stderr and "setpoints" in r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["degenerate"] and s["complete"] is True


def test_item8_a_lockstep_link_that_delivers_almost_nothing_is_flagged(tmp_path, capsys):
    out = tmp_path / "o"
    code = main(["--n", "4", "--t-end-s", "10", "--drop-rate", "0.9", "--out", str(out),
                 "--quiet", "--no-plot"])  # fmt: skip
    assert code == 3
    assert "degenerate run" in capsys.readouterr().err
    # a healthy run is not flagged
    assert main(["--n", "4", "--t-end-s", "10", "--out", str(tmp_path / "ok"), "--quiet",
                 "--no-plot"]) == 0  # fmt: skip


def test_item8_sizes_that_cannot_fit_are_refused_before_starting(capsys):
    with pytest.raises(RunError, match="GB of memory"):
        check_memory(SwarmScenario(n=500, realtime=True), available=24e9)
    check_memory(SwarmScenario(n=50, realtime=True), available=24e9)  # fits
    assert memory.too_large(1e9, available=24e9) is None
    if memory.available_bytes() is not None and memory.available_bytes() < 30e9:
        assert main(["--realtime", "--n", "500", "--quiet"]) == 2
        assert "GB of memory" in capsys.readouterr().err


@pytest.mark.parametrize(
    "args, words",
    [
        (["--connect", "udpout:nonexistent.invalid:14550"], "does not resolve"),
        (["--connect", ""], "empty connection string"),
        (["--connect", "udpin:127.0.0.1:0", "--airspeed-mps", "1e30"], "--airspeed-mps"),
        (["--connect", "udpin:127.0.0.1:0", "--summary", "/proc/none/s.json"], "--summary"),
    ],
)
def test_item8_bridge_inputs_that_cannot_work_are_refused_before_anything_runs(args, words):
    t0 = time.monotonic()
    r = subprocess.run(
        [sys.executable, "-m", "bridge", *args, "--source-ned", "1500,800,-330", "--wait-s", "30"],
        cwd=REPO, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert words in r.stderr and "Traceback" not in r.stderr and "ready" not in r.stdout
    assert time.monotonic() - t0 < 20  # refused at once, not after waiting for vehicles


def test_item8_a_vehicle_refuses_an_empty_connection_string():
    r = subprocess.run([sys.executable, "-m", "sitl.vehicle", "--instance", "91", "--connect", ""],
                       cwd=REPO, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2 and "empty connection string" in r.stderr, r.stderr
