"""The swarm coordinator: L_sigma and m_d from reports, liveness, hold course, and a closed loop.

The closed loop flies point-mass fixed-wings (constant speed, turning by bank and load factor, the
kinematics of FACTS.md) on the coordinator's body-rate setpoints, vectorised over the swarm.
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers import attitude, so3, source_seeking, vec
from controllers import coordinator as co
from controllers import fixed_wing as fw
from controllers import path_frame as pf
from controllers.airspeed_hold import AirspeedHoldGains
from controllers.coordinator_config import CoordinatorConfig
from controllers.coordinator_output import CoordinatorOutput, SwarmStatus
from controllers.fields import GaussianField
from controllers.steering import fly_toward, turn_side_votes
from controllers.types import DEFAULT_AIRSPEED_MPS, G_MPS2, VehicleState

G = G_MPS2
V = 30.0
ALPHA = float(np.radians(6.0))


def cube(a=60.0, center=(0.0, 0.0, -1000.0)):
    s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=float)
    return np.asarray(center) + a * s


def octahedron(a=60.0, center=(0.0, 0.0, -1000.0)):
    s = np.vstack([np.eye(3), -np.eye(3)])
    return np.asarray(center) + a * s


def level_flight(n, chi=0.0, alpha=ALPHA):
    """(vel, R) for n aircraft straight and level on course chi, body pitched up by alpha."""
    Rp = so3.matrix_from_euler(0.0, 0.0, chi)
    R = Rp @ so3.matrix_from_euler(0.0, alpha, 0.0)
    return np.tile(V * Rp[:, 0], (n, 1)), np.tile(R, (n, 1, 1))


def report_all(c, t, p, v, R, sigma=np.nan):
    c.report(t, np.arange(len(p)), p, v, R, V, sigma)


# --- the swarm estimate -----------------------------------------------------------------------


@pytest.mark.parametrize("ascent", ["compensated", "paper"])
def test_the_ascent_form_is_the_configured_one(ascent):
    """A tilted flat swarm (10 aircraft, 300 m wide, 30 m deep, 6 deg off level) level with a
    source far to the north: "paper" flies L_sigma / |L_sigma|, which climbs or dives with the
    tilt; "compensated" flies source_seeking.compensated_ascent, level to within the field's
    own vertical slope (zero here)."""
    rng = np.random.default_rng(4)
    x = rng.uniform(-150.0, 150.0, (10, 3))
    x[:, 2] = rng.normal(0.0, 10.0, 10) + 0.1 * x[:, 0]
    p = x - x.mean(axis=0) + [0.0, 0.0, -450.0]
    field = GaussianField((4000.0, 0.0, -450.0), (1200.0, 1200.0, 600.0))
    c = co.Coordinator(CoordinatorConfig(10, field_mode="virtual", field=field, ascent=ascent))
    report_all(c, 0.0, p, np.tile([V, 0.0, 0.0], (10, 1)), np.tile(np.eye(3), (10, 1, 1)))
    out = c.step(0.0)
    paper = source_seeking.ascent_direction(p, field(p))
    comp = source_seeking.compensated_ascent(p - p.mean(axis=0), field(p))
    np.testing.assert_allclose(out.m_d_ned, paper if ascent == "paper" else comp, atol=1e-12)
    assert abs(paper[2]) > 0.03 and abs(comp[2]) < 0.003  # measured 2.3 and 0.01 deg


def _tilted_swarm(n, seed=7):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-150.0, 150.0, (n, 3))
    x[:, 2] = rng.normal(0.0, 10.0, n) + 0.1 * x[:, 0]
    return x - x.mean(axis=0) + [0.0, 0.0, -450.0]


@pytest.mark.parametrize(
    "n, flown", [(4, "paper"), (5, "paper"), (6, "compensated"), (10, "compensated")]
)
def test_the_coordinator_counts_the_ascent_form_it_flew(n, flown):
    """With fewer than MIN_COMPENSATED_ROBOTS aircraft in the estimate the paper's m_d is flown
    whatever `ascent` asks, and the count says so: per step, the commanded aircraft following
    m_d under the form flown (the m_d itself is the one of that form)."""
    p = _tilted_swarm(n)
    field = GaussianField((4000.0, 0.0, -450.0), (1200.0, 1200.0, 600.0))
    c = co.Coordinator(CoordinatorConfig(n, field_mode="virtual", field=field))
    v, R = np.tile([V, 0.0, 0.0], (n, 1)), np.tile(np.eye(3), (n, 1, 1))
    for k in range(3):
        report_all(c, 0.1 * k, p, v, R)
        out = c.step(0.1 * k)
        assert out.commanded.all() and not out.hold_course
        assert (out.n_compensated, out.n_paper) == ((n, 0) if flown == "compensated" else (0, n))
    assert c.ascent_counts == {"compensated": 3 * n if flown == "compensated" else 0,
                               "paper": 3 * n if flown == "paper" else 0}  # fmt: skip
    paper = source_seeking.ascent_direction(p, field(p))
    if flown == "paper":
        np.testing.assert_allclose(out.m_d_ned, paper, atol=1e-12)
    if flown == "compensated":
        comp = source_seeking.compensated_ascent(p - p.mean(axis=0), field(p))
        np.testing.assert_allclose(out.m_d_ned, comp, atol=1e-12)
        assert abs(comp[2] - paper[2]) > 1e-3  # the two forms differ here


class _CompleteMesh:
    def graph(self, t_s, pos_ned_m, nodes):
        return np.logical_and.outer(nodes, nodes) & ~np.eye(len(nodes), dtype=bool)


@pytest.mark.parametrize("n, flown", [(5, "paper"), (8, "compensated")])
def test_the_consensus_estimator_counts_what_each_aircraft_flew(n, flown):
    """Estimator "consensus": each aircraft's own m_d_i is compensated where 6 or more aircraft
    reach it (all of them, on a complete graph), the paper's otherwise."""
    p = _tilted_swarm(n)
    field = GaussianField((4000.0, 0.0, -450.0), (1200.0, 1200.0, 600.0))
    cfg = CoordinatorConfig(n, field_mode="virtual", field=field, estimator="consensus")
    c = co.Coordinator(cfg, mesh=_CompleteMesh())
    report_all(c, 0.0, p, np.tile([V, 0.0, 0.0], (n, 1)), np.tile(np.eye(3), (n, 1, 1)))
    out = c.step(0.0)
    assert out.commanded.all() and not out.hold_each.any()
    assert c.ascent_counts == {"compensated": n if flown == "compensated" else 0,
                               "paper": n if flown == "paper" else 0}  # fmt: skip


