"""The separation and dispersion terms (controllers.separation): closed-form conflicts (head-on,
overtaking, one above the other, beyond the horizon), the pair's reciprocity, the dispersion
direction on a degenerate deployment, and both wired into the coordinator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers import separation as sep
from controllers.coordinator import SEPARATION_TURN_FACTOR, Coordinator
from controllers.coordinator_config import CoordinatorConfig
from controllers.fields import GaussianField

S = 30.0  # separation minimum, m
T_H = 8.0  # horizon, s (the Aerosonde's half turn at 25 m/s and 45 deg of bank: 8.0 s)
NORTH, SOUTH = np.array([1.0, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0])


def _pair(p_j, v_i, v_j, m_i=None, m_j=None, p_i=(0.0, 0.0, -300.0)):
    pos = np.array([p_i, p_j], dtype=float)
    vel = np.array([v_i, v_j], dtype=float)
    m = np.array(
        [
            vel[0] / np.linalg.norm(vel[0]) if m_i is None else m_i,
            vel[1] / np.linalg.norm(vel[1]) if m_j is None else m_j,
        ],
        dtype=float,
    )
    known = np.ones((2, 2), dtype=bool)
    out, active = sep.separation_directions(m, pos, vel, known, S, T_H)
    return m, out, active


def _right_of(v):
    """The horizontal unit vector to the right of a course (NED: north -> east)."""
    return np.array([-v[1], v[0], 0.0]) / math.hypot(v[0], v[1])


def test_horizon_is_a_half_turn_at_the_bank_limit():
    w = 9.80665 * math.tan(math.radians(45.0)) / 25.0
    assert sep.horizon_s(w) == pytest.approx(math.pi / w)
    assert sep.horizon_s(w) == pytest.approx(8.0, abs=0.05)
    with pytest.raises(ValueError, match="turn_rate_max_rps"):
        sep.horizon_s(0.0)


def test_head_on_both_turn_right_and_the_lower_index_climbs():
    # 300 m apart on one line at one height, closing at 50 m/s: CPA at 6 s, miss 0
    v_i, v_j = 25.0 * NORTH, 25.0 * SOUTH
    m, out, active = _pair((300.0, 0.0, -300.0), v_i, v_j)
    assert active.all()
    # each turns to its own right: i (north) toward the east, j (south) toward the west
    assert out[0] @ _right_of(v_i) > 0.2
    assert out[1] @ _right_of(v_j) > 0.2
    # the same turn sense in each one's own frame: the same amount, mirrored
    assert out[0] @ _right_of(v_i) == pytest.approx(out[1] @ _right_of(v_j))
    # the lower index climbs (up is -D), the higher descends
    assert out[0, 2] < 0.0 < out[1, 2]
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), 1.0)
    # moved apart: after a second along the new directions the predicted miss has grown
    t, d, _ = sep.conflicts(
        np.array([[0.0, 0, -300], [300.0, 0, -300]]) + out * 25.0,
        out * 25.0,
        S,
        T_H,
    )
    assert np.linalg.norm(d[0, 1]) > 1.0


def test_head_on_with_an_offset_turns_away_from_the_other():
    # j passes 25 m to i's left (west of i's track): i turns right, away; j (southbound, i
    # on its left too) turns to its right as well: each away from the other's predicted point
    v_i, v_j = 25.0 * NORTH, 25.0 * SOUTH
    m, out, active = _pair((300.0, -25.0, -300.0), v_i, v_j)
    assert active.all()
    assert out[0, 1] > 0.0  # i east
    assert out[1, 1] < 0.0  # j west: the lateral gap grows


def test_overtaking_the_overtaker_turns_right_the_overtaken_left():
    # i 40 m behind j on one track, 10 m/s faster: CPA (a collision) in 4 s
    v_i, v_j = 30.0 * NORTH, 20.0 * NORTH
    m, out, active = _pair((40.0, 0.0, -300.0), v_i, v_j)
    assert active.all()
    assert out[0, 1] > 0.0  # i, overtaking, to its right (east)
    assert out[1, 1] < 0.0  # j, overtaken, to its left (west): apart laterally
    assert out[0, 2] < 0.0 < out[1, 2]  # the lower index climbs


def test_one_above_the_other_already_separated_no_correction():
    # j 70 m above i on the same course: beyond (1 + margin) x 30 m, nothing happens, bit for bit
    v = 25.0 * NORTH
    m, out, active = _pair((0.0, 0.0, -370.0), v, v)
    assert not active.any()
    np.testing.assert_array_equal(out, m)


def test_one_above_the_other_within_the_minimum_only_a_vertical_correction():
    # j 28 m above i, the same course: 40 m would be no conflict (not closing, the margin is
    # 0), 28 m is within the minimum: a vertical correction, i down and j up, and no turn
    v = 25.0 * NORTH
    m, out, active = _pair((0.0, 0.0, -340.0), v, v)
    assert not active.any()
    m, out, active = _pair((0.0, 0.0, -328.0), v, v)
    assert active.all()
    assert out[0, 2] > 0.0 > out[1, 2]
    np.testing.assert_allclose(out[:, 1], 0.0, atol=1e-15)


def test_a_conflict_beyond_the_horizon_is_no_conflict():
    # head-on 1500 m apart at 50 m/s: collision at 30 s, far beyond T_h = 8 s (at T_h still
    # 1100 m apart): m exactly
    m, out, active = _pair((1500.0, 0.0, -300.0), 25.0 * NORTH, 25.0 * SOUTH)
    assert not active.any()
    np.testing.assert_array_equal(out, m)


def test_a_conflict_in_the_horizons_second_half_weighs_less():
    # the same geometry at CPA 5 s and 7 s: the later conflict turns less
    _, early, _ = _pair((250.0, 0.0, -300.0), 25.0 * NORTH, 25.0 * SOUTH)
    _, late, _ = _pair((350.0, 0.0, -300.0), 25.0 * NORTH, 25.0 * SOUTH)
    assert 0.0 < late[0, 1] < early[0, 1]


def test_a_direction_behind_does_not_outweigh_a_conflict():
    # head-on, each aircraft's m_i behind it and to its left (turning round into the other):
    # the conflict turns it right all the same, from its own course
    v_i, v_j = 25.0 * NORTH, 25.0 * SOUTH
    back_left_i = np.array([-0.9, -0.3, 0.0]) / math.hypot(0.9, 0.3)
    m, out, active = _pair((150.0, 0.0, -300.0), v_i, v_j, m_i=back_left_i, m_j=-back_left_i)
    assert active.all()
    assert out[0] @ _right_of(v_i) > 0.5 and out[1] @ _right_of(v_j) > 0.5
    assert out[0] @ v_i > 0.0  # ahead of the wing line: a turn right, not a reversal left


def test_predicted_paths_turn_onto_the_intent_then_fly_straight():
    w = 0.4  # rad/s
    times, path = sep.predicted_paths(
        np.zeros((1, 3)), np.array([[25.0, 0.0, -1.0]]), np.array([[0.0, 1.0, 0.0]]), w, 8.0
    )
    assert times[-1] == pytest.approx(8.0)
    # a quarter turn right at 0.4 rad/s takes 3.93 s: the arc's end is (R, R), R = V / w
    k = np.argmin(np.abs(times - math.pi / 2 / w))
    R = 25.0 / w
    np.testing.assert_allclose(path[k, 0, :2], [R, R], atol=1.5)
    # then straight east; the climb rate kept
    np.testing.assert_allclose(path[-1, 0, 0], R, atol=1.5)
    assert path[-1, 0, 1] == pytest.approx(R + 25.0 * (8.0 - math.pi / 2 / w), abs=1.5)
    assert path[-1, 0, 2] == pytest.approx(-8.0)


def _conflicts_every_pair(p, v, s, horizon, intent, rate):
    """conflicts() as first written: every pair's offsets at every predicted step."""
    t, d, g = sep.conflicts(p, v, s, horizon)  # the straight-line part
    times, path = sep.predicted_paths(p, v, intent, rate, horizon)
    rel = path[:, None, :, :] - path[:, :, None, :]
    dist2 = np.einsum("kijc,kijc->kij", rel, rel)
    kmin = np.argmin(np.nan_to_num(dist2, nan=np.inf), axis=0)
    t_i = times[kmin]
    d_i = np.take_along_axis(rel, kmin[None, :, :, None], axis=0)[0]
    w = v[None, :, :] - v[:, None, :]
    g_i = sep._weight(d_i, t_i, np.sqrt(np.einsum("ijk,ijk->ij", w, w)), s, horizon)
    g_i[np.diag_indices(len(p))] = 0.0
    turned = g_i > g
    return (np.where(turned, t_i, t), np.where(turned[:, :, None], d_i, d),
            np.where(turned, g_i, g))  # fmt: skip


