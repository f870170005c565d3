"""Simulated seconds per wall second of the lockstep swarm, against bare JSBSim, in one run.

    python bench/bench_swarm.py [--t-sim-s S] [--repeats K] [--n 4 10 50] [--cpu C]
    python bench/bench_swarm.py --profile [--profile-n 10] [--t-sim-s S] [--top 25]

For each N it measures, on one core (this process pinned to one CPU, numpy single-threaded):

(a) bare JSBSim: N default airframes (aircraft.fdm.Aircraft, trimmed at the scenario's start
    positions, heading and airspeed) stepped at the physics rate with fixed (trim) controls, for
    3 x --t-sim-s simulated seconds by default (it is fast, and a short timing is noisy), in the
    lockstep loop's order: each aircraft's physics steps of one setpoint period together, one
    aircraft after another (at N = 100 that costs about 0.6 of stepping all aircraft once
    before the next step: each JSBSim instance stays in the processor's caches);
(b) the whole lockstep pipeline: sitl.swarm.run on the default scenario with that N (JSBSim,
    flight stacks, MAVLink endpoints, in-memory transports carrying MAVLink bytes, the links, the
    outer loop and the coordinator), quiet, no plot, no unicycle baseline, outputs in a temporary
    directory. Its rate is the summary's `realtime_factor` (the simulation loop only, as (a) times
    the stepping loop only; set-up, trim and writing the outputs are outside both).

(c) the links' MAVLink bytes alone: every frame the pipeline run's links carried (read back from
    its tlogs), parsed once and encoded once from its fields by bridge.mavlink.MavlinkStream, the
    project's codec, with none of the work around a message (what the pipeline's bytes cost with
    this codec);
    beside it, (c) bare: the same frames with nothing but the wire format (the CRC checked, the
    payload unpacked and packed again by its struct, framed, the CRC computed), the floor of
    MAVLink bytes in Python;
(d) the N flight stacks alone (aircraft.flight_stack, JSBSim and the control loops) in EXTERNAL
    mode with a fixed setpoint handed over once per setpoint period, no endpoint and no MAVLink,
    stepped as (a), for as long as (a); (d) - (a) is what the flight stacks' own loops cost;

and prints (a), (b), (b)/(a) and what one aircraft costs per simulated second in each, (c) and
(d) - (a). At N = 10 it prints what (b)/(a) = 0.4 would leave the pipeline beyond JSBSim, and how
much of that (c) and (c) + (d) - (a) take. The scenario refuses fewer than four aircraft, so the
smallest N is 4 (not 1). (a), (d) and (b) are measured in alternating order, repeat after repeat
(a, d, b, then b, d, a), so that a shared, noisy machine slows them alike; the table shows the
median over the repeats (the ratio is the median of the per-repeat ratios).

Targets: (b) >= 0.4 (a) and (b) >= 20x real time at N = 10, (b) >= 2.5x real time at N = 100,
and the per-aircraft cost of (b) at N = 100 no more than at N = 10. After the table the bench
profiles one pipeline run at N = 10 and prints its rooms' top shares (`--no-shares` skips it).
`--airframe NAME` benches another airframe of the catalogue (default: the scenario's, the
Aerosonde, whose JSBSim model costs about a third of the c172x's).

`--profile` runs (b) once under cProfile and prints where the time goes: own time per room
(JSBSim's run() inside Aircraft.step, the rest of the aircraft wrapper, the flight stack,
endpoint + codec, pymavlink, the links, the outer loop, the coordinator, fixed_wing, path_frame,
the SO(3) law, geodesy, ...), the time of numpy, builtins and the standard library charged to
the project module that called them, then the top functions by own time and by cumulative time.
cProfile slows many small Python calls more than one long C call, so the shares overstate Python
and understate JSBSim somewhat.
"""

from __future__ import annotations

import os

# One core: no BLAS / OpenMP thread pools (before numpy is imported).
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import cProfile  # noqa: E402
import math  # noqa: E402
import pstats  # noqa: E402
import statistics  # noqa: E402
import struct  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from aircraft.fdm import Aircraft, CrashError  # noqa: E402
from aircraft.flight_stack import FlightMode  # noqa: E402
from bridge.mavlink import MavlinkStream  # noqa: E402
from controllers.types import AttitudeTarget  # noqa: E402
from sitl import description  # noqa: E402
from sitl.outputs import tlog_frames  # noqa: E402
from sitl.scenario import (  # noqa: E402
    DEFAULT_AIRFRAME,
    MIN_AIRCRAFT,
    ScenarioError,
    SwarmScenario,
    scenario_from_mapping,
)
from sitl.swarm import RunConfig, run  # noqa: E402

