"""`python -m sitl.swarm`: lockstep end to end through real JSBSim and real MAVLink bytes,
determinism, outputs read back, the unicycle baseline, and refused bad input."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sitl.scenario import ScenarioError, SwarmScenario, scenario_from_mapping
from sitl.swarm import RunConfig, build_parser, config_from_args, main, run

SHORT = SwarmScenario(n=4, t_end_s=20.0, seed=3)

SUMMARY_KEYS = {
    "n", "aircraft", "model", "seed", "airspeed_mps", "k_w", "k1", "k2", "t_end_s",
    "reach_radius_m", "t_reach_s", "dist_centroid_final_m", "dist_centroid_mean_last60_m",
    "lambda_min_P_min_m2", "delta_within_fraction", "crashed", "lost", "failsafes",
    "realtime_factor", "wall_s", "steps",
}  # fmt: skip


@pytest.fixture(scope="module")
def short_run(tmp_path_factory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("swarm")
    summary = run(RunConfig(SHORT, out, quiet=True, plot=True, baseline=False))
    return summary, out


def test_printed_summary_says_what_each_number_means(short_run, capsys):
    from sitl.summary import print_summary

    s, out = short_run
    print_summary(s, out)
    text = capsys.readouterr().out
    # the header says what flew: how many of which airframe, under which autopilot
    assert text.startswith("4 x aerosonde (PX4), jsbsim, lockstep: 20 s simulated in "), text
    for words in (
        "distance from the swarm's centroid to the source",
        "twice the aircraft's minimum turn radius): did not reach it",  # 20 s is too short
        "smallest spread of the deployment, lambda_min(P)",
        "it must stay > 0",
        "alignment error delta",
        # four aircraft are too few for the compensated m_d (six): they fly the paper's
        "the ascent direction m_d, the paper's; 4 aircraft are too few for the compensated one",
        "of the approach",
        "of the whole run",
    ):
        assert words in text, words
    assert s["delta_within_fraction_approach"] == s["delta_within_fraction"]
    assert 0.0 <= s["delta_within_fraction_run"] <= 1.0
    assert f"{s['delta_within_fraction_run']:.1%} of the whole run" in text


def test_short_lockstep_run_flies_toward_the_source(short_run):
    s, out = short_run
    assert SUMMARY_KEYS <= set(s)
    assert s["n"] == 4 and s["aircraft"] == [1, 2, 3, 4]
    assert s["crashed"] == [] and s["lost"] == [] and s["failsafes"] == 0
    # 20 s at 25 m/s (the default Aerosonde) is 500 m; after the turn toward the source most of
    # it must be gained
    gained = s["dist_centroid_start_m"] - s["dist_centroid_final_m"]
    assert s["airspeed_mps"] == 25.0 and gained > 0.55 * 25.0 * SHORT.t_end_s, s
    assert s["lambda_min_P_min_m2"] > 0.0
    assert s["k_w"] == pytest.approx(s["k1"]) and s["k_w"] > 0
    # Every aircraft got setpoints at the setpoint rate (24 Hz) after the 1.2 s PX4 lead-in.
    for sysid, count in s["setpoints_sent"].items():
        assert count >= 20 * (SHORT.t_end_s - 2.0), (sysid, count)
    assert sorted(s["released"]) == [1, 2, 3, 4]


def test_outputs_are_written_and_readable(short_run):
    s, out = short_run
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["dist_centroid_final_m"] == pytest.approx(s["dist_centroid_final_m"])
    series = np.load(out / "series.npz")
    T = series["t_s"].shape[0]
    assert T > 100
    assert series["pos_ned_m"].shape == (T, 4, 3)
    assert series["R_ned_frd"].shape == (T, 4, 3, 3)
    assert series["delta_rad"].shape == (T, 4)
    assert series["lambda_min_P_m2"].shape == (T,)
    assert np.all(np.diff(series["t_s"]) > 0)
    assert (out / "swarm.png").stat().st_size > 10_000


def test_the_figure_set_has_every_panel_by_name_and_writes_each_format(short_run, tmp_path):
    from sitl.figures import PANELS, figure_set
    from sitl.outputs import PLOT_FORMATS, plot_run

    s, out = short_run
    with np.load(out / "series.npz") as z:
        series = {k: z[k] for k in z.files}
    base = {"t_s": series["t_s"], "dist_centroid_m": series["dist_centroid_m"] * 0.9}
    fig, panels = figure_set(series, s, baseline=base, run_name="short")
    assert tuple(panels) == PANELS
    assert [ax.get_label() for ax in fig.axes if ax.get_label() in PANELS] == list(PANELS)
    n = SHORT.n
    ax3 = panels["3d"]
    assert len(ax3.lines) == n and "vertical x" in ax3.get_title()
    top = panels["top"]
    assert top.collections and any("reach radius" in t.get_text()
                                   for t in top.get_legend().get_texts())  # fmt: skip
    assert any("source" in t.get_text() for t in panels["side"].get_legend().get_texts())
    labels = [t.get_text() for t in panels["distance"].get_legend().get_texts()]
    assert "centroid, ideal unicycles" in labels and "reach radius" in labels
    delta = panels["delta"]
    legend = {t.get_text() for t in delta.get_legend().get_texts()}
    assert legend == {"median", r"$\delta^*$", "min-max"}
    assert [li.get_label() for li in delta.lines].count("median") == 1  # not one per aircraft
    assert panels["lambda"].lines[0].get_ydata()[0] == 0.0  # lambda_min(P(t)) - lambda_min(P(0))
    assert len(panels["mu"].lines) >= n
    for fmt in PLOT_FORMATS:
        p = plot_run(series, s, tmp_path / f"swarm.{fmt}", baseline=base)
        head = p.read_bytes()[:5]
        assert head == {"png": b"\x89PNG\r", "pdf": b"%PDF-", "svg": b"<?xml"}[fmt]


def test_tlogs_read_back_with_pymavlink(short_run):
    _, out = short_run
    from pymavlink import mavutil

    s, _ = short_run
    log = mavutil.mavlink_connection(str(out / "2.tlog"))
    kinds: dict[str, int] = {}
    sent: dict[str, int] = {}  # what the bridge (system 200) sent the vehicle
    stamps = []
    while True:
        m = log.recv_match()
        if m is None:
            break
        stamps.append(m._timestamp)
        if m.get_srcSystem() == 200:
            sent[m.get_type()] = sent.get(m.get_type(), 0) + 1
            continue
        kinds[m.get_type()] = kinds.get(m.get_type(), 0) + 1
        assert m.get_srcSystem() == 2
    # both directions, so that a replay has the setpoints; stamped from the stated epoch
    assert sent["SET_ATTITUDE_TARGET"] >= 20 * 15 and sent.get("COMMAND_LONG", 0) >= 1
    assert s["tlog_epoch_utc"] == "2026-01-01T00:00:00Z"
    assert stamps[0] >= 1_767_225_600.0 and stamps[-1] <= 1_767_225_600.0 + SHORT.t_end_s + 1
    assert all(b >= a for a, b in zip(stamps, stamps[1:], strict=False))
    for k in ("HEARTBEAT", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "VFR_HUD"):
        assert kinds.get(k, 0) > 0, kinds
    assert kinds["ATTITUDE_QUATERNION"] >= 20 * 15  # >= 20 Hz over the run
    # mavlogdump, pymavlink's own tool, reads it too.
    dump = subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "HEARTBEAT",
         str(out / "2.tlog")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert dump.returncode == 0, dump.stderr
    assert dump.stdout.count("HEARTBEAT") >= 15


def test_lockstep_runs_are_deterministic(tmp_path):
    sc = dataclasses.replace(SHORT, t_end_s=6.0)
    a = run(RunConfig(sc, tmp_path / "a", quiet=True, plot=False, baseline=False))
    b = run(RunConfig(sc, tmp_path / "b", quiet=True, plot=False, baseline=False))
    for k in ("wall_s", "realtime_factor"):
        a.pop(k), b.pop(k)
    assert a == b
    sa, sb = np.load(tmp_path / "a" / "series.npz"), np.load(tmp_path / "b" / "series.npz")
    for k in sa.files:
        np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)
    c = run(
        RunConfig(dataclasses.replace(sc, seed=4), tmp_path / "c", quiet=True, plot=False,
                  baseline=False)
    )  # fmt: skip
    assert c["dist_centroid_final_m"] != a["dist_centroid_final_m"]


def test_unicycle_baseline_reaches_the_source(tmp_path):
    sc = dataclasses.replace(SwarmScenario(), model="unicycle", t_end_s=250.0)
    s = run(RunConfig(sc, tmp_path, quiet=True, plot=False))
    assert s["model"] == "unicycle"
    assert s["ascent"] == "paper"  # the ideal unicycles fly the paper's m_d
    assert s["t_reach_s"] is not None and s["t_reach_s"] < 200.0
    assert s["lambda_min_P_min_m2"] > 0.0


def test_fewer_than_four_aircraft_refused(capsys):
    assert main(["--n", "3", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--n 3: must be at least 4" in err and "Traceback" not in err


def test_the_geometry_flags_set_their_scenario_keys():
    parse = build_parser().parse_args
    sc = config_from_args(parse(["--source-ned", "1800,-600,-420", "--field-scale-m", "900",
                                 "--alt-m", "260", "--spread-m", "200",
                                 "--spread-vertical-m", "20"])).scenario  # fmt: skip
    assert sc.source_ned_m == (1800.0, -600.0, -420.0)
    assert sc.field_scale_m == (900.0, 900.0, 900.0)  # one value: all three
    assert (sc.alt_m, sc.spread_horizontal_m, sc.spread_vertical_m) == (260.0, 200.0, 20.0)
    sc = config_from_args(parse(["--field-scale-m", "1500,1400,500"])).scenario
    assert sc.field_scale_m == (1500.0, 1400.0, 500.0)
    # the defaults given as flags are the default scenario: the flags set keys, nothing else
    d = SwarmScenario()
    same = config_from_args(parse([
        "--source-ned", ",".join(map(repr, d.source_ned_m)),
        "--field-scale-m", ",".join(map(repr, d.field_scale_m)),
        "--alt-m", repr(d.alt_m), "--spread-m", repr(d.spread_horizontal_m),
        "--spread-vertical-m", repr(d.spread_vertical_m),
    ])).scenario  # fmt: skip
    assert same == d
    # a flag overrides the scenario file's key
    assert config_from_args(parse(["--n", "12", "--spread-m", "300"])).scenario.n == 12


def test_the_geometry_flags_fly_the_swarm_they_describe(tmp_path):
    """`--source-ned`, `--alt-m` and `--spread-m` on the command line, through JSBSim: the
    aircraft start where the flags say and the distances are to the flags' source."""
    out = tmp_path / "o"
    argv = ["--n", "4", "--seed", "3", "--t-end-s", "3", "--source-ned", "900,-300,-380",
            "--field-scale-m", "700", "--alt-m", "260", "--spread-m", "120", "--out", str(out),
            "--quiet", "--no-plot"]  # fmt: skip
    assert main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    with np.load(out / "series.npz") as z:
        pos = z["pos_ned_m"][0]
    assert np.all(np.abs(pos[:, :2]) <= 120.0 + 5.0)  # within the spread (and 3 s of flight)
    assert abs(-pos[:, 2].mean() - 260.0) < 30.0 + 5.0
    centroid = pos.mean(axis=0)
    start = float(np.linalg.norm(centroid - np.array([900.0, -300.0, -380.0])))
    assert s["dist_centroid_start_m"] == pytest.approx(start, abs=3.0 * 25.0 / 8.0)


