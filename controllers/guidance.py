"""The outer loop's configuration from the airframe catalogue: one place for every limit.

The coordinator that turns the paper's omega into body-rate setpoints flies with limits (bank,
load factor, flight path, body rates, the stall envelope, the angle of attack), a throttle model
(trim throttle, climb and induced-drag feed-forwards, the airspeed PI) and underspeed protection.
Each comes from the airframe's catalogue table (`[NAME.guidance]`, controllers/airframes.toml),
here, for every user of the coordinator alike: the swarm runners (sitl.wiring) and
`python -m bridge` (bridge.session), which may narrow the bank or take the stall airspeed a
vehicle publishes.

- `conversion_limits(airframe)`: controllers.fixed_wing.FixedWingLimits.
- `stall_ref_airspeed_mps(airframe, stall)`: the stall envelope's reference airspeed,
  V_stall sqrt(n_max / stall_lift_fraction).
- `airspeed_gains(airframe, airspeed)`: controllers.airspeed_hold.AirspeedHoldGains at the
  commanded airspeed (the trim throttle interpolated from the airframe's trim table).
- `energy_settings(airframe, airspeed)`: the coordinator's underspeed protection and pitch cap.
- `tecs_settings(airframe)`: controllers.tecs.TecsSettings, TECS's protections (energy_settings
  puts them in the config).
- `coordinator_config(airframe, ...)`: a CoordinatorConfig with all of the above, and the
  separation minimum and dispersion floor (controllers.separation).
"""

from __future__ import annotations

import dataclasses
import math

from . import fixed_wing as fw
from .airframes import Airframe
from .airspeed_hold import AirspeedHoldGains
from .coordinator_config import CoordinatorConfig
from .separation import DEFAULT_DISPERSION_FLOOR_M2
from .tecs import TecsSettings, glide_gamma_min_rad

AIRFRAME_STALL = object()
"""`stall_airspeed_mps=AIRFRAME_STALL`: the stall envelope from the catalogue's stall airspeed."""


def stall_ref_airspeed_mps(airframe: Airframe, stall_airspeed_mps: float | None = None) -> float:
    """The airspeed at which the guidance may pull its n_max: V_stall sqrt(n_max / fraction),
    with V_stall the catalogue's (or the one given, e.g. what a vehicle publishes)."""
    g = airframe.guidance
    v_s = airframe.stall_airspeed_mps if stall_airspeed_mps is None else float(stall_airspeed_mps)
    if not (math.isfinite(v_s) and v_s > 0.0):
        raise ValueError(f"a stall airspeed must be finite and > 0 m/s, got {v_s:g}")
    return v_s * math.sqrt(g.load_factor_max / g.stall_lift_fraction)


def conversion_limits(
    airframe: Airframe,
    *,
    bank_max_rad: float | None = None,
    stall_airspeed_mps: float | None | object = AIRFRAME_STALL,
) -> fw.FixedWingLimits:
    """The conversion's limits for the airframe.

    bank_max_rad narrows the catalogue's bank (never widens it past the airframe's bank limit);
    stall_airspeed_mps is the stall envelope's stall airspeed: AIRFRAME_STALL (the default) the
    catalogue's, a number another one (a vehicle's published value), None no envelope. The
    conversion's own alpha limit stays off (see sitl.wiring.limits_for: the bridge has no
    angle-of-attack measurement); the pitch cap of the coordinator uses the airframe's alpha
    limit instead (energy_settings).
    """
    g = airframe.guidance
    phi = g.bank_max_rad if bank_max_rad is None else float(bank_max_rad)
    if not 0.0 < phi <= airframe.bank_limit_rad:
        raise ValueError(
            f"bank limit {math.degrees(phi):g} deg outside (0, "
            f"{math.degrees(airframe.bank_limit_rad):g}] deg, the {airframe.name} airframe's"
        )
    if stall_airspeed_mps is AIRFRAME_STALL:
        n_ref = stall_ref_airspeed_mps(airframe)
    elif stall_airspeed_mps is None:
        n_ref = None
    else:
        n_ref = stall_ref_airspeed_mps(airframe, float(stall_airspeed_mps))  # type: ignore[arg-type]
    return fw.FixedWingLimits(
        gamma_max_rad=g.flight_path_max_rad,
        phi_max_rad=phi,
        n_min=g.load_factor_min,
        n_max=g.load_factor_max,
        max_rate_frd_rps=g.max_rate_frd_rps,
        n_ref_airspeed_mps=n_ref,
        alpha_max_rad=None,
    )


