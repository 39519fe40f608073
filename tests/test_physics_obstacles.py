"""Obstacles in the MuJoCo world and the contact count (issue 13): static circles are fixed
cylinders that stop a robot driven into them, walls are planes that stop it at their line,
moving circles are mocap bodies that follow the obstacle table exactly, and the contacts
are counted from MuJoCo's contact list by pair (robot–robot, robot–obstacle; never the
floor). The closed loop carries the scenario's obstacles and reports the contacts.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from clustersync.errors import RangeError, ShapeError
from clustersync.obstacles import (
    OB_COLS,
    OB_R,
    circle_rows,
    clearance,
    obstacle_states,
    path_rows,
    wall_rows,
)
from clustersync.physics import PhysicsResult, PhysicsWorld, build_mjcf, check_obstacles
from clustersync.physics.model import BOX_BACK, CASTER_RADIUS, OBSTACLE_HEIGHT
from clustersync.physics.world import EVENT_GAP
from clustersync.robots import BURGER
from clustersync.scenario import CircleObstacle, WallObstacle
from clustersync.sim import simulate

from conftest import sc

#: Penetration MuJoCo's soft contacts may show under the full wheel torque (m).
SOFT = 0.005
#: Axle midpoint to the chassis front of a Burger (m): what touches first, driving ahead.
FRONT = (0.5 - BOX_BACK) * BURGER.size[0] - CASTER_RADIUS * BURGER.wheel_radius


def _drive(poses, speeds, seconds: float, obstacles=None):
    """Robots driven straight ahead at constant wheel targets (m/s per robot)."""
    w = PhysicsWorld(BURGER, poses, obstacles=obstacles)
    r = BURGER.wheel_radius
    w.set_targets(np.array([[v / r, v / r] for v in speeds]))
    w.step(round(seconds / w.h))
    return w


# ---------------------------------------------------------------------------------------
# the model


def test_obstacles_touch_every_robot_geom_and_nothing_else():
    """MuJoCo's contype/conaffinity rule on the generated model: every robot collision geom
    meets every obstacle; obstacles meet neither the floor nor each other."""
    tab = np.concatenate([circle_rows(0, (2.0, 0.0), 0.2), wall_rows(1, (0.0, -2.0), (0, 1)),
                          circle_rows(2, (-2.0, 0.0), 0.1, velocity=(0.1, 0.0))])
    m = mujoco.MjModel.from_xml_string(build_mjcf(BURGER, [(0, 0, 0), (0.5, 0, 0)],
                                                  obstacles=tab))

    def meet(g1, g2):
        return bool(m.geom_contype[g1] & m.geom_conaffinity[g2]
                    or m.geom_contype[g2] & m.geom_conaffinity[g1])

    obst = [m.geom(f"obstacle{k}").id for k in (1, 2, 3)]
    root = m.body_rootid[m.geom_bodyid]
    robot = [g for g in range(m.ngeom) if root[g] != 0 and g not in obst
             and (m.geom_contype[g] or m.geom_conaffinity[g])]
    assert len(robot) == 2 * 4  # chassis, caster, two wheels
    assert all(meet(g, o) for g in robot for o in obst)
    assert not any(meet(m.geom("floor").id, o) for o in obst)
    assert not any(meet(a, b) for a in obst for b in obst)
    # the moving circle is a mocap body, the others fixed geoms of the world body
    assert m.body("obstacle3").mocapid[0] >= 0 and m.geom("obstacle1").bodyid[0] == 0
    assert m.geom("obstacle1").size[:2] == pytest.approx([0.2, OBSTACLE_HEIGHT / 2])


def test_a_wall_plane_faces_its_free_side():
    n = np.array([-1.0, 2.0]) / math.sqrt(5.0)
    w = PhysicsWorld(BURGER, [(0, 0, 0)], obstacles=wall_rows(0, (1.0, -0.5), n))
    g = w.model.geom("obstacle1").id
    assert w.model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE
    z = w.data.geom_xmat[g].reshape(3, 3)[:, 2]  # a plane's normal is its local z
    np.testing.assert_allclose(z, [n[0], n[1], 0.0], atol=1e-12)


def test_bad_obstacle_tables_are_refused_naming_the_row():
    with pytest.raises(ShapeError, match=r"obstacles: expected a table of shape \(R, 10\)"):
        check_obstacles(np.zeros((2, OB_COLS - 1)))
    bad = circle_rows(0, (1.0, 0.0), 0.2)
    bad[0, OB_R] = -0.1
    with pytest.raises(RangeError, match=r"row 0 \(obstacle 0\): expected a radius in \(0, 20\]"):
        check_obstacles(bad)
    mixed = np.concatenate([circle_rows(0, (1.0, 0.0), 0.2), wall_rows(0, (0, 1), (0, -1))])
    with pytest.raises(RangeError, match="obstacle 0 mix kinds or radii"):
        check_obstacles(mixed)
    assert check_obstacles(None).shape == (0, OB_COLS)


def test_a_robot_starting_inside_an_obstacle_is_refused():
    with pytest.raises(RangeError, match=r"poses: robot 2 starts 0\.0[0-9]+ m inside "
                                         r"obstacle 1"):
        build_mjcf(BURGER, [(0, 0, 0), (1.0, 0, 0)], obstacles=circle_rows(0, (1.2, 0), 0.1))


# ---------------------------------------------------------------------------------------
# static obstacles stop a robot


def test_a_robot_driven_into_a_post_touches_it_and_is_stopped():
    """A Burger at 0.15 m/s for 4 s (0.6 m unobstructed) against a post 0.4 m ahead: one
    touching event with the post, and the robot stands where its chassis front meets the
    post's rim, upright."""
    post = circle_rows(0, (0.5, 0.0), 0.1)
    w = _drive([(0.0, 0.0, 0.0)], [0.15], 4.0, post)
    c = w.contact_stats()
    assert c.robot_obstacle == 1 and c.robot_robot == 0, c
    assert c.first_pair == ("robot1", "obstacle1")
    assert c.steps_robot_obstacle > 1000  # it keeps pushing for the rest of the run
    x = w.poses()[0, 0]
    assert 0.4 - FRONT - SOFT < x < 0.4 - FRONT + SOFT, x
    assert 2.3 < c.first_time < 2.45  # (0.4 − front) / 0.15 m/s after the ramp-up
    assert np.all(w.tilt() < 0.1)


