"""``raven2-twin floors``: the attack campaign's detection floors, operating points and controls.

Runs (or resumes) experiments.campaign with a preset (``--quick``; the default is the full
campaign) or a JSON configuration, writes the report as JSON and prints the paper-style tables.
With ``--data`` the benign sessions are real 252-column logs and only point C (observation path)
is evaluated, injected analytically into jpos as the paper did; A, B and C-loop need the twin.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from experiments.cli import add_mkdir_option, check_input, check_output, check_output_folder, plain
from experiments.jsonio import write_json

#: Default folder of the campaign's stage files.
DEFAULT_OUT = Path("campaign-out")

#: What each preset costs, as known: measured figures name their source; the rest are labelled.
PRESET_COST = (
    "Measured cost on the development machine (x86_64, 2 cores, no GPU, shared with other jobs), shipped "
    "parameters v5, five detectors and five points: --quick: 1 min 53 s wall, peak resident memory 0.78 GB (GNU "
    "time -v on 'raven2-twin floors --quick', commit 4bd066e). Full preset (the default): 20.1 min of campaign, "
    "peak resident memory 2.4 GB (sessions 338 s, 16 clean hours 633 s, evaluation 237 s; GNU time -v on "
    "'raven2-twin crosscheck', which runs it first, commit 2540de6). The presets' contents: "
    "experiments.campaign.CampaignConfig.quick and .full."
)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``floors`` subcommand."""
    p = subparsers.add_parser("floors", help="attack campaign: detection floors, operating points, negative controls",
                              description=plain(__doc__) + "\n" + PRESET_COST,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    add_campaign_options(p)
    p.set_defaults(func=run)


def add_campaign_options(p: argparse.ArgumentParser) -> None:
    """The options that choose and run a campaign (``floors`` and ``crosscheck``), and the report's."""
    which = p.add_mutually_exclusive_group()
    which.add_argument("--quick", action="store_true",
                       help="the quick preset (measured: about 2 min wall and 0.8 GB on 2 cores; see below; default: "
                       "the full preset, about 20 min and 2.4 GB)")
    which.add_argument("--preset", choices=("quick", "full"), default=None,
                       help="a named preset (--preset quick is --quick; default: full)")
    which.add_argument("--config", type=Path, default=None, metavar="FILE.json",
                       help="campaign configuration (JSON, CampaignConfig.dump; default: the full preset)")
    p.add_argument("--mode", choices=("teleoperation", "autonomous"), default=None,
                   help="teleoperation (the commands drive the servo) or autonomous (they are the path of a "
                   "task-level controller that reads the reported pose, twin.autonomous; the noise pattern is "
                   "left out); default: the configuration's, teleoperation for the presets")
    p.add_argument("--torque-logging", choices=("execution", "controller"), default=None,
                   help="what the log's tau and dac_val hold under a torque injection (B): execution (the log carries "
                   "the injection, the paper's assumption) or controller (the software's own law, as the RAVEN II source "
                   "logs it: docs/detection.md); default: the configuration's, execution for the presets")
    p.add_argument("--points", default=None, metavar="P,P",
                   help="injection points to run, comma-separated (some of A, B, C, C-loop, C-consistent; default: the "
                   "configuration's, all five for the presets); the LSTM is trained on these points' positives only")
    p.add_argument("--data", type=Path, default=None, metavar="DIR",
                   help="folder of real 252-column logs to use as the benign sessions (point C only, analytic "
                   "injection; default: twin sessions)")
    p.add_argument("--json", type=Path, required=True, metavar="FILE.json", help="write the report here (required)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, metavar="DIR",
                   help=f"folder for stage files; a rerun with the same configuration resumes (default {DEFAULT_OUT})")
    p.add_argument("--params", type=Path, default=None, metavar="FILE.json",
                   help="twin parameter file (default: the shipped calibration)")
    p.add_argument("--threads", type=int, default=None,
                   help="simulation threads per job (default: the cores shared out among the workers)")
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="where the sessions and the clean hours (one job per load) are simulated: local worker "
                   "processes (default; --workers 1 runs them in this process) or Ray tasks (optional extra [ray]; "
                   "RAY_ADDRESS picks a cluster, else a local instance of --workers CPUs); the report's numbers are "
                   "the same, resumption likewise")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes or a local Ray instance's CPUs (default: all cores; on 2 cores two "
                   "workers ran the quick preset's sessions at 0.58 of the physics limit, this process at 0.41)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bars with counts and time left on stderr (default: when stderr is a terminal)")
    p.add_argument("--write-config", type=Path, default=None, metavar="FILE.json",
                   help="also write the configuration used as JSON (default: not written)")
    p.add_argument("--report", type=Path, default=None, metavar="DIR",
                   help="write the Markdown report with its figures here (default: beside --json, in "
                   "<json name>-report/)")
    p.add_argument("--no-report", action="store_true", help="do not write the report (default: written)")
    add_mkdir_option(p)