def airspeed_gains(airframe: Airframe, airspeed_mps: float) -> AirspeedHoldGains:
    """The airspeed hold's gains at the commanded airspeed, from the catalogue."""
    g = airframe.guidance
    return AirspeedHoldGains(
        kp_per_mps=g.speed_kp,
        ki_per_mps_s=g.speed_ki,
        k_climb=g.throttle_per_sin_gamma,
        k_induced=g.throttle_per_n2,
        trim_thrust=g.trim_throttle_at(airspeed_mps),
        climb_reserve=g.climb_throttle_reserve,
    )


def energy_settings(airframe: Airframe, airspeed_mps: float) -> dict:
    """The coordinator's underspeed protection (v_min_mps: the airframe's slowest cruise
    airspeed, below the commanded one by at least the blend band), its pitch cap (the
    airframe's alpha limit above the flight-path bound), and the pitch half of its energy
    control (the energy balance and the height loop)."""
    g = airframe.guidance
    band = g.underspeed_band_mps
    return dict(
        v_min_mps=min(airframe.min_cruise_airspeed_mps, airspeed_mps - band),
        underspeed_band_mps=band,
        alpha_limit_rad=airframe.alpha_limit_rad,
        k_energy_balance=g.energy_balance_rad,
        k_height_per_s=g.height_gain_per_s,
        tecs=tecs_settings(airframe),
    )


def tecs_settings(airframe: Airframe) -> TecsSettings:
    """TECS's protections for the airframe (controllers.tecs.TecsSettings), from its guidance
    table; the lower flight-path bound is its idle glide raised by the glide margin, and never
    below -flight_path_max."""
    g = airframe.guidance
    gamma_min = None
    if g.idle_glide_rad is not None:
        gamma_min = max(
            glide_gamma_min_rad(g.idle_glide_rad, g.glide_margin_rad), -g.flight_path_max_rad
        )
    return TecsSettings(
        airspeed_omega_rps=g.airspeed_filter_omega_rps,
        underspeed_hysteresis_mps=g.underspeed_hysteresis_mps,
        throttle_slew_per_s=g.throttle_slew_per_s,
        gamma_min_rad=gamma_min,
        k_ste_rate=g.energy_rate_damping,
        descent_ste_error_j_per_kg=g.descent_energy_error_j_per_kg,
        ste_rate_tau_s=g.energy_rate_tau_s,
    )


def coordinator_config(
    airframe: Airframe,
    *,
    airspeed_cmd_mps: float,
    limits: fw.FixedWingLimits | None = None,
    separation_m: float | None = None,
    dispersion_floor_m2: float = DEFAULT_DISPERSION_FLOOR_M2,
    **config,
) -> CoordinatorConfig:
    """A CoordinatorConfig flying this airframe at airspeed_cmd_mps: its limits (or the ones
    given, e.g. conversion_limits with a narrower bank), throttle model and energy settings, its
    separation minimum (separation_m None: the airframe's guidance table's; 0 turns the term off)
    and the dispersion floor (m^2, 0 off; controllers.separation); the other CoordinatorConfig
    fields (n_aircraft, field, min_height_m, ...) as keywords."""
    return CoordinatorConfig(
        separation_m=airframe.guidance.separation_m if separation_m is None else separation_m,
        dispersion_floor_m2=dispersion_floor_m2,
        airspeed_cmd_mps=airspeed_cmd_mps,
        limits=conversion_limits(airframe) if limits is None else limits,
        airspeed_gains=airspeed_gains(airframe, airspeed_cmd_mps),
        **energy_settings(airframe, airspeed_cmd_mps),
        **config,
    )


def with_stall_airspeed(
    config: CoordinatorConfig, airframe: Airframe, stall_airspeed_mps: float | None
) -> CoordinatorConfig:
    """The same config with the stall envelope from another stall airspeed (None: none)."""
    n_ref = (
        None if stall_airspeed_mps is None else stall_ref_airspeed_mps(airframe, stall_airspeed_mps)
    )
    return dataclasses.replace(
        config, limits=dataclasses.replace(config.limits, n_ref_airspeed_mps=n_ref)
    )
