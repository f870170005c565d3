"""The swarm scenario: every value of a run, from defaults, a TOML file, and the command line.

`SwarmScenario()` is the embedded default that `python -m sitl.swarm --n 10` flies: N aircraft of
the default airframe (the Aerosonde) at its cruise airspeed (25 m/s) on a common heading, spread
non-degenerately in 3D (order of 100 m apart horizontally, tens of metres vertically, drawn from
`seed`), and a Gaussian field whose source lies a few kilometres away and higher up, so both the
horizontal and the vertical seeking matter.

A TOML file holds the same keys at its top level (see `SwarmScenario` for names and units); unknown
keys, wrong types and impossible values are refused with a `ScenarioError` naming the key.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aircraft.sensor import MAX_NOISE_ABS, MAX_NOISE_REL, MAX_RATE_HZ, MAX_TAU_S
from bridge.outer_loop import ON_TAKEOVER
from bridge.signing import SigningKeyError, load_signing_key
from controllers import checks
from controllers.airframes import DEFAULT_AIRFRAME, airframe_names, load_airframe
from controllers.dynamic_consensus import MAX_NODES
from controllers.estimators import MAX_COHESION_RADIUS_M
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
from sitl.description import (
    BASE_PORT,
    GCS_PORT,
    MAX_SEED,
    MAX_SPEEDUP,
    NO_GCS,
    TURBULENCE,
    VehicleDescription,
)
from sitl.faults import FaultPlan, FaultSpecError, parse_kill, parse_outage

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

MIN_AIRCRAFT = 4
"""Fewer than four aircraft cannot span 3D (lambda_min(P) = 0)."""
MIN_AIRCRAFT_WITH_STARTS = 2
"""With explicit `starts` (a conflict set up on purpose) two or three aircraft may fly: they are
too few for an estimate of L_sigma, and the coordinator holds each one's course."""
START_FIELDS = ("north_m", "east_m", "height_m", "heading_deg")
"""One entry of `starts`: where an aircraft starts (local NED north and east, height above the
origin) and its heading (deg clockwise from north)."""
AIRFRAMES_SEPARATION = "the airframe's"
"""What the key list says of separation_m when the scenario gives none."""
UNREAD_STREAM_RATES_HZ = {"ATTITUDE": 2.0, "LOCAL_POSITION_NED": 2.0, "GPS_RAW_INT": 1.0}
"""The scenario's vehicles send the streams the bridge does not read (it takes
ATTITUDE_QUATERNION and GLOBAL_POSITION_INT) at low rates: the same messages, less radio traffic."""
TURBULENCE_SEEDS = ("shared", "per-aircraft")
MIN_T_END_S = 1.0
MAX_T_END_S = 86_400.0
MAX_CONSENSUS_ROUNDS = 1000
BRIDGES = ("one", "per-aircraft")
"""One bridge for the whole swarm, or one per aircraft (scenario key `bridges`)."""
"""More rounds per control tick than this is no mesh a radio could carry."""
MAX_LATENCY_MS = 10_000.0
"""A link later than 10 s delivers nothing a 1.5 s estimate timeout can use."""
MAX_EXTENT_M = 100_000.0
"""The local frame is flat about its origin: a start height, spread or separation beyond 100 km
is no swarm of this frame."""
COHESION_SHARE = 0.6
"""A per-aircraft node's cohesion radius when the scenario gives none, as a share of the radio's
range: aircraft within 0.6 R of one centroid are at most 1.2 R apart across it, and the nearer
ones, within R, relay between them (150 m at the 250 m of the acceptance runs)."""
FIELD_SCALE_RANGE_M = (1.0, 1e7)
"""A Gaussian field's scale lengths: no smaller than an aircraft, no larger than the Earth."""
_VEHICLE = VehicleDescription()  # the vehicle defaults, which the scenario's defaults are
AIRFRAMES_CRUISE = "the airframe's cruise"
"""What the key list says of airspeed_mps when the scenario gives none."""


DEFAULT_SPREAD_M = 150.0
"""The default start spread (+- north and east) of up to ten aircraft."""


def default_spread_m(n: int) -> float:
    """The default start spread for n aircraft: 150 m up to ten, then growing as sqrt(n) so the
    swarm's density (and its aircraft's spacing, 40 m apart at least) is that of ten."""
    return DEFAULT_SPREAD_M if n <= 10 else DEFAULT_SPREAD_M * math.sqrt(n / 10.0)


def _is_nan(v) -> bool:
    return isinstance(v, float) and math.isnan(v)


class ScenarioError(ValueError):
    """A scenario value that is unknown, of the wrong type or impossible; names the key.

    `key` is the key the message is about (None when it names none, or several alike),
    `why` the message without its "scenario key 'KEY': " prefix, and `related` the other keys
    whose values made the value impossible (t_end_s for a kill after the run's end), so that a
    command line can say which of its flags the message is about."""

    def __init__(
        self, message: str, key: str | None = None, why: str | None = None, related=()
    ) -> None:
        super().__init__(message)
        self.key = key
        self.why = message if why is None else why
        self.related = tuple(related)


def key_error(key: str, why: str, *related: str) -> ScenarioError:
    """The ScenarioError of one key: "scenario key 'KEY': WHY"."""
    return ScenarioError(f"scenario key {key!r}: {why}", key=key, why=why, related=related)


