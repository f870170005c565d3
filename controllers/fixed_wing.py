"""The fixed-wing adaptation (DESIGN.md section 6): the paper's omega on the path frame -> rates.

A fixed-wing aircraft moves along its velocity and turns its velocity only by banking its lift.
So the paper's attitude R is the *path frame* R_ned_path = [x_P y_P z_P] (controllers.path_frame):

    x_P = v_ned / |v_ned|,  z_P = body z made orthogonal to x_P,  y_P = z_P x x_P.

The lift acts along -z_P ("up" in FRD), whatever alpha and beta are. The conversion, per aircraft:

1. omega = (omega_x, omega_y, omega_z) from the paper's law with R = R_ned_path (path axes). The
   commanded turn of the path is Omega_perp = R_ned_path [0, omega_y, omega_z] and the acceleration
   it needs is a_cmd = V Omega_perp x x_P = V (omega_z y_P - omega_y z_P).
2. Flight-path angle: the part of a_cmd along e_g (the upward normal of the path in its vertical
   plane, so gamma_dot = a_g / V) is bounded to [V k_gamma (-gamma_max - gamma),
   V k_gamma (gamma_max - gamma)]: an aircraft beyond the limit is pushed back at rate k_gamma.
3. Lift L = a_cmd - g (its part orthogonal to x_P), in the wings-level path frame W = [x_P e_h
   -e_g] (e_h the horizontal right-hand normal): L_h = a_h, L_g = a_g + g cos(gamma). The commanded
   bank is phi_c = atan2(L_h, |L_g|), the bank about x_P from W to the desired lift direction
   (a downward lift request is flown as a push-over at low load factor, never inverted);
   |phi_c| <= phi_max; the load factor n = max(L_g, 0) / (g cos phi_c), which keeps the vertical
   part of the lift when the bank is limited, then n in [n_min, n_max].
4. The roll channel replaces the paper's omega_x: roll_rate = k_bank wrap(phi_c - phi) about x_P,
   plus the roll of W itself (-chi_dot sin(gamma)), so that a steady climbing turn holds its bank.
5. Body rates: rate_frd = R_ned_frd^T (Omega_turn + roll_rate x_P), each axis limited.

Which path turn Omega_turn the rates carry (`turn`):
- "coordinated" (default): the turn that the *current* bank makes when the lift keeps the
  commanded vertical part, a = n_now g (-z_P) + g_perp with n_now g cos(phi) = L_g (limited to
  [n_min, n_max]). The yaw rate is then always the coordinated one, and the heading follows the
  bank as it rolls in; in steady flight (phi = phi_c) it equals "commanded".
- "commanded": DESIGN.md section 6 step 4 literally, Omega_turn = x_P x a_cmd / V with a_cmd after
  the limits. While the bank is still rolling in this asks the rate loop for a flat (skidding) yaw.

The ArduPilot form of the same computation is the attitude W Ry(gamma_c - gamma) Rx(phi_c)
(R_ned_path^T R_ned_frd): the commanded bank, the flight path gamma_c = gamma + a_g / (V k_gamma)
(within +-gamma_max) and the aircraft's present alpha and beta.

`rate_setpoint` takes any leading batch shape (..., 3) / (..., 3, 3) and has no loop over
aircraft. Rows with non-finite input, a non-rotation attitude or an absurd speed are flagged
`valid = False` and get zero rates; no output is ever NaN. The thrust that holds the airspeed is
controllers.airspeed_hold's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from controllers import so3, vec
from controllers.path_frame import (
    MIN_SPEED_MPS,
    PATH_LOW_SPEED,
    PATH_OK,
    path_frame_rows,
    path_wings_level,
)
from controllers.types import G_MPS2
from controllers.vec import (
    as_matrices,
    as_vectors,
    clip,
    cross,
    dot,
    finite_rows,
    nan_to_num,
    norm,
    norm2,
    per_row,
    rot_x,
    rot_y,
    wrap,
)

MAX_SPEED_MPS = 1.0e4
"""A speed above this is not an aircraft's: the row is invalid."""
_MAX_SPEED_BELOW = MAX_SPEED_MPS * (1.0 - 1e-9)

ROTATION_TOL = 1e-6
"""R_ned_frd must be a rotation to within this (R^T R = I, det R = 1)."""

OMEGA_SANE_RPS = 1.0e3
"""|omega| above this is scaled down to it (direction kept): every limit saturates long before."""
_OMEGA_SANE_BELOW = OMEGA_SANE_RPS * (1.0 - 1e-9)

COS_BANK_MIN = float(np.cos(np.radians(85.0)))
"""In "coordinated" turns a bank beyond 85 deg (cos below this) holds n_min: no vertical lift."""

COS_GAMMA_FF_MIN = float(np.cos(np.radians(80.0)))
"""The bank-frame roll feed-forward -chi_dot sin(gamma) is dropped when cos(gamma) is below this."""

TURN_MODES = ("coordinated", "commanded")
"""The values of `rate_setpoint(..., turn=...)`."""


