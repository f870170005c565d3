"""The fixed-wing conversion (DESIGN.md section 6): closed-form cases, each limit, signs, batches.

Each closed-form case names its own tolerance: the conversion is a few dozen floating-point
operations, so exact identities hold to 1e-12 and trigonometric round trips to 1e-9.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers import attitude, so3
from controllers import fixed_wing as fw
from controllers import path_frame as pf
from controllers.airspeed_hold import AirspeedHold
from controllers.types import G_MPS2

G = G_MPS2
LIM = fw.FixedWingLimits()
TURNS = fw.TURN_MODES


def aircraft(V, bank, gamma, chi, alpha=0.0, beta=0.0):
    """(vel_ned, R_ned_frd, R_ned_path) with the path frame Rz(chi) Ry(gamma) Rx(bank) and the body
    pitched up by alpha and yawed by -beta from it (so the velocity in body axes has the angle of
    attack alpha and the sideslip beta)."""
    Rp = so3.matrix_from_euler(bank, gamma, chi)
    R = Rp @ so3.matrix_from_euler(0.0, alpha, 0.0) @ so3.matrix_from_euler(0.0, 0.0, -beta)
    return V * Rp[:, 0], R, Rp


def euler_rates(psi_dot, R):
    """Body rates of a steady turn at constant Euler roll and pitch (FACTS.md): the closed form."""
    phi, theta, _ = so3.euler_from_matrix(R)
    return np.array(
        [
            -psi_dot * np.sin(theta),
            psi_dot * np.sin(phi) * np.cos(theta),
            psi_dot * np.cos(phi) * np.cos(theta),
        ]
    )


def turn_omega(psi_dot, Rp):
    """The paper's omega (path axes) of a path frame turning about the vertical at psi_dot."""
    return Rp.T @ np.array([0.0, 0.0, psi_dot])


def no_flags(c):
    return not bool(np.any(c.any_limited))


# --- closed-form cases ----------------------------------------------------------------------


@pytest.mark.parametrize("turn", TURNS)
@pytest.mark.parametrize("V", [22.0, 30.0, 40.0])
@pytest.mark.parametrize("alpha_deg, beta_deg", [(0.0, 0.0), (6.0, 0.0), (5.0, 3.0)])
def test_straight_and_level_with_R_d_equal_R_path_gives_zero_rates_and_trim_thrust(
    turn, V, alpha_deg, beta_deg
):
    v, R, Rp = aircraft(V, 0.0, 0.0, 0.7, np.radians(alpha_deg), np.radians(beta_deg))
    R_path = pf.path_frame(v, R)
    omega = attitude.omega_control(R_path, R_path, k_w=1.3)
    c = fw.rate_setpoint(omega, v, R, turn=turn)
    np.testing.assert_allclose(c.rate_frd_rps, 0.0, atol=1e-12)
    assert c.bank_cmd_rad == pytest.approx(0.0, abs=1e-12)
    assert c.load_factor == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(c.a_cmd_ned_mps2, 0.0, atol=1e-12)
    assert no_flags(c) and bool(c.valid)
    hold = AirspeedHold(1)
    thrust = hold.update(0.02, V, V, c.gamma_rad)
    assert thrust[0] == pytest.approx(hold.gains.trim_thrust, abs=1e-12)


@pytest.mark.parametrize("turn", TURNS)
@pytest.mark.parametrize("V", [22.0, 30.0, 40.0])
@pytest.mark.parametrize("direction", [+1.0, -1.0])
@pytest.mark.parametrize("alpha_deg", [0.0, 6.0])
def test_steady_level_turn_bank_and_body_rates(turn, V, direction, alpha_deg):
    mu = np.radians(30.0)  # inside phi_max
    psi_dot = direction * G * np.tan(mu) / V
    bank = np.arctan(V * psi_dot / G)
    v, R, Rp = aircraft(V, bank, 0.0, 1.1, np.radians(alpha_deg))
    c = fw.rate_setpoint(turn_omega(psi_dot, Rp), v, R, turn=turn)
    assert c.bank_cmd_rad == pytest.approx(np.arctan(V * psi_dot / G), abs=1e-12)
    assert c.load_factor == pytest.approx(1.0 / np.cos(bank), abs=1e-12)
    np.testing.assert_allclose(c.rate_frd_rps, euler_rates(psi_dot, R), atol=1e-12)
    if alpha_deg == 0.0:  # the body is the path frame: Euler roll is the bank, pitch zero
        phi, theta, _ = so3.euler_from_matrix(R)
        assert phi == pytest.approx(bank, abs=1e-12) and theta == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose(
            c.rate_frd_rps, [0.0, psi_dot * np.sin(bank), psi_dot * np.cos(bank)], atol=1e-12
        )
    # horizontal centripetal acceleration V psi_dot, to the inside of the turn
    np.testing.assert_allclose(c.a_cmd_ned_mps2[2], 0.0, atol=1e-12)
    assert np.linalg.norm(c.a_cmd_ned_mps2) == pytest.approx(V * abs(psi_dot), rel=1e-12)
    assert no_flags(c)
    # the ArduPilot form of a steady turn is the present attitude
    phi, theta, _ = so3.euler_from_matrix(R)
    assert c.roll_cmd_rad == pytest.approx(phi, abs=1e-9)
    assert c.pitch_cmd_rad == pytest.approx(theta, abs=1e-9)


