"""`python -m sitl.swarm`: a fixed-wing swarm seeks a 3D source through MAVLink.

Three ways to fly the same scenario (sitl/scenario.py), each a runner of its own:

- lockstep (default, sitl/lockstep.py): N JSBSim aircraft with their flight stacks and MAVLink
  endpoints, in-memory transports carrying real MAVLink bytes, the bridge and the coordinator,
  all in this process on one simulated clock. Deterministic for a seed.
- `--realtime [--speedup X]` (sitl/realtime.py): one `python -m sitl.vehicle` process per
  aircraft on UDP 14540+i and the bridge in this process, paced to the wall clock.
- `--model unicycle` (sitl/baseline.py): the paper's ideal 3D unicycles at the same speed (no
  JSBSim, no MAVLink), the baseline the fixed-wing swarm is measured against.

`run(RunConfig(scenario, out_dir))` flies one run and writes its outputs (sitl/summary.py): in
`--out DIR` (default runs/<UTC timestamp>/) summary.json, series.npz (numpy/pandas), one MAVLink
telemetry log per aircraft (<sysid>.tlog, what the bridge received), swarm.png.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from aircraft.airframes import load_airframe
from aircraft.errors import FdmError
from bridge.transport import TransportError
from sitl.baseline import run_unicycle, simulate_unicycles
from sitl.lockstep import run_lockstep
from sitl.outputs import first_time_within
from sitl.realtime import run_realtime
from sitl.scenario import (
    ScenarioError,
    SwarmScenario,
    load_scenario,
    scenario_from_mapping,
)
from sitl.summary import print_summary, summarise, write_outputs
from sitl.wiring import RunConfig, RunError, limits_for, reach_radius_m

__all__ = ["RunConfig", "RunError", "run", "main"]


def run(cfg: RunConfig) -> dict:
    """Fly the run the config describes; returns the summary (also in out_dir/summary.json)."""
    sc = cfg.scenario
    try:
        af = load_airframe(sc.airframe)
        af.check_trim_airspeed(sc.airspeed_mps)
    except (FdmError, ValueError) as exc:
        raise ScenarioError(f"scenario key 'airspeed_mps' or 'airframe': {exc}") from None
    _prepare_out(cfg.out_dir)
    if sc.model == "unicycle":
        flight = run_unicycle(cfg)
    elif sc.realtime:
        flight = run_realtime(cfg)
    else:
        flight = run_lockstep(cfg)
    limits = limits_for(sc)
    summary = summarise(cfg, flight, limits)
    if sc.model == "jsbsim" and cfg.baseline:
        base = simulate_unicycles(sc, limits)
        summary["t_reach_unicycle_s"] = first_time_within(
            base["t_s"], base["dist_centroid_m"], reach_radius_m(sc, limits)
        )
    write_outputs(cfg, summary, flight.series, limits)
    return summary


def _prepare_out(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as exc:
        raise RunError(f"output directory {str(out)!r} cannot be written: {exc.strerror}") from None


# ---------------------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sitl.swarm",
        description="A JSBSim fixed-wing swarm seeks a 3D source through MAVLink.",
    )
    p.add_argument("--n", type=int, help="number of aircraft (>= 4; default 10)")
    p.add_argument("--seed", type=int, help="start positions are drawn from this seed")
    p.add_argument("--t-end-s", type=float, help="simulated duration, s")
    p.add_argument("--airspeed-mps", type=float, help="commanded (and trim) airspeed, m/s")
    p.add_argument("--model", choices=("jsbsim", "unicycle"), help="aircraft model")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), help="vehicle personality")
    p.add_argument("--field", choices=("measured", "virtual"), help="where sigma comes from")
    p.add_argument("--realtime", action="store_true", default=None, help="one process per vehicle")
    p.add_argument("--speedup", type=float, help="real time only: pace multiplier")
    p.add_argument("--scenario", type=Path, help="a TOML scenario file (flags override it)")
    g = p.add_argument_group("faults and weather")
    g.add_argument("--drop-rate", type=float, help="probability a datagram is lost (each way)")
    g.add_argument("--latency-ms", type=float, help="link latency, ms")
    g.add_argument("--jitter-ms", type=float, help="link jitter (uniform +-), ms")
    g.add_argument(
        "--link-outage",
        action="append",
        metavar="SYSID@T0-T1",
        help="no traffic to or from SYSID between T0 and T1 s (repeatable)",
    )
    g.add_argument(
        "--kill",
        action="append",
        metavar="SYSID@T",
        help="aircraft SYSID is lost at T s (repeatable)",
    )
    g.add_argument("--wind-ned-mps", metavar="N,E,D", help="steady wind (air velocity), m/s")
    g.add_argument(
        "--turbulence",
        choices=("none", "light", "moderate", "severe"),
        help="JSBSim's milspec turbulence",
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key file (32 raw bytes or 64 hex digits) for every link",
    )
    p.add_argument("--out", type=Path, help="output directory (default runs/<timestamp>/)")
    p.add_argument("--no-plot", action="store_true", help="skip the PNG figure")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary print")
    return p


_FLAG_KEYS = {
    "n": "n", "seed": "seed", "t_end_s": "t_end_s", "airspeed_mps": "airspeed_mps",
    "model": "model", "autopilot": "autopilot", "field": "field", "realtime": "realtime",
    "speedup": "speedup", "drop_rate": "drop_rate", "latency_ms": "latency_ms",
    "jitter_ms": "jitter_ms", "link_outage": "link_outages", "kill": "kills",
    "turbulence": "turbulence", "signing_key": "signing_key_file",
}  # fmt: skip


def config_from_args(args: argparse.Namespace) -> RunConfig:
    sc = load_scenario(args.scenario) if args.scenario else SwarmScenario()
    overrides = {
        key: getattr(args, flag)
        for flag, key in _FLAG_KEYS.items()
        if getattr(args, flag) is not None
    }
    if args.wind_ned_mps is not None:
        try:
            wind = [float(v) for v in args.wind_ned_mps.split(",")]
        except ValueError:
            wind = []
        if len(wind) != 3:
            raise ScenarioError(f"--wind-ned-mps {args.wind_ned_mps!r}: expected N,E,D in m/s")
        overrides["wind_ned_mps"] = wind
    sc = scenario_from_mapping(overrides, sc)
    out = args.out or Path("runs") / time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return RunConfig(scenario=sc, out_dir=out, quiet=args.quiet, plot=not args.no_plot)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        cfg = config_from_args(args)
        summary = run(cfg)
    except (ScenarioError, RunError, TransportError) as exc:
        print(f"sitl.swarm: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sitl.swarm: interrupted", file=sys.stderr)
        return 130
    if not args.quiet:
        print_summary(summary, cfg.out_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
