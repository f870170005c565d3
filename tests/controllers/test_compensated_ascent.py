"""The compensated ascent direction (source_seeking.compensated_direction, DESIGN.md 6.8): closed
forms on flat deployments, where L_sigma's vertical part is the deployment's tilt and the field's
curvature more than the field's vertical slope."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.source_seeking import (
    MIN_COMPENSATED_ROBOTS,
    MIN_HESSIAN_ROBOTS,
    ascent_direction,
    compensated_ascent,
    compensated_direction,
    hessian_direction,
)


def _flat(rng: np.random.Generator, n: int = 10, wide: float = 150.0, deep: float = 15.0):
    """A centred deployment n x 3, hundreds of metres wide and tens deep."""
    x = rng.uniform(-wide, wide, (n, 3))
    x[:, 2] = rng.normal(0.0, deep, n)
    return x - x.mean(axis=0)


def _untilted(x: np.ndarray) -> np.ndarray:
    """x with its heights made uncorrelated with its horizontal positions (P_hz = 0)."""
    x = x.copy()
    h = x[:, :2]
    x[:, 2] -= h @ np.linalg.lstsq(h, x[:, 2], rcond=None)[0]
    return x


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _blocks(x: np.ndarray) -> np.ndarray:
    """blkdiag(P_hh, S_z) of the deployment, S_z = P_zz - P_zh P_hh^-1 P_hz."""
    P = x.T @ x / len(x)
    B = np.zeros((3, 3))
    B[:2, :2] = P[:2, :2]
    B[2, 2] = P[2, 2] - P[2, :2] @ np.linalg.solve(P[:2, :2], P[:2, 2])
    return B


@pytest.mark.parametrize("seed", range(5))
def test_untilted_deployment_in_a_linear_field_is_the_papers_direction(seed):
    rng = np.random.default_rng(seed)
    x = _untilted(_flat(rng)) + np.array([800.0, -300.0, -450.0])
    g = rng.normal(size=3) * [1e-3, 1e-3, 5e-3]
    sigma = 0.7 + x @ g
    m = compensated_ascent(x - x.mean(axis=0), sigma)
    np.testing.assert_allclose(m, ascent_direction(x, sigma), atol=1e-9)


def test_a_tilted_deployment_does_not_turn_a_horizontal_gradient_vertical():
    """sigma = 2e-3 x_north: L_sigma's vertical part is P_zx g_x (the tilt), the compensated
    one is S_z g_z = 0, and its horizontal part is P_hh g_h."""
    rng = np.random.default_rng(7)
    x = _flat(rng)
    x[:, 2] += 0.1 * x[:, 0]  # lower toward the south: a 6 deg tilt
    x -= x.mean(axis=0)
    g = np.array([2e-3, 0.0, 0.0])
    sigma = 0.5 + x @ g
    paper = ascent_direction(x, sigma)
    m = compensated_ascent(x, sigma)
    P = x.T @ x / len(x)
    assert paper[2] == pytest.approx(_unit(P @ g)[2], abs=1e-12)
    assert abs(paper[2]) > 0.05  # the tilt's climb or descent the paper's form asks for
    assert abs(m[2]) < 1e-12
    np.testing.assert_allclose(m[:2], _unit(P[:2, :2] @ g[:2]), atol=1e-12)


@pytest.mark.parametrize("g_z", [0.0, 4e-4, -4e-4])
def test_horizontal_curvature_of_a_skewed_deployment_leaves_the_vertical_slope(g_z):
    """sigma = 1 - k |p_h - s_h|^2 + g_z z, with the aircraft far from the centroid 20 m
    lower: L_sigma's vertical part is mostly k avg(|x_h|^2 z); the compensated direction is
    blkdiag(P_hh, S_z) g, g the gradient at the centroid, exactly."""
    rng = np.random.default_rng(3)
    x = _flat(rng, n=10)
    r2 = x[:, 0] ** 2 + x[:, 1] ** 2
    x[:, 2] = -20.0 * (r2 - r2.mean()) / r2.std() + rng.normal(0.0, 3.0, len(x))
    x -= x.mean(axis=0)
    c = np.array([300.0, 200.0, -450.0])
    p = x + c
    s_h = np.array([600.0, 100.0])
    k = 1e-6
    sigma = 1.0 - k * ((p[:, :2] - s_h) ** 2).sum(axis=1) + g_z * (p[:, 2] - c[2])
    grad = np.array([*(-2.0 * k * (c[:2] - s_h)), g_z])
    m = compensated_ascent(x, sigma)
    np.testing.assert_allclose(m, _unit(_blocks(x) @ grad), atol=1e-9)
    if g_z == 0.0:
        assert abs(m[2]) < 1e-9
        assert abs(ascent_direction(p, sigma)[2]) > 0.05  # the paper's: a climb or a dive


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(-3.0, 3.0), st.integers(4, 12))
def test_every_linear_field_is_ascended(seed, tilt, n):
    """g . m > 0 for every linear field and non-degenerate deployment, tilted steeply or not
    (blkdiag(P_hh, S_z) is positive definite)."""
    rng = np.random.default_rng(seed)
    x = _flat(rng, n=n)
    x[:, 2] += tilt * x[:, 0] + rng.normal(0.0, 1.0, n)
    x -= x.mean(axis=0)
    g = rng.normal(size=3)
    g /= np.linalg.norm(g)
    m = compensated_ascent(x, 0.3 + x @ g)
    assert np.linalg.norm(m) == pytest.approx(1.0)
    assert g @ m > 0.0


def test_fewer_than_six_robots_fly_the_papers_direction():
    """Five robots (fewer than MIN_COMPENSATED_ROBOTS) give L_sigma / |L_sigma|; six give the
    compensated direction, curvature fitted."""
    assert MIN_COMPENSATED_ROBOTS == 6
    rng = np.random.default_rng(11)
    s_h = np.array([500.0, 0.0])
    for n, compensated in ((5, False), (6, True)):
        x = _flat(rng, n=n)
        x[:, 2] += 0.1 * x[:, 0]
        x -= x.mean(axis=0)
        sigma = 1.0 - 1e-6 * ((x[:, :2] - s_h) ** 2).sum(axis=1)
        paper = ascent_direction(x, sigma)
        exact = _unit(_blocks(x) @ np.array([*(2e-6 * s_h), 0.0]))
        m = compensated_ascent(x, sigma)
        np.testing.assert_allclose(m, exact if compensated else paper, atol=1e-9)
        assert not np.allclose(exact, paper, atol=1e-6)


@pytest.mark.parametrize("uneven", [False, True])
def test_robots_on_a_circle_skip_the_curvature_and_equal_readings_have_no_direction(uneven):
    """On a circle |x_h|^2 is a linear function of x (a constant when the robots are evenly
    spaced, since the centroid is then the centre): the curvature cannot be told from the
    gradient, and is not fitted."""
    ang = np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False)
    if uneven:
        ang = ang + np.array([0.0, 0.3, -0.2, 0.5, 0.1, -0.4, 0.25, 0.0])
    x = np.stack([100 * np.cos(ang), 100 * np.sin(ang), 10 * np.sin(2 * ang + 0.3)], axis=1)
    x -= x.mean(axis=0)
    g = np.array([1e-3, -2e-3, 0.0])
    m = compensated_ascent(x, 0.4 + x @ g)
    np.testing.assert_allclose(m, _unit(_blocks(x) @ g), atol=1e-9)
    assert np.isnan(compensated_ascent(x, np.full(8, 0.4))).all()


def test_batched_rows_equal_one_by_one():
    rng = np.random.default_rng(5)
    rows = []
    for _ in range(4):
        x = _flat(rng)
        s = rng.normal(size=10)
        s -= s.mean()
        r2 = x[:, 0] ** 2 + x[:, 1] ** 2
        u = r2 - r2.mean()
        rows.append((x.T @ x / 10, s @ x / 10, u @ x / 10, s @ u / 10, u @ u / 10))
    args = [np.stack(a) for a in zip(*rows, strict=True)]
    batched = compensated_direction(*args)
    for i, r in enumerate(rows):
        np.testing.assert_allclose(batched[i], compensated_direction(*r), atol=1e-12)


# --- the full horizontal Hessian (source_seeking.hessian_direction) ------------------------------


def _rotated_curvature(angle_rad: float, k_long: float, k_short: float) -> np.ndarray:
    """A 2 x 2 horizontal Hessian, curvatures -2 k_long and -2 k_short along axes turned
    angle_rad from north: a field longer one way than the other, not along the grid."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    R = np.array([[c, -s], [s, c]])
    return R @ np.diag([-2.0 * k_long, -2.0 * k_short]) @ R.T


