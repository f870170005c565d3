"""Pins of every term and sign of `controllers.fixed_wing.rate_setpoint` (DESIGN.md section 6).

Each test is one hand-built state whose output is derived in closed form in its docstring, so
that a flipped sign, a dropped term, a swapped axis or a wrong limit in the conversion changes a
value it asserts. Conventions (DESIGN.md section 4): NED / FRD, R_ned_frd = [x_B y_B z_B] (body
axes as NED columns), g_ned = [0, 0, g], rates in rad/s. The rotations are built here, not with
the module's helpers: Rx, Ry, Rz are the right-handed elementary rotations, a path frame of
heading chi, flight-path angle gamma and bank phi is R_ned_path = Rz(chi) Ry(gamma) Rx(phi), its
wings-level frame W = Rz(chi) Ry(gamma) = [x_P e_h -e_g] (e_h horizontal to the right, e_g the
upward normal of the path in its vertical plane). A body at angle of attack alpha to its path is
R_ned_frd = R_ned_path Ry(alpha): body z made orthogonal to x_P is then z_P, so the path frame of
the conversion is R_ned_path. Useful identities: x_P x e_h = -e_g, x_P x e_g = e_h, and
e_D = -sin(gamma) x_P - cos(gamma) e_g.

The law's omega enters only through a_cmd = V (omega_z y_P - omega_y z_P), so a test that wants
a given commanded acceleration a (orthogonal to x_P) passes omega = [0, -a.z_P, a.y_P] / V.
Tolerances: a few dozen floating-point operations, 1e-12 unless a test says otherwise.
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers import fixed_wing as fw
from controllers.types import G_MPS2

G = G_MPS2
LIM = fw.FixedWingLimits()
K_BANK = LIM.k_bank_per_s
GMAX = LIM.gamma_max_rad
WIDE = fw.FixedWingLimits(max_rate_frd_rps=(10.0, 10.0, 10.0))
"""The default limits with body-rate limits that never bind: differences of two calls are exact."""
TURNS = fw.TURN_MODES
E_D = np.array([0.0, 0.0, 1.0])
TOL = 1e-12


def Rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def Ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def Rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def flight(V, chi=0.0, gamma=0.0, bank=0.0, alpha=0.0):
    """(vel_ned, R_ned_frd, R_ned_path, W): the path frame Rz(chi) Ry(gamma) Rx(bank), the body
    pitched up from it by alpha, the velocity V x_P."""
    W = Rz(chi) @ Ry(gamma)
    Rp = W @ Rx(bank)
    return V * Rp[:, 0], Rp @ Ry(alpha), Rp, W


def omega_for(a_ned, Rp, V):
    """The law's omega (path axes) whose commanded acceleration is a_ned (orthogonal to x_P)."""
    a = np.asarray(a_ned, dtype=float)
    return np.array([0.0, -a @ Rp[:, 2], a @ Rp[:, 1]]) / V


def euler_zyx(R):
    """(roll, pitch) of R = Rz(psi) Ry(theta) Rx(phi): atan2(R21, R22), -asin(R20)."""
    return np.arctan2(R[2, 1], R[2, 2]), -np.arcsin(R[2, 0])


def matrix_of_quat(q):
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def close(actual, expected, tol=TOL):
    np.testing.assert_allclose(np.asarray(actual, dtype=float), expected, rtol=0.0, atol=tol)


# --- step 1: omega -> a_cmd -----------------------------------------------------------------


@pytest.mark.parametrize("turn", TURNS)
def test_omega_z_is_a_lateral_and_omega_y_a_vertical_command_omega_x_unused(turn):
    """Level flight north, wings level, V = 30, omega = (w_x, 0.02, 0.05).

    x_P = e_N, y_P = e_E, z_P = e_D, so a_cmd = V (0.05 e_E - 0.02 e_D) = (0, 1.5, -0.6): 1.5
    m/s^2 to the right, 0.6 up (a_g = 0.6, inside V k_gamma gamma_max = 2.62). The lift
    L = (L_h, L_g) = (1.5, 0.6 + g): phi_c = atan2(1.5, 0.6 + g), n = |L| / g, gamma_c = 0 +
    0.6 / (V k_gamma) = 0.02. "commanded": the path turns at x_P x a_cmd / V = (0, 0.6, 1.5) /
    30 = (0, 0.02, 0.05). "coordinated" at bank 0: n_now g = L_g, a_turn = L_g (-z_P) + g e_D =
    (0, 0, -0.6), the pull-up alone: (0, 0.02, 0) (the heading waits for the bank). The roll is
    k_bank phi_c (gamma = 0: no feed-forward). Body = path frame, so rate_frd = (k_bank phi_c,
    0.02, 0.05 or 0). omega_x (the paper's roll) is replaced: no effect.
    """
    V = 30.0
    v, R, _, _ = flight(V)
    phi_c = np.arctan2(1.5, 0.6 + G)
    for w_x in (0.0, 0.7, -0.3):
        c = fw.rate_setpoint(np.array([w_x, 0.02, 0.05]), v, R, turn=turn)
        close(c.a_cmd_ned_mps2, [0.0, 1.5, -0.6])
        assert c.bank_cmd_rad == pytest.approx(phi_c, abs=TOL)
        assert c.load_factor == pytest.approx(np.hypot(1.5, 0.6 + G) / G, abs=TOL)
        assert c.gamma_cmd_rad == pytest.approx(0.02, abs=TOL)
        r = 0.05 if turn == "commanded" else 0.0
        close(c.turn_rate_ned_rps, [0.0, 0.02, r])
        close(c.rate_frd_rps, [K_BANK * phi_c, 0.02, r])
        assert not bool(c.any_limited)


