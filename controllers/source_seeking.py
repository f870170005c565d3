"""Source seeking: the swarm's deployment, the ascending direction L_sigma and its completion B(m).

Shape contract: positions p are (..., N, 3) (N robots, any leading batch axes), readings sigma are
(..., N), and the per-swarm results are (..., 3) or (..., 3, 3). An optional boolean mask `live`
(..., N) removes absent robots: the centroid, the radius D and the count N are then taken over the
live robots only, and an absent robot's position and reading are never read (they may be NaN).

Definitions (the paper's Prop. 3 and eq. l_sigma, eq. md):

    p_c = (1/N) sum_i p_i                     centroid
    x_i = p_i - p_c                           centroid-relative deployment
    P   = (1/N) sum_i x_i x_i^T               deployment covariance
    D   = max_i |x_i|
    L_sigma = 1/(N D^2) sum_i sigma_i x_i     (eq: l_sigma)
    m_d = L_sigma / |L_sigma|                 (eq: md)

A deployment with lambda_min(P) ~ 0 (all robots on a plane) makes L_sigma blind to the normal
direction and Prop. 3's gain k2 infinite: `check_deployment` refuses it.
"""

from __future__ import annotations

import math

import numpy as np

DEFAULT_MIN_LAMBDA_M2 = 1e-9
"""Absolute floor on lambda_min(P), m^2, below which a deployment is degenerate."""

DEFAULT_REL_LAMBDA = 1e-9
"""Relative floor: a deployment is also degenerate when lambda_min(P) <= this * lambda_max(P).

Rounding alone leaves lambda_min of a planar deployment near 1e-16 lambda_max, so at large
scale an absolute floor alone would miss it.
"""

REL_ZERO_L_SIGMA = 1e-10
"""|sum sigma_i x_i| at or below this times D sum |sigma_i| has no direction (cancellation).

Equal readings cancel to about 1e-16 of the sum of magnitudes; a real gradient across the swarm
stays many orders above this.
"""

BASIS_SWITCH_VZ = -0.99999999
"""Below this vz the authors' basis switches n to (0, -1, 0) (B(m) is singular at m = -e_z)."""


class DegenerateDeploymentError(ValueError):
    """The deployment spans less than 3D (lambda_min(P) ~ 0); the message names the value."""

    def __init__(self, message: str, lambda_min_m2: float | np.ndarray | None = None) -> None:
        super().__init__(message)
        self.lambda_min_m2 = lambda_min_m2


class VanishingAscentError(ValueError):
    """L_sigma is zero (or not finite), so there is no ascending direction m_d."""

    def __init__(self, message: str, norm: float | np.ndarray | None = None) -> None:
        super().__init__(message)
        self.norm = norm


def _positions(p: np.ndarray, name: str = "p") -> np.ndarray:
    p = np.asarray(p, dtype=float)
    if p.ndim < 2 or p.shape[-1] != 3:
        raise ValueError(f"{name} must be (..., N, 3), got shape {p.shape}")
    return p


def _live_weights(p: np.ndarray, live: np.ndarray | None) -> np.ndarray | None:
    """(..., N) float weights (1 live, 0 absent), or None when everyone is live."""
    if live is None:
        return None
    live = np.asarray(live)
    if live.dtype != bool:
        raise ValueError(f"live must be a boolean mask, got dtype {live.dtype}")
    try:
        live = np.broadcast_to(live, p.shape[:-1])
    except ValueError:
        raise ValueError(
            f"live of shape {live.shape} does not match p of shape {p.shape}"
        ) from None
    n_live = np.sum(live, axis=-1)
    if np.any(n_live == 0):
        raise ValueError("live mask has no live robot in at least one swarm")
    return live.astype(float)


def centroid(p: np.ndarray, live: np.ndarray | None = None) -> np.ndarray:
    """p_c = (1/N) sum_i p_i over the (live) robots. (..., N, 3) -> (..., 3)."""
    p = _positions(p)
    w = _live_weights(p, live)
    if w is None:
        return np.mean(p, axis=-2)
    pz = np.where(w[..., None] > 0, p, 0.0)
    return np.sum(pz, axis=-2) / np.sum(w, axis=-1)[..., None]


