"""``raven2-twin train-detectors``: train the shipped window detectors and set their thresholds.

Trains every shipped window detector of the registry (all but the trivial baselines: torque_motion,
tracking, the consistency check, the control-law check, predictive and the LSTM) on benign twin sessions
(the LSTM also on injected windows, as the campaign trains it) at the twin's parameters and row rate, sets each detector's
alarm threshold on clean calibration hours at the alarm budget and measures the realised
false-alarm rate on other clean hours, and writes the detectors, thresholds.json (the format
raven2-twin monitor and raven2-twin demo read) and provenance.json. Deterministic for a seed.
See experiments/train_detectors.py.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from experiments.cli import add_mkdir_option, check_input, check_output_folder, plain
from twin.resources import shipped_detectors_dir

#: Default folder: the shipped detectors (experiments.monitor.DEFAULT_DIR, without importing it).
DEFAULT_OUT = shipped_detectors_dir()


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``train-detectors`` subcommand."""
    p = subparsers.add_parser("train-detectors", help="train the shipped window detectors and their alarm thresholds",
                              description=plain(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, metavar="DIR",
                   help="folder for the detectors, thresholds.json and provenance.json (default: models/detectors "
                   "as installed)")
    p.add_argument("--budget-per-hour", type=float, default=20.0, metavar="ALARMS",
                   help="alarm budget, false alarms per procedure hour, at which thresholds are set (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of sessions, injections and training (default 0)")
    p.add_argument("--train-sessions", type=int, default=16, metavar="N", help="training sessions (default 16)")
    p.add_argument("--validation-sessions", type=int, default=4, metavar="N",
                   help="validation sessions, the LSTM's early stopping (default 4)")
    p.add_argument("--session-s", type=float, default=10.0, metavar="S", help="length of each session, s (default 10)")
    p.add_argument("--lstm-hidden", type=int, default=64, metavar="N", help="LSTM hidden units (default 64)")
    p.add_argument("--lstm-max-epochs", type=int, default=60, metavar="N", help="LSTM epochs at most (default 60)")
    p.add_argument("--max-seconds", type=float, default=None, metavar="S",
                   help="stop the LSTM's training after S s of wall time (makes the result depend on the machine's "
                   "speed; default: no limit)")
    p.add_argument("--hours-per-split", type=float, default=None, metavar="H",
                   help="clean hours in each of the calibration and measurement splits (default: 1.25 x 10 / budget, "
                   "enough for 10 expected false alarms at the budget)")
    p.add_argument("--params", type=Path, default=None, metavar="FILE.json",
                   help="twin parameter file (default: the shipped calibration models/raven2_params.json)")
    p.add_argument("--threads", type=int, default=None, help="simulation threads (default: all cores)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bars on stderr (default: when stderr is a terminal)")
    add_mkdir_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Train, write the folder and print the thresholds and realised false-alarm rates."""
    if args.params is not None:
        check_input(args.params, "--params")
    check_output_folder(args.out, "--out", args.mkdir)
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {args.threads}")
    for flag, v in (("--train-sessions", args.train_sessions), ("--validation-sessions", args.validation_sessions),
                    ("--lstm-hidden", args.lstm_hidden), ("--lstm-max-epochs", args.lstm_max_epochs)):
        if v < 1:
            raise ValueError(f"{flag} must be >= 1, got {v}")
    from experiments.train_detectors import TrainConfig, train_detectors
    from twin.params import TwinParams

    cfg = TrainConfig(budget_per_hour=args.budget_per_hour, seed=args.seed, train_sessions=args.train_sessions,
                      validation_sessions=args.validation_sessions, session_s=args.session_s,
                      lstm_hidden=args.lstm_hidden, lstm_max_epochs=args.lstm_max_epochs,
                      lstm_max_seconds=args.max_seconds, hours_per_split=args.hours_per_split)
    params = TwinParams.load(args.params) if args.params is not None else None
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    command = "raven2-twin " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["train-detectors"] else \
        "raven2-twin train-detectors"
    prov = train_detectors(args.out, cfg, params=params, params_path=args.params, command=command,
                           threads=args.threads, progress=progress,
                           log=None if progress else lambda m: print(f"train-detectors: {m}", file=sys.stderr, flush=True))
    tb = prov["time_base"]
    print(f"detectors in {args.out} (row rate {tb['row_rate_hz']:.4g} rows/s, {tb['decisions_per_hour']:.0f} "
          f"decisions per hour, window {tb['window_s']:.3f} s)")
    print(f"{'detector':<14} {'threshold':>11} {'budget /h':>9} {'cal. dec.':>9} {'meas. dec.':>10} "
          f"{'alarms':>6} {'realised /h':>11} {'95% CI /h':>15}")
    for name, b in prov["thresholds"].items():
        ci = b["rate_ci"]
        print(f"{name:<14} {b['threshold']:>11.5g} {b['budget_per_h']:>9g} {b['calibration_decisions']:>9d} "
              f"{b['clean_decisions']:>10d} {b['exceedances']:>6d} {b['rate_per_h']:>11.3g} "
              f"{ci[0]:>7.3g}-{ci[1]:<7.3g}")
    print(f"wall time {prov['wall_s']['total_s']:.1f} s (sessions {prov['wall_s']['sessions_s']:.1f}, fit "
          f"{prov['wall_s']['fit_s']:.1f}, clean hours {prov['wall_s']['clean_hours_s']:.1f}, thresholds "
          f"{prov['wall_s']['thresholds_s']:.1f})")
    return 0
