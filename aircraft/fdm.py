"""JSBSim behind one typed face: the only module of the project that imports jsbsim.

`Aircraft` is one JSBSim instance started airborne and trimmed (JSBSim's own full trim, engine
running) at a local NED position about a geodetic origin. It steps at a fixed physics rate,
reports `VehicleState` on demand, and treats ground contact or a non-finite state as a crash:
`step()` raises `CrashError` then and on every later call. Its properties are those of the
catalogue aircraft.properties.PROPERTIES (SI in, SI out); its airframe comes from
controllers.airframes.

Speed: every property is read through a cached property node (about 0.05 us a read). `step()` does
one `run()` plus two node reads for the crash check; `VehicleState` (which converts geodetic to NED
through controllers.geodesy) is built only when `state()` is called.

JSBSim facts this leans on (measured with jsbsim 1.3.3): `do_trim(1)` raises `TrimFailureError`
and leaves the elevator trim in `fcs/pitch-trim-cmd-norm` and the aileron and rudder trims in
`fcs/aileron-cmd-norm` / `fcs/rudder-cmd-norm` (moved here to the roll and yaw trim inputs so that
the commands start at zero); `simulation/trim-completed` reads 1 after a good trim. Several
instances may live in one process; create the first before starting any thread (JSBSim issue 666).

The start in a wind: JSBSim's initial condition and its dynamics take the wind with opposite
signs. `FGFDMExec::Initialize` (run by `run_ic` and by every iteration of the trim) overwrites the
atmosphere's wind with the initial condition's, so a wind written to `atmosphere/wind-*-fps`
before the trim is gone when it runs; and the initial condition holds its airspeed vector as the
ground velocity *plus* its wind (`FGInitialCondition::GetWindNEDFpsIC` is the airspeed vector less
the ground velocity) while `FGAuxiliary` flies the ground velocity *less* the wind
(`vAeroUVW = vUVW - Tl2b * TotalWindNED`). Measured: with `ic/vw-mag-fps` at 12 m/s the
Aerosonde's trim flies 13 m/s of air for 25 commanded and fails. `Aircraft` therefore trims in
still air and then starts that same air-relative state in the wind (`_start_in_wind`).
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path

import jsbsim
import numpy as np

from controllers.airframes import REFERENCE_AIRFRAME, Airframe, load_airframe
from controllers.errors import FdmError, TrimError
from controllers.geodesy import GeodeticOrigin, geodetic_from_ned, ned_from_geodetic
from controllers.so3 import matrix_from_euler
from controllers.types import ActuatorCommand, VehicleState

from .properties import M_PER_FT, PA_PER_PSF, PROPERTIES, TURBULENCE_LEVELS
from .turbulence import DrydenGusts, gust_ned, wind_axis

logger = logging.getLogger(__name__)

PACKAGE_DIR = Path(__file__).parent
"""The aircraft package, which an airframe's catalogue key jsbsim_dir is relative to."""

LATERAL_TRIM_STEPS = 5
LATERAL_TRIM_TOL_RPS2 = 1e-6
START_AIRSPEED_TOL_MPS = 0.01
"""How far the start in a wind may put the airspeed (and each ground velocity component) from
the trimmed one, m/s: a shifted start is exact to rounding, a wrong one is metres per second off."""
_GUST_KEYS = ("gust_n_mps", "gust_e_mps", "gust_d_mps")
"""The catalogue's gust properties, NED: where the turbulence reaches JSBSim."""

DEFAULT_ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)
"""PX4 SITL's default home (Zurich), used when no origin is given."""


# --------------------------------------------------------------------------------------------
# errors (the shared ones, FdmError and the trim errors, are in controllers.errors)


class CrashError(FdmError):
    """Ground contact or a non-finite state: the simulation of this aircraft is over."""

    def __init__(self, t_s: float, reason: str, h_agl_m: float) -> None:
        self.t_s, self.reason, self.h_agl_m = t_s, reason, h_agl_m
        super().__init__(
            f"crashed at t = {t_s:.3f} s: {reason} (height above ground {h_agl_m:g} m)"
        )


