"""One simulated vehicle as a MAVLink system: `python -m sitl.vehicle --instance I ...`.

A JSBSim aircraft flown by the stand-in flight stack (aircraft/), spoken for by the vehicle-side
MAVLink endpoint (bridge/endpoint.py), over a pymavlink connection (bridge/transport.py), paced to
the wall clock times `--speedup`. As PX4's multi-vehicle SITL: instance I is system id I + 1 and
sends to UDP 14540 + I on the loopback interface, where a bridge or MAVSDK listens, and every
vehicle also sends to UDP 14550 (`--gcs-connect`), the ground-station link where QGroundControl
and MAVProxy listen: the same telemetry, STATUSTEXT, parameters and commands, each answer going
back on the link its request came in on, and each link with its own stream rates (a
SET_MESSAGE_INTERVAL changes the rate on its own link only, as PX4 keeps rates per mavlink
instance).

    python -m sitl.vehicle --instance I [--connect URL] [--origin LAT,LON,ALT] [--north-m N]
        [--east-m E] [--alt-m A] [--heading-deg H] [--airspeed-mps V] [--speedup X]
        [--autopilot px4|ardupilot] [--field SPEC] [--airframe NAME] [--physics-hz F]
        [--control-hz F] [--seed S] [--wind-ned-mps N,E,D] [--turbulence LEVEL]
        [--signing-key FILE [--signing-state require|new]] [--stream-rate MESSAGE=HZ ...]
        [--gcs-connect URL|none]

Without `--north-m`, `--east-m` and `--alt-m`, instance I starts where aircraft I of the default
swarm starts (`sitl.description.default_swarm_start`: `python -m sitl.swarm`'s deployment, seed
1), so that instances 0..N-1, each started by its instance alone, form a deployment that spans 3D
for one `python -m bridge` with a `--connect` per vehicle (the README's recipe). A coordinate that
is given is kept.

The command line is a `VehicleDescription` (sitl/description.py, which parses it) and the vehicle
is built by the same `build_vehicle` that lockstep runs use. It prints exactly one line on stdout
when ready (`ready_line`: what the built vehicle is, readable back with `parse_ready_line`), runs
until SIGINT or SIGTERM and then prints one `stats {...}` line and exits 0 (1 if the aircraft
crashed meanwhile). Bad input is refused with the reason and exit status 2 before anything starts.

This module is the only place of the vehicle side that reads the wall clock (the pacing loop).
"""

from __future__ import annotations

import json
import logging
import re
import signal
import sys
import threading
import time
from collections.abc import Callable

from aircraft.fdm import CrashError
from aircraft.flight_stack import FlightStack
from bridge.endpoint import VehicleEndpoint
from bridge.signing import SigningStateError, signing_state_path, signing_timestamp
from bridge.transport import Transport, TransportError, carries_datagrams, open_transport
from controllers.errors import FdmError
from sitl import description as vehicle_description
from sitl.description import (
    VehicleDescription,
    VehicleDescriptionError,
    from_argv,
    vehicle_report,
)

log = logging.getLogger(__name__)

_MAX_SLEEP_S = 0.02  # the pacing loop wakes at least this often (signals, input)
_WAKE_HZ = 50.0  # wall-clock wake-ups per second; the physics steps due run in a burst
_BEHIND_RESET_S = 1.0  # if the simulation falls this far behind the wall clock, stop catching up


def ready_line(
    description: VehicleDescription, stack: FlightStack, endpoint: VehicleEndpoint
) -> str:
    """The one line printed when the vehicle is up: what the built vehicle reports it is (airframe,
    personality, rates, seed), where it starts (geodetic, and about the origin), and where it
    sends."""
    r = vehicle_report(stack, endpoint)
    s = stack.state()
    return (
        f"vehicle {description.instance} ready: {r['autopilot']} {r['airframe']} "
        f"sysid {r['sysid']} physics {r['physics_hz']!r} Hz control {r['control_hz']!r} Hz "
        f"seed {r['seed']} at {s.lat_deg:.7f},{s.lon_deg:.7f},{s.alt_msl_m:.1f} m "
        f"({description.north_m:.0f} m north, {description.east_m:.0f} m east, "
        f"{description.alt_m:.0f} m above the origin) "
        f"heading {description.heading_deg:g} deg {description.airspeed_mps:g} m/s "
        f"x{description.speedup:g} sending to {description.url}, ground station "
        f"{description.gcs_connect}"
    )


