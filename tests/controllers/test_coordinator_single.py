"""Coordinator: reports of one aircraft at a time record exactly what a batch report records."""

from __future__ import annotations

import numpy as np

from controllers import coordinator as co
from controllers import so3
from controllers.coordinator_config import CoordinatorConfig
from controllers.coordinator_output import CoordinatorOutput


def _swarm(n: int, seed: int = 4):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-150.0, 150.0, (n, 3)) + np.array([0.0, 0.0, -300.0])
    R = so3.exp(rng.normal(scale=0.3, size=(n, 3)))
    v = 30.0 * R[:, :, 0] + rng.normal(size=(n, 3))
    return p, v, R, 30.0 + rng.normal(size=n), rng.uniform(0.1, 0.9, n)


def _outputs_equal(a: CoordinatorOutput, b: CoordinatorOutput) -> None:
    for name in ("rate_frd_rps", "thrust", "quat_wxyz", "mu_rad", "delta_rad", "m_d_ned",
                 "centroid_ned_m", "live", "commanded", "sigma"):  # fmt: skip
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name


def test_single_reports_equal_a_batch_report_bitwise():
    n = 9
    p, v, R, V, s = _swarm(n)
    one, batch = co.Coordinator(CoordinatorConfig(n)), co.Coordinator(CoordinatorConfig(n))
    for t in (0.0, 0.05, 0.1):
        for i in range(n):
            one.report(t, i, p[i], v[i], R[i], float(V[i]), float(s[i]))
        batch.report(t, np.arange(n), p, v, R, V, s)
        _outputs_equal(one.step(t), batch.step(t))
        p = p + 0.05 * v


def test_single_report_edge_cases_take_the_batch_rules():
    n = 5
    p, v, R, V, s = _swarm(n)
    c = co.Coordinator(CoordinatorConfig(n))
    c.report(1.0, np.int64(2), p[2], v[2], R[2], np.float64(V[2]), float(s[2]))
    assert c.last_heard_t_s[2] == 1.0
    c.report(0.5, 2, p[2], v[2], R[2], float(V[2]), float(s[2]))  # older: time kept
    assert c.last_heard_t_s[2] == 1.0
    bad = v[3].copy()
    bad[1] = np.nan
    c.report(1.0, 3, p[3], bad, R[3])
    assert c.rejected_reports == 1 and c.last_heard_t_s[3] == -np.inf
    huge = np.full(3, 1e308)  # finite, with an overflowing sum
    c.report(1.0, 4, huge, huge, R[4])
    assert c.rejected_reports == 1 and c.last_heard_t_s[4] == 1.0
    c.report(1.0, 0, p[0].tolist(), tuple(v[0]), R[0].tolist(), 30, 1)  # sequences and ints
    assert c.last_heard_t_s[0] == 1.0


def test_all_finite_batch_records_what_the_row_by_row_rules_record():
    """A batch whose rows are all finite is recorded at once; one with a non-finite row (or an
    overflowing sum) row by row: both record the same numbers and times for every good row."""
    n = 6
    p, v, R, V, s = _swarm(n)
    w = np.tile([2.0, -1.0, 0.0], (n, 1))
    fast, masked = co.Coordinator(CoordinatorConfig(n)), co.Coordinator(CoordinatorConfig(n))
    idx = np.array([4, 0, 2, 5, 1, 3])  # any order
    fast.report(1.0, idx, p[idx], v[idx], R[idx], V[idx], s[idx], wind_ned_mps=w)
    bad_p = p[idx].copy()
    bad_p[2, 0] = np.inf  # row 2 (aircraft 2) is refused; the others take the masked way
    masked.report(1.0, idx, bad_p, v[idx], R[idx], V[idx], s[idx], wind_ned_mps=w)
    masked.report(1.0, np.array([2]), p[[2]], v[[2]], R[[2]], V[[2]], s[[2]], wind_ned_mps=w[:1])
    assert masked.rejected_reports == 1 and fast.rejected_reports == 0
    for name in ("_pos", "_vel", "_R", "_airspeed", "_sigma", "_wind", "_heard_t_s"):
        assert np.array_equal(getattr(fast, name), getattr(masked, name)), name
    assert not fast._latest_bad.any() and not masked._latest_bad.any()
    _outputs_equal(fast.step(1.0), masked.step(1.0))
    huge = np.full((n, 3), 1e308)  # finite, with an overflowing sum: the masked way, recorded
    fast.report(2.0, np.arange(n), huge, huge, R)
    assert fast.rejected_reports == 0 and np.all(fast.last_heard_t_s == 2.0)
