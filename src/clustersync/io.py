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

from .kinematics import CLUSTER_NAMES

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from .results import SimulationResult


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

    from .errors import RangeError

    if result.poses is None or result.diagnostics is None:
        raise RangeError("result: time series were not recorded (simulate(record=False))")
    check_run(result, run)
    D = result.diagnostics
    names = CLUSTER_NAMES[result.n_robots]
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
    return pd.DataFrame(cols)


def check_run(result: SimulationResult, run: int) -> None:
    """Raise :class:`RangeError` naming ``run`` unless 0 ≤ run < B.

    Parameters
    ----------
    result : SimulationResult
    run : int
    """
    from .errors import RangeError

    if not isinstance(run, (int, np.integer)) or not 0 <= run < result.n_runs:
        raise RangeError(f"run: expected an index in [0, {result.n_runs}), got {run!r}")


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
        "metrics": {...}}``; non-finite metrics (e.g. an unsettled settling time) are None,
        ``converged`` and ``diverged`` are booleans (JSON true / false).
    """
    from . import __version__

    mets = {k: (v if isinstance(v, bool) or np.isfinite(v) else None)
            for k, v in result.metrics[run].as_dict().items()}
    return {
        "scenario": result.scenarios[run].name,
        "seed": int(result.seeds[run]),
        "clustersync_version": __version__,
        "git_commit": git_commit(),
        "duration": float(result.t[-1]),
        "dt": result.dt,
        "metrics": mets,
    }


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
        from .plotting import figures as make_figures
        from .plotting import save_figures

        figs = make_figures(result, run=run)
        written |= save_figures(figs, out, formats or o.formats)
    if o.video if video is None else video:
        from .render import animate

        written["video"] = animate(result, out / "animation", run=run, progress=progress)
    return written
