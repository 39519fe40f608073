"""The MuJoCo plant with n robots in one world (issue 11): the model for any n, robot–robot
contacts (bodies that are driven into each other touch and do not pass through each other),
and S1 with six robots converging and agreeing with the kinematic plant as the three-robot
runs of ``test_physics.py`` do (same thresholds: over the final 1 s every ‖e_i‖, every
position cluster error and every heading error below 1e-2, the ``converged`` flag, and the
integrated tracking error within 10 % of the kinematic run).
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from clustersync.angles import wrap_angle
from clustersync.conditioning import pair_distances
from clustersync.kinematics import position_index
from clustersync.physics import PhysicsWorld, build_mjcf
from clustersync.physics.model import BOX_BACK, CASTER_RADIUS
from clustersync.robots import BURGER
from clustersync.sim import simulate

from conftest import sc

#: Penetration MuJoCo's soft contacts may show under the full wheel torque (m).
SOFT = 0.005


def _robot_contacts(world: PhysicsWorld) -> tuple[np.ndarray, np.ndarray]:
    """Geom pairs (k, 2) and signed distances (k,) (m) of the contacts between two
    different robots, from MuJoCo's contact list."""
    m, d = world.model, world.data
    geoms = np.asarray(d.contact.geom).reshape(-1, 2)
    root = m.body_rootid[m.geom_bodyid[geoms]]
    between = (root[:, 0] != root[:, 1]) & np.all(root != 0, axis=1)
    return geoms[between], np.asarray(d.contact.dist)[between]


def _drive(poses, speeds, seconds: float):
    """Drive robots straight ahead at constant wheel targets (m/s per robot); return the
    world, every robot–robot contact pair seen (geom names) and the deepest penetration
    over all physics steps (m, ≤ 0)."""
    w = PhysicsWorld(BURGER, poses)
    r = BURGER.wheel_radius
    w.set_targets(np.array([[v / r, v / r] for v in speeds]))
    pairs = set()
    deepest = 0.0
    for _ in range(round(seconds / w.h)):
        w.step()
        g, dist = _robot_contacts(w)
        if len(dist):
            pairs.update(map(tuple, np.sort(g, axis=1).tolist()))
            deepest = min(deepest, float(dist.min()))
    seen = {tuple(sorted(w.model.geom(int(x)).name for x in p)) for p in pairs}
    return w, seen, deepest


# ---------------------------------------------------------------------------------------
# the model for any n


@pytest.mark.parametrize("n", [6, 20])
def test_a_world_holds_n_robots(n):
    a = 2 * math.pi * np.arange(n) / n
    R = 0.1 * n
    poses = np.column_stack([R * np.sin(a), R * np.cos(a), -a])
    w = PhysicsWorld(BURGER, poses)
    m = w.model
    assert w.n == n and m.nu == 2 * n and m.njnt == 3 * n  # free joint + two wheels each
    got = w.poses()
    np.testing.assert_allclose(got[:, :2], poses[:, :2], atol=1e-12)
    # headings go through the MJCF quaternion with 12 significant digits
    np.testing.assert_allclose(wrap_angle(got[:, 2] - poses[:, 2]), 0.0, atol=1e-9)
    colors = {tuple(np.round(m.geom(f"chassis{i}").rgba[:3], 3)) for i in range(1, n + 1)}
    assert len(colors) == n  # every robot its own colour
    assert [m.actuator(i).name for i in range(m.nu)] == [
        f"{s}{i}" for i in range(1, n + 1) for s in ("right", "left")]


