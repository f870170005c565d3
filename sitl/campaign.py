"""`python -m sitl.campaign CAMPAIGN.toml`: many seeded lockstep swarm runs on Dask.

A campaign file holds

- `[base]`: scenario keys (as in a scenario file, sitl/scenario.py) shared by every run;
- `[sweep]`: scenario keys, each with a list of values; the campaign is their product;
- `repeat = K` (default 1): each point of the product is flown K times, repeat r of a point whose
  seed is s with seed s * K + r (so K = 1 flies the point's own seed, and no two points share a
  seed when seed is swept);
- `baseline = true|false` (default true): also fly the ideal unicycles of each run, for
  t_reach_unicycle_s.

Every run is built as a `SwarmScenario` before anything runs, so an unknown key, an empty list or
a wrong value is refused with the key named. Each run is one `sitl.swarm.run` (lockstep) in a Dask
task: by default on a LocalCluster of `--workers` processes of one thread each, or with
`--scheduler tcp://HOST:PORT` on an existing cluster (`dask scheduler`, `dask worker`). A task that
raises, or whose worker dies, is submitted once more (a worker's death fails its task at once on
the LocalCluster, whose `distributed.scheduler.allowed-failures` is 0; an existing cluster's
scheduler first reschedules it as its own setting says, 3 by default); a second failure is
recorded as failed with its error. The campaign always finishes and says how many failed.

Outputs in `--out DIR`: runs.csv (one row per run, appended as a whole line as each run finishes,
or rewritten whole through a temporary file when a row brings a new column, so it is always a
valid table), runs.parquet when pyarrow is importable,
campaign.json (the campaign, its hash, counts, wall time, the project's version and commit and
the libraries'), stats.csv (per swept value, each headline figure's n, mean, standard deviation
and 95 % bootstrap interval of the mean) and campaign.png (those intervals drawn); runs.csv is
rewritten in the runs' index order when the campaign ends; each run's own folder
(runs/<run_id>/) only with --keep-runs. A run is identified by the hash of its full scenario and
of whether the baseline is flown (`run_id`); --resume skips the runs already in runs.csv.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import errno
import hashlib
import io
import itertools
import json
import logging
import math
import os
import shutil
import signal
import sys
import tempfile
import textwrap
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sitl.outputs import OutputError, atomic_write
from sitl.scenario import (
    ScenarioError,
    SwarmScenario,
    field_names,
    keys_help,
    read_toml,
    scenario_from_mapping,
)
from sitl.summary import jsonable
from sitl.wiring import Interrupted, RunError

__all__ = [
    "Campaign",
    "CampaignError",
    "RunSpec",
    "load_campaign",
    "load_campaign_runs",
    "plan",
    "run_campaign",
    "main",
]

TOP_KEYS = ("base", "sweep", "repeat", "baseline")
MAX_RUNS = 100_000
MAX_REPEAT = 10_000
COUNTED = ("crashed", "lost", "degenerate", "write_errors")
"""Summary lists that go into runs.csv as their length (`<key>_count`)."""
LISTED = ("closest_pair",)
"""Short summary lists that go into runs.csv whole, as JSON (the closest pair's two system
ids: "[3, 7]")."""
FIRST_COLUMNS = ("run_id", "index", "repeat", "status", "error", "attempts")
ATTEMPTS = 2
"""A run that fails (raises, or its worker dies) is tried once more, then recorded as failed."""
SWEEP_PREFIX = "sweep_"
TEXT_COLUMNS = ("error", "stopped_by", "incomplete_reason")
"""Summary values that are text or empty; every other empty column is a number yet unknown."""


class CampaignError(ValueError):
    """A campaign file that cannot be run; the message names the file and the key."""


class RunFailedError(RuntimeError):
    """A run that did not fly to its end (the summary's incomplete_reason)."""


class SchedulerLostError(RuntimeError):
    """The Dask scheduler went away mid-campaign: the rows written stay, --resume goes on."""


class RunInterruptedError(RuntimeError):
    """A run stopped by a signal on its worker: not a result, it is run again on --resume."""


# ------------------------------------------------------------------------------ campaign file


@dataclass(frozen=True)
class Campaign:
    base: dict
    sweep: dict  # key -> list of values, in the file's order
    repeat: int = 1
    baseline: bool = True

    def to_dict(self) -> dict:
        return dict(base=self.base, sweep=self.sweep, repeat=self.repeat, baseline=self.baseline)

    def hash(self) -> str:
        return _digest(self.to_dict())


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: its place, the swept values of its point, and its scenario."""

    index: int
    repeat: int
    point: dict
    scenario: SwarmScenario
    run_id: str


def _digest(value) -> str:
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=list)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def run_id(sc: SwarmScenario, baseline: bool) -> str:
    """A run's identity: the hash of its full scenario (`to_dict`) and of whether its baseline
    is flown."""
    return _digest(dict(scenario=_fields(sc), baseline=bool(baseline)))[:16]


_PLAIN = (type(None), bool, int, float, str)
_FIELDS: dict[type, tuple[str, ...]] = {}


def _fields(sc: SwarmScenario) -> dict:
    """`sc.to_dict()`, the same JSON, without its deep copy when every field is a plain value or
    a tuple of them (dataclasses.asdict keeps those as they are): a tenth of the cost."""
    names = _FIELDS.get(type(sc))
    if names is None:
        names = _FIELDS[type(sc)] = tuple(f.name for f in dataclasses.fields(sc))
    d = {k: getattr(sc, k) for k in names}
    for v in d.values():
        if not (isinstance(v, _PLAIN) or isinstance(v, tuple) and _plain_tuple(v)):
            return sc.to_dict()
    return d


def _plain_tuple(t: tuple) -> bool:
    return all(isinstance(x, _PLAIN) or isinstance(x, tuple) and _plain_tuple(x) for x in t)


def load_campaign(path: str | Path) -> Campaign:
    """A campaign from a TOML file, checked; CampaignError naming the file and key otherwise."""
    return load_campaign_runs(path)[0]


def load_campaign_runs(path: str | Path) -> tuple[Campaign, list[RunSpec]]:
    """A campaign from a TOML file and its runs (`plan`), built once; CampaignError naming the
    file and key otherwise."""
    p = Path(path)
    values = read_toml(p, "campaign file", CampaignError)
    try:
        camp = campaign_from_mapping(values)
        return camp, plan(camp)
    except CampaignError as exc:
        raise CampaignError(f"campaign file {str(p)!r}: {exc}") from None


def campaign_from_mapping(values: dict) -> Campaign:
    """A campaign from the file's tables; CampaignError naming the key. The runs are checked by
    `plan`."""
    unknown = sorted(set(values) - set(TOP_KEYS))
    if unknown:
        keys = ", ".join(map(repr, unknown))
        hint = (
            " (scenario keys go in [base] or [sweep])"
            if any(k in field_names() for k in unknown)
            else ""
        )
        raise CampaignError(
            f"unknown key(s) {keys}{hint}; a campaign file has {', '.join(TOP_KEYS)}"
        )
    base = values.get("base", {})
    sweep = values.get("sweep", {})
    for name, table in (("base", base), ("sweep", sweep)):
        if not isinstance(table, dict):
            raise CampaignError(f"key {name!r} must be a table ([{name}]), got {table!r}")
    repeat = values.get("repeat", 1)
    if isinstance(repeat, bool) or not isinstance(repeat, int) or not 1 <= repeat <= MAX_REPEAT:
        raise CampaignError(f"key 'repeat' must be an integer in [1, {MAX_REPEAT}], got {repeat!r}")
    baseline = values.get("baseline", True)
    if not isinstance(baseline, bool):
        raise CampaignError(f"key 'baseline' must be true or false, got {baseline!r}")
    known = set(field_names())
    for name, table in (("base", base), ("sweep", sweep)):
        bad = sorted(set(table) - known)
        if bad:
            raise CampaignError(
                f"[{name}]: unknown scenario key(s) {', '.join(map(repr, bad))}; known keys: "
                f"{', '.join(sorted(known))}"
            )
    for key, vals in sweep.items():
        if not isinstance(vals, list):
            raise CampaignError(f"[sweep] key {key!r} needs a list of values, got {vals!r}")
        if not vals:
            raise CampaignError(f"[sweep] key {key!r} has an empty list: give at least one value")
    # the size from the lengths alone, before anything is built or compared
    _check_size(math.prod(len(v) for v in sweep.values()) * repeat)
    for key, vals in sweep.items():
        seen = set()
        for v in vals:
            k = _frozen(v)
            if k in seen:
                raise CampaignError(f"[sweep] key {key!r} lists the value {v!r} twice")
            seen.add(k)
    both = sorted(set(base) & set(sweep))
    if both:
        raise CampaignError(
            f"key(s) {', '.join(map(repr, both))} in both [base] and [sweep]: give each once"
        )
    for name, table in (("base", base), ("sweep", sweep)):
        if "realtime" in table and table["realtime"] is not False:
            raise CampaignError(
                f"[{name}] key 'realtime': a campaign flies lockstep runs (deterministic), not "
                "real-time ones"
            )
    return Campaign(base=dict(base), sweep=dict(sweep), repeat=repeat, baseline=baseline)


def _check_size(total: int) -> None:
    if total > MAX_RUNS:
        raise CampaignError(
            f"[sweep] and 'repeat' make {total} runs; at most {MAX_RUNS} in one campaign"
        )


def _frozen(v):
    """A TOML value as a hashable one that is equal where the values are equal (1 and 1.0 alike,
    as `==` has them): lists as tuples, tables as sorted items."""
    if isinstance(v, list):
        return ("list", tuple(_frozen(x) for x in v))
    if isinstance(v, dict):
        return ("table", tuple(sorted((k, _frozen(x)) for k, x in v.items())))  # keys differ
    return v


def plan(camp: Campaign) -> list[RunSpec]:
    """Every run of the campaign, each built (and so checked) as a SwarmScenario; CampaignError
    naming the key of the first that cannot be built."""
    _check_size(math.prod(len(v) for v in camp.sweep.values()) * camp.repeat)
    try:
        base = scenario_from_mapping(camp.base)
    except ScenarioError as exc:
        raise CampaignError(f"[base]: {exc}") from None
    keys = list(camp.sweep)
    runs: list[RunSpec] = []
    seen: dict[str, int] = {}
    for combo in itertools.product(*(camp.sweep[k] for k in keys)):
        point = dict(zip(keys, combo, strict=True))
        try:
            sc = scenario_from_mapping(point, base)
        except ScenarioError as exc:
            raise _point_error(camp, base, point, exc) from None
        for r in range(camp.repeat):
            s = sc if camp.repeat == 1 else dataclasses.replace(sc, seed=sc.seed * camp.repeat + r)
            rid = run_id(s, camp.baseline)
            if rid in seen:
                raise CampaignError(
                    f"runs {seen[rid] + 1} and {len(runs) + 1} are the same scenario: "
                    "check [sweep] for values that mean the same"
                )
            seen[rid] = len(runs)
            runs.append(RunSpec(len(runs), r, point, s, rid))
    _check_before_flight(runs)
    return runs


def _point_error(camp: Campaign, base: SwarmScenario, point: dict, exc: ScenarioError):
    """The error of a point that cannot be built: naming the key and the value when one of its
    values cannot be built alone, else the point."""
    for key, v in point.items():
        try:
            scenario_from_mapping({key: v}, base)
        except ScenarioError as alone:
            i = next(i for i, x in enumerate(camp.sweep[key]) if x is v)
            return CampaignError(f"[sweep] key {key!r}, value {i + 1} ({v!r}): {alone}")
    where = ", ".join(f"{k} = {v!r}" for k, v in point.items())
    return CampaignError(f"[sweep] point ({where}): {exc}")


def _check_before_flight(runs: list[RunSpec]) -> None:
    """What sitl.swarm.run would refuse before flying that can be known here: an airframe that
    is not in the catalogue or cannot trim at the airspeed, a signing key that cannot be read.
    (Whether a run fits in memory is its worker's to say.)"""
    from controllers.airframes import load_airframe
    from controllers.errors import FdmError

    checked = set()
    for spec in runs:
        sc = spec.scenario
        what = (sc.model, sc.airframe, sc.airspeed_mps, sc.signing_key_file)
        if what in checked:
            continue
        checked.add(what)
        try:
            if sc.model == "jsbsim":
                try:
                    load_airframe(sc.airframe).check_trim_airspeed(sc.airspeed_mps)
                except (FdmError, ValueError) as exc:
                    raise ScenarioError(
                        f"scenario key 'airspeed_mps' or 'airframe': {exc}"
                    ) from None
            sc.signing_key()
        except ScenarioError as exc:
            raise CampaignError(f"run {spec.index + 1} ({_where(spec)}): {exc}") from None


def _where(spec: RunSpec) -> str:
    parts = [f"{k} = {v!r}" for k, v in spec.point.items()]
    return ", ".join(parts + [f"seed = {spec.scenario.seed}"])


# ------------------------------------------------------------------------------------ one run


def fly(
    sc: SwarmScenario, baseline: bool, keep_dir: str | None, tmp_name: str | None = None
) -> dict:
    """The Dask task: one lockstep run, its summary returned. Its outputs go to `keep_dir`
    (with the figure) or to a temporary directory that is removed, in the worker's temporary
    folder, under `tmp_name` (the campaign's own folder there, which the campaign removes at its
    end, whatever stopped it, on its own host; a task removes it when it leaves it empty).
    Raises RunFailedError for a flight that did not reach its end, RunInterruptedError for one
    stopped by a signal."""
    from sitl.swarm import RunConfig, run

    if keep_dir is not None:
        out = Path(keep_dir)
        out.mkdir(parents=True, exist_ok=True)
        cfg = RunConfig(sc, out, quiet=True, plot=True, baseline=baseline, overwrite=True)
        summary = run(cfg)
    else:
        root = Path(tempfile.gettempdir()) / tmp_name if tmp_name else None
        tmp = _run_tmp(root)
        try:
            cfg = RunConfig(sc, Path(tmp) / "run", quiet=True, plot=False, baseline=baseline)
            summary = run(cfg)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
            if root is not None:
                with contextlib.suppress(OSError):
                    root.rmdir()  # only when no other run is in it
    if summary["stopped_by"] in ("SIGINT", "SIGTERM"):
        raise RunInterruptedError(summary["incomplete_reason"])
    if not summary["complete"]:
        raise RunFailedError(summary["incomplete_reason"])
    return summary


def _run_tmp(root: Path | None) -> str:
    """A new temporary directory for one run, under `root` when given (made if need be: another
    run may have just removed it)."""
    if root is None:
        return tempfile.mkdtemp(prefix="sitl-campaign-")
    for _ in range(10):
        root.mkdir(exist_ok=True)
        try:
            return tempfile.mkdtemp(prefix="run-", dir=root)
        except FileNotFoundError:
            continue
    return tempfile.mkdtemp(prefix="run-", dir=root)


def scalars(summary: dict) -> dict:
    """The summary's values that fit one cell: its scalars, the short lists of LISTED (cell()
    writes them as JSON), `<key>_count` for its lists of events, and the setpoints the faults
    lost."""
    summary = jsonable(summary)  # numpy scalars as Python numbers, NaN as None (summary.json's)
    out = {}
    for k, v in summary.items():
        if v is None or isinstance(v, (bool, int, float, str)):
            out[k] = v
    for k in LISTED:
        if isinstance(summary.get(k), list):
            out[k] = summary[k]
    for k in COUNTED:
        if isinstance(summary.get(k), list):
            out[f"{k}_count"] = len(summary[k])
    faults = summary.get("faults")
    if isinstance(faults, dict) and "setpoints_lost" in faults:
        out["setpoints_lost"] = faults["setpoints_lost"]
    return out


def cell(v) -> str:
    """A value as runs.csv holds it: empty for None (and NaN), true/false, repr of a float
    (exact), JSON for a list."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v, default=list)
    return str(v)


def row_for(
    spec: RunSpec, summary: dict | None, status: str, attempts: int, error: str = ""
) -> dict:
    row = dict(
        run_id=spec.run_id,
        index=spec.index,
        repeat=spec.repeat,
        status=status,
        error=error,
        attempts=attempts,
    )
    row.update({SWEEP_PREFIX + k: v for k, v in spec.point.items()})
    if summary is not None:
        row.update(scalars(summary))
    return {k: cell(v) for k, v in row.items()}


def _index_order(row: dict) -> tuple:
    """runs.csv's order: by the run's index in the campaign, then its repeat (a row of another
    campaign file's runs, read back on --resume, keeps its own index)."""

    def num(c) -> float:
        try:
            return float(c)
        except (TypeError, ValueError):
            return math.inf

    return (num(row.get("index")), num(row.get("repeat")), str(row.get("run_id")))


def status_of(summary: dict) -> str:
    return "degenerate" if summary.get("degenerate") else "ok"


# -------------------------------------------------------------------------------- runs table


class RunsTable:
    """runs.csv: the rows in memory, and on disk a valid table at every moment. A row whose
    columns the file has is appended as one whole line (one write, then fsync); a row with a new
    column rewrites the file whole (temporary file and rename) with the wider header. A last
    line cut short (a crash in the middle of its write) is dropped when the file is read back.
    runs.parquet is written beside it from the rows."""

    def __init__(self, path: Path, rows: list[dict] | None = None, header=None) -> None:
        self.path = Path(path)
        self.rows: list[dict] = list(rows or [])
        self.header: list[str] | None = list(header) if header else None  # the file's columns

    @classmethod
    def read(cls, path: Path) -> RunsTable:
        path = Path(path)
        if not path.exists():
            return cls(path)
        try:
            raw = path.read_bytes()
            text = raw.decode("utf-8-sig")  # a spreadsheet's byte order mark is not a column
        except OSError as exc:
            raise RunError(f"cannot read {str(path)!r} to resume: {exc.strerror}") from None
        except UnicodeDecodeError as exc:
            raise RunError(f"{str(path)!r} is not UTF-8 text (byte {exc.start})") from None
        torn = bool(raw) and not raw.endswith(b"\n")
        if torn:
            text = text[: text.rfind("\n") + 1]
        try:
            reader = csv.DictReader(io.StringIO(text, newline=""))
            rows, lines = [], []  # each row, and the line of the file it ends on
            for r in reader:
                rows.append(r)
                lines.append(reader.line_num)
        except csv.Error as exc:
            raise RunError(f"cannot read {str(path)!r} to resume: {exc}") from None
        header = reader.fieldnames or []
        for col in ("run_id", "status"):
            if header and col not in header:
                raise RunError(
                    f"{str(path)!r} has no {col} column: it is not a campaign's runs.csv"
                )
        _check_rows(path, rows, lines)
        table = cls(path, rows, header)
        if torn:
            table.write()  # whole rows only, before anything is appended
        return table

    def ids(self) -> set[str]:
        return {r["run_id"] for r in self.rows}

    def columns(self) -> list[str]:
        cols = list(self.header or FIRST_COLUMNS)
        cols += [c for c in FIRST_COLUMNS if c not in cols]
        for r in self.rows:
            cols += [k for k in r if k not in cols]
        return cols

    def add(self, row: dict) -> None:
        self.rows.append(row)
        if self.header is None or any(k not in self.header for k in row):
            self.write()
        else:
            self._append(row)

    def write(self) -> None:
        cols = self.columns()
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=cols, restval="", lineterminator="\n")
        w.writeheader()
        w.writerows(self.rows)
        data = buf.getvalue().encode("utf-8")
        atomic_write(self.path, lambda f: f.write(data))
        self.header = cols

    def _append(self, row: dict) -> None:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=self.header, restval="", lineterminator="\n")
        w.writerow(row)
        data = buf.getvalue().encode("utf-8")
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
            try:
                if os.write(fd, data) != len(data):  # a whole line, or the error
                    raise OSError(errno.ENOSPC, "no space left on device")
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as exc:
            raise OutputError(f"cannot write {str(self.path)!r}: {exc.strerror or exc}") from None

    def write_parquet(self, path: Path) -> bool:
        """runs.parquet with typed columns when pyarrow is importable; False without it."""
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            return False

        def column(name: str):
            values = typed([r.get(name, "") for r in self.rows])
            if any(v is not None for v in values):
                return pa.array(values)
            # a column with no value yet (t_reach_s when no run reached) keeps its kind
            return pa.array(values, pa.string() if name in TEXT_COLUMNS else pa.float64())

        table = pa.table({c: column(c) for c in self.columns()})
        atomic_write(path, lambda f: pq.write_table(table, f))
        return True


STATUSES = ("ok", "degenerate", "failed")
NUMERIC_COLUMNS = ("t_reach_s", "dist_centroid_mean_last60_m")
"""Columns that campaign.png reads as numbers: a cell of text there is refused on --resume."""


def _check_rows(path: Path, rows: list[dict], lines: list[int]) -> None:
    """RunError naming the line of the first row of runs.csv that a campaign cannot have written:
    cells that do not match the header, no run_id, a run_id twice, an unknown status, text where
    campaign.png needs a number."""
    first: dict[str, int] = {}
    for r, line in zip(rows, lines, strict=True):
        where = f"{str(path)!r} line {line}"
        if None in r:
            raise RunError(f"{where} has more cells than its header has columns")
        if None in r.values():
            raise RunError(f"{where} has fewer cells than its header has columns")
        rid = r["run_id"]
        if not rid:
            raise RunError(f"{where} has no run_id")
        if rid in first:
            raise RunError(
                f"{where} repeats run {rid} of line {first[rid]}: keep one of the two rows"
            )
        first[rid] = line
        if r["status"] not in STATUSES:
            raise RunError(
                f"{where} (run {rid}) has status {r['status']!r}; a run's status is "
                f"{', '.join(STATUSES)}"
            )
        for col in NUMERIC_COLUMNS:
            c = r.get(col, "")
            if c != "" and not _is_number(c):
                raise RunError(f"{where} (run {rid}) has {c!r} in column {col}: a number or empty")


def _is_number(c: str) -> bool:
    try:
        float(c)
    except ValueError:
        return False
    return True


def typed(cells: list[str]) -> list:
    """A column of runs.csv cells as Python values: all integers, all numbers, all booleans, or
    else strings; an empty cell is None."""
    filled = [c for c in cells if c != ""]
    for conv in (int, float, _boolean):
        try:
            vals = [conv(c) for c in filled]
        except ValueError:
            continue
        it = iter(vals)
        return [None if c == "" else next(it) for c in cells]
    return [None if c == "" else c for c in cells]


def _boolean(c: str) -> bool:
    if c not in ("true", "false"):
        raise ValueError(c)
    return c == "true"


# ------------------------------------------------------------------------------------ figure


CONFIDENCE = 0.95
N_RESAMPLES = 9999
HEADLINE = (
    # (column, what it is, unit): the figures stats.csv and campaign.png give per swept value
    ("reached", "reached the source", "share of flown runs"),
    ("t_reach_s", "t_reach", "s"),
    ("t_reach_ratio_unicycle", "t_reach / the ideal unicycles'", "ratio"),
    ("centroid_height_above_source_mean_last60_m", "centroid above the source, last 60 s", "m"),
    ("thrust_saturated_fraction", "throttle at a stop", "share of setpoints"),
    ("dist_over_reach_radius", "last-60 s distance / reach radius", "ratio"),
    ("dist_centroid_mean_last60_m", "last-60 s distance", "m"),
    ("closest_approach_m", "closest approach between two aircraft", "m"),
)
"""The campaign's headline figures: the README's weather table's (height above the source,
throttle at a stop, distance over the reach radius), t_reach and its ratio to the paper's ideal
unicycles (flown with `baseline = true`), the share that reached the source, and the closest
approach between two aircraft."""
STATS_COLUMNS = ("sweep_key", "sweep_value", "figure", "unit", "n", "mean", "std", "ci_low",
                 "ci_high", "confidence", "method")  # fmt: skip


def _float(c) -> float | None:
    try:
        v = float(c)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def headline_values(row: dict) -> dict:
    """A runs.csv row's headline figures (HEADLINE) as numbers, None where the run has none; a
    failed run has none at all."""
    out = {name: None for name, _, _ in HEADLINE}
    if row.get("status") == "failed":
        return out
    for name, _, _ in HEADLINE:
        out[name] = _float(row.get(name))
    t, tu = out["t_reach_s"], _float(row.get("t_reach_unicycle_s"))
    out["reached"] = 1.0 if t is not None else 0.0
    out["t_reach_ratio_unicycle"] = t / tu if t is not None and tu else None
    d, r = out["dist_centroid_mean_last60_m"], _float(row.get("reach_radius_m"))
    out["dist_over_reach_radius"] = d / r if d is not None and r else None
    return out


def mean_interval(x, rng, n_resamples: int = N_RESAMPLES, confidence: float = CONFIDENCE):
    """The bootstrap confidence interval of the mean of x along its last axis
    (scipy.stats.bootstrap, BCa; the percentile interval where BCa is undefined): (low, high,
    method), arrays for a batch (x of shape (..., n)). Fewer than 2 values: no interval (NaN);
    values all equal: the value itself, both ends."""
    from scipy import stats

    x = np.asarray(x, dtype=float)
    nan = np.full(x.shape[:-1], np.nan)
    if x.shape[-1] < 2:
        return nan, nan.copy(), "none"
    same = np.all(x == x[..., :1], axis=-1)
    if np.all(same):
        return x[..., 0].copy(), x[..., 0].copy(), "constant"
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # BCa's degenerate cases are NaN, taken below
        res = stats.bootstrap((x,), np.mean, axis=-1, vectorized=True, rng=rng,
                              n_resamples=n_resamples, confidence_level=confidence,
                              method="BCa")  # fmt: skip
    lo, hi = np.asarray(res.confidence_interval.low), np.asarray(res.confidence_interval.high)
    method = "BCa"
    if np.any(~np.isfinite(lo) | ~np.isfinite(hi)):
        res = stats.bootstrap((x,), np.mean, axis=-1, vectorized=True, rng=rng,
                              n_resamples=n_resamples, confidence_level=confidence,
                              method="percentile")  # fmt: skip
        bad = ~np.isfinite(lo) | ~np.isfinite(hi)
        lo = np.where(bad, res.confidence_interval.low, lo)
        hi = np.where(bad, res.confidence_interval.high, hi)
        method = "BCa, percentile where BCa is undefined"
    lo = np.where(same, x[..., 0], lo)
    hi = np.where(same, x[..., 0], hi)
    return lo, hi, method


def _groups(rows: list[dict], sweep_keys: list[str]):
    """(key, value label, rows) per swept value of each swept key (the other keys pooled), or
    ("", "all runs", every row) without a sweep; the rows and the values in the campaign's
    order (the same bootstrap draws whatever order the runs finished in)."""
    rows = sorted(rows, key=_index_order)
    if not sweep_keys:
        yield "", "all runs", rows
        return
    for key in sweep_keys:
        col = SWEEP_PREFIX + key
        for value in dict.fromkeys(r.get(col, "") for r in rows):
            yield key, value, [r for r in rows if r.get(col, "") == value]


def stats_seed(campaign_hash: str) -> int:
    """The bootstrap's seed, from the campaign's hash: stats.csv is the same on every write."""
    return int(campaign_hash[:16], 16)


def campaign_stats(rows: list[dict], sweep_keys: list[str], seed: int) -> list[dict]:
    """Per swept value and headline figure (HEADLINE): n (runs with a value), mean, standard
    deviation (n - 1), and the 95 % bootstrap interval of the mean (mean_interval), each group
    drawn from its own generator seeded by `seed` and the group's place, so that a group's
    interval does not depend on the others."""
    out = []
    for g, (key, value, group) in enumerate(_groups(rows, sweep_keys)):
        vals = [headline_values(r) for r in group]
        for f, (name, _, unit) in enumerate(HEADLINE):
            x = np.array([v[name] for v in vals if v[name] is not None], dtype=float)
            rng = np.random.default_rng([seed, g, f])
            lo, hi, method = mean_interval(x, rng)
            out.append(dict(
                sweep_key=key, sweep_value=value, figure=name, unit=unit, n=len(x),
                mean=float(np.mean(x)) if len(x) else None,
                std=float(np.std(x, ddof=1)) if len(x) > 1 else None,
                ci_low=_float(lo), ci_high=_float(hi), confidence=CONFIDENCE, method=method,
            ))  # fmt: skip
    return out


def write_stats(stats: list[dict], path: Path) -> Path:
    """stats.csv: one row per swept value and headline figure (STATS_COLUMNS)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=STATS_COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows({k: cell(v) for k, v in r.items()} for r in stats)
    data = buf.getvalue().encode("utf-8")
    return atomic_write(path, lambda f: f.write(data))


def plot_campaign(
    rows: list[dict], sweep_keys: list[str], path: Path, stats: list[dict] | None = None,
    title: str = "",
) -> Path | None:  # fmt: skip
    """campaign.png: for each swept key (one row of panels), against its values, each headline
    figure (HEADLINE) as its mean with the 95 % bootstrap interval (`stats`, campaign_stats's),
    every run as a grey dot beside it and n under it; the share that reached the source says
    how many failed. None when no run flew."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not rows:
        return None
    stats = campaign_stats(rows, sweep_keys, 0) if stats is None else stats
    keys = sweep_keys or [""]
    figs = [h for h in HEADLINE if h[0] != "dist_centroid_mean_last60_m"]
    fig = Figure(figsize=(3.0 * len(figs), 3.2 * len(keys) + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(keys), len(figs), squeeze=False)
    jitter = np.random.default_rng(0)
    for ax_row, key in zip(axes, keys, strict=True):
        groups = [(v, g) for k, v, g in _groups(rows, sweep_keys) if k == key]
        labels = [v if v != "" else "(none)" for v, _ in groups]
        x = np.arange(len(groups))
        for ax, (name, what, unit) in zip(ax_row, figs, strict=True):
            st = {r["sweep_value"]: r for r in stats if r["sweep_key"] == key
                  and r["figure"] == name}  # fmt: skip
            for xi, (value, group) in enumerate(groups):
                vals = [headline_values(r)[name] for r in group]
                vals = [v for v in vals if v is not None]
                ax.scatter(xi + 0.18 + jitter.uniform(-0.05, 0.05, len(vals)), vals, s=9,
                           color="0.55", zorder=2)  # fmt: skip
                s = st.get(value)
                if s and s["mean"] is not None:
                    lo, hi = s["ci_low"], s["ci_high"]
                    yerr = None if lo is None else [[s["mean"] - lo], [hi - s["mean"]]]
                    ax.errorbar(xi, s["mean"], yerr=yerr, fmt="o", color="C0", capsize=4,
                                zorder=3)  # fmt: skip
                failed = sum(r.get("status") == "failed" for r in group)
                note = f"n={len(vals)}" + (f", {failed} failed" if failed else "")
                ax.annotate(note, (xi, 0), xycoords=("data", "axes fraction"),
                            xytext=(0, 3), textcoords="offset points", ha="center",
                            fontsize=7, color="0.3")  # fmt: skip
            if not any(r["n"] for r in st.values()):
                ax.text(0.5, 0.5, "no run has this figure", transform=ax.transAxes,
                        ha="center", fontsize=8, color="0.3")  # fmt: skip
            if name == "reached":
                ax.set_ylim(-0.1, 1.1)
            if name in ("t_reach_ratio_unicycle", "dist_over_reach_radius"):
                ax.axhline(1.0, color="k", ls=":", lw=1)
            ax.margins(y=0.15)
            ax.set_title(what, fontsize=9)
            ax.set_ylabel(unit, fontsize=8)
            ax.set_xticks(x, labels, fontsize=8)
            ax.set_xlim(-0.6, len(groups) - 0.4)
            ax.set_xlabel(key or "all runs", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
    fig.suptitle((title + "\n" if title else "") + f"mean and {CONFIDENCE:.0%} bootstrap "
                 "interval of the mean per swept value; grey: each run", fontsize=9)  # fmt: skip
    return atomic_write(path, lambda f: fig.savefig(f, dpi=110, format="png"))


def code_versions(package_dir: Path | None = None) -> dict:
    """What produced a campaign: the project's version (importlib.metadata), its git commit
    where the package is a checkout (None elsewhere, quietly) and whether its tracked files
    differ from that commit (`dirty`), and the versions of the
    libraries a run depends on (None for one not installed)."""
    import importlib.metadata as md
    import subprocess

    def version(dist: str) -> str | None:
        try:
            return md.version(dist)
        except md.PackageNotFoundError:
            return None

    commit = dirty = None
    where = Path(package_dir or Path(__file__).resolve().parent)
    try:
        res = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True,
                             text=True, timeout=5, check=False)  # fmt: skip
        if res.returncode == 0 and res.stdout.strip():
            commit = res.stdout.strip()
            st = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                cwd=where, capture_output=True, text=True, timeout=5,
                                check=False)  # fmt: skip
            dirty = bool(st.stdout.strip()) if st.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        commit = dirty = None
    libs = ("jsbsim", "numpy", "scipy", "pymavlink", "dask", "distributed", "matplotlib")
    return dict(project=version("so3-swarm"), commit=commit, dirty=dirty,
                libraries={d: version(d) for d in libs})  # fmt: skip


# ------------------------------------------------------------------------------- the campaign


@dataclass
class Counts:
    runs: int = 0
    skipped: int = 0  # already in runs.csv (--resume)
    ok: int = 0
    degenerate: int = 0
    failed: int = 0
    interrupted: bool = False

    @property
    def done(self) -> int:
        return self.ok + self.degenerate + self.failed

    @property
    def left(self) -> int:
        return self.runs - self.skipped - self.done

    def to_dict(self) -> dict:
        return dict(dataclasses.asdict(self), done=self.done, left=self.left)


@dataclass
class CampaignResult:
    out_dir: Path
    counts: Counts
    wall_s: float
    dashboard: str | None
    files: list[str] = field(default_factory=list)


LOCK_NAME = ".lock"
"""The campaign's lock in DIR: held (flock) for the campaign's life, removed at its end; one left
by a process that died holds nothing."""


class CampaignLock:
    """An exclusive lock on DIR/.lock for one campaign's life, with the holder's pid in the file:
    a second campaign into the same DIR is refused at once. The kernel drops the lock with the
    process, so a .lock left by a process that died does not block."""

    def __init__(self, out: Path) -> None:
        import fcntl

        self.path = Path(out) / LOCK_NAME
        for _ in range(10):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise RunError(
                    f"output directory {str(out)!r} cannot be written: {exc.strerror}"
                ) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = _pid_in(fd)
                os.close(fd)
                if exc.errno not in (errno.EAGAIN, errno.EACCES):
                    raise RunError(
                        f"output directory {str(out)!r}: cannot lock {LOCK_NAME}: {exc.strerror}"
                    ) from None
                raise RunError(
                    f"output directory {str(out)!r} is in use by another campaign"
                    + (f" (pid {holder})" if holder else "")
                    + ": wait for it to end, or give another --out"
                ) from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:  # not a file its holder removed as this one opened it
                break
            os.close(fd)
        else:
            raise RunError(f"output directory {str(out)!r}: cannot lock {LOCK_NAME}")
        self.fd = fd
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)

    def release(self) -> None:
        if self.fd is None:
            return
        with contextlib.suppress(OSError):
            self.path.unlink()  # while held: a campaign waiting on it opens a new file
        os.close(self.fd)
        self.fd = None


def _pid_in(fd: int) -> str:
    with contextlib.suppress(OSError, UnicodeDecodeError):
        text = os.pread(fd, 32, 0).decode("ascii").strip()
        if text.isdigit():
            return text
    return ""


def prepare_campaign_dir(out: Path, resume: bool) -> tuple[CampaignLock, bool]:
    """A new or empty DIR for a new campaign; with --resume, any DIR (its runs.csv goes on).
    The campaign's lock on it, and whether it was made here."""
    try:
        made = not out.is_dir()
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunError(f"output directory {str(out)!r} cannot be made: {exc.strerror}") from None
    lock = CampaignLock(out)
    try:
        try:
            entries = sorted(p.name for p in out.iterdir() if p.name != LOCK_NAME)
        except OSError as exc:
            raise RunError(
                f"output directory {str(out)!r} cannot be read: {exc.strerror}"
            ) from None
        if entries and not resume:
            what = "a campaign" if "runs.csv" in entries else f"{len(entries)} entries"
            raise RunError(
                f"output directory {str(out)!r} is not empty (it holds {what}): give --resume to "
                "go on with the campaign in it, or another --out"
            )
    except BaseException:
        lock.release()
        if made:
            with contextlib.suppress(OSError):
                out.rmdir()
        raise
    return lock, made


def _open_client(scheduler: str | None, workers: int, scratch: Path):
    """(client, cluster or None, where): an existing cluster, or a LocalCluster of `workers`
    one-thread processes (their Dask scratch space in `scratch`)."""
    import dask
    from dask.distributed import Client, LocalCluster

    # this process's own Dask logs (connections opened and closed) are not the user's business;
    # what a run did is in its row
    for name in ["distributed", *logging.root.manager.loggerDict]:
        if name.split(".")[0] == "distributed":  # Dask sets levels on some of its own
            logging.getLogger(name).setLevel(logging.CRITICAL)
    if scheduler:
        _probe(scheduler)
        try:
            client = Client(scheduler, timeout=15)
        except (OSError, TimeoutError, ValueError) as exc:
            raise RunError(f"--scheduler {scheduler!r}: cannot connect: {exc}") from None
        threads = client.nthreads()
        many = sorted(a for a, t in threads.items() if t > 1)
        if many:
            print(
                f"sitl.campaign: warning: {len(many)} of the cluster's workers run more than one "
                f"thread (e.g. {many[0]}, {threads[many[0]]}): a lockstep run holds Python's lock "
                "for its whole flight, so start workers with --nthreads 1 (and --nworkers N)",
                file=sys.stderr,
            )
        return client, None, f"the cluster at {scheduler} ({len(threads)} workers now)"
    # a worker that dies fails its task at once; the campaign tries it once more (ATTEMPTS)
    # the scheduler's and the workers' scratch space in the campaign's temporary folder
    settings = {"distributed.scheduler.allowed-failures": 0, "temporary-directory": str(scratch)}
    with dask.config.set(settings), _sigint_ignored():
        # the worker processes start with SIGINT ignored (kept across exec): a Ctrl-C reaches
        # the whole process group of the terminal, and it is this process that ends them
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            local_directory=str(scratch),
            silence_logs=logging.CRITICAL,  # what a run did is in its row
        )
        client = Client(cluster)
    procs = "process" if workers == 1 else "processes"
    return client, cluster, f"a LocalCluster of {workers} worker {procs}"


