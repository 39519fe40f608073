"""Obstacles: circles (static, moving at a constant velocity, or along a piecewise path) and
walls (half-planes), as one table of rows the compiled loop and the planners share.

Kernel storage (internal; users write ``[[obstacles]]`` tables, see
:mod:`clustersync.scenario.safety`). One obstacle is one or more rows of ``OB_COLS`` floats:

==========  ===========================================================================
column      meaning
==========  ===========================================================================
OB_KIND     ``OB_NONE`` (padding), ``OB_CIRCLE`` or ``OB_WALL``
OB_ID       obstacle number (0-based): the rows of a path share it
OB_T0/T1    the row holds for t0 ≤ t < t1 (s; ±inf for always)
OB_TREF     time (s) at which the centre is (OB_X, OB_Y)
OB_X, OB_Y  circle: centre at ``OB_TREF``; wall: a point of its boundary line (m)
OB_VX/VY    circle: velocity (m/s); wall: unit normal pointing into the free side
OB_R        circle radius (m); 0 for a wall
==========  ===========================================================================

A circle's centre at t is (x + vx (t − tref), y + vy (t − tref)). A piecewise-linear path
is one row per segment; before the first waypoint and after the last the obstacle stands
still (a row from −inf and one to +inf). A wall's signed clearance of a point p is
nᵀ(p − p₀): positive on the free side.

Layer: core math (no imports from the package but the compile policy).
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import kernel

OB_KIND, OB_ID, OB_T0, OB_T1, OB_TREF, OB_X, OB_Y, OB_VX, OB_VY, OB_R = range(10)
#: Floats per obstacle row.
OB_COLS = 10
OB_NONE, OB_CIRCLE, OB_WALL = 0, 1, 2

_EPS_T = 1e-9  # s: tolerance when comparing instants (as the engine's disturbances)


@kernel(inline="always")
def row_state(row, t):
    """Where obstacle row ``row`` is at time ``t`` (kernel).

    Parameters
    ----------
    row : ndarray, shape (OB_COLS,)
        One obstacle row.
    t : float
        Time (s).

    Returns
    -------
    tuple
        (kind: int — ``OB_NONE`` when the row does not hold at t, x m, y m, vx, vy, r m):
        for a circle its centre, velocity (m/s) and radius; for a wall a boundary point,
        its unit normal and 0.
    """
    kind = int(row[OB_KIND])
    if kind == OB_NONE or not (row[OB_T0] - _EPS_T <= t < row[OB_T1] - _EPS_T):
        return OB_NONE, 0.0, 0.0, 0.0, 0.0, 0.0
    if kind == OB_WALL:
        return kind, row[OB_X], row[OB_Y], row[OB_VX], row[OB_VY], 0.0
    dt = t - row[OB_TREF]
    return (kind, row[OB_X] + row[OB_VX] * dt, row[OB_Y] + row[OB_VY] * dt, row[OB_VX],
            row[OB_VY], row[OB_R])


@kernel(inline="always")
def point_clearance_kernel(table, x, y, t):
    """Smallest clearance (m) of the point (x, y) to the obstacles of ``table`` at ``t``.

    Circles count from their rim (distance to the centre minus the radius), walls from
    their line (signed: negative behind the wall). inf without obstacles.

    Parameters
    ----------
    table : ndarray, shape (R, OB_COLS)
        Obstacle rows.
    x, y : float
        The point (m).
    t : float
        Time (s).

    Returns
    -------
    float
    """
    best = math.inf
    for j in range(table.shape[0]):
        kind, ox, oy, vx, vy, r = row_state(table[j], t)
        if kind == OB_CIRCLE:
            best = min(best, math.sqrt((x - ox) ** 2 + (y - oy) ** 2) - r)
        elif kind == OB_WALL:
            best = min(best, vx * (x - ox) + vy * (y - oy))
    return best


def _table(table) -> np.ndarray:
    tab = np.asarray(table, dtype=float)
    if tab.ndim != 2 or tab.shape[1] != OB_COLS:
        raise ValueError(f"obstacle table: expected shape (R, {OB_COLS}), got {tab.shape}")
    return tab


def obstacle_states(table: np.ndarray, t: float) -> np.ndarray:
    """The table's rows that hold at ``t``, as (kind, x, y, vx, vy, r) per row.

    Parameters
    ----------
    table : ndarray, shape (R, OB_COLS)
        Obstacle rows.
    t : float
        Time (s).

    Returns
    -------
    ndarray, shape (R, 6)
        Row-wise :func:`row_state`; rows that do not hold at t have kind ``OB_NONE`` (0).
    """
    tab = _table(table)
    out = np.zeros((tab.shape[0], 6))
    kind = tab[:, OB_KIND].astype(int)
    live = (kind != OB_NONE) & (tab[:, OB_T0] - _EPS_T <= t) & (t < tab[:, OB_T1] - _EPS_T)
    circle = live & (kind == OB_CIRCLE)
    dt = np.where(circle, t - tab[:, OB_TREF], 0.0)
    out[:, 0] = np.where(live, kind, OB_NONE)
    out[:, 1] = np.where(live, tab[:, OB_X] + np.where(circle, tab[:, OB_VX] * dt, 0.0), 0.0)
    out[:, 2] = np.where(live, tab[:, OB_Y] + np.where(circle, tab[:, OB_VY] * dt, 0.0), 0.0)
    out[:, 3] = np.where(live, tab[:, OB_VX], 0.0)
    out[:, 4] = np.where(live, tab[:, OB_VY], 0.0)
    out[:, 5] = np.where(circle, tab[:, OB_R], 0.0)
    return out


def clearance(points: np.ndarray, table: np.ndarray, t: float | np.ndarray) -> np.ndarray:
    """Clearance (m) of points to every obstacle: rim distance for circles, signed line
    distance for walls (negative inside a circle or behind a wall).

    Parameters
    ----------
    points : array_like, shape (..., 2)
        Points (m). A batch of times broadcasts against the points' leading axes.
    table : ndarray, shape (R, OB_COLS)
        Obstacle rows.
    t : float or array_like
        Time(s) (s), broadcast against ``points[..., 0]``.

    Returns
    -------
    ndarray, shape (..., R)
        Clearance to each row; inf for rows that do not hold at that time.
    """
    tab = _table(table)
    p = np.asarray(points, dtype=float)
    if p.shape[-1:] != (2,):
        raise ValueError(f"points: expected shape (..., 2), got {p.shape}")
    tt = np.asarray(t, dtype=float)[..., None]
    kind = tab[:, OB_KIND].astype(int)
    live = (kind != OB_NONE) & (tab[:, OB_T0] - _EPS_T <= tt) & (tt < tab[:, OB_T1] - _EPS_T)
    circle = kind == OB_CIRCLE
    dt = tt - tab[:, OB_TREF]
    ox = tab[:, OB_X] + np.where(circle, tab[:, OB_VX] * dt, 0.0)
    oy = tab[:, OB_Y] + np.where(circle, tab[:, OB_VY] * dt, 0.0)
    px, py = p[..., 0:1], p[..., 1:2]
    rim = np.hypot(px - ox, py - oy) - tab[:, OB_R]
    line = tab[:, OB_VX] * (px - ox) + tab[:, OB_VY] * (py - oy)
    return np.where(live, np.where(circle, rim, line), np.inf)


def circle_rows(ident: int, center, radius: float, velocity=(0.0, 0.0)) -> np.ndarray:
    """Rows of a circle: static or at a constant velocity from t = 0.

    Parameters
    ----------
    ident : int
        Obstacle number (0-based).
    center : (float, float)
        Centre at t = 0 (m).
    radius : float
        Radius (m).
    velocity : (float, float)
        Constant velocity (m/s).

    Returns
    -------
    ndarray, shape (1, OB_COLS)
    """
    row = np.zeros((1, OB_COLS))
    row[0, [OB_KIND, OB_ID, OB_T0, OB_T1, OB_TREF]] = OB_CIRCLE, ident, -np.inf, np.inf, 0.0
    row[0, [OB_X, OB_Y, OB_VX, OB_VY, OB_R]] = (*center, *velocity, radius)
    return row


def path_rows(ident: int, waypoints, radius: float) -> np.ndarray:
    """Rows of a circle moving along a piecewise-linear path, standing still before the
    first waypoint and after the last.

    Parameters
    ----------
    ident : int
        Obstacle number (0-based).
    waypoints : array_like, shape (K, 3)
        (t s, x m, y m), times strictly increasing.
    radius : float
        Radius (m).

    Returns
    -------
    ndarray, shape (K + 1, OB_COLS)
    """
    w = np.asarray(waypoints, dtype=float)
    if w.ndim != 2 or w.shape[1] != 3 or w.shape[0] < 1 or np.any(np.diff(w[:, 0]) <= 0):
        raise ValueError("path: expected (t, x, y) waypoints with increasing times")
    k = w.shape[0]
    rows = np.zeros((k + 1, OB_COLS))
    rows[:, OB_KIND], rows[:, OB_ID], rows[:, OB_R] = OB_CIRCLE, ident, radius
    t = np.concatenate([[-np.inf], w[:, 0], [np.inf]])
    rows[:, OB_T0], rows[:, OB_T1] = t[:-1], t[1:]
    rows[0, [OB_TREF, OB_X, OB_Y]] = w[0]
    rows[1:, OB_TREF], rows[1:, OB_X], rows[1:, OB_Y] = w[:, 0], w[:, 1], w[:, 2]
    seg = np.diff(w, axis=0)
    rows[1:k, OB_VX] = seg[:, 1] / seg[:, 0]
    rows[1:k, OB_VY] = seg[:, 2] / seg[:, 0]
    return rows


def wall_rows(ident: int, point, normal) -> np.ndarray:
    """The row of a wall: the half-plane behind the line through ``point``, ``normal``
    pointing into the free side.

    Parameters
    ----------
    ident : int
        Obstacle number (0-based).
    point : (float, float)
        A point of the wall's line (m).
    normal : (float, float)
        Direction of the free side (normalized here; must not be zero).

    Returns
    -------
    ndarray, shape (1, OB_COLS)
    """
    nrm = np.asarray(normal, dtype=float)
    length = float(np.hypot(*nrm))
    if not length > 0:
        raise ValueError("wall normal must not be zero")
    row = np.zeros((1, OB_COLS))
    row[0, [OB_KIND, OB_ID, OB_T0, OB_T1, OB_TREF]] = OB_WALL, ident, -np.inf, np.inf, 0.0
    row[0, [OB_X, OB_Y]] = point
    row[0, [OB_VX, OB_VY]] = nrm / length
    return row
