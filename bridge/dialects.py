"""The two autopilot dialects, PX4 and ArduPlane: HEARTBEAT identity, custom_mode numbers, the
DO_SET_MODE parameters each one takes, and their mapping to controllers.types.FlightMode.

`Dialect` is the strategy: the abstract base holds what every dialect shares, `Px4Dialect` and
`ArduPilotDialect` what each autopilot does its own way; the module's `PX4` and `ARDUPILOT` are
their instances (`dialect_for`, `dialect_from_heartbeat` pick one). The autopilots' mode numbers
live here; MAVLink's own numbers (MAV_*) are pymavlink's, through bridge/mavlink.py.

PX4 (read in PX4-Autopilot, FACTS.md): custom_mode holds the main mode in bits 16-23 and the sub
mode in bits 24-31; OFFBOARD is main mode 6, Hold is AUTO (4) / LOITER (3). DO_SET_MODE carries
param1 = base mode with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = main mode, param3 = sub mode
(MAVSDK sends param1 = 129, param2 = 6 for OFFBOARD).

ArduPlane: custom_mode is the mode number (GUIDED 15, LOITER 12); DO_SET_MODE carries param1 =
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = the mode number.

HEARTBEAT autopilot: DESIGN.md section 7 says GENERIC for the PX4 personality; PX4 itself sends
MAV_AUTOPILOT_PX4 (12), and that is what this module sends. MAVSDK treats GENERIC and PX4 alike
(both take the PX4 mode layout and DO_SET_MODE form), but pymavlink's mavutil/mavlogdump and
ground stations decode PX4 mode names only for MAV_AUTOPILOT_PX4, so a vehicle that claims to be
PX4 on the wire should say so. `dialect_from_heartbeat` accepts both 0 and 12 as PX4.
"""

from __future__ import annotations

import abc
import math
from typing import ClassVar

import numpy as np

from bridge import codec
from bridge.mavlink import MAVLINK_VERSION, mavlink
from controllers.types import FlightMode, Personality

# PX4 main modes (px4_custom_mode.h) and AUTO sub modes
PX4_MAIN_MODES = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
    9: "SIMPLE",
    10: "TERMINATION",
}
PX4_AUTO_SUB_MODES = {
    1: "READY",
    2: "TAKEOFF",
    3: "LOITER",
    4: "MISSION",
    5: "RTL",
    6: "LAND",
    8: "FOLLOW_TARGET",
    9: "PRECLAND",
    10: "VTOL_TAKEOFF",
}
PX4_MAIN_AUTO = 4
PX4_SUB_AUTO_LOITER = 3
PX4_MAIN_OFFBOARD = 6

