"""Parameter sweeps: a base scenario × a grid and/or random samples × N seeds.

A sweep file (TOML)::

    name = "coupling"                 # output folder name
    base = "s1"                       # shipped scenario name, or a path relative to this file
    seeds = 2                         # seeds per point: base seed + 0 .. seeds − 1
    chunk_size = 250                  # runs per chunk (unit of work, of resumption, of memory)

    [overrides]                       # applied to the base first
    duration = 120.0

    [grid]                            # cartesian product; a list, or {start, stop, num}
    "controller.mu_bar" = [-0.4, -0.2, 0.0]
    "controller.beta_bar" = { start = -0.4, stop = 0.4, num = 9 }

    [random]                          # random points (numpy Generator seeded by `seed`)
    samples = 20
    seed = 1
    "sensing.position_noise" = { uniform = [0.0, 0.005] }
    "disturbances.0.time" = { uniform = [30.0, 90.0] }

    [summary]                         # figures
    heatmap = { x = "controller.mu_bar", y = "controller.beta_bar", metric = "shape_iae" }
    distributions = ["tracking_final", "shape_iae"]

Points are the grid's product (one empty point without a grid) × the random samples (one
without). Any scenario field can be varied by its dotted path (``robots.initial_offset.1.0``
moves robot 2's start in x), the formation's size, shape and coupling among them::

    [grid]
    "robots.count" = [3, 6, 10]            # one engine batch per count (batch_key)
    "formation.radius" = [0.6, 0.9]        # also spacing, shape, half_angle, columns
    "controller.coupling.weight" = [0.0, 0.3]   # with controller.coupling.kind = "graph"

Every distinct value, then every point, is validated against the scenario schema before
anything runs, so a bad field fails in a second, naming the varied field and its value
(``formation.radius = 0.1`` that brings robots closer than 0.3 m), or the whole point when
only the combination is wrong. A varied field whose values give identical runs of the base
(a formation parameter on the 3-robot triangle without ``formation.shape``) is reported in
:attr:`SweepSpec.notes`.

Fields whose whole effect is a column of the engine's arrays (gains, sensing, actuation,
disturbance times and sizes, safety parameters: :mod:`clustersync.lowering`) are checked as
arrays, and a chunk's runs are lowered to the engine's arrays at once, over one validated
scenario per combination of the other (structural) fields; the rows, and every error, are
those of building each run's scenario, which ``CLUSTERSYNC_SWEEP_LOWERING=per-run`` in the
environment restores (the reference of the tests and benchmarks).

Runs are simulated in chunks with metrics only (no trajectories), so memory is bounded by
the chunk size. Each finished chunk is written to ``chunks/chunk-NNNNNN.parquet`` at once;
rerunning the same sweep skips chunks already on disk, so a killed sweep loses at most the
chunks in flight. ``results.parquet`` holds one row per run: the varied values, the seed,
every metric of :mod:`clustersync.metrics` (``diverged`` and ``converged`` among them).

The counter-based noise of the engine makes a run depend only on its scenario and seed, so
the same rows come out whichever executor (in-process, local threads, Dask) ran them.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .batch import batch_key
from .metrics import FLAGS, MetricsTable, finalize_columns, metric_names
from .scenario import Scenario, ScenarioError, load_scenario, scenario_to_dict

_TOP_KEYS = ("name", "base", "seeds", "chunk_size", "overrides", "grid", "random", "summary")


class SweepError(ScenarioError):
    """A sweep file is invalid; the message names the field (a ``ClusterSyncError``)."""


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep.

    Attributes
    ----------
    name : str
        Output folder name.
    base : Scenario
        The base scenario with ``[overrides]`` applied.
    fields : tuple of str
        The varied dotted paths (grid fields, then random fields).
    points : tuple of tuple
        One tuple of values (in ``fields`` order) per point.
    seeds : int
        Seeds per point.
    chunk_size : int
        Runs per chunk.
    heatmap : dict or None
        ``{"x", "y", "metric"}`` of the heatmap figure.
    distributions : tuple of str
        Metrics whose distributions are drawn.
    text : str
        Canonical JSON of the sweep (its fingerprint decides whether chunks on disk belong
        to it).
    json_fields : tuple of str
        Fields with list or table values, stored as JSON text in the results.
    notes : tuple of str
        Warnings found while validating: a varied field whose values give identical runs of
        the base scenario (e.g. a formation parameter on the 3-robot triangle without
        ``formation.shape``); :func:`describe` prints them.
    """

    name: str
    base: Scenario
    fields: tuple[str, ...]
    points: tuple[tuple[Any, ...], ...]
    seeds: int
    chunk_size: int
    heatmap: dict | None
    distributions: tuple[str, ...]
    text: str
    json_fields: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()

    @property
    def n_runs(self) -> int:
        """Total runs: points × seeds."""
        return len(self.points) * self.seeds

    @property
    def n_chunks(self) -> int:
        """Number of chunks."""
        return math.ceil(self.n_runs / self.chunk_size)

    @property
    def fingerprint(self) -> str:
        """SHA-256 of :attr:`text` (first 16 hex digits)."""
        return hashlib.sha256(self.text.encode()).hexdigest()[:16]

    def run_overrides(self, run: int) -> tuple[dict[str, Any], int]:
        """The overrides and seed of global run index ``run``.

        Parameters
        ----------
        run : int
            0 ≤ run < n_runs; run = point · seeds + seed offset.

        Returns
        -------
        dict, int
        """
        point, k = divmod(run, self.seeds)
        return dict(zip(self.fields, self.points[point], strict=True)), self.base.seed + k


