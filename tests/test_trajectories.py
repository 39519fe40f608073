"""Tests of clustersync.trajectories: signals, cluster trajectories, references, feasibility."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from clustersync import trajectories as tr
from clustersync.angles import wrap_angle
from clustersync.errors import RangeError, ShapeError
from clustersync.gains import Gains
from clustersync.kinematics import POSITION_INDEX, cluster_inverse
from clustersync.trajectories import ClusterTrajectory, Signal

H = 1e-5  # s, finite-difference step

# ---------------------------------------------------------------------------------------
# strategies and helpers

fin = st.floats(-2.0, 2.0, allow_nan=False)
term = st.tuples(st.floats(-1.0, 1.0), st.floats(0.0, 3.0), st.floats(-math.pi, math.pi))
signals = st.builds(Signal, fin, st.floats(-0.1, 0.1), st.lists(term, max_size=3).map(tuple))
times = st.floats(0.0, 200.0)


def small(center: float, amp: float):
    """Strategy: a signal that stays within center ± amp (no rate)."""
    return st.builds(lambda a, per, ph: center + tr.sinusoid(a, per, ph),
                     st.floats(-amp, amp), st.floats(5.0, 100.0), st.floats(-3.0, 3.0))


trajectories = st.builds(ClusterTrajectory.triangle, signals, signals, signals,
                         small(0.6, 0.2), small(0.5, 0.15), small(1.0, 0.5))
pairs = st.builds(ClusterTrajectory.pair, signals, signals, signals, small(0.3, 0.1))


def scale(sig: Signal, t: float) -> float:
    """Size of a signal and its derivatives at t, for relative tolerances."""
    return 1.0 + abs(sig.offset) + abs(sig.rate) * (1 + t) + sum(
        abs(a) * (1 + w + w * w) for a, w, _ in sig.terms)


def direct(sig: Signal, t: np.ndarray) -> np.ndarray:
    """Independent NumPy evaluation of a signal's value."""
    out = sig.offset + sig.rate * t
    for a, w, ph in sig.terms:
        out = out + a * np.sin(w * t + ph)
    return out


RICH = ClusterTrajectory.triangle(
    x_c=tr.sinusoid(1.0, 80.0), y_c=tr.sinusoid(0.6, 40.0),
    theta_c=0.3 + tr.ramp(-0.05) + tr.sinusoid(0.2, 30.0),
    p=0.5 + tr.sinusoid(0.1, 45.0), q=0.6 + tr.cosine(0.05, 25.0),
    beta_c=1.0 + tr.sinusoid(0.2, 35.0),
)
REFERENCE_CASES = {
    **{s: tr.paper_trajectory(s) for s in ("S1", "S2", "S3", "S4", "S5")},
    "rich": RICH,
    "pair": tr.circle_pair(theta_c=tr.ramp(0.07), d=0.3 + tr.sinusoid(0.05, 20.0)),
}

# ---------------------------------------------------------------------------------------
# signals


@given(signals, times)
def test_signal_derivatives_match_finite_differences(sig, t):
    v, d1, d2 = sig.evaluate(np.array([t - H, t, t + H]))
    tol = 1e-6 * scale(sig, t)
    assert v[1] == pytest.approx(float(direct(sig, np.array(t))), abs=1e-12 * scale(sig, t))
    assert (v[2] - v[0]) / (2 * H) == pytest.approx(d1[1], abs=tol)
    assert (d1[2] - d1[0]) / (2 * H) == pytest.approx(d2[1], abs=tol)


@given(signals, signals, st.floats(-3.0, 3.0), times)
def test_signal_algebra(a, b, k, t):
    ea, eb = np.array(a.evaluate(t)), np.array(b.evaluate(t))
    tol = 1e-12 * (scale(a, t) + scale(b, t)) * (1 + abs(k))
    np.testing.assert_allclose(np.array((a + b).evaluate(t)), ea + eb, atol=tol)
    np.testing.assert_allclose(np.array((a - b).evaluate(t)), ea - eb, atol=tol)
    np.testing.assert_allclose(np.array((k * a).evaluate(t)), k * ea, atol=tol)
    np.testing.assert_allclose(np.array((a * k + 2.0).evaluate(t)[0]), k * ea[0] + 2.0,
                               atol=tol)
    np.testing.assert_allclose(np.array((1.0 - a).evaluate(t)[0]), 1.0 - ea[0], atol=tol)
    assert sum([a, b]) == a + b