@dataclass(frozen=True, slots=True)
class FixedWingLimits:
    """Limits and the two tracking gains of the conversion. Angles in rad, rates in rad/s.

    Defaults are for JSBSim's c172x at 30 m/s near 3000 ft (measured with JSBSim's own trim):
    - gamma_max 5 deg: at 30 m/s the c172x holds a 6 deg climb at full throttle (trim fails at
      6.5 deg) and glides at about -3.5 deg near idle, so +-5 deg is what constant airspeed can
      follow; steeper paths trade airspeed.
    - phi_max 40 deg: turn rate g tan(phi_max) / V = 0.27 rad/s at 30 m/s (radius 110 m), load
      factor 1.31 in the level turn.
    - n in [0.5, 1.8]: the c172x trims down to about 21-22 m/s, so at 30 m/s it stalls near
      (30/21)^2 = 2.0 g; 1.8 keeps a margin and covers the 1.31 g bank-limit turn plus a pull-up.
    - body rates (0.8, 0.5, 0.5) rad/s (roll, pitch, yaw): a light aircraft's roll rate at low
      speed, and pitch and yaw rates well above what the turns need (0.27 rad/s).
    - k_gamma 1/s: the flight-path push-back (time constant 1 s).
    - k_bank 2/s: the bank tracking (time constant 0.5 s, as PX4's FW_R_TC 0.4 s order).
    - n_ref_airspeed_mps (None: off): the stall envelope. When set and the caller gives the
      airspeed V_a, the load factor is also limited to n_max (V_a / n_ref_airspeed)^2 (lift at a
      fixed alpha goes with V_a^2), and when that limit binds the bank is reduced so that the
      vertical part of the lift is kept: the turn gives way, not the height. Without it a slow
      aircraft in a bank-limited turn is pulled past the stall (JSBSim's c172x stalls at alpha
      0.36 rad and keeps its post-stall lift, CL about 0.85, until alpha is back below 0.09 rad).
    - alpha_max_rad (None: off): the angle-of-attack limit. The estimate is the angle of the
      air-relative velocity in the body x-z plane, atan2(w, u) with (u, v, w) = R^T (v_ned -
      wind); above the limit the pitch rate is lowered by k_alpha (alpha - alpha_max), so a body
      rate that the lift cannot follow (a slow aircraft asked to turn or climb) does not pitch
      the wing past the stall.
    - k_alpha_per_s 2/s: the pitch-down rate per rad of alpha beyond the limit.
    """

    gamma_max_rad: float = float(np.radians(5.0))
    phi_max_rad: float = float(np.radians(40.0))
    n_min: float = 0.5
    n_max: float = 1.8
    max_rate_frd_rps: tuple[float, float, float] = (0.8, 0.5, 0.5)
    k_gamma_per_s: float = 1.0
    k_bank_per_s: float = 2.0
    n_ref_airspeed_mps: float | None = None
    alpha_max_rad: float | None = None
    k_alpha_per_s: float = 2.0

    def __post_init__(self) -> None:
        def positive(name: str, value: float) -> None:
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"FixedWingLimits.{name} must be finite and > 0, got {value}")

        rates = tuple(float(v) for v in np.asarray(self.max_rate_frd_rps, dtype=float).ravel())
        if len(rates) != 3:
            raise ValueError(f"FixedWingLimits.max_rate_frd_rps needs 3 values, got {rates}")
        for i, r in enumerate(rates):
            positive(f"max_rate_frd_rps[{i}]", r)
        object.__setattr__(self, "max_rate_frd_rps", rates)
        positive("k_gamma_per_s", self.k_gamma_per_s)
        positive("k_bank_per_s", self.k_bank_per_s)
        positive("k_alpha_per_s", self.k_alpha_per_s)
        if self.alpha_max_rad is not None and not (
            np.isfinite(self.alpha_max_rad) and 0.0 < self.alpha_max_rad < np.pi / 2
        ):
            raise ValueError(
                f"FixedWingLimits.alpha_max_rad must be in (0, pi/2) or None, got "
                f"{self.alpha_max_rad}"
            )
        if self.n_ref_airspeed_mps is not None:
            positive("n_ref_airspeed_mps", self.n_ref_airspeed_mps)
        if not (np.isfinite(self.gamma_max_rad) and 0.0 < self.gamma_max_rad < np.pi / 2):
            raise ValueError(
                f"FixedWingLimits.gamma_max_rad must be in (0, pi/2), got {self.gamma_max_rad}"
            )
        if not (np.isfinite(self.phi_max_rad) and 0.0 < self.phi_max_rad < np.pi / 2):
            raise ValueError(
                f"FixedWingLimits.phi_max_rad must be in (0, pi/2), got {self.phi_max_rad}"
            )
        if not (np.isfinite(self.n_min) and np.isfinite(self.n_max)):
            raise ValueError(f"load factor limits must be finite, got {self.n_min}, {self.n_max}")
        if not 0.0 <= self.n_min < 1.0:
            raise ValueError(f"FixedWingLimits.n_min must be in [0, 1), got {self.n_min}")
        if not self.n_max * np.cos(self.phi_max_rad) > 1.0:
            raise ValueError(
                f"n_max = {self.n_max} cannot hold a level turn at phi_max = "
                f"{np.degrees(self.phi_max_rad):.1f} deg (needs n_max > 1 / cos(phi_max) = "
                f"{1.0 / np.cos(self.phi_max_rad):.3f})"
            )

    def turn_rate_max_rps(self, speed_mps: float) -> float:
        """Level turn rate at the bank limit, g tan(phi_max) / V: the airframe's omega_m_max."""
        if not (np.isfinite(speed_mps) and speed_mps > 0.0):
            raise ValueError(f"speed must be finite and > 0, got {speed_mps}")
        return float(G_MPS2 * np.tan(self.phi_max_rad) / speed_mps)


