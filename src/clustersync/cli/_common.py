"""Helpers shared by the commands (internal): tables, the metrics summary, scenario loading with
``--set``, the certificate lines and the output directory check.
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
