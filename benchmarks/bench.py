"""clustersync benchmarks: one command, one table, each figure beside its baseline.

    python benchmarks/bench.py               # full (several minutes), writes docs/performance.md
    python benchmarks/bench.py --quick       # smaller sizes, prints only
    python benchmarks/bench.py --only scale  # only the robot-count table (benchmarks/scale.py)

Every engine figure is the median of several repetitions and is printed beside the
baseline measured in the same run: the same closed loop driven from a plain Python loop,
one control step of one run per call (``clustersync.sim.simulate_stepwise``). Machines
here are noisy, so compare ratios, not absolute numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import scale  # benchmarks/scale.py: benchmarks/ is on sys.path when this file is run

import clustersync as cs
from clustersync.sim import simulate, simulate_stepwise

ROOT = Path(__file__).resolve().parents[1]
ROBOTS = 3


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


def baseline_rate(duration: float = 4.0, runs: int = 2, reps: int = 3) -> float:
    """Run-steps per second of the per-step Python loop."""
    s = scenario(duration)
    t = median_time(lambda: simulate_stepwise([s] * runs), reps)
    return runs * steps(duration) / t


def engine_rate(batch: int, duration: float, reps: int) -> float:
    s = scenario(duration)
    t = median_time(lambda: simulate([s] * batch, record=False, progress=False), reps)
    return batch * steps(duration) / t


SWEEP_CODE = r"""
import json, resource, sys, tempfile, time
from clustersync.sweep import parse_sweep, run_sweep
n = int(sys.argv[1]); side = int(round(n ** 0.5))
data = {"name": "bench", "base": "s1", "seeds": 1, "chunk_size": int(sys.argv[2]),
        "overrides": {"duration": 120.0},
        "grid": {"controller.mu_bar": {"start": -0.4, "stop": 0.4, "num": side},
                 "controller.beta_bar": {"start": -0.4, "stop": 0.4, "num": n // side}}}
spec = parse_sweep(data)
with tempfile.TemporaryDirectory() as out:
    t = time.perf_counter()
    res = run_sweep(spec, out, workers=int(sys.argv[3]), progress=False, figures=False)
    wall = time.perf_counter() - t
self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
child_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
print(json.dumps({"runs": spec.n_runs, "wall": wall, "self_mib": self_kb / 1024,
                  "child_mib": child_kb / 1024}))
"""


def sweep(runs: int, chunk: int, workers: int) -> dict:
    out = subprocess.run([sys.executable, "-c", SWEEP_CODE, str(runs), str(chunk), str(workers)],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numba

    return (f"{cpu}, {os.cpu_count()} logical cores, {platform.system()} "
            f"{platform.release()}, Python {platform.python_version()}, NumPy {np.__version__},"
            f" numba {numba.__version__}")


SCALE_BEGIN, SCALE_END = "<!-- scale -->", "<!-- /scale -->"


def scale_section(quick: bool, reps: int) -> list[str]:
    """Run benchmarks/scale.py; its Markdown between the scale markers."""
    B = 200 if quick else 1000
    print(f"\nscale: cost per robot-step for n = {', '.join(map(str, scale.COUNTS))}")
    rows = scale.run(B, reps)
    return [SCALE_BEGIN, *scale.markdown(rows, B, reps), SCALE_END]


def write_docs(table: list[str] | None, scale_md: list[str]) -> Path:
    """docs/performance.md: the generated part (``table``, or the one on disk when None)
    with ``scale_md`` as its scale section, then the notes below ``<!-- notes -->`` as
    they are."""
    perf = ROOT / "docs" / "performance.md"
    perf.parent.mkdir(exist_ok=True)
    old = perf.read_text() if perf.exists() else ""
    head, _, tail = old.partition("<!-- notes -->")
    if table is None:
        table = head.rstrip("\n").split("\n")
        if SCALE_BEGIN in table and SCALE_END in table:
            i, j = table.index(SCALE_BEGIN), table.index(SCALE_END)
            table = table[:i] + table[j + 1:]
        while table and not table[-1]:
            table.pop()
    perf.write_text("\n".join([*table, "", *scale_md]) + "\n\n<!-- notes -->"
                    + (tail or "\n"))
    return perf


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes; do not write the docs")
    ap.add_argument("--reps", type=int, default=5, help="repetitions per engine figure")
    ap.add_argument("--only", choices=["scale"], help="run one section (and write it)")
    args = ap.parse_args()
    q = args.quick
    reps = 3 if q else args.reps
    if args.only == "scale":
        md = scale_section(q, reps)
        if not q:
            print(f"\nwrote {write_docs(None, md)}")
        return 0
    rows: list[tuple[str, str, str, str, str]] = []
    base = baseline_rate()
    print(f"baseline (per-step Python loop): {base:,.0f} run-steps/s")

    single = engine_rate(1, 30.0 if q else 120.0, reps)
    rows.append(("single 3-robot run", "closed-loop steps/s", f"{single:,.0f}", f"{base:,.0f}",
                 "≥ 500,000"))
    for B in (1, 100, 10_000 if not q else 1000):
        r = engine_rate(B, 10.0, reps if B < 10_000 else 3)
        rows.append((f"batch B = {B:,}", "robot-steps/s", f"{ROBOTS * r:,.3g}",
                     f"{ROBOTS * base:,.3g}", "≥ 1e7 at B = 10,000" if B >= 1000 else ""))
    n_sweep = 400 if q else 10_000
    sw = sweep(n_sweep, 500 if not q else 100, os.cpu_count() or 2)
    base_wall = n_sweep * steps(120.0) / base
    rows.append((f"sweep {sw['runs']:,} runs × 120 s × 50 Hz", "wall time (s)",
                 f"{sw['wall']:.1f}", f"{base_wall:,.0f} (extrapolated)", "≤ 30 s"))
    peak = sw["self_mib"] + (os.cpu_count() or 2) * sw["child_mib"]
    rows.append(("peak memory of that sweep", "resident MiB",
                 f"{peak:.0f} (main {sw['self_mib']:.0f} + {os.cpu_count()} × worker "
                 f"≤ {sw['child_mib']:.0f})", "–", "≤ 1,024"))
    scaling = []
    for B in (1, 10, 100, 1000, 10_000 if not q else 2000):
        r = engine_rate(B, 10.0, 3)
        scaling.append((B, 1e9 / r))
    head = ("benchmark", "unit", "clustersync engine (median)", "baseline (same run)", "target")
    table = [head, *rows]
    widths = [max(len(r[i]) for r in table) for i in range(5)]
    lines = [" | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in table]
    lines.insert(1, "-+-".join("-" * w for w in widths))
    print("\n".join(lines))
    print("\ncost of one closed-loop run-step vs batch size (engine, parallel when B ≥ 64):")
    for B, ns in scaling:
        print(f"  B = {B:>6,}: {ns:8.0f} ns per run-step ({ns / ROBOTS:6.0f} ns per robot-step)")
    scale_md = scale_section(q, reps)
    if not q:
        md = ["# Performance", "", f"Measured by `python benchmarks/bench.py` on {machine()}, "
              f"{time.strftime('%Y-%m-%d')}. Engine figures are medians of {reps} repetitions "
              "(3 for B = 10,000); the baseline is the same closed loop driven one step of one "
              "run at a time from Python (`simulate_stepwise`), measured in the same run.", "",
              "| " + " | ".join(head) + " |", "|" + "---|" * 5]
        md += ["| " + " | ".join(r) + " |" for r in rows]
        md += ["", "Cost of one run-step (3 robots) vs batch size B:", "",
               "| B | ns per run-step | ns per robot-step |", "|---|---|---|"]
        md += [f"| {B:,} | {ns:.0f} | {ns / ROBOTS:.0f} |" for B, ns in scaling]
        print(f"\nwrote {write_docs(md, scale_md)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
