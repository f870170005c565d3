"""Robot-steps per second of the ideal-kinematics simulator of `sitl.paper`.

    python bench/bench_paper.py [--steps K] [--seed S]

For N = 10, 1,000 and 100,000 robots it times both scenarios (thm: R_d the same for every robot;
ss: m_d recomputed every step from L_sigma of the whole swarm) with the per-step recording of
`sitl.paper` switched on where it fits in memory, and prints the ratio to the paper's own code,
about 4,500 robot-steps per second at N = 5 to 10. All numbers come from this one run.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controllers import so3  # noqa: E402
from controllers.attitude import gain_k1  # noqa: E402
from sitl.paper import SCENARIOS, simulate  # noqa: E402

PAPER_ROBOT_STEPS_PER_S = 4500.0
"""The paper's own code at N = 5 to 10 robots."""

RECORD_MAX_VALUES = 5_000_000
"""Per-step recording (as `sitl.paper` does) is off above this many robot-steps (memory)."""


def initial_swarm(scenario: str, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random positions and attitudes of the scale of the scenario's own initial conditions."""
    if scenario == "thm":
        pos = rng.uniform(-3.0, 3.0, size=(n, 3))
    else:
        pos = np.array([-65.0, -65.0, -65.0]) + rng.normal(scale=12.0, size=(n, 3))
    w = rng.normal(size=(n, 3))
    w *= (rng.uniform(0.0, np.pi, size=n) / np.linalg.norm(w, axis=-1))[:, None]
    return pos, so3.exp(w)


def time_one(
    scenario: str, n: int, steps: int, rng: np.random.Generator, repeats: int
) -> tuple[float, bool]:
    scn = SCENARIOS[scenario]
    pos, R = initial_swarm(scenario, n, rng)
    k_w = gain_k1(scn.omega_m_max_rps, scn.mu_star_rad)
    record = steps * n <= RECORD_MAX_VALUES
    # one short warm-up run (imports, caches), then the timed run
    simulate(scn, pos, R, k_w=k_w, n_steps=3, record=record)
    elapsed = np.inf
    for _ in range(repeats):  # the best of a few runs: the least disturbed by other load
        t0 = time.perf_counter()
        simulate(scn, pos, R, k_w=k_w, n_steps=steps, record=record)
        elapsed = min(elapsed, time.perf_counter() - t0)
    return n * steps / elapsed, record


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n", type=int, nargs="+", default=[10, 1_000, 100_000], help="swarm sizes")
    ap.add_argument(
        "--steps",
        type=int,
        default=None,
        help="steps per run (default: 2001 at N <= 1000, 100 at N = 100000)",
    )
    args = ap.parse_args(argv)  # fmt: skip
    rng = np.random.default_rng(args.seed)
    print(f"paper's code: ~{PAPER_ROBOT_STEPS_PER_S:,.0f} robot-steps/s at N = 5..10")
    print(
        f"{'scenario':>8} {'N':>8} {'steps':>6} {'record':>6} {'robot-steps/s':>15} {'x paper':>9}"
    )
    for n in args.n:
        steps = args.steps or (2001 if n <= 1_000 else 100)
        for scenario in ("thm", "ss"):
            rate, record = time_one(scenario, n, steps, rng, 3 if n <= 1_000 else 1)
            print(
                f"{scenario:>8} {n:>8,} {steps:>6} {'yes' if record else 'no':>6} "
                f"{rate:>15,.0f} {rate / PAPER_ROBOT_STEPS_PER_S:>9.1f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
