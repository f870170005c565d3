"""The path frame of a fixed-wing aircraft (DESIGN.md section 6.1) and the desired attitude on it.

A fixed-wing aircraft moves along its velocity, so the paper's attitude R is the *path frame*
R_ned_path = [x_P y_P z_P]:

    x_P = v_ned / |v_ned|,  z_P = body z made orthogonal to x_P,  y_P = z_P x x_P,

with named fallbacks where that is undefined (`path_frame_fallback`: PATH_LOW_SPEED,
PATH_BODY_Z_ALONG_VELOCITY). Its wings-level frame W = [x_P e_h x_P x e_h] (e_h horizontal, to
the right of x_P) measures the bank (`path_bank`), and the desired attitude R_d along m_d is W(m_d)
banked by the aircraft's own path bank (`desired_path_attitude`).

Every function takes any leading batch shape (..., 3) / (..., 3, 3) and has no loop over aircraft,
except the (M, ...) row forms `path_frame_rows` and `path_wings_level`, which controllers.fixed_wing
calls on its flattened rows.
"""

from __future__ import annotations

import numpy as np

from controllers.vec import as_matrices, as_vectors, cross, dot, frame, norm, norm2, rot_x, unit

MIN_SPEED_MPS = 1.0
"""Below this speed the velocity has no usable direction: the path frame is the body frame."""

PARALLEL_TOL = 1e-6
"""|z_B - (z_B . x_P) x_P| below this (body z along the velocity): z_P comes from body y instead."""

VERTICAL_TOL = 1e-6
"""cos(gamma) below this (vertical velocity): the wings-level lateral axis comes from R_ref."""

PATH_OK = 0
"""Path frame from velocity and body z."""
PATH_LOW_SPEED = 1
"""|v| < MIN_SPEED_MPS: the path frame is the body frame."""
PATH_BODY_Z_ALONG_VELOCITY = 2
"""Body z (anti)parallel to the velocity: y_P is body y made orthogonal to x_P, z_P = x_P x y_P."""


def path_frame_rows(v: np.ndarray, speed: np.ndarray, R: np.ndarray):
    """(R_ned_path, fallback code) for (M, 3) velocities of the given speeds and (M, 3, 3) R.

    The row form of `path_frame_fallback`, for a caller that has flattened its rows and has the
    speeds already (|v| row-wise, as `controllers.vec.norm` gives them).
    """
    low = speed < MIN_SPEED_MPS
    any_low = low.any()
    x = unit(v, speed)
    if any_low:
        x = np.where(low[:, None], R[:, :, 0], x)
    zb = R[:, :, 2]
    zp = zb - dot(zb, x)[:, None] * x
    nz = norm2(zp)
    along = nz < PARALLEL_TOL
    if any_low:
        along &= ~low
    code = np.zeros(len(speed), dtype=np.int8)
    if along.any():
        yb = R[:, :, 1]
        yf = yb - dot(yb, x)[:, None] * x
        yf = unit(yf, norm2(yf))
        z = np.where(along[:, None], cross(x, yf), unit(zp, nz))
        code[along] = PATH_BODY_Z_ALONG_VELOCITY
    else:
        z = unit(zp, nz)
    y = cross(z, x)
    F = frame(x, y, z)
    if any_low:
        code[low] = PATH_LOW_SPEED
        F = np.where(low[:, None, None], R, F)
    return F, code


def path_frame(vel_ned_mps: np.ndarray, R_ned_frd: np.ndarray) -> np.ndarray:
    """R_ned_path = [x_P y_P z_P] (DESIGN.md 6.1). (..., 3), (..., 3, 3) -> (..., 3, 3).

    x_P = v / |v|, z_P = body z made orthogonal to x_P, y_P = z_P x x_P. Named fallbacks
    (see `path_frame_fallback`): PATH_LOW_SPEED (|v| < MIN_SPEED_MPS: the body frame) and
    PATH_BODY_Z_ALONG_VELOCITY (y_P = body y made orthogonal to x_P, z_P = x_P x y_P).
    """
    return path_frame_fallback(vel_ned_mps, R_ned_frd)[0]