def test_holding_aircraft_count_under_no_ascent_form():
    """A degenerate (planar) deployment holds its course: no ascent form is flown or counted."""
    p = _tilted_swarm(8)
    p[:, 2] = -450.0  # flat: lambda_min(P) = 0
    field = GaussianField((4000.0, 0.0, -450.0), (1200.0, 1200.0, 600.0))
    c = co.Coordinator(CoordinatorConfig(8, field_mode="virtual", field=field))
    report_all(c, 0.0, p, np.tile([V, 0.0, 0.0], (8, 1)), np.tile(np.eye(3), (8, 1, 1)))
    out = c.step(0.0)
    assert out.status is SwarmStatus.DEGENERATE_DEPLOYMENT and out.commanded.all()
    assert (out.n_compensated, out.n_paper) == (0, 0)
    assert c.ascent_counts == {"compensated": 0, "paper": 0}


def test_an_unknown_ascent_form_is_refused_by_name():
    with pytest.raises(ValueError, match="ascent must be one of .*'gradient'"):
        CoordinatorConfig(4, ascent="gradient")


@pytest.mark.parametrize("shape", [cube, octahedron])
def test_symmetric_deployment_points_m_d_at_the_source(shape):
    p = shape()
    pc = p.mean(axis=0)
    # A source on a symmetry axis of the deployment: m_d is exactly the source direction.
    axis = np.array([1.0, 1.0, -1.0]) / np.sqrt(3.0) if shape is cube else np.array([0, 1.0, 0])
    field = GaussianField(tuple(pc + 2500.0 * axis), (1500.0, 1500.0, 1500.0))
    c = co.Coordinator(CoordinatorConfig(len(p), field_mode="virtual", field=field))
    v, R = level_flight(len(p))
    report_all(c, 0.0, p, v, R)
    out = c.step(0.0)
    assert out.status is SwarmStatus.OK and not out.hold_course
    np.testing.assert_allclose(out.centroid_ned_m, pc, atol=1e-9)
    np.testing.assert_allclose(out.m_d_ned, axis, atol=1e-12)
    np.testing.assert_allclose(out.m_d_each_ned, np.tile(axis, (len(p), 1)), atol=1e-12)
    assert out.l_sigma_norm == pytest.approx(np.linalg.norm(out.l_sigma))
    assert out.lambda_min_m2 == pytest.approx(
        float(source_seeking.lambda_min(source_seeking.covariance(p - pc))), rel=1e-12
    )
    # A generic direction: m_d is along the source within the deployment's curvature error,
    # a/s^2 * |d| = 60 * 2500 / 1500^2 ~ 0.07 -> sinh nonlinearity ~ 1e-3 relative.
    d = np.array([0.5, -0.7, 0.3])
    d /= np.linalg.norm(d)
    field2 = GaussianField(tuple(pc + 2500.0 * d), (1500.0, 1500.0, 1500.0))
    c2 = co.Coordinator(CoordinatorConfig(len(p), field_mode="virtual", field=field2))
    report_all(c2, 0.0, p, v, R)
    m = c2.step(0.0).m_d_ned
    assert np.arccos(np.clip(m @ d, -1, 1)) < 2e-3