DEFAULT_NS = (MIN_AIRCRAFT, 10, 50)
TARGET_RATIO_N10 = 0.4
TARGET_RTF_N10 = 20.0
TARGET_RTF_N100 = 2.5
SHARES_SHOWN = 10


# ------------------------------------------------------------------------------- measurements


def scenario_for(n: int, t_sim_s: float, airframe: str) -> SwarmScenario:
    return scenario_from_mapping(
        {"n": n, "t_end_s": t_sim_s, "airframe": airframe}, SwarmScenario()
    )


def bare_jsbsim(sc: SwarmScenario, t_sim_s: float) -> tuple[float, int]:
    """(simulated s per wall s, crashed count) of N trimmed aircraft with fixed controls."""
    starts = sc.start_positions_ned_m()
    heading = math.radians(sc.heading_deg)
    aircraft = [
        Aircraft(sc.airframe, sc.geodetic_origin, starts[i], heading, sc.airspeed_mps,
                 physics_hz=sc.physics_hz)
        for i in range(sc.n)
    ]  # fmt: skip

    def fly(ac: Aircraft, _t: float, block: int) -> None:
        for _ in range(block):
            ac.step()

    return in_lockstep_order(sc, t_sim_s, aircraft, fly, lambda ac: ac.crashed)


def in_lockstep_order(sc: SwarmScenario, t_sim_s: float, units: list, fly, crashed_of):
    """(simulated s per wall s, crashed count) of `fly(unit, t_s, block)` called for each unit
    in turn, block after block of one setpoint period's physics steps (as sitl.lockstep flies
    its vehicles), for t_sim_s; a unit whose fly raised CrashError is dropped."""
    block = sc.physics_hz // sc.setpoint_hz
    n_blocks = int(round(t_sim_s * sc.physics_hz)) // block
    alive = list(units)
    crashed = 0
    t0 = time.perf_counter()
    for b in range(n_blocks):
        t = b * block / sc.physics_hz
        for u in alive:
            try:
                fly(u, t, block)
            except CrashError:
                crashed += 1
        if crashed:
            alive = [u for u in alive if not crashed_of(u)]
    wall = time.perf_counter() - t0
    return n_blocks * block / sc.physics_hz / wall, crashed


def flight_stacks_alone(sc: SwarmScenario, t_sim_s: float) -> tuple[float, int]:
    """(simulated s per wall s, crashed count) of the scenario's N vehicles' flight stacks
    (aircraft.flight_stack.FlightStack: the control loops and JSBSim, no endpoint, no MAVLink)
    in EXTERNAL mode (OFFBOARD), each handed a level-rate setpoint at the trim throttle once per
    setpoint period as a decoded AttitudeTarget, stepped in the lockstep loop's order as (a)."""
    stacks = []
    key = sc.signing_key()  # (read once, as sitl.lockstep does)
    for desc in sc.vehicles():
        stack, _ = description.build_vehicle(desc, signing_key=key)
        target = AttitudeTarget(rate_frd_rps=(0.0, 0.0, 0.0), thrust=stack.state().throttle)
        stack.offer_setpoint(target, 0.0)
        if not stack.request_mode(FlightMode.EXTERNAL, 0.0):
            raise SystemExit("bench_swarm: a flight stack refused EXTERNAL mode")
        stacks.append((stack, target))

    def fly(unit: tuple, t: float, block: int) -> None:
        stack, target = unit
        stack.offer_setpoint(target, t)
        for _ in range(block):
            stack.step()

    rate, crashed = in_lockstep_order(sc, t_sim_s, stacks, fly, lambda u: u[0].aircraft.crashed)
    if any(s.mode is not FlightMode.EXTERNAL for s, _ in stacks if not s.aircraft.crashed):
        raise SystemExit("bench_swarm: a flight stack left EXTERNAL mode in (d)")
    return rate, crashed