# rate_setpoint calls these reductions directly, as controllers.vec does (the same bits).
_max_reduce = np.maximum.reduce
_or_reduce = np.logical_or.reduce
_G_NED = np.array([0.0, 0.0, G_MPS2])
_I3 = np.eye(3)
_I3.setflags(write=False)

_COMMAND_TAILS = {
    "rate_frd_rps": (3,),
    "quat_wxyz": (4,),
    "a_cmd_ned_mps2": (3,),
    "a_turn_ned_mps2": (3,),
    "turn_rate_ned_rps": (3,),
    "R_ned_path": (3, 3),
}
"""FixedWingCommand fields with trailing axes after the batch shape."""


@dataclass(frozen=True, slots=True)
class FixedWingCommand:
    """One conversion's result; every array has the batch shape (...) of the inputs.

    - valid: the row's input was usable (finite, R a rotation, speed sane); otherwise its rates are
      zero, its bank and load factor 0 and 1, and its quaternion the identity.
    - rate_frd_rps (..., 3): the body-rate setpoint (PX4), after the body-rate limits.
    - quat_wxyz (..., 4), roll_cmd_rad, pitch_cmd_rad: the attitude target (ArduPilot), Euler ZYX.
    - bank_rad / bank_cmd_rad: present and commanded bank of the path frame about x_P.
    - load_factor: commanded n after the limits; load_factor_now: the n behind the rates.
    - a_cmd_ned_mps2 (..., 3): the commanded path acceleration after the limits (orthogonal to
      x_P); a_turn_ned_mps2: the acceleration whose turn the rates carry (see `turn`).
    - turn_rate_ned_rps (..., 3): Omega_turn; roll_rate_rps: the roll rate about x_P.
    - gamma_rad / gamma_cmd_rad: present and commanded flight-path angle.
    - gamma_limited, bank_limited, load_limited, rate_limited: which limits acted on this row.
    - path_fallback: PATH_OK, PATH_LOW_SPEED or PATH_BODY_Z_ALONG_VELOCITY (controllers.path_frame),
      of the track frame (the ground velocity's).
    - alpha_rad: the angle-of-attack estimate atan2(w, u) of the air-relative velocity in body
      axes; alpha_limited: the alpha limit lowered the pitch rate.
    - airspeed_est_mps: |v_ned - wind|, the speed the kinematics used (the ground speed without a
      wind estimate); air_fallback: a wind estimate was given but unusable (not finite, or the
      air-relative speed below path_frame.MIN_SPEED_MPS: wind equal to the ground velocity), so
      the track frame stood in for the air-relative one.
    """

    valid: np.ndarray
    rate_frd_rps: np.ndarray
    quat_wxyz: np.ndarray
    roll_cmd_rad: np.ndarray
    pitch_cmd_rad: np.ndarray
    bank_rad: np.ndarray
    bank_cmd_rad: np.ndarray
    load_factor: np.ndarray
    load_factor_now: np.ndarray
    a_cmd_ned_mps2: np.ndarray
    a_turn_ned_mps2: np.ndarray
    turn_rate_ned_rps: np.ndarray
    roll_rate_rps: np.ndarray
    gamma_rad: np.ndarray
    gamma_cmd_rad: np.ndarray
    speed_mps: np.ndarray
    R_ned_path: np.ndarray
    gamma_limited: np.ndarray
    bank_limited: np.ndarray
    load_limited: np.ndarray
    rate_limited: np.ndarray
    path_fallback: np.ndarray
    alpha_rad: np.ndarray
    alpha_limited: np.ndarray
    airspeed_est_mps: np.ndarray
    air_fallback: np.ndarray

    def __post_init__(self) -> None:
        lead = np.shape(self.valid)
        for name, tail in _COMMAND_FIELDS:
            value = getattr(self, name)
            if type(value) is not np.ndarray:
                value = np.asarray(value)
                object.__setattr__(self, name, value)
            want = lead + tail if tail else lead
            if value.shape != want:
                raise ValueError(
                    f"FixedWingCommand.{name} must have shape {want}, got {value.shape}"
                )
            value.setflags(write=False)

    @property
    def any_limited(self) -> np.ndarray:
        """True where any limit acted."""
        return (
            self.gamma_limited
            | self.bank_limited
            | self.load_limited
            | self.rate_limited
            | self.alpha_limited
        )


