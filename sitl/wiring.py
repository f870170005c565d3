"""What every swarm runner builds the same way: the run's configuration, the conversion limits
and the coordinator of a scenario, the bridge side of a link, and the series and events a run
records. The runners (sitl/lockstep.py, sitl/realtime.py, sitl/baseline.py) fly; this module and
sitl/summary.py are what they share.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bridge.dialects import dialect_for
from bridge.link import BRIDGE_COMPID, BRIDGE_SYSID, VehicleLink
from bridge.mavlink import MavlinkStream
from controllers import consensus, guidance
from controllers import fixed_wing as fw
from controllers.airframes import load_airframe
from controllers.coordinator import Coordinator
from controllers.coordinator_output import SwarmStatus
from controllers.types import G_MPS2
from sitl import memory
from sitl.faults import FaultPlan
from sitl.outputs import (
    CONSENSUS_SERIES_KEYS,
    FLOWN_SERIES_KEYS,
    NODE_SERIES_KEYS,
    SeriesRecorder,
    closest_pairs,
)
from sitl.scenario import MIN_AIRCRAFT, SwarmScenario

LOG_EVERY_TICKS = 3
"""The series keeps every third setpoint tick (8 Hz at the default 24 Hz)."""
COORDINATOR_TIMEOUT_S = 1.5


class RunError(RuntimeError):
    """A run that cannot start (output not writable, a vehicle that will not come up)."""


class Interrupted(BaseException):
    """A signal that ends a run early (SIGTERM; SIGINT arrives as KeyboardInterrupt): the runner
    stops flying, and the outputs of what was flown are still written."""

    def __init__(self, signame: str) -> None:
        super().__init__(signame)
        self.signame = signame


class FlightError(Exception):
    """A flight that cannot go on, for a reason the message says (no traceback): the field gives
    the swarm no ascending direction. The runner stops there, and the run is written as failed
    (`complete` false, exit status 1)."""


NO_ASCENT_LIMIT_S = 5.0
"""A swarm with no ascending direction (L_sigma zero: the readings equal or all zero) for this
long fails its flight: it holds its course toward nothing (the same 5 s as a flat deployment's,
sitl.summary.degenerate_deployment)."""


def no_ascent_reason(held_s: float | None = None) -> str:
    """Why a flight whose L_sigma vanished (for held_s, when the swarm held its course) failed."""
    return (
        "no ascending direction"
        + ("" if held_s is None else f" for {held_s:g} s")
        + ": L_sigma vanished (every aircraft read the same value of the field, or zero: the "
        "source is too far, or the field too flat, for the readings to differ across the swarm)"
    )


def stop_reason(exc: BaseException, t_s: float) -> tuple[str, str]:
    """(what stopped the run, the summary's incomplete_reason) for an exception that ended a
    flight: 'SIGINT', 'SIGTERM' or 'error'."""
    if isinstance(exc, FlightError):
        return "error", f"failed at t = {t_s:.2f} s: {exc}"
    if isinstance(exc, KeyboardInterrupt):
        return "SIGINT", f"interrupted by SIGINT at t = {t_s:.2f} s"
    if isinstance(exc, Interrupted):
        return exc.signame, f"interrupted by {exc.signame} at t = {t_s:.2f} s"
    return "error", f"error at t = {t_s:.2f} s: {type(exc).__name__}: {exc}"


@dataclass(frozen=True)
class RunConfig:
    scenario: SwarmScenario
    out_dir: Path
    quiet: bool = False
    plot: bool = True
    baseline: bool = True  # jsbsim runs also fly the unicycle baseline for t_reach comparison
    overwrite: bool = False  # an existing non-empty out_dir is refused unless this is set
    plot_format: str = "png"  # the figure set as swarm.png, swarm.pdf or swarm.svg


@dataclass
class Flight:
    """What a runner flew: the series (SeriesRecorder.arrays()), Prop. 3's (k2, D0_m,
    lambda_min_P0_m2) when known, and the summary keys that only the runner knows.

    `stopped_by` is None for a flight flown to t_end_s, else 'SIGINT', 'SIGTERM' or 'error' with
    `reason` saying when and why (and `traceback` for an error); `t_flown_s` is how far it got.
    `write_errors` names the telemetry logs that could not be written.
    """

    series: dict[str, np.ndarray]
    k2_report: tuple[float, float, float] | None
    extra: dict = field(default_factory=dict)
    t_flown_s: float = 0.0
    stopped_by: str | None = None
    reason: str | None = None
    traceback: str | None = None
    write_errors: list[str] = field(default_factory=list)


VEHICLE_PROCESS_BYTES = 70e6
"""Resident memory of one `python -m sitl.vehicle` process (measured: 63 MB for the c172x)."""
LOCKSTEP_AIRCRAFT_BYTES = 2e6
"""Memory of one lockstep aircraft (JSBSim instance, flight stack, endpoint; measured 0.7 MB)."""
SERIES_ROW_BYTES_PER_AIRCRAFT = 400
"""The series' memory per aircraft per logged row (216 bytes of values, with array overheads)."""
SERIES_HZ = 8.0


