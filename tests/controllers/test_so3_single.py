"""so3's one-rotation fast paths return the same bits as the batched code, edge cases included."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from controllers import so3


def _rotations() -> np.ndarray:
    generic = Rotation.random(2000, random_state=7).as_matrix()
    special = [
        np.eye(3),
        so3.matrix_from_euler(0.0, np.pi / 2, 0.3),  # gimbal lock, both signs
        so3.matrix_from_euler(0.2, -np.pi / 2, -0.3),
        np.diag([1.0, -1.0, -1.0]),  # theta = pi about each axis: every Shepperd pivot
        np.diag([-1.0, 1.0, -1.0]),
        np.diag([-1.0, -1.0, 1.0]),
        so3.exp(np.array([0.0, 0.0, np.pi - 1e-9])),
        so3.exp(np.array([1e-9, 0.0, 0.0])),
        np.random.default_rng(3).normal(size=(3, 3)),  # not a rotation: still the same bits
    ]
    return np.concatenate([generic, np.array(special)])


def test_quaternion_and_euler_of_one_matrix_equal_the_batch_bitwise():
    Rs = _rotations()
    q_batch, e_batch = so3.quat_wxyz_from_matrix(Rs), so3.euler_from_matrix(Rs)
    for i, R in enumerate(Rs):
        assert np.array_equal(so3.quat_wxyz_from_matrix(R), q_batch[i]), i
        assert np.array_equal(so3.euler_from_matrix(R), e_batch[i]), i


def test_matrix_of_one_quaternion_equals_the_batch_bitwise():
    rng = np.random.default_rng(11)
    qs = np.concatenate([rng.normal(size=(2000, 4)), [[1.0, 0, 0, 0], [0, 0, 0, 3.0]]])
    batch = so3.matrix_from_quat_wxyz(qs)
    for i, q in enumerate(qs):
        assert np.array_equal(so3.matrix_from_quat_wxyz(q), batch[i]), i


def test_matrix_of_scalar_euler_angles_equals_the_batch_bitwise():
    a = np.random.default_rng(5).uniform(-4.0, 4.0, size=(2000, 3))
    batch = so3.matrix_from_euler(a[:, 0], a[:, 1], a[:, 2])
    for i, (r, p, y) in enumerate(a.tolist()):
        assert np.array_equal(so3.matrix_from_euler(r, p, y), batch[i]), i


def test_one_rotation_non_finite_and_zero_inputs_behave_as_the_batch():
    nan = float("nan")
    assert np.all(np.isnan(so3.quat_wxyz_from_matrix(np.full((3, 3), nan))))
    assert np.all(np.isnan(so3.euler_from_matrix(np.full((3, 3), nan))))
    assert np.array_equal(
        so3.matrix_from_euler(nan, 0.0, 0.0),
        so3.matrix_from_euler(np.array([nan]), np.zeros(1), np.zeros(1))[0],
        equal_nan=True,
    )
    with np.errstate(invalid="ignore"):
        assert np.all(np.isnan(so3.matrix_from_euler(float("inf"), 0.0, 0.0)[1:, 1:]))
    for q in ([0.0, 0.0, 0.0, 0.0], [nan, 0.0, 0.0, 1.0], [1e-10, 0.0, 0.0, 0.0]):
        with pytest.raises(ValueError, match="finite and non-zero"):
            so3.matrix_from_quat_wxyz(np.array(q))


def test_matrix_of_four_floats_equals_the_array_path_bitwise_and_refuses_the_same():
    rng = np.random.default_rng(17)
    special = [0.0, -0.0, 1e-300, -1e-10, 1e300, np.inf, -np.inf, np.nan]
    qs = np.concatenate(
        [rng.normal(size=(3000, 4)), rng.choice(special, size=(500, 4)), [[0.0, -0.0, 0.0, 0.0]]]
    )
    for i, q in enumerate(qs):
        try:
            with np.errstate(over="ignore"):  # the batched general form
                want = so3.matrix_from_quat_wxyz(q[None, :])[0]
        except ValueError as exc:
            with pytest.raises(ValueError, match=str(exc)):
                so3.matrix_from_quat_wxyz_floats(*q.tolist())
            continue
        assert np.array_equal(so3.matrix_from_quat_wxyz_floats(*q.tolist()), want), i
