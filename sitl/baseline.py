"""The unicycle baseline: the paper's ideal 3D unicycles flown on a swarm scenario (no JSBSim, no
MAVLink), which the fixed-wing swarm is measured against (`t_reach_unicycle_s`), and
`python -m sitl.swarm --model unicycle`.
"""

from __future__ import annotations

import math
import time

import numpy as np

from controllers import attitude, so3, source_seeking
from controllers import fixed_wing as fw
from controllers.path_frame import wings_level_frame
from controllers.unicycle import lie_euler_step
from sitl.outputs import SeriesRecorder, closest_pairs
from sitl.scenario import SwarmScenario
from sitl.wiring import (
    Flight,
    FlightError,
    RunConfig,
    limits_for,
    no_ascent_reason,
    stop_reason,
)

UNICYCLE_DT_S = 0.01
"""The paper's integration step for the ideal unicycles."""


class UnicycleFlightError(FlightError):
    """The unicycles' L_sigma vanished at `t_s`: the paper's law has no direction to fly."""

    def __init__(self, message: str, t_s: float) -> None:
        super().__init__(message)
        self.t_s = t_s


def simulate_unicycles(sc: SwarmScenario, limits: fw.FixedWingLimits, record=None) -> dict:
    """The paper's ideal 3D unicycles on the scenario (p_dot = s x_B, R_dot = R hat(omega)).

    Same start positions and headings, same speed, same field and the same k_w as the fixed-wing
    swarm; R_d is wings level along m_d (the paper's, L_sigma / |L_sigma|, whatever the
    scenario's `ascent`: this is the paper's law), the known feed-forward zero. Explicit
    Lie-Euler at UNICYCLE_DT_S (the paper's scheme). Returns the series as arrays; raises
    UnicycleFlightError when L_sigma vanishes (what was flown is in `record`, when given).
    """
    field = sc.gaussian_field()
    p = sc.start_positions_ned_m()
    n = sc.n
    R = np.stack(
        [so3.matrix_from_euler(0.0, 0.0, math.radians(h)) for h in sc.start_headings_deg()]
    )
    k_w = attitude.gain_k1(limits.turn_rate_max_rps(sc.airspeed_mps), sc.mu_star_rad)
    steps = int(round(sc.t_end_s / UNICYCLE_DT_S))
    every = max(1, int(round(1.0 / (UNICYCLE_DT_S * 8.0))))  # log at 8 Hz, as the jsbsim run
    rec = SeriesRecorder(n) if record is None else record
    src = sc.source
    live = np.ones(n, dtype=bool)
    for k in range(steps + 1):
        t = k * UNICYCLE_DT_S
        sigma = field(p)
        try:
            m_d = source_seeking.ascent_direction(p, sigma)
        except source_seeking.VanishingAscentError:  # the paper's law has no course to hold
            raise UnicycleFlightError(no_ascent_reason(), t) from None
        R_d = wings_level_frame(np.broadcast_to(m_d, (n, 3)), R)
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
                dist_centroid_m=float(np.linalg.norm(c - src)), turn_side=0.0,
                closest_distance_m=closest_pairs(p, live)[0],
            )  # fmt: skip
        if k == steps:
            break
        p, R = lie_euler_step(p, R, omega, sc.airspeed_mps, UNICYCLE_DT_S, exp=so3.exp)
    return rec.arrays()


def run_unicycle(cfg: RunConfig) -> Flight:
    """`--model unicycle`: the baseline as the run itself."""
    sc = cfg.scenario
    limits = limits_for(sc)
    wall0 = time.perf_counter()
    rec = SeriesRecorder(sc.n)
    stopped = reason = None
    t_flown = sc.t_end_s
    try:
        series = simulate_unicycles(sc, limits, record=rec)
    except UnicycleFlightError as exc:
        series = rec.arrays()
        t_flown = exc.t_s
        stopped, reason = stop_reason(exc, exc.t_s)
    wall = time.perf_counter() - wall0
    x0 = source_seeking.deployment(sc.start_positions_ned_m())
    extra = dict(
        aircraft=list(range(1, sc.n + 1)), crashed=[], lost=[], failsafes=0, released=[],
        steps=int(round(sc.t_end_s / UNICYCLE_DT_S)), realtime_factor=t_flown / wall,
        wall_s=wall,
    )  # fmt: skip
    return Flight(
        series, attitude.gain_k2(sc.airspeed_mps, x0), extra, t_flown_s=t_flown,
        stopped_by=stopped, reason=reason,
    )  # fmt: skip