def pipeline(sc: SwarmScenario, keep_frames: bool = False) -> tuple[float, dict, list]:
    """(simulated s per wall s of the lockstep loop, summary, frames): frames are, with
    `keep_frames`, every MAVLink frame each link carried (both directions, from its tlog), one
    list of bytes per aircraft; else []."""
    with tempfile.TemporaryDirectory(prefix="bench_swarm_") as tmp:
        cfg = RunConfig(scenario=sc, out_dir=Path(tmp), quiet=True, plot=False, baseline=False)
        summary = run(cfg)
        frames = [tlog_frames(p) for p in sorted(Path(tmp).glob("*.tlog"))] if keep_frames else []
    return float(summary["realtime_factor"]), summary, frames


def bytes_bare(frames: list[list[bytes]], t_sim_s: float) -> float:
    """us per aircraft per simulated s of the same MAVLink 2 frames as `bytes_alone` with
    nothing but the wire format: the CRC checked and the payload unpacked by the message's
    struct, then packed again, framed and its CRC computed (fastcrc's, as pymavlink's): no
    message objects, no checks of the values. What Python with the struct module cannot go
    below; frames of MAVLink 1 or signed ones are left out of it."""
    mavlink_map = mavlink2.mavlink_map
    header = struct.Struct("<BBBBBBBBBB")
    crc_pack = struct.Struct("<H").pack
    crc = mavlink2.mcrf4xx or (lambda b, _: mavlink2.x25crc(b).crc)
    t_all = 0.0
    for link in frames:
        plain = [f for f in link if f[0] == 0xFD and f[2] == 0]
        decoded = []
        t0 = time.perf_counter()
        for f in plain:
            mlen = f[1]
            cls = mavlink_map[f[7] | (f[8] << 8) | (f[9] << 16)]
            if crc(f[1 : 10 + mlen] + bytes((cls.crc_extra,)), 0xFFFF) != (
                f[10 + mlen] | (f[11 + mlen] << 8)
            ):
                raise ValueError("bad CRC in a tlog frame")
            unpacker = cls.unpacker
            payload = f[10 : 10 + mlen]
            if mlen < unpacker.size:
                payload += bytes(unpacker.size - mlen)
            decoded.append((cls, unpacker.unpack(payload), f[4:7]))
        encoded = []
        for cls, values, (seq, sysid, compid) in decoded:
            payload = cls.unpacker.pack(*values).rstrip(b"\x00") or b"\x00"
            mid = cls.id
            buf = header.pack(
                0xFD, len(payload), 0, 0, seq, sysid, compid, mid & 0xFF, (mid >> 8) & 0xFF,
                mid >> 16,
            ) + payload  # fmt: skip
            encoded.append(buf + crc_pack(crc(buf[1:] + bytes((cls.crc_extra,)), 0xFFFF)))
        t_all += time.perf_counter() - t0
        if encoded != plain:  # (the same bytes again, or this is no floor of real MAVLink)
            raise ValueError("the bare codec did not give the tlog's frames back")
    return 1e6 * t_all / (len(frames) * t_sim_s)


def bytes_alone(frames: list[list[bytes]], t_sim_s: float) -> tuple[float, float]:
    """(us per aircraft per simulated s, messages per aircraft per simulated s) of the links'
    MAVLink bytes alone: every frame the pipeline's links carried (its tlogs), parsed once by a
    receiving MavlinkStream and encoded once from its fields by a sending one, the project's
    codec on both ends, with none of the work around a message (state reads, fields, handlers,
    logs): what the pipeline's bytes cost with this codec."""
    n = len(frames)
    parsed = []
    t_parse = 0.0
    for link in frames:
        rx = MavlinkStream(255, 190)
        t0 = time.perf_counter()
        msgs = [m for f in link for m in rx.parse(f)]
        t_parse += time.perf_counter() - t0
        parsed.append(msgs)
    t_encode = 0.0
    count = 0
    for msgs in parsed:
        work = []
        for m in msgs:
            fields = {}
            for k in m.fieldnames:
                v = getattr(m, k)
                fields[k] = v.encode("ascii") if isinstance(v, str) else v
            work.append((m.get_type(), fields))
        tx = MavlinkStream(1, 1)
        encode = tx.encode
        t0 = time.perf_counter()
        for name, fields in work:
            encode(name, fields)
        t_encode += time.perf_counter() - t0
        count += len(work)
    return 1e6 * (t_parse + t_encode) / (n * t_sim_s), count / (n * t_sim_s)


