"""controllers/vec.py: the batched vector helpers against numpy's own and closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import so3, vec


def test_norm2_and_clip_are_numpy_bit_for_bit():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(7, 4, 3)) * 10.0 ** rng.integers(-5, 5, size=(7, 4, 1))
    np.testing.assert_array_equal(vec.norm2(a), np.linalg.norm(a, axis=-1))
    lo, hi = -0.5, rng.uniform(0.0, 1.0, size=3)
    x = np.append(rng.normal(size=(5, 3)), [[np.nan, 0.2, -3.0]], axis=0)
    np.testing.assert_array_equal(vec.clip(x, lo, hi), np.clip(x, lo, hi))


def test_norm_does_not_overflow_and_keeps_zero_rows():
    a = np.array([[3e300, 4e300, 0.0], [0.0, 0.0, 0.0], [3.0, 0.0, 4.0]])
    with np.errstate(over="ignore"):
        assert np.isinf(vec.norm2(a[:1])).all()
    np.testing.assert_allclose(vec.norm(a), [5e300, 0.0, 5.0], rtol=1e-15)


def test_dot_cross_unit_frame():
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    np.testing.assert_allclose(vec.dot(a, b), np.einsum("ni,ni->n", a, b), rtol=1e-14)
    np.testing.assert_allclose(vec.cross(a, b), np.cross(a, b), rtol=1e-14, atol=1e-15)
    u = vec.unit(a, vec.norm2(a))
    np.testing.assert_allclose(vec.norm2(u), 1.0, rtol=1e-15)
    np.testing.assert_array_equal(vec.unit(np.zeros((1, 3)), np.zeros(1)), np.zeros((1, 3)))
    F = vec.frame(a, b, u)
    np.testing.assert_array_equal(F[..., 0], a)
    np.testing.assert_array_equal(F[..., 1], b)
    np.testing.assert_array_equal(F[..., 2], u)


def test_wrap_is_in_minus_pi_to_pi():
    a = np.array([-3.0 * np.pi, -np.pi, 0.0, np.pi, 2.5 * np.pi, 7.0])
    w = vec.wrap(a)
    assert np.all((w > -np.pi) & (w <= np.pi))
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-14)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-14)
    assert w[1] == np.pi and w[3] == np.pi


def test_rotations_about_x_and_y_are_the_euler_ones():
    t = np.linspace(-3.0, 3.0, 9)
    np.testing.assert_allclose(vec.rot_x(t), so3.matrix_from_euler(t, 0.0 * t, 0.0 * t), atol=1e-15)
    np.testing.assert_allclose(vec.rot_y(t), so3.matrix_from_euler(0.0 * t, t, 0.0 * t), atol=1e-15)
    assert vec.rot_x(0.3).shape == (3, 3)


def test_finite_rows_and_shape_checks_name_the_argument():
    v = np.array([[1.0, 2.0, 3.0], [1.0, np.nan, 3.0]])
    np.testing.assert_array_equal(vec.finite_rows(v, 1), [True, False])
    M = np.tile(np.eye(3), (2, 1, 1))
    M[1, 2, 2] = np.inf
    np.testing.assert_array_equal(vec.finite_rows(M, 2), [True, False])
    assert vec.as_vectors("v", [1, 2, 3]).dtype == float
    with pytest.raises(ValueError, match="omega"):
        vec.as_vectors("omega", np.zeros(4))
    with pytest.raises(ValueError, match="R_ned_frd"):
        vec.as_matrices("R_ned_frd", np.eye(3), (2,))


def test_nan_to_num_is_numpys_and_returns_a_finite_array_itself():
    rng = np.random.default_rng(5)
    finite = rng.normal(size=(4, 3))
    assert vec.nan_to_num(finite, nan=2.0) is finite
    for special in (np.nan, np.inf, -np.inf):
        x = finite.copy()
        x[1, 2] = special
        np.testing.assert_array_equal(vec.nan_to_num(x, nan=2.0), np.nan_to_num(x, nan=2.0))
    huge = np.full(3, 1e308)  # finite, with an overflowing sum: numpy's way, the same values
    np.testing.assert_array_equal(vec.nan_to_num(huge, nan=0.0), huge)


def test_per_row_is_broadcast_then_flattened():
    a = np.arange(6.0).reshape(2, 3)
    assert np.shares_memory(vec.per_row(a, (2, 3)), a)  # the right shape: a view, no broadcast
    np.testing.assert_array_equal(vec.per_row(a, (2, 3)), a.reshape(-1))
    np.testing.assert_array_equal(vec.per_row(0.5, (2, 3)), np.full(6, 0.5))
    np.testing.assert_array_equal(vec.per_row([1, 2, 3], (2, 3)), [1.0, 2, 3, 1, 2, 3])
    with pytest.raises(ValueError):
        vec.per_row(np.zeros(4), (2, 3))
