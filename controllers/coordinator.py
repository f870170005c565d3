"""The swarm coordinator: states and field readings -> L_sigma, m_d, R_d -> per-aircraft setpoints.

Per step, over the aircraft in the estimate (heard within `timeout_s`, with a finite reading):

    p_c, x_i, P, lambda_min(P)                       (source_seeking; Prop. 3's definitions)
    L_sigma = 1/(N D^2) sum_i sigma_i x_i            (eq: l_sigma)
    m_d = L_sigma / |L_sigma|                        (eq: md)

and per commanded aircraft, with its path frame R_ned_path as the paper's R (DESIGN.md section 6):

    R_d = the path frame turned onto m_d             (path_frame.transported_attitude)
    omega = -k_w tau_e + R_e^T omega_d^k             (eq: omega_control_know)
    omega -> bank, load factor, body rates           (fixed_wing.rate_setpoint)
    thrust from the airspeed hold                    (airspeed_hold.AirspeedHold)

The per-aircraft chain is controllers/steering.py's `fly_toward`; what the coordinator is built
with is controllers/coordinator_config.py's `CoordinatorConfig`, and what a step returns
controllers/coordinator_output.py's `CoordinatorOutput`.

The desired attitude. x_Bd = m_d (or the turn-round target near delta = pi), and the paper's
free roll of R_d about m_d is spent on the bank (DESIGN.md section 6, item 1): by default
(`desired_roll = "transported"`) R_d is the path frame turned by the smallest rotation that takes
x_P onto the target, so R_e turns about an axis orthogonal to x_P, mu = delta, and R_d is
continuous for every m_d, the vertical included. `"aircraft_turn"` is the wings-level frame along
the target banked by the aircraft's own bank (W(target) Rx(phi)), so the bank is never an attitude
error, but it jumps as m_d passes the vertical (mu to pi); `"aircraft"` is the same without the
turn-round target, and `"level"` uses the wings-level R_d itself (its roll error then leaks into
the turn axes; see desired_path_attitude).

The known part omega_d^k of R_d's motion is zero by default: m_d's motion is what the paper calls
unknown (bounded by omega_m_max), and R_d's roll follows the aircraft's bank, which the bank loop
of fixed_wing already handles (the paper's omega_x is replaced there). A constant body roll
omega_d^k = (omega_dk_x_rps, 0, 0), as in the paper's figures, can be configured.

Gains: k_w = k1 = sqrt(2) omega_m_max / mu_star (Prop. 2) with omega_m_max = g tan(phi_max) / V,
the airframe's turn rate at its bank limit (m_d cannot be followed faster than that anyway).
Prop. 3's k2, D0 and lambda_min(P0) are computed at the first step with a usable deployment and
reported, not used.

The m_d rate bound (`m_d_rate_bound`, on by default). Prop. 2's gain k1 = sqrt(2) omega_m_max /
mu_star keeps mu below mu_star only while ||dm_d/dt|| <= omega_m_max; an m_d from noisy readings
(or from a consensus of few rounds) turns faster than any aircraft. Each aircraft's flown m_d
is therefore turned toward the step's direction by at most omega_m_max dt per step, on the
sphere (`_bound_m_d_rate`), for the central and the consensus estimators alike, the hold-course
and height-floor directions included; an aircraft commanded anew takes its direction as it is.
The output's m_d_each_ned is the flown one; m_d_ned (and m_d_estimate_ned) the estimates.

Separation and dispersion (controllers/separation.py, DESIGN.md section 6, item 9). While
lambda_min(P) is below `dispersion_floor_m2` (x 1.5), each aircraft's direction gains a component
away from the deployment's thinnest plane, before the m_d rate bound (the swarm's P, or each
aircraft's own P_i under "consensus"). After the bound, each aircraft's flown direction is turned
away from the aircraft it knows of that it would pass closer than `separation_m` within a half
turn (every live aircraft; under "consensus" those that reach it within the K rounds), bypassing
the bound, and the height floor is applied again. The output's separation_active and
dispersion_active say whom each term turned.

Hold course. With fewer than `min_live` aircraft in the estimate, a degenerate deployment
(lambda_min(P) <= max(min_lambda_m2, rel_lambda lambda_max(P))) or no ascent direction
(|L_sigma| ~ 0), L_sigma means nothing: every aircraft is then given m_d = its own horizontal
course, i.e. no turn, wings level, and the flight path brought level.

Liveness. An aircraft is live while its last finite report is at most `timeout_s` old; it leaves
the estimate after that and rejoins when heard again (the step reports who joined and who left).
A setpoint goes only to a live aircraft whose latest report was finite and at most
`command_timeout_s` old (the `commanded` mask); every other row of the setpoint arrays is a safe
filler (zero rates, trim thrust) that must not be sent.

Field readings: `field_mode = "measured"` uses the readings passed with each report (e.g.
NAMED_VALUE_FLOAT "sigma"); "virtual" evaluates `field` (a controllers.fields callable) at the
reported positions.

No wall clock: time is passed in (t_s). State kept: last reports and their times, the airspeed
integrators, the previous live mask and step time, and Prop. 3's numbers once computed.
"""

from __future__ import annotations

import logging
import math
from typing import NamedTuple

import numpy as np

from controllers import attitude, consensus, estimators, separation, source_seeking, tecs, vec
from controllers import fixed_wing as fw
from controllers import path_frame as pf
from controllers.airspeed_hold import AirspeedHold
from controllers.coordinator_config import CoordinatorConfig
from controllers.coordinator_output import CoordinatorOutput, SwarmStatus
from controllers.steering import (
    AircraftCommands,
    energy_gamma_bounds,
    fly_toward,
    height_floor,
    turn_side_votes,
)
from controllers.types import VehicleState
from controllers.vec import nan_to_num

log = logging.getLogger(__name__)

REJOIN_MIN_M = estimators.REJOIN_MIN_M
TURN_RELEASE_RAD = float(np.radians(90.0))
"""The swarm's turn side, chosen when an aircraft's delta passes path_frame.TURN_BLEND_RAD[0],
is kept until every commanded aircraft is within this of m_d again (hysteresis)."""
SEPARATION_TURN_FACTOR = 4.0
"""The separation term's flown direction turns at most this many times omega_m_max
(Coordinator._bound_separation_turn)."""
SEPARATION_RETURNED = 1e-9
"""A row is back on its seeking direction when the flown one is within this of it (a chord)."""


