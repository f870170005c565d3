"""`python -m sitl.swarm`: a fixed-wing swarm seeks a 3D source through MAVLink.

Three ways to fly the same scenario (sitl/scenario.py):

- lockstep (default): N JSBSim aircraft with their flight stacks and MAVLink endpoints, in-memory
  transports carrying real MAVLink bytes, the bridge and the coordinator, all in this process on
  one simulated clock. Deterministic for a seed.
- `--realtime [--speedup X]`: one `python -m sitl.vehicle` process per aircraft on UDP 14540+i and
  the bridge in this process, paced to the wall clock.
- `--model unicycle`: the paper's ideal 3D unicycles at the same speed (no JSBSim, no MAVLink), the
  baseline the fixed-wing swarm is measured against.

Outputs in `--out DIR` (default runs/<UTC timestamp>/): summary.json, series.npz (numpy/pandas),
one MAVLink telemetry log per aircraft (<sysid>.tlog, what the bridge received), swarm.png.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aircraft.airframes import load_airframe
from aircraft.errors import FdmError
from aircraft.fdm import Aircraft, CrashError
from aircraft.flight_stack import FlightStack
from bridge.endpoint import VehicleEndpoint
from bridge.link import BRIDGE_COMPID, BRIDGE_SYSID, LinkTiming, VehicleLink
from bridge.mavlink import MavlinkStream
from bridge.outer_loop import BridgeTiming, SwarmBridge
from bridge.signing import LOCKSTEP_START_UNIX_S, signing_timestamp
from bridge.transport import TransportError, memory_pair, open_transport
from controllers import attitude, so3, source_seeking
from controllers import fixed_wing as fw
from controllers import path_frame as pf
from controllers.coordinator import Coordinator, CoordinatorConfig
from controllers.types import G_MPS2
from sitl.faults import FaultPlan, FaultyTransport
from sitl.outputs import (
    SeriesRecorder,
    TlogWriter,
    delta_within_fraction,
    first_time_within,
    plot_run,
)
from sitl.scenario import (
    MIN_AIRCRAFT,
    ScenarioError,
    SwarmScenario,
    load_scenario,
    scenario_from_mapping,
)

log = logging.getLogger(__name__)

LOG_EVERY_TICKS = 3
"""The series keeps every third setpoint tick (8 Hz at the default 24 Hz)."""
LOCKSTEP_RATES_HZ = {"ATTITUDE": 2.0, "LOCAL_POSITION_NED": 2.0, "GPS_RAW_INT": 1.0}
"""Lockstep vehicles send the streams the bridge does not read (it takes ATTITUDE_QUATERNION and
GLOBAL_POSITION_INT) at low rates: the same messages, less simulated radio traffic."""
COORDINATOR_TIMEOUT_S = 1.5
VEHICLE_NICENESS = 15
"""Real time: vehicle processes run at this niceness, the bridge at the caller's."""
UNICYCLE_DT_S = 0.01
"""The paper's integration step for the ideal unicycles."""


class RunError(RuntimeError):
    """A run that cannot start (output not writable, a vehicle that will not come up)."""


@dataclass(frozen=True)
class RunConfig:
    scenario: SwarmScenario
    out_dir: Path
    quiet: bool = False
    plot: bool = True
    baseline: bool = True  # jsbsim runs also fly the unicycle baseline for t_reach comparison


# ------------------------------------------------------------------------------------ helpers


STALL_ENVELOPE_REF_MPS = 33.0
"""The airspeed at which the c172x may pull n_max = 1.8: 0.8 of its lift at CLmax (1.47, alpha
0.28 rad; 1 g stall near 22 m/s), leaving alpha margin for gusts (FixedWingLimits)."""


def limits_for(sc: SwarmScenario) -> fw.FixedWingLimits:
    """The conversion's limits, the bank limit no wider than the airframe's."""
    af = load_airframe(sc.airframe)
    base = fw.FixedWingLimits()
    phi = min(base.phi_max_rad, af.bank_limit_rad)
    return dataclasses.replace(base, phi_max_rad=phi, n_ref_airspeed_mps=STALL_ENVELOPE_REF_MPS)


