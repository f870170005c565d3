"""What one simulated vehicle is, how it is built, and its command line.

- `VehicleDescription` holds everything a simulated vehicle is: airframe, autopilot personality,
  start state, physics and control rates, telemetry rates, signing key file, weather, random seed
  and the endpoint address. Every vehicle default of the project lives here.
- A scenario produces the description of each of its aircraft (`SwarmScenario.vehicles()`).
- `build_vehicle(description)` is the one builder: lockstep calls it in-process, and the vehicle
  process (`python -m sitl.vehicle`) calls it on the description it parsed from its command line.
- `description.to_argv()` is the exact inverse of the vehicle's command line (`from_argv`): a real
  time runner starts `python -m sitl.vehicle *description.to_argv()` and the process rebuilds the
  same description, float for float, so every setting is forwarded by construction.

Angles are in degrees and heights are above the origin at this edge only (DESIGN.md section 2);
`build_vehicle` turns them into the SI and local NED values the aircraft takes.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from dataclasses import dataclass

from aircraft.fdm import DEFAULT_ORIGIN, Aircraft
from aircraft.flight_stack import FlightStack, control_decimation
from aircraft.sensor import (
    MAX_NOISE_ABS,
    MAX_NOISE_REL,
    MAX_RATE_HZ,
    MAX_TAU_S,
    FieldSensor,
    ReadingNoise,
    sensor_rng,
)
from bridge.dialects import dialect_for
from bridge.endpoint import DEFAULT_RATES_HZ, VehicleEndpoint
from bridge.signing import SigningKeyError, load_signing_key
from bridge.transport import TransportError, normalise_url
from controllers import checks
from controllers.airframes import REFERENCE_AIRFRAME, load_airframe
from controllers.errors import FdmError
from controllers.fields import FieldSpecError, parse_field_spec
from controllers.geodesy import GeodeticOrigin
from controllers.types import DEFAULT_AIRSPEED_MPS, ParamSpec, Personality

BASE_PORT = 14540
"""Instance I sends to UDP BASE_PORT + I, as PX4's multi-vehicle SITL."""
MAX_INSTANCE = 254  # system ids 1..255
GCS_PORT = 14550
"""Every vehicle also sends to UDP GCS_PORT, where QGroundControl and MAVProxy listen (PX4 SITL's
ground-station link)."""
GCS_CONNECT = f"udpout:127.0.0.1:{GCS_PORT}"
NO_GCS = "none"
DEFAULT_FIELD_SPEC = "gaussian:2500,1500,-450:1200,1200,600"
"""The scenario's default source (sitl.scenario, and python -m bridge's README command): 2.9 km
north-east of the origin, 450 m up, 1.2 km wide and 600 m high."""
TURBULENCE = ("none", "light", "moderate", "severe")
MAX_WIND_MPS = 40.0
"""Steady wind above this (per component) is beyond any airframe of the catalogue."""
MAX_SPEEDUP = 1000.0
SIGNING_STATE = ("require", "new")
"""`--signing-state`: what a keyed vehicle does when its signing state file (beside the key,
bridge.signing.signing_state_path) does not exist yet. `require` (the default) refuses to start;
`new` starts a new one, with a warning. Both take up a file that exists and refuse one that
cannot be written."""
MAX_SEED = 2**31 - 1
"""JSBSim's random seed, simulation/randomseed, is a C int (FGFDMExec::SRand(int), tied in
FGFDMExec.cpp): measured with JSBSim 1.3.3, 2**31 - 1 reads back as written and 2**31 (or any
larger value) as -2147483648, so a larger seed would silently be another one."""


def default_swarm_start(instance: int) -> tuple[float, float, float]:
    """(north_m, east_m, alt_m) where aircraft `instance` of the default scenario starts
    (`sitl.scenario.SwarmScenario`, seed 1: `python -m sitl.swarm`'s deployment): for instances
    0-9 that of the ten-aircraft swarm (the first N of it are `--n N`'s for every N <= 10, as the
    draws come in order), for instance I >= 10 that of the default swarm of I + 1 aircraft (whose
    spread grows with its size). `python -m sitl.vehicle --instance I` starts there unless its
    command line gives the position, so that N vehicles started by instance alone form the
    default swarm's deployment, which spans 3D (lambda_min(P) = 10 m^2 for the first four)."""
    from sitl.scenario import SwarmScenario  # sitl.scenario builds on this module

    n = max(SwarmScenario().n, instance + 1)
    north, east, down = SwarmScenario(n=n).start_positions_ned_m()[instance]
    return (float(north), float(east), float(-down))


