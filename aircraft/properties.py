"""JSBSim's property catalogue and units: what the project reads and writes, and how it becomes SI.

- `PROPERTIES` is the one catalogue of the JSBSim property paths used, each with its JSBSim unit
  and the factor that turns it into SI; feet, knots, psf and pounds are converted here and nowhere
  else (the unit factors below).
- `TURBULENCE_LEVELS` maps a named turbulence level to MIL-F-8785C's parameters of it, which
  aircraft.turbulence's Dryden model takes.

Data only: aircraft.fdm, the one module that imports jsbsim, binds these paths to property nodes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# Unit factors: SI value = JSBSim value * factor.
M_PER_FT = 0.3048
MPS_PER_KT = 1852.0 / 3600.0
PA_PER_PSF = 47.88025898033584
N_PER_LBF = 4.4482216152605
KGM3_PER_SLUGFT3 = 515.3788183931961

TURBULENCE_LEVELS: dict[str, tuple[int, float]] = {
    "none": (0, 0.0),
    "light": (3, 15.0 * MPS_PER_KT),
    "moderate": (4, 30.0 * MPS_PER_KT),
    "severe": (6, 45.0 * MPS_PER_KT),
}
"""Turbulence level -> (MIL-F-8785C probability-of-exceedance curve, wind 20 ft above the ground
in m/s).