@pytest.mark.parametrize("spread_m", [100.0, 1500.0])
def test_pairs_out_of_reach_are_skipped_without_changing_a_bit(spread_m):
    """conflicts() follows the predicted paths only of the pairs that can come within the
    conflict's reach inside the horizon ((|v_i| + |v_j|) T_h apart or less): the same numbers,
    bit for bit, as following every pair, in a dense deployment (every pair followed) and a
    wide one (most skipped, some in conflict). A reach without the speeds' term skips pairs
    that turn into each other and fails this."""
    rng = np.random.default_rng(7)
    n = 40
    p = rng.uniform(-spread_m, spread_m, (n, 3))
    p[:, 2] *= 0.05
    p[1] = p[0] + [200.0, -60.0, 0.0]  # a pair that turns into each other from 209 m
    v = rng.normal(size=(n, 3))
    v[:, 2] *= 0.05
    v = 25.0 * v / np.linalg.norm(v, axis=1, keepdims=True)
    v[0], v[1] = [25.0, 0.0, 0.0], [0.0, 25.0, 0.0]
    m = rng.normal(size=(n, 3))
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    m[0], m[1] = [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]  # 0 flies on north, 1 turns south into it
    horizon = sep.horizon_s(0.39)
    got = sep.conflicts(p, v, 30.0, horizon, m, 0.39)
    want = _conflicts_every_pair(p, v, 30.0, horizon, m, 0.39)
    assert got[2][0, 1] > 0.0  # the pair from 209 m is a conflict on its intended paths
    for a, b in zip(got, want, strict=True):
        assert a.tobytes() == b.tobytes()


