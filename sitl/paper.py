"""The paper's two simulations with ideal 3D unicycles: `python -m sitl.paper {thm,ss}`.

Bautista and Garcia de Marina, "Distributed 3D Source Seeking via SO(3) Geometric Control of
Robot Swarms": Fig. "thm" (alignment under a bounded unknown rotation of R_d) and Fig. "sim_ss"
(source seeking of a Gaussian field). Each robot is a 3D unicycle at constant speed s,

    R_dot = R hat(omega),   p_dot = s x_B,

integrated by explicit Lie-Euler with the authors' order: R <- R exp(dt hat(omega)), then
p <- p + dt s x_B with the updated R; int(tf / dt) + 1 steps, row k holding the state at t = k dt
and the errors between R(t) and R_d(t). omega is the paper's law (controllers.attitude,
eq: omega_control_know) with the known body roll omega_d^k = (omega_k, 0, 0) of R_d as
feed-forward, either as the paper writes it (`adjoint`) or as its published figures were made
(`body`). Everything is vectorised over robots (and over leading batch axes of swarms).

The library entry point is `run(PaperConfig)`; the CLI `main(argv)` only parses and prints.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from controllers import so3
from controllers.attitude import (
    FEEDFORWARDS,
    gain_k1,
    gain_k2,
    omega_control_with_error,
)
from controllers.fields import GaussianField
from controllers.source_seeking import (
    DegenerateDeploymentError,
    VanishingAscentError,
    ascent_direction,
    basis_from_direction,
    covariance,
    deployment,
    lambda_min,
)
from controllers.unicycle import lie_euler_step
from sitl import memory

log = logging.getLogger(__name__)

WARN_PROJECTION = 1e-6
"""An initial R further than this (largest element) from SO(3) is projected with a warning."""

REFUSE_PROJECTION = 0.1
"""An initial R further than this from SO(3) is refused."""

CSV_COLUMNS = ("p_x", "p_y", "p_z", "R11", "R12", "R13", "R21", "R22", "R23", "R31", "R32", "R33")
"""Required columns of an initial-conditions CSV (R row-major); `robot` may be present too."""

OPTIONAL_COLUMNS = ("robot",)
RECORD_BYTES_PER_ROBOT_STEP = 600
"""What one robot's step costs in memory through the run: about ten recorded floats (80 bytes),
and the same as Python floats (320 bytes) and JSON text (200 bytes) when written out."""


class PaperInputError(ValueError):
    """A user's input to `sitl.paper` that cannot be used; the message says what and where."""


@dataclass(frozen=True, slots=True)
class Scenario:
    """One of the paper's simulations, as docs/paper.md defines it."""

    name: str
    speed_mps: float
    tf_s: float
    omega_k_rps: float
    """Rate of the known body roll of R_d about its own x-axis."""
    omega_m_max_rps: float
    """Bound on the unknown part of R_d's rate, used for k_w = k1 (Prop. 2)."""
    data_file: str
    omega_u_rps: float = 0.0
    """thm: the unknown earth-fixed turn of m_d about e_z."""
    md0: tuple[float, float, float] | None = None
    """thm: the initial desired direction."""
    source_field: GaussianField | None = None
    """ss: the field to seek."""
    mu_star_rad: float = 0.4
    delta_star_rad: float = 0.4


SCENARIOS: dict[str, Scenario] = {
    "thm": Scenario(
        name="thm",
        speed_mps=0.6,
        tf_s=20.0,
        omega_k_rps=math.pi / 2,
        omega_m_max_rps=math.pi / 20,
        omega_u_rps=-math.pi / 20,
        md0=(1.0 / math.sqrt(2.0), 1.0 / math.sqrt(2.0), 0.0),
        data_file="thm_initial.csv",
    ),
    "ss": Scenario(
        name="ss",
        speed_mps=15.0,
        tf_s=15.0,
        omega_k_rps=math.pi,
        omega_m_max_rps=math.pi / 4,
        # (x-50)^2/800 + (y-20)^2/800 + (z-40)^2/1800 = sum (p_k - c_k)^2 / (2 scale_k^2)
        source_field=GaussianField(center_m=(50.0, 20.0, 40.0), scale_m=(20.0, 20.0, 30.0)),
        data_file="ss_initial.csv",
    ),
}


# ---------------------------------------------------------------------------- initial conditions


