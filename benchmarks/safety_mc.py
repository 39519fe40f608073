"""Monte-Carlo of the safety filter (issue 13): random obstacle fields, starts and formations,
each run with the robot-level CBF filter on and the same run with it off.

    python benchmarks/safety_mc.py                    # 10,000 cases, writes docs/results.md
    python benchmarks/safety_mc.py --quick            # 200 cases, prints only
    python benchmarks/safety_mc.py --case 4711        # one case: its TOML and its metrics
    python benchmarks/safety_mc.py --population stress  # the squeezing fields' own block

Two populations (:data:`POPULATIONS`). The main one, ``physical``, is the one the target
(0 collisions, 0 clearance violations with the filter on) is measured on: every moving post
keeps 2 (r + ℓ + margin) = 0.41 m, the passage a robot needs between two barriers, from
every other obstacle and wall over the run (:func:`draw_field`; obstacles that do not are
drawn again and counted). With the spec's stop on an infeasible step no one-step barrier
filter can keep a robot safe from a post that sweeps it against a wall, and no lab drives a
post through a wall. The ``stress`` population keeps exactly those fields (the generator
without the rule, refused unless a moving post squeezes) and runs the filter with the stop,
with ``infeasible = "relax"`` and off (:data:`STRESS_VARIANTS`), in its own block.

A *case* is a random scenario drawn from ``numpy.random.default_rng([seed, index])``, so
``(seed, index)`` alone reproduces it (``--case``; ``--minimize`` also drops the obstacles a
failure does not need). Even indices are 3-robot cases, odd ones 6-robot cases. Each case is
of the main population is simulated in four variants (:data:`VARIANTS`): filter on and off
with the scenario's
synchronized coupling, and filter on and off with the uncoupled baseline (μ̄ = β̄ = 0, or the
diagonal of an explicit S_G: :meth:`clustersync.Gains.uncoupled`).

The output: the table (:data:`COLUMNS`, per n and variant), the filter-on runs broken down
by field (:func:`field_class`: static, moving posts that keep a robot's width from every
other obstacle, moving posts that squeeze), every failed filter-on run replayed with its
record (:func:`anatomy`: when the QP became infeasible, whether SciPy's HiGHS agrees on the
constraint set written out from the spec, :func:`constraints`, and what the robot hit), a
minimal reproduction of the first failure, the shape-IAE cost of the filter and the
synchronized-vs-uncoupled ratios with the filter on and off.

What is drawn (all 90 s at 50 Hz, mode A, TurtleBot3 Burger, ``[safety]`` defaults
ℓ = 0.05 m, margin 0.05 m, γ = 2 1/s):

* **n = 3**: the paper's triangle with p, q ∈ [0.46, 0.65] m, β_c ∈ [π/3, π/2], either on
  the S1 circle (radius 0.8 m about the origin, 60 s a lap) or on a straight line (x_c from
  −3 m at 0.08 m/s, y_c = 0, θ_c random).
* **n = 6**: the shipped ``hex6`` (ring-coupled S_G = I − W, w = 0.3) on S1, as a polygon of
  radius [0.5, 0.7] m or a wedge of spacing [0.5, 0.7] m and half-angle [π/6, π/3].
* **start**: every robot offset from its desired pose by dx, dy ∈ [−0.12, 0.12] m and
  dq ∈ [−0.4, 0.4] rad.
* **field**: 3–12 circular posts of radius [0.05, 0.25] m spread over the band the robots
  sweep (S1: 0.1–1.7 m from the origin; line: x ∈ [−2.2, 4.2] m, |y| ≤ 1 m); each post moves
  with probability 0.3 (half of them at a constant velocity, half along a path of 2–4
  waypoints), at 0.02–0.10 m/s, below the 0.117 m/s a Burger's point ahead can reach in
  every direction; 0, 1 or 2 walls (probability 0.6, 0.3, 0.1) across the band (S1: a
  half-plane 1.0–1.8 m from the origin facing it; line: parallel to the path, 0.75–1.3 m
  off it).

A drawn case is refused and drawn again when the scenario's validation refuses it (a body
touching an obstacle or another body at t = 0, robots closer than 0.3 m: ``ScenarioError``),
when the start is outside the filter's safe set (the CBF keeps h ≥ 0 only from a start with
h ≥ 0: every barrier of the points ahead at t = 0 must be at least ``START_BUFFER``), or when
an obstacle stands on the goal (a desired robot position at t = 90 s within
r + ℓ + margin + ``GOAL_BUFFER`` of an obstacle), since a run that cannot reach its goal
says nothing about the cost of the filter. The refusals are counted and printed.

**Completed**: not diverged and, at t = 90 s, the centroid error below 0.05 m, the
orientation error |e_θc| below 0.05 rad and the shape error below 0.05 (m, rad), measured
on the true poses (``COMPLETE_*``).
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import json
import math
import os
import re
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from machine import machine  # benchmarks/ is on sys.path when this file is run

import clustersync as cs
from clustersync.metrics import CLEARANCE_TOLERANCE
from clustersync.obstacles import (
    OB_CIRCLE,
    OB_ID,
    OB_KIND,
    OB_R,
    OB_T0,
    OB_T1,
    OB_TREF,
    OB_VX,
    OB_VY,
    OB_WALL,
    OB_X,
    OB_Y,
    circle_rows,
    clearance,
    obstacle_states,
    path_rows,
    wall_rows,
)
from clustersync.scenario import (
    CircleObstacle,
    CouplingSpec,
    Scenario,
    ScenarioError,
    WallObstacle,
    dump_scenario,
)
from clustersync.trajectories import robot_references

ROOT = Path(__file__).resolve().parents[1]
BEGIN = "<!-- safety-mc: begin (generated by benchmarks/safety_mc.py; do not edit) -->"
END = "<!-- safety-mc: end -->"
STRESS_BEGIN = BEGIN.replace("safety-mc:", "safety-mc-stress:")
STRESS_END = END.replace("safety-mc:", "safety-mc-stress:")


def markers(population: str = "physical") -> tuple[str, str]:
    """The begin and end markers of a population's block of results.md."""
    return (BEGIN, END) if population == "physical" else (STRESS_BEGIN, STRESS_END)


DURATION = 90.0  # s: 1.5 laps of S1, 7.2 m of the line
LINE_SPEED = 0.08  # m/s, the straight path's centroid
LINE_START = -3.0  # m, its x_c at t = 0
START_BUFFER = 0.02  # m: every barrier of the start at least this far inside the safe set
GOAL_BUFFER = 0.05  # m: the goal this far beyond the filter's distance to every obstacle
MAX_DRAWS = 1000  # attempts per case before giving up (a generator bug, not bad luck)
COMPLETE_CENTROID = 0.05  # m
COMPLETE_ORIENTATION = 0.05  # rad
COMPLETE_SHAPE = 0.05  # m, rad
OBSTACLE_SPEED = (0.02, 0.10)  # m/s
MOVING_FRACTION = 0.3
WALL_COUNTS = (0, 1, 2)
WALL_PROBS = (0.6, 0.3, 0.1)
#: Populations of :func:`draw_case`: ``"physical"`` (the main one, the target's): every
#: moving post keeps a robot's passage from everything; ``"stress"``: the fields where a
#: moving post squeezes (:func:`field_class`), posts passing through posts and walls.
POPULATIONS = ("physical", "stress")
PASSAGE_STEP = 0.1  # s: sampling of the posts' tracks for the passage check
#: m, added to the passage: between samples two posts closing at up to 0.2 m/s come at most
#: 1 cm nearer than at the nearer sample
PASSAGE_BUFFER = 0.01
MAX_REDRAWS = 50  # draws of one obstacle before the whole field is drawn again

#: Variants of every case: (label, filter on, synchronized coupling).
VARIANTS = (("on", True, True), ("off", False, True), ("on, uncoupled", True, False),
            ("off, uncoupled", False, False))
#: Variants of the stress population: (label, filter on, synchronized, ``[safety]
#: infeasible``): the spec's stop, our relaxed command, and the filter off.
STRESS_VARIANTS = (("on, stop", True, True, "stop"), ("on, relax", True, True, "relax"),
                   ("off", False, True, None))

#: Columns of the table, in order.
COLUMNS = ("n", "filter", "coupling", "runs", "min distance (m)", "min clearance (m)",
           "collisions", "runs with collisions", "clearance violations",
           "runs with violations", "infeasible steps", "runs infeasible", "stalls",
           "filter active (median s)", "completed", "near goal (0.2)", "shape IAE (median)")


@dataclass(frozen=True)
class Case:
    """One random scenario of the Monte-Carlo (filter on; the other variants derive from it).

    Attributes
    ----------
    seed, index : int
        The generator's key: ``default_rng([seed, index])``.
    n : int
        Robots (3 or 6).
    family : str
        ``"triangle S1"``, ``"triangle line"``, ``"polygon S1"`` or ``"wedge S1"``.
    scenario : Scenario
        The drawn scenario with ``[safety] enabled = true``.
    refused : int
        Draws refused before this one.
    redrawn : int
        Obstacles drawn again because a moving post came within the passage of another
        obstacle or a wall (``"physical"``; 0 for ``"stress"``).
    population : str
        One of :data:`POPULATIONS`.
    """

    seed: int
    index: int
    n: int
    family: str
    scenario: Scenario
    refused: int
    redrawn: int = 0
    population: str = "physical"


_BASES: dict[tuple[int, float], Scenario] = {}


