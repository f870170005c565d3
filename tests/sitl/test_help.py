"""Every command's --help shows each flag's default (or says it is required) and, for a flag
whose name carries a unit, that unit; sitl.swarm's and sitl.campaign's list every scenario key
with its default and unit."""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import importlib.util
import re
import sys
from pathlib import Path

import pytest

from bridge.cli import build_parser as bridge_parser
from sitl.description import argument_parser as vehicle_parser
from sitl.paper import _parser as paper_parser
from sitl.scenario import KEY_HELP, SwarmScenario, toml_text
from sitl.swarm import build_parser as swarm_parser

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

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


def _help_entries(text: str) -> dict[str, str]:
    """The --help epilog's scenario keys: "  key = default unit: what", continued on indented
    lines."""
    entries: dict[str, str] = {}
    key = None
    for line in text.splitlines():
        if m := re.match(r"  ([a-z_0-9]+) = (.*)$", line):
            key = m[1]
            entries[key] = m[2]
        elif key is not None and line.startswith("      "):
            entries[key] += " " + line.strip()
        else:
            key = None
    return entries


SCENARIO_HELP = {
    "sitl.swarm": swarm_parser,
    "sitl.campaign": lambda: importlib.import_module("sitl.campaign").build_parser(),
}


@pytest.mark.parametrize("name", sorted(SCENARIO_HELP))
def test_help_lists_every_scenario_key_with_its_default_and_unit(name):
    """A key added to SwarmScenario without its help, or a default changed, shows here: the
    list is made from the dataclass, and each entry is checked against it."""
    entries = _help_entries(SCENARIO_HELP[name]().format_help())
    default = SwarmScenario()
    assert list(entries) == [f.name for f in dataclasses.fields(SwarmScenario)]
    for key, text in entries.items():
        if key == "airspeed_mps":  # not given: the airframe's, whatever airframe is flown
            assert text.startswith("the airframe's cruise (25 for the aerosonde) m/s:"), text
            continue
        if key == "separation_m":  # likewise the airframe's separation minimum
            assert text.startswith("the airframe's (30 for the aerosonde) m:"), text
            continue
        if key == "cohesion_radius_m":  # not given: a share of the radio's range
            assert text.startswith("0.6 of comm_range_m m:"), text
            continue
        if key == "starts":  # not given: the positions drawn from seed
            assert text.startswith("none (drawn from seed) m, m, m, deg:"), text
            continue
        value = toml_text(getattr(default, key))
        assert text.startswith(f"{value} ") or text.startswith(f"{value}:"), (key, text)
        assert tomllib.loads(f"v = {value}")["v"] == _as_toml(getattr(default, key)), key
        unit = KEY_HELP[key][0]
        for suffix, pattern in UNITS.items():
            if key.endswith(suffix):
                assert re.search(pattern, unit), (key, unit)
                break
        if unit:
            assert text.startswith(f"{value} {unit}: "), (key, text)
    if name == "sitl.swarm":  # each entry names the flag that sets it, and that flag exists
        flags = {s for a in swarm_parser()._actions for s in a.option_strings}
        for key in ("source_ned_m", "field_scale_m", "alt_m", "spread_horizontal_m", "kills"):
            named = re.findall(r"\((--[a-z-]+)\)$", entries[key])
            assert named and named[0] in flags, (key, entries[key])


def _as_toml(v):
    return list(v) if isinstance(v, tuple) else v