# ArduPlane mode numbers (ArduPlane/mode.h)
ARDUPLANE_MODES = {
    0: "MANUAL",
    1: "CIRCLE",
    2: "STABILIZE",
    3: "TRAINING",
    4: "ACRO",
    5: "FBWA",
    6: "FBWB",
    7: "CRUISE",
    8: "AUTOTUNE",
    10: "AUTO",
    11: "RTL",
    12: "LOITER",
    13: "TAKEOFF",
    14: "AVOID_ADSB",
    15: "GUIDED",
    17: "QSTABILIZE",
    18: "QHOVER",
    19: "QLOITER",
    20: "QLAND",
    21: "QRTL",
    22: "QAUTOTUNE",
    23: "QACRO",
    24: "THERMAL",
    25: "LOITER_ALT_QLAND",
}
ARDUPLANE_GUIDED = 15
ARDUPLANE_LOITER = 12


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4 custom_mode of a (main, sub) mode pair: main << 16 | sub << 24."""
    if not (0 <= main_mode <= 255 and 0 <= sub_mode <= 255):
        raise ValueError(f"PX4 main and sub modes must be in [0, 255], got {main_mode}, {sub_mode}")
    return (int(main_mode) << 16) | (int(sub_mode) << 24)


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """(main mode, sub mode) of a PX4 custom_mode."""
    c = int(custom_mode)
    return (c >> 16) & 0xFF, (c >> 24) & 0xFF


def _param_int(value: float, lo: int, hi: int) -> int | None:
    """A DO_SET_MODE parameter as an integer in [lo, hi], None if it is not one."""
    v = float(value)
    if not math.isfinite(v) or v != round(v) or not lo <= v <= hi:
        return None
    return int(v)


class Dialect(abc.ABC):
    """One autopilot's MAVLink conventions: a strategy with one subclass per autopilot.

    Use the module's instances `PX4` and `ARDUPILOT` (or `dialect_for`, `dialect_from_heartbeat`).
    Each subclass holds its autopilot's HEARTBEAT identity, custom_mode layout, mode names,
    DO_SET_MODE form and the COMMAND_ACK result of a refused mode change; this base class holds
    what every dialect shares (base_mode, the HEARTBEAT fields, the check of DO_SET_MODE's
    param1) and what the autopilot's external mode takes (from `controllers.types.Personality`,
    which the vehicle-side flight stack reads too).
    """

    __slots__ = ()

    personality: ClassVar[Personality]
    autopilot: ClassVar[int]  # HEARTBEAT autopilot
    vehicle_type: ClassVar[int] = mavlink.MAV_TYPE_FIXED_WING  # HEARTBEAT type
    heartbeat_autopilots: ClassVar[tuple[int, ...]]  # HEARTBEAT autopilots read as this dialect
    external_name: ClassVar[str]  # the wire name of FlightMode.EXTERNAL
    hold_name: ClassVar[str]  # the wire name of FlightMode.HOLD
    mode_rejected_result: ClassVar[int]  # COMMAND_ACK result when a known mode is refused
    stall_param: ClassVar[str]  # the parameter holding the 1 g stall airspeed, m/s
    roll_limit_param: ClassVar[str]  # the bank limit, deg
    min_airspeed_param: ClassVar[str]  # the slowest airspeed the autopilot flies, m/s

    wind_message: ClassVar[str]  # the message carrying the autopilot's wind estimate

    def wind_fields(self, wind_ned_mps, time_usec: int, alt_msl_m: float) -> dict:
        """The fields of this autopilot's wind message for a NED wind estimate."""
        return codec.wind_cov_fields(wind_ned_mps, time_usec, alt_msl_m)

    def wind_from_message(self, msg) -> np.ndarray | None:
        """The NED wind of a WIND_COV or WIND (either is read, whoever sends it), else None."""
        kind = msg.get_type()
        if kind == "WIND_COV":
            return codec.wind_from_wind_cov(msg)
        if kind == "WIND":
            return codec.wind_from_ardupilot_wind(msg)
        return None

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    # --- the external mode ----------------------------------------------------------------------

    @property
    def uses_attitude_setpoint(self) -> bool:
        """True when the external mode takes the attitude quaternion + thrust and ignores body
        rates (ArduPlane GUIDED); False when it takes body rates + thrust (PX4 OFFBOARD)."""
        return self.personality.uses_attitude_setpoint

    @property
    def needs_stream_before_external(self) -> bool:
        """True when the autopilot enters the external mode only once setpoints are streaming
        (PX4 OFFBOARD); False when it enters at once (ArduPlane GUIDED)."""
        return self.personality.needs_stream_before_external

    # --- custom_mode ----------------------------------------------------------------------------

    @abc.abstractmethod
    def custom_mode(self, mode: FlightMode) -> int:
        """HEARTBEAT custom_mode of a flight mode."""

    @abc.abstractmethod
    def mode_from_custom_mode(self, custom_mode: int) -> FlightMode | None:
        """The flight mode a HEARTBEAT custom_mode means, None for any other autopilot mode."""

    @abc.abstractmethod
    def mode_name(self, custom_mode: int) -> str:
        """Human name of a custom_mode ('OFFBOARD', 'AUTO.LOITER', 'GUIDED', 'MODE(0x...)')."""

    def flight_mode_name(self, mode: FlightMode) -> str:
        """The wire name of a flight mode in this dialect ('OFFBOARD', 'GUIDED', ...)."""
        return self.external_name if mode is FlightMode.EXTERNAL else self.hold_name

    def failsafe_text(self, mode: FlightMode) -> str:
        """The STATUSTEXT a vehicle sends when its setpoints stopped and it switched to `mode`
        by itself (at most 50 characters, STATUSTEXT's text)."""
        return f"{self.external_name} setpoints lost: failsafe to {self.flight_mode_name(mode)}"

    # --- HEARTBEAT ------------------------------------------------------------------------------

    def base_mode(self, armed: bool) -> int:
        """base_mode: CUSTOM_MODE_ENABLED, plus SAFETY_ARMED when armed (DESIGN.md section 7)."""
        return mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        )

    def heartbeat_fields(self, mode: FlightMode, armed: bool, system_status: int) -> dict:
        """HEARTBEAT fields of the vehicle in `mode`."""
        return dict(
            type=self.vehicle_type,
            autopilot=self.autopilot,
            base_mode=self.base_mode(armed),
            custom_mode=self.custom_mode(mode),
            system_status=int(system_status),
            mavlink_version=MAVLINK_VERSION,
        )

    # --- DO_SET_MODE ----------------------------------------------------------------------------

    @abc.abstractmethod
    def do_set_mode_params(
        self, mode: FlightMode, armed: bool = True
    ) -> tuple[float, float, float]:
        """(param1, param2, param3) of COMMAND_LONG MAV_CMD_DO_SET_MODE requesting `mode`.

        PX4 OFFBOARD armed: (129, 6, 0); PX4 Hold: (129, 4, 3); ArduPlane GUIDED: (1, 15, 0).
        """

    @abc.abstractmethod
    def custom_mode_from_mode_params(self, param2: float, param3: float) -> int | None:
        """The custom_mode DO_SET_MODE's param2 and param3 name, None when they are not valid
        mode numbers of this autopilot."""

    def custom_mode_from_do_set_mode(
        self, param1: float, param2: float, param3: float
    ) -> int | None:
        """The custom_mode a DO_SET_MODE asks for, None when it does not ask for a custom mode
        (CUSTOM_MODE_ENABLED clear in param1) or the numbers are not valid mode numbers."""
        base = _param_int(param1, 0, 255)
        if base is None or not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        return self.custom_mode_from_mode_params(param2, param3)

    def mode_from_do_set_mode(
        self, param1: float, param2: float, param3: float
    ) -> FlightMode | None:
        """The flight mode a DO_SET_MODE asks for, None when it is no mode of the stand-in."""
        custom = self.custom_mode_from_do_set_mode(param1, param2, param3)
        return None if custom is None else self.mode_from_custom_mode(custom)


