"""Where one closed-loop run-step's time goes: each stage of the engine timed alone.

    python benchmarks/profile_step.py                 # S1, 3 robots
    python benchmarks/profile_step.py --robots 3 6 20 # one column per robot count

Each stage kernel of ``clustersync.engine.run_steps`` is called N times from a compiled loop on
the state of an S1 run (ideal sensing; the scenario of ``benchmarks/scale.py``: the triangle
for 3 robots, a polygon for more) after ``--warm`` seconds of the loop itself, and the full
loop is timed with the same scenario; the stages add up to the loop. numba cannot attribute
samples inside JIT code to source lines, so this stage-by-stage timing stands in for a
profiler. Medians of 5, in CPU time of the thread (``time.thread_time``), which other
processes on a shared machine disturb less than the wall clock.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from numba import njit
from scale import scenario  # benchmarks/ is on sys.path when this file is run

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
        step_kernel(0, st.measured, st.cd, P, st.ctrl, st.ctrl_next, st.cmd, D, 0, ws, True)


@njit
def _saturation(st, P, D, n):
    for _ in range(n):
        saturate_step(0, P, st.cmd, D, 0, True)


@njit
def _metrics(st, P, D, n):
    ws = make_workspace(st.poses.shape[1])
    sig = np.empty(6)
    for k in range(n):
        V = E._signals(0, 0, st.poses, D, P, sig, ws, False)  # with its FK (see the notes)
        M.update(st.acc[0], k * 0.02, 0.02, sig, False, 1.0, V)


@njit
def _plant(st, plant, dists, n):
    ws = make_workspace(st.poses.shape[1])  # no controller step: the plant's own sin and cos
    for k in range(n):
        E.plant_step(st, 0, k, 0.02, 1, plant, dists, 0, ws, True)


@njit
def _capture(st, sensing, key, n):
    for k in range(n):
        E.capture(st, 0, k, 0.02, 0.02, 1, sensing, key)


def median_ns(fn, n: int) -> float:
    fn(10)
    times = []
    for _ in range(5):
        t = time.thread_time()
        fn(n)
        times.append(time.thread_time() - t)
    return statistics.median(times) / n * 1e9


def profile(n: int, definition: str = "auto", warm: float = 1.0, calls: int = 200_000
            ) -> tuple[list[tuple[str, float]], float]:
    """ns per run-step of each stage and of the whole serial loop, for ``n`` robots."""
    s = scenario(n, 120.0, definition)
    b = batch.compile_batch([s])
    st, D = batch.new_state(b, 1)
    rec = np.zeros((1, 1, n, 3))
    # fill the state and the diagnostics with real steps of the loop itself
    E.advance_serial(0, max(1, round(warm / b.dt)), b.n_steps, b.dt, b.n_sub, b.coeffs,
                     b.params, b.plant, b.sensing, b.dists, b.delay, b.keys, st, D, False,
                     rec, rec, batch.safety_inputs(b, False), batch.filter_shape(b))
    k = max(1000, calls * 3 // n)
    stages = {
        "controller step (FK, J⁻¹, references, sync law, diagnostics)":
            lambda c: _controller(st, b.params, D, c),
        "saturation stage": lambda c: _saturation(st, b.params, D, c),
        "metric signals + accumulators (FK of the true poses)":
            lambda c: _metrics(st, b.params, D, c),
        f"plant ({n} exact arcs, wheel limits, disturbances)":
            lambda c: _plant(st, b.plant[0], b.dists[0], c),
        "motion-capture model": lambda c: _capture(st, b.sensing[0], b.keys[0], c),
        "desired trajectory (jets)": lambda c: _trajectory(b.coeffs[0], st, c),
    }
    rows = [(name, median_ns(fn, k)) for name, fn in stages.items()]
    sim.simulate([s], record=False)
    loop = statistics.median(
        (lambda t0: (sim.simulate([s] * 10, record=False, parallel=False, progress=False),
                     time.thread_time() - t0)[1])(time.thread_time()) for _ in range(5))
    return rows, loop / (10 * b.n_steps) * 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[3], help="robot counts")
    ap.add_argument("--definition", default="auto", help="cluster definition (auto, frame…)")
    ap.add_argument("--warm", type=float, default=1.0,
                    help="seconds of the loop run before the stages are timed (default 1)")
    args = ap.parse_args()
    cols = {n: profile(n, args.definition, args.warm) for n in args.robots}
    names = [name.replace(f"{args.robots[0]} exact", "n exact")
             for name, _ in cols[args.robots[0]][0]]
    width = max(len(x) for x in names)
    print(f"{'stage (ns per run-step; share of the loop)':<{width}}"
          + "".join(f"  {f'n = {n}':>14}" for n in cols))
    for i, name in enumerate(names):
        print(f"{name:<{width}}" + "".join(
            f"  {rows[i][1]:8.0f} {100 * rows[i][1] / loop:3.0f} %"
            for rows, loop in cols.values()))
    print(f"{'sum of stages':<{width}}"
          + "".join(f"  {sum(r[1] for r in rows):8.0f}      " for rows, _ in cols.values()))
    print(f"{'whole loop (engine, serial)':<{width}}"
          + "".join(f"  {loop:8.0f}      " for _, loop in cols.values()))
    print(f"{'whole loop per robot':<{width}}"
          + "".join(f"  {loop / n:8.0f}      " for n, (_, loop) in cols.items()))


if __name__ == "__main__":
    main()