def pin_one_core(cpu: int | None) -> str:
    if not hasattr(os, "sched_setaffinity"):
        return "not pinned (no sched_setaffinity)"
    cpus = sorted(os.sched_getaffinity(0))
    chosen = cpus[-1] if cpu is None else cpu
    if chosen not in cpus:
        raise SystemExit(f"bench_swarm: --cpu {cpu} not among the allowed CPUs {cpus}")
    os.sched_setaffinity(0, {chosen})
    return f"pinned to CPU {chosen} of {cpus}"


def bench(ns: list[int], t_sim_s: float, t_bare_s: float, repeats: int, airframe: str) -> None:
    rows = []
    for n in ns:
        sc = scenario_for(n, t_sim_s, airframe)
        a_rates, b_rates, ratios, c_costs, c0_costs, d_rates, rates = ([] for _ in range(7))
        notes = set()
        for r in range(repeats):
            order = ("a", "d", "b") if r % 2 == 0 else ("b", "d", "a")
            got = {}
            for which in order:
                if which == "a":
                    got["a"], crashed = bare_jsbsim(sc, t_bare_s)
                    if crashed:
                        notes.add(f"bare: {crashed} crashed")
                elif which == "d":
                    got["d"], crashed = flight_stacks_alone(sc, t_bare_s)
                    if crashed:
                        notes.add(f"flight stacks: {crashed} crashed")
                else:
                    got["b"], s, frames = pipeline(sc, keep_frames=True)
                    if s["crashed"] or s["failsafes"]:
                        notes.add(f"pipeline: crashed {s['crashed']}, failsafes {s['failsafes']}")
                    got["c"], msg_rate = bytes_alone(frames, t_sim_s)
                    got["c0"] = bytes_bare(frames, t_sim_s)
                    del frames
            a_rates.append(got["a"])
            b_rates.append(got["b"])
            ratios.append(got["b"] / got["a"])
            c_costs.append(got["c"])
            c0_costs.append(got["c0"])
            d_rates.append(got["d"])
            rates.append(msg_rate)
            print(
                f"  N = {n:3d} repeat {r + 1}/{repeats} ({' then '.join(order)}): "
                f"(a) {got['a']:7.2f}x  (b) {got['b']:7.2f}x  (b)/(a) {got['b'] / got['a']:.3f}  "
                f"(c) {got['c']:5.0f} us/ac/sim-s  (d) {got['d']:7.2f}x",
                flush=True,
            )
        rows.append((n, statistics.median(a_rates), statistics.median(b_rates),
                     statistics.median(ratios), statistics.median(c_costs),
                     statistics.median(rates), statistics.median(d_rates),
                     statistics.median(c0_costs), sorted(notes)))  # fmt: skip
    print()
    print(
        f"simulated {t_sim_s:g} s per pipeline run, {t_bare_s:g} s per bare run, {repeats} "
        "repeat(s), medians; x = sim s per wall s; cost = us per aircraft per simulated s"
    )
    print(
        f"{'N':>4} {'(a) JSBSim':>11} {'(b) pipeline':>13} {'(b)/(a)':>8} "
        f"{'(a) cost':>9} {'(b) cost':>9} {'(b)-(a)':>8} {'(c) bytes':>10} {'msgs/ac/s':>10} "
        f"{'(d)-(a)':>8} {'(c) bare':>9}"
    )
    for n, a, b, ratio, c, rate, d, c0, notes in rows:
        ca, cb, cd = 1e6 / (a * n), 1e6 / (b * n), 1e6 / (d * n)
        print(
            f"{n:>4} {a:>10.2f}x {b:>12.2f}x {ratio:>8.3f} {ca:>9.0f} {cb:>9.0f} {cb - ca:>8.0f} "
            f"{c:>10.0f} {rate:>10.1f} {cd - ca:>8.0f} {c0:>9.0f}"
            + (f"  [{'; '.join(notes)}]" if notes else "")
        )
    print(
        "(c) bytes: the links' MAVLink frames alone (from the pipeline run's tlogs), each parsed "
        "and encoded once by bridge.mavlink.MavlinkStream\n"
        "(d)-(a): the flight stacks' own loops, from (d), the N flight stacks alone in EXTERNAL "
        "mode with a fixed setpoint and no MAVLink\n"
        "(c) bare: the same frames with nothing but the wire format (CRC, struct unpack, struct "
        "pack, framing): the floor of MAVLink bytes in Python"
    )
    if ns and ns[0] == MIN_AIRCRAFT:
        print(f"(N = {MIN_AIRCRAFT} stands for N = 1: the scenario refuses fewer than 4 aircraft)")
    for n, a, b, ratio, c, _, d, c0, _ in rows:
        if n == 10:
            print(
                f"targets at N = 10: (b)/(a) {ratio:.3f} (target >= {TARGET_RATIO_N10}), "
                f"(b) {b:.1f}x real time (target >= {TARGET_RTF_N10:g}x)"
            )
            ca, cb = 1e6 / (a * n), 1e6 / (b * n)
            room = ca / TARGET_RATIO_N10 - ca
            floor = c + 1e6 / (d * n) - ca
            print(
                f"  at (b)/(a) = {TARGET_RATIO_N10} the pipeline may spend {room:.0f} us per "
                f"aircraft per simulated s beyond JSBSim; the bytes alone (c) take {c:.0f} of it "
                f"({100.0 * c / room:.0f} %), the bytes and the flight stacks' own loops "
                f"{floor:.0f} ({100.0 * floor / room:.0f} %); with the bare wire format "
                f"{floor - c + c0:.0f} ({100.0 * (floor - c + c0) / room:.0f} %), leaving "
                f"{room - (floor - c + c0):.0f} for the rest (the endpoint, the link, the outer "
                f"loop, the coordinator, the logs), which takes {cb - ca - floor:.0f} now"
            )
        if n == 100:
            print(f"target at N = 100: (b) {b:.2f}x real time (target >= {TARGET_RTF_N100:g}x)")
    if len(rows) >= 2:
        (n0, _, b0, *_), (n1, _, b1, *_) = rows[0], rows[-1]
        c0, c1 = 1e6 / (b0 * n0), 1e6 / (b1 * n1)
        target = " (target <= 1)" if (n0, n1) == (10, 100) else ""
        print(
            f"linearity: (b) per-aircraft cost at N = {n1} is {c1 / c0:.2f} x that at N = {n0}"
            + target
        )


