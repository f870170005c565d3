"""Guidance that holds in real air: the air-relative conversion (closed forms in steady wind), the
energy bounds, the continuous R_d and the swarm's one turn direction, and the cases that catch
the mutations named in issue 11 (each limit also at 20 and 40 m/s)."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import coordinator as co
from controllers import fixed_wing as fw
from controllers import path_frame as pf
from controllers import so3
from controllers.airspeed_hold import AirspeedHold, AirspeedHoldGains
from controllers.coordinator_config import CoordinatorConfig
from controllers.fields import GaussianField
from controllers.steering import (
    UNDERSPEED_DIVE_RAD,
    UNDERSPEED_GAMMA_FRACTION,
    energy_gamma_bounds,
    fly_toward,
)
from controllers.types import G_MPS2
from controllers.wind import WindTriangleFilter, wind_triangle

G = G_MPS2
LIM = fw.FixedWingLimits()
SPEEDS = (20.0, 30.0, 40.0)


def frame(bank, gamma, chi):
    return so3.matrix_from_euler(bank, gamma, chi)


# --- air-relative conversion ----------------------------------------------------------------


@pytest.mark.parametrize("V_a", SPEEDS)
@pytest.mark.parametrize("tail", [-10.0, 0.0, 10.0])
def test_head_and_tail_wind_turn_rate_is_the_air_relative_one(V_a, tail):
    """A steady coordinated level turn at bank phi: the yaw rate is g tan(phi) / V_a whatever the
    wind along the track (ground speed V_a + tail). Without the wind the conversion would divide
    by the ground speed (issue 11: 0.122 or 0.245 rad/s for a true 0.163 rad/s at 30 m/s)."""
    phi = np.radians(25.0)
    V_g = V_a + tail
    Rp = frame(phi, 0.0, 0.0)  # heading north, banked right
    v = np.array([V_g, 0.0, 0.0])
    wind = np.array([tail, 0.0, 0.0])
    # the law asks for the turn of the track this bank flies: chi_dot = g tan(phi) / V_a
    chi_dot = G * np.tan(phi) / V_a
    omega = Rp.T @ np.array([0.0, 0.0, chi_dot * V_a / V_g])  # the ground track turns slower/faster
    c = fw.rate_setpoint(omega, v, Rp, LIM, wind_ned_mps=wind)
    assert not c.air_fallback
    np.testing.assert_allclose(c.airspeed_est_mps, V_a, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.turn_rate_ned_rps[2], chi_dot, rtol=1e-9)
    np.testing.assert_allclose(c.bank_cmd_rad, phi, atol=1e-9)
    # body yaw rate of the level turn: r = chi_dot cos(phi)
    np.testing.assert_allclose(c.rate_frd_rps[2], chi_dot * np.cos(phi), rtol=1e-9)


@pytest.mark.parametrize("V_a", SPEEDS)
def test_steady_crosswind_crab_and_turn(V_a):
    """Ground track north at V_g in a wind from the west (blowing east at w): the nose crabs left
    into the wind, x_a = (V_g, -w, 0) / V_a. The law's turn of the track at rate c needs
    a = V_g c e_east; the lift gives its part orthogonal to x_a, |a_perp| = V_g c V_g / V_a, so
    tan(phi_c) = |a_perp| / g and the air-relative turn rate is |a_perp| / V_a."""
    w = 8.0
    V_g = np.sqrt(V_a**2 - w**2)
    crab = np.arctan2(-w, V_g)
    v = np.array([V_g, 0.0, 0.0])
    wind = np.array([0.0, w, 0.0])
    c_rate = 0.05
    R = frame(0.0, 0.0, crab)  # body along the air velocity, wings level
    omega = np.array([0.0, 0.0, c_rate])  # the track frame of a level track is [N, E, D]
    c = fw.rate_setpoint(omega, v, R, LIM, wind_ned_mps=wind)
    a_perp = V_g * c_rate * V_g / V_a
    np.testing.assert_allclose(c.R_ned_path[:, 0], [V_g / V_a, -w / V_a, 0.0], atol=1e-12)
    np.testing.assert_allclose(np.tan(c.bank_cmd_rad), a_perp / G, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(c.a_cmd_ned_mps2), a_perp, rtol=1e-9)
    # wings still level: the coordinated turn is the one of the present bank (none yet)
    np.testing.assert_allclose(c.turn_rate_ned_rps[2], 0.0, atol=1e-12)
    # once banked to phi_c, the turn rate is |a_perp| / V_a
    R2 = frame(float(c.bank_cmd_rad), 0.0, crab)
    omega2 = pf.path_frame(v, R2).T @ np.array([0.0, 0.0, c_rate])  # the same turn of the track
    c2 = fw.rate_setpoint(omega2, v, R2, LIM, wind_ned_mps=wind)
    np.testing.assert_allclose(c2.turn_rate_ned_rps[2], a_perp / V_a, rtol=1e-9)


def test_wind_equal_to_the_ground_velocity_is_a_named_fallback_never_nan():
    """A wind estimate equal to the ground velocity leaves no air-relative velocity: the track
    frame stands in (air_fallback), the result is the wind-free one, and nothing is NaN."""
    v = np.array([30.0, 0.0, 0.0])
    R = np.eye(3)
    omega = np.array([0.0, 0.02, 0.05])
    c = fw.rate_setpoint(omega, v, R, LIM, wind_ned_mps=v)
    ref = fw.rate_setpoint(omega, v, R, LIM)
    assert bool(c.air_fallback)
    for name in ("rate_frd_rps", "bank_cmd_rad", "load_factor", "turn_rate_ned_rps"):
        np.testing.assert_allclose(getattr(c, name), getattr(ref, name), atol=1e-12)
    bad = fw.rate_setpoint(omega, v, R, LIM, wind_ned_mps=[np.nan, 0.0, 0.0])
    assert bool(bad.air_fallback) and np.all(np.isfinite(bad.rate_frd_rps))


def test_head_wind_equal_to_the_airspeed_flies_the_air_velocity():
    """Hovering over the ground in a head wind equal to the airspeed: fly_toward takes the air
    velocity as the track (no ground direction exists); the commands are finite."""
    V_a = 25.0
    v = np.array([0.0, 0.0, 0.0])
    wind = np.array([-V_a, 0.0, 0.0])
    ac = fly_toward(
        np.array([0.0, 1.0, 0.0]), v, np.eye(3), 0.5, LIM, wind_ned_mps=wind,
        airspeed_mps=np.array(V_a),
    )  # fmt: skip
    assert bool(ac.command.valid)
    assert np.all(np.isfinite(ac.command.rate_frd_rps))
    assert ac.command.roll_rate_rps > 0.0  # rolls right, toward east
    np.testing.assert_allclose(ac.R_ned_path[:, 0], [1.0, 0.0, 0.0], atol=1e-12)


def test_wind_triangle_closed_form_and_filter():
    R = frame(0.0, 0.0, np.radians(-15.0))
    V_a = 30.0
    wind = np.array([2.0, 7.0, 0.0])
    v = V_a * R[:, 0] + wind
    np.testing.assert_allclose(wind_triangle(v, R, V_a), wind, atol=1e-12)
    assert np.all(np.isnan(wind_triangle(v, R, np.nan)))
    f = WindTriangleFilter(tau_s=10.0)
    assert f.update(0.0, v, R, V_a) is not None
    np.testing.assert_allclose(f.update(1.0, v, R, V_a), wind, atol=1e-12)
    assert f.update(2.0, v, R, float("nan")) is not None  # a bad sample keeps the estimate


# --- continuous R_d, one turn direction -----------------------------------------------------


def test_transported_R_d_is_continuous_through_the_vertical():
    """m_d 1 deg ahead of and 1 deg behind the vertical give nearly the same R_d and omega (the
    wings-level R_d jumped: a pure climb on one side, a 40 deg turn on the other)."""
    Rp = np.eye(3)
    out = []
    for tilt in (np.radians(1.0), -np.radians(1.0)):
        m = np.array([np.sin(tilt), 0.0, -np.cos(tilt)])
        R_d = pf.transported_attitude(pf.turn_target(m, Rp, 1.0), Rp)
        out.append(R_d)
        np.testing.assert_allclose(R_d.T @ R_d, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(R_d[:, 0], pf.turn_target(m, Rp, 1.0), atol=1e-12)
    assert np.linalg.norm(out[0] - out[1]) < 0.05


def test_transported_R_d_has_no_roll_error_at_any_bank():
    """R_e = R_d^T R_path is a rotation about an axis orthogonal to x_P: the law's omega has no
    roll part, and its turn in NED does not depend on the aircraft's bank."""
    m = np.array([0.6, 0.6, -0.3])
    m /= np.linalg.norm(m)
    turns = []
    for bank in (0.0, 0.5, -0.7):
        Rp = frame(bank, 0.1, 0.2)
        R_d = pf.transported_attitude(m, Rp)
        tau = so3.log(R_d.T @ Rp)
        assert abs(tau[0]) < 1e-12
        turns.append(Rp @ tau)
    np.testing.assert_allclose(turns[0], turns[1], atol=1e-12)
    np.testing.assert_allclose(turns[0], turns[2], atol=1e-12)


