"""The paper's attitude law on SO(3) and its gain selection, vectorised over leading axes.

With the attitude error R_e = R_d^T R and tau_e = log(R_e)^vee, mu = |tau_e|, the law is

    Omega = -k_w log(R_e) + Ad_{R_e^T}(Omega_d^k)        (eq: omega_control_know)
    omega = -k_w tau_e + R_e^T omega_d^k                  (the same, as vectors)

where omega_d^k is the known part of R_d's body rate (R_d_dot = R_d hat(omega_d)). Without any
feed-forward (omega_d^k = 0) it is eq. omega_control. With the full body rate of R_d known, the
error obeys R_e_dot = R_e hat(-k_w tau_e), so mu(t) = mu(0) exp(-k_w t) (Prop. 1).

Feed-forward variants (`FEEDFORWARDS`):
- "adjoint": R_e^T omega_d^k, the paper's equation (default);
- "body": omega_d^k added as is, the variant the paper's published figures were made with. It is
  not the paper's equation: it equals the adjoint one only where R_e = I.

Gains: k1 = sqrt(2) omega_m_max / mu_star (Prop. 2) keeps the alignment error within mu_star
under an unknown rotation of R_d with rate at most omega_m_max; k2 = 2 pi s / (-D0 +
sqrt(D0^2 + lambda_min(P0))) (Prop. 3) from the initial centroid-relative deployment.
"""

from __future__ import annotations

import numpy as np

from controllers import so3
from controllers.source_seeking import (
    DEFAULT_MIN_LAMBDA_M2,
    DEFAULT_REL_LAMBDA,
    DegenerateDeploymentError,
    covariance,
    radius,
)

FEEDFORWARDS = ("adjoint", "body")
"""The feed-forward variants of `omega_control`."""

# Linear maps as matrices on flattened (..., 9) rotation matrices / (..., 3) vectors: one matmul
# each instead of a stack of slices (these kernels run once per simulation step).
_EPS = np.zeros((3, 3, 3))
_EPS[0, 1, 2] = _EPS[1, 2, 0] = _EPS[2, 0, 1] = 1.0
_EPS[0, 2, 1] = _EPS[2, 1, 0] = _EPS[1, 0, 2] = -1.0
_HAT_3x9 = -_EPS.transpose(2, 0, 1).reshape(3, 9)
"""w @ _HAT_3x9 = hat(w) flattened row-major: hat(w)_ij = -eps_ijk w_k."""
_VEE_TR_9x4 = np.zeros((9, 4))
_VEE_TR_9x4[:, :3] = 0.5 * _EPS.transpose(2, 1, 0).reshape(9, 3)  # vee(R)_i = eps_ijk R_kj / 2
_VEE_TR_9x4[[0, 4, 8], 3] = 1.0  # trace
_I9 = np.eye(3).reshape(9)
_ONES3 = np.ones(3)


def _sinc(t: np.ndarray) -> np.ndarray:
    """sin(t) / t, 1 at t = 0 (sin and the quotient are accurate to an ulp for every t > 0)."""
    return np.divide(np.sin(t), t, out=np.ones_like(t), where=t != 0.0)


def _log_fused(R: np.ndarray) -> np.ndarray:
    """so3.log(R) for rotations, with fewer array operations; near pi it calls so3.log itself.

    Same closed form as so3.log's generic branch: w = vee(R) / sinc(theta),
    theta = atan2(|vee(R)|, (tr R - 1) / 2). (..., 3, 3) -> (..., 3).
    """
    q = R.reshape(R.shape[:-2] + (9,)) @ _VEE_TR_9x4
    v = q[..., :3]
    s = np.sqrt(np.square(v) @ _ONES3)
    theta = np.arctan2(s, 0.5 * (q[..., 3] - 1.0))
    w = v / _sinc(theta)[..., None]
    if theta.size and theta.max() > so3.NEAR_PI_RAD:
        near = theta > so3.NEAR_PI_RAD
        w[near] = so3.log(R[near])
    return w


