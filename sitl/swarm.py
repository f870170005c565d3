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
`--out DIR` (new or empty; default a new runs/<UTC time>-<random>/) summary.json, series.npz
(numpy/pandas), one MAVLink telemetry log per aircraft (<sysid>.tlog, both directions), the figure
set swarm.png (`--plot-format pdf|svg` for the others), and error.log with the traceback of a
flight that failed.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import secrets
import signal
import sys
import textwrap
import threading
import time
from pathlib import Path

from bridge.transport import TransportError
from controllers.airframes import airframe_names, load_airframe
from controllers.errors import FdmError, TrimError
from controllers.source_seeking import ASCENT_FORMS, MIN_COMPENSATED_ROBOTS
from controllers.steering import DESIRED_ROLLS
from controllers.types import Personality
from sitl.baseline import UnicycleFlightError, run_unicycle, simulate_unicycles
from sitl.description import TURBULENCE
from sitl.lockstep import run_lockstep
from sitl.outputs import PLOT_FORMATS, OutputError, atomic_write, first_time_within
from sitl.realtime import run_realtime
from sitl.scenario import (
    BRIDGES,
    COHESION_SHARE,
    DEFAULT_SPREAD_M,
    ScenarioError,
    SwarmScenario,
    keys_help,
    load_scenario,
    scenario_from_mapping,
)
from sitl.summary import print_summary, summarise, write_outputs
from sitl.wiring import (
    Interrupted,
    RunConfig,
    RunError,
    check_memory,
    limits_for,
    reach_radius_m,
)

__all__ = ["RunConfig", "RunError", "run", "main"]


def run(cfg: RunConfig) -> dict:
    """Fly the run the config describes and write its outputs; returns the summary (also in
    out_dir/summary.json).

    A flight stopped early (SIGINT, SIGTERM, an error) still writes what it flew, with the
    summary's `complete` false and `incomplete_reason` saying why; the summary's `degenerate`
    lists what makes a finished run not worth reading (a vehicle that got too few setpoints).
    Raises ScenarioError or RunError before anything flies, OutputError if an output cannot be
    written.
    """
    sc = cfg.scenario
    try:
        af = load_airframe(sc.airframe)
        af.check_trim_airspeed(sc.airspeed_mps, sc.origin[2] + sc.alt_m + sc.spread_vertical_m)
    except (FdmError, ValueError) as exc:
        raise ScenarioError(
            f"scenario key 'airspeed_mps', 'alt_m' or 'airframe': {exc}",
            why=str(exc),
            related=("airspeed_mps", "alt_m", "airframe"),
        ) from None
    sc.start_positions_ned_m()  # a spread too small for n is refused before anything is made
    check_memory(sc)
    made = prepare_out(cfg.out_dir, cfg.overwrite)
    try:
        if sc.model == "unicycle":
            flight = run_unicycle(cfg)
        elif sc.realtime:
            flight = run_realtime(cfg)
        else:
            flight = run_lockstep(cfg)
    except TrimError as exc:  # before the flight: JSBSim cannot start an aircraft there
        _remove_made(cfg.out_dir, made)
        raise ScenarioError(
            f"scenario keys 'alt_m' and 'airspeed_mps': {exc}",
            why=str(exc),
            related=("alt_m", "airspeed_mps"),
        ) from None
    limits = limits_for(sc)
    summary = summarise(cfg, flight, limits)
    base = None
    if sc.model == "jsbsim" and cfg.baseline and flight.stopped_by is None:
        try:
            base = simulate_unicycles(sc, limits)
        except UnicycleFlightError:  # the ideal unicycles found no direction: none to compare
            summary["t_reach_unicycle_s"] = None
        else:
            summary["t_reach_unicycle_s"] = first_time_within(
                base["t_s"], base["dist_centroid_m"], reach_radius_m(sc, limits)
            )
    if flight.traceback:
        atomic_write(cfg.out_dir / "error.log", lambda f: f.write(flight.traceback.encode()))
    write_outputs(cfg, summary, flight.series, limits, baseline=base)
    return summary