@pytest.mark.parametrize("turn", TURNS)
@pytest.mark.parametrize("alpha_deg, beta_deg", [(0.0, 0.0), (6.0, 0.0)])
def test_wings_level_pull_up_gives_pure_q(turn, alpha_deg, beta_deg):
    V, q0 = 30.0, 0.1  # a_g = V q0 = 3 m/s^2: inside the flight-path bound at gamma_max 10 deg
    lim = fw.FixedWingLimits(gamma_max_rad=np.radians(10.0))
    assert V * q0 < V * lim.k_gamma_per_s * lim.gamma_max_rad  # not flight-path limited
    v, R, Rp = aircraft(V, 0.0, 0.0, -2.0, np.radians(alpha_deg), np.radians(beta_deg))
    c = fw.rate_setpoint(np.array([0.0, q0, 0.0]), v, R, lim, turn=turn)
    np.testing.assert_allclose(c.rate_frd_rps, [0.0, q0, 0.0], atol=1e-12)
    assert c.load_factor == pytest.approx(1.0 + V * q0 / G, abs=1e-12)
    assert c.bank_cmd_rad == pytest.approx(0.0, abs=1e-15)
    assert no_flags(c)
    # the ArduPilot form: nose up by the commanded flight-path change a_g / (V k_gamma)
    assert c.gamma_cmd_rad == pytest.approx(q0 / lim.k_gamma_per_s, abs=1e-12)
    _, theta, _ = so3.euler_from_matrix(R)
    assert c.pitch_cmd_rad == pytest.approx(theta + q0 / lim.k_gamma_per_s, abs=1e-12)


@pytest.mark.parametrize("turn", TURNS)
@pytest.mark.parametrize("direction", [+1.0, -1.0])
@pytest.mark.parametrize("gamma_deg", [3.0, -3.0])
def test_climbing_turn_holds_bank_and_has_the_euler_rates(turn, direction, gamma_deg):
    V, mu, gamma = 30.0, np.radians(25.0), np.radians(gamma_deg)
    psi_dot = direction * G * np.tan(mu) / V
    bank = np.arctan(V * psi_dot / G)  # the path bank of a steady turn at constant gamma
    v, R, Rp = aircraft(V, bank, gamma, 0.4, np.radians(5.0))
    c = fw.rate_setpoint(turn_omega(psi_dot, Rp), v, R, turn=turn)
    assert c.bank_cmd_rad == pytest.approx(bank, abs=1e-12)
    assert c.gamma_rad == pytest.approx(gamma, abs=1e-12)
    assert c.load_factor == pytest.approx(np.cos(gamma) / np.cos(bank), abs=1e-12)
    # the roll of the wings-level frame (-psi_dot sin gamma) is fed forward: Euler rates exactly
    np.testing.assert_allclose(c.rate_frd_rps, euler_rates(psi_dot, R), atol=1e-12)
    assert c.roll_rate_rps == pytest.approx(-psi_dot * np.sin(gamma), abs=1e-12)
    assert no_flags(c)


# --- the path frame ---------------------------------------------------------------------------