@dataclass(frozen=True, slots=True)
class InitialConditions:
    """Positions (N, 3) and attitudes (N, 3, 3), R projected onto SO(3)."""

    pos_m: np.ndarray
    R: np.ndarray
    source: str
    max_projection: float
    """Largest element deviation of an input R from its projection."""


def parse_initial_csv(text: str, source: str = "<csv>") -> InitialConditions:
    """Parse `p_x, p_y, p_z, R11 ... R33` rows (one robot a row, a header line first).

    Blank lines and lines starting with '#' are skipped. Raises PaperInputError naming the line
    and the column of the first problem; projects each R onto SO(3), warning (with the largest
    deviation) above WARN_PROJECTION and refusing above REFUSE_PROJECTION.
    """
    header: list[str] | None = None
    index: dict[str, int] = {}
    rows: list[list[float]] = []
    row_lines: list[int] = []
    for line_no, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = [f.strip() for f in next(csv.reader([line]))]
        if header is None:
            header = fields
            for col, name in enumerate(fields, start=1):
                if name not in CSV_COLUMNS and name not in OPTIONAL_COLUMNS:
                    raise PaperInputError(
                        f"{source}: line {line_no}, column {col}: unknown column {name!r} "
                        f"(expected a header of {', '.join(OPTIONAL_COLUMNS + CSV_COLUMNS)})"
                    )
                if name in index:
                    raise PaperInputError(
                        f"{source}: line {line_no}, column {col}: duplicate column {name!r}"
                    )
                index[name] = col - 1
            missing = [c for c in CSV_COLUMNS if c not in index]
            if missing:
                raise PaperInputError(
                    f"{source}: line {line_no}: header lacks column(s) {', '.join(missing)}"
                )
            continue
        if len(fields) != len(header):
            raise PaperInputError(
                f"{source}: line {line_no}: {len(fields)} fields, expected {len(header)} "
                f"({', '.join(header)})"
            )
        values = []
        for name in CSV_COLUMNS:
            col = index[name]
            raw = fields[col]
            try:
                v = float(raw)
            except ValueError:
                raise PaperInputError(
                    f"{source}: line {line_no}, column {col + 1} ({name}): {raw!r} is not a number"
                ) from None
            if not math.isfinite(v):
                raise PaperInputError(
                    f"{source}: line {line_no}, column {col + 1} ({name}): {raw!r} is not finite"
                )
            values.append(v)
        rows.append(values)
        row_lines.append(line_no)
    if header is None:
        raise PaperInputError(f"{source}: empty file (expected a header and one robot a row)")
    if not rows:
        raise PaperInputError(f"{source}: header but no robots")
    data = np.array(rows)
    pos = data[:, :3]
    M = data[:, 3:].reshape(-1, 3, 3)
    R, dev = so3.project_to_so3(M)
    worst = int(np.argmax(dev))
    if dev[worst] > REFUSE_PROJECTION:
        raise PaperInputError(
            f"{source}: line {row_lines[worst]}, columns R11-R33: R is off SO(3) by "
            f"{dev[worst]:.3g} (largest element deviation from the nearest rotation), above the "
            f"{REFUSE_PROJECTION} this tool projects"
        )
    if dev[worst] > WARN_PROJECTION:
        n_proj = int(np.sum(dev > WARN_PROJECTION))
        log.warning(
            "%s: %d attitude(s) projected onto SO(3); largest deviation %.3g at line %d",
            source,
            n_proj,
            dev[worst],
            row_lines[worst],
        )
    return InitialConditions(pos_m=pos, R=R, source=source, max_projection=float(dev[worst]))


def load_initial(scenario: Scenario, path: Path | str | None = None) -> InitialConditions:
    """The CSV at `path`, or the scenario's initial conditions shipped with the package."""
    if path is None:
        ref = resources.files("sitl").joinpath("data").joinpath(scenario.data_file)
        return parse_initial_csv(ref.read_text(encoding="utf-8"), f"sitl/data/{scenario.data_file}")
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise PaperInputError(f"cannot read initial conditions {str(p)!r}: {exc}") from None
    return parse_initial_csv(text, str(p))


# ---------------------------------------------------------------------------- simulation


