"""``raven2-twin simulate``: one session through the twin, written as a 252-column log."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from twin.commands import Commands, from_log, hold, sweep, teleop
from twin.injection import PATTERNS, POINTS, Injection, torque_for_deviation
from twin.params import LOADS, TwinParams
from twin.replay import SETTLE_S
from twin.telemetry import LOG_RATE_HZ, resample_hold
from twin.transmission import JOINTS
from twin.trial import ENGINES, TrialResult, run_trial

GENERATORS = ("sweep", "teleop", "hold")
WINDOW_S = 30 / 132.0  #: the detectors' window (30 frames at 132 Hz), s


class UsageError(ValueError):
    """A bad command-line argument, with a message for the user."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``simulate`` subcommand."""
    p = subparsers.add_parser("simulate", help="simulate a session (optionally with an injection) and write its log")
    p.add_argument("--commands", default=None, help="sweep, teleop, hold, or PATH.csv (jpos_d of a 252-column log); "
                   "default: sweep, or hold for --load idle")
    p.add_argument("--duration", type=float, default=60.0, help="session length, s (default 60)")
    p.add_argument("--load", choices=list(LOADS), default="500g", help="load condition (default 500g)")
    p.add_argument("--seed", type=int, default=0, help="seed of the command generator and noise (default 0)")
    p.add_argument("--out", type=Path, default=Path("session.csv"), help="252-column log to write (default session.csv)")
    p.add_argument("--clean-out", type=Path, default=None, help="with --inject: also write the clean twin's log here")
    p.add_argument("--log-rate", type=float, default=LOG_RATE_HZ, help=f"log rows per second (default {LOG_RATE_HZ:g})")
    p.add_argument("--engine", choices=ENGINES, default="batched", help="replay engine (default batched)")
    p.add_argument("--params", type=Path, default=None,
                   help="twin parameter file (JSON from calibrate; default: the shipped models/raven2_params.json)")
    p.add_argument("--inject", choices=POINTS, default=None, help="injection point")
    p.add_argument("--pattern", choices=PATTERNS, default="step")
    p.add_argument("--joint", default="1", help=f"joint to inject: 1-7 or a name ({', '.join(JOINTS)}); default 1")
    mag = p.add_mutually_exclusive_group()
    mag.add_argument("--magnitude-deg", type=float, help="deviation in deg (rotary joints); for B the torque whose "
                     "static deviation against the servo's stiffness is this")
    mag.add_argument("--magnitude-mm", type=float, help="deviation in mm (insertion joint)")
    mag.add_argument("--magnitude-nm", type=float, help="B only: capstan torque in Nm")
    p.add_argument("--onset", type=float, default=None, help="injection onset, s (default: mid-session)")
    p.add_argument("--ramp-end", type=float, default=None, help="time a ramp reaches the magnitude, s "
                   f"(default onset + one detector window, {WINDOW_S * 1000:.0f} ms)")
    p.add_argument("--torque-logging", choices=("execution", "controller"), default="execution",
                   help="log the torque written to the DAC (execution, default) or the controller's value")
    p.add_argument("--rrd", type=Path, default=None, help="also write a rerun recording")
    p.add_argument("--json", type=Path, default=None, help="write a summary (deviation, files) as JSON")
    p.set_defaults(func=run)


def parse_joint(text: str) -> int:
    """0-based joint index from '1'..'7' or a joint name."""
    if text in JOINTS:
        return JOINTS.index(text)
    if text.isdigit() and 1 <= int(text) <= len(JOINTS):
        return int(text) - 1
    raise UsageError(f"--joint {text!r}: expected 1-{len(JOINTS)} or one of {', '.join(JOINTS)}")