def test_two_aircraft_turning_into_each_other_are_a_conflict_only_with_their_intent():
    # side by side 80 m apart, both northbound, each about to turn toward the other
    pos = np.array([[0.0, 0.0, -300.0], [0.0, 80.0, -300.0]])
    vel = np.array([25.0 * NORTH, 25.0 * NORTH])
    m = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    known = np.ones((2, 2), dtype=bool)
    straight, active = sep.separation_directions(m, pos, vel, known, S, T_H)
    assert not active.any()
    np.testing.assert_array_equal(straight, m)
    w = 9.80665 / 25.0
    out, active = sep.separation_directions(m, pos, vel, known, S, T_H, turn_rate_rps=w)
    assert active.all()
    # each turns less toward the other than it meant to (0 would be straight on)
    assert out[0, 1] < m[0, 1] and out[1, 1] > m[1, 1]


def test_diverging_pair_and_unknown_neighbour_no_correction():
    # 100 m apart and flying apart: nothing
    m, out, active = _pair((100.0, 0.0, -300.0), 25.0 * SOUTH, 25.0 * NORTH)
    assert not active.any()
    np.testing.assert_array_equal(out, m)
    # a head-on conflict with a neighbour it does not know of: nothing
    pos = np.array([[0.0, 0.0, -300.0], [300.0, 0.0, -300.0]])
    vel = np.array([25.0 * NORTH, 25.0 * SOUTH])
    m = np.array([NORTH, SOUTH])
    out, active = sep.separation_directions(m, pos, vel, np.eye(2, dtype=bool), S, T_H)
    assert not active.any()
    np.testing.assert_array_equal(out, m)
    # separation_m 0: off
    out, active = sep.separation_directions(m, pos, vel, np.ones((2, 2), bool), 0.0, T_H)
    assert not active.any()
    np.testing.assert_array_equal(out, m)


