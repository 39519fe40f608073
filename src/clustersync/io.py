"""Reading and writing results: time-series tables, metrics JSON, run directories.

A run directory holds ``scenario.toml`` (the resolved scenario, every default spelled out),
``metrics.json`` (metrics with the package version, seed and git commit when known),
``timeseries.parquet`` (one row per control step), and the figures as PNG/SVG.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .results import check_run, timeseries_frame

if TYPE_CHECKING:  # pragma: no cover

    from .results import SimulationResult


def git_commit(path: Path | None = None) -> str | None:
    """The git commit of the working tree at ``path`` (default: this package), or None.

    Parameters
    ----------
    path : Path, optional
        A directory inside the repository.

    Returns
    -------
    str or None
    """
    where = Path(path) if path else Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True,
                             text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def metrics_document(result: SimulationResult, run: int = 0) -> dict:
    """The ``metrics.json`` content of one run: metrics plus provenance.

    Parameters
    ----------
    result : SimulationResult
    run : int

    Returns
    -------
    dict
        ``{"scenario", "seed", "clustersync_version", "git_commit", "duration", "dt",
        "robots", "definition", "metrics": {...}}`` (``robots``: the robot count n,
        ``definition``: the cluster definition, ``"triangle"``, ``"pair"`` or ``"frame"``,
        which names the shape variables of the time series); non-finite metrics (e.g. an
        unsettled settling time, or ``min_clearance`` without obstacles) are None,
        ``converged`` and ``diverged`` are booleans (JSON true / false). A MuJoCo run adds
        ``"contacts"``: the contact counts from MuJoCo's contact list.
    """
    from ._version import __version__

    mets = {k: (v if isinstance(v, bool) or np.isfinite(v) else None)
            for k, v in result.metrics[run].as_dict().items()}
    return {
        "scenario": result.scenarios[run].name,
        "seed": int(result.seeds[run]),
        "clustersync_version": __version__,
        "git_commit": git_commit(),
        "duration": float(result.t[-1]),
        "dt": result.dt,
        "robots": result.scenarios[run].robots.count,
        "definition": result.scenarios[run].definition,
        "metrics": mets,
    } | _contacts(result, run)


def _contacts(result: SimulationResult, run: int) -> dict:
    """MuJoCo's contact counts of the run (a physics result's ``contacts``), if any."""
    contacts = getattr(result, "contacts", None)
    if contacts is None:
        return {}
    doc = contacts[run].as_dict()
    return {"contacts": {k: (v if not isinstance(v, float) or np.isfinite(v) else None)
                         for k, v in doc.items()}}


def write_run(result: SimulationResult, directory: str | Path, run: int = 0, *,
              figures: bool | None = None, formats: tuple[str, ...] | None = None,
              timeseries: bool | None = None, video: bool | None = None,
              progress: bool | None = None) -> dict[str, Path]:
    """Write one run's result directory.

    Parameters
    ----------
    result : SimulationResult
        Recorded result.
    directory : str or Path
        Created if missing; existing files are overwritten.
    run : int
        Run index.
    figures : bool, optional
        Override the scenario's ``[outputs]``.
    formats : tuple of str, optional
        Figure formats, default the scenario's (png, svg).
    timeseries, video : bool, optional
        Override the scenario's ``[outputs]``.
    progress : bool, optional
        Progress bar while the video renders; default when stderr is a terminal.

    Returns
    -------
    dict of str to Path
        What was written, by name.
    """
    from .scenario import dump_scenario

    check_run(result, run)
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    scen = result.scenarios[run]
    o = scen.outputs
    written: dict[str, Path] = {}
    p = out / "scenario.toml"
    p.write_text(dump_scenario(scen), encoding="utf-8")
    written["scenario"] = p
    p = out / "metrics.json"
    p.write_text(json.dumps(metrics_document(result, run), indent=2) + "\n", encoding="utf-8")
    written["metrics"] = p
    if o.timeseries if timeseries is None else timeseries:
        p = out / "timeseries.parquet"
        timeseries_frame(result, run).to_parquet(p, index=False)
        written["timeseries"] = p
    if o.figures if figures is None else figures:
        from .figurefiles import write_figures

        written |= write_figures(result, out, run, formats=formats or o.formats)
    if o.video if video is None else video:
        from .render import animate

        written["video"] = animate(result, out / "animation", run=run, progress=progress)
    return written
