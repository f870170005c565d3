"""The coordinator's height floor: below min_height_m an aircraft climbs back at the flight-path
limit and keeps its horizontal seeking direction; above it nothing changes."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import fixed_wing as fw
from controllers.coordinator import Coordinator
from controllers.coordinator_config import CoordinatorConfig
from controllers.fields import GaussianField
from controllers.steering import height_floor


def test_floor_tilts_only_the_low_aircraft_up_to_gamma_max():
    lim = fw.FixedWingLimits()
    m = np.array([[1.0, 0.0, 0.0], [0.0, 0.8, 0.6], [0.6, 0.0, 0.8], [0.0, 0.0, 1.0]])
    pos = np.array([[0, 0, -300.0], [0, 0, -100.0], [0, 0, -20.0], [0, 0, -50.0]])
    out, low = height_floor(m, pos, 150.0, lim)
    assert low.tolist() == [False, True, True, True]
    np.testing.assert_array_equal(out[0], m[0])
    g = lim.gamma_max_rad
    np.testing.assert_allclose(out[1], [0.0, np.cos(g), -np.sin(g)], atol=1e-15)
    np.testing.assert_allclose(out[2], [np.cos(g), 0.0, -np.sin(g)], atol=1e-15)
    # straight down has no horizontal part: it climbs out northwards
    np.testing.assert_allclose(out[3], [np.cos(g), 0.0, -np.sin(g)], atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), 1.0, atol=1e-15)


@pytest.mark.parametrize("floor", [None, 150.0])
def test_coordinator_commands_a_climb_below_the_floor(floor):
    n = 5
    cfg = CoordinatorConfig(
        n_aircraft=n, field_mode="virtual",
        field=GaussianField((3000.0, 0.0, -100.0), (800.0, 800.0, 800.0)), min_height_m=floor,
    )  # fmt: skip
    c = Coordinator(cfg)
    rng = np.random.default_rng(0)
    pos = np.column_stack([rng.uniform(-100, 100, n), rng.uniform(-100, 100, n),
                           -rng.uniform(90, 130, n)])  # fmt: skip
    vel = np.tile([30.0, 0.0, 0.0], (n, 1))
    R = np.tile(np.eye(3), (n, 1, 1))
    c.report(0.0, np.arange(n), pos, vel, R, np.full(n, 30.0))
    out = c.step(0.0)
    assert out.commanded.all()
    if floor is None:
        assert not out.floor_active.any()
        # the source is a little above: the swarm's own m_d climbs gently
        assert -out.m_d_each_ned[0, 2] < np.sin(cfg.limits.gamma_max_rad)
    else:
        assert out.floor_active.all()
        np.testing.assert_allclose(-out.m_d_each_ned[:, 2], np.sin(cfg.limits.gamma_max_rad))
        assert np.all(out.rate_frd_rps[:, 1] > 0.0)  # a pull-up
