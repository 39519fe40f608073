"""Closed-loop simulator: convergence (spec §4), sensing/actuation/disturbance models, metrics,
reproducibility and bad input of :func:`clustersync.sim.simulate`.

Every simulation runs once per module (module-scoped fixtures); runs that share robot count,
rate and duration are batched into one ``simulate`` call.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from clustersync import metrics as M
from clustersync.angles import wrap_angle
from clustersync.batch import compile_batch
from clustersync.errors import RangeError
from clustersync.kinematics import cluster_forward
from clustersync.robots import BURGER, unicycle_step
from clustersync.scenario import (
    ScenarioError,
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
    with_overrides,
)
from clustersync.sim import simulate
from clustersync.stability import certify_gains

from conftest import DT, metrics_equal, pose_residual, results_equal, sc, step_index

POS = [0, 1, 2, 6, 7, 8]  # position part (x_c, y_c, θ_c, p, q, β_c) of a 9-vector c / e_c
WMAX = BURGER.wheel_speed_max


def command(d, k: int) -> np.ndarray:
    """The (v, ω) commands, shape (n, 2), that recorded step k of run 0 sent."""
    return np.stack([d.v[0, k], d.omega[0, k]], axis=-1)


def final_window(res, seconds: float = 1.0) -> np.ndarray:
    return res.t >= res.t[-1] - seconds - 1e-9


def sinc(u):
    return np.where(np.abs(u) < 1e-8, 1.0, np.sin(u) / np.where(u == 0, 1.0, u))


def realised_body_speeds(poses: np.ndarray, dt: float):
    """(v, ω) each robot actually drove over each control step (exact for a ZOH arc)."""
    dq = wrap_angle(np.diff(poses[..., 2], axis=0))
    w = dq / dt
    mid = poses[:-1, :, 2] + 0.5 * dq
    dx, dy = np.diff(poses[..., 0], axis=0), np.diff(poses[..., 1], axis=0)
    chord = dx * np.cos(mid) + dy * np.sin(mid)
    return chord / (dt * sinc(0.5 * dq)), w


# ---------------------------------------------------------------------------------------
# the long (150 s) runs, one batch

LONG = {
    "s1": lambda: sc("s1"),
    "s2": lambda: sc("s2"),
    "s3": lambda: sc("s3"),
    "s4": lambda: sc("s4"),
    "s1-B": lambda: sc("s1", controller__mode="B"),
    "s1-B-kq": lambda: sc("s1", controller__mode="B", controller__k_q=[1.0, 1.5, 2.0]),
    "s5-A": lambda: sc("s5"),
    "s5-B": lambda: sc("s5", controller__mode="B"),
    "far-start": lambda: sc("far-start"),
    "indefinite-A": lambda: sc("s1", controller__mu_bar=-0.6, controller__beta_bar=-0.6),
    "indefinite-B": lambda: sc("s1", controller__mode="B", controller__mu_bar=-0.6,
                               controller__beta_bar=-0.6),
    "noisy": lambda: sc("noisy-mocap"),
}


@pytest.fixture(scope="module")
def long_runs():
    names = list(LONG)
    res = simulate([with_overrides(LONG[n](), {"duration": 150.0}) for n in names])
    return {n: res.run(i) for i, n in enumerate(names)}


# ---------------------------------------------------------------------------------------
# 1. convergence of S1–S4 in mode A (spec §4)

@pytest.mark.parametrize("name", ["s1", "s2", "s3", "s4"])
def test_mode_a_converges_on_s1_to_s4(long_runs, name):
    r = long_runs[name]
    assert r.t[-1] == pytest.approx(150.0)
    last = final_window(r)
    d = r.diagnostics
    e = np.linalg.norm(d.e[0][last], axis=-1)  # (steps, n) per-robot ‖e_i‖
    ec = np.abs(d.e_c[0][last][:, POS])  # angles already wrapped
    assert e.max() < 1e-2, f"{name}: max ‖e_i‖ over the final 1 s = {e.max():.3g} m"
    assert ec.max() < 1e-2, f"{name}: max |e_c| over the final 1 s = {ec.max(0)}"
    assert np.all(np.abs(d.e_q[0][last]) < 1e-2)
    m = r.metrics[0]
    assert m["converged"] == 1.0 and m["diverged"] == 0.0
    assert m["tracking_final"] < 1e-2 and m["centroid_final"] < 1e-2


def test_pair_converges():
    r = simulate(sc("pair"))
    m = r.metrics[0]
    assert r.poses.shape[2] == 2
    assert m["converged"] == 1.0
    assert np.abs(r.diagnostics.e_c[0, -1][[0, 1, 2, 5]]).max() < 1e-2


# ---------------------------------------------------------------------------------------
# 2. mode B: heading errors decay at k_q (46)

@pytest.mark.parametrize("name, k_q", [("s1-B", (1.5, 1.5, 1.5)),
                                       ("s1-B-kq", (1.0, 1.5, 2.0))])
def test_mode_b_heading_error_decays_at_k_q(long_runs, name, k_q):
    r = long_runs[name]
    d = r.diagnostics
    for i, kq in enumerate(k_q):
        eq = np.abs(d.e_q[0, :, i])
        win = (eq > 1e-6) & (eq < 0.5) & ~d.saturated[0, :, i]
        assert win.sum() > 100
        idx = np.flatnonzero(win)
        assert np.all(np.diff(idx) == 1), "the fit window must be one unsaturated stretch"
        slope = np.polyfit(r.t[idx], np.log(eq[idx]), 1)[0]
        rate = -slope
        # ZOH: ω is held over a step, so e_q(k+1) = (1 − k_q dt) e_q(k) exactly on S1
        discrete = -math.log(1.0 - kq * DT) / DT
        assert rate == pytest.approx(discrete, rel=1e-6), (i, rate, discrete)
        assert rate == pytest.approx(kq, rel=0.10), (i, rate, kq)


# ---------------------------------------------------------------------------------------
# 3. Lemma 1: V = ½Σ‖e_i‖² non-increasing after the heading transient (S1, mode B)

def test_lemma1_lyapunov_non_increasing_on_s1_mode_b(long_runs):
    r = long_runs["s1-B"]
    d = r.diagnostics
    V = 0.5 * (d.e[0] ** 2).sum(axis=(1, 2))
    k0 = np.argmax(np.abs(d.e_q[0]).max(axis=1) < 1e-6)  # end of the heading transient
    assert 0 < k0 < step_index(20.0)
    dV = np.diff(V[k0:])
    assert np.all(dV <= 1e-12 * V[k0:-1]), f"V rises by up to {(dV / V[k0:-1]).max():.3g}"
    assert V[-1] < 1e-2 * V[k0]
    # the metric sees the same V (true poses = measured, no noise) and never a rise
    m = r.metrics[0]
    assert m["lyapunov_final"] == pytest.approx(V[-1], rel=1e-12)
    assert m["lyapunov_rise_fraction"] == 0.0


# ---------------------------------------------------------------------------------------
# 4. S5 straight line: ω_d = 0 freezes the lateral error in mode B; mode A closes e_c

def lateral_errors(r) -> np.ndarray:
    d = r.diagnostics
    u = d.rdot_d[0] / np.linalg.norm(d.rdot_d[0], axis=-1, keepdims=True)  # travel direction
    e = d.e[0]
    return e[..., 0] * u[..., 1] - e[..., 1] * u[..., 0]  # (T, n) component ⟂ to travel


def test_s5_straight_line_mode_b_keeps_lateral_error(long_runs):
    r = long_runs["s5-B"]
    lat = lateral_errors(r)
    assert np.all(np.abs(lat[-1]) > 0.05), f"lateral errors at 150 s: {lat[-1]}"
    # frozen: nothing acts on e_p when ω_d = 0 (51)
    np.testing.assert_allclose(lat[-1], lat[step_index(100.0)], atol=1e-3)
    assert r.metrics[0]["converged"] == 0.0
    assert np.abs(r.diagnostics.e_c[0, -1][POS]).max() > 0.05


def test_s5_straight_line_mode_a_closes_cluster_errors(long_runs):
    r = long_runs["s5-A"]
    last = final_window(r)
    ec = np.abs(r.diagnostics.e_c[0][last][:, POS])
    assert ec.max() < 1e-2
    m = r.metrics[0]
    assert m["centroid_final"] < 1e-2 and m["shape_final"] < 1e-2
    assert m["orientation_final"] < 1e-2


# ---------------------------------------------------------------------------------------
# 5. recovery from a kick (S6) and from a blocked robot

RECOVERY_GROUPS = ("tracking", "centroid", "shape")


@pytest.fixture(scope="module")
def recovery_runs():
    """S6 (kick at 60 s) and blocked (robot 2 held on [60, 70] s), modes A and B, at their
    shipped durations."""
    out = {}
    for name in ("s6", "blocked"):
        res = simulate([sc(name), sc(name, controller__mode="B")])
        out[name, "A"], out[name, "B"] = res.run(0), res.run(1)
    return out


@pytest.mark.parametrize("mode", ["A", "B"])
@pytest.mark.parametrize("name, t_end", [("s6", 60.0), ("blocked", 70.0)])
def test_recovery_after_disturbance(recovery_runs, name, t_end, mode):
    r = recovery_runs[name, mode]
    m = r.metrics[0]
    for g in RECOVERY_GROUPS:
        st = m[f"{g}_settling_time"]
        assert math.isfinite(st) and t_end < st < r.t[-1], (g, st)
        assert m[f"{g}_final"] < 0.02, (g, m[f"{g}_final"])
    assert m["tracking_max"] > 0.15  # the disturbance is seen
    assert m["converged"] == 1.0
    # errors were below 2 cm before the disturbance hit, at least for the centroid
    sig = recomputed_signals(r)
    k0 = step_index(60.0)
    assert sig["centroid"][k0 - 50:k0].max() < 0.02
    assert sig["centroid"][k0:].max() > 0.02


# ---------------------------------------------------------------------------------------
# 6. clockwise far start: signed β converges; unsigned β is refused

def test_far_start_clockwise_converges_with_signed_beta(long_runs):
    r = long_runs["far-start"]
    assert cluster_forward(r.poses[0, 0])[8] < 0  # starts clockwise
    assert cluster_forward(r.poses[0, -1])[8] > 0  # ends in the desired CCW triangle
    m = r.metrics[0]
    assert m["converged"] == 1.0
    last = final_window(r)
    assert np.abs(r.diagnostics.e_c[0][last][:, POS]).max() < 1e-2


def test_far_start_unsigned_beta_is_refused():
    """A clockwise start with the paper's unsigned β is refused by the scenario layer, by
    every route that builds a Scenario (a Scenario is frozen and validated when built, and
    again by dataclasses.replace), so simulate() never receives one."""
    base = load_scenario("far-start")
    assert cluster_forward(base.initial_poses())[8] < 0  # the start is clockwise
    with pytest.raises(ScenarioError, match="refuses a clockwise start") as info:
        with_overrides(base, {"controller.signed_beta": False})
    assert info.value.field == "controller.signed_beta"
    with pytest.raises(ScenarioError, match="refuses a clockwise start"):
        dataclasses.replace(base, controller=dataclasses.replace(base.controller,
                                                                 signed_beta=False))
    with pytest.raises(ScenarioError, match="refuses a clockwise start"):
        scenario_from_dict({**scenario_to_dict(base),
                            "controller": {**scenario_to_dict(base)["controller"],
                                           "signed_beta": False}})
    # the same robots in counter-clockwise order are accepted with unsigned β
    poses = base.initial_poses()[[0, 2, 1]]
    ccw = with_overrides(base, {"robots.initial_poses": poses.tolist(),
                                "controller.signed_beta": False})
    assert cluster_forward(ccw.initial_poses(), signed_beta=False)[8] > 0


# ---------------------------------------------------------------------------------------
# 7. β̄ = μ̄ = −0.6: inside the paper's interval (70), S_G indefinite ⇒ divergence

@pytest.mark.parametrize("name, growth", [("indefinite-A", 3.0), ("indefinite-B", 10.0)])
def test_indefinite_sync_matrix_diverges(long_runs, name, growth):
    """Mode B diverges outright; in mode A the reference leash (anti-windup, 0.3 m) caps
    each robot's tracking error, which grows onto the leash and stays there."""
    r = long_runs[name]
    m = r.metrics[0]
    assert m["converged"] == 0.0
    e = np.linalg.norm(r.diagnostics.e[0], axis=-1).max(axis=-1)
    assert e[-1] > growth * e[step_index(30.0)], (e[step_index(30.0)], e[-1])
    assert m["tracking_final"] > 0.25
    if name.endswith("B"):
        assert m["diverged"] == 1.0 and m["tracking_final"] > 5.0