@dataclass(frozen=True)
class SwarmScenario:
    """One swarm run. Positions are local NED about `origin` (down negative above it)."""

    n: int = 10
    seed: int = 1
    t_end_s: float = 360.0
    model: str = "jsbsim"  # jsbsim | unicycle
    airframe: str = DEFAULT_AIRFRAME
    autopilot: str = _VEHICLE.autopilot  # px4 | ardupilot
    # None (not given, the default): the airframe's cruise airspeed, set when the scenario is
    # made; another airframe given without an airspeed (scenario_from_mapping, the command line)
    # flies at its own, and an airspeed given is kept whatever the airframe
    airspeed_mps: float | None = None
    origin: tuple[float, float, float] = (  # lat deg, lon deg, alt m
        _VEHICLE.origin.lat_deg,
        _VEHICLE.origin.lon_deg,
        _VEHICLE.origin.alt_m,
    )
    alt_m: float = _VEHICLE.alt_m  # mean start height above the origin
    heading_deg: float = 0.0  # common start heading
    # start positions: uniform in +-spread north and east; NaN (the default) is 150 m up to ten
    # aircraft and 150 sqrt(n / 10) m beyond, one density for every n (default_spread_m)
    spread_horizontal_m: float = math.nan
    spread_vertical_m: float = 30.0  # and +-spread in height
    min_separation_m: float = 40.0  # no two aircraft start closer than this
    # explicit starts, one [north_m, east_m, height_m, heading_deg] per aircraft (a conflict set
    # up on purpose); None (the default): drawn from seed as above, all on heading_deg
    starts: tuple[tuple[float, float, float, float], ...] | None = None
    # the guidance's separation minimum (controllers.separation; m): None (not given, the
    # default) is the airframe catalogue's (30 m for both airframes), set when the scenario is
    # made as airspeed_mps is; 0 turns the separation term off (the paper's law alone)
    separation_m: float | None = None
    # the dispersion term's floor on lambda_min(P) (m^2; controllers.separation); 0 turns it off
    dispersion_floor_m2: float = DEFAULT_DISPERSION_FLOOR_M2
    source_ned_m: tuple[float, float, float] = (2500.0, 1500.0, -450.0)
    field_scale_m: tuple[float, float, float] = (1200.0, 1200.0, 600.0)
    field: str = "measured"  # measured (NAMED_VALUE_FLOAT from each vehicle) | virtual
    mu_star_rad: float = 0.4
    min_height_m: float = 150.0  # below this height above the origin an aircraft climbs back
    physics_hz: int = int(_VEHICLE.physics_hz)
    control_hz: int = int(_VEHICLE.control_hz)
    setpoint_hz: int = 24
    speedup: float = 1.0  # real time only: wall-clock pace multiplier
    realtime: bool = False
    base_port: int = BASE_PORT
    # faults and weather (sitl/faults.py; JSBSim's own atmosphere)
    drop_rate: float = 0.0  # probability that a datagram is lost, each direction
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    link_outages: tuple[str, ...] = ()  # "SYSID@T0-T1"
    kills: tuple[str, ...] = ()  # "SYSID@T": the aircraft is lost at T
    wind_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence: str = _VEHICLE.turbulence  # none | light | moderate | severe
    # The random seed of each aircraft (JSBSim's and its turbulence's): "shared" gives every
    # aircraft seed 0 in every run, whatever `seed` is (one gust history for the whole swarm and
    # for every run; `seed` then moves the start positions and the link and mesh faults only),
    # "per-aircraft" gives aircraft i the seed seed * 1000 + i.
    # Independent gusts are the physical choice; "shared" stays the default, the one the
    # goldens and acceptance runs were recorded with. At seed 1 per-aircraft meets the same
    # weather bars but the throttle's (c172x, 8 m/s wind, moderate turbulence, 600 s: centroid
    # 19 m above the source, 1.08 x the reach radius, lowest aircraft 180 m, throttle at a stop
    # 41 %; with the fault run's faults +22 m, 1.03 x, 271 m, 38 %; shared: -57 m, 0.81 x,
    # 271 m, 34 %). Over 8 seeds (sitl/data/campaign_c172x_weather.toml with per-aircraft) the
    # centroid ends from 263 m above to 251 m below the source, median 175 m away (shared: from
    # 6 to 235 m below, median 81 m), and the throttle is at a stop 31-55 % of the time.
    turbulence_seeds: str = "shared"
    signing_key_file: str = ""  # MAVLink 2 signing key (32 raw bytes or 64 hex digits); "" none
    # real time only: every vehicle's ground-station link sends to UDP gcs_port (0: none), and
    # what the bridge does when a pilot takes one aircraft there ("drop" it, or "release-all")
    gcs_port: int = GCS_PORT
    on_takeover: str = "drop"
    # where L_sigma comes from (controllers/consensus.py, DESIGN.md section 9): "central", one
    # estimate of the whole swarm; "consensus", each aircraft's own from consensus_rounds rounds
    # of average consensus per tick with the aircraft within comm_range_m, over mesh links each
    # lost per tick with probability mesh_drop_rate (both directions together; seeded from seed)
    estimator: str = "central"
    # how m_d is taken from the readings (controllers.source_seeking.ASCENT_FORMS, DESIGN.md
    # section 6, item 7): "compensated", L_sigma with the flat deployment's tilt and the
    # field's curvature removed from its vertical part; "paper", L_sigma / |L_sigma| as the
    # paper flies it
    ascent: str = "compensated"
    # how the desired attitude R_d is built from m_d (controllers.steering.DESIRED_ROLLS, DESIGN.md
    # section 6, item 1): "transported", the path frame turned by the smallest rotation onto the
    # target, continuous for every m_d; "aircraft_turn", W(target) Rx(phi), which jumps as m_d
    # passes the vertical
    desired_roll: str = "transported"
    comm_range_m: float = 5000.0
    mesh_drop_rate: float = 0.0
    consensus_rounds: int = 50
    # "one" bridge for the whole swarm, or one "per-aircraft" (a companion computer each, its own
    # estimate from a dynamic consensus over the mesh radio: sitl/lockstep_nodes.py, DESIGN.md
    # section 9); per-aircraft implies estimator "consensus" (scenario_from_mapping sets it)
    bridges: str = "one"
    # the mesh radio between per-aircraft bridges (sitl/radio.py): messages a second per node
    # (one consensus exchange per slot), the delivery latency, and the bytes a second a node may
    # send; comm_range_m and mesh_drop_rate are its range and loss (per direction)
    mesh_rate_hz: float = 10.0
    mesh_latency_ms: float = 20.0
    mesh_bandwidth_bps: float = 1500.0
    bridge_kills: tuple[str, ...] = ()  # "SYSID@T": that aircraft's bridge ends at T
    # per-aircraft: how far (horizontally, m) a node's aircraft may be from the centroid it
    # estimates before it turns back in (controllers.estimators.cohesion); None (the default):
    # COHESION_SHARE of comm_range_m; 0 turns it off (`cohesion_radius_flown_m`)
    cohesion_radius_m: float | None = None
    # the field sensor of each vehicle (aircraft/sensor.py), applied where the vehicle measures:
    # reading = sigma (1 + reading_noise_rel e_rel) + reading_noise_abs e_abs, with e_rel, e_abs
    # unit-variance noise, white (reading_noise_tau_s = 0) or first-order Gauss-Markov of
    # correlation time reading_noise_tau_s; each vehicle's noise its own stream of seed and its
    # system id; reading_rate_hz samples per second, each held until the next (0: a sample at
    # every NAMED_VALUE_FLOAT)
    reading_noise_rel: float = _VEHICLE.reading_noise_rel
    reading_noise_abs: float = _VEHICLE.reading_noise_abs
    reading_noise_tau_s: float = _VEHICLE.reading_noise_tau_s
    reading_rate_hz: float = _VEHICLE.reading_rate_hz

    def __post_init__(self) -> None:
        if _is_nan(self.spread_horizontal_m) and isinstance(self.n, int):
            object.__setattr__(self, "spread_horizontal_m", default_spread_m(self.n))
        # not a field: whether airspeed_mps is the airframe's, for another airframe to take its own
        object.__setattr__(self, "_airspeed_is_the_airframes", self.airspeed_mps is None)
        if self.airspeed_mps is None and self.airframe in airframe_names():
            cruise = load_airframe(self.airframe).cruise_airspeed_mps
            object.__setattr__(self, "airspeed_mps", cruise)
        # and whether separation_m is the airframe's, likewise
        object.__setattr__(self, "_separation_is_the_airframes", self.separation_m is None)
        if self.separation_m is None and self.airframe in airframe_names():
            minimum = load_airframe(self.airframe).guidance.separation_m
            object.__setattr__(self, "separation_m", minimum)
        _validate(self)

    @property
    def airspeed_is_the_airframes(self) -> bool:
        """True when no airspeed was given: airspeed_mps is the airframe's cruise."""
        return self._airspeed_is_the_airframes

    @property
    def separation_is_the_airframes(self) -> bool:
        """True when no separation minimum was given: separation_m is the airframe's."""
        return self._separation_is_the_airframes

    @property
    def cohesion_radius_flown_m(self) -> float:
        """The cohesion radius the nodes fly: cohesion_radius_m, or COHESION_SHARE of the radio's
        range when not given; 0 (no term) with one bridge."""
        if self.bridges != "per-aircraft":
            return 0.0
        if self.cohesion_radius_m is None:
            return COHESION_SHARE * float(self.comm_range_m)
        return float(self.cohesion_radius_m)

    # --- derived ------------------------------------------------------------------------------

    @property
    def geodetic_origin(self) -> GeodeticOrigin:
        return GeodeticOrigin(*self.origin)

    @property
    def source(self) -> np.ndarray:
        return np.asarray(self.source_ned_m, dtype=float)

    def gaussian_field(self) -> GaussianField:
        return GaussianField(tuple(self.source_ned_m), tuple(self.field_scale_m), 1.0)

    def start_positions_ned_m(self) -> np.ndarray:
        """(n, 3) start positions: the `starts` given, else drawn reproducibly from `seed`, at
        least min_separation_m apart."""
        if self.starts is not None:
            return np.array([(north, east, -height) for north, east, height, _ in self.starts])
        rng = np.random.default_rng(self.seed)
        pos: list[np.ndarray] = []
        tries = 0
        while len(pos) < self.n:
            tries += 1
            if tries > 100_000:
                raise key_error(
                    "spread_horizontal_m",
                    f"+-{self.spread_horizontal_m:g} m is too small for {self.n} aircraft at "
                    f"least {self.min_separation_m:g} m apart",
                    "n",
                    "min_separation_m",
                )
            h = self.spread_horizontal_m
            p = np.array(
                [
                    rng.uniform(-h, h),
                    rng.uniform(-h, h),
                    -self.alt_m + rng.uniform(-self.spread_vertical_m, self.spread_vertical_m),
                ]
            )
            if all(np.linalg.norm(p - q) >= self.min_separation_m for q in pos):
                pos.append(p)
        return np.array(pos)

    def start_headings_deg(self) -> np.ndarray:
        """(n,) start headings, deg clockwise from north: each of `starts`, else heading_deg."""
        if self.starts is not None:
            return np.array([float(st[3]) for st in self.starts])
        return np.full(self.n, float(self.heading_deg))

    def vehicle_seed(self, i: int) -> int:
        """The random seed of aircraft i (0-based; JSBSim's and its turbulence's), by
        `turbulence_seeds`."""
        return self.seed * 1000 + i if self.turbulence_seeds == "per-aircraft" else 0

    def vehicles(self) -> list[VehicleDescription]:
        """The description of every aircraft of the scenario: instance i (system id i + 1) at its
        start position, sending to UDP base_port + i when it runs as a process."""
        starts = self.start_positions_ned_m()
        headings = self.start_headings_deg()
        field = self.gaussian_field().spec()
        return [
            VehicleDescription(
                instance=i,
                connect=f"udpout:127.0.0.1:{self.base_port + i}",
                origin=self.geodetic_origin,
                north_m=float(p[0]),
                east_m=float(p[1]),
                alt_m=float(-p[2]),
                heading_deg=float(headings[i]),
                airspeed_mps=float(self.airspeed_mps),
                speedup=float(self.speedup),
                autopilot=self.autopilot,
                field=field,
                airframe=self.airframe,
                physics_hz=float(self.physics_hz),
                control_hz=float(self.control_hz),
                seed=self.vehicle_seed(i),
                wind_ned_mps=tuple(float(w) for w in self.wind_ned_mps),
                turbulence=self.turbulence,
                signing_key_file=self.signing_key_file or None,
                stream_rates_hz=tuple(UNREAD_STREAM_RATES_HZ.items()),
                gcs_connect=f"udpout:127.0.0.1:{self.gcs_port}" if self.gcs_port else NO_GCS,
                reading_noise_rel=float(self.reading_noise_rel),
                reading_noise_abs=float(self.reading_noise_abs),
                reading_noise_tau_s=float(self.reading_noise_tau_s),
                reading_rate_hz=float(self.reading_rate_hz),
                reading_seed=self.seed,
            )
            for i, p in enumerate(starts)
        ]

    def fault_plan(self) -> FaultPlan:
        return FaultPlan(
            drop_rate=self.drop_rate,
            latency_ms=self.latency_ms,
            jitter_ms=self.jitter_ms,
            link_outages=tuple(parse_outage(o) for o in self.link_outages),
            kills=tuple(parse_kill(k) for k in self.kills),
        )

    def signing_key(self) -> bytes | None:
        """The signing key, read from signing_key_file; None without one."""
        if not self.signing_key_file:
            return None
        try:
            return load_signing_key(self.signing_key_file)
        except SigningKeyError as exc:
            raise key_error("signing_key_file", str(exc)) from None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