def _err(field: str, detail: str, source: str) -> SweepError:
    return SweepError(detail, field, source)


def _axis(field: str, spec: Any, source: str) -> list[Any]:
    if isinstance(spec, list):
        values = spec
    elif isinstance(spec, dict):
        unknown = set(spec) - {"start", "stop", "num"}
        if unknown or not {"start", "stop", "num"} <= set(spec):
            raise _err(f"grid.{field}", "expected a list of values or a table "
                       "{start, stop, num}", source)
        num = spec["num"]
        if not isinstance(num, int) or isinstance(num, bool) or num < 1:
            raise _err(f"grid.{field}.num", f"expected an integer >= 1, got {num!r}", source)
        try:
            values = [float(x) for x in np.linspace(float(spec["start"]), float(spec["stop"]),
                                                    num)]
        except (TypeError, ValueError):
            raise _err(f"grid.{field}", "start and stop must be numbers", source) from None
    else:
        raise _err(f"grid.{field}", f"expected a list of values or {{start, stop, num}}, got "
                   f"{spec!r}", source)
    if not values:
        raise _err(f"grid.{field}", "empty grid: give at least one value", source)
    return values


def _sampler(field: str, spec: Any, source: str) -> Callable[[np.random.Generator, int], list]:
    if not isinstance(spec, dict) or len(spec) != 1:
        raise _err(f"random.{field}", "expected one distribution: { uniform = [lo, hi] }, "
                   "{ normal = [mean, std] } or { choice = [v1, v2, ...] }", source)
    (kind, args), = spec.items()
    if kind in ("uniform", "normal"):
        if (not isinstance(args, list) or len(args) != 2
                or not all(isinstance(a, (int, float)) and not isinstance(a, bool)
                           for a in args) or not all(math.isfinite(a) for a in args)):
            raise _err(f"random.{field}.{kind}", f"expected two finite numbers, got {args!r}",
                       source)
        a, b = float(args[0]), float(args[1])
        if kind == "uniform" and not a < b:
            raise _err(f"random.{field}.uniform", f"expected lo < hi, got {args!r}", source)
        if kind == "normal" and not b > 0:
            raise _err(f"random.{field}.normal", f"expected std > 0, got {b!r}", source)
        if kind == "uniform":
            return lambda g, n: [float(x) for x in g.uniform(a, b, n)]
        return lambda g, n: [float(x) for x in g.normal(a, b, n)]
    if kind == "choice":
        if not isinstance(args, list) or not args:
            raise _err(f"random.{field}.choice", "expected a non-empty list", source)
        return lambda g, n: [args[int(i)] for i in g.integers(0, len(args), n)]
    raise _err(f"random.{field}", f"unknown distribution {kind!r}; expected uniform, normal "
               "or choice", source)


def _materialize(base: Scenario, paths: Iterable[str] = ()) -> dict[str, Any]:
    """The base's dict form; when a varied path reaches into ``robots.initial_offset``, the
    default start offsets are spelled out so that paths like robots.initial_offset.1.0
    exist (only then: varying robots.count or robots.initial_poses needs them absent)."""
    from .scenario import DEFAULT_INITIAL_OFFSET

    data = scenario_to_dict(base)
    rob = data.setdefault("robots", {})
    wants = any(p.startswith("robots.initial_offset.") for p in paths)
    if wants and "initial_poses" not in rob and "initial_offset" not in rob:
        rob["initial_offset"] = [list(x) for x in DEFAULT_INITIAL_OFFSET[:base.robots.count]]
    return data


def _apply(base: Scenario, data: dict[str, Any], over: Mapping[str, Any], seed: int | None,
           tag: str, what: str = "sweep") -> Scenario:
    from .scenario import scenario_from_dict
    from .scenario.overrides import _set_path

    d = json.loads(json.dumps(data))  # deep copy of plain data
    try:
        for path, value in over.items():
            _set_path(d, path, value)
        d["name"] = tag
        if seed is not None:
            d["seed"] = seed
        return scenario_from_dict(d)
    except ScenarioError as exc:
        raise _blame(exc, over, what) from None