@contextlib.contextmanager
def _sigint_ignored():
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


PROBE_TIMEOUT_S = 10.0
"""How long a --scheduler has to accept a connection, and then to say its first words."""


def _probe(address: str) -> None:
    """RunError at once when nothing listens at a tcp:// address (Dask would retry for its whole
    connect timeout), and after PROBE_TIMEOUT_S when what listens does not send what a Dask
    scheduler sends first (its handshake, at once on a connection): Dask's client would wait
    for it as long as the other end holds the connection."""
    import socket
    from urllib.parse import urlsplit

    u = urlsplit(address)
    if u.scheme != "tcp":
        return
    try:
        port = u.port
    except ValueError:
        port = None
    if not u.hostname or port is None:
        raise RunError(f"--scheduler {address!r}: expected tcp://HOST:PORT")
    try:
        conn = socket.create_connection((u.hostname, port), timeout=PROBE_TIMEOUT_S)
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise RunError(f"--scheduler {address!r}: cannot connect: {why}") from None
    with conn:
        deadline = time.monotonic() + PROBE_TIMEOUT_S
        try:
            head = _read_exactly(conn, 8, deadline)
            size = int.from_bytes(head, sys.byteorder)  # a Dask message: its length, its frames
            if not 0 < size <= 1 << 20:
                raise ValueError(size)
            _read_exactly(conn, size, deadline)
        except TimeoutError:
            raise RunError(
                f"--scheduler {address!r}: accepted the connection but said nothing in "
                f"{PROBE_TIMEOUT_S:g} s: not a Dask scheduler (`dask scheduler` prints its "
                "address)"
            ) from None
        except (OSError, ValueError):
            raise RunError(
                f"--scheduler {address!r}: what answers there is not a Dask scheduler "
                "(`dask scheduler` prints its address)"
            ) from None


