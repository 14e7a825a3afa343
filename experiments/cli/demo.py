"""``raven2-twin demo``: real surgeon motion, four attacks, and the shipped detectors.

Replays 30 s of a real teleoperated RAVEN II run through the twin at 500 g as a clean twin and
four attacked twins (a command-path A ramp, a torque B step, a telemetry C step, and C in the
loop, all on the shoulder from a third of the way in), scores every run's log window by window
with the detectors in models/detectors/ (raven2-twin train-detectors) against their thresholds,
prints a table (physical and reported tip displacement; which detector alarms, and when), and
writes DIR/demo.rrd (one rerun recording: clean and attacked arms, tip paths, displacement and
scores over time) and DIR/summary.md. See experiments/demo.py.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from experiments.cli import add_mkdir_option, check_output, check_output_folder, plain, source_constant
from twin.resources import shipped_detectors_dir

DEFAULT_OUT = Path("demo-out")
#: The shipped detectors (experiments.monitor.DEFAULT_DIR, without importing it).
DEFAULT_DETECTORS = shipped_detectors_dir()


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``demo`` subcommand."""
    p = subparsers.add_parser("demo", help="real surgeon motion, four attacks and the shipped detectors: a table, a recording",
                              description=plain(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter)
    dur = source_constant("experiments.demo", "DEFAULT_DURATION_S")
    off = source_constant("experiments.demo", "DEFAULT_OFFSET_S")
    load = source_constant("experiments.demo", "DEFAULT_LOAD")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, metavar="DIR",
                   help=f"folder for demo.rrd and summary.md (default {DEFAULT_OUT}/)")
    p.add_argument("--detectors", type=Path, default=DEFAULT_DETECTORS, metavar="DIR",
                   help="saved detectors with thresholds.json (default: the shipped models/detectors)")
    p.add_argument("--duration", type=float, default=dur, metavar="S", help=f"span of the real run, s (default {dur:g})")
    p.add_argument("--offset", type=float, default=off, metavar="S",
                   help=f"where the span starts in the real run, s (default {off:g}; usable spans 0-48.076 and "
                   "50.502-60.94 s)")
    p.add_argument("--load", default=load, help=f"payload (default {load})")
    p.add_argument("--params", type=Path, default=None, metavar="FILE.json",
                   help="twin parameter file (default: the shipped calibration)")
    p.add_argument("--threads", type=int, default=None, help="simulation threads (default: all cores)")
    p.add_argument("--json", type=Path, default=None, metavar="FILE.json", help="also write the numbers as JSON")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True,
                   help="a progress bar over the stages on stderr (default: on)")
    add_mkdir_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the demo, print the table and where the files are."""
    from experiments.cli import check_input
    from experiments.jsonio import write_json

    check_output_folder(args.out, "--out", args.mkdir)
    check_output(args.json, "--json", args.mkdir)
    if args.params is not None:
        check_input(args.params, "--params")
    if not args.detectors.is_dir():
        raise ValueError(f"--detectors {args.detectors}: no such folder (the shipped detectors are in models/detectors; "
                         "make them with raven2-twin train-detectors)")
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {args.threads}")
    if not args.duration > 0:
        raise ValueError(f"--duration must be > 0 s, got {args.duration}")
    from tqdm import tqdm

    from twin.params import LOADS

    if args.load not in LOADS:
        raise ValueError(f"--load {args.load!r}: expected one of {', '.join(LOADS)}")
    from experiments.demo import STAGES, format_table, run_demo, summary_json
    from twin.params import TwinParams

    params = TwinParams.load(args.params) if args.params is not None else None
    command = "raven2-twin " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["demo"] else "raven2-twin demo"
    bar = tqdm(total=len(STAGES), desc="demo", unit="stage", disable=not args.progress, dynamic_ncols=True)

    def stage(name: str) -> None:
        if bar.n or name != STAGES[0]:
            bar.update(1)
        bar.set_postfix_str(name)

    try:
        result = run_demo(args.out, args.detectors, args.duration, args.offset, args.load, params, args.threads,
                          command, stage=stage)
        bar.update(len(STAGES) - bar.n)
    finally:
        bar.close()
    s = result.settings
    print(f"{s['commands']} at {s['load']}; attacks on {s['joint']} with onset at t = {s['onset_s']:.3g} s of the run; "
          f"log {s['row_rate_hz']:.4g} rows/s, {s['decisions_per_run']} decisions of {s['window_s']:.3f} s per run")
    print(format_table(result))
    print(f"recording {result.paths['recording']}, summary {result.paths['summary']} "
          f"({result.wall_s['total_s']:.1f} s after start-up)")
    if args.json is not None:
        write_json(args.json, summary_json(result))
    return 0
