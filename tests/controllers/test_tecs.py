"""controllers/tecs.py: each of TECS's protections against its closed form or a step, and the
coordinator's thrust and bounds with them on."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import fixed_wing as fw
from controllers import guidance, so3, tecs
from controllers.airframes import load_airframe
from controllers.airspeed_hold import AirspeedHold, AirspeedHoldGains
from controllers.coordinator import Coordinator
from controllers.coordinator_config import CoordinatorConfig
from controllers.steering import energy_gamma_bounds

G = tecs.G_MPS2


# --- the complementary airspeed filter ----------------------------------------------------------


def run_filter(omega, dt, t_end, measured, inertial_dv):
    f = tecs.AirspeedFilter(1, omega)
    f.update(dt, np.array([measured(0.0)]), np.array([0.0]))
    out = []
    for k in range(1, int(round(t_end / dt)) + 1):
        t = k * dt
        out.append(f.update(dt, np.array([measured(t)]), np.array([inertial_dv(t)]))[0])
    return np.array(out), f


def test_filter_step_in_the_measurement_is_critically_damped():
    """A 1 m/s step of the pitot alone reaches the estimate as 1 - (1 - w t) e^(-w t)."""
    w, dt = 2.0, 1e-3
    est, _ = run_filter(w, dt, 3.0, lambda t: 20.0 + (t > 0.0), lambda t: 0.0)
    for t in (0.25, 0.5, 1.0, 2.0, 3.0):
        want = 20.0 + 1.0 - (1.0 - w * t) * math.exp(-w * t)
        assert est[int(round(t / dt)) - 1] == pytest.approx(want, abs=3e-3)


def test_filter_follows_the_inertial_speed_without_lag_and_rejects_a_gust():
    """True airspeed ramping at 0.5 m/s^2 (seen by both sensors) is followed exactly; a 3 m/s,
    0.5 s gust that only the pitot sees moves the estimate by far less than 3 m/s."""
    w, dt = 2.0, 0.01
    est, _ = run_filter(w, dt, 4.0, lambda t: 20.0 + 0.5 * t, lambda t: 0.5 * dt)
    t = dt * np.arange(1, len(est) + 1)
    np.testing.assert_allclose(est, 20.0 + 0.5 * t, atol=1e-9)
    # at the tables' crossover, 0.5 rad/s, a 0.5 s gust passes as 1 - (1 - w t) e^(-w t) of it
    w = 0.5
    gust = lambda t: 20.0 + 3.0 * (1.0 <= t < 1.5)  # noqa: E731
    est, _ = run_filter(w, dt, 4.0, gust, lambda t: 0.0)
    want = 3.0 * (1.0 - (1.0 - 0.5 * w) * math.exp(-0.5 * w))
    assert est.max() - 20.0 == pytest.approx(want, abs=0.02)  # 1.25 of 3 m/s


def test_filter_bias_integrator_removes_the_ramp_lag():
    """A ramp seen by the pitot only (the inertial part biased by -0.5 m/s^2): the bias state
    takes it up, and the estimate ends on the measurement with the bias estimated."""
    w, dt = 2.0, 0.01
    est, f = run_filter(w, dt, 10.0, lambda t: 20.0 + 0.5 * t, lambda t: 0.0)
    assert est[-1] == pytest.approx(25.0, abs=0.01)  # without the integrator: 0.5 / (2 w) lag
    assert f.airspeed_rate_mps2[0] == pytest.approx(0.5, abs=2e-3)


def test_filter_reset_and_bad_input():
    f = tecs.AirspeedFilter(2, 2.0)
    assert f.update(0.1, np.array([20.0, 21.0]), np.zeros(2)) == pytest.approx([20.0, 21.0])
    f.update(0.1, np.array([25.0, 25.0]), np.zeros(2))
    v = f.update(0.1, np.array([25.0, np.nan]), np.zeros(2), reset=np.array([True, False]))
    assert v[0] == 25.0 and np.isfinite(v[1])
    with pytest.raises(ValueError, match="omega_rps"):
        tecs.AirspeedFilter(1, 0.0)
    with pytest.raises(ValueError, match="dt_s"):
        f.update(-1.0, np.zeros(2), np.zeros(2))


# --- underspeed latch, descent monitor, slew ----------------------------------------------------


def test_underspeed_latch_sets_below_vmin_and_clears_only_above_the_hysteresis():
    latch = tecs.UnderspeedLatch(1)
    seq = [(20.0, False), (18.5, False), (17.9, True), (19.0, True), (19.9, True),
           (float("nan"), True), (20.1, False), (19.0, False), (17.0, True)]  # fmt: skip
    for v, want in seq:
        assert bool(latch.update(np.array([v]), 18.0, 2.0)[0]) is want, v
    assert not latch.update(np.array([17.0]), 18.0, 2.0, reset=np.array([True]))[0]


def test_descent_monitor_needs_every_condition_and_holds_while_the_error_lasts():
    m = tecs.DescentMonitor(4, 200.0)
    # error, rate, throttle, underspeed: only row 0 has them all
    on = m.update(
        np.array([250.0, 150.0, 250.0, 250.0]),
        np.array([-5.0, -5.0, 5.0, -5.0]),
        np.array([0.95, 0.95, 0.95, 0.5]),
        1.0,
        np.zeros(4, bool),
    )
    assert on.tolist() == [True, False, False, False]
    # held while the error stays positive, whatever the rate and throttle
    assert m.update(np.full(4, 10.0), np.full(4, 5.0), np.zeros(4), 1.0, np.zeros(4, bool))[0]
    assert not m.update(np.full(4, -1.0), np.zeros(4), np.ones(4), 1.0, np.zeros(4, bool))[0]
    m.update(np.array([250.0, 0, 0, 0]), -np.ones(4), np.ones(4), 1.0, np.zeros(4, bool))
    assert not m.update(np.full(4, 250.0), -np.ones(4), np.ones(4), 1.0, np.ones(4, bool))[0]


def test_slew_limits_each_step_and_passes_a_first_value():
    assert tecs.slew(np.array([0.2]), np.array([1.0]), 0.1, 1.0) == pytest.approx([0.3])
    assert tecs.slew(np.array([0.9]), np.array([0.0]), 0.25, 1.0) == pytest.approx([0.65])
    assert tecs.slew(np.array([0.5]), np.array([0.55]), 0.1, 1.0) == pytest.approx([0.55])
    assert tecs.slew(np.array([np.nan]), np.array([0.7]), 0.1, 1.0) == pytest.approx([0.7])
    assert tecs.slew(np.array([0.0]), np.array([1.0]), 0.1, 0.0) == pytest.approx([1.0])


def test_energy_closed_forms():
    # a 1 m/s downdraft at constant airspeed, level flight commanded: +1/V of energy-rate error
    assert tecs.ste_rate_error(0.0, -1.0, 25.0, 0.0) == pytest.approx(1.0 / 25.0)
    # accelerating at g/10 while level is as much energy as climbing at V/10
    assert tecs.ste_rate_error(0.0, 0.0, 25.0, G / 10) == pytest.approx(-0.1)
    assert tecs.ste_rate_error(0.0, 2.5, 25.0, 0.0) == pytest.approx(-0.1)
    e = tecs.specific_energy_error(100.0, 80.0, 25.0, 20.0)
    assert e == pytest.approx(G * 20.0 + 0.5 * (625.0 - 400.0))
    assert tecs.glide_gamma_min_rad(-0.08, 0.02) == pytest.approx(-0.06)
    with pytest.raises(ValueError, match="glide margin"):
        tecs.glide_gamma_min_rad(-0.08, 0.1)
    with pytest.raises(ValueError, match="gamma_min_rad"):
        tecs.TecsSettings(gamma_min_rad=0.1)
    with pytest.raises(ValueError, match="throttle_slew_per_s"):
        tecs.TecsSettings(throttle_slew_per_s=-1.0)


# --- the bounds and the airframe tables ---------------------------------------------------------


def test_bounds_lower_limit_is_the_glide_bound_and_the_latch_holds_vmins_bounds():
    lim = fw.FixedWingLimits(gamma_max_rad=math.radians(5.0))
    hold = AirspeedHold(3, AirspeedHoldGains(trim_thrust=0.2, k_climb=1.9))
    g_min = math.radians(-3.5)
    V = np.array([25.0, 25.0, 17.0])
    lo, hi = energy_gamma_bounds(V, np.ones(3), lim, hold, 18.0, 3.0, gamma_min_rad=g_min)
    assert lo[0] == pytest.approx(g_min) and hi[0] == pytest.approx(lim.gamma_max_rad)
    lo2, hi2 = energy_gamma_bounds(
        V, np.ones(3), lim, hold, 18.0, 3.0, gamma_min_rad=g_min,
        underspeed=np.array([False, True, False]),
    )  # fmt: skip
    # latched at 25 m/s: the bounds at v_min (row 2, below v_min unlatched, has them too)
    assert lo2[1] == pytest.approx(lo2[2]) and hi2[1] == pytest.approx(hi2[2])
    assert hi2[1] == pytest.approx(-0.5 * lim.gamma_max_rad)
    assert lo2[1] < g_min


@pytest.mark.parametrize(("name", "glide_deg"), [("aerosonde", -4.5), ("c172x", -3.5)])
def test_airframe_tables_give_the_tecs_settings(name, glide_deg):
    af = load_airframe(name)
    ts = guidance.tecs_settings(af)
    g = af.guidance
    assert math.degrees(g.idle_glide_rad) == pytest.approx(glide_deg)
    assert ts.gamma_min_rad == pytest.approx(g.idle_glide_rad + g.glide_margin_rad)
    assert ts.gamma_min_rad > g.idle_glide_rad  # the bound is shallower than the idle glide
    cfg = guidance.coordinator_config(af, airspeed_cmd_mps=af.cruise_airspeed_mps, n_aircraft=4)
    assert cfg.tecs == ts
    assert ts.airspeed_omega_rps > 0 and ts.throttle_slew_per_s > 0
    assert ts.descent_ste_error_j_per_kg > 0 and ts.k_ste_rate > 0
    # ArduPilot's STEdot_error filter on the c172x; the Aerosonde's damping acts unfiltered
    assert ts.ste_rate_tau_s == g.energy_rate_tau_s == (0.5 if name == "c172x" else 0.0)


# --- the coordinator's thrust with TECS on ------------------------------------------------------


def _coordinator(v_min_mps=18.0, **tecs_kw):
    ts = tecs.TecsSettings(**tecs_kw)
    cfg = CoordinatorConfig(
        n_aircraft=4,
        airspeed_cmd_mps=25.0,
        limits=fw.FixedWingLimits(gamma_max_rad=math.radians(5.0)),
        airspeed_gains=AirspeedHoldGains(trim_thrust=0.2, k_climb=1.9, kp_per_mps=0.05),
        v_min_mps=v_min_mps,
        underspeed_band_mps=3.0,
        tecs=ts,
    )
    return Coordinator(cfg)


def _fly(c, t, airspeed, vd=0.0, down_m=0.0):
    """Four aircraft in a tetrahedron 1 km up (down_m lower), level on course north, at
    `airspeed`."""
    p = np.array([[0, 0, -1000.0], [80, 0, -1000.0], [0, 80, -1000.0], [0, 0, -1080.0]])
    p[:, 2] += down_m
    R = so3.matrix_from_euler(0.0, math.radians(4.0), 0.0)
    v = np.tile([airspeed, 0.0, vd], (4, 1))
    c.report(t, np.arange(4), p, v, np.tile(R, (4, 1, 1)), np.full(4, airspeed), np.zeros(4))
    return c.step(t)


def test_underspeed_latch_gives_full_throttle_through_the_slew_limit_and_holds_it():
    c = _coordinator(throttle_slew_per_s=1.0)
    dt = 0.1
    out = _fly(c, 0.0, 25.0)
    u0 = out.thrust.copy()
    thr = []
    for k in range(1, 16):  # slow: below v_min
        thr.append(_fly(c, k * dt, 17.0).thrust[0])
    # the slew limit: at most 0.1 per 0.1 s step, then full throttle
    assert thr[0] == pytest.approx(min(1.0, u0[0] + 0.1))
    assert np.all(np.diff(thr) <= 0.1 + 1e-12)
    assert thr[-1] == pytest.approx(1.0)
    # above v_min but within the hysteresis: still full throttle (latched)
    for k in range(16, 20):
        assert _fly(c, k * dt, 19.5).thrust[0] == pytest.approx(1.0)
    # above v_min + hysteresis: released, slewing down
    t_rel = _fly(c, 2.0, 20.5).thrust[0]
    assert t_rel == pytest.approx(0.9)


def test_without_the_latch_a_slow_aircraft_in_the_band_top_is_not_at_full_throttle():
    """Control: the same slow spell without TECS's latch (v_min None) never reaches 1."""
    cfg = _coordinator().config
    import dataclasses

    c = Coordinator(dataclasses.replace(cfg, v_min_mps=None))
    _fly(c, 0.0, 25.0)
    assert _fly(c, 0.1, 19.5).thrust[0] < 0.95