@dataclass(frozen=True, slots=True)
class Trajectory:
    """What `simulate` recorded. T steps, batch shape (...,), N robots.

    With record=False only the final state is kept (the per-step arrays are None).
    """

    t_s: np.ndarray
    """(T,) time of each row."""
    pos_m: np.ndarray | None
    """(T, ..., N, 3)"""
    mu_rad: np.ndarray | None
    """(T, ..., N) |log(R_d^T R)|"""
    delta_rad: np.ndarray | None
    """(T, ..., N) arccos(x_B . x_Bd)"""
    lambda_min_P_m2: np.ndarray | None
    """(T, ...)"""
    m_d: np.ndarray | None
    """(T, ..., 3) desired direction (first column of R_d)"""
    snapshot_steps: np.ndarray
    R_snapshots: np.ndarray
    """(S, ..., N, 3, 3) attitudes at snapshot_steps."""
    pos_final_m: np.ndarray
    R_final: np.ndarray


def n_steps_for(tf_s: float, dt_s: float) -> int:
    """int(tf / dt) + 1, the authors' step count."""
    return int(tf_s / dt_s) + 1


def thm_desired(scenario: Scenario, t_s: np.ndarray) -> np.ndarray:
    """R_d(t) = exp(hat(omega_u t e_z)) B(m_d0) exp(hat(omega_k t e_x)). (T,) -> (T, 3, 3)."""
    if scenario.md0 is None:
        raise ValueError(f"scenario {scenario.name!r} has no m_d0")
    t = np.asarray(t_s, dtype=float)[:, None]
    left = so3.exp(t * np.array([0.0, 0.0, scenario.omega_u_rps]))
    right = so3.exp(t * np.array([scenario.omega_k_rps, 0.0, 0.0]))
    return left @ basis_from_direction(np.array(scenario.md0)) @ right


def simulate(
    scenario: Scenario,
    pos0_m: np.ndarray,
    R0: np.ndarray,
    *,
    k_w: float,
    feedforward: str = "adjoint",
    dt_s: float = 0.01,
    n_steps: int | None = None,
    record: bool = True,
    n_snapshots: int = 6,
) -> Trajectory:
    """Run one scenario from (..., N, 3) positions and (..., N, 3, 3) attitudes.

    One loop over time; robots (and swarms in the leading axes) are array axes. For `ss` the
    direction m_d is recomputed every step from each swarm's positions and readings (eq: md),
    R_d = B(m_d) exp(hat(omega_k t e_x)); for `thm` R_d(t) is the same for every robot.
    Raises VanishingAscentError if a swarm's L_sigma vanishes.
    """
    if feedforward not in FEEDFORWARDS:
        raise ValueError(f"unknown feedforward {feedforward!r}: expected one of {FEEDFORWARDS}")
    p = np.array(pos0_m, dtype=float)
    R = np.array(R0, dtype=float)
    if p.ndim < 2 or p.shape[-1] != 3 or R.shape != p.shape + (3,):
        raise ValueError(
            f"positions (..., N, 3) and attitudes (..., N, 3, 3) expected, got "
            f"{p.shape} and {R.shape}"
        )
    if n_steps is None:
        n_steps = n_steps_for(scenario.tf_s, dt_s)
    t = np.arange(n_steps) * dt_s
    speed = scenario.speed_mps
    omega_dk = np.array([scenario.omega_k_rps, 0.0, 0.0])
    known = so3.exp(t[:, None] * omega_dk)  # exp(hat(omega_k t e_x)), (T, 3, 3)
    is_thm = scenario.source_field is None
    R_d_all = thm_desired(scenario, t) if is_thm else None
    batch = p.shape[:-2]

    snaps = np.unique(np.linspace(0, n_steps - 1, max(n_snapshots, 1)).round().astype(int))
    snap_of = {int(k): i for i, k in enumerate(snaps)}
    R_snap = np.empty((len(snaps),) + R.shape)
    if record:
        pos_h = np.empty((n_steps,) + p.shape)
        mu_h = np.empty((n_steps,) + p.shape[:-1])
        cos_delta_h = np.empty_like(mu_h)
        md_h = np.empty((n_steps,) + batch + (3,))
    field_fn = scenario.source_field

    for k in range(n_steps):
        if is_thm:
            R_d = R_d_all[k]
            m_d = R_d[:, 0]
        else:
            m_d = ascent_direction(p, field_fn(p))
            R_d = (basis_from_direction(m_d) @ known[k])[..., None, :, :]
        omega, tau_e, _ = omega_control_with_error(R, R_d, k_w, omega_dk, feedforward)
        if record:
            pos_h[k] = p
            mu_h[k] = np.sqrt(np.square(tau_e) @ np.ones(3))
            cos_delta_h[k] = (R[..., None, :, 0] @ m_d[..., None, :, None])[..., 0, 0]
            md_h[k] = m_d
        if k in snap_of:
            R_snap[snap_of[k]] = R
        p, R = lie_euler_step(p, R, omega, speed, dt_s)

    if record:
        delta_h = np.arccos(np.clip(cos_delta_h, -1.0, 1.0))
        lam_h = lambda_min(covariance(deployment(pos_h)))
    return Trajectory(
        t_s=t,
        pos_m=pos_h if record else None,
        mu_rad=mu_h if record else None,
        delta_rad=delta_h if record else None,
        lambda_min_P_m2=lam_h if record else None,
        m_d=md_h if record else None,
        snapshot_steps=snaps,
        R_snapshots=R_snap,
        pos_final_m=p,
        R_final=R,
    )


