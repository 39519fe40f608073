"""n-robot kinematics (the frame definition), S_G for n robots, blends and formations (issue 11).

Numerical properties: FK∘IK round trips, finite-difference Jacobians, J·J⁻¹ = I, the O(n)
J⁻¹·u against the dense block, frame vs triangle on the shared variables at n = 3, the
paper-pattern eigenvalue formula, C² blends, and formation presets.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import clustersync as cs
from clustersync import formations as F
from clustersync import kinematics as K
from clustersync.conditioning import pair_distances
from clustersync.errors import RangeError, ShapeError, SingularFormationError
from clustersync.gains import graph_edges, graph_sync_matrix, paper_sync_matrix
from clustersync.trajectories import ClusterTrajectory, Signal, blend, robot_references

COUNTS = (2, 3, 4, 5, 8, 10, 20)


def _definitions(n: int) -> list[str]:
    return ["frame"] + (["triangle"] if n == 3 else ["pair"] if n == 2 else [])


def _poses(n: int, batch: int = 6, seed: int = 0) -> np.ndarray:
    """Random, well-separated formations (robot 1 away from the centroid)."""
    rng = np.random.default_rng(seed + n)
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    base = np.column_stack([np.cos(ang), np.sin(ang)]) * (0.3 + 0.1 * n)
    xy = base + rng.uniform(-0.1, 0.1, size=(batch, n, 2)) + rng.normal(size=(batch, 1, 2))
    return np.concatenate([xy, rng.uniform(-np.pi, np.pi, size=(batch, n, 1))], axis=-1)


@pytest.mark.parametrize("n", COUNTS)
def test_round_trip_fk_ik(n):
    P = _poses(n)
    for d in _definitions(n):
        c = K.cluster_forward(P, definition=d)
        assert c.shape == (6, 3 * n)
        back = K.cluster_inverse(c, definition=d)
        np.testing.assert_allclose(back[..., :2], P[..., :2], atol=1e-12)
        np.testing.assert_allclose(cs.angles.wrap_angle(back[..., 2] - P[..., 2]), 0, atol=1e-12)
        np.testing.assert_allclose(K.cluster_forward(back, definition=d), c, atol=1e-12)


@pytest.mark.parametrize("n", COUNTS)
def test_jacobian_matches_finite_differences(n):
    P = _poses(n, batch=2)
    h = 1e-6
    for d in _definitions(n):
        J = K.cluster_jacobian(P, definition=d)
        flat = P.reshape(2, 3 * n)
        eye = np.eye(3 * n) * h
        plus = (flat[:, None, :] + eye).reshape(2, 3 * n, n, 3)
        minus = (flat[:, None, :] - eye).reshape(2, 3 * n, n, 3)
        fd = K.cluster_error(K.cluster_forward(plus, definition=d),
                             K.cluster_forward(minus, definition=d), definition=d) / (2 * h)
        np.testing.assert_allclose(np.swapaxes(fd, -1, -2), J, atol=1e-7)


@pytest.mark.parametrize("n", COUNTS)
def test_jacobian_times_its_inverse_is_identity(n):
    P = _poses(n)
    for d in _definitions(n):
        c = K.cluster_forward(P, definition=d)
        prod = K.cluster_jacobian(P, definition=d) @ K.cluster_jacobian_inverse(c, definition=d)
        np.testing.assert_allclose(prod, np.broadcast_to(np.eye(3 * n), prod.shape), atol=1e-11)


@pytest.mark.parametrize("n", COUNTS)
def test_jet_velocities_are_the_dense_inverse_jacobian_times_the_rates(n):
    """The controllers' O(n) J⁻¹·u (frame) and the IK jets agree with the dense J⁻¹."""
    rng = np.random.default_rng(n)
    P = _poses(n, batch=3)
    for d in _definitions(n):
        c = K.cluster_forward(P, definition=d)
        cpos = c[..., list(K.position_index(n))]
        rates = rng.normal(size=cpos.shape)
        _, vel, _ = K.robot_positions_jet(cpos, rates, np.zeros_like(rates), definition=d)
        Jinv = K.cluster_jacobian_inverse(c, definition=d)
        rows = [3 * i + k for i in range(n) for k in range(2)]
        dense = np.einsum("bij,bj->bi", Jinv[:, rows][:, :, list(K.position_index(n))], rates)
        np.testing.assert_allclose(vel.reshape(3, 2 * n), dense, atol=1e-12)


