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


def _vehicle_preexec(parent_pid: int) -> Callable[[], None]:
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
        os.nice(VEHICLE_NICENESS)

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
    """One sitl.vehicle process per aircraft over UDP, the bridge here, paced to the wall clock."""
    sc = cfg.scenario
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
