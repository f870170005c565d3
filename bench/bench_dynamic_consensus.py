"""How far each node's m_d_i is from the central m_d with the dynamic consensus over the radio,
against the 50-round static consensus, on a flown run's positions and readings.

    python -m sitl.swarm --n 10 --estimator consensus --comm-range-m 250 --mesh-drop-rate 0.1 \\
        --no-plot --quiet --out /tmp/dyn/c250
    python bench/bench_dynamic_consensus.py /tmp/dyn/c250 [--rate-hz 10] [--drop-rate 0.1] ...

The run's series (pos_ned_m and sigma per recorded tick, interpolated linearly to the exchange
times) are replayed open loop: every exchange, each node (controllers.dynamic_consensus
.DynamicConsensusNode) forms its message, bridge.mesh_codec encodes it as a MESH_MOMENTS frame,
sitl.radio.Radio carries the bytes (range from the true positions, loss per direction, latency,
rate and bandwidth caps) and the receivers decode what arrived before the next exchange. Each
node's m_d_i (compensated ascent, from its state) is compared with the central m_d (the same
estimate from the exact average of the moments) and so is the static consensus's m_d_i that the
run flew (`m_d_estimate_ned`). Prints the angles' median, 95th percentile and maximum over the
approach (t <= t_reach) and after it, and the radio's per-node maxima.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bridge.mesh_codec import MeshLink  # noqa: E402
from controllers import consensus as cs  # noqa: E402
from controllers import dynamic_consensus as dc  # noqa: E402
from sitl.radio import Radio, RadioConfig  # noqa: E402

MIN_LAMBDA_M2 = 1.0
"""A floor for P's smallest eigenvalue: the comparison is of directions, not of the hold rule."""


ASCENT = ["compensated"]


def m_d_of(z: np.ndarray) -> np.ndarray:
    """(N, 3) m_d (compensated: the full Hessian's, 10 aircraft) from averaged moments; NaN
    where unusable."""
    _, _, _, _, m, usable = cs.estimates(
        z, MIN_LAMBDA_M2, ascent=ASCENT[0], compensate=True, hessian=True
    )
    return np.where(usable[:, None], m, np.nan)


def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)
    return np.arccos(cos)