def _blame(exc: ScenarioError, over: Mapping[str, Any], what: str) -> SweepError:
    """The error of a scenario built from a valid base and the overrides ``over``, named by
    the varied field that caused it and its value.

    One override: it is the cause, whatever field of the scenario it made invalid (a
    ``formation.radius`` that brings robots too close fails on ``formation.shape``). Several
    (a sweep point, each value valid alone): the override at or around the failing field,
    else one in the same section, else the scenario's field; the source names the point.
    """
    f = exc.field
    near = [p for p in over if f and (p == f or p.startswith(f + ".") or f.startswith(p + "."))]
    near = near or [p for p in over if f and p.split(".", 1)[0] == f.split(".", 1)[0]]
    if len(over) == 1:
        (path, value), = over.items()
        detail = exc.detail if near or not f else f"makes {f} invalid: {exc.detail}"
        return SweepError(detail, path, f"{what} value {path} = {value!r}")
    if not over:
        return SweepError(exc.detail, f, what)
    point = ", ".join(f"{p} = {v!r}" for p, v in over.items())
    field = near[0] if near else f
    detail = exc.detail if field == f or not f else f"makes {f} invalid: {exc.detail}"
    return SweepError(detail, field, f"{what} point {point}")


def parse_sweep(data: Mapping[str, Any], source: str = "<sweep>", root: Path | None = None
                ) -> SweepSpec:
    """Validate a sweep given as a TOML-shaped mapping.

    Parameters
    ----------
    data : mapping
        See the module docstring.
    source : str
        Named in error messages.
    root : Path, optional
        Directory against which a relative ``base`` path is resolved.

    Returns
    -------
    SweepSpec

    Raises
    ------
    SweepError
        Unknown key, unknown scenario field, empty grid, a value outside the field's allowed
        range, bad distribution; the one-line message names the field.
    """
    unknown = sorted(set(data) - set(_TOP_KEYS))
    if unknown:
        raise _err(unknown[0], f"unknown key; allowed: {', '.join(_TOP_KEYS)}", source)
    name = data.get("name", "sweep")
    if not isinstance(name, str) or not name or not all(c.isalnum() or c in "_.-" for c in name):
        raise _err("name", f"expected a folder name of letters, digits, '_', '.', '-', got "
                   f"{name!r}", source)
    base_ref = data.get("base", "paper")
    if not isinstance(base_ref, str):
        raise _err("base", f"expected a scenario name or path, got {base_ref!r}", source)
    path = Path(base_ref)
    if root is not None and not path.is_absolute() and (root / path).exists():
        path = root / path
    base = load_scenario(path if path.suffix == ".toml" else base_ref)

    def integer(key, default, lo):
        v = data.get(key, default)
        if not isinstance(v, int) or isinstance(v, bool) or v < lo:
            raise _err(key, f"expected an integer >= {lo}, got {v!r}", source)
        return v

    seeds = integer("seeds", 1, 1)
    chunk = integer("chunk_size", 250, 1)
    over = data.get("overrides", {})
    if not isinstance(over, dict):
        raise _err("overrides", "expected a table of dotted paths", source)
    if over:
        base = _apply(base, _materialize(base), _flatten(over), None, base.name, "overrides")
    grid = data.get("grid", {})
    rand = dict(data.get("random", {}))
    if not isinstance(grid, dict) or not isinstance(rand, dict):
        raise _err("grid" if not isinstance(grid, dict) else "random", "expected a table",
                   source)
    grid = _flatten(grid, keep=lambda v: isinstance(v, dict) and set(v) <= {"start", "stop",
                                                                              "num"})
    for f in (*grid, *(k for k in rand if k not in ("samples", "seed"))):
        if f == "seed":
            raise _err(f"{'grid' if f in grid else 'random'}.seed", "the seed is not a sweep "
                       "field: use the top-level key seeds = N (runs use base seed + 0 .. N−1)",
                       source)
    axes = {f: _axis(f, v, source) for f, v in grid.items()}
    samples = rand.pop("samples", 1 if rand else 0)
    rseed = rand.pop("seed", 0)
    rand = _flatten(rand, keep=lambda v: isinstance(v, dict) and len(v) == 1 and
                    next(iter(v)) in ("uniform", "normal", "choice"))
    if not isinstance(samples, int) or isinstance(samples, bool) or samples < (1 if rand else 0):
        raise _err("random.samples", f"expected an integer >= 1, got {samples!r}", source)
    if samples and not rand:
        raise _err("random.samples", "samples given but no random field to draw", source)
    if not isinstance(rseed, int) or isinstance(rseed, bool) or rseed < 0:
        raise _err("random.seed", f"expected an integer >= 0, got {rseed!r}", source)
    samplers = {f: _sampler(f, v, source) for f, v in rand.items()}
    both = set(axes) & set(samplers)
    if both:
        raise _err(f"random.{sorted(both)[0]}", "a field is either on the grid or random, "
                   "not both", source)
    # every distinct value, then every point, checked against the schema before anything runs
    g = np.random.default_rng(rseed)
    draws = {f: s(g, samples) for f, s in samplers.items()}
    fields = tuple(axes) + tuple(draws)
    grid_points = list(itertools.product(*axes.values())) if axes else [()]
    rand_points = list(zip(*draws.values(), strict=True)) if draws else [()]
    points = tuple(gp + rp for gp in grid_points for rp in rand_points)
    built = _check_points(base, fields, {**axes, **draws}, points)
    notes = tuple(_no_effect_notes(base, built))
    json_fields = tuple(f for i, f in enumerate(fields)
                        if any(isinstance(p[i], (list, dict)) for p in points))
    summary = data.get("summary", {})
    if not isinstance(summary, dict) or set(summary) - {"heatmap", "distributions"}:
        raise _err("summary", "expected a table with heatmap and/or distributions", source)
    heat = summary.get("heatmap")
    names = metric_names()
    if heat is not None:
        if not isinstance(heat, dict) or set(heat) != {"x", "y", "metric"}:
            raise _err("summary.heatmap", "expected { x = FIELD, y = FIELD, metric = NAME }",
                       source)
        for k in ("x", "y"):
            if heat[k] not in fields:
                raise _err(f"summary.heatmap.{k}", f"expected a varied field ({', '.join(fields)}"
                           f"), got {heat[k]!r}", source)
            if heat[k] not in _numeric(fields, points):
                raise _err(f"summary.heatmap.{k}", f"{heat[k]} is not numeric; a heatmap needs "
                           "numeric axes", source)
        if heat["x"] == heat["y"]:
            raise _err("summary.heatmap.y", f"expected a field other than x ({heat['x']})",
                       source)
        if heat["metric"] not in names:
            raise _err("summary.heatmap.metric", f"unknown metric {heat['metric']!r}", source)
    dists = summary.get("distributions", ["tracking_final", "shape_iae"])
    if not isinstance(dists, list) or not dists or any(d not in names for d in dists):
        raise _err("summary.distributions", f"expected metric names from {names[:4]}…, got "
                   f"{dists!r}", source)
    from ._version import __version__

    canon = json.dumps({"base": scenario_to_dict(base), "fields": fields,
                        "points": [list(p) for p in points], "seeds": seeds,
                        "chunk_size": chunk, "clustersync": __version__}, sort_keys=True,
                       default=str)
    return SweepSpec(name, base, fields, points, seeds, chunk, heat, tuple(dists), canon,
                     json_fields, notes)