def base(n: int, duration: float = DURATION) -> Scenario:
    """The n-robot base scenario: ``s1`` (n = 3) or ``hex6`` (n = 6), filter on.

    Parameters
    ----------
    n : int
        3 or 6.
    duration : float
        Simulated time (s).

    Returns
    -------
    Scenario
    """
    key = (n, float(duration))
    if key not in _BASES:
        _BASES[key] = cs.with_overrides(cs.load_scenario("s1" if n == 3 else "hex6"),
                                        {"duration": float(duration), "safety.enabled": True})
    return _BASES[key]


def _direction(rng: np.random.Generator) -> np.ndarray:
    a = rng.uniform(-math.pi, math.pi)
    return np.array([math.cos(a), math.sin(a)])


def _moving(rng: np.random.Generator, c: np.ndarray, radius: float, duration: float
            ) -> tuple[str, dict]:
    """A post at ``c`` (m) that moves: at a constant velocity or along a 2-4 waypoint path."""
    if rng.random() < 0.5:
        v = rng.uniform(*OBSTACLE_SPEED) * _direction(rng)
        return "circle", {"center": (float(c[0]), float(c[1])), "radius": radius,
                          "velocity": (float(v[0]), float(v[1]))}
    t = rng.uniform(0.0, duration / 2)
    path = [(t, float(c[0]), float(c[1]))]
    for _ in range(int(rng.integers(1, 4))):
        dt = rng.uniform(10.0, 40.0)
        c = c + rng.uniform(*OBSTACLE_SPEED) * dt * _direction(rng)
        t += dt
        path.append((t, float(c[0]), float(c[1])))
    return "circle", {"path": tuple(path), "radius": radius}


def _post(rng: np.random.Generator, line: bool, duration: float, moving: bool | None = None
          ) -> tuple[str, dict]:
    """One random post over the band; ``moving`` forces its kind (else drawn)."""
    radius = float(rng.uniform(0.05, 0.25))
    if line:
        c = np.array([rng.uniform(-2.2, 4.2), rng.uniform(-1.0, 1.0)])
    else:  # uniform over the annulus' area
        rho = math.sqrt(rng.uniform(0.1**2, 1.7**2))
        c = rho * _direction(rng)
    if moving if moving is not None else rng.random() < MOVING_FRACTION:
        return _moving(rng, c, radius, duration)
    return "circle", {"center": (float(c[0]), float(c[1])), "radius": radius}


def _wall(rng: np.random.Generator, line: bool) -> tuple[str, dict]:
    """One random wall across the band."""
    if line:
        side = 1.0 if rng.random() < 0.5 else -1.0
        d = float(rng.uniform(0.75, 1.3))
        return "wall", {"point": (0.0, side * d), "normal": (0.0, -side)}
    u = _direction(rng)
    p = rng.uniform(1.0, 1.8) * u
    return "wall", {"point": (float(p[0]), float(p[1])), "normal": (float(-u[0]), float(-u[1]))}


def is_moving(item: tuple[str, dict]) -> bool:
    """A drawn circle with a velocity or a path."""
    kind, f = item
    return kind == "circle" and ("path" in f or "velocity" in f)


def track(item: tuple[str, dict], times: np.ndarray) -> np.ndarray:
    """A drawn circle's centre at ``times`` (s), shape (T, 2) (m): constant, at its velocity,
    or along its path (standing before the first waypoint and after the last)."""
    f = item[1]
    if "path" in f:
        w = np.array(f["path"])
        return np.column_stack([np.interp(times, w[:, 0], w[:, 1]),
                                np.interp(times, w[:, 0], w[:, 2])])
    c = np.array(f["center"])
    return c + np.outer(times, f.get("velocity", (0.0, 0.0)))


def passage_gap(a: tuple[str, dict], b: tuple[str, dict], times: np.ndarray,
                ta: np.ndarray | None = None, tb: np.ndarray | None = None) -> float:
    """Smallest gap (m) between drawn obstacles a and b over ``times``: rim to rim for two
    circles, rim to line for a wall (negative behind it); inf for two walls. ``ta``, ``tb``:
    their :func:`track` if known."""
    if a[0] == "wall":
        a, b, ta, tb = b, a, tb, ta
    if a[0] == "wall":
        return math.inf
    pa = track(a, times) if ta is None else ta
    if b[0] == "wall":
        return float(((pa - b[1]["point"]) @ np.array(b[1]["normal"])).min() - a[1]["radius"])
    pb = track(b, times) if tb is None else tb
    return float((np.linalg.norm(pa - pb, axis=1) - a[1]["radius"] - b[1]["radius"]).min())


def keeps_passage(item: tuple[str, dict], field: list[tuple[str, dict]], times: np.ndarray,
                  passage: float, tracks: list | None = None) -> bool:
    """Whether ``item`` and every obstacle of ``field`` keep ``passage`` (m, plus
    :data:`PASSAGE_BUFFER`) apart over ``times`` wherever one of the two moves (``tracks``:
    the field's :func:`track`, None for walls, if known)."""
    need = passage + PASSAGE_BUFFER
    mine = track(item, times) if item[0] == "circle" else None
    for k, o in enumerate(field):
        if (is_moving(item) or is_moving(o)) and passage_gap(
                item, o, times, mine, None if tracks is None else tracks[k]) < need:
            return False
    return True


def draw_field(rng: np.random.Generator, line: bool, duration: float = DURATION,
               passage: float | None = None) -> tuple[list[tuple[str, dict]] | None, int]:
    """A random obstacle field over the band the robots sweep.

    Parameters
    ----------
    rng : numpy.random.Generator
    line : bool
        For the straight path (else for the S1 circle).
    duration : float
        The run's length (s): paths start in its first half.
    passage : float, optional
        The physical population's rule (m): every moving post keeps this much, plus
        :data:`PASSAGE_BUFFER`, from every other obstacle (static ones, moving ones at the
        same instant, sampled every :data:`PASSAGE_STEP`) and from every wall over
        [0, duration]; an obstacle that does not is drawn again (of the same kind). None:
        no rule (posts may pass through posts and walls).

    Returns
    -------
    field : list of (str, dict), or None
        ``("circle", CircleObstacle fields)`` or ``("wall", WallObstacle fields)``
        (:func:`field_obstacles` builds the specs, :func:`field_table` the table rows);
        None when one obstacle found no place in :data:`MAX_REDRAWS` draws.
    redrawn : int
        Obstacles drawn again.
    """
    out: list[tuple[str, dict]] = []
    tracks: list = []
    redrawn = 0
    times = np.arange(0.0, duration + 1e-9, PASSAGE_STEP)
    def place(draw) -> bool:
        nonlocal redrawn
        item = draw(None)
        tries = 0
        while passage is not None and not keeps_passage(item, out, times, passage, tracks):
            redrawn += 1
            tries += 1
            if tries >= MAX_REDRAWS:
                return False
            item = draw(is_moving(item))
        out.append(item)
        if passage is not None:
            tracks.append(track(item, times) if item[0] == "circle" else None)
        return True

    # the order of the generator's calls is the unconstrained field's (stress population)
    for _ in range(int(rng.integers(3, 13))):
        if not place(lambda m: _post(rng, line, duration, m)):
            return None, redrawn
    for _ in range(int(rng.choice(WALL_COUNTS, p=WALL_PROBS))):
        if not place(lambda m: _wall(rng, line)):
            return None, redrawn
    return out, redrawn


def field_table(field: list[tuple[str, dict]]) -> np.ndarray:
    """The obstacle-table rows of a drawn field (as :meth:`Scenario.obstacle_table`).

    Parameters
    ----------
    field : list of (str, dict)
        :func:`draw_field`'s output.

    Returns
    -------
    ndarray, shape (R, OB_COLS)
    """
    rows = []
    for i, (kind, f) in enumerate(field):
        if kind == "wall":
            rows.append(wall_rows(i, f["point"], f["normal"]))
        elif "path" in f:
            rows.append(path_rows(i, f["path"], f["radius"]))
        else:
            rows.append(circle_rows(i, f["center"], f["radius"], f.get("velocity", (0.0, 0.0))))
    return np.vstack(rows)


def field_obstacles(field: list[tuple[str, dict]]) -> tuple:
    """The validated obstacle specs of a drawn field.

    Parameters
    ----------
    field : list of (str, dict)
        :func:`draw_field`'s output.

    Returns
    -------
    tuple of CircleObstacle and WallObstacle
    """
    return tuple(WallObstacle(**f) if kind == "wall" else CircleObstacle(**f)
                 for kind, f in field)


def _formation(rng: np.random.Generator, n: int) -> tuple[str, dict]:
    """A random formation and path: the family label and the overrides of the base."""
    if n == 3:
        shape = {"trajectory.variables.p.offset": rng.uniform(0.46, 0.65),
                 "trajectory.variables.q.offset": rng.uniform(0.46, 0.65),
                 "trajectory.variables.beta_c.offset": rng.uniform(math.pi / 3, math.pi / 2)}
        if rng.random() < 0.5:
            return "triangle S1", shape
        return "triangle line", {
            **shape, "trajectory.preset": "none",
            "trajectory.variables.x_c": {"offset": LINE_START, "rate": LINE_SPEED},
            "trajectory.variables.y_c": {"offset": 0.0},
            "trajectory.variables.theta_c": {"offset": rng.uniform(-math.pi, math.pi)}}
    if rng.random() < 0.5:
        return "polygon S1", {"formation.shape": "polygon",
                              "formation.radius": rng.uniform(0.5, 0.7)}
    return "wedge S1", {"formation.shape": "wedge", "formation.spacing": rng.uniform(0.5, 0.7),
                        "formation.half_angle": rng.uniform(math.pi / 6, math.pi / 3)}


def _points_ahead(s: Scenario) -> np.ndarray:
    """The robots' points ahead z_i = p_i + ℓ (cos q_i, sin q_i) at t = 0 (m), (n, 2)."""
    poses = s.initial_poses()
    return poses[:, :2] + s.safety.lookahead * np.column_stack([np.cos(poses[:, 2]),
                                                                np.sin(poses[:, 2])])


