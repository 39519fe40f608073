"""``[formation]`` and ``[controller.coupling]``: the desired shape of n robots and S_G.

Kept apart from :mod:`clustersync.scenario.specs` (the other sections) so that each module
stays one concept. Both are frozen, validated dataclasses like every section.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from ..conditioning import pair_distances
from ..errors import ClusterSyncError, RangeError
from ..formations import (
    MIN_D1,
    MIN_DISTANCE,
    PRESETS,
    MorphStep,
    check_formation,
    check_trajectory_spacing,
    formation_shape,
    formation_trajectory,
    preset_positions,
)
from ..gains import (
    GRAPH_TOPOLOGIES,
    SYNC_ENTRY_MAX,
    graph_edges,
    graph_sync_matrix,
    paper_sync_matrix,
)
from ..kinematics import DEFINITIONS, default_definition
from ..trajectories import ClusterTrajectory, robot_references
from ._schema import (
    ScenarioError,
    _at,
    _build,
    _choice,
    _describe,
    _field,
    _integer,
    _num,
    _number,
    _number_or_numbers,
    _optional,
    _Range,
    _sequence,
    _Spec,
    _translated,
)

#: ``shape = "trajectory"``: keep the shape the [trajectory] section gives (the paper's
#: presets are triangles) — the default for 2 and 3 robots.
FROM_TRAJECTORY = "trajectory"

_SHAPES = (FROM_TRAJECTORY, *PRESETS)

_AUTO = "auto"

#: A formation fits a lab: robots within 50 m of the centroid, spacings 0.05–20 m.
_LOCAL = _Range(-50.0, 50.0)

_SPACING = _Range(0.05, 20.0)

_RADIUS = _Range(0.05, 50.0)

_HALF_ANGLE = _Range(0.0, 0.5 * math.pi, lo_open=True)

#: Morph times (s): within a day; a blend shorter than 0.1 s asks a TurtleBot3 for an
#: impossible jerk.
_MORPH_START = _Range(0.0, 1e5)

_MORPH_DURATION = _Range(0.1, 1e4)

#: Samples per blend at which the desired robots' spacing is checked: a quintic blend moves
#: a robot by at most 1.9/200 of its path between two samples.
_MORPH_SAMPLES = 201


def _pairs(value: Any) -> tuple[tuple[float, float], ...]:
    """An array of [x, y] local positions (m) within ±50 m."""
    items = _sequence(value, "an array of [x m, y m] positions")
    out = []
    for i, item in enumerate(items):
        with _at(str(i)):
            row = _sequence(item, "[x m, y m] (2 numbers)")
            if len(row) != 2:
                raise ScenarioError(f"expected [x m, y m] (2 numbers), got {_describe(item)}")
            out.append(tuple(_number(v, _LOCAL) for v in row))
    return tuple(out)


@dataclass(frozen=True)
class ShapeSpec(_Spec):
    """The fields that describe one formation, shared by ``[formation]`` and each morph step.

    Parameters
    ----------
    shape : str, optional
        ``"trajectory"`` (keep the [trajectory] section's shape: the paper's triangle; the
        default for 2 and 3 robots), or a preset: ``"polygon"`` (the default for 4 or more
        robots), ``"line"``, ``"column"``, ``"wedge"``, ``"grid"``
        (:func:`clustersync.formations.preset_positions`).
    positions : tuple of (float, float), optional
        Explicit local positions [x m, y m], one per robot, within ±50 m (instead of
        ``shape``).
    radius : float, optional
        Polygon radius (m), in [0.05, 50]; default: the radius whose side is ``spacing``.
    spacing : float
        Neighbour spacing (m), in [0.05, 20], default 0.5.
    half_angle : float
        Wedge half-angle (rad), in (0, π/2], default π/6.
    columns : int, optional
        Robots per grid row, in [1, n]; default ⌈√n⌉.

    Raises
    ------
    ScenarioError
        A field out of range, or both ``shape`` and ``positions``.
    """

    shape: str | None = _field(None, _optional(partial(_choice, options=_SHAPES)))
    positions: tuple[tuple[float, float], ...] | None = _field(None, _optional(_pairs))
    radius: float | None = _field(None, _optional(partial(_number, rng=_RADIUS)))
    spacing: float = _num(0.5, _SPACING)
    half_angle: float = _num(math.radians(30.0), _HALF_ANGLE)
    columns: int | None = _field(None, _optional(partial(_integer, rng=_Range(1, 50))))

    def _check(self) -> None:
        if self.shape is not None and self.positions is not None:
            raise ScenarioError("give a preset shape or explicit positions, not both",
                                "positions")

    def local_positions(self, n: int, default: str | None = None) -> np.ndarray | None:
        """The formation's local positions (n, 2) in m, or None for ``shape = "trajectory"``.

        Parameters
        ----------
        n : int
            Robot count.
        default : str, optional
            The shape used when none is given; default ``"trajectory"`` for up to 3 robots,
            ``"polygon"`` for more.

        Returns
        -------
        ndarray or None

        Raises
        ------
        ScenarioError
            A wrong number of positions, a preset parameter out of range, or robots closer
            than 0.3 m (named) / robot 1 within 0.1 m of the centroid.
        """
        if self.positions is not None:
            if len(self.positions) != n:
                raise ScenarioError(f"expected {n} positions, one per robot (robots.count = "
                                    f"{n}), got {len(self.positions)}", "positions")
            xy = np.array(self.positions, dtype=np.float64)
            where, what = "positions", ""
        else:
            shape = self.shape or default or (FROM_TRAJECTORY if n <= 3 else "polygon")
            if shape == FROM_TRAJECTORY:
                return None
            if self.columns is not None and self.columns > n:
                raise ScenarioError(f"expected at most {n} columns (robots.count), got "
                                    f"{self.columns}", "columns")
            with _translated("shape"):
                xy = preset_positions(shape, n, radius=self.radius, spacing=self.spacing,
                                      half_angle=self.half_angle, columns=self.columns)
            where = _distance_parameter(self, shape, xy)
            what = f"in the {shape} formation ({_preset_parameters(self, shape)}), "
        try:
            return check_formation(xy, min_distance=MIN_DISTANCE, min_d1=MIN_D1)
        except RangeError as exc:  # "positions: robots 1 and 2 are ..."
            raise ScenarioError(what + str(exc).partition(": ")[2], where) from None


def _distance_parameter(spec: ShapeSpec, shape: str, xy: np.ndarray) -> str:
    """The preset parameter that sets the closest distance of ``xy``: the one to change."""
    if shape == "polygon":
        return "radius" if spec.radius is not None else "spacing"
    if shape == "wedge":  # the two robots of one rank (2 and 3, 4 and 5, ...): the angle
        i, j = sorted(int(v) for v in pair_distances(xy)[1])
        return "half_angle" if i % 2 == 1 and j == i + 1 else "spacing"
    return "spacing"


def _preset_parameters(spec: ShapeSpec, shape: str) -> str:
    """The parameters of a preset as a message fragment, e.g. ``spacing = 0.5 m``."""
    if shape == "polygon" and spec.radius is not None:
        return f"radius = {spec.radius:g} m"
    out = f"spacing = {spec.spacing:g} m"
    if shape == "wedge":
        out += f", half_angle = {spec.half_angle:.4g} rad"
    elif shape == "grid" and spec.columns is not None:
        out += f", columns = {spec.columns}"
    return out


@dataclass(frozen=True)
class MorphSpec(ShapeSpec):
    """``[[formation.morph]]``: change to another formation during the run.

    Parameters
    ----------
    at : float
        Time the change begins (s), in [0, 1e5].
    duration : float
        Blend time T_m (s), in [0.1, 1e4]; the shape follows a C² quintic blend.

    Notes
    -----
    The formation reached is given by the :class:`ShapeSpec` fields ``shape``,
    ``positions``, ``radius``, ``spacing``, ``half_angle`` and ``columns`` (``shape`` or
    ``positions`` required; ``shape = "trajectory"`` is not allowed here).

    Raises
    ------
    ScenarioError
        A field out of range, or neither/both of shape and positions.
    """

    at: float = _num(0.0, _MORPH_START)
    duration: float = _num(10.0, _MORPH_DURATION)

    def _check(self) -> None:
        super()._check()
        if self.shape is None and self.positions is None:
            raise ScenarioError("a morph step needs a shape or positions", "shape")
        if self.shape == FROM_TRAJECTORY:
            raise ScenarioError(f"expected one of {list(PRESETS)} in a morph step, got "
                                f"{FROM_TRAJECTORY!r}", "shape")


def _morphs(value: Any) -> tuple[MorphSpec, ...]:
    items = _sequence(value, "an array of tables ([[formation.morph]])")
    out = []
    for i, item in enumerate(items):
        with _at(str(i)):
            out.append(_build(MorphSpec, item))
    return tuple(out)


@dataclass(frozen=True)
class FormationSpec(ShapeSpec):
    """``[formation]``: the desired formation of the robots and how it changes.

    Parameters
    ----------
    definition : str
        Cluster definition (formations spec §1): ``"triangle"`` (3 robots), ``"pair"``
        (2), ``"frame"`` (any n) or ``"auto"`` (default: triangle for 3, pair for 2, frame
        otherwise).
    morph : tuple of MorphSpec
        Later formations (``[[formation.morph]]``), in time order, not overlapping.

    Notes
    -----
    The formation at t = 0 is given by the :class:`ShapeSpec` fields ``shape``,
    ``positions``, ``radius``, ``spacing``, ``half_angle`` and ``columns``.

    Raises
    ------
    ScenarioError
        A field out of range. Whether the formation fits the robot count, keeps robots
        0.3 m apart (also during every morph) and robot 1 0.1 m from the centroid is
        checked by :meth:`build`.
    """

    definition: str = _field(_AUTO, partial(_choice, options=(_AUTO, *DEFINITIONS)))
    morph: tuple[MorphSpec, ...] = _field((), _morphs)

    def resolved_definition(self, n: int) -> str:
        """The cluster definition for ``n`` robots (``auto`` resolved).

        Parameters
        ----------
        n : int
            Robot count.

        Returns
        -------
        str
        """
        return default_definition(n) if self.definition == _AUTO else self.definition

    def build(self, base: ClusterTrajectory, n: int, shape_given: bool = False,
              allow_close: bool = False) -> ClusterTrajectory:
        """Put this formation on the centroid path of ``base``.

        Parameters
        ----------
        base : ClusterTrajectory
            The [trajectory] section's trajectory (x_c, y_c, θ_c are kept; its shape is
            used for ``shape = "trajectory"``).
        n : int
            Robot count.
        shape_given : bool
            The [trajectory] section names shape variables: they are the formation, and a
            shape or positions here is refused as a contradiction.
        allow_close : bool
            A morph may bring robots closer than 0.3 m (``[safety] enabled = true``: the
            safety filter keeps them apart); robot 1 must still keep 0.1 m from the
            centroid.

        Returns
        -------
        ClusterTrajectory

        Raises
        ------
        ScenarioError
            The definition does not fit n, a formation is infeasible, or robots come closer
            than 0.3 m during a morph without ``allow_close`` (named ``formation.…``).
        """
        with _at("formation"):
            name = self.resolved_definition(n)
            if (name == "triangle" and n != 3) or (name == "pair" and n != 2):
                raise ScenarioError(f"{name!r} needs {3 if name == 'triangle' else 2} robots, "
                                    f"robots.count = {n}; use 'frame' or 'auto'", "definition")
            if shape_given and (self.positions is not None or self.shape not in (
                    None, FROM_TRAJECTORY)):
                raise ScenarioError("trajectory.variables already gives the shape variables; "
                                    "give the formation there or here, not both", "shape")
            xy = self.local_positions(n, FROM_TRAJECTORY if shape_given else None)
            if xy is None:  # the trajectory's own shape, at t = 0
                if not self.morph and name == base.definition:
                    return base
                moving = [nm for nm, sig in zip(base.names[3:], base.signals[3:], strict=True)
                          if sig.rate or sig.terms or sig.blends]
                if moving:
                    raise ScenarioError(
                        f"the trajectory's shape varies in time ({', '.join(moving)}); it "
                        f"cannot be carried over to the {name!r} definition or morphed — give "
                        "the formation as a shape or positions", "shape")
                xy = robot_references(base, 0.0).positions
                theta = base.theta_c - formation_shape(xy, name)[0]  # re-added below
            else:
                theta = base.theta_c
            steps = self._morph_steps(n)
            try:
                traj = formation_trajectory(base.x_c, base.y_c, theta, xy, steps, name)
            except ClusterSyncError as exc:
                raise ScenarioError(str(exc), "morph") from None
            closest = 0.0 if allow_close else MIN_DISTANCE
            for i, (m, s) in enumerate(zip(self.morph, steps, strict=True)):
                bad = check_trajectory_spacing(traj, np.linspace(s.start, s.start + s.duration,
                                                                 _MORPH_SAMPLES),
                                               min_distance=closest)
                if bad:
                    to = "positions" if m.positions is not None else m.shape
                    close = any(b.startswith("robots ") for b in bad)
                    raise ScenarioError(
                        "; ".join(bad) + f" during the blend to the {to} (renumber the robots "
                        "of one formation so that their paths do not cross, or move them "
                        "further apart" + (", or set [safety] enabled = true: the safety "
                                           "filter keeps the robots apart" if close else "")
                        + ")", f"morph.{i}")
            return traj

    def _morph_steps(self, n: int) -> list[MorphStep]:
        """The morph steps for ``n`` robots, each formation checked, in time order."""
        steps: list[MorphStep] = []
        for i, m in enumerate(self.morph):
            with _at(f"morph.{i}"):
                if steps and m.at < steps[-1].start + steps[-1].duration:
                    end = steps[-1].start + steps[-1].duration
                    raise ScenarioError(f"expected a time ≥ {end:g} s (blends may not "
                                        f"overlap: morph.{i - 1} ends at {end:g} s), got "
                                        f"{m.at:g} s", "at")
                steps.append(MorphStep(m.at, m.duration, m.local_positions(n)))
        return steps


#: Defaults of a ``kind = "graph"`` coupling: a ring with w = 0.3 and σ = 1 (S_G's eigenvalues
#: 1 − 0.6 cos(2πk/n) ∈ [0.4, 1.6], the n = 3 paper matrix's range).
DEFAULT_TOPOLOGY, DEFAULT_WEIGHT, DEFAULT_SIGMA = "ring", 0.3, 1.0

#: Coupling kinds of ``[controller.coupling]``.
COUPLINGS = ("auto", "paper", "graph", "matrix")

_SYNC = _Range(-SYNC_ENTRY_MAX, SYNC_ENTRY_MAX)

_SIGMA = _Range(0.0, SYNC_ENTRY_MAX, lo_open=True)

_WEIGHT = _Range(0.0, SYNC_ENTRY_MAX)


def _edges(value: Any) -> tuple[tuple[int, int], ...]:
    items = _sequence(value, "an array of robot pairs [[i, j], ...] (1-based)")
    out = []
    for i, item in enumerate(items):
        with _at(str(i)):
            row = _sequence(item, "a robot pair [i, j]")
            if len(row) != 2:
                raise ScenarioError(f"expected a robot pair [i, j], got {_describe(item)}")
            out.append(tuple(_integer(v, _Range(1, 50)) for v in row))
    return tuple(out)


def _matrix(value: Any) -> tuple[tuple[float, ...], ...]:
    rows = _sequence(value, "an n × n array of numbers")
    out = []
    for i, row in enumerate(rows):
        with _at(str(i)):
            items = _sequence(row, "a row of numbers")
            out.append(tuple(_number(v, _SYNC) for v in items))
    return tuple(out)


@dataclass(frozen=True)
class CouplingSpec(_Spec):
    """``[controller.coupling]``: how S_G is built for n robots (formations spec §2).

    Parameters
    ----------
    kind : str
        ``"paper"``: robot 1's row (μ, μ̄, …), β on the rest of the diagonal, β̄ off it, from
        ``controller.mu`` … ``beta_bar`` (exactly (32) for 3 robots). ``"auto"`` (default):
        ``paper`` for 2 and 3 robots; for n ≥ 4 the same with μ̄ and β̄ scaled by 2/(n − 1),
        so S_G keeps the 3-robot spectrum (unscaled, the default β̄ = −0.3 makes S_G
        indefinite from n = 5 on, and condition G2 fails). ``"graph"``: S_G = diag(σ) − W
        of a coupling graph. ``"matrix"``: ``matrix`` in full.
    topology : str
        Graph (``kind = "graph"``) when ``edges`` is empty: ``"ring"`` (default),
        ``"complete"``, ``"path"`` or ``"star"``.
    edges : tuple of (int, int)
        Explicit graph edges, 1-based robot pairs.
    weight : float or tuple of float
        Edge weights w_ij in [0, 100], one value or one per edge; default 0.3.
    sigma : float or tuple of float
        Graph diagonal σ_i in (0, 100], one value or one per robot; default 1.
    matrix : tuple of tuple of float, optional
        The full symmetric S_G (``kind = "matrix"``), entries in [−100, 100].

    Raises
    ------
    ScenarioError
        A field out of range, a matrix that is not square or not symmetric (the row or the
        entry named), or an edge that is a self-loop or repeats another; the sizes against
        the robot count are checked by :meth:`sync_matrix`.
    """

    kind: str = _field("auto", partial(_choice, options=COUPLINGS))
    topology: str | None = _field(None, _optional(partial(_choice, options=GRAPH_TOPOLOGIES)))
    edges: tuple[tuple[int, int], ...] = _field((), _edges)
    weight: float | tuple[float, ...] | None = _field(
        None, _optional(partial(_number_or_numbers, rng=_WEIGHT)))
    sigma: float | tuple[float, ...] | None = _field(
        None, _optional(partial(_number_or_numbers, rng=_SIGMA)))
    matrix: tuple[tuple[float, ...], ...] | None = _field(None, _optional(_matrix))

    def _check(self) -> None:
        if self.kind == "matrix" and self.matrix is None:
            raise ScenarioError("kind = 'matrix' needs the matrix", "matrix")
        if self.kind != "matrix" and self.matrix is not None:
            raise ScenarioError(f"a matrix is only used with kind = 'matrix' (kind = "
                                f"{self.kind!r})", "matrix")
        if self.matrix is not None:
            _check_square_symmetric(self.matrix)
        if self.kind != "graph":  # a graph setting would be ignored: say so, do not drop it
            for name in ("topology", "edges", "weight", "sigma"):
                if getattr(self, name) not in (None, ()):
                    raise ScenarioError(f"only used with kind = 'graph', got kind = "
                                        f"{self.kind!r}; set kind = 'graph' or drop {name}",
                                        name)
        for e, (i, j) in enumerate(self.edges):
            if i == j:
                raise ScenarioError(f"a robot cannot be coupled to itself, got [{i}, {j}]",
                                    f"edges.{e}")
            first = next(f for f, (a, b) in enumerate(self.edges) if {a, b} == {i, j})
            if first != e:
                raise ScenarioError(f"edge [{i}, {j}] is edges.{first} again", f"edges.{e}")

    def sync_matrix(self, n: int, mu: float, mu_bar: float, beta_g: float,
                    beta_bar: float) -> np.ndarray | None:
        """S_G for ``n`` robots, or None when the paper pattern of the gains applies as is.

        Parameters
        ----------
        n : int
            Robot count.
        mu, mu_bar, beta_g, beta_bar : float
            The controller's S_G entries (dimensionless).

        Returns
        -------
        ndarray, shape (n, n), or None
            None for ``paper`` (and ``auto`` with n ≤ 3): :class:`~clustersync.Gains`
            builds it from μ, μ̄, β, β̄.

        Raises
        ------
        ScenarioError
            A matrix, σ or weight list of the wrong size, or an edge outside 1..n (named).
        """
        with _at("coupling"):
            if self.kind == "paper" or (self.kind == "auto" and n <= 3):
                return None
            if self.kind == "auto":
                f = 2.0 / (n - 1)
                return paper_sync_matrix(n, mu, f * mu_bar, beta_g, f * beta_bar)
            if self.kind == "matrix":
                S = self.matrix
                if len(S) != n:
                    raise ScenarioError(f"expected a {n} × {n} matrix, one row and column per "
                                        f"robot (robots.count = {n}), got {len(S)} × {len(S)}",
                                        "matrix")
                return np.array(S, dtype=np.float64)
            for e, pair in enumerate(self.edges):
                if max(pair) > n:
                    raise ScenarioError(f"expected robots in 1..{n} (robots.count = {n}), got "
                                        f"{list(pair)}", f"edges.{e}")
            topology = self.topology or DEFAULT_TOPOLOGY
            weight = DEFAULT_WEIGHT if self.weight is None else self.weight
            sigma = DEFAULT_SIGMA if self.sigma is None else self.sigma
            if self.edges:
                edges, n_edges, what = self.edges, len(self.edges), "one per edge in edges"
            else:
                edges, what = topology, f"one per edge of the {n}-robot {topology}"
                n_edges = len(graph_edges(n, topology))
            _check_count(weight, n_edges, "weight", what)
            _check_count(sigma, n, "sigma", f"one per robot, robots.count = {n}")
            with _translated(""):
                return graph_sync_matrix(n, sigma, edges, weight)


def _check_count(value: float | tuple[float, ...], size: int, name: str, what: str) -> None:
    """One value, or ``size`` of them (``what`` says what they are for)."""
    if isinstance(value, tuple) and len(value) not in (1, size):
        raise ScenarioError(f"expected 1 or {size} values ({what}), got {len(value)}", name)


def _check_square_symmetric(S: tuple[tuple[float, ...], ...]) -> None:
    """A square symmetric matrix, or a ScenarioError naming the row or the entry."""
    for i, row in enumerate(S):
        if len(row) != len(S):
            raise ScenarioError(f"expected a square matrix: {len(S)} rows, so {len(S)} entries "
                                f"per row, got {len(row)}", f"matrix.{i}")
    A = np.array(S, dtype=np.float64)
    asym = np.abs(A - A.T)
    if np.any(asym > 1e-12 * max(1.0, float(np.abs(A).max()))):
        i, j = (int(v) for v in np.unravel_index(int(np.argmax(asym)), A.shape))
        raise ScenarioError(f"expected a symmetric matrix, got S_G[{i + 1}, {j + 1}] = "
                            f"{A[i, j]:g} but S_G[{j + 1}, {i + 1}] = {A[j, i]:g} (robots "
                            "1-based)", "matrix")


__all__ = ["COUPLINGS", "FROM_TRAJECTORY", "CouplingSpec", "FormationSpec", "MorphSpec",
           "ShapeSpec"]
