"""Sweeps over the formation's size, shape and coupling (issue 11).

``robots.count``, the ``[formation]`` parameters and the ``[controller.coupling]`` weights are
sweep fields like any other: a chunk is simulated as one engine batch per robot count, rate,
duration and cluster definition (:func:`clustersync.sweep.batch_key`), every row equals the
direct simulation of its scenario bit for bit, a value that makes a formation infeasible is
refused before anything runs naming the field and the value, and a varied field that changes
nothing is noted. Runs are 3 s of simulated time.
"""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest

import clustersync.sim
from clustersync.metrics import metric_names
from clustersync.scenario import load_scenario, with_overrides
from clustersync.sim import simulate
from clustersync.sweep import (
    SweepError,
    batch_key,
    describe,
    load_sweep,
    parse_sweep,
    run_chunk,
    run_sweep,
)

from conftest import assert_clean_error, cli

# 3 robots (the paper's triangle) and 6 (a polygon by default) × S_G = σI − W of a ring with
# weight 0 (uncoupled) and 0.3; noise so that the seeds matter
COUPLED_N = """
name = "robots"
base = "s1"
seeds = 2
chunk_size = 3
[overrides]
duration = 3.0
"sensing.position_noise" = 0.002
"controller.coupling.kind" = "graph"
[grid]
"robots.count" = [3, 6]
"controller.coupling.weight" = [0.0, 0.3]
"""


