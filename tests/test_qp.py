"""The safety filter's QP solver (clustersync.qp) against reference solvers and by its KKT
conditions: random polytopes, filter-shaped instances, degenerate and infeasible ones, edge
cases, input errors, determinism.

Reference: DAQP (a dual active-set solver in C) with its primal tolerance scaled to the
problem (its tolerance is absolute), and OSQP where DAQP fails on an instance that is
feasible by construction (DAQP does, rarely, on degenerate vertices: counted, bounded).
"""

from __future__ import annotations

import math

import daqp
import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from clustersync.errors import RangeError, ShapeError
from clustersync.qp import (
    QP_BAD_INPUT,
    QP_INFEASIBLE,
    QP_MAX_ITER,
    QP_OK,
    QP_STATUS_NAMES,
    QPResult,
    make_qp_workspace,
    project,
    project_kernel,
)

# the filter's geometry (spec/safety-filter.md, TurtleBot3 Burger)
ELL, R_ROBOT, MARGIN = 0.05, 0.105, 0.05
D_SAFE = 2 * R_ROBOT + 2 * ELL + MARGIN
WHEEL_SEP, V_WHEEL = 0.160, 0.22

FEASIBLE, INFEASIBLE, UNKNOWN = "feasible", "infeasible", "unknown"


# ---------------------------------------------------------------------------------------
# instances: (x0, A, b, kind) batches of one shape, kind known by construction or not


def _random_feasible(rng, nb, nv, m, tight=0.3, centre=False):
    """Random polytopes around a random point p (b ≥ A p; a fraction ``tight`` of the rows
    through p), x0 away from p."""
    p = rng.normal(0, 1, (nb, 1, nv))
    A = rng.normal(0, 1, (nb, m, nv))
    slack = rng.exponential(1.0, (nb, m)) * (rng.random((nb, m)) > tight)
    b = np.einsum("bmk,bnk->bm", A, p) + slack
    x0 = p[:, 0] + rng.normal(0, 3, (nb, nv))
    return (x0, A, b, p) if centre else (x0, A, b)


def _filter_one(rng, n, n_obst, apart):
    """A CBF QP in ż (2n): robot pairs, circles (moving), 4 wheel limits per robot."""
    gamma = rng.uniform(0.5, 5.0)
    side = D_SAFE * math.sqrt(n) * rng.uniform(1.0, 3.0)
    for _ in range(1000):  # robots apart (all h ≥ 0): ż = 0 is then feasible
        z = rng.uniform(-side, side, (n, 2))
        gap = np.linalg.norm(z[:, None] - z[None], axis=-1) + np.eye(n) * 1e9
        if gap.min() > D_SAFE or not apart:
            break
    rows, rhs = [], []
    for i in range(n):
        for j in range(i + 1, n):
            dz = z[i] - z[j]
            a = np.zeros(2 * n)
            a[2 * i:2 * i + 2], a[2 * j:2 * j + 2] = -2 * dz, 2 * dz
            rows.append(a)
            rhs.append(gamma * (dz @ dz - D_SAFE**2))
    for _ in range(n_obst):
        ro = rng.uniform(0.1, 0.5)
        reach = ro + R_ROBOT + ELL + MARGIN
        for _ in range(1000):
            o = rng.uniform(-side, side, 2)
            if np.linalg.norm(z - o, axis=1).min() > reach or not apart:
                break
        ov = rng.normal(0, 0.05, 2)
        for i in range(n):
            dz = z[i] - o
            a = np.zeros(2 * n)
            a[2 * i:2 * i + 2] = -2 * dz
            rows.append(a)
            rhs.append(gamma * (dz @ dz - reach**2) - 2 * dz @ ov)
    q = rng.uniform(-math.pi, math.pi, n)
    for i in range(n):  # |v ± ω b/2| ≤ v_wheel with (v, ω) = M(q)⁻¹ ż
        v = np.array([math.cos(q[i]), math.sin(q[i])])
        w = np.array([-math.sin(q[i]), math.cos(q[i])]) / ELL
        for sw in (1.0, -1.0):
            for sg in (1.0, -1.0):
                a = np.zeros(2 * n)
                a[2 * i:2 * i + 2] = sg * (v + sw * w * WHEEL_SEP / 2)
                rows.append(a)
                rhs.append(V_WHEEL)
    x0 = (-z * rng.uniform(0.1, 1.0) + rng.normal(0, 0.2, (n, 2))).ravel()  # to the middle
    return x0, np.array(rows), np.array(rhs)


