"""Lowering the runs of a sweep to the engine's arrays once per chunk, with vectorised checks.

A sweep varies dotted fields of one base scenario. Building, validating and compiling one
:class:`~clustersync.scenario.Scenario` per run costs about 1.5 ms of Python per run (the
scenario's trajectory, start and gains, then :func:`~clustersync.batch.compile_batch`).
Most varied fields are **column fields**: all they change in a
:class:`~clustersync.batch.CompiledBatch` is a known column of its arrays, and the only
rules of the scenario that read them are their own range and a few cross-field rules:

- ``controller.k``, ``mu``, ``mu_bar``, ``beta_g``, ``beta_bar``, ``k_q``, ``K``,
  ``ref_speed_fraction``, ``v_min``, ``omega_filter_tau``, ``reference_leash``, ``mode``,
  ``saturation``, ``L``: the ``ControllerParams`` columns, S_G among them (the paper
  pattern, or the one ``auto`` scales for n ≥ 4); k_q and K as one value or one per robot
  / cluster variable;
- ``sensing.*``: the ``sensing`` columns and the history length;
- ``actuation.limits``, ``motor_lag``, ``command_delay``: ``plant``, ``n_sub`` and
  ``delay``; the delay a multiple of the control period;
- ``disturbances.<i>.<field>``: row i of ``dists``; the robot within the count, the times
  within the duration, end after start;
- ``safety.gamma``, ``stall_time``, ``lookahead``, ``margin``, ``robot_radius``: the
  ``safety`` columns; γ·dt ≤ 1 with the filter on, bodies apart at the start;
- the run's seed: ``keys``.

Every other field is **structural** (the trajectory, the formation, the robot count, the
start, obstacles, the rate, the duration …). A chunk's runs are grouped by their structural
values. Each group builds one *template* scenario through the caller's per-run path (the
base with the structural values), compiles it once, tiles its arrays over the group's runs
and writes the column values in. A group whose template is refused, or in which a column
field reaches what the template uses for its trajectory (``safety.lookahead`` with the
cluster policy planning around obstacles), falls back to the per-run path run by run.

Checks are vectorised over the runs, with the range objects of the scenario's own fields
(read from the spec dataclasses, not copied). They decide only *definitely valid*; a run
they do not pass is rebuilt through the per-run path, which accepts it or raises the
scenario's own error, so messages are those of the per-run path by construction.

The arrays equal those of :func:`~clustersync.batch.compile_batch` over the per-run
scenarios bit for bit (``tests/test_lowering.py``).

Layer: batch lowering, beside :mod:`clustersync.batch`; it imports the core math, the
scenario package, the engine's table layout and :mod:`clustersync.batch`, nothing above.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, fields
from functools import cached_property, partial
from typing import Any

import numpy as np

from . import safety as SF
from .batch import (
    LAG_SUBSTEP,
    CompiledBatch,
    batch_key,
    compile_batch,
    history_length,
    ring_size,
    seed_keys,
)
from .controllers import MODES, ControllerParams
from .kinematics import pair_distances
from .robots import SATURATION_MODES
from .scenario import (
    ActuationSpec,
    BlockSpec,
    ControllerSpec,
    KickSpec,
    SafetySpec,
    Scenario,
    ScenarioError,
    SensingSpec,
    SlipSpec,
    VelocitySpec,
)
from .scenario import _schema as _S

__all__ = ["LoweredChunk", "SweepLowering", "batch_key", "column_path", "split_fields"]

#: The column fields of each section (see the module docstring).
_SECTIONS: dict[str, tuple[type, tuple[str, ...]]] = {
    "controller": (ControllerSpec, ("k", "mu", "mu_bar", "beta_g", "beta_bar", "k_q", "K",
                                    "ref_speed_fraction", "v_min", "omega_filter_tau",
                                    "reference_leash", "mode", "saturation", "L")),
    "sensing": (SensingSpec, ("position_noise", "heading_noise", "latency", "capture_rate_hz",
                              "dropout")),
    "actuation": (ActuationSpec, ("limits", "motor_lag", "command_delay")),
    "safety": (SafetySpec, ("lookahead", "margin", "gamma", "stall_time", "robot_radius")),
}

#: dists column of each disturbance field (``robot`` and ``wheel`` are converted).
_DIST_COLS: dict[type, dict[str, tuple[int, ...]]] = {
    KickSpec: {"robot": (1,), "time": (2, 3), "dx": (4,), "dy": (5,), "dtheta": (6,)},
    BlockSpec: {"robot": (1,), "start": (2,), "end": (3,)},
    SlipSpec: {"robot": (1,), "start": (2,), "end": (3,), "wheel": (4,), "factor": (5,)},
    VelocitySpec: {"robot": (1,), "start": (2,), "end": (3,), "vx": (4,), "vy": (5,),
                   "omega": (6,)},
}

_DIST_FIELDS = frozenset(a for cols in _DIST_COLS.values() for a in cols)

#: Integers beyond this are not exactly floats: their checks are left to the scenario.
_EXACT_INT = 2**53




# ---------------------------------------------------------------------------------------
# which fields are columns, and how each is checked


@dataclass(frozen=True)
class _Kind:
    """A field's checker, read from its spec dataclass: ``kind`` is number, numbers (one
    number or an array), integer, bool or choice."""

    kind: str
    rng: Any = None
    options: tuple[str, ...] = ()
    optional: bool = False


def _kind_of(cls: type, name: str) -> _Kind:
    check = {f.name: f for f in fields(cls)}[name].metadata["check"]
    optional = isinstance(check, partial) and check.func is _S._maybe
    if optional:
        check = check.keywords["check"]
    if check is _S._boolean:
        return _Kind("bool", optional=optional)
    kinds = {_S._number: "number", _S._number_or_numbers: "numbers", _S._integer: "integer",
             _S._choice: "choice"}
    if not isinstance(check, partial) or check.func not in kinds:  # pragma: no cover
        raise TypeError(f"{cls.__name__}.{name}: a checker the lowering does not know")
    kw = check.keywords
    return _Kind(kinds[check.func], kw.get("rng", _S._ANY), tuple(kw.get("options", ())),
                 optional)


def column_path(path: str) -> tuple[str, int | None, str] | None:
    """(section, disturbance index or None, field) of a column field's dotted path, else
    None (a structural field).

    Parameters
    ----------
    path : str
        Dotted path of a varied field, e.g. ``"controller.mu_bar"``,
        ``"disturbances.0.time"``.

    Returns
    -------
    tuple or None
    """
    parts = path.split(".")
    if len(parts) == 2 and parts[0] in _SECTIONS and parts[1] in _SECTIONS[parts[0]][1]:
        return parts[0], None, parts[1]
    if (len(parts) == 3 and parts[0] == "disturbances" and parts[1].isdigit()
            and str(int(parts[1])) == parts[1] and parts[2] in _DIST_FIELDS):
        return parts[0], int(parts[1]), parts[2]
    return None


def split_fields(fields_: Sequence[str]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Split a sweep's varied fields into column and structural ones.

    A column path that another varied field contains or lies in (``disturbances.0`` beside
    ``disturbances.0.time``) is structural: the per-run path applies them in order.

    Parameters
    ----------
    fields_ : sequence of str
        Dotted paths.

    Returns
    -------
    column, structural : tuple of str
    """
    col, struct = [], []
    for p in fields_:
        nested = any(q != p and (q.startswith(p + ".") or p.startswith(q + "."))
                     for q in fields_)
        (col if column_path(p) is not None and not nested else struct).append(p)
    return tuple(col), tuple(struct)


