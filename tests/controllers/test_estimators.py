"""controllers/estimators.py: where each aircraft's direction comes from, behind one interface.

Closed-form cases of the central estimator's rows, of `rally_or_hold` (follow, back to the rally
point, hold the course), and the seam itself: a Coordinator given an estimator of its own flies
that estimator's directions, whatever config.estimator says.
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers import estimators
from controllers.coordinator import Coordinator
from controllers.coordinator_config import CoordinatorConfig
from controllers.estimators import EstimateRows, rally_or_hold

N = 3
EAST = np.array([0.0, 1.0, 0.0])
NORTH = np.array([1.0, 0.0, 0.0])


def _rows(follow, rally, m_est=EAST):
    m = np.tile(m_est, (N, 1))
    return EstimateRows(m, np.asarray(follow), np.asarray(rally, float), np.zeros(N, bool), {})


def _flying_north():
    pos = np.zeros((N, 3))
    vel = np.tile(20.0 * NORTH, (N, 1))
    R = np.tile(np.eye(3), (N, 1, 1))  # body x north, level
    return pos, vel, R


def test_the_central_estimator_gives_every_aircraft_the_swarms_m_d_unless_it_holds():
    c = estimators.CentralEstimator(N)
    m_d = np.array([0.6, 0.8, 0.0])
    inside = np.ones(N, bool)
    rows = c.rows(0.0, np.zeros((N, 3)), np.ones(N), inside, inside, m_d, False, True)
    assert np.array_equal(rows.m_est, np.tile(m_d, (N, 1))) and rows.follow.all()
    assert rows.compensated.all() and not np.isfinite(rows.rally_ned_m).any()
    held = c.rows(0.0, np.zeros((N, 3)), np.ones(N), inside, inside, m_d, True, False)
    assert not held.follow.any() and not held.compensated.any()


def test_an_aircraft_that_follows_takes_its_estimates_direction():
    pos, vel, R = _flying_north()
    m = rally_or_hold(_rows([True] * N, np.full((N, 3), np.nan)), pos, vel, R, np.ones(N, bool))
    assert np.allclose(m, EAST)


def test_one_that_does_not_flies_back_to_its_rally_point_or_else_holds_its_course():
    pos, vel, R = _flying_north()
    rally = np.array([[0.0, -100.0, 0.0], [0.5, 0.0, 0.0], [np.nan] * 3])
    m = rally_or_hold(_rows([False] * N, rally), pos, vel, R, np.ones(N, bool))
    assert np.allclose(m[0], [0.0, -1.0, 0.0])  # 100 m west: back west
    assert np.allclose(m[1], NORTH)  # within REJOIN_MIN_M of it: its own course (north)
    assert np.allclose(m[2], NORTH)  # no rally point: its own course
    # the central estimator's hold (no rally point anywhere): every aircraft its own course
    m = rally_or_hold(_rows([False] * N, np.full((N, 3), np.nan)), pos, vel, R, np.ones(N, bool))
    assert np.allclose(m, NORTH)


class _Fixed:
    """An estimator of its own: every aircraft follows one fixed direction."""

    def __init__(self, m):
        self.m = np.asarray(m, float)
        self.calls = 0

    def rows(self, t_s, pos_ned_m, sigma, in_est, commandable, m_d, hold, compensated):
        self.calls += 1
        n = len(in_est)
        return EstimateRows(
            np.tile(self.m, (n, 1)), np.ones(n, bool), np.full((n, 3), np.nan),
            np.zeros(n, bool), {},
        )  # fmt: skip


@pytest.mark.parametrize("heading", [NORTH, EAST])
def test_a_coordinator_flies_the_estimator_it_is_given(heading):
    cfg = CoordinatorConfig(n_aircraft=4, airspeed_cmd_mps=25.0, field=lambda p: np.ones(len(p)))
    mine = _Fixed(heading)
    coord = Coordinator(cfg, estimator=mine)
    pos = np.array([[0, 0, -300], [50, 0, -310], [0, 50, -290], [40, 40, -305.0]])
    for i in range(4):
        coord.report(0.0, i, pos[i], 25.0 * NORTH, np.eye(3), 25.0)
    out = coord.step(0.0)
    assert mine.calls == 1
    assert np.allclose(out.m_d_each_ned, heading)
    # with the field flat there is no ascent direction: the central estimator would hold
    central = Coordinator(cfg)
    for i in range(4):
        central.report(0.0, i, pos[i], 25.0 * NORTH, np.eye(3), 25.0)
    assert np.allclose(central.step(0.0).m_d_each_ned, NORTH)