def _pair_margin(s: Scenario) -> float:
    """Smallest ‖z_i − z_j‖ − D at t = 0 (m)."""
    z = _points_ahead(s)
    d = np.linalg.norm(z[:, None, :] - z[None, :, :], axis=-1)
    return float(d[np.triu_indices(len(z), 1)].min()) - s.safety.pair_distance(s.robot_radius)


def _field_margins(s: Scenario, z: np.ndarray, goal: np.ndarray, table: np.ndarray
                   ) -> tuple[float, float]:
    """Start and goal margins of an obstacle table (see :func:`start_margin`)."""
    off = s.safety.obstacle_offset(s.robot_radius)
    return (float(clearance(z, table, 0.0).min()) - off,
            float(clearance(goal, table, s.duration).min()) - off)


def start_margin(s: Scenario) -> float:
    """How far inside the filter's safe set the start is (m): the smallest barrier, in
    distance, of the robots' points ahead at t = 0 (pairs: ‖z_i − z_j‖ − D; obstacles:
    clearance of z_i − (r + ℓ + margin)). Negative outside the safe set.

    Parameters
    ----------
    s : Scenario

    Returns
    -------
    float
        m; inf for no constraint.
    """
    gap = _pair_margin(s) if s.robots.count > 1 else math.inf
    if s.obstacles:
        gap = min(gap, float(clearance(_points_ahead(s), s.obstacle_table(), 0.0).min())
                  - s.safety.obstacle_offset(s.robot_radius))
    return gap


def goal_margin(s: Scenario) -> float:
    """Clearance (m) of the desired robot positions at the end to the obstacles, less the
    filter's distance r + ℓ + margin. inf without obstacles.

    Parameters
    ----------
    s : Scenario

    Returns
    -------
    float
    """
    if not s.obstacles:
        return math.inf
    goal = robot_references(s.trajectory_object(), s.duration).positions
    return (float(clearance(goal, s.obstacle_table(), s.duration).min())
            - s.safety.obstacle_offset(s.robot_radius))


def draw_case(seed: int, index: int, duration: float = DURATION,
              population: str = "physical") -> Case:
    """The Monte-Carlo's case ``index`` of generator ``seed``.

    A formation and start are drawn (again while the scenario's validation refuses them or
    the robots' points ahead start closer than D + ``START_BUFFER``), then fields for them
    until one passes: the scenario's validation (no body touching an obstacle at t = 0),
    the start inside the filter's safe set by ``START_BUFFER`` and the goal clear by
    ``GOAL_BUFFER`` (module notes). ``"physical"``: every moving post keeps the passage
    2 (r + ℓ + margin) from every other obstacle and wall over the run (:func:`draw_field`;
    the obstacles drawn again are counted). ``"stress"``: fields drawn without that rule,
    and refused unless a moving post squeezes (:func:`field_class`).

    Parameters
    ----------
    seed : int
        Generator seed, >= 0.
    index : int
        Case number, >= 0: even = 3 robots, odd = 6 robots.
    duration : float
        Simulated time (s); the Monte-Carlo's is :data:`DURATION`.
    population : str
        One of :data:`POPULATIONS`.

    Returns
    -------
    Case

    Raises
    ------
    RuntimeError
        No draw passed in :data:`MAX_DRAWS` attempts (a generator bug, not bad luck).
    ValueError
        An unknown population.
    """
    if population not in POPULATIONS:
        raise ValueError(f"population: expected one of {POPULATIONS}, got {population!r}")
    rng = np.random.default_rng([int(seed), int(index)])
    n = 3 if index % 2 == 0 else 6
    b = base(n, duration)
    refused = redrawn = 0
    while refused < MAX_DRAWS:
        family, over = _formation(rng, n)
        offset = np.column_stack([rng.uniform(-0.12, 0.12, (n, 2)),
                                  rng.uniform(-0.4, 0.4, n)])
        try:
            s0 = cs.with_overrides(b, {**over, "name": f"safety-mc-{seed}-{index}"
                                       + ("-stress" if population == "stress" else ""),
                                       "robots.initial_offset": offset.tolist()})
        except ScenarioError:
            refused += 1
            continue
        if _pair_margin(s0) < START_BUFFER:
            refused += 1
            continue
        z = _points_ahead(s0)
        goal = robot_references(s0.trajectory_object(), s0.duration).positions
        passage = 2.0 * s0.safety.obstacle_offset(s0.robot_radius)
        while refused < MAX_DRAWS:
            field, k = draw_field(rng, family.endswith("line"), duration,
                                  passage if population == "physical" else None)
            redrawn += k
            if field is None:
                refused += 1
                continue
            start, end = _field_margins(s0, z, goal, field_table(field))
            if start < START_BUFFER or end < GOAL_BUFFER:
                refused += 1
                continue
            try:
                s = dc.replace(s0, obstacles=field_obstacles(field))
            except ScenarioError:  # cannot happen after the start check: kept as the rule
                refused += 1
                continue
            if population == "stress" and field_class(s) != FIELD_CLASSES[2]:
                refused += 1
                continue
            return Case(int(seed), int(index), n, family, s, refused, redrawn, population)
    raise RuntimeError(f"case {index} of seed {seed}: no draw passed in {MAX_DRAWS} attempts")


def generate(runs: int, seed: int = 0, duration: float = DURATION,
             population: str = "physical") -> list[Case]:
    """Cases 0 … runs − 1 of generator ``seed``.

    Parameters
    ----------
    runs : int
        Number of cases (half 3-robot, half 6-robot).
    seed : int
        Generator seed.
    duration : float
        Simulated time (s).
    population : str
        One of :data:`POPULATIONS` (:func:`draw_case`).

    Returns
    -------
    list of Case
    """
    return [draw_case(seed, i, duration, population) for i in range(runs)]


def moving_posts(c: Case, step: float = 0.5) -> list[float]:
    """For each moving post of a case, the share of the run (sampled every ``step`` s) its
    centre spends over the band the robots sweep (S1: within 1.7 m of the origin; line:
    x ∈ [−2.2, 4.2] m, |y| ≤ 1 m), where the posts are drawn.

    Parameters
    ----------
    c : Case
    step : float
        Sampling (s).

    Returns
    -------
    list of float
        One share in [0, 1] per moving post.
    """
    times = np.arange(0.0, c.scenario.duration + 1e-9, step)
    out = []
    for o in c.scenario.obstacles:
        if not isinstance(o, CircleObstacle) or (o.path is None and o.velocity is None):
            continue
        f = {"path": o.path} if o.path is not None else {"center": o.center,
                                                          "velocity": o.velocity}
        x = track(("circle", f), times)
        if c.family.endswith("line"):
            inside = (x[:, 0] >= -2.2) & (x[:, 0] <= 4.2) & (np.abs(x[:, 1]) <= 1.0)
        else:
            inside = np.hypot(x[:, 0], x[:, 1]) <= 1.7
        out.append(float(inside.mean()))
    return out


def squeeze_gap(s: Scenario, step: float = 0.2) -> float:
    """Smallest gap (m) a moving obstacle leaves to any other obstacle during the run:
    rim to rim for two circles, rim to line for a wall; negative when it passes through
    one (no real obstacle does). A gap below 2 (r + ℓ + margin) is narrower than the disc a
    robot's point ahead needs: a robot caught in it cannot keep every barrier.

    Parameters
    ----------
    s : Scenario
    step : float
        Sampling interval (s); obstacles move at most 0.1 m/s here, 2 cm per 0.2 s.

    Returns
    -------
    float
        inf when no obstacle moves.
    """
    tab = s.obstacle_table()
    if not len(tab):
        return math.inf
    t = np.arange(0.0, s.duration + 1e-9, step)[:, None]
    kind = tab[:, OB_KIND].astype(int)
    live = (tab[:, OB_T0] - 1e-9 <= t) & (t < tab[:, OB_T1] - 1e-9)
    circle = kind == OB_CIRCLE
    moving = live & circle & ((tab[:, OB_VX] != 0) | (tab[:, OB_VY] != 0))
    if not moving.any():
        return math.inf
    x = np.where(circle, tab[:, OB_X] + tab[:, OB_VX] * (t - tab[:, OB_TREF]), tab[:, OB_X])
    y = np.where(circle, tab[:, OB_Y] + tab[:, OB_VY] * (t - tab[:, OB_TREF]), tab[:, OB_Y])
    r = tab[:, OB_R]
    dx, dy = x[:, :, None] - x[:, None, :], y[:, :, None] - y[:, None, :]  # (T, a, b)
    gap = np.where((kind == OB_WALL)[None, None, :],
                   dx * tab[:, OB_VX] + dy * tab[:, OB_VY] - r[:, None],  # b a wall
                   np.hypot(dx, dy) - r[:, None] - r[None, :])
    ids = tab[:, OB_ID]
    pair = moving[:, :, None] & live[:, None, :] & (ids[:, None] != ids[None, :])[None]
    return float(np.where(pair, gap, np.inf).min())


def uncoupled(s: Scenario) -> Scenario:
    """The scenario with the uncoupled baseline: μ̄ = β̄ = 0, and an explicit S_G (a graph or
    matrix coupling) replaced by its diagonal (:meth:`clustersync.Gains.uncoupled`).

    Parameters
    ----------
    s : Scenario

    Returns
    -------
    Scenario
    """
    c = dc.replace(s.controller, mu_bar=0.0, beta_bar=0.0)
    S = s.gains().uncoupled().S_G
    if S is not None:
        diag = tuple(tuple(float(v) for v in row) for row in np.asarray(S))
        c = dc.replace(c, coupling=CouplingSpec(kind="matrix", matrix=diag))
    return dc.replace(s, controller=c)