def test_a_robot_driven_into_a_wall_touches_it_and_is_stopped():
    wall = wall_rows(0, (0.5, 0.0), (-1.0, 0.0))
    w = _drive([(0.0, 0.0, 0.0)], [0.15], 4.0, wall)
    c = w.contact_stats()
    assert c.robot_obstacle == 1 and c.first_pair == ("robot1", "obstacle1"), c
    x = w.poses()[0, 0]
    assert 0.5 - FRONT - SOFT < x < 0.5 - FRONT + SOFT, x


def test_a_robot_driven_at_a_slant_into_a_wall_does_not_pass_it():
    """Heading 40° into a wall: the robot's body stays on the free side (the plane is the
    wall's half-plane, not a thin slab a robot could cross)."""
    wall = wall_rows(0, (0.0, 0.3), (0.0, -1.0))
    w = PhysicsWorld(BURGER, [(0.0, 0.0, math.radians(40.0))], obstacles=wall)
    r = BURGER.wheel_radius
    w.set_targets(np.array([[0.2 / r, 0.2 / r]]))
    worst = math.inf
    for _ in range(30):
        w.step(100)
        worst = min(worst, float(clearance(w.poses()[:, :2], wall, 0.0).min()))
    assert w.contact_stats().robot_obstacle >= 1
    assert worst > FRONT * 0.5, worst  # the axle stays well clear of the line


# ---------------------------------------------------------------------------------------
# moving obstacles