def _wind_vector(wind_ned_mps) -> np.ndarray:
    """The wind as a (3,) float array; ValueError naming the value unless 3 finite numbers."""
    try:
        w = np.asarray(wind_ned_mps, dtype=float)
    except (TypeError, ValueError):
        w = None
    if w is None or w.shape != (3,) or not np.all(np.isfinite(w)):
        raise ValueError(f"wind must be 3 finite NED values in m/s, got {wind_ned_mps!r}")
    return w


# --------------------------------------------------------------------------------------------
# the JSBSim instance


class _QuietLogger(jsbsim.FGLogger):
    """A JSBSim logger that drops every message (JSBSim otherwise writes to stdout)."""

    def set_level(self, level) -> None:
        pass

    def file_location(self, filename, line) -> None:
        pass

    def message(self, message) -> None:
        pass

    def format(self, format) -> None:
        pass

    def flush(self) -> None:
        pass


_QUIET = None


def _silence_jsbsim() -> None:
    """Silence JSBSim's console: debug level 0 before the first FDM, a do-nothing logger.

    The logger is per thread in JSBSim, so this runs for every new instance.
    """
    global _QUIET
    if _QUIET is None:
        jsbsim.FGJSBBase().debug_lvl = 0
        _QUIET = _QuietLogger()
    jsbsim.set_logger(_QUIET)