def test_a_non_finite_row_is_neither_corrected_nor_a_neighbour():
    pos = np.array([[0.0, 0.0, -300.0], [300.0, 0.0, -300.0], [np.nan] * 3])
    vel = np.array([25.0 * NORTH, 25.0 * SOUTH, [np.nan] * 3])
    m = np.array([NORTH, SOUTH, [np.nan] * 3])
    out, active = sep.separation_directions(m, pos, vel, np.ones((3, 3), bool), S, T_H)
    assert active.tolist() == [True, True, False]
    assert np.isnan(out[2]).all()


_coord = st.floats(-200.0, 200.0)
_speed = st.floats(-30.0, 30.0)


@settings(max_examples=40, deadline=None)
@given(
    st.tuples(_coord, _coord, st.floats(-40.0, 40.0)),
    st.tuples(_speed, _speed, st.floats(-3.0, 3.0)),
    st.tuples(_speed, _speed, st.floats(-3.0, 3.0)),
)
def test_the_pair_resolves_a_conflict_the_same_way(r, v_i, v_j):
    # reciprocity: each aircraft's correction is the other's reversed, with the same severity,
    # whatever the geometry: they never turn into each other's way
    pos = np.array([[0.0, 0.0, -300.0], np.add((0.0, 0.0, -300.0), r)])
    vel = np.array([v_i, v_j], dtype=float)
    c, severity = sep.corrections(pos, vel, np.ones((2, 2), bool), S, T_H)
    assert severity[0] == severity[1]
    np.testing.assert_allclose(c[0], -c[1], atol=1e-12)


def test_dispersion_moves_a_flat_deployment_off_its_plane_on_each_side():
    # six aircraft on a grid at one height to within +-2 m: the thinnest direction is the
    # vertical, and the heights are uncorrelated with north and east (the plane is level)
    n = 6
    pos = np.column_stack([[-100.0, 0.0, 100.0] * 2, [-100.0] * 3 + [100.0] * 3,
                           -300.0 + np.array([1.0, -2.0, 1.0, -1.0, 2.0, -1.0])])  # fmt: skip
    c = pos.mean(axis=0)
    x = pos - c
    P = x.T @ x / n
    m = np.tile(NORTH, (n, 1))
    out, active = sep.dispersion_directions(m, pos, c, P, 50.0)
    assert active.all()
    above = -x[:, 2] > 0.0  # -D is up
    assert np.all(out[above, 2] < 0.0)  # those above the plane climb
    assert np.all(out[~above, 2] > 0.0)  # those below descend
    np.testing.assert_allclose(out[:, 1], 0.0, atol=1e-12)
    # and lambda_min(P) grows when each moves along its new direction
    moved = pos + 5.0 * out
    xm = moved - moved.mean(axis=0)
    lam0 = np.linalg.eigvalsh(P)[0]
    lam1 = np.linalg.eigvalsh(xm.T @ xm / n)[0]
    assert lam1 > lam0 + 1.0


