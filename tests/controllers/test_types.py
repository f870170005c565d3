"""controllers/types.py: VehicleState.is_finite, fast path and element-wise fallback."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.types import VehicleState


def _state(**kw) -> VehicleState:
    base = dict(
        t_s=0.0,
        pos_ned_m=(1.0, 2.0, -300.0),
        vel_ned_mps=(30.0, 0.0, 0.0),
        R_ned_frd=np.eye(3),
        rate_frd_rps=(0.0, 0.1, 0.0),
        airspeed_mps=30.0,
    )
    base.update(kw)
    return VehicleState(**base)


def test_finite_state_is_finite_even_when_its_sum_overflows():
    assert _state().is_finite()
    huge = _state(pos_ned_m=(1e308, 1e308, 1e308), vel_ned_mps=(1e308, 0.0, 0.0))
    assert huge.is_finite()  # the sum overflows: the element-wise check decides


@pytest.mark.parametrize(
    "field", ["pos_ned_m", "vel_ned_mps", "rate_frd_rps", "R_ned_frd", "airspeed_mps"]
)
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_any_non_finite_part_makes_the_state_non_finite(field, bad):
    st = _state()
    value = getattr(st, field)
    if field == "airspeed_mps":
        value = bad
    else:
        value = np.array(value, dtype=float)
        value.flat[-1] = bad
    assert not _state(**{field: value}).is_finite()


def test_opposite_infinities_do_not_cancel():
    assert not _state(pos_ned_m=(np.inf, -np.inf, 0.0)).is_finite()


def test_attitude_target_is_finite_fast_path_and_fallback():
    from controllers.types import AttitudeTarget

    assert AttitudeTarget(rate_frd_rps=(0.1, 0.0, -0.2), thrust=0.5).is_finite()
    assert AttitudeTarget().is_finite()
    assert AttitudeTarget(quat_wxyz=(1e308, 1e308, 0.0, 0.0), thrust=1e308).is_finite()
    assert not AttitudeTarget(rate_frd_rps=(np.inf, -np.inf, 0.0)).is_finite()
    assert not AttitudeTarget(quat_wxyz=(1.0, 0.0, np.nan, 0.0)).is_finite()
    assert not AttitudeTarget(rate_frd_rps=(0.0, 0.0, 0.0), thrust=np.nan).is_finite()
