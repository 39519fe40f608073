"""The safety filter's QP solver (clustersync.qp) against DAQP: time per solve.

    python benchmarks/qp.py                  # n = 3, 6, 10, 20 robots, filter-shaped
    python benchmarks/qp.py --n 3 --inline   # also: LLVM-inlined vs a plain kernel

Instances: the filter's QP in ż (2n variables) for n TurtleBot3 Burgers placed at random at
least the safe distance apart, with two moving circular obstacles: n(n − 1)/2 pair rows,
2n obstacle rows, 4n wheel-limit rows; nominal commands toward the middle (so that pair
and wheel rows bind). Ours runs as the closed loop calls it: ``project_kernel`` from a
compiled loop, each instance solved ``--reps`` times; the time per solve is the thread's
CPU time (``time.thread_time``: other processes on a shared machine disturb it less than
the wall clock) over the reps, and the table gives the median (and 90th percentile) over
the instances. DAQP: ``daqp.solve`` from Python (wall clock per call, median) and its own
C solve time (``info["solve_time"]``, median). ``max dx`` is the largest difference of the
two solutions, relative to ‖x‖∞.

``--inline`` times one loop compile (the callee cached) and the solve for the kernel as
shipped (``inline="always"``) and for the same source compiled as a plain kernel.
"""

from __future__ import annotations

import argparse
import math
import time

import daqp
import numpy as np
from numba import njit

from clustersync.qp import QP_OK, make_qp_workspace, project_kernel

ELL, R_ROBOT, MARGIN = 0.05, 0.105, 0.05
D_SAFE = 2 * R_ROBOT + 2 * ELL + MARGIN
WHEEL_SEP, V_WHEEL = 0.160, 0.22


def filter_instance(rng, n, n_obst=2):
    """(x0, A, b) of the filter's QP for n robots (see the module docstring); feasible
    (b ≥ 0: standing still is safe)."""
    while True:
        x0, A, b = _instance(rng, n, n_obst)
        if b.min() >= 0:
            return x0, A, b


def _instance(rng, n, n_obst):
    gamma = rng.uniform(0.5, 5.0)
    side = D_SAFE * math.sqrt(n) * rng.uniform(1.0, 3.0)
    for _ in range(1000):
        z = rng.uniform(-side, side, (n, 2))
        gap = np.linalg.norm(z[:, None] - z[None], axis=-1) + np.eye(n) * 1e9
        if gap.min() > D_SAFE:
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
            if np.linalg.norm(z - o, axis=1).min() > reach:
                break
        ov = rng.normal(0, 0.05, 2)
        for i in range(n):
            dz = z[i] - o
            a = np.zeros(2 * n)
            a[2 * i:2 * i + 2] = -2 * dz
            rows.append(a)
            rhs.append(gamma * (dz @ dz - reach**2) - 2 * dz @ ov)
    q = rng.uniform(-math.pi, math.pi, n)
    for i in range(n):
        v = np.array([math.cos(q[i]), math.sin(q[i])])
        w = np.array([-math.sin(q[i]), math.cos(q[i])]) / ELL
        for sw in (1.0, -1.0):
            for sg in (1.0, -1.0):
                a = np.zeros(2 * n)
                a[2 * i:2 * i + 2] = sg * (v + sw * w * WHEEL_SEP / 2)
                rows.append(a)
                rhs.append(V_WHEEL)
    x0 = (-z * rng.uniform(0.1, 1.0) + rng.normal(0, 0.2, (n, 2))).ravel()
    return x0, np.array(rows), np.array(rhs)


def make_loop(solver):
    """A compiled loop that solves instance i ``reps`` times (as the closed loop calls)."""
    @njit
    def loop(x0s, As, bs, i, reps, x, lam, ws):
        bad = 0
        for _ in range(reps):
            st, _, _ = solver(x0s[i], As[i], bs[i], As.shape[1], x, lam, ws)
            bad += st != QP_OK
        return bad
    return loop


def time_ours(loop, x0s, As, bs, reps):
    nv, m = x0s.shape[1], As.shape[1]
    ws = make_qp_workspace(nv, m)
    x, lam = np.empty(nv), np.empty(m)
    loop(x0s, As, bs, 0, 1, x, lam, ws)  # compile
    per = []
    for i in range(x0s.shape[0]):
        t = time.thread_time()
        assert loop(x0s, As, bs, i, reps, x, lam, ws) == 0
        per.append((time.thread_time() - t) / reps)
    return np.array(per)