def memory_estimate_bytes(sc: SwarmScenario) -> float:
    """What a run of the scenario needs in memory, roughly: its aircraft and its series."""
    per = VEHICLE_PROCESS_BYTES if sc.realtime else LOCKSTEP_AIRCRAFT_BYTES
    aircraft = 0.0 if sc.model == "unicycle" else sc.n * per
    return aircraft + sc.t_end_s * SERIES_HZ * sc.n * SERIES_ROW_BYTES_PER_AIRCRAFT


def check_memory(sc: SwarmScenario, available: float | None = None) -> None:
    """RunError before anything starts when the run cannot fit in the free memory."""
    why = memory.too_large(memory_estimate_bytes(sc), available)
    if why is not None:
        what = f"{sc.n} vehicle processes" if sc.realtime else f"{sc.n} aircraft"
        raise RunError(
            f"{what} for {sc.t_end_s:g} s need {why}: fewer aircraft (--n) or a shorter run "
            "(--t-end-s)"
        )


def alpha_summary(reports: list[tuple[float, float]]) -> dict:
    """The summary's angle-of-attack keys from each vehicle's FlightStack.alpha_report: the
    largest alpha any aircraft flew (deg) and the mean share of time above the alpha limit."""
    peaks = [a for a, _ in reports if math.isfinite(a)]
    shares = [f for _, f in reports if math.isfinite(f)]
    return dict(
        alpha_max_deg=math.degrees(max(peaks)) if peaks else None,
        alpha_above_limit_fraction=float(np.mean(shares)) if shares else None,
    )


def limits_for(sc: SwarmScenario) -> fw.FixedWingLimits:
    """The conversion's limits: the airframe's (aircraft.guidance), with its stall envelope.

    The conversion's own alpha limit stays off: the bridge has no angle-of-attack measurement,
    and its estimate from ground velocity and the mean wind reads a downdraft as alpha (measured
    in 8 m/s of wind and moderate turbulence: 20 deg estimated where JSBSim flew 15 deg at most),
    so its pitch-down drove the aircraft into dives. The stall envelope on the measured airspeed
    (n <= n_max (V_a / n_ref)^2) and the underspeed protection keep alpha down instead.
    """
    return guidance.conversion_limits(load_airframe(sc.airframe))


def reach_radius_m(sc: SwarmScenario, limits: fw.FixedWingLimits) -> float:
    """Twice the minimum turn radius at the bank limit, V^2 / (g tan(phi_max))."""
    return 2.0 * sc.airspeed_mps**2 / (G_MPS2 * math.tan(limits.phi_max_rad))


class DiskMesh:
    """The in-process mesh of estimator "consensus" (controllers.consensus.Mesh): aircraft within
    range_m of each other hear each other, and each link {i, j} is lost for a tick with
    probability drop_rate, drawn from `rng` (one draw per pair and tick, so a run is
    deterministic for its seed). The states then cross in this process; a mesh of companion
    computers would carry them as MAVLink between per-aircraft bridges (DESIGN.md section 9)."""

    def __init__(self, range_m: float, drop_rate: float, rng: np.random.Generator) -> None:
        self.range_m = float(range_m)
        self.drop_rate = float(drop_rate)
        self.rng = rng

    def graph(self, t_s: float, pos_ned_m: np.ndarray, nodes: np.ndarray) -> np.ndarray:
        n = len(nodes)
        drop = consensus.drop_mask(self.rng, n, self.drop_rate) if self.drop_rate > 0 else None
        return consensus.comm_graph(pos_ned_m, nodes, self.range_m, drop)


MESH_SEED_STREAM = 7_000_001
"""The mesh's random stream is numpy's default_rng([seed, this]): apart from the link faults'."""