def test_signal_constructors():
    t = np.linspace(0.0, 30.0, 7)
    np.testing.assert_allclose(tr.cosine(0.7, 12.0, 0.3).evaluate(t)[0],
                               0.7 * np.cos(2 * np.pi * t / 12.0 + 0.3), atol=1e-14)
    np.testing.assert_allclose(tr.sinusoid(0.7, 12.0).evaluate(t)[1],
                               0.7 * 2 * np.pi / 12.0 * np.cos(2 * np.pi * t / 12.0), atol=1e-14)
    v, d1, d2 = tr.ramp(0.2, start=1.0).evaluate(t)
    np.testing.assert_allclose(v, 1.0 + 0.2 * t)
    assert np.all(d1 == 0.2) and np.all(d2 == 0.0)
    assert tr.constant(3.0).evaluate(np.zeros((2, 3)))[0].shape == (2, 3)
    assert (1.0 + tr.sinusoid(0.3, 5.0)).bounds() == pytest.approx((0.7, 1.3))
    assert tr.ramp(1e-3).bounds() == (-math.inf, math.inf)


def test_signal_rejects_other_operands():
    with pytest.raises(TypeError):
        tr.constant(1.0) + "a"
    with pytest.raises(TypeError):
        tr.constant(1.0) * tr.constant(2.0)


# ---------------------------------------------------------------------------------------
# cluster trajectories


@settings(max_examples=50)
@given(st.one_of(trajectories, pairs), times)
def test_trajectory_derivatives_match_finite_differences(traj, t):
    c, c1, c2 = traj.evaluate(np.array([t - H, t, t + H]))
    tol = 1e-6 * max(scale(s, t) for s in traj.signals)
    np.testing.assert_allclose((c[2] - c[0]) / (2 * H), c1[1], atol=tol)
    np.testing.assert_allclose((c1[2] - c1[0]) / (2 * H), c2[1], atol=tol)
    np.testing.assert_allclose(c[1], [direct(s, np.array(t)) for s in traj.signals],
                               atol=1e-12 * tol / 1e-6)


@settings(max_examples=25)
@given(st.one_of(trajectories, pairs))
def test_batch_equals_per_sample_and_kernel(traj):
    m = 2 * traj.n_robots
    t = np.random.default_rng(0).uniform(0.0, 100.0, (3, 4))
    batch = traj.evaluate(t)
    assert all(b.shape == (3, 4, m) for b in batch)
    coeffs = traj.coefficients()
    assert coeffs.dtype == np.float64 and coeffs.shape[0] == m
    assert (coeffs.shape[1] - 2) % 3 == 0
    out = [np.empty(m) for _ in range(3)]
    for idx in np.ndindex(t.shape):
        single = traj.evaluate(t[idx])
        tr.eval_trajectory_kernel(coeffs, t[idx], *out)
        for k in range(3):
            assert single[k].shape == (m,)
            np.testing.assert_array_equal(single[k], batch[k][idx])
            np.testing.assert_array_equal(out[k], batch[k][idx])


def test_trajectory_layout():
    traj = tr.paper_trajectory("S3")
    assert traj.n_robots == 3
    assert traj.names == ("x_c", "y_c", "theta_c", "p", "q", "beta_c")
    coeffs = traj.coefficients()
    assert coeffs.shape == (6, 5)
    np.testing.assert_allclose(coeffs[0], [0.0, 0.0, 1.0, 2 * np.pi / 80, 0.0])
    np.testing.assert_allclose(coeffs[1], [0.0, 0.0, 0.6, 4 * np.pi / 80, 0.0])
    np.testing.assert_allclose(coeffs[3:, :2], [[0.5, 0], [0.6, 0], [np.pi / 3, 0]])
    assert np.all(coeffs[2:, 2:] == 0)
    pair = tr.circle_pair()
    assert pair.n_robots == 2 and pair.names == ("x_c", "y_c", "theta_c", "d")
    assert tr.paper_trajectory("S6") == tr.paper_trajectory("S1")
    # θ_c is left unwrapped
    spin = tr.rotating_formation()
    assert spin.evaluate(90.0)[0][2] == pytest.approx(-3 * np.pi)


