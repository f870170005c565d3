"""controllers/guidance.py: every limit and gain the coordinator flies comes from the catalogue.

The closed-form checks: the stall envelope's reference airspeed V_s sqrt(n_max / fraction), the
bank clipped to the airframe's limit, the throttle model at the commanded airspeed; and the test
the catalogue's promise rests on: an edited catalogue changes what the coordinator commands.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import fixed_wing as fw
from controllers import guidance, so3
from controllers.airframes import AIRFRAMES_TOML, load_airframe
from controllers.airspeed_hold import AirspeedHoldGains
from controllers.coordinator import Coordinator
from controllers.fields import GaussianField
from controllers.types import G_MPS2


def test_c172x_limits_are_the_conversions_documented_defaults():
    lim = guidance.conversion_limits(load_airframe("c172x"))
    base = fw.FixedWingLimits()
    for name in ("gamma_max_rad", "phi_max_rad", "n_min", "n_max", "max_rate_frd_rps"):
        assert getattr(lim, name) == getattr(base, name), name  # to the bit
    assert lim.n_ref_airspeed_mps == pytest.approx(22.0 * math.sqrt(1.8 / 0.7), rel=1e-15)
    # the envelope at 27 m/s, where the c172x's alpha peaked in turbulence (airframes.toml):
    # 0.7 (27 / 22)^2 = 1.054 g, a level turn of 18 deg of bank (1.21 g and 34 deg with 0.8);
    # at its 30 m/s cruise 1.30 g, all but the 40 deg bank's 1.305 g
    n_27 = lim.n_max * (27.0 / lim.n_ref_airspeed_mps) ** 2
    assert n_27 == pytest.approx(0.7 * (27.0 / 22.0) ** 2, rel=1e-12)
    assert 1.05 < n_27 < 1.06 and math.degrees(math.acos(1.0 / n_27)) < 19.0
    n_30 = lim.n_max * (30.0 / lim.n_ref_airspeed_mps) ** 2
    assert 1.30 < n_30 < 1.0 / math.cos(lim.phi_max_rad) < 1.31
    assert lim.alpha_max_rad is None
    assert guidance.airspeed_gains(load_airframe("c172x"), 30.0) == AirspeedHoldGains()


def test_aerosonde_limits_from_its_table():
    af = load_airframe("aerosonde")
    lim = guidance.conversion_limits(af)
    assert lim.phi_max_rad == pytest.approx(math.radians(45.0))
    assert (lim.n_min, lim.n_max) == (0.5, 2.0)
    assert lim.gamma_max_rad == pytest.approx(math.radians(5.0))
    assert lim.max_rate_frd_rps == pytest.approx(tuple(math.radians(d) for d in (60, 40, 40)))
    assert lim.n_ref_airspeed_mps == pytest.approx(16.0 * math.sqrt(2.0 / 0.8))


@pytest.mark.parametrize("name", ["c172x", "aerosonde"])
def test_stall_envelope_bank_and_throttle_by_closed_form(name):
    af = load_airframe(name)
    g = af.guidance
    assert guidance.stall_ref_airspeed_mps(af, 20.0) == pytest.approx(
        20.0 * math.sqrt(g.load_factor_max / g.stall_lift_fraction), rel=1e-15
    )
    assert guidance.conversion_limits(af, stall_airspeed_mps=None).n_ref_airspeed_mps is None
    narrow = guidance.conversion_limits(af, bank_max_rad=math.radians(20.0))
    assert narrow.phi_max_rad == pytest.approx(math.radians(20.0))
    with pytest.raises(ValueError, match="bank limit 60 deg outside"):
        guidance.conversion_limits(af, bank_max_rad=math.radians(60.0))
    with pytest.raises(ValueError, match="stall airspeed"):
        guidance.stall_ref_airspeed_mps(af, float("nan"))
    V = af.cruise_airspeed_mps
    gains = guidance.airspeed_gains(af, V)
    assert gains.trim_thrust == pytest.approx(g.trim_throttle_at(V))
    assert (gains.kp_per_mps, gains.k_climb) == (g.speed_kp, g.throttle_per_sin_gamma)
    e = guidance.energy_settings(af, V)
    assert e["v_min_mps"] == min(af.min_cruise_airspeed_mps, V - g.underspeed_band_mps)
    assert e["alpha_limit_rad"] == af.alpha_limit_rad
    assert (e["k_energy_balance"], e["k_height_per_s"]) == (
        g.energy_balance_rad,
        g.height_gain_per_s,
    )


def _turning_command(catalogue, name: str = "c172x") -> tuple[np.ndarray, np.ndarray]:
    """Bank and thrust that the coordinator commands for a swarm whose source is behind it."""
    af = load_airframe(name, catalogue)
    V = af.cruise_airspeed_mps
    s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=float)
    p = np.array([0.0, 0.0, -1000.0]) + 60.0 * s
    field = GaussianField((-3000.0, 400.0, -1000.0), (1500.0,) * 3)
    cfg = guidance.coordinator_config(
        af, airspeed_cmd_mps=V, n_aircraft=len(p), field_mode="virtual", field=field
    )
    c = Coordinator(cfg)
    R = so3.matrix_from_euler(0.0, math.radians(5.0), 0.0)
    for t in np.arange(0.0, 2.0, 1 / 24):  # the bank command rolls in over the first ticks
        c.report(t, np.arange(len(p)), p, np.tile([V, 0.0, 0.0], (len(p), 1)),
                 np.tile(R, (len(p), 1, 1)), V)  # fmt: skip
        out = c.step(t)
    assert np.all(out.commanded)
    return np.abs(out.bank_cmd_rad), out.thrust


def test_an_edited_catalogue_changes_what_the_coordinator_commands(tmp_path):
    text = AIRFRAMES_TOML.read_text()
    bank_at, trim_at = "bank_max_deg = 40.0", "[30.0, 0.588]"
    assert text.count(bank_at) == 1 and text.count(trim_at) == 1
    narrow = tmp_path / "narrow.toml"
    narrow.write_text(text.replace(bank_at, "bank_max_deg = 20.0"))
    more = tmp_path / "more_throttle.toml"
    more.write_text(text.replace(trim_at, "[30.0, 0.688]"))
    bank0, thrust0 = _turning_command(AIRFRAMES_TOML)
    bank1, thrust1 = _turning_command(narrow)
    bank2, thrust2 = _turning_command(more)
    # turning round, the narrowed bank limit binds at 20 deg; the shipped 40 deg one all but
    # binds: at 30 m/s the stall envelope (lift fraction 0.7) allows 1.302 g, the 40 deg bank
    # 1.305 g, so the turn banks 39.6-40 deg (its flight path and pitch add to the lift asked)
    assert np.all(bank0 <= math.radians(40.0) + 1e-9) and np.all(bank0 > math.radians(39.6))
    assert np.all(bank0 > bank1 + math.radians(19.0))
    np.testing.assert_allclose(bank1, math.radians(20.0), atol=1e-9)
    # the trim throttle enters the thrust one for one (with the same bank and load factor)
    np.testing.assert_allclose(thrust2 - thrust0, 0.1, atol=1e-9)
    assert np.all(thrust1 < thrust0)  # the shallower bank costs less induced drag


def test_the_turn_the_limits_allow_is_the_airframes():
    for name, radius in (("c172x", 109.4), ("aerosonde", 63.7)):
        af = load_airframe(name)
        V = af.cruise_airspeed_mps
        lim = guidance.conversion_limits(af)
        assert V / lim.turn_rate_max_rps(V) == pytest.approx(radius, abs=0.1)
        assert af.loiter_radius_min_m(V) == pytest.approx(
            V**2 / (G_MPS2 * math.tan(lim.phi_max_rad))
        )


def test_the_separation_minimum_comes_from_the_catalogue(tmp_path):
    from controllers.airframes import AirframeDataError
    from controllers.separation import DEFAULT_DISPERSION_FLOOR_M2

    for name in ("c172x", "aerosonde"):
        af = load_airframe(name)
        assert af.guidance.separation_m == 30.0
        cfg = guidance.coordinator_config(af, airspeed_cmd_mps=af.cruise_airspeed_mps, n_aircraft=4)
        assert cfg.separation_m == 30.0 and cfg.dispersion_floor_m2 == DEFAULT_DISPERSION_FLOOR_M2
        off = guidance.coordinator_config(
            af, airspeed_cmd_mps=af.cruise_airspeed_mps, n_aircraft=4, separation_m=0.0,
            dispersion_floor_m2=0.0,
        )  # fmt: skip
        assert off.separation_m == 0.0 and off.dispersion_floor_m2 == 0.0
    text = AIRFRAMES_TOML.read_text()
    assert text.count("separation_m = 30.0") == 2
    wider = tmp_path / "wider.toml"
    wider.write_text(text.replace("separation_m = 30.0", "separation_m = 55.0", 1))
    assert load_airframe("c172x", wider).guidance.separation_m == 55.0
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("separation_m = 30.0", "separation_m = -5.0", 1))
    with pytest.raises(AirframeDataError, match="separation_m must be finite and >= 0"):
        load_airframe("c172x", bad)
    with pytest.raises(ValueError, match="separation_m must be finite and >= 0, got -1"):
        guidance.coordinator_config(
            load_airframe("c172x"), airspeed_cmd_mps=30.0, n_aircraft=4, separation_m=-1.0
        )
