"""The ``clustersync`` command line: run, compare, gains, reproduce, sweep, scenarios, …

Every command has ``--help``. Bad input (a scenario file with an unknown key, a value out of
range, an unknown override path, an unusable ``--out``, a run too large for the memory …)
prints a one-line ``error: …`` naming the field and exits with code 2, without a traceback,
before anything is simulated. Exit codes: 0 success (``gains``: the certificate passes),
1 ``gains``: the certificate fails, 2 bad input, 3 an internal error (a bug: please report
it; ``CLUSTERSYNC_DEBUG=1`` shows the traceback), 130 interrupted.

Layer: the top. The package holds the entry point and parser (here), the simulation
commands (``commands``), the bridge and virtual-robot commands (``bridge``) and the bag
commands (``bag``), with their shared helpers (``_common``). It may import every other
layer; nothing in clustersync imports it.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from ..errors import ClusterSyncError
from ._common import EXIT_INTERNAL, EXIT_USAGE, metrics_summary
from .commands import cmd_compare, cmd_gains, cmd_reproduce, cmd_run, cmd_scenarios, cmd_sweep

__all__ = ["build_parser", "main", "metrics_summary"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``clustersync`` command.

    Returns
    -------
    argparse.ArgumentParser
    """
    from .._version import __version__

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
    from .bag import add_run_options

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

    g = sub.add_parser("gains", help="print the gain certificate (G1–G8, and the Floquet "
                                     "test in mode B) of a scenario",
                       description="Evaluate the paper's stability conditions G1–G8 for the "
                                   "scenario's gains and trajectory and, in mode B with a "
                                   "periodic reference, the exact Floquet certificate "
                                   "(multipliers, rate, verdict, rate-optimal k). Exit code 1 "
                                   "if G1–G8 fail, or if in mode B the Floquet verdict is "
                                   "FAIL or UNDAMPED.")
    common(g, out="gains-<name>")
    g.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                   help="override a scenario field (repeatable)")
    g.add_argument("--map", action="store_true",
                   help="draw the (mu_bar, beta_bar) plane: paper interval, true S_G > 0 "
                        "region and simulated convergence of a grid")
    g.add_argument("--grid", type=int, default=13, help="grid points per axis for --map")
    g.add_argument("--duration", type=float, default=150.0,
                   help="simulated seconds per grid point for --map")
    g.add_argument("--monodromy", action="store_true",
                   help="also estimate the Floquet multipliers of the full closed loop in the "
                        "scenario's mode (one batch through the engine over one period)")
    g.add_argument("--json", action="store_true",
                   help="print one JSON object (certificate, feasibility, floquet, "
                        "monodromy, exit_code) instead of the text")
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
                    help="local worker threads (default: CPU count; 1 = one chunk at a time)")
    sw.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                    help="run the chunks on an existing Dask scheduler")
    sw.add_argument("--dask-local", type=int, metavar="N",
                    help="start a Dask LocalCluster of N workers on 127.0.0.1")
    bar = sw.add_mutually_exclusive_group()
    bar.add_argument("--progress", dest="progress", action="store_true", default=None)
    bar.add_argument("--no-progress", dest="progress", action="store_false")
    sw.set_defaults(func=cmd_sweep)

    from . import bag, bridge

    bridge.add_commands(sub)  # bridge, virtual-robots
    bag.add_commands(sub)  # analyze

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