_COMMAND_FIELDS = tuple((name, _COMMAND_TAILS.get(name, ())) for name in FixedWingCommand.__slots__)
"""(field, trailing axes) of every FixedWingCommand field, for its shape checks."""


def rate_setpoint(
    omega_path_rps: np.ndarray,
    vel_ned_mps: np.ndarray,
    R_ned_frd: np.ndarray,
    limits: FixedWingLimits | None = None,
    *,
    turn: str = "coordinated",
    path: tuple[np.ndarray, np.ndarray] | None = None,
    airspeed_mps: np.ndarray | None = None,
    attitude_form: bool = True,
    wind_ned_mps: np.ndarray | None = None,
    gamma_bounds_rad: tuple[np.ndarray, np.ndarray] | None = None,
    pitch_max_rad: np.ndarray | float | None = None,
    gamma_offset_rad: np.ndarray | float | None = None,
) -> FixedWingCommand:
    """The conversion of DESIGN.md section 6, vectorised. (..., 3), (..., 3), (..., 3, 3).

    omega_path_rps is the paper's omega (eq: omega_control_know) computed with R = R_ned_path, in
    path axes; its x part is not used (the roll channel replaces it). See the module docstring.
    `path`: `path_frame.path_frame_fallback(vel_ned_mps, R_ned_frd)` when the caller has it already,
    optionally with a third element, its `path_wings_level` (or None), and a fourth, the speeds
    `path_frame.path_frame_speed` gives with it (|vel_ned_mps| row-wise, controllers.vec.norm);
    they are used (not recomputed) when every row is valid, the speeds when every row is finite.
    `airspeed_mps` (...): the air-relative speed (NaN: unknown, the ground speed stands in). With
    it the stall envelope of `FixedWingLimits.n_ref_airspeed_mps` applies.
    `attitude_form` False skips the ArduPilot form (a caller that sends body rates only): its
    quat_wxyz, roll_cmd_rad and pitch_cmd_rad are then NaN in every row, and nothing else changes.
    `wind_ned_mps` (..., 3): the wind estimate (the velocity of the air). With it the conversion
    is air-relative: the law's turn of the ground track (omega on the track frame of
    vel_ned_mps) is the acceleration a = V_g Omega_perp x x_G; its part orthogonal to the
    air-relative velocity v_a = v - wind is what the lift can give, and the path frame, the
    flight-path angle, the bank, the load factor and the turn rate are those of v_a (a turn rate
    |a| / V_a, so the crab angle enters the rates). A non-finite wind row, or one that leaves
    |v_a| below path_frame.MIN_SPEED_MPS, falls back to the track frame (`air_fallback`).
    `gamma_bounds_rad` (lo, hi), each (...) or scalar: the flight-path bounds of this step in
    place of +-gamma_max (the energy controller's, e.g. underspeed protection), each within
    [-pi/2, pi/2] and in practice near [-gamma_max, gamma_max]: the lower one may go further
    down, to let an aircraft that must gain speed sink with a downdraft instead of pulling up
    against it, and the upper one further up, to let an energy balance fly a speed surplus up.
    `gamma_offset_rad` (...) or scalar: the energy balance's flight-path offset (a speed surplus
    climbs, a deficit descends), added to the law's vertical command as V k_gamma offset before
    the flight-path bounds.
    `pitch_max_rad` (...) or scalar: a pitch-attitude cap. Above it the Euler pitch is brought
    down at k_alpha (pitch - pitch_max) by q -= k e cos(phi), r += k e sin(phi), which lowers
    theta_dot = q cos(phi) - r sin(phi) by k e and leaves psi_dot unchanged. It needs only the
    attitude, so it holds in gusts that no angle-of-attack estimate from the ground velocity
    sees; the caller sets it to the flight-path bound plus the airframe's alpha limit.
    """
    if turn not in TURN_MODES:
        raise ValueError(f"turn must be one of {TURN_MODES}, got {turn!r}")
    lim = FixedWingLimits() if limits is None else limits
    w = as_vectors("omega_path_rps", omega_path_rps)
    lead = w.shape[:-1]
    v = as_vectors("vel_ned_mps", vel_ned_mps)
    if v.shape != w.shape:
        raise ValueError(f"vel_ned_mps must have shape {w.shape}, got {v.shape}")
    R = as_matrices("R_ned_frd", R_ned_frd, lead)
    rows = _usable_rows(w.reshape(-1, 3), v.reshape(-1, 3), R.reshape(-1, 3, 3), path)
    frame = _lift_frame(rows, path, wind_ned_mps, lead)
    fp = _flight_path(frame, lim, lead, gamma_bounds_rad, gamma_offset_rad)
    lift = _bank_and_load(frame, fp.a_g, lim, lead, airspeed_mps)
    turning = _path_turn(turn, frame, lift, lim)
    rates = _body_rates(rows.R, turning.Omega, frame, lim, lead, pitch_max_rad)
    att = _attitude_target(rows.R, frame, fp, lift, turning.V_div, lim, attitude_form)
    return _command(lead, rows, frame, fp, lift, turning, rates, att)