def _within(x: np.ndarray, rng: Any) -> np.ndarray:
    """``x in rng`` elementwise (NaN is outside)."""
    above = x > rng.lo if rng.lo_open else x >= rng.lo
    below = x < rng.hi if rng.hi_open else x <= rng.hi
    return above & below


def _scalar(v: Any) -> bool:
    """A plain number whose float is exact (the scenario's own check decides the rest)."""
    t = type(v)
    return t is float or (t is int and -_EXACT_INT <= v <= _EXACT_INT)


@dataclass
class _Col:
    """One varied field over a group's rows: which rows are definitely valid and their
    values (floats; (B, size) for per-robot gains; None rows of an optional field in
    ``none``; strings in ``text``)."""

    ok: np.ndarray
    x: np.ndarray
    none: np.ndarray | None = None
    text: list | None = None


def _column(kind: _Kind, values: list, size: int | None = None) -> _Col:
    """Check and convert one field's values (``size``: entries of a per-robot vector)."""
    B = len(values)
    ok = np.zeros(B, dtype=bool)
    if kind.kind == "bool":
        x = np.zeros(B)
        for j, v in enumerate(values):
            if type(v) is bool:
                ok[j], x[j] = True, 1.0 if v else 0.0
        return _Col(ok, x)
    if kind.kind == "choice":
        text = [v if type(v) is str and v in kind.options else None for v in values]
        return _Col(np.array([t is not None for t in text], dtype=bool), np.zeros(B),
                    text=text)
    if kind.kind == "integer":
        x = np.zeros(B)
        for j, v in enumerate(values):
            if type(v) is int and abs(v) <= _EXACT_INT and v in kind.rng:
                ok[j], x[j] = True, float(v)
        return _Col(ok, x)
    if kind.kind == "numbers":
        x = np.full((B, size), np.nan)
        for j, v in enumerate(values):
            if _scalar(v):
                ok[j] = True
                x[j] = v
            elif type(v) in (list, tuple) and len(v) == size and all(_scalar(e) for e in v):
                ok[j] = True
                x[j] = v
        good = np.isfinite(x) & _within(x, kind.rng)
        return _Col(ok & good.all(axis=1), x)
    x = np.full(B, np.nan)
    none = np.zeros(B, dtype=bool)
    for j, v in enumerate(values):
        if _scalar(v):
            ok[j], x[j] = True, v
        elif v is None and kind.optional:
            ok[j], none[j] = True, True
    ok &= none | (np.isfinite(x) & _within(x, kind.rng))
    return _Col(ok, x, none if kind.optional else None)