def _exp_fused(w: np.ndarray) -> np.ndarray:
    """so3.exp(w) with fewer array operations. (..., 3) -> (..., 3, 3).

    Rodrigues in the form cos(t) I + (1 - cos t) / t^2 w w^T + sinc(t) hat(w), t = |w|, all from
    the half angle h = t / 2 and u = sin(h) / h: sinc(t) = u cos(h), (1 - cos t) / t^2 = u^2 / 2,
    cos(t) = 1 - 2 sin(h)^2 (no cancellation at small t).
    """
    h = 0.5 * np.sqrt(np.square(w) @ _ONES3)[..., None]
    sh = np.sin(h)
    u = np.divide(sh, h, out=np.ones_like(h), where=h != 0.0)
    outer = (w[..., :, None] * w[..., None, :]).reshape(w.shape[:-1] + (9,))
    R9 = (1.0 - 2.0 * sh * sh) * _I9 + (0.5 * u * u) * outer + (u * np.cos(h)) * (w @ _HAT_3x9)
    return R9.reshape(w.shape[:-1] + (3, 3))


def lie_euler_step(R: np.ndarray, omega_rps: np.ndarray, dt_s: float) -> np.ndarray:
    """One explicit Lie-Euler step of R_dot = R hat(omega): R exp(dt hat(omega)).

    R (..., 3, 3), omega (..., 3) body rate in rad/s -> (..., 3, 3).
    """
    return np.asarray(R, dtype=float) @ _exp_fused(dt_s * np.asarray(omega_rps, dtype=float))


def _check_feedforward(feedforward: str) -> None:
    if feedforward not in FEEDFORWARDS:
        raise ValueError(f"unknown feedforward {feedforward!r}: expected one of {FEEDFORWARDS}")


def attitude_error(R: np.ndarray, R_d: np.ndarray) -> np.ndarray:
    """R_e = R_d^T R. (..., 3, 3), (..., 3, 3) -> (..., 3, 3) (broadcast)."""
    R = np.asarray(R, dtype=float)
    R_d = np.asarray(R_d, dtype=float)
    if R.shape[-2:] != (3, 3) or R_d.shape[-2:] != (3, 3):
        raise ValueError(f"R and R_d must be (..., 3, 3), got {R.shape} and {R_d.shape}")
    return np.swapaxes(R_d, -1, -2) @ R


def omega_control(
    R: np.ndarray,
    R_d: np.ndarray,
    k_w: float | np.ndarray,
    omega_dk: np.ndarray | None = None,
    feedforward: str = "adjoint",
) -> np.ndarray:
    """Commanded body rate omega (eq: omega_control_know), (..., 3), rad/s.

    R, R_d: (..., 3, 3) current and desired attitudes (body axes as columns); k_w: gain (1/s),
    scalar or broadcastable to (...); omega_dk: (..., 3) known body rate of R_d (R_d's own
    frame), None for zero (eq: omega_control); feedforward: "adjoint" adds R_e^T omega_dk,
    "body" adds omega_dk.
    """
    return omega_control_with_error(R, R_d, k_w, omega_dk, feedforward)[0]