def variant(s: Scenario, on: bool, synchronized: bool, infeasible: str | None = None
            ) -> Scenario:
    """The case's scenario with the filter ``on`` or off, synchronized or uncoupled.

    Parameters
    ----------
    s : Scenario
        The case's scenario (filter on, synchronized).
    on, synchronized : bool
    infeasible : {"stop", "relax"}, optional
        ``[safety] infeasible``; default the case's (the spec's stop).

    Returns
    -------
    Scenario
    """
    out = s if synchronized else uncoupled(s)
    if infeasible is not None:
        out = dc.replace(out, safety=dc.replace(out.safety, infeasible=infeasible))
    return out if on else dc.replace(out, safety=dc.replace(out.safety, enabled=False))


def _spec(v: tuple) -> tuple:
    """A variant tuple with its ``infeasible`` (None when not given)."""
    return (*v, None) if len(v) == 3 else tuple(v)


def simulate(cases: list[Case], variants: tuple = VARIANTS, chunk: int = 500,
             progress: bool = False) -> dict:
    """Simulate the variants of every case (metrics only).

    Parameters
    ----------
    cases : list of Case
        All of one duration.
    variants : tuple of (str, bool, bool) or (str, bool, bool, str or None)
        (label, filter on, synchronized[, infeasible]); default :data:`VARIANTS`.
    chunk : int
        Runs per simulated batch (batches share the robot count; from 64 runs on they run
        on every core).
    progress : bool
        Print one line per batch to stderr.

    Returns
    -------
    dict
        ``{label: [Metrics, ...]}``, in the order of ``cases``.
    """
    out: dict[str, list] = {v[0]: [None] * len(cases) for v in variants}
    t0 = time.perf_counter()
    for n in (3, 6):
        idx = [i for i, c in enumerate(cases) if c.n == n]
        for k in range(0, len(idx), chunk):
            part = idx[k:k + chunk]
            for label, on, sync, mode in map(_spec, variants):
                res = cs.simulate([variant(cases[i].scenario, on, sync, mode) for i in part],
                                  record=False, progress=False)
                for i, m in zip(part, res.metrics, strict=True):
                    out[label][i] = m
            if progress:
                print(f"  n = {n}: {k + len(part):,}/{len(idx):,} cases "
                      f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    return out


def completed(m, tol: float = 1.0) -> bool:
    """The run ended in formation at its goal: not diverged, and at the end the centroid,
    orientation and shape errors below ``COMPLETE_*`` × ``tol``.

    Parameters
    ----------
    m : Metrics
    tol : float
        Scale of the thresholds (the table's "near goal" column uses 4, i.e. 0.2).

    Returns
    -------
    bool
    """
    return (not m.diverged and m.centroid_final < tol * COMPLETE_CENTROID
            and m.orientation_final < tol * COMPLETE_ORIENTATION
            and m.shape_final < tol * COMPLETE_SHAPE)


def failed(m) -> bool:
    """A collision or a clearance violation."""
    return m.collisions > 0 or m.clearance_violations > 0


def _row(n: int, label: str, ms: list) -> dict:
    return {
        "n": n, "filter": label.split(",")[0] + (" (relax)" if "relax" in label else
                                                  " (stop)" if "stop" in label else ""),
        "coupling": "uncoupled" if "uncoupled" in label else "synchronized",
        "runs": len(ms),
        "min distance (m)": min(m.min_pair_distance for m in ms),
        "min clearance (m)": min(m.min_clearance for m in ms),
        "collisions": int(sum(m.collisions for m in ms)),
        "runs with collisions": sum(m.collisions > 0 for m in ms),
        "clearance violations": int(sum(m.clearance_violations for m in ms)),
        "runs with violations": sum(m.clearance_violations > 0 for m in ms),
        "infeasible steps": int(sum(m.infeasible_steps for m in ms)),
        "runs infeasible": sum(m.infeasible_steps > 0 for m in ms),
        "stalls": int(sum(m.stalls for m in ms)),
        "filter active (median s)": statistics.median(m.filter_active_time for m in ms),
        "completed": sum(completed(m) for m in ms) / len(ms),
        "near goal (0.2)": sum(completed(m, 4.0) for m in ms) / len(ms),
        "shape IAE (median)": statistics.median(m.shape_iae for m in ms),
    }


def _ratio(a: list, b: list) -> dict:
    """Shape-IAE ratios a/b over the cases both complete."""
    r = np.array([x.shape_iae / y.shape_iae for x, y in zip(a, b, strict=True)
                  if completed(x) and completed(y) and y.shape_iae > 0])
    if not r.size:
        return {"cases": 0, "median": math.nan, "p10": math.nan, "p90": math.nan,
                "below 1": math.nan}
    q = np.quantile(r, [0.1, 0.5, 0.9])
    return {"cases": int(r.size), "median": float(q[1]), "p10": float(q[0]),
            "p90": float(q[2]), "below 1": float(np.mean(r < 1.0))}


#: Field classes of :func:`field_class`, in table order.
FIELD_CLASSES = ("static", "moving, clear", "moving, squeezing")


def field_class(s: Scenario, gap: float | None = None) -> str:
    """``"static"`` (nothing moves), ``"moving, clear"`` (every moving obstacle keeps
    2 (r + ℓ + margin) from every other obstacle: :func:`squeeze_gap`) or
    ``"moving, squeezing"``.

    Parameters
    ----------
    s : Scenario
    gap : float, optional
        ``squeeze_gap(s)`` if already known.

    Returns
    -------
    str
    """
    gap = squeeze_gap(s) if gap is None else gap
    if math.isinf(gap):
        return FIELD_CLASSES[0]
    return FIELD_CLASSES[1 if gap >= 2.0 * s.safety.obstacle_offset(s.robot_radius) else 2]


def summarize(cases: list[Case], results: dict, explain: bool = True,
              variants: tuple = VARIANTS) -> dict:
    """The table, the field-class breakdown and the cost ratios.

    Parameters
    ----------
    cases : list of Case
    results : dict
        :func:`simulate`'s output (any of :data:`VARIANTS`).
    explain : bool
        Simulate every failed filter-on run that stopped on infeasible steps (the spec's
        rule) again with its record for its :func:`anatomy` (stored in its ``failures``
        entry under ``"anatomy"``).
    variants : tuple
        The variants ``results`` holds (:data:`VARIANTS` or :data:`STRESS_VARIANTS`).

    Returns
    -------
    dict
        ``rows``: one dict per n and variant, keys :data:`COLUMNS`. ``classes``: per n and
        field class (:func:`field_class`) the cases, how many of them pass through another
        obstacle (squeeze gap < 0) and, for each filter-on variant, the runs that were
        infeasible, collided or violated the margin, and the failed runs without an
        infeasible step. ``safety_cost``, ``coupling_on``, ``coupling_off``: per n,
        shape-IAE ratios (on/off; synchronized/uncoupled with the filter on and off):
        median, 10th and 90th percentiles and the share below 1, over the cases that
        complete in both. ``failures``: the filter-on runs with a collision or a clearance
        violation (seed, index, n, family, variant, counts, squeeze gap, field class, and
        with ``explain`` its anatomy).
        ``refused``: draws refused. ``families``: cases per family. ``obstacles``:
        obstacles per case.
    """
    modes = {v[0]: _spec(v)[1:] for v in variants}
    labels = [v[0] for v in variants if v[0] in results]
    on_labels = [lb for lb in labels if lb.startswith("on")]
    gaps = [squeeze_gap(c.scenario) for c in cases]
    kinds = [field_class(c.scenario, g) for c, g in zip(cases, gaps, strict=True)]
    rows, classes, cost, c_on, c_off = [], [], {}, {}, {}
    for n in (3, 6):
        idx = [i for i, c in enumerate(cases) if c.n == n]
        if not idx:
            continue
        pick = {lb: [results[lb][i] for i in idx] for lb in labels}
        rows += [_row(n, lb, pick[lb]) for lb in labels]
        for k in FIELD_CLASSES:
            sub = [i for i in idx if kinds[i] == k]
            row = {"n": n, "field": k, "cases": len(sub),
                   "pass through": sum(gaps[i] < 0 for i in sub)}
            for lb in on_labels:
                ms = [results[lb][i] for i in sub]
                row[lb] = {"infeasible": sum(m.infeasible_steps > 0 for m in ms),
                           "collided": sum(m.collisions > 0 for m in ms),
                           "violated": sum(m.clearance_violations > 0 for m in ms),
                           "failed, feasible": sum(failed(m) and m.infeasible_steps == 0
                                                   for m in ms)}
            classes.append(row)
        if "on" in pick and "off" in pick:
            cost[n] = _ratio(pick["on"], pick["off"])
        if "on" in pick and "on, uncoupled" in pick:
            c_on[n] = _ratio(pick["on"], pick["on, uncoupled"])
        if "off" in pick and "off, uncoupled" in pick:
            c_off[n] = _ratio(pick["off"], pick["off, uncoupled"])
    failures = []
    for lb in on_labels:
        for i, (c, m) in enumerate(zip(cases, results[lb], strict=True)):
            if failed(m):
                _, sync, mode = modes[lb]
                failures.append({"seed": c.seed, "index": c.index, "n": c.n,
                                 "family": c.family, "variant": lb,
                                 "collisions": int(m.collisions),
                                 "violations": int(m.clearance_violations),
                                 "infeasible": int(m.infeasible_steps),
                                 "min_clearance": m.min_clearance,
                                 "min_pair_distance": m.min_pair_distance,
                                 "squeeze_gap": gaps[i], "field": kinds[i],
                                 "synchronized": sync, "mode": mode or "stop"})
                if explain and mode != "relax":
                    failures[-1]["anatomy"] = anatomy(c.scenario, sync)
    shares = [moving_posts(c) for c in cases]
    families: dict[str, int] = {}
    for c in cases:
        families[c.family] = families.get(c.family, 0) + 1
    return {"rows": rows, "classes": classes, "safety_cost": cost, "coupling_on": c_on,
            "coupling_off": c_off, "failures": failures,
            "refused": sum(c.refused for c in cases),
            "redrawn": sum(c.redrawn for c in cases), "families": families,
            "moving": [len(x) for x in shares],
            "inside": [v for x in shares for v in x],
            "obstacles": [len(c.scenario.obstacles) for c in cases]}


def _fmt(key: str, v) -> str:
    if key in ("completed", "near goal (0.2)"):
        return f"{100 * v:.1f} %"
    if isinstance(v, float):
        return f"{v:.4f}" if key.startswith("min") else f"{v:.3g}"
    return f"{v:,}" if isinstance(v, int) else str(v)


def table_lines(rows: list[dict], markdown: bool = True) -> list[str]:
    """The table as Markdown (or padded text) lines.

    Parameters
    ----------
    rows : list of dict
        ``summarize(...)["rows"]``.
    markdown : bool

    Returns
    -------
    list of str
    """
    cells = [[_fmt(k, r[k]) for k in COLUMNS] for r in rows]
    if markdown:
        return ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS),
                *("| " + " | ".join(c) + " |" for c in cells)]
    w = [max(len(h), *(len(c[i]) for c in cells)) for i, h in enumerate(COLUMNS)]
    return [" | ".join(h.ljust(x) for h, x in zip(COLUMNS, w, strict=True)),
            "-+-".join("-" * x for x in w),
            *(" | ".join(s.ljust(x) for s, x in zip(c, w, strict=True)) for c in cells)]


