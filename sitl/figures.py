"""A run's figures, drawn from its series (series.npz) and its summary (summary.json) alone.

Two sheets, each a figure of its own or together the run's figure set (swarm.png):

- `swarm` (the law, as the paper draws it): (a) the 3D trajectories with the vertical
  exaggeration stated, (b) the top view over the field's contours, (c) the side view (height
  against the horizontal distance to the source), (d) the distances to the source, (e) delta_i,
  (f) mu_i, (g) lambda_min(P(t)) - lambda_min(P(0)), (h) the closest distance between two
  aircraft against the separation minimum; a consensus run adds (i) the m_d spread between
  aircraft and (j) the graph's connected share and the aircraft holding their course, each over
  windows of WINDOW_S, and with one bridge per aircraft (k) each node's neighbour count and the
  fewest aircraft any node's estimate reaches;
- `fixed_wing` (what a UAV reviewer asks for): the commanded body rates p, q, r with the
  conversion's rate limits, thrust with its stops, the bank command with the bank limit, the
  airspeed with its command and the underspeed protection's v_min, the angle of attack with the
  airframe's limit, the height with the floor (min_height_m) and the source's height.

Every time axis marks the run's events (the reach, kills, link outages, takeovers) and shades
the orbit after the reach apart from the approach. A panel whose arrays a series lacks (an older
run, a run of another estimator) is left out, and the others close up: no empty cells. The
limits are the airframe catalogue's (controllers.airframes, controllers.guidance) for the
summary's airframe and airspeed, and the scenario's (summary.json's "scenario"). Labels are
mathtext, as sitl.paper's; every layout is matplotlib's own (layout="constrained").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sitl.outputs import PLOT_FORMATS, OutputError, atomic_write

SHEETS = ("swarm", "fixed_wing")
"""The sheets, by name; "all" (the run's figure set) draws both, one above the other."""
SWARM_PANELS = ("3d", "top", "side", "distance", "delta", "mu", "lambda", "separation")
CONSENSUS_PANELS = ("spread", "graph")
"""The panels a series of estimator "consensus" adds to the swarm sheet."""
NODE_PANELS = ("neighbours",)
"""The panel a series of per-aircraft bridges adds after them: each node's neighbour count and
the aircraft its estimate reaches."""
FIXED_WING_PANELS = ("roll_rate", "pitch_rate", "yaw_rate", "thrust", "bank", "airspeed",
                     "alpha", "height")  # fmt: skip
PANELS = SWARM_PANELS + FIXED_WING_PANELS
"""Every panel of a central run's figure set, in reading order (each axes carries its name as
its label)."""
WINDOW_S = 5.0
"""The consensus panels' window: each point is the median (spread) or the share (graph) over
this much of the run."""
FONT_PT = 9
ORBIT_COLOR = "0.9"


@dataclass(frozen=True)
class RunContext:
    """What the figures need besides the series, from the summary and the airframe catalogue."""

    source_ned_m: np.ndarray
    field_scale_m: tuple | None = None
    delta_star_rad: float = float("nan")
    mu_star_rad: float | None = None
    reach_radius_m: float | None = None
    t_reach_s: float | None = None
    t_reach_unicycle_s: float | None = None
    title: str = ""
    rate_max_frd_rps: tuple | None = None
    bank_max_rad: float | None = None
    airspeed_cmd_mps: float | None = None
    v_min_mps: float | None = None
    alpha_limit_rad: float | None = None
    alpha_max_flown_rad: float | None = None
    min_height_m: float | None = None
    separation_m: float | None = None  # the minimum the closest distance is drawn against
    separation_term_on: bool = True
    wind_ned_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    events: tuple = ()  # (t0_s, t1_s or None, label): a kill, a takeover, a link outage

    def field(self, pts_ned_m: np.ndarray) -> np.ndarray | None:
        """The Gaussian field (peak 1) at points (..., 3), or None without its scales."""
        if self.field_scale_m is None:
            return None
        d = (np.asarray(pts_ned_m, float) - self.source_ned_m) / np.asarray(self.field_scale_m)
        return np.exp(-0.5 * np.sum(d * d, axis=-1))


def _num(x) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def run_title(summary: dict, run_name: str = "") -> str:
    """The run's settings in one line: aircraft, airframe, model, autopilot, estimator, ascent,
    seed, wind, turbulence, faults, run."""
    sc = summary.get("scenario") or {}
    get = lambda k, d="?": summary.get(k, sc.get(k, d))  # noqa: E731
    wind = np.asarray(sc.get("wind_ned_mps") or (0.0, 0.0, 0.0), float)
    faults = [*(sc.get("kills") or ()), *(sc.get("link_outages") or ())]
    parts = [
        f"{get('n')} x {get('airframe')}, {get('model')}, {get('autopilot')}",
        f"estimator {get('estimator', 'central')}",
        f"ascent {get('ascent_requested', sc.get('ascent', '?'))}",
        f"seed {get('seed')}",
        f"wind {float(np.linalg.norm(wind)):.3g} m/s, turbulence {sc.get('turbulence', 'none')}",
        "faults " + (", ".join(faults) if faults else "none"),
    ]
    if run_name:
        parts.append(f"run {run_name}")
    return "; ".join(parts)


def _events(summary: dict) -> tuple:
    sc = summary.get("scenario") or {}
    out = []
    for k in sc.get("kills") or ():
        sysid, _, t = str(k).partition("@")
        if (t0 := _num(t)) is not None:
            out.append((t0, None, f"kill {sysid}"))
    for o in sc.get("link_outages") or ():
        sysid, _, span = str(o).partition("@")
        a, _, b = span.partition("-")
        if (t0 := _num(a)) is not None:
            out.append((t0, _num(b), f"outage {sysid}"))
    for sysid, t in (summary.get("taken_over_by_pilot") or {}).items():
        if (t0 := _num(t)) is not None:
            out.append((t0, None, f"takeover {sysid}"))
    return tuple(sorted(out))


def context_from_summary(summary: dict, run_name: str = "") -> RunContext:
    """The figures' context from a run's summary (summary.json); the limits from the airframe
    catalogue for its airframe and airspeed (none drawn for an airframe the catalogue lacks)."""
    sc = summary.get("scenario") or {}
    src = np.asarray(summary.get("source_ned_m") or sc.get("source_ned_m") or (0, 0, 0), float)
    scale = sc.get("field_scale_m")
    airspeed = _num(summary.get("airspeed_mps", sc.get("airspeed_mps")))
    limits: dict = {}
    try:
        from controllers import guidance
        from controllers.airframes import load_airframe

        af = load_airframe(str(summary.get("airframe", sc.get("airframe"))))
        cl = guidance.conversion_limits(af)
        limits = dict(rate_max_frd_rps=tuple(cl.max_rate_frd_rps), bank_max_rad=cl.phi_max_rad,
                      alpha_limit_rad=af.alpha_limit_rad)  # fmt: skip
        if airspeed is not None:
            limits["v_min_mps"] = guidance.energy_settings(af, airspeed)["v_min_mps"]
    except Exception:  # noqa: BLE001 - an airframe this catalogue lacks: no limit lines
        limits = {}
    alpha_flown = _num(summary.get("alpha_max_deg"))
    return RunContext(
        source_ned_m=src,
        field_scale_m=tuple(float(x) for x in np.broadcast_to(scale, 3)) if scale else None,
        delta_star_rad=_num(summary.get("delta_star_rad", sc.get("mu_star_rad"))) or float("nan"),
        mu_star_rad=_num(sc.get("mu_star_rad", summary.get("delta_star_rad"))),
        reach_radius_m=_num(summary.get("reach_radius_m")),
        t_reach_s=_num(summary.get("t_reach_s")),
        t_reach_unicycle_s=_num(summary.get("t_reach_unicycle_s")),
        title=run_title(summary, run_name),
        airspeed_cmd_mps=airspeed,
        alpha_max_flown_rad=None if alpha_flown is None else math.radians(alpha_flown),
        min_height_m=_num(sc.get("min_height_m")),
        separation_m=_num(summary.get("separation_reference_m", summary.get("separation_m"))),
        separation_term_on=(_num(summary.get("separation_m")) or 0.0) > 0.0,
        wind_ned_mps=np.asarray(sc.get("wind_ned_mps") or (0.0, 0.0, 0.0), float),
        events=_events(summary),
        **limits,
    )


# ------------------------------------------------------------------------------------ layout


def _mosaic(names: list[str], ncols: int) -> list[list[str]]:
    """The panels in reading order on as few rows of at most `ncols` as they need, the rows as
    even as can be (the shorter ones first, so that the first panels, the 3D and the top view,
    are the widest); each row's panels share the width (a grid of the lcm of the rows' lengths
    in columns), so that no cell is empty."""
    k = len(names)
    if k == 0:
        return []
    rows = -(-k // ncols)
    base, extra = divmod(k, rows)
    sizes = [base] * (rows - extra) + [base + 1] * extra
    out, i = [], 0
    for size in sizes:
        out.append(names[i : i + size])
        i += size
    width = math.lcm(*sizes)
    return [[n for n in r for _ in range(width // len(r))] for r in out]


WIDTH = {"3d": 1.35}
"""A panel's width in its row against the others' 1 (the 3D box needs room for its three axes)."""


def _grid(fig, names: list[str], ncols: int) -> dict:
    """The panels laid out as `_mosaic` says, each row a subfigure of its own (so that one
    row's colour bar or 3D box does not squeeze the columns of another): {name: axes}."""
    rows = [list(dict.fromkeys(r)) for r in _mosaic(names, ncols)]
    subs = fig.subfigures(len(rows), 1, squeeze=False)[:, 0] if len(rows) > 1 else [fig]
    axes: dict = {}
    for sub, row in zip(subs, rows, strict=True):
        kw = {"3d": {"projection": "3d"}} if "3d" in row else None
        widths = [WIDTH.get(n, 1.0) for n in row]
        axes.update(sub.subplot_mosaic([row], per_subplot_kw=kw, width_ratios=widths))
    return axes


def _letters(names: list[str], start: int = 0) -> dict[str, str]:
    return {n: f"({chr(ord('a') + start + i)})" for i, n in enumerate(names)}


def _has(series: dict, *keys: str) -> bool:
    return all(k in series and np.size(series[k]) > 0 for k in keys)


def swarm_panels(series: dict) -> list[str]:
    """The swarm sheet's panels this series can draw, in reading order."""
    need = dict(
        top=("pos_ned_m",), side=("pos_ned_m",), distance=("dist_source_m",),
        delta=("delta_rad",), mu=("mu_rad",), lambda_=("lambda_min_P_m2",),
        separation=("closest_distance_m",), spread=("m_d_spread_rad",), graph=("graph_connected",),
        neighbours=("neighbours",),
    )  # fmt: skip
    names = ["3d"] if _has(series, "pos_ned_m") else []
    for n in (*SWARM_PANELS[1:], *CONSENSUS_PANELS, *NODE_PANELS):
        if _has(series, *need["lambda_" if n == "lambda" else n]):
            names.append(n)
    return names


def fixed_wing_panels(series: dict) -> list[str]:
    """The fixed-wing sheet's panels this series can draw, in reading order."""
    need = dict(
        roll_rate=("rate_sp_frd_rps",), pitch_rate=("rate_sp_frd_rps",),
        yaw_rate=("rate_sp_frd_rps",), thrust=("thrust_sp",), bank=("bank_cmd_rad",),
        airspeed=("airspeed_mps",), alpha=("R_ned_frd", "vel_ned_mps"), height=("pos_ned_m",),
    )  # fmt: skip
    return [n for n in FIXED_WING_PANELS if _has(series, *need[n]) or
            (n == "alpha" and _has(series, "alpha_rad"))]  # fmt: skip


# ------------------------------------------------------------------------------------ helpers


def _live(series: dict, key: str) -> np.ndarray:
    x = np.asarray(series[key], float)
    if "live" in series and np.shape(series["live"]) == x.shape[:2]:
        live = np.asarray(series["live"], bool)
        x = np.where(live.reshape(live.shape + (1,) * (x.ndim - 2)), x, np.nan)
    return x


def _commanded(series: dict, key: str) -> np.ndarray:
    x = np.asarray(series[key], float)
    if "commanded" in series and np.shape(series["commanded"]) == x.shape[:2]:
        cmd = np.asarray(series["commanded"], bool)
        x = np.where(cmd.reshape(cmd.shape + (1,) * (x.ndim - 2)), x, np.nan)
    return x


def _band(t, x, ax, color, label):
    """The median over aircraft and the min-max band of x (time, aircraft)."""
    have = np.any(np.isfinite(x), axis=1)
    med, lo, hi = (np.full(len(t), np.nan) for _ in range(3))
    if have.any():
        med[have] = np.nanmedian(x[have], axis=1)
        lo[have], hi[have] = np.nanmin(x[have], axis=1), np.nanmax(x[have], axis=1)
    ax.fill_between(t, lo, hi, color=color, alpha=0.25, lw=0, label="min-max")
    ax.plot(t, med, color=color, lw=1.2, label=label)


def _marks(ax, t, ctx: RunContext, legend: bool = False) -> None:
    """The orbit after the reach shaded, the reach and the events as vertical lines."""
    if ctx.t_reach_s is not None and len(t):
        ax.axvspan(ctx.t_reach_s, float(t[-1]), color=ORBIT_COLOR, lw=0, zorder=0,
                   label="orbit (after the reach)" if legend else None)  # fmt: skip
        ax.axvline(ctx.t_reach_s, color="g", ls="-.", lw=1.0,
                   label=f"reach, {ctx.t_reach_s:.1f} s" if legend else None)  # fmt: skip
    for t0, t1, label in ctx.events:
        if t1 is not None:
            ax.axvspan(t0, t1, color="tab:orange", alpha=0.25, lw=0,
                       label=label if legend else None)  # fmt: skip
        else:
            ax.axvline(t0, color="tab:red" if label.startswith("kill") else "tab:purple",
                       ls=":", lw=1.2, label=label if legend else None)  # fmt: skip
    if len(t):
        ax.set_xlim(float(t[0]), float(t[-1]))


def _hlimits(ax, values, label, color="k", ls="--") -> None:
    for i, v in enumerate(values):
        if v is not None and math.isfinite(v):
            ax.axhline(v, color=color, ls=ls, lw=1.0, label=label if i == 0 else None)


def _windowed(t: np.ndarray, x: np.ndarray, how: str, window_s: float = WINDOW_S):
    """x (time,) over consecutive windows of window_s: (window centres, the median, or the share
    of True for how="share")."""
    if not len(t):
        return np.zeros(0), np.zeros(0)
    k = np.floor((t - t[0]) / window_s).astype(int)
    centres, vals = [], []
    for w in np.unique(k):
        sel = k == w
        xs = x[sel]
        if how == "share":
            vals.append(float(np.mean(xs)))
        else:
            xs = xs[np.isfinite(xs)]
            vals.append(float(np.median(xs)) if xs.size else np.nan)
        centres.append(t[0] + (w + 0.5) * window_s)
    return np.asarray(centres), np.asarray(vals)


def alpha_estimate_rad(series: dict, wind_ned_mps) -> np.ndarray:
    """The angle of attack, from the series' `alpha_rad` when it has one, else estimated as the
    conversion does (controllers.fixed_wing.FixedWingLimits.alpha_max_rad): atan2(w, u) with
    (u, v, w) = R^T (v_ned - wind), the scenario's mean wind (turbulence reads as alpha)."""
    if "alpha_rad" in series:
        return np.asarray(series["alpha_rad"], float)
    R = np.asarray(series["R_ned_frd"], float)
    v_air = np.asarray(series["vel_ned_mps"], float) - np.asarray(wind_ned_mps, float)
    v_frd = np.einsum("...ji,...j->...i", R, v_air)
    return np.arctan2(v_frd[..., 2], v_frd[..., 0])


# ------------------------------------------------------------------------------------ sheets


def draw_swarm_sheet(fig, series: dict, ctx: RunContext, baseline: dict | None = None,
                     start: int = 0) -> dict:  # fmt: skip
    """The swarm sheet into `fig` (a Figure or a SubFigure): {panel name: axes}."""
    names = swarm_panels(series)
    if not names:
        raise ValueError("the series has none of the arrays of the swarm sheet (pos_ned_m, ...)")
    axes = _grid(fig, names, 4)
    letter = _letters(names, start)
    t = np.asarray(series["t_s"], float)
    n = np.shape(series["pos_ned_m"])[1] if "pos_ned_m" in series else 0
    colors = [f"C{i % 10}" for i in range(n)]
    src = ctx.source_ned_m
    for name, ax in axes.items():
        ax.set_label(name)
    pos = _live(series, "pos_ned_m") if "pos_ned_m" in series else None

    if "3d" in axes:
        ax = axes["3d"]
        pts = np.concatenate([pos.reshape(-1, 3), src[None]])
        lo, hi = np.nanmin(pts, axis=0), np.nanmax(pts, axis=0)
        ext = np.maximum(hi - lo, 1.0)
        horiz = max(ext[0], ext[1])
        exag = max(1, int(round(0.4 * horiz / ext[2])))
        for i in range(n):
            ax.plot(pos[:, i, 1], pos[:, i, 0], -pos[:, i, 2], lw=0.7, color=colors[i])
        ax.scatter(pos[0, :, 1], pos[0, :, 0], -pos[0, :, 2], s=6, color=colors[:n])
        ax.scatter(src[1], src[0], -src[2], marker="*", s=120, color="red")
        ax.set_box_aspect((ext[1], ext[0], ext[2] * exag), zoom=0.85)
        ax.set_xlabel(r"$e$ [m]", labelpad=-2)
        ax.set_ylabel(r"$n$ [m]", labelpad=-2)
        ax.set_zlabel(r"$h$ [m]", labelpad=-2)
        from matplotlib.ticker import MaxNLocator

        for a in (ax.xaxis, ax.yaxis, ax.zaxis):
            a.set_major_locator(MaxNLocator(4))
        ax.tick_params(labelsize=FONT_PT - 2, pad=0)
        ax.set_title(f"{letter['3d']} trajectories, vertical x{exag}", fontsize=FONT_PT + 1)

    if "top" in axes:
        ax = axes["top"]
        pad = 200.0
        pts = np.concatenate([pos.reshape(-1, 3), src[None]])
        lo, hi = np.nanmin(pts, axis=0) - pad, np.nanmax(pts, axis=0) + pad
        gn, ge = np.meshgrid(np.linspace(lo[0], hi[0], 80), np.linspace(lo[1], hi[1], 80))
        sig = ctx.field(np.stack([gn, ge, np.full_like(gn, src[2])], axis=-1))
        if sig is not None:
            cs = ax.contourf(ge, gn, sig, levels=10, cmap="viridis", alpha=0.45)
            cb = fig.colorbar(cs, ax=ax, shrink=0.9, pad=0.01)
            cb.set_label(r"$\sigma$ at the source's height", fontsize=FONT_PT)
            cb.ax.tick_params(labelsize=FONT_PT - 1)
        for i in range(n):
            ax.plot(pos[:, i, 1], pos[:, i, 0], lw=0.7, color=colors[i])
        if ctx.reach_radius_m:
            a = np.linspace(0.0, 2.0 * np.pi, 200)
            r = ctx.reach_radius_m
            ax.plot(src[1] + r * np.sin(a), src[0] + r * np.cos(a), "r--", lw=1,
                    label=f"reach radius {r:.0f} m")  # fmt: skip
        ax.plot(src[1], src[0], "r*", ms=10, label="source")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(r"east $e$ [m]")
        ax.set_ylabel(r"north $n$ [m]")
        ax.legend(loc="best", fontsize=FONT_PT - 1)
        ax.set_title(f"{letter['top']} top view", fontsize=FONT_PT + 1)

    if "side" in axes:
        ax = axes["side"]
        horiz = np.hypot(pos[..., 0] - src[0], pos[..., 1] - src[1])
        for i in range(n):
            ax.plot(horiz[:, i], -pos[:, i, 2], lw=0.7, color=colors[i])
        ax.plot([0.0], [-src[2]], "r*", ms=10, label="source")
        if ctx.min_height_m is not None:
            ax.axhline(ctx.min_height_m, color="k", ls="--", lw=1, label="height floor")
        ax.set_xlabel(r"horizontal distance to the source [m]")
        ax.set_ylabel(r"height $h$ [m]")
        ax.legend(loc="best", fontsize=FONT_PT - 1)
        ax.set_title(f"{letter['side']} side view", fontsize=FONT_PT + 1)

    over_time = ("distance", "delta", "mu", "lambda", "separation", "spread", "graph", "neighbours")
    timed = [k for k in over_time if k in axes]
    if "distance" in axes:
        ax = axes["distance"]
        d = _live(series, "dist_source_m")
        for i in range(n):
            ax.plot(t, d[:, i], lw=0.5, alpha=0.6, color=colors[i])
        if "dist_centroid_m" in series:
            ax.plot(t, series["dist_centroid_m"], color="k", lw=1.5, label="centroid")
        if baseline is not None:
            ax.plot(baseline["t_s"], baseline["dist_centroid_m"], color="k", ls=":", lw=1.5,
                    label="centroid, ideal unicycles")  # fmt: skip
        elif ctx.t_reach_unicycle_s is not None:
            ax.axvline(ctx.t_reach_unicycle_s, color="k", ls=":", lw=1.2,
                       label=f"ideal unicycles' reach, {ctx.t_reach_unicycle_s:.1f} s")  # fmt: skip
        if ctx.reach_radius_m:
            ax.axhline(ctx.reach_radius_m, color="r", ls="--", lw=1, label="reach radius")
        ax.set_yscale("log")
        ax.set_ylabel(r"$\|p_i - p_\sigma\|$ [m]")
        _marks(ax, t, ctx, legend=True)
        ax.legend(loc="lower left", fontsize=FONT_PT - 2)
        ax.set_title(f"{letter['distance']} distance to the source", fontsize=FONT_PT + 1)
    if "delta" in axes:
        ax = axes["delta"]
        _band(t, _live(series, "delta_rad"), ax, "C0", "median")
        ax.axhline(ctx.delta_star_rad, color="k", ls="--", lw=1, label=r"$\delta^*$")
        _marks(ax, t, ctx)
        ax.set_ylabel(r"$\delta_i$ [rad]")
        ax.legend(loc="upper right", fontsize=FONT_PT - 2)
        ax.set_title(f"{letter['delta']} alignment error", fontsize=FONT_PT + 1)
    if "mu" in axes:
        ax = axes["mu"]
        mu = _commanded(series, "mu_rad")
        for i in range(n):
            ax.plot(t, mu[:, i], lw=0.5, color=colors[i])
        if ctx.mu_star_rad is not None:
            ax.axhline(ctx.mu_star_rad, color="k", ls=":", lw=1, label=r"$\mu^*$")
            ax.legend(loc="upper right", fontsize=FONT_PT - 2)
        _marks(ax, t, ctx)
        ax.set_ylabel(r"$\mu_i$ [rad]")
        ax.set_title(f"{letter['mu']} attitude error", fontsize=FONT_PT + 1)
    if "lambda" in axes:
        ax = axes["lambda"]
        lam = np.asarray(series["lambda_min_P_m2"], float)
        ok = np.flatnonzero(np.isfinite(lam))
        ax.plot(t, lam - (lam[ok[0]] if ok.size else 0.0), color="k", lw=1)
        _marks(ax, t, ctx)
        ax.set_ylabel(r"$\lambda_{min}(P(t)) - \lambda_{min}(P(0))$ [m$^2$]")
        ax.set_title(f"{letter['lambda']} smallest spread of the deployment",
                     fontsize=FONT_PT + 1)  # fmt: skip
    if "separation" in axes:
        ax = axes["separation"]
        d = np.asarray(series["closest_distance_m"], float)
        ax.plot(t, d, color="k", lw=1, label="closest pair")
        if ctx.separation_m:
            what = "separation minimum" if ctx.separation_term_on else "minimum (term off)"
            ax.axhline(ctx.separation_m, color="r", ls="--", lw=1,
                       label=f"{what}, {ctx.separation_m:g} m")  # fmt: skip
        if np.any(np.isfinite(d) & (d > 0)):
            k = int(np.nanargmin(np.where(d > 0, d, np.nan)))
            ax.plot(t[k], d[k], "rv", ms=6, label=f"closest, {d[k]:.1f} m at {t[k]:.1f} s")
            ax.set_yscale("log")  # the pass near the minimum, and the spread far above it
        _marks(ax, t, ctx)
        ax.set_ylabel(r"$\min_{i \neq j} \|p_i - p_j\|$ [m]")
        ax.legend(loc="upper right", fontsize=FONT_PT - 2)
        ax.set_title(f"{letter['separation']} closest approach", fontsize=FONT_PT + 1)
    if "spread" in axes:
        ax = axes["spread"]
        tc, med = _windowed(t, np.asarray(series["m_d_spread_rad"], float), "median")
        ax.step(tc, np.degrees(med), where="mid", color="C3", lw=1.2,
                label=f"median over {WINDOW_S:g} s")  # fmt: skip
        _marks(ax, t, ctx)
        ax.set_ylabel(r"$\max_{i,j} \angle(m_{d,i}, m_{d,j})$ [deg]")
        ax.legend(loc="upper right", fontsize=FONT_PT - 2)
        ax.set_title(f"{letter['spread']} $m_d$ spread between aircraft", fontsize=FONT_PT + 1)
    if "graph" in axes:
        ax = axes["graph"]
        tc, conn = _windowed(t, np.asarray(series["graph_connected"], float), "share")
        ax.step(tc, conn, where="mid", color="k", lw=1.2, label="graph connected")
        if _has(series, "hold_each", "commanded"):
            cmd = np.asarray(series["commanded"], bool)
            held = np.asarray(series["hold_each"], bool) & cmd
            share = held.sum(axis=1) / np.maximum(cmd.sum(axis=1), 1)
            tc, hs = _windowed(t, share, "share")
            ax.step(tc, hs, where="mid", color="C1", lw=1.2, label="aircraft holding course")
        _marks(ax, t, ctx)
        ax.set_ylim(-0.03, 1.03)
        ax.set_ylabel(f"share of {WINDOW_S:g} s window")
        ax.legend(loc="center right", fontsize=FONT_PT - 2)
        ax.set_title(f"{letter['graph']} communication graph", fontsize=FONT_PT + 1)
    if "neighbours" in axes:
        ax = axes["neighbours"]
        nb = np.asarray(series["neighbours"], float)
        for i in range(nb.shape[1]):
            ax.plot(t, nb[:, i], lw=0.6, alpha=0.7, color=f"C{i % 10}")
        if _has(series, "reach"):
            reach = np.asarray(series["reach"], float)
            ax.plot(t, reach.min(axis=1), color="k", lw=1.2, ls="--", label="fewest reached")
            ax.legend(loc="lower right", fontsize=FONT_PT - 2)
        _marks(ax, t, ctx)
        ax.set_ylabel("nodes heard last exchange")
        ax.set_title(f"{letter['neighbours']} each node's neighbours", fontsize=FONT_PT + 1)
    for k in timed:
        axes[k].set_xlabel(r"$t$ [s]")
    for ax in axes.values():
        if getattr(ax, "name", "") != "3d":
            ax.tick_params(labelsize=FONT_PT - 1)
            ax.grid(alpha=0.3)
    return {k: axes[k] for k in names}


def draw_fixed_wing_sheet(fig, series: dict, ctx: RunContext, start: int = 0) -> dict:
    """The fixed-wing sheet into `fig` (a Figure or a SubFigure): {panel name: axes}."""
    names = fixed_wing_panels(series)
    if not names:
        raise ValueError("the series has none of the arrays of the fixed-wing sheet")
    axes = _grid(fig, names, 4)
    letter = _letters(names, start)
    t = np.asarray(series["t_s"], float)
    for name, ax in axes.items():
        ax.set_label(name)

    def lines(ax, x, scale=1.0):
        for i in range(x.shape[1]):
            ax.plot(t, x[:, i] * scale, lw=0.5, color=f"C{i % 10}")

    rates = ctx.rate_max_frd_rps or (None, None, None)
    for k, (name, sym) in enumerate((("roll_rate", "p"), ("pitch_rate", "q"), ("yaw_rate", "r"))):
        if name not in axes:
            continue
        ax = axes[name]
        lines(ax, _commanded(series, "rate_sp_frd_rps")[..., k], 180.0 / math.pi)
        lim = rates[k]
        if lim is not None:
            _hlimits(ax, (math.degrees(lim), -math.degrees(lim)), "rate limit")
        ax.set_ylabel(rf"commanded ${sym}$ [deg/s]")
        ax.set_title(f"{letter[name]} {name.replace('_', ' ')} setpoint", fontsize=FONT_PT + 1)
    if "thrust" in axes:
        ax = axes["thrust"]
        lines(ax, _commanded(series, "thrust_sp"))
        _hlimits(ax, (0.0, 1.0), "stops")
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel(r"thrust $T$ [0-1]")
        ax.set_title(f"{letter['thrust']} thrust setpoint", fontsize=FONT_PT + 1)
    if "bank" in axes:
        ax = axes["bank"]
        lines(ax, _commanded(series, "bank_cmd_rad"), 180.0 / math.pi)
        if ctx.bank_max_rad is not None:
            b = math.degrees(ctx.bank_max_rad)
            _hlimits(ax, (b, -b), r"bank limit $\phi_{max}$")
        ax.set_ylabel(r"commanded $\phi$ [deg]")
        ax.set_title(f"{letter['bank']} bank command", fontsize=FONT_PT + 1)
    if "airspeed" in axes:
        ax = axes["airspeed"]
        lines(ax, _live(series, "airspeed_mps"))
        if ctx.airspeed_cmd_mps is not None:
            _hlimits(ax, (ctx.airspeed_cmd_mps,), "commanded", color="0.3", ls="-.")
        if ctx.v_min_mps is not None:
            _hlimits(ax, (ctx.v_min_mps,), r"$v_{min}$")
        ax.set_ylabel(r"airspeed $V_a$ [m/s]")
        ax.set_title(f"{letter['airspeed']} airspeed", fontsize=FONT_PT + 1)
    if "alpha" in axes:
        ax = axes["alpha"]
        measured = "alpha_rad" in series
        alpha = alpha_estimate_rad(series, ctx.wind_ned_mps)
        if "live" in series and np.shape(series["live"]) == alpha.shape:
            alpha = np.where(np.asarray(series["live"], bool), alpha, np.nan)
        lines(ax, alpha, 180.0 / math.pi)
        if ctx.alpha_limit_rad is not None:
            _hlimits(ax, (math.degrees(ctx.alpha_limit_rad),), r"$\alpha$ limit")
        if ctx.alpha_max_flown_rad is not None:
            _hlimits(ax, (math.degrees(ctx.alpha_max_flown_rad),),
                     r"largest $\alpha$ flown (JSBSim's)", color="tab:red", ls=":")  # fmt: skip
        ax.set_ylabel(r"$\alpha$ [deg]" + ("" if measured else r" from $R$, $v$, mean wind"))
        what = "angle of attack" if measured else "angle of attack, estimated"
        ax.set_title(f"{letter['alpha']} {what}", fontsize=FONT_PT + 1)
    if "height" in axes:
        ax = axes["height"]
        lines(ax, -_live(series, "pos_ned_m")[..., 2])
        _hlimits(ax, (-float(ctx.source_ned_m[2]),), "source", color="r")
        if ctx.min_height_m is not None:
            _hlimits(ax, (ctx.min_height_m,), "height floor")
        ax.set_ylabel(r"height $h$ [m]")
        ax.set_title(f"{letter['height']} height above the origin", fontsize=FONT_PT + 1)
    for name in names:
        ax = axes[name]
        _marks(ax, t, ctx)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=FONT_PT - 2)
        ax.set_xlabel(r"$t$ [s]")
        ax.tick_params(labelsize=FONT_PT - 1)
        ax.grid(alpha=0.3)
    return {k: axes[k] for k in names}


def draw(series: dict, ctx: RunContext, sheet: str = "all", baseline: dict | None = None):
    """(figure, {panel name: axes}) of one sheet (SHEETS) or "all" (both, one above the other,
    lettered on)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if sheet not in (*SHEETS, "all"):
        raise ValueError(f"unknown sheet {sheet!r}; the sheets are {', '.join(SHEETS)}, all")
    swarm_rows = len(_mosaic(swarm_panels(series), 4)) if swarm_panels(series) else 0
    fw_rows = len(_mosaic(fixed_wing_panels(series), 4)) if fixed_wing_panels(series) else 0
    heights = dict(swarm=3.9 * swarm_rows, fixed_wing=2.9 * fw_rows)
    panels: dict = {}
    with _style():
        if sheet == "all":
            fig = Figure(figsize=(14, heights["swarm"] + heights["fixed_wing"] + 0.8),
                         layout="constrained")  # fmt: skip
            top, bottom = fig.subfigures(2, 1, height_ratios=(heights["swarm"],
                                                              heights["fixed_wing"]))  # fmt: skip
            panels.update(draw_swarm_sheet(top, series, ctx, baseline))
            panels.update(draw_fixed_wing_sheet(bottom, series, ctx, start=len(panels)))
        else:
            fig = Figure(figsize=(14, heights[sheet] + 0.8), layout="constrained")
            if sheet == "swarm":
                panels.update(draw_swarm_sheet(fig, series, ctx, baseline))
            else:
                panels.update(draw_fixed_wing_sheet(fig, series, ctx))
        FigureCanvasAgg(fig)
        if ctx.title:
            fig.suptitle(ctx.title, fontsize=FONT_PT + 1)
    return fig, panels


def _style():
    import matplotlib as mpl

    return mpl.rc_context({"font.size": FONT_PT, "axes.titlesize": FONT_PT + 1,
                           "axes.labelsize": FONT_PT, "legend.framealpha": 0.8})  # fmt: skip


def figure_set(series: dict, summary: dict, baseline: dict | None = None, run_name: str = "",
               sheet: str = "all"):  # fmt: skip
    """The run's figure set (or one sheet) from its series and its summary: (figure, {panel
    name: axes}), the panels in reading order."""
    return draw(series, context_from_summary(summary, run_name), sheet, baseline)


def save(fig, path: Path, dpi: int = 150) -> Path:
    """Write `fig` to `path` in the format its suffix names (PLOT_FORMATS), atomically."""
    fmt = Path(path).suffix.lstrip(".")
    if fmt not in PLOT_FORMATS:
        raise OutputError(f"{path}: figures are written as {', '.join(PLOT_FORMATS)}")
    with _style():
        return atomic_write(path, lambda f: fig.savefig(f, dpi=dpi, format=fmt))


def plot_run(series: dict, summary: dict, path: Path, baseline: dict | None = None,
             run_name: str = "", sheet: str = "all") -> Path:  # fmt: skip
    """Write the run's figure set (`figure_set`) to `path`, in the format its suffix names."""
    fig, _ = figure_set(series, summary, baseline, run_name, sheet)
    return save(fig, path)
