"""The airframe catalogue: each airframe's flight envelope, limits and gains, as data.

Data and arithmetic only (no JSBSim, no MAVLink), in controllers/ so that both ends read it: the
aircraft room's JSBSim wrapper and `python -m bridge` alike. `DEFAULT_AIRFRAME` is the swarm's
airframe when none is named; `REFERENCE_AIRFRAME` is the one a single-aircraft tool (the vehicle
process, `python -m bridge`, `load_airframe()`, `aircraft.fdm.Aircraft`) takes when none is named.

`Airframe` is an airframe's data (limits and gains), loaded from `controllers/airframes.toml` by
`load_airframe(name)`; another airframe is another table in that file. A catalogue file is parsed
once per process (keyed by its resolved path) and each airframe is built once from it, so every
`load_airframe(name, path)` of the same file and name returns the same frozen `Airframe`. A file
edited after its first read is read again only under another path.

Raises `UnknownAirframeError` (a name the catalogue does not hold) and `AirframeDataError` (a
missing key or a bad value); an airframe refuses an airspeed outside its trim range with
controllers.errors' `TrimAirspeedError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

import numpy as np

from controllers.types import G_MPS2

from .errors import FdmError, TrimAirspeedError

AIRFRAMES_TOML = Path(__file__).parent / "airframes.toml"

DEFAULT_AIRFRAME = "aerosonde"
"""The swarm's airframe when a scenario names none (sitl.scenario)."""
REFERENCE_AIRFRAME = "c172x"
"""A single-aircraft tool's airframe when none is named: the vehicle process, `python -m bridge`
(its limits next to an unknown real aircraft), `load_airframe()` and `aircraft.fdm.Aircraft`."""
"""The airframe catalogue shipped with the package."""
TRIM_MODES = ("full", "longitudinal")


def _trim_mode(name: str, mode: str) -> str:
    if mode not in TRIM_MODES:
        raise AirframeDataError(
            f"airframe {name!r}: trim_mode must be one of {', '.join(TRIM_MODES)}, got {mode!r}"
        )
    return mode


# --------------------------------------------------------------------------------------------
# errors


class UnknownAirframeError(FdmError, KeyError):
    """An airframe name that the catalogue does not hold."""

    def __init__(self, name: str, known: list[str], path: Path) -> None:
        self.name, self.known, self.path = name, known, path
        super().__init__(name)

    def __str__(self) -> str:
        return f"unknown airframe {self.name!r} in {self.path}; known: {', '.join(self.known)}"


class AirframeDataError(FdmError, ValueError):
    """An airframe table that is missing a key or holds a bad value."""


# --------------------------------------------------------------------------------------------
# airframes


@dataclass(frozen=True, slots=True)
class AxisGains:
    """Rate-loop PI with feed-forward for one axis, at the reference dynamic pressure.

    Command u = s (kff sp + kp e) + I with I integrating s ki e and |I| <= i_max, where s is the
    dynamic-pressure gain scale, sp the setpoint after a first-order prefilter of time constant
    tau (s; 0 = none) and e = sp - measured. Units: normalised surface command per rad/s (ki per
    rad).
    """

    kp: float
    ki: float
    kff: float = 0.0
    i_max: float = 0.5
    tau: float = 0.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kff", "i_max", "tau"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise AirframeDataError(f"rate gain {name} must be finite and >= 0, got {v}")


@dataclass(frozen=True, slots=True)
class HoldGains:
    """Gains of HOLD's own loops: orbit guidance, altitude, airspeed and attitude."""

    loiter_radius_m: float
    bank_max_rad: float
    k_orbit: float
    k_course: float
    alt_gain_per_s: float
    climb_max_mps: float
    gamma_kp: float
    gamma_ki: float
    gamma_i_max_rad: float
    speed_kp: float
    speed_ki: float
    speed_k_climb: float
    roll_tau_s: float
    pitch_tau_s: float