@pytest.mark.parametrize("climb", [0.3, -0.3])
def test_turning_round_keeps_the_climb_command(climb):
    """m_d straight behind and above (or below): the target is 90 deg to the side with m_d's own
    flight-path angle, so the climb (descent) is commanded while the aircraft turns round."""
    Rp = np.eye(3)
    m = np.array([-np.cos(climb), 0.0, -np.sin(climb)])
    t = pf.turn_target(m, Rp, 1.0)
    np.testing.assert_allclose(t, [0.0, np.cos(climb), -np.sin(climb)], atol=1e-12)
    ac = fly_toward(m, 30.0 * Rp[:, 0], Rp, 0.5, LIM, turn_side=1.0)
    assert ac.omega_rps[2] > 0.0  # turns right
    assert np.sign(ac.omega_rps[1]) == np.sign(climb)  # pitches toward the climb (+q up)
    # delta is m_d's, not the target's
    np.testing.assert_allclose(ac.delta_rad, np.pi - abs(climb), atol=1e-9)


def test_turn_target_is_continuous_in_delta():
    Rp = np.eye(3)
    d = np.linspace(0.0, np.pi - 1e-6, 2001)
    m = np.stack([np.cos(d), -np.sin(d), np.zeros_like(d)], axis=-1)  # behind on the left
    t = pf.turn_target(m, np.broadcast_to(Rp, (len(d), 3, 3)), np.ones(len(d)))
    step = d[1] - d[0]
    assert np.max(np.linalg.norm(np.diff(t, axis=0), axis=-1)) < 16.0 * step
    np.testing.assert_allclose(np.linalg.norm(t, axis=-1), 1.0, atol=1e-12)


