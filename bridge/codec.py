"""Pure functions between typed values (controllers.types) and MAVLink message fields.

Encoders take typed values in SI units and return the fields dict of one message, exactly as the
message constructor names them (`bridge.mavlink.message(name, fields)` builds it). Decoders take a
message (anything with the field attributes, e.g. a parsed pymavlink message) and return typed
values in SI units. No sockets, no clock: times come in as arguments.

Wire units (MAVLink common.xml), converted here and nowhere else:
- lat/lon in degE7 (int32), altitudes in mm (int32), velocities in cm/s (int16), headings and
  courses in cdeg (uint16, 0..35999, UINT16_MAX unknown), VFR_HUD heading in whole degrees and
  throttle in percent, GPS eph/epv as dilution x 100.
- Attitude quaternions (w, x, y, z) = `quat_wxyz` of `R_ned_frd`; body rates FRD in rad/s.
- Integer fields are rounded to the nearest integer (Python `round`, half to even) and saturated
  to their wire range; a non-finite input raises CodecError naming the field.

Altitudes: the vehicle's `alt_msl_m` goes out as both MSL and ellipsoid altitude (no geoid model);
the bridge converts it back to NED with controllers/geodesy.py against the same reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bridge.mavlink import mavlink
from controllers import so3
from controllers.geodesy import GeodeticOrigin, ned_from_geodetic
from controllers.types import AttitudeTarget, VehicleState
from controllers.vec import is_f64

UINT16_MAX = 65535
INT16_MIN, INT16_MAX = -32768, 32767
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
UINT32_MOD = 2**32

# SET_ATTITUDE_TARGET type_mask bits (ATTITUDE_TARGET_TYPEMASK, FACTS.md)
IGNORE_ROLL_RATE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
IGNORE_PITCH_RATE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
IGNORE_YAW_RATE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
IGNORE_THROTTLE = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
IGNORE_ATTITUDE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
IGNORE_RATES = IGNORE_ROLL_RATE | IGNORE_PITCH_RATE | IGNORE_YAW_RATE

# MAV_SYS_STATUS_SENSOR bits the stand-in reports present, enabled and (when healthy) healthy.
SENSORS_PRESENT = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE  # airspeed
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
)

MAV_LANDED_STATE_ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
MAV_LANDED_STATE_IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
MAV_VTOL_STATE_UNDEFINED = mavlink.MAV_VTOL_STATE_UNDEFINED
GPS_FIX_TYPE_3D = mavlink.GPS_FIX_TYPE_3D_FIX

SIGMA_NAME = "sigma"
NAMED_VALUE_NAME_LEN = 10


class CodecError(ValueError):
    """A value that cannot be put on the wire (non-finite, wrong shape); the message names it."""


# --- helpers ---------------------------------------------------------------------------------


def _finite(name: str, value) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise CodecError(f"{name} must be finite, got {v}")
    return v


def _int(name: str, value: float, lo: int, hi: int) -> int:
    v = float(value)
    if not math.isfinite(v):
        raise CodecError(f"{name} must be finite, got {v}")
    r = round(v)
    return lo if r < lo else (hi if r > hi else r)


def time_boot_ms(t_s: float) -> int:
    """Milliseconds since boot of a time in seconds, wrapped to uint32."""
    t = _finite("t_s", t_s)
    if t < 0:
        raise CodecError(f"t_s must be >= 0 since boot, got {t}")
    return int(round(t * 1000.0)) % UINT32_MOD


def time_usec(t_s: float) -> int:
    """Microseconds since boot of a time in seconds (uint64)."""
    t = _finite("t_s", t_s)
    if t < 0:
        raise CodecError(f"t_s must be >= 0 since boot, got {t}")
    return int(round(t * 1e6))


def deg_e7(name: str, deg: float) -> int:
    return _int(name, float(deg) * 1e7, INT32_MIN, INT32_MAX)


def mm(name: str, m: float) -> int:
    return _int(name, float(m) * 1000.0, INT32_MIN, INT32_MAX)


def cm_s_int16(name: str, mps: float) -> int:
    return _int(name, float(mps) * 100.0, INT16_MIN, INT16_MAX)


def cdeg_from_rad(name: str, angle_rad: float) -> int:
    """An angle in rad as centidegrees in [0, 35999]."""
    c = round(math.degrees(_finite(name, angle_rad)) % 360.0 * 100.0)
    return int(c) % 36000


def _rad_from_cdeg(cdeg: int) -> float | None:
    return None if int(cdeg) == UINT16_MAX else math.radians(int(cdeg) / 100.0)


_finite_state: list = [None]
"""The last state `_check_state` found finite. A VehicleState is frozen and holds read-only
arrays, so it stays finite: the telemetry of one poll (several messages from the same state)
checks it once."""


def _check_state(state: VehicleState) -> None:
    if state is _finite_state[0]:
        return
    if not state.is_finite():
        raise CodecError(f"vehicle state at t = {state.t_s} s is not finite")
    _finite_state[0] = state


def yaw_rad(R_ned_frd: np.ndarray) -> float:
    """Heading (yaw of the ZYX sequence) in (-pi, pi] of an attitude."""
    R = np.asarray(R_ned_frd, float)
    if R.shape == (3, 3):  # so3.euler_from_matrix's yaw without its roll and pitch
        (r00, r01, _), (r10, r11, _), (_, r21, r22) = R.tolist()
        if math.hypot(r21, r22) < 1e-12:  # gimbal lock: the whole heading in yaw
            return float(np.arctan2(-r01, r11))
        return float(np.arctan2(r10, r00))
    return float(so3.euler_from_matrix(R)[2])


# --- telemetry: encode -------------------------------------------------------------------------


def attitude_fields(state: VehicleState, time_boot_ms: int) -> dict:
    """ATTITUDE: roll, pitch, yaw in rad (ZYX of R_ned_frd, yaw in (-pi, pi]); FRD rates, rad/s."""
    _check_state(state)
    roll, pitch, yaw = so3.euler_from_matrix(state.R_ned_frd).tolist()
    p, q, r = state.rate_frd_rps.tolist()
    return dict(
        time_boot_ms=int(time_boot_ms),
        roll=roll,
        pitch=pitch,
        yaw=yaw,
        rollspeed=p,
        pitchspeed=q,
        yawspeed=r,
    )


def attitude_quaternion_fields(state: VehicleState, time_boot_ms: int) -> dict:
    """ATTITUDE_QUATERNION: q1..q4 = quat_wxyz of R_ned_frd (w >= 0); FRD rates in rad/s."""
    _check_state(state)
    w, x, y, z = so3.quat_wxyz_from_matrix(state.R_ned_frd).tolist()
    p, q, r = state.rate_frd_rps.tolist()
    return dict(
        time_boot_ms=int(time_boot_ms),
        q1=w,
        q2=x,
        q3=y,
        q4=z,
        rollspeed=p,
        pitchspeed=q,
        yawspeed=r,
        repr_offset_q=[1.0, 0.0, 0.0, 0.0],  # no display offset
    )


def local_position_ned_fields(state: VehicleState, time_boot_ms: int) -> dict:
    """LOCAL_POSITION_NED: x, y, z in m and vx, vy, vz in m/s, local NED about home."""
    _check_state(state)
    x, y, z = state.pos_ned_m.tolist()
    vx, vy, vz = state.vel_ned_mps.tolist()
    return dict(time_boot_ms=int(time_boot_ms), x=x, y=y, z=z, vx=vx, vy=vy, vz=vz)


def global_position_int_fields(state: VehicleState, time_boot_ms: int, home_alt_m: float) -> dict:
    """GLOBAL_POSITION_INT: lat/lon degE7, alt mm (MSL), relative_alt mm above home, velocity NED
    in cm/s, hdg in cdeg (yaw of the attitude)."""
    _check_state(state)
    vn, ve, vd = state.vel_ned_mps.tolist()
    alt = state.alt_msl_m
    # (deg_e7, mm and cm_s_int16 spelled out: this message goes at 25 Hz)
    return dict(
        time_boot_ms=int(time_boot_ms),
        lat=_int("lat_deg", float(state.lat_deg) * 1e7, INT32_MIN, INT32_MAX),
        lon=_int("lon_deg", float(state.lon_deg) * 1e7, INT32_MIN, INT32_MAX),
        alt=_int("alt_msl_m", float(alt) * 1000.0, INT32_MIN, INT32_MAX),
        relative_alt=_int(
            "relative_alt_m",
            float(alt - _finite("home_alt_m", home_alt_m)) * 1000.0,
            INT32_MIN,
            INT32_MAX,
        ),
        vx=_int("vel_n_mps", vn * 100.0, INT16_MIN, INT16_MAX),
        vy=_int("vel_e_mps", ve * 100.0, INT16_MIN, INT16_MAX),
        vz=_int("vel_d_mps", vd * 100.0, INT16_MIN, INT16_MAX),
        hdg=cdeg_from_rad("yaw_rad", yaw_rad(state.R_ned_frd)),
    )


def vfr_hud_fields(state: VehicleState) -> dict:
    """VFR_HUD: airspeed and groundspeed m/s, heading whole degrees [0, 360), throttle percent
    (0 when unknown), alt m MSL, climb m/s (up positive)."""
    _check_state(state)
    vn, ve, vd = state.vel_ned_mps.tolist()
    throttle = state.throttle if math.isfinite(state.throttle) else 0.0
    return dict(
        airspeed=float(state.airspeed_mps),
        groundspeed=math.hypot(vn, ve),
        heading=int(round(math.degrees(yaw_rad(state.R_ned_frd)) % 360.0)) % 360,
        throttle=_int("throttle", 100.0 * throttle, 0, 100),
        alt=_finite("alt_msl_m", state.alt_msl_m),
        climb=-vd,
    )


def sys_status_fields(
    *, healthy: bool = True, errors_comm: int = 0, load_permille: int = 0
) -> dict:
    """SYS_STATUS: the stand-in's sensor set (SENSORS_PRESENT), all healthy unless `healthy` is
    False; no battery model (voltage UINT16_MAX, current -1, remaining -1, i.e. unknown);
    errors_comm = the endpoint's count of corrupt input (saturated at 65535)."""
    return dict(
        onboard_control_sensors_present=SENSORS_PRESENT,
        onboard_control_sensors_enabled=SENSORS_PRESENT,
        onboard_control_sensors_health=SENSORS_PRESENT if healthy else 0,
        load=_int("load_permille", load_permille, 0, 1000),
        voltage_battery=UINT16_MAX,
        current_battery=-1,
        battery_remaining=-1,
        drop_rate_comm=0,
        errors_comm=_int("errors_comm", errors_comm, 0, UINT16_MAX),
        errors_count1=0,
        errors_count2=0,
        errors_count3=0,
        errors_count4=0,
        onboard_control_sensors_present_extended=0,
        onboard_control_sensors_enabled_extended=0,
        onboard_control_sensors_health_extended=0,
    )


