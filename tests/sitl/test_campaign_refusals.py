"""`python -m sitl.campaign` used as a careless or hostile user would: two campaigns into one
folder, a sweep far over the size limit, a large campaign stopped by Ctrl-C (during its build and
mid-flight: one line, no traceback, nothing left in the temporary folder), a hand-edited
runs.csv on --resume, and a --scheduler that accepts the connection and says nothing."""

from __future__ import annotations

import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from sitl.campaign import load_campaign, main, plan, run_id
from sitl.scenario import SwarmScenario, scenario_from_mapping
from tests.sitl.test_campaign import REPO, _end, _env, _rows, _wait_for

SHORT = "baseline = false\n[base]\nn = 4\nt_end_s = {t}\n[sweep]\nseed = [{seeds}]\n"


def _start(*args: str, tmp: Path | None = None) -> subprocess.Popen:
    env = _env()
    if tmp is not None:
        tmp.mkdir(exist_ok=True)
        env["TMPDIR"] = str(tmp)  # the campaign's temporary folders, and nothing else's
    return subprocess.Popen(
        [sys.executable, "-m", "sitl.campaign", *args],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _finish(p: subprocess.Popen, timeout_s: float) -> tuple[str, str]:
    try:
        return p.communicate(timeout=timeout_s)
    finally:
        _end(p)


def _lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.strip()]