def test_dispersion_on_a_collinear_deployment_leaves_the_line():
    # four aircraft on one north-south line: the push is orthogonal to the line, and an
    # aircraft exactly on it takes a side by its index's parity
    pos = np.array([[x, 0.0, -300.0] for x in (-150.0, -50.0, 50.0, 150.0)])
    c = pos.mean(axis=0)
    P = (pos - c).T @ (pos - c) / 4
    m = np.tile(NORTH, (4, 1))
    out, active = sep.dispersion_directions(m, pos, c, P, 50.0)
    assert active.all()
    push = out - out @ NORTH[:, None] * NORTH  # the part off the line
    assert np.all(np.linalg.norm(push, axis=-1) > 0.1)
    # parity: neighbours on the list go to opposite sides
    assert np.all(np.einsum("ij,ij->i", push[:-1], push[1:]) < 0.0)


def test_dispersion_does_not_act_above_its_band():
    rng = np.random.default_rng(4)
    pos = rng.normal(0.0, 30.0, (8, 3)) + [0, 0, -300.0]  # lambda_min some hundreds of m^2
    c = pos.mean(axis=0)
    P = (pos - c).T @ (pos - c) / 8
    assert np.linalg.eigvalsh(P)[0] > 50.0 * (1 + sep.DISPERSION_BAND)
    m = np.tile(NORTH, (8, 1))
    out, active = sep.dispersion_directions(m, pos, c, P, 50.0)
    assert not active.any()
    np.testing.assert_array_equal(out, m)
    out, active = sep.dispersion_directions(m, pos, c, P, 0.0)
    assert not active.any()


def _head_on_coordinator(separation_m, min_height_m=None, height_m=300.0):
    cfg = CoordinatorConfig(
        n_aircraft=2,
        field_mode="virtual",
        field=GaussianField((5000.0, 0.0, -300.0), (800.0, 800.0, 800.0)),
        airspeed_cmd_mps=25.0,
        separation_m=separation_m,
        min_height_m=min_height_m,
    )
    c = Coordinator(cfg)
    far = np.array([[0.0, 0.0, -height_m], [900.0, 0.0, -height_m]])  # CPA in 18 s: none
    pos = np.array([[0.0, 0.0, -height_m], [300.0, 0.0, -height_m]])  # CPA in 6 s
    vel = np.array([25.0 * NORTH, 25.0 * SOUTH])
    R = np.array([np.eye(3), np.diag([-1.0, -1.0, 1.0])])
    c.report(0.0, np.arange(2), far, vel, R, np.full(2, 25.0))
    first = c.step(0.0)
    assert not first.separation_active.any()
    c.report(0.1, np.arange(2), pos, vel, R, np.full(2, 25.0))
    return cfg, c.step(0.1)


def test_coordinator_head_on_turns_both_right_at_once_past_the_rate_bound():
    cfg, off = _head_on_coordinator(0.0)
    # two aircraft: too few for an estimate, both hold their course toward each other
    np.testing.assert_allclose(off.m_d_each_ned, [NORTH, SOUTH], atol=1e-12)
    assert not off.separation_active.any()
    cfg, on = _head_on_coordinator(S)
    assert on.separation_active.all()
    assert on.m_d_each_ned[0, 1] > 0.1 and on.m_d_each_ned[1, 1] < -0.1
    # the correction is flown at once: at four times what the m_d rate bound's omega_m_max dt
    # allows (the separation term's own turn bound), in the horizontal plane
    turned = math.acos(on.m_d_each_ned[0] @ NORTH)
    assert turned == pytest.approx(SEPARATION_TURN_FACTOR * cfg.omega_m_max_rps * 0.1, rel=1e-9)
    assert on.bank_cmd_rad[0] > 0.0 and on.bank_cmd_rad[1] > 0.0  # both bank right