def gps_raw_int_fields(state: VehicleState, time_usec: int, satellites_visible: int = 12) -> dict:
    """GPS_RAW_INT: a perfect 3D fix at the aircraft: lat/lon degE7, alt mm (MSL, also as
    ellipsoid altitude), eph/epv 100 (dilution 1.0), vel cm/s ground speed, cog cdeg from the
    ground velocity (UINT16_MAX below 1 cm/s), accuracies 0 (simulated), yaw 0 (not available)."""
    _check_state(state)
    vn, ve, _ = state.vel_ned_mps.tolist()
    gs = math.hypot(vn, ve)
    return dict(
        time_usec=int(time_usec),
        fix_type=GPS_FIX_TYPE_3D,
        lat=deg_e7("lat_deg", state.lat_deg),
        lon=deg_e7("lon_deg", state.lon_deg),
        alt=mm("alt_msl_m", state.alt_msl_m),
        eph=100,
        epv=100,
        vel=_int("groundspeed_mps", gs * 100.0, 0, UINT16_MAX - 1),
        cog=cdeg_from_rad("cog_rad", math.atan2(ve, vn)) if gs >= 0.01 else UINT16_MAX,
        satellites_visible=int(satellites_visible),
        alt_ellipsoid=mm("alt_msl_m", state.alt_msl_m),
        h_acc=0,
        v_acc=0,
        vel_acc=0,
        hdg_acc=0,
        yaw=0,
    )