_CHOICES = {
    "model": ("jsbsim", "unicycle"),
    "autopilot": tuple(p.value for p in Personality),
    "field": ("measured", "virtual"),
    "turbulence": TURBULENCE,
    "turbulence_seeds": TURBULENCE_SEEDS,
    "estimator": ("central", "consensus"),
    "bridges": BRIDGES,
    "ascent": ASCENT_FORMS,
    "desired_roll": DESIRED_ROLLS,
}
_VECTORS = {"origin": 3, "source_ned_m": 3, "field_scale_m": 3, "wind_ned_mps": 3}
_STRING_LISTS = ("link_outages", "kills", "bridge_kills")
_FAULT_KEYS = (
    ("drop rate", "drop_rate"),
    ("latency", "latency_ms"),
    ("jitter", "jitter_ms"),
    ("link outage", "link_outages"),
    ("kill", "kills"),
)


def _validate(s: SwarmScenario) -> None:
    bad = key_error

    if not isinstance(s.airframe, str) or s.airframe not in airframe_names():
        raise bad(
            "airframe",
            f"unknown airframe {s.airframe!r}; known: {', '.join(airframe_names())}",
        )
    for f in dataclasses.fields(s):
        v = getattr(s, f.name)
        if v is None and f.type == "float | None":
            continue  # not given: its default is derived (cohesion_radius_flown_m)
        if f.name in _VECTORS:
            if not (isinstance(v, (tuple, list)) and len(v) == _VECTORS[f.name]):
                raise bad(f.name, f"needs {_VECTORS[f.name]} numbers, got {v!r}")
            if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in v):
                raise bad(f.name, f"needs finite numbers, got {v!r}")
        elif f.name in _STRING_LISTS:
            if not (isinstance(v, (tuple, list)) and all(isinstance(x, str) for x in v)):
                raise bad(f.name, f"needs a list of strings, got {v!r}")
        elif f.type in ("int",):
            if isinstance(v, bool) or not isinstance(v, int):
                raise bad(f.name, f"must be an integer, got {v!r}")
        elif f.type in ("float", "float | None"):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise bad(f.name, f"must be a finite number, got {v!r}")
        elif f.type in ("bool",):
            if not isinstance(v, bool):
                raise bad(f.name, f"must be true or false, got {v!r}")
        elif f.type in ("str",):
            if not isinstance(v, str):
                raise bad(f.name, f"must be a string, got {v!r}")
    for key, choices in _CHOICES.items():
        if why := checks.one_of(getattr(s, key), choices):
            raise bad(key, why)
    if s.seed < 0:
        raise bad("seed", f"must be an integer >= 0, got {s.seed}")
    if s.turbulence_seeds == "per-aircraft" and s.vehicle_seed(s.n - 1) > MAX_SEED:
        raise bad(
            "seed",
            f"with turbulence_seeds = 'per-aircraft' aircraft i takes seed * 1000 + i, which must "
            f"stay within JSBSim's random seed (at most {MAX_SEED}): seed at most "
            f"{(MAX_SEED - (s.n - 1)) // 1000} for {s.n} aircraft, got {s.seed}",
        )
    if s.n < (MIN_AIRCRAFT if s.starts is None else MIN_AIRCRAFT_WITH_STARTS):
        raise bad(
            "n",
            f"must be at least {MIN_AIRCRAFT} (fewer cannot span 3D; {MIN_AIRCRAFT_WITH_STARTS} "
            f"or {MIN_AIRCRAFT - 1} only with explicit starts, where each holds its course), "
            f"got {s.n}",
        )
    if s.n < MIN_AIRCRAFT and s.model != "jsbsim":
        raise bad(
            "n",
            f"{s.n} aircraft hold their course, which the ideal unicycles (model "
            f"{s.model!r}: the paper's law alone) have no form of: at least {MIN_AIRCRAFT}, or "
            "model 'jsbsim'",
            "model",
        )
    if s.n > 500:
        raise bad("n", f"at most 500 aircraft, got {s.n}")
    if not MIN_T_END_S <= s.t_end_s <= MAX_T_END_S:
        raise bad(
            "t_end_s",
            f"must be in [{MIN_T_END_S:g}, {MAX_T_END_S:g}] s (the series logs at 8 Hz), "
            f"got {s.t_end_s}",
        )
    for key in ("latency_ms", "jitter_ms"):
        if why := checks.in_interval(getattr(s, key), 0.0, MAX_LATENCY_MS, "ms"):
            raise bad(key, why)
    if why := checks.positive(s.airspeed_mps):
        raise bad("airspeed_mps", why)
    _validate_sensor(s)

    if not 50 < s.alt_m <= MAX_EXTENT_M:
        raise bad(
            "alt_m",
            f"must be more than 50 m above the origin and at most {MAX_EXTENT_M:g} m, got "
            f"{s.alt_m:g}",
        )
    if why := checks.in_interval(s.heading_deg, -360.0, 360.0, "deg"):
        raise bad("heading_deg", why)
    if why := checks.in_interval(s.min_separation_m, 0.0, MAX_EXTENT_M, "m"):
        raise bad(
            "min_separation_m",
            why,
        )
    if why := checks.in_interval(s.separation_m, 0.0, MAX_SEPARATION_M, "m"):
        raise bad("separation_m", why + " (0 turns the separation term off)")
    if s.cohesion_radius_m is not None and (
        why := checks.in_interval(s.cohesion_radius_m, 0.0, MAX_COHESION_RADIUS_M, "m")
    ):
        raise bad("cohesion_radius_m", why + " (0 turns the cohesion term off)")
    if why := checks.in_interval(s.dispersion_floor_m2, 0.0, MAX_DISPERSION_FLOOR_M2, "m^2"):
        raise bad("dispersion_floor_m2", why + " (0 turns the dispersion term off)")
    _validate_starts(s)
    if s.spread_horizontal_m > MAX_EXTENT_M:
        raise bad(
            "spread_horizontal_m",
            f"must be at most {MAX_EXTENT_M:g} m (the local frame is flat about the origin), "
            f"got {s.spread_horizontal_m:g}",
        )
    if s.spread_vertical_m >= s.alt_m - 50:
        raise bad(
            "spread_vertical_m",
            f"{s.spread_vertical_m:g} m about a start height of {s.alt_m:g} m would start "
            "aircraft within 50 m of the origin's height",
            "alt_m",
        )
    if -s.source_ned_m[2] + s.origin[2] <= 0:
        raise bad(
            "source_ned_m",
            f"puts the source at {s.origin[2] - s.source_ned_m[2]:.0f} m above sea level, "
            "inside the ground (down is negative above the origin)",
            "origin",
        )
    if s.source_ned_m[2] > 0:
        raise bad("source_ned_m", "puts the source below the origin, inside the ground")
    lo, hi = FIELD_SCALE_RANGE_M
    if not all(lo <= v <= hi for v in s.field_scale_m):
        raise bad(
            "field_scale_m",
            f"scales must be in [{lo:g}, {hi:g}] m (no smaller than an aircraft, no larger "
            f"than the Earth), got {', '.join(f'{v:g}' for v in s.field_scale_m)}",
        )
    for key in ("spread_horizontal_m", "spread_vertical_m"):
        if getattr(s, key) <= 0:
            raise bad(key, f"must be > 0 m (a flat swarm cannot span 3D), got {getattr(s, key)}")
    lowest_m, lowest_from = s.alt_m - s.spread_vertical_m, ("alt_m", "spread_vertical_m")
    if s.starts is not None:
        lowest_m, lowest_from = min(st[2] for st in s.starts), ("starts",)
    if not 0 <= s.min_height_m < lowest_m:
        raise bad(
            "min_height_m",
            f"must be >= 0 and below the lowest start height ({lowest_m:g} m), got "
            f"{s.min_height_m}",
            *lowest_from,
        )
    if not 0 < s.mu_star_rad < math.pi:
        raise bad("mu_star_rad", f"must be in (0, pi), got {s.mu_star_rad}")
    for key in ("physics_hz", "control_hz", "setpoint_hz"):
        if getattr(s, key) <= 0:
            raise bad(key, f"must be > 0 Hz, got {getattr(s, key)}")
    if s.physics_hz % s.control_hz:
        raise bad(
            "control_hz",
            f"{s.control_hz} Hz does not divide the physics rate {s.physics_hz} Hz",
            "physics_hz",
        )
    if s.physics_hz % s.setpoint_hz:
        raise bad(
            "setpoint_hz",
            f"{s.setpoint_hz} Hz does not divide the physics rate {s.physics_hz} Hz",
            "physics_hz",
        )
    if s.setpoint_hz < 20:
        raise bad("setpoint_hz", f"must be at least 20 Hz, got {s.setpoint_hz}")
    if why := checks.in_interval(s.speedup, 0.0, MAX_SPEEDUP, open_low=True):
        raise bad("speedup", why)
    if not 1024 <= s.base_port <= 65535 - s.n:
        raise bad(
            "base_port", f"must leave room for {s.n} ports below 65536, got {s.base_port}", "n"
        )
    if s.gcs_port != 0 and not 1024 <= s.gcs_port <= 65535:
        raise bad("gcs_port", f"must be 0 (none) or in [1024, 65535], got {s.gcs_port}")
    if not s.comm_range_m > 0.0:
        raise bad("comm_range_m", f"must be > 0 m, got {s.comm_range_m}")
    if not 0.0 <= s.mesh_drop_rate < 1.0:
        raise bad("mesh_drop_rate", f"must be in [0, 1), got {s.mesh_drop_rate}")
    if not 1 <= s.consensus_rounds <= MAX_CONSENSUS_ROUNDS:
        raise bad(
            "consensus_rounds",
            f"must be in [1, {MAX_CONSENSUS_ROUNDS}], got {s.consensus_rounds}",
        )
    if s.estimator == "consensus" and s.bridges == "one" and (s.realtime or s.model != "jsbsim"):
        raise bad(
            "estimator",
            "consensus in one bridge is lockstep-only (the jsbsim model without --realtime); "
            "use estimator central there, or bridges per-aircraft",
            "realtime",
            "model",
        )
    _validate_mesh(s)
    if why := checks.either(s.on_takeover, ON_TAKEOVER):
        raise bad("on_takeover", why)
    try:
        GeodeticOrigin(*s.origin)
    except ValueError as exc:
        raise bad("origin", str(exc)) from None
    try:
        plan = s.fault_plan()
    except FaultSpecError as exc:
        text = str(exc)
        key = next((k for word, k in _FAULT_KEYS if text.startswith(word)), "drop_rate")
        raise bad(key, text, *(("latency_ms",) if key == "jitter_ms" else ())) from None
    for key, specs, faults in (
        ("link_outages", s.link_outages, plan.link_outages),
        ("kills", s.kills, plan.kills),
    ):
        for text, (sysid, t0, *_) in zip(specs, faults, strict=True):
            if not 1 <= sysid <= s.n:
                raise bad(key, f"{text!r}: system id {sysid} is not one of 1..{s.n}", "n")
            if t0 >= s.t_end_s:
                # a campaign that sweeps t_end_s meets this too: a run that cannot have its
                # fault is not the run its row would say it is
                what = "starts" if key == "link_outages" else "is"
                raise bad(
                    key,
                    f"{text!r} {what} at {t0:g} s, not before the run's end "
                    f"(t_end_s = {s.t_end_s:g} s): it would never happen",
                    "t_end_s",
                )
    if any(abs(w) > 40.0 for w in s.wind_ned_mps):
        raise bad("wind_ned_mps", f"wind above 40 m/s is beyond the airframe, got {s.wind_ned_mps}")


