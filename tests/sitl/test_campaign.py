"""`python -m sitl.campaign`: seeded lockstep runs on a real Dask cluster (a `dask scheduler` and
two `dask worker` processes on 127.0.0.1, started here), checked row by row against the same
runs flown alone; a worker killed mid-campaign; --resume; SIGINT; a run that fails on its
worker; the LocalCluster; bad campaign files refused naming the key."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from sitl.campaign import load_campaign, main, plan
from sitl.scenario import SwarmScenario
from sitl.swarm import RunConfig, run
from tests.sitl.waiting import wait_for

REPO = Path(__file__).resolve().parents[2]
DASK = Path(sys.executable).with_name("dask")
if not DASK.exists():
    DASK = Path(shutil.which("dask") or "dask")

FOUR_RUNS = """
repeat = 2
baseline = false
[base]
n = 4
t_end_s = 4.0
[sweep]
drop_rate = [0.0, 0.1]
"""
MACHINE = ("wall_s", "realtime_factor")


def _env() -> dict:
    # the workers import the project from this tree, whatever is installed
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    # a worker's death fails its task at once: the campaign's own retry is what is tested
    env["DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES"] = "0"
    return env


def _wait_for(cond, timeout_s: float, what: str):
    return wait_for(cond, timeout_s, what, poll_s=0.05)


def _end(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)


class Cluster:
    """A `dask scheduler` and `dask worker` processes on 127.0.0.1, ended by pid."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.file = root / "scheduler.json"
        self.procs: list[subprocess.Popen] = []
        self.workers: list[subprocess.Popen] = []
        self.address = ""

    def _start(self, *args: str) -> subprocess.Popen:
        log = open(self.root / f"dask-{len(self.procs)}.log", "wb")  # noqa: SIM115
        p = subprocess.Popen([str(DASK), *args], cwd=self.root, env=_env(), stdout=log, stderr=log)
        log.close()
        self.procs.append(p)
        return p

    def start(self, n_workers: int) -> Cluster:
        self._start(
            "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
            "--scheduler-file", str(self.file),
        )  # fmt: skip
        _wait_for(self.file.exists, 30, "the scheduler's address")
        self.address = _wait_for(lambda: self._read_address(), 10, "the address")
        for _ in range(n_workers):
            self.add_worker()
        self.wait_workers(n_workers)
        return self

    def _read_address(self) -> str | None:
        with contextlib.suppress(ValueError, OSError):
            return json.loads(self.file.read_text())["address"]
        return None

    def add_worker(self) -> subprocess.Popen:
        w = self._start(
            "worker", self.address, "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny",
            "--no-dashboard", "--death-timeout", "30",
        )  # fmt: skip
        self.workers.append(w)
        return w

    def n_workers(self) -> int:
        from dask.distributed import Client

        with Client(self.address, timeout=10) as c:
            return len(c.scheduler_info()["workers"])

    def wait_workers(self, n: int) -> None:
        _wait_for(lambda: self.n_workers() == n, 30, f"{n} workers")

    def close(self) -> None:
        for p in reversed(self.procs):
            _end(p)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("dask"))
    try:
        yield c.start(2)
    finally:
        c.close()