def _swarm_coordinator(n=6):
    cfg = CoordinatorConfig(n_aircraft=n, field_mode="virtual", field=lambda p: np.ones(len(p)))
    return co.Coordinator(cfg)


def test_the_swarm_turns_round_one_way_with_hysteresis():
    """Aircraft flying north with m_d south, a little to either side: one turn side for all (the
    majority's), kept until every aircraft is within 90 deg of m_d again."""
    c = _swarm_coordinator()
    m = np.array([-1.0, 0.0, 0.0])
    # 4 would turn right by the smallest turn, 2 left
    x = np.array([[1.0, 0.05, 0], [1.0, 0.04, 0], [1.0, 0.03, 0], [1.0, 0.02, 0],
                  [1.0, -0.03, 0], [1.0, -0.04, 0]])  # fmt: skip
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    c._vel = 30.0 * x
    mask = np.ones(6, bool)
    assert c._swarm_turn_side(np.broadcast_to(m, (6, 3)), mask) == 1.0
    # the votes flip, the side does not
    c._vel = 30.0 * x * np.array([1.0, -1.0, 1.0])
    assert c._swarm_turn_side(np.broadcast_to(m, (6, 3)), mask) == 1.0
    # all within 90 deg: released
    assert c._swarm_turn_side(np.broadcast_to(-m, (6, 3)), mask) is None
    assert c.turn_side == 0.0


# --- energy bounds --------------------------------------------------------------------------


@pytest.mark.parametrize("V", SPEEDS)
def test_underspeed_gives_speed_priority(V):
    hold = AirspeedHold(3, AirspeedHoldGains(climb_reserve=0.0))
    v_min = V - 6.0
    lo, hi = energy_gamma_bounds(np.array([V - 8.0, V - 4.0, V]), np.ones(3), LIM, hold, v_min, 4.0)
    g = LIM.gamma_max_rad
    np.testing.assert_allclose(hi[0], -UNDERSPEED_GAMMA_FRACTION * g, atol=1e-12)
    np.testing.assert_allclose(lo[0], -g - UNDERSPEED_DIVE_RAD, atol=1e-12)
    np.testing.assert_allclose(hi[1], (-UNDERSPEED_GAMMA_FRACTION + 0.5 * 1.5) * g, atol=1e-12)
    np.testing.assert_allclose(hi[2], g, atol=1e-12)  # thrust margin at n = 1: 6.6 deg
    np.testing.assert_allclose(lo[2], -g, atol=1e-12)


