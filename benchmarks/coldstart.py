"""Cold start: the first `clustersync run` of a fresh clone, with an empty numba cache.

    python benchmarks/coldstart.py                  # HEAD, the README's recipe (fresh venv)
    python benchmarks/coldstart.py --rev 6fe4f9f    # another commit, side by side with HEAD
    python benchmarks/coldstart.py --reuse-venv     # this interpreter, PYTHONPATH = the clone
    python benchmarks/coldstart.py --kernels        # also each kernel's compile time

For each revision: ``git clone`` of this repository into a temporary directory, a fresh venv
with ``pip install -q -e .`` (timed apart; ``--reuse-venv`` skips it and runs this
interpreter on the clone's sources), then ``clustersync run --out DIR`` twice: cold (the
clone's ``__pycache__`` is empty, and ``NUMBA_CACHE_DIR`` points to an empty directory so no
user cache helps) and warm. Wall clock and CPU time (user + system) of each. Revisions are
measured one after the other in the same invocation; the machine is shared, so the load
average is printed beside each row.

``--kernels`` runs the cold run in-process under a numba compile listener instead and lists
the kernels by compile time, each kernel's own time without the kernels it compiled inside.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

KERNEL_PROBE = textwrap.dedent("""
    import sys, time
    from collections import defaultdict
    from numba.core import event as ev
    t00 = time.perf_counter()
    nodes, stack = [], []
    class Listener(ev.Listener):
        def on_start(self, e):
            stack.append([e.data.get("dispatcher"), time.perf_counter(), 0.0])
        def on_end(self, e):
            d, t0, inner = stack.pop()
            dt = time.perf_counter() - t0
            if stack:
                stack[-1][2] += dt
            f = getattr(d, "py_func", None)
            nodes.append((f"{getattr(f, '__module__', '?')}.{getattr(f, '__qualname__', d)}",
                          dt - inner))
    ev.register("numba:compile", Listener())
    from clustersync.cli import main
    main(["run", "--out", sys.argv[1]])
    wall = time.perf_counter() - t00
    own = defaultdict(lambda: [0, 0.0])
    for name, s in nodes:
        key = name if name.startswith("clustersync") else "numba's own overloads"
        own[key][0] += 1
        own[key][1] += s
    total = sum(s for _, s in own.values())
    print(f"{len(nodes)} compiles, {total:.1f} s of {wall:.1f} s", file=sys.stderr)
    for name, (count, s) in sorted(own.items(), key=lambda kv: -kv[1][1])[:int(sys.argv[2])]:
        print(f"  {s:6.2f} s  {count:3d} x  {name}", file=sys.stderr)
""")


def sh(*cmd: str, cwd: Path | None = None, env: dict | None = None) -> None:
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-2000:]}")


def timed(cmd: list[str], env: dict) -> tuple[float, float, str]:
    """Wall and CPU seconds (user + system, children included) of one command."""
    before = os.times()
    t = time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    after = os.times()
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-2000:]}")
    cpu = (after.children_user - before.children_user
           + after.children_system - before.children_system)
    return wall, cpu, done.stderr


def measure(rev: str, reuse_venv: bool, kernels: int) -> str:
    with tempfile.TemporaryDirectory(prefix="clustersync-cold-") as tmp:
        tmp = Path(tmp)
        clone, cache, out = tmp / "clone", tmp / "numba-cache", tmp / "out"
        sh("git", "clone", "-q", str(ROOT), str(clone))
        sh("git", "checkout", "-q", rev, cwd=clone)
        env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
        env.pop("PYTHONPATH", None)
        install = ""
        if reuse_venv:
            python = sys.executable
            env["PYTHONPATH"] = str(clone / "src")
        else:
            t = time.perf_counter()
            sh("python3", "-m", "venv", ".venv", cwd=clone)
            sh(str(clone / ".venv/bin/pip"), "install", "-q", "-e", ".", cwd=clone)
            install = f", install {time.perf_counter() - t:.0f} s"
            python = str(clone / ".venv/bin/python")
        cli = [python, "-m", "clustersync.cli", "run", "--out"]
        load = os.getloadavg()[0]
        if kernels:
            _, _, report = timed([python, "-c", KERNEL_PROBE, str(out / "k"), str(kernels)],
                                 env)
            print(f"{rev}: kernels of the cold run\n{report}", file=sys.stderr)
            cold_wall = cold_cpu = float("nan")
        else:
            cold_wall, cold_cpu, _ = timed([*cli, str(out / "cold")], env)
        warm_wall, warm_cpu, _ = timed([*cli, str(out / "warm")], env)
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=clone,
                             capture_output=True, text=True).stdout.strip()
        return (f"| {sha} | {cold_wall:.1f} | {cold_cpu:.1f} | {warm_wall:.1f} | "
                f"{warm_cpu:.1f} | {load:.1f}{install} |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", action="append", default=[],
                    help="a revision to measure before HEAD (repeatable)")
    ap.add_argument("--reuse-venv", action="store_true",
                    help="run this interpreter on the clone instead of a fresh venv")
    ap.add_argument("--kernels", type=int, nargs="?", const=25, default=0,
                    help="list the N slowest kernels of the cold run (default 25)")
    args = ap.parse_args()
    print("| commit | cold wall (s) | cold CPU (s) | warm wall (s) | warm CPU (s) | load |")
    print("|---|---|---|---|---|---|")
    for rev in [*args.rev, "HEAD"]:
        print(measure(rev, args.reuse_venv, args.kernels), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