_KINDS: dict[tuple[str, str], _Kind] = {
    (sec, a): _kind_of(cls, a) for sec, (cls, attrs) in _SECTIONS.items() for a in attrs}

_DIST_KINDS: dict[tuple[type, str], _Kind] = {
    (cls, a): _kind_of(cls, a) for cls, cols in _DIST_COLS.items() for a in cols}


# ---------------------------------------------------------------------------------------
# a template and the column values of its runs


class _Template:
    """A group's scenario (the base with the group's structural values), its one-run batch
    and what the column checks need from it."""

    def __init__(self, scenario: Scenario) -> None:
        self.s = scenario
        self._batch: CompiledBatch | None = None
        self.n = scenario.robots.count
        self.robot = scenario.robot()

    @cached_property
    def plan(self) -> bool:
        """Whether the cluster policy plans the trajectory (with the lookahead, margin
        and radius)."""
        return self.s.clearance_plan() is not None

    @cached_property
    def start_gap(self) -> float:
        """Smallest distance (m) between two robots at the start."""
        return float(pair_distances(self.s.initial_poses())[0])

    @property
    def batch(self) -> CompiledBatch:
        """The template lowered alone (compiled when first needed: checks do not)."""
        if self._batch is None:
            self._batch = compile_batch([self.s])
        return self._batch

    def applies(self, path: str) -> bool:
        """Whether column field ``path`` changes only its columns in this template."""
        sec, i, attr = column_path(path)
        s = self.s
        if sec == "disturbances":
            return i < len(s.disturbances) and attr in _DIST_COLS[type(s.disturbances[i])]
        if sec == "safety" and attr in ("lookahead", "margin"):
            return not self.plan  # the cluster policy plans the trajectory with them
        if sec == "safety" and attr == "robot_radius":
            return not self.plan and not s.obstacles  # the start clearance reads it
        return True

    def columns(self, vals: Mapping[str, list]) -> tuple[np.ndarray, dict[str, _Col]]:
        """Check the group's column values (``vals``: path → one value per row) against the
        template; return the definitely valid rows and the converted columns."""
        s, n = self.s, self.n
        B = len(next(iter(vals.values()))) if vals else 0
        ok = np.ones(B, dtype=bool)
        cols: dict[str, _Col] = {}
        for path, values in vals.items():
            sec, i, attr = column_path(path)
            if sec == "disturbances":
                kind = _DIST_KINDS[type(s.disturbances[i]), attr]
            else:
                kind = _KINDS[sec, attr]
            size = {"k_q": n, "K": 2 * n}.get(attr) if sec == "controller" else None
            cols[path] = c = _column(kind, values, size)
            ok &= c.ok
        rate = s.controller.rate_hz
        dt = 1.0 / rate  # compile_batch's control period

        def eff(path: str, default: float) -> np.ndarray:
            c = cols.get(path)
            return np.full(B, float(default)) if c is None else c.x

        if "actuation.command_delay" in cols:
            cd = eff("actuation.command_delay", 0.0)
            steps, rated = cd / dt, cd * rate  # compile_batch's rule and the scenario's
            with np.errstate(invalid="ignore"):  # NaN rows are refused already
                ok &= np.abs(steps - np.rint(steps)) <= 1e-6
                ok &= np.abs(rated - np.rint(rated)) <= 1e-6
        if "safety.gamma" in cols and s.safety.enabled:
            ok &= ~(eff("safety.gamma", s.safety.gamma) / rate > 1.0 + 1e-12)
        if "safety.robot_radius" in cols and s.safety.enabled:
            c = cols["safety.robot_radius"]
            r = np.where(c.none, self.robot.robot_radius, c.x)
            ok &= ~(self.start_gap <= 2.0 * r)
        for i, d in enumerate(s.disturbances):
            mine = {p.rsplit(".", 1)[1] for p in cols if p.startswith(f"disturbances.{i}.")}
            if not mine:
                continue
            pre = f"disturbances.{i}."
            ok &= eff(pre + "robot", d.robot) <= n
            for t in ("time",) if isinstance(d, KickSpec) else ("start", "end"):
                ok &= eff(pre + t, getattr(d, t)) <= s.duration
            if not isinstance(d, KickSpec):
                ok &= eff(pre + "end", d.end) > eff(pre + "start", d.start)
        return ok, cols

    def rows(self, cols: Mapping[str, _Col], idx: np.ndarray) -> dict[str, Any]:
        """The template's arrays tiled over rows ``idx`` of the group, with the columns
        written in (every per-run array of a CompiledBatch; keys and scenarios apart)."""
        T, s, B = self.batch, self.s, len(idx)
        rep = np.zeros(B, dtype=np.intp)
        P = T.params
        p = {f: (v if f == "dt" else np.ascontiguousarray(v[rep]))
             for f, v in P._asdict().items()}
        a = {f: np.ascontiguousarray(getattr(T, f)[rep]) for f in
             ("n_sub", "coeffs", "plant", "sensing", "dists", "delay", "initial_poses",
              "safety", "obstacles")}
        # capture rate or control rate (Hz) of each row: the history length needs it
        capture = np.full(B, float(s.sensing.capture_rate_hz or s.controller.rate_hz))

        def x(path):
            return cols[path].x[idx]

        c = s.controller
        for path in cols:
            sec, i, attr = column_path(path)
            if sec == "controller":
                if attr in ("k", "v_min"):
                    p[attr][:] = x(path)
                elif attr == "reference_leash":
                    p["leash"][:] = x(path)
                elif attr in ("k_q", "K"):
                    p[attr][:] = x(path)
                elif attr == "ref_speed_fraction":
                    p["ref_speed_max"][:] = x(path) * self.robot.v_max
                elif attr == "omega_filter_tau":  # math.exp, as stack_params (not np.exp)
                    p["omega_alpha"][:] = [1.0 if t == 0 else 1.0 - math.exp(-P.dt / t)
                                           for t in x(path).tolist()]
                elif attr in ("mode", "saturation"):
                    codes = MODES if attr == "mode" else SATURATION_MODES
                    text = cols[path].text
                    p[attr][:] = [codes[text[j]] for j in idx.tolist()]
            elif sec == "sensing":
                k = ("position_noise", "heading_noise", "latency", "capture_rate_hz",
                     "dropout").index(attr)
                if attr == "capture_rate_hz":
                    col = cols[path]
                    capture = np.where(col.none[idx], c.rate_hz, col.x[idx])
                    a["sensing"][:, k] = 1.0 / capture
                else:
                    a["sensing"][:, k] = x(path)
            elif sec == "actuation":
                if attr == "limits":
                    a["plant"][:, 3] = x(path)
                elif attr == "motor_lag":
                    lag = x(path)
                    a["plant"][:, 4] = lag
                    a["n_sub"][:] = np.where(lag > 0, max(1, math.ceil(T.dt / LAG_SUBSTEP)), 1)
                else:
                    a["delay"][:] = np.rint(x(path) / T.dt).astype(np.int64)
            elif sec == "safety":
                k = {"lookahead": SF.SF_ELL, "margin": SF.SF_MARGIN, "gamma": SF.SF_GAMMA,
                     "stall_time": SF.SF_STALL_TIME, "robot_radius": SF.SF_RADIUS}[attr]
                if attr == "robot_radius":
                    col = cols[path]
                    a["safety"][:, k] = np.where(col.none[idx], self.robot.robot_radius,
                                                 col.x[idx])
                else:
                    a["safety"][:, k] = x(path)
            else:  # a disturbance row
                kind = type(s.disturbances[i])
                if attr == "robot":
                    v = x(path) - 1.0
                elif attr == "wheel":
                    text = cols[path].text
                    v = np.array([0.0 if text[j] == "right" else 1.0 for j in idx.tolist()])
                else:
                    v = x(path)
                for k in _DIST_COLS[kind][attr]:
                    a["dists"][:, i, k] = v
        sync = ("mu", "mu_bar", "beta_g", "beta_bar")
        if any(f"controller.{g}" in cols for g in sync) and c.coupling.kind in ("paper",
                                                                              "auto"):
            mu, mb, bg, bb = (x(f"controller.{g}") if f"controller.{g}" in cols
                              else np.full(B, float(getattr(c, g))) for g in sync)
            if c.coupling.kind == "auto" and self.n > 3:
                f = 2.0 / (self.n - 1)  # auto scales the couplings for n >= 4 (CouplingSpec)
                mb, bb = f * mb, f * bb
            p["S_G"][:] = _paper_pattern(self.n, mu, mb, bg, bb)
        a.update(capture=capture, params=p, dt=T.dt, n_steps=T.n_steps)
        return a


