"""`python -m tests`: the whole suite in its tiers, as CI runs it (tests/conftest.py says which
test is in which): the fast and slow tiers together, one pytest-xdist worker per core with each
module kept on one worker (a module's fixtures fly its runs once), then the real-time tier by
itself, since its tests rest on the wall clock: its modules on the same workers, each module's
tests one after another (they wait on the clock far more than they compute, and each module
keeps to ports of its own). Arguments go to both pytest runs (e.g. `-q`, `-x`). Exit status:
pytest's, the first non-zero of the two."""

from __future__ import annotations

import os
import subprocess
import sys

NO_TESTS = 5  # pytest's exit status when a selection is empty


def main(argv: list[str]) -> int:
    workers = str(max(1, min(os.cpu_count() or 1, 8)))
    runs = [
        ["-m", "not realtime", "-n", workers, "--dist", "loadfile"],
        ["-m", "realtime", "-n", workers, "--dist", "loadfile"],
    ]
    status = 0
    for tier in runs:
        rc = subprocess.call([sys.executable, "-m", "pytest", *tier, *argv])
        if rc not in (0, NO_TESTS) and status == 0:
            status = rc
    return status


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
