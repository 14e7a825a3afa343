"""``raven2-twin sequential``: persistent attacks against the sequential (CUSUM) detector over each
window detector's scores, with operating points at 100, 20, 5 and 1 alarms per procedure hour set
on clean calibration hours and measured on clean measurement hours, detection delay and physical
tip displacement at detection, whether the alarm comes before the tip has moved 1 mm, and the
adaptive attacker's largest undetected tip displacement (experiments.sequential.evaluate holds
every definition). Resumable in ``--out`` (the campaign's sessions, clean hours and fitted
detectors, then the trials and the adaptive runs); progress bars on stderr.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from experiments.cli import UsageError, add_mkdir_option, check_output, check_output_folder, plain, source_constant
from experiments.jsonio import write_json

if TYPE_CHECKING:
    from experiments.sequential.record import SequentialReport

PRESETS = ("smoke", "default")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``sequential`` subcommand."""
    p = subparsers.add_parser("sequential", help="sequential (CUSUM) detection of persistent attacks, adaptive attacker",
                              description=plain(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mode", choices=("teleoperation", "autonomous"), default="teleoperation",
                   help="teleoperation (default) or autonomous (the task-level controller reads the reported pose)")
    p.add_argument("--detectors", default=None, metavar="NAMES",
                   help="comma-separated window detectors of detectors.registry (default "
                   f"{','.join(source_constant('detectors.names', 'UNLEARNED_DETECTORS'))})")
    p.add_argument("--full-rate", default=None, metavar="NAMES",
                   help="comma-separated full-rate detectors, each a threshold on every row's score (default "
                   f"{','.join(source_constant('detectors.names', 'FULL_RATE_DETECTORS'))}, without control_law_rows "
                   "when --detectors has no control_law; 'none': no full-rate detector)")
    p.add_argument("--sessions", type=int, default=None, help="test sessions with persistent trials (default 4)")
    p.add_argument("--horizon", type=float, default=None, metavar="S", help="how long each attack persists, s (default 30)")
    p.add_argument("--magnitudes-deg", default=None, metavar="LIST",
                   help="comma-separated magnitudes, deg of joint deviation (B: its static torque) (default 0.1,0.3,1,3)")
    p.add_argument("--adaptive-seconds", type=float, default=None, metavar="S",
                   help="length of the adaptive attacker's ramps, s (up to 3600, one procedure hour; 0: skip; default 600)")
    p.add_argument("--adaptive-final-deg", default=None, metavar="LIST",
                   help="the adaptive ramps' final magnitudes, deg (rates = these / --adaptive-seconds; default 0.3,1,3)")
    p.add_argument("--reevaluate", type=Path, default=None, metavar="REPORT.json",
                   help="evaluate a finished run's report again from the stage files its run left in --out, nothing "
                   "simulated (budgets, rows and the any-alarm monitor recomputed by this code; its configuration is "
                   "the report's, so no option that sets one may be given)")
    p.add_argument("--json", type=Path, required=True, metavar="FILE.json", help="write the report here (required)")
    p.add_argument("--out", type=Path, default=Path("sequential-out"), metavar="DIR",
                   help="folder for stage files; a rerun resumes (default sequential-out)")
    p.add_argument("--threads", type=int, default=None, help="simulation threads (default: all cores)")
    p.add_argument("--step-rate-seconds", type=float, default=None, metavar="S",
                   help="probe the raw mj_step rate over this much simulated time at the start and after each "
                        "simulated stage (default: twin.throughput.PROBE_S, 30; 0: skip)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bars on stderr (default: when stderr is a terminal)")
    add_mkdir_option(p)
    p.set_defaults(func=run)


def _floats(text: str | None, flag: str) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise UsageError(f"{flag} {text!r}: expected comma-separated numbers") from None
    if not vals or min(vals) <= 0:
        raise UsageError(f"{flag} {text!r}: expected positive numbers")
    return vals


def run(args: argparse.Namespace) -> int:
    """Run (or resume) the evaluation, print the goal table, write the JSON."""
    check_output(args.json, "--json", args.mkdir)
    check_output_folder(args.out, "--out", args.mkdir)
    if args.threads is not None and args.threads < 1:
        raise UsageError(f"--threads must be >= 1, got {args.threads}")
    if args.adaptive_seconds is not None and not 0 <= args.adaptive_seconds <= 3600:
        raise UsageError(f"--adaptive-seconds must be in [0, 3600] s, got {args.adaptive_seconds}")
    from experiments.sequential import SequentialConfig, run_sequential
    from experiments.sequential.evaluate import with_command

    if args.reevaluate is not None:
        return _reevaluate(args)

    kw: dict = {"mode": args.mode}
    if args.detectors is not None:
        kw["detectors"] = tuple(x.strip() for x in args.detectors.split(",") if x.strip())
    if args.full_rate is not None:
        kw["full_rate"] = () if args.full_rate.strip() == "none" else tuple(
            x.strip() for x in args.full_rate.split(",") if x.strip())
    elif "detectors" in kw and "control_law" not in kw["detectors"]:  # the row law needs the fitted window law
        kw["full_rate"] = tuple(d for d in SequentialConfig().full_rate if d != "control_law_rows")
    for name, val in (("sessions", args.sessions), ("horizon_s", args.horizon), ("adaptive_seconds", args.adaptive_seconds),
                      ("magnitudes_deg", _floats(args.magnitudes_deg, "--magnitudes-deg")),
                      ("adaptive_final_deg", _floats(args.adaptive_final_deg, "--adaptive-final-deg"))):
        if val is not None:
            kw[name] = val
    try:
        cfg = SequentialConfig(**kw)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    from twin.throughput import PROBE_S

    probe_s = PROBE_S if args.step_rate_seconds is None else args.step_rate_seconds
    rep = run_sequential(cfg, args.out, threads=args.threads, progress=progress, log=lambda m: print(m, file=sys.stderr),
                         step_rate_seconds=probe_s)
    from experiments.cli.floors import command_line

    rep = with_command(rep, command_line("sequential"))
    write_json(args.json, rep.to_json())
    print(format_goal(rep))
    return 0


def _reevaluate(args: argparse.Namespace) -> int:
    """``--reevaluate``: the report's run evaluated again from its stage files in ``--out``."""
    from experiments.cli.floors import command_line
    from experiments.jsonio import read_json
    from experiments.sequential.evaluate import reevaluate, with_command
    from experiments.sequential.record import SequentialReport

    given = [flag for flag, v in (("--detectors", args.detectors), ("--full-rate", args.full_rate),
                                  ("--sessions", args.sessions), ("--horizon", args.horizon),
                                  ("--magnitudes-deg", args.magnitudes_deg), ("--adaptive-seconds", args.adaptive_seconds),
                                  ("--adaptive-final-deg", args.adaptive_final_deg)) if v is not None]
    if given:
        raise UsageError(f"--reevaluate takes the report's configuration: drop {', '.join(given)}")
    if not args.reevaluate.is_file():
        raise UsageError(f"--reevaluate {args.reevaluate}: no such report")
    try:
        source = SequentialReport.from_json(read_json(args.reevaluate))
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"--reevaluate {args.reevaluate}: not a sequential report ({exc})") from None
    if source.mode != args.mode:
        raise UsageError(f"--reevaluate {args.reevaluate} is a {source.mode} report: give --mode {source.mode}")
    try:
        rep = reevaluate(source, args.out, log=lambda m: print(m, file=sys.stderr))
    except FileNotFoundError as exc:
        raise UsageError(str(exc)) from None
    rep = with_command(rep, f"{command_line('sequential')} (stages by: {source.metadata.command})")
    write_json(args.json, rep.to_json())
    print(format_goal(rep))
    return 0


def format_goal(rep: SequentialReport) -> str:
    """One line per (point, pattern, detector, budget): caught before 1 mm of physical motion."""
    lines = [f"mode {rep.mode}: alarm before the physical tip moved 1 mm (fraction of the trials that move it)"]
    for g in rep.results.goal:
        frac = g.caught_before_1mm_fraction
        what = ("never moves 1 mm" if not g.moves_1mm else
                f"{frac:.2f} of {g.trials_crossing_1mm}" if frac is not None else "no threshold")
        est = "" if g.estimable else " (budget not estimable)"
        lines.append(f"  {g.point:>12} {g.pattern:<5} {g.detector:<34} {g.budget_per_h:>5g}/h: {what}{est}")
    for a in rep.results.adaptive:
        mm = a.undetected_tip_mm
        tail = " (no alarm in the run: a lower bound)" if a.censored else ""
        lines.append(f"  adaptive {a.point:>12} {a.detector:<34} {a.budget_per_h:>5g}/h: "
                     f"{'n/a' if mm is None else f'{mm:.3f} mm'}{tail}")
    return "\n".join(lines)