# ------------------------------------------------------------------------------------ profile

ROOMS = (
    # (label, predicate on the file path relative to the repository or the function name)
    # jsbsim's extension methods do not show up in cProfile: FGFDMExec.run() is timed inside
    # Aircraft.step, which does nothing else but two property reads.
    ("JSBSim: Aircraft.step (run())", lambda f, fn: f == "aircraft/fdm.py" and fn == "step"),
    ("jsbsim (other calls)", lambda f, fn: "jsbsim" in fn or "jsbsim" in f),
    ("aircraft/fdm.py (state, reads)", lambda f, fn: f == "aircraft/fdm.py"),
    ("aircraft/flight_stack.py", lambda f, fn: f == "aircraft/flight_stack.py"),
    ("bridge/endpoint.py + codec.py", lambda f, fn: f in ("bridge/endpoint.py", "bridge/codec.py")),
    ("bridge/mavlink.py (MavlinkStream)", lambda f, fn: f == "bridge/mavlink.py"),
    ("pymavlink encode/parse", lambda f, fn: "pymavlink" in f),
    ("bridge/link.py", lambda f, fn: f == "bridge/link.py"),
    ("bridge/outer_loop.py", lambda f, fn: f == "bridge/outer_loop.py"),
    ("bridge/transport.py + dialects.py", lambda f, fn: f.startswith("bridge/")),
    ("controllers/coordinator*.py + steering.py",
     lambda f, fn: f.startswith("controllers/coordinator") or f == "controllers/steering.py"),
    ("controllers/fixed_wing.py", lambda f, fn: f == "controllers/fixed_wing.py"),
    ("controllers/path_frame.py", lambda f, fn: f == "controllers/path_frame.py"),
    ("controllers/airspeed_hold.py", lambda f, fn: f == "controllers/airspeed_hold.py"),
    ("controllers/attitude.py + so3.py", lambda f, fn: f in ("controllers/attitude.py",
                                                               "controllers/so3.py")),
    ("controllers/source_seeking.py", lambda f, fn: f == "controllers/source_seeking.py"),
    ("controllers/geodesy.py + pymap3d", lambda f, fn: f == "controllers/geodesy.py"
     or "pymap3d" in f),
    ("controllers/types.py", lambda f, fn: f == "controllers/types.py"),
    ("controllers/fields.py", lambda f, fn: f == "controllers/fields.py"),
    ("sitl/ (the lockstep loop, tlogs)", lambda f, fn: f.startswith("sitl/")),
)  # fmt: skip
"""Terminal rooms; time in anything else (numpy, builtins, stdlib, controllers/vec.py) goes to its
callers' rooms."""