@pytest.mark.parametrize(
    "args, words",
    [
        (["--kill", "3@50", "--t-end-s", "5"], ["--kill: '3@50' is at 50 s", "run's end"]),
        (["--link-outage", "2@400-500"], ["--link-outage: '2@400-500' starts at 400 s"]),
        (["--kill", "7@10", "--n", "5"], ["--kill: '7@10': system id 7 is not one of 1..5"]),
        (["--drop-rate", "1.5"], ["--drop-rate 1.5: drop rate must be in [0, 1)"]),
        (["--jitter-ms", "5"], ["--jitter-ms 5: jitter"]),
        (["--source-ned", "1,2"], ["--source-ned '1,2': expected N,E,D in m"]),
        (["--source-ned", "100,0,50"], ["--source-ned 100,0,50: puts the source below"]),
        (["--field-scale-m", "500,500"], ["--field-scale-m '500,500': expected one number or"]),
        (["--field-scale-m", "0"], ["--field-scale-m 0: scales must be in [1, 1e+07] m"]),
        (["--field-scale-m", "1e-9"], ["--field-scale-m 1e-9: scales must be in [1, 1e+07] m"]),
        (["--field-scale-m", "1e12"], ["--field-scale-m 1e12: scales must be in [1, 1e+07] m"]),
        (["--airspeed-mps", "nan"], ["--airspeed-mps nan: must be a number, got nan"]),
        (["--spread-m", "nan"], ["--spread-m nan: must be a number, got nan"]),
        (["--spread-m", "1e300"], ["--spread-m 1e+300: must be at most 100000 m"]),
        (["--alt-m", "1e300"], ["--alt-m 1e+300: must be more than 50 m", "at most 100000 m"]),
        (["--alt-m", "60000"], ["--alt-m 60000: cannot trim at airspeed 25 m/s"]),
        (["--comm-range-m", "140", "--mesh-drop-rate", "0.1"],
         ["--comm-range-m 140, --mesh-drop-rate 0.1: set the consensus estimator's mesh",
          "give --estimator consensus"]),
        (["--consensus-rounds", "3", "--estimator", "central"],
         ["--consensus-rounds 3: sets the consensus", "the estimator is central"]),
        (["--spread-m", "-5"], ["--spread-m -5: must be > 0 m"]),
        (["--spread-m", "10"], ["--spread-m 10: +-10 m is too small for 10 aircraft"]),
        (["--alt-m", "120"], ["--alt-m 120: scenario key 'min_height_m'", "(90 m)"]),
        (["--airspeed-mps", "5"], ["--airspeed-mps 5: cannot trim at airspeed 5 m/s"]),
        (["--wind-ned-mps", "1,x,3"], ["--wind-ned-mps '1,x,3': expected N,E,D in m/s"]),
        (["--realtime", "--estimator", "consensus"],
         ["--estimator consensus: consensus in one bridge is lockstep-only",
          "or bridges per-aircraft (with --realtime)"]),
        (["--reading-noise-rel", "-0.01"], ["--reading-noise-rel -0.01: must be in [0, 10]"]),
        (["--reading-noise-tau-s", "-1"], ["--reading-noise-tau-s -1: must be in [0, 86400] s"]),
        (["--reading-rate-hz", "2000"], ["--reading-rate-hz 2000: must be in [0, 1000] Hz"]),
        (["--reading-noise-abs", "0.1", "--field", "virtual"],
         ["--reading-noise-abs 0.1: is the vehicles' sensor's", "(with --field virtual)"]),
        (["--reading-noise-rel", "0.01", "--model", "unicycle"],
         ["--reading-noise-rel 0.01: is the vehicles' sensor's", "(with --model unicycle)"]),
    ],
)  # fmt: skip
def test_a_bad_flag_is_refused_naming_the_flag(tmp_path, capsys, args, words):
    out = tmp_path / "o"
    assert main([*args, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, (w, err)
    assert "Traceback" not in err and not out.exists()  # input refused: no directory made
    # the value came from a flag: the message is not about "scenario key 'drop_rate'" etc.
    for flag in (a for a in args if a.startswith("--")):
        key = {"--kill": "kills", "--link-outage": "link_outages"}.get(flag, flag[2:])
        assert f"scenario key {key.replace('-', '_')!r}" not in err, err


def test_a_scenario_file_s_fault_after_its_end_names_the_key_and_the_flag(tmp_path, capsys):
    f = tmp_path / "late.toml"
    f.write_text("n = 5\nkills = ['3@300']\n")
    assert main(["--scenario", str(f), "--t-end-s", "100", "--out", str(tmp_path / "b"),
                 "--quiet"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "--t-end-s 100: scenario key 'kills': '3@300' is at 300 s" in err, err
    f.write_text("t_end_s = 100.0\nkills = ['3@300']\n")
    assert main(["--scenario", str(f), "--out", str(tmp_path / "c"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"scenario file {str(f)!r}: scenario key 'kills': '3@300'" in err, err


@pytest.mark.parametrize(
    "text, key",
    [
        ("nn = 10\n", "nn"),
        ("airspeed_mps = 'fast'\n", "airspeed_mps"),
        ("source_ned_m = [100.0, 0.0, 50.0]\n", "source_ned_m"),
        ("airspeed_mps = 12.0\n", "airspeed_mps"),
        ("n = 10\n[extra]\nx = 1\n", "extra"),
        ("control_hz = 50\n", "control_hz"),
        ("min_separation_m = -5.0\n", "min_separation_m"),
        ("heading_deg = 1e300\n", "heading_deg"),
        ("heading_deg = inf\n", "heading_deg"),
        ("airspeed_mps = nan\n", "airspeed_mps"),
        ("field_scale_m = [1e-9, 1e-9, 1e-9]\n", "field_scale_m"),
        ("source_ned_m = [2500.0, nan, -450.0]\n", "source_ned_m"),
        # aircraft 9's JSBSim seed 2147484 * 1000 + 9 would pass 2^31 - 1
        ("turbulence_seeds = 'per-aircraft'\nseed = 2147484\n", "seed"),
    ],
)
def test_scenario_file_errors_name_the_key(tmp_path, capsys, text, key):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    assert main(["--scenario", str(f), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert key in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_scenario_file_values_are_used(tmp_path):
    f = tmp_path / "ok.toml"
    f.write_text("n = 5\nt_end_s = 30.0\nmodel = 'unicycle'\nseed = 9\n")
    assert main(["--scenario", str(f), "--out", str(tmp_path / "o"), "--quiet", "--t-end-s",
                 "10"]) == 0  # fmt: skip
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert (s["n"], s["seed"], s["t_end_s"], s["model"]) == (5, 9, 10.0, "unicycle")


def test_unwritable_output_refused_before_simulating(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["--n", "4", "--out", str(blocker / "sub"), "--quiet"]) == 2
    assert "cannot be written" in capsys.readouterr().err


def test_an_unknown_airframe_is_refused_naming_the_known_ones(tmp_path, capsys):
    assert main(["--airframe", "rascal", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "unknown airframe 'rascal'" in err and "aerosonde, c172x" in err
    assert "Traceback" not in err and not (tmp_path / "o").exists()


def test_another_airframe_flies_at_its_cruise_airspeed_unless_one_is_given(tmp_path):
    parse = build_parser().parse_args
    sc = config_from_args(parse(["--airframe", "aerosonde"])).scenario
    assert (sc.airframe, sc.airspeed_mps) == ("aerosonde", 25.0)
    sc = config_from_args(parse(["--airframe", "aerosonde", "--airspeed-mps", "20"])).scenario
    assert sc.airspeed_mps == 20.0
    f = tmp_path / "small.toml"
    f.write_text("airframe = 'aerosonde'\nairspeed_mps = 22.0\n")
    assert config_from_args(parse(["--scenario", str(f)])).scenario.airspeed_mps == 22.0
    back = config_from_args(parse(["--airframe", "c172x", "--scenario", str(f)])).scenario
    assert (back.airframe, back.airspeed_mps) == ("c172x", 22.0)  # given, so kept
    sc = config_from_args(parse(["--airframe", "c172x"])).scenario
    assert (sc.airframe, sc.airspeed_mps) == ("c172x", 30.0)


def test_the_default_deployment_keeps_its_density_for_every_swarm_size():
    parse = build_parser().parse_args
    assert SwarmScenario().spread_horizontal_m == 150.0  # ten aircraft: as they always were
    assert SwarmScenario(n=4).spread_horizontal_m == 150.0
    for n in (50, 100, 200):
        sc = config_from_args(parse(["--n", str(n)])).scenario
        assert sc.spread_horizontal_m == pytest.approx(150.0 * (n / 10) ** 0.5)
        p = sc.start_positions_ned_m()  # at least 40 m apart: the old fixed spread refused 100
        gaps = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(n) * 1e9
        assert p.shape == (n, 3) and gaps.min() >= sc.min_separation_m
    given = scenario_from_mapping({"n": 100, "spread_horizontal_m": 600.0})
    assert given.spread_horizontal_m == 600.0
    with pytest.raises(ScenarioError, match="too small for 100 aircraft"):
        SwarmScenario(n=100, spread_horizontal_m=150.0).start_positions_ned_m()


def test_scenario_validation_is_strict():
    with pytest.raises(ScenarioError, match="'speedup'"):
        SwarmScenario(speedup=0.0)
    with pytest.raises(ScenarioError, match="'origin'"):
        SwarmScenario(origin=(95.0, 0.0, 0.0))


@pytest.mark.parametrize(
    "args",
    [
        ["--airspeed-mps", "nan"],  # refused by the scenario
        ["--spread-m", "10"],  # refused by run(), which places the aircraft
        ["--airspeed-mps", "100"],  # refused by the airframe's trim range
        ["--alt-m", "60000"],  # refused by JSBSim's trim, in the runner
    ],
)
def test_input_refused_leaves_no_default_run_directory(tmp_path, monkeypatch, capsys, args):
    monkeypatch.chdir(tmp_path)
    assert main([*args, "--n", "4", "--t-end-s", "2", "--quiet", "--no-plot"]) == 2
    assert "Traceback" not in capsys.readouterr().err
    assert not (tmp_path / "runs").exists() or not list((tmp_path / "runs").iterdir())


@pytest.mark.parametrize(
    "args",
    [
        ["--source-ned", "1e9,0,-450"],  # every reading underflows to 0
        ["--field-scale-m", "1e7"],  # the readings (float32, as sent) equal across the swarm
        ["--model", "unicycle", "--source-ned", "1e9,0,-450"],
    ],
)
def test_a_field_that_vanishes_in_flight_is_a_failed_run_with_its_summary(tmp_path, capsys, args):
    """No ascending direction: the flight fails (exit status 1) and writes what it flew, with
    complete false and the reason, and no traceback anywhere."""
    out = tmp_path / "o"
    assert main([*args, "--n", "4", "--t-end-s", "30", "--out", str(out), "--quiet",
                 "--no-plot"]) == 1  # fmt: skip
    err = capsys.readouterr().err
    assert "Traceback" not in err and "no ascending direction" in err, err
    assert "what was flown is in" in err and "error.log" not in err
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False and s["stopped_by"] == "error"
    assert "no ascending direction" in s["incomplete_reason"]
    assert "L_sigma vanished" in s["incomplete_reason"]
    unicycle = "unicycle" in args
    # the fixed-wing swarm holds its course 5 s, then fails; the paper's law has no course
    assert s["t_flown_s"] == (0.0 if unicycle else pytest.approx(5.04, abs=0.05))
    assert not (out / "error.log").exists()
    with np.load(out / "series.npz") as z:
        assert len(z["t_s"]) == (0 if unicycle else pytest.approx(40, abs=2))
    assert sorted(s["outputs"]) == sorted(
        ["series.npz"] + ([] if unicycle else [f"{i}.tlog" for i in range(1, 5)])
    )


def test_realtime_mode_flies_four_vehicle_processes(tmp_path):
    """--realtime: one `python -m sitl.vehicle` process per aircraft over UDP on loopback, the
    bridge in this process, paced to the wall clock."""
    # 20 s: the closing on the source depends on the wall clock (190 m of the 200 m bar in a
    # loaded CI run over 15 s)
    sc = SwarmScenario(n=4, seed=3, t_end_s=20.0, realtime=True, base_port=15340, gcs_port=0)
    s = run(RunConfig(sc, tmp_path, quiet=True, plot=False, baseline=False))
    assert s["mode"] == "realtime"
    assert s["lost"] == [] and s["failsafes"] == 0
    assert sorted(s["released"]) == [1, 2, 3, 4]
    for sysid, count in s["setpoints_sent"].items():
        assert count >= 20 * (sc.t_end_s - 4.0), (sysid, count)  # >= 20 Hz once engaged
    assert s["dist_centroid_start_m"] - s["dist_centroid_final_m"] > 200.0
    assert 0.5 < s["realtime_factor"] < 1.5
    for i in range(1, 5):
        assert (tmp_path / f"{i}.tlog").stat().st_size > 10_000
    # each vehicle's stderr went to vehicle-<sysid>.log; one with nothing in it is not left
    assert all(p.stat().st_size > 0 for p in tmp_path.glob("vehicle-*.log"))


def test_realtime_mode_flies_four_aerosondes(tmp_path):
    """The small UAV in real time: four `python -m sitl.vehicle --airframe aerosonde` processes
    come up, say what they are, take setpoints and close on the source."""
    sc = scenario_from_mapping(
        dict(airframe="aerosonde", n=4, seed=3, t_end_s=30.0, realtime=True, speedup=2.0,
             base_port=15350, gcs_port=0)
    )  # fmt: skip
    s = run(RunConfig(sc, tmp_path, quiet=True, plot=False, baseline=False))
    assert s["mode"] == "realtime" and s["airframe"] == "aerosonde"
    assert [v["airframe"] for v in s["vehicles"]] == ["aerosonde"] * 4
    assert s["lost"] == [] and s["failsafes"] == 0 and s["crashed"] == []
    assert sorted(s["released"]) == [1, 2, 3, 4]
    # 25 m/s for most of the 30 s: at least 300 m of it closes on the source. (The closing
    # depends on the wall clock, run to run: over 24 s it measured 289-449 m on this machine,
    # the lowest in a loaded run; over 30 s, 427 and 435 m.)
    assert s["dist_centroid_start_m"] - s["dist_centroid_final_m"] > 300.0
