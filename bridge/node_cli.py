"""`python -m bridge --node`: one aircraft's companion computer in a swarm of them.

    python -m bridge --node --sysid I --connect URL --mesh URL [--field mavlink|gaussian]
        [--source-ned N,E,D] [--field-scale-m S[,S,S]] [--origin LAT,LON,ALT] [--airframe NAME]
        [--airspeed-mps V]
        [--ascent compensated|paper] [--desired-roll ...] [--min-height-m H] [--mu-star-deg M]
        [--dialect px4|ardupilot] [--setpoint-hz F] [--mesh-rate-hz F] [--mesh-bandwidth-bps B]
        [--signing-key FILE]
        [--speedup X] [--epoch-unix-s T | --start-on-stdin] [--duration-s S]
        [--record FILE.jsonl] [--quiet]

It holds ONE `VehicleLink` to its own autopilot (`--connect`, pymavlink's connection string:
`udpin:127.0.0.1:14540` is where PX4 SITL instance 0 sends) and one mesh link (`--mesh`: where
its MESH_MOMENTS frames go and come from, e.g. a radio modem's serial port, or in a simulated
swarm the relay of sitl/radio_relay.py, `udpout:127.0.0.1:PORT`), and flies its own aircraft
with a `bridge.node.BridgeNode`: the dynamic consensus (controllers/dynamic_consensus.py) runs
one exchange per mesh slot from its own aircraft's state and reading and what the frames it
hears bring; no other aircraft's state reaches it in any other way. The field is measured
(`--field mavlink`, the default: its vehicle's NAMED_VALUE_FLOAT "sigma") or the virtual
Gaussian of `--source-ned` / `--field-scale-m` (metres NED from the origin).

Its clock: t = (unix time - epoch) x `--speedup`, the same for every node of a swarm whose
clocks agree (GPS time on real aircraft), so that their mesh slots (slot k at k /
`--mesh-rate-hz`) fall together. The epoch is `--epoch-unix-s`, or with `--start-on-stdin` the
number on a line `start <unix s>` read from its standard input after it printed its ready line
(a runner that starts many nodes gives all of them one epoch once all are up), or by default
the moment it heard its vehicle. It engages its vehicle at t = 0 (PX4 OFFBOARD after a setpoint
stream) and on SIGINT, SIGTERM or the end of `--duration-s` releases it (PX4 Hold) and prints one
line `stats {...}` (JSON: sysid, pid, mesh frames and bytes sent and received, bad frames,
setpoints sent, CPU seconds) before it exits 0. Killed outright, it releases nothing: its
vehicle loses its setpoints and falls back to its own failsafe (HOLD).

Lines on standard output, one each, for a program that starts it: `node <sysid> ready pid <pid>`
once its vehicle's HEARTBEAT and telemetry arrived, then the `stats` line. `--record FILE`
appends one JSON object per logged setpoint tick (every third) to FILE, flushed as written, so
what a node killed outright flew is kept: its own aircraft's row of the coordinator's output
(t_s, mu_rad, delta_rad, sigma, the setpoint, live, commanded, its m_d and its estimate's reach).

Exit status: 0 after a clean run; 1 for a vehicle that does not answer within `--wait-s`; 2 for a
bad command line (one line naming the option, no traceback).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import select
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from bridge.config import FIELD_MODE, BridgeConfig, BridgeConfigError
from bridge.dialects import dialect_for
from bridge.errors import EXIT_INPUT
from bridge.link import BRIDGE_COMPID, BRIDGE_SYSID, VehicleLink
from bridge.mavlink import MavlinkStream
from bridge.mesh_codec import MAX_NODES, MeshLink
from bridge.outer_loop import BridgeTiming
from bridge.signing import SigningKeyError, load_signing_key, signing_timestamp
from bridge.transport import TransportError, open_transport
from controllers import checks, guidance
from controllers.coordinator_config import CoordinatorConfig
from controllers.estimators import MAX_COHESION_RADIUS_M
from controllers.fields import GaussianField
from controllers.geodesy import GeodeticOrigin
from controllers.separation import (
    DEFAULT_DISPERSION_FLOOR_M2,
    MAX_DISPERSION_FLOOR_M2,
    MAX_SEPARATION_M,
)

log = logging.getLogger(__name__)

EXIT_NO_VEHICLE = 1
DEFAULT_MESH_RATE_HZ = 10.0
DEFAULT_MESH_BANDWIDTH_BPS = 1500.0
COORDINATOR_TIMEOUT_S = 1.5
"""A state goes stale 0.5 s after its telemetry: the node's own aircraft leaves its estimate 2 s
after it was last heard (the value of the swarm runners, sitl/wiring.py)."""
RECORD_EVERY_TICKS = 3
_MAX_SLEEP_WALL_S = 0.01
RELEASE_WAIT_WALL_S = 5.0


class SendPacer:
    """The node's own radio discipline: at most `rate_hz` frames and `bandwidth_bps` bytes in any
    window of 1 s + `margin_s` of its clock, a frame over either held until the window lets it
    go (not sent to be dropped by the radio's caps, sitl/radio.py, which count the same sliding
    window), but never longer than `max_hold_s` (default half a slot, 1 / (2 rate_hz)): a frame
    the window would hold longer is dropped at once (`dropped`). One exchange a slot keeps within
    the caps on average; it is the jitter of the exchange's time within its slot (the first
    setpoint tick after the slot's start, later on a busy computer) that would put rate + 1
    frames in some window. A frame held is late by as much as the frame it waits for was, so
    unbounded holding only ratchets: each slot inherits the worst lateness seen in its place of
    the window, and the frames end up arriving after the exchanges that use them (measured at
    `--speedup 1`, N = 10: 98 % of the frames held, 12 % arriving late). A dropped frame leaves
    its place in the window free, so the frame a second later goes on time. Half a slot is what
    a held frame can spend and still be received, after the radio's latency, before the next
    exchange at the receivers (slots 83-125 ms apart on 24 Hz ticks). The window is 1 s and a
    quarter of a millisecond by default (`margin_s`): the radio stamps a frame when it reaches
    it, some microseconds after this clock was read, so a frame let go on the dot could be the
    eleventh in the radio's window (measured at `--speedup 1`, N = 10: about 100 frames a node
    dropped by the radio's cap with no margin). The margin adds to the lateness of a slot's
    place in the window each time it holds a frame, 50 ms after 200 holds: then one frame is
    dropped."""

    def __init__(
        self,
        rate_hz: float,
        bandwidth_bps: float,
        margin_s: float = 2.5e-4,
        max_hold_s: float | None = None,
    ) -> None:
        self.rate_hz = float(rate_hz)
        self.bandwidth_bps = float(bandwidth_bps)
        self.window_s = 1.0 + float(margin_s)
        self.max_hold_s = 0.5 / self.rate_hz if max_hold_s is None else float(max_hold_s)
        self.sent: list[tuple[float, int]] = []  # (t, size) within the window
        self.queue: list[list] = []  # [offered at, frame, held back once]
        self.held = 0
        self.dropped = 0

    def offer(self, t_s: float, frames: list[bytes]) -> None:
        self.queue.extend([t_s, bytes(f), False] for f in frames)

    def _fits_at(self, t_s: float, size: int) -> float:
        """The earliest time from t_s at which a frame of `size` bytes fits the window (inf if
        it never does: larger than the bandwidth cap)."""
        if size > self.bandwidth_bps or self.rate_hz < 1.0:
            return math.inf
        total = sum(n for _, n in self.sent)
        k = 0
        while len(self.sent) - k + 1 > self.rate_hz or total + size > self.bandwidth_bps:
            total -= self.sent[k][1]
            k += 1
        return t_s if k == 0 else max(t_s, self.sent[k - 1][0] + self.window_s)

    def take(self, t_s: float) -> list[bytes]:
        """The frames that may go at t_s, oldest first."""
        self.sent = [e for e in self.sent if e[0] > t_s - self.window_s]
        out = []
        while self.queue:
            t0, frame, waited = self.queue[0]
            fits = self._fits_at(t_s, len(frame))
            if fits - t0 > self.max_hold_s:
                self.queue.pop(0)
                self.dropped += 1
                continue
            if fits > t_s:
                self.queue[0][2] = True
                break
            self.queue.pop(0)
            self.held += waited
            self.sent.append((t_s, len(frame)))
            out.append(frame)
        return out

    def next_t_s(self) -> float:
        """When a held frame may go next (inf with none held)."""
        if not self.queue:
            return math.inf
        return self._fits_at(-math.inf, len(self.queue[0][1]))


class NodeRefusedError(Exception):
    """A command line the node cannot run (the message names the option)."""


def _floats(option: str, k: tuple[int, ...]):
    def parse(text: str) -> tuple[float, ...]:
        try:
            vals = tuple(float(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{option} must be numbers, got {text!r}") from None
        if len(vals) not in k or not all(map(math.isfinite, vals)):
            want = " or ".join(str(x) for x in k)
            raise argparse.ArgumentTypeError(
                f"{option} must be {want} finite numbers, got {text!r}"
            )
        return vals

    return parse


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m bridge --node",
        description="One aircraft's companion computer: its own autopilot, a radio mesh to the "
        "others' (see bridge/node_cli.py).",
    )
    p.add_argument(
        "--sysid",
        type=int,
        required=True,
        help=f"the aircraft's MAVLink system id, 1..{MAX_NODES} (mesh node sysid - 1)",
    )
    p.add_argument("--connect", required=True, help="its own autopilot's connection string")
    p.add_argument("--mesh", required=True, help="the mesh radio's connection string")
    p.add_argument(
        "--field",
        default="mavlink",
        choices=("mavlink", "gaussian"),
        help="mavlink: the vehicle's NAMED_VALUE_FLOAT 'sigma' readings (default); gaussian: "
        "a virtual field at --source-ned",
    )
    p.add_argument(
        "--source-ned",
        type=_floats("--source-ned", (3,)),
        default=None,
        help="the Gaussian source, m NED from the origin (--field gaussian)",
    )
    p.add_argument("--field-scale-m", type=_floats("--field-scale-m", (1, 3)), default=(1000.0,))
    p.add_argument(
        "--origin",
        type=_floats("--origin", (3,)),
        default=None,
        help="LAT,LON,ALT of the local NED origin (default: the vehicle's home)",
    )
    p.add_argument("--airframe", default=None)
    p.add_argument("--airspeed-mps", type=float, default=None)
    p.add_argument("--ascent", default="compensated")
    p.add_argument("--desired-roll", default="transported")
    p.add_argument("--min-height-m", type=float, default=None)
    p.add_argument(
        "--separation-m",
        type=float,
        default=None,
        help="the separation minimum, m (0: the term off; default: the airframe's)",
    )
    p.add_argument(
        "--dispersion-floor-m2",
        type=float,
        default=DEFAULT_DISPERSION_FLOOR_M2,
        help="the dispersion term's floor on lambda_min(P), m^2 "
        "(0: the term off; default %(default)g)",
    )
    p.add_argument(
        "--cohesion-radius-m",
        type=float,
        default=0.0,
        help="how far (m, horizontally) the aircraft may be from the centroid it estimates "
        "before it turns back in, so that the swarm stays within the radio's reach; e.g. 0.6 of "
        "the radio's range (0: the term off; default %(default)g)",
    )
    p.add_argument(
        "--mu-star-deg",
        type=float,
        default=None,
        help="the paper's mu* (default: the coordinator's)",
    )
    p.add_argument("--dialect", default="px4", choices=("px4", "ardupilot"))
    p.add_argument("--setpoint-hz", type=float, default=24.0)
    p.add_argument("--mesh-rate-hz", type=float, default=DEFAULT_MESH_RATE_HZ)
    p.add_argument(
        "--mesh-bandwidth-bps",
        type=float,
        default=DEFAULT_MESH_BANDWIDTH_BPS,
        help="bytes a second the node may send on the mesh (its radio's)",
    )
    p.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        help="32 raw bytes or 64 hex digits: sign the mesh and the autopilot link",
    )
    p.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        help="simulated seconds per wall second (a sped-up simulation)",
    )
    start = p.add_mutually_exclusive_group()
    start.add_argument("--epoch-unix-s", type=float, default=None)
    start.add_argument("--start-on-stdin", action="store_true")
    p.add_argument("--duration-s", type=float, default=None)
    p.add_argument("--wait-s", type=float, default=20.0)
    p.add_argument("--record", type=Path, default=None)
    p.add_argument("--quiet", action="store_true")
    return p


def _read_key(path: Path | None) -> bytes | None:
    if path is None:
        return None
    try:
        return load_signing_key(path)
    except SigningKeyError as exc:
        raise NodeRefusedError(f"--signing-key: {exc}") from None


def node_coordinator_config(args: argparse.Namespace) -> CoordinatorConfig:
    """The coordinator of one node (N = 1, the node's own aircraft): the airframe's limits,
    throttle model and energy settings (controllers.guidance), as the swarm runners build theirs
    (sitl/wiring.py coordinator_for), its field the virtual Gaussian."""
    scale = tuple(args.field_scale_m) * (3 if len(args.field_scale_m) == 1 else 1)
    source = None if args.source_ned is None else tuple(args.source_ned)
    cfg = BridgeConfig(
        connect=(args.connect,),
        field=args.field,
        source_ned_m=source,
        field_scale_m=scale,
        airframe=args.airframe,
        airspeed_mps=args.airspeed_mps,
        ascent=args.ascent,
        desired_roll=args.desired_roll,
        min_height_m=args.min_height_m,
        setpoint_hz=args.setpoint_hz,
    )
    try:
        cfg.validate()
    except BridgeConfigError as exc:
        raise NodeRefusedError(str(exc)) from None
    af = cfg.flown_airframe()
    extra = {} if args.mu_star_deg is None else {"mu_star_rad": math.radians(args.mu_star_deg)}
    return guidance.coordinator_config(
        af,
        airspeed_cmd_mps=cfg.commanded_airspeed_mps,
        limits=guidance.conversion_limits(af),
        n_aircraft=1,
        field_mode=FIELD_MODE[args.field],
        field=None if source is None else GaussianField(source, scale),
        timeout_s=COORDINATOR_TIMEOUT_S,
        min_height_m=args.min_height_m,
        attitude_form=dialect_for(args.dialect).uses_attitude_setpoint,
        estimator="consensus",
        ascent=args.ascent,
        desired_roll=args.desired_roll,
        separation_m=args.separation_m,
        dispersion_floor_m2=args.dispersion_floor_m2,
        cohesion_radius_m=args.cohesion_radius_m,
        **extra,
    )


def check_args(args: argparse.Namespace) -> None:
    """NodeRefusedError naming the first bad option."""
    if not 1 <= args.sysid <= MAX_NODES:
        raise NodeRefusedError(f"--sysid must be in 1..{MAX_NODES}, got {args.sysid}")
    if args.separation_m is not None and (
        why := checks.in_interval(args.separation_m, 0.0, MAX_SEPARATION_M, "m")
    ):
        raise NodeRefusedError(f"--separation-m {why}")
    if why := checks.in_interval(args.dispersion_floor_m2, 0.0, MAX_DISPERSION_FLOOR_M2, "m^2"):
        raise NodeRefusedError(f"--dispersion-floor-m2 {why}")
    if why := checks.in_interval(args.cohesion_radius_m, 0.0, MAX_COHESION_RADIUS_M, "m"):
        raise NodeRefusedError(f"--cohesion-radius-m {why}")
    for name in ("mesh_rate_hz", "mesh_bandwidth_bps", "speedup", "setpoint_hz", "wait_s"):
        if why := checks.positive(getattr(args, name)):
            raise NodeRefusedError(f"--{name.replace('_', '-')} {why}")
    if args.duration_s is not None and (why := checks.positive(args.duration_s)):
        raise NodeRefusedError(f"--duration-s {why}")
    if args.epoch_unix_s is not None and not math.isfinite(args.epoch_unix_s):
        raise NodeRefusedError(f"--epoch-unix-s must be finite, got {args.epoch_unix_s}")


def record_row(t_s: float, out, extra: dict | None = None) -> dict:
    """One recorded line: the node's own aircraft's row (row 0) of a coordinator output, with the
    names of the swarm series' columns (sitl/outputs.py)."""

    def f(v) -> float | None:
        v = float(v)
        return v if math.isfinite(v) else None

    def vec(a) -> list:
        return [f(x) for x in np.asarray(a, dtype=float).ravel()]

    row = dict(
        t_s=t_s,
        delta_rad=f(out.delta_rad[0]),
        mu_rad=f(out.mu_rad[0]),
        sigma=f(out.sigma[0]),
        rate_sp_frd_rps=vec(out.rate_frd_rps[0]),
        thrust_sp=f(out.thrust[0]),
        bank_cmd_rad=f(out.bank_cmd_rad[0]),
        live=bool(out.live[0]),
        commanded=bool(out.commanded[0]),
        m_d_flown_ned=vec(out.m_d_each_ned[0]),
        m_d_estimate_ned=None if out.m_d_estimate_ned is None else vec(out.m_d_estimate_ned[0]),
        hold_each=None if out.hold_each is None else bool(out.hold_each[0]),
        n_estimate=int(out.n_estimate),
        lambda_min_P_m2=f(out.lambda_min_m2),
        turn_side=f(out.turn_side),
    )
    row.update(extra or {})
    return row


class _Stop:
    def __init__(self) -> None:
        self.event = threading.Event()
        self.signame: str | None = None

    def __call__(self, signum, _frame) -> None:
        self.signame = signal.Signals(signum).name
        self.event.set()


def _wait_start(stop: _Stop) -> float | None:
    """The epoch from a `start <unix s>` line on stdin (None: stopped or stdin closed)."""
    buf = b""
    fd = sys.stdin.fileno()
    while not stop.event.is_set():
        ready, _, _ = select.select([fd], [], [], 0.1)
        if not ready:
            continue
        chunk = os.read(fd, 256)
        if not chunk:
            return None
        buf += chunk
        if b"\n" in buf:
            line = buf.split(b"\n", 1)[0].decode("ascii", "replace").split()
            if len(line) == 2 and line[0] == "start":
                try:
                    return float(line[1])
                except ValueError:
                    pass
            got = " ".join(line)
            raise NodeRefusedError(f"stdin: expected a line 'start <unix s>', got {got!r}")
    return None


def run(args: argparse.Namespace, stop: _Stop) -> int:
    from bridge.node import BridgeNode  # the node's coordinator and mesh side

    check_args(args)
    cfg1 = node_coordinator_config(args)
    key = _read_key(args.signing_key)
    origin = None if args.origin is None else GeodeticOrigin(*args.origin)
    try:
        vehicle_tr = open_transport(args.connect)
    except TransportError as exc:
        raise NodeRefusedError(f"--connect: {exc}") from None
    try:
        mesh_tr = open_transport(args.mesh)
    except TransportError as exc:
        vehicle_tr.close()
        raise NodeRefusedError(f"--mesh: {exc}") from None
    try:
        stream = MavlinkStream(BRIDGE_SYSID, BRIDGE_COMPID)
        if key is not None:
            stream.enable_signing(key, signing_timestamp(time.time()))
        link = VehicleLink(vehicle_tr, args.connect, stream=stream, expected_sysid=args.sysid)
        mesh = MeshLink(args.sysid - 1, key, signing_timestamp(time.time()))
        node = BridgeNode(
            args.sysid, link, cfg1, mesh, args.mesh_rate_hz, origin=origin,
            timing=BridgeTiming(setpoint_hz=args.setpoint_hz),
        )  # fmt: skip
        cpu0 = time.process_time()
        # wait for the vehicle (its clock is the wall clock until the epoch is known)
        wall0 = time.monotonic()
        while link.sysid is None or link.position is None or link.attitude is None:
            if stop.event.is_set():
                return 0
            if time.monotonic() - wall0 > args.wait_s:
                print(f"node {args.sysid}: no vehicle on {args.connect} within {args.wait_s:g} s",
                      file=sys.stderr)  # fmt: skip
                return EXIT_NO_VEHICLE
            link.poll(time.monotonic() - wall0)
            time.sleep(0.02)
        print(f"node {args.sysid} ready pid {os.getpid()}", flush=True)
        if args.start_on_stdin:
            epoch = _wait_start(stop)
            if epoch is None:
                return 0
        else:
            epoch = time.time() if args.epoch_unix_s is None else args.epoch_unix_s

        # the epoch on the monotonic clock: a wall clock stepped during the flight (NTP) moves
        # neither the setpoint schedule nor the mesh slots
        mono_epoch = time.monotonic() - (time.time() - epoch)

        def now() -> float:
            return (time.monotonic() - mono_epoch) * args.speedup

        while now() < 0.0 and not stop.event.is_set():  # the swarm's start
            mesh_tr.recv()  # frames of a mesh that has not started are not ours yet
            time.sleep(min(0.05, -now() / args.speedup))
        pacer = SendPacer(args.mesh_rate_hz, args.mesh_bandwidth_bps)
        rec = open(args.record, "a") if args.record else None  # noqa: SIM115
        try:
            node.engage(now())
            ticks = 0
            while not stop.event.is_set():
                t = now()
                if args.duration_s is not None and t >= args.duration_s:
                    break
                for data in mesh_tr.recv():
                    node.receive_mesh(data, t)
                tick = node.step(t)
                pacer.offer(t, node.mesh_out())
                for frame in pacer.take(now()):  # the time it goes, after the step's work
                    mesh_tr.send(frame)
                if tick is not None:
                    ticks += 1
                    if rec is not None and ticks % RECORD_EVERY_TICKS == 0:
                        rec.write(json.dumps(record_row(t, tick.output, _node_extra(node)))
                                  + "\n")  # fmt: skip
                        rec.flush()
                wake = min(
                    node.bridge.next_setpoint_t_s,
                    pacer.next_t_s(),
                    t + _MAX_SLEEP_WALL_S * args.speedup,
                )
                sleep = (wake - now()) / args.speedup
                if sleep > 0:
                    time.sleep(sleep)
            t_stop = time.monotonic() + RELEASE_WAIT_WALL_S
            node.release(now())
            while not node.releasing_done() and time.monotonic() < t_stop:
                node.step(now())
                time.sleep(0.01)
        finally:
            if rec is not None:
                rec.close()
        stats = dict(sysid=args.sysid, pid=os.getpid(), cpu_s=time.process_time() - cpu0,
                     stopped_by=stop.signame,
                     setpoints_sent=link.counters.setpoints_sent, paced_held=pacer.held,
                     paced_dropped=pacer.dropped,
                     **dataclasses.asdict(node.counters))  # fmt: skip
        print("stats " + json.dumps(stats), flush=True)
        return 0
    finally:
        vehicle_tr.close()
        mesh_tr.close()


def _node_extra(node) -> dict:
    return dict(reach=int(node.reach), neighbours=int(node.neighbours))


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        args = parser().parse_args(argv)
    except SystemExit as exc:
        return EXIT_INPUT if exc.code else 0
    stop = _Stop()
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        return run(args, stop)
    except NodeRefusedError as exc:
        print(f"python -m bridge --node: {exc}", file=sys.stderr)
        return EXIT_INPUT


__all__ = ["main", "node_coordinator_config", "parser", "record_row", "run"]
