"""Parameter sweeps (:mod:`clustersync.sweep`, ``clustersync sweep``).

The sweep files are in ``tests/data/sweeps/``; one-off variants are written to ``tmp_path``.
Runs are short (10 s of simulated time; the resume test's 1000 s runs are long enough to
kill the command between two chunks). Every Dask scheduler, worker and dashboard binds
127.0.0.1.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import clustersync.sim
import clustersync.sweep as sweep_mod
from clustersync.metrics import metric_names
from clustersync.scenario import (
    DEFAULT_INITIAL_OFFSET,
    load_scenario,
    with_overrides,
)
from clustersync.sim import simulate
from clustersync.sweep import (
    SweepError,
    chunk_runs,
    load_sweep,
    parse_sweep,
    run_chunk,
    run_sweep,
)

from conftest import assert_clean_error, assert_png, assert_svg, cli

SWEEPS = Path(__file__).parent / "data" / "sweeps"
EXECUTORS = SWEEPS / "executors.toml"
RESUME = SWEEPS / "resume.toml"
DURATIONS = SWEEPS / "durations.toml"
CLI = Path(sys.executable).with_name("clustersync")
FIGURE_FILES = {f"{k}.{e}" for k in ("heatmap", "convergence", "distributions")
                for e in ("png", "svg")}
# a tiny valid sweep: prepended to the one-off variants below
TINY = 'name = "tiny"\nbase = "s1"\n[overrides]\nduration = 3.0\n'


def write(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def rows(table_path: Path) -> pd.DataFrame:
    """A results table sorted by run, with a fresh index (what the executors must agree on)."""
    return pd.read_parquet(table_path).sort_values("run").reset_index(drop=True)


def assert_same_rows(a: pd.DataFrame, b: pd.DataFrame) -> None:
    assert list(a.columns) == list(b.columns)
    assert list(a.dtypes) == list(b.dtypes)
    assert a.equals(b), a.compare(b)


def loopback(address: str) -> bool:
    return address.split("://", 1)[-1].startswith("127.0.0.1:")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The executors sweep run in this process: (spec, SweepResult, rows)."""
    spec = load_sweep(EXECUTORS)
    res = run_sweep(spec, tmp_path_factory.mktemp("reference") / "out", workers=1,
                    progress=False)
    return spec, res, rows(res.table)


# ---------------------------------------------------------------------------------------
# 1. every executor gives the same rows


def test_reference_run_in_process(reference):
    spec, res, table = reference
    assert (spec.n_runs, spec.n_chunks, spec.chunk_size) == (16, 4, 5)
    assert (res.ran, res.skipped) == (4, 0)
    assert sorted(p.name for p in (res.out / "chunks").iterdir()) == [
        f"chunk-{c:06d}.parquet" for c in range(4)]
    # results.parquet is the chunks put together
    chunks = pd.concat([pd.read_parquet(res.out / "chunks" / f"chunk-{c:06d}.parquet")
                        for c in range(4)], ignore_index=True)
    assert_same_rows(table, chunks)
    man = json.loads((res.out / "manifest.json").read_text())
    assert man["fingerprint"] == spec.fingerprint
    assert (man["runs"], man["chunks"]) == (16, 4)


def test_rerun_of_a_finished_sweep_skips_every_chunk(reference, tmp_path):
    spec, res, table = reference
    before = {p.name: p.stat().st_mtime_ns for p in (res.out / "chunks").iterdir()}
    again = run_sweep(spec, res.out, workers=1, progress=False, figures=False)
    assert (again.ran, again.skipped) == (0, 4)
    assert {p.name: p.stat().st_mtime_ns for p in (res.out / "chunks").iterdir()} == before
    assert_same_rows(rows(again.table), table)


@pytest.mark.slow  # > 5 s
def test_local_threads_match_in_process(reference, tmp_path, monkeypatch):
    import concurrent.futures
    import threading

    spec, _, table = reference
    pools = []
    threads = set()

    class SpyPool(concurrent.futures.ThreadPoolExecutor):
        def __init__(self, max_workers=None, *args, **kwargs):
            pools.append(max_workers)
            super().__init__(max_workers, *args, **kwargs)

    real_task = sweep_mod._chunk_task

    def spy_task(spec, chunk, runs):
        threads.add(threading.current_thread().name)
        return real_task(spec, chunk, runs)

    monkeypatch.setattr(concurrent.futures, "ThreadPoolExecutor", SpyPool)
    monkeypatch.setattr(sweep_mod, "_chunk_task", spy_task)
    res = run_sweep(spec, tmp_path / "out", workers=2, progress=False, figures=False)
    assert pools == [2], "workers=2 must run the chunks on a pool of 2 threads"
    assert threads and all(t.startswith("sweep") for t in threads), threads
    assert (res.ran, res.skipped) == (4, 0)
    assert_same_rows(rows(res.table), table)


