"""clustersync benchmarks: one command, issue 12's target table, each figure beside its baseline.

    python benchmarks/bench.py               # full (about 6 min), writes docs/performance.md
    python benchmarks/bench.py --quick       # smaller sizes, no cold start, prints only
    python benchmarks/bench.py --only scale  # only the robot-count table (benchmarks/scale.py)

Every figure is printed beside a baseline measured in the same run:

- batch and single-run throughput: the same closed loop as a plain vectorised NumPy loop
  over runs (``benchmarks/numpy_loop.py``, checked here against ``clustersync.simulate`` to
  ≤ 1e-9 m over 60 s);
- the 10,000-run sweep: that NumPy loop's rate extrapolated to the sweep's robot-steps;
- the first ``clustersync run`` of a fresh clone with an empty numba cache
  (``benchmarks/coldstart.py``, this interpreter on the clone's sources): the warm second
  run;
- robot-steps/s at n = 20: the n = 3 triangle (``benchmarks/scale.py``).

Engine figures are medians of several repetitions. Machines here are shared and noisy (the
load average is printed), so compare ratios, not absolute numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import coldstart  # benchmarks/*.py: benchmarks/ is on sys.path when this file is run
import numpy_loop
import scale
from machine import machine

import clustersync as cs
from clustersync import batch as cb
from clustersync.sim import simulate

ROOT = Path(__file__).resolve().parents[1]
ROBOTS = 3
SWEEP_RUNS, SWEEP_S = 10_000, 120.0


def scenario(duration: float):
    return cs.with_overrides(cs.load_scenario("s1"), {"duration": duration})


def median_time(fn, reps: int) -> float:
    fn()  # warm-up: compile / load the kernels
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def steps(duration: float) -> int:
    return round(duration * 50) + 1


def engine_rate(batch: int, duration: float, reps: int) -> float:
    """Median run-steps/s of ``clustersync.simulate`` (metrics only, the whole call)."""
    s = scenario(duration)
    t = median_time(lambda: simulate([s] * batch, record=False, progress=False), reps)
    return batch * steps(duration) / t


def loop_rate(batch: int, duration: float, reps: int) -> tuple[float, float]:
    """Median run-steps/s of the compiled loop alone over a lowered batch (wall, CPU time),
    on the path ``simulate`` takes (parallel for B ≥ 64)."""
    lowered = cb.compile_batch([scenario(duration)] * batch)
    scale.engine_seconds(lowered, batch >= 64)  # warm-up
    t = [scale.engine_seconds(lowered, batch >= 64) for _ in range(reps)]
    wall, cpu = (statistics.median(x) for x in zip(*t, strict=True))
    return batch * lowered.n_steps / wall, batch * lowered.n_steps / cpu


def numpy_rate(batch: int, duration: float, reps: int) -> float:
    """Median run-steps/s of benchmarks/numpy_loop.py over ``batch`` runs."""
    return numpy_loop.rate(batch, duration, reps) / ROBOTS


SWEEP_CODE = r"""
import json, resource, sys, tempfile, time
from clustersync.sweep import parse_sweep, run_sweep
n = int(sys.argv[1]); side = int(round(n ** 0.5))
data = {"name": "bench", "base": "s1", "seeds": 1, "chunk_size": int(sys.argv[2]),
        "overrides": {"duration": 120.0},
        "grid": {"controller.mu_bar": {"start": -0.4, "stop": 0.4, "num": side},
                 "controller.beta_bar": {"start": -0.4, "stop": 0.4, "num": n // side}}}
t = time.perf_counter()
spec = parse_sweep(data)
with tempfile.TemporaryDirectory() as out:
    res = run_sweep(spec, out, workers=int(sys.argv[3]), progress=False, figures=False)
    wall = time.perf_counter() - t
self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
child_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
print(json.dumps({"runs": spec.n_runs, "wall": wall, "self_mib": self_kb / 1024,
                  "child_mib": child_kb / 1024}))
"""


def sweep(runs: int, chunk: int, workers: int) -> dict:
    """One sweep in a fresh interpreter: wall time from ``parse_sweep`` to the last chunk
    written, and the peak RSS of the main process and of its largest worker."""
    out = subprocess.run([sys.executable, "-c", SWEEP_CODE, str(runs), str(chunk), str(workers)],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def cold_start() -> dict:
    """benchmarks/coldstart.py on HEAD with ``--reuse-venv``: (cold wall, cold CPU, warm
    wall, warm CPU) in s of ``clustersync run`` in a fresh clone, empty numba cache."""
    row = coldstart.measure("HEAD", True, 0)
    cells = [c.strip() for c in row.strip("|").split("|")]
    return {"sha": cells[0], "cold": float(cells[1]), "cold_cpu": float(cells[2]),
            "warm": float(cells[3]), "warm_cpu": float(cells[4])}


def load() -> str:
    return ", ".join(f"{x:.1f}" for x in os.getloadavg())


SCALE_BEGIN, SCALE_END = "<!-- scale -->", "<!-- /scale -->"
NOTES = "<!-- notes -->"
# other generators' marked blocks: <!-- name -->…<!-- /name --> and
# <!-- name: begin …-->…<!-- name: end --> (clustersync.report's style)
_BLOCK = re.compile(r"<!-- ([\w-]+) -->.*?<!-- /\1 -->|<!-- ([\w-]+): begin.*?-->.*?"
                    r"<!-- \2: end -->", re.S)


def scale_section(quick: bool, reps: int) -> tuple[list[str], list]:
    """Run benchmarks/scale.py; its Markdown between the scale markers, and its rows."""
    B = 200 if quick else 1000
    print(f"\nscale: cost per robot-step for n = {', '.join(map(str, scale.COUNTS))}", flush=True)
    rows = scale.run(B, reps)
    return [SCALE_BEGIN, *scale.markdown(rows, B, reps), SCALE_END], rows


def write_docs(table: list[str] | None, scale_md: list[str]) -> Path:
    """docs/performance.md: bench.py's section (``table``, or the one on disk when None)
    with ``scale_md`` as its scale block, then everything from ``<!-- notes -->`` on as it
    is. Any other generator's marked block found above the notes is kept, after the scale
    block, as :func:`clustersync.report.keep_generated_blocks` keeps them in results.md."""
    perf = ROOT / "docs" / "performance.md"
    perf.parent.mkdir(exist_ok=True)
    old = perf.read_text() if perf.exists() else ""
    head, sep, tail = old.partition(NOTES)
    if not sep:
        head, tail = "", ""
    kept = [m.group(0) for m in _BLOCK.finditer(head)
            if (m.group(1) or m.group(2)) != "scale"]
    if table is None:
        own = _BLOCK.sub("", head).rstrip("\n").split("\n")
        while own and not own[-1].strip():
            own.pop()
        table = own
    parts = ["\n".join(table), "\n".join(scale_md), *kept]
    new_head = "\n\n".join(p.strip("\n") for p in parts if p.strip())
    perf.write_text(new_head + "\n\n" + NOTES + (tail or "\n"))
    return perf


def _cmp(measured: float, target: float, higher: bool) -> str:
    """'yes (×k margin)' or 'no: ×k short' of a figure against its target."""
    if higher:
        ok, k = measured >= target, (measured / target if target else float("inf"))
    else:
        ok, k = measured <= target, (target / measured if measured else float("inf"))
    return f"yes (×{k:.2f})" if ok else f"no: ×{1 / k:.2f} short"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes; do not write the docs")
    ap.add_argument("--reps", type=int, default=5, help="repetitions per engine figure")
    ap.add_argument("--only", choices=["scale"], help="run one section (and write it)")
    args = ap.parse_args()
    q = args.quick
    reps = 3 if q else args.reps
    if args.only == "scale":
        md, _ = scale_section(q, reps)
        if not q:
            print(f"\nwrote {write_docs(None, md)}")
        return 0
    cores = os.cpu_count() or 2
    load0 = load()
    print(f"load average at the start: {load0} on {cores} cores", flush=True)
    diff = numpy_loop.check(60.0, batch=4)  # asserts ≤ 1e-9 m / rad

    rows: list[tuple[str, str, str, str, str, str]] = []
    # batch throughput, n = 3
    B_big = 1000 if q else 10_000
    eng_dur, np_dur = (4.0, 2.0) if q else (10.0, 4.0)
    eng_b = ROBOTS * engine_rate(B_big, eng_dur, 3)
    loop_b, loop_b_cpu = (ROBOTS * x for x in loop_rate(B_big, eng_dur, 3))
    np_b = ROBOTS * numpy_rate(B_big, np_dur, 3)
    print(f"batch B = {B_big:,}: engine {eng_b:.3g} (loop alone {loop_b:.3g}), numpy loop "
          f"{np_b:.3g} robot-steps/s", flush=True)
    rows.append((f"batch robot-steps/s at B = {B_big:,}, n = 3", "2.2e6", "≥ 2e7",
                 f"{eng_b:.3g} (`simulate`, runs of {eng_dur:g} s; compiled loop alone "
                 f"{loop_b:.3g}; {loop_b_cpu:.3g} per CPU-second)",
                 f"{np_b:.3g} (numpy loop, runs of {np_dur:g} s)", _cmp(eng_b, 2e7, True)))
    # single run
    single_dur = 30.0 if q else 120.0
    eng_1 = engine_rate(1, single_dur, reps)
    loop_1, loop_1_cpu = loop_rate(1, single_dur, 3 * reps)  # short: more repetitions
    np_1 = numpy_rate(1, 4.0 if q else 10.0, reps)
    print(f"single run: engine {eng_1:,.0f} (loop alone {loop_1:,.0f}), numpy loop "
          f"{np_1:,.0f} steps/s", flush=True)
    rows.append(("single 3-robot run, steps/s", "3.7e5 – 5.3e5", "≥ 1e6",
                 f"{eng_1:,.0f} (`simulate`, {single_dur:g} s run; loop alone {loop_1:,.0f}, "
                 f"{loop_1_cpu:,.0f} per CPU-second)", f"{np_1:,.0f} (numpy loop, B = 1)",
                 f"{_cmp(eng_1, 1e6, True)} by wall; {_cmp(loop_1_cpu, 1e6, True)} by the "
                 "loop's CPU time"))
    # the sweep
    n_sweep = 400 if q else SWEEP_RUNS
    sw = sweep(n_sweep, 100 if q else 500, cores)
    np_wall = n_sweep * steps(SWEEP_S) / (np_b / ROBOTS)
    peak = sw["self_mib"] + cores * sw["child_mib"]
    print(f"sweep of {sw['runs']:,} runs: {sw['wall']:.1f} s, peak {peak:.0f} MiB", flush=True)
    rows.append((f"sweep of {sw['runs']:,} runs × 120 s × 50 Hz, wall", "65.9 s", "≤ 10 s",
                 f"{sw['wall']:.1f} s ({cores} worker threads, parse_sweep included)",
                 f"{np_wall:.0f} s (numpy loop's rate extrapolated, one core)",
                 _cmp(sw["wall"], 10.0 * n_sweep / SWEEP_RUNS, False)))
    rows.append(("peak RSS of that sweep", "743 MiB", "≤ 1 GiB",
                 f"{peak:.0f} MiB (one process, its threads included)" if not sw["child_mib"]
                 else f"{peak:.0f} MiB (main {sw['self_mib']:.0f} + {cores} × worker "
                 f"≤ {sw['child_mib']:.0f})", "–", _cmp(peak, 1024.0, False)))
    # cold start
    if q:
        rows.append(("first `clustersync run` after a fresh install", "40–55 s", "≤ 15 s",
                     "not measured (--quick)", "–", "–"))
    else:
        print("cold start: fresh clone of HEAD, empty numba cache ...", flush=True)
        cs0 = cold_start()
        print(f"cold start: {cs0}", flush=True)
        rows.append(("first `clustersync run` after a fresh install", "40–55 s", "≤ 15 s",
                     f"{cs0['cold']:.1f} s wall, {cs0['cold_cpu']:.1f} s CPU (clone of "
                     f"{cs0['sha']}, this venv)",
                     f"{cs0['warm']:.1f} s wall (the warm second run)",
                     _cmp(cs0["cold"], 15.0, False)))
    # robot count
    scale_md, srows = scale_section(q, reps)
    r3 = next(r for r in srows if r.label == "3")
    r20 = next(r for r in srows if r.n == max(scale.COUNTS))
    ratio = r20.batch_robot_steps_s / r3.batch_robot_steps_s
    cpu_ratio = r3.batch_ns / r20.batch_ns
    rows.append((f"robot-steps/s at n = {r20.n} vs n = 3", "—", "within 2×",
                 f"{r20.batch_robot_steps_s:.3g} at n = {r20.n} (×{ratio:.2f} of n = 3; CPU "
                 f"ns ×{cpu_ratio:.2f})", f"{r3.batch_robot_steps_s:.3g} at n = 3",
                 "yes" if min(ratio, cpu_ratio) >= 0.5 else f"no: ×{1 / ratio:.1f}"))
    load1 = load()
    head = ("figure", "today (issue 12)", "target", "measured (median)", "baseline (same run)",
            "met? / gap")
    table = [head, *rows]
    widths = [max(len(r[i]) for r in table) for i in range(len(head))]
    lines = [" | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in table]
    lines.insert(1, "-+-".join("-" * w for w in widths))
    print("\n" + "\n".join(lines))
    print(f"\nnumpy loop vs simulate: max final-pose difference {diff:.1e} (60 s, 4 runs); "
          f"load average {load0} at the start, {load1} at the end ({cores} cores)")
    if not q:
        md = ["# Performance", "",
              f"Measured by `python benchmarks/bench.py` on {machine()}, "
              f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; load average "
              f"{load0} at the start and {load1} at the end (1, 5, 15 min; the machine is "
              "shared, other sessions were running). Issue 12's targets, each figure beside "
              "a baseline measured in the same run.", "",
              "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        md += ["| " + " | ".join(r) + " |" for r in rows]
        md += ["",
               f"- Throughput: `clustersync.simulate` (metrics only, the whole call including "
               f"lowering), medians of 3 at B = {B_big:,} and of {reps} for the single run, "
               "wall clock; the compiled loop alone (lowered before the clock starts) by wall "
               f"and CPU time (every thread's), medians of 3 and {3 * reps}. The baseline is "
               "`benchmarks/numpy_loop.py`, the same closed loop "
               "(S1, mode A, ideal sensing, curvature saturation, exact arc plant) as whole-"
               "array NumPy operations over runs, one core; it agrees with `simulate` to "
               f"{diff:.1e} m in the final poses after 60 s (asserted ≤ 1e-9 m each run). "
               "Its B = 10,000 runs are shorter than the engine's (its cost per step does "
               "not depend on the duration).",
               "- Sweep: `SWEEP_CODE` in a fresh interpreter, a 100 × 100 gain grid "
               "(controller.mu_bar × controller.beta_bar) on S1, 120 s runs, chunks of 500, "
               "one worker thread per core; wall from `parse_sweep` to the last chunk written; "
               "peak RSS of the process (+ cores × the largest child, were there any). One "
               "measurement, no median.",
               "- Cold start: `benchmarks/coldstart.py` (`measure('HEAD', reuse_venv=True)`): "
               "`clustersync run` in a fresh clone of HEAD with an empty `NUMBA_CACHE_DIR`, "
               "this venv's interpreter on the clone's sources (no pip install timed); the "
               "baseline is the second, warm run. One measurement.",
               f"- Robot count: `benchmarks/scale.py`, batch of {1000:,} runs of 10 s on every "
               "core, medians, interleaved across n; the ratio of wall-clock robot-steps/s and "
               "of CPU ns per robot-step to n = 3 (table below)."]
        print(f"\nwrote {write_docs(md, scale_md)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
