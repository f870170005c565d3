"""Every command's --help shows each flag's default (or says it is required) and, for a flag
whose name carries a unit, that unit."""

from __future__ import annotations

import argparse
import importlib.util
import re
from pathlib import Path

import pytest

from bridge.cli import build_parser as bridge_parser
from sitl.description import argument_parser as vehicle_parser
from sitl.paper import _parser as paper_parser
from sitl.swarm import build_parser as swarm_parser

REPO = Path(__file__).resolve().parents[2]
UNITS = {"_s": r"\bs\b", "_ms": r"\bms\b", "_m": r"\bm\b", "_mps": r"m/s", "_hz": r"\bHz\b",
         "_deg": r"\bdeg\b"}  # fmt: skip


def _bench_parser() -> argparse.ArgumentParser:
    path = REPO / "bench" / "bench_realtime_load.py"
    spec = importlib.util.spec_from_file_location("bench_realtime_load", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.build_parser()


PARSERS = {
    "sitl.swarm": swarm_parser,
    "sitl.vehicle": vehicle_parser,
    "sitl.paper": paper_parser,
    "bridge": bridge_parser,
    "bench_realtime_load": _bench_parser,
}


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_every_flag_says_its_default_and_unit(name):
    parser = PARSERS[name]()
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction) or not action.option_strings:
            continue
        flag = action.option_strings[-1]
        text = " ".join((action.help or "").split())
        assert "default" in text or "required" in text, f"{name} {flag}: {text!r}"
        for suffix, unit in UNITS.items():
            if action.dest.endswith(suffix) and action.nargs != 0:
                assert re.search(unit, text), f"{name} {flag} has no unit {suffix}: {text!r}"
                break
    help_text = parser.format_help()
    if name == "sitl.vehicle":
        for mode in ("OFFBOARD", "HOLD", "GUIDED", "LOITER"):
            assert mode in help_text
