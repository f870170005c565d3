"""`python -m sitl.paper`: both scenarios end to end, the JSON contract, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from importlib import resources

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sitl.paper import SCENARIOS, load_initial, main, simulate

THM_KEYS = {
    "scenario", "feedforward", "n", "dt_s", "tf_s", "k_w", "k1", "k2", "D0_m",
    "lambda_min_P0_m2", "t_s", "delta_rad", "mu_rad", "lambda_min_P_m2",
}  # fmt: skip
SS_KEYS = THM_KEYS | {"dist_centroid_m", "dist_robot_m"}


def shipped(name: str) -> np.ndarray:
    text = resources.files("sitl").joinpath("data").joinpath(name).read_text()
    return np.loadtxt(text.splitlines(), delimiter=",", skiprows=1)


def test_thm_end_to_end(tmp_path, capsys):
    out, png = tmp_path / "thm.json", tmp_path / "thm.png"
    assert main(["thm", "--json", str(out), "--plot", str(png)]) == 0
    assert "k2 = " in capsys.readouterr().out
    r = json.loads(out.read_text())
    assert THM_KEYS <= r.keys() and r["scenario"] == "thm" and r["feedforward"] == "adjoint"
    T, n = 2001, 5
    assert r["n"] == n and len(r["t_s"]) == T and r["t_s"][-1] == pytest.approx(20.0)
    delta, mu, lam = np.array(r["delta_rad"]), np.array(r["mu_rad"]), np.array(r["lambda_min_P_m2"])
    assert delta.shape == mu.shape == (T, n) and lam.shape == (T,)

    # the gains from Prop. 2 / Prop. 3's definitions, recomputed here from the shipped CSV
    data = shipped("thm_initial.csv")
    x = data[:, 1:4] - data[:, 1:4].mean(axis=0)
    D0 = np.max(np.linalg.norm(x, axis=1))
    lam0 = np.linalg.eigvalsh(x.T @ x / n)[0]
    assert r["k1"] == r["k_w"] == pytest.approx(np.sqrt(2) * (np.pi / 20) / 0.4)
    assert r["D0_m"] == pytest.approx(D0) and r["lambda_min_P0_m2"] == pytest.approx(lam0)
    assert r["k2"] == pytest.approx(2 * np.pi * 0.6 / (-D0 + np.sqrt(D0**2 + lam0)), rel=1e-9)
    assert (r["k2"], r["D0_m"], r["lambda_min_P0_m2"]) == pytest.approx(
        (189.80, 1.7675, 0.07061), rel=1e-4
    )

    # row 0 is the initial state against R_d(0) = B(m_d0) (scipy as the oracle for the angle)
    vx = vy = 1 / np.sqrt(2)
    s = 1 / np.sqrt(2)  # README's B(m_d0): n = (1/2, -1/2, -s), z = -n, y = z x m
    R_d0 = np.column_stack([[vx, vy, 0.0], [-0.5, 0.5, -s], [-0.5, 0.5, s]])
    R0 = Rotation.from_matrix(data[:, 4:].reshape(-1, 3, 3))
    mu0 = (Rotation.from_matrix(R_d0).inv() * R0).magnitude()
    np.testing.assert_allclose(mu[0], mu0, atol=1e-9)
    np.testing.assert_allclose(np.array(r["pos_m"])[0], data[:, 1:4])

    # Prop. 2: every delta_i enters [0, delta_star] and stays; deployment stays non-degenerate
    outside = delta > 0.4
    last_out = T - 1 - np.argmax(outside[::-1], axis=0)
    assert np.all(outside.any(axis=0))  # they start outside ...
    assert np.all(last_out * r["dt_s"] < 10.0)  # ... and are inside for good well before tf
    assert np.all(mu[-500:] <= 0.4 / np.sqrt(2) + 1e-3)  # the ultimate bound omega_m_max / k1
    assert lam.min() >= 0.99 * lam0 > 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_ss_end_to_end_both_feedforwards(tmp_path):
    finals = {}
    for ff in ("adjoint", "body"):
        out = tmp_path / f"ss_{ff}.json"
        assert main(["ss", "--feedforward", ff, "--json", str(out)]) == 0
        r = json.loads(out.read_text())
        assert SS_KEYS <= r.keys() and r["feedforward"] == ff and r["n"] == 10
        T = 1501
        d_c, d_r = np.array(r["dist_centroid_m"]), np.array(r["dist_robot_m"])
        pos = np.array(r["pos_m"])
        assert d_c.shape == (T,) and d_r.shape == (T, 10) and np.array(r["mu_rad"]).shape == (T, 10)
        np.testing.assert_allclose(d_r, np.linalg.norm(pos - [50.0, 20.0, 40.0], axis=-1))
        # the approach: the centroid closes on the source at nearly the robots' speed
        assert np.all(np.diff(d_c[:1000]) < 0)
        assert d_c[0] - d_c[1000] > 0.9 * 15.0 * 10.0
        assert d_c[-1] < 0.1 * d_c[0]
        assert min(r["lambda_min_P_m2"]) > 0.1 * r["lambda_min_P0_m2"]
        finals[ff] = d_c[-1]
    assert finals["adjoint"] != finals["body"]


def test_batched_swarms_equal_looped():
    for name in ("thm", "ss"):
        scn = SCENARIOS[name]
        ic = load_initial(scn)
        rng = np.random.default_rng(4)
        p = np.stack([ic.pos_m, ic.pos_m + rng.normal(scale=2.0, size=ic.pos_m.shape)])
        R = np.stack([ic.R, ic.R[::-1]])
        kw = {"k_w": 1.3, "feedforward": "adjoint", "dt_s": 0.01, "n_steps": 60}
        both = simulate(scn, p, R, **kw)
        for b in range(2):
            one = simulate(scn, p[b], R[b], **kw)
            np.testing.assert_allclose(both.pos_m[:, b], one.pos_m, atol=1e-12)
            np.testing.assert_allclose(both.mu_rad[:, b], one.mu_rad, atol=1e-12)
            np.testing.assert_allclose(both.lambda_min_P_m2[:, b], one.lambda_min_P_m2, atol=1e-9)


HEADER = "robot,p_x,p_y,p_z,R11,R12,R13,R21,R22,R23,R31,R32,R33\n"
ROWS = [  # a non-degenerate tetrahedron, identity attitudes
    [1, 0.0, 0.0, 0.0], [2, 1.0, 0.0, 0.0], [3, 0.0, 1.0, 0.0], [4, 0.0, 0.0, 1.0]
]  # fmt: skip


def csv_text(rows=ROWS, R=None, header=HEADER) -> str:
    lines = [header.rstrip("\n")]
    for i, row in enumerate(rows):
        Ri = np.eye(3) if R is None else R[i]
        lines.append(",".join(str(v) for v in list(row) + list(np.ravel(Ri))))
    return "\n".join(lines) + "\n"


def tilted(dev: float) -> list[np.ndarray]:
    R = [np.eye(3) for _ in ROWS]
    R[2] = np.eye(3) + np.array([[0, dev, 0], [0, 0, 0], [0, 0, 0]])
    return R


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (
            csv_text().replace("1.0,0.0,0.0,1", "1.0,0.0,0.0,x", 1),
            "line 3, column 5 (R11): 'x.0' is not a number",
        ),
        (csv_text().replace("\n3,", "\n3,nan,", 1), "line 4:"),  # 14 fields
        (csv_text().replace("2,1.0,0.0,0.0", "2,1.0,inf,0.0"), "line 3, column 3 (p_y)"),
        (csv_text(header=HEADER.replace("R23", "R32a")), "line 1, column 10: unknown column"),
        (
            csv_text(header=HEADER.replace(",R33", "")).replace(",1.0\n", "\n"),
            "lacks column(s) R33",
        ),
        ("# nothing\n", "empty file"),
        (csv_text(R=tilted(0.3)), "line 4, columns R11-R33: R is off SO(3) by 0.1"),
        (csv_text([[1, 0, 0, 0], [2, 1, 0, 0], [3, 0, 1, 0], [4, 1, 1, 0]]), "lambda_min(P0) = "),
    ],
)
def test_bad_initial_csv_exits_2_with_one_line_naming_it(tmp_path, capsys, text, expected):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    assert main(["thm", "--initial", str(path), "--tf", "0.05"]) == 2
    err = capsys.readouterr().err
    assert expected in err and err.count("\n") == 1 and "Traceback" not in err


def test_slightly_off_rotations_are_projected_with_a_warning(tmp_path, capsys):
    path = tmp_path / "tilted.csv"
    path.write_text(csv_text(R=tilted(1e-3)))
    out = tmp_path / "o.json"
    assert main(["thm", "--initial", str(path), "--tf", "0.05", "--json", str(out)]) == 0
    err = capsys.readouterr().err
    assert "projected onto SO(3)" in err and "largest deviation 0.000" in err and "line 4" in err
    r = json.loads(out.read_text())
    assert r["n"] == 4 and len(r["t_s"]) == 6


@pytest.mark.parametrize(
    "argv",
    [["thm", "--dt", "0"], ["thm", "--tf", "-1"], ["thm", "--initial", "/nonexistent/x.csv"],
     ["orbit"], ["ss", "--feedforward", "adjunct"]],
)  # fmt: skip
def test_bad_arguments_exit_2(argv, capsys):
    assert main(argv) == 2
    assert "Traceback" not in capsys.readouterr().err


def test_cli_process_reports_a_user_error_without_traceback(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text(csv_text(R=tilted(0.5)))
    proc = subprocess.run(
        [sys.executable, "-m", "sitl.paper", "ss", "--initial", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stderr.startswith("sitl.paper: error: ") and proc.stderr.count("\n") == 1


def test_every_legend_of_the_paper_figure_is_inside_its_axes():
    from sitl.paper import PaperConfig, figure, run

    fig = figure(run(PaperConfig("ss", tf_s=2.0)))
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    legends = 0
    for ax in fig.axes:
        leg = ax.get_legend()
        if leg is None:
            continue
        legends += 1
        box, inside = leg.get_window_extent(renderer), ax.get_window_extent(renderer)
        assert inside.x0 <= box.x0 and box.x1 <= inside.x1, ax.get_ylabel()
        assert inside.y0 <= box.y0 and box.y1 <= inside.y1, ax.get_ylabel()
    assert legends == 3  # delta*, mu*, centroid
    ax3 = fig.axes[-1]
    assert ax3.get_legend() is None and any("source" in t.get_text() for t in ax3.texts)
