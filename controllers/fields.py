"""Scalar fields sigma(p) to seek: models evaluated at positions, vectorised over leading axes.

A field is any callable `(..., 3) positions in metres -> (...) readings`. The vehicle side
reads it at the aircraft's position (NAMED_VALUE_FLOAT "sigma"); the coordinator may evaluate it
at reported positions (a virtual field). Positions are in whatever frame the field was defined
in (local NED for the aircraft, the paper's own frame for `sitl.paper`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class FieldSpecError(ValueError):
    """A field specification string that cannot be understood; the message names the part."""


@dataclass(frozen=True, slots=True)
class GaussianField:
    """sigma(p) = amplitude * exp(-sum_k (p_k - c_k)^2 / (2 scale_k^2)), an axis-aligned Gaussian.

    The paper's "sim_ss" field, (x-50)^2/800 + (y-20)^2/800 + (z-40)^2/1800, is
    `GaussianField(center_m=(50, 20, 40), scale_m=(20, 20, 30))`.
    """

    center_m: tuple[float, float, float]
    scale_m: tuple[float, float, float]
    amplitude: float = 1.0

    def __post_init__(self) -> None:
        c = tuple(float(v) for v in self.center_m)
        s = tuple(float(v) for v in self.scale_m)
        if len(c) != 3 or len(s) != 3:
            raise FieldSpecError("a Gaussian field needs a 3D centre and three scales")
        if not all(np.isfinite(c)):
            raise FieldSpecError(f"field centre must be finite, got {c}")
        if not all(np.isfinite(v) and v > 0 for v in s):
            raise FieldSpecError(f"field scales must be positive and finite, got {s}")
        if not (np.isfinite(self.amplitude) and self.amplitude > 0):
            raise FieldSpecError(f"field amplitude must be positive, got {self.amplitude}")
        object.__setattr__(self, "center_m", c)
        object.__setattr__(self, "scale_m", s)

    def __call__(self, pos_m: np.ndarray) -> np.ndarray:
        d = (np.asarray(pos_m, dtype=float) - np.asarray(self.center_m)) / np.asarray(self.scale_m)
        return self.amplitude * np.exp(-0.5 * np.sum(d * d, axis=-1))

    def gradient(self, pos_m: np.ndarray) -> np.ndarray:
        """Analytic gradient, (..., 3) -> (..., 3): the true ascent direction, for checks."""
        p = np.asarray(pos_m, dtype=float)
        s2 = np.asarray(self.scale_m) ** 2
        return -self(p)[..., None] * (p - np.asarray(self.center_m)) / s2

    def spec(self) -> str:
        """The specification string that `parse_field_spec` turns back into this field."""
        c = ",".join(_exact(v) for v in self.center_m)
        s = ",".join(_exact(v) for v in self.scale_m)
        return f"gaussian:{c}:{s}:{_exact(self.amplitude)}"


def _exact(v: float) -> str:
    """A number as short as it reads ('2500', '1.5') when that is exact, else its repr."""
    short = f"{v:g}"
    return short if float(short) == float(v) else repr(float(v))


def parse_field_spec(spec: str) -> GaussianField:
    """Parse `gaussian:N,E,D[:SN,SE,SD[:A]]` (metres, local NED; default scales 500 m, A = 1).

    A single scale applies to all three axes (`gaussian:3000,0,-300:800`).
    """
    parts = spec.strip().split(":")
    if not parts or parts[0].lower() != "gaussian":
        raise FieldSpecError(
            f"unknown field kind {parts[0]!r} in {spec!r}: expected 'gaussian:N,E,D[:S[,S,S][:A]]'"
        )
    if len(parts) < 2 or len(parts) > 4:
        raise FieldSpecError(f"field spec {spec!r}: expected 'gaussian:N,E,D[:S[,S,S][:A]]'")

    def floats(text: str, what: str) -> list[float]:
        try:
            vals = [float(v) for v in text.split(",")]
        except ValueError:
            raise FieldSpecError(f"field spec {spec!r}: {what} {text!r} is not numbers") from None
        if not all(np.isfinite(vals)):
            raise FieldSpecError(f"field spec {spec!r}: {what} {text!r} must be finite")
        return vals

    center = floats(parts[1], "centre")
    if len(center) != 3:
        raise FieldSpecError(f"field spec {spec!r}: centre needs 3 values, got {len(center)}")
    scale = [500.0, 500.0, 500.0]
    if len(parts) >= 3:
        scale = floats(parts[2], "scale")
        if len(scale) == 1:
            scale = scale * 3
        if len(scale) != 3:
            raise FieldSpecError(f"field spec {spec!r}: scale needs 1 or 3 values")
    amplitude = 1.0
    if len(parts) == 4:
        (amplitude,) = floats(parts[3], "amplitude")
    return GaussianField(tuple(center), tuple(scale), amplitude)