class VehicleDescriptionError(ValueError):
    """A vehicle description that cannot run; the message names the value and the reason."""


@dataclass(frozen=True, slots=True)
class VehicleDescription:
    """One simulated vehicle. Angles in degrees, heights above the origin (this edge only).

    `alt_m` is the height above the origin (local NED down = -alt_m); `connect` None means
    `udpout:127.0.0.1:{BASE_PORT + instance}`. `stream_rates_hz` overrides the endpoint's
    telemetry rates ((message name, Hz) pairs; 0 turns a stream off). `seed` is the random seed
    of JSBSim and of the turbulence. `speedup` paces a vehicle process (simulated s per wall s);
    lockstep runs ignore it and the address. The field sensor (aircraft/sensor.py): reading
    noise relative to the reading and absolute (standard deviations), its correlation time (0:
    white), the reading rate (0: a sample at every NAMED_VALUE_FLOAT) and `reading_seed`, the
    run's seed, from which with the system id the vehicle's own noise stream is drawn.
    """

    instance: int = 0
    connect: str | None = None
    origin: GeodeticOrigin = DEFAULT_ORIGIN
    north_m: float = 0.0
    east_m: float = 0.0
    alt_m: float = 300.0
    heading_deg: float = 0.0
    airspeed_mps: float = DEFAULT_AIRSPEED_MPS
    speedup: float = 1.0
    autopilot: str = Personality.PX4.value
    field: str = DEFAULT_FIELD_SPEC
    airframe: str = REFERENCE_AIRFRAME
    physics_hz: float = 120.0
    control_hz: float = 60.0
    seed: int = 0
    wind_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence: str = "none"
    signing_key_file: str | None = None  # 32 raw bytes or 64 hex digits
    signing_state: str = SIGNING_STATE[0]  # with a key and no state file: refuse, or start anew
    stream_rates_hz: tuple[tuple[str, float], ...] = ()
    gcs_connect: str = GCS_CONNECT
    reading_noise_rel: float = 0.0
    reading_noise_abs: float = 0.0
    reading_noise_tau_s: float = 0.0
    reading_rate_hz: float = 0.0
    reading_seed: int = 0

    @property
    def sysid(self) -> int:
        return self.instance + 1

    @property
    def url(self) -> str:
        return self.connect or f"udpout:127.0.0.1:{BASE_PORT + self.instance}"

    @property
    def start_ned_m(self) -> tuple[float, float, float]:
        return (self.north_m, self.east_m, -self.alt_m)

    def load_signing_key(self) -> bytes | None:
        """The signing key read from `signing_key_file` (None without one). Read it once and
        hand it to `build_vehicle`; VehicleDescriptionError names the file otherwise."""
        if self.signing_key_file is None:
            return None
        try:
            return load_signing_key(self.signing_key_file)
        except SigningKeyError as exc:
            raise VehicleDescriptionError(f"--signing-key: {exc}") from None

    def validate(self) -> None:
        """VehicleDescriptionError naming the first bad value; no JSBSim, no sockets, no files
        (the signing key is checked where it is read, `load_signing_key`)."""
        if isinstance(self.instance, bool) or not (
            isinstance(self.instance, int) and 0 <= self.instance <= MAX_INSTANCE
        ):
            raise VehicleDescriptionError(
                f"--instance must be an integer in [0, {MAX_INSTANCE}] (system id I + 1), "
                f"got {self.instance!r}"
            )
        for name in ("north_m", "east_m", "alt_m", "heading_deg"):
            if not math.isfinite(getattr(self, name)):
                raise VehicleDescriptionError(f"--{_flag(name)} must be finite")
        if not self.alt_m > 0.0:
            raise VehicleDescriptionError(
                f"--alt-m must be above the origin (the ground), got {self.alt_m:g} m"
            )
        if why := checks.positive(self.airspeed_mps):
            raise VehicleDescriptionError(f"--airspeed-mps {why}")
        if why := checks.in_interval(self.speedup, 0.0, MAX_SPEEDUP, open_low=True):
            raise VehicleDescriptionError(f"--speedup {why}")
        if why := checks.one_of(self.autopilot, (p.value for p in Personality)):
            raise VehicleDescriptionError(f"--autopilot {why}")
        try:
            parse_field_spec(self.field)
        except FieldSpecError as exc:
            raise VehicleDescriptionError(f"--field: {exc}") from None
        if (
            isinstance(self.seed, bool)
            or not isinstance(self.seed, int)
            or not 0 <= self.seed <= MAX_SEED
        ):
            raise VehicleDescriptionError(
                f"--seed must be an integer in [0, {MAX_SEED}] (JSBSim's random seed is a "
                f"32-bit int), got {self.seed!r}"
            )
        if len(self.wind_ned_mps) != 3 or not all(
            math.isfinite(w) and abs(w) <= MAX_WIND_MPS for w in self.wind_ned_mps
        ):
            raise VehicleDescriptionError(
                f"--wind-ned-mps must be 3 finite components of at most {MAX_WIND_MPS:g} m/s, "
                f"got {self.wind_ned_mps!r}"
            )
        for name, hi in (
            ("reading_noise_rel", MAX_NOISE_REL),
            ("reading_noise_abs", MAX_NOISE_ABS),
            ("reading_noise_tau_s", MAX_TAU_S),
            ("reading_rate_hz", MAX_RATE_HZ),
        ):
            if why := checks.in_interval(getattr(self, name), 0.0, hi):
                raise VehicleDescriptionError(f"--{_flag(name)} {why}")
        if (
            isinstance(self.reading_seed, bool)
            or not isinstance(self.reading_seed, int)
            or self.reading_seed < 0
        ):
            raise VehicleDescriptionError(
                f"--reading-seed must be an integer >= 0, got {self.reading_seed!r}"
            )
        if why := checks.one_of(self.signing_state, SIGNING_STATE):
            raise VehicleDescriptionError(f"--signing-state {why}")
        if why := checks.one_of(self.turbulence, TURBULENCE):
            raise VehicleDescriptionError(f"--turbulence {why}")
        for name, hz in self.stream_rates_hz:
            if name not in DEFAULT_RATES_HZ:
                raise VehicleDescriptionError(
                    f"--stream-rate {name!r} is not a telemetry stream; streams: "
                    f"{', '.join(DEFAULT_RATES_HZ)}"
                )
            if why := checks.in_interval(hz, 0.0, 1000.0, "Hz"):
                raise VehicleDescriptionError(f"--stream-rate {name}: rate {why}")
        try:
            airframe = load_airframe(self.airframe)
            airframe.check_trim_airspeed(self.airspeed_mps, self.origin.alt_m + self.alt_m)
            control_decimation(self.physics_hz, self.control_hz)
        except (FdmError, ValueError) as exc:
            raise VehicleDescriptionError(str(exc)) from None
        try:
            normalise_url(self.url if self.connect is None else self.connect)
        except TransportError as exc:
            raise VehicleDescriptionError(str(exc)) from None
        if self.gcs_connect != NO_GCS:
            try:
                normalise_url(self.gcs_connect)
            except TransportError as exc:
                raise VehicleDescriptionError(f"--gcs-connect: {exc}") from None

    # --- the command line ---------------------------------------------------------------------

    def to_argv(self) -> list[str]:
        """The `python -m sitl.vehicle` arguments that `from_argv` turns back into exactly this
        description (floats written as their shortest exact decimal, repr)."""
        argv: list[str] = []
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None:
                continue
            # FLAG=VALUE, so that a value starting with '-' is never taken for a flag
            flag = f"--{_flag(f.name)}="
            if f.name == "stream_rates_hz":
                argv += [f"{flag}{name}={hz!r}" for name, hz in value]
            elif f.name == "origin":
                argv.append(flag + _floats((value.lat_deg, value.lon_deg, value.alt_m)))
            elif f.name == "wind_ned_mps":
                argv.append(flag + _floats(value))
            elif isinstance(value, float):
                argv.append(flag + repr(value))
            else:
                argv.append(flag + str(value))
        return argv


