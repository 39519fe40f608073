"""What a Dask cluster gives for a large sweep (issue 12, "Distributed scale").

    python benchmarks/dask_scale.py                  # ~3-5 min on 2 cores
    python benchmarks/dask_scale.py --runs 800 --reps 1   # quick look

Runs one sweep of the sweep scenario type (S1, 120 s × 50 Hz, metrics only, as in
``benchmarks/bench.py``) in-process and on Dask LocalClusters of workers × threads
∈ {1×1, 2×1, 1×2}, every socket on 127.0.0.1 (scheduler, workers; dashboard off). Each
figure is the median of ``--reps`` repetitions, all measured in the same run. Then it
measures the inputs of a throughput model in this process:

* ``t_run``   compute per run (``compile_batch`` + engine + metrics), s
* ``f_run``   fixed Python cost per run (building the run's scenario from the overrides), s
* ``o_chunk`` per-chunk overhead of Dask: (Dask 1×1 wall − in-process wall) / chunks, s.
  Its transport part (submit, pickle the spec, ship the rows back), timed alone with a
  chunk task that returns the rows without simulating, is printed beside it; the rest is
  the chunk computing slower in a Dask worker than in-process. When the difference is
  below the transport part (noise), the transport part is used.
* ``w_chunk`` writing one chunk's Parquet file, done serially by the client, s

and the model for C cores running chunks of c runs::

    runs/s(C) = min(C · c / (c · (t_run + f_run) + o_chunk),  c / w_chunk)

(the second term: the client writes every chunk itself). It prints the table, the model's
inputs and the time of a 1,000,000-run sweep on this machine and on C cores.
"""

from __future__ import annotations

import argparse
import os
import pickle
import statistics
import sys
import tempfile
import time
from pathlib import Path

from clustersync.sweep import (
    _apply,
    _materialize,
    _write_chunk,
    parse_sweep,
    run_chunk,
    run_sweep,
)

CONFIGS = ((1, 1), (2, 1), (1, 2))  # workers × threads per worker


