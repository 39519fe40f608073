"""Balance: how well a batch's runs are spread over the cores when they differ in cost.

    python benchmarks/balance.py            # B = 400 runs of 10 s
    python benchmarks/balance.py --runs 1000 --reps 5

``advance_parallel`` steps the runs of a batch on every core. Two batches of S1, metrics
only, both with the same runs in a different order:

- **uniform**: every run the same (S1, no safety filter);
- **mixed**: the first half of the runs with the safety filter on (a QP per robot and step,
  several times the cost of a step without it), the second half without.

For each batch the compiled loop alone is timed on one thread (the baseline, measured in the
same run) and on every core; the parallel efficiency is T(1 thread) / (threads × T(all)),
1.0 when no core waits for another. Splitting the runs into equal halves up front gives the
mixed batch's first thread all the filtered runs (an efficiency near 0.5 at 2 cores); runs
claimed one at a time keep it near the uniform batch's. Medians of ``--reps``, the two thread
counts interleaved; wall clock (a shared core still counts, but both batches see it).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys

import numba

import clustersync as cs
from clustersync import batch as cb

sys.path.insert(0, os.path.dirname(__file__))
from scale import engine_seconds


def batches(runs: int, duration: float) -> dict[str, cb.CompiledBatch]:
    """The uniform and the mixed batch of ``runs`` runs of ``duration`` s."""
    plain = cs.with_overrides(cs.load_scenario("s1"), {"duration": duration})
    filtered = cs.with_overrides(plain, {"safety.enabled": True})
    half = runs // 2
    return {"uniform": cb.compile_batch([plain] * runs),
            "mixed (filtered half first)": cb.compile_batch([filtered] * half
                                                            + [plain] * (runs - half))}


def measure(batch: cb.CompiledBatch, threads: int, reps: int) -> tuple[float, float]:
    """Median wall time (s) of the loop on one thread and on ``threads`` threads."""
    one, all_ = [], []
    for _ in range(reps):
        numba.set_num_threads(1)
        one.append(engine_seconds(batch, True)[0])
        numba.set_num_threads(threads)
        all_.append(engine_seconds(batch, True)[0])
    return statistics.median(one), statistics.median(all_)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=400, help="runs per batch (default 400)")
    ap.add_argument("--duration", type=float, default=10.0, help="s per run (default 10)")
    ap.add_argument("--reps", type=int, default=3, help="repetitions (default 3)")
    args = ap.parse_args(argv)
    threads = numba.config.NUMBA_NUM_THREADS
    if threads < 2:
        sys.exit("balance.py needs at least 2 cores")
    work = batches(args.runs, args.duration)
    for b in work.values():  # compile (or load) both kernels before any clock starts
        engine_seconds(b, True)
    print(f"B = {args.runs} runs of {args.duration:g} s, {threads} threads, load average "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    print("| batch | 1 thread (s) | all threads (s) | speed-up | efficiency |")
    print("|---|---|---|---|---|")
    for name, b in work.items():
        one, all_ = measure(b, threads, args.reps)
        print(f"| {name} | {one:.3f} | {all_:.3f} | ×{one / all_:.2f} | "
              f"{one / (threads * all_):.2f} |")
    numba.set_num_threads(threads)


if __name__ == "__main__":
    main()
