"""The two autopilot dialects, PX4 and ArduPlane: HEARTBEAT identity, custom_mode numbers, the
DO_SET_MODE parameters each one takes, and their mapping to controllers.types.FlightMode.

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

import math
from dataclasses import dataclass

from controllers.types import FlightMode, Personality

# MAVLink enum values used here (common.xml)
MAV_TYPE_FIXED_WING = 1
MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5
MAV_STATE_EMERGENCY = 6
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_FAILED = 4
MAVLINK_VERSION = 3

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


@dataclass(frozen=True, slots=True)
class Dialect:
    """One autopilot's MAVLink conventions. Use the module's `PX4` and `ARDUPILOT`."""

    personality: Personality
    autopilot: int  # HEARTBEAT autopilot
    vehicle_type: int  # HEARTBEAT type
    external_name: str  # the wire name of FlightMode.EXTERNAL
    hold_name: str  # the wire name of FlightMode.HOLD
    mode_rejected_result: int  # COMMAND_ACK result when a known mode is refused

    # --- custom_mode --------------------------------------------------------------------------

    def custom_mode(self, mode: FlightMode) -> int:
        """HEARTBEAT custom_mode of a flight mode."""
        if self.personality is Personality.PX4:
            if mode is FlightMode.EXTERNAL:
                return px4_custom_mode(PX4_MAIN_OFFBOARD)
            return px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER)
        return ARDUPLANE_GUIDED if mode is FlightMode.EXTERNAL else ARDUPLANE_LOITER

    def mode_from_custom_mode(self, custom_mode: int) -> FlightMode | None:
        """The flight mode a HEARTBEAT custom_mode means, None for any other autopilot mode."""
        if self.personality is Personality.PX4:
            main, sub = px4_main_sub(custom_mode)
            if main == PX4_MAIN_OFFBOARD:
                return FlightMode.EXTERNAL
            if main == PX4_MAIN_AUTO and sub == PX4_SUB_AUTO_LOITER:
                return FlightMode.HOLD
            return None
        c = int(custom_mode)
        if c == ARDUPLANE_GUIDED:
            return FlightMode.EXTERNAL
        if c == ARDUPLANE_LOITER:
            return FlightMode.HOLD
        return None

    def mode_name(self, custom_mode: int) -> str:
        """Human name of a custom_mode ('OFFBOARD', 'AUTO.LOITER', 'GUIDED', 'MODE(0x...)')."""
        if self.personality is Personality.PX4:
            main, sub = px4_main_sub(custom_mode)
            name = PX4_MAIN_MODES.get(main)
            if name is None:
                return f"MODE(0x{int(custom_mode):08x})"
            if main == PX4_MAIN_AUTO:
                return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, str(sub))}"
            return name
        return ARDUPLANE_MODES.get(int(custom_mode), f"MODE({int(custom_mode)})")

    def flight_mode_name(self, mode: FlightMode) -> str:
        """The wire name of a flight mode in this dialect ('OFFBOARD', 'GUIDED', ...)."""
        return self.external_name if mode is FlightMode.EXTERNAL else self.hold_name

    # --- HEARTBEAT ----------------------------------------------------------------------------

    def base_mode(self, armed: bool) -> int:
        """base_mode: CUSTOM_MODE_ENABLED, plus SAFETY_ARMED when armed (DESIGN.md section 7)."""
        return MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)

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

    # --- DO_SET_MODE --------------------------------------------------------------------------

    def do_set_mode_params(
        self, mode: FlightMode, armed: bool = True
    ) -> tuple[float, float, float]:
        """(param1, param2, param3) of COMMAND_LONG MAV_CMD_DO_SET_MODE requesting `mode`.

        PX4 OFFBOARD armed: (129, 6, 0); PX4 Hold: (129, 4, 3); ArduPlane GUIDED: (1, 15, 0).
        """
        if self.personality is Personality.PX4:
            main, sub = px4_main_sub(self.custom_mode(mode))
            return float(self.base_mode(armed)), float(main), float(sub)
        return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(self.custom_mode(mode)), 0.0

    def custom_mode_from_do_set_mode(
        self, param1: float, param2: float, param3: float
    ) -> int | None:
        """The custom_mode a DO_SET_MODE asks for, None when it does not ask for a custom mode
        (CUSTOM_MODE_ENABLED clear in param1) or the numbers are not valid mode numbers."""
        base = _param_int(param1, 0, 255)
        if base is None or not base & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        if self.personality is Personality.PX4:
            main = _param_int(param2, 0, 255)
            # some senders leave the sub mode NaN for main modes without one
            sub = 0 if math.isnan(float(param3)) else _param_int(param3, 0, 255)
            if main is None or sub is None:
                return None
            return px4_custom_mode(main, sub)
        return _param_int(param2, 0, 2**32 - 1)

    def mode_from_do_set_mode(
        self, param1: float, param2: float, param3: float
    ) -> FlightMode | None:
        """The flight mode a DO_SET_MODE asks for, None when it is no mode of the stand-in."""
        custom = self.custom_mode_from_do_set_mode(param1, param2, param3)
        return None if custom is None else self.mode_from_custom_mode(custom)


PX4 = Dialect(
    personality=Personality.PX4,
    autopilot=MAV_AUTOPILOT_PX4,
    vehicle_type=MAV_TYPE_FIXED_WING,
    external_name="OFFBOARD",
    hold_name="AUTO.LOITER",
    mode_rejected_result=MAV_RESULT_TEMPORARILY_REJECTED,  # PX4 commander: transition denied
)

ARDUPILOT = Dialect(
    personality=Personality.ARDUPILOT,
    autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA,
    vehicle_type=MAV_TYPE_FIXED_WING,
    external_name="GUIDED",
    hold_name="LOITER",
    mode_rejected_result=MAV_RESULT_FAILED,  # ArduPilot GCS_Common: set_mode() refused
)


def dialect_for(personality: Personality | str) -> Dialect:
    """The dialect of a personality (or its name 'px4' / 'ardupilot')."""
    try:
        p = personality if isinstance(personality, Personality) else Personality(personality)
    except ValueError:
        raise ValueError(
            f"unknown autopilot {personality!r}: expected one of "
            f"{', '.join(x.value for x in Personality)}"
        ) from None
    return PX4 if p is Personality.PX4 else ARDUPILOT


def dialect_from_heartbeat(autopilot: int) -> Dialect | None:
    """The dialect a HEARTBEAT's autopilot field announces (PX4 or GENERIC -> PX4; ARDUPILOTMEGA
    -> ArduPilot), None for any other autopilot."""
    a = int(autopilot)
    if a in (MAV_AUTOPILOT_PX4, MAV_AUTOPILOT_GENERIC):
        return PX4
    if a == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ARDUPILOT
    return None


def system_status(armed: bool, crashed: bool, failsafe: bool = False) -> int:
    """HEARTBEAT system_status: EMERGENCY when crashed, CRITICAL in a failsafe, ACTIVE when armed,
    STANDBY otherwise."""
    if crashed:
        return MAV_STATE_EMERGENCY
    if failsafe:
        return MAV_STATE_CRITICAL
    return MAV_STATE_ACTIVE if armed else MAV_STATE_STANDBY
