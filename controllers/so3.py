"""The rotation group SO(3): a minimal closed-form core, vectorised over leading axes.

Shape contract (every function): vectors are (..., 3), matrices (..., 3, 3), quaternions (..., 4);
any leading batch axes are kept. Rotation matrices hold the body axes as columns,
R = [x_B y_B z_B] (the paper's convention), so R maps body vectors to the earth frame.

Core: `hat`, `vee`, `exp` (Rodrigues), `log` (closed form, exact up to and at theta = pi through a
named branch). Derived: `rotation_angle`, `geodesic_distance`, `project_to_so3` (nearest rotation,
polar factor), Euler angles (ZYX, aerospace) and quaternions (`quat_wxyz`, MAVLink's order).

Speed: the Euler and quaternion maps take a fast path for one rotation (scalars, a (3, 3) matrix
or a (4,) quaternion), where numpy's per-call overhead would dominate: the same operations in
the same order on Python floats (math.sin, math.cos and math.sqrt round as numpy's do; the inverse
trigonometric functions still go through numpy, whose results differ from math's in the last
bit), so both paths return the same bits.
"""

from __future__ import annotations

import math

import numpy as np

NEAR_PI_RAD = np.pi - 1e-2
"""Above this angle `log` takes the axis from the symmetric part of R (the near-pi branch).

Below it the axis comes from the antisymmetric part, whose error grows like eps / sin(theta):
at the threshold that is below 1e-13 rad. Above it the symmetric part gives the axis to machine
precision and the antisymmetric part only its sign.
"""


def hat(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix of w: hat(w) @ v = cross(w, v). (..., 3) -> (..., 3, 3)."""
    w = np.asarray(w, dtype=float)
    if w.shape[-1:] != (3,):
        raise ValueError(f"hat expects (..., 3), got {w.shape}")
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    o = np.zeros_like(x)
    return np.stack(
        [np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)], -2
    )


def vee(W: np.ndarray) -> np.ndarray:
    """Inverse of hat, from the antisymmetric part: (..., 3, 3) -> (..., 3)."""
    W = np.asarray(W, dtype=float)
    _check_mat(W, "vee")
    return 0.5 * np.stack(
        [W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]], -1
    )


def _check_mat(R: np.ndarray, name: str) -> None:
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"{name} expects (..., 3, 3), got {R.shape}")


def _sinc(x: np.ndarray) -> np.ndarray:
    """sin(x) / x, exact at 0 (numpy's normalised sinc, rescaled)."""
    return np.sinc(x / np.pi)


def exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues: exp(hat(w)) = I + sinc(t) hat(w) + (1 - cos t) / t^2 hat(w)^2, t = |w|.

    (1 - cos t) / t^2 is computed as sinc(t / 2)^2 / 2, which has no cancellation at small t.
    (..., 3) -> (..., 3, 3).
    """
    w = np.asarray(w, dtype=float)
    t = np.linalg.norm(w, axis=-1)[..., None, None]
    W = hat(w)
    a = _sinc(t)
    b = 0.5 * _sinc(0.5 * t) ** 2
    return np.eye(3) + a * W + b * (W @ W)


_VEE_PLUS = np.array([7, 2, 3])
"""Flat indices (row-major) of R21, R02, R10: vee(R) = (R[_VEE_PLUS] - R[_VEE_MINUS]) / 2."""
_VEE_MINUS = np.array([5, 6, 1])


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """The angle theta in [0, pi] of R: atan2(|vee(R)|, (tr R - 1) / 2). (..., 3, 3) -> (...).

    vee, its norm and the trace as `vee`, np.linalg.norm and np.trace form them (the same
    differences, squares and sums in the same order), on the flattened matrices.
    """
    R = np.asarray(R, dtype=float)
    _check_mat(R, "rotation_angle")
    r = R.reshape(R.shape[:-2] + (9,))
    v = 0.5 * (r.take(_VEE_PLUS, axis=-1) - r.take(_VEE_MINUS, axis=-1))
    s = np.sqrt(np.add.reduce(v * v, axis=-1))  # sin(theta)
    c = 0.5 * ((r[..., 0] + r[..., 4] + r[..., 8]) - 1.0)  # cos(theta)
    return np.arctan2(s, c)


def log(R: np.ndarray) -> np.ndarray:
    """Rotation vector w with exp(w) = R and |w| in [0, pi]. (..., 3, 3) -> (..., 3).

    Generic branch: w = theta / sin(theta) * vee(R) = vee(R) / sinc(theta) (exact at theta = 0).
    Near-pi branch (theta > NEAR_PI_RAD): with c = cos(theta), (R + R^T)/2 - c I = (1 - c) a a^T, so
    the axis a is the largest column of that matrix, normalised, with its sign taken from vee(R)
    (= sin(theta) a). At theta = pi exactly both signs are logarithms; the sign with a non-negative
    first non-zero component is returned.
    """
    R = np.asarray(R, dtype=float)
    _check_mat(R, "log")
    theta = rotation_angle(R)
    v = vee(R)
    w = v / _sinc(theta)[..., None]

    near = theta > NEAR_PI_RAD
    if np.any(near):
        Rn, tn, vn = R[near], theta[near], v[near]
        c = np.cos(tn)[:, None, None]
        B = 0.5 * (Rn + np.swapaxes(Rn, -1, -2)) - c * np.eye(3)
        idx = np.argmax(np.diagonal(B, axis1=-2, axis2=-1), axis=-1)
        col = np.take_along_axis(B, idx[:, None, None], axis=-1)[..., 0]
        a = col / np.linalg.norm(col, axis=-1, keepdims=True)
        sgn = np.sign(np.sum(a * vn, axis=-1))
        # At exactly pi vee(R) vanishes: choose the sign canonically.
        first = a[np.arange(len(a)), np.argmax(np.abs(a) > 1e-12, axis=-1)]
        sgn = np.where(sgn == 0.0, np.sign(first), sgn)
        w[near] = (sgn * tn)[:, None] * a
    return w


def geodesic_distance(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """Angle of the rotation R1^T R2, in [0, pi]. (..., 3, 3), (..., 3, 3) -> (...)."""
    R1 = np.asarray(R1, dtype=float)
    R2 = np.asarray(R2, dtype=float)
    return rotation_angle(np.swapaxes(R1, -1, -2) @ R2)


def project_to_so3(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest rotation to M in the Frobenius norm (the polar factor, determinant forced to +1).

    Returns (R, deviation) where deviation = max |M - R| elementwise over the last two axes.
    (..., 3, 3) -> (..., 3, 3), (...).
    """
    M = np.asarray(M, dtype=float)
    _check_mat(M, "project_to_so3")
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0.0, 1.0, d)
    D = np.ones(M.shape[:-1])
    D[..., 2] = d
    R = (U * D[..., None, :]) @ Vt
    return R, np.max(np.abs(M - R), axis=(-2, -1))


def is_rotation(R: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """True where R^T R = I and det R = 1 to within tol. (..., 3, 3) -> (...) bool."""
    R = np.asarray(R, dtype=float)
    _check_mat(R, "is_rotation")
    orth = np.max(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)), axis=(-2, -1))
    return (orth <= tol) & (np.abs(np.linalg.det(R) - 1.0) <= tol)