@pytest.mark.parametrize("n", (3, 8))
def test_jet_accelerations_match_finite_differences_of_velocities(n):
    tr = ClusterTrajectory.frame(Signal(0.1, 0.02), Signal(terms=((0.8, 0.1, 0.0),)),
                                 Signal(0.2, terms=((0.3, 0.2, 1.0),)),
                                 F.formation_shape(F.preset_positions("polygon", n), "frame")[1])
    t, h = 3.7, 1e-5
    ref = robot_references(tr, np.array([t - h, t, t + h]))
    np.testing.assert_allclose((ref.positions[2] - ref.positions[0]) / (2 * h),
                               ref.velocities[1], atol=1e-8)
    np.testing.assert_allclose((ref.velocities[2] - ref.velocities[0]) / (2 * h),
                               ref.accelerations[1], atol=1e-7)


def test_frame_and_triangle_share_centroid_angle_and_headings_at_n3():
    rng = np.random.default_rng(3)
    tri = np.column_stack([rng.uniform(0.3, 1.0, 50), rng.uniform(0.3, 1.0, 50),
                           rng.uniform(0.3, 2.8, 50) * rng.choice([-1, 1], 50)])
    c = np.zeros((50, 9))
    c[:, :3] = rng.normal(size=(50, 3))
    c[:, 3:6] = rng.uniform(-np.pi, np.pi, (50, 3))
    c[:, 6:] = tri
    P = K.cluster_inverse(c, definition="triangle")
    cf = K.cluster_forward(P, definition="frame")
    np.testing.assert_allclose(cf[:, :6], c[:, :6], atol=1e-12)  # x_c, y_c, θ_c, φ_i
    np.testing.assert_allclose(K.cluster_inverse(cf, definition="frame")[..., :2],
                               P[..., :2], atol=1e-12)


def test_frame_at_n2_is_the_pair():
    P = _poses(2, batch=20)
    np.testing.assert_allclose(K.cluster_forward(P, definition="frame"),
                               K.cluster_forward(P, definition="pair"), atol=1e-14)


