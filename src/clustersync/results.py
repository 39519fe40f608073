"""The result of a simulated batch: :class:`SimulationResult` (time series and metrics).

Layer: batch lowering and results. It may import the core math, the scenario package, the
engine and :mod:`clustersync.batch`; its plotting and table helpers import the outputs
lazily, when called.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from . import metrics as M
from .batch import CompiledBatch
from .controllers import (
    Diagnostics,
)
from .errors import RangeError
from .kinematics import cluster_names
from .safety import F_ACTIVE, F_BARRIER, F_CHANGE, F_INFEASIBLE, F_STALLED
from .scenario import Scenario

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd


@dataclass(frozen=True)
class SafetyRecord:
    """The safety filter's signals of every recorded step (:mod:`clustersync.safety`).

    Attributes
    ----------
    change : ndarray, (B, T, n)
        ‖ż_i − ż_i^nom‖: how much the filter changed each robot's point-ahead velocity (m/s).
    barrier : ndarray, (B, T, n)
        Each robot's smallest barrier slack (m): point-ahead distance minus the safe distance
        to the other robots and obstacles; inf without constraints or with the filter off.
    active : ndarray of int, (B, T, n)
        Active constraints involving each robot.
    infeasible : ndarray of bool, (B, T)
        Steps whose QP had no solution (the robots were stopped).
    stalled : ndarray of bool, (B, T, n)
        Robots stalled (standing against their nominal command for the stall time).
    """

    change: np.ndarray
    barrier: np.ndarray
    active: np.ndarray
    infeasible: np.ndarray
    stalled: np.ndarray

    def map(self, f: Callable[[np.ndarray], np.ndarray]) -> SafetyRecord:
        """The same record with ``f`` applied to every field (e.g. a slice).

        Parameters
        ----------
        f : callable
            Takes one field's array, returns its replacement.

        Returns
        -------
        SafetyRecord
        """
        return SafetyRecord(*(f(getattr(self, k)) for k in
                              ("change", "barrier", "active", "infeasible", "stalled")))

    @classmethod
    def from_outputs(cls, out: np.ndarray) -> SafetyRecord:
        """The record of the engine's filter outputs.

        Parameters
        ----------
        out : ndarray, shape (B, T, n, safety.F_COLS)
            :attr:`clustersync.engine.SafetyInputs.record`.

        Returns
        -------
        SafetyRecord
        """
        return cls(out[..., F_CHANGE].copy(), out[..., F_BARRIER].copy(),
                   out[..., F_ACTIVE].astype(np.int64), out[..., 0, F_INFEASIBLE] > 0.5,
                   out[..., F_STALLED] > 0.5)


@dataclass(frozen=True)
class SimulationResult:
    """Time series and metrics of a batch of simulated runs.

    Attributes
    ----------
    scenarios : tuple of Scenario
        The scenario of each run (B runs).
    seeds : ndarray of int64, (B,)
        Seed of each run.
    t : ndarray, (T,)
        Control instants (s).
    poses : ndarray, (B, T, n, 3) or None
        True poses (m, m, rad), None when not recorded.
    measured : ndarray, (B, T, n, 3) or None
        Motion-capture poses the controller used.
    diagnostics : Diagnostics or None
        Every controller signal, arrays of shape (B, T, ...).
    metrics : sequence of Metrics
        One :class:`clustersync.metrics.Metrics` (:func:`clustersync.metrics.finalize`) per
        run: from the kinematic engine a :class:`clustersync.metrics.MetricsTable`, which
        builds a run's Metrics when it is first read and holds every metric as a column
        (``result.metrics.columns``); a tuple from the other drivers.
    safety : SafetyRecord or None
        The safety filter's signals of every step, when recorded by a driver that runs the
        filter (None otherwise, and for runs without it they hold the filter-off values).
    """

    scenarios: tuple[Scenario, ...]
    seeds: np.ndarray
    t: np.ndarray
    poses: np.ndarray | None
    measured: np.ndarray | None
    diagnostics: Diagnostics | None
    metrics: Sequence[M.Metrics]
    safety: SafetyRecord | None = None

    @property
    def n_runs(self) -> int:
        """Number of runs B."""
        return len(self.scenarios)

    @property
    def n_robots(self) -> int:
        """Robots per run n."""
        return self.scenarios[0].robots.count

    @property
    def dt(self) -> float:
        """Control period (s)."""
        return 1.0 / self.scenarios[0].controller.rate_hz

    def run(self, i: int) -> SimulationResult:
        """The single-run result of run ``i``.

        Parameters
        ----------
        i : int
            Run index, 0 ≤ i < B.

        Returns
        -------
        SimulationResult
        """
        if not -self.n_runs <= i < self.n_runs:
            raise RangeError(f"run: expected an index in [0, {self.n_runs}), got {i}")
        sl = slice(i, i + 1) if i != -1 else slice(-1, None)

        def pick(a):
            return None if a is None else a[sl]

        diag = None if self.diagnostics is None else self.diagnostics.map(lambda a: a[sl])
        safe = None if self.safety is None else self.safety.map(lambda a: a[sl])
        return replace(self, scenarios=self.scenarios[sl], seeds=self.seeds[sl],
                       poses=pick(self.poses), measured=pick(self.measured), diagnostics=diag,
                       metrics=self.metrics[sl], safety=safe)

    def metrics_table(self):
        """Metrics as a pandas DataFrame, one row per run (index: scenario name).

        Returns
        -------
        pandas.DataFrame
        """
        import pandas as pd

        df = pd.DataFrame(M.MetricsTable.of(self.metrics).columns)
        df.insert(0, "seed", self.seeds)
        df.insert(0, "scenario", [s.name for s in self.scenarios])
        return df

    def to_dataframe(self, run: int = 0):
        """Every recorded time series of one run as a wide DataFrame (one row per step).

        Parameters
        ----------
        run : int
            Run index.

        Returns
        -------
        pandas.DataFrame
            Columns ``t``, true poses ``x_i, y_i, q_i``, measured ``x_meas_i`` …, and every
            diagnostic (``c_<name>``, ``c_d_<name>``, ``e_c_<name>``, ``e_x_i``, ``e_y_i``,
            ``e_q_i``, ``delta_x_i``, ``v_i``, ``omega_i``, ``wheel_right_i``,
            ``saturated_i`` …), and with the safety filter on ``filter_change_i``,
            ``filter_barrier_i``, ``filter_active_i``, ``filter_stalled_i`` and
            ``filter_infeasible``; robots numbered from 1.
        """
        return timeseries_frame(self, run)

    def plot(self, run: int = 0, kinds: Sequence[str] | None = None):
        """Figures like the paper's for one run (see :func:`clustersync.plotting.figures`).

        Parameters
        ----------
        run : int
            Run index.
        kinds : sequence of str, optional
            Subset of the figure names; default all.

        Returns
        -------
        dict of str to matplotlib.figure.Figure
        """
        from .plotting import figures

        return figures(self, run=run, kinds=kinds)


def _result(batch: CompiledBatch, st, D, record: bool, rec_p, rec_m,
            sf=None) -> SimulationResult:
    B, T = len(batch.scenarios), batch.n_steps
    mets = M.MetricsTable.from_accumulators(st.acc, batch.dt)
    t = np.arange(T) * batch.dt
    if not record:
        return SimulationResult(batch.scenarios, batch.seeds, t, None, None, None, mets)
    diag = D.map(lambda a: a.reshape(B, T, *a.shape[1:]))
    safe = None if sf is None else SafetyRecord.from_outputs(sf.record)
    return SimulationResult(batch.scenarios, batch.seeds, t, rec_p, rec_m, diag, mets, safe)


def merge_results(parts: Sequence[SimulationResult],
                  order: Sequence[tuple[int, int]]) -> SimulationResult:
    """One result from the results of several drivers (a batch split by plant).

    Parameters
    ----------
    parts : sequence of SimulationResult
        The parts, with equal time axes.
    order : sequence of (int, int)
        For run i of the merged result: (part, run within that part).

    Returns
    -------
    SimulationResult
        Recorded only if every part is.
    """
    def pick(get):
        return np.concatenate([get(parts[p])[j:j + 1] for p, j in order], axis=0)

    rec = all(p.poses is not None for p in parts)
    diag = None
    if rec:
        fields = [pick(lambda r, f=f: getattr(r.diagnostics, f))
                  for f in type(parts[0].diagnostics)._fields]
        diag = type(parts[0].diagnostics)(*fields)
    return SimulationResult(
        tuple(parts[p].scenarios[j] for p, j in order),
        np.array([parts[p].seeds[j] for p, j in order], dtype=np.int64), parts[0].t,
        pick(lambda r: r.poses) if rec else None, pick(lambda r: r.measured) if rec else None,
        diag, tuple(parts[p].metrics[j] for p, j in order),
        SafetyRecord(*(pick(lambda r, f=f: getattr(r.safety, f))
                       for f in ("change", "barrier", "active", "infeasible", "stalled")))
        if rec and all(p.safety is not None for p in parts) else None)


def check_run(result: SimulationResult, run: int, needs: str | None = None) -> None:
    """The one check of a run index, and of a recording where one is needed.

    Parameters
    ----------
    result : SimulationResult
        The result.
    run : int
        Run index, 0 ≤ run < B.
    needs : str, optional
        What needs the time series (e.g. ``"figures"``): then a result simulated with
        ``record=False`` is refused, naming it.

    Raises
    ------
    RangeError
        A bad index, or no time series when ``needs`` is given.
    """
    if needs is not None and (result.poses is None or result.diagnostics is None
                              or result.measured is None):
        raise RangeError(f"result: time series were not recorded (simulate(record=False)); "
                         f"{needs} need record=True")
    if not isinstance(run, (int, np.integer)) or not 0 <= run < result.n_runs:
        raise RangeError(f"run: expected an index in [0, {result.n_runs}), got {run!r}")


def _robot_cols(prefix: str, arr: np.ndarray, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Columns ``{prefix}{name}_{i}`` from an array of shape (T, n[, k])."""
    out = {}
    n = arr.shape[1]
    for i in range(n):
        if arr.ndim == 2:
            out[f"{prefix}_{i + 1}"] = arr[:, i]
        else:
            for k, nm in enumerate(names):
                out[f"{prefix}{nm}_{i + 1}"] = arr[:, i, k]
    return out


