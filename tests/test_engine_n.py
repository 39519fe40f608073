"""The closed loop for n robots (issue 11): every mode, the uncoupled baseline, saturation,
sensing, disturbances and metrics, batch axes leading, bit-identical across batch sizes."""

from __future__ import annotations

import numpy as np
import pytest

import clustersync as cs
from clustersync.controllers import ControllerConfig, controller_init, controller_step
from clustersync.formations import formation_trajectory, preset_positions
from clustersync.trajectories import paper_trajectory, robot_references

from conftest import sc


def _team(n: int, **overrides):
    base = {"robots__count": n, "duration": 40.0, "formation__radius": 0.15 * n}
    base.update(overrides)
    return sc("s1", **base)


@pytest.mark.parametrize("n", (4, 6, 10))
@pytest.mark.parametrize("mode", ("A", "B", "C", "classic"))
def test_every_mode_closes_the_loop_for_n_robots(n, mode):
    # Δ = S_G e / n: the inner loop's rates are kλ/n, so mode B needs k to grow with n
    s = _team(n, controller__mode=mode, controller__k=0.25 * n if mode == "B" else 1.0)
    r = cs.simulate(s)
    m = r.metrics[0]
    D = r.diagnostics
    assert D.e.shape == (1, r.t.size, n, 2) and r.poses.shape == (1, r.t.size, n, 3)
    assert np.all(np.isfinite(r.poses))
    assert m.centroid_final < 0.2 * m.centroid_max
    assert m.shape_final < 0.2 * m.shape_max
    if mode != "classic":
        assert m.tracking_final < 0.25 * m.tracking_max


def test_synchronization_errors_are_the_coupling_of_the_tracking_errors():
    s = _team(6, controller__coupling__kind="graph", controller__coupling__weight=0.3)
    r = cs.simulate(s)
    S = s.controller_config().gains.sync_matrix(6)
    D = r.diagnostics
    want = np.einsum("ij,tjk->tik", S, D.e[0]) / 6
    np.testing.assert_allclose(D.delta[0], want, atol=1e-15)
    sync = np.sqrt((want ** 2).sum(axis=(-1, -2)))
    assert r.metrics[0].sync_max == pytest.approx(sync.max(), rel=1e-12)


def test_the_uncoupled_baseline_has_a_diagonal_sync_matrix_for_n_robots():
    s = _team(6, controller__coupling__kind="graph", controller__coupling__weight=0.3)
    g = s.controller_config().gains.uncoupled()
    np.testing.assert_array_equal(g.sync_matrix(6), np.eye(6))
    cfg = ControllerConfig(mode="B", gains=g, n=6, definition="frame")
    traj = s.trajectory_object()
    P = s.initial_poses()
    res = controller_step(P, np.stack(traj.evaluate(0.0)), controller_init(P, cfg), cfg)
    D = res.diagnostics
    np.testing.assert_allclose(D.delta, D.e / 6, atol=1e-15)  # Δ = e/n: no coupling


def test_saturation_sensing_and_disturbances_for_ten_robots():
    kick = {"type": "kick", "robot": 10, "time": 20.0, "dx": 0.3}
    s = _team(10, controller__mode="B", controller__k=30.0, sensing__position_noise=0.005,
              sensing__latency=0.04, sensing__dropout=0.1, disturbances=[kick])
    r = cs.simulate(s)
    D = r.diagnostics
    assert D.saturated[0].any(axis=0).sum() >= 5  # k = 30 saturates most robots at start
    assert np.abs(D.wheels[0]).max() <= s.robot().wheel_speed_max + 1e-9
    meas_err = np.abs(r.measured[0] - r.poses[0])[..., :2]
    assert 0 < meas_err.max() < 0.5
    k = round(20.0 / r.dt)
    jump = r.poses[0, k + 1, 9, 0] - r.poses[0, k - 1, 9, 0]
    assert jump == pytest.approx(0.3, abs=0.02)
    assert np.abs(r.poses[0, k + 1, :9, 0] - r.poses[0, k - 1, :9, 0]).max() < 0.02
    assert np.isfinite(r.metrics[0].tracking_iae)


def test_a_run_is_bit_identical_alone_and_inside_a_batch():
    s = _team(6, sensing__position_noise=0.01, sensing__dropout=0.2)
    other = _team(6, controller__mode="C", seed=7)
    alone = cs.simulate(s)
    batch = cs.simulate([other, s, other])
    np.testing.assert_array_equal(alone.poses[0], batch.poses[1])
    np.testing.assert_array_equal(alone.diagnostics.delta[0], batch.diagnostics.delta[1])
    assert dict(alone.metrics[0]) == dict(batch.metrics[1])


