"""The robot-level safety filter (spec safety-filter.md §1): the compiled QP against an
independent assembly of the spec's constraints solved by DAQP, the guarantee's inequalities,
the limits inside the QP, infeasible steps, and the errors of the public function."""

from __future__ import annotations

import math

import daqp
import numpy as np
import pytest

from clustersync import obstacles as O
from clustersync.errors import RangeError, ShapeError
from clustersync.robots import BURGER
from clustersync.safety import safety_filter

ELL, MARGIN, GAMMA, R = 0.05, 0.05, 2.0, BURGER.robot_radius


def _spec_qp(poses, cmd, table, t, robot=BURGER, ell=ELL, margin=MARGIN, gamma=GAMMA):
    """The QP of the spec, assembled row by row from its formulas (no shared code)."""
    n = poses.shape[0]
    q = poses[:, 2]
    z = poses[:, :2] + ell * np.stack([np.cos(q), np.sin(q)], axis=1)
    Mq = np.zeros((n, 2, 2))
    Mq[:, 0, 0], Mq[:, 0, 1] = np.cos(q), -ell * np.sin(q)
    Mq[:, 1, 0], Mq[:, 1, 1] = np.sin(q), ell * np.cos(q)
    znom = np.einsum("nij,nj->ni", Mq, cmd).reshape(-1)
    rows, rhs = [], []
    D = 2 * R + 2 * ell + margin
    for i in range(n):
        for j in range(i + 1, n):
            d = z[i] - z[j]
            h = d @ d - D * D
            a = np.zeros(2 * n)  # −2dᵀ(żi − żj) ≤ γh
            a[2 * i:2 * i + 2], a[2 * j:2 * j + 2] = -2 * d, 2 * d
            rows.append(a)
            rhs.append(gamma * h)
    for kind, ox, oy, vx, vy, r in O.obstacle_states(table, t):
        for i in range(n):
            a = np.zeros(2 * n)
            if kind == O.OB_CIRCLE:
                e = z[i] - (ox, oy)
                h = e @ e - (r + R + ell + margin) ** 2
                a[2 * i:2 * i + 2] = -2 * e
                rows.append(a)
                rhs.append(gamma * h - 2 * e @ (vx, vy))
            elif kind == O.OB_WALL:
                h = vx * (z[i, 0] - ox) + vy * (z[i, 1] - oy) - (R + ell + margin)
                a[2 * i:2 * i + 2] = -vx, -vy
                rows.append(a)
                rhs.append(gamma * h)
    W = robot.wheel_radius * robot.wheel_speed_max
    for i in range(n):
        Minv = np.linalg.inv(Mq[i])  # u = M⁻¹ ż: rows for v and ω
        for cv, cw, bound in ((1, robot.wheel_separation / 2, W),
                              (1, -robot.wheel_separation / 2, W), (1, 0, robot.v_max),
                              (0, 1, robot.omega_max)):
            g = cv * Minv[0] + cw * Minv[1]
            for sign in (1, -1):
                a = np.zeros(2 * n)
                a[2 * i:2 * i + 2] = sign * g
                rows.append(a)
                rhs.append(bound * (1 - 1e-9))
    A, b = np.array(rows), np.array(rhs)
    x, _, flag, _ = daqp.solve(np.eye(2 * n), -znom, A, b)
    return x, flag, A, b, Mq


def _random_instance(rng, n):
    """Robots near each other and obstacles, commands within the limits."""
    while True:
        p = rng.uniform(-0.8, 0.8, (n, 2))
        d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(n) * 9
        if d.min() > 2 * R + 2 * ELL + MARGIN + 0.01:
            break
    poses = np.column_stack([p, rng.uniform(-math.pi, math.pi, n)])
    cmd = np.column_stack([rng.uniform(-0.2, 0.2, n), rng.uniform(-2, 2, n)])
    rows = []
    for k in range(rng.integers(0, 4)):
        c = rng.uniform(-1.5, 1.5, 2)
        rr = rng.uniform(0.05, 0.3)
        gap = np.linalg.norm(p - c, axis=1).min() - rr - R - ELL - MARGIN
        if gap <= 0.01:
            continue
        rows.append(O.circle_rows(k, c, rr, rng.uniform(-0.2, 0.2, 2)))
    if rng.random() < 0.5:
        nrm = rng.normal(size=2)
        nrm /= np.linalg.norm(nrm)
        off = (p @ nrm).min() - R - ELL - MARGIN - rng.uniform(0.01, 0.3)
        rows.append(O.wall_rows(9, nrm * off, nrm))
    table = np.vstack(rows) if rows else np.zeros((0, O.OB_COLS))
    return poses, cmd, table