@pytest.mark.parametrize("alpha_deg, beta_deg", [(8.0, 0.0), (0.0, 6.0), (7.0, -4.0)])
def test_path_frame_with_alpha_and_beta(alpha_deg, beta_deg):
    al, be = np.radians(alpha_deg), np.radians(beta_deg)
    R = so3.matrix_from_euler(0.2, 0.1, 2.5)
    v_frd = 27.0 * np.array([np.cos(al) * np.cos(be), np.sin(be), np.sin(al) * np.cos(be)])
    v = R @ v_frd
    Rp, code = pf.path_frame_fallback(v, R)
    assert code == pf.PATH_OK
    assert bool(so3.is_rotation(Rp, 1e-12))
    np.testing.assert_allclose(Rp[:, 0], v / 27.0, atol=1e-15)
    # z_P in body axes: e_z minus its part along x_P, normalised (closed form)
    x_b = v_frd / 27.0
    z_b = np.array([0.0, 0.0, 1.0]) - x_b[2] * x_b
    z_b /= np.linalg.norm(z_b)
    np.testing.assert_allclose(R.T @ Rp[:, 2], z_b, atol=1e-15)
    if beta_deg == 0.0:  # stability axes: y_P = y_B and the body is the path pitched by alpha
        np.testing.assert_allclose(Rp[:, 1], R[:, 1], atol=1e-15)
        np.testing.assert_allclose(Rp.T @ R, so3.matrix_from_euler(0.0, al, 0.0), atol=1e-15)
    # alpha and beta alone produce no command: a wings-level straight path with R_d = R_path
    v2, R2, Rp2 = aircraft(27.0, 0.0, 0.03, 2.5, al, be)
    np.testing.assert_allclose(pf.path_frame(v2, R2), Rp2, atol=1e-15)
    c = fw.rate_setpoint(np.zeros(3), v2, R2)
    np.testing.assert_allclose(c.rate_frd_rps, 0.0, atol=1e-12)
    assert no_flags(c)


def test_path_frame_fallbacks_are_named_and_finite():
    R = so3.matrix_from_euler(0.3, -0.2, 1.0)
    Rp, code = pf.path_frame_fallback(np.zeros(3), R)
    assert code == pf.PATH_LOW_SPEED
    np.testing.assert_array_equal(Rp, R)
    Rp, code = pf.path_frame_fallback(25.0 * R[:, 2], R)  # falling flat: velocity along body z
    assert code == pf.PATH_BODY_Z_ALONG_VELOCITY
    assert bool(so3.is_rotation(Rp, 1e-12))
    np.testing.assert_allclose(Rp[:, 0], R[:, 2], atol=1e-15)
    np.testing.assert_allclose(Rp[:, 1], R[:, 1], atol=1e-15)


def test_wings_level_frame_is_zero_bank_euler_and_path_bank_is_euler_roll():
    rng = np.random.default_rng(4)
    chi, gam, phi = (
        rng.uniform(-np.pi, np.pi, 20),
        rng.uniform(-1.5, 1.5, 20),
        rng.uniform(-3.1, 3.1, 20),
    )
    Rp = so3.matrix_from_euler(phi, gam, chi)
    W = pf.wings_level_frame(5.0 * Rp[..., 0], Rp)
    np.testing.assert_allclose(W, so3.matrix_from_euler(0.0 * phi, gam, chi), atol=1e-12)
    np.testing.assert_allclose(pf.path_bank(Rp), phi, atol=1e-12)
    # vertical direction: the lateral axis is the reference's y
    up = np.array([0.0, 0.0, -1.0])
    Wv = pf.wings_level_frame(up, so3.matrix_from_euler(0.0, np.pi / 2, 0.4))
    assert bool(so3.is_rotation(Wv, 1e-12))
    np.testing.assert_allclose(Wv[:, 1], [-np.sin(0.4), np.cos(0.4), 0.0], atol=1e-12)
    with pytest.raises(ValueError, match="non-zero"):
        pf.wings_level_frame(np.zeros(3), np.eye(3))


# --- signs ------------------------------------------------------------------------------------


@pytest.mark.parametrize("turn", TURNS)
def test_clockwise_turn_seen_from_above_banks_right_positive_roll(turn):
    # Heading north, wings level, the source to the north-east: a turn toward east is clockwise
    # seen from above (NED: north up, east right on a map).
    v, R, Rp = aircraft(30.0, 0.0, 0.0, 0.0)
    m_d = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    R_d = pf.desired_path_attitude(m_d, Rp)
    omega = attitude.omega_control(Rp, R_d, k_w=1.0)
    assert omega[2] > 0.0  # yaw right in path (FRD-like) axes
    c = fw.rate_setpoint(omega, v, R, turn=turn)
    assert c.bank_cmd_rad > 0.0  # right wing down
    assert c.roll_rate_rps > 0.0 and c.rate_frd_rps[0] > 0.0  # positive roll
    assert c.a_cmd_ned_mps2[1] > 0.0  # accelerating to the east
    # mirror image: toward west banks left
    c2 = fw.rate_setpoint(omega * [1.0, 1.0, -1.0], v, R, turn=turn)
    assert c2.bank_cmd_rad == pytest.approx(-c.bank_cmd_rad, abs=1e-15)
    assert c2.rate_frd_rps[0] == pytest.approx(-c.rate_frd_rps[0], abs=1e-15)