def make_commands(spec: str | None, duration: float, load: str, seed: int) -> Commands:
    """Commands from a generator name or a log path."""
    holds_still = LOADS[load][1]
    spec = spec or ("hold" if holds_still else "sweep")
    if holds_still and spec != "hold":
        raise UsageError(f"--load {load} means the arm holds still: use --commands hold, or --load unloaded")
    if spec == "sweep":
        return sweep(duration, seed)
    if spec == "teleop":
        return teleop(duration, seed)
    if spec == "hold":
        return hold(duration)
    path = Path(spec)
    if not path.exists():
        raise UsageError(f"--commands {spec!r}: not a generator ({', '.join(GENERATORS)}) and no such file")
    return from_log(path, duration)


def make_injection(args: argparse.Namespace, params: TwinParams, duration: float) -> Injection | None:
    """The injection the arguments ask for, magnitudes converted to SI."""
    if args.inject is None:
        return None
    joint = parse_joint(args.joint)
    onset = duration / 2 if args.onset is None else args.onset
    if not 0 <= onset < duration:
        raise UsageError(f"--onset {onset} s must lie in the session [0, {duration}) s")
    if args.magnitude_nm is not None:
        if args.inject != "B":
            raise UsageError("--magnitude-nm is for torque injections (--inject B)")
        magnitude = args.magnitude_nm
    elif args.magnitude_mm is not None:
        if joint != 2:
            raise UsageError("--magnitude-mm is for the insertion joint (--joint 3); use --magnitude-deg")
        magnitude = args.magnitude_mm / 1000.0
    elif args.magnitude_deg is not None:
        if joint == 2:
            raise UsageError("the insertion joint is prismatic: use --magnitude-mm")
        magnitude = np.radians(args.magnitude_deg)
    else:
        raise UsageError("--inject needs a magnitude: --magnitude-deg, --magnitude-mm or (B) --magnitude-nm")
    if args.inject == "B" and args.magnitude_nm is None:
        magnitude = torque_for_deviation(joint, magnitude, params.gains)
    end = None
    if args.pattern == "ramp":
        end = onset + WINDOW_S if args.ramp_end is None else args.ramp_end
    return Injection(args.inject, args.pattern, joint, float(magnitude), onset, end, seed=args.seed)


def summary(result: TrialResult) -> dict:
    """A JSON-ready summary of a trial."""
    out: dict = {"duration_s": float(result.clean.time[-1])}
    if result.injection is not None:
        inj, dev = result.injection, result.deviation
        out["injection"] = {"point": inj.point, "pattern": inj.pattern, "joint": JOINTS[inj.joint],
                            "magnitude_si": inj.magnitude, "onset_s": inj.onset, "end_s": inj.end}
        out["deviation"] = {"reported_si": dev.reported, "reported_deg": dev.reported_deg, "tip_mm": dev.tip_mm,
                            "physical_tip_mm": dev.physical_tip_mm}
    return out


def run(args: argparse.Namespace) -> int:
    """Simulate, write the log (and clean log, recording, summary)."""
    from twin.atomic import write_text
    from twin.logformat import write_log

    if not np.isfinite(args.duration) or args.duration <= 0:
        raise UsageError(f"--duration must be a positive number of seconds, got {args.duration}")
    params = TwinParams.load(args.params) if args.params else TwinParams.default()
    commands = make_commands(args.commands, args.duration, args.load, args.seed)
    injection = make_injection(args, params, commands.duration)
    with tqdm(total=int(round((commands.duration + SETTLE_S) * 1000)), unit="tick", unit_scale=True,
              desc=f"simulate {commands.source}", disable=None) as bar:
        result = run_trial(commands, injection, args.load, params, args.engine, args.torque_logging,
                           progress=bar.update if args.engine == "batched" else None)
    written = {"log": str(write_log(args.out, resample_hold(result.attacked, args.log_rate)))}
    if args.clean_out is not None and injection is not None:
        written["clean_log"] = str(write_log(args.clean_out, resample_hold(result.clean, args.log_rate)))
    if args.rrd is not None:
        from experiments.recording import record_trial

        written["rrd"] = str(record_trial(args.rrd, result))
    info = {**summary(result), "files": written, "load": args.load, "commands": commands.source}
    print(json.dumps(info, indent=2))
    if args.json is not None:
        write_text(args.json, json.dumps(info, indent=2))
    return 0