def class_lines(classes: list[dict]) -> list[str]:
    """The field-class breakdown as Markdown lines (filter on, both couplings summed)."""
    out = ["| n | field | cases | of which pass through an obstacle | runs infeasible | "
           "runs with collisions | runs with violations | failed without an infeasible "
           "step |", "|---|---|---|---|---|---|---|---|"]
    for r in classes:
        runs = [v for k, v in r.items() if k.startswith("on")]
        tot = {k: sum(v[k] for v in runs) for k in ("infeasible", "collided", "violated",
                                                    "failed, feasible")}
        out.append(f"| {r['n']} | {r['field']} | {r['cases']:,} | {r['pass through']:,} | "
                   f"{tot['infeasible']:,} | {tot['collided']:,} | {tot['violated']:,} | "
                   f"{tot['failed, feasible']:,} |")
    return out


def _ratio_text(r: dict) -> str:
    if not r["cases"]:
        return "no case completed in both"
    return (f"median {r['median']:.3g} (10–90 %: {r['p10']:.3g}–{r['p90']:.3g}; below 1 in "
            f"{100 * r['below 1']:.0f} % of {r['cases']:,} cases)")


def why(fails: list[dict], classes: list[dict], mode: str = "stop") -> str:
    """The paragraph that says why the filter-on runs failed, from their anatomies.

    Parameters
    ----------
    fails : list of dict
        ``summarize(...)["failures"]``.
    classes : list of dict
        ``summarize(...)["classes"]``.
    mode : {"stop", "relax"}
        The ``[safety] infeasible`` of those runs.

    Returns
    -------
    str
    """
    N = len(fails)
    an = [f["anatomy"] for f in fails if "anatomy" in f]
    through = sum(f["squeeze_gap"] < 0 for f in fails)
    squeezed = sum(f["field"] == FIELD_CLASSES[2] for f in fails)
    text = (f"**Why.** {squeezed} of the {N:,} failed runs are in squeezing fields "
            f"({through:,} where a moving post passes through another obstacle or a wall); "
            f"{sum(f['infeasible'] > 0 for f in fails):,} had infeasible QP steps.")
    if mode == "relax":
        return text + (
            " With `[safety] infeasible = \"relax\"` an infeasible step sends the command of "
            "least barrier violation within the wheel limits instead of stopping: the robots "
            "give way to a moving post as far as they can, so where a post squeezes a robot "
            "against another obstacle the gap may dip below the margin (the violations "
            "above) rather than the post running over a standing robot.")
    if not an:
        return text
    ov = [a for a in an if math.isfinite(a["t_overlap"])]
    first = [a for a in ov if math.isfinite(a["t_infeasible"])
             and a["t_infeasible"] <= a["t_overlap"]]
    ref = [a for a in an if "reference_feasible" in a]
    lead = [a["t_overlap"] - a["t_infeasible"] for a in first]
    text += (
        f" Replayed with their records: in {len(first):,} of the {len(ov):,} runs whose "
        "bodies overlapped, the first infeasible step came before the overlap (by "
        + (f"{min(lead):.2f}–{max(lead):.2f} s" if lead else "–") + "), and the robot that "
        f"overlapped was standing still when it did in {sum(a['stopped'] for a in ov):,}; "
        f"it met an obstacle in {sum(a['with'].startswith('obstacle') for a in ov):,} and "
        f"another robot in {sum(a['with'].startswith('robot') for a in ov):,}. At the first "
        "infeasible step the constraint set, written out from the spec with the sampled-data "
        "bound and given to SciPy's "
        f"HiGHS, has no solution in {sum(not a['reference_feasible'] for a in ref):,} of "
        f"{len(ref):,} runs (the step before: a solution in "
        f"{sum(a['reference_feasible_before'] for a in ref):,}), so the filter's solver is "
        "right: the QP really is infeasible. Without the wheel and speed limits it would be "
        f"feasible in {sum(a['feasible_without']['limits'] for a in ref):,} of them, without "
        f"the robot-pair rows in {sum(a['feasible_without']['pairs'] for a in ref):,}. The "
        "sequence: a moving post closes on a robot that has a second obstacle, a wall or "
        "another robot near it; the robot's barrier against the post asks its point ahead "
        "to back away at the post's speed, the other barrier forbids that direction, and "
        "what is left is either beyond the wheel and speed limits (the runs that are "
        "feasible without them) or nothing at all; the QP is infeasible, the fallback stops "
        "every robot, and the post runs into the standing robot.")
    quiet = [f for f in fails if f["infeasible"] == 0 and "depth" in f.get("anatomy", {})]
    if quiet:  # the sampled-data loss is bounded in the filter: these would be something else
        depth = [1e3 * f["anatomy"]["depth"] for f in quiet]
        corner = [f for f in quiet if f["anatomy"]["corner"]]
        rest = [f for f in quiet if not f["anatomy"]["corner"]]
        text += (
            f"\n\n{len(quiet)} failed run{'s' if len(quiet) > 1 else ''} had no infeasible step "
            f"({sum(f['collisions'] > 0 for f in quiet)} with a collision): the gap dipped "
            f"{min(depth):.2f}–{max(depth):.2f} mm below the margin at the control instants, "
            f"more than the {1e3 * CLEARANCE_TOLERANCE:g} mm the count tolerates. "
            + (f"{len(corner)} came within three steps of a moving post turning a corner of "
               "its path: the filter takes the velocity of the segment that holds at the "
               "sample instant, so the new velocity can close up to |Δv|·dt unseen within one "
               "step (4 mm for a reversal at 0.1 m/s and 50 Hz). " if corner else "")
            + (f"{len(rest)} came with the robot turning at up to "
               f"{max(f['anatomy']['turn_rate'] for f in rest):.2f} rad/s near a barrier "
               "(the filter bounds the sampled-data loss of a turning robot, so this is "
               "not it)." if rest else "")).rstrip()
    calm = [r for r in classes if r["field"] != FIELD_CLASSES[2]]
    runs = [v for r in calm for k, v in r.items() if k.startswith("on")]
    if not sum(r["cases"] for r in calm):
        return text
    text += (f"\n\nIn static fields and fields whose moving posts keep 0.41 m from everything "
             f"({sum(r['cases'] for r in calm):,} cases): "
             f"{sum(v['infeasible'] for v in runs):,} runs with an infeasible step, "
             f"{sum(v['collided'] for v in runs):,} with a collision, "
             f"{sum(v['violated'] for v in runs):,} with a violation. A barrier filter sees "
             "only the present, not a gap that is closing, and its stop is no defence "
             "against an obstacle that keeps moving.")
    return text