def reach_radius_m(sc: SwarmScenario, limits: fw.FixedWingLimits) -> float:
    """Twice the minimum turn radius at the bank limit, V^2 / (g tan(phi_max))."""
    return 2.0 * sc.airspeed_mps**2 / (G_MPS2 * math.tan(limits.phi_max_rad))


def _progress(total_s: float, quiet: bool):
    if quiet or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=round(total_s), unit="sim s", leave=True, mininterval=0.5)


class _Metrics:
    """Series and counters shared by the three runners."""

    def __init__(self, sc: SwarmScenario, n: int) -> None:
        self.sc = sc
        self.rec = SeriesRecorder(n)
        self.src = sc.source

    def log(self, t_s, pos, vel, R, airspeed, out_like: dict) -> None:
        d = np.linalg.norm(pos - self.src, axis=-1)
        c = out_like["centroid_ned_m"]
        self.rec.append(
            t_s=t_s,
            pos_ned_m=pos,
            vel_ned_mps=vel,
            R_ned_frd=R,
            airspeed_mps=airspeed,
            dist_source_m=d,
            dist_centroid_m=float(np.linalg.norm(c - self.src)),
            **out_like,
        )


def _row_from_output(out) -> dict:
    return dict(
        delta_rad=out.delta_rad,
        mu_rad=out.mu_rad,
        sigma=out.sigma,
        rate_sp_frd_rps=out.rate_frd_rps,
        thrust_sp=out.thrust,
        bank_cmd_rad=out.bank_cmd_rad,
        live=out.live,
        commanded=out.commanded,
        centroid_ned_m=out.centroid_ned_m,
        m_d_ned=out.m_d_ned,
        # lambda_min(P) of the live estimate; NaN while fewer than four aircraft are in it (the
        # first reports of a run), where a deployment cannot span 3D by definition
        lambda_min_P_m2=out.lambda_min_m2 if out.n_estimate >= MIN_AIRCRAFT else float("nan"),
    )


def _coordinator(sc: SwarmScenario, limits: fw.FixedWingLimits) -> Coordinator:
    return Coordinator(
        CoordinatorConfig(
            n_aircraft=sc.n,
            airspeed_cmd_mps=sc.airspeed_mps,
            field_mode=sc.field,
            field=sc.gaussian_field(),
            limits=limits,
            mu_star_rad=sc.mu_star_rad,
            # a state goes stale 0.5 s after its telemetry (bridge/link.py): a silent aircraft
            # leaves the estimate 2 s after it was last heard
            timeout_s=COORDINATOR_TIMEOUT_S,
            min_height_m=sc.min_height_m,
            # PX4 OFFBOARD takes the body rates only: no ArduPilot attitude form to compute
            attitude_form=sc.autopilot != "px4",
        )
    )


# ----------------------------------------------------------------------------------- lockstep