def test_energy_rate_damping_meets_a_downdraft_with_throttle():
    """Same airspeed, same command; sinking at 1 m/s adds k k_climb / V of throttle."""
    k = 0.5
    c_on, c_off = _coordinator(k_ste_rate=k), _coordinator()
    _fly(c_on, 0.0, 25.0)
    _fly(c_off, 0.0, 25.0)
    out = _fly(c_on, 0.1, 25.0, vd=1.0)
    u_off = _fly(c_off, 0.1, 25.0, vd=1.0).thrust
    # the energy-rate error: the commanded flight path's sin less the climb's (-1 / V)
    want = k * 1.9 * (np.sin(out.fixed_wing.gamma_cmd_rad) + 1.0 / 25.0)
    np.testing.assert_allclose(out.thrust - u_off, want, atol=1e-9)
    assert np.all(want > 0.0)


K_DESCENT = 0.45  # the energy-rate damping that has the throttle at 0.88-0.98 in this flight


def _descent_flight(threshold, v_min_mps=12.0):
    c = _coordinator(v_min_mps, k_ste_rate=K_DESCENT, descent_ste_error_j_per_kg=threshold)
    _fly(c, 0.0, 21.0)
    out = []
    for k in range(1, 51):
        t = 0.1 * k
        o = _fly(c, t, 21.0, vd=4.0, down_m=4.0 * t)
        out.append((t, o.thrust[0], o.fixed_wing.gamma_cmd_rad[0]))
    return c, np.array(out)