# ---------------------------------------------------------------------------- run


@dataclass(frozen=True, slots=True)
class PaperConfig:
    """What `python -m sitl.paper` was asked to do."""

    scenario: str
    initial_csv: Path | None = None
    feedforward: str = "adjoint"
    dt_s: float = 0.01
    tf_s: float | None = None
    """None: the scenario's own final time."""
    json_path: Path | None = None
    plot_path: Path | None = None

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise PaperInputError(
                f"unknown scenario {self.scenario!r}: expected one of {', '.join(SCENARIOS)}"
            )
        if self.feedforward not in FEEDFORWARDS:
            raise PaperInputError(
                f"unknown feedforward {self.feedforward!r}: expected one of "
                f"{', '.join(FEEDFORWARDS)}"
            )
        if not (math.isfinite(self.dt_s) and self.dt_s > 0.0):
            raise PaperInputError(f"--dt must be a positive number of seconds, got {self.dt_s}")
        if self.tf_s is not None and not (math.isfinite(self.tf_s) and self.tf_s >= 0.0):
            raise PaperInputError(f"--tf must be a non-negative number of seconds, got {self.tf_s}")
        if self.plot_path is not None:
            from matplotlib.backend_bases import FigureCanvasBase

            kinds = FigureCanvasBase.get_supported_filetypes()
            ext = Path(self.plot_path).suffix.lower().lstrip(".")
            if ext not in kinds:
                raise PaperInputError(
                    f"--plot {str(self.plot_path)!r}: the file name must end in one of "
                    f"{', '.join('.' + k for k in sorted(kinds))}"
                )


@dataclass(frozen=True)
class PaperResult:
    """A finished run: the scenario's constants, its gains and what was recorded."""

    scenario: str
    feedforward: str
    n: int
    dt_s: float
    tf_s: float
    speed_mps: float
    omega_k_rps: float
    omega_m_max_rps: float
    mu_star_rad: float
    delta_star_rad: float
    k_w: float
    k1: float
    k2: float
    D0_m: float
    lambda_min_P0_m2: float
    initial_source: str
    trajectory: Trajectory
    source_m: np.ndarray | None = None
    dist_centroid_m: np.ndarray | None = None
    dist_robot_m: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def to_json_dict(self) -> dict:
        tr = self.trajectory
        out = {
            "scenario": self.scenario,
            "feedforward": self.feedforward,
            "n": self.n,
            "dt_s": self.dt_s,
            "tf_s": self.tf_s,
            "n_steps": int(len(tr.t_s)),
            "speed_mps": self.speed_mps,
            "omega_k_rps": self.omega_k_rps,
            "omega_m_max_rps": self.omega_m_max_rps,
            "mu_star_rad": self.mu_star_rad,
            "delta_star_rad": self.delta_star_rad,
            "k_w": self.k_w,
            "k1": self.k1,
            "k2": self.k2,
            "D0_m": self.D0_m,
            "lambda_min_P0_m2": self.lambda_min_P0_m2,
            "initial": self.initial_source,
            "t_s": tr.t_s.tolist(),
            "delta_rad": tr.delta_rad.tolist(),
            "mu_rad": tr.mu_rad.tolist(),
            "lambda_min_P_m2": tr.lambda_min_P_m2.tolist(),
            "m_d": tr.m_d.tolist(),
            "pos_m": tr.pos_m.tolist(),
        }
        if self.source_m is not None:
            out["source_m"] = self.source_m.tolist()
            out["dist_centroid_m"] = self.dist_centroid_m.tolist()
            out["dist_robot_m"] = self.dist_robot_m.tolist()
        return out


