"""``raven2-twin report``: a Markdown report with PNG figures from the JSON reports of
``floors``, ``crosscheck`` and ``sequential`` (experiments.report); every figure and table comes
from the files given, each named with the command that made it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.cli import add_mkdir_option, check_input, check_output_folder, plain


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``report`` subcommand."""
    p = subparsers.add_parser("report", help="a Markdown report with figures from floors, crosscheck or sequential JSON",
                              description=plain(__doc__))
    p.add_argument("results", type=Path, nargs="+", metavar="RESULTS.json",
                   help="JSON written by 'raven2-twin floors', 'crosscheck' or 'sequential' (one or more)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="folder for report.md and its PNG figures (required)")
    add_mkdir_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write the report and print its path."""
    for path in args.results:
        check_input(path, "RESULTS.json")
    check_output_folder(args.out, "--out", args.mkdir)
    from experiments.report import write_report

    print(write_report(args.results, args.out))
    return 0