@pytest.mark.parametrize("n", [1.0, 1.5])
def test_thrust_margin_bounds_the_climb_in_a_turn(n):
    """The climb bound keeps the reserve (0.1 of throttle) for the speed loop: level, it is
    4.97 deg, under gamma_max's 5 (6.6 deg without the reserve)."""
    gains = AirspeedHoldGains()
    assert gains.climb_reserve == 0.1
    hold = AirspeedHold(1, gains)
    lo, hi = energy_gamma_bounds(np.array([30.0]), np.array([n]), LIM, hold, None)
    margin = 1.0 - gains.climb_reserve - gains.trim_thrust - gains.k_induced * (n * n - 1.0)
    want = np.arcsin(margin / gains.k_climb)
    np.testing.assert_allclose(hi, want, atol=1e-12)
    assert want < LIM.gamma_max_rad
    bare = AirspeedHold(1, AirspeedHoldGains(climb_reserve=0.0))
    _, hi_bare = energy_gamma_bounds(np.array([30.0]), np.array([n]), LIM, bare, None)
    want_bare = np.arcsin((margin + 0.1) / gains.k_climb)
    np.testing.assert_allclose(hi_bare, min(want_bare, LIM.gamma_max_rad), atol=1e-12)


def test_thrust_feed_forwards_by_value():
    """Catches the climb feed-forward zeroed and the induced-drag one dropped."""
    gains = AirspeedHoldGains()
    hold = AirspeedHold(2, gains)
    gam = np.radians(4.0)
    u = hold.update(0.0, np.array([30.0, 30.0]), 30.0, np.array([gam, 0.0]), load_factor=[1.0, 1.3])
    np.testing.assert_allclose(u[0], gains.trim_thrust + gains.k_climb * np.sin(gam), atol=1e-12)
    np.testing.assert_allclose(u[1], gains.trim_thrust + gains.k_induced * (1.3**2 - 1), atol=1e-12)


# --- issue 11's mutations: each caught by value, each limit at 20, 30 and 40 m/s ---------------


@pytest.mark.parametrize("V", SPEEDS)
def test_bank_uses_the_absolute_vertical_lift(V):
    """Steep climb pushed over hard with a little lateral: L_g < 0, and the bank is
    atan2(L_h, |L_g|) (small, not past 90 deg and clipped to phi_max)."""
    gamma = np.radians(60.0)
    Rp = frame(0.0, gamma, 0.0)
    omega = np.array([0.0, -2.0, 0.02])
    c = fw.rate_setpoint(omega, V * Rp[:, 0], Rp, LIM, turn="commanded")
    a_h = V * 0.02
    a_g = max(-V * 2.0, V * LIM.k_gamma_per_s * (-LIM.gamma_max_rad - gamma))
    L_g = a_g + G * np.cos(gamma)
    assert L_g < 0.0
    np.testing.assert_allclose(c.bank_cmd_rad, np.arctan2(a_h, abs(L_g)), atol=1e-9)
    assert abs(float(c.bank_cmd_rad)) < LIM.phi_max_rad


@pytest.mark.parametrize("V", SPEEDS)
def test_bank_beyond_85_deg_holds_n_min(V):
    Rp = frame(np.radians(88.0), 0.0, 0.0)
    c = fw.rate_setpoint(np.zeros(3), V * Rp[:, 0], Rp, LIM)
    np.testing.assert_allclose(c.load_factor_now, LIM.n_min, atol=1e-12)
    Rp = frame(np.radians(80.0), 0.0, 0.0)
    c = fw.rate_setpoint(np.zeros(3), V * Rp[:, 0], Rp, LIM)
    assert c.load_factor_now > LIM.n_min


@pytest.mark.parametrize("V", SPEEDS)
def test_bank_error_is_wrapped(V):
    """Inverted at bank -175 deg, commanded a right turn at the bank limit: the roll is
    k wrap(phi_max + 175 deg), i.e. the short way (negative), not k (phi_max + 175 deg)."""
    bank = np.radians(-175.0)
    Rp = frame(bank, 0.0, 0.0)
    omega = Rp.T @ np.array([0.0, 0.0, 0.5])
    c = fw.rate_setpoint(omega, V * Rp[:, 0], Rp, LIM)
    np.testing.assert_allclose(c.bank_cmd_rad, LIM.phi_max_rad, atol=1e-9)
    phi_c = float(c.bank_cmd_rad)
    want = LIM.k_bank_per_s * ((phi_c - bank + np.pi) % (2 * np.pi) - np.pi)
    np.testing.assert_allclose(c.roll_rate_rps, want, atol=1e-9)
    assert c.roll_rate_rps < 0.0