def _check_points(base: Scenario, fields: tuple[str, ...], values: Mapping[str, list],
                  points: tuple[tuple[Any, ...], ...]) -> dict[str, list[Scenario]]:
    """Validate every distinct value alone on the base (fast, precise errors), then every
    point; return the base with each valid value of each field (up to
    :data:`_EFFECT_PROBES` of them), for the notes.

    A value that fails alone is an error at once when it is the only field. With several
    fields it may need the others (``robots.count = 6`` with six ``formation.positions``):
    the first point holding it is checked at once (its error, if any, names the point),
    and the value is accepted when every point holding it is valid.

    Column fields (:mod:`clustersync.lowering`) are checked as arrays; a value or point
    those checks do not pass is built by the per-run path, which accepts it or raises its
    own error, so the errors and their order are those of building every point.
    """
    data0 = _materialize(base, fields)
    low = _lowering(base, data0, fields)
    built: dict[str, list[Scenario]] = {}
    alone_bad: list[tuple[int, Any, SweepError]] = []
    for i, (f, vals) in enumerate(values.items()):
        keys = list(dict.fromkeys(json.dumps(v) for v in vals))  # each distinct value once
        decoded = [json.loads(k) for k in keys]
        sure = None if low is None else low.check_alone(f, decoded)
        for j, v in enumerate(decoded):
            have = built.setdefault(f, [])
            if sure is not None and sure[j] and len(have) >= _EFFECT_PROBES:
                continue  # valid, and enough probes for the notes
            try:
                s = _apply(base, data0, {f: v}, None, base.name)
            except SweepError as exc:
                if len(fields) == 1:
                    raise
                alone_bad.append((i, v, exc))
                continue
            if sure is None or len(have) < _EFFECT_PROBES:
                have.append(s)
    for i, v, alone in alone_bad:
        p = next(p for p in points if json.dumps(p[i]) == json.dumps(v))
        try:
            _apply(base, data0, dict(zip(fields, p, strict=True)), None, base.name)
        except SweepError as exc:  # wrong whatever the others: the value's own error
            raise (alone if exc.field == alone.field else exc) from None
    if len(fields) > 1:
        sure = np.zeros(len(points), dtype=bool) if low is None else low.check(points)
        for j in np.flatnonzero(~sure).tolist():
            _apply(base, data0, dict(zip(fields, points[j], strict=True)), None, base.name)
    return built


def _per_run() -> bool:
    """Whether the environment asks for the per-run lowering (the reference path)."""
    return os.environ.get("CLUSTERSYNC_SWEEP_LOWERING", "") == "per-run"


def _lowering(base: Scenario, data0: dict[str, Any], fields: tuple[str, ...]):
    """The sweep's column lowering over the per-run path, or None when no field is a
    column field (or ``CLUSTERSYNC_SWEEP_LOWERING=per-run``)."""
    from .lowering import SweepLowering

    if _per_run():
        return None

    def build(over, seed, name):
        return _apply(base, data0, over, seed, base.name if name is None else name)

    low = SweepLowering(fields, build)
    return low if low.has_columns else None