def mesh_for(sc: SwarmScenario) -> DiskMesh | None:
    """The scenario's mesh for estimator "consensus" (None for "central")."""
    if sc.estimator != "consensus":
        return None
    rng = np.random.default_rng([sc.seed, MESH_SEED_STREAM])
    return DiskMesh(sc.comm_range_m, sc.mesh_drop_rate, rng)


def coordinator_config_for(sc: SwarmScenario, limits: fw.FixedWingLimits):
    """The swarm coordinator's config of a scenario (`coordinator_for`'s)."""
    return guidance.coordinator_config(
        load_airframe(sc.airframe),
        airspeed_cmd_mps=sc.airspeed_mps,
        limits=limits,
        n_aircraft=sc.n,
        field_mode=sc.field,
        field=sc.gaussian_field(),
        mu_star_rad=sc.mu_star_rad,
        # a state goes stale 0.5 s after its telemetry (bridge/link.py): a silent aircraft
        # leaves the estimate 2 s after it was last heard
        timeout_s=COORDINATOR_TIMEOUT_S,
        min_height_m=sc.min_height_m,
        # an autopilot that takes body rates only needs no attitude form of the setpoint
        attitude_form=dialect_for(sc.autopilot).uses_attitude_setpoint,
        estimator=sc.estimator,
        ascent=sc.ascent,
        desired_roll=sc.desired_roll,
        consensus_rounds=sc.consensus_rounds,
        separation_m=sc.separation_m,
        dispersion_floor_m2=sc.dispersion_floor_m2,
        cohesion_radius_m=sc.cohesion_radius_flown_m,
    )


def coordinator_for(sc: SwarmScenario, limits: fw.FixedWingLimits) -> Coordinator:
    """The swarm coordinator of a scenario: the airframe's limits, throttle model and energy
    settings (aircraft.guidance), the scenario's field, height floor, separation minimum and
    dispersion floor, and with estimator "consensus" its mesh. (With bridges "per-aircraft" each
    node builds its own from `coordinator_config_for`: sitl/lockstep_nodes.py.)"""
    return Coordinator(coordinator_config_for(sc, limits), mesh=mesh_for(sc))


def bridge_stream(key: bytes | None, sign_t0: int) -> MavlinkStream:
    """The bridge's MAVLink stream on one link, signing from `sign_t0` when there is a key."""
    stream = MavlinkStream(BRIDGE_SYSID, BRIDGE_COMPID)
    if key is not None:
        stream.enable_signing(key, sign_t0)
    return stream


def progress(total_s: float, quiet: bool):
    """A progress bar in simulated seconds on a terminal, None otherwise. While it is open, what
    the run logs goes through it (tqdm.write) on a line of its own, and the bar is drawn again
    below, instead of breaking into its line; `close()` ends both."""
    if quiet or not sys.stderr.isatty():
        return None
    from tqdm import tqdm
    from tqdm.contrib.logging import logging_redirect_tqdm

    redirect = logging_redirect_tqdm()
    redirect.__enter__()
    try:
        bar = tqdm(total=round(total_s), unit="sim s", leave=True, mininterval=0.5)
    except BaseException:
        redirect.__exit__(None, None, None)
        raise
    return ProgressBar(bar, redirect)


class ProgressBar:
    """A tqdm bar and the logging redirected through it (`progress`)."""

    def __init__(self, bar, redirect) -> None:
        self._bar, self._redirect = bar, redirect
        self._open = True

    def update(self, n: int) -> None:
        self._bar.update(n)

    def set_postfix(self, **kwargs) -> None:
        self._bar.set_postfix(**kwargs)

    def close(self) -> None:
        """Close the bar and give logging its handlers back (once; later calls do nothing)."""
        if not self._open:
            return
        self._open = False
        try:
            self._bar.close()
        finally:
            self._redirect.__exit__(None, None, None)


class SimClock:
    """The simulated time, read by fault injection."""

    def __init__(self) -> None:
        self.t_s = 0.0

    def __call__(self) -> float:
        return self.t_s


