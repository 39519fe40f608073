"""Outputs of the safety filter and the obstacles: the obstacles on the top views and in the
animation, the ``safety`` and ``clearance`` figures (exactly for the runs they apply to) and
the safety lines of ``clustersync run``.

Short runs (20 s of S1, 10 s of the 7-robot wedge) simulated once per module; headless
matplotlib (Agg canvases, no pyplot).
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
import pytest
from matplotlib.patches import Circle, Polygon

import clustersync as cs
from clustersync.errors import RangeError
from clustersync.plotting import (
    FIGURE_KINDS,
    figure_kinds,
    figures,
    plot_clearance,
    plot_paths,
    plot_safety,
)
from clustersync.render import TopView
from clustersync.results import SafetyRecord
from clustersync.scenario import dump_scenario
from clustersync.scenario.safety import CircleObstacle, WallObstacle

from conftest import assert_png, cli

#: Two posts across the top of the S1 circle (a gap narrower than the triangle), a post
#: walking along y = 0 from x = −1.5 (t = 5 s) to 1.5 (t = 25 s), a wall at y = −1.1.
POSTS = ((0.0, 1.25, 0.05), (0.0, 0.47, 0.05))
WALK = ((5.0, -1.5, 0.0), (25.0, 1.5, 0.0))
WALK_R = 0.1
WALL_Y = -1.1


def _walker_at(t: float) -> tuple[float, float]:
    """The walking post's centre at t, by hand from its two waypoints."""
    (t0, x0, y0), (t1, x1, y1) = WALK
    u = min(max((t - t0) / (t1 - t0), 0.0), 1.0)
    return x0 + u * (x1 - x0), y0 + u * (y1 - y0)


def _obstacles():
    return (*(CircleObstacle(center=(x, y), radius=r) for x, y, r in POSTS),
            CircleObstacle(path=WALK, radius=WALK_R),
            WallObstacle(point=(0.0, WALL_Y), normal=(0.0, 2.0)))  # any length of normal


def _s1(name: str, **over):
    s = cs.with_overrides(cs.load_scenario("s1"), {"duration": 20.0, **over})
    return dc.replace(s, name=name)


@pytest.fixture(scope="module")
def runs():
    """plain S1; filter only; obstacles without the filter; obstacles with the filter and
    the cluster policy; all 20 s, recorded."""
    on = {"safety.enabled": True}
    scen = {
        "plain": _s1("plain"),
        "filter": _s1("filter", **on),
        "off": dc.replace(_s1("off"), obstacles=_obstacles()),
        "full": dc.replace(_s1("full", **on, **{"safety.cluster.enabled": True}),
                           obstacles=_obstacles()),
    }
    return {k: cs.simulate(s) for k, s in scen.items()}


@pytest.fixture(scope="module")
def wedge():
    """Seven robots with the filter on (summary panels), 10 s."""
    s = cs.with_overrides(cs.load_scenario("wedge7"), {"duration": 10.0,
                                                        "safety.enabled": True})
    return cs.simulate(s)


def _by_gid(fig, gid: str, axes=None) -> list:
    return [a for ax in (fig.axes if axes is None else axes) for a in ax.get_children()
            if a.get_gid() == gid]


def _gids(fig, prefix: str) -> list[str]:
    return sorted({a.get_gid() for ax in fig.axes for a in ax.get_children()
                   if (a.get_gid() or "").startswith(prefix)})


def _span(patch) -> tuple[float, float]:
    """x extent (data) of an axvspan."""
    x = patch.get_path().transformed(patch.get_patch_transform()).vertices[:, 0]
    return float(x.min()), float(x.max())


# ---------------------------------------------------------------------------------------
# which figures