@dataclass(frozen=True, slots=True)
class GuidanceData:
    """What the outer loop (the coordinator, in the bridge and in every runner) flies the airframe
    with: its limits (controllers.fixed_wing.FixedWingLimits) and its throttle model
    (controllers.airspeed_hold.AirspeedHoldGains). controllers.guidance turns these into both.

    The bank, load factor and body rates are tighter than the flight stack's own limits (the
    airframe's `bank_limit_rad`, `load_factor_*`, `max_rate_frd_rps`): the stack's are what it
    accepts, these what the guidance asks. The stall envelope's reference airspeed is
    V_stall sqrt(n_max / stall_lift_fraction): n_max is pulled only where it takes that fraction
    of the lift at CLmax. `trim_throttle` is a table of (airspeed m/s, level-flight throttle)
    measured with JSBSim's trim at the scenario's start height, interpolated linearly (flat
    beyond its ends).
    """

    bank_max_rad: float
    load_factor_min: float
    load_factor_max: float
    max_rate_frd_rps: tuple[float, float, float]
    flight_path_max_rad: float
    stall_lift_fraction: float
    underspeed_band_mps: float
    speed_kp: float
    speed_ki: float
    throttle_per_sin_gamma: float
    throttle_per_n2: float
    trim_throttle: tuple[tuple[float, float], ...]
    # TECS's pitch half: the energy balance (flight-path offset per unit of fractional speed
    # error, rad) and the height loop toward the commanded climb's reference (1/s); 0 turns off
    energy_balance_rad: float = 0.0
    height_gain_per_s: float = 0.0
    # throttle kept back from the climb bound for the speed loop (AirspeedHoldGains.climb_reserve)
    climb_throttle_reserve: float = 0.0
    # TECS's protections (controllers.tecs.TecsSettings; each 0 or None is off): the
    # complementary airspeed filter's crossover (rad/s), the underspeed latch's hysteresis (m/s),
    # the throttle slew limit (1/s), the idle glide and the margin above it that make the lower
    # flight-path bound (rad), the energy-rate damping (a fraction of throttle_per_sin_gamma),
    # the time constant of the low-pass on its error (s) and the total-energy shortfall that
    # starts descent recovery (J/kg)
    airspeed_filter_omega_rps: float = 0.0
    underspeed_hysteresis_mps: float = 2.0
    throttle_slew_per_s: float = 0.0
    idle_glide_rad: float | None = None
    glide_margin_rad: float = 0.0
    energy_rate_damping: float = 0.0
    energy_rate_tau_s: float = 0.0
    descent_energy_error_j_per_kg: float = 0.0
    # the separation minimum the guidance keeps between two aircraft (m; 0: no separation term;
    # controllers.separation)
    separation_m: float = 0.0

    def trim_throttle_at(self, airspeed_mps: float) -> float:
        """Level-flight throttle at this airspeed, from the table (flat beyond its ends)."""
        vs, ts = zip(*self.trim_throttle, strict=True)
        return float(np.interp(airspeed_mps, vs, ts))


