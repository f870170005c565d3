"""Steering: each aircraft's row of a step, from its direction m_d to its fixed-wing setpoint.

    R_d = W(m_d) Rx(phi)                             (path_frame.desired_path_attitude)
    omega = -k_w tau_e + R_e^T omega_d^k             (eq: omega_control_know)
    omega -> bank, load factor, body rates           (fixed_wing.rate_setpoint)

`fly_toward` is that chain (DESIGN.md section 6); the direction an aircraft is given when it
holds its course (`hold_course_direction`) or is below the height floor (`height_floor`), the
flight-path bounds of the energy control (`energy_gamma_bounds`) and the turn-round vote
(`turn_side_votes`) are its inputs. Pure functions, row i depending on row i only; the swarm's
half (L_sigma, m_d, liveness) is controllers/coordinator.py's `Coordinator`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from controllers import attitude, so3, vec
from controllers import fixed_wing as fw
from controllers import path_frame as pf
from controllers.airspeed_hold import AirspeedHold
from controllers.vec import nan_to_num

DESIRED_ROLLS = ("transported", "aircraft_turn", "aircraft", "level")
"""How R_d is built from m_d (fly_toward's `desired_roll`)."""


def turn_side_votes(x_path_ned: np.ndarray, m_ned: np.ndarray) -> np.ndarray:
    """(x_P x m) . e_D per aircraft: > 0 where the smallest turn toward m is to the right.

    The down part of the cross product alone, x_N m_E - x_E m_N (np.cross's own products and
    difference, without its copies of the other two parts)."""
    x = np.asarray(x_path_ned, dtype=float)
    m = np.asarray(m_ned, dtype=float)
    return x[..., 0] * m[..., 1] - x[..., 1] * m[..., 0]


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
    gamma_min_rad: float | None = None,
    underspeed: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The pitch half of total-energy control: the flight-path bounds (lo, hi) of this step.

    - Thrust margin: hi <= the climb the thrust left after level flight and the induced drag of
      the present load factor can hold (AirspeedHold.climb_available_rad), so a turn does not
      also ask for a climb the engine cannot give.
    - Underspeed protection (v_min_mps set): from v_min + band down to v_min, hi falls linearly
      from gamma_max to -UNDERSPEED_GAMMA_FRACTION gamma_max and lo from -gamma_max by up to
      UNDERSPEED_DIVE_RAD: speed takes priority over height, and the climb demand, the height
      floor and the flight-path push-back yield (the first two arrive as m_d, bounded here).
      Where `underspeed` (N,) bool is set (controllers.tecs.UnderspeedLatch) the bounds are
      those at v_min, whatever the airspeed, until the latch clears.
    - The lower bound is gamma_min_rad (the airframe's idle glide raised by a margin,
      controllers.tecs.glide_gamma_min_rad; None: -gamma_max): a steeper descent cannot be
      flown at the commanded airspeed, it sits at idle throttle and gains speed.
    Unknown airspeed or load factor (NaN): that bound does not act. (N,) each.
    """
    g_max = limits.gamma_max_rad
    V = np.asarray(airspeed_mps, dtype=float)
    n = nan_to_num(np.asarray(load_factor, dtype=float), nan=1.0)
    hi = np.minimum(g_max, hold.climb_available_rad(n))
    g_lo = -g_max if gamma_min_rad is None else max(-g_max, gamma_min_rad)
    if v_min_mps is not None:
        s = ((nan_to_num(V, nan=np.inf) - v_min_mps) / band_mps).clip(0.0, 1.0)
        if underspeed is not None:
            s = np.where(underspeed, 0.0, s)
        hi = np.minimum(
            hi, -UNDERSPEED_GAMMA_FRACTION * g_max + s * (1.0 + UNDERSPEED_GAMMA_FRACTION) * g_max
        )
        # speed priority also below: an aircraft pushed under the flight-path limit (a
        # downdraft) is not pulled back up while it is slow
        lo = g_lo - (1.0 - s) * UNDERSPEED_DIVE_RAD
    else:
        lo = np.full(np.shape(hi), g_lo)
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
    desired_roll: str = "transported",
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


__all__ = [
    "DESIRED_ROLLS",
    "UNDERSPEED_DIVE_RAD",
    "UNDERSPEED_GAMMA_FRACTION",
    "AircraftCommands",
    "energy_gamma_bounds",
    "fly_toward",
    "height_floor",
    "hold_course_direction",
    "turn_side_votes",
]