#: Most values of a field compiled to tell whether the field changes the runs at all.
_EFFECT_PROBES = 8


def _no_effect_notes(base: Scenario, built: Mapping[str, list[Scenario]]) -> list[str]:
    """A note for each varied field whose values (up to :data:`_EFFECT_PROBES` of them), each
    set alone on the base, lower to identical engine inputs: its rows would repeat."""
    from .batch import compile_batch

    notes = []
    for f, scen in built.items():
        scen = scen[:_EFFECT_PROBES]
        if len(scen) < 2 or any(s.plant != "kinematic" for s in scen):
            continue  # another plant reads fields the kinematic lowering does not
        first = _engine_inputs(compile_batch([scen[0]]))
        if all(_same_inputs(first, _engine_inputs(compile_batch([s]))) for s in scen[1:]):
            notes.append(f"{f}: its values give identical runs of the base scenario"
                         f"{_no_effect_hint(base, f)}; rows will repeat unless another "
                         "varied field makes it matter")
    return notes


def _engine_inputs(b) -> list[Any]:
    """Everything of a lowered batch the engine reads (not the scenarios' names)."""
    return [b.n, b.n_steps, b.dt, b.n_sub, b.coeffs, *b.params, b.plant, b.sensing, b.dists,
            b.delay, b.keys, b.initial_poses, b.history_len, b.ring_len]


def _same_inputs(a: list[Any], b: list[Any]) -> bool:
    return all(np.shape(x) == np.shape(y) and np.array_equal(x, y) for x, y in
               zip(a, b, strict=True))


def _no_effect_hint(base: Scenario, field: str) -> str:
    """Why a field may do nothing on this base (the usual case), or ''. (A graph setting
    without ``kind = "graph"`` never gets here: the scenario refuses it.)"""
    if (field.startswith("formation.") and base.robots.count <= 3
            and base.formation.shape in (None, "trajectory") and base.formation.positions is None):
        return (" (with 2 or 3 robots and no formation.shape the formation is the trajectory's "
                "own shape; set formation.shape)")
    return ""


def _numeric(fields: tuple[str, ...], points) -> set[str]:
    """The fields whose every value is a number (not a bool)."""
    return {f for i, f in enumerate(fields)
            if all(isinstance(p[i], (int, float)) and not isinstance(p[i], bool)
                   for p in points)}


def _flatten(table: Mapping[str, Any], prefix: str = "",
             keep: Callable[[Any], bool] = lambda v: False) -> dict[str, Any]:
    """{"controller": {"k": 1}} and {"controller.k": 1} both → {"controller.k": 1}; tables
    for which ``keep`` is true are values, not nesting."""
    out = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and not keep(v):
            out |= _flatten(v, key + ".", keep)
        else:
            out[key] = v
    return out


