"""A plain vectorised NumPy closed loop of scenario S1: the baseline of ``benchmarks/bench.py``.

    python benchmarks/numpy_loop.py            # checks it against clustersync.simulate, 60 s
    python benchmarks/numpy_loop.py --batch 10000 --duration 4   # and times a batch

The same math the engine runs for S1 (mode A, triangle definition, ideal sensing: the
measured poses are the true poses at the control instants; no disturbances, no command
delay, no motor lag; curvature-preserving saturation; the exact unicycle arc plant at the
control rate), written once with runs on the leading axis: every array is (B, n, ...), and
one control step is a few dozen whole-array NumPy operations. NumPy only: the desired jets
are evaluated once for every step up front (``ClusterTrajectory.evaluate``), the scenario's
numbers are read from its lowering (:func:`clustersync.batch.compile_batch` of one run),
and nothing in the loop calls numba.

The order of the floating-point operations follows the engine's kernels
(``controllers.step_kernel``, ``controllers.saturate_step``, ``kinematics`` triangle FK and
J⁻¹, ``engine.plant_step``, ``robots.unicycle_arc``), so the two agree to round-off
(NumPy's SIMD sin/cos/atan2 may differ from libm by an ulp).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

PI, TWO_PI = np.pi, 2.0 * np.pi


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (−π, π], as ``clustersync.angles.wrap`` (same modulo formula)."""
    inside = (a > -PI) & (a <= PI)
    if inside.all():
        return a
    r = PI - np.mod(PI - a, TWO_PI)
    r = np.where(r <= -PI, r + TWO_PI, r)
    return np.where(inside, a, r)


class Setup:
    """S1's numbers for the loop, read from the scenario's lowering.

    Parameters
    ----------
    scenario : clustersync.Scenario
        Mode A, triangle, ideal sensing, no disturbances, no delay or lag (S1 and its
        duration / gain overrides).
    """

    def __init__(self, scenario) -> None:
        from clustersync.batch import compile_batch

        b = compile_batch([scenario])
        P = b.params
        ok = (b.n == 3 and P.mode[0] == 0 and P.definition[0] == 0 and P.saturation[0] == 2
              and not b.sensing[0, [0, 1, 2, 4]].any() and b.sensing[0, 3] == b.dt
              and not b.dists[0, :, 0].any() and b.delay[0] == 0 and b.plant[0, 4] == 0
              and b.n_sub[0] == 1 and b.safety[0, 0] == 0)
        if not ok:
            raise ValueError("numpy_loop: only mode A, triangle, ideal sensing, no "
                             "disturbances / delay / lag / safety filter, curvature saturation")
        self.n, self.n_steps, self.dt = b.n, b.n_steps, b.dt
        self.poses0 = b.initial_poses[0].copy()  # (n, 3)
        self.k, self.S_G, self.k_q, self.K = P.k[0], P.S_G[0], P.k_q[0], P.K[0]
        self.vref, self.v_min, self.alpha = P.ref_speed_max[0], P.v_min[0], P.omega_alpha[0]
        self.v_max, self.w_max, self.wheel_sat = P.v_max[0], P.omega_max[0], P.wheel_max[0]
        self.r_w, self.sep, self.leash = P.wheel_radius[0], P.wheel_separation[0], P.leash[0]
        rw, sep, wmax, lim = b.plant[0, :4]
        self.plant_rw, self.plant_b = rw, sep
        self.plant_wmax = wmax if lim > 0 else np.inf
        t = np.arange(self.n_steps) * self.dt  # k·dt, as the engine forms t
        self.cd0, self.cd1, _ = scenario.trajectory_object().evaluate(t)  # (T, 6) each


