"""The vehicle description: its command line is an exact inverse (every field, every float), the
scenario produces it for each aircraft, and lockstep and the vehicle process build their vehicles
with the one builder."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.transport import open_transport
from controllers.fields import parse_field_spec
from controllers.geodesy import GeodeticOrigin
from sitl import description
from sitl import vehicle as sv
from sitl.description import VehicleDescription, VehicleDescriptionError, from_argv
from sitl.scenario import SwarmScenario
from sitl.swarm import RunConfig, run

REPO = Path(__file__).resolve().parents[2]

# every field away from its default
ODD = VehicleDescription(
    instance=17,
    connect="udpout:127.0.0.1:15999",
    origin=GeodeticOrigin(-33.123456789012, 151.98765432101, 12.345678),
    north_m=-1234.567890123,
    east_m=1e-05,
    alt_m=321.0000001,
    heading_deg=-87.25,
    airspeed_mps=27.123456789,
    speedup=2.5,
    autopilot="ardupilot",
    field="gaussian:2500.123456789,-1500,-450.1:1200,1200,600:0.3",
    airframe="c172x",
    physics_hz=240.0,
    control_hz=80.0,
    seed=4242,
    wind_ned_mps=(-1.25, 7.5, 0.1),
    turbulence="moderate",
    signing_key_file="/tmp/some key file",
    signing_state="new",
    stream_rates_hz=(("ATTITUDE", 2.0), ("GPS_RAW_INT", 0.0), ("VFR_HUD", 3.3333333333333335)),
    gcs_connect="udpout:127.0.0.1:16290",
    reading_noise_rel=0.0125,
    reading_noise_abs=0.003,
    reading_noise_tau_s=2.5,
    reading_rate_hz=7.5,
    reading_seed=99,
)


def test_every_field_differs_from_its_default_in_the_test_description():
    default = VehicleDescription()
    same = [
        f.name for f in dataclasses.fields(ODD) if getattr(ODD, f.name) == getattr(default, f.name)
    ]
    assert same == ["airframe"]  # the catalogue holds one airframe so far


def test_command_line_round_trip_is_exact():
    assert from_argv(ODD.to_argv()) == ODD
    assert from_argv(VehicleDescription().to_argv()) == VehicleDescription()


@pytest.mark.parametrize("name", [f.name for f in dataclasses.fields(VehicleDescription)])
def test_each_field_alone_survives_the_round_trip(name):
    d = dataclasses.replace(VehicleDescription(), **{name: getattr(ODD, name)})
    back = from_argv(d.to_argv())
    assert getattr(back, name) == getattr(d, name)
    assert back == d


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=150, deadline=None)
@given(
    north=finite,
    east=finite,
    alt=finite,
    heading=finite,
    airspeed=finite,
    wind=st.tuples(*[st.floats(-40.0, 40.0)] * 3),
    lat=st.floats(-89.9, 89.9),
    lon=st.floats(-180.0, 180.0),
    hz=st.floats(0.0, 1000.0),
)
def test_round_trip_holds_for_any_float(north, east, alt, heading, airspeed, wind, lat, lon, hz):
    d = VehicleDescription(
        north_m=north, east_m=east, alt_m=alt, heading_deg=heading, airspeed_mps=airspeed,
        wind_ned_mps=wind, origin=GeodeticOrigin(lat, lon, 400.0),
        stream_rates_hz=(("ATTITUDE", hz),),
    )  # fmt: skip
    assert from_argv(d.to_argv()) == d


def test_the_seed_range_is_jsbsim_s_and_its_largest_seed_arrives_unchanged():
    """JSBSim's simulation/randomseed is a C int: the largest seed the description takes is
    read back by the built vehicle as written; one more is refused (JSBSim would make it
    -2147483648)."""
    top = dataclasses.replace(VehicleDescription(), seed=description.MAX_SEED)
    stack, endpoint = description.build_vehicle(top)
    assert description.vehicle_report(stack, endpoint)["seed"] == 2**31 - 1
    with pytest.raises(VehicleDescriptionError, match="--seed"):
        dataclasses.replace(top, seed=2**31).validate()


def test_bad_values_are_named():
    for changes, word in (
        (dict(alt_m=-5.0), "--alt-m"),
        (dict(seed=-1), "--seed"),
        (dict(seed=2**31), r"--seed must be an integer in \[0, 2147483647\]"),
        (dict(turbulence="gale"), "--turbulence"),
        (dict(signing_state="maybe"), "--signing-state must be one of require, new"),
        (dict(stream_rates_hz=(("NOPE", 1.0),)), "--stream-rate"),
        (dict(wind_ned_mps=(0.0, 99.0, 0.0)), "--wind-ned-mps"),
        (dict(control_hz=50.0), "control rate"),
        (dict(autopilot="inav"), "--autopilot"),
        (dict(gcs_connect="udpout:127.0.0.1"), "--gcs-connect"),
    ):
        with pytest.raises(VehicleDescriptionError, match=word):
            dataclasses.replace(VehicleDescription(), **changes).validate()


def test_scenario_describes_each_aircraft():
    sc = SwarmScenario(
        n=5, seed=3, physics_hz=240, control_hz=80, autopilot="ardupilot",
        wind_ned_mps=(1.0, 2.0, 0.0), turbulence="light", turbulence_seeds="per-aircraft",
        base_port=16000,
    )  # fmt: skip
    ds = sc.vehicles()
    starts = sc.start_positions_ned_m()
    assert [d.sysid for d in ds] == [1, 2, 3, 4, 5]
    for i, d in enumerate(ds):
        assert d.start_ned_m == tuple(starts[i])  # exactly, not rounded
        assert (d.physics_hz, d.control_hz, d.autopilot, d.turbulence) == (
            240.0, 80.0, "ardupilot", "light",
        )  # fmt: skip
        assert d.seed == 3000 + i and d.url == f"udpout:127.0.0.1:{16000 + i}"
        assert parse_field_spec(d.field) == sc.gaussian_field()
    shared = dataclasses.replace(sc, turbulence_seeds="shared").vehicles()
    assert {d.seed for d in shared} == {0}


def test_an_instance_alone_starts_where_the_default_swarm_puts_it():
    """`--instance I` without a position is aircraft I of the default scenario (seed 1): its
    first N aircraft for any `--n N` up to ten, the first ten's for I < 10 and the default swarm
    of I + 1 aircraft's beyond."""
    starts = SwarmScenario().start_positions_ned_m()
    for i in range(10):
        d = from_argv(["--instance", str(i)])
        assert d.start_ned_m == tuple(starts[i])  # exactly
    for n in range(4, 10):
        assert (SwarmScenario(n=n).start_positions_ned_m() == starts[:n]).all()
    assert from_argv(["--instance", "12"]).start_ned_m == tuple(
        SwarmScenario(n=13).start_positions_ned_m()[12]
    )
    # a coordinate that is given is kept, the others come from the swarm
    d = from_argv(["--instance", "3", "--alt-m", "400"])
    assert (d.north_m, d.east_m, d.alt_m) == (starts[3][0], starts[3][1], 400.0)
    d = from_argv(["--instance", "3", "--north-m=-20", "--east-m", "5"])
    assert (d.north_m, d.east_m, d.alt_m) == (-20.0, 5.0, -starts[3][2])
    # an instance out of range is refused by name, not by a failed default start
    with pytest.raises(VehicleDescriptionError, match="--instance must be an integer"):
        from_argv(["--instance", "300"]).validate()


