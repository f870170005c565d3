"""`python -m sitl.plot RUN_DIR [--sheet all|swarm|fixed_wing] [--format png|pdf|svg] [--out FILE]`:
a run's figures redrawn from its series.npz and summary.json alone (sitl/figures.py).

Without --out the figure goes into RUN_DIR: swarm.<format> for the whole figure set ("all", as
the run wrote it), swarm_<sheet>.<format> for one sheet. A user's mistake (no such directory, a
directory without series.npz or summary.json, a file that does not read, an unknown sheet or
format) is one line on stderr and exit status 2; an output that cannot be written, exit status 1.
"""

from __future__ import annotations

import argparse
import json
import sys
import zipfile
from pathlib import Path

import numpy as np

from sitl import figures
from sitl.outputs import PLOT_FORMATS, OutputError


class PlotInputError(ValueError):
    """A run directory that cannot be redrawn; the message names the file and the reason."""


def load_run(run_dir: Path) -> tuple[dict, dict]:
    """(series, summary) of a run directory; PlotInputError naming what is missing or bad."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise PlotInputError(f"no run directory {str(run_dir)!r}")
    npz, js = run_dir / "series.npz", run_dir / "summary.json"
    for f in (npz, js):
        if not f.is_file():
            raise PlotInputError(f"{str(run_dir)!r} has no {f.name}: not a run's directory")
    try:
        with np.load(npz) as d:
            series = {k: d[k] for k in d.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise PlotInputError(f"cannot read {str(npz)!r}: {exc}") from None
    try:
        summary = json.loads(js.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PlotInputError(f"cannot read {str(js)!r}: {exc}") from None
    if not isinstance(summary, dict):
        raise PlotInputError(f"{str(js)!r} holds no summary (a JSON object)")
    if "t_s" not in series or len(series["t_s"]) < 2:
        raise PlotInputError(f"{str(npz)!r} has fewer than two rows: nothing to draw")
    return series, summary


def redraw(run_dir: Path, sheet: str = "all"):
    """(figure, {panel: axes}) of a sheet of the run in run_dir, from its files alone."""
    series, summary = load_run(run_dir)
    return figures.figure_set(series, summary, run_name=Path(run_dir).resolve().name, sheet=sheet)


def default_out(run_dir: Path, sheet: str, fmt: str) -> Path:
    return Path(run_dir) / (f"swarm.{fmt}" if sheet == "all" else f"swarm_{sheet}.{fmt}")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m sitl.plot",
        description="Redraw a run's figures from its series.npz and summary.json.",
    )
    ap.add_argument("run_dir", metavar="RUN_DIR", help="a run's --out directory")
    ap.add_argument(
        "--sheet",
        default="all",
        help=f"all (the figure set, as the run wrote it), or one of {', '.join(figures.SHEETS)}"
        " (default all)",
    )
    ap.add_argument("--format", default=None, help=f"{', '.join(PLOT_FORMATS)} (default png)")
    ap.add_argument("--out", default=None, help="the file to write (its suffix is the format)")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.sheet not in (*figures.SHEETS, "all"):
        ap.error(f"--sheet {args.sheet!r}: the sheets are all, {', '.join(figures.SHEETS)}")
    if args.format is not None and args.format not in PLOT_FORMATS:
        ap.error(f"--format {args.format!r}: one of {', '.join(PLOT_FORMATS)}")
    if args.out is not None:
        out = Path(args.out)
        fmt = out.suffix.lstrip(".")
        if fmt not in PLOT_FORMATS:
            ap.error(f"--out {args.out!r}: the file's suffix is the format, one of "
                     f"{', '.join('.' + f for f in PLOT_FORMATS)}")  # fmt: skip
        if args.format is not None and args.format != fmt:
            ap.error(f"--out {args.out!r} is .{fmt}, --format says {args.format}")
    else:
        out = default_out(args.run_dir, args.sheet, args.format or "png")
    try:
        fig, panels = redraw(Path(args.run_dir), args.sheet)
    except (PlotInputError, ValueError) as exc:
        ap.error(str(exc))
    try:
        figures.save(fig, out)
    except OutputError as exc:
        print(f"sitl.plot: {exc}", file=sys.stderr)
        return 1
    print(f"{out}: {len(panels)} panels ({', '.join(panels)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
