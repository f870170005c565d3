"""Batched 3-vector helpers for the fixed-wing conversion: rows of (..., 3) vectors and (..., 3, 3)
matrices, no loop over rows.

They call ufuncs and their reductions directly: np.sum, np.max, np.stack and np.linalg.norm wrap
the same operations in Python bookkeeping that costs more than the maths for the few rows of a
swarm. The results are the same bits. `cross` takes 2-D (M, 3) arrays; every other helper takes
any leading batch shape.
"""

from __future__ import annotations

import math

import numpy as np

_add_reduce = np.add.reduce
_max_reduce = np.maximum.reduce
_and_reduce = np.logical_and.reduce


def as_vectors(name: str, a: np.ndarray) -> np.ndarray:
    """`a` as a float array of shape (..., 3); ValueError naming `name` otherwise."""
    a = np.asarray(a, dtype=float)
    if a.shape[-1:] != (3,):
        raise ValueError(f"{name} must have shape (..., 3), got {a.shape}")
    return a


def as_matrices(name: str, a: np.ndarray, lead: tuple[int, ...]) -> np.ndarray:
    """`a` as a float array of shape lead + (3, 3); ValueError naming `name` otherwise."""
    a = np.asarray(a, dtype=float)
    if a.shape != lead + (3, 3):
        raise ValueError(f"{name} must have shape {lead + (3, 3)}, got {a.shape}")
    return a


def all_finite(*arrays: np.ndarray) -> bool:
    """True when the sum of every element of the float arrays is finite, which says that every
    element is (inf and NaN propagate). False also when a sum of finite elements overflows: a
    fast check, for a caller whose element-wise way then decides."""
    return math.isfinite(sum(sum(a.ravel().tolist()) for a in arrays))


def is_f64(x, shape: tuple[int, ...]) -> bool:
    """True for a float64 ndarray (not a subclass) of exactly `shape`."""
    return type(x) is np.ndarray and x.shape == shape and x.dtype == np.float64


def nan_to_num(x: np.ndarray, nan: float) -> np.ndarray:
    """np.nan_to_num(x, nan=nan) of a float array, without its copy and its four passes when
    every element is finite (`all_finite` says so): x itself then, which the callers only read.
    """
    if all_finite(x):
        return x
    return np.nan_to_num(x, nan=nan)


def per_row(a, lead: tuple[int, ...]) -> np.ndarray:
    """`a` (a scalar, or an array that broadcasts to `lead`) as float rows (M,):
    np.broadcast_to(a, lead).reshape(-1), without the broadcast when a has that shape already."""
    a = np.asarray(a, dtype=float)
    if a.shape != lead:
        a = np.broadcast_to(a, lead)
    return a.reshape(-1)


def clip(a, lo, hi):
    """np.clip(a, lo, hi) (max then min, NaN kept) without its Python dispatch. Not the same
    bits at a zero bound: a -0.0 clipped at a bound of +0.0 comes out +0.0 here and -0.0 from
    np.clip (the ndarray method `a.clip(lo, hi)` is np.clip's own, for where bits matter)."""
    return np.minimum(np.maximum(a, lo), hi)


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product over the last axis: (..., 3), (..., 3) -> (...)."""
    return _add_reduce(a * b, axis=-1)


def norm2(a: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis: np.linalg.norm(a, axis=-1), the same sum of squares.

    It overflows to inf for entries beyond about 1e154; `norm` does not."""
    return np.sqrt(_add_reduce(a * a, axis=-1))


def norm(a: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis without overflow for huge finite entries (the rows are
    scaled by their largest magnitude first)."""
    s = _max_reduce(np.abs(a), axis=-1)
    s_safe = np.where(s > 0.0, s, 1.0)
    return s * norm2(a / s_safe[..., None])


def finite_rows(a: np.ndarray, tail: int) -> np.ndarray:
    """True per row where every entry of the last `tail` axes (1: vectors, 2: matrices) is
    finite."""
    f = np.isfinite(a)
    if tail == 2:
        f = f.reshape(f.shape[:-2] + (-1,))
    return _and_reduce(f, axis=-1)


_I120, _I201 = np.array([1, 2, 0]), np.array([2, 0, 1])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for (M, 3) arrays: (a1 b2 - a2 b1, a2 b0 - a0 b2, a0 b1 - a1 b0), without np.cross's
    axis bookkeeping (the permuted columns by `take`, half the cost of fancy indexing)."""
    return a.take(_I120, axis=1) * b.take(_I201, axis=1) - a.take(_I201, axis=1) * b.take(
        _I120, axis=1
    )


def rotate_toward(a: np.ndarray, b: np.ndarray, max_angle_rad) -> np.ndarray:
    """Unit vectors a turned toward unit vectors b by at most max_angle_rad on the sphere,
    (..., 3), (..., 3), (...) or a number -> (..., 3): b itself where the angle between them is
    at most max_angle_rad, else a rotated by exactly max_angle_rad in the plane of a and b,
    cos(max) a + sin(max) c with c the unit part of b orthogonal to a. For b opposite a (no such
    plane) c is horizontal, e_down x a normalised (north for a vertical a), so that the turn is
    the same each time."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    lim = np.asarray(max_angle_rad, dtype=float)
    cos_ab = dot(a, b).clip(-1.0, 1.0)
    perp = b - cos_ab[..., None] * a
    s = norm2(perp)
    angle = np.arctan2(s, cos_ab)
    side = np.stack([-a[..., 1], a[..., 0], np.zeros_like(a[..., 0])], axis=-1)  # e_down x a
    s_side = norm2(side)
    side = np.where((s_side > 1e-9)[..., None], side / np.where(s_side > 0, s_side, 1.0)[..., None],
                    np.array([1.0, 0.0, 0.0]))  # fmt: skip
    c = np.where((s > 1e-12)[..., None], perp / np.where(s > 0, s, 1.0)[..., None], side)
    turned = np.cos(lim)[..., None] * a + np.sin(lim)[..., None] * c
    return np.where((angle > lim)[..., None], turned, b)


def unit(a: np.ndarray, n: np.ndarray) -> np.ndarray:
    """a / n row-wise for the rows' norms n (..., 3), (...) -> (..., 3); a row with n <= 0 is
    returned as it is (divided by 1)."""
    return a / np.where(n > 0.0, n, 1.0)[..., None]


def wrap(a: np.ndarray) -> np.ndarray:
    """Angle wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def frame(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The matrix with columns x, y, z: (..., 3) x3 -> (..., 3, 3)."""
    shape = x.shape
    if not shape == y.shape == z.shape:
        shape = np.broadcast_shapes(shape, y.shape, z.shape)
    out = np.empty(shape + (3,))
    out[..., 0] = x
    out[..., 1] = y
    out[..., 2] = z
    return out


def rot_x(a: np.ndarray) -> np.ndarray:
    """The rotation by angle a (rad) about the x axis, (...) -> (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0] = 1.0
    out[..., 1, 1] = c
    out[..., 1, 2] = -s
    out[..., 2, 1] = s
    out[..., 2, 2] = c
    return out


def rot_y(a: np.ndarray) -> np.ndarray:
    """The rotation by angle a (rad) about the y axis, (...) -> (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0] = c
    out[..., 0, 2] = s
    out[..., 1, 1] = 1.0
    out[..., 2, 0] = -s
    out[..., 2, 2] = c
    return out