def home_position_fields(
    home_lat_deg: float,
    home_lon_deg: float,
    home_alt_m: float,
    home_pos_ned_m: np.ndarray,
    time_usec: int,
) -> dict:
    """HOME_POSITION: latitude/longitude degE7, altitude mm, x/y/z its local NED position in m,
    q identity, approach vector 0."""
    x, y, z = (_finite("home_pos_ned_m", v) for v in np.asarray(home_pos_ned_m, float))
    return dict(
        latitude=deg_e7("home_lat_deg", home_lat_deg),
        longitude=deg_e7("home_lon_deg", home_lon_deg),
        altitude=mm("home_alt_m", home_alt_m),
        x=x,
        y=y,
        z=z,
        q=[1.0, 0.0, 0.0, 0.0],
        approach_x=0.0,
        approach_y=0.0,
        approach_z=0.0,
        time_usec=int(time_usec),
    )


def extended_sys_state_fields(in_air: bool) -> dict:
    """EXTENDED_SYS_STATE: not a VTOL (UNDEFINED), landed state IN_AIR or ON_GROUND."""
    return dict(
        vtol_state=MAV_VTOL_STATE_UNDEFINED,
        landed_state=MAV_LANDED_STATE_IN_AIR if in_air else MAV_LANDED_STATE_ON_GROUND,
    )