def test_desired_attitude_carrying_the_bank_makes_the_turn_independent_of_bank():
    V = 30.0
    m_d = np.array([0.6, 0.7, -0.2])
    m_d /= np.linalg.norm(m_d)
    turns = []
    for bank in np.radians([-40.0, -10.0, 0.0, 25.0, 40.0]):
        _, _, Rp = aircraft(V, bank, 0.02, 0.1)
        R_d = pf.desired_path_attitude(m_d, Rp, roll="aircraft")
        omega = attitude.omega_control(Rp, R_d, k_w=1.0)
        turns.append(Rp @ omega)
        mu, delta = attitude.alignment_errors(Rp, R_d)
        assert mu >= delta - 1e-12
    np.testing.assert_allclose(turns, np.broadcast_to(turns[0], (5, 3)), atol=1e-12)
    # a wings-level R_d gives bank-dependent turns in the same geometry (why it is not the default)
    _, _, Rp = aircraft(V, np.radians(40.0), 0.02, 0.1)
    R_d = pf.desired_path_attitude(m_d, Rp, roll="level")
    assert np.linalg.norm(Rp @ attitude.omega_control(Rp, R_d, k_w=1.0) - turns[0]) > 1e-2
    with pytest.raises(ValueError, match="roll"):
        pf.desired_path_attitude(m_d, Rp, roll="sideways")


# --- limits, each on its own ------------------------------------------------------------------


@pytest.mark.parametrize("turn", TURNS)
@pytest.mark.parametrize("sign", [+1.0, -1.0])
def test_flight_path_limit_alone_is_hit_exactly(turn, sign):
    V, gamma = 30.0, np.radians(2.0)
    v, R, _ = aircraft(V, 0.0, gamma, 0.3)
    c = fw.rate_setpoint(np.array([0.0, sign * 0.3, 0.0]), v, R, turn=turn)
    bound = V * LIM.k_gamma_per_s * (sign * LIM.gamma_max_rad - gamma)
    a_g = -c.a_cmd_ned_mps2 @ pf.wings_level_frame(v, R)[:, 2]
    assert a_g == pytest.approx(bound, abs=1e-12)
    assert bool(c.gamma_limited)
    assert not (c.bank_limited or c.load_limited or c.rate_limited)
    assert c.gamma_cmd_rad == pytest.approx(sign * LIM.gamma_max_rad, abs=1e-12)


@pytest.mark.parametrize("turn", TURNS)
@pytest.mark.parametrize("gamma_deg", [10.0, -10.0, 60.0])
def test_flight_path_limit_pushes_back_not_only_cuts(turn, gamma_deg):
    # Beyond the limit, even a zero or an outward command is turned into a return at rate k.
    V, gamma = 30.0, np.radians(gamma_deg)
    v, R, Rp = aircraft(V, 0.0, gamma, 0.0)
    out = np.sign(gamma_deg) * 0.2  # pitch further out
    for q in (0.0, out):
        c = fw.rate_setpoint(np.array([0.0, q, 0.0]), v, R, turn=turn)
        a_g = -c.a_cmd_ned_mps2 @ pf.wings_level_frame(v, Rp)[:, 2]
        want = V * LIM.k_gamma_per_s * (np.sign(gamma_deg) * LIM.gamma_max_rad - gamma)
        if not c.load_limited:
            assert a_g == pytest.approx(want, abs=1e-9)
        assert np.sign(a_g) == -np.sign(gamma_deg)
        assert bool(c.gamma_limited)


@pytest.mark.parametrize("turn", TURNS)
def test_sustained_bank_limited_turn_in_a_dive_pulls_up(turn):
    # The bug the push-back pins: a bank-limited orbit that only zeroes the vertical command lets
    # the aircraft keep diving. At gamma = -8 deg, a hard turn still commands climb acceleration.
    V, gamma = 30.0, np.radians(-8.0)
    v, R, Rp = aircraft(V, LIM.phi_max_rad, gamma, 0.0)
    c = fw.rate_setpoint(np.array([0.0, 0.0, 3.0]), v, R, turn=turn)
    assert bool(c.bank_limited) and bool(c.gamma_limited)
    e_g = -pf.wings_level_frame(v, Rp)[:, 2]
    assert c.a_cmd_ned_mps2 @ e_g > 0.5  # pulling the flight path back up
    assert c.a_turn_ned_mps2 @ e_g > 0.5