@pytest.mark.parametrize("V", SPEEDS)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_flight_path_bound_uses_the_speed(V, sign):
    """Beyond the limit the push-back is V k (gamma_max - gamma): gamma_c is the limit exactly
    and the vertical acceleration scales with V (a fixed 30 m/s would miss at 20 and 40)."""
    gamma = sign * np.radians(8.0)
    Rp = frame(0.0, gamma, 0.0)
    omega = np.array([0.0, sign * 0.3, 0.0])  # asks for more of the same
    c = fw.rate_setpoint(omega, V * Rp[:, 0], Rp, LIM, turn="commanded")
    assert bool(c.gamma_limited)
    np.testing.assert_allclose(c.gamma_cmd_rad, sign * LIM.gamma_max_rad, atol=1e-12)
    a_g = float(c.a_cmd_ned_mps2 @ (-Rp[:, 2]))
    np.testing.assert_allclose(
        a_g, V * LIM.k_gamma_per_s * (sign * LIM.gamma_max_rad - gamma), rtol=1e-9
    )


@pytest.mark.parametrize("V", SPEEDS)
def test_stall_envelope_applies_to_the_load_factor_the_rates_fly(V):
    """Banked at the bank limit and slow: n_now (what the rates carry) is within
    n_max (V_a / n_ref)^2 too, and the turn rate is the one of that n."""
    lim = fw.FixedWingLimits(n_ref_airspeed_mps=1.5 * V)
    Rp = frame(lim.phi_max_rad, 0.0, 0.0)
    omega = Rp.T @ np.array([0.0, 0.0, 0.5])
    c = fw.rate_setpoint(omega, V * Rp[:, 0], Rp, lim, airspeed_mps=np.array(V))
    n_hi = max(lim.n_max / 1.5**2, lim.n_min)
    assert float(c.load_factor_now) <= n_hi + 1e-12
    assert float(c.load_factor) <= n_hi + 1e-12
    up = -Rp[:, 2]
    np.testing.assert_allclose(
        float(c.turn_rate_ned_rps[2]),
        float(c.load_factor_now) * G * np.sin(lim.phi_max_rad) / V,
        rtol=1e-9,
    )
    assert up[2] < 0


@pytest.mark.parametrize("V", SPEEDS)
def test_roll_in_turn_rate_by_value(V):
    """Still rolling in (bank 10 deg, commanded 30 deg): the coordinated turn is that of the
    present bank with the vertical lift kept, chi_dot = g tan(10 deg) / V."""
    bank = np.radians(10.0)
    Rp = frame(bank, 0.0, 0.0)
    chi_dot = G * np.tan(np.radians(30.0)) / V
    omega = Rp.T @ np.array([0.0, 0.0, chi_dot])
    c = fw.rate_setpoint(omega, V * Rp[:, 0], Rp, LIM)
    np.testing.assert_allclose(c.bank_cmd_rad, np.radians(30.0), atol=1e-9)
    np.testing.assert_allclose(c.turn_rate_ned_rps[2], G * np.tan(bank) / V, rtol=1e-9)
    np.testing.assert_allclose(c.load_factor_now, 1.0 / np.cos(bank), rtol=1e-9)


def _one(cfg_kw=None, airspeed=30.0, vel=(30.0, 0.0, 0.0), wind=None):
    cfg = CoordinatorConfig(
        n_aircraft=4, field_mode="virtual", k_energy_balance=0.0,
        field=lambda p: -np.linalg.norm(p - [3000, 0, 0], axis=-1),
        limits=fw.FixedWingLimits(n_ref_airspeed_mps=33.0), **(cfg_kw or {}),
    )  # fmt: skip
    c = co.Coordinator(cfg)
    pos = np.array([[0, 0, -300], [0, 200, -330], [200, 0, -300], [100, 100, -360.0]])
    R = frame(np.radians(40.0), 0.0, np.pi / 2)  # banked hard, heading east, source north
    c.report(0.0, np.arange(4), pos, np.tile(np.asarray(vel, float), (4, 1)), np.tile(R, (4, 1, 1)),
             np.full(4, airspeed), wind_ned_mps=wind)  # fmt: skip
    return c.step(0.0)