def named_value_float_fields(name: str, value: float, time_boot_ms: int) -> dict:
    """NAMED_VALUE_FLOAT: name of at most 10 ASCII characters, value as float32."""
    encoded = name.encode("ascii")
    if not 0 < len(encoded) <= NAMED_VALUE_NAME_LEN:
        raise CodecError(f"NAMED_VALUE_FLOAT name {name!r} must be 1 to 10 ASCII characters")
    return dict(time_boot_ms=int(time_boot_ms), name=encoded, value=_finite(name, value))


def statustext_fields(severity: int, text: str) -> dict:
    """STATUSTEXT: one line of at most 50 ASCII characters (longer text is cut)."""
    return dict(severity=int(severity), text=text.encode("ascii", "replace")[:50], id=0,
                chunk_seq=0)  # fmt: skip


_SIGMA_NAME_ASCII = SIGMA_NAME.encode("ascii")


def sigma_fields(sigma: float, time_boot_ms: int) -> dict:
    """The field reading at the aircraft as NAMED_VALUE_FLOAT "sigma": the fields of
    named_value_float_fields(SIGMA_NAME, ...), with the name encoded (and its length checked)
    once, not at every message."""
    return dict(
        time_boot_ms=int(time_boot_ms), name=_SIGMA_NAME_ASCII, value=_finite(SIGMA_NAME, sigma)
    )