def _paper_pattern(n: int, mu, mu_bar, beta_g, beta_bar) -> np.ndarray:
    """:func:`clustersync.gains.paper_sync_matrix` over rows: shape (B, n, n)."""
    B = len(mu)
    if n == 2:
        return np.stack([np.stack([beta_g, beta_bar], -1), np.stack([beta_bar, beta_g], -1)], 1)
    S = np.empty((B, n, n))
    S[:] = beta_bar[:, None, None]
    d = np.arange(n)
    S[:, d, d] = beta_g[:, None]
    S[:, 0, 1:] = mu_bar[:, None]
    S[:, 1:, 0] = mu_bar[:, None]
    S[:, 0, 0] = mu
    return S


# ---------------------------------------------------------------------------------------
# a chunk


class _LazyScenarios(Sequence):
    """The runs' scenarios of a lowered batch, built (by the per-run path) when read: a
    sweep reads only the metrics."""

    def __init__(self, make: Callable[[int], Scenario], n: int) -> None:
        self._make, self._n = make, n
        self._done: dict[int, Scenario] = {}

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i):
        if isinstance(i, slice):
            return tuple(self[j] for j in range(*i.indices(self._n)))
        j = range(self._n)[i]
        if j not in self._done:
            self._done[j] = self._make(j)
        return self._done[j]

    def __iter__(self) -> Iterator[Scenario]:
        return (self[j] for j in range(self._n))

    def __repr__(self) -> str:
        return f"<{self._n} scenarios, built when read>"