@pytest.mark.parametrize("turn", TURNS)
@pytest.mark.parametrize("direction", [+1.0, -1.0])
def test_bank_limit_alone_is_hit_exactly_and_keeps_the_vertical(turn, direction):
    V = 30.0
    v, R, Rp = aircraft(V, direction * LIM.phi_max_rad, 0.0, 0.5)
    psi_dot = direction * 2.0 * LIM.turn_rate_max_rps(V)  # twice what the bank allows
    c = fw.rate_setpoint(turn_omega(psi_dot, Rp), v, R, turn=turn)
    assert c.bank_cmd_rad == direction * LIM.phi_max_rad
    assert c.load_factor == pytest.approx(1.0 / np.cos(LIM.phi_max_rad), abs=1e-12)
    assert c.a_cmd_ned_mps2[2] == pytest.approx(0.0, abs=1e-12)  # level
    np.testing.assert_allclose(
        np.linalg.norm(c.a_cmd_ned_mps2), G * np.tan(LIM.phi_max_rad), rtol=1e-12
    )
    assert bool(c.bank_limited)
    assert not (c.gamma_limited or c.load_limited or c.rate_limited)
    # at the limit bank the rates are those of the bank-limit turn
    np.testing.assert_allclose(
        c.rate_frd_rps, euler_rates(direction * LIM.turn_rate_max_rps(V), R), atol=1e-12
    )


@pytest.mark.parametrize("turn", TURNS)
def test_load_factor_limits_alone_are_hit_exactly(turn):
    V = 30.0
    lim = fw.FixedWingLimits(gamma_max_rad=np.radians(30.0))  # so gamma is not the one acting
    v, R, _ = aircraft(V, 0.0, 0.0, 0.0)
    up = fw.rate_setpoint(np.array([0.0, 0.4, 0.0]), v, R, lim, turn=turn)  # n = 2.22 asked
    assert up.load_factor == lim.n_max and bool(up.load_limited)
    assert not (up.gamma_limited or up.bank_limited or up.rate_limited)
    assert up.a_cmd_ned_mps2[2] == pytest.approx(-(lim.n_max - 1.0) * G, abs=1e-12)
    down = fw.rate_setpoint(np.array([0.0, -0.2, 0.0]), v, R, lim, turn=turn)  # n = 0.39 asked
    assert down.load_factor == lim.n_min and bool(down.load_limited)
    assert not (down.gamma_limited or down.bank_limited or down.rate_limited)
    assert down.a_cmd_ned_mps2[2] == pytest.approx((1.0 - lim.n_min) * G, abs=1e-12)


@pytest.mark.parametrize("turn", TURNS)
@pytest.mark.parametrize("direction", [+1.0, -1.0])
def test_stall_envelope_limits_n_by_airspeed_squared_and_banks_less_to_keep_the_vertical(
    turn, direction
):
    lim = fw.FixedWingLimits(n_ref_airspeed_mps=33.0)
    V = 30.0
    v, R, Rp = aircraft(V, direction * lim.phi_max_rad, 0.0, 0.5)
    w = turn_omega(direction * 2.0 * lim.turn_rate_max_rps(V), Rp)  # wants the bank limit
    fast = fw.rate_setpoint(w, v, R, lim, turn=turn, airspeed_mps=np.array(33.0))
    plain = fw.rate_setpoint(w, v, R, lim, turn=turn)  # no airspeed: no envelope
    for c in (fast, plain):  # n_max at the reference speed: the plain bank-limit turn
        assert c.bank_cmd_rad == direction * lim.phi_max_rad
        assert c.load_factor == pytest.approx(1.0 / np.cos(lim.phi_max_rad), abs=1e-12)
    va = 24.0
    n_hi = lim.n_max * (va / 33.0) ** 2  # 0.95: cannot hold level flight even wings level
    slow = fw.rate_setpoint(w, v, R, lim, turn=turn, airspeed_mps=np.array(va))
    assert slow.load_factor == pytest.approx(n_hi, abs=1e-12)
    assert slow.bank_cmd_rad == pytest.approx(0.0, abs=1e-12)
    assert bool(slow.bank_limited) and bool(slow.load_limited)
    va = 27.0
    n_hi = lim.n_max * (va / 33.0) ** 2  # 1.20: a level turn at acos(1 / n_hi), not at phi_max
    mid = fw.rate_setpoint(w, v, R, lim, turn=turn, airspeed_mps=np.array(va))
    assert mid.load_factor == pytest.approx(n_hi, abs=1e-12)
    assert mid.bank_cmd_rad == pytest.approx(direction * np.arccos(1.0 / n_hi), abs=1e-12)
    assert abs(mid.bank_cmd_rad) < lim.phi_max_rad
    assert mid.a_cmd_ned_mps2[2] == pytest.approx(0.0, abs=1e-9)  # still level
    # an unknown airspeed (NaN) falls back to the ground speed
    v_slow = v * (va / V)
    nan = fw.rate_setpoint(w, v_slow, R, lim, turn=turn, airspeed_mps=np.array(np.nan))
    assert nan.load_factor == pytest.approx(n_hi, abs=1e-12)


def test_stall_envelope_reference_speed_is_validated():
    with pytest.raises(ValueError, match="n_ref_airspeed_mps"):
        fw.FixedWingLimits(n_ref_airspeed_mps=0.0)