def test_the_safety_figures_exist_exactly_when_they_apply(runs):
    kinds = {k: figure_kinds(r) for k, r in runs.items()}
    assert kinds["plain"] == kinds["off"] == FIGURE_KINDS
    assert kinds["filter"] == (*FIGURE_KINDS, "safety")
    assert kinds["full"] == (*FIGURE_KINDS, "safety", "clearance")
    assert runs["full"].scenarios[0].clearance_plan() is not None
    assert list(figures(runs["full"])) == list(kinds["full"])
    assert list(figures(runs["plain"])) == list(FIGURE_KINDS)


@pytest.mark.parametrize(("which", "kind", "match"), [
    ("plain", "safety", r"^kinds: 'safety' needs a run with the safety filter on"),
    ("off", "safety", "enabled = false"),
    ("filter", "clearance", r"^kinds: 'clearance' needs the cluster policy"),
])
def test_asking_for_a_figure_that_does_not_apply_names_why(runs, which, kind, match):
    with pytest.raises(RangeError, match=match):
        figures(runs[which], kinds=[kind])


def test_a_result_without_the_filter_record_has_no_safety_figure(runs):
    bare = dc.replace(runs["filter"], safety=None)
    assert figure_kinds(bare) == FIGURE_KINDS
    with pytest.raises(RangeError, match="no filter record"):
        plot_safety(bare)


# ---------------------------------------------------------------------------------------
# obstacles on the top views


def test_plain_paths_figure_draws_no_obstacles(runs):
    fig = plot_paths(runs["plain"])
    ax = fig.axes[0]
    assert len(ax.patches) == 0 and _gids(fig, "obstacle") == _gids(fig, "wall") == []
    assert _gids(fig, "safe") == []
    # the filter alone (no obstacles) leaves the top view as it was too
    assert len(plot_paths(runs["filter"]).axes[0].patches) == 0


@pytest.mark.parametrize("which", ["off", "full"])
def test_paths_figure_draws_each_obstacle_where_it_is(runs, which):
    res = runs[which]
    fig = plot_paths(res)
    discs = {p.get_gid(): p for p in fig.axes[0].patches if isinstance(p, Circle)
             and (p.get_gid() or "").startswith("obstacle_")}
    assert sorted(discs) == ["obstacle_1", "obstacle_2", "obstacle_3"]
    for k, (x, y, r) in enumerate(POSTS):
        d = discs[f"obstacle_{k + 1}"]
        assert d.get_radius() == r and d.center == pytest.approx((x, y), abs=1e-12)
    # the walking post stands where it is at the end of the run, its track behind it
    end = float(res.t[-1])
    walker = discs["obstacle_3"]
    assert walker.get_radius() == WALK_R
    assert walker.center == pytest.approx(_walker_at(end), abs=1e-9)
    (trail,) = _by_gid(fig, "obstacle_trail_3")
    xs, ys = trail.get_data()
    assert len(xs) == len(res.t) and np.allclose(ys, 0.0)
    expected = [_walker_at(float(t))[0] for t in res.t[::50]]
    np.testing.assert_allclose(np.asarray(xs)[::50], expected, atol=1e-9)
    assert _by_gid(fig, "obstacle_trail_1") == []  # a static post has no track
    # the wall: its line at y = −1.1, the hatched band below it (the obstacle side)
    (band,) = _by_gid(fig, "wall_4")
    (line,) = _by_gid(fig, "wall_line_4")
    assert isinstance(band, Polygon) and band.get_hatch()
    np.testing.assert_allclose(line.get_ydata(), WALL_Y, atol=1e-12)
    v = band.get_xy()
    assert np.all(v[:, 1] <= WALL_Y + 1e-12) and v[:, 1].min() < WALL_Y - 0.04
    fig.canvas.draw()
    x0, x1 = fig.axes[0].get_xlim()
    y0, y1 = fig.axes[0].get_ylim()
    assert v[:, 0].min() < x0 and v[:, 0].max() > x1  # it spans the whole view
    assert y0 < WALL_Y - 0.04 and y1 > POSTS[0][1] + POSTS[0][2]  # the view holds them


