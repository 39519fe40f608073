"""The (μ̄, β̄) gain map: the paper's interval, the true S_G ≻ 0 region, and simulations.

Used by ``clustersync gains --map``. Each grid point is a simulation of the base scenario
with those couplings (metrics only); "converged" means every error group ends below its
settling threshold (:mod:`clustersync.metrics`) within the simulated time.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from .errors import RangeError
from .scenario import Scenario, with_duration
from .stability import certify_gains


def gain_grid(base: Scenario, points: int = 13, span: float = 1.1
              ) -> tuple[np.ndarray, np.ndarray, list[Scenario]]:
    """Scenarios on a square grid of (μ̄, β̄) = span·β·[−1, 1]².

    Parameters
    ----------
    base : Scenario
        Supplies everything but the couplings; its coupling must be the paper pattern
        (``auto`` or ``paper``), whose μ̄, β̄ the grid sets as they are (unscaled).
    points : int
        Grid points per axis, ≥ 2.
    span : float
        Half-width of the grid in units of β (``controller.beta_g``), > 0.

    Returns
    -------
    mu_bar, beta_bar : ndarray, (points,)
        Grid axes.
    scenarios : list of Scenario
        Row-major over (μ̄, β̄).
    """
    if int(points) < 2:
        raise RangeError(f"points: expected an integer >= 2, got {points!r}")
    if not span > 0:
        raise RangeError(f"span: expected a value > 0, got {span!r}")
    c = base.controller
    if c.coupling.kind in ("graph", "matrix"):
        raise RangeError(f"controller.coupling.kind: the (μ̄, β̄) map needs the paper's S_G "
                         f"pattern, got kind = {c.coupling.kind!r} (S_G given in full)")
    b = c.beta_g
    axis = np.linspace(-span * b, span * b, int(points))
    # the axes are S_G's entries as they are: no 2/(n − 1) scaling of the auto coupling
    paper = replace(c, coupling=replace(c.coupling, kind="paper"))
    scen = [replace(base, name=f"{base.name}-mu_bar{i}-beta_bar{j}",
                    controller=replace(paper, mu_bar=float(mb), beta_bar=float(bb)),
                    outputs=replace(base.outputs, figures=False))
            for i, mb in enumerate(axis) for j, bb in enumerate(axis)]
    return axis, axis.copy(), scen


def gain_map(base: Scenario, out: str | Path, points: int = 13, duration: float | None = None,
             progress: bool | None = None) -> tuple[Path, str]:
    """Simulate the (μ̄, β̄) grid and draw the map.

    Parameters
    ----------
    base : Scenario
        Base scenario (its gains' μ and β are kept).
    out : str or Path
        Directory for ``gain_map.png``/``.svg`` and ``gain_map.csv``.
    points : int
        Grid points per axis.
    duration : float, optional
        Simulated time per point (s); default the scenario's.
    progress : bool, optional
        Progress bars (the grid's; the one-time compile's, which defaults to on when
        stderr is a terminal).

    Returns
    -------
    path : Path
        The PNG written.
    summary : str
        Counts of converged points inside and outside S_G ≻ 0 and the paper's interval.
    """
    import pandas as pd

    from .plotting import plot_gain_map, save_figures
    from .sim import simulate, warm_up

    if duration is not None:
        base = with_duration(base, duration)
    mu_bar, beta_bar, scen = gain_grid(base, points)
    # a cold numba cache would otherwise be ~1 min of silence before the grid's bar
    warm_up(base, parallel=len(scen) >= 64, progress=progress)  # simulate's own threshold
    result = simulate(scen, record=False, progress=progress)
    conv = np.array([m.converged for m in result.metrics]).reshape(len(mu_bar), -1)
    rows = []
    for s, m in zip(scen, result.metrics, strict=True):
        cert = certify_gains(s.gains(), n=s.robots.count, L=s.controller.L)
        rows.append({"mu_bar": s.controller.mu_bar, "beta_bar": s.controller.beta_bar,
                     "S_G_positive_definite": bool(cert.condition("G2").satisfied),
                     "in_paper_interval": bool(cert.in_paper_interval),
                     "converged": m.converged, "diverged": m.diverged,
                     "tracking_final": m["tracking_final"], "centroid_final": m["centroid_final"]})
    table = pd.DataFrame(rows)
    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    table.to_csv(outdir / "gain_map.csv", index=False)
    c = base.controller
    fig = plot_gain_map(mu_bar, beta_bar, conv, beta_g=c.beta_g, mu=c.mu, L=c.L,
                        n=base.robots.count)
    written = save_figures({"gain_map": fig}, outdir, ("png", "svg"))

    def count(mask):
        sub = table[mask]
        return f"{int(sub.converged.sum())}/{len(sub)}"

    pd_ = table.S_G_positive_definite
    pi = table.in_paper_interval
    summary = (f"gain map ({len(table)} runs of {base.duration:g} s): converged where S_G ≻ 0 "
               f"{count(pd_)}, where S_G is not ≻ 0 {count(~pd_)}; inside the paper's interval "
               f"but S_G not ≻ 0: {count(pi & ~pd_)}")
    return written["gain_map.png"], summary