def run(config: PaperConfig) -> PaperResult:
    """Simulate `config`'s scenario, write the JSON and the figure it asks for, return the result.

    Raises PaperInputError (bad CSV), DegenerateDeploymentError (lambda_min(P0) ~ 0: Prop. 3 has
    no finite gain), VanishingAscentError (ss: L_sigma vanished during the run).
    """
    scn = SCENARIOS[config.scenario]
    ic = load_initial(scn, config.initial_csv)
    tf = scn.tf_s if config.tf_s is None else config.tf_s
    x0 = deployment(ic.pos_m)
    try:
        k2, D0, lam0 = gain_k2(scn.speed_mps, x0)
    except DegenerateDeploymentError as exc:
        raise DegenerateDeploymentError(f"{ic.source}: {exc}", exc.lambda_min_m2) from None
    k1 = gain_k1(scn.omega_m_max_rps, scn.mu_star_rad)
    k_w = k1
    n_steps = n_steps_for(tf, config.dt_s)
    why = memory.too_large(n_steps * len(ic.pos_m) * RECORD_BYTES_PER_ROBOT_STEP)
    if why is not None:
        raise PaperInputError(
            f"--tf {tf:g} s at --dt {config.dt_s:g} s is {n_steps} steps of {len(ic.pos_m)} "
            f"robots, which need {why}: a shorter --tf or a longer --dt"
        )
    if k_w * config.dt_s >= 1.0:
        log.warning(
            "k_w dt = %.3g >= 1: explicit Lie-Euler overshoots (theta_k = theta_0 (1 - k_w dt)^k)",
            k_w * config.dt_s,
        )
    tr = simulate(
        scn,
        ic.pos_m,
        ic.R,
        k_w=k_w,
        feedforward=config.feedforward,
        dt_s=config.dt_s,
        n_steps=n_steps,
    )
    source = dist_c = dist_r = None
    if scn.source_field is not None:
        source = np.array(scn.source_field.center_m)
        dist_c = np.linalg.norm(tr.pos_m.mean(axis=-2) - source, axis=-1)
        dist_r = np.linalg.norm(tr.pos_m - source, axis=-1)
    result = PaperResult(
        scenario=scn.name,
        feedforward=config.feedforward,
        n=int(ic.pos_m.shape[0]),
        dt_s=config.dt_s,
        tf_s=float(tf),
        speed_mps=scn.speed_mps,
        omega_k_rps=scn.omega_k_rps,
        omega_m_max_rps=scn.omega_m_max_rps,
        mu_star_rad=scn.mu_star_rad,
        delta_star_rad=scn.delta_star_rad,
        k_w=k_w,
        k1=k1,
        k2=k2,
        D0_m=D0,
        lambda_min_P0_m2=lam0,
        initial_source=ic.source,
        trajectory=tr,
        source_m=source,
        dist_centroid_m=dist_c,
        dist_robot_m=dist_r,
    )
    if config.json_path is not None:
        write_json(result, config.json_path)
    if config.plot_path is not None:
        plot(result, config.plot_path)
    return result


def write_json(result: PaperResult, path: Path | str) -> None:
    p = Path(path)
    try:
        p.write_text(json.dumps(result.to_json_dict(), allow_nan=False), encoding="utf-8")
    except OSError as exc:
        raise PaperInputError(f"cannot write --json {str(p)!r}: {exc}") from None


def entry_time(delta_rad: np.ndarray, t_s: np.ndarray, bound_rad: float) -> np.ndarray:
    """Per robot, the first time from which delta stays <= bound to the end (NaN if never).

    delta_rad (T, N) -> (N,).
    """
    outside = delta_rad > bound_rad
    T = outside.shape[0]
    # index of the last step outside the bound, -1 if none
    rev = outside[::-1]
    last_out = np.where(rev.any(axis=0), T - 1 - np.argmax(rev, axis=0), -1)
    idx = last_out + 1
    return np.where(idx < T, t_s[np.minimum(idx, T - 1)], np.nan)