def run_lockstep(cfg: RunConfig) -> dict:
    """Fly the scenario in one process on one simulated clock; returns the summary."""
    sc = cfg.scenario
    limits = limits_for(sc)
    origin = sc.geodetic_origin
    field = sc.gaussian_field()
    starts = sc.start_positions_ned_m()
    heading = math.radians(sc.heading_deg)

    plan = sc.fault_plan()
    clock = _SimClock()
    key = sc.signing_key()
    sign_t0 = signing_timestamp(LOCKSTEP_START_UNIX_S)
    stacks: list[FlightStack] = []
    endpoints: list[VehicleEndpoint] = []
    vehicle_ends = []
    links: list[VehicleLink] = []
    tlogs: list[TlogWriter] = []
    for i in range(sc.n):
        ac = Aircraft(
            sc.airframe, origin, starts[i], heading, sc.airspeed_mps, physics_hz=sc.physics_hz
        )
        if any(sc.wind_ned_mps):
            ac.set_wind_ned_mps(sc.wind_ned_mps)
        if sc.turbulence != "none":
            ac.set_turbulence(sc.turbulence)
        stack = FlightStack(ac, sc.autopilot, control_hz=sc.control_hz)
        ep = VehicleEndpoint(
            stack, i + 1, field=field, home=origin, rates_hz=LOCKSTEP_RATES_HZ,
            signing_key=key, signing_timestamp=sign_t0,
        )  # fmt: skip
        a, b = memory_pair()
        if plan.any_link_fault:
            b = FaultyTransport(b, plan, i + 1, np.random.default_rng([sc.seed, i + 1]), clock)
        tl = TlogWriter(cfg.out_dir / f"{i + 1}.tlog")
        link = VehicleLink(
            b, f"vehicle {i + 1}", stream=_bridge_stream(key, sign_t0), expected_sysid=i + 1,
            on_message=tl.write, timing=LinkTiming(),
        )  # fmt: skip
        stacks.append(stack)
        endpoints.append(ep)
        vehicle_ends.append(a)
        links.append(link)
        tlogs.append(tl)

    coord = _coordinator(sc, limits)
    bridge = SwarmBridge(
        links, coord, origin=origin, timing=BridgeTiming(setpoint_hz=sc.setpoint_hz)
    )
    metrics = _Metrics(sc, sc.n)
    dec_ctrl = sc.physics_hz // sc.control_hz
    dec_sp = sc.physics_hz // sc.setpoint_hz
    n_steps = int(round(sc.t_end_s * sc.physics_hz))
    dt = 1.0 / sc.physics_hz
    alive = [True] * sc.n
    crashed: list[int] = []
    killed: list[int] = []
    kill_at = {i: plan.kill_time(i + 1) for i in range(sc.n)}
    events: list[dict] = []

    def step_all(k: int) -> object:
        """Physics step k of every live vehicle; the endpoints at the control rate; the bridge
        (and what it sent, delivered) at the setpoint rate. Returns the bridge's tick or None."""
        t = k * dt
        clock.t_s = t
        for i, stack in enumerate(stacks):
            if not alive[i]:
                continue
            if kill_at[i] is not None and t >= kill_at[i]:
                alive[i] = False
                killed.append(i + 1)
                vehicle_ends[i].close()
                events.append(dict(t_s=t, sysid=i + 1, event="killed"))
                continue
            try:
                stack.step()
            except CrashError as exc:
                alive[i] = False
                crashed.append(i + 1)
                vehicle_ends[i].close()
                log.warning("aircraft %d %s", i + 1, exc)
        if k % dec_ctrl == 0:
            for i, ep in enumerate(endpoints):
                if alive[i]:
                    for data in ep.poll(t):
                        vehicle_ends[i].send(data)
        if k % dec_sp != 0:
            return None
        tick = bridge.step(t)
        for i, ep in enumerate(endpoints):
            if alive[i]:
                for data in vehicle_ends[i].recv():
                    ep.receive(data, t)
        return tick

    bar = _progress(sc.t_end_s, cfg.quiet)
    bridge.engage(0.0)
    wall0 = time.perf_counter()
    last_bar_s = 0
    for k in range(1, n_steps + 1):
        tick = step_all(k)
        if tick is not None:
            _note_events(events, tick)
            if bridge.ticks % LOG_EVERY_TICKS == 0:
                _log_tick(metrics, tick)
        t = k * dt
        if bar is not None and int(t) > last_bar_s:
            last_bar_s = int(t)
            bar.update(1)
            if metrics.rec.rows["dist_centroid_m"]:
                bar.set_postfix(
                    centroid_m=f"{metrics.rec.rows['dist_centroid_m'][-1]:.0f}",
                    rtf=f"{t / (time.perf_counter() - wall0):.1f}",
                )
    loop_wall = time.perf_counter() - wall0
    # failsafes of the flight itself: a setpoint stream ends with the release, and a vehicle whose
    # mode command is still in flight may time out into HOLD, which is where it is being sent
    failsafes = {str(i + 1): s.status().failsafes for i, s in enumerate(stacks)}
    if bar is not None:
        bar.close()
    # Hand every aircraft back (and confirm), as the bridge does at the end of a real flight.
    bridge.release(n_steps * dt)
    k = n_steps
    while not bridge.releasing_done() and k < n_steps + 10 * sc.physics_hz:
        k += 1
        step_all(k)
    for tl in tlogs:
        tl.close()
    released = [
        lk.sysid for lk in links if lk.engage_state.value == "released" and lk.sysid is not None
    ]
    extra = dict(
        aircraft=[i + 1 for i in range(sc.n)],
        crashed=sorted(crashed),
        lost=sorted(set(crashed) | set(killed)),
        failsafes=sum(failsafes.values()),
        faults=_faults_summary(plan, links, events, sc),
        failsafes_by_sysid=failsafes,
        released=released,
        steps=n_steps,
        realtime_factor=sc.t_end_s / loop_wall if loop_wall > 0 else None,
        wall_s=loop_wall,
        setpoints_sent={str(lk.sysid): lk.counters.setpoints_sent for lk in links},
        setpoints_accepted={
            str(i + 1): s.status().setpoints_accepted for i, s in enumerate(stacks)
        },
    )
    return _finish(cfg, metrics, coord, limits, extra)


