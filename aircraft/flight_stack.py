"""The stand-in autopilot: a small fixed-wing flight stack flying an `Aircraft`, on simulated time.

It implements `controllers.types.Autopilot`, the face the vehicle-side MAVLink endpoint drives, and
imitates a PX4 fixed-wing (OFFBOARD) or, with `Personality.ARDUPILOT`, ArduPlane (GUIDED):

- Rate loop (every control step): per axis PI plus feed-forward from FRD body-rate setpoints to
  aileron, elevator and rudder, gains scheduled on dynamic pressure (scale qbar_ref / qbar, as PX4
  scales its rate gains with airspeed squared), integrator clamp and conditional integration
  (anti-windup), surface limits, and a backlash inverse for surfaces whose actuator has
  hysteresis (c172x's elevator: without it q limit-cycles by about 10 %). Signs (c172x):
  +aileron -> +p, +elevator -> -q, +rudder -> -r.
- EXTERNAL (PX4 OFFBOARD / ArduPlane GUIDED): PX4 takes body rates (clamped to the airframe's
  limits) and thrust as raw throttle in [0, 1]; a PX4 setpoint with the rates ignored but an
  attitude given is flown as an attitude setpoint. ArduPlane takes the quaternion's roll and
  pitch (the attitude loop makes the body rates, with a coordinated-turn yaw rate) plus thrust,
  and ignores the body rates. Without thrust, the airspeed loop holds the cruise airspeed. Every
  accepted setpoint is proof of life; `loss_timeout_s` (COM_OF_LOSS_T / GUID_TIMEOUT) after the
  last one it falls back to HOLD and counts a failsafe (checked every control step, so it fires
  between loss_timeout_s and loss_timeout_s + 1 / control_hz after the last setpoint).
- HOLD (PX4 AUTO.LOITER / ArduPlane LOITER, the start mode): a clockwise level orbit, entered
  tangentially (centre one loiter radius to the right of the course at entry), at the altitude of
  entry and the cruise airspeed, with its own course-to-bank, altitude-to-pitch and
  airspeed-to-throttle loops feeding the same attitude and rate loops.
- Entering EXTERNAL: PX4 refuses OFFBOARD unless a setpoint was accepted within the last
  loss_timeout_s (PX4 wants a setpoint stream before it switches; this is the simple version of
  that check). In HOLD, PX4 accepts and stores setpoints (the stream that makes OFFBOARD possible)
  but does not fly them; ArduPlane rejects setpoints outside GUIDED. Entering GUIDED is always
  allowed; until the first setpoint arrives it keeps orbiting, and the loss timer runs from entry.

The modes, the stored setpoint and the failsafe are `aircraft.modes.FlightModes`'s; this module
holds the control loops that fly them; the parameters are `aircraft.parameters`'s.

Parameters (`params`, `set_param`: PX4's or ArduPlane's names) are bounded so that no accepted
value makes the aircraft unflyable (aircraft/parameters.py); a value outside its bounds is refused.

`cruise_airspeed_mps` defaults to the airspeed the aircraft was trimmed at (raised to the
airframe's minimum cruise airspeed, which keeps elevator authority for a level turn), so an
aircraft started at 25 m/s holds 25 m/s. Time is the aircraft's simulated time (`t_s`); nothing
reads the wall clock. A crash (aircraft.fdm.CrashError) propagates out of `step()` and
`run_until()`.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from controllers import tecs
from controllers.guidance import tecs_settings
from controllers.types import (
    G_MPS2,
    AttitudeTarget,
    AutopilotStatus,
    FlightMode,
    ParamSpec,
    Personality,
    VehicleState,
)

from .fdm import Aircraft
from .modes import FlightModes, clip
from .parameters import AXES, GAIN_FIELDS, FlightParameters

logger = logging.getLogger(__name__)

_TWO_PI = 2.0 * math.pi


class ControlRateError(ValueError):
    """A control rate that is not positive or does not divide the physics rate."""

    def __init__(self, control_hz: float, physics_hz: float, reason: str) -> None:
        self.control_hz, self.physics_hz = control_hz, physics_hz
        super().__init__(
            f"control rate {control_hz:g} Hz with physics rate {physics_hz:g} Hz: {reason}"
        )


def control_decimation(physics_hz: float, control_hz: float) -> int:
    """Physics steps per control step; ControlRateError unless control_hz divides physics_hz."""
    if not (math.isfinite(physics_hz) and physics_hz > 0.0):
        raise ControlRateError(control_hz, physics_hz, "the physics rate must be positive")
    if not (math.isfinite(control_hz) and control_hz > 0.0):
        raise ControlRateError(control_hz, physics_hz, "the control rate must be positive")
    if control_hz > physics_hz:
        raise ControlRateError(control_hz, physics_hz, "the control rate exceeds the physics rate")
    ratio = physics_hz / control_hz
    n = round(ratio)
    if abs(ratio - n) > 1e-9 * ratio:
        raise ControlRateError(
            control_hz, physics_hz, f"it does not divide the physics rate (ratio {ratio:g})"
        )
    return n


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % _TWO_PI - math.pi


class FlightStack:
    """The stand-in autopilot flying one `Aircraft` (see the module docstring).

    Args:
        aircraft: the trimmed aircraft to fly; its physics rate is the stack's physics rate.
        personality: PX4 (default) or ARDUPILOT, or their values 'px4' / 'ardupilot'.
        physics_hz: if given, must equal the aircraft's physics rate.
        control_hz: rate of the control loops; must divide the physics rate (ControlRateError).
        loss_timeout_s: setpoint loss timeout (COM_OF_LOSS_T / GUID_TIMEOUT), s.
        cruise_airspeed_mps: airspeed of HOLD; the aircraft's trim airspeed by default.
        loiter_radius_m: HOLD's orbit radius; the airframe's by default.
    """

    def __init__(
        self,
        aircraft: Aircraft,
        personality: Personality | str = Personality.PX4,
        physics_hz: float | None = None,
        control_hz: float = 60.0,
        loss_timeout_s: float = 1.0,
        cruise_airspeed_mps: float | None = None,
        loiter_radius_m: float | None = None,
    ) -> None:
        if physics_hz is not None and abs(physics_hz - aircraft.physics_hz) > 1e-9:
            raise ControlRateError(
                control_hz,
                physics_hz,
                f"the aircraft steps at {aircraft.physics_hz:g} Hz, not {physics_hz:g} Hz",
            )
        try:
            self.personality = Personality(personality)
        except ValueError:
            raise ValueError(
                f"personality {personality!r} unknown; choose from "
                f"{', '.join(p.value for p in Personality)}"
            ) from None
        self._decimation = control_decimation(aircraft.physics_hz, control_hz)
        self.aircraft = aircraft
        self.airframe = af = aircraft.airframe
        self.physics_hz = aircraft.physics_hz
        self.control_hz = aircraft.physics_hz / self._decimation
        self._dt_c = 1.0 / self.control_hz

        self._values: dict[str, float] = {
            "loss_timeout_s": float(loss_timeout_s),
            "cruise_airspeed_mps": float(
                clip(
                    aircraft.trim_airspeed_mps,
                    af.min_cruise_airspeed_mps,
                    af.max_trim_airspeed_mps,
                )
                if cruise_airspeed_mps is None
                else cruise_airspeed_mps
            ),
            "loiter_radius_m": float(
                af.hold.loiter_radius_m if loiter_radius_m is None else loiter_radius_m
            ),
        }
        for axis, g in zip(AXES, (af.roll_gains, af.pitch_gains, af.yaw_gains), strict=True):
            for f in GAIN_FIELDS:
                self._values[f"{axis}.{f}"] = float(getattr(g, f))
        self._params = FlightParameters(af, self.personality, self._values)

        self._max_rate = tuple(af.max_rate_frd_rps)
        # Surface limits apply to trim + command (JSBSim sums them): command ranges per axis, in
        # each axis's positive sense (+p, +q, +r), from the trims the aircraft was started with.
        trims = (aircraft.read("roll_trim"), aircraft.read("pitch_trim"), aircraft.read("yaw_trim"))
        self._u_lo, self._u_hi = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        for i, (lim, trim, sign) in enumerate(
            zip(af.surface_limits, trims, (1.0, -1.0, -1.0), strict=True)
        ):
            lo, hi = -lim - trim, lim - trim  # JSBSim command range
            self._u_lo[i], self._u_hi[i] = (lo, hi) if sign > 0 else (-hi, -lo)
        self._int = [0.0, 0.0, 0.0]  # rate-loop integrators, in axis-positive command units
        self._rate_sp = (0.0, 0.0, 0.0)
        self._sp_filt = [0.0, 0.0, 0.0]  # rate setpoints after the first-order prefilter
        self._bl_prev = [0.0, 0.0, 0.0]  # backlash inverse: last command and its direction
        self._bl_dir = [0.0, 0.0, 0.0]
        self._load_gains()

        self._modes = FlightModes(
            self.personality,
            self._max_rate,
            lambda: self._values["loss_timeout_s"],
            self._enter_hold,
        )
        self._status_key: tuple | None = None
        self._status = AutopilotStatus()
        self._speed_loop_on = False
        self._thr_int = aircraft.trim_throttle
        self._throttle = aircraft.trim_throttle
        # HOLD's TECS protections, the airframe's as the outer loop's (controllers.tecs)
        self._tecs = ts = tecs_settings(af)
        self._v_filter = (
            tecs.AirspeedFilter(1, ts.airspeed_omega_rps) if ts.airspeed_omega_rps > 0.0 else None
        )
        self._vel_prev: tuple[float, float, float] | None = None
        self._v_est = float("nan")  # HOLD's filtered airspeed and its rate
        self._v_dot = 0.0
        self._underspeed = tecs.UnderspeedLatch(1)
        self._descent = (
            tecs.DescentMonitor(1, ts.descent_ste_error_j_per_kg)
            if ts.descent_ste_error_j_per_kg > 0.0
            else None
        )
        self._us_on = False
        self._recovering = False
        self._v_min_mps: float | None = None  # HOLD's v_min (its underspeed protection's)
        self._e_rate = float("nan")  # HOLD's energy-rate error, low-passed
        # the angle of attack flown (JSBSim's, for reports): its maximum and the control steps
        # spent above the airframe's alpha limit
        self._alpha_max = -math.inf
        self._alpha_steps = 0
        self._alpha_above_steps = 0
        self._enter_hold()

    # ---------------------------------------------------------------------------------- time

    @property
    def t_s(self) -> float:
        """Simulated time, s (the aircraft's)."""
        return self.aircraft.t_s

    @property
    def mode(self) -> FlightMode:
        return self._modes.mode

    @property
    def alpha_report(self) -> tuple[float, float]:
        """(the largest angle of attack flown, rad; the share of control steps with alpha above
        the airframe's alpha limit), from the aircraft's own alpha; (nan, nan) before any step."""
        if not self._alpha_steps:
            return float("nan"), float("nan")
        return self._alpha_max, self._alpha_above_steps / self._alpha_steps

    @property
    def rate_setpoint_frd_rps(self) -> tuple[float, float, float]:
        """The body-rate setpoint the rate loop used at the last control step."""
        return self._rate_sp

    def step(self) -> None:
        """One physics step; the control loops run first when a control step is due."""
        ac = self.aircraft
        if ac.steps % self._decimation == 0:
            self._control()
        ac.step()

    def run_until(self, t_s: float) -> None:
        """Step until the simulated time reaches t_s (to within half a physics step)."""
        n = math.ceil(t_s * self.physics_hz - 0.5)
        while self.aircraft.steps < n:
            self.step()

    # ------------------------------------------------------------------------ Autopilot face

    def state(self) -> VehicleState:
        return self.aircraft.state()

    def status(self) -> AutopilotStatus:
        """Mode, counters and the stack's own facts (in `extra`).

        Rebuilt only when one of them changed (the endpoint asks every physics step), so the
        object may be shared between calls: treat it as read-only. `extra` holds personality,
        last_setpoint_t_s, last_failsafe_t_s, failsafe_active, rejected_by_reason,
        cruise_airspeed_mps, hold_alt_msl_m, hold_center_ned_m, hold_radius_m and crash.
        """
        ac, m = self.aircraft, self._modes
        key = (
            m.mode,
            ac.crashed,
            m.failsafes,
            m.accepted,
            m.rejected,
            m.t_last_sp,
            m.failsafe_active,
            self._h_ref,
            self._c_n,
            self._params.version,
        )
        if key == self._status_key:
            return self._status
        self._status_key = key
        self._status = AutopilotStatus(
            mode=m.mode,
            armed=True,
            crashed=ac.crashed,
            failsafes=m.failsafes,
            setpoints_accepted=m.accepted,
            setpoints_rejected=m.rejected,
            extra={
                "personality": self.personality.value,
                "last_setpoint_t_s": m.t_last_sp,
                "last_failsafe_t_s": m.last_failsafe_t_s,
                "failsafe_active": m.failsafe_active,
                "rejected_by_reason": dict(m.rejected_why),
                "cruise_airspeed_mps": self._values["cruise_airspeed_mps"],
                "hold_alt_msl_m": self._h_ref,
                "hold_center_ned_m": (self._c_n, self._c_e),
                "hold_radius_m": self._hold_radius_m(),
                "crash": str(ac.crash) if ac.crash else "",
            },
        )
        return self._status

    def request_mode(self, mode: FlightMode, t_s: float) -> bool:
        """Switch mode; False (and no change) when the switch is refused.

        An accepted request also clears `failsafe_active` (the operator has decided). A crashed
        aircraft refuses every request.
        """
        if self.aircraft.crashed:
            return False
        return self._modes.request_mode(mode, t_s)

    def request_arm(self, arm: bool, t_s: float) -> bool:
        """Always armed in flight: arming succeeds, disarming is refused."""
        return bool(arm)

    def offer_setpoint(self, target: AttitudeTarget, t_s: float) -> bool:
        """Take one decoded SET_ATTITUDE_TARGET received at t_s (this stack's clock).

        Rejected (False, counted, nothing changes): non-finite values, nothing usable for this
        personality, a zero quaternion, (ArduPilot) any setpoint outside GUIDED, or a crashed
        aircraft.
        """
        return self._modes.offer(target, t_s, self.aircraft.crashed)

    def params(self) -> list[ParamSpec]:
        """The parameters, under this personality's names, with their bounds."""
        return self._params.specs()

    def set_param(self, name: str, value: float) -> bool:
        """Set a parameter by name; False (unchanged) if unknown, non-finite or out of bounds.

        A value beyond a bound by no more than float32 rounding (a PARAM_SET carries a float32)
        is taken as the bound.
        """
        if not self._params.set(name, value):
            return False
        self._load_gains()
        logger.info("parameter %s = %g", name, self._params.get(name))
        return True

    def get_param(self, name: str) -> float:
        """A parameter's value by name; KeyError naming the known names otherwise."""
        return self._params.get(name)

    def wind_estimate_ned_mps(self) -> np.ndarray | None:
        """The wind estimate the autopilot publishes (WIND_COV / WIND): the steady wind of the
        air mass, which is what a real autopilot's estimator converges to; the gusts of the
        turbulence are not in it. None once crashed."""
        if self.aircraft.crashed:
            return None
        return self.aircraft.wind_ned_mps()

    def max_rate_frd_rps(self) -> np.ndarray:
        return np.array(self._max_rate)

    # ------------------------------------------------------------------------------ internals

    def _load_gains(self) -> None:
        """Per axis, the constants of the rate loop: (kp, ki dt, kff, i_max, prefilter alpha,
        command range lo and hi in the axis's positive sense, hysteresis width)."""
        v, dt, af = self._values, self._dt_c, self.airframe
        self._qbar_ref = af.gain_ref_qbar_pa
        self._s_min, self._s_max = af.gain_scale_min, af.gain_scale_max
        axis_consts = []
        for i, axis in enumerate(AXES):
            tau = v[f"{axis}.tau"]
            axis_consts.append(
                (
                    v[f"{axis}.kp"],
                    v[f"{axis}.ki"] * dt,
                    v[f"{axis}.kff"],
                    v[f"{axis}.i_max"],
                    1.0 if tau <= 0.0 else dt / (tau + dt),
                    self._u_lo[i],
                    self._u_hi[i],
                    af.surface_hysteresis[i],
                )
            )
        self._axis = tuple(axis_consts)

    def _enter_hold(self) -> None:
        """Anchor HOLD here: altitude now, centre one radius to the right of the course."""
        ac = self.aircraft
        st = ac.state()
        vn, ve = float(st.vel_ned_mps[0]), float(st.vel_ned_mps[1])
        chi = math.atan2(ve, vn) if math.hypot(vn, ve) > 1.0 else ac.read("yaw_rad")
        radius = self._hold_radius_m()
        self._pos_n, self._pos_e = float(st.pos_ned_m[0]), float(st.pos_ned_m[1])
        self._c_n = self._pos_n - radius * math.sin(chi)
        self._c_e = self._pos_e + radius * math.cos(chi)
        self._h_ref = st.alt_msl_m
        self._alt_int = 0.0
        self._e_rate = float("nan")
        self._climb_cmd = 0.0
        self._theta0 = ac.trim_alpha_rad

    def _hold_radius_m(self) -> float:
        """The loiter radius, raised where the cruise airspeed would need more than 85 % of
        HOLD's bank limit (V^2 / (g tan(phi)), the minimum turn radius)."""
        v = self._values["cruise_airspeed_mps"]
        r_min = v * v / (G_MPS2 * math.tan(0.85 * self.airframe.hold.bank_max_rad))
        return max(self._values["loiter_radius_m"], r_min)

    def _control(self) -> None:
        t = self.t_s
        alpha = self.aircraft.read("alpha_rad")
        self._alpha_steps += 1
        if alpha > self._alpha_max:
            self._alpha_max = alpha
        if alpha > self.airframe.alpha_limit_rad:
            self._alpha_above_steps += 1
        modes = self._modes
        kind = modes.setpoint_due(t)
        if kind == "rates":
            rates = modes.sp_rates
        elif kind == "attitude":
            rates = self._attitude_loop(*modes.sp_att)
        else:
            rates = self._attitude_loop(*self._hold_guidance())
        if kind is not None and modes.sp_thrust is not None:
            throttle = modes.sp_thrust
            self._speed_loop_on = False
        else:
            throttle = self._speed_loop()
        self._throttle = throttle
        self._rate_sp = rates
        self._rate_loop(rates, throttle)

    def _rate_loop(self, rates, throttle: float) -> None:
        ac = self.aircraft
        meas = ac.rates_frd_rps()
        qbar = ac.qbar_pa()
        s_min, s_max = self._s_min, self._s_max
        s = self._qbar_ref / qbar if qbar > 1.0 else s_max
        s = s_min if s < s_min else s_max if s > s_max else s
        it, spf, bl_prev, bl_dir = self._int, self._sp_filt, self._bl_prev, self._bl_dir
        out = [0.0, 0.0, 0.0]
        for i in (0, 1, 2):
            kp, ki_dt, kff, imax, alpha, lo, hi, hw = self._axis[i]
            sp = spf[i] = spf[i] + alpha * (rates[i] - spf[i])
            e = sp - meas[i]
            u = s * (kff * sp + kp * e) + it[i]
            di = s * ki_dt * e
            # conditional integration: never integrate further into saturation
            if not ((u >= hi and di > 0.0) or (u <= lo and di < 0.0)):
                v = it[i] + di
                it[i] = -imax if v < -imax else imax if v > imax else v
                u += di
            u = lo if u < lo else hi if u > hi else u
            if hw > 0.0:
                # backlash inverse: lead the actuator's hysteresis by half its width in the
                # direction the command last moved, so that a reversal moves the surface at once
                du = u - bl_prev[i]
                if du > 1e-4:
                    bl_dir[i] = 1.0
                elif du < -1e-4:
                    bl_dir[i] = -1.0
                bl_prev[i] = u
                u += 0.5 * hw * bl_dir[i]
                u = lo if u < lo else hi if u > hi else u
            out[i] = u
        # +aileron -> +p; +elevator -> -q; +rudder -> -r
        ac.set_controls(out[0], -out[1], -out[2], throttle)

    def _attitude_loop(self, roll_cmd_rad: float, pitch_cmd_rad: float):
        """Roll and pitch commands -> FRD body rates, with a coordinated-turn yaw rate.

        Euler-rate commands (angle error / time constant) and psi_dot = g tan(phi) / V go to body
        rates through p = phi_dot - psi_dot sin(theta), q = theta_dot cos(phi) + psi_dot sin(phi)
        cos(theta), r = -theta_dot sin(phi) + psi_dot cos(phi) cos(theta).
        """
        ac = self.aircraft
        af = self.airframe
        hd = af.hold
        phi, theta = ac.read("roll_rad"), ac.read("pitch_rad")
        v = max(ac.read("airspeed_mps"), 1.0)
        phi_c = clip(roll_cmd_rad, -af.bank_limit_rad, af.bank_limit_rad)
        theta_c = clip(pitch_cmd_rad, af.pitch_min_rad, af.pitch_max_rad)
        # Angle-of-attack protection (every mode that flies attitudes: HOLD, ArduPlane GUIDED):
        # the pitch command is capped so that alpha would come down to the airframe's limit,
        # theta_c <= theta + (alpha_limit - alpha) cos(phi) (alpha ~ (theta - gamma) / cos(phi)
        # in a bank), with the aircraft's own angle of attack (an AoA vane's reading; estimated
        # from ground velocity and the mean wind it would read a downdraft as alpha).
        theta_cap = theta + (af.alpha_limit_rad - ac.read("alpha_rad")) * math.cos(phi)
        if theta_c > theta_cap:
            theta_c = max(theta_cap, af.pitch_min_rad)
        phi_dot = (phi_c - phi) / hd.roll_tau_s
        theta_dot = (theta_c - theta) / hd.pitch_tau_s
        psi_dot = G_MPS2 * math.tan(clip(phi, -1.4, 1.4)) / v
        sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
        lp, lq, lr = self._max_rate
        return (
            clip(phi_dot - psi_dot * st, -lp, lp),
            clip(theta_dot * cf + psi_dot * sf * ct, -lq, lq),
            clip(-theta_dot * sf + psi_dot * cf * ct, -lr, lr),
        )

    def _hold_guidance(self) -> tuple[float, float]:
        """HOLD's orbit (course -> bank) and altitude (-> pitch) loops: (roll, pitch) commands."""
        ac = self.aircraft
        hd = self.airframe.hold
        dt = self._dt_c
        vn, ve, vd = ac.read("vn_mps"), ac.read("ve_mps"), ac.read("vd_mps")
        # dead-reckoned horizontal position since HOLD was anchored
        self._pos_n += vn * dt
        self._pos_e += ve * dt
        radius = self._hold_radius_m()
        dn, de = self._pos_n - self._c_n, self._pos_e - self._c_e
        rho = math.hypot(dn, de)
        bearing = math.atan2(de, dn)
        # clockwise orbit (Beard and McLain's orbit follower, lambda = +1)
        chi_d = bearing + 0.5 * math.pi + math.atan(hd.k_orbit * (rho - radius) / radius)
        vg2 = vn * vn + ve * ve
        chi = math.atan2(ve, vn)
        phi_ff = math.atan(vg2 / (G_MPS2 * radius))
        phi_c = clip(
            phi_ff + hd.k_course * _wrap_pi(chi_d - chi), -hd.bank_max_rad, hd.bank_max_rad
        )
        # altitude -> bounded climb-rate command -> flight-path angle -> pitch about the trim
        # angle of attack (PI on the flight-path error, integrator bounded)
        v = max(ac.read("airspeed_mps"), 1.0)
        e_h = self._h_ref - ac.read("alt_msl_m")
        climb_cmd = clip(hd.alt_gain_per_s * e_h, -hd.climb_max_mps, hd.climb_max_mps)
        # no sink steeper than the airframe's idle glide allows at constant airspeed
        if self._tecs.gamma_min_rad is not None:
            climb_cmd = max(climb_cmd, v * math.sin(self._tecs.gamma_min_rad))
        # Underspeed protection: from v_min + band down to v_min the climb limit falls to a
        # gentle sink (speed before height, as both TECS do below their minimum airspeed), and
        # below v_min the latch (controllers.tecs.UnderspeedLatch) holds the sink and full
        # throttle until the filtered airspeed is back above v_min + hysteresis; the band is the
        # airframe's, as the outer loop's (controllers.guidance.energy_settings)
        band = self.airframe.guidance.underspeed_band_mps
        v_min = min(
            self.airframe.min_cruise_airspeed_mps,
            self._values["cruise_airspeed_mps"] - band,
        )
        self._v_min_mps = v_min
        v_est = self._hold_airspeed()
        self._us_on = bool(
            self._underspeed.update(np.array([v_est]), v_min, self._tecs.underspeed_hysteresis_mps)[
                0
            ]
        )
        s_us = 0.0 if self._us_on else clip((v_est - v_min) / band, 0.0, 1.0)
        climb_cmd = min(climb_cmd, hd.climb_max_mps * (1.5 * s_us - 0.5))
        if self._recovering:  # uncommanded descent: speed first, no climb asked
            climb_cmd = min(climb_cmd, 0.0)
        self._climb_cmd = climb_cmd
        gamma_cmd = math.asin(clip(climb_cmd / v, -0.5, 0.5))
        gamma = math.asin(clip(-vd / v, -1.0, 1.0))
        e_g = gamma_cmd - gamma
        self._alt_int = clip(
            self._alt_int + hd.gamma_ki * e_g * dt, -hd.gamma_i_max_rad, hd.gamma_i_max_rad
        )
        theta_c = self._theta0 + gamma_cmd + hd.gamma_kp * e_g + self._alt_int
        return phi_c, theta_c

    def _hold_airspeed(self) -> float:
        """HOLD's airspeed: TECS's complementary filter of the measured airspeed and the
        along-track change of the inertial velocity (controllers.tecs.AirspeedFilter), or the
        measurement where the airframe sets no filter. Also keeps its rate (self._v_dot)."""
        ac = self.aircraft
        v_meas = ac.read("airspeed_mps")
        if self._v_filter is None:
            self._v_est, self._v_dot = v_meas, 0.0
            return v_meas
        vel = (ac.read("vn_mps"), ac.read("ve_mps"), ac.read("vd_mps"))
        dv = 0.0
        if self._vel_prev is not None:
            # the change of the ground velocity along the course (the mean wind is steady)
            speed = math.sqrt(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2)
            if speed > 1.0:
                dv = sum((a - b) * a for a, b in zip(vel, self._vel_prev, strict=True)) / speed
        self._vel_prev = vel
        self._v_est = float(
            self._v_filter.update(self._dt_c, np.array([v_meas]), np.array([dv]))[0]
        )
        self._v_dot = float(self._v_filter.airspeed_rate_mps2[0])
        return self._v_est

    def _speed_loop(self) -> float:
        """Airspeed -> throttle, PI; bumpless (starts from the throttle in use). In HOLD, with
        TECS's protections (controllers.tecs): the filtered airspeed, the energy-rate damping,
        full throttle while underspeed or recovering from an uncommanded descent, the slew
        limit."""
        hd = self.airframe.hold
        ts = self._tecs
        if not self._speed_loop_on:
            self._thr_int = self._throttle
            self._speed_loop_on = True
        hold = self._modes.mode is FlightMode.HOLD
        v = (
            self._v_est
            if hold and math.isfinite(self._v_est)
            else self.aircraft.read("airspeed_mps")
        )
        v_cmd = self._values["cruise_airspeed_mps"]
        e_v = v_cmd - v
        ff = 0.0
        if hold:
            # Throttle answers the total-energy error in speed units (e_v + g e_h / V, e_h
            # bounded), so a speed surplus from a dive below the held altitude is not met by
            # cutting power while the pitch loop climbs back (the idea of TECS, kept small).
            e_h_m = self._h_ref - self.aircraft.read("alt_msl_m")
            e_v += G_MPS2 * clip(e_h_m, -20.0, 20.0) / max(v, 1.0)
            ff = hd.speed_k_climb * self._climb_cmd
            climb_mps = -self.aircraft.read("vd_mps")
            if ts.k_ste_rate > 0.0:
                e_rate = float(
                    tecs.ste_rate_error(
                        self._climb_cmd / max(v, 1.0), climb_mps, max(v, 1.0), self._v_dot
                    )
                )
                e_rate = float(tecs.lowpass(self._e_rate, e_rate, self._dt_c, ts.ste_rate_tau_s))
                self._e_rate = e_rate
                ff += self.airframe.guidance.throttle_per_sin_gamma * ts.k_ste_rate * e_rate
        self._thr_int = clip(self._thr_int + hd.speed_ki * e_v * self._dt_c, 0.0, 1.0)
        thr = clip(self._thr_int + hd.speed_kp * e_v + ff, 0.0, 1.0)
        if hold:
            if self._descent is not None:
                err = float(
                    tecs.specific_energy_error(
                        self._h_ref, self._h_ref - e_h_m, v_cmd, v, self._v_min_mps
                    )
                )
                rate = G_MPS2 * climb_mps + v * self._v_dot
                on = self._descent.update(err, rate, self._throttle, 1.0, self._us_on)
                self._recovering = bool(on[0])
            if self._us_on or self._recovering:
                thr = 1.0
            thr = float(tecs.slew(self._throttle, thr, self._dt_c, ts.throttle_slew_per_s))
        return thr
