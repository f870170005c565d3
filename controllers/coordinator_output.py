"""What a coordinator step returns: `CoordinatorOutput`, and `SwarmStatus`, why the swarm does
or does not follow L_sigma that step."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from controllers import fixed_wing as fw


class SwarmStatus(str, enum.Enum):
    """Why the swarm does or does not follow L_sigma this step."""

    OK = "ok"
    TOO_FEW_LIVE = "too_few_live"
    DEGENERATE_DEPLOYMENT = "degenerate_deployment"
    NO_ASCENT_DIRECTION = "no_ascent_direction"


@dataclass(frozen=True, slots=True)
class CoordinatorOutput:
    """One step's result: what to send and what a logger wants. N = n_aircraft.

    Setpoint arrays (rate_frd_rps, thrust, quat_wxyz, roll/pitch commands) are finite in every row
    (quat_wxyz and roll/pitch: unless `CoordinatorConfig.attitude_form` is False, see there);
    only rows where `commanded` is True may be sent. Diagnostic per-aircraft arrays (mu, delta,
    omega, ...) are NaN where not commanded; swarm numbers are NaN when not computable (no aircraft
    in the estimate).
    """

    t_s: float
    status: SwarmStatus
    hold_course: bool  # the central estimate's (estimator "consensus": see hold_each)
    live: np.ndarray  # (N,) bool: heard (finite) within timeout_s
    in_estimate: np.ndarray  # (N,) bool: live with a finite reading
    commanded: np.ndarray  # (N,) bool: gets a setpoint
    joined: tuple[int, ...]
    left: tuple[int, ...]
    n_live: int
    n_estimate: int
    centroid_ned_m: np.ndarray  # (3,)
    lambda_min_m2: float
    l_sigma: np.ndarray  # (3,)
    l_sigma_norm: float
    m_d_ned: np.ndarray  # (3,) the swarm's m_d (NaN in hold)
    m_d_each_ned: np.ndarray  # (N, 3) the direction each aircraft flew (rate-bounded m_d)
    sigma: np.ndarray  # (N,) readings used (NaN where none)
    R_d: np.ndarray  # (N, 3, 3)
    mu_rad: np.ndarray  # (N,)
    delta_rad: np.ndarray  # (N,)
    omega_rps: np.ndarray  # (N, 3) the paper's omega in path axes
    rate_frd_rps: np.ndarray  # (N, 3)
    thrust: np.ndarray  # (N,)
    quat_wxyz: np.ndarray  # (N, 4)
    roll_cmd_rad: np.ndarray  # (N,)
    pitch_cmd_rad: np.ndarray  # (N,)
    bank_cmd_rad: np.ndarray  # (N,)
    load_factor: np.ndarray  # (N,)
    gamma_rad: np.ndarray  # (N,)
    gamma_limited: np.ndarray  # (N,) bool
    bank_limited: np.ndarray
    load_limited: np.ndarray
    rate_limited: np.ndarray
    floor_active: np.ndarray  # (N,) bool: below min_height_m, climbing back
    k_w: float
    k2: float
    D0_m: float
    lambda_min_P0_m2: float
    fixed_wing: fw.FixedWingCommand
    turn_side: float = 0.0  # the swarm's turn-round side this step: +1 right, -1 left, 0 none
    # estimator "consensus" only (None / NaN with the central one): each aircraft's own estimate
    m_d_estimate_ned: np.ndarray | None = None  # (N, 3) each aircraft's m_d_i (NaN: none usable)
    hold_each: np.ndarray | None = None  # (N,) bool: this aircraft holds its course
    m_d_spread_rad: float = float("nan")  # the largest angle between two aircraft's m_d_i
    graph_connected: bool | None = None  # the estimate's aircraft formed one component
    n_components: int = 0  # components of the communication graph among them
    # what was flown this step: the commanded aircraft following an ascent direction whose m_d
    # was the compensated form, and those whose m_d was the paper's (holding aircraft: neither)
    n_compensated: int = 0
    n_paper: int = 0
    # the separation and dispersion terms (controllers.separation): (N,) bool, the aircraft whose
    # direction each corrected this step (all False while the term is off)
    separation_active: np.ndarray | None = None
    dispersion_active: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = np.shape(self.live)[0]
        shapes = _OUTPUT_SHAPES.get(n)
        if shapes is None:
            shapes = _OUTPUT_SHAPES[n] = self._shapes(n)
        for name, shape in shapes:
            value = getattr(self, name)
            if type(value) is not np.ndarray:
                value = np.asarray(value)
                object.__setattr__(self, name, value)
            if value.shape != shape:
                raise ValueError(
                    f"CoordinatorOutput.{name} must have shape {shape}, got {value.shape}"
                )
            value.setflags(write=False)
        np.asarray(self.live).setflags(write=False)

    @staticmethod
    def _shapes(n: int) -> tuple[tuple[str, tuple[int, ...]], ...]:
        """(field, shape) of every checked array field for N = n (kept per n in _OUTPUT_SHAPES)."""
        shapes = {
            "in_estimate": (n,),
            "commanded": (n,),
            "centroid_ned_m": (3,),
            "l_sigma": (3,),
            "m_d_ned": (3,),
            "m_d_each_ned": (n, 3),
            "sigma": (n,),
            "R_d": (n, 3, 3),
            "mu_rad": (n,),
            "delta_rad": (n,),
            "omega_rps": (n, 3),
            "rate_frd_rps": (n, 3),
            "thrust": (n,),
            "quat_wxyz": (n, 4),
            "roll_cmd_rad": (n,),
            "pitch_cmd_rad": (n,),
            "bank_cmd_rad": (n,),
            "load_factor": (n,),
            "gamma_rad": (n,),
            "gamma_limited": (n,),
            "bank_limited": (n,),
            "load_limited": (n,),
            "rate_limited": (n,),
            "floor_active": (n,),
        }
        return tuple(shapes.items())


_OUTPUT_SHAPES: dict[int, tuple[tuple[str, tuple[int, ...]], ...]] = {}
"""CoordinatorOutput._shapes by N, formed once per swarm size."""


__all__ = ["CoordinatorOutput", "SwarmStatus"]
