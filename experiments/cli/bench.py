"""``raven2-twin bench``: throughput of the twin (physics, batched engine, autonomous mode,
reference loop), the detector's inference latency and the command line's start-up time
(``cli_help_s``)."""

from __future__ import annotations

import argparse
import os
import platform
from pathlib import Path

import numpy as np

from experiments.benchmarks.throughput import benchmark, cli_help_seconds
from experiments.cli import add_mkdir_option, check_output
from experiments.jsonio import json_text, write_json
from twin.params import LOADS
from twin.rig import RIGS


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``bench`` subcommand."""
    p = subparsers.add_parser("bench", help="measure twin throughput, detector latency and command-line start-up")
    p.add_argument("--json", type=Path, default=None, metavar="FILE.json", help="also write the figures as JSON (default: none)")
    p.add_argument("--load", choices=list(LOADS), default="500g", help="load condition of the benchmark trials (default 500g)")
    p.add_argument("--seconds", type=float, default=10.0, metavar="S",
                   help="simulated seconds per batched trial (default 10)")
    p.add_argument("--threads", type=int, default=None, help="threads for the batched engine (default: all cores)")
    p.add_argument("--repeats", type=int, default=3, metavar="N",
                   help="rounds of (mj_step rate, batched, autonomous), the figures their medians (default 3)")
    p.add_argument("--no-latency", action="store_true", help="skip the detector inference latency (default: measure it)")
    p.add_argument("--rig", choices=list(RIGS), default=None,
                   help="the RAVEN software build the engines run (twin.rig; default: the shipped parameter file's)")
    p.add_argument("--cli-only", action="store_true",
                   help="measure only the command line's start-up (cli_help_s, a few seconds; default: everything)")
    add_mkdir_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print (and optionally save) the figures."""
    check_output(args.json, "--json", args.mkdir)
    if not (np.isfinite(args.seconds) and args.seconds > 0):
        raise ValueError(f"--seconds must be a positive number of seconds, got {args.seconds}")
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {args.threads}")
    if args.repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {args.repeats}")
    if args.cli_only:
        ignored = [flag for flag, given in (("--load", args.load != "500g"), ("--seconds", args.seconds != 10.0),
                                            ("--threads", args.threads is not None), ("--no-latency", args.no_latency),
                                            ("--repeats", args.repeats != 3),
                                            ("--rig", args.rig is not None))
                   if given]
        if ignored:
            raise ValueError(f"{', '.join(ignored)} with --cli-only would do nothing: drop "
                             f"{'them' if len(ignored) > 1 else 'it'} or --cli-only")
        figures = {**cli_help_seconds(), "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                   f"python {platform.python_version()}"}
    else:
        figures = benchmark(args.load, args.seconds, args.threads, detector_latency=not args.no_latency, rig=args.rig,
                            repeats=args.repeats)
    print(json_text(figures), end="")
    if args.json is not None:
        write_json(args.json, figures)
    return 0