def test_coordinator_separation_turn_is_bounded_into_a_conflict_and_back_out_of_it():
    """The flown direction turns toward the separation term's at most 4 omega_m_max dt a step,
    reaches it, and when the conflict is gone turns back to the seeking direction at the same
    rate, then flies it exactly; the m_d rate bound's own memory is the seeking direction
    throughout."""
    cfg = CoordinatorConfig(
        n_aircraft=2, field_mode="virtual",
        field=GaussianField((5000.0, 0.0, -300.0), (800.0, 800.0, 800.0)),
        airspeed_cmd_mps=25.0, separation_m=S,
    )  # fmt: skip
    c = Coordinator(cfg)
    vel = np.array([25.0 * NORTH, 25.0 * SOUTH])
    R = np.array([np.eye(3), np.diag([-1.0, -1.0, 1.0])])
    step_max = SEPARATION_TURN_FACTOR * cfg.omega_m_max_rps * 0.1
    c.report(0.0, np.arange(2), np.array([[0.0, 0.0, -300.0], [900.0, 0.0, -300.0]]), vel, R,
             np.full(2, 25.0))  # fmt: skip
    last = c.step(0.0).m_d_each_ned[0]
    np.testing.assert_allclose(last, NORTH, atol=1e-12)
    angles, active = [], []
    for k in range(1, 40):
        t = 0.1 * k
        # 300 m apart head-on for 2 s (a conflict), then 900 m apart again (none)
        gap = 300.0 if t <= 2.0 else 900.0
        c.report(t, np.arange(2), np.array([[0.0, 0.0, -300.0], [gap, 0.0, -300.0]]), vel, R,
                 np.full(2, 25.0))  # fmt: skip
        out = c.step(t)
        m = out.m_d_each_ned[0]
        angles.append(math.acos(np.clip(m @ last, -1.0, 1.0)))
        active.append(bool(out.separation_active[0]))
        last = m
    assert all(a <= step_max * (1.0 + 1e-9) for a in angles)
    assert active[:19] == [True] * 19 and not any(active[20:])
    assert max(angles[:19]) == pytest.approx(step_max, rel=1e-9)  # into the conflict, bounded
    assert angles[20] == pytest.approx(step_max, rel=1e-9)  # and back out of it, bounded
    np.testing.assert_allclose(last, NORTH, atol=1e-12)  # then the seeking direction exactly
    assert angles[-1] == 0.0


def test_coordinator_height_floor_still_wins_over_separation():
    cfg, on = _head_on_coordinator(S, min_height_m=400.0, height_m=300.0)
    assert on.separation_active.all() and on.floor_active.all()
    # both climb at the flight-path limit, whatever the tie rule says of the higher index
    np.testing.assert_allclose(-on.m_d_each_ned[:, 2], math.sin(cfg.limits.gamma_max_rad))
    assert on.m_d_each_ned[0, 1] > 0.0 and on.m_d_each_ned[1, 1] < 0.0  # and still turn


def test_coordinator_disperses_a_flat_swarm_and_leaves_a_solid_one():
    n = 6
    xy = np.column_stack([[-150.0, 0.0, 150.0] * 2, [-150.0] * 3 + [150.0] * 3])

    def run(dz, floor):
        cfg = CoordinatorConfig(
            n_aircraft=n,
            field_mode="virtual",
            field=GaussianField((4000.0, 0.0, -300.0), (900.0, 900.0, 900.0)),
            airspeed_cmd_mps=25.0,
            dispersion_floor_m2=floor,
            rel_lambda=0.0,
        )
        c = Coordinator(cfg)
        pos = np.column_stack([xy, -300.0 + dz])
        c.report(0.0, np.arange(n), pos, np.tile(25.0 * NORTH, (n, 1)),
                 np.tile(np.eye(3), (n, 1, 1)), np.full(n, 25.0))  # fmt: skip
        return pos, c.step(0.0)

    flat = np.array([1.0, -2.0, 1.0, -1.0, 2.0, -1.0])  # level, lambda_min 2 m^2
    pos, out = run(flat, 50.0)
    assert out.lambda_min_m2 < 50.0
    assert out.dispersion_active.all()
    above = flat < 0.0  # a negative D offset is higher
    assert np.all(out.m_d_each_ned[above, 2] < out.m_d_ned[2])  # climb more than m_d asks
    assert np.all(out.m_d_each_ned[~above, 2] > out.m_d_ned[2])
    _, off = run(flat, 0.0)
    assert not off.dispersion_active.any()
    np.testing.assert_allclose(off.m_d_each_ned, np.tile(off.m_d_ned, (n, 1)))
    _, solid = run(flat * 20.0, 50.0)  # lambda_min 800 m^2
    assert not solid.dispersion_active.any()