def test_the_last_chunks_of_a_local_sweep_are_stepped_in_parts_covering_each_run_once():
    # the wall clock of a thread sweep ends with its last tasks: the last `workers` chunks
    # are split so that no thread idles while another finishes a whole chunk
    data = {"name": "parts", "base": "s1", "chunk_size": 300, "overrides": {"duration": 3.0},
            "grid": {"controller.mu_bar": {"start": -0.3, "stop": 0.3, "num": 40},
                     "controller.beta_bar": {"start": -0.3, "stop": 0.3, "num": 25}}}
    spec = parse_sweep(data)  # 1,000 runs: chunks of 300, 300, 300 and 100
    mini = sweep_mod.MIN_PART_RUNS
    for todo, workers, split in (([0, 1, 2, 3], 2, {2: 4, 3: 1}),
                                 ([0, 1, 2, 3], 3, {1: 4, 2: 4, 3: 1}),
                                 ([1, 3], 2, {1: 4, 3: 1}),  # a resumed sweep
                                 ([2], 4, {2: 4}),  # fewer chunks than workers
                                 ([0, 1, 2, 3], 1, {3: 1})):
        tasks = sweep_mod.thread_tasks(spec, todo, workers)
        assert [c for c, _ in tasks] == sorted(c for c, _ in tasks)  # a chunk's parts together
        for c in todo:
            parts = [r for cc, r in tasks if cc == c]
            assert [i for r in parts for i in r] == list(chunk_runs(spec, c)), (todo, c)
            assert len(parts) == split.get(c, 1), (todo, workers, c, parts)
            if len(parts) > 1:
                assert min(map(len, parts)) >= mini, parts


def test_a_chunk_stepped_in_parts_gives_the_rows_of_the_whole_chunk(reference, tmp_path,
                                                                    monkeypatch):
    spec, _, table = reference
    monkeypatch.setattr(sweep_mod, "MIN_PART_RUNS", 1)  # 16 runs: split the last chunks
    calls = []
    real_part = sweep_mod._chunk_task

    def spy_part(spec, chunk, runs):
        calls.append((chunk, runs))
        return real_part(spec, chunk, runs)

    monkeypatch.setattr(sweep_mod, "_chunk_task", spy_part)
    res = run_sweep(spec, tmp_path / "out", workers=2, progress=False, figures=False)
    # chunks of 5, 5, 5 and 1 runs: the last two in up to 2 × 2 parts
    assert sorted(calls, key=lambda t: (t[0], t[1].start)) == [
        (0, range(0, 5)), (1, range(5, 10)), (2, range(10, 11)), (2, range(11, 12)),
        (2, range(12, 14)), (2, range(14, 15)), (3, range(15, 16))]
    assert_same_rows(rows(res.table), table)
    for c in range(spec.n_chunks):  # each chunk's file holds its rows, in run order
        got = pd.read_parquet(res.out / "chunks" / f"chunk-{c:06d}.parquet")
        assert got["run"].tolist() == list(chunk_runs(spec, c))
        assert_same_rows(got, table[table["run"].isin(chunk_runs(spec, c))]
                         .reset_index(drop=True))


def test_run_chunk_refuses_runs_that_are_not_a_part_of_the_chunk(reference):
    spec, _, _ = reference
    for bad in (range(4, 7), range(5, 5), range(5, 10, 2), [5, 6]):
        with pytest.raises(SweepError, match=r"not a part of chunk 1 \(range\(5, 10\)\)"):
            run_chunk(spec, 1, bad)


def test_the_engine_loop_releases_the_gil():
    # the threads of a local sweep compute side by side only if it does: while one thread
    # is inside one long call of the compiled loop, this one keeps running Python (with
    # the GIL held it would not run at all until the call returned)
    import threading

    from clustersync import batch as cb
    from clustersync import engine as E

    def call(runs, duration):
        lowered = cb.compile_batch([with_overrides(load_scenario("s1"),
                                                   {"duration": duration})] * runs)
        st, D = cb.new_state(lowered, runs)
        rec = np.zeros((1, 1, 3, 3))
        return lambda: E.advance_serial(
            0, lowered.n_steps, lowered.n_steps, lowered.dt, lowered.n_sub, lowered.coeffs,
            lowered.params, lowered.plant, lowered.sensing, lowered.dists, lowered.delay,
            lowered.keys, st, D, False, rec, rec, cb.safety_inputs(lowered, False),
            cb.filter_shape(lowered))

    call(1, 1.0)()  # compiled (or loaded) before the measurement
    long_call = call(600, 20.0)  # ~0.4 s in one call
    inside = threading.Event()
    done = threading.Event()

    def work():
        inside.set()
        long_call()
        done.set()

    worker = threading.Thread(target=work)
    worker.start()
    inside.wait()
    beats = 0
    while not done.is_set():
        beats += 1
    worker.join()
    # ~6e6 with the GIL released; ~1e5 without (the Python before the call enters the loop)
    assert beats > 1_000_000, f"the main thread ran {beats} times while the loop ran"