@dataclass(frozen=True)
class LoweredChunk:
    """A chunk's runs ready for the engine.

    Attributes
    ----------
    batches : tuple of (ndarray of int, CompiledBatch)
        Kinematic runs: their row numbers in the chunk and their batch, one per batch key
        (:func:`batch_key`), rows in chunk order.
    scenarios : tuple of (ndarray of int, tuple of Scenario)
        Runs of another plant, per batch key: their rows and scenarios (a driver of
        :func:`clustersync.sim.simulate` runs them).
    fallback : int
        Runs lowered by the per-run path (their template was refused, or a check did not
        pass them).
    """

    batches: tuple[tuple[np.ndarray, CompiledBatch], ...]
    scenarios: tuple[tuple[np.ndarray, tuple[Scenario, ...]], ...]
    fallback: int


#: A sweep's per-run path: (overrides, seed or None, name or None) → Scenario, raising the
#: sweep's error for a bad run.
Build = Callable[[Mapping[str, Any], int | None, str | None], Scenario]


class SweepLowering:
    """A sweep's runs as engine arrays: vectorised checks and lowering by chunk.

    Parameters
    ----------
    fields : sequence of str
        The varied dotted paths, in the order of the points' values.
    build : callable
        The per-run path: ``build(overrides, seed, name)`` → the validated Scenario of the
        base with ``overrides`` (seed and name None: the base's), raising a
        :class:`~clustersync.scenario.ScenarioError` that names the field for a bad one.

    Notes
    -----
    Without column fields there is nothing to lower by columns (:attr:`has_columns` is
    false): the caller keeps its per-run path.
    """

    def __init__(self, fields: Sequence[str], build: Build) -> None:
        self.fields = tuple(fields)
        self.column, self.structural = split_fields(self.fields)
        self._build = build
        self._ci = [self.fields.index(f) for f in self.column]
        self._si = [self.fields.index(f) for f in self.structural]
        self._templates: dict[str, _Template | None] = {}

    @property
    def has_columns(self) -> bool:
        """Whether any varied field is a column field."""
        return bool(self.column)

    def _template(self, key: str, over: Mapping[str, Any]) -> _Template | None:
        """The group's template, None when the scenario refuses it (its runs then go the
        per-run path); only the base's is kept (a sweep may have a group per point)."""
        if key in self._templates:
            return self._templates[key]
        try:
            tpl = _Template(self._build(over, None, None))
        except ScenarioError:
            tpl = None
        if not over:
            self._templates[key] = tpl
        return tpl

    def _groups(self, points: Sequence[tuple]) -> dict[str, tuple[dict, list[int]]]:
        """Rows by structural values: key → (structural overrides, rows)."""
        if not self._si:
            return {"": ({}, list(range(len(points))))}
        out: dict[str, tuple[dict, list[int]]] = {}
        for j, p in enumerate(points):
            vals = [p[i] for i in self._si]
            key = json.dumps(vals)
            if key not in out:
                out[key] = (dict(zip(self.structural, vals, strict=True)), [])
            out[key][1].append(j)
        return out

    def _checked(self, points: Sequence[tuple], rows: list[int], tpl: _Template | None
                 ) -> tuple[np.ndarray, dict[str, _Col]]:
        if tpl is None or not all(tpl.applies(f) for f in self.column):
            return np.zeros(len(rows), dtype=bool), {}
        vals = {f: [points[j][i] for j in rows] for f, i in zip(self.column, self._ci,
                                                                strict=True)}
        return tpl.columns(vals)

    def check_alone(self, field: str, values: Sequence[Any]) -> np.ndarray | None:
        """Which values of one field, each set alone on the base, are definitely valid.

        Parameters
        ----------
        field : str
            A varied path.
        values : sequence
            Its values.

        Returns
        -------
        ndarray of bool or None
            None when ``field`` is not a column field (check each value by the per-run
            path); False entries too.
        """
        if column_path(field) is None:
            return None
        tpl = self._template("", {})
        if tpl is None or not tpl.applies(field):
            return np.zeros(len(values), dtype=bool)
        return tpl.columns({field: list(values)})[0]

    def check(self, points: Sequence[tuple]) -> np.ndarray:
        """Which points are definitely valid (the rest: check by the per-run path).

        Parameters
        ----------
        points : sequence of tuple
            Values in :attr:`fields` order.

        Returns
        -------
        ndarray of bool, shape (len(points),)
        """
        ok = np.zeros(len(points), dtype=bool)
        for key, (over, rows) in self._groups(points).items():
            ok[rows] = self._checked(points, rows, self._template(key, over))[0]
        return ok

    def lower(self, points: Sequence[tuple], seeds: Sequence[int], names: Sequence[str]
              ) -> LoweredChunk:
        """Lower a chunk's runs.

        Parameters
        ----------
        points : sequence of tuple
            Each run's values, in :attr:`fields` order.
        seeds : sequence of int
            Each run's seed.
        names : sequence of str
            Each run's scenario name.

        Returns
        -------
        LoweredChunk
        """
        def make(j: int) -> Scenario:
            return self._build(dict(zip(self.fields, points[j], strict=True)), int(seeds[j]),
                               names[j])

        seeds_ok = np.array([0 <= int(x) < 2**63 for x in seeds], dtype=bool)
        parts: dict[tuple, list] = {}   # batch key → [(rows, arrays)]
        others: dict[tuple, list] = {}  # batch key → [(row, scenario)]
        fallback = 0
        for key, (over, rows) in self._groups(points).items():
            tpl = self._template(key, over)
            ok, cols = self._checked(points, rows, tpl)
            ok &= seeds_ok[rows]
            rows_a = np.array(rows, dtype=np.intp)
            if tpl is not None and tpl.s.plant == "kinematic" and ok.any():
                parts.setdefault(batch_key(tpl.s), []).append(
                    (rows_a[ok], tpl.rows(cols, np.flatnonzero(ok))))
            elif tpl is not None and ok.any():
                others.setdefault(batch_key(tpl.s), []).extend(
                    (j, make(j)) for j in rows_a[ok].tolist())
            for j in rows_a[~ok].tolist():  # the per-run path: raises for a bad run
                fallback += 1
                s = make(j)
                if s.plant == "kinematic":
                    parts.setdefault(batch_key(s), []).append(
                        (np.array([j], dtype=np.intp), _Template(s).rows({}, np.zeros(1,
                                                                                  np.intp))))
                else:
                    others.setdefault(batch_key(s), []).append((j, s))
        keys = sorted(set(parts) | set(others), key=lambda k: min(
            [int(r.min()) for r, _ in parts.get(k, [])] + [j for j, _ in others.get(k, [])]))
        batches, scen = [], []
        for k in keys:
            if k in parts:
                batches.append(self._merge(parts[k], seeds, make))
            if k in others:
                got = sorted(others[k], key=lambda t: t[0])
                scen.append((np.array([j for j, _ in got], dtype=np.intp),
                             tuple(s for _, s in got)))
        return LoweredChunk(tuple(batches), tuple(scen), fallback)

    @staticmethod
    def _merge(parts: list, seeds: Sequence[int], make: Callable[[int], Scenario]
               ) -> tuple[np.ndarray, CompiledBatch]:
        """One batch from the parts of one batch key, rows in chunk order; sizes as
        compile_batch gives them for these runs (widest trajectory, most disturbance and
        obstacle rows, longest history and delay)."""
        rows = np.concatenate([r for r, _ in parts])
        order = np.argsort(rows, kind="stable")
        rows = rows[order]

        def cat(get, pad_axis: int | None = None) -> np.ndarray:
            arrs = [get(a) for _, a in parts]
            if pad_axis is not None:
                width = max(x.shape[pad_axis] for x in arrs)
                out = []
                for x in arrs:
                    if x.shape[pad_axis] < width:
                        shape = list(x.shape)
                        shape[pad_axis] = width - x.shape[pad_axis]
                        x = np.concatenate([x, np.zeros(shape, x.dtype)], axis=pad_axis)
                    out.append(x)
                arrs = out
            return np.ascontiguousarray(np.concatenate(arrs, axis=0)[order])

        a0 = parts[0][1]
        P0 = a0["params"]
        params = ControllerParams(**{f: (P0["dt"] if f == "dt" else cat(lambda a, f=f:
                                                                         a["params"][f]))
                                     for f in ControllerParams._fields})
        n_sub, sensing, delay = cat(lambda a: a["n_sub"]), cat(lambda a: a["sensing"]), \
            cat(lambda a: a["delay"])
        capture = cat(lambda a: a["capture"])
        dt = a0["dt"]
        # history_length reads the largest latency and capture period of the batch
        worst = _Rates(float(sensing[:, 2].max()), float(capture[int(np.argmax(
            sensing[:, 3]))]))
        sd = np.array([int(seeds[j]) for j in rows.tolist()], dtype=np.int64)
        keys = seed_keys(sd)
        n, n_steps = a0["initial_poses"].shape[1], a0["n_steps"]
        batch = CompiledBatch(
            _LazyScenarios(lambda i: make(int(rows[i])), len(rows)), sd, n, n_steps, n_sub,
            dt, cat(lambda a: a["coeffs"], 2), params, cat(lambda a: a["plant"]), sensing,
            cat(lambda a: a["dists"], 1), delay, keys, cat(lambda a: a["initial_poses"]),
            history_length([worst], dt, n_sub), ring_size(int(delay.max()) + 1),
            cat(lambda a: a["safety"]), cat(lambda a: a["obstacles"], 1))
        return rows, batch


@dataclass(frozen=True)
class _Rates:
    """The two sensing numbers :func:`clustersync.batch.history_length` reads, as a
    scenario would give them (the batch's largest latency and its slowest capture)."""

    latency: float
    capture_rate_hz: float

    @property
    def sensing(self) -> _Rates:
        return self

    @property
    def controller(self) -> _Rates:
        return self

    @property
    def rate_hz(self) -> float:  # pragma: no cover - capture_rate_hz is never 0
        return self.capture_rate_hz
