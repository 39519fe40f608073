"""The ``clustersync`` command line: run, compare, gains, reproduce, sweep, scenarios, …

Every command has ``--help``. Bad input (a scenario file with an unknown key, a value out of
range, an unknown override path, an unusable ``--out``, a run too large for the memory …)
prints a one-line ``error: …`` naming the field and exits with code 2, without a traceback,
before anything is simulated. Exit codes: 0 success (``gains``: the certificate passes),
1 ``gains``: the certificate fails, 2 bad input, 3 an internal error (a bug: please report
it; ``CLUSTERSYNC_DEBUG=1`` shows the traceback), 130 interrupted.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import sys
import textwrap
from collections.abc import Sequence
from pathlib import Path

from .errors import ClusterSyncError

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


def metrics_summary(metrics: dict[str, float]) -> str:
    """Text table of one run's metrics: a row per error group, then the extras.

    Parameters
    ----------
    metrics : dict of str to float
        From :func:`clustersync.metrics.finalize`.

    Returns
    -------
    str
    """
    from .metrics import GROUPS, UNITS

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
    from .scenario import default_scenario, load_scenario, parse_override, with_overrides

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
    from .stability import certify_gains, straight_time
    from .trajectories import check_feasibility

    c, traj = s.controller, s.trajectory_object()
    feas = check_feasibility(traj, s.duration, robot=s.robot(), gains=c.gains(), L=c.L,
                             v_min=c.v_min, speed_fraction=c.ref_speed_fraction)
    cert = certify_gains(c.gains(), n=s.robots.count, L=c.L, omega_peak=feas.peak_omega,
                         dt=c.dt, mode=c.mode, straight=straight_time(traj, s.duration))
    return cert, feas


def _print_certificate_line(cert) -> None:
    print(f"gain certificate: {'PASS' if cert.verdict else 'FAIL'} — {cert.reasons[0]}")
    for r in cert.reasons[1:]:
        print(textwrap.fill(r, WIDTH, initial_indent="  - ", subsequent_indent="    "))


def cmd_run(args) -> int:
    """`clustersync run`: simulate one scenario, print metrics, write its directory."""
    from ._jit import warm_up
    from .hardware.bag_cli import check_run_options, export_from_run
    from .io import write_run
    from .sim import check_memory, simulate

    warm_up(progress=args.progress)  # a first run compiles for ~45 s: say so, with a bar
    s = _load(args.scenario, args.set)
    warm_up(s, progress=args.progress)  # the physics kernels, if plant = "mujoco"
    check_run_options(args)  # refuse an existing --bag directory before simulating
    if args.seed is not None:
        from dataclasses import replace

        from .scenario import ScenarioError

        if not 0 <= args.seed < 2**63:
            raise ScenarioError(f"(--seed) expected an integer in [0, 2**63), got {args.seed}",
                                "seed")
        s = replace(s, seed=args.seed)
    figures = s.outputs.figures and not args.no_figures
    video = args.video or s.outputs.video
    record = figures or video or s.outputs.timeseries or getattr(args, "bag", None) is not None
    check_memory([s], record=record, writes_timeseries=s.outputs.timeseries)
    out = _out_dir(args.out, Path("clustersync-out") / s.name)
    cert, feas = _certificate(s)
    print(f"scenario {s.name}: {s.description}".rstrip(": "))
    _print_certificate_line(cert)
    if not feas.ok:
        for r in feas.reasons:
            print(f"feasibility: {r}")
    result = simulate(s, progress=args.progress, record=record)
    print(metrics_summary(result.metrics[0]))
    mujoco_video = s.plant == "mujoco" and video  # a MuJoCo top-view render
    written = write_run(result, out, figures=figures, timeseries=s.outputs.timeseries,
                        video=video and not mujoco_video, progress=args.progress)
    if mujoco_video:
        from .physics import render_video

        written["video"] = render_video(result, out / "animation", progress=args.progress)
    print(f"wrote {len(written)} files to {out}/")
    export_from_run(args, result)  # prints "wrote bag DIR/"
    return 0


def _variants(base, sets: Sequence[str]):
    from .scenario import parse_override, with_overrides

    parsed = [parse_override(t) for t in sets]
    if not parsed:
        raise ClusterSyncError("compare: give at least one --set PATH=VALUE[,VALUE...]")
    out = []
    for combo in itertools.product(*(vals for _, vals in parsed)):
        over = {path: v for (path, _), v in zip(parsed, combo, strict=True)}
        label = ", ".join(f"{p.split('.')[-1]}={v}" for p, v in over.items())
        out.append((label, with_overrides(base, over)))
    return out


def cmd_compare(args) -> int:
    """`clustersync compare`: run the variants of --set side by side."""
    from ._jit import warm_up
    from .plotting import overlay_title, plot_overlay, save_figures
    from .sim import check_memory, simulate

    warm_up(progress=args.progress)
    base = _load(args.scenario)
    variants = _variants(base, args.set)
    check_memory([s for _, s in variants], record=True)
    out = _out_dir(args.out, Path("clustersync-out") / f"compare-{base.name}")
    result = simulate([s for _, s in variants], progress=args.progress)
    keys = ["tracking_iae", "centroid_iae", "orientation_iae", "shape_iae", "sync_iae",
            "tracking_final", "centroid_final", "shape_final", "tracking_settling_time",
            "saturation_time", "converged"]
    rows = [[k, *[result.metrics[i][k] for i in range(len(variants))]] for k in keys]
    print(_table(rows, ["metric", *[lab for lab, _ in variants]]))
    fig = plot_overlay([(lab, result, i) for i, (lab, _) in enumerate(variants)],
                       title=overlay_title(base.name, args.set))
    written = save_figures({"overlay": fig}, out, base.outputs.formats)
    table = result.metrics_table()
    table.insert(1, "variant", [lab for lab, _ in variants])
    table.to_csv(out / "metrics.csv", index=False)
    print(f"wrote {len(written) + 1} files to {out}/")
    return 0


def cmd_gains(args) -> int:
    """`clustersync gains`: print the certificate; with --map, the gain map."""
    s = _load(args.scenario, args.set)
    if args.map:
        if not 2 <= args.grid <= 101:
            raise ClusterSyncError(f"--grid: expected an integer in [2, 101], got {args.grid}")
        steps = args.duration * s.controller.rate_hz
        if not (0 < args.duration <= 1e5 and steps >= 10):
            raise ClusterSyncError(f"--duration: expected a time in (0, 1e5] s of at least 10 "
                                   f"control periods, got {args.duration}")
        out = _out_dir(args.out, Path("clustersync-out") / f"gains-{s.name}")
    cert, feas = _certificate(s)
    print(cert.summary())
    print(feas.summary())
    if args.map:
        from .gainmap import gain_map

        path, summary = gain_map(s, out, points=args.grid, duration=args.duration,
                                 progress=args.progress)
        print(summary)
        print(f"wrote {path}")
    return 0 if cert.verdict else EXIT_FAIL


def cmd_reproduce(args) -> int:
    """`clustersync reproduce`: the reproduction report."""
    from ._jit import warm_up
    from .report import reproduce

    warm_up(progress=args.progress)
    out = _out_dir(args.out, Path("clustersync-out/reproduce"))
    docs = _out_dir(args.docs, Path("docs"), "--docs") if args.docs else None
    paths = reproduce(out, docs=docs,
                      quick=args.quick, progress=args.progress)
    for p in paths:
        print(f"wrote {p}")
    return 0


def cmd_sweep(args) -> int:
    """`clustersync sweep`: run (or resume) a parameter sweep."""
    from .sweep import describe, load_sweep, run_sweep

    spec = load_sweep(args.sweep)
    print(describe(spec))
    if args.scheduler and args.dask_local:
        raise ClusterSyncError("--scheduler and --dask-local: give one or the other")
    out = _out_dir(args.out, Path("clustersync-out") / f"sweep-{spec.name}")
    res = run_sweep(spec, out, workers=args.workers, scheduler=args.scheduler,
                    dask_local=args.dask_local, progress=args.progress is not False)
    import pandas as pd

    table = pd.read_parquet(res.table)
    print(f"{len(table)} runs ({res.ran} chunk(s) simulated, {res.skipped} already done): "
          f"{int(table.converged.sum())} converged, {int(table.diverged.sum())} diverged")
    print(f"wrote {res.table} and {len(res.figures)} figure files to {out}/")
    return 0


def cmd_scenarios(args) -> int:
    """`clustersync scenarios`: list the shipped scenarios."""
    from .scenario import list_scenarios

    rows = list_scenarios()
    first = max(len(name) for name, _ in rows)
    room = max(20, WIDTH - first - 2)
    lines = [f"{'name'.ljust(first)}  description", f"{'-' * first}  {'-' * room}"]
    for name, text in rows:
        wrapped = textwrap.wrap(text, room) or [""]
        lines.append(f"{name.ljust(first)}  {wrapped[0]}")
        lines += [f"{'':{first}}  {more}" for more in wrapped[1:]]
    print("\n".join(lines))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``clustersync`` command.

    Returns
    -------
    argparse.ArgumentParser
    """
    from . import __version__

    p = argparse.ArgumentParser(
        prog="clustersync",
        description="Synchronized cluster-space formation control of TurtleBot3 robots "
                    "(Arteaga-Escamilla et al., JIRS 2021): simulate, compare, certify gains.")
    p.add_argument("--version", action="version", version=f"clustersync {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def common(sp, scenario_optional=True, out="<name>"):
        if scenario_optional:
            sp.add_argument("scenario", nargs="?", default=None,
                            help="scenario file (.toml) or shipped name (see `clustersync "
                                 "scenarios`); default: the embedded paper experiment")
        sp.add_argument("--out", help=f"output directory (default clustersync-out/{out}, "
                                      "<name> = the scenario's name)")
        bar = sp.add_mutually_exclusive_group()
        bar.add_argument("--progress", dest="progress", action="store_true", default=None,
                         help="always show a progress bar")
        bar.add_argument("--no-progress", dest="progress", action="store_false",
                         help="never show a progress bar")

    r = sub.add_parser("run", help="simulate one scenario and write its result directory",
                       description="Simulate a scenario, print a metrics summary and write "
                                   "scenario.toml, metrics.json, timeseries.parquet and figures.")
    common(r)
    r.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                   help="override a scenario field, e.g. controller.mu_bar=-0.2 (repeatable)")
    r.add_argument("--seed", type=int, help="random seed (default: the scenario's)")
    r.add_argument("--video", action="store_true",
                   help="also write an MP4 (or GIF) animation (a MuJoCo top-view render "
                        "when plant = \"mujoco\")")
    r.add_argument("--no-figures", action="store_true", help="skip the figures")
    from .hardware.bag_cli import add_run_options

    add_run_options(r)  # --bag DIR
    r.set_defaults(func=cmd_run)

    c = sub.add_parser("compare", help="run variants of a scenario side by side",
                       description="Run the cartesian product of the --set values, print a "
                                   "side-by-side metrics table and write overlay figures.")
    c.add_argument("scenario", help="scenario file or shipped name")
    common(c, scenario_optional=False, out="compare-<name>")
    c.add_argument("--set", action="append", default=[], metavar="PATH=V1,V2,...",
                   required=True, help="field and values, e.g. controller.mu_bar=0,-0.3")
    c.set_defaults(func=cmd_compare)

    g = sub.add_parser("gains", help="print the gain certificate (G1–G6) of a scenario",
                       description="Evaluate the paper's stability conditions for the "
                                   "scenario's gains and trajectory. Exit code 1 if they fail.")
    common(g, out="gains-<name>")
    g.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                   help="override a scenario field (repeatable)")
    g.add_argument("--map", action="store_true",
                   help="draw the (mu_bar, beta_bar) plane: paper interval, true S_G > 0 "
                        "region and simulated convergence of a grid")
    g.add_argument("--grid", type=int, default=13, help="grid points per axis for --map")
    g.add_argument("--duration", type=float, default=150.0,
                   help="simulated seconds per grid point for --map")
    g.set_defaults(func=cmd_gains)

    rp = sub.add_parser("reproduce", help="reproduce the paper's claims: S1–S6 × modes A/B × "
                                          "synchronized/uncoupled, as a report page")
    rp.add_argument("--out", default="clustersync-out/reproduce",
                    help="directory for the report and its figures")
    rp.add_argument("--docs", default=None,
                    help="also write results.md and its figures into this directory "
                         "(e.g. docs)")
    rp.add_argument("--quick", action="store_true", help="shorter runs (for tests)")
    bar = rp.add_mutually_exclusive_group()
    bar.add_argument("--progress", dest="progress", action="store_true", default=None)
    bar.add_argument("--no-progress", dest="progress", action="store_false")
    rp.set_defaults(func=cmd_reproduce)

    sw = sub.add_parser("sweep", help="run a parameter sweep (grid and/or random) over any "
                                      "scenario field",
                        description="Run a sweep file: a base scenario, a grid and/or random "
                                    "samples over dotted scenario fields, N seeds per point. "
                                    "Results go to results.parquet (a row per run); rerunning "
                                    "skips the chunks already on disk.")
    sw.add_argument("sweep", help="sweep file (.toml); see clustersync.sweep for the format")
    sw.add_argument("--out", help="output directory (default clustersync-out/sweep-<name>)")
    sw.add_argument("--workers", type=int, default=None,
                    help="local worker processes (default: CPU count; 1 = in this process)")
    sw.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                    help="run the chunks on an existing Dask scheduler")
    sw.add_argument("--dask-local", type=int, metavar="N",
                    help="start a Dask LocalCluster of N workers on 127.0.0.1")
    bar = sw.add_mutually_exclusive_group()
    bar.add_argument("--progress", dest="progress", action="store_true", default=None)
    bar.add_argument("--no-progress", dest="progress", action="store_false")
    sw.set_defaults(func=cmd_sweep)

    from .hardware import bag_cli, bridge_cli

    bridge_cli.add_commands(sub)  # bridge, virtual-robots
    bag_cli.add_commands(sub)  # analyze

    sc = sub.add_parser("scenarios", help="list the shipped scenarios")
    sc.set_defaults(func=cmd_scenarios)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``clustersync`` command.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit code: 0 success, 1 a check failed (``gains``), 2 bad input, 3 internal error.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ClusterSyncError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except MemoryError:
        print("error: out of memory: shorten the run (duration), lower controller.rate_hz, "
              "or set outputs.timeseries = false", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # output piped into `head`: not an error
        sys.stderr.close()
        return 0
    except OSError as exc:  # e.g. --out names an existing file, or a read-only folder
        where = f" {exc.filename}:" if exc.filename else ""
        print(f"error:{where} {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:  # pragma: no cover - interactive
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: one line, and a code distinct from a failed check
        if os.environ.get("CLUSTERSYNC_DEBUG"):
            raise
        print(f"error: internal error, please report it: {type(exc).__name__}: {exc} "
              "(CLUSTERSYNC_DEBUG=1 shows the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
