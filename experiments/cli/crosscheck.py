"""``raven2-twin crosscheck``: the paper's ARX-analytic floors against the twin's physically
propagated ones, on the same clean sessions, detectors, magnitudes and evaluation code
(experiments.crosscheck). Runs (or resumes) the campaign first, with the same options as
``floors``; writes the cross-check as JSON, prints its table and writes the Markdown report.
"""

from __future__ import annotations

import argparse
import sys

from experiments.cli import plain
from experiments.cli.floors import PRESET_COST, add_campaign_options, campaign_inputs, command_line, report_dir
from experiments.jsonio import write_json


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``crosscheck`` subcommand."""
    p = subparsers.add_parser("crosscheck", help="the paper's ARX-analytic floors against the twin's propagated floors",
                              description=plain(__doc__) + "\n" + PRESET_COST + " The cross-check adds about a minute "
                              "(identification on the training sessions, scoring the analytic windows).",
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    add_campaign_options(p)
    p.add_argument("--clip", type=float, default=None, metavar="COUNTS",
                   help="soft clip of the shoulder's and elbow's DAC command, counts (default: the rig's, 2500, the "
                        "facts' moderate mode; at most 5000): the twin side's B runaway sits at this clip, so its "
                        "sessions (a campaign of their own) are simulated again (docs/floors.md)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the cross-check, write its JSON and report, print its table."""
    cfg, params, progress = campaign_inputs(args)
    from experiments.crosscheck import format_crosscheck, run_crosscheck
    from experiments.floor_jumps import clip_params

    params = clip_params(params, args.clip)
    from experiments.executor import close, make_executor
    from twin.throughput import PROBE_S

    executor = make_executor(args.executor, args.workers)
    try:
        report = run_crosscheck(cfg, args.out, data=args.data, threads=args.threads, params=params, progress=progress,
                                executor=executor, step_rate_seconds=PROBE_S if args.data is None else 0.0,
                                command=command_line("crosscheck"),
                                log=None if progress else lambda m: print(f"crosscheck: {m}", file=sys.stderr, flush=True))
    finally:
        close(executor)
    write_json(args.json, report.to_json(), indent=1)
    print(format_crosscheck(report))
    where = report_dir(args)
    if where is not None:
        from experiments.report import write_report

        print(f"report: {write_report([args.json], where)}")
    return 0