def _rel(filename: str) -> str:
    try:
        return Path(filename).resolve().relative_to(ROOT).as_posix()
    except (ValueError, OSError):
        return filename


def _room(func: tuple) -> str | None:
    filename, _, name = func
    f = _rel(filename)
    for label, pred in ROOMS:
        if pred(f, name):
            return label
    return None


def rooms_from_stats(stats: pstats.Stats) -> dict[str, float]:
    """Own time per room, numpy / builtin / stdlib time charged to the calling rooms."""
    raw = stats.stats  # func -> (cc, nc, tt, ct, callers{func: (cc, nc, tt, ct)})
    memo: dict[tuple, dict[str, float]] = {}

    def share(func: tuple, stack: frozenset) -> dict[str, float]:
        """Fractions of `func`'s own time that belong to each room."""
        if func in memo:
            return memo[func]
        room = _room(func)
        if room is not None:
            memo[func] = {room: 1.0}
            return memo[func]
        callers = raw.get(func, (0, 0, 0.0, 0.0, {}))[4]
        weights = {c: v[2] for c, v in callers.items() if c not in stack}
        total = sum(weights.values())
        if not weights or total <= 0.0:
            weights = {c: float(v[1]) for c, v in callers.items() if c not in stack}
            total = sum(weights.values())
        if total <= 0.0:
            out = {"other (unattributed)": 1.0}
        else:
            out: dict[str, float] = defaultdict(float)
            for c, w in weights.items():
                for r, frac in share(c, stack | {func}).items():
                    out[r] += frac * w / total
            out = dict(out)
        if not stack:
            memo[func] = out
        return out

    rooms: dict[str, float] = defaultdict(float)
    for func, (_, _, tt, _, _) in raw.items():
        for r, frac in share(func, frozenset()).items():
            rooms[r] += tt * frac
    return dict(rooms)


def _label(func: tuple) -> str:
    filename, line, name = func
    if filename == "~":
        return name
    rel = _rel(filename).split("site-packages/")[-1]
    return f"{rel}:{line}({name})"


def _profiled(n: int, t_sim_s: float, airframe: str) -> tuple[pstats.Stats, dict, float]:
    """(stats, summary, profiled seconds in all) of one pipeline run under cProfile."""
    sc = scenario_for(n, t_sim_s, airframe)
    prof = cProfile.Profile()
    with tempfile.TemporaryDirectory(prefix="bench_swarm_") as tmp:
        cfg = RunConfig(scenario=sc, out_dir=Path(tmp), quiet=True, plot=False, baseline=False)
        prof.enable()
        summary = run(cfg)
        prof.disable()
    stats = pstats.Stats(prof)
    return stats, summary, sum(v[2] for v in stats.stats.values())


def _print_rooms(stats: pstats.Stats, total: float, shown: int | None = None) -> None:
    """Own time and share of the rooms, largest first (the first `shown` of them)."""
    rooms = sorted(rooms_from_stats(stats).items(), key=lambda kv: -kv[1])
    for label, tt in rooms[:shown]:
        print(f"  {label:<36} {tt:8.2f} s {100.0 * tt / total:5.1f} %")


def shares(n: int, t_sim_s: float, airframe: str, shown: int = SHARES_SHOWN) -> None:
    """The rooms' top shares of one profiled pipeline run (what --profile prints first)."""
    stats, summary, total = _profiled(n, t_sim_s, airframe)
    print(
        f"\nwhere the pipeline's time goes (N = {n}, one run under cProfile, "
        f"{summary['realtime_factor']:.2f}x real time under it; top {shown} rooms of own time):"
    )
    _print_rooms(stats, total, shown)


