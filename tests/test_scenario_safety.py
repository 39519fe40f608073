"""``[safety]`` and ``[[obstacles]]`` in scenarios: parsing, every range error, start-overlap
refusals, round trips, overrides, the lowering to the obstacle table and the morph-spacing
relaxation (no simulation: every test validates or lowers only)."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

import clustersync
from clustersync.formations import check_trajectory_spacing
from clustersync.obstacles import (
    OB_CIRCLE,
    OB_COLS,
    OB_ID,
    OB_KIND,
    OB_WALL,
    clearance,
)
from clustersync.robots import ROBOT_MODELS
from clustersync.scenario import (
    MAX_OBSTACLES,
    OBSTACLE_SPEED_MAX,
    CircleObstacle,
    ClusterPolicySpec,
    SafetySpec,
    Scenario,
    ScenarioError,
    WallObstacle,
    default_scenario,
    dump_scenario,
    load_scenario,
    parse_override,
    scenario_from_dict,
    scenario_to_dict,
    with_overrides,
)
from clustersync.scenario.files import toml_loads

# the paper scenario's start (desired S1 triangle at t = 0 plus the default offsets):
# robot 1 (0.90, 0.44), robot 2 (0.40, -0.04), robot 3 (1.25, -0.24); burger radius 0.105 m
START = default_scenario().initial_poses()[:, :2]
FAR = [20.0, 20.0]  # a place no robot starts near


def _with(**sections) -> Scenario:
    return scenario_from_dict(sections)


def _refused(data: dict) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data)
    msg = str(info.value)
    assert "\n" not in msg
    return info.value


TOML = """
name = "obstacle-course"
[safety]
enabled = true
lookahead = 0.06
margin = 0.04
gamma = 5.0
stall_time = 1.5
robot_radius = 0.12
[safety.cluster]
enabled = true
kappa_min = 0.4
horizon = 6.0
rotate = false

[[obstacles]]
type = "circle"
center = [3.0, 1.0]
radius = 0.25

[[obstacles]]
type = "circle"
center = [-3.0, 0.0]
radius = 0.2
velocity = [0.1, -0.05]

[[obstacles]]
type = "circle"
radius = 0.3
path = [[0.0, 2.0, 2.0], [10.0, 4.0, 2.0], [20.0, 4.0, 4.0]]