def _skewed(rng: np.random.Generator, n: int) -> np.ndarray:
    """A flat deployment whose heights follow the squares of the horizontal positions: the
    aircraft north-east and south-west of the centroid higher, those far north or south lower."""
    x = _flat(rng, n=n)
    q1 = x[:, 0] * x[:, 1] / 150.0
    q2 = (x[:, 0] ** 2 - x[:, 1] ** 2) / 150.0
    x[:, 2] = 0.2 * q1 - 0.15 * q2 + rng.normal(0.0, 3.0, n)
    return x - x.mean(axis=0)


def _quadratic(x: np.ndarray, grad: np.ndarray, H_hh: np.ndarray) -> np.ndarray:
    h = x[:, :2]
    return 0.8 + x @ grad + 0.5 * np.einsum("ni,ij,nj->n", h, H_hh, h)


def _one_curvature(x: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """compensated_direction (one curvature) of the same swarm, whatever its size."""
    n = len(x)
    s = sigma - sigma.mean()
    r2 = x[:, 0] ** 2 + x[:, 1] ** 2
    u = r2 - r2.mean()
    return compensated_direction(x.T @ x / n, s @ x / n, u @ x / n, s @ u / n, u @ u / n)


@pytest.mark.parametrize("angle_deg", [0.0, 35.0, 90.0])
@pytest.mark.parametrize("g_z", [0.0, 4e-4])
def test_a_field_longer_one_way_than_the_other_leaves_the_vertical_slope(angle_deg, g_z):
    """sigma quadratic in the horizontal position, three times longer along one axis (north,
    35 deg east of it, east), over a deployment whose heights follow x_n^2 - x_e^2 and x_n x_e:
    the full-Hessian direction is blkdiag(P_hh, S_z) g exactly, its vertical part zero at the
    source's height; the one-curvature fit's is not (the curvature it does not model leaks)."""
    rng = np.random.default_rng(21)
    x = _skewed(rng, 10)
    grad = np.array([4e-4, -1.5e-4, g_z])
    H = _rotated_curvature(np.radians(angle_deg), 3e-7, 3e-6)
    sigma = _quadratic(x, grad, H)
    m = compensated_ascent(x, sigma)
    np.testing.assert_allclose(m, _unit(_blocks(x) @ grad), atol=1e-9)
    one = _one_curvature(x, sigma)
    assert np.linalg.norm(one - m) > 0.02
    if g_z == 0.0:
        assert abs(m[2]) < 1e-9
        assert abs(one[2]) > 0.02


def test_eight_robots_fit_the_whole_hessian_and_seven_one_curvature():
    """Seven robots (fewer than MIN_HESSIAN_ROBOTS) fit the squared radius only; eight fit
    x_n^2, x_e^2 and x_n x_e and recover the gradient of a field curved unlike in its axes."""
    assert MIN_HESSIAN_ROBOTS == 8
    rng = np.random.default_rng(4)
    grad = np.array([3e-4, 2e-4, 0.0])
    H = _rotated_curvature(0.6, 2e-7, 1.2e-6)
    for n, full in ((7, False), (8, True)):
        x = _skewed(rng, n)
        sigma = _quadratic(x, grad, H)
        exact = _unit(_blocks(x) @ grad)
        m = compensated_ascent(x, sigma)
        np.testing.assert_allclose(m, exact if full else _one_curvature(x, sigma), atol=1e-9)
        assert np.linalg.norm(_one_curvature(x, sigma) - exact) > 0.02


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.floats(0.0, np.pi),
    st.floats(-3.0, 3.0),
    st.integers(8, 16),
)
def test_every_field_quadratic_in_the_horizontal_is_ascended_exactly(seed, angle, tilt, n):
    """For every field a + g . x + x_h^T H x_h / 2 (any curvatures, any axes) and deployment,
    tilted or skewed, with 8 robots or more: m = blkdiag(P_hh, S_z) g / |.|, so g . m > 0."""
    rng = np.random.default_rng(seed)
    x = _skewed(rng, n)
    x[:, 2] += tilt * x[:, 0]
    x -= x.mean(axis=0)
    grad = rng.normal(size=3)
    grad /= np.linalg.norm(grad) / 1e-3
    k = rng.uniform(-2e-6, 2e-6, 2)
    sigma = _quadratic(x, grad, _rotated_curvature(angle, *k))
    m = compensated_ascent(x, sigma)
    np.testing.assert_allclose(m, _unit(_blocks(x) @ grad), atol=1e-7)
    assert grad @ m > 0.0