MIN_START_HEIGHT_M = 50.0
"""No aircraft starts within 50 m of the origin's height (as alt_m and spread_vertical_m)."""


def _validate_starts(s: SwarmScenario) -> None:
    """`starts`: None, or one [north_m, east_m, height_m, heading_deg] per aircraft, each four
    finite numbers, north and east within MAX_EXTENT_M, the height more than MIN_START_HEIGHT_M
    above the origin and at most MAX_EXTENT_M, the heading in [-360, 360] deg, and every pair at
    least min_separation_m apart (in 3D); a refusal names the key and the aircraft (system id
    i + 1)."""
    starts = s.starts
    if starts is None:
        return

    def bad(why: str, *related: str) -> ScenarioError:
        return key_error("starts", why, *related)

    if not isinstance(starts, (tuple, list)):
        raise bad(f"needs a list of [{', '.join(START_FIELDS)}], one per aircraft, got {starts!r}")
    if len(starts) != s.n:
        raise bad(f"needs one start per aircraft (n = {s.n}), got {len(starts)}", "n")
    for i, st in enumerate(starts):
        who = f"aircraft {i + 1}"
        if not isinstance(st, (tuple, list)) or len(st) != len(START_FIELDS):
            raise bad(f"{who}: needs [{', '.join(START_FIELDS)}], got {st!r}")
        if not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in st
        ):
            raise bad(f"{who}: needs four finite numbers, got {st!r}")
        north, east, height, heading = st
        if abs(north) > MAX_EXTENT_M or abs(east) > MAX_EXTENT_M:
            raise bad(
                f"{who}: north and east must be within +-{MAX_EXTENT_M:g} m of the origin (the "
                f"local frame is flat about it), got {north:g}, {east:g}"
            )
        if not MIN_START_HEIGHT_M < height <= MAX_EXTENT_M:
            raise bad(
                f"{who}: height_m must be more than {MIN_START_HEIGHT_M:g} m above the origin "
                f"and at most {MAX_EXTENT_M:g} m, got {height:g}"
            )
        if why := checks.in_interval(heading, -360.0, 360.0, "deg"):
            raise bad(f"{who}: heading_deg {why}")
    pos = s.start_positions_ned_m()
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    d[np.diag_indices(len(pos))] = np.inf
    i, j = np.unravel_index(np.argmin(d), d.shape)
    if d[i, j] < s.min_separation_m:
        raise bad(
            f"aircraft {i + 1} and {j + 1} start {d[i, j]:.3g} m apart, closer than "
            f"min_separation_m ({s.min_separation_m:g} m)",
            "min_separation_m",
        )