def test_a_second_campaign_into_the_same_folder_is_refused_naming_the_first(tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_text(SHORT.format(t=20.0, seeds="1, 2, 3, 4"))
    out = tmp_path / "out"
    first = _start(str(f), "--out", str(out), "--workers", "1")
    try:
        _wait_for(lambda: (out / "campaign.json").exists(), 60, "the first campaign to start")
        assert first.poll() is None
        # two --resume into one folder: the second is refused at once, and flies nothing
        t0 = time.monotonic()
        assert main([str(f), "--out", str(out), "--resume", "--quiet"]) == 2
        assert time.monotonic() - t0 < 10
        err = _lines(capsys.readouterr().err)
        assert len(err) == 1, err
        assert str(out) in err[0] and "in use by another campaign" in err[0]
        assert f"pid {first.pid}" in err[0]
        stdout, stderr = _finish(first, 120)
    finally:
        _end(first)
    assert first.returncode == 0, stderr
    rows = _rows(out)
    assert len(rows) == 4 and len({r["run_id"] for r in rows}) == 4
    assert not (out / ".lock").exists()  # removed at the campaign's end
    # a lock file left by a process that died (SIGKILL) holds nothing: --resume goes on
    (out / ".lock").write_text("999999\n")
    assert main([str(f), "--out", str(out), "--resume", "--quiet"]) == 0
    assert _rows(out) == rows


def test_a_sweep_far_over_the_limit_is_refused_at_once(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[sweep]\nseed = [" + ", ".join(map(str, range(200_000))) + "]\n")
    t0 = time.monotonic()
    p = _start(str(f), "--out", str(tmp_path / "out"))
    _, stderr = _finish(p, 60)
    assert p.returncode == 2, stderr
    assert time.monotonic() - t0 < 20
    (line,) = _lines(stderr)
    assert "make 200000 runs; at most 100000 in one campaign" in line, line
    assert not (tmp_path / "out").exists()


def test_sigint_while_a_large_campaign_is_built_is_one_line(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text(SHORT.format(t=5.0, seeds=", ".join(map(str, range(100_000)))))
    out, tmp = tmp_path / "out", tmp_path / "tmp"
    p = _start(str(f), "--out", str(out), "--workers", "1", tmp=tmp)
    try:
        time.sleep(4.0)  # the 100,000 runs take longer than that to build
        assert p.poll() is None and not out.exists()
        p.send_signal(signal.SIGINT)
        _, stderr = _finish(p, 60)
    finally:
        _end(p)
    assert p.returncode == 130, stderr
    assert _lines(stderr) == [
        "sitl.campaign: interrupted by SIGINT; no run had started, and nothing was written"
    ]
    assert not out.exists() and list(tmp.iterdir()) == []


def test_a_large_campaign_flies_at_once_and_sigint_leaves_no_temporary_folder(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text(SHORT.format(t=5.0, seeds=", ".join(map(str, range(20_000)))))
    out, tmp = tmp_path / "out", tmp_path / "tmp"
    t0 = time.monotonic()
    p = _start(str(f), "--out", str(out), "--workers", "1", tmp=tmp)
    try:
        _wait_for(lambda: (out / "runs.csv").exists(), 60, "the first row")
        first_row_s = time.monotonic() - t0
        _wait_for(lambda: any(tmp.rglob("*.tlog")), 30, "a run in flight")
        p.send_signal(signal.SIGINT)
        _, stderr = _finish(p, 60)
    finally:
        _end(p)
    assert first_row_s < 30, first_row_s
    assert p.returncode == 130, stderr
    assert "Traceback" not in stderr
    lines = _lines(stderr)
    assert lines[-1].startswith("sitl.campaign: interrupted by SIGINT; the finished runs are in")
    assert not any("lost the Dask scheduler" in line for line in lines)
    # the run in flight, and Dask's scratch space, went with the campaign
    assert list(tmp.iterdir()) == [], sorted(str(x) for x in tmp.rglob("*"))
    rows = _rows(out)
    assert rows and all(r["status"] == "ok" for r in rows)


@pytest.fixture(scope="module")
def flown(tmp_path_factory) -> Path:
    """A campaign of two runs, flown once; each test edits a copy of its folder."""
    root = tmp_path_factory.mktemp("flown")
    (root / "c.toml").write_text(SHORT.format(t=3.0, seeds="5, 6"))
    p = _start(str(root / "c.toml"), "--out", str(root / "out"), "--workers", "1")
    _, stderr = _finish(p, 120)
    assert p.returncode == 0, stderr
    return root


def _edited(flown: Path, tmp_path: Path, edit) -> tuple[Path, bytes]:
    out = tmp_path / "out"
    shutil.copytree(flown / "out", out)
    lines = (out / "runs.csv").read_text().splitlines(keepends=True)
    data = edit(lines, lines[0].rstrip("\n").split(",")).encode("utf-8")
    (out / "runs.csv").write_bytes(data)
    return out, data


def _resume(flown: Path, out: Path) -> int:
    return main([str(flown / "c.toml"), "--out", str(out), "--resume", "--quiet"])


def _set(line: str, header: list[str], col: str, value: str) -> str:
    cells = line.rstrip("\n").split(",")
    cells[header.index(col)] = value
    return ",".join(cells) + "\n"


def test_resume_reads_a_runs_csv_saved_with_a_byte_order_mark(flown, tmp_path, capsys):
    out, data = _edited(flown, tmp_path, lambda lines, h: "\ufeff" + "".join(lines))
    assert _resume(flown, out) == 0, capsys.readouterr().err
    assert (out / "runs.csv").read_bytes() == data  # both runs there: nothing flown again


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda lines, h: "".join(lines + [lines[1]]), ["line 4", "repeats run", "line 2"]),
        (
            lambda lines, h: "".join([lines[0], _set(lines[1], h, "status", "okay"), lines[2]]),
            ["line 2", "status 'okay'", "ok, degenerate, failed"],
        ),
        (
            lambda lines, h: "".join(
                [lines[0], lines[1], _set(lines[2], h, "dist_centroid_mean_last60_m", "far")]
            ),
            ["line 3", "'far' in column dist_centroid_mean_last60_m", "a number"],
        ),
        (
            lambda lines, h: "".join([lines[0], _set(lines[1], h, "run_id", ""), lines[2]]),
            ["line 2", "no run_id"],
        ),
    ],
    ids=["duplicated-row", "unknown-status", "text-in-a-number", "no-run-id"],
)
def test_resume_refuses_a_hand_edited_runs_csv_naming_the_row(flown, tmp_path, capsys, edit, words):
    out, data = _edited(flown, tmp_path, edit)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert _resume(flown, out) == 2
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1, err
    assert err[0].startswith(f"sitl.campaign: '{out / 'runs.csv'}' line")
    for w in words:
        assert w in err[0], (w, err[0])
    # refused before anything was flown or written: the folder is as it was
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


@pytest.fixture
def silent_service():
    """A TCP service on loopback that accepts connections and never says a word."""
    srv = socket.create_server(("127.0.0.1", 0))
    held: list[socket.socket] = []
    stop = threading.Event()

    def serve() -> None:
        srv.settimeout(0.2)
        while not stop.is_set():
            try:
                held.append(srv.accept()[0])
            except TimeoutError:
                continue
            except OSError:
                return

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    try:
        yield f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    finally:
        stop.set()
        t.join(timeout=5)
        for c in held:
            c.close()
        srv.close()


def test_a_silent_tcp_service_as_scheduler_is_refused_and_nothing_is_written(
    silent_service, tmp_path
):
    f = tmp_path / "c.toml"
    f.write_text(SHORT.format(t=2.0, seeds="1, 2"))
    out = tmp_path / "out"
    t0 = time.monotonic()
    p = _start(str(f), "--out", str(out), "--scheduler", silent_service)
    _, stderr = _finish(p, 60)
    assert p.returncode == 2, stderr
    assert time.monotonic() - t0 < 30
    (line,) = _lines(stderr)
    assert line.startswith(f"sitl.campaign: --scheduler {silent_service!r}: accepted the conn")
    assert "said nothing" in line and "not a Dask scheduler" in line
    assert not out.exists()  # no campaign.json for a campaign that never had a scheduler


def test_a_scheduler_refused_writes_nothing_in_an_existing_folder(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text(SHORT.format(t=2.0, seeds="1"))
    out = tmp_path / "out"
    out.mkdir()
    p = _start(str(f), "--out", str(out), "--scheduler", "tcp://127.0.0.1:9")
    _, stderr = _finish(p, 60)
    assert p.returncode == 2 and "cannot connect" in stderr, stderr
    assert list(out.iterdir()) == []


def test_run_ids_are_the_hash_of_the_scenarios_dict():
    """A run's id is what it was: the digest of `to_dict()`, whatever the scenario holds."""
    import hashlib
    import json

    def by_dict(sc: SwarmScenario, baseline: bool) -> str:
        text = json.dumps(dict(scenario=sc.to_dict(), baseline=baseline), sort_keys=True,
                          separators=(",", ":"), default=list)  # fmt: skip
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]

    base = scenario_from_mapping({})
    scenarios = [
        base,
        scenario_from_mapping({"n": 6, "wind_ned_mps": [0, 8, 0], "kills": ["3@100"]}, base),
        scenario_from_mapping({"link_outages": ["2@10-20"], "airframe": "c172x"}, base),
    ]
    for sc in scenarios:
        for baseline in (True, False):
            assert run_id(sc, baseline) == by_dict(sc, baseline)
    for path in sorted((REPO / "sitl" / "data").glob("campaign_*.toml")):
        camp = load_campaign(path)
        for r in plan(camp):
            assert r.run_id == by_dict(r.scenario, camp.baseline)