def deployment(p: np.ndarray, live: np.ndarray | None = None) -> np.ndarray:
    """x_i = p_i - p_c. (..., N, 3) -> (..., N, 3); absent robots get x_i = 0."""
    p = _positions(p)
    x = p - centroid(p, live)[..., None, :]
    if live is not None:
        x = np.where(np.broadcast_to(np.asarray(live), p.shape[:-1])[..., None], x, 0.0)
    return x


def covariance(x: np.ndarray, live: np.ndarray | None = None) -> np.ndarray:
    """P = (1/N) sum_i x_i x_i^T of a centroid-relative deployment. (..., N, 3) -> (..., 3, 3).

    With `live`, absent rows are ignored and N counts the live robots.
    """
    x = _positions(x, "x")
    w = _live_weights(x, live)
    if w is None:
        return np.einsum("...ni,...nj->...ij", x, x) / x.shape[-2]
    xz = np.where(w[..., None] > 0, x, 0.0)
    return np.einsum("...ni,...nj->...ij", xz, xz) / np.sum(w, axis=-1)[..., None, None]


def lambda_min(P: np.ndarray) -> np.ndarray:
    """Smallest eigenvalue of the symmetric P (eigvalsh). (..., 3, 3) -> (...)."""
    P = np.asarray(P, dtype=float)
    if P.shape[-2:] != (3, 3):
        raise ValueError(f"lambda_min expects (..., 3, 3), got {P.shape}")
    return np.linalg.eigvalsh(P)[..., 0]


def radius(x: np.ndarray, live: np.ndarray | None = None) -> np.ndarray:
    """D = max_i |x_i| over the (live) robots. (..., N, 3) -> (...)."""
    x = _positions(x, "x")
    r = np.linalg.norm(x, axis=-1)
    if live is not None:
        r = np.where(np.broadcast_to(np.asarray(live), r.shape), r, -np.inf)
    return np.max(r, axis=-1)


def is_degenerate(
    P: np.ndarray,
    min_lambda_m2: float = DEFAULT_MIN_LAMBDA_M2,
    rel_lambda: float = DEFAULT_REL_LAMBDA,
) -> np.ndarray:
    """True where lambda_min(P) <= max(min_lambda_m2, rel_lambda * lambda_max(P)). (...)."""
    ev = np.linalg.eigvalsh(np.asarray(P, dtype=float))
    lam_min, lam_max = ev[..., 0], ev[..., -1]
    return ~(lam_min > np.maximum(min_lambda_m2, rel_lambda * lam_max))


def check_deployment(
    x: np.ndarray,
    min_lambda_m2: float = DEFAULT_MIN_LAMBDA_M2,
    rel_lambda: float = DEFAULT_REL_LAMBDA,
    live: np.ndarray | None = None,
) -> np.ndarray:
    """Refuse a degenerate deployment; return lambda_min(P) (...) when it is not.

    x is centroid-relative, (..., N, 3). Raises DegenerateDeploymentError naming the smallest
    lambda_min(P) found and the threshold it failed.
    """
    x = _positions(x, "x")
    P = covariance(x, live)
    ev = np.linalg.eigvalsh(P)
    lam_min, lam_max = ev[..., 0], ev[..., -1]
    floor = np.maximum(min_lambda_m2, rel_lambda * lam_max)
    bad = ~(lam_min > floor)
    if np.any(bad):
        worst = float(np.min(np.where(bad, lam_min, np.inf)))
        n_bad = int(np.sum(bad))
        where = "" if bad.ndim == 0 else f" in {n_bad} of {bad.size} swarms"
        raise DegenerateDeploymentError(
            f"degenerate deployment{where}: lambda_min(P) = {worst:.3e} m^2 is not above "
            f"{float(np.max(np.where(bad, floor, -np.inf))):.3e} m^2 (robots on a plane, a line or "
            "a point; Prop. 3 has no finite gain)",
            lambda_min_m2=worst,
        )
    return lam_min


