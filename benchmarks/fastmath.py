"""The vectorisable transcendentals of ``clustersync._fastmath``: accuracy, speed, vectorisation.

    python benchmarks/fastmath.py --accuracy 1e8      # max ulp error per domain band, 10⁸ each
    python benchmarks/fastmath.py --speed             # ns per element, libm vs ours, asm evidence
    python benchmarks/fastmath.py --fresh-vs-cached 3 [--burn 1]  # fresh compile vs from cache

Accuracy: against libm in 80-bit ``long double`` (``sinl``, ``cosl``, ``atan2l``; 11 bits more
than float64 and their own exact range reduction), in chunks of 10⁶, per band of arguments.

Speed: loops over a contiguous array of ``--runs`` (10⁴) runs, compiled by numba with the
package policy (``error_model="numpy"``, no fastmath), libm (``math.sin`` …) and ours side by
side in the same process: each function alone, ``math.sqrt`` (to show it vectorises as it is),
and a unicycle step with a heading error (one sincos, two atan2, one more sincos per run).
Times are the minimum over ``--repeat`` blocks of per-thread CPU time (``time.thread_time``;
other processes on a shared machine disturb it less than the wall clock). The vectorisation
evidence is read from the machine code (``inspect_asm``): packed double instructions on ymm
(4 lanes) or zmm (8 lanes) registers, and any call left to libm. The LLVM IR alone is no
evidence: LLVM "vectorises" a libm loop too, into ``@llvm.sin.v4f64``, which the backend
then expands into four scalar calls to ``sin`` per vector (no packed arithmetic in the asm).
The row "math.sin past 1.65e6" is the fallback a huge-argument branch would need: LLVM
if-converts it and calls libm on every lane, so it costs more than libm alone.

Fresh vs cached: each round clears a numba cache directory, runs a child process that
compiles the step kernel (``cache=True``) and times it in-process, then two children that
load it from the cache and time it the same way: a serial kernel (CPU and wall time) and a
``parallel=True`` one (prange over chunks; wall and the CPU time of all threads). Each child
also reports its load average and the alignment of its arrays; the parent prints the hashes
of numba's cache objects (the cached children load the bytes the fresh child wrote).
``--burn K`` starts K busy-loop processes during the rounds: the contention of a shared
machine, which is what moves these figures (the serial CPU time stays, the wall times and
above all the parallel kernel's, whose barrier waits for a descheduled thread, do not).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
from numba import njit

from clustersync import _fastmath as F

LD = np.longdouble
CHUNK = 10**6


# ---------------------------------------------------------------------------------------
# accuracy


def _bands(rng: np.random.Generator, n: int):
    """(name, function, arguments, reference) per band, ``n`` arguments each."""
    def sym(a):
        return a * rng.choice([-1.0, 1.0], a.size)

    def logu(lo, hi):
        return sym(10.0 ** rng.uniform(np.log10(lo), np.log10(hi), n))

    trig = {
        "|x| ≤ π/4": rng.uniform(-math.pi / 4, math.pi / 4, n),
        "π/4 – 2π": sym(rng.uniform(math.pi / 4, 2 * math.pi, n)),
        "2π – 1e3": sym(rng.uniform(2 * math.pi, 1e3, n)),
        "1e3 – 1.65e6": sym(rng.uniform(1e3, F.TRIG_EXACT_LIMIT, n)),
        "1e-300 – 1e-3 (log)": logu(1e-300, 1e-3),
        "1e-3 – 1.65e6 (log)": logu(1e-3, F.TRIG_EXACT_LIMIT),
    }
    for band, x in trig.items():
        xl = x.astype(LD)
        yield "sin", band, (x,), np.sin(xl)
        yield "cos", band, (x,), np.cos(xl)
    pairs = {
        "normal pairs": (rng.standard_normal(n), rng.standard_normal(n)),
        "|t| < 7/16 (direct)": (sym(rng.uniform(0, 0.4375, n)), sym(np.ones(n))),
        "magnitudes 1e±300 (log)": (logu(1e-300, 1e300), logu(1e-300, 1e300)),
        "subnormal – normal": (logu(5e-324, 1e-300), logu(5e-324, 1e-300)),
    }
    for band, (y, x) in pairs.items():
        yield "atan2", band, (y, x), np.arctan2(y.astype(LD), x.astype(LD))


def _apply(name: str, args: tuple[np.ndarray, ...]) -> np.ndarray:
    out = np.empty_like(args[0])
    {"sin": F.sin_array, "cos": F.cos_array, "atan2": F.atan2_array}[name](*args, out)
    return out


def accuracy(total: int, seed: int) -> None:
    chunks = max(1, total // CHUNK)
    worst: dict[tuple[str, str], list[float]] = {}
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    for _ in range(chunks):
        for name, band, args, ref in _bands(rng, CHUNK):
            err = F.ulp_error(_apply(name, args), ref)
            libm = F.ulp_error(getattr(np, "arctan2" if name == "atan2" else name)(*args), ref)
            w = worst.setdefault((name, band), [0.0, 0.0, 0.0])
            w[0] = max(w[0], float(err.max()))
            w[1] += float(err.mean()) / chunks
            w[2] = max(w[2], float(libm.max()))
    print(f"accuracy: {chunks * CHUNK:.3g} arguments per band and function, "
          f"reference long double libm ({time.perf_counter() - t0:.0f} s)\n")
    print("| function | band | max ulp | mean ulp | numpy float64, max ulp |")
    print("|---|---|---|---|---|")
    for (name, band), (mx, mean, libm) in worst.items():
        print(f"| {name} | {band} | {mx:.3f} | {mean:.3f} | {libm:.3f} |")
    for name in ("sin", "cos", "atan2"):
        print(f"max over all bands, {name}: "
              f"{max(v[0] for (n, _), v in worst.items() if n == name):.3f} ulp")


# ---------------------------------------------------------------------------------------
# speed


@njit(inline="always")
def _libm_sincos(x):
    return math.sin(x), math.cos(x)


def _step_source(sincos: str, atan2: str) -> str:
    """The unicycle step + heading error loop over runs, as source (children compile it too)."""
    return textwrap.dedent(f"""
        def step(x, y, th, v, w, xd, yd, err, dt):
            for i in range(x.size):
                s, c = {sincos}(th[i])
                x[i] += v[i] * c * dt
                y[i] += v[i] * s * dt
                th[i] += w[i] * dt
                e = {atan2}(yd[i] - y[i], xd[i] - x[i]) - th[i]
                se, ce = {sincos}(e)
                err[i] = {atan2}(se, ce)  # the heading error wrapped to (−π, π]
    """)


def _compile(src: str, names: dict, **options):
    ns = dict(names)
    exec(src, ns)
    return njit(error_model="numpy", **options)(ns["step"])


def _loops():
    """name → (libm kernel, our kernel, number of array arguments)."""
    def unary(f):
        @njit(error_model="numpy")
        def loop(x, out):
            for i in range(x.size):
                out[i] = f(x[i])
        return loop

    def binary(f):
        @njit(error_model="numpy")
        def loop(y, x, out):
            for i in range(x.size):
                out[i] = f(y[i], x[i])
        return loop

    def pair(f):
        @njit(error_model="numpy")
        def loop(x, s, c):
            for i in range(x.size):
                s[i], c[i] = f(x[i])
        return loop

    @njit(inline="always")
    def sin_fallback(x):  # the alternative to NaN past the exact domain: libm for huge |x|
        return math.sin(x) if abs(x) > F.TRIG_EXACT_LIMIT else F.fsin(x)

    names = {"fsincos": F.fsincos, "fatan2": F.fatan2, "lsincos": _libm_sincos,
             "latan2": math.atan2}
    return {
        "sin": (unary(math.sin), unary(F.fsin), 2),
        "sin, math.sin past 1.65e6 (no argument is)": (unary(math.sin), unary(sin_fallback), 2),
        "cos": (unary(math.cos), unary(F.fcos), 2),
        "sincos": (pair(_libm_sincos), pair(F.fsincos), 3),
        "atan2": (binary(math.atan2), binary(F.fatan2), 3),
        "sqrt (math.sqrt both)": (unary(math.sqrt), unary(math.sqrt), 2),
        "unicycle step + heading error": (
            _compile(_step_source("lsincos", "latan2"), names),
            _compile(_step_source("fsincos", "fatan2"), names), 8),
    }


def _arrays(n: int, k: int, rng: np.random.Generator) -> list[np.ndarray]:
    return [rng.uniform(0.1, 3.0, n) for _ in range(k)]


def _call(fn, arrays):
    return fn(*arrays, 0.02) if len(arrays) == 8 else fn(*arrays)


def time_kernel(fn, arrays, repeat: int, inner: int) -> tuple[float, float]:
    """(min CPU ns per element, min wall ns per element) over ``repeat`` blocks."""
    n = arrays[0].size
    _call(fn, arrays)
    cpu, wall = [], []
    for _ in range(repeat):
        c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
        for _ in range(inner):
            _call(fn, arrays)
        cpu.append((time.thread_time_ns() - c0) / inner / n)
        wall.append((time.perf_counter_ns() - w0) / inner / n)
    return min(cpu), min(wall)


def vector_evidence(fn) -> str:
    """What the machine code says: packed instructions per register width, libm calls."""
    asm = fn.inspect_asm(fn.signatures[0])
    zmm = len(re.findall(r"^\s*v\w+pd\s.*%zmm", asm, re.M))
    ymm = len(re.findall(r"^\s*v\w+pd\s.*%ymm", asm, re.M))
    calls = sorted(set(re.findall(r"movabsq\s+\$(sin|cos|sincos|atan2|sqrt)\b", asm)))
    ir = fn.inspect_llvm(fn.signatures[0])
    width = sorted(set(re.findall(r"<(\d+) x double>", ir)), key=int)
    return (f"{ymm} ymm / {zmm} zmm packed-double ops; IR <{'|'.join(width) or '–'} x double>; "
            f"libm calls: {', '.join(calls) or 'none'}")


def cpu_flags() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "lscpu not available"
    model = re.search(r"Model name:\s*(.+)", out)
    flags = re.search(r"Flags:\s*(.+)", out)
    simd = [f for f in (flags.group(1).split() if flags else [])
            if re.match(r"(sse4_2|avx|avx2|fma|avx512f|avx512dq|avx512vl)$", f)]
    return f"{model.group(1) if model else '?'}; SIMD flags: {' '.join(simd)}"


def speed(n: int, repeat: int, inner: int) -> None:
    import llvmlite.binding as ll

    print(f"machine: {cpu_flags()}; LLVM target cpu: {ll.get_host_cpu_name()}")
    print(f"runs per loop: {n}, min over {repeat} blocks of {inner} calls, thread CPU time\n")
    print("| loop | libm ns/elem | ours ns/elem | speed-up | ours: vectorised? | "
          "libm: vectorised? |")
    print("|---|---|---|---|---|---|")
    rng = np.random.default_rng(0)
    for name, (libm, ours, k) in _loops().items():
        args = _arrays(n, k, rng)
        t_l, _ = time_kernel(libm, [a.copy() for a in args], repeat, inner)
        t_o, _ = time_kernel(ours, [a.copy() for a in args], repeat, inner)
        print(f"| {name} | {t_l:.2f} | {t_o:.2f} | {t_l / t_o:.1f}× | {vector_evidence(ours)} | "
              f"{vector_evidence(libm)} |")


# ---------------------------------------------------------------------------------------
# fresh vs cached

_CHILD = '''
import json, math, os, sys, time
import numpy as np
from numba import njit, prange
from clustersync._fastmath import fsincos, fatan2
{step}
step = njit(cache=True, error_model="numpy")(step)

@njit(cache=True, error_model="numpy", parallel=True)
def step_par(x, y, th, v, w, xd, yd, err, dt, chunk):
    for c in prange((x.size + chunk - 1) // chunk):
        lo = c * chunk
        hi = min(lo + chunk, x.size)
        step(x[lo:hi], y[lo:hi], th[lo:hi], v[lo:hi], w[lo:hi], xd[lo:hi], yd[lo:hi],
             err[lo:hi], dt)
'''


def _child(mode: str, n: int, repeat: int, inner: int) -> None:
    """Runs in the child process: compile or load, then time; prints one JSON line."""
    sys.path.insert(0, os.environ["FASTMATH_CHILD_DIR"])
    t0 = time.perf_counter()
    import fm_child

    rng = np.random.default_rng(0)
    arrays = _arrays(n, 8, rng)
    fm_child.step(*arrays, 0.02)
    fm_child.step_par(*arrays, 0.02, 2048)
    first = time.perf_counter() - t0
    cpu, wall = time_kernel(fm_child.step, arrays, repeat, inner)
    par = min(_time_par(fm_child.step_par, arrays, inner) for _ in range(repeat))
    import numba

    print(json.dumps({
        "mode": mode, "compile_or_load_s": first, "cpu_ns": cpu, "wall_ns": wall,
        "par_wall_ns": par[0], "par_cpu_ns": par[1], "loadavg": os.getloadavg()[0],
        "threads": numba.get_num_threads(), "layer": numba.threading_layer(),
        "align64": [int(a.ctypes.data % 64) for a in arrays],
        "cached": bool(fm_child.step.stats.cache_hits),
    }))


def _time_par(fn, arrays, inner):
    """(wall, CPU of all threads) ns per run of the parallel kernel."""
    w0, c0 = time.perf_counter_ns(), time.process_time_ns()
    for _ in range(inner):
        fn(*arrays, 0.02, 2048)
    n = inner * arrays[0].size
    return (time.perf_counter_ns() - w0) / n, (time.process_time_ns() - c0) / n


def _object_hashes(cache: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()[:12]
            for p in sorted(cache.rglob("*.nbc"))}


def fresh_vs_cached(rounds: int, n: int, repeat: int, inner: int, burn: int = 0) -> None:
    work = Path(tempfile.mkdtemp(prefix="fastmath-fvc-"))
    (work / "fm_child.py").write_text(_CHILD.format(step=_step_source("fsincos", "fatan2")))
    env = {**os.environ, "FASTMATH_CHILD_DIR": str(work), "NUMBA_CACHE_DIR": str(work / "nb")}
    cmd = [sys.executable, __file__, "--child", "x", "--runs", str(n),
           "--repeat", str(repeat), "--inner", str(inner)]
    print(f"fresh vs cached: {rounds} rounds, {n} runs, serial kernel min over {repeat} blocks "
          f"(CPU and wall), parallel kernel (prange over chunks of 2048) wall\n")
    print("| round | mode | compile/load s | serial CPU ns/run | serial wall ns/run | "
          "parallel wall ns/run | parallel CPU ns/run (all threads) | loadavg | "
          "array offsets mod 64 B | cache objects |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    # ``burn`` busy processes compete for the cores, as other work on a shared machine does
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(burn)]
    if burn:
        print(f"(with {burn} busy-loop process{'es' if burn > 1 else ''} competing for the "
              f"{os.cpu_count()} cores)\n")
    try:
        for r in range(rounds):
            shutil.rmtree(work / "nb", ignore_errors=True)
            shutil.rmtree(work / "__pycache__", ignore_errors=True)
            for mode in ("fresh", "cached", "cached"):
                cmd[3] = mode
                out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
                d = json.loads(out.stdout.strip().splitlines()[-1])
                hashes = ",".join(sorted(set(_object_hashes(work / "nb").values())))
                print(f"| {r} | {mode}{'' if d['cached'] == (mode == 'cached') else ' (!)'} | "
                      f"{d['compile_or_load_s']:.1f} | {d['cpu_ns']:.2f} | {d['wall_ns']:.2f} | "
                      f"{d['par_wall_ns']:.2f} | {d['par_cpu_ns']:.2f} "
                      f"({d['threads']} threads, {d['layer']}) | {d['loadavg']:.2f} | "
                      f"{sorted(set(d['align64']))} | {hashes} |", flush=True)
    finally:
        for b in burners:
            b.kill()
            b.wait()
        shutil.rmtree(work, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--accuracy", type=float, metavar="N", help="arguments per band (1e8)")
    ap.add_argument("--speed", action="store_true")
    ap.add_argument("--fresh-vs-cached", type=int, metavar="ROUNDS")
    ap.add_argument("--burn", type=int, default=0, metavar="K",
                    help="with --fresh-vs-cached: K busy processes compete for the cores")
    ap.add_argument("--runs", type=int, default=10_000)
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--inner", type=int, default=50)
    ap.add_argument("--seed", type=int, default=20260)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        return _child(a.child, a.runs, a.repeat, a.inner)
    if not (a.accuracy or a.speed or a.fresh_vs_cached):
        a.speed, a.accuracy = True, 1e6
    if a.speed:
        speed(a.runs, a.repeat, a.inner)
        print()
    if a.accuracy:
        accuracy(int(a.accuracy), a.seed)
        print()
    if a.fresh_vs_cached:
        fresh_vs_cached(a.fresh_vs_cached, a.runs, a.repeat, a.inner, a.burn)


if __name__ == "__main__":
    main()