@pytest.mark.parametrize("V", (20.0, 24.0))
def test_coordinator_passes_the_airspeed_to_the_stall_envelope(V):
    out = _one(airspeed=V, vel=(0.0, 30.0, 0.0))
    n_hi = max(1.8 * (V / 33.0) ** 2, 0.5)
    assert np.all(out.load_factor <= n_hi + 1e-12)
    assert np.all(out.fixed_wing.load_factor_now <= n_hi + 1e-12)


def test_airspeed_hold_is_fed_the_airspeed_not_the_ground_speed():
    """Tail wind: ground speed 40, airspeed 30 = the commanded one: thrust as with no wind."""
    a = _one(airspeed=30.0, vel=(0.0, 40.0, 0.0), wind=np.array([0.0, 10.0, 0.0]))
    g = AirspeedHoldGains()
    fw_cmd = a.fixed_wing
    ff = (
        g.trim_thrust
        + g.k_climb * np.sin(fw_cmd.gamma_cmd_rad)
        + g.k_induced * (fw_cmd.load_factor**2 - 1.0)
    )
    # no speed error: the airspeed is the commanded one (the ground speed would cut 1.5)
    np.testing.assert_allclose(a.thrust, np.clip(ff, 0.0, 1.0), atol=1e-12)


# TECS's pitch half: the energy balance and the height loop (CoordinatorConfig).

_LEVEL_POS = np.array([[0, 0, -300], [0, 200, -330], [200, 0, -300], [100, 100, -360.0]])


def _level_swarm(cfg_kw: dict, reports: list[tuple[float, np.ndarray, float]]):
    """Four aircraft flying north, wings level, toward a source north at their height; each
    report (t, positions, speed) is followed by a step. Returns the last output."""
    cfg = CoordinatorConfig(
        n_aircraft=4, field_mode="virtual",
        field=lambda p: -np.linalg.norm(p - [3000.0, 75.0, -322.5], axis=-1),
        limits=fw.FixedWingLimits(n_ref_airspeed_mps=33.0), **cfg_kw,
    )  # fmt: skip
    c = co.Coordinator(cfg)
    for t, pos, V in reports:
        c.report(t, np.arange(4), pos, np.tile([V, 0.0, 0.0], (4, 1)),
                 np.tile(np.eye(3), (4, 1, 1)), np.full(4, V))  # fmt: skip
        out = c.step(t)
    assert np.all(out.commanded)
    return out


def _gamma_of_m_d(out, g_max: float) -> np.ndarray:
    return np.clip(np.arcsin(-out.m_d_each_ned[:, 2]), -g_max, g_max)