def test_source_straight_ahead_gives_zero_rates_and_trim_thrust():
    p = cube()
    pc = p.mean(axis=0)
    field = GaussianField(tuple(pc + [3000.0, 0.0, 0.0]), (1500.0,) * 3)
    c = co.Coordinator(CoordinatorConfig(len(p), field_mode="virtual", field=field))
    v, R = level_flight(len(p))
    report_all(c, 0.0, p, v, R)
    out = c.step(0.0)
    np.testing.assert_allclose(out.m_d_ned, [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(out.rate_frd_rps, 0.0, atol=1e-12)
    np.testing.assert_allclose(out.mu_rad, 0.0, atol=1e-12)
    np.testing.assert_allclose(out.thrust, c.config.airspeed_gains.trim_thrust, atol=1e-12)
    assert np.all(out.commanded)


def test_virtual_and_measured_readings_agree():
    rng = np.random.default_rng(5)
    p = np.c_[rng.uniform(-150, 150, (7, 2)), -1000.0 + rng.uniform(-40, 40, 7)]
    field = GaussianField((2000.0, -1500.0, -1300.0), (1200.0, 1200.0, 800.0))
    R = so3.exp(rng.normal(size=(7, 3)) * 0.3)
    v = 30.0 * R[:, :, 0]
    virt = co.Coordinator(CoordinatorConfig(7, field_mode="virtual", field=field))
    meas = co.Coordinator(CoordinatorConfig(7, field_mode="measured"))
    for t in (0.0, 0.05, 0.1):
        report_all(virt, t, p, v, R)
        report_all(meas, t, p, v, R, field(p))
        a, b = virt.step(t), meas.step(t)
        for name in a.__slots__:
            x, y = getattr(a, name), getattr(b, name)
            if isinstance(x, np.ndarray):
                np.testing.assert_array_equal(x, y, err_msg=name)
        assert a.status is b.status is SwarmStatus.OK


# --- liveness ---------------------------------------------------------------------------------


def test_timeout_drops_a_silent_aircraft_and_it_rejoins_when_heard():
    p = cube()[:6]
    p[:, 2] += np.array([0, 7, -5, 3, 11, -9.0])  # keep 5 of them non-coplanar
    field = GaussianField((3000.0, 500.0, -1100.0), (1500.0,) * 3)
    c = co.Coordinator(CoordinatorConfig(6, field_mode="virtual", field=field))
    v, R = level_flight(6)
    events = {}
    for k in range(32):  # 8 s at 4 Hz (exact binary times); aircraft 5 silent for t in [1, 5)
        t = 0.25 * k
        heard = np.arange(6) if not (1.0 <= t < 5.0) else np.arange(5)
        c.report(t, heard, p[heard], v[heard], R[heard], V)
        out = c.step(t)
        events[t] = (out.joined, out.left, bool(out.live[5]), bool(out.commanded[5]))
    assert events[0.0][0] == (0, 1, 2, 3, 4, 5)
    # last heard at 0.75 s: commanded until 1.75 s (command_timeout 1 s), live until 2.75 s
    assert events[1.75][3] and not events[2.0][3]
    assert events[2.75][2] and not events[3.0][2]
    assert events[3.0][1] == (5,)
    assert all(e[1] == () for t, e in events.items() if t != 3.0)
    assert all(e[0] == () for t, e in events.items() if t not in (0.0, 5.0))
    assert events[5.0][0] == (5,) and events[5.0][2] and events[5.0][3]
    out = c.step(7.75)
    assert out.n_live == 6 and out.status is SwarmStatus.OK


def test_while_out_of_the_estimate_the_swarm_uses_only_the_others():
    p = cube()
    field = GaussianField((3000.0, 500.0, -1100.0), (1500.0,) * 3)
    cfg = CoordinatorConfig(8, field_mode="virtual", field=field)
    c = co.Coordinator(cfg)
    v, R = level_flight(8)
    report_all(c, 0.0, p, v, R)
    c.report(3.0, np.arange(7), p[:7], v[:7], R[:7], V)
    out = c.step(3.0)
    assert list(out.in_estimate) == [True] * 7 + [False]
    want = source_seeking.l_sigma(p[:7], field(p[:7]))
    np.testing.assert_allclose(out.l_sigma, want, rtol=1e-12)
    np.testing.assert_allclose(out.centroid_ned_m, p[:7].mean(axis=0), atol=1e-9)
    assert not out.commanded[7]
    assert np.all(np.isfinite(out.rate_frd_rps[7])) and np.all(out.rate_frd_rps[7] == 0.0)


def test_non_finite_or_stale_states_never_produce_a_setpoint():
    p = cube()
    field = GaussianField((3000.0, 500.0, -1100.0), (1500.0,) * 3)
    c = co.Coordinator(CoordinatorConfig(9, field_mode="virtual", field=field))
    v, R = level_flight(8)
    c.report(0.0, np.arange(8), p, v, R, V)  # aircraft 8 never heard
    out = c.step(0.0)
    assert not out.commanded[8] and not out.live[8]
    bad_v = v.copy()
    bad_v[2] = np.nan
    bad_R = R.copy()
    bad_R[3, 0, 0] = np.inf
    c.report(0.1, np.arange(8), p, np.where(np.arange(8)[:, None] == 3, v, bad_v), bad_R, V)
    out = c.step(0.1)
    assert c.rejected_reports == 2
    assert list(np.flatnonzero(~out.commanded)) == [2, 3, 8]
    assert out.live[2] and out.live[3]  # their last finite states are 0.1 s old: still estimated
    for name in ("rate_frd_rps", "thrust", "quat_wxyz", "roll_cmd_rad", "pitch_cmd_rad"):
        assert np.all(np.isfinite(getattr(out, name))), name
    c.report(0.2, np.arange(8), p, v, R, V)
    assert np.all(c.step(0.2).commanded[:8])


# --- hold course ------------------------------------------------------------------------------


def test_degenerate_deployment_holds_course():
    rng = np.random.default_rng(2)
    p = np.c_[rng.uniform(-150, 150, (6, 2)), np.full(6, -1000.0)]  # one altitude: planar
    field = GaussianField((3000.0, 3000.0, -1200.0), (1500.0,) * 3)
    c = co.Coordinator(CoordinatorConfig(6, field_mode="virtual", field=field))
    chi = np.radians(20.0)
    banks = np.radians([0.0, 0.0, 20.0, -30.0, 0.0, 0.0])
    Rp = so3.matrix_from_euler(banks, np.radians([0, 3.0, 0, 0, -4.0, 0]), np.full(6, chi))
    R = Rp @ so3.matrix_from_euler(0.0, np.radians(6.0), 0.0)
    c.report(0.0, np.arange(6), p, V * Rp[:, :, 0], R, V)
    out = c.step(0.0)
    assert out.status is SwarmStatus.DEGENERATE_DEPLOYMENT and out.hold_course
    assert out.lambda_min_m2 < 1e-6 and np.all(np.isnan(out.m_d_ned))
    np.testing.assert_allclose(
        out.m_d_each_ned, np.tile([np.cos(chi), np.sin(chi), 0.0], (6, 1)), atol=1e-12
    )
    # no turn: straight and level aircraft get nothing; banked ones roll out, not turn further
    np.testing.assert_allclose(out.rate_frd_rps[[0, 5]], 0.0, atol=1e-12)
    np.testing.assert_allclose(out.bank_cmd_rad, 0.0, atol=1e-12)
    assert out.fixed_wing.roll_rate_rps[2] < 0.0 < out.fixed_wing.roll_rate_rps[3]
    # climbing / descending ones are brought level
    assert out.fixed_wing.gamma_cmd_rad[1] < np.radians(3.0)
    assert out.fixed_wing.gamma_cmd_rad[4] > np.radians(-4.0)
    assert np.all(out.commanded)


def test_too_few_live_and_no_ascent_direction_hold_course():
    p = cube()
    v, R = level_flight(8)
    c = co.Coordinator(CoordinatorConfig(8, field_mode="measured"))
    c.report(0.0, np.arange(3), p[:3], v[:3], R[:3], V, [1.0, 2.0, 3.0])
    out = c.step(0.0)
    assert out.status is SwarmStatus.TOO_FEW_LIVE and out.hold_course
    assert out.n_estimate == 3 and np.all(np.isfinite(out.centroid_ned_m))
    np.testing.assert_allclose(out.rate_frd_rps, 0.0, atol=1e-12)
    c.report(0.1, np.arange(8), p, v, R, V, np.full(8, 0.7))  # equal readings: no gradient
    out = c.step(0.1)
    assert out.status is SwarmStatus.NO_ASCENT_DIRECTION and out.hold_course
    c.report(0.2, np.arange(8), p, v, R, V, np.full(8, np.nan))  # no readings at all
    out = c.step(0.2)
    assert out.status is SwarmStatus.TOO_FEW_LIVE and out.n_estimate == 0
    assert np.all(np.isnan(out.centroid_ned_m)) and np.all(out.commanded)


# --- gains ------------------------------------------------------------------------------------


def test_gains_from_prop_2_and_3():
    p = cube()
    field = GaussianField((3000.0, 500.0, -1100.0), (1500.0,) * 3)
    cfg = CoordinatorConfig(8, field_mode="virtual", field=field)
    lim = cfg.limits
    omega_m = G * np.tan(lim.phi_max_rad) / V
    assert cfg.omega_m_max_rps == pytest.approx(omega_m)
    assert cfg.gain == pytest.approx(np.sqrt(2.0) * omega_m / 0.4)
    c = co.Coordinator(cfg)
    v, R = level_flight(8)
    c.report(0.0, np.arange(3), p[:3], v[:3], R[:3], V)
    out = c.step(0.0)
    assert np.isnan(out.k2) and out.k_w == pytest.approx(cfg.gain)
    report_all(c, 0.1, p, v, R)
    out = c.step(0.1)
    k2, D0, lam0 = attitude.gain_k2(V, p - p.mean(axis=0))
    assert (out.k2, out.D0_m, out.lambda_min_P0_m2) == pytest.approx((k2, D0, lam0))
    assert D0 == pytest.approx(60.0 * np.sqrt(3.0)) and lam0 == pytest.approx(3600.0)
    report_all(c, 0.2, p + 50.0, v, R)
    assert c.step(0.2).k2 == pytest.approx(k2)  # taken once, at t0
    assert CoordinatorConfig(8, k_w=2.5).gain == 2.5


def test_k2_report_is_none_until_prop_3_is_computed_then_fixed():
    p = cube()
    field = GaussianField((3000.0, 500.0, -1100.0), (1500.0,) * 3)
    c = co.Coordinator(CoordinatorConfig(8, field_mode="virtual", field=field))
    assert c.k2_report is None
    v, R = level_flight(8)
    c.report(0.0, np.arange(3), p[:3], v[:3], R[:3], V)
    c.step(0.0)
    assert c.k2_report is None  # too few aircraft: no usable deployment yet
    report_all(c, 0.1, p, v, R)
    out = c.step(0.1)
    assert c.k2_report == (out.k2, out.D0_m, out.lambda_min_P0_m2)
    assert c.k2_report == pytest.approx(attitude.gain_k2(V, p - p.mean(axis=0)))
    assert all(type(x) is float for x in c.k2_report)
    report_all(c, 0.2, p + 50.0, v, R)
    c.step(0.2)
    assert c.k2_report == (out.k2, out.D0_m, out.lambda_min_P0_m2)  # taken once, at t0


def test_default_commanded_airspeed_is_the_project_default():
    assert CoordinatorConfig(4).airspeed_cmd_mps == DEFAULT_AIRSPEED_MPS == 30.0


def test_config_errors_name_the_value():
    with pytest.raises(ValueError, match="virtual"):
        CoordinatorConfig(4, field_mode="virtual")
    with pytest.raises(ValueError, match="field_mode"):
        CoordinatorConfig(4, field_mode="guess")
    with pytest.raises(ValueError, match="min_live"):
        CoordinatorConfig(4, min_live=3)
    with pytest.raises(ValueError, match="command_timeout_s"):
        CoordinatorConfig(4, command_timeout_s=3.0)
    with pytest.raises(ValueError, match="mu_star"):
        CoordinatorConfig(4, mu_star_rad=0.0)
    c = co.Coordinator(CoordinatorConfig(4))
    with pytest.raises(ValueError, match="outside 0..3"):
        c.report(0.0, 4, np.zeros(3), np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match=r"aircraft \[0, 1\]"):
        c.report(0.0, np.arange(2), np.zeros(3), np.zeros(3), np.eye(3))


# --- batches ----------------------------------------------------------------------------------


def test_fly_toward_batched_equals_looped():
    rng = np.random.default_rng(8)
    n = 7
    R = so3.exp(rng.normal(size=(n, 3)))
    v = 30.0 * so3.exp(rng.normal(size=(n, 3)) * 0.2)[:, :, 0]
    m = rng.normal(size=(n, 3))
    m /= np.linalg.norm(m, axis=-1, keepdims=True)
    m[2] = [0.0, 0.0, -1.0]  # straight up
    k = 0.97
    batch = fly_toward(m, v, R, k, omega_dk_x_rps=0.3)
    for i in range(n):
        one = fly_toward(m[i], v[i], R[i], k, omega_dk_x_rps=0.3)
        for name in ("R_ned_path", "R_d", "omega_rps", "mu_rad", "delta_rad"):
            np.testing.assert_allclose(getattr(batch, name)[i], getattr(one, name), atol=1e-12)
        np.testing.assert_allclose(
            batch.command.rate_frd_rps[i], one.command.rate_frd_rps, atol=1e-12
        )


@pytest.mark.parametrize("turn", fw.TURN_MODES)
@pytest.mark.parametrize("desired_roll", ["aircraft", "level"])
def test_options_reach_the_conversion(turn, desired_roll):
    rng = np.random.default_rng(3)
    p = cube() + rng.normal(size=(8, 3))
    field = GaussianField((-2000.0, 1500.0, -1300.0), (1200.0,) * 3)
    # no climb reserve: the thrust margin's bound stays above gamma_max, so the conversion flies
    # the limits alone, as `want` below
    cfg = CoordinatorConfig(
        8, field_mode="virtual", field=field, turn=turn, desired_roll=desired_roll,
        airspeed_gains=AirspeedHoldGains(climb_reserve=0.0),
    )  # fmt: skip
    c = co.Coordinator(cfg)
    Rp = so3.matrix_from_euler(rng.uniform(-0.5, 0.5, 8), rng.uniform(-0.05, 0.05, 8), 0.3)
    R = Rp @ so3.matrix_from_euler(0.0, ALPHA, 0.0)
    report_all(c, 0.0, p, V * Rp[:, :, 0], R)
    out = c.step(0.0)
    np.testing.assert_allclose(pf.path_frame(V * Rp[:, :, 0], R), Rp, atol=1e-12)
    R_d = pf.desired_path_attitude(np.tile(out.m_d_ned, (8, 1)), Rp, roll=desired_roll)
    np.testing.assert_allclose(out.R_d, R_d, atol=1e-12)
    omega = attitude.omega_control(Rp, R_d, cfg.gain)
    np.testing.assert_allclose(out.omega_rps, omega, atol=1e-12)
    want = fw.rate_setpoint(omega, V * Rp[:, :, 0], R, cfg.limits, turn=turn)
    np.testing.assert_allclose(out.rate_frd_rps, want.rate_frd_rps, atol=1e-12)
    np.testing.assert_allclose(out.quat_wxyz, want.quat_wxyz, atol=1e-12)
    mu, delta = attitude.alignment_errors(Rp, R_d)
    np.testing.assert_allclose(out.mu_rad, mu, atol=1e-12)
    np.testing.assert_allclose(out.delta_rad, delta, atol=1e-12)


def test_batch_reports_equal_single_reports():
    rng = np.random.default_rng(9)
    p = np.c_[rng.uniform(-150, 150, (6, 2)), -1000.0 + rng.uniform(-40, 40, 6)]
    R = so3.exp(rng.normal(size=(6, 3)) * 0.3)
    v = 30.0 * R[:, :, 0]
    field = GaussianField((2000.0, -1500.0, -1300.0), (1200.0,) * 3)
    a = co.Coordinator(CoordinatorConfig(6, field_mode="virtual", field=field))
    b = co.Coordinator(CoordinatorConfig(6, field_mode="virtual", field=field))
    for t in (0.0, 0.05):
        a.report(t, np.arange(6), p, v, R, V)
        for i in range(6):
            b.report_state(i, VehicleState(t, p[i], v[i], R[i], np.zeros(3), V))
        oa, ob = a.step(t), b.step(t)
        for name in oa.__slots__:
            x = getattr(oa, name)
            if isinstance(x, np.ndarray):
                np.testing.assert_array_equal(x, getattr(ob, name), err_msg=name)


# --- closed loop ------------------------------------------------------------------------------


def ring(n, r=150.0, dz=40.0, down=-1000.0):
    a = 2.0 * np.pi * np.arange(n) / n
    return np.c_[r * np.cos(a), r * np.sin(a), down + dz * (-1.0) ** np.arange(n)]


def fly_point_masses(p, source, t_end_s, dt_s=0.1, chi0=0.0):
    """Point-mass fixed-wings at constant speed on the coordinator's body-rate setpoints.

    State per aircraft: position, course chi, flight-path angle gamma, path bank phi; the body is
    the path frame pitched up by a fixed alpha. From the commanded body rates (after their limits)
    the aircraft takes its roll about x_P and its pitch rate about y_P, which sets the load factor
    n = (V Omega.y_P + g cos(gamma) cos(phi)) / g; then (FACTS.md) chi_dot = g n sin(phi) /
    (V cos(gamma)), gamma_dot = (g / V)(n cos(phi) - cos(gamma)), and phi follows the roll rate.
    """
    n_ac = len(p)
    field = GaussianField(tuple(source), (1500.0, 1500.0, 1500.0))
    cfg = CoordinatorConfig(n_ac, airspeed_cmd_mps=V, field_mode="virtual", field=field)
    lim = cfg.limits
    c = co.Coordinator(cfg)
    Ry = so3.matrix_from_euler(0.0, np.radians(6.0), 0.0)
    chi, gam, phi = np.full(n_ac, chi0), np.zeros(n_ac), np.zeros(n_ac)
    rec = {"dist": [], "phi": [], "n": [], "gamma": [], "rate": [], "status": set()}
    for k in range(int(round(t_end_s / dt_s))):
        t = k * dt_s
        Rp = so3.matrix_from_euler(phi, gam, chi)
        R = Rp @ Ry
        v = V * Rp[:, :, 0]
        c.report(t, np.arange(n_ac), p, v, R, V)
        out = c.step(t)
        Om = np.einsum("nij,nj->ni", R, out.rate_frd_rps)
        n_load = (V * np.sum(Om * Rp[:, :, 1], -1) + G * np.cos(gam) * np.cos(phi)) / G
        chi_dot = G * n_load * np.sin(phi) / (V * np.cos(gam))
        gam_dot = (G / V) * (n_load * np.cos(phi) - np.cos(gam))
        phi_dot = np.sum(Om * Rp[:, :, 0], -1) + chi_dot * np.sin(gam)
        rec["dist"].append(np.linalg.norm(out.centroid_ned_m - source))
        rec["phi"].append(np.max(np.abs(phi)))
        rec["n"].append((np.min(n_load), np.max(n_load)))
        rec["gamma"].append(np.max(np.abs(gam)))
        rec["rate"].append(np.max(np.abs(out.rate_frd_rps) / np.asarray(lim.max_rate_frd_rps)))
        rec["status"].add(out.status)
        p = p + dt_s * v
        chi, gam, phi = chi + dt_s * chi_dot, gam + dt_s * gam_dot, phi + dt_s * phi_dot
    return rec, lim


@pytest.mark.parametrize(
    "n_ac, source, chi0",
    [(6, (2500.0, 1500.0, -1200.0), 0.0), (9, (-2000.0, 2500.0, -850.0), 0.0)],
)
def test_closed_loop_point_masses_reach_a_source_within_the_limits(n_ac, source, chi0):
    p0 = ring(n_ac)
    source = np.asarray(source)
    d0 = np.linalg.norm(p0.mean(axis=0) - source)
    assert d0 > 2500.0
    rec, lim = fly_point_masses(p0, source, t_end_s=250.0, chi0=chi0)
    dist = np.array(rec["dist"])
    assert rec["status"] == {SwarmStatus.OK}
    assert dist.min() < 100.0  # from about 3 km
    assert dist[-500:].max() < 400.0  # and it stays around the source (orbiting)
    n = np.array(rec["n"])
    assert max(rec["phi"]) <= lim.phi_max_rad + 1e-9
    assert n[:, 0].min() >= lim.n_min - 1e-9 and n[:, 1].max() <= lim.n_max + 1e-9
    assert max(rec["gamma"]) <= lim.gamma_max_rad + 1e-9
    assert max(rec["rate"]) <= 1.0


@pytest.mark.parametrize("n_bad", [0, 1])
def test_without_the_attitude_form_everything_else_is_the_same(n_bad):
    p = cube()
    field = GaussianField((500.0, 3000.0, -1300.0), (1500.0,) * 3)  # a turn and a climb
    cs = [
        co.Coordinator(
            CoordinatorConfig(len(p), field_mode="virtual", field=field, attitude_form=form)
        )
        for form in (True, False)
    ]
    v, R = level_flight(len(p), chi=0.3)
    v = v.copy()
    v[:n_bad] = np.nan
    outs = []
    for c in cs:
        report_all(c, 0.0, p, level_flight(len(p), chi=0.3)[0], R)
        c.step(0.0)
        report_all(c, 0.1, p, v, R)
        outs.append(c.step(0.1))
    full, rates_only = outs
    assert np.all(np.isfinite(full.quat_wxyz))
    for name in ("quat_wxyz", "roll_cmd_rad", "pitch_cmd_rad"):
        got = getattr(rates_only, name)
        assert np.all(np.isnan(got[rates_only.commanded])), name
        assert np.all(np.isfinite(got[~rates_only.commanded])), name
    assert rates_only.commanded.sum() == len(p) - n_bad
    skip = {"quat_wxyz", "roll_cmd_rad", "pitch_cmd_rad", "fixed_wing"}
    for name in CoordinatorOutput.__slots__:
        if name in skip:
            continue
        a, b = getattr(full, name), getattr(rates_only, name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=name)
        else:
            assert a == b or (a != a and b != b), name
    assert np.any(full.rate_frd_rps[full.commanded] != 0.0)


def test_nan_to_num_equals_numpys():
    """The coordinator's nan_to_num gives numpy's values: the array itself when all is finite,
    numpy's replacements (NaN -> the fill, +-inf -> the largest floats) otherwise."""
    rng = np.random.default_rng(3)
    finite = rng.normal(size=7)
    assert vec.nan_to_num(finite, nan=1.0) is finite
    for special in (np.nan, np.inf, -np.inf):
        x = finite.copy()
        x[2] = special
        for fill in (1.0, np.inf, 30.0):
            assert np.array_equal(vec.nan_to_num(x, nan=fill), np.nan_to_num(x, nan=fill))
    huge = np.full(4, 1e308)  # finite, with an overflowing sum
    assert np.array_equal(vec.nan_to_num(huge, nan=1.0), huge)


def test_turn_side_votes_is_the_down_part_of_numpys_cross():
    """x_N m_E - x_E m_N, the bits of np.cross(x, m)[..., 2], non-finite rows included."""
    rng = np.random.default_rng(8)
    x, m = rng.normal(size=(2, 40, 3))
    x[3, 0], m[5, 1], x[7, 1], m[9, 0] = np.nan, np.inf, -np.inf, np.nan
    x[11], m[11] = 0.0, -0.0
    with np.errstate(invalid="ignore"):
        want = np.cross(x, m)[..., 2]
        got = turn_side_votes(x, m)
    assert got.tobytes() == want.tobytes()
    assert turn_side_votes(np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])) == 1.0