def test_indefinite_sync_matrix_is_rejected_by_certify_gains():
    s = sc("s1", controller__mu_bar=-0.6, controller__beta_bar=-0.6)
    cert = certify_gains(s.gains(), n=3, L=s.controller.L)
    assert cert.verdict is False
    assert cert.paper_interval_admits_unstable is True
    assert cert.in_paper_interval is True
    assert cert.S_G_eigenvalues[0] < 0


# ---------------------------------------------------------------------------------------
# 8. reproducibility

REPRO_BASE = {"duration": 30.0, "sensing.latency": 0.031, "sensing.dropout": 0.05,
              "actuation.motor_lag": 0.05, "actuation.command_delay": 0.04}
REPRO_VARIANTS = [
    {},
    {"controller.mode": "B", "controller.k": 0.7, "actuation.motor_lag": 0.1},
    {"controller.mode": "C", "controller.mu_bar": 0.0, "controller.beta_bar": 0.1},
    {"controller.mode": "classic", "controller.k_q": [1.0, 2.0, 3.0]},
    {"controller.K": 0.5, "sensing.position_noise": 0.005, "actuation.motor_lag": 0.02},
]
REPRO_SEEDS = [11, 12, 13, 14, 15]


@pytest.fixture(scope="module")
def repro():
    noisy = load_scenario("noisy-mocap")
    runs = [with_overrides(noisy, {**REPRO_BASE, **v}) for v in REPRO_VARIANTS]
    return runs, simulate(runs, REPRO_SEEDS)


