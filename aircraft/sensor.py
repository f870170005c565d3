"""The vehicle's field sensor: the reading it gives of the scalar field, as a sensor gives it.

A real gas, radiation or RF sensor reads the field with noise, and that noise is correlated in
time (a plume's edge, a detector's integration time, multipath fading). `FieldSensor` models it
and is what the vehicle's MAVLink endpoint samples for NAMED_VALUE_FLOAT "sigma"
(bridge/endpoint.py calls `read(t_s, pos_ned_m)`; a real sensor's driver with the same method
replaces it):

    reading_k = sigma(p_k) (1 + noise_rel e_rel,k) + noise_abs e_abs,k

with sigma(p_k) the exact field at the position of the k-th sample, and e_rel, e_abs two
independent unit-variance processes:

- white (tau_s = 0): e_k ~ N(0, 1), independent from sample to sample;
- first-order Gauss-Markov (tau_s > 0): e_k = a e_{k-1} + sqrt(1 - a^2) w_k, a = exp(-dt_k / tau_s),
  w_k ~ N(0, 1), started from N(0, 1) (its stationary law): E[e_k] = 0, Var e_k = 1 and
  E[e_k e_j] = exp(-|t_k - t_j| / tau_s) for every sample spacing (the exact discretisation of
  de = -e / tau dt + sqrt(2 / tau) dW, Gelb, "Applied Optimal Estimation", 1974, section 3.8;
  Brown and Hwang, "Introduction to Random Signals and Applied Kalman Filtering", 4th ed.,
  section 2.9).

So Var(reading_k | sigma) = (noise_rel sigma)^2 + noise_abs^2, whatever tau_s.

Reading rate: with rate_hz > 0 the sensor takes a new sample once in each period 1 / rate_hz of
the vehicle's clock (the first read in [k / rate_hz, (k + 1) / rate_hz)); every other read in that
period returns the sample it holds (the reading of where the vehicle was then). rate_hz = 0 takes a
sample at every read (the endpoint's NAMED_VALUE_FLOAT rate is then the reading rate).

Randomness comes only from the injected numpy Generator (DESIGN.md section 3): `sensor_rng(seed,
sysid)` is each vehicle's own stream, derived from the run's seed and the vehicle's system id
through numpy's SeedSequence, so that a run is reproducible and no two vehicles share noise.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

SENSOR_STREAM = 7000002
"""The SeedSequence spawn key's first word for the reading noise (the mesh's stream is
[seed, 7000001]: the reading noise is another stream of the same seed)."""
MAX_NOISE_REL = 10.0
"""A relative noise beyond ten times the reading is no sensor."""
MAX_NOISE_ABS = 1e6
MAX_TAU_S = 86_400.0
MAX_RATE_HZ = 1000.0


class SensorSpecError(ValueError):
    """A noise model or reading rate that no sensor has; the message names the value."""


@dataclass(frozen=True, slots=True)
class ReadingNoise:
    """The reading noise: relative (times |sigma|) and absolute standard deviations, and the
    correlation time tau_s of both (0: white). Checked when built (SensorSpecError)."""

    rel: float = 0.0
    abs: float = 0.0
    tau_s: float = 0.0

    def __post_init__(self) -> None:
        for name, hi in (("rel", MAX_NOISE_REL), ("abs", MAX_NOISE_ABS), ("tau_s", MAX_TAU_S)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= hi:
                raise SensorSpecError(f"reading noise {name} must be in [0, {hi:g}], got {v!r}")

    @property
    def off(self) -> bool:
        """True when the readings are exact."""
        return self.rel == 0.0 and self.abs == 0.0

    def correlation(self, dt_s: float) -> float:
        """a = exp(-dt / tau_s), the correlation of two samples dt_s apart (0 for white noise)."""
        if self.tau_s == 0.0:
            return 0.0
        return math.exp(-dt_s / self.tau_s)


def sensor_rng(seed: int, sysid: int) -> np.random.Generator:
    """The reading noise's own random stream of vehicle `sysid` in a run of seed `seed`."""
    return np.random.default_rng(
        np.random.SeedSequence(int(seed), spawn_key=(SENSOR_STREAM, sysid))
    )


class FieldSensor:
    """The field as the vehicle's sensor reads it (see the module docstring).

    field: sigma at local NED positions, (..., 3) -> (...). noise: ReadingNoise (None: exact).
    rate_hz: samples per second of the vehicle's clock (0: one at every read). rng: the noise's
    Generator (needed when the noise is on; `sensor_rng`).
    """

    def __init__(
        self,
        field: Callable[[np.ndarray], np.ndarray],
        noise: ReadingNoise | None = None,
        rate_hz: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> None:
        if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)):
            raise SensorSpecError(f"reading rate must be a number of Hz, got {rate_hz!r}")
        if not 0.0 <= rate_hz <= MAX_RATE_HZ:
            raise SensorSpecError(f"reading rate must be in [0, {MAX_RATE_HZ:g}] Hz, got {rate_hz}")
        self.field = field
        self.noise = noise or ReadingNoise()
        if not self.noise.off and rng is None:
            raise SensorSpecError("a noisy sensor needs its random Generator (sensor_rng)")
        self.rate_hz = float(rate_hz)
        self._rng = rng
        self._e = np.full(2, np.nan)  # (e_rel, e_abs) of the last sample
        self._t_last: float | None = None  # when the last sample was taken
        self._slot: int | None = None  # its period, floor(t rate_hz)
        self._held = math.nan
        self.samples = 0  # samples taken so far

    def read(self, t_s: float, pos_ned_m: np.ndarray) -> float:
        """The reading at vehicle time t_s, the vehicle at pos_ned_m (3,): a new sample when one
        is due (the rate), else the one held."""
        if self.rate_hz > 0.0:
            slot = math.floor(t_s * self.rate_hz)
            if slot == self._slot:
                return self._held
            self._slot = slot
        self._held = self._sample(t_s, pos_ned_m)
        return self._held

    def _sample(self, t_s: float, pos_ned_m: np.ndarray) -> float:
        sigma = float(np.asarray(self.field(np.asarray(pos_ned_m, dtype=float))))
        self.samples += 1
        if self.noise.off:
            self._t_last = t_s
            return sigma
        w = self._rng.standard_normal(2)
        if self._t_last is None:
            self._e = w  # the stationary law, N(0, 1)
        else:
            a = self.noise.correlation(max(0.0, t_s - self._t_last))
            self._e = a * self._e + math.sqrt(1.0 - a * a) * w
        self._t_last = t_s
        return sigma * (1.0 + self.noise.rel * float(self._e[0])) + self.noise.abs * float(
            self._e[1]
        )


__all__ = [
    "MAX_NOISE_ABS",
    "MAX_NOISE_REL",
    "MAX_RATE_HZ",
    "MAX_TAU_S",
    "FieldSensor",
    "ReadingNoise",
    "SensorSpecError",
    "sensor_rng",
]
