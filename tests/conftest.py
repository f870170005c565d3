"""The suite's tiers, said in one place, and what its tests share.

- `realtime`: a test whose outcome rests on the wall clock: vehicle processes paced to it, a
  real-time swarm, the bridge's command line against live vehicles, a signal or a timeout
  measured in seconds. Run by itself (`python -m pytest -m realtime`), never beside the
  CPU-bound tiers.
- `slow`: a test that takes seconds of one core: the acceptance and golden runs, campaigns,
  consensus runs, the fuzzers, long lockstep flights (`python -m pytest -m slow`).
- the fast tier, everything else: `python -m pytest -m "not slow and not realtime"`, about
  25 s of one core.

The README's test command runs the whole suite as CI does: the fast and slow tiers in parallel
(pytest-xdist, one worker per core, each module on one worker), then the real-time tier by
itself (its modules side by side, each module's tests one after another).
`python -m pytest` still runs everything, one test after the other.

A test is put in a tier here, by its module and its name (shell patterns, parameters left out),
so that a new test of a listed module lands where its neighbours are; at the end of a run the
fast-tier tests that took longer than FAST_LIMIT_S are listed, to be placed here.
"""

from __future__ import annotations

from fnmatch import fnmatch

import pytest

from tests.ports import free_udp_port, free_udp_ports

EVERY = ("*",)

REALTIME: dict[str, tuple[str, ...]] = {
    "bridge/test_bridge_cli.py": EVERY,
    "bridge/test_bridge_cli_signing.py": EVERY,
    "bridge/test_identity.py": EVERY,
    "bridge/test_not_fooled.py": ("*within_two_seconds*", "*port_taken*", "*one_port*"),
    "bridge/test_signing.py": ("*restart*", "*state*", "*cli*"),
    "sitl/test_ground_station.py": EVERY,
    "sitl/test_readme.py": EVERY,
    "sitl/test_campaign_refusals.py": EVERY,
    "sitl/test_vehicle.py": ("test_cli_*", "test_mavsdk_*", "test_mavlogdump_*"),
    "sitl/test_description.py": ("*realtime*",),
    "sitl/test_reliability.py": ("*realtime*", "*signal*", "*killed*", "*interrupted*"),
    "sitl/test_swarm.py": ("*realtime*", "*real_time*"),
    "sitl/test_ascent_flown.py": ("*real_time*",),
    "sitl/test_outputs.py": ("*subprocess*", "*file_size*", "*limit*"),
    "sitl/test_realtime_nodes.py": EVERY,
}

SLOW: dict[str, tuple[str, ...]] = {
    "sitl/test_acceptance.py": EVERY,
    "sitl/test_golden.py": EVERY,
    "sitl/test_campaign.py": EVERY,
    "sitl/test_campaign_stats.py": ("*campaign_png*",),
    "sitl/test_figures.py": ("*drawn*", "*sitl_plot_redraws*"),
    "sitl/test_consensus_runs.py": EVERY,
    "sitl/test_per_aircraft_flight.py": EVERY,
    "sitl/test_reading_noise.py": EVERY,
    "sitl/test_ascent_flown.py": EVERY,
    "sitl/test_faults.py": EVERY,
    "sitl/test_separation_flown.py": EVERY,
    "sitl/test_reliability.py": EVERY,
    "sitl/test_swarm.py": (
        "*baseline*",
        "*density*",
        "*figure*",
        "*printed_summary*",
        "*flies*",
        "*reach*",
        "*vanish*",
        "*flat*",
    ),  # fmt: skip
    "bridge/test_fuzz.py": EVERY,
    "aircraft/test_flight_stack.py": ("*every_parameter*",),
    "controllers/test_coordinator.py": ("*closed_loop*",),
    "controllers/test_estimators.py": ("*flies_apart*",),
    "controllers/test_attitude.py": ("*prop2*",),
}

FAST_LIMIT_S = 2.0


def _matches(table: dict[str, tuple[str, ...]], item) -> bool:
    path = item.path.as_posix()
    name = item.originalname or item.name
    for module, patterns in table.items():
        if path.endswith("tests/" + module) and any(fnmatch(name, p) for p in patterns):
            return True
    return False


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        if _matches(REALTIME, item):
            item.add_marker(pytest.mark.realtime)
        elif _matches(SLOW, item):
            item.add_marker(pytest.mark.slow)


_durations: dict[str, float] = {}


def pytest_runtest_logreport(report) -> None:
    if "slow" in report.keywords or "realtime" in report.keywords:
        return
    _durations[report.nodeid] = _durations.get(report.nodeid, 0.0) + report.duration


def pytest_terminal_summary(terminalreporter) -> None:
    long = sorted(((t, n) for n, t in _durations.items() if t > FAST_LIMIT_S), reverse=True)
    if long:
        title = f"fast-tier tests over {FAST_LIMIT_S:g} s (place them in tests/conftest.py)"
        terminalreporter.section(title)
        for t, n in long:
            terminalreporter.line(f"{t:6.1f} s  {n}")


@pytest.fixture
def udp_port() -> int:
    """A loopback UDP port nobody held a moment ago."""
    return free_udp_port()


@pytest.fixture
def udp_ports():
    """k distinct loopback UDP ports: `udp_ports(k)`."""
    return free_udp_ports
