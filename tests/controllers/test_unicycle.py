"""controllers/unicycle.py: the ideal 3D unicycle's Lie-Euler step: closed forms, its two forms."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import attitude, so3
from controllers.unicycle import lie_euler_step

EXPS = [None, so3.exp]


@pytest.mark.parametrize("exp", EXPS)
def test_zero_rate_flies_a_straight_line_at_the_speed(exp):
    rng = np.random.default_rng(1)
    R0 = so3.exp(rng.normal(size=(4, 3)))
    p0 = rng.normal(size=(4, 3)) * 100.0
    s, dt = 30.0, 0.01
    p, R = p0, R0
    for _ in range(500):
        p, R = lie_euler_step(p, R, np.zeros((4, 3)), s, dt, exp=exp)
    np.testing.assert_array_equal(R, R0)  # exp(0) = I exactly
    np.testing.assert_allclose(p, p0 + 500 * dt * s * R0[:, :, 0], rtol=0.0, atol=1e-10)


def _circle(dt_s: float, exp) -> tuple[float, float, np.ndarray, np.ndarray]:
    """Fly one turn at s = 30 m/s, omega = 0.2 rad/s about body z from a tilted attitude; return
    (max | |p - c| - s / omega |, max distance from the turn's plane, R at the end, R expected)."""
    s, w = 30.0, 0.2
    R0 = so3.matrix_from_euler(0.1, -0.2, 0.3)[None]
    p = np.array([[10.0, -20.0, -300.0]])
    R = R0
    r = s / w
    c = p[0] + r * R0[0, :, 1]  # a positive rate about z_B turns x_B towards y_B
    n = int(round(2.0 * np.pi / (w * dt_s)))
    omega = np.array([[0.0, 0.0, w]])
    radial, planar = 0.0, 0.0
    for _ in range(n):
        p, R = lie_euler_step(p, R, omega, s, dt_s, exp=exp)
        radial = max(radial, abs(float(np.linalg.norm(p[0] - c)) - r))
        planar = max(planar, abs(float((p[0] - c) @ R0[0, :, 2])))
    return radial, planar, R[0], R0[0] @ so3.exp(np.array([0.0, 0.0, n * w * dt_s]))


@pytest.mark.parametrize("exp", EXPS)
def test_constant_rate_about_body_z_flies_a_circle_of_radius_s_over_omega(exp):
    s, dt = 30.0, 0.01
    radial, planar, R_end, R_want = _circle(dt, exp)
    assert radial <= s * dt  # the chords of a regular polygon: O(dt) off the circle
    assert planar < 1e-9
    np.testing.assert_allclose(R_end, R_want, atol=1e-12)
    radial_half, _, _, _ = _circle(dt / 2.0, exp)
    assert radial_half == pytest.approx(radial / 2.0, rel=0.01)  # first order in dt


def test_both_forms_are_their_call_sites_bit_for_bit():
    rng = np.random.default_rng(2)
    p = rng.normal(size=(2, 5, 3)) * 500.0
    R = so3.exp(rng.normal(size=(2, 5, 3)))
    omega = rng.normal(size=(2, 5, 3)) * 0.4
    s, dt = 16.0, 0.01
    # sitl.paper: R <- attitude.lie_euler_step(R, omega, dt), p <- p + (dt s) x_B
    step_m = dt * s
    R_paper = attitude.lie_euler_step(R, omega, dt)
    p_paper = p + step_m * R_paper[..., :, 0]
    p1, R1 = lie_euler_step(p, R, omega, s, dt)
    np.testing.assert_array_equal(R1, R_paper)
    np.testing.assert_array_equal(p1, p_paper)
    # sitl.swarm.simulate_unicycles: R <- R @ so3.exp(dt omega), p <- p + dt s x_B
    pf, Rf, wf = p[0], R[0], omega[0]
    R_swarm = Rf @ so3.exp(dt * wf)
    p_swarm = pf + dt * s * R_swarm[:, :, 0]
    p2, R2 = lie_euler_step(pf, Rf, wf, s, dt, exp=so3.exp)
    np.testing.assert_array_equal(R2, R_swarm)
    np.testing.assert_array_equal(p2, p_swarm)
    # the two exponentials agree to rounding only
    np.testing.assert_allclose(R1[0], R2, rtol=0.0, atol=1e-15)


def test_inputs_are_not_changed_and_shapes_are_checked():
    p, R, w = np.zeros((3, 3)), np.tile(np.eye(3), (3, 1, 1)), np.full((3, 3), 0.1)
    p_copy, R_copy = p.copy(), R.copy()
    lie_euler_step(p, R, w, 20.0, 0.1)
    np.testing.assert_array_equal(p, p_copy)
    np.testing.assert_array_equal(R, R_copy)
    with pytest.raises(ValueError, match="omega_rps"):
        lie_euler_step(p, R, np.zeros((2, 3)), 20.0, 0.1)
    with pytest.raises(ValueError, match="R"):
        lie_euler_step(p, np.eye(3), w, 20.0, 0.1)
