"""Metrics of recorded steps, computed with the simulator's kernels."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..._jit import kernel
from ...batch import safety_tables
from ...controllers import Diagnostics, make_workspace, stack_params
from ...engine import account_safety as _account_safety
from ...engine import account_step as _account_step
from ...errors import ShapeError
from ...metrics import Metrics, empty_accumulators, finalize
from ...safety import F_COLS


@kernel(cache=False)  # inlines engine._signals: a cached copy could outlive an edit of it
def _replay_kernel(poses, D, P, t, dt, sig, ws, acc, safety, table, filt):
    """The engine's accounting stages over recorded steps: step k is row k of ``poses``
    (true poses) and of ``D``; one configuration in ``P``; the filter's outputs ``filt``
    (not in a bag) as with the filter off."""
    for k in range(t.shape[0]):
        _account_step(k, k, t[k], dt, poses, D, P, sig, ws, acc)
        _account_safety(t[k], dt, poses[k], safety, table, filt, acc)


def replay_metrics(scenario, t: np.ndarray, poses: np.ndarray,
                   diagnostics: Diagnostics) -> Metrics:
    """Metrics of recorded steps, computed as the simulator computes them.

    Parameters
    ----------
    scenario : Scenario
        Supplies the controller configuration (mode, S_G) and the control period.
    t : ndarray, (T,)
        Step times (s).
    poses : ndarray, (T, n, 3)
        True poses at the steps (for a robot run: the motion-capture poses).
    diagnostics : Diagnostics
        Arrays (T, ...) of the steps.

    Returns
    -------
    Metrics
        As :func:`clustersync.metrics.finalize`; ``peak_wheel_speed_applied`` is NaN (the
        robots' wheel speeds are not in the bag).
    """
    n = scenario.robots.count
    P = stack_params([scenario.controller_config()])
    T = len(t)
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    if poses.shape != (T, n, 3):
        raise ShapeError(f"poses: expected ({T}, {n}, 3), got {poses.shape}")
    D = diagnostics.map(np.ascontiguousarray)
    acc = empty_accumulators(1)[0]
    dt = 1.0 / scenario.controller.rate_hz
    safety, tables = safety_tables([scenario], [scenario.robot()])
    filt = np.zeros((n, F_COLS))
    _replay_kernel(poses, D, P, np.ascontiguousarray(t, dtype=np.float64), dt, np.empty(6),
                   make_workspace(n), acc, safety[0], tables[0], filt)
    out = finalize(acc, dt, (T - 1) * dt)
    # a robot's wheel speeds and the filter's signals are not logged: unknown, not 0
    nan = float("nan")
    return replace(out, peak_wheel_speed_applied=nan, filter_active_time=nan,
                   infeasible_steps=nan, stalls=nan)
