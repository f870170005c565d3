"""The coordinator's configuration: everything `Coordinator` needs besides the reports.

`CoordinatorConfig` checks its values when built (a refused value raises ValueError) and derives
the gain k_w (Prop. 2); FIELD_MODES and ESTIMATORS name the choices it accepts (DESIGN.md
sections 6 and 9).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from controllers import attitude, source_seeking
from controllers import fixed_wing as fw
from controllers.airspeed_hold import AirspeedHoldGains
from controllers.steering import DESIRED_ROLLS
from controllers.tecs import TecsSettings
from controllers.types import DEFAULT_AIRSPEED_MPS

FIELD_MODES = ("measured", "virtual")
"""Where field readings come from."""
ESTIMATORS = ("central", "consensus")
"""Where L_sigma comes from: one estimate of the whole swarm, or each aircraft's own (consensus)."""


@dataclass(frozen=True, slots=True)
class CoordinatorConfig:
    """Everything the coordinator needs besides the reports. Units in the names.

    k_w None takes k1 of Prop. 2 from the limits' bank and the commanded airspeed. min_lambda_m2
    (1 m^2) calls a deployment degenerate when its thinnest direction spreads less than about 1 m
    (RMS); aircraft that fly in one altitude band to within a metre are effectively planar.
    attitude_form False (for a swarm that takes body rates only, e.g. PX4 OFFBOARD) skips the
    ArduPilot form of the setpoint: the output's quat_wxyz, roll_cmd_rad and pitch_cmd_rad are then
    NaN in commanded rows (never sendable: a non-finite target is refused by the codec).
    Energy control (`energy_gamma_bounds`, the thrust feed-forwards): v_min_mps (None: no
    underspeed protection) and underspeed_band_mps; alpha_limit_rad (None: no pitch cap) caps
    the pitch at the upper flight-path bound plus it; airspeed_tau_s low-passes the airspeed
    that the energy control flies (0, the default: measured in calm air, 1.5 s put the
    throttle at a stop 22 % of the time where none had it there 4 %). The pitch half of TECS,
    both 0 (off) by default; the airframe's guidance table sets them (aircraft.guidance):
    - k_energy_balance (rad per unit of (V - V_cmd) / V_cmd, within +-gamma_max) offsets the
      flight path by the speed error, the energy balance: a surplus is flown up, a deficit
      down. The offset widens the flight-path bounds by itself, since trading speed for
      height costs no thrust, and the throttle's climb feed-forward leaves it out.
    - k_height_per_s (1/s) is the height loop: each aircraft keeps a reference height h_ref
      that advances at the vertical speed m_d asks, V_cmd sin(gamma of m_d), and stays within
      height_error_max_m of it, and flies an offset k_h (h_ref - h) / V_cmd (within
      +-gamma_max) toward it. What a downdraft or the underspeed protection took is climbed
      back once air and speed allow (without it each sustained downdraft's loss stays lost,
      while an updraft's surplus is spent as speed at idle throttle: the height ratchets down).
      The advance is not clipped to gamma_max: around the source m_d points steeply up for a
      few seconds of each pass and slightly down for most of the orbit (the formation's tilt
      in L_sigma), and a clipped advance turned a mean of +0.6 to +1.9 deg into -0.3 to -0.8
      deg (c172x, 8 m/s of wind, moderate turbulence, 120-600 s), so the swarm sank under the
      source; height_error_max_m bounds what a pass adds.
    estimator "central" (default) flies every aircraft on the one m_d of the whole swarm's
    estimate; "consensus" gives each aircraft its own m_d_i from `consensus_rounds` rounds of
    average consensus with its neighbours on the Coordinator's `mesh` (controllers/consensus.py,
    DESIGN.md section 9).
    ascent "compensated" (default) takes m_d from source_seeking.compensated_direction, which
    removes from L_sigma's vertical part the deployment's tilt and the field's curvature (a swarm
    of aircraft is hundreds of metres wide and tens deep, and both outweigh the vertical slope
    there); "paper" takes m_d = L_sigma / |L_sigma| (eq. md) as the paper does (DESIGN.md
    section 6, item 7).
    m_d_rate_bound True (default) turns each aircraft's flown m_d by at most omega_m_max dt per
    step (the omega_m_max behind the gain: k_w mu_star / sqrt(2)), so that Prop. 2's premise
    ||dm_d/dt|| <= omega_m_max holds by construction (Coordinator._bound_m_d_rate).
    separation_m (m; 0, the default, turns the term off) is the separation minimum that
    controllers.separation keeps between two aircraft; dispersion_floor_m2 (m^2; 0 off) the floor
    on lambda_min(P) that its dispersion term keeps (DESIGN.md section 6, item 9).
    cohesion_radius_m (m; 0, the default, off) is how far from the centroid it estimates a
    per-aircraft node's aircraft may be before it turns back in (estimators.cohesion; DESIGN.md
    section 9).
    """

    n_aircraft: int
    airspeed_cmd_mps: float = DEFAULT_AIRSPEED_MPS
    field_mode: str = "measured"
    field: Callable[[np.ndarray], np.ndarray] | None = None
    limits: fw.FixedWingLimits = fw.FixedWingLimits()
    airspeed_gains: AirspeedHoldGains = AirspeedHoldGains()
    mu_star_rad: float = 0.4
    k_w: float | None = None
    feedforward: str = "adjoint"
    omega_dk_x_rps: float = 0.0
    desired_roll: str = "transported"
    turn: str = "coordinated"
    timeout_s: float = 2.0
    command_timeout_s: float = 1.0
    min_live: int = 4
    min_lambda_m2: float = 1.0
    rel_lambda: float = source_seeking.DEFAULT_REL_LAMBDA
    min_height_m: float | None = None
    attitude_form: bool = True
    v_min_mps: float | None = None
    underspeed_band_mps: float = 4.0
    alpha_limit_rad: float | None = None
    airspeed_tau_s: float = 0.0
    k_energy_balance: float = 0.0
    k_height_per_s: float = 0.0
    height_error_max_m: float = 60.0
    # TECS's protections (controllers.tecs.TecsSettings: the complementary airspeed filter, the
    # underspeed latch, descent recovery, the throttle slew, the idle-glide flight-path bound and
    # the energy-rate damping); all off by default, the airframe's guidance table sets them
    tecs: TecsSettings = TecsSettings()
    estimator: str = "central"
    ascent: str = "compensated"
    consensus_rounds: int = 50
    m_d_rate_bound: bool = True
    separation_m: float = 0.0
    dispersion_floor_m2: float = 0.0
    cohesion_radius_m: float = 0.0

    def __post_init__(self) -> None:
        if int(self.n_aircraft) != self.n_aircraft or self.n_aircraft < 1:
            raise ValueError(f"n_aircraft must be a positive integer, got {self.n_aircraft}")
        if not (np.isfinite(self.airspeed_cmd_mps) and self.airspeed_cmd_mps > 0.0):
            raise ValueError(
                f"airspeed_cmd_mps must be finite and > 0, got {self.airspeed_cmd_mps}"
            )
        if self.field_mode not in FIELD_MODES:
            raise ValueError(f"field_mode must be one of {FIELD_MODES}, got {self.field_mode!r}")
        if self.field_mode == "virtual" and not callable(self.field):
            raise ValueError("field_mode 'virtual' needs a field callable (controllers.fields)")
        if self.feedforward not in attitude.FEEDFORWARDS:
            raise ValueError(
                f"feedforward must be one of {attitude.FEEDFORWARDS}, got {self.feedforward!r}"
            )
        if self.desired_roll not in DESIRED_ROLLS:
            raise ValueError(
                f"desired_roll must be one of {DESIRED_ROLLS}, got {self.desired_roll!r}"
            )
        if self.ascent not in source_seeking.ASCENT_FORMS:
            raise ValueError(
                f"ascent must be one of {source_seeking.ASCENT_FORMS}, got {self.ascent!r}"
            )
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if int(self.consensus_rounds) != self.consensus_rounds or self.consensus_rounds < 1:
            raise ValueError(
                f"consensus_rounds must be an integer >= 1, got {self.consensus_rounds}"
            )
        if self.turn not in fw.TURN_MODES:
            raise ValueError(f"turn must be one of {fw.TURN_MODES}, got {self.turn!r}")
        if not (np.isfinite(self.timeout_s) and self.timeout_s > 0.0):
            raise ValueError(f"timeout_s must be finite and > 0, got {self.timeout_s}")
        if not (np.isfinite(self.command_timeout_s) and 0.0 < self.command_timeout_s):
            raise ValueError(
                f"command_timeout_s must be finite and > 0, got {self.command_timeout_s}"
            )
        if self.command_timeout_s > self.timeout_s:
            raise ValueError(
                f"command_timeout_s ({self.command_timeout_s}) must not exceed timeout_s "
                f"({self.timeout_s})"
            )
        if int(self.min_live) != self.min_live or self.min_live < 4:
            raise ValueError(
                f"min_live must be an integer >= 4 (a 3D deployment), got {self.min_live}"
            )
        if self.k_w is not None and not (np.isfinite(self.k_w) and self.k_w > 0.0):
            raise ValueError(f"k_w must be finite and > 0 (or None for k1), got {self.k_w}")
        if not np.isfinite(self.omega_dk_x_rps):
            raise ValueError(f"omega_dk_x_rps must be finite, got {self.omega_dk_x_rps}")
        if not (np.isfinite(self.min_lambda_m2) and self.min_lambda_m2 >= 0.0):
            raise ValueError(f"min_lambda_m2 must be finite and >= 0, got {self.min_lambda_m2}")
        if self.v_min_mps is not None and not (
            np.isfinite(self.v_min_mps) and 0.0 < self.v_min_mps < self.airspeed_cmd_mps
        ):
            raise ValueError(
                f"v_min_mps must be finite, > 0 and below airspeed_cmd_mps, got {self.v_min_mps}"
            )
        if not (np.isfinite(self.underspeed_band_mps) and self.underspeed_band_mps > 0.0):
            raise ValueError(
                f"underspeed_band_mps must be finite and > 0, got {self.underspeed_band_mps}"
            )
        if not (np.isfinite(self.airspeed_tau_s) and self.airspeed_tau_s >= 0.0):
            raise ValueError(f"airspeed_tau_s must be finite and >= 0, got {self.airspeed_tau_s}")
        for name in ("k_energy_balance", "k_height_per_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not (np.isfinite(self.height_error_max_m) and self.height_error_max_m > 0.0):
            raise ValueError(
                f"height_error_max_m must be finite and > 0, got {self.height_error_max_m}"
            )
        for name in ("separation_m", "dispersion_floor_m2", "cohesion_radius_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if self.min_height_m is not None and not np.isfinite(self.min_height_m):
            raise ValueError(f"min_height_m must be finite or None, got {self.min_height_m}")
        # gain_k1 validates mu_star
        attitude.gain_k1(1.0, self.mu_star_rad)

    @property
    def omega_m_max_rps(self) -> float:
        """g tan(phi_max) / V: the airframe's turn rate at its bank limit and commanded airspeed."""
        return self.limits.turn_rate_max_rps(self.airspeed_cmd_mps)

    @property
    def gain(self) -> float:
        """k_w: the configured one, or k1 = sqrt(2) omega_m_max / mu_star (Prop. 2)."""
        if self.k_w is not None:
            return float(self.k_w)
        return attitude.gain_k1(self.omega_m_max_rps, self.mu_star_rad)


__all__ = ["ESTIMATORS", "FIELD_MODES", "CoordinatorConfig"]
