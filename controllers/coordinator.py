"""The swarm coordinator: states and field readings -> L_sigma, m_d, R_d -> per-aircraft setpoints.

Per step, over the aircraft in the estimate (heard within `timeout_s`, with a finite reading):

    p_c, x_i, P, lambda_min(P)                       (source_seeking; Prop. 3's definitions)
    L_sigma = 1/(N D^2) sum_i sigma_i x_i            (eq: l_sigma)
    m_d = L_sigma / |L_sigma|                        (eq: md)

and per commanded aircraft, with its path frame R_ned_path as the paper's R (DESIGN.md section 6):

    R_d = W(m_d) Rx(phi)                             (path_frame.desired_path_attitude)
    omega = -k_w tau_e + R_e^T omega_d^k             (eq: omega_control_know)
    omega -> bank, load factor, body rates           (fixed_wing.rate_setpoint)
    thrust from the airspeed hold                    (airspeed_hold.AirspeedHold)

The desired attitude. x_Bd = m_d, and the paper's free roll of R_d about m_d is spent on the bank
(DESIGN.md section 6): R_d is wings level along m_d (y_Bd horizontal) and then banked by the
aircraft's own path bank (`desired_roll = "aircraft"`, default), so the bank is never an attitude
error and the commanded path turn does not depend on it. `desired_roll = "level"` uses the
wings-level R_d itself (its roll error then leaks into the turn axes; see desired_path_attitude).

The known part omega_d^k of R_d's motion is zero by default: m_d's motion is what the paper calls
unknown (bounded by omega_m_max), and R_d's roll follows the aircraft's bank, which the bank loop
of fixed_wing already handles (the paper's omega_x is replaced there). A constant body roll
omega_d^k = (omega_dk_x_rps, 0, 0), as in the paper's figures, can be configured.

Gains: k_w = k1 = sqrt(2) omega_m_max / mu_star (Prop. 2) with omega_m_max = g tan(phi_max) / V,
the airframe's turn rate at its bank limit (m_d cannot be followed faster than that anyway).
Prop. 3's k2, D0 and lambda_min(P0) are computed at the first step with a usable deployment and
reported, not used.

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

import enum
import functools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from controllers import attitude, consensus, so3, source_seeking, vec
from controllers import fixed_wing as fw
from controllers import path_frame as pf
from controllers.airspeed_hold import AirspeedHold, AirspeedHoldGains
from controllers.types import DEFAULT_AIRSPEED_MPS, VehicleState

log = logging.getLogger(__name__)

FIELD_MODES = ("measured", "virtual")
"""Where field readings come from."""
REJOIN_MIN_M = 1.0
"""Estimator "consensus": an aircraft without neighbours enough flies back toward its last
centroid estimate from farther than this (closer, it holds its course)."""
ESTIMATORS = ("central", "consensus")
"""Where L_sigma comes from: one estimate of the whole swarm, or each aircraft's own (consensus)."""
DESIRED_ROLLS = ("transported", "aircraft_turn", "aircraft", "level")
"""How R_d is built from m_d (fly_toward's `desired_roll`)."""
TURN_RELEASE_RAD = float(np.radians(90.0))
"""The swarm's turn side, chosen when an aircraft's delta passes path_frame.TURN_BLEND_RAD[0],
is kept until every commanded aircraft is within this of m_d again (hysteresis)."""


nan_to_num = vec.nan_to_num
"""np.nan_to_num(x, nan=nan) of a float array, x itself when every element is finite."""


def turn_side_votes(x_path_ned: np.ndarray, m_ned: np.ndarray) -> np.ndarray:
    """(x_P x m) . e_D per aircraft: > 0 where the smallest turn toward m is to the right.

    The down part of the cross product alone, x_N m_E - x_E m_N (np.cross's own products and
    difference, without its copies of the other two parts)."""
    x = np.asarray(x_path_ned, dtype=float)
    m = np.asarray(m_ned, dtype=float)
    return x[..., 0] * m[..., 1] - x[..., 1] * m[..., 0]


class SwarmStatus(str, enum.Enum):
    """Why the swarm does or does not follow L_sigma this step."""

    OK = "ok"
    TOO_FEW_LIVE = "too_few_live"
    DEGENERATE_DEPLOYMENT = "degenerate_deployment"
    NO_ASCENT_DIRECTION = "no_ascent_direction"