def _flag(name: str) -> str:
    return {"signing_key_file": "signing-key", "stream_rates_hz": "stream-rate"}.get(
        name, name.replace("_", "-")
    )


def _floats(values) -> str:
    return ",".join(repr(float(v)) for v in values)


def _parse_origin(text: str) -> GeodeticOrigin:
    try:
        return GeodeticOrigin.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _parse_wind(text: str) -> tuple[float, float, float]:
    try:
        n, e, d = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N,E,D in m/s, got {text!r}") from None
    if not all(math.isfinite(v) and abs(v) <= MAX_WIND_MPS for v in (n, e, d)):
        raise argparse.ArgumentTypeError(
            f"wind components must be finite and at most {MAX_WIND_MPS:g} m/s: {text}"
        )
    return (n, e, d)


def _parse_stream_rate(text: str) -> tuple[str, float]:
    name, sep, hz = text.partition("=")
    try:
        rate = float(hz)
    except ValueError:
        rate = math.nan
    if not sep or not name or not math.isfinite(rate):
        raise argparse.ArgumentTypeError(f"expected MESSAGE=HZ, got {text!r}")
    return (name, rate)


def argument_parser() -> argparse.ArgumentParser:
    """The parser of `python -m sitl.vehicle`; its defaults are VehicleDescription's."""
    d = VehicleDescription()
    p = argparse.ArgumentParser(
        prog="python -m sitl.vehicle",
        description="One JSBSim fixed-wing with its stand-in flight stack, as a MAVLink vehicle "
        "(PX4 fixed-wing OFFBOARD or ArduPlane GUIDED on the wire), paced to the wall clock. "
        "It runs until SIGINT or SIGTERM.",
        epilog="Supported modes: --autopilot px4: OFFBOARD (body rates + thrust from "
        "SET_ATTITUDE_TARGET) and HOLD (AUTO.LOITER, a level orbit: the start mode, and the "
        "failsafe after COM_OF_LOSS_T without setpoints); --autopilot ardupilot: GUIDED "
        "(attitude + thrust) and LOITER (start mode, and the failsafe after GUID_TIMEOUT). Any "
        "other mode is refused (COMMAND_ACK DENIED). Each failsafe is announced by STATUSTEXT.",
    )
    p.add_argument(
        "--instance",
        type=int,
        required=True,
        help=f"instance I in [0, {MAX_INSTANCE}]: system id I + 1 (required)",
    )
    p.add_argument(
        "--connect",
        metavar="URL",
        help="offboard link, a pymavlink connection string, where the bridge listens "
        f"(default udpout:127.0.0.1:{BASE_PORT}+I)",
    )
    p.add_argument(
        "--origin",
        type=_parse_origin,
        default=d.origin,
        metavar="LAT,LON,ALT",
        help="geodetic origin of the local NED frame and home, on the ground, deg, deg, m "
        f"(default {d.origin.lat_deg},{d.origin.lon_deg},{d.origin.alt_m})",
    )
    where = (
        "(default: where aircraft I of the default swarm, python -m sitl.swarm's, starts, so "
        "that instances 0..N-1 form its deployment)"
    )
    p.add_argument("--north-m", type=float, help=f"start north of the origin, m {where}")
    p.add_argument("--east-m", type=float, help=f"start east of the origin, m {where}")
    p.add_argument("--alt-m", type=float, help=f"start height above the origin, m {where}")
    p.add_argument(
        "--heading-deg",
        type=float,
        default=d.heading_deg,
        help="true heading at the start, deg (default 0: north)",
    )
    p.add_argument(
        "--airspeed-mps",
        type=float,
        default=d.airspeed_mps,
        help=f"trim airspeed, m/s (default {d.airspeed_mps:g})",
    )
    p.add_argument(
        "--speedup",
        type=float,
        default=d.speedup,
        help=f"simulated s per wall s (default {d.speedup:g})",
    )
    p.add_argument(
        "--autopilot",
        choices=[x.value for x in Personality],
        default=d.autopilot,
        help=f"autopilot personality on the wire (default {d.autopilot})",
    )
    p.add_argument(
        "--field",
        default=d.field,
        metavar="SPEC",
        help=f"field model read as NAMED_VALUE_FLOAT 'sigma' (default {d.field})",
    )
    p.add_argument(
        "--airframe",
        default=d.airframe,
        help=f"airframe, a table of controllers/airframes.toml (default {d.airframe})",
    )
    p.add_argument(
        "--physics-hz",
        type=float,
        default=d.physics_hz,
        help=f"JSBSim physics rate, Hz (default {d.physics_hz:g})",
    )
    p.add_argument(
        "--control-hz",
        type=float,
        default=d.control_hz,
        help=f"flight-stack control rate, Hz; divides the physics rate (default {d.control_hz:g})",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=d.seed,
        help=f"the random seed of JSBSim and of the turbulence, in [0, {MAX_SEED}] "
        f"(default {d.seed})",
    )
    p.add_argument(
        "--wind-ned-mps",
        type=_parse_wind,
        default=d.wind_ned_mps,
        metavar="N,E,D",
        help="steady wind (the air's velocity), m/s (default 0,0,0)",
    )
    p.add_argument(
        "--turbulence",
        choices=TURBULENCE,
        default=d.turbulence,
        help=f"MIL-F-8785C's Dryden turbulence, by the height above the ground "
        f"(default {d.turbulence})",
    )
    p.add_argument(
        "--reading-noise-rel",
        type=float,
        default=d.reading_noise_rel,
        metavar="R",
        help="the field sensor's noise, relative: standard deviation R |sigma| (default "
        f"{d.reading_noise_rel:g}: exact)",
    )
    p.add_argument(
        "--reading-noise-abs",
        type=float,
        default=d.reading_noise_abs,
        metavar="A",
        help=f"and absolute: standard deviation A (default {d.reading_noise_abs:g})",
    )
    p.add_argument(
        "--reading-noise-tau-s",
        type=float,
        default=d.reading_noise_tau_s,
        metavar="T",
        help="the noise's correlation time, s: first-order Gauss-Markov, exp(-dt / T) (default "
        f"{d.reading_noise_tau_s:g}: white)",
    )
    p.add_argument(
        "--reading-rate-hz",
        type=float,
        default=d.reading_rate_hz,
        help="the field sensor's reading rate, Hz: samples per second, each held until the "
        f"next (default {d.reading_rate_hz:g}: a sample at every NAMED_VALUE_FLOAT 'sigma')",
    )
    p.add_argument(
        "--reading-seed",
        type=int,
        default=d.reading_seed,
        help="the run's seed, from which with the system id the reading noise is drawn "
        f"(numpy SeedSequence; default {d.reading_seed})",
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key file (32 raw bytes or 64 hex digits): sign everything, "
        "accept only correctly signed input (default: no signing)",
    )
    p.add_argument(
        "--signing-state",
        choices=SIGNING_STATE,
        default=d.signing_state,
        help="with --signing-key: the signing state file FILE.<sysid>.state beside the key keeps "
        "the signing timestamps across restarts, so that a signed frame captured before a "
        "restart (a command, a setpoint) is refused after it. 'require' (default): refuse to "
        "start when it does not exist; 'new': start a new one (a first start, or the file was "
        "lost), which leaves frames signed within the minute before this start open to replay "
        "until the genuine sender's newer frames are heard. Either way an existing file is "
        "taken up, and one that cannot be written is refused",
    )
    p.add_argument(
        "--stream-rate",
        action="append",
        type=_parse_stream_rate,
        metavar="MESSAGE=HZ",
        help="telemetry rate of one stream, Hz, 0 for off (repeatable; default: "
        + ", ".join(f"{k}={v:g}" for k, v in DEFAULT_RATES_HZ.items())
        + ")",
    )
    p.add_argument(
        "--gcs-connect",
        default=d.gcs_connect,
        metavar="URL",
        help="ground-station link: the same telemetry, parameters and commands on a second "
        f"connection, where QGroundControl or MAVProxy listens (default {d.gcs_connect}; "
        f"{NO_GCS!r}: no ground-station link)",
    )
    return p


