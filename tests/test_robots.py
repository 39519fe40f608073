"""Robot models: exact ZOH unicycle, wheel mapping, TurtleBot3 constants, saturation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from clustersync.errors import RangeError, ShapeError
from clustersync.robots import (
    BURGER,
    WAFFLE_PI,
    RobotParams,
    body_velocity,
    robot_params,
    saturate,
    unicycle_step,
    wheel_speeds,
)

speed = st.floats(-2.0, 2.0, allow_nan=False)
rate = st.floats(-20.0, 20.0, allow_nan=False)


def _rk4(pose, v, w, dt, steps):
    x = np.array(pose, float)
    h = dt / steps

    def f(s):
        return np.array([v * math.cos(s[2]), v * math.sin(s[2]), w])

    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@pytest.mark.parametrize("v,w", [(0.2, 0.0), (0.2, 1.5), (-0.1, -2.8), (0.0, 1.0), (0.2, 1e-6)])
def test_unicycle_step_is_the_exact_arc(v, w):
    pose = [0.3, -0.2, 2.9]
    out = unicycle_step(np.array([pose]), [[v, w]], 0.5)[0]
    ref = _rk4(pose, v, w, 0.5, 2000)
    assert np.abs(out[:2] - ref[:2]).max() < 1e-12
    assert abs(math.remainder(out[2] - ref[2], 2 * math.pi)) < 1e-12


@given(speed, rate, st.floats(1e-3, 1.0))
def test_unicycle_flow_property(v, w, dt):
    # exact integration composes: two steps of dt equal one step of 2 dt
    p0 = np.array([[0.1, 0.2, -0.3]])
    cmd = [[v, w]]
    two = unicycle_step(unicycle_step(p0, cmd, dt), cmd, dt)
    one = unicycle_step(p0, cmd, 2 * dt)
    assert np.abs(two[..., :2] - one[..., :2]).max() < 1e-12
    assert abs(math.remainder(two[0, 2] - one[0, 2], 2 * math.pi)) < 1e-12


def test_unicycle_batch_and_small_turn_rate_continuity():
    poses = np.zeros((4, 3, 3))
    v = np.full((4, 3), 0.2)
    w = np.array([0.0, 1e-5, 1e-4, 2e-4])[:, None] * np.ones(3)
    out = unicycle_step(poses, np.stack([v, w], axis=-1), 1.0)
    assert out.shape == (4, 3, 3)
    # across the series/closed-form switch at |ωT/2| = 1e-4 the result is smooth
    y = out[:, 0, 1]
    assert np.allclose(y, 0.5 * 0.2 * w[:, 0], rtol=1e-6, atol=1e-15)


@given(speed, rate)
def test_wheel_mapping_round_trip(v, w):
    for robot in (BURGER, WAFFLE_PI):
        vb, wb = body_velocity(wheel_speeds([v, w], robot), robot)
        assert vb == pytest.approx(v, abs=1e-12)
        assert wb == pytest.approx(w, abs=1e-12)


def test_turtlebot3_constants():
    assert (BURGER.v_max, BURGER.omega_max, BURGER.wheel_radius, BURGER.wheel_separation) == (
        0.22, 2.84, 0.033, 0.160)
    assert (WAFFLE_PI.v_max, WAFFLE_PI.omega_max, WAFFLE_PI.wheel_separation) == (0.26, 1.82,
                                                                                  0.287)
    assert BURGER.wheel_speed_max == pytest.approx(0.22 / 0.033)
    assert robot_params("waffle_pi") is WAFFLE_PI
    with pytest.raises(RangeError, match="burger"):
        robot_params("kobuki")
    with pytest.raises(RangeError, match="wheel_radius"):
        RobotParams("bad", 0.2, 2.0, 0.0, 0.16, 0.1, 1.0, (0.1, 0.1, 0.1))
    with pytest.raises(RangeError, match="mass"):
        RobotParams("bad", 0.2, 2.0, 0.03, 0.16, 0.1, -1.0, (0.1, 0.1, 0.1))


def _within_limits(v, w, robot):
    eps = 1e-12
    wheels = wheel_speeds(np.stack([v, w], axis=-1), robot)
    return (np.abs(v) <= robot.v_max + eps).all() and (np.abs(w) <= robot.omega_max + eps).all() \
        and (np.abs(wheels) <= robot.wheel_speed_max + eps).all()


@given(speed, rate, st.sampled_from([BURGER, WAFFLE_PI]))
def test_curvature_saturation_keeps_limits_and_curvature(v, w, robot):
    (vs, ws), flag = saturate([v, w], robot, mode="curvature")
    assert _within_limits(vs, ws, robot)
    # same direction in the (v, ω) plane: zero cross product, non-negative dot product
    assert abs(float(vs) * w - float(ws) * v) < 1e-12
    assert float(vs) * v + float(ws) * w >= 0
    inside = _within_limits(np.float64(v), np.float64(w), robot)
    assert bool(flag) == (not inside) or (vs == v and ws == w)
    if inside:
        assert (vs, ws) == (v, w)


@given(speed, rate, st.sampled_from([BURGER, WAFFLE_PI]))
def test_clip_saturation_keeps_limits(v, w, robot):
    (vs, ws), flag = saturate([v, w], robot, mode="clip")
    assert _within_limits(vs, ws, robot)
    assert bool(flag) == (vs != v or ws != w)


def test_saturation_scales_as_specified():
    # 0.5 m/s straight: scaled to v_max, curvature 0 kept
    (vs, ws), flag = saturate([0.5, 0.0])
    assert (float(vs), float(ws), bool(flag)) == (pytest.approx(0.22), 0.0, True)
    # pure rotation limited by the wheel speed, not the box: ω = 2 v_max / b = 2.75 < 2.84
    (vs, ws), _ = saturate([0.0, 10.0])
    assert float(ws) == pytest.approx(2 * 0.22 / 0.16)
    # batch: one (..., 2) array of commands in, the same shape out, a flag per command
    cmd = np.stack(np.broadcast_arrays(np.full((2, 3), 0.1), [0.0, 5.0, -5.0]), axis=-1)
    out, flag = saturate(cmd)
    assert out.shape == (2, 3, 2) and flag.tolist() == [[False, True, True]] * 2
    out, _ = saturate([[0.3, 0.0]], mode="none")
    assert float(out[0, 0]) == 0.3


def test_bad_inputs_are_named():
    with pytest.raises(RangeError, match="mode"):
        saturate([0.1, 0.1], mode="soft")
    with pytest.raises(RangeError, match="dt"):
        unicycle_step(np.zeros((3, 3)), [0.1, 0.1], 0.0)
    with pytest.raises(ShapeError, match="poses"):
        unicycle_step(np.zeros((3, 4)), [0.1, 0.1], 0.1)
    with pytest.raises(RangeError, match="commands"):
        unicycle_step(np.zeros((3, 3)), [[np.nan, 0], [0, 0], [0, 0]], 0.1)
    with pytest.raises(RangeError, match="broadcast"):
        unicycle_step(np.zeros((3, 3)), [[0.1, 0.2], [0.1, 0.2]], 0.1)
    with pytest.raises(RangeError, match=r"\(v m/s, omega rad/s\)"):
        saturate([0.1, 0.2, 0.3])


def test_the_arc_sinc_series_is_within_two_ulp_of_sin_over_u():
    """sin(u)/u of the exact arc: its series below SINC_SERIES_LIMIT and libm above agree
    with an 80-bit reference to 2 ulp, on both sides of the switch."""
    from clustersync.robots import SINC_SERIES_LIMIT, _sinc

    rng = np.random.default_rng(2)
    lim = SINC_SERIES_LIMIT
    u = np.concatenate([rng.uniform(-lim, lim, 20_000), rng.uniform(-4 * lim, 4 * lim, 5_000),
                        np.nextafter(lim, 0.0) * np.array([1.0, -1.0]), [lim, -lim, 1e-300]])
    got = np.array([_sinc(x) for x in u])
    ul = u.astype(np.longdouble)
    ref = np.where(ul == 0, 1.0, np.sin(ul) / np.where(ul == 0, 1, ul))
    err = np.abs((got - ref) / np.spacing(got)).astype(float)
    assert err.max() <= 2.0, err.max()
    assert _sinc(0.0) == 1.0


def test_the_turned_arc_equals_the_arc_given_the_sin_and_cos_of_its_heading():
    """unicycle_arc_turned (the plant's, when the inner law's sin and cos of the heading are
    at hand) agrees with unicycle_arc to rounding, below and above the series' limit."""
    from clustersync.robots import SINC_SERIES_LIMIT, unicycle_arc, unicycle_arc_turned

    rng = np.random.default_rng(8)
    worst_small = worst_large = 0.0
    for _ in range(20_000):
        x, y = rng.uniform(-5, 5, 2)
        q = rng.uniform(-np.pi, np.pi)
        v, dt = rng.uniform(-0.3, 0.3), 0.02
        w = rng.uniform(-1.0, 1.0) * (2 * SINC_SERIES_LIMIT / dt) * rng.choice([0.9, 3.0])
        a = np.array(unicycle_arc(x, y, q, v, w, dt))
        t = np.array(unicycle_arc_turned(x, y, q, math.sin(q), math.cos(q), v, w, dt))
        dev = np.abs(a - t).max()
        if abs(0.5 * w * dt) < SINC_SERIES_LIMIT:
            worst_small = max(worst_small, dev)
        else:
            worst_large = max(worst_large, dev)
    assert worst_small < 1e-15  # positions within 5 m: a few ulp
    assert worst_large == 0.0  # the libm path itself