@pytest.mark.parametrize("n", [4, 6, 10])
def test_n_instances_alone_form_a_deployment_the_bridge_flies(n):
    """The first n instances, each started by its instance alone, span 3D for the bridge's own
    coordinator (python -m bridge with a --connect each): the law runs on their starts."""
    from bridge.cli import BridgeConfig
    from controllers.coordinator import Coordinator
    from controllers.coordinator_output import SwarmStatus

    pos = np.array([from_argv(["--instance", str(i)]).start_ned_m for i in range(n)])
    cfg = BridgeConfig(connect=tuple(f"udpin:127.0.0.1:{14540 + i}" for i in range(n)),
                       source_ned_m=(2500.0, 1500.0, -450.0))  # fmt: skip
    c = Coordinator(cfg.coordinator_config())
    c.report(0.0, np.arange(n), pos, np.tile((30.0, 0.0, 0.0), (n, 1)),
             np.tile(np.eye(3), (n, 1, 1)), np.full(n, 30.0), np.full(n, np.nan))  # fmt: skip
    out = c.step(0.0)
    assert out.status is SwarmStatus.OK and out.n_estimate == n
    assert out.lambda_min_m2 > 10.0 * cfg.coordinator_config().min_lambda_m2
    separations = np.linalg.norm(pos[:, None] - pos[None], axis=-1)[np.triu_indices(n, 1)]
    assert separations.min() >= SwarmScenario().min_separation_m