class Aircraft:
    """One JSBSim aircraft, started airborne and trimmed, stepped at a fixed physics rate.

    Args:
        airframe: an `Airframe` or the name of one in the shipped catalogue.
        origin: the geodetic origin of the local NED frame.
        pos_ned_m: start position in that frame (down = -height above the origin).
        heading_rad: true heading at the start (0 north, pi/2 east).
        airspeed_mps: true airspeed to trim at; the airframe's cruise airspeed by default.
        physics_hz: physics rate; one `step()` advances 1 / physics_hz seconds.
        terrain_alt_m: terrain altitude (flat) of the same datum as origin.alt_m; the origin's
            altitude by default, so that the origin lies on the ground as PX4's home does.
        seed: the random seed (JSBSim's, and the turbulence's); fixed, so runs repeat.
        wind_ned_mps: the steady wind the aircraft starts in, NED, m/s (the velocity of the air).
            The start is trimmed in it: `airspeed_mps` is relative to the air, the heading is
            `heading_rad` (the nose; in a crosswind the track differs by the crab angle) and the
            velocity over the ground is the trimmed air-relative velocity plus the wind.

    Raises TrimAirspeedError (airspeed outside the airframe's range), TrimError (start below the
    terrain, or JSBSim's trim failed), ValueError for non-finite inputs.
    """

    def __init__(
        self,
        airframe: Airframe | str = REFERENCE_AIRFRAME,
        origin: GeodeticOrigin | None = None,
        pos_ned_m=(0.0, 0.0, -300.0),
        heading_rad: float = 0.0,
        airspeed_mps: float | None = None,
        physics_hz: float = 120.0,
        terrain_alt_m: float | None = None,
        seed: int = 0,
        wind_ned_mps=(0.0, 0.0, 0.0),
    ) -> None:
        self.airframe = load_airframe(airframe) if isinstance(airframe, str) else airframe
        self.origin = origin if origin is not None else DEFAULT_ORIGIN
        pos = np.asarray(pos_ned_m, dtype=float)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"pos_ned_m must be 3 finite values, got {pos_ned_m!r}")
        if not math.isfinite(heading_rad):
            raise ValueError(f"heading_rad must be finite, got {heading_rad}")
        if not (math.isfinite(physics_hz) and physics_hz > 0.0):
            raise ValueError(f"physics_hz must be positive, got {physics_hz}")
        wind = _wind_vector(wind_ned_mps)
        airspeed = self.airframe.cruise_airspeed_mps if airspeed_mps is None else airspeed_mps
        self.physics_hz = float(physics_hz)
        self.dt_s = 1.0 / self.physics_hz
        terrain = self.origin.alt_m if terrain_alt_m is None else float(terrain_alt_m)
        lat, lon, alt = (float(v) for v in geodetic_from_ned(pos, self.origin))
        if alt - terrain <= 1.0:
            raise TrimError(
                airspeed, alt, f"start {alt - terrain:g} m above the terrain at {terrain:g} m"
            )
        self.airframe.check_trim_airspeed(airspeed, alt)

        _silence_jsbsim()
        fdm = jsbsim.FGFDMExec(None)
        fdm.set_debug_level(0)
        if self.airframe.jsbsim_dir is not None:  # a model of our own (aircraft/models/)
            models = PACKAGE_DIR / self.airframe.jsbsim_dir
            fdm.set_aircraft_path(str(models))
            fdm.set_engine_path(str(models / "engine"))
        if not fdm.load_model(self.airframe.jsbsim_model):
            raise TrimError(airspeed, alt, f"JSBSim cannot load {self.airframe.jsbsim_model!r}")
        # A model's own <output> (c172x has one) would write a CSV file into the working
        # directory: point every output at the null device and disable them.
        i = 0
        while fdm.set_output_filename(i, os.devnull):
            i += 1
        fdm.disable_output()
        fdm.set_dt(self.dt_s)
        self._fdm = fdm
        pm = fdm.get_property_manager()
        self._nodes = {}
        for key, prop in PROPERTIES.items():
            node = pm.get_node(prop.path)
            if node is None:
                raise FdmError(f"{self.airframe.jsbsim_model}: no JSBSim property {prop.path}")
            self._nodes[key] = (node, prop.to_si)

        self.seed = int(seed)
        self._gusts: DrydenGusts | None = None
        self._wind_axis = wind_axis((0.0, 0.0))  # the gust's u axis (calm air: north)
        self.write("random_seed", float(seed))
        self.write("atmosphere_random_seed", float(seed))
        self.write("ic_lat_deg", lat)
        self.write("ic_lon_deg", lon)
        self.write("ic_alt_msl_m", alt)
        self.write("ic_terrain_alt_m", terrain)
        self.write("ic_airspeed_mps", airspeed)
        self.write("ic_heading_rad", heading_rad % (2.0 * math.pi))
        self.write("ic_gamma_rad", 0.0)
        self.write("ic_roll_rad", 0.0)
        if not fdm.run_ic():
            raise TrimError(airspeed, alt, "JSBSim refused the initial conditions")
        self.write("engine_set_running", -1.0)
        full = self.airframe.trim_mode == "full"
        try:
            fdm.do_trim(1 if full else 0)
        except (jsbsim.TrimFailureError, RuntimeError) as e:
            which = "full" if full else "longitudinal"
            raise TrimError(airspeed, alt, f"JSBSim's {which} trim failed ({e})") from None
        if self.read("trim_completed") != 1.0:
            raise TrimError(airspeed, alt, "JSBSim's trim did not complete")
        if not full:
            self._trim_lateral(airspeed, alt)
        # Move the aileron and rudder trims to the trim inputs: the commands start at zero.
        self.write("roll_trim", self.read("roll_trim") + self.read("aileron_cmd"))
        self.write("yaw_trim", self.read("yaw_trim") + self.read("rudder_cmd"))
        self.write("aileron_cmd", 0.0)
        self.write("rudder_cmd", 0.0)
        self.write("elevator_cmd", 0.0)
        if np.any(wind):
            self._start_in_wind(wind, airspeed, alt)
        self.trim_airspeed_mps = float(airspeed)
        self.trim_throttle = self.read("throttle_cmd")
        self.trim_pitch_rad = self.read("pitch_rad")
        self.trim_alpha_rad = self.read("alpha_rad")

        # hot-path nodes
        self._run = fdm.run
        self._n_hagl = self._nodes["h_agl_m"][0]
        self._n_gear = self._nodes["gear_force_z_n"][0]
        self._n_p = self._nodes["p_rps"][0]
        self._n_q = self._nodes["q_rps"][0]
        self._n_r = self._nodes["r_rps"][0]
        self._n_qbar = self._nodes["qbar_pa"][0]
        self._n_ail = self._nodes["aileron_cmd"][0]
        self._n_ele = self._nodes["elevator_cmd"][0]
        self._n_rud = self._nodes["rudder_cmd"][0]
        self._n_thr = self._nodes["throttle_cmd"][0]
        self._n_vt = self._nodes["airspeed_mps"][0]
        self._n_gust = [self._nodes[k][0] for k in _GUST_KEYS]
        self._state_reads = [
            (self._nodes[key][0].get_double_value, self._nodes[key][1])
            for key in (
                "lat_deg", "lon_deg", "alt_msl_m", "vn_mps", "ve_mps", "vd_mps",
                "roll_rad", "pitch_rad", "yaw_rad", "p_rps", "q_rps", "r_rps", "airspeed_mps",
                "alpha_rad", "beta_rad", "load_factor", "h_agl_m", "throttle_cmd",
            )
        ]  # fmt: skip
        self._steps = 0
        self._state: VehicleState | None = None
        self._state_step = -1
        self.crashed = False
        self.crash: CrashError | None = None
        self._check_crash()
        logger.debug(
            "%s trimmed at %.1f m/s, %.1f m: throttle %.3f, alpha %.2f deg",
            self.airframe.name,
            airspeed,
            alt,
            self.trim_throttle,
            math.degrees(self.trim_alpha_rad),
        )

    # ---- properties by SI name

    def read(self, key: str) -> float:
        """The SI value of the catalogued property `key` (see PROPERTIES)."""
        node, k = self._nodes[key]
        return node.get_double_value() * k

    def write(self, key: str, value: float) -> None:
        """Set the catalogued property `key` from an SI value."""
        prop = PROPERTIES[key]
        if not prop.writable:
            raise FdmError(f"property {key} ({prop.path}) is read-only here")
        node, k = self._nodes[key]
        node.set_double_value(float(value) / k)

    def _start_in_wind(self, wind: np.ndarray, airspeed: float, alt: float) -> None:
        """Restart the still-air trim in the steady wind `wind` (NED, m/s): the same attitude,
        body rates, controls and engine, the same velocity relative to the air, and the velocity
        over the ground that velocity plus the wind. A steady, uniform wind is a change of
        inertial frame for the aerodynamics (their forces and moments depend on the velocity
        relative to the air alone), so the still-air equilibrium is one in the wind too, up to
        the earth's rotation and curvature acting on a ground speed changed by the wind (of order
        2 Omega |wind|, 1e-3 m/s^2 for 12 m/s).

        Written to JSBSim's initial condition: the attitude and body rates, then the velocity
        over the ground (NED, all three components, so whatever the setters keep), then the
        horizontal wind (`ic/vw-mag-fps`, `ic/vw-dir-deg`, which keep the ground velocity).
        `run_ic` hands that wind to the atmosphere (`FGFDMExec::Initialize`) and initialises
        JSBSim's own state, its integrators' derivatives included, in it; the initial
        condition's own airspeed, off by twice the wind (above), is read by nothing after. The
        initial condition has no vertical wind to write: that one goes to the atmosphere after
        `run_ic`, and so JSBSim's state starts without it (measured in 2 m/s down, after 1 s:
        the vertical speed through the air 0.017 m/s off for the Aerosonde, 0.007 for the
        c172x; a horizontal wind left out of the initial condition puts 0.04 m/s there). Raises
        TrimError if the airspeed or the ground velocity that results is not the one meant."""
        vel_air = np.array([self.read("vn_mps"), self.read("ve_mps"), self.read("vd_mps")])
        for ic, key in (
            ("ic_roll_rad", "roll_rad"), ("ic_pitch_rad", "pitch_rad"),
            ("ic_heading_rad", "yaw_rad"), ("ic_p_rps", "p_rps"), ("ic_q_rps", "q_rps"),
            ("ic_r_rps", "r_rps"),
        ):  # fmt: skip
            self.write(ic, self.read(key))
        ground = vel_air + wind
        for ic, v in zip(("ic_vn_mps", "ic_ve_mps", "ic_vd_mps"), ground, strict=True):
            self.write(ic, v)
        speed = math.hypot(wind[0], wind[1])
        if speed > 0.0:  # JSBSim 1.3.3: toward which it blows, 0 deg north (measured)
            self.write("ic_wind_speed_mps", speed)
            self.write("ic_wind_dir_rad", math.atan2(wind[1], wind[0]))
        if not self._fdm.run_ic():
            raise TrimError(airspeed, alt, "JSBSim refused the initial conditions in the wind")
        self.set_wind_ned_mps(wind)
        self._settle()  # the air data in the wind written last
        vel = np.array([self.read("vn_mps"), self.read("ve_mps"), self.read("vd_mps")])
        va = self.read("airspeed_mps")
        if abs(va - airspeed) > START_AIRSPEED_TOL_MPS or not np.allclose(
            vel, ground, rtol=0.0, atol=START_AIRSPEED_TOL_MPS
        ):
            raise TrimError(
                airspeed,
                alt,
                f"the start in the wind {wind.tolist()} m/s flies {va:.3f} m/s of air and "
                f"{vel.round(3).tolist()} m/s over the ground, not {ground.round(3).tolist()}",
            )

    def _settle(self) -> None:
        """One JSBSim run with the integration suspended: the derived values (airspeed, alpha,
        accelerations) of the state as it is, nothing moved."""
        self._fdm.suspend_integration()
        try:
            self._fdm.run()
        finally:
            self._fdm.resume_integration()

    # ---- time

    def _trim_lateral(self, airspeed: float, alt: float) -> None:
        """Aileron and rudder commands for zero roll and yaw acceleration, after JSBSim's
        longitudinal trim: Newton steps on JSBSim's own accelerations, evaluated with the
        integration suspended (nothing moves). JSBSim's full trim adjusts one control per axis in
        turn, which diverges when the cross terms dominate (the Aerosonde's rudder rolls more than
        its ailerons do, Cl_dr / Cl_da = 1.3); this solves both together. The side force that is
        left (the rudder's, about 0.02 m/s^2 for the Aerosonde) is not trimmed away."""
        fdm = self._fdm
        pdot = fdm.get_property_manager().get_node("accelerations/pdot-rad_sec2")
        rdot = fdm.get_property_manager().get_node("accelerations/rdot-rad_sec2")

        def accel(a: float, r: float) -> np.ndarray:
            self.write("aileron_cmd", a)
            self.write("rudder_cmd", r)
            self._settle()
            return np.array([pdot.get_double_value(), rdot.get_double_value()])

        x = np.zeros(2)
        h = 0.01
        for _ in range(LATERAL_TRIM_STEPS):
            f = accel(*x)
            if np.all(np.abs(f) < LATERAL_TRIM_TOL_RPS2):
                return
            J = np.column_stack([(accel(x[0] + h, x[1]) - f) / h, (accel(x[0], x[1] + h) - f) / h])
            try:
                x = np.clip(x - np.linalg.solve(J, f), -1.0, 1.0)
            except np.linalg.LinAlgError:
                break
        f = accel(*x)
        if not np.all(np.abs(f) < LATERAL_TRIM_TOL_RPS2):
            raise TrimError(airspeed, alt, f"the lateral trim left p_dot, r_dot = {f} rad/s^2")

    @property
    def t_s(self) -> float:
        """Simulated time since the trimmed start, s (steps times dt, no accumulated error)."""
        return self._steps * self.dt_s

    @property
    def steps(self) -> int:
        """Physics steps run since the start."""
        return self._steps

    # ---- controls and stepping

    def set_controls(self, aileron: float, elevator: float, rudder: float, throttle: float) -> None:
        """Set the normalised commands (JSBSim's conventions, see ActuatorCommand), clipped."""
        self._state = None
        # min(1.0, max(lo, x)) spelled out (the same value for every x, NaN included: lo)
        a, e, r, t = aileron, elevator, rudder, throttle
        self._n_ail.set_double_value(a if -1.0 < a < 1.0 else 1.0 if a >= 1.0 else -1.0)
        self._n_ele.set_double_value(e if -1.0 < e < 1.0 else 1.0 if e >= 1.0 else -1.0)
        self._n_rud.set_double_value(r if -1.0 < r < 1.0 else 1.0 if r >= 1.0 else -1.0)
        self._n_thr.set_double_value(t if 0.0 < t < 1.0 else 1.0 if t >= 1.0 else 0.0)

    def apply(self, cmd: ActuatorCommand) -> None:
        """Set the controls from an ActuatorCommand; non-finite values are refused."""
        vals = (cmd.aileron, cmd.elevator, cmd.rudder, cmd.throttle)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"actuator command must be finite, got {cmd}")
        self.set_controls(*vals)

    def controls(self) -> ActuatorCommand:
        """The commands currently set."""
        return ActuatorCommand(
            aileron=self._n_ail.get_double_value(),
            elevator=self._n_ele.get_double_value(),
            rudder=self._n_rud.get_double_value(),
            throttle=self._n_thr.get_double_value(),
        )

    def step(self, cmd: ActuatorCommand | None = None) -> None:
        """Optionally set the controls, then run one physics step of 1 / physics_hz seconds.

        Raises CrashError on ground contact, a height above ground <= 0 or a non-finite state,
        and again on every later call.
        """
        if self.crashed:
            raise self.crash
        if cmd is not None:
            self.apply(cmd)
        if self._gusts is not None:
            self._gust()
        ok = self._run()
        self._steps += 1
        h = self._n_hagl.get_double_value()
        if not (h > 0.0) or self._n_gear.get_double_value() != 0.0 or not ok:
            self._check_crash(ran=ok)

    def _gust(self) -> None:
        """Advance the turbulence one step at the height above the ground and airspeed of the
        step's start, and hand it to JSBSim as its gust."""
        uvw = self._gusts.step(
            self.dt_s, self._n_hagl.get_double_value() * M_PER_FT,
            self._n_vt.get_double_value() * M_PER_FT,
        )  # fmt: skip
        for node, v in zip(self._n_gust, gust_ned(uvw, self._wind_axis), strict=True):
            node.set_double_value(v / M_PER_FT)

    def _check_crash(self, ran: bool = True) -> None:
        h = self.read("h_agl_m")
        if not math.isfinite(h):
            reason = "non-finite state"
        elif self.read("gear_force_z_n") != 0.0:
            reason = "ground contact"
        elif h <= 0.0:
            reason = "below the terrain"
        elif not ran:
            reason = "JSBSim stopped the run"
        else:
            return
        self.crashed = True
        self.crash = CrashError(self.t_s, reason, h)
        logger.warning("%s", self.crash)
        raise self.crash

    # ---- fast reads for a rate loop

    def rates_frd_rps(self) -> tuple[float, float, float]:
        """Body rates p, q, r (FRD), rad/s."""
        return (
            self._n_p.get_double_value(),
            self._n_q.get_double_value(),
            self._n_r.get_double_value(),
        )

    def qbar_pa(self) -> float:
        """Dynamic pressure, Pa."""
        return self._n_qbar.get_double_value() * PA_PER_PSF

    # ---- state

    def R_ned_frd(self) -> np.ndarray:
        """Attitude, from JSBSim's ZYX Euler angles."""
        return matrix_from_euler(
            self.read("roll_rad"), self.read("pitch_rad"), self.read("yaw_rad")
        )

    def state(self) -> VehicleState:
        """The full state now (geodetic and NED position, NED velocity, attitude, air data).

        Built on demand (about 10 us: 18 node reads, the one-point geodetic -> NED and Euler ->
        matrix fast paths, the dataclass) and cached until the next step, so several readers per
        step pay once.
        Raises CrashError if the state is not finite.
        """
        if self._state_step == self._steps and self._state is not None:
            return self._state
        (
            lat, lon, alt, vn, ve, vd, roll, pitch, yaw, p, q, r, airspeed,
            alpha, beta, nz, h_agl, throttle,
        ) = [get() * k for get, k in self._state_reads]  # fmt: skip
        if not math.isfinite(
            lat + lon + alt + (vn + ve + vd) + (roll + pitch + yaw) + (p + q + r) + airspeed
        ):
            if not self.crashed:
                self.crashed = True
                self.crash = CrashError(self.t_s, "non-finite state", self.read("h_agl_m"))
            raise self.crash
        # VehicleState.trusted: the four arrays are new ones made here for this state alone
        # (the one-point geodesy and Euler paths return new arrays), from reads found finite
        # above; the constructor's copies and shape checks would change nothing.
        st = VehicleState.trusted(
            t_s=self.t_s,
            pos_ned_m=ned_from_geodetic(lat, lon, alt, self.origin),
            vel_ned_mps=np.array((vn, ve, vd)),
            R_ned_frd=matrix_from_euler(roll, pitch, yaw),
            rate_frd_rps=np.array((p, q, r)),
            airspeed_mps=airspeed,
            lat_deg=lat,
            lon_deg=lon,
            alt_msl_m=alt,
            alpha_rad=alpha,
            beta_rad=beta,
            load_factor=nz,
            h_agl_m=h_agl,
            throttle=throttle,
        )
        self._state, self._state_step = st, self._steps
        return st

    # ---- atmosphere

    def set_wind_ned_mps(self, wind_ned_mps) -> None:
        """Steady wind, NED, m/s (the velocity of the air: [5, 0, 0] blows towards the north),
        from now on: the air changes at once, the velocity over the ground does not, so the
        airspeed jumps by the change (a wind front). The wind to start in is the constructor's
        `wind_ned_mps`, which trims the start in it."""
        w = _wind_vector(wind_ned_mps)
        self.write("wind_n_mps", w[0])
        self.write("wind_e_mps", w[1])
        self.write("wind_d_mps", w[2])
        self._wind_axis = wind_axis(w)  # the turbulence's u axis lies along the mean wind

    def wind_ned_mps(self) -> np.ndarray:
        """The steady wind set, NED, m/s."""
        return np.array([self.read("wind_n_mps"), self.read("wind_e_mps"), self.read("wind_d_mps")])

    def set_turbulence(self, level: str) -> None:
        """Turbulence: 'none', 'light', 'moderate' or 'severe': MIL-F-8785C's Dryden model at
        the height above the ground (aircraft.turbulence, which says why not JSBSim's own),
        seeded by the aircraft's seed, fed to JSBSim as its gust."""
        if level not in TURBULENCE_LEVELS:
            raise ValueError(
                f"turbulence level {level!r} unknown; choose from {', '.join(TURBULENCE_LEVELS)}"
            )
        index, w20 = TURBULENCE_LEVELS[level]
        self.write("turb_type", 0.0)  # JSBSim's own turbulence stays off
        self._gusts = DrydenGusts(index, w20, self.seed) if index else None
        if self._gusts is None:
            for key in _GUST_KEYS:
                self.write(key, 0.0)

    def gust_ned_mps(self) -> np.ndarray:
        """The turbulence's gust velocity at the last step, NED, m/s (zero without turbulence)."""
        return np.array([self.read(key) for key in _GUST_KEYS])