def _bridge_stream(key: bytes | None, sign_t0: int) -> MavlinkStream:
    stream = MavlinkStream(BRIDGE_SYSID, BRIDGE_COMPID)
    if key is not None:
        stream.enable_signing(key, sign_t0)
    return stream


class _SimClock:
    """The simulated time, read by fault injection."""

    def __init__(self) -> None:
        self.t_s = 0.0

    def __call__(self) -> float:
        return self.t_s


def _note_events(events: list[dict], tick) -> None:
    out = tick.output
    for i in out.left:
        events.append(dict(t_s=tick.t_s, sysid=int(i) + 1, event="dropped"))
    for i in out.joined:
        events.append(dict(t_s=tick.t_s, sysid=int(i) + 1, event="joined"))
    if out.hold_course and (not events or events[-1].get("event") != "hold_course"):
        events.append(dict(t_s=tick.t_s, sysid=None, event="hold_course", why=out.status.value))


def _faults_summary(plan: FaultPlan, links: list[VehicleLink], events: list[dict], sc) -> dict:
    per = {}
    for lk in links:
        tr = lk.transport
        c = getattr(tr, "counters", None)
        per[str(lk.sysid)] = dict(
            dropped_to_vehicle=getattr(c, "dropped_out", 0) + getattr(c, "outage_out", 0),
            dropped_from_vehicle=getattr(c, "dropped_in", 0) + getattr(c, "outage_in", 0),
            setpoints_lost=getattr(c, "setpoints_lost", 0),
            mode_changes=[dict(t_s=t, mode=m) for t, m in lk.counters.mode_changes],
            bridge_saw_failsafes=lk.counters.failsafes,
        )
    return dict(
        injected=dict(plan.to_dict(), wind_ned_mps=list(sc.wind_ned_mps), turbulence=sc.turbulence),
        events=events,
        links=per,
        setpoints_lost=sum(v["setpoints_lost"] for v in per.values()),
    )


def _log_tick(metrics: _Metrics, tick) -> None:
    n = len(tick.states)
    pos = np.full((n, 3), np.nan)
    vel = np.full((n, 3), np.nan)
    R = np.full((n, 3, 3), np.nan)
    V = np.full(n, np.nan)
    for i, st in enumerate(tick.states):
        if st is not None:
            pos[i], vel[i], R[i], V[i] = st.pos_ned_m, st.vel_ned_mps, st.R_ned_frd, st.airspeed_mps
    metrics.log(tick.t_s, pos, vel, R, V, _row_from_output(tick.output))


# ----------------------------------------------------------------------------------- unicycle