def _interruptible() -> None:
    """In the campaign's process, before exec: SIGINT as a terminal gives it (default). An
    ignored SIGINT is inherited across exec, and Python then keeps ignoring it: a test run whose
    worker process ignores SIGINT (as some do) would otherwise start a campaign that no Ctrl-C
    reaches."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _campaign(*args: str, cwd: Path = REPO, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "sitl.campaign", *args],
        cwd=cwd,
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_interruptible,
        **kw,
    )


def _output(p: subprocess.Popen, timeout_s: float) -> tuple[str, str]:
    """(stdout, stderr) of a campaign process, which is ended by pid however this ends."""
    try:
        return p.communicate(timeout=timeout_s)
    finally:
        _end(p)


def _rows(out: Path) -> list[dict]:
    with open(out / "runs.csv", newline="") as f:
        return list(csv.DictReader(f))


def _same(cell: str, value) -> bool:
    if value is None:
        return cell == ""
    if isinstance(value, bool):
        return cell == ("true" if value else "false")
    if isinstance(value, float):
        return float(cell) == value  # exact: the table holds repr()
    return cell == str(value)


@pytest.fixture(scope="module")
def four_runs(cluster, tmp_path_factory):
    root = tmp_path_factory.mktemp("campaign")
    (root / "c.toml").write_text(FOUR_RUNS)
    p = _campaign(str(root / "c.toml"), "--out", str(root / "out"), "--scheduler", cluster.address)
    stdout, stderr = _output(p, 120)
    return root, p.returncode, stdout, stderr


def test_a_campaign_on_a_dask_cluster_gives_each_run_as_it_is_flown_alone(four_runs, tmp_path):
    root, code, stdout, stderr = four_runs
    assert code == 0, stderr
    out = root / "out"
    assert stderr.count("Dask dashboard") == 1
    assert "Dask dashboard: none" in stderr  # the scheduler was started with --no-dashboard
    rows = _rows(out)
    assert len(rows) == 4 and {r["status"] for r in rows} <= {"ok", "degenerate"}
    # the product of the sweep, each point twice with the derived seeds 1 * 2 + r
    got = sorted((float(r["sweep_drop_rate"]), int(r["seed"])) for r in rows)
    assert got == [(0.0, 2), (0.0, 3), (0.1, 2), (0.1, 3)]
    for r in rows:
        sc = SwarmScenario(n=4, t_end_s=4.0, drop_rate=float(r["sweep_drop_rate"]),
                           seed=int(r["seed"]))  # fmt: skip
        alone = run(RunConfig(sc, tmp_path / r["run_id"], quiet=True, plot=False, baseline=False))
        scalars = {
            k: v for k, v in alone.items() if v is None or isinstance(v, (bool, int, float, str))
        }
        assert len(scalars) > 25
        for k, v in scalars.items():
            if k in MACHINE:
                assert float(r[k]) > 0
                continue
            assert _same(r[k], v), (r["run_id"], k, r[k], v)
        assert int(r["crashed_count"]) == len(alone["crashed"])
        assert int(r["setpoints_lost"]) == alone["faults"]["setpoints_lost"]
    lossy = [r for r in rows if r["sweep_drop_rate"] == "0.1"]
    assert all(int(r["setpoints_lost"]) > 0 for r in lossy)
    meta = json.loads((out / "campaign.json").read_text())
    assert meta["counts"]["runs"] == 4 and meta["counts"]["left"] == 0 and meta["complete"]
    assert meta["campaign"]["sweep"] == {"drop_rate": [0.0, 0.1]} and len(meta["hash"]) == 64
    assert (out / "campaign.png").stat().st_size > 10_000
    assert not (out / "runs").exists()  # no --keep-runs
    # runs.csv in the runs' index order, whatever order they finished in
    assert [int(r["index"]) for r in rows] == sorted(int(r["index"]) for r in rows)
    # what produced it, and its statistics per swept value
    v = meta["versions"]
    assert v["project"] and all(v["libraries"][d] for d in ("jsbsim", "numpy", "scipy",
                                                            "pymavlink", "dask"))  # fmt: skip
    with open(out / "stats.csv", newline="") as f:
        stats = list(csv.DictReader(f))
    t = [s for s in stats if s["figure"] == "t_reach_s" or s["figure"] == "reached"]
    assert {(s["sweep_key"], s["sweep_value"]) for s in t} == {("drop_rate", "0.0"),
                                                               ("drop_rate", "0.1")}  # fmt: skip
    assert all(s["n"] in ("0", "2") for s in stats)


def test_one_run_from_the_campaign_is_the_same_with_python_m_sitl_swarm(four_runs, tmp_path):
    root, code, _, _ = four_runs
    r = next(r for r in _rows(root / "out") if r["sweep_drop_rate"] == "0.1")
    p = subprocess.run(
        [sys.executable, "-m", "sitl.swarm", "--n", "4", "--t-end-s", "4", "--drop-rate", "0.1",
         "--seed", r["seed"], "--out", str(tmp_path / "alone"), "--no-plot", "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    alone = json.loads((tmp_path / "alone" / "summary.json").read_text())
    # the CLI flies the baseline: the campaign did not, so t_reach_unicycle_s is the difference
    assert p.returncode in (0, 3), p.stderr
    scalars = {k: v for k, v in alone.items() if not isinstance(v, (list, dict))}
    assert set(scalars) - set(r) <= {"t_reach_unicycle_s"}
    for k, v in scalars.items():
        if k in r and k not in MACHINE:
            assert _same(r[k], v), (k, r[k], v)


def test_resume_reruns_nothing_that_is_in_runs_csv(four_runs, cluster):
    root, code, _, _ = four_runs
    assert code == 0
    out = root / "out"
    before = (out / "runs.csv").read_bytes()
    p = _campaign(str(root / "c.toml"), "--out", str(out), "--scheduler", cluster.address,
                  "--resume")  # fmt: skip
    _, stderr = _output(p, 60)
    assert p.returncode == 0, stderr
    assert "nothing to run" in stderr
    assert (out / "runs.csv").read_bytes() == before
    meta = json.loads((out / "campaign.json").read_text())
    assert meta["counts"]["skipped"] == 4 and meta["counts"]["done"] == 0
    assert sum(meta["rows_by_status"].values()) == 4
    # without --resume the directory is refused, naming the way on
    p = _campaign(str(root / "c.toml"), "--out", str(out), "--scheduler", cluster.address)
    _, stderr = _output(p, 60)
    assert p.returncode == 2 and "--resume" in stderr and "Traceback" not in stderr


def test_sigint_keeps_the_finished_rows_and_resume_flies_only_the_rest(cluster, tmp_path):
    (tmp_path / "c.toml").write_text(
        # runs long enough (and more of them than the workers) that the ones after the first
        # row cannot all finish before the interrupt lands, on an idle machine too
        "baseline = false\n[base]\nn = 4\nt_end_s = 20.0\n[sweep]\n"
        "seed = [11, 12, 13, 14, 15, 16, 17, 18]\n"
    )
    out = tmp_path / "out"
    p = _campaign(str(tmp_path / "c.toml"), "--out", str(out), "--scheduler", cluster.address)
    try:
        _wait_for(lambda: (out / "runs.csv").exists(), 90, "the first row")
        p.send_signal(signal.SIGINT)
        _, stderr = _output(p, 60)
    finally:
        _end(p)
    assert p.returncode == 130, stderr
    assert "Traceback" not in stderr
    first = _rows(out)
    assert 1 <= len(first) < 8
    assert all(r["status"] == "ok" and float(r["t_flown_s"]) == 20.0 for r in first)
    meta = json.loads((out / "campaign.json").read_text())
    assert meta["counts"]["interrupted"] and not meta["complete"]
    p = _campaign(str(tmp_path / "c.toml"), "--out", str(out), "--scheduler", cluster.address,
                  "--resume")  # fmt: skip
    _, stderr = _output(p, 120)
    assert p.returncode == 0, stderr
    rows = _rows(out)
    by_id = {r["run_id"]: r for r in rows}
    assert all(by_id.get(r["run_id"]) == r for r in first)  # what was there stays as it was
    assert [int(r["index"]) for r in rows] == list(range(8))  # in index order at the end
    assert sorted(int(r["seed"]) for r in rows) == list(range(11, 19))
    assert len({r["run_id"] for r in rows}) == 8


def test_a_run_that_fails_on_its_worker_is_tried_twice_and_recorded(cluster, tmp_path):
    # a run too big for the worker's memory is refused there (only the worker knows its memory)
    (tmp_path / "c.toml").write_text("[base]\nn = 500\nt_end_s = 86400.0\n[sweep]\nseed = [1]\n")
    out = tmp_path / "out"
    p = _campaign(str(tmp_path / "c.toml"), "--out", str(out), "--scheduler", cluster.address)
    stdout, stderr = _output(p, 60)
    assert p.returncode == 3, stderr
    assert "1 failed" in stdout
    (row,) = _rows(out)
    assert row["status"] == "failed" and row["attempts"] == "2"
    assert row["error"].startswith("RunError: 500 aircraft for 86400 s need about")
    meta = json.loads((out / "campaign.json").read_text())
    assert meta["counts"]["failed"] == 1 and meta["complete"]


def test_a_worker_killed_mid_campaign_loses_no_row(cluster, tmp_path):
    (tmp_path / "c.toml").write_text(
        "baseline = false\n[base]\nn = 4\nt_end_s = 6.0\n[sweep]\nseed = [21, 22, 23, 24, 25]\n"
    )
    out = tmp_path / "out"
    victim = cluster.workers[0]
    p = _campaign(str(tmp_path / "c.toml"), "--out", str(out), "--scheduler", cluster.address)
    try:
        _wait_for(lambda: (out / "runs.csv").exists(), 90, "the first row")
        os.kill(victim.pid, signal.SIGKILL)
        done_at_kill = len(_rows(out))
        stdout, stderr = _output(p, 120)
    finally:
        _end(p)
    assert victim.wait(timeout=5) == -signal.SIGKILL
    assert done_at_kill < 5
    assert p.returncode == 0, stderr
    rows = _rows(out)
    assert sorted(int(r["seed"]) for r in rows) == [21, 22, 23, 24, 25]
    assert all(r["status"] == "ok" for r in rows)
    # the run the dead worker was flying was flown again, on the other worker
    assert any(r["attempts"] == "2" for r in rows), rows


def test_a_local_cluster_by_default_and_keep_runs(tmp_path):
    (tmp_path / "c.toml").write_text(
        "baseline = false\n[base]\nn = 4\nt_end_s = 3.0\n"
        "[sweep]\nautopilot = ['px4', 'ardupilot']\n"
    )
    out = tmp_path / "out"
    p = _campaign(str(tmp_path / "c.toml"), "--out", str(out), "--workers", "1", "--keep-runs")
    stdout, stderr = _output(p, 120)
    assert p.returncode == 0, stderr
    assert "LocalCluster of 1 worker" in stderr
    rows = _rows(out)
    assert sorted(r["autopilot"] for r in rows) == ["ardupilot", "px4"]
    for r in rows:
        kept = json.loads((out / "runs" / r["run_id"] / "summary.json").read_text())
        assert _same(r["dist_centroid_final_m"], kept["dist_centroid_final_m"])
        assert (out / "runs" / r["run_id"] / "swarm.png").exists()


def test_runs_table_cells_read_back_as_typed_columns(tmp_path):
    from sitl.campaign import RunsTable, cell, typed

    assert typed(["1", "", "3"]) == [1, None, 3]
    assert typed(["1", "2.5"]) == [1.0, 2.5]
    assert typed(["true", "", "false"]) == [True, None, False]
    assert typed(["px4", "1"]) == ["px4", "1"]
    x = 0.1 + 0.2
    assert float(cell(x)) == x and cell(None) == "" and cell(float("nan")) == ""
    assert cell([0.0, 5.0, 0.0]) == "[0.0, 5.0, 0.0]" and cell(True) == "true"
    t = RunsTable(tmp_path / "runs.csv")
    t.add(dict(run_id="a", status="ok", t_reach_s=""))
    t.add(dict(run_id="b", status="failed", error='RunError: x, "quoted"\nline'))
    back = RunsTable.read(tmp_path / "runs.csv")
    assert [r["run_id"] for r in back.rows] == ["a", "b"]
    assert back.rows[1]["error"] == 'RunError: x, "quoted"\nline'
    assert list(tmp_path.iterdir()) == [tmp_path / "runs.csv"]  # no temporary file left
    # a row with the file's columns is one appended line; a new column rewrites the header
    before = (tmp_path / "runs.csv").read_bytes()
    back.add(dict(run_id="c", status="ok"))
    after = (tmp_path / "runs.csv").read_bytes()
    assert after.startswith(before) and after[len(before) :].count(b"\n") == 1
    back.add(dict(run_id="d", status="ok", seed="4"))
    header = (tmp_path / "runs.csv").read_text().splitlines()[0]
    assert header.endswith(",seed")
    # a last line cut short by a crash is dropped on reading, the whole rows kept
    with open(tmp_path / "runs.csv", "ab") as f:
        f.write(b"e,ok,,1")
    again = RunsTable.read(tmp_path / "runs.csv")
    assert [r["run_id"] for r in again.rows] == ["a", "b", "c", "d"]
    assert (tmp_path / "runs.csv").read_bytes().endswith(b"\n")


def test_runs_parquet_when_pyarrow_is_importable(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    from sitl.campaign import RunsTable

    t = RunsTable(tmp_path / "runs.csv")
    t.add(dict(run_id="a", status="ok", seed="2", k2="875.25", t_reach_s="", complete="true"))
    t.add(dict(run_id="b", status="failed", error="RunError: x"))
    assert t.write_parquet(tmp_path / "runs.parquet")
    table = pq.read_table(tmp_path / "runs.parquet")
    assert table.column("seed").to_pylist() == [2, None]
    assert table.column("k2").to_pylist() == [875.25, None]
    assert str(table.schema.field("t_reach_s").type) == "double"
    assert table.column("complete").to_pylist() == [True, None]
    assert table.column("error").to_pylist() == [None, "RunError: x"]


@pytest.mark.parametrize(
    "text, words",
    [
        ("[base]\nn = 4\n[sweep]\nnn = [4, 5]\n", ["[sweep]", "'nn'"]),
        ("[base]\nnn = 4\n", ["[base]", "'nn'"]),
        ("n = 4\n", ["'n'", "[base] or [sweep]"]),
        ("[sweep]\ndrop_rate = []\n", ["'drop_rate'", "empty"]),
        ("[sweep]\ndrop_rate = 0.1\n", ["'drop_rate'", "list"]),
        ("[sweep]\ndrop_rate = [0.0, 1.5]\n", ["'drop_rate'", "value 2"]),
        ("[sweep]\nn = [4, 'ten']\n", ["'n'", "integer"]),
        ("[sweep]\nwind_ned_mps = [[0, 0, 0], [5, 0]]\n", ["'wind_ned_mps'", "3 numbers"]),
        ("[sweep]\nkills = [['19@5']]\n", ["'kills", "system id 19"]),
        (
            "[base]\nkills = ['3@100']\n[sweep]\nt_end_s = [360.0, 60.0]\n",
            ["key 't_end_s', value 2 (60.0)", "'kills': '3@100' is at 100 s, not before"],
        ),
        ("[sweep]\nairspeed_mps = [30.0, 80.0]\n", ["'airspeed_mps'", "trims only"]),
        ("[sweep]\nseed = [1, 1]\n", ["'seed'", "twice"]),
        ("repeat = 0\n", ["'repeat'"]),
        ("repeat = 2.5\n", ["'repeat'"]),
        ("baseline = 'no'\n", ["'baseline'"]),
        ("[base]\nrealtime = true\n", ["'realtime'", "lockstep"]),
        ("[base]\nn = 4\n[sweep]\nn = [4, 5]\n", ["'n'", "both"]),
        ("[base\n", ["not valid TOML"]),
    ],
)
def test_bad_campaign_files_are_refused_naming_the_key_before_anything_runs(
    tmp_path, capsys, text, words
):
    f = tmp_path / "c.toml"
    f.write_text(text)
    out = tmp_path / "out"
    assert main([str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sitl.campaign: campaign file") and "Traceback" not in err
    for w in words:
        assert w in err, (w, err)
    assert not out.exists()


@pytest.mark.parametrize(
    "args, words",
    [
        (["--workers", "0"], ["--workers"]),
        (["--scheduler", "localhost:1"], ["--scheduler", "tcp://"]),
        (["--scheduler", "tcp://127.0.0.1:1", "--workers", "2"], ["--workers", "--scheduler"]),
        (["--resume"], ["--resume", "--out"]),
    ],
)
def test_bad_flags_are_refused(tmp_path, capsys, args, words):
    f = tmp_path / "c.toml"
    f.write_text("[base]\nn = 4\n")
    assert main([str(f), *args]) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, (w, err)


def test_a_scheduler_that_is_not_there_is_one_clear_line(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[base]\nn = 4\nt_end_s = 2.0\n")
    p = _campaign(str(f), "--out", str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:9")
    _, stderr = _output(p, 60)
    assert p.returncode == 2 and "cannot connect" in stderr and "Traceback" not in stderr


@pytest.mark.parametrize(
    "path", sorted((Path(__file__).resolve().parents[2] / "sitl" / "data").glob("campaign_*.toml"))
)
def test_the_shipped_campaign_files_build(path):
    """Every campaign file the project ships builds into runs (each one a checked scenario), so
    a renamed scenario key cannot leave one behind."""
    runs = plan(load_campaign(path))
    assert runs and len({r.run_id for r in runs}) == len(runs)
    if path.name == "campaign_c172x_weather.toml":  # the weather run of the acceptance tests
        assert len(runs) == 8 and len({r.scenario.seed for r in runs}) == 8
        for r in runs:
            sc = r.scenario
            assert (sc.airframe, sc.turbulence, sc.t_end_s) == ("c172x", "moderate", 600.0)
            assert tuple(sc.wind_ned_mps) == (0.0, 8.0, 0.0)


def test_the_readme_campaign_example_reaches_the_source(cluster, tmp_path):
    """The README's example (sitl/data/campaign_example.toml) flies the default law (six or more
    aircraft: the compensated m_d) long enough that every run reaches the source and orbits it,
    so its campaign.png has a t_reach panel: each run's t_reach, and the last 60 s within the
    reach radius."""
    path = REPO / "sitl" / "data" / "campaign_example.toml"
    runs = plan(load_campaign(path))
    assert len(runs) == 4 and all(r.scenario.n >= 6 for r in runs)
    out = tmp_path / "out"
    p = _campaign(str(path), "--out", str(out), "--scheduler", cluster.address)
    _, stderr = _output(p, 240)
    assert p.returncode == 0, stderr
    rows = _rows(out)
    assert len(rows) == 4 and {r["status"] for r in rows} == {"ok"}, rows
    for r in rows:
        # the compensated m_d all the way, but for the odd tick with an aircraft's telemetry
        # lost to the 20 % drop rate (five left in the estimate fly the paper's m_d)
        assert float(r["ascent_compensated_fraction"]) >= 0.99, r["ascent_compensated_fraction"]
        t_end = float(r["t_end_s"])
        assert r["t_reach_s"] != "" and float(r["t_reach_s"]) <= 0.7 * t_end, r["t_reach_s"]
        assert float(r["dist_centroid_mean_last60_m"]) < float(r["reach_radius_m"])
        assert r["crashed_count"] == "0" and r["lost_count"] == "0"
    assert (out / "campaign.png").stat().st_size > 10_000
