"""Golden fingerprints of deterministic runs: the SHA-256 of every series array (and of the paper
simulations' JSON) with the figures that matter, recorded on one platform.

Floating point is deterministic on one machine, but its last bits depend on more than the
library versions: numpy picks its SIMD kernels by the processor's features at import, OpenBLAS
its kernels by the processor's core type, and glibc's libm (under JSBSim and Python's math) its
variants by the processor too. A record therefore names its platform (`platform()`: the library
versions, the machine, the processor, numpy's dispatched SIMD targets, each BLAS's version and
core type, the C library and Python), and `check` asks for what can hold where it runs:

- on the recorded platform, every array bit for bit;
- on any other, every recorded figure within FIGURE_REL of its recorded value (relative to
  max(|value|, 1)), the same set of arrays, and, where the test flies the run a second time, the
  two flights bitwise equal (this machine is deterministic, whatever its bits).

Between platforms the figures were measured to agree within 5e-5 relative (the record of an
earlier machine against this one, and against this one with numpy's SIMD dispatch disabled and
OpenBLAS's Sandybridge kernels: `--compare`; the 360 s acceptance runs drift most, 2e-5 and
4e-5, the short runs below 1e-12), so FIGURE_REL leaves room for chaos in long turbulent runs
and still fails a run that really changed (another seed moves these figures by 3 % or more).

    python -m tests.sitl.golden --record [NAME ...]    # fly and record (all runs by default)
    python -m tests.sitl.golden --check NAME [--seed S]  # fly one run and check it here
    python -m tests.sitl.golden --compare OLD.json       # the figures' drift against a record

`--record` is the one command that re-records; a record holds one platform, so on a platform
other than the recorded one it re-records every run, not some.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import multiprocessing
import platform as _platform
import tempfile
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from importlib.metadata import version
from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).with_name("data") / "golden.json"
LIBRARIES = ("jsbsim", "numpy", "scipy", "pymavlink")
FIGURE_REL = 0.01
"""Off the recorded platform, a figure may differ from its record by this fraction of
max(|recorded|, 1)."""


def versions() -> dict[str, str]:
    return {lib: version(lib) for lib in LIBRARIES}


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.split(":")[0].strip() in ("model name", "Hardware", "CPU part"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return _platform.processor() or "unknown"


def _numpy_simd() -> list[str]:
    """The SIMD targets numpy dispatches to on this processor (its baseline, then every
    dispatch target the processor has and the environment did not disable)."""
    try:
        from numpy._core import _multiarray_umath as m
    except ImportError:  # numpy 1.x
        from numpy.core import _multiarray_umath as m
    found = [t for t in m.__cpu_dispatch__ if m.__cpu_features__.get(t)]
    return [*m.__cpu_baseline__, *found]


def _blas() -> list[str]:
    """Each BLAS loaded by numpy and scipy.linalg: its implementation, version and core type."""
    import scipy.linalg  # noqa: F401  (loads scipy's BLAS, so that it is listed)
    from threadpoolctl import threadpool_info

    return sorted(
        f"{i.get('internal_api')} {i.get('version')} {i.get('architecture', '')}".strip()
        for i in threadpool_info()
        if i.get("user_api") == "blas"
    )


def platform() -> dict:
    """Everything the bits of a run depend on beside the code: see the module's docstring."""
    return {
        "versions": versions(),
        "machine": _platform.machine(),
        "cpu": _cpu_model(),
        "numpy_simd": _numpy_simd(),
        "blas": _blas(),
        "libc": " ".join(_platform.libc_ver()),
        "python": f"{_platform.python_implementation()} {_platform.python_version()}",
    }


def fingerprint(arrays: dict) -> dict[str, str]:
    """{name: sha256 of dtype, shape and bytes} of every array."""
    out = {}
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
        out[name] = h.hexdigest()
    return out


def json_fingerprint(doc: dict, ignore: tuple[str, ...] = ()) -> dict[str, str]:
    """{key: sha256 of the key's canonical JSON} of a JSON document."""
    return {
        k: hashlib.sha256(json.dumps(v, sort_keys=True).encode()).hexdigest()
        for k, v in sorted(doc.items())
        if k not in ignore
    }


def load(path: Path = GOLDEN) -> dict:
    return json.loads(path.read_text())