_START = ("north_m", "east_m", "alt_m")


def from_argv(argv: list[str] | None = None) -> VehicleDescription:
    """Parse a vehicle command line (argparse exits 2 on malformed flags). Each field is read from
    its own flag (`_flag`), so the parser and the description cannot drift apart. A start
    coordinate the command line does not give is that of aircraft I of the default swarm
    (`default_swarm_start`); `to_argv` always gives all three, so a runner's vehicle starts
    exactly where its description says."""
    a = vars(argument_parser().parse_args(argv))
    values = {}
    for f in dataclasses.fields(VehicleDescription):
        v = a[_flag(f.name).replace("-", "_")]
        values[f.name] = tuple(v or ()) if f.name == "stream_rates_hz" else v
    missing = [k for k in _START if values[k] is None]
    if missing:
        i = values["instance"]
        ok = not isinstance(i, bool) and isinstance(i, int) and 0 <= i <= MAX_INSTANCE
        # an instance out of range keeps the description's default start; validate refuses it
        start = default_swarm_start(i) if ok else tuple(getattr(_DEFAULT, k) for k in _START)
        for k, v in zip(_START, start, strict=True):
            if values[k] is None:
                values[k] = v
    return VehicleDescription(**values)


_DEFAULT = VehicleDescription()


# --- the builder ------------------------------------------------------------------------------