def _validate_mesh(s: SwarmScenario) -> None:
    """The per-aircraft bridges' keys and the mesh radio's."""
    bad = key_error
    if s.bridges == "per-aircraft":
        if s.estimator != "consensus":
            raise bad(
                "bridges",
                f"per-aircraft bridges each estimate from the mesh (estimator consensus); "
                f"estimator {s.estimator!r} is one bridge's",
                "estimator",
            )
        if s.model != "jsbsim":
            raise bad("bridges", f"per-aircraft needs model jsbsim, got {s.model!r}", "model")
        if s.n > MAX_NODES:
            raise bad("bridges", f"per-aircraft takes at most {MAX_NODES} aircraft, got {s.n}", "n")
    if why := checks.in_interval(s.mesh_rate_hz, 0.0, float(s.setpoint_hz), "Hz", open_low=True):
        raise bad("mesh_rate_hz", why + " (one exchange per slot, at most one per setpoint tick)",
                  "setpoint_hz")  # fmt: skip
    # a message goes at the first setpoint tick of its slot and must arrive by the next slot
    room_ms = 1000.0 / s.mesh_rate_hz - 1000.0 / s.setpoint_hz
    if why := checks.in_interval(s.mesh_latency_ms, 0.0, max(room_ms, 0.0), "ms"):
        raise bad(
            "mesh_latency_ms",
            f"{why}: a message sent up to one setpoint tick into its slot and later than the "
            f"slot's end (1000 / mesh_rate_hz - 1000 / setpoint_hz = {room_ms:.1f} ms) misses "
            "its exchange",
            "mesh_rate_hz",
            "setpoint_hz",
        )
    if why := checks.positive(s.mesh_bandwidth_bps):
        raise bad("mesh_bandwidth_bps", why)
    if s.bridge_kills and s.bridges != "per-aircraft":
        raise bad("bridge_kills", "ends a per-aircraft bridge: needs bridges per-aircraft",
                  "bridges")  # fmt: skip
    for text in s.bridge_kills:
        try:
            sysid, t = parse_kill(text, "bridge kill")
        except FaultSpecError as exc:
            raise bad("bridge_kills", str(exc)) from None
        if not 1 <= sysid <= s.n:
            raise bad("bridge_kills", f"{text!r}: system id {sysid} is not one of 1..{s.n}", "n")
        if t >= s.t_end_s:
            raise bad("bridge_kills", f"{text!r} is at {t:g} s, not before the run's end "
                      f"(t_end_s = {s.t_end_s:g} s): it would never happen", "t_end_s")  # fmt: skip