def test_descent_recovery_gives_full_throttle_once_the_energy_shortfall_passes_200_j_per_kg():
    """Sinking at 4 m/s at 21 m/s with level flight asked (v_min 12 m/s, so the height part of
    the shortfall may reach (21^2 - 12^2) / 2 = 148.5 J/kg): the energy shortfall grows at
    g 4 W/kg plus the speed deficit's; past 200 J/kg with the throttle near its maximum the
    recovery holds full throttle. Without the monitor the same flight stays below it."""

    c, on = _descent_flight(200.0)
    _, off = _descent_flight(0.0)
    # shortfall g (4 + V_cmd sin(gamma_c)) t + (25^2 - 21^2) / 2 (92 J/kg at the start), the
    # demanded height advancing at the commanded (climb-back) flight path: 200 J/kg within
    # 2.75 s, sooner by what gamma_c > 0 adds
    assert np.all(off[:, 1] < 0.99) and off[:, 1].max() > 0.9
    tripped = on[on[:, 1] >= 1.0 - 1e-12, 0]
    assert tripped.size and 1.5 <= tripped.min() <= 2.6
    after = on[:, 0] > tripped.min() + 0.5
    assert np.all(on[after, 1] == pytest.approx(1.0))
    assert c._descent.active.all()
    # speed priority: no climb is asked while recovering (without: the climb back, > 0)
    assert np.all(on[after, 2] <= 1e-9) and np.all(off[after, 2] > 0.01)


