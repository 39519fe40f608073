"""Metrics of recorded steps, computed with the simulator's kernels."""

from __future__ import annotations

import numpy as np

from ..._jit import kernel
from ...controllers import Diagnostics, make_workspace, stack_params
from ...engine import EngineState
from ...engine import account_step as _account_step
from ...errors import ShapeError
from ...metrics import empty_accumulators, finalize


@kernel(cache=False)  # inlines engine._signals: a cached copy could outlive an edit of it
def _replay_kernel(st, D, P, t, dt, sig, ws, acc):
    """The simulator's metric accumulation over recorded steps (as ``engine.run_steps``
    does after each step): step k is row k of ``st.poses`` (true poses) and of ``D``; one
    configuration in ``P``."""
    for k in range(t.shape[0]):
        _account_step(k, k, t[k], dt, st, D, P, sig, ws, acc)


def replay_metrics(scenario, t: np.ndarray, poses: np.ndarray,
                   diagnostics: Diagnostics) -> dict[str, float]:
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
    dict of str to float
        As :func:`clustersync.metrics.finalize`; ``peak_wheel_speed_applied`` is NaN (the
        robots' wheel speeds are not in the bag).
    """
    n = scenario.robots.count
    P = stack_params([scenario.controller.config(n, scenario.robot())])
    T = len(t)
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    if poses.shape != (T, n, 3):
        raise ShapeError(f"poses: expected ({T}, {n}, 3), got {poses.shape}")
    D = Diagnostics(*(np.ascontiguousarray(a) for a in diagnostics))
    z = np.zeros
    # only .poses is read by the signals; the other arrays are placeholders of the right type
    st = EngineState(poses=poses, wheels=z((1, n, 2)), measured=z((1, n, 3)),
                     next_capture=z(1, dtype=np.int64), ctrl=z((1, 5 * n)),
                     ctrl_next=z((1, 5 * n)), cmd=z((1, n, 2)), cmd_ring=z((1, 1, n, 2)),
                     history=z((1, 1, n, 9)), cd=z((1, 3, 2 * n)), acc=z((1, 1)))
    acc = empty_accumulators(1)[0]
    dt = 1.0 / scenario.controller.rate_hz
    _replay_kernel(st, D, P, np.ascontiguousarray(t, dtype=np.float64), dt, np.empty(6),
                   make_workspace(n), acc)
    out = finalize(acc, dt, (T - 1) * dt)
    out["peak_wheel_speed_applied"] = float("nan")  # a robot's wheel speeds are not logged
    return out