def _cases_text(s: dict, seed: int, population: str) -> str:
    """The paragraph that says what was drawn."""
    fams = ", ".join(f"{k} {v:,}" for k, v in sorted(s["families"].items()))
    obs = np.array(s["obstacles"])
    width = 2.0 * (0.105 + 0.05 + 0.05)
    text = (
        f"Cases ({fams}; 3–12 obstacles drawn, {obs.mean():.1f} on average after the "
        "refusals, which favour small fields): n = 3 is the paper's triangle (p, q ∈ "
        "[0.46, 0.65] m, β_c ∈ [π/3, π/2]) on the S1 circle or on a straight line at "
        "0.08 m/s; n = 6 a hexagon (radius 0.5–0.7 m) or a wedge (spacing 0.5–0.7 m, "
        "half-angle π/6–π/3) on S1. Every robot starts off its desired pose by up to "
        "±0.12 m and ±0.4 rad. Posts have radius 0.05–0.25 m and lie over the band the "
        "robots sweep; 30 % of them move (a constant velocity or a 2–4 waypoint path, "
        "0.02–0.10 m/s, below the 0.117 m/s a Burger's point ahead reaches in every "
        "direction). 0–2 walls cut into the band. ")
    if population == "physical":
        text += (
            f"**The fields are physical:** every moving post keeps at least 2 (r + ℓ + "
            f"margin) = {width:.2f} m, the passage a robot's point ahead needs between two "
            "barriers, from every other obstacle (static ones, and moving ones at the same "
            f"instant, checked every {PASSAGE_STEP:g} s with {1e3 * PASSAGE_BUFFER:g} mm "
            "for the sampling) and from every wall over the whole run; an obstacle whose "
            "draw does not is drawn again ("
            f"{s['redrawn']:,} obstacle draws were). Static posts may stand close to each "
            "other and to walls. The redraws favour posts that leave the field: a moving "
            f"post spends {100 * np.mean(s['inside']):.0f} % of the run over the band the "
            f"robots sweep ({np.mean(s['moving']):.2f} moving posts per case; the stress "
            "table states the same for its fields). **Why this population:** with the "
            "spec's stop on an infeasible step, no one-step barrier filter can keep a "
            "robot safe from a post that sweeps it against a wall or another post: the two "
            "barriers leave the robot no admissible velocity, the QP is infeasible, the "
            "robots stop, and the post runs into the standing robot. No lab moves an "
            "obstacle through a wall; the squeezing fields (the generator without this "
            "rule) are measured on their own in the stress table below, so that result "
            "stays visible. ")
    else:
        text += (
            "**The fields squeeze:** drawn without the main population's passage rule (a "
            "moving post may pass through a static one or a wall) and kept only when a "
            f"moving post comes within 2 (r + ℓ + margin) = {width:.2f} m of another "
            "obstacle or a wall (sampled every 0.2 s), so a robot between them cannot keep "
            "both barriers. These are the fields the main population excludes. A moving "
            f"post spends {100 * np.mean(s['inside']):.0f} % of the run over the band the "
            f"robots sweep ({np.mean(s['moving']):.2f} moving posts per case). ")
    return text + (
        "A draw is refused and redrawn when the scenario's validation refuses it, when the "
        f"start is not inside the filter's safe set by {START_BUFFER:g} m (the barrier's "
        f"guarantee starts from h ≥ 0), or when an obstacle is within {GOAL_BUFFER:g} m of "
        f"the filter's distance of a goal position at t = {DURATION:g} s"
        + (", or (stress) when no moving post squeezes" if population == "stress" else "")
        + f": {s['refused']:,} draws were refused. Any case is reproduced by "
        f"`python benchmarks/safety_mc.py --seed {seed} --case INDEX"
        + (" --population stress" if population == "stress" else "") + "`.")


_COLUMNS_TEXT = (
    "**Columns** (true poses at every control instant): min distance = the smallest centre "
    "distance of two robots in any run (bodies touch at 0.21 m; the filter keeps 2r + "
    "margin = 0.26 m); min clearance = the smallest body gap to an obstacle (the filter "
    "keeps the margin, 0.05 m); collisions = body overlaps that began; clearance violations "
    "= control steps with a gap below the margin less 1 mm; infeasible steps = steps on "
    "which the QP had no solution (with the spec's stop every robot is then stopped; with "
    "`infeasible = \"relax\"` the robots get the command of least barrier violation); "
    "stalls = a robot standing still against its nominal command for 2 s; filter active = "
    "time with an active constraint. **Completed** = not diverged and, at "
    f"t = {DURATION:g} s, the centroid error < {COMPLETE_CENTROID:g} m, |e_θc| < "
    f"{COMPLETE_ORIENTATION:g} rad and the shape error < {COMPLETE_SHAPE:g} (m, rad); "
    "*near goal* is the same with 0.2 for each. Shape IAE = ∫‖shape error‖dt over the run "
    "(start-up transient included).")


def _fail_lines(fails: list[dict]) -> list[str]:
    lines = ["| index | n | family | variant | collisions | violation steps | infeasible "
             "steps | min clearance (m) | squeeze gap (m) |", "|---|---|---|---|---|---|---|"
             "---|---|"]
    return lines + [f"| {f['index']} | {f['n']} | {f['family']} | {f['variant']} | "
                    f"{f['collisions']} | {f['violations']} | {f['infeasible']} | "
                    f"{f['min_clearance']:.4f} | {f['squeeze_gap']:.3f} |" for f in fails[:10]]


def report(summary: dict, runs: int, seed: int, wall: float, command: str,
           minimal: str | None = None, population: str = "physical") -> str:
    """The Markdown section (heading included; without the markers).

    Parameters
    ----------
    summary : dict
        :func:`summarize`'s output (all of the population's variants).
    runs, seed : int
        Cases and generator seed.
    wall : float
        Wall time (s) of generation and simulation.
    command : str
        The command that regenerates it.
    minimal : str, optional
        A minimal reproduction of a failure (Markdown), when there is one.
    population : str
        ``"physical"`` (:data:`VARIANTS`, the target's table) or ``"stress"``
        (:data:`STRESS_VARIANTS`).

    Returns
    -------
    str
    """
    s = summary
    rows = s["rows"]
    fails = s["failures"]
    width = 2.0 * (0.105 + 0.05 + 0.05)
    stamp = (f"Generated by `{command}` on {time.strftime('%Y-%m-%d')} ({machine()}; "
             f"{wall:.0f} s of wall time, load average "
             f"{', '.join(f'{x:.1f}' for x in os.getloadavg())} at the end). ")
    settings = ("Filter settings are the `[safety]` defaults: point ahead ℓ = 0.05 m, margin "
                "0.05 m, γ = 2 1/s, robot radius 0.105 m, with the sampled-data bound of "
                "`clustersync.safety` (each barrier holds at the control instants of the "
                "exact arc plant); no cluster-level policy.")
    if population == "stress":
        lines = [
            "## Safety filter: stress population of squeezing fields (issue 13)", "",
            stamp + f"{runs:,} random cases, each simulated three times ({3 * runs:,} "
            f"closed-loop runs of {DURATION:g} s at 50 Hz, mode A, TurtleBot3 Burger, "
            "kinematic plant, the scenario's synchronized coupling): filter on with the "
            "spec's stop on an infeasible step, filter on with `[safety] infeasible = "
            "\"relax\"` (ours), and filter off. " + settings, "",
            _cases_text(s, seed, population), "", _COLUMNS_TEXT, "",
            *table_lines(rows), ""]
        for mode in ("stop", "relax"):
            on = [r for r in rows if r["filter"] == f"on ({mode})"]
            mf = [f for f in fails if f["mode"] == mode]
            lines.append(
                f"**Filter on, {mode}:** {sum(r['collisions'] for r in on):,} collisions "
                f"and {sum(r['clearance violations'] for r in on):,} clearance violations "
                f"in {len(mf):,} of {runs:,} runs; "
                f"{sum(r['runs infeasible'] for r in on):,} runs had infeasible steps.")
            if mf:
                lines += ["", why(mf, s["classes"], mode)]
            lines.append("")
        if fails:
            lines += ["Filter-on runs with a collision or a violation (the first 10):", "",
                      *_fail_lines(fails), ""]
            if minimal:
                lines += [minimal, ""]
        return "\n".join(lines)
    on_rows = [r for r in rows if r["filter"] == "on"]
    coll = sum(r["collisions"] for r in on_rows)
    viol = sum(r["clearance violations"] for r in on_rows)
    inf_runs = sum(r["runs infeasible"] for r in on_rows)
    lines = [
        "## Safety filter: Monte-Carlo of random obstacle fields (issue 13)", "",
        stamp + f"{runs:,} random cases, each simulated four times ({4 * runs:,} "
        f"closed-loop runs of {DURATION:g} s at 50 Hz, mode A, TurtleBot3 Burger, kinematic "
        "plant): filter on and off, with the scenario's synchronized coupling (n = 3: the "
        "paper's S_G, μ̄ = β̄ = −0.3; n = 6: hex6's ring S_G = I − W, w = 0.3) and with the "
        "uncoupled baseline (S_G = I). Infeasible steps stop every robot (the spec's rule, "
        "`[safety] infeasible = \"stop\"`). " + settings, "",
        _cases_text(s, seed, population), "", _COLUMNS_TEXT, "",
        *table_lines(rows), "",
        f"**Safety (physical fields): target not met.** With the filter on, {coll:,} "
        f"collisions and {viol:,} clearance violations in {len(fails):,} of {2 * runs:,} "
        "runs (synchronized and uncoupled)." if coll or viol else
        f"**Safety (physical fields): target met.** With the filter on, 0 collisions and 0 "
        f"clearance violations in {2 * runs:,} runs (synchronized and uncoupled), "
        f"{inf_runs:,} of them with an infeasible step.",
        "With it off the same cases do collide (the rows 'off'), so the count can fail. "
        "By field (filter on, both couplings; *squeezing*: a moving obstacle comes within "
        f"2 (r + ℓ + margin) = {width:.2f} m of another obstacle or a wall, sampled every "
        "0.2 s; none here, by construction):", "",
        *class_lines(s["classes"]), "",
    ]
    if fails:
        lines += [why(fails, s["classes"]), "",
                  "Filter-on runs with a collision or a violation (the first 10):", "",
                  *_fail_lines(fails), ""]
        if minimal:
            lines += [minimal, ""]
    lines += ["**Cost of safety in formation error** (shape IAE filter on / filter off, "
              "synchronized, over the cases that complete in both):"]
    lines += [f"- n = {n}: {_ratio_text(r)}." for n, r in s["safety_cost"].items()]
    lines += ["", "**Synchronized vs uncoupled** (shape IAE synchronized / uncoupled, over "
              "the cases that complete in both; below 1 = the coupling helps):"]
    for n in s["coupling_on"]:
        lines.append(f"- n = {n}, filter on: {_ratio_text(s['coupling_on'][n])}; filter off: "
                     f"{_ratio_text(s['coupling_off'][n])}.")
    lines.append("")
    return "\n".join(lines)