# --- the angle-of-attack limit -------------------------------------------------------------


@pytest.mark.parametrize("turn", TURNS)
@pytest.mark.parametrize("alpha, alpha_max, k_alpha", [(0.30, 0.20, 2.0), (0.25, 0.10, 1.5)])
def test_alpha_above_the_limit_lowers_q_by_k_alpha_times_excess(turn, alpha, alpha_max, k_alpha):
    """Level flight north at 30 m/s, wings level, the body pitched up by alpha (R = Ry(alpha)),
    omega = 0.

    The path frame is the identity (body z orthogonalised to x_P = e_N is e_D); a_cmd = 0, phi_c
    = 0, n = 1, and in the coordinated turn a_turn = -g z_P + g_perp = -g e_D + g e_D = 0: no
    turn. The body velocity R^T v = 30 (cos alpha, 0, sin alpha), so the estimate is atan2(w, u)
    = alpha, and the pitch rate is lowered by k_alpha (alpha - alpha_max) (0.2 and 0.225 rad/s,
    inside the 0.5 rad/s pitch-rate limit): rate_frd = (0, -k_alpha (alpha - alpha_max), 0).
    """
    lim = fw.FixedWingLimits(alpha_max_rad=alpha_max, k_alpha_per_s=k_alpha)
    v, R, _, _ = flight(30.0, alpha=alpha)
    c = fw.rate_setpoint(np.zeros(3), v, R, lim, turn=turn)
    assert c.alpha_rad == pytest.approx(alpha, abs=TOL)
    close(c.rate_frd_rps, [0.0, -k_alpha * (alpha - alpha_max), 0.0])
    assert bool(c.alpha_limited) and not bool(c.rate_limited)


def test_alpha_below_the_limit_changes_nothing():
    """alpha = 0.15 below alpha_max = 0.2 (the state of the test above): the excess is
    max(alpha - alpha_max, 0) = 0, the rates those without the limit (zero), not raised."""
    lim = fw.FixedWingLimits(alpha_max_rad=0.2)
    v, R, _, _ = flight(30.0, alpha=0.15)
    c = fw.rate_setpoint(np.zeros(3), v, R, lim)
    assert c.alpha_rad == pytest.approx(0.15, abs=TOL)
    close(c.rate_frd_rps, [0.0, 0.0, 0.0])
    assert not bool(c.alpha_limited)


def test_alpha_is_of_the_air_relative_velocity():
    """Level body flying north at 30 m/s over the ground in an updraft wind = (0, 0, -3) (the air
    moves up). v_air = v - wind = (30, 0, 3): in body axes (a level body) u = 30, w = 3, alpha =
    atan2(3, 30). With alpha_max = 0.05 the only difference from the same call without the limit
    is q lowered by k_alpha (atan2(3, 30) - 0.05) (rate limits wide, so none binds)."""
    v, R, _, _ = flight(30.0)
    wind = np.array([0.0, 0.0, -3.0])
    lim = fw.FixedWingLimits(max_rate_frd_rps=(10.0, 10.0, 10.0), alpha_max_rad=0.05)
    c0 = fw.rate_setpoint(np.zeros(3), v, R, WIDE, wind_ned_mps=wind)
    c1 = fw.rate_setpoint(np.zeros(3), v, R, lim, wind_ned_mps=wind)
    alpha = np.arctan2(3.0, 30.0)
    assert c1.alpha_rad == pytest.approx(alpha, abs=TOL)
    close(c1.rate_frd_rps - c0.rate_frd_rps, [0.0, -lim.k_alpha_per_s * (alpha - 0.05), 0.0])


# --- the pitch-attitude cap ----------------------------------------------------------------


@pytest.mark.parametrize("phi", [0.5, -0.7])
def test_pitch_cap_splits_the_pitch_down_into_q_and_r_by_the_bank(phi):
    """The body is its path frame Rz(0.4) Ry(0.3) Rx(phi): Euler roll phi, pitch theta = 0.3.
    pitch_max 0.2, e = theta - pitch_max = 0.1: q -= k_alpha e cos(phi), r += k_alpha e sin(phi).

    From the ZYX kinematics theta_dot = q cos(phi) - r sin(phi) and psi_dot = (q sin(phi) +
    r cos(phi)) / cos(theta): the change lowers theta_dot by k_alpha e (cos^2 + sin^2) and leaves
    psi_dot unchanged. Asserted as the difference from the same call without the cap (wide rate
    limits), which is (0, -k e cos(phi), k e sin(phi)) exactly."""
    v, R, _, _ = flight(30.0, chi=0.4, gamma=0.3, bank=phi)
    w = np.array([0.0, 0.01, 0.03])
    c0 = fw.rate_setpoint(w, v, R, WIDE)
    c1 = fw.rate_setpoint(w, v, R, WIDE, pitch_max_rad=0.2)
    k, e = WIDE.k_alpha_per_s, 0.1
    d = c1.rate_frd_rps - c0.rate_frd_rps
    close(d, [0.0, -k * e * np.cos(phi), k * e * np.sin(phi)])
    assert d[1] * np.cos(phi) - d[2] * np.sin(phi) == pytest.approx(-k * e, abs=TOL)
    assert d[1] * np.sin(phi) + d[2] * np.cos(phi) == pytest.approx(0.0, abs=TOL)
    assert bool(c1.alpha_limited) and not bool(c0.alpha_limited)