def build_vehicle(
    description: VehicleDescription,
    *,
    signing_key: bytes | None = None,
    signing_timestamp: int = 0,
) -> tuple[FlightStack, VehicleEndpoint]:
    """The trimmed aircraft, its flight stack and the MAVLink endpoint speaking for it.

    No I/O and no clock: the caller steps the flight stack (`step`, `run_until`), feeds received
    bytes to `endpoint.receive(data, t_s)` and sends what `endpoint.poll(t_s)` returns. The
    endpoint's home is the origin, so its local NED frame is the aircraft's. `signing_key` is the
    key the description's file holds (`description.load_signing_key()`, read once by the caller);
    `signing_timestamp` is the first signing timestamp (10 us units since 2015-01-01).
    Raises VehicleDescriptionError for a bad description, aircraft.fdm's TrimError if JSBSim
    cannot trim.
    """
    d = description
    d.validate()
    if (signing_key is None) != (d.signing_key_file is None):
        raise VehicleDescriptionError(
            "the signing key must be given exactly when the description names a key file"
        )
    aircraft = Aircraft(
        d.airframe,
        origin=d.origin,
        pos_ned_m=d.start_ned_m,
        heading_rad=math.radians(d.heading_deg),
        airspeed_mps=d.airspeed_mps,
        physics_hz=d.physics_hz,
        seed=d.seed,
        wind_ned_mps=d.wind_ned_mps,  # trimmed in it: the airspeed is relative to the air
    )
    if d.turbulence != "none":
        aircraft.set_turbulence(d.turbulence)
    stack = FlightStack(aircraft, personality=d.autopilot, control_hz=d.control_hz)
    field = parse_field_spec(d.field)
    endpoint = VehicleEndpoint(
        stack,
        d.sysid,
        field=field,
        sensor=field_sensor(d, field),
        home=d.origin,
        rates_hz=dict(d.stream_rates_hz) or None,
        signing_key=signing_key,
        signing_timestamp=signing_timestamp,
        extra_params=airframe_params(d.airframe, d.autopilot),
    )
    return stack, endpoint


