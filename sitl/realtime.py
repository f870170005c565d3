"""Real time: one `python -m sitl.vehicle` process per aircraft on UDP base_port + i, and the
bridge in this process, paced to the wall clock (times the scenario's speedup).

Each vehicle process is started with its `VehicleDescription`'s own command line
(`description.to_argv()`), so every setting of the scenario reaches it by construction, and it
builds itself with the same builder as lockstep. The summary's `vehicles` is what each process
reported it is in its ready line.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import json
import logging
import math
import os
import signal
import subprocess
import sys
import time
import traceback
from collections.abc import Callable

import numpy as np

from bridge.link import VehicleLink
from bridge.outer_loop import BridgeTiming, SwarmBridge
from bridge.signing import signing_timestamp
from bridge.transport import open_transport
from sitl.description import VehicleDescription
from sitl.faults import FaultyTransport
from sitl.outputs import TlogWriter, utc_text
from sitl.scenario import UNREAD_STREAM_RATES_HZ
from sitl.vehicle import parse_ready_line
from sitl.wiring import (
    Flight,
    FlightError,
    Interrupted,
    RunConfig,
    RunError,
    RunLog,
    SimClock,
    bridge_stream,
    coordinator_for,
    faults_summary,
    limits_for,
    progress,
    stop_reason,
)

log = logging.getLogger(__name__)

VEHICLE_NICENESS = 15
"""Vehicle processes run at this niceness, the bridge at the caller's."""


def vehicle_command(description: VehicleDescription) -> list[str]:
    """The command line that starts a vehicle process for a description. A keyed vehicle of a
    run takes up its signing state file beside the key, and starts a new one when there is none
    yet (`--signing-state new`: a first run with this key), where one started by hand refuses."""
    if description.signing_key_file is not None:
        description = dataclasses.replace(description, signing_state="new")
    return [sys.executable, "-m", "sitl.vehicle", *description.to_argv()]


PR_SET_PDEATHSIG = 1  # linux/prctl.h
_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None


def _vehicle_preexec(parent_pid: int, niceness: int = VEHICLE_NICENESS) -> Callable[[], None]:
    """What a vehicle process does between fork and exec: its own process group (a terminal's
    Ctrl-C reaches the runner, which stops the vehicles after writing what was flown), SIGTERM
    when the runner dies however it dies (Linux's parent-death signal, checked against a runner
    that died before it was set), and a priority below the runner's."""

    def preexec() -> None:
        os.setpgid(0, 0)
        if _LIBC is not None:
            _LIBC.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
            if os.getppid() != parent_pid:
                os._exit(1)
        os.nice(niceness)

    return preexec


