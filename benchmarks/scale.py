"""Scale: the cost of one robot-step as the formation grows (n = 3, 6, 10, 20 robots).

    python benchmarks/scale.py                  # prints the table
    python benchmarks/bench.py --only scale     # the same, and writes its docs section

Each n runs S1 (a polygon formation for n ≥ 4, the paper's triangle for n = 3; mode A,
default settings, metrics only). "3 (frame)" is n = 3 with the ``frame`` cluster definition,
so that the cost of n and the cost of the definition can be told apart. For each n:

- a single 120 s run: closed-loop steps/s and ns per robot-step (serial engine);
- a batch of B = 1,000 runs of 10 s: robot-steps/s on every core (``advance_parallel``, as
  :func:`clustersync.simulate` does for B ≥ 64);
- the batch lowering (:func:`clustersync.batch.compile_batch`) per run, which a sweep pays
  once per run in Python.

Engine figures time the compiled loop alone (the batch is lowered before the clock starts),
medians of several repetitions; the n = 3 triangle is the baseline, measured in the same
run, and every ratio is to it. Machines here are noisy: compare ratios, not absolutes.
"""

from __future__ import annotations

import argparse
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


def engine_seconds(batch: cb.CompiledBatch, parallel: bool) -> float:
    """Wall time of the compiled loop over a lowered batch, metrics only."""
    st, D = cb.new_state(batch, len(batch.scenarios))
    rec = np.zeros((1, 1, batch.n, 3))
    advance = E.advance_parallel if parallel else E.advance_serial
    t = time.perf_counter()
    advance(0, batch.n_steps, batch.n_steps, batch.dt, batch.n_sub, batch.coeffs, batch.params,
            batch.plant, batch.sensing, batch.dists, batch.delay, batch.keys, st, D, False, rec,
            rec)
    return time.perf_counter() - t


@dataclass(frozen=True)
class Row:
    """One robot count's figures."""

    label: str
    n: int
    single_steps_s: float  # closed-loop steps/s of one run
    batch_robot_steps_s: float  # robot-steps/s of the B-run batch, all cores
    lower_ms: float  # batch lowering per run (ms)

    @property
    def single_ns(self) -> float:
        """ns per robot-step of the single run."""
        return 1e9 / (self.single_steps_s * self.n)

    @property
    def batch_ns(self) -> float:
        """ns per robot-step of the batch (wall time, all cores together)."""
        return 1e9 / self.batch_robot_steps_s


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
    t1: list[list[float]] = [[] for _ in todo]
    tb: list[list[float]] = [[] for _ in todo]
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
        rows.append(Row(label, n, singles[i].n_steps / statistics.median(t1[i]),
                        B * bigs[i].n_steps * n / statistics.median(tb[i]), 1e3 * lower[i]))
        r = rows[-1]
        print(f"  n = {r.label:<9} single {r.single_steps_s:9,.0f} steps/s "
              f"({r.single_ns:5.0f} ns/robot-step), batch {r.batch_robot_steps_s:9.3g} "
              f"robot-steps/s ({r.batch_ns:4.0f} ns), lowering {r.lower_ms:.2f} ms/run",
              flush=True)
    return rows


def markdown(rows: list[Row], B: int, reps: int) -> list[str]:
    """The scale section of docs/performance.md."""
    base = rows[0]
    md = [f"Scale (`python benchmarks/scale.py`): S1, polygon formation for n ≥ 4 (side 0.5 m), "
          "mode A, metrics only; the compiled loop alone, medians of "
          f"{reps} (single run of {SINGLE_S:g} s) and {max(1, reps - 2)} (batch of B = {B:,} "
          f"runs of {BATCH_S:g} s on every core); ratios to n = 3 (triangle), measured in the "
          "same run. Lowering: `compile_batch` per run (Python, paid once per run by a sweep).",
          "",
          "| n | single run (steps/s) | ns per robot-step, single | ratio | "
          f"batch B = {B:,} (robot-steps/s) | ns per robot-step, batch | ratio | "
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
    args = ap.parse_args(argv)
    rows = run(args.batch, args.reps, tuple(args.counts))
    print("\n".join(markdown(rows, args.batch, args.reps)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