class _ChainMesh:
    """A fixed chain 0 - 1 - ... - (n-1): each aircraft hears its list neighbours only."""

    def __init__(self, n):
        self.adj = np.eye(n, k=1, dtype=bool) | np.eye(n, k=-1, dtype=bool)

    def graph(self, t_s, pos_ned_m, nodes):
        return self.adj & nodes[:, None] & nodes[None, :]


@pytest.mark.parametrize("rounds, known", [(1, False), (4, False), (5, True), (50, True)])
def test_consensus_knows_of_the_aircraft_that_reach_it_within_the_rounds(rounds, known):
    # aircraft 0 and 5 head-on (CPA in 5 s), at the two ends of a chain of six: each reaches the
    # other only within 5 rounds, and avoids it only then
    n = 6
    cfg = CoordinatorConfig(
        n_aircraft=n,
        field_mode="virtual",
        field=GaussianField((5000.0, 0.0, -300.0), (800.0, 800.0, 800.0)),
        airspeed_cmd_mps=25.0,
        separation_m=S,
        estimator="consensus",
        consensus_rounds=rounds,
    )
    c = Coordinator(cfg, mesh=_ChainMesh(n))
    pos = np.array([[0.0, 0.0, -300.0]] + [[0.0, 400.0 * k, -300.0 - 20.0 * k] for k in
                   range(1, 5)] + [[250.0, 0.0, -300.0]])  # fmt: skip
    vel = np.array([25.0 * NORTH] * 5 + [25.0 * SOUTH])
    R = np.array([np.eye(3)] * 5 + [np.diag([-1.0, -1.0, 1.0])])
    c.report(0.0, np.arange(n), pos, vel, R, np.full(n, 25.0))
    out = c.step(0.0)
    assert out.separation_active.tolist() == [known, False, False, False, False, known]


# --- the course flown in a conflict: the fan of candidate courses (candidate_courses) ---

W_TURN = 9.80665 / 25.0  # the Aerosonde's turn rate at 45 deg of bank and 25 m/s, rad/s


def _course_deg(u):
    return math.degrees(math.atan2(u[1], u[0]))


def _miss_along(p, v, course_rad, others_p, others_v, others_m):
    """The closest one aircraft comes to the others within the horizon, flying course_rad as an
    intent while they fly theirs (the paths of predicted_paths, as the fan predicts them)."""
    intent = np.array([[math.cos(course_rad), math.sin(course_rad), 0.0]])
    _, mine = sep.predicted_paths(p[None, :], v[None, :], intent, W_TURN, T_H)
    _, theirs = sep.predicted_paths(others_p, others_v, others_m, W_TURN, T_H)
    return float(np.linalg.norm(theirs - mine, axis=-1).min())


