"""A swarm run's summary: the figures computed from its series, written with the series and the
figure to the run's directory, and the two lines printed at the end of `python -m sitl.swarm`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from controllers import attitude, source_seeking
from controllers import fixed_wing as fw
from controllers.airframes import airframe_names, load_airframe
from controllers.source_seeking import MIN_COMPENSATED_ROBOTS
from sitl.outputs import (
    atomic_write,
    closest_pairs,
    delta_within_fraction,
    first_time_within,
    plot_run,
)
from sitl.scenario import MIN_AIRCRAFT
from sitl.wiring import Flight, RunConfig, reach_radius_m


def summarise(cfg: RunConfig, flight: Flight, limits: fw.FixedWingLimits) -> dict:
    """The summary of a flown run."""
    sc = cfg.scenario
    s = flight.series
    t = s["t_s"]
    reach = reach_radius_m(sc, limits)
    t_reach = first_time_within(t, s["dist_centroid_m"], reach)
    last60 = t >= (t[-1] - 60.0) if len(t) else np.zeros(0, bool)
    delta_within = (
        delta_within_fraction(t, s["delta_rad"], s["live"], sc.mu_star_rad, t_reach)
        if len(t)
        else None
    )
    # the same over the whole run: after the reach the swarm orbits the source, m_d turns fast
    # and delta grows (it is no longer an approach), which this fraction shows
    delta_within_run = (
        delta_within_fraction(t, s["delta_rad"], s["live"], sc.mu_star_rad, None)
        if len(t)
        else None
    )
    k_w = attitude.gain_k1(limits.turn_rate_max_rps(sc.airspeed_mps), sc.mu_star_rad)
    k2, D0, lam0 = flight.k2_report or (None, None, None)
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
        delta_star_rad=sc.mu_star_rad,
        delta_within_fraction=delta_within,  # the approach's, as delta_within_fraction_approach
        delta_within_fraction_approach=delta_within,
        delta_within_fraction_run=delta_within_run,
        **separation_figures(sc, s),
        **energy_figures(s, sc.source, last60),
        **estimator_figures(sc, s, t_reach),
        **guidance_figures(s, t_reach, limits.turn_rate_max_rps(sc.airspeed_mps)),
    )
    # one bridge per aircraft: the runner's mesh keys (sitl/lockstep_nodes.py) replace these
    summary.update(
        bridges=sc.bridges,
        nodes=None,
        mesh_msgs_per_s_max=None,
        mesh_tx_bytes_per_s_max=None,
        mesh_latency_ms=None,
        cohesion_radius_m=sc.cohesion_radius_flown_m,
    )
    summary.update(flight.extra)
    summary.update(ascent_figures(sc, summary.get("ascent_counts")))
    summary.update(
        complete=flight.stopped_by is None,
        stopped_by=flight.stopped_by,
        incomplete_reason=flight.reason,
        t_flown_s=flight.t_flown_s,
        write_errors=list(flight.write_errors),
    )
    summary["degenerate"] = degenerate(sc, summary) + degenerate_deployment(sc, s)
    summary["scenario"] = sc.to_dict()
    return summary


def estimator_figures(sc, s: dict, t_reach_s: float | None) -> dict:
    """The estimator's figures: which one, the comm range, the largest angle between two
    aircraft's m_d during the approach (up to t_reach, or the whole run; 0 for the central
    estimator, whose one m_d every aircraft shares), and with "consensus" the share of logged
    aircraft-samples (commanded) that held their course for want of a usable estimate of their
    own. graph_connected_fraction comes from the runner (every setpoint tick)."""
    out = dict(
        estimator=sc.estimator,
        comm_range_m=sc.comm_range_m if sc.estimator == "consensus" else None,
        m_d_spread_max_rad=0.0,
        consensus_hold_fraction=None,
        graph_connected_fraction=None,
    )
    if "m_d_spread_rad" not in s or not len(s["t_s"]):
        return out
    t = s["t_s"]
    approach = t <= (t[-1] if t_reach_s is None else t_reach_s)
    spread = s["m_d_spread_rad"][approach]
    out["m_d_spread_max_rad"] = float(np.nanmax(spread)) if np.any(np.isfinite(spread)) else None
    cmd = np.asarray(s["commanded"], bool)
    if np.any(cmd):
        out["consensus_hold_fraction"] = float(np.mean(np.asarray(s["hold_each"], bool)[cmd]))
    connected = np.asarray(s["graph_connected"], bool)
    out["graph_connected_fraction"] = float(np.mean(connected))  # the runner's, if it counts
    return out


def separation_reference_m(sc) -> float:
    """The distance below_separation_fraction counts against: the scenario's separation_m, or
    with the separation term off (0) the airframe's own minimum, so that a run with the term
    off is measured against the minimum it did not keep."""
    if sc.separation_m > 0.0 or sc.airframe not in airframe_names():
        return float(sc.separation_m)
    return float(load_airframe(sc.airframe).guidance.separation_m)


def lambda_min_from_positions(pos_ned_m: np.ndarray, live: np.ndarray) -> np.ndarray:
    """lambda_min(P) of every logged tick from the live aircraft's positions (T, N, 3), the
    central P = (1/N) sum x_i x_i^T whatever the estimator (a consensus run's aircraft know only
    their neighbours'): (T,), NaN where fewer than MIN_AIRCRAFT are live."""
    pos = np.asarray(pos_ned_m, dtype=float)
    ok = np.asarray(live, bool) & np.all(np.isfinite(pos), axis=-1)
    count = ok.sum(axis=-1)
    w = np.where(count[:, None] > 0, ok, True)  # a row with no one live: any weights, NaN below
    p = np.where(ok[..., None], pos, 0.0)
    lam = source_seeking.lambda_min(
        source_seeking.covariance(source_seeking.deployment(p, w), w)
    ).astype(float)
    return np.where(count >= MIN_AIRCRAFT, lam, np.nan)


def separation_figures(sc, s: dict) -> dict:
    """How close the aircraft came, over the logged ticks (8 Hz) and the live aircraft:

    - separation_m, dispersion_floor_m2: the guidance's minimum and floor as flown (0: the term
      off; always 0 for the ideal unicycles, which fly the paper's law alone);
    - closest_approach_m: the smallest 3D distance between two live aircraft over the run;
      closest_pair [sysid, sysid] and closest_approach_t_s, where and when (None with fewer
      than two live aircraft throughout);
    - below_separation_fraction: the share of the ticks with two or more live aircraft in which
      a pair was closer than separation_reference_m (separation_m, or the airframe's with the
      term off);
    - lambda_min_P_min_m2: the smallest lambda_min(P) over the run after its first logged tick,
      P from the live aircraft's positions (lambda_min_from_positions: the same figure for
      either estimator), against the floor dispersion_floor_m2."""
    # the ideal unicycles fly the paper's law alone: neither term, whatever the scenario says
    flown = sc.model == "jsbsim"
    ref = separation_reference_m(sc if flown else dataclasses.replace(sc, separation_m=0.0))
    out = dict(
        separation_m=float(sc.separation_m) if flown else 0.0,
        separation_reference_m=ref,
        dispersion_floor_m2=float(sc.dispersion_floor_m2) if flown else 0.0,
        closest_approach_m=None,
        closest_pair=None,
        closest_approach_t_s=None,
        below_separation_fraction=None,
        lambda_min_P_min_m2=None,
    )
    t = np.asarray(s["t_s"], dtype=float)
    if not len(t):
        return out
    live = np.asarray(s["live"], bool)
    d, i, j = closest_pairs(s["pos_ned_m"], live)
    have = np.isfinite(d)
    if np.any(have):
        k = int(np.nanargmin(d))
        out.update(
            closest_approach_m=float(d[k]),
            closest_pair=[int(i[k]) + 1, int(j[k]) + 1],
            closest_approach_t_s=float(t[k]),
            below_separation_fraction=float(np.mean(d[have] < ref)),
        )
    lam = lambda_min_from_positions(s["pos_ned_m"], live)[1:]
    if np.any(np.isfinite(lam)):
        out["lambda_min_P_min_m2"] = float(np.nanmin(lam))
    return out


MU_SETTLE_S = 5.0
"""mu_max_rad is taken after this much of the run: the first setpoints meet the start attitude."""
BANK_REVERSAL_RAD = float(np.radians(60.0))
"""A bank command that changes sign by more than this from the logged one before is a reversal."""
M_D_RATE_TOL = 1.01
"""||dm_d/dt|| above this times omega_m_max is a violation of Prop. 2's premise (1 %: the
rounding of a rotation bounded at exactly omega_m_max dt)."""


def guidance_figures(s: dict, t_reach_s: float | None, omega_m_max_rps: float) -> dict:
    """What a flight-test engineer reads of the guidance, from the logged ticks (every
    wiring.LOG_EVERY_TICKS-th setpoint, 8 Hz at the default 24 Hz), over commanded aircraft:

    - mu_max_rad: the largest attitude error mu_i = ||log(R_d^T R)|| after the first MU_SETTLE_S
      (mu = pi is the set the paper's theorem excludes; a desired attitude that jumps shows as mu
      near pi);
    - bank_reversals: logged setpoints whose bank command changed sign by more than 60 deg from
      the aircraft's one before (a parametrisation flip, or actuators thrashed by noise);
    - airspeed_min_mps: the lowest airspeed of a live aircraft over the whole run, the first
      second included;
    - m_d_rate_violation_fraction: over the approach (up to t_reach, or the whole run), the share
      of consecutive sample pairs whose direction m_d turned faster than omega_m_max (Prop. 2's
      premise, ||dm_d/dt|| <= omega_m_max, the turn rate behind the gain k1); the direction is
      each aircraft's flown one (`m_d_flown_ned`) where the series has it, else its estimate
      (`m_d_estimate_ned`, consensus), else the swarm's (`m_d_ned`);
    - throttle_activity_per_s: the mean |d thrust / dt| between consecutive samples.
    None where the run has no such samples."""
    out = dict(
        mu_max_rad=None,
        bank_reversals=0,
        airspeed_min_mps=None,
        m_d_rate_violation_fraction=None,
        throttle_activity_per_s=None,
    )
    t = np.asarray(s["t_s"], dtype=float)
    if len(t) < 2:
        return out
    cmd = np.asarray(s["commanded"], bool)
    live = np.asarray(s["live"], bool)
    with np.errstate(invalid="ignore"):
        mu = np.where(cmd & (t >= t[0] + MU_SETTLE_S)[:, None], s["mu_rad"], np.nan)
        if np.any(np.isfinite(mu)):
            out["mu_max_rad"] = float(np.nanmax(mu))
        pair = cmd[1:] & cmd[:-1]
        b = np.asarray(s["bank_cmd_rad"], dtype=float)
        flip = (np.sign(b[1:]) * np.sign(b[:-1]) < 0) & (np.abs(b[1:] - b[:-1]) > BANK_REVERSAL_RAD)
        out["bank_reversals"] = int(np.count_nonzero(flip & pair))
        va = np.where(live, s["airspeed_mps"], np.nan)
        if np.any(np.isfinite(va)):
            out["airspeed_min_mps"] = float(np.nanmin(va))
        dt = np.diff(t)[:, None]
        thr = np.asarray(s["thrust_sp"], dtype=float)
        rate = np.abs(np.diff(thr, axis=0)) / np.where(dt > 0, dt, np.nan)
        rate = rate[pair & np.isfinite(rate)]
        if rate.size:
            out["throttle_activity_per_s"] = float(np.mean(rate))
        out["m_d_rate_violation_fraction"] = _m_d_rate_violations(
            s, t, pair, t_reach_s, omega_m_max_rps
        )
    return out


def _m_d_rate_violations(s, t, pair, t_reach_s, omega_m_max_rps) -> float | None:
    """The share of approach sample pairs whose flown m_d turned faster than omega_m_max."""
    for key in ("m_d_flown_ned", "m_d_estimate_ned", "m_d_ned"):
        if key in s:
            m = np.asarray(s[key], dtype=float)
            break
    else:
        return None
    if m.ndim == 2:  # the swarm's one m_d: every aircraft's
        m = np.broadcast_to(m[:, None, :], (len(t), pair.shape[1], 3))
    cos = np.einsum("tij,tij->ti", m[1:], m[:-1]).clip(-1.0, 1.0)
    rate = np.arccos(cos) / np.diff(t)[:, None]
    stop = t[-1] if t_reach_s is None else t_reach_s
    use = pair & (t[1:] <= stop)[:, None] & np.isfinite(rate)
    if not np.any(use):
        return None
    return float(np.mean(rate[use] > M_D_RATE_TOL * omega_m_max_rps))


ASCENT_FLOWN = {0.0: "paper", 1.0: "compensated"}
"""The summary's `ascent` by the share of compensated aircraft-ticks; any other share is
"mixed"."""


def ascent_figures(sc, counts: dict | None) -> dict:
    """What m_d was flown, from the coordinator's count (Coordinator.ascent_counts: commanded
    aircraft-ticks that followed an ascent direction, by its form):

    - ascent_requested: the scenario's `ascent` (the ideal unicycles: "paper", which is all
      they fly);
    - ascent_compensated_fraction: the share of those aircraft-ticks that flew the compensated
      m_d (None when none followed an ascent direction);
    - ascent: what flew: "compensated" (every one), "paper" (none: the paper's m_d, asked for,
      or flown because fewer than source_seeking.MIN_COMPENSATED_ROBOTS aircraft were in the
      estimate), "mixed" (some; the fraction says how many), or "none" (the swarm never
      followed an ascent direction: it held its course throughout)."""
    if sc.model != "jsbsim":
        # the ideal unicycles (sitl/baseline.py) fly the paper's m_d whatever the scenario says
        return dict(ascent="paper", ascent_requested="paper", ascent_compensated_fraction=0.0)
    comp = int((counts or {}).get("compensated", 0))
    paper = int((counts or {}).get("paper", 0))
    frac = comp / (comp + paper) if comp + paper else None
    flown = "none" if frac is None else ASCENT_FLOWN.get(frac, "mixed")
    return dict(ascent=flown, ascent_requested=sc.ascent, ascent_compensated_fraction=frac)


def energy_figures(s: dict, source: np.ndarray, last60: np.ndarray) -> dict:
    """The height and thrust figures of a run: the centroid's height above the source over the
    last 60 s (signed, + above), the share of commanded setpoints whose thrust is at 0 or 1, and
    the lowest height above the origin that a live aircraft reached (as the series holds them,
    every LOG_EVERY_TICKS-th tick)."""
    out = dict(
        centroid_height_above_source_mean_last60_m=None,
        thrust_saturated_fraction=None,
        height_min_m=None,
    )
    if not len(s["t_s"]):
        return out
    c_d = s["centroid_ned_m"][:, 2]
    h60 = -(c_d[last60] - source[2])
    if np.any(np.isfinite(h60)):
        out["centroid_height_above_source_mean_last60_m"] = float(np.nanmean(h60))
    cmd = np.asarray(s["commanded"], bool)
    thr = s["thrust_sp"][cmd]
    if thr.size:
        out["thrust_saturated_fraction"] = float(np.mean((thr <= 0.0) | (thr >= 1.0)))
    h = np.where(np.asarray(s["live"], bool), -s["pos_ned_m"][..., 2], np.nan)
    if np.any(np.isfinite(h)):
        out["height_min_m"] = float(np.nanmin(h))
    out["turn_split_fraction"] = turn_split_fraction(s)
    return out


SPLIT_DELTA_RAD = float(np.radians(120.0))
SPLIT_BANK_RAD = float(np.radians(5.0))


def turn_split_fraction(s: dict) -> float | None:
    """The share of the logged ticks with at least two commanded aircraft turning round (delta
    above 120 deg, banked more than 5 deg) in which they bank to opposite sides: a swarm that
    splits. None when no tick had two aircraft turning round."""
    if "delta_rad" not in s or not len(s["t_s"]):
        return None
    with np.errstate(invalid="ignore"):
        turning = (
            np.asarray(s["commanded"], bool)
            & (np.nan_to_num(s["delta_rad"]) > SPLIT_DELTA_RAD)
            & (np.abs(np.nan_to_num(s["bank_cmd_rad"])) > SPLIT_BANK_RAD)
        )
    bank = np.where(turning, np.sign(s["bank_cmd_rad"]), 0.0)
    both = turning.sum(axis=1) >= 2
    if not np.any(both):
        return None
    split = (np.max(bank, axis=1) > 0) & (np.min(bank, axis=1) < 0)
    return float(np.mean(split[both]))


MIN_SETPOINT_FRACTION = 0.5
"""A live vehicle that received fewer setpoints than this fraction of the nominal rate over the
flight (after the engage lead-in) makes a run degenerate."""
ENGAGE_LEAD_IN_S = 2.0
"""Setpoints begin within this of the start (PX4's 1.2 s stream before OFFBOARD, and the mode
change's round trip)."""


def degenerate(sc, summary: dict) -> list[str]:
    """Why a flown run is not worth reading, one line each: a vehicle that stayed alive but got
    fewer than MIN_SETPOINT_FRACTION of its setpoints (a speedup the machine cannot keep, a link
    that delivers nothing). Empty for a healthy run, and for the ideal unicycles.

    An aircraft a pilot took over (`taken_over_by_pilot`) gets no setpoints after it by design
    and is not counted; with on_takeover "release-all" the bridge released every aircraft at the
    first takeover, so the others are counted up to it."""
    received = summary.get("setpoints_received")
    taken = summary.get("taken_over_by_pilot") or {}
    end_s = summary["t_flown_s"]
    taken_at = [float(t) for t in taken.values() if t is not None]
    if taken_at and sc.on_takeover == "release-all":
        end_s = min(end_s, min(taken_at))
    span = end_s - ENGAGE_LEAD_IN_S
    if not received or span * sc.setpoint_hz < 10:
        return []
    nominal = sc.setpoint_hz * span
    lost = set(summary.get("lost", ()))
    out = []
    for sysid, got in sorted(received.items(), key=lambda kv: int(kv[0])):
        if int(sysid) in lost or str(sysid) in taken:
            continue
        if got is None:
            out.append(f"vehicle {sysid} did not say how many setpoints it received")
        elif got < MIN_SETPOINT_FRACTION * nominal:
            out.append(
                f"vehicle {sysid} received {got} setpoints, {got / nominal:.0%} of the nominal "
                f"{sc.setpoint_hz} Hz over {span:.1f} s (the line is "
                f"{MIN_SETPOINT_FRACTION:.0%})"
            )
    return out


DEGENERATE_LAMBDA_M2 = 1.0
"""lambda_min(P), m^2, at or below which the deployment is degenerate: the coordinator's own
floor (CoordinatorConfig.min_lambda_m2, the swarm's coordinator keeps its default; a test holds
the two equal). Its thinnest direction then spreads less than about 1 m RMS, L_sigma cannot
tell the field's slope across it, and the coordinator holds every aircraft's course instead of
seeking."""
DEGENERATE_MIN_S = 5.0
"""A run is degenerate when its deployment was at or below DEGENERATE_LAMBDA_M2 for this long
in all (over the logged ticks): four aircraft pass through a plane now and then as the formation
changes shape, for a fraction of a second each time, and the swarm seeks on after; a deployment
that stays flat does not."""


def degenerate_deployment(sc, s: dict) -> list[str]:
    """One line when the run's deployment was degenerate (lambda_min(P) at or below
    DEGENERATE_LAMBDA_M2 for DEGENERATE_MIN_S or more of the logged ticks), else none; none
    for the ideal unicycles, which fly without the coordinator."""
    t = s.get("t_s")
    lam = s.get("lambda_min_P_m2")
    if sc.model != "jsbsim" or t is None or len(t) < 2 or lam is None:
        return []
    dt = float(np.median(np.diff(t)))
    with np.errstate(invalid="ignore"):
        flat = np.asarray(lam) <= DEGENERATE_LAMBDA_M2  # (False for NaN: fewer than four)
    flat_s = float(np.count_nonzero(flat)) * dt
    if flat_s < DEGENERATE_MIN_S:
        return []
    first = float(t[np.flatnonzero(flat)[0]])
    return [
        f"the deployment was degenerate for {flat_s:.1f} s from t = {first:.1f} s: lambda_min(P) "
        f"at or below {DEGENERATE_LAMBDA_M2:g} m^2 (down to {float(np.nanmin(lam)):.2g} m^2), "
        f"where the coordinator holds every aircraft's course instead of seeking ({sc.n} "
        "aircraft: the fewer, the more often they fly in one plane)"
    ]


def write_outputs(
    cfg: RunConfig, summary: dict, series: dict[str, np.ndarray], limits, baseline=None
) -> None:
    """summary.json, series.npz and (with cfg.plot) the figure set swarm.<cfg.plot_format> in
    cfg.out_dir, in that order, each written atomically; the first that cannot be written raises
    OutputError naming it, and what was written before it stays as it is. `baseline` is the ideal
    unicycles' series, drawn beside the distance when given."""
    summary["outputs"] = run_outputs(cfg, len(series["t_s"]))
    text = json.dumps(jsonable(summary), indent=2, sort_keys=True).encode("utf-8")
    atomic_write(cfg.out_dir / "summary.json", lambda f: f.write(text))
    atomic_write(cfg.out_dir / "series.npz", lambda f: np.savez_compressed(f, **series))
    if cfg.plot and len(series["t_s"]) > 1:
        plot_run(
            series,
            jsonable(summary),
            cfg.out_dir / f"swarm.{cfg.plot_format}",
            baseline=baseline,
            run_name=Path(cfg.out_dir).name,
        )


def run_outputs(cfg: RunConfig, rows: int) -> list[str]:
    """The files a run writes in cfg.out_dir, as its summary lists them (`outputs`, what
    `--overwrite` may remove): the tlogs, vehicle logs and error.log the runner left, then
    series.npz and, with cfg.plot and more than one row of series, the figure set."""
    out = Path(cfg.out_dir)
    n = cfg.scenario.n
    left = [f"{i}.tlog" for i in range(1, n + 1)] + [f"vehicle-{i}.log" for i in range(1, n + 1)]
    names = [x for x in [*left, "error.log"] if (out / x).is_file()]
    names.append("series.npz")
    if cfg.plot and rows > 1:
        names.append(f"swarm.{cfg.plot_format}")
    return names


def _first_finite(x: np.ndarray) -> float | None:
    ok = np.flatnonzero(np.isfinite(x))
    return float(x[ok[0]]) if ok.size else None


def jsonable(x):
    """x with numpy scalars as Python numbers and non-finite floats as None (JSON null)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


AUTOPILOT_NAMES = {"px4": "PX4", "ardupilot": "ArduPilot"}


def print_summary(s: dict, out) -> None:
    """What `python -m sitl.swarm` prints at the end: one line per figure, each saying in words
    what its number means, and where the outputs are."""

    def f(v, unit="", fmt="{:.1f}"):
        return "never" if v is None else fmt.format(v) + unit

    rt = s.get("realtime_factor")
    flown_by = (  # the ideal unicycles have no autopilot
        f" ({AUTOPILOT_NAMES.get(s.get('autopilot'), s.get('autopilot'))})"
        if s["model"] == "jsbsim"
        else ""
    )
    print(
        f"{s['n']} x {s['airframe']}{flown_by}, {s['model']}, {s['mode']}: "
        f"{f(s['t_flown_s'], ' s', '{:g}')}"
        f" simulated in {s['wall_s']:.1f} s of wall time"
        + ("" if rt is None else f" ({rt:.1f} x real time)")
    )
    print(
        "  distance from the swarm's centroid to the source: "
        f"{f(s['dist_centroid_start_m'], ' m', '{:.0f}')} at the start, "
        f"{f(s['dist_centroid_final_m'], ' m', '{:.0f}')} at the end, "
        f"{f(s['dist_centroid_mean_last60_m'], ' m', '{:.0f}')} on average over the last 60 s "
        "(or the whole run, if shorter)"
    )

    def when(v) -> str:
        return "did not reach it" if v is None else f"at t = {v:.1f} s"

    print(
        f"  reached the source (the centroid within {f(s['reach_radius_m'], ' m', '{:.0f}')}, "
        f"twice the aircraft's minimum turn radius): {when(s['t_reach_s'])}"
        + (
            f"; the paper's ideal unicycles: {when(s.get('t_reach_unicycle_s'))}"
            if "t_reach_unicycle_s" in s
            else ""
        )
    )
    print(
        "  smallest spread of the deployment, lambda_min(P): "
        f"{f(s['lambda_min_P_min_m2'], ' m^2', '{:.0f}')} (it must stay > 0: a swarm flat in "
        "some direction cannot estimate the field's gradient in 3D; "
        + (
            f"the dispersion term's floor {s['dispersion_floor_m2']:g} m^2)"
            if s.get("dispersion_floor_m2")
            else "the dispersion term off)"
        )
    )
    pair = s.get("closest_pair")
    term = (
        f"the separation term keeps {s['separation_m']:g} m"
        if s.get("separation_m")
        else "the separation term off"
    )
    print(
        "  closest approach between two aircraft: "
        f"{f(s.get('closest_approach_m'), ' m', '{:.1f}')}"
        + (
            f" (aircraft {pair[0]} and {pair[1]} at t = {s['closest_approach_t_s']:.1f} s)"
            if pair
            else ""
        )
        + f"; closer than {f(s.get('separation_reference_m'), ' m', '{:g}')} "
        f"{f(s.get('below_separation_fraction'), '', '{:.1%}')} of the time ({term})"
    )
    ascent = ascent_words(s)
    print(
        "  alignment error delta (angle between an aircraft's path and the ascent direction m_d, "
        f"{ascent}) within delta* = {s['delta_star_rad']:g} rad: "
        f"{f(s.get('delta_within_fraction_approach'), '', '{:.1%}')} of the approach, "
        f"{f(s.get('delta_within_fraction_run'), '', '{:.1%}')} of the whole run"
    )
    if s.get("estimator") == "consensus":
        print(
            f"  estimator consensus over a {f(s['comm_range_m'], ' m', '{:g}')} mesh: the "
            f"communication graph connected {f(s.get('graph_connected_fraction'), '', '{:.1%}')}"
            f" of the ticks; the largest angle between two aircraft's m_d on the approach "
            f"{f(s.get('m_d_spread_max_rad'), ' rad', '{:.3g}')}; aircraft holding their course "
            f"for want of an estimate {f(s.get('consensus_hold_fraction'), '', '{:.1%}')}"
        )
    taken = sorted(int(k) for k in s.get("taken_over_by_pilot") or {})
    print(
        f"  crashed {s['crashed']}, lost {s['lost']}, failsafes {s['failsafes']}"
        + (f", taken over by a pilot {taken}" if taken else "")
    )
    print(f"outputs in {out}/")
    print(FIGURE_NOTE)


def ascent_words(s: dict) -> str:
    """The m_d flown, in words, for the alignment line of the printed summary."""
    flown, asked = s.get("ascent"), s.get("ascent_requested")
    few = f"; {s['n']} aircraft are too few for the compensated one ({MIN_COMPENSATED_ROBOTS})"
    if flown == "compensated":
        return "compensated for the flat swarm"
    if flown == "paper":
        return "the paper's" + (few if asked == "compensated" else "")
    if flown == "mixed":
        share = s.get("ascent_compensated_fraction") or 0.0
        return (
            f"compensated for the flat swarm {share:.1%} of the time, the paper's the rest, when "
            f"fewer than {MIN_COMPENSATED_ROBOTS} aircraft were in the estimate"
        )
    return "none flown: the swarm held its course throughout"


FIGURE_NOTE = (
    "the figure set swarm.*: (a) the trajectories in 3D to scale, one colour per aircraft; "
    "(b) the top view over the field's contours at the source's height, with the reach circle; "
    "(c) each aircraft's height and the source's; (d) the distances to the source, the centroid "
    "bold, the ideal unicycles dotted; (e) delta_i's median and min-max band against delta*; "
    "(f) mu_i; (g) lambda_min(P); (h) the closest distance between two aircraft against the "
    "separation minimum; with --estimator consensus (i) the largest angle between two "
    "aircraft's m_d and (j) the communication graph's components"
)
"""What the panels of the figure set show, printed after the summary."""