def bridge_kill_times(s: SwarmScenario) -> dict[int, float]:
    """{node index: when its bridge ends} from bridge_kills (the earliest per aircraft)."""
    out: dict[int, float] = {}
    for text in s.bridge_kills:
        sysid, t = parse_kill(text)
        out[sysid - 1] = min(t, out.get(sysid - 1, math.inf))
    return out


def _validate_sensor(s: SwarmScenario) -> None:
    """The reading noise's and the reading rate's keys: each in its range, and only where a
    vehicle's sensor gives the readings (field "measured", model "jsbsim")."""
    for key, hi, unit in (
        ("reading_noise_rel", MAX_NOISE_REL, ""),
        ("reading_noise_abs", MAX_NOISE_ABS, ""),
        ("reading_noise_tau_s", MAX_TAU_S, "s"),
        ("reading_rate_hz", MAX_RATE_HZ, "Hz"),
    ):
        if why := checks.in_interval(getattr(s, key), 0.0, hi, unit):
            raise key_error(key, why)
    sensed = [k for k in ("reading_noise_rel", "reading_noise_abs") if getattr(s, k) > 0.0]
    if s.reading_rate_hz > 0.0:
        sensed.append("reading_rate_hz")
    for key in sensed:
        if s.field != "measured":
            raise key_error(
                key,
                f"is the vehicles' sensor's, and field {s.field!r} reads no sensor (the "
                "coordinator evaluates the field itself): use field 'measured'",
                "field",
            )
        if s.model != "jsbsim":
            raise key_error(
                key,
                f"is the vehicles' sensor's, and model {s.model!r} has no vehicles: use model "
                "'jsbsim'",
                "model",
            )


def field_names() -> list[str]:
    return [f.name for f in dataclasses.fields(SwarmScenario)]


