"""Deployment, L_sigma (eq. l_sigma), m_d (eq. md) and the authors' basis B(m)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers import so3
from controllers.fields import GaussianField
from controllers.source_seeking import (
    BASIS_SWITCH_VZ,
    DegenerateDeploymentError,
    VanishingAscentError,
    ascent_direction,
    basis_from_direction,
    centroid,
    check_deployment,
    covariance,
    deployment,
    l_sigma,
    lambda_min,
)

seeds = st.integers(0, 2**32 - 1)


def l_sigma_loop(p: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """eq. l_sigma term by term, one swarm (N, 3), in plain Python."""
    n = len(p)
    pc = sum(p[i] for i in range(n)) / n
    x = [p[i] - pc for i in range(n)]
    D = max(float(np.sqrt(xi @ xi)) for xi in x)
    return sum(sigma[i] * x[i] for i in range(n)) / (n * D * D)


def test_deployment_known_values():
    p = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 2, 0], [0, -2, 0], [0, 0, 3], [0, 0, -3]]) + 5.0
    np.testing.assert_allclose(centroid(p), [5.0, 5.0, 5.0])
    x = deployment(p)
    np.testing.assert_allclose(x.sum(axis=0), 0.0, atol=1e-15)
    P = covariance(x)
    np.testing.assert_allclose(P, np.diag([2.0, 8.0, 18.0]) / 6.0, atol=1e-15)
    assert lambda_min(P) == pytest.approx(2.0 / 6.0)
    assert check_deployment(x) == pytest.approx(2.0 / 6.0)


@settings(max_examples=40, deadline=None)
@given(seed=seeds, n=st.integers(4, 15), batch=st.integers(1, 4))
def test_batched_deployment_and_l_sigma_equal_looped(seed, n, batch):
    rng = np.random.default_rng(seed)
    p = rng.normal(scale=10.0, size=(batch, n, 3)) + rng.normal(scale=100.0, size=(batch, 1, 3))
    sigma = rng.uniform(0.0, 2.0, size=(batch, n))
    L = l_sigma(p, sigma)
    P = covariance(deployment(p))
    assert L.shape == (batch, 3) and P.shape == (batch, 3, 3)
    for b in range(batch):
        np.testing.assert_allclose(L[b], l_sigma_loop(p[b], sigma[b]), rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(L[b], l_sigma(p[b], sigma[b]), rtol=1e-12, atol=1e-15)
        x = p[b] - p[b].mean(axis=0)
        np.testing.assert_allclose(P[b], sum(np.outer(v, v) for v in x) / n, atol=1e-9)
        assert lambda_min(P)[b] == pytest.approx(np.min(np.linalg.eigvalsh(P[b])))


@settings(max_examples=40, deadline=None)
@given(seed=seeds, n=st.integers(5, 20))
def test_live_mask_equals_the_live_subset(seed, n):
    """Absent robots are excluded from centroid, D and N, and their (NaN) data are never read."""
    rng = np.random.default_rng(seed)
    p = rng.normal(scale=5.0, size=(2, n, 3))
    sigma = rng.uniform(0.1, 1.0, size=(2, n))
    live = rng.uniform(size=(2, n)) < 0.7
    live[:, :2] = True
    p[~live] = np.nan
    sigma[~live] = np.nan
    L = l_sigma(p, sigma, live=live)
    for b in range(2):
        # an absolute floor as well: a component that cancels to near zero (1e-7 against 1e-3)
        # carries the other order of summation's rounding relative to the whole vector
        np.testing.assert_allclose(
            L[b], l_sigma(p[b][live[b]], sigma[b][live[b]]), rtol=1e-12, atol=1e-15
        )
        np.testing.assert_allclose(
            centroid(p, live)[b], p[b][live[b]].mean(axis=0), rtol=1e-12, atol=1e-14
        )
        np.testing.assert_allclose(
            covariance(deployment(p, live), live)[b],
            covariance(deployment(p[b][live[b]])),
            rtol=1e-10,
            atol=1e-12,
        )
    assert np.all(np.isfinite(L))


@settings(max_examples=40, deadline=None)
@given(seed=seeds, n=st.integers(4, 12))
def test_l_sigma_of_a_linear_field_is_P_a_over_D2(seed, n):
    """sigma = a . p + c gives L_sigma = P a / D^2 exactly (sum_i x_i = 0 removes the rest)."""
    rng = np.random.default_rng(seed)
    p = rng.normal(scale=3.0, size=(n, 3)) + rng.normal(scale=50.0, size=3)
    a = rng.normal(size=3)
    sigma = p @ a + 7.0
    x = deployment(p)
    D2 = np.max(np.sum(x * x, axis=-1))
    np.testing.assert_allclose(l_sigma(p, sigma), covariance(x) @ a / D2, rtol=1e-8, atol=1e-12)
    # translation of the swarm and scaling of the readings
    np.testing.assert_allclose(l_sigma(p + 3.0, sigma), l_sigma(p, sigma), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ascent_direction(p, 4.0 * sigma), ascent_direction(p, sigma))


def test_md_of_an_isotropic_swarm_is_the_gradient_direction():
    r = 0.5
    x = np.concatenate([r * np.eye(3), -r * np.eye(3)])
    field = GaussianField(center_m=(50.0, 20.0, 40.0), scale_m=(20.0, 20.0, 30.0))
    for pc in ([0.0, 0.0, 0.0], [60.0, 10.0, 10.0], [45.0, 25.0, 70.0]):
        p = x + np.array(pc)
        m = ascent_direction(p, field(p))
        g = field.gradient(np.array(pc))
        assert np.linalg.norm(m) == pytest.approx(1.0)
        assert m @ g / np.linalg.norm(g) > 0.9999


def test_vanishing_l_sigma_is_refused_with_the_norm():
    p = np.random.default_rng(0).normal(size=(6, 3))
    with pytest.raises(VanishingAscentError, match=r"\|L_sigma\| = "):
        ascent_direction(p, np.full(6, 0.3))  # equal readings cancel
    with pytest.raises(VanishingAscentError):
        ascent_direction(np.ones((6, 3)), np.arange(6.0))  # all at one point
    np.testing.assert_allclose(l_sigma(np.ones((6, 3)), np.arange(6.0)), 0.0)


@pytest.mark.parametrize(
    "x",
    [
        np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]]),  # a plane
        np.array([[1.0, 1, 1], [-1, -1, -1], [2, 2, 2], [-2, -2, -2]]),  # a line
        np.zeros((5, 3)),  # a point
        1e4 * np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]]) @ so3.exp([0.3, 1, 2]),
    ],
)
def test_degenerate_deployments_are_refused_with_the_value(x):
    with pytest.raises(DegenerateDeploymentError, match=r"lambda_min\(P\) = .* m\^2") as err:
        check_deployment(x - x.mean(axis=0))
    assert err.value.lambda_min_m2 is not None


# ---------------------------------------------------------------- B(m)


def basis_readme(m: np.ndarray) -> np.ndarray:
    """B(m) exactly as docs/paper.md writes it, one vector at a time."""
    vx, vy, vz = m
    if vz < -0.99999999:
        n = np.array([0.0, -1.0, 0.0])
    else:
        n = np.array([1 - vx**2 / (1 + vz), -vx * vy / (1 + vz), -vx])
    z = -n
    y = np.cross(z, m)
    return np.column_stack([m, y, z])


@st.composite
def unit_vectors(draw):
    v = np.array([draw(st.floats(-1, 1)), draw(st.floats(-1, 1)), draw(st.floats(-1, 1))])
    n = np.linalg.norm(v)
    return np.array([1.0, 0.0, 0.0]) if n < 1e-3 else v / n


@settings(max_examples=200, deadline=None)
@given(m=unit_vectors())
def test_basis_is_the_readme_frame_and_a_rotation(m):
    B = basis_from_direction(m)
    switched = m[2] < BASIS_SWITCH_VZ
    # the README's own 1 + vz carries an error of about eps / (1 + vz) near -e_z
    tol = 0.0 if switched else 1e-12 + 1e-15 / (1.0 + m[2])
    np.testing.assert_allclose(B, basis_readme(m), rtol=0, atol=tol)
    np.testing.assert_array_equal(B[:, 0], m)
    if not switched:
        assert so3.is_rotation(B, tol=1e-12)


def test_basis_batched_and_the_authors_switch_near_minus_ez():
    rng = np.random.default_rng(5)
    m = rng.normal(size=(50, 3))
    m /= np.linalg.norm(m, axis=-1, keepdims=True)
    tilt = 1e-5  # vz = -cos(1e-5) < -0.99999999: switched
    m[0] = [np.sin(tilt), 0.0, -np.cos(tilt)]
    m[1] = [0.0, 0.0, -1.0]
    m[2] = [np.sin(2e-4), 0.0, -np.cos(2e-4)]  # vz = -0.99999998: not switched
    assert m[0, 2] < BASIS_SWITCH_VZ < m[2, 2]
    B = basis_from_direction(m.reshape(5, 10, 3))
    assert B.shape == (5, 10, 3, 3)
    B = B.reshape(50, 3, 3)
    for i in range(50):  # the README's 1 + vz loses digits near -e_z; ours does not
        np.testing.assert_allclose(B[i], basis_readme(m[i]), atol=1e-7 if i == 2 else 1e-12)
        np.testing.assert_array_equal(B[i], basis_from_direction(m[i]))  # batched = looped
    np.testing.assert_allclose(B[1], [[0, -1, 0], [0, 0, 1], [-1, 0, 0]], atol=0)
    np.testing.assert_allclose(B[0][:, 2], [0.0, 1.0, 0.0])  # z_Bd = -(0, -1, 0)
    assert so3.is_rotation(B[2], tol=1e-12)
    assert not so3.is_rotation(basis_readme(m[2]), tol=1e-10)
    assert so3.is_rotation(B[0], tol=1e-4)
