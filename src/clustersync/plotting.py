"""Figures like the paper's, built with matplotlib's object API (no global pyplot state).

Every function takes a :class:`~clustersync.results.SimulationResult` (recorded) and returns
:class:`matplotlib.figure.Figure` objects; :func:`save_figures` writes them as PNG/SVG/PDF.
θ_c in the cluster plots is the spec's clockwise-from-+y angle (§2.3); robot headings are
REP-103 (counter-clockwise from +x). Angles are plotted in radians.

Any robot count: each robot keeps one colour in every figure and video
(:mod:`clustersync.robotstyle`), the formation polygon joins the robots around their
centroid, and above :data:`~clustersync.robotstyle.SUMMARY_ABOVE` robots the per-robot
panels show the maximum and median of |x| over the robots and the worst robot, named in
the legend, instead of one curve per robot.

Safety (spec ``safety-filter.md``): top views of a scenario with ``[[obstacles]]`` draw
them (:func:`draw_obstacles`); runs with the safety filter get the ``safety`` figure
(:func:`plot_safety`) and runs with a cluster-level clearance plan the ``clearance`` figure
(:func:`plot_clearance`, its turn ψ in degrees, labelled so). :func:`figure_kinds` lists
the figures that apply to a run.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from .errors import RangeError
from .kinematics import POSITION_INDEX, cluster_inverse, cluster_names
from .obstacleplot import (
    _obstacle_box,
    _safe_circles,
    draw_obstacles,
    obstacle_centres,
    points_ahead,
    safe_radius,
)
from .robotstyle import (
    ROBOT_COLORS,
    closed_outline,
    outline_order,
    robot_color,
    robot_marker,
    robot_summary,
    summarised,
)

if TYPE_CHECKING:  # pragma: no cover
    from .results import SimulationResult

__all__ = ["FIGURE_KINDS", "ROBOT_COLORS", "SAFETY_FIGURE_KINDS", "draw_obstacles",
           "error_norms", "figure_kinds", "figures", "formation_positions",
           "kick_displacements", "obstacle_centres", "overlay_title", "plot_clearance",
           "plot_cluster_errors", "plot_gain_map", "plot_orientation_errors", "plot_overlay",
           "plot_paths", "plot_safety", "plot_sync_errors", "plot_tracking_errors",
           "plot_velocities", "plot_wheel_speeds", "points_ahead", "safe_radius",
           "safety_title", "save_figures"]

#: The standard figures of every run.
FIGURE_KINDS = ("paths", "cluster_errors", "tracking_errors", "orientation_errors",
                "sync_errors", "velocities", "wheel_speeds")
#: The figures of runs with the safety filter (``safety``) and with a cluster-level
#: clearance plan (``clearance``); :func:`figure_kinds` says which apply.
SAFETY_FIGURE_KINDS = ("safety", "clearance")


def _check(result: SimulationResult, run: int) -> None:
    from .results import check_run

    check_run(result, run, needs="figures")


def _figure(rows: int = 1, cols: int = 1, size=(7.0, 4.2), sharex: bool = True):
    fig = Figure(figsize=size, layout="constrained")
    axes = fig.subplots(rows, cols, sharex=sharex, squeeze=False)
    return fig, axes


def formation_positions(result: SimulationResult, run: int = 0) -> np.ndarray:
    """The desired robot positions of a run: the exact IK of the recorded c_d.

    Parameters
    ----------
    result : SimulationResult
        Recorded result.
    run : int
        Run index.

    Returns
    -------
    ndarray, shape (T, n, 2)
        Positions (m), in the scenario's cluster definition (``triangle``, ``pair`` or
        ``frame``).
    """
    _check(result, run)
    s = result.scenarios[run]
    return cluster_inverse(result.diagnostics.c_d[run], definition=s.definition,
                           signed_beta=s.controller.signed_beta)[..., :2]


def _outline(ax, pts: np.ndarray, order: np.ndarray, **kw) -> None:
    closed = closed_outline(pts, order)
    ax.plot(closed[:, 0], closed[:, 1], **kw)


def _label_robots(ax, xy: np.ndarray, **kw) -> list:
    """Robot numbers beside positions ``xy`` (n, 2), pushed away from their centroid."""
    rel = xy - xy.mean(axis=0)
    norm = np.hypot(rel[:, 0], rel[:, 1])
    u = rel / np.where(norm > 1e-9, norm, 1.0)[:, None]
    u[norm <= 1e-9] = (0.0, 1.0)
    return [ax.annotate(str(i + 1), xy=tuple(xy[i]), xytext=(9 * u[i, 0], 9 * u[i, 1]),
                        textcoords="offset points", ha="center", va="center",
                        color=robot_color(i), gid="robot_label", **kw)
            for i in range(len(xy))]


def kick_displacements(result: SimulationResult, run: int = 0
                       ) -> list[tuple[float, int, np.ndarray, np.ndarray]]:
    """Where each kick of a run moved its robot, from the recorded poses.

    The engine applies a kick at the first control step at or after its time, before
    that step is recorded; the pre-kick position is the recorded one minus (dx, dy).

    Parameters
    ----------
    result : SimulationResult
        Recorded result.
    run : int
        Run index.

    Returns
    -------
    list of (time, robot, before, after)
        Kick time (s, as specified), robot index (0-based), and positions (2,) (m) just
        before and after; kicks after the recorded time are left out.
    """
    from .scenario import KickSpec

    _check(result, run)
    out = []
    for d in result.scenarios[run].disturbances:
        if not isinstance(d, KickSpec):
            continue
        k = int(np.searchsorted(result.t, d.time - 1e-9 * max(1.0, d.time)))
        if k >= len(result.t):
            continue
        after = result.poses[run, k, d.robot - 1, :2].copy()
        out.append((d.time, d.robot - 1, after - (d.dx, d.dy), after))
    return out


def plot_paths(result: SimulationResult, run: int = 0, every: float = 15.0, *,
               safe_circles: bool | None = None) -> Figure:
    """Top view: robot paths, desired paths, the formation every ``every`` s and the kicks.

    The formation polygon (actual: dark, solid, gid ``formation_actual``; desired: grey,
    dashed, gid ``formation_desired``) joins the robots in the order of the desired
    formation around its centroid (:func:`~clustersync.robotstyle.outline_order`). Above
    six robots the robots are numbered at their final positions instead of listed in the
    legend. A kick is drawn as an arrow from the robot's position before it to the one
    after, labelled with its time.

    A scenario with ``[[obstacles]]`` also shows them (:func:`draw_obstacles`): circles as
    grey discs where they stand at the end of the run, a moving one with its faint dotted
    track, walls as their line with a hatched band on the obstacle side; the view then
    holds the obstacles too. Without obstacles the figure is unchanged.

    Parameters
    ----------
    result : SimulationResult
        Recorded result.
    run : int
        Run index.
    every : float
        Interval between drawn formations (s).
    safe_circles : bool, optional
        Draw each robot's safe-distance circle (:func:`safe_radius`, around its point
        ahead, faint dotted, gid ``safe_i``) at its final pose. Default: when the scenario
        has obstacles and the safety filter is on.

    Returns
    -------
    Figure
    """
    _check(result, run)
    P = result.poses[run]
    n = result.n_robots
    many = summarised(n)
    fig, ax = _figure(size=(6.4, 6.0))
    ax = ax[0, 0]
    cd = result.diagnostics.c_d[run]
    desired = formation_positions(result, run)  # (T, n, 2)
    for i in range(n):
        col = robot_color(i)
        ax.plot(desired[:, i, 0], desired[:, i, 1], "--", color=col, lw=0.9, alpha=0.6)
        ax.plot(P[:, i, 0], P[:, i, 1], "-", color=col, lw=1.4 if n <= 10 else 1.1,
                label=None if many else f"robot {i + 1}", gid=f"path_{i + 1}")
        ax.plot(P[0, i, 0], P[0, i, 1], robot_marker(i), color=col, ms=5 if n <= 10 else 4,
                mfc="white")
    if many:  # legend entries for the line styles; the robots are numbered on the plot
        ax.plot([], [], "-", color="0.3", lw=1.4, label=f"{n} robot paths (numbered at the end)")
        ax.plot([], [], "--", color="0.3", lw=0.9, alpha=0.6, label="desired paths")
    ax.plot(cd[:, 0], cd[:, 1], ":", color="0.4", lw=1.0, label="desired centroid")
    step = max(1, round(every / result.dt))
    for k in range(0, len(result.t), step):
        order = outline_order(desired[k])
        _outline(ax, P[k, :, :2], order, color="0.2", lw=0.8, alpha=0.7,
                 gid="formation_actual")
        _outline(ax, desired[k], order, color="0.5", lw=0.8, ls="--", alpha=0.7,
                 gid="formation_desired")
    # final headings as arrows
    for i in range(n):
        x, y, q = P[-1, i]
        ax.annotate("", xy=(x + 0.12 * np.cos(q), y + 0.12 * np.sin(q)), xytext=(x, y),
                    arrowprops={"arrowstyle": "->", "color": robot_color(i), "lw": 1.5})
    if many:
        _label_robots(ax, P[-1, :, :2], fontsize=7, fontweight="bold")
    for t_kick, i, before, after in kick_displacements(result, run):
        col = robot_color(i)
        ax.plot(*before, "x", color=col, ms=6, mew=1.5)
        ax.annotate(f"kick t = {t_kick:g} s", xy=tuple(after), xytext=tuple(before),
                    fontsize=8, color=col, ha="right", va="top", gid="kick",
                    bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none",
                          "alpha": 0.85},
                    arrowprops={"arrowstyle": "-|>", "color": col, "lw": 1.5,
                                "shrinkA": 0, "shrinkB": 0})
    ax.plot([], [], "-", color="0.2", lw=0.8, label="formation (actual)")
    ax.plot([], [], "--", color="0.5", lw=0.8, label="formation (desired)")
    scen = result.scenarios[run]
    if safe_circles is None:
        safe_circles = bool(scen.obstacles) and scen.safety.enabled
    if safe_circles:
        _safe_circles(ax, scen, P[-1])
    if scen.obstacles:
        lo, hi = _obstacle_box(scen, result.t, np.concatenate([P[..., :2], desired]))
        draw_obstacles(ax, scen, result.t, lo, hi, legend=True)
        ax.update_datalim(np.array([lo, hi]))  # the walls' stretch inside the view
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{result.scenarios[run].name}: paths (formation every {every:g} s)")
    ax.grid(alpha=0.3)
    if n > 3:  # outside: inside, any corner of a formation's view covers some path
        fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center",
                   ncol=3 if many else 4, fontsize=7, frameon=False)
    else:
        ax.legend(fontsize=8, loc="best")
    return fig


def _time_axes(axes, xlabel="t (s)"):
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel(xlabel)


def _disturbance_marks(result: SimulationResult, run: int, axes) -> None:
    from .scenario import BlockSpec, KickSpec, SlipSpec, VelocitySpec

    for d in result.scenarios[run].disturbances:
        for ax in axes.ravel():
            if isinstance(d, KickSpec):
                ax.axvline(d.time, color="0.5", lw=0.8, ls=":")
            elif isinstance(d, (BlockSpec, SlipSpec, VelocitySpec)):
                ax.axvspan(d.start, d.end, color="0.85", alpha=0.5, lw=0)


def _robot_panel(ax, t: np.ndarray, values: np.ndarray, symbol: str, unit: str,
                 commands: bool = False) -> bool:
    """One curve per robot, or past six robots the summary; returns whether summarised.

    The summary draws max_i |x_i| (gid ``summary_max``), the worst robot's |x_i| in its
    colour (``summary_worst``) and median_i |x_i| (``summary_median``). The worst robot
    of an error has the largest ∫|x_i| dt (``"worst: robot k"``); of a command, the largest
    peak |x_i| (``"peak: robot k"``), the one nearest its limit.
    """
    n = values.shape[1]
    if not summarised(n):
        for i in range(n):
            ax.plot(t, values[:, i], color=robot_color(i), lw=1.2, label=f"robot {i + 1}")
        ax.set_ylabel(f"{symbol} ({unit})")
        return False
    s = robot_summary(t, values, by="peak" if commands else "integral")
    w = s["worst"]
    # the band 0 … max holds every robot; its sticky edge keeps the axis from going below 0
    band = ax.fill_between(t, 0.0, s["max"], color="0.9", lw=0)
    band.sticky_edges.y[:] = [0.0]
    ax.plot(t, s["max"], color="0.15", lw=1.0, label=f"max over {n} robots", gid="summary_max")
    ax.plot(t, s["worst_curve"], color=robot_color(w), lw=1.6, alpha=0.9,
            label=f"{'peak' if commands else 'worst'}: robot {w + 1}", gid="summary_worst")
    ax.plot(t, s["median"], color="0.45", lw=1.0, ls="--", label="median",
            gid="summary_median")
    ax.set_ylabel(f"|{symbol}| ({unit})")
    ax.legend(fontsize=7, loc="upper right")
    return True


def plot_cluster_errors(result: SimulationResult, run: int = 0) -> Figure:
    """Cluster errors e_c = c_d − c vs time: centroid, θ_c and the shape.

    θ_c is measured clockwise from +y (spec §2.3); its error is wrapped to (−π, π].
    The shape panels follow the scenario's cluster definition:

    * ``triangle``: e_p, e_q (m) and e_βc (rad);
    * ``pair``: e_d (m);
    * ``frame`` (any n, and n = 3 with ``definition = "frame"``): the norm ‖e_s‖ of the
      2n − 3 shape errors with e_d1 (m), and each robot's place error in the cluster frame,
      ‖(e_ai, e_bi)‖ (m; robot 1's is |e_d1|, robot n's follows from the others since the
      local coordinates sum to zero), one curve per robot or, past six robots, the summary.

    Parameters
    ----------
    result : SimulationResult
    run : int

    Returns
    -------
    Figure
    """
    _check(result, run)
    n = result.n_robots
    definition = result.scenarios[run].definition
    names = cluster_names(n, definition)
    e = result.diagnostics.e_c[run]
    t = result.t
    fig, ax = _figure(2, 2, size=(8.0, 5.0))
    ax[0, 0].plot(t, e[:, 0], label="$e_{x_c}$")
    ax[0, 0].plot(t, e[:, 1], label="$e_{y_c}$")
    # the curves are errors c_d − c: the labels name the error, not the coordinate
    ax[0, 0].set_ylabel("centroid error (m)")
    ax[0, 1].plot(t, e[:, 2], color="C2", label=r"$e_{\theta_c}$")
    ax[0, 1].set_ylabel(r"$e_{\theta_c}$ (rad)")
    summary = False
    if definition == "triangle":
        ax[1, 0].plot(t, e[:, names.index("p")], label="$e_p$")
        ax[1, 0].plot(t, e[:, names.index("q")], label="$e_q$")
        ax[1, 1].plot(t, e[:, names.index("beta_c")], color="C3", label=r"$e_{\beta_c}$")
        ax[1, 1].set_ylabel(r"shape angle error $e_{\beta_c}$ (rad)")
    elif definition == "pair":
        ax[1, 0].plot(t, e[:, names.index("d")], label="$e_d$")
        ax[1, 1].set_visible(False)
    else:
        es = e[:, 3 + n:]  # (T, 2n − 3): d_1, a_2, b_2, …
        ax[1, 0].plot(t, np.linalg.norm(es, axis=-1), color="C3",
                      label=rf"$\|e_s\|$ ({es.shape[1]} shape errors)")
        ax[1, 0].plot(t, es[:, 0], color="C4", lw=1.0, label="$e_{d_1}$")
        local = np.zeros((len(t), n, 2))
        local[:, 0, 1] = es[:, 0]
        local[:, 1:n - 1] = es[:, 1:].reshape(len(t), n - 2, 2)
        local[:, n - 1] = -local[:, :n - 1].sum(axis=1)
        summary = _robot_panel(ax[1, 1], t, np.linalg.norm(local, axis=-1),
                               r"$\|(e_{a_i}, e_{b_i})\|$", "m")
        ax[1, 1].set_ylabel("place error in the cluster frame (m)")
    ax[1, 0].set_ylabel("shape error (m)")
    for a in ax.ravel():
        if a.get_visible() and not (summary and a is ax[1, 1]):
            a.legend(fontsize=8, ncol=3 if a is ax[1, 1] and n > 3 else 1)
    _time_axes(ax)
    _disturbance_marks(result, run, ax)
    fig.suptitle(f"{result.scenarios[run].name}: cluster errors")
    return fig


def _per_robot(result: SimulationResult, run: int, arrays, symbols, unit, title,
               commands: bool = False) -> tuple[Figure, bool]:
    t = result.t
    n = result.n_robots
    fig, ax = _figure(len(arrays), 1, size=(7.0, 2.2 * len(arrays) + 0.6))
    summary = False
    for r, (arr, sym) in enumerate(zip(arrays, symbols, strict=True)):
        summary = _robot_panel(ax[r, 0], t, arr, sym, unit[r], commands)
    if not summary:
        ax[0, 0].legend(fontsize=8, ncol=3)
    _time_axes(ax)
    _disturbance_marks(result, run, ax)
    how = f" ({n} robots)" if summary else ""
    fig.suptitle(f"{result.scenarios[run].name}: {title}{how}")
    return fig, summary


def plot_tracking_errors(result: SimulationResult, run: int = 0) -> Figure:
    """Robot tracking errors e_xi, e_yi vs time (summarised past six robots).

    Parameters
    ----------
    result : SimulationResult
    run : int

    Returns
    -------
    Figure
    """
    _check(result, run)
    e = result.diagnostics.e[run]
    return _per_robot(result, run, [e[..., 0], e[..., 1]], ["$e_{x_i}$", "$e_{y_i}$"],
                      ["m", "m"], "tracking errors")[0]


def plot_orientation_errors(result: SimulationResult, run: int = 0) -> Figure:
    """Heading errors e_qi = wrap(q_id − q_i) vs time (summarised past six robots).

    Parameters
    ----------
    result : SimulationResult
    run : int

    Returns
    -------
    Figure
    """
    _check(result, run)
    return _per_robot(result, run, [result.diagnostics.e_q[run]], ["$e_{q_i}$"], ["rad"],
                      "orientation errors")[0]


def plot_sync_errors(result: SimulationResult, run: int = 0) -> Figure:
    """Synchronization errors Δx_i, Δy_i = (S_G e / n) vs time (summarised past six robots).

    Parameters
    ----------
    result : SimulationResult
    run : int

    Returns
    -------
    Figure
    """
    _check(result, run)
    d = result.diagnostics.delta[run]
    return _per_robot(result, run, [d[..., 0], d[..., 1]], [r"$\Delta x_i$", r"$\Delta y_i$"],
                      ["m", "m"], "synchronization errors")[0]


def _limit_lines(fig: Figure, summary: bool, limits, text: str, **kw) -> None:
    """±limit lines on each panel (only +limit on the summary panels, which show |x|)."""
    for ax, lim in zip(fig.axes, limits, strict=True):
        for sgn in (1,) if summary else (1, -1):
            ax.axhline(sgn * lim, color="k", ls="--", lw=0.8, **kw)
        label = text.format(lim).replace("±", "" if summary else "±")
        ax.text(0.99, 0.02, label, transform=ax.transAxes, ha="right", fontsize=7)


def plot_velocities(result: SimulationResult, run: int = 0) -> Figure:
    """Commanded v_i and ω_i with the robot's limits (summarised past six robots).

    Parameters
    ----------
    result : SimulationResult
    run : int

    Returns
    -------
    Figure
    """
    _check(result, run)
    D = result.diagnostics
    fig, summary = _per_robot(result, run, [D.v[run], D.omega[run]], ["$v_i$", r"$\omega_i$"],
                              ["m/s", "rad/s"], "velocity commands", commands=True)
    robot = result.scenarios[run].robot()
    _limit_lines(fig, summary, (robot.v_max, robot.omega_max), "limit ±{:g}")
    return fig


def plot_wheel_speeds(result: SimulationResult, run: int = 0) -> Figure:
    """Commanded wheel speeds ω_R,i and ω_L,i vs time with the ±wheel_speed_max limit.

    The wheel limit is the one that binds first on a TurtleBot3 (saturation scales v and
    ω together to respect it), so this is where saturation shows.

    Parameters
    ----------
    result : SimulationResult
    run : int

    Returns
    -------
    Figure
        Two panels (right, left wheel), rad/s, one curve per robot (past six robots: the
        max and median of |ω| and the robot with the highest peak |ω|), dashed limit lines.
    """
    _check(result, run)
    W = result.diagnostics.wheels[run]  # (T, n, 2): (ω_R, ω_L) of the sent commands
    fig, summary = _per_robot(result, run, [W[..., 0], W[..., 1]],
                              [r"$\omega_{R,i}$", r"$\omega_{L,i}$"], ["rad/s", "rad/s"],
                              "wheel speeds (commanded)", commands=True)
    lim = result.scenarios[run].robot().wheel_speed_max
    _limit_lines(fig, summary, (lim, lim), "limit ±{:.3g} rad/s", gid="wheel_speed_limit")
    return fig


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) step of each run of True in a boolean (T,) array."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[::2], d[1::2] - 1, strict=True))


def _spans(axes, t: np.ndarray, dt: float, mask: np.ndarray, **kw) -> int:
    """Shade every run of True in ``mask`` (T,) on each axes; a step holds for dt. Returns
    the number of runs."""
    runs = _runs(mask)
    for a in axes:
        for k0, k1 in runs:
            a.axvspan(t[k0], t[k1] + dt, lw=0, **kw)
    return len(runs)


def _slack_panel(ax, t: np.ndarray, slack: np.ndarray) -> bool:
    """Per-robot barrier slack, or past six robots min and median over the robots and the
    robot with the smallest slack (gids ``summary_min``, ``summary_median``,
    ``summary_worst``); returns whether summarised."""
    n = slack.shape[1]
    if not summarised(n):
        for i in range(n):
            ax.plot(t, slack[:, i], color=robot_color(i), lw=1.2, label=f"robot {i + 1}")
        return False
    with np.errstate(all="ignore"):
        lowest = np.where(np.isnan(slack).all(axis=0), np.inf, np.nanmin(slack, axis=0))
        w = int(np.argmin(lowest))
        ax.plot(t, np.nanmin(slack, axis=1), color="0.15", lw=1.0,
                label=f"min over {n} robots", gid="summary_min")
        ax.plot(t, slack[:, w], color=robot_color(w), lw=1.6, alpha=0.9,
                label=f"closest: robot {w + 1}", gid="summary_worst")
        ax.plot(t, np.nanmedian(slack, axis=1), color="0.45", lw=1.0, ls="--",
                label="median", gid="summary_median")
    ax.legend(fontsize=7, loc="upper right")
    return True


def _metric_text(value: float, unit: str, none: str = "none") -> str:
    if math.isnan(value):
        return "–"
    if math.isinf(value):
        return none
    return f"{value:.3g} {unit}".rstrip()


def safety_title(metrics) -> str:
    """The safety figure's headline: min pair distance, min clearance, collisions and the
    time the filter was active.

    Parameters
    ----------
    metrics : Metrics or mapping of str to float
        One run's metrics (:data:`clustersync.metrics.SAFETY` names).

    Returns
    -------
    str
        E.g. ``"min pair distance 0.335 m · min clearance 0.095 m · 0 collisions · filter
        active 26.2 s"`` (min clearance ``none (no obstacles)`` without obstacles, ``–``
        where unknown).
    """
    col = metrics["collisions"]
    cols = "– collisions" if math.isnan(col) else f"{col:g} collision{'s' * (col != 1)}"
    return (f"min pair distance {_metric_text(metrics['min_pair_distance'], 'm')} · "
            f"min clearance {_metric_text(metrics['min_clearance'], 'm', 'none (no obstacles)')}"
            f" · {cols} · "
            f"filter active {_metric_text(metrics['filter_active_time'], 's')}")


def plot_safety(result: SimulationResult, run: int = 0) -> Figure:
    """What the robot-level safety filter did (runs with ``[safety] enabled = true``).

    Three panels against time: each robot's smallest barrier slack (m: its point-ahead
    distance to the nearest robot or obstacle minus the safe distance; the filter keeps it
    ≥ 0, the dashed line, gid ``slack_zero``), the change the filter made,
    ‖ż_i − ż_i^nom‖ (m/s), and the number of active constraints of each robot. Red spans
    (gid ``infeasible``) mark the steps whose QP had no solution (the robots were
    stopped); spans in a robot's colour (``stalled_i``) its stalled steps. Past six robots
    the panels are summaries (slack: its minimum and median over the robots and the robot
    that came closest; the others as :func:`plot_velocities`). The title gives the run's
    min pair distance, min clearance, collisions and filter-active time.

    Parameters
    ----------
    result : SimulationResult
        Recorded by a driver that runs the filter (``result.safety`` set).
    run : int

    Returns
    -------
    Figure

    Raises
    ------
    RangeError
        The filter is off in this run's scenario, or the result has no filter record.
    """
    _check(result, run)
    scen = result.scenarios[run]
    S = result.safety
    if not scen.safety.enabled or S is None:
        why = ("the result has no filter record" if scen.safety.enabled
               else f"[safety] enabled = false in scenario {scen.name!r}")
        raise RangeError(f"kinds: 'safety' needs a run with the safety filter on ({why})")
    t, n, dt = result.t, result.n_robots, result.dt
    slack = np.where(np.isfinite(S.barrier[run]), S.barrier[run], np.nan)
    fig, ax = _figure(3, 1, size=(7.0, 7.4))
    summary = _slack_panel(ax[0, 0], t, slack)
    ax[0, 0].axhline(0.0, color="k", ls="--", lw=0.8, gid="slack_zero")
    ax[0, 0].set_ylabel("barrier slack (m)")
    _robot_panel(ax[1, 0], t, S.change[run], r"$\|\dot z_i - \dot z_i^{nom}\|$", "m/s",
                 commands=True)
    ax[1, 0].set_ylabel(r"$\|\dot z_i - \dot z_i^{nom}\|$ (m/s)")
    active = S.active[run].astype(float)
    if summary:
        _robot_panel(ax[2, 0], t, active, "active", "", commands=True)
    else:
        for i in range(n):
            ax[2, 0].step(t, active[:, i], where="post", color=robot_color(i), lw=1.1,
                          label=f"robot {i + 1}")
    ax[2, 0].set_ylabel("active constraints")
    ax[2, 0].yaxis.get_major_locator().set_params(integer=True)
    from matplotlib.patches import Patch

    panels = ax[:, 0]
    handles = []
    if _spans(panels, t, dt, S.infeasible[run], color="#cb181d", alpha=0.3,
              gid="infeasible"):
        handles.append(Patch(color="#cb181d", alpha=0.3, label="infeasible (stopped)"))
    stalled = [i for i in range(n)
               if _spans(panels, t, dt, S.stalled[run][:, i], color=robot_color(i),
                         alpha=0.18, gid=f"stalled_{i + 1}")]
    if summary and stalled:
        handles.append(Patch(color="0.6", alpha=0.4,
                             label=f"stalled ({len(stalled)} robots, in their colours)"))
    else:
        handles += [Patch(color=robot_color(i), alpha=0.18, label=f"robot {i + 1} stalled")
                    for i in stalled]
    if not summary:
        h, lab = ax[0, 0].get_legend_handles_labels()
        ax[0, 0].legend(h + handles, lab + [x.get_label() for x in handles], fontsize=8,
                        ncol=3)
    elif handles:
        ax[2, 0].legend(handles=handles, fontsize=7, loc="upper left")
    _time_axes(ax)
    _disturbance_marks(result, run, ax)
    how = f" ({n} robots)" if summary else ""
    fig.suptitle(f"{scen.name}: safety filter{how}\n{safety_title(result.metrics[run])}",
                 fontsize=10)
    return fig


def plot_clearance(result: SimulationResult, run: int = 0) -> Figure:
    """The cluster-level policy's plan (``[safety.cluster] enabled = true`` with obstacles):
    the shape scale κ(t) and the turn ψ(t) of the desired formation.

    κ is drawn with its floor ``kappa_min`` (dashed, gid ``kappa_min``); ψ (clockwise, like
    θ_c) is drawn in **degrees** (its candidates are multiples of 15°), unlike the other
    figures' radians. Grey spans (gid ``event_k``) are the plan's events (clipped to the
    planned interval), labelled with the obstacles they pass (numbered as in
    ``[[obstacles]]``, from 1) and marked "κ_min reached" where even the floor does not
    clear (the robot-level filter does the rest).
    The values are the plan's own samples (:class:`clustersync.avoidance.ClearancePlan`
    ``times``, ``kappa``, ``psi``; gids ``kappa`` and ``psi``).

    Parameters
    ----------
    result : SimulationResult
        Recorded result.
    run : int

    Returns
    -------
    Figure

    Raises
    ------
    RangeError
        The run's scenario has no clearance plan.
    """
    _check(result, run)
    scen = result.scenarios[run]
    plan = scen.clearance_plan()
    if plan is None:
        raise RangeError(f"kinds: 'clearance' needs the cluster policy "
                         f"([safety.cluster] enabled = true) and obstacles; scenario "
                         f"{scen.name!r} has no clearance plan")
    fig, ax = _figure(2, 1, size=(7.0, 4.8))
    k_ax, p_ax = ax[0, 0], ax[1, 0]
    k_ax.plot(plan.times, plan.kappa, color="C0", lw=1.4, gid="kappa", label=r"$\kappa(t)$")
    kmin = scen.safety.cluster.kappa_min
    k_ax.axhline(kmin, color="k", ls="--", lw=0.8, gid="kappa_min",
                 label=rf"$\kappa_{{min}}$ = {kmin:g}")
    k_ax.set_ylabel(r"shape scale $\kappa$")
    k_ax.set_ylim(min(kmin, float(plan.kappa.min())) - 0.05, 1.05)
    p_ax.plot(plan.times, np.degrees(plan.psi), color="C1", lw=1.4, gid="psi",
              label=r"$\psi(t)$")
    p_ax.set_ylabel(r"turn $\psi$ (deg, clockwise)")
    t0, t1 = float(plan.times[0]), float(plan.times[-1])
    for j, ev in enumerate(plan.events):
        lo, hi = max(ev.start, t0), min(ev.end, t1)  # an event may outlast the run (end inf)
        for a in (k_ax, p_ax):
            a.axvspan(lo, hi, color="0.85", alpha=0.6, lw=0, gid=f"event_{j + 1}")
        names = ", ".join(str(o + 1) for o in ev.obstacles)
        text = f"obstacle{'s' * (len(ev.obstacles) != 1)} {names}"
        if ev.kappa_min_reached:
            text += r"; $\kappa_{min}$ reached"
        mid = 0.5 * (lo + hi)
        k_ax.annotate(text, xy=(mid, 1.0), xycoords=("data", "axes fraction"),
                      xytext=(0, -3), textcoords="offset points", ha="center", va="top",
                      fontsize=7, color="#cb181d" if ev.kappa_min_reached else "0.2",
                      gid=f"event_label_{j + 1}")
    for a in (k_ax, p_ax):
        a.set_xlim(plan.times[0], plan.times[-1])
        a.legend(fontsize=8, loc="lower right")
    _time_axes(ax)
    state = "cleared" if plan.cleared else "not cleared everywhere: the filter does the rest"
    fig.suptitle(f"{scen.name}: cluster clearance plan\n{len(plan.events)} "
                 f"event{'s' * (len(plan.events) != 1)} · desired robots' min clearance "
                 f"{_metric_text(plan.min_clearance, 'm')} · {state}", fontsize=10)
    return fig


_MAKERS = {
    "paths": plot_paths,
    "cluster_errors": plot_cluster_errors,
    "tracking_errors": plot_tracking_errors,
    "orientation_errors": plot_orientation_errors,
    "sync_errors": plot_sync_errors,
    "velocities": plot_velocities,
    "wheel_speeds": plot_wheel_speeds,
    "safety": plot_safety,
    "clearance": plot_clearance,
}


def figure_kinds(result: SimulationResult, run: int = 0) -> tuple[str, ...]:
    """The figures that apply to a run: :data:`FIGURE_KINDS`, then ``safety`` when its
    scenario runs the safety filter (and the result carries its record) and ``clearance``
    when it has a clearance plan (:meth:`clustersync.scenario.Scenario.clearance_plan`).

    Parameters
    ----------
    result : SimulationResult
    run : int

    Returns
    -------
    tuple of str
        Names in the order :func:`figures` draws them.
    """
    from .results import check_run

    check_run(result, run)
    scen = result.scenarios[run]
    extra = (("safety",) if scen.safety.enabled and result.safety is not None else ()) + \
        (("clearance",) if scen.clearance_plan() is not None else ())
    return FIGURE_KINDS + extra


def figures(result: SimulationResult, run: int = 0,
            kinds: Sequence[str] | None = None) -> dict[str, Figure]:
    """All (or some) of the standard figures of one run.

    Parameters
    ----------
    result : SimulationResult
        Recorded result.
    run : int
        Run index.
    kinds : sequence of str, optional
        Names from :data:`FIGURE_KINDS` and :data:`SAFETY_FIGURE_KINDS`; default those that
        apply to the run (:func:`figure_kinds`). ``safety`` and ``clearance`` asked for a
        run they do not apply to raise.

    Returns
    -------
    dict of str to Figure

    Raises
    ------
    RangeError
        An unknown name, or ``safety`` / ``clearance`` for a run without the filter / plan.
    """
    names = list(figure_kinds(result, run) if kinds is None else kinds)
    bad = [k for k in names if k not in _MAKERS]
    if bad:
        raise RangeError(f"kinds: unknown figure(s) {bad}; expected some of "
                         f"{list(FIGURE_KINDS + SAFETY_FIGURE_KINDS)}")
    return {k: _MAKERS[k](result, run) for k in names}


def error_norms(result: SimulationResult, run: int = 0) -> dict[str, np.ndarray]:
    """Scalar error signals vs time for overlays: tracking, centroid, orientation, shape.

    Parameters
    ----------
    result : SimulationResult
    run : int

    Returns
    -------
    dict of str to ndarray, each (T,)
        ``tracking`` sqrt(Σ‖e_i‖²) (m), ``centroid`` ‖(e_xc, e_yc)‖ (m), ``orientation``
        |e_θc| (rad), ``shape`` ‖(e_p, e_q, e_β)‖ or |e_d|; from the controller's signals.
    """
    _check(result, run)
    D = result.diagnostics
    pos = list(POSITION_INDEX[result.n_robots])
    ec = D.e_c[run][:, pos]
    return {
        "tracking": np.sqrt(np.sum(D.e[run] ** 2, axis=(-1, -2))),
        "centroid": np.hypot(ec[:, 0], ec[:, 1]),
        "orientation": np.abs(ec[:, 2]),
        "shape": np.linalg.norm(ec[:, 3:], axis=-1),
    }


def _number(v: object) -> str:
    text = f"{v:g}" if isinstance(v, float) else str(v)
    return "−" + text[1:] if text.startswith("-") else text  # a typographic minus


def overlay_title(name: str, sets: Sequence[str]) -> str:
    """The title of a ``clustersync compare`` figure: scenario and the values compared.

    Parameters
    ----------
    name : str
        Base scenario name.
    sets : sequence of str
        The ``--set PATH=V1,V2,...`` texts.

    Returns
    -------
    str
        E.g. ``"s6: mu_bar = 0 vs −0.3"``; fields are joined by ``"; "``.
    """
    from .scenario import parse_override

    parts = []
    for text in sets:
        path, values = parse_override(text)
        parts.append(f"{path.split('.')[-1]} = " + " vs ".join(_number(v) for v in values))
    return f"{name}: " + "; ".join(parts) if parts else name


def plot_overlay(runs: Sequence[tuple[str, SimulationResult, int]],
                 title: str | None = None) -> Figure:
    """Overlay of the error norms of several runs (for ``clustersync compare``).

    Parameters
    ----------
    runs : sequence of (label, SimulationResult, run index)
    title : str, optional
        Figure title (see :func:`overlay_title`); default the runs' common scenario name
        and the labels, ``"<name>: <label 1> vs <label 2> ..."``.

    Returns
    -------
    Figure
        Four panels on a log scale: tracking, centroid, orientation, shape error.
    """
    if not runs:
        raise RangeError("runs: expected at least one (label, result, run) to overlay")
    fig, ax = _figure(2, 2, size=(9.0, 5.6))
    units = {"tracking": "m", "centroid": "m", "orientation": "rad", "shape": "m, rad"}
    for j, (label, res, r) in enumerate(runs):
        norms = error_norms(res, r)
        for a, (name, sig) in zip(ax.ravel(), norms.items(), strict=True):
            a.semilogy(res.t, np.maximum(sig, 1e-6), color=f"C{j}", lw=1.1, label=label)
            a.set_ylabel(f"{name} error ({units[name]})")
    ax[0, 0].legend(fontsize=8)
    _time_axes(ax)
    if title is None:
        # variants may carry their overrides in their names: keep the shared base name
        names = [res.scenarios[r].name for _, res, r in runs]
        base = names[0]
        for nm in names[1:]:
            while not nm.startswith(base):
                base = base[:-1]
        base = base.rstrip("+-_ ,=") or "comparison"
        title = f"{base}: " + " vs ".join(lab for lab, _, _ in runs)
    fig.suptitle(title)
    return fig


def _paper_pd_region(mu_bar, beta_bar, mu: float, beta_g: float, n: int) -> np.ndarray:
    """Where the paper-pattern S_G of n robots is positive definite, from its eigenvalues:
    β − β̄ (n − 2 times) and those of [[μ, μ̄√(n−1)], [μ̄√(n−1), β + (n−2)β̄]]; for n = 2,
    β ± β̄."""
    if n == 2:
        return np.broadcast_to(beta_g - np.abs(beta_bar) > 0, np.broadcast(mu_bar,
                                                                            beta_bar).shape)
    return ((mu > 0) & (beta_g - beta_bar > 0)
            & (mu * (beta_g + (n - 2) * beta_bar) - (n - 1) * mu_bar**2 > 0))


def plot_gain_map(mu_bar: np.ndarray, beta_bar: np.ndarray, converged: np.ndarray,
                  beta_g: float = 1.0, mu: float = 1.0, L: float = 2.0, *,
                  n: int = 3) -> Figure:
    """The (μ̄, β̄) plane: the paper's interval (70), the true S_G ≻ 0 region, simulations.

    For n robots and the paper's S_G pattern (formations spec §2): S_G ≻ 0 where μ > 0,
    β − β̄ > 0 and μ(β + (n − 2)β̄) − (n − 1)μ̄² > 0 (n ≥ 3; for n = 2, whose S_G is
    [[β, β̄], [β̄, β]], where |β̄| < β); the interval (70) generalized
    is β̄ ∈ (max(−(L−1)β, −(L+1)β/(n−1)), (L−1)β/(n−1)), drawn for μ̄ as well. For n = 3
    these are the paper's.

    Parameters
    ----------
    mu_bar, beta_bar : ndarray, (A,), (C,)
        Grid axes.
    converged : ndarray of bool, (A, C)
        Simulated outcome per grid point (True = converged).
    beta_g, mu : float
        Diagonal S_G gains used.
    L : float
        The paper's scaling factor for the printed interval.
    n : int
        Robot count.

    Returns
    -------
    Figure
    """
    from matplotlib.patches import Rectangle

    from .gains import check_robot_count

    n = check_robot_count(n)
    fig, ax = _figure(size=(6.4, 6.0))
    ax = ax[0, 0]
    mb = np.linspace(min(mu_bar.min(), -1.2 * beta_g), max(mu_bar.max(), 1.2 * beta_g), 301)
    bb = np.linspace(min(beta_bar.min(), -1.2 * beta_g), max(beta_bar.max(), 1.2 * beta_g), 301)
    MB, BB = np.meshgrid(mb, bb, indexing="ij")
    pd_region = _paper_pd_region(MB, BB, mu, beta_g, n)
    ax.contourf(MB, BB, pd_region.astype(float), levels=[0.5, 1.5], colors=["#c7e9c0"],
                alpha=0.8)
    ax.contour(MB, BB, pd_region.astype(float), levels=[0.5], colors=["#238b45"],
               linewidths=1.2)
    lo = max(-(L - 1) * beta_g, -(L + 1) * beta_g / (n - 1))
    hi = (L - 1) * beta_g / (n - 1)
    ax.add_patch(Rectangle((lo, lo), hi - lo, hi - lo, fill=False, ec="#08519c", lw=1.5,
                           ls="--"))
    A, C = np.meshgrid(mu_bar, beta_bar, indexing="ij")
    ok = np.asarray(converged, bool)
    ax.scatter(A[ok], C[ok], marker="o", s=18, c="#238b45", label="simulated: converged")
    ax.scatter(A[~ok], C[~ok], marker="x", s=22, c="#cb181d", label="simulated: not converged")
    ax.plot([], [], color="#238b45", lw=1.2, label=r"$S_G \succ 0$ (true region)")
    ax.plot([], [], color="#08519c", lw=1.5, ls="--", label=f"paper's interval (70), L = {L:g}")
    ax.axhline(0, color="0.6", lw=0.6)
    ax.axvline(0, color="0.6", lw=0.6)
    ax.set_xlabel(r"$\bar\mu$")
    ax.set_ylabel(r"$\bar\beta$")
    ax.set_title(rf"gain map ($\mu$ = {mu:g}, $\beta$ = {beta_g:g}"
                 + ("" if n == 3 else f", n = {n}") + ")")
    ax.grid(alpha=0.3)
    # below the axes: inside, any corner covers grid points (the grid spans the plot)
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncol=2,
               fontsize=7, frameon=False)
    return fig


def save_figures(figs: dict[str, Figure], directory: str | Path,
                 formats: Sequence[str] = ("png", "svg"), dpi: int = 150) -> dict[str, Path]:
    """Write figures as ``<directory>/<name>.<format>``.

    Parameters
    ----------
    figs : dict of str to Figure
    directory : str or Path
        Created if missing.
    formats : sequence of str
        Any of png, svg, pdf.
    dpi : int
        Raster resolution.

    Returns
    -------
    dict of str to Path
        ``"<name>.<format>"`` → path.
    """
    bad = [f for f in formats if f not in ("png", "svg", "pdf")]
    if bad:
        raise RangeError(f"formats: expected some of png, svg, pdf, got {bad}")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    written = {}
    for name, fig in figs.items():
        for fmt in formats:
            p = out / f"{name}.{fmt}"
            fig.savefig(p, dpi=dpi)
            written[f"{name}.{fmt}"] = p
    return written
