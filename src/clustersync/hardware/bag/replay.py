"""Metrics of recorded steps, computed with the simulator's kernels."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..._jit import kernel
from ...controllers import Diagnostics, make_workspace, stack_params
from ...engine import account_step as _account_step
from ...errors import ShapeError
from ...metrics import Metrics, empty_accumulators, finalize


@kernel(cache=False)  # inlines engine._signals: a cached copy could outlive an edit of it
def _replay_kernel(poses, D, P, t, dt, sig, ws, acc):
    """The engine's accounting stage over recorded steps: step k is row k of ``poses``
    (true poses) and of ``D``; one configuration in ``P``."""
    for k in range(t.shape[0]):
        _account_step(k, k, t[k], dt, poses, D, P, sig, ws, acc)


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
    _replay_kernel(poses, D, P, np.ascontiguousarray(t, dtype=np.float64), dt, np.empty(6),
                   make_workspace(n), acc)
    out = finalize(acc, dt, (T - 1) * dt)
    # a robot's wheel speeds are not logged: the applied peak is unknown, not 0
    return replace(out, peak_wheel_speed_applied=float("nan"))
