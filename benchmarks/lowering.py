"""Sweep fixed costs (issue 12): lowering a sweep's runs by columns vs run by run.

    python benchmarks/lowering.py                      # ~6 min on 2 cores
    python benchmarks/lowering.py --points 10000 --no-sweep      # lowering only, ~30 s

A 2-field gain grid on S1 (controller.mu_bar × controller.beta_bar, 120 s runs, chunks of
500, one seed), as ``benchmarks/bench.py`` sweeps it. Three figures, old (the per-run path,
``CLUSTERSYNC_SWEEP_LOWERING=per-run``) beside new (:mod:`clustersync.lowering`), measured
in the same run:

1. validation: ``parse_sweep`` wall time (every distinct value, then every point);
2. lowering per run: what ``run_chunk`` does before the engine (old: build each run's
   scenario, then ``compile_batch`` per batch key; new: ``SweepLowering.lower``), per
   chunk divided by its runs, the median over chunks (new: every chunk of ``--reps``
   passes; old: ``--old-chunks`` chunks spread over the sweep, since a run's cost does
   not depend on how many there are);
3. the sweep end to end: ``run_sweep`` of ``--sweep-runs`` runs in a fresh interpreter
   with every core (``bench.py``'s SWEEP_CODE), its wall time with and without
   ``parse_sweep``, and the peak resident memory of the main process and of the largest
   worker.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

ENV = "CLUSTERSYNC_SWEEP_LOWERING"


def sweep_data(points: int, chunk: int = 500) -> dict:
    side = max(d for d in range(1, int(points ** 0.5) + 1) if points % d == 0)
    return {"name": "bench", "base": "s1", "seeds": 1, "chunk_size": chunk,
            "overrides": {"duration": 120.0},
            "grid": {"controller.mu_bar": {"start": -0.4, "stop": 0.4, "num": side},
                     "controller.beta_bar": {"start": -0.4, "stop": 0.4,
                                             "num": points // side}}}


def parse(points: int, path: str):
    from clustersync.sweep import parse_sweep

    os.environ[ENV] = path
    t = time.perf_counter()
    spec = parse_sweep(sweep_data(points))
    return spec, time.perf_counter() - t


def lower_old(spec, chunk: int) -> None:
    from clustersync.batch import compile_batch
    from clustersync.sweep import _apply, _materialize, batch_key, chunk_runs

    data0 = _materialize(spec.base, spec.fields)
    scen = []
    for r in chunk_runs(spec, chunk):
        over, seed = spec.run_overrides(r)
        scen.append(_apply(spec.base, data0, over, seed, f"{spec.base.name}-run{r}"))
    groups: dict = {}
    for s in scen:
        groups.setdefault(batch_key(s), []).append(s)
    for group in groups.values():
        compile_batch(group)


def lower_new(spec, chunk: int) -> None:
    from clustersync.sweep import _lowering, _materialize, chunk_runs

    runs = list(chunk_runs(spec, chunk))
    low = _lowering(spec.base, _materialize(spec.base, spec.fields), spec.fields)
    low.lower([spec.points[r // spec.seeds] for r in runs],
              [spec.base.seed + r % spec.seeds for r in runs],
              [f"{spec.base.name}-run{r}" for r in runs])


def per_run_cost(spec, lower, chunks: list[int], reps: int) -> float:
    """Median over chunks (and passes) of the lowering time per run (s)."""
    from clustersync.sweep import chunk_runs

    samples = []
    for _ in range(reps):
        for c in chunks:
            t = time.perf_counter()
            lower(spec, c)
            samples.append((time.perf_counter() - t) / len(chunk_runs(spec, c)))
    return statistics.median(samples)


SWEEP_CODE = r"""
import json, resource, sys, tempfile, time
t0 = time.perf_counter()
from clustersync.sweep import parse_sweep, run_sweep
sys.path.insert(0, sys.argv[3])
from lowering import sweep_data
spec = parse_sweep(sweep_data(int(sys.argv[1])))
t1 = time.perf_counter()
with tempfile.TemporaryDirectory() as out:
    res = run_sweep(spec, out, workers=int(sys.argv[2]), progress=False, figures=False)
t2 = time.perf_counter()
print(json.dumps({"runs": spec.n_runs, "parse": t1 - t0, "run": t2 - t1,
                  "self_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "child_mib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))
"""


def sweep_wall(runs: int, path: str) -> dict:
    env = {**os.environ, ENV: path}
    here = os.path.dirname(os.path.abspath(__file__))
    out = subprocess.run([sys.executable, "-c", SWEEP_CODE, str(runs), str(os.cpu_count() or 2),
                          here], capture_output=True, text=True, check=True, env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--reps", type=int, default=3, help="passes over the chunks (new)")
    ap.add_argument("--old-chunks", type=int, default=10,
                    help="chunks lowered by the per-run path per size")
    ap.add_argument("--sweep-runs", type=int, default=10_000)
    ap.add_argument("--no-sweep", action="store_true", help="skip the end-to-end sweeps")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    rows = []
    for n in args.points:
        spec, t_new = parse(n, "")
        ref, t_old = parse(n, "per-run")
        assert ref.text == spec.text and ref.notes == spec.notes
        os.environ[ENV] = ""
        every = list(range(spec.n_chunks))
        step = max(1, spec.n_chunks // args.old_chunks)
        sample = every[::step][:args.old_chunks]
        new = per_run_cost(spec, lower_new, every, args.reps)
        old = per_run_cost(spec, lower_old, sample, 1)
        rows.append((n, t_old, t_new, old, new))
        print(f"{n:,} points: validation {t_old:.2f} s -> {t_new:.3f} s; lowering "
              f"{old * 1e6:.0f} -> {new * 1e6:.1f} us/run", flush=True)
    print("\n| points | validation old (s) | new (s) | lowering old (µs/run) | new (µs/run) "
          "| old lowering of all runs (s) | new (s) |")
    print("|---|---|---|---|---|---|---|")
    for n, t_old, t_new, old, new in rows:
        print(f"| {n:,} | {t_old:.2f} | {t_new:.3f} | {old * 1e6:.0f} | {new * 1e6:.1f} | "
              f"{old * n:.1f} | {new * n:.2f} |")
    if args.no_sweep:
        return
    res = {}
    for path in ("", "per-run"):
        res[path] = sweep_wall(args.sweep_runs, path)
        print(f"sweep ({path or 'columns'}): {res[path]}", flush=True)
    print(f"\n| sweep of {args.sweep_runs:,} runs × 120 s × 50 Hz, {os.cpu_count()} workers "
          "| before (per-run) | after (columns) |")
    print("|---|---|---|")
    b, a = res["per-run"], res[""]
    print(f"| parse_sweep (s) | {b['parse']:.1f} | {a['parse']:.1f} |")
    print(f"| run_sweep wall (s) | {b['run']:.1f} | {a['run']:.1f} |")
    print(f"| total (s) | {b['parse'] + b['run']:.1f} | {a['parse'] + a['run']:.1f} |")
    print(f"| peak RSS main / largest worker (MiB) | {b['self_mib']:.0f} / "
          f"{b['child_mib']:.0f} | {a['self_mib']:.0f} / {a['child_mib']:.0f} |")


if __name__ == "__main__":
    main()