@dataclass(frozen=True, slots=True)
class Airframe:
    """One airframe of the catalogue: the JSBSim model, its flight envelope, limits and gains."""

    name: str
    jsbsim_model: str
    description: str
    # where the JSBSim model lives: None for JSBSim's own aircraft, else a folder (catalogue key
    # jsbsim_dir, relative to the aircraft package, where aircraft.fdm resolves it) holding
    # <model>/<model>.xml and engine/ (the engine and thruster files it names)
    jsbsim_dir: Path | None
    # "full": JSBSim's full trim; "longitudinal": JSBSim's longitudinal trim, then aileron and
    # rudder solved for zero roll and yaw acceleration (aircraft.fdm)
    trim_mode: str
    cruise_airspeed_mps: float
    min_trim_airspeed_mps: float
    max_trim_airspeed_mps: float
    min_cruise_airspeed_mps: float
    max_rate_frd_rps: tuple[float, float, float]
    bank_limit_rad: float
    pitch_min_rad: float
    pitch_max_rad: float
    load_factor_min: float
    load_factor_max: float
    flight_path_limit_rad: float
    surface_limits: tuple[float, float, float]
    surface_hysteresis: tuple[float, float, float]
    gain_ref_qbar_pa: float
    gain_scale_min: float
    gain_scale_max: float
    roll_gains: AxisGains
    pitch_gains: AxisGains
    yaw_gains: AxisGains
    hold: HoldGains
    guidance: GuidanceData
    stall_airspeed_mps: float  # 1 g stall at the start height
    alpha_stall_rad: float
    alpha_limit_rad: float

    def __post_init__(self) -> None:
        if not 0.0 < self.min_trim_airspeed_mps < self.max_trim_airspeed_mps:
            raise AirframeDataError(
                f"airframe {self.name!r}: trim airspeed range "
                f"[{self.min_trim_airspeed_mps}, {self.max_trim_airspeed_mps}] m/s is empty"
            )
        if (
            not self.min_trim_airspeed_mps
            <= self.min_cruise_airspeed_mps
            <= self.max_trim_airspeed_mps
        ):
            raise AirframeDataError(
                f"airframe {self.name!r}: minimum cruise airspeed {self.min_cruise_airspeed_mps} "
                f"m/s outside its trim range"
            )
        if (
            not self.min_cruise_airspeed_mps
            <= self.cruise_airspeed_mps
            <= self.max_trim_airspeed_mps
        ):
            raise AirframeDataError(
                f"airframe {self.name!r}: cruise airspeed {self.cruise_airspeed_mps} m/s outside "
                f"its trim range [{self.min_trim_airspeed_mps}, {self.max_trim_airspeed_mps}]"
            )
        if not 0.0 < self.alpha_limit_rad < self.alpha_stall_rad < math.pi / 2:
            raise AirframeDataError(
                f"airframe {self.name!r}: need 0 < alpha_limit < alpha_stall < 90 deg, got "
                f"{math.degrees(self.alpha_limit_rad):g} and {math.degrees(self.alpha_stall_rad):g}"
            )
        if len(self.max_rate_frd_rps) != 3 or min(self.max_rate_frd_rps) <= 0.0:
            raise AirframeDataError(
                f"airframe {self.name!r}: max body rates must be 3 positive values, "
                f"got {self.max_rate_frd_rps}"
            )
        if len(self.surface_limits) != 3 or not all(0.0 < s <= 1.0 for s in self.surface_limits):
            raise AirframeDataError(
                f"airframe {self.name!r}: surface limits must be 3 values in (0, 1], "
                f"got {self.surface_limits}"
            )
        if len(self.surface_hysteresis) != 3 or not all(
            0.0 <= h < 0.5 for h in self.surface_hysteresis
        ):
            raise AirframeDataError(
                f"airframe {self.name!r}: surface hysteresis must be 3 values in [0, 0.5), "
                f"got {self.surface_hysteresis}"
            )
        if not (self.gain_ref_qbar_pa > 0.0 and 0.0 < self.gain_scale_min <= self.gain_scale_max):
            raise AirframeDataError(f"airframe {self.name!r}: bad gain schedule data")
        if not (
            math.isfinite(self.stall_airspeed_mps)
            and 0.0 < self.stall_airspeed_mps <= self.min_trim_airspeed_mps
        ):
            raise AirframeDataError(
                f"airframe {self.name!r}: stall airspeed must be > 0 and at most the slowest trim "
                f"airspeed {self.min_trim_airspeed_mps:g} m/s, got {self.stall_airspeed_mps:g}"
            )
        _check_guidance(self.name, self.guidance, self)

    def loiter_radius_min_m(self, airspeed_mps: float) -> float:
        """The tightest level turn the guidance flies at this airspeed: V^2 / (g tan(bank_max))."""
        return airspeed_mps**2 / (G_MPS2 * math.tan(self.guidance.bank_max_rad))

    def check_trim_airspeed(self, airspeed_mps: float, alt_msl_m: float = float("nan")) -> None:
        """Raise TrimAirspeedError unless the airframe can be trimmed at this airspeed."""
        lo, hi = self.min_trim_airspeed_mps, self.max_trim_airspeed_mps
        if not (math.isfinite(airspeed_mps) and lo <= airspeed_mps <= hi):
            raise TrimAirspeedError(
                airspeed_mps,
                alt_msl_m,
                f"airframe {self.name!r} trims only from {lo:g} to {hi:g} m/s",
            )


