"""SO(3) core: group identities in four regimes (zero, tiny, generic, near pi) and oracles.

The oracle is scipy.spatial.transform.Rotation (an independent implementation) and
scipy.linalg.expm / logm for the matrix exponential and logarithm.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from controllers import so3

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


@st.composite
def unit_axes(draw):
    v = np.array([draw(finite), draw(finite), draw(finite)])
    n = np.linalg.norm(v)
    if n < 1e-3:
        v, n = np.array([0.0, 0.0, 1.0]), 1.0
    return v / n


@st.composite
def rotation_vectors(draw, regime: str):
    """A rotation vector whose angle lies in the named regime."""
    a = draw(unit_axes())
    if regime == "zero":
        return np.zeros(3)
    if regime == "tiny":
        return a * draw(st.floats(0.0, 1e-8))
    if regime == "generic":
        return a * draw(st.floats(1e-6, np.pi - 1e-3))
    if regime == "near_pi":
        return a * (np.pi - draw(st.floats(0.0, 1e-3)))
    raise AssertionError(regime)


REGIMES = ["zero", "tiny", "generic", "near_pi"]


@pytest.mark.parametrize("regime", REGIMES)
@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_exp_is_a_rotation_and_matches_scipy(regime, data):
    w = data.draw(rotation_vectors(regime))
    R = so3.exp(w)
    assert so3.is_rotation(R, tol=1e-12)
    np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(R, scipy.linalg.expm(so3.hat(w)), atol=1e-13)


@pytest.mark.parametrize("regime", REGIMES)
@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_exp_log_round_trip(regime, data):
    w = data.draw(rotation_vectors(regime))
    R = so3.exp(w)
    np.testing.assert_allclose(so3.exp(so3.log(R)), R, atol=1e-13)
    theta = np.linalg.norm(w)
    assert abs(np.linalg.norm(so3.log(R)) - theta) < 1e-12
    if theta < np.pi - 1e-9:  # below pi the logarithm is unique
        np.testing.assert_allclose(so3.log(R), w, atol=1e-12)


@pytest.mark.parametrize("regime", REGIMES)
@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_vee_hat_and_antisymmetry(regime, data):
    w = data.draw(rotation_vectors(regime)) * data.draw(st.floats(0.1, 10.0))
    W = so3.hat(w)
    np.testing.assert_array_equal(so3.vee(W), w)
    np.testing.assert_array_equal(W, -W.T)
    v = np.array([0.3, -1.2, 2.0])
    np.testing.assert_allclose(W @ v, np.cross(w, v), atol=1e-15)


@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_log_matches_scipy_generic(data):
    w = data.draw(rotation_vectors("generic"))
    R = Rotation.from_rotvec(w).as_matrix()
    np.testing.assert_allclose(so3.log(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-11)
    if np.linalg.norm(w) > 1e-2:  # scipy's logm itself is ill-conditioned at tiny angles
        np.testing.assert_allclose(so3.hat(so3.log(R)), np.real(scipy.linalg.logm(R)), atol=1e-8)


def test_log_at_exactly_pi_about_each_axis():
    """Named near-pi branch: trace R = -1, vee(R) = 0, the axis still comes out exactly."""
    for axis in np.eye(3):
        R = 2.0 * np.outer(axis, axis) - np.eye(3)  # rotation by pi about axis, exactly
        w = so3.log(R)
        np.testing.assert_allclose(np.abs(w), np.pi * axis, atol=1e-15)
        np.testing.assert_allclose(so3.exp(w), R, atol=1e-15)
    a = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    R = 2.0 * np.outer(a, a) - np.eye(3)
    w = so3.log(R)
    assert np.all(np.isfinite(w))
    np.testing.assert_allclose(np.abs(w @ a), np.pi, atol=1e-13)


def test_log_sign_just_below_pi_follows_the_rotation():
    """Just below pi the antisymmetric part still fixes the sign of the axis."""
    a = np.array([0.2, 0.9, -0.4]) / np.linalg.norm([0.2, 0.9, -0.4])
    for eps in (1e-3, 1e-6, 1e-9):
        for sgn in (1.0, -1.0):
            w = sgn * (np.pi - eps) * a
            np.testing.assert_allclose(so3.log(so3.exp(w)), w, atol=1e-12)


def test_batch_shapes_are_kept():
    rng = np.random.default_rng(1)
    w = rng.normal(size=(4, 5, 3))
    R = so3.exp(w)
    assert R.shape == (4, 5, 3, 3)
    assert so3.log(R).shape == (4, 5, 3)
    assert so3.hat(w).shape == (4, 5, 3, 3)
    assert so3.vee(so3.hat(w)).shape == (4, 5, 3)
    assert so3.rotation_angle(R).shape == (4, 5)
    assert so3.geodesic_distance(R, R[::-1]).shape == (4, 5)
    assert so3.project_to_so3(R)[0].shape == (4, 5, 3, 3)
    assert so3.quat_wxyz_from_matrix(R).shape == (4, 5, 4)
    assert so3.euler_from_matrix(R).shape == (4, 5, 3)
    # Batched equals looped.
    for i in range(4):
        for j in range(5):
            np.testing.assert_array_equal(so3.exp(w[i, j]), R[i, j])
            np.testing.assert_allclose(so3.log(R[i, j]), so3.log(R)[i, j], atol=0)


def test_batch_log_mixes_branches():
    """A batch holding zero, generic and near-pi rotations takes each branch per element."""
    a = np.array([0.0, 0.6, 0.8])
    w = np.stack([np.zeros(3), 0.5 * a, (np.pi - 1e-6) * a, -np.pi * a, 1e-9 * a])
    got = so3.log(so3.exp(w))
    np.testing.assert_allclose(so3.exp(got), so3.exp(w), atol=1e-14)
    np.testing.assert_allclose(got[:4], w[:4], atol=1e-12)


def test_geodesic_distance_known_values():
    Rz = so3.exp(np.array([0.0, 0.0, 0.7]))
    assert so3.geodesic_distance(np.eye(3), Rz) == pytest.approx(0.7, abs=1e-15)
    assert so3.geodesic_distance(Rz, Rz) == pytest.approx(0.0, abs=1e-15)
    Rpi = so3.exp(np.array([np.pi, 0.0, 0.0]))
    assert so3.geodesic_distance(np.eye(3), Rpi) == pytest.approx(np.pi, abs=1e-15)


def test_project_to_so3_returns_nearest_rotation_and_deviation():
    rng = np.random.default_rng(2)
    R = Rotation.random(50, random_state=3).as_matrix()
    noise = 1e-3 * rng.normal(size=R.shape)
    P, dev = so3.project_to_so3(R + noise)
    assert np.all(so3.is_rotation(P, tol=1e-12))
    np.testing.assert_allclose(dev, np.max(np.abs(R + noise - P), axis=(-2, -1)))
    np.testing.assert_allclose(P, R, atol=5e-3)
    # A rotation is its own projection, with zero deviation.
    P2, dev2 = so3.project_to_so3(R)
    np.testing.assert_allclose(P2, R, atol=1e-14)
    assert np.all(dev2 < 1e-14)
    # A reflection is not projected onto itself: determinant forced to +1.
    P3, _ = so3.project_to_so3(np.diag([1.0, 1.0, -1.0]))
    assert np.linalg.det(P3) == pytest.approx(1.0)


def test_euler_closed_form():
    """Heading 90 deg: body x points east; bank 30 deg right: body y dips down (NED)."""
    R = so3.matrix_from_euler(0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(R[:, 0], [0.0, 1.0, 0.0], atol=1e-15)
    R = so3.matrix_from_euler(np.radians(30), 0.0, 0.0)
    np.testing.assert_allclose(R[:, 1], [0.0, np.cos(np.radians(30)), np.sin(np.radians(30))])
    R = so3.matrix_from_euler(0.0, np.radians(10), 0.0)  # nose up: body x has negative down
    np.testing.assert_allclose(R[:, 0], [np.cos(np.radians(10)), 0.0, -np.sin(np.radians(10))])


@settings(max_examples=200, deadline=None)
@given(
    roll=st.floats(-3.1, 3.1),
    pitch=st.floats(-1.5, 1.5),
    yaw=st.floats(-3.1, 3.1),
)
def test_euler_matches_scipy_and_round_trips(roll, pitch, yaw):
    R = so3.matrix_from_euler(roll, pitch, yaw)
    np.testing.assert_allclose(
        R, Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix(), atol=1e-14
    )
    np.testing.assert_allclose(so3.euler_from_matrix(R), [roll, pitch, yaw], atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_quaternion_round_trip_and_scipy(data):
    w = data.draw(rotation_vectors(data.draw(st.sampled_from(REGIMES))))
    R = so3.exp(w)
    q = so3.quat_wxyz_from_matrix(R)
    assert q[0] >= 0.0
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(so3.matrix_from_quat_wxyz(q), R, atol=1e-14)
    x, y, z, qw = Rotation.from_matrix(R).as_quat()
    ref = np.array([qw, x, y, z]) * (1.0 if qw >= 0 else -1.0)
    if abs(q[0]) > 1e-9:  # at w = 0 both signs are the same rotation
        np.testing.assert_allclose(q, ref, atol=1e-14)


def test_quaternion_refuses_zero_and_nan():
    with pytest.raises(ValueError, match="finite and non-zero"):
        so3.matrix_from_quat_wxyz([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="finite and non-zero"):
        so3.matrix_from_quat_wxyz([np.nan, 0.0, 0.0, 1.0])


def test_shape_errors_name_the_shape():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        so3.hat(np.zeros(4))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        so3.log(np.zeros((2, 3)))


def test_rotation_angle_is_atan2_of_vee_norm_and_trace_bitwise():
    """rotation_angle's flat form gives the bits of atan2(|vee(R)|, (tr R - 1) / 2) written with
    vee, np.linalg.norm and np.trace, for rotations, perturbed matrices, signed zeros and NaN."""
    rng = np.random.default_rng(21)
    for k in range(50):
        R = so3.exp(rng.normal(size=(8, 3)) * (1.0 + k % 4))
        R = R + rng.normal(size=R.shape) * 10.0 ** -float(k % 17)
        R[0] = np.diag([1.0, -1.0, -1.0])  # theta = pi
        R[1] = -0.0
        R[2, 1, 2] = np.nan
        with np.errstate(invalid="ignore"):
            want = np.arctan2(
                np.linalg.norm(so3.vee(R), axis=-1), 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
            )
            assert so3.rotation_angle(R).tobytes() == want.tobytes()