def summary(result: PaperResult) -> str:
    """A few lines for a human."""
    tr = result.trajectory
    lam = tr.lambda_min_P_m2
    lines = [
        f"{result.scenario}: N = {result.n}, feedforward = {result.feedforward}, "
        f"dt = {result.dt_s:g} s, tf = {result.tf_s:g} s, {len(tr.t_s)} steps "
        f"(initial conditions: {result.initial_source})",
        f"gains: k_w = k1 = {result.k1:.6g} 1/s (Prop. 2); k2 = {result.k2:.6g} 1/s (Prop. 3) "
        f"with D0 = {result.D0_m:.6g} m, lambda_min(P0) = {result.lambda_min_P0_m2:.6g} m^2",
    ]
    te = entry_time(tr.delta_rad, tr.t_s, result.delta_star_rad)
    if np.all(np.isfinite(te)):
        lines.append(
            f"alignment: every delta_i <= delta_star = {result.delta_star_rad:g} rad from "
            f"t = {np.max(te):.2f} s on; final mu max {np.max(tr.mu_rad[-1]):.4g} rad"
        )
    else:
        inside = np.all(tr.delta_rad <= result.delta_star_rad, axis=-1)
        phase = ""
        if inside.any():
            k_in = int(np.argmax(inside))
            k_out = k_in + int(np.argmax(~inside[k_in:])) if not inside[k_in:].all() else None
            phase = f"; all inside from t = {tr.t_s[k_in]:.2f} s" + (
                f" until t = {tr.t_s[k_out]:.2f} s" if k_out is not None else ""
            )
        lines.append(
            f"alignment: {int(np.sum(~np.isfinite(te)))} of {result.n} robots end outside "
            f"delta_star = {result.delta_star_rad:g} rad{phase}; final delta max "
            f"{np.max(tr.delta_rad[-1]):.4g} rad"
        )
    lines.append(
        f"deployment: lambda_min(P) from {lam[0]:.6g} to {lam[-1]:.6g} m^2 "
        f"(min {np.min(lam):.6g} m^2)"
    )
    if result.dist_centroid_m is not None:
        d = result.dist_centroid_m
        i = int(np.argmin(d))
        lines.append(
            f"source: centroid distance {d[0]:.4g} m -> {d[-1]:.4g} m "
            f"(closest {d[i]:.4g} m at t = {tr.t_s[i]:.2f} s)"
        )
    return "\n".join(lines)


# ---------------------------------------------------------------------------- figure


def plot(result: PaperResult, path: Path | str) -> None:
    """Write `figure(result)` to `path`."""
    fig = figure(result)
    try:
        fig.savefig(str(path), dpi=110)
    except OSError as exc:
        raise PaperInputError(f"cannot write --plot {str(path)!r}: {exc}") from None


