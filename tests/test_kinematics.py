"""Cluster kinematics: round trips, Jacobians, determinants, batching, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given

import clustersync.conditioning as C
import clustersync.kinematics as K
from clustersync.angles import wrap_angle
from clustersync.errors import ChiralityError, RangeError, ShapeError, SingularFormationError

from conftest import pair_cluster, random_poses, triangle_cluster

ANGLES = {3: [2, 3, 4, 5, 8], 2: [2, 3, 4]}


def cluster_diff(a, b, n):
    d = np.asarray(a) - np.asarray(b)
    d[..., ANGLES[n]] = wrap_angle(d[..., ANGLES[n]])
    return d


def pose_diff(a, b):
    d = np.asarray(a) - np.asarray(b)
    d[..., 2] = wrap_angle(d[..., 2])
    return d


@given(triangle_cluster())
def test_fk_of_ik_is_identity_triangle(c):
    assert np.abs(cluster_diff(K.cluster_forward(K.cluster_inverse(c)), c, 3)).max() < 1e-9


@given(pair_cluster())
def test_fk_of_ik_is_identity_pair(c):
    assert np.abs(cluster_diff(K.cluster_forward(K.cluster_inverse(c)), c, 2)).max() < 1e-9


@pytest.mark.parametrize("n", [2, 3])
def test_ik_of_fk_is_identity(n):
    P = random_poses(n, 500, seed=n)
    back = K.cluster_inverse(K.cluster_forward(P))
    assert np.abs(pose_diff(back, P)).max() < 1e-9


@given(triangle_cluster())
def test_jacobian_times_inverse_is_identity(c):
    J = K.cluster_jacobian(K.cluster_inverse(c))
    Ji = K.cluster_jacobian_inverse(c)
    # scale-aware tolerance: entries grow like 1/p, 1/R
    tol = 1e-10 * max(1.0, np.abs(J).max() * np.abs(Ji).max())
    assert np.abs(J @ Ji - np.eye(9)).max() < tol
    assert np.abs(Ji @ J - np.eye(9)).max() < tol


@given(pair_cluster())
def test_jacobian_times_inverse_is_identity_pair(c):
    J = K.cluster_jacobian(K.cluster_inverse(c))
    assert np.abs(J @ K.cluster_jacobian_inverse(c) - np.eye(6)).max() < 1e-9


@pytest.mark.parametrize("n", [2, 3])
def test_jacobian_matches_central_differences(n):
    h = 1e-6
    for P in random_poses(n, 20, seed=10 + n, min_dist=0.3):
        J = K.cluster_jacobian(P)
        fd = np.empty_like(J)
        for j in range(3 * n):
            d = np.zeros(3 * n)
            d[j] = h
            d = d.reshape(n, 3)
            dc = cluster_diff(K.cluster_forward(P + d), K.cluster_forward(P - d), n)
            fd[:, j] = dc / (2 * h)
        assert np.abs(fd - J).max() < 1e-7 * max(1.0, np.abs(J).max())


@pytest.mark.parametrize("n", [2, 3])
def test_jacobian_inverse_matches_central_differences(n):
    h = 1e-6
    for P in random_poses(n, 20, seed=20 + n, min_dist=0.3):
        c = K.cluster_forward(P)
        Ji = K.cluster_jacobian_inverse(c)
        fd = np.empty_like(Ji)
        for j in range(3 * n):
            d = np.zeros(3 * n)
            d[j] = h
            dr = pose_diff(K.cluster_inverse(c + d), K.cluster_inverse(c - d))
            fd[:, j] = dr.ravel() / (2 * h)
        assert np.abs(fd - Ji).max() < 1e-7 * max(1.0, np.abs(Ji).max())


def test_determinant_is_one_over_pq():
    P = random_poses(3, 300, seed=3)
    c = K.cluster_forward(P)
    J = K.cluster_jacobian(P)
    pq = c[:, 6] * c[:, 7]
    block = J[:, [0, 1, 2, 6, 7, 8]][:, :, [0, 1, 3, 4, 6, 7]]
    # spec §2.5: det J = 1/(pq) for the position block (rows x_c, y_c, θ_c, p, q, β_c;
    # columns x1, y1, x2, y2, x3, y3), for either chirality with signed β_c ...
    np.testing.assert_allclose(np.linalg.det(block) * pq, 1.0, rtol=1e-9)
    # ... and the full 9x9 in the documented orderings is an odd permutation of it.
    np.testing.assert_allclose(np.linalg.det(J) * pq, -1.0, rtol=1e-9)
    assert (c[:, 8] < 0).any() and (c[:, 8] > 0).any()  # both chiralities were sampled


def test_angles_are_wrapped():
    P = random_poses(3, 400, seed=4)
    P[:, :, 2] += 8 * math.pi  # headings far outside (-pi, pi]
    c = K.cluster_forward(P)
    ang = c[:, ANGLES[3]]
    assert (ang > -math.pi).all() and (ang <= math.pi).all()
    back = K.cluster_inverse(c)
    assert (back[..., 2] > -math.pi).all() and (back[..., 2] <= math.pi).all()


def test_theta_c_convention():
    # robot 1 due north of the centroid → θ_c = 0; due east → +π/2 (clockwise from +y)
    north = np.array([[0.0, 1.0, 0.0], [-0.5, -0.5, 0.0], [0.5, -0.5, 0.0]])
    east = north[:, [1, 0, 2]] * [1, -1, 1]
    assert abs(K.cluster_forward(north)[2]) < 1e-12
    assert abs(K.cluster_forward(east)[2] - math.pi / 2) < 1e-12
    # counter-clockwise order 1→2→3 gives β_c > 0
    ccw = np.array([[0.0, 1.0, 0.0], [-0.5, -0.5, 0.0], [0.5, -0.5, 0.0]])
    assert K.cluster_forward(ccw)[8] > 0
    assert K.cluster_forward(ccw[[0, 2, 1]])[8] < 0


@pytest.mark.parametrize("fn,arg", [("cluster_forward", "P"), ("cluster_jacobian", "P"),
                                    ("cluster_inverse", "c"), ("cluster_jacobian_inverse", "c")])
def test_batch_equals_per_sample(fn, arg):
    P = random_poses(3, 24, seed=5).reshape(2, 3, 4, 3, 3)
    x = P if arg == "P" else K.cluster_forward(P)
    f = getattr(K, fn)
    batch = f(x)
    assert batch.shape[:3] == (2, 3, 4)
    for idx in np.ndindex(2, 3, 4):
        np.testing.assert_array_equal(batch[idx], f(x[idx]))


def test_unsigned_beta_matches_and_refuses_clockwise():
    P = random_poses(3, 200, seed=6)
    c = K.cluster_forward(P)
    ccw = P[c[:, 8] > 0]
    np.testing.assert_array_equal(K.cluster_forward(ccw, signed_beta=False),
                                  K.cluster_forward(ccw))
    cw = P[c[:, 8] < 0]
    with pytest.raises(ChiralityError, match="clockwise"):
        K.cluster_forward(cw, signed_beta=False)
    with pytest.raises(ChiralityError, match="beta_c"):
        K.cluster_inverse(c[c[:, 8] < 0], signed_beta=False)


def test_exact_ik_beats_half_beta_approximation():
    # spec §2.4: with α2 = α3 = β/2, p = 0.5, q = 0.8, β = 1 misplaces θ_c by −0.125 rad.
    # The spec's "δx_c = 0.039 m" depends on the unstated θ_c; the centroid displacement
    # |δ(x_c, y_c)| = 0.048 m is independent of θ_c, so that is what is checked.
    xc, yc, th, p, q, b = 0.0, 0.0, 0.0, 0.5, 0.8, 1.0
    c = np.array([xc, yc, th, 0, 0, 0, p, q, b])
    R = math.sqrt(p * p + q * q + 2 * p * q * math.cos(b))
    x1, y1 = xc + R / 3 * math.sin(th), yc + R / 3 * math.cos(th)
    approx = np.array([
        [x1, y1, 0],
        [x1 - p * math.sin(th + b / 2), y1 - p * math.cos(th + b / 2), 0],
        [x1 - q * math.sin(th - b / 2), y1 - q * math.cos(th - b / 2), 0],
    ])
    d_approx = cluster_diff(K.cluster_forward(approx), c, 3)
    assert d_approx[2] == pytest.approx(-0.125, abs=2e-3)
    assert math.hypot(d_approx[0], d_approx[1]) == pytest.approx(0.048, abs=1e-3)
    assert np.abs(cluster_diff(K.cluster_forward(K.cluster_inverse(c)), c, 3)).max() < 1e-12


@given(triangle_cluster())
def test_robot_jets_match_jacobian_inverse(c):
    g = np.random.default_rng(abs(hash(c.tobytes())) % 2**32)
    cp = K.position_part(c)
    cdot = g.normal(size=6)
    pos, vel, _ = K.robot_positions_jet(cp, cdot, np.zeros(6))
    full = np.zeros(9)
    full[list(K.POSITION_INDEX[3])] = cdot
    rdot = (K.cluster_jacobian_inverse(c) @ full).reshape(3, 3)
    np.testing.assert_allclose(pos, K.cluster_inverse(c)[:, :2], atol=1e-12)
    np.testing.assert_allclose(vel, rdot[:, :2], atol=1e-9 * max(1, np.abs(rdot).max()))


@pytest.mark.parametrize("m", [6, 4])
def test_robot_jets_match_finite_differences_along_a_path(m):
    t0, h = 1.3, 1e-4
    w = np.array([0.3, -0.2, 0.5, 0.1, -0.15, 0.2][:m])
    a = np.array([0.0, 1.0, 0.3, 0.6, 0.7, 1.2][:m])
    amp = np.array([1.0, 0.5, 0.8, 0.1, 0.1, 0.3][:m])

    def c_of(t):
        return a + amp * np.sin(w * t), amp * w * np.cos(w * t), -amp * w * w * np.sin(w * t)

    pos, vel, acc = K.robot_positions_jet(*c_of(t0))
    pp = K.robot_positions_jet(*c_of(t0 + h))[0]
    pm = K.robot_positions_jet(*c_of(t0 - h))[0]
    np.testing.assert_allclose(vel, (pp - pm) / (2 * h), atol=1e-8)
    np.testing.assert_allclose(acc, (pp - 2 * pos + pm) / h**2, atol=1e-5)


def test_conditioning_report_matches_spec_numbers():
    # spec §2.6: p = 0.5, q = 0.6: cond(J) ≈ 10 at β = 1, 133 at π − 0.3, 214 at π − 0.01
    conds = []
    for b in (1.0, math.pi - 0.3, math.pi - 0.01):
        P = K.cluster_inverse([0, 0, 0.3, 0, 0, 0, 0.5, 0.6, b])
        conds.append(float(C.formation_conditioning(P).condition))
    assert conds[0] == pytest.approx(10.8, abs=0.2)
    assert conds[1] == pytest.approx(133, abs=1)
    assert conds[2] == pytest.approx(214, abs=1)
    good = C.formation_conditioning(K.cluster_inverse([0, 0, 0, 0, 0, 0, 0.5, 0.5, 1.0]))
    assert not good.near_singular and good.reasons() == []
    bad = C.formation_conditioning(K.cluster_inverse([0, 0, 0, 0, 0, 0, 0.5, 0.6, 3.1]))
    assert bad.near_singular
    assert any("beta_c" in r for r in bad.reasons())
    tiny = C.formation_conditioning(K.cluster_inverse([0, 0, 0, 0, 0, 0, 0.1, 0.5, 1.0]))
    assert tiny.margins["p"] < 0 and tiny.near_singular


def test_operational_limits_of_desired_formation():
    ok = np.array([0, 0, 0, 0, 0, 0, 0.5, 0.5, math.pi / 3])
    assert C.check_operational_limits(ok) == []
    close = ok.copy()
    close[6] = 0.2
    assert any("p = 0.2" in v for v in C.check_operational_limits(close))
    flat = ok.copy()
    flat[8] = 0.2
    assert any("beta_c" in v for v in C.check_operational_limits(flat))
    assert C.check_operational_limits([0, 0, 0, 0, 0, 0.1]) != []  # pair 0.2 m apart
    for bad, field in ((0.0, "p"), (-0.5, "p")):
        c = ok.copy()
        c[6] = bad
        with pytest.raises(RangeError, match=field):
            C.check_operational_limits(c)


def test_cluster_error_wraps_angles():
    cd = np.array([0, 0, 3.1, 0, 0, 0, 0.5, 0.5, 3.1])
    c = np.array([0, 0, -3.1, 0, 0, 0, 0.5, 0.5, -3.1])
    e = K.cluster_error(cd, c)
    assert e[2] == pytest.approx(6.2 - 2 * math.pi)
    assert e[8] == pytest.approx(6.2 - 2 * math.pi)


@pytest.mark.parametrize("bad,exc,match", [
    (np.zeros((3, 2)), ShapeError, r"\(\.\.\., n, 3\)"),
    (np.zeros((51, 3)), ShapeError, "2 ≤ n ≤ 50"),
    (np.zeros(3), ShapeError, "got shape"),
    ([[0, 0, 0], [1, 0, np.nan], [0, 1, 0]], RangeError, "finite"),
    ([[0, 0, 0], [1, 0, 0], [1, 0, 0]], SingularFormationError, "robots 2 and 3 coincide"),
    ([[0, 0, 0], [1, 0, 0], [-1, 0, 0]], SingularFormationError, "centroid"),
    ("abc", ShapeError, "numeric"),
])
def test_forward_rejects_bad_poses(bad, exc, match):
    with pytest.raises(exc, match=match):
        K.cluster_forward(bad)
    with pytest.raises(exc, match=match):
        K.cluster_jacobian(bad)


@pytest.mark.parametrize("bad,exc,match", [
    (np.zeros(7), ShapeError, "cluster vector"),
    ([0, 0, 0, 0, 0, 0, 0.0, 0.5, 1.0], RangeError, r"\(p\)"),
    ([0, 0, 0, 0, 0, 0, 0.5, -1.0, 1.0], RangeError, r"\(q\)"),
    ([0, 0, 0, 0, 0, 0, 0.5, 0.5, 4.0], RangeError, "beta_c"),
    ([0, 0, 0, 0, 0, 0, 0.5, 0.5, math.pi], SingularFormationError, "centroid"),
    ([0, 0, 0, 0, 0, 0.0], RangeError, r"\(d\)"),
    ([0, 0, np.inf, 0, 0, 0.5], RangeError, "finite"),
])
def test_inverse_rejects_bad_cluster(bad, exc, match):
    with pytest.raises(exc, match=match):
        K.cluster_inverse(bad)
    with pytest.raises(exc, match=match):
        K.cluster_jacobian_inverse(bad)


@pytest.mark.parametrize("defn, n", [(K.DEF_TRIANGLE, 3), (K.DEF_PAIR, 2)])
def test_fk_trig_is_the_sin_and_cos_of_its_angles_and_gives_the_same_jinv(defn, n):
    """The FK's (sin θ_c, cos θ_c, sin β_c, cos β_c), by division, equal sin and cos of the
    angles it returns, and J⁻¹ from them equals J⁻¹ from c (to rounding)."""
    rng = np.random.default_rng(5)
    code = K.kernel_code(defn)
    m = 2 * n
    worst_trig = worst_jinv = 0.0
    for _ in range(500):
        X = rng.uniform(-3.0, 3.0, (n, 3))
        c, trig = np.empty(m), np.full(4, np.nan)
        K.fk_position_kernel(X, code, c, trig)
        want = [np.sin(c[2]), np.cos(c[2])]
        if defn == K.DEF_TRIANGLE:
            want += [np.sin(c[5]), np.cos(c[5])]
        worst_trig = max(worst_trig, np.abs(trig[:len(want)] - want).max())
        a, b = np.empty((m, m)), np.empty((m, m))
        K.jinv_position_kernel(c, code, a)
        K.jinv_position_kernel(c, code, b, trig)
        worst_jinv = max(worst_jinv, (np.abs(a - b) / (1.0 + np.abs(a))).max())
    assert worst_trig < 4e-16
    assert worst_jinv < 1e-13


def test_fk_trig_of_coincident_robots_is_that_of_atan2_zero():
    """Robots on top of each other: the FK's angle is atan2(0, 0) = 0, and so is its trig
    (not 0/0 = NaN, which would reach the commands)."""
    X = np.array([[1.0, 2.0, 0.0], [1.0, 2.0, 0.3], [4.0, 2.0, 0.0]])
    c, trig = np.empty(6), np.empty(4)
    K.fk_position_kernel(X, K.kernel_code(K.DEF_TRIANGLE), c, trig)
    assert c[5] == 0.0 and trig[2:].tolist() == [0.0, 1.0]
    c2, trig2 = np.empty(4), np.empty(4)
    K.fk_position_kernel(X[:1].repeat(2, 0), K.kernel_code(K.DEF_PAIR), c2, trig2)
    assert c2[2] == 0.0 and trig2[:2].tolist() == [0.0, 1.0]


def test_wrap_angle_equals_the_kernel_wrap_number_for_number():
    """wrap_angle (numpy, for Python callers) and the kernels' wrap give the same bits, on
    every scale of argument, the boundaries ±π, ±0, infinities and NaN."""
    import numba

    from clustersync.angles import wrap

    @numba.njit
    def kernel_wrap(x):
        out = np.empty_like(x)
        for i in range(x.size):
            out[i] = wrap(x[i])
        return out

    rng = np.random.default_rng(12)
    x = np.concatenate([
        rng.uniform(-4.0, 4.0, 200_000), rng.uniform(-1e3, 1e3, 200_000),
        rng.standard_normal(100_000) * 1e12, np.nextafter(np.pi, [0.0, 10.0]),
        np.nextafter(-np.pi, [0.0, -10.0]), [np.pi, -np.pi, 3 * np.pi, -3 * np.pi, 0.0, -0.0,
                                             np.inf, -np.inf, np.nan, 1e300, -1e300]])
    got, want = wrap_angle(x), kernel_wrap(x)
    same = (got == want) | (np.isnan(got) & np.isnan(want))
    assert same.all(), x[~same][:5]
    assert np.signbit(got[want == 0]).tolist() == np.signbit(want[want == 0]).tolist()
    assert isinstance(wrap_angle(4.0), float)


def test_fk_trig_of_a_non_finite_pose_is_nan():
    """A NaN position gives NaN trig (never the (0, 1) of coincident robots)."""
    X = np.array([[np.nan, 2.0, 0.0], [1.0, 2.0, 0.3], [4.0, 2.0, 0.0]])
    c, trig = np.empty(6), np.zeros(4)
    K.fk_position_kernel(X, K.kernel_code(K.DEF_TRIANGLE), c, trig)
    assert np.isnan(trig).all()