class _Rows(NamedTuple):
    """The input rows flattened to (n, ...); invalid rows hold benign values (zeroed at the end)."""

    w: np.ndarray
    v: np.ndarray
    R: np.ndarray
    speed: np.ndarray
    valid: np.ndarray
    all_valid: bool


def _usable_rows(
    w: np.ndarray, v: np.ndarray, R: np.ndarray, path: tuple[np.ndarray, ...] | None
) -> _Rows:
    """Validity and sanitising: finite, R a rotation, a sane speed; |omega| capped."""
    # (Each np.where below is skipped when it would select every row: the same values.)
    with np.errstate(all="ignore"):
        # a finite sum of every element says every row is finite (an overflowing one: row-wise)
        if vec.all_finite(w, v, R):
            finite, all_finite = np.ones(len(w), dtype=bool), True
        else:
            finite = finite_rows(w, 1) & finite_rows(v, 1) & finite_rows(R, 2)
            all_finite = finite.all()
        Rs = R if all_finite else np.where(finite[:, None, None], R, _I3)
        orth = _max_reduce(np.abs(np.swapaxes(Rs, -1, -2) @ Rs - _I3).reshape(-1, 9), axis=-1)
        is_rot = (orth <= ROTATION_TOL) & (np.abs(np.linalg.det(Rs) - 1.0) <= ROTATION_TOL)
        if all_finite:
            speed = path[3].reshape(-1) if path is not None and len(path) > 3 else norm(v)
        else:
            speed = np.where(finite, norm(np.where(finite[:, None], v, 0.0)), 0.0)
    valid = finite & is_rot & (speed <= MAX_SPEED_MPS)
    all_valid = bool(valid.all())
    if not all_valid:
        w = np.where(valid[:, None], w, 0.0)
        v = np.where(valid[:, None], v, 0.0)
        R = np.where(valid[:, None, None], R, _I3)
        speed = np.where(valid, speed, 0.0)
    # |omega| by the sum of squares first: well below the limit (by far more than the two
    # norms' rounding apart) the scaled norm need not be formed
    if (norm2(w) > _OMEGA_SANE_BELOW).any():
        wn = norm(w)
        if (wn > OMEGA_SANE_RPS).any():
            w = w * np.minimum(1.0, OMEGA_SANE_RPS / np.where(wn > 0.0, wn, 1.0))[:, None]
    return _Rows(w, v, R, speed, valid, all_valid)


class _Frame(NamedTuple):
    """The path frame the lift acts in (the air-relative one with a wind estimate), its angles
    and the law's commanded acceleration in it."""

    Rp: np.ndarray
    W: np.ndarray
    fallback: np.ndarray
    low: np.ndarray
    any_low: bool
    V: np.ndarray
    a: np.ndarray
    v_air: np.ndarray
    air_fallback: np.ndarray
    e_h: np.ndarray
    e_g: np.ndarray
    gamma: np.ndarray
    cos_g: np.ndarray
    bank: np.ndarray


def _lift_frame(
    rows: _Rows,
    path: tuple[np.ndarray, ...] | None,
    wind_ned_mps: np.ndarray | None,
    lead: tuple[int, ...],
) -> _Frame:
    """Steps 1 and 2: the track frame and a_cmd = V Omega_perp x x_P; with a wind estimate the
    air-relative frame and the part of a_cmd orthogonal to the air-relative velocity."""
    w, v, R, speed, valid = rows.w, rows.v, rows.R, rows.speed, rows.valid
    # 1. Track frame (the law's R: ground velocity and body z) and its wings-level frame.
    W = None
    if path is not None and rows.all_valid:
        Rp, fallback = path[0].reshape(-1, 3, 3), path[1].reshape(-1)
        if len(path) > 2:
            W = path[2]
    else:
        Rp, fallback = path_frame_rows(v, speed, R)
    low = fallback == PATH_LOW_SPEED
    V = np.where(low, 0.0, speed) if low.any() else speed
    # 2. Commanded acceleration a_cmd = V Omega_perp x x_P of the law's turn of the track.
    a = V[:, None] * (w[:, 2:3] * Rp[:, :, 1] - w[:, 1:2] * Rp[:, :, 2])
    air_fallback = np.zeros(len(V), dtype=bool)
    v_air = v
    if wind_ned_mps is not None:
        # The air-relative path frame: what the lift, the bank and the turn rate act on.
        wd = per_row(wind_ned_mps, lead + (3,)).reshape(-1, 3)
        with np.errstate(all="ignore"):
            w_fin = finite_rows(wd, 1)
            if w_fin.all() and (norm2(wd) < _MAX_SPEED_BELOW).all():
                wok = w_fin  # every wind well below the limit: the scaled norm is not needed
            else:
                wd_f = np.where(w_fin[:, None], wd, 0.0)
                wok = w_fin & (norm(wd_f) < MAX_SPEED_MPS)
            v_air = v - np.where(wok[:, None], wd, 0.0)
            sa = norm(v_air)
        air_fallback = valid & ~(wok & (sa >= MIN_SPEED_MPS))
        if air_fallback.any():
            v_air = np.where(air_fallback[:, None], v, v_air)
            sa = np.where(air_fallback, speed, sa)
        Rp, fb_air = path_frame_rows(v_air, sa, R)
        W = None
        low = fb_air == PATH_LOW_SPEED
        V = np.where(low, 0.0, sa)
        xa = Rp[:, :, 0]
        a = a - dot(a, xa)[:, None] * xa
    xP, yP = Rp[:, :, 0], Rp[:, :, 1]
    if W is None:
        W = path_wings_level(Rp)
    e_h, e_g = W[:, :, 1], -W[:, :, 2]
    gamma = np.arctan2(-xP[:, 2], np.hypot(xP[:, 0], xP[:, 1]))
    cos_g = np.cos(gamma)
    bank = np.arctan2(-dot(yP, e_g), dot(yP, e_h))
    any_low = bool(low.any())
    return _Frame(
        Rp, W, fallback, low, any_low, V, a, v_air, air_fallback, e_h, e_g, gamma, cos_g, bank
    )


