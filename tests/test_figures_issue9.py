"""Figures and videos a newcomer tripped over (issue 9): the kick on the paths plot, error
labels, the wheel-speed figure, the gain-map legend, the compare title, video progress."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.text import Annotation

from clustersync import plotting
from clustersync.plotting import (
    FIGURE_KINDS,
    figures,
    kick_displacements,
    overlay_title,
    plot_cluster_errors,
    plot_gain_map,
    plot_overlay,
    plot_paths,
    plot_wheel_speeds,
)
from clustersync.render import animate
from clustersync.scenario import load_scenario, with_overrides
from clustersync.sim import simulate

from conftest import sc, step_index

KICK_TIME = 10.0


@pytest.fixture(scope="module")
def kicked(s6_kicked):
    """S6 cut to 20 s with its kick (robot 2, dx = 0.15, dy = 0.10) moved to t = 10 s."""
    (kick,) = s6_kicked.scenarios[0].disturbances
    assert kick.time == KICK_TIME
    return s6_kicked


def _kick_spec(res):
    (kick,) = res.scenarios[0].disturbances
    assert kick.kind == "kick"
    return kick


# ---------------------------------------------------------------------------------------
# the kick on the paths plot


def test_kick_displacement_is_where_the_robot_jumped(kicked):
    kick = _kick_spec(kicked)
    ((t, i, before, after),) = kick_displacements(kicked)
    assert t == KICK_TIME and i == kick.robot - 1
    k = step_index(KICK_TIME, kicked.dt)
    np.testing.assert_array_equal(after, kicked.poses[0, k, i, :2])
    np.testing.assert_allclose(after - before, (kick.dx, kick.dy), atol=1e-12)
    # independent of the engine's timing rule: the recorded path jumps by (dx, dy) there
    # (plus one control step of motion, ≤ v_max·dt)
    jump = kicked.poses[0, k, i, :2] - kicked.poses[0, k - 1, i, :2]
    v_dt = kicked.scenarios[0].robot().v_max * kicked.dt
    np.testing.assert_allclose(jump, (kick.dx, kick.dy), atol=v_dt)


def test_paths_plot_marks_the_kick_with_an_arrow(kicked):
    ((_, i, before, after),) = kick_displacements(kicked)
    ax = plot_paths(kicked).axes[0]
    kicks = [a for a in ax.texts if isinstance(a, Annotation) and a.get_text().startswith("kick")]
    assert len(kicks) == 1
    ann = kicks[0]
    assert ann.get_text() == "kick t = 10 s"
    np.testing.assert_allclose(ann.xy, after)  # arrow head: after the kick
    np.testing.assert_allclose(ann.xyann, before)  # tail (and label): before it
    assert ann.arrow_patch is not None
    assert ann.get_color() == plotting.ROBOT_COLORS[i]


def test_paths_plot_without_kicks_has_no_kick_mark():
    res = simulate(sc("s1", duration=5))
    assert kick_displacements(res) == []
    ax = plot_paths(res).axes[0]
    assert not [a for a in ax.texts if a.get_text().startswith("kick")]


# ---------------------------------------------------------------------------------------
# labels say what the curve is


def test_cluster_error_panels_are_labelled_as_errors(kicked):
    ax = plot_cluster_errors(kicked).axes
    assert ax[1].get_ylabel() == r"$e_{\theta_c}$ (rad)"
    assert [a.get_ylabel() for a in ax] == [
        "centroid error (m)", r"$e_{\theta_c}$ (rad)", "shape error (m)",
        r"shape angle error $e_{\beta_c}$ (rad)"]
    # the θ_c panel's curve is e_c[:, 2], the error, not θ_c itself
    np.testing.assert_array_equal(ax[1].lines[0].get_ydata(), kicked.diagnostics.e_c[0, :, 2])
    assert ax[1].get_legend_handles_labels()[1] == [r"$e_{\theta_c}$"]


# ---------------------------------------------------------------------------------------
# wheel speeds and their limit


def test_wheel_speed_figure_has_the_curves_and_the_limit(kicked):
    assert "wheel_speeds" in FIGURE_KINDS
    assert "wheel_speeds" in figures(kicked, kinds=["wheel_speeds"])
    fig = plot_wheel_speeds(kicked)
    lim = kicked.scenarios[0].robot().wheel_speed_max
    assert lim == pytest.approx(0.22 / 0.033)
    W = kicked.diagnostics.wheels[0]
    assert len(fig.axes) == 2
    for side, ax in enumerate(fig.axes):  # 0: right wheel, 1: left wheel
        assert ax.get_ylabel() == (r"$\omega_{R,i}$ (rad/s)", r"$\omega_{L,i}$ (rad/s)")[side]
        curves = [ln for ln in ax.lines if ln.get_label().startswith("robot")]
        assert len(curves) == kicked.n_robots
        for i, ln in enumerate(curves):
            np.testing.assert_array_equal(ln.get_ydata(), W[:, i, side])
        limits = sorted(float(ln.get_ydata()[0]) for ln in ax.lines
                        if ln.get_gid() == "wheel_speed_limit")
        assert limits == pytest.approx([-lim, lim])
    assert np.abs(W).max() <= lim + 1e-9  # the saturation respects the line drawn


# ---------------------------------------------------------------------------------------
# gain-map legend


def test_gain_map_legend_covers_no_grid_point():
    axis = np.linspace(-1.1, 1.1, 13)
    conv = np.random.default_rng(0).random((13, 13)) > 0.5
    fig = plot_gain_map(axis, axis.copy(), conv)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    ax = fig.axes[0]
    legends = [*fig.legends, *([ax.get_legend()] if ax.get_legend() else [])]
    assert len(legends) == 1
    box = legends[0].get_window_extent(renderer)
    assert not box.overlaps(ax.get_window_extent(renderer))  # outside the data area
    assert fig.bbox.x0 <= box.x0 and box.x1 <= fig.bbox.x1  # and not cut off
    assert fig.bbox.y0 <= box.y0 and box.y1 <= fig.bbox.y1
    labels = [t.get_text() for t in legends[0].get_texts()]
    assert "simulated: converged" in labels and "simulated: not converged" in labels


# ---------------------------------------------------------------------------------------
# compare title


def test_overlay_title_names_the_scenario_and_the_values():
    assert overlay_title("s6", ["controller.mu_bar=0,-0.3"]) == "s6: mu_bar = 0 vs −0.3"
    assert (overlay_title("s6", ["controller.mu_bar=0,-0.3", "controller.k=1,2"])
            == "s6: mu_bar = 0 vs −0.3; k = 1 vs 2")


def test_overlay_uses_the_title_given_or_names_the_runs(kicked):
    runs = [("mu_bar=0", kicked, 0), ("mu_bar=-0.3", kicked, 0)]
    assert plot_overlay(runs, title="s6: mu_bar = 0 vs −0.3").get_suptitle() \
        == "s6: mu_bar = 0 vs −0.3"
    name = kicked.scenarios[0].name  # "s6", or "s6+..." if overrides are named
    assert plot_overlay(runs).get_suptitle() == f"{name}: mu_bar=0 vs mu_bar=-0.3"
    # variants simulated separately, as `clustersync compare` labels them
    s1 = load_scenario("s1")
    a = simulate(with_overrides(s1, {"duration": 2, "controller.mu_bar": 0.0}))
    b = simulate(with_overrides(s1, {"duration": 2, "controller.mu_bar": -0.3}))
    title = plot_overlay([("mu_bar=0", a, 0), ("mu_bar=-0.3", b, 0)]).get_suptitle()
    assert title.startswith("s1") and title.endswith(": mu_bar=0 vs mu_bar=-0.3")


# ---------------------------------------------------------------------------------------
# video progress


def _n_frames(res, fps, speedup):
    return len(range(0, len(res.t), max(1, round(speedup / fps / res.dt))))


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_animate_shows_frame_progress_only_when_asked(kicked, tmp_path, capsys):
    import imageio_ffmpeg

    n = _n_frames(kicked, 20, 10.0)
    path = animate(kicked, tmp_path / "a", progress=True)
    err = capsys.readouterr().err
    assert "video" in err and f"{n}/{n}" in err
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    assert meta["size"] == (500, 500)
    assert sum(1 for _ in reader) == n
    animate(kicked, tmp_path / "b", progress=False)
    assert capsys.readouterr().err == ""


def test_animate_falls_back_to_gif(kicked, tmp_path, no_ffmpeg, capsys):
    from PIL import Image

    path = animate(kicked, tmp_path / "a", fps=5, progress=False)
    assert path.suffix == ".gif"
    with Image.open(path) as im:
        assert im.n_frames == _n_frames(kicked, 5, 10.0)
    assert capsys.readouterr().err == ""


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_render_video_shows_frame_progress_only_when_asked(kicked, tmp_path, capsys):
    from clustersync.errors import ClusterSyncError
    from clustersync.render import render_video

    n = _n_frames(kicked, 2, 10.0)
    try:
        render_video(kicked, tmp_path / "v", fps=2, size=160, progress=True)
    except ClusterSyncError as exc:  # no headless GL here
        pytest.skip(str(exc))
    err = capsys.readouterr().err
    assert "video" in err and f"{n}/{n}" in err
    render_video(kicked, tmp_path / "w", fps=2, size=160, progress=False)
    assert capsys.readouterr().err == ""


def test_dead_helper_is_gone():
    assert not hasattr(plotting, "_desired_formation")