class Px4Dialect(Dialect):
    """PX4: custom_mode holds the main mode in bits 16-23 and the sub mode in bits 24-31;
    EXTERNAL is OFFBOARD (main mode 6), HOLD is AUTO.LOITER (4, 3); DO_SET_MODE carries
    (base mode, main mode, sub mode)."""

    __slots__ = ()

    personality = Personality.PX4
    autopilot = mavlink.MAV_AUTOPILOT_PX4
    heartbeat_autopilots = (mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_AUTOPILOT_GENERIC)
    external_name = "OFFBOARD"
    hold_name = "AUTO.LOITER"
    stall_param = "FW_AIRSPD_STALL"
    roll_limit_param = "FW_R_LIM"
    min_airspeed_param = "FW_AIRSPD_MIN"
    mode_rejected_result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # commander: transition denied
    wind_message = "WIND_COV"  # PX4 streams its wind estimate as WIND_COV

    def custom_mode(self, mode: FlightMode) -> int:
        if mode is FlightMode.EXTERNAL:
            return px4_custom_mode(PX4_MAIN_OFFBOARD)
        return px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER)

    def mode_from_custom_mode(self, custom_mode: int) -> FlightMode | None:
        main, sub = px4_main_sub(custom_mode)
        if main == PX4_MAIN_OFFBOARD:
            return FlightMode.EXTERNAL
        if main == PX4_MAIN_AUTO and sub == PX4_SUB_AUTO_LOITER:
            return FlightMode.HOLD
        return None

    def mode_name(self, custom_mode: int) -> str:
        main, sub = px4_main_sub(custom_mode)
        name = PX4_MAIN_MODES.get(main)
        if name is None:
            return f"MODE(0x{int(custom_mode):08x})"
        if main == PX4_MAIN_AUTO:
            return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, str(sub))}"
        return name

    def do_set_mode_params(
        self, mode: FlightMode, armed: bool = True
    ) -> tuple[float, float, float]:
        main, sub = px4_main_sub(self.custom_mode(mode))
        return float(self.base_mode(armed)), float(main), float(sub)

    def custom_mode_from_mode_params(self, param2: float, param3: float) -> int | None:
        main = _param_int(param2, 0, 255)
        # some senders leave the sub mode NaN for main modes without one
        sub = 0 if math.isnan(float(param3)) else _param_int(param3, 0, 255)
        if main is None or sub is None:
            return None
        return px4_custom_mode(main, sub)