def test_pitch_below_the_cap_changes_nothing():
    """theta = 0.3 under pitch_max = 0.35 (and NaN, unknown): e = max(theta - cap, 0) = 0."""
    v, R, _, _ = flight(30.0, chi=0.4, gamma=0.3, bank=0.5)
    w = np.array([0.0, 0.01, 0.03])
    c0 = fw.rate_setpoint(w, v, R, WIDE)
    for cap in (0.35, np.nan):
        c1 = fw.rate_setpoint(w, v, R, WIDE, pitch_max_rad=cap)
        close(c1.rate_frd_rps, c0.rate_frd_rps, 0.0)
        assert not bool(c1.alpha_limited)


# --- the coordinated turn: gravity off the path, roll feed-forward ---------------------------


@pytest.mark.parametrize("turn", TURNS)
@pytest.mark.parametrize("gamma, psi_dot", [(0.06, 0.15), (-0.05, -0.12), (0.0, 0.2)])
def test_steady_climbing_turn_has_the_euler_rates_and_the_roll_feed_forward(turn, gamma, psi_dot):
    """A steady turn at psi_dot about e_D at constant gamma: omega = R_path^T (0, 0, psi_dot).

    a_cmd = V psi_dot e_D x x_P = V psi_dot cos(gamma) e_h (|e_D x x_P| = cos gamma), so a_g = 0,
    L_h = V psi_dot cos(gamma), L_g = g cos(gamma): the bank phi = atan(V psi_dot / g), n =
    cos(gamma) / cos(phi). The aircraft flies that bank. Coordinated: n_now g = L_g / cos(phi),
    and with z_P = -sin(phi) e_h - cos(phi) e_g, -n_now g z_P = g cos(gamma) (tan(phi) e_h + e_g),
    while gravity off the path g_perp = g (e_D - (e_D . x_P) x_P) = -g cos(gamma) e_g: a_turn =
    V psi_dot cos(gamma) e_h = a_cmd, orthogonal to x_P. The path turn x_P x a_turn / V =
    -psi_dot cos(gamma) e_g, and the roll of W, -chi_dot sin(gamma) with chi_dot = a_h / (V
    cos gamma) = psi_dot, completes it: Omega = psi_dot e_D (e_D = -sin(gamma) x_P - cos(gamma)
    e_g). The body is the path frame (Euler roll phi, pitch gamma): rate_frd = psi_dot R^T e_D =
    (-psi_dot sin(gamma), psi_dot sin(phi) cos(gamma), psi_dot cos(phi) cos(gamma)), DESIGN
    section 6 item 4.
    """
    V = 30.0
    phi = np.arctan(V * psi_dot / G)
    v, R, Rp, W = flight(V, chi=0.9, gamma=gamma, bank=phi)
    c = fw.rate_setpoint(Rp.T @ np.array([0.0, 0.0, psi_dot]), v, R, turn=turn)
    e_h = W[:, 1]
    assert c.bank_rad == pytest.approx(phi, abs=TOL)
    assert c.bank_cmd_rad == pytest.approx(phi, abs=TOL)
    assert c.load_factor == pytest.approx(np.cos(gamma) / np.cos(phi), abs=TOL)
    assert c.load_factor_now == pytest.approx(np.cos(gamma) / np.cos(phi), abs=TOL)
    close(c.a_cmd_ned_mps2, V * psi_dot * np.cos(gamma) * e_h)
    close(c.a_turn_ned_mps2, V * psi_dot * np.cos(gamma) * e_h)
    assert c.a_turn_ned_mps2 @ Rp[:, 0] == pytest.approx(0.0, abs=TOL)
    close(c.turn_rate_ned_rps, psi_dot * np.cos(gamma) * W[:, 2])
    assert c.roll_rate_rps == pytest.approx(-psi_dot * np.sin(gamma), abs=TOL)
    close(
        c.rate_frd_rps,
        psi_dot
        * np.array([-np.sin(gamma), np.sin(phi) * np.cos(gamma), np.cos(phi) * np.cos(gamma)]),
    )
    assert not bool(c.any_limited)


def test_roll_feed_forward_is_dropped_on_a_near_vertical_path():
    """gamma = 83 deg (cos 0.12 < cos 80 deg): no -chi_dot sin(gamma), the roll rate is the bank
    tracking alone, k_bank wrap(phi_c - phi). At gamma = 75 deg the feed-forward is back:
    roll_rate - k_bank wrap(phi_c - phi) = -chi_dot sin(gamma), chi_dot = a_turn . e_h /
    (V cos gamma) (the state banked 0.3 rad, a lateral command of 2 m/s^2)."""
    V = 30.0
    for gamma, ff in ((np.radians(83.0), False), (np.radians(75.0), True)):
        v, R, Rp, W = flight(V, chi=0.2, gamma=gamma, bank=0.3)
        c = fw.rate_setpoint(omega_for(2.0 * W[:, 1], Rp, V), v, R)
        track = K_BANK * (c.bank_cmd_rad - 0.3)
        chi_dot = c.a_turn_ned_mps2 @ W[:, 1] / (V * np.cos(gamma))
        assert abs(chi_dot * np.sin(gamma)) > 0.05
        want = track - chi_dot * np.sin(gamma) if ff else track
        assert c.roll_rate_rps == pytest.approx(want, abs=1e-9)


# --- bank tracking; "coordinated" vs "commanded" ---------------------------------------------