def test_controller_step_takes_leading_batch_axes_for_n_robots():
    n = 5
    s1 = paper_trajectory("S1")
    traj = formation_trajectory(s1.x_c, s1.y_c, s1.theta_c, preset_positions("polygon", n))
    ref = robot_references(traj, 0.0)
    rng = np.random.default_rng(1)
    P = np.column_stack([ref.positions, ref.heading]) + rng.normal(0, 0.05, (4, 2, n, 3))
    cfg = ControllerConfig(mode="A", n=n)
    assert cfg.definition == "frame"
    cd = np.stack(traj.evaluate(0.0))
    res = controller_step(P, cd, controller_init(P, cfg), cfg)
    assert res.commands.shape == (4, 2, n, 2)
    for idx in np.ndindex(4, 2):
        one = controller_step(P[idx], cd, controller_init(P[idx], cfg), cfg)
        np.testing.assert_array_equal(one.commands, res.commands[idx])


def test_default_start_offsets_shrink_so_a_tight_formation_starts_apart():
    from clustersync.conditioning import pair_distances

    s = sc("s1", robots__count=7, formation__shape="wedge", formation__spacing=0.45)
    start = s.initial_poses()
    assert float(pair_distances(start)[0]) >= 0.3
    nominal = robot_references(s.trajectory_object(), 0.0).positions
    assert 0 < np.abs(start[:, :2] - nominal).max() < 0.2  # offset, but less than the default


def test_a_start_closer_than_the_operational_minimum_is_refused_naming_the_robots():
    from clustersync.scenario import ScenarioError

    poses = [[0.0, 0.0, 0.0], [0.25, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]]
    with pytest.raises(ScenarioError, match=r"robots\.initial_poses: robots 1 and 2 start "
                                            r"0\.25 m apart"):
        sc("s1", robots__count=4, robots__initial_poses=poses)


def test_the_frame_definition_is_used_for_the_conditioning_report_at_n3():
    from clustersync.conditioning import formation_conditioning

    line = np.array([[-0.5, 0.0, 0.0], [0.0, 0.01, 0.0], [0.5, 0.0, 0.0]])
    tri = formation_conditioning(line)  # the triangle is near-singular when collinear
    frame = formation_conditioning(line, definition="frame")
    assert bool(tri.near_singular) and "beta_c" in tri.margins
    assert not bool(frame.near_singular) and set(frame.margins) == {"min_pair", "d_1",
                                                                    "condition"}


def test_a_morph_that_starts_after_the_run_is_refused():
    from clustersync.scenario import ScenarioError

    with pytest.raises(ScenarioError, match=r"formation\.morph\.0\.at: expected a time in "
                                            r"\[0, 40\) s"):
        _team(6, formation__morph=[{"at": 50.0, "duration": 5.0, "shape": "polygon",
                                    "radius": 1.2}])


def test_explicit_sync_matrix_errors_name_the_robots():
    S = np.eye(4)
    S[0, 2] = 0.5
    with pytest.raises(cs.errors.RangeError, match=r"S_G\[0, 2\] = 0\.5 but S_G\[2, 0\] = 0 "
                                                   r"\(robots 1 and 3\)"):
        cs.Gains(S_G=S)


def test_the_gain_map_grid_sets_unscaled_entries_for_n_robots():
    from clustersync.gainmap import gain_grid

    base = _team(6)
    mu_bar, beta_bar, scen = gain_grid(base, points=3)
    S = scen[-1].gains().sync_matrix(6)  # μ̄ = β̄ = 1.1 β, not scaled by 2/(n − 1)
    assert S[0, 1] == pytest.approx(mu_bar[-1]) and S[1, 2] == pytest.approx(beta_bar[-1])
    ring = _team(6, controller__coupling__kind="graph")
    with pytest.raises(cs.errors.RangeError, match="paper's S_G pattern"):
        gain_grid(ring, points=3)


def test_a_shorter_run_drops_the_morphs_it_no_longer_reaches():
    from clustersync.scenario import load_scenario, with_duration

    base = load_scenario("morph6")
    assert len(base.formation.morph) == 2
    short = with_duration(base, 40.0)
    assert [m.at for m in short.formation.morph] == [base.formation.morph[0].at]
    assert short.duration == 40.0