def test_filter_equals_the_spec_qp_solved_by_daqp_on_random_encounters():
    rng = np.random.default_rng(7)
    feasible = infeasible = 0
    for trial in range(600):
        n = (2, 3, 5)[trial % 3]
        poses, cmd, table = _random_instance(rng, n)
        res = safety_filter(poses, cmd, table, t=0.5)
        x, flag, A, b, Mq = _spec_qp(poses, cmd, table, 0.5)
        if flag != 1:  # a moving obstacle can close faster than the robots may escape
            assert res.infeasible and np.array_equal(res.commands, np.zeros((n, 2)))
            infeasible += 1
            continue
        assert not res.infeasible
        got = np.einsum("nij,nj->ni", Mq, res.commands).reshape(-1)
        np.testing.assert_allclose(got, x, atol=1e-7)
        assert np.all(A @ got <= b + 1e-7)
        feasible += 1
    assert feasible > 500 and infeasible > 0


def test_far_robots_keep_their_command_bit_for_bit():
    poses = np.array([[0.0, 0.0, 0.3], [2.0, 0.0, 1.0], [0.0, 2.0, -2.0]])
    cmd = np.array([[0.1, 0.2], [0.05, -0.3], [0.15, 0.0]])
    res = safety_filter(poses, cmd)
    assert np.array_equal(res.commands, cmd)
    assert np.all(res.change == 0) and np.all(res.active == 0)


def test_head_on_pair_is_slowed_to_the_barrier_condition():
    D = 2 * R + 2 * ELL + MARGIN
    gap = D + 0.02
    # point-ahead distance = gap: centres 2ℓ farther apart, facing each other
    poses = np.array([[0.0, 0.0, 0.0], [gap + 2 * ELL, 0.0, math.pi]])
    cmd = np.array([[0.2, 0.0], [0.2, 0.0]])
    res = safety_filter(poses, cmd)
    h = gap ** 2 - D ** 2
    # ż along x: robot 1 moves +v1, robot 2 moves −v2: ḣ = 2 (z1 − z2)(ż1 − ż2)
    hdot = 2 * (-gap) * (res.commands[0, 0] - (-res.commands[1, 0]))
    assert hdot == pytest.approx(-GAMMA * h, rel=1e-9)
    assert np.all(res.active > 0)
    assert res.commands[0, 0] < 0.2 and res.commands[1, 0] < 0.2


def test_filtered_commands_stay_within_the_wheel_and_body_limits():
    rng = np.random.default_rng(3)
    b = BURGER.wheel_separation
    W = BURGER.wheel_radius * BURGER.wheel_speed_max
    for _ in range(200):
        poses, cmd, table = _random_instance(rng, 3)
        cmd = cmd * 3  # nominal commands beyond the limits
        res = safety_filter(poses, cmd, table)
        v, w = res.commands[:, 0], res.commands[:, 1]
        assert np.all(np.abs(v + w * b / 2) <= W * (1 + 1e-12))
        assert np.all(np.abs(v - w * b / 2) <= W * (1 + 1e-12))
        assert np.all(np.abs(v) <= BURGER.v_max * (1 + 1e-12))
        assert np.all(np.abs(w) <= BURGER.omega_max * (1 + 1e-12))


def test_a_robot_deep_inside_an_obstacle_is_infeasible_and_stopped():
    poses = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    table = O.circle_rows(0, (0.1, 0.0), 0.5)
    res = safety_filter(poses, np.array([[0.1, 0.5], [0.1, 0.0]]), table, gamma=100.0)
    _, flag, _, _, _ = _spec_qp(poses, np.zeros((2, 2)), table, 0.0, gamma=100.0)
    assert flag < 0  # the reference agrees: no command escapes fast enough
    assert res.infeasible
    assert np.array_equal(res.commands, np.zeros((2, 2)))


def test_coincident_points_ahead_stop_the_team():
    # no barrier gradient: never a NaN row passed to the QP
    poses = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, math.pi], [2.0, 0.0, 0.0]])
    res = safety_filter(poses, np.full((3, 2), 0.1))
    assert res.infeasible and np.array_equal(res.commands, np.zeros((3, 2)))
    res = safety_filter(poses[:1], np.full((1, 2), 0.1), O.circle_rows(0, (0.05, 0.0), 0.2))
    assert res.infeasible


def test_a_batch_equals_its_runs():
    rng = np.random.default_rng(5)
    inst = [_random_instance(rng, 3) for _ in range(4)]
    table = inst[0][2]
    poses = np.stack([p for p, _, _ in inst])
    cmd = np.stack([c for _, c, _ in inst])
    res = safety_filter(poses, cmd, table)
    for k in range(4):
        one = safety_filter(poses[k], cmd[k], table)
        assert np.array_equal(one.commands, res.commands[k])


