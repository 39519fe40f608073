"""Issue 10: the closed loop exists once. Every driver calls the engine's stage kernels, so a
kick, a command delay or a motor lag means the same thing through each driver that can run
them; the simulator dispatches plants through a registry; saturation is its own stage.
"""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
import pytest

from clustersync import controllers, sim
from clustersync import engine as E
from clustersync.batch import compile_batch, new_state
from clustersync.scenario import load_scenario, with_overrides

KICK = {"type": "kick", "robot": 2, "time": 1.0, "dx": 0.12, "dy": -0.08, "dtheta": 0.3}


def _scenario(**over):
    return with_overrides(load_scenario("s1"), {"duration": 2.0, "disturbances": [KICK],
                                                "name": "loop", **over})


def _kick_step(poses: np.ndarray, dt: float) -> int:
    """The control step at which robot 2 jumped: the largest step-to-step displacement."""
    jump = np.linalg.norm(np.diff(poses[:, 1, :2], axis=0), axis=-1)
    return int(np.argmax(jump)) + 1


def test_kick_and_command_delay_land_on_the_same_step_in_both_plants():
    s = _scenario(**{"actuation.command_delay": 0.06, "actuation.motor_lag": 0.05})
    kin = sim.simulate(s)
    phys = sim.simulate(replace(s, plant="mujoco"))
    dt = kin.dt
    k_kick = round(KICK["time"] / dt)
    for r in (kin, phys):
        assert _kick_step(r.poses[0], dt) == k_kick
        jump = r.poses[0, k_kick, 1, :2] - r.poses[0, k_kick - 1, 1, :2]
        np.testing.assert_allclose(jump, [KICK["dx"], KICK["dy"]], atol=3e-3)
    # a 3-step command delay: nothing moves before the first command acts (step 3 → 4)
    for r in (kin, phys):
        still = np.abs(r.poses[0, :4] - r.poses[0, 0]).max()
        moved = np.abs(r.poses[0, 6] - r.poses[0, 0]).max()
        assert still < 2e-4 and moved > 1e-3, (still, moved)


def test_virtual_robots_run_the_engine_plant_bit_for_bit():
    """The virtual robots' plant, fed the simulation's commands, retraces its poses: the
    same kick, delay and lag kernels (before issue 10 they had their own copies)."""
    from clustersync.hardware.dds import open_participant
    from clustersync.hardware.virtual import VirtualRobots

    s = _scenario(**{"actuation.command_delay": 0.04, "actuation.motor_lag": 0.1,
                     "ros.domain_id": 200 + os.getpid() % 30})
    ref = sim.simulate(s)
    vr = VirtualRobots(s, participant=open_participant(s.ros.domain_id), echo=None)
    # the control clock starts at step 0, as in the simulation
    vr.control_k0 = 0
    vr._batch.dists[0] = vr._dists_control
    T = len(ref.t)
    poses = np.empty((T, s.robots.count, 3))
    for k in range(T):
        E.apply_kicks(vr._st.poses, 0, k * vr.dt, vr.dt, vr._batch.dists[0])
        poses[k] = vr._st.poses[0]
        vr.commands = np.stack([ref.diagnostics.v[0, k], ref.diagnostics.omega[0, k]], -1)
        vr.advance(k)
    np.testing.assert_array_equal(poses, ref.poses[0])


def test_saturation_is_a_stage_between_controller_and_plant():
    """The step kernel leaves raw commands; saturate_step alone brings them in range."""
    s = _scenario(**{"controller.k": 20.0, "controller.mode": "B"})  # B: errors at t = 0
    b = compile_batch([s])
    st, D = new_state(b, 1)
    ws = controllers.make_workspace(b.n)
    E.capture(st, 0, 0, b.dt, b.dt, 1, b.sensing[0], b.keys[0])
    E.control_step(0, 0.0, b.coeffs[0], b.params, st, D, 0, ws, True)
    raw = st.cmd[0].copy()
    np.testing.assert_array_equal(raw[:, 0], D.v_raw[0])
    controllers.saturate_step(0, b.params, st.cmd, D, 0, True)
    robot = s.robot()
    assert np.abs(raw[:, 0]).max() > robot.v_max  # the raw command was out of range
    assert np.abs(st.cmd[0, :, 0]).max() <= robot.v_max * (1 + 1e-12)
    np.testing.assert_array_equal(st.cmd[0, :, 0], D.v[0])
    assert D.saturated[0].any()


def test_plants_are_dispatched_through_the_registry_and_merged_in_order(monkeypatch):
    calls = []

    def fake_mujoco(scenarios, seeds, *, record, progress):
        calls.append([s.name for s in scenarios])
        return sim.simulate_kinematic([replace(s, plant="kinematic") for s in scenarios],
                                      seeds, record=record, progress=progress)

    monkeypatch.setitem(sim.PLANTS, "mujoco", fake_mujoco)
    a, b_, c = (_scenario(name=f"r{i}") for i in range(3))
    mixed = [a, replace(b_, plant="mujoco"), c]
    r = sim.simulate(mixed, record=False)
    assert calls == [["r1"]]
    assert [s.name for s in r.scenarios] == ["r0", "r1", "r2"]
    alone = sim.simulate([a, b_, c], record=False)
    for m1, m2 in zip(r.metrics, alone.metrics, strict=True):
        np.testing.assert_equal(dict(m1), dict(m2))  # NaN (never settled) equals NaN


def test_a_plant_without_a_driver_is_a_named_error():
    from clustersync.errors import RangeError

    with pytest.raises(RangeError, match="plant: no driver for 'nope'"):
        sim._driver("nope")


@pytest.mark.parametrize("mode", ["A", "B", "C", "classic"])
def test_metrics_from_the_controllers_errors_equal_a_replay_bit_for_bit(mode):
    """With exact sensing the measured poses are the true ones, and the accounting takes
    c_d − c, e_i, e_qi and S_G e from the controller's step instead of computing them again;
    the bag replay (``engine.account_step`` without ``measured_true``) computes them from the true
    poses. Every metric agrees to the last bit, through a kick and its recovery."""
    from clustersync.hardware.bag import replay_metrics

    s = with_overrides(load_scenario("s1"), {"duration": 10.0, "controller.mode": mode,
                                             "disturbances": [KICK], "name": "loop"})
    r = sim.simulate(s, record=True)
    got = replay_metrics(s, r.t, r.poses[0], r.diagnostics.map(lambda a: a[0]))
    unlogged = {"peak_wheel_speed_applied", "filter_active_time", "infeasible_steps",
                "stalls"}
    for k, v in r.metrics[0].items():
        if k not in unlogged:
            assert got[k] == v or (v != v and got[k] != got[k]), (mode, k, got[k], v)