@pytest.mark.parametrize("turn", TURNS)
def test_body_rate_limit_alone_is_hit_exactly(turn):
    V = 30.0
    v, R, _ = aircraft(V, np.radians(35.0), 0.0, 0.0)
    c = fw.rate_setpoint(np.zeros(3), v, R, turn=turn)  # roll out from 35 deg: 1.22 rad/s asked
    assert c.roll_rate_rps == pytest.approx(-LIM.k_bank_per_s * np.radians(35.0), abs=1e-12)
    assert c.rate_frd_rps[0] == -LIM.max_rate_frd_rps[0]
    assert bool(c.rate_limited)
    assert not (c.gamma_limited or c.bank_limited or c.load_limited)
    assert np.all(np.abs(c.rate_frd_rps) <= np.asarray(LIM.max_rate_frd_rps))


# --- never NaN, never beyond a limit --------------------------------------------------------

quats = st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 1e-3
)
speeds = st.one_of(
    st.just(0.0),
    st.floats(0.0, 2.0),
    st.floats(10.0, 60.0),
    st.floats(1e3, 0.99 * fw.MAX_SPEED_MPS),
)
omegas = st.one_of(
    st.floats(-5.0, 5.0), st.floats(-1e300, 1e300), st.sampled_from([0.0, 1e-300, -1e308])
)


@settings(max_examples=300, deadline=None)
@given(
    q=quats,
    dir_=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
    speed=speeds,
    w=st.lists(omegas, min_size=3, max_size=3),
    turn=st.sampled_from(TURNS),
)
def test_never_nan_and_never_beyond_a_limit(q, dir_, speed, w, turn):
    R = so3.matrix_from_quat_wxyz(np.array(q))
    d = np.array(dir_)
    d = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-6 else np.array([0.0, 0.0, 1.0])
    c = fw.rate_setpoint(np.array(w), speed * d, R, turn=turn)
    assert bool(c.valid)
    for name in c.__slots__:
        value = np.asarray(getattr(c, name))
        if value.dtype.kind == "f":
            assert np.all(np.isfinite(value)), name
    assert np.all(np.abs(c.rate_frd_rps) <= np.asarray(LIM.max_rate_frd_rps))
    assert abs(c.bank_cmd_rad) <= LIM.phi_max_rad
    assert LIM.n_min <= c.load_factor <= LIM.n_max
    assert LIM.n_min <= c.load_factor_now <= LIM.n_max
    assert abs(c.gamma_cmd_rad) <= LIM.gamma_max_rad or c.path_fallback == pf.PATH_LOW_SPEED
    assert np.linalg.norm(c.quat_wxyz) == pytest.approx(1.0, abs=1e-12)
    assert bool(so3.is_rotation(c.R_ned_path, 1e-9))


@pytest.mark.parametrize("turn", TURNS)
def test_extreme_inputs_stay_finite(turn):
    R_inv = so3.matrix_from_euler(np.pi, 0.0, 0.3)  # inverted
    up = np.array([0.0, 0.0, -30.0])
    cases = [
        (np.array([0.0, 0.3, 0.2]), np.zeros(3), np.eye(3)),  # zero velocity
        (np.zeros(3), up, so3.matrix_from_euler(0.0, np.pi / 2, 0.0)),  # vertical climb
        (np.zeros(3), -up, so3.matrix_from_euler(0.0, -np.pi / 2, 0.0)),  # vertical dive
        (np.array([0.0, 0.2, 0.4]), R_inv[:, 0] * 30.0, R_inv),  # inverted
        (np.array([1e300, -1e300, 1e300]), np.array([30.0, 0.0, 0.0]), np.eye(3)),  # omega huge
        (np.zeros(3), 25.0 * np.array([0.0, 0.0, 1.0]), np.eye(3)),  # body z along velocity
    ]
    w = np.stack([c[0] for c in cases])
    v = np.stack([c[1] for c in cases])
    R = np.stack([c[2] for c in cases])
    c = fw.rate_setpoint(w, v, R, turn=turn)
    assert np.all(c.valid)
    for name in c.__slots__:
        value = np.asarray(getattr(c, name))
        if value.dtype.kind == "f":
            assert np.all(np.isfinite(value)), name
    assert list(c.path_fallback) == [1, 0, 0, 0, 0, 2]
    assert c.gamma_rad[1] == pytest.approx(np.pi / 2) and c.gamma_rad[2] == pytest.approx(
        -np.pi / 2
    )
    assert c.gamma_limited[1] and c.gamma_limited[2]
    assert c.gamma_cmd_rad[1] == LIM.gamma_max_rad and c.gamma_cmd_rad[2] == -LIM.gamma_max_rad
    assert abs(c.bank_rad[3]) == pytest.approx(np.pi)  # inverted: rolls back within the rate limit
    assert abs(c.rate_frd_rps[3, 0]) == LIM.max_rate_frd_rps[0]
    np.testing.assert_allclose(c.turn_rate_ned_rps[0], 0.0)  # no speed, no path turn


