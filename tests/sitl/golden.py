"""Golden fingerprints of deterministic runs: the SHA-256 of every series array (and of the paper
simulations' JSON), recorded with the versions of the numerical libraries that produced them.

A run that should not have changed compares its fingerprint with the recorded one: with the same
jsbsim, numpy, scipy and pymavlink the arrays must be identical bit for bit. With other versions,
floating point may differ in the last bits and grow over a run, so only the recorded figures are
compared, within a tolerance.

    python -m tests.sitl.golden --write NAME SERIES.npz [FIGURE=VALUE ...]

records a run's fingerprint (used once, on the code before a change that must keep the figures).
"""

from __future__ import annotations

import hashlib
import json
import sys
from importlib.metadata import version
from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).with_name("data") / "golden.json"
LIBRARIES = ("jsbsim", "numpy", "scipy", "pymavlink")


def versions() -> dict[str, str]:
    return {lib: version(lib) for lib in LIBRARIES}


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


def load() -> dict:
    return json.loads(GOLDEN.read_text())


def check(name: str, prints: dict[str, str], figures: dict[str, float], rel: float = 0.02) -> None:
    """Assert that a run matches its recorded fingerprint (same library versions) or, with other
    versions, its recorded figures within `rel`."""
    g = load()
    rec = g["runs"][name]
    if g["versions"] == versions():
        changed = sorted(k for k in rec["fingerprint"] if prints.get(k) != rec["fingerprint"][k])
        assert not changed, f"{name}: arrays no longer bitwise identical: {changed}"
        assert set(prints) == set(rec["fingerprint"]), f"{name}: other arrays than recorded"
    for k, v in rec["figures"].items():
        got = figures[k]
        if v is None or got is None:
            assert got == v, (name, k, got, v)
        else:
            assert abs(got - v) <= rel * max(abs(v), 1.0), (name, k, got, v)


def _write(argv: list[str]) -> None:
    name, path, *pairs = argv
    g = load() if GOLDEN.exists() else {"versions": versions(), "runs": {}}
    if g["versions"] != versions():
        raise SystemExit(f"recorded with {g['versions']}, this is {versions()}")
    if path.endswith(".npz"):
        with np.load(path) as z:
            prints = fingerprint({k: z[k] for k in z.files})
    else:
        prints = json_fingerprint(json.loads(Path(path).read_text()), ignore=("initial",))
    figures = {}
    for p in pairs:
        k, _, v = p.partition("=")
        figures[k] = None if v == "None" else float(v)
    g["runs"][name] = {"fingerprint": prints, "figures": figures}
    GOLDEN.parent.mkdir(exist_ok=True)
    GOLDEN.write_text(json.dumps(g, indent=1, sort_keys=True) + "\n")


if __name__ == "__main__":
    if sys.argv[1:2] != ["--write"]:
        raise SystemExit(__doc__)
    _write(sys.argv[2:])