@pytest.mark.parametrize("drop_m", [4.0, 10.0])
def test_height_loop_flies_back_to_the_reference_by_closed_form(drop_m):
    """The reference starts at each aircraft's height and advances at V_cmd sin(gamma of m_d);
    aircraft 0 then sinks drop_m: its flight path gains k_h (h_ref - h) / V_cmd, the others
    k_h V_cmd sin(gamma_m) dt / V_cmd, against the same swarm without the loop."""
    k_h, dt = 0.1, 0.5
    low = _LEVEL_POS.copy()
    low[0, 2] += drop_m
    reports = [(0.0, _LEVEL_POS, 30.0), (dt, low, 30.0)]
    on = _level_swarm({"k_height_per_s": k_h}, reports)
    off = _level_swarm({}, reports)
    g_max = fw.FixedWingLimits().gamma_max_rad
    ahead = 30.0 * np.sin(_gamma_of_m_d(off, g_max)) * dt
    err = ahead + np.array([drop_m, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(
        on.fixed_wing.gamma_cmd_rad - off.fixed_wing.gamma_cmd_rad, k_h * err / 30.0,
        rtol=1e-9, atol=1e-12,
    )  # fmt: skip
    # the climb back costs thrust: the feed-forward carries it
    assert on.thrust[0] > off.thrust[0]


def test_height_loop_reference_advances_at_the_climb_m_d_asks_unclipped():
    """A source far above for one step, then level again: the reference gained
    V_cmd sin(gamma of the steep m_d) dt, not V_cmd sin(gamma_max) dt (a clipped advance let
    the short steep passes over a source count for less than the long shallow rest, and the
    swarm sank under it); the next step's offset is k_h times that over V_cmd."""
    k_h, dt = 0.1, 0.5
    src = np.array([3000.0, 75.0, -322.5])

    def field(p):
        return -np.linalg.norm(p - src, axis=-1)

    def swarm(cfg_kw):
        src[:] = [3000.0, 75.0, -322.5]
        cfg = CoordinatorConfig(
            n_aircraft=4, field_mode="virtual", field=field,
            limits=fw.FixedWingLimits(n_ref_airspeed_mps=33.0),
            # no climb reserve: the thrust margin's bound stays above the offset climb
            airspeed_gains=AirspeedHoldGains(climb_reserve=0.0),
            # a one-step m_d (the m_d rate bound would turn it by omega_m_max dt only)
            m_d_rate_bound=False, **cfg_kw,
        )  # fmt: skip
        c = co.Coordinator(cfg)
        outs = []
        for k, up in enumerate((0.0, 30000.0, 0.0)):
            src[2] = -322.5 - up  # 30 km up over 3 km north: m_d steeply up
            c.report(k * dt, np.arange(4), _LEVEL_POS, np.tile([30.0, 0.0, 0.0], (4, 1)),
                     np.tile(np.eye(3), (4, 1, 1)), np.full(4, 30.0))  # fmt: skip
            outs.append(c.step(k * dt))
        return outs

    on, off = swarm({"k_height_per_s": k_h}), swarm({})
    g_max = fw.FixedWingLimits().gamma_max_rad
    steep = -off[1].m_d_each_ned[:, 2]
    assert np.all(steep > 2.0 * np.sin(g_max))  # the clip would have cut it
    rise = 30.0 * (steep + -off[2].m_d_each_ned[:, 2]) * dt
    np.testing.assert_allclose(
        on[2].fixed_wing.gamma_cmd_rad - off[2].fixed_wing.gamma_cmd_rad, k_h * rise / 30.0,
        rtol=1e-9, atol=1e-12,
    )  # fmt: skip


def test_height_loop_reference_stays_within_its_bound():
    """A 30 m sink with a 10 m bound: the reference is held height_error_max_m above the
    aircraft, so the offset is k_h e_max / V_cmd."""
    k_h, e_max = 0.1, 10.0
    low = _LEVEL_POS.copy()
    low[0, 2] += 30.0
    reports = [(0.0, _LEVEL_POS, 30.0), (0.5, low, 30.0)]
    # no climb reserve: the four aircraft fly the paper's m_d (fewer than 6), which climbs
    # 2.9 deg here, and the offset must stay under the thrust margin's bound after the pull-up
    free = {"airspeed_gains": AirspeedHoldGains(climb_reserve=0.0)}
    on = _level_swarm({"k_height_per_s": k_h, "height_error_max_m": e_max, **free}, reports)
    off = _level_swarm(free, reports)
    d = on.fixed_wing.gamma_cmd_rad[0] - off.fixed_wing.gamma_cmd_rad[0]
    assert d == pytest.approx(k_h * e_max / 30.0, rel=1e-9)


def test_energy_balance_flies_a_surplus_up_without_thrust():
    """10 % fast: the flight path gains k_eb 0.1 (below gamma_max), and the throttle feeds no
    climb forward for it (speed traded for height costs no thrust): it differs from the
    throttle without the balance only by the induced drag of the pull-up's load factor."""
    k_eb = 0.5
    reports = [(0.0, _LEVEL_POS, 33.0)]
    on = _level_swarm({"k_energy_balance": k_eb, "airspeed_cmd_mps": 30.0}, reports)
    off = _level_swarm({"airspeed_cmd_mps": 30.0}, reports)
    np.testing.assert_allclose(
        on.fixed_wing.gamma_cmd_rad - off.fixed_wing.gamma_cmd_rad, k_eb * 0.1, rtol=1e-9
    )
    k_ind = AirspeedHoldGains().k_induced
    np.testing.assert_allclose(
        on.thrust - off.thrust, k_ind * (on.load_factor**2 - off.load_factor**2), atol=1e-12
    )


def test_energy_balance_widens_the_climb_bound():
    """A source steeply above and an aircraft 20 % fast: without the balance the climb stops at
    gamma_max; with it the surplus is flown up past gamma_max (by at most gamma_max more)."""
    g_max = fw.FixedWingLimits().gamma_max_rad
    field = GaussianField((3000.0, 75.0, -2000.0), (1500.0,) * 3)  # steeply above: climb

    def gamma_cmd(k_eb: float) -> np.ndarray:
        cfg = CoordinatorConfig(
            n_aircraft=4, field_mode="virtual", field=field, k_energy_balance=k_eb,
            limits=fw.FixedWingLimits(n_ref_airspeed_mps=33.0),
        )  # fmt: skip
        c = co.Coordinator(cfg)
        V = 36.0
        c.report(0.0, np.arange(4), _LEVEL_POS, np.tile([V, 0.0, 0.0], (4, 1)),
                 np.tile(np.eye(3), (4, 1, 1)), np.full(4, V))  # fmt: skip
        return c.step(0.0).fixed_wing.gamma_cmd_rad

    assert np.all(gamma_cmd(0.0) <= g_max + 1e-12)
    widened = gamma_cmd(1.0)
    assert np.all(widened > 1.1 * g_max) and np.all(widened <= 2.0 * g_max + 1e-12)


@pytest.mark.parametrize(
    "key, value", [("k_energy_balance", -1.0), ("k_height_per_s", np.nan),
                   ("height_error_max_m", 0.0)],
)  # fmt: skip
def test_bad_tecs_settings_are_refused_naming_them(key, value):
    with pytest.raises(ValueError, match=key):
        CoordinatorConfig(n_aircraft=4, **{key: value})


def _turn_target_masked(m, Rp, side):
    """turn_target with every select taken row by row (its general branch), for the check below."""
    x = Rp[..., :, 0]
    delta = np.arccos(np.clip(np.sum(x * m, axis=-1), -1.0, 1.0))
    e_h = np.stack([-x[..., 1], x[..., 0], np.zeros_like(x[..., 0])], axis=-1)
    nh = np.linalg.norm(e_h, axis=-1, keepdims=True)
    level = nh > pf.VERTICAL_TOL
    e_h = np.where(level, e_h / np.where(level, nh, 1.0), Rp[..., :, 1])
    m_h = np.linalg.norm(m[..., :2], axis=-1, keepdims=True)
    zero = np.zeros_like(m[..., 2])
    round_t = np.asarray(side)[..., None] * e_h * m_h + np.stack([zero, zero, m[..., 2]], axis=-1)
    lo, hi = pf.TURN_BLEND_RAD
    w = np.clip((delta - lo) / (hi - lo), 0.0, 1.0)[..., None]
    w = w * w * (3.0 - 2.0 * w)
    t = (1.0 - w) * m + w * round_t
    nt = np.linalg.norm(t, axis=-1, keepdims=True)
    return np.where(nt > 1e-9, t / np.where(nt > 1e-9, nt, 1.0), round_t)


def test_turn_target_equals_its_masked_form_bitwise():
    """The rows-all-usable shortcuts of turn_target change no bit: courses at every delta, a
    vertical course, a target opposite the course with no horizontal part (t = 0), signed zeros
    and non-finite rows."""
    rng = np.random.default_rng(12)
    for trial in range(40):
        n = 9
        Rp = frame(rng.uniform(-1, 1, n), rng.uniform(-0.3, 0.3, n), rng.uniform(-3, 3, n))
        m = rng.normal(size=(n, 3))
        m /= np.linalg.norm(m, axis=-1, keepdims=True)
        m[0] = -Rp[0, :, 0]  # delta = pi
        if trial % 2:
            Rp[1] = frame(0.0, np.pi / 2, 0.3)  # vertical course
            m[2] = [0.0, 0.0, -0.0]
            m[3] = [np.nan, 0.0, 1.0]
            Rp[4, 0, 0] = np.inf
        side = rng.choice([-1.0, 1.0], n) if trial % 3 else 1.0
        with np.errstate(invalid="ignore"):
            got = pf.turn_target(m, Rp, side)
            want = _turn_target_masked(m, Rp, side)
        assert got.tobytes() == want.tobytes()


def test_path_frame_speed_is_the_fallback_frame_and_the_scaled_norm():
    from controllers import vec

    rng = np.random.default_rng(2)
    v = rng.normal(scale=20.0, size=(2, 5, 3))
    v[0, 1] = 0.1  # slow: the body frame
    R = frame(
        rng.uniform(-1, 1, (2, 5)), rng.uniform(-0.3, 0.3, (2, 5)), rng.uniform(-3, 3, (2, 5))
    )
    Rp, code, speed = pf.path_frame_speed(v, R)
    Rp0, code0 = pf.path_frame_fallback(v, R)
    assert Rp.tobytes() == Rp0.tobytes() and code.tobytes() == code0.tobytes()
    assert speed.shape == (2, 5) and speed.tobytes() == vec.norm(v).tobytes()
