"""How n robots are told apart and summarised, the same way in every figure and video.

Layer: outputs (beside :mod:`clustersync.plotting` and :mod:`clustersync.render`, which
draw with it). Pure numpy, no matplotlib:

* :data:`ROBOT_COLORS`: 20 qualitative colours, robot i (0-based) gets colour i mod 20 and,
  past 20 robots, a different marker (:func:`robot_marker`), so every (colour, marker) pair
  up to 60 robots is unique;
* :func:`outline_order` and :func:`closed_outline`: the formation polygon, the robots joined
  in the order of their angle around the formation's centroid (for a regular polygon and for
  3 robots this is the formation order 1 → 2 → … → n, so a triangle still looks like one;
  for a wedge it is the V closed across its back; for a line it is the line);
* :data:`SUMMARY_ABOVE` and :func:`robot_summary`: past 6 robots a per-robot panel shows
  the maximum and the median of |x| over the robots and the worst robot's |x|.
"""

from __future__ import annotations

import numpy as np

from .errors import RangeError, ShapeError

#: One colour per robot (hex sRGB), robot 1 first. Robots 1–3 keep the paper figures'
#: blue, red, green; 4–9 are the rest of matplotlib's tab10 without its grey (grey draws
#: the formation outlines); 10–20 were added greedily, each the candidate of an sRGB grid
#: (CIELAB lightness 28–78, chroma ≥ 28) farthest (CIEDE2000) from the colours before it and
#: from mid-grey. The smallest CIEDE2000 difference between two of the 20 is 16.2.
ROBOT_COLORS = (
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#bcbd22",
    "#17becf", "#3c4b00", "#0f00e1", "#87005a", "#a5b4ff", "#007869", "#966900", "#ffa5a5",
    "#2dd2a5", "#4b4b78", "#e10078", "#e1b478",
)
#: Markers of robots 1–20, 21–40 and 41–60 (start positions, colour repeats past 20).
ROBOT_MARKERS = ("o", "s", "^")
#: Robot counts above this draw per-robot time series as a summary (:func:`robot_summary`)
#: and name the robots by number on the top views instead of in the legend.
SUMMARY_ABOVE = 6

_TIE = 1e-6  # rad: angles closer than this around the centroid count as one direction


def robot_color(i: int) -> str:
    """The colour of robot ``i``.

    Parameters
    ----------
    i : int
        Robot index, 0-based.

    Returns
    -------
    str
        Hex sRGB, ``ROBOT_COLORS[i % 20]``.
    """
    return ROBOT_COLORS[int(i) % len(ROBOT_COLORS)]