def test_invalid_rows_get_no_command_and_do_not_disturb_others():
    v, R, Rp = aircraft(30.0, 0.2, 0.0, 0.0)
    w = turn_omega(0.1, Rp)
    W = np.stack([w, w, w, w, w])
    V = np.stack([v, v * np.nan, v, v, 2.0 * fw.MAX_SPEED_MPS * v / 30.0])
    RR = np.stack([R, R, R * np.inf, 1.1 * R, R])
    c = fw.rate_setpoint(W, V, RR)
    assert list(c.valid) == [True, False, False, False, False]
    single = fw.rate_setpoint(w, v, R)
    np.testing.assert_array_equal(c.rate_frd_rps[0], single.rate_frd_rps)
    np.testing.assert_array_equal(c.rate_frd_rps[1:], 0.0)
    np.testing.assert_array_equal(c.quat_wxyz[1:], np.tile([1.0, 0.0, 0.0, 0.0], (4, 1)))
    assert not np.any(c.any_limited[1:])


@pytest.mark.parametrize("turn", TURNS)
@pytest.mark.parametrize("angle", [np.pi - 1e-9, np.pi, np.pi - 0.02])
def test_attitude_error_near_pi_stays_finite(turn, angle):
    # m_d right behind the aircraft: R_e is a rotation by about pi; the command is finite and a
    # full-authority, limited turn.
    v, R, Rp = aircraft(30.0, 0.0, 0.0, 0.2)
    R_d = Rp @ so3.exp(np.array([0.0, 0.0, angle]))  # R_e = exp(-angle e_z)
    assert so3.rotation_angle(pf.path_rotation_error(Rp, R_d)) == pytest.approx(angle, abs=1e-12)
    omega = attitude.omega_control(Rp, R_d, k_w=1.0)
    assert np.all(np.isfinite(omega)) and np.linalg.norm(omega) == pytest.approx(angle, abs=1e-9)
    c = fw.rate_setpoint(omega, v, R, turn=turn)
    assert np.all(np.isfinite(c.rate_frd_rps))
    assert bool(c.bank_limited) and abs(c.bank_cmd_rad) == LIM.phi_max_rad
    behind = -Rp[:, 0]
    R_d2 = pf.desired_path_attitude(behind, Rp)
    c2 = fw.rate_setpoint(attitude.omega_control(Rp, R_d2, 1.0), v, R, turn=turn)
    assert np.all(np.isfinite(c2.rate_frd_rps)) and bool(c2.bank_limited)


# --- batches ----------------------------------------------------------------------------------


@pytest.mark.parametrize("turn", TURNS)
def test_batched_equals_looped(turn):
    rng = np.random.default_rng(11)
    n = 9
    R = so3.exp(rng.normal(size=(n, 3)) * 1.5)
    v = rng.normal(size=(n, 3)) * 20.0
    v[0] = 0.0
    w = rng.normal(size=(n, 3)) * 0.5
    batch = fw.rate_setpoint(w, v, R, turn=turn)
    for i in range(n):
        one = fw.rate_setpoint(w[i], v[i], R[i], turn=turn)
        for name in batch.__slots__:
            np.testing.assert_allclose(
                np.asarray(getattr(batch, name))[i], getattr(one, name), atol=1e-12, err_msg=name
            )
    grid = fw.rate_setpoint(
        w.reshape(3, 3, 3), v.reshape(3, 3, 3), R.reshape(3, 3, 3, 3), turn=turn
    )
    np.testing.assert_array_equal(grid.rate_frd_rps.reshape(n, 3), batch.rate_frd_rps)
    assert grid.bank_cmd_rad.shape == (3, 3)


def test_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match="vel_ned_mps"):
        fw.rate_setpoint(np.zeros((2, 3)), np.zeros((3, 3)), np.tile(np.eye(3), (2, 1, 1)))
    with pytest.raises(ValueError, match="R_ned_frd"):
        fw.rate_setpoint(np.zeros(3), np.zeros(3), np.eye(4))
    with pytest.raises(ValueError, match="turn"):
        fw.rate_setpoint(np.zeros(3), np.zeros(3), np.eye(3), turn="skid")