def test_frame_local_coordinates_mean_what_the_spec_says():
    # robot 1 due north of the centroid: θ_c = 0, e_x = +x, e_y = +y
    xy = np.array([[0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [1.0, 0.0]])
    c = K.cluster_forward(np.column_stack([xy, np.zeros(4)]))
    assert K.cluster_names(4)[-5:] == ("d_1", "a_2", "b_2", "a_3", "b_3")
    np.testing.assert_allclose(c[[0, 1, 2]], 0.0, atol=1e-15)
    np.testing.assert_allclose(c[7:], [1.0, -1.0, 0.0, 0.0, -1.0], atol=1e-15)
    # rotate the formation 90° clockwise: θ_c = +π/2 (clockwise from +y), shape unchanged
    rot = xy @ np.array([[0.0, -1.0], [1.0, 0.0]])
    c2 = K.cluster_forward(np.column_stack([rot, np.zeros(4)]))
    assert c2[2] == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(c2[7:], c[7:], atol=1e-15)


def test_definition_and_count_errors_are_named():
    with pytest.raises(RangeError, match="'triangle' needs 3 robots"):
        K.cluster_forward(_poses(4), definition="triangle")
    with pytest.raises(RangeError, match="expected one of"):
        K.cluster_forward(_poses(4), definition="hexagon")
    with pytest.raises(ShapeError, match="2 ≤ n ≤ 50"):
        K.cluster_forward(np.zeros((51, 3)))
    P = _poses(5, batch=1)[0]
    P[0, :2] = P[1:, :2].mean(axis=0)  # robot 1 onto the centroid
    with pytest.raises(SingularFormationError, match="robot 1 lies on the centroid"):
        K.cluster_forward(P)
    bad = K.cluster_forward(_poses(5))
    bad[0, 8] = -0.1  # d_1
    with pytest.raises(RangeError, match="d_1"):
        K.cluster_inverse(bad)


# ---------------------------------------------------------------------------------------
# S_G for n robots


@pytest.mark.parametrize("n", (3, 4, 6, 10, 20))
def test_paper_pattern_eigenvalues_follow_the_block_formula(n):
    mu, mub, b, bb = 1.2, -0.1, 0.9, -0.05
    S = paper_sync_matrix(n, mu, mub, b, bb)
    block = np.array([[mu, mub * math.sqrt(n - 1)], [mub * math.sqrt(n - 1), b + (n - 2) * bb]])
    want = np.sort(np.concatenate([np.full(n - 2, b - bb), np.linalg.eigvalsh(block)]))
    np.testing.assert_allclose(np.linalg.eigvalsh(S), want, atol=1e-12)
    if n == 3:
        np.testing.assert_array_equal(S, cs.Gains(mu=mu, mu_bar=mub, beta_g=b,
                                                  beta_bar=bb).sync_matrix(3))


def test_graph_coupling_is_a_laplacian_shift_and_validates_edges():
    S = graph_sync_matrix(6, 1.0, "ring", 0.3)
    assert np.allclose(np.diag(S), 1.0) and np.allclose(S, S.T)
    assert np.count_nonzero(S - np.diag(np.diag(S))) == 12  # 6 edges, both ways
    lam = np.linalg.eigvalsh(S)
    ring = 1.0 - 0.6 * np.cos(2 * np.pi * np.arange(6) / 6)  # σ − 2w cos(2πk/n)
    np.testing.assert_allclose(lam, np.sort(ring), atol=1e-12)
    assert len(graph_edges(5, "complete")) == 10 and len(graph_edges(5, "path")) == 4
    with pytest.raises(RangeError, match=r"edges\[1\]: robots must be in \[1, 4\]"):
        graph_sync_matrix(4, 1.0, [[1, 2], [2, 5]])
    with pytest.raises(RangeError, match="itself"):
        graph_sync_matrix(4, 1.0, [[2, 2]])
    with pytest.raises(ShapeError, match="one per edge"):
        graph_sync_matrix(4, 1.0, "ring", [0.1, 0.2])


def test_explicit_sync_matrix_size_symmetry_and_uncoupled():
    S = graph_sync_matrix(6, 1.0, "ring", 0.3)
    g = cs.Gains(S_G=S)
    np.testing.assert_array_equal(g.sync_matrix(6), S)
    assert g.beta_g == 1.0 and g.coupling == "matrix"
    with pytest.raises(ShapeError, match="expected a 3 × 3 matrix for n = 3"):
        g.sync_matrix(3)
    np.testing.assert_array_equal(g.uncoupled().sync_matrix(6), np.eye(6))
    asym = S.copy()
    asym[0, 1] = 0.5
    with pytest.raises(RangeError, match="symmetric"):
        cs.Gains(S_G=asym)


# ---------------------------------------------------------------------------------------
# blends and formations


def test_blend_is_a_c2_quintic_step():
    s = Signal(0.5) + blend(-0.2, 10.0, 4.0)
    t = np.linspace(8.0, 16.0, 8001)
    v, d1, d2 = s.evaluate(t)
    assert v[0] == 0.5 and v[-1] == pytest.approx(0.3, abs=1e-15)
    h = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(v, h)[1:-1], d1[1:-1], atol=1e-6)
    # the third derivative jumps at the joints: central differences of d1 are O(h) there
    np.testing.assert_allclose(np.gradient(d1, h)[1:-1], d2[1:-1], atol=2e-4)
    # continuous value, slope and curvature at both joints (C²)
    for t0 in (10.0, 14.0):
        a, b = s.evaluate(np.array([t0 - 1e-9, t0 + 1e-9]))[1:]
        assert abs(a[0] - a[1]) < 1e-8 and abs(b[0] - b[1]) < 1e-7
    assert v.min() >= 0.3 - 1e-15 and v.max() <= 0.5  # monotone: no overshoot
    lo, hi = s.bounds()
    assert lo == pytest.approx(0.3) and hi == pytest.approx(0.5)
    with pytest.raises(RangeError, match="duration"):
        blend(1.0, 0.0, 0.0)


def test_negative_frequencies_are_stored_as_the_equal_positive_term():
    a = Signal(terms=((0.3, -0.5, 0.2),))
    assert a.terms == ((-0.3, 0.5, -0.2),)
    t = np.linspace(0, 20, 101)
    np.testing.assert_allclose(a.evaluate(t)[0], 0.3 * np.sin(-0.5 * t + 0.2), atol=1e-15)


@pytest.mark.parametrize("shape", F.PRESETS)
@pytest.mark.parametrize("n", (4, 6, 7, 20))
def test_presets_keep_robots_apart_and_robot_one_off_the_centroid(shape, n):
    xy = F.check_formation(F.preset_positions(shape, n))
    assert xy.shape == (n, 2)
    np.testing.assert_allclose(xy.mean(axis=0), 0.0, atol=1e-12)
    dist, _ = pair_distances(xy)
    assert dist >= 0.5 - 1e-9 or shape == "wedge"  # neighbours 0.5 m apart by default
    th, s = F.formation_shape(xy)
    P = K.cluster_inverse(np.concatenate([[0.0, 0.0, th], np.zeros(n), s]))
    np.testing.assert_allclose(P[:, :2], xy, atol=1e-12)  # the formation is exactly kept


