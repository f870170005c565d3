"""The summary's guidance figures (sitl.summary.guidance_figures) on hand-made series."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.summary import BANK_REVERSAL_RAD, MU_SETTLE_S, guidance_figures

DT = 0.125
OMEGA = 0.2


def _series(t_n: int = 81, n: int = 3) -> dict:
    t = np.arange(t_n) * DT
    m = np.zeros((t_n, 3))
    m[:, 0] = 1.0
    return dict(
        t_s=t,
        commanded=np.ones((t_n, n), bool),
        live=np.ones((t_n, n), bool),
        mu_rad=np.full((t_n, n), 0.1),
        bank_cmd_rad=np.full((t_n, n), 0.3),
        airspeed_mps=np.full((t_n, n), 25.0),
        thrust_sp=np.full((t_n, n), 0.5),
        m_d_ned=m,
    )


def test_a_still_run_has_no_reversal_no_activity_and_no_violation():
    g = guidance_figures(_series(), None, OMEGA)
    assert g["mu_max_rad"] == pytest.approx(0.1)
    assert g["bank_reversals"] == 0
    assert g["airspeed_min_mps"] == 25.0
    assert g["throttle_activity_per_s"] == 0.0
    assert g["m_d_rate_violation_fraction"] == 0.0


def test_mu_max_leaves_out_the_first_seconds_and_uncommanded_aircraft():
    s = _series()
    s["mu_rad"][0, 0] = 3.1  # at t = 0: the start attitude
    s["mu_rad"][60, 1] = 2.5
    s["mu_rad"][70, 2] = 3.0
    s["commanded"][70, 2] = False
    assert s["t_s"][60] >= MU_SETTLE_S
    assert guidance_figures(s, None, OMEGA)["mu_max_rad"] == pytest.approx(2.5)


def test_a_bank_flip_counts_once_per_sign_change_beyond_sixty_degrees():
    s = _series()
    big = 0.6 * BANK_REVERSAL_RAD + 0.01  # +-: a change of 1.2 x 60 deg
    s["bank_cmd_rad"][10:13, 0] = [big, -big, big]  # two reversals
    s["bank_cmd_rad"][20:22, 1] = [0.4 * BANK_REVERSAL_RAD, -0.4 * BANK_REVERSAL_RAD]  # 48 deg
    assert guidance_figures(s, None, OMEGA)["bank_reversals"] == 2
    s["commanded"][11, 0] = False  # the pairs through an uncommanded sample do not count
    assert guidance_figures(s, None, OMEGA)["bank_reversals"] == 0


def test_airspeed_min_counts_live_aircraft_only():
    s = _series()
    s["airspeed_mps"][3, 2] = 14.0
    s["airspeed_mps"][4, 1] = 9.0
    s["live"][4, 1] = False
    assert guidance_figures(s, None, OMEGA)["airspeed_min_mps"] == 14.0


def test_throttle_activity_is_the_mean_absolute_rate():
    s = _series(t_n=5, n=1)
    s["thrust_sp"][:, 0] = [0.5, 0.6, 0.5, 0.5, 0.5]
    # |d thrust| 0.1, 0.1, 0, 0 over DT each: mean 0.05 / DT
    assert guidance_figures(s, None, OMEGA)["throttle_activity_per_s"] == pytest.approx(0.05 / DT)


def _turning(rate_rps: float, t_n: int = 81) -> np.ndarray:
    a = rate_rps * np.arange(t_n) * DT
    return np.stack([np.cos(a), np.sin(a), np.zeros(t_n)], axis=-1)


def test_m_d_turning_within_omega_m_max_is_no_violation_and_faster_is():
    s = _series()
    s["m_d_ned"] = _turning(0.99 * OMEGA)
    assert guidance_figures(s, None, OMEGA)["m_d_rate_violation_fraction"] == 0.0
    s["m_d_ned"] = _turning(1.1 * OMEGA)
    assert guidance_figures(s, None, OMEGA)["m_d_rate_violation_fraction"] == 1.0


def test_m_d_rate_counts_the_approach_and_each_aircraft_own_direction():
    s = _series()
    s["m_d_ned"] = _turning(0.5 * OMEGA)
    flown = np.broadcast_to(_turning(0.5 * OMEGA)[:, None, :], (81, 3, 3)).copy()
    flown[40:, 0] = _turning(3.0 * OMEGA)[40:]  # aircraft 1 turns too fast after t = 5 s
    s["m_d_flown_ned"] = flown
    g = guidance_figures(s, None, OMEGA)
    # pairs 40..79 of aircraft 1 (40 of 240; the jump into the fast one at 39-40 counts too)
    assert g["m_d_rate_violation_fraction"] == pytest.approx(41 / 240)
    reach = float(s["t_s"][30])  # the approach ends before the fast part
    assert guidance_figures(s, reach, OMEGA)["m_d_rate_violation_fraction"] == 0.0