def test_straight_command_from_a_bank_rolls_out_and_the_two_turn_modes_differ():
    """Level flight north at 30 m/s banked phi = 0.2, omega = 0: a_cmd = 0, phi_c = 0, n = 1; the
    roll rate k_bank (0 - 0.2) = -0.4.

    "commanded": the path turn is x_P x a_cmd / V = 0, so rate_frd = (-0.4, 0, 0).
    "coordinated": n_now = L_g / (g cos phi) = 1 / cos(phi); with z_P = (0, -sin phi, cos phi),
    a_turn = -n_now g z_P + g e_D = (0, g tan(phi), 0): the turn the bank makes, psi_dot = g
    tan(phi) / V about e_D; the body (= path frame Rx(phi)) sees R^T e_D = (0, sin phi, cos phi):
    rate_frd = (-0.4, psi_dot sin(phi), psi_dot cos(phi)).
    """
    V, phi = 30.0, 0.2
    v, R, _, _ = flight(V, bank=phi)
    cm = fw.rate_setpoint(np.zeros(3), v, R, turn="commanded")
    cc = fw.rate_setpoint(np.zeros(3), v, R, turn="coordinated")
    for c in (cm, cc):
        assert c.bank_cmd_rad == pytest.approx(0.0, abs=TOL)
        assert c.roll_rate_rps == pytest.approx(-K_BANK * phi, abs=TOL)
        close(c.a_cmd_ned_mps2, [0.0, 0.0, 0.0])
    close(cm.rate_frd_rps, [-K_BANK * phi, 0.0, 0.0])
    assert cm.load_factor_now == pytest.approx(1.0, abs=TOL)
    psi_dot = G * np.tan(phi) / V
    assert cc.load_factor_now == pytest.approx(1.0 / np.cos(phi), abs=TOL)
    close(cc.a_turn_ned_mps2, [0.0, G * np.tan(phi), 0.0])
    close(cc.turn_rate_ned_rps, [0.0, 0.0, psi_dot])
    close(cc.rate_frd_rps, [-K_BANK * phi, psi_dot * np.sin(phi), psi_dot * np.cos(phi)])


def test_bank_error_is_wrapped_the_short_way_round():
    """Level, north, nearly inverted at bank -2.8 rad, a lateral command a = g tan(0.5) e_E so
    that phi_c = atan2(a_h, |L_g|) = 0.5. The error 0.5 + 2.8 = 3.3 > pi wraps to 3.3 - 2 pi:
    roll_rate = k_bank (3.3 - 2 pi) = -5.97 (before the 0.8 rad/s roll limit: p = -0.8)."""
    V = 30.0
    v, R, Rp, _ = flight(V, bank=-2.8)
    for turn in TURNS:
        c = fw.rate_setpoint(omega_for([0.0, G * np.tan(0.5), 0.0], Rp, V), v, R, turn=turn)
        assert c.bank_cmd_rad == pytest.approx(0.5, abs=TOL)
        assert c.roll_rate_rps == pytest.approx(K_BANK * (3.3 - 2.0 * np.pi), abs=1e-12)
        assert c.rate_frd_rps[0] == pytest.approx(-LIM.max_rate_frd_rps[0], abs=TOL)
        assert bool(c.rate_limited)


def test_coordinated_turn_beyond_85_deg_of_bank_holds_n_min():
    """Coordinated, level, north, bank 1.52 rad (87 deg, cos below cos 85 deg), omega = 0: no
    vertical lift from the bank, n_now = n_min, a_turn = -n_min g z_P + g e_D with z_P = (0,
    -sin 1.52, cos 1.52)."""
    v, R, Rp, _ = flight(30.0, bank=1.52)
    c = fw.rate_setpoint(np.zeros(3), v, R, turn="coordinated")
    assert c.load_factor_now == pytest.approx(LIM.n_min, abs=TOL)
    close(c.a_turn_ned_mps2, -LIM.n_min * G * Rp[:, 2] + G * E_D)


def test_coordinated_load_factor_now_is_held_within_n_min_and_n_hi():
    """n_now = L_g / (g cos(bank)) (L_g after the limits) within [n_min, n_hi], level, north:
    - bank 1.3 rad, omega = 0: L_g = g, 1 / cos(1.3) = 3.74 -> n_max 1.8;
    - bank 0.7 with the stall envelope (n_ref 30, V_a 24: n_hi = 1.8 (24/30)^2 = 1.152):
      1 / cos(0.7) = 1.31 -> 1.152;
    - bank 0, the push-over a = (0, 2, 15) (wide flight-path bounds): phi_c = atan2(2, 15 - g),
      n_c = n_min, L_g = n_min g cos(phi_c), so L_g / g = 0.47 -> n_min.
    Each time a_turn = -n_now g z_P + g e_D."""
    V = 30.0
    envelope = fw.FixedWingLimits(n_ref_airspeed_mps=30.0)
    cases = (
        (1.3, np.zeros(3), LIM, {}, LIM.n_max),
        (0.7, np.zeros(3), envelope, {"airspeed_mps": 24.0}, LIM.n_max * (24.0 / 30.0) ** 2),
        (0.0, [0.0, 2.0, 15.0], LIM, {"gamma_bounds_rad": (-1.5, 1.5)}, LIM.n_min),
    )
    for bank, a, lim, kw, n_now in cases:
        v, R, Rp, _ = flight(V, bank=bank)
        c = fw.rate_setpoint(omega_for(a, Rp, V), v, R, lim, turn="coordinated", **kw)
        assert c.load_factor_now == pytest.approx(n_now, abs=TOL)
        close(c.a_turn_ned_mps2, -n_now * G * Rp[:, 2] + G * E_D)