def simulate_unicycles(sc: SwarmScenario, limits: fw.FixedWingLimits, record=None) -> dict:
    """The paper's ideal 3D unicycles on the scenario (p_dot = s x_B, R_dot = R hat(omega)).

    Same start positions and heading, same speed, same field and the same k_w as the fixed-wing
    swarm; R_d is wings level along m_d, the known feed-forward zero. Explicit Lie-Euler at
    UNICYCLE_DT_S (the paper's scheme). Returns the series as arrays.
    """
    field = sc.gaussian_field()
    p = sc.start_positions_ned_m()
    n = sc.n
    R = np.broadcast_to(so3.matrix_from_euler(0.0, 0.0, math.radians(sc.heading_deg)), (n, 3, 3))
    R = R.copy()
    k_w = attitude.gain_k1(limits.turn_rate_max_rps(sc.airspeed_mps), sc.mu_star_rad)
    steps = int(round(sc.t_end_s / UNICYCLE_DT_S))
    every = max(1, int(round(1.0 / (UNICYCLE_DT_S * 8.0))))  # log at 8 Hz, as the jsbsim run
    rec = SeriesRecorder(n) if record is None else record
    src = sc.source
    live = np.ones(n, dtype=bool)
    for k in range(steps + 1):
        t = k * UNICYCLE_DT_S
        sigma = field(p)
        m_d = source_seeking.ascent_direction(p, sigma)
        R_d = pf.wings_level_frame(np.broadcast_to(m_d, (n, 3)), R)
        omega = attitude.omega_control(R, R_d, k_w)
        if k % every == 0:
            mu, delta = attitude.alignment_errors(R, R_d)
            x = source_seeking.deployment(p)
            c = source_seeking.centroid(p)
            rec.append(
                t_s=t, pos_ned_m=p, vel_ned_mps=sc.airspeed_mps * R[:, :, 0], R_ned_frd=R,
                airspeed_mps=np.full(n, sc.airspeed_mps), delta_rad=delta, mu_rad=mu,
                dist_source_m=np.linalg.norm(p - src, axis=-1), sigma=sigma,
                rate_sp_frd_rps=omega, thrust_sp=np.full(n, np.nan), bank_cmd_rad=np.zeros(n),
                live=live, commanded=live, centroid_ned_m=c, m_d_ned=m_d,
                lambda_min_P_m2=float(source_seeking.lambda_min(source_seeking.covariance(x))),
                dist_centroid_m=float(np.linalg.norm(c - src)),
            )  # fmt: skip
        if k == steps:
            break
        R = R @ so3.exp(UNICYCLE_DT_S * omega)
        p = p + UNICYCLE_DT_S * sc.airspeed_mps * R[:, :, 0]
    return rec.arrays()


def run_unicycle(cfg: RunConfig) -> dict:
    sc = cfg.scenario
    limits = limits_for(sc)
    metrics = _Metrics(sc, sc.n)
    wall0 = time.perf_counter()
    simulate_unicycles(sc, limits, metrics.rec)
    wall = time.perf_counter() - wall0
    x0 = source_seeking.deployment(sc.start_positions_ned_m())
    k2, D0, lam0 = attitude.gain_k2(sc.airspeed_mps, x0)
    extra = dict(
        aircraft=list(range(1, sc.n + 1)), crashed=[], lost=[], failsafes=0, released=[],
        steps=int(round(sc.t_end_s / UNICYCLE_DT_S)), realtime_factor=sc.t_end_s / wall,
        wall_s=wall, k2_override=(k2, D0, lam0),
    )  # fmt: skip
    return _finish(cfg, metrics, None, limits, extra)


# ---------------------------------------------------------------------------------- real time


def _vehicle_command(sc: SwarmScenario, i: int, start_ned: np.ndarray) -> list[str]:
    o = sc.origin
    return [
        sys.executable, "-m", "sitl.vehicle",
        "--instance", str(i),
        "--connect", f"udpout:127.0.0.1:{sc.base_port + i}",
        "--origin", f"{o[0]},{o[1]},{o[2]}",
        "--north-m", f"{start_ned[0]:.3f}",
        "--east-m", f"{start_ned[1]:.3f}",
        "--alt-m", f"{-start_ned[2]:.3f}",
        "--heading-deg", f"{sc.heading_deg}",
        "--airspeed-mps", f"{sc.airspeed_mps}",
        "--speedup", f"{sc.speedup}",
        "--autopilot", sc.autopilot,
        "--field", sc.gaussian_field().spec(),
        "--seed", str(sc.seed * 1000 + i),
        "--wind-ned-mps", ",".join(f"{w:g}" for w in sc.wind_ned_mps),
        "--turbulence", sc.turbulence,
    ] + (["--signing-key", sc.signing_key_file] if sc.signing_key_file else [])  # fmt: skip


