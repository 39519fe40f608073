"""Cluster-level clearance (safety spec §2): the desired formation scales (κ) and turns (ψ)
to pass obstacles known ahead, then returns to κ = 1, ψ = 0.

Every planned trajectory is checked by the exact IK at every planning sample against the
obstacles, against the unplanned trajectory (which does come too close, so the checks can
fail), and its jets against central finite differences.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from clustersync.avoidance import (
    PSI_CANDIDATES,
    _turn,
    formation_scale_rotate,
    plan_clearance,
    scaled_shape_names,
)
from clustersync.errors import RangeError, ShapeError
from clustersync.formations import MorphStep, formation_trajectory, preset_positions
from clustersync.kinematics import robot_positions_jet
from clustersync.obstacles import OB_COLS, circle_rows, path_rows, wall_rows
from clustersync.obstacles import clearance as obstacle_clearance
from clustersync.trajectories import (
    Signal,
    blend,
    circle,
    circle_pair,
    cosine,
    sinusoid,
    time_varying_shape,
)

CLEAR = 0.155  # m: Burger radius 0.105 + 5 cm
V_EXTRA = 0.3 * 0.22  # m/s: 0.3 v_max of the Burger
#: Two posts across the top of the S1 circle (centroid at (0, 0.8) at t = 15 s): the gap
#: between their rims, 0.68 m, is narrower than the triangle's height plus the clearance on
#: both sides (0.433 + 2·0.155 = 0.743 m).
GAP = np.vstack([circle_rows(0, (0.0, 0.8 + 0.45), 0.05),
                 circle_rows(1, (0.0, 0.8 - 0.33), 0.05)])


@pytest.fixture(scope="module")
def s1():
    import clustersync as cs
    return cs.load_scenario("s1").trajectory_object()


def _positions(traj, t):
    c, c1, c2 = traj.evaluate(t)
    return robot_positions_jet(c, c1, c2, definition=traj.definition)


def _min_clearance(traj, table, t):
    """Per sample: smallest clearance of the desired robots to any obstacle (m)."""
    pos = _positions(traj, t)[0]
    return obstacle_clearance(pos, table, t[:, None]).min(axis=(-1, -2))


def _plan(traj, table, **kw):
    args = dict(clearance=CLEAR, kappa_min=0.5, horizon=2.0, rotate=False, duration=40.0)
    args.update(kw)
    return plan_clearance(traj, table, **args)


def _check_cleared(plan, traj, table):
    before = _min_clearance(traj, table, plan.times)
    after = _min_clearance(plan.trajectory, table, plan.times)
    assert before.min() < CLEAR - 0.02  # the unchanged formation does come too close
    assert after.min() >= CLEAR - 1e-9
    assert plan.cleared and not plan.kappa_min_reached
    assert plan.min_clearance == pytest.approx(after.min(), abs=1e-12)
    return before, after


def _extra_speed(plan, traj):
    v0 = _positions(traj, plan.times)[1]
    v1 = _positions(plan.trajectory, plan.times)[1]
    return float(np.hypot(*(v1 - v0).transpose(2, 0, 1)).max())


def test_gap_narrower_than_the_triangle(s1):
    plan = _plan(s1, GAP)
    before, _ = _check_cleared(plan, s1, GAP)
    k, t = plan.kappa, plan.times
    (ev,) = plan.events
    assert ev.obstacles == (0, 1) and ev.psi == 0.0 and not ev.kappa_min_reached
    # κ < 1 only around the gap (passed at t = 15 s), exactly 1 before and after
    assert ev.start < 15.0 < ev.end < 30.0
    inside = (t > ev.start + 1e-9) & (t < ev.end - 1e-9)
    assert np.all(k[inside] < 1.0) and np.all(k[~inside] == 1.0)
    assert k[t >= ev.end].size > 100 and np.all(k[t >= ev.end] == 1.0)
    assert ev.kappa == pytest.approx(k.min()) and 0.6 <= k.min() < 0.9
    assert np.all(k >= 0.5)
    # every sample that needed a change is already at its plateau `horizon` seconds earlier
    need = plan.times[before < CLEAR]
    hold = t[np.isclose(k, k.min(), atol=1e-12, rtol=0)]
    assert hold[0] <= need[0] - 2.0 + 0.05 and hold[-1] >= need[-1] + 2.0 - 0.05
    # the shape change is slow: extra robot speed ≤ 0.3 v_max, and β_c is not scaled
    assert _extra_speed(plan, s1) <= V_EXTRA + 1e-9
    c = plan.trajectory.evaluate(15.0)[0]
    assert c[3] == pytest.approx(0.5 * k[t == 15.0][0]) and c[5] == pytest.approx(math.pi / 3)


def test_jets_match_finite_differences(s1):
    plan = _plan(s1, GAP, rotate=True, transition=4.0)
    blends = plan.kappa_signal.blends
    t = np.array([b[1] + f * b[2] for b in blends for f in (0.13, 0.5, 0.81)])
    h1, h2 = 1e-5, 1e-3
    for traj_f in (plan.trajectory.evaluate, lambda tt: _positions(plan.trajectory, tt)):
        x0, x1, x2 = traj_f(t)
        fd1 = (traj_f(t + h1)[0] - traj_f(t - h1)[0]) / (2 * h1)
        fd2 = (traj_f(t + h2)[0] - 2 * x0 + traj_f(t - h2)[0]) / h2**2
        assert np.abs(x1 - fd1).max() < 1e-6
        assert np.abs(x2 - fd2).max() < 1e-6
        assert np.abs(x1).max() > 1e-3 and np.abs(x2).max() > 1e-4  # not trivially zero
    assert plan.transition == 4.0


def test_no_obstacles_or_none_near_return_the_same_object(s1):
    for table in (np.zeros((0, OB_COLS)), circle_rows(0, (5.0, 5.0), 0.3),
                  wall_rows(0, (0.0, -3.0), (0.0, 1.0))):
        plan = _plan(s1, table, rotate=True)
        assert plan.trajectory is s1
        assert plan.events == () and not plan.kappa_min_reached and plan.cleared
        assert np.all(plan.kappa == 1.0) and np.all(plan.psi == 0.0)


def test_wall_beside_the_path(s1):
    # floor below the circle's bottom (centroid at (0, −0.8) at t = 45 s); robots 2 and 3
    # ride 0.144 m below the centroid
    wall = wall_rows(3, (0.0, -0.8 - 0.25), (0.0, 1.0))
    plan = _plan(s1, wall, duration=60.0)
    _check_cleared(plan, s1, wall)
    (ev,) = plan.events
    assert ev.obstacles == (3,) and ev.start < 45.0 < ev.end
    assert plan.kappa[plan.times == 45.0][0] <= (0.25 - CLEAR) / (0.5 / math.sqrt(12)) + 1e-9
    assert np.all(plan.kappa[plan.times <= ev.start] == 1.0)
    assert _extra_speed(plan, s1) <= V_EXTRA + 1e-9


def test_two_events_name_their_obstacles(s1):
    wall = wall_rows(3, (0.0, -0.8 - 0.25), (0.0, 1.0))
    table = np.vstack([GAP, wall])
    plan = _plan(s1, table, duration=60.0)
    _check_cleared(plan, s1, table)
    assert [ev.obstacles for ev in plan.events] == [(0, 1), (3,)]
    between = (plan.times > plan.events[0].end) & (plan.times < plan.events[1].start)
    assert between.sum() > 50 and np.all(plan.kappa[between] == 1.0)


def test_moving_obstacle_and_its_piecewise_path(s1):
    # a post crossing above the top of the circle at 0.05 m/s, over x = 0 at t = 15 s
    moving = circle_rows(0, (-0.75, 0.8 + 0.42), 0.05, velocity=(0.05, 0.0))
    plan = _plan(s1, moving)
    _check_cleared(plan, s1, moving)
    assert plan.kappa.min() < 1.0
    # the same motion as a waypoint path: the same plan
    path = path_rows(0, [(0.0, -0.75, 1.22), (30.0, 0.75, 1.22)], 0.05)
    same = _plan(s1, path)
    np.testing.assert_allclose(same.kappa, plan.kappa, atol=1e-12)
    # the post standing still where it starts is never in the way: nothing changes
    assert _plan(s1, circle_rows(0, (-0.75, 1.22), 0.05)).trajectory is s1


def test_pair():
    traj = circle_pair(d=0.25)  # robots ±0.25 m north/south of the centroid
    gap = np.vstack([circle_rows(0, (0.0, 1.2), 0.05), circle_rows(1, (0.0, 0.4), 0.05)])
    plan = _plan(traj, gap)
    _check_cleared(plan, traj, gap)
    assert scaled_shape_names(traj) == ("d",)
    kmin = plan.kappa.min()
    assert 0.6 <= kmin <= (0.4 - 0.205) / 0.25 + 1e-9  # 0.6: robots stay 0.3 m apart
    assert plan.trajectory.d.evaluate(15.0)[0] == pytest.approx(0.25 * kmin)


def test_frame_hexagon():
    x, y = cosine(1.5, 90.0), sinusoid(1.5, 90.0)  # top of the circle at t = 22.5 s
    traj = formation_trajectory(x, y, 0.0, preset_positions("polygon", 6, radius=0.6),
                                definition="frame")
    gap = np.vstack([circle_rows(0, (0.0, 1.5 + 0.75), 0.05),
                     circle_rows(1, (0.0, 1.5 - 0.75), 0.05)])
    plan = _plan(traj, gap, duration=45.0)
    _check_cleared(plan, traj, gap)
    assert len(scaled_shape_names(traj)) == 9
    k = plan.kappa[plan.times == 22.5][0]
    assert 0.5 <= k < 1.0
    # every frame length scaled by the same κ: the hexagon keeps its shape
    off0 = _positions(traj, 22.5)[0] - np.array([0.0, 1.5])
    off1 = _positions(plan.trajectory, 22.5)[0] - np.array([0.0, 1.5])
    np.testing.assert_allclose(off1, k * off0, atol=1e-12)
    assert _extra_speed(plan, traj) <= V_EXTRA + 1e-9


def test_impossible_post_uses_kappa_min(s1):
    big = circle_rows(7, (0.0, 0.8), 0.4)  # on the centroid path, wider than the triangle
    plan = _plan(s1, big, kappa_min=0.7)
    assert plan.kappa_min_reached and not plan.cleared
    assert plan.kappa.min() == pytest.approx(0.7, abs=1e-12)
    assert np.all(plan.kappa >= 0.7 - 1e-12)
    (ev,) = plan.events
    assert ev.kappa_min_reached and ev.obstacles == (7,)
    # κ_min = 1 and no turning: nothing can be done, and the plan says so
    fixed = _plan(s1, GAP, kappa_min=1.0)
    assert fixed.trajectory is s1 and fixed.kappa_min_reached and not fixed.cleared


def test_rotation_clears_a_wall_without_shrinking(s1):
    # a ceiling 0.40 m above the circle's top: robot 1 (0.289 m above the centroid) would
    # come within 0.111 m; turned by π/4 it rides 0.204 m above the centroid
    ceiling = wall_rows(0, (0.0, 0.8 + 0.40), (0.0, -1.0))
    only_scale = _plan(s1, ceiling)
    assert only_scale.kappa.min() < 0.9 and np.all(only_scale.psi == 0.0)
    plan = _plan(s1, ceiling, rotate=True)
    _check_cleared(plan, s1, ceiling)
    assert np.all(plan.kappa == 1.0)
    assert abs(plan.events[0].psi) == pytest.approx(math.pi / 4)
    assert plan.psi[plan.times == 15.0][0] == pytest.approx(PSI_CANDIDATES[5])
    assert plan.psi[-1] == 0.0 and plan.trajectory.theta_c.evaluate(40.0)[0] == 0.0
    assert _extra_speed(plan, s1) <= V_EXTRA + 1e-9


def test_scale_rotate_is_exact_and_refuses_moving_shapes(s1):
    kappa = Signal(1.0) + blend(-0.2, 10.0, 4.0) + blend(0.2, 20.0, 4.0)
    psi = blend(0.3, 10.0, 4.0) + blend(-0.3, 20.0, 4.0)
    out = formation_scale_rotate(s1, kappa, psi)
    c = out.evaluate(16.0)[0]
    assert c[3] == pytest.approx(0.4) and c[4] == pytest.approx(0.4)
    assert c[5] == pytest.approx(math.pi / 3) and c[2] == pytest.approx(0.3)
    off0 = _positions(s1, 16.0)[0] - s1.evaluate(16.0)[0][:2]
    off1 = _positions(out, 16.0)[0] - c[:2]
    cs_, sn = math.cos(0.3), math.sin(0.3)  # clockwise turn by ψ (θ_c is clockwise)
    turned = 0.8 * np.column_stack([off0[:, 0] * cs_ + off0[:, 1] * sn,
                                    off0[:, 1] * cs_ - off0[:, 0] * sn])
    np.testing.assert_allclose(off1, turned, atol=1e-12)
    # the planner's search turns offsets the same way as the IK of θ_c + ψ
    np.testing.assert_allclose(0.8 * _turn(off0[None], np.array([[0.3]]))[0, 0], off1,
                               atol=1e-12)
    assert np.array_equal(out.evaluate(30.0)[0], s1.evaluate(30.0)[0])
    assert formation_scale_rotate(s1, Signal(1.0), 0.0) is s1
    # a breathing side (S4) cannot be scaled exactly: refused by name
    with pytest.raises(RangeError, match=r"^p: the desired shape varies in time \(a sinusoid"):
        formation_scale_rotate(time_varying_shape(), kappa)
    with pytest.raises(RangeError, match=r"^p: the desired shape varies"):
        _plan(time_varying_shape(), GAP)
    # a morph away from the change is fine, one during it is refused
    tri = preset_positions("polygon", 3, spacing=0.5)
    wide = preset_positions("polygon", 3, spacing=0.6)
    x, y = cosine(0.8, 60.0), sinusoid(0.8, 60.0)
    late = formation_trajectory(x, y, 0.0, tri, [MorphStep(30.0, 5.0, wide)])
    assert formation_scale_rotate(late, kappa).p.evaluate(16.0)[0] == pytest.approx(0.4)
    during = formation_trajectory(x, y, 0.0, tri, [MorphStep(12.0, 5.0, wide)])
    with pytest.raises(RangeError, match=r"^p: .*a blend \(morph\) over \[12, 17\] s"):
        formation_scale_rotate(during, kappa)
    with pytest.raises(RangeError, match=r"^kappa_signal: expected 1 plus quintic blends"):
        formation_scale_rotate(s1, Signal(0.9))


@pytest.mark.parametrize(("kw", "match", "err"), [
    ({"kappa_min": 0.0}, r"^kappa_min: expected a value in \(0, 1\]", RangeError),
    ({"clearance": -0.1}, r"^clearance: expected a value in \[0, 10\]", RangeError),
    ({"horizon": math.inf}, "^horizon: expected a finite number", RangeError),
    ({"sample_dt": 5.0}, r"^sample_dt: expected a value in \[0.001, 1\]", RangeError),
    ({"transition": 0.0}, r"^transition: expected a value in \(0, 3600\]", RangeError),
    ({"duration": 1e5, "sample_dt": 0.01}, "^sample_dt: 10000001 samples of 3 robots",
     RangeError),
    ({"duration": 2e5}, r"^duration: expected a value in \(0, 100000\]", RangeError),
    ({"rotate": "yes"}, "^rotate: expected true or false", RangeError),
])
def test_bad_arguments_name_the_field(s1, kw, match, err):
    with pytest.raises(err, match=match):
        _plan(s1, GAP, **kw)


def test_bad_table_and_trajectory(s1):
    with pytest.raises(ShapeError, match=r"^table: expected an obstacle table of shape"):
        _plan(s1, np.zeros((2, 4)))
    bad = GAP.copy()
    bad[0, 0] = 5
    with pytest.raises(RangeError, match=r"^table: column OB_KIND"):
        _plan(s1, bad)
    with pytest.raises(RangeError, match=r"^trajectory: expected a ClusterTrajectory"):
        _plan("s1", GAP)


def test_triangle_scales_p_and_q_not_beta():
    assert scaled_shape_names(circle()) == ("p", "q")