def _filter(rng, nb, n, n_obst, apart):
    """A batch; with ``apart``, feasible by construction (b ≥ 0: standing still is safe,
    which a moving obstacle can deny: those are drawn again)."""
    out = []
    while len(out) < nb:
        x0, A, b = _filter_one(rng, n, n_obst, apart)
        if b.min() >= 0 or not apart:
            out.append((x0, A, b))
    x0, A, b = zip(*out, strict=True)
    return np.array(x0), np.array(A), np.array(b)


def _degenerate(rng, nb, nv, m, how):
    """Feasible by construction, with dependent rows where the optimum is."""
    x0, A, b, p = _random_feasible(rng, nb, nv, m, tight=0.6, centre=True)
    k = max(1, m // 3)
    idx = rng.integers(0, m, (nb, k))
    Ai = np.take_along_axis(A, idx[..., None], 1)
    bi = np.take_along_axis(b, idx, 1)
    if how == "duplicate":
        A, b = np.concatenate([A, Ai], 1), np.concatenate([b, bi], 1)
    elif how == "scaled":  # parallel: the same half-space, rows of other lengths
        s = 10.0 ** rng.uniform(-3, 3, (nb, k))
        A, b = np.concatenate([A, Ai * s[..., None]], 1), np.concatenate([b, bi * s], 1)
    elif how == "combination":  # c₁a_i + c₂a_j ≤ c₁b_i + c₂b_j: redundant, tight with them
        jdx = rng.integers(0, m, (nb, k))
        Aj = np.take_along_axis(A, jdx[..., None], 1)
        bj = np.take_along_axis(b, jdx, 1)
        c1, c2 = rng.uniform(0, 2, (2, nb, k))
        A = np.concatenate([A, c1[..., None] * Ai + c2[..., None] * Aj], 1)
        b = np.concatenate([b, c1 * bi + c2 * bj], 1)
    elif how == "vertex":  # nv + k hyperplanes through one point (more than can be active)
        p = rng.normal(0, 1, (nb, 1, nv))
        extra = rng.normal(0, 1, (nb, nv + k, nv))
        slack = rng.exponential(1.0, (nb, m)) * (rng.random((nb, m)) > 0.5)
        b = np.concatenate([np.einsum("bmk,bnk->bm", A, p) + slack,
                            np.einsum("bmk,bnk->bm", extra, p)], 1)
        A = np.concatenate([A, extra], 1)
        x0 = p[:, 0] + rng.normal(0, 3, (nb, nv))
    elif how == "near-parallel":  # copies tilted by 1e-6..1e-2 rad, tight where they were
        eps = 10.0 ** rng.uniform(-6, -2, (nb, k, 1))
        tilt = Ai + eps * np.linalg.norm(Ai, axis=-1, keepdims=True) * rng.normal(0, 1, Ai.shape)
        btilt = np.einsum("bmk,bnk->bm", tilt, p) + (bi - np.einsum("bmk,bnk->bm", Ai, p))
        A, b = np.concatenate([A, tilt], 1), np.concatenate([b, btilt], 1)
    perm = np.argsort(rng.random((nb, A.shape[1])), axis=1)  # rows in random order
    return x0, np.take_along_axis(A, perm[..., None], 1), np.take_along_axis(b, perm, 1)


def _infeasible(rng, nb, nv, m, how):
    """A feasible polytope plus rows that cannot hold together."""
    x0, A, b = _random_feasible(rng, nb, nv, m)
    if how == "opposite":  # a·x ≤ −1 and −a·x ≤ −1
        a = rng.normal(0, 1, (nb, 1, nv))
        A = np.concatenate([A, a, -a], 1)
        b = np.concatenate([b, -np.ones((nb, 2))], 1)
    elif how == "farkas":  # Σ c_i a_i = 0 with c > 0 and Σ c_i b_i < 0
        k = min(nv + 1, 6)
        G = rng.normal(0, 1, (nb, k, nv))
        c = rng.uniform(0.2, 2.0, (nb, k))
        G[:, -1] = -np.einsum("bk,bkn->bn", c[:, :-1], G[:, :-1]) / c[:, -1:]
        g = rng.normal(0, 1, (nb, k))
        g -= ((c * g).sum(1) + rng.uniform(0.01, 1.0, nb))[:, None] / c.sum(1)[:, None]
        A, b = np.concatenate([A, G], 1), np.concatenate([b, g], 1)
    elif how == "zero-row":  # 0·x ≤ b < 0
        A = np.concatenate([A, np.zeros((nb, 1, nv))], 1)
        b = np.concatenate([b, -rng.uniform(1e-3, 1.0, (nb, 1))], 1)
    perm = np.argsort(rng.random((nb, A.shape[1])), axis=1)
    return x0, np.take_along_axis(A, perm[..., None], 1), np.take_along_axis(b, perm, 1)


def instances(seed: int, total: int):
    """Batches (x0, A, b, kind, family) adding up to ``total`` instances, mixed: 30 %
    random polytopes, 30 % filter-shaped (a fifth with overlapping robots, feasibility
    unknown), 20 % degenerate, 20 % infeasible; each with a random scale 10^[−6, 6]."""
    rng = np.random.default_rng(seed)
    nb = 25
    out = []
    count = 0
    while count < total:
        roll = rng.random()
        if roll < 0.3:
            nv = int(rng.integers(1, 31))
            m = int(rng.integers(0, 4 * nv + 1))
            batch, kind, fam = _random_feasible(rng, nb, nv, m), FEASIBLE, "random"
        elif roll < 0.6:
            n = int(rng.choice([2, 3, 3, 4, 5, 6, 8, 10]))
            apart = rng.random() > 0.2
            batch = _filter(rng, nb, n, int(rng.integers(0, 3)), apart)
            kind, fam = (FEASIBLE if apart else UNKNOWN), f"filter n={n}"
        elif roll < 0.8:
            how = str(rng.choice(["duplicate", "scaled", "combination", "vertex",
                                  "near-parallel"]))
            nv = int(rng.integers(2, 21))
            m = int(rng.integers(1, 3 * nv))
            batch, kind, fam = _degenerate(rng, nb, nv, m, how), FEASIBLE, how
        else:
            how = str(rng.choice(["opposite", "farkas", "zero-row"]))
            nv = int(rng.integers(2, 21))
            m = int(rng.integers(0, 3 * nv))
            batch, kind, fam = _infeasible(rng, nb, nv, m, how), INFEASIBLE, how
        x0, A, b = batch
        scale = 10.0 ** rng.uniform(-6, 6) if rng.random() < 0.25 else 1.0
        out.append((x0 * scale, A, b * scale, kind, fam))
        count += nb
    return out


# ---------------------------------------------------------------------------------------
# references and checks


def _scale(x0, A, b):
    nrm = np.linalg.norm(A, axis=1)
    bh = np.abs(b[nrm > 0] / nrm[nrm > 0])
    return max(np.abs(x0).max(initial=0.0), bh.max(initial=0.0), 1e-300)


def daqp_solve(x0, A, b, rel_tol=1e-9):
    """DAQP on ½xᵀx − x0ᵀx, A x ≤ b: (x, feasible?) or (None, None) if it failed."""
    m = A.shape[0]
    if m == 0:
        return x0.copy(), True
    x, _, flag, _ = daqp.solve(np.eye(x0.size), -x0, A, b, np.full(m, -np.inf),
                               np.zeros(m, np.int32), primal_tol=rel_tol * _scale(x0, A, b))
    if flag == 1:
        return x, True
    return (None, False) if flag == -1 else (None, None)


def osqp_solve(x0, A, b):
    """OSQP (polished) on the same problem: (x, feasible?)."""
    nv = x0.size
    prob = osqp.OSQP()
    sc = _scale(x0, A, b)
    prob.setup(sp.identity(nv, format="csc"), -x0, sp.csc_matrix(A), np.full(A.shape[0], -np.inf),
               b, eps_abs=1e-12 * sc, eps_rel=1e-12, eps_prim_inf=1e-9, polishing=True,
               max_iter=200000, verbose=False)
    res = prob.solve(raise_error=False)  # infeasible instances are a status, not an error
    status = str(res.info.status).lower()
    return (res.x, True) if "solved" in status and "inaccurate" not in status else (None, False)


def check_kkt(x0, A, b, x, lam, active, tol=1e-9):
    """Stationarity, dual and primal feasibility, complementary slackness, relative to
    the scale of the problem (and, for stationarity, of the multipliers)."""
    nrm = np.linalg.norm(A, axis=1)
    sc = max(np.abs(x0).max(), np.abs(x).max(), 1e-300)
    assert np.all(lam >= 0)
    assert np.all(lam[~active] == 0)
    resid = x - x0 + A.T @ lam
    assert np.abs(resid).max() <= tol * (sc + (lam * nrm).sum())
    live = nrm > 0
    dist = (A @ x - b)[live] / nrm[live]
    assert dist.max(initial=0.0) <= tol * sc  # primal feasibility
    assert np.abs(dist[active[live]]).max(initial=0.0) <= tol * sc  # active rows are tight


def _compare_batches(seed: int, total: int):
    """Solve every instance by ours (one compiled batch call per shape) and by DAQP."""
    stats = {"instances": 0, "feasible": 0, "infeasible": 0, "daqp_failed": 0,
             "max_dx": 0.0, "max_iter": 0}
    for x0s, As, bs, kind, fam in instances(seed, total):
        res = project(x0s, As, bs)
        assert not np.any(res.status == QP_MAX_ITER), fam
        assert not np.any(res.status == QP_BAD_INPUT), fam
        for i in range(x0s.shape[0]):
            x0, A, b = x0s[i], As[i], bs[i]
            st = int(res.status[i])
            stats["instances"] += 1
            stats["max_iter"] = max(stats["max_iter"], int(res.iterations[i]))
            xr, feasible = daqp_solve(x0, A, b)
            if feasible is None or (kind == FEASIBLE and not feasible):
                # DAQP failed on a problem we know to be feasible, or gave no verdict:
                # OSQP decides (and checks ours)
                stats["daqp_failed"] += 1
                xr, feasible = osqp_solve(x0, A, b)
                if kind == FEASIBLE:
                    assert feasible, (fam, "OSQP too")
            if kind == INFEASIBLE:
                assert not feasible, (fam, "the reference solved an infeasible instance")
            assert (st == QP_INFEASIBLE) == (not feasible), (fam, st, feasible)
            if st == QP_OK:
                stats["feasible"] += 1
                check_kkt(x0, A, b, res.x[i], res.multipliers[i], res.active[i])
                sc = max(np.abs(x0).max(), np.abs(xr).max(), 1e-300)
                dx = np.abs(res.x[i] - xr).max() / sc
                stats["max_dx"] = max(stats["max_dx"], dx)
                assert dx <= 1e-8, (fam, dx)
            else:
                stats["infeasible"] += 1
    return stats


def test_against_daqp_1000():
    stats = _compare_batches(seed=1, total=1000)
    assert stats["instances"] >= 1000
    assert stats["infeasible"] >= 150 and stats["feasible"] >= 600  # the mix is a mix
    assert stats["daqp_failed"] <= 0.01 * stats["instances"]


@pytest.mark.slow
def test_against_daqp_10000():
    stats = _compare_batches(seed=2, total=10000)
    assert stats["instances"] >= 10000
    assert stats["infeasible"] >= 1500 and stats["feasible"] >= 6000
    assert stats["daqp_failed"] <= 0.01 * stats["instances"]


def test_against_osqp_filter_shaped():
    """A second reference on the instances the filter produces."""
    rng = np.random.default_rng(3)
    for n in (2, 3, 6, 10):
        x0s, As, bs = _filter(rng, 20, n, 2, apart=True)
        res = project(x0s, As, bs)
        assert np.all(res.status == QP_OK)
        for i in range(20):
            xr, feasible = osqp_solve(x0s[i], As[i], bs[i])
            assert feasible
            assert np.abs(res.x[i] - xr).max() <= 1e-8 * max(1.0, np.abs(xr).max())


# ---------------------------------------------------------------------------------------
# edge cases


def test_no_constraints_and_feasible_start():
    x0 = np.array([0.3, -1.2, 4.0])
    r = project(x0, np.zeros((0, 3)), np.zeros(0))
    assert r.ok and r.status_name == "ok" and r.iterations == 0
    assert r.x.tobytes() == x0.tobytes() and r.multipliers.shape == (0,)
    r = project(x0, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], [1.0, 0.0])  # x0 inside
    assert r.x.tobytes() == x0.tobytes() and np.all(r.multipliers == 0) and r.iterations == 0