def write_section(path: Path, text: str, population: str = "physical") -> None:
    """Replace the population's block (:func:`markers`) in ``path``, or append it.

    Parameters
    ----------
    path : Path
        Markdown file (``docs/results.md``).
    text : str
        The section, without the markers.
    population : str
        Whose block.
    """
    old = path.read_text(encoding="utf-8") if path.exists() else ""
    begin, end = markers(population)
    block = f"{begin}\n{text.rstrip()}\n{end}"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if pattern.search(old):
        new = pattern.sub(lambda _: block, old, count=1)
    else:
        new = old.rstrip("\n") + "\n\n" + block + "\n"
    path.write_text(new, encoding="utf-8")


def minimize(s: Scenario, synchronized: bool = True) -> Scenario:
    """The scenario with obstacles removed, one at a time, as long as the filter-on run
    still fails (a collision or a clearance violation): a minimal reproduction.

    Parameters
    ----------
    s : Scenario
        A case's scenario whose filter-on run fails.
    synchronized : bool
        Which coupling's run.

    Returns
    -------
    Scenario
        ``s`` itself if its run does not fail.
    """
    def fails(x: Scenario) -> bool:
        try:
            v = variant(x, True, synchronized)
        except ScenarioError:
            return False
        return failed(cs.simulate(v, record=False, progress=False).metrics[0])

    if not fails(s):
        return s
    i = 0
    while i < len(s.obstacles):
        trial = dc.replace(s, obstacles=s.obstacles[:i] + s.obstacles[i + 1:])
        if fails(trial):
            s = trial
        else:
            i += 1
    return s


def constraints(s: Scenario, poses: np.ndarray, t: float,
                groups: tuple[str, ...] = ("pairs", "obstacles", "limits")
                ) -> tuple[np.ndarray, np.ndarray]:
    """The filter's constraint set at one step, written out from the spec (safety-filter
    §1) with the sampled-data bound of :mod:`clustersync.safety`'s notes (each barrier
    tightened by κ|e⊥ᵀż| per robot, γ capped at 1/Δt), independently of its code:
    A ż ≤ b over the points-ahead velocities ż (2n: ż_1x, ż_1y, ż_2x, …).

    Parameters
    ----------
    s : Scenario
        Its robot model, ``[safety]`` and obstacles.
    poses : ndarray, shape (n, 3)
        The poses the filter saw (m, m, rad).
    t : float
        Time (s).
    groups : tuple of str
        The rows to include: ``"pairs"``, ``"obstacles"``, ``"limits"`` (wheels, |v|, |ω|).

    Returns
    -------
    A : ndarray, shape (m, 2n)
    b : ndarray, shape (m,)
    """
    sp, rob, rad = s.safety, s.robot(), s.robot_radius
    ell, dt = sp.lookahead, s.controller.dt
    g = min(sp.gamma, 1.0 / dt)  # h⁺ ≥ (1 − γΔt) h needs γΔt ≤ 1
    n = len(poses)
    c, si = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    z = poses[:, :2] + ell * np.column_stack([c, si])
    perp = np.column_stack([-si, c])  # ω = e⊥ᵀż / ℓ
    # sampled-data bound: the held step's arc loses at most ½|ω||ż|Δt² ≤ κ|e⊥ᵀż|Δt
    # ż̄: the largest √(v² + ℓ²ω²) at a vertex of the limits' polytope
    W, hb = rob.wheel_radius * rob.wheel_speed_max, rob.wheel_separation / 2
    vbar, wbar = min(rob.v_max, W), min(rob.omega_max, W / hb)
    zbar = max(math.hypot(vbar, ell * min(rob.omega_max, (W - vbar) / hb)),
               math.hypot(min(rob.v_max, W - hb * wbar), ell * wbar))
    kappa = 0.5 * zbar * dt / ell
    rows, rhs = [], []

    def barrier(i: int, a: np.ndarray, bound: float, j: int | None = None):
        """a·(ż_i − ż_j) + κ|e⊥_iᵀż_i| (+ κ|e⊥_jᵀż_j|) ≤ bound, one row per sign."""
        for si_ in (1.0, -1.0):
            for sj_ in ((1.0, -1.0) if j is not None else (0.0,)):
                r = np.zeros(2 * n)
                r[2 * i:2 * i + 2] = a + si_ * kappa * perp[i]
                if j is not None:
                    r[2 * j:2 * j + 2] = -a + sj_ * kappa * perp[j]
                rows.append(r)
                rhs.append(bound)

    def row(i: int, a: np.ndarray):
        r = np.zeros(2 * n)
        r[2 * i:2 * i + 2] = a
        rows.append(r)

    D = sp.pair_distance(rad)
    for i in range(n if "pairs" in groups else 0):
        for j in range(i + 1, n):
            dz = z[i] - z[j]  # −uᵀ(ż_i − ż_j) ≤ γ h / (2d), u = dz / d
            d = math.hypot(*dz)
            barrier(i, -dz / d, g * (dz @ dz - D * D) / (2 * d), j)
    for ob in obstacle_states(s.obstacle_table(), t) if s.obstacles and \
            "obstacles" in groups else ():
        kind, ox, oy, vx, vy, ro = ob
        for i in range(n):
            if kind == OB_CIRCLE:
                dz = z[i] - (ox, oy)
                d = math.hypot(*dz)
                barrier(i, -dz / d, g * (dz @ dz - (ro + sp.obstacle_offset(rad)) ** 2)
                        / (2 * d) - dz @ (vx, vy) / d)
            elif kind == OB_WALL:
                nrm = np.array([vx, vy])
                barrier(i, -nrm, g * (nrm @ (z[i] - (ox, oy)) - sp.obstacle_offset(rad)))
    half = rob.wheel_separation / 2
    for i in range(n if "limits" in groups else 0):  # v = c ż_x + s ż_y, ω = (−s ż_x + c ż_y)/ℓ
        v = np.array([c[i], si[i]])
        w = np.array([-si[i], c[i]]) / ell
        for a, bound in ((v + half * w, rob.v_max), (v - half * w, rob.v_max),
                         (v, rob.v_max), (w, rob.omega_max)):
            row(i, a)
            rhs.append(bound)
            row(i, -a)
            rhs.append(bound)
    return np.array(rows), np.array(rhs)


def reference_feasible(A: np.ndarray, b: np.ndarray) -> bool:
    """Whether some x has A x ≤ b, by SciPy's HiGHS linear programming (a reference solver
    independent of the filter's).

    Parameters
    ----------
    A : ndarray, shape (m, k)
    b : ndarray, shape (m,)

    Returns
    -------
    bool
    """
    from scipy.optimize import linprog

    res = linprog(np.zeros(A.shape[1]), A_ub=A, b_ub=b, bounds=(None, None), method="highs")
    return bool(res.status == 0)