def replay(run: Path, args) -> dict:
    z = np.load(run / "series.npz")
    summary = json.loads((run / "summary.json").read_text())
    t_rec, pos_rec, sig_rec = z["t_s"], z["pos_ned_m"], z["sigma"]
    n = pos_rec.shape[1]
    period = 1.0 / args.rate_hz
    t_ex = np.arange(0.0, t_rec[-1], period)
    pos = np.stack(
        [np.stack([np.interp(t_ex, t_rec, pos_rec[:, i, a]) for a in range(3)], axis=-1)
         for i in range(n)], axis=1,
    )  # fmt: skip
    sig = np.stack([np.interp(t_ex, t_rec, sig_rec[:, i]) for i in range(n)], axis=1)
    config = RadioConfig(
        comm_range_m=args.range_m,
        mesh_drop_rate=args.drop_rate,
        mesh_latency_ms=args.latency_ms,
        mesh_bandwidth_bps=args.bandwidth_bps,
        mesh_rate_hz=args.rate_cap_hz,
    )
    radio = Radio(n, config, np.random.default_rng([args.seed, 7000002]))
    nodes = [dc.DynamicConsensusNode(i) for i in range(n)]
    links = [MeshLink(i) for i in range(n)]
    inbox: list[list[bytes]] = [[] for _ in range(n)]
    err_dyn = np.full((len(t_ex), n), np.nan)
    wall = time.perf_counter()
    for k, t in enumerate(t_ex):
        frames = []
        for i in range(n):
            got = [m for f in inbox[i] for m in links[i].decode(f)]
            frames.append(links[i].encode(nodes[i].exchange(k, pos[k, i], sig[k, i], got)))
        for i in range(n):
            radio.send(t + 1e-4 * i, i, frames[i], pos[k])
        inbox = radio.deliver(t + period - 1e-3)
        states = np.stack([nd.state for nd in nodes])
        central = m_d_of(cs.local_moments(pos[k], sig[k]).mean(axis=0)[None, :])[0]
        err_dyn[k] = angle(m_d_of(states), central[None, :])
    wall = time.perf_counter() - wall
    # the static consensus the run flew, at its recorded ticks
    central_rec = np.stack(
        [m_d_of(cs.local_moments(pos_rec[j], sig_rec[j]).mean(axis=0)[None, :])[0]
         for j in range(len(t_rec))]
    )  # fmt: skip
    err_static = angle(z["m_d_estimate_ned"], central_rec[:, None, :])
    t_reach = summary.get("t_reach_s") or t_rec[-1]
    settle_s = args.settle_s

    def stats(err, t, lo, hi):
        e = err[(t >= lo) & (t <= hi)]
        e = e[np.isfinite(e)]
        unusable = float(np.mean(~np.isfinite(err[(t >= lo) & (t <= hi)])))
        if e.size == 0:
            return dict(median=np.nan, p95=np.nan, max=np.nan, unusable=unusable)
        return dict(median=float(np.median(e)), p95=float(np.percentile(e, 95)),
                    max=float(e.max()), unusable=unusable)  # fmt: skip

    return dict(
        t_reach_s=float(t_reach),
        dynamic_approach=stats(err_dyn, t_ex, settle_s, t_reach),
        dynamic_after=stats(err_dyn, t_ex, t_reach, t_ex[-1]),
        static_approach=stats(err_static, t_rec, settle_s, t_reach),
        static_after=stats(err_static, t_rec, t_reach, t_rec[-1]),
        radio=radio.summary(),
        exchanges=len(t_ex),
        wall_s=wall,
        series=dict(t_ex=t_ex, err_dyn=err_dyn, t_rec=t_rec, err_static=err_static),
    )


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("run", type=Path, help="a consensus run's --out directory")
    p.add_argument("--rate-hz", type=float, default=10.0, help="exchanges per second")
    p.add_argument("--rate-cap-hz", type=float, default=10.0, help="the radio's mesh_rate_hz")
    p.add_argument("--drop-rate", type=float, default=0.1, help="mesh_drop_rate per direction")
    p.add_argument("--range-m", type=float, default=250.0, help="comm_range_m")
    p.add_argument("--latency-ms", type=float, default=20.0, help="mesh_latency_ms")
    p.add_argument("--bandwidth-bps", type=float, default=1500.0, help="bytes per second")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--ascent", choices=("compensated", "paper"), default="compensated")
    p.add_argument("--dump", type=Path, help="write the angles' series to this .npz")
    p.add_argument("--settle-s", type=float, default=5.0, help="start of the approach window")
    args = p.parse_args(argv)
    ASCENT[0] = args.ascent
    out = replay(args.run, args)
    print(f"run {args.run}  t_reach {out['t_reach_s']:.1f} s  {out['exchanges']} exchanges at "
          f"{args.rate_hz:g} Hz, loss {args.drop_rate:g}, range {args.range_m:g} m, "
          f"{args.ascent} m_d, "
          f"{out['wall_s']:.1f} s wall")  # fmt: skip
    print("angle(m_d_i, central m_d), rad     median     p95      max   unusable")
    for key in ("dynamic_approach", "static_approach", "dynamic_after", "static_after"):
        s = out[key]
        print(f"  {key:<30} {s['median']:8.4f} {s['p95']:8.4f} {s['max']:8.4f} "
              f"{s['unusable']:8.3f}")  # fmt: skip
    print("radio:", json.dumps(out["radio"]))
    if args.dump is not None:
        np.savez_compressed(args.dump, **out["series"])


if __name__ == "__main__":
    main()
