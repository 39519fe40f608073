"""Command-line registration of the hardware commands (filled in by the hardware modules)."""

from __future__ import annotations


def add_commands(sub) -> None:
    """Add this module's subcommands to the ``clustersync`` parser.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers of :func:`clustersync.cli.build_parser`.
    """
