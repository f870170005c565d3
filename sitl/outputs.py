"""What a swarm run leaves behind: time series, telemetry logs, summary figures and numbers.

- `SeriesRecorder`: the time series of a run (positions, attitudes, alignment errors, lambda_min(P),
  distances, field readings, setpoints) written as one `.npz` file that numpy (and pandas, through
  numpy) loads: `np.load("series.npz")`.
- `TlogWriter`: a MAVLink telemetry log (the format of mavlogdump and of ground stations):
  each record is an 8-byte big-endian timestamp in microseconds since the epoch, then one message;
  the file holds whole records only, also after a full disk; `tlog_frames` reads the frames back.
- `atomic_write`: every output file is written to a temporary file beside it, then renamed, so a
  file of a run is either complete or not there; a write error (disk full, permissions) is an
  `OutputError` naming the file.
- `plot_run`: the run's figure set (sitl/figures.py draws it, from the series and the summary).
"""

from __future__ import annotations

import contextlib
import os
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np

LOCKSTEP_EPOCH_US = 1_767_225_600_000_000
"""Timestamps of lockstep logs count from 2026-01-01T00:00:00Z, so that logs are reproducible;
real-time logs count from the run's real start (the summary's `tlog_epoch_utc` says which)."""


def utc_text(epoch_us: int) -> str:
    """An epoch in microseconds since 1970 as ISO 8601 UTC, to the microsecond."""
    import datetime

    t = datetime.datetime.fromtimestamp(epoch_us / 1e6, tz=datetime.UTC)
    return t.isoformat().replace("+00:00", "Z")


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


_pack_us = struct.Struct(">Q").pack
"""A tlog record's timestamp: 8 bytes big-endian microseconds (struct.pack(">Q", us))."""


class TlogWriter:
    """Appends (timestamp, message bytes) records to a .tlog file: 8 bytes big-endian
    microseconds since 1970 (`epoch_us` plus the run's time), then one MAVLink frame, as MAVProxy
    writes them. The runners log both directions of each link in one tlog per aircraft: what the
    vehicle sent and what the bridge sent it (SET_ATTITUDE_TARGET, COMMAND_LONG, HEARTBEAT).

    Records are gathered in memory and written CHUNK_BYTES at a time, each write whole records
    only, so the file always ends at a record's end. A write error (disk full, a file size limit)
    does not stop the run: the file is cut back to the last whole record that reached it, the log
    stops taking records and keeps the error in `error` (a message naming the file) for the run
    to report; `records` counts the records in the file.
    """

    CHUNK_BYTES = 32768

    def __init__(self, path: Path, epoch_us: int = LOCKSTEP_EPOCH_US) -> None:
        self.path = Path(path)
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self.epoch_us = int(epoch_us)
        self.records = 0
        self.error: str | None = None
        self._buf = bytearray()
        self._ends: list[int] = []  # the end of each record held in _buf
        self._size = 0  # bytes in the file, whole records all

    def write(self, t_s: float, data: bytes) -> None:
        """Append one record: the frame `data` (any bytes-like) at run time t_s."""
        if self._fd is None:
            return
        buf = self._buf
        buf += _pack_us(self.epoch_us + int(round(t_s * 1e6)))
        buf += data
        self._ends.append(len(buf))
        if len(buf) >= self.CHUNK_BYTES:
            self._flush()

    def _flush(self) -> None:
        """Write the records held; on an error keep the whole ones that reached the file."""
        buf, done = self._buf, 0
        try:
            with memoryview(buf) as view:
                while done < len(buf):
                    done += os.write(self._fd, view[done:])
        except OSError as exc:
            whole = [e for e in self._ends if e <= done]
            keep = whole[-1] if whole else 0
            self.records += len(whole)
            self._size += keep
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, self._size)
            self._fail(exc)
            return
        self.records += len(self._ends)
        self._size += len(buf)
        buf.clear()
        self._ends.clear()

    def _fail(self, exc: OSError) -> None:
        self.error = f"cannot write {str(self.path)!r}: {exc.strerror or exc}"
        self._buf = bytearray()
        self._ends = []
        fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)

    def __del__(self) -> None:  # a runner stopped before close(): still a file of whole records
        with contextlib.suppress(Exception):
            self.close()

    def close(self) -> None:
        if self._fd is None:
            return
        if self._buf:
            self._flush()
        if self._fd is not None:
            fd, self._fd = self._fd, None
            try:
                os.close(fd)
            except OSError as exc:
                self._fail(exc)