def matrix_from_euler(roll_rad, pitch_rad, yaw_rad) -> np.ndarray:
    """R_ned_frd = Rz(yaw) Ry(pitch) Rx(roll), the aerospace ZYX sequence. (...) -> (..., 3, 3)."""
    if (
        isinstance(roll_rad, float)
        and isinstance(pitch_rad, float)
        and isinstance(yaw_rad, float)
        and math.isfinite(roll_rad + pitch_rad + yaw_rad)
    ):
        return _matrix_from_euler_one(roll_rad, pitch_rad, yaw_rad)
    phi, th, psi = np.broadcast_arrays(
        np.asarray(roll_rad, float), np.asarray(pitch_rad, float), np.asarray(yaw_rad, float)
    )
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(th), np.sin(th)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.stack(
        [
            np.stack([ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp], -1),
            np.stack([ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp], -1),
            np.stack([-st, sf * ct, cf * ct], -1),
        ],
        -2,
    )


def _matrix_from_euler_one(phi: float, th: float, psi: float) -> np.ndarray:
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(th), math.sin(th)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
            [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
            [-st, sf * ct, cf * ct],
        ]
    )


def euler_from_matrix(R: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) in rad of R_ned_frd, ZYX; yaw in (-pi, pi]. (..., 3, 3) -> (..., 3).

    At pitch = +-90 deg (gimbal lock) roll is set to 0 and the whole heading goes to yaw.
    """
    R = np.asarray(R, dtype=float)
    _check_mat(R, "euler_from_matrix")
    if R.ndim == 2:
        return _euler_from_matrix_one(R)
    pitch = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    lock = np.hypot(R[..., 2, 1], R[..., 2, 2]) < 1e-12
    roll = np.where(lock, 0.0, roll)
    yaw = np.where(lock, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), yaw)
    return np.stack([roll, pitch, yaw], -1)


def _euler_from_matrix_one(R: np.ndarray) -> np.ndarray:
    (r00, r01, _), (r10, r11, _), (r20, r21, r22) = R.tolist()
    pitch = -float(np.arcsin(min(max(r20, -1.0), 1.0)))
    if math.hypot(r21, r22) < 1e-12:  # gimbal lock
        return np.array([0.0, pitch, float(np.arctan2(-r01, r11))])
    roll, yaw = np.arctan2((r21, r10), (r22, r00)).tolist()
    return np.array([roll, pitch, yaw])


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of R with w >= 0. (..., 3, 3) -> (..., 4).

    Shepperd's method: the largest of 4 w^2, 4 x^2, 4 y^2, 4 z^2 (read off the trace and the
    diagonal) is the pivot, so no division by a small number occurs.
    """
    R = np.asarray(R, dtype=float)
    _check_mat(R, "quat_wxyz_from_matrix")
    if R.ndim == 2:
        q = _quat_wxyz_from_matrix_one(R)
        if q is not None:
            return q
    lead = R.shape[:-2]
    r = R.reshape(-1, 9)
    d0, d1, d2 = r[:, 0], r[:, 4], r[:, 8]
    m = len(r)
    cand = np.empty((m, 4))
    cand[:, 0] = 1 + d0 + d1 + d2
    cand[:, 1] = 1 + d0 - d1 - d2
    cand[:, 2] = 1 - d0 + d1 - d2
    cand[:, 3] = 1 - d0 - d1 + d2
    rows = np.arange(m)
    k = np.argmax(cand, axis=-1)
    s = np.sqrt(np.maximum(cand[rows, k], 0.0))  # 2|q_k|
    # The quaternion (times 2 s) for each pivot k is row k of a symmetric table: 4 w^2 ... on the
    # diagonal (s^2), sums and differences of the off-diagonal entries of R elsewhere.
    table = np.empty((m, 4, 4))
    table[:, _DIAG4, _DIAG4] = (s * s)[:, None]
    for (i, j), (p, q, sign) in _QUAT_OFF.items():
        table[:, i, j] = table[:, j, i] = r[:, p] + r[:, q] if sign > 0 else r[:, p] - r[:, q]
    q = table[rows, k] / (2.0 * s[:, None])
    q = q / np.sqrt(np.add.reduce(q * q, axis=-1))[:, None]
    return np.where(q[:, :1] < 0.0, -q, q).reshape(lead + (4,))


