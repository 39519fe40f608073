"""Command-line registration of the bag commands: ``clustersync analyze``.

``clustersync run --bag DIR`` (the export of a simulated run) is registered by
:func:`add_run_options` and carried out by :func:`export_from_run`, which ``cmd_run`` calls.
"""

from __future__ import annotations

import csv
from pathlib import Path


def cmd_analyze(args) -> int:
    """`clustersync analyze`: metrics and figures of a bag, like a simulation result."""
    from ..hardware.bag import has_summary, read_bag, repair_bag
    from ..io import write_run
    from ._common import metrics_summary

    bag = Path(args.bag)
    if args.repair:
        info = repair_bag(bag)
        print(f"repaired {bag}: {info['messages']} messages kept, {info['bytes_cut']} "
              f"damaged bytes cut, summary and index "
              f"{'rebuilt' if info['reindexed'] else 'already present'}")
    result = read_bag(bag)
    if not has_summary(bag):
        print(f"note: {bag} has no MCAP summary (its writer was killed): it reads here, but "
              "indexed readers such as Foxglove need `clustersync analyze --repair`")
    s = result.scenarios[0]
    print(f"bag {bag}: scenario {s.name}, {len(result.t)} control steps over "
          f"{result.t[-1]:.3g} s, {len(result.events)} events")
    print(metrics_summary(result.metrics[0]))
    out = Path(args.out) if args.out else Path("clustersync-out") / f"analyze-{bag.name}"
    written = write_run(result, out, figures=False if args.no_figures else None)
    if result.events:
        p = out / "events.csv"
        with open(p, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["t", "event"])
            w.writerows((f"{t:.9f}", text) for t, text in result.events)
        written["events"] = p
    print(f"wrote {len(written)} files to {out}/")
    return 0


def add_run_options(parser) -> None:
    """Add ``--bag DIR`` to the ``run`` parser.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The ``run`` subparser.
    """
    parser.add_argument("--bag", metavar="DIR",
                        help="also export the run as a rosbag2 (MCAP) bag with the bridge's "
                             "topics (a new directory; read it with `clustersync analyze`)")


def check_run_options(args) -> None:
    """Refuse ``run --bag DIR`` before simulating when DIR exists already.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed ``run`` arguments.

    Raises
    ------
    BagError
        DIR exists.
    """
    bag = getattr(args, "bag", None)
    if bag and Path(bag).exists():
        from ..hardware.bag import BagError

        raise BagError(f"--bag {bag}: exists already; give a new directory")


def export_from_run(args, result) -> None:
    """Carry out ``run --bag``: export ``result`` and say where (no-op without --bag).

    Parameters
    ----------
    args : argparse.Namespace
        Parsed ``run`` arguments.
    result : SimulationResult
        The simulated run.
    """
    if getattr(args, "bag", None):
        from ..hardware.bag import export_bag

        path = export_bag(result, args.bag)
        print(f"wrote bag {path}/")


def add_commands(sub) -> None:
    """Add this module's subcommands to the ``clustersync`` parser.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers of :func:`clustersync.cli.build_parser`.
    """
    a = sub.add_parser(
        "analyze", help="metrics and figures of a rosbag2 (MCAP) log of a bridge run",
        description="Read a bag written by `clustersync bridge` or `clustersync run --bag`, "
                    "print the same metrics table as `clustersync run` and write the same "
                    "result directory (scenario.toml, metrics.json, timeseries.parquet, "
                    "figures), plus events.csv when the run logged watchdog/safety events.")
    a.add_argument("bag", help="bag directory (rosbag2: metadata.yaml + .mcap) or .mcap file")
    a.add_argument("--out", help="output directory (default clustersync-out/analyze-<bag>)")
    a.add_argument("--no-figures", action="store_true", help="skip the figures")
    a.add_argument("--repair", "--recover", dest="repair", action="store_true",
                   help="first repair, in place, a bag whose writer was killed: cut a write "
                        "torn by the kill back to the last complete record, rebuild the MCAP "
                        "summary and index (schemas, channels, statistics, chunk indexes, "
                        "summary offsets) that indexed readers such as Foxglove need, by "
                        "rewriting the file and atomically replacing it, and rewrite "
                        "metadata.yaml. A bag that has its summary keeps its file")
    a.set_defaults(func=cmd_analyze)