_READY = re.compile(
    r"^vehicle \d+ ready: (?P<autopilot>\S+) (?P<airframe>\S+) sysid (?P<sysid>\d+) "
    r"physics (?P<physics_hz>\S+) Hz control (?P<control_hz>\S+) Hz seed (?P<seed>\d+) "
)


def parse_ready_line(line: str) -> dict | None:
    """The vehicle report a ready line carries (as `vehicle_report` gives it), None if the line
    is not a ready line."""
    m = _READY.match(line)
    if m is None:
        return None
    return dict(
        sysid=int(m["sysid"]),
        airframe=m["airframe"],
        autopilot=m["autopilot"],
        physics_hz=float(m["physics_hz"]),
        control_hz=float(m["control_hz"]),
        seed=int(m["seed"]),
    )


def signing_state_file(description: VehicleDescription):
    """The signing state file of a keyed vehicle (None without a key), checked against
    `--signing-state`: VehicleDescriptionError naming the file and the flag if it does not exist
    and the description requires it. What it protects: the signing timestamps a restart must not
    forget (bridge/signing.py; MAVLink's signing specification asks that they be kept in
    persistent storage). Without it the vehicle starts from its clock and, as pymavlink accepts
    a stream it does not know when its timestamp is at most a minute behind its own, takes a
    frame signed within the minute before its start, or after it, as a new stream."""
    if description.signing_key_file is None:
        return None
    path = signing_state_path(description.signing_key_file, description.sysid)
    if description.signing_state == "require" and not path.exists():
        raise VehicleDescriptionError(
            f"--signing-key: no signing state {str(path)!r} beside the key. It keeps this "
            "vehicle's signing timestamps across restarts, so that a signed frame captured "
            "before a restart (an OFFBOARD command, its setpoints) is refused after it; without "
            "it such frames are accepted again. Start with --signing-state new to begin a new "
            "one (a first start, or the file was lost)"
        )
    return path


def _new_state_warning(path) -> str:
    return (
        f"no signing state {str(path)!r}: a new one is started (--signing-state new). Until "
        "the genuine senders' newer frames are heard, signed frames captured less than a "
        "minute before this start (by this machine's clock), or after it, are accepted again "
        "(a captured OFFBOARD command and its setpoints included); earlier ones are refused"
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
    gcs: Transport | None = None,
) -> bool:
    """Run one vehicle paced to `clock` times `speedup` until `stop` is set. Each wake-up (about
    every 1 / _WAKE_HZ of wall time) takes what arrived, then runs the physics steps that are due,
    sending what is due after each one, then sleeps. Returns False if the aircraft crashed (it
    then keeps answering, with a crashed status, on simulated time derived from the clock).

    Stepping in short bursts instead of sleeping between single physics steps costs a fraction of
    the CPU (fewer wake-ups, warm caches), which is what lets dozens of vehicles share a machine;
    it adds at most 1 / _WAKE_HZ of latency, well inside a 20 Hz setpoint period.

    `gcs` is the ground-station link, the endpoint's link 1: what it receives is handled there,
    and it gets its own HEARTBEAT, STATUSTEXTs and telemetry at its own stream rates (a ground
    station's SET_MESSAGE_INTERVAL changes its link only), and the answers to its requests.
    """
    links = [transport] if gcs is None else [transport, gcs]
    if gcs is not None:
        endpoint.open_link(1)

    def send(frames: list[bytes]) -> None:
        for frame in frames:
            transport.send(frame)
        if gcs is not None:
            for _, frame in endpoint.take_link_frames():
                gcs.send(frame)

    def receive(t_s: float) -> None:
        for link, tr in enumerate(links):
            for chunk in tr.recv():
                endpoint.receive(chunk, t_s, link=link)

    wall0, sim0 = clock(), stack.t_s
    dt = 1.0 / stack.physics_hz
    crashed = False
    while not stop.is_set():
        target = sim0 + (clock() - wall0) * speedup  # simulated time due now
        if crashed:
            receive(target)
            send(endpoint.poll(target))
            sleep(_MAX_SLEEP_S)
            continue
        if target - stack.t_s > _BEHIND_RESET_S * speedup:
            log.warning(
                "vehicle %d: %.1f s behind the wall clock; pacing from now",
                endpoint.sysid,
                (target - stack.t_s) / speedup,
            )
            wall0, sim0 = clock(), stack.t_s
            target = stack.t_s + dt
        # What arrived is stamped with the time due now, not the physics' time: a vehicle that
        # was kept off the CPU (a loaded machine) catches up below in one burst, and counting
        # that burst against the setpoints already queued would make a setpoint loss of the
        # simulator's lateness. The flight stack's clock is the swarm's; a stream that really
        # stopped still times out on it.
        receive(max(stack.t_s, target))
        while stack.t_s + 0.5 * dt <= target:
            try:
                stack.step()
            except CrashError as exc:
                crashed = True
                log.error("vehicle %d: %s", endpoint.sysid, exc)
                wall0, sim0 = clock(), stack.t_s
                break
            send(endpoint.poll(stack.t_s))
        ahead_s = wall0 + (stack.t_s + dt - sim0) / speedup - clock()
        sleep(min(max(ahead_s, 1.0 / _WAKE_HZ), _MAX_SLEEP_S))
    return not crashed


