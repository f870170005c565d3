"""What a swarm run leaves behind: time series, telemetry logs, summary figures and numbers.

- `SeriesRecorder`: the time series of a run (positions, attitudes, alignment errors, lambda_min(P),
  distances, field readings, setpoints) written as one `.npz` file that numpy (and pandas, through
  numpy) loads: `np.load("series.npz")`.
- `TlogWriter`: a MAVLink telemetry log (the format of mavlogdump and of ground stations):
  each record is an 8-byte big-endian timestamp in microseconds since the epoch, then one message.
- `atomic_write`: every output file is written to a temporary file beside it, then renamed, so a
  file of a run is either complete or not there; a write error (disk full, permissions) is an
  `OutputError` naming the file.
- `plot_run`: 3D trajectories with the source and a slice of the field, delta_i(t) with delta_star,
  distance to the source, lambda_min(P)(t), as PNG.
"""

from __future__ import annotations

import contextlib
import os
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np

LOCKSTEP_EPOCH_US = 1_767_225_600_000_000
"""Timestamps of lockstep logs count from 2026-01-01T00:00:00Z, so that logs are reproducible."""


class OutputError(OSError):
    """An output file that could not be written; the message names the file and the reason."""


def atomic_write(path: Path, write: Callable[[object], None]) -> Path:
    """Write a file through `write(binary file)` into a temporary file beside `path`, then rename
    it over `path`: readers see the old file or the whole new one, never a part. OutputError
    (naming the file) on any OS error, with the temporary file removed and `path` untouched."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise OutputError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from None
    except BaseException:  # interrupted while writing: leave no temporary file behind
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return path


class TlogWriter:
    """Appends (timestamp, message bytes) records to a .tlog file.

    A write error (disk full) does not stop the run: the log keeps what was written before, stops
    taking records and keeps the error in `error` (a message naming the file) for the run to
    report.
    """

    def __init__(self, path: Path, epoch_us: int = LOCKSTEP_EPOCH_US) -> None:
        self.path = Path(path)
        self._f = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self.epoch_us = int(epoch_us)
        self.records = 0
        self.error: str | None = None

    def write(self, t_s: float, data: bytes) -> None:
        if self._f.closed:
            return
        try:
            self._f.write(struct.pack(">Q", self.epoch_us + int(round(t_s * 1e6))) + data)
        except OSError as exc:
            self._fail(exc)
            return
        self.records += 1

    def _fail(self, exc: OSError) -> None:
        self.error = f"cannot write {str(self.path)!r}: {exc.strerror or exc}"
        with contextlib.suppress(OSError):
            self._f.close()

    def close(self) -> None:
        if not self._f.closed:
            try:
                self._f.close()
            except OSError as exc:
                self._fail(exc)


SERIES_KEYS = {
    # name: shape after the leading time axis (N = aircraft)
    "t_s": (),
    "pos_ned_m": ("N", 3),
    "vel_ned_mps": ("N", 3),
    "R_ned_frd": ("N", 3, 3),
    "airspeed_mps": ("N",),
    "delta_rad": ("N",),
    "mu_rad": ("N",),
    "dist_source_m": ("N",),
    "sigma": ("N",),
    "rate_sp_frd_rps": ("N", 3),
    "thrust_sp": ("N",),
    "bank_cmd_rad": ("N",),
    "live": ("N",),
    "commanded": ("N",),
    "centroid_ned_m": (3,),
    "m_d_ned": (3,),
    "lambda_min_P_m2": (),
    "dist_centroid_m": (),
    "turn_side": (),  # the swarm's turn-round side (+1 right, -1 left, 0 none)
}


class SeriesRecorder:
    """Collects one row per logged instant; `arrays()` stacks them, `save(path)` writes .npz."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.rows: dict[str, list] = {k: [] for k in SERIES_KEYS}

    def append(self, **row) -> None:
        missing = set(SERIES_KEYS) - set(row)
        if missing:
            raise KeyError(f"series row lacks {sorted(missing)}")
        for k in SERIES_KEYS:
            self.rows[k].append(
                np.array(row[k], dtype=float if k not in ("live", "commanded") else bool)
            )

    def __len__(self) -> int:
        return len(self.rows["t_s"])

    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for k, shape in SERIES_KEYS.items():
            tail = tuple(self.n if d == "N" else d for d in shape)
            if self.rows[k]:
                out[k] = np.stack(self.rows[k])
            else:
                out[k] = np.zeros((0, *tail))
        return out

    def save(self, path: Path) -> Path:
        arrays = self.arrays()
        return atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def first_time_within(t_s: np.ndarray, dist_m: np.ndarray, radius_m: float) -> float | None:
    """The first time dist <= radius (NaN never counts), or None."""
    hit = np.flatnonzero(np.nan_to_num(dist_m, nan=np.inf) <= radius_m)
    return None if hit.size == 0 else float(t_s[hit[0]])