def timeseries_frame(result: SimulationResult, run: int = 0) -> pd.DataFrame:
    """Wide table of one run's time series (see :meth:`SimulationResult.to_dataframe`).

    Parameters
    ----------
    result : SimulationResult
        A result recorded with ``record=True``.
    run : int
        Run index.

    Returns
    -------
    pandas.DataFrame
    """
    import pandas as pd

    check_run(result, run, needs="time-series tables")
    D = result.diagnostics
    names = cluster_names(result.n_robots, result.scenarios[run].definition)
    cols: dict[str, np.ndarray] = {"t": result.t}
    xyq = ("x", "y", "q")
    cols |= _robot_cols("", result.poses[run], xyq)
    cols |= _robot_cols("", result.measured[run], tuple(f"{a}_meas" for a in xyq))
    for field in ("c", "c_d", "e_c"):
        arr = getattr(D, field)[run]
        cols |= {f"{field}_{nm}": arr[:, j] for j, nm in enumerate(names)}
    cols |= _robot_cols("", D.r_d[run], ("x_d", "y_d"))
    cols |= _robot_cols("", D.rdot_d[run], ("xdot_d", "ydot_d"))
    cols |= _robot_cols("", D.e[run], ("e_x", "e_y"))
    cols |= _robot_cols("", D.delta[run], ("delta_x", "delta_y"))
    cols |= _robot_cols("", D.wheels[run], ("wheel_right", "wheel_left"))
    for field in ("q_d", "omega_d", "e_q", "v_raw", "omega_raw", "v", "omega", "saturated",
                  "ref_clamped"):
        cols |= _robot_cols(field, getattr(D, field)[run], ())
    S = result.safety
    if S is not None and result.scenarios[run].safety.enabled:
        for field in ("change", "barrier", "active", "stalled"):
            cols |= _robot_cols(f"filter_{field}", getattr(S, field)[run], ())
        cols["filter_infeasible"] = S.infeasible[run]
    return pd.DataFrame(cols)
