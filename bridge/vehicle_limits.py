"""The limits the vehicles publish, narrowed against the airframe's: `PublishedLimits`.

Once every vehicle is heard, `python -m bridge` (bridge/session.py) asks each for three
parameters, under either autopilot's name (a vehicle whose dialect is forced may use the other's):
its stall airspeed (PX4 FW_AIRSPD_STALL, ArduPlane AIRSPEED_STALL), its bank limit (FW_R_LIM,
ROLL_LIMIT_DEG) and its minimum airspeed (FW_AIRSPD_MIN, AIRSPEED_MIN). `PublishedLimits` says
which to ask for and when the wait is over (`done`, `ask`; the session steps the links and keeps
the time), then narrows the coordinator's configuration with what came in (`flown`):

- the stall envelope from the largest stall airspeed published (the most cautious), unless the
  command line gives it (--stall-ref-airspeed-mps) or turns it off (--no-stall-envelope); a
  vehicle that publishes none flies the catalogue's when --airframe names one, otherwise
  `BridgeError` naming it when engaging (a note when only watching);
- the bank no wider than the smallest bank limit published, unless --bank-max-deg gives it;
- the underspeed protection no lower than the largest minimum airspeed published.

Every narrowing is said in one line (through the session's `say`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from bridge import dialects
from bridge.console import who
from bridge.errors import EXIT_ENGAGE_REFUSED, BridgeError
from controllers import guidance

if TYPE_CHECKING:
    from bridge.config import BridgeConfig
    from bridge.link import VehicleLink
    from controllers.airframes import Airframe
    from controllers.coordinator_config import CoordinatorConfig

PARAM_WAIT_S = 3.0
"""How long the session waits for every vehicle's stall airspeed parameter."""
OPTIONAL_PARAM_WAIT_S = 1.0
"""How much longer it waits for the bank limits and minimum airspeeds once every stall airspeed
is in (a vehicle may publish none of them)."""
ASK_EVERY_S = 0.5
"""How often a parameter not yet in is asked for again."""
KINDS = ("stall_param", "roll_limit_param", "min_airspeed_param")
"""The `Dialect` attributes naming the three parameters; the stall airspeed first."""
_EVERY = {k: {getattr(d, k) for d in (dialects.PX4, dialects.ARDUPILOT)} for k in KINDS}


def published_name(link: VehicleLink, kind: str) -> str | None:
    """The name under which `link` published the parameter `kind` (one of KINDS), None when it
    did not: the dialect's own name first, then either autopilot's."""
    own = getattr(link.dialect, kind)
    return next((n for n in (own, *sorted(_EVERY[kind])) if n in link.params), None)


@dataclasses.dataclass(frozen=True)
class FlownLimits:
    """What the published limits make of the command line's: the coordinator's configuration and
    the stall envelope's reference airspeed (None: no envelope)."""

    coordinator: CoordinatorConfig
    stall_ref_airspeed_mps: float | None