def robot_marker(i: int) -> str:
    """The matplotlib marker of robot ``i``: ``"o"`` for robots 1–20, then ``"s"``, ``"^"``.

    Parameters
    ----------
    i : int
        Robot index, 0-based.

    Returns
    -------
    str
    """
    return ROBOT_MARKERS[(int(i) // len(ROBOT_COLORS)) % len(ROBOT_MARKERS)]


def robot_rgb(i: int) -> tuple[float, float, float]:
    """The colour of robot ``i`` as (r, g, b) in [0, 1] (for MuJoCo and PIL).

    Parameters
    ----------
    i : int
        Robot index, 0-based.

    Returns
    -------
    tuple of float
    """
    h = robot_color(i)
    return tuple(int(h[k:k + 2], 16) / 255.0 for k in (1, 3, 5))  # type: ignore[return-value]


def summarised(n: int) -> bool:
    """Whether ``n`` robots get summary panels (n > :data:`SUMMARY_ABOVE`).

    Parameters
    ----------
    n : int
        Robot count.

    Returns
    -------
    bool
    """
    return int(n) > SUMMARY_ABOVE


def _points(points, name: str) -> np.ndarray:
    P = np.asarray(points, dtype=np.float64)
    if P.ndim < 2 or P.shape[-1] != 2 or P.shape[-2] < 2:
        raise ShapeError(f"{name}: expected positions of shape (..., n, 2) with n ≥ 2, got "
                         f"shape {P.shape}")
    return P


def outline_order(points) -> np.ndarray:
    """The order in which the formation polygon visits the robots.

    Robots are sorted by their angle around the formation's centroid, counter-clockwise from
    robot 1's direction (robots in one direction, within 1e-6 rad, nearest first), so the
    outline starts at robot 1. The result is a star-shaped polygon through every robot.

    Parameters
    ----------
    points : array_like, shape (..., n, 2)
        Positions (m), e.g. the desired formation at each instant.

    Returns
    -------
    ndarray of int, shape (..., n)
        A permutation of 0 … n − 1 per leading index, starting with 0.
    """
    P = _points(points, "points")
    rel = P - P.mean(axis=-2, keepdims=True)
    ang = np.arctan2(rel[..., 1], rel[..., 0])
    ang = np.mod(ang - ang[..., :1], 2.0 * np.pi)  # robot 1 at 0
    ang = np.where(ang > 2.0 * np.pi - _TIE, 0.0, ang)  # just below 2π is robot 1's ray
    ang = np.round(ang / _TIE)
    dist = np.hypot(rel[..., 0], rel[..., 1])
    # lexsort over the last axis: primary key angle, then distance
    order = np.lexsort((dist, ang), axis=-1)
    # robot 1 first (it may share its ray with a robot nearer the centroid)
    first = np.argmax(order == 0, axis=-1)[..., None]
    idx = (np.arange(P.shape[-2]) + first) % P.shape[-2]
    return np.take_along_axis(order, idx, axis=-1)


def closed_outline(points, order=None) -> np.ndarray:
    """The formation polygon's vertices, closed (the first vertex repeated at the end).

    Parameters
    ----------
    points : array_like, shape (..., n, 2)
        Positions (m).
    order : array_like of int, shape (..., n), optional
        Visiting order (:func:`outline_order`); default that of ``points`` themselves. Pass
        the desired formation's order to draw the actual robots, so that a robot out of
        place shows as a crossed polygon.

    Returns
    -------
    ndarray, shape (..., n + 1, 2)
        For n = 2 the segment between the robots, there and back.
    """
    P = _points(points, "points")
    o = outline_order(P) if order is None else np.asarray(order, dtype=np.intp)
    if o.shape != P.shape[:-1]:
        raise ShapeError(f"order: expected shape {P.shape[:-1]}, got {o.shape}")
    o = np.concatenate([o, o[..., :1]], axis=-1)
    return np.take_along_axis(P, o[..., None], axis=-2)


def robot_summary(t, values, by: str = "integral") -> dict[str, np.ndarray | int]:
    """Summary of one per-robot signal: max and median of |x| over the robots, the worst robot.

    Parameters
    ----------
    t : array_like, shape (T,)
        Time (s).
    values : array_like, shape (T, n)
        The signal of each robot (any unit).
    by : {"integral", "peak"}
        What makes a robot the worst: the largest ∫|x_i| dt (for errors) or the largest
        peak max_t |x_i| (for commands, where the limit matters); ties go to the other
        criterion, then to the lowest index.

    Returns
    -------
    dict
        ``max`` and ``median``: ndarray (T,), max_i |x_i(t)| and median_i |x_i(t)|;
        ``worst``: int, the 0-based worst robot; ``worst_curve``: ndarray (T,), its
        |x_i(t)|.
    """
    t = np.asarray(t, dtype=np.float64)
    x = np.abs(np.asarray(values, dtype=np.float64))
    if x.ndim != 2 or x.shape[0] != t.shape[0]:
        raise ShapeError(f"values: expected shape ({t.shape[0]}, n), got {x.shape}")
    if by not in ("integral", "peak"):
        raise RangeError(f"by: expected 'integral' or 'peak', got {by!r}")
    integral = np.trapezoid(x, t, axis=0) if t.shape[0] > 1 else x[0]
    peak = x.max(axis=0)
    keys = (integral, peak) if by == "integral" else (peak, integral)
    worst = int(np.lexsort((np.arange(x.shape[1]), -keys[1], -keys[0]))[0])
    return {"max": x.max(axis=1), "median": np.median(x, axis=1), "worst": worst,
            "worst_curve": x[:, worst]}