def prepare_out(out: Path, overwrite: bool = False) -> bool:
    """Make the run directory; True if it was made here. An existing non-empty one is refused
    (two runs never mix their files) unless `overwrite`, which empties it first of the files a
    previous run wrote, as its summary.json lists them (`outputs`), and of nothing else: a
    directory with any other file, or with no summary of a run, is refused naming them, nothing
    deleted."""
    out = Path(out)
    try:
        made = not out.exists()
        entries = sorted(out.iterdir()) if out.is_dir() else []
    except OSError as exc:
        raise RunError(f"output directory {str(out)!r} cannot be read: {exc.strerror}") from None
    if entries and not overwrite:
        raise RunError(
            f"output directory {str(out)!r} is not empty ({len(entries)} entries): give "
            "--overwrite to replace the run in it, or another --out"
        )
    if entries:
        ours = previous_run_outputs(out)
        foreign = [e.name for e in entries if not _is_listed(e, ours)]
        if foreign:
            more = f" and {len(foreign) - 5} more" if foreign[5:] else ""
            shown = ", ".join(foreign[:5]) + more
            why = (
                "that its summary.json does not list as a run's outputs"
                if ours is not None
                else "and no summary.json of a run (a run's summary lists the files it wrote)"
            )
            raise RunError(
                f"output directory {str(out)!r} holds files {why}: {shown}; --overwrite "
                "removes only a previous run's files: nothing was deleted"
            )
    try:
        for e in entries:
            e.unlink()
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as exc:
        raise RunError(f"output directory {str(out)!r} cannot be written: {exc.strerror}") from None
    return made


def previous_run_outputs(out: Path) -> set[str] | None:
    """The files a previous run in `out` wrote, from its summary.json's `outputs` (with the
    summary itself); None when `out` holds no readable summary of a run."""
    try:
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    names = summary.get("outputs") if isinstance(summary, dict) else None
    if not (isinstance(names, list) and isinstance(summary.get("scenario"), dict)):
        return None
    if not all(isinstance(x, str) and x and "/" not in x and x not in (".", "..") for x in names):
        return None
    return {*names, "summary.json"}


def _is_listed(path: Path, ours: set[str] | None) -> bool:
    if ours is None or path.is_symlink() or not path.is_file():
        return False
    name = path.name
    if name in ours:
        return True
    # what a run stopped while writing a file leaves: its temporary file (outputs.atomic_write)
    head, _, tail = name.rpartition(".")
    stem, _, pid = head.rpartition(".")
    return tail == "tmp" and pid.isdigit() and stem.startswith(".") and stem[1:] in ours


def _remove_made(out: Path, made: bool) -> None:
    """After input refused once the run directory exists: remove the files the runner wrote
    there (the directory was empty when the run began), and the directory if it was made for
    the run."""
    with contextlib.suppress(OSError):
        for e in out.iterdir():
            if e.is_file() and not e.is_symlink():
                e.unlink()
        if made:
            out.rmdir()


