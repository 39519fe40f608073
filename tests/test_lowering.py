"""A sweep's runs lowered to engine arrays by columns (:mod:`clustersync.lowering`).

The reference is the per-run path: each run's scenario built and validated by
``clustersync.sweep._apply`` and lowered by :func:`clustersync.batch.compile_batch`, one
batch per batch key (what ``run_chunk`` did before, and still does with
``CLUSTERSYNC_SWEEP_LOWERING=per-run``). Seeded random sweeps mix column fields (gains,
sensing, actuation, disturbances, safety) with structural ones (robot count, duration,
trajectory, start, coupling, rate) on bases of 2, 3 and 4 robots; their arrays must equal
the reference bit for bit, the checks must never pass a run the scenario refuses, and every
refused sweep must fail with the reference's message.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import clustersync.sim
from clustersync.batch import compile_batch
from clustersync.controllers import ControllerParams
from clustersync.lowering import (
    SweepLowering,
    batch_key,
    column_path,
    split_fields,
)
from clustersync.scenario import ScenarioError, load_scenario, with_overrides
from clustersync.sweep import SweepError, _apply, _materialize, parse_sweep, run_chunk

# bases: (shipped scenario, overrides); 2, 3 and 4 robots, every disturbance type, the
# filter on with an obstacle and the cluster policy (its trajectory reads the lookahead)
BASES = {
    "paper": ("paper", {"duration": 20.0, "disturbances.0.time": 5.0,
                        "sensing.position_noise": 0.002}),
    "square4-auto": ("square4", {"duration": 20.0, "controller.coupling.kind": "auto"}),
    "pair": ("pair", {"duration": 20.0}),
    "dists": ("s1", {"duration": 20.0, "disturbances": [
        {"type": "block", "robot": 1, "start": 2.0, "end": 4.0},
        {"type": "slip", "robot": 2, "start": 3.0, "end": 6.0, "wheel": "right",
         "factor": 0.3},
        {"type": "velocity", "robot": 3, "start": 1.0, "end": 9.0, "vx": 0.05}]}),
    "safe": ("s1", {"duration": 20.0, "safety.enabled": True}),
    "safe-obstacle": ("s1", {"duration": 20.0, "safety.enabled": True,
                             "safety.cluster.enabled": True,
                             "obstacles": [{"type": "circle", "center": [0.0, 0.9],
                                            "radius": 0.1}]}),
    "graph4": ("square4", {"duration": 20.0, "controller.coupling.kind": "graph",
                           "controller.coupling.weight": 0.2}),
}

# column fields: value makers (rng, base) -> value; some values are refused on purpose
COLUMN = {
    "controller.k": lambda g, b: g.choice([g.uniform(0.2, 4.0), 2, 0.0, 1500.0],
                                          p=[.8, .1, .05, .05]).item(),
    "controller.mu": lambda g, b: float(g.uniform(0.5, 1.5)),
    "controller.mu_bar": lambda g, b: float(g.choice([g.uniform(-0.5, 0.5), 150.0],
                                                     p=[.95, .05])),
    "controller.beta_g": lambda g, b: float(g.uniform(0.5, 1.5)),
    "controller.beta_bar": lambda g, b: float(g.uniform(-0.5, 0.5)),
    "controller.k_q": lambda g, b: (float(g.uniform(0.5, 3)) if g.random() < 0.5 else
                                    [float(x) for x in g.uniform(0.5, 3, b.robots.count
                                                                 + (g.random() < 0.1))]),
    "controller.K": lambda g, b: (float(g.uniform(0.1, 1)) if g.random() < 0.5 else
                                  [float(x) for x in g.uniform(0.1, 1, 2 * b.robots.count)]),
    "controller.ref_speed_fraction": lambda g, b: float(g.choice([0.3, 0.7, 1.0, 1.5])),
    "controller.v_min": lambda g, b: float(g.uniform(1e-3, 0.05)),
    "controller.omega_filter_tau": lambda g, b: float(g.choice([0.0, g.uniform(0.01, 2)])),
    "controller.reference_leash": lambda g, b: float(g.choice([0.0, 0.3, 1.0])),
    "controller.mode": lambda g, b: str(g.choice(["A", "B", "C", "classic", "D"],
                                                 p=[.3, .3, .2, .15, .05])),
    "controller.saturation": lambda g, b: str(g.choice(["curvature", "clip", "none"])),
    "controller.L": lambda g, b: float(g.choice([1.5, 2.5])),
    "sensing.position_noise": lambda g, b: float(g.choice([0.0, 0.003])),
    "sensing.heading_noise": lambda g, b: float(g.choice([0.0, 0.01])),
    "sensing.latency": lambda g, b: float(g.choice([0.0, 0.01, 0.05])),
    "sensing.capture_rate_hz": lambda g, b: float(g.choice([20.0, 50.0, 120.0])),
    "sensing.dropout": lambda g, b: float(g.choice([0.0, 0.1, 1.0])),
    "actuation.limits": lambda g, b: bool(g.random() < 0.5),
    "actuation.motor_lag": lambda g, b: float(g.choice([0.0, 0.05])),
    "actuation.command_delay": lambda g, b: float(g.choice([0.0, 0.02, 0.04, 0.03])),
    "safety.gamma": lambda g, b: float(g.choice([1.0, 10.0, 80.0])),
    "safety.stall_time": lambda g, b: float(g.choice([1.0, 3.0])),
    "safety.lookahead": lambda g, b: float(g.choice([0.02, 0.1])),
    "safety.margin": lambda g, b: float(g.choice([0.0, 0.1])),
    "safety.robot_radius": lambda g, b: float(g.choice([0.1, 0.2])),
    "disturbances.0.time": lambda g, b: float(g.uniform(0.0, 25.0)),
    "disturbances.0.dx": lambda g, b: float(g.uniform(-0.3, 0.3)),
    "disturbances.0.robot": lambda g, b: int(g.choice([1, 2, 3, 4])),
    "disturbances.0.start": lambda g, b: float(g.uniform(0.0, 5.0)),
    "disturbances.0.end": lambda g, b: float(g.uniform(3.0, 22.0)),
    "disturbances.1.wheel": lambda g, b: str(g.choice(["left", "right"])),
    "disturbances.1.factor": lambda g, b: float(g.uniform(0.0, 2.0)),
    "disturbances.2.vx": lambda g, b: float(g.uniform(-0.1, 0.1)),
    "disturbances.2.omega": lambda g, b: float(g.uniform(-0.5, 0.5)),
}

STRUCTURAL = {
    "robots.count": lambda g, b: int(g.choice([b.robots.count, 4])),
    "duration": lambda g, b: float(g.choice([15.0, 20.0])),
    "trajectory.preset": lambda g, b: str(g.choice(["S1", "S2"])),
    "robots.initial_offset.1.0": lambda g, b: float(g.choice([-0.15, 0.1])),
    "controller.coupling.kind": lambda g, b: str(g.choice(["auto", "paper"])),
    "safety.enabled": lambda g, b: bool(g.random() < 0.5),
    "controller.rate_hz": lambda g, b: float(g.choice([50.0, 100.0])),
}


def make_base(name: str):
    shipped, over = BASES[name]
    return with_overrides(load_scenario(shipped), {**over, "name": name})


def builder(base, fields):
    data0 = _materialize(base, fields)

    def build(over, seed, name):
        return _apply(base, data0, over, seed, base.name if name is None else name)

    return build


def random_sweep(g: np.random.Generator, base, structural: bool = True):
    """Fields (1–4 column, 0–2 structural) and 12 points of random values."""
    cols = list(g.choice(sorted(COLUMN), size=int(g.integers(1, 5)), replace=False))
    strs = (list(g.choice(sorted(STRUCTURAL), size=int(g.integers(0, 3)), replace=False))
            if structural else [])
    fields = tuple(str(f) for f in [*cols, *strs])
    makers = {**COLUMN, **STRUCTURAL}
    points = [tuple(makers[f](g, base) for f in fields) for _ in range(12)]
    return fields, points


def per_run(build, fields, points, seeds, names):
    """The reference: scenarios of the valid runs and compile_batch per batch key."""
    scen, valid = {}, []
    for j, p in enumerate(points):
        try:
            scen[j] = build(dict(zip(fields, p, strict=True)), seeds[j], names[j])
            valid.append(j)
        except ScenarioError:
            pass
    groups: dict = {}
    for j in valid:
        if scen[j].plant == "kinematic":
            groups.setdefault(batch_key(scen[j]), []).append(j)
    return valid, [(idx, compile_batch([scen[j] for j in idx])) for idx in groups.values()]


def same_array(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def assert_same_batch(got, want) -> None:
    for f in want.__dataclass_fields__:
        x, y = getattr(got, f), getattr(want, f)
        if f == "scenarios":
            assert len(x) == len(y) and list(x) == list(y)
        elif f == "params":
            assert isinstance(x, ControllerParams)
            for g in ControllerParams._fields:
                u, v = getattr(x, g), getattr(y, g)
                assert type(u) is type(v) and same_array(u, v), (g, u, v)
        else:
            assert type(x) is type(y) and same_array(x, y), (f, x, y)


# ---------------------------------------------------------------------------------------
# which fields are columns


def test_fields_split_into_columns_and_structure():
    assert column_path("controller.mu_bar") == ("controller", None, "mu_bar")
    assert column_path("disturbances.3.time") == ("disturbances", 3, "time")
    for path in ("controller.rate_hz", "controller.coupling.weight", "robots.count",
                 "disturbances.01.time", "disturbances.0.type", "safety.enabled",
                 "duration", "sensing", "controller.k.0"):
        assert column_path(path) is None, path
    # a column under (or over) another varied field is applied in order: structural
    assert split_fields(("controller.k", "disturbances.0.time", "disturbances.0",
                         "robots.count")) == (("controller.k",),
                                              ("disturbances.0.time", "disturbances.0",
                                               "robots.count"))


# ---------------------------------------------------------------------------------------
# bit for bit with the per-run path


# the obstacle base plans its trajectory in every build (30 ms): tested on its own below
@pytest.mark.parametrize("base_name", sorted(set(BASES) - {"safe-obstacle"}))
def test_random_sweeps_lower_bit_for_bit(base_name):
    base = make_base(base_name)
    g = np.random.default_rng(sum(map(ord, base_name)))
    lowered_rows = 0
    for _ in range(6):
        fields, points = random_sweep(g, base)
        build = builder(base, fields)
        seeds = [base.seed + j % 3 for j in range(len(points))]
        names = [f"{base.name}-run{j}" for j in range(len(points))]
        valid, want = per_run(build, fields, points, seeds, names)
        low = SweepLowering(fields, build)
        ok = low.check(points)
        assert set(np.flatnonzero(ok).tolist()) <= set(valid), (fields, points)  # never a bad run
        pts = [points[j] for j in valid]
        got = low.lower(pts, [seeds[j] for j in valid], [names[j] for j in valid])
        assert [valid[int(j)] for r, _ in got.batches for j in r] == [j for i, _ in want
                                                                     for j in i]
        for (rows, b), (idx, ref) in zip(got.batches, want, strict=True):
            assert [valid[int(j)] for j in rows] == idx
            assert_same_batch(b, ref)
        lowered_rows += len(pts) - got.fallback
    assert lowered_rows > 0  # the columns did the lowering, not only the fallback


def _base_for(path: str) -> str:
    if path.startswith("disturbances.0.") and path.rsplit(".", 1)[1] in ("start", "end"):
        return "dists"
    if path.startswith(("disturbances.1", "disturbances.2")):
        return "dists"
    return "safe" if path.startswith("safety") else "paper"


#: Values every number field refuses, and per field a few more near its rules.
REFUSED = [-1e9, 1e9, math.nan, math.inf, -math.inf, "x", True, [1.0], {"a": 1}, 10**20]
REFUSED_BY = {
    "controller.k": [0.0, 1000.0 + 1e-9, 1000.0], "controller.k_q": [[1.0, 2.0], [], 0.0],
    "controller.K": [[0.3] * 5, 100.5], "controller.mode": ["a", ""],
    "actuation.command_delay": [0.019, 0.02 + 1e-9, 4.98, 5.0],
    "safety.gamma": [50.0, 50.0 + 1e-8, 100.0], "safety.robot_radius": [0.15, 0.16, 1.0],
    "disturbances.0.robot": [0, -1, 3, 4, 2.0], "disturbances.0.time": [20.0, 20.0001],
    "disturbances.0.start": [2.0 - 1e-12, 3.9, 4.0, 4.1],
    "disturbances.0.end": [2.0, 2.0 + 1e-12, 20.0, 20.5], "disturbances.1.wheel": ["up"],
    "sensing.capture_rate_hz": [0.5, 1.0, 1e4, 1e4 + 1], "sensing.dropout": [1.0, 0.999],
}


@pytest.mark.parametrize("path", sorted(COLUMN))
def test_checks_pass_exactly_what_the_scenario_accepts(path):
    # alone on a base where the field applies: the vectorised check agrees with building
    # the scenario on every value (None aside: it means "the default", left to the build)
    base = make_base(_base_for(path))
    build = builder(base, (path,))
    g = np.random.default_rng(3)
    values = [COLUMN[path](g, base) for _ in range(20)] + REFUSED + REFUSED_BY.get(path, [])
    accepted = []
    for v in values:
        try:
            build({path: v}, None, None)
            accepted.append(True)
        except ScenarioError:
            accepted.append(False)
    ok = SweepLowering((path,), build).check_alone(path, values)
    assert ok.tolist() == accepted, [(v, a) for v, a, b in zip(values, accepted, ok,
                                                               strict=True) if a != b]
    assert not all(accepted) and any(accepted)


def test_lookahead_with_the_cluster_policy_is_lowered_run_by_run():
    # the policy plans the trajectory with the lookahead and margin: not columns there
    base = make_base("safe-obstacle")
    fields = ("safety.lookahead", "safety.gamma")
    build = builder(base, fields)
    points = [(0.05, 2.0), (0.1, 2.0), (0.05, 10.0)]
    low = SweepLowering(fields, build)
    assert not low.check(points).any()
    seeds, names = [0, 0, 0], ["a", "b", "c"]
    got = low.lower(points, seeds, names)
    assert got.fallback == 3
    (_, b), = got.batches
    (_, want), = per_run(build, fields, points, seeds, names)[1]
    assert_same_batch(b, want)
    assert not np.array_equal(b.coeffs[0], b.coeffs[1])  # the lookahead moved the plan
    # the gamma alone is a column there
    low = SweepLowering(("safety.gamma",), build)
    assert low.lower([(2.0,), (10.0,)], [0, 0], ["a", "b"]).fallback == 0


@pytest.mark.slow  # ~1 s: out of the edit-test loop
def test_every_column_field_alone_is_lowered_without_fallback():
    # one valid value of each column field on a base where it applies: the checks pass it
    # (the fast path is not silently the per-run path) and the arrays equal the reference
    for path, maker in COLUMN.items():
        base = make_base("dists" if path.startswith("disturbances") and path != (
            "disturbances.0.time") and not path.endswith(".dx") else
            "safe" if path.startswith("safety") else "paper")
        g = np.random.default_rng(7)
        build = builder(base, (path,))
        points = []
        while len(points) < 4:
            v = maker(g, base)
            try:
                build({path: v}, None, None)
            except ScenarioError:
                continue
            points.append((v,))
        low = SweepLowering((path,), build)
        assert low.check(points).all(), path
        seeds = [base.seed + j for j in range(4)]
        names = [f"r{j}" for j in range(4)]
        got = low.lower(points, seeds, names)
        assert got.fallback == 0, path
        (_, want), = per_run(build, (path,), points, seeds, names)[1]
        (_, b), = got.batches
        assert_same_batch(b, want)


def test_a_template_the_scenario_refuses_falls_back_run_by_run():
    # k_q has 3 entries: the 4-robot template is refused, but k_q = 1.2 fits it
    base = make_base("paper")
    fields = ("robots.count", "controller.k_q")
    build = builder(base, fields)
    points = [(3, [1.0, 2.0, 1.5]), (4, 1.2), (3, 1.2), (4, [1.0, 1.0, 1.0, 1.0])]
    seeds, names = [0, 0, 1, 1], ["a", "b", "c", "d"]
    low = SweepLowering(fields, build)
    got = low.lower(points, seeds, names)
    assert got.fallback == 0  # the refused template is the base with count 4 and 3 k_q
    valid, want = per_run(build, fields, points, seeds, names)
    assert valid == [0, 1, 2, 3]
    for (rows, b), (idx, ref) in zip(got.batches, want, strict=True):
        assert rows.tolist() == idx
        assert_same_batch(b, ref)


# ---------------------------------------------------------------------------------------
# sweeps: the same specs, errors and rows as the per-run path


def _parse(data, monkeypatch, per_run_path: bool):
    monkeypatch.setenv("CLUSTERSYNC_SWEEP_LOWERING", "per-run" if per_run_path else "")
    try:
        return parse_sweep(data), None
    except SweepError as exc:
        return None, exc


def _sweep_data(base_name: str, grid: dict, random: dict | None = None) -> dict:
    shipped, over = BASES[base_name]
    return {"name": "t", "base": shipped, "overrides": over, "grid": grid,
            **({"random": random} if random else {})}


@pytest.mark.parametrize("grid, random", [
    ({"controller.k": [1.0, 0.0]}, None),
    ({"controller.k": [1.0, "fast"]}, None),
    ({"controller.k": [1.0, True]}, None),
    ({"controller.k": [1.0, math.nan]}, None),
    ({"controller.k": [1.0, math.inf]}, None),
    ({"controller.k": [1.0, 10**400]}, None),
    ({"controller.mu_bar": [-0.3, 101.0], "controller.k": [1.0, 2.0]}, None),
    ({"controller.k_q": [1.5, [1.0, 2.0]], "sensing.latency": [0.0, 0.01]}, None),
    ({"controller.K": [[0.3] * 5], "controller.k": [1.0]}, None),
    ({"controller.mode": ["A", "Z"], "controller.k": [1.0, 2.0]}, None),
    ({"actuation.command_delay": [0.02, 0.03], "controller.k": [1.0, 2.0]}, None),
    ({"actuation.command_delay": [0.01, 0.02], "controller.rate_hz": [50.0, 100.0]}, None),
    ({"duration": [10.0, 20.0], "disturbances.0.time": [5.0, 15.0]}, None),
    ({"disturbances.0.robot": [2, 4], "sensing.dropout": [0.0, 0.1]}, None),
    ({"disturbances.0.robot": [2, 3], "robots.count": [3, 2]}, None),
    ({"disturbances.3.time": [1.0], "controller.k": [1.0, 2.0]}, None),
    ({"controller.k": [1.0, 2.0]}, {"samples": 3, "seed": 1,
                                     "sensing.position_noise": {"uniform": [-0.01, 0.01]}}),
    ({"robots.count": [3, 4], "controller.k_q": [[1.0, 1.0, 1.0], [1.0] * 4]}, None),
    ({"controller.mu_bar": [-0.3, 0.2], "controller.beta_bar": [-0.3, 0.0]}, None),
])
def test_refused_sweeps_say_what_the_per_run_path_says(grid, random, monkeypatch):
    data = _sweep_data("paper", grid, random)
    fast, fast_err = _parse(data, monkeypatch, False)
    ref, ref_err = _parse(data, monkeypatch, True)
    assert (fast_err is None) == (ref_err is None)
    if ref_err is not None:
        assert str(fast_err) == str(ref_err)
        assert (fast_err.field, fast_err.source) == (ref_err.field, ref_err.source)
    else:
        assert (fast.text, fast.points, fast.notes) == (ref.text, ref.points, ref.notes)


def test_safety_rules_are_those_of_the_scenario(monkeypatch):
    # gamma * dt <= 1 with the filter on; bodies that overlap at the start
    for grid in ({"safety.gamma": [2.0, 60.0], "sensing.latency": [0.0, 0.01]},
                 {"safety.gamma": [2.0, 60.0], "controller.rate_hz": [50.0, 100.0]},
                 {"safety.robot_radius": [0.1, 0.5], "controller.k": [1.0]}):
        data = _sweep_data("safe", grid)
        _, fast_err = _parse(data, monkeypatch, False)
        _, ref_err = _parse(data, monkeypatch, True)
        assert fast_err is not None and str(fast_err) == str(ref_err), grid


@pytest.mark.slow  # ~1 s: out of the edit-test loop
def test_random_refusals_match_the_per_run_path(monkeypatch):
    g = np.random.default_rng(12)
    for base_name in ("paper", "dists", "square4-auto"):
        base = make_base(base_name)
        for _ in range(5):
            fields, points = random_sweep(g, base)
            grid = {f: list(dict.fromkeys(json.dumps(p[i]) for p in points))
                    for i, f in enumerate(fields)}
            grid = {f: [json.loads(v) for v in vals][:3] for f, vals in grid.items()}
            data = _sweep_data(base_name, grid)
            fast, fast_err = _parse(data, monkeypatch, False)
            ref, ref_err = _parse(data, monkeypatch, True)
            assert str(fast_err) == str(ref_err), (base_name, grid)
            if ref is not None:
                assert (fast.text, fast.notes) == (ref.text, ref.notes)


def test_rows_equal_the_per_run_path(monkeypatch):
    data = {"name": "rows", "base": "paper", "seeds": 2, "chunk_size": 5,
            "overrides": {"duration": 2.0, "disturbances.0.time": 1.0,
                          "sensing.position_noise": 0.003, "sensing.dropout": 0.1},
            "grid": {"controller.mu_bar": [-0.3, 0.1], "robots.count": [3, 4],
                     "disturbances.0.dx": [0.1, -0.2]},
            "random": {"samples": 1, "seed": 3,
                       "sensing.latency": {"choice": [0.0, 0.02]}}}
    spec = parse_sweep(data)
    calls = []
    real = clustersync.sim.batch_accumulators

    def spy(batch, **kwargs):  # every lowered batch of a chunk runs through it
        calls.append(len(batch.scenarios))
        return real(batch, **kwargs)

    monkeypatch.setattr(clustersync.sim, "batch_accumulators", spy)
    for chunk in range(spec.n_chunks):
        monkeypatch.setenv("CLUSTERSYNC_SWEEP_LOWERING", "")
        fast = run_chunk(spec, chunk)
        monkeypatch.setenv("CLUSTERSYNC_SWEEP_LOWERING", "per-run")
        ref = run_chunk(spec, chunk)
        assert list(fast) == list(ref)
        for k in ref:
            assert all(a == b or (a != a and b != b) for a, b in
                       zip(fast[k], ref[k], strict=True)), k
    # the lowered batches ran (one per robot count of a chunk), never more than a chunk
    assert calls and max(calls) <= spec.chunk_size and sum(calls) == spec.n_runs


def test_lowered_scenarios_are_the_runs_scenarios():
    base = make_base("paper")
    fields = ("controller.k", "sensing.latency")
    build = builder(base, fields)
    points = [(1.0, 0.0), (2.0, 0.01)]
    got = SweepLowering(fields, build).lower(points, [4, 5], ["x-run0", "x-run1"])
    (_, b), = got.batches
    assert len(b.scenarios) == 2 and "built when read" in repr(b.scenarios)
    want = [build({"controller.k": 1.0, "sensing.latency": 0.0}, 4, "x-run0"),
            build({"controller.k": 2.0, "sensing.latency": 0.01}, 5, "x-run1")]
    assert list(b.scenarios) == want and b.scenarios[-1] == want[1]
    assert b.scenarios[0:2] == tuple(want)
    assert [s.seed for s in b.scenarios] == [4, 5]


def test_filter_time_constants_use_the_scalar_exponential():
    # 1 − exp(−dt/τ) as stack_params computes it (math.exp; NumPy's differs in the last
    # bit for a few percent of τ)
    base = make_base("paper")
    fields = ("controller.omega_filter_tau",)
    build = builder(base, fields)
    points = [(float(t),) for t in np.random.default_rng(5).uniform(0.01, 5.0, 60)]
    seeds, names = [0] * 60, [f"r{j}" for j in range(60)]
    got = SweepLowering(fields, build).lower(points, seeds, names)
    assert got.fallback == 0
    (_, want), = per_run(build, fields, points, seeds, names)[1]
    assert_same_batch(got.batches[0][1], want)


def test_robot_radius_beside_an_obstacle_is_checked_by_the_scenario(monkeypatch):
    # the start clearance to an obstacle reads the radius: 0.3 m touches the circle
    shipped, over = "s1", {"duration": 20.0, "safety.enabled": True,
                           "obstacles": [{"type": "circle", "center": [0.9, 0.9],
                                          "radius": 0.2}]}
    base = with_overrides(load_scenario(shipped), over)
    fields = ("safety.robot_radius", "controller.k")
    build = builder(base, fields)
    low = SweepLowering(fields, build)
    assert not low.check([(0.1, 1.0), (0.3, 1.0)]).any()
    data = {"name": "t", "base": shipped, "overrides": over,
            "grid": {"safety.robot_radius": [0.1, 0.3], "controller.k": [1.0, 2.0]}}
    _, fast_err = _parse(data, monkeypatch, False)
    _, ref_err = _parse(data, monkeypatch, True)
    assert fast_err is not None and str(fast_err) == str(ref_err)
    assert "obstacles.0" in str(fast_err) and "radius 0.3" in str(fast_err)


def test_a_seed_beyond_the_range_fails_as_in_the_per_run_path(monkeypatch):
    data = {"name": "t", "base": "s1", "seeds": 2,
            "overrides": {"duration": 2.0, "seed": 2**63 - 1},
            "grid": {"controller.k": [1.0]}}
    spec = parse_sweep(data)
    errors = []
    for path in ("", "per-run"):
        monkeypatch.setenv("CLUSTERSYNC_SWEEP_LOWERING", path)
        with pytest.raises(SweepError) as info:
            run_chunk(spec, 0)
        errors.append(str(info.value))
    assert errors[0] == errors[1] and "seed" in errors[0]


def test_batch_sizes_come_from_every_run():
    # the longest latency, the slowest capture, a motor lag and the longest delay in four
    # different runs, of two trajectories (5 and 2 coefficient columns) and 0 or 1
    # obstacles: the history, delay ring and padding are those of the whole batch
    base = make_base("paper")
    wall = [{"type": "wall", "point": [0.0, -3.0], "normal": [0.0, 1.0]}]
    fields = ("sensing.latency", "sensing.capture_rate_hz", "actuation.motor_lag",
              "actuation.command_delay", "trajectory.preset", "obstacles")
    build = builder(base, fields)
    points = [(0.07, 50.0, 0.0, 0.0, "S1", []), (0.0, 7.0, 0.0, 0.02, "S5", wall),
              (0.0, 50.0, 0.03, 0.0, "S1", wall), (0.01, 100.0, 0.0, 0.1, "S5", [])]
    seeds, names = [1, 2, 3, 4], ["a", "b", "c", "d"]
    got = SweepLowering(fields, build).lower(points, seeds, names)
    assert got.fallback == 0
    (_, want), = per_run(build, fields, points, seeds, names)[1]
    (_, b), = got.batches
    assert_same_batch(b, want)
    # each maximum alone would give a shorter history
    alone = [compile_batch([build(dict(zip(fields, p, strict=True)), None, None)]).history_len
             for p in points]
    # the 0.1 s delay needs 6 command slots, rounded up to a power of two (ring_size)
    assert b.history_len > max(alone) and b.ring_len == 8
    assert b.coeffs.shape[2] == 5 and b.obstacles.shape[1] == 1


def test_one_scenario_object_is_lowered_once_and_gives_the_same_runs(monkeypatch):
    """compile_batch lowers each distinct scenario object once and repeats its rows: a batch
    [a, b, a, a] over seeds is bit for bit the batch of four separate objects."""
    from dataclasses import replace

    from clustersync import batch as cb
    from clustersync.sim import simulate

    from conftest import results_equal, sc

    a = sc("s1", duration=2.0, sensing__position_noise=0.002)
    b = sc("s3", duration=2.0, controller__mode="B")
    seeds = [3, 4, 5, 6]
    shared = [a, b, a, a]
    apart = [replace(a, name="a0"), replace(b), replace(a, name="a1"), replace(a, name="a2")]
    calls = []
    real = type(a).initial_poses
    monkeypatch.setattr(type(a), "initial_poses", lambda self: calls.append(self) or real(self))
    one = cb.compile_batch(shared, seeds)
    assert len(calls) == 2  # a and b, once each
    four = cb.compile_batch(apart, seeds)
    assert len(calls) == 6
    for f in ("n_sub", "coeffs", "plant", "sensing", "dists", "delay", "keys", "initial_poses",
              "safety", "obstacles"):
        assert np.array_equal(getattr(one, f), getattr(four, f)), f
    for f in one.params._fields:
        assert np.array_equal(getattr(one.params, f), getattr(four.params, f)), f
    assert [s.seed for s in one.scenarios] == seeds
    r1 = simulate(shared, seeds, progress=False)
    r4 = simulate(apart, seeds, progress=False)
    assert results_equal(r1, r4)
    assert not np.array_equal(r1.poses[0], r1.poses[2])  # the seeds (noise) differ


def test_a_batch_that_repeats_scenario_objects_in_any_order_lowers_each_run_alone():
    """compile_batch lowers each distinct object once and repeats its rows: every run's rows,
    its seed and its key are those of the run lowered alone, whatever the order of the
    objects (their ids sort differently from their first runs)."""
    base = with_overrides(load_scenario("s1"), {"duration": 2.0})
    b = with_overrides(base, {"controller.mode": "B", "seed": 3})
    c = with_overrides(base, {"sensing.position_noise": 0.002, "seed": 9})
    for runs in ([b, base, b, c, base, c, c], sorted([b, base, c], key=id, reverse=True)):
        _assert_runs_lowered_alone(runs)


def _assert_runs_lowered_alone(runs):
    batch = compile_batch(runs)
    for r, s in enumerate(runs):
        alone = compile_batch([s])
        assert batch.scenarios[r] is s
        for f in ("seeds", "n_sub", "coeffs", "plant", "sensing", "dists", "delay", "keys",
                  "initial_poses", "safety", "obstacles"):
            np.testing.assert_array_equal(getattr(batch, f)[r], getattr(alone, f)[0], err_msg=f)
        for f in ControllerParams._fields:
            got, want = getattr(batch.params, f), getattr(alone.params, f)
            if isinstance(got, np.ndarray):
                np.testing.assert_array_equal(got[r], want[0], err_msg=f)