# ---------------------------------------------------------------------------------------
# robot references


@pytest.mark.parametrize("case", list(REFERENCE_CASES))
def test_robot_references_against_ik_and_finite_differences(case):
    traj = REFERENCE_CASES[case]
    n = traj.n_robots
    t = np.linspace(0.0, 100.0, 41)
    ref = tr.robot_references(traj, t)
    assert ref.positions.shape == (41, n, 2) and ref.omega.shape == (41, n)
    assert ref.defined.all()
    # positions: the IK of the sampled cluster vector, whatever φ is
    c = traj.evaluate(t)[0]
    full = np.random.default_rng(1).uniform(-np.pi, np.pi, (41, 3 * n))
    full[:, list(POSITION_INDEX[n])] = c
    np.testing.assert_allclose(ref.positions, cluster_inverse(full)[..., :2], atol=1e-12)
    # derivatives against central differences
    lo, hi = tr.robot_references(traj, t - H), tr.robot_references(traj, t + H)
    fd_vel = (hi.positions - lo.positions) / (2 * H)
    np.testing.assert_allclose(ref.velocities, fd_vel, atol=1e-8)
    np.testing.assert_allclose(ref.accelerations, (hi.velocities - lo.velocities) / (2 * H),
                               atol=1e-8)
    np.testing.assert_allclose(ref.speed, np.linalg.norm(fd_vel, axis=-1), atol=1e-8)
    heading_fd = np.arctan2(fd_vel[..., 1], fd_vel[..., 0])
    np.testing.assert_allclose(wrap_angle(ref.heading - heading_fd), 0.0, atol=1e-6)
    omega_fd = wrap_angle(hi.heading - lo.heading) / (2 * H)
    np.testing.assert_allclose(ref.omega, omega_fd, atol=1e-6)


def test_robot_references_undefined_heading():
    still = ClusterTrajectory.triangle(0.2, -0.1, 0.4, 0.5, 0.5, 1.0)
    ref = tr.robot_references(still, np.arange(5.0))
    assert not ref.defined.any()
    assert np.all(ref.heading == 0.0) and np.all(ref.omega == 0.0)
    slow = tr.robot_references(tr.straight_line(), [0.0, 1.0], v_min=0.1)
    assert not slow.defined.any()
    line = tr.robot_references(tr.straight_line(heading=0.5), [0.0, 1.0])
    np.testing.assert_allclose(line.heading, 0.5)
    np.testing.assert_allclose(line.omega, 0.0)


# ---------------------------------------------------------------------------------------
# spec §3.5 table


def _s2_peak_speed() -> float:
    """S2 is a rigid rotation about the origin at 2π/60: peak speed = ω · farthest robot."""
    pos = cluster_inverse(np.array([0.8, 0.0, 0.0, 0, 0, 0, 0.5, 0.5, np.pi / 3]))[:, :2]
    return 2 * np.pi / 60 * float(np.max(np.linalg.norm(pos, axis=-1)))