def test_below_one_metre_per_second_the_path_does_not_turn():
    """|v| = 0.5 m/s: the path frame is the body frame Ry(0.3) Rx(0.3) (gamma 0.3, bank 0.3), V
    = 0, so a_cmd = 0 and phi_c = 0. No path turn, no roll feed-forward, the flight path held:
    rate_frd = k_bank (0 - 0.3) x_B = (-0.6, 0, 0), gamma_c = gamma = 0.3, and the attitude
    target W Ry(0) Rx(0) (R_path^T R) = W: pitch_cmd 0.3, roll_cmd 0."""
    R = Ry(0.3) @ Rx(0.3)
    c = fw.rate_setpoint(np.array([0.0, 0.1, 0.2]), np.array([0.5, 0.0, 0.0]), R)
    close(c.turn_rate_ned_rps, [0.0, 0.0, 0.0])
    close(c.rate_frd_rps, [-K_BANK * 0.3, 0.0, 0.0])
    assert c.gamma_cmd_rad == pytest.approx(0.3, abs=TOL)
    assert c.pitch_cmd_rad == pytest.approx(0.3, abs=TOL)
    assert c.roll_cmd_rad == pytest.approx(0.0, abs=TOL)


# --- the flight-path push-back and bounds ---------------------------------------------------


@pytest.mark.parametrize("turn", TURNS)
@pytest.mark.parametrize("sign", [+1.0, -1.0])
def test_flight_path_beyond_the_limit_is_pushed_back_at_k_gamma(turn, sign):
    """Wings level, heading 1.0, gamma = +-0.14 rad (beyond gamma_max 0.0873), omega = 0, k_gamma
    1.5. a_g = 0 is outside [V k (-gmax - gamma), V k (gmax - gamma)], so it is the near bound,
    a_g = V k (sign gmax - gamma) (pushed back, not cut to 0). n = (a_g + g cos gamma) / g (wings
    level), a_cmd = a_g e_g, and in either turn mode the path turns at x_P x a_g e_g / V =
    k (sign gmax - gamma) e_h: the body (= the path frame, W) pitches at q = k (sign gmax -
    gamma) (-0.079 or +0.079 rad/s). gamma_c = gamma + a_g / (V k) = sign gmax."""
    V, gamma, k = 30.0, sign * 0.14, 1.5
    lim = fw.FixedWingLimits(k_gamma_per_s=k)
    v, R, _, W = flight(V, chi=1.0, gamma=gamma)
    c = fw.rate_setpoint(np.zeros(3), v, R, lim, turn=turn)
    a_g = V * k * (sign * GMAX - gamma)
    close(c.a_cmd_ned_mps2, a_g * -W[:, 2])
    assert c.load_factor == pytest.approx((a_g + G * np.cos(gamma)) / G, abs=TOL)
    close(c.rate_frd_rps, [0.0, k * (sign * GMAX - gamma), 0.0])
    assert c.gamma_cmd_rad == pytest.approx(sign * GMAX, abs=TOL)
    assert bool(c.gamma_limited)


def test_given_flight_path_bounds_replace_plus_minus_gamma_max():
    """Level, wings level, omega = 0, k_gamma 1: q = k (bound - gamma) at the bound it violates.
    - (-0.3, -0.1): a_g = 0 above V k (-0.1 - 0): q = -0.1, gamma_c = -0.1;
    - (0.2, 0.3): the lower bound is first clipped to gamma_max (0.0873), q = +gamma_max;
    - (NaN, NaN): +-gamma_max, and level flight inside them: q = 0;
    - at gamma = -0.5, (-0.4, -0.3): the lower bound may go below -gamma_max, q = -0.4 + 0.5;
    - (0.05, -0.2): the upper bound is raised to the lower one, both 0.05: q = +0.05."""
    for gamma, bounds, q in (
        (0.0, (-0.3, -0.1), -0.1),
        (0.0, (0.05, -0.2), 0.05),
        (0.0, (0.2, 0.3), GMAX),
        (0.0, (np.nan, np.nan), 0.0),
        (-0.5, (-0.4, -0.3), 0.1),
    ):
        v, R, _, _ = flight(30.0, gamma=gamma)
        c = fw.rate_setpoint(np.zeros(3), v, R, gamma_bounds_rad=bounds)
        close(c.rate_frd_rps, [0.0, q, 0.0])
        assert c.gamma_cmd_rad == pytest.approx(gamma + q, abs=TOL)


def test_gamma_offset_is_added_before_the_bounds():
    """Level, wings level, omega = 0, k_gamma 2: the offset adds V k off to a_g, so q = k off and
    gamma_c = off (0.03 inside the bounds); 0.2 is clipped to the bound (q = k gamma_max); NaN
    adds nothing."""
    k = 2.0
    lim = fw.FixedWingLimits(k_gamma_per_s=k)
    v, R, _, _ = flight(30.0)
    for off, q in ((0.03, k * 0.03), (-0.03, -k * 0.03), (0.2, k * GMAX), (np.nan, 0.0)):
        c = fw.rate_setpoint(np.zeros(3), v, R, lim, gamma_offset_rad=off)
        close(c.rate_frd_rps, [0.0, q, 0.0])
        assert c.gamma_cmd_rad == pytest.approx(q / k, abs=TOL)


# --- the bank and load-factor limits --------------------------------------------------------