class RunLog:
    """The series and events of a run, as the bridge saw it."""

    def __init__(self, sc: SwarmScenario) -> None:
        self.rec = SeriesRecorder(
            sc.n,
            {
                **FLOWN_SERIES_KEYS,
                **(CONSENSUS_SERIES_KEYS if sc.estimator == "consensus" else {}),
                **(NODE_SERIES_KEYS if sc.bridges == "per-aircraft" else {}),
            },
        )
        self.src = sc.source
        self.events: list[dict] = []
        # estimator "consensus": setpoint ticks with a communication graph, and connected ones
        self.graph_ticks = 0
        self.graph_connected_ticks = 0
        self.no_ascent_since_s: float | None = None  # the swarm has had no m_d since then

    def graph_connected_fraction(self) -> float | None:
        """The share of setpoint ticks (with aircraft in the estimate) whose communication graph
        was connected; None without a consensus estimator or before any such tick."""
        return self.graph_connected_ticks / self.graph_ticks if self.graph_ticks else None

    def log(self, t_s, pos, vel, R, airspeed, row: dict) -> None:
        d = np.linalg.norm(pos - self.src, axis=-1)
        c = row["centroid_ned_m"]
        self.rec.append(
            t_s=t_s,
            pos_ned_m=pos,
            vel_ned_mps=vel,
            R_ned_frd=R,
            airspeed_mps=airspeed,
            dist_source_m=d,
            dist_centroid_m=float(np.linalg.norm(c - self.src)),
            closest_distance_m=closest_pairs(pos, row["live"])[0],
            **row,
        )

    def last_centroid_distance_m(self) -> float | None:
        rows = self.rec.rows["dist_centroid_m"]
        return rows[-1] if rows else None

    def tick(self, tick, ticks: int) -> None:
        """Note a bridge tick's events, and log it every LOG_EVERY_TICKS-th tick."""
        self.note_events(tick)
        if ticks % LOG_EVERY_TICKS == 0:
            self.log_tick(tick)

    def note_events(self, tick) -> None:
        """Note the tick's events; FlightError when the swarm has had no ascending direction for
        NO_ASCENT_LIMIT_S."""
        events = self.events
        out = tick.output
        if out.status is SwarmStatus.NO_ASCENT_DIRECTION:
            if self.no_ascent_since_s is None:
                self.no_ascent_since_s = tick.t_s
            elif tick.t_s - self.no_ascent_since_s >= NO_ASCENT_LIMIT_S:
                raise FlightError(no_ascent_reason(NO_ASCENT_LIMIT_S))
        else:
            self.no_ascent_since_s = None
        if out.graph_connected is not None and out.n_estimate > 0:
            self.graph_ticks += 1
            self.graph_connected_ticks += bool(out.graph_connected)
        for i in out.left:
            events.append(dict(t_s=tick.t_s, sysid=int(i) + 1, event="dropped"))
        for i in out.joined:
            events.append(dict(t_s=tick.t_s, sysid=int(i) + 1, event="joined"))
        if out.hold_course and (not events or events[-1].get("event") != "hold_course"):
            events.append(dict(t_s=tick.t_s, sysid=None, event="hold_course", why=out.status.value))

    def log_tick(self, tick) -> None:
        n = len(tick.states)
        pos = np.full((n, 3), np.nan)
        vel = np.full((n, 3), np.nan)
        R = np.full((n, 3, 3), np.nan)
        V = np.full(n, np.nan)
        for i, st in enumerate(tick.states):
            if st is not None:
                pos[i], vel[i], R[i], V[i] = (
                    st.pos_ned_m,
                    st.vel_ned_mps,
                    st.R_ned_frd,
                    st.airspeed_mps,
                )
        # one bridge per aircraft: the nodes' own columns (sitl/lockstep_nodes.py's NodesTick)
        more = getattr(tick, "row", None) or {}
        self.log(tick.t_s, pos, vel, R, V, {**row_from_output(tick.output), **more})


def row_from_output(out) -> dict:
    """The series columns of one coordinator output."""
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
        m_d_flown_ned=out.m_d_each_ned,
        # lambda_min(P) of the live estimate; NaN while fewer than four aircraft are in it (the
        # first reports of a run), where a deployment cannot span 3D by definition
        lambda_min_P_m2=out.lambda_min_m2 if out.n_estimate >= MIN_AIRCRAFT else float("nan"),
        turn_side=out.turn_side,
        **(
            {}
            if out.hold_each is None
            else dict(
                m_d_estimate_ned=out.m_d_estimate_ned,
                hold_each=out.hold_each,
                m_d_spread_rad=out.m_d_spread_rad,
                graph_connected=bool(out.graph_connected),
                n_components=out.n_components,
            )
        ),
    )


def faults_summary(
    plan: FaultPlan, links: list[VehicleLink], events: list[dict], sc: SwarmScenario
) -> dict:
    """The summary's `faults` section: what was injected, the events, and per link what the
    fault injection dropped and what the bridge saw."""
    per = {}
    for lk in links:
        c = getattr(lk.transport, "counters", None)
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
