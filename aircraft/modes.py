"""The flight stack's modes and failsafes: HOLD or EXTERNAL, the setpoint it flies, the loss timer.

`FlightModes` is the state machine of `aircraft.flight_stack.FlightStack` apart from its control
loops (the module docstring there describes the behaviour as a whole):

- HOLD (the start mode) flies the stack's own orbit; EXTERNAL (PX4 OFFBOARD / ArduPlane GUIDED)
  flies the last accepted setpoint.
- `request_mode`: HOLD is always granted; PX4 refuses OFFBOARD without a setpoint within the
  loss timeout, ArduPlane always enters GUIDED (forgetting its setpoint, the loss timer running
  from entry). An accepted request clears `failsafe_active`.
- `offer`: a SET_ATTITUDE_TARGET checked and stored (the body rates clamped to the airframe's
  limits), or rejected and counted by reason.
- `setpoint_due`, at every control step: the kind of setpoint to fly, or the fall-back to HOLD
  (a failsafe, counted) once the loss timeout has passed since the last accepted setpoint.

Entering HOLD calls `on_hold`, the control loops' anchoring of the orbit. Time is the stack's
simulated time, given with every call.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from controllers.so3 import euler_from_matrix, matrix_from_quat_wxyz
from controllers.types import AttitudeTarget, FlightMode, Personality

logger = logging.getLogger("aircraft.flight_stack")  # the flight stack's log, whose part this is


def clip(x: float, lo: float, hi: float) -> float:
    """x limited to [lo, hi] (a scalar: lo if x < lo, hi if x > hi, else x itself)."""
    return lo if x < lo else hi if x > hi else x


class FlightModes:
    """HOLD / EXTERNAL, the stored setpoint, the failsafe and the setpoint counters.

    Args:
        personality: PX4 or ARDUPILOT (their OFFBOARD and GUIDED rules).
        max_rate_frd_rps: the airframe's body-rate limits, the clamp of an accepted rate setpoint.
        loss_timeout_s: the present setpoint loss timeout (a parameter: read when needed).
        on_hold: called on every entry into HOLD (and into EXTERNAL with no setpoint yet).
    """

    def __init__(
        self,
        personality: Personality,
        max_rate_frd_rps: tuple[float, float, float],
        loss_timeout_s: Callable[[], float],
        on_hold: Callable[[], None],
    ) -> None:
        self.personality = personality
        self._max_rate = max_rate_frd_rps
        self._loss_timeout_s = loss_timeout_s
        self._on_hold = on_hold
        self.mode = FlightMode.HOLD
        self.t_last_sp: float | None = None
        self.sp_kind: str | None = None  # "rates" | "attitude" | None
        self.sp_rates = (0.0, 0.0, 0.0)
        self.sp_att = (0.0, 0.0)
        self.sp_thrust: float | None = None
        self.failsafes = 0
        self.last_failsafe_t_s = float("nan")
        self.failsafe_active = False  # in HOLD after a setpoint loss, until a mode request
        self.accepted = 0
        self.rejected = 0
        self.rejected_why: dict[str, int] = {}

    def request_mode(self, mode: FlightMode, t_s: float) -> bool:
        """Switch mode; False (and no change) when the switch is refused."""
        if mode is self.mode:
            self.failsafe_active = False
            return True
        if mode is FlightMode.HOLD:
            self._set_mode(FlightMode.HOLD, t_s)
            self.failsafe_active = False
            return True
        if mode is not FlightMode.EXTERNAL:
            return False
        if self.personality.needs_stream_before_external:
            fresh = self.t_last_sp is not None and t_s - self.t_last_sp < self._loss_timeout_s()
            if not fresh:
                logger.info("OFFBOARD refused at t = %.3f s: no setpoint stream", t_s)
                return False
        else:
            self.sp_kind = None
            self.sp_thrust = None
            self.t_last_sp = t_s
        self._set_mode(FlightMode.EXTERNAL, t_s)
        self.failsafe_active = False
        return True

    def offer(self, target: AttitudeTarget, t_s: float, crashed: bool) -> bool:
        """Take one decoded SET_ATTITUDE_TARGET received at t_s; False when rejected (counted)."""
        if not isinstance(target, AttitudeTarget):
            return self.reject("not an AttitudeTarget")
        if crashed:
            return self.reject("crashed")
        rates, quat, thrust = target.rate_frd_rps, target.quat_wxyz, target.thrust
        # One sum of every number present is finite iff each is (cheaper than numpy per part).
        total = t_s + (0.0 if thrust is None else thrust)
        if rates is not None:
            rates = rates.tolist()
            total += rates[0] + rates[1] + rates[2]
        if quat is not None:
            total += float(quat.sum())
        if not math.isfinite(total):
            return self.reject("non-finite")
        personality = self.personality
        if not personality.needs_stream_before_external and self.mode is not FlightMode.EXTERNAL:
            return self.reject("not in GUIDED")
        if personality.uses_attitude_setpoint:
            if quat is None:
                return self.reject("no attitude")
            rates = None
        elif rates is None and quat is None:
            return self.reject("no rates or attitude")
        att = None
        if rates is None:
            if not math.sqrt(quat.dot(quat)) > 1e-6:  # np.linalg.norm's sqrt(x.dot(x))
                return self.reject("zero quaternion")
            roll, pitch, _ = euler_from_matrix(matrix_from_quat_wxyz(quat))
            att = (float(roll), float(pitch))
        if rates is not None:
            lim = self._max_rate
            self.sp_rates = (
                clip(rates[0], -lim[0], lim[0]),
                clip(rates[1], -lim[1], lim[1]),
                clip(rates[2], -lim[2], lim[2]),
            )
            self.sp_kind = "rates"
        else:
            self.sp_att = att
            self.sp_kind = "attitude"
        self.sp_thrust = None if thrust is None else clip(thrust, 0.0, 1.0)
        self.t_last_sp = t_s if self.t_last_sp is None else max(self.t_last_sp, t_s)
        self.accepted += 1
        return True

    def reject(self, why: str) -> bool:
        """Count one rejected setpoint by its reason; False."""
        self.rejected += 1
        self.rejected_why[why] = self.rejected_why.get(why, 0) + 1
        return False

    def setpoint_due(self, t_s: float) -> str | None:
        """At a control step: the kind of setpoint to fly ("rates", "attitude"), or None for
        HOLD's own guidance. EXTERNAL with no setpoint for the loss timeout falls back to HOLD
        here (a failsafe)."""
        if self.mode is not FlightMode.EXTERNAL:
            return None
        if t_s - self.t_last_sp >= self._loss_timeout_s():
            self._failsafe(t_s)
            return None
        return self.sp_kind

    def _set_mode(self, mode: FlightMode, t_s: float) -> None:
        logger.info("mode %s -> %s at t = %.3f s", self.mode.value, mode.value, t_s)
        self.mode = mode
        if mode is FlightMode.HOLD or self.sp_kind is None:
            self._on_hold()

    def _failsafe(self, t: float) -> None:
        self.failsafes += 1
        self.last_failsafe_t_s = t
        self.failsafe_active = True
        logger.warning(
            "setpoint loss at t = %.3f s (last at %.3f s): falling back to HOLD", t, self.t_last_sp
        )
        self._set_mode(FlightMode.HOLD, t)