def test_on_a_circle_the_round_curvature_is_left_and_the_rest_fitted():
    """Eight robots evenly on a circle: x_n^2 + x_e^2 is a constant there, so that combination
    of the terms is not fitted (S_q's eigenvalue along it is zero); x_n^2 - x_e^2 and x_n x_e
    are, and a field curved unlike in its axes still gives blkdiag(P_hh, S_z) g exactly (the
    heights, three waves round the circle, are not a combination of the terms)."""
    ang = np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False)
    x = np.stack([100 * np.cos(ang), 100 * np.sin(ang), 10 * np.sin(3 * ang + 0.3)], axis=1)
    x -= x.mean(axis=0)
    grad = np.array([1e-3, -2e-3, 0.0])
    m = compensated_ascent(x, _quadratic(x, grad, _rotated_curvature(0.4, 1e-7, 2e-6)))
    np.testing.assert_allclose(m, _unit(_blocks(x) @ grad), atol=1e-9)
    assert abs(m[2]) < 1e-9


def test_hessian_batched_rows_equal_one_by_one():
    rng = np.random.default_rng(6)
    rows = []
    for _ in range(4):
        x = _skewed(rng, 10)
        s = rng.normal(size=10)
        s -= s.mean()
        q = np.stack([x[:, 0] ** 2, x[:, 1] ** 2, x[:, 0] * x[:, 1]], axis=1)
        q -= q.mean(axis=0)
        rows.append((x.T @ x / 10, s @ x / 10, x.T @ q / 10, s @ q / 10, q.T @ q / 10))
    args = [np.stack(a) for a in zip(*rows, strict=True)]
    batched = hessian_direction(*args)
    for i, r in enumerate(rows):
        np.testing.assert_allclose(batched[i], hessian_direction(*r), atol=1e-12)