def tlog_frames(path: Path) -> list[bytes]:
    """The MAVLink frames of a tlog, in order (each record: the 8-byte timestamp, then one frame
    of MAVLink 2, signed or not, or of MAVLink 1). Raises ValueError naming the file and the byte
    where a record holds no frame."""
    data = Path(path).read_bytes()
    out, i = [], 0
    while i + 8 < len(data):
        j = i + 8
        if data[j] == 0xFD:  # MAVLink 2: 10-byte header, payload, CRC, optional signature
            end = j + 12 + data[j + 1] + (13 if data[j + 2] & 0x01 else 0)
        elif data[j] == 0xFE:  # MAVLink 1
            end = j + 8 + data[j + 1]
        else:
            raise ValueError(f"{Path(path).name}: no MAVLink frame at byte {j}")
        out.append(data[j:end])
        i = end
    return out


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
    # the smallest 3D distance between two live aircraft (NaN with fewer than two): closest_pairs
    "closest_distance_m": (),
}
CONSENSUS_SERIES_KEYS = {
    # estimator "consensus" only (a central run's series keeps exactly SERIES_KEYS)
    "m_d_estimate_ned": ("N", 3),  # each aircraft's own m_d_i (NaN where it holds its course)
    "hold_each": ("N",),  # the aircraft holds its course (no usable estimate of its own)
    "m_d_spread_rad": (),  # the largest angle between two aircraft's m_d_i
    "graph_connected": (),  # the communication graph among the estimate's aircraft is connected
    "n_components": (),  # its components
}
NODE_SERIES_KEYS = {
    # bridges "per-aircraft" only (sitl/lockstep_nodes.py): per node, how many nodes' messages of
    # its last exchange arrived, and how many aircraft its estimate reaches (itself, those it
    # heard, and theirs; controllers.estimators.NodeEstimator); 0 where its bridge does not run
    "neighbours": ("N",),
    "reach": ("N",),
}
FLOWN_SERIES_KEYS = {
    # the coordinator's runs (not the ideal unicycles'): each aircraft's flown m_d, after the
    # rate bound and the height floor (NaN where not commanded)
    "m_d_flown_ned": ("N", 3),
}
BOOL_SERIES = ("live", "commanded", "hold_each", "graph_connected")


class SeriesRecorder:
    """Collects one row per logged instant; `arrays()` stacks them, `save(path)` writes .npz."""

    def __init__(self, n: int, extra: dict | None = None) -> None:
        """`extra`: more keys (name: shape, as SERIES_KEYS) every row carries."""
        self.n = n
        self.keys = {**SERIES_KEYS, **(extra or {})}
        self.rows: dict[str, list] = {k: [] for k in self.keys}

    def append(self, **row) -> None:
        missing = set(self.keys) - set(row)
        if missing:
            raise KeyError(f"series row lacks {sorted(missing)}")
        for k in self.keys:
            self.rows[k].append(np.array(row[k], dtype=bool if k in BOOL_SERIES else float))

    def __len__(self) -> int:
        return len(self.rows["t_s"])

    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for k, shape in self.keys.items():
            tail = tuple(self.n if d == "N" else d for d in shape)
            if self.rows[k]:
                out[k] = np.stack(self.rows[k])
            else:
                out[k] = np.zeros((0, *tail))
        return out

    def save(self, path: Path) -> Path:
        arrays = self.arrays()
        return atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


PAIR_CHUNK_ROWS = 1024
"""closest_pairs takes the pairwise distances of this many rows at a time (at 40 aircraft,
780 pairs: 19 MB of differences per chunk)."""


def closest_pairs(
    pos_ned_m: np.ndarray, live: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The closest pair of live aircraft at every row: positions (T, N, 3) (or one row, (N, 3))
    and which aircraft are live (T, N) (None: every aircraft with finite positions) ->
    (distance_m (T,), i (T,), j (T,)), the 3D distance between aircraft i < j (0-based) that are
    closest; NaN and -1, -1 in a row with fewer than two live aircraft (one row in: a float and
    two ints out). Vectorised over the rows
    and the N (N - 1) / 2 pairs (PAIR_CHUNK_ROWS rows at a time)."""
    pos = np.asarray(pos_ned_m, dtype=float)
    one = pos.ndim == 2
    if one:
        pos = pos[None]
    if pos.ndim != 3 or pos.shape[-1] != 3:
        raise ValueError(f"closest_pairs needs positions (T, N, 3), got {np.shape(pos_ned_m)}")
    rows, n = pos.shape[:2]
    ok = np.all(np.isfinite(pos), axis=-1)
    if live is not None:
        ok &= np.asarray(live, bool).reshape(rows, n)
    ii, jj = np.triu_indices(n, k=1)
    dist = np.full(rows, np.nan)
    first = np.full(rows, -1, dtype=int)
    second = np.full(rows, -1, dtype=int)
    if ii.size:
        for a in range(0, rows, PAIR_CHUNK_ROWS):
            b = min(rows, a + PAIR_CHUNK_ROWS)
            diff = pos[a:b, ii] - pos[a:b, jj]
            d2 = np.einsum("tpk,tpk->tp", diff, diff)
            d2 = np.where(ok[a:b, ii] & ok[a:b, jj], d2, np.inf)
            k = np.argmin(d2, axis=1)
            best = d2[np.arange(b - a), k]
            has = np.isfinite(best)
            dist[a:b] = np.where(has, np.sqrt(np.where(has, best, 0.0)), np.nan)
            first[a:b] = np.where(has, ii[k], -1)
            second[a:b] = np.where(has, jj[k], -1)
    if one:
        return float(dist[0]), int(first[0]), int(second[0])
    return dist, first, second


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


PLOT_FORMATS = ("png", "pdf", "svg")


def plot_run(
    series: dict[str, np.ndarray],
    summary: dict,
    path: Path,
    baseline: dict[str, np.ndarray] | None = None,
    run_name: str = "",
) -> Path:
    """Write the run's figure set (sitl.figures: the swarm sheet and the fixed-wing sheet) to
    `path`, in the format its suffix names (PLOT_FORMATS), atomically."""
    from sitl import figures

    return figures.plot_run(series, summary, path, baseline=baseline, run_name=run_name)