def delta_within_fraction(
    t_s: np.ndarray,
    delta_rad: np.ndarray,
    live: np.ndarray,
    delta_star_rad: float,
    t_reach_s: float | None,
) -> float | None:
    """Fraction of aircraft-time with delta_i <= delta_star, from each aircraft's first entry into
    [0, delta_star] up to t_reach_s (the end of the run if never reached), over live samples."""
    t_stop = t_s[-1] if t_reach_s is None else t_reach_s
    within = (delta_rad <= delta_star_rad) & live & np.isfinite(delta_rad)
    good = total = 0
    for i in range(delta_rad.shape[1]):
        entered = np.flatnonzero(within[:, i])
        if entered.size == 0:
            total += int(np.sum(live[:, i] & (t_s <= t_stop)))
            continue
        span = (np.arange(len(t_s)) >= entered[0]) & (t_s <= t_stop) & live[:, i]
        total += int(np.sum(span))
        good += int(np.sum(span & within[:, i]))
    return None if total == 0 else good / total


def plot_run(
    series: dict[str, np.ndarray],
    source_ned_m,
    field,
    delta_star_rad: float,
    reach_radius_m: float,
    path: Path,
    title: str = "",
) -> Path:
    """The run's figure: 3D trajectories (up = -down) with the source and a horizontal slice of the
    field at the source's height; delta_i(t) with delta_star; distance to the source; lambda_min."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = series["t_s"]
    pos = series["pos_ned_m"]
    src = np.asarray(source_ned_m, dtype=float)
    fig = plt.figure(figsize=(14, 8))
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    lo = np.nanmin(np.concatenate([pos.reshape(-1, 3), src[None]]), axis=0) - 200.0
    hi = np.nanmax(np.concatenate([pos.reshape(-1, 3), src[None]]), axis=0) + 200.0
    gn, ge = np.meshgrid(np.linspace(lo[0], hi[0], 60), np.linspace(lo[1], hi[1], 60))
    sig = field(np.stack([gn, ge, np.full_like(gn, src[2])], axis=-1))
    ax3.contourf(ge, gn, sig, zdir="z", offset=-src[2], levels=12, cmap="viridis", alpha=0.35)
    for i in range(pos.shape[1]):
        ax3.plot(pos[:, i, 1], pos[:, i, 0], -pos[:, i, 2], lw=0.8)
        ax3.scatter(pos[0, i, 1], pos[0, i, 0], -pos[0, i, 2], s=8, color="k")
    ax3.scatter(src[1], src[0], -src[2], marker="*", s=200, color="red", label="source")
    ax3.set_xlabel("east [m]")
    ax3.set_ylabel("north [m]")
    ax3.set_zlabel("up [m]")
    ax3.legend(loc="upper left")

    ax = fig.add_subplot(3, 2, 1)
    ax.plot(t, series["delta_rad"], lw=0.6)
    ax.axhline(delta_star_rad, color="k", ls="--", label="delta*")
    ax.set_ylabel("delta_i [rad]")
    ax.legend(loc="upper right")
    ax = fig.add_subplot(3, 2, 3)
    ax.plot(t, series["dist_source_m"], lw=0.5, alpha=0.6)
    ax.plot(t, series["dist_centroid_m"], color="k", lw=1.5, label="centroid")
    ax.axhline(reach_radius_m, color="r", ls="--", label="reach radius")
    ax.set_ylabel("distance to source [m]")
    ax.set_yscale("log")
    ax.legend(loc="upper right")
    ax = fig.add_subplot(3, 2, 5)
    ax.plot(t, series["lambda_min_P_m2"], color="k")
    ax.set_ylabel("lambda_min(P) [m^2]")
    ax.set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    try:
        return atomic_write(path, lambda f: fig.savefig(f, dpi=110, format="png"))
    finally:
        plt.close(fig)