[[obstacles]]
type = "wall"
point = [0.0, -3.0]
normal = [0.0, 2.0]
"""


def test_defaults_are_off_and_empty():
    s = default_scenario()
    assert s.obstacles == () and s.safety == SafetySpec()
    assert s.safety.cluster == ClusterPolicySpec()
    f = s.safety
    assert (f.enabled, f.lookahead, f.margin, f.gamma, f.stall_time, f.robot_radius) == (
        False, 0.05, 0.05, 2.0, 2.0, None)
    c = f.cluster
    assert (c.enabled, c.kappa_min, c.horizon, c.rotate) == (False, 0.5, 4.0, True)
    assert s.obstacle_table().shape == (0, OB_COLS)
    assert s == load_scenario("paper")  # the shipped file needs no [safety] table


def test_toml_parses_into_typed_objects():
    s = scenario_from_dict(toml_loads(TOML, "course.toml"))
    f = s.safety
    assert (f.enabled, f.lookahead, f.margin, f.gamma, f.stall_time, f.robot_radius) == (
        True, 0.06, 0.04, 5.0, 1.5, 0.12)
    assert f.cluster == ClusterPolicySpec(enabled=True, kappa_min=0.4, horizon=6.0,
                                          rotate=False)
    a, b, c, w = s.obstacles
    assert a == CircleObstacle(center=(3.0, 1.0), radius=0.25)
    assert (a.velocity, a.path) == (None, None)
    assert b == CircleObstacle(center=(-3.0, 0.0), radius=0.2, velocity=(0.1, -0.05))
    assert c.center is None and c.path == ((0.0, 2.0, 2.0), (10.0, 4.0, 2.0), (20.0, 4.0, 4.0))
    assert w == WallObstacle(point=(0.0, -3.0), normal=(0.0, 2.0))
    assert w.unit_normal == (0.0, 1.0)
    assert s.robot_radius == 0.12
    # spec instances are accepted as they are
    assert Scenario(obstacles=s.obstacles, safety=f) == scenario_from_dict(
        {"obstacles": scenario_to_dict(s)["obstacles"], "safety": scenario_to_dict(s)["safety"]})


def test_robot_radius_is_the_models_unless_given():
    assert default_scenario().robot_radius == 0.105
    waffle = _with(robots={"model": "waffle_pi"})
    assert waffle.robot_radius == 0.220 == ROBOT_MODELS["waffle_pi"].robot_radius
    spec = SafetySpec(robot_radius=0.3)
    assert spec.radius_for(ROBOT_MODELS["burger"]) == 0.3
    assert SafetySpec().radius_for(ROBOT_MODELS["burger"]) == 0.105
    assert _with(safety={"robot_radius": 0.3}).robot_radius == 0.3
    # the spec's distances: D = 2r + 2ℓ + margin, r_o + (r + ℓ + margin)
    assert SafetySpec().pair_distance(0.105) == pytest.approx(0.36)
    assert SafetySpec(lookahead=0.1, margin=0.0).obstacle_offset(0.2) == pytest.approx(0.3)


# ---------------------------------------------------------------------------------------
# every range error, named


def _circle(**kw) -> dict:
    return {"type": "circle", "center": FAR, "radius": 0.2, **kw}


RANGE_ERRORS = {
    "lookahead at its open bound": (
        {"safety": {"lookahead": 0.005}}, "safety.lookahead",
        "expected a number in (0.005, 0.3], got 0.005"),
    "lookahead too long": (
        {"safety": {"lookahead": 0.31}}, "safety.lookahead", "in (0.005, 0.3], got 0.31"),
    "margin negative": (
        {"safety": {"margin": -0.01}}, "safety.margin", "in [0, 0.5], got -0.01"),
    "margin too wide": ({"safety": {"margin": 0.6}}, "safety.margin", "in [0, 0.5], got 0.6"),
    "gamma zero": ({"safety": {"gamma": 0}}, "safety.gamma", "in (0, 100], got 0"),
    "gamma too fast": ({"safety": {"gamma": 101.0}}, "safety.gamma", "in (0, 100], got 101"),
    "stall time zero": ({"safety": {"stall_time": 0.0}}, "safety.stall_time",
                        "in (0, 60], got 0.0"),
    "stall time too long": ({"safety": {"stall_time": 61}}, "safety.stall_time",
                            "in (0, 60], got 61"),
    "robot radius zero": ({"safety": {"robot_radius": 0.0}}, "safety.robot_radius",
                          "in (0, 1], got 0.0"),
    "robot radius too big": ({"safety": {"robot_radius": 1.5}}, "safety.robot_radius",
                             "in (0, 1], got 1.5"),
    "enabled not a bool": ({"safety": {"enabled": "yes"}}, "safety.enabled",
                           "expected true or false"),
    "nan gamma": ({"safety": {"gamma": math.nan}}, "safety.gamma", "finite number"),
    "unknown safety key": ({"safety": {"gama": 1.0}}, "safety.gama",
                           "unknown key (did you mean 'gamma'?)"),
    "kappa_min too small": ({"safety": {"cluster": {"kappa_min": 0.05}}},
                            "safety.cluster.kappa_min", "in [0.1, 1], got 0.05"),
    "kappa_min above 1": ({"safety": {"cluster": {"kappa_min": 1.1}}},
                          "safety.cluster.kappa_min", "in [0.1, 1], got 1.1"),
    "horizon zero": ({"safety": {"cluster": {"horizon": 0.0}}}, "safety.cluster.horizon",
                     "in (0, 60], got 0.0"),
    "horizon too long": ({"safety": {"cluster": {"horizon": 100}}}, "safety.cluster.horizon",
                         "in (0, 60], got 100"),
    "rotate not a bool": ({"safety": {"cluster": {"rotate": 1}}}, "safety.cluster.rotate",
                          "expected true or false"),
    "unknown cluster key": ({"safety": {"cluster": {"kappa": 0.5}}}, "safety.cluster.kappa",
                            "unknown key"),
    "safety not a table": ({"safety": 1.0}, "safety", "expected a table"),
    "radius zero": ({"obstacles": [_circle(radius=0.0)]}, "obstacles.0.radius",
                    "in (0, 20], got 0.0"),
    "radius too big": ({"obstacles": [_circle(radius=25.0)]}, "obstacles.0.radius",
                       "in (0, 20], got 25.0"),
    "radius missing": ({"obstacles": [{"type": "circle", "center": FAR}]},
                       "obstacles.0.radius", "required for a 'circle' obstacle"),
    "centre far away": ({"obstacles": [_circle(center=[2e4, 0.0])]}, "obstacles.0.center.0",
                        "in [-10000, 10000], got 20000.0"),
    "centre of 3 numbers": ({"obstacles": [_circle(center=[1.0, 2.0, 3.0])]},
                            "obstacles.0.center", "expected [x m, y m] (2 numbers)"),
    "centre missing": ({"obstacles": [{"type": "circle", "radius": 0.2}]},
                       "obstacles.0.center", "required for a 'circle' obstacle (or give a path)"),
    "velocity component": ({"obstacles": [_circle(velocity=[4.0, 0.0])]},
                           "obstacles.0.velocity.0", "in [-3, 3], got 4.0"),
    "speed too fast": ({"obstacles": [_circle(velocity=[2.5, 2.5])]}, "obstacles.0.velocity",
                       "expected a speed |v| <= 3 m/s, got 3.536 m/s"),
    "path and velocity": (
        {"obstacles": [{"type": "circle", "radius": 0.2, "velocity": [0.1, 0.0],
                        "path": [[0, 20, 20], [1, 20, 21]]}]},
        "obstacles.0.velocity", "give velocity or a path, not both"),
    "path and centre": (
        {"obstacles": [_circle(path=[[0, 20, 20], [1, 20, 21]])]}, "obstacles.0.path",
        "give center (with an optional velocity) or a path, not both"),
    "path times decrease": (
        {"obstacles": [{"type": "circle", "radius": 0.2,
                        "path": [[0, 20, 20], [2, 20, 21], [1, 20, 22]]}]},
        "obstacles.0.path.2.0", "expected a time > 2 s (waypoint 1's: times increase), got 1 s"),
    "path time repeated": (
        {"obstacles": [{"type": "circle", "radius": 0.2, "path": [[1, 20, 20], [1, 20, 21]]}]},
        "obstacles.0.path.1.0", "expected a time > 1 s"),
    "path time negative": (
        {"obstacles": [{"type": "circle", "radius": 0.2, "path": [[-1, 20, 20]]}]},
        "obstacles.0.path.0.0", "in [0, 100000], got -1"),
    "path point far away": (
        {"obstacles": [{"type": "circle", "radius": 0.2, "path": [[0, 20, 2e4]]}]},
        "obstacles.0.path.0.2", "in [-10000, 10000], got 20000.0"),
    "path segment too fast": (
        {"obstacles": [{"type": "circle", "radius": 0.2,
                        "path": [[0, 20, 20], [1, 30, 20]]}]},
        "obstacles.0.path.1", "expected a segment speed <= 3 m/s, got 10 m/s from waypoint 0 "
        "to 1"),
    "path waypoint of 2 numbers": (
        {"obstacles": [{"type": "circle", "radius": 0.2, "path": [[0, 20]]}]},
        "obstacles.0.path.0", "expected [t s, x m, y m] (3 numbers)"),
    "path empty": (
        {"obstacles": [{"type": "circle", "radius": 0.2, "path": []}]}, "obstacles.0.path",
        "expected 1 to 1000 waypoints"),
    "path too long": (
        {"obstacles": [{"type": "circle", "radius": 0.2,
                        "path": [[float(k), 20.0, 20.0] for k in range(1001)]}]},
        "obstacles.0.path", "expected 1 to 1000 waypoints [t s, x m, y m] (3 numbers), got 1001"),
    "wall normal zero": (
        {"obstacles": [{"type": "wall", "point": FAR, "normal": [0.0, 0.0]}]},
        "obstacles.0.normal", "expected a non-zero direction (length >= 1e-09) pointing into "
        "the free side, got [0.0, 0.0]"),
    "wall point missing": (
        {"obstacles": [{"type": "wall", "normal": [0.0, 1.0]}]}, "obstacles.0.point",
        "required for a 'wall' obstacle"),
    "wall point far away": (
        {"obstacles": [{"type": "wall", "point": [0.0, -2e4], "normal": [0.0, 1.0]}]},
        "obstacles.0.point.1", "in [-10000, 10000]"),
    "wall with a radius": (
        {"obstacles": [{"type": "wall", "point": FAR, "normal": [0, 1], "radius": 0.1}]},
        "obstacles.0.radius", "unknown key; allowed: type, point, normal"),
    "no type": ({"obstacles": [{"center": FAR, "radius": 0.2}]}, "obstacles.0.type",
                "required; expected one of 'circle', 'wall'"),
    "misspelled type": ({"obstacles": [_circle(type="cirle")]}, "obstacles.0.type",
                        "(did you mean 'circle'?)"),
    "unknown obstacle key": ({"obstacles": [_circle(speed=1.0)]}, "obstacles.0.speed",
                             "unknown key"),
    "obstacle not a table": ({"obstacles": [1.0]}, "obstacles.0",
                             "expected a table with a 'type' key"),
    "obstacles not an array": ({"obstacles": {"type": "circle"}}, "obstacles",
                               "expected an array of obstacle tables ([[obstacles]])"),
    "too many obstacles": (
        {"obstacles": [_circle(center=[20.0 + k, 20.0]) for k in range(MAX_OBSTACLES + 1)]},
        "obstacles", "expected at most 200 obstacles, got 201"),
    "gamma too fast for the rate": (
        {"safety": {"enabled": True, "gamma": 60.0}}, "safety.gamma",
        "expected γ·dt <= 1, i.e. gamma <= 50 1/s at controller.rate_hz = 50 Hz"),
}


@pytest.mark.parametrize(("data", "field", "fragment"), list(RANGE_ERRORS.values()),
                         ids=list(RANGE_ERRORS))
def test_range_errors_name_the_field_and_the_range(data, field, fragment):
    exc = _refused(data)
    assert exc.field == field, str(exc)
    assert str(exc).startswith(f"{field}: ")
    assert fragment in str(exc), str(exc)


def test_gamma_against_the_rate_only_matters_with_the_filter_on():
    assert _with(safety={"gamma": 60.0}).safety.gamma == 60.0  # filter off: unused
    fast = _with(safety={"enabled": True, "gamma": 60.0}, controller={"rate_hz": 60.0})
    assert fast.safety.gamma * fast.controller.dt == pytest.approx(1.0)
    exc = _refused({"safety": {"enabled": True, "gamma": 2.0}, "controller": {"rate_hz": 1.5},
                    "duration": 20.0})
    assert "controller.rate_hz = 1.5 Hz" in str(exc) and "got 2 1/s" in str(exc)


def test_the_speed_limit_is_the_documented_constant():
    assert OBSTACLE_SPEED_MAX == 3.0
    v = 3.0 / math.sqrt(2.0)
    assert _with(obstacles=[_circle(velocity=[v, v])]).obstacles[0].velocity == (v, v)
    fast_path = [[0.0, 20.0, 20.0], [1.0, 23.0, 20.0]]  # exactly 3 m/s
    assert len(_with(obstacles=[{"type": "circle", "radius": 0.2, "path": fast_path}])
               .obstacle_table()) == 3


# ---------------------------------------------------------------------------------------
# obstacles on a robot's start


def test_a_circle_on_a_robot_start_is_refused_naming_both():
    x, y = START[1]
    exc = _refused({"obstacles": [_circle(), _circle(center=[x + 0.1, y], radius=0.3)]})
    assert exc.field == "obstacles.1"
    assert str(exc) == (
        f"obstacles.1: the circle at ({x + 0.1:.2f}, {y:.2f}), radius 0.30 m, overlaps robot "
        f"2's start at ({x:.2f}, {y:.2f}) (desired formation + offset; body radius 0.105 m): "
        "move one of them")


def test_the_start_check_is_the_body_circle():
    x, y = START[2]
    reach = 0.3 + 0.105
    near = _circle(center=[x + reach + 1e-6, y], radius=0.3)
    assert _with(obstacles=[near]).obstacles[0].center == (x + reach + 1e-6, y)
    exc = _refused({"obstacles": [_circle(center=[x + reach - 1e-6, y], radius=0.3)]})
    assert "robot 3's start" in str(exc)
    # a bigger robot (the safety radius or the model's) makes the same circle touch it
    for bigger in ({"safety": {"robot_radius": 0.2}}, {"robots": {"model": "waffle_pi"}}):
        exc = _refused({"obstacles": [near], **bigger})
        assert "robot 3's start" in str(exc) and "body radius 0.2" in str(exc)


def test_a_moving_circle_counts_where_it_is_at_t0():
    x, y = START[0]
    exc = _refused({"obstacles": [_circle(center=[x, y + 0.2], velocity=[0.0, 1.0])]})
    assert exc.field == "obstacles.0"
    assert f"circle at ({x:.2f}, {y + 0.2:.2f}) at t = 0 (moving at (0, 1) m/s)" in str(exc)
    assert "robot 1's start" in str(exc)
    # coming from 2 m away, it crosses robot 1's start later: accepted (the filter's job)
    s = _with(obstacles=[_circle(center=[x, y - 2.0], velocity=[0.0, 1.0])])
    assert s.obstacles[0].center_at(2.0) == pytest.approx((x, y))


def test_a_path_counts_where_it_stands_at_t0():
    x, y = START[1]
    # the first waypoint is at t = 5 s: the circle waits there from t = 0
    exc = _refused({"obstacles": [{"type": "circle", "radius": 0.2,
                                   "path": [[5.0, x, y - 0.1], [10.0, x + 2.0, y]]}]})
    assert exc.field == "obstacles.0"
    assert "at t = 0 (start of its path)" in str(exc) and "robot 2's start" in str(exc)
    # a path from afar that passes through the start at t = 10 s is accepted
    s = _with(obstacles=[{"type": "circle", "radius": 0.2,
                          "path": [[0.0, x - 3.0, y], [10.0, x, y], [20.0, x + 3.0, y]]}])
    assert s.obstacles[0].center_at(10.0) == pytest.approx((x, y))


def test_a_wall_with_a_robot_behind_or_touching_it_is_refused():
    y = START[2][1]  # robot 3 is the lowest robot
    behind = {"type": "wall", "point": [0.0, y + 0.5], "normal": [0.0, 1.0]}
    exc = _refused({"obstacles": [behind]})
    assert exc.field == "obstacles.0"
    assert str(exc).startswith(f"obstacles.0: the wall through (0.00, {y + 0.5:.2f}), normal "
                               "(0.00, 1.00), has robot 3's start at")
    assert "behind it or touching it" in str(exc) and "move one of them" in str(exc)
    touching = {"type": "wall", "point": [0.0, y - 0.1], "normal": [0.0, 3.0]}  # 0.1 < 0.105
    assert "robot 3's start" in str(_refused({"obstacles": [touching]}))
    clear = {"type": "wall", "point": [0.0, y - 0.11], "normal": [0.0, 3.0]}
    assert _with(obstacles=[clear]).obstacles[0].normal == (0.0, 3.0)
    # the normal says which side is free: flipped, every robot is behind it
    flipped = {"type": "wall", "point": [0.0, y - 0.11], "normal": [0.0, -1.0]}
    assert "robot 1's start" in str(_refused({"obstacles": [flipped]}))


def test_explicit_start_poses_are_named_in_the_message():
    poses = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 1.0, 0.0]]
    exc = _refused({"robots": {"initial_poses": poses},
                    "obstacles": [_circle(center=[1.2, 0.0], radius=0.1)]})
    assert "robot 2's start at (1.00, 0.00) (robots.initial_poses.1; body radius" in str(exc)


def test_with_the_filter_on_robot_bodies_may_not_overlap_at_the_start():
    poses = [[0.0, 0.0, 0.0], [0.35, 0.0, 0.0], [0.2, 1.0, 0.0]]
    base = {"robots": {"initial_poses": poses}, "safety": {"robot_radius": 0.2}}
    assert _with(**base).robot_radius == 0.2  # filter off: the 0.3 m rule alone
    exc = _refused({**base, "safety": {"robot_radius": 0.2, "enabled": True}})
    assert exc.field == "robots.initial_poses"
    assert "robots 1 and 2 start 0.35 m apart: their bodies (radius 0.2 m" in str(exc)


# ---------------------------------------------------------------------------------------
# round trip and overrides


def test_round_trip_toml_and_dict():
    s = scenario_from_dict(toml_loads(TOML, "course.toml"))
    text = dump_scenario(s)
    assert "[[obstacles]]" in text and "[safety.cluster]" in text
    assert scenario_from_dict(tomllib.loads(text)) == s
    assert scenario_from_dict(scenario_to_dict(s)) == s
    d = scenario_to_dict(s)
    assert d["obstacles"][2] == {"type": "circle", "radius": 0.3,
                                 "path": [[0.0, 2.0, 2.0], [10.0, 4.0, 2.0], [20.0, 4.0, 4.0]]}
    assert d["obstacles"][3] == {"type": "wall", "point": [0.0, -3.0], "normal": [0.0, 2.0]}
    assert "robot_radius" not in scenario_to_dict(default_scenario())["safety"]
    # an irrational normal stays bit for bit (stored as given, normalised when lowered)
    w = _with(obstacles=[{"type": "wall", "point": [0.0, -5.0], "normal": [0.1, 0.7]}])
    assert scenario_from_dict(tomllib.loads(dump_scenario(w))) == w


def test_overrides_reach_the_safety_tables():
    s = default_scenario()
    t = clustersync.with_overrides(s, {"safety.gamma": 3.0})
    assert t.safety.gamma == 3.0 and t.name == "paper+gamma=3"
    t = with_overrides(s, {"safety.margin": 0.1, "safety.enabled": True,
                           "safety.cluster.kappa_min": 0.3})
    assert (t.safety.margin, t.safety.enabled, t.safety.cluster.kappa_min) == (0.1, True, 0.3)
    assert t.safety.cluster.horizon == 4.0  # the rest of the table is kept
    assert with_overrides(t, {"safety.enabled": None}).safety.enabled is False
    course = scenario_from_dict(toml_loads(TOML, "course.toml"))
    assert with_overrides(course, {"obstacles.0.radius": 0.5}).obstacles[0].radius == 0.5
    path, values = parse_override("safety.gamma=1,2.5")
    runs = [with_overrides(s, {path: v}) for v in values]
    assert [r.safety.gamma for r in runs] == [1.0, 2.5]
    with pytest.raises(ScenarioError) as info:
        with_overrides(s, {"safety.cluster.kappa_min": 0.0})
    assert str(info.value) == ("safety.cluster.kappa_min: expected a number in [0.1, 1], got "
                               "0.0 (in override safety.cluster.kappa_min = 0.0 of scenario "
                               "'paper')")
    with pytest.raises(ScenarioError, match=r"^safety\.gamma: .*controller\.rate_hz = 50 Hz"):
        with_overrides(s, {"safety.enabled": True, "safety.gamma": 80.0})


# ---------------------------------------------------------------------------------------
# lowering


def test_obstacle_table_rows_and_clearance():
    s = scenario_from_dict(toml_loads(TOML, "course.toml"))
    tab = s.obstacle_table()
    assert tab.shape == (1 + 1 + 4 + 1, OB_COLS)
    np.testing.assert_array_equal(tab[:, OB_ID], [0, 1, 2, 2, 2, 2, 3])
    np.testing.assert_array_equal(tab[:, OB_KIND], [OB_CIRCLE] * 6 + [OB_WALL])
    assert s.obstacle_table() is not tab  # a fresh array each call

    def per_obstacle(p, t):
        c = clearance(np.array(p, dtype=float), tab, t)
        return [float(c[tab[:, OB_ID] == k].min()) for k in range(4)]

    p = (1.0, 0.5)
    for t in (0.0, 3.0, 10.0, 15.0, 25.0):
        mover = (-3.0 + 0.1 * t, -0.05 * t)  # centre + velocity · t
        if t <= 10.0:
            pathc = (2.0 + 0.2 * t, 2.0)
        elif t <= 20.0:
            pathc = (4.0, 2.0 + 0.2 * (t - 10.0))
        else:
            pathc = (4.0, 4.0)  # still after the last waypoint
        expected = [math.hypot(p[0] - 3.0, p[1] - 1.0) - 0.25,
                    math.hypot(p[0] - mover[0], p[1] - mover[1]) - 0.2,
                    math.hypot(p[0] - pathc[0], p[1] - pathc[1]) - 0.3,
                    p[1] + 3.0]  # wall y = -3, free side above (normal (0, 2) normalised)
        np.testing.assert_allclose(per_obstacle(p, t), expected, atol=1e-12, err_msg=f"t={t}")
        assert s.obstacles[2].center_at(t) == pytest.approx(pathc)
    # a path standing still before its first waypoint
    late = _with(obstacles=[{"type": "circle", "radius": 0.2,
                             "path": [[5.0, 20.0, 20.0], [6.0, 21.0, 20.0]]}])
    lt = late.obstacle_table()
    for t, cx in ((0.0, 20.0), (5.5, 20.5), (9.0, 21.0)):
        c = clearance(np.array([20.0, 22.0]), lt, t)
        assert float(c.min()) == pytest.approx(math.hypot(20.0 - cx, 2.0) - 0.2)


# ---------------------------------------------------------------------------------------
# morph spacing


_HEX_LINE = {"robots": {"count": 6}, "formation": {
    "shape": "polygon", "radius": 0.6,
    "morph": [{"at": 10.0, "duration": 10.0, "shape": "line"}]}}


def test_a_close_morph_is_refused_without_the_filter_and_says_how_to_allow_it():
    exc = _refused(_HEX_LINE)
    assert exc.field == "formation.morph.0"
    msg = str(exc)
    assert "robots 5 and 6 come within" in msg and "closer than 0.3 m" in msg
    assert "or set [safety] enabled = true: the safety filter keeps the robots apart" in msg


def test_a_close_morph_is_allowed_with_the_filter_on():
    s = scenario_from_dict({**_HEX_LINE, "safety": {"enabled": True}})
    traj = s.trajectory_object()
    bad = check_trajectory_spacing(traj, np.linspace(10.0, 20.0, 201))
    assert bad and "robots 5 and 6" in bad[0]  # the desired robots do come close
    with pytest.raises(ScenarioError, match=r"^formation\.morph\.0: robots 5 and 6"):
        with_overrides(s, {"safety.enabled": False})
    # the formations themselves keep the 0.3 m rule: a line 0.2 m apart is still refused
    tight = {**_HEX_LINE, "safety": {"enabled": True}}
    tight["formation"] = {**tight["formation"], "morph": [
        {"at": 10.0, "duration": 10.0, "shape": "line", "spacing": 0.2}]}
    assert _refused(tight).field == "formation.morph.0.spacing"


def test_the_cluster_policy_needs_the_robot_level_filter():
    with pytest.raises(ScenarioError, match=r"safety\.cluster\.enabled: .*\[safety\] enabled"):
        clustersync.with_overrides(clustersync.load_scenario("s1"),
                                   {"safety.cluster.enabled": True})
    s = clustersync.with_overrides(clustersync.load_scenario("s1"),
                                   {"safety.cluster.enabled": True,
                                    "safety.enabled": True})
    assert s.safety.cluster.enabled


def test_infeasible_is_stop_or_relax():
    s = clustersync.load_scenario("s1")
    assert s.safety.infeasible == "stop"
    assert clustersync.with_overrides(s, {"safety.infeasible": "relax"}).safety.infeasible \
        == "relax"
    with pytest.raises(ScenarioError, match=r"safety\.infeasible: .*'stop'.*'relax'"):
        clustersync.with_overrides(s, {"safety.infeasible": "flee"})