def test_half_space_and_box():
    r = project([2.0, 3.0], [[1.0, 1.0]], [1.0])  # onto x + y = 1
    np.testing.assert_allclose(r.x, [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(r.multipliers, [2.0], rtol=1e-15)
    box = np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1]])
    r = project([5.0, -0.5], box, [1.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(r.x, [1.0, -0.5], atol=1e-15)
    assert r.active.tolist() == [True, False, False, False]


def test_duplicate_parallel_and_combined_rows():
    a = np.array([1.0, 2.0, -1.0])
    x0 = np.array([3.0, 1.0, 0.0])
    single = project(x0, a[None], [0.5])
    for A, b in (([a, a, a], [0.5, 0.5, 0.5]),  # duplicates
                 ([a, 3 * a, 1e-3 * a], [0.5, 1.5, 5e-4]),  # the same half-space, scaled
                 ([a, 2 * a], [0.5, 3.0])):  # parallel, one looser
        r = project(x0, A, b)
        assert r.ok
        np.testing.assert_allclose(r.x, single.x, atol=1e-14)
        # the multipliers may split between copies, their sum (per unit normal) may not
        lam_unit = r.multipliers * np.linalg.norm(A, axis=1)
        np.testing.assert_allclose(lam_unit.sum(), single.multipliers[0] * np.linalg.norm(a),
                                   rtol=1e-12)
    # a slab of width 0: a·x ≤ 0.5 and −a·x ≤ −0.5, i.e. the hyperplane a·x = 0.5
    r = project(x0, [a, -a], [0.5, -0.5])
    assert r.ok
    np.testing.assert_allclose(r.x, single.x, atol=1e-14)
    # a third row that is the sum of two others, all tight at the optimum (a vertex)
    A = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    r = project([1.0, 1.0], A, [0.0, 0.0, 0.0])
    assert r.ok
    np.testing.assert_allclose(r.x, [0.0, 0.0], atol=1e-15)
    check_kkt(np.array([1.0, 1.0]), A, np.zeros(3), r.x, r.multipliers, r.active)


def test_degenerate_vertex():
    """Eight lines through one point of the plane: at most two can be active."""
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False) + 0.1
    A = np.stack([np.cos(ang), np.sin(ang)], 1)
    A = A[A @ [1.0, 1.0] > 0]  # the half-planes that cut x0 = (1, 1) off
    p = np.array([0.2, -0.3])
    r = project([1.0, 1.0], A, A @ p)
    assert r.ok and r.active.sum() <= 2
    np.testing.assert_allclose(r.x, p, atol=1e-14)


def test_infeasible_and_zero_rows():
    a = np.array([0.6, -0.8])
    r = project([0.0, 0.0], [a, -a], [-1.0, -1.0])
    assert r.status == QP_INFEASIBLE and r.status_name == "infeasible" and not r.ok
    # 0·x ≤ b: holds iff b ≥ 0
    r = project([1.0, 2.0], [[0.0, 0.0], [1.0, 0.0]], [0.0, 0.5])
    assert r.ok and r.multipliers[0] == 0 and not r.active[0]
    np.testing.assert_allclose(r.x, [0.5, 2.0])
    assert project([1.0, 2.0], [[0.0, 0.0]], [-1e-300]).status == QP_INFEASIBLE
    # three half-planes whose normals sum to zero, right-hand sides to less
    A = np.array([[1.0, 0.0], [-0.5, math.sqrt(3) / 2], [-0.5, -math.sqrt(3) / 2]])
    assert project([0.0, 0.0], A, [-0.1, 0.0, 0.0]).status == QP_INFEASIBLE
    r = project([0.0, 0.0], A, [0.1, 0.0, -0.1])  # Σb = 0: a single point
    assert r.ok
    np.testing.assert_allclose(r.x, [0.1, 0.1 / math.sqrt(3)], atol=1e-14)


@pytest.mark.parametrize("e", [-150, -100, -20, 20, 100, 150])
def test_huge_and_tiny_scales(e):
    rng = np.random.default_rng(e + 1000)
    x0, A, b = _random_feasible(rng, 30, 6, 15)
    ref = project(x0, A, b)
    s = 10.0**e
    r = project(x0 * s, A, b * s)  # the whole problem scaled
    assert np.all(r.status == QP_OK)
    np.testing.assert_allclose(r.x / s, ref.x, rtol=1e-10, atol=1e-10 * np.abs(ref.x).max())
    r = project(x0, A * s, b * s)  # the rows scaled: the same half-spaces
    assert np.all(r.status == QP_OK)
    np.testing.assert_allclose(r.x, ref.x, rtol=1e-10, atol=1e-10 * np.abs(ref.x).max())
    np.testing.assert_allclose(r.multipliers * s, ref.multipliers, rtol=1e-8,
                               atol=1e-10 * ref.multipliers.max())


def test_large_instance():
    """nv = 100, m = 2000: an upper end of the filter's sizes (50 robots, many obstacles)."""
    rng = np.random.default_rng(4)
    x0, A, b = _random_feasible(rng, 1, 100, 2000)
    r = project(x0[0], A[0], b[0])
    assert r.ok
    check_kkt(x0[0], A[0], b[0], r.x, r.multipliers, r.active)
    xr, feasible = daqp_solve(x0[0], A[0], b[0])
    assert feasible and np.abs(r.x - xr).max() <= 1e-8 * np.abs(xr).max()


# ---------------------------------------------------------------------------------------
# the kernel interface


def test_kernel_statuses_and_padding():
    ws = make_qp_workspace(2, 5)
    x, lam = np.empty(2), np.full(5, 7.0)
    A = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [9.0, 9.0], [9.0, 9.0]])
    b = np.array([0.0, 0.0, -1.0, -100.0, -100.0])  # rows 3, 4 ignored (m = 3)
    st, n_active, it = project_kernel(np.array([1.0, 1.0]), A, b, 3, x, lam, ws)
    assert (st, n_active, it) == (QP_OK, 1, 1)  # onto x + y ≤ −1, the other two then hold
    np.testing.assert_allclose(x, [-0.5, -0.5], atol=1e-15)
    np.testing.assert_allclose(lam, [0.0, 0.0, 1.5, 0.0, 0.0], atol=1e-15)
    st, n_active, it = project_kernel(np.array([5.0, 5.0]), A, b, 2, x, lam, ws)
    assert (st, n_active, it) == (QP_OK, 2, 2)  # the corner of x ≤ 0, y ≤ 0
    np.testing.assert_allclose(lam, [5.0, 5.0, 0.0, 0.0, 0.0], atol=1e-15)
    # the same workspace after another problem: the same bits
    first = x.copy(), lam.copy()
    project_kernel(np.array([-3.0, 8.0]), A, b, 5, x, lam, ws)
    project_kernel(np.array([5.0, 5.0]), A, b, 2, x, lam, ws)
    assert x.tobytes() == first[0].tobytes() and lam.tobytes() == first[1].tobytes()
    # non-finite input, sizes the workspace does not fit
    with np.errstate(invalid="ignore"):  # 0 · inf: a NaN on purpose
        a_inf = A * np.inf
    for bad in ((np.array([np.nan, 0.0]), A, b, 3), (np.array([0.0, 0.0]), a_inf, b, 3),
                (np.array([0.0, 0.0]), A, np.where(b < 0, np.nan, b), 3),
                (np.array([0.0, 0.0]), A, b, 6), (np.zeros(3), np.zeros((5, 3)), b, 3)):
        st, n_active, it = project_kernel(*bad, np.empty(bad[0].size), np.empty(5), ws)
        assert (st, n_active, it) == (QP_BAD_INPUT, 0, 0)
    # the iteration cap
    ws.settings[1] = 1
    st, _, it = project_kernel(np.array([5.0, 5.0]), A, b, 2, x, lam, ws)
    assert (st, it) == (QP_MAX_ITER, 1)  # the second step is refused
    assert QP_STATUS_NAMES[QP_MAX_ITER] == "max_iter"
    r = project([5.0, 5.0], A[:2], b[:2], max_iter=1)
    assert r.status == QP_MAX_ITER and r.status_name == "max_iter"
    assert project([5.0, 5.0], A[:2], b[:2], max_iter=2).ok