@pytest.mark.parametrize(("name", "speed", "omega", "exact_speed"), [
    ("S1", 0.084, 0.105, 0.8 * 2 * np.pi / 60),
    ("S2", 0.111, 0.105, _s2_peak_speed()),
    ("S3", 0.123, 0.289, np.hypot(2 * np.pi / 80, 0.6 * 4 * np.pi / 80)),
    ("S4", 0.089, 0.116, None),
    ("S5", 0.05, 0.0, 0.05),
])
def test_spec_table_peaks(name, speed, omega, exact_speed):
    rep = tr.check_feasibility(tr.paper_trajectory(name), 120.0, dt=0.01)
    # the spec's figures are rounded to 3 decimals
    assert rep.peak_speed == pytest.approx(speed, abs=1e-3)
    assert rep.peak_omega == pytest.approx(omega, abs=1e-3)
    if exact_speed is not None:
        assert rep.peak_speed == pytest.approx(exact_speed, rel=1e-6)
    if name in ("S1", "S2"):
        assert rep.peak_omega == pytest.approx(2 * np.pi / 60, rel=1e-9)
    if name == "S5":
        assert rep.peak_omega == 0.0


# ---------------------------------------------------------------------------------------
# feasibility


@pytest.mark.parametrize("name", ["S1", "S2", "S3", "S4", "S5"])
def test_paper_scenarios_are_feasible(name):
    rep = tr.check_feasibility(tr.paper_trajectory(name), 150.0, gains=Gains())
    assert rep.ok, rep.summary()
    assert rep.reasons == [] and rep.formation_violations == []
    assert rep.g6_ok is True
    assert rep.omega_bar == pytest.approx(1.0 / 3.0)
    assert rep.speed_limit == pytest.approx(0.176) and rep.omega_limit == pytest.approx(1.42)


def test_fast_circle_is_flagged_with_numbers():
    rep = tr.check_feasibility(tr.circle(period=10.0), 20.0, gains=Gains())
    assert not rep.ok
    assert rep.peak_speed == pytest.approx(0.8 * 2 * np.pi / 10, rel=1e-6)
    text = " ".join(rep.reasons)
    assert f"{rep.peak_speed:.4g}" in text and "0.176" in text
    assert rep.g6_ok is False and f"{rep.peak_omega:.4g}" in text and "0.3333" in text
    assert "NOT FEASIBLE" in rep.summary()


def test_fast_rotation_breaks_only_g6():
    spin = ClusterTrajectory.triangle(0.0, 0.0, tr.ramp(-0.5), 0.5, 0.5, np.pi / 3)
    rep = tr.check_feasibility(spin, 30.0, gains=Gains())
    assert rep.peak_omega == pytest.approx(0.5, rel=1e-9)
    assert rep.peak_speed <= rep.speed_limit and rep.peak_omega <= rep.omega_limit
    assert rep.g6_ok is False and not rep.ok
    assert len(rep.reasons) == 1 and rep.reasons[0].startswith("G6")
    assert tr.check_feasibility(spin, 30.0).ok  # without gains G6 is not checked


def test_formation_and_low_speed_are_flagged():
    rep = tr.check_feasibility(tr.circle(p=0.2), 60.0)
    assert not rep.ok and any("p = 0.2" in r for r in rep.formation_violations)
    still = ClusterTrajectory.triangle(0.0, 0.0, 0.0, 0.5, 0.5, 1.0)
    rep = tr.check_feasibility(still, 5.0)
    assert not rep.ok and rep.min_speed == 0.0 and "v_min" in rep.reasons[0]
    assert "0.176" in tr.check_feasibility(tr.circle_pair(period=10.0), 5.0).reasons[0]


# ---------------------------------------------------------------------------------------
# bad input