# --- telemetry: decode -------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class AttitudeReading:
    """ATTITUDE or ATTITUDE_QUATERNION decoded: attitude R_ned_frd and quat_wxyz, FRD rates."""

    time_boot_ms: int
    quat_wxyz: np.ndarray
    R_ned_frd: np.ndarray
    rate_frd_rps: np.ndarray

    @property
    def euler_rad(self) -> np.ndarray:
        """(roll, pitch, yaw) in rad, ZYX."""
        return so3.euler_from_matrix(self.R_ned_frd)


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """LOCAL_POSITION_NED decoded: position in m and velocity in m/s, the vehicle's local NED."""

    time_boot_ms: int
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT decoded: degrees, metres (MSL and above home), NED m/s, heading rad
    in [0, 2 pi) or None when unknown."""

    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    relative_alt_m: float
    vel_ned_mps: np.ndarray
    heading_rad: float | None


@dataclass(frozen=True, slots=True)
class AirData:
    """VFR_HUD decoded: airspeed and groundspeed m/s, heading deg, throttle in [0, 1], alt m MSL,
    climb m/s (up positive)."""

    airspeed_mps: float
    groundspeed_mps: float
    heading_deg: int
    throttle: float
    alt_msl_m: float
    climb_mps: float


@dataclass(frozen=True, slots=True)
class SystemStatus:
    """SYS_STATUS decoded: sensor bitmasks, health of every present-and-enabled sensor, the count
    of corrupt input reported, battery voltage V and remaining percent (None when unknown)."""

    sensors_present: int
    sensors_enabled: int
    sensors_health: int
    healthy: bool
    errors_comm: int
    battery_voltage_v: float | None
    battery_remaining_pct: int | None


@dataclass(frozen=True, slots=True)
class GpsFix:
    """GPS_RAW_INT decoded."""

    time_usec: int
    fix_type: int
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    groundspeed_mps: float
    course_rad: float | None
    satellites_visible: int


@dataclass(frozen=True, slots=True)
class HomePosition:
    """HOME_POSITION decoded: geodetic home (deg, deg, m) and its local NED position in m."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    pos_ned_m: np.ndarray

    def origin(self) -> GeodeticOrigin:
        return GeodeticOrigin(self.lat_deg, self.lon_deg, self.alt_m)


@dataclass(frozen=True, slots=True)
class ExtendedState:
    """EXTENDED_SYS_STATE decoded."""

    vtol_state: int
    landed_state: int

    @property
    def in_air(self) -> bool:
        return self.landed_state == MAV_LANDED_STATE_IN_AIR


def _vec3(*values) -> np.ndarray:
    v = np.array([float(x) for x in values])
    v.setflags(write=False)
    return v


def attitude_from_message(msg) -> AttitudeReading:
    """ATTITUDE -> attitude and rates."""
    R = so3.matrix_from_euler(float(msg.roll), float(msg.pitch), float(msg.yaw))
    R.setflags(write=False)
    return AttitudeReading(
        int(msg.time_boot_ms),
        so3.quat_wxyz_from_matrix(R),
        R,
        _vec3(msg.rollspeed, msg.pitchspeed, msg.yawspeed),
    )


def check_attitude_quaternion(msg) -> None:
    """CodecError when an ATTITUDE_QUATERNION's quaternion is zero or non-finite (exactly the
    messages `attitude_quaternion_from_message` refuses), without decoding the rest."""
    w, x, y, z = float(msg.q1), float(msg.q2), float(msg.q3), float(msg.q4)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (math.isfinite(n) and n >= 1e-9):
        raise CodecError(
            f"ATTITUDE_QUATERNION q = {[w, x, y, z]}: quaternion must be finite and non-zero"
        )


def attitude_quaternion_from_message(msg) -> AttitudeReading:
    """ATTITUDE_QUATERNION -> attitude (quaternion normalised) and rates; CodecError when the
    quaternion is zero or non-finite."""
    # the matrix from the four floats (so3.matrix_from_quat_wxyz's one-quaternion path, without
    # its array); the quaternion array only for the normalised copy the reading keeps
    w, x, y, z = float(msg.q1), float(msg.q2), float(msg.q3), float(msg.q4)
    q = np.array((w, x, y, z))
    try:
        R = so3.matrix_from_quat_wxyz_floats(w, x, y, z)
    except ValueError as exc:
        raise CodecError(f"ATTITUDE_QUATERNION q = {q.tolist()}: {exc}") from None
    q = q / math.sqrt(q.dot(q))  # np.linalg.norm(q), without its dispatch
    q.setflags(write=False)
    R.setflags(write=False)
    rates = np.array((float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)))
    rates.setflags(write=False)
    return AttitudeReading(int(msg.time_boot_ms), q, R, rates)


def local_position_from_message(msg) -> LocalPosition:
    return LocalPosition(
        int(msg.time_boot_ms), _vec3(msg.x, msg.y, msg.z), _vec3(msg.vx, msg.vy, msg.vz)
    )


