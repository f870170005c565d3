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


def _same_state(a: VehicleState, b: VehicleState) -> None:
    """Field by field: the same type, the same bits, read-only owned float64 arrays."""
    from dataclasses import fields

    assert type(a) is type(b) is VehicleState
    for f in fields(VehicleState):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(y, np.ndarray):
            assert isinstance(x, np.ndarray)
            assert (x.dtype, x.shape, x.tobytes()) == (y.dtype, y.shape, y.tobytes()), f.name
            assert not x.flags.writeable and not y.flags.writeable, f.name
            assert x.flags.owndata and x.flags.c_contiguous, f.name
        else:
            assert type(x) is type(y), f.name
            assert repr(x) == repr(y), f.name  # (NaN == NaN is False; its repr is not)


def test_trusted_state_is_the_checked_one():
    values = dict(
        t_s=1.25,
        pos_ned_m=(12.5, -3.0, -300.0),
        vel_ned_mps=(29.5, -0.0, 1e-310),
        R_ned_frd=((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
        rate_frd_rps=(0.01, -0.2, 0.3),
        airspeed_mps=30.0,
        lat_deg=47.4,
        lon_deg=8.5,
        alt_msl_m=788.0,
        alpha_rad=0.05,
        beta_rad=-0.001,
        load_factor=1.0,
        h_agl_m=float("nan"),
        throttle=0.6,
    )
    checked = VehicleState(**values)
    arrays = {
        k: np.array(values[k]) for k in ("pos_ned_m", "vel_ned_mps", "R_ned_frd", "rate_frd_rps")
    }
    trusted = VehicleState.trusted(**{**values, **arrays})
    _same_state(trusted, checked)
    for k, arr in arrays.items():  # taken over (made read-only), not copied
        assert getattr(trusted, k) is arr
    assert repr(trusted) == repr(checked)
    assert trusted.is_finite() and checked.is_finite()


def test_trusted_state_is_frozen_and_takes_every_field():
    arrays = [np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3)]
    st = VehicleState.trusted(
        t_s=0.0, pos_ned_m=arrays[0], vel_ned_mps=arrays[1], R_ned_frd=arrays[2],
        rate_frd_rps=arrays[3], airspeed_mps=30.0, lat_deg=0.0, lon_deg=0.0, alt_msl_m=0.0,
        alpha_rad=0.0, beta_rad=0.0, load_factor=1.0, h_agl_m=100.0, throttle=0.5,
    )  # fmt: skip
    from dataclasses import FrozenInstanceError

    with pytest.raises(FrozenInstanceError):
        st.t_s = 1.0
    with pytest.raises(ValueError, match="read-only"):
        st.pos_ned_m[0] = 1.0
    with pytest.raises(TypeError):
        VehicleState.trusted(t_s=0.0, pos_ned_m=np.zeros(3))  # no defaults: every field given


@pytest.mark.parametrize(
    "rates, quat, thrust",
    [
        ((0.5, -0.0, 1e-310), None, 0.25),
        (None, (0.995, 0.0998, 0.0, -0.0), 0.0),
        ((1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0), None),
        (None, None, None),
    ],
)
def test_trusted_attitude_target_is_the_checked_one(rates, quat, thrust):
    from controllers.types import AttitudeTarget

    checked = AttitudeTarget(rate_frd_rps=rates, quat_wxyz=quat, thrust=thrust)
    r = None if rates is None else np.array(rates)
    q = None if quat is None else checked.quat_wxyz  # a checked target's read-only array
    trusted = AttitudeTarget.trusted(r, q, thrust)
    assert type(trusted) is AttitudeTarget
    for name in ("rate_frd_rps", "quat_wxyz"):
        x, y = getattr(trusted, name), getattr(checked, name)
        if y is None:
            assert x is None
        else:
            assert (x.dtype, x.shape, x.tobytes()) == (y.dtype, y.shape, y.tobytes())
            assert not x.flags.writeable
    assert type(trusted.thrust) is type(checked.thrust) and trusted.thrust == checked.thrust
    assert repr(trusted) == repr(checked) and trusted.is_finite()
