"""Obstacles on the top views: circles (moving ones with their track), walls as a hatched
band on their obstacle side, and the safety filter's safe-distance circles around the points
ahead (:mod:`clustersync.safety`). Used by the paths figure (:mod:`clustersync.plotting`)
and the animation (:mod:`clustersync.render`); drawn only for scenarios with
``[[obstacles]]``.

Layer: outputs.
"""

from __future__ import annotations

import numpy as np

from .robotstyle import robot_color

__all__ = ["draw_obstacles", "obstacle_centres", "points_ahead", "safe_radius"]

_OBSTACLE_FACE = "0.55"  # fill of an obstacle disc (grey: the robots own the colours)
_OBSTACLE_EDGE = "0.2"
_WALL_HATCH = "////"


def obstacle_centres(scenario, ident: int, times) -> np.ndarray:
    """Where circle obstacle ``ident`` of a scenario is at the given times.

    Parameters
    ----------
    scenario : Scenario
        A scenario with ``[[obstacles]]``; ``ident`` indexes ``scenario.obstacles``.
    ident : int
        Obstacle number (0-based), a circle.
    times : array_like, shape (T,)
        Times (s).

    Returns
    -------
    ndarray, shape (T, 2)
        Centre (m), from the obstacle table as the loop sees it (the first row that holds at
        each time, :func:`clustersync.obstacles.row_state`).
    """
    from .obstacles import _EPS_T, OB_ID, OB_T0, OB_T1, OB_TREF, OB_VX, OB_VY, OB_X, OB_Y

    tab = scenario.obstacle_table()
    rows = tab[tab[:, OB_ID] == ident]
    tt = np.atleast_1d(np.asarray(times, dtype=float))[:, None]
    live = (rows[:, OB_T0] - _EPS_T <= tt) & (tt < rows[:, OB_T1] - _EPS_T)  # (T, K)
    r = rows[np.argmax(live, axis=1)]  # a path's rows tile the time axis: one holds
    dt = tt[:, 0] - r[:, OB_TREF]
    return np.stack([r[:, OB_X] + r[:, OB_VX] * dt, r[:, OB_Y] + r[:, OB_VY] * dt], axis=-1)


def _moves(ob) -> bool:
    return ob.path is not None or (ob.velocity is not None and any(ob.velocity))