def test_same_seed_same_result(repro):
    runs, ref = repro
    again = simulate(runs, REPRO_SEEDS)
    assert results_equal(ref, again)
    assert np.array_equal(ref.seeds, REPRO_SEEDS)


def test_different_seed_different_noise(repro):
    runs, ref = repro
    other = simulate(runs, [s + 100 for s in REPRO_SEEDS])
    for b in range(len(runs)):
        noise_a = ref.measured[b] - ref.poses[b]
        noise_b = other.measured[b] - other.poses[b]
        assert not np.array_equal(noise_a, noise_b)
        assert np.abs(ref.measured[b] - other.measured[b]).max() > 1e-3


def test_seed_is_irrelevant_without_noise_or_dropout():
    s = sc("s1", duration=5.0)
    assert results_equal(simulate([s, s], [0, 0]).run(0), simulate([s, s], [1, 2]).run(1))


def test_batch_equals_single_runs(repro):
    runs, ref = repro
    for b, (s, seed) in enumerate(zip(runs, REPRO_SEEDS, strict=True)):
        single = simulate(s, [seed])
        assert results_equal(single, ref.run(b)), f"run {b} ({s.controller.mode})"


def test_parallel_equals_serial(repro):
    runs, ref = repro
    assert results_equal(simulate(runs, REPRO_SEEDS, parallel=True), ref)