class _FlightPath(NamedTuple):
    """The vertical command a_g after the flight-path bounds [g_lo, g_hi]."""

    a_g: np.ndarray
    g_lo: np.ndarray | float
    g_hi: np.ndarray | float
    gamma_limited: np.ndarray


def _flight_path(
    frame: _Frame,
    lim: FixedWingLimits,
    lead: tuple[int, ...],
    gamma_bounds_rad: tuple[np.ndarray, np.ndarray] | None,
    gamma_offset_rad: np.ndarray | float | None,
) -> _FlightPath:
    """Step 5a: the flight-path angle, with push-back (and the energy balance's offset)."""
    V, gamma = frame.V, frame.gamma
    a_g = dot(frame.a, frame.e_g)
    k_g, g_max = lim.k_gamma_per_s, lim.gamma_max_rad
    if gamma_bounds_rad is None:
        g_lo, g_hi = -g_max, g_max
    else:
        g_lo = nan_to_num(per_row(gamma_bounds_rad[0], lead), nan=-g_max)
        g_hi = nan_to_num(per_row(gamma_bounds_rad[1], lead), nan=g_max)
        g_lo = g_lo.clip(-0.5 * np.pi, g_max)
        g_hi = g_hi.clip(g_lo, 0.5 * np.pi)
    a_g_lo, a_g_hi = V * k_g * (g_lo - gamma), V * k_g * (g_hi - gamma)
    gamma_limited = (a_g < a_g_lo) | (a_g > a_g_hi)
    if gamma_offset_rad is not None:
        off = per_row(gamma_offset_rad, lead)
        a_g = a_g + V * k_g * nan_to_num(off, nan=0.0)
    a_g = clip(a_g, a_g_lo, a_g_hi)
    return _FlightPath(a_g, g_lo, g_hi, gamma_limited)


class _Lift(NamedTuple):
    """The commanded bank and load factor after their limits, and the acceleration they give."""

    phi_c: np.ndarray
    n_c: np.ndarray
    n_hi: np.ndarray | float
    L_g: np.ndarray
    a_g: np.ndarray
    a_cmd: np.ndarray
    bank_limited: np.ndarray
    load_limited: np.ndarray


