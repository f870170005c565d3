"""Rate-loop step responses of the stand-in flight stack, and what the stack costs per physics step.

For each airspeed (25, 30, 35 m/s for the c172x; another airframe's own minimum cruise, cruise
and 1.2 x cruise airspeeds) and axis (p 0.3, q 0.1, r 0.1 rad/s) the aircraft starts trimmed,
enters EXTERNAL (PX4 rate offboard, thrust = trim throttle) with zero rates, and after 0.5 s gets a
step on one axis (the others held at zero). Printed per case: 90 % rise time, overshoot, steady
error (mean of the last 0.5 s of a 1.5 s window) and ripple (largest deviation in that 0.5 s).
Targets: rise <= 0.5 s on p and <= 0.7 s on q and r, overshoot < 15 %, steady error < 5 %.
The window is 1.5 s because the steps are not steady manoeuvres: a pitch rate at fixed throttle
bleeds speed (at 25 m/s the elevator reaches its stop after about 1.5 s), a yaw rate with the
wings held level builds sideslip until the rudder saturates.

Then the cost: physics steps per second of bare JSBSim `run()` and of `FlightStack.step()` in
EXTERNAL and in HOLD, measured in this run, printed as ratios.

    python bench/bench_rate_loop.py [--airframe NAME [--catalogue FILE.toml]] [--airspeeds 18,22,25]
        [--steps-rps P,Q,R] [--negative] [--no-cost] [--param FW_PR_P=8 ...]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import numpy as np

from aircraft.fdm import Aircraft
from aircraft.flight_stack import FlightStack
from controllers.airframes import load_airframe
from controllers.types import AttitudeTarget, FlightMode

AIRSPEEDS_MPS = (25.0, 30.0, 35.0)
STEPS = (("p", 0, 0.3, 0.5), ("q", 1, 0.1, 0.7), ("r", 2, 0.1, 0.7))  # axis, index, size, rise
PRE_S, WINDOW_S, STEADY_S, SETPOINT_PERIOD_S = 0.5, 1.5, 0.5, 0.05
MAX_OVERSHOOT, MAX_STEADY_ERROR = 0.15, 0.05


@dataclass(frozen=True, slots=True)
class StepResult:
    airspeed_mps: float
    axis: str
    amplitude_rps: float
    rise_s: float
    overshoot: float
    steady_error: float
    ripple: float
    rise_target_s: float

    @property
    def ok(self) -> bool:
        return (
            self.rise_s <= self.rise_target_s
            and self.overshoot < MAX_OVERSHOOT
            and self.steady_error < MAX_STEADY_ERROR
        )


def rate_step(
    airspeed_mps: float,
    index: int,
    amplitude_rps: float,
    params: dict[str, float] | None = None,
    airframe="c172x",
) -> tuple[np.ndarray, np.ndarray]:
    """Time (from the step) and measured body rate on axis `index` for one rate step."""
    ac = Aircraft(airframe, airspeed_mps=airspeed_mps, pos_ned_m=(0.0, 0.0, -300.0))
    fs = FlightStack(ac)
    for name, value in (params or {}).items():
        if not fs.set_param(name, value):
            raise ValueError(f"parameter {name} = {value} refused")
    thrust = ac.trim_throttle
    zero = AttitudeTarget(rate_frd_rps=np.zeros(3), thrust=thrust)
    sp = np.zeros(3)
    sp[index] = amplitude_rps
    step = AttitudeTarget(rate_frd_rps=sp, thrust=thrust)
    fs.offer_setpoint(zero, fs.t_s)
    if not fs.request_mode(FlightMode.EXTERNAL, fs.t_s):
        raise RuntimeError("EXTERNAL refused")
    t_next = 0.0
    ts, ys = [], []
    while fs.t_s < PRE_S + WINDOW_S - 1e-9:
        if fs.t_s >= t_next - 1e-9:
            fs.offer_setpoint(zero if fs.t_s < PRE_S - 1e-9 else step, fs.t_s)
            t_next += SETPOINT_PERIOD_S
        fs.step()
        if fs.t_s >= PRE_S - 1e-9:
            ts.append(fs.t_s - PRE_S)
            ys.append(ac.rates_frd_rps()[index])
    return np.array(ts), np.array(ys)


def metrics(t: np.ndarray, y: np.ndarray, amplitude: float) -> tuple[float, float, float, float]:
    """Of a step of `amplitude`: 90 % rise time, overshoot, steady error (mean of the last
    STEADY_S) and ripple (largest deviation in the last STEADY_S), as fractions of the step."""
    yn = y / amplitude
    above = np.nonzero(yn >= 0.9)[0]
    rise = float(t[above[0]]) if above.size else float("inf")
    overshoot = max(0.0, float(yn.max()) - 1.0)
    last = yn[t >= t[-1] - STEADY_S]
    steady = abs(float(last.mean()) - 1.0)
    ripple = float(np.abs(last - 1.0).max())
    return rise, overshoot, steady, ripple


def step_table(
    params: dict[str, float] | None = None,
    sign: float = 1.0,
    airframe="c172x",
    airspeeds: tuple[float, ...] = AIRSPEEDS_MPS,
    steps_rps: tuple[float, float, float] | None = None,
) -> list[StepResult]:
    out = []
    for v in airspeeds:
        for axis, index, amplitude, rise_target in STEPS:
            if steps_rps is not None:
                amplitude = steps_rps[index]
            t, y = rate_step(v, index, sign * amplitude, params, airframe)
            rise, over, steady, ripple = metrics(t, y, sign * amplitude)
            out.append(
                StepResult(v, axis, sign * amplitude, rise, over, steady, ripple, rise_target)
            )
    return out


def print_table(results: list[StepResult]) -> None:
    print(
        f"{'V m/s':>6} {'axis':>4} {'step':>6} {'rise s':>7} {'target':>6} "
        f"{'overshoot':>9} {'steady err':>10} {'ripple':>7}  ok"
    )
    for r in results:
        print(
            f"{r.airspeed_mps:6.1f} {r.axis:>4} {r.amplitude_rps:6.2f} {r.rise_s:7.3f} "
            f"{r.rise_target_s:6.2f} {100 * r.overshoot:8.1f}% {100 * r.steady_error:9.1f}% "
            f"{100 * r.ripple:6.1f}%  {'yes' if r.ok else 'NO'}"
        )


def cost_table(n_steps: int = 3000, rounds: int = 7) -> list[tuple[str, float]]:
    """Physics steps per second: bare JSBSim run(), Aircraft.step(), FlightStack.step() in
    EXTERNAL (a 20 Hz setpoint stream, as MAVSDK sends) and in HOLD. The cases take turns for
    `rounds` rounds and each keeps its best round, so that load from other processes on the
    machine disturbs the ratios as little as it can."""
    subjects = {}
    ac = Aircraft(pos_ned_m=(0.0, 0.0, -1000.0))
    run = ac._fdm.run  # the bare JSBSim step, for the reference figure only

    def bare() -> None:
        for _ in range(n_steps):
            run()

    subjects["JSBSim run() alone"] = bare
    ac2 = Aircraft(pos_ned_m=(0.0, 0.0, -1000.0))

    def aircraft_step() -> None:
        for _ in range(n_steps):
            ac2.step()

    subjects["Aircraft.step() (run + crash check)"] = aircraft_step
    for mode in (FlightMode.EXTERNAL, FlightMode.HOLD):
        a = Aircraft(pos_ned_m=(0.0, 0.0, -1000.0))
        fs = FlightStack(a)
        sp = AttitudeTarget(rate_frd_rps=np.zeros(3), thrust=a.trim_throttle)
        fs.offer_setpoint(sp, 0.0)
        fs.request_mode(mode, 0.0)

        def stack_step(fs=fs, sp=sp, mode=mode) -> None:
            for i in range(n_steps):
                if i % 6 == 0:
                    fs.offer_setpoint(sp, fs.t_s)
                fs.step()
            if fs.mode is not mode:
                raise RuntimeError(f"left {mode.value} during the cost run")

        subjects[f"FlightStack.step() in {mode.value}"] = stack_step
    best = dict.fromkeys(subjects, 0.0)
    for _ in range(rounds):
        for name, fn in subjects.items():
            t0 = time.perf_counter()
            fn()
            best[name] = max(best[name], n_steps / (time.perf_counter() - t0))
    return list(best.items())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--param", action="append", default=[], metavar="NAME=VALUE", help="PX4 parameter"
    )
    parser.add_argument(
        "--airframe", default="c172x", help="airframe of controllers/airframes.toml (default c172x)"
    )
    parser.add_argument(
        "--catalogue",
        metavar="FILE.toml",
        help="an airframe catalogue to take --airframe from (default controllers/airframes.toml)",
    )
    parser.add_argument(
        "--steps-rps",
        metavar="P,Q,R",
        help="step sizes, rad/s (default 0.3,0.1,0.1)",
    )
    parser.add_argument(
        "--airspeeds",
        metavar="V,V,...",
        help="airspeeds to step at, m/s (default 25,30,35 for the c172x; the airframe's minimum "
        "cruise, cruise and 1.2 x cruise airspeeds for another)",
    )
    parser.add_argument("--no-cost", action="store_true", help="skip the cost measurement")
    parser.add_argument("--negative", action="store_true", help="also negative steps")
    args = parser.parse_args(argv)
    params = {}
    for item in args.param:
        name, _, value = item.partition("=")
        params[name] = float(value)
    af = (
        load_airframe(args.airframe, args.catalogue)
        if args.catalogue
        else load_airframe(args.airframe)
    )
    if args.airspeeds:
        speeds = tuple(float(v) for v in args.airspeeds.split(","))
    elif args.airframe == "c172x":
        speeds = AIRSPEEDS_MPS
    else:
        speeds = (af.min_cruise_airspeed_mps, af.cruise_airspeed_mps, 1.2 * af.cruise_airspeed_mps)
    steps = tuple(float(v) for v in args.steps_rps.split(",")) if args.steps_rps else None
    results = step_table(params, airframe=af, airspeeds=speeds, steps_rps=steps)
    print("Positive steps (the targets apply):")
    print_table(results)
    print(f"all targets met: {all(r.ok for r in results)}")
    if args.negative:
        print("\nThe same steps negative (information; the trims make authority asymmetric):")
        print_table(step_table(params, -1.0, af, speeds, steps))
    if not args.no_cost:
        rows = cost_table()
        base = rows[0][1]
        print(f"\n{'what':<40} {'steps/s':>9} {'cost vs run()':>13}")
        for name, rate in rows:
            print(f"{name:<40} {rate:9.0f} {base / rate:12.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