def figure(result: PaperResult):
    """The paper's figure layout: errors on the left, 3D trajectories with body axes on the right.

    Left, top to bottom: delta_i(t) with delta_star, mu_i(t), lambda_min(P(t)) - lambda_min(P(0)),
    and for ss the distance of the centroid and of each robot to the source. Every legend is
    inside its axes; the 3D view names the source beside its marker.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the 3d projection)

    tr = result.trajectory
    t = tr.t_s
    rows = 4 if result.dist_centroid_m is not None else 3
    fig = Figure(figsize=(13, 2.4 * rows + 1))
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(rows, 2, width_ratios=(1, 1.2))
    colors = [f"C{i % 10}" for i in range(result.n)]

    ax = fig.add_subplot(gs[0, 0])
    for i in range(result.n):
        ax.plot(t, tr.delta_rad[:, i], color=colors[i], lw=1)
    ax.axhline(result.delta_star_rad, color="k", ls="--", lw=1, label=r"$\delta^*$")
    ax.set_ylabel(r"$\delta_i$ [rad]")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)

    ax = fig.add_subplot(gs[1, 0])
    for i in range(result.n):
        ax.plot(t, tr.mu_rad[:, i], color=colors[i], lw=1)
    ax.axhline(result.mu_star_rad, color="k", ls=":", lw=1, label=r"$\mu^*$")
    ax.set_ylabel(r"$\mu_i$ [rad]")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)

    ax = fig.add_subplot(gs[2, 0])
    ax.plot(t, tr.lambda_min_P_m2 - tr.lambda_min_P_m2[0], color="k", lw=1)
    ax.set_ylabel(r"$\Delta\lambda_{min}(P)$ [m$^2$]")
    ax.grid(alpha=0.3)

    if result.dist_centroid_m is not None:
        ax = fig.add_subplot(gs[3, 0])
        for i in range(result.n):
            ax.plot(t, result.dist_robot_m[:, i], color=colors[i], lw=0.8, alpha=0.6)
        ax.plot(t, result.dist_centroid_m, color="k", lw=1.5, label="centroid")
        ax.set_ylabel("distance to source [m]")
        ax.legend(loc="upper right")
        ax.grid(alpha=0.3)
    ax.set_xlabel("t [s]")

    ax3 = fig.add_subplot(gs[:, 1], projection="3d")
    pos = tr.pos_m
    for i in range(result.n):
        ax3.plot(pos[:, i, 0], pos[:, i, 1], pos[:, i, 2], color=colors[i], lw=1)
        ax3.scatter(*pos[0, i], color=colors[i], marker="o", s=12)
    extent = float(np.max(np.ptp(pos.reshape(-1, 3), axis=0))) or 1.0
    if result.source_m is not None:
        ax3.scatter(*result.source_m, color="r", marker="*", s=150, label="source")
        ax3.text(*result.source_m, "  source", color="r")  # a 3D legend falls outside the box
    L = 0.06 * extent
    axis_colors = ("r", "g", "b")
    for s, k in enumerate(tr.snapshot_steps):
        p = pos[k]
        for a in range(3):
            d = tr.R_snapshots[s][:, :, a]
            ax3.quiver(
                p[:, 0], p[:, 1], p[:, 2], d[:, 0], d[:, 1], d[:, 2],
                length=L, color=axis_colors[a], lw=0.8,
            )  # fmt: skip
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.set_title(
        f"{result.scenario}, feedforward = {result.feedforward}, "
        f"$k_w$ = {result.k_w:.3g} 1/s (body axes x r, y g, z b)"
    )
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------- CLI


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m sitl.paper",
        description="Reproduce the paper's simulations (ideal 3D unicycles, no JSBSim).",
    )
    ap.add_argument(
        "scenario", choices=sorted(SCENARIOS), help="thm (Fig. thm) or ss (Fig. sim_ss)"
    )
    ap.add_argument(
        "--initial",
        type=Path,
        default=None,
        metavar="CSV",
        help="initial conditions: p_x,p_y,p_z,R11..R33 per robot (default: shipped)",
    )
    ap.add_argument(
        "--feedforward",
        choices=FEEDFORWARDS,
        default="adjoint",
        help="adjoint: the paper's equation (default); body: as its figures were made",
    )
    ap.add_argument(
        "--dt", type=float, default=0.01, metavar="S", help="time step, s (default 0.01)"
    )
    ap.add_argument(
        "--tf", type=float, default=None, metavar="S", help="final time, s (default: thm 20, ss 15)"
    )
    ap.add_argument(
        "--json",
        type=Path,
        default=None,
        metavar="OUT",
        help="write the run as JSON (default: not written)",
    )
    ap.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="OUT.png",
        help="draw the figure (default: not drawn)",
    )
    return ap  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Parse argv into a PaperConfig, run it, print a summary. 0 on success, 2 on a user error."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # argparse already printed its message
        return int(exc.code) if isinstance(exc.code, int) else 2
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("sitl.paper: warning: %(message)s"))
    handler.setLevel(logging.WARNING)
    log.addHandler(handler)
    try:
        config = PaperConfig(
            scenario=args.scenario,
            initial_csv=args.initial,
            feedforward=args.feedforward,
            dt_s=args.dt,
            tf_s=args.tf,
            json_path=args.json,
            plot_path=args.plot,
        )
        result = run(config)
    except (PaperInputError, DegenerateDeploymentError, VanishingAscentError) as exc:
        print(f"sitl.paper: error: {exc}", file=sys.stderr)
        return 2
    finally:
        log.removeHandler(handler)
    print(summary(result))
    if config.json_path is not None:
        print(f"wrote {config.json_path}")
    if config.plot_path is not None:
        print(f"wrote {config.plot_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
