"""Campaign throughput on a LocalCluster of 1 and of 2 worker processes, in one run.

    python bench/bench_campaign.py [--runs R] [--n N] [--t-end-s T] [--repeats K]

Flies the same campaign (R lockstep runs of N aircraft for T simulated seconds, seeds 1..R, no
unicycle baseline, no per-run folders) with `sitl.campaign.run_campaign` on a LocalCluster of one
worker and then of two (alternating, K times), each in a new temporary directory, and prints side
by side: runs per minute of wall time (the whole campaign as a user waits for it: the cluster's
start, the runs, runs.csv and the figure), the parallelism actually had (the runs' own wall
times summed, over the campaign's), a run's mean wall time (it grows when the workers share
cores with other work), and the speed-up of two workers over one. The speed-up is
what matters; the aim is near 2 on a 2-core machine. The load average before each campaign is
printed with it: other work on the machine takes cores from the workers.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sitl.campaign import campaign_from_mapping, run_campaign  # noqa: E402


def campaign(runs: int, n: int, t_end_s: float):
    return campaign_from_mapping(
        dict(
            baseline=False,
            base=dict(n=n, t_end_s=t_end_s),
            sweep=dict(seed=list(range(1, runs + 1))),
        )
    )


def measure(camp, workers: int) -> dict:
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp:
        res = run_campaign(camp, Path(tmp) / "out", workers=workers, quiet=True)
        with open(Path(tmp) / "out" / "runs.csv", newline="") as f:
            rows = list(csv.DictReader(f))
    if res.counts.ok + res.counts.degenerate != res.counts.runs:
        raise SystemExit(f"bench_campaign: {res.counts.failed} runs failed with {workers} workers")
    busy = sum(float(r["wall_s"]) for r in rows)
    return dict(
        workers=workers,
        wall_s=res.wall_s,
        per_min=60.0 * res.counts.runs / res.wall_s,
        parallel=busy / res.wall_s,
        run_s=busy / len(rows),
        load=load,
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python bench/bench_campaign.py", description=__doc__)
    p.add_argument("--runs", type=int, default=8, help="runs in the campaign (default 8)")
    p.add_argument("--n", type=int, default=4, help="aircraft per run (default 4)")
    p.add_argument("--t-end-s", type=float, default=30.0, help="simulated s per run (default 30)")
    p.add_argument("--repeats", type=int, default=1, help="campaigns per worker count (default 1)")
    args = p.parse_args(argv)
    camp = campaign(args.runs, args.n, args.t_end_s)
    print(
        f"campaign: {args.runs} lockstep runs of {args.n} aircraft for {args.t_end_s:g} s, "
        f"on a LocalCluster; {os.cpu_count()} cores"
    )
    results: dict[int, list[dict]] = {1: [], 2: []}
    for _ in range(args.repeats):
        for w in (1, 2):
            results[w].append(measure(camp, w))
    print(
        f"{'workers':>8} {'wall s':>8} {'runs/min':>9} {'parallelism':>12} "
        f"{'s per run':>10} {'load before':>12}"
    )
    med = {}
    for w, rs in results.items():
        for r in rs:
            print(
                f"{w:>8} {r['wall_s']:>8.1f} {r['per_min']:>9.1f} {r['parallel']:>12.2f} "
                f"{r['run_s']:>10.2f} {r['load']:>12.2f}"
            )
        med[w] = statistics.median(r["per_min"] for r in rs)
    print(
        f"speed-up, 2 workers over 1: {med[2] / med[1]:.2f} "
        f"({med[1]:.1f} -> {med[2]:.1f} runs per minute, medians over {args.repeats})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