def default_out_dir(root: Path = Path("runs")) -> Path:
    """A new directory under `root` named by the UTC time and a random suffix, so that two runs
    started in the same second never share one."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    for _ in range(100):
        out = root / f"{stamp}-{secrets.token_hex(3)}"
        try:
            out.mkdir(parents=True, exist_ok=False)
        except FileExistsError:
            continue
        except OSError as exc:
            why = exc.strerror
            raise RunError(f"cannot make a run directory in {str(root)!r}: {why}") from None
        return out
    raise RunError(f"cannot make a new run directory in {str(root)!r}")


# ---------------------------------------------------------------------------------------- CLI


_D = SwarmScenario()  # the embedded scenario, whose values are the flags' defaults


def _vec(v) -> str:
    return ",".join(f"{x:g}" for x in v)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sitl.swarm",
        description=textwrap.fill(
            "A JSBSim fixed-wing swarm seeks a 3D source through MAVLink. Lockstep "
            "(deterministic) by default; --realtime runs one vehicle process per aircraft.",
            HELP_WIDTH,
        ),
        epilog=scenario_keys_epilog(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--n", type=int, metavar="N", help=f"number of aircraft, >= 4 (default {_D.n})")
    p.add_argument(
        "--seed",
        type=int,
        metavar="S",
        help=f"start positions are drawn from this seed (default {_D.seed})",
    )
    p.add_argument(
        "--t-end-s",
        type=float,
        metavar="T",
        help=f"simulated duration, s (default {_D.t_end_s:g}; with --realtime that much wall "
        "time divided by --speedup)",
    )
    p.add_argument(
        "--airframe",
        metavar="NAME",
        help=f"the airframe catalogue's aircraft ({', '.join(airframe_names())}; default "
        f"{_D.airframe})",
    )
    p.add_argument(
        "--airspeed-mps",
        type=float,
        help=f"commanded (and trim) airspeed, m/s (default: the airframe's cruise airspeed, "
        f"{_D.airspeed_mps:g} for the {_D.airframe})",
    )
    p.add_argument(
        "--model",
        choices=("jsbsim", "unicycle"),
        help=f"aircraft model (default {_D.model})",
    )
    p.add_argument(
        "--autopilot",
        choices=[x.value for x in Personality],
        help=f"vehicle personality (default {_D.autopilot})",
    )
    p.add_argument(
        "--field",
        choices=("measured", "virtual"),
        help=f"where sigma comes from (default {_D.field})",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        default=None,
        help="one vehicle process per aircraft, paced to the wall clock: a run lasts t_end_s / "
        f"speedup of wall time ({_D.t_end_s:g} s by default; default: lockstep)",
    )
    p.add_argument(
        "--speedup",
        type=float,
        help=f"real time only: simulated s per wall s, at most 1000 (default {_D.speedup:g})",
    )
    p.add_argument(
        "--base-port",
        type=int,
        help="real time only: vehicle i sends to UDP base-port + i, where the bridge listens "
        f"(default {_D.base_port})",
    )
    p.add_argument(
        "--gcs-port",
        type=int,
        help="real time only: every vehicle's ground-station link sends to this UDP port, where "
        f"QGroundControl or MAVProxy listens; 0 for none (default {_D.gcs_port})",
    )
    p.add_argument(
        "--on-takeover",
        choices=("drop", "release-all"),
        help="when a pilot takes one aircraft: drop it from the swarm and fly the others on, or "
        f"release every aircraft (default {_D.on_takeover})",
    )
    p.add_argument(
        "--scenario",
        type=Path,
        metavar="FILE.toml",
        help="a TOML scenario file, keys of sitl.scenario.SwarmScenario, listed below (flags "
        "override it; default: the embedded scenario)",
    )
    w = p.add_argument_group("where the swarm starts and the field it seeks")
    w.add_argument(
        "--source-ned",
        metavar="N,E,D",
        help="the source, m north, east and down of the origin (down < 0 is up; default "
        f"{_vec(_D.source_ned_m)}, {-_D.source_ned_m[2] - _D.alt_m:g} m above the mean start "
        "height)",
    )
    w.add_argument(
        "--field-scale-m",
        metavar="L|N,E,D",
        help="the Gaussian field's scale lengths, m, north, east and down, or one for all three "
        f"(default {_vec(_D.field_scale_m)})",
    )
    w.add_argument(
        "--alt-m",
        type=float,
        metavar="H",
        help=f"mean start height above the origin, m (default {_D.alt_m:g})",
    )
    w.add_argument(
        "--spread-m",
        type=float,
        metavar="S",
        help="start positions uniform in +-S m north and east of the origin (default "
        f"{DEFAULT_SPREAD_M:g} up to ten aircraft, {DEFAULT_SPREAD_M:g} sqrt(n / 10) beyond)",
    )
    w.add_argument(
        "--spread-vertical-m",
        type=float,
        metavar="V",
        help=f"and +-V m in height about --alt-m (default {_D.spread_vertical_m:g})",
    )
    g = p.add_argument_group("faults and weather")
    g.add_argument(
        "--drop-rate",
        type=float,
        help=f"probability a datagram is lost, each way (default {_D.drop_rate:g})",
    )
    g.add_argument("--latency-ms", type=float, help=f"link latency, ms (default {_D.latency_ms:g})")
    g.add_argument(
        "--jitter-ms",
        type=float,
        help=f"link jitter (uniform +-), ms (default {_D.jitter_ms:g})",
    )
    g.add_argument(
        "--link-outage",
        action="append",
        metavar="SYSID@T0-T1",
        help="no traffic to or from SYSID between T0 and T1 s, T0 before --t-end-s "
        "(repeatable; default none)",
    )
    g.add_argument(
        "--kill",
        action="append",
        metavar="SYSID@T",
        help="aircraft SYSID is lost at T s, before --t-end-s (repeatable; default none)",
    )
    g.add_argument(
        "--wind-ned-mps",
        metavar="N,E,D",
        help="steady wind (air velocity), m/s (default 0,0,0)",
    )
    g.add_argument(
        "--turbulence",
        choices=TURBULENCE,
        help="MIL-F-8785C's Dryden turbulence at the height above the ground (default "
        f"{_D.turbulence})",
    )
    d = p.add_argument_group("guidance (how each aircraft flies its m_d)")
    d.add_argument(
        "--desired-roll",
        choices=DESIRED_ROLLS,
        help="how the desired attitude R_d is built from m_d: transported, the path frame "
        "turned by the smallest rotation onto the target (continuous for every m_d, the "
        "vertical included); aircraft_turn, the wings-level frame along the target banked by the "
        "aircraft's bank (it jumps as m_d passes the vertical); aircraft and level, the older "
        f"forms without the turn-round target (default {_D.desired_roll})",
    )
    d.add_argument(
        "--separation-m",
        type=float,
        metavar="M",
        help="the separation minimum the guidance keeps between two aircraft, m; 0 turns the "
        "separation term off (the paper's law alone; default: the airframe's, "
        f"{_D.separation_m:g} m for the {_D.airframe})",
    )
    d.add_argument(
        "--dispersion-floor-m2",
        type=float,
        metavar="F",
        help="the floor on lambda_min(P) that the dispersion term keeps, m^2; 0 turns it off "
        f"(default {_D.dispersion_floor_m2:g})",
    )
    r = p.add_argument_group("the vehicles' field sensor (readings as a sensor gives them)")
    r.add_argument(
        "--reading-noise-rel",
        type=float,
        metavar="R",
        help="noise on each reading, standard deviation R times the reading (default "
        f"{_D.reading_noise_rel:g}: exact)",
    )
    r.add_argument(
        "--reading-noise-abs",
        type=float,
        metavar="A",
        help=f"and absolute, standard deviation A (default {_D.reading_noise_abs:g})",
    )
    r.add_argument(
        "--reading-noise-tau-s",
        type=float,
        metavar="T",
        help="the noise's correlation time, s: first-order Gauss-Markov, correlation "
        f"exp(-dt / T); 0: white (default {_D.reading_noise_tau_s:g}); seeded from --seed",
    )
    r.add_argument(
        "--reading-rate-hz",
        type=float,
        metavar="HZ",
        help="the sensor's reading rate, Hz: samples per second, each held until the next "
        f"(default {_D.reading_rate_hz:g}: a sample for every 'sigma' the vehicle sends)",
    )
    e = p.add_argument_group("estimator (where L_sigma comes from)")
    e.add_argument(
        "--estimator",
        choices=("central", "consensus"),
        help="central: one estimate of the whole swarm, one m_d for every aircraft; consensus: "
        "each aircraft its own m_d from average consensus with its neighbours (lockstep only; "
        f"default {_D.estimator})",
    )
    e.add_argument(
        "--ascent",
        choices=ASCENT_FORMS,
        help="compensated: m_d from L_sigma with the flat swarm's tilt and the field's curvature "
        f"removed from its vertical part, which needs {MIN_COMPENSATED_ROBOTS} or more aircraft "
        "in the estimate (fewer fly the paper's; the summary's ascent says what flew); paper: "
        f"m_d = L_sigma / |L_sigma| as the paper flies it (default {_D.ascent})",
    )
    e.add_argument(
        "--comm-range-m",
        type=float,
        metavar="R",
        help="consensus: aircraft within R m of each other hear each other "
        f"(default {_D.comm_range_m:g} m)",
    )
    e.add_argument(
        "--mesh-drop-rate",
        type=float,
        metavar="P",
        help="consensus: probability that a mesh link is lost for a control tick (per-aircraft: "
        "that a node misses a message), in [0, 1) "
        f"(default {_D.mesh_drop_rate:g})",
    )
    e.add_argument(
        "--consensus-rounds",
        type=int,
        metavar="K",
        help=f"consensus: rounds of averaging per control tick (default {_D.consensus_rounds})",
    )
    e.add_argument(
        "--bridges",
        choices=BRIDGES,
        help="one bridge for the swarm, or per-aircraft: a node each that estimates from what "
        "it hears over the mesh radio (implies --estimator consensus; default "
        f"{_D.bridges})",
    )
    e.add_argument(
        "--mesh-rate-hz",
        type=float,
        metavar="HZ",
        help=f"per-aircraft: mesh messages a second per node (default {_D.mesh_rate_hz:g} Hz)",
    )
    e.add_argument(
        "--mesh-latency-ms",
        type=float,
        metavar="MS",
        help=f"per-aircraft: mesh delivery latency (default {_D.mesh_latency_ms:g} ms)",
    )
    e.add_argument(
        "--mesh-bandwidth-bps",
        type=float,
        metavar="B",
        help="per-aircraft: bytes a second a node may send on the mesh (default "
        f"{_D.mesh_bandwidth_bps:g} B/s)",
    )
    e.add_argument(
        "--cohesion-radius-m",
        type=float,
        metavar="R",
        help="per-aircraft: how far (m, horizontally) a node's aircraft may be from the centroid "
        "it estimates before it turns back in; 0 turns it off (default: "
        f"{COHESION_SHARE:g} of --comm-range-m)",
    )
    e.add_argument(
        "--kill-bridge",
        action="append",
        metavar="SYSID@T",
        help="per-aircraft: aircraft SYSID's bridge ends at T s (its autopilot falls back to "
        "HOLD), before --t-end-s (repeatable; default none)",
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key file (32 raw bytes or 64 hex digits) for every link "
        "(default: no signing)",
    )
    p.add_argument(
        "--out",
        type=Path,
        help="output directory, new or empty (default: a new runs/<UTC time>-<random>/)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="empty an existing --out of the files a previous run wrote (those its summary.json "
        "lists; any other file is refused, nothing deleted; default: a non-empty --out is "
        "refused)",
    )
    p.add_argument("--no-plot", action="store_true", help="skip the figures (default: drawn)")
    p.add_argument(
        "--plot-format",
        choices=PLOT_FORMATS,
        default="png",
        help="the figure set's file format: swarm.png, swarm.pdf or swarm.svg (default png)",
    )
    p.add_argument(
        "--quiet", action="store_true", help="no progress bar, no summary print (default: both)"
    )
    return p


_FLAG_KEYS = {
    "n": "n", "seed": "seed", "t_end_s": "t_end_s", "airspeed_mps": "airspeed_mps",
    "airframe": "airframe",
    "model": "model", "autopilot": "autopilot", "field": "field", "realtime": "realtime",
    "speedup": "speedup", "drop_rate": "drop_rate", "latency_ms": "latency_ms",
    "jitter_ms": "jitter_ms", "link_outage": "link_outages", "kill": "kills",
    "turbulence": "turbulence", "signing_key": "signing_key_file", "gcs_port": "gcs_port",
    "base_port": "base_port",
    "on_takeover": "on_takeover", "estimator": "estimator", "ascent": "ascent",
    "desired_roll": "desired_roll",
    "separation_m": "separation_m", "dispersion_floor_m2": "dispersion_floor_m2",
    "cohesion_radius_m": "cohesion_radius_m",
    "comm_range_m": "comm_range_m",
    "mesh_drop_rate": "mesh_drop_rate", "consensus_rounds": "consensus_rounds",
    "bridges": "bridges", "mesh_rate_hz": "mesh_rate_hz", "mesh_latency_ms": "mesh_latency_ms",
    "mesh_bandwidth_bps": "mesh_bandwidth_bps", "kill_bridge": "bridge_kills",
    "alt_m": "alt_m", "spread_m": "spread_horizontal_m",
    "spread_vertical_m": "spread_vertical_m",
    "reading_noise_rel": "reading_noise_rel", "reading_noise_abs": "reading_noise_abs",
    "reading_noise_tau_s": "reading_noise_tau_s", "reading_rate_hz": "reading_rate_hz",
}  # fmt: skip
"""Each flag (its argparse dest) and the scenario key it sets."""
_VECTOR_FLAGS = {
    "source_ned": ("source_ned_m", (3,)),
    "field_scale_m": ("field_scale_m", (1, 3)),
    "wind_ned_mps": ("wind_ned_mps", (3,)),
}
"""The flags that take N,E,D (or, where 1 is allowed, one value for all three)."""
HELP_WIDTH = 98


def flag_name(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def _flags_of_keys() -> dict[str, str]:
    out = {key: flag_name(dest) for dest, key in _FLAG_KEYS.items()}
    out.update({key: flag_name(dest) for dest, (key, _) in _VECTOR_FLAGS.items()})
    return out


def scenario_keys_epilog() -> str:
    """--help's list of every scenario key with its default, unit and flag."""
    return keys_help(
        "scenario keys: the top level of a --scenario FILE.toml (and a campaign file's [base] "
        "and [sweep]), each with its default, unit and the flag that sets it; a flag overrides "
        "the file:",
        flags=_flags_of_keys(),
        width=HELP_WIDTH,
    )


