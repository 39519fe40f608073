"""A 100,000-run sweep killed halfway resumes with no duplicates and no lost runs (issue 12).

    python benchmarks/resume_100k.py                 # ~2-4 min on 2 cores
    python benchmarks/resume_100k.py --runs 10000    # quicker

Writes a sweep file (S1 shortened to 2 s of simulated time, a 1-field grid × 100 seeds,
chunks of 250), starts ``clustersync sweep FILE --out DIR --no-progress`` as a subprocess,
SIGKILLs it once half the chunk files are on disk, then reruns the same command to the end
and checks ``results.parquet`` and the chunk files: every run id 0 .. N−1 exactly once,
no duplicate (point, seed) key, every chunk file holding exactly its own runs, no
temporary file left, and two chunks (one written before the kill, one after) equal to the
same chunks recomputed in this process. Prints the counts and timings; exits 1 on a
failed check. Not a unit test: it takes minutes.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from clustersync.sweep import load_sweep, run_chunk

SEEDS = 100


def sweep_file(folder: Path, runs: int, chunk: int) -> Path:
    path = folder / "resume.toml"
    path.write_text(f"""name = "resume"
base = "s1"
seeds = {SEEDS}
chunk_size = {chunk}

[overrides]
duration = 2.0

[grid]
"controller.mu_bar" = {{ start = -0.4, stop = 0.4, num = {runs // SEEDS} }}
""")
    return path


def command(path: Path, out: Path, workers: int) -> list[str]:
    exe = Path(sys.executable).with_name("clustersync")
    return [str(exe), "sweep", str(path), "--out", str(out), "--no-progress",
            "--workers", str(workers)]


def chunk_files(out: Path) -> list[Path]:
    return sorted((out / "chunks").glob("chunk-*.parquet"))


def first_run(cmd: list[str], out: Path, n_chunks: int) -> tuple[float, int, float]:
    """Start the sweep and SIGKILL it when half its chunks are on disk: (seconds to the
    kill, chunk files at the kill, seconds from start to the first chunk)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    first = None
    try:
        while True:
            n = len(chunk_files(out)) if (out / "chunks").exists() else 0
            if n and first is None:
                first = time.perf_counter() - t0
            if n >= n_chunks // 2:
                break
            if proc.poll() is not None:
                raise SystemExit(f"the sweep ended before the kill (rc {proc.returncode}): "
                                 f"{proc.stderr.read().decode()[-2000:]}")
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)  # the `clustersync sweep` process itself
        killed_at = time.perf_counter() - t0
        proc.wait()
    finally:
        # its worker processes (same session, started by us) must not outlive it
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return killed_at, len(chunk_files(out)), first or float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100_000)
    ap.add_argument("--chunk", type=int, default=250)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--keep", type=Path, help="output folder to keep (default: a temp dir)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        path = sweep_file(folder, args.runs, args.chunk)
        t = time.perf_counter()
        spec = load_sweep(path)
        t_parse = time.perf_counter() - t
        out = folder / "out"
        cmd = command(path, out, args.workers)
        print(f"sweep: {spec.n_runs:,} runs × {spec.base.duration:g} s in {spec.n_chunks} "
              f"chunks of {spec.chunk_size}, {args.workers} worker(s); validation "
              f"{t_parse:.1f} s in this process", flush=True)
        killed_at, at_kill, first = first_run(cmd, out, spec.n_chunks)
        leftovers = sorted(p.name for p in (out / "chunks").glob("*.tmp"))
        print(f"first run: first chunk after {first:.1f} s, SIGKILL at {killed_at:.1f} s with "
              f"{at_kill}/{spec.n_chunks} chunk files on disk "
              f"({len(leftovers)} partial .tmp file(s): {leftovers[:3]})", flush=True)
        before = {p.name for p in chunk_files(out)}
        t = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True)
        t_resume = time.perf_counter() - t
        if done.returncode != 0:
            print(done.stderr[-3000:])
            return 1
        print(f"resume: {t_resume:.1f} s to finish the remaining "
              f"{spec.n_chunks - at_kill} chunks and write results.parquet", flush=True)
        table = pd.read_parquet(out / "results.parquet")
        runs = table["run"].to_numpy()
        checks = {
            "rows": (len(table), spec.n_runs),
            "distinct run ids": (int(pd.Series(runs).nunique()), spec.n_runs),
            "run ids == 0 .. N-1": (bool((pd.Series(runs).sort_values().to_numpy()
                                          == range(spec.n_runs)).all()), True),
            "duplicate (point, seed) keys": (int(table.duplicated(["point", "seed"]).sum()), 0),
            "chunk files": (len(chunk_files(out)), spec.n_chunks),
            ".tmp files left": (len(list((out / "chunks").glob("*.tmp"))), 0),
        }
        bad_files = []
        for p in chunk_files(out):
            c = int(p.stem.split("-")[1])
            got = pd.read_parquet(p, columns=["run"])["run"].tolist()
            want = list(range(c * spec.chunk_size, min(spec.n_runs, (c + 1) * spec.chunk_size)))
            if got != want:
                bad_files.append(p.name)
        checks["chunk files holding other runs"] = (len(bad_files), 0)
        pre = min(int(n.split("-")[1].split(".")[0]) for n in before)
        post = max(c for c in range(spec.n_chunks) if f"chunk-{c:06d}.parquet" not in before)
        for c, when in ((pre, "before the kill"), (post, "after the resume")):
            fresh = pd.DataFrame(run_chunk(spec, c))
            disk = pd.read_parquet(out / "chunks" / f"chunk-{c:06d}.parquet")
            same = disk.reset_index(drop=True).equals(fresh[disk.columns].astype(disk.dtypes))
            checks[f"chunk {c} ({when}) == recomputed"] = (same, True)
        ok = True
        for name, (got, want) in checks.items():
            flag = "ok" if got == want else "FAIL"
            ok &= got == want
            print(f"  {name}: {got} (expected {want}) {flag}")
        total = killed_at + t_resume
        print(f"total wall (killed run + resume): {total:.1f} s = "
              f"{spec.n_runs / total:,.0f} runs/s")
        print("RESULT:", "resumed with no duplicates and no lost runs" if ok else "FAILED")
        return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