def make_spec(runs: int, chunk: int, duration: float = 120.0):
    """``runs`` runs of S1: a 1-field grid of mu_bar × seeds (validation cost stays small)."""
    seeds = 20
    return parse_sweep({"name": "dask-scale", "base": "s1", "seeds": seeds, "chunk_size": chunk,
                        "overrides": {"duration": duration},
                        "grid": {"controller.mu_bar": {"start": -0.4, "stop": 0.4,
                                                       "num": max(1, runs // seeds)}}})


def timed_sweep(spec, **kw) -> float:
    with tempfile.TemporaryDirectory() as out:
        t = time.perf_counter()
        run_sweep(spec, out, progress=False, figures=False, **kw)
        return time.perf_counter() - t


def _warm(_=None) -> int:
    """Load the kernels in a worker (numba cache) before it is timed."""
    run_chunk(make_spec(20, 10, 2.0), 0)
    return os.getpid()


def _no_work_chunk(spec, chunk: int, rows: dict[str, list]) -> tuple[int, dict[str, list]]:
    """A chunk task that returns rows of the chunk's size (``rows``, scattered to the worker
    once) without simulating: its time on a 1×1 cluster is Dask's per-chunk overhead
    (submit, spec pickle, rows back to the client)."""
    return chunk, {k: list(v) for k, v in rows.items()}


def chunk_overhead(client, spec, reps: int) -> float:
    """Median seconds per no-work chunk task, ``spec.n_chunks`` tasks in flight."""
    from dask.distributed import as_completed

    rows = client.scatter(run_chunk(make_spec(spec.chunk_size, spec.chunk_size, 2.0), 0))
    client.submit(_no_work_chunk, spec, 0, rows, pure=False).result()  # warm
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        futs = [client.submit(_no_work_chunk, spec, c, rows, pure=False)
                for c in range(spec.n_chunks)]
        for f in as_completed(futs):
            f.result()
        times.append((time.perf_counter() - t) / spec.n_chunks)
    return statistics.median(times)


def dask_rates(spec, reps: int) -> tuple[dict[tuple[int, int], list[float]], float]:
    from dask.distributed import Client, LocalCluster

    out, overhead = {}, float("nan")
    for w, th in CONFIGS:
        t0 = time.perf_counter()
        cluster = LocalCluster(n_workers=w, threads_per_worker=th, processes=True,
                               host="127.0.0.1", dashboard_address=None,
                               worker_dashboard_address=None)
        try:
            with Client(cluster) as client:
                addr = cluster.scheduler_address
                assert addr.startswith("tcp://127.0.0.1:"), addr
                for info in cluster.scheduler_info["workers"]:
                    assert info.startswith("tcp://127.0.0.1:"), info
                client.run(_warm)
                start = time.perf_counter() - t0
                walls = [timed_sweep(spec, scheduler=addr) for _ in range(reps)]
                if (w, th) == (1, 1):
                    overhead = chunk_overhead(client, spec, reps)
        finally:
            cluster.close()
        out[(w, th)] = walls
        print(f"  dask {w}×{th}: start-up {start:.1f} s, wall {fmt(walls)}", flush=True)
    return out, overhead


def fmt(walls: list[float]) -> str:
    return ", ".join(f"{x:.2f}" for x in walls) + f" s (median {statistics.median(walls):.2f})"


def components(spec, reps: int) -> dict[str, float]:
    """t_run, f_run and w_chunk measured in this process (medians)."""
    c = spec.chunk_size
    data0 = _materialize(spec.base, spec.fields)
    chunk_t, apply_t, write_t = [], [], []
    cols = run_chunk(spec, 0)  # warm
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "chunks").mkdir()
        _write_chunk(Path(d), 0, cols)  # warm (pyarrow import)
        for k in range(reps):
            t = time.perf_counter()
            cols = run_chunk(spec, k % spec.n_chunks)
            chunk_t.append(time.perf_counter() - t)
            t = time.perf_counter()
            for r in range(c):
                over, seed = spec.run_overrides(r)
                _apply(spec.base, data0, over, seed, "x")
            apply_t.append(time.perf_counter() - t)
            t = time.perf_counter()
            _write_chunk(Path(d), k, cols)
            write_t.append(time.perf_counter() - t)
    f_run = statistics.median(apply_t) / c
    return {"chunk": statistics.median(chunk_t), "f_run": f_run,
            "t_run": statistics.median(chunk_t) / c - f_run,
            "w_chunk": statistics.median(write_t)}


def model(cores: int, c: int, t_run: float, f_run: float, o_chunk: float,
          w_chunk: float) -> float:
    """Model runs/s on ``cores`` cores with chunks of ``c`` runs."""
    return min(cores * c / (c * (t_run + f_run) + o_chunk), c / w_chunk)


def hms(s: float) -> str:
    if s >= 3600:
        return f"{s / 3600:.1f} h"
    return f"{s / 60:.1f} min" if s >= 60 else f"{s:.0f} s"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2000, help="runs per measurement")
    ap.add_argument("--chunk", type=int, default=200, help="runs per chunk")
    ap.add_argument("--reps", type=int, default=3, help="repetitions per figure")
    args = ap.parse_args()
    spec = make_spec(args.runs, args.chunk)
    n, c, k = spec.n_runs, spec.chunk_size, spec.n_chunks
    print(f"sweep: {n} runs of S1 120 s × 50 Hz, {k} chunks of {c}, {os.cpu_count()} cores; "
          f"pickled spec {len(pickle.dumps(spec)) / 1024:.0f} KiB (sent with every chunk)",
          flush=True)
    _warm()
    base = [timed_sweep(spec, workers=1) for _ in range(args.reps)]
    print(f"  in-process: wall {fmt(base)}", flush=True)
    pool = [timed_sweep(spec, workers=2) for _ in range(args.reps)]
    print(f"  2 local processes (--workers 2): wall {fmt(pool)}", flush=True)
    dk, transport = dask_rates(spec, args.reps)
    comp = components(spec, args.reps)
    b = statistics.median(base)
    o_chunk = max(transport, (statistics.median(dk[(1, 1)]) - b) / k)
    inputs = {"t_run": comp["t_run"], "f_run": comp["f_run"], "o_chunk": o_chunk,
              "w_chunk": comp["w_chunk"]}
    rows = [("in-process (1 core)", 1, b), ("--workers 2 (process pool)", 2,
                                            statistics.median(pool))]
    rows += [(f"Dask LocalCluster {w}×{th}", w, statistics.median(v)) for (w, th), v in
             dk.items()]
    print(f"\nload average during the run: {os.getloadavg()[0]:.2f} (1 min) on "
          f"{os.cpu_count()} cores")
    print("\n| executor | runs/s (median) | runs/s per worker process | model runs/s |")
    print("|---|---|---|---|")
    for name, cores, wall in rows:
        over = inputs if name.startswith("Dask") else {**inputs, "o_chunk": 0.0}
        m = model(cores, c, **over)
        print(f"| {name} | {n / wall:.0f} | {n / wall / cores:.0f} | {m:.0f} |")
    print(f"\nmodel inputs (medians): t_run = {inputs['t_run'] * 1e3:.2f} ms compute per run, "
          f"f_run = {inputs['f_run'] * 1e3:.2f} ms fixed Python per run, "
          f"o_chunk = {o_chunk * 1e3:.0f} ms Dask overhead per chunk of {c} (of which "
          f"transport {transport * 1e3:.0f} ms), "
          f"w_chunk = {comp['w_chunk'] * 1e3:.0f} ms client-side Parquet write per chunk")
    per_core = model(1, c, **inputs)
    cap = c / inputs["w_chunk"]
    print(f"model: {per_core:.0f} runs/s per core; client write cap {cap:.0f} runs/s "
          f"(reached at C ≈ {cap / per_core:.0f} cores)")
    best = max(n / wall for _, _, wall in rows)
    print(f"\n1,000,000 runs on this machine (best measured {best:.0f} runs/s): "
          f"{hms(1e6 / best)}")
    for cores in (2, 8, 32, 128, 512):
        r = model(cores, c, **inputs)
        print(f"1,000,000 runs on C = {cores:>3} cores (model): {r:,.0f} runs/s, "
              f"{hms(1e6 / r)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