def _check_guidance(name: str, g: GuidanceData, af: Airframe) -> None:
    def bad(what: str) -> AirframeDataError:
        return AirframeDataError(f"airframe {name!r}: guidance.{what}")

    if not 0.0 < g.bank_max_rad <= af.bank_limit_rad:
        raise bad(
            f"bank_max_deg must be in (0, bank_limit_deg = {math.degrees(af.bank_limit_rad):g}], "
            f"got {math.degrees(g.bank_max_rad):g}"
        )
    if not (
        max(0.0, af.load_factor_min) <= g.load_factor_min < 1.0
        and g.load_factor_max <= af.load_factor_max
        and g.load_factor_max * math.cos(g.bank_max_rad) > 1.0
    ):
        raise bad(
            f"load_factor [{g.load_factor_min:g}, {g.load_factor_max:g}] must lie within the "
            f"airframe's [{af.load_factor_min:g}, {af.load_factor_max:g}], below 1 at its low end, "
            f"and hold a level turn at bank_max_deg (n_max > {1 / math.cos(g.bank_max_rad):.3f})"
        )
    if len(g.max_rate_frd_rps) != 3 or not all(
        0.0 < r <= m for r, m in zip(g.max_rate_frd_rps, af.max_rate_frd_rps, strict=True)
    ):
        raise bad(
            "max_rate_frd_dps must be 3 positive rates within the airframe's max_rate_frd_dps, "
            f"got {[round(math.degrees(r), 3) for r in g.max_rate_frd_rps]}"
        )
    if not 0.0 < g.flight_path_max_rad <= af.flight_path_limit_rad:
        raise bad(
            "flight_path_max_deg must be in (0, flight_path_limit_deg = "
            f"{math.degrees(af.flight_path_limit_rad):g}], got "
            f"{math.degrees(g.flight_path_max_rad):g}"
        )
    if not 0.0 < g.stall_lift_fraction <= 1.0:
        raise bad(f"stall_lift_fraction must be in (0, 1], got {g.stall_lift_fraction:g}")
    if not (math.isfinite(g.underspeed_band_mps) and g.underspeed_band_mps > 0.0):
        raise bad(f"underspeed_band_mps must be > 0, got {g.underspeed_band_mps:g}")
    for key in (
        "speed_kp",
        "speed_ki",
        "throttle_per_sin_gamma",
        "throttle_per_n2",
        "energy_balance_rad",
        "height_gain_per_s",
        "climb_throttle_reserve",
        "airspeed_filter_omega_rps",
        "underspeed_hysteresis_mps",
        "throttle_slew_per_s",
        "energy_rate_damping",
        "energy_rate_tau_s",
        "descent_energy_error_j_per_kg",
        "separation_m",
    ):
        v = getattr(g, key)
        if not (math.isfinite(v) and v >= 0.0):
            raise bad(f"{key} must be finite and >= 0, got {v:g}")
    if g.idle_glide_rad is not None and not (
        -g.flight_path_max_rad * 3.0 < g.idle_glide_rad < 0.0
        and 0.0 <= g.glide_margin_rad < -g.idle_glide_rad
    ):
        raise bad(
            f"idle_glide_deg must be < 0 (within 3 x flight_path_max_deg) and glide_margin_deg in "
            f"[0, -idle_glide_deg), got {math.degrees(g.idle_glide_rad):g} and "
            f"{math.degrees(g.glide_margin_rad):g}"
        )
    table = g.trim_throttle
    if not table or any(len(row) != 2 for row in table):
        raise bad("trim_throttle needs rows [airspeed m/s, throttle]")
    vs = [v for v, _ in table]
    if any(b <= a for a, b in zip(vs, vs[1:], strict=False)) or not all(
        0.0 <= t <= 1.0 for _, t in table
    ):
        raise bad(
            "trim_throttle needs airspeeds in increasing order and throttles in [0, 1], got "
            f"{[list(r) for r in table]}"
        )