def _bank_and_load(
    frame: _Frame,
    a_g: np.ndarray,
    lim: FixedWingLimits,
    lead: tuple[int, ...],
    airspeed_mps: np.ndarray | None,
) -> _Lift:
    """Steps 3, 5b and 5c: the lift, the bank and the load factor (with the stall envelope)."""
    g, V, cos_g = G_MPS2, frame.V, frame.cos_g
    a_h = dot(frame.a, frame.e_h)
    L_h, L_g = a_h, a_g + g * cos_g
    phi_raw = np.arctan2(L_h, np.abs(L_g))
    bank_limited = np.abs(phi_raw) > lim.phi_max_rad
    phi_c = clip(phi_raw, -lim.phi_max_rad, lim.phi_max_rad)
    cos_phi_c = np.cos(phi_c)
    n_raw = np.maximum(L_g, 0.0) / (g * cos_phi_c)
    n_hi = lim.n_max
    if lim.n_ref_airspeed_mps is not None and airspeed_mps is not None:
        va = per_row(airspeed_mps, lead)
        va = np.where(np.isfinite(va) & (va > 0.0), va, V)
        n_hi = np.minimum(lim.n_max, lim.n_max * (va / lim.n_ref_airspeed_mps) ** 2)
        n_hi = np.maximum(n_hi, lim.n_min)
        # the envelope binds: bank less so that n_hi still carries L_g (wings level if it cannot)
        over = np.maximum(L_g, 0.0) > n_hi * g * cos_phi_c
        cos_keep = np.minimum(1.0, np.maximum(L_g, 0.0) / (n_hi * g))
        phi_keep = np.sign(phi_c) * np.arccos(cos_keep)
        phi_c = np.where(over & (np.abs(phi_keep) < np.abs(phi_c)), phi_keep, phi_c)
        bank_limited = bank_limited | over
        cos_phi_c = np.cos(phi_c)
        n_raw = np.maximum(L_g, 0.0) / (g * cos_phi_c)
    load_limited = (n_raw < lim.n_min) | (n_raw > n_hi)
    n_c = clip(n_raw, lim.n_min, n_hi)
    L_h, L_g = n_c * g * np.sin(phi_c), n_c * g * cos_phi_c
    a_h, a_g = L_h, L_g - g * cos_g
    a_cmd = a_h[:, None] * frame.e_h + a_g[:, None] * frame.e_g
    return _Lift(phi_c, n_c, n_hi, L_g, a_g, a_cmd, bank_limited, load_limited)


class _Turn(NamedTuple):
    """The path turn the rates carry and the roll about x_P: Omega = turn_rate + roll_rate x_P."""

    n_now: np.ndarray
    a_turn: np.ndarray
    V_div: np.ndarray
    turn_rate: np.ndarray
    roll_rate: np.ndarray
    Omega: np.ndarray


def _path_turn(turn: str, frame: _Frame, lift: _Lift, lim: FixedWingLimits) -> _Turn:
    """The path turn (`turn`) and step 4, the roll about x_P: bank tracking plus the roll of W."""
    g, low, any_low, V = G_MPS2, frame.low, frame.any_low, frame.V
    xP, zP = frame.Rp[:, :, 0], frame.Rp[:, :, 2]
    if turn == "commanded":
        n_now = lift.n_c
        a_turn = lift.a_cmd
    else:
        cb = np.cos(frame.bank)
        n_now = np.where(
            cb > COS_BANK_MIN,
            clip(lift.L_g / (g * np.maximum(cb, COS_BANK_MIN)), lim.n_min, lift.n_hi),
            lim.n_min,
        )
        g_perp = _G_NED - (g * xP[:, 2])[:, None] * xP
        a_turn = -(n_now * g)[:, None] * zP + g_perp
    V_div = np.where(low, 1.0, V) if any_low else V
    turn_rate = cross(xP, a_turn) / V_div[:, None]
    if any_low:
        turn_rate = np.where(low[:, None], 0.0, turn_rate)

    # 4. Roll about x_P: bank tracking plus the roll of W (-chi_dot sin(gamma)).
    cos_g, gamma = frame.cos_g, frame.gamma
    chi_dot = dot(a_turn, frame.e_h) / (V_div * np.maximum(cos_g, COS_GAMMA_FF_MIN))
    roll_ff = np.where(low | (cos_g < COS_GAMMA_FF_MIN), 0.0, -chi_dot * np.sin(gamma))
    roll_rate = roll_ff + lim.k_bank_per_s * wrap(lift.phi_c - frame.bank)
    Omega = turn_rate + roll_rate[:, None] * xP
    return _Turn(n_now, a_turn, V_div, turn_rate, roll_rate, Omega)


class _Rates(NamedTuple):
    """The body-rate setpoint after its limits, and the angle-of-attack estimate."""

    rate: np.ndarray
    rate_limited: np.ndarray
    alpha: np.ndarray
    alpha_limited: np.ndarray


def _body_rates(
    R: np.ndarray,
    Omega: np.ndarray,
    frame: _Frame,
    lim: FixedWingLimits,
    lead: tuple[int, ...],
    pitch_max_rad: np.ndarray | float | None,
) -> _Rates:
    """Step 5d: rate_frd = R^T Omega, the alpha limit and the pitch cap on it, each axis limited."""
    low = frame.low
    rate_raw = np.einsum("nji,nj->ni", R, Omega)
    v_body = np.einsum("nji,nj->ni", R, frame.v_air)
    alpha = np.where(low, 0.0, np.arctan2(v_body[:, 2], v_body[:, 0]))
    if lim.alpha_max_rad is not None:
        excess = np.maximum(alpha - lim.alpha_max_rad, 0.0)
        alpha_limited = excess > 0.0
        rate_raw[:, 1] -= lim.k_alpha_per_s * excess
    else:
        alpha_limited = np.zeros(len(frame.V), dtype=bool)
    if pitch_max_rad is not None:
        th_max = per_row(pitch_max_rad, lead)
        theta = -np.arcsin(R[:, 2, 0].clip(-1.0, 1.0))
        phi_b = np.arctan2(R[:, 2, 1], R[:, 2, 2])
        e_th = np.maximum(nan_to_num(theta - th_max, nan=0.0), 0.0)
        rate_raw[:, 1] -= lim.k_alpha_per_s * e_th * np.cos(phi_b)
        rate_raw[:, 2] += lim.k_alpha_per_s * e_th * np.sin(phi_b)
        alpha_limited = alpha_limited | (e_th > 0.0)
    r_max = np.asarray(lim.max_rate_frd_rps)
    rate_limited = _or_reduce(np.abs(rate_raw) > r_max, axis=-1)
    rate = clip(rate_raw, -r_max, r_max)
    return _Rates(rate, rate_limited, alpha, alpha_limited)


