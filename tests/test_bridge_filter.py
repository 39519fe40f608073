"""The safety filter on real robots (issue 13): the ROS 2 bridge filters the controller's
commands through :func:`clustersync.safety.safety_filter` (controller → filter →
saturation, the simulator's order) and stops the team, as the watchdog does, on an
infeasible step or a stalled robot; moving obstacles are refused.

The DDS tests run the bridge and the virtual robots in this process, each with its own
participant, in lockstep on a stepped virtual clock (the loop of ``tests/test_bridge.py``),
every pose and command crossing Cyclone DDS on loopback: each participant goes through
``dds.open_participant``, which creates the domain as ``cyclonedds.domain.Domain(id, xml)``
with the loopback-only configuration before any participant exists, and the ``loopback``
fixture puts the same XML into ``CYCLONEDDS_URI``. Each test uses its own domain id.
"""

from __future__ import annotations

import dataclasses as dc
import math
import time

import numpy as np
import pytest

import clustersync as cs
from clustersync.controllers import controller_init, controller_step
from clustersync.errors import ClusterSyncError
from clustersync.hardware.bridge import Bridge, ControlCore
from clustersync.hardware.dds import open_participant
from clustersync.robots import saturate
from clustersync.scenario.safety import CircleObstacle, WallObstacle
from clustersync.trajectories import eval_trajectory_kernel

from conftest import Recorder, dds_domain

R_BURGER = 0.105  # m


def _line(duration: float) -> cs.Scenario:
    """Three Burgers in a triangle (p = q = 0.5 m) driving +x at 0.15 m/s from their
    desired formation, robot 1 on top at (0, 0.289) m, headings along +x."""
    return cs.with_overrides(cs.load_scenario("s1"), {
        "duration": duration, "trajectory.preset": "none",
        "trajectory.variables.x_c.rate": 0.15, "trajectory.variables.y_c.offset": 0.0,
        "trajectory.variables.theta_c.offset": 0.0, "trajectory.variables.p.offset": 0.5,
        "trajectory.variables.q.offset": 0.5, "trajectory.variables.beta_c.offset": math.pi / 3,
        "robots.initial_offset": [[0.0, 0.0, 0.0]] * 3})


def _post(duration: float, on: bool = True) -> cs.Scenario:
    """:func:`_line` with a post of radius 0.08 m on robot 1's path, 0.45 m ahead."""
    s = _line(duration)
    x, y, _ = s.initial_poses()[0]
    post = CircleObstacle(center=(float(x) + 0.45, float(y)), radius=0.08)
    return cs.with_overrides(dc.replace(s, obstacles=(post,)), {"safety.enabled": on})


def _wall(duration: float) -> cs.Scenario:
    """:func:`_line` driving into a wall across its path at x = 0.55 m (free side
    x < 0.55), with a stall time of 0.5 s: the robots slide along it (the filter's keep-right
    nudge) until a robot sticks at 3.72 s."""
    wall = WallObstacle(point=(0.55, 0.0), normal=(-1.0, 0.0))
    return cs.with_overrides(dc.replace(_line(duration), obstacles=(wall,)),
                             {"safety.enabled": True, "safety.stall_time": 0.5})


def _core(s: cs.Scenario, P=None, log=None) -> ControlCore:
    core = ControlCore(s, log)
    for i, p in enumerate(s.initial_poses() if P is None else P):
        assert core.offer_pose(i, *p, 0, 0)
    core.check_start()
    core.start()
    return core


def _feed(core: ControlCore, P: np.ndarray, t: int) -> None:
    for i, p in enumerate(P):
        assert core.offer_pose(i, *p, t, t)


# ---------------------------------------------------------------------------------------
# the control core (synthetic poses, no DDS)