@pytest.mark.parametrize("side", [+1.0, -1.0])
def test_bank_limit_keeps_the_vertical_part_of_the_lift(side):
    """Level, north, wings level, a lateral command side g tan(60 deg): phi_raw = 60 deg, cut to
    side phi_max (40 deg). n = L_g / (g cos phi_c) = 1 / cos(40 deg) (1.305 < n_max): the
    vertical part of the lift g is kept, a_cmd = (0, side g tan(40 deg), 0), no sink.
    "commanded": roll k_bank phi_c = 1.40 (cut to 0.8), the path turn x_P x a_cmd / V = (0, 0,
    side g tan(40 deg) / V): rate_frd = (side 0.8, 0, side g tan(40 deg) / V).
    "coordinated" at bank 0: n_now g = L_g, a_turn = -g z_P + g e_D = 0: rate_frd = (side 0.8, 0,
    0), the heading waits for the bank."""
    V, pm = 30.0, LIM.phi_max_rad
    v, R, Rp, _ = flight(V)
    w = omega_for([0.0, side * G * np.tan(np.radians(60.0)), 0.0], Rp, V)
    cm = fw.rate_setpoint(w, v, R, turn="commanded")
    cc = fw.rate_setpoint(w, v, R, turn="coordinated")
    for c in (cm, cc):
        assert c.bank_cmd_rad == pytest.approx(side * pm, abs=TOL)
        assert c.load_factor == pytest.approx(1.0 / np.cos(pm), abs=TOL)
        close(c.a_cmd_ned_mps2, [0.0, side * G * np.tan(pm), 0.0])
        assert c.roll_rate_rps == pytest.approx(side * K_BANK * pm, abs=TOL)
        assert bool(c.bank_limited) and not bool(c.load_limited)
    close(cm.rate_frd_rps, [side * 0.8, 0.0, side * G * np.tan(pm) / V])
    close(cc.rate_frd_rps, [side * 0.8, 0.0, 0.0])
    assert cm.load_factor_now == pytest.approx(1.0 / np.cos(pm), abs=TOL)
    assert cc.load_factor_now == pytest.approx(1.0, abs=TOL)


def test_load_factor_limits_and_the_downward_lift_request():
    """Level, north, wings level, flight-path bounds (-1.5, 1.5) so only n limits (V k 1.5 = 45).
    - a_g = 20 up: n_raw = (20 + g) / g = 3.04 -> n_max 1.8, a_cmd = -(1.8 g - g) e_D;
    - a_g = 8 down: n_raw = (g - 8) / g = 0.18 -> n_min 0.5, a_cmd = +(g - 0.5 g) e_D;
    - a = (0, 2, +15): L_g = g - 15 < 0 (a lift downward): phi_c = atan2(2, |L_g|) (a push-over,
      not inverted: 0.368 rad), n = n_min, a_cmd = n_min g (sin phi_c e_E - cos phi_c e_D) + g e_D.
    """
    V = 30.0
    v, R, Rp, _ = flight(V)
    n_max, n_min = LIM.n_max, LIM.n_min
    phi = np.arctan2(2.0, 15.0 - G)
    for a, n, phi_c, a_cmd in (
        ([0.0, 0.0, -20.0], n_max, 0.0, [0.0, 0.0, -(n_max - 1.0) * G]),
        ([0.0, 0.0, 8.0], n_min, 0.0, [0.0, 0.0, (1.0 - n_min) * G]),
        (
            [0.0, 2.0, 15.0],
            n_min,
            phi,
            [0.0, n_min * G * np.sin(phi), G - n_min * G * np.cos(phi)],
        ),
    ):
        c = fw.rate_setpoint(omega_for(a, Rp, V), v, R, gamma_bounds_rad=(-1.5, 1.5))
        assert c.load_factor == pytest.approx(n, abs=TOL)
        assert c.bank_cmd_rad == pytest.approx(phi_c, abs=TOL)
        close(c.a_cmd_ned_mps2, a_cmd)
        assert bool(c.load_limited) and not bool(c.bank_limited)


# --- the stall envelope ---------------------------------------------------------------------


@pytest.mark.parametrize("side", [+1.0, -1.0])
def test_stall_envelope_lowers_n_max_by_airspeed_squared_and_banks_less(side):
    """n_ref = 30 m/s, level, wings level, a lateral request side g tan(60 deg) (bank-limited).
    - V_a = 24: n_hi = n_max (24/30)^2 = 1.152 < 1 / cos(40 deg) = 1.305, so the bank gives way:
      cos(phi_c) = L_g / (n_hi g) = 1 / n_hi, n = n_hi, a_cmd = (0, side g tan(phi_c), 0), the
      vertical part kept;
    - V_a = 10: n_max (1/3)^2 = 0.2, raised to n_min 0.5: no bank carries L_g = g, so wings level
      and n = 0.5: a_cmd = (0, 0, 0.5 g), a sink;
    - V_a NaN (unknown): the speed 30 stands in, n_hi = n_max: the plain bank limit (40 deg)."""
    V, n_max = 30.0, LIM.n_max
    lim = fw.FixedWingLimits(n_ref_airspeed_mps=30.0)
    v, R, Rp, _ = flight(V)
    w = omega_for([0.0, side * G * np.tan(np.radians(60.0)), 0.0], Rp, V)
    n_hi = n_max * (24.0 / 30.0) ** 2
    phi_keep = np.arccos(1.0 / n_hi)
    pm = LIM.phi_max_rad
    for va, phi_c, n, a_cmd in (
        (24.0, side * phi_keep, n_hi, [0.0, side * G * np.tan(phi_keep), 0.0]),
        (10.0, 0.0, LIM.n_min, [0.0, 0.0, (1.0 - LIM.n_min) * G]),
        (np.nan, side * pm, 1.0 / np.cos(pm), [0.0, side * G * np.tan(pm), 0.0]),
    ):
        c = fw.rate_setpoint(w, v, R, lim, airspeed_mps=va)
        assert c.bank_cmd_rad == pytest.approx(phi_c, abs=1e-12)
        assert c.load_factor == pytest.approx(n, abs=1e-12)
        close(c.a_cmd_ned_mps2, a_cmd, 1e-12)
        assert bool(c.bank_limited)


# --- the wind: the along-track part of a_cmd ------------------------------------------------