def _jinv_apply(c: np.ndarray, u: np.ndarray) -> np.ndarray:
    """ṙ = J⁻¹(c)·u of the triangle, (B, 6) → (B, 3, 2); ``jinv_position_kernel``'s terms."""
    th, p, q, b = c[:, 2], c[:, 3], c[:, 4], c[:, 5]
    sth, cth = np.sin(th), np.cos(th)
    sb, cb = np.sin(b), np.cos(b)
    R = np.sqrt(p * p + q * q + 2.0 * p * q * cb)
    R2 = R * R
    dR = ((p + q * cb) / R, (q + p * cb) / R, -p * q * sb / R)
    da2 = (-q * sb / R2, p * sb / R2, q * (q + p * cb) / R2)
    da3 = (q * sb / R2, -p * sb / R2, p * (p + q * cb) / R2)
    a2 = np.arctan2(q * sb, p + q * cb)
    a3 = np.arctan2(p * sb, q + p * cb)
    s2, k2 = np.sin(th + a2), np.cos(th + a2)
    s3, k3 = np.sin(th - a3), np.cos(th - a3)
    Jx2 = R / 3.0 * cth  # column θ_c of every x row before the robot's own term
    Jy2 = -R / 3.0 * sth
    jx = [sth / 3.0 * d for d in dR]  # columns p, q, β_c of the x rows
    jy = [cth / 3.0 * d for d in dR]
    rows = [
        (Jx2, *jx),
        (Jy2, *jy),
        (Jx2 - p * k2, jx[0] - p * k2 * da2[0] - s2, jx[1] - p * k2 * da2[1],
         jx[2] - p * k2 * da2[2]),
        (Jy2 + p * s2, jy[0] + p * s2 * da2[0] - k2, jy[1] + p * s2 * da2[1],
         jy[2] + p * s2 * da2[2]),
        (Jx2 - q * k3, jx[0] + q * k3 * da3[0], jx[1] + q * k3 * da3[1] - s3,
         jx[2] + q * k3 * da3[2]),
        (Jy2 + q * s3, jy[0] - q * s3 * da3[0], jy[1] - q * s3 * da3[1] - k3,
         jy[2] - q * s3 * da3[2]),
    ]
    vel = np.empty((c.shape[0], 3, 2))
    for r, (j2, j3, j4, j5) in enumerate(rows):
        first = u[:, r % 2]  # the 1 in column x_c (x rows) or y_c (y rows)
        vel[:, r // 2, r % 2] = first + j2 * u[:, 2] + j3 * u[:, 3] + j4 * u[:, 4] + j5 * u[:, 5]
    return vel


def simulate_numpy(setup: Setup, batch: int, poses0: np.ndarray | None = None,
                   n_steps: int | None = None) -> np.ndarray:
    """Run ``batch`` closed loops of S1 side by side; the final true poses.

    Parameters
    ----------
    setup : Setup
        The scenario's numbers.
    batch : int
        Runs B.
    poses0 : ndarray, shape (B, n, 3), optional
        Start poses (m, m, rad); default the scenario's for every run.
    n_steps : int, optional
        Control steps including t = 0 (default the scenario's); the plant advances after
        each but the last, as in the engine.

    Returns
    -------
    ndarray, shape (B, n, 3)
        Poses at t = (n_steps − 1)·dt.
    """
    S = setup
    n, dt = S.n, S.dt
    T = S.n_steps if n_steps is None else n_steps
    poses = (np.broadcast_to(S.poses0, (batch, n, 3)) if poses0 is None else poses0).copy()
    ref = poses[:, :, :2].copy()  # reference positions r_id
    qprev = poses[:, :, 2].copy()
    wf = np.zeros((batch, n))
    valid = False  # every run has a heading from step 1 on
    wheels = np.zeros((batch, n, 2))
    for k in range(T):
        cd0, cd1 = S.cd0[k], S.cd1[k]
        x, y, q = poses[:, :, 0], poses[:, :, 1], poses[:, :, 2]  # measured = true poses
        # triangle FK (position part) and its error
        xc = (x[:, 0] + x[:, 1] + x[:, 2]) / 3.0
        yc = (y[:, 0] + y[:, 1] + y[:, 2]) / 3.0
        ax, ay = x[:, 1] - x[:, 0], y[:, 1] - y[:, 0]
        bx, by = x[:, 2] - x[:, 0], y[:, 2] - y[:, 0]
        c = np.stack([xc, yc, wrap(np.arctan2(x[:, 0] - xc, y[:, 0] - yc)),
                      np.sqrt(ax * ax + ay * ay), np.sqrt(bx * bx + by * by),
                      wrap(np.arctan2(ax * by - ay * bx, ax * bx + ay * by))], axis=1)
        e = cd0 - c
        e[:, 2] = wrap(e[:, 2])
        e[:, 5] = wrap(e[:, 5])
        # cluster law, resolved rate and the reference-speed clamp
        vel = _jinv_apply(c, cd1 + S.K * e)
        sp = np.sqrt(vel[:, :, 0] ** 2 + vel[:, :, 1] ** 2)
        over = sp > S.vref
        if over.any():
            s = np.where(over, S.vref / np.where(over, sp, 1.0), 1.0)
            vel = np.where(over[:, :, None], vel * s[:, :, None], vel)
        vx, vy = vel[:, :, 0], vel[:, :, 1]
        # reference heading and its filtered turn rate
        sp = np.sqrt(vx * vx + vy * vy)
        moving = sp >= S.v_min
        qd_move = np.arctan2(vy, vx)
        raw = wrap(qd_move - qprev) / dt if valid else np.zeros_like(qprev)
        wf_move = wf + S.alpha * (raw - wf)
        qd = np.where(moving, qd_move, qprev if valid else q)
        wf = np.where(moving, wf_move, wf - S.alpha * wf)
        wd = np.where(moving, wf, 0.0)
        qprev, valid = qd, True
        e_q = wrap(qd - q)
        e_xy = ref - poses[:, :, :2]
        # next reference, leashed to its robot
        nref = ref + vel * dt
        dx, dy = nref[:, :, 0] - x, nref[:, :, 1] - y
        dist = np.hypot(dx, dy)
        far = dist > S.leash
        if far.any():
            f = S.leash / np.where(far, dist, 1.0)
            nref = np.where(far[:, :, None],
                            np.stack([x + dx * f, y + dy * f], axis=-1), nref)
        # synchronization errors Δ = S_G e / n and the inner law
        delta = np.empty_like(e_xy)
        for i in range(n):
            acc = S.S_G[i, 0] * e_xy[:, 0]
            for j in range(1, n):
                acc = acc + S.S_G[i, j] * e_xy[:, j]
            delta[:, i] = acc / n
        ux = vx + S.k * delta[:, :, 0]
        uy = vy + S.k * delta[:, :, 1]
        v = ux * np.cos(q) + uy * np.sin(q)
        w = wd + S.k_q * e_q
        # curvature-preserving saturation (saturate_kernel, SAT_CURVATURE)
        wr = (v + 0.5 * S.sep * w) / S.r_w
        wl = (v - 0.5 * S.sep * w) / S.r_w
        s = np.ones_like(v)
        av, aw, awr, awl = np.abs(v), np.abs(w), np.abs(wr), np.abs(wl)
        s = np.where(av * s > S.v_max, S.v_max / np.where(av > 0, av, 1.0), s)
        s = np.where(aw * s > S.w_max, S.w_max / np.where(aw > 0, aw, 1.0), s)
        s = np.where(awr * s > S.wheel_sat, S.wheel_sat / np.where(awr > 0, awr, 1.0), s)
        s = np.where(awl * s > S.wheel_sat, S.wheel_sat / np.where(awl > 0, awl, 1.0), s)
        v, w = v * s, w * s
        ref = nref
        if k == T - 1:
            break
        # plant: wheel targets within the limit, the (absent) motor lag, the exact arc
        wr = np.clip((v + 0.5 * S.plant_b * w) / S.plant_rw, -S.plant_wmax, S.plant_wmax)
        wl = np.clip((v - 0.5 * S.plant_b * w) / S.plant_rw, -S.plant_wmax, S.plant_wmax)
        wheels[:, :, 0], wheels[:, :, 1] = wr, wl
        v = 0.5 * S.plant_rw * (wr + wl)
        w = S.plant_rw * (wr - wl) / S.plant_b
        half = 0.5 * w * dt
        small = np.abs(half) < 1e-4
        sinc = np.where(small, 1.0 - half * half / 6.0,
                        np.sin(half) / np.where(small, 1.0, half))
        arc = v * dt * sinc
        mid = q + half
        poses = np.stack([x + arc * np.cos(mid), y + arc * np.sin(mid), wrap(q + w * dt)],
                         axis=-1)
    return poses


def check(duration: float = 60.0, batch: int = 4) -> float:
    """Max |numpy − clustersync.simulate| of the final poses of S1 (m for x, y; rad for q),
    over ``batch`` runs from perturbed starts; asserts ≤ 1e-9."""
    import clustersync as cs

    base = cs.with_overrides(cs.load_scenario("s1"), {"duration": duration})
    setup = Setup(base)
    rng = np.random.default_rng(12)
    starts = setup.poses0 + rng.normal(0.0, 0.02, (batch, setup.n, 3))
    starts[0] = setup.poses0
    scen = [cs.with_overrides(base, {"robots.initial_poses": s.tolist()}) for s in starts]
    res = cs.simulate(scen, record=True, progress=False)
    eng = np.asarray(res.poses)[:, -1]
    ours = simulate_numpy(setup, batch, starts)
    dpos = np.abs(eng[..., :2] - ours[..., :2]).max()
    dq = np.abs(wrap(eng[..., 2] - ours[..., 2])).max()
    print(f"numpy_loop vs clustersync.simulate, S1, {duration:g} s, {batch} runs: max "
          f"|Δ position| {dpos:.2e} m, max |Δ heading| {dq:.2e} rad")
    assert dpos <= 1e-9 and dq <= 1e-9, (dpos, dq)
    return float(max(dpos, dq))


def rate(batch: int, duration: float, reps: int = 3) -> float:
    """Median robot-steps/s of :func:`simulate_numpy` at ``batch`` runs of ``duration`` s."""
    import statistics

    import clustersync as cs

    setup = Setup(cs.with_overrides(cs.load_scenario("s1"), {"duration": duration}))
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        simulate_numpy(setup, batch)
        times.append(time.perf_counter() - t)
    return batch * setup.n * setup.n_steps / statistics.median(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--batch", type=int, default=0, help="also time B runs")
    args = ap.parse_args()
    check(60.0)
    if args.batch:
        print(f"B = {args.batch:,}, {args.duration:g} s: "
              f"{rate(args.batch, args.duration):.3g} robot-steps/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
