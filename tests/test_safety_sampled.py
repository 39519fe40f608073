"""Sampled-data robustness of the safety filter (clustersync.safety, module notes "Sampled
data"): with the command held over the control period and the exact unicycle arc as the
plant, the margin holds at every control instant, not only to first order. The filter with
the continuous-time rows (dt = 0) loses it on the same runs, so the tests can fail."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import clustersync as cs
from clustersync import obstacles as O
from clustersync.robots import BURGER
from clustersync.safety import safety_filter

ELL, MARGIN, R, DT = 0.05, 0.05, BURGER.robot_radius, 0.02
NOISE = 1e-9  # m: float rounding of poses integrated over a few hundred steps
POST, POST_R = np.array([0.6, 0.45]), 0.15


def _arc(P, U, dt):
    """Exact ZOH arcs of every robot (the engine's plant), (..., n, 3)."""
    x, y, q = P[..., 0], P[..., 1], P[..., 2]
    v, w = U[..., 0], U[..., 1]
    half = 0.5 * w * dt
    s = v * dt * np.sinc(half / np.pi)
    return np.stack([x + s * np.cos(q + half), y + s * np.sin(q + half), q + w * dt], -1)


def _gaps(P):
    """Body gaps (m): each robot to the wall y = 0 and the post, and each pair, (B, k)."""
    wall = P[..., 1] - R
    post = np.linalg.norm(P[..., :2] - POST, axis=-1) - POST_R - R
    pair = np.linalg.norm(P[:, 0, :2] - P[:, 1, :2], axis=-1) - 2 * R
    return np.concatenate([wall, post, pair[:, None]], axis=1)


def _pressed_and_turning(seed, filter_dt, steps=250, B=1200):
    """B random two-robot runs in a corner between a wall and a post, their nominal
    commands driving into the obstacles and each other while turning at up to ω_max
    (the sign flipped at random): the smallest body gap below the margin over every
    control instant (m; negative = a violation)."""
    rng = np.random.default_rng(seed)
    table = np.vstack([O.wall_rows(0, (0.0, 0.0), (0.0, 1.0)),
                       O.circle_rows(1, tuple(POST), POST_R)])
    # starts just inside the safe set of the points ahead (wall, post, pair)
    P = np.zeros((B, 2, 3))
    P[:, 0] = np.column_stack([rng.uniform(0.2, 0.35, B), rng.uniform(0.215, 0.26, B),
                               rng.uniform(-np.pi, np.pi, B)])
    a = rng.uniform(-np.pi, np.pi, B)
    P[:, 1, :2] = P[:, 0, :2] + rng.uniform(0.38, 0.46, B)[:, None] * np.column_stack(
        [np.cos(a), np.abs(np.sin(a))])
    P[:, 1, 2] = rng.uniform(-np.pi, np.pi, B)
    z = P[..., :2] + ELL * np.stack([np.cos(P[..., 2]), np.sin(P[..., 2])], -1)
    ok = ((z[..., 1] >= R + ELL + MARGIN).all(1)
          & (np.linalg.norm(z - POST, axis=-1) >= POST_R + R + ELL + MARGIN).all(1)
          & (np.linalg.norm(z[:, 0] - z[:, 1], axis=-1) >= 2 * (R + ELL) + MARGIN))
    P = P[ok]
    worst = np.inf
    target = POST + np.array([-0.35, -0.4])  # a point inside the wall below the post
    for _ in range(steps):
        to = target - P[..., :2]
        heading = np.arctan2(to[..., 1], to[..., 0]) - P[..., 2]
        v = BURGER.v_max * np.cos(heading)  # drive into the corner
        w = BURGER.omega_max * rng.choice([-1.0, 1.0], v.shape)
        res = safety_filter(P, np.stack([v, w], -1), table, dt=filter_dt)
        P = _arc(P, res.commands, DT)
        worst = min(worst, float(_gaps(P).min()) - MARGIN)
    return worst, len(P)


@pytest.mark.parametrize("seed", [0, 1])
def test_robots_pressed_into_a_corner_while_turning_hard_keep_the_margin(seed):
    worst, runs = _pressed_and_turning(seed, DT)
    assert runs > 100
    assert worst >= -NOISE
    # the continuous-time rows (no sampled-data bound) lose the margin on the same runs
    loose, _ = _pressed_and_turning(seed, 0.0)
    assert loose < -1e-4


def test_the_monte_carlo_static_case_keeps_the_margin_at_every_control_instant():
    """Case 1531 of the Monte-Carlo's earlier single population (seed 0, n = 6, a static
    field): before the sampled-data bound two robots turning beside each other came 1.35 mm
    inside the pair distance."""
    s = cs.load_scenario(Path(__file__).parent / "data" / "static_turn.toml")
    m = cs.simulate(s, record=False, progress=False).metrics[0]
    assert m.infeasible_steps == 0 and m.collisions == 0 and m.clearance_violations == 0
    # the barrier holds exactly at every control instant: pair distance 2r + margin,
    # body clearance the margin, up to rounding
    assert m.min_pair_distance >= 2 * R + s.safety.margin - NOISE
    assert m.min_clearance >= s.safety.margin - NOISE


def test_the_bound_vanishes_at_rest_and_gamma_is_capped_at_the_rate():
    table = O.wall_rows(0, (0.0, 0.0), (0.0, 1.0))
    on = R + ELL + MARGIN  # the point ahead's distance to the wall on its barrier (h = 0)
    P = np.array([[0.0, on, 0.0]])  # along the wall, z on the barrier line
    # standing still stays feasible, and untouched: the bound is 0 at ż = 0
    res = safety_filter(P, np.zeros((1, 2)), table, dt=DT)
    assert not res.infeasible and np.array_equal(res.commands, np.zeros((1, 2)))
    # facing away at 1 rad and turning towards the wall in place, z on the barrier: the
    # first-order rows let the arc take z inside; the bound does not
    q = 1.0
    P = np.array([[0.0, on - ELL * np.sin(q), q]])
    nominal = np.array([[0.0, -BURGER.omega_max]])
    for dt, ok in ((DT, True), (0.0, False)):
        nxt = _arc(P, safety_filter(P, nominal, table, dt=dt).commands, DT)
        h = nxt[0, 1] + ELL * np.sin(nxt[0, 2]) - on
        assert (h >= -NOISE) if ok else (h < -2e-5), (dt, h)
    # γ above 1/Δt is capped there (h⁺ ≥ (1 − γΔt) h needs γΔt ≤ 1): 2 mm from the
    # barrier, heading at it at 0.2 m/s, the step ends on the barrier, not 2 mm past it
    P = np.array([[0.0, on + 0.002 + ELL, -np.pi / 2]])  # z = p − ℓ ŷ
    fast = safety_filter(P, np.array([[0.2, 0.0]]), table, dt=DT, gamma=100.0)
    capped = safety_filter(P, np.array([[0.2, 0.0]]), table, dt=DT, gamma=1 / DT)
    np.testing.assert_array_equal(fast.commands, capped.commands)
    nxt = _arc(P, fast.commands, DT)
    assert nxt[0, 1] - ELL - on >= -NOISE
