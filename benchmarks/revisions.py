"""Two (or more) revisions of the engine side by side, alternated in one invocation.

    python benchmarks/revisions.py fb2c63d HEAD           # 3 rounds, the first is the baseline
    python benchmarks/revisions.py fb2c63d HEAD --rounds 5

Each revision is exported (``git archive``) into a temporary directory with its own numba
cache; a child process per revision compiles it first (not timed). Then every round runs
one child per revision, in turn, so a noisy neighbour slows them alike. Each child measures
on S1 (3 robots, mode A, metrics only):

- **single**: the compiled loop alone over one 120 s run (``advance_serial``), closed-loop
  steps/s by the thread's CPU time, median of 5;
- **batch loop**: the compiled loop alone over B = 2,000 runs of 10 s on every core
  (``advance_parallel``), robot-steps/s by wall clock and per CPU-second, median of 3;
- **simulate**: ``clustersync.simulate`` of B = 10,000 runs of 10 s (lowering, loop and
  metrics), robot-steps/s by wall clock, median of 3: the batch row of ``bench.py``.

The table gives the median over the rounds and the ratio to the first revision. The probe
uses the engine's API as of 2026-12 (``compile_batch``, ``new_state``, ``advance_serial``,
``advance_parallel``); older revisions may not run it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PROBE = r"""
import json, os, statistics, sys, time
import numpy as np
import clustersync as cs
from clustersync import batch as cb
from clustersync import engine as E
from clustersync.sim import simulate

def scen(duration):
    return cs.with_overrides(cs.load_scenario("s1"), {"duration": duration})

def loop(batch, parallel):
    st, D = cb.new_state(batch, len(batch.scenarios))
    rec = np.zeros((1, 1, batch.n, 3))
    advance = E.advance_parallel if parallel else E.advance_serial
    clock = time.process_time if parallel else time.thread_time
    t, c = time.perf_counter(), clock()
    advance(0, batch.n_steps, batch.n_steps, batch.dt, batch.n_sub, batch.coeffs,
            batch.params, batch.plant, batch.sensing, batch.dists, batch.delay, batch.keys,
            st, D, False, rec, rec, cb.safety_inputs(batch, False), cb.filter_shape(batch))
    return time.perf_counter() - t, clock() - c

quick = sys.argv[1] == "warm"
one = cb.compile_batch([scen(120.0)])
many = cb.compile_batch([scen(10.0)] * (64 if quick else 2000))
loop(one, False); loop(many, True)
s10 = scen(10.0)
simulate([s10] * 64, record=False, progress=False)
if quick:
    print(json.dumps({}))
    sys.exit(0)
single = statistics.median(loop(one, False)[1] for _ in range(5))
bl = [loop(many, True) for _ in range(3)]
wall, cpu = (statistics.median(x) for x in zip(*bl))
rs = 3 * many.n_steps * len(many.scenarios)
sims = []
for _ in range(3):
    t = time.perf_counter()
    simulate([s10] * 10_000, record=False, progress=False)
    sims.append(time.perf_counter() - t)
print(json.dumps({"single": one.n_steps / single, "batch": rs / wall, "batch_cpu": rs / cpu,
                  "simulate": 3 * 10_000 * many.n_steps / statistics.median(sims),
                  "load": os.getloadavg()[0]}))
"""

FIGURES = (("single", "single run, loop steps/s (CPU)", "{:,.0f}"),
           ("batch", "batch loop B = 2,000, robot-steps/s (wall)", "{:.3g}"),
           ("batch_cpu", "batch loop, robot-steps per CPU-second", "{:.3g}"),
           ("simulate", "simulate B = 10,000, robot-steps/s (wall)", "{:.3g}"))


def export(rev: str, into: Path) -> tuple[Path, str]:
    """The tree of ``rev`` in ``into`` (git archive); returns it and the short hash."""
    sha = subprocess.run(["git", "rev-parse", "--short", rev], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout.strip()
    into.mkdir(parents=True)
    archive = subprocess.run(["git", "archive", sha], cwd=ROOT, check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into, sha


def probe(tree: Path, mode: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree / "src"),
               NUMBA_CACHE_DIR=str(tree / ".numba-cache"))
    out = subprocess.run([sys.executable, "-c", PROBE, mode], env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("revs", nargs="+", help="revisions; the first is the baseline")
    ap.add_argument("--rounds", type=int, default=3, help="alternations (default 3)")
    args = ap.parse_args()
    if len(args.revs) < 2 or not 1 <= args.rounds <= 20:
        ap.error("give two or more revisions and 1 ≤ --rounds ≤ 20")
    with tempfile.TemporaryDirectory(prefix="cs-revs-") as tmp:
        trees = [export(r, Path(tmp) / f"r{i}") for i, r in enumerate(args.revs)]
        for tree, sha in trees:
            print(f"compiling {sha} (once, not timed) ...", flush=True)
            probe(tree, "warm")
        got: dict[str, list[dict]] = {sha: [] for _, sha in trees}
        for k in range(args.rounds):
            for tree, sha in trees:
                got[sha].append(probe(tree, "time"))
                r = got[sha][-1]
                print(f"round {k + 1}: {sha}: single {r['single']:,.0f}, batch "
                      f"{r['batch']:.3g}, simulate {r['simulate']:.3g} (load {r['load']:.1f})",
                      flush=True)
    base = trees[0][1]
    med = {sha: {key: statistics.median(r[key] for r in rows) for key, _, _ in FIGURES}
           for sha, rows in got.items()}
    head = ["figure (median of rounds)", *[f"{sha}" for sha in got],
            *[f"{sha} / {base}" for sha in list(got)[1:]]]
    table = [head]
    for key, label, fmt in FIGURES:
        table.append([label, *[fmt.format(med[sha][key]) for sha in got],
                      *[f"×{med[sha][key] / med[base][key]:.2f}" for sha in list(got)[1:]]])
    widths = [max(len(r[i]) for r in table) for i in range(len(head))]
    lines = [" | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in table]
    lines.insert(1, "-+-".join("-" * w for w in widths))
    print("\n" + "\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