class ArduPilotDialect(Dialect):
    """ArduPlane: custom_mode is the mode number; EXTERNAL is GUIDED (15), HOLD is LOITER (12);
    DO_SET_MODE carries (CUSTOM_MODE_ENABLED, mode number)."""

    __slots__ = ()

    personality = Personality.ARDUPILOT
    autopilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    heartbeat_autopilots = (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,)
    external_name = "GUIDED"
    hold_name = "LOITER"
    stall_param = "AIRSPEED_STALL"
    roll_limit_param = "ROLL_LIMIT_DEG"  # ArduPlane 4.5 and later (LIM_ROLL_CD before)
    min_airspeed_param = "AIRSPEED_MIN"  # ArduPlane 4.5 and later (ARSPD_FBW_MIN before)
    mode_rejected_result = mavlink.MAV_RESULT_FAILED  # GCS_Common: set_mode() refused
    wind_message = "WIND"  # ardupilotmega's WIND (direction from, speed, speed_z)

    def wind_fields(self, wind_ned_mps, time_usec: int, alt_msl_m: float) -> dict:
        return codec.ardupilot_wind_fields(wind_ned_mps)

    def custom_mode(self, mode: FlightMode) -> int:
        return ARDUPLANE_GUIDED if mode is FlightMode.EXTERNAL else ARDUPLANE_LOITER

    def mode_from_custom_mode(self, custom_mode: int) -> FlightMode | None:
        c = int(custom_mode)
        if c == ARDUPLANE_GUIDED:
            return FlightMode.EXTERNAL
        if c == ARDUPLANE_LOITER:
            return FlightMode.HOLD
        return None

    def mode_name(self, custom_mode: int) -> str:
        return ARDUPLANE_MODES.get(int(custom_mode), f"MODE({int(custom_mode)})")

    def do_set_mode_params(
        self, mode: FlightMode, armed: bool = True
    ) -> tuple[float, float, float]:
        return (
            float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
            float(self.custom_mode(mode)),
            0.0,
        )

    def custom_mode_from_mode_params(self, param2: float, param3: float) -> int | None:
        return _param_int(param2, 0, 2**32 - 1)


PX4 = Px4Dialect()
ARDUPILOT = ArduPilotDialect()
DIALECTS: tuple[Dialect, ...] = (PX4, ARDUPILOT)
"""Every dialect, one per `Personality`."""

_BY_PERSONALITY = {d.personality: d for d in DIALECTS}
_BY_HEARTBEAT = {a: d for d in DIALECTS for a in d.heartbeat_autopilots}


def dialect_for(personality: Personality | str) -> Dialect:
    """The dialect of a personality (or its name 'px4' / 'ardupilot')."""
    try:
        p = personality if isinstance(personality, Personality) else Personality(personality)
    except ValueError:
        raise ValueError(
            f"unknown autopilot {personality!r}: expected one of "
            f"{', '.join(x.value for x in Personality)}"
        ) from None
    return _BY_PERSONALITY[p]


def dialect_from_heartbeat(autopilot: int) -> Dialect | None:
    """The dialect a HEARTBEAT's autopilot field announces (PX4 or GENERIC -> PX4; ARDUPILOTMEGA
    -> ArduPilot), None for any other autopilot."""
    return _BY_HEARTBEAT.get(int(autopilot))


def system_status(armed: bool, crashed: bool, failsafe: bool = False) -> int:
    """HEARTBEAT system_status: EMERGENCY when crashed, CRITICAL in a failsafe, ACTIVE when armed,
    STANDBY otherwise."""
    if crashed:
        return mavlink.MAV_STATE_EMERGENCY
    if failsafe:
        return mavlink.MAV_STATE_CRITICAL
    return mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