def omega_control_with_error(
    R: np.ndarray,
    R_d: np.ndarray,
    k_w: float | np.ndarray,
    omega_dk: np.ndarray | None = None,
    feedforward: str = "adjoint",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`omega_control` that also returns what it computed on the way: (omega, tau_e, R_e).

    omega and tau_e = log(R_d^T R)^vee are (..., 3), R_e = R_d^T R is (..., 3, 3); mu = |tau_e|.
    """
    _check_feedforward(feedforward)
    R_e = attitude_error(R, R_d)
    tau_e = _log_fused(R_e)
    if isinstance(k_w, (int, float)):
        omega = tau_e * -float(k_w)
    else:
        omega = tau_e * -np.asarray(k_w, dtype=float)[..., None]
    if omega_dk is None:
        return omega, tau_e, R_e
    w = np.asarray(omega_dk, dtype=float)
    if w.shape[-1:] != (3,):
        raise ValueError(f"omega_dk must be (..., 3), got {w.shape}")
    if feedforward == "adjoint":  # R_e^T w, as a row vector times R_e
        return omega + (w[..., None, :] @ R_e)[..., 0, :], tau_e, R_e
    return omega + w, tau_e, R_e


def alignment_errors(R: np.ndarray, R_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mu, delta), each (...), rad.

    mu = |log(R_d^T R)| is the attitude error angle; delta = arccos(x_B . x_Bd) is the angle
    between the body x-axes (first columns), i.e. between the heading and m_d. delta <= mu.
    """
    R = np.asarray(R, dtype=float)
    R_d = np.asarray(R_d, dtype=float)
    mu = so3.rotation_angle(attitude_error(R, R_d))
    c = np.sum(R[..., :, 0] * R_d[..., :, 0], axis=-1)
    delta = np.arccos(np.clip(c, -1.0, 1.0))
    return mu, delta


def gain_k1(omega_m_max_rps: float, mu_star_rad: float) -> float:
    """k1 = sqrt(2) omega_m_max / mu_star (Prop. 2), 1/s."""
    if not (np.isfinite(omega_m_max_rps) and omega_m_max_rps >= 0.0):
        raise ValueError(f"omega_m_max must be finite and >= 0, got {omega_m_max_rps}")
    if not (np.isfinite(mu_star_rad) and 0.0 < mu_star_rad <= np.pi):
        raise ValueError(f"mu_star must be in (0, pi] rad, got {mu_star_rad}")
    return float(np.sqrt(2.0) * omega_m_max_rps / mu_star_rad)


def gain_k2(
    speed_mps: float,
    x_m: np.ndarray,
    min_lambda_m2: float = DEFAULT_MIN_LAMBDA_M2,
    rel_lambda: float = DEFAULT_REL_LAMBDA,
) -> tuple[float, float, float]:
    """(k2, D0_m, lambda_min_P0_m2) of Prop. 3 for one swarm's initial deployment.

    x_m: (N, 3) centroid-relative positions x_i(t0) = p_i - p_c. D0 = max_i |x_i|,
    P0 = (1/N) sum x_i x_i^T, k2 = 2 pi s / (-D0 + sqrt(D0^2 + lambda_min(P0))).
    Raises DegenerateDeploymentError when lambda_min(P0) ~ 0 (k2 would be infinite).
    The denominator is evaluated as lambda / (D0 + sqrt(D0^2 + lambda)), without cancellation.
    """
    x = np.asarray(x_m, dtype=float)
    if x.ndim != 2 or x.shape[-1] != 3:
        raise ValueError(f"x_m must be (N, 3), got shape {x.shape}")
    if not (np.isfinite(speed_mps) and speed_mps > 0.0):
        raise ValueError(f"speed must be finite and > 0, got {speed_mps}")
    if not np.all(np.isfinite(x)):
        raise ValueError("x_m must be finite")
    P0 = covariance(x)
    ev = np.linalg.eigvalsh(P0)
    lam, lam_max = float(ev[0]), float(ev[-1])
    floor = max(min_lambda_m2, rel_lambda * lam_max)
    if not lam > floor:
        raise DegenerateDeploymentError(
            f"degenerate initial deployment: lambda_min(P0) = {lam:.3e} m^2 is not above "
            f"{floor:.3e} m^2, so Prop. 3 has no finite gain k2",
            lambda_min_m2=lam,
        )
    D0 = float(radius(x))
    denom = lam / (D0 + np.sqrt(D0 * D0 + lam))  # = -D0 + sqrt(D0^2 + lam)
    return float(2.0 * np.pi * speed_mps / denom), D0, lam