def anatomy(s: Scenario, synchronized: bool = True) -> dict:
    """What happened in a failed filter-on run: it is simulated again with its record.

    Parameters
    ----------
    s : Scenario
        A case's scenario (filter on).
    synchronized : bool
        Which coupling's run.

    Returns
    -------
    dict
        ``t_infeasible`` (s, first infeasible step; NaN if none), ``t_overlap`` (s, first
        body overlap; NaN if none), ``robot`` (1-based, the one that overlapped),
        ``with`` ("obstacle N" 0-based, or "robot N"), ``speed`` (m/s, that robot's speed
        over the step into the overlap), ``stopped`` (it stood, < 1 mm/s), ``gaps`` (its
        body gaps, m, to the two nearest obstacles at ``t_infeasible``), ``approach``
        (m/s, the speed at which each of them closed on it then), ``rim_gap`` (m, between
        those two obstacles' rims then; a wall counts as a rim), ``reference_feasible``
        and ``reference_feasible_before`` (the constraint set of that step and of the one
        before, by :func:`reference_feasible`), ``feasible_without`` (that step's set
        without the robot-pair rows / without the limit rows); with a clearance violation
        ``t_violation`` (s, its first step), ``depth`` (m, the deepest gap below the
        margin), ``violator`` (1-based), ``corner`` (a moving post's path turned a corner
        within the three steps before it) and ``turn_rate`` (rad/s, the violator's fastest
        turn in the 0.5 s before it); ``min_clearance``.
    """
    v = variant(s, True, synchronized)
    r = cs.simulate(v, record=True, progress=False)
    dt, P = v.controller.dt, r.poses[0]
    ts = np.arange(P.shape[0]) * dt
    tab, rad = v.obstacle_table(), v.robot_radius
    ids = tab[:, OB_ID].astype(int)
    n_ob = len(v.obstacles)
    gap_rows = clearance(P[:, :, :2], tab, ts[:, None]) - rad  # (T, n, R)
    gap = np.stack([gap_rows[:, :, ids == j].min(axis=-1) for j in range(n_ob)], axis=-1)
    d = np.linalg.norm(P[:, :, None, :2] - P[:, None, :, :2], axis=-1)
    d[:, np.arange(v.robots.count), np.arange(v.robots.count)] = np.inf
    pair = d - 2.0 * rad  # body gap between robots (T, n, n)
    bad = (gap < 0).any(axis=(1, 2)) | (pair < 0).any(axis=(1, 2))
    inf = np.flatnonzero(r.safety.infeasible[0])
    out = {"t_infeasible": ts[inf[0]] if inf.size else math.nan,
           "t_overlap": math.nan, "min_clearance": r.metrics[0].min_clearance}
    # the metric's violation: a gap below the margin less CLEARANCE_TOLERANCE
    tol, margin = CLEARANCE_TOLERANCE, v.safety.margin
    short = np.minimum(gap.min(axis=2, initial=np.inf), pair.min(axis=2)) - margin  # (T, n)
    viol = np.flatnonzero((short < -tol).any(axis=1))
    if viol.size:
        kv = int(viol[0])
        i = int(np.argmin(short[kv]))
        turns = np.abs(np.angle(np.exp(1j * np.diff(P[max(kv - 25, 0):kv + 1, i, 2])))) / dt
        corner = (np.isfinite(tab[:, OB_T0]) & (tab[:, OB_T0] > ts[kv] - 3 * dt)
                  & (tab[:, OB_T0] <= ts[kv] + 1e-9)) if len(tab) else np.zeros(0, bool)
        out.update(t_violation=ts[kv], depth=float(-short.min()), violator=i + 1,
                   corner=bool(corner.any()), turn_rate=float(turns.max(initial=0.0)))
    if not bad.any():
        return out
    kc = int(np.flatnonzero(bad)[0])
    ob_i, ob_j = np.unravel_index(np.argmin(gap[kc]), gap[kc].shape)
    pr_i, pr_j = np.unravel_index(np.argmin(pair[kc]), pair[kc].shape)
    if gap[kc, ob_i, ob_j] <= pair[kc, pr_i, pr_j]:
        i, other = int(ob_i), f"obstacle {int(ob_j)}"
    else:
        i, other = int(pr_i), f"robot {int(pr_j) + 1}"
    speed = float(np.linalg.norm(P[kc, i, :2] - P[kc - 1, i, :2]) / dt) if kc else 0.0
    out.update(t_overlap=ts[kc], robot=i + 1, speed=speed, stopped=speed < 1e-3,
               **{"with": other})
    if inf.size:
        k = int(inf[0])
        M = r.measured[0]
        out["reference_feasible"] = reference_feasible(*constraints(v, M[k], ts[k]))
        out["reference_feasible_before"] = reference_feasible(*constraints(v, M[k - 1],
                                                                           ts[k - 1]))
        out["feasible_without"] = {
            g: reference_feasible(*constraints(v, M[k], ts[k], tuple(
                x for x in ("pairs", "obstacles", "limits") if x != g)))
            for g in ("pairs", "limits")}
        near = np.argsort(gap[k, i])[:2]
        out["gaps"] = [float(gap[k, i, j]) for j in near]
        state = obstacle_states(tab, ts[k])
        app, rims = [], []
        for j in near:
            row = state[(ids == j) & (state[:, 0] != 0)][0]
            u = P[k, i, :2] - row[1:3]
            if row[0] == OB_WALL:
                app.append(0.0)
                rims.append(row)
                continue
            app.append(float(row[3:5] @ u / np.linalg.norm(u)))
            rims.append(row)
        out["approach"] = app
        if len(rims) == 2:
            a, b = rims
            if a[0] == OB_WALL:
                a, b = b, a
            out["rim_gap"] = float(
                (a[1:3] - b[1:3]) @ b[3:5] - a[5] if b[0] == OB_WALL
                else np.hypot(*(a[1:3] - b[1:3])) - a[5] - b[5])
    return out


def show_case(seed: int, index: int, reduce: bool = False, population: str = "physical"
              ) -> int:
    """Print one case's scenario (TOML) and the safety metrics of its variants."""
    c = draw_case(seed, index, population=population)
    s = c.scenario
    if reduce:
        s = minimize(s)
        print(f"# minimized: {len(s.obstacles)} of {len(c.scenario.obstacles)} obstacles kept")
    gap = squeeze_gap(s)
    print(f"# case {index} of seed {seed} ({population}): n = {c.n}, {c.family}, {c.refused} "
          f"draws refused and {c.redrawn} obstacles redrawn before it; start "
          f"{start_margin(s):.4f} m inside the safe set, goal "
          f"{goal_margin(s):.4f} m clear; field {field_class(s, gap)} (gap {gap:.3f} m)")
    print(dump_scenario(s))
    keys = ("min_pair_distance", "min_clearance", "collisions", "clearance_violations",
            "infeasible_steps", "stalls", "filter_active_time", "centroid_final",
            "orientation_final", "shape_final", "shape_iae")
    for label, on, sync, mode in map(_spec, VARIANTS if population == "physical"
                                     else STRESS_VARIANTS):
        m = cs.simulate(variant(s, on, sync, mode), record=False, progress=False).metrics[0]
        vals = ", ".join(f"{k} = {m[k]:.4g}" for k in keys)
        print(f"# {label}: {vals}, completed = {completed(m)}")
    return 0


def _minimal_text(fails: list[dict], seed: int, population: str = "physical") -> str | None:
    """A minimal reproduction of the first failure with the spec's stop (:func:`minimize`)
    and what happens in it."""
    fails = [f for f in fails if f["mode"] == "stop"]
    if not fails:
        return None
    f = fails[0]
    sync = f["synchronized"]
    c = draw_case(f["seed"], f["index"], population=population)
    s = minimize(c.scenario, synchronized=sync)
    m = cs.simulate(variant(s, True, sync), record=False, progress=False).metrics[0]
    a = anatomy(s, sync)
    obs = "; ".join(f"{i}: {ob.describe()}" for i, ob in enumerate(s.obstacles))
    text = (f"**Minimal reproduction.** Case {f['index']} (seed {seed}, n = {f['n']}, "
            f"{f['family']}, filter {f['variant']}) still fails with {len(s.obstacles)} of "
            f"its {len(c.scenario.obstacles)} obstacles (obstacle {obs}): "
            f"{int(m.collisions)} collision(s), {int(m.clearance_violations)} violation "
            f"steps, {int(m.infeasible_steps)} infeasible steps, min clearance "
            f"{m.min_clearance:.3f} m.")
    if math.isfinite(a["t_infeasible"]) and "gaps" in a:
        text += (f" At t = {a['t_infeasible']:.2f} s the QP becomes infeasible (HiGHS "
                 f"agrees: {'no' if not a['reference_feasible'] else 'a'} solution; "
                 f"without the wheel and speed limits "
                 f"{'a' if a['feasible_without']['limits'] else 'no'} solution): robot "
                 f"{a['robot']}'s body is {a['gaps'][0]:.3f} m from the nearest obstacle, "
                 f"which closes on it at {a['approach'][0]:.3f} m/s, and "
                 f"{a['gaps'][1]:.3f} m from the next (closing at {a['approach'][1]:.3f} m/s"
                 + (f"; their rims {a['rim_gap']:.3f} m apart" if "rim_gap" in a else "")
                 + ").")
    if math.isfinite(a["t_overlap"]):
        text += (f" Every robot stops; at t = {a['t_overlap']:.2f} s robot {a['robot']} "
                 f"({'standing' if a['stopped'] else 'moving at ' + format(a['speed'], '.3f')}"
                 f") touches {a['with']}.")
    return text + (f" `python benchmarks/safety_mc.py --seed {seed} --case {f['index']} "
                   + ("--population stress " if population == "stress" else "")
                   + "--minimize` prints the scenario as TOML.")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10_000, help="random cases (default 10,000)")
    ap.add_argument("--quick", action="store_true", help="200 cases; do not write the docs")
    ap.add_argument("--seed", type=int, default=0, help="generator seed (default 0)")
    ap.add_argument("--case", type=int, default=None, metavar="INDEX",
                    help="print one case (its TOML and metrics) and exit")
    ap.add_argument("--minimize", action="store_true",
                    help="with --case: drop the obstacles the failure does not need")
    ap.add_argument("--write", default=None, metavar="FILE",
                    help="the Markdown file for the section (default docs/results.md; "
                         "not with --quick unless given)")
    ap.add_argument("--population", choices=POPULATIONS, default="physical",
                    help="physical: moving posts keep a robot's passage from everything (the "
                         "target's population, 4 variants; default); stress: the squeezing "
                         "fields, filter on with stop and with relax, and off (its own block)")
    ap.add_argument("--json", default=None, metavar="FILE",
                    help="also write the summary (table, field classes, every failed "
                         "filter-on run with its anatomy, ratios) as JSON")
    args = ap.parse_args(argv)
    pop = args.population
    if args.case is not None:
        return show_case(args.seed, args.case, args.minimize, pop)
    runs = 200 if args.quick else args.runs
    variants = VARIANTS if pop == "physical" else STRESS_VARIANTS
    t0 = time.perf_counter()
    cases = generate(runs, args.seed, population=pop)
    print(f"{runs:,} {pop} cases drawn in {time.perf_counter() - t0:.1f} s "
          f"({sum(c.refused for c in cases):,} draws refused, "
          f"{sum(c.redrawn for c in cases):,} obstacles redrawn)", file=sys.stderr)
    results = simulate(cases, variants, progress=True)
    summary = summarize(cases, results, variants=variants)
    minimal = _minimal_text(summary["failures"], args.seed, pop)
    wall = time.perf_counter() - t0
    cmd = ("python benchmarks/safety_mc.py" + (" --quick" if args.quick else
           f" --runs {runs}" if runs != 10_000 else "")
           + (f" --seed {args.seed}" if args.seed else "")
           + (f" --population {pop}" if pop != "physical" else ""))
    print("\n".join(table_lines(summary["rows"], markdown=False)))
    text = report(summary, runs, args.seed, wall, cmd, minimal, pop)
    print()
    print(text[text.index("| n |"):])
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": runs, "seed": args.seed, **summary},
                                              indent=1, default=float), encoding="utf-8")
    if not args.quick or args.write:
        path = Path(args.write) if args.write else ROOT / "docs" / "results.md"
        write_section(path, text, pop)
        print(f"\nwrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