def test_deterministic():
    """Same instance, same bits: twice in one batch, in separate calls, and in a batch
    after other problems (the workspace reused)."""
    rng = np.random.default_rng(5)
    x0, A, b = _filter(rng, 8, 6, 2, apart=True)
    x0r, Ar, br = (np.concatenate([v, v[:1]]) for v in (x0, A, b))
    batch = project(x0r, Ar, br)
    one = project(x0[0], A[0], b[0])
    again = project(x0[0], A[0], b[0])
    for arr in (batch.x[-1], one.x, again.x):
        assert arr.tobytes() == batch.x[0].tobytes()
    assert batch.multipliers[-1].tobytes() == one.multipliers.tobytes()
    assert one.iterations == again.iterations == batch.iterations[0]


def test_batch_broadcasts():
    """Leading axes broadcast (one polytope, many points) and give the single solves."""
    rng = np.random.default_rng(6)
    _, A, b = _random_feasible(rng, 1, 4, 10)
    x0 = rng.normal(0, 3, (3, 5, 4))
    r = project(x0, A[0], b[0])
    assert r.x.shape == (3, 5, 4) and r.status.shape == (3, 5)
    assert r.multipliers.shape == r.active.shape == (3, 5, 10)
    assert r.ok.shape == (3, 5) and r.status_name.shape == (3, 5)
    single = project(x0[2, 1], A[0], b[0])
    assert single.x.tobytes() == r.x[2, 1].tobytes()
    assert isinstance(single, QPResult) and single.status.shape == ()