def test_the_fan_head_on_both_turn_right_and_clear_the_minimum():
    pos = np.array([[0.0, 0.0, -300.0], [300.0, 0.0, -300.0]])
    vel = np.array([25.0 * NORTH, 25.0 * SOUTH])
    m = np.array([NORTH, SOUTH])
    chosen = np.full(2, np.nan)
    out, active = sep.separation_directions(
        m, pos, vel, np.ones((2, 2), bool), S, T_H, turn_rate_rps=W_TURN, chosen_rad=chosen
    )
    assert active.all()
    # each to its own right: i (north) east of north, j (south) west of south, mirrored
    assert out[0] @ _right_of(vel[0]) > 0.2 and out[1] @ _right_of(vel[1]) > 0.2
    assert out[0] @ _right_of(vel[0]) == pytest.approx(out[1] @ _right_of(vel[1]))
    # the course chosen is remembered, and flown along it neither is in conflict with the other
    # flying on as it meant to
    assert np.isfinite(chosen).all()
    assert _miss_along(pos[0], vel[0], chosen[0], pos[1:], vel[1:], m[1:]) >= S
    assert _miss_along(pos[1], vel[1], chosen[1], pos[:1], vel[:1], m[:1]) >= S
    assert _miss_along(pos[0], vel[0], 0.0, pos[1:], vel[1:], m[1:]) < 1.0  # straight on: met


def test_the_fan_between_two_oncoming_aircraft_clears_both():
    # i northbound between two oncoming aircraft 300 m ahead, 20 m to either side of its track
    pos = np.array([[0.0, 0.0, -300.0], [300.0, -20.0, -300.0], [300.0, 20.0, -300.0]])
    vel = np.array([25.0 * NORTH, 25.0 * SOUTH, 25.0 * SOUTH])
    m = vel / np.linalg.norm(vel, axis=-1, keepdims=True)
    assert _miss_along(pos[0], vel[0], 0.0, pos[1:], vel[1:], m[1:]) < S  # straight on
    chosen = np.full(3, np.nan)
    out, active = sep.separation_directions(
        m, pos, vel, np.ones((3, 3), bool), S, T_H, turn_rate_rps=W_TURN, chosen_rad=chosen
    )
    assert active[0]
    assert _course_deg(out[0]) > 10.0  # to its right, off the track
    assert _miss_along(pos[0], vel[0], chosen[0], pos[1:], vel[1:], m[1:]) >= S


def test_the_fan_holds_its_last_choice():
    # head-on: afresh each turns right by the least course that clears; a conflict that chose
    # a turn at the limit at the last step keeps to it (W_HOLD), rather than easing off
    pos = np.array([[0.0, 0.0, -300.0], [300.0, 0.0, -300.0]])
    vel = np.array([25.0 * NORTH, 25.0 * SOUTH])
    m = np.array([NORTH, SOUTH])
    known = np.ones((2, 2), bool)
    fresh = np.full(2, np.nan)
    sep.separation_directions(m, pos, vel, known, S, T_H, turn_rate_rps=W_TURN, chosen_rad=fresh)
    held = np.array([math.pi / 2.0, 1.5 * math.pi])  # each 90 deg to its right
    sep.separation_directions(m, pos, vel, known, S, T_H, turn_rate_rps=W_TURN, chosen_rad=held)
    # each one's course turned right from its own, deg
    right_of_course = np.degrees((np.array([fresh, held]) - [0.0, math.pi] + math.pi)
                                 % (2.0 * math.pi) - math.pi)  # fmt: skip
    assert (0.0 < right_of_course[0]).all() and (right_of_course[0] < 60.0).all()
    assert (right_of_course[1] >= 75.0).all()


def test_the_fan_leaves_rows_without_a_conflict_exactly_and_forgets_their_choice():
    pos = np.array([[0.0, 0.0, -300.0], [300.0, 0.0, -300.0], [0.0, 2000.0, -300.0]])
    vel = np.array([25.0 * NORTH, 25.0 * SOUTH, 25.0 * NORTH])
    m = np.array([NORTH, SOUTH, NORTH])
    chosen = np.array([np.nan, np.nan, 1.0])
    out, active = sep.separation_directions(
        m, pos, vel, np.ones((3, 3), bool), S, T_H, turn_rate_rps=W_TURN, chosen_rad=chosen
    )
    assert active.tolist() == [True, True, False]
    np.testing.assert_array_equal(out[2], m[2])
    assert np.isnan(chosen[2]) and np.isfinite(chosen[:2]).all()