def test_every_robot_robot_geom_pair_may_collide():
    """MuJoCo's contype/conaffinity rule, evaluated on the generated model: every pair of
    collision geoms of two different robots is enabled, and no robot collides with
    itself (MuJoCo filters its own body and parent–child pairs)."""
    m = mujoco.MjModel.from_xml_string(build_mjcf(BURGER, [(0, 0, 0), (1, 0, 0)]))
    root = m.body_rootid
    solid = [g for g in range(m.ngeom) if m.geom_contype[g] or m.geom_conaffinity[g]]
    names = set()
    for g1 in solid:
        for g2 in solid:
            a, b = root[m.geom_bodyid[g1]], root[m.geom_bodyid[g2]]
            if g1 < g2 and a != b and a != 0 and b != 0:
                assert (m.geom_contype[g1] & m.geom_conaffinity[g2]
                        or m.geom_contype[g2] & m.geom_conaffinity[g1]), \
                    (m.geom(g1).name, m.geom(g2).name)
                names.add(m.geom(g1).name.rstrip("12"))
    assert names == {"chassis", "caster", "wheel_right", "wheel_left"}


# ---------------------------------------------------------------------------------------
# robot–robot contacts


def test_robots_driven_head_on_touch_and_do_not_interpenetrate():
    """Two Burgers 0.6 m apart drive at each other at 0.15 m/s for 4 s (0.6 m each, so
    without contact they would pass through each other): their chassis touch in MuJoCo's
    contact list, the penetration stays within the soft-contact depth, and their axles end
    no closer than the two chassis fronts allow."""
    w, seen, deepest = _drive([(-0.3, 0.0, 0.0), (0.3, 0.0, math.pi)], [0.15, 0.15], 4.0)
    assert ("chassis1", "chassis2") in seen
    assert deepest > -SOFT, deepest
    L = BURGER.size[0]
    front = 0.5 * L - BOX_BACK * L - CASTER_RADIUS * BURGER.wheel_radius  # axle → front
    gap = float(np.hypot(*(w.poses()[0, :2] - w.poses()[1, :2])))
    assert gap > 2 * front - SOFT, (gap, 2 * front)
    assert np.all(w.tilt() < 0.1)  # pushing, not climbing


def test_a_robot_driven_into_anothers_side_hits_its_wheel():
    """A Burger driving into the side of a standing one: its chassis meets the other's
    wheel (the sphere wheels stand 2.4 cm out of the chassis box) before the chassis, and
    neither passes into the other."""
    w, seen, deepest = _drive([(-0.4, 0.0, 0.0), (0.0, 0.0, math.pi / 2)], [0.15, 0.0], 4.0)
    assert ("chassis1", "wheel_left2") in seen
    assert deepest > -SOFT, deepest
    moved = w.poses()[1, :2]
    assert np.hypot(*moved) > 0.05  # the standing robot was pushed away


# ---------------------------------------------------------------------------------------
# S1 with six robots


@pytest.mark.slow  # ~7 s: a 150 s MuJoCo run of six robots
def test_six_robots_converge_on_s1_and_agree_with_the_kinematic_plant():
    s = sc("s1", robots__count=6, formation__shape="polygon", formation__radius=0.6,
           plant="mujoco")
    r = simulate(s)
    kin = simulate(dataclasses.replace(s, plant="kinematic"), record=False).metrics[0]
    assert r.scenarios[0].plant == "mujoco" and r.poses.shape[-2] == 6
    assert r.t[-1] == pytest.approx(150.0)
    last = r.t >= r.t[-1] - 1.0 - 1e-9
    d = r.diagnostics
    e = np.linalg.norm(d.e[0][last], axis=-1)
    ec = np.abs(d.e_c[0][last][:, list(position_index(6))])
    assert e.max() < 1e-2, f"max ‖e_i‖ over the final 1 s = {e.max():.3g} m"
    assert ec.max() < 1e-2, f"max |e_c| over the final 1 s = {ec.max(0)}"
    assert np.all(np.abs(d.e_q[0][last]) < 1e-2)
    m = r.metrics[0]
    assert m["converged"] == 1.0 and m["diverged"] == 0.0
    rel = abs(m["tracking_iae"] - kin["tracking_iae"]) / kin["tracking_iae"]
    assert rel < 0.10, f"tracking IAE {m['tracking_iae']:.3f} vs kinematic " \
                       f"{kin['tracking_iae']:.3f}"
    # the robots never touched: every pair at least two robot radii apart all run long
    closest = float(pair_distances(r.poses[0]).__getitem__(0).min())
    assert closest > 2 * BURGER.robot_radius, closest