def test_descent_recovery_counts_no_height_below_v_min_s_kinetic_energy():
    """The same sinking flight with v_min 18 m/s: the height part of the shortfall is at most
    (21^2 - 18^2) / 2 = 58.5 J/kg, the whole at most (25^2 - 18^2) / 2 = 150.5 < 200 J/kg
    (ArduPilot's SPE_err_max), so the recovery never starts and the throttle stays below the
    stop, as without the monitor."""
    c, on = _descent_flight(200.0, v_min_mps=18.0)
    _, off = _descent_flight(0.0, v_min_mps=18.0)
    assert not c._descent.active.any()
    np.testing.assert_allclose(on[:, 1], off[:, 1], atol=1e-12)
    assert np.all(on[:, 1] < 0.99)


def test_energy_error_caps_the_height_part_at_the_kinetic_energy_above_v_min():
    # 100 m low at 20 m/s, 25 commanded, v_min 18: min(g 100, (400 - 324) / 2) + (625 - 400) / 2
    e = tecs.specific_energy_error(100.0, 0.0, 25.0, 20.0, v_min_mps=18.0)
    assert e == pytest.approx(38.0 + 112.5)
    # a small height error is counted whole; below v_min no height at all; high: not capped
    e = tecs.specific_energy_error(
        np.array([1.0, 100.0, 0.0]), 0.0, 25.0, np.array([20.0, 17.0, 25.0]), v_min_mps=18.0
    )
    np.testing.assert_allclose(e, [G + 112.5, 0.5 * (625.0 - 289.0), 0.0])
    high = tecs.specific_energy_error(0.0, 50.0, 25.0, 25.0, v_min_mps=18.0)
    assert high == pytest.approx(-G * 50.0)
    assert tecs.specific_energy_error(100.0, 0.0, 25.0, 20.0) == pytest.approx(G * 100 + 112.5)


