"""MuJoCo plant benchmark: real-time factor of the physics closed loop (target >= 20x).

    python benchmarks/physics.py            # writes the "## MuJoCo physics" section of
                                            # docs/performance.md
    python benchmarks/physics.py --quick    # shorter runs, prints only

The real-time factor is simulated time / wall time of :func:`clustersync.physics.
simulate_physics` on the S1 scenario (metrics only, no recording), the median of several
repetitions after a warm-up run (numba compile, model load). Beside it: the same world
stepped by ``mujoco.mj_step`` alone with constant wheel targets, which bounds what the
closed loop (sensing, controller, ramp, substep history: Python around each physics step)
could reach. Only this file's section of docs/performance.md is rewritten; it sits after
the ``<!-- notes -->`` marker that ``benchmarks/bench.py`` preserves.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

import clustersync as cs
from clustersync.physics import PhysicsWorld, simulate_physics

ROOT = Path(__file__).resolve().parents[1]
SECTION = "## MuJoCo physics"
MARKER = "<!-- notes -->"
TARGET = 20.0


def median_wall(fn, reps: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def closed_loop_rtf(model: str, timestep: float, duration: float, reps: int,
                    count: int = 3) -> float:
    s = cs.with_overrides(cs.load_scenario("s1"), {
        "plant": "mujoco", "duration": duration, "robots.model": model,
        "robots.count": count, "physics.timestep": timestep,
        "physics.contact_timeconst": max(0.005, 2 * timestep)})
    return duration / median_wall(lambda: simulate_physics(s, record=False, progress=False),
                                  reps)


def raw_rtf(model: str, timestep: float, duration: float, reps: int) -> float:
    s = cs.with_overrides(cs.load_scenario("s1"), {"robots.model": model,
                                                   "physics.timestep": timestep})
    steps = round(duration / timestep)

    def run():
        w = PhysicsWorld(s.robot(), s.initial_poses(), s.physics)
        w.set_targets(np.full((3, 2), 3.0))
        w.step(steps)

    return duration / median_wall(run, reps)


def write_section(path: Path, text: str) -> None:
    """Replace (or add) this benchmark's section after the notes marker."""
    old = path.read_text(encoding="utf-8") if path.exists() else "# Performance\n\n"
    if MARKER not in old:
        old = old.rstrip("\n") + "\n\n" + MARKER + "\n"
    head, tail = old.split(MARKER, 1)
    lines = tail.splitlines()
    if SECTION in lines:
        i = lines.index(SECTION)
        j = next((k for k in range(i + 1, len(lines)) if lines[k].startswith("## ")),
                 len(lines))
        lines = lines[:i] + text.rstrip("\n").splitlines() + [""] + lines[j:]
    else:
        lines = [*lines, "", *text.rstrip("\n").splitlines()]
    path.parent.mkdir(parents=True, exist_ok=True)
    body = "\n".join(lines).strip("\n")
    path.write_text(f"{head}{MARKER}\n\n{body}\n", encoding="utf-8")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short runs; do not write the docs")
    ap.add_argument("--reps", type=int, default=3, help="repetitions per figure")
    args = ap.parse_args()
    dur = 10.0 if args.quick else 60.0
    reps = 1 if args.quick else args.reps
    rows = []
    for model, h in (("burger", 0.001), ("waffle_pi", 0.001), ("burger", 0.0005)):
        loop = closed_loop_rtf(model, h, dur, reps)
        raw = raw_rtf(model, h, dur, reps)
        rows.append((model, h, loop, raw))
        print(f"{model:10s} h = {h * 1e3:g} ms: closed loop {loop:6.1f}x real time, "
              f"mj_step alone {raw:6.1f}x")
    import mujoco

    table = ["| robots | physics step | closed loop (× real time) | mj_step alone "
             "(× real time) | meets ≥ 20× |", "|---|---|---|---|---|"]
    for model, h, loop, raw in rows:
        table.append(f"| 3 × {model} | {h * 1e3:g} ms | {loop:.1f} | {raw:.1f} | "
                     f"{'yes' if loop >= TARGET else 'no'} |")
    text = "\n".join([
        SECTION, "",
        f"`python benchmarks/physics.py`: S1 at 50 Hz control on the MuJoCo plant "
        f"(`plant = \"mujoco\"`), {dur:g} s simulated per run, median of {reps} runs after a "
        "warm-up, metrics only. 'closed loop' is the whole loop (motion-capture model, "
        "controller, metrics, wheel-command ramp, the substep history, one `mj_step` per "
        "physics step); 'mj_step alone' steps the same world with constant wheel targets.",
        "",
        *table, "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, Python "
        f"{platform.python_version()}, MuJoCo {mujoco.__version__}, one core per run "
        "(runs of a batch are simulated one after another). Machines here are noisy; "
        "rerun before comparing.",
    ])
    print()
    print(text)
    if not args.quick:
        perf = ROOT / "docs" / "performance.md"
        write_section(perf, text)
        print(f"\nwrote {perf}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