def path_frame_fallback(
    vel_ned_mps: np.ndarray, R_ned_frd: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(R_ned_path (..., 3, 3), fallback code (...) int8: PATH_OK, PATH_LOW_SPEED, ...)."""
    return path_frame_speed(vel_ned_mps, R_ned_frd)[:2]


def path_frame_speed(
    vel_ned_mps: np.ndarray, R_ned_frd: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`path_frame_fallback` and the speeds it was formed with, |v| (...) (controllers.vec.norm),
    for a caller that passes them on (controllers.fixed_wing.rate_setpoint's `path`)."""
    v = as_vectors("vel_ned_mps", vel_ned_mps)
    lead = v.shape[:-1]
    R = as_matrices("R_ned_frd", R_ned_frd, lead)
    vf, Rf = v.reshape(-1, 3), R.reshape(-1, 3, 3)
    speed = norm(vf)
    Rp, code = path_frame_rows(vf, speed, Rf)
    return Rp.reshape(lead + (3, 3)), code.reshape(lead), speed.reshape(lead)


def _wings_level_core(x: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """W = [x e_h x_cross_e_h] with e_h = e_D x x / |.| (horizontal, to the right of x).

    x unit (M, 3). When x is vertical (cos(gamma) < VERTICAL_TOL) e_h is R_ref's y made orthogonal
    to x, or R_ref's z when that y is itself along x.
    """
    e_h = np.empty(x.shape)  # e_D x x
    e_h[:, 0] = -x[:, 1]
    e_h[:, 1] = x[:, 0]
    e_h[:, 2] = 0.0
    nh = norm2(e_h)
    vertical = nh < VERTICAL_TOL
    if vertical.any():
        yr, zr = R_ref[:, :, 1], R_ref[:, :, 2]
        yo = yr - dot(yr, x)[:, None] * x
        zo = zr - dot(zr, x)[:, None] * x
        ny, nz = norm2(yo), norm2(zo)
        ref = np.where((ny >= nz)[:, None], unit(yo, ny), unit(zo, nz))
        e_h = np.where(vertical[:, None], ref, unit(e_h, nh))
    else:
        e_h = unit(e_h, nh)
    return frame(x, e_h, cross(x, e_h))


def wings_level_frame(x_ned: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """The wings-level frame along the direction x: [x, e_h, x x e_h], e_h horizontal to the right.

    (..., 3), (..., 3, 3) -> (..., 3, 3). x need not be unit (a zero x raises ValueError). It is
    the frame of heading chi and flight-path angle gamma with zero bank, i.e.
    matrix_from_euler(0, gamma, chi). For a vertical x the lateral axis is taken from R_ref (its y
    axis, or its z axis when that y is along x), so the frame is defined everywhere.
    """
    x = as_vectors("x_ned", x_ned)
    lead = x.shape[:-1]
    R_ref = as_matrices("R_ref", R_ref, lead)
    xf = x.reshape(-1, 3)
    n = norm(xf)
    if not (np.isfinite(n) & (n > 0.0)).all():
        raise ValueError("wings_level_frame: x_ned must be finite and non-zero")
    return _wings_level_core(unit(xf, n), R_ref.reshape(-1, 3, 3)).reshape(lead + (3, 3))


def path_bank(R_ned_path: np.ndarray) -> np.ndarray:
    """Bank about x_P of a path frame from its wings-level frame, (-pi, pi]. (..., 3, 3) -> (...).

    Positive is right wing down (lift tilted to the right), as the Euler roll of R_ned_path.
    """
    R = as_matrices("R_ned_path", R_ned_path, np.shape(R_ned_path)[:-2])
    Rf = R.reshape(-1, 3, 3)
    return _path_bank_core(Rf, path_wings_level(Rf)).reshape(R.shape[:-2])


def path_wings_level(R_ned_path: np.ndarray) -> np.ndarray:
    """The wings-level frame of each path frame's x axis, (M, 3, 3) -> (M, 3, 3): what `path_bank`
    and controllers.fixed_wing.rate_setpoint both need, for a caller that passes it to both
    (`path=`, `W_path=`)."""
    return _wings_level_core(R_ned_path[:, :, 0], R_ned_path)


def _path_bank_core(Rf: np.ndarray, W: np.ndarray) -> np.ndarray:
    y = Rf[:, :, 1]
    return np.arctan2(dot(y, W[:, :, 2]), dot(y, W[:, :, 1]))


def desired_path_attitude(
    m_d_ned: np.ndarray,
    R_ned_path: np.ndarray,
    roll: str = "aircraft",
    *,
    W_path: np.ndarray | None = None,
) -> np.ndarray:
    """The fixed-wing R_d with x = m_d. (..., 3), (..., 3, 3) -> (..., 3, 3).

    roll = "aircraft" (default): R_d = W(m_d) Rx(phi), wings-level along m_d then banked by the
    aircraft's own path bank phi. The paper's free roll of R_d is spent on the bank (DESIGN.md
    section 6), so the bank is never an attitude error: log(R_d^T R_path) = Rx(-phi) log(W(m_d)^T
    W(x_P)) and the commanded path turn R_path omega is the same whatever the aircraft's bank.
    roll = "level": R_d = W(m_d), wings level. A banked aircraft then carries a roll error phi in
    R_e, and the logarithm mixes it into the turn axes (about phi / 2 of rotation, by BCH), so part
    of a heading error becomes a pitch command.
    For a vertical m_d the lateral axis comes from the aircraft's path frame.
    W_path: `path_wings_level(R_ned_path.reshape(-1, 3, 3))` when the caller has it already.
    """
    m = as_vectors("m_d_ned", m_d_ned)
    lead = m.shape[:-1]
    Rp = as_matrices("R_ned_path", R_ned_path, lead)
    Wd = wings_level_frame(m, Rp)
    if roll == "level":
        return Wd
    if roll != "aircraft":
        raise ValueError(f"roll must be 'aircraft' or 'level', got {roll!r}")
    if W_path is None:
        return Wd @ rot_x(path_bank(Rp))
    Rf = Rp.reshape(-1, 3, 3)
    return Wd @ rot_x(_path_bank_core(Rf, W_path).reshape(lead))


def path_rotation_error(R_ned_path: np.ndarray, R_d: np.ndarray) -> np.ndarray:
    """R_e = R_d^T R_ned_path, the paper's attitude error with the path frame as R. (..., 3, 3)."""
    R = np.asarray(R_ned_path, dtype=float)
    R_d = as_matrices("R_d", R_d, R.shape[:-2])
    return np.swapaxes(R_d, -1, -2) @ R


TURN_BLEND_RAD = (float(np.radians(120.0)), float(np.radians(150.0)))
"""delta between these: the target direction blends from m_d to the turn-round target."""


def turn_target(
    m_d_ned: np.ndarray, R_ned_path: np.ndarray, side: np.ndarray | float
) -> np.ndarray:
    """The direction an aircraft is turned toward: m_d, or near delta = pi a turn-round target.

    (..., 3), (..., 3, 3), side (...) or scalar in {+1 (right), -1 (left)} -> (..., 3) unit.
    For delta = angle(x_P, m_d) up to TURN_BLEND_RAD[0] the target is m_d itself. From
    TURN_BLEND_RAD[1] on it is 90 deg to the `side` of the course, horizontal, tilted by m_d's
    own flight-path angle (so the climb or descent m_d asks for is flown while turning round),
    and between the two a normalised blend (the blend never cancels: the two directions are
    less than 150 deg apart there). The side comes from the caller (one for the whole swarm:
    controllers.coordinator), which is what makes the turn round unambiguous at delta = pi.
    """
    m = np.asarray(m_d_ned, dtype=float)
    Rp = np.asarray(R_ned_path, dtype=float)
    x = Rp[..., :, 0]
    s = np.asarray(side, dtype=float)
    delta = np.arccos(dot(x, m).clip(-1.0, 1.0))
    # the side's horizontal normal of the course (the path's own y when the course is vertical)
    e_h = np.empty(x.shape)  # e_D x x
    e_h[..., 0] = -x[..., 1]
    e_h[..., 1] = x[..., 0]
    e_h[..., 2] = 0.0
    nh = norm2(e_h)[..., None]
    level = nh > VERTICAL_TOL
    if level.all():  # (the np.where below would select every row)
        e_h = e_h / nh
    else:
        e_h = np.where(level, e_h / np.where(level, nh, 1.0), Rp[..., :, 1])
    # s e_h |m_h| + (0, 0, m_D), the sum written out (0 added to the horizontal parts too)
    round_t = s[..., None] * e_h * norm2(m[..., :2])[..., None]
    round_t[..., :2] += 0.0
    round_t[..., 2] += m[..., 2]
    lo, hi = TURN_BLEND_RAD
    w = ((delta - lo) / (hi - lo)).clip(0.0, 1.0)[..., None]
    w = w * w * (3.0 - 2.0 * w)  # smoothstep: the target's rate stays bounded
    t = (1.0 - w) * m + w * round_t
    nt = norm2(t)[..., None]
    if (nt > 1e-9).all():  # (the np.where below would select every row)
        return t / nt
    return np.where(nt > 1e-9, t / np.where(nt > 1e-9, nt, 1.0), round_t)


def transported_attitude(m_ned: np.ndarray, R_ned_path: np.ndarray) -> np.ndarray:
    """R_d = Rot(x_P -> m) R_path: the path frame turned by the smallest rotation that takes its
    x axis onto m (unit). (..., 3), (..., 3, 3) -> (..., 3, 3).

    Continuous in m everywhere except m = -x_P (which `turn_target` never gives), the vertical
    included (no wings-level reference is needed), and R_e = R_d^T R_path is a rotation about an
    axis orthogonal to x_P: the paper's omega then has no roll part, whatever the bank (the
    bank is never an attitude error), and its pitch and yaw parts are the climb and the turn
    toward m in the proportion the geometry asks for. Rodrigues' form with c = x_P x m:
    Rot = I + [c]x + [c]x^2 / (1 + x_P . m).
    """
    m = np.asarray(m_ned, dtype=float)
    Rp = np.asarray(R_ned_path, dtype=float)
    x = Rp[..., :, 0]
    c = np.cross(x, m)
    k = 1.0 / np.maximum(1.0 + np.sum(x * m, axis=-1), 1e-9)
    zero = np.zeros_like(c[..., 0])
    C = np.stack(
        [
            np.stack([zero, -c[..., 2], c[..., 1]], axis=-1),
            np.stack([c[..., 2], zero, -c[..., 0]], axis=-1),
            np.stack([-c[..., 1], c[..., 0], zero], axis=-1),
        ],
        axis=-2,
    )
    Rot = np.eye(3) + C + (C @ C) * k[..., None, None]
    return Rot @ Rp
