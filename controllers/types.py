"""Typed values that cross rooms: vehicle state, attitude target, actuator command, flight mode.

Both `aircraft/` (the vehicle side) and `bridge/` (MAVLink) import these, and neither imports the
other, so they live here. Conventions (DESIGN.md section 4): earth frame NED, body frame FRD, SI
units, `R_ned_frd` maps FRD vectors to NED (`v_ned = R_ned_frd @ v_frd`), quaternions name their
order (`quat_wxyz`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, fields
from typing import Protocol

import numpy as np

G_MPS2 = 9.80665
"""Standard gravity, m/s^2."""

G_NED_MPS2 = np.array([0.0, 0.0, G_MPS2])
"""Gravity in NED (down positive)."""

DEFAULT_AIRSPEED_MPS = 30.0
"""The c172x's trim airspeed the project flies by default, m/s: the one place for the default."""


def _vec(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    arr.setflags(write=False)
    return arr


class FlightMode(enum.Enum):
    """The stand-in autopilot's modes, named for what they do.

    The wire names and numbers depend on the personality (bridge/dialects.py): `EXTERNAL` is PX4
    OFFBOARD or ArduPlane GUIDED; `HOLD` is PX4 AUTO.LOITER (Hold) or ArduPlane LOITER.
    """

    HOLD = "HOLD"
    EXTERNAL = "EXTERNAL"


class Personality(enum.Enum):
    """Which autopilot the vehicle side imitates and the bridge speaks to.

    Its properties say how the autopilot's external mode (`FlightMode.EXTERNAL`) takes setpoints
    (DESIGN.md section 6, "Dialects"): the vehicle-side flight stack and the bridge's dialects
    (bridge/dialects.py) both read them here, so the two sides cannot disagree.
    """

    PX4 = "px4"
    ARDUPILOT = "ardupilot"

    @property
    def uses_attitude_setpoint(self) -> bool:
        """True when the external mode flies the attitude quaternion (roll and pitch) + thrust and
        ignores body rates (ArduPlane GUIDED); False when it takes body rates + thrust (PX4
        OFFBOARD)."""
        return self is Personality.ARDUPILOT

    @property
    def needs_stream_before_external(self) -> bool:
        """True when the autopilot enters the external mode only once setpoints are streaming,
        and so takes setpoints outside it (PX4 OFFBOARD); False when it enters at once and
        refuses setpoints outside it (ArduPlane GUIDED)."""
        return self is Personality.PX4


@dataclass(frozen=True, slots=True)
class VehicleState:
    """One aircraft's state: what the FDM reports and what the bridge decodes from telemetry.

    Fields the telemetry does not carry (alpha, beta, load factor, height above ground) are NaN on
    the bridge side.
    """

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    R_ned_frd: np.ndarray
    rate_frd_rps: np.ndarray
    airspeed_mps: float
    lat_deg: float = float("nan")
    lon_deg: float = float("nan")
    alt_msl_m: float = float("nan")
    alpha_rad: float = float("nan")
    beta_rad: float = float("nan")
    load_factor: float = float("nan")
    h_agl_m: float = float("nan")
    throttle: float = float("nan")

    def __post_init__(self) -> None:
        object.__setattr__(self, "pos_ned_m", _vec("pos_ned_m", self.pos_ned_m, (3,)))
        object.__setattr__(self, "vel_ned_mps", _vec("vel_ned_mps", self.vel_ned_mps, (3,)))
        object.__setattr__(self, "R_ned_frd", _vec("R_ned_frd", self.R_ned_frd, (3, 3)))
        object.__setattr__(self, "rate_frd_rps", _vec("rate_frd_rps", self.rate_frd_rps, (3,)))

    @classmethod
    def trusted(
        cls,
        *,
        t_s: float,
        pos_ned_m: np.ndarray,
        vel_ned_mps: np.ndarray,
        R_ned_frd: np.ndarray,
        rate_frd_rps: np.ndarray,
        airspeed_mps: float,
        lat_deg: float,
        lon_deg: float,
        alt_msl_m: float,
        alpha_rad: float,
        beta_rad: float,
        load_factor: float,
        h_agl_m: float,
        throttle: float,
    ) -> VehicleState:
        """The state the constructor would build, without its copies and shape checks: for
        arrays the caller has just made for this state alone (aircraft.fdm builds one from
        JSBSim's reads every few physics steps), or read-only arrays the code itself decoded and
        checked (bridge.codec builds the bridge's state from its decoded, frozen readings).

        Safe only for such arrays: float64 ndarrays of the fields' shapes ((3,), (3,), (3, 3),
        (3,)) that nothing writes: new ones nobody else holds, or read-only ones. The
        constructor's copy keeps a caller's later writes out of the state; an array nobody
        writes makes the copy change nothing. The arrays are made read-only here, as the
        constructor makes its copies. Every field is given (no defaults), so a state from here
        equals the one `VehicleState(...)` builds from the same values. Arrays the code did not
        make (a user's, a file's) go through the constructor; a peer's telemetry reaches here
        only as arrays bridge.codec decoded from the message bytes and checked.
        """
        pos_ned_m.setflags(write=False)
        vel_ned_mps.setflags(write=False)
        R_ned_frd.setflags(write=False)
        rate_frd_rps.setflags(write=False)
        st = _new_object(cls)
        for put, value in zip(
            _STATE_SLOT_SETTERS,
            (
                t_s, pos_ned_m, vel_ned_mps, R_ned_frd, rate_frd_rps, airspeed_mps, lat_deg,
                lon_deg, alt_msl_m, alpha_rad, beta_rad, load_factor, h_agl_m, throttle,
            ),
            strict=True,
        ):  # fmt: skip
            put(st, value)
        return st

    def is_finite(self) -> bool:
        """True when position, velocity, attitude, rates and airspeed are all finite."""
        # Fast path: a finite sum means every term is finite (inf and NaN propagate); only an
        # overflowing sum of huge finite values needs the element-wise check below.
        total = (
            sum(self.pos_ned_m.tolist())
            + sum(self.vel_ned_mps.tolist())
            + sum(self.R_ned_frd.ravel().tolist())
            + sum(self.rate_frd_rps.tolist())
            + float(self.airspeed_mps)
        )
        if math.isfinite(total):
            return True
        return bool(
            np.all(np.isfinite(self.pos_ned_m))
            and np.all(np.isfinite(self.vel_ned_mps))
            and np.all(np.isfinite(self.R_ned_frd))
            and np.all(np.isfinite(self.rate_frd_rps))
            and np.isfinite(self.airspeed_mps)
        )


_new_object = object.__new__
_STATE_SLOT_SETTERS = tuple(VehicleState.__dict__[f.name].__set__ for f in fields(VehicleState))
"""The slots' own setters, in field order: `VehicleState.trusted` fills a new state with them
(the class's frozen __setattr__ refuses every write; a field added to the class without one in
`trusted` makes its zip(strict=True) fail)."""


@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """The content of one SET_ATTITUDE_TARGET, decoded: each part None when its ignore bit is set.

    - `rate_frd_rps`: body rates (roll, pitch, yaw) in FRD, rad/s (PX4 rate offboard).
    - `quat_wxyz`: attitude R_ned_frd as a unit quaternion (ArduPlane GUIDED takes roll and pitch).
    - `thrust`: raw throttle in [0, 1].
    """

    rate_frd_rps: np.ndarray | None = None
    quat_wxyz: np.ndarray | None = None
    thrust: float | None = None

    def __post_init__(self) -> None:
        if self.rate_frd_rps is not None:
            object.__setattr__(self, "rate_frd_rps", _vec("rate_frd_rps", self.rate_frd_rps, (3,)))
        if self.quat_wxyz is not None:
            object.__setattr__(self, "quat_wxyz", _vec("quat_wxyz", self.quat_wxyz, (4,)))
        if self.thrust is not None:
            object.__setattr__(self, "thrust", float(self.thrust))

    @classmethod
    def trusted(
        cls,
        rate_frd_rps: np.ndarray | None,
        quat_wxyz: np.ndarray | None,
        thrust: float | None,
    ) -> AttitudeTarget:
        """The target the constructor would build, without its copies and shape checks: for
        parts the caller has just made or checked itself (bridge.endpoint re-wraps a decoded
        target with its rates and thrust clamped).

        Safe only for float64 ndarrays of shapes (3,) and (4,) that nothing else writes: new
        ones made for this target, or the read-only arrays of a checked target; and a float
        thrust. The constructor's copy keeps a caller's later writes out of the target; arrays
        that nobody writes make it change nothing. The arrays are made read-only here, as the
        constructor makes its copies, so a target from here equals the one
        `AttitudeTarget(...)` builds from the same values.
        """
        if rate_frd_rps is not None:
            rate_frd_rps.setflags(write=False)
        if quat_wxyz is not None:
            quat_wxyz.setflags(write=False)
        target = _new_object(cls)
        _SET_TARGET_RATES(target, rate_frd_rps)
        _SET_TARGET_QUAT(target, quat_wxyz)
        _SET_TARGET_THRUST(target, thrust)
        return target

    def is_finite(self) -> bool:
        """True when every part that is present is finite."""
        # a finite sum means every part is finite; only an overflowing one is checked part by part
        total = 0.0 if self.thrust is None else self.thrust
        if self.rate_frd_rps is not None:
            total += sum(self.rate_frd_rps.tolist())
        if self.quat_wxyz is not None:
            total += sum(self.quat_wxyz.tolist())
        if math.isfinite(total):
            return True
        parts = [p for p in (self.rate_frd_rps, self.quat_wxyz) if p is not None]
        if self.thrust is not None:
            parts.append(np.array([self.thrust]))
        return all(bool(np.all(np.isfinite(p))) for p in parts)


_SET_TARGET_RATES = AttitudeTarget.__dict__["rate_frd_rps"].__set__
_SET_TARGET_QUAT = AttitudeTarget.__dict__["quat_wxyz"].__set__
_SET_TARGET_THRUST = AttitudeTarget.__dict__["thrust"].__set__
"""The slots' own setters (`AttitudeTarget.trusted`; the frozen __setattr__ refuses writes)."""


@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    """Normalised surface and throttle commands, in JSBSim's conventions (fcs/*-cmd-norm).

    aileron, elevator, rudder in [-1, 1] (+aileron rolls right, +elevator pitches nose down,
    +rudder yaws nose left, as measured on c172x); throttle in [0, 1].
    """

    aileron: float = 0.0
    elevator: float = 0.0
    rudder: float = 0.0
    throttle: float = 0.0


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter of the stand-in autopilot, as the MAVLink parameter protocol shows it."""

    name: str
    value: float
    minimum: float = -float("inf")
    maximum: float = float("inf")
    description: str = ""


@dataclass(slots=True)
class AutopilotStatus:
    """What the vehicle-side endpoint reports about its autopilot, besides the state."""

    mode: FlightMode = FlightMode.HOLD
    armed: bool = True
    crashed: bool = False
    failsafes: int = 0
    setpoints_accepted: int = 0
    setpoints_rejected: int = 0
    extra: dict = field(default_factory=dict)


class Autopilot(Protocol):
    """The vehicle-side autopilot as the MAVLink endpoint sees it (aircraft/flight_stack.py).

    The endpoint in bridge/ speaks MAVLink on behalf of an object of this shape; sitl/ wires a
    flight stack to an endpoint, so neither room imports the other.
    """

    personality: Personality

    def state(self) -> VehicleState: ...

    def status(self) -> AutopilotStatus: ...

    def request_mode(self, mode: FlightMode, t_s: float) -> bool: ...

    def request_arm(self, arm: bool, t_s: float) -> bool: ...

    def offer_setpoint(self, target: AttitudeTarget, t_s: float) -> bool: ...

    def params(self) -> list[ParamSpec]: ...

    def set_param(self, name: str, value: float) -> bool: ...

    def max_rate_frd_rps(self) -> np.ndarray: ...
