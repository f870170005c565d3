"""`python -m bridge`: watch, or fly, PX4 / ArduPilot fixed-wings toward a 3D source.

    python -m bridge --connect URL [--connect URL ...] [--dialect px4|ardupilot]
        [--origin LAT,LON,ALT] [--field gaussian|mavlink] [--source-ned N,E,D]
        [--field-scale-m S[,S,S]] [--airspeed-mps V] [--bank-max-deg B] [--setpoint-hz F]
        [--ascent compensated|paper] [--desired-roll transported|aircraft_turn|aircraft|level]
        [--separation-m M] [--dispersion-floor-m2 F]
        [--engage (--min-height-m H | --no-height-floor) [--allow-too-few]]
        [--on-takeover drop|release-all]
        [--duration-s S] [--wait-s W] [--summary OUT.json] [--quiet]

One link per connection string (pymavlink's: `udpin:127.0.0.1:14540` is where PX4 SITL instance 0
sends). It waits (at most `--wait-s`) for every vehicle's HEARTBEAT and telemetry, takes the local
NED origin from `--origin` or the first vehicle's HOME_POSITION, and runs the outer loop
(bridge/outer_loop.py) paced to the wall clock for `--duration-s` (default: until SIGINT or
SIGTERM). The field is virtual (`gaussian`: centred at `--source-ned`, metres NED from the origin,
down negative above it) or measured (`mavlink`: each vehicle's NAMED_VALUE_FLOAT "sigma").

About once a second it prints one line for the swarm: the time, what the law does in words (the
ascent direction m_d flown, as a heading and a climb angle, and from how many aircraft it is
estimated; or why it cannot run, e.g. "waiting: 1 of the 4 aircraft the estimate needs is
live", and that the aircraft then hold their course), the centroid's distance to the source
(`--field gaussian`) or the field readings (`--field mavlink`), and how many vehicles are in each
mode. Without `--engage` it only watches: it also prints one line per vehicle with what it would
command (bank, thrust and body rates; roll and pitch for ArduPilot), and sends no setpoint and no
mode change, the safe default next to a real aircraft (it does send its own HEARTBEAT, asks for
its telemetry rates with SET_MESSAGE_INTERVAL, and for HOME_POSITION when it needs the origin);
with `--engage`, `--verbose` prints those lines. The law needs at least 4 aircraft in its
estimate, in a deployment that spans 3D: `--engage` with fewer `--connect`s is refused at once,
and when the vehicles' reports do not let the law run within 2 s (a deployment too flat to span
3D, fewer reporting) it is refused before anything is sent; `--allow-too-few` engages anyway (the
aircraft then hold their course, straight on, until the law can run).
With `--engage` it engages every vehicle (PX4: setpoints for more than 1 s, then DO_SET_MODE
OFFBOARD, confirmed by the ACK and the HEARTBEAT; ArduPilot: GUIDED and attitude targets) and on
every way out (end of the duration, SIGINT, SIGTERM, an error) releases every vehicle it engaged
(PX4 to Hold, ArduPilot to LOITER) and confirms it from the COMMAND_ACK and the HEARTBEAT.
A vehicle a pilot takes over (a ground station or the sticks switch it out of OFFBOARD / GUIDED,
other than the autopilot's own setpoint-loss failsafe) is never commanded again and leaves the
swarm's estimate; the others fly on (`--on-takeover release-all`: the whole swarm is released
instead). Any other link failure (a refused mode change, a setpoint stream that cannot start)
ends the run: the whole swarm is released.
The guidance keeps the airframe's separation minimum between any two aircraft it commands
(`--separation-m M`, 0 off) and the deployment's thinnest spread above a floor
(`--dispersion-floor-m2 F`, 0 off): controllers/separation.py, DESIGN.md section 6, item 9.
A vehicle heard again from a new UDP port after it was silent for 3 s (restarted) is engaged
again, and the console says so ("system N restarted (new address ...): engaging again"); a
datagram from another port with no valid MAVLink frame (CRC, and signature with
`--signing-key`) is counted (`forged_datagrams` in the summary) and ignored.

Exit status (one message naming the vehicle's connection string and system id, no traceback):
0 after a clean run (to the end of `--duration-s`, or stopped by SIGINT / SIGTERM); 1 for a run
that failed: a vehicle that does not answer within `--wait-s`, two vehicles with one system id
talking at once, a refused mode change or a setpoint stream that cannot start, a release that
could not be confirmed; 2 for input refused before anything ran: a bad command line (`--engage`
with fewer than 4 `--connect`s among them), a connection that cannot be opened; 3 for
`--engage` refused by a safety check on what the vehicles report, with nothing sent: the law
cannot run on them (see `--allow-too-few`), or a vehicle that publishes no stall airspeed.

`main(argv)` parses into a `BridgeConfig` and calls `run(config)`, which runs one
`bridge.session.BridgeSession` and returns its summary (also written to `--summary`). This module
is the only one in bridge/ that reads the wall clock: it is the edge that owns the clock and
passes it to the session (and through it to the outer loop as t_s).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

import numpy as np

from bridge.config import DIALECTS, FIELDS, BridgeConfig, BridgeConfigError
from bridge.errors import EXIT_INPUT, BridgeError
from bridge.outer_loop import ON_TAKEOVER
from bridge.session import BridgeSession
from bridge.signing import SigningKeyError, load_signing_key
from bridge.transport import Transport, open_transport
from controllers.airframes import REFERENCE_AIRFRAME, airframe_names
from controllers.geodesy import GeodeticOrigin
from controllers.separation import DEFAULT_DISPERSION_FLOOR_M2
from controllers.source_seeking import ASCENT_FORMS
from controllers.steering import DESIRED_ROLLS

log = logging.getLogger(__name__)


def run(
    config: BridgeConfig,
    *,
    stop: threading.Event | None = None,
    out: TextIO | None = sys.stdout,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    open_fn: Callable[[str], Transport] = open_transport,
) -> dict:
    """Run the bridge as `config` says; returns the summary (also written to config.summary).

    BridgeConfigError for a bad config (nothing opened). BridgeError, naming the vehicle, for a
    connection that cannot be opened, a vehicle that does not answer within wait_s, a duplicate
    system id, or a link that failed (refused mode change, ...): raised after every engaged
    vehicle was released, with the summary in its `summary`. `stop` ends the run (SIGINT).
    """
    config.validate()
    _check_summary_writable(config.summary)
    stop = stop or threading.Event()
    r = BridgeSession(config, out, clock, sleep, open_fn, time.time)
    error: BridgeError | None = None
    try:
        r.open()
        if r.wait_for_vehicles(stop):
            r.fly(stop)
    except BridgeError as exc:
        error = exc
    finally:
        try:
            r.release_all()
        finally:
            r.close()
    if error is not None:
        note = r.record.released_note()
        wrapped = BridgeError(
            str(error) if note is None else f"{error}; {note}",
            error.url,
            error.sysid,
            exit_code=error.exit_code,
        )
        wrapped.summary = r.summary(wrapped)
        _write_summary(config.summary, wrapped.summary)
        raise wrapped
    summary = r.summary(None)
    _write_summary(config.summary, summary)
    s = summary
    where = ""
    if s["dist_centroid_start_m"] is not None:
        where = (
            f"; centroid {s['dist_centroid_start_m']:.0f} -> {s['dist_centroid_end_m']:.0f} m "
            "from the source"
        )
    r.say(
        f"done after {s['duration_s']:.1f} s: engaged {s['engaged']}, released {s['released']}, "
        f"failsafes {sum(s['failsafes'].values())}{where}"
    )
    return summary


def _check_summary_writable(path: Path | None) -> None:
    """BridgeConfigError before anything is opened when --summary cannot be written, so that it
    is not found out after the flight."""
    if path is None:
        return
    if path.is_dir():
        raise BridgeConfigError(f"--summary {str(path)!r} is a directory")
    probe = path.with_name(f".{path.name}.probe")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise BridgeConfigError(
            f"--summary {str(path)!r} cannot be written: {exc.strerror or exc}"
        ) from None


def _write_summary(path: Path | None, summary: dict) -> None:
    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(_jsonable(summary), indent=2, sort_keys=True) + "\n")
    except OSError as exc:
        log.error("summary %s not written: %s", path, exc.strerror or exc)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


# ---------------------------------------------------------------------------------------- CLI


def _triple(option: str):
    def parse(text: str) -> tuple[float, float, float]:
        try:
            vals = [float(v) for v in text.split(",")]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{option} {text!r}: expected numbers") from None
        if len(vals) == 1 and option == "--field-scale-m":
            vals = vals * 3
        if len(vals) != 3:
            raise argparse.ArgumentTypeError(f"{option} {text!r}: expected three numbers N,E,D")
        return (vals[0], vals[1], vals[2])

    return parse


def _origin(text: str) -> GeodeticOrigin:
    try:
        return GeodeticOrigin.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    d = BridgeConfig(connect=())
    p = argparse.ArgumentParser(
        prog="python -m bridge",
        description="Fly PX4 / ArduPilot fixed-wings toward a 3D source with the SO(3) law "
        "(SET_ATTITUDE_TARGET at constant airspeed). Without --engage it only watches, and "
        "prints what it would command.",
        epilog="The law needs at least 4 aircraft in its estimate, in a deployment that spans "
        "3D (one --connect per vehicle). Exit status: 0 a clean run (to the end of "
        "--duration-s, or stopped by SIGINT / SIGTERM); 1 a run that failed (a vehicle that "
        "does not answer within --wait-s, two vehicles with one system id talking at once, a "
        "refused mode change, a release that could not be confirmed); 2 input refused before "
        "anything ran "
        "(a bad command line, a connection that cannot be opened, --engage with fewer than 4 "
        "--connect); 3 --engage refused by "
        "a safety check on what the vehicles report, nothing sent (the law cannot run on "
        "them: --allow-too-few; a vehicle that publishes no stall airspeed).",
    )
    p.add_argument(
        "--connect",
        action="append",
        required=True,
        metavar="URL",
        help="pymavlink connection string of one vehicle (required; repeat per vehicle), e.g. "
        "udpin:127.0.0.1:14540 (where PX4 SITL instance 0 sends)",
    )
    p.add_argument(
        "--dialect",
        choices=DIALECTS,
        help="force the dialect of every vehicle (default: from each HEARTBEAT)",
    )
    p.add_argument(
        "--origin",
        type=_origin,
        metavar="LAT,LON,ALT",
        help="local NED origin (default: the first vehicle's HOME_POSITION; a negative "
        "latitude needs the = form: --origin=-33.8,151.2,20)",
    )
    p.add_argument(
        "--field",
        choices=FIELDS,
        default=d.field,
        help="gaussian: virtual field centred at --source-ned; mavlink: each vehicle's "
        'NAMED_VALUE_FLOAT "sigma" (default gaussian)',
    )
    p.add_argument(
        "--source-ned",
        type=_triple("--source-ned"),
        metavar="N,E,D",
        help="source position, m from the origin, down negative above it (required with --field "
        "gaussian, the default; a negative first value needs the = form: "
        "--source-ned=-800,0,-300)",
    )
    p.add_argument(
        "--field-scale-m",
        type=_triple("--field-scale-m"),
        default=d.field_scale_m,
        metavar="S[,S,S]",
        help="width of the virtual Gaussian field per axis, m (default 1000)",
    )
    p.add_argument(
        "--airframe",
        metavar="NAME",
        help="the airframe catalogue's table the limits, the throttle model and the underspeed "
        f"protection come from ({', '.join(airframe_names())}; default: {REFERENCE_AIRFRAME}'s, "
        "with the stall airspeed only from the vehicles); with it, a vehicle that publishes no "
        "stall airspeed flies the catalogue's",
    )
    p.add_argument(
        "--airspeed-mps",
        type=float,
        metavar="V",
        help="held airspeed, m/s (default: the airframe's cruise airspeed)",
    )
    p.add_argument(
        "--bank-max-deg",
        type=float,
        metavar="DEG",
        help="bank limit, deg, from 5 to the airframe's bank limit (default: the airframe's "
        "guidance bank, narrowed to the smallest bank limit the vehicles publish)",
    )
    p.add_argument(
        "--ascent",
        choices=ASCENT_FORMS,
        default=d.ascent,
        help="compensated: m_d from L_sigma with the flat swarm's tilt and the field's curvature "
        "removed from its vertical part; paper: m_d = L_sigma / |L_sigma| (default "
        f"{d.ascent})",
    )
    p.add_argument(
        "--desired-roll",
        choices=DESIRED_ROLLS,
        default=d.desired_roll,
        help="how the desired attitude R_d is built from m_d: transported, the path frame "
        "turned by the smallest rotation onto the target (continuous for every m_d); "
        "aircraft_turn, the wings-level frame along the target banked by the aircraft's bank "
        f"(it jumps as m_d passes the vertical); aircraft, level: older forms (default "
        f"{d.desired_roll})",
    )
    p.add_argument(
        "--min-height-m",
        type=float,
        metavar="H",
        help="height above the origin, m, below which an aircraft is made to climb back "
        "(default none; --engage needs it, or --no-height-floor)",
    )
    p.add_argument(
        "--separation-m",
        type=float,
        metavar="M",
        help="the separation minimum the guidance keeps between two aircraft, m, from 0 to "
        "1000; 0 turns the separation term off, the paper's law alone (default: the airframe's, "
        "30 m for c172x and aerosonde)",
    )
    p.add_argument(
        "--dispersion-floor-m2",
        type=float,
        metavar="F",
        help="the floor on lambda_min(P), the deployment's thinnest spread, that the dispersion "
        "term keeps, m^2, from 0 to 1e6; 0 turns it off (default "
        f"{DEFAULT_DISPERSION_FLOOR_M2:g})",
    )
    p.add_argument(
        "--no-height-floor",
        action="store_true",
        help="engage without a height floor, said explicitly (default: --engage refuses to start "
        "without --min-height-m)",
    )
    p.add_argument(
        "--stall-ref-airspeed-mps",
        type=float,
        metavar="V",
        help="stall envelope, m/s: load factor <= n_max (airspeed / this)^2, the bank reduced to "
        "keep the vertical lift when it binds (default: from each vehicle's stall airspeed "
        "parameter, PX4 FW_AIRSPD_STALL or ArduPlane AIRSPEED_STALL, times sqrt(n_max / f) with "
        "the airframe's n_max and lift fraction f; --engage refuses to start when a vehicle "
        "publishes none, unless --airframe gives the catalogue's; 33 suits a c172x)",
    )
    p.add_argument(
        "--no-stall-envelope",
        action="store_true",
        help="fly without a stall envelope, said explicitly (default: the envelope is on)",
    )
    p.add_argument(
        "--setpoint-hz",
        type=float,
        default=d.setpoint_hz,
        metavar="HZ",
        help=f"setpoint rate, Hz, in [20, 100] (default {d.setpoint_hz:g})",
    )
    p.add_argument(
        "--engage",
        action="store_true",
        help="take control (OFFBOARD / GUIDED) and fly (default: watch only, send nothing and "
        "print what it would command); needs 4 or more --connect (see --allow-too-few)",
    )
    p.add_argument(
        "--allow-too-few",
        action="store_true",
        help="with --engage: engage even when the law cannot run, with fewer than 4 aircraft in "
        "its estimate or a deployment too flat to span 3D; the aircraft then hold their course, "
        "straight on (default: --engage is refused, exit status 3, or 2 for fewer than 4 "
        "--connect)",
    )
    p.add_argument(
        "--duration-s",
        type=float,
        metavar="S",
        help="run time, s (default: until SIGINT/SIGTERM)",
    )
    p.add_argument(
        "--wait-s",
        type=float,
        default=d.wait_s,
        metavar="S",
        help=f"wait for the vehicles, s (default {d.wait_s:g})",
    )
    p.add_argument(
        "--summary",
        type=Path,
        metavar="OUT.json",
        help="write the summary here (default: not written)",
    )
    p.add_argument(
        "--on-takeover",
        choices=ON_TAKEOVER,
        default=d.on_takeover,
        help="when a pilot takes one vehicle: drop it from the swarm and fly the others on, or "
        f"release every vehicle (default {d.on_takeover})",
    )
    p.add_argument(
        "--verbose",
        action="store_true",
        help="with --engage, also one line per vehicle each second with what it commands "
        "(watching prints them always; default: with --engage, one line for the swarm)",
    )
    p.add_argument(
        "--quiet", action="store_true", help="print nothing but errors (default: progress lines)"
    )
    p.add_argument(
        "--signing-key",
        type=Path,
        metavar="FILE",
        help="MAVLink 2 signing key file (32 raw bytes or 64 hex digits): sign everything sent, "
        "accept only correctly signed input (default: no signing)",
    )
    return p


def config_from_args(args: argparse.Namespace) -> BridgeConfig:
    return BridgeConfig(
        connect=tuple(args.connect),
        dialect=args.dialect,
        origin=args.origin,
        field=args.field,
        source_ned_m=args.source_ned,
        field_scale_m=args.field_scale_m,
        airframe=args.airframe,
        airspeed_mps=args.airspeed_mps,
        bank_max_deg=args.bank_max_deg,
        ascent=args.ascent,
        desired_roll=args.desired_roll,
        min_height_m=args.min_height_m,
        separation_m=args.separation_m,
        dispersion_floor_m2=args.dispersion_floor_m2,
        stall_ref_airspeed_mps=args.stall_ref_airspeed_mps,
        setpoint_hz=args.setpoint_hz,
        engage=args.engage,
        duration_s=args.duration_s,
        wait_s=args.wait_s,
        summary=args.summary,
        signing_key=None if args.signing_key is None else _load_key(args.signing_key),
        on_takeover=args.on_takeover,
        no_height_floor=args.no_height_floor,
        allow_too_few=args.allow_too_few,
        no_stall_envelope=args.no_stall_envelope,
        verbose=args.verbose,
    )


def _load_key(path: Path) -> bytes:
    try:
        return load_signing_key(path)
    except SigningKeyError as exc:
        raise BridgeConfigError(f"--signing-key: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)  # argparse exits 2 on malformed flags
    logging.basicConfig(
        level=logging.WARNING, stream=sys.stderr, format="bridge: %(name)s: %(message)s"
    )
    stop = threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            previous[s] = signal.signal(s, lambda _signum, _frame: stop.set())
    try:
        config = config_from_args(args)
        summary = run(config, stop=stop, out=None if args.quiet else sys.stdout)
    except BridgeConfigError as exc:
        print(f"bridge: error: {exc}", file=sys.stderr, flush=True)
        return EXIT_INPUT
    except BridgeError as exc:
        print(f"bridge: error: {exc}", file=sys.stderr, flush=True)
        return exc.exit_code
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    for message in summary["release_errors"]:
        print(f"bridge: error: {message}", file=sys.stderr, flush=True)
    return summary["exit_code"]
