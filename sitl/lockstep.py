"""Lockstep: N JSBSim aircraft with their flight stacks and MAVLink endpoints, in-memory transports
carrying real MAVLink bytes, the bridge and the coordinator, all in this process on one simulated
clock. Deterministic for a scenario.

Each vehicle is the scenario's `VehicleDescription` built by sitl.description.build_vehicle, the
same builder the vehicle process (`python -m sitl.vehicle`) uses.
"""

from __future__ import annotations

import logging
import math
import time
import traceback

import numpy as np

from aircraft.fdm import CrashError
from bridge.link import LinkTiming, VehicleLink
from bridge.outer_loop import BridgeTiming, SwarmBridge
from bridge.signing import LOCKSTEP_START_UNIX_S, signing_timestamp
from bridge.transport import memory_pair
from sitl import description
from sitl.description import vehicle_report
from sitl.faults import FaultyTransport
from sitl.lockstep_nodes import NodeSwarm
from sitl.outputs import TlogWriter, utc_text
from sitl.scenario import bridge_kill_times
from sitl.wiring import (
    Flight,
    FlightError,
    Interrupted,
    RunConfig,
    RunLog,
    SimClock,
    alpha_summary,
    bridge_stream,
    coordinator_config_for,
    coordinator_for,
    faults_summary,
    limits_for,
    progress,
    stop_reason,
)

log = logging.getLogger(__name__)


