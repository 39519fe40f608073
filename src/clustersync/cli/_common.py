"""Helpers shared by the commands (internal): tables, the metrics summary and its safety lines,
scenario loading with ``--set``, the certificate lines and the output directory check.
"""

from __future__ import annotations

import math
import os
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path

from ..errors import ClusterSyncError

EXIT_FAIL = 1

EXIT_USAGE = 2

EXIT_INTERNAL = 3

#: Width the text output fits in (characters).
WIDTH = 100


def _table(rows: Sequence[Sequence[object]], header: Sequence[str]) -> str:
    """A plain aligned text table."""
    def fmt(x):
        if isinstance(x, float):
            if math.isnan(x):
                return "–"
            return f"{x:.4g}"
        return str(x)

    cells = [[fmt(c) for c in header]] + [[fmt(c) for c in r] for r in rows]
    widths = [max(len(r[j]) for r in cells) for j in range(len(header))]
    lines = ["  ".join(c.rjust(w) if j else c.ljust(w) for j, (c, w) in
                       enumerate(zip(r, widths, strict=True))) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def metrics_summary(metrics: Mapping[str, float | bool]) -> str:
    """Text table of one run's metrics: a row per error group, then the extras.

    Parameters
    ----------
    metrics : Metrics or mapping of str to float
        From :func:`clustersync.metrics.finalize` (any mapping with its names will do).

    Returns
    -------
    str
    """
    from ..metrics import GROUPS, UNITS

    rows = [(g, UNITS[g], metrics[f"{g}_iae"], metrics[f"{g}_rms"], metrics[f"{g}_max"],
             metrics[f"{g}_final"], metrics[f"{g}_settling_time"]) for g in GROUPS]
    text = _table(rows, ("error", "unit", "IAE", "RMS", "max", "final", "settling (s)"))
    applied = metrics["peak_wheel_speed_applied"]
    wheels = (f"saturation time {metrics['saturation_time']:.3g} s, peak wheel speed "
              f"commanded {metrics['peak_wheel_speed_commanded']:.3g} rad/s"
              + ("" if math.isnan(applied) else f", applied {applied:.3g} rad/s"))
    verdict = (f"Lyapunov V(52) final {metrics['lyapunov_final']:.3g} m², rises on "
               f"{100 * metrics['lyapunov_rise_fraction']:.1f} % of steps; "
               f"{'converged' if metrics['converged'] else 'NOT converged'}"
               f"{' (DIVERGED)' if metrics['diverged'] else ''}")
    return "\n".join((text, wheels, verdict))


def _value(x: float, unit: str = "", none: str = "–") -> str:
    """A metric for the summary: ``–`` when unknown (NaN), ``none`` when infinite."""
    if math.isnan(x):
        return "–"
    if math.isinf(x):
        return none
    return f"{x:.3g}{' ' + unit if unit else ''}"


def _count(x: float, noun: str) -> str:
    if math.isnan(x):
        return f"– {noun}s"
    return f"{x:g} {noun}{'' if x == 1 else 's'}"


def safety_summary(metrics: Mapping[str, float | bool], *, filter_on: bool,
                   plan=None) -> str:
    """The safety lines of a run's summary (a run with the filter on or with obstacles).

    Parameters
    ----------
    metrics : Metrics or mapping of str to float
        One run's metrics (:data:`clustersync.metrics.SAFETY` names).
    filter_on : bool
        Whether the run's scenario has ``[safety] enabled = true``.
    plan : clustersync.avoidance.ClearancePlan, optional
        The cluster-level plan, summarised on a third line (its events, smallest κ,
        largest |ψ| in degrees, the planned desired positions' min clearance).

    Returns
    -------
    str
        ``safety: min pair distance … m, min clearance … m, N collisions, N steps below
        the margin``, then ``safety filter: on, active … s, N infeasible steps, N stalls``
        (or ``safety filter: off``); ``–`` marks a metric that is not known (a bag),
        ``none`` a clearance without obstacles.
    """
    first = (f"safety: min pair distance {_value(metrics['min_pair_distance'], 'm')}, "
             f"min clearance {_value(metrics['min_clearance'], 'm', 'none (no obstacles)')}"
             f", {_count(metrics['collisions'], 'collision')}, "
             f"{_count(metrics['clearance_violations'], 'step')} below the margin")
    if filter_on:
        second = (f"safety filter: on, active {_value(metrics['filter_active_time'], 's')}, "
                  f"{_count(metrics['infeasible_steps'], 'infeasible step')}, "
                  f"{_count(metrics['stalls'], 'stall')}")
    else:
        second = "safety filter: off ([safety] enabled = false)"
    lines = [first, second]
    if plan is not None:
        ev = plan.events
        text = (f"cluster policy: {len(ev)} event{'' if len(ev) == 1 else 's'}"
                + (f", κ down to {min(e.kappa for e in ev):.3g}, ψ up to "
                   f"{math.degrees(max(abs(e.psi) for e in ev)):.3g}°" if ev else "")
                + f", planned min clearance {_value(plan.min_clearance, 'm', 'none')}"
                + (", κ_min reached" if plan.kappa_min_reached else "")
                + ("" if plan.cleared else " (not cleared everywhere: the filter does the rest)"))
        lines.append(text)
    return "\n".join(textwrap.fill(x, WIDTH, subsequent_indent="  ") for x in lines)


def _out_dir(given: str | None, default: Path, flag: str = "--out") -> Path:
    """The output directory, created now so a bad one is refused before any simulation."""
    out = Path(given) if given else default
    try:
        if out.exists() and not out.is_dir():
            raise ClusterSyncError(f"{flag} {out}: exists and is not a directory")
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ClusterSyncError(f"{flag} {out}: cannot create the directory: "
                               f"{exc.strerror or exc}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise ClusterSyncError(f"{flag} {out}: the directory is not writable")
    return out


def _load(name: str | None, sets: Sequence[str] = ()):
    from ..scenario import default_scenario, load_scenario, parse_override, with_overrides

    s = default_scenario() if name is None else load_scenario(name)
    over = {}
    for text in sets:
        path, values = parse_override(text)
        if len(values) != 1:
            raise ClusterSyncError(f"--set {path}: expected one value here (lists of values "
                                   "are for `clustersync compare`)")
        over[path] = values[0]
    # one run: keep the scenario's name (and output folder) unless --set name=… renames it
    return with_overrides(s, {"name": s.name, **over}) if over else s


def _certificate(s):
    from ..stability import certify_gains, straight_time
    from ..trajectories import check_feasibility

    c, traj, n = s.controller, s.trajectory_object(), s.robots.count
    feas = check_feasibility(traj, s.duration, robot=s.robot(), gains=c.gains(n), L=c.L,
                             v_min=c.v_min, speed_fraction=c.ref_speed_fraction)
    cert = certify_gains(c.gains(n), n=n, L=c.L, omega_peak=feas.peak_omega,
                         dt=c.dt, mode=c.mode, straight=straight_time(traj, s.duration))
    return cert, feas


def _print_certificate_line(cert) -> None:
    print(f"gain certificate: {'PASS' if cert.verdict else 'FAIL'} — {cert.reasons[0]}")
    for r in cert.reasons[1:]:
        print(textwrap.fill(r, WIDTH, initial_indent="  - ", subsequent_indent="    "))