def _l_sigma_parts(
    p: np.ndarray, sigma: np.ndarray, live: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(sum_i sigma_i x_i (..., 3), N D^2 (..., 1), D sum_i |sigma_i| (...)), live robots only."""
    p = _positions(p)
    sigma = np.asarray(sigma, dtype=float)
    if sigma.shape != p.shape[:-1]:
        raise ValueError(f"sigma must have shape {p.shape[:-1]} to match p, got {sigma.shape}")
    if live is None:
        n = p.shape[-2]
        x = p - (p.sum(axis=-2) * (1.0 / n))[..., None, :]
        D2 = (np.square(x) @ np.ones(3)).max(axis=-1)
        total = (sigma[..., None, :] @ x)[..., 0, :]
        denom = n * D2
        mag = np.sqrt(D2) * np.abs(sigma).sum(axis=-1)
    else:
        x = deployment(p, live)
        w = _live_weights(p, live)
        s = np.where(w > 0, sigma, 0.0)
        total = np.einsum("...n,...ni->...i", s, x)
        D = radius(x, live)
        denom = np.sum(w, axis=-1) * D**2
        mag = D * np.abs(s).sum(axis=-1)
    return total, np.asarray(denom)[..., None], np.asarray(mag)


def _divide_or_zero(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    if (den > 0).all():
        return num / den
    with np.errstate(divide="ignore", invalid="ignore"):
        out = num / den
    return np.where(den > 0, out, 0.0)


def l_sigma(p: np.ndarray, sigma: np.ndarray, live: np.ndarray | None = None) -> np.ndarray:
    """L_sigma = 1/(N D^2) sum_i sigma_i x_i (eq: l_sigma). (..., N, 3), (..., N) -> (..., 3).

    x_i is centroid-relative and D = max_i |x_i|; with `live` only the live robots count.
    A swarm with D = 0 (all robots at one point) gives L_sigma = 0.
    """
    total, denom, _ = _l_sigma_parts(p, sigma, live)
    return _divide_or_zero(total, denom)


def ascent_direction(
    p: np.ndarray,
    sigma: np.ndarray,
    live: np.ndarray | None = None,
    rel_tol: float = REL_ZERO_L_SIGMA,
) -> np.ndarray:
    """m_d = L_sigma / |L_sigma| (eq: md), unit (..., 3).

    Raises VanishingAscentError (naming the norm) when, in any swarm, L_sigma is not finite or
    |sum_i sigma_i x_i| <= rel_tol * D sum_i |sigma_i| (its largest possible size): the sum is
    then zero up to rounding (equal readings, all robots at one point, all readings zero) and
    has no direction.
    Use `l_sigma` to handle that case yourself.
    """
    total, denom, mag = _l_sigma_parts(p, sigma, live)
    norm = np.sqrt(np.square(total) @ np.ones(3))
    # D = 0 gives total = mag = 0, caught here too; NaN fails the comparison
    ok = (norm > rel_tol * mag) & (norm < np.inf)
    if not ok.all():
        L_norm = _divide_or_zero(norm, denom[..., 0])
        worst = float(np.min(np.where(ok, np.inf, L_norm)))
        raise VanishingAscentError(
            f"|L_sigma| = {worst:.3e} in {int(np.sum(~ok))} of {ok.size} swarms: no ascending "
            "direction (equal readings, all readings zero, or all robots at one point)",
            norm=worst,
        )
    return total / norm[..., None]


def _basis_rows(vx: float, vy: float, vz: float) -> list[list[float]]:
    """B(m) of one direction, row by row (see basis_from_direction)."""
    if vz < BASIS_SWITCH_VZ:  # n = (0, -1, 0): z_Bd = (0, 1, 0), y_Bd = z_Bd x m = (vz, 0, -vx)
        return [[vx, vz, 0.0], [vy, 0.0, 1.0], [vz, -vx, 0.0]]
    a = (vx * vx + vy * vy) / (1.0 - vz) if vz < 0.0 else 1.0 + vz
    q = vx / a
    return [[vx, -q * vy, q * vx - 1.0], [vy, vz + q * vx, q * vy], [vz, -vy, vx]]


def swarm_estimate(
    p: np.ndarray,
    sigma: np.ndarray,
    live: np.ndarray | None = None,
    rel_tol: float = REL_ZERO_L_SIGMA,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """One step's swarm numbers, each computed once: (p_c, x, P, eigenvalues of P ascending,
    L_sigma, m_d or None).

    Bit for bit what centroid, deployment, covariance, np.linalg.eigvalsh, l_sigma and
    ascent_direction return one by one for the same p, sigma and live (which recompute the
    centroid, the live weights and the radius each); m_d is None where ascent_direction would
    raise VanishingAscentError. A controller that needs all of them every step calls this.
    """
    p = _positions(p)
    sigma = np.asarray(sigma, dtype=float)
    if sigma.shape != p.shape[:-1]:
        raise ValueError(f"sigma must have shape {p.shape[:-1]} to match p, got {sigma.shape}")
    if live is not None and p.ndim == 2 and _every_row(live, p.shape[0]):
        # one swarm, every robot live: the masked branch below with each np.where selecting
        # every row and the weights' sum N (the same operations on the same values, fewer of them)
        n_live = np.float64(p.shape[0])
        c = np.add.reduce(p, axis=0) / n_live
        x = p - c
        P = np.einsum("...ni,...nj->...ij", x, x) / n_live
        total = np.einsum("...n,...ni->...i", sigma, x)
        D = np.maximum.reduce(np.sqrt(np.add.reduce(x * x, axis=-1)))
        L = _divide_or_zero(total, np.asarray(n_live * D**2)[..., None])
        norm = np.sqrt(np.square(total) @ np.ones(3))
        ok = (norm > rel_tol * (D * np.abs(sigma).sum(axis=-1))) & (norm < np.inf)
        m_d = total / norm[..., None] if ok.all() else None
        return c, x, P, np.linalg.eigvalsh(P), L, m_d
    w = _live_weights(p, live)
    if w is None:
        c = np.mean(p, axis=-2)
        x = p - c[..., None, :]
        P = np.einsum("...ni,...nj->...ij", x, x) / x.shape[-2]
        total, denom, mag = _l_sigma_parts(p, sigma, None)
    else:
        live_b = w > 0
        pz = np.where(live_b[..., None], p, 0.0)
        n_live = np.sum(w, axis=-1)
        c = np.sum(pz, axis=-2) / n_live[..., None]
        x = np.where(live_b[..., None], p - c[..., None, :], 0.0)
        P = np.einsum("...ni,...nj->...ij", x, x) / n_live[..., None, None]
        s = np.where(live_b, sigma, 0.0)
        total = np.einsum("...n,...ni->...i", s, x)
        D = np.max(np.where(live_b, np.linalg.norm(x, axis=-1), -np.inf), axis=-1)
        denom = np.asarray(n_live * D**2)[..., None]
        mag = np.asarray(D * np.abs(s).sum(axis=-1))
    L = _divide_or_zero(total, denom)
    norm = np.sqrt(np.square(total) @ np.ones(3))
    ok = (norm > rel_tol * mag) & (norm < np.inf)
    m_d = total / norm[..., None] if ok.all() else None
    return c, x, P, np.linalg.eigvalsh(P), L, m_d


def _every_row(live, n: int) -> bool:
    """True when `live` is an (n,) boolean mask with every robot live."""
    return (
        type(live) is np.ndarray and live.dtype == bool and live.shape == (n,) and bool(live.all())
    )


ASCENT_FORMS = ("paper", "compensated")
"""How m_d is taken from the readings: "paper", L_sigma / |L_sigma| (eq. md); "compensated",
`compensated_direction` (DESIGN.md section 6, item 7)."""

MIN_COMPENSATED_ROBOTS = 6
"""The compensated direction needs at least this many robots; with fewer the paper's m_d is
flown. The fit has five unknowns (mean, gradient, curvature), and S_z needs heights that the
horizontal positions do not explain: 4 robots leave one degree of freedom for that, and a
4-aircraft swarm had S_z / P_zz = 0.11 (10 aircraft: 0.89), so its compensated m_d kept it level
153 m under a source it never reached (the paper's m_d reached it at 128 s; Aerosonde, 360 s)."""

MIN_HESSIAN_ROBOTS = 8
"""With at least this many robots the compensated fit takes the field's whole horizontal Hessian
(`hessian_direction`: three curvatures, x_n^2, x_e^2 and x_n x_e) instead of one (the squared
horizontal radius, `compensated_direction`). The fit then has seven unknowns, and 8 robots leave
S_z a height the horizontal positions and their squares do not explain. In a field three times
longer north than east (scales 2400, 800, 600 m) the one-curvature fit left a 10-aircraft
Aerosonde swarm 73 m under the source (seed 1; seeds 2-4: +6.9, +20.9, +27.6 m; 360 s): the
curvature it does not model leaks into the vertical as the tilt did."""

HESSIAN_TERMS = ((0, 0), (1, 1), (0, 1))
"""The horizontal quadratic terms of the full-Hessian fit, as index pairs of x: x_n^2, x_e^2,
x_n x_e. Their sum over the first two is the squared horizontal radius of the one-curvature fit."""

REL_CURVATURE_FLOOR = 1e-6
"""The curvature is not fitted when the part of the squared horizontal radius that the
positions do not explain linearly is at or below this share of its variance (robots on a
circle, or too few of them): it is then indistinguishable from the gradient."""


def compensated_direction(
    P: np.ndarray,
    L: np.ndarray,
    P_xu: np.ndarray,
    L_u: np.ndarray,
    P_uu: np.ndarray,
) -> np.ndarray:
    """The ascent direction of a deployment much wider than it is deep, (..., 3) unit or NaN.

    Inputs are centred moments over the robots: P = avg(x x^T) (..., 3, 3), L = avg(sigma x)
    (..., 3) (L_sigma times D^2), and, with u = |x_h|^2 - avg |x_h|^2 the squared horizontal
    radius about the centroid, P_xu = avg(x u) (..., 3), L_u = avg(sigma u) (...) and
    P_uu = avg(u^2) (...). Callers with fewer than MIN_COMPENSATED_ROBOTS robots fly the
    paper's m_d instead.

    L_sigma's vertical part, in a deployment a few tens of metres deep and hundreds wide, is
    mostly two things other than the field's vertical slope:
    - the deployment's tilt: for a linear field L_sigma = P g, so L_z = P_zz g_z + P_zh g_h,
      and the horizontal gradient g_h leaks into the vertical through P_zh;
    - the field's curvature H: to second order L = P g + avg((x^T H x / 2) x), and the second
      term's vertical part is H's horizontal curvature times avg(|x_h|^2 z), nonzero whenever
      the robots far from the centroid fly higher or lower than the rest.
    Here g (the gradient at the centroid) and the horizontal curvature are fitted to the
    readings by least squares, sigma_i ~ mean + g . x_i + c u_i (the curvature where it is
    determinable: REL_CURVATURE_FLOOR), and the direction is
    blkdiag(P_hh, S_z) g / |.|, S_z = P_zz - P_zh P_hh^-1 P_hz (the vertical spread that the
    horizontal positions do not explain). Properties (tests/controllers/test_compensated_ascent.py):
    - for a linear field and a deployment with P_hz = 0 it is L_sigma's direction exactly;
    - for every linear field and deployment it ascends: g . m > 0 (blkdiag(P_hh, S_z) is
      positive definite);
    - for a quadratic field curved alike in both horizontal axes its vertical part is the
      field's vertical slope alone: zero at the source's height.
    P must be non-degenerate (the caller's check_deployment); NaN where the direction is zero.
    """
    P = np.asarray(P, dtype=float)
    L = np.asarray(L, dtype=float)
    P_xu = np.asarray(P_xu, dtype=float)
    L_u = np.asarray(L_u, dtype=float)
    P_uu = np.asarray(P_uu, dtype=float)
    P_inv = np.linalg.inv(P)
    g0 = (P_inv @ L[..., None])[..., 0]  # the gradient without curvature
    a = (P_inv @ P_xu[..., None])[..., 0]  # u's linear part in x
    s_u = P_uu - (P_xu * a).sum(axis=-1)  # u's variance that x leaves
    fit = s_u > REL_CURVATURE_FLOOR * P_uu
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where(fit, (L_u - (P_xu * g0).sum(axis=-1)) / np.where(fit, s_u, 1.0), 0.0)
    g = g0 - c[..., None] * a
    return _weighted_direction(P, P_inv, g)


def _weighted_direction(P: np.ndarray, P_inv: np.ndarray, g: np.ndarray) -> np.ndarray:
    """blkdiag(P_hh, S_z) g / |.|, (..., 3) unit or NaN where it is zero."""
    # S_z = P_zz - P_zh P_hh^-1 P_hz, the Schur complement of P_hh: 1 / (P^-1)_zz
    d = np.concatenate(
        [(P[..., :2, :2] @ g[..., :2, None])[..., 0], (g[..., 2] / P_inv[..., 2, 2])[..., None]],
        axis=-1,
    )
    norm = np.sqrt((d * d).sum(axis=-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where((norm > 0.0)[..., None], d / norm[..., None], np.nan)


def hessian_direction(
    P: np.ndarray,
    L: np.ndarray,
    P_xq: np.ndarray,
    L_q: np.ndarray,
    P_qq: np.ndarray,
) -> np.ndarray:
    """`compensated_direction` with the field's whole horizontal Hessian fitted, (..., 3) unit
    or NaN.

    With q = (x_n^2, x_e^2, x_n x_e) minus their means (HESSIAN_TERMS), the inputs are the
    centred moments P = avg(x x^T) (..., 3, 3), L = avg(sigma x) (..., 3), P_xq = avg(x q^T)
    (..., 3, 3: row a, column term j), L_q = avg(sigma q) (..., 3) and P_qq = avg(q q^T)
    (..., 3, 3). The readings are fitted by least squares,
    sigma_i ~ mean + g . x_i + h . q_i, which is exact for every field quadratic in the
    horizontal position (sigma = a + g . x + x_h^T H_hh x_h / 2: h = (H_nn / 2, H_ee / 2, H_ne)),
    whatever its curvatures and their axes; and m_d = blkdiag(P_hh, S_z) g / |.| as in
    `compensated_direction`. Solved by the Schur complement of P in the normal equations:
    g0 = P^-1 L, A = P^-1 P_xq, S_q = P_qq - P_xq^T A (what of q the positions x leave),
    h = S_q^+ (L_q - P_xq^T g0), g = g0 - A h. S_q^+ inverts S_q on its eigenvectors whose
    eigenvalue is above REL_CURVATURE_FLOOR times P_qq's largest, so a combination of the
    terms that is linear in x (robots on a circle: q_1 + q_2) is not fitted, the others are.
    Callers with fewer than MIN_HESSIAN_ROBOTS robots fit the one curvature
    (`compensated_direction`). Properties (tests/controllers/test_compensated_ascent.py): those
    of `compensated_direction`, and for every field quadratic in the horizontal position, the
    direction is blkdiag(P_hh, S_z) g exactly: its vertical part is the vertical slope alone.
    """
    P = np.asarray(P, dtype=float)
    L = np.asarray(L, dtype=float)
    P_xq = np.asarray(P_xq, dtype=float)
    L_q = np.asarray(L_q, dtype=float)
    P_qq = np.asarray(P_qq, dtype=float)
    P_inv = np.linalg.inv(P)
    g0 = (P_inv @ L[..., None])[..., 0]
    A = P_inv @ P_xq
    S_q = P_qq - np.swapaxes(P_xq, -1, -2) @ A
    S_q = 0.5 * (S_q + np.swapaxes(S_q, -1, -2))
    r = L_q - (np.swapaxes(P_xq, -1, -2) @ g0[..., None])[..., 0]
    ev, V = np.linalg.eigh(S_q)
    floor = REL_CURVATURE_FLOOR * np.linalg.eigvalsh(P_qq)[..., -1:]
    keep = ev > floor
    with np.errstate(invalid="ignore", divide="ignore"):
        inv_ev = np.where(keep, 1.0 / np.where(keep, ev, 1.0), 0.0)
    h = (V @ (inv_ev * (np.swapaxes(V, -1, -2) @ r[..., None])[..., 0])[..., None])[..., 0]
    g = g0 - (A @ h[..., None])[..., 0]
    return _weighted_direction(P, P_inv, g)


def compensated_ascent(x: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """The compensated m_d of one swarm from its centroid-relative positions x (N, 3) and
    readings (N,); (3,) unit or NaN: `hessian_direction` with MIN_HESSIAN_ROBOTS robots or
    more, `compensated_direction` (one curvature) with MIN_COMPENSATED_ROBOTS or more, and with
    fewer the paper's L_sigma / |L_sigma| (NaN where it is zero). The deployment must be
    non-degenerate."""
    x = np.asarray(x, dtype=float)
    s = np.asarray(sigma, dtype=float)
    n = len(x)
    s = s - s.mean()
    L = s @ x / n
    if n < MIN_COMPENSATED_ROBOTS:
        norm = math.sqrt(L @ L)
        return L / norm if norm > 0.0 else np.full(3, np.nan)
    if n >= MIN_HESSIAN_ROBOTS:
        q = np.stack([x[:, a] * x[:, b] for a, b in HESSIAN_TERMS], axis=1)
        q = q - q.mean(axis=0)
        return hessian_direction(x.T @ x / n, L, x.T @ q / n, s @ q / n, q.T @ q / n)
    r2 = x[:, 0] * x[:, 0] + x[:, 1] * x[:, 1]
    u = r2 - r2.mean()
    return compensated_direction(x.T @ x / n, L, u @ x / n, s @ u / n, u @ u / n)


def basis_from_direction(m: np.ndarray) -> np.ndarray:
    """B(m) = [m y_Bd z_Bd], the authors' completion of a unit m to a right-handed frame.

    With m = (vx, vy, vz): n = (1 - vx^2 / (1 + vz), -vx vy / (1 + vz), -vx), z_Bd = -n,
    y_Bd = z_Bd x m. For a unit m, n is a unit vector orthogonal to m, so B(m) is a rotation.
    1 + vz is evaluated as (vx^2 + vy^2) / (1 - vz) for vz < 0 (equal for a unit m, and accurate
    near -e_z). B is singular at m = -e_z: for vz < BASIS_SWITCH_VZ the authors' code uses
    n = (0, -1, 0), which is reproduced here as is (B is then a rotation only to within
    |(vx, vy)| <= 1.5e-4).
    (..., 3) -> (..., 3, 3); columns are the body axes.
    """
    m = np.asarray(m, dtype=float)
    if m.shape[-1:] != (3,):
        raise ValueError(f"basis_from_direction expects (..., 3), got {m.shape}")
    if m.ndim == 1:  # one direction: the same arithmetic on Python floats
        return np.array(_basis_rows(*m.tolist()))
    vx, vy, vz = m[..., 0], m[..., 1], m[..., 2]
    # z = -n and y = z x m written out: y = (-vx vy / a, vz + vx^2 / a, -vy), a = 1 + vz.
    # For vz < 0, a is taken as (vx^2 + vy^2) / (1 - vz), the same number for a unit m, without
    # the cancellation of 1 + vz near m = -e_z (which would leave B off SO(3) by eps / (1 + vz)).
    neg = vz < 0.0
    a = np.where(neg, (vx * vx + vy * vy) / np.where(neg, 1.0 - vz, 1.0), 1.0 + vz)
    switch = vz < BASIS_SWITCH_VZ
    any_switch = bool(switch.any())
    if any_switch:
        a = np.where(switch, 1.0, a)
    q = vx / a
    qx, qy = q * vx, q * vy
    cols = [vx, -qy, qx - 1.0, vy, vz + qx, qy, vz, -vy, vx]
    if any_switch:
        # n = (0, -1, 0): z_Bd = (0, 1, 0), y_Bd = z_Bd x m = (vz, 0, -vx)
        zero, one = np.zeros_like(vx), np.ones_like(vx)
        for i, v in zip((1, 2, 4, 5, 7, 8), (vz, zero, zero, one, -vx, zero), strict=True):
            cols[i] = np.where(switch, v, cols[i])
    return np.stack(cols, axis=-1).reshape(m.shape[:-1] + (3, 3))