def report_dir(args: argparse.Namespace) -> Path | None:
    """Where ``--report`` puts the report: the option, else ``<json without suffix>-report`` beside
    the JSON; None with ``--no-report``."""
    if args.no_report:
        return None
    return args.report if args.report is not None else args.json.with_name(args.json.stem + "-report")


def campaign_inputs(args: argparse.Namespace) -> tuple[Any, Any, bool]:
    """Check the campaign options and return (configuration, twin parameters or None, progress)."""
    for path, flag in ((args.config, "--config"), (args.params, "--params")):
        if path is not None:
            check_input(path, flag)
    if args.data is not None:
        check_input(args.data, "--data", folder_ok=True)
    check_output(args.json, "--json", args.mkdir)
    check_output(args.write_config, "--write-config", args.mkdir)
    check_output_folder(args.out, "--out", args.mkdir)
    if args.report is not None and args.no_report:
        raise ValueError("--report and --no-report contradict each other")
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {args.threads}")
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    from experiments.campaign import CampaignConfig
    from twin.params import TwinParams

    if args.config is not None:
        cfg = CampaignConfig.load(args.config)
    else:
        cfg = CampaignConfig.preset("quick" if args.quick else (args.preset or "full"))
    if getattr(args, "mode", None) is not None and args.mode != cfg.mode:
        import dataclasses

        patterns = tuple(q for q in cfg.patterns if args.mode != "autonomous" or q != "noise")
        cfg = dataclasses.replace(cfg, mode=args.mode, patterns=patterns, name=f"{cfg.name}-{args.mode}")
    cfg = _overridden(cfg, getattr(args, "torque_logging", None), getattr(args, "points", None))
    if args.write_config is not None:
        cfg.dump(args.write_config)
    params = TwinParams.load(args.params) if args.params is not None else None
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    return cfg, params, progress


def _overridden(cfg: Any, torque_logging: str | None, points: str | None) -> Any:
    """``cfg`` with ``--torque-logging`` and ``--points`` applied. The configuration keeps its name:
    the stage folders are named by it and their content keys, so a variant shares the preset's clean
    hours (their key reads neither field) instead of simulating them again; the report says which
    variant it is by its configuration's fields and its command."""
    import dataclasses

    changes: dict[str, Any] = {}
    if torque_logging is not None and torque_logging != cfg.torque_logging:
        changes["torque_logging"] = torque_logging
    if points is not None:
        chosen = tuple(q.strip() for q in points.split(",") if q.strip())
        if not chosen:
            raise ValueError(f"--points {points!r}: expected a comma-separated list such as B or A,B")
        if chosen != cfg.points:
            changes["points"] = chosen
    return dataclasses.replace(cfg, **changes) if changes else cfg


def command_line(name: str) -> str:
    """The command line that is running (recorded in a report so that its figures say what made them)."""
    return " ".join(["raven2-twin", name, *sys.argv[2:]]) if len(sys.argv) > 1 and sys.argv[1] == name else \
        " ".join(["raven2-twin", name, "(called from Python)"])


def run(args: argparse.Namespace) -> int:
    """Run the campaign, write the JSON report (and the Markdown report) and print the tables."""
    cfg, params, progress = campaign_inputs(args)
    from experiments.campaign import format_table, run_campaign
    from experiments.executor import close, make_executor
    from twin.throughput import PROBE_S

    executor = make_executor(args.executor, args.workers)
    try:
        report = run_campaign(cfg, args.out, data=args.data, threads=args.threads, params=params, progress=progress,
                              step_rate_seconds=PROBE_S if args.data is None else 0.0, executor=executor,
                              log=None if progress else lambda msg: print(f"floors: {msg}", file=sys.stderr, flush=True))
    finally:
        close(executor)
    import dataclasses

    report = dataclasses.replace(report, metadata=dataclasses.replace(report.metadata, command=command_line("floors")))
    write_json(args.json, report.to_json(), indent=1)
    print(format_table(report))
    where = report_dir(args)
    if where is not None:
        from experiments.report import write_report

        md = write_report([args.json], where)
        print(f"report: {md}")
    return 0
