"""PX4 and ArduPlane dialects: custom_mode numbers, DO_SET_MODE parameters, HEARTBEAT identity.

Oracle: pymavlink's own mode decoding (mavutil.interpret_px4_mode, mode_string_v10), written
independently of this code from the same autopilot sources.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from bridge import dialects
from bridge.dialects import ARDUPILOT, PX4, dialect_for, dialect_from_heartbeat
from bridge.mavlink import mavutil, message
from controllers.types import FlightMode, Personality

NAN = float("nan")


def test_px4_custom_mode_golden():
    assert PX4.custom_mode(FlightMode.EXTERNAL) == 0x00060000 == 393216  # main 6 (OFFBOARD)
    assert PX4.custom_mode(FlightMode.HOLD) == 0x03040000 == 50593792  # main 4, sub 3 (LOITER)
    assert dialects.px4_main_sub(0x03040000) == (4, 3)
    assert dialects.px4_custom_mode(4, 3) == 0x03040000
    with pytest.raises(ValueError, match="main and sub"):
        dialects.px4_custom_mode(256, 0)


def test_ardupilot_custom_mode_golden():
    assert ARDUPILOT.custom_mode(FlightMode.EXTERNAL) == 15  # GUIDED
    assert ARDUPILOT.custom_mode(FlightMode.HOLD) == 12  # LOITER


@pytest.mark.parametrize("d", [PX4, ARDUPILOT])
@pytest.mark.parametrize("mode", list(FlightMode))
def test_custom_mode_roundtrip(d, mode):
    assert d.mode_from_custom_mode(d.custom_mode(mode)) is mode


def test_other_autopilot_modes_decode_to_none_with_names():
    assert PX4.mode_from_custom_mode(dialects.px4_custom_mode(3)) is None  # POSCTL
    assert PX4.mode_from_custom_mode(dialects.px4_custom_mode(4, 5)) is None  # AUTO.RTL
    assert PX4.mode_name(dialects.px4_custom_mode(4, 5)) == "AUTO.RTL"
    assert PX4.mode_name(PX4.custom_mode(FlightMode.EXTERNAL)) == "OFFBOARD"
    assert PX4.mode_name(0x00630000) == "MODE(0x00630000)"
    assert ARDUPILOT.mode_from_custom_mode(11) is None
    assert ARDUPILOT.mode_name(11) == "RTL"
    assert ARDUPILOT.mode_name(99) == "MODE(99)"


def test_mode_names_agree_with_pymavlink():
    for mode in FlightMode:
        hb = message("HEARTBEAT", PX4.heartbeat_fields(mode, True, 4))
        assert (
            mavutil.mode_string_v10(hb)
            == {
                FlightMode.EXTERNAL: "OFFBOARD",
                FlightMode.HOLD: "LOITER",
            }[mode]
        )
        hb = message("HEARTBEAT", ARDUPILOT.heartbeat_fields(mode, True, 4))
        assert mavutil.mode_string_v10(hb) == ARDUPILOT.flight_mode_name(mode)


def test_heartbeat_fields_golden():
    assert PX4.heartbeat_fields(FlightMode.EXTERNAL, armed=True, system_status=4) == dict(
        type=1,  # MAV_TYPE_FIXED_WING
        autopilot=12,  # MAV_AUTOPILOT_PX4
        base_mode=129,  # CUSTOM_MODE_ENABLED | SAFETY_ARMED
        custom_mode=393216,
        system_status=4,  # MAV_STATE_ACTIVE
        mavlink_version=3,
    )
    assert ARDUPILOT.heartbeat_fields(FlightMode.HOLD, armed=False, system_status=3) == dict(
        type=1, autopilot=3, base_mode=1, custom_mode=12, system_status=3, mavlink_version=3
    )


def test_do_set_mode_params_golden():
    assert PX4.do_set_mode_params(FlightMode.EXTERNAL) == (129.0, 6.0, 0.0)  # as MAVSDK sends
    assert PX4.do_set_mode_params(FlightMode.HOLD) == (129.0, 4.0, 3.0)
    assert PX4.do_set_mode_params(FlightMode.HOLD, armed=False) == (1.0, 4.0, 3.0)
    assert ARDUPILOT.do_set_mode_params(FlightMode.EXTERNAL) == (1.0, 15.0, 0.0)
    assert ARDUPILOT.do_set_mode_params(FlightMode.HOLD) == (1.0, 12.0, 0.0)


@pytest.mark.parametrize("d", [PX4, ARDUPILOT])
@pytest.mark.parametrize("mode", list(FlightMode))
def test_do_set_mode_roundtrip(d, mode):
    assert d.mode_from_do_set_mode(*d.do_set_mode_params(mode)) is mode


@pytest.mark.parametrize(
    "d, params, expect",
    [
        (PX4, (129, 6, 0), FlightMode.EXTERNAL),
        (PX4, (1, 6, NAN), FlightMode.EXTERNAL),  # NaN sub mode read as none
        (PX4, (157, 4, 3), FlightMode.HOLD),  # other base-mode flags do not matter
        (PX4, (128, 6, 0), None),  # CUSTOM_MODE_ENABLED clear: not a custom mode request
        (PX4, (129, 4, 4), None),  # AUTO.MISSION
        (PX4, (129, 6.5, 0), None),  # not an integer
        (PX4, (NAN, 6, 0), None),
        (PX4, (129, 300, 0), None),
        (ARDUPILOT, (1, 15, 0), FlightMode.EXTERNAL),
        (ARDUPILOT, (129, 12, 0), FlightMode.HOLD),
        (ARDUPILOT, (1, 11, 0), None),  # RTL
        (ARDUPILOT, (0, 15, 0), None),
        (ARDUPILOT, (1, -15, 0), None),
        (ARDUPILOT, (1, float("inf"), 0), None),
    ],
)
def test_mode_from_do_set_mode(d, params, expect):
    assert d.mode_from_do_set_mode(*params) is expect


def test_dialect_lookup():
    assert dialect_for(Personality.PX4) is PX4
    assert dialect_for("ardupilot") is ARDUPILOT
    with pytest.raises(ValueError, match="unknown autopilot 'inav'"):
        dialect_for("inav")
    assert dialect_from_heartbeat(12) is PX4
    assert dialect_from_heartbeat(0) is PX4  # GENERIC (DESIGN.md) is read as PX4
    assert dialect_from_heartbeat(3) is ARDUPILOT
    assert dialect_from_heartbeat(8) is None  # MAV_AUTOPILOT_INVALID (a ground station)


def test_system_status():
    assert dialects.system_status(armed=True, crashed=False) == 4
    assert dialects.system_status(armed=False, crashed=False) == 3
    assert dialects.system_status(armed=True, crashed=False, failsafe=True) == 5
    assert dialects.system_status(armed=True, crashed=True) == 6


def test_rejection_results_follow_each_autopilot():
    assert PX4.mode_rejected_result == 1  # MAV_RESULT_TEMPORARILY_REJECTED
    assert ARDUPILOT.mode_rejected_result == 4  # MAV_RESULT_FAILED


def test_one_strategy_class_per_autopilot():
    assert isinstance(PX4, dialects.Px4Dialect) and isinstance(ARDUPILOT, dialects.ArduPilotDialect)
    assert dialects.DIALECTS == (PX4, ARDUPILOT)
    assert [d.personality for d in dialects.DIALECTS] == list(Personality)
    with pytest.raises(TypeError):
        dialects.Dialect()  # abstract: the autopilot's own conventions are missing
    with pytest.raises(AttributeError):
        PX4.hold_name = "POSCTL"  # the instances are shared: not writable


def test_what_the_external_mode_takes():
    # PX4 OFFBOARD: body rates + thrust, after a setpoint stream; ArduPlane GUIDED: attitude +
    # thrust, entered at once
    assert not PX4.uses_attitude_setpoint and PX4.needs_stream_before_external
    assert ARDUPILOT.uses_attitude_setpoint and not ARDUPILOT.needs_stream_before_external
    for p in Personality:
        d = dialect_for(p)
        assert d.uses_attitude_setpoint is p.uses_attitude_setpoint
        assert d.needs_stream_before_external is p.needs_stream_before_external


ROOT = Path(__file__).resolve().parents[2]
SOURCE_DIRS = ("aircraft", "bridge", "controllers", "sitl")
MAY_BRANCH = {"bridge/dialects.py", "controllers/types.py"}


def _names_a_personality(node: ast.AST) -> bool:
    """Personality.PX4 / .ARDUPILOT, or a dialect instance (PX4, dialects.ARDUPILOT, ...)."""
    if isinstance(node, ast.Attribute) and node.attr in ("PX4", "ARDUPILOT"):
        return True
    return isinstance(node, ast.Name) and node.id in ("PX4", "ARDUPILOT")


def test_only_the_dialects_branch_on_the_personality():
    """Outside bridge/dialects.py (and the Personality enum itself) nothing compares against a
    personality or a dialect instance: what differs is asked of the dialect or the personality
    (uses_attitude_setpoint, needs_stream_before_external, ...)."""
    found = []
    for d in SOURCE_DIRS:
        for path in sorted((ROOT / d).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel in MAY_BRANCH:
                continue
            for node in ast.walk(ast.parse(path.read_text(), rel)):
                if isinstance(node, ast.Compare) and any(
                    _names_a_personality(x) for x in (node.left, *node.comparators)
                ):
                    found.append(f"{rel}:{node.lineno}")
    assert found == []