KEY_HELP: dict[str, tuple[str, str]] = {
    "n": (
        "",
        f"number of aircraft, {MIN_AIRCRAFT} to 500 ({MIN_AIRCRAFT_WITH_STARTS} with starts)",
    ),
    "seed": ("", "start positions (and the link and mesh faults) are drawn from it"),
    "t_end_s": ("s", "simulated duration"),
    "model": ("", "jsbsim (the aircraft through MAVLink) or unicycle (the paper's ideal ones)"),
    "airframe": ("", f"the airframe catalogue's aircraft: {', '.join(airframe_names())}"),
    "autopilot": ("", "vehicle personality: " + ", ".join(p.value for p in Personality)),
    "airspeed_mps": ("m/s", "commanded and trim airspeed"),
    "origin": ("deg, deg, m", "the local frame's origin: latitude, longitude, height above sea"),
    "alt_m": ("m", "mean start height above the origin"),
    "heading_deg": ("deg", "common start heading, clockwise from north, in [-360, 360]"),
    "spread_horizontal_m": (
        "m",
        f"start positions uniform in +- this north and east; not given: {DEFAULT_SPREAD_M:g} up to "
        f"ten aircraft, {DEFAULT_SPREAD_M:g} sqrt(n / 10) beyond",
    ),
    "spread_vertical_m": ("m", "and +- this in height about alt_m"),
    "min_separation_m": ("m", "no two aircraft start closer than this, >= 0"),
    "starts": (
        "m, m, m, deg",
        "explicit starts, one [north_m, east_m, height_m, heading_deg] per aircraft (n follows "
        "when not given; 2 or 3 aircraft then fly, each holding its course): replace the drawn "
        "positions and heading_deg",
    ),
    "separation_m": (
        "m",
        f"the guidance's separation minimum between two aircraft, in [0, {MAX_SEPARATION_M:g}]; "
        "0 turns the separation term off",
    ),
    "dispersion_floor_m2": (
        "m^2",
        f"the dispersion term's floor on lambda_min(P), in [0, {MAX_DISPERSION_FLOOR_M2:g}]; 0 "
        "turns it off",
    ),
    "cohesion_radius_m": (
        "m",
        "per-aircraft: how far a node's aircraft may be from the centroid it estimates before it "
        f"turns back in, in [0, {MAX_COHESION_RADIUS_M:g}]; not given: {COHESION_SHARE:g} of "
        "comm_range_m; "
        "0 turns it off",
    ),
    "source_ned_m": ("m", "the source, north, east, down of the origin (down < 0 is up)"),
    "field_scale_m": (
        "m",
        f"the Gaussian field's scale lengths, north, east, down, each in "
        f"[{FIELD_SCALE_RANGE_M[0]:g}, {FIELD_SCALE_RANGE_M[1]:g}]",
    ),
    "field": ("", "where sigma comes from: measured (each vehicle sends it) or virtual"),
    "mu_star_rad": ("rad", "the law's mu* (Prop. 2; k1 = sqrt(2) omega_max / mu*)"),
    "min_height_m": ("m", "below this height above the origin an aircraft climbs back"),
    "physics_hz": ("Hz", "JSBSim's step rate"),
    "control_hz": ("Hz", "the flight stack's rate loop; divides physics_hz"),
    "setpoint_hz": ("Hz", "the bridge's setpoint rate, >= 20; divides physics_hz"),
    "speedup": ("", f"real time only: simulated s per wall s, at most {MAX_SPEEDUP:g}"),
    "realtime": ("", "one vehicle process per aircraft, paced to the wall clock"),
    "base_port": ("", "real time only: vehicle i sends to UDP base_port + i"),
    "drop_rate": ("", "probability that a datagram is lost, each way, in [0, 1)"),
    "latency_ms": ("ms", f"link latency, up to {MAX_LATENCY_MS:g}"),
    "jitter_ms": ("ms", "link jitter (uniform +-), at most latency_ms"),
    "link_outages": ("s", 'list of "SYSID@T0-T1": nothing to or from SYSID in [T0, T1)'),
    "kills": ("s", 'list of "SYSID@T": aircraft SYSID is lost at T, before t_end_s'),
    "wind_ned_mps": ("m/s", "steady wind (the air's velocity), north, east, down"),
    "turbulence": ("", "Dryden turbulence: " + ", ".join(TURBULENCE)),
    "turbulence_seeds": (
        "",
        "shared (every aircraft's gusts seeded 0, whatever seed) or per-aircraft",
    ),
    "signing_key_file": ("", 'MAVLink 2 signing key (32 raw bytes or 64 hex digits); "": none'),
    "gcs_port": ("", "real time only: every vehicle's ground-station UDP port; 0: none"),
    "on_takeover": ("", "when a pilot takes one aircraft: drop it, or release-all"),
    "estimator": ("", "central (one L_sigma) or consensus (each aircraft its own)"),
    "ascent": ("", "m_d from L_sigma: " + ", ".join(ASCENT_FORMS)),
    "desired_roll": ("", "R_d from m_d: " + ", ".join(DESIRED_ROLLS)),
    "comm_range_m": ("m", "consensus: aircraft within this range hear each other"),
    "mesh_drop_rate": ("", "consensus: probability a mesh link is lost for a tick, in [0, 1)"),
    "consensus_rounds": ("", f"consensus: rounds per control tick, 1 to {MAX_CONSENSUS_ROUNDS}"),
    "bridges": (
        "",
        "one bridge for the swarm, or per-aircraft (a node each over the mesh radio; implies "
        "estimator consensus)",
    ),
    "mesh_rate_hz": ("Hz", "per-aircraft: mesh messages a second per node, at most setpoint_hz"),
    "mesh_latency_ms": (
        "ms",
        "per-aircraft: mesh delivery latency, at most 1000 / mesh_rate_hz - 1000 / setpoint_hz",
    ),
    "mesh_bandwidth_bps": ("B/s", "per-aircraft: bytes a second a node may send on the mesh"),
    "bridge_kills": ("s", 'per-aircraft: list of "SYSID@T": that aircraft\'s bridge ends at T'),
    "reading_noise_rel": (
        "",
        f"each vehicle's field sensor: noise standard deviation relative to the reading, in "
        f"[0, {MAX_NOISE_REL:g}] (0: exact)",
    ),
    "reading_noise_abs": ("", "and absolute, >= 0, in the field's unit (0: none)"),
    "reading_noise_tau_s": (
        "s",
        "the reading noise's correlation time: first-order Gauss-Markov, 0: white",
    ),
    "reading_rate_hz": (
        "Hz",
        "the sensor's samples per second, each held until the next; 0: one every 'sigma' sent",
    ),
}
"""What each scenario key is, and its unit ("" for none): the command lines' --help lists
every key from it, with SwarmScenario's defaults (a test keeps it and the fields one set)."""