@dataclass(frozen=True, slots=True)
class CoordinatorConfig:
    """Everything the coordinator needs besides the reports. Units in the names.

    k_w None takes k1 of Prop. 2 from the limits' bank and the commanded airspeed. min_lambda_m2
    (1 m^2) calls a deployment degenerate when its thinnest direction spreads less than about 1 m
    (RMS); aircraft that fly in one altitude band to within a metre are effectively planar.
    attitude_form False (for a swarm that takes body rates only, e.g. PX4 OFFBOARD) skips the
    ArduPilot form of the setpoint: the output's quat_wxyz, roll_cmd_rad and pitch_cmd_rad are then
    NaN in commanded rows (never sendable: a non-finite target is refused by the codec).
    Energy control (`energy_gamma_bounds`, the thrust feed-forwards): v_min_mps (None: no
    underspeed protection) and underspeed_band_mps; alpha_limit_rad (None: no pitch cap) caps
    the pitch at the upper flight-path bound plus it; airspeed_tau_s low-passes the airspeed
    that the energy control flies (0, the default: measured in calm air, 1.5 s put the
    throttle at a stop 22 % of the time where none had it there 4 %). The pitch half of TECS,
    both 0 (off) by default; the airframe's guidance table sets them (aircraft.guidance):
    - k_energy_balance (rad per unit of (V - V_cmd) / V_cmd, within +-gamma_max) offsets the
      flight path by the speed error, the energy balance: a surplus is flown up, a deficit
      down. The offset widens the flight-path bounds by itself, since trading speed for
      height costs no thrust, and the throttle's climb feed-forward leaves it out.
    - k_height_per_s (1/s) is the height loop: each aircraft keeps a reference height h_ref
      that advances at the vertical speed m_d asks, V_cmd sin(gamma of m_d), and stays within
      height_error_max_m of it, and flies an offset k_h (h_ref - h) / V_cmd (within
      +-gamma_max) toward it. What a downdraft or the underspeed protection took is climbed
      back once air and speed allow (without it each sustained downdraft's loss stays lost,
      while an updraft's surplus is spent as speed at idle throttle: the height ratchets down).
      The advance is not clipped to gamma_max: around the source m_d points steeply up for a
      few seconds of each pass and slightly down for most of the orbit (the formation's tilt
      in L_sigma), and a clipped advance turned a mean of +0.6 to +1.9 deg into -0.3 to -0.8
      deg (c172x, 8 m/s of wind, moderate turbulence, 120-600 s), so the swarm sank under the
      source; height_error_max_m bounds what a pass adds.
    estimator "central" (default) flies every aircraft on the one m_d of the whole swarm's
    estimate; "consensus" gives each aircraft its own m_d_i from `consensus_rounds` rounds of
    average consensus with its neighbours on the Coordinator's `mesh` (controllers/consensus.py,
    DESIGN.md section 9).
    ascent "compensated" (default) takes m_d from source_seeking.compensated_direction, which
    removes from L_sigma's vertical part the deployment's tilt and the field's curvature (a swarm
    of aircraft is hundreds of metres wide and tens deep, and both outweigh the vertical slope
    there); "paper" takes m_d = L_sigma / |L_sigma| (eq. md) as the paper does (DESIGN.md
    section 6, item 7).
    """

    n_aircraft: int
    airspeed_cmd_mps: float = DEFAULT_AIRSPEED_MPS
    field_mode: str = "measured"
    field: Callable[[np.ndarray], np.ndarray] | None = None
    limits: fw.FixedWingLimits = fw.FixedWingLimits()
    airspeed_gains: AirspeedHoldGains = AirspeedHoldGains()
    mu_star_rad: float = 0.4
    k_w: float | None = None
    feedforward: str = "adjoint"
    omega_dk_x_rps: float = 0.0
    desired_roll: str = "aircraft_turn"
    turn: str = "coordinated"
    timeout_s: float = 2.0
    command_timeout_s: float = 1.0
    min_live: int = 4
    min_lambda_m2: float = 1.0
    rel_lambda: float = source_seeking.DEFAULT_REL_LAMBDA
    min_height_m: float | None = None
    attitude_form: bool = True
    v_min_mps: float | None = None
    underspeed_band_mps: float = 4.0
    alpha_limit_rad: float | None = None
    airspeed_tau_s: float = 0.0
    k_energy_balance: float = 0.0
    k_height_per_s: float = 0.0
    height_error_max_m: float = 60.0
    estimator: str = "central"
    ascent: str = "compensated"
    consensus_rounds: int = 50

    def __post_init__(self) -> None:
        if int(self.n_aircraft) != self.n_aircraft or self.n_aircraft < 1:
            raise ValueError(f"n_aircraft must be a positive integer, got {self.n_aircraft}")
        if not (np.isfinite(self.airspeed_cmd_mps) and self.airspeed_cmd_mps > 0.0):
            raise ValueError(
                f"airspeed_cmd_mps must be finite and > 0, got {self.airspeed_cmd_mps}"
            )
        if self.field_mode not in FIELD_MODES:
            raise ValueError(f"field_mode must be one of {FIELD_MODES}, got {self.field_mode!r}")
        if self.field_mode == "virtual" and not callable(self.field):
            raise ValueError("field_mode 'virtual' needs a field callable (controllers.fields)")
        if self.feedforward not in attitude.FEEDFORWARDS:
            raise ValueError(
                f"feedforward must be one of {attitude.FEEDFORWARDS}, got {self.feedforward!r}"
            )
        if self.desired_roll not in DESIRED_ROLLS:
            raise ValueError(
                f"desired_roll must be one of {DESIRED_ROLLS}, got {self.desired_roll!r}"
            )
        if self.ascent not in source_seeking.ASCENT_FORMS:
            raise ValueError(
                f"ascent must be one of {source_seeking.ASCENT_FORMS}, got {self.ascent!r}"
            )
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if int(self.consensus_rounds) != self.consensus_rounds or self.consensus_rounds < 1:
            raise ValueError(
                f"consensus_rounds must be an integer >= 1, got {self.consensus_rounds}"
            )
        if self.turn not in fw.TURN_MODES:
            raise ValueError(f"turn must be one of {fw.TURN_MODES}, got {self.turn!r}")
        if not (np.isfinite(self.timeout_s) and self.timeout_s > 0.0):
            raise ValueError(f"timeout_s must be finite and > 0, got {self.timeout_s}")
        if not (np.isfinite(self.command_timeout_s) and 0.0 < self.command_timeout_s):
            raise ValueError(
                f"command_timeout_s must be finite and > 0, got {self.command_timeout_s}"
            )
        if self.command_timeout_s > self.timeout_s:
            raise ValueError(
                f"command_timeout_s ({self.command_timeout_s}) must not exceed timeout_s "
                f"({self.timeout_s})"
            )
        if int(self.min_live) != self.min_live or self.min_live < 4:
            raise ValueError(
                f"min_live must be an integer >= 4 (a 3D deployment), got {self.min_live}"
            )
        if self.k_w is not None and not (np.isfinite(self.k_w) and self.k_w > 0.0):
            raise ValueError(f"k_w must be finite and > 0 (or None for k1), got {self.k_w}")
        if not np.isfinite(self.omega_dk_x_rps):
            raise ValueError(f"omega_dk_x_rps must be finite, got {self.omega_dk_x_rps}")
        if not (np.isfinite(self.min_lambda_m2) and self.min_lambda_m2 >= 0.0):
            raise ValueError(f"min_lambda_m2 must be finite and >= 0, got {self.min_lambda_m2}")
        if self.v_min_mps is not None and not (
            np.isfinite(self.v_min_mps) and 0.0 < self.v_min_mps < self.airspeed_cmd_mps
        ):
            raise ValueError(
                f"v_min_mps must be finite, > 0 and below airspeed_cmd_mps, got {self.v_min_mps}"
            )
        if not (np.isfinite(self.underspeed_band_mps) and self.underspeed_band_mps > 0.0):
            raise ValueError(
                f"underspeed_band_mps must be finite and > 0, got {self.underspeed_band_mps}"
            )
        if not (np.isfinite(self.airspeed_tau_s) and self.airspeed_tau_s >= 0.0):
            raise ValueError(f"airspeed_tau_s must be finite and >= 0, got {self.airspeed_tau_s}")
        for name in ("k_energy_balance", "k_height_per_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not (np.isfinite(self.height_error_max_m) and self.height_error_max_m > 0.0):
            raise ValueError(
                f"height_error_max_m must be finite and > 0, got {self.height_error_max_m}"
            )
        if self.min_height_m is not None and not np.isfinite(self.min_height_m):
            raise ValueError(f"min_height_m must be finite or None, got {self.min_height_m}")
        # gain_k1 validates mu_star
        attitude.gain_k1(1.0, self.mu_star_rad)

    @property
    def omega_m_max_rps(self) -> float:
        """g tan(phi_max) / V: the airframe's turn rate at its bank limit and commanded airspeed."""
        return self.limits.turn_rate_max_rps(self.airspeed_cmd_mps)

    @property
    def gain(self) -> float:
        """k_w: the configured one, or k1 = sqrt(2) omega_m_max / mu_star (Prop. 2)."""
        if self.k_w is not None:
            return float(self.k_w)
        return attitude.gain_k1(self.omega_m_max_rps, self.mu_star_rad)


@dataclass(frozen=True, slots=True)
class AircraftCommands:
    """The per-aircraft half of a step (`fly_toward`), arrays with a leading batch shape (...)."""

    R_ned_path: np.ndarray
    R_d: np.ndarray
    omega_rps: np.ndarray
    mu_rad: np.ndarray
    delta_rad: np.ndarray
    command: fw.FixedWingCommand


def height_floor(
    m_ned: np.ndarray, pos_ned_m: np.ndarray, min_height_m: float, limits: fw.FixedWingLimits
) -> tuple[np.ndarray, np.ndarray]:
    """An aircraft below `min_height_m` above the origin (-pos_d < min_height_m) is given its
    direction's horizontal part tilted up to the flight-path limit: it keeps seeking
    horizontally and climbs back, whatever L_sigma says about the vertical (a deployment that is
    thin vertically reads the vertical gradient weakly, and turbulence bleeds energy in the
    bank-limited orbit around the source). (N, 3), (N, 3) -> (N, 3), (N,) bool."""
    low = -pos_ned_m[:, 2] < min_height_m  # False for NaN (as NaN -> inf would be)
    if not low.any():
        return m_ned, low
    m = np.array(m_ned, dtype=float)
    h = m[low, :2]
    hn = np.linalg.norm(h, axis=-1, keepdims=True)
    h = np.where(hn > 1e-9, h / np.where(hn > 1e-9, hn, 1.0), np.array([1.0, 0.0]))
    g = limits.gamma_max_rad
    m[low, :2] = np.cos(g) * h
    m[low, 2] = -np.sin(g)
    return m, low


UNDERSPEED_DIVE_RAD = float(np.radians(25.0))
"""At or below v_min the lower flight-path bound is lowered by this (no pull-up while slow)."""
UNDERSPEED_GAMMA_FRACTION = 0.5
"""At or below v_min the flight-path bound is -this x gamma_max: a gentle descent buys speed."""


def energy_gamma_bounds(
    airspeed_mps: np.ndarray,
    load_factor: np.ndarray,
    limits: fw.FixedWingLimits,
    hold: AirspeedHold,
    v_min_mps: float | None,
    band_mps: float = 4.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The pitch half of total-energy control: the flight-path bounds (lo, hi) of this step.

    - Thrust margin: hi <= the climb the thrust left after level flight and the induced drag of
      the present load factor can hold (AirspeedHold.climb_available_rad), so a turn does not
      also ask for a climb the engine cannot give.
    - Underspeed protection (v_min_mps set): from v_min + band down to v_min, hi falls linearly
      from gamma_max to -UNDERSPEED_GAMMA_FRACTION gamma_max and lo from -gamma_max by up to
      UNDERSPEED_DIVE_RAD: speed takes priority over height, and the climb demand, the height
      floor and the flight-path push-back yield (the first two arrive as m_d, bounded here).
    Unknown airspeed or load factor (NaN): that bound does not act. (N,) each.
    """
    g_max = limits.gamma_max_rad
    V = np.asarray(airspeed_mps, dtype=float)
    n = nan_to_num(np.asarray(load_factor, dtype=float), nan=1.0)
    hi = np.minimum(g_max, hold.climb_available_rad(n))
    if v_min_mps is not None:
        s = ((nan_to_num(V, nan=np.inf) - v_min_mps) / band_mps).clip(0.0, 1.0)
        hi = np.minimum(
            hi, -UNDERSPEED_GAMMA_FRACTION * g_max + s * (1.0 + UNDERSPEED_GAMMA_FRACTION) * g_max
        )
        # speed priority also below: an aircraft pushed under the flight-path limit (a
        # downdraft) is not pulled back up while it is slow
        lo = -g_max - (1.0 - s) * UNDERSPEED_DIVE_RAD
    else:
        lo = np.full(np.shape(hi), -g_max)
    return lo, np.maximum(hi, lo)


def hold_course_direction(R_ned_path: np.ndarray, R_ned_frd: np.ndarray) -> np.ndarray:
    """The horizontal course of each aircraft as a unit vector, (..., 3, 3) x2 -> (..., 3).

    From the path's x axis; when that is vertical, from the body x axis; north when both are.
    """
    x = np.asarray(R_ned_path, dtype=float)[..., :, 0] * np.array([1.0, 1.0, 0.0])
    xb = np.asarray(R_ned_frd, dtype=float)[..., :, 0] * np.array([1.0, 1.0, 0.0])
    nx, nb = np.linalg.norm(x, axis=-1), np.linalg.norm(xb, axis=-1)
    north = np.broadcast_to(np.array([1.0, 0.0, 0.0]), x.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        h = np.where(
            (nx > pf.VERTICAL_TOL)[..., None],
            x / np.where(nx > 0, nx, 1.0)[..., None],
            np.where(
                (nb > pf.VERTICAL_TOL)[..., None], xb / np.where(nb > 0, nb, 1.0)[..., None], north
            ),
        )
    return h


def fly_toward(
    m_d_ned: np.ndarray,
    vel_ned_mps: np.ndarray,
    R_ned_frd: np.ndarray,
    k_w: float,
    limits: fw.FixedWingLimits | None = None,
    *,
    feedforward: str = "adjoint",
    omega_dk_x_rps: float = 0.0,
    desired_roll: str = "aircraft_turn",
    turn: str = "coordinated",
    airspeed_mps: np.ndarray | None = None,
    attitude_form: bool = True,
    wind_ned_mps: np.ndarray | None = None,
    gamma_bounds_rad: tuple[np.ndarray, np.ndarray] | None = None,
    turn_side: np.ndarray | float | None = None,
    pitch_max_rad: np.ndarray | float | None = None,
    gamma_offset_rad: np.ndarray | float | None = None,
) -> AircraftCommands:
    """Per aircraft: R_path, R_d = desired_path_attitude(m_d), the paper's omega, the conversion.

    (..., 3), (..., 3), (..., 3, 3) -> AircraftCommands of batch shape (...). Pure; row i depends
    on row i only. Rows the conversion finds invalid get NaN mu, delta and omega. airspeed_mps
    (...) goes to the conversion (the stall envelope of `FixedWingLimits.n_ref_airspeed_mps`);
    so does `attitude_form` (False: no ArduPilot form, see fixed_wing.rate_setpoint), and so do
    `wind_ned_mps` (the air-relative conversion) and `gamma_bounds_rad` (energy control).
    The law's R is the track frame of the ground velocity (the source is fixed to the earth); a
    row whose ground speed is below path_frame.MIN_SPEED_MPS (a head wind equal to the airspeed)
    takes its air-relative velocity as the track instead, when that is usable.
    """
    lim = fw.FixedWingLimits() if limits is None else limits
    m = np.asarray(m_d_ned, dtype=float)
    v = np.asarray(vel_ned_mps, dtype=float)
    R = np.asarray(R_ned_frd, dtype=float)
    lead = v.shape[:-1]
    if vec.all_finite(v, R, m):  # then only a zero m_d makes a row invalid
        ok = vec.norm2(m) > 0.0
    else:
        finite_m = np.isfinite(m)
        ok = (
            _all_last(np.isfinite(v))
            & _all_last(np.isfinite(R).reshape(R.shape[:-2] + (9,)))
            & _all_last(finite_m)
            & (vec.norm2(m if finite_m.all() else np.where(finite_m, m, 0.0)) > 0.0)
        )
    all_ok = bool(ok.all())  # (each np.where below is skipped when it would select every row)
    if all_ok:
        v_s, R_s, m_s = v, R, m
    else:
        v_s = np.where(ok[..., None], v, 0.0)
        R_s = np.where(ok[..., None, None], R, np.eye(3))
        m_s = np.where(ok[..., None], m, np.array([1.0, 0.0, 0.0]))
    if wind_ned_mps is not None:
        wd = np.asarray(wind_ned_mps, dtype=float)
        v_air = v_s - np.where(np.isfinite(wd), wd, 0.0)
        slow = (vec.norm2(v_s) < pf.MIN_SPEED_MPS) & (vec.norm2(v_air) >= pf.MIN_SPEED_MPS)
        if slow.any():
            v_s = np.where(slow[..., None], v_air, v_s)
            v = np.where(slow[..., None], v_air, v)
            wind_ned_mps = np.where(slow[..., None], 0.0, wd)
            all_ok = False
    R_path, fallback, speed = pf.path_frame_speed(v_s, R_s)
    # the path's wings-level frame, for the bank of R_d and for the conversion (computed once)
    W_path = pf.path_wings_level(R_path.reshape(-1, 3, 3)) if all_ok else None
    if desired_roll == "transported":
        # R_d: the path frame turned onto the target (m_d, or near delta = pi the turn-round
        # target on the swarm's side; each aircraft's own smallest-turn side without one)
        side = turn_side
        if side is None:
            side = np.where(turn_side_votes(R_path[..., :, 0], m_s) < 0.0, -1.0, 1.0)
        R_d = pf.transported_attitude(pf.turn_target(m_s, R_path, side), R_path)
    elif desired_roll == "aircraft_turn":
        # W(target) Rx(phi): the wings-level R_d, with the swarm's turn-round target near pi
        side = turn_side
        if side is None:
            side = np.where(turn_side_votes(R_path[..., :, 0], m_s) < 0.0, -1.0, 1.0)
        R_d = pf.desired_path_attitude(
            pf.turn_target(m_s, R_path, side), R_path, roll="aircraft", W_path=W_path
        )
    else:
        R_d = pf.desired_path_attitude(m_s, R_path, roll=desired_roll, W_path=W_path)
    omega_dk = None
    if omega_dk_x_rps != 0.0:
        omega_dk = np.broadcast_to(np.array([omega_dk_x_rps, 0.0, 0.0]), lead + (3,))
    omega, _, R_e = attitude.omega_control_with_error(R_path, R_d, k_w, omega_dk, feedforward)
    # attitude.alignment_errors(R_path, R_d), on the R_e the law already formed
    mu = so3.rotation_angle(R_e)
    m_unit = m_s / vec.norm2(m_s)[..., None]
    delta = np.arccos(vec.dot(R_path[..., :, 0], m_unit).clip(-1.0, 1.0))
    if all_ok:  # invalid rows stay invalid in the conversion
        cmd = fw.rate_setpoint(
            omega, v, R_s, lim, turn=turn, path=(R_path, fallback, W_path, speed),
            airspeed_mps=airspeed_mps,
            attitude_form=attitude_form, wind_ned_mps=wind_ned_mps,
            gamma_bounds_rad=gamma_bounds_rad, pitch_max_rad=pitch_max_rad,
            gamma_offset_rad=gamma_offset_rad,
        )  # fmt: skip
    else:
        w_in = np.where(ok[..., None], omega, np.nan)
        cmd = fw.rate_setpoint(
            w_in, np.where(ok[..., None], v, np.nan), R_s, lim, turn=turn,
            airspeed_mps=airspeed_mps, attitude_form=attitude_form,
            wind_ned_mps=wind_ned_mps, gamma_bounds_rad=gamma_bounds_rad,
            pitch_max_rad=pitch_max_rad, gamma_offset_rad=gamma_offset_rad,
        )  # fmt: skip
    good = cmd.valid
    if not good.all():
        omega = np.where(good[..., None], omega, np.nan)
        mu = np.where(good, mu, np.nan)
        delta = np.where(good, delta, np.nan)
    return AircraftCommands(
        R_ned_path=R_path,
        R_d=R_d,
        omega_rps=omega,
        mu_rad=mu,
        delta_rad=delta,
        command=cmd,
    )


_all_last = functools.partial(np.logical_and.reduce, axis=-1)


@dataclass(frozen=True, slots=True)
class CoordinatorOutput:
    """One step's result: what to send and what a logger wants. N = n_aircraft.

    Setpoint arrays (rate_frd_rps, thrust, quat_wxyz, roll/pitch commands) are finite in every row
    (quat_wxyz and roll/pitch: unless `CoordinatorConfig.attitude_form` is False, see there);
    only rows where `commanded` is True may be sent. Diagnostic per-aircraft arrays (mu, delta,
    omega, ...) are NaN where not commanded; swarm numbers are NaN when not computable (no aircraft
    in the estimate).
    """

    t_s: float
    status: SwarmStatus
    hold_course: bool  # the central estimate's (estimator "consensus": see hold_each)
    live: np.ndarray  # (N,) bool: heard (finite) within timeout_s
    in_estimate: np.ndarray  # (N,) bool: live with a finite reading
    commanded: np.ndarray  # (N,) bool: gets a setpoint
    joined: tuple[int, ...]
    left: tuple[int, ...]
    n_live: int
    n_estimate: int
    centroid_ned_m: np.ndarray  # (3,)
    lambda_min_m2: float
    l_sigma: np.ndarray  # (3,)
    l_sigma_norm: float
    m_d_ned: np.ndarray  # (3,) the swarm's m_d (NaN in hold)
    m_d_each_ned: np.ndarray  # (N, 3) the direction each aircraft was given
    sigma: np.ndarray  # (N,) readings used (NaN where none)
    R_d: np.ndarray  # (N, 3, 3)
    mu_rad: np.ndarray  # (N,)
    delta_rad: np.ndarray  # (N,)
    omega_rps: np.ndarray  # (N, 3) the paper's omega in path axes
    rate_frd_rps: np.ndarray  # (N, 3)
    thrust: np.ndarray  # (N,)
    quat_wxyz: np.ndarray  # (N, 4)
    roll_cmd_rad: np.ndarray  # (N,)
    pitch_cmd_rad: np.ndarray  # (N,)
    bank_cmd_rad: np.ndarray  # (N,)
    load_factor: np.ndarray  # (N,)
    gamma_rad: np.ndarray  # (N,)
    gamma_limited: np.ndarray  # (N,) bool
    bank_limited: np.ndarray
    load_limited: np.ndarray
    rate_limited: np.ndarray
    floor_active: np.ndarray  # (N,) bool: below min_height_m, climbing back
    k_w: float
    k2: float
    D0_m: float
    lambda_min_P0_m2: float
    fixed_wing: fw.FixedWingCommand
    turn_side: float = 0.0  # the swarm's turn-round side this step: +1 right, -1 left, 0 none
    # estimator "consensus" only (None / NaN with the central one): each aircraft's own estimate
    m_d_estimate_ned: np.ndarray | None = None  # (N, 3) each aircraft's m_d_i (NaN: none usable)
    hold_each: np.ndarray | None = None  # (N,) bool: this aircraft holds its course
    m_d_spread_rad: float = float("nan")  # the largest angle between two aircraft's m_d_i
    graph_connected: bool | None = None  # the estimate's aircraft formed one component
    n_components: int = 0  # components of the communication graph among them
    # what was flown this step: the commanded aircraft following an ascent direction whose m_d
    # was the compensated form, and those whose m_d was the paper's (holding aircraft: neither)
    n_compensated: int = 0
    n_paper: int = 0

    def __post_init__(self) -> None:
        n = np.shape(self.live)[0]
        shapes = _OUTPUT_SHAPES.get(n)
        if shapes is None:
            shapes = _OUTPUT_SHAPES[n] = self._shapes(n)
        for name, shape in shapes:
            value = getattr(self, name)
            if type(value) is not np.ndarray:
                value = np.asarray(value)
                object.__setattr__(self, name, value)
            if value.shape != shape:
                raise ValueError(
                    f"CoordinatorOutput.{name} must have shape {shape}, got {value.shape}"
                )
            value.setflags(write=False)
        np.asarray(self.live).setflags(write=False)

    @staticmethod
    def _shapes(n: int) -> tuple[tuple[str, tuple[int, ...]], ...]:
        """(field, shape) of every checked array field for N = n (kept per n in _OUTPUT_SHAPES)."""
        shapes = {
            "in_estimate": (n,),
            "commanded": (n,),
            "centroid_ned_m": (3,),
            "l_sigma": (3,),
            "m_d_ned": (3,),
            "m_d_each_ned": (n, 3),
            "sigma": (n,),
            "R_d": (n, 3, 3),
            "mu_rad": (n,),
            "delta_rad": (n,),
            "omega_rps": (n, 3),
            "rate_frd_rps": (n, 3),
            "thrust": (n,),
            "quat_wxyz": (n, 4),
            "roll_cmd_rad": (n,),
            "pitch_cmd_rad": (n,),
            "bank_cmd_rad": (n,),
            "load_factor": (n,),
            "gamma_rad": (n,),
            "gamma_limited": (n,),
            "bank_limited": (n,),
            "load_limited": (n,),
            "rate_limited": (n,),
            "floor_active": (n,),
        }
        return tuple(shapes.items())


_OUTPUT_SHAPES: dict[int, tuple[tuple[str, tuple[int, ...]], ...]] = {}
"""CoordinatorOutput._shapes by N, formed once per swarm size."""
_LOCAL = ("m_each", "compensated_each")
"""Keys of Coordinator._consensus_estimate's result used in `step` only, not output fields."""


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


class _Directions(NamedTuple):
    """Each aircraft's m_d and what the law flies it with (Coordinator._directions)."""

    v: np.ndarray
    R: np.ndarray
    dist: dict | None
    m_each: np.ndarray
    floor: np.ndarray


class Coordinator:
    """Stateful face of the swarm computation: `report` what was heard, `step` for setpoints."""

    def __init__(self, config: CoordinatorConfig, mesh: consensus.Mesh | None = None) -> None:
        """`mesh` (controllers.consensus.Mesh) is the communication graph that estimator
        "consensus" averages over; it is required then, and unused by "central"."""
        if config.estimator == "consensus" and mesh is None:
            raise ValueError("estimator 'consensus' needs a mesh (controllers.consensus.Mesh)")
        self.config = config
        self._gain = config.gain  # k_w of every step (the config is frozen)
        self.mesh = mesh
        self._was_connected: bool | None = None
        self._warned_split = False
        # estimator "consensus": each aircraft's last usable estimate of the swarm's centroid,
        # where it flies back to when its neighbours are lost (its rally point)
        self._c_last = np.full((int(config.n_aircraft), 3), np.nan)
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
        self._last_step_t_s: float | None = None
        self._hold = AirspeedHold(n, config.airspeed_gains)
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
        if isinstance(index, (int, np.integer)) and not isinstance(index, bool):
            if self._report_one(t_s, int(index), pos_ned_m, vel_ned_mps, R_ned_frd,
                                airspeed_mps, sigma):  # fmt: skip
                return
        if idx.dtype.kind not in "iu" or idx.ndim != 1:
            raise ValueError(f"index must be an int or a 1-D array of ints, got {index!r}")
        if np.any((idx < 0) | (idx >= self._n)):
            raise ValueError(f"aircraft index {idx.tolist()} outside 0..{self._n - 1}")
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

    def _swarm_turn_side(self, m_each: np.ndarray, mask: np.ndarray, hold: bool):
        """One turn-round side for the whole swarm (None: each aircraft its own smallest turn).

        Chosen when a commanded aircraft's delta first passes path_frame.TURN_BLEND_RAD[0], as
        the side most of those aircraft would turn to (the sum of their votes; right on a tie),
        and kept until every commanded aircraft is within TURN_RELEASE_RAD of its m_d."""
        if hold or not mask.any():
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
        dirs = self._directions(t_s, est.m_d, hold, sigma, in_est, roll.commandable)
        speed = self._airspeed_flown(dt_s, roll.joined_mask)
        if dirs.dist is None:
            side = self._swarm_turn_side(dirs.m_each, roll.commandable & ~dirs.floor, hold)
        else:  # the aircraft that follow their own m_d_i vote
            followers = roll.commandable & ~dirs.floor & ~dirs.dist["hold_each"]
            side = self._swarm_turn_side(dirs.m_each, followers, False)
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
            pitch_max_rad=None
            if cfg.alpha_limit_rad is None
            else np.maximum(bounds[1], 0.0) + cfg.alpha_limit_rad,
        )
        commanded = roll.commandable & ac.command.valid
        n_following, n_comp = self._count_ascent(commanded, hold, est.compensated, dirs.dist)
        thrust = self._thrust(dt_s, speed, ac.command, commanded, balance)
        return self._output(
            t_s, roll, sigma, in_est, est, hold, dirs, ac, commanded, thrust, n_following, n_comp
        )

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
        status = SwarmStatus.OK
        compensated = False  # the m_d of this step is the compensated form (counted, below)
        if n_est == self._n:  # every aircraft in the estimate: nothing to mask
            centroid, x_dep, _, ev, L, m_ascent = source_seeking.swarm_estimate(
                self._pos, sigma, in_est
            )
        elif n_est >= 1:
            p = np.where(in_est[:, None], self._pos, 0.0)
            # centroid, deployment, covariance, eigvalsh, l_sigma, ascent_direction, at once
            centroid, x_dep, _, ev, L, m_ascent = source_seeking.swarm_estimate(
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
        return _SwarmEstimate(n_est, centroid, lam, L, L_norm, m_d, status, compensated)

    def _directions(
        self,
        t_s: float,
        m_d: np.ndarray,
        hold: bool,
        sigma: np.ndarray,
        in_est: np.ndarray,
        commandable: np.ndarray,
    ) -> _Directions:
        """Each aircraft's m_d (the swarm's; its own under estimator "consensus"; its course
        held while the swarm holds), with the height floor, and the velocities and attitudes
        the law flies them with (a row not commandable: NaN velocity, identity attitude)."""
        cfg = self.config
        if commandable.all():  # (the np.where would select every row)
            v, R = self._vel, self._R
        else:
            v = np.where(commandable[:, None], self._vel, np.nan)
            R = np.where(commandable[:, None, None], self._R, np.eye(3))
        dist = None
        if cfg.estimator == "consensus":
            dist = self._consensus_estimate(t_s, in_est, sigma, commandable, R)
            m_each = dist["m_each"]
        elif hold:
            R_path = pf.path_frame(np.where(commandable[:, None], self._vel, 0.0), R)
            m_each = hold_course_direction(R_path, R)
        else:
            m_each = np.empty((self._n, 3))
            m_each[:] = m_d
        floor = np.zeros(self._n, dtype=bool)
        if cfg.min_height_m is not None:
            m_each, floor = height_floor(m_each, self._pos, cfg.min_height_m, cfg.limits)
            floor &= commandable
        return _Directions(v, R, dist, m_each, floor)

    def _airspeed_flown(self, dt_s: float, joined_mask: np.ndarray) -> np.ndarray:
        """The airspeed the energy control flies, low-passed (time constant airspeed_tau_s)."""
        cfg = self.config
        wind = np.where(np.isfinite(self._wind), self._wind, 0.0)
        v_air = self._vel - wind
        speed_now = np.where(np.isfinite(self._airspeed), self._airspeed, vec.norm2(v_air))
        # Energy control flies a low-passed airspeed (time constant airspeed_tau_s): a gust
        # moves the measured airspeed by metres per second for a second or two, and a throttle
        # that answers each gust at full gain sits at its stops (as TECS filters its airspeed).
        a_f = 1.0 if cfg.airspeed_tau_s <= 0.0 else min(1.0, dt_s / cfg.airspeed_tau_s)
        fresh = ~np.isfinite(self._v_filt) | joined_mask
        self._v_filt = np.where(fresh, speed_now, self._v_filt + a_f * (speed_now - self._v_filt))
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
        bounds = energy_gamma_bounds(
            speed, self._n_prev, cfg.limits, self._hold, cfg.v_min_mps, cfg.underspeed_band_mps
        )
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
            offset = climb_back if offset is None else offset + climb_back
        return bounds, balance, offset

    def _count_ascent(
        self, commanded: np.ndarray, hold: bool, compensated: bool, dist: dict | None
    ) -> tuple[int, int]:
        """What was flown, counted (it changes nothing flown): the commanded aircraft that follow
        an ascent direction, and of them those on the compensated form (central: the swarm's
        m_d; consensus: each its own)."""
        if dist is None:
            following = commanded if not hold else np.zeros(self._n, dtype=bool)
            n_following = int(np.count_nonzero(following))
            n_comp = n_following if compensated else 0
        else:
            following = commanded & ~dist["hold_each"]
            n_following = int(np.count_nonzero(following))
            n_comp = int(np.count_nonzero(following & dist["compensated_each"]))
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
        """The thrust of the airspeed hold (the trim thrust where not commanded)."""
        cfg = self.config
        g_max = cfg.limits.gamma_max_rad
        # Throttle: the total energy rate (commanded flight path, induced drag, speed error).
        # The flight path fed forward stays within +-gamma_max, and is never a descent while
        # the aircraft is slow (underspeed lowers the flight-path bounds to buy speed; the
        # throttle must not follow them down). The energy balance's part of the flight path is
        # speed traded for height: it costs no thrust and is not fed forward.
        gamma_ff = cmd.gamma_cmd_rad if balance is None else cmd.gamma_cmd_rad - balance
        gamma_ff = gamma_ff.clip(-g_max, g_max)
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
        if not commanded.all():
            thrust = np.where(commanded, thrust, cfg.airspeed_gains.trim_thrust)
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
        cmd, dist = ac.command, dirs.dist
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
            **({} if dist is None else {k: v for k, v in dist.items() if k not in _LOCAL}),
        )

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

    def _consensus_estimate(
        self,
        t_s: float,
        in_est: np.ndarray,
        sigma: np.ndarray,
        commandable: np.ndarray,
        R: np.ndarray,
    ) -> dict:
        """Estimator "consensus": each aircraft's m_d_i from K rounds of Metropolis consensus on
        the mesh's graph among the aircraft in the estimate (controllers/consensus.py).

        Aircraft i follows its m_d_i when its estimate is usable (a non-degenerate weighted
        deployment with an ascent direction) and at least min_live aircraft reach it within
        the K rounds. Otherwise it flies back toward the last centroid it estimated (where the
        swarm was when it last heard enough of it: it circles there until it rejoins), or, with
        no estimate yet, holds its course, as the whole swarm does under the central estimator
        (and an aircraft outside the estimate always holds)."""
        cfg = self.config
        K = int(cfg.consensus_rounds)
        adj = np.asarray(self.mesh.graph(t_s, self._pos, in_est), dtype=bool)
        adj = adj & in_est[:, None] & in_est[None, :]
        W = consensus.metropolis_weights(adj)
        z0 = consensus.local_moments(
            np.where(in_est[:, None], self._pos, 0.0), np.where(in_est, sigma, 0.0)
        )
        z = consensus.consensus_rounds(z0, W, K)
        reach = consensus.reach_counts(W, K)
        c_est, _, _, _, m_est, usable = consensus.estimates(
            z,
            cfg.min_lambda_m2,
            cfg.rel_lambda,
            ascent=cfg.ascent,
            compensate=reach >= source_seeking.MIN_COMPENSATED_ROBOTS,
        )
        ok = in_est & usable & (reach >= cfg.min_live)
        m_est = np.where(ok[:, None], m_est, np.nan)
        self._c_last = np.where(ok[:, None], c_est, self._c_last)
        R_path = pf.path_frame(np.where(commandable[:, None], self._vel, 0.0), R)
        # an aircraft that lost its neighbours flies back toward its last estimate of the
        # centroid (it circles there until it hears enough of the swarm again); one that never
        # had an estimate holds its course
        back = self._c_last - self._pos
        back_n = np.linalg.norm(back, axis=-1)
        rally = ~ok & np.isfinite(back_n) & (back_n > REJOIN_MIN_M)
        with np.errstate(invalid="ignore", divide="ignore"):
            toward = back / back_n[:, None]
        m_each = np.where(
            ok[:, None], m_est, np.where(rally[:, None], toward, hold_course_direction(R_path, R))
        )
        # the aircraft whose own m_d_i is the compensated form (usable, and 6 reach it)
        compensated_each = ok & (reach >= source_seeking.MIN_COMPENSATED_ROBOTS)
        if cfg.ascent != "compensated":
            compensated_each = np.zeros_like(ok)
        labels = consensus.components(adj)
        n_comp = len(np.unique(labels[in_est]))
        connected = n_comp <= 1
        if not connected and not self._warned_split and np.sum(in_est) > 1:
            # once per run: a graph that splits and joins again is counted, not logged each time
            log.warning(
                "the communication graph is not connected at t = %.2f s (%d components): the "
                "comm range is too short for the swarm, or links were lost", t_s, n_comp,
            )  # fmt: skip
            self._warned_split = True
        elif connected and self._was_connected is False:
            log.info("the communication graph is connected again at t = %.2f s", t_s)
        self._was_connected = connected
        return dict(
            m_each=m_each,
            compensated_each=compensated_each,
            m_d_estimate_ned=m_est,
            hold_each=~ok,
            m_d_spread_rad=consensus.max_pairwise_angle(m_est, ok & commandable),
            graph_connected=connected,
            n_components=int(n_comp),
        )


__all__ = [
    "ESTIMATORS",
    "FIELD_MODES",
    "AircraftCommands",
    "Coordinator",
    "CoordinatorConfig",
    "CoordinatorOutput",
    "SwarmStatus",
    "fly_toward",
    "hold_course_direction",
]
