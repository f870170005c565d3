"""The desired attitude R_d as m_d passes the vertical (DESIGN.md section 6, item 1).

An aircraft flies north, level, banked 10 deg right; m_d sweeps from 60 deg above the horizon
ahead, through straight up, to 60 deg above the horizon behind it, in the aircraft's own vertical
plane (the source pass: m_d turns through the zenith as the swarm flies over the source).
delta = arccos(x_P . m_d) grows continuously from 60 to 120 deg along the sweep.

- "transported" turns the path frame by the smallest rotation that takes x_P onto m_d, so R_e is
  that rotation and mu = delta exactly (the axis x_P x m_d is orthogonal to x_P), and the bank
  command and the rates move continuously.
- "aircraft_turn" builds R_d = W(m_d) Rx(phi); W's lateral axis comes from m_d's horizontal part,
  which turns through 180 deg at the zenith, so mu jumps to about pi there and the bank command
  and the roll rate flip from one limit to the other (the defect the default avoids).
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers import fixed_wing as fw
from controllers.coordinator_config import CoordinatorConfig
from controllers.steering import DESIRED_ROLLS, fly_toward
from sitl.scenario import SwarmScenario, scenario_from_mapping

PHI = np.radians(10.0)
R_BANKED = np.array(
    [[1.0, 0.0, 0.0], [0.0, np.cos(PHI), -np.sin(PHI)], [0.0, np.sin(PHI), np.cos(PHI)]]
)
V_NORTH = np.array([25.0, 0.0, 0.0])
ELEVATIONS = np.radians(np.linspace(60.0, 120.0, 241))  # 0.25 deg apart


def _sweep(desired_roll: str):
    # a small east part keeps m_d off the exact zenith (where both forms are defined anyway)
    m = np.stack([np.cos(ELEVATIONS), np.full_like(ELEVATIONS, 1e-3), -np.sin(ELEVATIONS)], axis=-1)
    m /= np.linalg.norm(m, axis=-1, keepdims=True)
    n = len(m)
    ac = fly_toward(
        m,
        np.tile(V_NORTH, (n, 1)),
        np.tile(R_BANKED, (n, 1, 1)),
        1.0,
        fw.FixedWingLimits(),
        desired_roll=desired_roll,
    )
    return m, ac


def test_transported_mu_is_delta_through_the_zenith():
    m, ac = _sweep("transported")
    delta = np.arccos(m[:, 0].clip(-1.0, 1.0))
    np.testing.assert_allclose(ac.mu_rad, delta, atol=1e-9)
    np.testing.assert_allclose(ac.delta_rad, delta, atol=1e-12)
    assert ac.mu_rad.max() < np.radians(121.0)


def test_transported_bank_and_rates_move_continuously_through_the_zenith():
    _, ac = _sweep("transported")
    c = ac.command
    # 0.25 deg of m_d moves the bank command by well under a degree and each rate by well under
    # 0.01 rad/s: no step anywhere along the sweep
    assert np.max(np.abs(np.diff(c.bank_cmd_rad))) < np.radians(1.0)
    assert np.max(np.abs(np.diff(c.rate_frd_rps, axis=0))) < 0.01
    assert not np.any(np.sign(c.bank_cmd_rad[1:]) * np.sign(c.bank_cmd_rad[:-1]) < 0)


def test_aircraft_turn_jumps_at_the_zenith():
    _, ac = _sweep("aircraft_turn")
    c = ac.command
    k = int(np.argmax(np.abs(np.diff(ac.mu_rad))))
    assert abs(ac.mu_rad[k + 1] - ac.mu_rad[k]) > 0.5  # mu: toward pi within 0.25 deg of m_d
    assert ac.mu_rad.max() > 3.0
    assert np.max(np.abs(np.diff(c.rate_frd_rps[:, 0]))) > 0.3


def test_transported_is_the_default_everywhere():
    assert DESIRED_ROLLS[0] == "transported"
    assert CoordinatorConfig(n_aircraft=4).desired_roll == "transported"
    assert SwarmScenario().desired_roll == "transported"


@pytest.mark.parametrize("value", DESIRED_ROLLS)
def test_the_scenario_key_takes_every_form(value):
    assert scenario_from_mapping({"desired_roll": value}).desired_roll == value


def test_the_scenario_key_refuses_another_form_by_name():
    with pytest.raises(ValueError, match="desired_roll"):
        scenario_from_mapping({"desired_roll": "wings_level"})
