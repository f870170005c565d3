"""A node's CPU in real time: one `python -m bridge --node` process per aircraft, at N = 10 and 20.

    python bench/bench_node_cpu.py [--n 10 20] [--wall-s 40] [--comm-range-m 5000]
        [--speedup 1] [--base-port 16540]

Flies `python -m sitl.swarm --realtime --bridges per-aircraft --n N` for each N and measures,
from outside, every node process's CPU: its utime + stime from /proc/<pid>/stat (fields 14 and
15, in clock ticks) sampled once the nodes fly (3 s after every node's record has a row) and
again just before the end, over the wall time between the samples (psutil is not a dependency:
/proc is what it reads on Linux). Also the runner's (the mesh relay and the watch, in one
process) and the vehicles' mean. At `--comm-range-m 5000` every node hears every other: N - 1
frames in per slot, the most a node decodes and folds into its exchange.

It prints per N: the node CPU mean and max (% of one core), the CPU per mesh exchange (ms,
from the node's frames sent), the setpoint ticks a node achieved against the nominal 24 Hz
(from its records: a starved node falls behind), the runner's and a vehicle's CPU, and the
load average while it ran (a shared machine's other load shows there).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TICK_HZ = os.sysconf("SC_CLK_TCK")
RECORD_EVERY_TICKS = 3  # bridge/node_cli.py: one recorded row per 3 setpoint ticks


def cpu_ticks(pid: int) -> int | None:
    """utime + stime of a process, in clock ticks (None: gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return int(fields[11]) + int(fields[12])  # fields 14 and 15, counted from after the name


def processes(port: int, n: int) -> dict[str, list[int]]:
    """The run's node and vehicle processes, by the unique ports on their command lines."""
    tags = [f"127.0.0.1:{port + i}".encode() for i in range(n)]
    out: dict[str, list[int]] = {"node": [], "vehicle": []}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if any(t in c for c in cmd for t in tags):
            out["node" if b"--node" in cmd else "vehicle"].append(int(d.name))
    return out


def sample(pids: list[int]) -> dict[int, int]:
    return {p: t for p in pids if (t := cpu_ticks(p)) is not None}


def one(n: int, wall_s: float, comm_range_m: float, speedup: float, port: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        t_end = wall_s * speedup
        p = subprocess.Popen(
            [sys.executable, "-m", "sitl.swarm", "--realtime", "--bridges", "per-aircraft",
             "--n", str(n), "--t-end-s", f"{t_end:g}", "--speedup", f"{speedup:g}",
             "--comm-range-m", f"{comm_range_m:g}", "--base-port", str(port), "--gcs-port", "0",
             "--out", str(out), "--quiet", "--no-plot"],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            records = [out / f"node-{i}.jsonl" for i in range(1, n + 1)]
            t0 = time.monotonic()
            while not all(r.exists() and r.stat().st_size > 0 for r in records):
                if p.poll() is not None or time.monotonic() - t0 > 120:
                    raise SystemExit(f"N = {n}: the nodes never flew: {p.communicate()[1]}")
                time.sleep(0.2)
            t_fly = time.monotonic()  # the swarm's t = 0, within a row's time
            time.sleep(3.0)
            procs = processes(port, n)
            pids = procs["node"] + procs["vehicle"] + [p.pid]
            load0 = os.getloadavg()[0]
            a, wa = sample(pids), time.monotonic()
            time.sleep(max(t_fly + wall_s - 2.0 - time.monotonic(), 1.0))
            b, wb = sample(pids), time.monotonic()
            load1 = os.getloadavg()[0]
            _, err = p.communicate(timeout=120)
        finally:
            if p.poll() is None:
                p.kill()
                p.communicate()
        if p.returncode != 0:
            raise SystemExit(f"N = {n}: the run failed ({p.returncode}): {err}")
        s = json.loads((out / "summary.json").read_text())
        rows = [len(r.read_text().splitlines()) for r in records]

    def pct(pid: int) -> float | None:
        if pid not in a or pid not in b:
            return None
        return 100.0 * (b[pid] - a[pid]) / TICK_HZ / (wb - wa)

    node = [v for q in procs["node"] if (v := pct(q)) is not None]
    veh = [v for q in procs["vehicle"] if (v := pct(q)) is not None]
    sent = [nd["msgs_sent"] for nd in s["nodes"]]
    cpu_s = [nd["cpu_s"] for nd in s["nodes"] if nd.get("cpu_s") is not None]
    flown = s["t_flown_s"]
    return dict(
        n=n,
        node_cpu_mean_pct=sum(node) / len(node),
        node_cpu_max_pct=max(node),
        node_cpu_ms_per_exchange=1000.0 * sum(cpu_s) / max(sum(sent), 1),
        node_tick_rate_hz_min=min(rows) * RECORD_EVERY_TICKS / flown,
        runner_cpu_pct=pct(p.pid),
        vehicle_cpu_mean_pct=sum(veh) / len(veh) if veh else None,
        loadavg=(load0, load1),
        mesh_msgs_per_s_max=s["mesh_msgs_per_s_max"],
        mesh_tx_bytes_per_s_max=s["mesh_tx_bytes_per_s_max"],
    )


def main() -> int:
    ap = argparse.ArgumentParser(prog="python bench/bench_node_cpu.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--n", type=int, nargs="+", default=[10, 20], metavar="N")
    ap.add_argument(
        "--wall-s",
        type=float,
        default=40.0,
        metavar="S",
        help="flight per N, s of wall clock (default 40; start and stop add some)",
    )
    ap.add_argument("--comm-range-m", type=float, default=5000.0, metavar="M")
    ap.add_argument("--speedup", type=float, default=1.0, metavar="X")
    ap.add_argument("--base-port", type=int, default=16540, metavar="PORT")
    args = ap.parse_args()
    print(f"{'N':>3} {'node CPU mean':>14} {'max':>6} {'ms/exchange':>12} {'ticks Hz min':>13} "
          f"{'runner':>7} {'vehicle':>8}  load avg")  # fmt: skip
    for n in args.n:
        r = one(n, args.wall_s, args.comm_range_m, args.speedup, args.base_port)
        print(f"{r['n']:>3} {r['node_cpu_mean_pct']:>13.1f}% {r['node_cpu_max_pct']:>5.1f}% "
              f"{r['node_cpu_ms_per_exchange']:>12.2f} {r['node_tick_rate_hz_min']:>13.1f} "
              f"{r['runner_cpu_pct']:>6.1f}% {r['vehicle_cpu_mean_pct']:>7.1f}%  "
              f"{r['loadavg'][0]:.1f} -> {r['loadavg'][1]:.1f}   (mesh max "
              f"{r['mesh_msgs_per_s_max']} msg/s, {r['mesh_tx_bytes_per_s_max']} B/s)",
              flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