def test_moving_obstacles_follow_the_table_at_every_physics_step():
    """A circle on a three-waypoint path and one at a constant velocity: at every physics
    step their bodies stand where the table puts them at the time the step starts (also
    across the path's corners), and a static post is not a mocap body."""
    tab = np.concatenate([path_rows(0, [(0.2, 1.0, 1.0), (0.7, 2.0, 1.0), (1.2, 2.0, 2.0)],
                                    0.2),
                          circle_rows(1, (-1.0, -1.0), 0.1, velocity=(0.3, 0.2)),
                          circle_rows(2, (3.0, 0.0), 0.1)])
    w = PhysicsWorld(BURGER, [(0, 0, 0)], obstacles=tab)
    assert [ob.name for ob in w.moving] == ["obstacle1", "obstacle2"]
    worst = 0.0
    for _ in range(1500):  # 1.5 s: still, three path segments, still again
        t = w.time
        w.step()
        s = obstacle_states(tab, t)
        want = s[s[:, 0] != 0][:2, 1:3]
        worst = max(worst, float(np.abs(w.obstacle_positions()[:, :2] - want).max()))
    assert worst < 1e-9
    t = 1.499  # the last step's start: the path's end, and (−1, −1) + (0.3, 0.2) t
    np.testing.assert_allclose(w.obstacle_positions()[:, :2],
                               [[2.0, 2.0], [-1.0 + 0.3 * t, -1.0 + 0.2 * t]], atol=1e-12)
    # drive(): the closed loop's batch of steps places them the same way
    w2 = PhysicsWorld(BURGER, [(0, 0, 0)], obstacles=tab)
    w2.drive(np.zeros((1500, 2)))
    np.testing.assert_array_equal(w2.obstacle_positions(), w.obstacle_positions())


def test_a_moving_obstacle_hitting_a_standing_robot_counts_and_pushes_it():
    tab = circle_rows(0, (-0.6, 0.0), 0.15, velocity=(0.2, 0.0))
    w = _drive([(0.0, 0.0, 0.0)], [0.0], 4.0, tab)
    c = w.contact_stats()
    assert c.robot_obstacle == 1 and c.first_pair == ("robot1", "obstacle1"), c
    assert w.poses()[0, 0] > 0.1  # pushed along


# ---------------------------------------------------------------------------------------
# robot–robot, and the negative control


def test_two_robots_driven_into_each_other_make_one_robot_robot_event():
    """Head-on at 0.15 m/s each: their chassis touch (MuJoCo's soft contact chatters while
    they push, which stays one event), and no obstacle is involved."""
    w = _drive([(-0.3, 0.0, 0.0), (0.3, 0.0, math.pi)], [0.15, 0.15], 4.0)
    c = w.contact_stats()
    assert c.robot_robot == 1 and c.robot_obstacle == 0, c
    assert c.first_pair == ("robot1", "robot2") and c.steps_robot_robot > 1000
    assert 1.5 < c.first_time < 1.9  # (0.3 − front) / 0.15 m/s after the ramp-up


def test_separate_encounters_are_separate_events():
    """A robot backing off and driving into a post again after more than EVENT_GAP is a
    second event."""
    post = circle_rows(0, (0.5, 0.0), 0.1)
    w = _drive([(0.2, 0.0, 0.0)], [0.15], 1.5, post)
    r = BURGER.wheel_radius
    for v, seconds in ((-0.15, 1.0), (0.15, 2.0)):
        w.set_targets(np.array([[v / r, v / r]]))
        w.step(round(seconds / w.h))
    c = w.contact_stats()
    assert c.robot_obstacle == 2, c
    assert c.events[1][0] - c.events[0][0] > 1.0 > EVENT_GAP