def global_position_from_message(msg) -> GlobalPosition:
    return GlobalPosition(
        time_boot_ms=int(msg.time_boot_ms),
        lat_deg=int(msg.lat) / 1e7,
        lon_deg=int(msg.lon) / 1e7,
        alt_msl_m=int(msg.alt) / 1000.0,
        relative_alt_m=int(msg.relative_alt) / 1000.0,
        vel_ned_mps=_vec3(int(msg.vx) / 100.0, int(msg.vy) / 100.0, int(msg.vz) / 100.0),
        heading_rad=_rad_from_cdeg(msg.hdg),
    )


# --- wind ------------------------------------------------------------------------------------

WIND_MAX_MPS = 100.0
"""A wind estimate faster than this (or not finite) is not one: CodecError."""


def _wind_checked(wind_ned_mps) -> np.ndarray:
    """`wind_ned_mps` as a (3,) float array; CodecError unless 3 finite values within
    WIND_MAX_MPS."""
    w = np.asarray(wind_ned_mps, dtype=float)
    if w.shape == (3,):
        # Fast path: a finite sum of squares means every component is finite (inf and NaN
        # propagate), and then np.linalg.norm(w) is sqrt(w.dot(w)); an overflowing sum of huge
        # finite values, or a wind too fast, takes the full check below.
        ss = float(w.dot(w))
        if math.isfinite(ss) and math.sqrt(ss) <= WIND_MAX_MPS:
            return w
    if w.shape != (3,) or not np.all(np.isfinite(w)) or float(np.linalg.norm(w)) > WIND_MAX_MPS:
        raise CodecError(f"wind must be 3 finite NED values within {WIND_MAX_MPS} m/s, got {w}")
    return w


def wind_cov_fields(wind_ned_mps, time_usec: int, alt_msl_m: float) -> dict:
    """WIND_COV (PX4's wind estimate): wind_x, wind_y, wind_z the wind's velocity north, east,
    down in m/s (the velocity of the air), variances and accuracies not given (NaN, 0)."""
    w = _wind_checked(wind_ned_mps)
    return dict(
        time_usec=time_usec,
        wind_x=float(w[0]),
        wind_y=float(w[1]),
        wind_z=float(w[2]),
        var_horiz=float("nan"),
        var_vert=float("nan"),
        wind_alt=float(alt_msl_m) if math.isfinite(alt_msl_m) else float("nan"),
        horiz_accuracy=0.0,
        vert_accuracy=0.0,
    )


def wind_from_wind_cov(msg) -> np.ndarray:
    """The NED wind (m/s) of a WIND_COV; CodecError if not finite or absurd."""
    return _wind_checked((float(msg.wind_x), float(msg.wind_y), float(msg.wind_z)))


def ardupilot_wind_fields(wind_ned_mps) -> dict:
    """WIND (ardupilotmega) as ArduPlane sends it (GCS_MAVLINK_Plane::send_wind): direction the
    wind comes *from* in degrees, atan2(-wind_e, -wind_n); speed |wind| (all three axes);
    speed_z the down component."""
    w = _wind_checked(wind_ned_mps)
    return dict(
        direction=float(math.degrees(math.atan2(-w[1], -w[0]))),
        speed=float(np.linalg.norm(w)),
        speed_z=float(w[2]),
    )


def wind_from_ardupilot_wind(msg) -> np.ndarray:
    """The NED wind (m/s) of a WIND: horizontal speed sqrt(speed^2 - speed_z^2) blowing away from
    `direction`; CodecError if not finite or absurd."""
    d, sp, sz = float(msg.direction), float(msg.speed), float(msg.speed_z)
    if not (math.isfinite(d) and math.isfinite(sp) and math.isfinite(sz)):
        raise CodecError(f"WIND not finite: {d}, {sp}, {sz}")
    h = math.sqrt(max(sp * sp - sz * sz, 0.0))
    rad = math.radians(d)
    return _wind_checked((-h * math.cos(rad), -h * math.sin(rad), sz))