def recorded_here(record: dict | None = None) -> bool:
    """True on the platform the record was made on (where arrays must match bit for bit)."""
    return (record or load()).get("platform") == platform()


def check(
    name: str,
    prints: dict[str, str],
    figures: dict[str, float | None],
    again: Callable[[], dict[str, str]] | None = None,
    record: dict | None = None,
) -> str:
    """Assert that a run matches its record: bit for bit on the recorded platform ("bitwise"),
    elsewhere its figures within FIGURE_REL and, with `again` (a second flight's fingerprint),
    the two flights bitwise equal ("figures"). Returns which check was made."""
    g = record or load()
    rec = g["runs"][name]
    assert set(prints) == set(rec["fingerprint"]), (
        f"{name}: arrays {sorted(set(prints) ^ set(rec['fingerprint']))} differ from the record's"
    )
    off = []
    for k, v in rec["figures"].items():
        got = figures[k]
        if (got != v) if v is None or got is None else abs(got - v) > FIGURE_REL * max(abs(v), 1):
            off.append(f"{k} = {got}, recorded {v}")
    assert not off, f"{name}: figures off by more than {FIGURE_REL:.0%}: " + "; ".join(off)
    if recorded_here(g):
        changed = sorted(k for k in rec["fingerprint"] if prints[k] != rec["fingerprint"][k])
        assert not changed, f"{name}: arrays no longer bitwise identical: {changed}"
        return "bitwise"
    if again is not None:
        second = again()
        differ = sorted(k for k in prints if second.get(k) != prints[k])
        assert not differ, f"{name}: flown twice on this machine, arrays differ: {differ}"
    return "figures"


@dataclasses.dataclass(frozen=True)
class Flight:
    prints: dict[str, str]
    figures: dict
    """Every scalar of the run's summary (a swarm) or JSON (the paper's simulations)."""


@dataclasses.dataclass(frozen=True)
class GoldenRun:
    """One recorded run: how to fly it (into an empty folder) and the figures its record keeps."""

    figures: tuple[str, ...]
    scenario: Callable[[], tuple[object, bool]] | None = None
    """() -> (SwarmScenario, fly the unicycle baseline too); None for a paper simulation."""
    paper: str | None = None

    def fly(self, out: Path, seed: int | None = None) -> Flight:
        out.mkdir(parents=True, exist_ok=True)
        if self.paper is not None:
            from sitl import paper

            path = out / f"{self.paper}.json"
            assert paper.main([self.paper, "--json", str(path)]) == 0
            doc = json.loads(path.read_text())
            return Flight(json_fingerprint(doc, ignore=("initial",)), doc)
        from sitl.swarm import RunConfig, run

        sc, baseline = self.scenario()
        if seed is not None:
            sc = dataclasses.replace(sc, seed=seed)
        s = run(RunConfig(sc, out, quiet=True, plot=False, baseline=baseline))
        with np.load(out / "series.npz") as z:
            prints = fingerprint({k: z[k] for k in z.files})
        return Flight(prints, s)


def _scenario(**kw) -> Callable[[], tuple[object, bool]]:
    baseline = kw.pop("baseline")

    def make():
        from sitl.scenario import SwarmScenario

        return SwarmScenario(**kw), baseline

    return make


def _acceptance(name: str) -> Callable[[], tuple[object, bool]]:
    def make():
        from tests.sitl.test_acceptance import _scenarios

        return _scenarios()[name]

    return make


