"""The result of a simulated batch: :class:`SimulationResult` (time series and metrics).

Layer: batch lowering and results. It may import the core math, the scenario package, the
engine and :mod:`clustersync.batch`; its plotting and table helpers import the outputs
lazily, when called.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from . import metrics as M
from .batch import CompiledBatch
from .controllers import (
    Diagnostics,
)
from .errors import RangeError
from .scenario import Scenario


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
    metrics : tuple of Metrics
        One :class:`clustersync.metrics.Metrics` (:func:`clustersync.metrics.finalize`) per
        run.
    """

    scenarios: tuple[Scenario, ...]
    seeds: np.ndarray
    t: np.ndarray
    poses: np.ndarray | None
    measured: np.ndarray | None
    diagnostics: Diagnostics | None
    metrics: tuple[M.Metrics, ...]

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
        return replace(self, scenarios=self.scenarios[sl], seeds=self.seeds[sl],
                       poses=pick(self.poses), measured=pick(self.measured), diagnostics=diag,
                       metrics=self.metrics[sl])

    def metrics_table(self):
        """Metrics as a pandas DataFrame, one row per run (index: scenario name).

        Returns
        -------
        pandas.DataFrame
        """
        import pandas as pd

        df = pd.DataFrame([m.as_dict() for m in self.metrics])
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
            ``saturated_i`` …); robots numbered from 1.
        """
        from .io import timeseries_frame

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


def _result(batch: CompiledBatch, st, D, record: bool, rec_p, rec_m) -> SimulationResult:
    B, T = len(batch.scenarios), batch.n_steps
    duration = (T - 1) * batch.dt
    mets = tuple(M.finalize(st.acc[b], batch.dt, duration) for b in range(B))
    t = np.arange(T) * batch.dt
    if not record:
        return SimulationResult(batch.scenarios, batch.seeds, t, None, None, None, mets)
    diag = D.map(lambda a: a.reshape(B, T, *a.shape[1:]))
    return SimulationResult(batch.scenarios, batch.seeds, t, rec_p, rec_m, diag, mets)
