"""The paper's ideal 3D unicycle at constant speed, integrated by explicit Lie-Euler.

Each robot has a position p and an attitude R = [x_B y_B z_B] (body axes as columns) and obeys

    p_dot = s x_B,   R_dot = R hat(omega)

with s its constant speed and omega its body rate. One step of length dt, in the authors' order:

    R <- R exp(dt hat(omega)),   then   p <- p + (dt s) x_B with x_B = R[..., :, 0] the updated R.

The exponential is controllers.attitude's half-angle Rodrigues form by default (what
`attitude.lie_euler_step` uses), or any other map passed as `exp`, e.g. `so3.exp` (the classic
Rodrigues form). The two agree to rounding (about 1e-16) but not bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from controllers import attitude


def lie_euler_step(
    pos_m: np.ndarray,
    R: np.ndarray,
    omega_rps: np.ndarray,
    speed_mps: float,
    dt_s: float,
    *,
    exp: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One explicit Lie-Euler step of every unicycle: (pos_m, R) at t + dt_s.

    pos_m (..., 3), R (..., 3, 3), omega_rps (..., 3) body rates in rad/s; speed_mps one speed for
    every robot. Returns new arrays (pos_m (..., 3), R (..., 3, 3)); the inputs are not changed.
    R <- R @ exp(dt_s * omega), with `attitude.lie_euler_step` when `exp` is None; then
    pos <- pos + (dt_s * speed_mps) * R[..., :, 0] with the updated R.
    """
    p = np.asarray(pos_m, dtype=float)
    R = np.asarray(R, dtype=float)
    omega = np.asarray(omega_rps, dtype=float)
    if p.shape[-1:] != (3,) or R.shape != p.shape + (3,) or omega.shape != p.shape:
        raise ValueError(
            f"pos_m (..., 3), R (..., 3, 3) and omega_rps (..., 3) of one batch shape expected, "
            f"got {p.shape}, {R.shape} and {omega.shape}"
        )
    if exp is None:
        R = attitude.lie_euler_step(R, omega, dt_s)
    else:
        R = R @ exp(dt_s * omega)
    return p + (dt_s * speed_mps) * R[..., :, 0], R
