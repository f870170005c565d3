"""The paper's attitude law: closed forms (Lie-Euler decay, Prop. 1), Prop. 2 in simulation,
the matrix form of eq. omega_control_know, gains (Prop. 2, Prop. 3), batched equals looped."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers import so3
from controllers.attitude import (
    FEEDFORWARDS,
    _exp_fused,
    _log_fused,
    alignment_errors,
    gain_k1,
    gain_k2,
    lie_euler_step,
    omega_control,
    omega_control_with_error,
)
from controllers.source_seeking import DegenerateDeploymentError

unit = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def rotvecs(draw, regime: str = "generic"):
    a = np.array([draw(unit), draw(unit), draw(unit)])
    n = np.linalg.norm(a)
    a = np.array([0.0, 0.0, 1.0]) if n < 1e-3 else a / n
    if regime == "zero":
        return np.zeros(3)
    if regime == "tiny":
        return a * draw(st.floats(0.0, 1e-8))
    if regime == "generic":
        return a * draw(st.floats(1e-6, np.pi - 1e-3))
    return a * (np.pi - draw(st.floats(0.0, 1e-3)))  # near pi


REGIMES = ["zero", "tiny", "generic", "near_pi"]


def rand_rot(rng: np.random.Generator, n: int) -> np.ndarray:
    w = rng.normal(size=(n, 3))
    w *= (rng.uniform(0.0, np.pi, size=n) / np.linalg.norm(w, axis=-1))[:, None]
    return so3.exp(w)


# ---------------------------------------------------------------- fused kernels = the SO(3) core


@pytest.mark.parametrize("regime", REGIMES)
@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_fused_exp_and_log_equal_the_so3_core(regime, data):
    w = data.draw(rotvecs(regime))
    np.testing.assert_allclose(_exp_fused(w), so3.exp(w), atol=1e-15)
    R = so3.exp(w)
    np.testing.assert_allclose(_log_fused(R), so3.log(R), atol=1e-13)
    dt = data.draw(st.floats(1e-4, 0.1))
    R0 = so3.exp(data.draw(rotvecs("generic")))
    np.testing.assert_allclose(lie_euler_step(R0, w, dt), R0 @ so3.exp(dt * w), atol=1e-15)


def test_fused_log_takes_the_near_pi_branch_in_a_batch():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(50, 3))
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    ang = np.concatenate([np.full(25, np.pi), rng.uniform(0.0, 3.0, 25)])
    R = so3.exp(a * ang[:, None])
    np.testing.assert_allclose(_log_fused(R), so3.log(R), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(_log_fused(R), axis=-1), ang, atol=1e-12)


# ---------------------------------------------------------------- the law


@settings(max_examples=100, deadline=None)
@given(we=rotvecs(), wd=rotvecs(), wk=rotvecs(), k=st.floats(0.01, 10.0))
def test_adjoint_law_is_the_matrix_form_of_omega_control_know(we, wd, wk, k):
    """Omega = -k_w log(R_e) + Ad_{R_e^T}(Omega_d^k) with Ad_X(hat w) = X hat(w) X^T.

    (eq: omega_control_know)
    """
    R_d = so3.exp(wd)
    R_e = so3.exp(we)
    R = R_d @ R_e
    Omega = -k * so3.hat(so3.log(R_e)) + R_e.T @ so3.hat(wk) @ R_e
    np.testing.assert_allclose(omega_control(R, R_d, k, wk), so3.vee(Omega), atol=1e-12)
    np.testing.assert_allclose(
        omega_control(R, R_d, k, wk, feedforward="body"), -k * so3.log(R_e) + wk, atol=1e-12
    )
    np.testing.assert_allclose(omega_control(R, R_d, k), -k * so3.log(R_e), atol=1e-12)


@pytest.mark.parametrize("feedforward", FEEDFORWARDS)
def test_on_the_desired_attitude_the_law_is_the_feedforward(feedforward):
    rng = np.random.default_rng(0)
    R_d = rand_rot(rng, 7)
    wk = rng.normal(size=(7, 3))
    np.testing.assert_allclose(omega_control(R_d, R_d, 3.0, wk, feedforward), wk, atol=1e-14)


def test_unknown_feedforward_is_named():
    with pytest.raises(ValueError, match="'adjoin'"):
        omega_control(np.eye(3), np.eye(3), 1.0, np.zeros(3), feedforward="adjoin")


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 12), ff=st.sampled_from(FEEDFORWARDS))
def test_batched_law_equals_looped(seed, n, ff):
    rng = np.random.default_rng(seed)
    R, R_d = rand_rot(rng, n), rand_rot(rng, n)
    R[0] = so3.exp(np.array([np.pi, 0.0, 0.0])) @ R_d[0] if n > 1 else R[0]  # one at theta = pi
    k = rng.uniform(0.1, 5.0, size=n)
    wk = rng.normal(size=(n, 3))
    batched = omega_control(R, R_d, k, wk, ff)
    looped = np.stack([omega_control(R[i], R_d[i], k[i], wk[i], ff) for i in range(n)])
    np.testing.assert_allclose(batched, looped, atol=1e-13)
    assert batched.shape == (n, 3)
    # leading batch axes are kept, and a single R_d broadcasts over robots
    b2 = omega_control(R.reshape(1, n, 3, 3), R_d[0], 2.0, wk[0], ff)
    assert b2.shape == (1, n, 3)
    np.testing.assert_allclose(
        b2[0], [omega_control(R[i], R_d[0], 2.0, wk[0], ff) for i in range(n)], atol=1e-13
    )


def test_alignment_errors_known_values():
    rng = np.random.default_rng(1)
    R_d = rand_rot(rng, 4)
    a = 0.7
    mu, delta = alignment_errors(R_d @ so3.exp(np.array([a, 0.0, 0.0])), R_d)  # roll about x_Bd
    np.testing.assert_allclose(mu, a, atol=1e-14)
    np.testing.assert_allclose(delta, 0.0, atol=1e-7)
    mu, delta = alignment_errors(R_d @ so3.exp(np.array([0.0, 0.0, a])), R_d)  # yaw
    np.testing.assert_allclose(mu, a, atol=1e-14)
    np.testing.assert_allclose(delta, a, atol=1e-14)
    R = rand_rot(rng, 1000)
    mu, delta = alignment_errors(R, R_d[0])
    assert mu.shape == delta.shape == (1000,)
    assert np.all(delta <= mu + 1e-12)  # the x-axes are never further apart than the attitudes


# ---------------------------------------------------------------- closed forms


@settings(max_examples=50, deadline=None)
@given(w0=rotvecs(), wd=rotvecs(), kdt=st.floats(0.001, 0.9), ff=st.sampled_from(FEEDFORWARDS))
def test_lie_euler_decays_the_error_angle_exactly_geometrically(w0, wd, kdt, ff):
    """Fixed R_d, no feed-forward: R_e <- R_e exp(-k dt log R_e).

    So theta_k = theta_0 (1 - k dt)^k, and the axis stays.
    """
    dt, R_d = 0.01, so3.exp(wd)
    k_w = kdt / dt
    R = R_d @ so3.exp(w0)
    theta0 = np.linalg.norm(w0)
    for step in range(1, 41):
        R = lie_euler_step(R, omega_control(R, R_d, k_w, None, ff), dt)
        mu, _ = alignment_errors(R, R_d)
        assert mu == pytest.approx(theta0 * (1.0 - kdt) ** step, rel=1e-9, abs=1e-12)
    # the axis does not move
    tau = so3.log(R_d.T @ R)
    if theta0 > 1e-3 and np.linalg.norm(tau) > 1e-6:  # axis good to eps / |tau|
        np.testing.assert_allclose(tau / np.linalg.norm(tau), w0 / theta0, atol=1e-9)


def _prop1_run(dt: float, feedforward: str, tf: float = 3.0, k_w: float = 2.0):
    """R_d turns at a constant body rate omega_d, fully known. Returns t, tau_e (T, n, 3), ..."""
    rng = np.random.default_rng(7)
    n = 64
    R_d = rand_rot(rng, n)
    tau0 = rng.normal(size=(n, 3))
    tau0 *= (rng.uniform(0.2, 3.0, n) / np.linalg.norm(tau0, axis=-1))[:, None]
    R = R_d @ so3.exp(tau0)
    w_d = rng.normal(size=(n, 3)) * 1.5
    steps = int(round(tf / dt))
    taus = np.empty((steps + 1, n, 3))
    for s in range(steps + 1):
        omega, tau, _ = omega_control_with_error(R, R_d, k_w, w_d, feedforward)
        taus[s] = tau
        R = lie_euler_step(R, omega, dt)
        R_d = lie_euler_step(R_d, w_d, dt)
    return np.arange(steps + 1) * dt, taus, tau0, w_d, k_w


@pytest.mark.parametrize("feedforward", FEEDFORWARDS)
def test_prop1_full_known_feedforward_decays_mu_exponentially(feedforward):
    """Prop. 1: mu(t) = mu(0) exp(-k_w t), to first order in dt.

    Both variants decay mu alike (the trace of R_e obeys the same equation: conjugating R_e by
    the known rotation keeps its angle); they differ in the axis of R_e, pinned below.
    """
    errs = []
    for dt in (0.01, 0.005):
        t, taus, tau0, _, k_w = _prop1_run(dt, feedforward)
        mu = np.linalg.norm(taus, axis=-1)
        exact = np.linalg.norm(tau0, axis=-1) * np.exp(-k_w * t)[:, None]
        errs.append(np.max(np.abs(mu - exact)))
    assert errs[0] < 0.02  # rad, against mu(0) up to 3 rad
    assert 1.7 < errs[0] / errs[1] < 2.3  # first-order convergence to the closed form


def test_prop1_error_axis_adjoint_fixed_body_conjugated():
    """Adjoint (the paper's): tau_e(t) = tau_e(0) e^{-k t}.

    Body: tau_e(t) = exp(-t hat(w_d)) tau_e(0) e^{-k t}.
    """
    t, taus_a, tau0, w_d, k_w = _prop1_run(0.002, "adjoint")
    decay = np.exp(-k_w * t)[:, None, None]
    np.testing.assert_allclose(taus_a, tau0 * decay, atol=0.02)
    _, taus_b, _, _, _ = _prop1_run(0.002, "body")
    rot = so3.exp(-t[:, None, None] * w_d)  # (T, n, 3, 3)
    np.testing.assert_allclose(taus_b, (rot @ tau0[..., None])[..., 0] * decay, atol=0.02)
    assert np.max(np.abs(taus_b - taus_a)) > 0.5  # the variants are different laws


# ---------------------------------------------------------------- Prop. 2 in simulation


@pytest.mark.parametrize("axis_kind", ["earth_fixed", "time_varying"])
def test_prop2_delta_enters_delta_star_and_stays(axis_kind):
    """With |omega_u| <= omega_m_max unknown and k_w = k1, mu obeys mu' <= -k1 mu + omega_m_max,
    so once below mu_star it stays below; delta <= mu then keeps delta in [0, delta_star] from
    t_in = ln((mu0 - b) / (mu_star - b)) / k1 on, b = omega_m_max / k1 = mu_star / sqrt(2)."""
    rng = np.random.default_rng(11)
    n, dt, tf = 300, 0.01, 20.0
    w_max, mu_star, w_k = np.pi / 20, 0.4, np.pi / 2
    k1 = gain_k1(w_max, mu_star)
    b = w_max / k1
    R_d = rand_rot(rng, n)
    tau0 = rng.normal(size=(n, 3))
    mu0 = rng.uniform(0.0, np.pi - 1e-3, n)
    tau0 *= (mu0 / np.linalg.norm(tau0, axis=-1))[:, None]
    R = R_d @ so3.exp(tau0)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    omega_dk = np.array([w_k, 0.0, 0.0])
    steps = int(tf / dt) + 1
    mu_h = np.empty((steps, n))
    delta_h = np.empty((steps, n))
    for s in range(steps):
        mu_h[s], delta_h[s] = alignment_errors(R, R_d)
        omega = omega_control(R, R_d, k1, omega_dk)
        if axis_kind == "time_varying":
            axis = so3.exp(dt * rng.normal(size=(n, 3))) @ axis[..., None]
            axis = axis[..., 0] / np.linalg.norm(axis[..., 0], axis=-1, keepdims=True)
        u = w_max * axis  # unknown earth-frame rate of R_d, |u| = omega_m_max
        R = lie_euler_step(R, omega, dt)
        R_d = so3.exp(dt * u) @ lie_euler_step(R_d, omega_dk, dt)
    t = np.arange(steps) * dt
    start = np.where(mu0 > mu_star, mu0, mu_star)
    t_in = np.log((start - b) / (mu_star - b)) / k1 + 0.05
    after = t[:, None] >= t_in[None, :]
    assert np.all(delta_h[after] <= mu_star)
    assert np.all(mu_h[after] <= mu_star)
    assert np.all(after[-1])  # every robot got in within tf
    assert np.max(mu_h[-200:]) <= b * 1.01  # the ultimate bound omega_m_max / k1


# ---------------------------------------------------------------- gains


def test_gain_k1():
    assert gain_k1(np.pi / 20, 0.4) == pytest.approx(np.sqrt(2) * np.pi / 20 / 0.4)
    assert gain_k1(np.pi / 4, 0.4) == pytest.approx(2.7768018363489794)
    with pytest.raises(ValueError, match="mu_star"):
        gain_k1(1.0, 0.0)


def test_gain_k2_octahedron_closed_form():
    """x = +-a e_i: P0 = a^2/3 I, D0 = a, k2 = 2 pi s / (a (sqrt(4/3) - 1))."""
    a, s = 2.5, 0.6
    x = np.concatenate([a * np.eye(3), -a * np.eye(3)])
    k2, D0, lam = gain_k2(s, x)
    assert D0 == pytest.approx(a)
    assert lam == pytest.approx(a * a / 3)
    assert k2 == pytest.approx(2 * np.pi * s / (a * (np.sqrt(4 / 3) - 1)), rel=1e-12)
    k2_moved, _, _ = gain_k2(s, x + 0.0)  # an independent arithmetic of the definition
    assert k2_moved == pytest.approx(2 * np.pi * s / (-D0 + np.sqrt(D0**2 + lam)), rel=1e-9)


def test_gain_k2_refuses_a_planar_deployment_naming_lambda_min():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(8, 3))
    x[:, 2] = 0.0
    x -= x.mean(axis=0)
    with pytest.raises(DegenerateDeploymentError, match=r"lambda_min\(P0\) = ") as err:
        gain_k2(1.0, x)
    assert abs(err.value.lambda_min_m2) < 1e-12
    with pytest.raises(ValueError, match="speed"):
        gain_k2(0.0, rng.normal(size=(5, 3)))