def test_without_safety_the_commands_are_the_controllers_bit_for_bit():
    """Filter off (no [safety], or enabled = false with a post in the way): every period's
    commands are the controller's saturated commands, bit for bit, computed here without
    the bridge; the same poses with the filter on do change them (so this can fail)."""
    base = _post(2.0, on=False)
    assert not base.safety.enabled
    for s in (dc.replace(base, obstacles=()), base):
        P = s.initial_poses()
        core_off, core_on = _core(s), _core(cs.with_overrides(_post(2.0), {}))
        cfg, robot = s.controller_config(), s.robot()
        state = controller_init(P, cfg)
        jets = np.zeros((3, 6))
        coeffs = np.ascontiguousarray(s.trajectory_object().coefficients())
        g = np.random.default_rng(1)
        changed = 0
        for k in range(60):
            t = k * core_off.period_ns
            # walk robot 1 towards the post, with noise
            Q = P + g.normal(0.0, [0.002, 0.002, 0.02], P.shape)
            Q[0, 0] += 0.006 * k
            _feed(core_off, Q, t)
            _feed(core_on, Q, t)
            eval_trajectory_kernel(coeffs, k / s.controller.rate_hz, jets[0], jets[1], jets[2])
            res = controller_step(Q, jets, state, cfg)
            state = res.state
            ref, _ = saturate(res.commands, robot, cfg.saturation)
            out = core_off.step(k, t, t)
            assert out.safety is None and out.stopped == ()
            np.testing.assert_array_equal(out.commands, ref)
            on = core_on.step(k, t, t)
            changed += int(not np.array_equal(on.commands, out.commands))
        assert changed > 10
        assert core_off.counters.filtered_commands == 0


def test_the_filter_stage_is_the_simulators_bit_for_bit():
    """The simulator's measured poses and raw commands through the bridge's filter stage
    (its stall clock carried from period to period) give the simulator's sent commands
    and filter signals bit for bit; the whole bridge step on the simulator's poses agrees
    to round-off (the controller's two compilations differ by ulps, filter on or off)."""
    s = _post(5.0)
    r = cs.simulate(s)
    core = _core(s, r.measured[0, 0])
    D = r.diagnostics
    T = core.period_ns
    worst = 0.0
    for k in range(r.t.shape[0]):
        nominal = np.column_stack((D.v_raw[0, k], D.omega_raw[0, k]))
        _feed(core, r.measured[0, k], k * T)
        sent, fr, _ = core.filter_stage(nominal, k * s.controller.dt)
        np.testing.assert_array_equal(sent, np.column_stack((D.v[0, k], D.omega[0, k])))
        np.testing.assert_array_equal(fr.change, r.safety.change[0, k])
        np.testing.assert_array_equal(fr.barrier, r.safety.barrier[0, k])
    assert r.safety.change[0].max() > 0.05  # the filter did steer (robot 1 round the post)
    core = _core(s, r.measured[0, 0])
    for k in range(r.t.shape[0]):
        _feed(core, r.measured[0, k], k * T)
        out = core.step(k, k * T, k * T)
        assert out.stopped == ()
        sim = np.column_stack((D.v[0, k], D.omega[0, k]))
        worst = max(worst, float(np.abs(out.commands - sim).max()))
        np.testing.assert_array_equal(out.diagnostics.v, out.commands[:, 0])
    assert worst <= 1e-12
    assert core.counters.filtered_commands > 0 and core.counters.infeasible_stops == 0


def test_moving_obstacles_are_refused_by_name():
    s = _post(2.0)
    post = s.obstacles[0]
    wall = WallObstacle(point=(0.0, -2.0), normal=(0.0, 1.0))
    moving = CircleObstacle(center=(3.0, 0.0), radius=0.1, velocity=(-0.2, 0.0))
    pathed = CircleObstacle(path=((0.0, 3.0, 1.0), (10.0, 3.0, 2.0)), radius=0.1)
    for k, ob, how in ((2, moving, "a velocity"), (1, pathed, "a path")):
        obs = (post, wall, ob) if k == 2 else (post, ob)
        bad = dc.replace(s, obstacles=obs)
        with pytest.raises(ClusterSyncError) as e:
            Bridge(bad, echo=None)  # refused before any DDS participant exists
        msg = str(e.value)
        assert msg.startswith(f"obstacles.{k}: circle at (3.00, ") and how in msg, msg
        assert "moving obstacles are simulated only: the bridge has no tracker for them" in msg
        assert "\n" not in msg
    # static ones: a zero velocity, a path that stays put, walls
    still = (post, wall, CircleObstacle(center=(3.0, 0.0), radius=0.1, velocity=(0.0, 0.0)),
             CircleObstacle(path=((0.0, 3.0, 1.0), (5.0, 3.0, 1.0)), radius=0.1))
    core = ControlCore(dc.replace(s, obstacles=still))
    assert core.obstacles.shape[0] >= 4