def load_sweep(path: str | Path) -> SweepSpec:
    """Load and validate a sweep file.

    Parameters
    ----------
    path : str or Path
        A ``.toml`` sweep file.

    Returns
    -------
    SweepSpec

    Raises
    ------
    SweepError
        Missing file, TOML syntax error, or an invalid field (named).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise SweepError(f"cannot read sweep file: {exc.strerror}", "", str(p)) from None
    except UnicodeDecodeError as exc:
        raise SweepError(f"not UTF-8 text (byte {exc.start})", "", p.name) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"TOML syntax error: {exc}", "", p.name) from None
    except RecursionError:  # tomllib recurses once per nesting level
        raise SweepError("TOML syntax error: arrays or inline tables nested too deeply for "
                         "the parser", "", p.name) from None
    return parse_sweep(data, p.name, p.parent)


# ---------------------------------------------------------------------------------------
# running


def chunk_runs(spec: SweepSpec, chunk: int) -> range:
    """Global run indices of chunk ``chunk``."""
    return range(chunk * spec.chunk_size, min(spec.n_runs, (chunk + 1) * spec.chunk_size))


def run_chunk(spec: SweepSpec, chunk: int, runs: range | None = None) -> dict[str, list]:
    """Simulate one chunk (metrics only) and return its rows as columns.

    When a varied field is a column field, the chunk's runs are lowered to the engine's
    arrays at once (:class:`clustersync.lowering.SweepLowering`); otherwise, or with
    ``CLUSTERSYNC_SWEEP_LOWERING=per-run`` in the environment, each run's scenario is built
    and simulated. Both give the same rows bit for bit.

    Parameters
    ----------
    spec : SweepSpec
    chunk : int
        Chunk index.
    runs : range, optional
        Only these runs of the chunk (a part of :func:`chunk_runs`); the columns of a chunk's
        parts, joined in order, are the chunk's columns bit for bit (each run's numbers do
        not depend on the batch it is stepped in).

    Returns
    -------
    dict of str to list
        Columns ``run``, ``point``, ``seed``, each varied field, every metric.
    """
    from .sim import batch_accumulators, simulate

    whole = chunk_runs(spec, chunk)
    if runs is None:
        runs = whole
    elif not (isinstance(runs, range) and runs.step == 1 and len(runs)
              and whole.start <= runs.start and runs.stop <= whole.stop):
        raise SweepError(f"runs {runs!r} are not a part of chunk {chunk} ({whole!r})", "runs")
    runs = list(runs)
    data0 = _materialize(spec.base, spec.fields)
    seeds = [spec.base.seed + r % spec.seeds for r in runs]
    # the metrics of the chunk's runs as columns, filled batch by batch (no object per run)
    names = metric_names()
    metrics = {k: np.empty(len(runs), dtype=bool if k in FLAGS else float) for k in names}

    def put(rows, columns) -> None:
        for k, c in zip(names, columns, strict=True):
            metrics[k][rows] = c

    low = _lowering(spec.base, data0, spec.fields)
    if low is None:
        scen = [_apply(spec.base, data0, spec.run_overrides(r)[0], seed,
                       f"{spec.base.name}-run{r}") for r, seed in zip(runs, seeds, strict=True)]
        # one engine batch per robot count, rate, duration and cluster definition
        groups: dict[tuple, list[int]] = {}
        for j, s in enumerate(scen):
            groups.setdefault(batch_key(s), []).append(j)
        parts = [(idx, [scen[j] for j in idx]) for idx in groups.values()]
    else:
        lowered = low.lower([spec.points[r // spec.seeds] for r in runs], seeds,
                            [f"{spec.base.name}-run{r}" for r in runs])
        for rows, batch in lowered.batches:  # kinematic runs: on one core, metrics only
            put(rows, finalize_columns(batch_accumulators(batch, parallel=False), batch.dt))
        parts = [(rows.tolist(), list(s)) for rows, s in lowered.scenarios]
    for idx, group in parts:
        res = simulate(group, record=False, progress=False, parallel=False)
        put(idx, MetricsTable.of(res.metrics).columns.values())
    cols: dict[str, list] = {"run": runs, "point": [r // spec.seeds for r in runs],
                             "seed": seeds}
    for i, f in enumerate(spec.fields):
        vals = [spec.points[r // spec.seeds][i] for r in runs]
        cols[f] = [json.dumps(v) for v in vals] if f in spec.json_fields else vals
    for k in names:  # Python floats, and bools for converged / diverged
        cols[k] = metrics[k].tolist()
    return cols


def _chunk_task(spec: SweepSpec, chunk: int, runs: range | None = None
                ) -> tuple[int, dict[str, list]]:
    return chunk, run_chunk(spec, chunk, runs)


# a local sweep's last chunks are stepped in parts, so that no worker waits at the end for
# another's whole chunk: parts of at least this many runs (a part pays the chunk's Python
# once more, ~4 ms: lowering, metrics, columns), at most workers × this many parts a chunk
MIN_PART_RUNS = 64
PARTS_PER_WORKER = 2


def thread_tasks(spec: SweepSpec, todo: list[int], workers: int) -> list[tuple[int, range]]:
    """The local threads' tasks: (chunk, runs) in the order they are started.

    Every chunk of ``todo`` is one task but the last ``workers`` ones, each split into up to
    ``workers × PARTS_PER_WORKER`` contiguous parts of at least :data:`MIN_PART_RUNS` runs.
    The unit of work is then a fraction of a chunk where it decides the wall clock (the
    tail, or a sweep of fewer chunks than workers), and stays the chunk elsewhere.

    Parameters
    ----------
    spec : SweepSpec
    todo : list of int
        Chunks to run, in order.
    workers : int
        Worker threads.

    Returns
    -------
    list of (int, range)
        Each task's chunk and runs; a chunk's tasks are consecutive and cover its runs once,
        in order.
    """
    tasks = []
    for j, c in enumerate(todo):
        runs = chunk_runs(spec, c)
        parts = 1
        if j >= len(todo) - workers:
            parts = max(1, min(workers * PARTS_PER_WORKER, len(runs) // MIN_PART_RUNS))
        edges = np.linspace(runs.start, runs.stop, parts + 1).round().astype(int)
        tasks += [(c, range(int(a), int(b))) for a, b in itertools.pairwise(edges)]
    return tasks


def _join_parts(parts: list[dict[str, list]]) -> dict[str, list]:
    """One chunk's columns from its parts' (in run order)."""
    return {k: [v for p in parts for v in p[k]] for k in parts[0]}


def _chunk_path(out: Path, chunk: int) -> Path:
    return out / "chunks" / f"chunk-{chunk:06d}.parquet"


def _write_chunk(out: Path, chunk: int, cols: dict[str, list]):
    """Write one chunk's file (atomically: complete or absent) and return its table."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({k: _column(v) for k, v in cols.items()})
    final = _chunk_path(out, chunk)
    tmp = final.with_suffix(".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, final)
    return table


def _column(values: list):
    import pyarrow as pa

    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return pa.array(values, type=pa.float64() if any(isinstance(v, float) for v in values)
                        else pa.int64())
    return pa.array(values)


def _prepare(spec: SweepSpec, out: Path) -> list[int]:
    """Create the output folder, check the manifest, and list the chunks still to run."""
    (out / "chunks").mkdir(parents=True, exist_ok=True)
    man = out / "manifest.json"
    info = {"name": spec.name, "fingerprint": spec.fingerprint, "runs": spec.n_runs,
            "chunks": spec.n_chunks, "chunk_size": spec.chunk_size, "fields": spec.fields}
    if man.exists():
        old = json.loads(man.read_text())
        if old.get("fingerprint") != spec.fingerprint:
            raise SweepError(f"{out} holds chunks of a different sweep (fingerprint "
                             f"{old.get('fingerprint')} ≠ {spec.fingerprint}); use another "
                             "--out or delete it", "out")
    else:
        man.write_text(json.dumps(info, indent=2) + "\n")
    for tmp in (out / "chunks").glob("*.tmp"):
        tmp.unlink()
    return [c for c in range(spec.n_chunks) if not _chunk_path(out, c).exists()]


def _executor_iter(spec: SweepSpec, todo: list[int], workers: int, scheduler: str | None,
                   dask_local: int | None) -> Iterable[tuple[int, dict[str, list]]]:
    if scheduler or dask_local:
        yield from _dask_iter(spec, todo, scheduler, dask_local)
    elif workers <= 1 or not todo:
        for c in todo:
            yield _chunk_task(spec, c)
    else:
        from concurrent.futures import ThreadPoolExecutor, as_completed

        # threads, not processes: the engine's loop releases the GIL (run_steps is nogil),
        # so chunks compute side by side while another thread lowers or writes; a thread
        # starts in microseconds where a spawned process took ~1 s to import and load the
        # kernels, and the kernels and tables are loaded once
        parts: dict[int, list] = {}  # each chunk's parts' columns, in run order
        with ThreadPoolExecutor(workers, thread_name_prefix="sweep") as pool:
            futs = {}
            for c, runs in thread_tasks(spec, todo, workers):
                parts.setdefault(c, []).append(None)
                futs[pool.submit(_chunk_task, spec, c, runs)] = (c, len(parts[c]) - 1)
            for f in as_completed(futs):
                c, k = futs[f]
                parts[c][k] = f.result()[1]
                if all(p is not None for p in parts[c]):
                    yield c, _join_parts(parts.pop(c))


def _dask_iter(spec, todo, scheduler, dask_local):
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:  # pragma: no cover - dask is a test dependency
        raise SweepError("Dask is not installed: pip install 'dask[distributed]'",
                         "--scheduler") from None
    cluster = None
    if scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise SweepError(f"cannot reach the Dask scheduler {scheduler}: {exc}",
                             "--scheduler") from None
    else:
        # every socket on loopback: scheduler, workers and dashboard
        cluster = LocalCluster(n_workers=int(dask_local), threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address="127.0.0.1:0",
                               worker_dashboard_address="127.0.0.1:0")
        client = Client(cluster)
    try:
        futs = [client.submit(_chunk_task, spec, c, pure=False) for c in todo]
        for f in as_completed(futs):
            yield f.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@dataclass(frozen=True)
class SweepResult:
    """Where a sweep's outputs are and what it did.

    Attributes
    ----------
    out : Path
        Output folder.
    table : Path
        ``results.parquet``.
    ran, skipped : int
        Chunks simulated now / found finished on disk.
    figures : dict of str to Path
        Summary figures written.
    """

    out: Path
    table: Path
    ran: int
    skipped: int
    figures: dict


def run_sweep(spec: SweepSpec, out: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, dask_local: int | None = None,
              progress: bool = True, figures: bool = True) -> SweepResult:
    """Run (or resume) a sweep.

    Parameters
    ----------
    spec : SweepSpec
    out : str or Path
        Output folder (chunks, results.parquet, manifest.json, figures).
    workers : int, optional
        Local worker threads (default: the CPU count), each stepping one chunk at a
        time with the GIL released, and the last chunks in parts (:func:`thread_tasks`);
        1 runs the chunks one after another.
    scheduler : str, optional
        Address ``tcp://HOST:PORT`` of an existing Dask scheduler to run the chunks on.
    dask_local : int, optional
        Start a Dask LocalCluster of this many workers on 127.0.0.1 (dashboard on loopback).
    progress : bool
        Progress bar (runs/s and ETA).
    figures : bool
        Write the summary figures.

    Returns
    -------
    SweepResult
    """
    if scheduler and dask_local:
        raise SweepError("give either a scheduler address or a LocalCluster size, not both",
                         "--scheduler")
    for name, value in (("--workers", workers), ("--dask-local", dask_local)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                  or value < 1):
            raise SweepError(f"expected an integer >= 1, got {value!r}", name)
    out = Path(out)
    todo = _prepare(spec, out)
    done = spec.n_chunks - len(todo)
    nw = workers or os.cpu_count() or 1
    bar = None
    if progress:
        from tqdm.auto import tqdm

        # runs already on disk (one pass over the chunks to do: a resumed 1e6-run sweep
        # has thousands of chunks)
        initial = spec.n_runs - sum(len(chunk_runs(spec, c)) for c in todo)
        bar = tqdm(total=spec.n_runs, initial=initial, unit="run", desc=f"sweep {spec.name}",
                   smoothing=0.1)
    written = {}
    for chunk, cols in _executor_iter(spec, todo, nw, scheduler, dask_local):
        written[chunk] = _write_chunk(out, chunk, cols)
        if bar is not None:
            bar.update(len(cols["run"]))
    if bar is not None:
        bar.close()
    table = _merge_chunks(out, spec.n_chunks, written)
    figs = summary_figures(spec, table.to_pandas(), out) if figures else {}
    return SweepResult(out, out / "results.parquet", len(todo), done, figs)


def _merge_chunks(out: Path, n_chunks: int, written: dict):
    """Write ``results.parquet``: every chunk's rows, in run order; returns the table.
    ``written`` holds the tables of the chunks this call wrote; the others (a resumed sweep's)
    are read from their files.

    In pyarrow: 10,000 rows merge in milliseconds, and pandas is not imported before the
    first chunk runs (pyarrow imports it, 0.25 s, while the first chunk is written, beside
    the compute). A column of whole numbers in one chunk and of fractions in another becomes
    float64, as pandas' concat made it."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    table = pa.concat_tables([written[c] if c in written else pq.read_table(_chunk_path(out, c))
                              for c in range(n_chunks)], promote_options="permissive")
    table = table.take(pc.sort_indices(table, sort_keys=[("run", "ascending")]))
    pq.write_table(table, out / "results.parquet")
    return table


def summary_figures(spec: SweepSpec, table, out: Path) -> dict[str, Path]:
    """Heatmap, convergence map and distributions of a sweep's table.

    Parameters
    ----------
    spec : SweepSpec
    table : pandas.DataFrame
        ``results.parquet`` content.
    out : Path
        Folder for the PNG/SVG files.

    Returns
    -------
    dict of str to Path
    """
    from matplotlib.figure import Figure

    from .plotting import save_figures

    figs = {}
    heat = spec.heatmap
    numeric = [f for f in spec.fields if f in _numeric(spec.fields, spec.points)]
    if heat is None and len(numeric) >= 2:
        heat = {"x": numeric[0], "y": numeric[1], "metric": spec.distributions[-1]}
    if heat is not None:
        for key, metric, title in (("heatmap", heat["metric"], f"mean {heat['metric']}"),
                                   ("convergence", "converged", "fraction converged")):
            piv = table.pivot_table(index=heat["y"], columns=heat["x"], values=metric,
                                    aggfunc="mean")
            fig = Figure(figsize=(6.0, 4.8), layout="constrained")
            ax = fig.subplots()
            xs, ys = piv.columns.to_numpy(float), piv.index.to_numpy(float)
            im = ax.pcolormesh(xs, ys, piv.to_numpy(float), shading="nearest",
                               cmap="viridis" if key == "heatmap" else "RdYlGn")
            fig.colorbar(im, ax=ax, label=title)
            ax.set_xlabel(heat["x"])
            ax.set_ylabel(heat["y"])
            ax.set_title(f"{spec.name}: {title} ({spec.seeds} seed(s) per cell)")
            figs[key] = fig
    fig = Figure(figsize=(4.0 * len(spec.distributions), 3.4), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(spec.distributions)))
    for ax, metric in zip(axes, spec.distributions, strict=True):
        vals = table[metric].to_numpy(float)
        vals = vals[np.isfinite(vals)]
        ax.hist(vals, bins=min(50, max(5, len(vals) // 10)), color="C0")
        ax.set_xlabel(metric)
        ax.set_ylabel("runs")
    fig.suptitle(f"{spec.name}: distributions over {len(table)} runs")
    figs["distributions"] = fig
    return save_figures(figs, out, ("png", "svg"))


def describe(spec: SweepSpec) -> str:
    """One-paragraph description of a sweep (fields, points, seeds, chunks), then its notes.

    Parameters
    ----------
    spec : SweepSpec

    Returns
    -------
    str
    """
    text = (f"sweep {spec.name}: base {spec.base.name!r}, {len(spec.points)} point(s) × "
            f"{spec.seeds} seed(s) = {spec.n_runs} runs of {spec.base.duration:g} s in "
            f"{spec.n_chunks} chunk(s) of {spec.chunk_size}; varied: "
            f"{', '.join(spec.fields) or 'nothing'}")
    return "\n".join([text, *(f"note: {n}" for n in spec.notes)])


__all__ = ["SweepError", "SweepResult", "SweepSpec", "batch_key", "describe", "load_sweep",
           "parse_sweep", "run_chunk", "run_sweep", "summary_figures"]