@pytest.mark.slow  # > 5 s: a cluster or a subprocess
def test_dask_local_cluster_matches_in_process(reference, tmp_path, monkeypatch):
    import dask.distributed

    spec, _, table = reference
    clusters = []

    class SpyCluster(dask.distributed.LocalCluster):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            clusters.append({"scheduler": self.scheduler_address,
                             "dashboard": self.dashboard_link,
                             "workers": list(self.scheduler_info["workers"]),
                             "cluster": self})

    monkeypatch.setattr(dask.distributed, "LocalCluster", SpyCluster)
    res = run_sweep(spec, tmp_path / "out", dask_local=2, progress=False, figures=False)
    (info,) = clusters
    assert loopback(info["scheduler"]), info
    assert info["dashboard"].startswith("http://127.0.0.1:"), info
    assert len(info["workers"]) == 2 and all(map(loopback, info["workers"])), info
    assert info["cluster"].status.name == "closed"  # the sweep shut its cluster down
    assert (res.ran, res.skipped) == (4, 0)
    assert_same_rows(rows(res.table), table)


@pytest.mark.slow  # > 5 s: a cluster or a subprocess
def test_dask_scheduler_via_cli_matches_in_process(reference, tmp_path):
    from dask.distributed import LocalCluster

    _, _, table = reference
    out = tmp_path / "out"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0",
                      worker_dashboard_address="127.0.0.1:0") as cluster:
        assert loopback(cluster.scheduler_address)
        rc, stdout, err = cli("sweep", EXECUTORS, "--out", out, "--scheduler",
                              cluster.scheduler_address, "--no-progress")
        ran_here = set(cluster.scheduler.task_prefixes)
    assert rc == 0, err
    assert "chunk_task" in ran_here, "the chunks did not run on the given scheduler"
    assert "16 runs (4 chunk(s) simulated, 0 already done)" in stdout
    assert_same_rows(rows(out / "results.parquet"), table)


def test_chunk_size_does_not_change_the_rows(reference, tmp_path):
    """A run depends only on its scenario and seed, not on the runs batched with it."""
    _, _, table = reference
    data = tomllib.loads(EXECUTORS.read_text())
    data["chunk_size"] = 16
    spec = parse_sweep(data, "executors.toml", SWEEPS)
    assert spec.n_chunks == 1
    res = run_sweep(spec, tmp_path / "out", workers=1, progress=False, figures=False)
    assert_same_rows(rows(res.table), table)


# ---------------------------------------------------------------------------------------
# 2. the rows