def test_safe_distance_circles_are_faint_and_around_the_point_ahead(runs):
    res = runs["full"]
    s = res.scenarios[0]
    fig = plot_paths(res)
    D = 2 * 0.105 + 2 * s.safety.lookahead + s.safety.margin
    P = res.poses[0, -1]
    for i in range(3):
        (c,) = _by_gid(fig, f"safe_{i + 1}")
        z = P[i, :2] + s.safety.lookahead * np.array([math.cos(P[i, 2]), math.sin(P[i, 2])])
        assert c.get_radius() == pytest.approx(D / 2, abs=1e-12)
        assert c.center == pytest.approx(tuple(z), abs=1e-12)
        assert not c.get_fill() and c.get_alpha() <= 0.5
    assert _gids(plot_paths(res, safe_circles=False), "safe") == []
    assert _gids(plot_paths(runs["off"]), "safe") == []  # the filter is off there


def _pixel(view: TopView, img: np.ndarray, x: float, y: float) -> np.ndarray:
    px, py = view.ax.transData.transform((x, y))
    return img[img.shape[0] - 1 - round(py), round(px)].astype(float)


def test_animation_moves_the_obstacles_with_the_frames(runs):
    res = runs["full"]
    view = TopView(res)
    assert len(view.moving_obstacles) == 1 and len(view.safe) == 3
    k0, k1 = 0, round(15.0 / res.dt)  # the walker at (−1.5, 0), then at (0, 0)
    img0 = view.frame(k0)
    assert view.moving_obstacles[0].center == pytest.approx(_walker_at(0.0))
    img1 = view.frame(k1)
    assert view.moving_obstacles[0].center == pytest.approx(_walker_at(15.0), abs=1e-9)
    grey = lambda px: px.max() < 200 and np.ptp(px) < 10  # noqa: E731
    white = lambda px: px.min() > 240  # noqa: E731
    # inside the disc, off its dotted track and the grid lines
    assert grey(_pixel(view, img0, -1.47, 0.05)) and white(_pixel(view, img0, 0.03, 0.05))
    assert grey(_pixel(view, img1, 0.03, 0.05)) and white(_pixel(view, img1, -1.47, 0.05))
    # the static post is in every frame; the safe circles follow the robots
    assert grey(_pixel(view, img1, POSTS[0][0] + 0.02, POSTS[0][1]))
    P = res.poses[0, k1]
    ell = res.scenarios[0].safety.lookahead
    z = P[0, :2] + ell * np.array([math.cos(P[0, 2]), math.sin(P[0, 2])])
    assert view.safe[0].center == pytest.approx(tuple(z), abs=1e-12)
    # the hatched band behind the wall is darker than the free side beside it
    band = np.mean([_pixel(view, img1, x, WALL_Y - 0.03) for x in np.linspace(-1, 1, 41)])
    free = np.mean([_pixel(view, img1, x, WALL_Y + 0.03) for x in np.linspace(-1, 1, 41)])
    assert band < free - 10


def test_plain_animation_has_no_obstacles(runs):
    view = TopView(runs["plain"])
    assert view.obstacles == view.moving_obstacles == view.safe == []
    assert view.frame(0).shape == (500, 500, 3)


# ---------------------------------------------------------------------------------------
# the safety figure


def test_safety_figure_plots_the_filter_record(runs):
    res = runs["full"]
    S, m = res.safety, res.metrics[0]
    fig = plot_safety(res)
    slack_ax, change_ax, active_ax = fig.axes[:3]
    for i in range(3):
        np.testing.assert_array_equal(slack_ax.lines[i].get_ydata(), S.barrier[0, :, i])
        np.testing.assert_array_equal(change_ax.lines[i].get_ydata(), S.change[0, :, i])
        np.testing.assert_array_equal(active_ax.lines[i].get_ydata(), S.active[0, :, i])
        assert slack_ax.lines[i].get_color() == change_ax.lines[i].get_color()
    (zero,) = _by_gid(fig, "slack_zero")
    assert np.all(np.asarray(zero.get_ydata()) == 0.0)
    assert S.active[0].max() > 0 and np.any(S.change[0] > 0)  # the filter did work here
    title = fig._suptitle.get_text()
    assert f"min pair distance {m.min_pair_distance:.3g} m" in title
    assert f"min clearance {m.min_clearance:.3g} m" in title
    assert f"filter active {m.filter_active_time:.3g} s" in title
    assert f"{m.collisions:g} collisions" in title
    assert "m/s" in change_ax.get_ylabel() and "(m)" in slack_ax.get_ylabel()