def vfr_hud_from_message(msg) -> AirData:
    return AirData(
        airspeed_mps=float(msg.airspeed),
        groundspeed_mps=float(msg.groundspeed),
        heading_deg=int(msg.heading),
        throttle=int(msg.throttle) / 100.0,
        alt_msl_m=float(msg.alt),
        climb_mps=float(msg.climb),
    )


def sys_status_from_message(msg) -> SystemStatus:
    present = int(msg.onboard_control_sensors_present)
    enabled = int(msg.onboard_control_sensors_enabled)
    health = int(msg.onboard_control_sensors_health)
    watched = present & enabled
    return SystemStatus(
        sensors_present=present,
        sensors_enabled=enabled,
        sensors_health=health,
        healthy=(health & watched) == watched,
        errors_comm=int(msg.errors_comm),
        battery_voltage_v=None
        if int(msg.voltage_battery) == UINT16_MAX
        else int(msg.voltage_battery) / 1000.0,
        battery_remaining_pct=None
        if int(msg.battery_remaining) < 0
        else int(msg.battery_remaining),
    )


def gps_raw_from_message(msg) -> GpsFix:
    return GpsFix(
        time_usec=int(msg.time_usec),
        fix_type=int(msg.fix_type),
        lat_deg=int(msg.lat) / 1e7,
        lon_deg=int(msg.lon) / 1e7,
        alt_msl_m=int(msg.alt) / 1000.0,
        groundspeed_mps=int(msg.vel) / 100.0,
        course_rad=_rad_from_cdeg(msg.cog),
        satellites_visible=int(msg.satellites_visible),
    )


def home_position_from_message(msg) -> HomePosition:
    return HomePosition(
        lat_deg=int(msg.latitude) / 1e7,
        lon_deg=int(msg.longitude) / 1e7,
        alt_m=int(msg.altitude) / 1000.0,
        pos_ned_m=_vec3(msg.x, msg.y, msg.z),
    )


def extended_sys_state_from_message(msg) -> ExtendedState:
    return ExtendedState(int(msg.vtol_state), int(msg.landed_state))


def named_value_float_from_message(msg) -> tuple[str, float, int]:
    """NAMED_VALUE_FLOAT -> (name, value, time_boot_ms); the name without trailing NULs."""
    name = msg.name
    if isinstance(name, (bytes, bytearray)):
        name = bytes(name).rstrip(b"\x00").decode("ascii", errors="replace")
    return str(name).rstrip("\x00"), float(msg.value), int(msg.time_boot_ms)


def sigma_from_message(msg) -> float | None:
    """The field reading of a NAMED_VALUE_FLOAT "sigma", None for any other name."""
    name, value, _ = named_value_float_from_message(msg)
    return value if name == SIGMA_NAME else None


def _readonly_f64(arr, shape: tuple[int, ...]) -> bool:
    """True for a read-only float64 ndarray of `shape`: what the decoders here make (and
    VehicleState's constructor would copy into an equal read-only array)."""
    return is_f64(arr, shape) and not arr.flags.writeable


def vehicle_state_from_telemetry(
    t_s: float,
    attitude: AttitudeReading,
    position: GlobalPosition,
    air: AirData | None,
    origin: GeodeticOrigin,
) -> VehicleState:
    """A VehicleState from decoded telemetry, positions in the local NED of `origin` (geodesy
    through controllers/geodesy.py). Airspeed NaN without VFR_HUD; alpha, beta, load factor and
    height above ground NaN (not on the wire); throttle from VFR_HUD.

    Speed: when the readings hold what the decoders here make (read-only float64 arrays of the
    fields' shapes; nobody writes them) the state is built with `VehicleState.trusted`: the
    position is a new array made for it alone and the others are shared read-only, which is what
    the constructor's copies would hold. Anything else goes through the constructor and its
    checks. Both give equal states.
    """
    pos = ned_from_geodetic(position.lat_deg, position.lon_deg, position.alt_msl_m, origin)
    vel, R, rate = position.vel_ned_mps, attitude.R_ned_frd, attitude.rate_frd_rps
    fields = dict(
        t_s=float(t_s),
        pos_ned_m=pos,
        vel_ned_mps=vel,
        R_ned_frd=R,
        rate_frd_rps=rate,
        airspeed_mps=float("nan") if air is None else air.airspeed_mps,
        lat_deg=position.lat_deg,
        lon_deg=position.lon_deg,
        alt_msl_m=position.alt_msl_m,
        throttle=float("nan") if air is None else air.throttle,
    )
    if (
        is_f64(pos, (3,))
        and _readonly_f64(vel, (3,))
        and _readonly_f64(R, (3, 3))
        and _readonly_f64(rate, (3,))
    ):
        nan = float("nan")  # (the constructor's defaults: not on the wire)
        return VehicleState.trusted(
            **fields, alpha_rad=nan, beta_rad=nan, load_factor=nan, h_agl_m=nan
        )
    return VehicleState(**fields)


