"""Where one closed-loop run-step's time goes: each stage of the engine timed alone.

    python benchmarks/profile_step.py

Each stage kernel of ``clustersync.engine.run_steps`` is called N times from a compiled loop on
the state of an S1 run (3 robots, ideal sensing), and the full loop is timed with the same
scenario; the stages add up to the loop. numba cannot attribute samples inside JIT code to
source lines, so this stage-by-stage timing stands in for a profiler. Medians of 5.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
from numba import njit

import clustersync as cs
from clustersync import batch, sim
from clustersync import engine as E
from clustersync import metrics as M
from clustersync.controllers import make_workspace, saturate_step, step_kernel
from clustersync.trajectories import eval_trajectory_kernel


@njit
def _trajectory(coeffs, st, n):
    for k in range(n):
        eval_trajectory_kernel(coeffs, k * 0.02, st.cd[0, 0], st.cd[0, 1], st.cd[0, 2])


@njit
def _controller(st, P, D, n):
    ws = make_workspace(st.poses.shape[1])
    for _ in range(n):
        step_kernel(0, st.measured, st.cd, P, st.ctrl, st.ctrl_next, st.cmd, D, 0, ws)


@njit
def _saturation(st, P, D, n):
    for _ in range(n):
        saturate_step(0, P, st.cmd, D, 0)


@njit
def _metrics(st, P, D, n):
    ws = make_workspace(st.poses.shape[1])
    sig = np.empty(6)
    for k in range(n):
        V = E._signals(0, 0, st.poses, D, P, sig, ws)
        M.update(st.acc[0], k * 0.02, 0.02, sig, False, 1.0, V)


@njit
def _plant(st, plant, dists, n):
    for k in range(n):
        E.plant_step(st, 0, k, 0.02, 1, plant, dists, 0)


@njit
def _capture(st, sensing, key, n):
    for k in range(n):
        E.capture(st, 0, k, 0.02, 0.02, 1, sensing, key)


def median_ns(fn, n: int) -> float:
    fn(10)
    times = []
    for _ in range(5):
        t = time.perf_counter()
        fn(n)
        times.append(time.perf_counter() - t)
    return statistics.median(times) / n * 1e9


def main() -> None:
    s = cs.with_overrides(cs.load_scenario("s1"), {"duration": 120.0})
    b = batch.compile_batch([s])
    st, D = batch.new_state(b, 1)
    # fill the state and the diagnostics with a real step (50 steps of the loop itself)
    E.advance_serial(0, 50, b.n_steps, b.dt, b.n_sub, b.coeffs, b.params, b.plant, b.sensing,
                     b.dists, b.delay, b.keys, st, D, False, np.zeros((1, 1, 3, 3)),
                     np.zeros((1, 1, 3, 3)))
    n = 200_000
    stages = {
        "controller step (FK, J⁻¹, references, sync law, diagnostics)":
            lambda k: _controller(st, b.params, D, k),
        "saturation stage": lambda k: _saturation(st, b.params, D, k),
        "metric signals + accumulators (FK of the true poses)":
            lambda k: _metrics(st, b.params, D, k),
        "plant (3 exact arcs, wheel limits, disturbances)":
            lambda k: _plant(st, b.plant[0], b.dists[0], k),
        "motion-capture model": lambda k: _capture(st, b.sensing[0], b.keys[0], k),
        "desired trajectory (jets)": lambda k: _trajectory(b.coeffs[0], st, k),
    }
    rows = [(name, median_ns(fn, n)) for name, fn in stages.items()]
    sim.simulate([s], record=False)
    loop = statistics.median(
        (lambda t0: (sim.simulate([s] * 10, record=False, parallel=False, progress=False),
                     time.perf_counter() - t0)[1])(time.perf_counter()) for _ in range(5))
    loop_ns = loop / (10 * b.n_steps) * 1e9
    width = max(len(r[0]) for r in rows)
    print(f"{'stage':<{width}}  ns per run-step  share")
    for name, ns in rows:
        print(f"{name:<{width}}  {ns:15.0f}  {100 * ns / loop_ns:4.0f} %")
    print(f"{'sum of stages':<{width}}  {sum(r[1] for r in rows):15.0f}")
    print(f"{'whole loop (engine, serial)':<{width}}  {loop_ns:15.0f}")


if __name__ == "__main__":
    main()