def test_obstacles_away_from_the_path_give_no_contacts_and_change_nothing():
    """Two robots curving past a post, a wall and a moving circle, all out of reach: zero
    contacts, and the motion is bit for bit the motion without obstacles."""
    far = np.concatenate([circle_rows(0, (0.5, 2.0), 0.1), wall_rows(1, (0.0, -3.0), (0, 1)),
                          circle_rows(2, (3.0, 3.0), 0.2, velocity=(0.1, 0.0))])
    r = BURGER.wheel_radius
    targets = np.array([[0.15 / r, 0.1 / r], [0.1 / r, 0.15 / r]])
    runs = []
    for tab in (None, far):
        w = PhysicsWorld(BURGER, [(0, 0, 0), (0, 0.5, 0.3)], obstacles=tab)
        w.set_targets(targets)
        w.step(3000)
        runs.append(w)
    assert runs[1].contact_stats().total == 0
    assert runs[1].contact_stats().steps_robot_obstacle == 0
    assert math.isnan(runs[1].contact_stats().first_time)
    assert np.abs(runs[1].poses()[:, :2]).max() > 0.3  # they did travel
    np.testing.assert_array_equal(runs[0].data.qpos, runs[1].data.qpos)


# ---------------------------------------------------------------------------------------
# the closed loop


@pytest.fixture(scope="module")
def s1_runs():
    """S1 for 6 s under physics (filter off): without obstacles, with a post where robot 1
    is at t = 4 s, and with obstacles out of reach."""
    s = sc("s1", duration=6.0, plant="mujoco", safety__enabled=False)
    free = simulate(s)
    x, y = free.poses[0, round(4.0 / free.dt), 0, :2]
    post = dataclasses.replace(s, obstacles=(CircleObstacle(center=(x, y), radius=0.05),))
    far = dataclasses.replace(s, obstacles=(
        CircleObstacle(center=(5.0, 5.0), radius=0.3),
        CircleObstacle(center=(-5.0, 0.0), radius=0.2, velocity=(0.1, 0.0)),
        WallObstacle(point=(0.0, -3.0), normal=(0.0, 1.0))))
    return free, simulate(post), simulate(far)


def test_the_closed_loop_counts_the_contacts_of_a_post_in_a_robots_way(s1_runs):
    free, post, _ = s1_runs
    assert isinstance(post, PhysicsResult) and len(post.contacts) == 1
    assert post.contacts_robot_obstacle[0] >= 1 and post.contacts_robot_robot[0] == 0
    assert post.first_contact_pair == [("robot1", "obstacle1")]
    assert 1.0 < post.first_contact_time[0] < 4.0
    assert free.contacts[0].total == 0 and math.isnan(free.first_contact_time[0])
    # the post held robot 1 back: it ends well short of its free run's end
    gap = np.hypot(*(post.poses[0, -1, 0, :2] - free.poses[0, -1, 0, :2]))
    assert gap > 0.05, gap
    one = post.run(0)
    assert one.contacts == post.contacts
    table = post.metrics_table()
    assert table["contacts_robot_obstacle"].tolist() == [post.contacts[0].robot_obstacle]
    assert table["first_contact_time"].iloc[0] == post.first_contact_time[0]


def test_the_closed_loop_with_obstacles_out_of_reach_has_no_contacts(s1_runs):
    """Zero contacts, and the same motion bit for bit as without obstacles."""
    free, _, far = s1_runs
    c = far.contacts[0]
    assert c.total == 0 and c.steps_robot_obstacle == 0 and c.steps_robot_robot == 0
    np.testing.assert_array_equal(far.poses, free.poses)


def test_the_filter_on_leaves_mujoco_no_contact_with_the_same_post(s1_runs):
    """The same post as above, the safety filter on: MuJoCo's contact list stays empty."""
    from clustersync.io import metrics_document

    _, post, _ = s1_runs
    s = dataclasses.replace(post.scenarios[0],
                            safety=dataclasses.replace(post.scenarios[0].safety, enabled=True))
    safe = simulate(s)
    assert post.contacts[0].total > 0
    assert safe.contacts[0].total == 0
    assert safe.metrics[0].collisions == 0 and safe.metrics[0].filter_active_time > 0
    doc = metrics_document(safe)
    assert doc["contacts"]["contacts_robot_obstacle"] == 0
    assert metrics_document(post)["contacts"]["contacts_robot_obstacle"] >= 1
