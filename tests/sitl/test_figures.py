"""The run's figures read back: every panel has data and labelled axes, no text outside the
canvas, the events and the limits drawn where the summary and the airframe put them, and
`python -m sitl.plot` redraws a run's panels from series.npz and summary.json alone. The series
are made by hand (no flight): an orbit-like approach of a few aircraft to a source."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sitl import figures, plot
from sitl.outputs import closest_pairs

N, ROWS = 5, 240  # 30 s at 8 Hz
SOURCE = (600.0, 300.0, -250.0)


def hand_series(n: int = N, rows: int = ROWS, consensus: bool = False) -> dict:
    """A series with every array of sitl.outputs.SERIES_KEYS: n aircraft flying from the origin
    towards SOURCE while climbing, then circling it (from t = 20 s)."""
    t = np.arange(rows) / 8.0
    k = np.arange(n)
    frac = np.clip(t / 20.0, 0.0, 1.0)[:, None]
    start = np.stack([40.0 * k, -30.0 * k, -200.0 - 5.0 * k], axis=1)
    pos = start[None] + frac[..., None] * (np.asarray(SOURCE) - start)[None]
    ang = np.maximum(t - 20.0, 0.0)[:, None] * 0.2 + k[None]
    pos[..., 0] += 50.0 * np.sin(ang) * (t[:, None] > 20.0)
    vel = np.gradient(pos, t, axis=0)
    vel[..., 0] += 25.0
    R = np.broadcast_to(np.eye(3), (rows, n, 3, 3)).copy()
    dist = np.linalg.norm(pos - np.asarray(SOURCE), axis=-1)
    centroid = pos.mean(axis=1)
    s = dict(
        t_s=t,
        pos_ned_m=pos,
        vel_ned_mps=vel,
        R_ned_frd=R,
        airspeed_mps=25.0 + np.sin(t)[:, None] + 0.1 * k,
        delta_rad=0.3 * np.exp(-t / 5.0)[:, None] + 0.01 * k + 1.5 * (t[:, None] > 20.0),
        mu_rad=0.2 * np.exp(-t / 4.0)[:, None] + 0.02 * k,
        dist_source_m=dist,
        sigma=np.exp(-dist / 1000.0),
        rate_sp_frd_rps=0.1 * np.stack([np.sin(t), np.cos(t), 0.5 * np.sin(2 * t)], -1)[:, None]
        + np.zeros((rows, n, 3)),
        thrust_sp=np.clip(0.5 + 0.6 * np.sin(t / 3.0), 0.0, 1.0)[:, None] + np.zeros((1, n)),
        bank_cmd_rad=0.3 * np.sin(t / 4.0)[:, None] + np.zeros((1, n)),
        live=np.ones((rows, n), bool),
        commanded=np.ones((rows, n), bool),
        centroid_ned_m=centroid,
        m_d_ned=np.tile([0.8, 0.4, -0.45], (rows, 1)),
        lambda_min_P_m2=200.0 + 0.01 * t,
        dist_centroid_m=np.linalg.norm(centroid - np.asarray(SOURCE), axis=-1),
        turn_side=np.zeros(rows),
        closest_distance_m=closest_pairs(pos)[0],
    )
    if consensus:
        s.update(
            m_d_estimate_ned=np.tile([0.8, 0.4, -0.45], (rows, n, 1)),
            hold_each=np.zeros((rows, n), bool) | (t[:, None] < 3.0),
            m_d_spread_rad=0.1 * np.exp(-t / 6.0),
            graph_connected=t > 2.0,
            n_components=np.where(t > 2.0, 1.0, 2.0),
        )
    return s


def hand_summary(**over) -> dict:
    sc = dict(
        n=N, airframe="aerosonde", model="jsbsim", autopilot="px4", estimator="central",
        ascent="compensated", seed=3, wind_ned_mps=[0.0, 8.0, 0.0], turbulence="moderate",
        kills=["2@12.5"], link_outages=["3@5-8"], min_height_m=150.0, mu_star_rad=0.4,
        source_ned_m=list(SOURCE), field_scale_m=[1200.0, 1200.0, 1200.0], airspeed_mps=25.0,
    )  # fmt: skip
    s = dict(
        n=N, airframe="aerosonde", model="jsbsim", autopilot="px4", seed=3, airspeed_mps=25.0,
        source_ned_m=list(SOURCE), reach_radius_m=127.0, t_reach_s=20.0, delta_star_rad=0.4,
        t_reach_unicycle_s=19.0, alpha_max_deg=9.0, scenario=sc,
    )  # fmt: skip
    s.update(over)
    return s


def _texts(fig):
    """The figure's texts but the tick labels (their boxes are in the axes' tight boxes: a tick
    label of a tick outside the view is kept, not drawn)."""
    from matplotlib.text import Text

    ticks = set()
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis, getattr(ax, "zaxis", None)):
            if axis is not None:
                for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                    ticks.update((id(tick.label1), id(tick.label2)))
    return [a for a in fig.findobj(Text) if a.get_visible() and a.get_text()
            and id(a) not in ticks]  # fmt: skip


def assert_readable(fig, panels):
    """Every panel holds data and has its axes labelled; no text leaves the canvas (each text's
    window extent, and each axes' tight box: every drawn artist, tick labels included), and no
    two panels' tight boxes overlap."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    for name, ax in panels.items():
        assert ax.get_label() == name
        assert ax.lines or ax.collections, f"panel {name} draws nothing"
        assert ax.get_xlabel() and ax.get_ylabel(), f"panel {name} has an unlabelled axis"
        if getattr(ax, "name", "") == "3d":
            assert ax.get_zlabel()
    canvas = fig.bbox

    def inside(box, what):
        assert (
            box.x0 >= canvas.x0 - 0.5
            and box.y0 >= canvas.y0 - 0.5
            and box.x1 <= canvas.x1 + 0.5
            and box.y1 <= canvas.y1 + 0.5
        ), f"{what} leaves the canvas: {box} outside {canvas}"

    for text in _texts(fig):
        box = text.get_window_extent(renderer)
        if box.width > 0 and box.height > 0:
            inside(box, repr(text.get_text()))
    for ax in fig.axes:
        inside(ax.get_tightbbox(renderer), f"axes {ax.get_label()!r}")
    # and no panel (its title, labels, ticks, legend) runs into another
    boxes = {name: ax.get_tightbbox(renderer) for name, ax in panels.items()}
    names = list(boxes)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            w = min(boxes[a].x1, boxes[b].x1) - max(boxes[a].x0, boxes[b].x0)
            h = min(boxes[a].y1, boxes[b].y1) - max(boxes[a].y0, boxes[b].y0)
            assert w <= 1.0 or h <= 1.0, f"panels {a} and {b} overlap by {w:.0f} x {h:.0f} px"


def test_drawn_figure_set_has_every_panel_in_reading_order_with_data_and_labels():
    fig, panels = figures.figure_set(hand_series(), hand_summary(), run_name="r1")
    assert tuple(panels) == figures.PANELS
    assert_readable(fig, panels)
    titles = [panels[p].get_title() for p in figures.PANELS]
    letters = [t.split(")")[0] + ")" for t in titles]
    assert letters == [f"({chr(ord('a') + i)})" for i in range(len(figures.PANELS))]


def test_drawn_consensus_series_adds_its_two_panels_and_closes_up_the_grid():
    fig, panels = figures.figure_set(hand_series(consensus=True), hand_summary())
    assert tuple(panels) == figures.SWARM_PANELS + figures.CONSENSUS_PANELS + (
        figures.FIXED_WING_PANELS
    )
    assert_readable(fig, panels)
    # the graph's share over 5 s windows: disconnected for the first 2 s of 5, then connected
    conn = panels["graph"].lines[0].get_ydata()
    assert conn[0] == pytest.approx(1.0 - 17 / 40) and conn[1] == pytest.approx(1.0)


def test_mosaic_leaves_no_cell_empty_and_puts_the_short_rows_first():
    assert figures._mosaic(list("abcdefg"), 4) == [list("aaaabbbbcccc"), list("dddeeefffggg")]
    assert figures._mosaic(list("abcdefghi"), 4) == [list("abc"), list("def"), list("ghi")]
    assert figures._mosaic(list("abcdefgh"), 4) == [list("abcd"), list("efgh")]
    assert figures._mosaic(list("abcde"), 4) == [list("aaabbb"), list("ccddee")]


def test_drawn_delta_lambda_is_from_its_first_value_as_the_paper_draws_it():
    s = hand_series()
    _, panels = figures.figure_set(s, hand_summary(), sheet="swarm")
    y = panels["lambda"].lines[0].get_ydata()
    np.testing.assert_allclose(y, 0.01 * s["t_s"], atol=1e-9)
    assert "P(0)" in panels["lambda"].get_ylabel()


def test_the_title_says_the_runs_settings():
    t = figures.run_title(hand_summary(), "r7")
    for part in ("5 x aerosonde", "px4", "estimator central", "seed 3", "wind 8 m/s",
                 "turbulence moderate", "2@12.5", "3@5-8", "run r7"):  # fmt: skip
        assert part in t


def test_drawn_events_and_the_orbit_are_marked_on_the_time_axes():
    _, panels = figures.figure_set(hand_series(), hand_summary(), sheet="swarm")
    ax = panels["distance"]
    labels = ax.get_legend_handles_labels()[1]
    assert "reach, 20.0 s" in labels and "kill 2" in labels and "outage 3" in labels
    assert "orbit (after the reach)" in labels
    xs = {float(line.get_xdata()[0]) for line in ax.lines if len(set(line.get_xdata())) == 1}
    assert {20.0, 12.5, 19.0} <= xs  # the reach, the kill, the ideal unicycles' reach


def test_drawn_limits_are_the_airframes():
    from controllers import guidance
    from controllers.airframes import load_airframe

    af = load_airframe("aerosonde")
    lim = guidance.conversion_limits(af)
    _, panels = figures.figure_set(hand_series(), hand_summary(), sheet="fixed_wing")

    def hlines(name):
        ax = panels[name]
        return sorted({round(float(li.get_ydata()[0]), 6) for li in ax.lines
                       if len(set(li.get_ydata())) == 1})  # fmt: skip

    for k, name in enumerate(("roll_rate", "pitch_rate", "yaw_rate")):
        r = math.degrees(lim.max_rate_frd_rps[k])
        assert hlines(name) == pytest.approx([-r, r]), name
    assert lim.max_rate_frd_rps[0] != lim.max_rate_frd_rps[1]  # each axis its own limit
    b = math.degrees(lim.phi_max_rad)
    assert hlines("bank") == pytest.approx([-b, b])
    assert hlines("alpha") == pytest.approx(sorted([math.degrees(af.alpha_limit_rad), 9.0]))
    v_min = guidance.energy_settings(af, 25.0)["v_min_mps"]
    assert hlines("airspeed") == pytest.approx(sorted([v_min, 25.0]))
    assert hlines("height") == pytest.approx([150.0, 250.0])  # the floor, the source


def test_alpha_estimate_is_the_air_velocitys_angle_in_the_body_xz_plane():
    s = hand_series(n=1, rows=3)
    wind = (4.0, 3.0, 1.0)
    # level body: the air velocity (20, 0, +-2) m/s, 2 down (alpha > 0) and 2 up
    s["vel_ned_mps"] = np.array([[[24.0, 3.0, 3.0]], [[24.0, 3.0, -1.0]], [[24.0, 3.0, 1.0]]])
    # the third row pitched up by 0.1 rad in level air flight: alpha = the pitch
    th = 0.1
    s["R_ned_frd"][2, 0] = [[math.cos(th), 0, math.sin(th)], [0, 1, 0], [-math.sin(th), 0,
                                                                     math.cos(th)]]  # fmt: skip
    a = figures.alpha_estimate_rad(s, wind)
    np.testing.assert_allclose(a[:, 0], [math.atan2(2.0, 20.0), math.atan2(-2.0, 20.0), th])
    s["alpha_rad"] = np.array([[0.05], [0.06], [0.07]])
    np.testing.assert_allclose(figures.alpha_estimate_rad(s, wind), s["alpha_rad"])


def test_drawn_series_without_an_array_leaves_its_panel_out():
    s = hand_series()
    for k in ("mu_rad", "bank_cmd_rad", "thrust_sp"):
        del s[k]
    s["something_new"] = np.zeros(ROWS)
    fig, panels = figures.figure_set(s, hand_summary())
    assert "mu" not in panels and "bank" not in panels and "thrust" not in panels
    assert_readable(fig, panels)


def write_run(path, consensus=False):
    path.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path / "series.npz", **hand_series(consensus=consensus))
    (path / "summary.json").write_text(json.dumps(hand_summary()))
    return path


def test_sitl_plot_redraws_the_runs_panels_from_its_files(tmp_path):
    run = write_run(tmp_path / "run")
    assert plot.main([str(run), "--sheet", "fixed_wing", "--format", "svg"]) == 0
    assert (run / "swarm_fixed_wing.svg").read_text().startswith("<?xml")
    out = tmp_path / "all.pdf"
    assert plot.main([str(run), "--out", str(out)]) == 0
    assert out.read_bytes().startswith(b"%PDF")
    fig, panels = plot.redraw(run, "all")
    assert tuple(panels) == figures.PANELS


@pytest.mark.parametrize(
    "argv, words",
    [
        (["{tmp}/nowhere"], "no run directory"),
        (["{tmp}/empty"], "no series.npz"),
        (["{tmp}/run", "--sheet", "bogus"], "bogus"),
        (["{tmp}/run", "--format", "jpg"], "jpg"),
        (["{tmp}/run", "--out", "{tmp}/x.gif"], "x.gif"),
    ],
)
def test_sitl_plot_refuses_a_users_mistake_in_one_line(tmp_path, capsys, argv, words):
    write_run(tmp_path / "run")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit) as exc:
        plot.main([a.format(tmp=tmp_path) for a in argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
