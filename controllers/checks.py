"""The checks that the run's three configurations make alike, one wording for each.

A scenario (sitl.scenario.SwarmScenario), a vehicle's description (sitl.description) and the
bridge's configuration (bridge.config.BridgeConfig) refuse the same quantities the same way: an
airspeed or a duration that is not positive, a value outside its interval, a name outside its
choices. Each check returns None for a good value, else what is wrong with it ("must be ...,
got ..."); the caller names the value (its key or its flag) and raises its own error.
"""

from __future__ import annotations

import math
from collections.abc import Iterable


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _shown(value) -> str:
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    return f"{value:g}" if number else repr(value)


def positive(value) -> str | None:
    """A finite number > 0."""
    if _number(value) and value > 0.0:
        return None
    got = _shown(value)
    return f"must be positive, got {got}"


def in_interval(
    value, lo: float, hi: float, unit: str = "", *, open_low: bool = False
) -> str | None:
    """A finite number in [lo, hi] (in (lo, hi] with open_low)."""
    if _number(value) and (lo < value if open_low else lo <= value) and value <= hi:
        return None
    got = _shown(value)
    where = f"{'(' if open_low else '['}{lo:g}, {hi:g}]" + (f" {unit}" if unit else "")
    return f"must be in {where}, got {got}"


def one_of(value, choices: Iterable[str]) -> str | None:
    """One of a list of names, the list given in full when refused."""
    choices = tuple(choices)
    return None if value in choices else f"must be one of {', '.join(choices)}, got {value!r}"


def either(value, choices: Iterable[str]) -> str | None:
    """One of a few names ("must be a or b")."""
    choices = tuple(choices)
    return None if value in choices else f"must be {' or '.join(choices)}, got {value!r}"