def _parse_vector(flag: str, text: str, sizes: tuple[int, ...], unit: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in sizes:
        shape = " or ".join("N,E,D" if k == 3 else "one number" for k in sizes)
        raise ScenarioError(f"{flag} {text!r}: expected {shape} in {unit}")
    return values * (3 // len(values))


def flags_given(args: argparse.Namespace) -> dict[str, str]:
    """For each scenario key the command line sets, the flag as it was given (an error about a
    value from a flag names the flag, not the key)."""
    given: dict[str, str] = {}
    for dest, key in (*_FLAG_KEYS.items(), *((d, k) for d, (k, _) in _VECTOR_FLAGS.items())):
        v = getattr(args, dest, None)
        if v is None:
            continue
        if isinstance(v, (bool, list)):  # a list's message quotes the item it is about
            given[key] = flag_name(dest)
        elif isinstance(v, float):
            given[key] = f"{flag_name(dest)} {v:.12g}"
        else:
            given[key] = f"{flag_name(dest)} {v}"
    return given


def flag_overrides(args: argparse.Namespace) -> dict:
    """The scenario keys the command line sets, with their values."""
    overrides = {key: getattr(args, dest) for dest, key in _FLAG_KEYS.items()
                 if getattr(args, dest, None) is not None}  # fmt: skip
    for dest, (key, sizes) in _VECTOR_FLAGS.items():
        text = getattr(args, dest, None)
        if text is not None:
            unit = "m/s" if key.endswith("_mps") else "m"
            overrides[key] = _parse_vector(flag_name(dest), text, sizes, unit)
    return overrides


def flag_error(exc: ScenarioError, given: dict[str, str]) -> ScenarioError:
    """The error named by its flag when a flag gave the value, and led by the flags that gave
    the values it depends on; an error about values no flag gave is left as it is."""
    also = [given[k] for k in exc.related if k in given and k != exc.key]
    if exc.key in given:  # (the error returned names no key: it is not translated twice)
        tail = f" (with {', '.join(also)})" if also else ""
        return ScenarioError(f"{given[exc.key]}: {exc.why}{tail}")
    if also:
        body = exc.why if exc.key is None else str(exc)
        return ScenarioError(f"{', '.join(also)}: {body}")
    return exc


def config_from_args(args: argparse.Namespace) -> RunConfig:
    """The run a command line asks for; ScenarioError naming the flag (for a value a flag
    gave) or the key (for one from the scenario file) otherwise. The default output directory is
    not made here (run() or main() makes it)."""
    sc = load_scenario(args.scenario) if args.scenario else SwarmScenario()
    overrides = flag_overrides(args)
    try:
        sc = scenario_from_mapping(overrides, sc)
    except ScenarioError as exc:
        raise flag_error(exc, flags_given(args)) from None
    given = flags_given(args)
    mesh = [given[_FLAG_KEYS[d]] for d in _CONSENSUS_FLAGS if getattr(args, d) is not None]
    if mesh and sc.estimator != "consensus":
        raise ScenarioError(
            f"{', '.join(mesh)}: {'sets' if len(mesh) == 1 else 'set'} the consensus "
            f"estimator's mesh, and the estimator is {sc.estimator}, which has none: give "
            f"--estimator consensus, or leave {'it' if len(mesh) == 1 else 'them'} out"
        )
    radio = [given[_FLAG_KEYS[d]] for d in _NODE_FLAGS if getattr(args, d) is not None]
    if radio and sc.bridges != "per-aircraft":
        raise ScenarioError(
            f"{', '.join(radio)}: {'sets' if len(radio) == 1 else 'set'} the mesh radio between "
            "per-aircraft bridges, and the run has one bridge: give --bridges per-aircraft, or "
            f"leave {'it' if len(radio) == 1 else 'them'} out"
        )
    return RunConfig(
        scenario=sc,
        out_dir=args.out,
        quiet=args.quiet,
        plot=not args.no_plot,
        plot_format=args.plot_format,
        overwrite=args.overwrite,
    )


_CONSENSUS_FLAGS = ("comm_range_m", "mesh_drop_rate", "consensus_rounds")
"""The flags of the consensus estimator's mesh, which no other estimator has."""
_NODE_FLAGS = (
    "mesh_rate_hz",
    "mesh_latency_ms",
    "mesh_bandwidth_bps",
    "kill_bridge",
    "cohesion_radius_m",
)
"""The flags of the per-aircraft bridges (their radio, their cohesion), which one bridge has not."""
EXIT_SIGNAL = {"SIGINT": 130, "SIGTERM": 143, "error": 1}
EXIT_DEGENERATE = 3


def _on_sigterm(signum, _frame) -> None:
    raise Interrupted("SIGTERM")


def _remove_empty(out: Path | None) -> None:
    if out is not None:
        with contextlib.suppress(OSError):
            out.rmdir()  # only when empty: what a run wrote stays


def main(argv: list[str] | None = None) -> int:
    """`python -m sitl.swarm`: 0 for a complete run; 2 for input refused before anything ran; 1
    for an output that could not be written or an error during the flight; 130 / 143 for a run
    stopped by SIGINT / SIGTERM (its outputs written); 3 for a finished but degenerate run."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    previous = None
    made = None  # the default run directory, when main made it: removed if nothing ran
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        cfg = config_from_args(args)
        if cfg.out_dir is None:
            cfg = dataclasses.replace(cfg, out_dir=default_out_dir())
            made = cfg.out_dir
        sc = cfg.scenario
        if sc.realtime and not cfg.quiet:
            wall = sc.t_end_s / sc.speedup
            print(
                f"sitl.swarm: real time: {sc.n} vehicle processes for {sc.t_end_s:g} s of flight "
                f"at x{sc.speedup:g}, about {wall / 60.0:.1f} min of wall time (--t-end-s, "
                "--speedup); a ground station can watch on UDP "
                + (str(sc.gcs_port) if sc.gcs_port else "(none: --gcs-port 0)"),
                file=sys.stderr,
            )
        summary = run(cfg)
    except ScenarioError as exc:
        _remove_empty(made)
        print(f"sitl.swarm: {flag_error(exc, flags_given(args))}", file=sys.stderr)
        return 2
    except (RunError, TransportError) as exc:
        _remove_empty(made)
        print(f"sitl.swarm: {exc}", file=sys.stderr)
        return 2
    except OutputError as exc:
        print(f"sitl.swarm: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        _remove_empty(made)
        print("sitl.swarm: interrupted before the flight", file=sys.stderr)
        return EXIT_SIGNAL["SIGINT"]
    except Interrupted as exc:
        _remove_empty(made)
        print(f"sitl.swarm: {exc.signame} before the flight", file=sys.stderr)
        return EXIT_SIGNAL[exc.signame]
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    if not args.quiet:
        print_summary(summary, cfg.out_dir)
    code = 0
    if not summary["complete"]:
        print(
            f"sitl.swarm: {summary['incomplete_reason']}; what was flown is in {cfg.out_dir}/"
            + (f" (traceback in {cfg.out_dir / 'error.log'})"
               if (cfg.out_dir / "error.log").is_file() else ""),
            file=sys.stderr,
        )  # fmt: skip
        code = EXIT_SIGNAL[summary["stopped_by"]]
    for err in summary["write_errors"]:
        print(f"sitl.swarm: {err}", file=sys.stderr)
        code = code or 1
    frac = summary.get("graph_connected_fraction")
    if frac is not None and frac < 1.0:
        print(
            f"sitl.swarm: warning: the communication graph was connected in {frac:.1%} of the "
            f"control ticks (--comm-range-m {summary['comm_range_m']:g}): aircraft out of reach "
            "of the others fly on estimates of their own neighbourhood, or back toward the last "
            "centroid they estimated (holding their course if they never had one)",
            file=sys.stderr,
        )
    if summary.get("ascent_requested") == "compensated" and summary["ascent"] in ("paper", "mixed"):
        frac = summary.get("ascent_compensated_fraction")
        print(
            f"sitl.swarm: warning: --ascent {summary['ascent_requested']} was asked for, and "
            f"the swarm flew {summary['ascent']} (the compensated m_d "
            + ("never" if not frac else f"{frac:.1%} of the time")
            + f"): it needs {MIN_COMPENSATED_ROBOTS} or more aircraft in the estimate, and "
            "flies the paper's m_d with fewer",
            file=sys.stderr,
        )
    for why in summary["degenerate"]:
        print(f"sitl.swarm: warning: degenerate run: {why}", file=sys.stderr)
        code = code or EXIT_DEGENERATE
    return code


if __name__ == "__main__":
    sys.exit(main())
