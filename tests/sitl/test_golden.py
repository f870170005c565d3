"""Deterministic runs stay what they were: lockstep swarms (PX4 and ArduPilot, with faults and
weather), the unicycle baseline and the paper's two simulations, against fingerprints recorded on
one platform (tests/sitl/golden.py says what a platform is and what each check asks; the 360 s
and 600 s acceptance runs are checked the same way in test_acceptance.py). They fly the c172x,
the airframe they were recorded with.

On the recorded platform every array must be the recorded one bit for bit; elsewhere the
recorded figures must hold within golden.FIGURE_REL and the run, flown twice, must be bitwise
equal to itself. Both paths are exercised on every machine: `--check` in a process whose numpy
and OpenBLAS kernels are set to another processor's, and the changed run under each path."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from tests.sitl import golden

REPO = Path(__file__).resolve().parents[2]


def _check(name: str, tmp_path) -> str:
    run = golden.RUNS[name]
    f = run.fly(tmp_path / "a")
    figures = {k: f.figures[k] for k in run.figures}
    return golden.check(name, f.prints, figures, again=lambda: run.fly(tmp_path / "b").prints)


def test_short_px4_lockstep_run_is_unchanged(tmp_path):
    _check("short", tmp_path)


def test_ardupilot_lockstep_run_with_faults_and_weather_is_unchanged(tmp_path):
    _check("ardupilot_faults", tmp_path)


def test_unicycle_baseline_is_unchanged(tmp_path):
    _check("unicycle", tmp_path)


@pytest.mark.parametrize("name", ["paper_thm", "paper_ss"])
def test_paper_simulations_are_unchanged(name, tmp_path):
    _check(name, tmp_path)


def test_the_record_names_its_platform_and_every_run():
    g = golden.load()
    assert set(g["platform"]) == set(golden.platform()), "the record's platform is incomplete"
    assert set(g["runs"]) == set(golden.RUNS)
    for name, rec in g["runs"].items():
        assert set(rec["figures"]) == set(golden.RUNS[name].figures), name


def _another_processor() -> dict[str, str]:
    """An environment in which numpy dispatches to none of its SIMD targets beyond its baseline
    and OpenBLAS takes an older core's kernels: the same code on another platform's bits."""
    from numpy._core import _multiarray_umath as m

    dispatched = [t for t in m.__cpu_dispatch__ if m.__cpu_features__.get(t)]
    core = {"x86_64": "Sandybridge", "AMD64": "Sandybridge", "aarch64": "ARMV8"}
    env = dict(os.environ, PYTHONPATH=str(REPO))
    env["NPY_DISABLE_CPU_FEATURES"] = " ".join(dispatched)
    env["OPENBLAS_CORETYPE"] = core.get(platform.machine(), "Prescott")
    return env


def _golden_cli(*args: str, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tests.sitl.golden", *args], cwd=REPO, env=env,
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip


@pytest.fixture(scope="module")
def other_env() -> dict[str, str]:
    env = _another_processor()
    r = _golden_cli("--platform", env=env)
    assert r.returncode == 0, r.stderr
    other = json.loads(r.stdout)
    assert other != golden.platform(), "the emulated processor is this one"
    assert other != golden.load()["platform"], "the emulated processor is the recorded one"
    return env


def test_on_another_processor_the_figures_hold_and_the_run_repeats_itself(other_env):
    """Recorded on one platform, checked under another: the figures path, and it passes."""
    r = _golden_cli("--check", "short", env=other_env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "short: passed, figures" in r.stdout


def test_on_another_processor_a_changed_run_fails(other_env):
    r = _golden_cli("--check", "short", "--seed", "5", env=other_env)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "short: FAILED" in r.stdout and "dist_centroid_start_m" in r.stdout


@pytest.mark.parametrize("path", ["bitwise", "figures"])
def test_a_changed_run_fails_the_check(path, tmp_path, monkeypatch):
    """The check can fail on either path: another seed's run does not match the recorded one,
    neither bit for bit (the record's platform taken as this one) nor by its figures (taken as
    another)."""
    record = golden.load()
    here = record["platform"] if path == "bitwise" else {"cpu": "another"}
    monkeypatch.setattr(golden, "platform", lambda: here)
    run = golden.RUNS["short"]
    f = run.fly(tmp_path, seed=5)
    figures = {k: f.figures[k] for k in run.figures}
    with pytest.raises(
        AssertionError, match="dist_centroid_start_m" if path == "figures" else "bitwise"
    ):
        # on the bitwise path the arrays fail even with the recorded figures
        golden.check(
            "short", f.prints, figures if path == "figures" else record["runs"]["short"]["figures"]
        )


def test_a_run_that_does_not_repeat_itself_fails_off_the_recorded_platform(monkeypatch):
    record = golden.load()
    monkeypatch.setattr(golden, "platform", lambda: {"cpu": "another"})
    rec = record["runs"]["short"]
    other = dict(rec["fingerprint"], sigma="0" * 64)
    with pytest.raises(AssertionError, match="flown twice.*sigma"):
        golden.check("short", rec["fingerprint"], rec["figures"], again=lambda: other)
    assert (
        golden.check("short", rec["fingerprint"], rec["figures"], again=lambda: rec["fingerprint"])
        == "figures"
    )
