"""What this process may run in parallel (internal): its usable cores, and whether it may
fork worker processes. One answer for every place that forks (the compile process of a
cold start, the figure workers)."""

from __future__ import annotations

import multiprocessing as mp
import os

__all__ = ["can_fork", "usable_cores"]


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one).

    Returns
    -------
    int
        At least 1.
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def can_fork() -> bool:
    """Whether this process may fork children: ``fork`` exists (not Windows), and it is not
    a daemonic process (a Dask or ``multiprocessing.Pool`` worker), which may not have any.

    Returns
    -------
    bool
    """
    return "fork" in mp.get_all_start_methods() and not mp.current_process().daemon