class _Attitude(NamedTuple):
    """The ArduPilot form: the commanded flight path, the attitude as Euler ZYX and quaternion."""

    gamma_c: np.ndarray
    euler: np.ndarray
    quat: np.ndarray


def _attitude_target(
    R: np.ndarray,
    frame: _Frame,
    fp: _FlightPath,
    lift: _Lift,
    V_div: np.ndarray,
    lim: FixedWingLimits,
    attitude_form: bool,
) -> _Attitude:
    """W Ry(gamma_c - gamma) Rx(phi_c) (R_ned_path^T R): the commanded bank and flight path, the
    present alpha and beta (NaN without `attitude_form`)."""
    gamma, Rp = frame.gamma, frame.Rp
    gamma_c = clip(gamma + lift.a_g / (V_div * lim.k_gamma_per_s), fp.g_lo, fp.g_hi)
    if frame.any_low:
        gamma_c = np.where(frame.low, gamma, gamma_c)
    if attitude_form:
        R_cmd = frame.W @ rot_y(gamma_c - gamma) @ rot_x(lift.phi_c) @ (np.swapaxes(Rp, -1, -2) @ R)
        euler = so3.euler_from_matrix(R_cmd)
        quat = so3.quat_wxyz_from_matrix(R_cmd)
    else:
        euler = np.full((len(frame.V), 3), np.nan)
        quat = np.full((len(frame.V), 4), np.nan)
    return _Attitude(gamma_c, euler, quat)


def _command(
    lead: tuple[int, ...],
    rows: _Rows,
    frame: _Frame,
    fp: _FlightPath,
    lift: _Lift,
    turning: _Turn,
    rates: _Rates,
    att: _Attitude,
) -> FixedWingCommand:
    """The rows back in the batch shape, invalid ones zeroed (bank 0, n 1, identity quaternion)."""
    valid = rows.valid
    quat, Rp = att.quat, frame.Rp
    if rows.all_valid and len(lead) == 1:

        def out(x: np.ndarray, fill: float, tail: tuple[int, ...] = ()) -> np.ndarray:
            return x

    elif rows.all_valid:

        def out(x: np.ndarray, fill: float, tail: tuple[int, ...] = ()) -> np.ndarray:
            return x.reshape(lead + tail)

    else:

        def out(x: np.ndarray, fill: float, tail: tuple[int, ...] = ()) -> np.ndarray:
            m = valid.reshape(valid.shape + (1,) * len(tail))
            return np.where(m, x, fill).reshape(lead + tail)

        quat = np.where(valid[:, None], quat, np.array([1.0, 0.0, 0.0, 0.0]))
        Rp = np.where(valid[:, None, None], Rp, _I3)
    return FixedWingCommand(
        valid=valid.reshape(lead),
        rate_frd_rps=out(rates.rate, 0.0, (3,)),
        quat_wxyz=quat.reshape(lead + (4,)),
        roll_cmd_rad=out(att.euler[:, 0], 0.0),
        pitch_cmd_rad=out(att.euler[:, 1], 0.0),
        bank_rad=out(frame.bank, 0.0),
        bank_cmd_rad=out(lift.phi_c, 0.0),
        load_factor=out(lift.n_c, 1.0),
        load_factor_now=out(turning.n_now, 1.0),
        a_cmd_ned_mps2=out(lift.a_cmd, 0.0, (3,)),
        a_turn_ned_mps2=out(turning.a_turn, 0.0, (3,)),
        turn_rate_ned_rps=out(turning.turn_rate, 0.0, (3,)),
        roll_rate_rps=out(turning.roll_rate, 0.0),
        gamma_rad=out(frame.gamma, 0.0),
        gamma_cmd_rad=out(att.gamma_c, 0.0),
        speed_mps=out(rows.speed, 0.0),
        R_ned_path=Rp.reshape(lead + (3, 3)),
        gamma_limited=out(fp.gamma_limited, False),
        bank_limited=out(lift.bank_limited, False),
        load_limited=out(lift.load_limited, False),
        rate_limited=out(rates.rate_limited, False),
        path_fallback=out(frame.fallback, PATH_OK).astype(np.int8),
        alpha_rad=out(rates.alpha, 0.0),
        alpha_limited=out(rates.alpha_limited, False),
        airspeed_est_mps=out(frame.V, 0.0),
        air_fallback=out(frame.air_fallback, False),
    )