def toml_text(value) -> str:
    """A scenario value as a scenario file writes it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(toml_text(v) for v in value) + "]"
    return repr(value)


def describe_keys(default: SwarmScenario | None = None) -> list[tuple[str, str, str, str]]:
    """Every scenario key as (key, its default as TOML, unit, what it is)."""
    d = default or SwarmScenario()
    missing = [k for k in field_names() if k not in KEY_HELP]
    if missing:  # pragma: no cover - a key added without its help
        raise RuntimeError(f"scenario key(s) without help: {', '.join(missing)}")
    shown = {k: toml_text(getattr(d, k)) for k in field_names()}
    if d.airspeed_is_the_airframes:
        shown["airspeed_mps"] = f"{AIRFRAMES_CRUISE} ({d.airspeed_mps:g} for the {d.airframe})"
    if d.separation_is_the_airframes:
        shown["separation_m"] = f"{AIRFRAMES_SEPARATION} ({d.separation_m:g} for the {d.airframe})"
    if d.starts is None:
        shown["starts"] = "none (drawn from seed)"
    if d.cohesion_radius_m is None:
        shown["cohesion_radius_m"] = f"{COHESION_SHARE:g} of comm_range_m"
    return [(k, shown[k], *KEY_HELP[k]) for k in field_names()]


def keys_help(intro: str, flags: dict[str, str] | None = None, width: int = 98) -> str:
    """A --help epilog: `intro`, then one entry per scenario key, "key = default unit: what"
    (with the flag that sets it, from `flags`), from KEY_HELP and SwarmScenario's defaults, so
    that it cannot go stale."""
    flags = flags or {}
    lines = [textwrap.fill(intro, width)]
    for key, default, unit, what in describe_keys():
        head = f"{key} = {default}" + (f" {unit}" if unit else "")
        flag = f" ({flags[key]})" if key in flags else ""
        lines.append(
            textwrap.fill(
                f"{head}: {what}{flag}",
                width,
                initial_indent="  ",
                subsequent_indent="      ",
                break_on_hyphens=False,
            )
        )
    return "\n".join(lines)


def _coerce(key: str, value):
    """TOML gives ints for whole numbers and lists for vectors: bring them to the field types."""
    ftype = {f.name: f.type for f in dataclasses.fields(SwarmScenario)}[key]
    if key in _STRING_LISTS:
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, (list, tuple)):
            raise key_error(key, f"needs a list of strings, got {value!r}")
        return tuple(value)
    if key == "starts":
        if not isinstance(value, (list, tuple)) or not all(
            isinstance(st, (list, tuple)) for st in value
        ):
            raise key_error(
                key, f"needs a list of [{', '.join(START_FIELDS)}], one per aircraft, got {value!r}"
            )
        # whole numbers as floats; anything else is left for _validate_starts to name
        return tuple(
            tuple(float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in st)
            for st in value
        )
    if key in _VECTORS:
        if not isinstance(value, (list, tuple)):
            raise key_error(key, f"needs a list of numbers, got {value!r}")
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise key_error(key, f"needs numbers, got {value!r}")
        return tuple(float(v) for v in value)
    if ftype == "float" and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def scenario_from_mapping(values: dict, base: SwarmScenario | None = None) -> SwarmScenario:
    """A scenario from `base` (default: the embedded one) with `values` replacing its keys."""
    known = set(field_names())
    unknown = sorted(set(values) - known)
    if unknown:
        raise ScenarioError(
            f"unknown scenario key(s) {', '.join(map(repr, unknown))}; known keys: "
            f"{', '.join(sorted(known))}"
        )
    changes = {k: _coerce(k, v) for k, v in values.items()}
    for k, v in changes.items():
        # NaN is the scenario's own "not given" (spread_horizontal_m): never a value
        if _is_nan(v) or (isinstance(v, tuple) and any(_is_nan(x) for x in v)):
            raise key_error(k, "must be a number, got nan")
    base = base or SwarmScenario()
    if "airspeed_mps" not in changes and base.airspeed_is_the_airframes:
        # an airspeed nobody gave stays the airframe's cruise, also in the scenario made here
        # (so that a file without one, then --airframe, flies that airframe's own cruise)
        changes["airspeed_mps"] = None
    if "separation_m" not in changes and base.separation_is_the_airframes:
        changes["separation_m"] = None  # likewise the airframe's separation minimum
    if isinstance(changes.get("starts"), tuple) and "n" not in changes:
        # starts without n: one aircraft per start
        changes["n"] = len(changes["starts"])
    if (
        changes.get("bridges") == "per-aircraft"
        and "estimator" not in changes
        and base.estimator == "central"
    ):
        # per-aircraft bridges estimate from the mesh: consensus unless central is asked for
        # (which the checks then refuse, naming both keys)
        changes["estimator"] = "consensus"
    if (
        "n" in changes
        and "spread_horizontal_m" not in changes
        and isinstance(changes["n"], int)
        and base.spread_horizontal_m == default_spread_m(base.n)
    ):
        # another swarm size keeps the default density unless a spread is given
        changes["spread_horizontal_m"] = math.nan
    return dataclasses.replace(base, **changes)


def read_toml(path: Path, what: str, error: type[Exception]) -> dict:
    """The tables of a TOML file; `error` naming the file (as `what`) when it cannot be read, is
    not UTF-8 or is not TOML."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"cannot read {what} {str(path)!r}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise error(
            f"{what} {str(path)!r} is not UTF-8 text (byte {exc.start}): a TOML file is"
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what} {str(path)!r} is not valid TOML: {exc}") from None


def load_scenario(path: str | Path, base: SwarmScenario | None = None) -> SwarmScenario:
    """A scenario from a TOML file; ScenarioError naming the file and the key otherwise."""
    p = Path(path)
    values = read_toml(p, "scenario file", ScenarioError)
    for k, v in values.items():
        if isinstance(v, dict):
            raise ScenarioError(f"scenario file {str(p)!r}: key {k!r} is a table; keys are flat")
    try:
        return scenario_from_mapping(values, base)
    except ScenarioError as exc:
        raise ScenarioError(f"scenario file {str(p)!r}: {exc}") from None