def test_limits_validation_names_the_value():
    with pytest.raises(ValueError, match="phi_max"):
        fw.FixedWingLimits(phi_max_rad=np.radians(95.0))
    with pytest.raises(ValueError, match="level turn"):
        fw.FixedWingLimits(n_max=1.2)
    with pytest.raises(ValueError, match="max_rate_frd_rps"):
        fw.FixedWingLimits(max_rate_frd_rps=(1.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="n_min"):
        fw.FixedWingLimits(n_min=1.0)
    assert LIM.turn_rate_max_rps(30.0) == pytest.approx(G * np.tan(np.radians(40.0)) / 30.0)


def _batch(rng, n):
    w = rng.normal(scale=0.3, size=(n, 3))
    R = so3.matrix_from_euler(rng.uniform(-0.6, 0.6, n), rng.uniform(-0.2, 0.2, n),
                              rng.uniform(-3, 3, n))  # fmt: skip
    v = (R @ np.array([1.0, 0.0, 0.1])) * rng.uniform(18.0, 32.0, (n, 1))
    wind = rng.normal(scale=4.0, size=(n, 3))
    return w, v, R, wind


@pytest.mark.parametrize("spoil", ["nan_rate", "inf_wind", "huge_speed", "non_rotation"])
def test_good_rows_are_the_same_bits_with_or_without_a_bad_row(spoil):
    """A batch of finite rows takes the all-valid way (its finiteness read off one sum); adding a
    bad row (non-finite, or finite with a sum that overflows) sends it the row-wise way. The
    good rows' results are the same bits either way, and the bad row is invalid (or, for a
    wind that is not finite, falls back to the track frame)."""
    lim = fw.FixedWingLimits(n_ref_airspeed_mps=22.0, alpha_max_rad=0.25)
    rng = np.random.default_rng(17)
    w, v, R, wind = _batch(rng, 7)
    lo, hi = np.full(7, -0.08), rng.uniform(0.02, 0.1, 7)
    va = np.linalg.norm(v - wind, axis=-1)

    def call(rows, w, v, R, wind):
        return fw.rate_setpoint(
            w[rows], v[rows], R[rows], lim, wind_ned_mps=wind[rows], airspeed_mps=va[rows],
            gamma_bounds_rad=(lo[rows], hi[rows]), pitch_max_rad=hi[rows] + 0.3,
            gamma_offset_rad=0.01 * w[rows, 0], attitude_form=True,
        )  # fmt: skip

    good = call(slice(0, 6), w, v, R, wind)
    if spoil == "nan_rate":
        w[6, 1] = np.nan
    elif spoil == "inf_wind":
        wind[6, 0] = np.inf
    elif spoil == "huge_speed":
        v[6] = [1e308, 1e308, 0.0]
    else:
        R[6] = 1.01 * R[6]
    with np.errstate(all="ignore"):
        mixed = call(slice(0, 7), w, v, R, wind)
    for name in good.__slots__:
        assert getattr(good, name).tobytes() == getattr(mixed, name)[:6].tobytes(), name
    if spoil == "inf_wind":
        assert mixed.valid[6] and mixed.air_fallback[6]
    else:
        assert not mixed.valid[6]


def test_sum_of_squares_precheck_never_misses_an_omega_over_the_sanity_limit():
    """rate_setpoint forms the scaled norm of omega only where the plain sum of squares is above
    OMEGA_SANE_RPS (1 - 1e-9): every row whose scaled norm is above the limit is among them,
    at the limit to the last bits, and with entries so large the squares overflow."""
    from controllers import vec

    rng = np.random.default_rng(31)
    d = rng.normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    r = fw.OMEGA_SANE_RPS * (1.0 + rng.integers(-20, 21, size=(20000, 1)) * 2.0**-52)
    w = np.concatenate([d * r, d[:50] * 1e200, d[:50] * 1e-200])
    over = vec.norm(w) > fw.OMEGA_SANE_RPS
    assert over.any() and not over.all()
    with np.errstate(over="ignore"):
        assert np.all(vec.norm2(w)[over] > fw._OMEGA_SANE_BELOW)


def test_sum_of_squares_precheck_never_passes_a_wind_at_the_speed_limit():
    """A wind whose plain sum of squares is below MAX_SPEED_MPS (1 - 1e-9) is below the limit by
    the scaled norm too (at the limit to the last bits), so that norm need not be formed."""
    from controllers import vec

    rng = np.random.default_rng(37)
    d = rng.normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    wd = d * (fw.MAX_SPEED_MPS * (1.0 + rng.integers(-20, 21, size=(20000, 1)) * 2.0**-52))
    passed = vec.norm2(wd) < fw._MAX_SPEED_BELOW
    below = vec.norm(wd) < fw.MAX_SPEED_MPS
    assert below.any() and not below.all()
    assert np.all(below[passed])
    assert not passed.any()  # within 20 ulps of the limit: always the scaled norm