def test_chunked_advance_equals_one_chunk(repro):
    runs, ref = repro
    assert results_equal(simulate(runs, REPRO_SEEDS, chunk_steps=7), ref)
    assert results_equal(simulate(runs, REPRO_SEEDS, chunk_steps=10**6), ref)


def test_record_false_gives_the_same_metrics(repro):
    runs, ref = repro
    lean = simulate(runs, REPRO_SEEDS, record=False)
    assert lean.poses is None and lean.measured is None and lean.diagnostics is None
    assert all(metrics_equal(a, b) for a, b in zip(lean.metrics, ref.metrics, strict=True))
    table = ref.metrics_table()
    assert list(table["seed"]) == REPRO_SEEDS and len(table) == len(runs)


def test_batch_composition_does_not_change_a_run():
    blk = sc("blocked", duration=80.0, disturbances__0__start=60.01,
             disturbances__0__end=70.01)
    lagged = sc("s1", duration=80.0, actuation__motor_lag=0.1)
    alone = simulate(blk)
    mixed = simulate([blk, lagged]).run(0)
    assert results_equal(alone, mixed), (
        f"max pose difference {np.abs(alone.poses - mixed.poses).max():.3g} m")


# ---------------------------------------------------------------------------------------
# 9. sensing model

SENSING = {
    "lat-3steps": {"sensing.latency": 0.06},
    "lat-2.5steps": {"sensing.latency": 0.05},
    "lat-200Hz": {"sensing.latency": 0.013, "sensing.capture_rate_hz": 200.0},
    "capture-10Hz": {"sensing.capture_rate_hz": 10.0},
    "dropout": {"sensing.dropout": 0.5},
    "noise": {"sensing.position_noise": 0.01, "sensing.heading_noise": 0.02},
}


@pytest.fixture(scope="module")
def sensing_runs():
    names = list(SENSING)
    runs = [with_overrides(load_scenario("s1"), {"duration": 20.0, **SENSING[n]})
            for n in names]
    res = simulate(runs, seeds=list(range(len(runs))))
    return {n: res.run(i) for i, n in enumerate(names)}


def expected_measurement(r, latency: float, capture_period: float) -> np.ndarray:
    """The true pose at the newest capture instant τ_j = j·T_c ≤ t_k − L, from the recorded
    poses and commands (exact unicycle arc from the control instant before τ_j)."""
    P, d = r.poses[0], r.diagnostics
    out = np.empty_like(P)
    for k, tk in enumerate(r.t):
        avail = tk - latency
        if avail < -1e-9:
            out[k] = P[0]  # no sample yet: the start pose
            continue
        tau = math.floor(avail / capture_period + 1e-9) * capture_period
        kk = math.floor(tau / DT + 1e-9)
        dtau = tau - kk * DT
        out[k] = P[kk] if dtau < 1e-12 else unicycle_step(P[kk], command(d, kk), dtau)
    return out


def test_latency_multiple_of_the_period_is_a_pure_shift(sensing_runs):
    r = sensing_runs["lat-3steps"]
    P, meas = r.poses[0], r.measured[0]
    assert np.array_equal(meas[3:], P[:-3])
    assert np.array_equal(meas[:3], np.broadcast_to(P[0], meas[:3].shape))


@pytest.mark.parametrize("name, latency, capture", [
    ("lat-3steps", 0.06, DT), ("lat-2.5steps", 0.05, DT), ("lat-200Hz", 0.013, 0.005),
    ("capture-10Hz", 0.0, 0.1)])
def test_measurement_is_the_true_pose_at_the_newest_available_sample(sensing_runs, name,
                                                                     latency, capture):
    r = sensing_runs[name]
    exp = expected_measurement(r, latency, capture)
    assert pose_residual(r.measured[0], exp) < 1e-12


def test_latency_between_samples_interpolates_along_the_arc(sensing_runs):
    """L = 13 ms with 200 Hz capture: each sample lies 5 ms after the previous control
    instant, strictly between the two recorded true poses."""
    r = sensing_runs["lat-200Hz"]
    P, meas = r.poses[0], r.measured[0]
    k = np.arange(5, len(r.t))
    a, b, m = P[k - 1, :, :2], P[k, :, :2], meas[k, :, :2]
    seg = b - a
    s = ((m - a) * seg).sum(-1) / (seg * seg).sum(-1)
    np.testing.assert_allclose(s, 0.25, atol=2e-3)  # 5 ms of a 20 ms step
    assert not np.any(np.all(meas[k] == P[k - 1], axis=-1))