class _RollCall(NamedTuple):
    """Who is live, commandable, joined and left at a step (Coordinator._roll_call)."""

    live: np.ndarray
    commandable: np.ndarray
    joined_mask: np.ndarray
    joined: np.ndarray
    left: np.ndarray


class _SwarmEstimate(NamedTuple):
    """The central estimate of a step (Coordinator._swarm_estimate)."""

    n_est: int
    centroid: np.ndarray
    lam: float
    L: np.ndarray
    L_norm: float
    m_d: np.ndarray
    status: SwarmStatus
    compensated: bool
    P: np.ndarray  # (3, 3) the deployment's covariance (NaN: no aircraft in the estimate)


class _Directions(NamedTuple):
    """Each aircraft's m_d and what the law flies it with (Coordinator._directions)."""

    v: np.ndarray
    R: np.ndarray
    rows: estimators.EstimateRows
    m_each: np.ndarray
    floor: np.ndarray
    dispersion: np.ndarray  # (N,) bool: the dispersion term turned this aircraft's direction
    separation: np.ndarray  # (N,) bool: the separation term did (Coordinator._separate)


class Coordinator:
    """Stateful face of the swarm computation: `report` what was heard, `step` for setpoints."""

    def __init__(
        self,
        config: CoordinatorConfig,
        mesh: consensus.Mesh | None = None,
        estimator: estimators.Estimator | None = None,
    ) -> None:
        """`mesh` (controllers.consensus.Mesh) is the communication graph that estimator
        "consensus" averages over; it is required then, and unused by "central". `estimator`
        (controllers.estimators.Estimator), when given, replaces the one config.estimator names:
        each aircraft's direction then comes from it alone (e.g. a node fed by messages)."""
        self.estimator = estimator or estimators.make_estimator(config, mesh)
        self.config = config
        self._gain = config.gain  # k_w of every step (the config is frozen)
        # the turn rate of m_d behind the gain, k_w = sqrt(2) omega_m_max / mu_star (Prop. 2):
        # omega_m_max itself unless k_w is configured
        self._m_d_rate_max_rps = self._gain * config.mu_star_rad / math.sqrt(2.0)
        # the separation term's look-ahead: a half turn at the bank limit (controllers.separation)
        self._horizon_s = separation.horizon_s(config.omega_m_max_rps)
        self.mesh = mesh
        n = int(config.n_aircraft)
        self._n = n
        self._heard_t_s = np.full(n, -np.inf)
        self._pos = np.full((n, 3), np.nan)
        self._vel = np.full((n, 3), np.nan)
        self._R = np.tile(np.eye(3), (n, 1, 1))
        self._airspeed = np.full(n, np.nan)
        self._wind = np.full((n, 3), np.nan)
        self._n_prev = np.ones(n)
        self._turn_side = 0.0  # the swarm's turn-round side: +1 right, -1 left, 0 none chosen
        self._v_filt = np.full(n, np.nan)  # the airspeed the energy control flies, low-passed
        self._h_ref = np.full(n, np.nan)  # the height loop's reference (k_height_per_s)
        self._sigma = np.full(n, np.nan)
        self._latest_bad = np.zeros(n, dtype=bool)
        self._was_live = np.zeros(n, dtype=bool)
        self._m_flown = np.full((n, 3), np.nan)  # each aircraft's last flown m_d (the bound's)
        # the direction flown after the separation term, and the rows in a conflict or still
        # turning back from one (_bound_separation_turn)
        self._m_out = np.full((n, 3), np.nan)
        self._sep_engaged = np.zeros(n, dtype=bool)
        self._sep_course_rad = np.full(n, np.nan)  # the course each conflict's answer chose
        self._last_step_t_s: float | None = None
        self._hold = AirspeedHold(n, config.airspeed_gains)
        # TECS's protections (controllers.tecs; config.tecs says which are on)
        ts = config.tecs
        self._speed_filter = (
            tecs.AirspeedFilter(n, ts.airspeed_omega_rps) if ts.airspeed_omega_rps > 0.0 else None
        )
        self._vel_prev = np.full((n, 3), np.nan)  # the velocity the filter last saw
        self._v_dot = np.zeros(n)  # the filtered airspeed's rate, m/s^2
        self._underspeed = tecs.UnderspeedLatch(n)
        self._us = np.zeros(n, dtype=bool)
        self._descent = (
            tecs.DescentMonitor(n, ts.descent_ste_error_j_per_kg)
            if ts.descent_ste_error_j_per_kg > 0.0
            else None
        )
        self._thrust_prev = np.full(n, np.nan)  # the thrust last output (the slew limit's)
        self._e_rate = np.full(n, np.nan)  # the energy-rate error, low-passed (the damping's)
        self._h_dem = np.full(n, np.nan)  # descent recovery's demanded height (_height_demand)
        self._k2 = self._D0 = self._lam0 = float("nan")
        self.rejected_reports = 0
        self._ascent_counts = {"compensated": 0, "paper": 0}

    @property
    def ascent_counts(self) -> dict[str, int]:
        """What m_d was flown so far, in aircraft-ticks: {"compensated": c, "paper": p}, each
        step's commanded aircraft that followed an ascent direction counted under the form of
        their m_d (the paper's where fewer than source_seeking.MIN_COMPENSATED_ROBOTS aircraft
        are in the estimate, or reach the aircraft under estimator "consensus", whatever
        `ascent` asks; aircraft holding their course count under neither)."""
        return dict(self._ascent_counts)

    @property
    def n(self) -> int:
        return self._n

    @property
    def last_heard_t_s(self) -> np.ndarray:
        """(N,) time of each aircraft's last finite report (-inf: never)."""
        return self._heard_t_s.copy()

    @property
    def k2_report(self) -> tuple[float, float, float] | None:
        """Prop. 3's (k2, D0_m, lambda_min_P0_m2), reported and not used: None until a step with a
        usable deployment has computed them, then the same numbers on every later read."""
        if math.isnan(self._k2):
            return None
        return (self._k2, self._D0, self._lam0)

    def report(
        self,
        t_s: float,
        index: int | np.ndarray,
        pos_ned_m: np.ndarray,
        vel_ned_mps: np.ndarray,
        R_ned_frd: np.ndarray,
        airspeed_mps: float | np.ndarray = float("nan"),
        sigma: float | np.ndarray = float("nan"),
        wind_ned_mps: np.ndarray | None = None,
    ) -> None:
        """Record the latest state of aircraft `index` (an int, or (M,) ints with (M, ...) arrays).

        wind_ned_mps (3,) or (M, 3): the wind estimate (None or NaN: unknown; the conversion is
        then ground-relative for that aircraft).

        A report with a non-finite position, velocity or attitude is not proof of life: it is
        counted in `rejected_reports`, and the aircraft gets no setpoint until a finite one comes.
        airspeed NaN means unknown (the airspeed hold then uses |vel_ned|). sigma NaN means no
        reading (in "measured" mode the aircraft then stays out of the estimate).
        """
        if not np.isfinite(t_s):
            raise ValueError(f"t_s must be finite, got {t_s}")
        idx = np.atleast_1d(np.asarray(index))
        if wind_ned_mps is not None:
            self._record_wind(idx, wind_ned_mps)
        if isinstance(index, (int, np.integer)) and not isinstance(index, bool):
            if self._report_one(t_s, int(index), pos_ned_m, vel_ned_mps, R_ned_frd,
                                airspeed_mps, sigma):  # fmt: skip
                return
        if idx.dtype.kind not in "iu" or idx.ndim != 1:
            raise ValueError(f"index must be an int or a 1-D array of ints, got {index!r}")
        if np.any((idx < 0) | (idx >= self._n)):
            raise ValueError(f"aircraft index {idx.tolist()} outside 0..{self._n - 1}")
        rows = self._report_rows(idx, pos_ned_m, vel_ned_mps, R_ned_frd, airspeed_mps, sigma)
        self._record_rows(t_s, idx, *rows)

    def _record_wind(self, idx: np.ndarray, wind_ned_mps: np.ndarray) -> None:
        """`report`'s wind estimate, (3,) for every row or (M, 3); recorded when `idx` is a 1-D
        array of indices in range (the rest of `report` refuses any other)."""
        wv = np.asarray(wind_ned_mps, dtype=float)
        if wv.shape != (len(idx), 3):  # (3,) for every row, or a shape error
            try:
                wv = np.broadcast_to(wv, (len(idx), 3))
            except ValueError:
                raise ValueError(
                    f"wind_ned_mps must be (3,) or (M, 3), got {np.shape(wind_ned_mps)}"
                ) from None
        if idx.dtype.kind in "iu" and idx.ndim == 1 and np.all((idx >= 0) & (idx < self._n)):
            self._wind[idx] = wv

    def _report_rows(self, idx, pos_ned_m, vel_ned_mps, R_ned_frd, airspeed_mps, sigma):
        """`report`'s arrays as M rows: (M, 3), (M, 3), (M, 3, 3), (M,), (M,); an airspeed or a
        reading given once goes to every row. ValueError naming the aircraft on a bad shape."""
        m = len(idx)
        try:
            p = np.asarray(pos_ned_m, dtype=float).reshape(m, 3)
            v = np.asarray(vel_ned_mps, dtype=float).reshape(m, 3)
            R = np.asarray(R_ned_frd, dtype=float).reshape(m, 3, 3)
            a = np.asarray(airspeed_mps, dtype=float)
            if a.shape != (m,):  # one airspeed for every row, or a shape error
                a = np.broadcast_to(a, (m,))
            s = np.asarray(sigma, dtype=float)
            if s.shape != (m,):
                s = np.broadcast_to(s, (m,))
        except ValueError as exc:
            raise ValueError(f"report for aircraft {idx.tolist()}: {exc}") from None
        return p, v, R, a, s

    def _record_rows(self, t_s, idx, p, v, R, a, s) -> None:
        """Record `report`'s rows: every row when all are finite, else the finite ones, the
        others counted in `rejected_reports` and their aircraft's latest report marked bad."""
        # a finite sum means every element is finite; an overflowing one goes the masked way
        if vec.all_finite(p, v, R):
            self._pos[idx], self._vel[idx], self._R[idx] = p, v, R
            self._airspeed[idx], self._sigma[idx] = a, s
            self._heard_t_s[idx] = np.maximum(self._heard_t_s[idx], t_s)
            self._latest_bad[idx] = False
            return
        good = (
            np.all(np.isfinite(p), axis=-1)
            & np.all(np.isfinite(v), axis=-1)
            & np.all(np.isfinite(R), axis=(-2, -1))
        )
        bad_idx = idx[~good]
        if len(bad_idx):
            self.rejected_reports += len(bad_idx)
            self._latest_bad[bad_idx] = True
            log.debug("non-finite state from aircraft %s ignored", bad_idx.tolist())
        gi = idx[good]
        self._pos[gi], self._vel[gi], self._R[gi] = p[good], v[good], R[good]
        self._airspeed[gi], self._sigma[gi] = a[good], s[good]
        self._heard_t_s[gi] = np.maximum(self._heard_t_s[gi], t_s)
        self._latest_bad[gi] = False

    def _report_one(self, t_s, i: int, pos_ned_m, vel_ned_mps, R_ned_frd, airspeed_mps, sigma):
        """`report` of one aircraft with a finite state, without the batch bookkeeping.

        False (nothing recorded) when the batch path must decide: an index out of range, a shape
        that is not (3,), (3,), (3, 3), an airspeed or reading that is not one number, or a
        non-finite state.
        """
        if not 0 <= i < self._n:
            return False
        p = np.asarray(pos_ned_m, dtype=float)
        v = np.asarray(vel_ned_mps, dtype=float)
        R = np.asarray(R_ned_frd, dtype=float)
        if p.shape != (3,) or v.shape != (3,) or R.shape != (3, 3):
            return False
        if not (isinstance(airspeed_mps, (float, int)) and isinstance(sigma, (float, int))):
            return False
        # a finite sum means every element is finite; an overflowing one goes the batch way
        if not vec.all_finite(p, v, R):
            return False
        self._pos[i], self._vel[i], self._R[i] = p, v, R
        self._airspeed[i], self._sigma[i] = airspeed_mps, sigma
        if t_s > self._heard_t_s[i]:
            self._heard_t_s[i] = t_s
        self._latest_bad[i] = False
        return True

    def report_state(self, index: int, state: VehicleState, sigma: float = float("nan")) -> None:
        """`report` from a VehicleState (its own t_s)."""
        self.report(
            state.t_s,
            index,
            state.pos_ned_m,
            state.vel_ned_mps,
            state.R_ned_frd,
            state.airspeed_mps,
            sigma,
        )

    @property
    def turn_side(self) -> float:
        """The swarm's turn-round side: +1 right, -1 left, 0 while none is chosen."""
        return self._turn_side

    def _swarm_turn_side(self, m_each: np.ndarray, mask: np.ndarray):
        """One turn-round side for the whole swarm (None: each aircraft its own smallest turn).

        Chosen when a commanded aircraft's delta first passes path_frame.TURN_BLEND_RAD[0], as
        the side most of those aircraft would turn to (the sum of their votes; right on a tie),
        and kept until every commanded aircraft is within TURN_RELEASE_RAD of its m_d."""
        if not mask.any():
            return None
        every = mask.all()  # (the row selections would take every row)
        v = self._vel if every else self._vel[mask]
        x = vec.unit(v, vec.norm2(v))
        m = m_each if every else m_each[mask]
        delta = np.arccos(vec.dot(x, m).clip(-1.0, 1.0))
        far = delta > pf.TURN_BLEND_RAD[0]
        if self._turn_side == 0.0 and far.any():
            self._turn_side = -1.0 if float(np.sum(turn_side_votes(x[far], m[far]))) < 0.0 else 1.0
            log.info("swarm turns round to the %s", "right" if self._turn_side > 0 else "left")
        elif self._turn_side != 0.0 and (delta < TURN_RELEASE_RAD).all():
            self._turn_side = 0.0
        return None if self._turn_side == 0.0 else self._turn_side

    def step(self, t_s: float) -> CoordinatorOutput:
        """Compute every aircraft's setpoint at time t_s from the latest reports."""
        cfg = self.config
        if not np.isfinite(t_s):
            raise ValueError(f"t_s must be finite, got {t_s}")
        dt_s = 0.0 if self._last_step_t_s is None else max(0.0, t_s - self._last_step_t_s)
        self._last_step_t_s = t_s

        roll = self._roll_call(t_s)
        sigma, in_est = self._readings(roll.live)
        est = self._swarm_estimate(sigma, in_est)
        hold = est.status is not SwarmStatus.OK
        dirs = self._directions(t_s, est, hold, sigma, in_est, roll.commandable)
        dirs = dirs._replace(m_each=self._bound_m_d_rate(dt_s, dirs.m_each, roll.commandable))
        dirs = self._bound_separation_turn(
            dt_s, dirs.m_each, self._separate(t_s, dirs, roll.live, roll.commandable),
            roll.commandable,
        )  # fmt: skip
        speed = self._airspeed_flown(dt_s, roll.joined_mask)
        # the aircraft that follow their estimate vote (none while the central one holds)
        followers = roll.commandable & ~dirs.floor & dirs.rows.follow
        side = self._swarm_turn_side(dirs.m_each, followers)
        bounds, balance, offset = self._flight_path_bounds(
            dt_s, speed, dirs.m_each, roll.commandable, roll.joined_mask
        )
        ac = fly_toward(
            dirs.m_each,
            dirs.v,
            dirs.R,
            self._gain,
            cfg.limits,
            feedforward=cfg.feedforward,
            omega_dk_x_rps=cfg.omega_dk_x_rps,
            desired_roll=cfg.desired_roll,
            turn=cfg.turn,
            airspeed_mps=self._airspeed,
            attitude_form=cfg.attitude_form,
            wind_ned_mps=self._wind,
            gamma_bounds_rad=bounds,
            turn_side=side,
            gamma_offset_rad=offset,
            pitch_max_rad=self._pitch_cap(bounds[1]),
        )
        commanded = roll.commandable & ac.command.valid
        n_following, n_comp = self._count_ascent(commanded, dirs.rows)
        thrust = self._thrust(dt_s, speed, ac.command, commanded, balance)
        return self._output(
            t_s, roll, sigma, in_est, est, hold, dirs, ac, commanded, thrust, n_following, n_comp
        )

    def _pitch_cap(self, gamma_hi_rad: np.ndarray) -> np.ndarray | None:
        """The pitch-attitude cap of the alpha limit (None: no limit): max(gamma_hi, 0) +
        alpha_limit, (N,). (A bank-aware cap, max(gamma_hi, 0) + (alpha_limit - 1 deg) cos(phi),
        was flown and left: DESIGN.md section 6, item 5.)"""
        cfg = self.config
        if cfg.alpha_limit_rad is None:
            return None
        return np.maximum(gamma_hi_rad, 0.0) + cfg.alpha_limit_rad

    def _roll_call(self, t_s: float) -> _RollCall:
        """Who is live (heard within timeout_s), commandable (and its latest report usable and
        within command_timeout_s), and who joined or left the estimate since the last step (an
        aircraft that joins starts its airspeed hold again)."""
        cfg = self.config
        age = t_s - self._heard_t_s
        live = age <= cfg.timeout_s
        commandable = live & ~self._latest_bad & (age <= cfg.command_timeout_s)
        joined_mask = live & ~self._was_live
        joined = np.flatnonzero(joined_mask)
        left = np.flatnonzero(~live & self._was_live)
        self._was_live = live.copy()
        if len(joined):
            self._hold.reset(joined_mask)
            log.info("aircraft %s joined the estimate at t = %.2f s", joined.tolist(), t_s)
        if len(left):
            log.info("aircraft %s left the estimate at t = %.2f s", left.tolist(), t_s)
        return _RollCall(live, commandable, joined_mask, joined, left)

    def _readings(self, live: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The field readings of the live aircraft (the virtual field at their positions, or
        what they reported), and which aircraft are in the estimate (live with a finite one)."""
        cfg = self.config
        sigma = np.full(self._n, np.nan)
        if cfg.field_mode == "virtual":
            if np.any(live):
                sigma[live] = np.asarray(cfg.field(self._pos[live]), dtype=float)
        else:
            sigma[live] = self._sigma[live]
        return sigma, live & np.isfinite(sigma)

    def _swarm_estimate(self, sigma: np.ndarray, in_est: np.ndarray) -> _SwarmEstimate:
        """The central estimate: centroid, lambda_min(P), L_sigma and the swarm's m_d (the
        paper's or the compensated form), or the status that holds the course; the paper's gain
        k2 from the first deployment that gives an m_d."""
        cfg = self.config
        n_est = int(np.count_nonzero(in_est))
        nan3 = np.full(3, np.nan)
        centroid, lam, L, L_norm, m_d = nan3, float("nan"), nan3, float("nan"), nan3
        P = np.full((3, 3), np.nan)
        status = SwarmStatus.OK
        compensated = False  # the m_d of this step is the compensated form (counted, below)
        if n_est == self._n:  # every aircraft in the estimate: nothing to mask
            centroid, x_dep, P, ev, L, m_ascent = source_seeking.swarm_estimate(
                self._pos, sigma, in_est
            )
        elif n_est >= 1:
            p = np.where(in_est[:, None], self._pos, 0.0)
            # centroid, deployment, covariance, eigvalsh, l_sigma, ascent_direction, at once
            centroid, x_dep, P, ev, L, m_ascent = source_seeking.swarm_estimate(
                p, np.where(in_est, sigma, 0.0), in_est
            )
        if n_est >= 1:
            lam = float(ev[0])
            L_norm = math.sqrt(L.dot(L))  # np.linalg.norm of a vector: sqrt(x . x)
        if n_est < cfg.min_live:
            status = SwarmStatus.TOO_FEW_LIVE
        elif not bool(ev[0] > np.maximum(cfg.min_lambda_m2, cfg.rel_lambda * ev[-1])):
            status = SwarmStatus.DEGENERATE_DEPLOYMENT  # source_seeking.is_degenerate(P)
        else:
            if m_ascent is None:  # ascent_direction would raise VanishingAscentError
                status = SwarmStatus.NO_ASCENT_DIRECTION
            elif cfg.ascent == "paper" or n_est < source_seeking.MIN_COMPENSATED_ROBOTS:
                m_d = m_ascent  # (too few aircraft for the compensated one: its docstring)
            else:
                m_c = source_seeking.compensated_ascent(x_dep[in_est], sigma[in_est])
                if np.isfinite(m_c).all():
                    m_d = m_c
                    compensated = True
                else:
                    status = SwarmStatus.NO_ASCENT_DIRECTION
            if status is SwarmStatus.OK and not np.isfinite(self._k2):
                x0 = x_dep[in_est]
                try:
                    self._k2, self._D0, self._lam0 = attitude.gain_k2(cfg.airspeed_cmd_mps, x0)
                except source_seeking.DegenerateDeploymentError:
                    pass
        return _SwarmEstimate(n_est, centroid, lam, L, L_norm, m_d, status, compensated, P)

    def _directions(
        self,
        t_s: float,
        est: _SwarmEstimate,
        hold: bool,
        sigma: np.ndarray,
        in_est: np.ndarray,
        commandable: np.ndarray,
    ) -> _Directions:
        """Each aircraft's m_d (its estimator's: the swarm's, or its own under estimator
        "consensus"; where it does not follow it, back to its rally point or its course held:
        estimators.rally_or_hold), with the dispersion term (while lambda_min(P) is below its
        floor: controllers.separation.dispersion_directions, from the deployment each aircraft
        knows: the swarm's P, or its own P_i under "consensus") and the height floor, and the
        velocities and attitudes the law flies them with (a row not commandable: NaN velocity,
        identity attitude)."""
        cfg = self.config
        if commandable.all():  # (the np.where would select every row)
            v, R = self._vel, self._R
        else:
            v = np.where(commandable[:, None], self._vel, np.nan)
            R = np.where(commandable[:, None, None], self._R, np.eye(3))
        rows = self.estimator.rows(
            t_s, self._pos, sigma, in_est, commandable, est.m_d, hold, est.compensated
        )
        m_each = estimators.rally_or_hold(rows, self._pos, self._vel, R, commandable)
        dispersed = np.zeros(self._n, dtype=bool)
        if cfg.dispersion_floor_m2 > 0.0:
            if rows.centroid_ned_m is None:  # the swarm's deployment, known to every aircraft
                knows = est.n_est >= cfg.min_live
                c, P = (est.centroid, est.P) if knows else (np.full(3, np.nan), est.P * np.nan)
            else:
                c, P = rows.centroid_ned_m, rows.P_m2
            m_each, dispersed = separation.dispersion_directions(
                m_each, self._pos, c, P, cfg.dispersion_floor_m2
            )
            dispersed &= commandable
        floor = np.zeros(self._n, dtype=bool)
        if cfg.min_height_m is not None:
            m_each, floor = height_floor(m_each, self._pos, cfg.min_height_m, cfg.limits)
            floor &= commandable
        none = np.zeros(self._n, dtype=bool)
        return _Directions(v, R, rows, m_each, floor, dispersed, none)

    def _separate(
        self, t_s: float, dirs: _Directions, live: np.ndarray, commandable: np.ndarray
    ) -> _Directions:
        """The separation term (controllers.separation.separation_directions) on the flown
        directions, after the m_d rate bound (which it bypasses: DESIGN.md section 6, item 9),
        then the height floor again, so that near the ground the climb still wins. Each
        aircraft knows of the aircraft its estimator says it knows of (EstimateRows.known): every
        live aircraft under the central estimator; under "consensus" the aircraft that reach it
        within the tick's K rounds on the mesh graph (whose moments its estimate is made of:
        their states travel with their ids, as the reach sets do); positions are carried
        forward to t_s along the reported velocity."""
        cfg = self.config
        if cfg.separation_m <= 0.0:
            return dirs
        age = np.where(live, t_s - self._heard_t_s, np.nan)
        pos = self._pos + self._vel * age[:, None]
        vel = np.where(live[:, None], self._vel, np.nan)
        known = dirs.rows.known
        if known is None:
            known = np.broadcast_to(live[None, :] & live[:, None], (self._n, self._n))
        m_each, active = separation.separation_directions(
            dirs.m_each, pos, vel, known, cfg.separation_m, self._horizon_s,
            turn_rate_rps=cfg.omega_m_max_rps, chosen_rad=self._sep_course_rad,
        )  # fmt: skip
        active &= commandable
        floor = dirs.floor
        if cfg.min_height_m is not None and active.any():
            m_each, low = height_floor(m_each, self._pos, cfg.min_height_m, cfg.limits)
            floor = floor | (low & commandable)
        return dirs._replace(m_each=m_each, floor=floor, separation=active)

    def _bound_separation_turn(
        self, dt_s: float, m_law: np.ndarray, dirs: _Directions, commandable: np.ndarray
    ) -> _Directions:
        """The separation term's flown direction turned from the last one flown by at most
        SEPARATION_TURN_FACTOR omega_m_max dt_s on the sphere, in a conflict and after it, until
        the flown direction is the rate-bounded seeking one (`m_law`) again; every other row
        is its direction exactly. The term's direction may cross the aircraft's track from one
        step to the next (a conflict that appears with the seeking direction on the other side,
        or one that ends), and the bank command then reversed at full authority between two
        setpoints (DESIGN.md section 6, item 9). At four times the aircraft's own turn rate the
        flown direction still crosses the track within a second, faster than the aircraft can
        roll through it, so the answer to a conflict is not slowed by it. The height floor is
        applied again after the turn: near the ground the climb still wins. A row first
        commanded, or again after a step without a command, takes its direction as it is."""
        out = dirs.m_each
        engaged = (dirs.separation | self._sep_engaged) & commandable
        if engaged.any():
            prev = self._m_out
            ok = engaged & vec.finite_rows(prev, 1) & vec.finite_rows(out, 1)
            if ok.any():
                lim = SEPARATION_TURN_FACTOR * self.config.omega_m_max_rps * dt_s
                turned = vec.rotate_toward(np.where(ok[:, None], prev, out), out, lim)
                out = np.where(ok[:, None], turned, out)
            gap = vec.norm2(np.where(engaged[:, None], out - m_law, 0.0))
            self._sep_engaged = engaged & ~(gap <= SEPARATION_RETURNED)
            floor = dirs.floor
            if self.config.min_height_m is not None:  # near the ground the climb still wins
                low_m, low = height_floor(out, self._pos, self.config.min_height_m,
                                          self.config.limits)  # fmt: skip
                out = np.where((engaged & low)[:, None], low_m, out)
                floor = floor | (engaged & low)
            dirs = dirs._replace(m_each=out, floor=floor)
        else:
            self._sep_engaged = engaged
        self._m_out = np.where(commandable[:, None], out, np.nan)
        return dirs

    def _bound_m_d_rate(
        self, dt_s: float, m_each: np.ndarray, commandable: np.ndarray
    ) -> np.ndarray:
        """Each aircraft's flown m_d, (N, 3), its rotation since the last step bounded at
        omega_m_max dt_s (Prop. 2's premise, ||dm_d/dt|| <= omega_m_max, by construction;
        config.m_d_rate_bound): the direction of this step (the estimate's, the rally point's, the
        course held, the height floor's) where it is within that angle of the last flown one,
        else the last one turned toward it by exactly that angle on the sphere
        (vec.rotate_toward). An aircraft commanded for the first time, or again after a step
        without a command (one that rejoins the estimate among them), takes the direction as
        it is: its last flown m_d is forgotten in every step it is not commandable."""
        if not self.config.m_d_rate_bound:
            return m_each
        prev = self._m_flown
        fresh = ~vec.finite_rows(prev, 1) | ~vec.finite_rows(m_each, 1)
        if fresh.all():
            out = m_each
        else:
            turned = vec.rotate_toward(
                np.where(fresh[:, None], m_each, prev), m_each, self._m_d_rate_max_rps * dt_s
            )
            out = np.where(fresh[:, None], m_each, turned)
        self._m_flown = np.where(commandable[:, None], out, np.nan)
        return out

    def _airspeed_flown(self, dt_s: float, joined_mask: np.ndarray) -> np.ndarray:
        """The airspeed the energy control flies: TECS's complementary filter of the measured
        airspeed and the along-track change of the reported velocity (config.tecs's
        airspeed_omega_rps > 0, controllers.tecs.AirspeedFilter), else low-passed (time
        constant airspeed_tau_s)."""
        cfg = self.config
        wind = np.where(np.isfinite(self._wind), self._wind, 0.0)
        v_air = self._vel - wind
        speed_now = np.where(np.isfinite(self._airspeed), self._airspeed, vec.norm2(v_air))
        if self._speed_filter is not None:
            va = vec.norm2(v_air)
            with np.errstate(invalid="ignore", divide="ignore"):
                u_air = v_air / np.where(va > 1.0, va, np.nan)[:, None]
            dv = nan_to_num(vec.dot(self._vel - self._vel_prev, u_air), nan=0.0)
            self._vel_prev = self._vel.copy()
            self._v_filt = self._speed_filter.update(dt_s, speed_now, dv, joined_mask)
            self._v_dot = self._speed_filter.airspeed_rate_mps2
            self._v_filt = np.where(np.isfinite(self._v_filt), self._v_filt, speed_now)
            return self._v_filt
        # Energy control flies a low-passed airspeed (time constant airspeed_tau_s): a gust
        # moves the measured airspeed by metres per second for a second or two, and a throttle
        # that answers each gust at full gain sits at its stops (as TECS filters its airspeed).
        # (an aircraft that joined starts from its measured airspeed)
        previous = np.where(joined_mask, np.nan, self._v_filt)
        self._v_filt = tecs.lowpass(previous, speed_now, dt_s, cfg.airspeed_tau_s)
        self._v_filt = np.where(np.isfinite(self._v_filt), self._v_filt, speed_now)
        return self._v_filt

    def _flight_path_bounds(
        self,
        dt_s: float,
        speed: np.ndarray,
        m_each: np.ndarray,
        commandable: np.ndarray,
        joined_mask: np.ndarray,
    ) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray | None, np.ndarray | None]:
        """(the flight-path bounds, the energy balance, the flight-path offset): the energy
        controller's bounds (underspeed protection) widened by the energy balance, and the
        offset of the balance plus the height loop's climb back (None where neither is on)."""
        cfg = self.config
        ts = cfg.tecs
        # TECS's underspeed latch (set below v_min, cleared above v_min + hysteresis): the
        # bounds of v_min (speed priority) and, in _thrust, full throttle while it is set
        if cfg.v_min_mps is not None:
            self._us = self._underspeed.update(
                speed, cfg.v_min_mps, ts.underspeed_hysteresis_mps, reset=joined_mask
            )
        recovering = (
            np.zeros(self._n, dtype=bool) if self._descent is None else self._descent.active
        )
        bounds = energy_gamma_bounds(
            speed,
            self._n_prev,
            cfg.limits,
            self._hold,
            cfg.v_min_mps,
            cfg.underspeed_band_mps,
            gamma_min_rad=ts.gamma_min_rad,
            underspeed=self._us,
        )
        if recovering.any():  # descent recovery: speed priority, no climb asked
            hi = np.minimum(bounds[1], np.maximum(bounds[0], 0.0))
            bounds = (bounds[0], np.where(recovering, hi, bounds[1]))
        g_max = cfg.limits.gamma_max_rad
        # the energy balance: a speed surplus is flown up, a deficit down, past the bounds
        balance = None
        if cfg.k_energy_balance > 0.0:
            balance = (
                cfg.k_energy_balance
                * (nan_to_num(speed, nan=cfg.airspeed_cmd_mps) - cfg.airspeed_cmd_mps)
                / cfg.airspeed_cmd_mps
            ).clip(-g_max, g_max)
            bounds = (bounds[0] + np.minimum(balance, 0.0), bounds[1] + np.maximum(balance, 0.0))
        offset = balance
        if cfg.k_height_per_s > 0.0:
            climb_back = self._height_loop(dt_s, m_each, commandable, joined_mask)
            if cfg.k_height_per_s > 0.0:
                # speed priority (underspeed, descent recovery): the height waits
                climb_back = np.where(self._us | recovering, 0.0, climb_back)
                offset = climb_back if offset is None else offset + climb_back
        return bounds, balance, offset

    def _count_ascent(
        self, commanded: np.ndarray, rows: estimators.EstimateRows
    ) -> tuple[int, int]:
        """What was flown, counted (it changes nothing flown): the commanded aircraft that follow
        an ascent direction, and of them those on the compensated form (central: the swarm's
        m_d; consensus: each its own)."""
        following = commanded & rows.follow
        n_following = int(np.count_nonzero(following))
        n_comp = int(np.count_nonzero(following & rows.compensated))
        self._ascent_counts["compensated"] += n_comp
        self._ascent_counts["paper"] += n_following - n_comp
        return n_following, n_comp

    def _thrust(
        self,
        dt_s: float,
        speed: np.ndarray,
        cmd: fw.FixedWingCommand,
        commanded: np.ndarray,
        balance: np.ndarray | None,
    ) -> np.ndarray:
        """The thrust of the airspeed hold with TECS's protections (config.tecs): the
        energy-rate damping (its error low-passed), full throttle while underspeed or recovering
        from an uncommanded descent (the energy shortfall's height part at most the kinetic
        energy above v_min), the slew limit (the trim thrust where not commanded)."""
        cfg = self.config
        ts = cfg.tecs
        g_max = cfg.limits.gamma_max_rad
        g_lo = -g_max if ts.gamma_min_rad is None else max(-g_max, ts.gamma_min_rad)
        # Throttle: the total energy rate (commanded flight path, induced drag, speed error).
        # The flight path fed forward stays within +-gamma_max, and is never a descent while
        # the aircraft is slow (underspeed lowers the flight-path bounds to buy speed; the
        # throttle must not follow them down). The energy balance's part of the flight path is
        # speed traded for height: it costs no thrust and is not fed forward.
        gamma_ff = cmd.gamma_cmd_rad if balance is None else cmd.gamma_cmd_rad - balance
        gamma_ff = gamma_ff.clip(g_lo, g_max)
        if cfg.v_min_mps is not None:
            slow = speed < cfg.v_min_mps + cfg.underspeed_band_mps
            gamma_ff = np.where(slow, np.maximum(gamma_ff, 0.0), gamma_ff)
        thrust = self._hold.update(
            dt_s,
            speed,
            cfg.airspeed_cmd_mps,
            np.where(commanded, gamma_ff, 0.0),
            commanded,
            load_factor=np.where(commanded, cmd.load_factor, 1.0),
        )
        self._n_prev = np.where(commanded, cmd.load_factor, 1.0)
        gn = cfg.airspeed_gains
        climb_mps = -self._vel[:, 2]
        if ts.k_ste_rate > 0.0:
            # throttle on the total energy rate: what the commanded flight path asks less what
            # the aircraft climbs and accelerates (a downdraft at constant airspeed gets throttle)
            e_rate = tecs.ste_rate_error(np.sin(gamma_ff), climb_mps, speed, self._v_dot)
            e_rate = nan_to_num(e_rate, nan=0.0)
            e_rate = tecs.lowpass(self._e_rate, e_rate, dt_s, ts.ste_rate_tau_s)
            self._e_rate = np.where(commanded, e_rate, np.nan)
            thrust = (thrust + gn.k_climb * ts.k_ste_rate * e_rate).clip(
                gn.thrust_min, gn.thrust_max
            )
        full = self._us if cfg.v_min_mps is not None else np.zeros(self._n, dtype=bool)
        if self._descent is not None:
            h = -self._pos[:, 2]
            h_dem = self._height_demand(dt_s, cmd.gamma_cmd_rad, commanded)
            err = tecs.specific_energy_error(h_dem, h, cfg.airspeed_cmd_mps, speed, cfg.v_min_mps)
            rate = tecs.G_MPS2 * climb_mps + speed * self._v_dot
            prev = nan_to_num(self._thrust_prev, nan=gn.trim_thrust)
            full = full | self._descent.update(
                nan_to_num(err, nan=0.0), nan_to_num(rate, nan=0.0), prev, gn.thrust_max, self._us
            )
        thrust = np.where(full, gn.thrust_max, thrust)
        thrust = tecs.slew(self._thrust_prev, thrust, dt_s, ts.throttle_slew_per_s)
        if not commanded.all():
            thrust = np.where(commanded, thrust, gn.trim_thrust)
        self._thrust_prev = thrust
        return thrust

    def _output(
        self,
        t_s: float,
        roll: _RollCall,
        sigma: np.ndarray,
        in_est: np.ndarray,
        est: _SwarmEstimate,
        hold: bool,
        dirs: _Directions,
        ac: AircraftCommands,
        commanded: np.ndarray,
        thrust: np.ndarray,
        n_following: int,
        n_comp: int,
    ) -> CoordinatorOutput:
        """The step's output; an aircraft not commanded gets NaN directions and zero rates."""
        cmd = ac.command
        every = bool(commanded.all())  # then each np.where below would select x: skipped

        def per(x: np.ndarray, fill: float) -> np.ndarray:
            if every:
                return x
            mask = commanded.reshape((self._n,) + (1,) * (np.ndim(x) - 1))
            return np.where(mask, x, fill)

        return CoordinatorOutput(
            t_s=float(t_s),
            status=est.status,
            hold_course=hold,
            live=roll.live,
            in_estimate=in_est,
            commanded=commanded,
            joined=tuple(int(i) for i in roll.joined),
            left=tuple(int(i) for i in roll.left),
            n_live=int(np.count_nonzero(roll.live)),
            n_estimate=est.n_est,
            centroid_ned_m=est.centroid,
            lambda_min_m2=est.lam,
            l_sigma=est.L,
            l_sigma_norm=est.L_norm,
            m_d_ned=est.m_d if not hold else np.full(3, np.nan),
            m_d_each_ned=per(dirs.m_each, np.nan),
            sigma=sigma,
            R_d=per(ac.R_d, np.nan),
            mu_rad=per(ac.mu_rad, np.nan),
            delta_rad=per(ac.delta_rad, np.nan),
            omega_rps=per(ac.omega_rps, np.nan),
            rate_frd_rps=per(cmd.rate_frd_rps, 0.0),
            thrust=thrust,
            quat_wxyz=cmd.quat_wxyz
            if every
            else np.where(commanded[:, None], cmd.quat_wxyz, np.array([1.0, 0.0, 0.0, 0.0])),
            roll_cmd_rad=per(cmd.roll_cmd_rad, 0.0),
            pitch_cmd_rad=per(cmd.pitch_cmd_rad, 0.0),
            bank_cmd_rad=per(cmd.bank_cmd_rad, 0.0),
            load_factor=per(cmd.load_factor, 1.0),
            gamma_rad=per(cmd.gamma_rad, np.nan),
            gamma_limited=per(cmd.gamma_limited, False),
            bank_limited=per(cmd.bank_limited, False),
            load_limited=per(cmd.load_limited, False),
            rate_limited=per(cmd.rate_limited, False),
            floor_active=dirs.floor & commanded,
            k_w=float(self._gain),
            k2=self._k2,
            D0_m=self._D0,
            lambda_min_P0_m2=self._lam0,
            fixed_wing=cmd,
            turn_side=self._turn_side,
            n_compensated=n_comp,
            n_paper=n_following - n_comp,
            separation_active=dirs.separation & commanded,
            dispersion_active=dirs.dispersion & commanded,
            **dirs.rows.extra,
        )

    def _height_demand(
        self, dt_s: float, gamma_cmd_rad: np.ndarray, commanded: np.ndarray
    ) -> np.ndarray:
        """Descent recovery's demanded height: advanced at V_cmd sin(gamma_c) of the flight path
        commanded (within its bounds, so a climb the thrust cannot give builds no shortfall, as
        PX4 limits its height demand's rate to the climb it can fly), and within
        height_error_max_m of the aircraft; an aircraft not commanded starts again from its own
        height. (N,)."""
        cfg = self.config
        h = -self._pos[:, 2]
        sin_gamma = np.sin(nan_to_num(gamma_cmd_rad, nan=0.0))
        ahead = self._h_dem + cfg.airspeed_cmd_mps * sin_gamma * dt_s
        e_max = cfg.height_error_max_m
        h_dem = np.where(np.isfinite(ahead), ahead.clip(h - e_max, h + e_max), h)
        self._h_dem = np.where(commanded & np.isfinite(h), h_dem, np.nan)
        return self._h_dem

    def _height_loop(
        self, dt_s: float, m_each: np.ndarray, commandable: np.ndarray, joined: np.ndarray
    ) -> np.ndarray:
        """TECS's height loop (CoordinatorConfig.k_height_per_s): advance each aircraft's
        reference height at V_cmd sin(gamma of its m_d) (not clipped), keep it within
        height_error_max_m of the aircraft, and return the flight-path offset
        k_h (h_ref - h) / V_cmd, within +-gamma_max, (N,). An aircraft that joins (`joined`,
        (N,) bool), or is not commandable, starts again from its own height."""
        cfg = self.config
        g_max = cfg.limits.gamma_max_rad
        h = -self._pos[:, 2]
        sin_gamma = (-m_each[:, 2]).clip(-1.0, 1.0)
        ahead = self._h_ref + cfg.airspeed_cmd_mps * nan_to_num(sin_gamma, nan=0.0) * dt_s
        fresh = ~np.isfinite(ahead) | joined
        e_max = cfg.height_error_max_m
        h_ref = np.where(fresh, h, ahead.clip(h - e_max, h + e_max))
        self._h_ref = np.where(commandable & np.isfinite(h), h_ref, np.nan)
        err = nan_to_num(self._h_ref - h, nan=0.0)
        return (cfg.k_height_per_s * err / cfg.airspeed_cmd_mps).clip(-g_max, g_max)


__all__ = ["REJOIN_MIN_M", "TURN_RELEASE_RAD", "Coordinator"]