def field_sensor(description: VehicleDescription, field) -> FieldSensor:
    """The vehicle's field sensor (aircraft/sensor.py): `field` read with the description's
    noise and reading rate, the noise drawn from the vehicle's own stream of the run's seed."""
    d = description
    noise = ReadingNoise(d.reading_noise_rel, d.reading_noise_abs, d.reading_noise_tau_s)
    return FieldSensor(field, noise, d.reading_rate_hz, sensor_rng(d.reading_seed, d.sysid))


def airframe_params(airframe: str, autopilot: str) -> tuple[ParamSpec, ...]:
    """The read-only parameters a vehicle publishes from the airframe catalogue, under the
    autopilot's own names: its 1 g stall airspeed (PX4 FW_AIRSPD_STALL, ArduPlane
    AIRSPEED_STALL), its bank limit (FW_R_LIM, ROLL_LIMIT_DEG) and its slowest cruise airspeed
    (FW_AIRSPD_MIN, AIRSPEED_MIN), from which `python -m bridge` takes its stall envelope, narrows
    its bank and raises its underspeed protection."""
    af = load_airframe(airframe)
    d = dialect_for(autopilot)
    ro = "(airframe catalogue; read only)"
    return tuple(
        ParamSpec(name, v, v, v, f"{what} {ro}")
        for name, v, what in (
            (d.stall_param, af.stall_airspeed_mps, "1 g stall airspeed, m/s"),
            (d.roll_limit_param, math.degrees(af.bank_limit_rad), "bank limit, deg"),
            (d.min_airspeed_param, af.min_cruise_airspeed_mps, "slowest cruise airspeed, m/s"),
        )
    )


def vehicle_report(stack: FlightStack, endpoint: VehicleEndpoint) -> dict:
    """What a built vehicle says it is, read from the vehicle itself (not from its description):
    system id, airframe, autopilot personality, physics and control rates and JSBSim's seed."""
    return dict(
        sysid=endpoint.sysid,
        airframe=stack.airframe.name,
        autopilot=stack.personality.value,
        physics_hz=stack.physics_hz,
        control_hz=stack.control_hz,
        seed=int(stack.aircraft.read("random_seed")),
    )