def test_capture_rate_10hz_holds_each_sample_for_5_control_steps(sensing_runs):
    r = sensing_runs["capture-10Hz"]
    P, meas = r.poses[0], r.measured[0]
    k = np.arange(len(r.t))
    assert pose_residual(meas, P[5 * (k // 5)]) < 1e-12
    changed = np.any(meas[1:] != meas[:-1], axis=(1, 2))
    assert np.array_equal(np.flatnonzero(changed) + 1, k[5::5])


def test_dropout_holds_the_last_sample(sensing_runs):
    r = sensing_runs["dropout"]
    P, meas = r.poses[0], r.measured[0]
    fresh = np.all(meas == P, axis=-1)  # (T, n): sample received this step
    held = np.all(meas[1:] == meas[:-1], axis=-1)
    assert np.all(fresh[1:] | held), "a measurement is neither fresh nor held"
    assert not np.any(fresh[1:] & held)  # the robots move every step
    frac = 1.0 - fresh[1:].mean()
    assert frac == pytest.approx(0.5, abs=0.05)
    for i in range(P.shape[1]):  # dropouts are independent per robot
        assert 1.0 - fresh[1:, i].mean() == pytest.approx(0.5, abs=0.05)
    assert not np.array_equal(fresh[:, 0], fresh[:, 1])


def test_position_and_heading_noise_statistics(sensing_runs):
    r = sensing_runs["noise"]
    err = r.measured[0] - r.poses[0]
    pos = err[..., :2].ravel()
    head = wrap_angle(err[..., 2]).ravel()
    assert pos.std() == pytest.approx(0.01, rel=0.10)
    assert abs(pos.mean()) < 5e-4
    assert head.std() == pytest.approx(0.02, rel=0.10)
    assert abs(head.mean()) < 1e-3
    # x and y noise are independent
    assert abs(np.corrcoef(err[..., 0].ravel(), err[..., 1].ravel())[0, 1]) < 0.05


# ---------------------------------------------------------------------------------------
# 10. actuation model

@pytest.fixture(scope="module")
def actuation_runs():
    runs = {
        "delay": sc("s1", duration=10.0, actuation__command_delay=0.06),
        "limits": sc("far-start", duration=10.0, controller__saturation="none"),
        "no-limits": sc("far-start", duration=10.0, controller__saturation="none",
                        actuation__limits=False),
    }
    res = simulate(list(runs.values()))
    return {n: res.run(i) for i, n in enumerate(runs)}


def test_command_delay_of_3_steps(actuation_runs):
    r = actuation_runs["delay"]
    assert compile_batch(r.scenarios).delay[0] == 3
    P, d = r.poses[0], r.diagnostics
    assert np.array_equal(P[1:4], np.broadcast_to(P[0], P[1:4].shape))  # nothing applied yet

    def residual(lag):
        k = np.arange(lag, len(r.t) - 1)
        pred = unicycle_step(P[k], command(d, k - lag), DT)
        return pose_residual(P[k + 1], pred)

    assert residual(3) < 1e-12
    assert residual(2) > 1e-7 and residual(4) > 1e-7


def test_wheel_speed_limits_hold_in_the_plant(actuation_runs):
    r = actuation_runs["limits"]
    cmd = r.diagnostics.wheels[0][:-1]  # (T-1, n, 2) commanded (ω_R, ω_L), unsaturated
    over = np.abs(cmd) > 1.05 * WMAX  # the controller asks for more than the robot has
    assert over.sum() >= 10
    v, w = realised_body_speeds(r.poses[0], DT)
    real = np.stack([(v + 0.5 * BURGER.wheel_separation * w) / BURGER.wheel_radius,
                     (v - 0.5 * BURGER.wheel_separation * w) / BURGER.wheel_radius], -1)
    assert np.abs(real).max() <= WMAX * (1 + 1e-9)
    np.testing.assert_allclose(real, np.clip(cmd, -WMAX, WMAX), atol=1e-8)


def test_without_limits_the_plant_follows_the_raw_commands(actuation_runs):
    r = actuation_runs["no-limits"]
    d = r.diagnostics
    v, w = realised_body_speeds(r.poses[0], DT)
    assert (np.abs(d.wheels[0]) > 1.05 * WMAX).sum() >= 10
    np.testing.assert_allclose(v, d.v[0][:-1], atol=1e-9)
    np.testing.assert_allclose(w, d.omega[0][:-1], atol=1e-9)


def test_motor_lag_time_constant():
    tau = 0.2
    # S5 with every robot 2 m behind its place, on its path and heading: mode B commands
    # (v_max, 0) for 4 s, a step from rest
    s = sc("s5", duration=6.0, controller__mode="B", actuation__motor_lag=tau,
           robots__initial_offset=[[-2.0, 0.0, 0.0]] * 3)
    r = simulate(s)
    d = r.diagnostics
    win = r.t[:-1] < 5 * tau
    np.testing.assert_allclose(d.v[0][:-1][win], BURGER.v_max, rtol=1e-12)
    assert np.abs(d.omega[0][:-1][win]).max() < 1e-12
    v, _ = realised_body_speeds(r.poses[0], DT)
    for i in range(3):
        gap = BURGER.v_max - v[win, i]
        assert np.all(gap > 0)
        fitted = -1.0 / np.polyfit(r.t[:-1][win], np.log(gap), 1)[0]
        assert fitted == pytest.approx(tau, rel=0.10)
        assert fitted == pytest.approx(tau, rel=1e-6)  # exact first-order lag
    # without the lag the speed jumps to v_max in the first step
    r0 = simulate(sc("s5", duration=1.0, controller__mode="B",
                     robots__initial_offset=[[-2.0, 0.0, 0.0]] * 3))
    v0, _ = realised_body_speeds(r0.poses[0], DT)
    np.testing.assert_allclose(v0[:10], BURGER.v_max, rtol=1e-12)


def test_fractional_command_delay_is_refused_by_the_scenario():
    """Commands act at control instants: half a period of delay is refused when the scenario
    is built (it used to pass validation and fail only inside simulate)."""
    with pytest.raises(ScenarioError) as info:
        sc("s1", duration=1.0, actuation__command_delay=0.01)
    assert info.value.field == "actuation.command_delay"
    assert "multiple of the control period 0.02 s" in str(info.value)
    assert sc("s1", duration=1.0, actuation__command_delay=0.04).actuation.command_delay == 0.04


# ---------------------------------------------------------------------------------------
# 11. disturbances

KICK = {"type": "kick", "robot": 1, "time": 10.01, "dx": 0.1, "dy": -0.05, "dtheta": 0.3}
BLOCK = {"type": "block", "robot": 2, "start": 5.0, "end": 7.0}
SLIP = {"type": "slip", "robot": 3, "start": 12.0, "end": 14.0, "wheel": "right",
        "factor": 0.0}
DRIFT = {"type": "velocity", "robot": 1, "start": 15.0, "end": 16.0, "vx": 0.05,
         "vy": -0.03, "omega": 0.2}


@pytest.fixture(scope="module")
def disturbed_pair():
    """The four disturbances on S1, sensed at once (run 0) and with a 10 ms latency at
    100 Hz capture (run 1: every sample is taken halfway through the previous step)."""
    base = sc("s1", duration=20.0, disturbances=[KICK, BLOCK, SLIP, DRIFT])
    late = with_overrides(base, {"sensing.latency": 0.01, "sensing.capture_rate_hz": 100.0})
    res = simulate([base, late])
    return res.run(0), res.run(1)


@pytest.fixture(scope="module")
def disturbed(disturbed_pair):
    return disturbed_pair[0]


def plant_prediction(r, k):
    """Poses at step k + 1 predicted from step k and its (undelayed) commands."""
    d = r.diagnostics
    return unicycle_step(r.poses[0, k], command(d, k), DT)


def test_kick_displaces_the_true_pose_exactly(disturbed):
    r = disturbed
    k = step_index(10.02)  # the first control instant at or after 10.01 s
    jump = r.poses[0, k] - plant_prediction(r, k - 1)
    jump[:, 2] = wrap_angle(jump[:, 2])
    np.testing.assert_allclose(jump[0], [KICK["dx"], KICK["dy"], KICK["dtheta"]], atol=1e-12)
    np.testing.assert_allclose(jump[1:], 0.0, atol=1e-12)
    assert pose_residual(r.poses[0, k - 1], plant_prediction(r, k - 2)) < 1e-12  # not before
    assert pose_residual(r.measured[0, k], r.poses[0, k]) == 0.0  # sensed at once


def test_blocked_robot_is_still_on_its_interval(disturbed):
    r = disturbed
    k0, k1 = step_index(BLOCK["start"]), step_index(BLOCK["end"])
    P = r.poses[0, :, 1]
    assert np.array_equal(P[k0:k1 + 1], np.broadcast_to(P[k0], P[k0:k1 + 1].shape))
    assert not np.array_equal(P[k0 - 1], P[k0])
    assert not np.array_equal(P[k1 + 1], P[k1])
    assert r.diagnostics.v[0, k0:k1, 1].max() > 0.05  # commanded to move all along


def test_stalled_right_wheel_pivots_about_it(disturbed):
    r = disturbed
    k0, k1 = step_index(SLIP["start"]), step_index(SLIP["end"])
    x, y, q = (r.poses[0, k0:k1 + 1, 2, j] for j in range(3))
    half = 0.5 * BURGER.wheel_separation
    right_wheel = np.column_stack([x + half * np.sin(q), y - half * np.cos(q)])
    np.testing.assert_allclose(right_wheel, np.broadcast_to(right_wheel[0], right_wheel.shape),
                               atol=1e-12)
    turned = np.abs(wrap_angle(q[-1] - q[0]))
    assert turned > 0.05
    # the free (left) wheel rolls at its commanded speed: radius b about the right wheel
    v, w = realised_body_speeds(r.poses[0, k0:k1 + 1, 2:3], DT)
    wl = r.diagnostics.wheels[0, k0:k1, 2, 1]
    np.testing.assert_allclose(v[:, 0], 0.5 * BURGER.wheel_radius * wl, atol=1e-9)
    np.testing.assert_allclose(w[:, 0], -BURGER.wheel_radius * wl / BURGER.wheel_separation,
                               atol=1e-9)


def test_velocity_disturbance_adds_a_world_frame_drift(disturbed):
    r = disturbed
    k0, k1 = step_index(DRIFT["start"]), step_index(DRIFT["end"])
    k = np.arange(k0, k1)
    pred = unicycle_step(r.poses[0, k], command(r.diagnostics, k), DT)
    drift = r.poses[0, k + 1] - pred
    drift[..., 2] = wrap_angle(drift[..., 2])
    np.testing.assert_allclose(drift[:, 0],
                               np.broadcast_to(np.array([DRIFT["vx"], DRIFT["vy"],
                                                         DRIFT["omega"]]) * DT, (len(k), 3)),
                               atol=1e-12)
    np.testing.assert_allclose(drift[:, 1:], 0.0, atol=1e-12)
    after = pose_residual(r.poses[0, k1 + 1], plant_prediction(r, k1))
    assert after < 1e-12


def test_late_samples_see_each_disturbance_at_their_own_instant(disturbed_pair):
    """With 10 ms latency the sample used at t_k is the true pose at t_k − 10 ms, rebuilt
    from the plant's substep history, disturbances included."""
    r = disturbed_pair[1]
    P, Z, d = r.poses[0], r.measured[0], r.diagnostics

    def half_step(k):  # true pose at t_k − 10 ms from the pose and command of step k − 1
        return unicycle_step(P[k - 1], command(d, k - 1), 0.01)

    # kick (applied at 10.02 s): the sample from 10.01 s predates it, the next one has it
    k = step_index(10.02)
    assert pose_residual(Z[k, 0], half_step(k)[0]) < 1e-12
    assert pose_residual(Z[k + 1, 0], half_step(k + 1)[0]) < 1e-12
    assert abs(Z[k + 1, 0, 0] - Z[k, 0, 0] - KICK["dx"]) < 0.01
    # blocked robot 2: samples from inside [5, 7] s are all its pose at 5 s
    k0, k1 = step_index(BLOCK["start"]), step_index(BLOCK["end"])
    assert np.array_equal(Z[k0 + 1:k1 + 1, 1], np.broadcast_to(P[k0, 1], (k1 - k0, 3)))
    assert not np.array_equal(Z[k0, 1], P[k0, 1])
    # stalled right wheel of robot 3: the sampled poses pivot about the same wheel point
    k0, k1 = step_index(SLIP["start"]), step_index(SLIP["end"])
    half = 0.5 * BURGER.wheel_separation
    x, y, q = (Z[k0 + 1:k1 + 1, 2, j] for j in range(3))
    wheel = np.column_stack([x + half * np.sin(q), y - half * np.cos(q)])
    x0, y0, q0 = P[k0, 2]
    np.testing.assert_allclose(wheel, np.broadcast_to([x0 + half * math.sin(q0),
                                                       y0 - half * math.cos(q0)], wheel.shape),
                               atol=1e-12)
    # drift of robot 1 on [15, 16) s: half a step of arc plus half a step of drift
    k0, k1 = step_index(DRIFT["start"]), step_index(DRIFT["end"])
    drift = np.array([DRIFT["vx"], DRIFT["vy"], DRIFT["omega"]]) * 0.01
    for k in range(k0 + 1, k1 + 1):
        want = half_step(k)[0] + drift
        assert pose_residual(Z[k, 0], want) < 1e-12, k


# ---------------------------------------------------------------------------------------
# 12. metrics recomputed from the recorded true poses

def recomputed_signals(r) -> dict[str, np.ndarray]:
    """The six metric signals of run 0, from the true poses and the recorded references."""
    s = r.scenarios[0]
    P, d = r.poses[0], r.diagnostics
    c = cluster_forward(P)  # (T, 9) from true poses, signed β
    cd = d.c_d[0]
    ec = cd[:, POS] - c[:, POS]
    ec[:, [2, 5]] = wrap_angle(ec[:, [2, 5]])
    e = d.r_d[0] - P[..., :2]
    S = s.gains().sync_matrix(3)
    delta = np.einsum("ij,tjk->tik", S, e) / 3
    return {
        "tracking": np.sqrt((e ** 2).sum(axis=(1, 2))),
        "centroid": np.hypot(ec[:, 0], ec[:, 1]),
        "orientation": np.abs(ec[:, 2]),
        "shape": np.linalg.norm(ec[:, 3:], axis=1),
        "heading": np.abs(wrap_angle(d.q_d[0] - P[..., 2])).max(axis=1),
        "sync": np.sqrt((delta ** 2).sum(axis=(1, 2))),
        "V": 0.5 * (e ** 2).sum(axis=(1, 2)),
    }


def test_metrics_match_signals_from_true_poses(long_runs):
    r = long_runs["noisy"]  # noisy, late, dropped measurements: metrics must use true poses
    m = r.metrics[0]
    sig = recomputed_signals(r)
    dt, T = r.dt, len(r.t)
    duration = T * dt  # the RMS divides the ISE's T samples by the T·dt they cover
    for g, thr in zip(M.GROUPS, M.THRESHOLDS, strict=True):
        s = sig[g]
        assert m[f"{g}_iae"] == pytest.approx(np.abs(s).sum() * dt, rel=1e-9), g
        assert m[f"{g}_ise"] == pytest.approx((s ** 2).sum() * dt, rel=1e-9), g
        assert m[f"{g}_rms"] == pytest.approx(math.sqrt((s ** 2).sum() * dt / duration),
                                              rel=1e-9), g
        assert m[f"{g}_max"] == pytest.approx(s.max(), rel=1e-9), g
        assert m[f"{g}_final"] == pytest.approx(s[-1], rel=1e-9, abs=1e-15), g
        above = np.flatnonzero(s >= thr)
        if s[-1] >= thr:
            assert math.isnan(m[f"{g}_settling_time"]), g
        else:
            want = 0.0 if above.size == 0 else r.t[above[-1]] + dt
            assert m[f"{g}_settling_time"] == pytest.approx(want, abs=1e-9), g
    # the centroid metric is not the measured one
    cm = cluster_forward(r.measured[0])
    meas_iae = np.hypot(*(r.diagnostics.c_d[0][:, :2] - cm[:, :2]).T).sum() * dt
    assert abs(meas_iae - m["centroid_iae"]) > 1e-4 * m["centroid_iae"]
    V = sig["V"]
    rises = np.count_nonzero(V[1:] > V[:-1] * (1 + 1e-12) + 1e-300)
    assert m["lyapunov_rise_fraction"] == pytest.approx(rises / (T - 1), abs=1e-12)
    assert 0.0 <= m["lyapunov_rise_fraction"] <= 1.0
    assert m["lyapunov_max"] == pytest.approx(V.max(), rel=1e-9)
    assert m["lyapunov_final"] == pytest.approx(V[-1], rel=1e-9)
    sat = r.diagnostics.saturated[0].any(axis=1)
    assert m["saturation_time"] == pytest.approx(sat.sum() * dt, abs=1e-9)
    assert m["peak_wheel_speed_commanded"] == pytest.approx(np.abs(r.diagnostics.wheels[0]).max())
    assert m["converged"] == 1.0  # 2 mm noise: still within every threshold


@pytest.mark.parametrize("name", list(LONG))
def test_metric_ranges(long_runs, name):
    m = long_runs[name].metrics[0]
    assert set(m) == set(M.metric_names())
    assert 0.0 <= m["lyapunov_rise_fraction"] <= 1.0
    assert m["converged"] in (0.0, 1.0) and m["diverged"] in (0.0, 1.0)
    assert not (m["converged"] and m["diverged"])
    for g in M.GROUPS:
        st = m[f"{g}_settling_time"]
        assert math.isnan(st) or 0.0 <= st <= 150.0 + DT
        assert 0.0 <= m[f"{g}_final"] <= m[f"{g}_max"]


def test_run_slices_the_batch(long_runs):
    r = long_runs["s3"]
    assert r.n_runs == 1 and r.n_robots == 3 and r.dt == DT
    assert r.poses.shape == (1, len(r.t), 3, 3) and r.diagnostics.e_c.shape == (1, len(r.t), 9)
    with pytest.raises(RangeError, match="index"):
        r.run(1)


# ---------------------------------------------------------------------------------------
# 13. bad input

def test_empty_batch_is_refused():
    with pytest.raises(RangeError):
        simulate([])


def test_mixed_durations_are_refused():
    a, b = sc("s1", duration=2.0), sc("s1", duration=3.0)
    with pytest.raises(RangeError, match="duration"):
        simulate([a, b])


def test_mixed_robot_counts_and_rates_are_refused():
    with pytest.raises(RangeError, match="robot count"):
        simulate([sc("s1"), sc("pair")])
    with pytest.raises(RangeError, match="rate"):
        simulate([sc("s1", duration=2.0), sc("s1", duration=2.0, controller__rate_hz=100.0)])


@pytest.mark.parametrize("seeds", [[1], [1, 2, 3], []])
def test_wrong_number_of_seeds_is_refused(seeds):
    s = sc("s1", duration=1.0)
    with pytest.raises(RangeError, match="seeds"):
        simulate([s, s], seeds)


def test_negative_seed_is_a_range_error():
    with pytest.raises(RangeError, match="seeds"):
        simulate(sc("s1", duration=1.0), [-1])