def run_lockstep(cfg: RunConfig) -> Flight:
    """Fly the scenario in one process on one simulated clock."""
    sc = cfg.scenario
    limits = limits_for(sc)
    plan = sc.fault_plan()
    clock = SimClock()
    key = sc.signing_key()
    sign_t0 = signing_timestamp(LOCKSTEP_START_UNIX_S)
    stacks = []
    endpoints = []
    vehicle_ends = []
    links: list[VehicleLink] = []
    tlogs: list[TlogWriter] = []
    for i, desc in enumerate(sc.vehicles()):
        stack, ep = description.build_vehicle(desc, signing_key=key, signing_timestamp=sign_t0)
        a, b = memory_pair()
        if plan.any_link_fault:
            b = FaultyTransport(b, plan, i + 1, np.random.default_rng([sc.seed, i + 1]), clock)
        tl = TlogWriter(cfg.out_dir / f"{i + 1}.tlog")
        link = VehicleLink(
            b, f"vehicle {i + 1}", stream=bridge_stream(key, sign_t0), expected_sysid=i + 1,
            on_message=tl.write, on_sent=tl.write, timing=LinkTiming(),
        )  # fmt: skip
        stacks.append(stack)
        endpoints.append(ep)
        vehicle_ends.append(a)
        links.append(link)
        tlogs.append(tl)

    crashed: list[int] = []
    killed: list[int] = []
    per_aircraft = sc.bridges == "per-aircraft"
    if per_aircraft:
        # one bridge per aircraft, the mesh radio between them (sitl/lockstep_nodes.py); the
        # radio's range from where the aircraft truly are (a lost one is nowhere)
        def true_positions() -> np.ndarray:
            gone = set(crashed) | set(killed)
            return np.array(
                [
                    np.full(3, np.nan) if i + 1 in gone else s.state().pos_ned_m
                    for i, s in enumerate(stacks)
                ]
            )

        coord = None
        bridge = NodeSwarm(
            sc, links, coordinator_config_for(sc, limits), true_positions, key=key,
            sign_t0=sign_t0, kill_at=bridge_kill_times(sc),
        )  # fmt: skip
    else:
        coord = coordinator_for(sc, limits)
        bridge = SwarmBridge(
            links, coord, origin=sc.geodetic_origin, timing=BridgeTiming(setpoint_hz=sc.setpoint_hz)
        )
    runlog = RunLog(sc)
    dec_ctrl = sc.physics_hz // sc.control_hz
    dec_sp = sc.physics_hz // sc.setpoint_hz
    n_steps = int(round(sc.t_end_s * sc.physics_hz))
    dt = 1.0 / sc.physics_hz
    kill_at = {i: plan.kill_time(i + 1) for i in range(sc.n)}
    events = runlog.events
    # The live vehicles in sysid order, each as (index, stack.step, endpoint.poll,
    # endpoint.receive, its end of the link, its kill time or +inf): the loops of fly_block look
    # nothing up per vehicle and step, and a vehicle lost leaves the list.
    live = [
        (i, stack.step, ep.poll, ep.receive, end, math.inf if kill_at[i] is None else kill_at[i])
        for i, (stack, ep, end) in enumerate(zip(stacks, endpoints, vehicle_ends, strict=True))
    ]

    def fly_block(k0: int, k1: int) -> object:
        """Physics steps k0 + 1 .. k1 of every live vehicle, one vehicle's steps after another's,
        its endpoint polled at the control rate; then the bridge (and what it sent, delivered)
        if k1 is a setpoint step. Returns the bridge's tick or None.

        The vehicles meet only through the bridge, which runs at the block's end, and each
        vehicle's own order (step, poll at the control steps) is the one of step-by-step
        lockstep, so the run is the same; flying one vehicle's steps together keeps its JSBSim
        instance in the processor's caches (bare JSBSim: 100 aircraft 5 steps each in turn cost
        about 0.6 of one step each in turn; bench/bench_swarm.py measures both)."""
        nonlocal live
        lost = []  # indices of the vehicles lost in this block
        kills = []
        for i, step, poll, _, end, kill_t in live:
            send = end.send
            for k in range(k0 + 1, k1 + 1):
                t = k * dt
                if t >= kill_t:
                    killed.append(i + 1)
                    end.close()
                    kills.append((t, i + 1))
                    lost.append(i)
                    break
                try:
                    step()
                except CrashError as exc:
                    crashed.append(i + 1)
                    end.close()
                    log.warning("aircraft %d %s", i + 1, exc)
                    lost.append(i)
                    break
                if k % dec_ctrl == 0:
                    for data in poll(t):
                        send(data)
        for t, sysid in sorted(kills):  # in the order of time, then of sysid
            events.append(dict(t_s=t, sysid=sysid, event="killed"))
        if lost:
            live = [v for v in live if v[0] not in lost]
        t = k1 * dt
        clock.t_s = t  # (the faults' clock: read on the bridge's side of the links only)
        if k1 % dec_sp != 0:
            return None
        tick = bridge.step(t)
        for _, _, _, receive, end, _ in live:
            for data in end.recv():
                receive(data, t)
        return tick

    def block_end(k: int) -> int:
        """The setpoint step after step k: where the block from k ends."""
        return (k // dec_sp + 1) * dec_sp

    bar = progress(sc.t_end_s, cfg.quiet)
    bridge.engage(0.0)
    wall0 = time.perf_counter()
    last_bar_s = 0
    k = 0
    stopped = reason = trace = None
    try:
        while k < n_steps:
            k0, k = k, min(n_steps, block_end(k))
            tick = fly_block(k0, k)
            if tick is not None:
                runlog.tick(tick, bridge.ticks)
            t = k * dt
            if bar is not None and int(t) > last_bar_s:
                bar.update(int(t) - last_bar_s)
                last_bar_s = int(t)
                d = runlog.last_centroid_distance_m()
                if d is not None:
                    bar.set_postfix(
                        centroid_m=f"{d:.0f}", rtf=f"{t / (time.perf_counter() - wall0):.1f}"
                    )
    except (KeyboardInterrupt, Interrupted, Exception) as exc:
        stopped, reason = stop_reason(exc, k * dt)
        if stopped == "error" and not isinstance(exc, FlightError):
            trace = traceback.format_exc()
    t_flown = k * dt
    loop_wall = time.perf_counter() - wall0
    # failsafes of the flight itself: a setpoint stream ends with the release, and a vehicle whose
    # mode command is still in flight may time out into HOLD, which is where it is being sent
    failsafes = {str(i + 1): s.status().failsafes for i, s in enumerate(stacks)}
    if bar is not None:
        bar.close()
    if stopped is None:
        # Hand every aircraft back (and confirm), as the bridge does at the end of a real flight.
        bridge.release(n_steps * dt)
        while not bridge.releasing_done() and k < n_steps + 10 * sc.physics_hz:
            k0, k = k, block_end(k)
            fly_block(k0, k)
    for tl in tlogs:
        tl.close()
    released = [
        lk.sysid for lk in links if lk.engage_state.value == "released" and lk.sysid is not None
    ]
    if per_aircraft:
        events.extend(bridge.events)
        events.sort(key=lambda e: (e["t_s"], e.get("sysid") or 0))
    extra = dict(
        tlog_epoch_utc=utc_text(tlogs[0].epoch_us) if tlogs else None,
        aircraft=[i + 1 for i in range(sc.n)],
        vehicles=[vehicle_report(s, ep) for s, ep in zip(stacks, endpoints, strict=True)],
        crashed=sorted(crashed),
        lost=sorted(set(crashed) | set(killed)),
        failsafes=sum(failsafes.values()),
        faults=faults_summary(plan, links, events, sc),
        failsafes_by_sysid=failsafes,
        released=released,
        graph_connected_fraction=runlog.graph_connected_fraction(),
        ascent_counts=bridge.ascent_counts if per_aircraft else coord.ascent_counts,
        steps=n_steps,
        realtime_factor=t_flown / loop_wall if loop_wall > 0 else None,
        wall_s=loop_wall,
        setpoints_sent={str(lk.sysid): lk.counters.setpoints_sent for lk in links},
        setpoints_received={
            str(i + 1): ep.counters.setpoints_received for i, ep in enumerate(endpoints)
        },  # fmt: skip
        setpoints_accepted={
            str(i + 1): s.status().setpoints_accepted for i, s in enumerate(stacks)
        },
        **alpha_summary([s.alpha_report for s in stacks]),
        **(bridge.summary() if per_aircraft else {}),
    )
    k2_report = None if per_aircraft else coord.k2_report  # (no node flies the swarm's k2)
    return Flight(
        runlog.rec.arrays(), k2_report, extra, t_flown_s=t_flown, stopped_by=stopped,
        reason=reason, traceback=trace, write_errors=[tl.error for tl in tlogs if tl.error],
    )  # fmt: skip