_DIAG4 = np.arange(4)
_QUAT_OFF = {
    # (pivot, component): (flat index p, flat index q, +1 for R_p + R_q, -1 for R_p - R_q)
    (0, 1): (7, 5, -1),  # a21 - a12
    (0, 2): (2, 6, -1),  # a02 - a20
    (0, 3): (3, 1, -1),  # a10 - a01
    (1, 2): (1, 3, +1),  # a01 + a10
    (1, 3): (2, 6, +1),  # a02 + a20
    (2, 3): (5, 7, +1),  # a12 + a21
}


def _quat_wxyz_from_matrix_one(R: np.ndarray) -> np.ndarray | None:
    """quat_wxyz_from_matrix of one finite matrix (None when it is not finite)."""
    (d0, a01, a02), (a10, d1, a12), (a20, a21, d2) = R.tolist()
    cand = (1 + d0 + d1 + d2, 1 + d0 - d1 - d2, 1 - d0 + d1 - d2, 1 - d0 - d1 + d2)
    if not math.isfinite(cand[0] + cand[1] + cand[2] + cand[3]):
        return None
    k = 0
    for i in (1, 2, 3):  # argmax, the first of equal maxima
        if cand[i] > cand[k]:
            k = i
    s = math.sqrt(max(cand[k], 0.0))  # 2 |q_k|
    ss = s * s
    if k == 0:
        q = (ss, a21 - a12, a02 - a20, a10 - a01)
    elif k == 1:
        q = (a21 - a12, ss, a01 + a10, a02 + a20)
    elif k == 2:
        q = (a02 - a20, a01 + a10, ss, a12 + a21)
    else:
        q = (a10 - a01, a02 + a20, a12 + a21, ss)
    d = 2.0 * s
    w, x, y, z = q[0] / d, q[1] / d, q[2] / d, q[3] / d
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    return np.array([w, x, y, z])


def matrix_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (w, x, y, z), normalised first. (..., 4) -> (..., 3, 3).

    Raises ValueError for a zero or non-finite quaternion.
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,):
        raise ValueError(f"matrix_from_quat_wxyz expects (..., 4), got {q.shape}")
    if q.ndim == 1:
        return matrix_from_quat_wxyz_floats(*q.tolist())
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(n)) or np.any(n < 1e-9):
        raise ValueError("quaternion must be finite and non-zero")
    w, x, y, z = np.moveaxis(q / n, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def matrix_from_quat_wxyz_floats(w: float, x: float, y: float, z: float) -> np.ndarray:
    """`matrix_from_quat_wxyz` of one quaternion given as four Python floats (a decoded message's
    fields), without building its (4,) array first: the same operations, the same bits.

    Raises ValueError for a zero or non-finite quaternion.
    """
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (math.isfinite(n) and n >= 1e-9):
        raise ValueError("quaternion must be finite and non-zero")
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