def test_infeasible_stops_everyone_and_resumes_when_safe():
    """Robot 1's pose glitches onto the post for one period (within the jump gate, so it
    is accepted): every robot gets zero, one event names robot1 and the reason, and the
    next period (the pose back) the team is driven again with the controller restarted;
    a start inside the post is refused."""
    s = _post(2.0)
    log = Recorder()
    P = s.initial_poses()
    core = _core(s, log=log)
    T = core.period_ns
    cx, cy = s.obstacles[0].center
    for k in range(20):
        Q = P.copy()
        if k == 10:
            Q[0, :2] = (cx - 0.04, cy)  # the point ahead 1 cm from the post's centre
        _feed(core, Q, k * T)
        out = core.step(k, k * T, k * T)
        if k == 10:
            assert out.stopped == ("infeasible",) and np.all(out.commands == 0)
            assert bool(out.safety.infeasible)
            ev = out.events[0]
            assert ev.startswith("infeasible: no command meets every safety constraint")
            assert "robot1 by " in ev and "robot2" not in ev and "stopping all robots" in ev
        else:
            assert out.stopped == () and np.all(np.any(out.commands != 0, axis=-1)), k
        if k == 11:
            assert out.events == ["infeasible: the safety filter has a safe command again",
                                  "control resumes (controller restarted at the current "
                                  "poses)"]
    c = core.counters
    assert c.infeasible_stops == 1 and c.stopped_periods == 1 and c.stall_stops == 0
    # a start with robot 1 on the post: refused
    Q = P.copy()
    Q[0, :2] = (cx - 0.04, cy)
    core = ControlCore(s)
    _feed(core, Q, 0)
    with pytest.raises(ClusterSyncError, match=r"^start-up: the safety filter has no safe "
                                               r"command at the measured start \(inside the "
                                               r"safe distance: robot1 by"):
        core.check_start()


def test_a_stall_stops_everyone_until_the_robot_could_move_on():
    """The team driven into a wall, poses from the simulator's plant until the stall, then
    standing: after the stall time all robots get zero (at the simulator's stall period)
    and the event names the stalled robots; while the desired trajectory points into the
    wall it stays stopped; once the robots stand 0.3 m back from the wall (moved by hand)
    they could make progress, and the team is driven again."""
    s = _wall(4.0)
    r = cs.simulate(s)
    first_sim = int(np.flatnonzero(r.safety.stalled[0].any(axis=-1))[0])
    log = Recorder()
    core = _core(s, log=log)
    T = core.period_ns
    first = None
    K = first_sim + 40
    for k in range(K):
        _feed(core, r.measured[0, min(k, first_sim)], k * T)
        out = core.step(k, k * T, k * T)
        if out.stopped:
            assert out.stopped == ("stalled",) and np.all(out.commands == 0)
            first = k if first is None else first
        else:
            assert first is None, k  # once stalled, it does not resume against the wall
    assert first == first_sim  # the stall clock as the simulator's
    ev = [e for _, e in log.events if e.startswith("stalled:")]
    assert len(ev) == 1 and "made no progress" in ev[0] and "stopping all robots" in ev[0]
    who = np.flatnonzero(r.safety.stalled[0, first_sim])
    assert all(f"robot{i + 1}" in ev[0] for i in who)
    back = r.measured[0, first_sim] - [0.3, 0.0, 0.0]
    _feed(core, back, K * T)
    out = core.step(K, K * T, K * T)
    assert out.stopped == () and np.all(np.any(out.commands != 0, axis=-1))
    assert out.events == ["stalled: the stalled robots can make progress again",
                          "control resumes (controller restarted at the current poses)"]
    assert core.counters.stall_stops == 1 and core.counters.stopped_periods == K - first


