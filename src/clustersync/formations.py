"""Formations of n robots: presets, local positions, C² morphing (formations spec §1.2).

A desired formation is a list of n local positions (x, y) in metres, in the formation's own
frame (any origin: only the shape and its orientation matter), or a named preset:

* ``polygon`` — regular, radius ρ, robot 1 on top (+y), the others counter-clockwise;
* ``line`` — abreast along x with spacing w, robot 1 on the left;
* ``column`` — one behind another along −y with spacing w, robot 1 in front;
* ``wedge`` — a V with robot 1 at the tip (front), robots 2, 3 the first pair behind it
  (left, right), spacing w along each arm at half-angle α from −y;
* ``grid`` — rows of ``columns`` robots with spacing w, robot 1 front-left.

:func:`formation_shape` converts a formation once, by forward kinematics, into its θ_c offset
(rad, **clockwise from +y**, spec §2.3) and its shape variables s_d under a cluster
definition. :func:`formation_trajectory` puts a sequence of formations on a centroid path:
s_d(t) moves between them by quintic blends (C², so the controllers' jets stay exact), and
the θ_c offset blends by its wrapped difference.

A formation is refused when two robots are closer than ``min_distance`` (default 0.3 m, the
operational minimum of a Burger) or robot 1 is within ``min_d1`` (0.1 m) of the centroid,
where θ_c is undefined; :func:`check_trajectory_spacing` checks the same along a morph.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ._validate import as_float_array, positive, require_finite
from .angles import wrap_angle
from .conditioning import pair_distances
from .errors import RangeError, ShapeError
from .gains import check_robot_count
from .kinematics import DEFINITIONS, cluster_forward, definition_code, position_index
from .trajectories import ClusterTrajectory, Signal, SignalLike, blend, robot_references

__all__ = [
    "MIN_D1",
    "MIN_DISTANCE",
    "PRESETS",
    "MorphStep",
    "check_formation",
    "check_trajectory_spacing",
    "formation_shape",
    "formation_trajectory",
    "preset_positions",
]

#: Named formation presets.
PRESETS = ("polygon", "line", "column", "wedge", "grid")
#: Smallest robot-to-robot distance of a desired formation (m): a Burger is 0.105 m in
#: radius, so 0.3 m leaves 9 cm between two bodies.
MIN_DISTANCE = 0.3
#: Smallest distance from robot 1 to the centroid (m); θ_c is undefined at 0.
MIN_D1 = 0.1


def preset_positions(shape: str, n: int, *, radius: float | None = None, spacing: float = 0.5,
                     half_angle: float = math.radians(30.0), columns: int | None = None
                     ) -> np.ndarray:
    """Local positions of a named formation, centred on the origin.

    Parameters
    ----------
    shape : {"polygon", "line", "column", "wedge", "grid"}
        The preset (see the module docstring).
    n : int
        Robot count, 2 … 50.
    radius : float, optional
        Polygon radius ρ (m). Default: the radius whose side is ``spacing``,
        ρ = w / (2 sin(π/n)) (0.289 m for n = 3 at w = 0.5 m, the paper's triangle).
    spacing : float
        Distance w (m) between neighbours (line, column, grid; along each wedge arm), > 0.
    half_angle : float
        Wedge half-angle α (rad) between each arm and the −y axis, in (0, π/2].
    columns : int, optional
        Robots per grid row; default ⌈√n⌉.

    Returns
    -------
    ndarray, shape (n, 2)
        Positions (m), mean zero.

    Raises
    ------
    RangeError
        Unknown preset or a parameter out of range.
    """
    n = check_robot_count(n)
    w = positive(spacing, "spacing")
    i = np.arange(n, dtype=np.float64)
    if shape == "polygon":
        rho = w / (2.0 * math.sin(math.pi / n)) if radius is None else positive(radius, "radius")
        ang = 0.5 * math.pi + 2.0 * math.pi * i / n
        xy = np.column_stack([rho * np.cos(ang), rho * np.sin(ang)])
    elif shape == "line":
        xy = np.column_stack([i * w, np.zeros(n)])
    elif shape == "column":
        xy = np.column_stack([np.zeros(n), -i * w])
    elif shape == "wedge":
        a = float(half_angle)
        if not (0.0 < a <= 0.5 * math.pi):
            raise RangeError(f"half_angle: expected a value in (0, pi/2] rad, got {a!r}")
        k = np.ceil(i / 2.0)  # rank along the arm: 0 (tip), 1, 1, 2, 2, ...
        side = np.where(i % 2 == 1, -1.0, 1.0)  # robot 2 left, robot 3 right, ...
        side[0] = 0.0
        xy = np.column_stack([side * k * w * math.sin(a), -k * w * math.cos(a)])
    elif shape == "grid":
        cols = math.ceil(math.sqrt(n)) if columns is None else int(columns)
        if not 1 <= cols <= n:
            raise RangeError(f"columns: expected an integer in [1, {n}], got {columns!r}")
        xy = np.column_stack([(i % cols) * w, -(i // cols) * w])
    else:
        raise RangeError(f"shape: expected one of {list(PRESETS)}, got {shape!r}")
    return xy - xy.mean(axis=0)


def _positions(positions, name: str) -> np.ndarray:
    xy = as_float_array(positions, name)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ShapeError(f"{name}: expected n local positions [x, y] (shape (n, 2)), got "
                         f"shape {xy.shape}")
    check_robot_count(xy.shape[0])
    require_finite(xy, name)
    return xy


def check_formation(positions, *, min_distance: float = MIN_DISTANCE, min_d1: float = MIN_D1,
                    name: str = "positions") -> np.ndarray:
    """Validate a formation's local positions and return them as an (n, 2) array.

    Parameters
    ----------
    positions : array_like, shape (n, 2)
        Local positions (m).
    min_distance : float
        Smallest allowed robot-to-robot distance (m).
    min_d1 : float
        Smallest allowed distance (m) from robot 1 to the centroid (n ≥ 3).
    name : str
        Name used in the messages.

    Returns
    -------
    ndarray, shape (n, 2)

    Raises
    ------
    ShapeError
        Not an (n, 2) array with 2 ≤ n ≤ 50.
    RangeError
        Two robots closer than ``min_distance`` (the message names them) or robot 1
        within ``min_d1`` of the centroid.
    """
    xy = _positions(positions, name)
    dist, pair = pair_distances(xy)
    if float(dist) < min_distance:
        i, j = (int(v) + 1 for v in pair)
        raise RangeError(f"{name}: robots {i} and {j} are {float(dist):.3g} m apart, closer "
                         f"than the operational minimum {min_distance:g} m")
    d1 = float(np.hypot(*(xy[0] - xy.mean(axis=0))))
    if xy.shape[0] >= 3 and d1 < min_d1:
        raise RangeError(f"{name}: robot 1 is {d1:.3g} m from the centroid, closer than "
                         f"{min_d1:g} m; θ_c (robot 1's bearing from the centroid) is "
                         "undefined there, so number another robot first")
    return xy


def formation_shape(positions, definition: str | None = None) -> tuple[float, np.ndarray]:
    """θ_c offset and shape variables of a formation, by forward kinematics.

    Parameters
    ----------
    positions : array_like, shape (n, 2)
        Local positions (m), any origin.
    definition : {"triangle", "pair", "frame"}, optional
        Cluster definition; default as :func:`clustersync.kinematics.default_definition`.

    Returns
    -------
    theta_offset : float
        θ_c of the formation as given (rad, clockwise from +y, spec §2.3).
    shape : ndarray, shape (2n − 3,)
        Its shape variables (m, and rad for the triangle's β_c).
    """
    xy = _positions(positions, "positions")
    n = xy.shape[0]
    definition_code(n, definition)
    c = cluster_forward(np.column_stack([xy, np.zeros(n)]), definition=definition)
    return float(c[2]), c[list(position_index(n)[3:])]


@dataclass(frozen=True)
class MorphStep:
    """One change of formation: from ``start`` (s), over ``duration`` (s), to ``positions``.

    Parameters
    ----------
    start : float
        Time the blend begins (s), ≥ 0.
    duration : float
        Blend time T_m (s), > 0.
    positions : ndarray, shape (n, 2)
        The formation reached at ``start + duration`` (local positions, m).
    """

    start: float
    duration: float
    positions: np.ndarray


def formation_trajectory(x_c: SignalLike, y_c: SignalLike, theta_c: SignalLike, positions,
                         morph: Sequence[MorphStep] = (), definition: str | None = None
                         ) -> ClusterTrajectory:
    """Desired trajectory of a formation on a centroid path, with optional morphing.

    Parameters
    ----------
    x_c, y_c : Signal or float
        Centroid path (m).
    theta_c : Signal or float
        Cluster rotation (rad, clockwise from +y) added to the formation's own θ_c offset.
    positions : array_like, shape (n, 2)
        The formation at t = 0 (local positions, m).
    morph : sequence of MorphStep
        Later formations, in time order, each reached by a quintic blend of the shape
        variables and of the wrapped θ_c offset. Blends must not overlap.
    definition : {"triangle", "pair", "frame"}, optional
        Cluster definition; default as :func:`clustersync.kinematics.default_definition`.

    Returns
    -------
    ClusterTrajectory

    Raises
    ------
    RangeError
        Overlapping or negative morph times, or a formation of another robot count.
    """
    xy = _positions(positions, "positions")
    n = xy.shape[0]
    name = DEFINITIONS[definition_code(n, definition)]
    th0, s0 = formation_shape(xy, name)
    thetas, shapes = [th0], [s0]
    end = 0.0
    for k, step in enumerate(morph):
        p = _positions(step.positions, f"morph[{k}].positions")
        if p.shape[0] != n:
            raise RangeError(f"morph[{k}].positions: expected {n} robots, got {p.shape[0]}")
        if step.start < end:
            raise RangeError(f"morph[{k}].start: expected a time ≥ {end:g} s (after the "
                             f"previous blend ends), got {step.start:g} s")
        positive(step.duration, f"morph[{k}].duration")
        end = step.start + step.duration
        th, sh = formation_shape(p, name)
        thetas.append(th)
        shapes.append(sh)
    theta = _as_signal(theta_c) + th0
    shape_sigs = [Signal(float(v)) for v in s0]
    for k, step in enumerate(morph):
        dth = float(wrap_angle(thetas[k + 1] - thetas[k]))
        if dth:
            theta = theta + blend(dth, step.start, step.duration)
        ds = shapes[k + 1] - shapes[k]
        if name == "triangle":
            ds[2] = float(wrap_angle(ds[2]))
        for j, v in enumerate(ds):
            if v:
                shape_sigs[j] = shape_sigs[j] + blend(float(v), step.start, step.duration)
    if name == "triangle":
        return ClusterTrajectory.triangle(x_c, y_c, theta, *shape_sigs)
    if name == "pair":
        return ClusterTrajectory.pair(x_c, y_c, theta, shape_sigs[0])
    return ClusterTrajectory.frame(x_c, y_c, theta, tuple(shape_sigs))


def _as_signal(value: SignalLike) -> Signal:
    return value if isinstance(value, Signal) else Signal(float(value))


def check_trajectory_spacing(traj: ClusterTrajectory, times, *,
                             min_distance: float = MIN_DISTANCE,
                             min_d1: float = MIN_D1) -> list[str]:
    """Check that a desired formation keeps its robots apart at the given times.

    Parameters
    ----------
    traj : ClusterTrajectory
        Desired trajectory (any definition).
    times : array_like, shape (T,)
        Times to check (s), e.g. dense samples over every morph.
    min_distance, min_d1 : float
        As in :func:`check_formation` (m).

    Returns
    -------
    list of str
        One message per violated rule, naming the robots and the time; empty if all hold.
    """
    t = np.atleast_1d(as_float_array(times, "times"))
    pos = robot_references(traj, t).positions  # (T, n, 2)
    out = []
    dist, pair = pair_distances(pos)
    k = int(np.argmin(dist))
    if float(dist[k]) < min_distance:
        i, j = (int(v) + 1 for v in pair[k])
        out.append(f"robots {i} and {j} come within {float(dist[k]):.3g} m of each other at "
                   f"t = {float(t[k]):.4g} s, closer than {min_distance:g} m")
    if traj.n_robots >= 3:
        d1 = np.hypot(*(pos[:, 0] - pos.mean(axis=1)).T)
        k = int(np.argmin(d1))
        if float(d1[k]) < min_d1:
            out.append(f"robot 1 comes within {float(d1[k]):.3g} m of the centroid at "
                       f"t = {float(t[k]):.4g} s (θ_c is undefined there; min {min_d1:g} m)")
    return out