def test_lowpass_is_a_first_order_step_response():
    assert tecs.lowpass(np.array([np.nan]), np.array([1.0]), 0.1, 0.5) == pytest.approx([1.0])
    x = np.array([0.0])
    out = []
    for _ in range(5):
        x = tecs.lowpass(x, np.array([1.0]), 0.1, 0.5)
        out.append(x[0])
    np.testing.assert_allclose(out, 1.0 - 0.8 ** np.arange(1, 6))
    assert tecs.lowpass(np.array([0.0]), np.array([1.0]), 0.1, 0.0) == pytest.approx([1.0])
    assert tecs.lowpass(np.array([0.0]), np.array([1.0]), 1.0, 0.5) == pytest.approx([1.0])
    with pytest.raises(ValueError, match="ste_rate_tau_s"):
        tecs.TecsSettings(ste_rate_tau_s=-0.5)


def test_energy_rate_damping_acts_on_its_error_low_passed():
    """A 1 m/s sink from t = 0.1 s: with tau 0.5 s and 0.1 s steps the damping's throttle is
    k k_climb f_j, f_j = f_(j-1) + 0.2 (e_j - f_(j-1)), f_0 = e_0, of the unfiltered errors e_j
    (the unfiltered damping's throttle over k k_climb)."""
    k = 0.5
    c_f = _coordinator(k_ste_rate=k, ste_rate_tau_s=0.5)
    c_now, c_off = _coordinator(k_ste_rate=k), _coordinator()
    f = None
    for j in range(6):
        t, vd = 0.1 * j, (1.0 if j else 0.0)
        u_off = _fly(c_off, t, 25.0, vd=vd).thrust
        e = (_fly(c_now, t, 25.0, vd=vd).thrust - u_off) / (k * 1.9)
        f = e if f is None else f + 0.2 * (e - f)
        d = _fly(c_f, t, 25.0, vd=vd).thrust - u_off
        np.testing.assert_allclose(d, k * 1.9 * f, atol=1e-9)
    assert np.all(f < e - 0.005)  # still short of the unfiltered error after 0.5 s


def test_pitch_cap_is_the_alpha_limit_above_the_climb_bound():
    """The cap is max(gamma_hi, 0) + alpha_limit; no alpha limit, no cap."""
    import dataclasses

    a_lim = math.radians(14.0)
    c = Coordinator(dataclasses.replace(_coordinator().config, alpha_limit_rad=a_lim))
    hi = np.array([0.05, 0.0, -0.02, 0.08])
    np.testing.assert_allclose(c._pitch_cap(hi), np.maximum(hi, 0.0) + a_lim, atol=1e-12)
    assert _coordinator()._pitch_cap(hi) is None
