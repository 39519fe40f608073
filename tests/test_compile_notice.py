"""The first-run compile notice (issue 9): said once, when numba's cache is cold, never warm.

The cheap tests compile a one-line kernel into a temporary ``NUMBA_CACHE_DIR``; the real
cold compile of the engine (~50 s) runs in subprocesses and is marked slow.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys

import numba
import numpy as np
import pytest

from clustersync import _jit


def _twice(x):
    return 2.0 * x


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    """numba reads its cache directory when a dispatcher is made: a fresh one per test."""
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
    return tmp_path


def test_cold_kernel_is_announced_once_and_warm_one_is_silent(cache_dir):
    cold = _jit.kernel(_twice)
    assert not _jit.is_cached(cold)  # empty cache directory
    out = io.StringIO()
    with _jit.compile_notice(1, progress=False, stream=out) as compiled:
        assert cold(2.0) == 4.0
    assert compiled == ["test_compile_notice._twice"]
    assert out.getvalue() == _jit.NOTICE.format(estimate=_jit.COMPILE_ESTIMATE) + "…\n"
    assert list(cache_dir.rglob("*_twice-*.nbi"))
    # a new process would make a new dispatcher: it finds the entry and loads it silently
    warm = _jit.kernel(_twice)
    assert _jit.is_cached(warm)
    out = io.StringIO()
    with _jit.compile_notice(1, progress=True, stream=out) as compiled:
        assert warm(3.0) == 6.0
    assert compiled == []
    assert out.getvalue() == ""


def _thrice(x):
    return 3.0 * x


def test_cache_from_waits_for_the_entry_another_process_writes(cache_dir):
    """A forked process compiles the kernel into the cache, 0.5 s late; the parent, inside
    ``cache_from``, waits for it and loads it instead of compiling it itself."""
    import multiprocessing as mp
    import time

    def compile_later():
        time.sleep(0.5)
        _jit.kernel(_thrice)(1.0)

    proc = mp.get_context("fork").Process(target=compile_later)
    proc.start()
    k = _jit.kernel(_thrice)
    with _jit.compile_notice(1, progress=False, stream=io.StringIO()) as compiled, \
            _jit.cache_from([k], proc.is_alive):
        assert k(2.0) == 6.0
    proc.join()
    assert proc.exitcode == 0
    assert compiled == []  # loaded from the other process's entry
    assert "load_overload" not in vars(k._cache)


def test_cache_from_gives_up_when_the_other_process_ends(cache_dir):
    k = _jit.kernel(_thrice)
    with _jit.compile_notice(1, progress=False, stream=io.StringIO()) as compiled, \
            _jit.cache_from([k], lambda: False):
        assert k(2.0) == 6.0
    assert compiled == ["test_compile_notice._thrice"]


def _tail_compiler_in(queue):
    from clustersync import sim
    from clustersync.scenario import default_scenario

    queue.put(sim._tail_compiler(default_scenario(), True))


def test_no_compile_process_from_a_daemonic_process():
    """A Dask or Pool worker is daemonic and may not fork: warm_up compiles alone there
    (multiprocessing would raise on the child's start)."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    proc = ctx.Process(target=_tail_compiler_in, args=(queue,), daemon=True)
    proc.start()
    assert queue.get(timeout=60) is None
    proc.join(timeout=30)
    assert proc.exitcode == 0


def test_stale_cache_entry_counts_as_cold(cache_dir):
    _jit.kernel(_twice)(1.0)  # compile and cache
    index = next(cache_dir.rglob("*_twice-*.nbi"))
    index.write_bytes(b"not an index")  # e.g. written by another numba version
    assert not _jit.is_cached(_jit.kernel(_twice))


def test_progress_bar_counts_kernels(cache_dir):
    out = io.StringIO()
    with _jit.compile_notice(3, progress=True, stream=out) as compiled:
        _jit.kernel(_twice)(1.0)
    text = out.getvalue()
    assert text.startswith(_jit.NOTICE.format(estimate=_jit.COMPILE_ESTIMATE))
    assert compiled == ["test_compile_notice._twice"]
    final = text.replace("\r", "\n").strip().splitlines()[-1]
    assert "1/1 kernels" in final and "done" in final  # total shrinks to what compiled


_LEAF = None  # the kernel _plus_one_of_leaf calls (set per test)


def _plus_one_of_leaf(x):
    return _LEAF(x) + 1.0


@pytest.mark.parametrize(("inline", "alone"), [("always", True), ("numba", False)])
def test_llvm_inlined_kernels_compile_alone_and_numba_inlined_ones_inside_callers(
        cache_dir, monkeypatch, inline, alone):
    leaf = _jit.kernel(inline=inline)(_twice)
    assert leaf.targetoptions.get("forceinline", False) == alone
    monkeypatch.setitem(globals(), "_LEAF", leaf)
    caller = _jit.kernel(_plus_one_of_leaf)
    assert caller.targetoptions["forceinline"] is False  # stated: never inherited
    with _jit.compile_notice(progress=False, stream=io.StringIO()) as compiled:
        assert caller(2.0) == 5.0
    names = ["test_compile_notice._plus_one_of_leaf"]
    assert compiled == (["test_compile_notice._twice", *names] if alone else names)
    # an LLVM-inlined kernel has its own cache entry, which the next process loads
    assert bool(list(cache_dir.rglob("*_twice-*.nbi"))) == alone
    assert _jit.is_cached(_jit.kernel(inline=inline)(_twice))


def test_llvm_inlined_kernel_called_from_python_runs_a_twin_with_an_entry_point(cache_dir):
    leaf = _jit.kernel(inline="always")(_twice)
    assert leaf.targetoptions["no_cpython_wrapper"]  # its callers never need one
    with _jit.compile_notice(progress=False, stream=io.StringIO()) as compiled:
        assert leaf(2.0) == 4.0 and leaf(np.float64(3.5)) == 7.0
    assert compiled == ["test_compile_notice._twice__py"]
    assert not leaf.overloads  # the entry-point-less build itself was never compiled
    # cached apart from the inlined build (numba keys entries by name, not by flags)
    assert list(cache_dir.rglob("*_twice__py-*.nbi"))
    assert not list(cache_dir.rglob("*_twice-*.nbi"))


def test_inline_kernels_and_numba_internals_are_not_counted(cache_dir):
    inline = _jit.kernel(inline="numba")(_twice)
    assert _jit.is_cached(inline)  # never compiled alone
    plain = numba.njit(cache=True)(lambda x: x + 1.0)  # not a package kernel
    out = io.StringIO()
    with _jit.compile_notice(progress=False, stream=out) as compiled:
        plain(1.0)
    assert compiled == [] and out.getvalue() == ""


def test_warm_up_is_silent_when_nothing_is_cold(monkeypatch):
    monkeypatch.setattr(_jit, "cold_kernels", lambda roots=None, parallel=False, exclude=(): [])
    out = io.StringIO()
    from clustersync import sim

    assert sim.warm_up(progress=True, stream=out) == []
    assert out.getvalue() == ""


def test_engine_kernels_are_found_by_the_walk():
    from clustersync.scenario import default_scenario
    from clustersync.sim import simulate

    names = {_jit._name(d) for d in _jit._reachable([simulate, default_scenario])}
    assert {"engine.run_steps", "control_step.step_kernel", "control_step._init_batch"} <= names
    assert "engine.sense_and_control" in names  # reached, never compiled alone (inline="numba")
    assert "engine.advance_parallel" in names  # filtered by cold_kernels(parallel=False)


def test_the_filter_kernels_count_only_for_a_scenario_that_filters():
    # a run without the filter never compiles the QP (numba prunes the stage), so a warm
    # cache must not look cold because of it: warm_up excludes it then
    from clustersync.safety import FILTER_ONLY_KERNELS
    from clustersync.sim import simulate

    every = {_jit._name(d) for d in _jit._reachable([simulate])}
    plain = {_jit._name(d) for d in _jit._reachable([simulate], exclude=FILTER_ONLY_KERNELS)}
    assert {"safety.filter_kernel", "qp.project_kernel"} <= every
    assert not {n for n in plain if n.startswith(("qp.", "safety.filter"))}
    assert "engine.run_steps" in plain


_WARM_UP = ("import sys, json; from clustersync.sim import warm_up; "
            "print(json.dumps(warm_up(progress=True)), file=sys.stdout)")


@pytest.mark.slow
def test_warm_up_compiles_once_per_cache_directory(tmp_path):
    """A fresh NUMBA_CACHE_DIR: the first process says it compiles, the second says nothing."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    first = subprocess.run([sys.executable, "-c", _WARM_UP], env=env, capture_output=True,
                           text=True, timeout=600, check=True)
    assert first.stderr.startswith(_jit.NOTICE.format(estimate=_jit.COMPILE_ESTIMATE))
    assert "kernels" in first.stderr  # the bar
    compiled = json.loads(first.stdout)
    assert len(compiled) >= 5
    # the loop's tail stages were compiled by the forked process, and loaded here (a type
    # that differed between the two would compile them here too, after a wait)
    from clustersync import sim
    from clustersync.safety import FILTER_ONLY_KERNELS

    tail = {_jit._name(d) for d in sim._tail_kernels(FILTER_ONLY_KERNELS)}
    assert {"engine.safety_step", "metrics.update", "disturbances.disturbance_effects"} <= tail
    assert not tail & set(compiled)
    # a triangle run's int32 definition code compiles no frame-definition kernel
    assert not [k for k in compiled if k.startswith("frame.")]
    second = subprocess.run([sys.executable, "-c", _WARM_UP], env=env, capture_output=True,
                            text=True, timeout=600, check=True)
    assert second.stderr == ""
    assert json.loads(second.stdout) == []


def test_gain_map_warms_up_first(monkeypatch, tmp_path):
    from clustersync import gainmap, sim
    from clustersync.scenario import load_scenario

    calls = []
    real_simulate = sim.simulate

    def spy_warm_up(scenario=None, *, parallel=False, progress=None, stream=None):
        calls.append(("warm_up", scenario.name, parallel, progress))
        return []

    def spy_simulate(*args, **kwargs):
        calls.append(("simulate",))
        return real_simulate(*args, **kwargs)

    monkeypatch.setattr(sim, "warm_up", spy_warm_up)
    monkeypatch.setattr(sim, "simulate", spy_simulate)
    gainmap.gain_map(load_scenario("s1"), tmp_path, points=2, duration=2.0, progress=False)
    assert calls == [("warm_up", "s1", False, False), ("simulate",)]


def _guard_in_a_fresh_process(env_cache_dir) -> None:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(env_cache_dir)}
    subprocess.run([sys.executable, "-c", "import clustersync._jit"], env=env, check=True,
                   timeout=120)


@pytest.mark.slow  # three fresh interpreters: ~1.3 s
def test_an_edited_kernel_source_clears_the_numba_cache_dir_too(tmp_path):
    """The stale-cache guard keeps its stamp in the directory numba uses, NUMBA_CACHE_DIR
    included: an entry written for other sources (a kernel of one file inlined into
    another's) is dropped, and one written for these sources is kept."""
    _guard_in_a_fresh_process(tmp_path)
    (sub,) = [d for d in tmp_path.iterdir() if d.name.startswith("clustersync_")]
    stamp = sub / "numba-sources.sha256"
    assert len(stamp.read_text()) == 64
    entry = sub / "engine.run_steps-800.py311.nbi"
    entry.write_bytes(b"written for these sources")
    _guard_in_a_fresh_process(tmp_path)
    assert entry.exists()  # same sources: the cache stays
    stamp.write_text("0" * 64)  # as if a kernel source had changed since
    _guard_in_a_fresh_process(tmp_path)
    assert not entry.exists()
    assert stamp.read_text() != "0" * 64
