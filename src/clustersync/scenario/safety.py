"""``[safety]`` and ``[[obstacles]]``: the safety filter's settings and the obstacle field of a
scenario (spec ``safety-filter.md``).

``[safety]`` switches the robot-level filter (a control-barrier-function QP on the point
ahead of each axle) and ``[safety.cluster]`` the cluster-level policy (shrink and rotate the
formation to pass obstacles). ``[[obstacles]]`` is an array of tables chosen by ``type``:
``"circle"`` (static, at a constant velocity, or along a piecewise-linear path) and
``"wall"`` (a half-plane). Frozen, validated dataclasses like every section;
:class:`~clustersync.scenario.Scenario` checks them against the start and the control rate
and lowers them to the obstacle table of :mod:`clustersync.obstacles`
(:meth:`~clustersync.scenario.Scenario.obstacle_table`).

Bounds: coordinates within 10 km of the origin, circles of radius up to 20 m moving at up to
3 m/s (a running person), path times within [0, 1e5] s, at most 200 obstacles of at most
1000 waypoints each.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import partial
from typing import Any, ClassVar

import numpy as np

from ..avoidance import ClearancePlan, plan_clearance
from ..errors import ClusterSyncError
from ..obstacles import (
    OB_COLS,
    OB_ID,
    circle_rows,
    clearance,
    obstacle_states,
    path_rows,
    wall_rows,
)
from ..robots import RobotParams
from ..trajectories import ClusterTrajectory
from ._schema import (
    ScenarioError,
    _at,
    _build,
    _choice,
    _describe,
    _field,
    _flag,
    _listing,
    _num,
    _number,
    _numbers,
    _optional,
    _Range,
    _sequence,
    _Spec,
    _table,
)

__all__ = ["MAX_OBSTACLES", "OBSTACLE_SPEED_MAX", "CircleObstacle", "ClusterPolicySpec",
           "Obstacle", "SafetySpec", "WallObstacle"]

#: Most obstacles a scenario may hold (each costs n constraints in every control step's QP).
MAX_OBSTACLES = 200

#: Fastest obstacle (m/s): a running person; a TurtleBot3 could not dodge anything faster.
OBSTACLE_SPEED_MAX = 3.0

#: Most waypoints of one path (the kernel scans a path's rows every control step).
MAX_WAYPOINTS = 1000

_COORD = _Range(-1e4, 1e4)  # m: 10 km, an outdoor field at most

_OBSTACLE_RADIUS = _Range(0.0, 20.0, lo_open=True)

_PATH_TIME = _Range(0.0, 1e5)  # s: the longest scenario

_SPEED = _Range(-OBSTACLE_SPEED_MAX, OBSTACLE_SPEED_MAX)

_MIN_NORMAL = 1e-9  # a wall normal shorter than this has no direction worth trusting


def _point(value: Any) -> tuple[float, float]:
    """[x m, y m] within ±1e4 m."""
    return _numbers(value, _COORD, size=2, what="[x m, y m] (2 numbers)")


def _velocity(value: Any) -> tuple[float, float]:
    """[vx m/s, vy m/s] of speed at most :data:`OBSTACLE_SPEED_MAX`."""
    v = _numbers(value, _SPEED, size=2, what="[vx m/s, vy m/s] (2 numbers)")
    speed = math.hypot(*v)
    if speed > OBSTACLE_SPEED_MAX:
        raise ScenarioError(f"expected a speed |v| <= {OBSTACLE_SPEED_MAX:g} m/s, got "
                            f"{speed:.4g} m/s")
    return v


def _normal(value: Any) -> tuple[float, float]:
    """[nx, ny]: a non-zero direction (stored as given; normalised when lowered)."""
    nrm = _numbers(value, _COORD, size=2, what="[nx, ny] (2 numbers, towards the free side)")
    if not math.hypot(*nrm) >= _MIN_NORMAL:
        raise ScenarioError(f"expected a non-zero direction (length >= {_MIN_NORMAL:g}) "
                            f"pointing into the free side, got {list(nrm)}")
    return nrm


def _path(value: Any) -> tuple[tuple[float, float, float], ...]:
    """Waypoints [[t s, x m, y m], ...]: times increasing in [0, 1e5] s, coordinates within
    ±1e4 m, every segment at most :data:`OBSTACLE_SPEED_MAX` fast."""
    what = "[t s, x m, y m] (3 numbers)"
    items = _sequence(value, f"an array of waypoints {what}")
    if not 1 <= len(items) <= MAX_WAYPOINTS:
        raise ScenarioError(f"expected 1 to {MAX_WAYPOINTS} waypoints {what}, got "
                            f"{len(items)}")
    out: list[tuple[float, float, float]] = []
    for i, item in enumerate(items):
        with _at(str(i)):
            row = _sequence(item, what)
            if len(row) != 3:
                raise ScenarioError(f"expected {what}, got {_describe(item)}")
            with _at("0"):
                t = _number(row[0], _PATH_TIME)
            with _at("1"):
                x = _number(row[1], _COORD)
            with _at("2"):
                y = _number(row[2], _COORD)
        if out:
            t0, x0, y0 = out[-1]
            if not t > t0:
                raise ScenarioError(f"expected a time > {t0:g} s (waypoint {i - 1}'s: times "
                                    f"increase), got {t:g} s", f"{i}.0")
            speed = math.hypot(x - x0, y - y0) / (t - t0)
            if speed > OBSTACLE_SPEED_MAX:
                raise ScenarioError(f"expected a segment speed <= {OBSTACLE_SPEED_MAX:g} m/s, "
                                    f"got {speed:.4g} m/s from waypoint {i - 1} to {i}", str(i))
        out.append((t, x, y))
    return tuple(out)


class _Obstacle(_Spec):
    """Shared rules of the obstacle specs: the TOML ``type`` and the lowering."""

    kind: ClassVar[str]
    _noun: ClassVar[str] = "obstacle"  # wording of "required for a 'wall' obstacle"


@dataclass(frozen=True, kw_only=True)  # keyword-only: the optional centre comes first
class CircleObstacle(_Obstacle):
    """``type = "circle"``: a disc, static, moving at a constant velocity or along a path.

    Parameters
    ----------
    center : (float, float) or None
        Centre at t = 0 (m), |x|, |y| <= 1e4; required unless ``path`` is given (then
        omitted: the path's first waypoint is where the circle stands until its time).
    radius : float
        Radius (m), in (0, 20].
    velocity : (float, float) or None
        Constant velocity (m/s) from t = 0, speed at most 3 m/s; None = static. Not with
        ``path``.
    path : tuple of (float, float, float) or None
        Piecewise-linear path [[t s, x m, y m], ...]: times strictly increasing in
        [0, 1e5] s, coordinates within ±1e4 m, each segment at most 3 m/s; the circle stands
        at the first waypoint before its time and at the last one after it. Not with
        ``center`` or ``velocity``.

    Raises
    ------
    ScenarioError
        A field out of range, neither ``center`` nor ``path``, or ``path`` with ``center``
        or ``velocity``.
    """

    kind = "circle"  # the TOML type (a class attribute, not a field)
    center: tuple[float, float] | None = _field(None, _optional(_point))
    radius: float = _num(rng=_OBSTACLE_RADIUS)
    velocity: tuple[float, float] | None = _field(None, _optional(_velocity))
    path: tuple[tuple[float, float, float], ...] | None = _field(None, _optional(_path))

    def _check(self) -> None:
        if self.path is None and self.center is None:
            raise ScenarioError("required for a 'circle' obstacle (or give a path)", "center")
        if self.path is not None and self.center is not None:
            raise ScenarioError("give center (with an optional velocity) or a path, not both: "
                                "the path's first waypoint is the centre until its time",
                                "path")
        if self.path is not None and self.velocity is not None:
            raise ScenarioError("give velocity or a path, not both", "velocity")

    def rows(self, ident: int) -> np.ndarray:
        """Its rows of the obstacle table.

        Parameters
        ----------
        ident : int
            Obstacle number (0-based), written to ``OB_ID``.

        Returns
        -------
        ndarray, shape (K, OB_COLS)
            One row (:func:`clustersync.obstacles.circle_rows`), or one per path segment
            plus the two still ends (:func:`clustersync.obstacles.path_rows`).
        """
        if self.path is not None:
            return path_rows(ident, self.path, self.radius)
        return circle_rows(ident, self.center, self.radius, self.velocity or (0.0, 0.0))

    def center_at(self, t: float) -> tuple[float, float]:
        """Where the centre is at time ``t``.

        Parameters
        ----------
        t : float
            Time (s).

        Returns
        -------
        (float, float)
            Centre (m), as the obstacle table gives it.
        """
        state = obstacle_states(self.rows(0), float(t))
        live = state[state[:, 0] != 0]
        return float(live[0, 1]), float(live[0, 2])

    def describe(self) -> str:
        """A short description for messages, e.g. ``circle at (1.00, 0.50), radius 0.30 m``.

        Returns
        -------
        str
            Centre at t = 0 and radius, and how it moves.
        """
        x, y = self.center_at(0.0)
        how = (" at t = 0 (start of its path)" if self.path is not None
               else f" at t = 0 (moving at ({self.velocity[0]:g}, {self.velocity[1]:g}) m/s)"
               if self.velocity is not None and any(self.velocity) else "")
        return f"circle at ({x:.2f}, {y:.2f}){how}, radius {self.radius:.2f} m"


@dataclass(frozen=True)
class WallObstacle(_Obstacle):
    """``type = "wall"``: a straight wall, the half-plane behind a line.

    Parameters
    ----------
    point : (float, float)
        A point of the wall's line (m), |x|, |y| <= 1e4.
    normal : (float, float)
        Direction of the free side, non-zero (any length: stored as given, normalised in the
        obstacle table; :attr:`unit_normal`).

    Raises
    ------
    ScenarioError
        A field missing or out of range, or a zero normal.
    """

    kind = "wall"  # the TOML type (a class attribute, not a field)
    point: tuple[float, float] = _field(check=_point)
    normal: tuple[float, float] = _field(check=_normal)

    @property
    def unit_normal(self) -> tuple[float, float]:
        """The normal scaled to length 1 (points into the free side)."""
        length = math.hypot(*self.normal)
        return self.normal[0] / length, self.normal[1] / length

    def rows(self, ident: int) -> np.ndarray:
        """Its row of the obstacle table.

        Parameters
        ----------
        ident : int
            Obstacle number (0-based), written to ``OB_ID``.

        Returns
        -------
        ndarray, shape (1, OB_COLS)
            :func:`clustersync.obstacles.wall_rows`.
        """
        return wall_rows(ident, self.point, self.normal)

    def describe(self) -> str:
        """A short description for messages, e.g. ``wall through (0.00, -1.00), normal
        (0.00, 1.00)``.

        Returns
        -------
        str
        """
        nx, ny = self.unit_normal
        return (f"wall through ({self.point[0]:.2f}, {self.point[1]:.2f}), normal "
                f"({nx:.2f}, {ny:.2f})")


Obstacle = CircleObstacle | WallObstacle

_OBSTACLES: dict[str, type] = {c.kind: c for c in (CircleObstacle, WallObstacle)}


def _obstacle(value: Any) -> Obstacle:
    """One obstacle: a spec instance, or a table with ``type``."""
    if isinstance(value, tuple(_OBSTACLES.values())):
        return value
    if not isinstance(value, Mapping):
        raise ScenarioError(f"expected a table with a 'type' key, got {_describe(value)}")
    if "type" not in value:
        raise ScenarioError(f"required; expected one of {_listing(list(_OBSTACLES))}", "type")
    with _at("type"):
        kind = _choice(value["type"], tuple(_OBSTACLES))
    return _build(_OBSTACLES[kind], value, ignore=("type",))


def _obstacles(value: Any) -> tuple[Obstacle, ...]:
    items = _sequence(value, "an array of obstacle tables ([[obstacles]])")
    if len(items) > MAX_OBSTACLES:
        raise ScenarioError(f"expected at most {MAX_OBSTACLES} obstacles, got {len(items)}")
    out = []
    for i, item in enumerate(items):
        with _at(str(i)):
            out.append(_obstacle(item))
    return tuple(out)


@dataclass(frozen=True)
class ClusterPolicySpec(_Spec):
    """``[safety.cluster]``: the cluster-level policy, which makes room in the formation.

    Parameters
    ----------
    enabled : bool
        Shrink (and, with ``rotate``, turn) the desired formation to pass the obstacles
        ahead, then let it grow back; default false.
    kappa_min : float
        Smallest shape scale κ (the desired shape becomes κ s_d, κ in [kappa_min, 1]), in
        [0.1, 1].
    horizon : float
        How far ahead along the desired trajectory it looks (s), in (0, 60].
    rotate : bool
        It may also rotate θ_c.

    Raises
    ------
    ScenarioError
        A field has the wrong type or range.
    """

    enabled: bool = _flag(False)
    kappa_min: float = _num(0.5, _Range(0.1, 1.0))
    horizon: float = _num(4.0, _Range(0.0, 60.0, lo_open=True))
    rotate: bool = _flag(True)


@dataclass(frozen=True)
class SafetySpec(_Spec):
    """``[safety]``: the robot-level safety filter (a CBF QP between the controller and the
    plant, spec ``safety-filter.md`` §1) and the cluster-level policy.

    Parameters
    ----------
    enabled : bool
        Filter the commands; default false. With it on, a morph may bring desired robots
        closer than 0.3 m (the filter keeps them apart) and the robots' bodies may not
        overlap at the start.
    lookahead : float
        ℓ (m), the distance of the controlled point ahead of the axle, in (0.005, 0.3].
    margin : float
        Extra distance (m) kept on top of the bodies, in [0, 0.5]: robots keep
        D = 2 r + 2 ℓ + margin between their points ahead, and r_o + r + ℓ + margin from a
        circle's centre.
    gamma : float
        Barrier rate γ (1/s): ḣ >= −γ h, in (0, 100], and γ·dt <= 1 at the control rate
        (checked by :class:`~clustersync.scenario.Scenario` when ``enabled``).
    stall_time : float
        A robot whose nominal command is nonzero but whose filtered command stays about zero
        for longer than this (s) is reported as stalled, in (0, 60].
    infeasible : {"stop", "relax"}
        What a step with no safe command does: ``"stop"`` (the spec's rule, the default)
        stops every robot; ``"relax"`` (ours) sends the command of least barrier violation
        within the wheel limits (:mod:`clustersync.safety`), so a robot flees a moving
        obstacle instead of standing in its way. Either way the step counts as infeasible,
        and the bridge stops real robots on it.
    robot_radius : float or None
        Body radius r (m), in (0, 1]; None = the robot model's
        (:attr:`clustersync.robots.RobotParams.robot_radius`: burger 0.105, waffle_pi 0.220).
    cluster : ClusterPolicySpec
        ``[safety.cluster]``; its policy needs ``enabled`` (the filter keeps the shrunk
        formation's robots apart).

    Raises
    ------
    ScenarioError
        A field has the wrong type or range.
    """

    enabled: bool = _flag(False)
    lookahead: float = _num(0.05, _Range(0.005, 0.3, lo_open=True))
    margin: float = _num(0.05, _Range(0.0, 0.5))
    gamma: float = _num(2.0, _Range(0.0, 100.0, lo_open=True))
    stall_time: float = _num(2.0, _Range(0.0, 60.0, lo_open=True))
    infeasible: str = _field("stop", partial(_choice, options=("stop", "relax")))
    robot_radius: float | None = _field(
        None, _optional(partial(_number, rng=_Range(0.0, 1.0, lo_open=True))))
    cluster: ClusterPolicySpec = field(default_factory=ClusterPolicySpec,
                                       metadata=_table(ClusterPolicySpec))

    def _check(self) -> None:
        if self.cluster.enabled and not self.enabled:
            raise ScenarioError("the cluster policy shrinks the formation below the 0.3 m "
                                "spacing a formation keeps without the filter: it needs "
                                "the robot-level filter, [safety] enabled = true",
                                "cluster.enabled")

    def radius_for(self, robot: RobotParams) -> float:
        """The body radius the filter and the start checks use.

        Parameters
        ----------
        robot : RobotParams
            The robot model.

        Returns
        -------
        float
            ``robot_radius`` if given, else ``robot.robot_radius`` (m).
        """
        return robot.robot_radius if self.robot_radius is None else self.robot_radius

    def pair_distance(self, radius: float) -> float:
        """D = 2 r + 2 ℓ + margin: the least distance between two robots' points ahead.

        Parameters
        ----------
        radius : float
            Body radius r (m), e.g. :meth:`radius_for`.

        Returns
        -------
        float
            D (m).
        """
        return 2.0 * radius + 2.0 * self.lookahead + self.margin

    def obstacle_offset(self, radius: float) -> float:
        """r + ℓ + margin: what a robot's point ahead keeps from a circle's rim or a wall.

        Parameters
        ----------
        radius : float
            Body radius r (m), e.g. :meth:`radius_for`.

        Returns
        -------
        float
            Distance (m) added to a circle's radius (or kept from a wall's line).
        """
        return radius + self.lookahead + self.margin

    def check_against(self, rate_hz: float) -> None:
        """Check γ against the control rate: the sampled barrier h_{k+1} >= (1 − γ dt) h_k
        keeps h >= 0 only for γ·dt <= 1.

        Parameters
        ----------
        rate_hz : float
            Control rate (Hz), controller.rate_hz.

        Returns
        -------
        None

        Raises
        ------
        ScenarioError
            ``enabled`` and γ / rate_hz > 1 (field ``gamma``, relative to ``[safety]``).
        """
        if self.enabled and self.gamma / rate_hz > 1.0 + 1e-12:
            raise ScenarioError(f"expected γ·dt <= 1, i.e. gamma <= {rate_hz:g} 1/s at "
                                f"controller.rate_hz = {rate_hz:g} Hz (the sampled barrier "
                                f"keeps h >= 0 only then), got {self.gamma:g} 1/s: lower "
                                "gamma or raise controller.rate_hz", "gamma")


def obstacle_table(obstacles: tuple[Obstacle, ...]) -> np.ndarray:
    """The rows of the obstacle table (:mod:`clustersync.obstacles`) of ``[[obstacles]]``.

    Parameters
    ----------
    obstacles : tuple of CircleObstacle or WallObstacle
        In their order in the scenario.

    Returns
    -------
    ndarray, shape (R, OB_COLS)
        Each obstacle's rows with ``OB_ID`` = its index; R = 0 without obstacles.
    """
    if not obstacles:
        return np.zeros((0, OB_COLS))
    return np.vstack([ob.rows(i) for i, ob in enumerate(obstacles)])


def check_start_obstacles(obstacles: tuple[Obstacle, ...], start: np.ndarray, radius: float,
                          source: str) -> None:
    """Refuse a start whose robot bodies touch an obstacle at t = 0, naming both.

    Parameters
    ----------
    obstacles : tuple of CircleObstacle or WallObstacle
    start : ndarray, shape (n, 3)
        Start poses (m, m, rad).
    radius : float
        Body radius (m).
    source : str
        Where the start comes from, for the message; ``{i}`` is replaced by the robot's
        0-based index.

    Raises
    ------
    ScenarioError
        Field ``obstacles.k`` of the first obstacle that touches a start.
    """
    if not obstacles:
        return
    table = obstacle_table(obstacles)
    gap = clearance(start[:, :2], table, 0.0) - radius  # (n, R); inf where a row is off
    for k, ob in enumerate(obstacles):
        mine = gap[:, table[:, OB_ID] == k].min(axis=1)
        i = int(np.argmin(mine))
        if float(mine[i]) > 0.0:
            continue
        x, y = start[i, :2]
        src = source.format(i=i)
        at = f"robot {i + 1}'s start at ({x:.2f}, {y:.2f})"
        if isinstance(ob, WallObstacle):
            what = (f"has {at} behind it or touching it ({src}; body radius {radius:g} m; "
                    "the normal points into the free side)")
        else:
            what = f"overlaps {at} ({src}; body radius {radius:g} m)"
        raise ScenarioError(f"the {ob.describe()}, {what}: move one of them", f"obstacles.{k}")


def cluster_plan(safety: SafetySpec, obstacles: tuple[Obstacle, ...],
                 trajectory: ClusterTrajectory, radius: float,
                 duration: float) -> ClearancePlan | None:
    """The cluster-level policy's plan of a scenario, or None when it is off or there is
    nothing to avoid (:func:`clustersync.avoidance.plan_clearance`).

    Parameters
    ----------
    safety : SafetySpec
    obstacles : tuple of CircleObstacle or WallObstacle
    trajectory : ClusterTrajectory
        The desired trajectory before the policy.
    radius : float
        Body radius (m).
    duration : float
        Simulated time (s).

    Returns
    -------
    ClearancePlan or None

    Raises
    ------
    ScenarioError
        Field ``safety.cluster`` when the planner refuses the trajectory.
    """
    pol = safety.cluster
    if not (safety.enabled and pol.enabled and obstacles):
        return None
    # never shrink below what the filter holds robots apart at (points ahead D apart)
    try:
        return plan_clearance(
            trajectory, obstacle_table(obstacles),
            clearance=radius + safety.lookahead + safety.margin, kappa_min=pol.kappa_min,
            horizon=pol.horizon, rotate=pol.rotate, duration=duration,
            min_distance=safety.pair_distance(radius))
    except ClusterSyncError as exc:
        raise ScenarioError(f"the cluster policy cannot plan this trajectory: {exc}",
                            "safety.cluster") from None