def _end_group(p: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    """Signal a vehicle's whole process group (it is its group's leader)."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(p.pid, sig)


def _stop_vehicles(procs: list[subprocess.Popen]) -> dict[int, dict]:
    """SIGTERM every vehicle still running, wait, and read the stats line each prints at a clean
    stop (sitl.vehicle): {sysid: stats}."""
    for p in procs:
        if p.poll() is None:
            _end_group(p)
    stats: dict[int, dict] = {}
    for p in procs:
        try:
            out, _ = p.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            _end_group(p, signal.SIGKILL)
            out, _ = p.communicate()
        for line in (out or "").splitlines():
            if line.startswith("stats "):
                try:
                    d = json.loads(line[6:])
                    stats[int(d["sysid"])] = d
                except (ValueError, KeyError):
                    pass
    return stats


def run_realtime(cfg: RunConfig) -> Flight:
    """One sitl.vehicle process per aircraft over UDP, the bridge here, paced to the wall clock
    (with `bridges = "per-aircraft"`: run_realtime_nodes)."""
    sc = cfg.scenario
    if sc.bridges == "per-aircraft":
        return run_realtime_nodes(cfg)
    limits = limits_for(sc)
    descriptions = sc.vehicles()
    links: list[VehicleLink] = []
    tlogs: list[TlogWriter] = []
    procs: list[subprocess.Popen] = []
    errlogs: list = []
    epoch_us = int(time.time() * 1e6)  # the tlogs count from the run's real start
    plan = sc.fault_plan()
    key = sc.signing_key()
    clock = SimClock()
    runlog = RunLog(sc)
    events = runlog.events
    killed: list[int] = []
    reports: list[dict | None] = []
    try:
        for i in range(sc.n):
            url = f"udpin:127.0.0.1:{sc.base_port + i}"
            tr = open_transport(url)
            if plan.any_link_fault:
                tr = FaultyTransport(
                    tr, plan, i + 1, np.random.default_rng([sc.seed, i + 1]), clock
                )
            tl = TlogWriter(cfg.out_dir / f"{i + 1}.tlog", epoch_us=epoch_us)
            stream = bridge_stream(key, signing_timestamp(time.time()))
            links.append(
                VehicleLink(
                    tr,
                    url,
                    stream=stream,
                    expected_sysid=i + 1,
                    on_message=tl.write,
                    on_sent=tl.write,
                )  # fmt: skip
            )
            tlogs.append(tl)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        for i, desc in enumerate(descriptions):
            # each vehicle's warnings go to DIR/vehicle-<sysid>.log (a pipe nobody reads during
            # the run could fill and stall it); an empty one is removed at the end
            errlog = open(cfg.out_dir / f"vehicle-{i + 1}.log", "w")  # noqa: SIM115
            errlogs.append(errlog)
            procs.append(
                subprocess.Popen(
                    vehicle_command(desc),
                    stdout=subprocess.PIPE,
                    stderr=errlog,
                    text=True,
                    env=env,
                    # below the bridge's priority: on a machine shared by dozens of vehicles the
                    # one bridge must not get only 1 / (N + 1) of the CPU; dies with the runner
                    preexec_fn=_vehicle_preexec(os.getpid()),
                )  # fmt: skip
            )
        for i, p in enumerate(procs):  # each prints one line when ready
            line = p.stdout.readline()
            if not line:
                p.wait(timeout=10)
                err = (cfg.out_dir / f"vehicle-{i + 1}.log").read_text().strip()
                raise RunError(f"vehicle {i + 1} did not start: {err or 'no output'}")
            reports.append(parse_ready_line(line.strip()))
        coord = coordinator_for(sc, limits)
        # the vehicles are ours and were started with these rates; a vehicle that is not ours
        # (another autopilot on the port) is asked for them too
        timing = BridgeTiming(setpoint_hz=sc.setpoint_hz, extra_rates_hz=UNREAD_STREAM_RATES_HZ)
        bridge = SwarmBridge(
            links, coord, origin=sc.geodetic_origin, timing=timing, on_takeover=sc.on_takeover
        )
        for lk in links:  # what queued while the others started is old: drop it, do not parse it
            lk.transport.recv()
        wall0 = time.monotonic()

        def now() -> float:
            return (time.monotonic() - wall0) * sc.speedup

        bar = progress(sc.t_end_s, cfg.quiet)
        bridge.engage(0.0)
        last_bar = 0
        t = 0.0
        stopped = reason = trace = None
        try:
            while True:
                t = now()
                clock.t_s = t
                if t >= sc.t_end_s:
                    break
                for i, p in enumerate(procs):
                    kt = plan.kill_time(i + 1)
                    if kt is not None and t >= kt and (i + 1) not in killed:
                        p.send_signal(signal.SIGTERM)  # the aircraft is lost: its vehicle stops
                        killed.append(i + 1)
                        events.append(dict(t_s=t, sysid=i + 1, event="killed"))
                tick = bridge.step(t)
                if tick is not None:
                    runlog.tick(tick, bridge.ticks)
                for lk in links:  # a link gone quiet says so (and why, when it can tell)
                    if (note := lk.silence_note(t)) is not None:
                        log.warning("%s", note)
                if bar is not None and int(t) > last_bar:
                    bar.update(int(t) - last_bar)
                    last_bar = int(t)
                # sleep to the bridge's next setpoint tick (waking in between would only poll
                # every link for nothing; waking on a clock of our own would drift against its
                # schedule)
                sleep = (bridge.next_setpoint_t_s - now()) / sc.speedup
                if sleep > 0:
                    time.sleep(min(sleep, 0.05))
        except (KeyboardInterrupt, Interrupted, Exception) as exc:
            stopped, reason = stop_reason(exc, t)
            if stopped == "error" and not isinstance(exc, FlightError):
                trace = traceback.format_exc()
        loop_wall = time.monotonic() - wall0
        if bar is not None:
            bar.close()
        if stopped is None:
            bridge.release(now())
            t_stop = time.monotonic() + 8.0
            while not bridge.releasing_done() and time.monotonic() < t_stop:
                bridge.step(now())
                time.sleep(0.01)
        released = [lk.sysid for lk in links if lk.engage_state.value == "released"]
        taken = {str(lk.sysid): lk.overridden_t_s for lk in links if lk.overridden}
        failsafes = {str(lk.sysid): lk.counters.failsafes for lk in links}
        # lost: killed on purpose, or a vehicle process that ended by itself before the end
        lost = sorted(set(killed) | {i + 1 for i, p in enumerate(procs) if p.poll() is not None})
        vstats = _stop_vehicles(procs)
        links_out = _link_stats(links, vstats, sc.speedup)
        extra = dict(
            tlog_epoch_utc=utc_text(epoch_us),
            aircraft=[i + 1 for i in range(sc.n)], vehicles=reports, crashed=[], lost=lost,
            faults=faults_summary(plan, links, events, sc),
            failsafes=sum(failsafes.values()), failsafes_by_sysid=failsafes, released=released,
            taken_over_by_pilot=taken, steps=bridge.ticks, ascent_counts=coord.ascent_counts,
            realtime_factor=t / loop_wall if loop_wall > 0 else None,
            wall_s=loop_wall,
            setpoints_sent={str(lk.sysid): lk.counters.setpoints_sent for lk in links},
            setpoints_received={k: v["setpoints_received_by_vehicle"] for k, v in
                                links_out.items()},
            links=links_out, setpoint_hz=sc.setpoint_hz,
        )  # fmt: skip
        for tl in tlogs:
            tl.close()
        return Flight(
            runlog.rec.arrays(), coord.k2_report, extra, t_flown_s=min(t, sc.t_end_s),
            stopped_by=stopped, reason=reason, traceback=trace,
            write_errors=[tl.error for tl in tlogs if tl.error],
        )  # fmt: skip
    finally:  # every exit path ends every vehicle's process group
        for p in procs:
            if p.poll() is None:
                _end_group(p)
        for p in procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                _end_group(p, signal.SIGKILL)
                p.wait()
            if p.stdout:
                p.stdout.close()
        for f in errlogs:  # a vehicle that had nothing to say leaves no log
            f.close()
            with contextlib.suppress(OSError):
                if os.path.getsize(f.name) == 0:
                    os.unlink(f.name)
        for lk in links:
            lk.transport.close()
        for tl in tlogs:
            tl.close()


def _link_stats(links: list[VehicleLink], vstats: dict[int, dict], speedup: float) -> dict:
    """Per link: heartbeats and the largest gaps (wall s), setpoints sent and received by the
    vehicle, the received rate, and the vehicle's own stats line."""
    out = {}
    for i, lk in enumerate(links):
        c = lk.counters
        streamed = (
            (c.last_setpoint_t_s - c.first_setpoint_t_s) / speedup
            if c.first_setpoint_t_s is not None and c.last_setpoint_t_s is not None
            else 0.0
        )
        got = vstats.get(i + 1, {}).get("setpoints_received")
        out[str(i + 1)] = dict(
            heartbeats_received=c.heartbeats_received,
            max_heartbeat_gap_wall_s=c.max_heartbeat_gap_s / speedup,
            max_setpoint_gap_wall_s=c.max_setpoint_gap_s / speedup,
            setpoints_sent=c.setpoints_sent,
            setpoints_received_by_vehicle=got,
            received_rate_hz=None if got is None or streamed <= 0 else got / streamed,
            # datagrams from another address than the vehicle's, and of them the ones with no
            # valid frame (a forged header, a wrong signature): ignored
            foreign_datagrams=c.foreign_datagrams,
            forged_datagrams=c.forged_datagrams,
            restarts=len(lk.restarts),
            vehicle=vstats.get(i + 1),
        )
    return out


# --- one bridge per aircraft ----------------------------------------------------------------

NODE_NICENESS = 0
"""Node processes run at the runner's priority: each is a bridge, whose setpoint ticks and mesh
slots must keep time, where the vehicles' physics only has to keep up on average (measured on a
loaded machine, nodes at niceness 5 ran their 24 Hz ticks at 5 Hz and sent 3.7 of their 10
messages a second)."""
NODES_VEHICLE_NICENESS = 5
"""A per-aircraft run's vehicles: below the nodes, which need little CPU each (3 % of a core
measured at N = 10) but must keep time, and not at the one bridge's VEHICLE_NICENESS, at which
any other load on the machine starves them (measured at a load average of 18 on 2 cores: a
vehicle's simulated time 10.8 s at the run's 24 s)."""
NODE_START_MARGIN_WALL_S = 0.3
"""The swarm's t = 0 is this long after the last node said it is ready."""
NODE_STOP_WAIT_WALL_S = 8.0
"""How long the nodes get to release their vehicles (PX4 Hold) after SIGTERM."""
NODE_ROW_MAX_AGE_S = 0.5
"""A node's recorded row stands for the series' instants up to this long after it (3 setpoint
ticks at 24 Hz); later, the node is taken as not commanding its aircraft."""
HOLD_MODES = ("AUTO.LOITER", "HOLD", "LOITER")
"""The modes a vehicle falls back to (PX4's Hold, ArduPlane's LOITER)."""


def node_command(sc, i: int, mesh_url: str, record: str) -> list[str]:
    """The command line of aircraft i's companion computer (`python -m bridge --node`): its
    vehicle on base_port + i, the relay's socket `mesh_url`, the scenario's outer loop."""
    src = ",".join(f"{v:g}" for v in sc.source_ned_m)
    scale = ",".join(f"{v:g}" for v in sc.field_scale_m)
    origin = ",".join(repr(float(v)) for v in sc.origin)
    argv = [
        sys.executable, "-m", "bridge", "--node", "--sysid", str(i + 1),
        "--connect", f"udpin:127.0.0.1:{sc.base_port + i}", "--mesh", mesh_url,
        "--field", "gaussian" if sc.field == "virtual" else "mavlink",
        "--source-ned", src, "--field-scale-m", scale, "--origin", origin,
        "--airframe", sc.airframe, "--airspeed-mps", repr(float(sc.airspeed_mps)),
        "--ascent", sc.ascent, "--desired-roll", sc.desired_roll,
        "--mu-star-deg", repr(math.degrees(sc.mu_star_rad)), "--dialect", sc.autopilot,
        "--setpoint-hz", repr(float(sc.setpoint_hz)),
        "--mesh-rate-hz", repr(float(sc.mesh_rate_hz)),
        "--mesh-bandwidth-bps", repr(float(sc.mesh_bandwidth_bps)),
        "--speedup", repr(float(sc.speedup)), "--start-on-stdin", "--record", record, "--quiet",
    ]  # fmt: skip
    if sc.min_height_m is not None:
        argv += ["--min-height-m", repr(float(sc.min_height_m))]
    if sc.separation_m is not None:
        argv += ["--separation-m", repr(float(sc.separation_m))]
    argv += ["--dispersion-floor-m2", repr(float(sc.dispersion_floor_m2))]
    argv += ["--cohesion-radius-m", repr(float(sc.cohesion_radius_flown_m))]
    if getattr(sc, "signing_key_file", None):
        argv += ["--signing-key", str(sc.signing_key_file)]
    return argv


def _stats_line(out: str) -> dict | None:
    for line in (out or "").splitlines():
        if line.startswith("stats "):
            with contextlib.suppress(ValueError):
                return json.loads(line[6:])
    return None


def _read_records(path) -> list[dict]:
    """A node's recorded rows (a line cut short by a kill is left out)."""
    rows = []
    with contextlib.suppress(OSError), open(path) as f:
        for line in f:
            with contextlib.suppress(ValueError):
                rows.append(json.loads(line))
    return rows


class _Watch:
    """What the runner sees of the vehicles: each one's ground-station link (its telemetry, as a
    ground station would), never a node's report. Sends nothing."""

    def __init__(self, sc, key: bytes | None) -> None:
        self.links: list[VehicleLink] = []
        self.origin = sc.geodetic_origin
        try:
            for i in range(sc.n):
                tr = open_transport("udpin:127.0.0.1:0")
                stream = bridge_stream(key, signing_timestamp(time.time()))
                self.links.append(VehicleLink(tr, f"ground station of {i + 1}", stream=stream,
                                              expected_sysid=i + 1))  # fmt: skip
        except BaseException:
            self.close()
            raise
        self.urls = [f"udpout:127.0.0.1:{lk.transport.local_address[1]}" for lk in self.links]

    def states(self, t_s: float) -> list:
        out = []
        for lk in self.links:
            lk.poll(t_s)
            out.append(lk.state(t_s, self.origin))
        return out

    def close(self) -> None:
        for lk in self.links:
            lk.transport.close()


def _nodes_series(runlog: RunLog, sc, watched: list, node_rows: list[list[dict]]) -> None:
    """The run's series: positions, attitude and airspeed from the watched telemetry, the swarm's
    figures (centroid, lambda_min(P), the mesh's range graph) from them; each aircraft's
    direction, setpoint and estimate from its own node's records (the row at or before each
    instant, at most NODE_ROW_MAX_AGE_S old)."""
    from controllers import consensus, source_seeking

    n = sc.n
    times = [np.array([r["t_s"] for r in rows]) for rows in node_rows]
    keys = runlog.rec.keys
    for t, pos, vel, R, V in watched:
        live = np.all(np.isfinite(pos), axis=1)
        row: dict = {}
        per = dict(
            delta_rad=np.full(n, np.nan), mu_rad=np.full(n, np.nan), sigma=np.full(n, np.nan),
            rate_sp_frd_rps=np.full((n, 3), np.nan), thrust_sp=np.full(n, np.nan),
            bank_cmd_rad=np.full(n, np.nan), commanded=np.zeros(n, bool),
            m_d_flown_ned=np.full((n, 3), np.nan), m_d_estimate_ned=np.full((n, 3), np.nan),
            hold_each=np.ones(n, bool), neighbours=np.zeros(n), reach=np.zeros(n),
        )  # fmt: skip
        for i in range(n):
            k = int(np.searchsorted(times[i], t, side="right")) - 1
            if k < 0 or t - times[i][k] > NODE_ROW_MAX_AGE_S:
                continue
            r = node_rows[i][k]
            for name, arr in per.items():
                v = r.get(name)
                if v is not None:
                    arr[i] = np.asarray(v, dtype=float) if arr.dtype != bool else bool(v)
        c = source_seeking.centroid(pos[live]) if live.sum() else np.full(3, np.nan)
        lam = float("nan")
        if live.sum() >= 4:
            lam = float(source_seeking.lambda_min(source_seeking.covariance(pos[live] - c)))
        m = per["m_d_estimate_ned"]
        ok = np.all(np.isfinite(m), axis=1) & ~per["hold_each"] & per["commanded"]
        m_sw = m[ok].mean(axis=0) if ok.any() else np.full(3, np.nan)
        if ok.any() and np.linalg.norm(m_sw) > 0:
            m_sw = m_sw / np.linalg.norm(m_sw)
        adj = consensus.comm_graph(pos, live, sc.comm_range_m)
        labels = consensus.components(adj)[live] if live.any() else np.array([])
        row.update(per, live=live, centroid_ned_m=c, m_d_ned=m_sw, lambda_min_P_m2=lam,
                   turn_side=0.0, m_d_spread_rad=consensus.max_pairwise_angle(m, ok),
                   graph_connected=len(set(labels.tolist())) <= 1,
                   n_components=len(set(labels.tolist())))  # fmt: skip
        row = {k: v for k, v in row.items() if k in keys}
        runlog.log(t, pos, vel, R, V, row)


def run_realtime_nodes(cfg: RunConfig) -> Flight:
    """`bridges = "per-aircraft"` in real time: N vehicle processes, N node processes (`python -m
    bridge --node`, one per aircraft, its own companion computer), and here only the mesh's radio
    relay (sitl/radio_relay.py) and the watch (each vehicle's ground-station telemetry, from which
    the relay takes the true positions and the series its positions). Every process is ended on
    every exit path: SIGTERM to the nodes first (each releases its vehicle and prints its stats),
    then to the vehicles; the parent-death signal ends both when this process is killed."""
    from sitl.radio import RadioConfig
    from sitl.radio_relay import RadioRelay
    from sitl.scenario import bridge_kill_times
    from sitl.wiring import MESH_SEED_STREAM

    sc = cfg.scenario
    plan = sc.fault_plan()
    bridge_kills = bridge_kill_times(sc)  # {node index: t}
    key = sc.signing_key()
    radio_cfg = RadioConfig(
        comm_range_m=sc.comm_range_m, mesh_drop_rate=sc.mesh_drop_rate,
        mesh_latency_ms=sc.mesh_latency_ms,
        mesh_bandwidth_bps=sc.mesh_bandwidth_bps,
        mesh_rate_hz=sc.mesh_rate_hz,
    )  # fmt: skip
    runlog = RunLog(sc)
    events = runlog.events
    vprocs: list[subprocess.Popen] = []
    nprocs: list[subprocess.Popen] = []
    errlogs: list = []
    relay = watch = None
    killed: list[int] = []
    bridges_killed: list[int] = []
    node_stats: dict[int, dict] = {}
    try:
        relay = RadioRelay(sc.n, radio_cfg, np.random.default_rng([sc.seed, MESH_SEED_STREAM]))
        watch = _Watch(sc, key)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        reports = []
        for i, desc in enumerate(sc.vehicles()):
            desc = dataclasses.replace(desc, gcs_connect=watch.urls[i])
            errlog = open(cfg.out_dir / f"vehicle-{i + 1}.log", "w")  # noqa: SIM115
            errlogs.append(errlog)
            vprocs.append(subprocess.Popen(
                vehicle_command(desc), stdout=subprocess.PIPE, stderr=errlog, text=True, env=env,
                preexec_fn=_vehicle_preexec(os.getpid(), NODES_VEHICLE_NICENESS),
            ))  # fmt: skip
        for i, p in enumerate(vprocs):
            line = p.stdout.readline()
            if not line:
                p.wait(timeout=10)
                err = (cfg.out_dir / f"vehicle-{i + 1}.log").read_text().strip()
                raise RunError(f"vehicle {i + 1} did not start: {err or 'no output'}")
            reports.append(parse_ready_line(line.strip()))
        records = [cfg.out_dir / f"node-{i + 1}.jsonl" for i in range(sc.n)]
        for i in range(sc.n):
            with contextlib.suppress(FileNotFoundError):
                records[i].unlink()
            errlog = open(cfg.out_dir / f"node-{i + 1}.log", "w")  # noqa: SIM115
            errlogs.append(errlog)
            nprocs.append(subprocess.Popen(
                node_command(sc, i, relay.url(i), str(records[i])), stdin=subprocess.PIPE,
                stdout=subprocess.PIPE, stderr=errlog, text=True, env=env,
                preexec_fn=_vehicle_preexec(os.getpid(), NODE_NICENESS),
            ))  # fmt: skip
        for i, p in enumerate(nprocs):  # each says when its vehicle's telemetry arrived
            line = p.stdout.readline()
            if not line.startswith(f"node {i + 1} ready"):
                p.wait(timeout=10)
                err = (cfg.out_dir / f"node-{i + 1}.log").read_text().strip()
                raise RunError(f"node {i + 1} did not start: {err or line.strip() or 'no output'}")
        epoch = time.time() + NODE_START_MARGIN_WALL_S
        for p in nprocs:  # one epoch for every node's clock: their mesh slots fall together
            p.stdin.write(f"start {epoch!r}\n")
            p.stdin.flush()

        # the same epoch on the monotonic clock (a wall clock stepped during the run does not
        # take the radio's time back), as each node does
        mono_epoch = time.monotonic() - (time.time() - epoch)
        relay.set_clock(epoch, sc.speedup)  # the kernel's receive timestamps, on this clock

        def now() -> float:
            return (time.monotonic() - mono_epoch) * sc.speedup

        wall0 = time.monotonic()
        bar = progress(sc.t_end_s, cfg.quiet)
        last_bar = 0
        watched = []
        next_row = 0.0
        n = sc.n
        stopped = reason = trace = None
        t = 0.0
        try:
            while True:
                t = now()
                if t >= sc.t_end_s:
                    break
                for i in range(n):
                    kt = plan.kill_time(i + 1)
                    if kt is not None and t >= kt and (i + 1) not in killed:
                        vprocs[i].send_signal(signal.SIGTERM)
                        killed.append(i + 1)
                        events.append(dict(t_s=t, sysid=i + 1, event="killed"))
                    bt = bridge_kills.get(i)
                    if bt is not None and t >= bt and (i + 1) not in bridges_killed:
                        # the companion computer dies: no release, its vehicle's own failsafe
                        _end_group(nprocs[i], signal.SIGKILL)
                        bridges_killed.append(i + 1)
                        events.append(dict(t_s=t, sysid=i + 1, event="bridge_killed"))
                states = watch.states(t)
                pos = np.full((n, 3), np.nan)
                for i, st in enumerate(states):
                    if st is not None:
                        pos[i] = st.pos_ned_m
                relay.pump(t, pos)
                if t >= next_row:
                    next_row = t + 1.0 / SERIES_HZ_NODES
                    vel = np.full((n, 3), np.nan)
                    R = np.full((n, 3, 3), np.nan)
                    V = np.full(n, np.nan)
                    for i, st in enumerate(states):
                        if st is not None:
                            vel[i], R[i], V[i] = st.vel_ned_mps, st.R_ned_frd, st.airspeed_mps
                    watched.append((t, pos, vel, R, V))
                if bar is not None and int(t) > last_bar:
                    bar.update(int(t) - last_bar)
                    last_bar = int(t)
                time.sleep(RELAY_PERIOD_WALL_S)
        except (KeyboardInterrupt, Interrupted, Exception) as exc:
            stopped, reason = stop_reason(exc, t)
            if stopped == "error":
                trace = traceback.format_exc()
        loop_wall = time.monotonic() - wall0
        if bar is not None:
            bar.close()
        # the nodes release their vehicles (PX4 Hold) and say what they did
        for p in nprocs:
            if p.poll() is None:
                _end_group(p)
        t_stop = time.monotonic() + NODE_STOP_WAIT_WALL_S
        while any(p.poll() is None for p in nprocs) and time.monotonic() < t_stop:
            watch.states(now())
            time.sleep(0.02)
        for i, p in enumerate(nprocs):
            if p.poll() is None:
                _end_group(p, signal.SIGKILL)
            out, _ = p.communicate()
            if (st := _stats_line(out)) is not None:
                node_stats[i + 1] = st
        for _ in range(10):  # the modes they ended in, as the ground station hears them
            watch.states(now())
            time.sleep(0.02)
        final_modes = {str(lk.sysid or i + 1): lk.mode_name for i, lk in enumerate(watch.links)}
        lost = sorted(set(killed) | {i + 1 for i, p in enumerate(vprocs) if p.poll() is not None})
        vstats = _stop_vehicles(vprocs)
        node_rows = [_read_records(r) for r in records]
        _nodes_series(runlog, sc, watched, node_rows)
        nodes = []
        for i, p in enumerate(nprocs):
            c = relay.node_counters(i)
            st = node_stats.get(i + 1, {})
            nodes.append(dict(
                sysid=i + 1, pid=p.pid, msgs_sent=c["tx_msgs"], msgs_received=c["rx_msgs"],
                bytes_sent=c["tx_bytes"], bytes_received=c["rx_bytes"],
                tx_bytes_per_s_max=c["tx_bytes_per_s_max"],
                tx_msgs_per_s_max=c["tx_msgs_per_s_max"], dropped_by_caps=c["dropped_rate"]
                + c["dropped_bandwidth"], lost_range=c["lost_range"], lost_drop=c["lost_drop"],
                killed=(i + 1) in bridges_killed, exit_status=p.returncode, stats=st or None,
                cpu_s=st.get("cpu_s"), final_mode=final_modes.get(str(i + 1)),
            ))  # fmt: skip
        released = [int(s) for s, m in final_modes.items() if m in HOLD_MODES]
        # the vehicles' own count (the watch engages nothing, so it counts none)
        failsafes = {str(i + 1): int((vstats.get(i + 1) or {}).get("failsafes", 0))
                     for i in range(n)}  # fmt: skip
        extra = dict(
            aircraft=[i + 1 for i in range(n)], vehicles=reports, crashed=[], lost=lost,
            faults=faults_summary(plan, watch.links, events, sc),
            failsafes=sum(failsafes.values()), failsafes_by_sysid=failsafes, released=released,
            taken_over_by_pilot={}, steps=sum(int(s.get("ticks", 0)) for s in node_stats.values()),
            ascent_counts=None, realtime_factor=t / loop_wall if loop_wall > 0 else None,
            wall_s=loop_wall, setpoint_hz=sc.setpoint_hz, bridges="per-aircraft", nodes=nodes,
            final_modes=final_modes, bridges_killed=bridges_killed,
            mesh_latency_ms=radio_cfg.mesh_latency_ms, mesh_relay_foreign=int(relay.foreign.sum()),
            vehicle_stats={str(k): v for k, v in vstats.items()},
            **relay.radio.summary(),
        )  # fmt: skip
        return Flight(
            runlog.rec.arrays(), None, extra, t_flown_s=min(t, sc.t_end_s), stopped_by=stopped,
            reason=reason, traceback=trace,
        )  # fmt: skip
    finally:  # every exit path ends every node's and every vehicle's process group
        for p in nprocs + vprocs:
            if p.poll() is None:
                _end_group(p)
        for p in nprocs + vprocs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                _end_group(p, signal.SIGKILL)
                p.wait()
            for f in (p.stdin, p.stdout):
                if f:
                    with contextlib.suppress(OSError):
                        f.close()
        for f in errlogs:
            f.close()
            with contextlib.suppress(OSError):
                if os.path.getsize(f.name) == 0:
                    os.unlink(f.name)
        if watch is not None:
            watch.close()
        if relay is not None:
            relay.close()


SERIES_HZ_NODES = 8.0
"""The series' rate in a per-aircraft run (the one-bridge runs' 24 Hz / LOG_EVERY_TICKS)."""
RELAY_PERIOD_WALL_S = 0.004
"""The relay's and the watch's poll period, wall s (a frame waits at most this beyond its
latency)."""