_CATALOGUES: dict[Path, dict] = {}
"""Parsed catalogue files by resolved path: each file is parsed once per process."""

_AIRFRAMES: dict[tuple[Path, str], Airframe] = {}
"""Airframes built, by (resolved catalogue path, name): each is built once per process."""


def _read_catalogue(path: Path) -> dict:
    """The parsed catalogue at `path`, parsed on its first read only (never mutated)."""
    key = path.resolve()
    catalogue = _CATALOGUES.get(key)
    if catalogue is None:
        catalogue = _CATALOGUES[key] = _parse_catalogue(path)
    return catalogue


def _parse_catalogue(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as e:
        raise AirframeDataError(f"cannot read the airframe catalogue {path}: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise AirframeDataError(f"airframe catalogue {path} is not valid TOML: {e}") from None


def airframe_names(path: Path | str = AIRFRAMES_TOML) -> list[str]:
    """The names of the airframes in a catalogue file."""
    return sorted(_read_catalogue(Path(path)))


def load_airframe(name: str = REFERENCE_AIRFRAME, path: Path | str = AIRFRAMES_TOML) -> Airframe:
    """The airframe `name` of the catalogue at `path` (the shipped one by default).

    Built once per process for each resolved path and name: later calls return the same frozen
    Airframe without reading the file. Raises UnknownAirframeError (listing the known names) or
    AirframeDataError, on every call that asks for it (errors are not remembered; a file that
    could not be parsed is read again).
    """
    path = Path(path)
    key = (path.resolve(), name)
    airframe = _AIRFRAMES.get(key)
    if airframe is None:
        airframe = _AIRFRAMES[key] = _build_airframe(name, path)
    return airframe


def _build_airframe(name: str, path: Path) -> Airframe:
    catalogue = _read_catalogue(path)
    if name not in catalogue:
        raise UnknownAirframeError(name, sorted(catalogue), path)
    t = catalogue[name]
    try:
        rl, hd, gd = t["rate_loop"], t["hold"], t["guidance"]

        def axis(key: str) -> AxisGains:
            v = [float(x) for x in rl[key]]
            if len(v) != 5:
                raise AirframeDataError(
                    f"airframe {name!r}: rate_loop.{key} needs [kp, ki, kff, i_max, tau], got {v}"
                )
            return AxisGains(*v)

        def pair(key: str) -> tuple[float, float]:
            v = [float(x) for x in t[key]]
            if len(v) != 2:
                raise AirframeDataError(f"airframe {name!r}: {key} needs 2 values, got {v}")
            return v[0], v[1]

        rad = math.radians
        pitch_lo, pitch_hi = pair("pitch_limit_deg")
        if len(gd["load_factor"]) != 2:
            raise AirframeDataError(
                f"airframe {name!r}: guidance.load_factor needs [min, max], got {gd['load_factor']}"
            )
        n_lo, n_hi = pair("load_factor_limits")
        return Airframe(
            name=name,
            jsbsim_model=str(t["jsbsim_model"]),
            description=str(t.get("description", "")),
            jsbsim_dir=Path(str(t["jsbsim_dir"])) if "jsbsim_dir" in t else None,
            trim_mode=_trim_mode(name, str(t.get("trim_mode", "full"))),
            cruise_airspeed_mps=float(t["cruise_airspeed_mps"]),
            min_trim_airspeed_mps=float(t["min_trim_airspeed_mps"]),
            max_trim_airspeed_mps=float(t["max_trim_airspeed_mps"]),
            min_cruise_airspeed_mps=float(t["min_cruise_airspeed_mps"]),
            max_rate_frd_rps=tuple(rad(float(x)) for x in t["max_rate_frd_dps"]),
            bank_limit_rad=rad(float(t["bank_limit_deg"])),
            pitch_min_rad=rad(pitch_lo),
            pitch_max_rad=rad(pitch_hi),
            load_factor_min=n_lo,
            load_factor_max=n_hi,
            flight_path_limit_rad=rad(float(t["flight_path_limit_deg"])),
            surface_limits=tuple(float(x) for x in t["surface_limits"]),
            surface_hysteresis=tuple(float(x) for x in t.get("surface_hysteresis", (0, 0, 0))),
            gain_ref_qbar_pa=float(rl["gain_ref_qbar_pa"]),
            gain_scale_min=float(rl["gain_scale_min"]),
            gain_scale_max=float(rl["gain_scale_max"]),
            roll_gains=axis("roll"),
            pitch_gains=axis("pitch"),
            yaw_gains=axis("yaw"),
            hold=HoldGains(
                loiter_radius_m=float(hd["loiter_radius_m"]),
                bank_max_rad=rad(float(hd["bank_max_deg"])),
                k_orbit=float(hd["k_orbit"]),
                k_course=float(hd["k_course"]),
                alt_gain_per_s=float(hd["alt_gain_per_s"]),
                climb_max_mps=float(hd["climb_max_mps"]),
                gamma_kp=float(hd["gamma_kp"]),
                gamma_ki=float(hd["gamma_ki"]),
                gamma_i_max_rad=rad(float(hd["gamma_i_max_deg"])),
                speed_kp=float(hd["speed_kp"]),
                speed_ki=float(hd["speed_ki"]),
                speed_k_climb=float(hd["speed_k_climb"]),
                roll_tau_s=float(hd["roll_tau_s"]),
                pitch_tau_s=float(hd["pitch_tau_s"]),
            ),
            guidance=GuidanceData(
                bank_max_rad=rad(float(gd["bank_max_deg"])),
                load_factor_min=float(gd["load_factor"][0]),
                load_factor_max=float(gd["load_factor"][1]),
                max_rate_frd_rps=tuple(rad(float(x)) for x in gd["max_rate_frd_dps"]),
                flight_path_max_rad=rad(float(gd["flight_path_max_deg"])),
                stall_lift_fraction=float(gd["stall_lift_fraction"]),
                underspeed_band_mps=float(gd["underspeed_band_mps"]),
                speed_kp=float(gd["speed_kp"]),
                speed_ki=float(gd["speed_ki"]),
                throttle_per_sin_gamma=float(gd["throttle_per_sin_gamma"]),
                throttle_per_n2=float(gd["throttle_per_n2"]),
                trim_throttle=tuple(tuple(float(x) for x in row) for row in gd["trim_throttle"]),
                energy_balance_rad=float(gd["energy_balance_rad"]),
                height_gain_per_s=float(gd["height_gain_per_s"]),
                climb_throttle_reserve=float(gd["climb_throttle_reserve"]),
                airspeed_filter_omega_rps=float(gd.get("airspeed_filter_omega_rps", 0.0)),
                underspeed_hysteresis_mps=float(gd.get("underspeed_hysteresis_mps", 2.0)),
                throttle_slew_per_s=float(gd.get("throttle_slew_per_s", 0.0)),
                idle_glide_rad=rad(float(gd["idle_glide_deg"])) if "idle_glide_deg" in gd else None,
                glide_margin_rad=rad(float(gd.get("glide_margin_deg", 0.0))),
                energy_rate_damping=float(gd.get("energy_rate_damping", 0.0)),
                energy_rate_tau_s=float(gd.get("energy_rate_tau_s", 0.0)),
                descent_energy_error_j_per_kg=float(gd.get("descent_energy_error_j_per_kg", 0.0)),
                separation_m=float(gd.get("separation_m", 0.0)),
            ),
            stall_airspeed_mps=float(t["stall_airspeed_mps"]),
            alpha_stall_rad=rad(float(t["alpha_stall_deg"])),
            alpha_limit_rad=rad(float(t["alpha_limit_deg"])),
        )
    except KeyError as e:
        raise AirframeDataError(f"airframe {name!r} in {path} lacks the key {e}") from None
    except (TypeError, ValueError) as e:
        if isinstance(e, AirframeDataError):
            raise
        raise AirframeDataError(f"airframe {name!r} in {path}: {e}") from None