# ---------------------------------------------------------------------------------------
# over DDS on loopback, in lockstep with the virtual robots


def lockstep(s: cs.Scenario, log: Recorder, **faults):
    """Bridge and virtual robots over DDS on loopback, in lockstep (as
    ``tests/test_bridge.py::lockstep_run``) for ``s.duration`` seconds, with the virtual
    robots' fault injection ``faults``.

    Returns
    -------
    outs : list of StepOutput
        The bridge's step outputs, one per period.
    true : ndarray, shape (K + 1, n, 3)
        The virtual robots' true poses at each period (before its command acts).
    core : ControlCore
    """
    from clustersync.hardware.virtual import VirtualRobots

    domain = s.ros.domain_id
    now = [0]
    vr = VirtualRobots(s, participant=open_participant(domain), echo=None, **faults)
    bridge = Bridge(s, logger=log, echo=None, clock=lambda: now[0])
    core = bridge.core
    T_ns = core.period_ns
    K = round(s.duration * s.controller.rate_hz)
    deadline = time.monotonic() + 20
    while not all(len(w.get_matched_subscriptions()) for w in vr._pose_writers.values()) \
            or not all(len(r.get_matched_publications()) for r in vr._cmd_readers.values()):
        assert time.monotonic() < deadline, "no DDS match"
        time.sleep(0.01)
    outs, true = [], []
    try:
        vr.sample(0, time.time_ns())
        bridge.begin(timeout=10)
        for k in range(K + 1):
            t = k * T_ns
            now[0] = t
            if k:
                vr.sample(k, time.time_ns())
            true.append(vr._st.poses[0].copy())
            before = list(vr.commands_received)
            out = bridge.lockstep(k, t, fresh=lambda t=t: all(p == t for p in core.pose_ns))
            assert all(p == t for p in core.pose_ns), f"period {k}: poses did not arrive"
            end = time.monotonic() + 5
            while True:
                vr.take_commands(t)
                if all(a > b for a, b in zip(vr.commands_received, before, strict=True)):
                    break
                assert time.monotonic() < end, f"period {k}: commands did not arrive"
                time.sleep(0.0002)
            np.testing.assert_array_equal(vr.commands, out.commands)  # bit for bit
            outs.append(out)
            vr.advance(k)
    finally:
        bridge.shutdown()
    return outs, np.array(true), core


def _clearance(true: np.ndarray, ob: CircleObstacle) -> np.ndarray:
    """Body clearance of every robot to a static circle (m), shape (K, n)."""
    return np.hypot(true[..., 0] - ob.center[0], true[..., 1] - ob.center[1]) \
        - ob.radius - R_BURGER


def _pair_min(true: np.ndarray) -> float:
    n = true.shape[1]
    return min(float(np.hypot(*(true[:, i, :2] - true[:, j, :2]).T).min())
               for i in range(n) for j in range(i + 1, n))


def test_a_post_in_the_way_over_dds(loopback):
    """A post on robot 1's path: without the filter the simulation drives robot 1 into it;
    over DDS with the filter the bridge deflects robot 1 and, from the virtual robots' true
    poses, no robot comes closer than the margin to the post's rim or than 2 r + margin to
    another robot; the run follows the simulation's to round-off."""
    off = cs.simulate(_post(4.0, on=False), record=False).metrics[0]
    assert off.collisions > 0 and off.min_clearance < -0.1
    s = cs.with_overrides(_post(4.0), {"ros.domain_id": dds_domain()})
    log = Recorder()
    outs, true, core = lockstep(s, log)
    margin = s.safety.margin
    clear = _clearance(true, s.obstacles[0])
    assert clear.min() >= margin - 1e-3, clear.min()
    assert clear.min() < margin + 0.06  # it did pass close: the post was in the way
    assert _pair_min(true) >= 2 * R_BURGER + margin - 1e-3
    assert all(o.stopped == () for o in outs)
    change = np.array([o.safety.change for o in outs])
    assert change[:, 0].max() > 0.05 and core.counters.filtered_commands > 0
    sim = cs.simulate(s)
    assert np.abs(true - sim.poses[0]).max() < 1e-9
    assert log.closed and all(x[2] == 0.0 and x[3] == 0.0 for x in log.commands[-3:])


