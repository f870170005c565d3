"""The airspeed hold (DESIGN.md section 6.6): trim, feed-forward, integration, anti-windup."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.airspeed_hold import AirspeedHold, AirspeedHoldGains


def test_airspeed_hold_trim_feed_forward_and_proportional():
    hold = AirspeedHold(3)
    gn = hold.gains
    gam = np.radians([0.0, 4.0, -2.0])
    u = hold.update(0.0, [30.0, 30.0, 29.0], 30.0, gam)
    np.testing.assert_allclose(
        u, gn.trim_thrust + gn.k_climb * np.sin(gam) + gn.kp_per_mps * np.array([0, 0, 1.0])
    )


def test_airspeed_hold_integrates_and_does_not_wind_up():
    hold = AirspeedHold(2)
    gn = hold.gains
    # 1 m/s slow for 2 s at 50 Hz: the integrator is ki * 1 * 2
    for _ in range(100):
        u = hold.update(0.02, [29.0, 10.0], 30.0, 0.0)
    assert hold.integrator[0] == pytest.approx(gn.ki_per_mps_s * 2.0, rel=1e-9)
    # aircraft 1 is 20 m/s slow: saturated at full thrust, so its integrator stopped growing
    assert u[1] == gn.thrust_max
    stuck = hold.integrator[1]
    assert gn.trim_thrust + gn.kp_per_mps * 20.0 + stuck >= gn.thrust_max
    assert stuck < gn.ki_per_mps_s * 20.0 * 2.0 / 10.0
    # as soon as it is fast the output leaves the limit (no wound-up integrator to unwind)
    u = hold.update(0.02, [30.0, 31.0], 30.0, 0.0)
    assert u[1] < gn.thrust_max - 0.1
    hold.reset(np.array([True, False]))
    assert hold.integrator[0] == 0.0 and hold.integrator[1] != 0.0


def test_airspeed_hold_closes_on_a_point_mass_speed():
    # dV/dt = b (thrust - trim - k_climb sin gamma) with b = 1.8 m/s^2 per unit throttle
    # (c172x-like): the PI brings V from 26 to 30 m/s and holds it in a 4 deg climb.
    hold = AirspeedHold(1)
    gn = hold.gains
    V, gam, b, dt = 26.0, np.radians(4.0), 1.8, 0.05
    for _ in range(int(60.0 / dt)):
        u = hold.update(dt, V, 30.0, gam)[0]
        V += dt * b * (u - gn.trim_thrust - 1.1 * gn.k_climb * np.sin(gam))  # 10% model error
    assert V == pytest.approx(30.0, abs=0.05)


def test_airspeed_hold_bad_input():
    hold = AirspeedHold(2)
    u = hold.update(0.02, [np.nan, 30.0], 30.0, [0.0, np.nan])
    assert np.all(np.isfinite(u))
    assert u[0] == pytest.approx(hold.gains.trim_thrust) and u[1] == pytest.approx(
        hold.gains.trim_thrust
    )
    assert np.all(hold.integrator == 0.0)
    with pytest.raises(ValueError, match="dt_s"):
        hold.update(-0.1, 30.0, 30.0, 0.0)
    with pytest.raises(ValueError, match="airspeed_mps"):
        hold.update(0.1, np.zeros(3), 30.0, 0.0)
    with pytest.raises(ValueError, match="n >= 1"):
        AirspeedHold(0)


def test_feed_forward_of_finite_rows_equals_the_masked_form_bitwise():
    """The all-finite shortcut of feed_forward gives the bits of its masked form, and a
    non-finite gamma or load factor drops that term only."""
    hold = AirspeedHold(6, AirspeedHoldGains(k_climb=3.6, k_induced=0.2, trim_thrust=0.5))
    gn = hold.gains
    rng = np.random.default_rng(4)
    for _ in range(20):
        gam, n = rng.uniform(-0.3, 0.3, 6), rng.uniform(0.5, 2.0, 6)
        want = gn.trim_thrust + np.where(True, gn.k_climb * np.sin(np.where(True, gam, 0.0)), 0.0)
        want = want + np.where(True, gn.k_induced * (np.where(True, n, 1.0) ** 2 - 1.0), 0.0)
        assert hold.feed_forward(gam, n).tobytes() == want.tobytes()
    gam[1], n[2] = np.nan, np.inf
    ff = hold.feed_forward(gam, n)
    assert ff[1] == gn.trim_thrust + gn.k_induced * (n[1] ** 2 - 1.0)
    assert ff[2] == gn.trim_thrust + gn.k_climb * np.sin(gam[2])


def test_update_with_one_commanded_airspeed_equals_the_broadcast_array():
    a, b = AirspeedHold(4), AirspeedHold(4)
    V = np.array([20.0, 25.0, np.nan, 31.0])
    gam = np.array([0.0, 0.05, -0.02, np.nan])
    for _ in range(5):
        ua = a.update(0.04, V, 25.0, gam, np.array([True, True, True, False]))
        ub = b.update(0.04, V, np.full(4, 25.0), gam, np.array([True, True, True, False]))
        assert ua.tobytes() == ub.tobytes() and a.integrator.tobytes() == b.integrator.tobytes()
