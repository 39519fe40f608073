"""Controllers: the closed-loop error equations (44)–(46), Δ = S_G e / n, modes, baselines."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import clustersync.controllers as C
from clustersync.errors import RangeError, ShapeError
from clustersync.gains import Gains
from clustersync.kinematics import (
    POSITION_INDEX,
    cluster_error,
    cluster_forward,
    cluster_inverse,
    cluster_jacobian_inverse,
)
from clustersync.robots import unicycle_step

from conftest import triangle_cluster

W = 2 * math.pi / 60.0  # S1: circle of radius 0.8 m, period 60 s
SHAPE = (0.5, 0.5, math.pi / 3)


def circle_jets(t, radius=0.8, w=W, theta_rate=0.0, n=3):
    """Desired position-cluster jets (3, m) of a circle (S1; S2 with theta_rate)."""
    m = 6 if n == 3 else 4
    cd = np.zeros((3, m))
    cd[0, :3] = radius * math.cos(w * t), radius * math.sin(w * t), theta_rate * t
    cd[1, :3] = -radius * w * math.sin(w * t), radius * w * math.cos(w * t), theta_rate
    cd[2, :2] = -radius * w * w * math.cos(w * t), -radius * w * w * math.sin(w * t)
    cd[0, 3:] = SHAPE if n == 3 else (0.3,)
    return cd


def start_poses(n=3):
    c = [0.8, 0.0, 0.0, 0, 0, 0, *SHAPE] if n == 3 else [0.8, 0.0, 0.0, 0, 0, 0.3]
    P = cluster_inverse(np.array(c))
    P[:, 0] += [0.1, -0.15, 0.2][:n]
    P[:, 1] += [0.15, 0.1, -0.1][:n]
    P[:, 2] += 0.4
    return P


def simulate(cfg, jets=circle_jets, T=150.0, P=None, record=None):
    """Closed loop through the public step API and the exact unicycle plant."""
    P = start_poses(cfg.n) if P is None else P
    state = C.controller_init(P, cfg)
    for k in range(round(T / cfg.dt)):
        r = C.controller_step(P, jets(k * cfg.dt), state, cfg)
        if record is not None:
            record.append(r.diagnostics)
        state = r.state
        P = unicycle_step(P, r.commands, cfg.dt)
    return P, r.diagnostics


@given(triangle_cluster(clockwise=False), st.integers(0, 2**31 - 1))
def test_inner_law_gives_closed_loop_error_equations(c, seed):
    """(44)–(46): ė_x = −kΔxC² − kΔySC − r_x, ė_y = −kΔyS² − kΔxCS − r_y, ė_q = −k_q e_q."""
    g = np.random.default_rng(seed)
    gains = Gains(k=g.uniform(0.2, 3), mu=g.uniform(0.5, 2), mu_bar=g.uniform(-0.4, 0.4),
                  beta_g=g.uniform(0.5, 2), beta_bar=g.uniform(-0.4, 0.4),
                  k_q=tuple(g.uniform(0.5, 3, 3)))
    cfg = C.ControllerConfig(mode="B", gains=gains, saturation="none")
    cp = c[list(POSITION_INDEX[3])]
    jets = np.stack([cp, g.normal(size=6) * 0.1, g.normal(size=6) * 0.1])
    P = cluster_inverse(c)
    P[:, :2] += g.normal(size=(3, 2)) * 0.2
    P[:, 2] = g.uniform(-math.pi, math.pi, 3)
    r = C.controller_step(P, jets, C.controller_init(P, cfg), cfg)
    d = r.diagnostics
    v, w = r.commands[:, 0], r.commands[:, 1]
    q = P[:, 2]
    Cq, Sq = np.cos(q), np.sin(q)
    xd, yd = d.rdot_d[:, 0], d.rdot_d[:, 1]
    # plant: ẋ = v cos q, ẏ = v sin q, q̇ = ω ⇒ ė = ṙ_d − ṙ
    ex_dot, ey_dot = xd - v * Cq, yd - v * Sq
    eq_dot = d.omega_d - w
    rx = yd * Sq * Cq - xd * Sq**2
    ry = xd * Sq * Cq - yd * Cq**2
    k = gains.k
    dx, dy = d.delta[:, 0], d.delta[:, 1]
    np.testing.assert_allclose(ex_dot, -k * dx * Cq**2 - k * dy * Sq * Cq - rx, atol=1e-12)
    np.testing.assert_allclose(ey_dot, -k * dy * Sq**2 - k * dx * Cq * Sq - ry, atol=1e-12)
    np.testing.assert_allclose(eq_dot, -np.array(gains.k_q) * d.e_q, atol=1e-12)
    # Δ = S_G e / n, x and y separately (31)
    np.testing.assert_allclose(d.delta, gains.sync_matrix(3) @ d.e / 3, atol=1e-15)
    np.testing.assert_allclose(d.e, d.r_d - P[:, :2], atol=1e-15)


def test_mode_b_references_are_the_ik_of_the_desired_cluster():
    cfg = C.ControllerConfig(mode="B")
    jets = circle_jets(7.0, theta_rate=-W)
    P = start_poses()
    d = C.controller_step(P, jets, C.controller_init(P, cfg), cfg).diagnostics
    full = np.zeros(9)
    full[list(POSITION_INDEX[3])] = jets[0]
    np.testing.assert_allclose(d.r_d, cluster_inverse(full)[:, :2], atol=1e-12)
    rates = np.zeros(9)
    rates[list(POSITION_INDEX[3])] = jets[1]
    rdot = (cluster_jacobian_inverse(full) @ rates).reshape(3, 3)[:, :2]
    np.testing.assert_allclose(d.rdot_d, rdot, atol=1e-12)
    np.testing.assert_allclose(d.q_d, np.arctan2(rdot[:, 1], rdot[:, 0]), atol=1e-12)


def test_mode_a_resolves_the_cluster_law_through_the_inverse_jacobian():
    cfg = C.ControllerConfig(mode="A", gains=Gains(K=(0.1, 0.12, 0.14, 0.16, 0.18, 0.2)))
    P = start_poses()
    jets = circle_jets(3.0)
    state = C.controller_init(P, cfg)
    r = C.controller_step(P, jets, state, cfg)
    d = r.diagnostics
    c = cluster_forward(P)
    full = np.zeros(9)
    full[list(POSITION_INDEX[3])] = jets[0]
    e_c = cluster_error(full, c)[list(POSITION_INDEX[3])]
    np.testing.assert_allclose(d.e_c[list(POSITION_INDEX[3])], e_c, atol=1e-12)
    u = np.zeros(9)
    u[list(POSITION_INDEX[3])] = jets[1] + np.array(cfg.gains.K) * e_c
    rdot = (cluster_jacobian_inverse(c) @ u).reshape(3, 3)[:, :2]
    assert not d.ref_clamped.any()
    np.testing.assert_allclose(d.rdot_d, rdot, atol=1e-12)
    # references start at the robots (e = 0) and integrate the reference velocity
    np.testing.assert_allclose(d.e, 0.0, atol=1e-15)
    np.testing.assert_allclose(r.state.references, P[:, :2] + rdot * cfg.dt, atol=1e-15)


def test_mode_a_reference_clamp():
    cfg = C.ControllerConfig(mode="A", gains=Gains(K=5.0))
    P = start_poses()
    jets = circle_jets(0.0)
    jets[0, 0] += 3.0  # 3 m away: ‖ṙ_r‖ would be ≈ 15 m/s
    d = C.controller_step(P, jets, C.controller_init(P, cfg), cfg).diagnostics
    speed = np.hypot(d.rdot_d[:, 0], d.rdot_d[:, 1])
    np.testing.assert_allclose(speed, 0.9 * cfg.robot.v_max)
    assert d.ref_clamped.all()


def test_mode_c_virtual_cluster_converges_at_rate_k():
    K = 0.5
    # no leash: the robots are held still on purpose, the virtual cluster must run free
    cfg = C.ControllerConfig(mode="C", gains=Gains(K=K), dt=0.01, reference_leash=0.0)
    P = start_poses()
    jets = np.zeros((3, 6))
    jets[0] = [0.1, 0.05, 0.05, 0.45, 0.55, 1.1]  # constant desired cluster near the start
    state = C.controller_init(P, cfg)
    errs = []
    for _ in range(600):  # robots held still: the virtual cluster alone must converge
        r = C.controller_step(P, jets, state, cfg)
        state = r.state
        vpos = state.references
        cv = cluster_forward(np.column_stack([vpos, np.zeros(3)]))
        errs.append(np.linalg.norm(jets[0] - cv[list(POSITION_INDEX[3])]))
    t = np.arange(1, 601) * cfg.dt
    rate = -np.polyfit(t[100:], np.log(errs[100:]), 1)[0]
    assert rate == pytest.approx(K, rel=0.05)


def test_classic_baseline_projects_reference_velocity_on_heading():
    cfg = C.ControllerConfig(mode="classic", saturation="none")
    P = start_poses()
    d = C.controller_step(P, circle_jets(2.0), C.controller_init(P, cfg), cfg).diagnostics
    proj = d.rdot_d[:, 0] * np.cos(P[:, 2]) + d.rdot_d[:, 1] * np.sin(P[:, 2])
    np.testing.assert_allclose(d.v, proj, atol=1e-15)
    assert np.all(d.e == 0) and np.all(d.delta == 0)


def test_uncoupled_baseline_has_no_cross_coupling():
    cfg = C.ControllerConfig(mode="B", gains=Gains().uncoupled())
    P = start_poses()
    d = C.controller_step(P, circle_jets(1.0), C.controller_init(P, cfg), cfg).diagnostics
    np.testing.assert_allclose(d.delta, d.e / 3, atol=1e-15)


@pytest.mark.slow
def test_batch_equals_per_sample():
    cfg = C.ControllerConfig(mode="A")
    g = np.random.default_rng(3)
    P = start_poses() + g.normal(size=(4, 2, 3, 3)) * 0.05
    state = C.controller_init(P, cfg)
    state = replace(state, references=state.references + g.normal(size=(4, 2, 3, 2)) * 0.05)
    jets = circle_jets(5.0)
    batch = C.controller_step(P, jets, state, cfg)
    assert batch.commands.shape == (4, 2, 3, 2) and batch.diagnostics.c.shape == (4, 2, 9)
    for idx in np.ndindex(4, 2):
        one = C.controller_step(P[idx], jets, state[idx], cfg)
        np.testing.assert_array_equal(batch.commands[idx], one.commands)
        for f in ("references", "heading", "omega", "heading_valid"):
            np.testing.assert_array_equal(getattr(batch.state[idx], f), getattr(one.state, f))
        for a, b in zip(batch.diagnostics, one.diagnostics, strict=True):
            np.testing.assert_array_equal(a[idx], b)


@pytest.mark.parametrize("mode", ["A", pytest.param("B", marks=pytest.mark.slow),
                                  pytest.param("C", marks=pytest.mark.slow)])  # ~0.7 s each
def test_closed_loop_converges_on_s1(mode):
    _, d = simulate(C.ControllerConfig(mode=mode))
    pos = list(POSITION_INDEX[3])
    assert np.abs(d.e).max() < 1e-2
    assert np.abs(d.e_c[pos]).max() < 1e-2
    assert np.abs(d.e_q).max() < 1e-3


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_classic_and_uncoupled_converge_on_s1():
    pos = list(POSITION_INDEX[3])
    for cfg in (C.ControllerConfig(mode="classic"),
                C.ControllerConfig(mode="A", gains=Gains().uncoupled())):
        _, d = simulate(cfg)
        assert np.abs(d.e_c[pos]).max() < 1e-2


@pytest.mark.slow  # a Python closed loop of 2 robots: ~0.9 s
def test_two_robot_controller_converges():
    _, d = simulate(C.ControllerConfig(mode="A", n=2), jets=lambda t: circle_jets(t, n=2))
    assert d.c.shape == (6,)
    assert np.abs(d.e_c[[0, 1, 2, 5]]).max() < 1e-2


def test_lemma1_lyapunov_non_increasing_after_heading_transient():
    """S1 in mode B: common heading ⇒ V = ½Σ|e|² of (52) never rises once e_q ≈ 0."""
    rec = []
    simulate(C.ControllerConfig(mode="B"), T=60.0, record=rec)
    eq = np.array([np.abs(d.e_q).max() for d in rec])
    V = np.array([0.5 * np.sum(d.e**2) for d in rec])
    after = np.argmax(eq < 1e-4)
    assert after > 0
    dV = np.diff(V[after:])
    assert dV.max() <= 1e-12 * V[after]
    assert V[-1] < 0.5 * V[after]


def test_commands_respect_limits_far_from_the_reference():
    cfg = C.ControllerConfig(mode="B", gains=Gains(k=5.0, k_q=10.0))
    P = start_poses()
    P[:, :2] -= 2.0
    d = C.controller_step(P, circle_jets(0.0), C.controller_init(P, cfg), cfg).diagnostics
    assert d.saturated.any()
    assert (np.abs(d.v) <= 0.22 + 1e-12).all() and (np.abs(d.omega) <= 2.84 + 1e-12).all()
    assert (np.abs(d.wheels) <= 0.22 / 0.033 + 1e-9).all()
    # curvature kept
    np.testing.assert_allclose(d.v * d.omega_raw, d.omega * d.v_raw, atol=1e-12)


def test_bad_input_is_named():
    cfg = C.ControllerConfig()
    P = start_poses()
    st0 = C.controller_init(P, cfg)
    with pytest.raises(ShapeError, match="poses"):
        C.controller_step(P[:2], circle_jets(0), st0, cfg)
    with pytest.raises(ShapeError, match="desired"):
        C.controller_step(P, np.zeros((3, 4)), st0, cfg)
    with pytest.raises(ShapeError, match="state"):
        C.controller_step(P, circle_jets(0), C.controller_init(start_poses(2),
                                                               C.ControllerConfig(n=2)), cfg)
    with pytest.raises(ShapeError, match="state"):
        C.controller_step(P, circle_jets(0), np.zeros(15), cfg)
    with pytest.raises(RangeError, match="finite"):
        C.controller_step(P, circle_jets(0) * np.nan, st0, cfg)
    with pytest.raises(RangeError, match="mode"):
        C.ControllerConfig(mode="D")
    with pytest.raises(RangeError, match="dt"):
        C.ControllerConfig(dt=0)
    with pytest.raises(RangeError, match="ref_speed_fraction"):
        C.ControllerConfig(ref_speed_fraction=1.5)
    with pytest.raises(ShapeError, match="k_q"):
        C.ControllerConfig(gains=Gains(k_q=(1.0, 2.0)))
    with pytest.raises(RangeError, match="k"):
        Gains(k=0.0)
    with pytest.raises(RangeError, match="K"):
        Gains(K=(0.3, -0.1, 0.3, 0.3, 0.3, 0.3))


def test_per_run_parameters_equal_separate_runs():
    cfgs = [C.ControllerConfig(mode=m, gains=Gains(mu_bar=mb, beta_bar=mb))
            for m, mb in (("A", -0.3), ("B", 0.0), ("C", 0.2), ("classic", -0.1))]
    P = np.stack([start_poses()] * 4)
    jets = circle_jets(4.0)
    state = C.controller_init(P, cfgs[0])
    batch = C.controller_step(P, jets, state, cfgs)
    for i, cfg in enumerate(cfgs):
        one = C.controller_step(P[i], jets, state[i], cfg)
        np.testing.assert_array_equal(batch.commands[i], one.commands)
    with pytest.raises(ShapeError, match="config"):
        C.controller_step(P[:3], jets, state[:3], cfgs)
    with pytest.raises(RangeError, match="same n, dt"):
        C.controller_step(P[:2], jets, state[:2], [cfgs[0], C.ControllerConfig(dt=0.01)])
    with pytest.raises(RangeError, match="same n, dt"):
        C.stack_params([cfgs[0], C.ControllerConfig(dt=0.01)])


@pytest.mark.parametrize("mode", ["A", "C"])
def test_reference_leash_bounds_windup_of_a_held_robot(mode):
    cfg = C.ControllerConfig(mode=mode, reference_leash=0.25)
    free = C.ControllerConfig(mode=mode, reference_leash=0.0)
    P = start_poses()
    far = []
    for c in (cfg, free):
        state = C.controller_init(P, c)
        jets = circle_jets(0.0)
        jets[0, 0] += 2.0  # the desired cluster is 2 m away and the robots never move
        for _ in range(500):
            state = C.controller_step(P, jets, state, c).state
        far.append(np.hypot(*(state.references - P[:, :2]).T).max())
    assert far[0] <= 0.25 + 1e-12
    assert far[1] > 1.0  # without the leash the references run away (windup)
    with pytest.raises(RangeError, match="reference_leash"):
        C.ControllerConfig(reference_leash=-1.0)
