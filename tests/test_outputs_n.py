"""Figures, animation and run directories for any robot count (issue 11, "Outputs").

Real short simulations of 3 robots (triangle and frame definitions), 6, 10 (robot 7
kicked) and 20 robots, run once per module. The tests check what a reader relies on: one
distinguishable colour per robot, the same in every figure and in the animation; the
formation polygon through the robots' positions; per-robot panels that become max,
median and the worst robot (named) above six robots; the frame definition's cluster
errors; valid PNG/SVG files.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from matplotlib.colors import to_hex, to_rgb

from clustersync.errors import RangeError, ShapeError
from clustersync.formations import preset_positions
from clustersync.io import write_run
from clustersync.kinematics import cluster_names
from clustersync.plotting import (
    FIGURE_KINDS,
    error_norms,
    figures,
    formation_positions,
    plot_cluster_errors,
    plot_orientation_errors,
    plot_paths,
    plot_sync_errors,
    plot_tracking_errors,
    plot_velocities,
    plot_wheel_speeds,
    save_figures,
)
from clustersync.render import TopView, animate
from clustersync.robotstyle import (
    ROBOT_COLORS,
    SUMMARY_ABOVE,
    closed_outline,
    outline_order,
    robot_color,
    robot_marker,
    robot_summary,
)
from clustersync.sim import simulate

from conftest import assert_png, assert_svg, sc

KICKED = 7  # robot kicked in the 10-robot run (1-based)


@pytest.fixture(scope="module")
def runs():
    """Recorded 8-s runs (mode B, so the references are the IK of c_d) by name."""
    b = {"controller__mode": "B", "duration": 8}
    return {
        "tri3": simulate(sc("s1", **b)),
        "frame3": simulate(sc("s1", formation__definition="frame", **b)),
        "n6": simulate(sc("s1", robots__count=6, **b)),
        "n10": simulate(sc("s6", robots__count=10, disturbances__0__robot=KICKED,
                           disturbances__0__time=3.0, **b)),
        "n20": simulate(sc("s1", robots__count=20, **b)),
    }


# ---------------------------------------------------------------------------------------
# the palette


def _lab(hex_colors) -> np.ndarray:
    """CIELAB (D65) of sRGB colours, from the standard formulas."""
    rgb = np.array([to_rgb(c) for c in hex_colors])
    lin = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    xyz = lin @ np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722],
                          [0.0193, 0.1192, 0.9505]]).T / np.array([0.9505, 1.0, 1.089])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.column_stack([116 * f[:, 1] - 16, 500 * (f[:, 0] - f[:, 1]),
                            200 * (f[:, 1] - f[:, 2])])


def test_palette_has_20_distinguishable_colours():
    assert len(ROBOT_COLORS) == 20 == len({c.lower() for c in ROBOT_COLORS})
    assert ROBOT_COLORS[:3] == ("#1f77b4", "#d62728", "#2ca02c")  # the 3-robot figures
    lab = _lab(ROBOT_COLORS)
    d = np.linalg.norm(lab[:, None] - lab[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    assert d.min() > 15.0  # CIE76 ΔE: well above "just noticeable" (≈ 2.3)
    # none is close to the greys of the formation outlines or to the white background
    grey = _lab(["#333333", "#808080", "#ffffff"])
    assert np.linalg.norm(lab[:, None] - grey[None], axis=-1).min() > 15.0
    assert 25.0 < lab[:, 0].min() and lab[:, 0].max() < 80.0  # visible on white


def test_colour_and_marker_pairs_stay_unique_up_to_50_robots():
    pairs = [(robot_color(i), robot_marker(i)) for i in range(50)]
    assert len(set(pairs)) == 50
    assert [robot_color(i) for i in range(20)] == list(ROBOT_COLORS)
    assert {robot_marker(i) for i in range(20)} == {"o"}
    assert robot_color(20) == robot_color(0) and robot_marker(20) != robot_marker(0)


# ---------------------------------------------------------------------------------------
# the formation polygon


def test_outline_order_of_the_presets():
    np.testing.assert_array_equal(outline_order(preset_positions("polygon", 6)), range(6))
    np.testing.assert_array_equal(outline_order(preset_positions("polygon", 3)), [0, 1, 2])
    # a wedge (robot 1 at the tip, 2, 4, 6 left, 3, 5, 7 right): down one arm, up the other
    np.testing.assert_array_equal(outline_order(preset_positions("wedge", 7)),
                                  [0, 1, 3, 5, 6, 4, 2])
    # any rigid motion of the formation visits the robots in the same order
    P = preset_positions("wedge", 7)
    for th in np.linspace(-3.0, 3.0, 7):
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        np.testing.assert_array_equal(outline_order(P @ R.T + (4.0, -2.0)),
                                      [0, 1, 3, 5, 6, 4, 2])
    # batch axes lead; every row is a permutation starting at robot 1
    grid = np.stack([preset_positions(s, 9) for s in ("grid", "line", "column", "polygon")])
    o = outline_order(grid)
    assert o.shape == (4, 9) and (o[:, 0] == 0).all()
    assert (np.sort(o, axis=-1) == np.arange(9)).all()


def test_closed_outline_and_bad_shapes():
    P = preset_positions("polygon", 5)
    c = closed_outline(P)
    assert c.shape == (6, 2)
    np.testing.assert_array_equal(c[0], c[-1])
    np.testing.assert_array_equal(c[:-1], P)
    with pytest.raises(ShapeError, match="points"):
        outline_order(np.zeros((4, 3)))
    with pytest.raises(ShapeError, match="order"):
        closed_outline(P, [0, 1, 2])


def _outlines(ax, gid):
    return [ln.get_xydata() for ln in ax.lines if ln.get_gid() == gid]


@pytest.mark.parametrize("name", ["tri3", "frame3", "n6", "n20"])
def test_paths_polygons_join_the_robots(runs, name):
    res = runs[name]
    n = res.n_robots
    P = res.poses[0, :, :, :2]
    desired = formation_positions(res)
    # mode B: the robots' references are the IK of c_d, so this checks the definition used
    np.testing.assert_allclose(desired, res.diagnostics.r_d[0], atol=1e-9)
    ax = plot_paths(res, every=2.0).axes[0]
    actual, wanted = _outlines(ax, "formation_actual"), _outlines(ax, "formation_desired")
    steps = range(0, len(res.t), round(2.0 / res.dt))
    assert len(actual) == len(wanted) == len(steps)
    for k, a, d in zip(steps, actual, wanted, strict=True):
        assert a.shape == d.shape == (n + 1, 2)
        np.testing.assert_array_equal(a[0], a[-1])
        # n vertices, each a robot: the same robots in the same order in both polygons
        idx = [int(np.argmin(np.linalg.norm(P[k] - v, axis=-1))) for v in a[:-1]]
        assert sorted(idx) == list(range(n))
        np.testing.assert_allclose(a[:-1], P[k, idx], atol=1e-12)
        np.testing.assert_allclose(d[:-1], desired[k, idx], atol=1e-12)
        if n == 3:  # the triangle, as before
            assert idx in ([0, 1, 2], [0, 2, 1])
        if name == "n6":  # a regular polygon is joined in formation order
            assert idx == list(range(6))


def test_paths_of_20_robots_have_20_colours_and_numbers(runs):
    res = runs["n20"]
    ax = plot_paths(res).axes[0]
    paths = {int(ln.get_gid().split("_")[1]): ln for ln in ax.lines
             if str(ln.get_gid()).startswith("path_")}
    assert sorted(paths) == list(range(1, 21))
    colours = [to_hex(paths[i + 1].get_color()) for i in range(20)]
    assert len(set(colours)) == 20
    assert colours == [to_hex(c) for c in ROBOT_COLORS]
    for i in range(20):
        np.testing.assert_array_equal(paths[i + 1].get_xydata(), res.poses[0, :, i, :2])
    # numbered at their final positions (above six robots), in their colour, no legend rows
    labels = {t.get_text(): t for t in ax.texts if t.get_gid() == "robot_label"}
    assert sorted(labels, key=int) == [str(i) for i in range(1, 21)]
    for i in range(20):
        t = labels[str(i + 1)]
        np.testing.assert_allclose(t.xy, res.poses[0, -1, i, :2])
        assert to_hex(t.get_color()) == ROBOT_COLORS[i]
    legend_texts = [t.get_text() for t in ax.figure.legends[0].get_texts()]
    assert not any(t.startswith("robot ") for t in legend_texts)
    assert "20 robot paths (numbered at the end)" in legend_texts


def test_paths_of_six_robots_keep_the_legend(runs):
    ax = plot_paths(runs["n6"]).axes[0]
    legend_texts = [t.get_text() for t in ax.figure.legends[0].get_texts()]
    assert [t for t in legend_texts if t.startswith("robot ")] == [f"robot {i}"
                                                                   for i in range(1, 7)]
    assert not [t for t in ax.texts if t.get_gid() == "robot_label"]


# ---------------------------------------------------------------------------------------
# per-robot panels and their summary


def _by_gid(ax, gid):
    (ln,) = [ln for ln in ax.lines if ln.get_gid() == gid]
    return ln


def test_robot_summary_by_hand():
    t = np.array([0.0, 1.0, 2.0])
    x = np.array([[1.0, -3.0, 0.5], [2.0, 0.0, -0.5], [0.0, 1.0, 4.0]])
    s = robot_summary(t, x)
    np.testing.assert_array_equal(s["max"], [3.0, 2.0, 4.0])
    np.testing.assert_array_equal(s["median"], [1.0, 0.5, 1.0])
    # ∫|x| dt (trapezoid): robot 1: 2.5, robot 2: 2.0, robot 3: 2.75
    assert s["worst"] == 2
    np.testing.assert_array_equal(s["worst_curve"], [0.5, 0.5, 4.0])
    # by peak: robot 3 (4.0), whose curve is the same
    assert robot_summary(t, x, by="peak")["worst"] == 2
    # ties: equal peaks go to the larger integral, equal both to the lowest index
    y = np.array([[3.0, 0.0, 3.0], [0.0, 3.0, 3.0], [0.0, 0.0, 0.0]])
    assert robot_summary(t, y, by="peak")["worst"] == 2
    assert robot_summary(t, y[:, :2], by="peak")["worst"] == 1  # 1.5 + 1.5 > 1.5
    assert robot_summary(t, np.ones((3, 4)))["worst"] == 0
    with pytest.raises(ShapeError, match="values"):
        robot_summary(t, x[:2])
    with pytest.raises(RangeError, match="by"):
        robot_summary(t, x, by="mean")


PER_ROBOT = {
    plot_tracking_errors: lambda D: [D.e[0, ..., 0], D.e[0, ..., 1]],
    plot_orientation_errors: lambda D: [D.e_q[0]],
    plot_sync_errors: lambda D: [D.delta[0, ..., 0], D.delta[0, ..., 1]],
    plot_velocities: lambda D: [D.v[0], D.omega[0]],
    plot_wheel_speeds: lambda D: [D.wheels[0, ..., 0], D.wheels[0, ..., 1]],
}


@pytest.mark.parametrize("plot", list(PER_ROBOT), ids=lambda f: f.__name__)
def test_per_robot_panels_become_a_summary_above_six(runs, plot):
    res = runs["n10"]
    assert res.n_robots > SUMMARY_ABOVE
    fig = plot(res)
    signals = PER_ROBOT[plot](res.diagnostics)
    assert len(fig.axes) == len(signals)
    assert fig.get_suptitle().endswith("(10 robots)")
    for ax, x in zip(fig.axes, signals, strict=True):
        assert not [ln for ln in ax.lines if ln.get_label().startswith("robot ")]
        mag = np.abs(x)
        np.testing.assert_array_equal(_by_gid(ax, "summary_max").get_ydata(), mag.max(axis=1))
        np.testing.assert_array_equal(_by_gid(ax, "summary_median").get_ydata(),
                                      np.median(mag, axis=1))
        # the worst robot: of an error, the largest integral of |x| (here by the rectangle
        # rule); of a command, the highest peak, ties to the larger integral
        if plot in (plot_velocities, plot_wheel_speeds):
            word, peak = "peak", mag.max(axis=0)
            tied = np.flatnonzero(peak == peak.max())
            worst = int(tied[np.argmax(mag[:, tied].sum(axis=0))])
        else:
            word, worst = "worst", int(np.argmax(mag.sum(axis=0)))
        w = _by_gid(ax, "summary_worst")
        np.testing.assert_array_equal(w.get_ydata(), mag[:, worst])
        assert to_hex(w.get_color()) == ROBOT_COLORS[worst]
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert f"{word}: robot {worst + 1}" in labels
        assert "max over 10 robots" in labels and "median" in labels
        assert ax.get_ylim()[0] == 0.0  # magnitudes
        assert ax.get_ylabel().startswith("|")


def test_the_kicked_robot_is_named_the_worst(runs):
    """Robot 7 is kicked by (0.15, 0.10) m at t = 3 s: it is the worst tracker, and the
    legend says so."""
    for ax in plot_tracking_errors(runs["n10"]).axes:
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert f"worst: robot {KICKED}" in labels


def test_limit_lines_of_the_summary_are_positive(runs):
    res = runs["n10"]
    lim = res.scenarios[0].robot().wheel_speed_max
    for ax in plot_wheel_speeds(res).axes:
        limits = [float(ln.get_ydata()[0]) for ln in ax.lines
                  if ln.get_gid() == "wheel_speed_limit"]
        assert limits == pytest.approx([lim])
        assert ax.get_ylim()[1] > lim  # the limit is in view


def test_six_robots_keep_one_curve_each(runs):
    res = runs["n6"]
    fig = plot_tracking_errors(res)
    e = res.diagnostics.e[0]
    for side, ax in enumerate(fig.axes):
        curves = [ln for ln in ax.lines if ln.get_label().startswith("robot ")]
        assert [c.get_label() for c in curves] == [f"robot {i}" for i in range(1, 7)]
        assert [to_hex(c.get_color()) for c in curves] == list(ROBOT_COLORS[:6])
        for i, c in enumerate(curves):
            np.testing.assert_array_equal(c.get_ydata(), e[:, i, side])
        assert not [ln for ln in ax.lines if str(ln.get_gid()).startswith("summary")]
    assert fig.get_suptitle().endswith("tracking errors")


# ---------------------------------------------------------------------------------------
# cluster errors of the frame definition


def _local(P, theta):
    """Local coordinates (a, b) in the cluster frame: e_x = (cos θ, −sin θ),
    e_y = (sin θ, cos θ), θ_c clockwise from +y."""
    rel = P - P.mean(axis=-2, keepdims=True)
    ex = np.stack([np.cos(theta), -np.sin(theta)], -1)[..., None, :]
    ey = np.stack([np.sin(theta), np.cos(theta)], -1)[..., None, :]
    return np.stack([(rel * ex).sum(-1), (rel * ey).sum(-1)], -1)


@pytest.mark.parametrize("name", ["frame3", "n10"])
def test_frame_cluster_errors(runs, name):
    res = runs[name]
    n = res.n_robots
    assert res.scenarios[0].definition == "frame"
    names = cluster_names(n, "frame")
    D = res.diagnostics
    e = D.e_c[0]
    ax = plot_cluster_errors(res).axes
    assert [a.get_ylabel() for a in ax] == [
        "centroid error (m)", r"$e_{\theta_c}$ (rad)", "shape error (m)",
        "place error in the cluster frame (m)"]
    norm, d1 = ax[2].lines[:2]
    np.testing.assert_allclose(norm.get_ydata(), np.linalg.norm(e[:, 3 + n:], axis=-1))
    assert norm.get_label() == rf"$\|e_s\|$ ({2 * n - 3} shape errors)"
    np.testing.assert_array_equal(d1.get_ydata(), e[:, names.index("d_1")])
    # each robot's place error, from the positions (measured, as the controller saw them)
    place = np.linalg.norm(_local(formation_positions(res), D.c_d[0, :, 2])
                           - _local(res.measured[0, :, :, :2], D.c[0, :, 2]), axis=-1)
    if n <= SUMMARY_ABOVE:
        curves = [ln for ln in ax[3].lines if ln.get_label().startswith("robot ")]
        assert len(curves) == n
        for i, c in enumerate(curves):
            np.testing.assert_allclose(c.get_ydata(), place[:, i], atol=1e-9)
    else:
        np.testing.assert_allclose(_by_gid(ax[3], "summary_max").get_ydata(),
                                   place.max(axis=1), atol=1e-9)
        labels = [t.get_text() for t in ax[3].get_legend().get_texts()]
        assert f"worst: robot {int(np.argmax(place.sum(axis=0))) + 1}" in labels
    np.testing.assert_allclose(error_norms(res)["shape"],
                               np.linalg.norm(e[:, 3 + n:], axis=-1))


def test_triangle_cluster_errors_keep_p_q_beta(runs):
    ax = plot_cluster_errors(runs["tri3"]).axes
    assert ax[3].get_ylabel() == r"shape angle error $e_{\beta_c}$ (rad)"
    assert [ln.get_label() for ln in ax[2].lines] == ["$e_p$", "$e_q$"]


# ---------------------------------------------------------------------------------------
# files


def _saves(res, kinds, directory):
    written = save_figures(figures(res, kinds=kinds), directory, ("png", "svg"), dpi=60)
    assert set(written) == {f"{k}.{f}" for k in kinds for f in ("png", "svg")}
    for nm, p in written.items():
        (assert_png(p, min_bytes=5_000) if nm.endswith(".png") else assert_svg(p))


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_figures_of_20_robots_save(runs, tmp_path):
    _saves(runs["n20"], ["paths", "cluster_errors", "wheel_speeds"], tmp_path)


@pytest.mark.slow  # ~5 s each: every figure as PNG and SVG
@pytest.mark.parametrize("name", ["frame3", "n10", "n20"])
def test_every_figure_of_n_robots_saves(runs, name, tmp_path):
    _saves(runs[name], list(FIGURE_KINDS), tmp_path)


def test_write_run_names_the_count_and_definition(runs, tmp_path):
    for name, n, dfn in (("frame3", 3, "frame"), ("tri3", 3, "triangle"), ("n20", 20, "frame")):
        w = write_run(runs[name], tmp_path / name, figures=False, timeseries=False)
        doc = json.loads(w["metrics"].read_text(encoding="utf-8"))
        assert (doc["robots"], doc["definition"]) == (n, dfn)


# ---------------------------------------------------------------------------------------
# the animation


def test_top_view_of_20_robots(runs):
    res = runs["n20"]
    view = TopView(res)
    assert [to_hex(b.get_facecolor()) for b in view.bodies] == list(ROBOT_COLORS)
    assert [to_hex(tr.get_color()) for tr in view.trails] == list(ROBOT_COLORS)
    assert [t.get_text() for t in view.numbers] == [str(i) for i in range(1, 21)]
    k = len(res.t) - 1
    img = view.frame(k)
    assert img.shape == (500, 500, 3) and img.dtype == np.uint8
    P = res.poses[0, k]
    order = outline_order(formation_positions(res)[k])
    np.testing.assert_allclose(view.actual_line.get_xydata(), closed_outline(P[:, :2], order))
    np.testing.assert_allclose(view.desired_line.get_xydata(),
                               closed_outline(formation_positions(res)[k], order))
    assert view.actual_line.get_xydata().shape == (21, 2)
    # each body is drawn in its colour: the pixel one body-size ahead of the robot
    nose = P[:, :2] + TopView.size * np.column_stack([np.cos(P[:, 2]), np.sin(P[:, 2])])
    px = view.ax.transData.transform(nose)
    rows = np.round(view.fig.bbox.height - px[:, 1]).astype(int)
    cols = np.round(px[:, 0]).astype(int)
    got = img[rows, cols].astype(float)
    want = np.array([to_rgb(c) for c in ROBOT_COLORS]) * 255
    assert np.abs(got - want).max() < 12


def test_top_view_of_three_robots_is_the_triangle(runs):
    res = runs["tri3"]
    view = TopView(res)
    assert view.numbers == []
    view.frame(0)
    a = view.actual_line.get_xydata()
    assert a.shape == (4, 2)
    P = res.poses[0, 0, :, :2]
    assert any(np.allclose(a[:-1], P[list(p)]) for p in itertools.permutations(range(3))
               if p[0] == 0)


def test_animate_20_robots_writes_every_frame(runs, tmp_path, no_ffmpeg):
    from PIL import Image

    res = runs["n20"]
    path = animate(res, tmp_path / "a", fps=2, progress=False)
    assert path.suffix == ".gif"
    with Image.open(path) as im:
        assert im.n_frames == len(range(0, len(res.t), round(10.0 / 2 / res.dt)))
        assert im.size == (500, 500)


def test_mujoco_render_of_six_robots_paints_them(runs):
    from clustersync.errors import ClusterSyncError
    from clustersync.physics.world import PhysicsWorld, mujoco
    from clustersync.render import _paint_robots, render_frames

    res = runs["n6"]
    world = PhysicsWorld(res.scenarios[0].robot(), res.poses[0, 0], markers=True)
    _paint_robots(world.model, 6)
    m = world.model
    for i in range(6):
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"chassis{i + 1}")
        np.testing.assert_allclose(m.geom_rgba[g, :3], to_rgb(ROBOT_COLORS[i]), atol=1e-6)
    try:
        frames = list(render_frames(res, fps=1, speedup=4.0, size=120))
    except ClusterSyncError as exc:  # pragma: no cover - no headless GL here
        pytest.skip(str(exc))
    assert len(frames) == len(range(0, len(res.t), round(4.0 / res.dt)))
    assert all(f.shape == (120, 120, 3) for f in frames)


# ---------------------------------------------------------------------------------------
# the gain map for n robots


@pytest.mark.parametrize("n", [2, 3, 4, 6, 10])
def test_gain_map_region_is_where_the_paper_S_G_is_positive_definite(n):
    from clustersync.gains import paper_sync_matrix
    from clustersync.plotting import _paper_pd_region

    axis = np.linspace(-1.3, 1.3, 27)
    for mu, beta in ((1.0, 1.0), (0.7, 1.2)):
        region = _paper_pd_region(axis[:, None], axis[None, :], mu, beta, n)
        eig = np.array([[np.linalg.eigvalsh(paper_sync_matrix(n, mu, a, beta, b)).min()
                         for b in axis] for a in axis])
        sure = np.abs(eig) > 1e-9  # grid points on the boundary are left out
        np.testing.assert_array_equal(region[sure], eig[sure] > 0)


def test_gain_map_of_six_robots_draws_the_generalized_interval():
    from matplotlib.patches import Rectangle

    from clustersync.plotting import plot_gain_map

    axis = np.linspace(-1.0, 1.0, 5)
    conv = np.zeros((5, 5), bool)
    fig = plot_gain_map(axis, axis, conv, n=6)
    (rect,) = [p for p in fig.axes[0].patches if isinstance(p, Rectangle)
               and not p.get_fill()]
    # β̄ ∈ (max(−(L−1)β, −(L+1)β/(n−1)), (L−1)β/(n−1)) = (−0.6, 0.2) for L = 2, β = 1
    assert rect.get_x() == pytest.approx(-0.6) and rect.get_width() == pytest.approx(0.8)
    assert fig.axes[0].get_title().endswith("n = 6)")
    (rect3,) = [p for p in plot_gain_map(axis, axis, conv).axes[0].patches
                if isinstance(p, Rectangle) and not p.get_fill()]
    assert (rect3.get_x(), rect3.get_width()) == pytest.approx((-1.0, 1.5))  # (70)
