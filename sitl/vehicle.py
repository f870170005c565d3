"""One simulated vehicle as a MAVLink system: `python -m sitl.vehicle --instance I ...`.

A JSBSim aircraft flown by the stand-in flight stack (aircraft/), spoken for by the vehicle-side
MAVLink endpoint (bridge/endpoint.py), over a pymavlink connection (bridge/transport.py), paced to
the wall clock times `--speedup`. As PX4's multi-vehicle SITL: instance I is system id I + 1 and
sends to UDP 14540 + I on the loopback interface, where a bridge or MAVSDK listens.

    python -m sitl.vehicle --instance I [--connect URL] [--origin LAT,LON,ALT] [--north-m N]
        [--east-m E] [--alt-m A] [--heading-deg H] [--airspeed-mps V] [--speedup X]
        [--autopilot px4|ardupilot] [--field SPEC] [--airframe NAME] [--physics-hz F]
        [--control-hz F] [--signing-key FILE]

It prints exactly one line on stdout when ready, runs until SIGINT or SIGTERM and exits 0 (1 if
the aircraft crashed meanwhile). Bad input is refused with the reason and exit status 2 before
anything starts. `build_vehicle(config)` builds the flight stack and endpoint pair without any
I/O, for runners that step vehicles themselves (lockstep).

This module is the only place of the vehicle side that reads the wall clock (the pacing loop).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from aircraft.fdm import DEFAULT_ORIGIN, Aircraft, CrashError, FdmError, load_airframe
from aircraft.flight_stack import FlightStack, control_decimation
from bridge.endpoint import VehicleEndpoint
from bridge.signing import SigningKeyError, load_signing_key, signing_state_path
from bridge.transport import (
    Transport,
    TransportError,
    carries_datagrams,
    normalise_url,
    open_transport,
)
from controllers.fields import FieldSpecError, parse_field_spec
from controllers.geodesy import GeodeticOrigin
from controllers.types import Personality

log = logging.getLogger(__name__)

BASE_PORT = 14540
MAX_INSTANCE = 254  # system ids 1..255
DEFAULT_FIELD_SPEC = "gaussian:2000,1000,-300:1500"
"""A source 2.2 km north-north-east of the origin, 300 m up, 1.5 km wide."""
_MAX_SLEEP_S = 0.02  # the pacing loop wakes at least this often (signals, input)
_WAKE_HZ = 50.0  # wall-clock wake-ups per second; the physics steps due run in a burst
_SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z
_BEHIND_RESET_S = 1.0  # if the simulation falls this far behind the wall clock, stop catching up


class VehicleConfigError(ValueError):
    """A vehicle configuration that cannot run; the message names the value and the reason."""


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    """Everything `python -m sitl.vehicle` takes. Angles in degrees at this edge only.

    `alt_m` is the height above the origin (local NED down = -alt_m); `connect` None means
    `udpout:127.0.0.1:{14540 + instance}`.
    """

    instance: int = 0
    connect: str | None = None
    origin: GeodeticOrigin = DEFAULT_ORIGIN
    north_m: float = 0.0
    east_m: float = 0.0
    alt_m: float = 300.0
    heading_deg: float = 0.0
    airspeed_mps: float = 30.0
    speedup: float = 1.0
    autopilot: str = "px4"
    field: str = DEFAULT_FIELD_SPEC
    airframe: str = "c172x"
    physics_hz: float = 120.0
    control_hz: float = 60.0
    seed: int = 0
    wind_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence: str = "none"
    signing_key_file: str | None = None  # 32 raw bytes or 64 hex digits

    @property
    def sysid(self) -> int:
        return self.instance + 1

    @property
    def signing_key(self) -> bytes | None:
        return None if self.signing_key_file is None else load_signing_key(self.signing_key_file)

    @property
    def url(self) -> str:
        return self.connect or f"udpout:127.0.0.1:{BASE_PORT + self.instance}"

    def validate(self) -> None:
        """VehicleConfigError naming the first bad value; no JSBSim, no sockets."""
        if not (isinstance(self.instance, int) and 0 <= self.instance <= MAX_INSTANCE):
            raise VehicleConfigError(
                f"--instance must be an integer in [0, {MAX_INSTANCE}] (system id I + 1), "
                f"got {self.instance!r}"
            )
        for name in ("north_m", "east_m", "alt_m", "heading_deg"):
            if not math.isfinite(getattr(self, name)):
                raise VehicleConfigError(f"--{name.replace('_', '-')} must be finite")
        if not self.alt_m > 0.0:
            raise VehicleConfigError(
                f"--alt-m must be above the origin (the ground), got {self.alt_m:g} m"
            )
        if not (math.isfinite(self.airspeed_mps) and self.airspeed_mps > 0.0):
            raise VehicleConfigError(f"--airspeed-mps must be positive, got {self.airspeed_mps:g}")
        if not (math.isfinite(self.speedup) and 0.0 < self.speedup <= 1000.0):
            raise VehicleConfigError(f"--speedup must be in (0, 1000], got {self.speedup:g}")
        try:
            Personality(self.autopilot)
        except ValueError:
            raise VehicleConfigError(
                f"--autopilot must be px4 or ardupilot, got {self.autopilot!r}"
            ) from None
        try:
            parse_field_spec(self.field)
        except FieldSpecError as exc:
            raise VehicleConfigError(f"--field: {exc}") from None
        try:
            airframe = load_airframe(self.airframe)
            alt_msl = self.origin.alt_m + self.alt_m
            airframe.check_trim_airspeed(self.airspeed_mps, alt_msl)
            control_decimation(self.physics_hz, self.control_hz)
        except (FdmError, ValueError) as exc:
            raise VehicleConfigError(str(exc)) from None
        try:
            normalise_url(self.url)
        except TransportError as exc:
            raise VehicleConfigError(str(exc)) from None
        if self.signing_key_file is not None:
            try:
                load_signing_key(self.signing_key_file)
            except SigningKeyError as exc:
                raise VehicleConfigError(f"--signing-key: {exc}") from None


def build_vehicle(
    config: VehicleConfig, signing_timestamp: int = 0
) -> tuple[FlightStack, VehicleEndpoint]:
    """The trimmed aircraft, its flight stack and the MAVLink endpoint speaking for it.

    No I/O and no clock: the caller steps the flight stack (`step`, `run_until`), feeds received
    bytes to `endpoint.receive(data, t_s)` and sends what `endpoint.poll(t_s)` returns. The
    endpoint's home is the origin, so its local NED frame is the aircraft's. With a signing key,
    `signing_timestamp` is the first signing timestamp (10 us units since 2015-01-01).
    Raises VehicleConfigError for a bad config, aircraft.fdm's TrimError if JSBSim cannot trim.
    """
    config.validate()
    aircraft = Aircraft(
        config.airframe,
        origin=config.origin,
        pos_ned_m=(config.north_m, config.east_m, -config.alt_m),
        heading_rad=math.radians(config.heading_deg),
        airspeed_mps=config.airspeed_mps,
        physics_hz=config.physics_hz,
        seed=config.seed,
    )
    if any(config.wind_ned_mps):
        aircraft.set_wind_ned_mps(config.wind_ned_mps)
    if config.turbulence != "none":
        aircraft.set_turbulence(config.turbulence)
    stack = FlightStack(aircraft, personality=config.autopilot, control_hz=config.control_hz)
    endpoint = VehicleEndpoint(
        stack,
        config.sysid,
        field=parse_field_spec(config.field),
        home=config.origin,
        signing_key=config.signing_key,
        signing_timestamp=signing_timestamp,
    )
    return stack, endpoint


def ready_line(config: VehicleConfig, stack: FlightStack) -> str:
    """The one line printed when the vehicle is up."""
    s = stack.state()
    return (
        f"vehicle {config.instance} ready: {stack.personality.value} {config.airframe} "
        f"sysid {config.sysid} at {s.lat_deg:.7f},{s.lon_deg:.7f},{s.alt_msl_m:.1f} m "
        f"heading {config.heading_deg:g} deg {config.airspeed_mps:g} m/s "
        f"x{config.speedup:g} sending to {config.url}"
    )


def serve(
    stack: FlightStack,
    endpoint: VehicleEndpoint,
    transport: Transport,
    stop: threading.Event,
    *,
    speedup: float = 1.0,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> bool:
    """Run one vehicle paced to `clock` times `speedup` until `stop` is set. Each wake-up (about
    every 1 / _WAKE_HZ of wall time) takes what arrived, then runs the physics steps that are due,
    sending what is due after each one, then sleeps. Returns False if the aircraft crashed (it
    then keeps answering, with a crashed status, on simulated time derived from the clock).

    Stepping in short bursts instead of sleeping between single physics steps costs a fraction of
    the CPU (fewer wake-ups, warm caches), which is what lets dozens of vehicles share a machine;
    it adds at most 1 / _WAKE_HZ of latency, well inside a 20 Hz setpoint period.
    """
    wall0, sim0 = clock(), stack.t_s
    dt = 1.0 / stack.physics_hz
    crashed = False
    while not stop.is_set():
        t_sim = stack.t_s
        if crashed:
            t_sim = sim0 + (clock() - wall0) * speedup
        for chunk in transport.recv():
            endpoint.receive(chunk, t_sim)
        if crashed:
            for frame in endpoint.poll(t_sim):
                transport.send(frame)
            sleep(_MAX_SLEEP_S)
            continue
        target = sim0 + (clock() - wall0) * speedup  # simulated time due now
        if target - stack.t_s > _BEHIND_RESET_S * speedup:
            log.warning(
                "vehicle %d: %.1f s behind the wall clock; pacing from now",
                endpoint.sysid,
                (target - stack.t_s) / speedup,
            )
            wall0, sim0 = clock(), stack.t_s
            target = stack.t_s + dt
        while stack.t_s + 0.5 * dt <= target:
            try:
                stack.step()
            except CrashError as exc:
                crashed = True
                log.error("vehicle %d: %s", endpoint.sysid, exc)
                wall0, sim0 = clock(), stack.t_s
                break
            for frame in endpoint.poll(stack.t_s):
                transport.send(frame)
        ahead_s = wall0 + (stack.t_s + dt - sim0) / speedup - clock()
        sleep(min(max(ahead_s, 1.0 / _WAKE_HZ), _MAX_SLEEP_S))
    return not crashed


def run(
    config: VehicleConfig,
    *,
    stop: threading.Event | None = None,
    on_ready: Callable[[str], None] | None = None,
    on_exit: Callable[[str], None] | None = None,
) -> int:
    """Open the link, build the vehicle, announce it, serve until `stop` is set.

    Returns 0 after a clean stop, 1 if the aircraft crashed meanwhile. Raises VehicleConfigError,
    TransportError (a connection that cannot be opened, naming it) or aircraft.fdm.TrimError.
    """
    config.validate()
    stop = stop or threading.Event()
    transport = open_transport(config.url)
    try:
        stack, endpoint = build_vehicle(config, signing_timestamp_now())
        endpoint.datagrams = carries_datagrams(transport)  # UDP: each datagram parsed alone
        if config.signing_key_file is not None:  # replay protection across restarts
            state_file = signing_state_path(config.signing_key_file, config.sysid)
            endpoint.persist_signing(state_file, every_s=config.speedup)  # 1 s of wall time
        if on_ready is not None:
            on_ready(ready_line(config, stack))
        ok = serve(stack, endpoint, transport, stop, speedup=config.speedup)
        endpoint.save_signing_state()
        if on_exit is not None:
            on_exit(stats_line(stack, endpoint))
    finally:
        transport.close()
    return 0 if ok else 1


def stats_line(stack: FlightStack, endpoint: VehicleEndpoint) -> str:
    """The one line printed at a clean stop: 'stats ' and a JSON object of what the vehicle saw
    (simulated time, setpoints received and accepted, failsafes, signature refusals)."""
    st = stack.status()
    c = endpoint.counters
    return "stats " + json.dumps(
        dict(
            sysid=endpoint.sysid,
            t_s=round(stack.t_s, 3),
            setpoints_received=c.setpoints_received,
            setpoints_accepted=c.setpoints_accepted,
            failsafes=st.failsafes,
            signature_errors=endpoint.stream.signature_errors,
            parse_errors=c.parse_errors,
            crashed=st.crashed,
        ),
        sort_keys=True,
    )


def signing_timestamp_now() -> int:
    """MAVLink 2 signing timestamp of the wall clock: 10 us units since 2015-01-01 UTC."""
    return int((time.time() - _SIGNING_EPOCH_UNIX_S) * 1e5)


def _parse_origin(text: str) -> GeodeticOrigin:
    try:
        return GeodeticOrigin.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _parse_wind(text: str) -> tuple[float, float, float]:
    try:
        n, e, dn = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N,E,D in m/s, got {text!r}") from None
    if not all(math.isfinite(v) and abs(v) <= 40.0 for v in (n, e, dn)):
        raise argparse.ArgumentTypeError(f"wind components must be finite and <= 40 m/s: {text}")
    return (n, e, dn)


def _parser() -> argparse.ArgumentParser:
    d = VehicleConfig()
    p = argparse.ArgumentParser(
        prog="python -m sitl.vehicle",
        description="One JSBSim fixed-wing with its stand-in flight stack, as a MAVLink vehicle "
        "(PX4 fixed-wing OFFBOARD or ArduPlane GUIDED on the wire), paced to the wall clock.",
    )
    p.add_argument("--instance", type=int, required=True, help="instance I: system id I + 1")
    p.add_argument(
        "--connect",
        metavar="URL",
        help=f"pymavlink connection string (default udpout:127.0.0.1:{BASE_PORT}+I)",
    )
    p.add_argument(
        "--origin",
        type=_parse_origin,
        default=d.origin,
        metavar="LAT,LON,ALT",
        help="geodetic origin of the local NED frame and home, on the ground "
        f"(default {d.origin.lat_deg},{d.origin.lon_deg},{d.origin.alt_m})",
    )
    p.add_argument("--north-m", type=float, default=d.north_m, help="start north of the origin")
    p.add_argument("--east-m", type=float, default=d.east_m, help="start east of the origin")
    p.add_argument("--alt-m", type=float, default=d.alt_m, help="start height above the origin, m")
    p.add_argument("--heading-deg", type=float, default=d.heading_deg, help="true heading")
    p.add_argument("--airspeed-mps", type=float, default=d.airspeed_mps, help="trim airspeed")
    p.add_argument("--speedup", type=float, default=d.speedup, help="simulated s per wall s")
    p.add_argument("--autopilot", choices=[x.value for x in Personality], default=d.autopilot)
    p.add_argument(
        "--field",
        default=d.field,
        metavar="SPEC",
        help=f"field model read as NAMED_VALUE_FLOAT 'sigma' (default {d.field})",
    )
    p.add_argument("--airframe", default=d.airframe, help="airframe of aircraft/airframes.toml")
    p.add_argument("--physics-hz", type=float, default=d.physics_hz)
    p.add_argument("--control-hz", type=float, default=d.control_hz)
    p.add_argument("--seed", type=int, default=d.seed, help="JSBSim's random seed (turbulence)")
    p.add_argument(
        "--wind-ned-mps",
        type=_parse_wind,
        default=d.wind_ned_mps,
        metavar="N,E,D",
        help="steady wind (the air's velocity), m/s",
    )
    p.add_argument(
        "--turbulence",
        choices=("none", "light", "moderate", "severe"),
        default=d.turbulence,
        help="JSBSim's milspec turbulence",
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key file (32 raw bytes or 64 hex digits): sign everything, "
        "accept only correctly signed input",
    )
    return p


def config_from_args(argv: list[str] | None = None) -> VehicleConfig:
    """Parse the command line into a VehicleConfig (argparse exits 2 on malformed flags)."""
    a = _parser().parse_args(argv)
    return replace(
        VehicleConfig(),
        instance=a.instance,
        connect=a.connect,
        origin=a.origin,
        north_m=a.north_m,
        east_m=a.east_m,
        alt_m=a.alt_m,
        heading_deg=a.heading_deg,
        airspeed_mps=a.airspeed_mps,
        speedup=a.speedup,
        autopilot=a.autopilot,
        field=a.field,
        airframe=a.airframe,
        physics_hz=a.physics_hz,
        control_hz=a.control_hz,
        signing_key_file=a.signing_key,
        seed=a.seed,
        wind_ned_mps=a.wind_ned_mps,
        turbulence=a.turbulence,
    )


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(
        level=logging.WARNING, stream=sys.stderr, format="sitl.vehicle: %(name)s: %(message)s"
    )
    try:
        config = config_from_args(argv)
    except SystemExit as exc:  # argparse has printed the usage and the reason (or --help)
        return exc.code if isinstance(exc.code, int) else 2
    stop = threading.Event()

    def on_signal(signum, _frame) -> None:
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}

    def announce(line: str) -> None:
        print(line, flush=True)

    try:
        return run(config, stop=stop, on_ready=announce, on_exit=announce)
    except (VehicleConfigError, TransportError, FdmError, ValueError) as exc:
        print(f"sitl.vehicle: error: {exc}", file=sys.stderr, flush=True)
        return 2
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


if __name__ == "__main__":
    sys.exit(main())