Curve indices as JSBSim numbers them (3 light, 4 moderate, 6 severe: exceedance probabilities
1e-2, 1e-3 and 1e-5); the 20 ft winds are MIL-F-8785C's low-altitude values (15, 30, 45 kt).
"""


@dataclass(frozen=True, slots=True)
class Prop:
    """One JSBSim property: its path, its unit in JSBSim, and the factor to SI."""

    path: str
    unit: str
    to_si: float = 1.0
    writable: bool = False


PROPERTIES: dict[str, Prop] = {
    # position
    "lat_deg": Prop("position/lat-geod-deg", "deg"),
    "lon_deg": Prop("position/long-gc-deg", "deg"),
    # JSBSim's sea level is the WGS-84 ellipsoid (no geoid), so this is the ellipsoidal height.
    "alt_msl_m": Prop("position/h-sl-ft", "ft", M_PER_FT),
    "h_agl_m": Prop("position/h-agl-ft", "ft", M_PER_FT),
    "terrain_alt_m": Prop("position/terrain-elevation-asl-ft", "ft", M_PER_FT, True),
    # velocity over the earth, NED
    "vn_mps": Prop("velocities/v-north-fps", "ft/s", M_PER_FT),
    "ve_mps": Prop("velocities/v-east-fps", "ft/s", M_PER_FT),
    "vd_mps": Prop("velocities/v-down-fps", "ft/s", M_PER_FT),
    # attitude (ZYX Euler of R_ned_frd) and body rates (FRD)
    "roll_rad": Prop("attitude/phi-rad", "rad"),
    "pitch_rad": Prop("attitude/theta-rad", "rad"),
    "yaw_rad": Prop("attitude/psi-rad", "rad"),
    "p_rps": Prop("velocities/p-rad_sec", "rad/s"),
    "q_rps": Prop("velocities/q-rad_sec", "rad/s"),
    "r_rps": Prop("velocities/r-rad_sec", "rad/s"),
    # air data
    "airspeed_mps": Prop("velocities/vt-fps", "ft/s", M_PER_FT),  # true airspeed
    "calibrated_airspeed_mps": Prop("velocities/vc-kts", "kt", MPS_PER_KT),
    "alpha_rad": Prop("aero/alpha-rad", "rad"),
    "beta_rad": Prop("aero/beta-rad", "rad"),
    "qbar_pa": Prop("aero/qbar-psf", "psf", PA_PER_PSF),
    "rho_kgm3": Prop("atmosphere/rho-slugs_ft3", "slug/ft^3", KGM3_PER_SLUGFT3),
    "load_factor": Prop("accelerations/Nz", "g"),  # +1 in level flight
    # ground reactions: any contact (gear or structure) makes this non-zero
    "gear_force_z_n": Prop("forces/fbz-gear-lbs", "lbf", N_PER_LBF),
    # controls, normalised
    "aileron_cmd": Prop("fcs/aileron-cmd-norm", "norm", 1.0, True),
    "elevator_cmd": Prop("fcs/elevator-cmd-norm", "norm", 1.0, True),
    "rudder_cmd": Prop("fcs/rudder-cmd-norm", "norm", 1.0, True),
    "throttle_cmd": Prop("fcs/throttle-cmd-norm", "norm", 1.0, True),
    "roll_trim": Prop("fcs/roll-trim-cmd-norm", "norm", 1.0, True),
    "pitch_trim": Prop("fcs/pitch-trim-cmd-norm", "norm", 1.0, True),
    "yaw_trim": Prop("fcs/yaw-trim-cmd-norm", "norm", 1.0, True),
    # atmosphere
    "wind_n_mps": Prop("atmosphere/wind-north-fps", "ft/s", M_PER_FT, True),
    "wind_e_mps": Prop("atmosphere/wind-east-fps", "ft/s", M_PER_FT, True),
    "wind_d_mps": Prop("atmosphere/wind-down-fps", "ft/s", M_PER_FT, True),
    "gust_n_mps": Prop("atmosphere/gust-north-fps", "ft/s", M_PER_FT, True),
    "gust_e_mps": Prop("atmosphere/gust-east-fps", "ft/s", M_PER_FT, True),
    "gust_d_mps": Prop("atmosphere/gust-down-fps", "ft/s", M_PER_FT, True),
    "turb_type": Prop("atmosphere/turb-type", "enum", 1.0, True),
    # initial conditions and simulation
    "ic_lat_deg": Prop("ic/lat-geod-deg", "deg", 1.0, True),
    "ic_lon_deg": Prop("ic/long-gc-deg", "deg", 1.0, True),
    "ic_alt_msl_m": Prop("ic/h-sl-ft", "ft", M_PER_FT, True),
    "ic_terrain_alt_m": Prop("ic/terrain-elevation-ft", "ft", M_PER_FT, True),
    "ic_airspeed_mps": Prop("ic/vt-fps", "ft/s", M_PER_FT, True),
    "ic_heading_rad": Prop("ic/psi-true-rad", "rad", 1.0, True),
    "ic_gamma_rad": Prop("ic/gamma-rad", "rad", 1.0, True),
    "ic_roll_rad": Prop("ic/phi-rad", "rad", 1.0, True),
    "ic_pitch_rad": Prop("ic/theta-rad", "rad", 1.0, True),
    "ic_vn_mps": Prop("ic/vn-fps", "ft/s", M_PER_FT, True),  # velocity over the earth, NED
    "ic_ve_mps": Prop("ic/ve-fps", "ft/s", M_PER_FT, True),
    "ic_vd_mps": Prop("ic/vd-fps", "ft/s", M_PER_FT, True),
    "ic_p_rps": Prop("ic/p-rad_sec", "rad/s", 1.0, True),
    "ic_q_rps": Prop("ic/q-rad_sec", "rad/s", 1.0, True),
    "ic_r_rps": Prop("ic/r-rad_sec", "rad/s", 1.0, True),
    # the initial condition's horizontal wind: its speed and the azimuth it blows toward
    "ic_wind_speed_mps": Prop("ic/vw-mag-fps", "ft/s", M_PER_FT, True),
    "ic_wind_dir_rad": Prop("ic/vw-dir-deg", "deg", math.pi / 180.0, True),
    "engine_set_running": Prop("propulsion/set-running", "flag", 1.0, True),
    "trim_completed": Prop("simulation/trim-completed", "flag"),
    "random_seed": Prop("simulation/randomseed", "int", 1.0, True),
    "atmosphere_random_seed": Prop("atmosphere/randomseed", "int", 1.0, True),
}
"""Every JSBSim property this project touches, by SI name."""
