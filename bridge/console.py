"""What `python -m bridge` prints (bridge/session.py's `BridgeSession` decides when): `Console`.

- `describe_law`: what the law does this tick, in words (the ascent direction the swarm flies or
  would fly, or why it cannot run and what the aircraft do instead);
- `Console.tick`: about once a second one line for the swarm (the law, the centroid's distance to
  the source or the field readings, the modes, a link gone quiet shown silent), and, when only
  watching or with `verbose`, one line per vehicle with what it would be (or is) commanded;
- `Console.link_notes`: what a link saw at another address, said once (a forged datagram, the
  vehicle restarted on a new port);
- `Console.say`: any other line; a closed pipe stops the printing, not the flight.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from typing import TYPE_CHECKING, TextIO

import numpy as np

from bridge.link import Restart, VehicleLink
from bridge.outer_loop import Tick
from controllers.coordinator_output import CoordinatorOutput, SwarmStatus

if TYPE_CHECKING:
    from bridge.config import BridgeConfig

log = logging.getLogger("bridge.cli")  # everything python -m bridge logs goes under one name


def _are(n: int) -> str:
    return "is" if n == 1 else "are"


def describe_law(out: CoordinatorOutput, n_links: int, min_live: int, engaged: bool) -> str:
    """What the law does this tick, in words: the ascent direction the swarm flies (or would
    fly), or why the law cannot run and what the aircraft do instead (hold their course)."""
    would = "" if engaged else "would "
    hold = f"each aircraft {would}hold{'' if would else 's'} its course (wings level, no turn)"
    st, n_est, n_live = out.status, out.n_estimate, out.n_live
    if st is SwarmStatus.OK:
        m = out.m_d_ned
        heading = math.degrees(math.atan2(m[1], m[0])) % 360.0
        climb = math.degrees(math.asin(max(-1.0, min(1.0, -m[2]))))
        return (
            f"{'flying' if engaged else 'would fly'} the ascent direction m_d, heading "
            f"{heading:03.0f} deg, climb {climb:+.0f} deg, estimated from {n_est} of {n_links} "
            "aircraft"
        )
    if st is SwarmStatus.TOO_FEW_LIVE:
        if n_links < min_live:
            return (
                f"the law cannot run: {n_links} vehicle{'' if n_links == 1 else 's'} connected, "
                f"the estimate needs {min_live} (one --connect each); {hold}"
            )
        if n_live > n_est:
            return (
                f"waiting: {n_est} of the {min_live} aircraft the estimate needs {_are(n_est)} "
                f"in it ({n_live} live, {n_live - n_est} without a field reading); {hold}"
            )
        return (
            f"waiting: {n_est} of the {min_live} aircraft the estimate needs {_are(n_est)} "
            f"live; {hold}"
        )
    if st is SwarmStatus.DEGENERATE_DEPLOYMENT:
        thin = math.sqrt(max(out.lambda_min_m2, 0.0))
        return (
            f"the law cannot run: the {n_est} aircraft lie too close to one plane or line to "
            f"span 3D (thinnest spread {thin:.1f} m RMS); {hold}"
        )
    return f"the law cannot run: the field readings give no ascent direction; {hold}"


def who(link: VehicleLink) -> str:
    return link.name if link.sysid is None else f"{link.name} (system {link.sysid})"


class Console:
    """The session's lines, to `out` (None: nowhere)."""

    def __init__(self, out: TextIO | None) -> None:
        self.out = out
        self._restarts_said: dict[int, int] = {}  # id(link) -> restarts already printed
        self._forged_said: set[int] = set()  # id(link) of links whose forged datagram was named

    def say(self, text: str) -> None:
        """Print one line to `out`, if any."""
        if self.out is None:
            return
        try:
            print(text, file=self.out, flush=True)
        except OSError as exc:  # a closed pipe must not end a flight: stop printing instead
            log.warning("output closed (%s): printing stopped", exc)
            self.out = None

    def link_notes(self, link: VehicleLink, t0_s: float) -> list[Restart]:
        """What a link saw at another address, said once: a datagram that is no valid frame
        (ignored), the vehicle restarted on a new port (and whether it is engaged again); `t0_s`
        the start of the flight. Returns the restarts said now."""
        if link.forged_from is not None and id(link) not in self._forged_said:
            self._forged_said.add(id(link))
            host, port = link.forged_from
            signed = link.stream.mav.signing.secret_key is not None
            self.say(
                f"{who(link)}: a datagram from {host}:{port} with no valid MAVLink frame "
                f"(CRC{', signature' if signed else ''}) ignored; such datagrams are counted "
                "(forged_datagrams)"
            )
        said = self._restarts_said.get(id(link), 0)
        new = link.restarts[said:]
        for r in new:
            host, port = r.new_address
            what = (
                "engaging again"
                if r.engaged_again
                else ("taken over by a pilot: not commanded" if link.overridden else "watching")
            )
            self.say(
                f"system {link.sysid} restarted (new address {host}:{port}, silent "
                f"{r.silent_s:.1f} s, at t {r.t_s - t0_s:.1f} s): {what}"
            )
        self._restarts_said[id(link)] = len(link.restarts)
        return new

    def tick(
        self,
        tick: Tick,
        t_rel_s: float,
        links: list[VehicleLink],
        config: BridgeConfig,
        min_live: int,
        centroid_m: float | None,
    ) -> None:
        """One line for the swarm, in words: what the law does (or why it cannot run), where the
        centroid is, the modes. Watching, or with `verbose`, one more per vehicle with what it
        would be (is) commanded. `centroid_m`: the centroid's distance to the source, None
        before the first tick with every vehicle's state."""
        cfg, out = config, tick.output
        if cfg.field == "gaussian" and centroid_m is not None:
            where = f"centroid {centroid_m:.0f} m from the source"
        else:
            sig = [s for lk in links if (s := lk.fresh_sigma(tick.t_s)) is not None]
            where = f"sigma mean {np.mean(sig):.3g}, max {np.max(sig):.3g}" if sig else "no sigma"
        # a link gone silent is shown so, not in the mode its vehicle last reported
        modes = Counter("silent" if lk.silent(tick.t_s) else lk.mode_name for lk in links)
        mode_text = ", ".join(f"{n} {name}" for name, n in sorted(modes.items()))
        doing = "flying" if cfg.engage else "watching: nothing is sent"
        law = describe_law(out, len(links), min_live, engaged=cfg.engage)
        self.say(f"t {t_rel_s:6.1f} s  {law}; {where}; {mode_text}  [{doing}]")
        if cfg.engage and not cfg.verbose:
            return
        verb = "commands" if cfg.engage else "would command"
        for i, link in enumerate(links):
            ap = link.dialect.personality.value if link.dialect else "?"
            mode = "silent" if link.silent(tick.t_s) else link.mode_name
            head = f"  system {link.sysid} {ap} {mode}"
            if cfg.engage:
                head += f" {link.engage_state.value}"
            if not out.commanded[i]:
                self.say(f"{head}: no command (no fresh telemetry)")
                continue
            p, q, r = np.degrees(out.rate_frd_rps[i])
            line = (
                f"{head}: {verb} bank {math.degrees(out.bank_cmd_rad[i]):+5.1f} deg, thrust "
                f"{out.thrust[i]:.2f}, body rates p {p:+5.1f} q {q:+5.1f} r {r:+5.1f} deg/s"
            )
            if link.dialect is not None and link.dialect.uses_attitude_setpoint:
                line += (
                    f" (sent as roll {math.degrees(out.roll_cmd_rad[i]):+5.1f} "
                    f"pitch {math.degrees(out.pitch_cmd_rad[i]):+5.1f} deg)"
                )
            self.say(line)
