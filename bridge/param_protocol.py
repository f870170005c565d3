"""The vehicle endpoint's parameter protocol (DESIGN.md section 7): PARAM_REQUEST_LIST,
PARAM_REQUEST_READ (by name or index) and PARAM_SET on the autopilot's own parameters, then the
read-only extras, each answered with PARAM_VALUE (MAV_PARAM_TYPE_REAL32).

A PARAM_SET outside the bounds the autopilot publishes for the parameter (ParamSpec minimum and
maximum, up to the float32 rounding of a bound), of a read-only extra, or refused by the
autopilot is answered with the unchanged value, as the parameter protocol specifies and PX4 and
ArduPilot do, and counted (`params_refused`); an unknown name or index is counted
(`params_unknown`) and not answered. `ParameterServer` gives the PARAM_VALUE fields; the
endpoint sends them on the link the request came in on.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Sequence

from bridge.mavlink import mavlink
from controllers.types import Autopilot, ParamSpec

log = logging.getLogger("bridge.endpoint")  # the endpoint's log, whose part this is

MAX_NAME_CHARS = 16
"""MAVLink's parameter ids have 16 characters."""


class ParameterServer:
    """The parameters one endpoint publishes, and the answers to the parameter messages.

    Args:
        autopilot: whose parameters (`params`, `set_param`) come first.
        extra_params: read-only parameters published after them; a PARAM_SET of one is refused.
        counters: the endpoint's counters (`params_unknown`, `params_refused`).
        sysid: the vehicle's system id, for the log.
    """

    def __init__(
        self, autopilot: Autopilot, extra_params: Sequence[ParamSpec], counters, sysid: int
    ) -> None:
        self.autopilot = autopilot
        self.counters = counters
        self.sysid = sysid
        self._extra_params = tuple(extra_params)  # read only: a PARAM_SET of one is refused
        self._params = self._all_params()
        for p in self._params:
            if len(p.name.encode("ascii")) > MAX_NAME_CHARS:
                raise ValueError(f"parameter name {p.name!r} longer than MAVLink's 16 characters")

    def request_list(self) -> Iterator[dict]:
        """PARAM_REQUEST_LIST: every parameter's PARAM_VALUE, in index order, one at a time."""
        self._params = self._all_params()
        for i in range(len(self._params)):
            yield self._value(i)

    def read(self, msg) -> list[dict]:
        """PARAM_REQUEST_READ: the PARAM_VALUE of the one asked for, by index (>= 0) or name."""
        self._params = self._all_params()
        index = int(msg.param_index)
        if index >= 0:
            if index < len(self._params):
                return [self._value(index)]
            self.counters.params_unknown += 1
            return []
        i = self._param_index(msg.param_id)
        return [] if i is None else [self._value(i)]

    def set(self, msg) -> list[dict]:
        """PARAM_SET: the parameter's PARAM_VALUE after the request (unchanged if refused)."""
        i = self._param_index(msg.param_id)
        if i is None:
            return []
        value = float(msg.param_value)
        spec = self._params[i]
        ok = (
            spec not in self._extra_params
            and _within_bounds(value, spec.minimum, spec.maximum)
            and self.autopilot.set_param(spec.name, value)
        )
        if not ok:
            self.counters.params_refused += 1
            log.info(
                "vehicle %d: PARAM_SET %s = %g from %d/%d refused (bounds [%g, %g])",
                self.sysid, spec.name, value, msg.get_srcSystem(), msg.get_srcComponent(),
                spec.minimum, spec.maximum,
            )  # fmt: skip
        self._params = self._all_params()
        return [self._value(i)]

    def _value(self, index: int) -> dict:
        p = self._params[index]
        return dict(
            param_id=p.name.encode("ascii"),
            param_value=float(p.value),
            param_type=mavlink.MAV_PARAM_TYPE_REAL32,
            param_count=len(self._params),
            param_index=index,
        )

    def _all_params(self) -> list[ParamSpec]:
        return [*self.autopilot.params(), *self._extra_params]

    def _param_index(self, name) -> int | None:
        if isinstance(name, (bytes, bytearray)):
            name = bytes(name).rstrip(b"\x00").decode("ascii", errors="replace")
        name = str(name).rstrip("\x00")
        for i, p in enumerate(self._params):
            if p.name == name:
                return i
        self.counters.params_unknown += 1
        log.debug("vehicle %d: no parameter %r", self.sysid, name)
        return None


def _within_bounds(value: float, minimum: float, maximum: float) -> bool:
    """value is finite and within [minimum, maximum], up to the float32 rounding of a bound (a
    PARAM_SET carries a float32, so the maximum a PARAM_VALUE showed may round above it)."""
    if not math.isfinite(value):
        return False
    tol = 1e-6
    return minimum - tol * max(1.0, abs(minimum)) <= value <= maximum + tol * max(1.0, abs(maximum))