def _obstacle_box(scenario, t: np.ndarray, points: np.ndarray, pad: float = 0.3
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The view (lo, hi) (m) that holds ``points`` (..., 2), every circle obstacle over
    ``t`` and a stretch of every wall (its line's nearest point to the view's centre)."""
    from .scenario.safety import WallObstacle

    pts = [np.asarray(points, dtype=float).reshape(-1, 2)]
    walls = []
    for k, ob in enumerate(scenario.obstacles):
        if isinstance(ob, WallObstacle):
            walls.append(ob)
            continue
        c = obstacle_centres(scenario, k, t if _moves(ob) else t[:1])
        pts += [c - ob.radius, c + ob.radius]
    allp = np.concatenate(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    centre = 0.5 * (lo + hi)
    for w in walls:  # the line's point nearest to the view's centre, with room for the band
        n = np.asarray(w.unit_normal)
        foot = centre - n * float(n @ (centre - np.asarray(w.point)))
        lo, hi = np.minimum(lo, foot - 0.1), np.maximum(hi, foot + 0.1)
    return lo - pad, hi + pad


def _wall_band(point, normal, lo, hi, width: float) -> np.ndarray | None:
    """The wall's line clipped to the box [lo, hi] and a band ``width`` deep behind it, as a
    polygon (4, 2) (m): the first two vertices are the line; None if the line misses."""
    p0 = np.asarray(point, dtype=float)
    n = np.asarray(normal, dtype=float)
    n = n / np.hypot(*n)
    d = np.array([-n[1], n[0]])
    s_lo, s_hi = -np.inf, np.inf
    for ax in range(2):  # slab clipping of p0 + s d
        if abs(d[ax]) < 1e-12:
            if not lo[ax] <= p0[ax] <= hi[ax]:
                return None
            continue
        a, b = (lo[ax] - p0[ax]) / d[ax], (hi[ax] - p0[ax]) / d[ax]
        s_lo, s_hi = max(s_lo, min(a, b)), min(s_hi, max(a, b))
    if not s_hi > s_lo:
        return None
    a, b = p0 + s_lo * d, p0 + s_hi * d
    return np.array([a, b, b - width * n, a - width * n])


def draw_obstacles(ax, scenario, t: np.ndarray, lo, hi, *, at: float | None = None,
                   animated: bool = False, legend: bool = False) -> dict[str, list]:
    """Draw a scenario's obstacles on a top view.

    Circles are grey discs (gid ``obstacle_k``, k = 1 … in the order of
    ``[[obstacles]]``) where they stand at ``at``; a moving one also gets its whole track
    over ``t`` as a faint dotted line (``obstacle_trail_k``) starting at a small ring.
    Walls are their line (``wall_line_k``) and a hatched band behind it, on the obstacle
    side (``wall_k``), clipped to a box three times the view [lo, hi]; they do not widen
    the axes' data limits (the caller adds [lo, hi]).

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    scenario : Scenario
    t : ndarray, shape (T,)
        Times of the run (s), for the tracks.
    lo, hi : array_like, shape (2,)
        The view (m), see :func:`_obstacle_box`.
    at : float, optional
        Time (s) of the discs' positions; default the end of ``t``.
    animated : bool
        Leave the moving discs out of a blitted background (they move with the frames).
    legend : bool
        Label the first artist of each kind (obstacle, obstacle track, wall) for a legend.

    Returns
    -------
    dict
        ``"static"``: the artists that do not move; ``"moving"``: (Circle, obstacle number)
        pairs of the moving discs.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Polygon

    from .scenario.safety import WallObstacle

    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    span = hi - lo
    big_lo, big_hi = lo - span, hi + span  # the view may widen for the aspect ratio
    width = max(0.05, 0.03 * float(span.max()))
    when = float(t[-1] if at is None else at)
    static, moving = [], []
    seen: set[str] = set()

    def label(what: str) -> str | None:  # one legend entry per kind
        if not legend or what in seen:
            return None
        seen.add(what)
        return what

    for k, ob in enumerate(scenario.obstacles):
        if isinstance(ob, WallObstacle):
            band = _wall_band(ob.point, ob.normal, big_lo, big_hi, width)
            if band is None:
                continue
            # add_artist: the band reaches past the view and must not widen it
            static.append(ax.add_artist(Polygon(band, closed=True, fc="0.92", ec="0.35",
                                                lw=0, hatch=_WALL_HATCH, zorder=1.5,
                                                gid=f"wall_{k + 1}", label=label("wall"))))
            static.append(ax.add_artist(Line2D(band[:2, 0], band[:2, 1], color=_OBSTACLE_EDGE,
                                               lw=1.4, zorder=1.6, gid=f"wall_line_{k + 1}")))
            continue
        if _moves(ob):
            track = obstacle_centres(scenario, k, t)
            static += ax.plot(track[:, 0], track[:, 1], ":", color="0.45", lw=0.9,
                              alpha=0.6, gid=f"obstacle_trail_{k + 1}",
                              label=label("obstacle track"))
            static += ax.plot(*track[0], "o", color="0.45", ms=3, mfc="none", alpha=0.6)
            x, y = obstacle_centres(scenario, k, [when])[0]
            disc = Circle((x, y), ob.radius, fc=_OBSTACLE_FACE, ec=_OBSTACLE_EDGE, lw=0.8,
                          alpha=0.75, zorder=1.5, gid=f"obstacle_{k + 1}", animated=animated,
                          label=label("obstacle"))
            ax.add_patch(disc)
            moving.append((disc, k))
        else:
            x, y = ob.center_at(0.0)
            static.append(ax.add_patch(Circle((x, y), ob.radius, fc=_OBSTACLE_FACE,
                                              ec=_OBSTACLE_EDGE, lw=0.8, alpha=0.75,
                                              zorder=1.5, gid=f"obstacle_{k + 1}",
                                              label=label("obstacle"))))
    return {"static": static, "moving": moving}


def _safe_circles(ax, scenario, poses: np.ndarray) -> list:
    """Faint safe-distance circles of the robots at ``poses`` (n, 3), one per robot."""
    from matplotlib.patches import Circle

    rad = safe_radius(scenario)
    return [ax.add_patch(Circle(tuple(z), rad, fill=False, ec=robot_color(i), lw=0.8,
                                ls=":", alpha=0.5, gid=f"safe_{i + 1}",
                                label="safe distance / 2 (point ahead)" if i == 0 else None))
            for i, z in enumerate(points_ahead(scenario, poses))]


def safe_radius(scenario) -> float:
    """Radius (m) of a robot's safe-distance circle around its point ahead: D / 2, half the
    distance the filter keeps between two robots' points ahead (two circles touch at it).

    Parameters
    ----------
    scenario : Scenario

    Returns
    -------
    float
        r + ℓ + margin / 2 (m).
    """
    return 0.5 * scenario.safety.pair_distance(scenario.robot_radius)


def points_ahead(scenario, poses: np.ndarray) -> np.ndarray:
    """The filter's points ahead z_i = p_i + ℓ (cos q_i, sin q_i) of poses (..., n, 3).

    Parameters
    ----------
    scenario : Scenario
    poses : ndarray, shape (..., n, 3)
        Poses (m, m, rad).

    Returns
    -------
    ndarray, shape (..., n, 2)
        Points (m).
    """
    ell = scenario.safety.lookahead
    P = np.asarray(poses, dtype=float)
    return P[..., :2] + ell * np.stack([np.cos(P[..., 2]), np.sin(P[..., 2])], axis=-1)