# --- SET_ATTITUDE_TARGET -----------------------------------------------------------------------


def attitude_target_type_mask(target: AttitudeTarget) -> int:
    """type_mask of a target: ignore bits set for each part that is None."""
    mask = 0
    if target.rate_frd_rps is None:
        mask |= IGNORE_RATES
    if target.thrust is None:
        mask |= IGNORE_THROTTLE
    if target.quat_wxyz is None:
        mask |= IGNORE_ATTITUDE
    return mask


def attitude_target_fields(
    target: AttitudeTarget, target_system: int, target_component: int, time_boot_ms: int
) -> dict:
    """SET_ATTITUDE_TARGET fields: body rates FRD in rad/s, q = quat_wxyz of the attitude target,
    thrust raw throttle [0, 1]; absent parts are zero (identity q) with their ignore bit set.
    CodecError for a non-finite part (a setpoint is never sent with NaN)."""
    if not target.is_finite():
        raise CodecError(f"attitude target is not finite: {target}")
    rates = [0.0, 0.0, 0.0] if target.rate_frd_rps is None else target.rate_frd_rps.tolist()
    q = [1.0, 0.0, 0.0, 0.0] if target.quat_wxyz is None else target.quat_wxyz.tolist()
    return dict(
        time_boot_ms=int(time_boot_ms),
        target_system=int(target_system),
        target_component=int(target_component),
        type_mask=attitude_target_type_mask(target),
        q=q,
        body_roll_rate=rates[0],
        body_pitch_rate=rates[1],
        body_yaw_rate=rates[2],
        thrust=0.0 if target.thrust is None else float(target.thrust),
    )


def attitude_target_from_message(msg) -> AttitudeTarget:
    """SET_ATTITUDE_TARGET (or ATTITUDE_TARGET) -> AttitudeTarget, honouring type_mask.

    Rates are present unless all three rate-ignore bits are set; an axis whose own bit alone is
    set decodes as 0 rad/s. The quaternion is passed as sent (not normalised) unless ignored;
    thrust unless ignored. Values are not checked here (the receiver checks finiteness).
    """
    mask = int(msg.type_mask)
    rates = None
    if mask & IGNORE_RATES != IGNORE_RATES:
        rates = np.array(
            [
                0.0 if mask & IGNORE_ROLL_RATE else float(msg.body_roll_rate),
                0.0 if mask & IGNORE_PITCH_RATE else float(msg.body_pitch_rate),
                0.0 if mask & IGNORE_YAW_RATE else float(msg.body_yaw_rate),
            ]
        )
    quat = None if mask & IGNORE_ATTITUDE else np.array([float(v) for v in msg.q])
    thrust = None if mask & IGNORE_THROTTLE else float(msg.thrust)
    return AttitudeTarget(rate_frd_rps=rates, quat_wxyz=quat, thrust=thrust)


def attitude_target_all_finite(msg) -> bool:
    """True when every float field of a SET_ATTITUDE_TARGET is finite, used or ignored."""
    values = [msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate, msg.thrust, *msg.q]
    return all(math.isfinite(float(v)) for v in values)
