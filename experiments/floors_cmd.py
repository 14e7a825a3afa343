"""``raven2-twin floors``: the attack campaign's detection floors, operating points and controls.

Runs (or resumes) experiments.campaign with a preset (``--quick``; the default is the full
campaign) or a JSON configuration, writes the report as JSON and prints the paper-style tables.
With ``--data`` the benign sessions are real 252-column logs and only point C (observation path)
is evaluated, injected analytically into jpos as the paper did; A, B and C-loop need the twin.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from experiments.campaign import CampaignConfig, format_table, run_campaign
from twin.atomic import write_text
from twin.params import TwinParams

#: Default folder of the campaign's stage files.
DEFAULT_OUT = Path("campaign-out")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``floors`` subcommand."""
    p = subparsers.add_parser("floors", help="attack campaign: detection floors, operating points, negative controls")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--quick", action="store_true", help="the quick preset (minutes on 2 cores)")
    which.add_argument("--config", type=Path, default=None, help="campaign configuration (JSON, CampaignConfig.dump)")
    p.add_argument("--data", type=Path, default=None,
                   help="folder of real 252-column logs to use as the benign sessions (point C only, analytic injection)")
    p.add_argument("--json", type=Path, required=True, help="write the report here")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT,
                   help=f"folder for stage files; a rerun with the same configuration resumes (default {DEFAULT_OUT})")
    p.add_argument("--params", type=Path, default=None, help="twin parameter file (default: the shipped calibration)")
    p.add_argument("--threads", type=int, default=None, help="simulation threads (default: all cores)")
    p.add_argument("--write-config", type=Path, default=None, help="also write the configuration used as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the campaign, write the JSON report and print the tables."""
    if args.config is not None:
        cfg = CampaignConfig.load(args.config)
    else:
        cfg = CampaignConfig.quick() if args.quick else CampaignConfig.full()
    if args.write_config is not None:
        cfg.dump(args.write_config)
    params = TwinParams.load(args.params) if args.params is not None else None
    report = run_campaign(cfg, args.out, data=args.data, threads=args.threads, params=params,
                          log=lambda msg: print(f"floors: {msg}", file=sys.stderr, flush=True))
    write_text(args.json, json.dumps(report, indent=1) + "\n")
    print(format_table(report))
    return 0