def profile(n: int, t_sim_s: float, top: int, airframe: str) -> None:
    stats, summary, total = _profiled(n, t_sim_s, airframe)
    print(
        f"profile of the lockstep pipeline: N = {n}, {t_sim_s:g} simulated s, loop "
        f"{summary['wall_s']:.2f} s wall under cProfile ({summary['realtime_factor']:.2f}x real "
        f"time), {total:.2f} s profiled in all (set-up and outputs included)"
    )
    print("\nown time by room (numpy, builtins and stdlib charged to the room that called them):")
    _print_rooms(stats, total)
    items = list(stats.stats.items())
    print(f"\ntop {top} functions by own time (tottime):")
    print(f"  {'tottime s':>9} {'calls':>9} {'us/call':>8}  {'room':<30} function")
    for func, (_, nc, tt, _, _) in sorted(items, key=lambda kv: -kv[1][2])[:top]:
        room = _room(func) or "-"
        print(f"  {tt:9.3f} {nc:9d} {1e6 * tt / max(nc, 1):8.1f}  {room:<30} {_label(func)}")
    print(f"\ntop {top} project functions by cumulative time (cumtime):")
    print(f"  {'cumtime s':>9} {'calls':>9} {'us/call':>8}  function")
    project = [kv for kv in items if _rel(kv[0][0]) != kv[0][0] and "bench/" not in kv[0][0]]
    for func, (_, nc, _, ct, _) in sorted(project, key=lambda kv: -kv[1][3])[:top]:
        print(f"  {ct:9.3f} {nc:9d} {1e6 * ct / max(nc, 1):8.1f}  {_label(func)}")


# ---------------------------------------------------------------------------------------- CLI


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-sim-s", type=float, default=20.0, help="simulated s per pipeline run")
    ap.add_argument(
        "--t-bare-s", type=float, default=None, help="simulated s per bare run (3 x --t-sim-s)"
    )
    ap.add_argument("--repeats", type=int, default=2, help="alternating (a)/(b) pairs per N")
    ap.add_argument("--n", type=int, nargs="+", default=list(DEFAULT_NS), help="swarm sizes")
    ap.add_argument("--cpu", type=int, default=None, help="CPU to pin to (default: the last)")
    ap.add_argument("--profile", action="store_true", help="cProfile the pipeline instead")
    ap.add_argument("--profile-n", type=int, default=10, help="N of the profiled run")
    ap.add_argument("--top", type=int, default=25, help="functions listed by --profile")
    ap.add_argument(
        "--no-shares",
        action="store_true",
        help="skip the profiled run at N = 10 after the table (default: it runs)",
    )
    ap.add_argument(
        "--airframe",
        default=DEFAULT_AIRFRAME,
        help=f"airframe of the catalogue (default {DEFAULT_AIRFRAME}, the scenario's)",
    )
    args = ap.parse_args(argv)
    if not (math.isfinite(args.t_sim_s) and args.t_sim_s >= 2.0):
        print("bench_swarm: --t-sim-s must be at least 2 (engaging takes ~1.5 s)", file=sys.stderr)
        return 2
    if args.repeats < 1 or any(n < MIN_AIRCRAFT for n in args.n + [args.profile_n]):
        print(f"bench_swarm: --repeats >= 1 and every N >= {MIN_AIRCRAFT}", file=sys.stderr)
        return 2
    try:  # an unknown airframe is refused here, naming the known ones
        scenario_for(MIN_AIRCRAFT, args.t_sim_s, args.airframe)
    except ScenarioError as e:
        print(f"bench_swarm: {e}", file=sys.stderr)
        return 2
    print(
        f"bench_swarm: {pin_one_core(args.cpu)}; python {sys.version.split()[0]}; airframe "
        f"{args.airframe}",
        flush=True,
    )
    if args.profile:
        profile(args.profile_n, args.t_sim_s, args.top, args.airframe)
    else:
        t_bare = 3.0 * args.t_sim_s if args.t_bare_s is None else args.t_bare_s
        bench(sorted(args.n), args.t_sim_s, t_bare, args.repeats, args.airframe)
        if not args.no_shares:
            shares(10, args.t_sim_s, args.airframe)
    return 0


if __name__ == "__main__":
    sys.exit(main())