def solve_all(x0s, As, bs):
    nv, m = x0s.shape[1], As.shape[1]
    ws = make_qp_workspace(nv, m)
    xs, its = np.empty_like(x0s), []
    lam = np.empty(m)
    for i in range(x0s.shape[0]):
        st, _, it = project_kernel(x0s[i], As[i], bs[i], m, xs[i], lam, ws)
        assert st == QP_OK
        its.append(it)
    return xs, np.array(its)


def time_daqp(x0s, As, bs, reps):
    nv, m = x0s.shape[1], As.shape[1]
    H, lo, sense = np.eye(nv), np.full(m, -np.inf), np.zeros(m, np.int32)
    wall, inner, xs = [], [], []
    for i in range(x0s.shape[0]):
        f = -x0s[i]
        t = time.perf_counter()
        for _ in range(reps):
            x, _, flag, info = daqp.solve(H, f, As[i], bs[i], lo, sense)
        wall.append((time.perf_counter() - t) / reps)
        assert flag == 1
        inner.append(info["solve_time"])
        xs.append(x)
    return np.array(wall), np.array(inner), np.array(xs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[3, 6, 10, 20])
    ap.add_argument("--instances", type=int, default=100)
    ap.add_argument("--reps", type=int, default=0, help="solves per instance (default: auto)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--inline", action="store_true",
                    help="also compare the inlined kernel with a plain one")
    args = ap.parse_args()

    shipped = make_loop(project_kernel)
    print(f"{'n':>3} {'nv':>4} {'m':>5} {'iters':>5} {'ours µs':>9} {'p90':>8} "
          f"{'DAQP py µs':>11} {'DAQP C µs':>10} {'ours/C':>7} {'max dx':>9}")
    for n in args.n:
        rng = np.random.default_rng(args.seed + n)
        inst = [filter_instance(rng, n) for _ in range(args.instances)]
        x0s, As, bs = (np.array(v) for v in zip(*inst, strict=True))
        reps = args.reps or max(5, int(2e5 / (n * n * n)))
        ours = time_ours(shipped, x0s, As, bs, reps)
        xs, its = solve_all(x0s, As, bs)
        wall, inner, xr = time_daqp(x0s, As, bs, max(3, reps // 20))
        dx = (np.abs(xs - xr).max(1) / np.abs(xr).max(1)).max()
        print(f"{n:3d} {2 * n:4d} {As.shape[1]:5d} {np.median(its):5.0f} "
              f"{np.median(ours) * 1e6:9.3f} {np.percentile(ours, 90) * 1e6:8.3f} "
              f"{np.median(wall) * 1e6:11.2f} {np.median(inner) * 1e6:10.2f} "
              f"{np.median(ours) / np.median(inner):7.2f} {dx:9.1e}")

    if args.inline:
        # the same source as a plain kernel (not cached: its cache entry would take the
        # shipped kernel's name)
        plain = njit(error_model="numpy")(project_kernel.py_func)
        for name, solver in (("inline='always'", project_kernel), ("plain @kernel", plain)):
            loop = make_loop(solver)
            n = args.n[0]
            rng = np.random.default_rng(args.seed + n)
            inst = [filter_instance(rng, n) for _ in range(args.instances)]
            x0s, As, bs = (np.array(v) for v in zip(*inst, strict=True))
            ws = make_qp_workspace(2 * n, As.shape[1])
            x, lam = np.empty(2 * n), np.empty(As.shape[1])
            if solver is plain:  # compile the callee alone first: the loop's time is its own
                plain(x0s[0], As[0], bs[0], As.shape[1], x, lam, ws)
            t = time.thread_time()
            loop(x0s, As, bs, 0, 1, x, lam, ws)
            compile_s = time.thread_time() - t
            per = time_ours(loop, x0s, As, bs, args.reps or 2000)
            print(f"{name:>16}: caller compile {compile_s:5.2f} s, n = {n} solve "
                  f"{np.median(per) * 1e9:6.0f} ns (median)")


if __name__ == "__main__":
    main()
