"""The m_d rate bound (Coordinator._bound_m_d_rate, vec.rotate_toward): each aircraft's flown m_d
turns by at most omega_m_max dt per step, on the sphere, toward the step's direction, so that
Prop. 2's premise ||dm_d/dt|| <= omega_m_max holds by construction, for the central and the
consensus estimators; the first step and an aircraft commanded anew take the direction as is."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import vec
from controllers.coordinator import Coordinator
from controllers.coordinator_config import CoordinatorConfig
from controllers.fields import GaussianField

V = 25.0
DT = 1.0 / 24.0


def angle(a, b):
    """The angle between two unit vectors, exact near 0 (atan2, not arccos)."""
    return float(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b)))


# --- rotate_toward ----------------------------------------------------------------------------


def test_a_far_direction_is_approached_by_exactly_the_bound_in_their_plane():
    x, y = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(vec.rotate_toward(x, y, 0.1), [math.cos(0.1), math.sin(0.1), 0.0])
    b = np.array([0.0, -0.6, 0.8])  # 90 deg from x, down-left
    out = vec.rotate_toward(x, b, 0.25)
    np.testing.assert_allclose(out, math.cos(0.25) * x + math.sin(0.25) * b, atol=1e-15)
    assert np.linalg.norm(out) == pytest.approx(1.0, abs=1e-15)


def test_a_near_direction_is_taken_as_it_is():
    a = np.array([1.0, 0.0, 0.0])
    b = np.array([math.cos(0.05), 0.0, -math.sin(0.05)])
    np.testing.assert_array_equal(vec.rotate_toward(a, b, 0.06), b)


def test_an_opposite_direction_is_approached_through_the_horizontal():
    a = np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(vec.rotate_toward(a, -a, 0.3), [math.cos(0.3), math.sin(0.3), 0.0])
    up = np.array([0.0, 0.0, -1.0])
    np.testing.assert_allclose(
        vec.rotate_toward(up, -up, 0.3), [math.sin(0.3), 0.0, -math.cos(0.3)]
    )


def test_rows_take_their_own_bounds():
    a = np.tile([1.0, 0.0, 0.0], (3, 1))
    b = np.tile([0.0, 0.0, 1.0], (3, 1))
    out = vec.rotate_toward(a, b, np.array([0.1, 0.2, 2.0]))
    got = [angle(o, [1.0, 0.0, 0.0]) for o in out]
    np.testing.assert_allclose(got, [0.1, 0.2, math.pi / 2], atol=1e-12)


# --- the coordinator --------------------------------------------------------------------------


def _swarm(n=6):
    rng = np.random.default_rng(3)
    p = rng.uniform(-150.0, 150.0, (n, 3))
    p[:, 2] = rng.uniform(-30.0, 30.0, n) - 300.0
    return p


class _Field:
    """A Gaussian field whose source the test moves (the virtual field the coordinator reads)."""

    def __init__(self, source):
        self.source = np.asarray(source, dtype=float)

    def __call__(self, p):
        return GaussianField(tuple(self.source), (1500.0, 1500.0, 800.0))(p)


class _CompleteMesh:
    def graph(self, t_s, pos_ned_m, nodes):
        return np.ones((len(nodes), len(nodes)), dtype=bool) & ~np.eye(len(nodes), dtype=bool)


def _coordinator(field, estimator="central", **kw):
    n = len(_swarm())
    cfg = CoordinatorConfig(
        n, airspeed_cmd_mps=V, field_mode="virtual", field=field, estimator=estimator, **kw
    )
    return Coordinator(cfg, mesh=_CompleteMesh() if estimator == "consensus" else None)


def _report(c, t, which=None):
    p = _swarm()
    n = len(p)
    idx = np.arange(n) if which is None else np.asarray(which)
    c.report(t, idx, p[idx], np.tile([V, 0.0, 0.0], (len(idx), 1)),
             np.tile(np.eye(3), (len(idx), 1, 1)), V)  # fmt: skip


@pytest.mark.parametrize("estimator", ["central", "consensus"])
def test_the_flown_m_d_turns_at_most_omega_m_max_dt_per_step(estimator):
    """The source jumps from north to south: the estimate turns at once, the flown m_d by
    omega_m_max dt each step (k_w = sqrt(2) omega_m_max / mu_star: the omega behind the gain),
    and reaches the estimate once within that angle; the first step takes it as it is."""
    field = _Field((3000.0, 0.0, -300.0))
    c = _coordinator(field, estimator)
    w = c.config.omega_m_max_rps
    assert w == pytest.approx(c.config.gain * c.config.mu_star_rad / math.sqrt(2.0))
    _report(c, 0.0)
    first = c.step(0.0)
    est0 = first.m_d_ned if estimator == "central" else first.m_d_estimate_ned
    est0 = np.broadcast_to(est0, (6, 3))
    np.testing.assert_array_equal(first.m_d_each_ned, est0)
    field.source = np.array([-3000.0, 400.0, -300.0])
    prev = first.m_d_each_ned
    turned = []
    dt = 0.5  # (the bound is per step: a long one makes few steps)
    for k in range(1, 40):
        t = k * dt
        _report(c, t)
        out = c.step(t)
        est = out.m_d_ned if estimator == "central" else out.m_d_estimate_ned
        est = np.broadcast_to(est, (6, 3))
        flown = out.m_d_each_ned
        step = [angle(a, b) for a, b in zip(prev, flown, strict=True)]
        assert max(step) <= w * dt * (1.0 + 1e-9)
        left = [angle(a, b) for a, b in zip(flown, est, strict=True)]
        if max(left) > 1e-9:
            np.testing.assert_allclose(step, w * dt, rtol=1e-9)  # at the bound, not below it
        turned.append(max(left))
        prev = flown
    total = angle(est0[0], est[0])
    assert total > 2.5  # the jump: more than 140 deg
    k_reach = next(k for k, left in enumerate(turned, start=1) if left < 1e-9)
    assert k_reach == math.ceil(total / (w * dt) - 1e-9)


def test_without_the_bound_the_estimate_is_flown():
    field = _Field((3000.0, 0.0, -300.0))
    c = _coordinator(field, m_d_rate_bound=False)
    _report(c, 0.0)
    c.step(0.0)
    field.source = np.array([-3000.0, 0.0, -300.0])
    _report(c, DT)
    out = c.step(DT)
    np.testing.assert_array_equal(out.m_d_each_ned, np.broadcast_to(out.m_d_ned, (6, 3)))


def test_a_configured_gain_bounds_at_the_omega_behind_it():
    field = _Field((3000.0, 0.0, -300.0))
    c = _coordinator(field, k_w=0.5, mu_star_rad=0.4)
    _report(c, 0.0)
    a = c.step(0.0).m_d_each_ned[0]
    field.source = np.array([-3000.0, 0.0, -300.0])
    _report(c, DT)
    b = c.step(DT).m_d_each_ned[0]
    assert angle(a, b) == pytest.approx(0.5 * 0.4 / math.sqrt(2.0) * DT, rel=1e-9)


def test_an_aircraft_commanded_anew_takes_the_direction_as_it_is():
    """Aircraft 0 is silent for 1.2 s (past command_timeout_s, within timeout_s) while the
    source jumps: when it is heard again its m_d is the estimate at once; the others, commanded
    all along, are still turning toward it."""
    field = _Field((3000.0, 0.0, -300.0))
    c = _coordinator(field)
    _report(c, 0.0)
    c.step(0.0)
    field.source = np.array([-3000.0, 0.0, -300.0])
    k = 1
    while k * DT < 1.2:
        _report(c, k * DT, which=np.arange(1, 6))
        out = c.step(k * DT)
        k += 1
    assert not out.commanded[0] and out.commanded[1:].all()
    _report(c, k * DT)
    out = c.step(k * DT)
    assert out.commanded.all()
    np.testing.assert_allclose(out.m_d_each_ned[0], out.m_d_ned, atol=1e-15)
    assert angle(out.m_d_each_ned[1], out.m_d_ned) > 0.5


def test_a_rejoining_aircraft_takes_the_direction_as_it_is():
    """Aircraft 0 leaves the estimate (silent past timeout_s) and rejoins: its m_d then is the
    estimate, not the one it flew before it left."""
    field = _Field((3000.0, 0.0, -300.0))
    c = _coordinator(field, timeout_s=0.5, command_timeout_s=0.5)
    _report(c, 0.0)
    c.step(0.0)
    field.source = np.array([-3000.0, 0.0, -300.0])
    for k in range(1, 20):
        _report(c, k * DT, which=np.arange(1, 6))
        c.step(k * DT)
    _report(c, 20 * DT)
    out = c.step(20 * DT)
    assert out.joined == (0,)
    np.testing.assert_allclose(out.m_d_each_ned[0], out.m_d_ned, atol=1e-15)
