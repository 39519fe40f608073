"""Scenario fuzzing at scale: 100,000 generated scenario files, counts per class (issue 9).

    python benchmarks/fuzz.py                 # 100,000 cases, about 15 min on 2 cores
    python benchmarks/fuzz.py --cases 5000    # a quick look

Cases come from ``tests/scenario_fuzz.py`` (the schema walked field by field; a field is
left out, drawn in range, or drawn wrong), spread over three error rates so that both
clean files and broken ones are well represented. Each case is a clean refusal, a run with
finite results, honest flags and commands within limits, a valid file too long to simulate
here, or a VIOLATION of that contract. The table below is what the closing note quotes;
any VIOLATION row makes the exit code 1.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import scenario_fuzz as F

RATES = (0.0, 0.02, 0.2)


def _chunk(args: tuple[int, int, float]) -> Counter:
    seed, cases, p_bad = args
    return F.fuzz(cases, seed=seed, p_bad=p_bad)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", type=int, default=100_000)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    chunk = 500
    jobs = [(args.seed * 1_000_003 + i, min(chunk, args.cases - i * chunk),
             RATES[i % len(RATES)]) for i in range((args.cases + chunk - 1) // chunk)]
    t0 = time.perf_counter()
    total: Counter = Counter()
    with mp.get_context("spawn").Pool(args.workers) as pool:
        for done, c in enumerate(pool.imap_unordered(_chunk, jobs), 1):
            total += c
            print(f"\r{done * chunk:,}/{args.cases:,} cases", end="", file=sys.stderr)
    print(file=sys.stderr)
    wall = time.perf_counter() - t0
    n = sum(total.values())
    print("| class | cases | share |\n|---|---|---|")
    for k, v in sorted(total.items(), key=lambda kv: (-kv[1], kv[0])):
        print(f"| {k} | {v:,} | {100 * v / n:.2f} % |")
    print(f"\n{n:,} cases in {wall:.0f} s ({args.workers} workers), error rates {RATES}")
    return 1 if any(k.startswith("VIOLATION") for k in total) else 0


if __name__ == "__main__":
    sys.exit(main())