def test_safety_figure_shades_infeasible_and_stalled_steps(runs):
    res = runs["filter"]
    S = res.safety
    T, n = res.t.shape[0], 3
    infeasible = np.zeros((1, T), bool)
    infeasible[0, 100:110] = True
    infeasible[0, 500] = True
    stalled = np.zeros((1, T, n), bool)
    stalled[0, 200:300, 1] = True
    fake = dc.replace(res, safety=SafetyRecord(S.change, S.barrier, S.active, infeasible,
                                               stalled))
    fig = plot_safety(fake)
    dt = res.dt
    for ax in fig.axes[:3]:
        inf = sorted(_span(p) for p in ax.patches if p.get_gid() == "infeasible")
        assert inf == [pytest.approx((res.t[100], res.t[109] + dt)),
                       pytest.approx((res.t[500], res.t[500] + dt))]
        st = [_span(p) for p in ax.patches if p.get_gid() == "stalled_2"]
        assert st == [pytest.approx((res.t[200], res.t[299] + dt))]
        assert not [p for p in ax.patches if p.get_gid() in ("stalled_1", "stalled_3")]
    labels = fig.axes[0].get_legend_handles_labels()[1] + [
        t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "infeasible (stopped)" in labels and "robot 2 stalled" in labels
    # the real run had neither
    real = plot_safety(res)
    assert not [p for ax in real.axes for p in ax.patches
                if (p.get_gid() or "").startswith(("infeasible", "stalled"))]


def test_safety_figure_of_seven_robots_is_a_summary(wedge):
    fig = plot_safety(wedge)
    b = wedge.safety.barrier[0]
    (low,) = _by_gid(fig, "summary_min")
    np.testing.assert_array_equal(low.get_ydata(), b.min(axis=1))
    (worst,) = _by_gid(fig, "summary_worst", fig.axes[:1])
    w = int(np.argmin(b.min(axis=0)))
    np.testing.assert_array_equal(worst.get_ydata(), b[:, w])
    assert f"closest: robot {w + 1}" in [t.get_text() for t in fig.axes[0].get_legend()
                                         .get_texts()]
    assert "(7 robots)" in fig._suptitle.get_text()
    assert "min clearance none (no obstacles)" in fig._suptitle.get_text()
    assert len(fig.axes[0].lines) == 4  # min, worst, median, the zero line
    # the change and active panels are the |x| summaries, the peak robot named
    assert len(_by_gid(fig, "summary_max", fig.axes[1:3])) == 2


# ---------------------------------------------------------------------------------------
# the clearance figure


def test_clearance_figure_plots_the_plan(runs):
    res = runs["full"]
    plan = res.scenarios[0].clearance_plan()
    assert plan.events and plan.kappa.min() < 0.9 and np.abs(plan.psi).max() > 0.1
    fig = plot_clearance(res)
    (kappa,) = _by_gid(fig, "kappa")
    (psi,) = _by_gid(fig, "psi")
    np.testing.assert_array_equal(kappa.get_xdata(), plan.times)
    np.testing.assert_array_equal(kappa.get_ydata(), plan.kappa)
    np.testing.assert_allclose(psi.get_ydata(), np.degrees(plan.psi), rtol=1e-15)
    assert "deg" in fig.axes[1].get_ylabel()
    (kmin,) = _by_gid(fig, "kappa_min")
    assert np.all(np.asarray(kmin.get_ydata()) == res.scenarios[0].safety.cluster.kappa_min)
    for j, ev in enumerate(plan.events):
        spans = _by_gid(fig, f"event_{j + 1}")
        assert len(spans) == 2  # on both panels
        inside = (max(ev.start, plan.times[0]), min(ev.end, plan.times[-1]))
        assert all(_span(p) == pytest.approx(inside) for p in spans)
    (label,) = _by_gid(fig, "event_label_1")
    assert "obstacles 1, 2" in label.get_text()  # the two posts of the gap


# ---------------------------------------------------------------------------------------
# clustersync run


def _toml(res, tmp_path, name: str) -> str:
    s = res.scenarios[0]
    s = dc.replace(s, outputs=dc.replace(s.outputs, formats=("png",)))
    path = tmp_path / f"{name}.toml"
    path.write_text(dump_scenario(s), encoding="utf-8")
    return str(path)


def test_run_prints_the_safety_lines(runs, tmp_path):
    res = runs["full"]
    m = res.metrics[0]
    rc, out, err = cli("run", _toml(res, tmp_path, "full"), "--no-figures",
                       "--out", tmp_path / "o")
    assert rc == 0, err
    lines = out.splitlines()
    first = next(x for x in lines if x.startswith("safety: "))
    assert first.startswith(f"safety: min pair distance {m.min_pair_distance:.3g} m, min "
                            f"clearance {m.min_clearance:.3g} m, {m.collisions:g} collisions")
    second = next(x for x in lines if x.startswith("safety filter: "))
    assert second.startswith(f"safety filter: on, active {m.filter_active_time:.3g} s, "
                             f"{m.infeasible_steps:g} infeasible steps")
    plan = res.scenarios[0].clearance_plan()
    policy = next(x for x in lines if x.startswith("cluster policy: "))
    assert f"κ down to {plan.kappa.min():.3g}" in policy
    assert f"planned min clearance {plan.min_clearance:.3g} m" in policy


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_run_writes_the_safety_figures(runs, tmp_path):
    rc, _, err = cli("run", _toml(runs["full"], tmp_path, "full"), "--out", tmp_path / "o")
    assert rc == 0, err
    written = {p.name for p in (tmp_path / "o").iterdir()}
    assert written >= {f"{k}.png" for k in (*FIGURE_KINDS, "safety", "clearance")}
    for kind in ("safety", "clearance", "paths"):
        assert_png(tmp_path / "o" / f"{kind}.png")


def test_run_without_the_filter_or_obstacles_prints_no_safety_lines(tmp_path):
    rc, out, err = cli("run", "s1", "--set", "duration=20", "--no-figures",
                       "--out", tmp_path)
    assert rc == 0, err
    assert "safety" not in out and "cluster policy" not in out


def test_run_with_obstacles_and_the_filter_off_says_so(runs, tmp_path):
    rc, out, err = cli("run", _toml(runs["off"], tmp_path, "off"), "--no-figures",
                       "--out", tmp_path / "o")
    assert rc == 0, err
    m = runs["off"].metrics[0]
    assert f"safety: min pair distance {m.min_pair_distance:.3g} m" in out
    assert "safety filter: off ([safety] enabled = false)" in out
    assert "cluster policy" not in out
    assert not (tmp_path / "o" / "safety.png").exists()


def test_safety_lines_of_a_filter_without_obstacles_and_of_unknowns(runs):
    from clustersync.cli._common import safety_summary

    m = runs["filter"].metrics[0]
    text = safety_summary(m, filter_on=True)
    assert "min clearance none (no obstacles)" in text
    assert math.isinf(m.min_clearance)
    # a bag does not log the filter: its metrics are NaN, shown as unknown, not 0
    bag = {**m, "filter_active_time": math.nan, "infeasible_steps": math.nan,
           "stalls": math.nan}
    assert "safety filter: on, active –, – infeasible steps, – stalls" in \
        safety_summary(bag, filter_on=True)