@pytest.mark.parametrize("turn", TURNS)
def test_with_wind_the_lift_turns_the_air_relative_path(turn):
    """Ground velocity v = (30, 0, 0), wind (0, 5, 0): v_a = (30, -5, 0), V_a = sqrt(925), x_a =
    v_a / V_a, e_h = e_D x x_a / |.| = (5, 30, 0) / V_a. The law turns the ground track at 0.1
    rad/s about e_D: a = V_g 0.1 e_D x e_N = (0, 3, 0) (the ground speed V_g = 30). Its part
    along x_a (-15 / V_a x_a) is removed: a_cmd = a_h e_h, a_h = a . e_h = 90 / V_a, a_g = 0;
    phi_c = atan(a_h / g), n = 1 / cos(phi_c). The body wings level along v_a (R = Rz(atan2(-5,
    30))): the path turns at x_a x a_cmd / V_a = (a_h / V_a) e_D (the air-relative speed), the
    roll k_bank phi_c: rate_frd = (k_bank phi_c, 0, a_h / V_a) commanded. Coordinated at bank 0
    the heading waits: (k_bank phi_c, 0, 0). alpha = 0, airspeed_est = V_a.
    """
    v = np.array([30.0, 0.0, 0.0])
    wind = np.array([0.0, 5.0, 0.0])
    Va = np.sqrt(925.0)
    R = Rz(np.arctan2(-5.0, 30.0))
    w = np.array([0.0, 0.0, 0.1])  # the track frame is the identity: omega is (0, 0, psi_dot)
    c = fw.rate_setpoint(w, v, R, wind_ned_mps=wind, turn=turn)
    a_h = 90.0 / Va
    e_h = np.array([5.0, 30.0, 0.0]) / Va
    phi_c = np.arctan(a_h / G)
    assert c.airspeed_est_mps == pytest.approx(Va, abs=TOL)
    close(c.R_ned_path[:, 0], np.array([30.0, -5.0, 0.0]) / Va)
    close(c.a_cmd_ned_mps2, a_h * e_h)
    assert c.bank_cmd_rad == pytest.approx(phi_c, abs=TOL)
    assert c.load_factor == pytest.approx(1.0 / np.cos(phi_c), abs=TOL)
    assert c.alpha_rad == pytest.approx(0.0, abs=TOL)
    r = a_h / Va if turn == "commanded" else 0.0
    close(c.rate_frd_rps, [K_BANK * phi_c, 0.0, r])
    assert not bool(c.air_fallback)


def test_wind_equal_to_the_ground_velocity_falls_back_to_the_track_frame():
    """wind = v: |v_a| = 0 < 1 m/s, the track frame stands in: the same output as no wind."""
    v, R, Rp, _ = flight(30.0, chi=0.3, bank=0.1)
    w = np.array([0.0, 0.02, 0.04])
    c0 = fw.rate_setpoint(w, v, R)
    c1 = fw.rate_setpoint(w, v, R, wind_ned_mps=v.copy())
    assert bool(c1.air_fallback)
    close(c1.rate_frd_rps, c0.rate_frd_rps, 0.0)
    close(c1.a_cmd_ned_mps2, c0.a_cmd_ned_mps2, 0.0)


# --- the ArduPilot attitude form ------------------------------------------------------------


@pytest.mark.parametrize("turn", TURNS)
def test_attitude_target_is_W_Ry_Rx_Rpath_T_R_as_euler_and_quaternion(turn):
    """Heading chi = 1.0, gamma = 0.03, bank 0.1, alpha 0.08 (R = W Rx(0.1) Ry(0.08)), V = 30,
    k_gamma = 2, a command a_h = 2.0 right, a_g = 0.9 up (inside V k (gmax - gamma) = 3.4).
    phi_c = atan2(2.0, 0.9 + g cos(gamma)), gamma_c = gamma + 0.9 / (V k) = 0.045. The target is
    W Ry(gamma_c - gamma) Rx(phi_c) (R_path^T R) with R_path^T R = Ry(alpha) and W = Rz(chi)
    Ry(gamma): R_cmd = Rz(chi) Ry(gamma_c) Rx(phi_c) Ry(alpha). roll_cmd, pitch_cmd are its ZYX
    Euler angles (atan2(R21, R22), -asin(R20)), quat_wxyz its quaternion (w >= 0)."""
    V, chi, gamma, bank, alpha, k = 30.0, 1.0, 0.03, 0.1, 0.08, 2.0
    lim = fw.FixedWingLimits(k_gamma_per_s=k)
    v, R, Rp, W = flight(V, chi=chi, gamma=gamma, bank=bank, alpha=alpha)
    a = 2.0 * W[:, 1] + 0.9 * -W[:, 2]
    c = fw.rate_setpoint(omega_for(a, Rp, V), v, R, lim, turn=turn)
    phi_c = np.arctan2(2.0, 0.9 + G * np.cos(gamma))
    gamma_c = gamma + 0.9 / (V * k)
    assert c.gamma_cmd_rad == pytest.approx(gamma_c, abs=TOL)
    R_cmd = Rz(chi) @ Ry(gamma_c) @ Rx(phi_c) @ Ry(alpha)
    roll, pitch = euler_zyx(R_cmd)
    assert c.roll_cmd_rad == pytest.approx(roll, abs=1e-12)
    assert c.pitch_cmd_rad == pytest.approx(pitch, abs=1e-12)
    close(matrix_of_quat(c.quat_wxyz), R_cmd, 1e-12)
    assert c.quat_wxyz[0] >= 0.0


