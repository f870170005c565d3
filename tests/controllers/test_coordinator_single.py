"""Coordinator: reports of one aircraft at a time record exactly what a batch report records."""

from __future__ import annotations

import numpy as np

from controllers import coordinator as co
from controllers import so3


def _swarm(n: int, seed: int = 4):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-150.0, 150.0, (n, 3)) + np.array([0.0, 0.0, -300.0])
    R = so3.exp(rng.normal(scale=0.3, size=(n, 3)))
    v = 30.0 * R[:, :, 0] + rng.normal(size=(n, 3))
    return p, v, R, 30.0 + rng.normal(size=n), rng.uniform(0.1, 0.9, n)


def _outputs_equal(a: co.CoordinatorOutput, b: co.CoordinatorOutput) -> None:
    for name in ("rate_frd_rps", "thrust", "quat_wxyz", "mu_rad", "delta_rad", "m_d_ned",
                 "centroid_ned_m", "live", "commanded", "sigma"):  # fmt: skip
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name


def test_single_reports_equal_a_batch_report_bitwise():
    n = 9
    p, v, R, V, s = _swarm(n)
    one, batch = co.Coordinator(co.CoordinatorConfig(n)), co.Coordinator(co.CoordinatorConfig(n))
    for t in (0.0, 0.05, 0.1):
        for i in range(n):
            one.report(t, i, p[i], v[i], R[i], float(V[i]), float(s[i]))
        batch.report(t, np.arange(n), p, v, R, V, s)
        _outputs_equal(one.step(t), batch.step(t))
        p = p + 0.05 * v


def test_single_report_edge_cases_take_the_batch_rules():
    n = 5
    p, v, R, V, s = _swarm(n)
    c = co.Coordinator(co.CoordinatorConfig(n))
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