def test_one_row_per_run_with_values_seeds_and_metrics(reference):
    _, _, table = reference
    fields = ["controller.mu_bar", "controller.beta_bar", "sensing.position_noise"]
    names = metric_names()
    assert list(table.columns) == ["run", "point", "seed", *fields, *names]
    assert len(table) == 16
    assert table.run.tolist() == list(range(16))
    assert table.point.tolist() == [r // 2 for r in range(16)]
    assert table.seed.tolist() == [5 + r % 2 for r in range(16)]  # [overrides] seed = 5
    # grid (mu_bar outer, beta_bar inner) × the same 2 random samples at every grid point
    noise = table["sensing.position_noise"].to_numpy()
    samples = noise[[0, 2]]
    assert samples[0] != samples[1] and np.all((samples >= 0.0) & (samples < 0.004))
    expected = [(mu, beta, nz) for mu, beta in itertools.product([-0.3, 0.0], [-0.3, 0.0])
                for nz in samples for _ in range(2)]
    got = list(zip(table["controller.mu_bar"], table["controller.beta_bar"], noise,
                   strict=True))
    assert got == expected
    for name in names:
        col = table[name].to_numpy(float)
        if name.endswith("_settling_time"):
            col = col[~np.isnan(col)]  # NaN = not settled at the end
        if name == "min_clearance":  # no obstacles: no clearance, honestly infinite
            assert np.all(col == np.inf), name
            continue
        assert np.all(np.isfinite(col)), name
    assert set(table.diverged) <= {0.0, 1.0} and set(table.converged) <= {0.0, 1.0}
    assert not table.diverged.any()
    # unsettled ⇔ NaN settling time
    assert table.tracking_settling_time.isna().tolist() == (table.tracking_final >= 0.02
                                                             ).tolist()
    # the seed matters (noise and dropout), so seed k and k + 1 of a point differ
    assert not np.array_equal(table.tracking_iae[0::2], table.tracking_iae[1::2])
    # every row is a distinct run
    assert not table.duplicated(subset=[*fields, "seed"]).any()


def test_grid_order_is_the_cartesian_product():
    spec = parse_sweep({"base": "s1", "seeds": 3, "chunk_size": 4,
                        "grid": {"controller.k": [0.5, 1.0],
                                 "controller.mu_bar": {"start": -0.4, "stop": 0.0, "num": 3},
                                 "trajectory.preset": ["S1", "S2"]}})
    assert spec.fields == ("controller.k", "controller.mu_bar", "trajectory.preset")
    assert spec.points == tuple(itertools.product([0.5, 1.0], [-0.4, -0.2, 0.0],
                                                  ["S1", "S2"]))
    assert (spec.n_runs, spec.n_chunks) == (36, 9)
    assert spec.run_overrides(7) == ({"controller.k": 0.5, "controller.mu_bar": -0.2,
                                      "trajectory.preset": "S1"}, 1)
    assert list(chunk_runs(spec, 8)) == [32, 33, 34, 35]


def _random(seed: int, samples: int = 6) -> dict:
    return {"base": "s1", "grid": {"controller.k": [1.0, 2.0]},
            "random": {"samples": samples, "seed": seed,
                       "sensing.position_noise": {"uniform": [0.0, 0.01]},
                       "controller.mu_bar": {"normal": [-0.3, 0.05]},
                       "trajectory.preset": {"choice": ["S1", "S2", "S3"]}}}


def test_random_samples_are_reproducible_and_depend_on_the_seed():
    a, b, c = parse_sweep(_random(1)), parse_sweep(_random(1)), parse_sweep(_random(2))
    assert a.points == b.points and a.fingerprint == b.fingerprint
    assert a.points != c.points and a.fingerprint != c.fingerprint
    assert a.fields == ("controller.k", "sensing.position_noise", "controller.mu_bar",
                        "trajectory.preset")
    assert len(a.points) == 12  # 2 grid points × 6 samples
    first, second = a.points[:6], a.points[6:]
    assert [p[0] for p in first] == [1.0] * 6 and [p[0] for p in second] == [2.0] * 6
    assert [p[1:] for p in first] == [p[1:] for p in second]  # same samples per grid point
    noise = np.array([p[1] for p in first])
    assert np.all((noise >= 0.0) & (noise < 0.01)) and len(set(noise)) == 6
    assert len({p[2] for p in first}) == 6
    assert {p[3] for p in first} <= {"S1", "S2", "S3"}


def test_random_samples_of_a_file_are_those_of_its_table(reference):
    spec, _, table = reference
    again = load_sweep(EXECUTORS)
    assert again.points == spec.points
    data = tomllib.loads(EXECUTORS.read_text())
    data["random"]["seed"] = 12
    other = parse_sweep(data, "executors.toml", SWEEPS)
    assert other.points != spec.points
    assert table["sensing.position_noise"].tolist() == [
        spec.points[r // 2][2] for r in range(16)]


def test_relative_base_is_resolved_against_the_sweep_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    spec = load_sweep(SWEEPS / "relative-base.toml")
    assert spec.base.name == "short-s2" and spec.base.duration == 20.0
    assert spec.points == ((0.8,), (1.2,))


# ---------------------------------------------------------------------------------------
# 3. resume and the fingerprint


@pytest.mark.slow  # > 5 s: a cluster or a subprocess
def test_killed_sweep_resumes_without_losing_or_repeating_runs(tmp_path):
    out = tmp_path / "out"
    chunks = out / "chunks"
    cmd = [str(CLI), "sweep", str(RESUME), "--out", str(out), "--workers", "1",
           "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300.0  # a cold numba cache compiles first
        while not list(chunks.glob("chunk-*.parquet")):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no chunk written within 300 s"
            time.sleep(0.005)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    done = sorted(p.name for p in chunks.glob("chunk-*.parquet"))
    assert 1 <= len(done) < 8, f"not killed midway: {done}"
    assert not (out / "results.parquet").exists()
    before = {n: (chunks / n).read_bytes() for n in done}
    # what a kill during a chunk write leaves behind
    (chunks / "chunk-000007.tmp").write_bytes(b"half a parquet file")

    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert rerun.returncode == 0, rerun.stderr
    assert (f"16 runs ({8 - len(done)} chunk(s) simulated, {len(done)} already done)"
            in rerun.stdout), rerun.stdout
    assert not list(chunks.glob("*.tmp"))
    assert sorted(p.name for p in chunks.iterdir()) == [
        f"chunk-{c:06d}.parquet" for c in range(8)]
    assert {n: (chunks / n).read_bytes() for n in done} == before  # finished chunks kept
    table = rows(out / "results.parquet")
    assert table.run.tolist() == list(range(16))  # every run exactly once

    fresh = run_sweep(load_sweep(RESUME), tmp_path / "fresh", workers=1, progress=False,
                      figures=False)
    assert_same_rows(table, rows(fresh.table))


def test_the_progress_bar_of_a_resumed_sweep_starts_at_the_runs_on_disk(tmp_path,
                                                                        monkeypatch):
    import tqdm.auto

    spec = parse_sweep({"name": "bar", "base": "s1", "seeds": 5, "chunk_size": 2,
                        "overrides": {"duration": 0.5}})  # 5 runs: chunks of 2, 2, 1
    out = tmp_path / "out"
    run_sweep(spec, out, workers=1, progress=False, figures=False)
    (out / "chunks" / "chunk-000001.parquet").unlink()  # 2 runs to redo
    bars = []

    class Bar(tqdm.auto.tqdm):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw | {"disable": True})
            bars.append((kw["total"], kw["initial"]))

    monkeypatch.setattr(tqdm.auto, "tqdm", Bar)
    res = run_sweep(spec, out, workers=1, progress=True, figures=False)
    assert (res.ran, res.skipped) == (1, 2)
    assert bars == [(5, 3)]


def test_a_changed_sweep_is_refused_in_the_same_out(tmp_path):
    first = write(tmp_path, TINY + '[grid]\n"controller.k" = [1.0]\n', "first.toml")
    out = tmp_path / "out"
    rc, _, err = cli("sweep", first, "--out", out, "--workers", "1", "--no-progress")
    assert rc == 0, err
    snapshot = {p.name: p.read_bytes() for p in [*out.glob("chunks/*"), out / "results.parquet",
                                                 out / "manifest.json"]}

    changed = write(tmp_path, TINY + '[grid]\n"controller.k" = [1.0, 1.2]\n', "changed.toml")
    rc, _, err = cli("sweep", changed, "--out", out, "--workers", "1", "--no-progress")
    assert_clean_error(rc, err, "fingerprint", str(out))
    grid = '[grid]\n"controller.k" = [1.0]\n'
    variants = {"seeds": TINY.replace("[overrides]", "seeds = 2\n[overrides]") + grid,
                "chunk_size": TINY.replace("[overrides]", "chunk_size = 2\n[overrides]") + grid,
                "override": TINY + '"sensing.latency" = 0.02\n' + grid}
    for key, text in variants.items():
        spec = load_sweep(write(tmp_path, text, f"{key}.toml"))
        with pytest.raises(SweepError, match="fingerprint"):
            run_sweep(spec, out, workers=1, progress=False)
    assert {p.name: p.read_bytes() for p in [*out.glob("chunks/*"), out / "results.parquet",
                                             out / "manifest.json"]} == snapshot

    # the same sweep again (with a progress bar) only skips
    rc, stdout, err = cli("sweep", first, "--out", out, "--workers", "1", "--progress")
    assert rc == 0, err
    assert "1 runs (0 chunk(s) simulated, 1 already done)" in stdout


# ---------------------------------------------------------------------------------------
# 4. bad sweep files


GRID_K = '[grid]\n"controller.k" = [1.0]\n'
BAD = {
    "unknown top-level key": ('[grdi]\n"controller.k" = [1.0]\n', ["grdi", "unknown key"]),
    "unknown scenario field": ('[grid]\n"controller.kk" = [1.0]\n', ["controller.kk"]),
    "unknown field in overrides": ('"controller.kk" = 1.0\n', ["controller.kk"]),
    "empty grid": ('[grid]\n"controller.k" = []\n', ["grid.controller.k", "empty"]),
    "num = 0": ('[grid]\n"controller.k" = { start = 0.5, stop = 1.0, num = 0 }\n',
                ["grid.controller.k.num"]),
    "negative gain": ('[grid]\n"controller.k" = [1.0, -1.0]\n', ["controller.k", "-1.0"]),
    "dropout > 1": ('[grid]\n"sensing.dropout" = [1.5]\n', ["sensing.dropout", "1.5"]),
    "random draw out of range": ('[random]\nsamples = 20\n"sensing.dropout" = '
                                 '{ uniform = [0.5, 1.5] }\n', ["sensing.dropout"]),
    "bad distribution": ('[random]\n"sensing.position_noise" = { beta = [1.0, 2.0] }\n',
                         ["random.sensing.position_noise", "beta"]),
    "uniform lo >= hi": ('[random]\n"sensing.position_noise" = { uniform = [0.5, 0.5] }\n',
                         ["random.sensing.position_noise.uniform", "lo < hi"]),
    "both grid and random": (GRID_K + '[random]\n"controller.k" = { uniform = [1.0, 2.0] }\n',
                             ["random.controller.k"]),
    "heatmap field not varied": (GRID_K + '[summary]\nheatmap = { x = "controller.k", '
                                 'y = "controller.mu", metric = "shape_iae" }\n',
                                 ["summary.heatmap.y", "controller.mu"]),
    "unknown heatmap metric": ('[grid]\n"controller.k" = [1.0]\n"controller.mu" = [1.0]\n'
                               '[summary]\nheatmap = { x = "controller.k", '
                               'y = "controller.mu", metric = "shape_iaee" }\n',
                               ["summary.heatmap.metric", "shape_iaee"]),
    "unknown distribution metric": (GRID_K + '[summary]\ndistributions = ["nope"]\n',
                                    ["summary.distributions", "nope"]),
    "TOML syntax error": (GRID_K + '"controller.mu" = [1.0\n', ["TOML syntax error"]),
}


@pytest.mark.parametrize(("body", "words"), list(BAD.values()), ids=list(BAD))
def test_bad_sweep_file_exits_2_naming_the_field(tmp_path, body, words):
    # after TINY, a bare line lands in its [overrides]; a [table] starts its own section
    path = write(tmp_path, TINY + body)
    out = tmp_path / "out"
    rc, _, err = cli("sweep", path, "--out", out, "--workers", "1", "--no-progress")
    assert_clean_error(rc, err, *words)
    assert not out.exists(), "a bad sweep must fail before anything runs"
    with pytest.raises(SweepError):
        load_sweep(path)


@pytest.mark.parametrize(("key", "value"), [("seeds", "0"), ("chunk_size", "0"),
                                            ("seeds", "1.5"), ("name", '"a b"')])
def test_bad_top_level_value_exits_2(tmp_path, key, value):
    text = (TINY.replace('name = "tiny"', f"{key} = {value}") if key == "name"
            else TINY.replace("[overrides]", f"{key} = {value}\n[overrides]"))
    path = write(tmp_path, text)
    rc, _, err = cli("sweep", path, "--out", tmp_path / "out")
    assert_clean_error(rc, err, key)


def test_missing_sweep_file_exits_2(tmp_path):
    missing = tmp_path / "nope.toml"
    rc, _, err = cli("sweep", missing, "--out", tmp_path / "out")
    assert_clean_error(rc, err, "cannot read sweep file", "nope.toml")
    assert not (tmp_path / "out").exists()


def test_unknown_base_scenario_exits_2(tmp_path):
    path = write(tmp_path, 'base = "s9"\n')
    rc, _, err = cli("sweep", path, "--out", tmp_path / "out")
    assert_clean_error(rc, err, "s9")


def test_scheduler_and_dask_local_together_exit_2(tmp_path):
    path = write(tmp_path, TINY)
    rc, _, err = cli("sweep", path, "--out", tmp_path / "out", "--scheduler",
                     "tcp://127.0.0.1:1", "--dask-local", "2")
    assert_clean_error(rc, err, "--scheduler", "--dask-local")


# ---------------------------------------------------------------------------------------
# 5. figures


def test_summary_figures_are_valid_png_and_svg(reference):
    _, res, _ = reference
    assert set(res.figures) == FIGURE_FILES
    for name in FIGURE_FILES:
        path = res.out / name
        assert res.figures[name] == path and path.stat().st_size > 1000
        (assert_png if name.endswith(".png") else assert_svg)(path)


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_figures_without_a_second_field_and_by_default(tmp_path):
    one = load_sweep(write(tmp_path, TINY + GRID_K.replace("[1.0]", "[0.8, 1.2]"), "one.toml"))
    res = run_sweep(one, tmp_path / "one", workers=1, progress=False)
    assert set(res.figures) == {"distributions.png", "distributions.svg"}
    assert not (tmp_path / "one" / "heatmap.png").exists()
    assert_png(tmp_path / "one" / "distributions.png", min_bytes=0, min_side=200)
    assert_svg(tmp_path / "one" / "distributions.svg")
    # two fields without a [summary]: a heatmap of the first two fields anyway
    two = load_sweep(write(tmp_path, TINY + '[grid]\n"controller.k" = [0.8, 1.2]\n'
                           '"controller.mu_bar" = [-0.3, 0.0]\n', "two.toml"))
    res = run_sweep(two, tmp_path / "two", workers=1, progress=False)
    assert set(res.figures) == FIGURE_FILES
    assert_png(tmp_path / "two" / "heatmap.png", min_bytes=0, min_side=200)
    # figures=False writes none
    res = run_sweep(two, tmp_path / "none", workers=1, progress=False, figures=False)
    assert res.figures == {} and not list((tmp_path / "none").glob("*.png"))


# ---------------------------------------------------------------------------------------
# 6. durations and start offsets; each row is a plain simulation of its scenario


def _spy_simulate(monkeypatch) -> list:
    calls = []
    real = clustersync.sim.simulate

    def spy(scenarios, *args, **kwargs):
        calls.append((list(scenarios), kwargs))
        return real(scenarios, *args, **kwargs)

    monkeypatch.setattr(clustersync.sim, "simulate", spy)
    return calls


def _spy_engine(monkeypatch) -> list:
    """Every batch the sweep runs: scenarios through simulate(), lowered arrays through
    batch_accumulators() (metrics only: the call records ``record=False``) (a sweep over
    controller gains lowers its chunks to arrays)."""
    calls = _spy_simulate(monkeypatch)
    real_acc = clustersync.sim.batch_accumulators

    def spy_acc(batch, *args, **kwargs):
        calls.append((list(batch.scenarios), {"record": False, **kwargs}))
        return real_acc(batch, *args, **kwargs)

    monkeypatch.setattr(clustersync.sim, "batch_accumulators", spy_acc)
    return calls


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def test_durations_and_start_offsets_match_direct_simulations(monkeypatch):
    spec = load_sweep(DURATIONS)
    assert (spec.n_runs, spec.n_chunks) == (8, 1)
    calls = _spy_simulate(monkeypatch)
    cols = run_chunk(spec, 0)
    monkeypatch.undo()
    # runs of different lengths: one simulate() batch per duration, within the one chunk
    assert len(calls) == 2
    assert sorted(len(batch) for batch, _ in calls) == [4, 4]
    assert sorted({s.duration for s in batch}.pop() for batch, _ in calls) == [6.0, 10.0]
    assert all(len({s.duration for s in batch}) == 1 for batch, _ in calls)
    assert all(kw.get("record") is False for _, kw in calls)

    # robots.initial_offset.1.0 moves robot 2's start in x, nothing else
    start0 = spec.base.initial_poses()  # the default offsets
    for s in (s for batch, _ in calls for s in batch):
        dx = float(s.robots.initial_offset[1][0]) - DEFAULT_INITIAL_OFFSET[1][0]
        moved = s.initial_poses()
        assert moved[1, 0] == pytest.approx(start0[1, 0] + dx, abs=1e-12)
        np.testing.assert_array_equal(np.delete(moved, 1, axis=0), np.delete(start0, 1, axis=0))
        assert moved[1, 1:].tolist() == start0[1, 1:].tolist()

    names = metric_names()
    offsets = [list(o) for o in DEFAULT_INITIAL_OFFSET[:3]]
    for j, r in enumerate(cols["run"]):
        over, seed = spec.run_overrides(r)
        assert cols["seed"][j] == seed and cols["duration"][j] == over["duration"]
        assert cols["robots.initial_offset.1.0"][j] == over["robots.initial_offset.1.0"]
        s = with_overrides(spec.base, {"robots.initial_offset": offsets, **over, "seed": seed})
        (direct,) = simulate(s, record=False).metrics
        bad = [k for k in names if not _same(direct[k], cols[k][j])]
        assert not bad, (r, over, seed, bad)
    # the varied values change the runs
    assert len(set(cols["tracking_iae"])) == 8


def test_varying_the_start_offset_changes_the_run():
    data = tomllib.loads(DURATIONS.read_text())
    data["overrides"]["duration"] = 10.0
    data["grid"] = {"robots.initial_offset.1.0": [-0.15, 0.25]}  # -0.15: the default
    spec = parse_sweep(data, "durations.toml", SWEEPS)
    cols = run_chunk(spec, 0)
    assert cols["robots.initial_offset.1.0"] == [-0.15, -0.15, 0.25, 0.25]
    assert cols["seed"] == [0, 1, 0, 1]
    # the default offset reproduces the base scenario; the moved start changes every run
    (base,) = simulate(spec.base, record=False).metrics
    assert cols["tracking_iae"][0] == base["tracking_iae"]
    for k in ("tracking_iae", "shape_iae", "lyapunov_max"):
        assert cols[k][0] != cols[k][2] and cols[k][1] != cols[k][3], k


# ---------------------------------------------------------------------------------------
# 7. memory: a chunk holds metrics only


def test_run_chunk_returns_only_metric_columns_of_the_chunk_length(reference, monkeypatch):
    spec, _, _ = reference
    calls = _spy_engine(monkeypatch)
    expected = ["run", "point", "seed", *spec.fields, *metric_names()]
    for chunk, length in ((0, 5), (3, 1)):  # 16 runs in chunks of 5: the last holds 1
        cols = run_chunk(spec, chunk)
        assert list(cols) == expected
        flags = {"converged", "diverged"}  # real booleans (issue 10), numbers otherwise
        for name, col in cols.items():
            assert isinstance(col, list) and len(col) == length, name
            if name in flags:
                assert all(isinstance(v, bool) for v in col), name
            else:
                assert all(isinstance(v, (int, float)) and not isinstance(v, bool)
                           for v in col), name
        assert cols["run"] == list(chunk_runs(spec, chunk))
    assert calls and all(kw.get("record") is False for _, kw in calls)
    assert all(len(batch) <= spec.chunk_size for batch, _ in calls)


# ---------------------------------------------------------------------------------------
# former bugs, fixed: each test pins the behaviour


def _refused(tmp_path: Path, path: Path, field: str, *words: str) -> None:
    """The sweep is refused when loaded, with ``field`` as the error's field, and by the
    CLI with exit code 2 before anything runs."""
    with pytest.raises(SweepError) as info:
        load_sweep(path)
    assert info.value.field == field, str(info.value)
    out = tmp_path / "out"
    rc, _, err = cli("sweep", path, "--out", out, "--workers", "1", "--no-progress")
    assert_clean_error(rc, err, field, *words)
    assert not out.exists(), "a refused sweep must not start"


def test_varied_seed_is_refused_in_favour_of_seeds(tmp_path):
    # varying the seed would fight the seeds = N offsets: the sweep refuses it, naming both
    with pytest.raises(SweepError, match=r"grid\.seed.*seeds"):
        load_sweep(write(tmp_path, TINY + '"sensing.position_noise" = 0.003\n'
                         '[grid]\nseed = [1, 2]\n'))


def test_robot_count_can_be_varied(tmp_path, monkeypatch):
    # a pair and a triangle: two engine batches in one chunk, each row its direct run
    # (tests/test_sweep_n.py sweeps larger formations, their parameters and S_G)
    spec = load_sweep(write(tmp_path, TINY + '[grid]\n"robots.count" = [2, 3]\n'))
    calls = _spy_simulate(monkeypatch)
    cols = run_chunk(spec, 0)
    monkeypatch.undo()
    assert cols["robots.count"] == [2, 3]
    assert sorted({s.robots.count for s in batch} for batch, _ in calls) == [{2}, {3}]
    for j, n in enumerate((2, 3)):
        s = with_overrides(load_scenario("s1"), {"duration": 3.0, "robots.count": n})
        (direct,) = simulate(s, record=False).metrics
        bad = [k for k in metric_names() if not _same(direct[k], cols[k][j])]
        assert not bad, (n, bad)
    assert cols["tracking_iae"][0] != cols["tracking_iae"][1]


def test_initial_poses_can_be_varied(tmp_path):
    poses = [[0.9, 0.4, 2.0], [0.4, 0.0, 2.0], [1.2, -0.2, 2.0]]
    with_overrides(load_scenario("s1"), {"robots.initial_poses": poses})  # valid
    spec = load_sweep(write(tmp_path, TINY + f'[grid]\n"robots.initial_poses" = [{poses}]\n'))
    assert run_chunk(spec, 0)["run"] == [0]


def test_scalar_and_list_values_of_one_field(tmp_path):
    # K = 0.3 (one gain for every cluster variable) and K = six gains are both valid
    # scenarios; a field with a list value is stored as JSON text (SweepSpec.json_fields)
    six = [0.3, 0.3, 0.3, 0.3, 0.3, 0.4]
    path = write(tmp_path, TINY + f'[grid]\n"controller.K" = [0.3, {six}]\n')
    spec = load_sweep(path)
    assert spec.points == ((0.3,), (six,)) and spec.json_fields == ("controller.K",)
    res = run_sweep(spec, tmp_path / "out", workers=1, progress=False)
    table = rows(res.table)
    assert table["controller.K"].tolist() == ["0.3", json.dumps(six)]
    assert table.run.tolist() == [0, 1]
    # no numeric field to draw a heatmap over: the distributions only
    assert set(res.figures) == {"distributions.png", "distributions.svg"}
    # each row is the simulation of its K
    for j, K in enumerate((0.3, six)):
        s = with_overrides(spec.base, {"controller.K": K, "seed": 0})
        (direct,) = simulate(s, record=False).metrics
        assert direct["tracking_iae"] == table.tracking_iae[j], K
    assert table.tracking_iae[0] != table.tracking_iae[1]


def test_a_string_field_is_never_a_heatmap_axis(tmp_path):
    body = ('[grid]\n"trajectory.preset" = ["S1", "S2"]\n'
            '"controller.mu_bar" = [-0.3, 0.0]\n')
    # without a [summary]: the default heatmap needs two numeric fields, and there is one
    spec = load_sweep(write(tmp_path, TINY + body))
    assert spec.heatmap is None
    res = run_sweep(spec, tmp_path / "runs", workers=1, progress=False)
    assert set(res.figures) == {"distributions.png", "distributions.svg"}
    assert not (tmp_path / "runs" / "heatmap.png").exists()
    table = rows(res.table)
    assert table["trajectory.preset"].tolist() == ["S1", "S1", "S2", "S2"]
    assert table["controller.mu_bar"].tolist() == [-0.3, 0.0, -0.3, 0.0]
    # asked for: refused before anything runs
    asked = write(tmp_path, TINY + body + '[summary]\nheatmap = { x = "trajectory.preset", '
                  'y = "controller.mu_bar", metric = "shape_iae" }\n', "asked.toml")
    _refused(tmp_path, asked, "summary.heatmap.x", "trajectory.preset", "not numeric")


def test_empty_distributions_are_refused(tmp_path):
    path = write(tmp_path, TINY + '[grid]\n"controller.k" = [0.8, 1.2]\n'
                 '[summary]\ndistributions = []\n')
    _refused(tmp_path, path, "summary.distributions", "got []")


def test_heatmap_with_x_equal_y_is_refused(tmp_path):
    path = write(tmp_path, TINY + '[grid]\n"controller.k" = [0.8, 1.2]\n'
                 '"controller.mu_bar" = [-0.3, 0.0]\n[summary]\nheatmap = { x = '
                 '"controller.k", y = "controller.k", metric = "shape_iae" }\n')
    _refused(tmp_path, path, "summary.heatmap.y", "other than x")


def test_invalid_utf8_sweep_file(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(TINY.encode() + b"# caf\xe9\n")
    rc, _, err = cli("sweep", path, "--out", tmp_path / "out")
    assert_clean_error(rc, err, "latin1.toml")


def test_bad_index_path_is_a_sweep_error_naming_the_path(tmp_path):
    # the base has no disturbances: index 0 does not exist. Like every invalid sweep
    # value it is a SweepError (load_sweep's documented error), naming the dotted path
    path = write(tmp_path, TINY + '[grid]\n"disturbances.0.time" = [1.0]\n')
    with pytest.raises(SweepError) as info:
        load_sweep(path)
    assert type(info.value) is SweepError
    assert info.value.field == "disturbances.0.time"
    assert "index into disturbances" in info.value.detail
    assert info.value.source == "sweep value disturbances.0.time = 1.0"
    _refused(tmp_path, path, "disturbances.0.time", "index into disturbances")


def test_invalid_combination_found_only_while_running(tmp_path):
    path = write(tmp_path, 'base = "paper"\nchunk_size = 1\n[overrides]\nduration = 100.0\n'
                 '"disturbances.0.time" = 5.0\n[grid]\nduration = [10.0, 100.0]\n'
                 '"disturbances.0.time" = [5.0, 50.0]\n')
    out = tmp_path / "out"
    rc, _, err = cli("sweep", path, "--out", out, "--workers", "1", "--no-progress")
    assert_clean_error(rc, err, "disturbances.0.time")
    assert not out.exists(), "the bad point was found only after simulating chunk 0"


def test_unreachable_scheduler_message(tmp_path, monkeypatch):
    import dask.distributed

    def unreachable(address, **kwargs):  # what Client does after its 10 s timeout
        raise OSError(f"Timed out trying to connect to {address} after 10 s")

    monkeypatch.setattr(dask.distributed, "Client", unreachable)
    path = write(tmp_path, TINY)
    try:
        rc, _, err = cli("sweep", path, "--out", tmp_path / "out", "--scheduler",
                         "tcp://127.0.0.1:9", "--no-progress")
    except OSError as exc:
        pytest.fail(f"traceback: {exc!r}")
    assert_clean_error(rc, err, "--scheduler", "tcp://127.0.0.1:9")