class PublishedLimits:
    """The wait for the vehicles' limit parameters, then the limits they narrow.

    Args:
        config: the run's configuration (the command line's limits and airframe).
        links: every vehicle's link, each heard with its dialect.
        t_s: the session's time now; the stall airspeeds are waited for PARAM_WAIT_S from it.
    """

    def __init__(self, config: BridgeConfig, links: Sequence[VehicleLink], t_s: float) -> None:
        self.config = config
        self.links = list(links)
        self.need_stall = not config.no_stall_envelope and config.stall_ref_airspeed_mps is None
        """The stall airspeed is waited for only when the envelope is to come from it."""
        self._t_end = t_s + PARAM_WAIT_S
        self._t_optional = math.inf  # the bank and minimum airspeed get 1 s more than the stall
        self._next_ask = -math.inf
        self.missing: list[VehicleLink] = []
        """The vehicles whose stall airspeed is still needed and not in, as of the last `done`."""

    def done(self, t_s: float) -> bool:
        """Whether the wait is over at t_s: every stall airspeed needed is in and so are the
        others (or OPTIONAL_PARAM_WAIT_S more has passed), or PARAM_WAIT_S has."""
        self.missing = [
            lk for lk in self.links if self.need_stall and published_name(lk, "stall_param") is None
        ]
        if not self.missing and self._t_optional == math.inf:
            self._t_optional = t_s + OPTIONAL_PARAM_WAIT_S
        rest = [lk for lk in self.links for k in KINDS[1:] if published_name(lk, k) is None]
        if not self.missing and (not rest or t_s >= self._t_optional):
            return True
        return bool(self.missing) and t_s >= self._t_end

    def ask(self, t_s: float) -> None:
        """Every ASK_EVERY_S, ask every vehicle for each parameter it has not published, under
        either autopilot's name."""
        if t_s < self._next_ask:
            return
        self._next_ask = t_s + ASK_EVERY_S
        for lk in self.links:
            for kind in KINDS:
                if published_name(lk, kind) is None:
                    # (a set: sorted, so that what is sent does not vary with the hash seed)
                    for name in sorted(_EVERY[kind]):
                        lk.request_param(name)

    def flown(self, say: Callable[[str], None]) -> FlownLimits:
        """The coordinator's configuration narrowed by what was published (see the module), each
        narrowing said through `say`; BridgeError for a limit that cannot be flown, or a stall
        airspeed unknown when engaging."""
        cfg = self.config
        af = cfg.flown_airframe()
        coordinator = cfg.coordinator_config()
        stall_ref = cfg.stall_ref_airspeed_mps
        if self.need_stall:
            coordinator, stall_ref = self._stall_envelope(af, coordinator, stall_ref, say)
        elif cfg.no_stall_envelope:
            say("no stall envelope (--no-stall-envelope)")
        coordinator = self._bank(coordinator, say)
        coordinator = self._min_airspeed(coordinator, say)
        return FlownLimits(coordinator, stall_ref)

    def _stall_envelope(
        self,
        af: Airframe,
        coordinator: CoordinatorConfig,
        stall_ref: float | None,
        say: Callable[[str], None],
    ) -> tuple[CoordinatorConfig, float | None]:
        """The stall envelope from the largest stall airspeed published (the catalogue's for a
        vehicle that publishes none, when --airframe names one)."""
        cfg, missing = self.config, self.missing
        stall = {
            lk.sysid: lk.params[published_name(lk, "stall_param")]
            for lk in self.links
            if published_name(lk, "stall_param") is not None
        }
        if missing and cfg.airframe is None:
            lk = missing[0]
            why = (
                f"{who(lk)} publishes no {lk.dialect.stall_param} (its stall airspeed) "
                f"within {PARAM_WAIT_S:g} s: give --airframe NAME (the catalogue's stall "
                "airspeed), --stall-ref-airspeed-mps V, or --no-stall-envelope"
            )
            if lk.peer_signs and lk.stream.mav.signing.secret_key is None:
                why += " (the vehicle signs its messages: it needs the signing key)"
            if cfg.engage:
                raise BridgeError(why, lk.name, lk.sysid, exit_code=EXIT_ENGAGE_REFUSED)
            say(f"note: {why}; watching without a stall envelope")
            return coordinator, stall_ref
        for lk in missing:
            stall[lk.sysid] = af.stall_airspeed_mps
        v_s = max(stall.values())
        if not (math.isfinite(v_s) and v_s > 0.0):
            raise BridgeError(f"stall airspeed {v_s:g} m/s published: not a stall airspeed")
        ref = guidance.stall_ref_airspeed_mps(af, v_s)
        coordinator = guidance.with_stall_airspeed(coordinator, af, v_s)
        say(
            f"stall envelope: load factor <= {coordinator.limits.n_max:g} (airspeed / "
            f"{ref:.1f} m/s)^2, from the largest stall airspeed, {v_s:g} m/s (system(s) "
            + ", ".join(str(k) for k, v in stall.items() if v == v_s)
            + (f"; {len(missing)} from the {af.name} catalogue" if missing else "")
            + ")"
        )
        return coordinator, ref

    def _bank(
        self, coordinator: CoordinatorConfig, say: Callable[[str], None]
    ) -> CoordinatorConfig:
        """The bank no wider than any vehicle's published limit (unless --bank-max-deg)."""
        banks = {
            lk.sysid: lk.params[n]
            for lk in self.links
            if (n := published_name(lk, "roll_limit_param")) is not None
            and math.isfinite(lk.params[n])
            and 5.0 <= lk.params[n] < 90.0
        }
        lim = coordinator.limits
        if banks and self.config.bank_max_deg is None:
            top = min(banks.values())
            if math.radians(top) < lim.phi_max_rad:
                phi = math.radians(top)
                try:
                    lim = dataclasses.replace(lim, phi_max_rad=phi)
                    coordinator = dataclasses.replace(coordinator, limits=lim)
                except ValueError as exc:
                    raise BridgeError(f"published bank limit {top:g} deg: {exc}") from None
                say(
                    f"bank limit {top:g} deg, the smallest published (system(s) "
                    + ", ".join(str(k) for k, v in banks.items() if v == top)
                    + ")"
                )
        return coordinator

    def _min_airspeed(
        self, coordinator: CoordinatorConfig, say: Callable[[str], None]
    ) -> CoordinatorConfig:
        """v_min no lower than any published minimum airspeed (nor above the commanded airspeed
        less the underspeed band)."""
        speeds = [
            lk.params[n]
            for lk in self.links
            if (n := published_name(lk, "min_airspeed_param")) is not None
            and math.isfinite(lk.params[n])
        ]
        v_cmd = coordinator.airspeed_cmd_mps
        band = coordinator.underspeed_band_mps
        if speeds and coordinator.v_min_mps is not None:
            v_min = min(max(max(speeds), coordinator.v_min_mps), v_cmd - band)
            if v_min > coordinator.v_min_mps:
                coordinator = dataclasses.replace(coordinator, v_min_mps=v_min)
                say(f"underspeed protection below {v_min:g} m/s (the minimum airspeed published)")
        return coordinator
