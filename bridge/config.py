"""What `python -m bridge` runs: `BridgeConfig`, its checks, and the coordinator it builds.

`BridgeConfig` is everything the command line says, in SI (degrees only here, at the edge);
`validate()` raises `BridgeConfigError` naming the first bad option, before any socket is opened.
`coordinator_config()` builds the outer loop's configuration from the airframe catalogue
(controllers.airframes, controllers.guidance): the airframe's limits, throttle model and energy
settings. bridge/cli.py parses the command line into one and bridge/session.py runs it; neither
imports the other for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from bridge import dialects
from bridge.outer_loop import ON_TAKEOVER
from bridge.transport import TransportError, normalise_url
from controllers import checks, guidance
from controllers.airframes import (
    REFERENCE_AIRFRAME,
    Airframe,
    AirframeDataError,
    UnknownAirframeError,
    load_airframe,
)
from controllers.coordinator_config import CoordinatorConfig
from controllers.fields import GaussianField
from controllers.geodesy import GeodeticOrigin
from controllers.separation import (
    DEFAULT_DISPERSION_FLOOR_M2,
    MAX_DISPERSION_FLOOR_M2,
    MAX_SEPARATION_M,
)
from controllers.source_seeking import ASCENT_FORMS
from controllers.steering import DESIRED_ROLLS
from controllers.types import Personality

DIALECTS = tuple(p.value for p in Personality)
"""The names --dialect takes ('px4', 'ardupilot')."""
FIELDS = ("gaussian", "mavlink")
FIELD_MODE = {"gaussian": "virtual", "mavlink": "measured"}
MIN_AIRSPEED_MPS = 5.0
MAX_AIRSPEED_MPS = 100.0
MIN_SETPOINT_HZ = 20.0
MAX_SETPOINT_HZ = 100.0


class BridgeConfigError(ValueError):
    """A command line that cannot run; the message names the option and the value."""


@dataclass(frozen=True, slots=True)
class BridgeConfig:
    """Everything `python -m bridge` takes. Degrees only here, at the edge."""

    connect: tuple[str, ...]
    dialect: str | None = None  # None: each vehicle's HEARTBEAT decides
    origin: GeodeticOrigin | None = None  # None: the first vehicle's HOME_POSITION
    field: str = "gaussian"
    source_ned_m: tuple[float, float, float] | None = None
    field_scale_m: tuple[float, float, float] = (1000.0, 1000.0, 1000.0)
    # the airframe catalogue's table the limits and the throttle model come from (None: the
    # reference airframe's, with the stall airspeed only from the vehicles)
    airframe: str | None = None
    airspeed_mps: float | None = None  # None: the airframe's cruise airspeed
    bank_max_deg: float | None = None  # None: the airframe's guidance bank
    ascent: str = "compensated"  # how m_d comes from the readings (source_seeking.ASCENT_FORMS)
    desired_roll: str = "transported"  # how R_d comes from m_d (steering.DESIRED_ROLLS)
    min_height_m: float | None = None  # below it (above the origin) an aircraft climbs back
    # the separation minimum kept between two aircraft, m (None: the airframe's; 0: off) and the
    # dispersion term's floor on lambda_min(P), m^2 (None: the default; 0: off); see
    # controllers.separation
    separation_m: float | None = None
    dispersion_floor_m2: float | None = None
    stall_ref_airspeed_mps: float | None = None  # n <= n_max (V / this)^2; None: the vehicles'
    no_stall_envelope: bool = False  # no stall envelope, said explicitly
    verbose: bool = False  # per-vehicle console lines too
    setpoint_hz: float = 24.0
    engage: bool = False
    duration_s: float | None = None  # None: until SIGINT / SIGTERM
    wait_s: float = 10.0
    summary: Path | None = None
    print_every_s: float = 1.0
    signing_key: bytes | None = None  # 32 bytes: sign everything, accept only signed input
    on_takeover: str = "drop"  # a vehicle a pilot takes: "drop" it, or "release-all"
    no_height_floor: bool = False  # --engage without --min-height-m, said explicitly
    # --engage although the law cannot run (fewer than min_live aircraft, a flat deployment):
    # the aircraft then only hold their course
    allow_too_few: bool = False

    @property
    def airframe_name(self) -> str:
        return REFERENCE_AIRFRAME if self.airframe is None else self.airframe

    def flown_airframe(self) -> Airframe:
        """The catalogue's airframe the limits come from; BridgeConfigError naming the known
        ones for an unknown name."""
        try:
            return load_airframe(self.airframe_name)
        except UnknownAirframeError as exc:
            raise BridgeConfigError(
                f"--airframe: unknown airframe {exc.name!r}; known: {', '.join(exc.known)}"
            ) from None
        except AirframeDataError as exc:
            raise BridgeConfigError(f"--airframe: {exc}") from None

    @property
    def commanded_airspeed_mps(self) -> float:
        if self.airspeed_mps is not None:
            return self.airspeed_mps
        return self.flown_airframe().cruise_airspeed_mps

    def validate(self) -> None:
        """BridgeConfigError naming the first bad option; no sockets."""
        af = self.flown_airframe()
        if not self.connect:
            raise BridgeConfigError("give at least one --connect URL")
        seen: dict[str, str] = {}
        for url in self.connect:
            try:
                _, norm = normalise_url(url)
            except TransportError as exc:
                raise BridgeConfigError(f"--connect: {exc}") from None
            if norm in seen:
                raise BridgeConfigError(
                    f"--connect {url!r} given twice (as {seen[norm]!r}): one link per vehicle"
                )
            seen[norm] = url
        if why := checks.either(self.on_takeover, ON_TAKEOVER):
            raise BridgeConfigError(f"--on-takeover {why}")
        if self.dialect is not None and (why := checks.either(self.dialect, DIALECTS)):
            raise BridgeConfigError(f"--dialect {why}")
        if self.field not in FIELDS:
            raise BridgeConfigError(f"--field must be gaussian or mavlink, got {self.field!r}")
        if self.field == "gaussian" and self.source_ned_m is None:
            raise BridgeConfigError(
                "--field gaussian needs --source-ned N,E,D (metres from the origin, down "
                "negative above it)"
            )
        if self.source_ned_m is not None and not all(map(math.isfinite, self.source_ned_m)):
            raise BridgeConfigError(f"--source-ned must be finite, got {self.source_ned_m}")
        if not all(math.isfinite(s) and s > 0.0 for s in self.field_scale_m):
            raise BridgeConfigError(f"--field-scale-m must be positive, got {self.field_scale_m}")
        v = self.commanded_airspeed_mps
        if why := checks.in_interval(v, MIN_AIRSPEED_MPS, MAX_AIRSPEED_MPS, "m/s"):
            raise BridgeConfigError(f"--airspeed-mps {why} (a fixed-wing's airspeed)")
        if not af.min_cruise_airspeed_mps <= v <= af.max_trim_airspeed_mps:
            raise BridgeConfigError(
                f"--airspeed-mps {v:g} m/s is outside what the {af.name} airframe cruises at, "
                f"[{af.min_cruise_airspeed_mps:g}, {af.max_trim_airspeed_mps:g}] m/s (--airframe)"
            )
        if why := checks.one_of(self.ascent, ASCENT_FORMS):
            raise BridgeConfigError(f"--ascent {why}")
        if why := checks.one_of(self.desired_roll, DESIRED_ROLLS):
            raise BridgeConfigError(f"--desired-roll {why}")
        if self.min_height_m is not None and not (
            math.isfinite(self.min_height_m) and self.min_height_m >= 0.0
        ):
            raise BridgeConfigError(f"--min-height-m must be >= 0, got {self.min_height_m:g}")
        if self.min_height_m is not None and self.no_height_floor:
            raise BridgeConfigError("--min-height-m and --no-height-floor contradict each other")
        if self.engage and self.min_height_m is None and not self.no_height_floor:
            raise BridgeConfigError(
                "--engage needs --min-height-m H (the height above the origin, m, below which an "
                "aircraft is made to climb back) next to a real aircraft, or an explicit "
                "--no-height-floor"
            )
        need = self.coordinator_config().min_live if self.engage else 0
        if self.engage and len(self.connect) < need and not self.allow_too_few:
            raise BridgeConfigError(
                f"--engage with {len(self.connect)} vehicle(s): the law needs at least {need} "
                "aircraft to span 3D (one --connect each), and fewer only hold their course, "
                "flying straight on whichever way they point; give --allow-too-few to engage "
                "them anyway"
            )
        if self.allow_too_few and not self.engage:
            raise BridgeConfigError("--allow-too-few is a flag of --engage; give --engage too")
        if self.stall_ref_airspeed_mps is not None and self.no_stall_envelope:
            raise BridgeConfigError(
                "--stall-ref-airspeed-mps and --no-stall-envelope contradict each other"
            )
        stall = self.stall_ref_airspeed_mps
        if stall is not None and (why := checks.positive(stall)):
            raise BridgeConfigError(f"--stall-ref-airspeed-mps {why}")
        if self.bank_max_deg is not None:
            top = math.degrees(af.bank_limit_rad)
            if why := checks.in_interval(self.bank_max_deg, 5.0, top, "deg"):
                raise BridgeConfigError(
                    f"--bank-max-deg {why} (the {af.name} airframe's bank limit)"
                )
        if self.separation_m is not None and (
            why := checks.in_interval(self.separation_m, 0.0, MAX_SEPARATION_M, "m")
        ):
            raise BridgeConfigError(f"--separation-m {why} (0 turns the separation term off)")
        if self.dispersion_floor_m2 is not None and (
            why := checks.in_interval(self.dispersion_floor_m2, 0.0, MAX_DISPERSION_FLOOR_M2, "m^2")
        ):
            raise BridgeConfigError(
                f"--dispersion-floor-m2 {why} (0 turns the dispersion term off)"
            )
        if why := checks.in_interval(self.setpoint_hz, MIN_SETPOINT_HZ, MAX_SETPOINT_HZ, "Hz"):
            raise BridgeConfigError(f"--setpoint-hz {why}")
        if self.duration_s is not None and (why := checks.positive(self.duration_s)):
            raise BridgeConfigError(f"--duration-s {why}")
        if why := checks.positive(self.wait_s):
            raise BridgeConfigError(f"--wait-s {why}")
        try:
            self.coordinator_config()
        except ValueError as exc:
            raise BridgeConfigError(str(exc)) from None

    @property
    def forced_dialect(self) -> dialects.Dialect | None:
        return None if self.dialect is None else dialects.dialect_for(self.dialect)

    @property
    def source(self) -> np.ndarray | None:
        return None if self.source_ned_m is None else np.asarray(self.source_ned_m, dtype=float)

    def coordinator_config(self) -> CoordinatorConfig:
        """The coordinator: the airframe's limits, throttle model and energy settings
        (controllers.guidance), its separation minimum (or --separation-m) and the dispersion
        floor (--dispersion-floor-m2), the bank narrowed by --bank-max-deg, the stall envelope at
        stall_ref_airspeed_mps (None: none yet; the session sets it from the vehicles)."""
        af = self.flown_airframe()
        bank = None if self.bank_max_deg is None else math.radians(self.bank_max_deg)
        limits = replace(
            guidance.conversion_limits(af, bank_max_rad=bank, stall_airspeed_mps=None),
            n_ref_airspeed_mps=self.stall_ref_airspeed_mps,
        )
        field = None
        if self.field == "gaussian":
            field = GaussianField(tuple(self.source_ned_m), tuple(self.field_scale_m))
        return guidance.coordinator_config(
            af,
            airspeed_cmd_mps=self.commanded_airspeed_mps,
            limits=limits,
            n_aircraft=len(self.connect),
            field_mode=FIELD_MODE[self.field],
            field=field,
            min_height_m=self.min_height_m,
            ascent=self.ascent,
            desired_roll=self.desired_roll,
            separation_m=self.separation_m,
            dispersion_floor_m2=DEFAULT_DISPERSION_FLOOR_M2
            if self.dispersion_floor_m2 is None
            else self.dispersion_floor_m2,
        )
