"""Scale: the cost of one robot-step as the formation grows (n = 3, 6, 10, 20 robots).

    python benchmarks/scale.py                  # prints the table
    python benchmarks/bench.py --only scale     # the same, and writes its docs section

Each n runs S1 (a polygon formation for n ≥ 4, the paper's triangle for n = 3; mode A,
default settings, metrics only). "3 (frame)" is n = 3 with the ``frame`` cluster definition,
so that the cost of n and the cost of the definition can be told apart. For each n:

- a single 120 s run: closed-loop steps/s (wall clock) and CPU ns per robot-step (serial
  engine);
- a batch of B = 1,000 runs of 10 s: robot-steps/s on every core (``advance_parallel``, as
  :func:`clustersync.simulate` does for B ≥ 64) and CPU ns per robot-step (all threads);
- the batch lowering (:func:`clustersync.batch.compile_batch`) per run, which a sweep pays
  once per run in Python.

Engine figures time the compiled loop alone (the batch is lowered before the clock starts),
medians of several repetitions, interleaved across the cases so that a noisy neighbour
slows them alike; the n = 3 triangle is the baseline, measured in the same run, and every
ratio is to it. CPU time is less disturbed by other processes than wall time, but a shared
core's caches are not: compare ratios, not absolutes.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from dataclasses import dataclass

import numpy as np

import clustersync as cs
from clustersync import batch as cb
from clustersync import engine as E

#: The robot counts measured; the first is the baseline.
COUNTS = (3, 6, 10, 20)
SINGLE_S, BATCH_S = 120.0, 10.0  # s: simulated time of the single run / of each batch run


def scenario(n: int, duration: float, definition: str = "auto") -> cs.Scenario:
    """S1 with ``n`` robots: the triangle for n = 3, a polygon (side 0.5 m) for n ≥ 4."""
    over: dict = {"duration": duration, "robots.count": n, "formation.definition": definition}
    if n >= 4:
        over["formation.shape"] = "polygon"
    return cs.with_overrides(cs.load_scenario("s1"), over)


def engine_seconds(batch: cb.CompiledBatch, parallel: bool) -> tuple[float, float]:
    """Wall time and CPU time of the compiled loop over a lowered batch, metrics only.

    The CPU time is the calling thread's for the serial loop (the OpenMP workers of an
    earlier parallel call may still spin), every thread's for the parallel one.
    """
    st, D = cb.new_state(batch, len(batch.scenarios))
    rec = np.zeros((1, 1, batch.n, 3))
    advance = E.advance_parallel if parallel else E.advance_serial
    clock = time.process_time if parallel else time.thread_time
    t, c = time.perf_counter(), clock()
    advance(0, batch.n_steps, batch.n_steps, batch.dt, batch.n_sub, batch.coeffs, batch.params,
            batch.plant, batch.sensing, batch.dists, batch.delay, batch.keys, st, D, False, rec,
            rec, cb.safety_inputs(batch, False), cb.filter_shape(batch))
    return time.perf_counter() - t, clock() - c


@dataclass(frozen=True)
class Row:
    """One robot count's figures."""

    label: str
    n: int
    single_steps_s: float  # closed-loop steps/s of one run (wall clock)
    single_ns: float  # CPU ns per robot-step of the single run
    batch_robot_steps_s: float  # robot-steps/s of the B-run batch, all cores (wall clock)
    batch_ns: float  # CPU ns per robot-step of the batch (all threads)
    lower_ms: float  # batch lowering per run (ms)


def cases(counts: tuple[int, ...] = COUNTS) -> list[tuple[int, str]]:
    """(n, definition) of every row: the baseline, its frame variant, the larger n."""
    return [(counts[0], "auto"), (3, "frame"), *((n, "auto") for n in counts[1:])]


def run(B: int = 1000, reps: int = 5, counts: tuple[int, ...] = COUNTS) -> list[Row]:
    """Measure every case, printing each row as it comes.

    The repetitions are interleaved (rep 1 of every case, then rep 2, …) so that a noisy
    neighbour slows every case alike and the ratios stay fair.
    """
    todo = cases(counts)
    singles = [cb.compile_batch([scenario(n, SINGLE_S, d)]) for n, d in todo]
    lower, bigs = [], []
    for n, d in todo:
        s = scenario(n, BATCH_S, d)
        t = time.perf_counter()
        bigs.append(cb.compile_batch([s] * B))
        lower.append((time.perf_counter() - t) / B)
    for b in (*singles, *bigs):  # warm-up: load the kernels, touch the memory
        engine_seconds(b, b in bigs)
    t1: list[list[tuple[float, float]]] = [[] for _ in todo]
    tb: list[list[tuple[float, float]]] = [[] for _ in todo]
    breps = max(1, reps - 2)
    for r in range(reps):
        for i, b in enumerate(singles):
            t1[i].append(engine_seconds(b, False))
        if r < breps:
            for i, b in enumerate(bigs):
                tb[i].append(engine_seconds(b, True))
    rows = []
    for i, (n, d) in enumerate(todo):
        label = f"{n}" + (f" ({d})" if d != "auto" else "")
        steps1, stepsb = singles[i].n_steps * n, B * bigs[i].n_steps * n  # robot-steps
        wall1, cpu1 = (statistics.median(x) for x in zip(*t1[i], strict=True))
        wallb, cpub = (statistics.median(x) for x in zip(*tb[i], strict=True))
        rows.append(Row(label, n, singles[i].n_steps / wall1, 1e9 * cpu1 / steps1,
                        stepsb / wallb, 1e9 * cpub / stepsb, 1e3 * lower[i]))
        r = rows[-1]
        print(f"  n = {r.label:<9} single {r.single_steps_s:9,.0f} steps/s "
              f"({r.single_ns:5.0f} CPU ns/robot-step), batch {r.batch_robot_steps_s:9.3g} "
              f"robot-steps/s ({r.batch_ns:4.0f} CPU ns), lowering {r.lower_ms:.2f} ms/run",
              flush=True)
    return rows