def _read_exactly(conn, n: int, deadline: float) -> bytes:
    data = b""
    while len(data) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError
        conn.settimeout(left)
        chunk = conn.recv(min(n - len(data), 65536))  # TimeoutError when nothing comes
        if not chunk:
            raise ConnectionError("closed")
        data += chunk
    return data


def _dashboard(client) -> str | None:
    try:
        if "dashboard" not in client.scheduler_info().get("services", {}):
            return None
        return client.dashboard_link
    except Exception:  # noqa: BLE001 - no dashboard is not an error
        return None


def _dashboard_line(link: str | None) -> str:
    """The dashboard's address, and what its page says when it is not the dashboard: a
    scheduler started with --no-dashboard still serves its HTTP routes, and without bokeh the
    page only says that bokeh is needed."""
    import urllib.error
    import urllib.request

    if not link:
        return "none"
    try:
        with urllib.request.urlopen(link, timeout=3) as r:
            page = r.read(2000).decode("utf-8", "replace")
    except urllib.error.HTTPError as exc:
        return f"none (the scheduler's {link} answers {exc.code})"
    except (OSError, ValueError):
        return f"{link} (not answering from here)"
    if "needs bokeh" in page:
        return f"{link} (its pages need bokeh on the scheduler's host: pip install 'bokeh>=3.1')"
    return link


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class _Progress:
    """One bar (tqdm on a terminal) with done / failed / left and an ETA; one line per finished
    run otherwise."""

    def __init__(self, counts: Counts, quiet: bool) -> None:
        self.counts = counts
        self.quiet = quiet
        self.bar = None
        todo = counts.runs - counts.skipped
        if not quiet and sys.stderr.isatty() and todo:
            from tqdm import tqdm

            cols = shutil.get_terminal_size((100, 24)).columns  # a pty may say 0: then 100
            self.bar = tqdm(total=todo, unit="run", ncols=cols, mininterval=0.5)
            self._postfix()

    def _postfix(self) -> None:
        c = self.counts
        self.bar.set_postfix_str(f"done {c.done}, failed {c.failed}, left {c.left}", refresh=False)

    def step(self, row: dict) -> None:
        if self.bar is not None:
            self._postfix()
            self.bar.update(1)
        elif not self.quiet:
            c = self.counts
            err = f" ({row['error'][:120]})" if row["error"] else ""
            print(
                f"run {row['run_id']} {row['status']}{err}: done {c.done}, failed {c.failed}, "
                f"left {c.left}",
                file=sys.stderr,
                flush=True,
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_campaign(
    camp: Campaign,
    out: Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    keep_runs: bool = False,
    quiet: bool = False,
    source: str = "",
    specs: list[RunSpec] | None = None,
) -> CampaignResult:
    """Fly every run of the campaign not yet in out/runs.csv; the table, campaign.json and the
    figure written as it goes (`specs`: the campaign's `plan`, when it is at hand). DIR is locked
    for the campaign's life. KeyboardInterrupt / Interrupted propagate after the outputs are
    written (rows of finished runs only: interrupted runs are run again on --resume); nothing
    is written in DIR when the campaign is refused before it flies (RunError)."""
    specs = plan(camp) if specs is None else specs
    out = Path(out)
    lock, made = prepare_campaign_dir(out, resume)
    wrote = False
    try:
        table = RunsTable.read(out / "runs.csv") if resume else RunsTable(out / "runs.csv")
        have = table.ids()
        todo = [s for s in specs if s.run_id not in have]
        counts = Counts(runs=len(specs), skipped=len(specs) - len(todo))
        workers = workers or os.cpu_count() or 1
        t0 = time.monotonic()
        started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        info: dict = dict(where=None, dashboard=None)
        versions = code_versions()

        def write_meta(final: bool) -> None:
            nonlocal wrote
            meta = dict(
                campaign=camp.to_dict(),
                hash=camp.hash(),
                file=source,
                counts=counts.to_dict(),
                complete=final and counts.left == 0,
                wall_s=time.monotonic() - t0,
                started_utc=started,
                where=info["where"],
                dashboard=info["dashboard"],
                keep_runs=keep_runs,
                other_rows=len(table.ids() - {s.run_id for s in specs}),
                # runs.csv as a whole (with the rows of earlier sessions on --resume), by status
                rows_by_status={
                    st: sum(r.get("status") == st for r in table.rows) for st in STATUSES
                },
                versions=versions,
            )
            text = json.dumps(meta, indent=2, sort_keys=True).encode("utf-8")
            wrote = True
            atomic_write(out / "campaign.json", lambda f: f.write(text))

        def finish() -> list[str]:
            files = []
            if table.rows:
                ordered = sorted(table.rows, key=_index_order)
                if [id(r) for r in ordered] != [id(r) for r in table.rows]:
                    # in index order, whatever finished first (a table already in that order is
                    # on disk as it is, row by row: left untouched)
                    table.rows[:] = ordered
                    table.write()
                files.append("runs.csv")
                if table.write_parquet(out / "runs.parquet"):
                    files.append("runs.parquet")
                ours = {s.run_id for s in specs}  # not the rows of another campaign file's runs
                mine = [r for r in table.rows if r["run_id"] in ours]
                stats = campaign_stats(mine, list(camp.sweep), stats_seed(camp.hash()))
                write_stats(stats, out / "stats.csv")
                files.append("stats.csv")
                title = f"{source or 'campaign'} ({camp.hash()[:12]}): {len(mine)} runs"
                if plot_campaign(mine, list(camp.sweep), out / "campaign.png", stats, title):
                    files.append("campaign.png")
            write_meta(final=True)
            return files + ["campaign.json"]

        say = (lambda *a: None) if quiet else (lambda m: print(m, file=sys.stderr, flush=True))
        if not todo:
            say(f"sitl.campaign: all {len(specs)} runs are in {out / 'runs.csv'}; nothing to run")
            files = finish()
            return CampaignResult(out, counts, time.monotonic() - t0, None, files)

        # the runs' temporary folders, and the LocalCluster's scratch space, in one folder of
        # the campaign's own, removed at its end whatever ends it
        tmp_name = f"sitl-campaign-{os.getpid()}-{os.urandom(4).hex()}"
        tmp_root = Path(tempfile.gettempdir()) / tmp_name
        client = cluster = None
        progress = None
        futures: dict = {}
        files: list[str] = []
        try:
            client, cluster, where = _open_client(scheduler, workers, tmp_root / "dask")
            info["where"] = where
            info["dashboard"] = _dashboard(client)
            dash = _dashboard_line(info["dashboard"])
            say(
                f"sitl.campaign: {len(todo)} runs to fly"
                + (
                    f" ({counts.skipped} of {len(specs)} already in runs.csv)"
                    if counts.skipped
                    else ""
                )
                + f" on {where}; Dask dashboard: {dash}"
            )
            write_meta(final=False)
            from dask.distributed import as_completed

            tag = os.urandom(4).hex()
            by_key: dict[str, tuple[RunSpec, int]] = {}

            def submit(spec: RunSpec, attempt: int):
                keep = str((out / "runs" / spec.run_id).resolve()) if keep_runs else None
                f = client.submit(
                    fly,
                    spec.scenario,
                    camp.baseline,
                    keep,
                    tmp_name,
                    key=f"run-{spec.run_id}-{tag}-{attempt}",
                    pure=False,
                )
                by_key[f.key] = (spec, attempt)
                futures[f.key] = f
                return f

            # the runs go to the scheduler a few at a time (a few more than the cluster's
            # threads), not all at once: a campaign of many runs starts at once, holds only
            # the runs in flight, and a Ctrl-C has only those to cancel
            pending = iter(todo)
            window = _Window(client, cluster, workers)
            ac = as_completed([submit(s, 1) for s in itertools.islice(pending, window.size())])
            progress = _Progress(counts, quiet)
            for f in ac:
                spec, attempt = by_key.pop(f.key)
                futures.pop(f.key, None)
                summary = exc = lost = None
                try:
                    if f.status == "finished":
                        summary = f.result()
                    elif f.status == "cancelled":
                        lost = "its runs were cancelled"
                    else:
                        exc = f.exception()
                except Exception as e:  # noqa: BLE001 - a finished run whose result cannot be had
                    lost = _one_line(e)
                if lost:
                    # nothing here cancels a run: the scheduler was lost (its futures are
                    # cancelled once the client gives up reconnecting); the runs not written are
                    # not failures
                    raise SchedulerLostError(
                        f"lost the Dask scheduler at {client.scheduler.address} ({lost}); the "
                        f"{counts.done} runs finished are in {out / 'runs.csv'}, and --resume "
                        f"flies the {counts.left} left"
                    )
                row = None
                if summary is not None:
                    row = row_for(spec, summary, status_of(summary), attempt)
                    if row["status"] == "ok":
                        counts.ok += 1
                    else:
                        counts.degenerate += 1
                elif isinstance(exc, RunInterruptedError):
                    pass  # stopped on its worker: not a result; --resume runs it again
                elif attempt < ATTEMPTS:
                    ac.add(submit(spec, attempt + 1))
                else:
                    row = row_for(spec, None, "failed", attempt, _one_line(exc))
                    counts.failed += 1
                f.release()
                if row is not None:
                    table.add(row)
                    progress.step(row)
                for s in itertools.islice(pending, max(0, window.size() - len(by_key))):
                    ac.add(submit(s, 1))
        except (KeyboardInterrupt, Interrupted):
            counts.interrupted = True
            raise
        finally:
            if progress is not None:
                progress.close()
            with contextlib.suppress(Exception):
                if client is not None and counts.interrupted:
                    client.cancel(list(futures.values()))
            with contextlib.suppress(Exception):
                if client is not None:
                    client.close(timeout=10)
            with contextlib.suppress(Exception):
                if cluster is not None:
                    cluster.close(timeout=10)
            shutil.rmtree(tmp_root, ignore_errors=True)
            if wrote or table.rows:
                files = finish()
        return CampaignResult(out, counts, time.monotonic() - t0, info["dashboard"], files)
    finally:
        lock.release()
        if made and not wrote:
            with contextlib.suppress(OSError):
                out.rmdir()


class _Window:
    """How many runs the campaign keeps on the scheduler: twice the cluster's threads (asked
    again every 10 s: a cluster's workers come and go), and at least 4."""

    def __init__(self, client, cluster, workers: int) -> None:
        self.client = client
        self.fixed = 2 * workers if cluster is not None else None
        self.at = -math.inf
        self.n = 4

    def size(self) -> int:
        if self.fixed is not None:
            return max(4, self.fixed)
        if time.monotonic() - self.at >= 10.0:
            self.at = time.monotonic()
            with contextlib.suppress(Exception):
                self.n = max(4, 2 * sum(self.client.nthreads().values()))
        return self.n


# ---------------------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sitl.campaign",
        description=textwrap.fill(
            "Many seeded lockstep swarm runs on Dask: a LocalCluster on this machine by "
            "default, an existing cluster with --scheduler.",
            98,
        ),
        epilog=keys_help(
            "A campaign file: repeat = K (each point flown K times; default 1), baseline = "
            "true|false (fly the ideal unicycles too; default true), a [base] table of scenario "
            "keys and a [sweep] table of scenario keys each with a list of values (the runs are "
            "their product). The scenario keys, each with its default and unit:"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("campaign", type=Path, help="the campaign file (TOML: [base], [sweep], repeat)")
    p.add_argument(
        "--out",
        type=Path,
        help="output directory, new or empty; with --resume the campaign's own "
        "(default: a new campaigns/<UTC time>-<random>/)",
    )
    p.add_argument(
        "--workers",
        type=int,
        help=f"LocalCluster worker processes, one thread each (default: the machine's cores, "
        f"{os.cpu_count()})",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="an existing Dask cluster's scheduler, tcp://HOST:PORT (started with "
        "`dask scheduler`, workers with `dask worker ADDRESS`)",
    )
    p.add_argument("--resume", action="store_true", help="skip the runs already in DIR/runs.csv")
    p.add_argument(
        "--keep-runs",
        action="store_true",
        help="keep each run's own folder (DIR/runs/<run_id>/: summary.json, series.npz, tlogs, "
        "swarm.png); on a cluster DIR must be on a filesystem the workers share",
    )
    p.add_argument("--quiet", action="store_true", help="no progress, no closing lines")
    return p


EXIT_FAILED_RUNS = 3
EXIT_SIGNAL = {"SIGINT": 130, "SIGTERM": 143}


def _on_sigterm(signum, _frame) -> None:
    raise Interrupted("SIGTERM")


def main(argv: list[str] | None = None) -> int:
    """0: every run flew (ok or degenerate); 3: the campaign finished with failed runs (their
    rows say why); 2: input refused before anything ran; 1: an output that could not be written,
    or the scheduler lost mid-campaign;
    130 / 143: stopped by SIGINT / SIGTERM (the rows written stay valid; --resume goes on)."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if args.workers is not None and not 1 <= args.workers <= 1024:
        print(f"sitl.campaign: --workers must be in [1, 1024], got {args.workers}", file=sys.stderr)
        return 2
    if args.scheduler is not None and args.workers is not None:
        print("sitl.campaign: --workers is for the LocalCluster; a --scheduler's cluster has "
              "its own workers", file=sys.stderr)  # fmt: skip
        return 2
    if args.scheduler is not None and "://" not in args.scheduler:
        print(f"sitl.campaign: --scheduler {args.scheduler!r}: expected tcp://HOST:PORT",
              file=sys.stderr)  # fmt: skip
        return 2
    if args.resume and args.out is None:
        print("sitl.campaign: --resume needs the campaign's --out DIR", file=sys.stderr)
        return 2
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    made = None  # the default --out, made here
    try:
        camp, specs = load_campaign_runs(args.campaign)
        if args.out is None:
            from sitl.swarm import default_out_dir

            args.out = made = default_out_dir(Path("campaigns"))
        res = run_campaign(
            camp,
            args.out,
            workers=args.workers,
            scheduler=args.scheduler,
            resume=args.resume,
            keep_runs=args.keep_runs,
            quiet=args.quiet,
            source=str(args.campaign),
            specs=specs,
        )
    except (CampaignError, RunError) as exc:
        print(f"sitl.campaign: {exc}", file=sys.stderr)
        return 2
    except (OutputError, SchedulerLostError) as exc:
        print(f"sitl.campaign: {exc}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, Interrupted) as exc:
        name = exc.signame if isinstance(exc, Interrupted) else "SIGINT"
        if args.out is not None and (Path(args.out) / "campaign.json").exists():
            where = f"the finished runs are in {args.out}/runs.csv (--resume goes on)"
        else:
            where = "no run had started, and nothing was written"
        print(f"sitl.campaign: interrupted by {name}; {where}", file=sys.stderr)
        return EXIT_SIGNAL[name]
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if made is not None:
            with contextlib.suppress(OSError):
                made.rmdir()  # only when nothing was written in it
    c = res.counts
    if not args.quiet:
        print(
            f"{c.runs} runs: {c.ok} ok, {c.degenerate} degenerate, {c.failed} failed"
            + (f", {c.skipped} already done" if c.skipped else "")
            + f"; {res.wall_s:.1f} s wall; outputs in {res.out_dir}/ ({', '.join(res.files)})"
        )
    return EXIT_FAILED_RUNS if c.failed else 0


if __name__ == "__main__":
    sys.exit(main())