def test_polygon_preset_is_regular_with_robot_one_on_top():
    xy = F.preset_positions("polygon", 6, radius=0.6)
    np.testing.assert_allclose(np.hypot(*xy.T), 0.6)
    assert xy[0, 0] == pytest.approx(0.0, abs=1e-15) and xy[0, 1] == pytest.approx(0.6)
    (ax, ay), (bx, by) = xy[1] - xy[0], xy[2] - xy[0]
    assert ax * by - ay * bx > 0  # counter-clockwise numbering
    assert F.formation_shape(xy)[0] == pytest.approx(0.0, abs=1e-15)


def test_check_formation_names_the_close_pair_and_robot_one_at_the_centroid():
    xy = F.preset_positions("line", 5)
    xy[3] = xy[2] + [0.1, 0.0]
    with pytest.raises(RangeError, match=r"robots 3 and 4 are 0\.1 m apart"):
        F.check_formation(xy)
    with pytest.raises(RangeError, match="robot 1 is 0 m from the centroid"):
        F.check_formation([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


def test_morph_reaches_each_formation_and_is_c2():
    n = 6
    poly = F.preset_positions("polygon", n, radius=0.8)
    c, s = math.cos(0.5), math.sin(0.5)
    big = 1.5 * poly @ np.array([[c, s], [-s, c]])  # larger and turned 0.5 rad: θ_c blends
    steps = [F.MorphStep(10.0, 8.0, big), F.MorphStep(30.0, 8.0, poly)]
    tr = F.formation_trajectory(0.0, 0.0, 0.0, poly, steps)
    pos = robot_references(tr, np.array([0.0, 20.0, 40.0])).positions
    np.testing.assert_allclose(pos[0], poly, atol=1e-12)
    np.testing.assert_allclose(pos[1], big, atol=1e-12)
    np.testing.assert_allclose(pos[2], poly, atol=1e-12)
    assert F.check_trajectory_spacing(tr, np.linspace(0, 40, 801)) == []
    # C²: every desired robot acceleration is continuous across the blend joints
    for t0 in (10.0, 18.0, 30.0, 38.0):
        acc = robot_references(tr, np.array([t0 - 1e-7, t0 + 1e-7])).accelerations
        assert np.abs(acc[1] - acc[0]).max() < 1e-5
    # a line abreast → polygon morph makes robots 5 and 6 cross: the check says so
    line = F.preset_positions("line", n)
    cross = F.formation_trajectory(0.0, 0.0, 0.0, line, [F.MorphStep(1.0, 8.0, poly)])
    bad = F.check_trajectory_spacing(cross, np.linspace(0, 10, 1001))
    assert bad and "robots 5 and 6" in bad[0]
    with pytest.raises(RangeError, match=r"morph\[1\].start"):
        F.formation_trajectory(0.0, 0.0, 0.0, poly, [steps[0], F.MorphStep(12.0, 2.0, poly)])
    squeezed = F.preset_positions("polygon", n, radius=0.2)
    bad = F.formation_trajectory(0.0, 0.0, 0.0, poly, [F.MorphStep(1.0, 2.0, squeezed)])
    assert "closer than 0.3 m" in F.check_trajectory_spacing(bad, np.linspace(0, 4, 81))[0]


def test_the_codes_type_gates_the_frame_kernels():
    """kernel_code: int64 only for the frame definition, which the kernels' frame branch
    needs (an int32 code compiles it as a no-op: tests/test_compile_notice.py checks that a
    triangle run compiles no frame kernel). Batches follow the same rule, and a frame batch
    computes with the frame kernels (the round trips above would fail otherwise)."""
    from clustersync.controllers import stack_params

    assert [type(K.kernel_code(c)) for c in (K.DEF_TRIANGLE, K.DEF_PAIR, K.DEF_FRAME)] == \
        [np.int32, np.int32, np.int64]
    for name, dtype in (("s1", np.int32), ("pair", np.int32), ("s1-frame", np.int64),
                        ("hex6", np.int64)):
        s = cs.load_scenario(name)
        assert stack_params([s.controller_config()]).definition.dtype == dtype, name
    P = np.array([[[0.0, 0.3, 0.0], [-0.25, -0.15, 0.0], [0.25, -0.15, 0.0]]])
    tri, frame = K.cluster_forward(P), K.cluster_forward(P, definition="frame")
    assert np.allclose(tri[..., :3], frame[..., :3])  # centroid and θ_c agree (spec)
    assert not np.allclose(tri[..., 6:], frame[..., 6:])  # the shapes are the frame's
