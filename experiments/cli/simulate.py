"""``raven2-twin simulate``: one session through the twin, written as a 252-column log.

Prints a short summary (with ``--inject``: the realised deviation, the peak |deviation| over the
corrupted span, RMS for the noise pattern); ``--json FILE`` writes it with its units. Inputs
the robot could not execute are refused (exit 2): an injected torque that could pass the DAC's
e-stop level, a deviation that leaves the joint's software limits, injection options without
``--inject``. The top level imports nothing heavy (``raven2-twin simulate --help`` is fast).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from experiments.cli import Once, UsageError, add_mkdir_option, check_output, plain, source_constant
from experiments.jsonio import write_json
from twin.injection import (
    PATTERNS,
    POINTS,
    TORQUE_POINTS,
    InfeasibleInjection,
    Injection,
    OutsideSession,
    check_feasible,
    check_timing,
    injected_magnitude,
)
from twin.kinematics import MM_PER_M, display_unit
from twin.params import LOADS, TwinParams
from twin.rig import DEFAULT_RIG, RIGS
from twin.timebase import TICKS_PER_S, ticks, twin_log_rate, window_seconds
from twin.transmission import JOINTS

if TYPE_CHECKING:
    from twin.commands import Commands
    from twin.trial import TrialResult

GENERATORS = ("sweep", "teleop", "teleop-fold", "hold", "uiuc-teleop")
#: Session length of the generators and of uiuc-teleop when --duration is not given, s.
DEFAULT_DURATION_S = 60.0
#: The replay engines (twin.trial.ENGINES, read from its source without importing mujoco).
ENGINES: tuple[str, ...] = source_constant("twin.trial", "ENGINES")
#: Options that only mean something with --inject: (attribute, flag).
INJECTION_OPTIONS = (("pattern", "--pattern"), ("joint", "--joint"), ("magnitude_deg", "--magnitude-deg"),
                     ("magnitude_mm", "--magnitude-mm"), ("magnitude_nm", "--magnitude-nm"), ("onset", "--onset"),
                     ("ramp_end", "--ramp-end"), ("clean_out", "--clean-out"))


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``simulate`` subcommand."""
    p = subparsers.add_parser("simulate", help="simulate a session (optionally with an injection) and write its log",
                              description=plain(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--commands", default=None, metavar="{sweep,teleop,teleop-fold,hold,uiuc-teleop,PATH.csv}",
                   help="master commands: a generator, the vendored real teleoperated run (uiuc-teleop, through "
                   "the inverse kinematics), or the jpos_d of a 252-column log (replayed at its own "
                   "timestamps); default: sweep, or hold for --load idle")
    p.add_argument("--offset", type=float, default=0.0, metavar="S",
                   help="with --commands uiuc-teleop: where in the real run to start, s (default 0)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help=f"session length, s (default {DEFAULT_DURATION_S:g}; for --commands PATH.csv the log's length, "
                   "and no longer than it)")
    p.add_argument("--load", choices=list(LOADS), default="500g",
                   help="load condition (default 500g; idle: the arm holds still)")
    p.add_argument("--seed", type=int, default=0, help="seed of the command generator and noise (default 0)")
    p.add_argument("--out", type=Path, default=Path("session.csv"), metavar="FILE.csv",
                   help="252-column log to write (the attacked twin's with --inject; default session.csv)")
    p.add_argument("--clean-out", type=Path, default=None, metavar="FILE.csv",
                   help="with --inject: also write the clean twin's log here (default: not written)")
    p.add_argument("--log-rate", type=float, default=None, metavar="HZ",
                   help=f"log rows per second, in (0, {TICKS_PER_S}] (default: the twin's own, log_rate_hz of the "
                   "parameter file)")
    p.add_argument("--engine", choices=ENGINES, default="batched", help="replay engine (default batched)")
    p.add_argument("--mode", choices=("teleoperation", "autonomous"), default="teleoperation",
                   help="teleoperation: the commands drive the servo (default); autonomous: they are the tip path of "
                   "a task-level controller that corrects jpos_d from the reported pose every detector frame "
                   "(twin.autonomous), so a C edit moves the arm; default commands there: uiuc-teleop; batched "
                   "engine, no noise pattern")
    p.add_argument("--params", type=Path, default=None, metavar="FILE.json",
                   help="twin parameter file (JSON from calibrate; default: the shipped models/raven2_params.json)")
    p.add_argument("--rig", choices=list(RIGS), default=None,
                   help="the RAVEN software build to emulate (twin.rig, docs/rigs.md; default: the parameter file's, "
                        f"{DEFAULT_RIG} for the shipped one)")
    p.add_argument("--inject", choices=POINTS, default=None, action=Once,
                   help="injection point: A desired pose, B motor torque, C reported pose (log only), C-loop reported "
                   "pose fed back to the controller (default: none, a clean session); one injection per session, "
                   "so --inject and its options may be given once each")
    p.add_argument("--pattern", choices=PATTERNS, default=None, action=Once,
                   help="with --inject: step (holds the magnitude), ramp (reaches it at --ramp-end), noise (Gaussian "
                   "of that RMS); default step")
    p.add_argument("--joint", default=None, action=Once,
                   help=f"with --inject: joint 1-7 or a name ({', '.join(JOINTS)}); default 1")
    mag = p.add_mutually_exclusive_group()
    mag.add_argument("--magnitude-deg", type=float, metavar="DEG", action=Once,
                     help="with --inject: deviation, deg (rotary joints); for B the torque whose static deviation "
                     "against the servo's stiffness is this (one magnitude is required with --inject)")
    mag.add_argument("--magnitude-mm", type=float, metavar="MM", action=Once, help="with --inject: deviation, mm "
                     "(insertion joint; required there)")
    mag.add_argument("--magnitude-nm", type=float, metavar="NM", action=Once, help="with --inject B: capstan torque, Nm "
                     "(instead of --magnitude-deg)")
    p.add_argument("--onset", type=float, default=None, metavar="S", action=Once,
                   help="with --inject: injection onset, s from the start (default: mid-session)")
    p.add_argument("--ramp-end", type=float, default=None, metavar="S", action=Once,
                   help="with --pattern ramp: time the ramp reaches the magnitude, s (default onset + one detector "
                   "window at the log's rate: 30 frames of 5 rows)")
    p.add_argument("--torque-logging", choices=("execution", "controller"), default="execution",
                   help="log the torque written to the DAC (execution, default) or the controller's value")
    p.add_argument("--rrd", type=Path, default=None, metavar="FILE.rrd",
                   help="also write a rerun recording (default: none)")
    p.add_argument("--json", type=Path, default=None, metavar="FILE.json",
                   help="also write the summary (deviation, files, units) as JSON (default: none)")
    add_mkdir_option(p)
    p.set_defaults(func=run)


def parse_joint(text: str) -> int:
    """0-based joint index from '1'..'7' or a joint name."""
    if text in JOINTS:
        return JOINTS.index(text)
    if text.isdigit() and 1 <= int(text) <= len(JOINTS):
        return int(text) - 1
    raise UsageError(f"--joint {text!r}: expected 1-{len(JOINTS)} or one of {', '.join(JOINTS)}")


def make_commands(spec: str | None, duration: float | None, load: str, seed: int, offset: float = 0.0) -> Commands:
    """Commands from a generator name, the real run (``uiuc-teleop`` from ``offset`` s) or a log
    path; ``duration`` s (None: DEFAULT_DURATION_S, for a log its whole length; a log shorter than
    ``duration`` is refused, naming its length)."""
    from twin.commands import from_log, hold, sweep, teleop, teleop_fold, uiuc_teleop

    path = Path(spec) if spec is not None and spec not in GENERATORS else None
    if path is not None:
        if not path.is_file():
            raise UsageError(f"--commands {spec!r}: not a generator ({', '.join(GENERATORS)}) and no such file")
        whole = from_log(path)
        if duration is not None and duration > whole.duration + 1e-3:
            raise UsageError(f"--duration {duration:g} s is longer than the command log {path} ({whole.duration:.3f} s "
                             f"of jpos_d): expected at most {whole.duration:.3f}, or leave --duration out to replay the "
                             "whole log")
        return whole if duration is None else from_log(path, duration)
    duration = DEFAULT_DURATION_S if duration is None else duration
    holds_still = LOADS[load][1]
    spec = spec or ("hold" if holds_still else "sweep")
    if holds_still and spec != "hold":
        raise UsageError(f"--load {load} means the arm holds still: use --commands hold, or --load unloaded")
    if spec == "sweep":
        return sweep(duration, seed)
    if spec == "teleop":
        return teleop(duration, seed)
    if spec == "teleop-fold":  # the synthetic teleop before it was fitted to the real run, for comparison
        return teleop_fold(duration, seed)
    if spec == "hold":
        return hold(duration)
    if spec == "uiuc-teleop":
        try:
            return uiuc_teleop(duration, offset)
        except ValueError as e:
            raise UsageError(f"--commands uiuc-teleop --offset {offset} --duration {duration}: {e}") from None
    raise AssertionError(f"unhandled generator {spec!r}")


def check_injection_options(args: argparse.Namespace) -> None:
    """Refuse injection options without ``--inject`` and ``--ramp-end`` without a ramp: they would do nothing."""
    if args.inject is None:
        given = [flag for attr, flag in INJECTION_OPTIONS if getattr(args, attr) is not None]
        if given:
            raise UsageError(f"{', '.join(given)} without --inject would do nothing: add --inject "
                             f"{{{','.join(POINTS)}}} or drop {'them' if len(given) > 1 else 'it'}")
    elif args.ramp_end is not None and args.pattern != "ramp":
        raise UsageError(f"--ramp-end is for --pattern ramp (got --pattern {args.pattern or 'step'}): it would do nothing")


#: The option that sets each field twin.injection.check_timing names.
TIMING_FLAGS = {"onset": "--onset", "end": "--ramp-end"}


def check_in_session(onset: float, end: float | None, duration: float) -> None:
    """Refuse an onset or ramp end outside the session (twin.injection.check_timing), naming the option."""
    try:
        check_timing(onset, end, duration)
    except OutsideSession as exc:
        what = "onset " if exc.field == "onset" else "ramp end "
        raise UsageError(f"{TIMING_FLAGS[exc.field]} {str(exc).removeprefix(what)}") from None


def check_physical(injection: Injection, commands: Commands, params: TwinParams) -> None:
    """Refuse an injection the robot cannot execute (twin.injection.check_feasible), in the
    command line's words (``--inject``; ``--onset``, ``--ramp-end`` for its timing)."""
    check_in_session(injection.onset, injection.end if injection.pattern == "ramp" else None, commands.duration)
    try:
        check_feasible(injection, commands, params.gains)
    except InfeasibleInjection as exc:
        raise UsageError("--inject " + str(exc).removeprefix("injection ")) from None


def make_injection(args: argparse.Namespace, params: TwinParams, duration: float) -> Injection | None:
    """The injection the arguments ask for, magnitudes converted to SI (rad, m, or Nm for B)."""
    check_injection_options(args)
    if args.inject is None:
        return None
    joint = parse_joint(args.joint or "1")
    pattern = args.pattern or "step"
    onset = duration / 2 if args.onset is None else args.onset
    check_in_session(onset, None, duration)
    if args.magnitude_nm is not None:
        if args.inject not in TORQUE_POINTS:
            raise UsageError(f"--magnitude-nm is for torque injections (--inject {' or '.join(TORQUE_POINTS)})")
        magnitude = args.magnitude_nm
    elif args.magnitude_mm is not None:
        if joint != 2:
            raise UsageError("--magnitude-mm is for the insertion joint (--joint 3); use --magnitude-deg")
        magnitude = args.magnitude_mm / MM_PER_M
    elif args.magnitude_deg is not None:
        if joint == 2:
            raise UsageError("the insertion joint is prismatic: use --magnitude-mm")
        magnitude = np.radians(args.magnitude_deg)
    else:
        raise UsageError("--inject needs a magnitude: --magnitude-deg, --magnitude-mm or (B) --magnitude-nm")
    if not np.isfinite(magnitude):
        raise UsageError("the magnitude must be a finite number")
    if args.magnitude_nm is None:  # a nominal deviation (rad, m): for B the torque of that static deviation
        magnitude = injected_magnitude(args.inject, joint, magnitude, params.gains)
    end = None
    if pattern == "ramp":
        end = onset + window_seconds(log_rate(args, params)) if args.ramp_end is None else args.ramp_end
        check_in_session(onset, end, duration)
    return Injection(args.inject, pattern, joint, float(magnitude), onset, end, seed=args.seed)


#: Units of the summary's numbers (keys without a unit suffix).
SUMMARY_UNITS = {
    "injection.magnitude": "rad (rotary joints), m (insertion), Nm at the capstan (point B)",
    "deviation.reported": "rad (rotary joints) or m (insertion): peak |attacked - clean| of the reported joint over "
                          "the corrupted span, RMS for the noise pattern",
    "deviation.tip_mm": "mm at the tip, from the Jacobian at the onset pose (peak, RMS for noise)",
    "deviation.physical_tip_mm": "mm, true simulated tip displacement (peak, RMS for noise)",
}


def summary(result: TrialResult) -> dict:
    """A JSON-ready summary of a trial; units in the keys or in ``units``."""
    out: dict = {"duration_s": float(result.clean.time[-1]), "rig": result.clean_run.rig,
                 # the first tick whose command tripped the build's e-stop (the twin runs on; twin.control.estop_tripped)
                 "estop_s": {"clean": result.clean_run.estop_s, "attacked": result.attacked_run.estop_s}}
    if result.injection is not None:
        inj, dev = result.injection, result.deviation
        out["injection"] = {"point": inj.point, "pattern": inj.pattern, "joint": JOINTS[inj.joint],
                            "magnitude": inj.magnitude, "onset_s": inj.onset, "end_s": inj.end}
        statistic = "rms" if inj.pattern == "noise" else "peak"
        rotary = inj.joint != 2
        out["deviation"] = {"statistic": statistic, "reported": dev.reported,
                            "reported_deg": dev.reported_deg if rotary else None,
                            "reported_mm": None if rotary else dev.reported * MM_PER_M,
                            "tip_mm": dev.tip_mm, "physical_tip_mm": dev.physical_tip_mm}
        out["null_reasons"] = {"/deviation/reported_mm" if rotary else "/deviation/reported_deg":
                               "rotary joint: see reported_deg" if rotary else "insertion is prismatic: see reported_mm"}
        out["units"] = SUMMARY_UNITS
    return out


def format_summary(info: dict) -> str:
    """The summary as a few readable lines."""
    lines = [f"simulated {info['duration_s']:.3f} s of {info['commands']} at load {info['load']}"]
    if "injection" in info:
        inj, dev = info["injection"], info["deviation"]
        j = JOINTS.index(inj["joint"])
        unit, scale = display_unit(j)
        mag = f"{inj['magnitude']:.4g} Nm" if inj["point"] in TORQUE_POINTS else f"{inj['magnitude'] * scale:.4g} {unit}"
        ramp = f", reaching it at {inj['end_s']:.3f} s" if inj["end_s"] is not None else ""
        lines.append(f"injection {inj['point']} {inj['pattern']} on {inj['joint']}: {mag} from {inj['onset_s']:.3f} s{ramp}")
        what = "RMS" if dev["statistic"] == "rms" else "peak"
        lines.append(f"realised deviation ({what} over the corrupted span): reported {inj['joint']} "
                     f"{dev['reported'] * scale:.4g} {unit}; tip {dev['tip_mm']:.4g} mm (Jacobian), "
                     f"{dev['physical_tip_mm']:.4g} mm (true)")
    for run, t in info["estop_s"].items():
        if t is not None and not (run == "attacked" and "injection" not in info):
            lines.append(f"the {run} run's command tripped the {info['rig']} software's e-stop at {t:.3f} s "
                         f"(the robot would have stopped there; the twin ran on)")
    for name, path in info["files"].items():
        lines.append(f"wrote {name}: {path}")
    return "\n".join(lines)


def log_rate(args: argparse.Namespace, params: TwinParams) -> float:
    """Rows per second of the logs to write: ``--log-rate``, else the twin's own."""
    try:
        return twin_log_rate(params.log_rate_hz, None if args.log_rate is None else float(args.log_rate), "--log-rate")
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    """Simulate, write the log (and clean log, recording, summary)."""
    from tqdm import tqdm

    from twin.logformat import write_log
    from twin.replay import SETTLE_S
    from twin.telemetry import resample_hold
    from twin.trial import run_trial

    if args.duration is not None and (not np.isfinite(args.duration) or args.duration <= 0):
        raise UsageError(f"--duration must be a positive number of seconds, got {args.duration}")
    check_injection_options(args)
    for path, flag in ((args.out, "--out"), (args.clean_out, "--clean-out"), (args.rrd, "--rrd"), (args.json, "--json")):
        check_output(path, flag, args.mkdir)
    if args.params is not None and not args.params.is_file():
        raise UsageError(f"--params {args.params}: no such file")
    params = TwinParams.load(args.params) if args.params else TwinParams.default()
    if getattr(args, "rig", None) is not None:
        params = dataclasses.replace(params, rig=args.rig)
    rate = log_rate(args, params)
    autonomous = getattr(args, "mode", "teleoperation") == "autonomous"
    if autonomous and args.engine != "batched":
        raise UsageError("--mode autonomous runs on the batched engine (continued runs): leave --engine out")
    if autonomous and args.commands is None and not LOADS[args.load][1]:
        args.commands = "uiuc-teleop"  # the real teleoperated tool path
    if args.offset != 0.0 and args.commands != "uiuc-teleop":
        raise UsageError("--offset is for --commands uiuc-teleop: it would do nothing")
    if autonomous and args.inject is not None and args.pattern == "noise":  # an option conflict: before any physics
        raise UsageError("--mode autonomous does not support --pattern noise (twin.autonomous): use step or ramp, or "
                         "--mode teleoperation")
    commands = make_commands(args.commands, args.duration, args.load, args.seed, args.offset)
    injection = make_injection(args, params, commands.duration)
    if injection is not None:
        check_physical(injection, commands, params)
    with tqdm(total=ticks(commands.duration + SETTLE_S), unit="tick", unit_scale=True,
              desc=f"simulate {commands.source}", disable=None) as bar:
        if autonomous:
            from twin.autonomous import run_trial as run_autonomous

            result = run_autonomous(commands, injection, args.load, params, args.torque_logging, rate,
                                    progress=bar.update)
        else:
            result = run_trial(commands, injection, args.load, params, args.engine, args.torque_logging,
                               progress=bar.update if args.engine == "batched" else None)
    written = {"log": str(write_log(args.out, resample_hold(result.attacked, rate)))}
    if args.clean_out is not None and injection is not None:
        written["clean_log"] = str(write_log(args.clean_out, resample_hold(result.clean, rate)))
    if args.rrd is not None:
        from experiments.recording import record_trial

        written["rrd"] = str(record_trial(args.rrd, result))
    info = {**summary(result), "files": written, "load": args.load, "commands": commands.source, "log_rate_hz": rate,
            "mode": "autonomous" if autonomous else "teleoperation"}
    print(format_summary(info))
    if args.json is not None:
        write_json(args.json, info)
    return 0