@pytest.mark.parametrize("spoil", ["nan_m", "zero_m", "inf_velocity", "huge_velocity"])
def test_fly_toward_good_rows_are_the_same_bits_with_or_without_a_bad_row(spoil):
    """fly_toward reads a batch's finiteness off one sum; a bad row (non-finite, a zero m_d, or
    finite with a sum that overflows) sends it the row-wise way, and the good rows' results
    are the same bits either way."""
    rng = np.random.default_rng(23)
    n = 7
    R = so3.matrix_from_euler(rng.uniform(-0.5, 0.5, n), rng.uniform(-0.1, 0.1, n),
                              rng.uniform(-3, 3, n))  # fmt: skip
    v = R[:, :, 0] * rng.uniform(20.0, 30.0, (n, 1))
    m = rng.normal(size=(n, 3))
    m /= np.linalg.norm(m, axis=-1, keepdims=True)
    wind = rng.normal(scale=3.0, size=(n, 3))

    def call(k):
        return fly_toward(m[:k], v[:k], R[:k], 0.9, wind_ned_mps=wind[:k],
                             airspeed_mps=np.full(k, 25.0), turn_side=None)  # fmt: skip

    good = call(6)
    if spoil == "nan_m":
        m[6, 0] = np.nan
    elif spoil == "zero_m":
        m[6] = 0.0
    elif spoil == "inf_velocity":
        v[6, 2] = -np.inf
    else:
        v[6] = [1e308, 1e308, 0.0]
    with np.errstate(all="ignore"):
        mixed = call(7)
    for name in ("R_ned_path", "R_d", "omega_rps", "mu_rad", "delta_rad"):
        assert getattr(good, name).tobytes() == getattr(mixed, name)[:6].tobytes(), name
    for name in good.command.__slots__:
        a, b = getattr(good.command, name), getattr(mixed.command, name)
        assert a.tobytes() == b[:6].tobytes(), name
    assert not mixed.command.valid[6]
