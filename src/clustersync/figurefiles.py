"""Writing a run's figures to files, on every core.

A run's standard figures take about 3 s to draw and save as PNG and SVG, most of it
matplotlib's layout and rendering, one figure at a time on one core: the largest part of
a warm ``clustersync run``. :func:`write_figures` builds and saves each figure in a forked
worker process (the result is inherited, not pickled), so on this project's 2-core
machines the figures take about half as long. Where ``fork`` does not exist (Windows,
macOS's default), inside a daemonic process (a Dask or ``multiprocessing.Pool`` worker,
which may not have children) or when one worker is asked for, it draws them in this
process, one by one; the files are the same either way.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING

from ._platform import can_fork, usable_cores
from .errors import RangeError

if TYPE_CHECKING:  # pragma: no cover
    from .results import SimulationResult

__all__ = ["FIGURE_FORMATS", "write_figures"]

#: The file formats :func:`write_figures` writes.
FIGURE_FORMATS = ("png", "svg", "pdf")

# The job a forked worker reads: set in the parent just before the pool forks, so the
# children inherit it (a SimulationResult of a long run is hundreds of MB to pickle).
_JOB: tuple | None = None


def _write_one(name: str) -> dict[str, Path]:
    """Build figure ``name`` of the job and write it in every format (worker or serial)."""
    from .plotting import figures, save_figures

    result, run, out, formats, dpi = _JOB  # type: ignore[misc]
    fig = figures(result, run, [name])
    try:
        return save_figures(fig, out, formats, dpi)
    finally:
        fig[name].clear()  # a worker is reused for the next figure: free this one's artists


def write_figures(result: SimulationResult, directory: str | Path, run: int = 0, *,
                  kinds: Sequence[str] | None = None,
                  formats: Sequence[str] = ("png", "svg"), dpi: int = 150,
                  workers: int | None = None) -> dict[str, Path]:
    """Build and write the standard figures of one run, one figure per worker process.

    Parameters
    ----------
    result : SimulationResult
        Recorded result.
    directory : str or Path
        Created if missing; existing files are overwritten.
    run : int
        Run index.
    kinds : sequence of str, optional
        Figure names (:data:`clustersync.plotting.FIGURE_KINDS` and
        :data:`~clustersync.plotting.SAFETY_FIGURE_KINDS`); default those that apply to the
        run (:func:`clustersync.plotting.figure_kinds`).
    formats : sequence of str
        Any of png, svg, pdf.
    dpi : int
        Raster resolution, 10–1200.
    workers : int, optional
        Worker processes, 1–64; default one per core, at most one per figure. 1 draws in
        this process.

    Returns
    -------
    dict of str to Path
        ``"<name>.<format>"`` → path, in the order of ``kinds``.

    Raises
    ------
    RangeError
        An unknown figure or format, a figure that does not apply to the run, a ``dpi`` or
        ``workers`` out of range.
    """
    global _JOB
    from .plotting import _MAKERS, FIGURE_KINDS, SAFETY_FIGURE_KINDS, figure_kinds
    from .results import check_run

    check_run(result, run, needs="figures")
    names = list(figure_kinds(result, run) if kinds is None else kinds)
    bad = [k for k in names if k not in _MAKERS]
    if bad:
        raise RangeError(f"kinds: unknown figure(s) {bad}; expected some of "
                         f"{list(FIGURE_KINDS + SAFETY_FIGURE_KINDS)}")
    bad = [f for f in formats if f not in FIGURE_FORMATS]
    if bad:
        raise RangeError(f"formats: expected some of {', '.join(FIGURE_FORMATS)}, got {bad}")
    if isinstance(dpi, bool) or not isinstance(dpi, int) or not 10 <= dpi <= 1200:
        raise RangeError(f"dpi: expected an integer in [10, 1200], got {dpi!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or not 1 <= workers <= 64):
        raise RangeError(f"workers: expected an integer in [1, 64], got {workers!r}")
    if not names:
        return {}
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    n_workers = min(len(names), usable_cores()) if workers is None else min(workers, len(names))
    _JOB = (result, run, out, tuple(formats), dpi)
    try:
        if n_workers <= 1 or not can_fork():
            parts = [_write_one(k) for k in names]
        else:
            with ProcessPoolExecutor(n_workers, mp_context=mp.get_context("fork")) as pool:
                parts = list(pool.map(_write_one, names))
    finally:
        _JOB = None
    written: dict[str, Path] = {}
    for part in parts:
        written |= part
    return written
