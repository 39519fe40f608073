"""The shipped safety scenarios of issue 13 (gap3, crossing6, moving-obstacle, forest6, swap4):
with the filter on they are safe and complete, with it off they collide, and each shows what
its description says.

Completion: every one of these runs ends with the formation back at its desired place,
orientation and shape: the final centroid, orientation and shape errors below the metrics'
own thresholds (0.02 m, 0.05 rad, 0.02; :data:`clustersync.metrics.THRESHOLDS`). Not the
``converged`` flag: in mode A the tracking error is measured against the references mode A
integrates, which the detours leave behind and which decay far more slowly (crossing6 below
0.02 m only after 90 s), or never on forest6's straight line (no turning damps the lateral
offsets, as on wedge7). gap3 does converge, and is checked for it.

Filter off: gap3, moving-obstacle and forest6 run with ``safety.enabled = false``. crossing6
and swap4 cannot: their morphs bring desired robots within 0.3 m, which a scenario refuses
without the filter (checked below), so their filter-off runs are the same compiled batch with
the filter's enabled flag cleared in the engine's safety table (:func:`_engine_off`).
"""

from __future__ import annotations

import numpy as np
import pytest

import clustersync as cs
from clustersync import metrics as M
from clustersync import sim
from clustersync.safety import SF_ENABLED

SCENARIOS = ("gap3", "crossing6", "moving-obstacle", "forest6", "swap4")
#: Scenarios whose morph a scenario refuses without the filter.
CLOSE_MORPH = ("crossing6", "swap4")
CENTROID_DONE, ORIENTATION_DONE, SHAPE_DONE = (float(M.THRESHOLDS[M.GROUPS.index(g)])
                                              for g in ("centroid", "orientation", "shape"))
SHOWN = ("collisions", "clearance_violations", "infeasible_steps", "min_pair_distance",
         "min_clearance", "filter_active_time", "stalls", "shape_iae", "tracking_final",
         "centroid_final", "orientation_final", "shape_final")


def _off(s: cs.Scenario) -> cs.Scenario:
    return cs.with_overrides(s, {"safety.cluster.enabled": False, "safety.enabled": False})


def _engine_off(s: cs.Scenario):
    """Metrics of ``s`` with the filter off in the engine (the same batch, flag cleared)."""
    real = sim.compile_batch

    def without_filter(scenarios, seeds=None):
        batch = real(scenarios, seeds)
        batch.safety[:, SF_ENABLED] = 0.0
        return batch

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sim, "compile_batch", without_filter)
        return cs.simulate(s, record=False).metrics[0]


def _show(name: str, tag: str, m) -> None:
    print(f"{name:16s} {tag:7s} " + " ".join(f"{k}={float(m[k]):.4g}" for k in SHOWN))


@pytest.fixture(scope="module")
def runs():
    """Each scenario's metrics with the filter on and off (kinematic plant)."""
    out = {}
    for name in SCENARIOS:
        s = cs.load_scenario(name)
        on = cs.simulate(s, record=False).metrics[0]
        off = _engine_off(s) if name in CLOSE_MORPH else \
            cs.simulate(_off(s), record=False).metrics[0]
        _show(name, "on", on)
        _show(name, "off", off)
        out[name] = (s, on, off)
    return out


@pytest.mark.parametrize("name", SCENARIOS)
def test_with_the_filter_the_run_is_safe_and_completes(runs, name):
    s, on, _ = runs[name]
    assert s.safety.enabled and s.plant == "kinematic"
    assert on.collisions == 0
    assert on.clearance_violations == 0
    assert on.infeasible_steps == 0
    r, margin = s.robot_radius, s.safety.margin
    assert on.min_pair_distance >= 2 * r + margin - M.CLEARANCE_TOLERANCE
    if s.obstacles:
        assert on.min_clearance >= margin - M.CLEARANCE_TOLERANCE
    # the filter had something to do, unless the cluster policy made room beforehand (gap3)
    assert on.filter_active_time > 0 or s.safety.cluster.enabled
    assert not on.diverged
    assert on.centroid_final < CENTROID_DONE
    assert on.orientation_final < ORIENTATION_DONE
    assert on.shape_final < SHAPE_DONE


@pytest.mark.parametrize("name", SCENARIOS)
def test_without_the_filter_the_same_scenario_collides(runs, name):
    s, _, off = runs[name]
    assert off.filter_active_time == 0
    assert off.collisions > 0
    assert off.min_pair_distance < 2 * s.robot_radius or off.min_clearance < 0


@pytest.mark.parametrize("name", CLOSE_MORPH)
def test_the_close_morphs_are_refused_without_the_filter(name):
    with pytest.raises(cs.ScenarioError, match=r"closer than 0\.3 m during the blend"):
        _off(cs.load_scenario(name)).trajectory_object()


