"""The Aerosonde JSBSim model of aircraft/models/aerosonde/: built from Beard and McLain's
coefficients (its tables are what make_tables.py prints), it trims over 17-40 m/s with the
longitudinal trim and the joint aileron-rudder solve, flies level when left alone, holds height
and airspeed in HOLD, and its roll and pitch rate loops meet the c172x's step targets."""

from __future__ import annotations

import math
import re
import sys

import numpy as np
import pytest

from aircraft.fdm import PACKAGE_DIR, Aircraft
from aircraft.flight_stack import FlightStack
from controllers.airframes import AIRFRAMES_TOML, load_airframe
from controllers.errors import TrimAirspeedError
from controllers.types import AttitudeTarget, FlightMode

CATALOGUE = AIRFRAMES_TOML
"""The shipped catalogue, whose `aerosonde` table holds the model's limits and gains (its yaw-rate
step cannot meet the c172x's target: the rudder is weak against Cn_beta, see
bench/bench_rate_loop.py --airframe aerosonde)."""
MODEL = PACKAGE_DIR / "models" / "aerosonde"


@pytest.fixture(scope="module")
def airframe():
    return load_airframe("aerosonde", CATALOGUE)


def _table(xml: str, name: str) -> list[tuple[float, float]]:
    block = re.search(rf'name="aero/coefficient/{name}".*?<tableData>(.*?)</tableData>', xml, re.S)
    return [tuple(map(float, ln.split())) for ln in block.group(1).strip().splitlines()]


def test_the_model_tables_are_the_books_formulas():
    sys.path.insert(0, str(MODEL))
    try:
        import make_tables as m
    finally:
        sys.path.remove(str(MODEL))
    xml = (MODEL / "aerosonde.xml").read_text()
    for name, f in (("CL_alpha", m.cl), ("CD_alpha", m.cd)):
        rows = _table(xml, name)
        assert len(rows) == len(m.ALPHAS_DEG)
        for a, c in rows:
            assert c == pytest.approx(f(a), abs=2e-4), (name, a)  # alpha printed to 5 decimals
    # the book's numbers: CL0 0.28 at zero alpha, the stall near alpha0 = 0.4712 rad (27 deg)
    cl = dict(_table(xml, "CL_alpha"))
    assert cl[0.0] == pytest.approx(0.28, abs=1e-5)
    peak = max(cl, key=cl.get)
    assert 0.40 < peak < 0.45 and cl[peak] > 1.5
    at30 = min(cl, key=lambda a: abs(a - math.radians(30)))
    assert cl[at30] < 0.6  # past the stall: flat-plate lift


@pytest.mark.parametrize("v", [17.0, 18.0, 22.0, 25.0, 30.0, 40.0])
def test_trims_over_its_range_and_flies_level(airframe, v):
    ac = Aircraft(airframe, airspeed_mps=v, pos_ned_m=(0.0, 0.0, -300.0))
    # level flight needs more lift (alpha) the slower it flies, and more thrust the faster
    cl_needed = 2 * 13.5 * 9.80665 / (ac.read("rho_kgm3") * 0.55 * v * v)
    elevator_rad = 0.349 * ac.read("pitch_trim")  # the model's +-20 deg of travel
    cl = 0.28 + 3.45 * ac.trim_alpha_rad - 0.36 * elevator_rad  # the book's CL0, CL_alpha, CL_de
    assert cl == pytest.approx(cl_needed, rel=0.05)
    assert 0.0 < ac.trim_throttle < 1.0
    s0 = ac.state()
    for _ in range(int(10 * ac.physics_hz)):  # 10 s with the controls at their trims
        ac.step()
    s = ac.state()
    assert s.airspeed_mps == pytest.approx(v, abs=0.5)
    assert abs(s.pos_ned_m[2] - s0.pos_ned_m[2]) < 5.0
    assert max(abs(x) for x in s.rate_frd_rps) < 0.01


def test_trim_range_is_refused_outside(airframe):
    with pytest.raises(TrimAirspeedError, match="aerosonde"):
        Aircraft(airframe, airspeed_mps=12.0)
    with pytest.raises(TrimAirspeedError, match="aerosonde"):
        Aircraft(airframe, airspeed_mps=45.0)


def test_throttle_rises_with_airspeed_above_the_minimum_drag_speed(airframe):
    thr = [Aircraft(airframe, airspeed_mps=v).trim_throttle for v in (22.0, 30.0, 40.0)]
    assert thr[0] < thr[1] < thr[2]


@pytest.mark.parametrize("v", [18.0, 25.0])
def test_hold_keeps_height_and_airspeed(airframe, v):
    ac = Aircraft(airframe, airspeed_mps=v, pos_ned_m=(0.0, 0.0, -300.0))
    fs = FlightStack(ac)
    assert fs.request_mode(FlightMode.HOLD, 0.0)
    heights, speeds, banks = [], [], []
    while fs.t_s < 60.0:
        fs.step()
        if fs.t_s > 20.0:
            s = ac.state()
            heights.append(-s.pos_ned_m[2])
            speeds.append(s.airspeed_mps)
            banks.append(abs(ac.read("roll_rad")))
    assert max(abs(h - 300.0) for h in heights) < 2.0
    assert max(abs(s - v) for s in speeds) < 0.5
    assert max(banks) > math.radians(10)  # it orbits


@pytest.mark.parametrize("axis, amplitude", [(0, 0.3), (1, 0.1)])
def test_roll_and_pitch_rate_steps_meet_the_rate_loop_targets(airframe, axis, amplitude):
    """p and q steps in EXTERNAL at 25 m/s: 90 % rise within 0.5 s (p) / 0.7 s (q), overshoot
    below 15 %, within 5 % over the last 0.5 s of a 1.5 s window (bench_rate_loop's targets)."""
    ac = Aircraft(airframe, airspeed_mps=25.0, pos_ned_m=(0.0, 0.0, -300.0))
    fs = FlightStack(ac)
    zero = AttitudeTarget(rate_frd_rps=np.zeros(3), thrust=ac.trim_throttle)
    sp = np.zeros(3)
    sp[axis] = amplitude
    step = AttitudeTarget(rate_frd_rps=sp, thrust=ac.trim_throttle)
    fs.offer_setpoint(zero, 0.0)
    assert fs.request_mode(FlightMode.EXTERNAL, 0.0)
    t_next, ts, ys = 0.0, [], []
    while fs.t_s < 2.0:
        if fs.t_s >= t_next - 1e-9:
            fs.offer_setpoint(zero if fs.t_s < 0.5 else step, fs.t_s)
            t_next += 0.05
        fs.step()
        if fs.t_s >= 0.5:
            ts.append(fs.t_s - 0.5)
            ys.append(ac.state().rate_frd_rps[axis] / amplitude)
    ts, ys = np.array(ts), np.array(ys)
    rise = ts[np.argmax(ys >= 0.9)]
    assert rise <= (0.5 if axis == 0 else 0.7)
    assert ys.max() < 1.15
    assert abs(ys[ts >= 1.0].mean() - 1.0) < 0.05