@pytest.mark.parametrize("args, kwargs, error, message", [
    ((1.0, [[1.0]], [1.0]), {}, ShapeError, "x0: expected shape (..., nv) with nv ≥ 1"),
    ((np.zeros(0), np.zeros((1, 0)), [1.0]), {}, ShapeError, "x0: expected shape"),
    (([1.0, 2.0], [[1.0, 2.0, 3.0]], [1.0]), {}, ShapeError,
     "A: expected shape (..., m, 2) (nv = 2 from x0), got shape (1, 3)"),
    (([1.0, 2.0], [1.0, 2.0], [1.0]), {}, ShapeError, "A: expected shape (..., m, 2)"),
    (([1.0, 2.0], [[1.0, 2.0]], [1.0, 2.0]), {}, ShapeError,
     "b: expected shape (..., 1) (m = 1 rows of A), got shape (2,)"),
    ((np.zeros((3, 2)), np.zeros((4, 1, 2)), np.zeros(1)), {}, ShapeError,
     "x0, A, b: leading (batch) axes (3,), (4,), () do not broadcast"),
    ((["a", 2.0], [[1.0, 2.0]], [1.0]), {}, ShapeError, "x0: expected a numeric array"),
    (([np.nan, 2.0], [[1.0, 2.0]], [1.0]), {}, RangeError, "x0: expected finite values"),
    (([1.0, 2.0], [[1.0, np.inf]], [1.0]), {}, RangeError, "A: expected finite values"),
    (([1.0, 2.0], [[1.0, 2.0]], [np.nan]), {}, RangeError, "b: expected finite values"),
    (([1.0, 2.0], [[1.0, 2.0]], [1.0]), {"tol": 0.1}, RangeError,
     "tol: expected a relative tolerance in [1e-15, 0.001], got 0.1"),
    (([1.0, 2.0], [[1.0, 2.0]], [1.0]), {"tol": "x"}, RangeError, "tol: expected a number"),
    (([1.0, 2.0], [[1.0, 2.0]], [1.0]), {"max_iter": 0}, RangeError,
     "max_iter: expected an integer in [1, 1e9] or None, got 0"),
])
def test_project_errors(args, kwargs, error, message):
    with pytest.raises(error) as info:
        project(*args, **kwargs)
    assert message in str(info.value)
    assert "\n" not in str(info.value)