def test_gap3_shrinks_to_pass_and_recovers_and_beats_the_filter_alone(runs):
    s, on, _ = runs["gap3"]
    plan = s.clearance_plan()
    assert plan is not None and not plan.kappa_min_reached and plan.cleared
    assert plan.kappa.min() < 1.0  # it shrank ...
    assert plan.kappa.min() >= s.safety.cluster.kappa_min
    assert plan.kappa[-1] == 1.0  # ... and is back at full size
    (event,) = plan.events
    assert event.end < s.duration and event.obstacles == (0, 1)
    assert np.all(plan.kappa[plan.times > event.end] == 1.0)
    # the posts' gap is narrower than the full formation's footprint
    gap = abs(s.obstacles[0].center[1] - s.obstacles[1].center[1]) - \
        s.obstacles[0].radius - s.obstacles[1].radius
    footprint = 0.5 + 2 * (s.robot_radius + s.safety.lookahead + s.safety.margin)
    assert gap < footprint
    alone = cs.simulate(cs.with_overrides(s, {"safety.cluster.enabled": False}),
                        record=False).metrics[0]
    _show("gap3", "filter", alone)
    print(f"gap3 shape IAE: policy + filter {on.shape_iae:.3f}, filter alone "
          f"{alone.shape_iae:.3f}; kappa min {plan.kappa.min():.2f}, back to 1 at "
          f"{event.end:.1f} s")
    assert alone.collisions == 0 and alone.infeasible_steps == 0
    assert on.filter_active_time < alone.filter_active_time
    assert on.shape_iae < 0.2 * alone.shape_iae  # the policy keeps the formation together
    assert on.converged and not alone.converged


def test_swap4_is_a_deadlock_the_keep_right_policy_resolves():
    s = cs.load_scenario("swap4")

    def swap_time(scenario):
        r = cs.simulate(scenario)
        x = r.poses[0, :, :, 0]
        k = np.flatnonzero(x[:, 1] - x[:, 3] > 0.3)  # robot 2 well right of robot 4
        return r.metrics[0], float(r.t[k[0]]) if k.size else np.inf

    m, t_swap = swap_time(s)
    # the policy postponed: a nudge only after a quarter of 60 s
    late, t_late = swap_time(cs.with_overrides(s, {"safety.stall_time": 60.0}))
    print(f"swap4: swapped at {t_swap:.1f} s; with the nudge after 15 s: stalls "
          f"{late.stalls:g}, swapped at {t_late:.1f} s")
    # without the nudge the symmetric pair stands still: it passes only once the postponed
    # nudge comes (quarter of 60 s after it stalled, so well after 20 s), not on its own
    assert t_late > 25.0
    # with it (after 0.5 s of standing) the pair passes at once, before the morph ends
    assert t_swap < 20.0 and t_swap + 5.0 < t_late
    assert m.collisions == 0 and late.collisions == 0
    assert m.clearance_violations == 0 and late.clearance_violations == 0


def test_moving_obstacle_moves_and_forest6_has_twelve_posts():
    mo = cs.load_scenario("moving-obstacle")
    (ob,) = mo.obstacles
    assert ob.velocity is not None and np.hypot(*ob.velocity) > 0
    forest = cs.load_scenario("forest6")
    assert forest.robots.count == 6 and forest.formation.shape == "wedge"
    assert len(forest.obstacles) == 12


# ---------------------------------------------------------------------------------------
# MuJoCo: contacts counted from MuJoCo's contact list


@pytest.mark.slow  # about 4 s per scenario (on and off)
@pytest.mark.parametrize("name", ["gap3", "forest6"])
def test_under_mujoco_no_contact_with_the_filter_and_contacts_without(name):
    pytest.importorskip("mujoco")
    from clustersync.physics import simulate_physics

    s = cs.with_overrides(cs.load_scenario(name), {"plant": "mujoco"})
    on, off = (simulate_physics([x], record=False) for x in (s, _off(s)))
    c_on, c_off = on.contacts[0], off.contacts[0]
    print(f"{name} MuJoCo contacts: on robot-robot {c_on.robot_robot}, robot-obstacle "
          f"{c_on.robot_obstacle}; off robot-robot {c_off.robot_robot}, robot-obstacle "
          f"{c_off.robot_obstacle}")
    assert c_on.robot_robot + c_on.robot_obstacle == 0
    assert c_off.robot_robot + c_off.robot_obstacle > 0
    assert on.metrics[0].infeasible_steps == 0


def test_the_policy_never_shrinks_below_the_distance_the_filter_holds():
    """A narrower gap than gap3's: the plan stops at the floor where the filter keeps the
    robots' points ahead D apart, instead of a shape the robots cannot take."""
    import dataclasses as dc

    from clustersync.kinematics import robot_positions_jet
    from clustersync.scenario import CircleObstacle

    s = cs.load_scenario("gap3")
    posts = (CircleObstacle(center=(0.0, 1.25), radius=s.obstacles[0].radius),
             CircleObstacle(center=(0.0, 0.43), radius=s.obstacles[1].radius))
    s = dc.replace(s, obstacles=posts)
    plan = s.clearance_plan()
    assert plan is not None and plan.kappa.min() < 1.0
    c0, c1, c2 = plan.trajectory.evaluate(plan.times)
    pos = robot_positions_jet(c0, c1, c2, definition=plan.trajectory.definition)[0]
    d = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1)
    d[:, np.arange(3), np.arange(3)] = np.inf
    D = s.safety.pair_distance(s.robot_radius)
    assert d.min() >= D - 1e-9