@pytest.mark.parametrize("kwargs, message", [
    ({"lookahead": 0.0}, "lookahead: expected a value in (0.005, 0.3]"),
    ({"gamma": -1.0}, "gamma: expected a value in (0.0, 100.0]"),
    ({"margin": 0.6}, "margin: expected a value in [0.0, 0.5]"),
    ({"radius": 2.0}, "radius: expected a value in (0.0, 1.0]"),
])
def test_parameters_out_of_range_are_named(kwargs, message):
    with pytest.raises(RangeError, match=message.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[").replace("]", r"\]")):
        safety_filter(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), np.zeros((2, 2)), **kwargs)


def test_bad_shapes_and_values_are_named():
    with pytest.raises(ShapeError, match="commands: expected shape"):
        safety_filter(np.zeros((2, 3)), np.zeros((3, 2)))
    with pytest.raises(ShapeError, match="obstacles: expected shape"):
        safety_filter(np.zeros((2, 3)), np.zeros((2, 2)), np.zeros((1, 3)))
    with pytest.raises(RangeError, match="poses"):
        safety_filter(np.full((2, 3), np.nan), np.zeros((2, 2)))


def test_a_robot_held_at_a_wall_stalls_after_the_stall_time():
    # the robot faces a wall at the safe distance and is commanded into it
    reach = R + ELL + MARGIN
    poses = np.array([[0.0, 0.0, 0.0]])
    wall = O.wall_rows(0, (ELL + reach, 0.0), (-1.0, 0.0))  # z sits on the barrier
    clock = np.zeros(1)
    stalled_at = None
    for k in range(200):
        res = safety_filter(poses, np.array([[0.2, 0.0]]), wall, stall=clock, dt=0.02,
                            stall_time=1.0)
        if res.stalled[0] and stalled_at is None:
            stalled_at = (k + 1) * 0.02
    assert stalled_at == pytest.approx(1.0)
    # a free robot's clock is reset
    safety_filter(poses, np.array([[-0.2, 0.0]]), wall, stall=clock, dt=0.02)
    assert clock[0] == 0.0
    with pytest.raises(ShapeError, match="stall: expected"):
        safety_filter(poses, np.zeros((1, 2)), stall=np.zeros(2))


def test_relax_sends_the_least_violating_command_within_the_limits():
    # deep inside a post with a fast barrier: no command meets it (see the test above)
    poses = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    table = O.circle_rows(0, (0.1, 0.0), 0.5)
    cmd = np.array([[0.1, 0.5], [0.1, 0.0]])
    stop = safety_filter(poses, cmd, table, gamma=100.0)
    relax = safety_filter(poses, cmd, table, gamma=100.0, infeasible="relax")
    assert stop.infeasible and relax.infeasible  # counted as infeasible either way
    v, w = relax.commands[0]
    assert v < -0.2  # backs straight out of the post (it faces its centre) at nearly v_max
    b, W = BURGER.wheel_separation, BURGER.wheel_radius * BURGER.wheel_speed_max
    assert abs(v) + abs(w) * b / 2 <= W * (1 + 1e-9) and abs(v) <= BURGER.v_max
    # the far robot keeps its command: no barrier row binds it
    np.testing.assert_allclose(relax.commands[1], cmd[1], atol=1e-9)
    with pytest.raises(RangeError, match="infeasible: expected 'stop' or 'relax'"):
        safety_filter(poses, cmd, table, infeasible="flee")


def test_a_path_turning_within_the_step_is_seen_with_its_new_velocity():
    # a post stands still until t = 0.01 s, then rushes at the robot: the step at t = 0
    # (dt = 0.02 s) must already see the new velocity
    D = R + ELL + MARGIN
    table = O.path_rows(0, [[0.01, 0.5, 0.0], [1.01, 0.2, 0.0]], 0.1)  # 0.3 m/s towards -x
    poses = np.array([[0.0, 0.0, 0.0]])
    ahead = ELL  # the point ahead at x = ℓ: 0.5 − 0.1 − ℓ from the rim
    assert 0.5 - 0.1 - ahead > D  # safe now
    still = safety_filter(poses, np.zeros((1, 2)), table, t=0.0, dt=0.0)
    seen = safety_filter(poses, np.zeros((1, 2)), table, t=0.0, dt=0.02)
    assert np.array_equal(still.commands, np.zeros((1, 2)))  # nothing moves yet
    assert seen.commands[0, 0] < 0  # already backing away from the coming post
    assert not seen.infeasible