def test_the_swarm_runner_starts_its_vehicles_where_their_descriptions_say():
    """A runner's vehicle command line gives its whole start, so the default start of a bare
    --instance never moves a swarm's aircraft."""
    for sc in (SwarmScenario(), SwarmScenario(n=4, seed=7), SwarmScenario(n=12)):
        for d in sc.vehicles():
            argv = d.to_argv()
            assert {a.split("=")[0] for a in argv} >= {"--north-m", "--east-m", "--alt-m"}
            assert from_argv(argv) == d


class _Spy:
    def __init__(self, real):
        self.real, self.built = real, []

    def __call__(self, desc, **kw):
        self.built.append(desc)
        return self.real(desc, **kw)


def test_lockstep_and_the_vehicle_process_use_the_one_builder(monkeypatch, tmp_path):
    spy = _Spy(description.build_vehicle)
    monkeypatch.setattr(description, "build_vehicle", spy)
    sc = SwarmScenario(n=4, seed=3, t_end_s=1.0, physics_hz=240, control_hz=80)
    s = run(RunConfig(sc, tmp_path, quiet=True, plot=False, baseline=False))
    assert spy.built == sc.vehicles()
    assert [(v["physics_hz"], v["control_hz"]) for v in s["vehicles"]] == [(240.0, 80.0)] * 4

    station = open_transport("udpin:127.0.0.1:0")
    stop = threading.Event()
    lines: list[str] = []

    def on_ready(line: str) -> None:
        lines.append(line)
        stop.set()

    try:
        d = dataclasses.replace(ODD, connect=f"udpout:127.0.0.1:{station.local_address[1]}",
                                signing_key_file=None, airspeed_mps=30.0, alt_m=300.0)  # fmt: skip
        assert sv.run(d, stop=stop, on_ready=on_ready) == 0
    finally:
        station.close()
    assert spy.built[-1] == d
    report = sv.parse_ready_line(lines[0])
    assert report == dict(sysid=18, airframe="c172x", autopilot="ardupilot", physics_hz=240.0,
                          control_hz=80.0, seed=4242)  # fmt: skip


def test_realtime_vehicles_report_the_scenario_settings(tmp_path):
    """`python -m sitl.swarm --n 4 --realtime --scenario F.toml` with a scenario that sets the
    rates and per-aircraft seeds: the summary's `vehicles` is what each process reported."""
    f = tmp_path / "rates.toml"
    f.write_text(
        "physics_hz = 240\ncontrol_hz = 80\nturbulence_seeds = 'per-aircraft'\nseed = 5\n"
        "base_port = 15420\n"
    )
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "sitl.swarm", "--n", "4", "--realtime", "--scenario", str(f),
         "--t-end-s", "5", "--out", str(out), "--quiet", "--no-plot", "--gcs-port", "0"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["vehicles"] == [
        dict(sysid=i + 1, airframe="aerosonde", autopilot="px4", physics_hz=240.0, control_hz=80.0,
             seed=5000 + i)
        for i in range(4)
    ]  # fmt: skip
    # and the stats line each vehicle printed at its stop says the same
    for i in range(4):
        stats = s["links"][str(i + 1)]["vehicle"]
        assert (stats["physics_hz"], stats["control_hz"], stats["seed"]) == (240.0, 80.0, 5000 + i)
        assert math.isclose(stats["t_s"], 5.0, abs_tol=3.0)


def test_a_run_s_keyed_vehicles_start_a_new_signing_state_where_one_started_by_hand_refuses():
    """The real-time runner starts a keyed vehicle with --signing-state new (its first run
    with a key has no state files yet); a vehicle started by hand requires the file."""
    from sitl.realtime import vehicle_command

    keyed = dataclasses.replace(VehicleDescription(), signing_key_file="/keys/swarm.key")
    argv = vehicle_command(keyed)
    assert argv[1:3] == ["-m", "sitl.vehicle"]
    assert from_argv(argv[3:]) == dataclasses.replace(keyed, signing_state="new")
    assert from_argv(["--instance", "0", "--signing-key", "/k"]).signing_state == "require"
    assert from_argv(vehicle_command(VehicleDescription())[3:]) == VehicleDescription()