def fit(counts: tuple[int, ...] = (3, 6, 10, 15, 20, 30, 40, 50), reps: int = 7,
        duration: float = 30.0) -> tuple[np.ndarray, dict[int, float]]:
    """CPU ns per run-step of a single serial run for each n (interleaved medians), and the
    least-squares fit a + b·n + c·n² over the polygon formations (n ≥ 4, one definition).

    Returns
    -------
    ndarray, (3,)
        a (ns), b (ns per robot), c (ns per robot²).
    dict
        n → measured CPU ns per run-step.
    """
    runs = {n: cb.compile_batch([scenario(n, duration, "frame")]) for n in counts}
    for b in runs.values():
        engine_seconds(b, False)
    cpu: dict[int, list[float]] = {n: [] for n in counts}
    for _ in range(reps):
        for n, b in runs.items():
            cpu[n].append(engine_seconds(b, False)[1] / b.n_steps * 1e9)
    ns = {n: statistics.median(v) for n, v in cpu.items()}
    xs = np.array([n for n in counts if n >= 4], dtype=float)
    coef = np.linalg.lstsq(np.stack([np.ones_like(xs), xs, xs**2], axis=1),
                           np.array([ns[int(n)] for n in xs]), rcond=None)[0]
    return coef, ns


def markdown(rows: list[Row], B: int, reps: int) -> list[str]:
    """The scale section of docs/performance.md."""
    base = rows[0]
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    md = [f"Scale (`python benchmarks/scale.py`, {time.strftime('%Y-%m-%d')}, load average "
          f"{load} on {os.cpu_count()} cores): S1, polygon formation for n ≥ 4 (side 0.5 m), "
          "mode A, metrics only; the compiled loop alone, medians of "
          f"{reps} (single run of {SINGLE_S:g} s, serial) and {max(1, reps - 2)} (batch of "
          f"B = {B:,} runs of {BATCH_S:g} s on every core), repetitions interleaved across n; "
          "ratios to n = 3 (triangle), measured in the same run. Steps/s are wall clock; the "
          "ns per robot-step are CPU time (the thread's for the single run, every thread's for "
          "the batch), which other jobs on the machine disturb less. Lowering: `compile_batch` "
          "per run (Python, paid once per run by a sweep).",
          "",
          "| n | single run (steps/s) | CPU ns per robot-step | ratio | "
          f"batch B = {B:,} (robot-steps/s) | CPU ns per robot-step | ratio | "
          "lowering (ms per run) |",
          "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r.label} | {r.single_steps_s:,.0f} | {r.single_ns:.0f} | "
                  f"{r.single_ns / base.single_ns:.2f} | {r.batch_robot_steps_s:.3g} | "
                  f"{r.batch_ns:.0f} | {r.batch_ns / base.batch_ns:.2f} | {r.lower_ms:.2f} |")
    return md


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1000, help="runs in the batch (default 1000)")
    ap.add_argument("--reps", type=int, default=5, help="repetitions of the single run")
    ap.add_argument("--counts", type=int, nargs="+", default=list(COUNTS),
                    help="robot counts, the baseline first (default 3 6 10 20)")
    ap.add_argument("--fit", action="store_true",
                    help="instead: fit a + b·n + c·n² to the single-run cost, n = 3 … 50")
    args = ap.parse_args(argv)
    if args.fit:
        (a, b, c), ns = fit()
        print("n   CPU ns per run-step   per robot-step   fit")
        for n, v in ns.items():
            print(f"{n:<3} {v:19.0f}   {v / n:14.0f}   {a + b * n + c * n * n:5.0f}")
        print(f"fit (n ≥ 4): {a:.0f} ns + {b:.1f} ns·n + {c:.2f} ns·n²; the n² term is "
              + ", ".join(f"{100 * c * n * n / (a + b * n + c * n * n):.0f} % at n = {n}"
                          for n in (6, 10, 20, 50)))
        return 0
    rows = run(args.batch, args.reps, tuple(args.counts))
    print("\n".join(markdown(rows, args.batch, args.reps)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
