"""Real-time load: N `sitl.vehicle` processes and the bridge on one machine, paced to the wall.

    python bench/bench_realtime_load.py [--n 50] [--wall-s 60] [--base-port 14540]

Flies `python -m sitl.swarm --realtime --n N` for the given wall time and prints, over every
vehicle, the longest gap between two HEARTBEATs seen by the bridge (the bar: under 3 s, when MAVSDK
and PX4 would drop the vehicle) and the setpoint rate each vehicle received, against the nominal
rate (the bar: at least 95 %). The numbers come from the run's summary.json (bridge counters and
the stats line each vehicle prints when it stops).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.scenario import SwarmScenario  # noqa: E402
from sitl.swarm import RunConfig, run  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python bench/bench_realtime_load.py",
        description="N sitl.vehicle processes and the bridge on this machine, paced to the wall "
        "clock: prints the longest HEARTBEAT gap and the setpoint rate each vehicle received, "
        "and PASS or FAIL against the bars (gap < 3 s, rate >= 95 %% of nominal).",
    )
    ap.add_argument(
        "--n", type=int, default=50, metavar="N", help="number of vehicles (default 50)"
    )
    ap.add_argument(
        "--wall-s", type=float, default=60.0, metavar="S",
        help="flight time, s of wall clock (default 60; start and stop add some)",
    )  # fmt: skip
    ap.add_argument(
        "--base-port", type=int, default=14540, metavar="PORT",
        help="vehicle i sends to UDP PORT + i (default 14540)",
    )  # fmt: skip
    return ap


def main() -> int:
    args = build_parser().parse_args()
    sc = dataclasses.replace(
        SwarmScenario(n=args.n, t_end_s=args.wall_s),
        realtime=True,
        base_port=args.base_port,
        spread_horizontal_m=max(150.0, 25.0 * args.n**0.5),
    )
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.monotonic()
        s = run(RunConfig(sc, Path(tmp), quiet=True, plot=False, baseline=False))
        wall = time.monotonic() - t0
    links = s["links"]
    gaps = [v["max_heartbeat_gap_wall_s"] for v in links.values()]
    rates = [v["received_rate_hz"] or 0.0 for v in links.values()]
    got = [v["setpoints_received_by_vehicle"] or 0 for v in links.values()]
    sent = [v["setpoints_sent"] for v in links.values()]
    nominal = s["setpoint_hz"]
    worst = min(rates) / nominal
    print(f"{args.n} vehicles, {args.wall_s:.0f} s of flight ({wall:.0f} s with start and stop)")
    print(f"heartbeat gap: max {max(gaps):.2f} s, mean of maxima {sum(gaps) / len(gaps):.2f} s")
    print(
        f"setpoints received: min {min(rates):.2f} Hz ({worst:.1%} of {nominal} Hz), "
        f"mean {sum(rates) / len(rates):.2f} Hz; received/sent {sum(got) / max(1, sum(sent)):.4f}"
    )
    print(f"lost {s['lost']}, failsafes {s['failsafes']}, released {len(s['released'])}/{args.n}")
    ok = max(gaps) < 3.0 and worst >= 0.95 and not s["lost"]
    print("PASS" if ok else "FAIL", "(bars: heartbeat gap < 3 s, received rate >= 95 %)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