def test_attitude_target_of_a_push_back_is_the_bound_plus_alpha():
    """Wings level, heading 0, gamma = 0.14 above gamma_max, alpha 0.05, omega = 0: phi_c = 0,
    gamma_c = gamma_max: R_cmd = Ry(gamma_max) Ry(alpha), pitch_cmd = gamma_max + alpha, roll 0."""
    v, R, _, _ = flight(30.0, gamma=0.14, alpha=0.05)
    c = fw.rate_setpoint(np.zeros(3), v, R)
    assert c.pitch_cmd_rad == pytest.approx(GMAX + 0.05, abs=1e-12)
    assert c.roll_cmd_rad == pytest.approx(0.0, abs=1e-12)


def test_attitude_target_of_a_load_limited_pull_out_stays_within_the_bounds():
    """Wings level, heading 0, a dive at gamma = -0.5, omega = 0: the push-back asks a_g = V k
    (-gmax + 0.5) = 12.4, n = (12.4 + g cos 0.5) / g = 2.14, cut to n_max 1.8: a_g = 1.8 g -
    g cos(0.5) = 9.05, q = a_g / V = 0.30. gamma + a_g / (V k) = -0.198 is below the lower bound:
    gamma_c = -gmax, the pitch target -gmax (alpha 0)."""
    V, gamma = 30.0, -0.5
    v, R, _, _ = flight(V, gamma=gamma)
    c = fw.rate_setpoint(np.zeros(3), v, R)
    a_g = LIM.n_max * G - G * np.cos(gamma)
    close(c.rate_frd_rps, [0.0, a_g / V, 0.0])
    assert gamma + a_g / V < -GMAX - 0.1
    assert c.gamma_cmd_rad == pytest.approx(-GMAX, abs=TOL)
    assert c.pitch_cmd_rad == pytest.approx(-GMAX, abs=TOL)
    assert bool(c.load_limited) and bool(c.gamma_limited)


# --- body-rate limits; invalid rows --------------------------------------------------------


def test_each_body_rate_axis_is_cut_to_its_own_limit():
    """A climbing turn with a bank error (heading 0.5, gamma 0.05, bank 0.3, a = 6 right, 1 up):
    its unlimited rates (wide limits) exceed (0.05, 0.04, 0.03) on every axis; with those limits
    each axis is its own limit times its sign, and the limit is reported; with one of them alone
    only that axis is cut."""
    V = 30.0
    v, R, Rp, W = flight(V, chi=0.5, gamma=0.05, bank=0.3)
    w = omega_for(6.0 * W[:, 1] - 1.0 * W[:, 2], Rp, V)
    raw = fw.rate_setpoint(w, v, R, WIDE).rate_frd_rps
    r_max = np.array([0.05, 0.04, 0.03])
    assert np.all(np.abs(raw) > r_max)
    lim = fw.FixedWingLimits(max_rate_frd_rps=tuple(r_max))
    c = fw.rate_setpoint(w, v, R, lim)
    close(c.rate_frd_rps, np.sign(raw) * r_max, 0.0)
    assert bool(c.rate_limited)
    for axis in range(3):  # one axis limited at a time: only it is cut, and it is reported
        one = np.full(3, 10.0)
        one[axis] = r_max[axis]
        c = fw.rate_setpoint(w, v, R, fw.FixedWingLimits(max_rate_frd_rps=tuple(one)))
        want = raw.copy()
        want[axis] = np.sign(raw[axis]) * r_max[axis]
        close(c.rate_frd_rps, want, 0.0)
        assert bool(c.rate_limited), axis


def test_invalid_rows_are_zeroed_and_the_good_row_is_untouched():
    """Rows: a good climbing turn; NaN omega; an infinite velocity; R scaled by 1.01 (not
    orthogonal); a reflection diag(1, 1, -1) (R^T R = I, det -1); a speed of 2e4 m/s (above
    MAX_SPEED_MPS); a shear (det 1, R^T R != I). Every bad row: valid False, rates 0, bank and
    bank_cmd 0, n 1, quaternion (1, 0, 0, 0), path frame I; the good row the same bits as its
    call alone."""
    V = 30.0
    v, R, Rp, _ = flight(V, chi=0.7, gamma=0.04, bank=0.25)
    w = np.array([0.0, 0.01, 0.05])
    shear = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    ws = np.array([w, [np.nan, 0.0, 0.0], w, w, w, w, w])
    vs = np.array([v, v, [np.inf, 0.0, 0.0], v, v, [2.0e4, 0.0, 0.0], v])
    Rs = np.array([R, R, R, 1.01 * R, np.diag([1.0, 1.0, -1.0]), np.eye(3), shear])
    c = fw.rate_setpoint(ws, vs, Rs)
    one = fw.rate_setpoint(w, v, R)
    assert c.valid.tolist() == [True, False, False, False, False, False, False]
    close(c.rate_frd_rps[0], one.rate_frd_rps, 0.0)
    close(c.quat_wxyz[0], one.quat_wxyz, 0.0)
    assert np.linalg.norm(one.rate_frd_rps) > 0.05
    close(c.rate_frd_rps[1:], 0.0, 0.0)
    close(c.bank_rad[1:], 0.0, 0.0)
    close(c.bank_cmd_rad[1:], 0.0, 0.0)
    close(c.load_factor[1:], 1.0, 0.0)
    close(c.load_factor_now[1:], 1.0, 0.0)
    close(c.quat_wxyz[1:], np.tile([1.0, 0.0, 0.0, 0.0], (6, 1)), 0.0)
    close(c.R_ned_path[1:], np.tile(np.eye(3), (6, 1, 1)), 0.0)
    for name in ("rate_frd_rps", "quat_wxyz", "a_cmd_ned_mps2", "roll_cmd_rad", "alpha_rad"):
        assert np.all(np.isfinite(getattr(c, name))), name