def write(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def sweep(base: dict | None = None, grid: dict | None = None, **top) -> dict:
    """A sweep mapping on s1, 3 s runs, with extra overrides ``base`` and a ``grid``."""
    return {"name": "t", "base": "s1", "overrides": {"duration": 3.0, **(base or {})},
            "grid": grid or {}, **top}


def assert_rows_are_direct_runs(spec, table: pd.DataFrame, overrides: dict) -> None:
    """Every row's metrics equal a direct simulation of its scenario (s1, 3 s, ``overrides``
    and the row's values and seed), bit for bit."""
    names = metric_names()
    for row in table.itertuples(index=False):
        over, seed = spec.run_overrides(row.run)
        s = with_overrides(load_scenario("s1"), {"duration": 3.0, **overrides, **over,
                                                 "seed": seed})
        (m,) = simulate(s, record=False, progress=False).metrics
        got = row._asdict()
        bad = [k for k in names if not (m[k] == got[k] or (math.isnan(m[k]) and
                                                            math.isnan(got[k])))]
        assert not bad, (row.run, over, seed, bad)


def spy_simulate(monkeypatch) -> list[list]:
    """Record the scenarios of every simulate() call the sweep makes."""
    calls: list[list] = []
    real = clustersync.sim.simulate

    def spy(scenarios, *args, **kwargs):
        calls.append(list(scenarios))
        return real(scenarios, *args, **kwargs)

    monkeypatch.setattr(clustersync.sim, "simulate", spy)
    return calls


# ---------------------------------------------------------------------------------------
# robot count × coupling weight


@pytest.fixture(scope="module")
def coupled(tmp_path_factory):
    """The COUPLED_N sweep run in this process: (spec, SweepResult, table)."""
    path = write(tmp_path_factory.mktemp("coupled"), COUPLED_N)
    spec = load_sweep(path)
    res = run_sweep(spec, path.parent / "out", workers=1, progress=False, figures=False)
    return spec, res, pd.read_parquet(res.table)


def test_count_and_weight_rows_are_the_direct_runs(coupled):
    spec, res, table = coupled
    assert spec.fields == ("robots.count", "controller.coupling.weight")
    assert (spec.n_runs, spec.n_chunks, res.ran) == (8, 3, 3)
    assert table["robots.count"].tolist() == [3, 3, 3, 3, 6, 6, 6, 6]
    assert table["controller.coupling.weight"].tolist() == [0.0, 0.0, 0.3, 0.3] * 2
    assert str(table["robots.count"].dtype) == "int64"
    assert str(table["controller.coupling.weight"].dtype) == "float64"
    assert table.run.tolist() == list(range(8))
    assert_rows_are_direct_runs(spec, table, {"sensing.position_noise": 0.002,
                                              "controller.coupling.kind": "graph"})
    # the weight couples the robots: same count and seed, other weight ⇒ another run
    for n in (3, 6):
        for seed in (0, 1):
            sel = table[(table["robots.count"] == n) & (table.seed == seed)]
            assert sel.sync_iae.nunique() == 2 and sel.tracking_iae.nunique() == 2, (n, seed)
    assert not spec.notes


def test_a_chunk_of_two_robot_counts_runs_as_one_batch_per_count(coupled, monkeypatch):
    spec, _, table = coupled
    calls = spy_simulate(monkeypatch)
    cols = run_chunk(spec, 1)  # runs 3, 4, 5: n = 3 (one) and n = 6 (two)
    assert cols["robots.count"] == [3, 6, 6]
    assert sorted(len(c) for c in calls) == [1, 2]
    assert all(len({s.robots.count for s in c}) == 1 for c in calls)
    assert cols["tracking_iae"] == table.tracking_iae[3:6].tolist()


def test_a_killed_count_sweep_resumes_with_the_same_rows(coupled):
    spec, res, table = coupled
    chunks = res.out / "chunks"
    kept = {p.name: p.stat().st_mtime_ns for p in chunks.iterdir() if "000001" not in p.name}
    (chunks / "chunk-000001.parquet").unlink()  # as if killed while chunk 1 ran
    (res.out / "results.parquet").unlink()
    again = run_sweep(spec, res.out, workers=1, progress=False, figures=False)
    assert (again.ran, again.skipped) == (1, 2)
    assert {p.name: p.stat().st_mtime_ns for p in chunks.iterdir() if "000001" not in p.name
            } == kept
    resumed = pd.read_parquet(again.table)
    assert list(resumed.dtypes) == list(table.dtypes)
    assert resumed.equals(table), resumed.compare(table)


def test_counts_and_definitions_of_one_chunk_are_separate_batches(monkeypatch):
    # n = 3 triangle, n = 3 frame and n = 4 frame (auto) cannot share an engine batch
    spec = parse_sweep(sweep(grid={"robots.count": [3, 4],
                                   "formation.definition": ["auto", "frame"]}))
    calls = spy_simulate(monkeypatch)
    cols = run_chunk(spec, 0)
    monkeypatch.undo()
    keys = sorted({batch_key(s) for c in calls for s in c})
    assert [(k[0], k[3]) for k in keys] == [(3, "frame"), (3, "triangle"), (4, "frame")]
    assert len(calls) == 3 and all(len({batch_key(s) for s in c}) == 1 for c in calls)
    table = pd.DataFrame(cols)
    assert_rows_are_direct_runs(spec, table, {})
    assert table.tracking_iae[0] != table.tracking_iae[1]  # triangle ≠ frame at n = 3


def test_robot_counts_2_to_20_in_one_sweep():
    spec = parse_sweep(sweep(grid={"robots.count": [2, 5, 20]}))
    cols = run_chunk(spec, 0)
    assert cols["robots.count"] == [2, 5, 20]
    assert_rows_are_direct_runs(spec, pd.DataFrame(cols), {})


# ---------------------------------------------------------------------------------------
# formation parameters and coupling weights


SIX = {"robots.count": 6, "formation.shape": "polygon"}


@pytest.mark.parametrize("field, values, base", [
    ("formation.radius", [0.5, 0.8], SIX),
    ("formation.spacing", [0.4, 0.7], {"robots.count": 5, "formation.shape": "line"}),
    ("formation.half_angle", [0.4, 0.8], {"robots.count": 5, "formation.shape": "wedge"}),
    ("formation.shape", ["polygon", "wedge", "grid"], {"robots.count": 6}),
    ("controller.coupling.sigma", [0.5, 2.0], {**SIX, "controller.coupling.kind": "graph"}),
    ("controller.beta_bar", [-0.3, 0.1], SIX),
])
def test_formation_and_coupling_fields_change_the_runs(field, values, base):
    spec = parse_sweep(sweep(base, {field: values}))
    assert not spec.notes, spec.notes
    table = pd.DataFrame(run_chunk(spec, 0))
    assert table[field].tolist() == values
    assert table.tracking_iae.nunique() == len(values)
    assert_rows_are_direct_runs(spec, table, base)


def test_a_radius_that_makes_the_formation_infeasible_is_named(tmp_path):
    text = ('name = "r"\nbase = "s1"\n[overrides]\nduration = 3.0\n"robots.count" = 6\n'
            '"formation.shape" = "polygon"\n[grid]\n"formation.radius" = [0.6, 0.1]\n')
    path = write(tmp_path, text)
    with pytest.raises(SweepError) as info:
        load_sweep(path)
    assert info.value.field == "formation.radius"
    assert info.value.source == "sweep value formation.radius = 0.1"
    assert "0.1 m apart" in info.value.detail and "0.3 m" in info.value.detail
    out = tmp_path / "out"
    rc, _, err = cli("sweep", path, "--out", out, "--workers", "1", "--no-progress")
    assert_clean_error(rc, err, "formation.radius", "= 0.1", "0.3 m")
    assert not out.exists(), "a refused sweep must not start"


def test_a_count_and_radius_infeasible_together_are_named(tmp_path):
    # radius 0.25 m is fine for 4 robots (sides 0.35 m) and 6 robots fit a 0.6 m polygon;
    # 6 robots on 0.25 m are 0.25 m apart
    data = sweep({"robots.count": 4, "formation.shape": "polygon"},
                 {"robots.count": [4, 6], "formation.radius": [0.6, 0.25]})
    with pytest.raises(SweepError) as info:
        parse_sweep(data)
    assert info.value.field == "formation.radius"
    assert info.value.source == "sweep point robots.count = 6, formation.radius = 0.25"
    assert "0.25 m apart" in info.value.detail


def test_a_value_valid_only_with_another_field_is_accepted():
    # four positions are wrong for the 3-robot base but right at robots.count = 4
    square = [[0.4, 0.0], [0.0, 0.4], [-0.4, 0.0], [0.0, -0.4]]
    spec = parse_sweep(sweep(grid={"robots.count": [4], "formation.positions": [square],
                                   "controller.k": [1.0, 2.0]}))
    assert len(spec.points) == 2
    with pytest.raises(SweepError) as info:  # and refused where it does not fit
        parse_sweep(sweep(grid={"robots.count": [4, 5], "formation.positions": [square]}))
    assert info.value.field == "formation.positions"
    assert "robots.count = 5" in info.value.source and "expected 5 positions" in str(info.value)


def test_a_value_wrong_on_its_own_is_named_as_such_among_other_fields():
    with pytest.raises(SweepError) as info:
        parse_sweep(sweep({"controller.coupling.kind": "graph"},
                          grid={"robots.count": [4, 6],
                                "controller.coupling.weight": [0.3, -1.0]}))
    assert info.value.field == "controller.coupling.weight"
    assert info.value.source == "sweep value controller.coupling.weight = -1.0"


def test_a_graph_setting_without_a_graph_coupling_is_refused_not_ignored():
    # without kind = "graph" the weight would not be used and the rows would repeat
    with pytest.raises(SweepError) as info:
        parse_sweep(sweep(SIX, {"controller.coupling.weight": [0.0, 0.3]}))
    assert info.value.field == "controller.coupling.weight"
    assert "only used with kind = 'graph'" in str(info.value)


def test_a_field_that_changes_nothing_is_noted(tmp_path):
    # a 3-robot base keeps the trajectory's triangle: the radius is not used
    (note,) = parse_sweep(sweep(grid={"formation.radius": [0.5, 0.7]})).notes
    assert note.startswith("formation.radius:") and "set formation.shape" in note
    # the CLI prints the note before it runs
    path = write(tmp_path, 'name = "w"\nbase = "s1"\n[overrides]\nduration = 3.0\n'
                 '[grid]\n"formation.radius" = [0.5, 0.7]\n')
    assert "note: formation.radius" in describe(load_sweep(path))
    rc, out, err = cli("sweep", path, "--out", tmp_path / "out", "--workers", "1",
                       "--no-progress")
    assert rc == 0, err
    assert "note: formation.radius: its values give identical runs" in out
    table = pd.read_parquet(tmp_path / "out" / "results.parquet")
    assert table.tracking_iae.nunique() == 1  # what the note warned about
