"""The safety filter inside the closed loop: it prevents the collisions the same scenario
has without it, its runs are bit-identical alone, in a batch and on every thread, and its
signals reach the result."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest

import clustersync as cs
from clustersync.scenario.safety import CircleObstacle, WallObstacle
from clustersync.sim import simulate_kinematic


@pytest.fixture(scope="module")
def s1_post():
    """S1 (80 s) with a post where robot 1 is at t = 40 s: it lies on its path."""
    s = cs.with_overrides(cs.load_scenario("s1"), {"duration": 80.0})
    r = cs.simulate(s)
    p = r.poses[0, round(40 / s.controller.dt), 0, :2]
    return dc.replace(s, obstacles=(CircleObstacle(center=(float(p[0]), float(p[1])),
                                                   radius=0.15),))


def _on(s, **safety):
    return cs.with_overrides(s, {"safety.enabled": True,
                                 **{f"safety.{k}": v for k, v in safety.items()}})


def test_a_post_on_the_path_is_hit_without_the_filter_and_never_with_it(s1_post):
    off = cs.simulate(s1_post, record=False).metrics[0]
    on = cs.simulate(_on(s1_post), record=False).metrics[0]
    assert off.collisions > 0 and off.min_clearance < 0
    assert on.collisions == 0 and on.clearance_violations == 0
    assert on.min_clearance >= s1_post.safety.margin - 1e-3
    assert on.min_pair_distance >= 2 * 0.105 + s1_post.safety.margin - 1e-3
    assert on.filter_active_time > 0 and off.filter_active_time == 0
    assert on.infeasible_steps == 0


def test_a_moving_obstacle_across_the_formation_is_avoided(s1_post):
    # a post driven through the triangle's centre at 0.15 m/s, from x = -3 to 3
    s = cs.with_overrides(cs.load_scenario("s1"), {"duration": 60.0})
    r = cs.simulate(s)
    c = r.poses[0, round(30 / s.controller.dt), :, :2].mean(axis=0)
    obs = CircleObstacle(path=((10.0, c[0] - 3.0, c[1]), (50.0, c[0] + 3.0, c[1])),
                         radius=0.12)
    s = dc.replace(s, obstacles=(obs,))
    off = cs.simulate(s, record=False).metrics[0]
    on = cs.simulate(_on(s), record=False).metrics[0]
    assert off.min_clearance < on.min_clearance
    assert on.collisions == 0
    assert on.min_clearance > 0


def test_a_wall_is_kept_at_the_margin(s1_post):
    s = cs.with_overrides(cs.load_scenario("s1"), {"duration": 60.0})
    r = cs.simulate(s)
    # a wall 0.25 m inside the lowest point the robots reach (the start is far above it)
    y_wall = float(r.poses[0, :, :, 1].min()) + 0.25
    s = dc.replace(s, obstacles=(WallObstacle(point=(0.0, y_wall), normal=(0.0, 1.0)),))
    on = cs.simulate(_on(s, margin=0.08), record=False).metrics[0]
    assert on.collisions == 0 and on.clearance_violations == 0
    assert 0.08 - 1e-3 <= on.min_clearance < 0.2  # it did come close: the wall was in the way


def test_filtered_runs_are_bit_identical_alone_in_a_batch_and_on_every_thread(s1_post):
    a = _on(s1_post)
    b = _on(dc.replace(s1_post, obstacles=()), gamma=5.0)
    c = cs.with_overrides(a, {"sensing.position_noise": 0.003, "controller.mode": "B"})
    alone = [cs.simulate(x) for x in (a, b, c)]
    serial = simulate_kinematic([a, b, c, a], parallel=False)
    par = simulate_kinematic([a, b, c, a], parallel=True)
    for batch in (serial, par):
        for i, x in enumerate([*alone, alone[0]]):
            assert np.array_equal(batch.poses[i], x.poses[0])
            assert np.array_equal(batch.safety.change[i], x.safety.change[0])
            assert batch.metrics[i].as_dict() == x.metrics[0].as_dict()


def test_the_result_carries_the_filter_signals(s1_post):
    r = cs.simulate(_on(s1_post))
    T, n = r.t.shape[0], 3
    assert r.safety.change.shape == (1, T, n) and r.safety.infeasible.shape == (1, T)
    act = r.safety.active[0].sum(axis=-1) > 0
    assert act.any()
    # the filter's change is zero exactly where no constraint is active
    assert np.all(r.safety.change[0][~act] == 0)
    assert r.metrics[0].filter_active_time == pytest.approx(act.sum() * r.dt)
    # the commands sent are the filtered ones: never saturated afterwards
    assert not r.diagnostics.saturated[0][act].any()
    off = cs.simulate(s1_post)
    assert np.all(off.safety.change == 0) and np.all(np.isinf(off.safety.barrier))


def test_safety_cost_compares_the_same_runs_with_safety_off(s1_post):
    from clustersync.sim import safety_cost

    on = _on(s1_post)
    (c,) = safety_cost(on)
    off = cs.simulate(s1_post, record=False).metrics[0]
    assert c.shape_iae_unsafe == off.shape_iae and c.collisions_unsafe == off.collisions
    assert c.shape_iae_safe == cs.simulate(on, record=False).metrics[0].shape_iae
    assert c.collisions_safe == 0 < c.collisions_unsafe
    assert c.shape_ratio == c.shape_iae_safe / c.shape_iae_unsafe


def test_a_squeezed_robot_is_run_over_when_stopped_and_gives_way_when_relaxed():
    """Two moving posts close on robot 2 (the Monte-Carlo's case 80): the QP turns
    infeasible; the spec's stop leaves the robot standing in a post's way, the relaxed
    command moves it as far as its wheels allow."""
    from pathlib import Path

    s = cs.load_scenario(Path(__file__).parent / "data" / "squeeze.toml")
    stop = cs.simulate(cs.with_overrides(s, {"safety.infeasible": "stop"}),
                       record=False).metrics[0]
    relax = cs.simulate(cs.with_overrides(s, {"safety.infeasible": "relax"}),
                        record=False).metrics[0]
    assert stop.infeasible_steps > 0 and stop.collisions > 0
    assert relax.collisions == 0 and relax.min_clearance > 0
    assert 0 < relax.infeasible_steps < stop.infeasible_steps