def run(
    description: VehicleDescription,
    *,
    stop: threading.Event | None = None,
    on_ready: Callable[[str], None] | None = None,
    on_exit: Callable[[str], None] | None = None,
) -> int:
    """Read the signing key, open the link, build the vehicle, announce it, serve until `stop`
    is set.

    Returns 0 after a clean stop, 1 if the aircraft crashed meanwhile. Raises
    VehicleDescriptionError, TransportError (a connection that cannot be opened, naming it) or
    aircraft.fdm.TrimError.
    """
    description.validate()
    key = description.load_signing_key()
    state_file = signing_state_file(description)  # refused before anything starts
    stop = stop or threading.Event()
    transport = open_transport(description.url)
    gcs = None
    try:
        if description.gcs_connect != vehicle_description.NO_GCS:
            gcs = open_transport(description.gcs_connect)
        stack, endpoint = vehicle_description.build_vehicle(
            description, signing_key=key, signing_timestamp=signing_timestamp(time.time())
        )
        endpoint.datagrams = carries_datagrams(transport)  # UDP: each datagram parsed alone
        if state_file is not None:  # replay protection across restarts
            existed = state_file.exists()
            try:
                endpoint.persist_signing(state_file, every_s=description.speedup)  # 1 s of wall
            except SigningStateError as exc:
                raise VehicleDescriptionError(
                    f"--signing-key: {exc}: the signing state must be writable, or frames "
                    "captured before a restart are accepted again after it"
                ) from None
            if not existed:
                log.warning("vehicle %d: %s", description.sysid, _new_state_warning(state_file))
        if on_ready is not None:
            on_ready(ready_line(description, stack, endpoint))
        ok = serve(stack, endpoint, transport, stop, speedup=description.speedup, gcs=gcs)
        endpoint.save_signing_state()
        if on_exit is not None:
            on_exit(stats_line(stack, endpoint))
    finally:
        transport.close()
        if gcs is not None:
            gcs.close()
    return 0 if ok else 1


def stats_line(stack: FlightStack, endpoint: VehicleEndpoint) -> str:
    """The one line printed at a clean stop: 'stats ' and a JSON object of what the vehicle is
    (`vehicle_report`) and what it saw (simulated time, setpoints received and accepted,
    failsafes, signature refusals)."""
    st = stack.status()
    c = endpoint.counters
    return "stats " + json.dumps(
        dict(
            vehicle_report(stack, endpoint),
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


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(
        level=logging.WARNING, stream=sys.stderr, format="sitl.vehicle: %(name)s: %(message)s"
    )
    try:
        description = from_argv(argv)
    except SystemExit as exc:  # argparse has printed the usage and the reason (or --help)
        return exc.code if isinstance(exc.code, int) else 2
    stop = threading.Event()

    def on_signal(signum, _frame) -> None:
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}

    def announce(line: str) -> None:
        print(line, flush=True)

    try:
        return run(description, stop=stop, on_ready=announce, on_exit=announce)
    except (VehicleDescriptionError, TransportError, FdmError, ValueError) as exc:
        print(f"sitl.vehicle: error: {exc}", file=sys.stderr, flush=True)
        return 2
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


if __name__ == "__main__":
    sys.exit(main())