def _lower_priority() -> None:
    os.nice(VEHICLE_NICENESS)


def _stop_vehicles(procs: list[subprocess.Popen]) -> dict[int, dict]:
    """SIGTERM every vehicle still running, wait, and read the stats line each prints at a clean
    stop (sitl.vehicle): {sysid: stats}."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    stats: dict[int, dict] = {}
    for p in procs:
        try:
            out, _ = p.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            out, _ = p.communicate()
        for line in (out or "").splitlines():
            if line.startswith("stats "):
                try:
                    d = json.loads(line[6:])
                    stats[int(d["sysid"])] = d
                except (ValueError, KeyError):
                    pass
    return stats


def run_realtime(cfg: RunConfig) -> dict:
    """One sitl.vehicle process per aircraft over UDP, the bridge here, paced to the wall clock."""
    sc = cfg.scenario
    limits = limits_for(sc)
    origin = sc.geodetic_origin
    starts = sc.start_positions_ned_m()
    links: list[VehicleLink] = []
    tlogs: list[TlogWriter] = []
    procs: list[subprocess.Popen] = []
    errlogs: list = []
    epoch_us = int(time.time() * 1e6)
    plan = sc.fault_plan()
    key = sc.signing_key()
    clock = _SimClock()
    events: list[dict] = []
    killed: list[int] = []
    try:
        for i in range(sc.n):
            tr = open_transport(f"udpin:127.0.0.1:{sc.base_port + i}")
            if plan.any_link_fault:
                tr = FaultyTransport(
                    tr, plan, i + 1, np.random.default_rng([sc.seed, i + 1]), clock
                )
            tl = TlogWriter(cfg.out_dir / f"{i + 1}.tlog", epoch_us=epoch_us)
            stream = _bridge_stream(key, signing_timestamp(time.time()))
            links.append(VehicleLink(tr, f"udpin:127.0.0.1:{sc.base_port + i}", stream=stream,
                                     expected_sysid=i + 1, on_message=tl.write))  # fmt: skip
            tlogs.append(tl)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        for i in range(sc.n):
            # each vehicle's warnings go to DIR/vehicle-<sysid>.log (a pipe nobody reads during
            # the run could fill and stall it)
            errlog = open(cfg.out_dir / f"vehicle-{i + 1}.log", "w")  # noqa: SIM115
            errlogs.append(errlog)
            procs.append(
                subprocess.Popen(
                    _vehicle_command(sc, i, starts[i]),
                    stdout=subprocess.PIPE,
                    stderr=errlog,
                    text=True,
                    env=env,
                    # below the bridge's priority: on a machine shared by dozens of vehicles the
                    # one bridge must not get only 1 / (N + 1) of the CPU
                    preexec_fn=_lower_priority,
                )  # fmt: skip
            )
        for i, p in enumerate(procs):  # each prints one line when ready
            line = p.stdout.readline()
            if not line:
                p.wait(timeout=10)
                err = (cfg.out_dir / f"vehicle-{i + 1}.log").read_text().strip()
                raise RunError(f"vehicle {i + 1} did not start: {err or 'no output'}")
        coord = _coordinator(sc, limits)
        # the vehicles are ours: slow the streams the bridge does not read, as in lockstep
        timing = BridgeTiming(setpoint_hz=sc.setpoint_hz, extra_rates_hz=LOCKSTEP_RATES_HZ)
        bridge = SwarmBridge(links, coord, origin=origin, timing=timing)
        metrics = _Metrics(sc, sc.n)
        for lk in links:  # what queued while the others started is old: drop it, do not parse it
            lk.transport.recv()
        wall0 = time.monotonic()

        def now() -> float:
            return (time.monotonic() - wall0) * sc.speedup

        bar = _progress(sc.t_end_s, cfg.quiet)
        bridge.engage(0.0)
        last_bar = 0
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
                _note_events(events, tick)
                if bridge.ticks % LOG_EVERY_TICKS == 0:
                    _log_tick(metrics, tick)
            if bar is not None and int(t) > last_bar:
                bar.update(int(t) - last_bar)
                last_bar = int(t)
            # sleep to the bridge's next setpoint tick (waking in between would only poll every
            # link for nothing; waking on a clock of our own would drift against its schedule)
            sleep = (bridge.next_setpoint_t_s - now()) / sc.speedup
            if sleep > 0:
                time.sleep(min(sleep, 0.05))
        loop_wall = time.monotonic() - wall0
        if bar is not None:
            bar.close()
        bridge.release(now())
        t_stop = time.monotonic() + 8.0
        while not bridge.releasing_done() and time.monotonic() < t_stop:
            bridge.step(now())
            time.sleep(0.01)
        released = [lk.sysid for lk in links if lk.engage_state.value == "released"]
        failsafes = {str(lk.sysid): lk.counters.failsafes for lk in links}
        # lost: killed on purpose, or a vehicle process that ended by itself before the end
        lost = sorted(set(killed) | {i + 1 for i, p in enumerate(procs) if p.poll() is not None})
        vstats = _stop_vehicles(procs)
        link_stats = {}
        for i, lk in enumerate(links):
            c = lk.counters
            streamed = (
                (c.last_setpoint_t_s - c.first_setpoint_t_s) / sc.speedup
                if c.first_setpoint_t_s is not None and c.last_setpoint_t_s is not None
                else 0.0
            )
            got = vstats.get(i + 1, {}).get("setpoints_received")
            link_stats[str(i + 1)] = dict(
                heartbeats_received=c.heartbeats_received,
                max_heartbeat_gap_wall_s=c.max_heartbeat_gap_s / sc.speedup,
                max_setpoint_gap_wall_s=c.max_setpoint_gap_s / sc.speedup,
                setpoints_sent=c.setpoints_sent,
                setpoints_received_by_vehicle=got,
                received_rate_hz=None if got is None or streamed <= 0 else got / streamed,
                vehicle=vstats.get(i + 1),
            )
        extra = dict(
            aircraft=[i + 1 for i in range(sc.n)], crashed=[], lost=lost,
            faults=_faults_summary(plan, links, events, sc),
            failsafes=sum(failsafes.values()), failsafes_by_sysid=failsafes, released=released,
            steps=bridge.ticks, realtime_factor=sc.t_end_s / loop_wall, wall_s=loop_wall,
            setpoints_sent={str(lk.sysid): lk.counters.setpoints_sent for lk in links},
            links=link_stats, setpoint_hz=sc.setpoint_hz,
        )  # fmt: skip
        return _finish(cfg, metrics, coord, limits, extra)
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            if p.stdout:
                p.stdout.close()
        for f in errlogs:
            f.close()
        for lk in links:
            lk.transport.close()
        for tl in tlogs:
            tl.close()


# ----------------------------------------------------------------------------------- summary


def _finish(cfg: RunConfig, metrics: _Metrics, coord, limits, extra: dict) -> dict:
    sc = cfg.scenario
    s = metrics.rec.arrays()
    t = s["t_s"]
    reach = reach_radius_m(sc, limits)
    t_reach = first_time_within(t, s["dist_centroid_m"], reach)
    last60 = t >= (t[-1] - 60.0) if len(t) else np.zeros(0, bool)
    k_w = attitude.gain_k1(limits.turn_rate_max_rps(sc.airspeed_mps), sc.mu_star_rad)
    k2 = D0 = lam0 = None
    if "k2_override" in extra:
        k2, D0, lam0 = extra.pop("k2_override")
    elif coord is not None and coord._k2 == coord._k2:  # noqa: SLF001 - reported numbers
        k2, D0, lam0 = coord._k2, coord._D0, coord._lam0  # noqa: SLF001
    lam = s["lambda_min_P_m2"]
    summary = dict(
        n=sc.n,
        model=sc.model,
        mode="realtime" if sc.realtime else ("lockstep" if sc.model == "jsbsim" else "ideal"),
        seed=sc.seed,
        airframe=sc.airframe,
        autopilot=sc.autopilot,
        airspeed_mps=sc.airspeed_mps,
        k_w=k_w,
        k1=k_w,
        k2=k2,
        D0_m=D0,
        lambda_min_P0_m2=lam0,
        t_end_s=sc.t_end_s,
        source_ned_m=list(sc.source_ned_m),
        reach_radius_m=reach,
        t_reach_s=t_reach,
        dist_centroid_start_m=_first_finite(s["dist_centroid_m"]),
        dist_centroid_final_m=float(s["dist_centroid_m"][-1]) if len(t) else None,
        dist_centroid_mean_last60_m=float(np.nanmean(s["dist_centroid_m"][last60]))
        if np.any(last60)
        else None,
        lambda_min_P_min_m2=float(np.nanmin(lam)) if np.any(np.isfinite(lam)) else None,
        delta_star_rad=sc.mu_star_rad,
        delta_within_fraction=delta_within_fraction(
            t, s["delta_rad"], s["live"], sc.mu_star_rad, t_reach
        ),
    )
    summary.update(extra)
    if sc.model == "jsbsim" and cfg.baseline:
        base = simulate_unicycles(sc, limits)
        summary["t_reach_unicycle_s"] = first_time_within(
            base["t_s"], base["dist_centroid_m"], reach
        )
    summary["scenario"] = sc.to_dict()
    np.savez_compressed(cfg.out_dir / "series.npz", **s)
    with open(cfg.out_dir / "summary.json", "w", encoding="utf-8") as f:
        json.dump(_jsonable(summary), f, indent=2, sort_keys=True)
    if cfg.plot and len(t) > 1:
        title = f"{sc.n} x {sc.airframe}, {sc.model}"
        field = sc.gaussian_field()
        plot_run(s, sc.source, field, sc.mu_star_rad, reach, cfg.out_dir / "swarm.png", title)
    return summary


def _first_finite(x: np.ndarray) -> float | None:
    ok = np.flatnonzero(np.isfinite(x))
    return float(x[ok[0]]) if ok.size else None


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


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
        return run_unicycle(cfg)
    if sc.realtime:
        return run_realtime(cfg)
    return run_lockstep(cfg)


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


def _print_summary(s: dict, out: Path) -> None:
    def f(v, unit="", fmt="{:.1f}"):
        return "never" if v is None else fmt.format(v) + unit

    print(
        f"{s['n']} x {s['airframe']} ({s['model']}, {s['mode']}): centroid "
        f"{f(s['dist_centroid_start_m'], ' m', '{:.0f}')} -> "
        f"{f(s['dist_centroid_final_m'], ' m', '{:.0f}')} from the source; "
        f"reached {f(s['reach_radius_m'], ' m', '{:.0f}')} at t = {f(s['t_reach_s'], ' s')}"
        + (
            f" (unicycles: {f(s.get('t_reach_unicycle_s'), ' s')})"
            if "t_reach_unicycle_s" in s
            else ""
        )
    )
    print(
        f"mean distance over the last 60 s {f(s['dist_centroid_mean_last60_m'], ' m', '{:.0f}')}; "
        f"lambda_min(P) >= {f(s['lambda_min_P_min_m2'], ' m^2', '{:.0f}')}; delta within "
        f"delta* {f(s['delta_within_fraction'], '', '{:.1%}')}; crashed {s['crashed']}, "
        f"lost {s['lost']}, failsafes {s['failsafes']}; "
        f"{f(s['realtime_factor'], 'x real time')} ({s['wall_s']:.1f} s wall)"
    )
    print(f"outputs in {out}/")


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
        _print_summary(summary, cfg.out_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