RUNS: dict[str, GoldenRun] = {
    "short": GoldenRun(
        ("dist_centroid_start_m", "dist_centroid_final_m", "lambda_min_P_min_m2"),
        _scenario(n=4, t_end_s=20.0, seed=3, airframe="c172x", baseline=True),
    ),
    "ardupilot_faults": GoldenRun(
        ("dist_centroid_final_m", "lambda_min_P_min_m2"),
        _scenario(
            n=5,
            t_end_s=30.0,
            seed=4,
            autopilot="ardupilot",
            drop_rate=0.1,
            latency_ms=50.0,
            airframe="c172x",
            turbulence="light",
            wind_ned_mps=(2.0, 3.0, 0.0),
            baseline=False,
        ),  # fmt: skip
    ),
    "unicycle": GoldenRun(
        ("t_reach_s", "dist_centroid_mean_last60_m"),
        _scenario(n=10, model="unicycle", airframe="c172x", baseline=True),
    ),
    "paper_thm": GoldenRun(("k2", "D0_m", "lambda_min_P0_m2"), paper="thm"),
    "paper_ss": GoldenRun(("k2", "D0_m", "lambda_min_P0_m2"), paper="ss"),
    # the acceptance runs (tests/sitl/test_acceptance.py flies them and checks them here)
    "default": GoldenRun(
        ("t_reach_s", "dist_centroid_mean_last60_m", "t_reach_unicycle_s"), _acceptance("c172x")
    ),
    "default_aerosonde": GoldenRun(
        ("t_reach_s", "dist_centroid_mean_last60_m", "t_reach_unicycle_s"),
        _acceptance("aerosonde"),
    ),
    "faults_weather": GoldenRun(
        ("t_reach_s", "dist_centroid_mean_last60_m"), _acceptance("faults_weather")
    ),
    "aerosonde_anisotropic": GoldenRun(
        ("t_reach_s", "dist_centroid_mean_last60_m", "centroid_height_above_source_mean_last60_m"),
        _acceptance("aerosonde_anisotropic"),
    ),
}


def _fly_one(name: str) -> tuple[str, Flight]:
    with tempfile.TemporaryDirectory(prefix=f"golden-{name}-") as d:
        return name, RUNS[name].fly(Path(d) / "run")


def _fly_all(names: list[str]) -> dict[str, Flight]:
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=2, mp_context=ctx) as pool:
        return dict(pool.map(_fly_one, names))


def _record(names: list[str]) -> None:
    old = load() if GOLDEN.exists() else {"runs": {}}
    here = platform()
    if names and old.get("platform") != here:
        raise SystemExit(
            "golden: this machine is not the recorded platform; a record holds one platform, so "
            "record every run (--record with no NAME)"
        )
    names = names or list(RUNS)
    flights = _fly_all(names)
    runs = dict(old["runs"]) if names != list(RUNS) else {}
    for name in names:
        f = flights[name]
        runs[name] = {
            "fingerprint": f.prints,
            "figures": {k: f.figures[k] for k in RUNS[name].figures},
        }
    GOLDEN.parent.mkdir(exist_ok=True)
    doc = {"platform": here, "runs": runs}
    GOLDEN.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    print(f"golden: recorded {', '.join(names)} on {here['cpu']} ({GOLDEN})")


def _compare(other: Path) -> None:
    """Every recorded figure of `other` against this machine's flight of the same run: the drift
    between two platforms (or two versions), as the largest relative difference."""
    rec = load(other)
    flights = _fly_all([n for n in RUNS if n in rec["runs"]])
    worst = 0.0
    for name, f in flights.items():
        for k, v in rec["runs"][name]["figures"].items():
            got = f.figures[k]
            rel = 0.0 if v == got else abs(got - v) / max(abs(v), 1.0)
            worst = max(worst, rel)
            print(f"{name:18s} {k:28s} recorded {v!r:>22} here {got!r:>22}  rel {rel:.2e}")
    print(f"largest relative difference {worst:.2e} (FIGURE_REL {FIGURE_REL})")


def _check_cli(name: str, seed: int | None) -> int:
    run = RUNS[name]
    with tempfile.TemporaryDirectory(prefix=f"golden-{name}-") as d:
        f = run.fly(Path(d) / "a", seed)
        try:
            how = check(
                name, f.prints, f.figures, again=lambda: run.fly(Path(d) / "b", seed).prints
            )
        except AssertionError as exc:
            print(f"golden: {name}: FAILED: {exc}")
            return 1
    print(f"golden: {name}: passed, {how}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.sitl.golden", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--record", nargs="*", metavar="NAME", choices=list(RUNS))
    g.add_argument("--check", metavar="NAME", choices=list(RUNS))
    g.add_argument("--compare", metavar="OLD.json", type=Path)
    g.add_argument("--platform", action="store_true", help="print this machine's platform")
    p.add_argument("--seed", type=int, help="with --check: fly the run with this seed instead")
    a = p.parse_args(argv)
    if a.platform:
        print(json.dumps(platform(), indent=1))
        return 0
    if a.record is not None:
        _record(a.record)
        return 0
    if a.compare is not None:
        _compare(a.compare)
        return 0
    return _check_cli(a.check, a.seed)


if __name__ == "__main__":
    raise SystemExit(main())