def test_an_infeasible_step_over_dds_stops_the_team(loopback):
    """Robot 1's published pose glitches onto the post for one sample at 1 s (a teleport of
    the virtual robots, within the jump gate): that period every robot gets zero, the event
    names robot1, and the next period control resumes. From 2 s its poses are displaced
    onto the post for good (an offset): the team stays stopped to the end, standing."""
    s = cs.with_overrides(_post(3.0), {"ros.domain_id": dds_domain()})
    sim = cs.simulate(s)
    cx, cy = s.obstacles[0].center
    ell = s.safety.lookahead

    def onto_post(k):  # the displacement that puts robot 1's point ahead on the centre
        x, y, q = sim.poses[0, k, 0]
        return float(cx - x - ell * math.cos(q)), float(cy - y - ell * math.sin(q))

    dx, dy = onto_post(50)
    ox, oy = onto_post(100)
    assert math.hypot(dx, dy) < 0.45 and math.hypot(ox, oy) < 0.45  # inside the jump gate
    log = Recorder()
    outs, true, core = lockstep(s, log, teleports=[(1, 1.0, dx, dy)],
                                offsets=[(1, 2.0, ox, oy)])
    stopped = [k for k, o in enumerate(outs) if o.stopped]
    assert stopped == [50, *range(100, len(outs))]
    assert all(o.stopped == ("infeasible",) and np.all(o.commands == 0)
               for o in outs if o.stopped)
    ev = [e for _, e in log.events if e.startswith("infeasible: no command")]
    assert len(ev) == 2 and all("robot1 by " in e and "stopping all robots" in e for e in ev)
    assert outs[51].events[-1].startswith("control resumes")
    assert core.counters.infeasible_stops == 2 and core.counters.rejected_jump == 0
    # standing from 2 s on: the robots got zero and did not move
    assert np.abs(true[101:] - true[101]).max() == 0.0
    # driven much as simulated until then (the restart at 1.02 s turned robot 1 by 0.1 rad)
    assert np.abs(true[99, :, :2] - sim.poses[0, 99, :, :2]).max() < 0.01


def test_a_stall_against_a_wall_over_dds_stops_the_team(loopback):
    """The team driven into a wall: the filter holds every robot r + margin from it (true
    poses); after the stall time the bridge stops the team at the period the simulation
    flags the stall, names the stalled robots, and keeps it stopped (the trajectory still
    points into the wall)."""
    s = cs.with_overrides(_wall(4.5), {"ros.domain_id": dds_domain()})
    log = Recorder()
    outs, true, core = lockstep(s, log)
    sim = cs.simulate(s)
    first = int(np.flatnonzero(sim.safety.stalled[0].any(axis=-1))[0])
    stopped = [k for k, o in enumerate(outs) if o.stopped]
    assert stopped == list(range(first, len(outs))) and first * s.controller.dt < 3.9
    assert all(o.stopped == ("stalled",) and np.all(o.commands == 0) for o in outs[first:])
    ev = [e for _, e in log.events if e.startswith("stalled:")]
    assert len(ev) == 1 and "made no progress" in ev[0]
    assert all(f"robot{i + 1}" in ev[0] for i in np.flatnonzero(sim.safety.stalled[0, first]))
    wall_x, ell = s.obstacles[0].point[0], s.safety.lookahead
    assert true[..., 0].max() <= wall_x - R_BURGER - s.safety.margin + 1e-3
    assert true[..., 0].max() > wall_x - R_BURGER - s.safety.margin - ell - 0.01  # at it
    assert core.counters.stall_stops == 1