@pytest.mark.parametrize(("call", "exc", "match"), [
    (lambda: tr.circle(p=0.5 + tr.sinusoid(0.6, 10.0)), RangeError, r"^p: .*-0\.1 m"),
    (lambda: tr.circle(q=tr.ramp(0.01, 0.5)), RangeError, r"^q: "),
    (lambda: tr.circle_pair(d=-0.1), RangeError, r"^d: "),
    (lambda: tr.circle(beta_c=0.2 + tr.sinusoid(0.3, 10.0)), RangeError, r"^beta_c: "),
    (lambda: tr.circle(beta_c=-3.0 + tr.sinusoid(0.3, 10.0)), RangeError, r"^beta_c: "),
    (lambda: tr.circle(beta_c=tr.ramp(1e-3, 1.0)), RangeError, r"^beta_c: "),
    (lambda: tr.sinusoid(1.0, 0.0), RangeError, r"^period: .*0\.0"),
    (lambda: tr.circle(period=0.0), RangeError, r"^period: "),
    (lambda: tr.rotating_formation(period_rot=-5.0), RangeError, r"^period_rot: "),
    (lambda: tr.time_varying_shape(p_period=0.0), RangeError, r"^p_period: "),
    (lambda: tr.sinusoid(float("nan"), 10.0), RangeError, r"^amplitude: .*nan"),
    (lambda: tr.circle(p=float("nan")), RangeError, r"^p: .*nan"),
    (lambda: Signal(offset=float("inf")), RangeError, r"^Signal\.offset: "),
    (lambda: Signal(terms=((1.0, float("nan"), 0.0),)), RangeError, r"Signal\.terms\[0\]\.omega"),
    (lambda: Signal(terms=((1.0, 2.0),)), ShapeError, r"Signal\.terms\[0\]"),
    (lambda: ClusterTrajectory(0.0, 0.0, 0.0, p=0.5, q=0.5), ShapeError, r"beta_c"),
    (lambda: ClusterTrajectory(0.0, 0.0, 0.0, 0.5, 0.5, 1.0, d=0.2), ShapeError, r"d="),
    (lambda: tr.circle(center=(0.0, 1.0, 2.0)), ShapeError, r"^center: "),
    (lambda: tr.circle(theta_c="x"), RangeError, r"^theta_c: "),
    (lambda: tr.circle().evaluate([0.0, float("nan")]), RangeError, r"^t: "),
    (lambda: tr.robot_references(tr.circle(), 0.0, v_min=0.0), RangeError, r"^v_min: "),
    (lambda: tr.check_feasibility(tr.circle(), -1.0), RangeError, r"^duration: .*-1"),
    (lambda: tr.check_feasibility(tr.circle(), 10.0, dt=0.0), RangeError, r"^dt: "),
    (lambda: tr.check_feasibility(tr.circle(), 10.0, gains=Gains(), L=5.0), RangeError, r"^L: "),
    (lambda: tr.paper_trajectory("S7"), RangeError, r"^name: .*'S1'.*'S6'.*'S7'"),
])
def test_bad_input_raises_named_errors(call, exc, match):
    with pytest.raises(exc, match=match):
        call()


def test_sinusoids_evaluate_as_their_formula_whatever_the_phase_and_shared_frequency():
    """The kernel evaluates a·sin(ωt + φ) as A·sin ωt + B·cos ωt, sharing sin and cos between
    terms of one frequency: values and both derivatives equal the textbook formula to
    rounding, for terms that share ω and for terms that do not."""
    rng = np.random.default_rng(21)
    t = rng.uniform(-50.0, 500.0, 400)
    for _ in range(30):
        w = rng.uniform(0.01, 3.0, 3)
        terms = [(rng.uniform(-2, 2), w[j % 2], rng.uniform(-7, 7)) for j in range(4)]
        terms.append((rng.uniform(-2, 2), w[2], rng.uniform(-7, 7)))
        sig = tr.Signal(offset=rng.uniform(-1, 1), rate=rng.uniform(-0.1, 0.1), terms=tuple(terms))
        v, d1, d2 = sig.evaluate(t)
        want = sig.offset + sig.rate * t
        want1 = np.full_like(t, sig.rate)
        want2 = np.zeros_like(t)
        for a, om, ph in sig.terms:
            want = want + a * np.sin(om * t + ph)
            want1 = want1 + a * om * np.cos(om * t + ph)
            want2 = want2 - a * om * om * np.sin(om * t + ph)
        scale = sum(abs(a) for a, _, _ in sig.terms)
        np.testing.assert_allclose(v, want, rtol=0, atol=1e-13 * (1 + scale))
        np.testing.assert_allclose(d1, want1, rtol=0, atol=1e-13 * (1 + scale) * 3.0)
        np.testing.assert_allclose(d2, want2, rtol=0, atol=1e-13 * (1 + scale) * 9.0)
